// Tests of the four-tank plant module. Each check uses something the code under test does not:
// the paper's formulas re-typed here, finite differences, closed-form drain solutions, the
// equilibrium condition itself, or a second route through the model.
#include <dmpc/plants/four_tank/plant.hpp>

#include <gtest/gtest.h>

#include <Eigen/LU>

#include <cmath>
#include <iomanip>
#include <iostream>
#include <regex>
#include <sstream>
#include <vector>

namespace {

using dmpc::InvalidArgument;
using dmpc::plants::four_tank::Flows;
using dmpc::plants::four_tank::FourTankLimits;
using dmpc::plants::four_tank::FourTankParameters;
using dmpc::plants::four_tank::FourTankSimulator;
using dmpc::plants::four_tank::IntegrationError;
using dmpc::plants::four_tank::Levels;
using dmpc::plants::four_tank::Pairing;
using dmpc::plants::four_tank::SimulatorSettings;
namespace pl = dmpc::plants::four_tank;
using Mat = dmpc::Matrix<double>;

constexpr double kG = 9.8 * 3600.0 * 3600.0;  // Table 2 [m/h^2]

// Eq. (29) typed in again from the paper, independently of the library's rhs.
Levels paper_eq29(const Levels& h, const Flows& q) {
  const double a1 = 1.31e-4, a2 = 1.51e-4, a3 = 9.27e-5, a4 = 8.82e-5, S = 0.06;
  const double ga = 0.3, gb = 0.4;
  auto r = [](double x) { return std::sqrt(2.0 * kG * (x > 0 ? x : 0.0)); };
  Levels d;
  d(0) = -a1 / S * r(h(0)) + a3 / S * r(h(2)) + ga / S * q(0);
  d(1) = -a2 / S * r(h(1)) + a4 / S * r(h(3)) + gb / S * q(1);
  d(2) = -a3 / S * r(h(2)) + (1 - gb) / S * q(1);
  d(3) = -a4 / S * r(h(3)) + (1 - ga) / S * q(0);
  return d;
}

template <typename F>
std::string field_of(F&& f) {
  try {
    f();
  } catch (const InvalidArgument& e) {
    return e.field();
  }
  return "<no throw>";
}

// The permutation x_sub = P x_plant built by hand: subsystem 1 = tanks 1, 3; 2 = tanks 2, 4.
Mat hand_state_permutation() {
  Mat P = Mat::Zero(4, 4);
  P(0, 0) = 1;  // x1
  P(1, 2) = 1;  // x3
  P(2, 1) = 1;  // x2
  P(3, 3) = 1;  // x4
  return P;
}
Mat hand_input_permutation(Pairing pairing) {
  Mat P = Mat::Zero(2, 2);
  if (pairing == Pairing::QaToSubsystem1) {
    P(0, 0) = 1;  // u_1 = q_a
    P(1, 1) = 1;
  } else {
    P(0, 1) = 1;  // u_1 = q_b
    P(1, 0) = 1;
  }
  return P;
}

// ---------------------------------------------------------------------------------------------

TEST(FourTankParameters, DefaultsAreTable2) {
  const FourTankParameters p;
  EXPECT_DOUBLE_EQ(p.a1, 1.31e-4);
  EXPECT_DOUBLE_EQ(p.a2, 1.51e-4);
  EXPECT_DOUBLE_EQ(p.a3, 9.27e-5);
  EXPECT_DOUBLE_EQ(p.a4, 8.82e-5);
  EXPECT_DOUBLE_EQ(p.S, 0.06);
  EXPECT_DOUBLE_EQ(p.gamma_a, 0.3);
  EXPECT_DOUBLE_EQ(p.gamma_b, 0.4);
  EXPECT_DOUBLE_EQ(p.g, kG);
  EXPECT_DOUBLE_EQ(p.qa0, 1.63);
  EXPECT_DOUBLE_EQ(p.qb0, 2.00);
  EXPECT_NO_THROW(p.validate());
}

TEST(FourTankParameters, ValidateNamesTheField) {
  auto with = [](auto mutate) {
    FourTankParameters p;
    mutate(p);
    return field_of([&] { p.validate(); });
  };
  EXPECT_EQ(with([](FourTankParameters& p) { p.a3 = 0.0; }), "a3");
  EXPECT_EQ(with([](FourTankParameters& p) { p.a1 = -1e-4; }), "a1");
  EXPECT_EQ(with([](FourTankParameters& p) { p.S = std::nan(""); }), "S");
  EXPECT_EQ(with([](FourTankParameters& p) { p.gamma_a = 0.0; }), "gamma_a");
  EXPECT_EQ(with([](FourTankParameters& p) { p.gamma_b = 1.0; }), "gamma_b");
  EXPECT_EQ(with([](FourTankParameters& p) { p.g = INFINITY; }), "g");
  EXPECT_EQ(with([](FourTankParameters& p) { p.qb0 = 0.0; }), "qb0");
  FourTankParameters bad;
  bad.a4 = std::nan("");
  EXPECT_EQ(field_of([&] { pl::operating_point(bad); }), "a4");
  EXPECT_EQ(field_of([&] { FourTankSimulator sim(bad); }), "a4");
}

TEST(FourTankModel, RhsIsEq29AndDefinedAtEmptyTanks) {
  const FourTankParameters p;
  const std::vector<Levels> hs = {Levels(0.65, 0.65, 0.65, 0.65), Levels(0.3, 1.2, 0.05, 0.9),
                                  Levels(0.0, 0.0, 0.0, 0.0), Levels(-1e-6, 0.4, -0.1, 0.0)};
  const std::vector<Flows> qs = {Flows(1.63, 2.0), Flows(3.26, 0.0), Flows(0.0, 4.0)};
  for (const auto& h : hs)
    for (const auto& q : qs) {
      const Levels d = pl::rhs(p, h, q);
      const Levels e = paper_eq29(h, q);
      ASSERT_TRUE(d.allFinite());
      for (int i = 0; i < 4; ++i) EXPECT_NEAR(d(i), e(i), 1e-12 * (1 + std::abs(e(i))));
    }
  // An empty tank with no inflow stays empty: no outflow below zero.
  EXPECT_EQ(pl::rhs(p, Levels(-1e-3, 0, 0, 0), Flows(0, 0)).norm(), 0.0);
}

TEST(FourTankModel, OperatingPointIsAnEquilibrium) {
  const FourTankParameters p;
  const auto op = pl::operating_point(p);
  const Levels d = pl::rhs(p, op.h, op.q);
  for (int i = 0; i < 4; ++i) {
    EXPECT_LT(std::abs(d(i)), 1e-12) << "tank " << i + 1;
    EXPECT_NEAR(op.h(i), 0.65, 0.05) << "tank " << i + 1;  // sanity only, conventions sec. 6
  }
  EXPECT_LT(paper_eq29(op.h, op.q).cwiseAbs().maxCoeff(), 1e-12);
  EXPECT_EQ(op.q, Flows(1.63, 2.0));
  std::cout << std::setprecision(15) << "[ info     ] operating point h0 = (" << op.h(0) << ", "
            << op.h(1) << ", " << op.h(2) << ", " << op.h(3) << ") m\n";

  // Computed, not hard-coded: another flow pair gives another equilibrium.
  FourTankParameters p2;
  p2.qa0 = 1.0;
  p2.qb0 = 2.5;
  const auto op2 = pl::operating_point(p2);
  EXPECT_LT(pl::rhs(p2, op2.h, op2.q).cwiseAbs().maxCoeff(), 1e-12);
  EXPECT_GT((op2.h - op.h).cwiseAbs().minCoeff(), 1e-3);
}

TEST(FourTankModel, JacobianEqualsCentralFiniteDifferences) {
  const FourTankParameters p;
  const auto op = pl::operating_point(p);
  const std::vector<std::pair<Levels, Flows>> points = {
      {op.h, op.q}, {Levels(0.3, 1.2, 0.05, 0.9), Flows(2.5, 1.0)}};
  for (const auto& [h, q] : points) {
    const auto J = pl::jacobian(p, h, q);
    Eigen::Matrix4d Afd;
    Eigen::Matrix<double, 4, 2> Bfd;
    for (int j = 0; j < 4; ++j) {
      const double e = 1e-6 * h(j);
      Levels hp = h, hm = h;
      hp(j) += e;
      hm(j) -= e;
      Afd.col(j) = (pl::rhs(p, hp, q) - pl::rhs(p, hm, q)) / (2 * e);
    }
    for (int j = 0; j < 2; ++j) {
      const double e = 1e-6 * (1 + q(j));
      Flows qp = q, qm = q;
      qp(j) += e;
      qm(j) -= e;
      Bfd.col(j) = (pl::rhs(p, h, qp) - pl::rhs(p, h, qm)) / (2 * e);
    }
    // Relative 1e-6 of the largest entry of each matrix (zeros must come out as ~0).
    const double sa = Afd.cwiseAbs().maxCoeff(), sb = Bfd.cwiseAbs().maxCoeff();
    for (int r = 0; r < 4; ++r) {
      for (int c = 0; c < 4; ++c) EXPECT_NEAR(J.A(r, c), Afd(r, c), 1e-6 * sa) << r << "," << c;
      for (int c = 0; c < 2; ++c) EXPECT_NEAR(J.B(r, c), Bfd(r, c), 1e-6 * sb) << r << "," << c;
    }
  }
  EXPECT_EQ(field_of([&] { pl::jacobian(p, Levels(0.5, 0.5, 0.0, 0.5), op.q); }), "h[2]");
  EXPECT_EQ(field_of([&] { pl::jacobian(p, op.h, Flows(std::nan(""), 1)); }), "q_a");
}

TEST(FourTankModel, TimeConstantsAreCorrectedAndMatchTheJacobian) {
  const FourTankParameters p;
  const auto op = pl::operating_point(p);
  const Eigen::Vector4d tau = pl::time_constants_hours(p);
  const auto J = pl::jacobian(p, op.h, op.q);
  const auto lin = pl::linearize(p);
  const Eigen::Vector4d a(1.31e-4, 1.51e-4, 9.27e-5, 8.82e-5);
  for (int i = 0; i < 4; ++i) {
    EXPECT_NEAR(tau(i), -1.0 / J.A(i, i), 1e-12 * tau(i));
    EXPECT_NEAR(tau(i), (0.06 / a(i)) * std::sqrt(2 * op.h(i) / kG), 1e-12 * tau(i));
    // Plausible magnitude for this rig: minutes, i.e. 0.01-0.2 h.
    EXPECT_GT(tau(i) * 3600, 60.0);
    EXPECT_LT(tau(i) * 3600, 600.0);
  }
  std::cout << std::setprecision(6) << "[ info     ] tau = (" << tau(0) * 3600 << ", "
            << tau(1) * 3600 << ", " << tau(2) * 3600 << ", " << tau(3) * 3600 << ") s\n";
  // Eq. (32) with the corrected tau is the Jacobian at the operating point.
  EXPECT_LT((lin.A - Mat(J.A)).cwiseAbs().maxCoeff(), 1e-12 * J.A.cwiseAbs().maxCoeff());
  EXPECT_LT((lin.B - Mat(J.B)).cwiseAbs().maxCoeff(), 1e-15);
  EXPECT_DOUBLE_EQ(lin.A(0, 2), 1 / tau(2));
  EXPECT_DOUBLE_EQ(lin.A(1, 3), 1 / tau(3));
  Mat C = Mat::Zero(2, 4);
  C(0, 0) = C(1, 1) = 1;
  EXPECT_EQ(lin.C, C);
}

// det(C (sI - A)^-1 B) of a 2x2 model, evaluated directly (Eigen's LU), not from the formula
// the function under test uses.
double transfer_determinant(const Mat& A, const Mat& B, const Mat& C, double s) {
  const Mat G = C * (s * Mat::Identity(A.rows(), A.cols()) - A).partialPivLu().solve(B);
  return G.determinant();
}

TEST(FourTankModel, NonminimumPhaseZeroIsWhereTheTransferDeterminantVanishes) {
  const FourTankParameters p;  // gamma_a + gamma_b = 0.7 < 1: non-minimum phase
  const auto zero = pl::nonminimum_phase_zero_per_hour(p);
  ASSERT_TRUE(zero.has_value());
  const double s0 = *zero;
  ASSERT_GT(s0, 0.0);
  const auto J = pl::jacobian(p, pl::operating_point(p).h, pl::operating_point(p).q);
  Mat C = Mat::Zero(2, 4);
  C(0, 0) = C(1, 1) = 1;
  const Mat A = J.A, B = J.B;
  const double d0 = transfer_determinant(A, B, C, 0.0);
  EXPECT_LT(std::abs(transfer_determinant(A, B, C, s0)), 1e-9 * std::abs(d0));
  EXPECT_LT(transfer_determinant(A, B, C, s0 * (1 - 1e-6)) *
                transfer_determinant(A, B, C, s0 * (1 + 1e-6)),
            0.0);
  // The only sign change on the positive real axis (a grid up to 100 times the zero).
  int changes = 0;
  for (int k = 0; k < 2000; ++k) {
    const double a = s0 * 0.05 * k, b = s0 * 0.05 * (k + 1);
    if (transfer_determinant(A, B, C, a) * transfer_determinant(A, B, C, b) < 0) ++changes;
  }
  EXPECT_EQ(changes, 1);
  // The sampled model (ZOH, 5 s) has its zero at about exp(s0 Ts) (a zero does not map exactly).
  const double Ts_h = 5.0 / 3600.0;
  const auto zoh = pl::centralized_model_zoh(p, 5.0);
  const Mat Ad = zoh.subsystem(0).A, Bd = zoh.subsystem(0).couplings.at(0).B,
            Cd = zoh.subsystem(0).C;
  const double z0 = std::exp(s0 * Ts_h);
  EXPECT_LT(transfer_determinant(Ad, Bd, Cd, z0 * (1 - 1e-4)) *
                transfer_determinant(Ad, Bd, Cd, z0 * (1 + 1e-4)),
            0.0);
  std::cout << std::setprecision(6) << "[ info     ] s0 = " << s0 << " 1/h = " << s0 / 3600
            << " 1/s, exp(s0 Ts) = " << z0 << "\n";

  FourTankParameters minimum_phase;  // gamma_a + gamma_b = 1.3 > 1
  minimum_phase.gamma_a = 0.7;
  minimum_phase.gamma_b = 0.6;
  EXPECT_FALSE(pl::nonminimum_phase_zero_per_hour(minimum_phase).has_value());
  const auto Jm = pl::jacobian(minimum_phase, pl::operating_point(minimum_phase).h,
                               pl::operating_point(minimum_phase).q);
  const Mat Am = Jm.A, Bm = Jm.B;
  for (int k = 0; k < 2000; ++k)
    EXPECT_GT(transfer_determinant(Am, Bm, C, s0 * 0.05 * k) *
                  transfer_determinant(Am, Bm, C, s0 * 0.05 * (k + 1)),
              0.0)
        << "k = " << k;
  FourTankParameters bad;
  bad.gamma_a = 1.5;
  EXPECT_THROW(pl::nonminimum_phase_zero_per_hour(bad), InvalidArgument);
}

TEST(FourTankModel, ZohSampleTimeIsConvertedFromSeconds) {
  const FourTankParameters p;
  const Eigen::Vector4d tau_h = pl::time_constants_hours(p);
  const auto d = pl::centralized_model_zoh(p, 5.0);
  const Mat Ad = d.subsystem(0).A;
  // A_c is upper triangular, so diag(exp(A_c T)) = exp(-T / tau_i) with T = 5 s = 5/3600 h.
  for (int i = 0; i < 4; ++i) EXPECT_NEAR(Ad(i, i), std::exp(-5.0 / 3600.0 / tau_h(i)), 1e-13);
  EXPECT_EQ(field_of([&] { pl::centralized_model_zoh(p, 0.0); }), "Ts_seconds");
  EXPECT_EQ(field_of([&] { pl::subsystem_model_zoh(p, Pairing::QaToSubsystem1, NAN); }),
            "Ts_seconds");
}

// Runs the CVODE plant and the ZOH linear model side by side from the operating point with
// piecewise-constant flow deviations of relative size `rel`; returns (max |x_nl - x_lin|,
// max |x_lin|) over all states and samples.
std::pair<double, double> linear_vs_nonlinear(double rel, int samples) {
  const FourTankParameters p;
  const auto op = pl::operating_point(p);
  const double Ts = 5.0;
  const auto d = pl::centralized_model_zoh(p, Ts);
  const Mat Ad = d.subsystem(0).A, Bd = d.input_matrix(0, 0);
  FourTankSimulator sim(p);
  Eigen::VectorXd x = Eigen::VectorXd::Zero(4);
  double err = 0, size = 0;
  for (int k = 0; k < samples; ++k) {
    Eigen::Vector2d du;
    if (k < samples / 3)
      du << rel * op.q(0), 0.0;
    else if (k < 2 * samples / 3)
      du << rel * op.q(0), -rel * op.q(1);
    else
      du << -rel * op.q(0), rel * op.q(1);
    x = Ad * x + Bd * du;
    const Levels h = sim.step(op.q + du, Ts);
    err = std::max(err, (h - op.h - x).cwiseAbs().maxCoeff());
    size = std::max(size, x.cwiseAbs().maxCoeff());
  }
  return {err, size};
}

TEST(FourTankSimulator, SmallStepsMatchTheZohLinearModel) {
  // 1% flow steps over 450 s (90 samples of 5 s): the linearisation error is second order in
  // the deviation. Tolerance: 0.5% of the largest deviation (observed: 0.15%, 1.4e-5 m of 9 mm).
  const auto [err1, size1] = linear_vs_nonlinear(0.01, 90);
  EXPECT_GT(size1, 2e-3);  // the steps move the levels by millimetres
  EXPECT_LT(err1, 0.005 * size1) << "err " << err1 << " size " << size1;
  // Halving the steps quarters the mismatch: the model is the plant's tangent, and the CVODE
  // error (tolerance 1e-8 relative) is far below either mismatch.
  const auto [err2, size2] = linear_vs_nonlinear(0.005, 90);
  EXPECT_NEAR(size1 / size2, 2.0, 1e-9);
  EXPECT_GT(err1 / err2, 3.6);
  EXPECT_LT(err1 / err2, 4.4);
}

TEST(FourTankSimulator, DrainingMatchesTheClosedFormAndStaysFinite) {
  // With both pumps off, tanks 3 and 4 drain alone: dh/dt = -k sqrt(h), k = (a/S) sqrt(2 g),
  // so sqrt(h(t)) = sqrt(h0) - k t / 2 until the tank is empty.
  const FourTankParameters p;
  const auto op = pl::operating_point(p);
  FourTankSimulator sim(p);
  const double k3 = 9.27e-5 / 0.06 * std::sqrt(2 * kG), k4 = 8.82e-5 / 0.06 * std::sqrt(2 * kG);
  for (int n = 1; n <= 20; ++n) {
    const Levels h = sim.step(Flows(0, 0), 5.0);
    const double t_h = n * 5.0 / 3600.0;
    const double s3 = std::sqrt(op.h(2)) - k3 * t_h / 2, s4 = std::sqrt(op.h(3)) - k4 * t_h / 2;
    ASSERT_GT(s3, 0);
    EXPECT_NEAR(h(2), s3 * s3, 1e-7) << "t = " << n * 5 << " s";
    EXPECT_NEAR(h(3), s4 * s4, 1e-7) << "t = " << n * 5 << " s";
  }
  // Keep going well past the moment every tank is empty (~240 s for tanks 3, 4, then 1, 2).
  double lowest = 0;
  for (int n = 0; n < 200; ++n) {
    const Levels h = sim.step(Flows(0, 0), 5.0);
    ASSERT_TRUE(h.allFinite()) << "t = " << sim.time_seconds();
    lowest = std::min(lowest, h.minCoeff());
  }
  EXPECT_LT(sim.levels().cwiseAbs().maxCoeff(), 1e-6);
  EXPECT_GT(lowest, -1e-6);  // undershoot below empty of the order of the tolerance
  EXPECT_TRUE(sim.last_violations().any_level());
  EXPECT_GT(sim.level_violation_steps(), 0);
  // Refilling works from the empty state.
  for (int n = 0; n < 20; ++n) sim.step(op.q, 5.0);
  EXPECT_GT(sim.levels().minCoeff(), 0.01);
  EXPECT_TRUE(sim.levels().allFinite());
}

TEST(FourTankSimulator, LargeStepDrainsOneTankWithoutNaN) {
  // Pump b off, pump a at its maximum: tank 3 (fed only by b) empties; tank 2 is still fed
  // by tank 4. Pump limits are reported, not enforced.
  const FourTankParameters p;
  FourTankSimulator sim(p);
  for (int n = 0; n < 300; ++n) {
    const Levels h = sim.step(Flows(3.26, 0.0), 5.0);
    ASSERT_TRUE(h.allFinite());
  }
  EXPECT_LT(std::abs(sim.levels()(2)), 1e-6);
  EXPECT_GT(sim.levels()(1), 0.2);
  EXPECT_TRUE(sim.last_violations().level[2]);
  EXPECT_EQ(sim.flow_violation_steps(), 0);
  sim.step(Flows(5.0, -1.0), 5.0);  // beyond both pump limits: integrated, but reported
  EXPECT_TRUE(sim.last_violations().flow[0]);
  EXPECT_TRUE(sim.last_violations().flow[1]);
  EXPECT_EQ(sim.flow_violation_steps(), 1);
}

TEST(FourTankSimulator, RejectsNonFiniteFlowsAndTimes) {
  FourTankSimulator sim;
  const Levels before = sim.levels();
  EXPECT_EQ(field_of([&] { sim.step(Flows(std::nan(""), 2.0), 5.0); }), "q_a");
  EXPECT_EQ(field_of([&] { sim.step(Flows(1.63, INFINITY), 5.0); }), "q_b");
  EXPECT_EQ(field_of([&] { sim.step(Flows(1.63, 2.0), std::nan("")); }), "dt_seconds");
  EXPECT_EQ(field_of([&] { sim.step(Flows(1.63, 2.0), 0.0); }), "dt_seconds");
  EXPECT_EQ(sim.levels(), before);
  EXPECT_EQ(sim.time_seconds(), 0.0);
  EXPECT_EQ(field_of(
                [&] { FourTankSimulator s(FourTankParameters{}, Levels(0.5, -0.1, 0.5, 0.5)); }),
            "h_initial_m[1]");
  SimulatorSettings bad;
  bad.max_steps = 0;
  EXPECT_EQ(field_of([&] { FourTankSimulator s(FourTankParameters{}, bad); }), "max_steps");
  bad = SimulatorSettings{};
  bad.limits.qa_max = -1;
  EXPECT_EQ(field_of([&] { FourTankSimulator s(FourTankParameters{}, bad); }), "limits.qa_max");
}

TEST(FourTankSimulator, CvodeFailureThrowsIntegrationErrorNamingTheTime) {
  SimulatorSettings s;
  s.max_steps = 1;  // far too few internal steps for a 5 s interval after a flow step
  const FourTankParameters p;
  const auto op = pl::operating_point(p);
  FourTankSimulator sim(p, s);
  sim.reset(op.h, 1000.0);
  try {
    sim.step(Flows(3.0, 0.5), 5.0);
    FAIL() << "no IntegrationError";
  } catch (const IntegrationError& e) {
    const std::string what = e.what();
    EXPECT_LT(e.flag(), 0);
    EXPECT_GE(e.time_seconds(), 1000.0);
    EXPECT_LT(e.time_seconds(), 1005.0);
    std::ostringstream t;
    t << std::setprecision(12) << e.time_seconds();
    EXPECT_NE(what.find("t = " + t.str() + " s"), std::string::npos) << what;
    EXPECT_TRUE(std::regex_search(what, std::regex("t = 100[0-4](\\.[0-9]+)? s"))) << what;
    EXPECT_NE(what.find("state h = ["), std::string::npos) << what;
    EXPECT_NE(what.find("CV_TOO_MUCH_WORK"), std::string::npos) << what;
    EXPECT_TRUE(e.state().allFinite());
  } catch (...) {
    FAIL() << "wrong exception type";
  }
  // Nothing was handed back or changed.
  EXPECT_EQ(sim.levels(), op.h);
  EXPECT_EQ(sim.time_seconds(), 1000.0);
  EXPECT_EQ(sim.steps(), 0);
  // std::runtime_error is the base.
  EXPECT_THROW(sim.step(Flows(3.0, 0.5), 5.0), std::runtime_error);
}

TEST(FourTankSimulator, ContinuingWithUnchangedFlowsEqualsRestarting) {
  // Unchanged flows continue CVODE's history; a reset forces CVodeReInit. Compared with a
  // reference at reltol 1e-13: continuing and one long interval stay within 1e-7 m; restarting
  // at every one of 40 samples accumulates about one tolerance per restart, so within 1e-6 m.
  const FourTankParameters p;
  const Flows q(2.4, 1.1);
  SimulatorSettings tight;
  tight.reltol = 1e-13;
  tight.abstol_m = 1e-15;
  FourTankSimulator ref(p, tight), cont(p), restart(p), once(p);
  for (int n = 0; n < 40; ++n) {
    ref.step(q, 5.0);
    cont.step(q, 5.0);
    restart.step(q, 5.0);
    restart.reset(restart.levels(), restart.time_seconds());
  }
  once.step(q, 200.0);
  EXPECT_DOUBLE_EQ(cont.time_seconds(), 200.0);
  EXPECT_DOUBLE_EQ(restart.time_seconds(), 200.0);
  EXPECT_LT((cont.levels() - ref.levels()).cwiseAbs().maxCoeff(), 1e-7);
  EXPECT_LT((once.levels() - ref.levels()).cwiseAbs().maxCoeff(), 1e-7);
  EXPECT_LT((restart.levels() - ref.levels()).cwiseAbs().maxCoeff(), 1e-6);
  EXPECT_LT(cont.cvode_steps(), restart.cvode_steps());  // the history really was kept
  EXPECT_GT((ref.levels() - pl::operating_point(p).h).cwiseAbs().maxCoeff(), 0.05);
  // Moving keeps the integrator alive.
  FourTankSimulator moved = std::move(cont);
  moved.step(q, 5.0);
  EXPECT_DOUBLE_EQ(moved.time_seconds(), 205.0);
  EXPECT_EQ(moved.steps(), 41);
  // The DQ Jacobian path gives the same trajectory.
  SimulatorSettings dq;
  dq.analytic_jacobian = false;
  FourTankSimulator sim_dq(p, dq);
  sim_dq.step(q, 200.0);
  EXPECT_LT((sim_dq.levels() - ref.levels()).cwiseAbs().maxCoeff(), 1e-7);
}

// ---------------------------------------------------------------------------------------------
// Pairing and the split into subsystems (eqs. 33-34)

TEST(FourTankSubsystems, QaToSubsystem1OwnInputActsOnH1) {
  const FourTankParameters p;
  const double ga = 0.3, gb = 0.4, S = 0.06;
  const auto m = pl::subsystem_model(p, Pairing::QaToSubsystem1);
  ASSERT_EQ(m.subsystems(), 2);
  for (int i = 0; i < 2; ++i) {
    EXPECT_EQ(m.states(i), 2);
    EXPECT_EQ(m.inputs(i), 1);
    EXPECT_EQ(m.outputs(i), 1);
  }
  const auto& s1 = m.subsystem(0);
  auto B1 = [&](dmpc::Index j) { return m.input_matrix(0, j); };
  auto B2 = [&](dmpc::Index j) { return m.input_matrix(1, j); };
  // Subsystem 1 (x1, x3): own u_1 = q_a into tank 1 only; neighbour q_b into tank 3.
  EXPECT_DOUBLE_EQ(B1(0)(0, 0), ga / S);
  EXPECT_EQ(B1(0)(1, 0), 0.0);
  EXPECT_EQ(B1(1)(0, 0), 0.0);
  EXPECT_DOUBLE_EQ(B1(1)(1, 0), (1 - gb) / S);
  // Subsystem 2 (x2, x4): own u_2 = q_b into tank 2; neighbour q_a into tank 4.
  EXPECT_DOUBLE_EQ(B2(1)(0, 0), gb / S);
  EXPECT_EQ(B2(1)(1, 0), 0.0);
  EXPECT_DOUBLE_EQ(B2(0)(1, 0), (1 - ga) / S);
  EXPECT_EQ(B2(0)(0, 0), 0.0);
  EXPECT_TRUE(m.coupled(0, 1));
  EXPECT_TRUE(m.coupled(1, 0));
  EXPECT_EQ(s1.C(0, 0), 1.0);
  EXPECT_EQ(s1.C(0, 1), 0.0);
  EXPECT_EQ(pl::owned_pump(0, Pairing::QaToSubsystem1), 0);
  EXPECT_EQ(pl::owned_pump(1, Pairing::QaToSubsystem1), 1);
}

TEST(FourTankSubsystems, QbToSubsystem1OwnInputActsOnTank3) {
  const FourTankParameters p;
  const double ga = 0.3, gb = 0.4, S = 0.06;
  const auto m = pl::subsystem_model(p, Pairing::QbToSubsystem1);
  auto B1 = [&](dmpc::Index j) { return m.input_matrix(0, j); };
  auto B2 = [&](dmpc::Index j) { return m.input_matrix(1, j); };
  // Subsystem 1 owns q_b: it reaches h1 only through tank 3.
  EXPECT_EQ(B1(0)(0, 0), 0.0);
  EXPECT_DOUBLE_EQ(B1(0)(1, 0), (1 - gb) / S);
  EXPECT_DOUBLE_EQ(B1(1)(0, 0), ga / S);  // neighbour q_a into tank 1
  EXPECT_EQ(B1(1)(1, 0), 0.0);
  // Subsystem 2 owns q_a: into tank 4; neighbour q_b into tank 2.
  EXPECT_EQ(B2(1)(0, 0), 0.0);
  EXPECT_DOUBLE_EQ(B2(1)(1, 0), (1 - ga) / S);
  EXPECT_DOUBLE_EQ(B2(0)(0, 0), gb / S);
  EXPECT_EQ(pl::owned_pump(0, Pairing::QbToSubsystem1), 1);
  EXPECT_EQ(pl::owned_pump(1, Pairing::QbToSubsystem1), 0);
  // Discretised, the own input still reaches h1 (through tank 3) within one sample.
  const auto d = pl::subsystem_model_zoh(p, Pairing::QbToSubsystem1, 5.0);
  EXPECT_GT(d.input_matrix(0, 0)(0, 0), 0.0);
  EXPECT_GT(d.input_matrix(0, 0)(1, 0), 0.0);
}

TEST(FourTankSubsystems, BothPairingsReassembleTheCentralizedPlant) {
  const FourTankParameters p;
  const Mat Px = hand_state_permutation();
  for (Pairing pairing : {Pairing::QaToSubsystem1, Pairing::QbToSubsystem1}) {
    SCOPED_TRACE(pl::to_string(pairing));
    const Mat Pu = hand_input_permutation(pairing);
    EXPECT_EQ(pl::state_permutation(), Px);
    EXPECT_EQ(pl::input_permutation(pairing), Pu);
    // Continuous: stacked subsystems, permuted back to plant order, are eqs. (31)-(32).
    const auto m = pl::subsystem_model(p, pairing);
    const auto lin = pl::linearize(p);
    EXPECT_LT((Px.transpose() * m.stacked_A() * Px - lin.A).cwiseAbs().maxCoeff(), 1e-12);
    EXPECT_LT((Px.transpose() * m.stacked_B() * Pu - lin.B).cwiseAbs().maxCoeff(), 1e-12);
    EXPECT_LT((m.stacked_C() * Px - lin.C).cwiseAbs().maxCoeff(), 0.0 + 1e-300);
    // Discrete: the subsystems discretised one by one equal the centralized ZOH model.
    const auto md = pl::subsystem_model_zoh(p, pairing, 5.0);
    const auto cd = pl::centralized_model_zoh(p, 5.0);
    const Mat Ac = cd.subsystem(0).A, Bc = cd.input_matrix(0, 0);
    EXPECT_LT((Px.transpose() * md.stacked_A() * Px - Ac).cwiseAbs().maxCoeff(), 1e-12);
    EXPECT_LT((Px.transpose() * md.stacked_B() * Pu - Bc).cwiseAbs().maxCoeff(), 1e-12);
    // Mapping helpers agree with the permutations and invert each other.
    const Eigen::Vector4d x(1, 2, 3, 4);
    const Eigen::Vector2d u(5, 6);
    EXPECT_EQ(pl::states_to_subsystem_order(x), Eigen::Vector4d(Px * x));
    EXPECT_EQ(pl::states_to_plant_order(pl::states_to_subsystem_order(x)), x);
    EXPECT_EQ(pl::inputs_to_subsystem_order(u, pairing), Eigen::Vector2d(Pu * u));
    EXPECT_EQ(pl::inputs_to_plant_order(pl::inputs_to_subsystem_order(u, pairing), pairing), u);
    // One step of the split model equals one step of the centralized model.
    const Eigen::VectorXd xs = md.stacked_A() * Px * Eigen::VectorXd(x) +
                               md.stacked_B() * Pu * Eigen::VectorXd(u);
    const Eigen::VectorXd xc = Ac * Eigen::VectorXd(x) + Bc * Eigen::VectorXd(u);
    EXPECT_LT((Px.transpose() * xs - xc).cwiseAbs().maxCoeff(), 1e-12);
  }
}

// ---------------------------------------------------------------------------------------------

TEST(FourTankSchedule, BoundariesFollowTheConventions) {
  EXPECT_EQ(pl::setpoint(0.0), Eigen::Vector2d(0.65, 0.65));
  EXPECT_EQ(pl::setpoint(1000.0), Eigen::Vector2d(0.65, 0.65));
  EXPECT_EQ(pl::setpoint(1005.0), Eigen::Vector2d(0.30, 0.30));
  EXPECT_EQ(pl::setpoint(3000.0), Eigen::Vector2d(0.30, 0.30));
  EXPECT_EQ(pl::setpoint(3005.0), Eigen::Vector2d(0.50, 0.75));
  EXPECT_EQ(pl::setpoint(6000.0), Eigen::Vector2d(0.50, 0.75));
  EXPECT_EQ(field_of([] { pl::setpoint(std::nan("")); }), "t_seconds");
  EXPECT_EQ(field_of([] { pl::setpoint(-5.0); }), "t_seconds");
}

TEST(FourTankLimits, RigValuesAndChecks) {
  const FourTankLimits l;
  EXPECT_EQ(l.q_max(), Flows(3.26, 4.0));
  EXPECT_EQ(l.q_min, 0.0);
  EXPECT_EQ(l.level_min, 0.2);
  EXPECT_EQ(l.level_max(), Levels(1.36, 1.36, 1.30, 1.30));
  const auto ok = pl::check_limits(l, Levels(0.65, 0.65, 0.65, 0.65), Flows(1.63, 2.0));
  EXPECT_FALSE(ok.any());
  const auto bad = pl::check_limits(l, Levels(0.1, 1.35, 1.31, 0.65), Flows(3.27, -0.1));
  EXPECT_TRUE(bad.flow[0]);
  EXPECT_TRUE(bad.flow[1]);
  EXPECT_TRUE(bad.level[0]);
  EXPECT_FALSE(bad.level[1]);
  EXPECT_TRUE(bad.level[2]);
  EXPECT_FALSE(bad.level[3]);
}

}  // namespace
