// Pairing analysis (issue 15, part 1): the RGA and the Niederlinski index against their
// analytic values, the frequency response against a simulation of the model driven by a
// sinusoid, the bad inputs named, and (with the plant module) the quadruple tank's analytic
// steady-state RGA, lambda = gamma_1 gamma_2 / (gamma_1 + gamma_2 - 1) (Johansson 2000).
// The certified tuning search (issue 15, part 2): what it returns is checked by rolling the
// actual controllers' closed loop out with step(), not by the certificate code.
#include <dmpc/analysis/pairing.hpp>
#include <dmpc/analysis/tuning_search.hpp>

#include <Eigen/LU>
#include <gtest/gtest.h>

#include <cmath>
#include <complex>
#include <cstdlib>
#include <vector>

#include "support/expect_field.hpp"
#include "support/matrix_literal.hpp"

#ifdef DMPC_TEST_HAVE_FOUR_TANK
#include <dmpc/plants/four_tank.hpp>
#endif

namespace {

using dmpc::Index;
using Mat = dmpc::Matrix<double>;
using Vec = dmpc::Vector<double>;
using CMat = dmpc::ComplexMatrix<double>;
using dmpc_test::expect_field;

using dmpc_test::mat;

// Two scalar subsystems x_i(k+1) = a_i x_i + b_i0 u_0 + b_i1 u_1, y_i = x_i: G(1) entries are
// b_ij / (1 - a_i), known by hand.
dmpc::CoupledModel<double> two_scalar(double a0, double a1, const Mat& b) {
  std::vector<dmpc::Subsystem<double>> s(2);
  s[0].A = mat(1, 1, {a0});
  s[0].B = {mat(1, 1, {b(0, 0)}), mat(1, 1, {b(0, 1)})};
  s[0].C = mat(1, 1, {1.0});
  s[1].A = mat(1, 1, {a1});
  s[1].B = {mat(1, 1, {b(1, 0)}), mat(1, 1, {b(1, 1)})};
  s[1].C = mat(1, 1, {1.0});
  return dmpc::make_model(std::move(s), 1.0);
}

// The 3x3 determinant by the rule of Sarrus (independent of the LU the library uses).
double det3(const Mat& g) {
  return g(0, 0) * g(1, 1) * g(2, 2) + g(0, 1) * g(1, 2) * g(2, 0) + g(0, 2) * g(1, 0) * g(2, 1) -
         g(0, 2) * g(1, 1) * g(2, 0) - g(0, 0) * g(1, 2) * g(2, 1) - g(0, 1) * g(1, 0) * g(2, 2);
}

TEST(Pairing, RgaOfTwoByTwoIsTheAnalyticValue) {
  const Mat G = mat(2, 2, {2.0, 1.5, 1.0, 3.0});
  const double l11 = 1.0 / (1.0 - G(0, 1) * G(1, 0) / (G(0, 0) * G(1, 1)));  // = 1.3333...
  const Mat L = dmpc::relative_gain_array(G);
  EXPECT_NEAR(L(0, 0), l11, 1e-14);
  EXPECT_NEAR(L(1, 1), l11, 1e-14);
  EXPECT_NEAR(L(0, 1), 1.0 - l11, 1e-14);
  EXPECT_NEAR(L(1, 0), 1.0 - l11, 1e-14);
  EXPECT_NEAR(l11, 4.0 / 3.0, 1e-14);  // 6 / (6 - 1.5)
  // A negative relative gain: strong interaction against the diagonal.
  const Mat H = mat(2, 2, {1.0, 2.0, 3.0, 1.0});
  EXPECT_NEAR(dmpc::relative_gain_array(H)(0, 0), 1.0 / (1.0 - 6.0), 1e-14);
}

TEST(Pairing, RgaRowsAndColumnsSumToOne) {
  std::srand(7);
  const Mat G = Mat::Random(3, 3) + 0.5 * Mat::Identity(3, 3);
  const Mat L = dmpc::relative_gain_array(G);
  for (Index i = 0; i < 3; ++i) {
    EXPECT_NEAR(L.row(i).sum(), 1.0, 1e-12);
    EXPECT_NEAR(L.col(i).sum(), 1.0, 1e-12);
  }
  // The RGA is unchanged by scaling inputs and outputs (Bristol): D1 G D2 has the same RGA.
  const Mat D1 = Vec::LinSpaced(3, 0.5, 4.0).asDiagonal();
  const Mat D2 = Vec::LinSpaced(3, 3.0, 0.2).asDiagonal();
  EXPECT_LT((dmpc::relative_gain_array(Mat(D1 * G * D2)) - L).cwiseAbs().maxCoeff(), 1e-12);
  // Complex: the same sums hold entrywise in C.
  CMat Gc(3, 3);
  const Mat Im = Mat::Random(3, 3);
  for (Index i = 0; i < 3; ++i)
    for (Index j = 0; j < 3; ++j) Gc(i, j) = {G(i, j), Im(i, j)};
  const CMat Lc = dmpc::relative_gain_array(Gc);
  for (Index i = 0; i < 3; ++i) {
    EXPECT_LT(std::abs(Lc.row(i).sum() - std::complex<double>(1)), 1e-12);
    EXPECT_LT(std::abs(Lc.col(i).sum() - std::complex<double>(1)), 1e-12);
  }
  // An entry by its definition, with the cofactor: lambda_00 = g00 * M00 / det G.
  const double m00 = G(1, 1) * G(2, 2) - G(1, 2) * G(2, 1);
  EXPECT_NEAR(L(0, 0), G(0, 0) * m00 / det3(G), 1e-12);
}

TEST(Pairing, NiederlinskiIndexIsTheAnalyticValue) {
  const Mat G = mat(2, 2, {2.0, 1.5, 1.0, 3.0});
  const std::vector<Index> off{0, 1, 2};
  // Diagonal pairing: det G / (g11 g22) = 1 - g12 g21 / (g11 g22) = 1 / lambda_11.
  EXPECT_NEAR(dmpc::niederlinski_index(G, off, off, {0, 1}), 1.0 - 1.5 / 6.0, 1e-14);
  // Off-diagonal pairing: the reordered G is [g12 g11; g22 g21]: det = g12 g21 - g11 g22.
  EXPECT_NEAR(dmpc::niederlinski_index(G, off, off, {1, 0}), (1.5 - 6.0) / 1.5, 1e-14);
  // 3x3, scalar blocks: det G / (g11 g22 g33) by Sarrus.
  const Mat G3 = mat(3, 3, {2.0, 0.5, -0.3, 0.4, 1.5, 0.8, -1.0, 0.6, 1.2});
  const std::vector<Index> off3{0, 1, 2, 3};
  EXPECT_NEAR(dmpc::niederlinski_index(G3, off3, off3, {0, 1, 2}),
              det3(G3) / (G3(0, 0) * G3(1, 1) * G3(2, 2)), 1e-13);
  // Pairing (2, 0, 1): output i with input p(i), reordered columns (2, 0, 1).
  Mat P3(3, 3);
  P3 << G3.col(2), G3.col(0), G3.col(1);
  EXPECT_NEAR(dmpc::niederlinski_index(G3, off3, off3, {2, 0, 1}),
              det3(P3) / (G3(0, 2) * G3(1, 0) * G3(2, 1)), 1e-13);
  // A 2x2 block and a 1x1 block: det G / (det G[0:2, 0:2] g33).
  const double d2 = G3(0, 0) * G3(1, 1) - G3(0, 1) * G3(1, 0);
  EXPECT_NEAR(dmpc::niederlinski_index(G3, {0, 2, 3}, {0, 2, 3}, {0, 1}),
              det3(G3) / (d2 * G3(2, 2)), 1e-13);
}

TEST(Pairing, FrequencyResponseMatchesASimulatedSinusoid) {
  // Two subsystems of two states each, coupled both ways, stable.
  std::vector<dmpc::Subsystem<double>> s(2);
  s[0].A = mat(2, 2, {0.8, 0.3, -0.2, 0.7});
  s[0].B = {mat(2, 1, {1.0, 0.5}), mat(2, 1, {0.2, -0.4})};
  s[0].C = mat(1, 2, {1.0, 0.5});
  s[1].A = mat(2, 2, {0.6, 0.0, 0.4, 0.9});
  s[1].B = {mat(2, 1, {0.0, 0.3}), mat(2, 1, {1.0, 0.1})};
  s[1].C = mat(1, 2, {0.2, 1.0});
  const auto model = dmpc::make_model(std::move(s), 1.0);
  const Mat A = model.stacked_A(), B = model.stacked_B(), C = model.stacked_C();
  const double w = 0.4;  // rad/sample
  const CMat G = dmpc::frequency_response(model, std::polar(1.0, w));
  // u(k) = Re(u0 e^{j w k}): after the transient (|eig| <= 0.9, 600 samples) the output is
  // Re(G u0 e^{j w k}) exactly.
  const Eigen::Vector2cd u0(std::complex<double>(1.0, 0.3), std::complex<double>(-0.5, 0.8));
  Vec x = Vec::Zero(4);
  const Index K = 600;
  for (Index k = 0; k < K; ++k) {
    const Eigen::Vector2cd uc = u0 * std::polar(1.0, w * double(k));
    x = A * x + B * uc.real();
  }
  const Eigen::Vector2cd expected = G * (u0 * std::polar(1.0, w * double(K)));
  EXPECT_LT((C * x - expected.real()).norm(), 1e-9);
  // Steady state: a constant input settles at G(1) u.
  const Mat G1 = dmpc::steady_state_gain(model);
  const Vec u = (Vec(2) << 0.7, -1.1).finished();
  x.setZero();
  for (Index k = 0; k < 2000; ++k) x = A * x + B * u;
  EXPECT_LT((C * x - G1 * u).norm(), 1e-10);
}

TEST(Pairing, ReportOnTwoScalarSubsystems) {
  // G(1) = [[b00/(1-a0), b01/(1-a0)], [b10/(1-a1), b11/(1-a1)]].
  const Mat b = mat(2, 2, {0.1, 0.3, 0.2, 0.1});
  const auto model = two_scalar(0.9, 0.8, b);
  const Mat G = mat(2, 2, {1.0, 3.0, 1.0, 0.5});                             // by hand
  const double l11 = 1.0 / (1.0 - G(0, 1) * G(1, 0) / (G(0, 0) * G(1, 1)));  // = -0.2
  const auto r = dmpc::analyze_pairings(model, 0.1);
  EXPECT_LT((r.steady_state_gain - G).cwiseAbs().maxCoeff(), 1e-12);
  EXPECT_TRUE(r.plant_stable);
  EXPECT_NEAR(r.plant_spectral_radius, 0.9, 1e-12);
  ASSERT_EQ(r.candidates.size(), 2u);
  const auto& own = r.candidates[0];
  EXPECT_TRUE(own.configured);
  EXPECT_EQ(own.input_block, (std::vector<Index>{0, 1}));
  EXPECT_NEAR(own.blocks[0].relative_gain, l11, 1e-12);
  EXPECT_NEAR(own.blocks[1].relative_gain, l11, 1e-12);
  EXPECT_NEAR(own.niederlinski, 1.0 / l11, 1e-12);  // 2x2: NI = 1 / lambda_11
  EXPECT_EQ(own.verdict, dmpc::PairingVerdict::IntegralUnstable);
  const auto& swapped = r.candidates[1];
  EXPECT_FALSE(swapped.configured);
  EXPECT_EQ(swapped.input_block, (std::vector<Index>{1, 0}));
  EXPECT_NEAR(swapped.blocks[0].relative_gain, 1.0 - l11, 1e-12);
  EXPECT_NEAR(swapped.niederlinski, 1.0 / (1.0 - l11), 1e-12);
  EXPECT_EQ(swapped.verdict, dmpc::PairingVerdict::Compatible);
  // RGA number: the swapped pairing's Lambda - P has |lambda| on the diagonal, |1-lambda-1|
  // off it: 4 |lambda|.
  EXPECT_NEAR(swapped.rga_number, 4.0 * std::abs(l11), 1e-12);
  EXPECT_NEAR(own.rga_number, 4.0 * std::abs(1.0 - l11), 1e-12);
  // At the frequency: the same formula on G(e^{jw}) with G_ij(z) = b_ij / (z - a_i).
  const std::complex<double> z = std::polar(1.0, 0.1);
  const std::complex<double> g00 = 0.1 / (z - 0.9), g01 = 0.3 / (z - 0.9), g10 = 0.2 / (z - 0.8),
                             g11 = 0.1 / (z - 0.8);
  const std::complex<double> lw = 1.0 / (1.0 - g01 * g10 / (g00 * g11));
  EXPECT_NEAR(own.blocks[0].relative_gain_magnitude_at_frequency, std::abs(lw), 1e-12);
  EXPECT_NEAR(r.rga_magnitude_at_frequency(0, 1), std::abs(1.0 - lw), 1e-12);
}

TEST(Pairing, BlockSubsystemsAreCandidatesOnlyWithMatchingSizes) {
  // Subsystem 0: two outputs, two inputs; subsystem 1: one output, one input. Only the own
  // pairing matches the sizes.
  std::vector<dmpc::Subsystem<double>> s(2);
  s[0].A = mat(2, 2, {0.5, 0.0, 0.0, 0.5});
  s[0].B = {mat(2, 2, {1.0, 0.2, 0.1, 1.0}), mat(2, 1, {0.3, 0.0})};
  s[0].C = Mat::Identity(2, 2);
  s[1].A = mat(1, 1, {0.5});
  s[1].B = {mat(1, 2, {0.1, 0.2}), mat(1, 1, {1.0})};
  s[1].C = mat(1, 1, {1.0});
  const auto model = dmpc::make_model(std::move(s), 1.0);
  const auto r = dmpc::analyze_pairings(model, 0.5);
  ASSERT_EQ(r.candidates.size(), 1u);
  const auto& c = r.candidates[0];
  EXPECT_FALSE(c.scalar_blocks);
  // G(1) = 2 [B rows], all A = 0.5 I: block NI = det G / (det G_00 g_11).
  const Mat G = 2.0 * mat(3, 3, {1.0, 0.2, 0.3, 0.1, 1.0, 0.0, 0.1, 0.2, 1.0});
  EXPECT_LT((r.steady_state_gain - G).cwiseAbs().maxCoeff(), 1e-12);
  const double d00 = G(0, 0) * G(1, 1) - G(0, 1) * G(1, 0);
  EXPECT_NEAR(c.niederlinski, det3(G) / (d00 * G(2, 2)), 1e-12);
  // The block relative gain G_00 (G^{-1})_00 and the scalar lambda_22 of the RGA.
  const Mat Ginv = G.inverse();
  EXPECT_LT((c.blocks[0].block_relative_gain - G.topLeftCorner(2, 2) * Ginv.topLeftCorner(2, 2))
                .cwiseAbs()
                .maxCoeff(),
            1e-12);
  EXPECT_NEAR(c.blocks[1].relative_gain, G(2, 2) * Ginv(2, 2), 1e-12);
}

TEST(Pairing, BadInputsNameTheField) {
  // An integrating subsystem (a = 1) has no steady-state gain.
  const auto integrating = two_scalar(0.9, 1.0, mat(2, 2, {1.0, 0.1, 0.1, 1.0}));
  expect_field([&] { dmpc::steady_state_gain(integrating); }, "subsystems[1].A");
  expect_field([&] { dmpc::analyze_pairings(integrating, 0.1); }, "subsystems[1].A");
  // ... but it has a response away from z = 1; an eigenvalue on the circle does not.
  EXPECT_NO_THROW(dmpc::frequency_response(integrating, std::polar(1.0, 0.1)));
  const auto oscillating = two_scalar(-1.0, 0.5, mat(2, 2, {1.0, 0.1, 0.1, 1.0}));
  expect_field([&] { dmpc::analyze_pairings(oscillating, 3.14159265358979323846); },
               "subsystems[0].A");
  // Non-square and singular gains.
  expect_field([] { dmpc::relative_gain_array(Mat(Mat::Ones(2, 3))); }, "G");
  expect_field([] { dmpc::relative_gain_array(mat(2, 2, {1.0, 2.0, 2.0, 4.0})); }, "G");
  expect_field([] { dmpc::relative_gain_array(Mat(Mat::Ones(2, 3)), "gain"); }, "gain");
  expect_field(
      [] {
        dmpc::niederlinski_index(Mat(Mat::Ones(2, 3)), {0, 1, 2}, {0, 1, 3}, {0, 1});
      },
      "G");
  const Mat G = mat(2, 2, {2.0, 0.0, 1.0, 3.0});
  expect_field([&] { dmpc::niederlinski_index(G, {0, 1, 2}, {0, 1, 2}, {0, 0}); }, "pairing");
  expect_field([&] { dmpc::niederlinski_index(G, {0, 2}, {0, 1, 2}, {0, 1}); }, "row_offsets");
  expect_field([&] { dmpc::niederlinski_index(G, {0, 1, 2}, {0, 2, 2}, {0, 1}); }, "col_offsets");
  // g12 = 0: the off-diagonal pairing has no gain to control output 1 with.
  expect_field([&] { dmpc::niederlinski_index(G, {0, 1, 2}, {0, 1, 2}, {1, 0}); }, "pairing");
  // A plant with more inputs than outputs has no square pairing.
  std::vector<dmpc::Subsystem<double>> s(1);
  s[0].A = mat(1, 1, {0.5});
  s[0].B = {mat(1, 2, {1.0, 0.5})};
  s[0].C = mat(1, 1, {1.0});
  const auto wide = dmpc::make_model(std::move(s), 1.0);
  expect_field([&] { dmpc::analyze_pairings(wide, 0.1); }, "model");
  const auto fine = two_scalar(0.9, 0.8, mat(2, 2, {0.1, 0.3, 0.2, 0.1}));
  expect_field([&] { dmpc::analyze_pairings(fine, 0.0); }, "frequency");
  expect_field([&] { dmpc::analyze_pairings(fine, 4.0); }, "frequency");
  dmpc::PairingOptions few;
  few.max_pairings = 1;
  expect_field([&] { dmpc::analyze_pairings(fine, 0.1, few); }, "max_pairings");
  expect_field([] { dmpc::closed_loop_bandwidth(1.02); }, "spectral_radius");
  EXPECT_NEAR(dmpc::closed_loop_bandwidth(std::exp(-0.05)), 0.05, 1e-14);
}

// --- the certified tuning search (tuning_search.hpp) ------------------------------------------

// The two-subsystem plant of examples/configs/two_scalar_coupled.json.
dmpc::CoupledModel<double> coupled_pair() {
  return two_scalar(0.9, 0.8, mat(2, 2, {0.5, 0.4, 0.4, 0.5}));
}

dmpc::Tuning<double> uniform_tuning(const dmpc::CoupledModel<double>& m, Index np, Index nu,
                                    double r, double beta) {
  dmpc::UniformTuning<double> u;
  u.horizon = dmpc::Horizon::make(np, nu);
  u.move_weight = r;
  u.beta = beta;
  return dmpc::Tuning<double>::uniform(m, u);
}

// Brute force, independent of the certificate code: the controller's own step() driving the
// plant x(k+1) = A x + B u from x(0) = x0, reference 0, and the decay rate of w = [x; u] over
// the second half of `steps` samples, (|w(K)| / |w(K/2)|)^(2/K).
double rollout_rate(dmpc::Controller<double>& c, Index steps) {
  const auto& m = c.model();
  const Mat A = Mat(m.sparse_A()), B = Mat(m.sparse_B());
  Vec x = Vec::LinSpaced(m.total_states(), 1.0, -1.0);
  Vec u = Vec::Zero(m.total_inputs());
  c.reset(x, u);
  const Mat preview = Mat::Zero(m.total_outputs(), c.tuning().horizon.prediction);
  double half = 0;
  for (Index k = 0; k < steps; ++k) {
    c.step(x, preview, u);
    x = A * x + B * u;
    if (k + 1 == steps / 2) half = std::hypot(x.norm(), u.norm());
  }
  const double end = std::hypot(x.norm(), u.norm());
  if (half < 1e-250) return 0;  // decayed to nothing already
  return std::pow(end / half, 2.0 / static_cast<double>(steps));
}

TEST(TuningSearch, ReturnsATuningWhoseControllersDecayInARollout) {
  const auto model = coupled_pair();
  // The start: a light move penalty and a short horizon.
  const auto start = uniform_tuning(model, 3, 2, 0.001, 0.9);
  dmpc::TuningSearchSpec<double> spec;
  spec.margin = 0.15;  // spectral radius <= 0.85 for every scheme
  spec.max_prediction = 40;
  spec.performance_samples = 60;
  const auto r = dmpc::search_tuning(model, start, spec);
  ASSERT_TRUE(r.found) << r.limit;
  ASSERT_TRUE(r.best);
  EXPECT_EQ(r.best->verdicts.size(), 3u);
  for (const auto& v : r.best->verdicts) {
    EXPECT_TRUE(v.checked && v.certified);
    EXPECT_LE(v.spectral_radius, 1 - spec.margin);
  }
  EXPECT_EQ(r.tuning.horizon.prediction, r.best->prediction);
  EXPECT_EQ(r.evaluations > 0, true);
  // Inside the stable region, established by simulation: every controller of the returned
  // tuning, stepped on the plant, decays at least as fast as 1 - margin (plus a little for
  // the transient over a finite window).
  for (auto s : {dmpc::Scheme::Centralized, dmpc::Scheme::Distributed, dmpc::Scheme::PlanningSet}) {
    auto c = dmpc::make_controller(model, r.tuning, s);
    EXPECT_LE(rollout_rate(*c, 400), 1 - spec.margin + 0.02) << dmpc::to_string(s);
  }
  // The measure of the best is the least of every certified candidate's.
  for (const auto& c : r.trace) {
    if (c.certified) {
      EXPECT_GE(*c.performance, *r.best->performance);
    }
  }
}

TEST(TuningSearch, StepResponseCostOfAScalarLoopIsTheHandSum) {
  // One subsystem x+ = 0.5 x + u, y = x: the loop stepped by hand (not through simulate())
  // and J = sum e'Qe + du'R du of the header's definition summed here.
  std::vector<dmpc::Subsystem<double>> s(1);
  s[0].A = mat(1, 1, {0.5});
  s[0].B = {mat(1, 1, {1.0})};
  s[0].C = mat(1, 1, {1.0});
  const auto model = dmpc::make_model(std::move(s), 1.0);
  const auto tuning = uniform_tuning(model, 4, 2, 0.3, 1.0);
  auto c = dmpc::make_controller(model, tuning, dmpc::Scheme::Centralized);
  const Index K = 30;
  double x = 0, u_prev = 0, sum = 0;
  Vec xv(1), uv(1);
  xv << 0;
  uv << 0;
  c->reset(xv, uv);
  const Mat preview = Mat::Ones(1, 4);
  for (Index k = 0; k < K; ++k) {
    sum += (x - 1) * (x - 1);
    xv << x;
    c->step(xv, preview, uv);
    sum += 0.3 * (uv(0) - u_prev) * (uv(0) - u_prev);
    u_prev = uv(0);
    x = 0.5 * x + uv(0);
  }
  sum += (x - 1) * (x - 1);
  EXPECT_NEAR(dmpc::step_response_cost(*c, mat(1, 1, {1.0}), mat(1, 1, {0.3}), K), sum,
              1e-12 * sum);
}

TEST(TuningSearch, ReportsFailureWithTheBestRadiusWhenNothingCertifies) {
  const auto model = coupled_pair();
  const auto start = uniform_tuning(model, 4, 2, 1.0, 0.5);
  dmpc::TuningSearchSpec<double> spec;
  spec.schemes = {dmpc::Scheme::Centralized, dmpc::Scheme::Distributed};
  spec.margin = 0.99;  // radius <= 0.01: far faster than a weight of 1 on the moves allows
  spec.min_r_scale = spec.max_r_scale = 1;
  spec.max_prediction = 8;
  spec.terminal_costs = {dmpc::TerminalCost::None};
  const auto r = dmpc::search_tuning(model, start, spec);
  EXPECT_FALSE(r.found);
  EXPECT_FALSE(r.best);
  EXPECT_NE(r.limit.find("never certified"), std::string::npos) << r.limit;
  EXPECT_GT(r.best_worst_radius, 0.01);
  // The start tuning comes back, and the rollout of its CMPC decays slower than 0.01 per
  // sample, so the failure is real.
  EXPECT_EQ(r.tuning.horizon.prediction, 4);
  auto c = dmpc::make_controller(model, start, dmpc::Scheme::Centralized);
  EXPECT_GT(rollout_rate(*c, 60), 0.01);
  ASSERT_EQ(r.best_radius.size(), 2u);
  for (const auto& c2 : r.trace) EXPECT_FALSE(c2.certified);
}

TEST(TuningSearch, BadSpecFieldsAreNamed) {
  const auto model = coupled_pair();
  const auto start = uniform_tuning(model, 4, 2, 1.0, 0.5);
  using Spec = dmpc::TuningSearchSpec<double>;
  auto with = [&](auto change, const std::string& field) {
    Spec spec;
    change(spec);
    expect_field([&] { dmpc::search_tuning(model, start, spec); }, field);
  };
  with([](Spec& s) { s.margin = 1.0; }, "margin");
  with([](Spec& s) { s.margin = -0.1; }, "margin");
  with([](Spec& s) { s.margin = std::nan(""); }, "margin");
  with([](Spec& s) { s.min_prediction = 0; }, "min_prediction");
  with([](Spec& s) { s.min_prediction = 10, s.max_prediction = 5; }, "max_prediction");
  with([](Spec& s) { s.limits.max_horizon = 50; }, "max_prediction");
  with([](Spec& s) { s.control_horizons = {2, 0}; }, "control_horizons[1]");
  with([](Spec& s) { s.min_r_scale = 0; }, "min_r_scale");
  with([](Spec& s) { s.max_r_scale = 0.5; }, "max_r_scale");
  with([](Spec& s) { s.min_beta = 0.5, s.max_beta = 0.2; }, "max_beta");
  with([](Spec& s) { s.schemes.clear(); }, "schemes");
  with(
      [](Spec& s) {
        s.schemes = {dmpc::Scheme::Distributed, dmpc::Scheme::Distributed};
      },
      "schemes");
  with([](Spec& s) { s.terminal_costs.clear(); }, "terminal_costs");
  with([](Spec& s) { s.performance_samples = 0; }, "performance_samples");
  with([](Spec& s) { s.max_evaluations = 0; }, "max_evaluations");
  with([](Spec& s) { s.loss = 1.5; }, "loss");
}

#ifdef DMPC_TEST_HAVE_FOUR_TANK
namespace pl = dmpc::plants::four_tank;

// Johansson (2000): with gamma_1, gamma_2 the shares of pump 1 (q_a) to tank 1 and of pump 2
// (q_b) to tank 2, the steady-state RGA of (q_a, q_b) -> (h1, h2) has
// lambda_11 = gamma_1 gamma_2 / (gamma_1 + gamma_2 - 1), whatever the areas and levels.
TEST(Pairing, FourTankRgaIsJohanssonsValue) {
  const pl::FourTankParameters p;
  const double lambda = p.gamma_a * p.gamma_b / (p.gamma_a + p.gamma_b - 1.0);  // -0.4
  const auto qa =
      dmpc::analyze_pairings(pl::subsystem_model_zoh(p, pl::Pairing::QaToSubsystem1, 5.0), 0.01);
  const auto qb =
      dmpc::analyze_pairings(pl::subsystem_model_zoh(p, pl::Pairing::QbToSubsystem1, 5.0), 0.01);
  // qa-to-1: subsystem 1 (h1) owns q_a, the configured pairing is Johansson's diagonal one.
  EXPECT_NEAR(qa.rga(0, 0), lambda, 1e-9);
  EXPECT_NEAR(qa.candidates[0].blocks[0].relative_gain, lambda, 1e-9);
  EXPECT_NEAR(qa.candidates[0].niederlinski, 1.0 / lambda, 1e-8);
  EXPECT_EQ(qa.candidates[0].verdict, dmpc::PairingVerdict::IntegralUnstable);
  EXPECT_NEAR(qa.candidates[1].blocks[0].relative_gain, 1.0 - lambda, 1e-9);
  EXPECT_EQ(qa.candidates[1].verdict, dmpc::PairingVerdict::Compatible);
  // qb-to-1: the configured pairing is the other one.
  EXPECT_NEAR(qb.candidates[0].blocks[0].relative_gain, 1.0 - lambda, 1e-9);
  EXPECT_NEAR(qb.candidates[0].niederlinski, 1.0 / (1.0 - lambda), 1e-8);
  EXPECT_EQ(qb.candidates[0].verdict, dmpc::PairingVerdict::Compatible);
  // ZOH keeps the DC gain: G(1) of the discrete model is -C A_c^{-1} B_c of the continuous
  // linearisation (plant order: inputs q_a, q_b), with the inputs permuted by the pairing.
  const pl::LinearModel lin = pl::linearize(p);
  const Mat dc = -lin.C * lin.A.inverse() * lin.B;
  EXPECT_LT((qa.steady_state_gain - dc).cwiseAbs().maxCoeff(), 1e-9 * dc.cwiseAbs().maxCoeff());
  Mat swapped(2, 2);
  swapped << dc.col(1), dc.col(0);
  EXPECT_LT((qb.steady_state_gain - swapped).cwiseAbs().maxCoeff(),
            1e-9 * dc.cwiseAbs().maxCoeff());
}

// The four-tank (Johansson 2000): with q_b on subsystem 1 the search certifies all three
// controllers from the paper's tuning, and the rollout of each decays; with q_a on subsystem 1
// (NI = -2.5 < 0, analytic) it finds no certified CP-DMPC and names the pairing as the limit.
TEST(TuningSearch, FourTankPairings) {
  const pl::FourTankParameters p;
  dmpc::TuningSearchSpec<double> spec;
  spec.margin = 0.01;
  spec.max_prediction = 200;
  spec.performance_samples = 100;
  {
    const auto model = pl::subsystem_model_zoh(p, pl::Pairing::QbToSubsystem1, 5.0);
    const auto start = uniform_tuning(model, 15, 4, 0.01, 0.1);  // the paper's
    const auto r = dmpc::search_tuning(model, start, spec);
    ASSERT_TRUE(r.found) << r.limit;
    for (auto s :
         {dmpc::Scheme::Centralized, dmpc::Scheme::Distributed, dmpc::Scheme::PlanningSet}) {
      auto c = dmpc::make_controller(model, r.tuning, s);
      EXPECT_LE(rollout_rate(*c, 600), 1 - spec.margin + 0.01) << dmpc::to_string(s);
    }
  }
  {
    const auto model = pl::subsystem_model_zoh(p, pl::Pairing::QaToSubsystem1, 5.0);
    const auto start = uniform_tuning(model, 15, 4, 0.01, 0.1);
    spec.schemes = {dmpc::Scheme::PlanningSet};
    spec.margin = 0;
    const auto r = dmpc::search_tuning(model, start, spec);
    EXPECT_FALSE(r.found);
    ASSERT_TRUE(r.pairing_verdict);
    EXPECT_EQ(*r.pairing_verdict, dmpc::PairingVerdict::IntegralUnstable);
    EXPECT_NE(r.limit.find("the limit is the pairing"), std::string::npos) << r.limit;
    EXPECT_GT(r.best_radius[0], 1.0);
  }
}
#endif

}  // namespace
