// MPC reference of eq. (9), solved as three independent single-axis problems.
//
// The model's axes (x, y, theta) are decoupled in A, B, the diagonal weights, the input box and the walls, so
// the 3N-input QP splits into three N-input QPs with state z = [position, rate] and one input w each:
//   min sum_{k<N} qp p_{k+1}^2 + qv v_{k+1}^2 + r w_k^2,  lo <= w_k <= hi,  lo_k <= p_{k+1} <= hi_k (walls only).
// The input box is [-ub, ub] for the plain MPC. The offset-free MPC solves the same problem in the net input
// w = force + d (d: the estimated constant disturbance), whose box is [-ub, ub] shifted by d; so every bound check
// takes lo, hi (or center +- half-width) from the solve, and the symmetric case (center 0) makes the same decisions.
// Per axis, in order of cost:
//  1. Unconstrained: the finite-horizon Riccati gains give the plan from any step j on as a precomputed linear
//     map of z_j (the "tail plans"). If the plan from z_0 is inside the box (and the walls) it is the answer:
//     O(1) with a sufficient bound (the plan's largest |w| within the box's inner radius half - |center|), else
//     one vectorized O(N) check of max |w_k - center| <= half.
//  2. Input box: primal-dual active set (Hintermueller, Ito, Kunisch 2002), started from where the clipped
//     unconstrained feedback saturates (or, in SolveWarm, the previous active set shifted by a step). Each
//     iteration solves the LQ problem with the active inputs fixed at their bounds: a Riccati recursion with
//     affine terms from the last fixed input down, then the precomputed tail plan; multipliers are the exact
//     gradients from the costate. PDAS can cycle on non-M-matrix Hessians, so after a few iterations it hands
//     its iterate to a primal active-set method (one change per iteration, same solve), which terminates.
//  3. Walls (state bounds, rare): Goldfarb-Idnani dual active set on the dense condensed QP, whose Cholesky
//     factor is precomputed. If full braking cannot keep the platform inside, the wall at each step is moved out
//     to just past where full braking reaches, so the answer is to brake as hard as the box allows. When the box
//     does not contain 0 (a disturbance beyond the input bound) the platform cannot stop, and walls on both sides
//     can then bind in one horizon: if that relaxed QP is infeasible, the walls are moved out further, to just
//     past a plan that brakes fully and then drifts as slowly as the box allows, which makes it feasible.
// Every path ends on the exact KKT conditions (to 1e-10 relative), not on an approximate tolerance.
//
// Scratch: Solve() is const and thread-safe; it uses a thread_local workspace that grows to the largest horizon
// seen on the thread and never allocates after that. SolveWarm() uses the object's own workspace.
#include "common/mpc_reference.h"

#include <Eigen/Cholesky>
#include <algorithm>
#include <array>
#include <cmath>
#include <cstdint>
#include <limits>
#include <stdexcept>
#include <vector>

namespace zerog {
namespace {

constexpr int kAxes = 3;
constexpr double kInf = std::numeric_limits<double>::infinity();
// PDAS iterations before the primal active-set fallback takes over, and those a warm start gets.
constexpr int kMaxPdasIterations = 12;
constexpr int kWarmPdasIterations = 3;
// How far past the full-braking envelope a relaxed wall sits, so that the relaxed QP is not degenerate.
constexpr double kWallRelaxMarginM = 1e-6;

// One decoupled axis: z = [position, rate], input w (lab-frame force or torque).
struct Axis {
  int n = 0;
  double dt = 0, b1 = 0, b2 = 0;  // B = [dt^2 / (2 mass), dt / mass]
  double qp = 0, qv = 0, r = 0;   // SI weights
  double ub = 0;                  // |w| <= ub for the plain MPC; the half-width of every solve's box
  double pos_bound = kInf;        // |p| <= pos_bound
  bool walls = false;

  // Unconstrained Riccati, P_k = [pa pb; pb pc] for k = 0..n (P_n = 0) is the cost-to-go of stages k..n-1
  // without the weight on z_k; u_k = -(kp_k p_k + kv_k v_k).
  std::vector<double> pa, pb, pc, kp, kv;
  // Bounds on the open-loop unconstrained plan from z_0, w_k = l0_k p_0 + l1_k v_0 and p_{k+1} = m0_k p_0 +
  // m1_k v_0: |w_k| <= l0_max |p_0| + l1_max |v_0|, and the same for p_{k+1}.
  double l0_max = 0, l1_max = 0, m0_max = 0, m1_max = 0;
  // Unconstrained plan from step j on (the tail): w_k = t0 p_j + t1 v_j for k >= j, packed by j at tail_at[j].
  // With it, checking a tail is a vectorizable O(N - j) loop instead of a serial rollout.
  std::vector<double> t0, t1;
  std::vector<int> tail_at;
  std::vector<double> newton_step;  // 1 / H_kk of the condensed (half) Hessian: PDAS's step
  std::vector<double> grad_tol;     // when a fixed input's gradient counts as the wrong sign

  // Dense condensed QP 1/2 w'Hw + f'w with f = F z_0, only with walls: J0 = L^-T for H = L L^T.
  Eigen::MatrixXd j0;
  Eigen::MatrixXd f;                 // n x 2
  std::vector<double> gp_norm;       // |row k of d p_{k+1} / d w|

  double gp(int k, int j) const { return b1 + (k - j) * dt * b2; }  // d p_{k+1} / d w_j for j <= k
};

// One solve's input box, lo <= w_k <= hi for every k, also as center +- half.
struct Box {
  double lo, hi, center, half;
};
Box ShiftedBox(double half, double center) { return {center - half, center + half, center, half}; }

// Per-axis scratch, sized for a horizon.
struct AxisScratch {
  std::vector<int8_t> act;                    // 0 free, +1 at upper bound, -1 at lower bound
  std::vector<double> sb1, sb2, bs, hinv;     // backward pass: S b, b's, 1 / (r + b'Sb) per stage
  std::vector<double> u, grad, pos;           // forward pass: inputs, half gradients, p_{k+1}
  std::vector<double> w;                      // primal active set: the feasible iterate
  std::vector<double> lo, hi;                 // wall bounds per step (relaxed if needed)
  // Goldfarb-Idnani.
  Eigen::MatrixXd j, r;
  Eigen::VectorXd x, d, z, rv, np, mult;
  std::vector<int> ids;

  void Reserve(int n, bool dense) {
    if (static_cast<int>(u.size()) < n) {
      act.assign(n, 0);
      for (auto* v : {&sb1, &sb2, &bs, &hinv, &u, &grad, &pos, &w, &lo, &hi}) v->assign(n, 0.0);
    }
    if (dense && j.rows() < n) {
      j.resize(n, n);
      r.setZero(n, n);
      for (auto* v : {&x, &d, &z, &rv, &np, &mult}) v->resize(n);
      ids.reserve(n);
    }
  }
};

struct Workspace {
  std::array<AxisScratch, kAxes> axes;
  void Reserve(int n, bool dense) {
    for (auto& a : axes) a.Reserve(n, dense);
  }
};

void BuildAxis(Axis& ax) {
  const int n = ax.n;
  const double dt = ax.dt, b1 = ax.b1, b2 = ax.b2;
  for (auto* v : {&ax.pa, &ax.pb, &ax.pc}) v->assign(n + 1, 0.0);
  for (auto* v : {&ax.kp, &ax.kv}) v->assign(n, 0.0);
  for (int k = n - 1; k >= 0; --k) {
    const double sa = ax.qp + ax.pa[k + 1], sb = ax.pb[k + 1], sc = ax.qv + ax.pc[k + 1];
    const double sb1 = sa * b1 + sb * b2, sb2 = sb * b1 + sc * b2;
    const double h = ax.r + b1 * sb1 + b2 * sb2;
    const double w1 = sb1, w2 = dt * sb1 + sb2;  // A'Sb
    ax.pa[k] = sa - w1 * w1 / h;
    ax.pb[k] = sa * dt + sb - w1 * w2 / h;
    ax.pc[k] = sa * dt * dt + 2 * sb * dt + sc - w2 * w2 / h;
    ax.kp[k] = w1 / h;
    ax.kv[k] = w2 / h;
  }
  // The closed loop from unit states at step j gives the tail plans' columns.
  ax.tail_at.resize(n + 1);
  for (int j = 0; j <= n; ++j) ax.tail_at[j] = j * n - j * (j - 1) / 2;
  ax.t0.resize(ax.tail_at[n]);
  ax.t1.resize(ax.tail_at[n]);
  for (int j = 0; j < n; ++j)
    for (int c = 0; c < 2; ++c) {
      double p = c == 0 ? 1 : 0, v = c == 0 ? 0 : 1;
      double* t = (c == 0 ? ax.t0 : ax.t1).data() + ax.tail_at[j];
      for (int k = j; k < n; ++k) {
        const double w = -(ax.kp[k] * p + ax.kv[k] * v);
        p += dt * v + b1 * w;
        v += b2 * w;
        t[k - j] = w;
        if (j == 0) {
          (c == 0 ? ax.l0_max : ax.l1_max) = std::max(c == 0 ? ax.l0_max : ax.l1_max, std::abs(w));
          (c == 0 ? ax.m0_max : ax.m1_max) = std::max(c == 0 ? ax.m0_max : ax.m1_max, std::abs(p));
        }
      }
    }

  // Diagonal of the condensed Hessian H = qp Gp'Gp + qv Gv'Gv + r I (Gv_kj = b2 for j <= k).
  ax.newton_step.resize(n);
  ax.grad_tol.resize(n);
  for (int j = 0; j < n; ++j) {
    double hjj = ax.r;
    for (int k = j; k < n; ++k) hjj += ax.qp * ax.gp(k, j) * ax.gp(k, j) + ax.qv * b2 * b2;
    ax.newton_step[j] = 1.0 / hjj;
    ax.grad_tol[j] = 1e-10 * ax.ub * hjj;
  }
  if (!ax.walls) return;
  Eigen::MatrixXd gpm = Eigen::MatrixXd::Zero(n, n), gvm = Eigen::MatrixXd::Zero(n, n);
  for (int k = 0; k < n; ++k)
    for (int j = 0; j <= k; ++j) {
      gpm(k, j) = ax.gp(k, j);
      gvm(k, j) = b2;
    }
  const Eigen::MatrixXd h =
      ax.qp * gpm.transpose() * gpm + ax.qv * gvm.transpose() * gvm + ax.r * Eigen::MatrixXd::Identity(n, n);
  const Eigen::LLT<Eigen::MatrixXd> llt(h);
  if (llt.info() != Eigen::Success) throw std::invalid_argument("MpcReference: condensed Hessian is not positive definite");
  ax.j0 = llt.matrixU().solve(Eigen::MatrixXd::Identity(n, n));  // U = L', so U^-1 = L^-T
  Eigen::MatrixXd cp(n, 2), cv(n, 2);
  for (int k = 0; k < n; ++k) {
    cp(k, 0) = 1;
    cp(k, 1) = (k + 1) * dt;
    cv(k, 0) = 0;
    cv(k, 1) = 1;
  }
  ax.f = ax.qp * gpm.transpose() * cp + ax.qv * gvm.transpose() * cv;
  ax.gp_norm.resize(n);
  for (int k = 0; k < n; ++k) ax.gp_norm[k] = gpm.row(k).norm();
}

// Writes the unconstrained plan from z_j = (p, v) at step j into s.u[j..n) and returns its largest |w - center|.
double TailPlan(const Axis& ax, int j, double p, double v, double center, AxisScratch& s) {
  // Eigen's packet max vectorizes the reduction that a std::max loop would leave serial.
  const int len = ax.n - j;
  const Eigen::Map<const Eigen::ArrayXd> t0(ax.t0.data() + ax.tail_at[j], len), t1(ax.t1.data() + ax.tail_at[j], len);
  Eigen::Map<Eigen::ArrayXd> u(s.u.data() + j, len);
  u = t0 * p + t1 * v;
  return center == 0 ? u.abs().maxCoeff() : (u - center).abs().maxCoeff();
}

// p_{k+1} of the plan in s.u, into s.pos.
void Positions(const Axis& ax, double p, double v, AxisScratch& s) {
  for (int k = 0; k < ax.n; ++k) {
    p += ax.dt * v + ax.b1 * s.u[k];
    v += ax.b2 * s.u[k];
    s.pos[k] = p;
  }
}

// Solves the axis' LQ problem with the inputs where act != 0 fixed at their bound (+1: box.hi, -1: box.lo). Fills
// u and, for fixed inputs, grad = half the gradient of J with respect to that input. Returns the last fixed index
// (-1 if none) and sets *tail_max to the largest |u_k - box.center| after it.
int SolveFixed(const Axis& ax, const Box& box, double p0, double v0, AxisScratch& s, double* tail_max) {
  const int n = ax.n;
  const double dt = ax.dt, b1 = ax.b1, b2 = ax.b2;
  int last = -1;
  for (int k = n - 1; k >= 0; --k)
    if (s.act[k] != 0) {
      last = k;
      break;
    }
  // Above the last fixed input the recursion is the unconstrained one, with no affine term.
  double pa = ax.pa[last + 1], pb = ax.pb[last + 1], pc = ax.pc[last + 1], s1 = 0, s2 = 0;
  for (int k = last; k >= 0; --k) {
    const double sa = ax.qp + pa, sb = pb, sc = ax.qv + pc;
    const double sb1 = sa * b1 + sb * b2, sb2 = sb * b1 + sc * b2;
    const double bs = b1 * s1 + b2 * s2;
    const double w1 = sb1, w2 = dt * sb1 + sb2;   // A'Sb
    const double as1 = s1, as2 = dt * s1 + s2;    // A's
    s.sb1[k] = sb1;
    s.sb2[k] = sb2;
    s.bs[k] = bs;
    pa = sa;
    pb = sa * dt + sb;
    pc = sa * dt * dt + 2 * sb * dt + sc;
    if (s.act[k] == 0) {
      const double hinv = 1.0 / (ax.r + b1 * sb1 + b2 * sb2);
      s.hinv[k] = hinv;
      pa -= w1 * w1 * hinv;
      pb -= w1 * w2 * hinv;
      pc -= w2 * w2 * hinv;
      const double g = bs * hinv;
      s1 = as1 - w1 * g;
      s2 = as2 - w2 * g;
    } else {
      const double ubar = s.act[k] > 0 ? box.hi : box.lo;
      s1 = as1 + w1 * ubar;
      s2 = as2 + w2 * ubar;
    }
  }
  double p = p0, v = v0;
  for (int k = 0; k <= last; ++k) {
    const double ap = p + dt * v, av = v;
    const double dot = s.sb1[k] * ap + s.sb2[k] * av;
    double w;
    if (s.act[k] == 0) {
      w = -(dot + s.bs[k]) * s.hinv[k];
    } else {
      w = s.act[k] > 0 ? box.hi : box.lo;
      // grad = r w + b'(S z_{k+1} + s): the costate at k+1 is the cost-to-go's gradient.
      s.grad[k] = ax.r * w + dot + (b1 * s.sb1[k] + b2 * s.sb2[k]) * w + s.bs[k];
    }
    p = ap + b1 * w;
    v = av + b2 * w;
    s.u[k] = w;
  }
  *tail_max = last + 1 < n ? TailPlan(ax, last + 1, p, v, box.center, s) : 0;
  return last;
}

// Primal active set on the box from the iterate in s.u (fixed entries at their bounds). Terminates: every
// iteration either adds a blocking bound or drops one with a wrong-sign multiplier at a new, lower cost.
bool SolvePrimalActiveSet(const Axis& ax, const Box& box, double p0, double v0, AxisScratch& s, int* iterations) {
  const int n = ax.n;
  const double tol_u = 1e-10 * box.half;
  for (int k = 0; k < n; ++k) {
    s.w[k] = std::clamp(s.u[k], box.lo, box.hi);
    s.act[k] = s.w[k] >= box.hi ? 1 : (s.w[k] <= box.lo ? -1 : 0);
  }
  const int cap = 8 * n + 20;
  for (int it = 0; it < cap; ++it) {
    double tail_max;
    SolveFixed(ax, box, p0, v0, s, &tail_max);
    ++*iterations;
    double alpha = 1;
    int block = -1;
    for (int k = 0; k < n; ++k) {
      if (s.act[k] != 0) continue;
      const double step = s.u[k] - s.w[k];
      if (s.u[k] > box.hi + tol_u && step > 0) {
        const double a = (box.hi - s.w[k]) / step;
        if (a < alpha) alpha = a, block = k;
      } else if (s.u[k] < box.lo - tol_u && step < 0) {
        const double a = (box.lo - s.w[k]) / step;
        if (a < alpha) alpha = a, block = k;
      }
    }
    if (block >= 0) {
      alpha = std::max(alpha, 0.0);
      for (int k = 0; k < n; ++k)
        if (s.act[k] == 0) s.w[k] += alpha * (s.u[k] - s.w[k]);
      s.act[block] = s.u[block] > 0 ? 1 : -1;
      s.w[block] = s.act[block] > 0 ? box.hi : box.lo;
      continue;
    }
    // Feasible stationary point of the working set: drop the most wrong-signed bound, if any.
    int worst = -1;
    double worst_excess = 0;
    for (int k = 0; k < n; ++k) {
      if (s.act[k] == 0) continue;
      const double excess = s.act[k] * s.grad[k] - ax.grad_tol[k];  // > 0: wrong sign
      if (excess > worst_excess) worst_excess = excess, worst = k;
    }
    if (worst < 0) return true;
    std::copy(s.u.begin(), s.u.begin() + n, s.w.begin());
    s.act[worst] = 0;
  }
  return false;
}

// PDAS on the input box from the active set in s.act; true once it has settled (exact KKT).
bool RunPdas(const Axis& ax, const Box& box, double p0, double v0, AxisScratch& s, int max_iterations,
             int* iterations) {
  const int n = ax.n;
  const double tol_u = 1e-10 * box.half;
  for (int it = 0; it < max_iterations; ++it) {
    double tail_max;
    const int last = SolveFixed(ax, box, p0, v0, s, &tail_max);
    ++*iterations;
    // Each index's update reads only its own old values, so it is done in place. Past the last fixed input
    // only violations can change anything, and tail_max says whether there are any.
    const int end = tail_max > box.half + tol_u ? n : last + 1;
    bool changed = false;
    for (int k = 0; k < end; ++k) {
      int8_t next;
      if (s.act[k] == 0) {
        next = s.u[k] > box.hi + tol_u ? 1 : (s.u[k] < box.lo - tol_u ? -1 : 0);
      } else if (s.act[k] * s.grad[k] <= ax.grad_tol[k]) {
        next = s.act[k];  // multiplier has the right sign
      } else {
        const double y = s.u[k] - ax.newton_step[k] * s.grad[k];  // projected Newton step decides the side
        next = y > box.hi ? 1 : (y < box.lo ? -1 : 0);
      }
      changed |= next != s.act[k];
      s.act[k] = next;
    }
    if (!changed) return true;
  }
  return false;
}

// Dense Goldfarb-Idnani on one axis with the box and the walls [s.lo, s.hi] on p_{k+1}. Constraint id
// 4k + t: t = 0: w_k <= box.hi, 1: w_k >= box.lo, 2: p_{k+1} <= hi_k, 3: p_{k+1} >= lo_k; all written c'w + d >= 0.
class DenseQp {
 public:
  DenseQp(const Axis& ax, const Box& box, double p0, double v0, AxisScratch& s)
      : ax_(ax), box_(box), p0_(p0), v0_(v0), s_(s) {}

  Status Solve(int* iterations) {
    const int n = ax_.n;
    auto j = s_.j.topLeftCorner(n, n);
    j = ax_.j0;
    q_ = 0;
    s_.ids.clear();
    auto x = s_.x.head(n);
    // Unconstrained minimum: x = -H^-1 f = -J0 J0' F z_0.
    const Eigen::Vector2d z0(p0_, v0_);
    x.noalias() = -(ax_.j0 * (ax_.j0.transpose() * (ax_.f * z0)));
    const int cap = 40 * n + 40;
    int it = 0;
    for (;;) {
      int id = -1;
      double worst = 0;
      PlanPositions(x);
      for (int k = 0; k < n; ++k)
        for (int t = 0; t < 4; ++t) {
          const double viol = -Slack(4 * k + t, x) / (t < 2 ? 1.0 : ax_.gp_norm[k]);
          if (viol > worst && viol > Tolerance(t)) worst = viol, id = 4 * k + t;
        }
      if (id < 0) return Status::Ok();
      Normal(id, s_.np.head(n));
      double slack = Slack(id, x);
      double mult_new = 0;
      for (;;) {
        if (++it > cap) return Status::Error("walls QP: iteration cap reached");
        ++*iterations;
        auto d = s_.d.head(n);
        d.noalias() = j.transpose() * s_.np.head(n);
        auto z = s_.z.head(n);
        z.noalias() = j.rightCols(n - q_) * d.tail(n - q_);
        auto r = s_.rv.head(q_);
        r = s_.r.topLeftCorner(q_, q_).triangularView<Eigen::Upper>().solve(d.head(q_));
        double t1 = kInf;
        int drop = -1;
        for (int i = 0; i < q_; ++i)
          if (r[i] > 0 && s_.mult[i] / r[i] < t1) t1 = s_.mult[i] / r[i], drop = i;
        const double zz = d.tail(n - q_).squaredNorm();
        const double t2 = zz > 1e-24 * d.squaredNorm() ? -slack / zz : kInf;
        const double t = std::min(t1, t2);
        if (t == kInf) return Status::Error("walls QP is infeasible from this state");
        s_.mult.head(q_) -= t * r;
        mult_new += t;
        if (t2 < kInf) x += t * z;
        if (t2 <= t1) {
          Add(id, mult_new);
          break;
        }
        Drop(drop);
        PlanPositions(x);
        slack = Slack(id, x);
      }
    }
  }


 private:
  double Tolerance(int t) const { return t < 2 ? 1e-10 * box_.half : 1e-10; }

  void PlanPositions(const Eigen::Ref<const Eigen::VectorXd>& x) {
    double p = p0_, v = v0_;
    for (int k = 0; k < ax_.n; ++k) {
      p += ax_.dt * v + ax_.b1 * x[k];
      v += ax_.b2 * x[k];
      s_.pos[k] = p;
    }
  }
  // Uses s_.pos from the last PlanPositions(x).
  double Slack(int id, const Eigen::Ref<const Eigen::VectorXd>& x) const {
    const int k = id / 4;
    switch (id % 4) {
      case 0: return box_.hi - x[k];
      case 1: return x[k] - box_.lo;
      case 2: return s_.hi[k] - s_.pos[k];
      default: return s_.pos[k] - s_.lo[k];
    }
  }
  void Normal(int id, Eigen::Ref<Eigen::VectorXd> np) const {
    const int k = id / 4, t = id % 4;
    np.setZero();
    if (t < 2) {
      np[k] = t == 0 ? -1 : 1;
      return;
    }
    for (int jj = 0; jj <= k; ++jj) np[jj] = (t == 2 ? -1 : 1) * ax_.gp(k, jj);
  }

  // Appends constraint `id` (normal's d = J'n in s_.d): rotate d(q+1:) to zero, folding the rotations into J.
  void Add(int id, double mult) {
    const int n = ax_.n;
    auto j = s_.j.topLeftCorner(n, n);
    auto d = s_.d.head(n);
    for (int i = n - 1; i > q_; --i) {
      double c = d[i - 1], sn = d[i];
      const double h = std::hypot(c, sn);
      if (h == 0) continue;
      d[i] = 0;
      c /= h;
      sn /= h;
      d[i - 1] = h;
      for (int k = 0; k < n; ++k) {
        const double a = j(k, i - 1), b = j(k, i);
        j(k, i - 1) = c * a + sn * b;
        j(k, i) = -sn * a + c * b;
      }
    }
    s_.r.col(q_).head(q_ + 1) = d.head(q_ + 1);
    s_.mult[q_] = mult;
    s_.ids.push_back(id);
    ++q_;
  }

  // Removes active constraint `l` and restores R's triangle with rotations, applied to J's columns too.
  void Drop(int l) {
    const int n = ax_.n;
    auto j = s_.j.topLeftCorner(n, n);
    for (int i = l; i + 1 < q_; ++i) {
      s_.r.col(i).head(q_) = s_.r.col(i + 1).head(q_);
      s_.mult[i] = s_.mult[i + 1];
      s_.ids[i] = s_.ids[i + 1];
    }
    --q_;
    s_.ids.pop_back();
    for (int i = l; i < q_; ++i) {
      double c = s_.r(i, i), sn = s_.r(i + 1, i);
      const double h = std::hypot(c, sn);
      if (h == 0) continue;
      c /= h;
      sn /= h;
      s_.r(i, i) = h;
      s_.r(i + 1, i) = 0;
      for (int k = i + 1; k < q_; ++k) {
        const double a = s_.r(i, k), b = s_.r(i + 1, k);
        s_.r(i, k) = c * a + sn * b;
        s_.r(i + 1, k) = -sn * a + c * b;
      }
      for (int k = 0; k < n; ++k) {
        const double a = j(k, i), b = j(k, i + 1);
        j(k, i) = c * a + sn * b;
        j(k, i + 1) = -sn * a + c * b;
      }
    }
  }

  const Axis& ax_;
  const Box box_;
  double p0_, v0_;
  AxisScratch& s_;
  int q_ = 0;
};

// First active set: the unconstrained feedback rolled out with its inputs clipped to the box. It saturates
// about as long as the optimum does (the unconstrained plan's own violations are far shorter runs, which costs
// PDAS one iteration per few steps of run length). Where the rollout stops clipping and the unconstrained tail
// from there is inside the box, the rest is known without rolling on.
void ClippedRolloutGuess(const Axis& ax, const Box& box, double p, double v, AxisScratch& s) {
  const int n = ax.n;
  const double tol_u = 1e-10 * box.half;
  bool clipped_before = false;
  for (int k = 0; k < n; ++k) {
    double w = -(ax.kp[k] * p + ax.kv[k] * v);
    const int8_t a = w > box.hi ? 1 : (w < box.lo ? -1 : 0);
    if (a == 0 && clipped_before && TailPlan(ax, k, p, v, box.center, s) <= box.half + tol_u) {
      std::fill(s.act.begin() + k, s.act.begin() + n, int8_t{0});
      return;
    }
    clipped_before = a != 0;
    if (a != 0) w = a > 0 ? box.hi : box.lo;
    s.act[k] = a;
    p += ax.dt * v + ax.b1 * w;
    v += ax.b2 * w;
  }
}

struct AxisResult {
  double u0 = 0;
  bool constrained = false;
};

// Solves one axis. `warm` (size n or null) is the previous solve's final active set; on return s.act holds
// this solve's. On an error (the solver did not converge) *out is the best feasible iterate.
Status SolveAxis(const Axis& ax, const Box& box, double p0, double v0, AxisScratch& s, const int8_t* warm,
                 int* iterations, AxisResult* out) {
  const int n = ax.n;
  const double ap = std::abs(p0), av = std::abs(v0);
  const bool walls_clear = !ax.walls || ax.m0_max * ap + ax.m1_max * av <= ax.pos_bound;
  // The plan's |w_k| is at most l0_max |p0| + l1_max |v0|; inside [-r, r] with r = half - |center| it is in the box.
  if (walls_clear && ax.l0_max * ap + ax.l1_max * av <= box.half - std::abs(box.center)) {
    std::fill(s.act.begin(), s.act.begin() + n, int8_t{0});
    *out = {-(ax.kp[0] * p0 + ax.kv[0] * v0), false};
    return Status::Ok();
  }
  AxisResult& res = *out;
  res = {};
  if (TailPlan(ax, 0, p0, v0, box.center, s) <= box.half * (1 + 1e-10)) {
    std::fill(s.act.begin(), s.act.begin() + n, int8_t{0});
  } else {
    // Receding horizon: the previous plan's step k + 1 is this plan's step k. That guess is near exact along a
    // closed loop and poor after a jump (a new episode), so it gets only a few iterations before the cold start.
    bool settled = false;
    if (warm != nullptr && std::any_of(warm, warm + n, [](int8_t a) { return a != 0; })) {
      std::copy(warm + 1, warm + n, s.act.begin());
      s.act[n - 1] = warm[n - 1];
      settled = RunPdas(ax, box, p0, v0, s, kWarmPdasIterations, iterations);
    }
    if (!settled) {
      ClippedRolloutGuess(ax, box, p0, v0, s);
      settled = RunPdas(ax, box, p0, v0, s, kMaxPdasIterations, iterations) ||
                SolvePrimalActiveSet(ax, box, p0, v0, s, iterations);
    }
    if (!settled) {
      for (int k = 0; k < n; ++k) s.u[k] = std::clamp(s.u[k], box.lo, box.hi);
      res = {s.u[0], true};
      return Status::Error("input-box active set did not converge");
    }
    res.constrained = std::any_of(s.act.begin(), s.act.begin() + n, [](int8_t a) { return a != 0; });
  }
  res.u0 = s.u[0];
  if (!ax.walls) return Status::Ok();

  Positions(ax, p0, v0, s);
  auto inside = [&](const double* lo, const double* hi) {
    for (int k = 0; k < n; ++k)
      if (s.pos[k] > hi[k] + 1e-10 || s.pos[k] < lo[k] - 1e-10) return false;
    return true;
  };
  std::fill(s.lo.begin(), s.lo.begin() + n, -ax.pos_bound);
  std::fill(s.hi.begin(), s.hi.begin() + n, ax.pos_bound);
  if (inside(s.lo.data(), s.hi.data())) return Status::Ok();
  // Where even full braking (every coefficient of p_{k+1} in w is positive, so all inputs at box.lo give the least
  // p_{k+1} and all at box.hi the greatest) leaves the floor, move the wall.
  for (int k = 0; k < n; ++k) {
    const double t = (k + 1) * ax.dt, coast = p0 + t * v0, reach = 0.5 * t * t * ax.b2 / ax.dt;
    s.hi[k] = std::max(ax.pos_bound, coast + reach * box.lo + kWallRelaxMarginM);
    s.lo[k] = std::min(-ax.pos_bound, coast + reach * box.hi - kWallRelaxMarginM);
  }
  if (inside(s.lo.data(), s.hi.data())) return Status::Ok();
  DenseQp qp(ax, box, p0, v0, s);
  Status status = qp.Solve(iterations);
  if (!status.ok()) {
    // Only when the platform cannot stop (a box without 0) can walls on both sides bind in one horizon. Then the
    // walls are moved out past a plan inside the box, which makes the QP feasible: brake as hard as the box allows
    // while moving, and once the rate has turned, push with the least input against the drift.
    double p = p0, v = v0;
    for (int k = 0; k < n; ++k) {
      const double w = v < 0 ? box.hi : (v > 0 ? box.lo : std::clamp(0.0, box.lo, box.hi));
      p += ax.dt * v + ax.b1 * w;
      v += ax.b2 * w;
      s.hi[k] = std::max(s.hi[k], p + kWallRelaxMarginM);
      s.lo[k] = std::min(s.lo[k], p - kWallRelaxMarginM);
    }
    const Status moved = DenseQp(ax, box, p0, v0, s).Solve(iterations);
    status = moved.ok() ? moved
                        : Status::Error(status.message() + "; with the walls moved past the braking plan: " +
                                        moved.message());
  }
  const auto x = s.x.head(n);
  const double tol_u = 1e-9 * box.half;
  for (int k = 0; k < n; ++k) s.act[k] = x[k] >= box.hi - tol_u ? 1 : (x[k] <= box.lo + tol_u ? -1 : 0);
  res = {status.ok() ? x[0] : std::clamp(res.u0, box.lo, box.hi), true};
  return status;
}

}  // namespace

struct MpcReference::Impl {
  Model model;
  std::array<Axis, kAxes> axes;
  Workspace warm_workspace;
  std::array<std::vector<int8_t>, kAxes> warm_act;

  // Plans the net input v = w + d in the box [-ub + d, ub + d] and reports w = v - d.
  Status Solve(const State& s_in, const Disturbance& d, MpcSolution* out, Workspace& ws, bool warm) {
    if (!s_in.allFinite()) return Status::Error("MpcReference: state is not finite");
    if (!d.allFinite())
      return Status::Error("MpcReference: disturbance is not finite (expected lab-frame Fx, Fy in N and M in N m)");
    State s = s_in;
    s[kTheta] = WrapAngle(s[kTheta]);
    static constexpr int kPos[kAxes] = {kX, kY, kTheta}, kVel[kAxes] = {kVx, kVy, kOmega};
    Wrench u;
    bool ok = true;
    std::string why;  // of the last axis that failed
    out->constrained = false;
    out->disturbance_beyond_box = false;
    out->iterations = 0;
    for (int a = 0; a < kAxes; ++a) {
      auto& scratch = ws.axes[a];
      const Box box = ShiftedBox(axes[a].ub, d[a]);
      out->disturbance_beyond_box |= std::abs(d[a]) >= axes[a].ub;
      AxisResult r;
      const Status axis = SolveAxis(axes[a], box, s[kPos[a]], s[kVel[a]], scratch,
                                    warm ? warm_act[a].data() : nullptr, &out->iterations, &r);
      u[a] = r.u0;
      out->constrained |= r.constrained;
      if (!axis.ok()) ok = false, why = axis.message();
      if (warm) std::copy(scratch.act.begin(), scratch.act.begin() + model.horizon, warm_act[a].begin());
    }
    // The physical input, and the derivative under the net input (u here): the disturbance accelerates too.
    Wrench w = u - d;
    // u is inside [-ub + d, ub + d]; the subtraction's rounding must not take w out of [-ub, ub].
    for (int a = 0; a < kAxes; ++a)
      if (d[a] != 0) w[a] = std::clamp(w[a], -axes[a].ub, axes[a].ub);
    out->input_lab = w;
    const double c = std::cos(s[kTheta]), sn = std::sin(s[kTheta]);
    out->input_body << c * w[0] + sn * w[1], -sn * w[0] + c * w[1], w[2];
    out->derivative << s[kVx], s[kVy], u[0] * model.b(kVx, 0) / model.step_s, u[1] * model.b(kVy, 1) / model.step_s,
        s[kOmega], u[2] * model.b(kOmega, 2) / model.step_s;
    if (!ok) return Status::Error("MpcReference: " + why);
    return Status::Ok();
  }
};

MpcReference::MpcReference(const pb::ExperimentConfig& config) : impl_(std::make_unique<Impl>()) {
  const auto& mpc = config.mpc();
  const auto& platform = config.platform();
  auto require = [](bool ok, const std::string& what) {
    if (!ok) throw std::invalid_argument("MpcReference: " + what);
  };
  // The tail plans take O(N^2) memory; config validation allows the same range.
  require(mpc.horizon_steps() > 0 && mpc.horizon_steps() <= 1000, "mpc.horizon_steps must be in [1, 1000]");
  require(mpc.step_s() > 0, "mpc.step_s must be > 0");
  require(mpc.state_weight_size() == 6,
          "mpc.state_weight must have 6 entries, got " + std::to_string(mpc.state_weight_size()));
  require(mpc.input_weight_size() == 3,
          "mpc.input_weight must have 3 entries, got " + std::to_string(mpc.input_weight_size()));
  for (double w : mpc.state_weight()) require(w >= 0 && std::isfinite(w), "mpc.state_weight entries must be >= 0");
  for (double w : mpc.input_weight()) require(w > 0 && std::isfinite(w), "mpc.input_weight entries must be > 0");
  require(platform.mass_kg() > 0, "platform.mass_kg must be > 0");
  require(platform.inertia_kgm2() > 0, "platform.inertia_kgm2 must be > 0");
  require(config.limits().force_n() > 0, "limits.force_n must be > 0");
  require(config.limits().torque_nm() > 0, "limits.torque_nm must be > 0");
  const bool scaled = mpc.units() == pb::MpcParams::SCALED;
  require(scaled || mpc.units() == pb::MpcParams::SI_LITERAL, "mpc.units must be SCALED or SI_LITERAL");
  if (scaled)
    require(mpc.position_scale_m() > 0 && mpc.velocity_scale_mps() > 0 && mpc.attitude_scale_deg() > 0 &&
                mpc.rate_scale_degps() > 0,
            "mpc.position_scale_m, velocity_scale_mps, attitude_scale_deg and rate_scale_degps must be > 0");

  Model& m = impl_->model;
  m.horizon = static_cast<int>(mpc.horizon_steps());
  m.step_s = mpc.step_s();
  const double dt = m.step_s;
  const double inertia[kAxes] = {platform.mass_kg(), platform.mass_kg(), platform.inertia_kgm2()};
  m.a.setIdentity();
  m.b.setZero();
  static constexpr int kPos[kAxes] = {kX, kY, kTheta}, kVel[kAxes] = {kVx, kVy, kOmega};
  for (int a = 0; a < kAxes; ++a) {
    m.a(kPos[a], kVel[a]) = dt;
    m.b(kPos[a], a) = dt * dt / (2 * inertia[a]);
    m.b(kVel[a], a) = dt / inertia[a];
  }
  m.input_bound << config.limits().force_n() / std::sqrt(2.0), config.limits().force_n() / std::sqrt(2.0),
      config.limits().torque_nm();
  Eigen::Matrix<double, 6, 1> state_scale = Eigen::Matrix<double, 6, 1>::Ones();
  Eigen::Vector3d input_scale = Eigen::Vector3d::Ones();
  if (scaled) {
    state_scale << mpc.position_scale_m(), mpc.position_scale_m(), mpc.velocity_scale_mps(), mpc.velocity_scale_mps(),
        DegToRad(mpc.attitude_scale_deg()), DegToRad(mpc.rate_scale_degps());
    input_scale = m.input_bound;
  }
  for (int i = 0; i < 6; ++i) m.state_weight[i] = mpc.state_weight(i) / (state_scale[i] * state_scale[i]);
  for (int j = 0; j < 3; ++j) m.input_weight[j] = mpc.input_weight(j) / (input_scale[j] * input_scale[j]);
  if (mpc.walls()) {
    require(mpc.floor_x_m() / 2 > platform.radius_m() && mpc.floor_y_m() / 2 > platform.radius_m(),
            "mpc.floor_x_m and floor_y_m must exceed the platform's diameter when walls are on");
    m.position_bound << mpc.floor_x_m() / 2 - platform.radius_m(), mpc.floor_y_m() / 2 - platform.radius_m();
  } else {
    m.position_bound.setConstant(kInf);
  }

  for (int a = 0; a < kAxes; ++a) {
    Axis& ax = impl_->axes[a];
    ax.n = m.horizon;
    ax.dt = dt;
    ax.b1 = m.b(kPos[a], a);
    ax.b2 = m.b(kVel[a], a);
    ax.qp = m.state_weight[kPos[a]];
    ax.qv = m.state_weight[kVel[a]];
    ax.r = m.input_weight[a];
    ax.ub = m.input_bound[a];
    ax.walls = mpc.walls() && a < 2;
    ax.pos_bound = a < 2 ? m.position_bound[a] : kInf;
    BuildAxis(ax);
    impl_->warm_act[a].assign(m.horizon, 0);
  }
  impl_->warm_workspace.Reserve(m.horizon, mpc.walls());
}

MpcReference::~MpcReference() = default;
MpcReference::MpcReference(MpcReference&&) noexcept = default;
MpcReference& MpcReference::operator=(MpcReference&&) noexcept = default;

Status MpcReference::Solve(const State& s, MpcSolution* out) const { return Solve(s, Disturbance::Zero(), out); }

Status MpcReference::SolveWarm(const State& s, MpcSolution* out) { return SolveWarm(s, Disturbance::Zero(), out); }

Status MpcReference::Solve(const State& s, const Disturbance& d, MpcSolution* out) const {
  thread_local Workspace ws;
  ws.Reserve(impl_->model.horizon, impl_->axes[0].walls);
  return impl_->Solve(s, d, out, ws, /*warm=*/false);
}

Status MpcReference::SolveWarm(const State& s, const Disturbance& d, MpcSolution* out) {
  return impl_->Solve(s, d, out, impl_->warm_workspace, /*warm=*/true);
}

const MpcReference::Model& MpcReference::model() const { return impl_->model; }

}  // namespace zerog
