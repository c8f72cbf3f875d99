// The four-tank closed loop of the paper's section 5.1: one driver for every program that runs
// a controller on the nonlinear plant (the `four_tank` example, the in-process run of
// `four_tank_distributed`, the closed-loop tests and `bench_four_tank`). Binding readings:
// docs/conventions.md section 6.
//
// The controllers work in deviation variables (eq. 30) in subsystem order: state
// x = (x1, x3 | x2, x4) with x = h - h0, output reference r - (h1^0, h2^0), input u = q - q0 of
// the pump each subsystem owns (Pairing). The maps below convert between the plant and them.
// Units: times in SECONDS, levels in m, flows in m^3/h.
#pragma once

#include <dmpc/control/controller.hpp>
#include <dmpc/estimation/estimator.hpp>
#include <dmpc/estimation/neighbour_inputs.hpp>
#include <dmpc/plants/four_tank/plant.hpp>

#include <cstdint>
#include <functional>
#include <map>
#include <string>
#include <vector>

namespace dmpc {
namespace plants {
namespace four_tank {

// ---------------------------------------------------------------------------------------------
// Between the plant and the controllers

/// The controllers' state x = h - h0 in subsystem order (x1, x3, x2, x4) [m].
Eigen::Vector4d controller_state(const OperatingPoint& op, const Levels& h_m);
/// The controllers' output reference at t_seconds: setpoint(t) - (h1^0, h2^0) [m].
Eigen::Vector2d controller_reference(const OperatingPoint& op, double t_seconds);
/// The flows for a controller output u (subsystem order, deviation): q0 + u in plant order
/// [m^3/h].
Flows plant_flows(const OperatingPoint& op, const Eigen::Vector2d& u_subsystem, Pairing pairing);

/// The pump range as hard input bounds of each subsystem, in the controllers' units:
/// q_min - q0 <= u_i <= q_max - q0 for the pump subsystem i owns (conventions sections 5, 6).
std::vector<Bounds<double>> pump_bounds(const OperatingPoint& op, const FourTankLimits& limits,
                                        Pairing pairing);

// ---------------------------------------------------------------------------------------------
// Tuning

/// A four-tank tuning; the defaults are the paper's section 5.1.2 as printed, with the pump
/// limits as exact hard bounds.
struct TuningOptions {
  Pairing pairing = Pairing::QaToSubsystem1;  ///< must be the pairing of the model
  Index np = 15;                              ///< prediction horizon [samples]
  Index nu = 4;                               ///< control horizon [samples], <= np
  double q = 1.0;                             ///< Q_i of (11a), per step [1/m^2]
  double r = 0.01;                            ///< R_i of (11a), per step [1/(m^3/h)^2]
  double beta = 0.1;                          ///< CP-DMPC planning-set parameter (eq. 13)
  /// None (the paper's cost) or Riccati.
  TerminalCost terminal_cost = TerminalCost::None;
  /// Pump limits as hard bounds on every local problem (false: unconstrained).
  bool pump_limits = true;
  /// How they are met: Exact (the constrained problem) or Saturate (clip; not a constrained MPC).
  ConstraintHandling constraint_handling = ConstraintHandling::Exact;
  FourTankLimits limits{};  ///< the pump range used for the bounds
};

/// Tuning::uniform(model, UniformTuning{horizon {np, nu}, output_weight q, move_weight r,
/// beta}) with the terminal cost and, if asked, the pump
/// bounds of options.limits around the operating point of `p`. Validates the horizons.
Tuning<double> make_tuning(const CoupledModel<double>& model, const TuningOptions& options,
                           const FourTankParameters& p = {});

// ---------------------------------------------------------------------------------------------
// The closed loop

/// One sampling instant t = k Ts.
struct ClosedLoopSample {
  /// The sample index k.
  long k = 0;
  /// t = k Ts [s].
  double t_seconds = 0;
  Levels h_m = Levels::Zero();                  ///< measured levels at t
  Flows q_m3_per_h = Flows::Zero();             ///< flows applied over (t, t + Ts]
  Eigen::Vector2d u = Eigen::Vector2d::Zero();  ///< controller output (subsystem order, deviation)
  Eigen::Vector2d r_m = Eigen::Vector2d::Zero();  ///< set-point at t (setpoint(t)) [m]
  Flows dq_m3_per_h = Flows::Zero();              ///< q(k) - q(k-1), q(-1) = q0
  double step_us = 0;     ///< wall time of Controller::step [us] (steady_clock)
  long numbers_sent = 0;  ///< numbers in the messages of this sample
  // Output feedback (ClosedLoopOptions::output_feedback()); otherwise h_hat_m = h_m, the rest
  // as initialised.
  /// The levels the controller was given [m] (plant order): the measured ones (with noise)
  /// without estimators, the estimates x^(k|k) + h0 with them.
  Levels h_hat_m = Levels::Zero();
  /// The measured (h1, h2) [m], noise included.
  Eigen::Vector2d y_m = Eigen::Vector2d::Zero();
  /// The estimators' disturbance estimates d^(k|k), stacked in estimator order (empty without
  /// a disturbance model or estimators); an output disturbance is in m.
  Vector<double> d_hat;
  /// The flows the pumps delivered over (t, t + Ts] [m^3/h]: q_m3_per_h after the pump loss.
  Flows q_delivered_m3_per_h = Flows::Zero();
};

/// A loss of one pump's gain from a given time: the pump delivers (1 - fraction) of the flow
/// asked for (a disturbance the controllers' model does not know).
struct PumpLoss {
  int pump = 0;         ///< 0 = q_a, 1 = q_b
  double fraction = 0;  ///< in [0, 1); 0: no loss
  double from_s = 0;    ///< the loss acts on every interval starting at t >= from_s [s]
};

/// What the driver needs besides the controller. Defaults: the paper's scenario (Table 2,
/// Ts = 5 s, 6000 s, no preview).
struct ClosedLoopOptions {
  /// The plant's parameters (Table 2 by default).
  FourTankParameters parameters{};
  /// CVODE settings, and the rig limits the simulator counts violations against (also used
  /// for ClosedLoopResult::max_bound_violation).
  SimulatorSettings simulator{};
  Pairing pairing = Pairing::QaToSubsystem1;  ///< must be the pairing of the controller's model
  double Ts_seconds = 5.0;                    ///< sampling time [s], > 0
  long samples = 1200;                        ///< K samples k = 0..K-1, >= 1
  /// false (default): at sample k every controller holds r(k+1) over its horizon; true: column
  /// l of the reference is r(k+l+1) (the schedule is previewed).
  bool preview = false;
  /// Called after each sample k (the plant has been stepped), with its record and the
  /// controller (its last messages and reports are those of sample k). May be empty.
  std::function<void(const ClosedLoopSample&, const Controller<double>&)> on_sample;
  /// Output feedback. Empty (default): the controller is given the four measured levels.
  /// Otherwise the estimators of the controller's model (one per subsystem, or one centralized,
  /// as check_stability(controller, estimators) takes them), each measuring its outputs
  /// (h1, h2); the driver updates copies of them at each sample with the measured outputs and
  /// the controller's input of k-1, gives the controller the estimate and the reference
  /// shifted by the estimated disturbance, r - C_d d^.
  std::vector<LocalEstimator<double>> estimators;
  /// With local estimators: each takes its neighbours' inputs u_j(k-1) from the messages its
  /// controller received (NeighbourInputs: the first moves of the plans) instead of from the
  /// plant's applied inputs (issue 14, part 1). Every message arrives here, so both give the
  /// same inputs; the option shows the wiring a deployment without access to the neighbours'
  /// actuators uses.
  bool neighbour_inputs_from_messages = false;
  /// Standard deviation of white Gaussian noise on every measured level [m] (0: none), drawn
  /// from std::mt19937_64 seeded with noise_seed (reproducible with the same standard library).
  double noise_std_m = 0;
  std::uint64_t noise_seed = 1;  ///< seed of the measurement noise
  PumpLoss pump_loss{};          ///< a pump-gain loss (fraction 0: none)
  /// True when any of the three above is used (the records then carry h_hat_m, d_hat and
  /// the delivered flows).
  bool output_feedback() const {
    return !estimators.empty() || noise_std_m > 0 || pump_loss.fraction > 0;
  }
  /// Throws InvalidArgument naming "Ts_seconds", "samples", "noise_std_m", "pump_loss.pump",
  /// "pump_loss.fraction", "pump_loss.from_s", or the field of parameters or simulator (as
  /// FourTankParameters::validate and SimulatorSettings::validate name them).
  void validate() const;
};

/// What run_closed_loop recorded, with the error sums and counts of the run.
struct ClosedLoopResult {
  /// Samples 0..K-1, then one more record at t = K Ts (or at the sample that failed) with the
  /// final levels, the last flows and input held, a zero move, step_us NaN, nothing sent.
  std::vector<ClosedLoopSample> samples;
  std::map<StepStatus, long> status_counts;  ///< local problems per status (absent: none)
  double max_bound_violation =
      0;                          ///< largest excess of an applied flow over the pump range [m^3/h]
  long flow_violation_steps = 0;  ///< the simulator's counts (SimulatorSettings::limits)
  /// Steps whose levels left the rig's range (SimulatorSettings::limits).
  long level_violation_steps = 0;
  /// CVODE's internal steps over the run.
  long cvode_steps = 0;
  /// sum_{k=1..K} (|h1 - r1| + |h2 - r2|) Ts over the records after the first [m s], and the
  /// same with squares [m^2 s] (levels and set-points at the sampling instants).
  /// @{
  /// IAE [m s] and ISE [m^2 s], see above.
  double iae = 0, ise = 0;
  /// @}
  bool completed = true;  ///< false: an exception stopped the run (`error` says where and why)
  /// The exception's message and the sample it stopped at; empty when completed.
  std::string error;

  /// status_counts[s], 0 when absent.
  long status_count(StepStatus s) const {
    const auto it = status_counts.find(s);
    return it == status_counts.end() ? 0 : it->second;
  }
};

/// Runs `controller` on the nonlinear plant: starts at the operating point with q = q0 and the
/// controller reset to rest (x(-1) = 0, u(-1) = 0); at each sample measures the levels, steps
/// the controller (timed), applies q0 + u over Ts. With options.estimators, it measures h1 and
/// h2 only and updates the estimators (not timed) before the step; their prior is the operating
/// point. Throws InvalidArgument("estimators") when they do not fit the controller's model. The
/// controller must be built on the two-subsystem model of options.pairing (or CMPC on it). An
/// exception from the controller, the plant or on_sample ends the run: it is reported in the
/// result, not thrown. Throws InvalidArgument only for bad options (before anything runs).
ClosedLoopResult run_closed_loop(Controller<double>& controller, const ClosedLoopOptions& options);

}  // namespace four_tank
}  // namespace plants
}  // namespace dmpc
