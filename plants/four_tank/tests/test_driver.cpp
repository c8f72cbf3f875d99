// Tests of the four-tank closed-loop driver (closed_loop.hpp). The driver is checked by replay:
// the recorded flows, applied open loop to a fresh simulator, must give the recorded levels, and
// a fresh controller fed the recorded levels (mapped by this test's own permutation matrices)
// must give the recorded inputs, bit for bit. IAE and ISE are summed here from the records.
#include <dmpc/dmpc.hpp>
#include <dmpc/plants/four_tank.hpp>

#include <gtest/gtest.h>

#include <cmath>
#include <functional>
#include <stdexcept>
#include <string>
#include <vector>

namespace {

namespace pl = dmpc::plants::four_tank;
using Vec = dmpc::Vector<double>;
using Mat = dmpc::Matrix<double>;

constexpr double kTs = 5.0;

std::string field_of(const std::function<void()>& f) {
  try {
    f();
  } catch (const dmpc::InvalidArgument& e) {
    return e.field();
  }
  return "<no exception>";
}

struct Case {
  dmpc::Scheme scheme;
  pl::Pairing pairing;
  bool preview;
};

class FourTankDriver : public ::testing::TestWithParam<Case> {};

TEST_P(FourTankDriver, RecordsReplayBitForBit) {
  const Case cs = GetParam();
  const long K = 120;  // 600 s: the first set-point change (1000 s) is inside the preview
  const pl::FourTankParameters p;
  const auto model = pl::subsystem_model_zoh(p, cs.pairing, kTs);
  pl::TuningOptions t;
  t.pairing = cs.pairing;
  const auto tuning = pl::make_tuning(model, t, p);
  auto c = dmpc::make_controller(model, tuning, cs.scheme);
  pl::ClosedLoopOptions o;
  o.pairing = cs.pairing;
  o.samples = K;
  o.preview = cs.preview;
  long calls = 0;
  o.on_sample = [&](const pl::ClosedLoopSample& s, const dmpc::Controller<double>& ctl) {
    EXPECT_EQ(s.k, calls);
    EXPECT_EQ(&ctl, c.get());
    ++calls;
  };
  const pl::ClosedLoopResult r = pl::run_closed_loop(*c, o);
  ASSERT_TRUE(r.completed) << r.error;
  EXPECT_EQ(calls, K);
  ASSERT_EQ(r.samples.size(), static_cast<size_t>(K + 1));

  // Open-loop replay of the recorded flows.
  pl::FourTankSimulator sim(p);
  for (long k = 0; k < K; ++k) {
    const auto& w = r.samples[static_cast<size_t>(k)];
    ASSERT_EQ(w.h_m, sim.levels()) << "k " << k;
    sim.step(w.q_m3_per_h, kTs);
  }
  EXPECT_EQ(r.samples.back().h_m, sim.levels());
  EXPECT_EQ(r.cvode_steps, sim.cvode_steps());

  // Controller replay with this test's own maps: x = P_x (h - h0), u_plant = P_u' u.
  const pl::OperatingPoint op = pl::operating_point(p);
  const Mat Px = pl::state_permutation(), Pu = pl::input_permutation(cs.pairing);
  auto c2 = dmpc::make_controller(model, tuning, cs.scheme);
  c2->reset(Vec::Zero(4), Vec::Zero(2));
  Mat ref(2, tuning.horizon.prediction);
  Vec u(2);
  double iae = 0, ise = 0;
  pl::Flows q_prev = op.q;
  long problems = 0;
  for (long k = 0; k < K; ++k) {
    const auto& w = r.samples[static_cast<size_t>(k)];
    const Vec x = Px * (w.h_m - op.h);
    for (Eigen::Index l = 0; l < ref.cols(); ++l) {
      const double tr = kTs * static_cast<double>(k + 1 + (cs.preview ? l : 0));
      const Eigen::Vector2d rr = pl::setpoint(tr);
      ref(0, l) = rr(0) - op.h(0);
      ref(1, l) = rr(1) - op.h(1);
    }
    c2->step(x, ref, u);
    ASSERT_EQ(w.u(0), u(0)) << "k " << k;
    ASSERT_EQ(w.u(1), u(1)) << "k " << k;
    const Vec q = op.q + Pu.transpose() * u;
    EXPECT_NEAR(w.q_m3_per_h(0), q(0), 1e-15);
    EXPECT_NEAR(w.q_m3_per_h(1), q(1), 1e-15);
    EXPECT_EQ(w.dq_m3_per_h, w.q_m3_per_h - q_prev);
    q_prev = w.q_m3_per_h;
    EXPECT_EQ(w.t_seconds, kTs * static_cast<double>(k));
    EXPECT_EQ(w.r_m, pl::setpoint(w.t_seconds));
    EXPECT_TRUE(std::isfinite(w.step_us) && w.step_us >= 0.0);
    long sent = 0;
    for (const auto& m : c2->last_messages()) sent += static_cast<long>(m.numbers());
    EXPECT_EQ(w.numbers_sent, sent);
    problems += static_cast<long>(c2->last_reports().size());
    if (k >= 1) {
      const double e1 = w.h_m(0) - w.r_m(0), e2 = w.h_m(1) - w.r_m(1);
      iae += (std::abs(e1) + std::abs(e2)) * kTs;
      ise += (e1 * e1 + e2 * e2) * kTs;
    }
  }
  const auto& last = r.samples.back();
  EXPECT_EQ(last.k, K);
  EXPECT_EQ(last.t_seconds, kTs * static_cast<double>(K));
  EXPECT_EQ(last.q_m3_per_h, r.samples[static_cast<size_t>(K - 1)].q_m3_per_h);  // held
  EXPECT_EQ(last.dq_m3_per_h, pl::Flows::Zero());
  EXPECT_TRUE(std::isnan(last.step_us));
  EXPECT_EQ(last.numbers_sent, 0);
  const double e1 = last.h_m(0) - last.r_m(0), e2 = last.h_m(1) - last.r_m(1);
  iae += (std::abs(e1) + std::abs(e2)) * kTs;
  ise += (e1 * e1 + e2 * e2) * kTs;
  EXPECT_NEAR(r.iae, iae, 1e-12 * iae);
  EXPECT_NEAR(r.ise, ise, 1e-12 * ise);
  long counted = 0;
  for (const auto& kv : r.status_counts) counted += kv.second;
  EXPECT_EQ(counted, problems);
  EXPECT_EQ(r.status_count(dmpc::StepStatus::Infeasible), 0);
  EXPECT_LE(r.max_bound_violation, 1e-12);  // exact pump bounds
}

INSTANTIATE_TEST_SUITE_P(
    Cases, FourTankDriver,
    ::testing::Values(Case{dmpc::Scheme::Centralized, pl::Pairing::QaToSubsystem1, false},
                      Case{dmpc::Scheme::Distributed, pl::Pairing::QbToSubsystem1, false},
                      Case{dmpc::Scheme::PlanningSet, pl::Pairing::QaToSubsystem1, true}),
    [](const auto& case_info) {
      return std::string(dmpc::to_string(case_info.param.scheme)) +
             (case_info.param.pairing == pl::Pairing::QaToSubsystem1 ? "_qa" : "_qb") +
             (case_info.param.preview ? "_preview" : "");
    });

TEST(FourTankDriverErrors, AnExceptionEndsTheRunAndIsReported) {
  const pl::FourTankParameters p;
  const auto model = pl::subsystem_model_zoh(p, pl::Pairing::QaToSubsystem1, kTs);
  auto c = dmpc::make_controller(model, pl::make_tuning(model, {}), dmpc::Scheme::PlanningSet);
  pl::ClosedLoopOptions o;
  o.samples = 10;
  // From the callback, after the plant has stepped sample 3: four samples are done.
  o.on_sample = [](const pl::ClosedLoopSample& s, const dmpc::Controller<double>&) {
    if (s.k == 3) throw std::runtime_error("stop here");
  };
  pl::ClosedLoopResult r = pl::run_closed_loop(*c, o);
  EXPECT_FALSE(r.completed);
  EXPECT_NE(r.error.find("at sample 3"), std::string::npos) << r.error;
  EXPECT_NE(r.error.find("stop here"), std::string::npos) << r.error;
  ASSERT_EQ(r.samples.size(), 5u);
  EXPECT_EQ(r.samples.back().t_seconds, 4 * kTs);

  // From the plant: CVODE allowed a single internal step cannot finish the first interval.
  o.on_sample = nullptr;
  o.simulator.max_steps = 1;
  r = pl::run_closed_loop(*c, o);
  EXPECT_FALSE(r.completed);
  EXPECT_NE(r.error.find("at sample 0"), std::string::npos) << r.error;
  ASSERT_EQ(r.samples.size(), 2u);  // sample 0 and the plant as it was left, at t = 0
  EXPECT_EQ(r.samples.back().t_seconds, 0.0);
}

TEST(FourTankDriverErrors, BadOptionsAreRejectedBeforeAnythingRuns) {
  const pl::FourTankParameters p;
  const auto model = pl::subsystem_model_zoh(p, pl::Pairing::QaToSubsystem1, kTs);
  auto c = dmpc::make_controller(model, pl::make_tuning(model, {}), dmpc::Scheme::Distributed);
  pl::ClosedLoopOptions o;
  o.Ts_seconds = 0;
  EXPECT_EQ(field_of([&] { pl::run_closed_loop(*c, o); }), "Ts_seconds");
  o = pl::ClosedLoopOptions{};
  o.samples = 0;
  EXPECT_EQ(field_of([&] { pl::run_closed_loop(*c, o); }), "samples");
  o = pl::ClosedLoopOptions{};
  o.parameters.a1 = -1;
  EXPECT_EQ(field_of([&] { pl::run_closed_loop(*c, o); }), "a1");
  o = pl::ClosedLoopOptions{};
  o.simulator.reltol = 0;
  EXPECT_EQ(field_of([&] { pl::run_closed_loop(*c, o); }), "reltol");
  // A controller of another plant.
  const auto scalar = dmpc::make_single_model<double>(Mat::Constant(1, 1, 0.9),
                                                      Mat::Constant(1, 1, 1.0),
                                                      Mat::Constant(1, 1, 1.0), 5.0);
  auto other = dmpc::make_controller(
      scalar,
      dmpc::Tuning<double>::uniform(scalar,
                                    {.horizon = dmpc::Horizon::make(2, 1), .move_weight = 1.0}),
      dmpc::Scheme::Centralized);
  EXPECT_EQ(field_of([&] { pl::run_closed_loop(*other, pl::ClosedLoopOptions{}); }), "controller");
}

// Kalman filters with an input disturbance model for the two-tank subsystems (2 states, 1
// output each): one centralized filter for CMPC, one local filter per subsystem otherwise.
std::vector<dmpc::LocalEstimator<double>> input_disturbance_estimators(
    const dmpc::CoupledModel<double>& model, dmpc::Scheme scheme) {
  auto settings = [](Eigen::Index nx, Eigen::Index n) {
    dmpc::EstimatorSettings<double> s;
    s.disturbance.kind = dmpc::DisturbanceKind::Input;
    s.W = 1e-8 * Mat::Identity(nx + n, nx + n);
    s.W.bottomRightCorner(n, n) = 1e-6 * Mat::Identity(n, n);
    s.V = 1e-6 * Mat::Identity(n, n);
    return s;
  };
  std::vector<dmpc::LocalEstimator<double>> est;
  if (scheme == dmpc::Scheme::Centralized)
    est.push_back(dmpc::LocalEstimator<double>::centralized(model, settings(4, 2)));
  else
    for (Eigen::Index i = 0; i < 2; ++i)
      est.push_back(dmpc::LocalEstimator<double>::make(model, i, settings(2, 1)));
  return est;
}

// One sample of the filters on the measured levels y and the applied input: each local filter
// takes its own level (one per subsystem), the centralized one both; x^ is their stacked
// estimate.
void update_estimators(const dmpc::CoupledModel<double>& model, const Vec& y, const Vec& u,
                       std::vector<dmpc::LocalEstimator<double>>& est, Vec& xhat) {
  for (size_t q = 0; q < est.size(); ++q) {
    auto& e = est[q];
    const Eigen::Index off = est.size() == 1 ? 0 : model.state_offset(e.id());
    e.update_from_plant(est.size() == 1 ? y : Vec(y.segment(static_cast<Eigen::Index>(q), 1)), u);
    xhat.segment(off, e.states()) = e.state();
  }
}

// Output feedback: h1, h2 measured with seeded noise, Kalman filters with an input disturbance,
// a 10 % loss of q_a from t = 150 s. Replayed by this test's own wiring: the delivered flows
// open loop give the recorded levels (and are the asked ones scaled by 0.9 from 150 s), and
// fresh filters and a fresh controller fed the recorded measurements give the recorded
// disturbance estimates and inputs bit for bit (the estimates up to the rounding of + h0).
TEST(FourTankDriverOutputFeedback, RecordsReplayBitForBit) {
  for (dmpc::Scheme scheme : {dmpc::Scheme::Centralized, dmpc::Scheme::PlanningSet}) {
    SCOPED_TRACE(dmpc::to_string(scheme));
    const long K = 60;
    const pl::FourTankParameters p;
    const auto pairing = pl::Pairing::QbToSubsystem1;
    const auto model = pl::subsystem_model_zoh(p, pairing, kTs);
    pl::TuningOptions t;
    t.pairing = pairing;
    t.np = 30;
    t.r = 1;
    t.terminal_cost = dmpc::TerminalCost::Riccati;
    const auto tuning = pl::make_tuning(model, t, p);
    auto c = dmpc::make_controller(model, tuning, scheme);
    pl::ClosedLoopOptions o;
    o.pairing = pairing;
    o.samples = K;
    o.estimators = input_disturbance_estimators(model, scheme);
    o.noise_std_m = 1e-3;
    o.noise_seed = 7;
    o.pump_loss = {0, 0.1, 150.0};
    const pl::ClosedLoopResult r = pl::run_closed_loop(*c, o);
    ASSERT_TRUE(r.completed) << r.error;
    ASSERT_EQ(r.samples.size(), static_cast<size_t>(K + 1));
    pl::FourTankSimulator sim(p);
    for (long k = 0; k < K; ++k) {
      const auto& w = r.samples[static_cast<size_t>(k)];
      ASSERT_EQ(w.h_m, sim.levels()) << "k " << k;
      EXPECT_EQ(w.q_delivered_m3_per_h(0),
                w.t_seconds >= 150.0 ? 0.9 * w.q_m3_per_h(0) : w.q_m3_per_h(0));
      EXPECT_EQ(w.q_delivered_m3_per_h(1), w.q_m3_per_h(1));
      EXPECT_GT(std::abs(w.y_m(0) - w.h_m(0)), 0.0);  // the noise is there
      EXPECT_LT(std::abs(w.y_m(0) - w.h_m(0)), 6e-3);
      sim.step(w.q_delivered_m3_per_h, kTs);
    }
    // The driver's wiring, by hand: filters on (y - h0, u(k-1)), the controller on x^ and
    // r - C_d d^ (C_d = 0 for an input disturbance: r itself).
    const pl::OperatingPoint op = pl::operating_point(p);
    const Mat Px = pl::state_permutation();
    auto est = input_disturbance_estimators(model, scheme);
    auto c2 = dmpc::make_controller(model, tuning, scheme);
    c2->reset(Vec::Zero(4), Vec::Zero(2));
    Mat ref(2, tuning.horizon.prediction);
    Vec u = Vec::Zero(2), u_prev = Vec::Zero(2), xhat(4);
    for (long k = 0; k < K; ++k) {
      const auto& w = r.samples[static_cast<size_t>(k)];
      Vec y(2);
      y << w.y_m(0) - op.h(0), w.y_m(1) - op.h(1);
      std::vector<double> d;
      update_estimators(model, y, u_prev, est, xhat);
      for (const auto& e : est)
        for (Eigen::Index j = 0; j < e.disturbances(); ++j) d.push_back(e.disturbance()(j));
      // h_hat_m = h0 + x^ (a round trip through h0: equal up to its rounding).
      ASSERT_LT((Px * (w.h_hat_m - op.h) - xhat).cwiseAbs().maxCoeff(), 1e-15) << "k " << k;
      ASSERT_EQ(w.d_hat.size(), static_cast<Eigen::Index>(d.size()));
      for (size_t j = 0; j < d.size(); ++j) EXPECT_EQ(w.d_hat(static_cast<Eigen::Index>(j)), d[j]);
      for (Eigen::Index l = 0; l < ref.cols(); ++l) {
        const Eigen::Vector2d rr = pl::setpoint(kTs * static_cast<double>(k + 1));
        ref(0, l) = rr(0) - op.h(0);
        ref(1, l) = rr(1) - op.h(1);
      }
      c2->step(xhat, ref, u);
      ASSERT_EQ(w.u(0), u(0)) << "k " << k;
      ASSERT_EQ(w.u(1), u(1)) << "k " << k;
      u_prev = u;
    }
  }
}

// The certificate with estimators of the four-tank's certified tuning (docs/estimation.md, no
// pump bounds: the unconstrained loop) against the decay rate of the linear loop simulated
// here: the linear model as the plant, the filters as the driver builds them (input
// disturbance, W = diag(1e-8 I, 1e-6 I), V = 1e-6 I), the controller fed the estimates.
TEST(FourTankDriverOutputFeedback, CertificateIsTheDecayRateOfTheLinearLoop) {
  const pl::FourTankParameters p;
  const auto pairing = pl::Pairing::QbToSubsystem1;
  const auto model = pl::subsystem_model_zoh(p, pairing, kTs);
  pl::TuningOptions t;
  t.pairing = pairing;
  t.np = 120;
  t.r = 1;
  t.terminal_cost = dmpc::TerminalCost::Riccati;
  t.pump_limits = false;
  const auto tuning = pl::make_tuning(model, t, p);
  const Mat A = model.stacked_A(), B = model.stacked_B(), C = model.stacked_C();
  for (dmpc::Scheme scheme :
       {dmpc::Scheme::Centralized, dmpc::Scheme::Distributed, dmpc::Scheme::PlanningSet}) {
    SCOPED_TRACE(dmpc::to_string(scheme));
    auto est = input_disturbance_estimators(model, scheme);
    auto c = dmpc::make_controller(model, tuning, scheme);
    const auto report = dmpc::check_stability(*c, est);
    ASSERT_TRUE(report.stable);
    // A linear plant started off the origin; the filters start at 0, the controller at rest.
    Vec x(4), u = Vec::Zero(2), xhat(4);
    x << 0.01, -0.02, 0.015, 0.005;
    c->reset(Vec::Zero(4), Vec::Zero(2));
    const Mat ref = Mat::Zero(2, tuning.horizon.prediction);  // C_d = 0: no shift
    std::vector<double> norms;
    const long K = 1600;
    for (long k = 0; k <= K; ++k) {
      const Vec y = C * x;
      update_estimators(model, y, u, est, xhat);
      // The whole loop's size: the plant, the estimates and the disturbance estimates.
      double n2 = x.squaredNorm() + xhat.squaredNorm();
      for (const auto& e : est) n2 += e.disturbance().squaredNorm();
      norms.push_back(std::sqrt(n2));
      Vec u_next(2);
      c->step(xhat, ref, u_next);
      u = u_next;
      x = A * x + B * u;
    }
    const double rate = std::pow(norms[static_cast<size_t>(K)] / norms[static_cast<size_t>(K / 2)],
                                 1.0 / static_cast<double>(K - K / 2));
    EXPECT_NEAR(rate, report.spectral_radius, 0.005) << "certificate " << report.spectral_radius;
    ::testing::Test::RecordProperty(std::string(dmpc::to_string(scheme)) + "_rate",
                                    std::to_string(rate));
    ::testing::Test::RecordProperty(std::string(dmpc::to_string(scheme)) + "_certificate",
                                    std::to_string(report.spectral_radius));
  }
}

TEST(FourTankDriverOutputFeedback, BadOptionsAreRejected) {
  const pl::FourTankParameters p;
  const auto model = pl::subsystem_model_zoh(p, pl::Pairing::QaToSubsystem1, kTs);
  auto c = dmpc::make_controller(model, pl::make_tuning(model, {}), dmpc::Scheme::Distributed);
  pl::ClosedLoopOptions o;
  o.noise_std_m = -1;
  EXPECT_EQ(field_of([&] { pl::run_closed_loop(*c, o); }), "noise_std_m");
  o = pl::ClosedLoopOptions{};
  o.pump_loss = {2, 0.1, 0.0};
  EXPECT_EQ(field_of([&] { pl::run_closed_loop(*c, o); }), "pump_loss.pump");
  o.pump_loss = {0, 1.0, 0.0};
  EXPECT_EQ(field_of([&] { pl::run_closed_loop(*c, o); }), "pump_loss.fraction");
  o = pl::ClosedLoopOptions{};
  dmpc::EstimatorSettings<double> s;
  s.W = 1e-6 * Mat::Identity(2, 2);
  s.V = 1e-6 * Mat::Identity(1, 1);
  o.estimators = {dmpc::LocalEstimator<double>::make(model, 0, s)};  // one of two
  EXPECT_EQ(field_of([&] { pl::run_closed_loop(*c, o); }), "estimators");
}

TEST(FourTankDriverMaps, AgreeWithThePermutationMatrices) {
  const pl::FourTankParameters p;
  const pl::OperatingPoint op = pl::operating_point(p);
  const pl::Levels h(0.7, 0.6, 0.5, 0.4);
  EXPECT_EQ(Vec(pl::controller_state(op, h)), Vec(pl::state_permutation() * (h - op.h)));
  for (double t : {0.0, 1000.0, 1000.5, 4000.0}) {
    const Eigen::Vector2d r = pl::controller_reference(op, t);
    EXPECT_EQ(r(0), pl::setpoint(t)(0) - op.h(0));
    EXPECT_EQ(r(1), pl::setpoint(t)(1) - op.h(1));
  }
  for (auto pairing : {pl::Pairing::QaToSubsystem1, pl::Pairing::QbToSubsystem1}) {
    const Eigen::Vector2d u(0.25, -0.5);
    const Vec q = op.q + pl::input_permutation(pairing).transpose() * u;
    EXPECT_EQ(Vec(pl::plant_flows(op, u, pairing)), q);
  }
}

TEST(FourTankDriverTuning, PumpBoundsAroundTheOperatingPoint) {
  const pl::FourTankParameters p;
  const pl::OperatingPoint op = pl::operating_point(p);
  for (auto pairing : {pl::Pairing::QaToSubsystem1, pl::Pairing::QbToSubsystem1}) {
    const auto model = pl::subsystem_model_zoh(p, pairing, kTs);
    pl::TuningOptions o;
    o.pairing = pairing;
    const auto t = pl::make_tuning(model, o, p);
    ASSERT_EQ(t.bounds.size(), 2u);
    // Subsystem 1 owns q_a under QaToSubsystem1, q_b under QbToSubsystem1.
    const int pump1 = pairing == pl::Pairing::QaToSubsystem1 ? 0 : 1;
    const double qmax[2] = {3.26, 4.0};
    for (int i = 0; i < 2; ++i) {
      const int pump = i == 0 ? pump1 : 1 - pump1;
      EXPECT_EQ(t.bounds[static_cast<size_t>(i)].u_min(0), 0.0 - op.q(pump));
      EXPECT_EQ(t.bounds[static_cast<size_t>(i)].u_max(0), qmax[pump] - op.q(pump));
    }
    EXPECT_EQ(t.constraint_handling, dmpc::ConstraintHandling::Exact);
    EXPECT_EQ(t.horizon.prediction, 15);
    EXPECT_EQ(t.horizon.control, 4);
    EXPECT_EQ(t.beta[0], 0.1);
    EXPECT_EQ(t.weights[1].R(0, 0), 0.01);
    o.pump_limits = false;
    EXPECT_TRUE(pl::make_tuning(model, o, p).bounds.empty());
    o.pump_limits = true;
    o.constraint_handling = dmpc::ConstraintHandling::Saturate;
    EXPECT_EQ(pl::make_tuning(model, o, p).constraint_handling, dmpc::ConstraintHandling::Saturate);
    o.nu = 20;  // > np: Horizon::make names the prediction horizon
    EXPECT_EQ(field_of([&] { pl::make_tuning(model, o, p); }), "horizon.prediction");
  }
}

}  // namespace
