// The sparse stability certificate (Krylov solver on closed_loop_sparse()) against the dense
// oracle (all eigenvalues of the dense closed loop) on controllers: chains up to N = 200, the
// four-tank plant under both pairings, and a plant whose dominant closed-loop eigenvalues are
// a complex pair. Then the predicted rate is confirmed by simulation on a large chain. And the
// layout of z (ClosedLoopLayout): z rebuilt from a simulation log by the layout's ranges alone
// follows z(k+1) = M z(k) for every scheme.
#include <dmpc/analysis/simulation.hpp>
#include <dmpc/analysis/stability.hpp>
#include <dmpc/model/discretize.hpp>
#include <dmpc/plants/four_tank/plant.hpp>

#include <gtest/gtest.h>

#include <random>
#include <set>
#include <string>
#include <vector>

#include "support/sanitized.hpp"
#include "test_systems.hpp"

namespace {

using dmpc_test::kSanitized;  // smaller cases under the sanitizers

using dmpc::Index;
using dmpc::Scheme;
using Mat = dmpc::Matrix<double>;
using Vec = dmpc::Vector<double>;

dmpc::CoupledModel<double> chain(Index N) {
  std::vector<dmpc::Subsystem<double>> subs(static_cast<size_t>(N));
  for (Index i = 0; i < N; ++i) {
    auto& s = subs[static_cast<size_t>(i)];
    s.A = (Mat(2, 2) << -1.0 / 60, 0.0, 1.0 / 60, -1.0 / 90).finished();
    s.C = (Mat(1, 2) << 0.0, 1.0).finished();
    s.couplings.push_back({i, (Mat(2, 1) << 1.0 / 30, 0.0).finished()});
    if (i > 0) s.couplings.push_back({i - 1, (Mat(2, 1) << 0.15 / 30, 0.0).finished()});
    if (i + 1 < N) s.couplings.push_back({i + 1, (Mat(2, 1) << 0.15 / 30, 0.0).finished()});
  }
  return dmpc::discretize_zoh(dmpc::make_model(std::move(subs)), 5.0);
}

dmpc::SpectralOptions method(dmpc::EigenMethod m) {
  dmpc::SpectralOptions o;
  o.method = m;
  return o;
}

void expect_sparse_equals_dense(const dmpc::Controller<double>& ctl, const std::string& what) {
  const auto dense = dmpc::check_stability(ctl, method(dmpc::EigenMethod::Dense));
  auto sparse_options = method(dmpc::EigenMethod::Sparse);
  // The Krylov solver needs n >= nev + 3: the four-tank's closed loops have 6 to 14 states.
  sparse_options.eigenvalues = std::min<Index>(6, dense.dimension - 3);
  const auto sparse = dmpc::check_stability(ctl, sparse_options);
  ASSERT_EQ(dense.method, dmpc::EigenMethod::Dense);
  ASSERT_EQ(sparse.method, dmpc::EigenMethod::Sparse) << what << ": " << sparse.note;
  EXPECT_TRUE(sparse.converged) << what << ": " << sparse.note;
  EXPECT_NEAR(sparse.spectral_radius, dense.spectral_radius, 1e-9 * dense.spectral_radius) << what;
  EXPECT_EQ(sparse.stable, dense.stable) << what;
}

TEST(Certificate, SparseEqualsDenseOnChains) {
  const std::vector<Index> sizes = kSanitized ? std::vector<Index>{10, 30}
                                              : std::vector<Index>{20, 80, 200};
  for (Index N : sizes) {
    const auto m = chain(N);
    const auto t = dmpc::Tuning<double>::uniform(
        m, {.horizon = dmpc::Horizon::make(30, 4), .move_weight = 0.1, .beta = 0.9});
    for (Scheme s : {Scheme::Distributed, Scheme::PlanningSet}) {
      auto ctl = dmpc::make_controller(m, t, s);
      expect_sparse_equals_dense(*ctl, "chain " + std::to_string(N) + " " + dmpc::to_string(s));
    }
    if (N <= 80) {  // CMPC: a dense gain, but the same certificate either way
      auto ctl = dmpc::make_controller(m, t, Scheme::Centralized);
      expect_sparse_equals_dense(*ctl, "chain cmpc " + std::to_string(N));
    }
  }
}

TEST(Certificate, SparseEqualsDenseOnTheFourTank) {
  namespace pl = dmpc::plants::four_tank;
  const pl::FourTankParameters p;
  for (auto pairing : {pl::Pairing::QaToSubsystem1, pl::Pairing::QbToSubsystem1}) {
    const auto m = pl::subsystem_model_zoh(p, pairing, 5.0);
    // The paper's tuning (Q = 1, R = 0.01, Np = 15, Nu = 4) and a longer horizon.
    for (Index Np : {Index(15), Index(120)}) {
      const auto t = dmpc::Tuning<double>::uniform(
          m, {.horizon = dmpc::Horizon::make(Np, 4), .move_weight = 0.01, .beta = 1.0});
      for (Scheme s : {Scheme::Centralized, Scheme::Distributed, Scheme::PlanningSet}) {
        auto ctl = dmpc::make_controller(m, t, s);
        expect_sparse_equals_dense(*ctl, std::string(pl::to_string(pairing)) + " Np " +
                                             std::to_string(Np) + " " + dmpc::to_string(s));
      }
    }
  }
}

TEST(Certificate, ComplexPairOfLargestModulus) {
  // Lightly damped oscillators (eigenvalues 0.995 e^{+-0.2i}) under weak control: the
  // dominant closed-loop eigenvalues are a complex pair.
  const Index N = 40;
  std::vector<dmpc::Subsystem<double>> subs(static_cast<size_t>(N));
  for (Index i = 0; i < N; ++i) {
    auto& s = subs[static_cast<size_t>(i)];
    const double r = 0.995, w = 0.2 + 0.002 * static_cast<double>(i % 3);
    s.A = (Mat(2, 2) << r * std::cos(w), -r * std::sin(w), r * std::sin(w), r * std::cos(w))
              .finished();
    s.C = (Mat(1, 2) << 1.0, 0.0).finished();
    s.couplings.push_back({i, (Mat(2, 1) << 0.0, 0.05).finished()});
    if (i > 0) s.couplings.push_back({i - 1, (Mat(2, 1) << 0.01, 0.0).finished()});
    if (i + 1 < N) s.couplings.push_back({i + 1, (Mat(2, 1) << 0.0, 0.01).finished()});
  }
  const auto m = dmpc::make_model(std::move(subs), 1.0);
  const auto t = dmpc::Tuning<double>::uniform(
      m, {.horizon = dmpc::Horizon::make(20, 3), .move_weight = 50.0, .beta = 0.9});
  for (Scheme s : {Scheme::Distributed, Scheme::PlanningSet}) {
    auto ctl = dmpc::make_controller(m, t, s);
    const auto dense = dmpc::check_stability(*ctl, method(dmpc::EigenMethod::Dense));
    ASSERT_GT(std::abs(dense.eigenvalues(0).imag()), 1e-3)
        << "the dominant eigenvalue is not complex";
    expect_sparse_equals_dense(*ctl, std::string("oscillators ") + dmpc::to_string(s));
  }
}

// CP-DMPC on chain(N) with Np 30, Nu 4, R 0.1, beta 0.9: the large cases below.
std::unique_ptr<dmpc::Controller<double>> chain_controller(Index N) {
  const auto m = chain(N);
  const auto t = dmpc::Tuning<double>::uniform(
      m, {.horizon = dmpc::Horizon::make(30, 4), .move_weight = 0.1, .beta = 0.9});
  return dmpc::make_controller(m, t, Scheme::PlanningSet);
}

TEST(Certificate, LargeChainRateConfirmedBySimulation) {
  // N = 1000: the sparse path against the decay of a simulated closed loop.
  const Index N = kSanitized ? 100 : 1000;
  auto ctl = chain_controller(N);
  const auto& m = ctl->model();
  // Auto picks the sparse path at N = 1000 (4000 states); the sanitized run's 100 ask for it.
  const auto report = dmpc::check_stability(*ctl, kSanitized ? method(dmpc::EigenMethod::Sparse)
                                                             : dmpc::SpectralOptions{});
  ASSERT_EQ(report.method, dmpc::EigenMethod::Sparse);
  ASSERT_TRUE(report.converged) << report.note;
  EXPECT_TRUE(report.stable);
  // The same radius as a shorter chain's dense certificate (the chain's loop barely
  // depends on N) within the spread of its band of eigenvalues.
  const auto small = chain(kSanitized ? 30 : 200);
  auto small_ctl = dmpc::make_controller(
      small,
      dmpc::Tuning<double>::uniform(
          small, {.horizon = dmpc::Horizon::make(30, 4), .move_weight = 0.1, .beta = 0.9}),
      Scheme::PlanningSet);
  const auto dense = dmpc::check_stability(*small_ctl, method(dmpc::EigenMethod::Dense));
  EXPECT_NEAR(report.spectral_radius, dense.spectral_radius, 1e-3);
  std::mt19937 gen(3);
  std::normal_distribution<double> nd;
  Vec x0(m.total_states());
  for (Index k = 0; k < x0.size(); ++k) x0(k) = nd(gen);
  const Index K = 400;
  const auto log =
      dmpc::simulate<double>(m, *ctl, x0, Vec::Zero(m.total_inputs()), K,
                             dmpc::constant_reference<double>(Vec::Zero(m.total_outputs())), false);
  const double rate = std::pow(log.y.col(K).norm() / log.y.col(200).norm(), 1.0 / 200.0);
  EXPECT_NEAR(rate, report.spectral_radius, 0.01) << "simulated decay rate";
}

// ---------------------------------------------------------------------------- the layout of z

// The layout's own consistency: the segments cover [0, size) in order without gaps, the four
// parts follow each other, every name is unique and name(k) = names()[k].
void expect_consistent(const dmpc::ClosedLoopLayout& L, Index rows, const std::string& what) {
  EXPECT_EQ(L.size(), rows) << what;
  Index next = 0;
  for (const auto& seg : L.segments()) {
    EXPECT_EQ(seg.range.start, next) << what;
    EXPECT_GT(seg.range.size, 0) << what;
    next = seg.range.end();
  }
  EXPECT_EQ(next, rows) << what;
  EXPECT_EQ(L.states().start, 0) << what;
  EXPECT_EQ(L.messages().start, L.states().end()) << what;
  EXPECT_EQ(L.errors().start, L.messages().end()) << what;
  EXPECT_EQ(L.previous_errors().start, L.errors().end()) << what;
  EXPECT_EQ(L.previous_errors().end(), rows) << what;
  const auto names = L.names();
  ASSERT_EQ(static_cast<Index>(names.size()), rows) << what;
  EXPECT_EQ(std::set<std::string>(names.begin(), names.end()).size(), names.size())
      << what << ": names not unique";
  for (Index k = 0; k < rows; ++k) EXPECT_EQ(L.name(k), names[static_cast<size_t>(k)]) << what;
}

// z(k) built from the simulation log by the layout's ranges: dx_i = x_i(k) - x_i(k-1),
// y_i(k), and sender j's payload of log.messages[k-1]. Every entry is written exactly once.
Vec z_from_log(const dmpc::ClosedLoopLayout& L, const dmpc::CoupledModel<double>& m,
               const dmpc::SimulationLog<double>& log, Index k) {
  Vec z = Vec::Constant(L.size(), std::nan(""));
  std::vector<int> written(static_cast<size_t>(L.size()), 0);
  auto put = [&](dmpc::IndexRange r, const Vec& v) {
    EXPECT_EQ(r.size, v.size());
    if (r.size != v.size()) return;
    z.segment(r.start, r.size) = v;
    for (Index q = r.start; q < r.end(); ++q) ++written[static_cast<size_t>(q)];
  };
  for (Index i = 0; i < m.subsystems(); ++i) {
    const Index o = m.state_offset(i), n = m.states(i);
    put(L.dx(i), log.x.col(k).segment(o, n) - log.x.col(k - 1).segment(o, n));
    put(L.y(i), log.y.col(k).segment(m.output_offset(i), m.outputs(i)));
  }
  for (const auto& msg : log.messages[static_cast<size_t>(k - 1)]) {
    const auto r = L.message(msg.sender);
    if (r.size > 0 || msg.payload.size() > 0) put(r, msg.payload);
  }
  for (Index q = 0; q < L.size(); ++q)
    EXPECT_EQ(written[static_cast<size_t>(q)], 1) << "z entry " << q << " (" << L.name(q) << ")";
  return z;
}

TEST(CertificateLayout, RebuildsZFromTheSimulationForEveryScheme) {
  const auto m = dmpc_test::three_subsystems();  // 3, 2, 4 states; 1, 2, 1 inputs and outputs
  const Index Nu = 3;
  const auto t = dmpc::Tuning<double>::uniform(
      m, {.horizon = dmpc::Horizon::make(12, Nu), .move_weight = 0.1, .beta = 0.7});
  for (Scheme s : {Scheme::Centralized, Scheme::Distributed, Scheme::PlanningSet}) {
    const std::string what = dmpc::to_string(s);
    auto ctl = dmpc::make_controller(m, t, s);
    const Mat M = ctl->closed_loop_matrix();
    const dmpc::ClosedLoopLayout L = ctl->closed_loop_layout();
    EXPECT_EQ(L.scheme(), s);
    EXPECT_EQ(L.subsystems(), 3);
    EXPECT_EQ(L.estimators(), 0);
    expect_consistent(L, M.rows(), what);
    // The sizes, from the model alone.
    EXPECT_EQ(L.states().size, 9 + 4) << what;
    for (Index i = 0; i < 3; ++i) {
      EXPECT_EQ(L.dx(i).size, m.states(i)) << what;
      EXPECT_EQ(L.y(i).size, m.outputs(i)) << what;
    }
    if (s == Scheme::Centralized) {  // merged [dx_0 ; dx_1 ; dx_2 ; y_0 ; y_1 ; y_2]
      for (Index i = 0; i < 3; ++i) {
        EXPECT_EQ(L.dx(i).start, m.state_offset(i));
        EXPECT_EQ(L.y(i).start, 9 + m.output_offset(i));
        EXPECT_TRUE(L.message(i).empty());
        EXPECT_TRUE(L.listeners(i).empty());
      }
      EXPECT_EQ(L.name(0), "dx[0][0]");
      EXPECT_EQ(L.name(9 + 2), "y[1][1]");
    } else {  // [dx_0 ; y_0 ; dx_1 ; y_1 ; dx_2 ; y_2 ; m_0 ; m_1 ; m_2]
      Index o = 0;
      for (Index i = 0; i < 3; ++i) {
        EXPECT_EQ(L.dx(i).start, o) << what;
        EXPECT_EQ(L.y(i).start, o + m.states(i)) << what;
        o += m.states(i) + m.outputs(i);
      }
      // u_2 does not act on 0 and u_0 not on 2: 0 is heard by 1, 1 by 0 and 2, 2 by 1.
      const std::vector<std::vector<Index>> listeners = {{1}, {0, 2}, {1}};
      for (Index j = 0; j < 3; ++j) {
        const Index per = s == Scheme::Distributed ? Nu * m.inputs(j) : m.inputs(j);
        EXPECT_EQ(L.message(j).start, o) << what << " msg " << j;
        EXPECT_EQ(L.message(j).size, per) << what << " msg " << j;
        EXPECT_EQ(L.listeners(j), listeners[static_cast<size_t>(j)]) << what;
        o += per;
      }
      EXPECT_EQ(L.messages().size, ctl->numbers_sent_per_sample()) << what;
      EXPECT_EQ(L.name(3), "y[0][0]");
      EXPECT_EQ(L.name(L.message(1).start + 1), "msg[1][1]");
      const auto e = L.locate(L.dx(2).start + 3);
      EXPECT_EQ(e.block, dmpc::ZBlock::Move);
      EXPECT_EQ(e.owner, 2);
      EXPECT_EQ(e.component, 3);
    }
    if (s == Scheme::PlanningSet) {  // as docs/api.md shows it
      EXPECT_EQ(L.describe(),
                "cpdmpc: z has 17 entries\n[0, 3) dx[0]\n[3, 4) y[0]\n[4, 6) dx[1]\n[6, 8) y[1]\n"
                "[8, 12) dx[2]\n[12, 13) y[2]\n[13, 14) msg[0] -> 1\n[14, 16) msg[1] -> 0 2\n"
                "[16, 17) msg[2] -> 1\n");
    }
    // z rebuilt by the layout from a simulation follows z(k+1) = M z(k).
    std::mt19937 gen(5);
    const auto log = dmpc::simulate<double>(
        m, *ctl, dmpc_test::random_vector(gen, m.total_states()), Vec::Zero(m.total_inputs()), 40,
        dmpc::constant_reference<double>(Vec::Zero(m.total_outputs())), true);
    for (Index k = 1; k < 30; ++k) {
      const Vec z = z_from_log(L, m, log, k), z1 = z_from_log(L, m, log, k + 1);
      ASSERT_GT(z1.norm(), 0.0);
      EXPECT_LE((M * z - z1).norm(), 1e-9 * z1.norm()) << what << " k=" << k;
    }
    // The certificate carries the same layout.
    const auto report = dmpc::check_stability(*ctl);
    EXPECT_EQ(report.layout.size(), report.dimension);
    EXPECT_EQ(report.layout.names(), L.names());
    EXPECT_NE(report.layout.describe().find(what + ": z has " + std::to_string(L.size())),
              std::string::npos);
  }
}

TEST(CertificateLayout, LoopWithEstimatorsNamesItsFourBlocks) {
  const auto m = dmpc_test::three_subsystems();
  const auto t = dmpc::Tuning<double>::uniform(
      m, {.horizon = dmpc::Horizon::make(12, 3), .move_weight = 0.1, .beta = 0.7});
  auto settings = [](Index nx, Index ny) {  // an output disturbance: n_d = n_y
    dmpc::EstimatorSettings<double> e;
    e.disturbance.kind = dmpc::DisturbanceKind::Output;
    e.W = 1e-2 * Mat::Identity(nx + ny, nx + ny);
    e.V = 1e-2 * Mat::Identity(ny, ny);
    return e;
  };
  for (bool centralized : {false, true}) {
    std::vector<dmpc::LocalEstimator<double>> est;
    if (centralized)
      est.push_back(dmpc::LocalEstimator<double>::centralized(m, settings(m.total_states(),
                                                                          m.total_outputs())));
    else
      for (Index i = 0; i < 3; ++i)
        est.push_back(
            dmpc::LocalEstimator<double>::make(m, i, settings(m.states(i), m.outputs(i))));
    for (Scheme s : {Scheme::Centralized, Scheme::Distributed, Scheme::PlanningSet}) {
      const std::string what = std::string(dmpc::to_string(s)) + (centralized ? " central" : "");
      auto ctl = dmpc::make_controller(m, t, s);
      const auto M = dmpc::closed_loop_with_estimators(*ctl, est);
      const auto L = dmpc::closed_loop_with_estimators_layout(*ctl, est);
      const auto C = ctl->closed_loop_layout();
      expect_consistent(L, M.rows(), what);
      EXPECT_EQ(L.estimators(), static_cast<Index>(est.size()));
      // [x_a ; m(k-1)] is the controller's loop; e(k) = [x - x^ ; -d^] per estimator; e_x(k-1)
      // the plant's states.
      EXPECT_EQ(L.states(), C.states()) << what;
      EXPECT_EQ(L.messages(), C.messages()) << what;
      for (Index i = 0; i < 3; ++i) {
        EXPECT_EQ(L.dx(i), C.dx(i)) << what;
        EXPECT_EQ(L.y(i), C.y(i)) << what;
        EXPECT_EQ(L.message(i), C.message(i)) << what;
      }
      const Index nd = m.total_outputs();
      EXPECT_EQ(L.errors().size, m.total_states() + nd) << what;
      EXPECT_EQ(L.previous_errors().size, m.total_states()) << what;
      Index e = L.errors().start;
      for (Index q = 0; q < static_cast<Index>(est.size()); ++q) {
        const auto& eq = est[static_cast<size_t>(q)];
        EXPECT_EQ(L.range(dmpc::ZBlock::StateError, q), (dmpc::IndexRange{e, eq.states()}));
        EXPECT_EQ(L.range(dmpc::ZBlock::DisturbanceError, q),
                  (dmpc::IndexRange{e + eq.states(), eq.disturbances()}));
        e += eq.states() + eq.disturbances();
        EXPECT_EQ(
            L.range(dmpc::ZBlock::PreviousStateError, q),
            (dmpc::IndexRange{L.previous_errors().start + (centralized ? 0 : m.state_offset(q)),
                              eq.states()}));
      }
      EXPECT_EQ(L.name(L.errors().start), "ex[0][0]");
      EXPECT_EQ(L.name(L.previous_errors().start), "ex_prev[0][0]");
      EXPECT_EQ(L.name(L.errors().start + est[0].states()), "ed[0][0]");
      const auto report = dmpc::check_stability(*ctl, est);
      EXPECT_EQ(report.layout.size(), report.dimension) << what;
      EXPECT_EQ(report.layout.names(), L.names()) << what;
    }
  }
}

TEST(CertificateLayout, ScalesWithTheCouplingsAndRefusesBadUse) {
  const Index N = kSanitized ? 200 : 2000;
  auto ctl = chain_controller(N);
  const auto L = ctl->closed_loop_layout();
  EXPECT_EQ(L.size(), ctl->closed_loop_sparse().rows());
  EXPECT_EQ(static_cast<Index>(L.segments().size()), 3 * N);  // dx, y, msg per subsystem
  EXPECT_EQ(L.name(L.size() - 1), "msg[" + std::to_string(N - 1) + "][0]");
  EXPECT_EQ(L.locate(L.message(N / 2).start).owner, N / 2);
  EXPECT_EQ(L.listeners(N / 2), (std::vector<Index>{N / 2 - 1, N / 2 + 1}));

  dmpc::ClosedLoopLayout b(Scheme::Distributed, 2);
  b.append(dmpc::ZBlock::Move, 0, 2);
  EXPECT_THROW(b.append(dmpc::ZBlock::Move, 0, 1), dmpc::InvalidArgument);        // again
  EXPECT_THROW(b.append(dmpc::ZBlock::Move, 2, 1), dmpc::InvalidArgument);        // owner
  EXPECT_THROW(b.append(dmpc::ZBlock::StateError, 0, 1), dmpc::InvalidArgument);  // no estimators
  b.append(dmpc::ZBlock::Message, 1, 3);
  EXPECT_THROW(b.append(dmpc::ZBlock::Output, 0, 1), dmpc::InvalidArgument);  // out of order
  EXPECT_EQ(b.size(), 5);
  EXPECT_EQ(b.message(0), (dmpc::IndexRange{2, 0}));  // none: empty, where the messages start
  EXPECT_THROW(b.locate(5), dmpc::InvalidArgument);
  EXPECT_THROW(b.dx(-1), dmpc::InvalidArgument);
}

}  // namespace
