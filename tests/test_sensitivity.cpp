// Sensitivity of the certificate (issue 15, part 3): the analytic d rho / d beta_i and
// d rho / d(R scale) of certificate_sensitivity, and the analytic dM/dtheta of
// closed_loop_derivative, checked against central finite differences of the library's own
// controllers (rebuilt at theta +- h, their closed_loop_matrix() and check_stability's rho).
#include <dmpc/analysis/sensitivity.hpp>
#include <dmpc/analysis/stability.hpp>

#include <gtest/gtest.h>

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <limits>
#include <string>
#include <vector>

#include "support/expect_field.hpp"
#include "test_systems.hpp"

namespace {

using namespace dmpc_test;
using dmpc::Scheme;
using dmpc::SensitivityParameter;
using Tuning = dmpc::Tuning<double>;
using Model = dmpc::CoupledModel<double>;

// The worst relative disagreement with the finite differences over the whole run (printed at
// the end, quoted in docs/stability_sensitivity.md).
double worst_rho_error = 0, worst_matrix_error = 0;

// The tuning with theta moved by delta: beta_i + delta, or every R_i times (1 + delta).
Tuning moved(Tuning t, const SensitivityParameter& p, double delta) {
  if (p.kind == SensitivityParameter::Kind::Beta) {
    t.beta[static_cast<size_t>(p.subsystem)] += delta;
  } else {
    for (auto& w : t.weights) w.R *= 1.0 + delta;
  }
  return t;
}

Mat controller_matrix(const Model& m, const Tuning& t, Scheme s) {
  return dmpc::make_controller(m, t, s)->closed_loop_matrix();
}

double controller_rho(const Model& m, const Tuning& t, Scheme s) {
  return dmpc::check_stability(*dmpc::make_controller(m, t, s)).spectral_radius;
}

// Fourth-order central difference f'(0) ~ (f(-2h) - 8 f(-h) + 8 f(h) - f(2h)) / 12h, on any
// f returning a matrix (a 1x1 one for rho).
template <typename F>
Mat central_difference(F&& f, double h) {
  return (f(-2 * h) - 8 * f(-h) + 8 * f(h) - f(2 * h)) / (12 * h);
}

// The step of the matrix differences: the fourth-order error, h^4 times the fifth
// derivative, and the rounding error of the entries over h both stay below 1e-7 of the
// largest entry here.
constexpr double kStep = 1e-4;

// d rho / d theta by finite differences, with a step chosen from the differences alone: rho
// is known to about 1e-15 times the eigenvalue's condition number, so a derivative of 1e-6
// (two_tanks' R scale) needs h near 1e-2, while a dominant eigenvalue close to another
// (three_subsystems' CP-DMPC, Riccati, paper-literal: 4e-5 relative error at h = 1e-3) needs
// h near 1e-4. Of the fourth-order differences at h = 1e-2 ... 3e-5, the pair of neighbouring
// steps that agree best is where neither error dominates; the smaller step of it is returned.
template <typename F>
double rho_difference(F&& rho) {
  const double steps[] = {1e-2, 3e-3, 1e-3, 3e-4, 1e-4, 3e-5};
  std::vector<double> d;
  for (double h : steps)
    d.push_back(central_difference([&](double x) { return Mat::Constant(1, 1, rho(x)); }, h)(0, 0));
  size_t best = 0;
  for (size_t k = 1; k + 1 < d.size(); ++k)
    if (std::abs(d[k + 1] - d[k]) < std::abs(d[best + 1] - d[best])) best = k;
  return d[best + 1];
}

std::string describe(const Tuning& t, Scheme s) {
  std::string d = dmpc::to_string(s);
  d += t.terminal_cost == dmpc::TerminalCost::Riccati ? " riccati" : " no-terminal";
  d += t.interaction == dmpc::InteractionPrediction::PaperLiteral ? " paper-literal" : " shifted";
  d += t.move_penalty == dmpc::MovePenalty::PaperPrinted ? " printed-penalty" : "";
  return d;
}

std::vector<SensitivityParameter> parameters(const Model& m, Scheme s) {
  std::vector<SensitivityParameter> p{SensitivityParameter::r_scale()};
  if (s == Scheme::PlanningSet)
    for (Index i = 0; i < m.subsystems(); ++i) p.push_back(SensitivityParameter::beta(i));
  return p;
}

std::string name_of(const SensitivityParameter& p) {
  return p.kind == SensitivityParameter::Kind::Beta ? "beta[" + std::to_string(p.subsystem) + "]"
                                                    : "r_scale";
}

// The plants and tunings every check runs on: three small coupled plants.
struct Case {
  Model model;
  Tuning tuning;
};

std::vector<Case> cases() {
  std::vector<Case> out;
  {
    const Model m = two_tanks(0.4);
    Tuning t = Tuning::uniform(m, {.horizon = dmpc::Horizon::make(8, 3), .move_weight = 0.2});
    t.weights[1].R *= 2.5;
    t.beta = {0.6, 0.8};
    out.push_back({m, t});
  }
  {
    // Unequal sizes (subsystem 1 has two inputs), sparse coupling (three_subsystems).
    const Model m = three_subsystems(11, 0.9, 0.3);
    Tuning t = Tuning::uniform(m, {.horizon = dmpc::Horizon::make(9, 3), .move_weight = 0.3});
    t.weights[0].R *= 0.5;
    t.weights[2].R *= 1.7;
    t.weights[1].Q(0, 0) = 2.0;
    t.beta = {0.6, 0.85, 0.5};
    out.push_back({m, t});
  }
  {
    // Another draw, stronger coupling, longer plans, a negative beta and one above 1.
    const Model m = three_subsystems(5, 0.95, 0.5);
    Tuning t = Tuning::uniform(m, {.horizon = dmpc::Horizon::make(10, 4), .move_weight = 0.1});
    t.weights[1].R(0, 1) = t.weights[1].R(1, 0) = 0.03;
    t.beta = {0.9, -0.3, 1.1};
    out.push_back({m, t});
  }
  return out;
}

// Every variant of a case: terminal cost none/Riccati, interaction Shifted/PaperLiteral, and
// once the printed move penalty.
std::vector<Tuning> variants(const Tuning& base) {
  std::vector<Tuning> out;
  for (auto tc : {dmpc::TerminalCost::None, dmpc::TerminalCost::Riccati})
    for (auto ip :
         {dmpc::InteractionPrediction::Shifted, dmpc::InteractionPrediction::PaperLiteral}) {
      Tuning t = base;
      t.terminal_cost = tc;
      t.interaction = ip;
      out.push_back(t);
    }
  Tuning printed = base;
  printed.move_penalty = dmpc::MovePenalty::PaperPrinted;
  out.push_back(printed);
  return out;
}

const Scheme kSchemes[] = {Scheme::Centralized, Scheme::Distributed, Scheme::PlanningSet};

// The sensitivity code's own M is the controller's closed_loop_matrix(), to rounding.
TEST(Sensitivity, ReconstructedClosedLoopIsTheControllers) {
  double worst = 0;
  for (const auto& c : cases())
    for (const auto& t : variants(c.tuning))
      for (Scheme s : kSchemes) {
        const Mat M = controller_matrix(c.model, t, s);
        const auto d = dmpc::closed_loop_derivative(c.model, t, s, SensitivityParameter::r_scale());
        ASSERT_EQ(d.closed_loop.rows(), M.rows()) << describe(t, s);
        ASSERT_EQ(d.closed_loop.cols(), M.cols()) << describe(t, s);
        const double err = (d.closed_loop - M).cwiseAbs().maxCoeff() /
                           std::max(1.0, M.cwiseAbs().maxCoeff());
        EXPECT_LE(err, 1e-13) << describe(t, s);
        worst = std::max(worst, err);
      }
  std::printf("reconstruction: worst max|M_sens - M| / max(1, max|M|) = %.3g\n", worst);
}

// dM/dtheta entrywise against the finite differences of closed_loop_matrix().
TEST(Sensitivity, ClosedLoopDerivativeMatchesFiniteDifferences) {
  for (const auto& c : cases())
    for (const auto& t : variants(c.tuning))
      for (Scheme s : kSchemes)
        for (const auto& p : parameters(c.model, s)) {
          const Mat dM = dmpc::closed_loop_derivative(c.model, t, s, p).derivative;
          const Mat fd = central_difference(
              [&](double h) { return controller_matrix(c.model, moved(t, p, h), s); }, kStep);
          ASSERT_EQ(dM.rows(), fd.rows());
          const double scale = fd.cwiseAbs().maxCoeff();
          ASSERT_GT(scale, 0) << describe(t, s) << " " << name_of(p) << ": M does not move";
          const double err = (dM - fd).cwiseAbs().maxCoeff() / scale;
          EXPECT_LE(err, 1e-6) << describe(t, s) << " " << name_of(p);
          worst_matrix_error = std::max(worst_matrix_error, err);
        }
  std::printf("dM/dtheta: worst max|dM - FD| / max|FD| = %.3g\n", worst_matrix_error);
}

// d rho / d theta against the finite differences of check_stability's spectral radius, to
// 1e-5 relative (the issue's target).
TEST(Sensitivity, SpectralRadiusDerivativeMatchesFiniteDifferences) {
  int complex_cases = 0, real_cases = 0;
  for (const auto& c : cases())
    for (const auto& t : variants(c.tuning))
      for (Scheme s : kSchemes) {
        const auto r = dmpc::certificate_sensitivity(c.model, t, s);
        ASSERT_TRUE(r.differentiable) << describe(t, s) << ": " << r.note;
        // The finite differences are valid only while the same eigenvalue stays dominant.
        ASSERT_GT(r.modulus_gap, 1e-3) << describe(t, s);
        EXPECT_NEAR(r.spectral_radius, controller_rho(c.model, t, s), 1e-12) << describe(t, s);
        (r.conjugate_pair ? complex_cases : real_cases) += 1;
        ASSERT_TRUE(r.d_rho_d_r_scale.has_value());
        ASSERT_EQ(r.d_rho_d_beta.has_value(), s == Scheme::PlanningSet) << describe(t, s);
        for (const auto& p : parameters(c.model, s)) {
          const double analytic = p.kind == SensitivityParameter::Kind::Beta
                                      ? (*r.d_rho_d_beta)[static_cast<size_t>(p.subsystem)]
                                      : *r.d_rho_d_r_scale;
          const double fd =
              rho_difference([&](double h) { return controller_rho(c.model, moved(t, p, h), s); });
          const double err = std::abs(analytic - fd) / std::abs(fd);
          EXPECT_LE(err, 1e-5) << describe(t, s) << " " << name_of(p) << ": analytic " << analytic
                               << ", finite differences " << fd;
          worst_rho_error = std::max(worst_rho_error, err);
        }
      }
  // Both kinds of dominant eigenvalue were covered.
  EXPECT_GT(complex_cases, 0);
  EXPECT_GT(real_cases, 0);
  std::printf("d rho/d theta: worst |analytic - FD| / |FD| = %.3g (%d complex-pair, %d real)\n",
              worst_rho_error, complex_cases, real_cases);
}

// CMPC and DMPC never read beta: no derivative is reported for it, and asking for one fails.
TEST(Sensitivity, BetaDoesNotEnterCmpcOrDmpc) {
  const auto c = cases()[0];
  for (Scheme s : {Scheme::Centralized, Scheme::Distributed}) {
    const auto r = dmpc::certificate_sensitivity(c.model, c.tuning, s);
    EXPECT_FALSE(r.beta_enters);
    EXPECT_FALSE(r.d_rho_d_beta.has_value());
    EXPECT_NE(r.note.find("beta does not enter"), std::string::npos) << r.note;
    expect_field(
        [&] { dmpc::closed_loop_derivative(c.model, c.tuning, s, SensitivityParameter::beta(0)); },
        "parameter");
    // ... and the closed loop indeed does not move with it.
    Tuning t = c.tuning;
    t.beta[0] += 0.3;
    EXPECT_EQ(controller_matrix(c.model, t, s), controller_matrix(c.model, c.tuning, s));
  }
  const auto r = dmpc::certificate_sensitivity(c.model, c.tuning, Scheme::PlanningSet);
  EXPECT_TRUE(r.beta_enters);
  EXPECT_EQ(r.d_rho_d_beta->size(), 2u);
}

// Two identical, uncoupled subsystems: every eigenvalue of the loop is double, rho (the
// maximum of two equal moduli) is not differentiable, and nothing is reported for it.
TEST(Sensitivity, TiedDominantEigenvaluesAreNotDifferentiable) {
  std::vector<dmpc::Subsystem<double>> subs(2);
  for (int i = 0; i < 2; ++i) {
    subs[i].A = Mat(2, 2);
    subs[i].A << 0.9, 0.1, 0.0, 0.8;
    Mat own(2, 1);
    own << 0.0, 0.5;
    subs[i].B = i == 0 ? std::vector<Mat>{own, Mat()} : std::vector<Mat>{Mat(), own};
    subs[i].C = Mat(1, 2);
    subs[i].C << 1.0, 0.0;
  }
  const Model m = dmpc::make_model(std::move(subs), 1.0);
  Tuning t = Tuning::uniform(m, {.horizon = dmpc::Horizon::make(8, 3), .move_weight = 0.2});
  t.beta = {0.7, 0.7};
  for (Scheme s : kSchemes) {
    const auto r = dmpc::certificate_sensitivity(m, t, s);
    EXPECT_FALSE(r.differentiable) << dmpc::to_string(s);
    EXPECT_FALSE(r.d_rho_d_r_scale.has_value());
    EXPECT_FALSE(r.d_rho_d_beta.has_value());
    EXPECT_NE(r.note.find("not differentiable"), std::string::npos) << r.note;
    EXPECT_NEAR(r.spectral_radius, controller_rho(m, t, s), 1e-12);
  }
}

// The refusal of a (numerically) defective eigenvalue, on its threshold: the closed loop is
// not normal, so the condition number of its dominant eigenvalue exceeds 1 and a threshold of
// 1 refuses it; the default threshold accepts it.
TEST(Sensitivity, IllConditionedDominantEigenvalueIsRefused) {
  const auto c = cases()[1];
  const auto accepted = dmpc::certificate_sensitivity(c.model, c.tuning, Scheme::PlanningSet);
  ASSERT_TRUE(accepted.differentiable) << accepted.note;
  ASSERT_GT(accepted.condition_number, 1.0);
  dmpc::SensitivityOptions o;
  o.max_condition = 1.0;
  const auto r = dmpc::certificate_sensitivity(c.model, c.tuning, Scheme::PlanningSet, o);
  EXPECT_FALSE(r.differentiable);
  EXPECT_FALSE(r.d_rho_d_beta.has_value());
  EXPECT_FALSE(r.d_rho_d_r_scale.has_value());
  EXPECT_NE(r.note.find("defective"), std::string::npos) << r.note;
  EXPECT_EQ(r.condition_number, accepted.condition_number);
  EXPECT_EQ(r.spectral_radius, accepted.spectral_radius);
}

// float: the same derivative as in double, to float accuracy (the derivatives here are small
// against rho, 8e-7 and 5e-5 for rho = 0.996, so float keeps two to three digits of them).
TEST(Sensitivity, FloatAgreesWithDouble) {
  const auto c = cases()[0];
  const auto rd = dmpc::certificate_sensitivity(c.model, c.tuning, Scheme::PlanningSet);
  std::vector<dmpc::Subsystem<float>> subs;
  for (Index i = 0; i < c.model.subsystems(); ++i) {
    const auto& s = c.model.subsystem(i);
    dmpc::Subsystem<float> f;
    f.A = s.A.cast<float>();
    f.C = s.C.cast<float>();
    for (Index j = 0; j < c.model.subsystems(); ++j) {
      const Mat* b = c.model.input_block(i, j);
      f.B.push_back(b ? dmpc::Matrix<float>(b->cast<float>()) : dmpc::Matrix<float>());
    }
    subs.push_back(f);
  }
  const auto mf = dmpc::make_model(std::move(subs), 1.0f);
  dmpc::Tuning<float> tf = dmpc::Tuning<float>::uniform(mf, {.horizon = c.tuning.horizon});
  for (size_t i = 0; i < tf.weights.size(); ++i) {
    tf.weights[i].Q = c.tuning.weights[i].Q.cast<float>();
    tf.weights[i].R = c.tuning.weights[i].R.cast<float>();
    tf.beta[i] = static_cast<float>(c.tuning.beta[i]);
  }
  const auto rf = dmpc::certificate_sensitivity(mf, tf, Scheme::PlanningSet);
  ASSERT_TRUE(rf.differentiable) << rf.note;
  EXPECT_NEAR(rf.spectral_radius, rd.spectral_radius, 1e-5);
  EXPECT_NEAR(*rf.d_rho_d_r_scale, *rd.d_rho_d_r_scale, 1e-2 * std::abs(*rd.d_rho_d_r_scale));
  for (size_t i = 0; i < 2; ++i)
    EXPECT_NEAR((*rf.d_rho_d_beta)[i], (*rd.d_rho_d_beta)[i],
                1e-2 * std::abs((*rd.d_rho_d_beta)[i]));
}

TEST(Sensitivity, BadInputNamesTheField) {
  const auto c = cases()[1];
  const double nan = std::numeric_limits<double>::quiet_NaN();
  const double inf = std::numeric_limits<double>::infinity();
  Tuning t = c.tuning;
  t.beta[1] = nan;
  expect_field([&] { dmpc::certificate_sensitivity(c.model, t, Scheme::PlanningSet); }, "beta[1]");
  t.beta[1] = inf;
  expect_field(
      [&] {
        dmpc::closed_loop_derivative(c.model, t, Scheme::PlanningSet,
                                     SensitivityParameter::beta(0));
      },
      "beta[1]");
  t = c.tuning;  // Nu = 3: beta^2 overflows double
  t.beta[2] = -1e200;
  expect_field([&] { dmpc::certificate_sensitivity(c.model, t, Scheme::PlanningSet); }, "beta[2]");
  t = c.tuning;
  t.beta.pop_back();
  expect_field([&] { dmpc::certificate_sensitivity(c.model, t, Scheme::PlanningSet); }, "beta");
  t = c.tuning;
  t.weights[2].R(0, 0) = nan;
  expect_field([&] { dmpc::certificate_sensitivity(c.model, t, Scheme::Distributed); },
               "weights[2].R");
  for (Index bad : {Index(-1), Index(3)})
    expect_field(
        [&] {
          dmpc::closed_loop_derivative(c.model, c.tuning, Scheme::PlanningSet,
                                       SensitivityParameter::beta(bad));
        },
        "parameter.subsystem");
  dmpc::SensitivityOptions o;
  o.max_dimension = 10;  // the CMPC loop has 13 states (9 physical + 4 outputs, eq. 3)
  expect_field([&] { dmpc::certificate_sensitivity(c.model, c.tuning, Scheme::Centralized, o); },
               "options.max_dimension");
  o = {};
  o.tie_tolerance = nan;
  expect_field([&] { dmpc::certificate_sensitivity(c.model, c.tuning, Scheme::Centralized, o); },
               "options.tie_tolerance");
  o = {};
  o.max_condition = -1;
  expect_field([&] { dmpc::certificate_sensitivity(c.model, c.tuning, Scheme::Centralized, o); },
               "options.max_condition");
}

}  // namespace
