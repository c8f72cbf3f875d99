// The constrained step of one local controller (conventions section 5). Internal to
// LocalController, public so that tests and benchmarks can reach the pieces.
#pragma once

#include <dmpc/control/constraints.hpp>
#include <dmpc/control/options.hpp>
#include <dmpc/solvers/active_set.hpp>
#include <dmpc/solvers/qp.hpp>

#include <vector>

namespace dmpc {
namespace detail {

/// What the constrained step needs from the controller, all offline.
template <typename Scalar>
struct ConstraintData {
  bool planning_set = false;  ///< decision is d_i (plan = E_i d_i), else the plan itself
  Index nu = 0, ny = 0, Np = 1, Nu = 1;
  Scalar beta = Scalar(1);
  Matrix<Scalar> plan_map;    ///< G: plan over Nu = G theta
  Matrix<Scalar> output_map;  ///< Phi_y: predicted outputs over Np per unit theta
  Matrix<Scalar> hessian;     ///< H of 0.5 theta' H theta + f' theta (f = -H theta_unconstrained)
  Bounds<Scalar> bounds;
  ConstraintHandling handling = ConstraintHandling::Exact;
  SolverOptions<Scalar> solver;
};

/// Which method solves the constrained problem; chosen once, from which bounds are present.
enum class ConstraintPath {
  None,         ///< no bounds
  Saturate,     ///< ConstraintHandling::Saturate
  Clamp,        ///< CP-DMPC, n_ui = 1, hard bounds only: clamp of the closed form (exact)
  Scalar1D,     ///< CP-DMPC, n_ui = 1, with soft outputs: exact convex piecewise minimisation
  BoxDecision,  ///< box in theta (DMPC/CMPC move bounds only; CP-DMPC n_ui > 1 hard bounds only)
  BoxLevels,    ///< DMPC/CMPC input bounds only: box in the input levels u(k..k+Nu-1)
  Dense,        ///< everything else (and the box problems with BoxSolver::DualActiveSet):
                ///< dense QP (Goldfarb-Idnani) with slacks for soft outputs
  SoftBox,      ///< soft outputs whose hard bounds are a box (in the moves, the input levels or
                ///< d_i; CP-DMPC n_ui > 1): the penalised cost minimised directly over the
                ///< box by an active-set method on the decision alone, no slack variables
                ///< (the Dense problem's optimum; docs/constraints.md)
};
const char* to_string(ConstraintPath p);

/// Checks one subsystem's bounds (sizes, NaN, inverted pairs, penalties); names `field`.
template <typename Scalar>
void check_bounds(const Bounds<Scalar>& b, Index nu, Index ny, const std::string& field);

template <typename Scalar>
class ConstrainedSolver {
 public:
  /// Validates the bounds (sizes, NaN, inverted, field names "bounds.u_min" ...) and sets up.
  void setup(const ConstraintData<Scalar>& data, const std::string& field);

  /// A bound schedule's new values (the kinds, input, move, output, must be those of setup;
  /// the caller checks that): validated as setup validates them (InvalidArgument naming
  /// `field`.u_min, ...; nothing changes then), and taken in place, keeping the maps and
  /// factors, when the quadratic output penalty is unchanged (no setup matrix depends on the
  /// values); the warm start is forgotten (reset()). Returns false and changes nothing when
  /// the penalty differs: that needs setup.
  bool update_bounds(const Bounds<Scalar>& bounds, const std::string& field);

  ConstraintPath path() const { return path_; }
  bool active() const { return path_ != ConstraintPath::None; }
  /// True when solve() needs the free output response (output bounds configured).
  bool needs_free_output() const { return needs_free_output_; }

  /// theta: in, the unconstrained optimum; out, the constrained decision, which the controller
  /// both applies (first n_ui entries) and broadcasts; a clipped first move keeps the rest of
  /// the unconstrained decision (Saturate mode, Infeasible fallback). u_prev = u_i(k-1);
  /// y_free = predicted outputs over Np with no own moves (only read if needs_free_output()).
  StepReport<Scalar> solve(Eigen::Ref<Vector<Scalar>> theta,
                           const Eigen::Ref<const Vector<Scalar>>& u_prev,
                           const Eigen::Ref<const Vector<Scalar>>& y_free);

  /// Forgets the warm start carried from sample to sample (the previous box solution, with
  /// BoxSolver::ActiveSet the working set, on the Dense path the active rows and factors of
  /// DenseQpSolver::solve_warm): the next solve starts as the first one did.
  void reset();

 private:
  bool decision_box(const Eigen::Ref<const Vector<Scalar>>& u_prev);
  bool saturate_first_move(Eigen::Ref<Vector<Scalar>> theta,
                           const Eigen::Ref<const Vector<Scalar>>& u_prev) const;
  Scalar scalar_soft_minimum(Scalar h, Scalar f, Scalar lo, Scalar hi,
                             const Eigen::Ref<const Vector<Scalar>>& y_free, Scalar& violation);

  ConstraintData<Scalar> d_;
  ConstraintPath path_ = ConstraintPath::None;
  bool needs_free_output_ = false;
  Index nd_ = 0, nsoft_ = 0;
  Vector<Scalar> u_lo_, u_hi_, du_lo_, du_hi_, y_lo_, y_hi_;  // per subsystem, +-inf filled
  Vector<Scalar> du_coef_, u_coef_;                           // planning set: beta^l, sum beta^m
  Matrix<Scalar> levels_from_decision_, hessian_levels_map_;  // BoxLevels: theta = D z - c
  BoxQpSolver<Scalar> box_;
  ActiveSetBoxQpSolver<Scalar> active_set_;                   // BoxSolver::ActiveSet
  typename ActiveSetBoxQpSolver<Scalar>::ActiveSet working_;  // its warm start, kept across samples
  bool use_active_set_ = false;
  Vector<Scalar> scale_;  // Jacobi scaling of the box problems
  DenseQpSolver<Scalar> dense_;
  Index row_du_ = -1, row_u_ = -1, row_y_ = -1, row_s_ = -1;
  // SoftBox: min 0.5 z'Hz + f'z + sum_r p(t_r), t_r = y0_r + a_r'z, over lo <= z <= hi, with
  // p(t) = (rho/2) v + (rho2/2) v^2 and v the distance of t to [y_lo, y_hi] (half the cost
  // (11a), as the Dense QP). See solve_soft_box.
  bool setup_dense_ = false;               // the Dense solver is set up (SoftBox falls back to it)
  bool soft_levels_ = false;               // z = input levels (theta = D z - c), else z = theta
  bool soft_model(Index& solves);          // the minimiser on the working set
  bool solve_soft_box(Index& iterations);  // false: not solved, the Dense QP takes over
  void soft_set_row(Index r, signed char state);
  Scalar soft_row_cap(Index r, bool high) const;
  Matrix<Scalar> sb_H_, sb_A_, sb_At_, sb_M_, sb_L_, sb_Y_, sb_S_;
  Vector<Scalar> sb_y0_, sb_lo_row_, sb_hi_row_, sb_t_, sb_dt_, sb_coef_, sb_fv_, sb_z_, sb_zs_,
      sb_p_, sb_g_, sb_v_, sb_w_, sb_b_, sb_lo_, sb_hi_, sb_f_, sb_rnorm_;
  std::vector<signed char> sb_row_, sb_var_;
  std::vector<Index> sb_free_, sb_kink_;
  Index sb_updates_ = 0;  // rank-one changes of sb_M_ since it was rebuilt
  // workspace
  Vector<Scalar> f_, lo_, hi_, z_, warm_, theta_unc_, breaks_;
};

#ifndef DMPC_HEADER_ONLY
extern template void check_bounds(const Bounds<double>&, Index, Index, const std::string&);
extern template void check_bounds(const Bounds<float>&, Index, Index, const std::string&);
extern template class ConstrainedSolver<double>;
extern template class ConstrainedSolver<float>;
#endif

}  // namespace detail
}  // namespace dmpc

#ifdef DMPC_HEADER_ONLY
#include "constrained_solver-inl.hpp"
#endif
