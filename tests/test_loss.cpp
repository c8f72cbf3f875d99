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
#include <iostream>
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

/// An exchange that delivers every message `delay` samples late: the message of sample s
/// reaches the receiver's collect of sample s + 1 + delay, unless `drop(receiver, sender, that
/// sample)` refuses it (then it is lost for that receiver). The newest message held stays in
/// the inbox.
class DelayedExchange final : public dmpc::Exchange<double> {
 public:
  using Drop = std::function<bool(Index, Index, std::int64_t)>;
  DelayedExchange(std::int64_t delay, Drop drop) : delay_(delay), drop_(std::move(drop)) {}
  void publish(const dmpc::Message<double>& m) override { sent_[m.sender][m.sample] = m; }
  void collect(Index receiver, std::int64_t sample, dmpc::Inbox<double>& inbox) override {
    for (auto& slot : inbox) {
      const auto& history = sent_[slot.sender];
      const auto it = history.find(sample - 1 - delay_);
      if (it != history.end() && !drop_(receiver, slot.sender, sample)) slot = it->second;
    }
  }

 private:
  std::int64_t delay_;
  Drop drop_;
  std::map<Index, std::map<std::int64_t, dmpc::Message<double>>> sent_;
};

std::unique_ptr<dmpc::DistributedMpc<double>> delayed_controller(
    const dmpc::CoupledModel<double>& m, const Tuning& t, Scheme s, std::int64_t delay,
    DelayedExchange::Drop drop) {
  dmpc::ControllerOptions<double> o;
  o.exchange = std::make_shared<DelayedExchange>(delay, std::move(drop));
  return std::make_unique<dmpc::DistributedMpc<double>>(m, t, s, o);
}

/// z(k) = [x_aug,i(k) = (x_i(k) - x_i(k-1), y_i(k)) for every i ; m_j(k-1), ..., m_j(k-Nu) for
/// every sender j], rebuilt from a simulation log (k >= Nu).
Vec z_from_log(const dmpc::CoupledModel<double>& m, const dmpc::DistributedMpc<double>& ctl,
               const dmpc::SimulationLog<double>& log, Index Nu, Index k) {
  std::vector<double> z;
  for (Index i = 0; i < m.subsystems(); ++i) {
    const Index o = m.state_offset(i), n = m.states(i);
    for (Index r = 0; r < n; ++r) z.push_back(log.x(o + r, k) - log.x(o + r, k - 1));
    for (Index r = 0; r < m.outputs(i); ++r) z.push_back(log.y(m.output_offset(i) + r, k));
  }
  for (Index j = 0; j < m.subsystems(); ++j) {
    if (ctl.local(j).message_size() == 0) continue;
    for (Index b = 1; b <= Nu; ++b)
      for (const auto& msg : log.messages[static_cast<size_t>(k - b)])
        if (msg.sender == j)
          z.insert(z.end(), msg.payload.data(), msg.payload.data() + msg.payload.size());
  }
  return Eigen::Map<Vec>(z.data(), static_cast<Index>(z.size()));
}

/// The age on every link (loss_links order) at samples 0..K under a drop pattern: 1 when the
/// message of k-1 was delivered at k, else one more, at most Nu + 1; none before the first
/// delivery.
std::vector<std::vector<Index>> ages_of_pattern(const std::vector<std::pair<Index, Index>>& links,
                                                const LossyExchange::Drop& drop, Index K,
                                                Index Nu) {
  std::vector<std::vector<Index>> ages(static_cast<size_t>(K + 1),
                                       std::vector<Index>(links.size(), Nu + 1));
  for (Index k = 1; k <= K; ++k)
    for (size_t l = 0; l < links.size(); ++l) {
      const bool delivered = !drop(links[l].first, links[l].second, k);
      ages[k][l] = delivered ? 1 : std::min(ages[k - 1][l] + 1, Nu + 1);
    }
  return ages;
}

double dense_radius(const Mat& T) { return T.eigenvalues().cwiseAbs().maxCoeff(); }

}  // namespace

// z(k+1) = M(a(k)) z(k) holds exactly for the controllers' own loop under a loss pattern, with
// z and the ages rebuilt here from the run's log and the pattern alone.
// K samples of `ctl` on the linear plant from a random state (seed 5) to a zero reference: the
// run whose log the mode tests rebuild z from.
dmpc::SimulationLog<double> regulation_run(const dmpc::CoupledModel<double>& m,
                                           dmpc::Controller<double>& ctl, Index K) {
  std::mt19937 gen(5);
  return dmpc::simulate<double>(m, ctl, random_vector(gen, m.total_states()),
                                Vec::Zero(m.total_inputs()), K,
                                dmpc::constant_reference<double>(Vec::Zero(m.total_outputs())));
}

TEST(Loss, ModeMatricesReproduceTheControllersLoop) {
  const auto m = three_subsystems();
  const Tuning t =
      Tuning::uniform(m, {.horizon = dmpc::Horizon::make(10, 3), .move_weight = 0.1, .beta = 0.6});
  for (Scheme s : {Scheme::Distributed, Scheme::PlanningSet}) {
    auto drop = [](Index i, Index j, std::int64_t k) { return hashed_drop(i, j, k, 0.4); };
    auto ctl = lossy_controller(m, t, s, drop);
    const Index K = 40, Nu = t.horizon.control;
    const auto log = regulation_run(m, *ctl, K);
    const auto ages = ages_of_pattern(dmpc::loss_links(*ctl), drop, K, Nu);
    Index checked = 0;
    for (Index k = Nu + 1; k < K; ++k) {
      const Mat M = dmpc::loss_mode_matrix(*ctl, ages[k]);
      const Vec z = z_from_log(m, *ctl, log, Nu, k), z1 = z_from_log(m, *ctl, log, Nu, k + 1);
      ASSERT_EQ(z.size(), M.rows());
      EXPECT_LT((M * z - z1).norm(), 1e-9 * (1 + z1.norm())) << dmpc::to_string(s) << " k=" << k;
      ++checked;
    }
    EXPECT_GT(checked, 30);
  }
}

// The same with coupling through the states (issue 11): the plant rows gain the neighbours'
// augmented states and the messages carry a state part after the plan (both variants of
// Tuning::state_message), which the receivers read at its age.
TEST(Loss, ModeMatricesReproduceTheStateCoupledLoop) {
  const auto m = room_chain(3);
  for (const auto message : {dmpc::StateMessage::StatePlusPlan, dmpc::StateMessage::Trajectory}) {
    Tuning t = Tuning::uniform(
        m, {.horizon = dmpc::Horizon::make(10, 3), .move_weight = 0.1, .beta = 0.6});
    t.state_message = message;
    for (Scheme s : {Scheme::Distributed, Scheme::PlanningSet}) {
      const std::string what = std::string(dmpc::to_string(s)) +
                               (message == dmpc::StateMessage::Trajectory ? " trajectory"
                                                                          : " state+plan");
      auto drop = [](Index i, Index j, std::int64_t k) { return hashed_drop(i, j, k, 0.4); };
      auto ctl = lossy_controller(m, t, s, drop);
      ASSERT_GT(ctl->local(1).state_message_size(), 0) << what;
      const Index K = 40, Nu = t.horizon.control;
      const auto log = regulation_run(m, *ctl, K);
      const auto ages = ages_of_pattern(dmpc::loss_links(*ctl), drop, K, Nu);
      Index checked = 0, stale = 0;
      for (Index k = Nu + 1; k < K; ++k) {
        const Mat M = dmpc::loss_mode_matrix(*ctl, ages[k]);
        const Vec z = z_from_log(m, *ctl, log, Nu, k), z1 = z_from_log(m, *ctl, log, Nu, k + 1);
        ASSERT_EQ(z.size(), M.rows()) << what;
        EXPECT_LT((M * z - z1).norm(), 1e-9 * (1 + z1.norm())) << what << " k=" << k;
        ++checked;
        for (Index a : ages[k]) stale += a > 1 ? 1 : 0;
      }
      EXPECT_GT(checked, 30) << what;
      EXPECT_GT(stale, 20) << what;  // the pattern exercised the aged messages
    }
  }
}

// Without loss the mean-square radius of a state-coupled loop is its nominal spectral radius,
// and the Monte Carlo estimate agrees with the exact radius under loss (hour-long samples: the
// loss of p = 0.2 moves DMPC's radius from 0.38 to 0.43, far more than the 3 % tolerance).
TEST(Loss, StateCoupledLoopWithoutLossIsNominalAndMonteCarloAgrees) {
  const auto m = room_chain(3, 1.0);
  const Tuning t =
      Tuning::uniform(m, {.horizon = dmpc::Horizon::make(8, 2), .move_weight = 0.1, .beta = 0.6});
  for (Scheme s : {Scheme::Distributed, Scheme::PlanningSet}) {
    const auto ctl = dmpc::make_controller(m, t, s);
    const double nominal = dmpc::check_stability(*ctl).spectral_radius;
    const auto r = dmpc::check_mean_square<double>(*ctl, 0.0);
    EXPECT_EQ(r.method, dmpc::LossMethod::Exact) << dmpc::to_string(s);
    EXPECT_NEAR(r.spectral_radius, nominal, 1e-9) << dmpc::to_string(s);
    EXPECT_NEAR(r.mean_spectral_radius, nominal, 1e-9) << dmpc::to_string(s);
    const auto exact = dmpc::check_mean_square<double>(*ctl, 0.2);
    if (s == Scheme::Distributed) {
      EXPECT_GT(exact.spectral_radius, 1.05 * nominal);
    }
    dmpc::LossOptions o;
    o.method = dmpc::LossMethod::MonteCarlo;
    o.paths = 600;
    const auto mc = dmpc::check_mean_square<double>(*ctl, 0.2, o);
    EXPECT_NEAR(mc.spectral_radius, exact.spectral_radius, 0.03 * exact.spectral_radius)
        << dmpc::to_string(s);
  }
}

// Not a check but a measurement for docs/faults.md: where the loss makes the modes very
// different, the second moment is carried by rare long runs of loss that few paths see, and
// the Monte Carlo estimate falls below the exact radius, its interval excluding it. Strong
// wall coupling, p = 0.6: printed, exact against Monte Carlo with 600 and 8000 paths of 200
// samples and 2000 of 16.
TEST(Loss, MonteCarloBiasWhereRareLossRunsCarryTheSecondMoment) {
  dmpc_test::RoomChain walls;
  walls.through_wall = 2.0;
  const auto m = dmpc::discretize_zoh(room_chain_continuous(3, walls), 1.0);
  const Tuning t =
      Tuning::uniform(m, {.horizon = dmpc::Horizon::make(8, 2), .move_weight = 0.1, .beta = 0.6});
  const auto ctl = dmpc::make_controller(m, t, Scheme::Distributed);
  const auto exact = dmpc::check_mean_square<double>(*ctl, 0.6);
  std::cout << "DMPC, p = 0.6: nominal " << dmpc::check_stability(*ctl).spectral_radius
            << ", exact " << exact.spectral_radius;
  const std::pair<Index, Index> runs[] = {{600, 200}, {8000, 200}, {2000, 16}};  // paths, steps
  for (const auto& [paths, steps] : runs) {
    dmpc::LossOptions o;
    o.method = dmpc::LossMethod::MonteCarlo;
    o.paths = paths;
    o.steps = steps;
    const auto mc = dmpc::check_mean_square<double>(*ctl, 0.6, o);
    std::cout << "; Monte Carlo (" << paths << " paths of " << steps << ") " << mc.spectral_radius
              << " [" << mc.confidence_low << ", " << mc.confidence_high << "]";
    EXPECT_TRUE(std::isfinite(mc.spectral_radius));
  }
  std::cout << "\n";
}

// The same with every message d samples late (LossOptions::delay): the message of sample s
// reaches its receiver at s + 1 + d, if the pattern lets it through, with age d + 1. The ages are
// rebuilt here from that rule alone; d = Nu: nothing usable ever arrives (every age Nu + 1).
TEST(Loss, ModeMatricesReproduceTheDelayedLoop) {
  const auto m = three_subsystems();
  const Tuning t =
      Tuning::uniform(m, {.horizon = dmpc::Horizon::make(10, 3), .move_weight = 0.1, .beta = 0.6});
  const Index K = 40, Nu = t.horizon.control;
  for (const Index d : {Index(1), Index(2), Nu}) {
    for (Scheme s : {Scheme::Distributed, Scheme::PlanningSet}) {
      auto drop = [](Index i, Index j, std::int64_t k) { return hashed_drop(i, j, k, 0.3); };
      auto ctl = delayed_controller(m, t, s, d, drop);
      const auto log = regulation_run(m, *ctl, K);
      const auto links = dmpc::loss_links(*ctl);
      std::vector<std::vector<Index>> ages(static_cast<size_t>(K + 1),
                                           std::vector<Index>(links.size(), Nu + 1));
      auto naive = ages;  // the ages if the delay were ignored (a delivered message: age 1)
      std::map<Index, Index> seen;  // age -> samples (k >= Nu + 1) with it on some link
      for (Index k = 1; k <= K; ++k)
        for (size_t l = 0; l < links.size(); ++l) {
          // The message of k - 1 - d arrives at k, unless it does not exist yet or is dropped.
          const bool delivered = k - 1 - d >= 0 && !drop(links[l].first, links[l].second, k);
          ages[k][l] = std::min(delivered ? d + 1 : ages[k - 1][l] + 1, Nu + 1);
          naive[k][l] = delivered ? 1 : std::min(naive[k - 1][l] + 1, Nu + 1);
          if (k > Nu) ++seen[ages[k][l]];
        }
      const std::string what = std::string(dmpc::to_string(s)) + " delay " + std::to_string(d);
      // The pattern visits every age the delay allows, d + 1..Nu + 1, and no other.
      EXPECT_EQ(static_cast<Index>(seen.size()), Nu + 1 - std::min(d, Nu)) << what;
      EXPECT_EQ(seen.begin()->first, std::min(d, Nu) + 1) << what;
      Index checked = 0;
      double naive_worst = 0;
      for (Index k = Nu + 1; k < K; ++k) {
        const Mat M = dmpc::loss_mode_matrix(*ctl, ages[k]);
        const Vec z = z_from_log(m, *ctl, log, Nu, k), z1 = z_from_log(m, *ctl, log, Nu, k + 1);
        ASSERT_EQ(z.size(), M.rows());
        EXPECT_LT((M * z - z1).norm(), 1e-9 * (1 + z1.norm())) << what << " k=" << k;
        naive_worst =
            std::max(naive_worst,
                     (dmpc::loss_mode_matrix(*ctl, naive[k]) * z - z1).norm() / (1 + z1.norm()));
        ++checked;
      }
      EXPECT_GT(checked, 30);
      EXPECT_GT(naive_worst, 1e-4) << what;                             // the check sees the delay
      EXPECT_GT(z_from_log(m, *ctl, log, Nu, K).norm(), 1e-6) << what;  // not a trivial zero
    }
  }
}

// The moment operators formed densely: (T2)_{m' m} = P(m, m') (M_m kron M_m), (T1)_{m' m} =
// P(m, m') M_m, P from the per-link loss model built here.
// two_scalar (test_systems.hpp): small enough for the dense oracle.

TEST(Loss, ExactRadiiEqualTheDenseOperators) {
  const auto m = two_scalar(0.4);
  // Nu = 2 gives three message ages and a dense oracle of size 1296; under the sanitizers
  // (tens of times slower) Nu = 1: two ages, size 256.
  const Index Nu = dmpc_test::kSanitized ? 1 : 2;
  const Tuning t =
      Tuning::uniform(m, {.horizon = dmpc::Horizon::make(8, Nu), .move_weight = 0.1, .beta = 0.5});
  // delay d: a message arrives with age d + 1 (unusable, Nu + 1, when d >= Nu), so the ages on a
  // link are lo..Nu + 1, lo = min(d, Nu) + 1.
  for (const Index delay : {Index(0), Index(1), Index(2)}) {
    for (Scheme s : {Scheme::Distributed, Scheme::PlanningSet}) {
      const dmpc::DistributedMpc<double> ctl(m, t, s);
      const auto links = dmpc::loss_links(ctl);
      ASSERT_EQ(links.size(), 2u);
      const std::vector<double> p{0.3, 0.55};
      const Index lo = std::min(delay + 1, Nu + 1), R = Nu + 2 - lo, modes = R * R;
      // mode = (a0 - lo) + (a1 - lo) R
      auto age0 = [&](Index mode) { return mode % R + lo; };
      auto age1 = [&](Index mode) { return mode / R + lo; };
      std::vector<Mat> M;
      for (Index mode = 0; mode < modes; ++mode)
        M.push_back(dmpc::loss_mode_matrix(ctl, {age0(mode), age1(mode)}));
      const Index n = M[0].rows();
      auto next_age = [&](Index a, bool arrives) {
        return arrives ? std::min(delay + 1, Nu + 1) : std::min(a + 1, Nu + 1);
      };
      Mat P = Mat::Zero(modes, modes);
      for (Index mode = 0; mode < modes; ++mode)
        for (int d0 = 0; d0 < 2; ++d0)
          for (int d1 = 0; d1 < 2; ++d1) {
            const Index a0 = next_age(age0(mode), d0 == 1), a1 = next_age(age1(mode), d1 == 1);
            P(mode, (a0 - lo) + (a1 - lo) * R) += (d0 ? 1 - p[0] : p[0]) * (d1 ? 1 - p[1] : p[1]);
          }
      ASSERT_LT((P.rowwise().sum() - Vec::Ones(modes)).norm(), 1e-14);
      Mat T1 = Mat::Zero(modes * n, modes * n), T2 = Mat::Zero(modes * n * n, modes * n * n);
      for (Index a = 0; a < modes; ++a)
        for (Index b = 0; b < modes; ++b) {
          if (P(a, b) == 0) continue;
          T1.block(b * n, a * n, n, n) = P(a, b) * M[a];
          for (Index r = 0; r < n; ++r)  // kron(M, M): vec(M X M') = (M kron M) vec(X)
            for (Index c = 0; c < n; ++c)
              T2.block(b * n * n + r * n, a * n * n + c * n, n, n) = P(a, b) * M[a](r, c) * M[a];
        }
      dmpc::LossOptions o;
      o.delay = delay;
      const auto report = dmpc::check_mean_square<double>(ctl, p, o);
      const std::string what = std::string(dmpc::to_string(s)) + " delay " + std::to_string(delay);
      EXPECT_EQ(report.method, dmpc::LossMethod::Exact);
      EXPECT_TRUE(report.converged);
      EXPECT_NEAR(report.spectral_radius, std::sqrt(dense_radius(T2)), 1e-10) << what;
      EXPECT_NEAR(report.mean_spectral_radius, dense_radius(T1), 1e-10) << what;
      EXPECT_EQ(report.links, 2);
      EXPECT_EQ(report.modes, static_cast<double>(modes));
      EXPECT_EQ(report.dimension, n);
      EXPECT_EQ(report.delay, delay);
    }
  }
}

// Without loss, a delay d makes the loop deterministic with every age d + 1: the radius is that
// one mode matrix's, and the real controllers, their messages d samples late, decay at it.
TEST(Loss, ADelayWithoutLossIsTheDelayedLoop) {
  const auto m = three_subsystems(11, 0.9, 0.6);
  const Tuning t =
      Tuning::uniform(m, {.horizon = dmpc::Horizon::make(10, 3), .move_weight = 0.1, .beta = 0.6});
  const Index Nu = t.horizon.control, K1 = 60, K2 = 560, W = 40;
  for (Scheme s : {Scheme::Distributed, Scheme::PlanningSet}) {
    const dmpc::DistributedMpc<double> plain(m, t, s);
    const double nominal = dmpc::check_stability(plain).spectral_radius;
    const auto links = dmpc::loss_links(plain);
    const double silent =
        dense_radius(dmpc::loss_mode_matrix(plain, std::vector<Index>(links.size(), Nu + 1)));
    // d = 1 has 81 modes here (1.5 s for DMPC's check in the release build): not under the
    // sanitizers, tens of times slower.
    const std::vector<Index> delays = dmpc_test::kSanitized ? std::vector<Index>{2, Nu, Nu + 5}
                                                            : std::vector<Index>{1, 2, Nu, Nu + 5};
    for (const Index d : delays) {
      const std::string what = std::string(dmpc::to_string(s)) + " delay " + std::to_string(d);
      dmpc::LossOptions o;
      o.delay = d;
      const auto r = dmpc::check_mean_square<double>(plain, 0.0, o);
      const double mode = dense_radius(
          dmpc::loss_mode_matrix(plain, std::vector<Index>(links.size(), std::min(d + 1, Nu + 1))));
      EXPECT_NEAR(r.spectral_radius, mode, 1e-9) << what;
      EXPECT_NEAR(r.mean_spectral_radius, mode, 1e-9) << what;
      EXPECT_EQ(r.modes, d >= Nu ? 1.0 : std::pow(double(Nu + 1 - d), double(links.size())));
      if (d >= Nu) {  // nothing usable ever arrives: the loop without messages, at any loss
        EXPECT_NEAR(r.spectral_radius, silent, 1e-9) << what;
        EXPECT_NEAR(dmpc::check_mean_square<double>(plain, 0.5, o).spectral_radius, silent, 1e-9)
            << what;
      }
      // The real controllers, every message d samples late and none lost: the growth rate of
      // the velocity-form state v(k) = (x(k) - x(k-1), y(k)), a part of z, from its energy over
      // a window of W samples at K1 and at K2 (the window averages out the rotation of the
      // dominant complex pair, which makes ||v(k)|| itself oscillate).
      auto ctl = delayed_controller(m, t, s, d, [](Index, Index, std::int64_t) { return false; });
      const Mat A = m.stacked_A(), B = m.stacked_B(), C = m.stacked_C();
      Vec x = Vec::Ones(m.total_states()), u(m.total_inputs());
      ctl->reset(x, Vec::Zero(m.total_inputs()));
      const Mat ref = Mat::Zero(m.total_outputs(), t.horizon.prediction);
      auto velocity = [&](const Vec& xk, const Vec& xprev) {
        Vec v(xk.size() + C.rows());
        v << xk - xprev, C * xk;
        return v.norm();
      };
      double e1 = 0, e2 = 0;
      for (Index k = 1; k < K2 + W; ++k) {
        ctl->step(x, ref, u);
        const Vec next = A * x + B * u;
        const double v = velocity(next, x);  // ||v(k)||
        if (k >= K1 && k < K1 + W) e1 += v * v;
        if (k >= K2) e2 += v * v;
        x = next;
      }
      const double rate = std::pow(e2 / e1, 1.0 / (2.0 * double(K2 - K1)));
      EXPECT_NEAR(rate, r.spectral_radius, 5e-4) << what;
      if (d == 1) {
        EXPECT_GT(std::abs(r.spectral_radius - nominal), 0.005) << what;
      }
    }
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
  // With a delay of one sample too: max_loss is then the boundary of the delayed loop (DMPC's
  // delayed loop is unstable already without loss, so its max_loss is 0).
  for (const Index delay : {Index(0), Index(1)}) {
    for (Scheme s : {Scheme::Distributed, Scheme::PlanningSet}) {
      const std::string what = std::string(dmpc::to_string(s)) + " delay " + std::to_string(delay);
      const auto ctl = dmpc::make_controller(m, t, s);
      dmpc::LossOptions o;
      o.delay = delay;
      const auto r = dmpc::max_loss(*ctl, o);
      if (delay > 0 && !r.stable_without_loss) {
        EXPECT_EQ(r.max_loss, 0.0) << what;
        EXPECT_FALSE(dmpc::check_mean_square<double>(*ctl, 0.0, o).stable) << what;
        continue;
      }
      ASSERT_TRUE(r.stable_without_loss) << what;
      if (r.stable_at_total_loss) {
        EXPECT_EQ(r.max_loss, 1.0);
        EXPECT_TRUE(dmpc::check_mean_square<double>(*ctl, 1.0, o).stable) << what;
        continue;
      }
      EXPECT_GT(r.max_loss, 0.05) << what;
      EXPECT_TRUE(dmpc::check_mean_square<double>(*ctl, r.max_loss, o).stable) << what;
      EXPECT_FALSE(dmpc::check_mean_square<double>(*ctl, r.max_loss + 2e-4, o).stable) << what;
    }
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

// The Monte Carlo path with a delay: on this plant a one-sample delay moves DMPC's radius by
// far more than the 3 % tolerance, so a Monte Carlo that ignored it could not pass.
TEST(Loss, MonteCarloAgreesWithTheExactRadiusWithADelay) {
  const auto m = two_scalar(0.3);
  const Tuning t =
      Tuning::uniform(m, {.horizon = dmpc::Horizon::make(8, 3), .move_weight = 0.1, .beta = 0.5});
  const auto ctl = dmpc::make_controller(m, t, Scheme::Distributed);
  std::vector<double> exact;
  for (const Index delay : {Index(0), Index(1)}) {
    dmpc::LossOptions o;
    o.delay = delay;
    exact.push_back(dmpc::check_mean_square<double>(*ctl, 0.3, o).spectral_radius);
    o.method = dmpc::LossMethod::MonteCarlo;
    const auto mc = dmpc::check_mean_square<double>(*ctl, 0.3, o);
    EXPECT_EQ(mc.method, dmpc::LossMethod::MonteCarlo);
    EXPECT_NEAR(mc.spectral_radius, exact.back(), 0.03 * exact.back()) << "delay " << delay;
  }
  EXPECT_GT(std::abs(exact[1] - exact[0]), 0.1 * exact[0]);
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
  for (const Index delay : {Index(-1), dmpc::LossOptions::kMaxDelay + 1}) {
    dmpc::LossOptions bad;
    bad.delay = delay;
    EXPECT_EQ(field([&] { dmpc::check_mean_square<double>(d, 0.1, bad); }), "options.delay");
    EXPECT_EQ(field([&] { dmpc::max_loss(d, bad); }), "options.delay");
  }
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
  return dmpc::make_model(std::move(subs), 1.0);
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
