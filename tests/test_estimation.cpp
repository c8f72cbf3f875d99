// Estimation layer: the Kalman gain against its Riccati equation, the estimation error against
// the filter's eigenvalues, local filters against hand-written ones, offset-free tracking of a
// simulated plant under a constant disturbance, and the named errors. Every expectation is
// computed here from the plant's matrices (simulation, Eigen's eigen-solver, a Riccati
// recursion), never taken from the code under test.
#include <dmpc/analysis/stability.hpp>
#include <dmpc/control/controller.hpp>
#include <dmpc/estimation/disturbance.hpp>
#include <dmpc/estimation/estimator.hpp>
#include <dmpc/estimation/kalman.hpp>
#include <dmpc/estimation/neighbour_inputs.hpp>
#include <dmpc/solvers/riccati.hpp>

#include <gtest/gtest.h>

#include <Eigen/Cholesky>
#include <Eigen/Eigenvalues>

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <functional>
#include <limits>
#include <random>
#include <string>
#include <vector>

#include "support/alloc_counter.hpp"
#include "support/coupled_error.hpp"
#include "support/expect_field.hpp"
#include "test_systems.hpp"

namespace {

using namespace dmpc_test;
using Estimator = dmpc::LocalEstimator<double>;
using Settings = dmpc::EstimatorSettings<double>;
using dmpc::DisturbanceKind;

const double kNaN = std::numeric_limits<double>::quiet_NaN();

// The filter Riccati equation by plain fixed-point iteration of the Riccati difference
// equation P <- A P A' - A P C' (C P C' + V)^-1 C P A' + W (the covariance recursion of the
// time-varying filter, which converges to the stabilising solution from P = W): independent of
// the doubling algorithm the library uses.
Mat riccati_by_iteration(const Mat& A, const Mat& C, const Mat& W, const Mat& V) {
  Mat P = W;
  for (int it = 0; it < 20000; ++it) {
    const Mat S = C * P * C.transpose() + V;
    const Mat APCt = A * P * C.transpose();
    Mat next = A * P * A.transpose() - APCt * S.llt().solve(APCt.transpose()) + W;
    next = 0.5 * (next + next.transpose());
    const double change = (next - P).cwiseAbs().maxCoeff();
    P = next;
    if (change < 1e-15 * std::max(1.0, P.cwiseAbs().maxCoeff())) break;
  }
  return P;
}

// The a-posteriori gain L = P C' (C P C' + V)^-1, by hand.
Mat gain_by_hand(const Mat& P, const Mat& C, const Mat& V) {
  const Mat S = C * P * C.transpose() + V;
  return P * C.transpose() * S.inverse();
}

double spectral_radius(const Mat& M) { return M.eigenvalues().cwiseAbs().maxCoeff(); }

// A random symmetric positive definite matrix G G' + eps I.
Mat random_spd(std::mt19937& gen, Index n, double sd, double eps) {
  const Mat G = random_matrix(gen, n, n, sd);
  return G * G.transpose() + eps * Mat::Identity(n, n);
}

using dmpc_test::expect_field;

// -- the Kalman gain -----------------------------------------------------------------------

TEST(Kalman, GainSatisfiesItsRiccatiEquation) {
  std::mt19937 gen(5);
  for (int trial = 0; trial < 4; ++trial) {
    const Index n = 4 + trial, p = 1 + trial % 3;
    Mat A = random_matrix(gen, n, n, 1.0);
    A *= (trial % 2 ? 1.15 : 0.8) / spectral_radius(A);  // unstable plants too
    const Mat C = random_matrix(gen, p, n, 1.0);
    const Mat W = random_spd(gen, n, 0.3, 1e-3);
    const Mat V = random_spd(gen, p, 0.2, 1e-2);
    const auto k = dmpc::design_kalman(A, C, W, V);
    const Mat& P = k.P;
    // The residual of P = A P A' - A P C' (C P C' + V)^-1 C P A' + W, evaluated here.
    const Mat S = C * P * C.transpose() + V;
    const Mat APCt = A * P * C.transpose();
    const Mat res = A * P * A.transpose() - APCt * S.inverse() * APCt.transpose() + W - P;
    const double scale = std::max(1.0, P.cwiseAbs().maxCoeff());
    EXPECT_LT(res.cwiseAbs().maxCoeff() / scale, 1e-9) << "trial " << trial;
    EXPECT_LT(dmpc::kalman_residual(A, C, W, V, P), 1e-9);
    // It is the stabilising solution: the one the covariance recursion converges to.
    EXPECT_LT((P - riccati_by_iteration(A, C, W, V)).cwiseAbs().maxCoeff() / scale, 1e-8);
    EXPECT_LT((k.L - gain_by_hand(P, C, V)).cwiseAbs().maxCoeff(),
              1e-9 * std::max(1.0, k.L.cwiseAbs().maxCoeff()));
    EXPECT_LT(spectral_radius(A - A * k.L * C), 1.0);
    EXPECT_GE(Eigen::SelfAdjointEigenSolver<Mat>(P).eigenvalues().minCoeff(), -1e-12);
  }
}

TEST(Kalman, FloatInstantiation) {
  dmpc::Matrix<float> A(2, 2), C(1, 2);
  A << 1.1f, 0.2f, 0.0f, 0.7f;
  C << 1.0f, 0.0f;
  const dmpc::Matrix<float> W = dmpc::Matrix<float>::Identity(2, 2) * 0.1f;
  const dmpc::Matrix<float> V = dmpc::Matrix<float>::Identity(1, 1);
  const auto k = dmpc::design_kalman(A, C, W, V);
  EXPECT_LT(dmpc::kalman_residual(A, C, W, V, k.P), 1e-4f);
}

TEST(Kalman, UndetectableOrUnexcitedModesAreRefused) {
  Mat A(2, 2), C(1, 2);
  A << 1.2, 0.0, 0.0, 0.5;  // the unstable mode 1.2 does not reach the output
  C << 0.0, 1.0;
  EXPECT_FALSE(dmpc::is_detectable(A, C));
  EXPECT_THROW(dmpc::design_kalman<double>(A, C, Mat::Identity(2, 2), Mat::Identity(1, 1)),
               dmpc::NumericalError);
  A(0, 0) = 0.9;  // an unobservable but stable mode is fine
  EXPECT_TRUE(dmpc::is_detectable(A, C));
  EXPECT_NO_THROW(dmpc::design_kalman<double>(A, C, Mat::Identity(2, 2), Mat::Identity(1, 1)));
  // An integrator without process noise: P = 0, the filter never corrects it.
  EXPECT_THROW(dmpc::design_kalman<double>(Mat::Identity(1, 1), Mat::Identity(1, 1),
                                           Mat::Zero(1, 1), Mat::Identity(1, 1)),
               dmpc::NumericalError);
}

TEST(Kalman, BadInputNamesTheField) {
  const Mat A = 0.5 * Mat::Identity(2, 2), C = Mat::Ones(1, 2), W = Mat::Identity(2, 2),
            V = Mat::Identity(1, 1);
  expect_field([&] { dmpc::design_kalman<double>(Mat::Ones(2, 3), C, W, V); }, "A");
  expect_field([&] { dmpc::design_kalman<double>(A, Mat::Ones(1, 3), W, V); }, "C");
  expect_field([&] { dmpc::design_kalman<double>(A, C, Mat::Identity(3, 3), V); }, "W");
  expect_field([&] { dmpc::design_kalman<double>(A, C, W, Mat::Identity(2, 2)); }, "V");
  Mat bad = A;
  bad(1, 0) = kNaN;
  expect_field([&] { dmpc::design_kalman<double>(bad, C, W, V); }, "A");
  Mat Wn = W;
  Wn(0, 0) = -1.0;  // indefinite
  expect_field([&] { dmpc::design_kalman<double>(A, C, Wn, V); }, "W");
  Mat Wa = W;
  Wa(0, 1) = 0.3;  // not symmetric
  expect_field([&] { dmpc::design_kalman<double>(A, C, Wa, V); }, "W");
  expect_field([&] { dmpc::design_kalman<double>(A, C, W, Mat::Zero(1, 1)); }, "V");  // PSD only
  Mat Vn = V;
  Vn(0, 0) = kNaN;
  expect_field([&] { dmpc::design_kalman<double>(A, C, W, Vn); }, "V");
  expect_field([&] { dmpc::design_kalman<double>(A, C, Wn, V, "estimator"); }, "estimator.W");
  expect_field([&] { dmpc::kalman_residual<double>(A, C, W, V, Mat::Identity(3, 3)); }, "P");
  expect_field([&] { dmpc::is_detectable<double>(A, Mat::Ones(1, 3)); }, "C");
}

// -- the estimation error decays at the filter's rate ----------------------------------------

TEST(Estimator, ErrorDecaysAtTheRateOfTheFilterEigenvalues) {
  const auto m = three_subsystems(11, 1.05);  // unstable subsystems: the filter must work
  const Mat A = m.stacked_A(), B = m.stacked_B(), C = m.stacked_C();
  const Index n = A.rows();
  Settings s;
  s.W = 0.1 * Mat::Identity(n, n);
  s.V = Mat::Identity(C.rows(), C.rows());
  auto est = Estimator::centralized(m, s);
  const Mat& L = est.gain().L;
  // e(k|k) = x(k) - x^(k|k) obeys e(k+1|k+1) = (I - L C) A e(k|k), whatever the inputs.
  const Mat E = (Mat::Identity(n, n) - L * C) * A;
  const double rho = spectral_radius(E);
  ASSERT_LT(rho, 1.0);
  ASSERT_GT(rho, 0.05);
  EXPECT_NEAR(rho, spectral_radius(A - A * L * C), 1e-9);  // the predictor form's spectrum

  std::mt19937 gen(3);
  Vec x = random_vector(gen, n), u = Vec::Zero(B.cols());
  // A window over which rho^k falls from 1 to about 1e-8: far above rounding.
  const Index K = static_cast<Index>(std::ceil(std::log(1e-8) / std::log(rho)));
  std::vector<Vec> e;
  for (Index k = 0; k <= K; ++k) {
    est.update(C * x, u);  // u(k-1); the first update uses the prior 0 and no prediction
    e.push_back(x - est.state());
    if (k > 0) {
      const Vec expected = E * e[static_cast<size_t>(k - 1)];
      EXPECT_LT((e.back() - expected).norm(), 1e-10 * (1.0 + expected.norm())) << "k=" << k;
    }
    u = random_vector(gen, B.cols());
    x = A * x + B * u;
  }
  const Index k1 = K / 4;
  const double rate = std::pow(e.back().norm() / e[static_cast<size_t>(k1)].norm(),
                               1.0 / static_cast<double>(K - k1));
  EXPECT_NEAR(rate, rho, 0.03 * rho);
  EXPECT_LT(e.back().norm(), 1e-6 * e.front().norm());
}

// -- a local estimator is the plain filter of its subsystem -------------------------------

TEST(Estimator, LocalFilterEqualsAHandWrittenOne) {
  const auto m = three_subsystems(7, 0.95);
  const Index i = 1;  // u_0 and u_2 act on it
  ASSERT_EQ(m.graph().in(i), (std::vector<Index>{0, 2}));
  const Mat A = m.subsystem(i).A, C = m.subsystem(i).C;
  const Mat B = m.input_matrix(i, i), B0 = m.input_matrix(i, 0), B2 = m.input_matrix(i, 2);
  const Index nx = A.rows();
  Settings s;
  s.measured_outputs = {1};  // one of its two outputs
  std::mt19937 gen(9);
  s.W = random_spd(gen, nx, 0.2, 1e-2);
  s.V = 0.05 * Mat::Identity(1, 1);
  auto est = Estimator::make(m, i, s);
  auto est_plant = Estimator::make(m, i, s);
  EXPECT_EQ(est.neighbours(), (std::vector<Index>{0, 2}));
  EXPECT_EQ(est.neighbour_inputs(), m.inputs(0) + m.inputs(2));

  // The hand-written filter, its gain from the Riccati recursion.
  const Mat Cm = C.row(1);
  const Mat L = gain_by_hand(riccati_by_iteration(A, Cm, s.W, s.V), Cm, s.V);
  EXPECT_LT((est.gain().L - L).cwiseAbs().maxCoeff(), 1e-9);

  // The whole plant simulated with process and measurement noise.
  Vec x = random_vector(gen, m.total_states());
  Vec u_plant = Vec::Zero(m.total_inputs());
  const Mat Ap = m.stacked_A(), Bp = m.stacked_B(), Cp = m.stacked_C();
  Vec xhat = Vec::Zero(nx);  // the prior x^(0|-1)
  std::normal_distribution<double> noise(0.0, 0.1);
  for (Index k = 0; k < 60; ++k) {
    const Vec y_all = Cp * x;
    const double y = y_all(m.output_offset(i) + 1) + noise(gen);
    const Vec u_i = u_plant.segment(m.input_offset(i), m.inputs(i));
    const Vec u_0 = u_plant.segment(m.input_offset(0), m.inputs(0));
    const Vec u_2 = u_plant.segment(m.input_offset(2), m.inputs(2));
    if (k > 0) xhat = A * xhat + B * u_i + B0 * u_0 + B2 * u_2;  // predict with u(k-1)
    xhat += L * (Vec::Constant(1, y) - Cm * xhat);               // correct with y(k)
    Vec nbr(u_0.size() + u_2.size());
    nbr << u_0, u_2;
    est.update(Vec::Constant(1, y), u_i, nbr);
    est_plant.update_from_plant(Vec::Constant(1, y), u_plant);
    EXPECT_LT((est.state() - xhat).norm(), 1e-9 * (1.0 + xhat.norm())) << "k=" << k;
    EXPECT_LT((est_plant.state() - xhat).norm(), 1e-9 * (1.0 + xhat.norm())) << "k=" << k;
    u_plant = random_vector(gen, m.total_inputs());
    x = Ap * x + Bp * u_plant + random_vector(gen, m.total_states(), 0.05);
  }
}

TEST(Estimator, LocalFiltersOfAllSubsystemsConvergeOnANoiseFreePlant) {
  const auto m = three_subsystems(13, 1.02, 0.4);
  std::vector<Estimator> est;
  for (Index i = 0; i < m.subsystems(); ++i) {
    Settings s;
    s.W = 0.1 * Mat::Identity(m.states(i), m.states(i));
    s.V = Mat::Identity(m.outputs(i), m.outputs(i));
    est.push_back(Estimator::make(m, i, s));
  }
  const Mat Ap = m.stacked_A(), Bp = m.stacked_B(), Cp = m.stacked_C();
  std::mt19937 gen(4);
  Vec x = random_vector(gen, m.total_states()), u = Vec::Zero(m.total_inputs());
  const double e0 = x.norm();
  for (Index k = 0; k < 400; ++k) {
    const Vec y = Cp * x;
    for (Index i = 0; i < m.subsystems(); ++i)
      est[static_cast<size_t>(i)].update_from_plant(y.segment(m.output_offset(i), m.outputs(i)), u);
    u = random_vector(gen, m.total_inputs());
    if (k + 1 < 400) x = Ap * x + Bp * u;
  }
  double err = 0;
  for (Index i = 0; i < m.subsystems(); ++i)
    err += (x.segment(m.state_offset(i), m.states(i)) - est[static_cast<size_t>(i)].state())
               .squaredNorm();
  EXPECT_LT(std::sqrt(err), 1e-9 * e0);
}

TEST(Estimator, ResetSetsThePriorTheFirstUpdateCorrects) {
  const auto m = two_tanks(0.4);
  Settings s;
  s.disturbance.kind = DisturbanceKind::Output;
  s.W = 0.1 * Mat::Identity(3, 3);
  s.V = Mat::Identity(1, 1);
  auto est = Estimator::make(m, 0, s);
  Vec x(2), d(1);
  x << 0.3, -0.1;
  d << 0.05;
  est.reset(x, d);
  EXPECT_EQ(est.state(), x);
  // A measurement that agrees with the prior leaves it unchanged (zero innovation), whatever
  // the inputs: the first update does not predict.
  const Vec y = m.subsystem(0).C * x + d;
  est.update(y, Vec::Constant(1, 7.0), Vec::Constant(1, -3.0));
  EXPECT_LT((est.state() - x).norm(), 1e-15);
  EXPECT_LT((est.disturbance() - d).norm(), 1e-15);
  // The second update predicts with the inputs of k-1: x+ = A x + B_00 u_0 + B_01 u_1 + Bd d.
  const Vec u0 = Vec::Constant(1, 0.2), u1 = Vec::Constant(1, -0.4);
  const Vec x1 = m.subsystem(0).A * x + m.input_matrix(0, 0) * u0 + m.input_matrix(0, 1) * u1;
  est.update(m.subsystem(0).C * x1 + d, u0, u1);
  EXPECT_LT((est.prior().head(2) - x1).norm(), 1e-15);
  EXPECT_LT((est.state() - x1).norm(), 1e-15);
}

// -- no heap allocation online -------------------------------------------------------------

// -- state coupling and measured disturbances (issue 11): the plant -----------------------

// Three subsystems of two states, coupled through their states (0 <-> 1 <-> 2) and through
// one input (u_0 acts on 1), with measured disturbances on 0 (one) and 2 (two), none on 1.
// Discrete time. Each (C_i, A_ii) is observable from the first state.
dmpc::CoupledModel<double> state_coupled_with_w(double coupling = 0.15) {
  std::vector<dmpc::Subsystem<double>> subs(3);
  const double diag[3][4] = {{0.9, 0.1, 0.05, 0.8},
                             {0.7, 0.2, -0.1, 0.85},
                             {0.95, -0.05, 0.1, 0.6}};
  for (Index i = 0; i < 3; ++i) {
    auto& s = subs[static_cast<size_t>(i)];
    const auto* d = diag[i];
    s.A = (Mat(2, 2) << d[0], d[1], d[2], d[3]).finished();
    s.C = (Mat(1, 2) << 1, 0).finished();
    s.couplings.push_back({i, (Mat(2, 1) << 1, 0.3 * static_cast<double>(i + 1)).finished()});
  }
  subs[1].couplings.push_back({0, (Mat(2, 1) << 0.2, -0.1).finished()});
  subs[0].state_couplings.push_back({1, (Mat(2, 2) << 0, 0, coupling, 0.05).finished()});
  subs[1].state_couplings.push_back({0, (Mat(2, 2) << 0, coupling, 0, 0).finished()});
  subs[1].state_couplings.push_back({2, (Mat(2, 2) << 0, 0, 0.5 * coupling, coupling).finished()});
  subs[2].state_couplings.push_back({1, (Mat(2, 2) << coupling, 0, 0, 0).finished()});
  subs[0].F = (Mat(2, 1) << 0.1, 0.3).finished();
  subs[2].F = (Mat(2, 2) << 0.2, 0, 0, 0.4).finished();
  return dmpc::make_model(std::move(subs), 1.0);
}

// One estimator per subsystem; W = w I over [x ; d], V = 1e-2 I.
std::vector<Estimator> local_filters(const dmpc::CoupledModel<double>& m, DisturbanceKind kind,
                                     double w) {
  std::vector<Estimator> est;
  for (Index i = 0; i < m.subsystems(); ++i) {
    Settings s;
    s.disturbance.kind = kind;
    const Index nd = kind == DisturbanceKind::Output ? m.outputs(i) : 0;
    s.W = w * Mat::Identity(m.states(i) + nd, m.states(i) + nd);
    s.V = 1e-2 * Mat::Identity(m.outputs(i), m.outputs(i));
    est.push_back(Estimator::make(m, i, s));
  }
  return est;
}

// x(k+1) of the plant, block by block from the subsystems' fields (the brute-force rollout of
// x_i(k+1) = A_ii x_i + sum_j A_ij x_j + sum_j B_ij u_j + F_i w_i).
Vec plant_step(const dmpc::CoupledModel<double>& m, const Vec& x, const Vec& u, const Vec& w) {
  Vec next = Vec::Zero(x.size());
  for (Index i = 0; i < m.subsystems(); ++i) {
    const auto& s = m.subsystem(i);
    auto xi = next.segment(m.state_offset(i), m.states(i));
    xi += s.A * x.segment(m.state_offset(i), m.states(i));
    for (const auto& sc : s.state_couplings)
      xi += sc.A * x.segment(m.state_offset(sc.from), m.states(sc.from));
    for (const auto& c : s.couplings)
      xi += c.B * u.segment(m.input_offset(c.from), m.inputs(c.from));
    if (s.F.cols() > 0) xi += s.F * w.segment(m.disturbance_offset(i), m.disturbances(i));
  }
  return next;
}

TEST(Estimator, UpdateAllocatesNothing) {
  if (!DMPC_COUNT_ALLOCATIONS) GTEST_SKIP() << "allocations are not counted under AddressSanitizer";
  const auto m = three_subsystems();
  Settings s;
  s.W = 0.1 * Mat::Identity(m.states(1) + m.outputs(1), m.states(1) + m.outputs(1));
  s.V = Mat::Identity(m.outputs(1), m.outputs(1));
  s.disturbance.kind = DisturbanceKind::Output;
  auto est = Estimator::make(m, 1, s);
  auto calc = dmpc::TargetCalculator<double>::make(
      m, Mat(),
      dmpc::stack_disturbance_models<double>(
          m,
          {dmpc::make_disturbance_model<double>(m.subsystem(0).A, m.own_input(0), m.subsystem(0).C,
                                                {}, {DisturbanceKind::None, Mat(), Mat()}),
           est.disturbance_model(),
           dmpc::make_disturbance_model<double>(m.subsystem(2).A, m.own_input(2), m.subsystem(2).C,
                                                {}, {DisturbanceKind::None, Mat(), Mat()})}));
  const Vec y = Vec::Ones(m.outputs(1)), u = Vec::Ones(m.inputs(1));
  const Vec nbr = Vec::Ones(est.neighbour_inputs()), u_plant = Vec::Ones(m.total_inputs());
  const Vec r = Vec::Ones(m.total_outputs());
  est.update(y, u, nbr);
  auto tracker = dmpc::NeighbourInputs<double>::make(
      m, 1, dmpc::Tuning<double>::uniform(m, {.horizon = dmpc::Horizon::make(6, 2)}),
      dmpc::Scheme::Distributed);
  dmpc::Inbox<double> inbox(tracker.neighbours().size());
  for (size_t n = 0; n < inbox.size(); ++n) {
    inbox[n].sender = tracker.neighbours()[n];
    inbox[n].payload = Vec::Ones(2 * m.inputs(inbox[n].sender));
  }
  tracker.update(inbox);  // sample 0
  // A filter with state neighbours and a measured disturbance (issue 11): the full update.
  const auto mc = state_coupled_with_w();
  auto coupled = local_filters(mc, DisturbanceKind::Output, 0.1)[0];
  const Vec yc = Vec::Ones(1), uc = Vec::Ones(1), nuc = Vec::Ones(coupled.neighbour_inputs()),
            nxc = Vec::Ones(coupled.neighbour_states()), wc = Vec::Ones(1);
  const Vec uc_plant = Vec::Ones(mc.total_inputs()), wc_plant = Vec::Ones(mc.total_disturbances()),
            xc_plant = Vec::Ones(mc.total_states());
  coupled.update(yc, uc, nuc, nxc, wc);
  AllocationWindow w;
  double sum = 0;
  for (int k = 0; k < 200; ++k) {
    for (auto& msg : inbox) msg.sample = k;  // every plan of k arrives for k + 1
    sum += tracker.update(inbox)(0);
    est.update(y, u, nbr);
    est.update_from_plant(y, u_plant);
    sum += calc.compute(r, est.disturbance()).u(0);
    coupled.update(yc, uc, nuc, nxc, wc);
    coupled.update_from_plant(yc, uc_plant, wc_plant, xc_plant);
    sum += coupled.state()(0);
  }
  EXPECT_EQ(w.stop(), 0);
  EXPECT_TRUE(std::isfinite(sum));
}

// -- state coupling and measured disturbances (issue 11): the tests -----------------------

// No noise, every filter started at the true state: the estimates stay the true states while
// the plant runs under random inputs and measured disturbances; the local filters take the
// neighbours' previous estimates as known inputs (one through the plant-vector form, the others
// through the explicit update), and the centralized filter takes the stacked plant w.
TEST(Estimator, StateCoupledFiltersWithMeasuredDisturbancesTrackTheTrueStateExactly) {
  const auto m = state_coupled_with_w();
  auto est = local_filters(m, DisturbanceKind::None, 0.1);
  Settings cs;
  cs.W = 0.1 * Mat::Identity(m.total_states(), m.total_states());
  cs.V = 1e-2 * Mat::Identity(m.total_outputs(), m.total_outputs());
  auto central = Estimator::centralized(m, cs);
  std::mt19937 gen(21);
  std::uniform_real_distribution<double> unif(-1, 1);
  Vec x = random_vector(gen, m.total_states());
  for (Index i = 0; i < 3; ++i)
    est[static_cast<size_t>(i)].reset(x.segment(m.state_offset(i), m.states(i)));
  central.reset(x);
  const Mat C = m.stacked_C();
  Vec xhat_prev = Vec::Zero(m.total_states()), u = Vec::Zero(m.total_inputs()),
      w = Vec::Zero(m.total_disturbances());
  double worst = 0;
  for (int k = 0; k < 60; ++k) {
    const Vec y = C * x;
    Vec xhat(m.total_states());
    for (Index i = 0; i < 3; ++i) {
      auto& e = est[static_cast<size_t>(i)];
      const Vec yi = y.segment(m.output_offset(i), m.outputs(i));
      if (i == 0) {
        e.update_from_plant(yi, u, w, xhat_prev);
      } else {  // the explicit form: what a process would assemble from its messages
        std::vector<double> nu, nx;
        for (Index j : e.neighbours())
          for (Index r = 0; r < m.inputs(j); ++r) nu.push_back(u(m.input_offset(j) + r));
        for (Index j : e.state_neighbours())
          for (Index r = 0; r < m.states(j); ++r) nx.push_back(xhat_prev(m.state_offset(j) + r));
        e.update(yi, u.segment(m.input_offset(i), m.inputs(i)),
                 Eigen::Map<Vec>(nu.data(), static_cast<Index>(nu.size())),
                 Eigen::Map<Vec>(nx.data(), static_cast<Index>(nx.size())),
                 w.segment(m.disturbance_offset(i), m.disturbances(i)));
      }
      xhat.segment(m.state_offset(i), m.states(i)) = e.state();
    }
    central.update_from_plant(y, u, w);
    worst = std::max(worst, (xhat - x).norm() / (1.0 + x.norm()));
    worst = std::max(worst, (central.state() - x).norm() / (1.0 + x.norm()));
    xhat_prev = xhat;
    u = Vec::NullaryExpr(m.total_inputs(), [&] { return unif(gen); });
    w = Vec::NullaryExpr(m.total_disturbances(), [&] { return 2 * unif(gen); });
    x = plant_step(m, x, u, w);
  }
  EXPECT_LT(worst, 1e-12);
  EXPECT_GT(x.norm(), 0.1);  // the plant moved: the inputs were not negligible
}

// The float instantiation of the full update: the float filters of the cast model follow the
// double plant from the true state to float rounding.
TEST(Estimator, StateCoupledFloatFilterFollowsThePlant) {
  const auto m = state_coupled_with_w();
  const auto mf = m.cast<float>();
  dmpc::EstimatorSettings<float> s;
  s.W = 0.1f * dmpc::Matrix<float>::Identity(2, 2);
  s.V = 1e-2f * dmpc::Matrix<float>::Identity(1, 1);
  std::vector<dmpc::LocalEstimator<float>> est;
  for (Index i = 0; i < 3; ++i) est.push_back(dmpc::LocalEstimator<float>::make(mf, i, s));
  std::mt19937 gen(4);
  std::uniform_real_distribution<double> unif(-1, 1);
  Vec x = random_vector(gen, m.total_states());
  for (Index i = 0; i < 3; ++i)
    est[static_cast<size_t>(i)].reset(
        x.segment(m.state_offset(i), m.states(i)).cast<float>().eval());
  dmpc::Vector<float> xhat_prev = x.cast<float>(), u = dmpc::Vector<float>::Zero(3),
                      w = dmpc::Vector<float>::Zero(3);
  double worst = 0;
  for (int k = 0; k < 30; ++k) {
    const Vec y = m.stacked_C() * x;
    dmpc::Vector<float> xhat(6);
    for (Index i = 0; i < 3; ++i) {
      auto& e = est[static_cast<size_t>(i)];
      e.update_from_plant(y.segment(m.output_offset(i), 1).cast<float>().eval(), u, w, xhat_prev);
      xhat.segment(m.state_offset(i), 2) = e.state();
    }
    worst = std::max(worst, (xhat.cast<double>() - x).norm() / (1.0 + x.norm()));
    xhat_prev = xhat;
    const Vec ud = Vec::NullaryExpr(3, [&] { return unif(gen); });
    const Vec wd = Vec::NullaryExpr(3, [&] { return unif(gen); });
    u = ud.cast<float>();
    w = wd.cast<float>();
    x = plant_step(m, x, u.cast<double>(), w.cast<double>());
  }
  EXPECT_LT(worst, 1e-5);
}

// Started wrong, the stacked a-posteriori error [x - x^ ; -d^] obeys e(k) = (I - L C) A_full
// e(k-1), A_full coupling the filters through A_ij, and decays (or grows) at that matrix's
// spectral radius, which estimation_error_radius reports. With the weaker coupling the coupled
// error decays; with the stronger one it grows although every filter on its own is stable
// (the per-filter radius would miss it).
TEST(Estimator, StateCoupledErrorObeysTheCoupledFilterMatrixAndMovesAtItsRadius) {
  for (double coupling : {0.12, 0.3}) {
    SCOPED_TRACE("coupling " + std::to_string(coupling));
    const auto m = state_coupled_with_w(coupling);
    auto est = local_filters(m, DisturbanceKind::Output, 1e-3);
    const Mat E = coupled_error_matrix(m, est);
    const double rho = spectral_radius(E);
    double own = 0;  // the filters on their own: the diagonal blocks
    for (Index i = 0, o = 0; i < 3; ++i) {
      const Index nz = est[static_cast<size_t>(i)].states() +
                       est[static_cast<size_t>(i)].disturbances();
      own = std::max(own, spectral_radius(E.block(o, o, nz, nz)));
      o += nz;
    }
    std::printf("coupling %.2f: coupled filter error radius %.6f, the filters on their own %.6f\n",
                coupling, rho, own);
    EXPECT_LT(own, 1.0);
    if (coupling > 0.2) {
      EXPECT_GT(rho, 1.05);  // the coupled error grows
    }
    if (coupling < 0.2) {
      EXPECT_LT(rho, 1.0);  // the coupled error decays
    }
    EXPECT_NEAR(dmpc::estimation_error_radius(est), rho, 1e-10);

    std::mt19937 gen(8);
    std::uniform_real_distribution<double> unif(-1, 1);
    Vec x = random_vector(gen, m.total_states());
    const Mat C = m.stacked_C();
    Vec xhat_prev = Vec::Zero(m.total_states()), u = Vec::Zero(m.total_inputs()),
        w = Vec::Zero(m.total_disturbances());
    std::vector<Vec> errors;
    std::vector<double> scale;  // ||x(k)|| + ||x^(k)||: the size of the rounding in e(k)
    const int K = 160;
    for (int k = 0; k <= K; ++k) {
      const Vec y = C * x;
      Vec xhat(m.total_states());
      std::vector<double> e_stack;
      for (auto& e : est) {
        const Index i = e.id();
        e.update_from_plant(y.segment(m.output_offset(i), m.outputs(i)), u, w, xhat_prev);
        xhat.segment(m.state_offset(i), m.states(i)) = e.state();
        const Vec ex = x.segment(m.state_offset(i), m.states(i)) - e.state();
        e_stack.insert(e_stack.end(), ex.data(), ex.data() + ex.size());
        for (Index q = 0; q < e.disturbances(); ++q) e_stack.push_back(-e.disturbance()(q));
      }
      errors.push_back(Eigen::Map<Vec>(e_stack.data(), static_cast<Index>(e_stack.size())));
      scale.push_back(1.0 + x.norm() + xhat.norm());
      xhat_prev = xhat;
      u = Vec::NullaryExpr(m.total_inputs(), [&] { return unif(gen); });
      w = Vec::NullaryExpr(m.total_disturbances(), [&] { return unif(gen); });
      x = plant_step(m, x, u, w);
    }
    // The first update corrects the zero prior without predicting; from then on the recursion.
    for (size_t k = 1; k < 60; ++k)
      EXPECT_LT((E * errors[k - 1] - errors[k]).norm(), 1e-12 * scale[k]) << "k=" << k;
    const size_t a = 80, b = 160;
    const double rate = std::pow(errors[b].norm() / errors[a].norm(),
                                 1.0 / static_cast<double>(b - a));
    EXPECT_NEAR(rate, rho, 0.01 * rho);
  }
}

TEST(Estimator, StateCouplingAndMeasuredDisturbanceBadInputNamesTheField) {
  const auto m = state_coupled_with_w();
  auto est = local_filters(m, DisturbanceKind::None, 0.1);
  // The blocks the filters hold are the model's.
  EXPECT_EQ(est[1].state_neighbours(), (std::vector<Index>{0, 2}));
  EXPECT_EQ(est[0].state_neighbours(), (std::vector<Index>{1}));
  Mat A1n(2, 4);
  A1n << *m.state_block(1, 0), *m.state_block(1, 2);
  EXPECT_EQ(est[1].neighbour_A(), A1n);
  EXPECT_EQ(est[1].neighbour_states(), 4);
  EXPECT_EQ(est[2].F(), m.subsystem(2).F);
  EXPECT_EQ(est[2].disturbance_inputs(), 2);
  EXPECT_EQ(est[1].disturbance_inputs(), 0);
  EXPECT_EQ(est[1].F().cols(), 0);

  auto& e0 = est[0];  // n_w = 1, state neighbour 1, no input neighbours
  auto& e1 = est[1];  // no w, state neighbours 0 and 2, input neighbour 0
  const Vec y = Vec::Ones(1), u = Vec::Ones(1), none = Vec(), nx0 = Vec::Ones(2), w0 = Vec::Ones(1);
  const Vec u_plant = Vec::Ones(3), w_plant = Vec::Ones(3), xhat = Vec::Ones(6);
  e0.update(y, u, none, nx0, w0);
  e1.update(y, u, Vec::Ones(1), Vec::Ones(4), none);
  const Vec before0 = e0.estimate(), before1 = e1.estimate();
  expect_field([&] { e0.update(y, u, none); }, "neighbour_states");
  expect_field([&] { e0.update(y, u); }, "neighbour_states");
  expect_field([&] { e0.update(y, u, none, Vec::Ones(3), w0); }, "neighbour_states");
  Vec bad = nx0;
  bad(1) = kNaN;
  expect_field([&] { e0.update(y, u, none, bad, w0); }, "neighbour_states");
  expect_field([&] { e0.update(y, u, none, nx0, none); }, "w");  // the model has F_0
  expect_field([&] { e0.update(y, u, none, nx0, Vec::Ones(2)); }, "w");
  Vec wn = w0;
  wn(0) = kNaN;
  expect_field([&] { e0.update(y, u, none, nx0, wn); }, "w");
  expect_field([&] { e1.update(y, u, Vec::Ones(1), Vec::Ones(4), Vec::Ones(1)); }, "w");  // no F_1
  expect_field([&] { e0.update(Vec::Ones(2), u, none, nx0, w0); }, "y");
  expect_field([&] { e1.update(y, u, Vec::Ones(2), Vec::Ones(4), none); }, "neighbour_inputs");
  expect_field([&] { e0.update_from_plant(y, u_plant); }, "w_plant");
  expect_field([&] { e1.update_from_plant(y, u_plant); }, "xhat_prev");
  expect_field([&] { e0.update_from_plant(y, u_plant, w_plant); }, "xhat_prev");
  expect_field([&] { e0.update_from_plant(y, u_plant, Vec::Ones(2), xhat); }, "w_plant");
  expect_field([&] { e0.update_from_plant(y, u_plant, w_plant, Vec::Ones(5)); }, "xhat_prev");
  Vec xn = xhat;
  xn(3) = kNaN;
  expect_field([&] { e0.update_from_plant(y, u_plant, w_plant, xn); }, "xhat_prev");
  EXPECT_EQ(e0.estimate(), before0);  // a refused update changes nothing
  EXPECT_EQ(e1.estimate(), before1);
  // The centralized filter takes the stacked w, and needs it.
  Settings cs;
  cs.W = Mat::Identity(6, 6);
  cs.V = Mat::Identity(3, 3);
  auto central = Estimator::centralized(m, cs);
  EXPECT_EQ(central.disturbance_inputs(), 3);
  EXPECT_TRUE(central.state_neighbours().empty());
  expect_field([&] { central.update_from_plant(Vec::Ones(3), u_plant); }, "w_plant");
  expect_field([&] { central.update(Vec::Ones(3), u_plant); }, "w");
  central.update_from_plant(Vec::Ones(3), u_plant, w_plant);
  // With state coupling the radius needs every subsystem's filter, in order.
  expect_field(
      [&] {
        dmpc::estimation_error_radius<double>({est[1], est[0], est[2]});
      },
      "estimators[0]");
}

// -- offset-free tracking ------------------------------------------------------------------

// The LQR gain of (A, B, Q, R), u = -K x, from the control DARE.
Mat lqr_gain(const Mat& A, const Mat& B, const Mat& Q, const Mat& R) {
  const Mat P = dmpc::solve_dare(A, B, Q, R);
  return (R + B.transpose() * P * B).llt().solve(B.transpose() * P * A);
}

// Runs the linear plant x+ = A x + B (u + p_in), y = C x + p_out under the estimator, the
// target calculation and u = u_s - K (x^ - x_s); returns the output error at the end and
// the last disturbance estimate (stacked over `est`).
struct LoopResult {
  double output_error = 0;
  Vec d_hat;
  bool exact = false;
};
LoopResult offset_free_loop(const dmpc::CoupledModel<double>& m, std::vector<Estimator>& est,
                            dmpc::TargetCalculator<double>& calc, const Vec& r, const Vec& p_in,
                            const Vec& p_out, Index steps) {
  const Mat A = m.stacked_A(), B = m.stacked_B(), C = m.stacked_C();
  const Mat K = lqr_gain(A, B, C.transpose() * C + 1e-2 * Mat::Identity(A.rows(), A.rows()),
                         Mat::Identity(B.cols(), B.cols()));
  Vec x = Vec::Zero(A.rows()), u = Vec::Zero(B.cols());
  Vec xhat(A.rows()), dhat;
  LoopResult out;
  for (Index k = 0; k < steps; ++k) {
    const Vec y = C * x + p_out;
    std::vector<double> d;
    Index at = 0;
    for (auto& e : est) {  // local estimators (or the one centralized)
      const Index ny = e.measurements();
      const Vec yi = est.size() == 1 ? y : Vec(y.segment(at, ny));
      at += ny;
      e.update_from_plant(yi, u);
      const Index off = est.size() == 1 ? 0 : m.state_offset(e.id());
      xhat.segment(off, e.states()) = e.state();
      for (Index q = 0; q < e.disturbances(); ++q) d.push_back(e.disturbance()(q));
    }
    dhat = Eigen::Map<Vec>(d.data(), static_cast<Index>(d.size()));
    const auto& t = calc.compute(r, dhat);
    out.exact = t.exact;
    u = t.u - K * (xhat - t.x);
    x = A * x + B * (u + p_in);
    out.output_error = (C * x + p_out - r).cwiseAbs().maxCoeff();
  }
  out.d_hat = dhat;
  return out;
}

TEST(OffsetFree, CentralizedInputDisturbanceIsEstimatedAndRejected) {
  const auto m = two_tanks(0.4);
  const Index n = m.total_states(), nu = m.total_inputs(), ny = m.total_outputs();
  Settings s;
  s.disturbance.kind = DisturbanceKind::Input;  // d: one per plant input
  s.W = Mat::Identity(n + nu, n + nu) * 1e-3;
  s.W.bottomRightCorner(nu, nu) = 1e-2 * Mat::Identity(nu, nu);
  s.V = 1e-2 * Mat::Identity(ny, ny);
  std::vector<Estimator> est{Estimator::centralized(m, s)};
  ASSERT_EQ(est[0].disturbances(), nu);
  auto calc = dmpc::TargetCalculator<double>::make(m, Mat(), est[0].disturbance_model());
  EXPECT_TRUE(calc.always_exact());
  Vec r(2), p(2);
  r << 0.3, -0.2;
  p << 0.05, -0.08;  // the true, unmeasured input disturbance
  const auto res = offset_free_loop(m, est, calc, r, p, Vec::Zero(ny), 4000);
  EXPECT_LT(res.output_error, 1e-9);
  EXPECT_LT((res.d_hat - p).cwiseAbs().maxCoeff(), 1e-9) << res.d_hat.transpose();
  EXPECT_TRUE(res.exact);
  // Without the disturbance model the same loop keeps an offset.
  Settings plain = s;
  plain.disturbance = {};
  plain.W = 1e-3 * Mat::Identity(n, n);
  std::vector<Estimator> est_plain{Estimator::centralized(m, plain)};
  auto calc_plain = dmpc::TargetCalculator<double>::make(m, Mat(),
                                                         est_plain[0].disturbance_model());
  const auto off = offset_free_loop(m, est_plain, calc_plain, r, p, Vec::Zero(ny), 4000);
  EXPECT_GT(off.output_error, 1e-3);
}

TEST(OffsetFree, LocalOutputDisturbancesRejectAnyConstantDisturbance) {
  const auto m = two_tanks(0.4);
  std::vector<Estimator> est;
  std::vector<dmpc::DisturbanceModel<double>> models;
  for (Index i = 0; i < 2; ++i) {
    Settings s;
    s.disturbance.kind = DisturbanceKind::Output;  // n_d = n_y: offset-free for any disturbance
    s.W = 1e-3 * Mat::Identity(3, 3);
    s.W(2, 2) = 1e-2;
    s.V = 1e-2 * Mat::Identity(1, 1);
    est.push_back(Estimator::make(m, i, s));
    models.push_back(est.back().disturbance_model());
  }
  auto calc = dmpc::TargetCalculator<double>::make(m, Mat(),
                                                   dmpc::stack_disturbance_models(m, models));
  Vec r(2), p_in(2), p_out(2);
  r << -0.1, 0.25;
  p_in << 0.04, 0.03;    // the plant's disturbance is not of the modelled kind
  p_out << -0.02, 0.01;  // and there is an output bias besides
  const auto res = offset_free_loop(m, est, calc, r, p_in, p_out, 2000);
  EXPECT_LT(res.output_error, 1e-9);
}

// -- the disturbance model's detectability ---------------------------------------------------

TEST(OffsetFree, UndetectableDisturbanceModelsAreRejected) {
  // An integrating plant: an output disturbance is indistinguishable from the integrator.
  std::vector<dmpc::Subsystem<double>> subs(1);
  subs[0].A = Mat(2, 2);
  subs[0].A << 1.0, 0.1, 0.0, 0.9;
  subs[0].B = {Mat::Ones(2, 1)};
  subs[0].C = Mat(1, 2);
  subs[0].C << 1.0, 0.0;
  const auto integ = dmpc::make_model(subs, 1.0);
  Settings s;
  s.W = Mat::Identity(3, 3);
  s.V = Mat::Identity(1, 1);
  s.disturbance.kind = DisturbanceKind::Output;
  expect_field([&] { Estimator::make(integ, 0, s); }, "estimator.disturbance.kind");
  // ... while an input disturbance on it is fine.
  s.disturbance.kind = DisturbanceKind::Input;
  EXPECT_NO_THROW(Estimator::make(integ, 0, s));
  // The standalone check names its own field.
  expect_field(
      [&] {
        dmpc::make_disturbance_model<double>(subs[0].A, subs[0].B[0], subs[0].C, {},
                                             {DisturbanceKind::Output, Mat(), Mat()});
      },
      "disturbance.kind");

  const auto m = two_tanks(0.4);
  // n_d > n_y: two disturbances on one measured output.
  s.disturbance = {DisturbanceKind::Custom, Mat::Zero(2, 2), Mat::Identity(1, 2)};
  s.W = Mat::Identity(4, 4);
  expect_field([&] { Estimator::make(m, 0, s); }, "estimator.disturbance.Bd");
  // A disturbance that a state can imitate: [[A - I, Bd], [C, Cd]] [v ; 1] = 0.
  const Mat A = m.subsystem(0).A, C = m.subsystem(0).C;
  const Vec v = Vec::Ones(2);
  s.disturbance = {DisturbanceKind::Custom, -(A - Mat::Identity(2, 2)) * v, -C * v};
  s.W = Mat::Identity(3, 3);
  expect_field([&] { Estimator::make(m, 0, s); }, "estimator.disturbance.Bd");
  // The unstable mode of a plant seen only by the output left out.
  subs[0].A << 1.05, 0.0, 0.0, 0.5;
  subs[0].B = {Mat::Ones(2, 1)};
  subs[0].C = Mat::Identity(2, 2);
  const auto two_out = dmpc::make_model(subs, 1.0);
  Settings u;
  u.measured_outputs = {1};
  u.W = Mat::Identity(2, 2);
  u.V = Mat::Identity(1, 1);
  expect_field([&] { Estimator::make(two_out, 0, u); }, "estimator.measured_outputs");
  u.measured_outputs = {0};
  EXPECT_NO_THROW(Estimator::make(two_out, 0, u));
}

// -- the target calculation ------------------------------------------------------------------

TEST(Target, SolvesTheSteadyStateEquationsOrTheirLeastSquares) {
  // Square: one input per controlled output; the target is exact.
  const auto m = two_tanks(0.4);
  const Mat A = m.stacked_A(), B = m.stacked_B(), C = m.stacked_C();
  dmpc::DisturbanceModel<double> none{Mat::Zero(4, 0), Mat::Zero(2, 0)};
  auto calc = dmpc::TargetCalculator<double>::make(m, Mat(), none);
  Vec r(2);
  r << 0.2, -0.4;
  const auto t = calc.compute(r, Vec());
  EXPECT_TRUE(t.exact);
  EXPECT_LT((A * t.x + B * t.u - t.x).norm(), 1e-12);
  EXPECT_LT((C * t.x - r).norm(), 1e-12);
  // Two controlled outputs and one input: no exact target; the least-squares one satisfies
  // the normal equations M'(M s - rhs) = 0.
  const Mat B1 = B.col(0);
  auto under = dmpc::TargetCalculator<double>::make(A, B1, C, Mat(), none);
  EXPECT_FALSE(under.always_exact());
  const auto t1 = under.compute(r, Vec());
  EXPECT_FALSE(t1.exact);
  EXPECT_GT(t1.residual, 1e-3);
  Mat M = Mat::Zero(6, 5);
  M.topLeftCorner(4, 4) = Mat::Identity(4, 4) - A;
  M.topRightCorner(4, 1) = -B1;
  M.bottomLeftCorner(2, 4) = C;
  Vec sol(5), rhs = Vec::Zero(6);
  sol << t1.x, t1.u;
  rhs.tail(2) = r;
  EXPECT_LT((M.transpose() * (M * sol - rhs)).norm(), 1e-10);
  // H selects the controlled outputs: only y_1 controlled by u_0 is exact again.
  const Mat H = (Mat(1, 2) << 0.0, 1.0).finished();
  auto one = dmpc::TargetCalculator<double>::make(A, B1, C, H, none);
  EXPECT_TRUE(one.always_exact());
  const auto t2 = one.compute(Vec::Constant(1, 0.3), Vec());
  EXPECT_TRUE(t2.exact);
  EXPECT_NEAR((C * t2.x)(1), 0.3, 1e-12);
}

// -- bad input --------------------------------------------------------------------------------

// Issue 11, part 4: settings.cast<float>() converts W, V, Bd and Cd entry by entry (static_cast
// of each), copies the rest, and a float estimator built from the cast model and settings has
// the double one's gain within float accuracy.
TEST(Estimator, SettingsCastToFloat) {
  const auto m = three_subsystems();
  std::mt19937 gen(5);
  Settings s;
  s.measured_outputs = {0, 1};
  s.disturbance.kind = DisturbanceKind::Output;
  const Mat G = random_matrix(gen, 4, 4);
  s.W = G * G.transpose() + 0.1 * Mat::Identity(4, 4);
  s.V = Mat::Identity(2, 2) * 0.37;
  const auto f = s.cast<float>();
  EXPECT_EQ(f.measured_outputs, s.measured_outputs);
  EXPECT_EQ(f.disturbance.kind, DisturbanceKind::Output);
  for (Index c = 0; c < 4; ++c)
    for (Index r = 0; r < 4; ++r) EXPECT_EQ(f.W(r, c), static_cast<float>(s.W(r, c)));
  EXPECT_EQ(f.V(1, 1), static_cast<float>(0.37));
  EXPECT_EQ(f.cast<double>().W, f.W.cast<double>());
  const auto ed = Estimator::make(m, 1, s);
  const auto ef = dmpc::LocalEstimator<float>::make(m.cast<float>(), 1, f);
  EXPECT_LT((ef.gain().L.cast<double>() - ed.gain().L).cwiseAbs().maxCoeff(),
            1e-4 * (1 + ed.gain().L.cwiseAbs().maxCoeff()));
  // A custom disturbance model converts too.
  Settings c;
  c.disturbance.kind = DisturbanceKind::Custom;
  c.disturbance.Bd = random_matrix(gen, 2, 1);
  c.disturbance.Cd = Mat::Ones(2, 1) * 0.3;
  const auto cf = c.cast<float>();
  EXPECT_EQ(cf.disturbance.kind, DisturbanceKind::Custom);
  EXPECT_EQ(cf.disturbance.Bd(1, 0), static_cast<float>(c.disturbance.Bd(1, 0)));
  EXPECT_EQ(cf.disturbance.Cd(0, 0), static_cast<float>(0.3));
  EXPECT_EQ(cf.W.size(), 0);
  // Overflow and underflow, named as LocalEstimator::make names the fields.
  Settings bad = s;
  bad.W(1, 2) = 1e300;
  expect_field([&] { bad.cast<float>(); }, "estimator.W");
  expect_field([&] { bad.cast<float>("estimators[2]"); }, "estimators[2].W");
  bad = s;
  bad.V(0, 0) = 1e-60;
  expect_field([&] { bad.cast<float>(); }, "estimator.V");
  bad = c;
  bad.disturbance.Bd(0, 0) = -1e45;
  expect_field([&] { bad.cast<float>(); }, "estimator.disturbance.Bd");
  bad = c;
  bad.disturbance.Cd(1, 0) = 1e-50;
  expect_field([&] { bad.cast<float>(); }, "estimator.disturbance.Cd");
}

TEST(Estimator, BadInputNamesTheField) {
  const auto m = three_subsystems();
  auto good = [&] {
    Settings s;
    s.W = Mat::Identity(m.states(1), m.states(1));
    s.V = Mat::Identity(m.outputs(1), m.outputs(1));
    return s;
  };
  expect_field([&] { Estimator::make(m, 3, good()); }, "id");
  expect_field([&] { Estimator::make(m, -1, good()); }, "id");
  Settings s = good();
  s.measured_outputs = {2};
  expect_field([&] { Estimator::make(m, 1, s); }, "estimator.measured_outputs[0]");
  s.measured_outputs = {1, 0};
  expect_field([&] { Estimator::make(m, 1, s); }, "estimator.measured_outputs[1]");
  s = good();
  s.W = Mat::Identity(3, 3);
  expect_field([&] { Estimator::make(m, 1, s); }, "estimator.W");
  s = good();
  s.W(0, 0) = -2.0;
  expect_field([&] { Estimator::make(m, 1, s); }, "estimator.W");
  s = good();
  s.V(1, 1) = kNaN;
  expect_field([&] { Estimator::make(m, 1, s); }, "estimator.V");
  s = good();
  s.disturbance.kind = DisturbanceKind::Output;  // W must then cover [x ; d]
  expect_field([&] { Estimator::make(m, 1, s); }, "estimator.W");
  s = good();
  s.disturbance.Bd = Mat::Ones(2, 1);  // given without kind Custom
  expect_field([&] { Estimator::make(m, 1, s); }, "estimator.disturbance.Bd");
  s = good();
  s.disturbance = {DisturbanceKind::Custom, Mat::Ones(3, 1), Mat()};  // 3 rows, 2 states
  expect_field([&] { Estimator::make(m, 1, s); }, "estimator.disturbance.Bd");
  expect_field([&] { Estimator::make(m, 1, s, "config.estimators[1]"); },
               "config.estimators[1].disturbance.Bd");

  auto est = Estimator::make(m, 1, good());
  const Vec y = Vec::Ones(2), u = Vec::Ones(m.inputs(1)), nbr = Vec::Ones(est.neighbour_inputs());
  est.update(y, u, nbr);
  const Vec before = est.estimate();
  expect_field([&] { est.update(Vec::Ones(3), u, nbr); }, "y");
  expect_field([&] { est.update(y, Vec::Ones(5), nbr); }, "u");
  expect_field([&] { est.update(y, u, Vec::Ones(1)); }, "neighbour_inputs");
  expect_field([&] { est.update(y, u); }, "neighbour_inputs");  // it has neighbours
  Vec yn = y;
  yn(0) = kNaN;
  expect_field([&] { est.update(yn, u, nbr); }, "y");
  Vec nn = nbr;
  nn(0) = kNaN;
  expect_field([&] { est.update(y, u, nn); }, "neighbour_inputs");
  expect_field([&] { est.update_from_plant(y, Vec::Ones(2)); }, "u_plant");
  EXPECT_EQ(est.estimate(), before);  // a refused update changes nothing
  expect_field([&] { est.reset(Vec::Ones(5)); }, "x");
  expect_field([&] { est.reset(Vec::Ones(2), Vec::Ones(1)); }, "d");

  const auto tanks = two_tanks();
  dmpc::DisturbanceModel<double> none{Mat::Zero(4, 0), Mat::Zero(2, 0)};
  expect_field([&] { dmpc::TargetCalculator<double>::make(tanks, Mat::Ones(1, 3), none); },
               "target.H");
  expect_field(
      [&] {
        dmpc::TargetCalculator<double>::make(tanks, Mat(), {Mat::Zero(3, 1), Mat::Zero(2, 1)});
      },
      "target.Bd");
  auto calc = dmpc::TargetCalculator<double>::make(tanks, Mat(), none);
  expect_field([&] { calc.compute(Vec::Ones(3), Vec()); }, "r");
  expect_field([&] { calc.compute(Vec::Constant(2, kNaN), Vec()); }, "r");
  expect_field([&] { calc.compute(Vec::Ones(2), Vec::Ones(1)); }, "d");
  expect_field([&] { dmpc::stack_disturbance_models<double>(tanks, {none}); }, "disturbances");
}

// -- the neighbours' inputs from the messages (issue 14, part 1) -----------------------------

// A closed loop of DMPC or CP-DMPC on the linear plant: per sample the applied u(k) and every
// controller's message (its plan) of sample k.
struct MessageRun {
  std::vector<Vec> u;                                    // u(k), stacked
  std::vector<std::vector<dmpc::Message<double>>> sent;  // messages of sample k
};
MessageRun message_run(const dmpc::CoupledModel<double>& m, const dmpc::Tuning<double>& t,
                       dmpc::Scheme scheme, int K) {
  auto ctl = dmpc::make_controller(m, t, scheme);
  std::mt19937 gen(5);
  Vec x = random_vector(gen, m.total_states());
  const Mat A = m.stacked_A(), B = m.stacked_B();
  const Mat ref = Mat::Constant(m.total_outputs(), t.horizon.prediction, 0.4);
  Vec u(m.total_inputs());
  MessageRun r;
  for (int k = 0; k < K; ++k) {
    ctl->step(x, ref, u);
    r.u.push_back(u);
    r.sent.push_back(ctl->last_messages());
    x = A * x + B * u;
  }
  return r;
}

// Without loss the rebuilt inputs are the applied ones: u_j(k-1) from the first moves of the
// plans, for every subsystem, both schemes (to rounding: the same sums in the same order).
// With a fixed loss pattern each lost message leaves its prediction error for good: the test
// predicts the moves by hand (DMPC: the held plan's entry; CP-DMPC: beta^l d) and adds them up.
TEST(NeighbourInputs, AreTheAppliedInputsWithoutLossAndDriftByThePredictionErrorsUnderLoss) {
  const auto m = three_subsystems();
  auto t = dmpc::Tuning<double>::uniform(
      m, {.horizon = dmpc::Horizon::make(10, 3), .move_weight = 0.1, .beta = 0.7});
  t.beta = {0.7, 0.4, -0.5};
  const int K = 40;
  for (const auto scheme : {dmpc::Scheme::Distributed, dmpc::Scheme::PlanningSet}) {
    const MessageRun run = message_run(m, t, scheme, K);
    for (Index i = 0; i < 3; ++i) {
      for (const bool lossy : {false, true}) {
        auto tracker = dmpc::NeighbourInputs<double>::make(m, i, t, scheme);
        const auto& nb = tracker.neighbours();
        if (nb.empty()) continue;
        dmpc::Inbox<double> inbox(nb.size());
        for (size_t n = 0; n < nb.size(); ++n) inbox[n].sender = nb[n];
        auto lost = [&](int k, size_t n) { return lossy && (k * 7 + 3 * int(n)) % 5 < 2; };
        std::vector<Vec> by_hand(nb.size());
        std::vector<int> newest(nb.size(), -1);
        for (size_t n = 0; n < nb.size(); ++n) by_hand[n] = Vec::Zero(m.inputs(nb[n]));
        for (int k = 0; k < K; ++k) {
          for (size_t n = 0; n < nb.size(); ++n)  // what arrived of sample k-1
            if (k > 0 && !lost(k - 1, n)) inbox[n] = run.sent[k - 1][nb[n]];
          const Vec got = tracker.update(inbox);
          Index at = 0;
          for (size_t n = 0; n < nb.size(); ++n) {
            const Index j = nb[n], nu = m.inputs(j);
            if (k > 0 && !lost(k - 1, n)) newest[n] = k - 1;
            if (k > 0 && newest[n] >= 0) {  // the move of k-1 from the plan of sample newest
              const int l = k - 1 - newest[n];
              const Vec& plan = run.sent[newest[n]][j].payload;
              if (l < t.horizon.control)
                by_hand[n] += scheme == dmpc::Scheme::Distributed
                                  ? Vec(plan.segment(l * nu, nu))
                                  : Vec(std::pow(t.beta[j], double(l)) * plan);
            }
            const Vec applied = k > 0 ? Vec(run.u[k - 1].segment(m.input_offset(j), nu))
                                      : Vec::Zero(nu);
            EXPECT_LE((got.segment(at, nu) - by_hand[n]).cwiseAbs().maxCoeff(), 1e-13)
                << dmpc::to_string(scheme) << " i " << i << " k " << k;
            if (!lossy) {
              EXPECT_LE((got.segment(at, nu) - applied).cwiseAbs().maxCoeff(), 1e-12)
                  << dmpc::to_string(scheme) << " i " << i << " k " << k;
            }
            at += nu;
          }
        }
        if (lossy) {  // the drift is there: a lost move was mispredicted
          const Index j = nb[0];
          EXPECT_GT((tracker.inputs().head(m.inputs(j)) -
                     run.u[K - 1].segment(m.input_offset(j), m.inputs(j)))
                        .cwiseAbs()
                        .maxCoeff(),
                    1e-6)
              << dmpc::to_string(scheme) << " i " << i;
        }
      }
    }
  }
}

// A local filter fed the rebuilt inputs is, without loss, the filter fed the applied ones.
TEST(NeighbourInputs, FeedALocalFilterAsTheAppliedInputsDo) {
  const auto m = three_subsystems();
  const auto t = dmpc::Tuning<double>::uniform(
      m, {.horizon = dmpc::Horizon::make(10, 3), .move_weight = 0.1, .beta = 0.7});
  const int K = 30;
  const MessageRun run = message_run(m, t, dmpc::Scheme::PlanningSet, K);
  const Index i = 1;
  Settings s;
  s.W = 0.1 * Mat::Identity(m.states(i), m.states(i));
  s.V = Mat::Identity(m.outputs(i), m.outputs(i));
  auto a = Estimator::make(m, i, s), b = Estimator::make(m, i, s);
  auto tracker = dmpc::NeighbourInputs<double>::make(m, i, t, dmpc::Scheme::PlanningSet);
  ASSERT_EQ(tracker.neighbours(), a.neighbours());
  dmpc::Inbox<double> inbox(tracker.neighbours().size());
  std::mt19937 gen(8);
  for (int k = 0; k < K; ++k) {
    for (size_t n = 0; n < inbox.size(); ++n)
      inbox[n] = k > 0 ? run.sent[k - 1][tracker.neighbours()[n]] : dmpc::Message<double>{};
    const Vec u_prev = k > 0 ? run.u[k - 1] : Vec::Zero(m.total_inputs());
    const Vec y = random_vector(gen, m.outputs(i));
    a.update_from_plant(y, u_prev);
    b.update(y, u_prev.segment(m.input_offset(i), m.inputs(i)), tracker.update(inbox));
    EXPECT_LE((a.estimate() - b.estimate()).cwiseAbs().maxCoeff(), 1e-12) << k;
  }
}

TEST(NeighbourInputs, BadInputNamesTheField) {
  const auto m = three_subsystems();
  auto t = dmpc::Tuning<double>::uniform(m, {.horizon = dmpc::Horizon::make(6, 2)});
  expect_field([&] { dmpc::NeighbourInputs<double>::make(m, 3, t, dmpc::Scheme::Distributed); },
               "id");
  expect_field([&] { dmpc::NeighbourInputs<double>::make(m, 0, t, dmpc::Scheme::Centralized); },
               "scheme");
  t.beta[1] = kNaN;
  const Index i = m.graph().out(1).front();
  expect_field([&] { dmpc::NeighbourInputs<double>::make(m, i, t, dmpc::Scheme::PlanningSet); },
               "beta[1]");
  auto tracker = dmpc::NeighbourInputs<double>::make(m, i, t, dmpc::Scheme::Distributed);
  expect_field([&] { tracker.reset(Vec::Zero(tracker.size() + 1), 0); }, "inputs");
  expect_field([&] { tracker.reset(Vec::Zero(tracker.size()), -1); }, "k");
  dmpc::Inbox<double> inbox(tracker.neighbours().size());
  for (size_t n = 0; n < inbox.size(); ++n) inbox[n].sender = tracker.neighbours()[n];
  expect_field([&] { tracker.update(dmpc::Inbox<double>(inbox.size() + 1)); }, "inbox");
  tracker.update(inbox);  // sample 0: nothing yet
  inbox[0].sample = 0;
  inbox[0].payload = Vec::Ones(3);  // the plan has Nu * n_uj numbers
  expect_field([&] { tracker.update(inbox); }, "inbox[0].payload");
  inbox[0].payload = Vec::Constant(2 * m.inputs(tracker.neighbours()[0]), kNaN);
  expect_field([&] { tracker.update(inbox); }, "inbox[0].payload");
  inbox[0].payload.setZero();
  inbox[0].sender = 99;
  expect_field([&] { tracker.update(inbox); }, "inbox[0].sender");
  EXPECT_EQ(tracker.sample(), 1);  // the failed updates changed nothing
}

// -- the neighbours' states from the messages (issue 11) --------------------------------------

// A closed loop of a room chain in one process: the plant, one LocalEstimator and one
// LocalController per room, every controller stepped on its estimate with the inbox of what
// arrived of sample k-1 (`lost(k, i, n)`: the message of sample k to receiver i's slot n is not
// delivered). `rebuilt`: each estimator takes its neighbours' states and inputs from a
// NeighbourInputs fed the same inbox; else they are fed directly (the applied inputs and the
// other estimators' previous posteriors). Records what the oracles need.
struct ChainRun {
  std::vector<Vec> xhat;                                 // x^(k|k), stacked
  std::vector<std::vector<dmpc::Message<double>>> sent;  // sent[k][j]: j's message of sample k
  std::vector<std::vector<Vec>> states;                  // states[k][i]: tracker i's x_j(k-1)
  std::vector<std::vector<Vec>> inputs;                  // inputs[k][i]: tracker i's u_j(k-1)
  std::vector<Vec> u;                                    // u(k), stacked
  std::vector<std::vector<dmpc::Inbox<double>>> inbox;   // inbox[k][i] at sample k
};
using LossPattern = std::function<bool(int, Index, size_t)>;
// The estimators' prior, the controllers' x_prev and the trackers' reset states (stacked).
Vec chain_prior(Index n) {
  Vec v(n);
  for (Index k = 0; k < n; ++k) v(k) = 0.2 + 0.05 * double(k);
  return v;
}
ChainRun chain_run(const dmpc::CoupledModel<double>& m, const dmpc::Tuning<double>& t,
                   dmpc::Scheme scheme, int K, bool rebuilt, const LossPattern& lost) {
  const Index N = m.subsystems();
  const Mat A = m.stacked_A(), B = m.stacked_B(), C = m.stacked_C();
  std::vector<Estimator> est;
  std::vector<dmpc::LocalController<double>> ctl;
  std::vector<dmpc::NeighbourInputs<double>> trk;
  std::vector<dmpc::Inbox<double>> inbox;
  Vec x(m.total_states());
  for (Index k = 0; k < x.size(); ++k) x(k) = 0.6 * std::sin(1.3 * double(k) + 0.4);
  const Vec prior_all = chain_prior(m.total_states());
  for (Index i = 0; i < N; ++i) {
    Settings s;
    s.W = 0.1 * Mat::Identity(m.states(i), m.states(i));
    s.V = 0.01 * Mat::Identity(m.outputs(i), m.outputs(i));
    est.push_back(Estimator::make(m, i, s));
    const Vec prior = prior_all.segment(m.state_offset(i), m.states(i));
    est.back().reset(prior);
    ctl.push_back(dmpc::LocalController<double>::make(m, i, t, scheme));
    ctl.back().reset(prior, Vec::Zero(m.inputs(i)));  // dx(0) = x^(0|0) - prior
    inbox.push_back(ctl.back().make_inbox());
    trk.push_back(dmpc::NeighbourInputs<double>::make(m, i, t, scheme));
    Vec xs(trk.back().state_size());
    Index at = 0;
    for (Index j : trk.back().state_neighbours()) {
      xs.segment(at, m.states(j)) = prior_all.segment(m.state_offset(j), m.states(j));
      at += m.states(j);
    }
    trk.back().reset(Vec::Zero(trk.back().size()), xs, 0);
  }
  ChainRun r;
  Vec u_prev = Vec::Zero(m.total_inputs()), xhat_prev = prior_all, u(m.total_inputs());
  Vec xhat(m.total_states());
  const Vec none(0);
  for (int k = 0; k < K; ++k) {
    const Vec y = C * x;
    r.states.emplace_back();
    r.inputs.emplace_back();
    r.inbox.emplace_back();
    for (Index i = 0; i < N; ++i) {
      const auto& nb = ctl[size_t(i)].neighbours();
      for (size_t n = 0; n < nb.size(); ++n)
        if (k > 0 && !lost(k - 1, i, n)) inbox[size_t(i)][n] = r.sent[size_t(k - 1)][size_t(nb[n])];
      const Vec yi = y.segment(m.output_offset(i), m.outputs(i));
      auto& e = est[size_t(i)];
      if (rebuilt) {
        auto& tr = trk[size_t(i)];
        tr.update(inbox[size_t(i)]);
        e.update(yi, u_prev.segment(m.input_offset(i), m.inputs(i)), tr.inputs(), tr.states(),
                 none);
        r.states.back().push_back(tr.states());
        r.inputs.back().push_back(tr.inputs());
      } else {
        e.update_from_plant(yi, u_prev, none, xhat_prev);
      }
      xhat.segment(m.state_offset(i), m.states(i)) = e.state();
    }
    r.inbox.back() = inbox;
    r.sent.emplace_back();
    for (Index i = 0; i < N; ++i) {
      const Mat ref = Mat::Constant(m.outputs(i), t.horizon.prediction, 1.0 + 0.2 * double(i));
      const auto& st = ctl[size_t(i)].step(xhat.segment(m.state_offset(i), m.states(i)), ref,
                                           inbox[size_t(i)]);
      u.segment(m.input_offset(i), m.inputs(i)) = st.u;
      r.sent.back().push_back(st.message);
    }
    r.xhat.push_back(xhat);
    r.u.push_back(u);
    x = A * x + B * u;
    xhat_prev = xhat;
    u_prev = u;
  }
  return r;
}

// The stacked blocks of `v` (plant state order) of the subsystems in `which`.
Vec blocks_of(const dmpc::CoupledModel<double>& m, const Vec& v, const std::vector<Index>& which) {
  Index n = 0;
  for (Index j : which) n += m.states(j);
  Vec out(n);
  Index at = 0;
  for (Index j : which) {
    out.segment(at, m.states(j)) = v.segment(m.state_offset(j), m.states(j));
    at += m.states(j);
  }
  return out;
}

// StatePlusPlan without loss: the neighbour states rebuilt from the messages are the other
// estimators' previous posteriors, and the estimates those of the loop fed directly.
TEST(NeighbourStates, StatePlusPlanGivesTheNeighboursPreviousEstimatesExactly) {
  const auto m = room_chain(4);
  const auto t = room_chain_tuning(m, dmpc::StateMessage::StatePlusPlan);
  const int K = 40;
  const LossPattern none = [](int, Index, size_t) { return false; };
  for (const auto scheme : {dmpc::Scheme::Distributed, dmpc::Scheme::PlanningSet}) {
    const ChainRun a = chain_run(m, t, scheme, K, true, none);
    const ChainRun b = chain_run(m, t, scheme, K, false, none);
    double worst = 0, worst_u = 0, moved = 0;
    for (int k = 0; k < K; ++k) {
      for (Index i = 0; i < m.subsystems(); ++i) {
        const auto tr = dmpc::NeighbourInputs<double>::make(m, i, t, scheme);
        const Vec prev = k > 0 ? a.xhat[size_t(k - 1)] : chain_prior(m.total_states());
        const Vec want = blocks_of(m, prev, tr.state_neighbours());
        worst = std::max(worst, (a.states[size_t(k)][size_t(i)] - want).cwiseAbs().maxCoeff());
        // The ZOH chain has input blocks B_ij too: the rebuilt inputs are the applied ones.
        Vec applied = Vec::Zero(tr.size());
        Index at = 0;
        for (Index j : tr.input_neighbours()) {
          if (k > 0)
            applied.segment(at, m.inputs(j)) = a.u[size_t(k - 1)].segment(m.input_offset(j),
                                                                          m.inputs(j));
          at += m.inputs(j);
        }
        worst_u = std::max(worst_u,
                           (a.inputs[size_t(k)][size_t(i)] - applied).cwiseAbs().maxCoeff());
      }
      EXPECT_LE((a.xhat[size_t(k)] - b.xhat[size_t(k)]).cwiseAbs().maxCoeff(), 1e-12)
          << dmpc::to_string(scheme) << " k " << k;
      if (k > 0) moved = std::max(moved, (a.xhat[size_t(k)] - a.xhat[0]).cwiseAbs().maxCoeff());
    }
    EXPECT_LE(worst, 1e-12) << dmpc::to_string(scheme);
    EXPECT_LE(worst_u, 1e-12) << dmpc::to_string(scheme);
    EXPECT_GT(moved, 0.1) << dmpc::to_string(scheme);  // the states did move
  }
}

// The StatePlusPlan roll-out, by hand: from the newest message s received before k,
// dx_j(s) is its state part, dx_j(t+1) = A_jj dx_j(t) + B_jj du_j(t|s) up to t + 1 = k-1
// (du: DMPC plan entry t - s, CP-DMPC beta^(t-s) d, zero from Nu on), and x_j(k-1) adds it up.
TEST(NeighbourStates, UnderLossFollowTheRollOutOfTheHeldMessage) {
  const auto m = room_chain(4);
  const auto t = room_chain_tuning(m, dmpc::StateMessage::StatePlusPlan);
  const int K = 40;
  const Index Nu = t.horizon.control;
  const LossPattern lost = [](int k, Index i, size_t n) {
    return (k * 5 + 3 * int(i) + int(n)) % 7 < 3;
  };
  for (const auto scheme : {dmpc::Scheme::Distributed, dmpc::Scheme::PlanningSet}) {
    const ChainRun a = chain_run(m, t, scheme, K, true, lost);
    double worst = 0, off = 0;
    for (Index i = 0; i < m.subsystems(); ++i) {
      const auto tr = dmpc::NeighbourInputs<double>::make(m, i, t, scheme);
      const auto& nb = tr.neighbours();
      ASSERT_EQ(nb, tr.state_neighbours());  // every peer of the chain is a state neighbour
      for (size_t n = 0; n < nb.size(); ++n) {
        const Index j = nb[n], nx = m.states(j), nu = m.inputs(j);
        const Index plan = scheme == dmpc::Scheme::Distributed ? Nu * nu : nu;
        const Mat& Ajj = m.subsystem(j).A;
        const Mat& Bjj = m.own_input(j);
        Vec x_hand = chain_prior(m.total_states()).segment(m.state_offset(j), nx);
        int newest = -1;
        for (int k = 0; k < K; ++k) {
          if (k > 0 && !lost(k - 1, i, n)) newest = k - 1;
          if (k > 0 && newest >= 0) {
            const Vec& msg = a.sent[size_t(newest)][size_t(j)].payload;
            Vec dx = msg.segment(plan, nx);
            for (int tt = newest; tt < k - 1; ++tt) {
              const int l = tt - newest;
              Vec du = Vec::Zero(nu);
              if (l < Nu)
                du = scheme == dmpc::Scheme::Distributed
                         ? Vec(msg.segment(l * nu, nu))
                         : Vec(std::pow(t.beta[size_t(j)], double(l)) * msg.head(nu));
              dx = Ajj * dx + Bjj * du;
            }
            x_hand += dx;
          }
          const Vec got = a.states[size_t(k)][size_t(i)].segment(Index(n) * nx, nx);
          worst = std::max(worst, (got - x_hand).cwiseAbs().maxCoeff());
          if (k > 0) {
            off = std::max(
                off,
                (got - a.xhat[size_t(k - 1)].segment(m.state_offset(j), nx)).cwiseAbs().maxCoeff());
          }
        }
      }
    }
    EXPECT_LE(worst, 1e-12) << dmpc::to_string(scheme);
    EXPECT_GT(off, 1e-6) << dmpc::to_string(scheme);  // a lost message left its error
    double range = 0, last = 0;
    for (const Vec& v : a.xhat) range = std::max(range, v.cwiseAbs().maxCoeff());
    for (Index i = 0; i < m.subsystems(); ++i) {
      const auto tr = dmpc::NeighbourInputs<double>::make(m, i, t, scheme);
      last = std::max(last, (a.states[size_t(K - 1)][size_t(i)] -
                             blocks_of(m, a.xhat[size_t(K - 2)], tr.state_neighbours()))
                                .cwiseAbs()
                                .maxCoeff());
    }
    std::printf(
        "[ loss     ] %s: rebuilt neighbour state off by up to %.3g (%.3g at the end), "
        "estimates up to %.3g\n",
        dmpc::to_string(scheme), off, last, range);
  }
}

// Trajectory without loss: dx_j(k-1) is entry 0 of the trajectory of the message of k-2
// (dx_j(k-1|k-2), the sender's prediction), 0 at k = 1 (nothing of a sample <= -1).
TEST(NeighbourStates, TrajectoryTakesThePredictedStepOfTheMessageOfKMinus2) {
  const auto m = room_chain(3);
  const auto t = room_chain_tuning(m, dmpc::StateMessage::Trajectory);
  const int K = 30;
  const Index Nu = t.horizon.control;
  const LossPattern none = [](int, Index, size_t) { return false; };
  for (const auto scheme : {dmpc::Scheme::Distributed, dmpc::Scheme::PlanningSet}) {
    const ChainRun a = chain_run(m, t, scheme, K, true, none);
    double worst = 0, off = 0;
    for (Index i = 0; i < m.subsystems(); ++i) {
      const auto tr = dmpc::NeighbourInputs<double>::make(m, i, t, scheme);
      for (size_t n = 0; n < tr.state_neighbours().size(); ++n) {
        const Index j = tr.state_neighbours()[n], nx = m.states(j);
        const Index plan = scheme == dmpc::Scheme::Distributed ? Nu * m.inputs(j) : m.inputs(j);
        ASSERT_EQ(tr.message_size(Index(n)), plan + t.horizon.prediction * nx);
        for (int k = 1; k < K; ++k) {
          const Vec step = a.states[size_t(k)][size_t(i)].segment(Index(n) * nx, nx) -
                           a.states[size_t(k - 1)][size_t(i)].segment(Index(n) * nx, nx);
          const Vec want = k >= 2 ? Vec(a.sent[size_t(k - 2)][size_t(j)].payload.segment(plan, nx))
                                  : Vec(Vec::Zero(nx));
          worst = std::max(worst, (step - want).cwiseAbs().maxCoeff());
          off = std::max(off, (a.states[size_t(k)][size_t(i)].segment(Index(n) * nx, nx) -
                               a.xhat[size_t(k - 1)].segment(m.state_offset(j), nx))
                                  .cwiseAbs()
                                  .maxCoeff());
        }
      }
    }
    EXPECT_LE(worst, 1e-12) << dmpc::to_string(scheme);
    double range = 0;
    for (const Vec& v : a.xhat) range = std::max(range, v.cwiseAbs().maxCoeff());
    std::printf(
        "[ traj     ] %s: predicted neighbour state off by up to %.3g, estimates up to "
        "%.3g\n",
        dmpc::to_string(scheme), off, range);
  }
}

// Trajectory under loss, by hand: dx_j(k-1) is entry k-2-o of the trajectory of the newest
// message o <= k-2 that arrived (zero beyond Np, and before any).
TEST(NeighbourStates, TrajectoryUnderLossTakesTheNewestMessageOfKMinus2OrOlder) {
  const auto m = room_chain(3);
  const auto t = room_chain_tuning(m, dmpc::StateMessage::Trajectory);
  const int K = 40;
  const Index Nu = t.horizon.control, Np = t.horizon.prediction;
  const LossPattern lost = [](int k, Index i, size_t n) {
    return (k > 10 && k < 26) || (k * 5 + 3 * int(i) + int(n)) % 7 < 3;  // also a long gap
  };
  for (const auto scheme : {dmpc::Scheme::Distributed, dmpc::Scheme::PlanningSet}) {
    const ChainRun a = chain_run(m, t, scheme, K, true, lost);
    double worst = 0;
    for (Index i = 0; i < m.subsystems(); ++i) {
      const auto tr = dmpc::NeighbourInputs<double>::make(m, i, t, scheme);
      for (size_t n = 0; n < tr.neighbours().size(); ++n) {
        const Index j = tr.neighbours()[n], nx = m.states(j);
        const Index plan = scheme == dmpc::Scheme::Distributed ? Nu * m.inputs(j) : m.inputs(j);
        Vec x_hand = chain_prior(m.total_states()).segment(m.state_offset(j), nx);
        for (int k = 0; k < K; ++k) {
          int o = -1;
          for (int q = 0; q <= k - 2; ++q)
            if (!lost(q, i, n)) o = q;
          if (k > 0 && o >= 0 && k - 2 - o < Np)
            x_hand += a.sent[size_t(o)][size_t(j)].payload.segment(plan + (k - 2 - o) * nx, nx);
          const Vec got = a.states[size_t(k)][size_t(i)].segment(Index(n) * nx, nx);
          worst = std::max(worst, (got - x_hand).cwiseAbs().maxCoeff());
        }
      }
    }
    EXPECT_LE(worst, 1e-12) << dmpc::to_string(scheme);
  }
}

// The slots, sizes and orders are the controller's and the estimator's; an input-coupled
// model keeps its input neighbours as the slots and has no states.
TEST(NeighbourStates, SlotsAndSizesAreTheControllersAndTheEstimatorsOrders) {
  for (const auto msg : {dmpc::StateMessage::StatePlusPlan, dmpc::StateMessage::Trajectory}) {
    const auto m = room_chain(4);
    const auto t = room_chain_tuning(m, msg);
    for (const auto scheme : {dmpc::Scheme::Distributed, dmpc::Scheme::PlanningSet}) {
      for (Index i = 0; i < m.subsystems(); ++i) {
        const auto tr = dmpc::NeighbourInputs<double>::make(m, i, t, scheme);
        const auto ctl = dmpc::LocalController<double>::make(m, i, t, scheme);
        Settings s;
        s.W = 0.1 * Mat::Identity(2, 2);
        s.V = Mat::Identity(1, 1);
        const auto e = Estimator::make(m, i, s);
        EXPECT_EQ(tr.neighbours(), ctl.neighbours());
        EXPECT_EQ(tr.input_neighbours(), e.neighbours());
        EXPECT_EQ(tr.state_neighbours(), e.state_neighbours());
        EXPECT_EQ(tr.state_size(), e.neighbour_states());
        const auto box = ctl.make_inbox();
        for (size_t n = 0; n < box.size(); ++n) {
          EXPECT_EQ(tr.message_size(Index(n)), box[n].payload.size());
        }
      }
    }
  }
  {  // x_1 acts on 0, u_1 on 2: 1 sends its state part (for 0) to 2 as well; 2 has no states
    std::vector<dmpc::Subsystem<double>> subs(3);
    for (Index i = 0; i < 3; ++i) {
      subs[size_t(i)].A = Mat::Identity(2, 2) * 0.8;
      subs[size_t(i)].C = (Mat(1, 2) << 1, 0).finished();
      subs[size_t(i)].couplings.push_back({i, (Mat(2, 1) << 1, 0.5).finished()});
    }
    subs[0].state_couplings.push_back({1, (Mat(2, 2) << 0, 0, 0.1, 0).finished()});
    subs[2].couplings.push_back({1, (Mat(2, 1) << 0.2, 0).finished()});
    const auto mm = dmpc::make_model(std::move(subs), 1.0);
    for (const auto msg : {dmpc::StateMessage::StatePlusPlan, dmpc::StateMessage::Trajectory}) {
      auto tt = dmpc::Tuning<double>::uniform(mm, {.horizon = dmpc::Horizon::make(5, 2)});
      tt.state_message = msg;
      for (Index i = 0; i < 3; ++i) {
        const auto tr = dmpc::NeighbourInputs<double>::make(mm, i, tt, dmpc::Scheme::Distributed);
        const auto ctl = dmpc::LocalController<double>::make(mm, i, tt, dmpc::Scheme::Distributed);
        EXPECT_EQ(tr.neighbours(), ctl.neighbours());
        const auto box = ctl.make_inbox();
        for (size_t n = 0; n < box.size(); ++n) {
          EXPECT_EQ(tr.message_size(Index(n)), box[n].payload.size());
        }
      }
      const auto t0 = dmpc::NeighbourInputs<double>::make(mm, 0, tt, dmpc::Scheme::Distributed);
      const auto t2 = dmpc::NeighbourInputs<double>::make(mm, 2, tt, dmpc::Scheme::Distributed);
      EXPECT_TRUE(t0.input_neighbours().empty());
      EXPECT_EQ(t0.state_neighbours(), std::vector<Index>{1});
      EXPECT_EQ(t2.input_neighbours(), std::vector<Index>{1});
      EXPECT_TRUE(t2.state_neighbours().empty());
      EXPECT_EQ(t2.message_size(0), 2 + (msg == dmpc::StateMessage::Trajectory ? 5 * 2 : 2));
    }
  }
  const auto m = three_subsystems();
  const auto t = dmpc::Tuning<double>::uniform(m, {.horizon = dmpc::Horizon::make(6, 2)});
  for (Index i = 0; i < 3; ++i) {
    const auto tr = dmpc::NeighbourInputs<double>::make(m, i, t, dmpc::Scheme::Distributed);
    const auto ctl = dmpc::LocalController<double>::make(m, i, t, dmpc::Scheme::Distributed);
    EXPECT_EQ(tr.neighbours(), tr.input_neighbours());
    EXPECT_TRUE(tr.state_neighbours().empty());
    EXPECT_EQ(tr.state_size(), 0);
    const auto box = ctl.make_inbox();
    ASSERT_EQ(box.size(), tr.neighbours().size());
    for (size_t n = 0; n < box.size(); ++n) {
      EXPECT_EQ(tr.message_size(Index(n)), box[n].payload.size());
    }
  }
}

TEST(NeighbourStates, BadInputNamesTheFieldAndChangesNothing) {
  const auto m = room_chain(3);
  const auto t = room_chain_tuning(m, dmpc::StateMessage::StatePlusPlan);
  auto tr = dmpc::NeighbourInputs<double>::make(m, 1, t, dmpc::Scheme::Distributed);
  ASSERT_EQ(tr.neighbours(), (std::vector<Index>{0, 2}));
  ASSERT_EQ(tr.size(), 2);  // the ZOH chain's B_10, B_12
  const Vec u0 = Vec::Zero(2);
  expect_field([&] { tr.reset(u0, 0); }, "states");  // the input-only reset
  expect_field([&] { tr.reset(u0, Vec::Zero(3), 0); }, "states");
  expect_field([&] { tr.reset(u0, Vec::Constant(4, kNaN), 0); }, "states");
  expect_field([&] { tr.reset(Vec::Zero(1), Vec::Ones(4), 0); }, "inputs");
  tr.reset(u0, Vec::Ones(4), 0);
  const auto ctl = dmpc::LocalController<double>::make(m, 1, t, dmpc::Scheme::Distributed);
  auto inbox = ctl.make_inbox();
  expect_field([&] { tr.update(dmpc::Inbox<double>(3)); }, "inbox");
  tr.update(inbox);  // sample 0: the reset values
  EXPECT_EQ(tr.states(), Vec::Ones(4));
  for (auto& msg : inbox) {
    msg.sample = 0;
    msg.payload.setConstant(0.5);
  }
  auto bad = inbox;
  bad[0].sender = 2;
  expect_field([&] { tr.update(bad); }, "inbox[0].sender");
  bad = inbox;
  bad[1].payload = Vec::Zero(3 * 1);  // the plan without its state part
  expect_field([&] { tr.update(bad); }, "inbox[1].payload");
  bad = inbox;
  bad[1].payload(bad[1].payload.size() - 1) = kNaN;  // in the state part
  expect_field([&] { tr.update(bad); }, "inbox[1].payload");
  EXPECT_EQ(tr.sample(), 1);  // the failed updates changed nothing
  EXPECT_EQ(tr.states(), Vec::Ones(4));
  tr.update(inbox);  // dx_j(0) = 0.5: x_j(0) = 1.5
  EXPECT_EQ(tr.states(), Vec::Constant(4, 1.5));
}

TEST(NeighbourStates, UpdateAllocatesNothing) {
  if (!DMPC_COUNT_ALLOCATIONS) GTEST_SKIP() << "allocations are not counted under AddressSanitizer";
  const auto m = room_chain(3);
  const LossPattern lost = [](int k, Index i, size_t n) {
    return (k * 5 + 3 * int(i) + int(n)) % 7 < 3;
  };
  for (const auto msg : {dmpc::StateMessage::StatePlusPlan, dmpc::StateMessage::Trajectory}) {
    const auto t = room_chain_tuning(m, msg);
    for (const auto scheme : {dmpc::Scheme::Distributed, dmpc::Scheme::PlanningSet}) {
      const int K = 20;
      const ChainRun a = chain_run(m, t, scheme, K, true, lost);
      auto tr = dmpc::NeighbourInputs<double>::make(m, 1, t, scheme);
      tr.reset(Vec::Zero(tr.size()), Vec::Zero(tr.state_size()), 0);
      double sum = 0;
      AllocationWindow w;
      for (int k = 0; k < K; ++k) {
        tr.update(a.inbox[size_t(k)][1]);
        sum += tr.states()(0);
      }
      EXPECT_EQ(w.stop(), 0);
      EXPECT_TRUE(std::isfinite(sum));
    }
  }
}

}  // namespace
