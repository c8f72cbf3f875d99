// QP solvers: KKT conditions checked by the test itself, brute-force active-set enumeration,
// unconstrained minimiser, infeasibility, limits, validation, float, warm start, no allocation.
#include <dmpc/solvers/active_set.hpp>
#include <dmpc/solvers/qp.hpp>

#include <Eigen/Cholesky>
#include <Eigen/LU>
#include <Eigen/QR>
#include <gtest/gtest.h>

#include <algorithm>
#include <atomic>
#include <cstdlib>
#include <functional>
#include <limits>
#include <random>
#include <string>
#include <utility>
#include <vector>

#include "support/alloc_counter.hpp"
#include "support/box_qp_inputs.hpp"
#include "support/expect_field.hpp"

namespace {

using dmpc::Index;
using dmpc::QpStatus;
using Mat = dmpc::Matrix<double>;
using Vec = dmpc::Vector<double>;
const double kInf = std::numeric_limits<double>::infinity();

// ---------------------------------------------------------------------------------------------
// Problem generation.

struct Problem {
  Mat H, G;
  Vec f, lower, upper;
};

Mat random_matrix(Index r, Index c, std::mt19937& gen) {
  std::normal_distribution<double> n(0.0, 1.0);
  Mat m(r, c);
  for (Index j = 0; j < c; ++j)
    for (Index i = 0; i < r; ++i) m(i, j) = n(gen);
  return m;
}

// Strongly convex: lambda_min(H) >= 0.1.
Mat random_spd(Index n, std::mt19937& gen) {
  const Mat A = random_matrix(n, n, gen);
  return A * A.transpose() / double(n) + 0.1 * Mat::Identity(n, n);
}

double uniform(std::mt19937& gen, double a, double b) {
  return std::uniform_real_distribution<double>(a, b)(gen);
}

// Random row bounds around centre c: two-sided, lower only, upper only or (if allowed) equality.
void random_bounds(const Vec& c, bool allow_equality, std::mt19937& gen, Vec& lower, Vec& upper) {
  lower.resize(c.size());
  upper.resize(c.size());
  for (Index i = 0; i < c.size(); ++i) {
    const int kind = std::uniform_int_distribution<int>(0, allow_equality ? 9 : 8)(gen);
    lower[i] = c[i] - uniform(gen, 0.0, 1.0);
    upper[i] = c[i] + uniform(gen, 0.0, 1.0);
    if (kind <= 1) lower[i] = -kInf;
    if (kind == 2 || kind == 3) upper[i] = kInf;
    if (kind == 9) lower[i] = upper[i] = c[i];
  }
}

// Box problem (G = I), bounds around a random point so many are active.
Problem random_box(Index n, std::mt19937& gen) {
  Problem p;
  p.H = random_spd(n, gen);
  p.G = Mat::Identity(n, n);
  p.f = 3.0 * random_matrix(n, 1, gen);
  random_bounds(random_matrix(n, 1, gen), false, gen, p.lower, p.upper);
  return p;
}

// General problem, feasible by construction (bounds around G z0), with some equality rows.
Problem random_general(Index n, Index m, std::mt19937& gen, bool equalities = true) {
  Problem p;
  p.H = random_spd(n, gen);
  p.G = random_matrix(m, n, gen);
  p.f = 5.0 * random_matrix(n, 1, gen);
  const Vec z0 = random_matrix(n, 1, gen);
  random_bounds(p.G * z0, false, gen, p.lower, p.upper);
  if (equalities)  // at most n/3 equality rows keeps them independent (generic G)
    for (Index i = 0; i < n / 3; ++i) p.lower[i] = p.upper[i] = p.G.row(i).dot(z0);
  return p;
}

// ---------------------------------------------------------------------------------------------
// Independent checks.

// KKT for min 0.5 z'Hz + f'z s.t. lower <= G z <= upper, with H z + f + G' lambda = 0,
// lambda <= 0 at a lower bound, >= 0 at an upper bound. Tolerance relative to the data scale.
::testing::AssertionResult kkt_holds(const Problem& p, const Vec& z, const Vec& lambda,
                                     double tol) {
  const Vec Gz = p.G * z;
  const double scale = 1.0 + p.f.lpNorm<Eigen::Infinity>() +
                       p.H.lpNorm<Eigen::Infinity>() * z.lpNorm<Eigen::Infinity>();
  const double stat = (p.H * z + p.f + p.G.transpose() * lambda).lpNorm<Eigen::Infinity>();
  if (!(stat <= tol * scale))
    return ::testing::AssertionFailure() << "stationarity residual " << stat;
  for (Index i = 0; i < p.G.rows(); ++i) {
    const double lo = p.lower[i], up = p.upper[i], gz = Gz[i], li = lambda[i];
    if (!(gz >= lo - tol * (1 + std::abs(lo)) && gz <= up + tol * (1 + std::abs(up))))
      return ::testing::AssertionFailure()
             << "row " << i << " infeasible: " << lo << " <= " << gz << " <= " << up;
    const double lneg = std::max(-li, 0.0), lpos = std::max(li, 0.0);
    // dual feasibility: no multiplier pushes against a missing bound
    if (lo == -kInf && lneg > tol * scale)
      return ::testing::AssertionFailure() << "row " << i << ": lambda " << li << " < 0, no lower";
    if (up == kInf && lpos > tol * scale)
      return ::testing::AssertionFailure() << "row " << i << ": lambda " << li << " > 0, no upper";
    // complementarity
    const double slack_scale = tol * scale * (1 + std::abs(gz));
    if (lo > -kInf && lneg * (gz - lo) > slack_scale)
      return ::testing::AssertionFailure()
             << "row " << i << ": lower complementarity " << lneg * (gz - lo);
    if (up < kInf && lpos * (up - gz) > slack_scale)
      return ::testing::AssertionFailure()
             << "row " << i << ": upper complementarity " << lpos * (up - gz);
  }
  return ::testing::AssertionSuccess();
}

// Box KKT: the multipliers of z_i bounds are forced, lambda = -(H z + f).
::testing::AssertionResult box_kkt_holds(const Problem& p, const Vec& z, double tol) {
  return kkt_holds(p, z, -(p.H * z + p.f), tol);
}

double objective(const Problem& p, const Vec& z) { return 0.5 * z.dot(p.H * z) + p.f.dot(z); }

// Brute force: for every choice (inactive / at lower / at upper) per row solve the equality
// constrained QP through its KKT system; the optimum is the feasible candidate with the lowest
// objective (it is the minimiser on some linearly independent subset of its active rows).
// Returns false when no candidate is feasible, i.e. the problem is infeasible.
bool brute_force(const Problem& p, Vec& best) {
  const Index n = p.H.rows(), m = p.G.rows();
  Index combos = 1;
  for (Index i = 0; i < m; ++i) combos *= 3;
  double best_obj = kInf;
  for (Index code = 0; code < combos; ++code) {
    Mat A(m, n);
    Vec b(m);
    Index k = 0, c = code;
    bool valid = true;
    for (Index i = 0; i < m; ++i, c /= 3) {
      const int choice = int(c % 3);
      if (choice == 0) continue;
      const double bound = choice == 1 ? p.lower[i] : p.upper[i];
      if (!std::isfinite(bound) || (choice == 2 && p.lower[i] == p.upper[i])) {
        valid = false;
        break;
      }
      A.row(k) = p.G.row(i);
      b[k++] = bound;
    }
    if (!valid || k > n) continue;
    Mat K = Mat::Zero(n + k, n + k);
    K.topLeftCorner(n, n) = p.H;
    K.topRightCorner(n, k) = A.topRows(k).transpose();
    K.bottomLeftCorner(k, n) = A.topRows(k);
    Vec rhs(n + k);
    rhs << -p.f, b.head(k);
    Eigen::FullPivLU<Mat> lu(K);
    if (lu.rank() < n + k) continue;
    const Vec z = lu.solve(rhs).head(n);
    const Vec Gz = p.G * z;
    bool feasible = true;
    for (Index i = 0; i < m; ++i)
      if (Gz[i] < p.lower[i] - 1e-9 * (1 + std::abs(p.lower[i])) ||
          Gz[i] > p.upper[i] + 1e-9 * (1 + std::abs(p.upper[i])))
        feasible = false;
    if (!feasible) continue;
    const double obj = objective(p, z);
    if (obj < best_obj) {
      best_obj = obj;
      best = z;
    }
  }
  return best_obj < kInf;
}

dmpc::BoxQpSettings<double> box_settings(double tol = 1e-11, Index iters = 200000) {
  dmpc::BoxQpSettings<double> s;
  s.tolerance = tol;
  s.max_iterations = iters;
  return s;
}

using dmpc_test::expect_field;

// ---------------------------------------------------------------------------------------------

TEST(QpStatus, ToString) {
  EXPECT_STREQ(dmpc::to_string(QpStatus::Solved), "Solved");
  EXPECT_STREQ(dmpc::to_string(QpStatus::IterationLimit), "IterationLimit");
  EXPECT_STREQ(dmpc::to_string(QpStatus::Infeasible), "Infeasible");
  EXPECT_STREQ(dmpc::to_string(QpStatus::NumericalFailure), "NumericalFailure");
}

TEST(BoxQp, SetupComputesSpectrumAndMomentum) {
  Mat H = Mat::Zero(3, 3);
  H.diagonal() << 4.0, 1.0, 9.0;
  dmpc::BoxQpSolver<double> s(H);
  EXPECT_DOUBLE_EQ(s.lipschitz(), 9.0);
  EXPECT_DOUBLE_EQ(s.strong_convexity(), 1.0);
  EXPECT_DOUBLE_EQ(s.momentum(), (3.0 - 1.0) / (3.0 + 1.0));
}

// Random strongly convex box QPs: KKT (stationarity, feasibility, signs, complementarity).
TEST(BoxQp, RandomProblemsMeetKkt) {
  std::mt19937 gen(11);
  for (int trial = 0; trial < 30; ++trial) {
    const Index n = 2 + trial % 19;
    const Problem p = random_box(n, gen);
    dmpc::BoxQpSolver<double> solver(p.H, box_settings());
    Vec z = Vec::Zero(n);
    const auto r = solver.solve(p.f, p.lower, p.upper, z);
    ASSERT_EQ(r.status, QpStatus::Solved) << "trial " << trial;
    EXPECT_TRUE(box_kkt_holds(p, z, 1e-8)) << "trial " << trial;
    EXPECT_EQ(r.primal_residual, 0.0);
    EXPECT_NEAR(r.objective, objective(p, z), 1e-9 * (1 + std::abs(r.objective)));
  }
}

// Random general QPs with equality, one-sided and two-sided rows: KKT with the solver's
// multipliers, in the documented sign convention.
TEST(DenseQp, RandomProblemsMeetKkt) {
  std::mt19937 gen(12);
  for (int trial = 0; trial < 30; ++trial) {
    const Index n = 3 + trial % 13, m = 2 * n + trial % 5;
    const Problem p = random_general(n, m, gen);
    dmpc::DenseQpSolver<double> solver(p.H, p.G);
    Vec z(n);
    const auto r = solver.solve(p.f, p.lower, p.upper, z);
    ASSERT_EQ(r.status, QpStatus::Solved) << "trial " << trial;
    EXPECT_TRUE(kkt_holds(p, z, solver.multipliers(), 1e-9)) << "trial " << trial;
    const Vec& lam = solver.multipliers();
    EXPECT_NEAR(r.dual_residual, (p.H * z + p.f + p.G.transpose() * lam).lpNorm<Eigen::Infinity>(),
                1e-12);
    EXPECT_LE(r.primal_residual, 1e-9);
    EXPECT_NEAR(r.objective, objective(p, z), 1e-9 * (1 + std::abs(r.objective)));
  }
}

// A small general QP for enumeration: random H, G (m x n) and f, bounds around a random
// point (equalities allowed when m <= n), so some are infeasible by chance.
Problem tiny_general(Index n, Index m, std::mt19937& gen) {
  Problem p;
  p.H = random_spd(n, gen);
  p.G = random_matrix(m, n, gen);
  p.f = 3.0 * random_matrix(n, 1, gen);
  random_bounds(random_matrix(m, 1, gen), m <= n, gen, p.lower, p.upper);
  return p;
}

// n <= 4, up to 5 rows (some infeasible by chance): optimum and feasibility match enumeration.
TEST(DenseQp, TinyProblemsMatchBruteForce) {
  std::mt19937 gen(13);
  int infeasible = 0, solved = 0;
  for (int trial = 0; trial < 300; ++trial) {
    const Index n = 1 + trial % 4, m = 1 + (trial / 4) % 5;
    const Problem p = tiny_general(n, m, gen);
    Vec expected;
    const bool feasible = brute_force(p, expected);
    dmpc::DenseQpSolver<double> solver(p.H, p.G);
    Vec z(n);
    const auto r = solver.solve(p.f, p.lower, p.upper, z);
    ASSERT_TRUE(z.allFinite());
    if (!feasible) {
      EXPECT_EQ(r.status, QpStatus::Infeasible) << "trial " << trial;
      ++infeasible;
      continue;
    }
    ASSERT_EQ(r.status, QpStatus::Solved) << "trial " << trial;
    EXPECT_LE((z - expected).lpNorm<Eigen::Infinity>(), 1e-8 * (1 + expected.norm()))
        << "trial " << trial;
    EXPECT_TRUE(kkt_holds(p, z, solver.multipliers(), 1e-9)) << "trial " << trial;
    ++solved;
  }
  EXPECT_GT(infeasible, 5);  // the set exercises both outcomes
  EXPECT_GT(solved, 150);
}

// Repeated rows (the same direction twice with other bounds, duplicated equalities): the
// active set must stay linearly independent and the optimum still matches enumeration.
// Trial `trial` of the repeated-rows problems: G = [G0; G0] (m0 rows twice, n variables)
// with independent bounds for the two copies; every fourth trial the first row is a
// duplicated equality, and with `equal_copies` the trials 1 mod 4 make every second copy an
// equality.
Problem repeated_rows_problem(std::mt19937& gen, int trial, bool equal_copies) {
  const Index n = 2 + trial % 3, m0 = 1 + trial % 3;
  Problem p;
  p.H = random_spd(n, gen);
  p.f = 3.0 * random_matrix(n, 1, gen);
  const Mat G0 = random_matrix(m0, n, gen);
  p.G.resize(2 * m0, n);
  p.G << G0, G0;
  const Vec z0 = random_matrix(n, 1, gen);
  const Vec c = G0 * z0;
  Vec l1, u1, l2, u2;
  random_bounds(c, false, gen, l1, u1);
  random_bounds(c, false, gen, l2, u2);
  if (trial % 4 == 0) l1[0] = u1[0] = l2[0] = u2[0] = c[0];  // duplicated equality
  if (equal_copies && trial % 4 == 1) l2 = u2 = c;           // every copy an equality
  p.lower.resize(2 * m0);
  p.upper.resize(2 * m0);
  p.lower << l1, l2;
  p.upper << u1, u2;
  return p;
}

TEST(DenseQp, RepeatedRowsMatchBruteForce) {
  std::mt19937 gen(14);
  for (int trial = 0; trial < 100; ++trial) {
    const Problem p = repeated_rows_problem(gen, trial, false);
    const Index n = p.H.rows();
    Vec expected;
    ASSERT_TRUE(brute_force(p, expected));
    dmpc::DenseQpSolver<double> solver(p.H, p.G);
    Vec z(n);
    const auto r = solver.solve(p.f, p.lower, p.upper, z);
    ASSERT_EQ(r.status, QpStatus::Solved) << "trial " << trial;
    EXPECT_LE((z - expected).lpNorm<Eigen::Infinity>(), 1e-8 * (1 + expected.norm()))
        << "trial " << trial;
    EXPECT_TRUE(kkt_holds(p, z, solver.multipliers(), 1e-9)) << "trial " << trial;
  }
}

TEST(BoxQp, TinyProblemsMatchBruteForce) {
  std::mt19937 gen(15);
  for (int trial = 0; trial < 200; ++trial) {
    const Index n = 1 + trial % 4;
    Problem p = random_box(n, gen);
    if (trial % 5 == 0) p.lower[0] = p.upper[0] = 0.3;  // a fixed variable
    Vec expected;
    ASSERT_TRUE(brute_force(p, expected));
    dmpc::BoxQpSolver<double> solver(p.H, box_settings());
    Vec z = Vec::Zero(n);
    const auto r = solver.solve(p.f, p.lower, p.upper, z);
    ASSERT_EQ(r.status, QpStatus::Solved) << "trial " << trial;
    EXPECT_LE((z - expected).lpNorm<Eigen::Infinity>(), 1e-8 * (1 + expected.norm()))
        << "trial " << trial;
  }
}

// Bounds that are infinite or far away: both return -H^{-1} f.
TEST(QpSolvers, InactiveBoundsGiveUnconstrainedMinimiser) {
  std::mt19937 gen(16);
  const Index n = 7;
  const Mat H = random_spd(n, gen);
  const Vec f = random_matrix(n, 1, gen);
  const Vec expected = -H.llt().solve(f);
  Vec lower = Vec::Constant(n, -1e6), upper = Vec::Constant(n, 1e6);
  lower[2] = -kInf;
  upper[4] = kInf;

  dmpc::BoxQpSolver<double> box(H, box_settings());
  Vec z = Vec::Zero(n);
  EXPECT_EQ(box.solve(f, lower, upper, z).status, QpStatus::Solved);
  EXPECT_LE((z - expected).lpNorm<Eigen::Infinity>(), 1e-9);

  const Mat G = random_matrix(5, n, gen);
  dmpc::DenseQpSolver<double> dense(H, G);
  const auto r = dense.solve(f, Vec::Constant(5, -1e6), Vec::Constant(5, kInf), z);
  EXPECT_EQ(r.status, QpStatus::Solved);
  EXPECT_EQ(r.iterations, 0);
  EXPECT_LE((z - expected).lpNorm<Eigen::Infinity>(), 1e-12);
  EXPECT_TRUE(dense.multipliers().isZero());

  dmpc::DenseQpSolver<double> none(H, Mat(0, n));  // no constraints at all
  EXPECT_EQ(none.solve(f, Vec(0), Vec(0), z).status, QpStatus::Solved);
  EXPECT_LE((z - expected).lpNorm<Eigen::Infinity>(), 1e-12);
}

TEST(QpSolvers, BoxAndDenseAgreeOnBoxProblems) {
  std::mt19937 gen(17);
  for (int trial = 0; trial < 20; ++trial) {
    const Index n = 3 + trial;
    const Problem p = random_box(n, gen);
    dmpc::BoxQpSolver<double> box(p.H, box_settings());
    dmpc::DenseQpSolver<double> dense(p.H, Mat::Identity(n, n));
    Vec zb = Vec::Zero(n), zd(n);
    ASSERT_EQ(box.solve(p.f, p.lower, p.upper, zb).status, QpStatus::Solved);
    ASSERT_EQ(dense.solve(p.f, p.lower, p.upper, zd).status, QpStatus::Solved);
    EXPECT_LE((zb - zd).lpNorm<Eigen::Infinity>(), 1e-8 * (1 + zd.norm())) << "trial " << trial;
    // Box multipliers are forced: -(H z + f) must equal the dense solver's lambda.
    EXPECT_LE((-(p.H * zd + p.f) - dense.multipliers()).lpNorm<Eigen::Infinity>(), 1e-9);
  }
}

TEST(DenseQp, InfeasibleConstraintsAreDetected) {
  const Mat H = Mat::Identity(2, 2);
  const Vec f = Vec::Zero(2);
  Vec z(2);
  {  // z1 + z2 >= 3 and z1 + z2 <= 1
    Mat G(2, 2);
    G << 1, 1, 1, 1;
    dmpc::DenseQpSolver<double> s(H, G);
    const auto r = s.solve(f, Vec((Vec(2) << 3, -kInf).finished()),
                           Vec((Vec(2) << kInf, 1).finished()), z);
    EXPECT_EQ(r.status, QpStatus::Infeasible);
    EXPECT_TRUE(z.allFinite());
    EXPECT_FALSE(std::isnan(r.primal_residual) || std::isnan(r.dual_residual) ||
                 std::isnan(r.objective));
  }
  {  // z1 >= 1, z2 >= 1, z1 + z2 <= 1
    Mat G(3, 2);
    G << 1, 0, 0, 1, 1, 1;
    dmpc::DenseQpSolver<double> s(H, G);
    const auto r = s.solve(f, Vec((Vec(3) << 1, 1, -kInf).finished()),
                           Vec((Vec(3) << kInf, kInf, 1).finished()), z);
    EXPECT_EQ(r.status, QpStatus::Infeasible);
    EXPECT_TRUE(z.allFinite());
  }
  {  // inconsistent equalities z1 = 1 and z1 = 2
    Mat G(2, 2);
    G << 1, 0, 1, 0;
    dmpc::DenseQpSolver<double> s(H, G);
    const Vec b = (Vec(2) << 1, 2).finished();
    EXPECT_EQ(s.solve(f, b, b, z).status, QpStatus::Infeasible);
    EXPECT_TRUE(z.allFinite());
  }
}

TEST(BoxQp, IterationLimitIsReported) {
  const Index n = 6;
  Mat H = Mat::Zero(n, n);
  for (Index i = 0; i < n; ++i) H(i, i) = std::pow(10.0, double(i) - 2);  // kappa = 1e5
  const Vec f = Vec::Ones(n);
  dmpc::BoxQpSolver<double> s(H, box_settings(1e-10, 5));
  Vec z = Vec::Zero(n);
  const auto r = s.solve(f, Vec::Constant(n, -kInf), Vec::Constant(n, kInf), z);
  EXPECT_EQ(r.status, QpStatus::IterationLimit);
  EXPECT_EQ(r.iterations, 5);
  EXPECT_TRUE(z.allFinite());
  EXPECT_GT(r.dual_residual, 1e-10);
}

TEST(DenseQp, IterationLimitIsReported) {
  // min 0.5 |z - c|^2 s.t. z <= 0 with c > 0: three constraints must be added.
  const Mat H = Mat::Identity(3, 3);
  const Vec f = -Vec::Ones(3);
  dmpc::DenseQpSettings<double> st;
  st.max_iterations = 2;
  dmpc::DenseQpSolver<double> s(H, Mat::Identity(3, 3), st);
  Vec z(3);
  const auto r = s.solve(f, Vec::Constant(3, -kInf), Vec::Zero(3), z);
  EXPECT_EQ(r.status, QpStatus::IterationLimit);
  EXPECT_EQ(r.iterations, 2);
  EXPECT_TRUE(z.allFinite());
  st.max_iterations = 3;
  s.setup(H, Mat::Identity(3, 3), st);
  const auto r3 = s.solve(f, Vec::Constant(3, -kInf), Vec::Zero(3), z);
  EXPECT_EQ(r3.status, QpStatus::Solved);
  EXPECT_LE(z.lpNorm<Eigen::Infinity>(), 1e-15);
  EXPECT_LE((s.multipliers() - Vec::Ones(3)).lpNorm<Eigen::Infinity>(), 1e-15);
}

TEST(BoxQp, BadInputNamesTheField) {
  const Mat H = Mat::Identity(3, 3);
  const Vec f = Vec::Zero(3), lo = -Vec::Ones(3), up = Vec::Ones(3);
  auto setup = [](const Mat& h, dmpc::BoxQpSettings<double> st = {}) {
    dmpc::BoxQpSolver<double> s;
    s.setup(h, st);
  };
  dmpc_test::expect_bad_hessians_named([&](const Mat& h) { setup(h); });
  dmpc::BoxQpSettings<double> st;
  st.tolerance = 0;
  expect_field([&] { setup(H, st); }, "settings.tolerance");
  st.tolerance = -1e-6;
  expect_field([&] { setup(H, st); }, "settings.tolerance");
  st.tolerance = std::nan("");
  expect_field([&] { setup(H, st); }, "settings.tolerance");
  st = {};
  st.max_iterations = 0;
  expect_field([&] { setup(H, st); }, "settings.max_iterations");

  dmpc::BoxQpSolver<double> s(H);
  Vec z = Vec::Zero(3);
  dmpc_test::expect_bad_box_solves_named(
      [&](const Vec& f_, const Vec& lo_, const Vec& up_, Vec& z_) { s.solve(f_, lo_, up_, z_); });

  dmpc::BoxQpSolver<double> empty;
  EXPECT_THROW(empty.solve(f, lo, up, z), std::logic_error);
}

TEST(DenseQp, BadInputNamesTheField) {
  const Mat H = Mat::Identity(2, 2), G = Mat::Identity(2, 2);
  auto setup = [](const Mat& h, const Mat& g, dmpc::DenseQpSettings<double> st = {}) {
    dmpc::DenseQpSolver<double> s;
    s.setup(h, g, st);
  };
  expect_field([&] { setup(Mat(2, 3), G); }, "H");
  expect_field([&] { setup((Mat(2, 2) << 1, 0.1, 0, 1).finished(), G); }, "H");
  expect_field([&] { setup((Mat(2, 2) << 1, 2, 2, 1).finished(), G); }, "H");  // indefinite
  expect_field([&] { setup(H, Mat(2, 3)); }, "G");
  expect_field([&] { setup(H, (Mat(1, 2) << 1, std::nan("")).finished()); }, "G");
  dmpc::DenseQpSettings<double> st;
  st.tolerance = -1;
  expect_field([&] { setup(H, G, st); }, "settings.tolerance");
  st = {};
  st.max_iterations = -3;
  expect_field([&] { setup(H, G, st); }, "settings.max_iterations");

  dmpc::DenseQpSolver<double> s(H, G);
  Vec z(2);
  const Vec f = Vec::Zero(2), lo = -Vec::Ones(2), up = Vec::Ones(2);
  expect_field([&] { s.solve(Vec::Zero(3), lo, up, z); }, "f");
  expect_field([&] { s.solve(Vec::Constant(2, kInf), lo, up, z); }, "f");
  expect_field([&] { s.solve(f, Vec::Zero(1), up, z); }, "lower");
  expect_field([&] { s.solve(f, (Vec(2) << std::nan(""), 0).finished(), up, z); }, "lower[0]");
  expect_field([&] { s.solve(f, lo, (Vec(2) << 1, -2).finished(), z); }, "lower[1]");
  Vec z_long(3);
  expect_field([&] { s.solve(f, lo, up, z_long); }, "z");
}

// The float instantiation against a double brute-force reference.
TEST(QpSolvers, FloatInstantiationSolvesSmallProblems) {
  std::mt19937 gen(18);
  using VecF = dmpc::Vector<float>;
  for (int trial = 0; trial < 10; ++trial) {
    Problem p = random_general(4, 5, gen, false);
    p.H += Mat::Identity(4, 4);  // better conditioned for single precision
    Vec expected;
    ASSERT_TRUE(brute_force(p, expected));
    const double tol = 2e-4 * (1 + expected.norm());

    dmpc::DenseQpSolver<float> dense(p.H.cast<float>(), p.G.cast<float>());
    VecF z(4);
    ASSERT_EQ(
        dense.solve(p.f.cast<float>(), p.lower.cast<float>(), p.upper.cast<float>(), z).status,
        QpStatus::Solved);
    EXPECT_LE((z.cast<double>() - expected).lpNorm<Eigen::Infinity>(), tol) << trial;

    Problem b = random_box(4, gen);
    b.H += Mat::Identity(4, 4);
    ASSERT_TRUE(brute_force(b, expected));
    dmpc::BoxQpSettings<float> st;
    st.tolerance = 1e-5f;
    dmpc::BoxQpSolver<float> box(b.H.cast<float>(), st);
    z.setZero();
    ASSERT_EQ(box.solve(b.f.cast<float>(), b.lower.cast<float>(), b.upper.cast<float>(), z).status,
              QpStatus::Solved);
    EXPECT_LE((z.cast<double>() - expected).lpNorm<Eigen::Infinity>(), 2e-4 * (1 + expected.norm()))
        << trial;
  }
}

TEST(BoxQp, WarmStartFromSolutionTakesAtMostTwoIterations) {
  std::mt19937 gen(19);
  const Problem p = random_box(12, gen);
  dmpc::BoxQpSolver<double> s(p.H, box_settings(1e-9));
  Vec z = Vec::Zero(12);
  const auto cold = s.solve(p.f, p.lower, p.upper, z);
  ASSERT_EQ(cold.status, QpStatus::Solved);
  EXPECT_GT(cold.iterations, 10);
  const Vec first = z;
  const auto warm = s.solve(p.f, p.lower, p.upper, z);
  EXPECT_EQ(warm.status, QpStatus::Solved);
  EXPECT_LE(warm.iterations, 2);
  EXPECT_LE((z - first).lpNorm<Eigen::Infinity>(), 1e-9);
}

// Overflowing data: the status says so and the vector stays finite.
TEST(QpSolvers, NumericalFailureIsReportedNotNaN) {
  const Mat H = 1e-10 * Mat::Identity(2, 2);
  const Vec f = Vec::Constant(2, 1e300);  // -H^{-1} f overflows
  const Vec lo = Vec::Constant(2, -kInf), up = Vec::Constant(2, kInf);
  Vec z = Vec::Zero(2);
  dmpc::BoxQpSolver<double> box(H);
  const auto rb = box.solve(f, lo, up, z);
  EXPECT_EQ(rb.status, QpStatus::NumericalFailure);
  EXPECT_TRUE(z.allFinite());
  EXPECT_FALSE(std::isnan(rb.dual_residual) || std::isnan(rb.objective));
  dmpc::DenseQpSolver<double> dense(H, Mat::Identity(2, 2));
  const auto rd = dense.solve(f, lo, up, z);
  EXPECT_EQ(rd.status, QpStatus::NumericalFailure);
  EXPECT_TRUE(z.allFinite());
  EXPECT_FALSE(std::isnan(rd.dual_residual) || std::isnan(rd.objective) ||
               std::isnan(rd.primal_residual));
}

TEST(QpSolvers, SolveDoesNotAllocateAfterSetup) {
#if !DMPC_COUNT_ALLOCATIONS
  GTEST_SKIP() << "malloc cannot be interposed in this build (sanitizer or non-glibc)";
#else
  std::mt19937 gen(20);
  const Problem p = random_general(10, 25, gen);
  const Problem b = random_box(10, gen);
  dmpc::DenseQpSolver<double> dense(p.H, p.G);
  dmpc::BoxQpSolver<double> box(b.H, box_settings());
  dmpc::DenseQpSolver<float> densef(p.H.cast<float>(), p.G.cast<float>());
  const dmpc::Vector<float> ff = p.f.cast<float>(), lf = p.lower.cast<float>(),
                            uf = p.upper.cast<float>();
  Vec zd(10), zb = Vec::Zero(10);
  dmpc::Vector<float> zf(10);
  dmpc_test::AllocationWindow window;
  const auto rd = dense.solve(p.f, p.lower, p.upper, zd);
  const auto rb = box.solve(b.f, b.lower, b.upper, zb);
  const auto rf = densef.solve(ff, lf, uf, zf);
  EXPECT_EQ(window.stop(), 0);
  EXPECT_EQ(rd.status, QpStatus::Solved);
  EXPECT_GT(dense.active_set_size(), 0);
  EXPECT_EQ(rb.status, QpStatus::Solved);
  EXPECT_EQ(rf.status, QpStatus::Solved);
  // The counter itself works: a fresh vector is counted.
  dmpc_test::AllocationWindow counter_check;
  Vec tmp(1000);
  const long counted = counter_check.stop();
  tmp.setZero();
  volatile double sink = tmp.sum();
  (void)sink;
  EXPECT_GT(counted, 0);
#endif
}

}  // namespace

// ---------------------------------------------------------------------------------------------
// Warm-started Goldfarb-Idnani (issue 12 part 2): solve_warm keeps the factors of the previous
// active set, solve(..., warm) starts from the caller's rows. Every answer is checked by the KKT
// conditions and by enumeration or the cold solve, never by a recorded output.

namespace {

using dmpc::ActiveRow;

// Random rows and sides (rows distinct), some of them possibly wrong or infeasible.
std::vector<ActiveRow> random_rows(Index m, Index count, std::mt19937& gen) {
  std::vector<Index> rows(static_cast<size_t>(m));
  for (Index i = 0; i < m; ++i) rows[static_cast<size_t>(i)] = i;
  std::shuffle(rows.begin(), rows.end(), gen);
  std::vector<ActiveRow> w;
  for (Index k = 0; k < std::min(count, m); ++k)
    w.push_back({rows[static_cast<size_t>(k)], std::bernoulli_distribution(0.5)(gen)});
  return w;
}

// Every row, at the side of a finite bound (the "full" warm set: many more rows than n).
std::vector<ActiveRow> all_rows(const Problem& p) {
  std::vector<ActiveRow> w;
  for (Index i = 0; i < p.G.rows(); ++i) w.push_back({i, p.lower[i] == -kInf});
  return w;
}

// An MPC-like sequence: the linear term drifts and jumps (a set-point step every 15 samples),
// the bounds stay; solve_warm must equal the cold solver at each sample and meet KKT.
TEST(DenseQpWarm, SequencesMeetKktAndMatchTheColdSolve) {
  std::mt19937 gen(40);
  Index warm_total = 0, cold_total = 0;
  for (int seq = 0; seq < 8; ++seq) {
    const Index n = 4 + 3 * seq, m = 2 * n + seq;
    Problem p = random_general(n, m, gen, seq % 2 == 0);
    dmpc::DenseQpSolver<double> warm(p.H, p.G), cold(p.H, p.G);
    Vec zw(n), zc(n), target = 5.0 * random_matrix(n, 1, gen);
    for (int k = 0; k < 120; ++k) {
      if (k % 15 == 0) target = 5.0 * random_matrix(n, 1, gen);
      p.f = 0.8 * p.f + 0.2 * target + 0.05 * random_matrix(n, 1, gen);
      const auto rw = warm.solve_warm(p.f, p.lower, p.upper, zw);
      const auto rc = cold.solve(p.f, p.lower, p.upper, zc);
      ASSERT_EQ(rc.status, QpStatus::Solved);
      ASSERT_EQ(rw.status, QpStatus::Solved) << "sequence " << seq << " sample " << k;
      EXPECT_TRUE(kkt_holds(p, zw, warm.multipliers(), 1e-9)) << "sequence " << seq << " " << k;
      EXPECT_LE((zw - zc).lpNorm<Eigen::Infinity>(), 1e-9 * (1 + zc.norm()))
          << "sequence " << seq << " sample " << k;
      warm_total += rw.iterations;
      cold_total += rc.iterations;
    }
  }
  // The point of the warm start: fewer active-set changes over a sequence than cold starts.
  EXPECT_LT(warm_total, cold_total);
}

// Any warm set (right, wrong, empty, full, the previous problem's) gives the optimum of
// enumeration, or Infeasible exactly when enumeration finds no feasible point.
TEST(DenseQpWarm, AnyWarmSetMatchesBruteForce) {
  std::mt19937 gen(41);
  int infeasible = 0, solved = 0;
  for (int trial = 0; trial < 200; ++trial) {
    const Index n = 1 + trial % 4, m = 1 + (trial / 4) % 6;
    const Problem p = tiny_general(n, m, gen);
    Vec expected;
    const bool feasible = brute_force(p, expected);
    dmpc::DenseQpSolver<double> solver(p.H, p.G);
    Vec z(n);
    // The previous problem's active set (another f): what solve_warm keeps.
    const Vec f_other = 3.0 * random_matrix(n, 1, gen);
    solver.solve(f_other, p.lower, p.upper, z);
    std::vector<std::pair<std::string, int>> starts = {
        {"kept", 0}, {"empty", 1}, {"full", 2}, {"wrong", 3}, {"right", 4}};
    for (const auto& [name, kind] : starts) {
      dmpc::QpResult<double> r;
      if (kind == 0) {
        r = solver.solve_warm(p.f, p.lower, p.upper, z);
      } else if (kind == 4) {
        dmpc::DenseQpSolver<double> reference(p.H, p.G);
        reference.solve(p.f, p.lower, p.upper, z);
        r = solver.solve(p.f, p.lower, p.upper, z, reference.active_set());
      } else {
        const std::vector<ActiveRow> w = kind == 1   ? std::vector<ActiveRow>{}
                                         : kind == 2 ? all_rows(p)
                                                     : random_rows(m, 1 + trial % 3, gen);
        r = solver.solve(p.f, p.lower, p.upper, z, w);
      }
      ASSERT_TRUE(z.allFinite()) << name << " trial " << trial;
      if (!feasible) {
        EXPECT_EQ(r.status, QpStatus::Infeasible) << name << " trial " << trial;
        ++infeasible;
        continue;
      }
      ASSERT_EQ(r.status, QpStatus::Solved) << name << " trial " << trial;
      EXPECT_LE((z - expected).lpNorm<Eigen::Infinity>(), 1e-8 * (1 + expected.norm()))
          << name << " trial " << trial;
      EXPECT_TRUE(kkt_holds(p, z, solver.multipliers(), 1e-9)) << name << " trial " << trial;
      ++solved;
    }
  }
  EXPECT_GT(infeasible, 20);  // the set exercises both outcomes
  EXPECT_GT(solved, 500);
}

// Larger random problems from warm sets that mostly are wrong: KKT and the cold optimum.
TEST(DenseQpWarm, RandomWarmSetsOnLargerProblemsMeetKkt) {
  std::mt19937 gen(42);
  for (int trial = 0; trial < 30; ++trial) {
    const Index n = 5 + trial % 11, m = 2 * n + trial % 7;
    const Problem p = random_general(n, m, gen);
    dmpc::DenseQpSolver<double> solver(p.H, p.G), cold(p.H, p.G);
    Vec z(n), zc(n);
    ASSERT_EQ(cold.solve(p.f, p.lower, p.upper, zc).status, QpStatus::Solved);
    for (const Index count : {Index(0), n / 2, n, m}) {
      const auto r = solver.solve(p.f, p.lower, p.upper, z, random_rows(m, count, gen));
      ASSERT_EQ(r.status, QpStatus::Solved) << "trial " << trial << " count " << count;
      EXPECT_TRUE(kkt_holds(p, z, solver.multipliers(), 1e-9)) << "trial " << trial;
      EXPECT_LE((z - zc).lpNorm<Eigen::Infinity>(), 1e-9 * (1 + zc.norm())) << "trial " << trial;
      // The final active set is a right warm start: no change needed.
      const auto again = solver.solve_warm(p.f, p.lower, p.upper, z);
      EXPECT_EQ(again.status, QpStatus::Solved);
      EXPECT_EQ(again.iterations, 0) << "trial " << trial;
    }
  }
}

// Duplicated rows, duplicated equalities and equal bounds from full and random warm sets: the
// method terminates, keeps the active set independent, and matches enumeration.
TEST(DenseQpWarm, DegenerateAndDuplicatedRowsTerminate) {
  std::mt19937 gen(43);
  for (int trial = 0; trial < 100; ++trial) {
    const Problem p = repeated_rows_problem(gen, trial, true);
    const Index n = p.H.rows(), m0 = p.G.rows() / 2;
    Vec expected;
    ASSERT_TRUE(brute_force(p, expected));
    dmpc::DenseQpSolver<double> solver(p.H, p.G);
    Vec z(n);
    for (int start = 0; start < 3; ++start) {
      const auto r = start == 0 ? solver.solve(p.f, p.lower, p.upper, z, all_rows(p))
                     : start == 1
                         ? solver.solve(p.f, p.lower, p.upper, z, random_rows(2 * m0, n, gen))
                         : solver.solve_warm(-p.f, p.lower, p.upper, z);
      if (start == 2) continue;  // a different QP: only that it terminates
      ASSERT_EQ(r.status, QpStatus::Solved) << "trial " << trial << " start " << start;
      EXPECT_LE(solver.active_set_size(), n);
      EXPECT_LE((z - expected).lpNorm<Eigen::Infinity>(), 1e-8 * (1 + expected.norm()))
          << "trial " << trial << " start " << start;
      EXPECT_TRUE(kkt_holds(p, z, solver.multipliers(), 1e-9)) << "trial " << trial;
    }
    const auto r = solver.solve_warm(p.f, p.lower, p.upper, z);  // after the -f solve
    ASSERT_EQ(r.status, QpStatus::Solved) << "trial " << trial;
    EXPECT_LE((z - expected).lpNorm<Eigen::Infinity>(), 1e-8 * (1 + expected.norm()));
  }
}

// Infeasible problems are reported from a kept active set of a feasible problem (same rows,
// other bounds) and from a full warm set; the next feasible solve recovers.
TEST(DenseQpWarm, InfeasibilityIsDetectedFromWarmStarts) {
  const Mat H = Mat::Identity(2, 2);
  Mat G(3, 2);
  G << 1, 0, 0, 1, 1, 1;
  const Vec f = (Vec(2) << -2, -2).finished();
  const Vec lo_ok = (Vec(3) << 0, 0, -kInf).finished(), up_ok = (Vec(3) << 1, 1, 1.5).finished();
  const Vec lo_bad = (Vec(3) << 1, 1, -kInf).finished(),
            up_bad = (Vec(3) << kInf, kInf, 1).finished();
  dmpc::DenseQpSolver<double> s(H, G);
  Vec z(2);
  ASSERT_EQ(s.solve(f, lo_ok, up_ok, z).status, QpStatus::Solved);
  EXPECT_GT(s.active_set_size(), 0);
  const auto r = s.solve_warm(f, lo_bad, up_bad, z);
  EXPECT_EQ(r.status, QpStatus::Infeasible);
  EXPECT_TRUE(z.allFinite());
  EXPECT_EQ(s.solve(f, lo_bad, up_bad, z, {{0, false}, {1, false}, {2, true}}).status,
            QpStatus::Infeasible);
  // Back to the feasible bounds from the state the infeasible solve left: z = (0.75, 0.75).
  ASSERT_EQ(s.solve_warm(f, lo_ok, up_ok, z).status, QpStatus::Solved);
  EXPECT_NEAR(z[0], 0.75, 1e-12);
  EXPECT_NEAR(z[1], 0.75, 1e-12);
  // Inconsistent equalities z1 = 1 and z1 = 2 listed as the warm set.
  Mat G2(2, 2);
  G2 << 1, 0, 1, 0;
  dmpc::DenseQpSolver<double> s2(H, G2);
  const Vec b = (Vec(2) << 1, 2).finished();
  EXPECT_EQ(s2.solve(f, b, b, z, {{1, true}, {0, false}}).status, QpStatus::Infeasible);
}

TEST(DenseQpWarm, BadWarmSetNamesTheField) {
  std::mt19937 gen(44);
  const Problem p = random_general(4, 6, gen);
  dmpc::DenseQpSolver<double> s(p.H, p.G);
  Vec z(4);
  expect_field([&] { s.solve(p.f, p.lower, p.upper, z, {{6, false}}); }, "warm");
  expect_field([&] { s.solve(p.f, p.lower, p.upper, z, {{-1, false}}); }, "warm");
  expect_field([&] { s.solve(p.f, p.lower, p.upper, z, {{2, false}, {2, true}}); }, "warm");
  expect_field([&] { s.solve_warm(Vec(3), p.lower, p.upper, z); }, "f");
  expect_field([&] { s.solve_warm(p.f, Vec(5), p.upper, z); }, "lower");
  // After the rejected calls the solver still gives the optimum (checked by KKT).
  ASSERT_EQ(s.solve_warm(p.f, p.lower, p.upper, z).status, QpStatus::Solved);
  EXPECT_TRUE(kkt_holds(p, z, s.multipliers(), 1e-9));
  dmpc::DenseQpSolver<double> unset;
  EXPECT_THROW(unset.solve_warm(p.f, p.lower, p.upper, z), std::logic_error);
}

// reset_warm_start() makes the next solve_warm a cold one: the same iteration count as solve().
TEST(DenseQpWarm, ResetGivesTheColdPath) {
  std::mt19937 gen(45);
  const Problem p = random_general(8, 20, gen);
  dmpc::DenseQpSolver<double> s(p.H, p.G), cold(p.H, p.G);
  Vec z(8), zc(8);
  s.solve_warm(-p.f, p.lower, p.upper, z);
  s.reset_warm_start();
  const auto r = s.solve_warm(p.f, p.lower, p.upper, z);
  const auto rc = cold.solve(p.f, p.lower, p.upper, zc);
  EXPECT_EQ(r.iterations, rc.iterations);
  EXPECT_EQ((z - zc).lpNorm<Eigen::Infinity>(), 0.0);  // the same arithmetic
}

TEST(DenseQpWarm, FloatWarmSolvesMeetKkt) {
  std::mt19937 gen(46);
  const Problem p = random_general(6, 14, gen);
  dmpc::DenseQpSolver<float> s(p.H.cast<float>(), p.G.cast<float>());
  dmpc::Vector<float> z(6);
  Problem q = p;
  for (int k = 0; k < 20; ++k) {
    q.f = p.f * (1.0 + 0.05 * k);
    const auto r = s.solve_warm(q.f.cast<float>(), q.lower.cast<float>(), q.upper.cast<float>(), z);
    ASSERT_EQ(r.status, QpStatus::Solved) << k;
    EXPECT_TRUE(kkt_holds(q, z.cast<double>(), s.multipliers().cast<double>(), 2e-3)) << k;
  }
}

TEST(DenseQpWarm, WarmSolvesDoNotAllocate) {
#if !DMPC_COUNT_ALLOCATIONS
  GTEST_SKIP() << "malloc cannot be interposed in this build (sanitizer or non-glibc)";
#else
  std::mt19937 gen(47);
  const Problem p = random_general(10, 25, gen);
  dmpc::DenseQpSolver<double> s(p.H, p.G);
  dmpc::DenseQpSolver<float> sf(p.H.cast<float>(), p.G.cast<float>());
  const dmpc::Vector<float> ff = p.f.cast<float>(), lf = p.lower.cast<float>(),
                            uf = p.upper.cast<float>();
  const std::vector<ActiveRow> wrong = random_rows(25, 10, gen);
  Vec z(10);
  const Vec f2 = -p.f;
  dmpc::Vector<float> zf(10);
  dmpc_test::AllocationWindow window;
  const auto r1 = s.solve_warm(p.f, p.lower, p.upper, z);  // cold (first)
  const auto r2 = s.solve_warm(f2, p.lower, p.upper, z);   // from the kept factors
  const auto r3 = s.solve(p.f, p.lower, p.upper, z, wrong);
  const auto r4 = s.solve(p.f, p.lower, p.upper, z, s.active_set());
  const auto r5 = sf.solve_warm(ff, lf, uf, zf);
  const auto r6 = sf.solve_warm(ff, lf, uf, zf);
  EXPECT_EQ(window.stop(), 0);
  for (const auto& r : {r1, r2, r3, r4}) EXPECT_EQ(r.status, QpStatus::Solved);
  EXPECT_EQ(r4.iterations, 0);
  EXPECT_EQ(r5.status, QpStatus::Solved);
  EXPECT_EQ(r6.status, QpStatus::Solved);
#endif
}

}  // namespace

// ---------------------------------------------------------------------------------------------
// The FGM's absolute accuracy rules (issue 12 part 3): the returned z is within the stated
// distance of the exact optimum, which the primal active-set method computes and the dual
// active-set method confirms.

namespace {

// A box QP with condition number up to `cond`: H = Q diag(d) Q', d log-spaced in [1/cond, 1].
Problem conditioned_box_problem(Index n, double cond, std::mt19937& gen) {
  Problem p;
  const Eigen::HouseholderQR<Mat> qr(random_matrix(n, n, gen));
  const Mat Q = qr.householderQ();
  Vec d(n);
  for (Index i = 0; i < n; ++i)
    d[i] = std::pow(cond, -double(i) / double(std::max<Index>(1, n - 1)));
  p.H = Q * d.asDiagonal() * Q.transpose();
  p.H = 0.5 * (p.H + p.H.transpose()).eval();
  p.f = 2.0 * random_matrix(n, 1, gen);
  p.lower.resize(n);
  p.upper.resize(n);
  for (Index i = 0; i < n; ++i) {
    p.lower[i] = uniform(gen, -1.0, 0.0);
    p.upper[i] = p.lower[i] + uniform(gen, 0.0, 1.5);
  }
  return p;
}

// The exact optimum, from two independent exact methods that must agree.
Vec exact_box_optimum(const Problem& p) {
  const Index n = p.H.rows();
  dmpc::ActiveSetBoxQpSolver<double> as(p.H);
  Vec z = Vec::Zero(n);
  EXPECT_EQ(as.solve(p.f, p.lower, p.upper, z, {}).status, QpStatus::Solved);
  dmpc::DenseQpSolver<double> gi(p.H, Mat::Identity(n, n));
  Vec z2 = Vec::Zero(n);
  EXPECT_EQ(gi.solve(p.f, p.lower, p.upper, z2).status, QpStatus::Solved);
  EXPECT_LE((z - z2).norm(), 1e-9);
  return z;
}

}  // namespace

TEST(BoxQpAccuracy, AbsoluteRuleIsWithinTheStatedDistance) {
  std::mt19937 gen(1201);
  int solved = 0;
  for (int trial = 0; trial < 120; ++trial) {
    const Index n = 2 + trial % 25;
    const double cond = std::pow(10.0, uniform(gen, 0.0, 3.0));
    const Problem p = conditioned_box_problem(n, cond, gen);
    const Vec zstar = exact_box_optimum(p);
    for (const double accuracy : {1e-3, 1e-6, 1e-9}) {
      dmpc::BoxQpSettings<double> st;
      st.stopping = dmpc::FgmStopping::Absolute;
      st.accuracy = accuracy;
      st.max_iterations = 1000000;
      dmpc::BoxQpSolver<double> s(p.H, st);
      Vec z = Vec::Zero(n);
      const auto r = s.solve(p.f, p.lower, p.upper, z);
      ASSERT_EQ(r.status, QpStatus::Solved) << "trial " << trial << " accuracy " << accuracy;
      // the guarantee, up to the exact optimum's own rounding
      EXPECT_LE((z - zstar).norm(), accuracy + 1e-12) << "trial " << trial << " cond " << cond;
      ++solved;
    }
  }
  EXPECT_EQ(solved, 360);
}

TEST(BoxQpAccuracy, CertifiedCountIsEnoughFromAnyStart) {
  std::mt19937 gen(1202);
  for (int trial = 0; trial < 80; ++trial) {
    const Index n = 2 + trial % 20;
    const double cond = std::pow(10.0, uniform(gen, 0.0, 2.5));
    const Problem p = conditioned_box_problem(n, cond, gen);
    const Vec zstar = exact_box_optimum(p);
    const double diameter = (p.upper - p.lower).norm();
    for (const double accuracy : {1e-2, 1e-5, 1e-8}) {
      dmpc::BoxQpSettings<double> st;
      st.stopping = dmpc::FgmStopping::Certified;
      st.accuracy = accuracy;
      st.max_iterations = 10000000;
      dmpc::BoxQpSolver<double> s(p.H, st);
      const Index K = s.certified_iterations(accuracy, diameter);
      // the count of the documented formula, recomputed here
      const double kappa = s.lipschitz() / s.strong_convexity();
      const double q = 1.0 - 1.0 / std::sqrt(kappa);
      const double bound_at_K = std::sqrt(kappa * std::pow(q, double(K - 1))) * diameter;
      EXPECT_LE(bound_at_K, accuracy * (1 + 1e-9)) << trial;
      if (K > 1) {
        EXPECT_GT(std::sqrt(kappa * std::pow(q, double(K - 2))) * diameter, accuracy) << trial;
      }
      // from a corner of the box, the centre and a point outside it (projected first)
      for (int start = 0; start < 3; ++start) {
        Vec z = start == 0   ? Vec(p.upper)
                : start == 1 ? Vec(0.5 * (p.lower + p.upper))
                             : Vec(p.lower.array() - 5.0);
        const auto r = s.solve(p.f, p.lower, p.upper, z);
        ASSERT_EQ(r.status, QpStatus::Solved);
        EXPECT_EQ(r.iterations, K);
        EXPECT_LE((z - zstar).norm(), accuracy + 1e-12) << "trial " << trial << " start " << start;
      }
    }
  }
}

TEST(BoxQpAccuracy, CertifiedEdgeCasesAndValidation) {
  const Mat H = (Mat(2, 2) << 2, 0.5, 0.5, 1).finished();
  dmpc::BoxQpSettings<double> st;
  st.stopping = dmpc::FgmStopping::Certified;
  st.accuracy = 1e-6;
  dmpc::BoxQpSolver<double> s(H, st);
  const Vec f = (Vec(2) << 1, -1).finished();
  Vec z = Vec::Zero(2);
  // a box that fixes every variable: diameter 0, nothing to do
  const Vec fixed = (Vec(2) << 0.3, -0.2).finished();
  auto r = s.solve(f, fixed, fixed, z);
  EXPECT_EQ(r.status, QpStatus::Solved);
  EXPECT_EQ(r.iterations, 0);
  EXPECT_EQ(z, fixed);
  // H = c I: one projected gradient step is exact
  dmpc::BoxQpSolver<double> scaled_identity(3.0 * Mat::Identity(2, 2), st);
  EXPECT_EQ(scaled_identity.certified_iterations(1e-9, 10.0), 1);
  z.setZero();
  r = scaled_identity.solve(f, Vec::Constant(2, -0.1), Vec::Constant(2, 0.1), z);
  EXPECT_EQ(r.iterations, 1);
  EXPECT_NEAR(z[0], -0.1, 1e-15);  // -1/3 clipped
  EXPECT_NEAR(z[1], 0.1, 1e-15);   // +1/3 clipped
  // more steps needed than allowed: IterationLimit after max_iterations
  st.max_iterations = 2;
  dmpc::BoxQpSolver<double> short_budget(H, st);
  z.setZero();
  r = short_budget.solve(f, Vec::Constant(2, -10.0), Vec::Constant(2, 10.0), z);
  EXPECT_EQ(r.status, QpStatus::IterationLimit);
  EXPECT_EQ(r.iterations, 2);
  // infinite bounds have no diameter
  expect_field([&] { s.solve(f, (Vec(2) << -1, -kInf).finished(), Vec::Ones(2), z); }, "lower[1]");
  expect_field([&] { s.solve(f, -Vec::Ones(2), (Vec(2) << kInf, 1).finished(), z); }, "upper[0]");
  expect_field([&] { (void)s.certified_iterations(0.0, 1.0); }, "accuracy");
  expect_field([&] { (void)s.certified_iterations(1e-3, -1.0); }, "diameter");
  expect_field([&] { (void)s.certified_iterations(1e-3, kInf); }, "diameter");
  dmpc::BoxQpSettings<double> bad;
  bad.stopping = dmpc::FgmStopping::Absolute;
  bad.accuracy = 0.0;
  expect_field([&] { dmpc::BoxQpSolver<double> t(H, bad); }, "settings.accuracy");
  bad.accuracy = std::nan("");
  expect_field([&] { dmpc::BoxQpSolver<double> t(H, bad); }, "settings.accuracy");
  bad.accuracy = 1e-6;
  bad.stopping = static_cast<dmpc::FgmStopping>(7);
  expect_field([&] { dmpc::BoxQpSolver<double> t(H, bad); }, "settings.stopping");
  // the relative default ignores accuracy entirely
  dmpc::BoxQpSettings<double> relative;
  relative.accuracy = -1.0;
  EXPECT_NO_THROW(dmpc::BoxQpSolver<double> t(H, relative));
  EXPECT_STREQ(dmpc::to_string(dmpc::FgmStopping::Certified), "certified");
  EXPECT_STREQ(dmpc::to_string(dmpc::FgmStopping::Absolute), "absolute");
  EXPECT_STREQ(dmpc::to_string(dmpc::FgmStopping::Relative), "relative");
}

TEST(BoxQpAccuracy, AbsoluteAndCertifiedSolvesDoNotAllocate) {
#if !DMPC_COUNT_ALLOCATIONS
  GTEST_SKIP() << "malloc cannot be interposed in this build (sanitizer or non-glibc)";
#else
  std::mt19937 gen(1203);
  const Problem p = conditioned_box_problem(12, 50.0, gen);
  for (const auto rule : {dmpc::FgmStopping::Absolute, dmpc::FgmStopping::Certified}) {
    dmpc::BoxQpSettings<double> st;
    st.stopping = rule;
    st.accuracy = 1e-7;
    st.max_iterations = 100000;
    dmpc::BoxQpSolver<double> s(p.H, st);
    Vec z = Vec::Zero(12);
    dmpc_test::AllocationWindow window;
    const auto r = s.solve(p.f, p.lower, p.upper, z);
    EXPECT_EQ(window.stop(), 0) << dmpc::to_string(rule);
    EXPECT_EQ(r.status, QpStatus::Solved);
  }
#endif
}
