#!/usr/bin/python3
"""An independent implementation of the disturbance estimator, written from the text in protos/policy.proto
("The disturbance estimator"), not from common/disturbance_estimator.cpp: F, G and Q come from matrix
exponentials of augmented matrices (Van Loan's method), not from the closed form.

  estimator_reference.py EVENTS.csv > ESTIMATES.csv

EVENTS.csv has one event a line:
  param,<training_config field>,<value>    platform.mass_kg, platform.inertia_kgm2, estimator.<field>
  reset                                    forget everything
  command,<t>,<Fx>,<Fy>,<M>                body-frame wrench commanded from t on
  pose,<t>,<x>,<y>,<theta>                 a pose (values may be nan or inf)
For every pose line, ESTIMATES.csv has the estimate after it (the same as before when the pose was ignored):
  t,x,y,vx,vy,theta,omega,dx,dy,dm,sdx,sdy,sdm
"""
import csv
import math
import sys

import numpy as np


def expm(m):
    """exp(m) by scaling and squaring with a Taylor series."""
    norm = np.abs(m).sum(axis=1).max()
    squarings = max(0, int(math.ceil(math.log2(norm / 0.25)))) if norm > 0.25 else 0
    a = m / (2.0**squarings)
    result = np.eye(m.shape[0])
    term = np.eye(m.shape[0])
    for k in range(1, 30):
        term = term @ a / k
        result = result + term
    for _ in range(squarings):
        result = result @ result
    return result


class Axis:
    def __init__(self, mass, sigma, q_r, q_d, r0, d0):
        self.a = np.array([[0.0, 1.0, 0.0], [0.0, 0.0, 1.0 / mass], [0.0, 0.0, 0.0]])
        self.b = np.array([0.0, 1.0 / mass, 0.0])
        lmat = np.array([[0.0, 0.0], [1.0 / mass, 0.0], [0.0, 1.0]])
        self.w = lmat @ np.diag([q_r, q_d]) @ lmat.T
        self.R = sigma**2
        self.p_init = np.diag([sigma**2, r0**2, d0**2])
        self.z = np.zeros(3)
        self.P = np.zeros((3, 3))
        self.rise = self.fall = self.before_rise = self.before_fall = 0.0
        self.discretized = {}  # h -> (F, G, Q): pose intervals repeat

    def discretize(self, h):
        if h not in self.discretized:
            self.discretized[h] = self.discretize_anew(h)
        return self.discretized[h]

    def discretize_anew(self, h):
        # F and G: exp([[A, B], [0, 0]] h) = [[F, G], [0, 1]].
        aug = np.zeros((4, 4))
        aug[:3, :3] = self.a
        aug[:3, 3] = self.b
        e = expm(aug * h)
        f, g = e[:3, :3], e[:3, 3]
        # Van Loan: exp([[-A, W], [0, A^T]] h) = [[., F^-1 Q], [0, F^T]].
        vl = np.zeros((6, 6))
        vl[:3, :3] = -self.a
        vl[:3, 3:] = self.w
        vl[3:, 3:] = self.a.T
        ev = expm(vl * h)
        f2 = ev[3:, 3:].T
        q = f2 @ ev[:3, 3:]
        return f, g, 0.5 * (q + q.T)

    def predict(self, h, u):
        f, g, q = self.discretize(h)
        self.z = f @ self.z + g * u
        self.P = f @ self.P @ f.T + q

    def correct(self, y):
        """The correction; returns the normalized innovation y / sqrt(S)."""
        h = np.array([[1.0, 0.0, 0.0]])
        s = (h @ self.P @ h.T)[0, 0] + self.R
        self.s = s
        k = (self.P @ h.T)[:, 0] / s
        self.z = self.z + k * y
        ikh = np.eye(3) - np.outer(k, h[0])
        self.P = ikh @ self.P @ ikh.T + self.R * np.outer(k, k)
        return y / math.sqrt(s)

    def watch_for_jump(self, n, slack, threshold, jump):
        if threshold <= 0:
            return
        self.rise = max(0.0, self.rise + n - slack)
        self.fall = max(0.0, self.fall - n - slack)
        if self.rise > threshold or self.fall > threshold:
            self.z[2] = self.before_rise if self.rise > threshold else self.before_fall
            self.P[1, 1] += jump**2
            self.rise = self.fall = 0.0
        if self.rise == 0:
            self.before_rise = self.z[2]
        if self.fall == 0:
            self.before_fall = self.z[2]


def wrap(a):
    a = math.remainder(a, 2 * math.pi)
    return a + 2 * math.pi if a <= -math.pi else a


class Estimator:
    def __init__(self, params):
        m, j = params["platform.mass_kg"], params["platform.inertia_kgm2"]
        e = lambda name: params["estimator." + name]
        force = lambda: Axis(m, e("position_noise_m"), e("force_noise_n") ** 2, e("force_drift_n") ** 2, 0.1,
                             e("initial_force_n"))
        self.axes = [force(), force(),
                     Axis(j, e("attitude_noise_deg") * math.pi / 180, e("torque_noise_nm") ** 2,
                          e("torque_drift_nm") ** 2, math.pi / 18, e("initial_torque_nm"))]
        # The integral correction c (absent parameters are 0: no correction).
        i = lambda name: params.get("estimator." + name, 0.0)
        self.gain = np.array([i("integral_gain"), i("integral_gain"), i("integral_torque_gain")])
        self.limit = np.array([i("integral_limit_n"), i("integral_limit_n"), i("integral_limit_nm")])
        self.zone_m, self.zone_rad = i("integral_zone_m"), i("integral_zone_deg") * math.pi / 180
        self.zone_mps, self.zone_radps = i("integral_zone_mps"), i("integral_zone_degps") * math.pi / 180
        # Pushes (absent parameters: no test).
        self.jump_slack, self.jump_threshold = i("jump_slack"), i("jump_threshold")
        self.jumps = [i("jump_rate_mps"), i("jump_rate_mps"), i("jump_rate_degps") * math.pi / 180]
        self.reset()

    def reset(self):
        self.started = False
        self.t0 = 0.0
        self.command = np.zeros(3)
        self.pending = []  # (t_c, wrench), not yet in force, in time order
        self.c = np.zeros(3)
        for axis in self.axes:
            axis.rise = axis.fall = axis.before_rise = axis.before_fall = 0.0

    def add_command(self, t, wrench):
        if not (math.isfinite(t) and all(math.isfinite(v) for v in wrench)):
            return
        self.pending = [(tc, w) for tc, w in self.pending if tc < t]
        if self.started and t <= self.t0:
            self.command = np.array(wrench)
        else:
            self.pending.append((t, np.array(wrench)))

    def add_pose(self, t, pose):
        if not (math.isfinite(t) and all(math.isfinite(v) for v in pose)):
            return
        if self.started and t <= self.t0:
            return
        due = [(tc, w) for tc, w in self.pending if tc <= t]
        self.pending = self.pending[len(due):]
        if not self.started:
            for _, w in due:
                self.command = w
            for axis, value in zip(self.axes, pose):
                axis.z = np.array([value, 0.0, 0.0])
                axis.P = axis.p_init.copy()
            self.started = True
            self.t0 = t
            return
        theta = self.axes[2].z[0]
        rot = np.array([[math.cos(theta), -math.sin(theta), 0], [math.sin(theta), math.cos(theta), 0], [0, 0, 1]])
        start = self.t0
        for tc, w in due + [(t, None)]:
            h = tc - start
            if h > 0:
                u = rot @ self.command
                for axis, ua in zip(self.axes, u):
                    axis.predict(h, ua)
            start = tc
            if w is not None:
                self.command = w
        self.innovations = []  # (normalized innovation, S) per axis, for the nozzle monitor
        for i, (axis, value) in enumerate(zip(self.axes, pose)):
            y = value - axis.z[0]
            n = axis.correct(wrap(y) if i == 2 else y)
            self.innovations.append((n, axis.s))
            axis.watch_for_jump(n, self.jump_slack, self.jump_threshold, self.jumps[i])
        at = np.array([self.axes[0].z[0], self.axes[1].z[0], wrap(self.axes[2].z[0])])
        slow = ((self.zone_mps <= 0 or math.hypot(self.axes[0].z[1], self.axes[1].z[1]) <= self.zone_mps) and
                (self.zone_radps <= 0 or abs(self.axes[2].z[1]) <= self.zone_radps))
        if math.hypot(at[0], at[1]) <= self.zone_m and abs(at[2]) <= self.zone_rad and slow:
            self.c = np.clip(self.c + self.gain * at * (t - self.t0), -self.limit, self.limit)
        self.t0 = t

    def row(self):
        x, y, th = self.axes
        d = np.array([x.z[2], y.z[2], th.z[2]])
        return [x.z[0], y.z[0], x.z[1], y.z[1], wrap(th.z[0]), th.z[1], *d,
                math.sqrt(x.P[2, 2]), math.sqrt(y.P[2, 2]), math.sqrt(th.P[2, 2]), *(d + self.c)]


def read_events(path):
    """(line number, kind, fields) for each non-empty line of an events file."""
    with open(path, newline="") as f:
        for n, row in enumerate(csv.reader(f), 1):
            if row:
                yield n, row[0], row


def main():
    if len(sys.argv) != 2:
        sys.exit("usage: estimator_reference.py EVENTS.csv > ESTIMATES.csv")
    params, estimator = {}, None
    out = csv.writer(sys.stdout, lineterminator="\n")
    for n, kind, row in read_events(sys.argv[1]):
        if kind == "param":
            params[row[1]] = float(row[2])
            continue
        if estimator is None:
            estimator = Estimator(params)
        if kind == "reset":
            estimator.reset()
        elif kind == "command":
            estimator.add_command(float(row[1]), [float(v) for v in row[2:5]])
        elif kind == "pose":
            estimator.add_pose(float(row[1]), [float(v) for v in row[2:5]])
            out.writerow([row[1]] + [repr(float(v)) for v in estimator.row()])
        else:
            sys.exit(f"{sys.argv[1]}:{n}: unknown event {kind!r}: expected param, reset, command or pose")


if __name__ == "__main__":
    main()
