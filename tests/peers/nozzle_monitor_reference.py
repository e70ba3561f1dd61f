#!/usr/bin/python3
"""An independent implementation of the dead-nozzle monitor, written from the text in protos/policy.proto
("A dead nozzle"), not from common/nozzle_monitor.cpp. Its filters are estimator_reference.py's.

  nozzle_monitor_reference.py EVENTS.csv > NAMES.csv

EVENTS.csv has one event a line:
  param,<training_config field>,<value>    as estimator_reference.py, and estimator.failed_nozzle_*
  nozzle,<k>,<Fx>,<Fy>,<M>                 column k of W: the body-frame wrench of nozzle k fully open
  duty,<t>,<d0>,...,<d7>                   the duties commanded from t on
  pose,<t>,<x>,<y>,<theta>                 a pose
For every pose line, NAMES.csv has the state after it:  t,named,E0,...,E7  (named: the nozzle named dead, or -1)
"""
import csv
import math
import os
import sys

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from estimator_reference import Estimator, read_events  # noqa: E402


class LoggedEstimator(Estimator):
    """An estimator that keeps the log-likelihood of its last correction's innovations."""

    def add_pose(self, t, pose):
        started, t_before = self.started, self.t0
        self.likelihood = None
        super().add_pose(t, pose)
        if started and self.t0 != t_before:  # a later pose, not ignored
            self.likelihood = sum(-0.5 * (n * n + math.log(2 * math.pi * s)) for n, s in self.innovations)


class Monitor:
    def __init__(self, params, w):
        self.threshold = params["estimator.failed_nozzle_evidence"]
        self.memory = params["estimator.failed_nozzle_memory_s"]
        self.weak = params.get("estimator.failed_nozzle_weak_scale", 0.0)
        self.w = w  # 3 x 8
        count = 17 if self.weak > 0 else 9
        self.filters = [LoggedEstimator(params) for _ in range(count)]
        self.e = np.zeros(8)
        self.f = np.zeros(8)
        self.named = -1
        self.t_last = None

    def add_duty(self, t, d):
        d = np.array(d)
        self.filters[0].add_command(t, self.w @ d)
        for k in range(8):
            dead = d.copy()
            dead[k] = 0.0
            self.filters[1 + k].add_command(t, self.w @ dead)
            if self.weak > 0:
                weak = d.copy()
                weak[k] *= self.weak
                self.filters[9 + k].add_command(t, self.w @ weak)

    def add_pose(self, t, pose):
        for f in self.filters:
            f.add_pose(t, pose)
        everything = self.filters[0]
        if everything.likelihood is None:
            if everything.started and self.t_last is None:
                self.t_last = t  # the first pose: no innovation
            return
        forget = math.exp(-(t - self.t_last) / self.memory)
        self.t_last = t
        base = everything.likelihood
        self.e = forget * self.e + np.array([self.filters[1 + k].likelihood - base for k in range(8)])
        best_weak = -math.inf
        if self.weak > 0:
            self.f = forget * self.f + np.array([self.filters[9 + k].likelihood - base for k in range(8)])
            best_weak = self.f.max()
        bar = self.threshold if self.named < 0 else self.e[self.named] + self.threshold
        candidates = [k for k in range(8) if self.e[k] > bar and self.e[k] > best_weak]
        if candidates:
            self.named = max(candidates, key=lambda k: self.e[k])


def main():
    if len(sys.argv) != 2:
        sys.exit("usage: nozzle_monitor_reference.py EVENTS.csv > NAMES.csv")
    params, columns, monitor = {}, {}, None
    out = csv.writer(sys.stdout, lineterminator="\n")
    for n, kind, row in read_events(sys.argv[1]):
        if kind == "param":
            params[row[1]] = float(row[2])
            continue
        if kind == "nozzle":
            columns[int(row[1])] = [float(v) for v in row[2:5]]
            continue
        if monitor is None:
            if sorted(columns) != list(range(8)):
                sys.exit(f"{sys.argv[1]}:{n}: nozzles {sorted(columns)} before the first {kind}: expected 0..7")
            monitor = Monitor(params, np.array([columns[k] for k in range(8)]).T)
        if kind == "duty":
            monitor.add_duty(float(row[1]), [float(v) for v in row[2:10]])
        elif kind == "pose":
            monitor.add_pose(float(row[1]), [float(v) for v in row[2:5]])
            out.writerow([row[1], monitor.named] + [repr(float(v)) for v in monitor.e])
        else:
            sys.exit(f"{sys.argv[1]}:{n}: unknown event {kind!r}: expected param, nozzle, duty or pose")


if __name__ == "__main__":
    main()
