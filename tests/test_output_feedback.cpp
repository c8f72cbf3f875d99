// The certificate with estimators (issue 14, part 3) against a step-by-step simulation of the
// linear plant, the estimator objects and the controller objects wired by hand (the controller
// fed the estimates and the reference shifted by the estimated disturbance), and, for CMPC with
// a centralized filter, against the separation principle: the spectrum is the controller
// loop's, the filter's (I - L C) A and zeros. Every expectation is computed here from the
// simulation or from Eigen's eigen-solver, never taken from the code under test.
#include <dmpc/analysis/loss.hpp>
#include <dmpc/analysis/stability.hpp>
#include <dmpc/estimation/estimator.hpp>
#include <dmpc/model/discretize.hpp>
#include <dmpc/transport/exchange.hpp>

#include <gtest/gtest.h>

#include <Eigen/Eigenvalues>

#include <algorithm>
#include <cmath>
#include <complex>
#include <cstdio>
#include <functional>
#include <memory>
#include <random>
#include <string>
#include <vector>

#include "support/coupled_error.hpp"
#include "test_systems.hpp"

namespace {

using namespace dmpc_test;
using dmpc::Scheme;
using Estimator = dmpc::LocalEstimator<double>;
using Settings = dmpc::EstimatorSettings<double>;
using Tuning = dmpc::Tuning<double>;
using dmpc::DisturbanceKind;
using Complex = std::complex<double>;

// The estimators of a loop: one per subsystem, or one centralized. `w` scales the process
// noise of the states (small: a slow filter), `wd` that of the disturbance states.
std::vector<Estimator> make_estimators(const dmpc::CoupledModel<double>& m, bool centralized,
                                       DisturbanceKind kind, double w, double wd = 1e-2) {
  std::vector<Estimator> est;
  auto settings = [&](Index nx, Index ny, Index nu) {
    Settings s;
    s.disturbance.kind = kind;
    const Index nd = kind == DisturbanceKind::Output ? ny : kind == DisturbanceKind::Input ? nu : 0;
    s.W = w * Mat::Identity(nx + nd, nx + nd);
    s.W.bottomRightCorner(nd, nd) = wd * Mat::Identity(nd, nd);
    s.V = 1e-2 * Mat::Identity(ny, ny);
    return s;
  };
  if (centralized) {
    est.push_back(
        Estimator::centralized(m, settings(m.total_states(), m.total_outputs(), m.total_inputs())));
  } else {
    for (Index i = 0; i < m.subsystems(); ++i)
      est.push_back(Estimator::make(m, i, settings(m.states(i), m.outputs(i), m.inputs(i))));
  }
  return est;
}

// A simulation of the linear loop with the objects, recording what the certificate's state
// z(k) = [x_a(k) ; m(k-1) ; e(k) ; e_x(k-1)] is made of, rebuilt from the simulation alone.
struct LoopRun {
  std::vector<Vec> z;    // z(k), k = 1..K (index k - 1)
  std::vector<Vec> x;    // plant state x(k), k = 0..K
  double rate_from = 0;  // ||z|| growth rate over the second half
};

// `full_update`: the filters take the previous sample's estimates of all subsystems (state
// coupling) and the stacked w (zero here) through the plant-vector form of the full update.
LoopRun simulate_loop(const dmpc::CoupledModel<double>& m, dmpc::Controller<double>& ctl,
                      std::vector<Estimator>& est, Index K, unsigned seed,
                      bool full_update = false) {
  const Mat A = m.stacked_A(), B = m.stacked_B(), C = m.stacked_C();
  const Index nx = A.rows(), nu = B.cols(), ny = C.rows();
  const bool centralized = est.size() == 1 && est[0].states() == nx;
  const Index np = ctl.tuning().horizon.prediction;
  std::mt19937 gen(seed);
  // A plant at x(0) = A x(-1) (u(-1) = 0), the controller and the filters started from zero.
  Vec x_prev = random_vector(gen, nx), x = A * x_prev, u = Vec::Zero(nu);
  ctl.reset(Vec::Zero(nx), Vec::Zero(nu));
  Vec xhat(nx), ex_prev = Vec::Zero(nx), xhat_prev = Vec::Zero(nx);
  const Vec w_plant = Vec::Zero(m.total_disturbances());
  std::vector<Vec> msgs_prev;
  LoopRun run;
  Mat ref(ny, np);
  Vec u_next(nu);
  for (Index k = 0; k <= K; ++k) {
    run.x.push_back(x);
    // 1. Each filter: y(k) of its measured outputs, the inputs applied at k-1.
    const Vec y = C * x;
    std::vector<double> e_stack;
    Vec shift = Vec::Zero(ny);  // C_d d^ over the stacked outputs
    for (auto& e : est) {
      const Index yo = centralized ? 0 : m.output_offset(e.id());
      const Index xo = centralized ? 0 : m.state_offset(e.id());
      const Index nyi = centralized ? ny : m.outputs(e.id());
      Vec ym(e.measurements());
      for (Index r = 0; r < e.measurements(); ++r)
        ym(r) = y(yo + e.measured_outputs()[static_cast<size_t>(r)]);
      if (full_update)
        e.update_from_plant(ym, u, w_plant, xhat_prev);
      else
        e.update_from_plant(ym, u);
      xhat.segment(xo, e.states()) = e.state();
      const Vec ex = x.segment(xo, e.states()) - e.state();
      e_stack.insert(e_stack.end(), ex.data(), ex.data() + ex.size());
      for (Index q = 0; q < e.disturbances(); ++q) e_stack.push_back(-e.disturbance()(q));
      shift.segment(yo, nyi) += e.disturbance_model().Cd * e.disturbance();
    }
    // 2. z(k), in the certificate's documented order.
    if (k >= 1) {
      std::vector<double> z;
      auto push = [&](const Vec& v) { z.insert(z.end(), v.data(), v.data() + v.size()); };
      if (ctl.scheme() == Scheme::Centralized) {
        push(x - x_prev);
        push(C * x);
      } else {
        for (Index i = 0; i < m.subsystems(); ++i) {
          const Index o = m.state_offset(i), n = m.states(i);
          push(x.segment(o, n) - x_prev.segment(o, n));
          push((C * x).segment(m.output_offset(i), m.outputs(i)));
        }
        for (const Vec& p : msgs_prev) push(p);
      }
      z.insert(z.end(), e_stack.begin(), e_stack.end());
      push(ex_prev);
      run.z.push_back(Eigen::Map<Vec>(z.data(), static_cast<Index>(z.size())));
    }
    Vec ex_now(nx);
    for (auto& e : est) {
      const Index xo = centralized ? 0 : m.state_offset(e.id());
      ex_now.segment(xo, e.states()) = x.segment(xo, e.states()) - e.state();
    }
    ex_prev = ex_now;
    xhat_prev = xhat;
    // 3. The controller on the estimates, the reference r = 0 shifted by -C_d d^.
    ref.colwise() = -shift;
    ctl.step(xhat, ref, u_next);
    msgs_prev.clear();
    for (const auto& msg : ctl.last_messages()) msgs_prev.push_back(msg.payload);
    // 4. The plant.
    u = u_next;
    x_prev = x;
    x = A * x + B * u;
  }
  const size_t a = run.z.size() / 2, b = run.z.size() - 1;
  run.rate_from = std::pow(run.z[b].norm() / run.z[a].norm(), 1.0 / static_cast<double>(b - a));
  return run;
}

// Nonzero eigenvalues (modulus above `floor`) of `full` and of `parts` agree as multisets
// (greedy nearest matching).
void expect_same_nonzero_spectrum(const Mat& full, const std::vector<Mat>& parts, double floor,
                                  double tol) {
  std::vector<Complex> a, b;
  const Eigen::VectorXcd ea = full.eigenvalues();
  for (Index i = 0; i < ea.size(); ++i)
    if (std::abs(ea(i)) > floor) a.push_back(ea(i));
  for (const Mat& p : parts) {
    const Eigen::VectorXcd eb = p.eigenvalues();
    for (Index i = 0; i < eb.size(); ++i)
      if (std::abs(eb(i)) > floor) b.push_back(eb(i));
  }
  ASSERT_EQ(a.size(), b.size());
  std::vector<bool> used(a.size(), false);
  for (const Complex& l : b) {
    size_t best = a.size();
    for (size_t i = 0; i < a.size(); ++i)
      if (!used[i] && (best == a.size() || std::abs(a[i] - l) < std::abs(a[best] - l))) best = i;
    ASSERT_LT(best, a.size());
    EXPECT_LT(std::abs(a[best] - l), tol) << "eigenvalue " << l;
    used[best] = true;
  }
}

struct Case {
  Scheme scheme;
  bool centralized;
  DisturbanceKind kind;
};

std::string name(const Case& c) {
  return std::string(dmpc::to_string(c.scheme)) + (c.centralized ? " centralized" : " local") +
         (c.kind == DisturbanceKind::Output  ? " output-d"
          : c.kind == DisturbanceKind::Input ? " input-d"
                                             : " no-d");
}

// -- the matrix is the simulated loop, step by step, and its radius the decay rate ------------

TEST(OutputFeedback, CertificateIsTheSimulatedLoopOfPlantEstimatorsAndControllers) {
  const auto m = three_subsystems(11, 0.95);
  const Tuning t =
      Tuning::uniform(m, {.horizon = dmpc::Horizon::make(12, 3), .move_weight = 0.1, .beta = 0.7});
  const std::vector<Case> cases = {
      {Scheme::Centralized, true, DisturbanceKind::None},
      {Scheme::Centralized, true, DisturbanceKind::Output},
      {Scheme::Centralized, false, DisturbanceKind::Output},  // CMPC on stacked local estimates
      {Scheme::Distributed, false, DisturbanceKind::None},
      {Scheme::Distributed, false, DisturbanceKind::Output},
      {Scheme::PlanningSet, false, DisturbanceKind::Output},
      {Scheme::PlanningSet, false, DisturbanceKind::Input},
      {Scheme::PlanningSet, true, DisturbanceKind::Output},  // local laws, one central filter
  };
  for (const Case& c : cases) {
    SCOPED_TRACE(name(c));
    auto ctl = dmpc::make_controller(m, t, c.scheme);
    auto est = make_estimators(m, c.centralized, c.kind, 1e-3);
    const auto report = dmpc::check_stability(*ctl, est);
    ASSERT_EQ(report.method, dmpc::EigenMethod::Dense);
    const Mat& M = report.closed_loop;
    const LoopRun run = simulate_loop(m, *ctl, est, 400, 5);
    ASSERT_EQ(run.z[0].size(), M.rows());
    // z(k+1) = M z(k) along the whole run (the first few samples are far from rounding).
    for (size_t k = 0; k + 1 < 40; ++k)
      EXPECT_LT((M * run.z[k] - run.z[k + 1]).norm(), 1e-9 * (1.0 + run.z[k + 1].norm()))
          << "k=" << k + 1;
    // The simulated decay rate of the linear loop is the certificate's spectral radius.
    EXPECT_TRUE(report.stable);
    EXPECT_NEAR(run.rate_from, report.spectral_radius, 0.02 * report.spectral_radius);
    // And the plant's own state decays at that rate too (not only the coordinates).
    const double xrate = std::pow(run.x[400].norm() / run.x[200].norm(), 1.0 / 200.0);
    EXPECT_NEAR(xrate, report.spectral_radius, 0.03 * report.spectral_radius);
  }
}

TEST(OutputFeedback, ASlowFilterSetsTheRateTheNominalCertificateMisses) {
  // Little process noise: the filter trusts its model and corrects slowly, its error decays
  // slower than the controller loop. The loop with estimators decays at the filter's rate,
  // which the nominal certificate (full state) does not see.
  const auto m = three_subsystems(11, 0.95);
  const Tuning t =
      Tuning::uniform(m, {.horizon = dmpc::Horizon::make(12, 3), .move_weight = 0.1, .beta = 0.7});
  for (Scheme s : {Scheme::Centralized, Scheme::Distributed, Scheme::PlanningSet}) {
    SCOPED_TRACE(dmpc::to_string(s));
    auto ctl = dmpc::make_controller(m, t, s);
    auto est = make_estimators(m, s == Scheme::Centralized, DisturbanceKind::Output, 1e-6, 1e-6);
    const double nominal = dmpc::check_stability(*ctl).spectral_radius;
    const auto report = dmpc::check_stability(*ctl, est);
    // The filter's error matrix, by hand.
    double filter = 0;
    for (const auto& e : est) {
      const Index nz = e.A().rows();
      const Mat E = (Mat::Identity(nz, nz) - e.gain().L * e.C()) * e.A();
      filter = std::max(filter, E.eigenvalues().cwiseAbs().maxCoeff());
    }
    ASSERT_GT(filter, nominal + 0.01) << "the test needs a filter slower than the controller";
    EXPECT_NEAR(report.spectral_radius, filter, 1e-9);
    EXPECT_NEAR(dmpc::estimation_error_radius(est), filter, 1e-12);
    const LoopRun run = simulate_loop(m, *ctl, est, 1200, 9);
    EXPECT_NEAR(run.rate_from, report.spectral_radius, 0.01 * report.spectral_radius);
    EXPECT_GT(run.rate_from, nominal + 0.005);
  }
}

// -- separation: CMPC with a centralized filter ----------------------------------------------

TEST(OutputFeedback, CentralizedLoopSpectrumIsControllerUnionFilter) {
  for (DisturbanceKind kind : {DisturbanceKind::None, DisturbanceKind::Output}) {
    const auto m = three_subsystems(3, 1.02);  // open-loop unstable subsystems
    const Tuning t = Tuning::uniform(m,
                                     {.horizon = dmpc::Horizon::make(15, 4), .move_weight = 0.2});
    auto ctl = dmpc::make_controller(m, t, Scheme::Centralized);
    auto est = make_estimators(m, true, kind, 1e-2);
    const Mat M(dmpc::closed_loop_with_estimators(*ctl, est));
    const auto& e = est[0];
    const Index nz = e.A().rows();
    // The filter in the form the library uses, (I - L C) A, and the predictor form A - A L C.
    const Mat E = (Mat::Identity(nz, nz) - e.gain().L * e.C()) * e.A();
    const Mat Ep = e.A() - e.A() * e.gain().L * e.C();
    expect_same_nonzero_spectrum(M, {ctl->closed_loop_matrix(), E}, 1e-6, 1e-7);
    expect_same_nonzero_spectrum(M, {ctl->closed_loop_matrix(), Ep}, 1e-6, 1e-7);
    // The sizes: the controller loop, the filter's [x ; d] and the x of one sample earlier.
    EXPECT_EQ(M.rows(), ctl->closed_loop_matrix().rows() + nz + m.total_states());
  }
}

// -- coupling through the states (issue 11) -----------------------------------------------

// The room chain of test_systems.hpp, at the tests' sample time and tuning.
const auto chain_tuning = room_chain_tuning;

// The radius of the coupled a-posteriori error (I - L C) A_full, by hand: A_full has the
// filter's [[A_ii, Bd_i], [0, I]] on the diagonal and [A_ij 0 ; 0 0] on neighbour j's state
// columns (a centralized filter: its own (I - L C) A).
double coupled_filter_radius(const dmpc::CoupledModel<double>& m,
                             const std::vector<Estimator>& est) {
  if (est.size() == 1 && est[0].states() == m.total_states()) {
    const auto& e = est[0];
    const Index nz = e.A().rows();
    const Mat E = (Mat::Identity(nz, nz) - e.gain().L * e.C()) * e.A();
    return E.eigenvalues().cwiseAbs().maxCoeff();
  }
  return coupled_error_matrix(m, est).eigenvalues().cwiseAbs().maxCoeff();
}

// Plant, local (or centralized) filters fed the neighbours' previous estimates, and the
// controllers stepped on the estimates, object by object: z(k+1) = M z(k) with M the loop with
// estimators, both state messages, DMPC and CP-DMPC (and CMPC); the spectral radius is the
// larger of the nominal loop's and the coupled filters' (separation), with a fast and a slow
// filter.
TEST(OutputFeedback, StateCoupledLoopIsTheSimulatedLoopAndSeparates) {
  const auto m = room_chain(4);
  struct SCase {
    Scheme scheme;
    dmpc::StateMessage message;
    bool centralized;
    DisturbanceKind kind;
  };
  using dmpc::StateMessage;
  const std::vector<SCase> cases = {
      {Scheme::Distributed, StateMessage::Trajectory, false, DisturbanceKind::None},
      {Scheme::Distributed, StateMessage::Trajectory, false, DisturbanceKind::Output},
      {Scheme::PlanningSet, StateMessage::Trajectory, false, DisturbanceKind::Output},
      {Scheme::Distributed, StateMessage::StatePlusPlan, false, DisturbanceKind::None},
      {Scheme::Distributed, StateMessage::StatePlusPlan, false, DisturbanceKind::Output},
      {Scheme::PlanningSet, StateMessage::Trajectory, false, DisturbanceKind::None},
      {Scheme::PlanningSet, StateMessage::StatePlusPlan, false, DisturbanceKind::Output},
      {Scheme::PlanningSet, StateMessage::StatePlusPlan, true, DisturbanceKind::Output},
      {Scheme::Centralized, StateMessage::Trajectory, true, DisturbanceKind::Output},
      {Scheme::Centralized, StateMessage::Trajectory, false, DisturbanceKind::None},
  };
  bool filter_slower = false, filter_faster = false;
  for (const SCase& c : cases)
    for (double w : {1e-3, 1e-6}) {
      SCOPED_TRACE(std::string(dmpc::to_string(c.scheme)) + " " + dmpc::to_string(c.message) +
                   (c.centralized ? " centralized" : " local") +
                   (c.kind == DisturbanceKind::Output ? " output-d" : " no-d") +
                   " w=" + std::to_string(w));
      auto ctl = dmpc::make_controller(m, chain_tuning(m, c.message), c.scheme);
      auto est = make_estimators(m, c.centralized, c.kind, w, w);
      const auto report = dmpc::check_stability(*ctl, est);
      ASSERT_EQ(report.method, dmpc::EigenMethod::Dense);
      const Mat& M = report.closed_loop;
      const LoopRun run = simulate_loop(m, *ctl, est, 400, 7, true);
      ASSERT_EQ(run.z[0].size(), M.rows());
      for (size_t k = 0; k + 1 < 60; ++k)
        EXPECT_LT((M * run.z[k] - run.z[k + 1]).norm(), 1e-9 * (1.0 + run.z[k + 1].norm()))
            << "k=" << k + 1;
      const double nominal = dmpc::check_stability(*ctl).spectral_radius;
      const double filter = coupled_filter_radius(m, est);
      EXPECT_NEAR(dmpc::estimation_error_radius(est), filter, 1e-10);
      EXPECT_NEAR(report.spectral_radius, std::max(nominal, filter), 1e-9)
          << "nominal " << nominal << ", filter " << filter;
      EXPECT_TRUE(report.stable);
      filter_slower = filter_slower || filter > nominal + 0.005;
      filter_faster = filter_faster || filter < nominal - 0.005;
      std::printf("%s %s %s %s w=%g: nominal %.6f, coupled filters %.6f, with estimators %.6f\n",
                  dmpc::to_string(c.scheme), dmpc::to_string(c.message),
                  c.centralized ? "centralized" : "local",
                  c.kind == DisturbanceKind::Output ? "output-d" : "no-d", w, nominal, filter,
                  report.spectral_radius);
    }
  // Both sides of the maximum were exercised.
  EXPECT_TRUE(filter_slower);
  EXPECT_TRUE(filter_faster);
}

TEST(OutputFeedback, StateCoupledLoopChecksTheFiltersAndTakesLoss) {
  const auto m = room_chain(3);
  const auto t = chain_tuning(m, dmpc::StateMessage::StatePlusPlan);
  auto ctl = dmpc::make_controller(m, t, Scheme::Distributed);
  auto est = make_estimators(m, false, DisturbanceKind::None, 1e-3);
  auto expect_field = [&](const dmpc::Controller<double>& c, const std::vector<Estimator>& e,
                          const std::string& field) {
    try {
      dmpc::closed_loop_with_estimators(c, e);
      ADD_FAILURE() << "no exception for " << field;
    } catch (const dmpc::InvalidArgument& x) {
      EXPECT_EQ(x.field(), field) << x.what();
    }
  };
  // w is measured: the plant with an outdoor temperature has the same loop (the controllers'
  // gains on the state and the messages do not depend on F), but each filter must know F.
  const auto mw = room_chain(3, 0.25, true);
  auto ctl_w = dmpc::make_controller(mw, chain_tuning(mw, dmpc::StateMessage::StatePlusPlan),
                                     Scheme::Distributed);
  auto est_w = make_estimators(mw, false, DisturbanceKind::None, 1e-3);
  const Mat M(dmpc::closed_loop_with_estimators(*ctl, est));
  const Mat Mw(dmpc::closed_loop_with_estimators(*ctl_w, est_w));
  ASSERT_EQ(M.rows(), Mw.rows());
  EXPECT_LT((M - Mw).cwiseAbs().maxCoeff(), 1e-12);
  expect_field(*ctl_w, est, "estimators[0].F");
  expect_field(*ctl, est_w, "estimators[0].F");
  auto cen_w = make_estimators(mw, true, DisturbanceKind::None, 1e-3);
  expect_field(*ctl, cen_w, "estimators[0].F");
  // A filter built with another wall coupling (A_ij only).
  std::vector<dmpc::Subsystem<double>> subs = {m.subsystem(0), m.subsystem(1), m.subsystem(2)};
  subs[1].state_couplings[1].A(1, 0) *= 1.1;
  auto other = make_estimators(dmpc::make_model(subs, 0.25), false, DisturbanceKind::None, 1e-3);
  expect_field(*ctl, {est[0], other[1], est[2]}, "estimators[1].neighbour_A");
  // The message-loss analysis with filters on a state-coupled loop: the filters' errors do not
  // see the controllers' messages (their neighbours' estimates are exchanged apart), so without
  // loss it is the loop with estimators, and under loss it is never below the filters' radius
  // nor below the controllers' loop under the same loss.
  const double nominal = dmpc::check_stability(*ctl, est).spectral_radius;
  EXPECT_NEAR(dmpc::check_mean_square<double>(*ctl, est, 0.0).spectral_radius, nominal, 1e-9);
  const auto lossy = dmpc::check_mean_square<double>(*ctl, est, 0.2);
  EXPECT_GE(lossy.spectral_radius, dmpc::estimation_error_radius(est) - 1e-12);
  EXPECT_GE(lossy.spectral_radius,
            dmpc::check_mean_square<double>(*ctl, 0.2).spectral_radius - 1e-12);
}

// -- the sparse matrix grows with the couplings, not with N^2 --------------------------------

TEST(OutputFeedback, NonzerosGrowLinearlyOnAChain) {
  // A chain of N two-tank-like subsystems, each driven by its left neighbour.
  auto chain = [](Index N) {
    std::vector<dmpc::Subsystem<double>> subs(static_cast<size_t>(N));
    for (Index i = 0; i < N; ++i) {
      auto& s = subs[static_cast<size_t>(i)];
      s.A = Mat(2, 2);
      s.A << 0.9, 0.05, 0.0, 0.93;
      s.B.assign(static_cast<size_t>(N), Mat());
      s.B[static_cast<size_t>(i)] = (Mat(2, 1) << 0.5, 0.0).finished();
      if (i > 0) s.B[static_cast<size_t>(i - 1)] = (Mat(2, 1) << 0.0, 0.3).finished();
      s.C = (Mat(1, 2) << 1.0, 0.0).finished();
    }
    return dmpc::make_model(std::move(subs), 1.0);
  };
  Index nnz[2] = {0, 0};
  const Index sizes[2] = {10, 40};
  for (int r = 0; r < 2; ++r) {
    const auto m = chain(sizes[r]);
    const Tuning t = Tuning::uniform(m, {.horizon = dmpc::Horizon::make(8, 2), .beta = 0.5});
    auto ctl = dmpc::make_controller(m, t, Scheme::PlanningSet);
    auto est = make_estimators(m, false, DisturbanceKind::Output, 1e-2);
    nnz[r] = dmpc::closed_loop_with_estimators(*ctl, est).nonZeros();
  }
  // Four times the subsystems: at most about four times the nonzeros (plus the chain's ends).
  EXPECT_LE(nnz[1], 4 * nnz[0] + 200) << nnz[0] << " -> " << nnz[1];
  EXPECT_GE(nnz[1], 3 * nnz[0]);
}

// -- bad input names the field ---------------------------------------------------------------

TEST(OutputFeedback, BadEstimatorsNameTheField) {
  const auto m = two_tanks(0.4);
  const Tuning t = Tuning::uniform(m, {.horizon = dmpc::Horizon::make(10, 2)});
  auto ctl = dmpc::make_controller(m, t, Scheme::Distributed);
  auto expect_field = [&](const std::vector<Estimator>& est, const std::string& field) {
    try {
      dmpc::closed_loop_with_estimators(*ctl, est);
      ADD_FAILURE() << "no exception for " << field;
    } catch (const dmpc::InvalidArgument& e) {
      EXPECT_EQ(e.field(), field) << e.what();
    }
  };
  expect_field({}, "estimators");
  auto local = make_estimators(m, false, DisturbanceKind::None, 1e-2);
  expect_field({local[0]}, "estimators");               // one local of two
  expect_field({local[1], local[0]}, "estimators[0]");  // the wrong order
  const auto other = two_tanks(0.5);                    // another coupling
  auto wrong = make_estimators(other, false, DisturbanceKind::None, 1e-2);
  expect_field({local[0], wrong[1]}, "estimators[1].neighbour_B");
  std::vector<dmpc::Subsystem<double>> subs = {m.subsystem(0), m.subsystem(1)};
  subs[0].A(0, 0) = 0.5;
  auto changed = make_estimators(dmpc::make_model(subs, 1.0), false, DisturbanceKind::None, 1e-2);
  expect_field({changed[0], local[1]}, "estimators[0].A");
  EXPECT_THROW(dmpc::estimation_error_radius<double>({}), dmpc::InvalidArgument);
}

// -- under message loss: the mean-square radius with the filters --------------------------------

// The in-process mailbox, but each receiver's collect of each peer's newest message is refused
// with probability `loss` (drawn from `gen`): that message is then lost for it.
class LossyExchange final : public dmpc::Exchange<double> {
 public:
  LossyExchange(const std::vector<Index>& sizes, double loss, std::mt19937_64& gen)
      : box_(sizes), loss_(loss), gen_(gen) {}
  void publish(const dmpc::Message<double>& m) override { box_.publish(m); }
  void collect(Index receiver, std::int64_t sample, dmpc::Inbox<double>& inbox) override {
    dmpc::Inbox<double> all = inbox;
    box_.collect(receiver, sample, all);
    for (size_t k = 0; k < inbox.size(); ++k)
      if (all[k].sample >= 0 && u01_(gen_) >= loss_) inbox[k] = all[k];
  }

 private:
  dmpc::InProcessExchange<double> box_;
  double loss_;
  std::mt19937_64& gen_;
  std::uniform_real_distribution<double> u01_{0.0, 1.0};
};

// The second-moment growth rate of the loop of plant, filters (copies of `est0`) and lossy
// controllers, over many random loss sequences: (E|w(K2)|^2 / E|w(K1)|^2)^(1 / (2 (K2 - K1)))
// with w = [x ; x - x^], every path from x(0) = 1 and the filters at 0.
double simulated_mean_square_rate(const dmpc::CoupledModel<double>& m, const Tuning& t, Scheme s,
                                  const std::vector<Estimator>& est0, double loss) {
  const Mat A = m.stacked_A(), B = m.stacked_B(), C = m.stacked_C();
  const Index nx = A.rows(), ny = C.rows(), paths = 2000, K1 = 40, K2 = 100;
  const dmpc::DistributedMpc<double> plain(m, t, s);
  std::mt19937_64 gen(23);
  double s1 = 0, s2 = 0;
  for (Index q = 0; q < paths; ++q) {
    dmpc::ControllerOptions<double> o;
    o.exchange = std::make_shared<LossyExchange>(plain.message_sizes(), loss, gen);
    dmpc::DistributedMpc<double> ctl(m, t, s, o);
    auto est = est0;
    Vec x = Vec::Ones(nx), u = Vec::Zero(m.total_inputs()), u_next(u.size()), xhat(nx);
    ctl.reset(Vec::Zero(nx), u);
    Mat ref(ny, t.horizon.prediction);
    for (Index k = 0; k <= K2; ++k) {
      const Vec y = C * x;
      Vec shift = Vec::Zero(ny);
      for (auto& e : est) {
        const Index i = e.id();
        e.update_from_plant(y.segment(m.output_offset(i), m.outputs(i)), u);
        xhat.segment(m.state_offset(i), m.states(i)) = e.state();
        shift.segment(m.output_offset(i), m.outputs(i)) += e.disturbance_model().Cd *
                                                           e.disturbance();
      }
      const double w2 = x.squaredNorm() + (x - xhat).squaredNorm();
      if (k == K1) s1 += w2;
      if (k == K2) s2 += w2;
      ref.colwise() = -shift;
      ctl.step(xhat, ref, u_next);
      u = u_next;
      x = A * x + B * u;
    }
  }
  return std::pow(s2 / s1, 1.0 / (2.0 * static_cast<double>(K2 - K1)));
}

// The mean-square radius with estimators against random loss runs of the objects, in the two
// regimes of its formula: a slow filter sets the rate (the controllers' mean-square radius,
// without filters, is clearly below it), or the loss does (a fast filter). At loss 0 it is the
// nominal certificate with estimators.
TEST(OutputFeedback, MeanSquareRadiusWithFiltersIsTheSimulatedRateUnderLoss) {
  struct Regime {
    double coupling, loss, w;
    Scheme scheme;
    bool filter_sets_the_rate;
  };
  // two_scalar: the filters' radius is 0.990 at w = 1e-6 and 0.930 at w = 1; the controllers'
  // mean-square radii without filters are 0.73-0.75 (coupling 0.3, loss 0.3), 0.99 (DMPC,
  // coupling 0.4, loss 0.3) and 1.09 (CP-DMPC, coupling 0.5, loss 0.1: unstable).
  for (const Regime& g : {Regime{0.3, 0.3, 1e-6, Scheme::Distributed, true},
                          Regime{0.3, 0.3, 1e-6, Scheme::PlanningSet, true},
                          Regime{0.4, 0.3, 1.0, Scheme::Distributed, false},
                          Regime{0.5, 0.1, 1.0, Scheme::PlanningSet, false}}) {
    SCOPED_TRACE(std::string(dmpc::to_string(g.scheme)) + " coupling " +
                 std::to_string(g.coupling) + " loss " + std::to_string(g.loss));
    const auto m = two_scalar(g.coupling);
    const Tuning t =
        Tuning::uniform(m, {.horizon = dmpc::Horizon::make(8, 2), .move_weight = 0.1, .beta = 0.5});
    const dmpc::DistributedMpc<double> ctl(m, t, g.scheme);
    const auto est = make_estimators(m, false, DisturbanceKind::Output, g.w, g.w);
    double filter = 0;  // the filters' error matrices, by hand
    for (const auto& e : est) {
      const Index nz = e.A().rows();
      const Mat E = (Mat::Identity(nz, nz) - e.gain().L * e.C()) * e.A();
      filter = std::max(filter, E.eigenvalues().cwiseAbs().maxCoeff());
    }
    const auto without = dmpc::check_mean_square<double>(ctl, g.loss);
    const auto with = dmpc::check_mean_square<double>(ctl, est, g.loss);
    ASSERT_TRUE(with.converged);
    EXPECT_NEAR(with.estimation_error_radius, filter, 1e-12);
    if (g.filter_sets_the_rate) {
      ASSERT_GT(filter, without.spectral_radius + 0.02) << "the regime needs a slow filter";
      EXPECT_NEAR(with.spectral_radius, filter, 1e-9);
    } else {
      ASSERT_LT(filter, without.spectral_radius - 0.02) << "the regime needs a fast filter";
      EXPECT_NEAR(with.spectral_radius, without.spectral_radius, 1e-12);
    }
    EXPECT_NEAR(with.mean_spectral_radius, std::max(without.mean_spectral_radius, filter), 1e-12);
    const double rate = simulated_mean_square_rate(m, t, g.scheme, est, g.loss);
    EXPECT_NEAR(rate, with.spectral_radius, 0.03 * with.spectral_radius);
    // Without loss: the nominal certificate of plant, filters and controllers.
    EXPECT_NEAR(dmpc::check_mean_square<double>(ctl, est, 0.0).spectral_radius,
                dmpc::check_stability(ctl, est).spectral_radius, 1e-9);
  }
}

TEST(OutputFeedback, MaxLossWithFiltersIsTheControllers) {
  // A stable filter does not depend on the loss, so the boundary is the controllers' own.
  const auto m = two_scalar(0.4);
  const Tuning t =
      Tuning::uniform(m, {.horizon = dmpc::Horizon::make(8, 2), .move_weight = 0.1, .beta = 0.5});
  const dmpc::DistributedMpc<double> ctl(m, t, Scheme::Distributed);
  const auto est = make_estimators(m, false, DisturbanceKind::Output, 1.0, 1.0);
  const auto without = dmpc::max_loss(ctl);
  const auto with = dmpc::max_loss(ctl, est);
  ASSERT_GT(without.max_loss, 0.05);
  ASSERT_LT(without.max_loss, 1.0);
  EXPECT_DOUBLE_EQ(with.max_loss, without.max_loss);
  // The verdicts on both sides of it, from the check with estimators itself.
  EXPECT_TRUE(dmpc::check_mean_square<double>(ctl, est, with.max_loss).stable);
  EXPECT_FALSE(dmpc::check_mean_square<double>(ctl, est, with.max_loss + 2e-4).stable);
  EXPECT_THROW(dmpc::check_mean_square<double>(ctl, std::vector<Estimator>{}, 0.1),
               dmpc::InvalidArgument);
}

}  // namespace
