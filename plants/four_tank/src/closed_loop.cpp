// The four-tank closed loop (paper section 5.1), see closed_loop.hpp.
#include <dmpc/plants/four_tank/closed_loop.hpp>

#include <algorithm>
#include <chrono>
#include <cmath>
#include <exception>
#include <limits>
#include <random>

namespace dmpc {
namespace plants {
namespace four_tank {

Eigen::Vector4d controller_state(const OperatingPoint& op, const Levels& h_m) {
  return states_to_subsystem_order(h_m - op.h);
}

Eigen::Vector2d controller_reference(const OperatingPoint& op, double t_seconds) {
  // Outputs y_i = x_i = h_i - h_i^0 of the lower tanks (h1, h2).
  return setpoint(t_seconds) - op.h.head<2>();
}

Flows plant_flows(const OperatingPoint& op, const Eigen::Vector2d& u_subsystem, Pairing pairing) {
  return op.q + inputs_to_plant_order(u_subsystem, pairing);
}

std::vector<Bounds<double>> pump_bounds(const OperatingPoint& op, const FourTankLimits& limits,
                                        Pairing pairing) {
  std::vector<Bounds<double>> b(2);
  const Flows qmax = limits.q_max();
  for (int i = 0; i < 2; ++i) {
    const int pump = owned_pump(i, pairing);
    b[static_cast<size_t>(i)].u_min = Vector<double>::Constant(1, limits.q_min - op.q(pump));
    b[static_cast<size_t>(i)].u_max = Vector<double>::Constant(1, qmax(pump) - op.q(pump));
  }
  return b;
}

Tuning<double> make_tuning(const CoupledModel<double>& model, const TuningOptions& o,
                           const FourTankParameters& p) {
  UniformTuning<double> spec;
  spec.horizon = Horizon::make(o.np, o.nu);
  spec.output_weight = o.q;
  spec.move_weight = o.r;
  spec.beta = o.beta;
  auto t = Tuning<double>::uniform(model, spec);
  t.terminal_cost = o.terminal_cost;
  if (o.pump_limits) {
    o.limits.validate();
    t.bounds = pump_bounds(operating_point(p), o.limits, o.pairing);
    t.constraint_handling = o.constraint_handling;
  }
  return t;
}

void ClosedLoopOptions::validate() const {
  parameters.validate();
  simulator.validate();
  if (!(std::isfinite(Ts_seconds) && Ts_seconds > 0.0))
    throw InvalidArgument("Ts_seconds", "must be a finite sample time > 0 s");
  if (samples < 1) throw InvalidArgument("samples", "must be >= 1, is " + std::to_string(samples));
  if (!(std::isfinite(noise_std_m) && noise_std_m >= 0.0))
    throw InvalidArgument("noise_std_m", "must be finite and >= 0 m");
  if (pump_loss.pump != 0 && pump_loss.pump != 1)
    throw InvalidArgument("pump_loss.pump", "must be 0 (q_a) or 1 (q_b)");
  if (!(std::isfinite(pump_loss.fraction) && pump_loss.fraction >= 0.0 && pump_loss.fraction < 1.0))
    throw InvalidArgument("pump_loss.fraction", "must be in [0, 1)");
  if (!std::isfinite(pump_loss.from_s)) throw InvalidArgument("pump_loss.from_s", "must be finite");
}

ClosedLoopResult run_closed_loop(Controller<double>& c, const ClosedLoopOptions& o) {
  o.validate();
  const CoupledModel<double>& model = c.model();
  if (model.total_states() != 4 || model.total_inputs() != 2 || model.total_outputs() != 2)
    throw InvalidArgument("controller",
                          "is not built on the four-tank model (4 states, 2 inputs, "
                          "2 outputs)");
  const double Ts = o.Ts_seconds;
  const FourTankLimits& lim = o.simulator.limits;
  const OperatingPoint op = operating_point(o.parameters);
  FourTankSimulator plant(o.parameters, op.h, o.simulator);
  // At rest at the operating point: x(-1) = 0, u(-1) = 0 (q = q0).
  c.reset(Vector<double>::Zero(4), Vector<double>::Zero(2));
  const Index np = c.tuning().horizon.prediction;
  Matrix<double> ref(2, np);
  Vector<double> x(4), u(2);
  Flows q_prev = op.q;
  Eigen::Vector2d u_prev = Eigen::Vector2d::Zero();
  const Flows qmax = lim.q_max();
  // Output feedback: copies of the estimators, checked against the controller's model.
  std::vector<LocalEstimator<double>> est = o.estimators;
  const bool feedback = o.output_feedback();
  const bool centralized = est.size() == 1 && est[0].states() == 4;
  if (!est.empty()) {
    if (!centralized && static_cast<Index>(est.size()) != model.subsystems())
      throw InvalidArgument("estimators", "give one per subsystem or one centralized estimator");
    for (size_t q = 0; q < est.size(); ++q) {
      const Index id = centralized ? 0 : static_cast<Index>(q);
      const Index ny = centralized ? 2 : model.outputs(id);
      if (est[q].id() != id || est[q].measurements() != ny ||
          est[q].states() != (centralized ? 4 : model.states(id)))
        throw InvalidArgument("estimators",
                              "must measure every output of the controller's model (h1, h2)");
    }
  }
  // The neighbours' inputs from the messages: one tracker and inbox per local estimator.
  std::vector<NeighbourInputs<double>> trackers;
  std::vector<Inbox<double>> inboxes;
  if (o.neighbour_inputs_from_messages && !est.empty() && !centralized) {
    if (c.scheme() == Scheme::Centralized)
      throw InvalidArgument("neighbour_inputs_from_messages", "CMPC sends no messages");
    for (const auto& e : est) {
      trackers.push_back(NeighbourInputs<double>::make(model, e.id(), c.tuning(), c.scheme()));
      Inbox<double> inbox(trackers.back().neighbours().size());
      for (size_t n = 0; n < inbox.size(); ++n) inbox[n].sender = trackers.back().neighbours()[n];
      inboxes.push_back(std::move(inbox));
    }
  }
  std::mt19937_64 noise_gen(o.noise_seed);
  std::normal_distribution<double> noise(0.0, o.noise_std_m > 0 ? o.noise_std_m : 1.0);
  Vector<double> ym(2), shift(2);

  ClosedLoopResult res;
  res.samples.reserve(static_cast<size_t>(o.samples) + 1);
  long k = 0, done = 0;  // done: samples whose plant step completed
  try {
    for (; k < o.samples; ++k) {
      const double t = Ts * static_cast<double>(k);
      const Levels h = plant.levels();
      Levels h_meas = h;  // what the sensors read
      if (o.noise_std_m > 0)
        for (int i = 0; i < (est.empty() ? 4 : 2); ++i) h_meas(i) += noise(noise_gen);
      shift.setZero();
      if (est.empty()) {
        x = controller_state(op, h_meas);
      } else {
        // y(k) = (h1, h2) - h0 measured; u(k-1) in subsystem order (0 at k = 0: at rest).
        ym(0) = h_meas(0) - op.h(0);
        ym(1) = h_meas(1) - op.h(1);
        Index yo = 0;
        for (size_t q = 0; q < est.size(); ++q) {
          auto& e = est[q];
          const Index xo = centralized ? 0 : model.state_offset(e.id());
          const Index ny = e.measurements();
          if (trackers.empty()) {
            e.update_from_plant(ym.segment(yo, ny), u_prev);
          } else {  // the messages of k-1 (every one arrives in this driver)
            auto& inbox = inboxes[q];
            if (k > 0)
              for (size_t n = 0; n < inbox.size(); ++n)
                inbox[n] = c.last_messages()[static_cast<size_t>(inbox[n].sender)];
            e.update(ym.segment(yo, ny),
                     u_prev.segment(model.input_offset(e.id()), model.inputs(e.id())),
                     trackers[q].update(inbox));
          }
          x.segment(xo, e.states()) = e.state();
          shift.segment(yo, ny) += e.disturbance_model().Cd * e.disturbance();
          yo += ny;
        }
      }
      // Column l is r(k+l+1) with preview, else every column is r(k+1) (conventions section 6).
      for (Index l = 0; l < np; ++l) {
        const double t_ref = Ts * static_cast<double>(k + 1 + (o.preview ? l : 0));
        const Eigen::Vector2d r = controller_reference(op, t_ref);
        ref(0, l) = r(0) - shift(0);
        ref(1, l) = r(1) - shift(1);
      }
      const auto t0 = std::chrono::steady_clock::now();
      c.step(x, ref, u);
      const auto t1 = std::chrono::steady_clock::now();
      ClosedLoopSample s;
      s.k = k;
      s.t_seconds = t;
      s.h_m = h;
      s.u = Eigen::Vector2d(u(0), u(1));
      s.q_m3_per_h = plant_flows(op, s.u, o.pairing);
      s.r_m = setpoint(t);
      s.dq_m3_per_h = s.q_m3_per_h - q_prev;
      s.step_us = std::chrono::duration<double, std::micro>(t1 - t0).count();
      s.q_delivered_m3_per_h = s.q_m3_per_h;
      if (o.pump_loss.fraction > 0 && t >= o.pump_loss.from_s)
        s.q_delivered_m3_per_h(o.pump_loss.pump) *= 1.0 - o.pump_loss.fraction;
      if (feedback) {
        s.h_hat_m = op.h + states_to_plant_order(Eigen::Vector4d(x(0), x(1), x(2), x(3)));
        std::vector<double> d;
        for (const auto& e : est)
          for (Index q = 0; q < e.disturbances(); ++q) d.push_back(e.disturbance()(q));
        s.d_hat = Eigen::Map<Vector<double>>(d.data(), static_cast<Index>(d.size()));
      } else {
        s.h_hat_m = h;
      }
      s.y_m = h_meas.head<2>();
      for (const auto& rep : c.last_reports()) ++res.status_counts[rep.status];
      for (const auto& m : c.last_messages()) s.numbers_sent += static_cast<long>(m.numbers());
      for (int j = 0; j < 2; ++j)
        res.max_bound_violation = std::max(
            {res.max_bound_violation, lim.q_min - s.q_m3_per_h(j), s.q_m3_per_h(j) - qmax(j)});
      res.samples.push_back(s);
      q_prev = s.q_m3_per_h;
      u_prev = s.u;
      plant.step(s.q_delivered_m3_per_h, Ts);
      done = k + 1;
      if (o.on_sample) o.on_sample(res.samples.back(), c);
    }
  } catch (const std::exception& e) {
    res.completed = false;
    res.error = "at sample " + std::to_string(k) + ": " + e.what();
  }
  // The state the plant was left in: after the last completed step.
  ClosedLoopSample last;
  last.k = done;
  last.t_seconds = Ts * static_cast<double>(done);
  last.h_m = plant.levels();
  last.q_m3_per_h = q_prev;
  last.u = u_prev;
  last.r_m = setpoint(last.t_seconds);
  last.step_us = std::numeric_limits<double>::quiet_NaN();
  last.y_m = last.h_m.head<2>();
  last.h_hat_m = res.samples.empty() ? last.h_m : res.samples.back().h_hat_m;
  last.d_hat = res.samples.empty() ? Vector<double>() : res.samples.back().d_hat;
  last.q_delivered_m3_per_h = res.samples.empty() ? q_prev
                                                  : res.samples.back().q_delivered_m3_per_h;
  res.samples.push_back(last);
  res.flow_violation_steps = plant.flow_violation_steps();
  res.level_violation_steps = plant.level_violation_steps();
  res.cvode_steps = plant.cvode_steps();
  // Against the set-points at the sampling instants k = 1..K (k = 0 is the operating point).
  for (size_t i = 1; i < res.samples.size(); ++i) {
    const ClosedLoopSample& w = res.samples[i];
    const double e1 = w.h_m(0) - w.r_m(0), e2 = w.h_m(1) - w.r_m(1);
    res.iae += (std::abs(e1) + std::abs(e2)) * Ts;
    res.ise += (e1 * e1 + e2 * e2) * Ts;
  }
  return res;
}

}  // namespace four_tank
}  // namespace plants
}  // namespace dmpc
