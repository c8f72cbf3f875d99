// Controllers: each closed-form law minimises its cost as evaluated by a rollout of the model,
// the scheme equivalences the paper implies, message sizes, and input validation.
#include <dmpc/analysis/simulation.hpp>
#include <dmpc/control/controller.hpp>
#include <dmpc/prediction/prediction.hpp>
#include <dmpc/transport/exchange.hpp>  // InProcessExchange

#include <gtest/gtest.h>

#include <algorithm>
#include <cmath>
#include <limits>
#include <string>

#include "support/expect_field.hpp"
#include "test_systems.hpp"

namespace {

using namespace dmpc_test;
using dmpc::Scheme;
using Tuning = dmpc::Tuning<double>;

// Cost (11a) of subsystem i by rollout of the velocity-form model (eqs. 2-5), with the moves of
// every subsystem given as (nu_j x Np) matrices, column l = du_j(k+l).
double rollout_cost(const dmpc::CoupledModel<double>& m, Index i, const Tuning& t, Vec dx, Vec y,
                    const std::vector<Mat>& moves, const Mat& ref, const Mat& move_penalty_input) {
  const auto& s = m.subsystem(i);
  const auto& w = t.weights[static_cast<size_t>(i)];
  double J = 0;
  for (Index l = 0; l < t.horizon.prediction; ++l) {
    Vec next = s.A * dx;
    for (Index j = 0; j < m.subsystems(); ++j)
      next += m.input_matrix(i, j) * moves[static_cast<size_t>(j)].col(l);
    dx = next;
    y += s.C * dx;
    const Vec e = y - ref.col(l);
    J += e.dot(w.Q * e);
  }
  // Move penalty: the columns of `move_penalty_input` are the penalised moves.
  for (Index l = 0; l < move_penalty_input.cols(); ++l)
    J += move_penalty_input.col(l).dot(w.R * move_penalty_input.col(l));
  return J;
}

// Moves of a plan over Nu laid out over Np: column l = plan[l] for l < Nu, 0 after.
Mat plan_columns(const Vec& plan, Index nu, Index Np) {
  Mat M = Mat::Zero(nu, Np);
  for (Index l = 0; l * nu < plan.size(); ++l) M.col(l) = plan.segment(l * nu, nu);
  return M;
}

// The plan of decision theta (DMPC: itself; CP-DMPC: d, beta d, ..., eq. 13), written out by hand.
Vec own_plan(const Vec& theta, Scheme scheme, double beta, Index nu, Index Nu) {
  if (scheme == Scheme::Distributed) return theta;
  Vec p(Nu * nu);
  for (Index l = 0; l < Nu; ++l) p.segment(l * nu, nu) = std::pow(beta, double(l)) * theta;
  return p;
}

// What i predicts for peer j at k from its message of k-1 (conventions section 3), by hand.
Vec peer_prediction(const Vec& msg, Scheme scheme, double beta, bool literal, Index nu, Index Nu) {
  Vec p = Vec::Zero(Nu * nu);
  for (Index l = 0; l < Nu; ++l) {
    if (scheme == Scheme::Distributed) {
      if (l + 1 < Nu) p.segment(l * nu, nu) = msg.segment((l + 1) * nu, nu);
    } else if (literal) {
      p.segment(l * nu, nu) = std::pow(beta, double(l)) * msg;
    } else if (l + 1 < Nu) {
      p.segment(l * nu, nu) = std::pow(beta, double(l + 1)) * msg;
    }
  }
  return p;
}

struct Case {
  Scheme scheme;
  dmpc::InteractionPrediction interaction;
  dmpc::MovePenalty penalty;
};

class LocalOptimality : public ::testing::TestWithParam<Case> {};

// The decision of every local controller minimises J_i given the peers' messages: a central
// finite-difference gradient of the rollout cost vanishes and random perturbations never lower it.
TEST_P(LocalOptimality, DecisionMinimisesRolloutCost) {
  const Case c = GetParam();
  const auto m = three_subsystems();
  Tuning t =
      Tuning::uniform(m, {.horizon = dmpc::Horizon::make(9, 3), .move_weight = 0.05, .beta = 0.6});
  t.beta = {0.6, 1.2, -0.4};  // per-controller beta
  t.weights[1] = dmpc::Weights<double>::make((Mat(2, 2) << 2.0, 0.3, 0.3, 0.5).finished(),
                                             (Mat(2, 2) << 0.2, 0.05, 0.05, 0.1).finished());
  t.interaction = c.interaction;
  t.move_penalty = c.penalty;
  const bool literal = c.interaction == dmpc::InteractionPrediction::PaperLiteral;
  const bool printed = c.penalty == dmpc::MovePenalty::PaperPrinted &&
                       c.scheme == Scheme::PlanningSet;
  const Index Np = 9, Nu = 3;
  std::mt19937 gen(99);
  for (Index i = 0; i < 3; ++i) {
    auto ctl = dmpc::LocalController<double>::make(m, i, t, c.scheme);
    const Index nx = m.states(i), nu = m.inputs(i), ny = m.outputs(i);
    const Vec x0 = random_vector(gen, nx), x1 = random_vector(gen, nx);
    ctl.reset(x0, random_vector(gen, nu));
    std::vector<Index> sizes;
    for (Index j = 0; j < 3; ++j)
      sizes.push_back(c.scheme == Scheme::Distributed ? Nu * m.inputs(j) : m.inputs(j));
    auto inbox = ctl.make_inbox();
    ctl.step(x0, Mat::Zero(ny, Np), inbox);  // sample 0: nothing received yet
    for (Index j = 0; j < 3; ++j) {
      const Vec payload = random_vector(gen, sizes[j]);
      const Index k = ctl.slot_of(j);
      if (k < 0) continue;  // not a neighbour (or i itself): no slot
      inbox[k].sample = 0;
      inbox[k].payload = payload;
    }
    const Mat ref = random_matrix(gen, ny, Np, 1.0);
    ctl.step(x1, ref, inbox);  // sample 1 uses the messages of sample 0
    const Vec theta = ctl.decision();

    auto cost = [&](const Vec& th) {
      std::vector<Mat> moves(3);
      for (Index j = 0; j < 3; ++j) {
        if (j == i)
          moves[j] = plan_columns(own_plan(th, c.scheme, t.beta[j], nu, Nu), nu, Np);
        else if (!m.coupled(i, j))
          moves[j] = Mat::Zero(m.inputs(j), Np);
        else
          moves[j] = plan_columns(peer_prediction(inbox[ctl.slot_of(j)].payload, c.scheme,
                                                  t.beta[j], literal, m.inputs(j), Nu),
                                  m.inputs(j), Np);
      }
      const Mat penalised = printed ? Mat(th) : Mat(moves[i].leftCols(Nu));
      return rollout_cost(m, i, t, x1 - x0, m.subsystem(i).C * x1, moves, ref, penalised);
    };
    const double J0 = cost(theta);
    const double h = 1e-5;
    for (Index k = 0; k < theta.size(); ++k) {
      Vec e = Vec::Zero(theta.size());
      e(k) = h;
      const double g = (cost(theta + e) - cost(theta - e)) / (2 * h);
      EXPECT_NEAR(g, 0.0, 1e-6 * (1 + J0)) << "subsystem " << i << " component " << k;
    }
    for (int trial = 0; trial < 20; ++trial) {
      const Vec dv = random_vector(gen, theta.size(), 0.1);
      EXPECT_GE(cost(theta + dv), J0 - 1e-12 * (1 + J0));
    }
  }
}

INSTANTIATE_TEST_SUITE_P(
    Schemes, LocalOptimality,
    ::testing::Values(Case{Scheme::Distributed, dmpc::InteractionPrediction::Shifted,
                           dmpc::MovePenalty::PlanningSet},
                      Case{Scheme::PlanningSet, dmpc::InteractionPrediction::Shifted,
                           dmpc::MovePenalty::PlanningSet},
                      Case{Scheme::PlanningSet, dmpc::InteractionPrediction::PaperLiteral,
                           dmpc::MovePenalty::PlanningSet},
                      Case{Scheme::PlanningSet, dmpc::InteractionPrediction::Shifted,
                           dmpc::MovePenalty::PaperPrinted}));

// A dead peer's moves by hand (issue 13, part 4): hold, a safe value (one jump), or a ramp of
// `rate` per sample toward `value`, from u(k-1) = `last`, as an (nu x Np) matrix of moves.
Mat fallback_moves_by_hand(const dmpc::InputFallback<double>& f, const Vec& last, Index Np) {
  Mat M = Mat::Zero(last.size(), Np);
  using Kind = dmpc::InputFallback<double>::Kind;
  if (f.kind == Kind::Hold) return M;
  for (Index r = 0; r < last.size(); ++r) {
    const double gap = f.value(r) - last(r);
    if (f.kind == Kind::SafeValue) {
      M(r, 0) = gap;
      continue;
    }
    // Whole steps of `rate`, then the remainder, then nothing.
    const auto whole = static_cast<Index>(std::floor(std::abs(gap) / f.rate(r)));
    for (Index l = 0; l < std::min(whole, Np); ++l) M(r, l) = std::copysign(f.rate(r), gap);
    if (whole < Np) M(r, whole) = gap - std::copysign(f.rate(r) * double(whole), gap);
  }
  return M;
}

// A survivor's decision with a dead neighbour minimises its cost (11a) with the neighbour's
// moves over the control horizon those of its fallback, by rollout; its messages from before
// the death are not used; once alive again its fresh messages are. Both schemes, every kind.
TEST(DeadPeer, DecisionMinimisesRolloutCostWithTheFallbackAsAKnownInput) {
  using Fallback = dmpc::InputFallback<double>;
  const auto m = three_subsystems();
  const Index Np = 9, Nu = 3;
  for (const Scheme scheme : {Scheme::Distributed, Scheme::PlanningSet}) {
    for (int kind = 0; kind < 3; ++kind) {
      Tuning t = Tuning::uniform(
          m, {.horizon = dmpc::Horizon::make(Np, Nu), .move_weight = 0.05, .beta = 0.6});
      std::mt19937 gen(31 + kind);
      for (Index j = 0; j < 3; ++j) {
        const Vec value = random_vector(gen, m.inputs(j));
        // Rates that leave a ramp unfinished within Nu on some entries and finish it on others.
        const Vec rate = Vec::Constant(m.inputs(j), 0.15) +
                         0.3 * random_vector(gen, m.inputs(j)).cwiseAbs();
        t.fallbacks.push_back(kind == 0   ? Fallback::hold()
                              : kind == 1 ? Fallback::safe_value(value)
                                          : Fallback::ramp(value, rate));
      }
      for (Index i = 0; i < 3; ++i) {
        auto ctl = dmpc::LocalController<double>::make(m, i, t, scheme);
        if (ctl.neighbours().empty()) continue;
        const Index dead = ctl.neighbours().front();
        const Index nx = m.states(i), nu = m.inputs(i), ny = m.outputs(i);
        const Vec x0 = random_vector(gen, nx), x1 = random_vector(gen, nx),
                  x2 = random_vector(gen, nx);
        ctl.reset(x0, random_vector(gen, nu));
        auto inbox = ctl.make_inbox();
        ctl.step(x0, Mat::Zero(ny, Np), inbox);  // sample 0
        auto send_all = [&](std::int64_t sample) {
          for (Index k = 0; k < static_cast<Index>(inbox.size()); ++k) {
            inbox[k].sample = sample;
            inbox[k].payload = random_vector(gen, inbox[k].payload.size());
          }
        };
        send_all(0);  // every neighbour's plan of sample 0, the dead one's too
        const Vec applied = random_vector(gen, m.inputs(dead));  // u_dead(k-1) at the plant
        if (kind == 0)
          ctl.declare_dead(dead);
        else
          ctl.declare_dead(dead, applied);
        EXPECT_TRUE(ctl.is_dead(dead));
        const Mat ref = random_matrix(gen, ny, Np, 1.0);
        auto check_optimal = [&](const Vec& xa, const Vec& xb, bool dead_now) {
          const Vec theta = ctl.decision();
          auto cost = [&](const Vec& th) {
            std::vector<Mat> moves(3);
            for (Index j = 0; j < 3; ++j) {
              if (j == i)
                moves[j] = plan_columns(own_plan(th, scheme, 0.6, nu, Nu), nu, Np);
              else if (!m.coupled(i, j))
                moves[j] = Mat::Zero(m.inputs(j), Np);
              else if (j == dead && dead_now)  // the fallback's moves over Nu, 0 after
                moves[j] =
                    plan_columns(fallback_moves_by_hand(t.fallbacks[j], applied, Nu).reshaped(),
                                 m.inputs(j), Np);
              else
                moves[j] = plan_columns(peer_prediction(inbox[ctl.slot_of(j)].payload, scheme, 0.6,
                                                        false, m.inputs(j), Nu),
                                        m.inputs(j), Np);
            }
            return rollout_cost(m, i, t, xb - xa, m.subsystem(i).C * xb, moves, ref,
                                moves[i].leftCols(Nu));
          };
          const double J0 = cost(theta);
          for (Index k = 0; k < theta.size(); ++k) {
            Vec e = Vec::Zero(theta.size());
            e(k) = 1e-5;
            EXPECT_NEAR((cost(theta + e) - cost(theta - e)) / 2e-5, 0.0, 1e-6 * (1 + J0))
                << dmpc::to_string(scheme) << " kind " << kind << " subsystem " << i;
          }
        };
        ctl.step(x1, ref, inbox);  // sample 1: the dead peer's plan of sample 0 is ignored
        check_optimal(x0, x1, true);
        ctl.declare_alive(dead);
        EXPECT_FALSE(ctl.is_dead(dead));
        send_all(1);
        ctl.step(x2, ref, inbox);  // sample 2: its fresh plan of sample 1 is used again
        check_optimal(x1, x2, false);
      }
    }
  }
}

TEST(DeadPeer, FallbacksAreValidatedByName) {
  using Fallback = dmpc::InputFallback<double>;
  const auto m = three_subsystems();
  Tuning t = Tuning::uniform(m, {.horizon = dmpc::Horizon::make(6, 2), .move_weight = 0.1});
  expect_field([] { Fallback::ramp(Vec::Ones(1), Vec::Zero(1)); }, "fallback.rate[0]");
  expect_field([] { Fallback::ramp(Vec::Ones(2), Vec::Ones(1)); }, "fallback.rate");
  expect_field(
      [] { Fallback::safe_value(Vec::Constant(1, std::numeric_limits<double>::quiet_NaN())); },
      "fallback.value");
  expect_field([] { Fallback::ramp_over(Vec::Ones(1), Vec::Zero(1), 0); }, "fallback.samples");
  t.fallbacks = {Fallback::hold(), Fallback::hold()};
  expect_field([&] { dmpc::validate(t, m, Scheme::Distributed); }, "fallbacks");
  t.fallbacks = {Fallback::hold(), Fallback::safe_value(Vec::Ones(m.inputs(1) + 1)),
                 Fallback::hold()};
  expect_field([&] { dmpc::validate(t, m, Scheme::Distributed); }, "fallbacks[1].value");
  t.fallbacks[1] = Fallback::safe_value(Vec::Constant(m.inputs(1), 2.0));
  t.bounds.assign(3, dmpc::Bounds<double>{});
  t.bounds[1].u_max = Vec::Ones(m.inputs(1));
  expect_field([&] { dmpc::validate(t, m, Scheme::Distributed); }, "fallbacks[1].value[0]");
  // A controller checks its neighbours' fallbacks as it is built.
  const Index listener = m.graph().out(1).front();
  expect_field([&] { dmpc::LocalController<double>::make(m, listener, t, Scheme::Distributed); },
               "fallbacks[1].value[0]");
  t.bounds.clear();
  t.fallbacks[1] = Fallback::ramp(Vec::Ones(m.inputs(1)), Vec::Ones(m.inputs(1)));
  auto ctl = dmpc::LocalController<double>::make(m, listener, t, Scheme::Distributed);
  expect_field([&] { ctl.declare_dead(1); }, "applied");
  expect_field([&] { ctl.declare_dead(1, Vec::Ones(m.inputs(1) + 1)); }, "applied");
  expect_field(
      [&] {
        ctl.declare_dead(1, Vec::Constant(m.inputs(1), std::numeric_limits<double>::quiet_NaN()));
      },
      "applied");
  expect_field([&] { ctl.declare_dead(listener, Vec::Ones(m.inputs(listener))); }, "j");
  EXPECT_FALSE(ctl.is_dead(1));
}

// CMPC: the joint plan minimises sum_i J_i (eq. 10a) by rollout of every subsystem.
TEST(Centralized, PlanMinimisesTheSumOfLocalCosts) {
  const auto m = three_subsystems();
  const Index Np = 8, Nu = 3, nu = m.total_inputs();
  const Tuning t = Tuning::uniform(m, {.horizon = dmpc::Horizon::make(Np, Nu), .move_weight = 0.1});
  dmpc::CentralizedMpc<double> ctl(m, t);
  ctl.set_full_plan(true);
  std::mt19937 gen(4);
  const Vec x0 = random_vector(gen, m.total_states()), x1 = random_vector(gen, m.total_states());
  ctl.reset(x0, Vec::Zero(nu));
  const Mat ref = random_matrix(gen, m.total_outputs(), Np, 1.0);
  Vec u(nu);
  ctl.step(x1, ref, u);
  const Vec theta = ctl.law().decision();  // time-major, per step [du_0; du_1; du_2]
  auto cost = [&](const Vec& th) {
    std::vector<Mat> moves(3);
    for (Index j = 0; j < 3; ++j) {
      moves[j] = Mat::Zero(m.inputs(j), Np);
      for (Index l = 0; l < Nu; ++l)
        moves[j].col(l) = th.segment(l * nu + m.input_offset(j), m.inputs(j));
    }
    double J = 0;
    for (Index i = 0; i < 3; ++i) {
      const Vec xi0 = x0.segment(m.state_offset(i), m.states(i)),
                xi1 = x1.segment(m.state_offset(i), m.states(i));
      J += rollout_cost(m, i, t, xi1 - xi0, m.subsystem(i).C * xi1, moves,
                        ref.middleRows(m.output_offset(i), m.outputs(i)), moves[i].leftCols(Nu));
    }
    return J;
  };
  const double J0 = cost(theta);
  for (Index k = 0; k < theta.size(); ++k) {
    Vec e = Vec::Zero(theta.size());
    e(k) = 1e-5;
    EXPECT_NEAR((cost(theta + e) - cost(theta - e)) / 2e-5, 0.0, 1e-6 * (1 + J0));
  }
  // The applied input is u(k-1) + the first move.
  EXPECT_LT((u - theta.head(nu)).norm(), 1e-14);
}

dmpc::SimulationLog<double> run(const dmpc::CoupledModel<double>& m, const Tuning& t, Scheme s,
                                Index steps = 60) {
  auto ctl = dmpc::make_controller(m, t, s);
  std::mt19937 gen(17);
  const Vec x0 = random_vector(gen, m.total_states());
  const Vec r = random_vector(gen, m.total_outputs());
  return dmpc::simulate<double>(m, *ctl, x0, Vec::Zero(m.total_inputs()), steps,
                                dmpc::constant_reference<double>(r));
}

TEST(Equivalence, DmpcWithOneSubsystemIsCmpc) {
  const auto m = dmpc::merge_subsystems(three_subsystems());
  const Tuning t = Tuning::uniform(m, {.horizon = dmpc::Horizon::make(10, 4), .move_weight = 0.1});
  const auto a = run(m, t, Scheme::Centralized), b = run(m, t, Scheme::Distributed);
  EXPECT_LT((a.u - b.u).cwiseAbs().maxCoeff(), 1e-10);
  EXPECT_EQ(b.numbers_sent, 0);
}

TEST(Equivalence, CpDmpcWithNuOneIsDmpcWithNuOne) {
  const auto m = three_subsystems();
  Tuning t = Tuning::uniform(m, {.horizon = dmpc::Horizon::make(10, 1), .move_weight = 0.1});
  t.beta = {0.3, 2.0, -1.0};  // beta plays no role when Nu = 1 (E_i = I)
  const auto a = run(m, t, Scheme::Distributed), b = run(m, t, Scheme::PlanningSet);
  EXPECT_LT((a.u - b.u).cwiseAbs().maxCoeff(), 1e-10);
}

TEST(Equivalence, CpDmpcWithFullPlanningFreedomDiffersFromDmpc) {
  // The planning set is a real restriction when Nu > 1: the two laws must differ.
  const auto m = three_subsystems();
  const Tuning t =
      Tuning::uniform(m, {.horizon = dmpc::Horizon::make(10, 3), .move_weight = 0.1, .beta = 0.5});
  const auto a = run(m, t, Scheme::Distributed), b = run(m, t, Scheme::PlanningSet);
  EXPECT_GT((a.u - b.u).cwiseAbs().maxCoeff(), 1e-3);
}

TEST(Communication, MessageSizesFollowRemark7) {
  const auto m = three_subsystems();  // n_u = 1, 2, 1
  const Tuning t =
      Tuning::uniform(m, {.horizon = dmpc::Horizon::make(10, 4), .move_weight = 0.1, .beta = 0.8});
  dmpc::DistributedMpc<double> d(m, t, Scheme::Distributed), p(m, t, Scheme::PlanningSet);
  EXPECT_EQ(d.message_sizes(), (std::vector<Index>{4, 8, 4}));  // Nu * n_ui
  EXPECT_EQ(p.message_sizes(), (std::vector<Index>{1, 2, 1}));  // n_ui
  EXPECT_EQ(d.numbers_sent_per_sample(), 16);
  EXPECT_EQ(p.numbers_sent_per_sample(), 4);
  const auto log = run(m, t, Scheme::PlanningSet, 5);
  EXPECT_EQ(log.numbers_sent, 20);
  ASSERT_EQ(log.messages.size(), 5u);
  EXPECT_EQ(log.messages[3][1].sample, 3);
  EXPECT_EQ(log.messages[3][1].payload.size(), 2);
  // Sparse coupling: subsystem 0 does not listen to 2 (u_2 does not act on it).
  EXPECT_FALSE(p.local(0).listens_to(2));
  EXPECT_TRUE(p.local(0).listens_to(1));
}

TEST(Tracking, EveryControllerReachesAConstantReference) {
  const auto m = three_subsystems();
  const Tuning t =
      Tuning::uniform(m, {.horizon = dmpc::Horizon::make(12, 3), .move_weight = 0.1, .beta = 0.7});
  for (Scheme s : {Scheme::Centralized, Scheme::Distributed, Scheme::PlanningSet}) {
    const auto log = run(m, t, s, 400);
    const Vec e = log.y.col(400) - log.r.col(399);
    EXPECT_LT(e.norm(), 1e-6) << dmpc::to_string(s);  // integral action of eq. (7)
  }
}

TEST(Preview, AKnownStepIsAnticipated) {
  // With preview the controller moves before the step; without it, it cannot.
  const auto m = three_subsystems();
  const Tuning t =
      Tuning::uniform(m, {.horizon = dmpc::Horizon::make(10, 3), .move_weight = 0.1, .beta = 0.7});
  auto ctl = dmpc::make_controller(m, t, Scheme::PlanningSet);
  const Index ny = m.total_outputs();
  auto preview = [&](Index k, Mat& p) {
    for (Index l = 0; l < p.cols(); ++l) p.col(l) = Vec::Constant(ny, k + l + 1 >= 20 ? 1.0 : 0.0);
  };
  const auto log = dmpc::simulate<double>(m, *ctl, Vec::Zero(m.total_states()),
                                          Vec::Zero(m.total_inputs()), 25, preview);
  EXPECT_TRUE(log.u.leftCols(10).isZero(1e-14));  // step beyond the horizon: nothing to do
  EXPECT_GT(log.u.col(15).norm(), 1e-3);          // step within the horizon: acts early
}

// ------------------------------------------------------------------ bad input
using dmpc_test::expect_field;

TEST(Errors, TuningFieldsAreNamed) {
  const auto m = three_subsystems();
  const auto good =
      Tuning::uniform(m, {.horizon = dmpc::Horizon::make(8, 2), .move_weight = 0.1, .beta = 0.5});
  auto with = [&](auto mutate, Scheme s = Scheme::PlanningSet) {
    Tuning t = good;
    mutate(t);
    return [t, s, &m] { dmpc::make_controller(m, t, s); };
  };
  expect_field([] { dmpc::Horizon::make(5, 0); }, "horizon.control");
  expect_field([] { dmpc::Horizon::make(2, 3); }, "horizon.prediction");
  expect_field(with([](Tuning& t) { t.horizon.control = 0; }), "horizon.control");
  expect_field(with([](Tuning& t) { t.horizon.prediction = 1; }), "horizon.prediction");
  expect_field(with([](Tuning& t) { t.weights.pop_back(); }), "weights");
  expect_field(with([](Tuning& t) { t.weights[1].Q = Mat::Identity(3, 3); }), "weights[1].Q");
  expect_field(with([](Tuning& t) { t.weights[0].R = Mat::Identity(2, 2); }), "weights[0].R");
  expect_field(with([](Tuning& t) { t.weights[2].Q(0, 0) = std::nan(""); }), "weights[2].Q");
  expect_field(with([](Tuning& t) { t.weights[1].Q(0, 1) = 0.5; }),
               "weights[1].Q");  // not symmetric
  expect_field(with([](Tuning& t) { t.weights[1].Q << 1, 2, 2, 1; }),
               "weights[1].Q");                                                       // indefinite
  expect_field(with([](Tuning& t) { t.weights[0].R(0, 0) = 0.0; }), "weights[0].R");  // not PD
  expect_field(with([](Tuning& t) { t.weights[0].R(0, 0) = -1.0; }), "weights[0].R");
  expect_field(with([](Tuning& t) { t.beta[2] = INFINITY; }), "beta[2]");
  expect_field(with([](Tuning& t) { t.beta.pop_back(); }), "beta");
  expect_field([] { dmpc::parse_scheme("mpc"); }, "scheme");
  // beta is not used by DMPC and CMPC, so it is not checked there.
  EXPECT_NO_THROW(with([](Tuning& t) { t.beta[2] = NAN; }, Scheme::Distributed)());
  // A semidefinite Q is fine.
  EXPECT_NO_THROW(with([](Tuning& t) { t.weights[1].Q << 1, 0, 0, 0; })());
}

TEST(Errors, SolverOptionsAreNamedAndApartFromTheTuning) {
  const auto m = three_subsystems();
  const auto t =
      Tuning::uniform(m, {.horizon = dmpc::Horizon::make(8, 2), .move_weight = 0.1, .beta = 0.5});
  for (Scheme s : {Scheme::Centralized, Scheme::Distributed, Scheme::PlanningSet}) {
    dmpc::ControllerOptions<double> bad;
    bad.solver.max_iterations = 0;
    expect_field([&] { dmpc::make_controller(m, t, s, bad); }, "solver.max_iterations");
    bad = {};
    bad.solver.tolerance = NAN;
    expect_field([&] { dmpc::make_controller(m, t, s, bad); }, "solver.tolerance");
    bad.solver.tolerance = -1e-9;
    expect_field([&] { dmpc::make_controller(m, t, s, bad); }, "solver.tolerance");
  }
  // CMPC has no messages to exchange.
  dmpc::ControllerOptions<double> with_exchange;
  with_exchange.exchange =
      std::make_shared<dmpc::InProcessExchange<double>>(std::vector<Index>{0, 0, 0});
  expect_field([&] { dmpc::make_controller(m, t, Scheme::Centralized, with_exchange); },
               "options.exchange");
}

// Issue 13's fuzzing findings: the work a tuning asks for is bounded before anything is built.
TEST(Errors, WorkLimitsAreCheckedBeforeTheBuild) {
  const auto m = three_subsystems();
  const auto t = Tuning::uniform(
      m, {.horizon = dmpc::Horizon::make(300, 300), .move_weight = 0.1, .beta = 0.5});
  dmpc::ControllerOptions<double> tight;
  tight.limits.max_elements = 1e4;
  for (Scheme s : {Scheme::Centralized, Scheme::Distributed, Scheme::PlanningSet})
    expect_field([&] { dmpc::make_controller(m, t, s, tight); }, "horizon");
  tight = {};
  tight.limits.max_flops = 1e6;
  expect_field(
      [&] { dmpc::LocalController<double>::make(m, 1, t, Scheme::Distributed, {}, tight.limits); },
      "horizon");
  tight = {};
  tight.limits.max_horizon = 299;
  expect_field([&] { dmpc::make_controller(m, t, Scheme::PlanningSet, tight); },
               "horizon.prediction");
  expect_field([&] { dmpc::CentralizedMpc<double>(m, t, {}, tight.limits); }, "horizon.prediction");
  // DMPC holds Nu shifted copies of each neighbour's gain (Nu^3 numbers per link), CP-DMPC's
  // planning set keeps it at Nu: at Np = Nu = 600 DMPC is above the default limit.
  EXPECT_GT(dmpc::estimate_build_work(m, t, Scheme::Distributed, 0).elements,
            30 * dmpc::estimate_build_work(m, t, Scheme::PlanningSet, 0).elements);
  EXPECT_NO_THROW(dmpc::make_controller(m, t, Scheme::PlanningSet));
  const auto t600 = Tuning::uniform(
      m, {.horizon = dmpc::Horizon::make(600, 600), .move_weight = 0.1, .beta = 0.5});
  expect_field([&] { dmpc::make_controller(m, t600, Scheme::Distributed); }, "horizon");
  for (auto bad : {&dmpc::WorkLimits::max_elements, &dmpc::WorkLimits::max_flops}) {
    dmpc::ControllerOptions<double> o;
    o.limits.*bad = -1;
    expect_field([&] { dmpc::make_controller(m, t, Scheme::PlanningSet, o); },
                 bad == &dmpc::WorkLimits::max_elements ? "limits.max_elements"
                                                        : "limits.max_flops");
  }
  // The size products of the prediction matrices never overflow silently.
  const Index huge = std::numeric_limits<Index>::max();
  expect_field([&] { dmpc::prediction_S<double>(Mat::Identity(2, 2), huge); },
               "horizon.prediction");
  expect_field([&] { dmpc::plan_shift<double>(2, huge / 2, 0); }, "horizon.control");
}

TEST(Tuning, UniformGivesEverySubsystemTheNamedWeights) {
  const auto m = three_subsystems();  // unequal sizes
  const auto t = Tuning::uniform(m, {.horizon = dmpc::Horizon::make(8, 2),
                                     .output_weight = 3.0,
                                     .move_weight = 0.25,
                                     .beta = 0.4});
  ASSERT_EQ(t.weights.size(), 3u);
  for (Index i = 0; i < 3; ++i) {
    const auto& w = t.weights[static_cast<size_t>(i)];
    EXPECT_EQ(w.Q, 3.0 * Mat::Identity(m.outputs(i), m.outputs(i))) << i;
    EXPECT_EQ(w.R, 0.25 * Mat::Identity(m.inputs(i), m.inputs(i))) << i;
    EXPECT_EQ(t.beta[static_cast<size_t>(i)], 0.4) << i;
  }
  EXPECT_EQ(t.horizon.prediction, 8);
  EXPECT_EQ(t.horizon.control, 2);
  expect_field([&] { Tuning::uniform(m, {.horizon = {2, 3}}); }, "horizon.prediction");
}

TEST(Errors, OnlineInputsAreChecked) {
  const auto m = three_subsystems();
  const auto t =
      Tuning::uniform(m, {.horizon = dmpc::Horizon::make(8, 2), .move_weight = 0.1, .beta = 0.5});
  dmpc::DistributedMpc<double> ctl(m, t, Scheme::PlanningSet);
  Vec u(m.total_inputs());
  const Mat ref = Mat::Zero(m.total_outputs(), 8);
  expect_field([&] { ctl.step(Vec::Zero(3), ref, u); }, "x");
  // A non-finite measurement or reference names the subsystem it belongs to.
  expect_field([&] { ctl.step(Vec::Constant(m.total_states(), NAN), ref, u); }, "x[0]");
  expect_field([&] { ctl.step(Vec::Zero(m.total_states()), Mat::Zero(3, 8), u); }, "reference");
  Mat bad_ref = ref;
  bad_ref(1, 3) = NAN;  // output rows: subsystem 0 has row 0, subsystem 1 rows 1-2
  expect_field([&] { ctl.step(Vec::Zero(m.total_states()), bad_ref, u); }, "reference[1]");
  // The same names through an explicit exchange.
  dmpc::DistributedMpc<double> via(
      m, t, Scheme::PlanningSet,
      {.exchange = std::make_shared<dmpc::InProcessExchange<double>>(ctl.message_sizes())});
  expect_field([&] { via.step(Vec::Constant(m.total_states(), NAN), ref, u); }, "x[0]");
  expect_field([&] { via.step(Vec::Zero(m.total_states()), bad_ref, u); }, "reference[1]");
  Vec short_u(2);
  expect_field([&] { ctl.step(Vec::Zero(m.total_states()), ref, short_u); }, "u");
  expect_field([&] { ctl.reset(Vec::Zero(2), Vec::Zero(4)); }, "x_prev");

  // Malformed messages reaching a local controller.
  auto local = dmpc::LocalController<double>::make(m, 1, t, Scheme::PlanningSet);
  auto inbox = local.make_inbox();  // slots: neighbours 0 and 2
  ASSERT_EQ(local.slot_of(0), 0);
  const Mat r1 = Mat::Zero(2, 8);
  local.step(Vec::Zero(2), r1, inbox);
  inbox[0].sender = 0;
  inbox[0].sample = 0;
  inbox[0].payload = Vec::Zero(3);
  expect_field([&] { local.step(Vec::Zero(2), r1, inbox); }, "inbox[0].payload");
  inbox[0].payload = Vec::Constant(1, NAN);
  expect_field([&] { local.step(Vec::Zero(2), r1, inbox); }, "inbox[0].payload");
  inbox[0].payload = Vec::Zero(1);
  inbox[0].sender = 2;
  expect_field([&] { local.step(Vec::Zero(2), r1, inbox); }, "inbox[0].sender");
}

// The controllers' online numbers live in one arena owned by DistributedMpc: a copy must get
// its own, a LocalController copied out of it must own its numbers, and the last step and
// message (filled lazily from the arena) must be those of the last committed sample.
TEST(Storage, CopiesAreIndependentAndLastStepsAreCommitted) {
  const auto m = three_subsystems();
  const auto t =
      Tuning::uniform(m, {.horizon = dmpc::Horizon::make(8, 2), .move_weight = 0.1, .beta = 0.5});
  std::mt19937 gen(5);
  const Index nx = m.total_states(), nu = m.total_inputs(), ny = m.total_outputs();
  for (const Scheme scheme : {Scheme::Distributed, Scheme::PlanningSet}) {
    SCOPED_TRACE(scheme == Scheme::Distributed ? "dmpc" : "cpdmpc");
    dmpc::DistributedMpc<double> a(m, t, scheme);
    std::vector<Vec> xs;
    std::vector<Mat> refs;
    for (int k = 0; k < 8; ++k) {
      xs.push_back(random_vector(gen, nx));
      refs.push_back(random_matrix(gen, ny, 8, 1.0));
    }
    Vec u(nu), u_prev = Vec::Zero(nu), ub(nu), uc(nu);
    for (int k = 0; k < 3; ++k) {
      a.step(xs[k], refs[k], u);
      // last_step() agrees with what the plant received, and du with the change of u.
      for (Index i = 0; i < 3; ++i) {
        const auto& s = a.local(i).last_step();
        const Index o = m.input_offset(i), n = m.inputs(i);
        EXPECT_EQ(s.u, u.segment(o, n));
        EXPECT_LT((s.du - (u - u_prev).segment(o, n)).norm(), 1e-14);
        EXPECT_EQ(s.message.sample, k);
      }
      u_prev = u;
    }
    dmpc::DistributedMpc<double> b(a), c(a);  // copies with arenas of their own
    b.step(xs[5], refs[5], ub);               // b takes another path
    a.step(xs[3], refs[3], u);
    c.step(xs[3], refs[3], uc);
    EXPECT_EQ(u, uc);  // b's step changed neither a nor c
    // A failed step (non-finite measurement of the last subsystem) leaves every controller's
    // committed step as it was, although subsystems 0 and 1 computed new decisions.
    const auto before = a.local(0).last_step();
    Vec bad = xs[4];
    bad(nx - 1) = NAN;
    EXPECT_THROW(a.step(bad, refs[4], u), dmpc::InvalidArgument);
    const auto& after = a.local(0).last_step();
    EXPECT_EQ(after.du, before.du);
    EXPECT_EQ(after.message.payload, before.message.payload);
    EXPECT_EQ(after.message.sample, before.message.sample);
    a.step(xs[4], refs[4], u);
    c.step(xs[4], refs[4], uc);
    EXPECT_EQ(u, uc);
    // A local controller copied out owns its numbers: stepping it leaves a unchanged.
    auto local = a.local(1);
    auto inbox = local.make_inbox();
    local.step(xs[6].segment(m.state_offset(1), m.states(1)),
               refs[6].middleRows(m.output_offset(1), m.outputs(1)), inbox);
    a.step(xs[5], refs[5], u);
    c.step(xs[5], refs[5], uc);
    EXPECT_EQ(u, uc);
  }
}

TEST(Errors, FloatControllersWork) {
  const auto m = three_subsystems();
  std::vector<dmpc::Subsystem<float>> subs;
  for (Index i = 0; i < 3; ++i) {
    const auto& s = m.subsystem(i);
    dmpc::Subsystem<float> f{s.A.cast<float>(), {}, s.C.cast<float>()};
    for (Index j = 0; j < 3; ++j) f.B.push_back(m.input_matrix(i, j).cast<float>());
    subs.push_back(f);
  }
  const auto mf = dmpc::make_model(subs, 1.0f);
  const auto tf = dmpc::Tuning<float>::uniform(
      mf, {.horizon = dmpc::Horizon::make(10, 3), .move_weight = 0.1f, .beta = 0.7f});
  const auto td =
      Tuning::uniform(m, {.horizon = dmpc::Horizon::make(10, 3), .move_weight = 0.1, .beta = 0.7});
  for (Scheme s : {Scheme::Centralized, Scheme::Distributed, Scheme::PlanningSet}) {
    auto cf = dmpc::make_controller(mf, tf, s);
    auto cd = dmpc::make_controller(m, td, s);
    const auto lf =
        dmpc::simulate<float>(mf, *cf, dmpc::Vector<float>::Ones(9), dmpc::Vector<float>::Zero(4),
                              30, dmpc::constant_reference<float>(dmpc::Vector<float>::Zero(4)));
    const auto ld = dmpc::simulate<double>(m, *cd, Vec::Ones(9), Vec::Zero(4), 30,
                                           dmpc::constant_reference<double>(Vec::Zero(4)));
    EXPECT_LT((lf.u.cast<double>() - ld.u).cwiseAbs().maxCoeff(),
              1e-3 * (1 + ld.u.cwiseAbs().maxCoeff()));
  }
}

// ---------------------------------------------------------------- cast (issue 11, part 4)

// Every element of a cast matrix is static_cast of the original's, and back in double it is the
// original within half a float ulp; infinite entries stay infinite.
template <typename Dense, typename DenseF>
void expect_cast(const Dense& d, const DenseF& f, const std::string& what) {
  ASSERT_EQ(f.rows(), d.rows()) << what;
  ASSERT_EQ(f.cols(), d.cols()) << what;
  const double half_ulp = 0.5 * static_cast<double>(std::numeric_limits<float>::epsilon());
  for (Index c = 0; c < d.cols(); ++c)
    for (Index r = 0; r < d.rows(); ++r) {
      const double x = d(r, c);
      EXPECT_EQ(f(r, c), static_cast<float>(x)) << what << "(" << r << ", " << c << ")";
      if (std::isinf(x)) {
        EXPECT_EQ(static_cast<double>(f(r, c)), x) << what;
      } else {
        EXPECT_LE(std::abs(static_cast<double>(f(r, c)) - x), half_ulp * std::abs(x)) << what;
      }
    }
}

// A tuning with every kind of field filled (three_subsystems: 1, 2, 1 inputs; 1, 2, 1 outputs).
Tuning full_tuning(const dmpc::CoupledModel<double>& m) {
  const double inf = std::numeric_limits<double>::infinity();
  Tuning t = Tuning::uniform(
      m, {.horizon = dmpc::Horizon::make(9, 3), .output_weight = 1.7, .move_weight = 0.13});
  t.weights[1] = dmpc::Weights<double>::make((Mat(2, 2) << 2.1, 0.3, 0.3, 1.1).finished(),
                                             (Mat(2, 2) << 0.7, 0.1, 0.1, 0.9).finished());
  t.beta = {0.1, 0.37, 0.93};
  t.interaction = dmpc::InteractionPrediction::PaperLiteral;
  t.move_penalty = dmpc::MovePenalty::PaperPrinted;
  t.terminal_cost = dmpc::TerminalCost::Riccati;
  t.constraint_handling = dmpc::ConstraintHandling::Saturate;
  t.bounds.resize(3);
  for (Index i = 0; i < 3; ++i) {
    auto& b = t.bounds[static_cast<size_t>(i)];
    const Index nu = m.inputs(i), ny = m.outputs(i);
    b.u_min = Vec::Constant(nu, -1.3);
    b.u_max = Vec::Constant(nu, 2.1);
    b.u_max(0) = inf;  // an infinite bound stays infinite
    b.du_min = Vec::Constant(nu, -0.11);
    b.du_max = Vec::Constant(nu, 0.17);
    if (i == 1) {
      b.y_min = Vec::Constant(ny, -inf);
      b.y_max = Vec::Constant(ny, 0.77);
    }
    b.output_penalty = 3.3e3;
    b.output_penalty_quadratic = 0.3;
  }
  t.fallbacks = {dmpc::InputFallback<double>::hold(),
                 dmpc::InputFallback<double>::ramp((Vec(2) << 0.1, -0.3).finished(),
                                                   (Vec(2) << 0.01, 0.03).finished()),
                 dmpc::InputFallback<double>::safe_value(Vec::Constant(1, 0.7))};
  return t;
}

TEST(Cast, TuningRoundTripIsTheEntrywiseStaticCast) {
  const auto m = three_subsystems();
  const Tuning t = full_tuning(m);
  dmpc::validate(t, m, Scheme::PlanningSet);
  const dmpc::Tuning<float> f = t.cast<float>();
  const Tuning back = f.cast<double>();
  EXPECT_EQ(f.horizon.prediction, 9);
  EXPECT_EQ(f.horizon.control, 3);
  EXPECT_EQ(f.interaction, t.interaction);
  EXPECT_EQ(f.move_penalty, t.move_penalty);
  EXPECT_EQ(f.terminal_cost, t.terminal_cost);
  EXPECT_EQ(f.constraint_handling, t.constraint_handling);
  ASSERT_EQ(f.weights.size(), 3u);
  ASSERT_EQ(f.beta.size(), 3u);
  ASSERT_EQ(f.bounds.size(), 3u);
  ASSERT_EQ(f.fallbacks.size(), 3u);
  for (size_t i = 0; i < 3; ++i) {
    const std::string n = "[" + std::to_string(i) + "]";
    expect_cast(t.weights[i].Q, f.weights[i].Q, "weights" + n + ".Q");
    expect_cast(t.weights[i].R, f.weights[i].R, "weights" + n + ".R");
    EXPECT_EQ(f.beta[i], static_cast<float>(t.beta[i]));
    const auto& bd = t.bounds[i];
    const auto& bf = f.bounds[i];
    expect_cast(bd.u_min, bf.u_min, "u_min" + n);
    expect_cast(bd.u_max, bf.u_max, "u_max" + n);
    expect_cast(bd.du_min, bf.du_min, "du_min" + n);
    expect_cast(bd.du_max, bf.du_max, "du_max" + n);
    expect_cast(bd.y_min, bf.y_min, "y_min" + n);
    expect_cast(bd.y_max, bf.y_max, "y_max" + n);
    EXPECT_EQ(bf.output_penalty, static_cast<float>(bd.output_penalty));
    EXPECT_EQ(bf.output_penalty_quadratic, static_cast<float>(bd.output_penalty_quadratic));
    EXPECT_EQ(static_cast<int>(f.fallbacks[i].kind), static_cast<int>(t.fallbacks[i].kind));
    expect_cast(t.fallbacks[i].value, f.fallbacks[i].value, "fallbacks" + n + ".value");
    expect_cast(t.fallbacks[i].rate, f.fallbacks[i].rate, "fallbacks" + n + ".rate");
    // double -> float -> double: the double of each float
    EXPECT_EQ(back.weights[i].R, f.weights[i].R.cast<double>());
    EXPECT_EQ(back.bounds[i].du_max, bf.du_max.cast<double>());
    EXPECT_EQ(back.fallbacks[i].rate, f.fallbacks[i].rate.cast<double>());
    EXPECT_EQ(back.beta[i], static_cast<double>(f.beta[i]));
  }
  EXPECT_TRUE(std::isinf(f.bounds[0].u_max(0)));
  EXPECT_TRUE(std::isinf(back.bounds[1].y_min(0)) && back.bounds[1].y_min(0) < 0);
  EXPECT_EQ(f.bounds[0].y_min.size(), 0);  // empty stays empty
  dmpc::validate(f, m.cast<float>(), Scheme::PlanningSet);
}

TEST(Cast, TuningOverflowAndUnderflowAreNamed) {
  const auto m = three_subsystems();
  auto fails = [&](auto mutate, const std::string& field) {
    Tuning t = full_tuning(m);
    mutate(t);
    expect_field([&] { t.cast<float>(); }, field);
  };
  fails([](Tuning& t) { t.weights[0].R(0, 0) = 1e300; }, "weights[0].R");
  fails([](Tuning& t) { t.weights[1].Q(1, 0) = 1e-50; }, "weights[1].Q");
  fails([](Tuning& t) { t.beta[2] = -1e39; }, "beta[2]");
  fails([](Tuning& t) { t.bounds[1].u_max(1) = 1e300; }, "bounds[1].u_max");  // finite: error
  fails([](Tuning& t) { t.bounds[2].du_min(0) = -1e-60; }, "bounds[2].du_min");
  fails([](Tuning& t) { t.bounds[1].y_max(0) = 5e38; }, "bounds[1].y_max");
  fails([](Tuning& t) { t.bounds[0].output_penalty = 1e40; }, "bounds[0].output_penalty");
  fails([](Tuning& t) { t.bounds[0].output_penalty_quadratic = 1e-50; },
        "bounds[0].output_penalty_quadratic");
  fails([](Tuning& t) { t.fallbacks[1].rate(0) = 1e-50; }, "fallbacks[1].rate");
  fails([](Tuning& t) { t.fallbacks[2].value(0) = 1e300; }, "fallbacks[2].value");
  // The message says what happened, in which type.
  Tuning t = full_tuning(m);
  t.bounds[1].u_max(1) = 1e300;
  try {
    t.cast<float>();
  } catch (const dmpc::InvalidArgument& e) {
    EXPECT_NE(std::string(e.what()).find("entry (1, 0) = 1e+300 overflows float"),
              std::string::npos)
        << e.what();
  }
  t.bounds[1].u_max(1) = std::numeric_limits<double>::infinity();  // infinite: allowed
  EXPECT_TRUE(std::isinf(t.cast<float>().bounds[1].u_max(1)));
  // The standalone value types name their own prefix.
  expect_field(
      [] {
        dmpc::InputFallback<double>::ramp(Vec::Ones(1), Vec::Constant(1, 1e-60)).cast<float>();
      },
      "fallback.rate");
  expect_field([] { dmpc::Weights<double>::diagonal(1, 1e300, 1, 1.0).cast<float>("weights[3]"); },
               "weights[3].Q");
}

// The tolerance rule of SolverOptions::cast and the smallest tolerance validate() accepts.
TEST(Cast, SolverOptionsTakeTheTargetsDefaultToleranceAndRefuseOneItCannotReach) {
  using dmpc::SolverOptions;
  EXPECT_EQ(SolverOptions<float>::min_tolerance(), 10 * std::numeric_limits<float>::epsilon());
  EXPECT_EQ(SolverOptions<double>::min_tolerance(), 10 * std::numeric_limits<double>::epsilon());
  // The defaults pass validation, and lie above the bound.
  EXPECT_NO_THROW(dmpc::validate(SolverOptions<float>{}));
  EXPECT_NO_THROW(dmpc::validate(SolverOptions<double>{}));
  EXPECT_GT(SolverOptions<float>{}.tolerance, SolverOptions<float>::min_tolerance());
  // The default becomes the target's default, both ways; the rest is copied.
  SolverOptions<double> d;
  d.max_iterations = 77;
  d.box_solver = dmpc::BoxSolver::FastGradient;
  const SolverOptions<float> f = d.cast<float>();
  EXPECT_EQ(f.tolerance, SolverOptions<float>{}.tolerance);
  EXPECT_EQ(f.tolerance, 1e-5f);
  EXPECT_EQ(f.max_iterations, 77);
  EXPECT_EQ(f.box_solver, dmpc::BoxSolver::FastGradient);
  EXPECT_EQ(f.cast<double>().tolerance, 1e-9);
  EXPECT_EQ(f.cast<double>().max_iterations, 77);
  EXPECT_EQ(d.cast<double>().tolerance, d.tolerance);
  // Another tolerance is converted ...
  d.tolerance = 1e-4;
  EXPECT_EQ(d.cast<float>().tolerance, static_cast<float>(1e-4));
  d.tolerance = 2e-6;
  EXPECT_EQ(d.cast<float>().tolerance, static_cast<float>(2e-6));
  // ... and refused below what float can honour, with the smallest allowed value.
  for (double tol : {1e-6, 1e-8, 1e-12}) {
    d.tolerance = tol;
    expect_field([&] { d.cast<float>(); }, "solver.tolerance");
  }
  d.tolerance = 1e-8;
  try {
    d.cast<float>();
  } catch (const dmpc::InvalidArgument& e) {
    EXPECT_NE(std::string(e.what()).find("1.19209e-06"), std::string::npos) << e.what();
  }
  EXPECT_EQ(d.cast<double>().tolerance, 1e-8);  // fine in double
  // validate(): a float tolerance of 1e-9 (what copying double's default gave) is refused,
  // naming the field and the smallest allowed value; so is one below double's bound.
  SolverOptions<float> bad;
  bad.tolerance = 1e-9f;
  expect_field([&] { dmpc::validate(bad); }, "solver.tolerance");
  try {
    dmpc::validate(bad);
  } catch (const dmpc::InvalidArgument& e) {
    EXPECT_NE(std::string(e.what()).find("smallest tolerance float can honour, 1.19209e-06"),
              std::string::npos)
        << e.what();
  }
  bad.tolerance = SolverOptions<float>::min_tolerance();
  EXPECT_NO_THROW(dmpc::validate(bad));
  SolverOptions<double> tiny;
  tiny.tolerance = 1e-16;
  expect_field([&] { dmpc::validate(tiny); }, "solver.tolerance");
  // ... and so does make_controller.
  const auto m = three_subsystems().cast<float>();
  const auto t = dmpc::Tuning<float>::uniform(m, {.horizon = dmpc::Horizon::make(8, 2)});
  dmpc::ControllerOptions<float> o;
  o.solver.tolerance = 1e-9f;
  for (Scheme s : {Scheme::Centralized, Scheme::Distributed, Scheme::PlanningSet})
    expect_field([&] { dmpc::make_controller(m, t, s, o); }, "solver.tolerance");
}

// two_tanks (the small four-tank-like plant) with bounds that bind for the steps below.
Tuning bounded_two_tank_tuning(const dmpc::CoupledModel<double>& m) {
  Tuning t =
      Tuning::uniform(m, {.horizon = dmpc::Horizon::make(12, 3), .move_weight = 0.05, .beta = 0.7});
  dmpc::Bounds<double> b;
  b.u_min = Vec::Constant(1, -0.3);
  b.u_max = Vec::Constant(1, 0.35);
  t.bounds = {b, b};
  return t;
}

// The float controller built from the cast model, tuning and options applies the double
// controller's moves within float accuracy, for every scheme, with and without bounds.
TEST(Cast, FloatControllerFromTheCastModelAndTuningGivesTheDoubleMoves) {
  const auto m = two_tanks(0.4);
  const auto mf = m.cast<float>();
  const Vec r = (Vec(2) << 1.0, -0.8).finished();
  for (bool bounded : {false, true}) {
    Tuning t = bounded_two_tank_tuning(m);
    if (!bounded) t.bounds.clear();
    const auto tf = t.cast<float>();
    for (Scheme s : {Scheme::Centralized, Scheme::Distributed, Scheme::PlanningSet}) {
      dmpc::ControllerOptions<double> od;
      dmpc::ControllerOptions<float> of;
      of.solver = od.solver.cast<float>();
      auto cd = dmpc::make_controller(m, t, s, od);
      auto cf = dmpc::make_controller(mf, tf, s, of);
      const auto ld = dmpc::simulate<double>(m, *cd, Vec::Zero(4), Vec::Zero(2), 120,
                                             dmpc::constant_reference<double>(r));
      const auto lf = dmpc::simulate<float>(mf, *cf, dmpc::Vector<float>::Zero(4),
                                            dmpc::Vector<float>::Zero(2), 120,
                                            dmpc::constant_reference<float>(r.cast<float>()));
      const double scale = 1 + ld.u.cwiseAbs().maxCoeff();
      EXPECT_LT((lf.u.cast<double>() - ld.u).cwiseAbs().maxCoeff(), 1e-4 * scale)
          << dmpc::to_string(s) << (bounded ? " bounded" : "");
      EXPECT_LT((lf.y.cast<double>() - ld.y).cwiseAbs().maxCoeff(), 1e-4 * scale)
          << dmpc::to_string(s) << (bounded ? " bounded" : "");
      if (bounded) {  // the bounds bind: the comparison covers the constrained steps
        EXPECT_NEAR(ld.u.maxCoeff(), 0.35, 1e-12) << dmpc::to_string(s);
      }
    }
  }
}

// Issue 11's symptom: a constrained float CMPC whose options are double's defaults cast to
// float solves every step (the tolerance 1e-9 copied from double made the fast gradient method
// run to its iteration limit); with ActiveSet and DualActiveSet too.
TEST(Cast, FloatCmpcWithTheCastDoubleOptionsNeverHitsItsIterationLimit) {
  const auto m = two_tanks(0.4);
  const auto mf = m.cast<float>();
  const auto tf = bounded_two_tank_tuning(m).cast<float>();
  for (dmpc::BoxSolver solver : {dmpc::BoxSolver::FastGradient, dmpc::BoxSolver::ActiveSet,
                                 dmpc::BoxSolver::DualActiveSet}) {
    dmpc::SolverOptions<double> d;
    d.box_solver = solver;
    dmpc::ControllerOptions<float> o;
    o.solver = d.cast<float>();
    EXPECT_EQ(o.solver.tolerance, 1e-5f);
    auto c = dmpc::make_controller(mf, tf, Scheme::Centralized, o);
    const dmpc::Matrix<float> A = mf.stacked_A(), B = mf.stacked_B();
    dmpc::Vector<float> x = dmpc::Vector<float>::Zero(4), u(2);
    c->reset(x, dmpc::Vector<float>::Zero(2));
    dmpc::Matrix<float> ref(2, 12);
    ref.row(0).setConstant(1.0f);
    ref.row(1).setConstant(-0.8f);
    Index limited = 0, solved = 0, max_iterations = 0;
    for (int k = 0; k < 150; ++k) {
      c->step(x, ref, u);
      ASSERT_EQ(c->last_reports().size(), 1u);
      const auto& rep = c->last_reports()[0];
      limited += rep.status == dmpc::StepStatus::IterationLimit;
      solved += rep.status == dmpc::StepStatus::Solved;
      max_iterations = std::max(max_iterations, rep.iterations);
      x = A * x + B * u;
    }
    EXPECT_EQ(limited, 0) << dmpc::to_string(solver);
    EXPECT_EQ(solved, 150) << dmpc::to_string(solver);
    EXPECT_LT(max_iterations, 200) << dmpc::to_string(solver);  // measured: 36 (FGM), 6
    EXPECT_GT(max_iterations, 0) << "the bounds must bind";
  }
}

}  // namespace
