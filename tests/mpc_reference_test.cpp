#include "common/mpc_reference.h"

#include <gtest/gtest.h>

#include <Eigen/Cholesky>
#include <Eigen/Dense>
#include <algorithm>
#include <cmath>
#include <filesystem>
#include <iostream>
#include <limits>
#include <numbers>
#include <random>
#include <sstream>
#include <stdexcept>
#include <string>
#include <vector>

#include "tests/test_util.h"

namespace zerog {
namespace {

using Eigen::MatrixXd;
using Eigen::VectorXd;

pb::ExperimentConfig StressConfig() {
  auto config = testing::PaperConfig();
  for (int j = 0; j < 3; ++j) config.mutable_mpc()->set_input_weight(j, 10);
  return config;
}

// Walls on, with a lazy MPC (high input weight, soft position scale) so that it drifts into a wall unless the
// wall stops it. The MPC fields are pinned here, not taken from the paper config's tuning.
pb::ExperimentConfig WallsConfig() {
  auto config = testing::PaperConfig();
  auto& mpc = *config.mutable_mpc();
  mpc.set_horizon_steps(100);
  mpc.set_step_s(0.1);
  mpc.set_units(pb::MpcParams::SCALED);
  mpc.set_position_scale_m(0.05);
  mpc.set_velocity_scale_mps(0.1);
  mpc.set_attitude_scale_deg(5);
  mpc.set_rate_scale_degps(10);
  const double state_weight[6] = {1, 1, 100, 100, 1, 100};
  for (int i = 0; i < 6; ++i) mpc.set_state_weight(i, state_weight[i]);
  for (int j = 0; j < 3; ++j) mpc.set_input_weight(j, 1e5);
  mpc.set_walls(true);
  mpc.set_floor_x_m(5);
  mpc.set_floor_y_m(3);
  config.mutable_platform()->set_radius_m(0.31);
  return config;
}

// Uniform draws from the training distribution (deploy/configs/paper.pbtxt): |x|, |y| <= 1 m, |v| <= 0.1 m/s, |theta| <= 45 deg,
// |omega| <= 5 deg/s.
std::vector<State> TrainingStates(int count, unsigned seed) {
  std::mt19937_64 rng(seed);
  std::uniform_real_distribution<double> u(-1, 1);
  std::vector<State> states;
  for (int i = 0; i < count; ++i) {
    State s;
    s << u(rng), u(rng), 0.1 * u(rng), 0.1 * u(rng), DegToRad(45) * u(rng), DegToRad(5) * u(rng);
    states.push_back(s);
  }
  return states;
}

// The SI weights, read from the config here rather than from the solver's model.
struct Weights {
  Eigen::Matrix<double, 6, 1> state;
  Eigen::Vector3d input, bound;
};
Weights WeightsOf(const pb::ExperimentConfig& config) {
  const auto& mpc = config.mpc();
  Weights w;
  const double f = config.limits().force_n() / std::sqrt(2.0);
  w.bound << f, f, config.limits().torque_nm();
  Eigen::Matrix<double, 6, 1> scale = Eigen::Matrix<double, 6, 1>::Ones();
  Eigen::Vector3d input_scale = Eigen::Vector3d::Ones();
  if (mpc.units() == pb::MpcParams::SCALED) {
    const double deg = std::numbers::pi / 180;
    scale << mpc.position_scale_m(), mpc.position_scale_m(), mpc.velocity_scale_mps(), mpc.velocity_scale_mps(),
        mpc.attitude_scale_deg() * deg, mpc.rate_scale_degps() * deg;
    input_scale = w.bound;
  }
  for (int i = 0; i < 6; ++i) w.state[i] = mpc.state_weight(i) / (scale[i] * scale[i]);
  for (int j = 0; j < 3; ++j) w.input[j] = mpc.input_weight(j) / (input_scale[j] * input_scale[j]);
  return w;
}

// The continuous nominal model s' = Ac s + Bc u (lab-frame input).
void ContinuousModel(const pb::ExperimentConfig& config, Eigen::Matrix<double, 6, 6>* ac,
                     Eigen::Matrix<double, 6, 3>* bc) {
  const double mass = config.platform().mass_kg(), inertia = config.platform().inertia_kgm2();
  ac->setZero();
  (*ac)(kX, kVx) = (*ac)(kY, kVy) = (*ac)(kTheta, kOmega) = 1;
  bc->setZero();
  (*bc)(kVx, 0) = (*bc)(kVy, 1) = 1 / mass;
  (*bc)(kOmega, 2) = 1 / inertia;
}

// Zero-order hold by the series of exp([Ac Bc; 0 0] dt), summed well past where it stops changing.
void ZeroOrderHold(const pb::ExperimentConfig& config, Eigen::Matrix<double, 6, 6>* a, Eigen::Matrix<double, 6, 3>* b) {
  Eigen::Matrix<double, 6, 6> ac;
  Eigen::Matrix<double, 6, 3> bc;
  ContinuousModel(config, &ac, &bc);
  Eigen::Matrix<double, 9, 9> m = Eigen::Matrix<double, 9, 9>::Zero();
  m.topLeftCorner<6, 6>() = ac;
  m.topRightCorner<6, 3>() = bc;
  const double dt = config.mpc().step_s();
  Eigen::Matrix<double, 9, 9> term = Eigen::Matrix<double, 9, 9>::Identity(), sum = term;
  for (int i = 1; i < 30; ++i) {
    term = term * m * dt / i;
    sum += term;
  }
  *a = sum.topLeftCorner<6, 6>();
  *b = sum.topRightCorner<6, 3>();
}

// The condensed QP of eq. (9) on the full coupled 6-state model: J = U'HU + 2 g'U + const over U = [u_0; ...].
// With a disturbance d (the offset-free MPC) it is written in the physical input itself, as the model reads:
// s_{k+1} = A s_k + B (u_k + d), stage cost ||s_{k+1}||^2_Q + ||u_k + d||^2_R, box |u_k| <= bound.
struct DenseQp {
  int n = 0;                 // horizon
  MatrixXd phi, gamma;       // stacked s_{k+1} = phi s_0 + gamma U
  MatrixXd h;                // half Hessian
  VectorXd g;                // half linear term
  VectorXd lo, hi;           // input box
  Eigen::Vector2d wall;      // |x|, |y| bound
  MatrixXd wall_lo, wall_hi; // n x 2: the walls per step, -wall and wall unless a test moves them
  Weights w;
  Eigen::Matrix<double, 6, 6> a, ac;
  Eigen::Matrix<double, 6, 3> b, bc;
  State s0;
  Eigen::Vector3d d = Eigen::Vector3d::Zero();
  VectorXd free;             // the stacked states with U = 0: phi s0 + gamma [d; d; ...]
};

DenseQp BuildDenseQp(const pb::ExperimentConfig& config, const State& s,
                     const Eigen::Vector3d& d = Eigen::Vector3d::Zero()) {
  DenseQp qp;
  const int n = static_cast<int>(config.mpc().horizon_steps());
  qp.n = n;
  qp.w = WeightsOf(config);
  ZeroOrderHold(config, &qp.a, &qp.b);
  ContinuousModel(config, &qp.ac, &qp.bc);
  qp.s0 = s;
  qp.s0[kTheta] = std::remainder(s[kTheta], 2 * std::numbers::pi);
  qp.d = d;
  qp.phi = MatrixXd::Zero(6 * n, 6);
  qp.gamma = MatrixXd::Zero(6 * n, 3 * n);
  Eigen::Matrix<double, 6, 6> ak = qp.a;
  for (int k = 0; k < n; ++k) {
    qp.phi.block<6, 6>(6 * k, 0) = ak;
    ak = qp.a * ak;
  }
  for (int k = 0; k < n; ++k) {
    Eigen::Matrix<double, 6, 3> blk = qp.b;
    for (int j = k; j >= 0; --j) {
      qp.gamma.block<6, 3>(6 * k, 3 * j) = blk;
      blk = qp.a * blk;
    }
  }
  VectorXd q(6 * n), r(3 * n);
  for (int k = 0; k < n; ++k) {
    q.segment<6>(6 * k) = qp.w.state;
    r.segment<3>(3 * k) = qp.w.input;
  }
  qp.h = qp.gamma.transpose() * q.asDiagonal() * qp.gamma;
  qp.h.diagonal() += r;
  const VectorXd dd = d.replicate(n, 1);
  qp.free = qp.phi * qp.s0 + qp.gamma * dd;
  qp.g = qp.gamma.transpose() * (q.asDiagonal() * qp.free) + r.cwiseProduct(dd);
  qp.lo = -qp.w.bound.replicate(n, 1);
  qp.hi = qp.w.bound.replicate(n, 1);
  const auto& mpc = config.mpc();
  const double radius = config.platform().radius_m();
  qp.wall << mpc.floor_x_m() / 2 - radius, mpc.floor_y_m() / 2 - radius;
  qp.wall_hi = qp.wall.transpose().replicate(n, 1);
  qp.wall_lo = -qp.wall_hi;
  return qp;
}

VectorXd SolveUnconstrained(const DenseQp& qp) { return qp.h.llt().solve(-qp.g); }

bool InsideBox(const DenseQp& qp, const VectorXd& u, double tol = 1e-9) {
  return ((u - qp.hi).array() <= tol).all() && ((qp.lo - u).array() <= tol).all();
}

// Textbook primal active-set method (Nocedal & Wright, alg. 16.3) for the box, from the clipped unconstrained
// optimum. Each working set's equality problem is solved densely on the free inputs.
VectorXd SolveBoxActiveSet(const DenseQp& qp, int* active_count) {
  const int m = static_cast<int>(qp.g.size());
  VectorXd u = SolveUnconstrained(qp).cwiseMax(qp.lo).cwiseMin(qp.hi);
  std::vector<int> state(m);  // 0 free, +1 upper, -1 lower
  for (int i = 0; i < m; ++i) state[i] = u[i] >= qp.hi[i] ? 1 : (u[i] <= qp.lo[i] ? -1 : 0);
  for (int it = 0; it < 10 * m; ++it) {
    std::vector<int> free;
    for (int i = 0; i < m; ++i)
      if (state[i] == 0) free.push_back(i);
    const int nf = static_cast<int>(free.size());
    MatrixXd hff(nf, nf);
    VectorXd rhs(nf);
    VectorXd fixed_u = VectorXd::Zero(m);
    for (int i = 0; i < m; ++i)
      if (state[i] != 0) fixed_u[i] = u[i];
    const VectorXd fixed_part = qp.h * fixed_u;
    for (int a = 0; a < nf; ++a) {
      rhs[a] = -(qp.g[free[a]] + fixed_part[free[a]]);
      for (int c = 0; c < nf; ++c) hff(a, c) = qp.h(free[a], free[c]);
    }
    const VectorXd uf = hff.llt().solve(rhs);
    VectorXd target = u;
    for (int a = 0; a < nf; ++a) target[free[a]] = uf[a];
    const VectorXd step = target - u;
    double alpha = 1;
    int block = -1;
    for (int i : free) {
      if (step[i] > 0 && u[i] + step[i] > qp.hi[i] && (qp.hi[i] - u[i]) / step[i] < alpha)
        alpha = (qp.hi[i] - u[i]) / step[i], block = i;
      if (step[i] < 0 && u[i] + step[i] < qp.lo[i] && (qp.lo[i] - u[i]) / step[i] < alpha)
        alpha = (qp.lo[i] - u[i]) / step[i], block = i;
    }
    u += alpha * step;
    if (block >= 0) {
      state[block] = step[block] > 0 ? 1 : -1;
      u[block] = state[block] > 0 ? qp.hi[block] : qp.lo[block];
      continue;
    }
    const VectorXd grad = qp.h * u + qp.g;
    int worst = -1;
    double worst_value = -1e-9 * grad.cwiseAbs().maxCoeff();
    for (int i = 0; i < m; ++i) {
      const double multiplier = -state[i] * grad[i];  // must be >= 0 on a bound
      if (state[i] != 0 && multiplier < worst_value) worst_value = multiplier, worst = i;
    }
    if (worst < 0) {
      *active_count = static_cast<int>(std::count_if(state.begin(), state.end(), [](int s) { return s != 0; }));
      return u;
    }
    state[worst] = 0;
  }
  ADD_FAILURE() << "reference active set did not converge";
  return u;
}

// The walls as rows C U <= d: x_{k+1} <= wall_x, -x_{k+1} <= wall_x, and the same for y.
void WallRows(const DenseQp& qp, MatrixXd* c, VectorXd* d) {
  const int n = qp.n;
  const VectorXd& free = qp.free;
  c->resize(4 * n, 3 * n);
  d->resize(4 * n);
  for (int k = 0; k < n; ++k)
    for (int axis = 0; axis < 2; ++axis) {
      const int row = 6 * k + axis;
      c->row(4 * k + 2 * axis) = qp.gamma.row(row);
      (*d)[4 * k + 2 * axis] = qp.wall_hi(k, axis) - free[row];
      c->row(4 * k + 2 * axis + 1) = -qp.gamma.row(row);
      (*d)[4 * k + 2 * axis + 1] = -qp.wall_lo(k, axis) + free[row];
    }
}

// Box and walls together: a primal-dual interior point (Mehrotra predictor-corrector) finds the active set, then
// the equality problem on that set is solved exactly and checked against KKT (feasible, stationary, multipliers
// >= 0). The interior point alone stalls near 1e-10 here: its normal equations get too ill-conditioned.
bool SolveWithWalls(const DenseQp& qp, VectorXd* u, VectorXd* wall_multipliers) {
  MatrixXd cw;
  VectorXd dw;
  WallRows(qp, &cw, &dw);
  const int m = static_cast<int>(qp.g.size()), nw = static_cast<int>(dw.size());
  MatrixXd c(2 * m + nw, m);
  VectorXd d(2 * m + nw);
  c << MatrixXd::Identity(m, m), -MatrixXd::Identity(m, m), cw;
  d << qp.hi, -qp.lo, dw;
  const int nc = static_cast<int>(d.size());
  const double g_scale = 1 + qp.g.lpNorm<Eigen::Infinity>();
  VectorXd x = VectorXd::Zero(m), s = (d - c * x).cwiseMax(1.0), lambda = VectorXd::Ones(nc);
  bool converged = false;
  for (int it = 0; it < 60 && !converged; ++it) {
    const VectorXd rd = qp.h * x + qp.g + c.transpose() * lambda;
    const VectorXd rp = c * x + s - d;
    const double mu = s.dot(lambda) / nc;
    converged = rd.lpNorm<Eigen::Infinity>() < 1e-8 * g_scale && rp.lpNorm<Eigen::Infinity>() < 1e-9 && mu < 1e-8;
    if (converged) break;
    const VectorXd dd = lambda.cwiseQuotient(s);
    // C'DC: the box rows add a diagonal; only the wall rows are dense.
    MatrixXd k = qp.h;
    k.diagonal() += dd.head(m) + dd.segment(m, m);
    k.noalias() += cw.transpose() * dd.tail(nw).asDiagonal() * cw;
    const Eigen::LLT<MatrixXd> llt(k);
    auto newton = [&](const VectorXd& rc, VectorXd* dx, VectorXd* ds, VectorXd* dl) {
      *dx = llt.solve(-rd - c.transpose() * (dd.cwiseProduct(rp) - rc.cwiseQuotient(s)));
      *dl = dd.cwiseProduct(c * *dx + rp) - rc.cwiseQuotient(s);
      *ds = -(rc + s.cwiseProduct(*dl)).cwiseQuotient(lambda);
    };
    auto max_step = [](const VectorXd& v, const VectorXd& dv) {
      double a = 1;
      for (Eigen::Index i = 0; i < v.size(); ++i)
        if (dv[i] < 0) a = std::min(a, -v[i] / dv[i]);
      return a;
    };
    VectorXd dx, ds, dl;
    newton(s.cwiseProduct(lambda), &dx, &ds, &dl);
    const double a_aff = std::min(max_step(s, ds), max_step(lambda, dl));
    const double mu_aff = (s + a_aff * ds).dot(lambda + a_aff * dl) / nc;
    const double sigma = std::pow(mu_aff / mu, 3);
    const VectorXd rc = s.cwiseProduct(lambda) + ds.cwiseProduct(dl) - VectorXd::Constant(nc, sigma * mu);
    newton(rc, &dx, &ds, &dl);
    const double a = 0.995 * std::min(max_step(s, ds), max_step(lambda, dl));
    x += a * dx;
    s += a * ds;
    lambda += a * dl;
  }
  // Near a wall's flat peak several steps are within micrometres of it, so the interior point's guess of the
  // active set may be off by a few: refine by adding the most violated and dropping the most negative. The
  // final KKT check is the certificate, however well the interior point converged.
  std::vector<int> active;
  for (int i = 0; i < nc; ++i)
    if (lambda[i] > s[i]) active.push_back(i);
  for (int refine = 0; refine < 50; ++refine) {
    // Constraint rows scaled to the Hessian's size, so the KKT matrix is balanced for LU.
    const int na = static_cast<int>(active.size());
    const double h_scale = qp.h.diagonal().maxCoeff();
    MatrixXd kkt = MatrixXd::Zero(m + na, m + na);
    VectorXd rhs(m + na), row_scale(na);
    kkt.topLeftCorner(m, m) = qp.h;
    rhs.head(m) = -qp.g;
    for (int a = 0; a < na; ++a) {
      row_scale[a] = h_scale / c.row(active[a]).norm();
      kkt.block(m + a, 0, 1, m) = row_scale[a] * c.row(active[a]);
      kkt.block(0, m + a, m, 1) = row_scale[a] * c.row(active[a]).transpose();
      rhs[m + a] = row_scale[a] * d[active[a]];
    }
    const VectorXd sol = kkt.partialPivLu().solve(rhs);
    *u = sol.head(m);
    VectorXd multipliers = VectorXd::Zero(nc);
    for (int a = 0; a < na; ++a) multipliers[active[a]] = row_scale[a] * sol[m + a];
    Eigen::Index most_violated, most_negative;
    const double violation = (c * *u - d).maxCoeff(&most_violated);
    const double min_multiplier = multipliers.minCoeff(&most_negative);
    const double stationarity = (qp.h * *u + qp.g + c.transpose() * multipliers).lpNorm<Eigen::Infinity>();
    if (!u->allFinite() || !(stationarity <= 1e-9 * g_scale)) return false;  // an infeasible QP diverges to NaN
    if (min_multiplier < -1e-9 * g_scale) {
      active.erase(std::find(active.begin(), active.end(), static_cast<int>(most_negative)));
    } else if (violation > 1e-10) {
      if (std::find(active.begin(), active.end(), static_cast<int>(most_violated)) != active.end()) return false;
      active.push_back(static_cast<int>(most_violated));
    } else {
      *wall_multipliers = multipliers.tail(nw);
      return true;
    }
  }
  return false;
}

// Checks u*_0 and the derivative against the reference's first input, to `rel` of the input box.
void ExpectMatches(const DenseQp& qp, const VectorXd& u_ref, const MpcSolution& sol, double rel, int index) {
  const Eigen::Vector3d u0 = u_ref.head<3>();
  for (int j = 0; j < 3; ++j)
    EXPECT_NEAR(sol.input_lab[j], u0[j], rel * qp.w.bound[j]) << "state " << index << " input " << j;
  const State deriv = qp.ac * qp.s0 + qp.bc * (u0 + qp.d);
  for (int i = 0; i < 6; ++i)
    EXPECT_NEAR(sol.derivative[i], deriv[i], rel * (std::abs(deriv[i]) + (qp.bc.row(i) * qp.w.bound).norm()))
        << "state " << index << " derivative " << i;
}

MpcSolution SolveOrFail(const MpcReference& mpc, const State& s) {
  MpcSolution sol;
  const Status status = mpc.Solve(s, &sol);
  EXPECT_TRUE(status.ok()) << status.message();
  return sol;
}

TEST(MpcReference, DiscreteModelIsTheExactZeroOrderHoldOfThreeDoubleIntegrators) {
  const auto config = testing::PaperConfig();
  const MpcReference mpc(config);
  const auto& m = mpc.model();
  const double dt = config.mpc().step_s();
  const double inertia[3] = {config.platform().mass_kg(), config.platform().mass_kg(), config.platform().inertia_kgm2()};
  const int pos[3] = {kX, kY, kTheta}, vel[3] = {kVx, kVy, kOmega};
  Eigen::Matrix<double, 6, 6> a = Eigen::Matrix<double, 6, 6>::Identity();
  Eigen::Matrix<double, 6, 3> b = Eigen::Matrix<double, 6, 3>::Zero();
  for (int i = 0; i < 3; ++i) {
    a(pos[i], vel[i]) = dt;                     // [1 dt; 0 1]
    b(pos[i], i) = dt * dt / (2 * inertia[i]);  // [dt^2 / 2m; dt / m]
    b(vel[i], i) = dt / inertia[i];
  }
  EXPECT_LT((m.a - a).cwiseAbs().maxCoeff(), 1e-15);
  EXPECT_LT((m.b - b).cwiseAbs().maxCoeff(), 1e-15);
  // The series the dense reference uses agrees with the closed form.
  Eigen::Matrix<double, 6, 6> a_series;
  Eigen::Matrix<double, 6, 3> b_series;
  ZeroOrderHold(config, &a_series, &b_series);
  EXPECT_LT((a_series - a).cwiseAbs().maxCoeff(), 1e-15);
  EXPECT_LT((b_series - b).cwiseAbs().maxCoeff(), 1e-15);
  EXPECT_EQ(m.horizon, static_cast<int>(config.mpc().horizon_steps()));
  EXPECT_EQ(m.step_s, dt);
  // The lab-frame box: any rotation of it into the body frame stays inside the body-frame force limits.
  EXPECT_NEAR(m.input_bound[0], config.limits().force_n() / std::sqrt(2.0), 1e-15);
  EXPECT_NEAR(m.input_bound[1], config.limits().force_n() / std::sqrt(2.0), 1e-15);
  EXPECT_EQ(m.input_bound[2], config.limits().torque_nm());
  EXPECT_TRUE(std::isinf(m.position_bound[0]) && std::isinf(m.position_bound[1]));
}

TEST(MpcReference, MatchesDenseSolveWhenInputBoundsAreInactive) {
  const auto config = testing::PaperConfig();
  const MpcReference mpc(config);
  int index = 0;
  for (State s : TrainingStates(20, 11)) {
    // The unconstrained plan is linear in s_0: shrink s_0 until the plan uses at most 90 % of the box.
    DenseQp qp = BuildDenseQp(config, s);
    const double use = (SolveUnconstrained(qp).array() / qp.hi.array()).abs().maxCoeff();
    if (use > 0.9) {
      s *= 0.9 / use;
      qp = BuildDenseQp(config, s);
    }
    const VectorXd u = SolveUnconstrained(qp);
    ASSERT_TRUE(InsideBox(qp, u));
    const MpcSolution sol = SolveOrFail(mpc, s);
    EXPECT_FALSE(sol.constrained) << index;
    EXPECT_EQ(sol.iterations, 0) << index;
    ExpectMatches(qp, u, sol, 1e-6, index++);
  }
}

TEST(MpcReference, MatchesDenseSolveAtThePaperConfigOnTheTrainingDistribution) {
  const auto config = testing::PaperConfig();
  const MpcReference mpc(config);
  int index = 0;
  for (const State& s : TrainingStates(20, 10)) {
    const DenseQp qp = BuildDenseQp(config, s);
    int active = 0;
    const VectorXd u = SolveBoxActiveSet(qp, &active);
    const MpcSolution sol = SolveOrFail(mpc, s);
    EXPECT_EQ(sol.constrained, active > 0) << index;
    ExpectMatches(qp, u, sol, 1e-6, index++);
  }
}

TEST(MpcReference, MatchesDenseSolveWhenInputBoundsAreActive) {
  const auto config = StressConfig();
  const MpcReference mpc(config);
  int constrained = 0, index = 0;
  for (const State& s : TrainingStates(20, 12)) {
    const DenseQp qp = BuildDenseQp(config, s);
    int active = 0;
    const VectorXd u = SolveBoxActiveSet(qp, &active);
    ASSERT_TRUE(InsideBox(qp, u));
    const MpcSolution sol = SolveOrFail(mpc, s);
    EXPECT_EQ(sol.constrained, active > 0) << index;
    constrained += active > 0;
    ExpectMatches(qp, u, sol, 1e-6, index++);
  }
  EXPECT_GE(constrained, 10);
}

// With rho = 1 the box is active on most of the horizon and PDAS cycles on about a quarter of the axes; the
// primal active-set fallback must still land on the exact optimum.
TEST(MpcReference, MatchesDenseSolveWhenTheInputWeightIsTiny) {
  auto config = StressConfig();
  for (int j = 0; j < 3; ++j) config.mutable_mpc()->set_input_weight(j, 1);
  const MpcReference mpc(config);
  int index = 0;
  for (const State& s : TrainingStates(12, 19)) {
    const DenseQp qp = BuildDenseQp(config, s);
    int active = 0;
    const VectorXd u = SolveBoxActiveSet(qp, &active);
    const MpcSolution sol = SolveOrFail(mpc, s);
    EXPECT_TRUE(sol.constrained) << index;
    ExpectMatches(qp, u, sol, 1e-6, index++);
  }
}

// States just inside a wall, moving toward it: |x| in [1.8, 2.1] m (wall at 2.19 m) or |y| in [0.8, 1.1] m
// (wall at 1.19 m), at 0.05 to 0.15 m/s.
std::vector<State> StatesNearAWall(int count, unsigned seed) {
  std::mt19937_64 rng(seed);
  std::uniform_real_distribution<double> u(-1, 1);
  std::vector<State> states;
  for (int i = 0; i < count; ++i) {
    State s;
    s << 0.5 * u(rng), 0.5 * u(rng), 0.02 * u(rng), 0.02 * u(rng), DegToRad(20) * u(rng), 0;
    const int axis = i % 2;
    const double sign = (i / 2) % 2 == 0 ? 1 : -1;
    s[axis] = sign * ((axis == 0 ? 1.8 : 0.8) + 0.15 * (1 + u(rng)));
    s[axis + 2] = sign * (0.1 + 0.05 * u(rng));
    states.push_back(s);
  }
  return states;
}

TEST(MpcReference, MatchesDenseSolveWhenAWallIsActive) {
  const auto config = WallsConfig();
  const MpcReference mpc(config);
  EXPECT_NEAR(mpc.model().position_bound[0], 2.5 - 0.31, 1e-12);
  EXPECT_NEAR(mpc.model().position_bound[1], 1.5 - 0.31, 1e-12);
  int wall_active = 0, index = 0;
  for (const State& s : StatesNearAWall(8, 13)) {
    const DenseQp qp = BuildDenseQp(config, s);
    VectorXd u, wall_multipliers;
    ASSERT_TRUE(SolveWithWalls(qp, &u, &wall_multipliers)) << index;
    // The reference is feasible and meets KKT (checked inside); is a wall active?
    MatrixXd c;
    VectorXd d;
    WallRows(qp, &c, &d);
    ASSERT_TRUE(InsideBox(qp, u, 1e-9));
    ASSERT_LE((c * u - d).maxCoeff(), 1e-9);
    const bool active = wall_multipliers.maxCoeff() > 1e-6;
    wall_active += active;
    const MpcSolution sol = SolveOrFail(mpc, s);
    if (active) {
      EXPECT_TRUE(sol.constrained) << index;
    }
    ExpectMatches(qp, u, sol, 1e-6, index++);
  }
  EXPECT_GE(wall_active, 6);
}

// Runs the MPC as the controller of its own nominal model.
std::vector<State> ClosedLoop(const MpcReference& mpc, State s, int steps) {
  std::vector<State> states{s};
  for (int k = 0; k < steps; ++k) {
    const MpcSolution sol = SolveOrFail(mpc, s);
    s = mpc.model().a * s + mpc.model().b * sol.input_lab;
    states.push_back(s);
  }
  return states;
}

TEST(MpcReference, WallsKeepTheNominalPlatformOnTheFloorInClosedLoop) {
  auto config = WallsConfig();
  State s;
  s << 1.9, -0.9, 0.12, -0.1, 0.3, 0;
  const double bound_x = 2.5 - 0.31, bound_y = 1.5 - 0.31;
  auto max_abs = [](const std::vector<State>& states, int i) {
    double m = 0;
    for (const State& t : states) m = std::max(m, std::abs(t[i]));
    return m;
  };
  const auto with_walls = ClosedLoop(MpcReference(config), s, 300);
  EXPECT_LE(max_abs(with_walls, kX), bound_x + 1e-9);
  EXPECT_LE(max_abs(with_walls, kY), bound_y + 1e-9);
  // Without the walls the same lazy MPC runs into both.
  config.mutable_mpc()->set_walls(false);
  const auto without = ClosedLoop(MpcReference(config), s, 300);
  EXPECT_GT(max_abs(without, kX), bound_x);
  EXPECT_GT(max_abs(without, kY), bound_y);
}

TEST(MpcReference, BrakesFullyWhenTheWallCannotBeAvoided) {
  const MpcReference mpc(WallsConfig());
  State s;
  s << 2.1, 0, 0.3, 0, 0, 0;  // stopping takes 0.3^2 / (2 * 0.707 / 5.32) = 0.34 m; the wall is 0.09 m away
  MpcSolution sol;
  const Status status = mpc.Solve(s, &sol);
  ASSERT_TRUE(status.ok()) << status.message();
  EXPECT_TRUE(sol.constrained);
  EXPECT_NEAR(sol.input_lab[0], -mpc.model().input_bound[0], 1e-3 * mpc.model().input_bound[0]);
}

TEST(MpcReference, RotatesTheLabForceIntoTheBodyFrame) {
  const MpcReference mpc(testing::PaperConfig());
  State s;
  s << 0.6, -0.3, 0.02, 0.01, std::numbers::pi / 2, 0;
  const MpcSolution sol = SolveOrFail(mpc, s);
  ASSERT_GT(sol.input_lab.head<2>().cwiseAbs().minCoeff(), 0.01);
  // Body x points along lab y at theta = 90 deg, body y along lab -x.
  EXPECT_NEAR(sol.input_body[0], sol.input_lab[1], 1e-12);
  EXPECT_NEAR(sol.input_body[1], -sol.input_lab[0], 1e-12);
  EXPECT_EQ(sol.input_body[2], sol.input_lab[2]);
  s[kTheta] = 0;
  const MpcSolution at_zero = SolveOrFail(mpc, s);
  EXPECT_NEAR((at_zero.input_body - at_zero.input_lab).norm(), 0, 1e-15);
}

TEST(MpcReference, WrapsTheAttitudeBeforeSolving) {
  const MpcReference mpc(StressConfig());
  State s;
  s << 0.3, -0.2, 0.05, -0.02, 3.0, 0.05;
  const MpcSolution base = SolveOrFail(mpc, s);
  for (double turns : {1.0, -1.0, 3.0}) {
    State t = s;
    t[kTheta] += turns * 2 * std::numbers::pi;
    const MpcSolution sol = SolveOrFail(mpc, t);
    EXPECT_NEAR((sol.input_lab - base.input_lab).norm(), 0, 1e-9) << turns;
    EXPECT_NEAR((sol.input_body - base.input_body).norm(), 0, 1e-9) << turns;
    EXPECT_NEAR((sol.derivative - base.derivative).norm(), 0, 1e-9) << turns;
  }
  // 3 rad turns back toward 0; unwrapped, 3 - 2 pi would turn the other way.
  EXPECT_LT(base.input_lab[2], 0);
}

TEST(MpcReference, ScaledWeightsEqualLiteralWeightsDividedByTheScales) {
  const auto scaled = StressConfig();
  auto literal = scaled;
  auto& mpc = *literal.mutable_mpc();
  mpc.set_units(pb::MpcParams::SI_LITERAL);
  const double deg = std::numbers::pi / 180;
  const double scale[6] = {mpc.position_scale_m(),         mpc.position_scale_m(),
                           mpc.velocity_scale_mps(),       mpc.velocity_scale_mps(),
                           mpc.attitude_scale_deg() * deg, mpc.rate_scale_degps() * deg};
  const double limit[3] = {scaled.limits().force_n() / std::sqrt(2.0), scaled.limits().force_n() / std::sqrt(2.0),
                           scaled.limits().torque_nm()};
  for (int i = 0; i < 6; ++i) mpc.set_state_weight(i, mpc.state_weight(i) / (scale[i] * scale[i]));
  for (int j = 0; j < 3; ++j) mpc.set_input_weight(j, mpc.input_weight(j) / (limit[j] * limit[j]));
  const MpcReference a(scaled), b(literal);
  const auto& ma = a.model();
  const auto& mb = b.model();
  EXPECT_LT(((ma.state_weight - mb.state_weight).array() / mb.state_weight.array()).abs().maxCoeff(), 1e-14);
  EXPECT_LT(((ma.input_weight - mb.input_weight).array() / mb.input_weight.array()).abs().maxCoeff(), 1e-14);
  int constrained = 0;
  for (const State& s : TrainingStates(10, 14)) {
    const MpcSolution sa = SolveOrFail(a, s), sb = SolveOrFail(b, s);
    EXPECT_NEAR((sa.input_lab - sb.input_lab).norm(), 0, 1e-9);
    constrained += sa.constrained;
  }
  EXPECT_GT(constrained, 0);
}

TEST(MpcReference, SolveWarmMatchesSolveAlongAClosedLoopAndOnFreshStates) {
  const auto config = StressConfig();
  const MpcReference cold(config);
  MpcReference warm(config);
  std::vector<State> states = ClosedLoop(cold, TrainingStates(1, 15)[0], 100);
  for (const State& s : TrainingStates(20, 16)) states.push_back(s);
  int index = 0;
  for (const State& s : states) {
    const MpcSolution a = SolveOrFail(cold, s);
    MpcSolution b;
    const Status status = warm.SolveWarm(s, &b);
    ASSERT_TRUE(status.ok()) << status.message();
    EXPECT_NEAR((a.input_lab - b.input_lab).norm(), 0, 1e-9) << index;
    EXPECT_NEAR((a.derivative - b.derivative).norm(), 0, 1e-9) << index;
    EXPECT_EQ(a.constrained, b.constrained) << index;
    ++index;
  }
}

// The mirrored state's active set is this one's with every sign flipped: the worst warm start there is, so
// every bound has to move by its multiplier's sign.
TEST(MpcReference, SolveWarmRecoversFromTheOppositeActiveSet) {
  const auto config = StressConfig();
  MpcReference warm(config);
  int index = 0;
  for (const State& s : TrainingStates(10, 17)) {
    const DenseQp qp = BuildDenseQp(config, s);
    int active = 0;
    const VectorXd u = SolveBoxActiveSet(qp, &active);
    MpcSolution mirrored, sol;
    Status status = warm.SolveWarm(-s, &mirrored);
    ASSERT_TRUE(status.ok()) << status.message();
    status = warm.SolveWarm(s, &sol);
    ASSERT_TRUE(status.ok()) << status.message();
    EXPECT_GT(sol.iterations, 0) << index;
    ExpectMatches(qp, u, sol, 1e-6, index++);
  }
}

// Warm starts from a slightly larger state: the bounds at the ends of the saturated runs are then held with
// small wrong-sign multipliers, which only the exact gradient releases.
TEST(MpcReference, SolveWarmReleasesBoundsWithSmallWrongSignMultipliers) {
  const auto config = StressConfig();
  MpcReference warm(config);
  int index = 0;
  for (const State& s : TrainingStates(10, 18)) {
    const DenseQp qp = BuildDenseQp(config, s);
    int active = 0;
    const VectorXd u = SolveBoxActiveSet(qp, &active);
    MpcSolution sol;
    for (double c : {1.3, 1.2, 1.1, 1.05, 1.0}) {
      State t = s;
      t.head<4>() *= c;
      const Status status = warm.SolveWarm(t, &sol);
      ASSERT_TRUE(status.ok()) << status.message();
    }
    ExpectMatches(qp, u, sol, 1e-6, index++);
  }
}

// Read in SI units the paper's weights ask for about 8 mN from 1 m away (an independent numpy solve).
// For a double integrator the infinite-horizon LQR asks for sqrt(q_x / r) newtons per metre whatever the mass;
// the 10 s horizon asks for less when it is shorter than the closed loop's time constant (SI: about 13 s), and
// about as much when it is longer (SCALED: a few seconds), unless that is more than the box.
TEST(MpcReference, LiteralSiWeightsAskForMillinewtonsFromAMetreAway) {
  auto literal = testing::PaperConfig();
  literal.mutable_mpc()->set_units(pb::MpcParams::SI_LITERAL);
  const auto scaled = testing::PaperConfig();
  State s = State::Zero();
  s[kX] = 1;
  const double f_literal = std::abs(SolveOrFail(MpcReference(literal), s).input_lab[0]);
  const double f_scaled = std::abs(SolveOrFail(MpcReference(scaled), s).input_lab[0]);
  const Weights wl = WeightsOf(literal), ws = WeightsOf(scaled);
  const double lqr_literal = std::sqrt(wl.state[kX] / wl.input[0]), lqr_scaled = std::sqrt(ws.state[kX] / ws.input[0]);
  EXPECT_GT(f_literal, 0.004);  // 8 mN within a factor of 2
  EXPECT_LT(f_literal, 0.016);
  EXPECT_LT(f_literal, lqr_literal);
  const double expected = std::min(lqr_scaled, ws.bound[0]);  // or the box, if it asks for more
  EXPECT_NEAR(f_scaled, expected, 0.25 * expected);
  EXPECT_GT(f_scaled, 10 * f_literal);
}

TEST(MpcReference, RejectsAConfigWithoutAHorizonOrWeights) {
  auto expect_message = [](const pb::ExperimentConfig& config, const std::string& field) {
    try {
      MpcReference mpc(config);
      ADD_FAILURE() << "no exception for " << field;
    } catch (const std::invalid_argument& e) {
      EXPECT_NE(std::string(e.what()).find(field), std::string::npos) << e.what();
    }
  };
  auto config = testing::PaperConfig();
  config.mutable_mpc()->set_horizon_steps(0);
  expect_message(config, "mpc.horizon_steps");
  config = testing::PaperConfig();
  config.mutable_mpc()->clear_state_weight();
  expect_message(config, "mpc.state_weight");
  config = testing::PaperConfig();
  config.mutable_mpc()->clear_input_weight();
  expect_message(config, "mpc.input_weight");
}

TEST(MpcReference, ReportsANonFiniteStateInsteadOfSolving) {
  const MpcReference mpc(testing::PaperConfig());
  State s = State::Zero();
  s[kVx] = std::numeric_limits<double>::quiet_NaN();
  MpcSolution sol;
  const Status status = mpc.Solve(s, &sol);
  EXPECT_FALSE(status.ok());
  EXPECT_NE(status.message().find("not finite"), std::string::npos) << status.message();
}

// --- Offset-free MPC: the disturbance as a known input -----------------------------------------------------

// A constant lab-frame force and torque of the size a floor tilt of a few milliradians gives (m g sin(beta)).
const Disturbance kTiltForce(0.25, -0.15, 0.02);

MpcSolution SolveOrFail(const MpcReference& mpc, const State& s, const Disturbance& d) {
  MpcSolution sol;
  const Status status = mpc.Solve(s, d, &sol);
  EXPECT_TRUE(status.ok()) << status.message();
  return sol;
}

void ExpectBitIdentical(const MpcSolution& a, const MpcSolution& b, int index) {
  for (int j = 0; j < 3; ++j) {
    EXPECT_EQ(a.input_lab[j], b.input_lab[j]) << "state " << index << " input " << j;
    EXPECT_EQ(a.input_body[j], b.input_body[j]) << "state " << index << " input " << j;
  }
  for (int i = 0; i < 6; ++i) EXPECT_EQ(a.derivative[i], b.derivative[i]) << "state " << index << " derivative " << i;
  EXPECT_EQ(a.constrained, b.constrained) << index;
  EXPECT_EQ(a.iterations, b.iterations) << index;
  EXPECT_FALSE(b.disturbance_beyond_box) << index;
}

TEST(MpcReference, OffsetFreeWithZeroDisturbanceIsBitIdenticalToThePlainMpc) {
  const Disturbance zero = Disturbance::Zero();
  for (const auto& config : {testing::PaperConfig(), StressConfig(), WallsConfig()}) {
    const MpcReference mpc(config);
    std::vector<State> states = TrainingStates(40, 20);
    for (const State& s : StatesNearAWall(8, 21)) states.push_back(s);
    for (const State& s : ClosedLoop(mpc, TrainingStates(1, 22)[0], 60)) states.push_back(s);
    MpcReference warm_plain(config), warm_zero(config);
    int index = 0, constrained = 0;
    for (const State& s : states) {
      MpcSolution plain, with_zero, warm_a, warm_b;
      Status status = mpc.Solve(s, &plain);
      ASSERT_TRUE(status.ok()) << status.message();
      status = mpc.Solve(s, zero, &with_zero);
      ASSERT_TRUE(status.ok()) << status.message();
      ExpectBitIdentical(plain, with_zero, index);
      status = warm_plain.SolveWarm(s, &warm_a);
      ASSERT_TRUE(status.ok()) << status.message();
      status = warm_zero.SolveWarm(s, zero, &warm_b);
      ASSERT_TRUE(status.ok()) << status.message();
      ExpectBitIdentical(warm_a, warm_b, index);
      constrained += plain.constrained;
      ++index;
    }
    EXPECT_GT(constrained, 0);  // the active-set paths are compared too, not only the fast path
  }
}

// The paper config (inputs mostly free) and the stress config (box active in most solves), cold and warm
// (SolveWarm along the same list, so its warm start is the previous state's active set).
TEST(MpcReference, OffsetFreeMatchesDenseSolveWithADisturbance) {
  for (const auto& config : {testing::PaperConfig(), StressConfig()}) {
    const MpcReference mpc(config);
    MpcReference warm(config);
    int constrained = 0, index = 0;
    for (const State& s : TrainingStates(20, 23)) {
      const DenseQp qp = BuildDenseQp(config, s, kTiltForce);
      int active = 0;
      const VectorXd u = SolveBoxActiveSet(qp, &active);
      ASSERT_TRUE(InsideBox(qp, u));
      const MpcSolution sol = SolveOrFail(mpc, s, kTiltForce);
      EXPECT_EQ(sol.constrained, active > 0) << index;
      EXPECT_FALSE(sol.disturbance_beyond_box);
      constrained += active > 0;
      ExpectMatches(qp, u, sol, 1e-6, index);
      MpcSolution warm_sol;
      const Status status = warm.SolveWarm(s, kTiltForce, &warm_sol);
      ASSERT_TRUE(status.ok()) << status.message();
      ExpectMatches(qp, u, warm_sol, 1e-6, index++);
    }
    EXPECT_GE(constrained, 5);
  }
}

// Shrunk toward the origin until the unconstrained plan (which holds -d near the origin) uses at most 90 % of the
// box: the fast paths must take these, and agree with the dense solve.
TEST(MpcReference, OffsetFreeMatchesDenseSolveWhenInputBoundsAreInactive) {
  const auto config = testing::PaperConfig();
  const MpcReference mpc(config);
  int index = 0;
  for (State s : TrainingStates(20, 24)) {
    DenseQp qp = BuildDenseQp(config, s, kTiltForce);
    for (int shrink = 0; shrink < 40; ++shrink) {
      if ((SolveUnconstrained(qp).array() / qp.hi.array()).abs().maxCoeff() <= 0.9) break;
      s *= 0.8;
      qp = BuildDenseQp(config, s, kTiltForce);
    }
    const VectorXd u = SolveUnconstrained(qp);
    ASSERT_LE((u.array() / qp.hi.array()).abs().maxCoeff(), 0.9) << index;
    const MpcSolution sol = SolveOrFail(mpc, s, kTiltForce);
    EXPECT_FALSE(sol.constrained) << index;
    EXPECT_EQ(sol.iterations, 0) << index;
    ExpectMatches(qp, u, sol, 1e-6, index++);
  }
}

// A disturbance opposite the direction of travel toward a wall, and one along it.
TEST(MpcReference, OffsetFreeMatchesDenseSolveWhenAWallIsActive) {
  const auto config = WallsConfig();
  const MpcReference mpc(config);
  int wall_active = 0, index = 0;
  for (const State& s : StatesNearAWall(8, 25)) {
    for (const double sign : {1.0, -1.0}) {
      const Disturbance d = sign * kTiltForce;
      const DenseQp qp = BuildDenseQp(config, s, d);
      VectorXd u, wall_multipliers;
      ASSERT_TRUE(SolveWithWalls(qp, &u, &wall_multipliers)) << index;
      ASSERT_TRUE(InsideBox(qp, u, 1e-9));
      const bool active = wall_multipliers.maxCoeff() > 1e-6;
      wall_active += active;
      const MpcSolution sol = SolveOrFail(mpc, s, d);
      if (active) {
        EXPECT_TRUE(sol.constrained) << index;
      }
      ExpectMatches(qp, u, sol, 1e-6, index++);
    }
  }
  EXPECT_GE(wall_active, 8);
}

// tests/peers/mpc_lsq_peer.py: SciPy's bounded least squares (BVLS) on the condensed QP, with its own model
// (expm) and its own KKT check, run as a real process. Returns per state: w_0 and the number of active inputs.
struct PeerAnswer {
  Eigen::Vector3d w0;
  int active = 0;
};
std::vector<PeerAnswer> SolveWithScipy(const pb::ExperimentConfig& config, const std::vector<State>& states,
                                       const std::vector<Disturbance>& ds) {
  const std::string dir = testing::TempDir("mpc_lsq");
  const Weights w = WeightsOf(config);
  std::ostringstream in;
  in.precision(17);
  in << config.platform().mass_kg() << ' ' << config.platform().inertia_kgm2() << ' ' << config.mpc().step_s() << ' '
     << config.mpc().horizon_steps() << '\n'
     << w.state.transpose() << '\n'
     << w.input.transpose() << '\n'
     << w.bound.transpose() << '\n'
     << states.size() << '\n';
  for (std::size_t i = 0; i < states.size(); ++i) {
    State s = states[i];
    s[kTheta] = std::remainder(s[kTheta], 2 * std::numbers::pi);
    in << s.transpose() << ' ' << ds[i].transpose() << '\n';
  }
  const std::string in_path = testing::WriteText(dir, "in.txt", in.str()), out_path = dir + "/out.txt";
  const auto run = testing::Shell("/usr/bin/python3 " + std::string(ZEROG_SOURCE_DIR) +
                                  "/tests/peers/mpc_lsq_peer.py " + in_path + " " + out_path);
  EXPECT_EQ(run.code, 0) << run.out;
  std::istringstream out(testing::ReadText(out_path));
  std::filesystem::remove_all(dir);
  std::vector<PeerAnswer> answers;
  for (std::size_t i = 0; i < states.size(); ++i) {
    int status = 0;
    double kkt = 1;
    PeerAnswer a;
    if (!(out >> status >> a.w0[0] >> a.w0[1] >> a.w0[2] >> a.active >> kkt)) {
      ADD_FAILURE() << "peer answered " << answers.size() << " of " << states.size() << " states: " << run.out;
      break;
    }
    EXPECT_GT(status, 0) << "state " << i;  // SciPy's own convergence
    EXPECT_LT(kkt, 1e-9) << "state " << i;  // and the peer's KKT check of its answer
    answers.push_back(a);
  }
  return answers;
}

TEST(MpcReference, OffsetFreeMatchesScipyBoundedLeastSquares) {
  for (const auto& config : {testing::PaperConfig(), StressConfig()}) {
    const MpcReference mpc(config);
    const Eigen::Vector3d bound = WeightsOf(config).bound;
    std::vector<State> states;
    std::vector<Disturbance> ds;
    // BVLS takes about a second per state where the box is partly active (the stress config): fewer of those.
    const bool stress = config.mpc().input_weight(0) != testing::PaperConfig().mpc().input_weight(0);
    for (const State& s : TrainingStates(stress ? 4 : 6, 26)) {
      for (const Disturbance& d : {kTiltForce, Disturbance(-0.4, 0.3, -0.1), Disturbance(1.0, -2.0, 0.6)}) {
        states.push_back(s);
        ds.push_back(d);
      }
    }
    const std::vector<PeerAnswer> peer = SolveWithScipy(config, states, ds);
    ASSERT_EQ(peer.size(), states.size());
    int constrained = 0, free = 0;
    for (std::size_t i = 0; i < states.size(); ++i) {
      const MpcSolution sol = SolveOrFail(mpc, states[i], ds[i]);
      for (int j = 0; j < 3; ++j) EXPECT_NEAR(sol.input_lab[j], peer[i].w0[j], 1e-6 * bound[j]) << i << " " << j;
      EXPECT_EQ(sol.constrained, peer[i].active > 0) << i;
      constrained += peer[i].active > 0;
      free += peer[i].active == 0;
    }
    EXPECT_GT(constrained, 0);
    if (!stress) {
      EXPECT_GT(free, 0);
    }
  }
}

// The nominal model pushed by a constant force: s_{k+1} = A s_k + B (u_k + d), u_k the MPC's physical input.
std::vector<State> DisturbedLoop(const MpcReference& mpc, State s, const Disturbance& push, const Disturbance& d_plan,
                                 int steps) {
  std::vector<State> states{s};
  for (int k = 0; k < steps; ++k) {
    const MpcSolution sol = SolveOrFail(mpc, s, d_plan);
    s = mpc.model().a * s + mpc.model().b * (sol.input_lab + push);
    states.push_back(s);
  }
  return states;
}

TEST(MpcReference, OffsetFreeMpcSettlesAtZeroUnderAConstantForceWhereThePlainMpcDoesNot) {
  const auto config = testing::PaperConfig();
  const MpcReference mpc(config);
  State s;
  s << 0.6, -0.4, 0.05, 0.02, 0.3, 0;
  const int steps = 3000;  // 300 s
  const auto plain = DisturbedLoop(mpc, s, kTiltForce, Disturbance::Zero(), steps);
  const auto offset_free = DisturbedLoop(mpc, s, kTiltForce, kTiltForce, steps);
  const State& end_plain = plain.back();
  const State& end_free = offset_free.back();
  // Both have settled: the last 10 s moved neither by more than a nanometre (or nanoradian).
  for (const auto* loop : {&plain, &offset_free})
    EXPECT_LT(((*loop)[steps] - (*loop)[steps - 100]).cwiseAbs().maxCoeff(), 1e-9);
  // The plain MPC holds where its feedback balances d: an offset along d on every axis.
  const double offset[3] = {end_plain[kX], end_plain[kY], end_plain[kTheta]};
  std::cout << "plain MPC's offset under d = " << kTiltForce.transpose() << ": x " << offset[0] << " m, y "
            << offset[1] << " m, theta " << offset[2] << " rad\n";
  for (int j = 0; j < 3; ++j) {
    EXPECT_GT(std::abs(offset[j]), 1e-3) << j;
    EXPECT_GT(offset[j] * kTiltForce[j], 0) << j;
  }
  // The offset-free one at the origin.
  std::cout << "offset-free MPC's largest |state| after 300 s: " << end_free.cwiseAbs().maxCoeff() << "\n";
  EXPECT_LT(end_free.cwiseAbs().maxCoeff(), 1e-6) << end_free.transpose();
  // It holds the platform with the input that cancels d, and its derivative (with d in it) is the realized one.
  const MpcSolution hold = SolveOrFail(mpc, end_free, kTiltForce);
  EXPECT_NEAR((hold.input_lab + kTiltForce).norm(), 0, 1e-6);
  EXPECT_LT(hold.derivative.cwiseAbs().maxCoeff(), 1e-6);
}

// The estimate ramps to the true force over the first 3 s, as an estimator's would; the warm solver follows the
// same loop as the cold one, then fresh states.
TEST(MpcReference, OffsetFreeSolveWarmMatchesSolveAlongAClosedLoop) {
  const auto config = StressConfig();
  const MpcReference cold(config);
  MpcReference warm(config);
  State s = TrainingStates(1, 27)[0];
  int constrained = 0;
  for (int k = 0; k < 150; ++k) {
    const Disturbance d_hat = std::min(1.0, k / 30.0) * kTiltForce;
    const MpcSolution a = SolveOrFail(cold, s, d_hat);
    MpcSolution b;
    const Status status = warm.SolveWarm(s, d_hat, &b);
    ASSERT_TRUE(status.ok()) << status.message();
    EXPECT_NEAR((a.input_lab - b.input_lab).norm(), 0, 1e-9) << k;
    EXPECT_NEAR((a.derivative - b.derivative).norm(), 0, 1e-9) << k;
    EXPECT_EQ(a.constrained, b.constrained) << k;
    constrained += a.constrained;
    s = cold.model().a * s + cold.model().b * (a.input_lab + kTiltForce);
  }
  EXPECT_GT(constrained, 10);
  int index = 0;
  for (const State& t : TrainingStates(20, 28)) {
    const MpcSolution a = SolveOrFail(cold, t, -kTiltForce);
    MpcSolution b;
    const Status status = warm.SolveWarm(t, -kTiltForce, &b);
    ASSERT_TRUE(status.ok()) << status.message();
    EXPECT_NEAR((a.input_lab - b.input_lab).norm(), 0, 1e-9) << index++;
  }
}

// |d| at or beyond the box: no input cancels it, the box in the net input no longer holds 0, and the plan is the
// exact optimum of that QP (pushing back as the box allows), flagged, inside the physical box.
TEST(MpcReference, OffsetFreeWithADisturbanceBeyondTheBoxPushesBackAsTheBoxAllows) {
  const auto config = StressConfig();
  const MpcReference mpc(config);
  MpcReference warm(config);
  const Eigen::Vector3d bound = mpc.model().input_bound;
  int index = 0;
  for (const Disturbance& d : {Disturbance(1.0, -2.0, 0.6), Disturbance(bound[0], 0, -bound[2]),
                               Disturbance(50, -50, 10)}) {
    for (const State& s : TrainingStates(6, 29)) {
      const DenseQp qp = BuildDenseQp(config, s, d);
      int active = 0;
      const VectorXd u = SolveBoxActiveSet(qp, &active);
      MpcSolution sol, warm_sol;
      Status status = mpc.Solve(s, d, &sol);
      ASSERT_TRUE(status.ok()) << status.message();
      status = warm.SolveWarm(s, d, &warm_sol);
      ASSERT_TRUE(status.ok()) << status.message();
      EXPECT_TRUE(sol.disturbance_beyond_box) << index;
      EXPECT_TRUE(sol.constrained) << index;
      EXPECT_TRUE(sol.input_lab.allFinite() && sol.derivative.allFinite()) << index;
      EXPECT_TRUE((sol.input_lab.cwiseAbs().array() <= bound.array()).all()) << sol.input_lab;
      ExpectMatches(qp, u, sol, 1e-6, index);
      ExpectMatches(qp, u, warm_sol, 1e-6, index++);
    }
  }
  // Far beyond the box every axis pushes back fully against d.
  const MpcSolution sol = SolveOrFail(mpc, State::Zero(), Disturbance(50, -50, 10));
  EXPECT_LT((sol.input_lab - Eigen::Vector3d(-bound[0], bound[1], -bound[2])).norm(), 1e-12) << sol.input_lab;
  // One axis beyond is flagged; all within is not.
  EXPECT_TRUE(SolveOrFail(mpc, State::Zero(), Disturbance(0, 0, 1.1 * bound[2])).disturbance_beyond_box);
  EXPECT_FALSE(SolveOrFail(mpc, State::Zero(), Disturbance(0.99 * bound[0], 0, 0)).disturbance_beyond_box);
}

// With walls, a disturbance beyond the box: the platform cannot stop, and within the 10 s horizon it reaches a
// wall whatever it does. The walls move out to just past where pushing fully away from them reaches (computed here
// from the dense model), which leaves the plan almost no freedom before that step: its first input on that axis
// pushes away from the wall as hard as the box allows. (The dense reference cannot certify those QPs: the moved
// walls sit 1 um from the box's vertex, where its KKT systems are singular.) Every solve succeeds, inside the box.
// Here the wall that cannot be avoided is the one d drives the platform into; the next test has one behind d.
TEST(MpcReference, OffsetFreeWithWallsAndADisturbanceBeyondTheBoxPushesAwayFromTheWallItCannotAvoid) {
  const auto config = WallsConfig();
  const MpcReference mpc(config);
  const Eigen::Vector3d bound = mpc.model().input_bound;
  int index = 0, checked = 0;
  for (const State& s : StatesNearAWall(8, 30)) {
    for (const double scale : {1.5, -1.5, 4.0, -4.0}) {
      const Disturbance d = scale * bound.cwiseProduct(Eigen::Vector3d(1, 1, 0.5));
      MpcSolution sol;
      const Status status = mpc.Solve(s, d, &sol);
      ASSERT_TRUE(status.ok()) << index << ": " << status.message();
      EXPECT_TRUE(sol.disturbance_beyond_box);
      EXPECT_TRUE(sol.constrained);
      EXPECT_TRUE((sol.input_lab.cwiseAbs().array() <= bound.array()).all()) << sol.input_lab;
      const DenseQp qp = BuildDenseQp(config, s, d);
      const VectorXd all_low = qp.free - qp.gamma * bound.replicate(qp.n, 1);
      const VectorXd all_high = qp.free + qp.gamma * bound.replicate(qp.n, 1);
      for (int axis = 0; axis < 2; ++axis) {
        bool past_high = false, past_low = false;  // even pushing fully away, it leaves the floor there
        for (int k = 0; k < qp.n; ++k) {
          past_high |= all_low[6 * k + axis] > qp.wall[axis];
          past_low |= all_high[6 * k + axis] < -qp.wall[axis];
        }
        if (past_high == past_low) continue;  // both: the next test's case
        const double away = past_high ? -bound[axis] : bound[axis];
        EXPECT_NEAR(sol.input_lab[axis], away, 1e-3 * bound[axis]) << index << " axis " << axis;
        ++checked;
      }
      ++index;
    }
  }
  EXPECT_GE(checked, index);  // at least one axis of every state
}

// Heading for the -x wall, 4 cm away at 0.5 m/s, while d pushes toward +x with 4 times the box: even pushing with
// d at full force the platform reaches the -x wall, and d then carries it into the +x wall within the horizon.
// Walls on both sides bind; the plan brakes from the wall it is about to hit, as hard as the box allows.
TEST(MpcReference, OffsetFreeBrakesFromTheNearWallWhenADisturbanceBeyondTheBoxDrivesItIntoBoth) {
  const MpcReference mpc(WallsConfig());
  const double ub = mpc.model().input_bound[0];
  State s;
  s << -2.15, 0, -0.5, 0, 0, 0;
  const Disturbance d(4 * ub, 0, 0);
  MpcSolution sol;
  Status status = mpc.Solve(s, d, &sol);
  ASSERT_TRUE(status.ok()) << status.message();
  EXPECT_TRUE(sol.disturbance_beyond_box);
  EXPECT_TRUE(sol.constrained);
  EXPECT_NEAR(sol.input_lab[0], ub, 1e-3 * ub);
  EXPECT_LE(std::abs(sol.input_lab[0]), ub);
  // The same state without the disturbance: only the -x wall, braking fully too.
  status = mpc.Solve(s, &sol);
  ASSERT_TRUE(status.ok()) << status.message();
  EXPECT_NEAR(sol.input_lab[0], ub, 1e-3 * ub);
}

TEST(MpcReference, ReportsANonFiniteDisturbanceInsteadOfSolving) {
  const MpcReference mpc(testing::PaperConfig());
  MpcReference warm(testing::PaperConfig());
  const State s = State::Zero();
  for (const double bad : {std::numeric_limits<double>::quiet_NaN(), std::numeric_limits<double>::infinity()}) {
    for (int j = 0; j < 3; ++j) {
      Disturbance d = kTiltForce;
      d[j] = bad;
      MpcSolution sol;
      Status status = mpc.Solve(s, d, &sol);
      EXPECT_FALSE(status.ok());
      EXPECT_NE(status.message().find("disturbance is not finite"), std::string::npos) << status.message();
      status = warm.SolveWarm(s, d, &sol);
      EXPECT_FALSE(status.ok());
      EXPECT_NE(status.message().find("disturbance is not finite"), std::string::npos) << status.message();
    }
  }
}

}  // namespace
}  // namespace zerog
