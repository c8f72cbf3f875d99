// Closed-loop simulation of the linear model under any controller.
#pragma once

#include <dmpc/control/controller.hpp>

#include <functional>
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

/// What simulate() records: K = steps samples of the closed loop.
template <typename Scalar>
struct SimulationLog {
  Matrix<Scalar> x;  ///< physical states x_m(0..K), (n_x x K+1)
  Matrix<Scalar> y;  ///< outputs (n_y x K+1)
  Matrix<Scalar> u;  ///< applied inputs u(0..K-1), (n_u x K)
  Matrix<Scalar> r;  ///< the reference r(k+1) the controller held at k, (n_y x K)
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

#ifndef DMPC_HEADER_ONLY
extern template SimulationLog<double> simulate(const CoupledModel<double>&, Controller<double>&,
                                               const Vector<double>&, const Vector<double>&, Index,
                                               const ReferenceFunction<double>&, bool);
extern template SimulationLog<float> simulate(const CoupledModel<float>&, Controller<float>&,
                                              const Vector<float>&, const Vector<float>&, Index,
                                              const ReferenceFunction<float>&, bool);
#endif

}  // namespace dmpc

#ifdef DMPC_HEADER_ONLY
#include "simulation-inl.hpp"
#endif
