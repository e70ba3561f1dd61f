#include "common/thrusters.h"

#include <gtest/gtest.h>

#include <Eigen/LU>
#include <Eigen/SVD>
#include <cmath>
#include <limits>
#include <optional>
#include <random>
#include <string>

#include "experiment.pb.h"

namespace zerog {
namespace {

constexpr double kRadius = 0.31;
constexpr double kBoxForce = 1.0;
constexpr double kBoxTorque = 0.5;

pb::ThrusterLayout LayoutConfig(double first_anchor_deg) {
  pb::ThrusterLayout t;
  t.set_nozzle_force_n(1.0);
  t.set_anchor_radius_m(kRadius);
  t.set_first_anchor_deg(first_anchor_deg);
  return t;
}

Eigen::Matrix<double, 3, kNozzleCount> WrenchMatrix(const ThrusterLayout& layout) {
  Eigen::Matrix<double, 3, kNozzleCount> b;
  for (int i = 0; i < kNozzleCount; ++i) b.col(i) = layout.NozzleWrench(i);
  return b;
}

// Least total duty of any d in [0, 1]^8 with B d = w, by enumerating the LP's vertices: at a vertex at
// most three duties lie strictly inside (0, 1) and their columns are independent; the others sit at 0
// or 1. Independent of the allocator's group decomposition. Empty when w is not realizable. Nozzle `without`
// (if any) stays at 0.
std::optional<double> BruteForceLeastDuty(const ThrusterLayout& layout, const Wrench& w, int without = -1) {
  const auto b = WrenchMatrix(layout);
  std::optional<double> best;
  for (int i = 0; i < kNozzleCount; ++i)
    for (int j = i + 1; j < kNozzleCount; ++j)
      for (int k = j + 1; k < kNozzleCount; ++k) {
        if (i == without || j == without || k == without) continue;
        Eigen::Matrix3d basis;
        basis << b.col(i), b.col(j), b.col(k);
        Eigen::FullPivLU<Eigen::Matrix3d> lu(basis);
        if (!lu.isInvertible()) continue;
        int others[5], n = 0;
        for (int m = 0; m < kNozzleCount; ++m)
          if (m != i && m != j && m != k && m != without) others[n++] = m;
        for (int bits = 0; bits < (1 << n); ++bits) {
          Wrench rest = w;
          double cost = 0;
          for (int m = 0; m < n; ++m)
            if (bits & (1 << m)) {
              rest -= b.col(others[m]);
              cost += 1;
            }
          const Eigen::Vector3d x = lu.solve(rest);
          if ((x.array() < -1e-10).any() || (x.array() > 1 + 1e-10).any()) continue;
          cost += x.sum();
          if (!best || cost < *best) best = cost;
        }
      }
  return best;
}

Wrench RandomInBox(std::mt19937& rng) {
  std::uniform_real_distribution<double> u(-1.0, 1.0);
  return {kBoxForce * u(rng), kBoxForce * u(rng), kBoxTorque * u(rng)};
}

TEST(ThrusterLayout, NozzleGeometryAt45DegMatchesTheLayout) {
  const ThrusterLayout layout(LayoutConfig(45));
  const double h = kRadius / std::sqrt(2.0), c = 1.0 / std::sqrt(2.0);
  // Anchor k at 45 + 90 k deg; nozzle 2k along the counter-clockwise tangent, 2k+1 against it.
  const Eigen::Vector2d positions[4] = {{h, h}, {-h, h}, {-h, -h}, {h, -h}};
  const Eigen::Vector2d tangents[4] = {{-c, c}, {-c, -c}, {c, -c}, {c, c}};
  for (int k = 0; k < 4; ++k) {
    for (int side = 0; side < 2; ++side) {
      const int i = 2 * k + side;
      const Nozzle& n = layout.nozzles()[i];
      const double sign = side == 0 ? 1.0 : -1.0;
      EXPECT_TRUE(n.position_m.isApprox(positions[k], 1e-12)) << "nozzle " << i;
      EXPECT_TRUE(n.direction.isApprox(sign * tangents[k], 1e-12)) << "nozzle " << i;
      EXPECT_DOUBLE_EQ(n.force_n, 1.0);
      const Wrench w = layout.NozzleWrench(i);
      EXPECT_NEAR(w[0], sign * tangents[k].x(), 1e-12) << "nozzle " << i;
      EXPECT_NEAR(w[1], sign * tangents[k].y(), 1e-12) << "nozzle " << i;
      EXPECT_NEAR(w[2], sign * kRadius, 1e-12) << "nozzle " << i;
    }
  }
}

TEST(ThrusterLayout, NozzleWrenchesSpanTheWrenchSpace) {
  for (double anchor : {45.0, 0.0, 30.0}) {
    const Eigen::JacobiSVD<Eigen::Matrix<double, 3, kNozzleCount>> svd(WrenchMatrix(ThrusterLayout(LayoutConfig(anchor))));
    EXPECT_GT(svd.singularValues().minCoeff(), 0.1) << "first anchor " << anchor;
  }
}

TEST(ThrusterLayout, WrenchOfIsTheDutyWeightedSum) {
  const ThrusterLayout layout(LayoutConfig(30));
  NozzleDuty duty;
  duty << 0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.7, 0.8;
  EXPECT_TRUE(layout.WrenchOf(duty).isApprox(WrenchMatrix(layout) * duty, 1e-14));
}

class ThrusterAllocation : public ::testing::TestWithParam<double> {};

TEST_P(ThrusterAllocation, RealizesEveryCornerOfTheDefaultBoxExactly) {
  const ThrusterLayout layout(LayoutConfig(GetParam()));
  for (int sx : {-1, 1})
    for (int sy : {-1, 1})
      for (int sm : {-1, 1}) {
        const Wrench w(sx * kBoxForce, sy * kBoxForce, sm * kBoxTorque);
        const NozzleDuty d = layout.Allocate(w);
        EXPECT_LE((layout.WrenchOf(d) - w).cwiseAbs().maxCoeff(), 1e-12) << w.transpose();
        EXPECT_GE(d.minCoeff(), 0.0);
        EXPECT_LE(d.maxCoeff(), 1.0);
        EXPECT_EQ(layout.RealizableFraction(w), 1.0);
      }
}

TEST_P(ThrusterAllocation, RealizesRandomWrenchesInsideTheBoxExactly) {
  const ThrusterLayout layout(LayoutConfig(GetParam()));
  std::mt19937 rng(7);
  for (int n = 0; n < 2000; ++n) {
    const Wrench w = RandomInBox(rng);
    const NozzleDuty d = layout.Allocate(w);
    ASSERT_LE((layout.WrenchOf(d) - w).cwiseAbs().maxCoeff(), 1e-12) << w.transpose();
    ASSERT_GE(d.minCoeff(), 0.0);
    ASSERT_LE(d.maxCoeff(), 1.0);
  }
}

TEST_P(ThrusterAllocation, ScalesAnUnrealizableWrenchAlongItsDirectionToTheBoundary) {
  const ThrusterLayout layout(LayoutConfig(GetParam()));
  std::mt19937 rng(11);
  std::uniform_real_distribution<double> u(-1.0, 1.0);
  int outside = 0;
  for (int n = 0; n < 300; ++n) {
    const Wrench w(5 * u(rng), 5 * u(rng), 3 * u(rng));
    const double s = layout.RealizableFraction(w);
    const NozzleDuty d = layout.Allocate(w);
    ASSERT_TRUE(d.allFinite());
    ASSERT_GE(d.minCoeff(), 0.0);
    ASSERT_LE(d.maxCoeff(), 1.0);
    const Wrench realized = layout.WrenchOf(d);
    ASSERT_LE((realized - s * w).cwiseAbs().maxCoeff(), 1e-12) << w.transpose();
    if (s == 1.0) continue;
    ++outside;
    ASSERT_GT(s, 0.0);
    // Same direction, and on the boundary: a group saturates a nozzle, and 1e-6 further is infeasible.
    EXPECT_NEAR(realized.dot(w) / (realized.norm() * w.norm()), 1.0, 1e-12);
    EXPECT_NEAR(d.maxCoeff(), 1.0, 1e-12);
    EXPECT_TRUE(BruteForceLeastDuty(layout, s * w).has_value());
    EXPECT_FALSE(BruteForceLeastDuty(layout, (1 + 1e-6) * s * w).has_value()) << w.transpose();
  }
  EXPECT_GT(outside, 200);
}

TEST_P(ThrusterAllocation, UsesTheLeastTotalDuty) {
  const ThrusterLayout layout(LayoutConfig(GetParam()));
  std::mt19937 rng(3);
  std::uniform_real_distribution<double> u(-1.0, 1.0);
  for (int n = 0; n < 300; ++n) {
    // Half in the box, half anywhere up to the set's extent (realizable ones are compared).
    const Wrench w = n % 2 ? RandomInBox(rng) : Wrench(2.5 * u(rng), 2.5 * u(rng), 1.2 * u(rng));
    const auto best = BruteForceLeastDuty(layout, w);
    if (!best) continue;
    const NozzleDuty d = layout.Allocate(w);
    ASSERT_LE((layout.WrenchOf(d) - w).cwiseAbs().maxCoeff(), 1e-12);
    EXPECT_LE(d.sum(), *best + 1e-9) << w.transpose();
  }
}

// Without a dead nozzle: the other seven realize what they can, exactly, at the least duty, and the fraction
// is the largest one that the brute force finds realizable.
TEST_P(ThrusterAllocation, FliesWithoutADeadNozzle) {
  const ThrusterLayout layout(LayoutConfig(GetParam()));
  std::mt19937 rng(5);
  std::uniform_real_distribution<double> u(-1.0, 1.0);
  int scaled = 0;
  for (int dead = 0; dead < kNozzleCount; ++dead) {
    for (int n = 0; n < 60; ++n) {
      const Wrench w = n % 2 ? RandomInBox(rng) : Wrench(0.3 * u(rng), 0.3 * u(rng), 0.1 * u(rng));
      const NozzleDuty d = layout.Allocate(w, dead);
      const double s = layout.RealizableFraction(w, dead);
      ASSERT_EQ(d[dead], 0.0);
      ASSERT_GE(d.minCoeff(), 0.0);
      ASSERT_LE(d.maxCoeff(), 1.0);
      ASSERT_LE((layout.WrenchOf(d) - s * w).cwiseAbs().maxCoeff(), 1e-9) << "nozzle " << dead << ": " << w.transpose();
      const auto best = BruteForceLeastDuty(layout, s * w, dead);
      ASSERT_TRUE(best) << "nozzle " << dead << ": " << w.transpose();
      EXPECT_LE(d.sum(), *best + 1e-9) << "nozzle " << dead << ": " << w.transpose();
      if (s < 1) {
        ++scaled;
        EXPECT_FALSE(BruteForceLeastDuty(layout, (s + 1e-6) * w, dead)) << "nozzle " << dead << ": " << w.transpose();
      }
    }
  }
  EXPECT_GT(scaled, 20) << "some wrenches of the box need the dead nozzle";
  EXPECT_EQ(layout.Allocate(Wrench(0.2, -0.1, 0.05), -1), layout.Allocate(Wrench(0.2, -0.1, 0.05)));
}

INSTANTIATE_TEST_SUITE_P(ThrusterFirstAnchor, ThrusterAllocation, ::testing::Values(45.0, 0.0, 30.0),
                         [](const ::testing::TestParamInfo<double>& info) {
                           return std::to_string(static_cast<int>(info.param)) + "deg";
                         });

TEST(ThrusterAllocation, SplitsTorqueToSaveGas) {
  // Force along e1 only, torque rF: group 1 can carry the torque at no extra duty (1 nozzle-second),
  // while splitting it in proportion to the slack (1 : 2) would cost 1 + 2/3.
  const ThrusterLayout layout(LayoutConfig(45));
  const Wrench w(1.0 / std::sqrt(2.0), 1.0 / std::sqrt(2.0), kRadius);
  const NozzleDuty d = layout.Allocate(w);
  EXPECT_LE((layout.WrenchOf(d) - w).cwiseAbs().maxCoeff(), 1e-12);
  EXPECT_NEAR(d.sum(), 1.0, 1e-12);
}

TEST(ThrusterAllocation, ZeroWrenchUsesNoGas) {
  const ThrusterLayout layout(LayoutConfig(45));
  EXPECT_EQ(layout.Allocate(Wrench::Zero()), NozzleDuty::Zero());
  EXPECT_EQ(layout.RealizableFraction(Wrench::Zero()), 1.0);
}

TEST(ThrusterAllocation, NonFiniteWrenchGivesAllZeroDuties) {
  const ThrusterLayout layout(LayoutConfig(45));
  const double nan = std::numeric_limits<double>::quiet_NaN();
  const double inf = std::numeric_limits<double>::infinity();
  for (const Wrench& w : {Wrench(nan, 0, 0), Wrench(0, inf, 0), Wrench(0.1, 0.1, -inf), Wrench(nan, nan, nan)}) {
    EXPECT_EQ(layout.Allocate(w), NozzleDuty::Zero()) << w.transpose();
    EXPECT_EQ(layout.RealizableFraction(w), 0.0) << w.transpose();
  }
}

TEST(ThrusterAllocation, RealizableFractionMatchesTheClosedForm) {
  // At 45 deg: f1 = (Fx + Fy)/sqrt2, f2 = (Fy - Fx)/sqrt2; limits |f_i| <= 2F, |f1|+|f2|+|M|/r <= 4F.
  const ThrusterLayout layout(LayoutConfig(45));
  EXPECT_NEAR(layout.RealizableFraction(Wrench(4, 4, 0)), 2.0 / (8 / std::sqrt(2.0)), 1e-12);
  EXPECT_NEAR(layout.RealizableFraction(Wrench(0, 0, 2 * kRadius * 4)), 0.5, 1e-12);
  EXPECT_NEAR(layout.RealizableFraction(Wrench(2 * std::sqrt(2.0), 0, 2 * kRadius)), 4.0 / 6.0, 1e-12);
}

TEST(ThrusterAllocation, RealizesBoxChecksTheWholeBox) {
  const ThrusterLayout layout(LayoutConfig(45));
  EXPECT_TRUE(layout.RealizesBox(kBoxForce, kBoxTorque));
  EXPECT_FALSE(layout.RealizesBox(1.5, 0.5));
  // Pure torque: 4 nozzles at r; with |F| = 1 the corner (1, 1) uses sqrt2 of the 4F budget.
  EXPECT_TRUE(layout.RealizesBox(0.0, 4 * kRadius));
  EXPECT_FALSE(layout.RealizesBox(0.0, 4 * kRadius * 1.001));
  EXPECT_TRUE(layout.RealizesBox(1.0, (4 - std::sqrt(2.0)) * kRadius));
  EXPECT_FALSE(layout.RealizesBox(1.0, (4 - std::sqrt(2.0)) * kRadius * 1.001));
  // The box's corner (F, F) lies on the e1 axis: its force limit is |f1| = sqrt2 F <= 2 N.
  EXPECT_TRUE(layout.RealizesBox(std::sqrt(2.0), 0.0));
  EXPECT_FALSE(layout.RealizesBox(std::sqrt(2.0) * 1.001, 0.0));
  // Anchors at 0 deg: the nozzles push along the body axes, so a corner costs |Fx| + |Fy| = 2F of 4F.
  const ThrusterLayout rotated(LayoutConfig(0));
  EXPECT_TRUE(rotated.RealizesBox(1.0, (4 - 2.0) * kRadius));
  EXPECT_FALSE(rotated.RealizesBox(1.0, (4 - 2.0) * kRadius * 1.001));
  EXPECT_TRUE(rotated.RealizesBox(2.0, 0.0));
  EXPECT_FALSE(rotated.RealizesBox(2.0 * 1.001, 0.0));
}

}  // namespace
}  // namespace zerog
