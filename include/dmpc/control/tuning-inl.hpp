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

DMPC_FUNC const char* to_string(StateMessage m) {
  return m == StateMessage::StatePlusPlan ? "state_plus_plan" : "trajectory";
}

DMPC_FUNC StateMessage parse_state_message(const std::string& name, const std::string& field) {
  if (name == "trajectory") return StateMessage::Trajectory;
  if (name == "state_plus_plan") return StateMessage::StatePlusPlan;
  throw InvalidArgument(field, "'" + name + "' is not one of trajectory, state_plus_plan");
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
  if (!tuning.fallbacks.empty()) per_subsystem(tuning.fallbacks.size(), "fallbacks");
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

/// The fallback of subsystem i (if any): its size, and its value within the input bounds.
template <typename Scalar>
void validate_fallback(const Tuning<Scalar>& tuning, const CoupledModel<Scalar>& model, Index i) {
  if (tuning.fallbacks.empty()) return;
  const auto ui = static_cast<size_t>(i);
  static const Vector<Scalar> none;
  const Bounds<Scalar>* b = tuning.bounds.empty() ? nullptr : &tuning.bounds[ui];
  tuning.fallbacks[ui].validate(model.inputs(i), b ? b->u_min : none, b ? b->u_max : none,
                                detail::indexed("fallbacks", i));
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
  for (Index i = 0; i < static_cast<Index>(tuning.fallbacks.size()); ++i)
    detail::validate_fallback(tuning, model, i);
}

namespace detail {
// The sizes that drive a controller's build (LocalController::make): the tracked rows, the
// decision, the products by the neighbours' plans and their Nu shifted copies (one per message
// age), each counted as dense. In double: no product of sizes can overflow.
struct BuildSizes {
  double Np = 0, Nu = 0, nx = 0, ny = 0, nu = 0;
  bool planning = false, terminal = false, bounded = false;
};

inline void add_own_work(const BuildSizes& s, BuildWork& w) {
  const double nxa = s.nx + s.ny;  // the augmented state [dx; y] (eq. 3)
  const double rows = s.Np * s.ny + (s.terminal ? nxa + s.ny : 0.0);
  const double moves = s.Nu * s.nu;               // Nu n_u moves over the control horizon
  const double cols = s.planning ? s.nu : moves;  // the decision: d_i (eq. 14e) or theta_i
  w.elements += rows * moves + 3.0 * rows * cols + rows * nxa + 2.0 * cols * cols;
  if (s.bounded) w.elements += 4.0 * (moves + rows) * cols;         // the constraint rows
  w.flops += rows * moves * nxa + 2.0 * rows * moves * cols         // responses, Phi
             + 4.0 * rows * cols * cols + cols * cols * cols / 3.0  // H, K, Cholesky
             + 2.0 * rows * cols * nxa;                             // K Sz
  if (s.bounded) w.flops += 8.0 * (moves + rows) * cols * cols;
}

inline void add_link_work(const BuildSizes& s, double nuj, BuildWork& w) {
  const double nxa = s.nx + s.ny;
  const double rows = s.Np * s.ny + (s.terminal ? nxa + s.ny : 0.0);
  const double cols = s.planning ? s.nu : s.Nu * s.nu;
  const double pm = s.Nu * nuj;             // peer j's moves
  const double mj = s.planning ? nuj : pm;  // peer j's message
  const double per_age = cols * mj + (s.bounded ? rows * mj : 0.0);
  w.elements += rows * pm + cols * pm + pm * pm + (s.Nu + 1.0) * per_age;
  w.flops +=
      rows * pm * nxa + 2.0 * cols * rows * pm +
      s.Nu * (2.0 * pm * pm * mj + 2.0 * cols * pm * mj + (s.bounded ? 2.0 * rows * pm * mj : 0.0));
}
}  // namespace detail

template <typename Scalar>
BuildWork estimate_build_work(const CoupledModel<Scalar>& model, const Tuning<Scalar>& tuning,
                              Scheme scheme, Index id) {
  Horizon::make(tuning.horizon.prediction, tuning.horizon.control);
  detail::BuildSizes s;
  s.Np = static_cast<double>(tuning.horizon.prediction);
  s.Nu = static_cast<double>(tuning.horizon.control);
  s.planning = scheme == Scheme::PlanningSet;
  s.terminal = tuning.terminal_cost == TerminalCost::Riccati;
  s.bounded = !tuning.bounds.empty();
  BuildWork w;
  if (scheme == Scheme::Centralized || model.subsystems() == 1) {
    s.nx = static_cast<double>(model.total_states());
    s.ny = static_cast<double>(model.total_outputs());
    s.nu = static_cast<double>(model.total_inputs());
    detail::add_own_work(s, w);
    w.elements += (s.nx + s.ny) * (s.nx + s.ny + s.nu);  // the merged model (dense blocks)
    return w;
  }
  if (id < 0 || id >= model.subsystems())
    throw InvalidArgument("id", "is not a subsystem of the model");
  s.nx = static_cast<double>(model.states(id));
  s.ny = static_cast<double>(model.outputs(id));
  s.nu = static_cast<double>(model.inputs(id));
  detail::add_own_work(s, w);
  for (Index j : model.graph().in(id))
    detail::add_link_work(s, static_cast<double>(model.inputs(j)), w);
  return w;
}

namespace detail {
/// check_work for the controller of subsystem `id` alone (O(its neighbours)).
template <typename Scalar>
void check_controller_work(const CoupledModel<Scalar>& model, const Tuning<Scalar>& tuning,
                           Scheme scheme, Index id, const WorkLimits& limits) {
  validate(limits);
  Horizon::make(tuning.horizon.prediction, tuning.horizon.control);
  if (tuning.horizon.prediction > limits.max_horizon)
    throw InvalidArgument("horizon.prediction",
                          "Np = " + std::to_string(tuning.horizon.prediction) +
                              " is above the limit WorkLimits::max_horizon = " +
                              std::to_string(limits.max_horizon));
  const BuildWork w = estimate_build_work(model, tuning, scheme, id);
  const bool memory = w.elements > limits.max_elements;
  if (!memory && !(w.flops > limits.max_flops)) return;
  std::ostringstream msg;
  msg.precision(3);
  msg << "Np = " << tuning.horizon.prediction << ", Nu = " << tuning.horizon.control
      << ": building the " << to_string(scheme) << " controller"
      << (scheme == Scheme::Centralized ? std::string() : " of subsystem " + std::to_string(id))
      << " would take about " << (memory ? w.elements : w.flops)
      << (memory ? " numbers" : " floating-point operations")
      << ", above WorkLimits::" << (memory ? "max_elements = " : "max_flops = ")
      << (memory ? limits.max_elements : limits.max_flops)
      << " (shorten the horizons, or raise the limit in ControllerOptions::limits)";
  throw InvalidArgument("horizon", msg.str());
}
}  // namespace detail

template <typename Scalar>
void check_work(const CoupledModel<Scalar>& model, const Tuning<Scalar>& tuning, Scheme scheme,
                const WorkLimits& limits) {
  const Index count = scheme == Scheme::Centralized ? 1 : model.subsystems();
  for (Index i = 0; i < count; ++i) detail::check_controller_work(model, tuning, scheme, i, limits);
}

}  // namespace dmpc
