// Bounds on inputs, moves and outputs (conventions section 5), and how a controller meets them.
#pragma once

#include <dmpc/core/types.hpp>

#include <cstdint>
#include <limits>
#include <string>

namespace dmpc {

/// Bounds of one subsystem, over the control horizon (u, du) and the prediction horizon (y).
/// An empty vector means "no bound of that kind"; single entries may be -inf / +inf.
/// Input and move bounds are hard; output bounds are soft: a violation v >= 0 of any output
/// bound at any step costs `output_penalty * v + output_penalty_quadratic * v^2` in the cost
/// (11a). The linear term makes the penalty exact: when the hard problem is feasible and the
/// penalty exceeds its multipliers, the soft solution is the hard one.
template <typename Scalar>
struct Bounds {
  /// Lower input levels (hard); u_max the upper ones.
  Vector<Scalar> u_min, u_max;  ///< n_ui entries each, absolute input levels
  /// Lower moves du = u(k) - u(k-1) (hard); du_max the upper ones.
  Vector<Scalar> du_min, du_max;  ///< n_ui entries each, moves per sample
  /// Lower outputs over the prediction horizon (soft); y_max the upper ones.
  Vector<Scalar> y_min, y_max;  ///< n_yi entries each, outputs (soft)
  /// Weight of the linear (exact) term of the soft-output penalty, per unit violation.
  Scalar output_penalty = Scalar(1e4);
  /// Weight of the quadratic term of the soft-output penalty.
  Scalar output_penalty_quadratic = Scalar(1);

  /// u_min or u_max is given.
  bool has_input_bounds() const { return u_min.size() > 0 || u_max.size() > 0; }
  /// du_min or du_max is given.
  bool has_move_bounds() const { return du_min.size() > 0 || du_max.size() > 0; }
  /// y_min or y_max is given.
  bool has_output_bounds() const { return y_min.size() > 0 || y_max.size() > 0; }
  /// No bound of any kind.
  bool empty() const { return !has_input_bounds() && !has_move_bounds() && !has_output_bounds(); }

  /// The bounds in NewScalar: every entry and both penalties converted; an infinite entry
  /// stays infinite, an empty vector empty. Throws InvalidArgument naming `field` + ".u_min",
  /// ".u_max", ".du_min", ".du_max", ".y_min", ".y_max", ".output_penalty" or
  /// ".output_penalty_quadratic" when a finite number overflows NewScalar or a nonzero one
  /// underflows to 0.
  template <typename NewScalar>
  Bounds<NewScalar> cast(const std::string& field = "bounds") const {
    Bounds<NewScalar> b;
    b.u_min = detail::convert_matrix<NewScalar>(u_min, field + ".u_min");
    b.u_max = detail::convert_matrix<NewScalar>(u_max, field + ".u_max");
    b.du_min = detail::convert_matrix<NewScalar>(du_min, field + ".du_min");
    b.du_max = detail::convert_matrix<NewScalar>(du_max, field + ".du_max");
    b.y_min = detail::convert_matrix<NewScalar>(y_min, field + ".y_min");
    b.y_max = detail::convert_matrix<NewScalar>(y_max, field + ".y_max");
    b.output_penalty = detail::convert_scalar<NewScalar>(output_penalty, field + ".output_penalty");
    b.output_penalty_quadratic = detail::convert_scalar<NewScalar>(
        output_penalty_quadratic, field + ".output_penalty_quadratic");
    return b;
  }
};

/// How a controller treats its bounds.
enum class ConstraintHandling {
  Exact,     ///< solve the constrained problem (closed-form clamp, box FGM or dense QP)
  Saturate,  ///< NOT a constrained MPC: compute the unconstrained law, then clip the applied
             ///< move and input to the bounds (output bounds are ignored). The broadcast plan
             ///< is the one of the applied move: DMPC sends the clipped first move followed by
             ///< the unconstrained plan's tail, CP-DMPC the clipped d_i (eq. 13)
};
/// "exact" or "saturate".
const char* to_string(ConstraintHandling h);

/// Status of the last constrained step.
enum class StepStatus {
  Unconstrained,   ///< no bounds configured: the closed form (eq. 23)
  Solved,          ///< constrained optimum found (hard bounds met, soft ones as cheap as possible)
  SoftViolated,    ///< solved, but an output bound is violated (the softened problem's answer)
  Saturated,       ///< Saturate mode: the move or the input was clipped
  IterationLimit,  ///< the solver stopped at its limit; its best feasible iterate is applied
  Infeasible,      ///< the hard bounds cannot all be met; the unconstrained move is applied,
                   ///< clipped to the move bounds and then to the input bounds (the input
                   ///< range wins); the broadcast plan is that clipped move followed by the
                   ///< unconstrained plan's tail (DMPC), or the clipped d_i (CP-DMPC)
};
/// The status as a lower-case identifier ("unconstrained", "solved", "soft_violated", ...).
const char* to_string(StepStatus s);

/// What one constrained step reports.
template <typename Scalar>
struct StepReport {
  /// How the local problem met its bounds.
  StepStatus status = StepStatus::Unconstrained;
  Index iterations = 0;             ///< solver iterations (0 for the closed forms)
  Scalar max_output_violation = 0;  ///< largest predicted soft-bound violation
};

namespace detail {
/// Throws InvalidArgument("bounds[i]") unless `now` has the kinds of bounds (input, move,
/// output) that `was` has: a bound schedule changes values, not which bounds exist.
template <typename Scalar>
void require_same_kinds(const Bounds<Scalar>& was, const Bounds<Scalar>& now, Index i) {
  if (was.has_input_bounds() != now.has_input_bounds() ||
      was.has_move_bounds() != now.has_move_bounds() ||
      was.has_output_bounds() != now.has_output_bounds())
    throw InvalidArgument(indexed("bounds", i),
                          "a bound schedule changes the values of the bounds the controller was "
                          "built with, not which kinds exist (input, move, output bounds)");
}
}  // namespace detail

}  // namespace dmpc

#ifdef DMPC_HEADER_ONLY
#include "constraints-inl.hpp"
#endif
