// Closed-loop simulation under any controller, of the linear model or of a plant the caller
// steps, and what users do with a run: reference schedules, the steady state of a set-point,
// tracking and input metrics, a CSV file and a gnuplot script.
#pragma once

#include <dmpc/control/controller.hpp>
#include <dmpc/estimation/disturbance.hpp>

#include <functional>
#include <ostream>
#include <string>
#include <vector>

namespace dmpc {

/// Fills the (n_y x Np) preview for sample k: column l = r(k+l+1).
template <typename Scalar>
using ReferenceFunction = std::function<void(Index k, Matrix<Scalar>& preview)>;

/// The same reference r at every sample and over the whole horizon.
template <typename Scalar>
ReferenceFunction<Scalar> constant_reference(const Vector<Scalar>& r) {
  return [r](Index, Matrix<Scalar>& preview) { preview.colwise() = r; };
}

/// One step of a reference schedule: from sample `from` on (until the next step), r(k) = r.
template <typename Scalar>
struct ReferenceStep {
  Index from = 0;    ///< the first sample k with r(k) = r
  Vector<Scalar> r;  ///< the set-point (n_y)
};

/// A piecewise-constant reference r(k) from a schedule (sorted by `from`, the first from 0).
/// preview = true: column l of the preview is r(k+l+1), so the controller sees the schedule's
/// coming steps over its horizon; false: r(k+1) over the whole horizon (the controller learns
/// of a step when it happens). Throws InvalidArgument naming "schedule" (empty),
/// "schedule[i].from" (not increasing, or the first not 0) or "schedule[i].r" (size, NaN).
template <typename Scalar>
ReferenceFunction<Scalar> schedule_reference(const std::vector<ReferenceStep<Scalar>>& schedule,
                                             bool preview = true);

/// The steady state (x_s, u_s) that holds the outputs at r: x_s = A x_s + B u_s, C x_s = r,
/// least squares with the smallest norm when no exact one exists (`exact` says which;
/// TargetCalculator without a disturbance model, on the stacked model: for small and medium
/// plants). Throws InvalidArgument naming "r" for a wrong size or a non-finite entry.
template <typename Scalar>
SteadyTarget<Scalar> steady_state(const CoupledModel<Scalar>& model, const Vector<Scalar>& r);

/// Advances the plant one sample: writes x(k+1) into x_next (sized as x) from x(k) and the
/// applied u(k). Any plant, linear or not, in the coordinates of the controller's model.
template <typename Scalar>
using PlantFunction = std::function<void(Index k, const Vector<Scalar>& x, const Vector<Scalar>& u,
                                         Vector<Scalar>& x_next)>;

/// Fills the measured disturbances at sample k: `out` (n_w x its columns, 1 or Np) gets
/// column l = w(k+l); column 0 is also what the plant sees at k. The controller takes the
/// whole matrix (a forecast when it has Np columns).
template <typename Scalar>
using DisturbanceFunction = std::function<void(Index k, Matrix<Scalar>& out)>;

/// Everything a run feeds the controller besides the plant, by name (simulate's fullest form).
template <typename Scalar>
struct SimulationInputs {
  /// The reference preview at each sample (required).
  ReferenceFunction<Scalar> reference;
  /// The measured disturbances (empty: none; required when the model has them).
  DisturbanceFunction<Scalar> disturbance;
  /// Columns of the disturbance given to the controller: 1 (the measurement) or Np (forecast).
  Index forecast_columns = 1;
  /// Called before the controller's step at sample k, e.g. a bound schedule:
  /// `[&](Index k, Controller<double>& c) { if (k % 144 == 42) c.set_bounds(day); }`.
  std::function<void(Index k, Controller<Scalar>& controller)> before_step;
  /// Keep every sample's messages in the log.
  bool record_messages = true;
};

/// What simulate() records: K = steps samples of the closed loop.
template <typename Scalar>
struct SimulationLog {
  Matrix<Scalar> x;  ///< physical states x_m(0..K), (n_x x K+1)
  Matrix<Scalar> y;  ///< outputs (n_y x K+1)
  Matrix<Scalar> u;  ///< applied inputs u(0..K-1), (n_u x K)
  Matrix<Scalar> r;  ///< the reference r(k+1) the controller held at k, (n_y x K)
  Matrix<Scalar> w;  ///< the measured disturbances w(k) the plant saw (n_w x K; none: 0 rows)
  std::vector<std::vector<Message<Scalar>>> messages;  ///< per sample, if recorded
  Index numbers_sent = 0;                              ///< over the whole run
};

/// Simulates x_m(k+1) = A x_m(k) + B u(k) (the `plant`, which may differ from the controller's
/// model but must have its sizes) for `steps` samples from x_m(0) = x0, with the controller
/// reset to x_m(-1) = x0, u(-1) = u0 (the plant at rest).
template <typename Scalar>
SimulationLog<Scalar> simulate(const CoupledModel<Scalar>& plant, Controller<Scalar>& controller,
                               const Vector<Scalar>& x0, const Vector<Scalar>& u0, Index steps,
                               const ReferenceFunction<Scalar>& reference,
                               bool record_messages = true);

/// The same with measured disturbances: the plant is x_m(k+1) = A x_m(k) + B u(k) + F w(k) with
/// w(k) column 0 of what `disturbance` writes at k, and the controller is stepped with all
/// `forecast_columns` columns (1: the measurement alone, held over its horizon; Np: a forecast).
/// Throws InvalidArgument naming "disturbance" (empty) or "forecast_columns" (not 1 or Np).
template <typename Scalar>
SimulationLog<Scalar> simulate(const CoupledModel<Scalar>& plant, Controller<Scalar>& controller,
                               const Vector<Scalar>& x0, const Vector<Scalar>& u0, Index steps,
                               const ReferenceFunction<Scalar>& reference,
                               const DisturbanceFunction<Scalar>& disturbance,
                               Index forecast_columns, bool record_messages = true);

/// The fullest form: the plant model as above (with F w(k) when it has measured
/// disturbances), the reference, disturbances and step hook of `inputs`.
template <typename Scalar>
SimulationLog<Scalar> simulate(const CoupledModel<Scalar>& plant, Controller<Scalar>& controller,
                               const Vector<Scalar>& x0, const Vector<Scalar>& u0, Index steps,
                               const SimulationInputs<Scalar>& inputs);

/// The same loop with a plant the caller steps (a nonlinear model, a simulator, a rig), in the
/// state coordinates of the controller's model (the controller is fed x(k) as its state).
/// The outputs recorded are C x of the controller's model. A plant that writes a state of the
/// wrong size or a non-finite entry throws InvalidArgument naming "plant" and the sample.
template <typename Scalar>
SimulationLog<Scalar> simulate(const detail::NonDeduced<PlantFunction<Scalar>>& plant,
                               Controller<Scalar>& controller, const Vector<Scalar>& x0,
                               const Vector<Scalar>& u0, Index steps,
                               const detail::NonDeduced<ReferenceFunction<Scalar>>& reference,
                               bool record_messages = true);

/// Tracking and input figures of a run. The error at sample k+1 is e(k+1) = y(k+1) - r(k+1),
/// r(k+1) being the reference the controller held at k (`log.r.col(k)`), for k = 0..K-1.
template <typename Scalar>
struct RunMetrics {
  Vector<Scalar> iae;            ///< per output: Ts sum_k |e(k+1)| (integral of |error|)
  Vector<Scalar> ise;            ///< per output: Ts sum_k e(k+1)^2
  Vector<Scalar> max_abs_error;  ///< per output: max_k |e(k+1)|
  /// per input: Ts sum_k (u(k) + offset): the energy of a power input, the volume of a flow
  Vector<Scalar> input_integral;
  Vector<Scalar> input_abs_integral;  ///< per input: Ts sum_k |u(k) + offset|
  Vector<Scalar> total_variation;     ///< per input: sum_{k >= 1} |u(k) - u(k-1)|
};

/// The metrics of `log` with sample time `sample_time` (> 0, finite). `input_offset` (empty, or
/// one per input) is added to u before the input integrals: the operating point of a model in
/// deviation variables. Throws InvalidArgument naming "sample_time" or "input_offset".
template <typename Scalar>
RunMetrics<Scalar> run_metrics(const SimulationLog<Scalar>& log, Scalar sample_time,
                               const Vector<Scalar>& input_offset = Vector<Scalar>());

/// Writes the run as CSV: a header `t,x0..,y0..,r0..,u0..` and one row per sample k = 0..K
/// (t = k sample_time; r and u are empty in the last row, which has no move). Numbers are
/// written with max_digits10 digits, so they read back exactly.
template <typename Scalar>
void write_csv(std::ostream& os, const SimulationLog<Scalar>& log, Scalar sample_time);

/// Writes a gnuplot script that plots the CSV `csv_path` written by write_csv for this log into
/// `png_path`: one panel with every output and its reference, one with every input. Run it with
/// `gnuplot SCRIPT` (Debian's gnuplot-nox has the pngcairo terminal it uses).
template <typename Scalar>
void write_gnuplot_script(std::ostream& os, const SimulationLog<Scalar>& log,
                          const std::string& csv_path, const std::string& png_path);

#ifndef DMPC_HEADER_ONLY
extern template SimulationLog<double> simulate(const CoupledModel<double>&, Controller<double>&,
                                               const Vector<double>&, const Vector<double>&, Index,
                                               const ReferenceFunction<double>&, bool);
extern template SimulationLog<float> simulate(const CoupledModel<float>&, Controller<float>&,
                                              const Vector<float>&, const Vector<float>&, Index,
                                              const ReferenceFunction<float>&, bool);
extern template SimulationLog<double> simulate(const CoupledModel<double>&, Controller<double>&,
                                               const Vector<double>&, const Vector<double>&, Index,
                                               const ReferenceFunction<double>&,
                                               const DisturbanceFunction<double>&, Index, bool);
extern template SimulationLog<double> simulate(const CoupledModel<double>&, Controller<double>&,
                                               const Vector<double>&, const Vector<double>&, Index,
                                               const SimulationInputs<double>&);
extern template SimulationLog<float> simulate(const CoupledModel<float>&, Controller<float>&,
                                              const Vector<float>&, const Vector<float>&, Index,
                                              const SimulationInputs<float>&);
extern template SimulationLog<float> simulate(const CoupledModel<float>&, Controller<float>&,
                                              const Vector<float>&, const Vector<float>&, Index,
                                              const ReferenceFunction<float>&,
                                              const DisturbanceFunction<float>&, Index, bool);
#define DMPC_SIMULATION_EXTERN(S)                                                               \
  extern template ReferenceFunction<S> schedule_reference(const std::vector<ReferenceStep<S>>&, \
                                                          bool);                                \
  extern template SteadyTarget<S> steady_state(const CoupledModel<S>&, const Vector<S>&);       \
  extern template SimulationLog<S> simulate(const PlantFunction<S>&, Controller<S>&,            \
                                            const Vector<S>&, const Vector<S>&, Index,          \
                                            const ReferenceFunction<S>&, bool);                 \
  extern template RunMetrics<S> run_metrics(const SimulationLog<S>&, S, const Vector<S>&);      \
  extern template void write_csv(std::ostream&, const SimulationLog<S>&, S);                    \
  extern template void write_gnuplot_script(std::ostream&, const SimulationLog<S>&,             \
                                            const std::string&, const std::string&);
DMPC_SIMULATION_EXTERN(double)
DMPC_SIMULATION_EXTERN(float)
#undef DMPC_SIMULATION_EXTERN
#endif

}  // namespace dmpc

#ifdef DMPC_HEADER_ONLY
#include "simulation-inl.hpp"
#endif
