#!/usr/bin/python3
"""Independent reference for the offset-free MPC: SciPy's bounded least squares (BVLS, an exact active-set
method) on the condensed QP of the full 6-state model, built here from the raw parameters.

  mpc_lsq_peer.py IN OUT

IN (whitespace-separated numbers): mass inertia step_s horizon, state_weight[6] input_weight[3] input_bound[3]
(SI), case_count, then per case s0[6] (x, y, vx, vy, theta, omega; theta wrapped) and d[3] (lab Fx, Fy, M).
Model: s_{k+1} = A s_k + B (w_k + d), A, B the zero-order hold of the double integrators (by expm here);
cost sum_k ||s_{k+1}||^2_Q + ||w_k + d||^2_R, box |w_k| <= input_bound.
OUT: per case one line "status w0x w0y w0m active kkt" (status: SciPy's, > 0 converged; active: inputs at a
bound, within 1e-9 of it; kkt: the largest violation of the optimality conditions, checked here: the gradient's
relative to its size at w = 0, the box's relative to the largest bound).
"""
import sys

import numpy as np
from scipy.linalg import cholesky, expm, solve_triangular
from scipy.optimize import lsq_linear


def main():
    if len(sys.argv) != 3:
        sys.exit("usage: mpc_lsq_peer.py IN OUT")
    v = [float(t) for t in open(sys.argv[1]).read().split()]
    mass, inertia, dt, n = v[0], v[1], v[2], int(v[3])
    q, r, ub = np.array(v[4:10]), np.array(v[10:13]), np.array(v[13:16])
    count = int(v[16])
    cases = np.array(v[17:]).reshape(count, 9)

    ac = np.zeros((6, 6))
    ac[0, 2] = ac[1, 3] = ac[4, 5] = 1
    bc = np.zeros((6, 3))
    bc[2, 0], bc[3, 1], bc[5, 2] = 1 / mass, 1 / mass, 1 / inertia
    m = np.zeros((9, 9))
    m[:6, :6], m[:6, 6:] = ac, bc
    e = expm(m * dt)
    a, b = e[:6, :6], e[:6, 6:]

    phi = np.zeros((6 * n, 6))
    gamma = np.zeros((6 * n, 3 * n))
    ak = np.eye(6)
    powers = []
    for k in range(n):
        powers.append(ak @ b)  # A^k B
        ak = a @ ak
        phi[6 * k:6 * k + 6] = ak
    for k in range(n):
        for j in range(k + 1):
            gamma[6 * k:6 * k + 6, 3 * j:3 * j + 3] = powers[k - j]

    sq = np.sqrt(np.tile(q, n))
    sr = np.sqrt(np.tile(r, n))
    lhs = np.vstack([sq[:, None] * gamma, np.diag(sr)])
    lo, hi = -np.tile(ub, n), np.tile(ub, n)
    # The same least squares with a square matrix, ||L'w - L^-1 lhs'rhs||, L L' = lhs'lhs: half BVLS's time.
    chol = cholesky(lhs.T @ lhs, lower=True)
    out = []
    for case in cases:
        s0, d = case[:6], case[6:]
        dd = np.tile(d, n)
        free = phi @ s0 + gamma @ dd  # the states with w = 0
        rhs = -np.concatenate([sq * free, sr * dd])
        res = lsq_linear(chol.T, solve_triangular(chol, lhs.T @ rhs, lower=True), bounds=(lo, hi), method="bvls", tol=1e-15, max_iter=100 * 3 * n)
        w = res.x
        upper, lower = w >= hi - 1e-9 * hi, w <= lo - 1e-9 * lo
        grad = lhs.T @ (lhs @ w - rhs)  # checked on the original form
        # Free: zero gradient; at the upper bound: the gradient points out of the box (<= 0); lower: >= 0.
        viol = np.where(upper, np.maximum(grad, 0), np.where(lower, np.maximum(-grad, 0), np.abs(grad)))
        outside = max(0.0, (lo - w).max(), (w - hi).max()) / ub.max()
        kkt = max(viol.max() / (1 + np.abs(lhs.T @ rhs).max()), outside)
        active = int(np.sum(upper | lower))
        out.append("%d %.17g %.17g %.17g %d %.3g" % (res.status, w[0], w[1], w[2], active, kkt))
    with open(sys.argv[2], "w") as f:
        f.write("\n".join(out) + "\n")


if __name__ == "__main__":
    main()
