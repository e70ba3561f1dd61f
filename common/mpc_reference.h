// MPC reference of eq. (9): the nominal model's optimal input and predicted state derivative.
//
// Discrete form: s_{k+1} = A s_k + B u_k, the exact zero-order hold of three decoupled double
// integrators (x, y, theta) at step_s with nominal mass and inertia; u is the lab-frame force and the torque.
//   J = sum_{k=0}^{N-1} ||s_{k+1} - s_d||^2_Omega + ||u_k||^2_rho,  s_0 = current state (theta wrapped), s_d = 0,
//   subject to |u_k| <= input box (lab frame: |F_x|, |F_y| <= force_n / sqrt(2), |M| <= torque_nm, so that the
//   body-frame wrench the allocator receives is always inside its box), and, when walls are on,
//   |x_{k+1}| <= floor_x/2 - radius, |y_{k+1}| <= floor_y/2 - radius.
// With units SCALED, Omega acts on s_i / scale_i and rho on u_j / limit_j (limit = the box above); with SI_LITERAL
// both act on SI values.
//
// Offset-free MPC (Pannocchia & Rawlings 2003), the overloads taking a Disturbance d (lab-frame Fx, Fy, M, the
// estimate of a constant force and torque such as a floor tilt's): the model becomes s_{k+1} = A s_k + B (u_k + d)
// and the input cost ||u_k + d||^2_rho, the deviation from the input -d that holds the platform still, so that the
// closed loop settles at s_d exactly when d is right (a cost on u_k itself would leave an offset). The box on u_k is
// the same. Where |d_j| >= limit_j no input cancels d on that axis: the plan is still the exact optimum (pushing
// back as hard as the box allows), and MpcSolution::disturbance_beyond_box says so. d = 0 is the plain MPC.
#pragma once

#include <memory>
#include <string>

#include "common/state.h"
#include "common/status.h"
#include "experiment.pb.h"

namespace zerog {

struct MpcSolution {
  Wrench input_body;       // u*_0 rotated into the body frame by the current theta
  Wrench input_lab;        // u*_0 as planned: lab-frame force, torque (the physical input, without d)
  State derivative;        // s' = A_c s + B_c (u*_0 + d) of the continuous nominal model (d = 0: plain MPC)
  bool constrained = false;  // true when some bound was active
  bool disturbance_beyond_box = false;  // some |d_j| >= the input box's limit_j: the plan cannot cancel d there
  int iterations = 0;        // active-set iterations (0 on the unconstrained fast path)
};

class MpcReference {
 public:
  // Precomputes the Riccati recursion and gains for `config` (which must be valid).
  explicit MpcReference(const pb::ExperimentConfig& config);
  ~MpcReference();
  MpcReference(MpcReference&&) noexcept;
  MpcReference& operator=(MpcReference&&) noexcept;

  // Solves at state s (lab frame, SI). An error when s is not finite, or when the solver failed to converge
  // (which the tests treat as a bug; the output is then the best feasible iterate). Ok allocates nothing.
  Status Solve(const State& s, MpcSolution* out) const;

  // Same, warm-started from the previous active set of this object (not thread-safe; one per worker).
  Status SolveWarm(const State& s, MpcSolution* out);

  // The offset-free MPC: plans with the constant disturbance d (lab frame, SI) as a known input. With d = 0 the
  // result is bit-identical to the overloads above. A non-finite d is reported like a non-finite state.
  Status Solve(const State& s, const Disturbance& d, MpcSolution* out) const;
  Status SolveWarm(const State& s, const Disturbance& d, MpcSolution* out);

  // The discrete model and bounds, for tests and the reference solve.
  struct Model {
    Eigen::Matrix<double, 6, 6> a;      // discrete A (SI)
    Eigen::Matrix<double, 6, 3> b;      // discrete B (SI, lab-frame input)
    Eigen::Matrix<double, 6, 1> state_weight;  // Omega diagonal in SI units (scales folded in)
    Eigen::Vector3d input_weight;       // rho diagonal in SI units (limits folded in)
    Eigen::Vector3d input_bound;        // lab-frame box half-widths
    Eigen::Vector2d position_bound;     // |x|, |y| limits when walls are on; +inf otherwise
    int horizon = 0;
    double step_s = 0;
  };
  const Model& model() const;

 private:
  struct Impl;
  std::unique_ptr<Impl> impl_;
};

}  // namespace zerog
