// Analysis layer: closed-loop simulation of the linear model (definitions of simulation.hpp).
#pragma once

#include <dmpc/analysis/simulation.hpp>

namespace dmpc {

template <typename Scalar>
SimulationLog<Scalar> simulate(const CoupledModel<Scalar>& plant, Controller<Scalar>& controller,
                               const Vector<Scalar>& x0, const Vector<Scalar>& u0, Index steps,
                               const ReferenceFunction<Scalar>& reference, bool record_messages) {
  const auto& cm = controller.model();
  if (plant.total_states() != cm.total_states() || plant.total_inputs() != cm.total_inputs() ||
      plant.total_outputs() != cm.total_outputs())
    throw InvalidArgument("plant", "sizes differ from the controller's model");
  if (steps < 0) throw InvalidArgument("steps", "must be >= 0");
  detail::require_size(x0, plant.total_states(), 1, "x0");
  detail::require_size(u0, plant.total_inputs(), 1, "u0");
  const SparseMatrix<Scalar> A = plant.sparse_A(), B = plant.sparse_B(), C = plant.sparse_C();
  SimulationLog<Scalar> log;
  log.x.resize(A.rows(), steps + 1);
  log.y.resize(C.rows(), steps + 1);
  log.u.resize(B.cols(), steps);
  log.r.resize(C.rows(), steps);
  controller.reset(x0, u0);
  Matrix<Scalar> preview(C.rows(), controller.tuning().horizon.prediction);
  Vector<Scalar> u(B.cols());
  log.x.col(0) = x0;
  for (Index k = 0; k < steps; ++k) {
    log.y.col(k).noalias() = C * log.x.col(k);
    reference(k, preview);
    log.r.col(k) = preview.col(0);
    controller.step(log.x.col(k), preview, u);
    log.u.col(k) = u;
    log.x.col(k + 1).noalias() = A * log.x.col(k);
    log.x.col(k + 1).noalias() += B * u;
    for (const auto& m : controller.last_messages()) log.numbers_sent += m.numbers();
    if (record_messages) log.messages.push_back(controller.last_messages());
  }
  log.y.col(steps).noalias() = C * log.x.col(steps);
  return log;
}

}  // namespace dmpc
