// The sparse, neighbour-only construction (issue: scale to 10,000 subsystems) against an
// independent dense formulation: the whole-B ZOH, the gains from the explicit stacked
// matrices of eq. (14) (S, T, Cbar, Bbar, E, shifts), the closed loop from dense blocks, and
// the moves of a law evaluated from those gains.
#include <dmpc/analysis/simulation.hpp>
#include <dmpc/control/controller.hpp>
#include <dmpc/model/discretize.hpp>
#include <dmpc/prediction/prediction.hpp>
#include <dmpc/solvers/riccati.hpp>
#include <dmpc/transport/exchange.hpp>  // InProcessExchange

#include <unsupported/Eigen/MatrixFunctions>

#include <gtest/gtest.h>

#include <algorithm>
#include <set>

#include "test_systems.hpp"

namespace {

using namespace dmpc_test;
using dmpc::Scheme;
using Tuning = dmpc::Tuning<double>;

double rel(const Mat& a, const Mat& b) { return (a - b).norm() / std::max(1.0, b.norm()); }

/// A random plant in the dense input form: N subsystems of 1-3 states, 1-2 inputs, as many
/// outputs as inputs (at most the states); u_j acts on i with probability p (always on itself).
/// Continuous-time (stable A).
std::vector<dmpc::Subsystem<double>> random_plant(std::mt19937& gen, Index N, double p) {
  std::uniform_int_distribution<int> nx_d(1, 3), nu_d(1, 2);
  std::bernoulli_distribution coupled(p);
  std::vector<Index> nx(N), nu(N), ny(N);
  for (Index i = 0; i < N; ++i) {
    nx[i] = nx_d(gen);
    nu[i] = nu_d(gen);
    ny[i] = std::min<Index>(nx[i], nu[i]);  // ny <= nu: the integrators are stabilisable
  }
  std::vector<dmpc::Subsystem<double>> subs(N);
  for (Index i = 0; i < N; ++i) {
    auto& s = subs[i];
    s.A = random_matrix(gen, nx[i], nx[i], 0.3) - Mat::Identity(nx[i], nx[i]);
    s.C = random_matrix(gen, ny[i], nx[i], 1.0);
    s.B.resize(N);
    for (Index j = 0; j < N; ++j)
      if (j == i || coupled(gen)) s.B[j] = random_matrix(gen, nx[i], nu[j], j == i ? 1.0 : 0.3);
  }
  return subs;
}

/// The same plant in the sparse form, couplings in a shuffled order.
std::vector<dmpc::Subsystem<double>> to_sparse(std::vector<dmpc::Subsystem<double>> subs,
                                               std::mt19937& gen) {
  for (auto& s : subs) {
    for (Index j = 0; j < static_cast<Index>(s.B.size()); ++j)
      if (s.B[j].size()) s.couplings.push_back(dmpc::Coupling<double>{j, s.B[j]});
    std::shuffle(s.couplings.begin(), s.couplings.end(), gen);
    s.B.clear();
  }
  return subs;
}

/// ZOH of subsystem i over all N input blocks at once (the former whole-B construction).
Mat dense_zoh_B(const dmpc::Subsystem<double>& s, const std::vector<Index>& nu, double Ts,
                Mat& Ad) {
  Index total = 0;
  for (Index n : nu) total += n;
  Mat Bc = Mat::Zero(s.A.rows(), total);
  Index at = 0;
  for (size_t j = 0; j < nu.size(); ++j) {
    if (s.B[j].size()) Bc.middleCols(at, nu[j]) = s.B[j];
    at += nu[j];
  }
  const Index n = s.A.rows();
  Mat M = Mat::Zero(n + total, n + total);
  M.topLeftCorner(n, n) = s.A * Ts;
  M.topRightCorner(n, total) = Bc * Ts;
  const Mat E = M.exp();
  Ad = E.topLeftCorner(n, n);
  return E.topRightCorner(n, total);
}

/// The dense oracle of one local law (eqs. 14, 18, 21, 23; conventions section 3), from the
/// explicit block-Toeplitz matrices: gains for the reference, the state and each peer's
/// message by age.
struct DenseLaw {
  Mat k_ref, k_state;
  std::vector<std::vector<Mat>> peer;  // [j][age-1], empty when j does not act on i
};

DenseLaw dense_law(const dmpc::CoupledModel<double>& m, Index i, const Tuning& t, Scheme scheme) {
  const Index N = m.subsystems(), Np = t.horizon.prediction, Nu = t.horizon.control;
  const bool planning = scheme == Scheme::PlanningSet;
  const auto& s = m.subsystem(i);
  const Index nx = s.A.rows(), ny = s.C.rows(), nxa = nx + ny;
  Mat A = Mat::Zero(nxa, nxa), C = Mat::Zero(ny, nxa);  // eq. (7), written out again
  A.topLeftCorner(nx, nx) = s.A;
  A.bottomLeftCorner(ny, nx) = s.C * s.A;
  A.bottomRightCorner(ny, ny).setIdentity();
  C.rightCols(ny).setIdentity();
  auto aug_B = [&](const Mat& Bm) {
    Mat B(nxa, Bm.cols());
    B << Bm, s.C * Bm;
    return B;
  };
  auto G = [&](Index j) -> Mat {
    return planning ? dmpc::planning_set_E<double>(m.inputs(j), Nu, t.beta[j])
                    : Mat(Mat::Identity(Nu * m.inputs(j), Nu * m.inputs(j)));
  };
  const auto& w = t.weights[i];
  const Mat S = dmpc::prediction_S<double>(A, Np), T = dmpc::prediction_T<double>(A, Np);
  const Mat Cbar = dmpc::repeat_diagonal<double>(C, Np),
            Qbar = dmpc::repeat_diagonal<double>(w.Q, Np);
  const bool terminal = t.terminal_cost == dmpc::TerminalCost::Riccati;
  const Mat Bii = aug_B(m.own_input(i));
  Mat Mz = Cbar, Rz = Mat::Identity(Np * ny, Np * ny), Wz = Qbar;
  if (terminal) {
    const Mat P = dmpc::solve_dare<double>(A, Bii, C.transpose() * w.Q * C, w.R);
    const Index nz = Np * ny + nxa;
    Mz = Mat::Zero(nz, Np * nxa);
    Mz.topRows(Np * ny) = Cbar;
    Mz.bottomRightCorner(nxa, nxa).setIdentity();
    Rz = Mat::Zero(nz, Np * ny);
    Rz.topRows(Np * ny).setIdentity();
    Rz.block(Np * ny + nx, (Np - 1) * ny, ny, ny).setIdentity();
    Wz = Mat::Zero(nz, nz);
    Wz.topLeftCorner(Np * ny, Np * ny) = Qbar;
    Wz.bottomRightCorner(nxa, nxa) = P;
  }
  const Mat Gi = G(i);
  const Mat phi = Mz * T * dmpc::move_to_state_input<double>(Bii, Np, Nu) * Gi;
  const Mat penalty = (planning && t.move_penalty == dmpc::MovePenalty::PaperPrinted)
                          ? w.R
                          : Mat(Gi.transpose() * dmpc::repeat_diagonal<double>(w.R, Nu) * Gi);
  const Mat H = phi.transpose() * Wz * phi + penalty;
  const Mat K = H.llt().solve(phi.transpose() * Wz);
  DenseLaw law;
  law.k_ref = K * Rz;
  law.k_state = K * Mz * S;
  law.peer.resize(N);
  const Index shift = (planning && t.interaction == dmpc::InteractionPrediction::PaperLiteral) ? 0
                                                                                               : 1;
  for (Index j = 0; j < N; ++j) {
    if (j == i || !m.input_block(i, j)) continue;
    const Mat TB = T * dmpc::move_to_state_input<double>(aug_B(*m.input_block(i, j)), Np, Nu);
    for (Index age = 1; age <= Nu; ++age)
      law.peer[j].push_back(K * Mz * TB *
                            dmpc::plan_shift<double>(m.inputs(j), Nu, age - 1 + shift) * G(j));
  }
  return law;
}

Tuning random_tuning(const dmpc::CoupledModel<double>& m, std::mt19937& gen, bool terminal) {
  auto t = Tuning::uniform(m,
                           {.horizon = dmpc::Horizon::make(8, 3), .move_weight = 0.1, .beta = 0.8});
  std::uniform_real_distribution<double> beta(0.3, 1.1);
  for (auto& b : t.beta) b = beta(gen);
  if (terminal) t.terminal_cost = dmpc::TerminalCost::Riccati;
  return t;
}

TEST(Scale, SparseFormEqualsDenseFormAndGraphIsRight) {
  std::mt19937 gen(5);
  for (int trial = 0; trial < 20; ++trial) {
    const Index N = 2 + trial % 19;
    const auto dense_in = random_plant(gen, N, 0.25);
    const auto dense = dmpc::make_model(dense_in, 1.0);
    const auto sparse = dmpc::make_model(to_sparse(dense_in, gen), 1.0);
    Index edges = 0;
    for (Index i = 0; i < N; ++i) {
      std::vector<Index> expected_in;
      for (Index j = 0; j < N; ++j)
        if (j != i && dense_in[i].B[j].size()) expected_in.push_back(j);
      edges += static_cast<Index>(expected_in.size());
      EXPECT_EQ(dense.graph().in(i), expected_in);
      EXPECT_EQ(sparse.graph().in(i), expected_in);
      for (Index j = 0; j < N; ++j) {
        EXPECT_EQ(dense.input_matrix(i, j), sparse.input_matrix(i, j));
        const bool out = std::find(dense.graph().out(j).begin(), dense.graph().out(j).end(), i) !=
                         dense.graph().out(j).end();
        EXPECT_EQ(out, j != i && dense_in[i].B[j].size() > 0);
      }
    }
    EXPECT_EQ(dense.couplings(), edges);
    EXPECT_EQ(Mat(dense.sparse_B()), sparse.stacked_B());
  }
}

TEST(Scale, PerSubsystemZohEqualsTheWholeInputZoh) {
  std::mt19937 gen(7);
  for (int trial = 0; trial < 10; ++trial) {
    const Index N = 3 + trial;
    const auto in = random_plant(gen, N, 0.3);
    const auto cont = dmpc::make_model(in);
    const auto disc = dmpc::discretize_zoh(cont, 0.7);
    std::vector<Index> nu(N);
    for (Index j = 0; j < N; ++j) nu[j] = cont.inputs(j);
    for (Index i = 0; i < N; ++i) {
      Mat Ad;
      const Mat Bd = dense_zoh_B(in[i], nu, 0.7, Ad);
      EXPECT_LT(rel(disc.subsystem(i).A, Ad), 1e-12);
      Index at = 0;
      for (Index j = 0; j < N; ++j) {
        EXPECT_LT(rel(disc.input_matrix(i, j), Bd.middleCols(at, nu[j])), 1e-12) << i << "," << j;
        at += nu[j];
      }
    }
  }
}

TEST(Scale, GainsEqualTheDenseConstruction) {
  std::mt19937 gen(9);
  for (int trial = 0; trial < 12; ++trial) {
    const Index N = 2 + 2 * trial % 19;
    const auto m = dmpc::discretize_zoh(dmpc::make_model(random_plant(gen, N, 0.3)), 0.5);
    for (Scheme scheme : {Scheme::Distributed, Scheme::PlanningSet}) {
      auto t = random_tuning(m, gen, trial % 3 == 2);
      if (trial % 4 == 1) t.interaction = dmpc::InteractionPrediction::PaperLiteral;
      if (trial % 5 == 3) t.move_penalty = dmpc::MovePenalty::PaperPrinted;
      for (Index i = 0; i < N; ++i) {
        DenseLaw law;
        try {
          law = dense_law(m, i, t, scheme);
        } catch (const dmpc::NumericalError&) {  // a random pair the Riccati equation rejects
          EXPECT_THROW(dmpc::LocalController<double>::make(m, i, t, scheme), dmpc::NumericalError);
          continue;
        }
        const auto ctl = dmpc::LocalController<double>::make(m, i, t, scheme);
        EXPECT_LT(rel(ctl.reference_gain(), law.k_ref), 1e-12);
        EXPECT_LT(rel(ctl.state_gain(), law.k_state), 1e-12);
        for (Index j = 0; j < N; ++j) {
          ASSERT_EQ(ctl.listens_to(j), !law.peer[j].empty());
          for (Index age = 1; age <= t.horizon.control; ++age)
            if (ctl.listens_to(j)) {
              EXPECT_LT(rel(ctl.peer_gain(j, age), law.peer[j][age - 1]), 1e-12);
            }
        }
        // Neighbour-only: the inbox has a slot per neighbour, nothing for the others.
        EXPECT_EQ(ctl.make_inbox().size(), m.graph().in(i).size());
        EXPECT_EQ(ctl.message_size() > 0, !m.graph().out(i).empty());
      }
    }
  }
}

// The moves of the in-process plant equal those of a law evaluated from the dense gains
// (messages of k-1, zero before the first), and those of the same controllers over an
// explicit InProcessExchange (collect/publish path).
TEST(Scale, MovesEqualTheDenseLawAndTheExchangePath) {
  std::mt19937 gen(13);
  for (int trial = 0; trial < 6; ++trial) {
    const Index N = 4 + 3 * trial;
    const auto m = dmpc::discretize_zoh(dmpc::make_model(random_plant(gen, N, 0.25)), 0.5);
    for (Scheme scheme : {Scheme::Distributed, Scheme::PlanningSet}) {
      const auto t = random_tuning(m, gen, false);
      dmpc::DistributedMpc<double> direct(m, t, scheme);
      std::vector<Index> sizes;
      for (Index i = 0; i < N; ++i) sizes.push_back(direct.local(i).message_size());
      auto ex = std::make_shared<dmpc::InProcessExchange<double>>(sizes);
      dmpc::DistributedMpc<double> via(m, t, scheme, {.exchange = ex});
      std::vector<DenseLaw> laws;
      for (Index i = 0; i < N; ++i) laws.push_back(dense_law(m, i, t, scheme));
      const Index nx = m.total_states(), nu = m.total_inputs(), Np = t.horizon.prediction;
      const Vec x0 = random_vector(gen, nx);
      direct.reset(x0, Vec::Zero(nu));
      via.reset(x0, Vec::Zero(nu));
      const auto A = m.stacked_A(), B = m.stacked_B();
      Vec x = x0, xprev = x0, u1(nu), u2(nu), u_oracle = Vec::Zero(nu);
      std::vector<Vec> msg_prev(N), msg(N);
      for (int k = 0; k < 25; ++k) {
        const Mat ref = random_matrix(gen, m.total_outputs(), Np, 1.0);
        direct.step(x, ref, u1);
        via.step(x, ref, u2);
        for (Index i = 0; i < N; ++i) {
          const auto& s = m.subsystem(i);
          const Index o = m.state_offset(i), n = m.states(i);
          Vec xa(n + s.C.rows());
          xa << x.segment(o, n) - xprev.segment(o, n), s.C * x.segment(o, n);
          const Mat ri = ref.middleRows(m.output_offset(i), m.outputs(i));
          Vec theta = laws[i].k_ref * Eigen::Map<const Vec>(ri.data(), ri.size()) -
                      laws[i].k_state * xa;
          for (Index j = 0; j < N; ++j)
            if (!laws[i].peer[j].empty() && k > 0) theta -= laws[i].peer[j][0] * msg_prev[j];
          msg[i] = theta;
          u_oracle.segment(m.input_offset(i), m.inputs(i)) += theta.head(m.inputs(i));
        }
        msg_prev = msg;
        EXPECT_LT((u1 - u_oracle).norm(), 1e-10 * (1 + u_oracle.norm())) << "k=" << k;
        EXPECT_LT((u1 - u2).norm(), 1e-12 * (1 + u1.norm())) << "k=" << k;
        xprev = x;
        x = A * x + B * u1;
      }
    }
  }
}

// The sparse closed loop equals the dense blocks [[A + B F Theta, B F Psi], [Theta, Psi]]
// assembled from the dense gains (every controller listened to, so the layouts agree).
TEST(Scale, SparseClosedLoopEqualsDenseAssembly) {
  std::mt19937 gen(17);
  for (int trial = 0; trial < 6; ++trial) {
    const Index N = 3 + 3 * trial;
    auto in = random_plant(gen, N, 0.2);
    for (Index i = 0; i < N; ++i)  // a ring: everyone has a listener
      if (!in[(i + 1) % N].B[i].size())
        in[(i + 1) % N].B[i] = random_matrix(gen, in[(i + 1) % N].A.rows(), in[i].B[i].cols());
    const auto m = dmpc::discretize_zoh(dmpc::make_model(in), 0.5);
    for (Scheme scheme : {Scheme::Distributed, Scheme::PlanningSet}) {
      const auto t = random_tuning(m, gen, false);
      dmpc::DistributedMpc<double> ctl(m, t, scheme);
      std::vector<DenseLaw> laws;
      std::vector<Index> mo{0};
      for (Index i = 0; i < N; ++i) {
        laws.push_back(dense_law(m, i, t, scheme));
        mo.push_back(mo.back() + laws.back().k_state.rows());
      }
      const auto aug = dmpc::augment(m);
      const Index nx = aug.total_states(), nm = mo.back(), nu = m.total_inputs();
      Mat Theta = Mat::Zero(nm, nx), Psi = Mat::Zero(nm, nm), F = Mat::Zero(nu, nm);
      for (Index i = 0; i < N; ++i) {
        Theta.block(mo[i], aug.state_offset(i), mo[i + 1] - mo[i],
                    aug.states(i)) = -laws[i].k_state;
        F.block(m.input_offset(i), mo[i], m.inputs(i), m.inputs(i)).setIdentity();
        for (Index j = 0; j < N; ++j)
          if (!laws[i].peer[j].empty())
            Psi.block(mo[i], mo[j], mo[i + 1] - mo[i], mo[j + 1] - mo[j]) = -laws[i].peer[j][0];
      }
      Mat M(nx + nm, nx + nm);
      const Mat BF = aug.dense_B() * F;
      M << aug.dense_A() + BF * Theta, BF * Psi, Theta, Psi;
      EXPECT_LT(rel(Mat(ctl.closed_loop_sparse()), M), 1e-12);
      EXPECT_LT(rel(ctl.closed_loop_matrix(), M), 1e-12);
    }
  }
}

TEST(Scale, LocalControllersHoldOnlyTheirNeighbours) {
  // A chain: input i acts on i-1, i, i+1. The controller in the middle is the same object
  // whatever N is: same sizes, same gains.
  auto chain = [](Index N) {
    std::vector<dmpc::Subsystem<double>> subs(N);
    for (Index i = 0; i < N; ++i) {
      subs[i].A = (Mat(2, 2) << 0.9, 0.1, 0.0, 0.8).finished();
      subs[i].C = (Mat(1, 2) << 1.0, 0.0).finished();
      subs[i].couplings.push_back({i, (Mat(2, 1) << 0.5, 0.2).finished()});
      if (i > 0) subs[i].couplings.push_back({i - 1, (Mat(2, 1) << 0.1, 0.0).finished()});
      if (i + 1 < N) subs[i].couplings.push_back({i + 1, (Mat(2, 1) << 0.0, 0.1).finished()});
    }
    return dmpc::make_model(std::move(subs), 1.0);
  };
  const auto small = chain(7), large = chain(3000);
  const auto t_small = Tuning::uniform(
      small, {.horizon = dmpc::Horizon::make(12, 3), .move_weight = 0.1, .beta = 0.9});
  const auto t_large = Tuning::uniform(
      large, {.horizon = dmpc::Horizon::make(12, 3), .move_weight = 0.1, .beta = 0.9});
  for (Scheme scheme : {Scheme::Distributed, Scheme::PlanningSet}) {
    const auto a = dmpc::LocalController<double>::make(small, 3, t_small, scheme);
    const auto b = dmpc::LocalController<double>::make(large, 3, t_large, scheme);
    EXPECT_EQ(b.neighbours(), (std::vector<Index>{2, 4}));
    EXPECT_EQ(b.listeners(), (std::vector<Index>{2, 4}));
    EXPECT_EQ(b.make_inbox().size(), 2u);
    EXPECT_EQ(a.state_gain(), b.state_gain());
    EXPECT_EQ(a.peer_gain(2, 1), b.peer_gain(2, 1));
    EXPECT_TRUE(b.peer_gain(100, 1).size() == 0);
  }
  EXPECT_EQ(large.couplings(), 2 * (3000 - 1));
  // Built in parallel or not: the same controllers.
  dmpc::DistributedMpc<double> serial(large, t_large, Scheme::PlanningSet, {.build_threads = 1});
  dmpc::DistributedMpc<double> parallel(large, t_large, Scheme::PlanningSet, {.build_threads = 2});
  for (Index i : {Index(0), Index(1500), Index(2999)})
    EXPECT_EQ(serial.local(i).state_gain(), parallel.local(i).state_gain());
}

TEST(Scale, BadCouplingsNameTheirField) {
  auto base = [] {
    std::vector<dmpc::Subsystem<double>> subs(2);
    for (Index i = 0; i < 2; ++i) {
      subs[i].A = Mat::Identity(2, 2) * 0.5;
      subs[i].C = Mat::Ones(1, 2);
      subs[i].couplings.push_back({i, Mat::Ones(2, 1)});
      subs[i].couplings.push_back({1 - i, Mat::Ones(2, 1)});
    }
    return subs;
  };
  auto expect_field = [&](auto mutate, const std::string& field) {
    auto subs = base();
    mutate(subs);
    try {
      dmpc::make_model(std::move(subs));
      ADD_FAILURE() << "no exception for " << field;
    } catch (const dmpc::InvalidArgument& e) {
      EXPECT_EQ(e.field(), field) << e.what();
    }
  };
  expect_field([](auto& s) { s[0].couplings[1].from = 2; }, "subsystems[0].couplings[1].from");
  expect_field([](auto& s) { s[0].couplings[1].from = -1; }, "subsystems[0].couplings[1].from");
  expect_field(
      [](auto& s) {
        s[1].couplings.push_back({0, Mat::Ones(2, 1)});
      },
      "subsystems[1].couplings[2].from");
  expect_field([](auto& s) { s[1].couplings[1].B = Mat::Ones(3, 1); },
               "subsystems[1].couplings[1].B");
  expect_field([](auto& s) { s[1].couplings[1].B(0, 0) = NAN; }, "subsystems[1].couplings[1].B");
  expect_field([](auto& s) { s[0].couplings.erase(s[0].couplings.begin()); },
               "subsystems[0].couplings");
  expect_field([](auto& s) { s[0].couplings.clear(); }, "subsystems[0].couplings");
  expect_field([](auto& s) { s[0].B = {Mat::Ones(2, 1), Mat::Ones(2, 1)}; }, "subsystems[0]");
  expect_field([](auto& s) { s[0].couplings[0].B = Mat(2, 0); }, "subsystems[0].couplings[0].B");
}

TEST(Scale, BadMeasurementLeavesThePlantAsItWas) {
  const auto m = three_subsystems();
  const auto t =
      Tuning::uniform(m, {.horizon = dmpc::Horizon::make(10, 3), .move_weight = 0.1, .beta = 0.8});
  for (Scheme scheme : {Scheme::Centralized, Scheme::Distributed, Scheme::PlanningSet}) {
    auto a = dmpc::make_controller(m, t, scheme), b = dmpc::make_controller(m, t, scheme);
    std::mt19937 gen(3);
    const Vec x0 = random_vector(gen, m.total_states());
    a->reset(x0, Vec::Zero(m.total_inputs()));
    b->reset(x0, Vec::Zero(m.total_inputs()));
    Vec ua(m.total_inputs()), ub(m.total_inputs());
    const Mat ref = Mat::Constant(m.total_outputs(), 10, 0.3);
    for (int k = 0; k < 3; ++k) {
      const Vec x = random_vector(gen, m.total_states());
      a->step(x, ref, ua);
      b->step(x, ref, ub);
    }
    Vec bad = random_vector(gen, m.total_states());
    bad(5) = NAN;  // subsystem 1's states are 3..4, subsystem 2's 5..8
    Mat bad_ref = ref;
    bad_ref(1, 4) = INFINITY;  // an output of subsystem 1
    const std::string xf = scheme == Scheme::Centralized ? "x" : "x[2]";
    const std::string rf = scheme == Scheme::Centralized ? "reference" : "reference[1]";
    try {
      a->step(bad, ref, ua);
      ADD_FAILURE() << "NaN measurement accepted";
    } catch (const dmpc::InvalidArgument& e) {
      EXPECT_EQ(e.field(), xf) << e.what();
    }
    try {
      a->step(Vec::Zero(m.total_states()), bad_ref, ua);
      ADD_FAILURE() << "infinite reference accepted";
    } catch (const dmpc::InvalidArgument& e) {
      EXPECT_EQ(e.field(), rf) << e.what();
    }
    for (int k = 0; k < 4; ++k) {  // a and b stay in lockstep: the bad steps changed nothing
      const Vec x = random_vector(gen, m.total_states());
      a->step(x, ref, ua);
      b->step(x, ref, ub);
      EXPECT_EQ(ua, ub) << dmpc::to_string(scheme) << " k=" << k;
    }
  }
}

}  // namespace
