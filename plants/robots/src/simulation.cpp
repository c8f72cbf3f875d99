// Closed-loop multirobot simulation with one in-process exchange per sample (Algorithm 1).
#include <dmpc/plants/robots/tracking.hpp>

#include <chrono>
#include <cmath>
#include <limits>

namespace dmpc {
namespace plants {
namespace robots {

RunResult simulate(const Scenario& scenario, const ControllerSettings& settings, Scheme scheme,
                   const RadioSettings& radio, const SolveObserver& observer) {
  validate_scheme(scheme);
  scenario.validate();
  settings.validate();
  radio.validate();
  const Index N = scenario.robots(), T = scenario.steps;
  const double Ts = scenario.Ts;
  const double q = settings.standoff_weight, r = settings.move_weight,
               Rs = settings.standoff_radius;
  const double ds2 = settings.safety_distance * settings.safety_distance;

  std::vector<LocalController> ctl;
  ctl.reserve(static_cast<size_t>(N));
  for (Index i = 0; i < N; ++i) ctl.emplace_back(i, scenario, settings, scheme);

  RunResult res;
  res.scheme = scheme;
  res.robots = N;
  res.steps = T;
  res.positions.setZero(T + 1, 2 * N);
  res.velocities.setZero(T, 2 * N);
  res.target.setZero(T + 1, 4);
  res.numbers_sent.setZero(T, N);
  res.energy_per_sample.setZero(T);
  res.solve_time.setZero(T, N);
  res.iterations.setZero(T, N);
  res.evaluations.setZero(T, N);
  res.final_standoff_error.setZero(N);

  std::vector<Vec2> P(scenario.robot_start), v_prev(static_cast<size_t>(N), Vec2::Zero());
  Vec4 xt;
  xt << scenario.target_start, scenario.target_velocity;
  Inbox<double> inbox(static_cast<size_t>(N));  // sample -1: nothing received yet

  double min_pair = std::numeric_limits<double>::infinity();
  auto record = [&](Index k) {
    for (Index i = 0; i < N; ++i)
      res.positions.row(k).segment<2>(2 * i) = P[static_cast<size_t>(i)].transpose();
    res.target.row(k) = xt.transpose();
    for (Index i = 0; i < N; ++i)
      for (Index j = i + 1; j < N; ++j)
        min_pair = std::min(min_pair,
                            (P[static_cast<size_t>(i)] - P[static_cast<size_t>(j)]).norm());
  };
  record(0);

  using Clock = std::chrono::steady_clock;
  for (Index k = 0; k < T; ++k) {
    // Every robot solves with what it received at k-1 (step 4-6 of Algorithm 1).
    for (Index i = 0; i < N; ++i) {
      const auto t0 = Clock::now();
      const SolveInfo& info = ctl[static_cast<size_t>(i)].step(k, P[static_cast<size_t>(i)], xt,
                                                               inbox);
      const auto t1 = Clock::now();
      res.solve_time(k, i) = std::chrono::duration<double>(t1 - t0).count();
      res.iterations(k, i) = static_cast<double>(info.fgm.iterations);
      res.evaluations(k, i) = static_cast<double>(info.fgm.evaluations);
      switch (info.fgm.status) {
        case FgmStatus::Converged: ++res.converged; break;
        case FgmStatus::IterationLimit: ++res.iteration_limit; break;
        case FgmStatus::NumericalFailure: ++res.numerical_failure; break;
      }
      if (observer) observer(k, i, ctl[static_cast<size_t>(i)], info);
    }
    // The exchange: each broadcast reaches the N-1 others; energy at today's distances (eq. 39).
    for (Index i = 0; i < N; ++i) {
      const Message<double>& m = ctl[static_cast<size_t>(i)].message();
      res.numbers_sent(k, i) = static_cast<double>(m.numbers());
      const double bits = static_cast<double>(m.numbers() * radio.bits_per_number);
      res.energy_per_sample[k] += broadcast_energy(radio, P, i, bits);
      inbox[static_cast<size_t>(i)] = m;
    }
    // Apply v_i(k) (step 7) and move the target (eqs. 35-37).
    for (Index i = 0; i < N; ++i) {
      const size_t is = static_cast<size_t>(i);
      const Vec2 v = ctl[is].velocity();
      res.velocities.row(k).segment<2>(2 * i) = v.transpose();
      res.performance_index += r * (v - v_prev[is]).squaredNorm();
      v_prev[is] = v;
      P[is] = robot_step(P[is], v, Ts);
    }
    xt = target_step(xt, Ts);
    record(k + 1);
    // Realised stage cost at k+1: stand-off (eq. 38) per robot, collision penalty per pair.
    for (Index i = 0; i < N; ++i) {
      const double err = (P[static_cast<size_t>(i)] - xt.head<2>()).norm() - Rs;
      res.performance_index += q * err * err;
      for (Index j = i + 1; j < N; ++j) {
        const double s2 = (P[static_cast<size_t>(i)] - P[static_cast<size_t>(j)]).squaredNorm();
        if (s2 < ds2)
          res.collision_cost += settings.collision_weight * (1 - s2 / ds2) * (1 - s2 / ds2);
      }
    }
  }
  res.energy_total = res.energy_per_sample.sum();
  res.min_pair_distance = min_pair;
  for (Index i = 0; i < N; ++i)
    res.final_standoff_error[i] = (P[static_cast<size_t>(i)] - xt.head<2>()).norm() - Rs;
  return res;
}

}  // namespace robots
}  // namespace plants
}  // namespace dmpc
