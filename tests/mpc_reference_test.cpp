#include "common/mpc_reference.h"

#include <gtest/gtest.h>

#include <Eigen/Cholesky>
#include <Eigen/Dense>
#include <algorithm>
#include <cmath>
#include <limits>
#include <numbers>
#include <random>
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

// Uniform draws from the training distribution (design.md): |x|, |y| <= 1 m, |v| <= 0.1 m/s, |theta| <= 45 deg,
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
struct DenseQp {
  int n = 0;                 // horizon
  MatrixXd phi, gamma;       // stacked s_{k+1} = phi s_0 + gamma U
  MatrixXd h;                // half Hessian
  VectorXd g;                // half linear term
  VectorXd lo, hi;           // input box
  Eigen::Vector2d wall;      // |x|, |y| bound
  Weights w;
  Eigen::Matrix<double, 6, 6> a, ac;
  Eigen::Matrix<double, 6, 3> b, bc;
  State s0;
};

DenseQp BuildDenseQp(const pb::ExperimentConfig& config, const State& s) {
  DenseQp qp;
  const int n = static_cast<int>(config.mpc().horizon_steps());
  qp.n = n;
  qp.w = WeightsOf(config);
  ZeroOrderHold(config, &qp.a, &qp.b);
  ContinuousModel(config, &qp.ac, &qp.bc);
  qp.s0 = s;
  qp.s0[kTheta] = std::remainder(s[kTheta], 2 * std::numbers::pi);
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
  qp.g = qp.gamma.transpose() * (q.asDiagonal() * (qp.phi * qp.s0));
  qp.lo = -qp.w.bound.replicate(n, 1);
  qp.hi = qp.w.bound.replicate(n, 1);
  const auto& mpc = config.mpc();
  const double radius = config.platform().radius_m();
  qp.wall << mpc.floor_x_m() / 2 - radius, mpc.floor_y_m() / 2 - radius;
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
  const VectorXd free = qp.phi * qp.s0;
  c->resize(4 * n, 3 * n);
  d->resize(4 * n);
  for (int k = 0; k < n; ++k)
    for (int axis = 0; axis < 2; ++axis) {
      const int row = 6 * k + axis;
      c->row(4 * k + 2 * axis) = qp.gamma.row(row);
      (*d)[4 * k + 2 * axis] = qp.wall[axis] - free[row];
      c->row(4 * k + 2 * axis + 1) = -qp.gamma.row(row);
      (*d)[4 * k + 2 * axis + 1] = qp.wall[axis] + free[row];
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
    if (stationarity > 1e-9 * g_scale) return false;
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
  const State deriv = qp.ac * qp.s0 + qp.bc * u0;
  for (int i = 0; i < 6; ++i)
    EXPECT_NEAR(sol.derivative[i], deriv[i], rel * (std::abs(deriv[i]) + (qp.bc.row(i) * qp.w.bound).norm()))
        << "state " << index << " derivative " << i;
}

MpcSolution SolveOrFail(const MpcReference& mpc, const State& s) {
  MpcSolution sol;
  std::string error;
  EXPECT_TRUE(mpc.Solve(s, &sol, &error)) << error;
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
  std::string error;
  ASSERT_TRUE(mpc.Solve(s, &sol, &error)) << error;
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
    std::string error;
    ASSERT_TRUE(warm.SolveWarm(s, &b, &error)) << error;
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
    std::string error;
    ASSERT_TRUE(warm.SolveWarm(-s, &mirrored, &error)) << error;
    ASSERT_TRUE(warm.SolveWarm(s, &sol, &error)) << error;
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
    std::string error;
    for (double c : {1.3, 1.2, 1.1, 1.05, 1.0}) {
      State t = s;
      t.head<4>() *= c;
      ASSERT_TRUE(warm.SolveWarm(t, &sol, &error)) << error;
    }
    ExpectMatches(qp, u, sol, 1e-6, index++);
  }
}

// design.md: read in SI units the paper's weights ask for about 8 mN from 1 m away (an independent numpy solve).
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
  std::string error;
  EXPECT_FALSE(mpc.Solve(s, &sol, &error));
  EXPECT_NE(error.find("not finite"), std::string::npos) << error;
}

}  // namespace
}  // namespace zerog
