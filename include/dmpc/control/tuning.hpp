// Tuning value types: horizons, weights, planning set, and the paper-literal options.
#pragma once

#include <dmpc/control/constraints.hpp>
#include <dmpc/control/fallback.hpp>
#include <dmpc/control/options.hpp>
#include <dmpc/model/subsystem.hpp>

#include <string>
#include <vector>

namespace dmpc {

/// Prediction horizon Np and control horizon Nu, Np >= Nu >= 1 (conventions section 2).
struct Horizon {
  /// Np: the samples the outputs are predicted over.
  Index prediction = 1;
  /// Nu: the moves planned; du(k+l) = 0 for l >= Nu.
  Index control = 1;
  /// Validates: throws InvalidArgument naming "horizon.control" or "horizon.prediction".
  static Horizon make(Index prediction, Index control);
};

/// Per-step weights of one subsystem's cost (11a): Q on outputs (symmetric positive
/// semidefinite), R on moves (symmetric positive definite).
template <typename Scalar>
struct Weights {
  /// Q_i (n_yi x n_yi), on the output tracking errors.
  Matrix<Scalar> Q;
  /// R_i (n_ui x n_ui), on the moves du_i.
  Matrix<Scalar> R;
  /// Validates; `field` prefixes the names in error messages (e.g. "weights[1]").
  static Weights make(Matrix<Scalar> Q, Matrix<Scalar> R, const std::string& field = "weights");
  /// Scalar weights q I and r I of the given sizes.
  static Weights diagonal(Index outputs, Scalar q, Index inputs, Scalar r);
  /// The weights in NewScalar (Q and R converted entry by entry; not validated again). Throws
  /// InvalidArgument naming `field` + ".Q" or ".R" when a finite entry overflows NewScalar or a
  /// nonzero one underflows to 0.
  template <typename NewScalar>
  Weights<NewScalar> cast(const std::string& field = "weights") const {
    return Weights<NewScalar>{detail::convert_matrix<NewScalar>(Q, field + ".Q"),
                              detail::convert_matrix<NewScalar>(R, field + ".R")};
  }
};

/// The three controllers of the paper (section 2.1, 2.2, 3).
enum class Scheme {
  Centralized,  ///< CMPC: one problem over all moves (eq. 10)
  Distributed,  ///< traditional noniterative DMPC (section 2.2)
  PlanningSet,  ///< CP-DMPC (section 3, eqs. 13-23)
};
/// "cmpc", "dmpc" or "cpdmpc".
const char* to_string(Scheme s);
/// Parses "cmpc", "dmpc" or "cpdmpc"; throws InvalidArgument naming `field` otherwise.
Scheme parse_scheme(const std::string& name, const std::string& field = "scheme");

/// How CP-DMPC rebuilds a peer's moves from the d_j(k-1) it received (conventions section 3).
enum class InteractionPrediction {
  Shifted,       ///< default: du_j(k+l|k-1) = beta_j^(l+1) d_j(k-1), l < Nu-1, and 0 at l = Nu-1
  PaperLiteral,  ///< eqs. (15)-(17), (24) as printed: du_j(k+l|k-1) = beta_j^l d_j(k-1)
};

/// What a controller tells the neighbours whose dynamics its state enters (a plant coupled
/// through its states, issue 11 part 2). Either way the message starts with the plan (DMPC:
/// the Nu n_u,i moves; CP-DMPC: d_i), as for input coupling; the variants differ in what
/// follows it. A controller none of whose listeners is state-coupled to it sends the plan alone.
enum class StateMessage {
  /// (a) its predicted trajectory dx_m,i(k+1|k), ..., dx_m,i(k+Np|k) (Np n_x,i numbers more),
  /// which a receiver shifts by the message's age: the classic noniterative DMPC message. It
  /// carries the sender's own prediction of its neighbours' effect on it.
  Trajectory,
  /// (b) its current dx_m,i(k) (n_x,i numbers more); a receiver rolls the sender's own dynamics
  /// dx_m,j(t+1) = A_m,jj dx_m,j(t) + B_m,jj du_j(t) out under the plan, so the sender's
  /// neighbours' effect on it is left out of the receiver's prediction.
  StatePlusPlan,
};
/// "trajectory" or "state_plus_plan".
const char* to_string(StateMessage m);
/// Parses "trajectory" or "state_plus_plan"; throws InvalidArgument naming `field` otherwise.
StateMessage parse_state_message(const std::string& name,
                                 const std::string& field = "state_message");

/// The move penalty of CP-DMPC's cost (conventions section 3).
enum class MovePenalty {
  PlanningSet,   ///< default: (11a) on the planning set, d^T (E^T Rbar E) d
  PaperPrinted,  ///< eq. (21) as printed: d^T R_i d
};

/// An optional terminal cost x(k+Np)' P x(k+Np) on the augmented state's deviation from its
/// set-point [0 ; r(k+Np)] (conventions section 5 / issue "terminal cost").
enum class TerminalCost {
  None,     ///< the paper's cost (11a)
  Riccati,  ///< P from the discrete algebraic Riccati equation of the controller's own
            ///< augmented model (A_i, B_ii, C_i' Q_i C_i, R_i); for CMPC the centralized one
};

/// What Tuning::uniform gives every subsystem, by name:
///
///     dmpc::UniformTuning<double> spec;
///     spec.horizon = dmpc::Horizon::make(15, 4);
///     spec.move_weight = 0.01;
///
/// (in C++20, `{.horizon = ..., .move_weight = 0.01}`; fields in this order).
template <typename Scalar>
struct UniformTuning {
  Horizon horizon;           ///< Np and Nu
  Scalar output_weight = 1;  ///< Q_i = output_weight * I (11a)
  Scalar move_weight = 1;    ///< R_i = move_weight * I (11a)
  Scalar beta = 1;           ///< beta_i of the planning set (eq. 13), CP-DMPC only
};

/// The control problem a controller solves besides the model: horizons, weights, planning set,
/// bounds and the paper-literal options. How it is solved is SolverOptions (control/options.hpp).
template <typename Scalar>
struct Tuning {
  /// Np and Nu, the same for every subsystem.
  Horizon horizon;
  std::vector<Weights<Scalar>> weights;  ///< one per subsystem
  std::vector<Scalar> beta;              ///< CP-DMPC planning-set parameter, one per subsystem
  /// How CP-DMPC predicts the peers' moves (default: consistent with their k-1 plans).
  InteractionPrediction interaction = InteractionPrediction::Shifted;
  /// CP-DMPC's move penalty (default: (11a) on the planning set).
  MovePenalty move_penalty = MovePenalty::PlanningSet;
  /// What DMPC and CP-DMPC controllers send about their states when the plant is coupled
  /// through its states (ignored for input coupling). The default, StatePlusPlan, is chosen by
  /// measurement on the building (docs/building.md): the same certificate and comfort as
  /// Trajectory within a few per cent, with 12-24 times fewer numbers per message.
  StateMessage state_message = StateMessage::StatePlusPlan;
  /// The terminal cost (default: none, the paper's cost).
  TerminalCost terminal_cost = TerminalCost::None;
  std::vector<Bounds<Scalar>> bounds;  ///< empty: unconstrained; else one per subsystem
  /// Solve the constrained problem (default) or only saturate the unconstrained move.
  ConstraintHandling constraint_handling = ConstraintHandling::Exact;
  /// What the plant applies to each subsystem's inputs while its controller is dead (issue 13,
  /// part 4): empty, every input holds; else one per subsystem. The survivors take a dead
  /// peer's fallback as a known input (LocalController::declare_dead); a fallback value lies
  /// within the subsystem's input bounds.
  std::vector<InputFallback<Scalar>> fallbacks;

  /// The same weights and beta for every subsystem (sizes taken from the model); validates
  /// the horizon.
  static Tuning uniform(const CoupledModel<Scalar>& model, const UniformTuning<Scalar>& spec);

  /// The tuning in NewScalar, e.g. `tuning.cast<float>()`: every weight, beta, bound and
  /// fallback converted (infinite bounds stay infinite), the horizon and the options copied;
  /// nothing is validated again (make_controller does). Throws InvalidArgument naming the
  /// field as validate() does ("weights[0].R", "beta[1]", "bounds[1].u_max",
  /// "bounds[0].output_penalty", "fallbacks[2].rate") when a finite number overflows
  /// NewScalar or a nonzero one underflows to 0. How it is solved (SolverOptions) is cast
  /// apart: SolverOptions::cast.
  template <typename NewScalar>
  Tuning<NewScalar> cast() const {
    Tuning<NewScalar> t;
    t.horizon = horizon;
    t.weights.reserve(weights.size());
    for (size_t i = 0; i < weights.size(); ++i)
      t.weights.push_back(
          weights[i].template cast<NewScalar>(detail::indexed("weights", Index(i))));
    t.beta.reserve(beta.size());
    for (size_t i = 0; i < beta.size(); ++i)
      t.beta.push_back(
          detail::convert_scalar<NewScalar>(beta[i], detail::indexed("beta", Index(i))));
    t.interaction = interaction;
    t.move_penalty = move_penalty;
    t.state_message = state_message;
    t.terminal_cost = terminal_cost;
    t.bounds.reserve(bounds.size());
    for (size_t i = 0; i < bounds.size(); ++i)
      t.bounds.push_back(bounds[i].template cast<NewScalar>(detail::indexed("bounds", Index(i))));
    t.constraint_handling = constraint_handling;
    t.fallbacks.reserve(fallbacks.size());
    for (size_t i = 0; i < fallbacks.size(); ++i)
      t.fallbacks.push_back(
          fallbacks[i].template cast<NewScalar>(detail::indexed("fallbacks", Index(i))));
    return t;
  }
};

/// Checks a tuning against a model (one weight pair per subsystem of the right sizes, finite
/// beta for the planning-set scheme). Throws InvalidArgument naming the field.
template <typename Scalar>
void validate(const Tuning<Scalar>& tuning, const CoupledModel<Scalar>& model, Scheme scheme);

/// What building one controller costs, estimated from the sizes alone (no allocation, and in
/// double so that no product of sizes can overflow).
struct BuildWork {
  double elements = 0;  ///< numbers held at the peak of the build
  double flops = 0;     ///< floating-point operations of the build
};

/// The cost of building the controller of subsystem `id` under `scheme` (for Centralized:
/// the one law over the merged plant; `id` is then ignored). O(neighbours of id) work; the
/// tuning's horizons must be valid (Horizon::make).
template <typename Scalar>
BuildWork estimate_build_work(const CoupledModel<Scalar>& model, const Tuning<Scalar>& tuning,
                              Scheme scheme, Index id);

/// Checks, before anything is built, that the controllers of `scheme` for this model and
/// tuning stay within `limits`: Np <= max_horizon (else InvalidArgument "horizon.prediction"),
/// and every controller's estimated build within max_elements and max_flops (else
/// InvalidArgument "horizon", naming the subsystem, the estimate and the limit). O(N + couplings).
template <typename Scalar>
void check_work(const CoupledModel<Scalar>& model, const Tuning<Scalar>& tuning, Scheme scheme,
                const WorkLimits& limits);

namespace detail {
/// The numbers subsystem j sends after its plan (state coupling, issue 11 part 2): Np n_x,j
/// (StateMessage::Trajectory) or n_x,j (StatePlusPlan) when some listener's dynamics contain
/// x_j, else 0. The one sizing the controllers and the receivers' trackers both use.
template <typename Scalar>
Index state_message_rows(const CoupledModel<Scalar>& model, Index j, StateMessage message,
                         Index Np) {
  for (Index l : model.graph().out(j))
    if (model.state_block(l, j) != nullptr)
      return message == StateMessage::Trajectory ? Np * model.states(j) : model.states(j);
  return 0;
}
}  // namespace detail

#ifndef DMPC_HEADER_ONLY
extern template struct Weights<double>;
extern template struct Weights<float>;
extern template struct Tuning<double>;
extern template struct Tuning<float>;
extern template void validate(const Tuning<double>&, const CoupledModel<double>&, Scheme);
extern template void validate(const Tuning<float>&, const CoupledModel<float>&, Scheme);
extern template BuildWork estimate_build_work(const CoupledModel<double>&, const Tuning<double>&,
                                              Scheme, Index);
extern template BuildWork estimate_build_work(const CoupledModel<float>&, const Tuning<float>&,
                                              Scheme, Index);
extern template void check_work(const CoupledModel<double>&, const Tuning<double>&, Scheme,
                                const WorkLimits&);
extern template void check_work(const CoupledModel<float>&, const Tuning<float>&, Scheme,
                                const WorkLimits&);
#endif

}  // namespace dmpc

#ifdef DMPC_HEADER_ONLY
#include "tuning-inl.hpp"
#endif
