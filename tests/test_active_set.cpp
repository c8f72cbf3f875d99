// ActiveSetBoxQpSolver: KKT conditions checked by the test itself, brute-force enumeration of
// every active set, warm starts from right, wrong, empty and full active sets, a closed loop of
// condensed MPC QPs, degenerate problems, ill-conditioning, validation, float, no allocation.
#include <dmpc/solvers/active_set.hpp>

#include <Eigen/Cholesky>
#include <gtest/gtest.h>

#include <algorithm>
#include <cmath>
#include <limits>
#include <random>
#include <string>
#include <utility>
#include <vector>

#include "support/alloc_counter.hpp"
#include "support/box_qp_inputs.hpp"
#include "support/expect_field.hpp"

namespace {

using dmpc::BoundState;
using dmpc::Index;
using dmpc::QpStatus;
using Mat = dmpc::Matrix<double>;
using Vec = dmpc::Vector<double>;
using Solver = dmpc::ActiveSetBoxQpSolver<double>;
using ActiveSet = Solver::ActiveSet;
const double kInf = std::numeric_limits<double>::infinity();

// ---------------------------------------------------------------------------------------------
// Problem generation.

struct Problem {
  Mat H;
  Vec f, lower, upper;
};

Vec random_vector(Index n, std::mt19937& gen) {
  std::normal_distribution<double> d(0.0, 1.0);
  Vec v(n);
  for (Index i = 0; i < n; ++i) v[i] = d(gen);
  return v;
}

double uniform(std::mt19937& gen, double a, double b) {
  return std::uniform_real_distribution<double>(a, b)(gen);
}

// Strongly convex: lambda_min(H) >= 0.1.
Mat random_spd(Index n, std::mt19937& gen) {
  Mat A(n, n);
  for (Index j = 0; j < n; ++j) A.col(j) = random_vector(n, gen);
  return A * A.transpose() / double(n) + 0.1 * Mat::Identity(n, n);
}

// Bounds around a random centre: two-sided, lower only, upper only, none, or fixed.
Problem random_box(Index n, std::mt19937& gen, bool allow_fixed = false) {
  Problem p;
  p.H = random_spd(n, gen);
  p.f = 3.0 * random_vector(n, gen);
  const Vec c = random_vector(n, gen);
  p.lower.resize(n);
  p.upper.resize(n);
  for (Index i = 0; i < n; ++i) {
    const int kind = std::uniform_int_distribution<int>(0, 11)(gen);
    p.lower[i] = c[i] - uniform(gen, 0.0, 1.0);
    p.upper[i] = c[i] + uniform(gen, 0.0, 1.0);
    if (kind == 0) p.lower[i] = -kInf;
    if (kind == 1) p.upper[i] = kInf;
    if (kind == 2) p.lower[i] = -kInf, p.upper[i] = kInf;
    if (kind == 3 && allow_fixed) p.lower[i] = p.upper[i] = c[i];
  }
  return p;
}

ActiveSet random_active_set(Index n, std::mt19937& gen) {
  ActiveSet a(static_cast<size_t>(n));
  for (auto& s : a) s = static_cast<BoundState>(std::uniform_int_distribution<int>(0, 2)(gen));
  return a;
}

// ---------------------------------------------------------------------------------------------
// Independent checks.

double objective(const Problem& p, const Vec& z) { return 0.5 * z.dot(p.H * z) + p.f.dot(z); }

// KKT of the box QP with the forced multipliers lambda = -(H z + f): stationarity on variables
// strictly inside, feasibility, lambda <= 0 only at a lower bound, >= 0 only at an upper one,
// complementarity. Tolerance relative to the data scale.
::testing::AssertionResult box_kkt_holds(const Problem& p, const Vec& z, double tol) {
  const Vec lambda = -(p.H * z + p.f);
  const double scale = 1.0 + p.f.lpNorm<Eigen::Infinity>() +
                       p.H.lpNorm<Eigen::Infinity>() * z.lpNorm<Eigen::Infinity>();
  for (Index i = 0; i < z.size(); ++i) {
    const double lo = p.lower[i], up = p.upper[i], zi = z[i], li = lambda[i];
    if (!(zi >= lo - tol * (1 + std::abs(lo)) && zi <= up + tol * (1 + std::abs(up))))
      return ::testing::AssertionFailure()
             << "z[" << i << "] infeasible: " << lo << " <= " << zi << " <= " << up;
    const double lneg = std::max(-li, 0.0), lpos = std::max(li, 0.0);
    if (lneg > tol * scale && !(zi - lo <= tol * (1 + std::abs(lo))))
      return ::testing::AssertionFailure()
             << "z[" << i << "]: lambda " << li << " < 0 away from the lower bound";
    if (lpos > tol * scale && !(up - zi <= tol * (1 + std::abs(up))))
      return ::testing::AssertionFailure()
             << "z[" << i << "]: lambda " << li << " > 0 away from the upper bound";
  }
  return ::testing::AssertionSuccess();
}

// Brute force: for every choice (free / at lower / at upper) per variable, the minimiser with
// the held ones fixed, H_FF z_F = -(f_F + H_FB z_B); the optimum is the feasible candidate of
// lowest objective. 3^n reduced solves.
Vec brute_force(const Problem& p) {
  const Index n = p.H.rows();
  Index combos = 1;
  for (Index i = 0; i < n; ++i) combos *= 3;
  double best_obj = kInf;
  Vec best;
  for (Index code = 0; code < combos; ++code) {
    Vec z = Vec::Zero(n);
    std::vector<Index> freev;
    bool valid = true;
    Index c = code;
    for (Index i = 0; i < n; ++i, c /= 3) {
      const int choice = int(c % 3);
      if (choice == 0) {
        freev.push_back(i);
        continue;
      }
      const double b = choice == 1 ? p.lower[i] : p.upper[i];
      if (!std::isfinite(b) || (choice == 2 && p.lower[i] == p.upper[i])) valid = false;
      z[i] = b;
    }
    if (!valid) continue;
    const Index m = Index(freev.size());
    if (m > 0) {
      Mat Hff(m, m);
      Vec rhs(m);
      for (Index a = 0; a < m; ++a) {
        rhs[a] = -p.f[freev[size_t(a)]];
        for (Index j = 0; j < n; ++j)
          if (std::find(freev.begin(), freev.end(), j) == freev.end())
            rhs[a] -= p.H(freev[size_t(a)], j) * z[j];
        for (Index b = 0; b < m; ++b) Hff(a, b) = p.H(freev[size_t(a)], freev[size_t(b)]);
      }
      const Vec zf = Hff.llt().solve(rhs);
      for (Index a = 0; a < m; ++a) z[freev[size_t(a)]] = zf[a];
    }
    bool feasible = true;
    for (Index i = 0; i < n; ++i)
      if (z[i] < p.lower[i] - 1e-9 * (1 + std::abs(p.lower[i])) ||
          z[i] > p.upper[i] + 1e-9 * (1 + std::abs(p.upper[i])))
        feasible = false;
    if (!feasible) continue;
    const double obj = objective(p, z);
    if (obj < best_obj) {
      best_obj = obj;
      best = z;
    }
  }
  return best;
}

// The solver's own report agrees with the returned point: held variables sit at their bound,
// multipliers are -(Hz + f) on held variables and 0 on free ones.
::testing::AssertionResult report_consistent(const Problem& p, const Solver& s, const Vec& z) {
  const Vec g = p.H * z + p.f;
  const ActiveSet& a = s.active_set();
  if (Index(a.size()) != z.size()) return ::testing::AssertionFailure() << "active set size";
  for (Index i = 0; i < z.size(); ++i) {
    const BoundState st = a[size_t(i)];
    if (st == BoundState::Lower && z[i] != p.lower[i])
      return ::testing::AssertionFailure() << "z[" << i << "] held at lower but " << z[i];
    if (st == BoundState::Upper && z[i] != p.upper[i])
      return ::testing::AssertionFailure() << "z[" << i << "] held at upper but " << z[i];
    const double expect = st == BoundState::Free ? 0.0 : -g[i];
    if (std::abs(s.multipliers()[i] - expect) > 1e-12 * (1 + std::abs(expect)))
      return ::testing::AssertionFailure() << "multiplier " << i;
  }
  return ::testing::AssertionSuccess();
}

Solver::Settings max_iterations(Index k) {
  Solver::Settings s;
  s.max_iterations = k;
  return s;
}

using dmpc_test::expect_field;

// A condensed MPC in the input levels (x+ = A x + B u, cost sum |x - ref|^2 + r |u|^2 over
// N steps): U = [u_0; ...; u_{N-1}], X = Phi x0 + Gamma U, H = Gamma'Gamma + r I,
// f = Gamma'(Phi x0 - ref).
struct Condensed {
  Mat A, B, Phi, Gamma, H;
  Index N = 0;
  Vec f(const Vec& x0, const Vec& ref) const {
    return Gamma.transpose() * (Phi * x0 - ref.replicate(N, 1));
  }
};

Condensed condense(const Mat& A, const Mat& B, Index N, double r) {
  const Index nx = A.rows(), nu = B.cols();
  Condensed c;
  c.A = A;
  c.B = B;
  c.N = N;
  c.Phi.resize(N * nx, nx);
  c.Gamma = Mat::Zero(N * nx, N * nu);
  Mat Ak = Mat::Identity(nx, nx);
  for (Index k = 0; k < N; ++k) {
    // x_{k+1} = A^{k+1} x0 + sum_{j<=k} A^{k-j} B u_j
    for (Index j = 0; j <= k; ++j) {
      Mat P = Mat::Identity(nx, nx);
      for (Index q = 0; q < k - j; ++q) P = A * P;
      c.Gamma.block(k * nx, j * nu, nx, nu) = P * B;
    }
    Ak = A * Ak;
    c.Phi.block(k * nx, 0, nx, nx) = Ak;
  }
  c.H = c.Gamma.transpose() * c.Gamma + r * Mat::Identity(N * nu, N * nu);
  return c;
}

// Shift a plan by one sample of nu entries (the last sample repeated), as a controller does.
template <typename T>
void shift_plan(T& v, Index nu) {
  const Index n = Index(v.size());
  for (Index i = 0; i + nu < n; ++i) v[size_t(i)] = v[size_t(i + nu)];
}

// ---------------------------------------------------------------------------------------------

TEST(ActiveSetBoxQp, BoundStateToString) {
  EXPECT_STREQ(dmpc::to_string(BoundState::Free), "free");
  EXPECT_STREQ(dmpc::to_string(BoundState::Lower), "lower");
  EXPECT_STREQ(dmpc::to_string(BoundState::Upper), "upper");
}

// Random strictly convex box QPs of several sizes, cold start: KKT to 1e-9 (independent check).
TEST(ActiveSetBoxQp, RandomProblemsMeetKkt) {
  std::mt19937 gen(31);
  int active = 0;
  for (const Index n : {1, 2, 3, 5, 8, 13, 20, 30, 45, 60}) {
    for (int trial = 0; trial < 6; ++trial) {
      const Problem p = random_box(n, gen, trial % 2 == 1);
      Solver s(p.H);
      Vec z = Vec::Zero(n);
      const auto r = s.solve(p.f, p.lower, p.upper, z, {});
      ASSERT_EQ(r.status, QpStatus::Solved) << "n " << n << " trial " << trial;
      EXPECT_TRUE(box_kkt_holds(p, z, 1e-9)) << "n " << n << " trial " << trial;
      EXPECT_TRUE(report_consistent(p, s, z)) << "n " << n << " trial " << trial;
      EXPECT_EQ(r.primal_residual, 0.0);
      EXPECT_LE(r.dual_residual, 1e-9 * (1 + p.f.lpNorm<Eigen::Infinity>()));
      EXPECT_NEAR(r.objective, objective(p, z), 1e-10 * (1 + std::abs(r.objective)));
      EXPECT_GE(r.iterations, 0);
      for (const BoundState b : s.active_set()) active += b != BoundState::Free ? 1 : 0;
    }
  }
  EXPECT_GT(active, 100);  // the set exercises the bounds
}

// n <= 6: the optimum equals the best of all 3^n active sets, with fixed and infinite bounds.
TEST(ActiveSetBoxQp, SmallProblemsMatchBruteForce) {
  std::mt19937 gen(32);
  for (int trial = 0; trial < 240; ++trial) {
    const Index n = 1 + trial % 6;
    const Problem p = random_box(n, gen, true);
    const Vec expected = brute_force(p);
    ASSERT_EQ(expected.size(), n);
    Solver s(p.H);
    Vec z = random_vector(n, gen);
    const auto r = s.solve(p.f, p.lower, p.upper, z, random_active_set(n, gen));
    ASSERT_EQ(r.status, QpStatus::Solved) << "trial " << trial;
    EXPECT_LE((z - expected).lpNorm<Eigen::Infinity>(), 1e-9 * (1 + expected.norm()))
        << "trial " << trial;
    EXPECT_TRUE(box_kkt_holds(p, z, 1e-9)) << "trial " << trial;
  }
}

// Right, wrong, empty, full (all at lower, all at upper, mixed) and flipped active sets, from
// random points, on one solver (the kept factor is updated or refactored in between): the
// same optimum every time; the right one costs no change.
TEST(ActiveSetBoxQp, WarmStartFromAnyActiveSetGivesTheSameOptimum) {
  std::mt19937 gen(33);
  for (const Index n : {4, 12, 30, 60}) {
    const Problem p = random_box(n, gen, true);
    Solver s(p.H);
    Vec z = Vec::Zero(n);
    ASSERT_EQ(s.solve(p.f, p.lower, p.upper, z, {}).status, QpStatus::Solved);
    const Vec optimum = z;
    const ActiveSet right = s.active_set();

    ActiveSet all_lower(size_t(n), BoundState::Lower), all_upper(size_t(n), BoundState::Upper);
    ActiveSet mixed = random_active_set(n, gen), flipped = right;
    for (auto& b : mixed) b = b == BoundState::Free ? BoundState::Upper : b;
    for (auto& b : flipped)  // the opposite bound, and the free ones held at lower
      b = b == BoundState::Lower ? BoundState::Upper : BoundState::Lower;
    const std::vector<std::pair<std::string, ActiveSet>> starts = {
        {"right", right},
        {"empty", {}},
        {"all free", ActiveSet(size_t(n), BoundState::Free)},
        {"all lower", all_lower},
        {"all upper", all_upper},
        {"mixed full", mixed},
        {"flipped", flipped},
        {"random", random_active_set(n, gen)},
        {"random 2", random_active_set(n, gen)},
        {"right again", right}};
    for (const auto& [name, warm] : starts) {
      for (const bool from_optimum : {false, true}) {
        z = from_optimum ? optimum : Vec(3.0 * random_vector(n, gen));
        const auto r = s.solve(p.f, p.lower, p.upper, z, warm);
        ASSERT_EQ(r.status, QpStatus::Solved) << name << " n " << n;
        EXPECT_LE((z - optimum).lpNorm<Eigen::Infinity>(), 1e-9 * (1 + optimum.norm()))
            << name << " n " << n;
        EXPECT_TRUE(box_kkt_holds(p, z, 1e-9)) << name << " n " << n;
        EXPECT_TRUE(report_consistent(p, s, z)) << name << " n " << n;
        if (name.rfind("right", 0) == 0) {
          EXPECT_EQ(r.iterations, 0) << name << " n " << n;
        }
      }
    }
    // The four-argument solve warm starts from the solver's own final active set.
    z = optimum;
    const auto again = s.solve(p.f, p.lower, p.upper, z);
    EXPECT_EQ(again.status, QpStatus::Solved);
    EXPECT_EQ(again.iterations, 0);
    EXPECT_LE((z - optimum).lpNorm<Eigen::Infinity>(), 1e-9 * (1 + optimum.norm()));
  }
}

// A closed loop of condensed MPC QPs (double integrator, |u| <= 1, set-point steps and a small
// disturbance): the previous active set and plan, shifted by one sample, need fewer changes
// than a cold start, and both give the same optimum.
TEST(ActiveSetBoxQp, ClosedLoopWarmStartNeedsFewerChanges) {
  const double Ts = 0.1;
  const Mat A = (Mat(2, 2) << 1, Ts, 0, 1).finished();
  const Mat B = (Mat(2, 1) << 0.5 * Ts * Ts, Ts).finished();
  const Index N = 30;
  const Condensed c = condense(A, B, N, 0.01);
  const Vec lower = Vec::Constant(N, -1.0), upper = Vec::Constant(N, 1.0);
  Solver cold_solver(c.H), warm_solver(c.H);
  std::mt19937 gen(34);
  Vec x = Vec::Zero(2), z_warm = Vec::Zero(N);
  ActiveSet warm;
  long cold_iterations = 0, warm_iterations = 0;
  int constrained = 0;
  const int steps = 240;
  for (int k = 0; k < steps; ++k) {
    const double setpoint = (k / 60) % 2 == 0 ? 4.0 : -3.0;
    const Vec ref = (Vec(2) << setpoint, 0.0).finished();
    const Problem p{c.H, c.f(x, ref), lower, upper};

    Vec z_cold = Vec::Zero(N);
    const auto rc = cold_solver.solve(p.f, lower, upper, z_cold, {});
    ASSERT_EQ(rc.status, QpStatus::Solved) << k;
    const auto rw = warm_solver.solve(p.f, lower, upper, z_warm, warm);
    ASSERT_EQ(rw.status, QpStatus::Solved) << k;
    EXPECT_LE((z_warm - z_cold).lpNorm<Eigen::Infinity>(), 1e-9) << k;
    EXPECT_TRUE(box_kkt_holds(p, z_warm, 1e-9)) << k;
    cold_iterations += rc.iterations;
    warm_iterations += rw.iterations;
    constrained += std::abs(z_warm[0]) == 1.0 ? 1 : 0;

    x = A * x + B * z_warm.head(1) + 0.01 * random_vector(2, gen);
    warm = warm_solver.active_set();
    shift_plan(warm, 1);
    shift_plan(z_warm, 1);
  }
  EXPECT_GT(constrained, 20);  // the inputs do saturate
  EXPECT_LT(warm_iterations, cold_iterations);
  EXPECT_LT(double(warm_iterations) / steps, 0.5 * double(cold_iterations) / steps)
      << "warm " << warm_iterations << " cold " << cold_iterations;
}

// The solvers' one interface (issue 12 part 4): each is set up once with H (and G),
// and solve(f, lower, upper, z, warm) takes a warm start of its own ActiveSet type and the
// point z, returns a QpResult, and active_set() warms the next solve. One template drives the
// same closed loop of condensed MPC QPs through every solver; each answer must meet the KKT
// conditions checked here and agree with the others.
template <typename QpSolver>
std::vector<Vec> closed_loop_answers(QpSolver& solver, const std::vector<Problem>& qps) {
  typename QpSolver::ActiveSet warm;  // empty: a cold first solve
  Vec z = Vec::Zero(qps.front().f.size());
  std::vector<Vec> answers;
  for (const Problem& p : qps) {
    const dmpc::QpResult<double> r = solver.solve(p.f, p.lower, p.upper, z, warm);
    EXPECT_EQ(r.status, QpStatus::Solved) << answers.size();
    EXPECT_TRUE(box_kkt_holds(p, z, 1e-7)) << answers.size();
    answers.push_back(z);
    warm = solver.active_set();
  }
  return answers;
}

TEST(QpSolvers, OneInterfaceWarmStartsEverySolverAlongAClosedLoop) {
  const double Ts = 0.1;
  const Mat A = (Mat(2, 2) << 1, Ts, 0, 1).finished();
  const Mat B = (Mat(2, 1) << 0.5 * Ts * Ts, Ts).finished();
  const Index N = 12;
  const Condensed c = condense(A, B, N, 0.05);
  const Vec lower = Vec::Constant(N, -1.0), upper = Vec::Constant(N, 1.0);
  // The sequence: the exact solver's closed loop (its first move applied), recorded once.
  std::vector<Problem> qps;
  Solver exact(c.H);
  Vec x = Vec::Zero(2), z = Vec::Zero(N);
  int saturated = 0;
  for (int k = 0; k < 120; ++k) {
    const Vec ref = (Vec(2) << ((k / 40) % 2 == 0 ? 3.0 : -2.0), 0.0).finished();
    qps.push_back({c.H, c.f(x, ref), lower, upper});
    ASSERT_EQ(exact.solve(qps.back().f, lower, upper, z, {}).status, QpStatus::Solved);
    saturated += std::abs(z[0]) == 1.0 ? 1 : 0;
    x = A * x + B * z.head(1);
  }
  ASSERT_GT(saturated, 10);  // bounds become active and inactive along the loop

  Solver active_set(c.H);
  dmpc::BoxQpSettings<double> fs;
  fs.stopping = dmpc::FgmStopping::Absolute;
  fs.accuracy = 1e-10;
  fs.max_iterations = 1000000;
  dmpc::BoxQpSolver<double> fgm(c.H, fs);
  dmpc::DenseQpSolver<double> dense(c.H, Mat::Identity(N, N));  // the box as general rows
  const auto a = closed_loop_answers(active_set, qps);
  const auto g = closed_loop_answers(fgm, qps);
  const auto d = closed_loop_answers(dense, qps);
  for (size_t k = 0; k < qps.size(); ++k) {
    EXPECT_LE((g[k] - a[k]).norm(), 1e-9) << k;  // within the FGM's guaranteed 1e-10, plus rounding
    EXPECT_LE((d[k] - a[k]).norm(), 1e-9) << k;
  }
  // The FGM's working set is where its answer sits on a bound; here that is the exact one's.
  Vec zf = Vec::Zero(N);
  fgm.solve(qps.back().f, lower, upper, zf);
  Vec ze = Vec::Zero(N);
  active_set.solve(qps.back().f, lower, upper, ze, {});
  for (Index i = 0; i < N; ++i) {
    if (active_set.active_set()[static_cast<size_t>(i)] == BoundState::Free) {
      EXPECT_EQ(fgm.active_set()[static_cast<size_t>(i)], BoundState::Free) << i;
    }
  }
  // A working set of the wrong size is refused by name.
  expect_field([&] { fgm.solve(qps[0].f, lower, upper, zf, ActiveSet(3, BoundState::Free)); },
               "warm");
}

// Ties in the ratio test and in the multipliers: every variable hits its bound at the same
// step, every multiplier is equal.
TEST(ActiveSetBoxQp, TiesTerminateWithTheOptimum) {
  for (const Index n : {1, 3, 10}) {
    // H = I + 1 1' (coupled, symmetric in the variables), f = -c 1: all equal and all
    // blocked at the same step.
    const Mat H = Mat::Identity(n, n) + Mat::Ones(n, n);
    const Problem p{H, Vec::Constant(n, -10.0 * double(n)), Vec::Constant(n, -1.0),
                    Vec::Constant(n, 1.0)};
    Solver s(p.H);
    for (const auto& warm : {ActiveSet{}, ActiveSet(size_t(n), BoundState::Lower),
                             ActiveSet(size_t(n), BoundState::Upper)}) {
      Vec z = Vec::Zero(n);
      const auto r = s.solve(p.f, p.lower, p.upper, z, warm);
      ASSERT_EQ(r.status, QpStatus::Solved);
      EXPECT_EQ(z, Vec::Ones(n));
      EXPECT_TRUE(box_kkt_holds(p, z, 1e-12));
      for (const BoundState b : s.active_set()) EXPECT_EQ(b, BoundState::Upper);
    }
  }
}

// lower == upper fixes a variable whatever the warm start says, and the rest is optimal.
TEST(ActiveSetBoxQp, EqualBoundsFixTheVariable) {
  std::mt19937 gen(35);
  for (int trial = 0; trial < 60; ++trial) {
    const Index n = 2 + trial % 5;
    Problem p = random_box(n, gen);
    p.lower[0] = p.upper[0] = 0.25;
    if (n > 3) p.lower[n - 1] = p.upper[n - 1] = -2.0;
    const Vec expected = brute_force(p);
    Solver s(p.H);
    Vec z = random_vector(n, gen);
    const auto r = s.solve(p.f, p.lower, p.upper, z, random_active_set(n, gen));
    ASSERT_EQ(r.status, QpStatus::Solved) << trial;
    EXPECT_EQ(z[0], 0.25);
    if (n > 3) {
      EXPECT_EQ(z[n - 1], -2.0);
    }
    EXPECT_NE(s.active_set()[0], BoundState::Free);
    EXPECT_LE((z - expected).lpNorm<Eigen::Infinity>(), 1e-9 * (1 + expected.norm())) << trial;
  }
  // Every variable fixed: nothing to solve.
  const Mat H = Mat::Identity(3, 3);
  const Vec b = (Vec(3) << 1, -2, 3).finished();
  Solver s(H);
  Vec z = Vec::Zero(3);
  const auto r = s.solve(Vec::Ones(3), b, b, z, {});
  EXPECT_EQ(r.status, QpStatus::Solved);
  EXPECT_EQ(r.iterations, 0);
  EXPECT_EQ(z, b);
  EXPECT_EQ(s.condition_estimate(), 1.0);
}

// The unconstrained minimiser lies exactly on some bounds (multipliers exactly zero there), in
// a box where other bounds are strictly active: degenerate, from every kind of start.
TEST(ActiveSetBoxQp, OptimumExactlyOnABoundIsFound) {
  std::mt19937 gen(36);
  for (int trial = 0; trial < 40; ++trial) {
    const Index n = 3 + trial % 8;
    const Mat H = random_spd(n, gen);
    Vec zstar = random_vector(n, gen);
    for (Index i = 0; i < n; ++i) zstar[i] = std::round(4.0 * zstar[i]) / 4.0;  // exact values
    const Vec f = -(H * zstar);
    Vec lower = zstar - Vec::Constant(n, 1.0), upper = zstar + Vec::Constant(n, 1.0);
    for (Index i = 0; i < n; i += 2) (i % 4 == 0 ? lower : upper)[i] = zstar[i];
    const Problem p{H, f, lower, upper};
    Solver s(H);
    for (int start = 0; start < 4; ++start) {
      ActiveSet warm = start == 0   ? ActiveSet{}
                       : start == 1 ? ActiveSet(size_t(n), BoundState::Lower)
                       : start == 2 ? ActiveSet(size_t(n), BoundState::Upper)
                                    : random_active_set(n, gen);
      Vec z = 2.0 * random_vector(n, gen);
      const auto r = s.solve(f, lower, upper, z, warm);
      ASSERT_EQ(r.status, QpStatus::Solved) << trial << " " << start;
      EXPECT_LE((z - zstar).lpNorm<Eigen::Infinity>(), 1e-10 * (1 + zstar.norm()))
          << trial << " " << start;
      EXPECT_TRUE(box_kkt_holds(p, z, 1e-9));
    }
  }
}

// No finite bound: the unconstrained minimiser, no change, whatever the warm start says.
TEST(ActiveSetBoxQp, InfiniteBoundsGiveTheUnconstrainedMinimiser) {
  std::mt19937 gen(37);
  const Index n = 9;
  const Mat H = random_spd(n, gen);
  const Vec f = random_vector(n, gen);
  const Vec expected = -H.llt().solve(f);
  const Vec lo = Vec::Constant(n, -kInf), up = Vec::Constant(n, kInf);
  Solver s(H);
  for (const auto& warm : {ActiveSet{}, ActiveSet(size_t(n), BoundState::Lower),
                           ActiveSet(size_t(n), BoundState::Upper), random_active_set(n, gen)}) {
    Vec z = random_vector(n, gen);
    const auto r = s.solve(f, lo, up, z, warm);
    EXPECT_EQ(r.status, QpStatus::Solved);
    EXPECT_EQ(r.iterations, 0);
    EXPECT_LE((z - expected).lpNorm<Eigen::Infinity>(), 1e-12);
    for (const BoundState b : s.active_set()) EXPECT_EQ(b, BoundState::Free);
    EXPECT_LE(r.dual_residual, 1e-12);
  }
}

// Agrees with the two existing solvers on random box problems.
TEST(ActiveSetBoxQp, AgreesWithDenseAndFastGradientSolvers) {
  std::mt19937 gen(38);
  for (int trial = 0; trial < 15; ++trial) {
    const Index n = 5 + 3 * trial;
    const Problem p = random_box(n, gen);
    Solver as(p.H);
    dmpc::DenseQpSolver<double> dense(p.H, Mat::Identity(n, n));
    dmpc::BoxQpSettings<double> fgm_settings;
    fgm_settings.tolerance = 1e-12;
    fgm_settings.max_iterations = 500000;
    dmpc::BoxQpSolver<double> fgm(p.H, fgm_settings);
    Vec za = Vec::Zero(n), zd(n), zf = Vec::Zero(n);
    ASSERT_EQ(as.solve(p.f, p.lower, p.upper, za, {}).status, QpStatus::Solved);
    ASSERT_EQ(dense.solve(p.f, p.lower, p.upper, zd).status, QpStatus::Solved);
    ASSERT_EQ(fgm.solve(p.f, p.lower, p.upper, zf).status, QpStatus::Solved);
    EXPECT_LE((za - zd).lpNorm<Eigen::Infinity>(), 1e-9 * (1 + zd.norm())) << trial;
    EXPECT_LE((za - zf).lpNorm<Eigen::Infinity>(), 1e-8 * (1 + zd.norm())) << trial;
    EXPECT_LE((as.multipliers() - dense.multipliers()).lpNorm<Eigen::Infinity>(), 1e-8) << trial;
  }
}

TEST(ActiveSetBoxQp, IterationLimitIsReported) {
  // min 0.5 |z - c|^2 s.t. z <= 0 with c > 0 (H diagonal, so the steps are in order):
  // three bounds must be added.
  const Mat H = (Vec(3) << 1, 2, 4).finished().asDiagonal();
  const Vec f = -(Vec(3) << 1, 3, 9).finished();
  const Vec lo = Vec::Constant(3, -kInf), up = Vec::Zero(3);
  Solver s(H, max_iterations(2));
  Vec z = Vec::Constant(3, -1.0);
  const auto r = s.solve(f, lo, up, z, {});
  EXPECT_EQ(r.status, QpStatus::IterationLimit);
  EXPECT_EQ(r.iterations, 2);
  EXPECT_TRUE(z.allFinite());
  EXPECT_EQ(r.primal_residual, 0.0);
  EXPECT_GT(r.dual_residual, 0.0);
  // Continuing from where it stopped finishes the job.
  const auto r2 = s.solve(f, lo, up, z);
  EXPECT_EQ(r2.status, QpStatus::Solved);
  EXPECT_EQ(r2.iterations, 1);
  EXPECT_EQ(z, Vec::Zero(3));
  s.setup(H, max_iterations(3));
  z.setConstant(-1.0);
  const auto r3 = s.solve(f, lo, up, z, {});
  EXPECT_EQ(r3.status, QpStatus::Solved);
  EXPECT_EQ(r3.iterations, 3);
  EXPECT_EQ(s.multipliers(), -f);
}

// The estimate of cond(H_FF) is reported, flagged past settings.max_condition, and bounded by
// cond(H).
TEST(ActiveSetBoxQp, IllConditioningIsReported) {
  Mat H = Mat::Identity(3, 3);
  H(2, 2) = 1e-9;  // cond(H) = 1e9 > 1 / sqrt(eps)
  const Vec f = (Vec(3) << -1, -1, -1e-9).finished();
  Solver s(H);
  Vec z = Vec::Zero(3);
  const Vec lo = Vec::Constant(3, -10.0);
  auto r = s.solve(f, lo, Vec::Constant(3, 10.0), z, {});
  EXPECT_EQ(r.status, QpStatus::Solved);
  EXPECT_TRUE(s.ill_conditioned());
  EXPECT_NEAR(s.condition_estimate(), 1e9, 1e-3 * 1e9);
  EXPECT_LE(s.condition_estimate(), s.lipschitz() / s.strong_convexity() * (1 + 1e-12));
  // Held at a bound, the badly scaled variable leaves the free block, which is then perfect.
  Vec up = Vec::Constant(3, 10.0);
  up[2] = 0.5;
  r = s.solve(f, lo, up, z);
  EXPECT_EQ(r.status, QpStatus::Solved);
  EXPECT_EQ(s.active_set()[2], BoundState::Upper);
  EXPECT_FALSE(s.ill_conditioned());
  EXPECT_DOUBLE_EQ(s.condition_estimate(), 1.0);
  // The threshold is a setting.
  Solver::Settings st;
  st.max_condition = 2e9;
  Solver loose(H, st);
  z.setZero();
  loose.solve(f, lo, Vec::Constant(3, 10.0), z, {});
  EXPECT_FALSE(loose.ill_conditioned());
}

// Overflowing data: the status says so and the vector stays finite.
TEST(ActiveSetBoxQp, NumericalFailureIsReportedNotNaN) {
  const Mat H = 1e-10 * Mat::Identity(2, 2);
  const Vec f = Vec::Constant(2, 1e300);  // -H^{-1} f overflows
  Solver s(H);
  Vec z = Vec::Zero(2);
  const auto r = s.solve(f, Vec::Constant(2, -kInf), Vec::Constant(2, kInf), z, {});
  EXPECT_EQ(r.status, QpStatus::NumericalFailure);
  EXPECT_TRUE(z.allFinite());
  EXPECT_FALSE(std::isnan(r.dual_residual) || std::isnan(r.objective) ||
               std::isnan(r.primal_residual));
}

TEST(ActiveSetBoxQp, BadInputNamesTheField) {
  const Mat H = Mat::Identity(3, 3);
  const Vec f = Vec::Zero(3), lo = -Vec::Ones(3), up = Vec::Ones(3);
  auto setup = [](const Mat& h, Solver::Settings st = {}) {
    Solver s;
    s.setup(h, st);
  };
  dmpc_test::expect_bad_hessians_named([&](const Mat& h) { setup(h); });
  Solver::Settings st;
  st.tolerance = 0;
  expect_field([&] { setup(H, st); }, "settings.tolerance");
  st.tolerance = std::nan("");
  expect_field([&] { setup(H, st); }, "settings.tolerance");
  st = {};
  st.max_iterations = 0;
  expect_field([&] { setup(H, st); }, "settings.max_iterations");
  st = {};
  st.max_condition = 1;
  expect_field([&] { setup(H, st); }, "settings.max_condition");
  st.max_condition = kInf;
  expect_field([&] { setup(H, st); }, "settings.max_condition");

  Solver s(H);
  Vec z = Vec::Zero(3);
  dmpc_test::expect_bad_box_solves_named([&](const Vec& f_, const Vec& lo_, const Vec& up_,
                                             Vec& z_) { s.solve(f_, lo_, up_, z_, {}); });
  expect_field([&] { s.solve(f, lo, up, z, ActiveSet(2, BoundState::Free)); }, "warm");
  expect_field([&] { s.solve(f, lo, up, z, ActiveSet(4, BoundState::Lower)); }, "warm");

  Solver empty;
  EXPECT_THROW(empty.solve(f, lo, up, z, {}), std::logic_error);
  EXPECT_FALSE(empty.is_setup());
}

// The float instantiation against the double brute-force reference.
TEST(ActiveSetBoxQp, FloatInstantiationSolvesSmallProblems) {
  std::mt19937 gen(39);
  using VecF = dmpc::Vector<float>;
  for (int trial = 0; trial < 20; ++trial) {
    Problem p = random_box(5, gen, true);
    p.H += Mat::Identity(5, 5);
    const Vec expected = brute_force(p);
    dmpc::ActiveSetBoxQpSolver<float> s(p.H.cast<float>());
    VecF z = VecF::Zero(5);
    const auto r = s.solve(p.f.cast<float>(), p.lower.cast<float>(), p.upper.cast<float>(), z,
                           random_active_set(5, gen));
    ASSERT_EQ(r.status, QpStatus::Solved) << trial;
    EXPECT_LE((z.cast<double>() - expected).lpNorm<Eigen::Infinity>(), 1e-4 * (1 + expected.norm()))
        << trial;
  }
}

// Every path of solve (cold, a few factor updates, a refactorisation, adds and drops, the
// iteration limit) after setup: no heap allocation.
TEST(ActiveSetBoxQp, SolveDoesNotAllocateAfterSetup) {
#if !DMPC_COUNT_ALLOCATIONS
  GTEST_SKIP() << "malloc cannot be interposed in this build (sanitizer or non-glibc)";
#else
  std::mt19937 gen(40);
  const Index n = 60;
  const Problem p = random_box(n, gen, true);
  const Problem q{p.H, -p.f, p.lower, p.upper};
  Solver s(p.H);
  Solver limited(p.H, max_iterations(3));
  Vec z = Vec::Zero(n), z2 = Vec::Zero(n);
  const ActiveSet wrong = random_active_set(n, gen);
  ActiveSet right;
  {
    Vec zr = Vec::Zero(n);
    s.solve(p.f, p.lower, p.upper, zr, {});
    right = s.active_set();
    ActiveSet few = right;
    for (Index i = 0; i < 3; ++i) few[size_t(i)] = BoundState::Lower;
    s.solve(p.f, p.lower, p.upper, zr, few);  // so that the vector of the warm start exists
    right = few;
  }
  const ActiveSet empty;
  dmpc_test::AllocationWindow window;
  long changes = 0;
  changes += s.solve(p.f, p.lower, p.upper, z, empty).iterations;   // cold: the factor of H
  changes += s.solve(p.f, p.lower, p.upper, z, right).iterations;   // a few factor updates
  changes += s.solve(q.f, q.lower, q.upper, z).iterations;          // another problem, warm
  changes += s.solve(p.f, p.lower, p.upper, z, wrong).iterations;   // refactorisation
  changes += s.solve(q.f, q.lower, q.upper, z2, wrong).iterations;  // refactorisation
  const auto r = limited.solve(p.f, p.lower, p.upper, z, wrong);
  const long allocations = window.stop();
  EXPECT_EQ(allocations, 0);
  EXPECT_GT(changes, 10);
  EXPECT_EQ(r.status, QpStatus::IterationLimit);
#endif
}

}  // namespace
