#!/usr/bin/env python3
"""The wall time of a zerog training run against the worker count and the learner's cores, from measured costs.

The costs come from two in-process runs of the same config (metrics.csv of `zerog train --threads 1` and
`--threads 2`): the seconds per simulated step on one core, and each update's seconds as a function of its samples,
epochs and the learner's threads. The model then predicts any run folder given with --check (its worker count and
learner threads), and draws the predicted wall time of the whole run against the number of rollout workers for
several learner core counts (docs/scaling.png, with gnuplot).

  run's wall time = sum over updates of [collect(W) + update(C)] + evaluation + bookkeeping   (on-policy)
                  = sum over updates of max(collect(W), update(C)) + ...                      (overlap, lag 1)
  collect(W)      = s * (steps / W + tail)      s: seconds per step on one core; tail: one mean episode, the
                                                last worker's unfinished episode when the batch fills
  update(C)       = (a_serial + a_parallel / C) * samples * epochs + (b_serial + b_parallel / C) * samples

a and b are fitted per thread count by least squares over the run's updates (epochs vary with the early stop),
and split into serial and parallel parts from the 1- and 2-thread runs (Amdahl's law); the learner's passes cut a
4096-sample minibatch into 64 leaves, so C is capped at 64.

Usage: docs/scaling_model.py --one-thread RUN1 --two-threads RUN2 [--check RUN:WORKERS:THREADS[:overlap] ...]
       [--png docs/scaling.png]
"""
import argparse
import csv
import os
import subprocess
import sys
import tempfile

STEP_S = 0.1  # control period: metrics.csv's mean_duration_s / STEP_S = steps per episode
MAX_LEARNER_THREADS = 64


def read_run(folder):
    path = os.path.join(folder, "metrics.csv")
    try:
        with open(path, newline="") as f:
            rows = list(csv.DictReader(f))
    except OSError as e:
        sys.exit(f"scaling_model: {path}: {e.strerror} (expected the metrics.csv of a zerog train run)")
    need = {"episodes", "epochs", "mean_duration_s", "collect_s", "update_s", "eval_s", "wall_s"}
    if not rows or not need <= set(rows[0]):
        sys.exit(f"scaling_model: {path}: expected the columns {', '.join(sorted(need))}")
    updates, previous = [], 0
    for r in rows:
        episodes = int(float(r["episodes"])) - previous
        previous = int(float(r["episodes"]))
        samples = float(r["samples"]) if r.get("samples") else episodes * float(r["mean_duration_s"]) / STEP_S
        updates.append(dict(episodes=episodes, samples=samples, epochs=int(r["epochs"]),
                            collect_s=float(r["collect_s"]), update_s=float(r["update_s"]),
                            eval_s=float(r["eval_s"] or 0)))
    return dict(updates=updates, wall_s=float(rows[-1]["wall_s"]))


def fit_update(run):
    """update_s = a * samples * epochs + b * samples, least squares over the updates."""
    sxx = sxy = syy = sxz = syz = 0.0
    for u in run["updates"]:
        x, y, z = u["samples"] * u["epochs"], u["samples"], u["update_s"]
        sxx, sxy, syy, sxz, syz = sxx + x * x, sxy + x * y, syy + y * y, sxz + x * z, syz + y * z
    det = sxx * syy - sxy * sxy
    if abs(det) < 1e-30 * max(sxx * syy, 1e-300):  # every update ran the same epochs: b is not separable
        return sxz / sxx, 0.0
    return (sxz * syy - syz * sxy) / det, (sxx * syz - sxy * sxz) / det


class Model:
    def __init__(self, run1, run2):
        steps = sum(u["samples"] for u in run1["updates"])
        self.step_s = sum(u["collect_s"] for u in run1["updates"]) / steps  # one core collects in run 1
        self.episode_steps = steps / sum(u["episodes"] for u in run1["updates"])
        a1, b1 = fit_update(run1)
        a2, b2 = fit_update(run2)
        # t(C) = serial + parallel / C through t(1) and t(2); a parallel part that comes out negative (noise) is 0.
        self.a_par, self.b_par = max(0.0, 2 * (a1 - a2)), max(0.0, 2 * (b1 - b2))
        self.a_ser, self.b_ser = a1 - self.a_par, b1 - self.b_par
        self.other_s = run1["wall_s"] - sum(u["collect_s"] + u["update_s"] + u["eval_s"] for u in run1["updates"])
        self.eval_core_s = sum(u["eval_s"] for u in run1["updates"])  # on one core
        self.reference = run1

    def collect_s(self, update, workers):
        return self.step_s * (update["samples"] / workers + self.episode_steps)

    def update_s(self, update, threads):
        c = min(threads, MAX_LEARNER_THREADS)
        return ((self.a_ser + self.a_par / c) * update["samples"] * update["epochs"] +
                (self.b_ser + self.b_par / c) * update["samples"])

    def wall_s(self, workers, threads, overlap=False, run=None):
        updates = (run or self.reference)["updates"]
        total = self.other_s + self.eval_core_s / min(threads, MAX_LEARNER_THREADS)
        collect = [self.collect_s(u, workers) for u in updates]
        update = [self.update_s(u, threads) for u in updates]
        if not overlap:
            return total + sum(collect) + sum(update)
        # With a lag of one, batch k + 1 is collected while batch k updates; the first is collected alone.
        return total + collect[0] + sum(max(update[k], collect[k + 1]) for k in range(len(updates) - 1)) + update[-1]


def main():
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--one-thread", required=True, help="run folder of zerog train --threads 1")
    parser.add_argument("--two-threads", required=True, help="run folder of zerog train --threads 2")
    parser.add_argument("--check", action="append", default=[],
                        help="RUN:WORKERS:THREADS[:overlap]: a run to predict (workers = collecting cores)")
    parser.add_argument("--png", help="plot the predicted wall time against workers here (gnuplot)")
    args = parser.parse_args()
    model = Model(read_run(args.one_thread), read_run(args.two_threads))
    print(f"measured costs: {model.step_s * 1e6:.2f} us per step on one core, {model.episode_steps:.0f} steps per "
          f"episode; update per sample-epoch {model.a_ser * 1e9:.0f} ns serial + {model.a_par * 1e9:.0f} ns / C, "
          f"per sample {model.b_ser * 1e9:.0f} ns serial + {model.b_par * 1e9:.0f} ns / C; bookkeeping "
          f"{model.other_s:.1f} s")
    print(f"{'run':<40} {'workers':>7} {'threads':>7} {'measured s':>10} {'model s':>8} {'error':>7}")
    for check in args.check:
        parts = check.split(":")
        if len(parts) not in (3, 4) or not parts[1].isdigit() or not parts[2].isdigit():
            sys.exit(f"scaling_model: --check {check}: expected RUN:WORKERS:THREADS[:overlap]")
        run = read_run(parts[0])
        overlap = len(parts) == 4 and parts[3] == "overlap"
        predicted = model.wall_s(int(parts[1]), int(parts[2]), overlap, run)
        print(f"{parts[0]:<40} {parts[1]:>7} {parts[2]:>7} {run['wall_s']:>10.1f} {predicted:>8.1f} "
              f"{100 * (predicted - run['wall_s']) / run['wall_s']:>+6.1f}%")
    # The serial part above is all of the 1 -> 2 thread loss, which on a bigger host partly is not serial (two cores
    # sharing this machine's caches and memory): its optimistic counterpart runs every core at the per-thread rate
    # measured with 2 threads.
    per_thread_2 = model.a_ser + model.a_par / 2
    for c in (8, 32, 64):
        linear = per_thread_2 * 2 / min(c, MAX_LEARNER_THREADS)
        print(f"learner on {c} cores: {1e9 * (model.a_ser + model.a_par / c):.0f} ns per sample-epoch (Amdahl) to "
              f"{1e9 * linear:.0f} ns (each core at the 2-thread rate); 2 cores: {1e9 * per_thread_2:.0f} ns")
    print("\npredicted wall time of the run (s), on-policy | with overlap (workers on their own cores):")
    cores = [1, 2, 8, 32, 64]
    workers = [1, 2, 4, 8, 16, 32, 64, 128, 256]
    print("workers " + " ".join(f"{'C=' + str(c):>15}" for c in cores))
    for w in workers:
        print(f"{w:>7} " + " ".join(f"{model.wall_s(w, c):>7.1f}|{model.wall_s(w, c, True):<7.1f}" for c in cores))
    if args.png:
        with tempfile.TemporaryDirectory() as tmp:
            data = os.path.join(tmp, "scaling.dat")
            with open(data, "w") as f:
                for w in range(1, 257):
                    f.write(f"{w} " + " ".join(f"{model.wall_s(w, c):.3f} {model.wall_s(w, c, True):.3f}"
                                               for c in cores) + "\n")
            points = os.path.join(tmp, "measured.dat")
            with open(points, "w") as f:
                for check in args.check:
                    parts = check.split(":")
                    if len(parts) == 3:  # on-policy runs: an overlapped run here shares its cores with the workers
                        f.write(f"{parts[1]} {read_run(parts[0])['wall_s']:.3f}\n")
            plots = [f"'{data}' using 1:{2 + 2 * k} with lines lw 2 lc {k + 1} title 'learner {c} core{'s' if c > 1 else ''}'"
                     for k, c in enumerate(cores)]
            plots += [f"'{data}' using 1:{3 + 2 * k} with lines lw 1 dt 2 lc {k + 1} notitle"
                      for k, c in enumerate(cores)]
            if args.check:
                plots.append(f"'{points}' using 1:2 with points pt 7 ps 1.5 lc rgb 'black' title 'measured here (2 cores: 1 and 2 threads or workers)'")
            script = f"""set terminal pngcairo size 900,560 font ',11'
set output '{args.png}'
set logscale xy
set xrange [1:256]
set yrange [5:60]
set ytics (5, 7, 10, 15, 20, 25, 30, 40, 60)
set grid
set xlabel 'rollout workers (one core each)'
set ylabel 'wall time of the run (s)'
set title 'zerog train, paper config: model from measured costs (solid: on-policy, dashed: overlap)'
set key top right
plot {', '.join(plots)}
"""
            subprocess.run(["gnuplot"], input=script, text=True, check=True)
        print(f"wrote {args.png}")


if __name__ == "__main__":
    main()
