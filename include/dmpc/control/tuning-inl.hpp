// Control layer: horizons, weights and the validation of a tuning (definitions of tuning.hpp).
#pragma once

#include <dmpc/control/constrained_solver.hpp>  // detail::check_bounds
#include <dmpc/control/tuning.hpp>

#include <Eigen/Eigenvalues>

#include <algorithm>
#include <cmath>
#include <string>
#include <type_traits>
#include <utility>

namespace dmpc {

DMPC_FUNC Horizon Horizon::make(Index prediction, Index control) {
  if (control < 1) throw InvalidArgument("horizon.control", "Nu must be >= 1");
  if (prediction < control) throw InvalidArgument("horizon.prediction", "Np must be >= Nu");
  return Horizon{prediction, control};
}

namespace detail {
template <typename Scalar>
Scalar symmetry_tolerance() {
  return Scalar(std::is_same<Scalar, float>::value ? 1e-5 : 1e-10);
}

template <typename Scalar>
void require_symmetric(const Matrix<Scalar>& M, const std::string& field) {
  if (M.rows() < 1 || M.rows() != M.cols())
    throw InvalidArgument(field, "must be square and non-empty, has size " +
                                     detail::dims(M.rows(), M.cols()));
  detail::require_finite(M, field);
  const Scalar scale = std::max(Scalar(1), M.cwiseAbs().maxCoeff());
  if ((M - M.transpose()).cwiseAbs().maxCoeff() > symmetry_tolerance<Scalar>() * scale)
    throw InvalidArgument(field, "is not symmetric");
}
}  // namespace detail

template <typename Scalar>
Weights<Scalar> Weights<Scalar>::make(Matrix<Scalar> Q, Matrix<Scalar> R,
                                      const std::string& field) {
  detail::require_symmetric(Q, field + ".Q");
  detail::require_symmetric(R, field + ".R");
  Eigen::SelfAdjointEigenSolver<Matrix<Scalar>> eq(Q, Eigen::EigenvaluesOnly);
  const Scalar qscale = std::max(Scalar(1), eq.eigenvalues().cwiseAbs().maxCoeff());
  if (eq.eigenvalues().minCoeff() < -detail::symmetry_tolerance<Scalar>() * qscale)
    throw InvalidArgument(field + ".Q", "is not positive semidefinite (smallest eigenvalue " +
                                            std::to_string(eq.eigenvalues().minCoeff()) + ")");
  Eigen::SelfAdjointEigenSolver<Matrix<Scalar>> er(R, Eigen::EigenvaluesOnly);
  if (!(er.eigenvalues().minCoeff() > Scalar(0)))
    throw InvalidArgument(field + ".R", "is not positive definite (smallest eigenvalue " +
                                            std::to_string(er.eigenvalues().minCoeff()) + ")");
  return Weights{std::move(Q), std::move(R)};
}

template <typename Scalar>
Weights<Scalar> Weights<Scalar>::diagonal(Index outputs, Scalar q, Index inputs, Scalar r) {
  return make(q * Matrix<Scalar>::Identity(outputs, outputs),
              r * Matrix<Scalar>::Identity(inputs, inputs));
}

DMPC_FUNC const char* to_string(Scheme s) {
  switch (s) {
    case Scheme::Centralized: return "cmpc";
    case Scheme::Distributed: return "dmpc";
    case Scheme::PlanningSet: return "cpdmpc";
  }
  return "unknown";
}

DMPC_FUNC Scheme parse_scheme(const std::string& name, const std::string& field) {
  if (name == "cmpc") return Scheme::Centralized;
  if (name == "dmpc") return Scheme::Distributed;
  if (name == "cpdmpc") return Scheme::PlanningSet;
  throw InvalidArgument(field, "'" + name + "' is not one of cmpc, dmpc, cpdmpc");
}

template <typename Scalar>
Tuning<Scalar> Tuning<Scalar>::uniform(const CoupledModel<Scalar>& model,
                                       const UniformTuning<Scalar>& spec) {
  Tuning t;
  t.horizon = Horizon::make(spec.horizon.prediction, spec.horizon.control);
  for (Index i = 0; i < model.subsystems(); ++i) {
    t.weights.push_back(Weights<Scalar>::diagonal(model.outputs(i), spec.output_weight,
                                                  model.inputs(i), spec.move_weight));
    t.beta.push_back(spec.beta);
  }
  return t;
}

namespace detail {
/// What every check of a tuning starts with: horizons, one entry per subsystem in every list.
/// O(1) work whatever N is.
template <typename Scalar>
void validate_shape(const Tuning<Scalar>& tuning, Index N, Scheme scheme) {
  Horizon::make(tuning.horizon.prediction, tuning.horizon.control);
  auto per_subsystem = [N](size_t size, const char* field) {
    if (static_cast<Index>(size) != N)
      throw InvalidArgument(field, "must have one entry per subsystem (" + std::to_string(N) +
                                       "), has " + std::to_string(size));
  };
  per_subsystem(tuning.weights.size(), "weights");
  if (!tuning.bounds.empty() && static_cast<Index>(tuning.bounds.size()) != N)
    throw InvalidArgument("bounds", "must be empty or have one entry per subsystem (" +
                                        std::to_string(N) + "), has " +
                                        std::to_string(tuning.bounds.size()));
  if (scheme == Scheme::PlanningSet) per_subsystem(tuning.beta.size(), "beta");
}

/// The weights of subsystem i: sizes, symmetry, definiteness.
template <typename Scalar>
void validate_weights(const Tuning<Scalar>& tuning, const CoupledModel<Scalar>& model, Index i) {
  const auto& w = tuning.weights[static_cast<size_t>(i)];
  const std::string f = detail::indexed("weights", i);
  detail::require_size(w.Q, model.outputs(i), model.outputs(i), f + ".Q");
  detail::require_size(w.R, model.inputs(i), model.inputs(i), f + ".R");
  Weights<Scalar>::make(w.Q, w.R, f);
}

template <typename Scalar>
void validate_beta(const Tuning<Scalar>& tuning, Index i) {
  detail::require_finite_scalar(tuning.beta[static_cast<size_t>(i)], detail::indexed("beta", i));
}
}  // namespace detail

template <typename Scalar>
void validate(const Tuning<Scalar>& tuning, const CoupledModel<Scalar>& model, Scheme scheme) {
  const Index N = model.subsystems();
  detail::validate_shape(tuning, N, scheme);
  for (Index i = 0; i < N; ++i) detail::validate_weights(tuning, model, i);
  for (size_t i = 0; i < tuning.bounds.size(); ++i)
    detail::check_bounds(tuning.bounds[i], model.inputs(static_cast<Index>(i)),
                         model.outputs(static_cast<Index>(i)),
                         detail::indexed("bounds", static_cast<Index>(i)));
  if (scheme == Scheme::PlanningSet)
    for (Index i = 0; i < N; ++i) detail::validate_beta(tuning, i);
}

}  // namespace dmpc
