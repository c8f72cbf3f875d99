// A building of zones on a line or on a rows x cols grid, coupled through the heat flow across
// their shared interior walls (coupling through the STATES), namespace dmpc::plants::building.
// docs/building_plant.md has the equations, the parameter table and the API.
//
// Units. Inside the models time is in HOURS: capacities in kWh/K, conductances in kW/K, heating
// power in kW, so dT/dt is in K/h and every continuous-time matrix is "per hour". Sample times
// at the API are in SECONDS (600 s = 10 min by default) and are converted to hours inside, so
// the discrete model's sample_time() is in hours (1/6 for 600 s). Clock times of day
// (outdoor_temperature, comfort_band) are in hours. Temperatures are absolute, in deg C: the
// model has no offset (x(k+1) = A x + B q + F T_out is linear in the absolute values).
//
// Subsystem (zone) i = zone_index(layout, r, c) = r * cols + c (row-major):
//   states x_i = (T_zone, T_wall) [deg C], input u_i = q_i [kW], output y_i = T_zone [deg C],
//   measured disturbance w_i = T_out [deg C] (the same outdoor temperature for every zone).
#pragma once

#include <dmpc/control/constraints.hpp>
#include <dmpc/model/discretize.hpp>
#include <dmpc/model/subsystem.hpp>

#include <Eigen/Core>

#include <optional>
#include <vector>

namespace dmpc {
namespace plants {
/// A building of office zones on a line or a grid, coupled through their interior walls (the
/// heat flow between neighbouring zones is a coupling through the states), target
/// dmpc::building.
namespace building {

/// The zones' floor plan: rows x cols zones, each with four sides (north, east, south, west);
/// a side shared with a grid neighbour is an interior wall, every other side is a facade.
/// A line of n zones is 1 x n: every zone has its north and south sides on the facade, the two
/// end zones their outer side too.
struct Layout {
  Index rows = 1;  ///< zones per column of the grid [-], >= 1
  Index cols = 6;  ///< zones per row of the grid [-], >= 1

  /// A line of n zones (1 x n); throws InvalidArgument("layout.cols") unless n >= 1.
  static Layout line(Index n);
  /// A rows x cols grid; throws InvalidArgument("layout.rows" / "layout.cols") unless both are
  /// >= 1 (or "layout" when rows * cols overflows the index type).
  static Layout grid(Index rows, Index cols);
  /// The number of zones, rows * cols (the layout is not validated here).
  Index zones() const { return rows * cols; }
  /// Throws InvalidArgument naming "layout.rows" or "layout.cols" when one is < 1, "layout"
  /// when the number of states (2 rows cols) overflows the index type.
  void validate() const;
};

/// Physical and comfort parameters of one office zone (about 30 m^2 of floor, 3 m high, two
/// facade sides on a line). Every zone has the same ones; what differs between zones is the
/// number of facade sides, e_i = 4 - (number of grid neighbours of zone i). The defaults give
/// a zone-air time constant C_z / (K_zw + K_zo,i + n_i K_zz) of about 1.2 h, an envelope one
/// C_w / (K_zw + K_wo,i) of about 12 h; the twelve modes of the default line of six have time
/// constants of 1.0-1.3 h and 26-54 h (the slow ones: both capacities against the losses;
/// docs/building_plant.md).
struct Parameters {
  /// C_z: heat capacity of the zone air with furniture and light interior surfaces [kWh/K]
  /// (0.5 kWh/K = 1.8 MJ/K; the air alone is about 0.03 kWh/K). > 0.
  double zone_capacity = 0.5;
  /// C_w: heat capacity of the zone's envelope and structure (walls, floor slab, ceiling) lumped
  /// in one wall node [kWh/K] (4 kWh/K = 14.4 MJ/K). > 0.
  double wall_capacity = 4.0;
  /// K_zw: conductance between the zone air and its wall node (interior surface transfer over
  /// about 100 m^2) [kW/K]. > 0.
  double zone_wall_conductance = 0.3;
  /// K_f: conductance from the wall node to outdoors through one facade side (about 11 m^2 of
  /// opaque wall) [kW/K per facade side]. > 0.
  double facade_conductance = 0.015;
  /// K_r: conductance from the wall node to outdoors through the roof and the ground floor,
  /// every zone (a single-storey building) [kW/K per zone]. > 0.
  double roof_floor_conductance = 0.012;
  /// K_win: conductance from the zone air to outdoors through the windows of one facade side
  /// (about 6 m^2 of glazing with frames) [kW/K per facade side]. > 0.
  double window_conductance = 0.012;
  /// K_v: conductance from the zone air to outdoors by ventilation (with heat recovery) and
  /// infiltration, every zone [kW/K per zone]. > 0.
  double ventilation_conductance = 0.015;
  /// K_zz: conductance between the air of two neighbouring zones through their shared interior
  /// wall (light partition and door) [kW/K per shared wall]. > 0.
  double interior_wall_conductance = 0.04;
  /// q_max: the heater's largest power [kW]; the input range is [0, q_max]. > 0.
  double heater_max = 5.0;

  /// Daily mean of the outdoor temperature [deg C]. Finite.
  double outdoor_mean = 2.0;
  /// Amplitude of the daily outdoor cycle [K]. Finite, >= 0.
  double outdoor_amplitude = 4.0;
  /// Hour of the day of the coldest outdoor temperature [h]. In [0, 24).
  double outdoor_coldest_hour = 5.0;

  /// Start of the occupied hours (comfort band) [h of the day]. In [0, 24].
  double occupied_start_hour = 7.0;
  /// End of the occupied hours [h of the day]. In [0, 24], > occupied_start_hour.
  double occupied_end_hour = 19.0;
  /// Lower bound of the comfort band in occupied hours [deg C]. Finite.
  double comfort_lower = 21.0;
  /// Upper bound of the comfort band in occupied hours [deg C]. Finite, > comfort_lower.
  double comfort_upper = 24.0;
  /// Lower bound of the setback band outside the occupied hours [deg C]. <= comfort_lower.
  double setback_lower = 18.0;
  /// Upper bound of the setback band outside the occupied hours [deg C]. >= comfort_upper.
  double setback_upper = 26.0;

  /// Throws InvalidArgument naming the field, e.g. "params.wall_capacity", when a capacity,
  /// a conductance or heater_max is not finite and > 0, or a temperature or hour is not
  /// finite or outside the range its comment gives.
  void validate() const;
};

/// A band of zone temperatures [deg C]: comfortable when lower <= T <= upper.
struct ComfortBand {
  double lower = 21.0;  ///< [deg C]
  double upper = 24.0;  ///< [deg C], >= lower
};

/// Zone index of row r, column c: r * cols + c. Throws InvalidArgument("r" / "c") when r or c
/// is outside the layout (and validates the layout).
Index zone_index(const Layout& layout, Index r, Index c);

/// The grid neighbours of zone i (up to four: north, west, east, south; sorted by index):
/// the zones it shares an interior wall with. Throws InvalidArgument("zone") when i is not a
/// zone of the layout.
std::vector<Index> neighbours(const Layout& layout, Index zone);

/// e_i: the facade (exterior) sides of zone i, 4 - neighbours(layout, zone).size(): 2 for
/// an interior zone of a line, 3 for its ends; 0 inside a grid, 1 on a grid's edge, 2 in a
/// corner; 4 for a single zone. Throws InvalidArgument("zone") as neighbours does.
Index exterior_sides(const Layout& layout, Index zone);

/// The continuous-time model (time in hours, no sample time), one subsystem per zone:
///   C_z dT_z,i/dt = K_zw (T_w,i - T_z,i) + K_zo,i (T_out - T_z,i)
///                   + K_zz sum_{j in neighbours(i)} (T_z,j - T_z,i) + q_i
///   C_w dT_w,i/dt = K_zw (T_z,i - T_w,i) + K_wo,i (T_out - T_w,i)
/// with K_zo,i = K_v + e_i K_win and K_wo,i = K_r + e_i K_f (e_i = exterior_sides). So
///   A_ii = [[-(K_zw + K_zo,i + n_i K_zz) / C_z, K_zw / C_z], [K_zw / C_w, -(K_zw + K_wo,i) / C_w]]
///   [1/h] (n_i neighbours), A_ij = [[K_zz / C_z, 0], [0, 0]] for each neighbour j (the state
///   coupling), B_ii = [1 / C_z; 0] [K/kWh], F_i = [K_zo,i / C_z; K_wo,i / C_w] [1/h],
///   C_i = [1, 0].
/// O(zones) to build and to hold. Validates layout and params.
CoupledModel<double> continuous_model(const Layout& layout, const Parameters& params);

/// The model discretised for a sample time Ts_seconds [s] (default 600 s = 10 min; the model's
/// sample_time() is Ts_seconds / 3600 h): dmpc::discretize_zoh of continuous_model with `zoh`
/// (the neighbour pattern by default: O(zones); A_d,ij and B_d,ij kept for grid neighbours
/// only), then two changes, each computed from the same local exponential (zone i and the
/// zones within zoh.hops interior walls; the whole building for ZohPattern::Exact):
///  1. F_d,i is the ZOH response of x_i to the ONE outdoor temperature acting on every zone
///     of that exponential. discretize_zoh keeps only the own block, since a controller does
///     not know its neighbours' disturbances; here every w_j is the same T_out, so the sum is
///     exact (on a line of two zones at -3 deg C it moves the discrete fixed point by 0.01 K).
///  2. Neighbour pattern only: each block Phi_ij of the exponential that the pattern drops (the
///     fill-in of a zone j two or more walls away) is added to the kept blocks A_d,ik of the
///     common neighbours k of i and j, shared equally (to A_d,ii when there is none), and
///     the heat the local exponential loses at the neighbourhood's edge (order Ts^3) to the
///     diagonal of A_d,ii. Every row of [A_d, F_d] then sums to one, as in the exact ZOH: the
///     pattern neither loses nor creates heat, a building at T_out without heating stays
///     there, and A_d >= 0 entrywise with row sums 1 - F_d < 1 (so it is stable). The input
///     fill-in B_d,ij (order Ts^3) is dropped as discretize_zoh drops it.
/// The kept blocks then differ from the exact ZOH's by the fill-in added to them (order Ts^2),
/// the price of conservation; discretize_zoh(continuous_model(...), Ts_seconds / 3600) gives
/// the core's pattern unchanged. With the Exact pattern the discrete fixed point is the continuous
/// steady state; with the neighbour pattern it is within 0.05 K of it on a 3 x 4 grid with 0.5-1.7
/// kW heaters at -4 deg C (0.5 K without change 2; test DiscreteFixedPointOfGrid). Throws
/// InvalidArgument("Ts_seconds") unless Ts_seconds is finite and > 0.
CoupledModel<double> model(const Layout& layout, const Parameters& params,
                           double Ts_seconds = 600.0, const ZohOptions& zoh = {});

/// The outdoor temperature at t_hours [h] (any finite time; 24 h periodic) [deg C]:
///   T_out(t) = outdoor_mean - outdoor_amplitude cos(2 pi (t - outdoor_coldest_hour) / 24),
/// coldest (mean - amplitude) at outdoor_coldest_hour, warmest 12 h later. Throws
/// InvalidArgument("t_hours") for a non-finite time; validates params.
double outdoor_temperature(double t_hours, const Parameters& params);

/// The comfort band at t_hours [h] (any finite time, taken modulo 24 h): [comfort_lower,
/// comfort_upper] for occupied_start_hour <= hour of day < occupied_end_hour, else the setback
/// band [setback_lower, setback_upper]. Throws InvalidArgument("t_hours") for a non-finite
/// time; validates params.
ComfortBand comfort_band(double t_hours, const Parameters& params);

/// One Bounds per zone, in absolute units: u in [0, heater_max] kW (hard), y = T_zone in a
/// band (soft, the default output penalties of dmpc::Bounds). The band is the occupied comfort
/// band [comfort_lower, comfort_upper] when t_hours is not given (a fixed band for the whole
/// horizon), else comfort_band(*t_hours). Validates layout and params (and "t_hours").
std::vector<Bounds<double>> bounds(const Layout& layout, const Parameters& params,
                                   std::optional<double> t_hours = std::nullopt);

/// The continuous steady state for a constant outdoor temperature T_out [deg C] and heating
/// powers q [kW] (one per zone): the stacked state (T_z,0, T_w,0, T_z,1, T_w,1, ...) [deg C]
/// (the subsystem order of the models) that makes every derivative of continuous_model zero,
/// i.e. the solution of the conductance network K x = (q_i + K_zo,i T_out, K_wo,i T_out)_i,
/// K symmetric positive definite, by a sparse Cholesky factorisation (AMD ordering: linear in
/// the zones on a line, a little more on a grid through fill-in). Throws
/// InvalidArgument("T_out") / ("q") for a non-finite value or q of the wrong size.
Eigen::VectorXd steady_state(const Layout& layout, const Parameters& params, double T_out,
                             const Eigen::VectorXd& q);

/// Heating energy of a run [kWh]: power_kw holds the heating powers [kW], one entry per zone
/// and step in any shape (e.g. zones x steps, or one zone's vector), each held for one sample
/// time Ts_seconds [s] (zero-order hold): E = (Ts_seconds / 3600) sum_{i,k} q_i(k). Throws
/// InvalidArgument("power_kw") for a non-finite entry, ("Ts_seconds") unless Ts_seconds is
/// finite and > 0.
double energy_kwh(const Eigen::Ref<const Eigen::MatrixXd>& power_kw, double Ts_seconds);

/// Comfort violation of a run [K h]: temperatures holds the zone temperatures [deg C], one row
/// per zone and one column per time of t_hours [h] (strictly increasing); the distance outside
/// the band d(T) = max(0, lower - T) + max(0, T - upper) [K] is integrated over time by the
/// trapezoidal rule and summed over the zones:
///   V = sum_i sum_k (t_{k+1} - t_k) (d(T_i(t_k)) + d(T_i(t_{k+1}))) / 2.
/// One time gives 0. Throws InvalidArgument("temperatures") for a non-finite entry or a column
/// count other than t_hours' size, ("t_hours") for times not finite or not strictly
/// increasing, ("band") for lower > upper or a non-finite bound.
double comfort_violation_kelvin_hours(const Eigen::Ref<const Eigen::MatrixXd>& temperatures,
                                      const Eigen::Ref<const Eigen::VectorXd>& t_hours,
                                      const ComfortBand& band);

/// The same with the band of the time of day: d at t_k measured against comfort_band(t_k,
/// params) (the occupied band in occupied hours, the setback band otherwise).
double comfort_violation_kelvin_hours(const Eigen::Ref<const Eigen::MatrixXd>& temperatures,
                                      const Eigen::Ref<const Eigen::VectorXd>& t_hours,
                                      const Parameters& params);

}  // namespace building
}  // namespace plants
}  // namespace dmpc
