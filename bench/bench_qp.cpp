// Closed-loop MPC QP sequences replayed through every dmpc QP solver, and through qpOASES and
// OSQP when they are configured in (issue 12, docs/solvers.md).
//
// Problems: condensed MPC in the input levels U = [u_0; ...; u_{Nu-1}] (u_k = u_{Nu-1} for
// k >= Nu), cost sum_k ||y_k - r||^2 + R sum_l ||u_l - u_{l-1}||^2 with Q = 1, R = 0.01,
// u_{-1} the input applied at the previous sample; 500 QPs of a closed loop with set-point
// steps every 25 samples and a small state disturbance that push the inputs onto and off
// their bounds.
//   four_tank   the four-tank process linearised at its operating point (dmpc::plants,
//               paper eqs. 30-32), Ts = 5 s, Np = 15, Nu = 4, pump limits 0 <= q <= q_max in
//               deviation variables; set-points +-0.25 m on h1, h2 (built with dmpc::plants)
//   chain10/50  N two-state subsystems, each one input that also drives its right-hand
//               neighbour, Np = 20, Nu = 4, |u| <= 1; set-points in [-6, 6]
// Each as "box" (input bounds only: min 0.5 U'HU + f'U s.t. lower <= U <= upper) and "moves"
// (input and move bounds: the rows du_l = u_l - u_{l-1} in [-du_max, du_max] on top, a general
// QP with G = [I; D], m = 2n rows). Every sequence is recorded once, each QP's reference
// optimum solved by an exact method (the primal active set for box, Goldfarb-Idnani for moves)
// and checked against the KKT conditions at 1e-10 (stationarity, feasibility, multiplier signs
// and complementarity, relative to max(1, ||f||_inf)); recording throws if one fails.
//
// Solvers (warm = started from the previous QP's answer, in the closed loop's order):
//   default_box        what the controllers' box path runs by default (BoxSolver::ActiveSet):
//                      ActiveSetBoxQpSolver on the Jacobi-scaled QP, 2000 changes at most,
//                      from the previous working set as it is and the previous answer shifted
//                      by one sample
//   fgm_controller     what the controllers' box path ran by default before (and runs with
//                      BoxSolver::FastGradient): the FGM on the Jacobi-scaled QP, SolverOptions'
//                      tolerance 1e-9 and 2000 iterations, warm from the previous answer shifted
//   fgm                BoxQpSolver at its own defaults (unscaled), warm shifted
//   fgm_absolute_1e-8  BoxQpSolver with FgmStopping::Absolute, Jacobi-scaled, accuracy
//                      1e-8 / max_i s_i in the scaled variable, so that ||z - z*||_2 <= 1e-8 is
//                      guaranteed; warm shifted
//   fgm_certified_1e-6 BoxQpSolver with FgmStopping::Certified (the fixed worst-case count, printed
//                      per problem), Jacobi-scaled, ||z - z*||_2 <= 1e-6 guaranteed; warm shifted
//   goldfarb_idnani    DenseQpSolver with G = I (box) or G = [I; D] (moves), always cold
//   dense_warm         DenseQpSolver::solve_warm: Goldfarb-Idnani from the previous QP's active
//                      set and factors (cold at the first QP of a replay)
//   default_general    what the controllers' general path runs (DenseQpSolver::solve_warm; the
//                      same solver as dense_warm on moves)
//   active_set_cold    ActiveSetBoxQpSolver from the empty working set and 0
//   active_set_warm    ActiveSetBoxQpSolver from the previous working set and answer as they are
//   active_set_warm_shifted   ... both shifted by one sample (what a controller does with a plan)
//   qpoases_qproblemb  qpOASES QProblemB (box), default options, init() on the first QP, then
//                      hotstart()
//   qpoases_qproblem   qpOASES QProblem (moves) with Options::setToMPC(), init() then hotstart()
//   osqp               OSQP 1.x, eps_abs = eps_rel = 1e-9, polishing on, warm started (its own
//                      default), setup outside the timed solves
//
// Run: bench_qp [--benchmark_filter=...]          Google Benchmark, one QP per iteration
//      bench_qp --json FILE [--replays R]          every problem x solver: R replays (default 5)
//                                                  of the 500 QPs, each solve timed alone
#include <dmpc/model/discretize.hpp>
#include <dmpc/solvers/active_set.hpp>
#include <dmpc/solvers/qp.hpp>

#ifdef DMPC_BENCH_FOUR_TANK
#include <dmpc/plants/four_tank/plant.hpp>
#endif
#ifdef DMPC_BENCH_QPOASES
#include <qpOASES.hpp>
#endif
#ifdef DMPC_BENCH_OSQP
#include <osqp.h>
#endif

#include <benchmark/benchmark.h>

#include <algorithm>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <cstring>
#include <fstream>
#include <functional>
#include <iostream>
#include <limits>
#include <memory>
#include <random>
#include <stdexcept>
#include <string>
#include <utility>
#include <vector>

namespace {

using dmpc::Index;
using Mat = dmpc::Matrix<double>;
using Vec = dmpc::Vector<double>;
using RowMat = Eigen::Matrix<double, Eigen::Dynamic, Eigen::Dynamic, Eigen::RowMajor>;

constexpr Index kSteps = 500;
constexpr double kMoveWeight = 0.01;
constexpr double kKktTolerance = 1e-10;

struct Plant {
  Mat A, B, C;
  Index Np = 20, Nu = 4;
  Vec u_min, u_max, du_max;
  double setpoint_range = 6.0, noise = 0.002;
};

struct Problem {
  std::string name;
  bool moves = false;
  Index nu = 0, n = 0;
  Mat H, D;  // D: the n x n move operator, du = D U - [u_prev; 0]
  Vec lower, upper;
  std::vector<Vec> f, row_lower, row_upper;  // row bounds of D U (moves only)
  std::vector<Vec> optimum;
  long active_changes = 0;  // bounds entering or leaving between consecutive optima
  Index rows() const { return moves ? 2 * n : n; }
};

// The chain: x_i+ = A x_i + b u_i + c u_{i-1}, y_i = x_i[0].
Plant chain(Index subsystems) {
  Plant p;
  const Index nx = 2 * subsystems;
  p.A = Mat::Zero(nx, nx);
  p.B = Mat::Zero(nx, subsystems);
  p.C = Mat::Zero(subsystems, nx);
  for (Index i = 0; i < subsystems; ++i) {
    p.A.block(2 * i, 2 * i, 2, 2) << 0.95, 0.2, 0.0, 0.9;
    p.B(2 * i + 1, i) = 0.25;
    if (i > 0) p.B(2 * i + 1, i - 1) = 0.05;
    p.C(i, 2 * i) = 1.0;
  }
  p.u_min = Vec::Constant(subsystems, -1.0);
  p.u_max = Vec::Constant(subsystems, 1.0);
  p.du_max = Vec::Constant(subsystems, 0.3);
  p.noise = 0.02 * 0.1;
  return p;
}

#ifdef DMPC_BENCH_FOUR_TANK
Plant four_tank() {
  namespace ft = dmpc::plants::four_tank;
  const ft::FourTankParameters par;
  const ft::FourTankLimits lim;
  const auto lin = ft::linearize(par);
  const auto d = dmpc::discretize_zoh<double>(lin.A, lin.B, 5.0 / 3600.0);  // hours
  Plant p;
  p.A = d.A;
  p.B = d.B;
  p.C = lin.C;
  p.Np = 15;
  p.Nu = 4;
  const Vec q0 = (Vec(2) << par.qa0, par.qb0).finished();
  p.u_min = Vec::Constant(2, lim.q_min) - q0;
  p.u_max = lim.q_max() - q0;
  p.du_max = Vec::Constant(2, 0.25);
  p.setpoint_range = 0.25;
  p.noise = 0.0005;
  return p;
}
#endif

// Output responses over Np: Y = Phi x0 + Gamma U.
void condense(const Plant& p, Mat& Phi, Mat& Gamma) {
  const Index nx = p.A.rows(), nu = p.B.cols(), ny = p.C.rows();
  Phi.resize(p.Np * ny, nx);
  Gamma = Mat::Zero(p.Np * ny, p.Nu * nu);
  Mat x = Mat::Identity(nx, nx);
  for (Index k = 0; k < p.Np; ++k) {
    x = p.A * x;
    Phi.middleRows(k * ny, ny) = p.C * x;
  }
  for (Index j = 0; j < p.Nu * nu; ++j) {  // response to the unit decision j
    Vec xs = Vec::Zero(nx);
    const Index jk = j / nu, ji = j % nu;
    for (Index k = 0; k < p.Np; ++k) {
      Vec u = Vec::Zero(nu);
      if (std::min(k, p.Nu - 1) == jk) u[ji] = 1.0;
      xs = p.A * xs + p.B * u;
      Gamma.block(k * ny, j, ny, 1) = p.C * xs;
    }
  }
}

template <typename T>
void shift_plan(T& v, Index nu) {
  const Index n = Index(v.size());
  for (Index i = 0; i + nu < n; ++i) v[i] = v[i + nu];
}

// Largest violation of the KKT conditions of  min 0.5 z'Hz + f'z  s.t. lower <= z <= upper and
// (moves) row_lower <= D z <= row_upper, with multipliers lambda (H z + f + G' lambda = 0,
// lambda <= 0 at a lower bound, >= 0 at an upper one, 0 off the bounds), relative to
// max(1, ||f||_inf, ||Hz||_inf) for stationarity and signs, max(1, |bound|) for feasibility.
double kkt_violation(const Problem& p, Index k, const Vec& z, const Vec& lambda) {
  const Vec& f = p.f[size_t(k)];
  const Index n = p.n;
  const Vec Hz = p.H * z;
  const double scale = std::max({1.0, f.lpNorm<Eigen::Infinity>(), Hz.lpNorm<Eigen::Infinity>()});
  Vec r = Hz + f + lambda.head(n);
  Vec Gz = z;
  Vec lo = p.lower, hi = p.upper;
  if (p.moves) {
    r += p.D.transpose() * lambda.tail(n);
    Gz.conservativeResize(2 * n);
    Gz.tail(n) = p.D * z;
    lo.conservativeResize(2 * n);
    hi.conservativeResize(2 * n);
    lo.tail(n) = p.row_lower[size_t(k)];
    hi.tail(n) = p.row_upper[size_t(k)];
  }
  double worst = r.lpNorm<Eigen::Infinity>() / scale;
  for (Index i = 0; i < Gz.size(); ++i) {
    const double tol_b = std::max(1.0, std::max(std::abs(lo[i]), std::abs(hi[i])));
    worst = std::max(worst, (lo[i] - Gz[i]) / tol_b);
    worst = std::max(worst, (Gz[i] - hi[i]) / tol_b);
    const double l = lambda[i];
    // complementarity: a nonzero multiplier only where its bound holds, with its sign
    if (l < 0) worst = std::max(worst, std::min(-l / scale, (Gz[i] - lo[i]) / tol_b));
    if (l > 0) worst = std::max(worst, std::min(l / scale, (hi[i] - Gz[i]) / tol_b));
  }
  return worst;
}

// Records the closed loop, every QP solved exactly and checked.
Problem record(const std::string& name, const Plant& plant, bool moves, unsigned seed) {
  Mat Phi, Gamma;
  condense(plant, Phi, Gamma);
  Problem p;
  p.name = name;
  p.moves = moves;
  p.nu = plant.B.cols();
  p.n = plant.Nu * p.nu;
  const Index n = p.n, nu = p.nu, ny = plant.C.rows();
  p.D = Mat::Identity(n, n);
  for (Index l = 1; l < plant.Nu; ++l)
    p.D.block(l * nu, (l - 1) * nu, nu, nu) = -Mat::Identity(nu, nu);
  p.H = Gamma.transpose() * Gamma + kMoveWeight * p.D.transpose() * p.D;
  p.H = 0.5 * (p.H + p.H.transpose()).eval();
  p.lower = plant.u_min.replicate(plant.Nu, 1);
  p.upper = plant.u_max.replicate(plant.Nu, 1);
  dmpc::ActiveSetBoxQpSolver<double> box(p.H);
  Mat G(2 * n, n);
  G << Mat::Identity(n, n), p.D;
  dmpc::DenseQpSolver<double> dense(p.H, G);
  std::mt19937 gen(seed);
  std::normal_distribution<double> noise(0.0, plant.noise);
  std::uniform_real_distribution<double> level(-plant.setpoint_range, plant.setpoint_range);
  Vec x = Vec::Zero(plant.A.rows()), setpoint = Vec::Zero(ny), z = Vec::Zero(n);
  Vec u_prev = Vec::Zero(nu), c = Vec::Zero(n), lambda(2 * n), rl(n), ru(n);
  Vec lo2(2 * n), hi2(2 * n);
  std::vector<int> state(size_t(2 * n), 0), last(size_t(2 * n), 0);
  for (Index k = 0; k < kSteps; ++k) {
    if (k % 25 == 0)
      for (Index i = 0; i < ny; ++i)
        if (k == 0 || gen() % 3 == 0) setpoint[i] = level(gen);
    c.head(nu) = u_prev;
    const Vec f = Gamma.transpose() * (Phi * x - setpoint.replicate(plant.Np, 1)) -
                  kMoveWeight * p.D.transpose() * c;
    p.f.push_back(f);
    lambda.setZero();
    if (!moves) {
      z.setZero();
      const auto r = box.solve(f, p.lower, p.upper, z, {});
      if (r.status != dmpc::QpStatus::Solved) throw std::runtime_error(name + ": reference failed");
      lambda.head(n) = box.multipliers();
    } else {
      for (Index l = 0; l < plant.Nu; ++l) {
        rl.segment(l * nu, nu) = -plant.du_max;
        ru.segment(l * nu, nu) = plant.du_max;
      }
      rl.head(nu) += u_prev;
      ru.head(nu) += u_prev;
      p.row_lower.push_back(rl);
      p.row_upper.push_back(ru);
      lo2 << p.lower, rl;
      hi2 << p.upper, ru;
      const auto r = dense.solve(f, lo2, hi2, z);
      if (r.status != dmpc::QpStatus::Solved) throw std::runtime_error(name + ": reference failed");
      lambda = dense.multipliers();
    }
    const double v = kkt_violation(p, k, z, lambda);
    if (!(v <= kKktTolerance))
      throw std::runtime_error(name + ": reference violates KKT at QP " + std::to_string(k) +
                               " by " + std::to_string(v));
    p.optimum.push_back(z);
    for (Index i = 0; i < 2 * n; ++i) state[size_t(i)] = lambda[i] < 0 ? -1 : lambda[i] > 0 ? 1 : 0;
    if (k > 0)
      for (size_t i = 0; i < state.size(); ++i) p.active_changes += state[i] != last[i];
    last = state;
    for (Index i = 0; i < x.size(); ++i) x[i] += noise(gen);
    x = plant.A * x + plant.B * z.head(nu);
    u_prev = z.head(nu);
  }
  return p;
}

// One solver on one problem: start() before the first QP of a replay (clears warm starts),
// solve(k) the k-th QP in order; z() its answer.
struct Runner {
  std::function<void()> start;
  std::function<long(size_t)> solve;
  std::function<const Vec&()> z;
  std::shared_ptr<long> failures = std::make_shared<long>(0);  // solves not reported solved
};
using Factory = std::function<Runner(const Problem&)>;

struct SolverEntry {
  std::string name;
  bool box, moves;  // which problems it takes
  Factory make;
};

Mat stacked_rows(const Problem& p) {
  Mat G(2 * p.n, p.n);
  G << Mat::Identity(p.n, p.n), p.D;
  return G;
}

// The FGM with a warm start from the previous answer shifted by one sample, optionally
// Jacobi-scaled as the controllers do (z = S y, S = diag(H)^-1/2).
// An absolute accuracy on z is one of accuracy / max_i s_i on y = S^-1 z.
Runner fgm_runner(const Problem& p, dmpc::BoxQpSettings<double> settings, bool scaled) {
  struct St {
    dmpc::BoxQpSolver<double> solver;
    Vec s, f, lo, hi, y, z;
    bool first = true;
  };
  auto st = std::make_shared<St>();
  st->s = scaled ? Vec(p.H.diagonal().cwiseSqrt().cwiseInverse()) : Vec::Ones(p.n);
  settings.accuracy /= st->s.maxCoeff();
  st->solver.setup(st->s.asDiagonal() * p.H * st->s.asDiagonal(), settings);
  st->lo = p.lower.cwiseQuotient(st->s);
  st->hi = p.upper.cwiseQuotient(st->s);
  st->f.resize(p.n);
  st->y = Vec::Zero(p.n);
  st->z = Vec::Zero(p.n);
  const Index nu = p.nu;
  auto fails = std::make_shared<long>(0);
  return {[st] {
            st->first = true;
            st->y.setZero();
          },
          [st, &p, nu, fails](size_t k) {
            if (!st->first) shift_plan(st->y, nu);
            st->first = false;
            st->f = p.f[k].cwiseProduct(st->s);
            const auto r = st->solver.solve(st->f, st->lo, st->hi, st->y);
            st->z = st->y.cwiseProduct(st->s);
            if (r.status != dmpc::QpStatus::Solved) ++*fails;
            return long(r.iterations);
          },
          [st]() -> const Vec& { return st->z; }, fails};
}

Runner gi_runner(const Problem& p, bool warm) {
  struct St {
    dmpc::DenseQpSolver<double> solver;
    Vec lo, hi, z;
  };
  auto st = std::make_shared<St>();
  const Index n = p.n;
  st->solver.setup(p.H, p.moves ? stacked_rows(p) : Mat(Mat::Identity(n, n)));
  st->lo.resize(p.rows());
  st->hi.resize(p.rows());
  st->lo.head(n) = p.lower;
  st->hi.head(n) = p.upper;
  st->z = Vec::Zero(n);
  auto fails = std::make_shared<long>(0);
  return {[st] { st->solver.reset_warm_start(); },
          [st, &p, n, fails, warm](size_t k) {
            if (p.moves) {
              st->lo.tail(n) = p.row_lower[k];
              st->hi.tail(n) = p.row_upper[k];
            }
            const auto r = warm ? st->solver.solve_warm(p.f[k], st->lo, st->hi, st->z)
                                : st->solver.solve(p.f[k], st->lo, st->hi, st->z);
            if (r.status != dmpc::QpStatus::Solved) ++*fails;
            return long(r.iterations);
          },
          [st]() -> const Vec& { return st->z; }, fails};
}

// Cold: empty working set, z = 0. Warm: the previous working set and answer as they are.
// Shifted: both shifted by one sample. Controller: the working set as it is, the answer shifted
// (what ConstrainedSolver does with BoxSolver::ActiveSet).
enum class Start { Cold, Warm, Shifted, Controller };

Runner active_set_runner(const Problem& p, Start start, bool scaled = false) {
  using Solver = dmpc::ActiveSetBoxQpSolver<double>;
  struct St {
    Solver solver;
    Solver::ActiveSet active;
    Vec s, f, lo, hi, y, z;  // y = z / s, the scaled variable
    bool first = true;
  };
  auto st = std::make_shared<St>();
  st->s = scaled ? Vec(p.H.diagonal().cwiseSqrt().cwiseInverse()) : Vec::Ones(p.n);
  dmpc::ActiveSetSettings<double> settings;
  if (start == Start::Controller) settings.max_iterations = 2000;  // SolverOptions' default
  st->solver.setup(st->s.asDiagonal() * p.H * st->s.asDiagonal(), settings);
  st->lo = p.lower.cwiseQuotient(st->s);
  st->hi = p.upper.cwiseQuotient(st->s);
  st->f.resize(p.n);
  st->active.assign(size_t(p.n), dmpc::BoundState::Free);
  st->y = Vec::Zero(p.n);
  st->z = Vec::Zero(p.n);
  const Index nu = p.nu;
  auto fails = std::make_shared<long>(0);
  return {[st] { st->first = true; },
          [st, &p, nu, start, fails](size_t k) {
            if (st->first || start == Start::Cold) {
              st->y.setZero();
              std::fill(st->active.begin(), st->active.end(), dmpc::BoundState::Free);
            } else {
              st->active = st->solver.active_set();  // same size: no allocation
              if (start == Start::Shifted) shift_plan(st->active, nu);
              if (start == Start::Shifted || start == Start::Controller) shift_plan(st->y, nu);
            }
            st->first = false;
            st->f = p.f[k].cwiseProduct(st->s);
            const auto r = st->solver.solve(st->f, st->lo, st->hi, st->y, st->active);
            st->z = st->y.cwiseProduct(st->s);
            if (r.status != dmpc::QpStatus::Solved) ++*fails;
            return long(r.iterations);
          },
          [st]() -> const Vec& { return st->z; }, fails};
}

#ifdef DMPC_BENCH_QPOASES
// qpOASES keeps pointers to H and A: they live in the state.
Runner qpoases_runner(const Problem& p) {
  struct St {
    RowMat H, A;
    Vec z, g;
    std::unique_ptr<qpOASES::QProblemB> box;
    std::unique_ptr<qpOASES::QProblem> general;
    bool first = true;
  };
  auto st = std::make_shared<St>();
  st->H = p.H;
  st->A = p.D;
  st->z = Vec::Zero(p.n);
  st->g = Vec::Zero(p.n);
  const int n = int(p.n);
  auto fails = std::make_shared<long>(0);
  return {[st, &p, n] {
            st->first = true;
            if (p.moves) {
              st->general = std::make_unique<qpOASES::QProblem>(n, n);
              qpOASES::Options opt;
              opt.setToMPC();
              opt.printLevel = qpOASES::PL_NONE;
              st->general->setOptions(opt);
            } else {
              st->box = std::make_unique<qpOASES::QProblemB>(n);
              qpOASES::Options opt;
              opt.printLevel = qpOASES::PL_NONE;
              st->box->setOptions(opt);
            }
          },
          [st, &p, fails](size_t k) {
            qpOASES::int_t nwsr = 100000;
            qpOASES::returnValue rv;
            st->g = p.f[k];
            if (p.moves) {
              const double* rl = p.row_lower[k].data();
              const double* ru = p.row_upper[k].data();
              rv = st->first ? st->general->init(st->H.data(), st->g.data(), st->A.data(),
                                                 p.lower.data(), p.upper.data(), rl, ru, nwsr)
                             : st->general->hotstart(st->g.data(), p.lower.data(), p.upper.data(),
                                                     rl, ru, nwsr);
              st->general->getPrimalSolution(st->z.data());
            } else {
              rv = st->first
                       ? st->box->init(st->H.data(), st->g.data(), p.lower.data(), p.upper.data(),
                                       nwsr)
                       : st->box->hotstart(st->g.data(), p.lower.data(), p.upper.data(), nwsr);
              st->box->getPrimalSolution(st->z.data());
            }
            st->first = false;
            if (rv != qpOASES::SUCCESSFUL_RETURN) ++*fails;
            return long(nwsr);
          },
          [st]() -> const Vec& { return st->z; }, fails};
}
#endif

#ifdef DMPC_BENCH_OSQP
Runner osqp_runner(const Problem& p) {
  struct Csc {
    std::vector<OSQPFloat> x;
    std::vector<OSQPInt> i, p;
    OSQPCscMatrix m{};
    void set(const Mat& M, bool upper_only) {
      x.clear();
      i.clear();
      p.assign(1, 0);
      for (Index c = 0; c < M.cols(); ++c) {
        for (Index r = 0; r < (upper_only ? c + 1 : M.rows()); ++r)
          if (M(r, c) != 0.0) {
            x.push_back(M(r, c));
            i.push_back(OSQPInt(r));
          }
        p.push_back(OSQPInt(x.size()));
      }
      OSQPCscMatrix_set_data(&m, OSQPInt(M.rows()), OSQPInt(M.cols()), OSQPInt(x.size()), x.data(),
                             i.data(), p.data());
    }
  };
  struct St {
    Csc P, A;
    Vec lo, hi, z;
    OSQPSettings settings{};
    OSQPSolver* solver = nullptr;
    ~St() {
      if (solver != nullptr) osqp_cleanup(solver);
    }
  };
  auto st = std::make_shared<St>();
  st->P.set(p.H, true);
  st->A.set(p.moves ? stacked_rows(p) : Mat(Mat::Identity(p.n, p.n)), false);
  st->lo.resize(p.rows());
  st->hi.resize(p.rows());
  st->lo.head(p.n) = p.lower;
  st->hi.head(p.n) = p.upper;
  st->z = Vec::Zero(p.n);
  osqp_set_default_settings(&st->settings);
  st->settings.verbose = 0;
  st->settings.eps_abs = 1e-9;
  st->settings.eps_rel = 1e-9;
  st->settings.polishing = 1;
  st->settings.max_iter = 1000000;
  auto fails = std::make_shared<long>(0);
  return {[st, &p] {
            if (st->solver != nullptr) osqp_cleanup(st->solver);
            st->solver = nullptr;
            if (p.moves) {
              st->lo.tail(p.n) = p.row_lower[0];
              st->hi.tail(p.n) = p.row_upper[0];
            }
            if (osqp_setup(&st->solver, &st->P.m, p.f[0].data(), &st->A.m, st->lo.data(),
                           st->hi.data(), OSQPInt(p.rows()), OSQPInt(p.n), &st->settings) != 0)
              throw std::runtime_error("osqp_setup failed");
          },
          [st, &p, fails](size_t k) {
            if (p.moves) {
              st->lo.tail(p.n) = p.row_lower[k];
              st->hi.tail(p.n) = p.row_upper[k];
            }
            osqp_update_data_vec(st->solver, p.f[k].data(), st->lo.data(), st->hi.data());
            osqp_solve(st->solver);
            if (st->solver->info->status_val != OSQP_SOLVED) ++*fails;
            for (Index i = 0; i < p.n; ++i) st->z[i] = st->solver->solution->x[i];
            return long(st->solver->info->iter);
          },
          [st]() -> const Vec& { return st->z; }, fails};
}
#endif

std::vector<SolverEntry> solvers() {
  dmpc::BoxQpSettings<double> controller_fgm;  // SolverOptions<double> defaults
  controller_fgm.tolerance = 1e-9;
  controller_fgm.max_iterations = 2000;
  std::vector<SolverEntry> s = {
      {"default_box", true, false,
       [](const Problem& p) { return active_set_runner(p, Start::Controller, true); }},
      {"fgm_controller", true, false,
       [=](const Problem& p) { return fgm_runner(p, controller_fgm, true); }},
      {"default_general", false, true, [](const Problem& p) { return gi_runner(p, true); }},
      {"fgm", true, false,
       [](const Problem& p) { return fgm_runner(p, dmpc::BoxQpSettings<double>(), false); }},
      {"fgm_absolute_1e-8", true, false,
       [](const Problem& p) {
         dmpc::BoxQpSettings<double> st;
         st.stopping = dmpc::FgmStopping::Absolute;
         st.accuracy = 1e-8;
         st.max_iterations = 1000000;
         return fgm_runner(p, st, true);
       }},
      {"fgm_certified_1e-6", true, false,
       [](const Problem& p) {
         dmpc::BoxQpSettings<double> st;
         st.stopping = dmpc::FgmStopping::Certified;
         st.accuracy = 1e-6;
         st.max_iterations = 100000000;
         return fgm_runner(p, st, true);
       }},
      {"goldfarb_idnani", true, true, [](const Problem& p) { return gi_runner(p, false); }},
      {"dense_warm", true, true, [](const Problem& p) { return gi_runner(p, true); }},
      {"active_set_cold", true, false,
       [](const Problem& p) { return active_set_runner(p, Start::Cold); }},
      {"active_set_warm", true, false,
       [](const Problem& p) { return active_set_runner(p, Start::Warm); }},
      {"active_set_warm_shifted", true, false,
       [](const Problem& p) { return active_set_runner(p, Start::Shifted); }},
  };
#ifdef DMPC_BENCH_QPOASES
  s.push_back({"qpoases_qproblemb", true, false, qpoases_runner});
  s.push_back({"qpoases_qproblem", false, true, qpoases_runner});
#endif
#ifdef DMPC_BENCH_OSQP
  s.push_back({"osqp", true, true, osqp_runner});
#endif
  return s;
}

const std::vector<Problem>& problems() {
  static const std::vector<Problem> all = [] {
    std::vector<Problem> v;
    std::vector<std::pair<std::string, Plant>> plants;
#ifdef DMPC_BENCH_FOUR_TANK
    plants.emplace_back("four_tank", four_tank());
#endif
    plants.emplace_back("chain10", chain(10));
    plants.emplace_back("chain50", chain(50));
    unsigned seed = 7;
    for (const auto& [name, plant] : plants) {
      v.push_back(record(name + "_box", plant, false, seed));
      v.push_back(record(name + "_moves", plant, true, seed));
      ++seed;
    }
    return v;
  }();
  return all;
}

struct Measured {
  std::vector<double> us;  // every timed solve
  std::vector<long> iterations;
  double max_error = 0;
  long failures = 0;  // in the first replay
};

double quantile(std::vector<double> v, double q) {
  std::sort(v.begin(), v.end());
  return v.empty() ? 0.0 : v[std::min(v.size() - 1, size_t(q * double(v.size())))];
}

Measured measure(const Problem& p, Runner& r, int replays) {
  Measured m;
  *r.failures = 0;
  m.us.reserve(size_t(replays) * p.f.size());
  using Clock = std::chrono::steady_clock;
  for (int rep = 0; rep < replays; ++rep) {
    r.start();
    for (size_t k = 0; k < p.f.size(); ++k) {
      const auto t0 = Clock::now();
      const long its = r.solve(k);
      const auto t1 = Clock::now();
      m.us.push_back(std::chrono::duration<double, std::micro>(t1 - t0).count());
      if (rep == 0) {
        if (k + 1 == p.f.size()) m.failures = *r.failures;
        m.iterations.push_back(its);
        m.max_error = std::max(m.max_error, (r.z() - p.optimum[k]).lpNorm<Eigen::Infinity>());
      }
    }
  }
  return m;
}

int write_json(const std::string& file, int replays) {
  std::ofstream out(file);
  if (!out) {
    std::cerr << "bench_qp: cannot write " << file << "\n";
    return 1;
  }
  char buf[512];
  out << "{\"replays\": " << replays << ", \"qps_per_sequence\": " << kSteps << ", \"problems\": [";
  bool first_problem = true;
  for (const Problem& p : problems()) {
    out << (first_problem ? "\n" : ",\n");
    first_problem = false;
    std::snprintf(buf, sizeof buf,
                  "  {\"name\": \"%s\", \"n\": %ld, \"m\": %ld, \"active_set_changes\": %ld, "
                  "\"solvers\": {",
                  p.name.c_str(), long(p.n), long(p.rows()), p.active_changes);
    out << buf;
    bool first_solver = true;
    if (!p.moves) {  // the certified count of the scaled box QP (accuracy 1e-6 on z)
      const Vec sc = p.H.diagonal().cwiseSqrt().cwiseInverse();
      const dmpc::BoxQpSolver<double> fgm(sc.asDiagonal() * p.H * sc.asDiagonal());
      const Vec width = (p.upper - p.lower).cwiseQuotient(sc);
      std::fprintf(stderr, "%-18s certified FGM count for 1e-6: %ld (kappa of the scaled H %.4g)\n",
                   p.name.c_str(),
                   long(fgm.certified_iterations(1e-6 / sc.maxCoeff(), width.norm())),
                   fgm.lipschitz() / fgm.strong_convexity());
    }
    for (const SolverEntry& e : solvers()) {
      if (!(p.moves ? e.moves : e.box)) continue;
      Runner r = e.make(p);
      const Measured m = measure(p, r, replays);
      std::vector<double> its(m.iterations.begin(), m.iterations.end());
      std::snprintf(buf, sizeof buf,
                    "%s\n    \"%s\": {\"median_us\": %.4g, \"p99_us\": %.4g, \"max_us\": %.4g, "
                    "\"max_error\": %.3g, \"iterations_median\": %.6g, \"failures\": %ld}",
                    first_solver ? "" : ",", e.name.c_str(), quantile(m.us, 0.5),
                    quantile(m.us, 0.99), quantile(m.us, 1.0), m.max_error, quantile(its, 0.5),
                    m.failures);
      out << buf;
      first_solver = false;
      std::fprintf(stderr,
                   "%-18s %-24s median %9.3f us  p99 %9.3f us  max_error %.2e  failures %ld\n",
                   p.name.c_str(), e.name.c_str(), quantile(m.us, 0.5), quantile(m.us, 0.99),
                   m.max_error, m.failures);
    }
    out << "}}";
  }
  out << "\n]}\n";
  return 0;
}

// Google Benchmark: one QP per iteration, the sequence in order (restarted at its end, which
// re-runs start() inside the timing once per 500 QPs). The accuracy is --json's business: no
// error is computed here, so nothing but the solves is timed.
void run_benchmark(benchmark::State& state, const Problem* p, const SolverEntry* e) {
  Runner r = e->make(*p);
  r.start();
  size_t k = 0;
  std::vector<long> its;
  its.reserve(1 << 20);
  for (auto _ : state) {
    its.push_back(r.solve(k));
    benchmark::DoNotOptimize(r.z().data());
    if (++k == p->f.size()) {
      k = 0;
      r.start();
    }
  }
  std::sort(its.begin(), its.end());
  state.counters["n"] = double(p->n);
  state.counters["iterations_median"] = its.empty() ? 0.0 : double(its[its.size() / 2]);
}

}  // namespace

int main(int argc, char** argv) {
  std::string json;
  int replays = 5;
  std::vector<char*> rest;
  for (int i = 0; i < argc; ++i) {
    if (std::strcmp(argv[i], "--json") == 0 && i + 1 < argc) {
      json = argv[++i];
    } else if (std::strcmp(argv[i], "--replays") == 0 && i + 1 < argc) {
      replays = std::max(1, std::atoi(argv[++i]));
    } else {
      rest.push_back(argv[i]);
    }
  }
  try {
    if (!json.empty()) return write_json(json, replays);
    static const std::vector<SolverEntry> entries = solvers();
    for (const Problem& p : problems())
      for (const SolverEntry& e : entries)
        if (p.moves ? e.moves : e.box)
          benchmark::RegisterBenchmark((p.name + "/" + e.name).c_str(), run_benchmark, &p, &e)
              ->Unit(benchmark::kMicrosecond);
  } catch (const std::exception& ex) {
    std::cerr << "bench_qp: " << ex.what() << "\n";
    return 1;
  }
  int n = int(rest.size());
  benchmark::Initialize(&n, rest.data());
  benchmark::RunSpecifiedBenchmarks();
  benchmark::Shutdown();
  return 0;
}
