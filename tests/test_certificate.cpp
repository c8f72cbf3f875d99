// The sparse stability certificate (Krylov solver on closed_loop_sparse()) against the dense
// oracle (all eigenvalues of the dense closed loop) on controllers: chains up to N = 200, the
// four-tank plant under both pairings, and a plant whose dominant closed-loop eigenvalues are
// a complex pair. Then the predicted rate is confirmed by simulation on a large chain.
#include <dmpc/analysis/simulation.hpp>
#include <dmpc/analysis/stability.hpp>
#include <dmpc/model/discretize.hpp>
#include <dmpc/plants/four_tank/plant.hpp>

#include <gtest/gtest.h>

#include <random>

#include "support/sanitized.hpp"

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

TEST(Certificate, LargeChainRateConfirmedBySimulation) {
  // N = 1000: the sparse path against the decay of a simulated closed loop.
  const Index N = kSanitized ? 100 : 1000;
  const auto m = chain(N);
  const auto t = dmpc::Tuning<double>::uniform(
      m, {.horizon = dmpc::Horizon::make(30, 4), .move_weight = 0.1, .beta = 0.9});
  auto ctl = dmpc::make_controller(m, t, Scheme::PlanningSet);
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

}  // namespace
