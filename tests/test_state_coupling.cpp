// Coupling through the states (issue 11, parts 1 and 2): the model, its ZOH, the local laws
// and the certificate, each against an oracle that does not use the code under test: explicit
// rollouts, finite-difference optimality, a fine Runge-Kutta integration, a closed-loop
// simulation.
#include <dmpc/analysis/simulation.hpp>
#include <dmpc/analysis/stability.hpp>
#include <dmpc/control/controller.hpp>
#include <dmpc/model/augmented.hpp>
#include <dmpc/model/discretize.hpp>

#include <Eigen/LU>
#include <gtest/gtest.h>

#include <cmath>
#include <functional>
#include <iostream>
#include <random>
#include <vector>

#include "test_systems.hpp"

namespace {

using dmpc::Index;
using Mat = dmpc::Matrix<double>;
using Vec = dmpc::Vector<double>;

using dmpc_test::room_chain;
using dmpc_test::room_chain_continuous;
using dmpc_test::RoomChain;

const auto chain_tuning = dmpc_test::room_chain_tuning;

// ------------------------------------------------------------------------------ model layer

TEST(StateCouplingModel, GraphAndStackedMatrixHoldTheStateBlocks) {
  const auto m = room_chain_continuous(4);
  EXPECT_TRUE(m.state_coupled());
  EXPECT_EQ(m.state_coupling_blocks(), 6);
  EXPECT_EQ(m.graph().in(1), (std::vector<Index>{0, 2}));
  EXPECT_EQ(m.graph().out(0), (std::vector<Index>{1}));
  EXPECT_EQ(m.couplings(), 6);
  EXPECT_TRUE(m.coupled(1, 0));
  EXPECT_FALSE(m.coupled(2, 0));
  ASSERT_NE(m.state_block(1, 2), nullptr);
  EXPECT_EQ(m.state_block(0, 2), nullptr);
  EXPECT_EQ(m.input_block(1, 0), nullptr);  // heat, not heating power, crosses the wall
  // The stacked A, entry by entry, from the definition.
  const Mat A = m.stacked_A();
  const RoomChain p;
  EXPECT_DOUBLE_EQ(A(3, 0), p.through_wall);  // wall of room 1 from the zone of room 0
  EXPECT_DOUBLE_EQ(A(3, 4), p.through_wall);  // ... and from the zone of room 2
  EXPECT_DOUBLE_EQ(A(1, 2), p.through_wall);  // wall of room 0 from the zone of room 1
  EXPECT_DOUBLE_EQ(A(1, 4), 0.0);             // ... not from room 2's, two walls away
  EXPECT_DOUBLE_EQ(A(0, 2), 0.0);             // zones see only their own wall
  EXPECT_DOUBLE_EQ(A(1, 3), 0.0);             // walls do not see each other
  EXPECT_DOUBLE_EQ(A(1, 0), p.zone_wall);
}

TEST(StateCouplingModel, BadBlocksAreNamed) {
  auto base = [] {
    std::vector<dmpc::Subsystem<double>> subs(2);
    for (Index i = 0; i < 2; ++i) {
      subs[static_cast<size_t>(i)].A = Mat::Identity(2, 2) * 0.5;
      subs[static_cast<size_t>(i)].C = Mat::Identity(1, 2);
      subs[static_cast<size_t>(i)].couplings.push_back({i, Mat::Ones(2, 1)});
    }
    return subs;
  };
  auto expect_field = [](std::vector<dmpc::Subsystem<double>> subs, const std::string& field) {
    try {
      dmpc::make_model(std::move(subs));
      ADD_FAILURE() << "no exception for " << field;
    } catch (const dmpc::InvalidArgument& e) {
      EXPECT_EQ(e.field(), field) << e.what();
    }
  };
  auto s = base();
  s[1].state_couplings.push_back({1, Mat::Ones(2, 2)});
  expect_field(s, "subsystems[1].state_couplings[0].from");
  s = base();
  s[1].state_couplings.push_back({2, Mat::Ones(2, 2)});
  expect_field(s, "subsystems[1].state_couplings[0].from");
  s = base();
  s[0].state_couplings.push_back({1, Mat::Ones(2, 3)});
  expect_field(s, "subsystems[0].state_couplings[0].A");
  s = base();
  s[0].state_couplings.push_back({1, Mat::Ones(2, 2)});
  s[0].state_couplings.push_back({1, Mat::Ones(2, 2)});
  expect_field(s, "subsystems[0].state_couplings[1].from");
  s = base();
  Mat bad = Mat::Ones(2, 2);
  bad(1, 1) = std::nan("");
  s[0].state_couplings.push_back({1, bad});
  expect_field(s, "subsystems[0].state_couplings[0].A");
  // A zero block is no coupling.
  s = base();
  s[0].state_couplings.push_back({1, Mat::Zero(2, 2)});
  const auto m = dmpc::make_model(std::move(s));
  EXPECT_FALSE(m.state_coupled());
  EXPECT_EQ(m.couplings(), 0);
}

TEST(StateCouplingModel, AugmentedModelMatchesThePhysicalRollout) {
  // x_aug(k+1) = A_aug x_aug(k) + B_aug du(k), with x_aug = [x(k) - x(k-1) ; C x(k)], against
  // the physical recursion x(k+1) = A x(k) + B u(k) of the stacked plant.
  const auto m = room_chain(3);
  const auto aug = dmpc::augment(m);
  const Mat A = m.stacked_A(), B = m.stacked_B(), C = m.stacked_C();
  const Mat Aa = aug.dense_A(), Ba = aug.dense_B();
  std::mt19937 gen(3);
  std::normal_distribution<double> n(0, 1);
  Vec x_prev = Vec::NullaryExpr(A.rows(), [&] { return n(gen); });
  Vec u_prev = Vec::NullaryExpr(B.cols(), [&] { return n(gen); });
  Vec x = A * x_prev + B * u_prev;
  auto stack = [&](const Vec& now, const Vec& prev) {
    Vec z(aug.total_states());
    for (Index i = 0; i < 3; ++i) {
      z.segment(aug.state_offset(i), 2) = now.segment(2 * i, 2) - prev.segment(2 * i, 2);
      z(aug.state_offset(i) + 2) = (C * now)(i);
    }
    return z;
  };
  for (int k = 0; k < 5; ++k) {
    const Vec u = u_prev + Vec::NullaryExpr(B.cols(), [&] { return n(gen); });
    const Vec x_next = A * x + B * u;
    const Vec predicted = Aa * stack(x, x_prev) + Ba * (u - u_prev);
    EXPECT_LT((predicted - stack(x_next, x)).norm(), 1e-12);
    x_prev = x;
    x = x_next;
    u_prev = u;
  }
}

// ------------------------------------------------------------------------------ ZOH

// x(Ts) of dx/dt = Ac x + Bc u (u held) by classical Runge-Kutta with many small steps.
Vec rk4(const Mat& Ac, const Mat& Bc, const Vec& x0, const Vec& u, double Ts, int steps) {
  const double h = Ts / steps;
  Vec x = x0;
  auto f = [&](const Vec& v) -> Vec { return Ac * v + Bc * u; };
  for (int s = 0; s < steps; ++s) {
    const Vec k1 = f(x), k2 = f(x + 0.5 * h * k1), k3 = f(x + 0.5 * h * k2), k4 = f(x + h * k3);
    x += h / 6 * (k1 + 2 * k2 + 2 * k3 + k4);
  }
  return x;
}

TEST(StateCouplingZoh, ExactPatternIsTheIntegratedPlantAndFillsIn) {
  const Index N = 5;
  const double Ts = 0.5;
  const auto c = room_chain_continuous(N);
  dmpc::ZohOptions exact;
  exact.pattern = dmpc::ZohPattern::Exact;
  const auto d = dmpc::discretize_zoh(c, Ts, exact);
  std::mt19937 gen(5);
  std::normal_distribution<double> n(0, 1);
  const Vec x0 = Vec::NullaryExpr(c.total_states(), [&] { return n(gen); });
  const Vec u = Vec::NullaryExpr(c.total_inputs(), [&] { return n(gen); });
  const Vec expected = rk4(c.stacked_A(), c.stacked_B(), x0, u, Ts, 2000);
  EXPECT_LT((d.stacked_A() * x0 + d.stacked_B() * u - expected).norm(), 1e-10);
  // Fill-in: every room now acts on every other one.
  EXPECT_EQ(d.couplings(), N * (N - 1));
}

TEST(StateCouplingZoh, NeighbourPatternKeepsTheGraphAndItsBlocksAreExact) {
  const Index N = 6;
  const double Ts = 0.25;
  const auto c = room_chain_continuous(N);
  const auto near = dmpc::discretize_zoh(c, Ts);  // ZohPattern::Neighbours, 2 hops
  dmpc::ZohOptions exact;
  exact.pattern = dmpc::ZohPattern::Exact;
  const auto full = dmpc::discretize_zoh(c, Ts, exact);
  EXPECT_EQ(near.couplings(), c.couplings());  // the pattern of the continuous plant
  for (Index i = 0; i < N; ++i) EXPECT_EQ(near.graph().in(i), c.graph().in(i));
  const Mat An = near.stacked_A(), Af = full.stacked_A();
  const Mat Bn = near.stacked_B(), Bf = full.stacked_B();
  double kept = 0, dropped = 0;
  for (Index i = 0; i < N; ++i)
    for (Index j = 0; j < N; ++j) {
      const bool in_pattern = i == j || c.coupled(i, j);
      const Mat dA = An.block(2 * i, 2 * j, 2, 2) - Af.block(2 * i, 2 * j, 2, 2);
      const Mat dB = Bn.block(2 * i, j, 2, 1) - Bf.block(2 * i, j, 2, 1);
      if (in_pattern)
        kept = std::max({kept, dA.cwiseAbs().maxCoeff(), dB.cwiseAbs().maxCoeff()});
      else
        dropped = std::max({dropped, Af.block(2 * i, 2 * j, 2, 2).cwiseAbs().maxCoeff(),
                            Bf.block(2 * i, j, 2, 1).cwiseAbs().maxCoeff()});
    }
  // Kept blocks: error of order Ts^5 (walks that leave the 2-hop neighbourhood and come back);
  // dropped ones: of order Ts^2 (two wall crossings), far larger.
  EXPECT_LT(kept, 1e-6);
  EXPECT_GT(dropped, 5e-5);
  EXPECT_GT(dropped, 100 * kept);
  std::cout << "largest kept-block error " << kept << ", largest dropped block " << dropped << "\n";
  // One hop is coarser than two.
  dmpc::ZohOptions one;
  one.hops = 1;
  const Mat A1 = dmpc::discretize_zoh(c, Ts, one).stacked_A();
  const double err1 = (A1.block(2, 0, 2, 2) - Af.block(2, 0, 2, 2)).cwiseAbs().maxCoeff();
  const double err2 = (An.block(2, 0, 2, 2) - Af.block(2, 0, 2, 2)).cwiseAbs().maxCoeff();
  EXPECT_LT(err2, err1);
  dmpc::ZohOptions bad;
  bad.hops = 0;
  EXPECT_THROW(dmpc::discretize_zoh(c, Ts, bad), dmpc::InvalidArgument);
}

// ------------------------------------------------------------------------------ local laws

// Controller i's cost (11a) by explicit rollout of its physical velocity-form dynamics, with
// the neighbours' moves and states taken from their messages of sample k-1 (age 1), read as
// the law documents: the plan shifted by one sample (Shifted), the state part either the
// trajectory dx_j(k..k+Np-1) or the roll-out of j's own dynamics from dx_j(k-1).
struct RolloutCost {
  const dmpc::CoupledModel<double>* model;
  const dmpc::Tuning<double>* tuning;
  dmpc::Scheme scheme;
  Index id;
  Vec dx0, y0;  // x_aug of controller id
  Mat reference;
  std::vector<Vec> payload;  // per neighbour (model graph order)
  Vec w_prev;                // w(k-1) (measured disturbance), empty without
  Mat W;                     // column l = w(k+l), the last column held

  // du_j(k+l) for l = 0..Np-1 from a plan `theta` of subsystem j made at k - lag.
  std::vector<Vec> moves(Index j, const Vec& theta, Index lag) const {
    const Index Np = tuning->horizon.prediction, Nu = tuning->horizon.control;
    const Index nu = model->inputs(j);
    std::vector<Vec> du(static_cast<size_t>(Np), Vec::Zero(nu));
    for (Index l = 0; l < Np; ++l) {
      const Index e = l + lag;  // entry of the plan
      if (e >= Nu) continue;
      if (scheme == dmpc::Scheme::PlanningSet)
        du[static_cast<size_t>(l)] = std::pow(tuning->beta[static_cast<size_t>(j)], double(e)) *
                                     theta.head(nu);
      else
        du[static_cast<size_t>(l)] = theta.segment(e * nu, nu);
    }
    return du;
  }
  Index plan_size(Index j) const {
    return scheme == dmpc::Scheme::PlanningSet ? model->inputs(j)
                                               : tuning->horizon.control * model->inputs(j);
  }
  // dx_j(k+l), l = 0..Np-1, from j's message.
  std::vector<Vec> neighbour_states(size_t slot) const {
    const Index j = model->graph().in(id)[slot];
    const Index Np = tuning->horizon.prediction, nx = model->states(j);
    const Vec& m = payload[slot];
    const Index p = plan_size(j);
    std::vector<Vec> dx(static_cast<size_t>(Np));
    if (tuning->state_message == dmpc::StateMessage::Trajectory) {
      for (Index l = 0; l < Np; ++l) dx[static_cast<size_t>(l)] = m.segment(p + l * nx, nx);
    } else {
      const auto& s = model->subsystem(j);
      const auto du = moves(j, m.head(p), 0);  // the plan made at k-1 starts at k-1
      Vec v = s.A * m.segment(p, nx) + model->own_input(j) * du[0];
      for (Index l = 0; l < Np; ++l) {
        dx[static_cast<size_t>(l)] = v;
        if (l + 1 < Np) v = s.A * v + model->own_input(j) * du[static_cast<size_t>(l + 1)];
      }
    }
    return dx;
  }
  // The predicted own dx(k+1..k+Np) and y(k+1..k+Np) for decision theta.
  void rollout(const Vec& theta, std::vector<Vec>& dx, std::vector<Vec>& y) const {
    const Index Np = tuning->horizon.prediction;
    const auto& s = model->subsystem(id);
    const auto& nb = model->graph().in(id);
    const auto own = moves(id, theta, 0);
    std::vector<std::vector<Vec>> du_n, dx_n;
    for (size_t k = 0; k < nb.size(); ++k) {
      du_n.push_back(moves(nb[k], payload[k].head(plan_size(nb[k])), 1));
      const bool state = model->state_block(id, nb[k]) != nullptr;
      dx_n.push_back(state ? neighbour_states(k) : std::vector<Vec>());
    }
    Vec v = dx0, out = y0;
    dx.clear();
    y.clear();
    for (Index l = 0; l < Np; ++l) {
      Vec next = s.A * v + model->own_input(id) * own[static_cast<size_t>(l)];
      if (s.F.cols() > 0) {  // dw(k+l) = w(k+l) - w(k+l-1)
        const Vec now = W.col(std::min<Index>(l, W.cols() - 1));
        const Vec before = l == 0 ? w_prev : Vec(W.col(std::min<Index>(l - 1, W.cols() - 1)));
        next += s.F * (now - before);
      }
      for (size_t k = 0; k < nb.size(); ++k) {
        if (const Mat* B = model->input_block(id, nb[k]))
          next += *B * du_n[k][static_cast<size_t>(l)];
        if (const Mat* A = model->state_block(id, nb[k]))
          next += *A * dx_n[k][static_cast<size_t>(l)];
      }
      v = next;
      out = out + s.C * v;
      dx.push_back(v);
      y.push_back(out);
    }
  }
  double operator()(const Vec& theta) const {
    std::vector<Vec> dx, y;
    rollout(theta, dx, y);
    const auto& w = tuning->weights[static_cast<size_t>(id)];
    double J = 0;
    for (size_t l = 0; l < y.size(); ++l) {
      const Vec e = y[l] - reference.col(static_cast<Index>(l));
      J += e.dot(w.Q * e);
    }
    for (const Vec& du : moves(id, theta, 0)) J += du.dot(w.R * du);
    return J;
  }
};

// Optimality of a decision: the gradient of the rolled-out cost vanishes there (central
// differences are exact for a quadratic up to rounding).
void expect_stationary(const RolloutCost& cost, const Vec& theta) {
  const double h = 1e-4, J0 = cost(theta);
  for (Index r = 0; r < theta.size(); ++r) {
    Vec a = theta, b = theta;
    a(r) += h;
    b(r) -= h;
    EXPECT_NEAR((cost(a) - cost(b)) / (2 * h), 0.0, 1e-6 * (1 + J0)) << "entry " << r;
  }
}

class LocalLaw : public ::testing::TestWithParam<std::tuple<dmpc::Scheme, dmpc::StateMessage>> {};

TEST_P(LocalLaw, DecisionMinimisesTheRolledOutCostAndTheMessageIsItsPrediction) {
  const auto [scheme, message] = GetParam();
  const auto m = room_chain(4);
  const auto t = chain_tuning(m, message);
  const Index id = 1;  // neighbours 0 and 2, both through the walls
  auto c = dmpc::LocalController<double>::make(m, id, t, scheme);
  const Index Np = t.horizon.prediction;
  const Index plan = scheme == dmpc::Scheme::PlanningSet ? 1 : t.horizon.control;
  const Index extra = message == dmpc::StateMessage::Trajectory ? Np * 2 : 2;
  EXPECT_EQ(c.state_message_size(), extra);
  EXPECT_EQ(c.message_size(), plan + extra);
  EXPECT_EQ(c.neighbours(), (std::vector<Index>{0, 2}));

  std::mt19937 gen(7);
  std::normal_distribution<double> n(0, 1);
  RolloutCost cost{&m, &t, scheme, id, Vec(), Vec(), Mat(), {}};
  cost.dx0 = Vec::NullaryExpr(2, [&] { return n(gen); });
  cost.y0 = Vec::NullaryExpr(1, [&] { return n(gen); });
  cost.reference = Mat::NullaryExpr(1, Np, [&] { return n(gen); });
  // Sample 0 with nothing received, then sample 1 with the peers' messages of sample 0.
  auto inbox = c.make_inbox();
  Vec x_aug(3);
  x_aug << cost.dx0, cost.y0;
  c.step_augmented(x_aug, cost.reference, inbox);
  for (size_t k = 0; k < inbox.size(); ++k) {
    inbox[k].sample = 0;
    inbox[k].payload = Vec::NullaryExpr(inbox[k].payload.size(), [&] { return n(gen); });
    cost.payload.push_back(inbox[k].payload);
  }
  c.set_full_plan(true);
  const auto& step = c.step_augmented(x_aug, cost.reference, inbox);
  const Vec theta = c.decision();
  expect_stationary(cost, theta);
  // The broadcast: the decision, then the state part.
  ASSERT_EQ(step.message.payload.size(), plan + extra);
  EXPECT_LT((step.message.payload.head(plan) - theta).norm(), 1e-12);
  if (message == dmpc::StateMessage::Trajectory) {
    std::vector<Vec> dx, y;
    cost.rollout(theta, dx, y);
    for (Index l = 0; l < Np; ++l)
      EXPECT_LT((step.message.payload.segment(plan + 2 * l, 2) - dx[static_cast<size_t>(l)]).norm(),
                1e-10)
          << "l = " << l;
  } else {
    EXPECT_LT((step.message.payload.tail(2) - cost.dx0).norm(), 1e-14);
  }
}

INSTANTIATE_TEST_SUITE_P(Schemes, LocalLaw,
                         ::testing::Combine(::testing::Values(dmpc::Scheme::Distributed,
                                                              dmpc::Scheme::PlanningSet),
                                            ::testing::Values(dmpc::StateMessage::Trajectory,
                                                              dmpc::StateMessage::StatePlusPlan)));

TEST(MeasuredDisturbance, DecisionMinimisesTheRolledOutCostWithTheForecast) {
  const auto m = room_chain(3, 0.25, true);
  ASSERT_EQ(m.total_disturbances(), 3);
  for (auto scheme : {dmpc::Scheme::Distributed, dmpc::Scheme::PlanningSet}) {
    const auto t = chain_tuning(m, dmpc::StateMessage::Trajectory);
    const Index id = 1, Np = t.horizon.prediction;
    auto c = dmpc::LocalController<double>::make(m, id, t, scheme);
    EXPECT_EQ(c.disturbances(), 1);
    std::mt19937 gen(9);
    std::normal_distribution<double> n(0, 1);
    RolloutCost cost{&m, &t, scheme, id, Vec(), Vec(), Mat(), {}, Vec(), Mat()};
    cost.dx0 = Vec::NullaryExpr(2, [&] { return n(gen); });
    cost.y0 = Vec::NullaryExpr(1, [&] { return n(gen); });
    cost.reference = Mat::NullaryExpr(1, Np, [&] { return n(gen); });
    Vec x_aug(3);
    x_aug << cost.dx0, cost.y0;
    auto inbox = c.make_inbox();
    const Mat w0 = Mat::Constant(1, 1, 4.0);
    EXPECT_THROW(c.step_augmented(x_aug, cost.reference, inbox), dmpc::InvalidArgument);
    EXPECT_THROW(c.step_augmented(x_aug, cost.reference, Mat::Ones(1, 2), inbox),
                 dmpc::InvalidArgument);
    c.step_augmented(x_aug, cost.reference, w0, inbox);
    for (size_t k = 0; k < inbox.size(); ++k) {
      inbox[k].sample = 0;
      inbox[k].payload = Vec::NullaryExpr(inbox[k].payload.size(), [&] { return n(gen); });
      cost.payload.push_back(inbox[k].payload);
    }
    cost.w_prev = w0.col(0);
    for (Index cols : {Index(1), Np}) {
      cost.W = Mat::NullaryExpr(1, cols, [&] { return 5 + n(gen); });
      auto probe = c;  // both forecasts from the same sample
      const auto& step = probe.step_augmented(x_aug, cost.reference, cost.W, inbox);
      const Vec theta = probe.decision();
      expect_stationary(cost, theta);
      std::vector<Vec> dx, y;
      cost.rollout(theta, dx, y);
      const Index plan = theta.size();
      for (Index l = 0; l < Np; ++l)
        EXPECT_LT(
            (step.message.payload.segment(plan + 2 * l, 2) - dx[static_cast<size_t>(l)]).norm(),
            1e-10);
    }
  }
}

TEST(MeasuredDisturbance, ModelValidationAndZoh) {
  auto subs = std::vector<dmpc::Subsystem<double>>(1);
  subs[0].A = Mat::Identity(2, 2) * 0.5;
  subs[0].C = Mat::Identity(1, 2);
  subs[0].couplings.push_back({0, Mat::Ones(2, 1)});
  subs[0].F = Mat::Ones(3, 1);
  try {
    dmpc::make_model(subs);
    ADD_FAILURE() << "F of the wrong size accepted";
  } catch (const dmpc::InvalidArgument& e) {
    EXPECT_EQ(e.field(), "subsystems[0].F");
  }
  subs[0].F = Mat::Constant(2, 1, std::nan(""));
  EXPECT_THROW(dmpc::make_model(subs), dmpc::InvalidArgument);
  // ZOH: w held over the sample, as u is (against Runge-Kutta), for the input-coupled path and
  // for the state-coupled one.
  const double Ts = 0.4;
  for (Index N : {Index(1), Index(3)}) {
    const auto c = room_chain_continuous(N, RoomChain{}, true);
    dmpc::ZohOptions exact;
    exact.pattern = dmpc::ZohPattern::Exact;
    const auto d = dmpc::discretize_zoh(c, Ts, exact);
    Mat BF(c.total_states(), c.total_inputs() + c.total_disturbances());
    BF << c.stacked_B(), Mat(c.sparse_F());
    const Vec x0 = Vec::LinSpaced(c.total_states(), -1, 2);
    const Vec uw = Vec::LinSpaced(BF.cols(), 0.5, 3);
    const Vec expected = rk4(c.stacked_A(), BF, x0, uw, Ts, 2000);
    const Vec got = d.stacked_A() * x0 + d.stacked_B() * uw.head(N) +
                    Mat(d.sparse_F()) * uw.tail(N);
    // Exact pattern: F_d keeps only the own block (the neighbours' w_j, order Ts^2, dropped).
    EXPECT_LT((got - expected).norm(), N == 1 ? 1e-10 : 1e-2) << N;
  }
}

// ------------------------------------------------------------------------------ closed loop

// Closed loop of the plant = the controllers' model, every controller fed the true state.
// Returns the states x(k), k = 0..K.
std::vector<Vec> run(dmpc::Controller<double>& c, const dmpc::CoupledModel<double>& plant,
                     const Vec& x0, const Mat& reference, Index K) {
  const Mat A = plant.stacked_A(), B = plant.stacked_B();
  Vec x = x0, u = Vec::Zero(plant.total_inputs());
  c.reset(x0, u);
  std::vector<Vec> xs{x};
  for (Index k = 0; k < K; ++k) {
    c.step(x, reference, u);
    x = A * x + B * u;
    xs.push_back(x);
  }
  return xs;
}

// The decay per sample of ||x(k) - x(k-1)|| + ||x(k)|| between samples K1 and K2, each end
// averaged over 10 samples (a complex pair makes the norm oscillate): rho once the slowest mode
// dominates.
double decay_rate(const std::vector<Vec>& xs, Index K1, Index K2) {
  auto size = [&](Index k) {
    return (xs[static_cast<size_t>(k)] - xs[static_cast<size_t>(k - 1)]).norm() +
           xs[static_cast<size_t>(k)].norm();
  };
  double a = 0, b = 0;
  for (Index k = 0; k < 10; ++k) {
    a += size(K1 + k);
    b += size(K2 - 10 + k + 1);
  }
  return std::pow(b / a, 1.0 / double(K2 - K1 - 9));
}

TEST(StateCouplingClosedLoop, CertificateMatchesTheSimulatedDecay) {
  const auto m = room_chain(4);
  for (auto scheme :
       {dmpc::Scheme::Centralized, dmpc::Scheme::Distributed, dmpc::Scheme::PlanningSet})
    for (auto message : {dmpc::StateMessage::Trajectory, dmpc::StateMessage::StatePlusPlan}) {
      if (scheme == dmpc::Scheme::Centralized && message == dmpc::StateMessage::StatePlusPlan)
        continue;
      const auto t = chain_tuning(m, message);
      auto c = dmpc::make_controller(m, t, scheme);
      const auto report = dmpc::check_stability(*c);
      ASSERT_TRUE(report.converged);
      const double rho = report.spectral_radius;
      // Simulated: from a random start with zero reference, ||x(k) - x(k-1)|| + ||y|| decays
      // like rho^k once the slowest mode dominates.
      std::mt19937 gen(11);
      std::normal_distribution<double> n(0, 1);
      const Vec x0 = Vec::NullaryExpr(m.total_states(), [&] { return n(gen); });
      const Mat r = Mat::Zero(m.total_outputs(), t.horizon.prediction);
      const Index K1 = 150, K2 = 250;
      const auto xs = run(*c, m, x0, r, K2 + 1);
      const double simulated = decay_rate(xs, K1, K2);
      EXPECT_NEAR(simulated, rho, 0.01 * rho)
          << dmpc::to_string(scheme) << " " << dmpc::to_string(message);
      EXPECT_LT(rho, 1.0);
    }
}

TEST(StateCouplingClosedLoop, CertificateAgainstTheExactPlantMatchesItsSimulation) {
  // Controllers built on the neighbour pattern (ZOH with one hop: the largest dropped blocks),
  // the plant the exact ZOH with its fill-in: the certificate with the plant in the loop
  // against a simulation of that plant.
  const Index N = 5;
  const double Ts = 1.0;
  const auto c = room_chain_continuous(N);
  dmpc::ZohOptions near;
  near.hops = 1;
  const auto m = dmpc::discretize_zoh(c, Ts, near);
  dmpc::ZohOptions exact;
  exact.pattern = dmpc::ZohPattern::Exact;
  const auto plant = dmpc::discretize_zoh(c, Ts, exact);
  ASSERT_GT(plant.couplings(), m.couplings());
  for (auto scheme :
       {dmpc::Scheme::Centralized, dmpc::Scheme::Distributed, dmpc::Scheme::PlanningSet}) {
    const auto t = chain_tuning(m, dmpc::StateMessage::Trajectory);
    auto ctl = dmpc::make_controller(m, t, scheme);
    const auto own = dmpc::check_stability(*ctl);
    const auto same = dmpc::check_stability(*ctl, m);
    EXPECT_NEAR(same.spectral_radius, own.spectral_radius, 1e-12);
    const auto on_exact = dmpc::check_stability(*ctl, plant);
    ASSERT_TRUE(on_exact.converged);
    std::mt19937 gen(4);
    std::normal_distribution<double> n(0, 1);
    const Vec x0 = Vec::NullaryExpr(plant.total_states(), [&] { return n(gen); });
    const Mat r = Mat::Zero(plant.total_outputs(), t.horizon.prediction);
    const Index K1 = 100, K2 = 200;
    const auto xs = run(*ctl, plant, x0, r, K2 + 1);
    EXPECT_NEAR(decay_rate(xs, K1, K2), on_exact.spectral_radius, 0.01 * on_exact.spectral_radius)
        << dmpc::to_string(scheme);
    // A plant of other sizes is refused by name.
    try {
      dmpc::check_stability(*ctl, room_chain(4));
      ADD_FAILURE() << "a plant of another size was accepted";
    } catch (const dmpc::InvalidArgument& e) {
      EXPECT_EQ(e.field(), "plant");
    }
  }
}

TEST(StateCouplingClosedLoop, TracksASetPointWithoutOffset) {
  const auto m = room_chain(3);
  for (auto scheme :
       {dmpc::Scheme::Centralized, dmpc::Scheme::Distributed, dmpc::Scheme::PlanningSet}) {
    const auto t = chain_tuning(m, dmpc::StateMessage::Trajectory);
    auto c = dmpc::make_controller(m, t, scheme);
    Mat r(3, t.horizon.prediction);
    r.row(0).setConstant(1.0);
    r.row(1).setConstant(-0.5);
    r.row(2).setConstant(2.0);
    const auto xs = run(*c, m, Vec::Zero(6), r, 400);
    const Vec y = m.stacked_C() * xs.back();
    EXPECT_LT((y - r.col(0)).norm(), 1e-6) << dmpc::to_string(scheme);
  }
}

TEST(MeasuredDisturbance, NoOffsetAfterAForecastDisturbanceStep) {
  // The outdoor temperature drops by 10 K at sample 40; the controllers know it now (Np
  // columns: the forecast) or only when it happens (1 column). Both end without offset (the
  // velocity form's integrator).
  const auto m = room_chain(3, 0.25, true);
  const auto t = chain_tuning(m, dmpc::StateMessage::Trajectory);
  const Index Np = t.horizon.prediction;
  auto reference = [](Index, Mat& out) { out.setConstant(1.0); };
  auto outdoor = [](Index k, Mat& out) {
    for (Index l = 0; l < out.cols(); ++l) out.col(l).setConstant(k + l >= 40 ? -10.0 : 0.0);
  };
  for (auto scheme :
       {dmpc::Scheme::Centralized, dmpc::Scheme::Distributed, dmpc::Scheme::PlanningSet}) {
    double peak[2] = {0, 0};
    for (int f = 0; f < 2; ++f) {
      auto c = dmpc::make_controller(m, t, scheme);
      // Start at the steady state of r = 1 with w = 0: x = (I - A)^-1 B u, u from C x = 1.
      const Mat A = m.stacked_A(), B = m.stacked_B(), C = m.stacked_C();
      const Mat G = C * (Mat::Identity(6, 6) - A).inverse() * B;
      const Vec u0 = G.inverse() * Vec::Ones(3);
      const Vec x0 = (Mat::Identity(6, 6) - A).inverse() * B * u0;
      Vec u_probe = u0;
      EXPECT_THROW(c->step(x0, Mat::Ones(3, Np), u_probe), dmpc::InvalidArgument);
      const auto log = dmpc::simulate<double>(m, *c, x0, u0, 400, reference, outdoor,
                                              f == 0 ? Index(1) : Np);
      ASSERT_EQ(log.w.cols(), 400);
      EXPECT_DOUBLE_EQ(log.w(0, 39), 0.0);
      EXPECT_DOUBLE_EQ(log.w(0, 40), -10.0);
      EXPECT_LT((log.y.col(400) - Vec::Ones(3)).norm(), 1e-6) << dmpc::to_string(scheme);
      peak[f] = (log.y.array() - 1.0).abs().maxCoeff();
    }
    // Both see the drop (a forecast is no promise of a smaller peak: with Nu = 3 blocked
    // moves the open-loop optimum moves the input the wrong way first, which a brute-force
    // optimum of the same cost confirms).
    EXPECT_GT(peak[0], 1e-3);
    EXPECT_GT(peak[1], 1e-3);
  }
}

TEST(BoundSchedule, NewValuesHoldFromTheNextStepAndBadOnesChangeNothing) {
  // Heating power 0..2 by night, 0..0.3 from sample 60 on (a tighter budget); the reference
  // asks for more than 0.3 gives, so the bound is active and every applied input must sit
  // within the bounds in force.
  const auto m = room_chain(3);
  auto t = chain_tuning(m, dmpc::StateMessage::Trajectory);
  dmpc::Bounds<double> wide, tight;
  wide.u_min = Vec::Zero(1);
  wide.u_max = Vec::Constant(1, 2.0);
  tight.u_min = Vec::Zero(1);
  tight.u_max = Vec::Constant(1, 0.3);
  t.bounds.assign(3, wide);
  for (auto scheme :
       {dmpc::Scheme::Centralized, dmpc::Scheme::Distributed, dmpc::Scheme::PlanningSet}) {
    auto c = dmpc::make_controller(m, t, scheme);
    // Bad schedules, each refused by name, and the controller unchanged.
    try {
      dmpc::Bounds<double> soft = wide;
      soft.y_max = Vec::Constant(1, 5.0);
      c->set_bounds({wide, soft, wide});
      ADD_FAILURE() << "a new kind of bound was accepted";
    } catch (const dmpc::InvalidArgument& e) {
      EXPECT_EQ(e.field(), "bounds[1]");
    }
    try {
      dmpc::Bounds<double> inverted = wide;
      inverted.u_min = Vec::Constant(1, 3.0);
      c->set_bounds({wide, wide, inverted});
      ADD_FAILURE() << "inverted bounds were accepted";
    } catch (const dmpc::InvalidArgument& e) {
      EXPECT_EQ(e.field().rfind("bounds[2]", 0), 0u) << e.field();
    }
    EXPECT_THROW(c->set_bounds({wide, wide}), dmpc::InvalidArgument);
    EXPECT_EQ(c->tuning().bounds[2].u_max(0), 2.0);
    dmpc::SimulationInputs<double> in;
    in.reference = [](Index, Mat& out) { out.setConstant(3.0); };
    in.before_step = [&](Index k, dmpc::Controller<double>& ctl) {
      if (k == 60) ctl.set_bounds({tight, tight, tight});
    };
    const auto log = dmpc::simulate<double>(m, *c, Vec::Zero(6), Vec::Zero(3), 120, in);
    const double eps = 1e-9;
    EXPECT_GT(log.u.leftCols(60).maxCoeff(), 0.3 + 1e-3) << dmpc::to_string(scheme);
    EXPECT_LE(log.u.leftCols(60).maxCoeff(), 2.0 + eps);
    EXPECT_LE(log.u.rightCols(60).maxCoeff(), 0.3 + eps) << dmpc::to_string(scheme);
    EXPECT_GE(log.u.minCoeff(), -eps);
    EXPECT_NEAR(log.u.rightCols(1).maxCoeff(), 0.3, 1e-6);  // the bound is active
    EXPECT_EQ(c->tuning().bounds[0].u_max(0), 0.3);
  }
}

// set_bounds takes new values in place (the solver's factors kept, its warm start forgotten);
// a new quadratic output penalty sets the solver up again. Either way the controller must then
// move exactly as one built with the new bounds, from the same state and history.
TEST(BoundSchedule, NewValuesInPlaceEqualAControllerBuiltWithThem) {
  const auto m = room_chain(3);
  auto t = chain_tuning(m, dmpc::StateMessage::StatePlusPlan);
  dmpc::Bounds<double> night, day, day_penalty;
  night.u_min = Vec::Zero(1);
  night.u_max = Vec::Constant(1, 2.0);
  night.y_min = Vec::Constant(1, -1.0);
  night.y_max = Vec::Constant(1, 0.5);
  day = night;
  day.u_max = Vec::Constant(1, 1.2);
  day.y_min = Vec::Constant(1, 0.8);
  day.y_max = Vec::Constant(1, 1.5);
  day_penalty = day;
  day_penalty.output_penalty_quadratic = 3 * day.output_penalty_quadratic;
  const Mat A = m.stacked_A(), B = m.stacked_B();
  for (auto scheme :
       {dmpc::Scheme::Centralized, dmpc::Scheme::Distributed, dmpc::Scheme::PlanningSet})
    for (const bool new_penalty : {false, true}) {
      const dmpc::Bounds<double>& next = new_penalty ? day_penalty : day;
      const std::string what = std::string(dmpc::to_string(scheme)) +
                               (new_penalty ? " (new quadratic penalty)" : "");
      t.bounds.assign(3, night);
      auto changed = dmpc::make_controller(m, t, scheme);
      t.bounds.assign(3, next);
      auto built = dmpc::make_controller(m, t, scheme);
      // Ten samples under the night band first (a warm start for the changed controller to
      // forget), then the day band with a reference above it.
      const Mat r_night = Mat::Zero(3, t.horizon.prediction);
      const Mat r_day = Mat::Constant(3, t.horizon.prediction, 2.0);
      Vec x = Vec::Zero(6), u = Vec::Zero(3);
      changed->reset(x, u);
      for (int k = 0; k < 10; ++k) {
        changed->step(x, r_night, u);
        x = A * x + B * u;
      }
      changed->set_bounds({next, next, next});
      // The built controller gets the changed one's x(k-1) and u(k-1). CMPC holds nothing
      // else; the distributed controllers also hold the last messages, which only a reset of
      // both forgets (and that also forgets the solver's warm start).
      const Vec x_prev = A.lu().solve(x - B * u);
      built->reset(x_prev, u);
      if (scheme != dmpc::Scheme::Centralized) changed->reset(x_prev, u);
      Vec u_changed = u, u_built = u, x_built = x;
      double largest = 0;
      for (int k = 0; k < 20; ++k) {
        changed->step(x, r_day, u_changed);
        built->step(x_built, r_day, u_built);
        EXPECT_LT((u_changed - u_built).norm(), 1e-12 * (1 + u_built.norm())) << what << " k=" << k;
        largest = std::max(largest, u_built.maxCoeff());
        x = A * x + B * u_changed;
        x_built = A * x_built + B * u_built;
      }
      EXPECT_GT(largest, 0.3) << what;
      EXPECT_LE(largest, 1.2 + 1e-9) << what;     // within the day's heater range, ...
      if (scheme != dmpc::Scheme::PlanningSet) {  // ... which binds (CP-DMPC's plans are slower)
        EXPECT_NEAR(largest, 1.2, 1e-9) << what;
      }
    }
}

TEST(StateCouplingClosedLoop, CentralizedLawIsTheOneOfTheStackedPlant) {
  // CMPC on the state-coupled model against CMPC on one subsystem holding the stacked A, B, C
  // written out here from the blocks.
  const auto m = room_chain(3);
  Mat A = Mat::Zero(6, 6), B = Mat::Zero(6, 3), C = Mat::Zero(3, 6);
  for (Index i = 0; i < 3; ++i) {
    A.block(2 * i, 2 * i, 2, 2) = m.subsystem(i).A;
    for (const auto& sc : m.subsystem(i).state_couplings) A.block(2 * i, 2 * sc.from, 2, 2) = sc.A;
    for (const auto& b : m.subsystem(i).couplings) B.block(2 * i, b.from, 2, 1) = b.B;
    C.block(i, 2 * i, 1, 2) = m.subsystem(i).C;
  }
  const auto single = dmpc::make_single_model(A, B, C, *m.sample_time());
  const auto t = chain_tuning(m, dmpc::StateMessage::Trajectory);
  auto ts = t;
  ts.weights = {dmpc::Weights<double>::make(Mat::Identity(3, 3), 0.1 * Mat::Identity(3, 3))};
  ts.beta = {t.beta[0]};
  auto c1 = dmpc::make_controller(m, t, dmpc::Scheme::Centralized);
  auto c2 = dmpc::make_controller(single, ts, dmpc::Scheme::Centralized);
  Mat r = Mat::Ones(3, t.horizon.prediction);
  const auto x1 = run(*c1, m, Vec::Zero(6), r, 30);
  const auto x2 = run(*c2, single, Vec::Zero(6), r, 30);
  for (size_t k = 0; k < x1.size(); ++k) EXPECT_LT((x1[k] - x2[k]).norm(), 1e-10);
}

TEST(StateCouplingModel, EqualsTheFullCopyConstruction) {
  // The workaround of issue 11: every subsystem holds a copy of the whole plant (input
  // coupling only). Started from the same state, its outputs are the state-coupled plant's.
  const auto m = room_chain(3);
  const Mat A = m.stacked_A(), B = m.stacked_B(), C = m.stacked_C();
  std::vector<dmpc::Subsystem<double>> copies;
  for (Index i = 0; i < 3; ++i) {
    dmpc::Subsystem<double> s;
    s.A = A;
    s.C = C.row(i);
    for (Index j = 0; j < 3; ++j) s.couplings.push_back({j, B.col(j)});
    copies.push_back(s);
  }
  const auto fc = dmpc::make_model(std::move(copies), *m.sample_time());
  EXPECT_FALSE(fc.state_coupled());
  EXPECT_EQ(fc.total_states(), 18);
  std::mt19937 gen(2);
  std::normal_distribution<double> n(0, 1);
  Vec x = Vec::NullaryExpr(6, [&] { return n(gen); });
  Vec xf(18);
  xf << x, x, x;
  for (int k = 0; k < 20; ++k) {
    const Vec u = Vec::NullaryExpr(3, [&] { return n(gen); });
    x = A * x + B * u;
    xf = fc.stacked_A() * xf + fc.stacked_B() * u;
    EXPECT_LT((C * x - fc.stacked_C() * xf).norm(), 1e-12);
  }
}

// Where an input-coupled rewrite exists, the state-coupled model and its controllers are that
// rewrite. Subsystem 1 is driven by its own input alone, and its state acts on subsystem 0
// (A_01). The rewrite gives subsystem 0 a copy z of x_1 among its own states, driven by u_1
// as an input coupling: z(k+1) = A_11 z + B_11 u_1. Subsystem 0's controller then measures
// dz where the state-coupled one rolls x_1 out from the message (StatePlusPlan) or reads its
// predicted trajectory (Trajectory); both predict the same outputs from the same plan of peer
// 1, so every scheme must compute the same moves, and the loops have the same spectral radius
// (the rewrite adds only the mode z - x_1, whose eigenvalues are A_11's, here below it).
TEST(StateCouplingModel, EqualsItsInputCoupledRewrite) {
  const Mat A00 = (Mat(2, 2) << 0.9, 0.2, -0.1, 0.7).finished();
  const Mat A11 = (Mat(2, 2) << 0.5, 0.1, 0.0, 0.3).finished();
  const Mat A01 = (Mat(2, 2) << 0.3, 0.0, 0.2, 0.4).finished();
  const Mat B00 = (Mat(2, 1) << 1.0, 0.5).finished(), B11 = (Mat(2, 1) << 0.0, 1.0).finished();
  const Mat C0 = (Mat(1, 2) << 1.0, 0.0).finished(), C1 = (Mat(1, 2) << 0.0, 1.0).finished();
  const double Ts = 1.0;
  std::vector<dmpc::Subsystem<double>> coupled(2), rewrite(2);
  coupled[0].A = A00;
  coupled[0].C = C0;
  coupled[0].couplings = {{0, B00}};
  coupled[0].state_couplings = {{1, A01}};
  coupled[1].A = A11;
  coupled[1].C = C1;
  coupled[1].couplings = {{1, B11}};
  rewrite[1] = coupled[1];
  rewrite[0].A = Mat::Zero(4, 4);
  rewrite[0].A << A00, A01, Mat::Zero(2, 2), A11;
  rewrite[0].C = Mat::Zero(1, 4);
  rewrite[0].C.leftCols(2) = C0;
  rewrite[0].couplings = {{0, (Mat(4, 1) << B00, Mat::Zero(2, 1)).finished()},
                          {1, (Mat(4, 1) << Mat::Zero(2, 1), B11).finished()}};
  const auto S = dmpc::make_model(std::move(coupled), Ts);
  const auto R = dmpc::make_model(std::move(rewrite), Ts);
  ASSERT_TRUE(S.state_coupled());
  ASSERT_FALSE(R.state_coupled());

  // The moves of K samples from rest (an equilibrium under u0, so that x(-1) = x(0): the
  // state-coupled receiver, which has no message at k = 0, and the rewrite, which measures dz,
  // start from the same information) towards a reference step. R's state is [x_0 ; z ; x_1]
  // with z = x_1.
  const Vec u0 = (Vec(2) << 0.4, -0.3).finished();
  const Vec x0S = (Mat::Identity(4, 4) - S.stacked_A()).lu().solve(S.stacked_B() * u0);
  const Vec x0R = (Vec(6) << x0S.head(2), x0S.tail(2), x0S.tail(2)).finished();
  ASSERT_LT((R.stacked_A() * x0R + R.stacked_B() * u0 - x0R).norm(), 1e-12);  // rest in R too
  auto moves = [&u0](dmpc::Controller<double>& c, const dmpc::CoupledModel<double>& plant,
                     const Vec& x0, Index K, Index Np) {
    const Mat A = plant.stacked_A(), B = plant.stacked_B();
    const Mat r = (Mat(2, 1) << 1.0, -0.5).finished().replicate(1, Np);
    Vec x = x0, u = u0;
    c.reset(x0, u0);
    std::vector<Vec> us;
    for (Index k = 0; k < K; ++k) {
      c.step(x, r, u);
      us.push_back(u);
      x = A * x + B * u;
    }
    return us;
  };
  for (const auto message : {dmpc::StateMessage::StatePlusPlan, dmpc::StateMessage::Trajectory})
    for (const auto scheme :
         {dmpc::Scheme::Centralized, dmpc::Scheme::Distributed, dmpc::Scheme::PlanningSet}) {
      const std::string what = std::string(dmpc::to_string(scheme)) +
                               (message == dmpc::StateMessage::Trajectory ? " trajectory"
                                                                          : " state+plan");
      auto tS = chain_tuning(S, message);
      const auto tR = chain_tuning(R, message);
      const auto cS = dmpc::make_controller(S, tS, scheme);
      const auto cR = dmpc::make_controller(R, tR, scheme);
      const Index K = 30, Np = tS.horizon.prediction;
      const auto uS = moves(*cS, S, x0S, K, Np), uR = moves(*cR, R, x0R, K, Np);
      double largest = 0;
      for (Index k = 0; k < K; ++k) {
        EXPECT_LT((uS[k] - uR[k]).norm(), 1e-10 * (1 + uR[k].norm())) << what << " k=" << k;
        largest = std::max(largest, uR[k].norm());
      }
      EXPECT_GT(largest, 0.1) << what;  // the controllers do move
      EXPECT_NEAR(dmpc::check_stability(*cS).spectral_radius,
                  dmpc::check_stability(*cR).spectral_radius, 1e-9)
          << what;
    }
}

TEST(StateCouplingClosedLoop, PartsThatHandleInputCouplingOnlyRefuseIt) {
  const auto m = room_chain(3);
  auto t = chain_tuning(m, dmpc::StateMessage::Trajectory);
  t.fallbacks.assign(3, dmpc::InputFallback<double>{});
  EXPECT_THROW(dmpc::make_controller(m, t, dmpc::Scheme::Distributed), dmpc::InvalidArgument);
  t.fallbacks.clear();
  dmpc::DistributedMpc<double> c(m, t, dmpc::Scheme::Distributed);
  EXPECT_THROW(c.closed_loop_sparse(std::vector<Index>{1}), dmpc::InvalidArgument);
  EXPECT_THROW(dmpc::paper_form_closed_loop(m, t), dmpc::InvalidArgument);
}

}  // namespace
