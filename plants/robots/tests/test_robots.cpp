// Tests of the multirobot module (paper section 5.2). Every check is made with the test's own
// arithmetic: hand values of eq. (39), a reference rollout of the local cost, the KKT conditions
// of a box, distances computed from the recorded trajectories.
#include <dmpc/plants/robots.hpp>

#include <gtest/gtest.h>

#include <cmath>
#include <cstdlib>
#include <functional>
#include <limits>
#include <random>

#include "support/expect_field.hpp"

#include "support/alloc_counter.hpp"  // tests/support: counts malloc

namespace {

using namespace dmpc::plants::robots;
using dmpc::Index;
using dmpc::Scheme;
using Eigen::VectorXd;

// ---------------------------------------------------------------------------------------------
// Helpers: the test's own reference arithmetic.

// The local cost of conventions section 7 written out independently: velocities from the
// decision, positions by eq. (35), stand-off (38), squared hinge collision, move penalty.
double reference_cost(const ControllerSettings& s, Scheme variant, double Ts, const Vec2& P0,
                      const Vec2& v_prev, const Vec4& target,
                      const std::vector<Eigen::Matrix2Xd>& peers, const VectorXd& z) {
  const Index Np = s.Np, Nu = s.Nu;
  std::vector<Vec2> v(static_cast<size_t>(Nu));
  for (Index l = 0; l < Nu; ++l) {
    if (variant == Scheme::Distributed) {
      v[static_cast<size_t>(l)] = z.segment<2>(2 * l);
    } else {
      double c = 0;
      for (Index m = 0; m <= l; ++m) c += std::pow(s.beta, static_cast<double>(m));
      v[static_cast<size_t>(l)] = v_prev + c * z.head<2>();
    }
  }
  double J = 0;
  Vec2 P = P0;
  for (Index l = 1; l <= Np; ++l) {
    P = P + Ts * v[static_cast<size_t>(std::min(l - 1, Nu - 1))];
    const Vec2 Pt = target.head<2>() + static_cast<double>(l) * Ts * target.tail<2>();
    const double e = (P - Pt).norm() - s.standoff_radius;
    J += s.standoff_weight * e * e;
    for (const auto& Pj : peers) {
      const double d2 = (P - Pj.col(l - 1)).squaredNorm();
      const double h = std::max(0.0, 1 - d2 / (s.safety_distance * s.safety_distance));
      J += s.collision_weight * h * h;
    }
  }
  Vec2 last = v_prev;
  for (Index l = 0; l < Nu; ++l) {
    J += s.move_weight * (v[static_cast<size_t>(l)] - last).squaredNorm();
    last = v[static_cast<size_t>(l)];
  }
  return J;
}

// A TrackingCost with the target and two peers placed so that every term is active.
struct CostFixture {
  ControllerSettings s;
  Scheme variant;
  double Ts = 1.0;
  Vec2 P0{1.0, -2.0}, v_prev{0.7, -1.1};
  Vec4 target{3.0, 1.0, 0.6, 0.4};
  std::vector<Eigen::Matrix2Xd> peers;
  TrackingCost cost;

  explicit CostFixture(Scheme v, double beta = 1.0)
      : s(with_beta(beta)), variant(v), cost(s, 1.0, 2, v) {
    cost.set_state(P0, v_prev);
    cost.set_target(target);
    for (Index p = 0; p < 2; ++p) {
      Eigen::Matrix2Xd Pj(2, s.Np);
      for (Index l = 0; l < s.Np; ++l)
        Pj.col(l) = P0 + Vec2(0.8 * static_cast<double>(l) + 1.0 + static_cast<double>(p),
                              0.3 - 1.5 * static_cast<double>(p));
      peers.push_back(Pj);
      cost.peer_prediction(p) = Pj;
    }
  }
  static ControllerSettings with_beta(double beta) {
    ControllerSettings c;
    c.beta = beta;
    c.safety_distance = 4.0;
    return c;
  }
  double reference(const VectorXd& z) const {
    return reference_cost(s, variant, Ts, P0, v_prev, target, peers, z);
  }
};

VectorXd random_vector(std::mt19937_64& rng, Index n, double lo, double hi) {
  std::uniform_real_distribution<double> u(lo, hi);
  VectorXd v(n);
  for (Index i = 0; i < n; ++i) v[i] = u(rng);
  return v;
}

// KKT of min f s.t. lower <= z <= upper, checked from the gradient alone: feasibility, and
// g_i = 0 (free), g_i >= 0 (at lower), g_i <= 0 (at upper), each to `tol`.
::testing::AssertionResult box_kkt(const VectorXd& z, const VectorXd& g, const VectorXd& lower,
                                   const VectorXd& upper, double tol) {
  for (Index i = 0; i < z.size(); ++i) {
    if (z[i] < lower[i] || z[i] > upper[i])
      return ::testing::AssertionFailure() << "z[" << i << "] = " << z[i] << " is infeasible";
    const bool at_lower = z[i] - lower[i] <= 1e-12 * std::max(1.0, std::abs(lower[i]));
    const bool at_upper = upper[i] - z[i] <= 1e-12 * std::max(1.0, std::abs(upper[i]));
    double violation = 0;
    if (at_lower && at_upper)
      violation = 0;
    else if (at_lower)
      violation = std::max(0.0, -g[i]);
    else if (at_upper)
      violation = std::max(0.0, g[i]);
    else
      violation = std::abs(g[i]);
    if (violation > tol)
      return ::testing::AssertionFailure()
             << "KKT violated at " << i << ": z = " << z[i] << ", g = " << g[i] << " in ["
             << lower[i] << ", " << upper[i] << "]";
  }
  return ::testing::AssertionSuccess();
}

// f(z) = 0.5 z'Hz + f'z (or a generic callback) as a SmoothObjective.
struct Quadratic : SmoothObjective {
  Eigen::MatrixXd H;
  VectorXd f;
  Index size() const override { return f.size(); }
  double evaluate(const Eigen::Ref<const VectorXd>& z, Eigen::Ref<VectorXd> g) override {
    g.noalias() = H * z;
    const double v = 0.5 * z.dot(g) + f.dot(z);
    g += f;
    return v;
  }
};

struct Rosenbrock : SmoothObjective {  // nonconvex, a curved valley: momentum overshoots
  Index size() const override { return 2; }
  double evaluate(const Eigen::Ref<const VectorXd>& z, Eigen::Ref<VectorXd> g) override {
    const double a = 1 - z[0], b = z[1] - z[0] * z[0];
    g[0] = -2 * a - 400 * z[0] * b;
    g[1] = 200 * b;
    return a * a + 100 * b * b;
  }
};

using dmpc_test::expect_field;

double min_pair_distance(const RunResult& r) {
  double m = std::numeric_limits<double>::infinity();
  for (Index k = 0; k < r.positions.rows(); ++k)
    for (Index i = 0; i < r.robots; ++i)
      for (Index j = i + 1; j < r.robots; ++j)
        m = std::min(
            m,
            (r.positions.row(k).segment<2>(2 * i) - r.positions.row(k).segment<2>(2 * j)).norm());
  return m;
}

// ---------------------------------------------------------------------------------------------
// Models, eqs. (35)-(37)

TEST(RobotModels, TargetPropagatesExactlyPerEq36And37) {
  const double Ts = 0.5;  // dyadic numbers: every product and sum below is exact
  const Eigen::Matrix4d F = target_transition(Ts);
  Eigen::Matrix4d expected;
  expected << 1, 0, Ts, 0,  //
      0, 1, 0, Ts,          //
      0, 0, 1, 0,           //
      0, 0, 0, 1;
  EXPECT_EQ(F, expected);
  Vec4 x(-10, -10, 0.25, -0.75);
  const Vec4 x0 = x;
  for (int k = 1; k <= 40; ++k) {
    const Vec4 by_matrix = F * x;
    x = target_step(x, Ts);
    EXPECT_EQ(x, by_matrix);
    EXPECT_EQ(x(0), x0(0) + k * Ts * x0(2));
    EXPECT_EQ(x(1), x0(1) + k * Ts * x0(3));
    EXPECT_EQ(x(2), x0(2));
    EXPECT_EQ(x(3), x0(3));
  }
  EXPECT_EQ(robot_step(Vec2(20, 0), Vec2(-2, 0.5), Ts), Vec2(19, 0.25));  // eq. (35)
}

TEST(RobotModels, SimulatedTargetFollowsTheConstantVelocityModel) {
  Scenario sc;
  const RunResult r = simulate(sc, ControllerSettings(), Scheme::PlanningSet);
  for (Index k = 0; k <= sc.steps; ++k) {
    const double t = static_cast<double>(k) * sc.Ts;
    EXPECT_NEAR(r.target(k, 0), sc.target_start.x() + t * sc.target_velocity.x(), 1e-12);
    EXPECT_NEAR(r.target(k, 1), sc.target_start.y() + t * sc.target_velocity.y(), 1e-12);
    EXPECT_EQ(r.target(k, 2), sc.target_velocity.x());
  }
  // Robots obey eq. (35) with the applied velocities.
  for (Index k = 0; k < sc.steps; ++k)
    for (Index c = 0; c < 2 * r.robots; ++c)
      EXPECT_NEAR(r.positions(k + 1, c), r.positions(k, c) + sc.Ts * r.velocities(k, c), 1e-12);
}

// ---------------------------------------------------------------------------------------------
// Radio energy, eq. (39)

TEST(RobotRadio, OneBroadcastEqualsHandComputation) {
  RadioSettings radio;  // 45 nJ/bit, 10 pJ/bit/m^2, n = 2, 135 nJ/bit, 64 bits per number
  // Robot 0 at the origin sends 5 numbers (320 bit) to peers at 5 m and 10 m:
  //   tx: (45e-9 + 10e-12 * 25) * 320 + (45e-9 + 10e-12 * 100) * 320 = 14.48e-6 + 14.72e-6
  //   rx: 2 * 135e-9 * 320 = 86.4e-6                         total 115.6e-6 J
  const std::vector<Vec2> pos{Vec2(0, 0), Vec2(3, 4), Vec2(6, 8)};
  EXPECT_NEAR(broadcast_energy(radio, pos, 0, 320), 115.6e-6, 1e-15);
  EXPECT_NEAR(transmit_energy(radio, 5, 320), 14.48e-6, 1e-16);
  EXPECT_NEAR(receive_energy(radio, 320), 43.2e-6, 1e-16);
  radio.path_loss_exponent = 3;  // n is a setting: 10e-12 * 125 * 320 = 0.4e-6 on top of 14.4e-6
  EXPECT_NEAR(transmit_energy(radio, 5, 320), 14.8e-6, 1e-16);
}

TEST(RobotRadio, FirstExchangeOfTheDefaultScenarioEqualsHandComputation) {
  // Starts (20,0), (-20,0), (0,-10): squared distances 1600, 500, 500, each pair twice (both
  // directions), so sum over the six transmissions of alpha2 d^2 = 10e-12 * 5200 = 52e-9 J/bit.
  // DMPC: 2 + 2 * 4 = 10 numbers = 640 bit per message:
  //   640 * (6 * 45e-9 + 52e-9 + 6 * 135e-9) = 640 * 1132e-9 = 724.48e-6 J.
  // CP-DMPC: position, d_i, beta_i = 5 numbers = 320 bit: 362.24e-6 J.
  const RunResult d = simulate(Scenario(), ControllerSettings(), Scheme::Distributed);
  const RunResult c = simulate(Scenario(), ControllerSettings(), Scheme::PlanningSet);
  EXPECT_NEAR(d.energy_per_sample[0], 724.48e-6, 1e-14);
  EXPECT_NEAR(c.energy_per_sample[0], 362.24e-6, 1e-14);
  EXPECT_TRUE((d.numbers_sent.array() == 10).all());
  EXPECT_TRUE((c.numbers_sent.array() == 5).all());
  EXPECT_NEAR(d.energy_total, d.energy_per_sample.sum(), 1e-15);
}

TEST(RobotRadio, BetaSentOnceShrinksLaterMessages) {
  ControllerSettings s;
  s.send_beta_every_sample = false;
  const RunResult c = simulate(Scenario(), s, Scheme::PlanningSet);
  EXPECT_TRUE((c.numbers_sent.row(0).array() == 5).all());
  EXPECT_TRUE((c.numbers_sent.bottomRows(c.steps - 1).array() == 4).all());
}

// ---------------------------------------------------------------------------------------------
// Closed loop, default scenario

class RobotDefaultScenario : public ::testing::TestWithParam<Scheme> {};

TEST_P(RobotDefaultScenario, NoCollisionAndEndsOnTheStandOffCircle) {
  const Scenario sc;
  const ControllerSettings s;
  const RunResult r = simulate(sc, s, GetParam());
  // Distances from the recorded trajectories, not from the simulator's own bookkeeping.
  EXPECT_GE(min_pair_distance(r), sc.collision_distance);
  const double tolerance = 0.1;  // [m], the stated tolerance
  for (Index i = 0; i < r.robots; ++i) {
    const double dist =
        (r.positions.row(sc.steps).segment<2>(2 * i) - r.target.row(sc.steps).head<2>()).norm();
    EXPECT_NEAR(dist, s.standoff_radius, tolerance) << "robot " << i;
  }
  EXPECT_LE(r.velocities.cwiseAbs().maxCoeff(), sc.v_max);
  EXPECT_EQ(r.numerical_failure, 0);
  EXPECT_EQ(r.converged, sc.steps * r.robots);
}

INSTANTIATE_TEST_SUITE_P(BothControllers, RobotDefaultScenario,
                         ::testing::Values(Scheme::Distributed, Scheme::PlanningSet),
                         [](const auto& case_info) {
                           return std::string(to_string(case_info.param));
                         });

// ---------------------------------------------------------------------------------------------
// The fast gradient method on convex problems: KKT to tolerance

TEST(RobotFgm, StronglyConvexQuadraticWithBoxReachesKkt) {
  std::mt19937_64 rng(7);
  for (int trial = 0; trial < 20; ++trial) {
    const Index n = 2 + trial % 9;
    Quadratic q;
    const Eigen::MatrixXd M = Eigen::MatrixXd::NullaryExpr(n, n, [&] {
      return std::uniform_real_distribution<double>(-1, 1)(rng);
    });
    // Condition number up to ~1e3.
    q.H = M * M.transpose() + (trial % 2 ? 1e-2 : 1.0) * Eigen::MatrixXd::Identity(n, n);
    q.f = random_vector(rng, n, -5, 5);
    VectorXd lower = random_vector(rng, n, -1.0, -0.1), upper = random_vector(rng, n, 0.1, 1.0);
    if (trial % 3 == 0) {  // one side unbounded
      lower[0] = -std::numeric_limits<double>::infinity();
      upper[n - 1] = std::numeric_limits<double>::infinity();
    }
    FgmSettings fs;
    fs.tolerance = 1e-10;
    fs.max_iterations = 20000;
    ProjectedFgm fgm(n, fs);
    VectorXd z = random_vector(rng, n, -3, 3);  // infeasible warm start: projected first
    const FgmResult r = fgm.solve(q, lower, upper, z);
    ASSERT_EQ(r.status, FgmStatus::Converged) << "trial " << trial;
    const VectorXd g = q.H * z + q.f;
    EXPECT_TRUE(box_kkt(z, g, lower, upper, 1e-9)) << "trial " << trial;
    EXPECT_NEAR(r.objective, 0.5 * z.dot(q.H * z) + q.f.dot(z),
                1e-12 * std::max(1.0, std::abs(r.objective)));
    // Convex: every KKT point is the minimiser; no feasible neighbour is better.
    for (Index i = 0; i < n; ++i)
      for (double h : {-1e-4, 1e-4}) {
        VectorXd w = z;
        w[i] = std::min(std::max(w[i] + h, lower[i]), upper[i]);
        EXPECT_GE(0.5 * w.dot(q.H * w) + q.f.dot(w), r.objective - 1e-12);
      }
  }
}

TEST(RobotFgm, SmoothConvexNonQuadraticReachesKkt) {
  // f(z) = sum_i exp(a_i z_i) + 0.5 |z - c|^2: strongly convex, curvature varies by e^(2a).
  struct F : SmoothObjective {
    VectorXd a, c;
    Index size() const override { return a.size(); }
    double evaluate(const Eigen::Ref<const VectorXd>& z, Eigen::Ref<VectorXd> g) override {
      double v = 0;
      for (Index i = 0; i < a.size(); ++i) {
        const double e = std::exp(a[i] * z[i]);
        v += e + 0.5 * (z[i] - c[i]) * (z[i] - c[i]);
        g[i] = a[i] * e + (z[i] - c[i]);
      }
      return v;
    }
  } f;
  f.a = (VectorXd(4) << 2.0, -1.0, 0.5, 3.0).finished();
  f.c = (VectorXd(4) << 1.0, 2.0, -3.0, 0.0).finished();
  const VectorXd lower = VectorXd::Constant(4, -1.5), upper = VectorXd::Constant(4, 1.5);
  FgmSettings fs;
  fs.tolerance = 1e-10;
  ProjectedFgm fgm(4, fs);
  VectorXd z = VectorXd::Zero(4);
  const FgmResult r = fgm.solve(f, lower, upper, z);
  ASSERT_EQ(r.status, FgmStatus::Converged);
  VectorXd g(4);
  f.evaluate(z, g);
  EXPECT_TRUE(box_kkt(z, g, lower, upper, 1e-9));
}

TEST(RobotFgm, StatusesAndCounts) {
  Quadratic q;
  q.H = Eigen::MatrixXd::Identity(2, 2);
  q.f = Eigen::Vector2d(1, -1);
  const VectorXd lo = VectorXd::Constant(2, -10), hi = VectorXd::Constant(2, 10);
  FgmSettings fs;
  fs.max_iterations = 1;
  fs.tolerance = 1e-14;
  ProjectedFgm fgm(2, fs);
  VectorXd z(2);
  z << 5, 5;
  FgmResult r = fgm.solve(q, lo, hi, z);
  EXPECT_EQ(r.iterations, 1);
  EXPECT_GE(r.evaluations, 2);
  // Warm start at the solution: converged with zero iterations.
  z << -1, 1;
  r = fgm.solve(q, lo, hi, z);
  EXPECT_EQ(r.status, FgmStatus::Converged);
  EXPECT_EQ(r.iterations, 0);
  // A cost that is NaN everywhere.
  struct Nan : SmoothObjective {
    Index size() const override { return 2; }
    double evaluate(const Eigen::Ref<const VectorXd>&, Eigen::Ref<VectorXd> g) override {
      g.setZero();
      return std::numeric_limits<double>::quiet_NaN();
    }
  } nan;
  r = fgm.solve(nan, lo, hi, z);
  EXPECT_EQ(r.status, FgmStatus::NumericalFailure);
  EXPECT_STREQ(to_string(FgmStatus::IterationLimit), "IterationLimit");
}

// ---------------------------------------------------------------------------------------------
// The tracking cost: value, gradient, and the safeguard's monotonicity

TEST(RobotTrackingCost, ValueMatchesReferenceAndGradientMatchesFiniteDifferences) {
  std::mt19937_64 rng(11);
  for (Scheme v : {Scheme::Distributed, Scheme::PlanningSet}) {
    for (double beta : {1.0, 0.6}) {
      CostFixture fx(v, beta);
      const Index n = fx.cost.size();
      EXPECT_EQ(n, v == Scheme::Distributed ? 8 : 2);
      for (int trial = 0; trial < 20; ++trial) {
        const VectorXd z = random_vector(rng, n, -1.5, 1.5);
        VectorXd g(n);
        const double J = fx.cost.evaluate(z, g);
        EXPECT_NEAR(J, fx.reference(z), 1e-11 * std::max(1.0, std::abs(J)));
        const auto t = fx.cost.terms(z);
        EXPECT_NEAR(t.standoff + t.collision + t.move, J, 1e-11 * std::max(1.0, J));
        for (Index i = 0; i < n; ++i) {
          const double h = 1e-6;
          VectorXd zp = z, zm = z;
          zp[i] += h;
          zm[i] -= h;
          const double fd = (fx.reference(zp) - fx.reference(zm)) / (2 * h);
          EXPECT_NEAR(g[i], fd, 1e-5 * std::max(1.0, std::abs(fd)))
              << to_string(v) << " beta " << beta << " component " << i;
        }
      }
      // The collision term was active somewhere in these tests.
      EXPECT_GT(fx.cost.terms(VectorXd::Zero(n)).collision, 0.0);
    }
  }
}

TEST(RobotTrackingCost, PlanningSetBoxIsExact) {
  // v(k+l) = v(k-1) + c_l d must stay within +-v_max for every d in the box, and each face of
  // the box must be reached by some l (otherwise the box would be smaller than the exact set).
  std::mt19937_64 rng(3);
  const double vmax = 2.0;
  for (double beta : {1.0, 0.5, 0.0, 1.3}) {
    CostFixture fx(Scheme::PlanningSet, beta);
    for (int trial = 0; trial < 20; ++trial) {
      const Vec2 vp = random_vector(rng, 2, -vmax, vmax);
      fx.cost.set_state(fx.P0, vp);
      VectorXd lo(2), hi(2), V(2 * fx.s.Nu);
      fx.cost.bounds(vmax, lo, hi);
      for (Index a = 0; a < 2; ++a) {
        EXPECT_LE(lo[a], 0.0);
        EXPECT_GE(hi[a], 0.0);
      }
      for (int corner = 0; corner < 4; ++corner) {
        const VectorXd d =
            (VectorXd(2) << (corner & 1 ? hi[0] : lo[0]), (corner & 2 ? hi[1] : lo[1])).finished();
        fx.cost.velocities(d, V);
        EXPECT_LE(V.cwiseAbs().maxCoeff(), vmax * (1 + 1e-12));
        for (Index a = 0; a < 2; ++a) {  // tight in each component
          double m = 0;
          for (Index l = 0; l < fx.s.Nu; ++l) m = std::max(m, std::abs(V[2 * l + a]));
          EXPECT_NEAR(m, vmax, 1e-12);
        }
      }
    }
  }
}

TEST(RobotTrackingCost, EveryAcceptedStepDecreasesTheCost) {
  // Starts far from the optimum, with a too-small first Lipschitz estimate so that backtracking
  // and (usually) restarts fire; the test re-evaluates its reference cost on every accepted
  // iterate.
  std::mt19937_64 rng(5);
  Index restarts = 0;
  size_t accepted = 0;
  for (Scheme v : {Scheme::Distributed, Scheme::PlanningSet}) {
    CostFixture fx(v);
    FgmSettings fs;
    fs.initial_lipschitz = 1e-3;
    fs.tolerance = 1e-9;
    fs.max_iterations = 2000;
    ProjectedFgm fgm(fx.cost.size(), fs);
    fgm.enable_trace(true);
    VectorXd lo(fx.cost.size()), hi(fx.cost.size());
    fx.cost.bounds(2.0, lo, hi);
    for (int trial = 0; trial < 10; ++trial) {
      VectorXd z = random_vector(rng, fx.cost.size(), -2, 2);
      const FgmResult r = fgm.solve(fx.cost, lo, hi, z);
      EXPECT_NE(r.status, FgmStatus::NumericalFailure);
      restarts += r.restarts;
      const auto& f = fgm.trace_objective();
      const auto Z = fgm.trace_iterates();
      ASSERT_GE(f.size(), 1u);
      ASSERT_LE(f.size(), static_cast<size_t>(r.iterations + 1));
      accepted += f.size() - 1;
      double prev = std::numeric_limits<double>::infinity();
      for (size_t k = 0; k < f.size(); ++k) {
        const VectorXd zk = Z.col(static_cast<Index>(k));
        EXPECT_TRUE(((zk - lo).array() >= 0).all() && ((hi - zk).array() >= 0).all());
        const double Jk = fx.reference(zk);
        EXPECT_NEAR(Jk, f[k], 1e-10 * std::max(1.0, Jk));
        // The documented guarantee: f(z_{k+1}) <= f(z_k) + 1e-12 max(1, |f(z_k)|).
        EXPECT_LE(Jk, prev + 1e-12 * std::max(1.0, prev)) << to_string(v) << " iterate " << k;
        prev = Jk;
      }
      if (r.status == FgmStatus::Converged) {
        VectorXd g(fx.cost.size());
        fx.cost.evaluate(z, g);
        EXPECT_TRUE(box_kkt(z, g, lo, hi, 1e-8));  // a first-order point of the nonconvex cost
      }
    }
  }
  EXPECT_GT(accepted, 100u);  // the property was exercised on many steps
  RecordProperty("restarts", static_cast<int>(restarts));
}

TEST(RobotFgm, RestartKeepsANonconvexValleyMonotone) {
  Rosenbrock f;
  FgmSettings fs;
  fs.max_iterations = 20000;
  fs.tolerance = 1e-8;
  ProjectedFgm fgm(2, fs);
  fgm.enable_trace(true);
  const VectorXd lo = VectorXd::Constant(2, -2), hi = VectorXd::Constant(2, 2);
  VectorXd z(2);
  z << -1.5, 1.8;
  const FgmResult r = fgm.solve(f, lo, hi, z);
  EXPECT_EQ(r.status, FgmStatus::Converged);
  EXPECT_GT(r.restarts, 0);  // plain momentum is not monotone here: the safeguard did fire
  EXPECT_NEAR(z[0], 1.0, 1e-5);
  EXPECT_NEAR(z[1], 1.0, 1e-5);
  const auto& tr = fgm.trace_objective();
  for (size_t k = 1; k < tr.size(); ++k)
    EXPECT_LE(tr[k], tr[k - 1] + 1e-12 * std::max(1.0, tr[k - 1]));
}

// ---------------------------------------------------------------------------------------------
// Messages: a receiver rebuilds the sender's plan

TEST(RobotMessages, ReceiverRebuildsTheSendersPredictedPositions) {
  // At sample k robot 1 must predict exactly the positions robot 0 planned at k-1:
  // P_0(k+l) = P_0(k-1) + Ts sum_{m=0..l} v_0(k-1+m), l = 1..Np, velocity held beyond Nu.
  for (Scheme v : {Scheme::Distributed, Scheme::PlanningSet}) {
    Scenario sc;
    ControllerSettings s;
    s.Np = 6;
    s.beta = 0.8;
    std::vector<LocalController> ctl;
    for (Index i = 0; i < 3; ++i) ctl.emplace_back(i, sc, s, v);
    std::vector<Vec2> P(sc.robot_start);
    Vec4 xt;
    xt << sc.target_start, sc.target_velocity;
    dmpc::Inbox<double> inbox(3);
    VectorXd plan0_prev;
    Vec2 P0_prev = Vec2::Zero();  // read from k = 1 on
    for (std::int64_t k = 0; k < 8; ++k) {
      for (Index i = 0; i < 3; ++i)
        ctl[static_cast<size_t>(i)].step(k, P[static_cast<size_t>(i)], xt, inbox);
      if (k >= 1) {
        const Eigen::Matrix2Xd pred = ctl[1].cost().peer_prediction(0);
        Vec2 Pp = P0_prev;
        for (Index m = 0; m <= s.Np; ++m) {
          Pp += sc.Ts * plan0_prev.segment<2>(2 * std::min(m, s.Nu - 1));
          if (m >= 1) {
            EXPECT_LT((pred.col(m - 1) - Pp).norm(), 1e-12)
                << to_string(v) << " k " << k << " l " << m;
          }
        }
      }
      plan0_prev = ctl[0].plan();
      P0_prev = P[0];
      EXPECT_EQ(ctl[0].message().numbers(), v == Scheme::Distributed ? 2 + 2 * s.Nu : 5);
      EXPECT_EQ(ctl[0].message().payload.head<2>(), P[0]);  // the position goes out too
      for (Index i = 0; i < 3; ++i)
        inbox[static_cast<size_t>(i)] = ctl[static_cast<size_t>(i)].message();
      for (Index i = 0; i < 3; ++i)
        P[static_cast<size_t>(i)] = robot_step(P[static_cast<size_t>(i)],
                                               ctl[static_cast<size_t>(i)].velocity(), sc.Ts);
      xt = target_step(xt, sc.Ts);
    }
  }
}

// ---------------------------------------------------------------------------------------------
// Validation

TEST(RobotValidation, BadSettingsNameTheField) {
  const Scenario sc;
  const ControllerSettings cs;
  auto run = [](const Scenario& s, const ControllerSettings& c) {
    simulate(s, c, Scheme::Distributed);
  };
  {
    ControllerSettings c = cs;
    c.standoff_radius = -1;
    expect_field([&] { run(sc, c); }, "controller.standoff_radius");
  }
  {
    Scenario s = sc;
    s.robot_start.clear();
    expect_field([&] { run(s, cs); }, "scenario.robot_start");
  }
  {
    Scenario s = sc;
    s.robot_start[1].y() = std::numeric_limits<double>::quiet_NaN();
    expect_field([&] { run(s, cs); }, "scenario.robot_start[1]");
  }
  {
    ControllerSettings c = cs;
    c.Np = 3;
    c.Nu = 4;
    expect_field([&] { run(sc, c); }, "controller.Nu");
  }
  {
    Scenario s = sc;
    s.v_max = 0;
    expect_field([&] { run(s, cs); }, "scenario.v_max");
    s.v_max = std::numeric_limits<double>::infinity();
    expect_field([&] { run(s, cs); }, "scenario.v_max");
  }
  {
    ControllerSettings c = cs;
    c.beta = -0.5;
    expect_field([&] { run(sc, c); }, "controller.beta");
    c = cs;
    c.fgm.tolerance = 0;
    expect_field([&] { run(sc, c); }, "controller.fgm.tolerance");
    c = cs;
    c.safety_distance = 0;
    expect_field([&] { run(sc, c); }, "controller.safety_distance");
  }
  {
    Scenario s = sc;
    s.target_velocity.x() = std::numeric_limits<double>::infinity();
    expect_field([&] { run(s, cs); }, "scenario.target_velocity");
    s = sc;
    s.Ts = -1;
    expect_field([&] { run(s, cs); }, "scenario.Ts");
  }
  {
    RadioSettings radio;
    radio.bits_per_number = 0;
    expect_field([&] { simulate(sc, cs, Scheme::PlanningSet, radio); }, "radio.bits_per_number");
  }
  // Bad bounds given to the solver.
  Quadratic q;
  q.H = Eigen::MatrixXd::Identity(2, 2);
  q.f = VectorXd::Zero(2);
  ProjectedFgm fgm(2);
  VectorXd z = VectorXd::Zero(2);
  const VectorXd ok = VectorXd::Ones(2);
  expect_field([&] { fgm.solve(q, ok, -ok, z); }, "lower[0]");
  VectorXd nan_upper = ok;
  nan_upper[1] = std::numeric_limits<double>::quiet_NaN();
  expect_field([&] { fgm.solve(q, -ok, nan_upper, z); }, "upper[1]");
  expect_field([&] { fgm.solve(q, -VectorXd::Ones(3), ok, z); }, "lower");
  expect_field([&] { ProjectedFgm(0); }, "n");
  expect_field([&] { LocalController(3, sc, cs, Scheme::Distributed); }, "id");
  // The robots run the core's two distributed schemes only.
  expect_field([&] { validate_scheme(Scheme::Centralized); }, "scheme");
  expect_field([&] { LocalController(0, sc, cs, Scheme::Centralized); }, "scheme");
  expect_field([&] { simulate(sc, cs, Scheme::Centralized); }, "scheme");
  expect_field([&] { TrackingCost(cs, 1.0, 2, Scheme::Centralized); }, "scheme");
  EXPECT_EQ(dmpc::parse_scheme("cpdmpc"), Scheme::PlanningSet);
  EXPECT_STREQ(to_string(Scheme::Distributed), "dmpc");
  {  // A CP-DMPC message whose beta is not a planning-set ratio.
    LocalController cp(0, sc, cs, Scheme::PlanningSet);
    dmpc::Inbox<double> in(3);
    in[1].sender = 1;
    in[1].sample = 1;
    in[1].payload = VectorXd::Zero(5);
    in[1].payload[4] = -0.5;
    expect_field([&] { cp.step(2, sc.robot_start[0], Vec4::Zero(), in); }, "inbox[1].payload");
    in[1].payload[4] = std::numeric_limits<double>::quiet_NaN();
    expect_field([&] { cp.step(2, sc.robot_start[0], Vec4::Zero(), in); }, "inbox[1].payload");
  }
  // A message from the wrong sample.
  LocalController c(0, sc, cs, Scheme::Distributed);
  dmpc::Inbox<double> inbox(3);
  inbox[1].sender = 1;
  inbox[1].sample = 4;
  inbox[1].payload = VectorXd::Zero(10);
  expect_field([&] { c.step(2, sc.robot_start[0], Vec4::Zero(), inbox); }, "inbox[1].sample");
  expect_field([&] { c.step(2, sc.robot_start[0], Vec4::Zero(), dmpc::Inbox<double>(2)); },
               "inbox");
}

TEST(RobotMessages, BetaSentOnceIsKeptForThatPeer) {
  // Robot 0 plans with beta = 0.8 and sends it only in its first message; robots 1 and 2 use
  // beta = 1 themselves. From k = 2 on robot 0's messages carry no beta, and robot 1 must keep
  // using the 0.8 it announced (not its own 1) to rebuild robot 0's plan.
  const Scenario sc;
  ControllerSettings s0, s1;
  s0.Np = s1.Np = 6;
  s0.beta = 0.8;
  s0.send_beta_every_sample = false;
  std::vector<LocalController> ctl;
  ctl.emplace_back(0, sc, s0, Scheme::PlanningSet);
  ctl.emplace_back(1, sc, s1, Scheme::PlanningSet);
  ctl.emplace_back(2, sc, s1, Scheme::PlanningSet);
  std::vector<Vec2> P(sc.robot_start);
  Vec4 xt;
  xt << sc.target_start, sc.target_velocity;
  dmpc::Inbox<double> inbox(3);
  VectorXd plan0_prev;
  Vec2 P0_prev = Vec2::Zero();  // set at k = 0, read from k = 2 on
  for (std::int64_t k = 0; k < 8; ++k) {
    for (Index i = 0; i < 3; ++i)
      ctl[static_cast<size_t>(i)].step(k, P[static_cast<size_t>(i)], xt, inbox);
    if (k >= 2) {
      ASSERT_EQ(inbox[0].numbers(), 4);  // no beta in robot 0's message of k-1
      const Eigen::Matrix2Xd pred = ctl[1].cost().peer_prediction(0);
      Vec2 Pp = P0_prev;
      for (Index m = 0; m <= s1.Np; ++m) {
        Pp += sc.Ts * plan0_prev.segment<2>(2 * std::min(m, s1.Nu - 1));
        if (m >= 1) {
          EXPECT_LT((pred.col(m - 1) - Pp).norm(), 1e-12) << "k " << k << " l " << m;
        }
      }
    }
    plan0_prev = ctl[0].plan();
    P0_prev = P[0];
    for (Index i = 0; i < 3; ++i)
      inbox[static_cast<size_t>(i)] = ctl[static_cast<size_t>(i)].message();
    for (Index i = 0; i < 3; ++i)
      P[static_cast<size_t>(i)] = robot_step(P[static_cast<size_t>(i)],
                                             ctl[static_cast<size_t>(i)].velocity(), sc.Ts);
    xt = target_step(xt, sc.Ts);
  }
}

// ---------------------------------------------------------------------------------------------
// Monte-Carlo draws and allocation

TEST(RobotPerturbation, IsSeededAndReproducible) {
  const Scenario base;
  const Perturbation p;
  const Scenario a = perturbed(base, p, 42, 3), b = perturbed(base, p, 42, 3),
                 c = perturbed(base, p, 42, 4);
  EXPECT_EQ(a.target_velocity, b.target_velocity);
  EXPECT_EQ(a.robot_start[2], b.robot_start[2]);
  EXPECT_NE(a.target_velocity, c.target_velocity);
  Perturbation none{0, 0, 0};
  const Scenario d = perturbed(base, none, 1, 0);
  EXPECT_EQ(d.target_velocity, base.target_velocity);
  EXPECT_EQ(d.robot_start[0], base.robot_start[0]);
}

TEST(RobotAllocation, OnlineStepsAndSolvesDoNotAllocate) {
  if (!DMPC_COUNT_ALLOCATIONS) GTEST_SKIP() << "allocation counting is off under ASan";
  for (Scheme v : {Scheme::Distributed, Scheme::PlanningSet}) {
    const Scenario sc;
    const ControllerSettings s;
    std::vector<LocalController> ctl;
    for (Index i = 0; i < 3; ++i) ctl.emplace_back(i, sc, s, v);
    std::vector<Vec2> P(sc.robot_start);
    Vec4 xt;
    xt << sc.target_start, sc.target_velocity;
    dmpc::Inbox<double> inbox(3);
    for (auto& m : inbox) m.payload.setZero(ctl[0].message().numbers());  // sized once
    long allocations = 0;
    for (std::int64_t k = 0; k < 10; ++k) {
      dmpc_test::AllocationWindow window;
      for (Index i = 0; i < 3; ++i)
        ctl[static_cast<size_t>(i)].step(k, P[static_cast<size_t>(i)], xt, inbox);
      for (Index i = 0; i < 3; ++i)
        inbox[static_cast<size_t>(i)] = ctl[static_cast<size_t>(i)].message();
      allocations += window.stop();
      for (Index i = 0; i < 3; ++i)
        P[static_cast<size_t>(i)] = robot_step(P[static_cast<size_t>(i)],
                                               ctl[static_cast<size_t>(i)].velocity(), sc.Ts);
      xt = target_step(xt, sc.Ts);
    }
    EXPECT_EQ(allocations, 0) << to_string(v);
  }
  // The counter does see allocations.
  dmpc_test::AllocationWindow window;
  VectorXd* p = new VectorXd(100);
  const long counted = window.stop();
  delete p;
  EXPECT_GT(counted, 0);
}

}  // namespace
