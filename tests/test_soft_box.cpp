// Soft output bounds by ConstraintPath::SoftBox (docs/constraints.md, "Soft output bounds at
// building size"): the optimum of the penalised problem over a box, checked against an
// independent solution of the original formulation, the dense QP with one slack per output and
// step solved cold by DenseQpSolver, on random instances with the band inactive, active, and
// unreachable (infeasible as hard bounds, the soft problem still solved), in sequences that
// exercise the warm start.
#include <dmpc/control/constrained_solver.hpp>
#include <dmpc/solvers/qp.hpp>

#include <gtest/gtest.h>

#include <cmath>
#include <random>

namespace {

using Mat = dmpc::Matrix<double>;
using Vec = dmpc::Vector<double>;
using Index = Eigen::Index;
using dmpc::detail::ConstraintPath;
const double inf = std::numeric_limits<double>::infinity();

enum class Hard { None, Moves, Inputs };
enum class Band { Inactive, Active, Unreachable };

struct Instance {
  dmpc::detail::ConstraintData<double> data;
  Vec theta_unc, u_prev, y_free;
};

// A random problem of the constrained step's shape: the decision theta (the plan over Nu, or
// CP-DMPC's d_i), H = B'B + 0.1 I, outputs y_free + Phi theta over Np.
Instance random_instance(std::mt19937& gen, Hard hard, Band band, bool planning_set) {
  std::uniform_int_distribution<int> small(1, 3), horizon(2, 4), pred(3, 8);
  std::normal_distribution<double> normal;
  Instance in;
  auto& d = in.data;
  d.planning_set = planning_set;
  d.nu = planning_set ? small(gen) + 1 : small(gen);
  d.ny = small(gen);
  d.Nu = horizon(gen);
  d.Np = d.Nu + pred(gen);
  d.beta = 0.6;
  const Index nd = planning_set ? d.nu : d.Nu * d.nu;
  d.plan_map = Mat::Zero(d.Nu * d.nu, nd);
  for (Index l = 0; l < d.Nu; ++l)
    d.plan_map.block(l * d.nu, planning_set ? 0 : l * d.nu, d.nu, d.nu) =
        (planning_set ? std::pow(d.beta, static_cast<double>(l)) : 1.0) * Mat::Identity(d.nu, d.nu);
  d.output_map = Mat::NullaryExpr(d.Np * d.ny, nd, [&]() { return normal(gen); });
  const Mat B = Mat::NullaryExpr(nd + 2, nd, [&]() { return normal(gen); });
  d.hessian = B.transpose() * B + 0.1 * Mat::Identity(nd, nd);
  d.solver.tolerance = 1e-10;
  in.theta_unc = Vec::NullaryExpr(nd, [&]() { return 2 * normal(gen); });
  in.u_prev = Vec::NullaryExpr(d.nu, [&]() { return 0.3 * normal(gen); });
  in.y_free = Vec::NullaryExpr(d.Np * d.ny, [&]() { return normal(gen); });
  auto& b = d.bounds;
  const double width = hard == Hard::None ? 0 : 1.0;
  if (hard == Hard::Moves || (planning_set && hard != Hard::None)) {
    b.du_min = Vec::Constant(d.nu, -width);
    b.du_max = Vec::Constant(d.nu, width);
  }
  if (hard == Hard::Inputs) {
    b.u_min = Vec::Constant(d.nu, -1.2);
    b.u_max = Vec::Constant(d.nu, 1.5);
  }
  // The band: wide (no output near it), around the outputs (some rows at an edge or beyond),
  // or one value for every output over the horizon (more rows than decisions: no plan meets it).
  b.y_min = Vec(d.ny);
  b.y_max = Vec(d.ny);
  for (Index c = 0; c < d.ny; ++c) {
    if (band == Band::Inactive) {
      b.y_min(c) = -1e3;
      b.y_max(c) = 1e3;
    } else if (band == Band::Active) {
      b.y_min(c) = -0.5 - std::abs(normal(gen));
      b.y_max(c) = 0.5 + std::abs(normal(gen));
      if (c == 0) b.y_min(c) = -inf;  // a one-sided band too
    } else {
      b.y_min(c) = b.y_max(c) = 3.0 + normal(gen);
    }
  }
  b.output_penalty = std::uniform_int_distribution<int>(0, 1)(gen) ? 1e4 : 5.0;
  b.output_penalty_quadratic = std::uniform_int_distribution<int>(0, 1)(gen) ? 1.0 : 0.1;
  return in;
}

// The original formulation, built here from the data alone: variables [theta; s], one slack
// per output and step, cost 0.5 theta'H theta - (H theta_unc)'theta + (rho/2) 1's +
// (rho2/2) s's, rows: the hard bounds, y + s >= y_min, y - s <= y_max, s >= 0. Solved cold.
struct Reference {
  Vec theta, slack;
  double objective = 0;
  dmpc::QpStatus status = dmpc::QpStatus::NumericalFailure;
};

Reference reference(const Instance& in) {
  const auto& d = in.data;
  const auto& b = d.bounds;
  const Index nd = d.plan_map.cols(), ns = d.Np * d.ny, nu = d.nu, Nu = d.Nu, n = nd + ns;
  Mat L = Mat::Zero(Nu * nu, Nu * nu);  // cumulative sums: u(k+l) - u(k-1)
  for (Index l = 0; l < Nu; ++l)
    for (Index m = 0; m <= l; ++m) L.block(l * nu, m * nu, nu, nu).setIdentity();
  const Index rows = 2 * Nu * nu + 3 * ns;
  Mat G = Mat::Zero(rows, n);
  Vec lo = Vec::Constant(rows, -inf), hi = Vec::Constant(rows, inf);
  G.topLeftCorner(Nu * nu, nd) = d.plan_map;
  G.block(Nu * nu, 0, Nu * nu, nd) = L * d.plan_map;
  for (Index l = 0; l < Nu; ++l)
    for (Index c = 0; c < nu; ++c) {
      if (b.du_min.size()) lo(l * nu + c) = b.du_min(c);
      if (b.du_max.size()) hi(l * nu + c) = b.du_max(c);
      if (b.u_min.size()) lo(Nu * nu + l * nu + c) = b.u_min(c) - in.u_prev(c);
      if (b.u_max.size()) hi(Nu * nu + l * nu + c) = b.u_max(c) - in.u_prev(c);
    }
  const Index ry = 2 * Nu * nu;
  G.block(ry, 0, ns, nd) = d.output_map;
  G.block(ry, nd, ns, ns).setIdentity();
  G.block(ry + ns, 0, ns, nd) = d.output_map;
  G.block(ry + ns, nd, ns, ns) = -Mat::Identity(ns, ns);
  G.block(ry + 2 * ns, nd, ns, ns).setIdentity();
  for (Index r = 0; r < ns; ++r) {
    lo(ry + r) = b.y_min(r % d.ny) - in.y_free(r);
    hi(ry + ns + r) = b.y_max(r % d.ny) - in.y_free(r);
    lo(ry + 2 * ns + r) = 0;
  }
  // rows without a finite bound on either side stay in G as free rows
  Mat H = Mat::Zero(n, n);
  H.topLeftCorner(nd, nd) = d.hessian;
  H.bottomRightCorner(ns, ns).diagonal().setConstant(b.output_penalty_quadratic);
  Vec f(n);
  f.head(nd) = -d.hessian * in.theta_unc;
  f.tail(ns).setConstant(b.output_penalty / 2);
  dmpc::DenseQpSettings<double> s;
  s.tolerance = 1e-12;
  s.max_iterations = 100000;
  dmpc::DenseQpSolver<double> qp(H, G, s);
  Vec z(n);
  const auto r = qp.solve(f, lo, hi, z);
  Reference out;
  out.status = r.status;
  out.theta = z.head(nd);
  out.slack = z.tail(ns);
  out.objective = r.objective;
  return out;
}

// The penalised objective of theta (the QP's, half the cost (11a)), for a tie check.
double soft_objective(const Instance& in, const Vec& theta) {
  const auto& d = in.data;
  const Vec y = in.y_free + d.output_map * theta;
  double v = 0.5 * theta.dot(d.hessian * theta) - theta.dot(d.hessian * in.theta_unc);
  for (Index r = 0; r < y.size(); ++r) {
    const double s =
        std::max({0.0, d.bounds.y_min(r % d.ny) - y(r), y(r) - d.bounds.y_max(r % d.ny)});
    v += d.bounds.output_penalty / 2 * s + d.bounds.output_penalty_quadratic / 2 * s * s;
  }
  return v;
}

void expect_same_optimum(const Instance& in, const Vec& theta, const dmpc::StepReport<double>& rep,
                         const Reference& ref, const std::string& what) {
  ASSERT_EQ(ref.status, dmpc::QpStatus::Solved) << what;
  const double scale = std::max(1.0, ref.theta.lpNorm<Eigen::Infinity>());
  EXPECT_LE((theta - ref.theta).lpNorm<Eigen::Infinity>(), 1e-7 * scale)
      << what << "\n soft_box " << theta.transpose() << "\n dense    " << ref.theta.transpose();
  // Both accept a row within the feasibility tolerance of its bound, which the linear penalty
  // prices at rho/2 per unit: the objectives agree to that.
  const double slack_tol = in.data.bounds.output_penalty / 2 * in.data.solver.tolerance *
                           static_cast<double>(in.y_free.size()) * 10;
  EXPECT_LE(soft_objective(in, theta),
            soft_objective(in, ref.theta) + 1e-9 * (1 + std::abs(ref.objective)) + slack_tol)
      << what << " difference " << soft_objective(in, theta) - soft_objective(in, ref.theta);
  const double viol = std::max(0.0, ref.slack.maxCoeff());
  EXPECT_NEAR(rep.max_output_violation, viol, 1e-7 * std::max(1.0, viol)) << what;
  EXPECT_EQ(rep.status, viol > in.data.solver.tolerance ? dmpc::StepStatus::SoftViolated
                                                        : dmpc::StepStatus::Solved)
      << what;
}

const char* name(Hard h) {
  return h == Hard::None ? "none" : h == Hard::Moves ? "moves" : "inputs";
}
const char* name(Band b) {
  return b == Band::Inactive ? "inactive" : b == Band::Active ? "active" : "unreachable";
}

TEST(SoftBox, ChosenForSoftOutputsWithBoxHardBounds) {
  std::mt19937 gen(3);
  for (Hard h : {Hard::None, Hard::Moves, Hard::Inputs})
    for (bool ps : {false, true}) {
      const Instance in = random_instance(gen, h, Band::Active, ps);
      dmpc::detail::ConstrainedSolver<double> solver;
      solver.setup(in.data, "bounds");
      EXPECT_EQ(solver.path(), ConstraintPath::SoftBox) << name(h) << " " << ps;
      EXPECT_TRUE(solver.needs_free_output());
    }
  // inputs and moves together stay on the dense QP
  Instance in = random_instance(gen, Hard::Inputs, Band::Active, false);
  in.data.bounds.du_min = Vec::Constant(in.data.nu, -1);
  in.data.bounds.du_max = Vec::Constant(in.data.nu, 1);
  dmpc::detail::ConstrainedSolver<double> solver;
  solver.setup(in.data, "bounds");
  EXPECT_EQ(solver.path(), ConstraintPath::Dense);
}

// One solve per fresh solver (cold), every combination, many random instances.
TEST(SoftBox, SameOptimumAsTheSlackQpOnRandomInstances) {
  std::mt19937 gen(11);
  int checked = 0, violated = 0, unreachable_violated = 0, unconstrained = 0;
  for (int rep = 0; rep < 40; ++rep)
    for (Hard h : {Hard::None, Hard::Moves, Hard::Inputs})
      for (Band band : {Band::Inactive, Band::Active, Band::Unreachable})
        for (bool ps : {false, true}) {
          const Instance in = random_instance(gen, h, band, ps);
          const Reference ref = reference(in);
          dmpc::detail::ConstrainedSolver<double> solver;
          solver.setup(in.data, "bounds");
          ASSERT_EQ(solver.path(), ConstraintPath::SoftBox);
          Vec theta = in.theta_unc;
          const auto r = solver.solve(theta, in.u_prev, in.y_free);
          const std::string what = std::string(name(h)) + "/" + name(band) +
                                   (ps ? "/planning_set" : "") + " #" + std::to_string(rep);
          expect_same_optimum(in, theta, r, ref, what);
          ++checked;
          violated += r.status == dmpc::StepStatus::SoftViolated;
          unconstrained += (theta - in.theta_unc).norm() < 1e-12;
          if (band == Band::Unreachable)
            unreachable_violated += r.status == dmpc::StepStatus::SoftViolated;
        }
  EXPECT_EQ(checked, 40 * 18);
  EXPECT_GT(unreachable_violated, 40 * 6 / 2);  // most unreachable bands: no plan meets them
  EXPECT_GT(violated, unreachable_violated);    // and some of the others
  EXPECT_GT(unconstrained, 0);
}

// A sequence on one solver: the data drift from sample to sample (the warm start carries the
// working set over, shifted) and jump now and then (the warm start is then wrong).
TEST(SoftBox, SameOptimumAlongWarmStartedSequences) {
  std::mt19937 gen(5);
  std::normal_distribution<double> normal;
  for (int seq = 0; seq < 12; ++seq)
    for (Hard h : {Hard::None, Hard::Moves, Hard::Inputs})
      for (bool ps : {false, true}) {
        Instance in = random_instance(gen, h, Band::Active, ps);
        dmpc::detail::ConstrainedSolver<double> solver;
        solver.setup(in.data, "bounds");
        const Vec y0 = in.y_free, t0 = in.theta_unc;
        for (int k = 0; k < 30; ++k) {
          const double phase = 0.3 * k;
          in.y_free = y0 * std::cos(phase) + Vec::Constant(y0.size(), std::sin(phase));
          in.theta_unc = t0 * std::cos(0.7 * phase);
          if (k % 11 == 10)
            in.y_free = Vec::NullaryExpr(y0.size(), [&]() { return 3 * normal(gen); });
          if (k == 20) solver.reset();
          for (Index c = 0; c < in.data.nu; ++c)
            in.u_prev(c) = 0.5 * std::sin(0.2 * k + static_cast<double>(c));
          const Reference ref = reference(in);
          Vec theta = in.theta_unc;
          const auto r = solver.solve(theta, in.u_prev, in.y_free);
          expect_same_optimum(in, theta, r, ref,
                              std::string(name(h)) + (ps ? "/planning_set" : "") + " seq " +
                                  std::to_string(seq) + " k " + std::to_string(k));
        }
      }
}

}  // namespace
