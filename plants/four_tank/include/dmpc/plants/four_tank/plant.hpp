// The four-tank plant of the paper's section 5.1: nonlinear model (eq. 29), operating point,
// linearisation (eqs. 30-32), split into two input-coupled subsystems (eqs. 33-34), a CVODE
// simulator, the rig's limits and the set-point schedule. Binding readings: docs/conventions.md
// section 6.
//
// Units. Inside the ODE time is in hours (g = 9.8 * 3600^2 m/h^2), levels in m, flows in m^3/h,
// so dh/dt is in m/h and every continuous-time matrix is "per hour". Sample times and simulation
// times at the API are in SECONDS (the unit the paper and the closed loop use) and are converted
// to hours inside. Every argument and field names its unit.
//
// Index order ("plant order"): levels h = (h1, h2, h3, h4), flows q = (q_a, q_b).
#pragma once

#include <dmpc/model/subsystem.hpp>

#include <Eigen/Core>

#include <array>
#include <memory>
#include <optional>
#include <stdexcept>
#include <string>

namespace dmpc {
/// The plant modules built on the core (paper section 5).
namespace plants {
/// The four-tank process of the paper's section 5.1: the nonlinear plant on CVODE, its
/// linearisation and the closed-loop driver (target dmpc::plants).
namespace four_tank {

using Levels = Eigen::Vector4d;  ///< (h1, h2, h3, h4) [m]
using Flows = Eigen::Vector2d;   ///< (q_a, q_b) [m^3/h]

/// Physical parameters, defaults from the paper's Table 2.
struct FourTankParameters {
  double a1 = 1.31e-4;               ///< outlet (discharge) area of tank 1 [m^2]
  double a2 = 1.51e-4;               ///< outlet area of tank 2 [m^2]
  double a3 = 9.27e-5;               ///< outlet area of tank 3 [m^2]
  double a4 = 8.82e-5;               ///< outlet area of tank 4 [m^2]
  double S = 0.06;                   ///< cross-section of every tank [m^2]
  double gamma_a = 0.3;              ///< share of q_a to tank 1 (rest to tank 4) [-], in (0, 1)
  double gamma_b = 0.4;              ///< share of q_b to tank 2 (rest to tank 3) [-], in (0, 1)
  double g = 9.8 * 3600.0 * 3600.0;  ///< gravity [m/h^2]
  double qa0 = 1.63;                 ///< pump a flow at the operating point [m^3/h]
  double qb0 = 2.00;                 ///< pump b flow at the operating point [m^3/h]

  /// Outlet areas (a1, a2, a3, a4) [m^2].
  Eigen::Vector4d outlet_areas() const { return {a1, a2, a3, a4}; }
  /// Throws dmpc::InvalidArgument naming the field (e.g. "a3", "gamma_b") when a value is not
  /// finite, an area, g or an operating flow is not > 0, or a valve ratio is outside (0, 1).
  void validate() const;
};

/// Physical limits of the rig (HD-MPC benchmark), conventions section 6. Data only: the plant
/// does not enforce them (the controllers must); the simulator reports violations.
struct FourTankLimits {
  double qa_max = 3.26;             ///< [m^3/h]
  double qb_max = 4.0;              ///< [m^3/h]
  double q_min = 0.0;               ///< both pumps [m^3/h]
  double level_min = 0.2;           ///< every tank [m]
  double level_max_tanks12 = 1.36;  ///< tanks 1 and 2 [m]
  double level_max_tanks34 = 1.30;  ///< tanks 3 and 4 [m]

  Flows q_max() const { return {qa_max, qb_max}; }  ///< (q_a, q_b) [m^3/h]
  Levels level_max() const {                        ///< (h1..h4) [m]
    return {level_max_tanks12, level_max_tanks12, level_max_tanks34, level_max_tanks34};
  }
  /// Throws InvalidArgument naming the field when a bound is not finite or min > max.
  void validate() const;
};

/// Which limits a flow/level pair violates (true = outside the rig's range).
struct LimitViolations {
  std::array<bool, 2> flow{};   ///< q_a, q_b outside [q_min, q_max]
  std::array<bool, 4> level{};  ///< h_i outside [level_min, level_max_i]
  /// A flow is outside its range.
  bool any_flow() const { return flow[0] || flow[1]; }
  /// A level is outside its range.
  bool any_level() const { return level[0] || level[1] || level[2] || level[3]; }
  /// A flow or a level is outside its range.
  bool any() const { return any_flow() || any_level(); }
};
/// Which of `limits` the levels h_m [m] and the flows q_m3_per_h [m^3/h] violate.
LimitViolations check_limits(const FourTankLimits& limits, const Levels& h_m,
                             const Flows& q_m3_per_h);

// ---------------------------------------------------------------------------------------------
// Nonlinear model, eq. (29)

/// dh/dt [m/h] of eq. (29) at levels h [m] and flows q [m^3/h].
/// Levels at or below zero are allowed: the outflow uses sqrt(2 g max(h_i, 0)), so an empty (or,
/// by integration error, slightly negative) tank has no outflow, as in the physical rig where a
/// level cannot be negative. Inputs are not validated (hot path of the integrator).
Levels rhs(const FourTankParameters& p, const Levels& h_m, const Flows& q_m3_per_h);

/// The operating point (h^0, q^0) of eq. (30).
struct OperatingPoint {
  Levels h;  ///< [m]
  Flows q;   ///< [m^3/h]
};

/// The exact steady state for q = (qa0, qb0), from the Torricelli balances of eq. (29) set to
/// zero: a_i sqrt(2 g h_i) = inflow_i, solved in the order tank 3, tank 4, tank 1, tank 2.
/// Validates p.
OperatingPoint operating_point(const FourTankParameters& p);

/// Partial derivatives of rhs: A = d rhs/dh [1/h], B = d rhs/dq [(m/h)/(m^3/h) = 1/m^2].
struct Jacobian {
  /// d rhs/dh [1/h].
  Eigen::Matrix4d A;
  /// d rhs/dq [1/m^2].
  Eigen::Matrix<double, 4, 2> B;
};

/// Analytic Jacobian of eq. (29) at any point with every level h_i > 0 (the outflow
/// -(a_i/S) sqrt(2 g h_i) has slope -(a_i/S) sqrt(g / (2 h_i)), unbounded as h_i -> 0, so a
/// linearisation at an empty tank does not exist: throws InvalidArgument("h[i]") there, and for
/// non-finite arguments). B does not depend on the point.
Jacobian jacobian(const FourTankParameters& p, const Levels& h_m, const Flows& q_m3_per_h);

/// Corrected time constants tau_i = (S / a_i) sqrt(2 h_i^0 / g) at the operating point, in HOURS
/// (the paper's eq. (32) prints sqrt(2 h g), which is not even a time). -1/tau_i = A_c(i, i).
Eigen::Vector4d time_constants_hours(const FourTankParameters& p);

/// Continuous-time linear model of eqs. (31)-(32) in the deviation variables of eq. (30),
/// x = h - h^0 [m], u = q - q^0 [m^3/h], y = (x1, x2), time in hours:
/// A [1/h] (4x4), B [(m/h)/(m^3/h) = 1/m^2] (4x2), C [-] (2x4).
struct LinearModel {
  /// A of eqs. (31)-(32) [1/h] (4x4).
  dmpc::Matrix<double> A;
  /// B of eqs. (31)-(32) [1/m^2] (4x2).
  dmpc::Matrix<double> B;
  /// C: y = (x1, x2) (2x4).
  dmpc::Matrix<double> C;
};
/// Linearises eq. (29) at the operating point of p (eqs. 30-32, corrected time constants).
LinearModel linearize(const FourTankParameters& p);

/// The real transmission zero of the linear model in the right half plane, in 1/h, or none.
/// The model's 2x2 transfer matrix from (q_a, q_b) to (h1, h2) has
/// det G(s) = c (gamma_a gamma_b - (1 - gamma_a)(1 - gamma_b) / ((1 + s tau_3)(1 + s tau_4)))
/// / ((1 + s tau_1)(1 + s tau_2)), so its zeros solve (1 + s tau_3)(1 + s tau_4) = eta with
/// eta = (1 - gamma_a)(1 - gamma_b) / (gamma_a gamma_b); one is positive exactly when
/// gamma_a + gamma_b < 1 (eta > 1), the non-minimum-phase rig (Johansson 2000). Such a zero
/// bounds how fast any loop can reject a disturbance at the outputs (about s0 / 2 of bandwidth,
/// Skogestad and Postlethwaite 2005, section 5.6); docs/estimation.md measures it.
std::optional<double> nonminimum_phase_zero_per_hour(const FourTankParameters& p);

// ---------------------------------------------------------------------------------------------
// Subsystems, eqs. (33)-(34)

/// Which pump the local controller of subsystem 1 (tanks 1 and 3, output h1) owns; subsystem 2
/// (tanks 2 and 4, output h2) owns the other one. The paper leaves this open.
enum class Pairing {
  QaToSubsystem1,  ///< u_1 = q_a acts on h1 via gamma_a/S; u_2 = q_b
  QbToSubsystem1,  ///< u_1 = q_b acts on h3 via (1-gamma_b)/S (and h1 only through tank 3)
};
/// "QaToSubsystem1" or "QbToSubsystem1".
const char* to_string(Pairing pairing);

/// @{
/// Subsystem order of the stacked vectors of a CoupledModel built here:
/// states (x1, x3 | x2, x4), inputs (u_1 | u_2) = pump owned by subsystem 1 | subsystem 2,
/// outputs (y1 | y2) = (x1 | x2) (the same as plant order).
Eigen::Vector4d states_to_subsystem_order(const Eigen::Vector4d& plant_order);
Eigen::Vector4d states_to_plant_order(const Eigen::Vector4d& subsystem_order);
Eigen::Vector2d inputs_to_subsystem_order(const Eigen::Vector2d& plant_order, Pairing pairing);
Eigen::Vector2d inputs_to_plant_order(const Eigen::Vector2d& subsystem_order, Pairing pairing);
/// @}
/// @{
/// Permutation matrices: x_subsystem = P_x x_plant (4x4), u_subsystem = P_u(pairing) u_plant (2x2).
dmpc::Matrix<double> state_permutation();
dmpc::Matrix<double> input_permutation(Pairing pairing);
/// @}
/// Plant index (0 = q_a, 1 = q_b) of the pump owned by subsystem i (0 or 1).
int owned_pump(int subsystem, Pairing pairing);

/// Eqs. (33)-(34) in continuous time (per hour), deviation variables: two subsystems with two
/// states and one output each, one owned input each, coupled through the other's input.
dmpc::CoupledModel<double> subsystem_model(const FourTankParameters& p, Pairing pairing);
/// The same, ZOH-discretised for a sample time Ts_seconds [s] (converted to hours inside).
dmpc::CoupledModel<double> subsystem_model_zoh(const FourTankParameters& p, Pairing pairing,
                                               double Ts_seconds);
/// @{
/// Centralized linear model, plant order (4 states, 2 inputs (q_a, q_b), 2 outputs), one
/// subsystem owning both inputs; continuous (per hour) and ZOH-discretised for Ts_seconds [s].
dmpc::CoupledModel<double> centralized_model(const FourTankParameters& p);
dmpc::CoupledModel<double> centralized_model_zoh(const FourTankParameters& p, double Ts_seconds);
/// @}

// ---------------------------------------------------------------------------------------------
// Set-points, conventions section 6

/// (r1, r2) [m] for h1, h2 at time t_seconds >= 0: 0.65/0.65 for t <= 1000 s, 0.30/0.30 for
/// 1000 < t <= 3000 s, 0.50/0.75 for t > 3000 s (a switch takes effect after its boundary; the
/// last value holds beyond 6000 s). Throws InvalidArgument("t_seconds") for t < 0 or NaN.
Eigen::Vector2d setpoint(double t_seconds);

// ---------------------------------------------------------------------------------------------
// Simulator

/// A failed CVODE integration (negative flag) or a non-finite state. The simulator that threw is
/// left as it was before the failed step (levels and time unchanged).
class IntegrationError : public std::runtime_error {
 public:
  /// what(), where the integrator stopped [s], its state there [m], CVODE's flag.
  IntegrationError(const std::string& what, double time_seconds, const Levels& state_m, int flag)
      : std::runtime_error(what), time_s_(time_seconds), state_(state_m), flag_(flag) {}
  /// Time at which the integrator stopped [s].
  double time_seconds() const noexcept { return time_s_; }
  /// The integrator's state there [m] (may be non-finite; never handed back by step()).
  const Levels& state() const noexcept { return state_; }
  /// CVODE return flag (negative), or the non-negative flag of a call that produced a
  /// non-finite state.
  int flag() const noexcept { return flag_; }

 private:
  double time_s_;
  Levels state_;
  int flag_;
};

/// CVODE's settings for FourTankSimulator, and the limits it counts violations against.
struct SimulatorSettings {
  double reltol = 1e-8;           ///< CVODE relative tolerance [-]
  double abstol_m = 1e-10;        ///< CVODE absolute tolerance on every level [m]
  long max_steps = 100000;        ///< CVODE internal steps allowed per step() call (>= 1)
  bool analytic_jacobian = true;  ///< CVodeSetJacFn with the analytic Jacobian (else CVODE's DQ)
  FourTankLimits limits{};        ///< what violations are reported against
  /// Throws InvalidArgument naming the field.
  void validate() const;
};

/// Integrates eq. (29) with CVODE (BDF, Newton, dense direct solver) one sampling interval at a
/// time, the flows held constant over the interval (ZOH). The integrator is re-initialised
/// (CVodeReInit) whenever the flows change or the state is reset; with unchanged flows it
/// continues with its step history.
///
/// Empty tanks: levels are clamped at zero only inside the right-hand side (sqrt(max(h, 0))),
/// the state itself is never modified. A tank whose inflow stops drains in finite time and then
/// stays empty; the integrated level may then sit slightly below zero, by the order of abstol_m
/// (the error control allows that much), and stays there until inflow resumes. The levels handed
/// back are the integrator's, not clamped. Pump limits are not enforced (the controllers are
/// responsible); steps with flows or levels outside `settings.limits` are counted and reported.
class FourTankSimulator {
 public:
  /// Starts at the operating point of p, t = 0 s.
  explicit FourTankSimulator(const FourTankParameters& p = {}, const SimulatorSettings& s = {});
  /// Starts at h_initial_m (finite, >= 0), t = 0 s.
  FourTankSimulator(const FourTankParameters& p, const Levels& h_initial_m,
                    const SimulatorSettings& s = {});
  ~FourTankSimulator();
  /// Moves the integrator (the moved-from simulator may only be destroyed or assigned).
  FourTankSimulator(FourTankSimulator&&) noexcept;
  /// Moves the integrator (the moved-from simulator may only be destroyed or assigned).
  FourTankSimulator& operator=(FourTankSimulator&&) noexcept;
  FourTankSimulator(const FourTankSimulator&) = delete;
  FourTankSimulator& operator=(const FourTankSimulator&) = delete;

  /// Holds q_m3_per_h over (t, t + dt_seconds] and returns the levels at the end [m].
  /// Throws InvalidArgument("q_a"/"q_b") for a non-finite flow, InvalidArgument("dt_seconds")
  /// unless dt is finite and > 0, IntegrationError when CVODE fails.
  const Levels& step(const Flows& q_m3_per_h, double dt_seconds);

  /// Sets the state and the clock; the next step re-initialises CVODE.
  void reset(const Levels& h_m, double t_seconds = 0.0);

  const Levels& levels() const;  ///< [m]
  double time_seconds() const;   ///< [s]
  /// The plant's parameters.
  const FourTankParameters& parameters() const;
  /// The settings, as validated.
  const SimulatorSettings& settings() const;

  /// Limits of the last step (flows applied over it, levels at its end).
  const LimitViolations& last_violations() const;
  long flow_violation_steps() const;   ///< steps whose flows were outside the pump limits
  long level_violation_steps() const;  ///< steps ending with a level outside the rig's range
  long steps() const;                  ///< successful step() calls since construction
  long cvode_steps() const;            ///< internal CVODE steps since construction

 private:
  struct Impl;
  std::unique_ptr<Impl> impl_;
};

}  // namespace four_tank
}  // namespace plants
}  // namespace dmpc
