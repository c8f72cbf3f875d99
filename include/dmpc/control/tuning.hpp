// Tuning value types: horizons, weights, planning set, and the paper-literal options.
#pragma once

#include <dmpc/control/constraints.hpp>
#include <dmpc/model/subsystem.hpp>

#include <string>
#include <vector>

namespace dmpc {

/// Prediction horizon Np and control horizon Nu, Np >= Nu >= 1 (conventions section 2).
struct Horizon {
  Index prediction = 1;
  Index control = 1;
  /// Validates: throws InvalidArgument naming "horizon.control" or "horizon.prediction".
  static Horizon make(Index prediction, Index control);
};

/// Per-step weights of one subsystem's cost (11a): Q on outputs (symmetric positive
/// semidefinite), R on moves (symmetric positive definite).
template <typename Scalar>
struct Weights {
  Matrix<Scalar> Q;
  Matrix<Scalar> R;
  /// Validates; `field` prefixes the names in error messages (e.g. "weights[1]").
  static Weights make(Matrix<Scalar> Q, Matrix<Scalar> R, const std::string& field = "weights");
  /// Scalar weights q I and r I of the given sizes.
  static Weights diagonal(Index outputs, Scalar q, Index inputs, Scalar r);
};

/// The three controllers of the paper (section 2.1, 2.2, 3).
enum class Scheme {
  Centralized,  ///< CMPC: one problem over all moves (eq. 10)
  Distributed,  ///< traditional noniterative DMPC (section 2.2)
  PlanningSet,  ///< CP-DMPC (section 3, eqs. 13-23)
};
const char* to_string(Scheme s);
/// Parses "cmpc", "dmpc" or "cpdmpc"; throws InvalidArgument naming `field` otherwise.
Scheme parse_scheme(const std::string& name, const std::string& field = "scheme");

/// How CP-DMPC rebuilds a peer's moves from the d_j(k-1) it received (conventions section 3).
enum class InteractionPrediction {
  Shifted,       ///< default: du_j(k+l|k-1) = beta_j^(l+1) d_j(k-1), l < Nu-1, and 0 at l = Nu-1
  PaperLiteral,  ///< eqs. (15)-(17), (24) as printed: du_j(k+l|k-1) = beta_j^l d_j(k-1)
};

/// The move penalty of CP-DMPC's cost (conventions section 3).
enum class MovePenalty {
  PlanningSet,   ///< default: (11a) on the planning set, d^T (E^T Rbar E) d
  PaperPrinted,  ///< eq. (21) as printed: d^T R_i d
};

/// An optional terminal cost x(k+Np)' P x(k+Np) on the augmented state's deviation from its
/// set-point [0 ; r(k+Np)] (conventions section 5 / issue "terminal cost").
enum class TerminalCost {
  None,      ///< the paper's cost (11a)
  Riccati,   ///< P from the discrete algebraic Riccati equation of the controller's own
             ///< augmented model (A_i, B_ii, C_i' Q_i C_i, R_i); for CMPC the centralized one
};

/// Everything a controller needs besides the model.
template <typename Scalar>
struct Tuning {
  Horizon horizon;
  std::vector<Weights<Scalar>> weights;  ///< one per subsystem
  std::vector<Scalar> beta;              ///< CP-DMPC planning-set parameter, one per subsystem
  InteractionPrediction interaction = InteractionPrediction::Shifted;
  MovePenalty move_penalty = MovePenalty::PlanningSet;
  TerminalCost terminal_cost = TerminalCost::None;
  std::vector<Bounds<Scalar>> bounds;   ///< empty: unconstrained; else one per subsystem
  ConstraintHandling constraint_handling = ConstraintHandling::Exact;
  Index max_solver_iterations = 2000;   ///< per constrained solve
  Scalar solver_tolerance = Scalar(std::is_same<Scalar, float>::value ? 1e-5 : 1e-9);

  /// The same weights and beta for every subsystem (sizes taken from the model).
  static Tuning uniform(const CoupledModel<Scalar>& model, Horizon horizon, Scalar q, Scalar r,
                        Scalar beta = Scalar(1));
};

/// Checks a tuning against a model (one weight pair per subsystem of the right sizes, finite
/// beta for the planning-set scheme). Throws InvalidArgument naming the field.
template <typename Scalar>
void validate(const Tuning<Scalar>& tuning, const CoupledModel<Scalar>& model, Scheme scheme);

#ifndef DMPC_HEADER_ONLY
extern template struct Weights<double>;
extern template struct Weights<float>;
extern template struct Tuning<double>;
extern template struct Tuning<float>;
extern template void validate(const Tuning<double>&, const CoupledModel<double>&, Scheme);
extern template void validate(const Tuning<float>&, const CoupledModel<float>&, Scheme);
#endif

}  // namespace dmpc

#ifdef DMPC_HEADER_ONLY
#include "tuning-inl.hpp"
#endif
