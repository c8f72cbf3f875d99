// Mean-square stability under message loss (analysis/loss.hpp; issue 13, part 1). The oracles:
// the controllers themselves run through a lossy exchange (the mode matrices must reproduce
// their loop exactly, the random runs must grow or decay at the certified rates), and the
// moment operators formed densely from Kronecker products (Costa, Fragoso, Marques 2005,
// Prop. 3.6) with the transition matrix built here from the loss model.
#include <dmpc/analysis/loss.hpp>
#include <dmpc/analysis/simulation.hpp>
#include <dmpc/analysis/stability.hpp>
#include <dmpc/transport/exchange.hpp>

#include <gtest/gtest.h>

#include <cmath>
#include <cstdint>
#include <functional>
#include <map>
#include <memory>
#include <random>

#include "support/expect_field.hpp"
#include "support/sanitized.hpp"
#include "test_systems.hpp"

namespace {

using namespace dmpc_test;
using dmpc::Scheme;
using Tuning = dmpc::Tuning<double>;

/// The in-process mailbox, but each receiver's collect of the newest message of each peer
/// can be refused by `drop(receiver, sender, sample)`: that message is then lost for it.
class LossyExchange final : public dmpc::Exchange<double> {
 public:
  using Drop = std::function<bool(Index, Index, std::int64_t)>;
  LossyExchange(const std::vector<Index>& sizes, Drop drop) : box_(sizes), drop_(std::move(drop)) {}
  void publish(const dmpc::Message<double>& m) override { box_.publish(m); }
  void collect(Index receiver, std::int64_t sample, dmpc::Inbox<double>& inbox) override {
    dmpc::Inbox<double> all = inbox;
    box_.collect(receiver, sample, all);
    for (size_t k = 0; k < inbox.size(); ++k)
      if (all[k].sample >= 0 && !drop_(receiver, inbox[k].sender, sample)) inbox[k] = all[k];
  }

 private:
  dmpc::InProcessExchange<double> box_;
  Drop drop_;
};

std::unique_ptr<dmpc::DistributedMpc<double>> lossy_controller(const dmpc::CoupledModel<double>& m,
                                                               const Tuning& t, Scheme s,
                                                               LossyExchange::Drop drop) {
  const dmpc::DistributedMpc<double> plain(m, t, s);
  dmpc::ControllerOptions<double> o;
  o.exchange = std::make_shared<LossyExchange>(plain.message_sizes(), std::move(drop));
  return std::make_unique<dmpc::DistributedMpc<double>>(m, t, s, o);
}

// A pseudo-random but reproducible loss pattern per (receiver, sender, sample).
bool hashed_drop(Index i, Index j, std::int64_t k, double p) {
  std::uint64_t h = static_cast<std::uint64_t>(k) * 0x9E3779B97F4A7C15ull ^
                    static_cast<std::uint64_t>(i * 131 + j) * 0xC2B2AE3D27D4EB4Full;
  h ^= h >> 29;
  h *= 0xBF58476D1CE4E5B9ull;
  h ^= h >> 32;
  return static_cast<double>(h % 1000000) / 1e6 < p;
}

}  // namespace

// z(k+1) = M(a(k)) z(k) holds exactly for the controllers' own loop under a loss pattern, with
// z and the ages rebuilt here from the run's log and the pattern alone.
TEST(Loss, ModeMatricesReproduceTheControllersLoop) {
  const auto m = three_subsystems();
  const Tuning t =
      Tuning::uniform(m, {.horizon = dmpc::Horizon::make(10, 3), .move_weight = 0.1, .beta = 0.6});
  for (Scheme s : {Scheme::Distributed, Scheme::PlanningSet}) {
    auto drop = [](Index i, Index j, std::int64_t k) { return hashed_drop(i, j, k, 0.4); };
    auto ctl = lossy_controller(m, t, s, drop);
    const Index K = 40, Nu = t.horizon.control, N = m.subsystems();
    std::mt19937 gen(5);
    const auto log =
        dmpc::simulate<double>(m, *ctl, random_vector(gen, m.total_states()),
                               Vec::Zero(m.total_inputs()), K,
                               dmpc::constant_reference<double>(Vec::Zero(m.total_outputs())));
    const auto links = dmpc::loss_links(*ctl);
    // Ages: 1 when the message of k-1 was delivered at k, else one more, at most Nu + 1; none
    // before the first delivery.
    std::vector<std::vector<Index>> ages(static_cast<size_t>(K + 1),
                                         std::vector<Index>(links.size(), Nu + 1));
    for (Index k = 1; k <= K; ++k)
      for (size_t l = 0; l < links.size(); ++l) {
        const bool delivered = !drop(links[l].first, links[l].second, k);
        ages[k][l] = delivered ? 1 : std::min(ages[k - 1][l] + 1, Nu + 1);
      }
    auto z_of = [&](Index k) {
      std::vector<double> z;
      for (Index i = 0; i < N; ++i) {
        const Index o = m.state_offset(i), n = m.states(i);
        for (Index r = 0; r < n; ++r) z.push_back(log.x(o + r, k) - log.x(o + r, k - 1));
        for (Index r = 0; r < m.outputs(i); ++r) z.push_back(log.y(m.output_offset(i) + r, k));
      }
      for (Index j = 0; j < N; ++j) {
        if (ctl->local(j).message_size() == 0) continue;
        for (Index b = 1; b <= Nu; ++b)
          for (const auto& msg : log.messages[static_cast<size_t>(k - b)])
            if (msg.sender == j)
              z.insert(z.end(), msg.payload.data(), msg.payload.data() + msg.payload.size());
      }
      return Vec(Eigen::Map<Vec>(z.data(), static_cast<Index>(z.size())));
    };
    Index checked = 0;
    for (Index k = Nu + 1; k < K; ++k) {
      const Mat M = dmpc::loss_mode_matrix(*ctl, ages[k]);
      const Vec z = z_of(k), z1 = z_of(k + 1);
      ASSERT_EQ(z.size(), M.rows());
      EXPECT_LT((M * z - z1).norm(), 1e-9 * (1 + z1.norm())) << dmpc::to_string(s) << " k=" << k;
      ++checked;
    }
    EXPECT_GT(checked, 30);
  }
}

// The moment operators formed densely: (T2)_{m' m} = P(m, m') (M_m kron M_m), (T1)_{m' m} =
// P(m, m') M_m, P from the per-link loss model built here.
// two_scalar (test_systems.hpp): small enough for the dense oracle.

TEST(Loss, ExactRadiiEqualTheDenseOperators) {
  const auto m = two_scalar(0.4);
  // Nu = 2 gives three message ages and a dense oracle of size 1296; under the sanitizers
  // (tens of times slower) Nu = 1: two ages, size 256.
  const Index Nu = dmpc_test::kSanitized ? 1 : 2, R = Nu + 1, modes = R * R;
  const Tuning t =
      Tuning::uniform(m, {.horizon = dmpc::Horizon::make(8, Nu), .move_weight = 0.1, .beta = 0.5});
  for (Scheme s : {Scheme::Distributed, Scheme::PlanningSet}) {
    const dmpc::DistributedMpc<double> ctl(m, t, s);
    const auto links = dmpc::loss_links(ctl);
    ASSERT_EQ(links.size(), 2u);
    const std::vector<double> p{0.3, 0.55};
    std::vector<Mat> M;
    for (Index mode = 0; mode < modes; ++mode)
      M.push_back(dmpc::loss_mode_matrix(ctl, {mode % R + 1, mode / R + 1}));
    const Index n = M[0].rows();
    auto next_age = [&](Index a, bool arrives) { return arrives ? 1 : std::min(a + 1, R); };
    Mat P = Mat::Zero(modes, modes);
    for (Index mode = 0; mode < modes; ++mode)
      for (int d0 = 0; d0 < 2; ++d0)
        for (int d1 = 0; d1 < 2; ++d1) {
          const Index a0 = next_age(mode % R + 1, d0 == 1), a1 = next_age(mode / R + 1, d1 == 1);
          P(mode, (a0 - 1) + (a1 - 1) * R) += (d0 ? 1 - p[0] : p[0]) * (d1 ? 1 - p[1] : p[1]);
        }
    Mat T1 = Mat::Zero(modes * n, modes * n), T2 = Mat::Zero(modes * n * n, modes * n * n);
    for (Index a = 0; a < modes; ++a)
      for (Index b = 0; b < modes; ++b) {
        if (P(a, b) == 0) continue;
        T1.block(b * n, a * n, n, n) = P(a, b) * M[a];
        for (Index r = 0; r < n; ++r)  // kron(M, M): vec(M X M') = (M kron M) vec(X)
          for (Index c = 0; c < n; ++c)
            T2.block(b * n * n + r * n, a * n * n + c * n, n, n) = P(a, b) * M[a](r, c) * M[a];
      }
    auto radius = [](const Mat& T) { return T.eigenvalues().cwiseAbs().maxCoeff(); };
    const auto report = dmpc::check_mean_square<double>(ctl, p);
    EXPECT_EQ(report.method, dmpc::LossMethod::Exact);
    EXPECT_TRUE(report.converged);
    EXPECT_NEAR(report.spectral_radius, std::sqrt(radius(T2)), 1e-10) << dmpc::to_string(s);
    EXPECT_NEAR(report.mean_spectral_radius, radius(T1), 1e-10) << dmpc::to_string(s);
    EXPECT_EQ(report.links, 2);
    EXPECT_EQ(report.modes, static_cast<double>(modes));
    EXPECT_EQ(report.dimension, n);
  }
}

TEST(Loss, WithoutLossItIsTheNominalRadius) {
  const auto m = three_subsystems();
  const Tuning t =
      Tuning::uniform(m, {.horizon = dmpc::Horizon::make(10, 2), .move_weight = 0.1, .beta = 0.6});
  for (Scheme s : {Scheme::Distributed, Scheme::PlanningSet}) {
    const auto ctl = dmpc::make_controller(m, t, s);
    const double nominal = dmpc::check_stability(*ctl).spectral_radius;
    const auto r = dmpc::check_mean_square<double>(*ctl, 0.0);
    EXPECT_NEAR(r.spectral_radius, nominal, 1e-9) << dmpc::to_string(s);
    EXPECT_NEAR(r.mean_spectral_radius, nominal, 1e-9) << dmpc::to_string(s);
  }
}

// Random loss sequences of the controllers' own loop (through the lossy exchange): the mean
// of ||z||^2 grows or decays at the certified rate squared, in a stable and an unstable case.
TEST(Loss, RandomLossRunsFollowTheCertifiedRate) {
  struct Case {
    double coupling, loss;
  };
  for (const Case& c : {Case{0.6, 0.3}, Case{1.1, 0.5}}) {
    const auto m = two_tanks(c.coupling);
    const Tuning t =
        Tuning::uniform(m, {.horizon = dmpc::Horizon::make(8, 2), .move_weight = 0.1, .beta = 0.5});
    for (Scheme s : {Scheme::Distributed, Scheme::PlanningSet}) {
      const dmpc::DistributedMpc<double> plain(m, t, s);
      const auto cert = dmpc::check_mean_square<double>(plain, c.loss);
      const Index paths = 3000, K1 = 40, K2 = 100;
      std::mt19937_64 gen(17);
      std::uniform_real_distribution<double> u01(0.0, 1.0);
      double s1 = 0, s2 = 0;
      const Mat A = m.stacked_A(), B = m.stacked_B();
      for (Index q = 0; q < paths; ++q) {
        auto ctl = lossy_controller(m, t, s,
                                    [&](Index, Index, std::int64_t) { return u01(gen) < c.loss; });
        Vec x = Vec::Ones(m.total_states()), u(m.total_inputs());
        ctl->reset(x, Vec::Zero(m.total_inputs()));
        const Mat ref = Mat::Zero(m.total_outputs(), t.horizon.prediction);
        for (Index k = 0; k < K2; ++k) {
          ctl->step(x, ref, u);
          x = A * x + B * u;
          if (k + 1 == K1) s1 += x.squaredNorm();
        }
        s2 += x.squaredNorm();
      }
      const double rate = std::pow(s2 / s1, 1.0 / (2.0 * double(K2 - K1)));
      EXPECT_NEAR(rate, cert.spectral_radius, 0.03 * cert.spectral_radius)
          << dmpc::to_string(s) << " coupling " << c.coupling << " loss " << c.loss;
    }
  }
}

TEST(Loss, MaxLossIsTheStabilityBoundary) {
  const auto m = two_scalar(0.4);  // DMPC: max_loss inside (0, 1); CP-DMPC: stable at p = 1
  const Tuning t =
      Tuning::uniform(m, {.horizon = dmpc::Horizon::make(8, 2), .move_weight = 0.1, .beta = 0.5});
  for (Scheme s : {Scheme::Distributed, Scheme::PlanningSet}) {
    const auto ctl = dmpc::make_controller(m, t, s);
    const auto r = dmpc::max_loss(*ctl);
    ASSERT_TRUE(r.stable_without_loss);
    if (r.stable_at_total_loss) {
      EXPECT_EQ(r.max_loss, 1.0);
      EXPECT_TRUE(dmpc::check_mean_square<double>(*ctl, 1.0).stable);
      continue;
    }
    EXPECT_GT(r.max_loss, 0.05) << dmpc::to_string(s);
    EXPECT_TRUE(dmpc::check_mean_square<double>(*ctl, r.max_loss).stable) << dmpc::to_string(s);
    EXPECT_FALSE(dmpc::check_mean_square<double>(*ctl, r.max_loss + 2e-4).stable)
        << dmpc::to_string(s);
  }
}

TEST(Loss, MonteCarloAgreesWithTheExactRadius) {
  const auto m = two_tanks(0.6);
  const Tuning t =
      Tuning::uniform(m, {.horizon = dmpc::Horizon::make(8, 2), .move_weight = 0.1, .beta = 0.5});
  const auto ctl = dmpc::make_controller(m, t, Scheme::PlanningSet);
  const auto exact = dmpc::check_mean_square<double>(*ctl, 0.4);
  dmpc::LossOptions o;
  o.method = dmpc::LossMethod::MonteCarlo;
  const auto mc = dmpc::check_mean_square<double>(*ctl, 0.4, o);
  EXPECT_EQ(mc.method, dmpc::LossMethod::MonteCarlo);
  EXPECT_NEAR(mc.spectral_radius, exact.spectral_radius, 0.03 * exact.spectral_radius);
  EXPECT_LT(mc.confidence_low, mc.confidence_high);
}

TEST(Loss, BadInputIsNamed) {
  const auto m = two_tanks();
  const Tuning t =
      Tuning::uniform(m, {.horizon = dmpc::Horizon::make(8, 2), .move_weight = 0.1, .beta = 0.5});
  auto field = [](auto f) {
    try {
      f();
    } catch (const dmpc::InvalidArgument& e) {
      return e.field();
    }
    return std::string("<none>");
  };
  const auto cmpc = dmpc::make_controller(m, t, Scheme::Centralized);
  EXPECT_EQ(field([&] { dmpc::check_mean_square<double>(*cmpc, 0.1); }), "controller");
  const dmpc::DistributedMpc<double> d(m, t, Scheme::Distributed);
  EXPECT_EQ(field([&] { dmpc::check_mean_square<double>(d, 1.5); }), "loss");
  EXPECT_EQ(field([&] { dmpc::check_mean_square<double>(d, NAN); }), "loss");
  EXPECT_EQ(field([&] { dmpc::check_mean_square<double>(d, std::vector<double>{0.1}); }),
            "link_loss");
  EXPECT_EQ(field([&] {
              dmpc::check_mean_square<double>(d, std::vector<double>{0.1, -0.1});
            }),
            "link_loss[1]");
  EXPECT_EQ(field([&] { dmpc::loss_mode_matrix(d, {1}); }), "ages");
  EXPECT_EQ(field([&] { dmpc::loss_mode_matrix(d, {1, 4}); }), "ages[1]");
  dmpc::LossOptions o;
  o.steps = 1;
  EXPECT_EQ(field([&] { dmpc::check_mean_square<double>(d, 0.1, o); }), "options.steps");
}

// -- single-failure modes (issue 13, part 4): controller `dead` silent, its input held -------

namespace {

// The plant without subsystem `dead`'s controller, built by hand: its subsystem and every
// input block of its input removed (nobody moves that input any more).
dmpc::CoupledModel<double> without(const dmpc::CoupledModel<double>& m, Index dead) {
  std::vector<dmpc::Subsystem<double>> subs;
  for (Index i = 0; i < m.subsystems(); ++i) {
    if (i == dead) continue;
    dmpc::Subsystem<double> s = m.subsystem(i);  // the sparse form: s.couplings
    std::vector<dmpc::Coupling<double>> kept;
    for (auto c : s.couplings) {
      if (c.from == dead) continue;
      if (c.from > dead) --c.from;
      kept.push_back(std::move(c));
    }
    s.couplings = std::move(kept);
    subs.push_back(std::move(s));
  }
  return dmpc::make_model(std::move(subs));
}

}  // namespace

// The survivors' loop equals the loop of DMPC / CP-DMPC designed from scratch on the reduced
// plant: the failure needs no new gains, and nothing of the dead controller is left in it.
TEST(Failure, SurvivorsLoopIsTheLoopOfTheReducedPlant) {
  const auto m = three_subsystems();
  const dmpc::UniformTuning<double> spec{.horizon = dmpc::Horizon::make(10, 3),
                                         .move_weight = 0.1,
                                         .beta = 0.6};
  for (Scheme s : {Scheme::Distributed, Scheme::PlanningSet}) {
    const dmpc::DistributedMpc<double> ctl(m, Tuning::uniform(m, spec), s);
    const auto report = dmpc::check_failure_modes(ctl);
    ASSERT_EQ(report.modes.size(), 3u);
    for (Index dead = 0; dead < 3; ++dead) {
      const auto reduced_model = without(m, dead);
      const dmpc::DistributedMpc<double> reduced(reduced_model,
                                                 Tuning::uniform(reduced_model, spec), s);
      const Mat expected = reduced.closed_loop_matrix();
      const Mat failed = Mat(ctl.closed_loop_sparse(std::vector<Index>{dead}));
      ASSERT_EQ(failed.rows(), expected.rows()) << dmpc::to_string(s) << " dead " << dead;
      EXPECT_LT((failed - expected).norm(), 1e-10 * (1 + expected.norm()))
          << dmpc::to_string(s) << " dead " << dead;
      const auto& mode = report.modes[static_cast<size_t>(dead)];
      EXPECT_EQ(mode.dead, dead);
      EXPECT_NEAR(mode.survivors.spectral_radius, dmpc::check_stability(reduced).spectral_radius,
                  1e-10);
      EXPECT_NEAR(mode.dead_plant_radius, 0.9, 1e-10);  // three_subsystems scales every A to 0.9
      EXPECT_EQ(mode.stable, mode.survivors.spectral_radius < 1);
    }
  }
}

// The real controllers, one of them dead from sample K0 on (its messages lost, the plant holds
// its input): the survivors' states decay at the certified rate of the survivors' loop, which
// differs from the nominal one.
TEST(Failure, HeldInputRunsDecayAtTheSurvivorsRate) {
  const auto m = three_subsystems(11, 0.9, 0.6);
  const Tuning t =
      Tuning::uniform(m, {.horizon = dmpc::Horizon::make(10, 3), .move_weight = 0.1, .beta = 0.6});
  const Index dead = 1, K0 = 5, K1 = 60, K2 = 200;
  for (Scheme s : {Scheme::Distributed, Scheme::PlanningSet}) {
    const dmpc::DistributedMpc<double> plain(m, t, s);
    const double nominal = dmpc::check_stability(plain).spectral_radius;
    const auto mode = dmpc::check_failure_modes(plain, {dead}).modes.at(0);
    ASSERT_TRUE(mode.survivors.converged);
    EXPECT_GT(std::abs(mode.survivors.spectral_radius - nominal), 0.005) << dmpc::to_string(s);
    auto ctl = lossy_controller(m, t, s, [&](Index, Index sender, std::int64_t k) {
      return sender == dead && k >= K0;
    });
    const Mat A = m.stacked_A(), B = m.stacked_B(), C = m.stacked_C();
    Vec x = Vec::Ones(m.total_states()), u(m.total_inputs()), held(m.total_inputs());
    ctl->reset(x, Vec::Zero(m.total_inputs()));
    const Mat ref = Mat::Zero(m.total_outputs(), t.horizon.prediction);
    // The survivors' part of z: their state moves and outputs (the velocity form, eq. 8).
    auto survivors = [&](const Vec& xk, const Vec& xprev) {
      std::vector<double> z;
      const Vec y = C * xk;
      for (Index i = 0; i < m.subsystems(); ++i) {
        if (i == dead) continue;
        for (Index r = 0; r < m.states(i); ++r)
          z.push_back(xk(m.state_offset(i) + r) - xprev(m.state_offset(i) + r));
        for (Index r = 0; r < m.outputs(i); ++r) z.push_back(y(m.output_offset(i) + r));
      }
      return Eigen::Map<Vec>(z.data(), static_cast<Index>(z.size())).norm();
    };
    double n1 = 0, n2 = 0;
    for (Index k = 0; k < K2; ++k) {
      ctl->step(x, ref, u);
      if (k == K0 - 1) held = u;
      if (k >= K0)
        u.segment(m.input_offset(dead), m.inputs(dead)) = held.segment(m.input_offset(dead),
                                                                       m.inputs(dead));
      const Vec next = A * x + B * u;
      if (k + 1 == K1) n1 = survivors(next, x);
      if (k + 1 == K2) n2 = survivors(next, x);
      x = next;
    }
    const double rate = std::pow(n2 / n1, 1.0 / double(K2 - K1));
    EXPECT_NEAR(rate, mode.survivors.spectral_radius, 1e-3) << dmpc::to_string(s);
  }
}

TEST(Failure, BadInputIsNamed) {
  const auto m = three_subsystems();
  const Tuning t =
      Tuning::uniform(m, {.horizon = dmpc::Horizon::make(8, 2), .move_weight = 0.1, .beta = 0.5});
  const auto cmpc = dmpc::make_controller(m, t, Scheme::Centralized);
  expect_field([&] { dmpc::check_failure_modes(*cmpc); }, "controller");
  const dmpc::DistributedMpc<double> d(m, t, Scheme::Distributed);
  expect_field([&] { dmpc::check_failure_modes(d, {0, 3}); }, "dead[1]");
  expect_field([&] { dmpc::check_failure_modes(d, {1, 0, 1}); }, "dead[2]");
  expect_field([&] { d.closed_loop_sparse(std::vector<Index>{-1}); }, "silent[0]");
  expect_field([&] { d.closed_loop_sparse(std::vector<Index>{2, 2}); }, "silent[1]");
  EXPECT_EQ(Mat(d.closed_loop_sparse(std::vector<Index>{})), d.closed_loop_matrix());
}
