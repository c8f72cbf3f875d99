// Constrained control (conventions section 5): inactive bounds change nothing, the constrained
// decision is optimal among feasible plans (checked by rollout), the CP-DMPC clamp equals a
// general QP of the same scalar problem, bounds hold in closed loop, infeasible and conflicting
// bounds give a defined answer and a status, the Riccati terminal cost solves its equation.
#include <dmpc/analysis/simulation.hpp>
#include <dmpc/analysis/stability.hpp>
#include <dmpc/control/controller.hpp>
#include <dmpc/solvers/qp.hpp>
#include <dmpc/solvers/riccati.hpp>

#include <gtest/gtest.h>

#include <iostream>

#include "test_systems.hpp"

namespace {

using namespace dmpc_test;
using dmpc::Scheme;
using Tuning = dmpc::Tuning<double>;
using Bounds = dmpc::Bounds<double>;
using dmpc::detail::ConstraintPath;
const double inf = std::numeric_limits<double>::infinity();

Vec vec(std::initializer_list<double> v) {
  Vec out(static_cast<Index>(v.size()));
  Index i = 0;
  for (double x : v) out(i++) = x;
  return out;
}

// Bounds for the two-tank model (1 input, 1 output per subsystem).
Bounds box(double umin, double umax, double dumin = -inf, double dumax = inf, double ymin = -inf,
           double ymax = inf) {
  Bounds b;
  if (std::isfinite(umin) || std::isfinite(umax)) {
    b.u_min = vec({umin});
    b.u_max = vec({umax});
  }
  if (std::isfinite(dumin) || std::isfinite(dumax)) {
    b.du_min = vec({dumin});
    b.du_max = vec({dumax});
  }
  if (std::isfinite(ymin) || std::isfinite(ymax)) {
    b.y_min = vec({ymin});
    b.y_max = vec({ymax});
  }
  return b;
}

dmpc::SimulationLog<double> run(const dmpc::CoupledModel<double>& m, const Tuning& t, Scheme s,
                                Index steps, const Vec& r) {
  auto ctl = dmpc::make_controller(m, t, s);
  return dmpc::simulate<double>(m, *ctl, Vec::Zero(m.total_states()), Vec::Zero(m.total_inputs()),
                                steps, dmpc::constant_reference<double>(r));
}

struct BoundCase {
  const char* name;
  Bounds b;
};

std::vector<BoundCase> far_bounds() {
  return {{"u", box(-1e3, 1e3)},
          {"du", box(-inf, inf, -1e3, 1e3)},
          {"u+du", box(-1e3, 1e3, -1e3, 1e3)},
          {"u+du+y", box(-1e3, 1e3, -1e3, 1e3, -1e3, 1e3)},
          {"y", box(-inf, inf, -inf, inf, -1e3, 1e3)}};
}

TEST(Constraints, InactiveBoundsGiveTheUnconstrainedLaw) {
  const auto m = two_tanks(0.4);
  Tuning t =
      Tuning::uniform(m, {.horizon = dmpc::Horizon::make(10, 3), .move_weight = 0.1, .beta = 0.6});
  const Vec r = vec({0.5, -0.3});
  for (Scheme s : {Scheme::Centralized, Scheme::Distributed, Scheme::PlanningSet}) {
    const auto free = run(m, t, s, 80, r);
    for (const auto& c : far_bounds()) {
      Tuning tb = t;
      tb.bounds = {c.b, c.b};
      const auto con = run(m, tb, s, 80, r);
      EXPECT_LT((free.u - con.u).cwiseAbs().maxCoeff(), 1e-7)
          << dmpc::to_string(s) << " " << c.name;
    }
  }
}

TEST(Constraints, EveryPathIsChosenAsDocumented) {
  const auto m = two_tanks(0.4);
  auto path = [&](Scheme s, const Bounds& b,
                  dmpc::ConstraintHandling h = dmpc::ConstraintHandling::Exact) {
    Tuning t = Tuning::uniform(
        m, {.horizon = dmpc::Horizon::make(10, 3), .move_weight = 0.1, .beta = 0.6});
    t.bounds = {b, b};
    t.constraint_handling = h;
    return dmpc::LocalController<double>::make(m, 0, t, s).constraint_path();
  };
  EXPECT_EQ(path(Scheme::PlanningSet, box(-1, 1, -0.1, 0.1)), ConstraintPath::Clamp);
  EXPECT_EQ(path(Scheme::PlanningSet, box(-1, 1, -0.1, 0.1, 0, 1)), ConstraintPath::Scalar1D);
  EXPECT_EQ(path(Scheme::Distributed, box(-inf, inf, -0.1, 0.1)), ConstraintPath::BoxDecision);
  EXPECT_EQ(path(Scheme::Distributed, box(-1, 1)), ConstraintPath::BoxLevels);
  EXPECT_EQ(path(Scheme::Distributed, box(-1, 1, -0.1, 0.1)), ConstraintPath::Dense);
  EXPECT_EQ(path(Scheme::Distributed, box(-1, 1), dmpc::ConstraintHandling::Saturate),
            ConstraintPath::Saturate);
  EXPECT_EQ(path(Scheme::Distributed, Bounds{}), ConstraintPath::None);
}

// Rollout of the CMPC problem: the cost sum_i J_i of a joint plan and its feasibility.
struct CentralProblem {
  dmpc::CoupledModel<double> m;
  Tuning t;
  Vec x0, x1, u_prev;
  Mat ref;
  double cost(const Vec& th) const {
    const Index Np = t.horizon.prediction, Nu = t.horizon.control, nu = m.total_inputs();
    double J = 0;
    for (Index i = 0; i < m.subsystems(); ++i) {
      const auto& s = m.subsystem(i);
      const Index o = m.state_offset(i), n = m.states(i);
      Vec dx = x1.segment(o, n) - x0.segment(o, n), y = s.C * x1.segment(o, n);
      for (Index l = 0; l < Np; ++l) {
        Vec next = s.A * dx;
        if (l < Nu)
          for (Index j = 0; j < m.subsystems(); ++j)
            next += m.input_matrix(i, j) * th.segment(l * nu + m.input_offset(j), m.inputs(j));
        dx = next;
        y += s.C * dx;
        const Vec e = y - ref.block(m.output_offset(i), l, m.outputs(i), 1);
        J += e.dot(t.weights[i].Q * e);
      }
      for (Index l = 0; l < Nu; ++l) {
        const Vec du = th.segment(l * nu + m.input_offset(i), m.inputs(i));
        J += du.dot(t.weights[i].R * du);
      }
    }
    return J;
  }
  bool feasible(const Vec& th, double slack = 1e-9) const {
    const Index Nu = t.horizon.control, nu = m.total_inputs();
    Vec u = u_prev;
    for (Index l = 0; l < Nu; ++l) {
      const Vec du = th.segment(l * nu, nu);
      u += du;
      for (Index c = 0; c < nu; ++c) {
        const auto& b =
            t.bounds[static_cast<size_t>(c)];  // two_tanks: input c belongs to subsystem c
        if (du(c) < b.du_min(0) - slack || du(c) > b.du_max(0) + slack) return false;
        if (u(c) < b.u_min(0) - slack || u(c) > b.u_max(0) + slack) return false;
      }
    }
    return true;
  }
};

TEST(Constraints, CentralizedSolutionIsOptimalAmongFeasiblePlans) {
  CentralProblem p{two_tanks(0.4),   {},   vec({0, 0, 0, 0}), vec({0, 0, 0, 0}),
                   vec({0.2, -0.1}), Mat()};
  p.t = Tuning::uniform(p.m, {.horizon = dmpc::Horizon::make(10, 3), .move_weight = 0.05});
  p.t.bounds = {box(-0.3, 0.5, -0.15, 0.15), box(-0.3, 0.3, -0.15, 0.15)};  // dense QP path
  p.ref = Mat::Constant(2, 10, 1.0);
  p.ref.row(1).setConstant(-1.0);
  dmpc::CentralizedMpc<double> ctl(p.m, p.t);
  ctl.set_full_plan(true);
  ctl.reset(p.x0, p.u_prev);
  Vec u(2);
  ctl.step(p.x1, p.ref, u);
  EXPECT_EQ(ctl.last_reports()[0].status, dmpc::StepStatus::Solved);
  const Vec th = ctl.law().decision();
  ASSERT_TRUE(p.feasible(th));
  // Bounds are active (else the test proves nothing): the unconstrained plan is infeasible.
  EXPECT_GT(th.cwiseAbs().maxCoeff(), 0.149);
  const double J = p.cost(th);
  std::mt19937 gen(8);
  int tried = 0;
  for (int k = 0; k < 4000 && tried < 300; ++k) {
    const Vec cand = th + random_vector(gen, th.size(), 0.02);
    if (!p.feasible(cand, 0.0)) continue;
    ++tried;
    EXPECT_GE(p.cost(cand), J - 1e-9 * (1 + J));
  }
  EXPECT_GT(tried, 50);
}

TEST(Constraints, CpDmpcClampEqualsAGeneralQpOfTheScalarProblem) {
  const auto m = two_tanks(0.4);
  Tuning t =
      Tuning::uniform(m, {.horizon = dmpc::Horizon::make(10, 4), .move_weight = 0.05, .beta = 0.7});
  const Bounds b = box(-0.2, 0.25, -0.08, 0.1);
  t.bounds = {b, b};
  std::mt19937 gen(3);
  for (int trial = 0; trial < 40; ++trial) {
    auto ctl = dmpc::LocalController<double>::make(m, 0, t, Scheme::PlanningSet);
    ASSERT_EQ(ctl.constraint_path(), ConstraintPath::Clamp);
    const Vec u_prev = random_vector(gen, 1, 0.1).cwiseMax(-0.2).cwiseMin(0.25);
    const Vec x0 = random_vector(gen, 2), x1 = random_vector(gen, 2);
    ctl.reset(x0, u_prev);
    auto inbox = ctl.make_inbox();
    const Mat ref = random_matrix(gen, 1, 10, 2.0);
    ctl.step(x1, ref, inbox);
    const double d = ctl.decision()(0);
    // The same scalar problem for the general dense QP: 0.5 h d^2 + f d with f = -h d_unc and
    // the rows beta^l d in [du_min, du_max], (sum_{m<=l} beta^m) d in [u_min - u, u_max - u].
    auto free = dmpc::LocalController<double>::make(
        m, 0,
        Tuning::uniform(m,
                        {.horizon = dmpc::Horizon::make(10, 4), .move_weight = 0.05, .beta = 0.7}),
        Scheme::PlanningSet);
    free.reset(x0, u_prev);
    free.step(x1, ref, inbox);
    const double d_unc = free.decision()(0), h = free.hessian()(0, 0);
    Mat G(8, 1);
    Vec lo(8), hi(8);
    double p = 1, s = 0;
    for (Index l = 0; l < 4; ++l, p *= 0.7) {
      s += p;
      G(l, 0) = p;
      lo(l) = -0.08;
      hi(l) = 0.1;
      G(4 + l, 0) = s;
      lo(4 + l) = -0.2 - u_prev(0);
      hi(4 + l) = 0.25 - u_prev(0);
    }
    dmpc::DenseQpSolver<double> qp(Mat::Constant(1, 1, h), G);
    Vec z(1);
    const auto r = qp.solve(Vec::Constant(1, -h * d_unc), lo, hi, z);
    ASSERT_EQ(r.status, dmpc::QpStatus::Solved);
    EXPECT_NEAR(d, z(0), 1e-10);
  }
}

// The best of 200,001 evenly spaced points of [lo, hi] for a scalar cost J: (argmin, min).
template <typename Cost>
std::pair<double, double> grid_minimum(const Cost& J, double lo, double hi) {
  double best = lo, best_J = J(lo);
  for (int k = 1; k <= 200000; ++k) {
    const double d = lo + (hi - lo) * k / 200000.0;
    const double v = J(d);
    if (v < best_J) {
      best_J = v;
      best = d;
    }
  }
  return {best, best_J};
}

TEST(Constraints, ScalarSoftPathMinimisesThePenalisedCost) {
  // CP-DMPC with n_ui = 1 and soft output bounds: compare with a fine grid of the penalised
  // cost evaluated by rollout (prediction + penalty written in the test).
  const auto m = two_tanks(0.4);
  Tuning t =
      Tuning::uniform(m, {.horizon = dmpc::Horizon::make(8, 3), .move_weight = 0.05, .beta = 0.5});
  Bounds b = box(-1.0, 1.0, -0.5, 0.5, -0.05, 0.2);
  b.output_penalty = 5.0;  // small, so that the soft bound trades off against tracking
  b.output_penalty_quadratic = 2.0;
  t.bounds = {b, b};
  auto ctl = dmpc::LocalController<double>::make(m, 0, t, Scheme::PlanningSet);
  ASSERT_EQ(ctl.constraint_path(), ConstraintPath::Scalar1D);
  const Vec x0 = vec({0.0, 0.0}), x1 = vec({0.05, 0.02});
  ctl.reset(x0, Vec::Zero(1));
  auto inbox = ctl.make_inbox();
  const Mat ref = Mat::Constant(1, 8, 0.6);  // far above y_max: the soft bound binds
  ctl.step(x1, ref, inbox);
  const double d = ctl.decision()(0);
  const auto& s = m.subsystem(0);
  const Mat B0 = m.input_matrix(0, 0);
  auto J = [&](double dd) {
    Vec dx = x1 - x0, y = s.C * x1;
    double cost = 0, pw = 1;
    for (Index l = 0; l < 8; ++l) {
      const double du = l < 3 ? pw * dd : 0.0;
      if (l < 3) {
        cost += 0.05 * du * du;
        pw *= 0.5;
      }
      dx = s.A * dx + B0 * du;
      y += s.C * dx;
      const double e = y(0) - 0.6;
      const double v = std::max({0.0, y(0) - 0.2, -0.05 - y(0)});
      cost += e * e + 5.0 * v + 2.0 * v * v;
    }
    return cost;
  };
  const auto [best, bestJ] = grid_minimum(J, -0.5, 0.5);  // the hard interval here
  EXPECT_NEAR(d, best, 2e-5);
  EXPECT_LE(J(d), bestJ + 1e-9);
}

// A survivor with soft output bounds and a dead peer whose fallback ramps (issue 13, part 4):
// its bounds see the peer's known moves (the free output response), so the decision is the
// best of a fine grid of the penalised cost by rollout, the peer's ramp written out by hand.
TEST(Constraints, DeadPeersRampEntersTheSoftOutputBounds) {
  const auto m = two_tanks(0.4);
  Tuning t =
      Tuning::uniform(m, {.horizon = dmpc::Horizon::make(8, 3), .move_weight = 0.05, .beta = 0.5});
  Bounds b = box(-1.0, 1.0, -0.5, 0.5, -0.05, 0.2);
  b.output_penalty = 5.0;
  b.output_penalty_quadratic = 2.0;
  t.bounds = {b, b};
  const double value = 0.8, rate = 0.3;  // from u_1(k-1) = -0.1: 0.3, 0.3, 0.3 over Nu = 3
  t.fallbacks = {dmpc::InputFallback<double>::hold(),
                 dmpc::InputFallback<double>::ramp(vec({value}), vec({rate}))};
  std::vector<double> decisions;
  for (const bool dead : {false, true}) {
    auto ctl = dmpc::LocalController<double>::make(m, 0, t, Scheme::PlanningSet);
    ASSERT_EQ(ctl.constraint_path(), ConstraintPath::Scalar1D);
    const Vec x0 = vec({0.0, 0.0}), x1 = vec({0.05, 0.02});
    ctl.reset(x0, Vec::Zero(1));
    auto inbox = ctl.make_inbox();
    if (dead) ctl.declare_dead(1, vec({-0.1}));
    const Mat ref = Mat::Constant(1, 8, 0.6);  // far above y_max: the soft bound binds
    ctl.step(x1, ref, inbox);
    const double d = ctl.decision()(0);
    const auto& s = m.subsystem(0);
    const Mat B0 = m.input_matrix(0, 0), B1 = m.input_matrix(0, 1);
    auto J = [&](double dd) {
      Vec dx = x1 - x0, y = s.C * x1;
      double cost = 0, pw = 1;
      for (Index l = 0; l < 8; ++l) {
        const double du = l < 3 ? pw * dd : 0.0;
        const double du_peer = dead && l < 3 ? rate : 0.0;  // -0.1 + 3 * 0.3 = 0.8: all three
        if (l < 3) {
          cost += 0.05 * du * du;
          pw *= 0.5;
        }
        dx = s.A * dx + B0 * du + B1 * du_peer;
        y += s.C * dx;
        const double e = y(0) - 0.6;
        const double v = std::max({0.0, y(0) - 0.2, -0.05 - y(0)});
        cost += e * e + 5.0 * v + 2.0 * v * v;
      }
      return cost;
    };
    const auto [best, bestJ] = grid_minimum(J, -0.5, 0.5);
    EXPECT_NEAR(d, best, 2e-5) << "dead " << dead;
    EXPECT_LE(J(d), bestJ + 1e-9) << "dead " << dead;
    decisions.push_back(d);
  }
  EXPECT_GT(std::abs(decisions[1] - decisions[0]), 1e-2);  // the ramp does matter
}

TEST(Constraints, BoundsHoldInClosedLoopForEverySchemeAndPath) {
  const auto m = two_tanks(0.4);
  const Vec r = vec({1.0, -0.8});  // large steps: the bounds bind
  for (const auto& c :
       std::vector<BoundCase>{{"u", box(-0.3, 0.35)},
                              {"du", box(-inf, inf, -0.02, 0.03)},
                              {"u+du", box(-0.3, 0.35, -0.02, 0.03)},
                              {"u+du+y", box(-0.3, 0.35, -0.02, 0.03, -0.6, 0.7)}}) {
    for (Scheme s : {Scheme::Centralized, Scheme::Distributed, Scheme::PlanningSet}) {
      Tuning t = Tuning::uniform(
          m, {.horizon = dmpc::Horizon::make(12, 3), .move_weight = 0.05, .beta = 0.7});
      t.bounds = {c.b, c.b};
      const auto log = run(m, t, s, 150, r);
      double worst = 0;
      for (Index k = 0; k < 150; ++k) {
        const Vec du = log.u.col(k) - (k ? Vec(log.u.col(k - 1)) : Vec::Zero(2));
        for (Index i = 0; i < 2; ++i) {
          if (c.b.u_min.size())
            worst = std::max({worst, c.b.u_min(0) - log.u(i, k), log.u(i, k) - c.b.u_max(0)});
          if (c.b.du_min.size())
            worst = std::max({worst, c.b.du_min(0) - du(i), du(i) - c.b.du_max(0)});
        }
      }
      EXPECT_LT(worst, 1e-7) << c.name << " " << dmpc::to_string(s);
      EXPECT_TRUE(log.u.allFinite());
    }
  }
}

// The box problems solved two ways (projected FGM, dense dual active set) from the same
// tuning: the same closed loop to the solvers' accuracy, and the path the option names.
TEST(Constraints, BoxSolverChoiceGivesTheSameClosedLoop) {
  const auto m = two_tanks(0.4);
  const Vec r = vec({1.0, -0.8});
  for (const auto& c :
       std::vector<BoundCase>{{"u", box(-0.3, 0.35)}, {"du", box(-inf, inf, -0.02, 0.03)}}) {
    for (Scheme s : {Scheme::Centralized, Scheme::Distributed}) {
      Tuning t = Tuning::uniform(m, {.horizon = dmpc::Horizon::make(12, 3), .move_weight = 0.05});
      t.bounds = {c.b, c.b};
      dmpc::ControllerOptions<double> fgm, dual, active;
      fgm.solver.tolerance = dual.solver.tolerance = 1e-12;
      dual.solver.box_solver = dmpc::BoxSolver::DualActiveSet;
      active.solver.box_solver = dmpc::BoxSolver::ActiveSet;
      auto run_with = [&](const dmpc::ControllerOptions<double>& o) {
        auto ctl = dmpc::make_controller(m, t, s, o);
        return dmpc::simulate<double>(m, *ctl, Vec::Zero(4), Vec::Zero(2), 150,
                                      dmpc::constant_reference<double>(r));
      };
      const auto a = run_with(fgm), b = run_with(dual), as = run_with(active);
      EXPECT_LT((a.u - b.u).cwiseAbs().maxCoeff(), 1e-6) << c.name << " " << dmpc::to_string(s);
      // the two exact methods (dual and primal active set) agree to rounding
      EXPECT_LT((as.u - b.u).cwiseAbs().maxCoeff(), 1e-10) << c.name << " " << dmpc::to_string(s);
      EXPECT_LT((as.y - b.y).cwiseAbs().maxCoeff(), 1e-10) << c.name << " " << dmpc::to_string(s);
      EXPECT_GT(
          (a.u -
           run(m, Tuning::uniform(m, {.horizon = dmpc::Horizon::make(12, 3), .move_weight = 0.05}),
               s, 150, r)
               .u)
              .cwiseAbs()
              .maxCoeff(),
          1e-3)
          << "the bounds must bind for the comparison to mean something";
    }
    const auto path = [&](dmpc::BoxSolver solver) {
      Tuning t = Tuning::uniform(m, {.horizon = dmpc::Horizon::make(12, 3), .move_weight = 0.05});
      t.bounds = {c.b, c.b};
      dmpc::SolverOptions<double> o;
      o.box_solver = solver;
      return dmpc::LocalController<double>::make(m, 0, t, Scheme::Distributed, o).constraint_path();
    };
    EXPECT_EQ(path(dmpc::BoxSolver::DualActiveSet), ConstraintPath::Dense) << c.name;
    EXPECT_NE(path(dmpc::BoxSolver::FastGradient), ConstraintPath::Dense) << c.name;
    EXPECT_EQ(path(dmpc::BoxSolver::ActiveSet), path(dmpc::BoxSolver::FastGradient)) << c.name;
  }
  EXPECT_STREQ(dmpc::to_string(dmpc::BoxSolver::ActiveSet), "active_set");
}

// The Dense path keeps DenseQpSolver's warm start from sample to sample; reset() drops it. The
// CMPC closed loop (general rows: input and move bounds, soft outputs) replayed on the same
// states by a controller reset before every step, i.e. solving every QP cold: the same inputs
// to rounding (the warm start changes the path of the solver, not its optimum).
TEST(Constraints, DenseWarmStartGivesTheColdClosedLoop) {
  const auto m = two_tanks(0.4);
  const Vec r = vec({1.0, -0.8});
  for (const auto& c :
       std::vector<BoundCase>{{"u+du", box(-0.3, 0.35, -0.02, 0.03)},
                              {"u+du+y", box(-0.3, 0.35, -0.02, 0.03, -0.6, 0.7)}}) {
    Tuning t = Tuning::uniform(m, {.horizon = dmpc::Horizon::make(12, 3), .move_weight = 0.05});
    t.bounds = {c.b, c.b};
    const Index steps = 150;
    auto warm = dmpc::make_controller(m, t, Scheme::Centralized);
    const auto log = dmpc::simulate<double>(m, *warm, Vec::Zero(4), Vec::Zero(2), steps,
                                            dmpc::constant_reference<double>(r));
    auto cold = dmpc::make_controller(m, t, Scheme::Centralized);
    const Mat preview = r.replicate(1, 12);
    Vec u(2);
    double worst = 0;
    for (Index k = 0; k < steps; ++k) {
      if (k == 0)
        cold->reset(Vec::Zero(4), Vec::Zero(2));
      else
        cold->reset(log.x.col(k - 1), log.u.col(k - 1));  // the same state, no warm start
      cold->step(log.x.col(k), preview, u);
      worst = std::max(worst, (u - log.u.col(k)).cwiseAbs().maxCoeff());
    }
    std::cout << "[ measured ] " << c.name << ": max |u_warm - u_cold| = " << worst << "\n";
    EXPECT_LT(worst, 1e-9) << c.name;  // measured: 3.5e-15 (u+du), 2.8e-11 (u+du+y)
    const auto unconstrained =
        run(m, Tuning::uniform(m, {.horizon = dmpc::Horizon::make(12, 3), .move_weight = 0.05}),
            Scheme::Centralized, steps, r);
    EXPECT_GT((log.u - unconstrained.u).cwiseAbs().maxCoeff(), 1e-3)
        << "the bounds must bind for the comparison to mean something";
  }
}

// CP-DMPC with two inputs in a subsystem solves a box QP in d_i (BoxDecision): the active set
// there gives the dual active set's closed loop, both exact.
TEST(Constraints, ActiveSetMatchesDualActiveSetForPlanningSetWithSeveralInputs) {
  const auto m = three_subsystems(11, 0.9, 0.3);
  for (const auto& name : {std::string("u"), std::string("du")}) {
    Tuning t = Tuning::uniform(
        m, {.horizon = dmpc::Horizon::make(10, 3), .move_weight = 0.05, .beta = 0.6});
    t.bounds.clear();
    for (Index i = 0; i < 3; ++i) {
      const Index nu = m.inputs(i);
      Bounds b;
      if (name == "u") {
        b.u_min = Vec::Constant(nu, -0.2);
        b.u_max = Vec::Constant(nu, 0.25);
      } else {
        b.du_min = Vec::Constant(nu, -0.03);
        b.du_max = Vec::Constant(nu, 0.02);
      }
      t.bounds.push_back(b);
    }
    dmpc::SolverOptions<double> so;
    so.box_solver = dmpc::BoxSolver::ActiveSet;
    EXPECT_EQ(
        dmpc::LocalController<double>::make(m, 1, t, Scheme::PlanningSet, so).constraint_path(),
        ConstraintPath::BoxDecision);
    dmpc::ControllerOptions<double> active, dual;
    active.solver.box_solver = dmpc::BoxSolver::ActiveSet;
    dual.solver.box_solver = dmpc::BoxSolver::DualActiveSet;
    const Vec r = vec({1.0, -1.0, 0.8, -0.6});
    auto run_with = [&](const dmpc::ControllerOptions<double>& o) {
      auto ctl = dmpc::make_controller(m, t, Scheme::PlanningSet, o);
      return dmpc::simulate<double>(m, *ctl, Vec::Zero(m.total_states()),
                                    Vec::Zero(m.total_inputs()), 100,
                                    dmpc::constant_reference<double>(r));
    };
    const auto a = run_with(active), b = run_with(dual);
    EXPECT_TRUE(a.u.allFinite()) << name;
    EXPECT_LT((a.u - b.u).cwiseAbs().maxCoeff(), 1e-10) << name;
    // the bounds must bind for the comparison to mean something (u in [-0.2, 0.25])
    if (name == "u") {
      const bool binds = std::abs(a.u.maxCoeff() - 0.25) < 1e-12 ||
                         std::abs(a.u.minCoeff() + 0.2) < 1e-12;
      EXPECT_TRUE(binds);
    }
  }
}

// The active set's warm start lives in the controller: after reset() the controller starts
// as a fresh one does. The exact method gives the same answer from any working set, so the
// working set shows only in the iteration counts: after reset() they are a fresh
// controller's, sample by sample (the working set left by the saturating run would change
// the first ones). Compared against a fresh controller, not a recorded output.
TEST(Constraints, ActiveSetWarmStartIsClearedByReset) {
  const auto m = two_tanks(0.4);
  Tuning t = Tuning::uniform(m, {.horizon = dmpc::Horizon::make(12, 3), .move_weight = 0.05});
  t.bounds = {box(-0.3, 0.35), box(-0.3, 0.35)};
  dmpc::ControllerOptions<double> o;
  o.solver.box_solver = dmpc::BoxSolver::ActiveSet;
  for (Scheme s : {Scheme::Centralized, Scheme::Distributed}) {
    auto used = dmpc::make_controller(m, t, s, o);
    auto fresh = dmpc::make_controller(m, t, s, o);
    // drive `used` onto its bounds first (a large negative set-point)
    (void)dmpc::simulate<double>(m, *used, Vec::Zero(4), Vec::Zero(2), 60,
                                 dmpc::constant_reference<double>(vec({-3.0, 3.0})));
    used->reset(Vec::Zero(4), Vec::Zero(2));
    fresh->reset(Vec::Zero(4), Vec::Zero(2));
    Vec x = Vec::Zero(4), ua(2), ub(2);
    const Mat ref =
        (Mat(2, 12) << Mat::Constant(1, 12, 1.0), Mat::Constant(1, 12, -0.8)).finished();
    double worst = 0;
    long iterations = 0;
    int at_bound = 0;
    for (int k = 0; k < 80; ++k) {
      used->step(x, ref, ua);
      fresh->step(x, ref, ub);
      worst = std::max(worst, (ua - ub).cwiseAbs().maxCoeff());
      ASSERT_EQ(used->last_reports().size(), fresh->last_reports().size());
      for (size_t i = 0; i < fresh->last_reports().size(); ++i) {
        EXPECT_EQ(used->last_reports()[i].iterations, fresh->last_reports()[i].iterations)
            << dmpc::to_string(s) << " sample " << k << " report " << i;
        iterations += fresh->last_reports()[i].iterations;
      }
      at_bound += std::abs(ub.maxCoeff() - 0.35) < 1e-12 || std::abs(ub.minCoeff() + 0.3) < 1e-12;
      x = m.stacked_A() * x + m.stacked_B() * ub;
    }
    EXPECT_LT(worst, 1e-12) << dmpc::to_string(s);
    EXPECT_GT(iterations, 0) << "the active set must have worked";
    EXPECT_GT(at_bound, 0) << "the bounds must bind";
  }
}

TEST(Constraints, SaturateModeIsNamedAndClipsOnlyTheAppliedMove) {
  const auto m = two_tanks(0.4);
  Tuning t =
      Tuning::uniform(m, {.horizon = dmpc::Horizon::make(12, 3), .move_weight = 0.05, .beta = 0.7});
  t.bounds = {box(-0.3, 0.35), box(-0.3, 0.35)};
  t.constraint_handling = dmpc::ConstraintHandling::Saturate;
  auto ctl = dmpc::make_controller(m, t, Scheme::Distributed);
  const auto log = dmpc::simulate<double>(m, *ctl, Vec::Zero(4), Vec::Zero(2), 100,
                                          dmpc::constant_reference<double>(vec({1.0, -0.8})));
  EXPECT_LE(log.u.maxCoeff(), 0.35 + 1e-12);
  EXPECT_GE(log.u.minCoeff(), -0.3 - 1e-12);
  EXPECT_STREQ(dmpc::to_string(dmpc::ConstraintHandling::Saturate), "saturate");
}

// Saturate mode broadcasts the plan of the move it applies (issue 10): the clipped first move,
// then the tail of the unconstrained optimum. Both are computed here without the constrained
// step: the unconstrained plan by a second controller of the same tuning without bounds, fed
// the same measurements, references and peer messages (the velocity-form law does not read
// u(k-1)), and the clipped move by hand from the input range and u(k-1) tracked in the test.
struct SaturatedPair {
  dmpc::LocalController<double> sat, free;
  dmpc::Inbox<double> inbox;
};

SaturatedPair saturated_pair(const dmpc::CoupledModel<double>& m, const Tuning& t, Scheme s) {
  Tuning tf = t;
  tf.bounds.clear();
  Tuning ts = t;
  ts.constraint_handling = dmpc::ConstraintHandling::Saturate;
  auto sat = dmpc::LocalController<double>::make(m, 0, ts, s);
  auto free = dmpc::LocalController<double>::make(m, 0, tf, s);
  auto inbox = sat.make_inbox();
  return {std::move(sat), std::move(free), std::move(inbox)};
}

void check_saturated_broadcast(Scheme s) {
  const auto m = two_tanks(0.4);
  Tuning t =
      Tuning::uniform(m, {.horizon = dmpc::Horizon::make(12, 3), .move_weight = 0.05, .beta = 0.7});
  const double umin = -0.3, umax = 0.35;
  t.bounds = {box(umin, umax), box(umin, umax)};
  auto p = saturated_pair(m, t, s);
  ASSERT_EQ(p.sat.constraint_path(), ConstraintPath::Saturate);
  ASSERT_EQ(p.free.constraint_path(), ConstraintPath::None);
  ASSERT_EQ(p.inbox.size(), 1u);
  const Index Nu = 3, msg = s == Scheme::Distributed ? Nu : 1;
  ASSERT_EQ(p.sat.message_size(), msg);
  std::mt19937 gen(5);
  const Mat ref = Mat::Constant(1, 12, 1.0);  // far above what u <= 0.35 can reach
  double u_prev = 0;
  p.sat.reset(Vec::Zero(2), Vec::Zero(1));
  p.free.reset(Vec::Zero(2), Vec::Zero(1));
  Index clipped = 0, clipped_with_tail = 0;
  for (Index k = 0; k < 40; ++k) {
    const auto kd = static_cast<double>(k);
    const Vec x = vec({0.02 * kd, 0.01 * kd}) + random_vector(gen, 2, 0.05);
    p.inbox[0].sample = k - 1;  // peer 1's message of the previous sample
    p.inbox[0].payload = random_vector(gen, msg, 0.2);
    const auto& fs = p.free.step(x, ref, p.inbox);
    const Vec plan = fs.message.payload;  // the unconstrained decision
    const auto& ss = p.sat.step(x, ref, p.inbox);
    const double du = std::min(std::max(u_prev + plan(0), umin), umax) - u_prev;
    const bool clip = std::abs(du - plan(0)) > 1e-9;
    clipped += clip;
    EXPECT_EQ(ss.report.status,
              clip ? dmpc::StepStatus::Saturated : dmpc::StepStatus::Unconstrained)
        << k;
    EXPECT_NEAR(ss.du(0), du, 1e-12) << k;
    EXPECT_NEAR(ss.u(0), u_prev + du, 1e-12) << k;
    ASSERT_EQ(ss.message.payload.size(), msg);
    EXPECT_EQ(ss.message.sample, fs.message.sample);
    // The broadcast: the applied move first (for CP-DMPC that is all of d_i = du_i(k|k),
    // eq. 13), then, for DMPC, the unconstrained plan's tail unchanged.
    EXPECT_NEAR(ss.message.payload(0), du, 1e-12) << k;
    for (Index l = 1; l < msg; ++l)
      EXPECT_NEAR(ss.message.payload(l), plan(l), 1e-12) << k << " " << l;
    if (clip && msg > 1 && plan.tail(msg - 1).cwiseAbs().maxCoeff() > 1e-6) ++clipped_with_tail;
    // What a peer rebuilds from the message (plan_map times the message, eq. 14e) starts with
    // the move that was applied.
    EXPECT_NEAR((p.sat.plan_map() * ss.message.payload)(0), ss.du(0), 1e-12) << k;
    u_prev += du;
  }
  EXPECT_GE(clipped, 10);  // the case is about clipped moves
  if (s == Scheme::Distributed) {
    EXPECT_GE(clipped_with_tail, 10);  // with a tail that is not 0
  }
}

TEST(Constraints, SaturateModeDmpcBroadcastsTheClippedMoveThenTheUnconstrainedTail) {
  check_saturated_broadcast(Scheme::Distributed);
}

TEST(Constraints, SaturateModeCpDmpcBroadcastsTheClippedDecision) {
  check_saturated_broadcast(Scheme::PlanningSet);
}

TEST(Constraints, InfeasibleFallbackBroadcastsTheClippedMoveThenTheUnconstrainedTail) {
  // The hard problem is infeasible (u(k-1) = 2 above u_max = 0.5, |du| <= 0.01): the fallback
  // applies the unconstrained move clipped (input range wins: du = 0.5 - 2), and broadcasts
  // that move followed by the unconstrained plan's tail.
  const auto m = two_tanks(0.4);
  for (Scheme s : {Scheme::Distributed, Scheme::PlanningSet}) {
    Tuning t = Tuning::uniform(
        m, {.horizon = dmpc::Horizon::make(10, 3), .move_weight = 0.05, .beta = 0.7});
    t.bounds = {box(-0.5, 0.5, -0.01, 0.01), box(-0.5, 0.5, -0.01, 0.01)};
    Tuning tf = t;
    tf.bounds.clear();
    auto con = dmpc::LocalController<double>::make(m, 0, t, s);
    auto free = dmpc::LocalController<double>::make(m, 0, tf, s);
    con.reset(Vec::Zero(2), vec({2.0}));
    free.reset(Vec::Zero(2), vec({2.0}));
    auto inbox = con.make_inbox();
    const Vec x = vec({0.1, -0.05});
    const Mat ref = Mat::Constant(1, 10, 0.3);
    const Vec plan = free.step(x, ref, inbox).message.payload;
    const auto& st = con.step(x, ref, inbox);
    EXPECT_EQ(st.report.status, dmpc::StepStatus::Infeasible) << dmpc::to_string(s);
    EXPECT_NEAR(st.du(0), 0.5 - 2.0, 1e-12) << dmpc::to_string(s);
    ASSERT_EQ(st.message.payload.size(), plan.size());
    EXPECT_NEAR(st.message.payload(0), 0.5 - 2.0, 1e-12) << dmpc::to_string(s);
    for (Index l = 1; l < plan.size(); ++l)
      EXPECT_NEAR(st.message.payload(l), plan(l), 1e-12) << dmpc::to_string(s) << " " << l;
    if (s == Scheme::Distributed) {
      EXPECT_GT(plan.tail(plan.size() - 1).cwiseAbs().maxCoeff(), 1e-4);
    }
  }
}

TEST(Constraints, InfeasibleBoundsGiveAStatusAndNoNaN) {
  const auto m = two_tanks(0.4);
  // u(k-1) = 2 lies far above u_max = 0.5 and the move bound 0.01 cannot bring it back within
  // the control horizon: the hard problem has no solution.
  for (Scheme s : {Scheme::Centralized, Scheme::Distributed, Scheme::PlanningSet}) {
    Tuning t = Tuning::uniform(
        m, {.horizon = dmpc::Horizon::make(10, 3), .move_weight = 0.05, .beta = 0.7});
    t.bounds = {box(-0.5, 0.5, -0.01, 0.01), box(-0.5, 0.5, -0.01, 0.01)};
    auto ctl = dmpc::make_controller(m, t, s);
    ctl->reset(Vec::Zero(4), vec({2.0, 2.0}));
    Vec u(2);
    ctl->step(Vec::Zero(4), Mat::Zero(2, 10), u);
    EXPECT_TRUE(u.allFinite()) << dmpc::to_string(s);
    bool infeasible = false;
    for (const auto& rep : ctl->last_reports())
      infeasible = infeasible || rep.status == dmpc::StepStatus::Infeasible;
    EXPECT_TRUE(infeasible) << dmpc::to_string(s);
    // The defined answer: the unconstrained move clipped, input limits first (they are the
    // actuator's range; the move bound is what cannot be met).
    EXPECT_NEAR(u(0), 0.5, 1e-9) << dmpc::to_string(s);
  }
}

TEST(Constraints, ConflictingSoftOutputBoundsAreSoftened) {
  const auto m = two_tanks(0.4);
  for (Scheme s : {Scheme::Centralized, Scheme::Distributed, Scheme::PlanningSet}) {
    Tuning t = Tuning::uniform(
        m, {.horizon = dmpc::Horizon::make(10, 3), .move_weight = 0.05, .beta = 0.7});
    // y must stay >= 0.5 from the first predicted step on, but y(k) = 0 and |du| <= 0.01:
    // impossible, so the soft bound is violated and said so.
    t.bounds = {box(-1, 1, -0.01, 0.01, 0.5, 1.0), box(-1, 1, -0.01, 0.01, 0.5, 1.0)};
    auto ctl = dmpc::make_controller(m, t, s);
    ctl->reset(Vec::Zero(4), Vec::Zero(2));
    Vec u(2);
    ctl->step(Vec::Zero(4), Mat::Constant(2, 10, 0.7), u);
    EXPECT_TRUE(u.allFinite());
    EXPECT_EQ(ctl->last_reports()[0].status, dmpc::StepStatus::SoftViolated) << dmpc::to_string(s);
    EXPECT_GT(ctl->last_reports()[0].max_output_violation, 0.1);
    EXPECT_NEAR(u(0), 0.01, 1e-7);  // pushes up as hard as the move bound allows
  }
}

TEST(Riccati, SolutionSatisfiesTheEquation) {
  const auto m = three_subsystems();
  const auto aug = dmpc::augment(m);
  for (Index i = 0; i < 3; ++i) {
    const auto& a = aug.subsystems[static_cast<size_t>(i)];
    const Mat Q = a.C.transpose() * a.C, R = Mat::Identity(m.inputs(i), m.inputs(i)) * 0.1;
    const Mat P = dmpc::solve_dare<double>(a.A, a.B, Q, R);
    // residual written out here, independently of dare_residual
    const Mat& A = a.A;
    const Mat& B = a.B;
    const Mat res = A.transpose() * P * A -
                    A.transpose() * P * B * (R + B.transpose() * P * B).inverse() * B.transpose() *
                        P * A +
                    Q - P;
    EXPECT_LT(res.cwiseAbs().maxCoeff() / P.cwiseAbs().maxCoeff(), 1e-9);
    EXPECT_LT(dmpc::dare_residual<double>(A, B, Q, R, P), 1e-9);
    // stabilising: A - B K has spectral radius < 1
    const Mat K = (R + B.transpose() * P * B).inverse() * B.transpose() * P * A;
    EXPECT_LT(dmpc::sorted_eigenvalues<double>(A - B * K)(0).real() * 0 +
                  std::abs(dmpc::sorted_eigenvalues<double>(A - B * K)(0)),
              1.0);
  }
  EXPECT_THROW(dmpc::solve_dare<double>(Mat::Identity(2, 2) * 2, Mat::Zero(2, 1),
                                        Mat::Identity(2, 2), Mat::Identity(1, 1)),
               dmpc::NumericalError);  // unstabilisable
}

TEST(Riccati, TerminalCostEntersTheGainAndTheStabilityCheck) {
  const auto m = two_tanks(2.0);  // the distributed laws are unstable here without it
  Tuning t =
      Tuning::uniform(m, {.horizon = dmpc::Horizon::make(10, 2), .move_weight = 0.1, .beta = 0.5});
  dmpc::CentralizedMpc<double> plain(m, t);
  t.terminal_cost = dmpc::TerminalCost::Riccati;
  dmpc::CentralizedMpc<double> term(m, t);
  // CMPC with the centralized Riccati terminal cost: its cost-to-go makes the finite-horizon
  // law the infinite-horizon LQ law on the augmented model, which is stabilising.
  EXPECT_TRUE(dmpc::check_stability<double>(term).stable);
  EXPECT_GT((plain.closed_loop_matrix() - term.closed_loop_matrix()).norm(), 1e-6);
  // Optimality by rollout with the terminal term, for CMPC.
  term.set_full_plan(true);
  std::mt19937 gen(2);
  const Vec x0 = random_vector(gen, 4), x1 = random_vector(gen, 4);
  term.reset(x0, Vec::Zero(2));
  const Mat ref = Mat::Constant(2, 10, 0.3);
  Vec u(2);
  term.step(x1, ref, u);
  const Vec th = term.law().decision();
  const Mat& P = term.law().terminal_weight();
  const auto merged = dmpc::merge_subsystems(m);
  const auto& s = merged.subsystem(0);
  const Mat B0 = merged.input_matrix(0, 0);
  auto J = [&](const Vec& v) {
    Vec dx = x1 - x0, y = s.C * x1;
    double c = 0;
    for (Index l = 0; l < 10; ++l) {
      Vec du = l < 2 ? Vec(v.segment(2 * l, 2)) : Vec::Zero(2);
      if (l < 2) c += 0.1 * du.squaredNorm();
      dx = s.A * dx + B0 * du;
      y += s.C * dx;
      c += (y - Vec::Constant(2, 0.3)).squaredNorm();
    }
    Vec z(6);
    z << dx, y - Vec::Constant(2, 0.3);  // augmented state against [0 ; r]
    return c + z.dot(P * z);
  };
  const double J0 = J(th);
  for (Index k = 0; k < th.size(); ++k) {
    Vec e = Vec::Zero(th.size());
    e(k) = 1e-5;
    EXPECT_NEAR((J(th + e) - J(th - e)) / 2e-5, 0.0, 1e-6 * (1 + J0));
  }
}

TEST(ConstraintErrors, BoundFieldsAreNamed) {
  const auto m = two_tanks(0.4);
  auto expect_field = [&](Bounds b, const std::string& field, Index which = 1) {
    Tuning t = Tuning::uniform(
        m, {.horizon = dmpc::Horizon::make(10, 3), .move_weight = 0.1, .beta = 0.6});
    t.bounds = {Bounds{}, Bounds{}};
    t.bounds[static_cast<size_t>(which)] = b;
    try {
      dmpc::make_controller(m, t, Scheme::PlanningSet);
      ADD_FAILURE() << "no exception for " << field;
    } catch (const dmpc::InvalidArgument& e) {
      EXPECT_EQ(e.field(), field) << e.what();
    }
  };
  expect_field(box(1.0, 0.5), "bounds[1].u_min");                        // inverted
  expect_field(box(-inf, inf, 0.2, -0.2), "bounds[1].du_min");           // inverted
  expect_field(box(-inf, inf, -inf, inf, 1.0, 0.0), "bounds[1].y_min");  // inverted
  Bounds nan_b = box(-1, 1);
  nan_b.u_max(0) = NAN;
  expect_field(nan_b, "bounds[1].u_max");
  Bounds size_b;
  size_b.u_min = vec({0, 0});
  expect_field(size_b, "bounds[1].u_min", 1);
  Bounds pen = box(-1, 1, -inf, inf, 0, 1);
  pen.output_penalty = -1;
  expect_field(pen, "bounds[1].output_penalty");
  Tuning t =
      Tuning::uniform(m, {.horizon = dmpc::Horizon::make(10, 3), .move_weight = 0.1, .beta = 0.6});
  t.bounds = {Bounds{}};
  EXPECT_THROW(dmpc::make_controller(m, t, Scheme::Distributed), dmpc::InvalidArgument);
}

}  // namespace
