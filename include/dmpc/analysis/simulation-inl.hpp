// Analysis layer: closed-loop simulation, schedules, metrics and run files (definitions of
// simulation.hpp).
#pragma once

#include <dmpc/analysis/simulation.hpp>

#include <cmath>
#include <limits>
#include <utility>

namespace dmpc {

namespace detail {

// The closed loop of every simulate() overload: `advance(k, x, u, w, x_next)` is the plant
// (w: the measured disturbance w(k), empty without) and C its output matrix (y = C x).
template <typename Scalar, typename Advance>
SimulationLog<Scalar> simulate_loop(
    const Advance& advance, const SparseMatrix<Scalar>& C, Controller<Scalar>& controller,
    const Vector<Scalar>& x0, const Vector<Scalar>& u0, Index steps,
    const ReferenceFunction<Scalar>& reference, bool record_messages,
    const DisturbanceFunction<Scalar>* disturbance = nullptr, Index forecast_columns = 1,
    const std::function<void(Index, Controller<Scalar>&)>* before_step = nullptr) {
  const auto& cm = controller.model();
  if (steps < 0) throw InvalidArgument("steps", "must be >= 0");
  detail::require_size(x0, cm.total_states(), 1, "x0");
  detail::require_size(u0, cm.total_inputs(), 1, "u0");
  if (!reference) throw InvalidArgument("reference", "is empty");
  SimulationLog<Scalar> log;
  log.x.resize(cm.total_states(), steps + 1);
  log.y.resize(C.rows(), steps + 1);
  log.u.resize(cm.total_inputs(), steps);
  log.r.resize(C.rows(), steps);
  const Index Np = controller.tuning().horizon.prediction, nw = cm.total_disturbances();
  if (disturbance) {
    if (!*disturbance) throw InvalidArgument("disturbance", "is empty");
    if (forecast_columns != 1 && forecast_columns != Np)
      throw InvalidArgument("forecast_columns", "must be 1 or Np (" + std::to_string(Np) +
                                                    "), is " + std::to_string(forecast_columns));
  }
  log.w.resize(disturbance ? nw : 0, steps);
  controller.reset(x0, u0);
  Matrix<Scalar> preview(C.rows(), Np), w_preview(nw, disturbance ? forecast_columns : 0);
  Vector<Scalar> x(cm.total_states()), u(cm.total_inputs()), x_next(cm.total_states()), w;
  log.x.col(0) = x0;
  for (Index k = 0; k < steps; ++k) {
    x = log.x.col(k);
    log.y.col(k).noalias() = C * x;
    reference(k, preview);
    log.r.col(k) = preview.col(0);
    if (before_step && *before_step) (*before_step)(k, controller);
    if (disturbance) {
      (*disturbance)(k, w_preview);
      if (w_preview.rows() != nw || w_preview.cols() != forecast_columns)
        throw InvalidArgument("disturbance", "resized its output at sample " + std::to_string(k));
      w = w_preview.col(0);
      log.w.col(k) = w;
      controller.step(x, preview, w_preview, u);
    } else {
      controller.step(x, preview, u);
    }
    log.u.col(k) = u;
    advance(k, x, u, w, x_next);
    log.x.col(k + 1) = x_next;
    for (const auto& m : controller.last_messages()) log.numbers_sent += m.numbers();
    if (record_messages) log.messages.push_back(controller.last_messages());
  }
  log.y.col(steps).noalias() = C * log.x.col(steps);
  return log;
}

}  // namespace detail

template <typename Scalar>
SimulationLog<Scalar> simulate(const CoupledModel<Scalar>& plant, Controller<Scalar>& controller,
                               const Vector<Scalar>& x0, const Vector<Scalar>& u0, Index steps,
                               const ReferenceFunction<Scalar>& reference, bool record_messages) {
  const auto& cm = controller.model();
  if (plant.total_states() != cm.total_states() || plant.total_inputs() != cm.total_inputs() ||
      plant.total_outputs() != cm.total_outputs())
    throw InvalidArgument("plant", "sizes differ from the controller's model");
  const SparseMatrix<Scalar> A = plant.sparse_A(), B = plant.sparse_B(), C = plant.sparse_C();
  auto linear = [&A, &B](Index, const Vector<Scalar>& x, const Vector<Scalar>& u,
                         const Vector<Scalar>&, Vector<Scalar>& x_next) {
    x_next.noalias() = A * x;
    x_next.noalias() += B * u;
  };
  return detail::simulate_loop(linear, C, controller, x0, u0, steps, reference, record_messages);
}

template <typename Scalar>
SimulationLog<Scalar> simulate(const CoupledModel<Scalar>& plant, Controller<Scalar>& controller,
                               const Vector<Scalar>& x0, const Vector<Scalar>& u0, Index steps,
                               const ReferenceFunction<Scalar>& reference,
                               const DisturbanceFunction<Scalar>& disturbance,
                               Index forecast_columns, bool record_messages) {
  SimulationInputs<Scalar> in;
  in.reference = reference;
  in.disturbance = disturbance;
  in.forecast_columns = forecast_columns;
  in.record_messages = record_messages;
  return simulate(plant, controller, x0, u0, steps, in);
}

template <typename Scalar>
SimulationLog<Scalar> simulate(const CoupledModel<Scalar>& plant, Controller<Scalar>& controller,
                               const Vector<Scalar>& x0, const Vector<Scalar>& u0, Index steps,
                               const SimulationInputs<Scalar>& inputs) {
  const auto& cm = controller.model();
  if (plant.total_states() != cm.total_states() || plant.total_inputs() != cm.total_inputs() ||
      plant.total_outputs() != cm.total_outputs() ||
      plant.total_disturbances() != cm.total_disturbances())
    throw InvalidArgument("plant", "sizes differ from the controller's model");
  const SparseMatrix<Scalar> A = plant.sparse_A(), B = plant.sparse_B(), C = plant.sparse_C(),
                             F = plant.sparse_F();
  auto linear = [&A, &B, &F](Index, const Vector<Scalar>& x, const Vector<Scalar>& u,
                             const Vector<Scalar>& w, Vector<Scalar>& x_next) {
    x_next.noalias() = A * x;
    x_next.noalias() += B * u;
    if (w.size() > 0) x_next.noalias() += F * w;
  };
  if (plant.has_disturbances() && !inputs.disturbance)
    throw InvalidArgument("disturbance", "the plant has " +
                                             std::to_string(plant.total_disturbances()) +
                                             " measured disturbance(s): give them");
  return detail::simulate_loop(linear, C, controller, x0, u0, steps, inputs.reference,
                               inputs.record_messages,
                               inputs.disturbance ? &inputs.disturbance : nullptr,
                               inputs.forecast_columns, &inputs.before_step);
}

template <typename Scalar>
SimulationLog<Scalar> simulate(const detail::NonDeduced<PlantFunction<Scalar>>& plant,
                               Controller<Scalar>& controller, const Vector<Scalar>& x0,
                               const Vector<Scalar>& u0, Index steps,
                               const detail::NonDeduced<ReferenceFunction<Scalar>>& reference,
                               bool record_messages) {
  if (!plant) throw InvalidArgument("plant", "is empty");
  const Index n = controller.model().total_states();
  auto checked = [&plant, n](Index k, const Vector<Scalar>& x, const Vector<Scalar>& u,
                             const Vector<Scalar>&, Vector<Scalar>& x_next) {
    plant(k, x, u, x_next);
    if (x_next.size() != n)
      throw InvalidArgument("plant", "wrote a state of size " + std::to_string(x_next.size()) +
                                         " at sample " + std::to_string(k) + ", expected " +
                                         std::to_string(n));
    if (!x_next.allFinite())
      throw InvalidArgument("plant", "wrote a non-finite state at sample " + std::to_string(k));
  };
  return detail::simulate_loop(checked, controller.model().sparse_C(), controller, x0, u0, steps,
                               reference, record_messages);
}

template <typename Scalar>
ReferenceFunction<Scalar> schedule_reference(const std::vector<ReferenceStep<Scalar>>& schedule,
                                             bool preview) {
  if (schedule.empty()) throw InvalidArgument("schedule", "is empty");
  const Index ny = schedule.front().r.size();
  for (size_t i = 0; i < schedule.size(); ++i) {
    const std::string field = "schedule[" + std::to_string(i) + "]";
    if (i == 0 && schedule[i].from != 0)
      throw InvalidArgument(field + ".from", "the first step must start at sample 0");
    if (i > 0 && schedule[i].from <= schedule[i - 1].from)
      throw InvalidArgument(field + ".from", "must be greater than the previous step's");
    if (schedule[i].r.size() != ny || ny == 0)
      throw InvalidArgument(field + ".r", "must have the size of schedule[0].r (>= 1)");
    if (!schedule[i].r.allFinite()) throw InvalidArgument(field + ".r", "must be finite");
  }
  // Column l: the last step with from <= its sample, found by one forward scan over the
  // columns (their samples increase along the preview).
  return [schedule, preview, ny](Index k, Matrix<Scalar>& out) {
    if (out.rows() != ny) throw InvalidArgument("preview", "has the wrong number of rows");
    size_t step = 0;
    for (Index l = 0; l < out.cols(); ++l) {
      const Index sample = preview ? k + l + 1 : k + 1;
      while (step + 1 < schedule.size() && schedule[step + 1].from <= sample) ++step;
      out.col(l) = schedule[step].r;
    }
  };
}

template <typename Scalar>
SteadyTarget<Scalar> steady_state(const CoupledModel<Scalar>& model, const Vector<Scalar>& r) {
  DisturbanceModel<Scalar> none;
  none.Bd = Matrix<Scalar>::Zero(model.total_states(), 0);
  none.Cd = Matrix<Scalar>::Zero(model.total_outputs(), 0);
  auto target = TargetCalculator<Scalar>::make(model, Matrix<Scalar>(), none, "model");
  return target.compute(r, Vector<Scalar>());
}

template <typename Scalar>
RunMetrics<Scalar> run_metrics(const SimulationLog<Scalar>& log, Scalar sample_time,
                               const Vector<Scalar>& input_offset) {
  if (!(std::isfinite(static_cast<double>(sample_time)) && sample_time > Scalar(0)))
    throw InvalidArgument("sample_time", "must be finite and > 0");
  const Index K = log.u.cols(), ny = log.y.rows(), nu = log.u.rows();
  if (input_offset.size() != 0 && input_offset.size() != nu)
    throw InvalidArgument("input_offset", "must be empty or have one entry per input");
  if (!input_offset.allFinite()) throw InvalidArgument("input_offset", "must be finite");
  const Vector<Scalar> offset = input_offset.size() == 0 ? Vector<Scalar>::Zero(nu) : input_offset;
  RunMetrics<Scalar> m;
  m.iae = m.ise = m.max_abs_error = Vector<Scalar>::Zero(ny);
  m.input_integral = m.input_abs_integral = m.total_variation = Vector<Scalar>::Zero(nu);
  for (Index k = 0; k < K; ++k) {
    const Vector<Scalar> e = log.y.col(k + 1) - log.r.col(k);
    m.iae += sample_time * e.cwiseAbs();
    m.ise += sample_time * e.cwiseAbs2();
    m.max_abs_error = m.max_abs_error.cwiseMax(e.cwiseAbs());
    const Vector<Scalar> u = log.u.col(k) + offset;
    m.input_integral += sample_time * u;
    m.input_abs_integral += sample_time * u.cwiseAbs();
    if (k > 0) m.total_variation += (log.u.col(k) - log.u.col(k - 1)).cwiseAbs();
  }
  return m;
}

template <typename Scalar>
void write_csv(std::ostream& os, const SimulationLog<Scalar>& log, Scalar sample_time) {
  const Index K = log.u.cols();
  const auto saved = os.precision(std::numeric_limits<Scalar>::max_digits10);
  os << 't';
  const std::pair<char, Index> columns[] = {
      {'x', log.x.rows()}, {'y', log.y.rows()}, {'r', log.r.rows()}, {'u', log.u.rows()}};
  for (const auto& c : columns)
    for (Index i = 0; i < c.second; ++i) os << ',' << c.first << i;
  os << '\n';
  for (Index k = 0; k <= K; ++k) {
    os << static_cast<Scalar>(k) * sample_time;
    for (Index i = 0; i < log.x.rows(); ++i) os << ',' << log.x(i, k);
    for (Index i = 0; i < log.y.rows(); ++i) os << ',' << log.y(i, k);
    // The last sample has no move and no reference held for it: empty fields.
    for (Index i = 0; i < log.r.rows(); ++i) {
      os << ',';
      if (k < K) os << log.r(i, k);
    }
    for (Index i = 0; i < log.u.rows(); ++i) {
      os << ',';
      if (k < K) os << log.u(i, k);
    }
    os << '\n';
  }
  os.precision(saved);
}

template <typename Scalar>
void write_gnuplot_script(std::ostream& os, const SimulationLog<Scalar>& log,
                          const std::string& csv_path, const std::string& png_path) {
  // Columns of write_csv, counted from 1: t, then x, y, r, u.
  const Index nx = log.x.rows(), ny = log.y.rows(), nu = log.u.rows();
  const Index y_col = 2 + nx, r_col = y_col + ny, u_col = r_col + ny;
  auto quoted = [](const std::string& s) {
    std::string q = "'";
    for (char c : s) q += (c == '\'' ? std::string("''") : std::string(1, c));
    return q + "'";
  };
  os << "# gnuplot script written by dmpc::write_gnuplot_script for " << csv_path << "\n"
     << "set terminal pngcairo size 1000,700\n"
     << "set output " << quoted(png_path) << "\n"
     << "set datafile separator ','\n"
     << "set multiplot layout 2,1\n"
     << "set grid\nset key outside right\nset xlabel 't'\n"
     << "set offsets graph 0, 0, 0.05, 0.05\n"  // a line on the range's edge stays visible
     << "set ylabel 'outputs'\n"
     << "plot ";
  for (Index i = 0; i < ny; ++i)
    os << (i ? ", " : "") << quoted(csv_path) << " using 1:" << y_col + i << " with lines title 'y"
       << i << "', '' using 1:" << r_col + i << " with lines dashtype 2 title 'r" << i << "'";
  os << "\nset ylabel 'inputs'\nplot ";
  for (Index i = 0; i < nu; ++i)
    os << (i ? ", " : "") << quoted(csv_path) << " using 1:" << u_col + i << " with steps title 'u"
       << i << "'";
  os << "\nunset multiplot\n";
}

}  // namespace dmpc
