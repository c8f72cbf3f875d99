// A warm-started primal active-set solver for box-constrained QPs:
//   min 0.5 z'Hz + f'z   s.t.   lower <= z <= upper,   H symmetric positive definite.
// The primal method of Nocedal & Wright (2006), Alg. 16.3, specialised to bounds: the working
// set fixes some variables at a bound, the others ("free") take the Newton step of the reduced
// problem, shortened by the ratio test. A QP of an MPC sequence differs little from the
// previous one, so the previous active set is a good start (the "hot start" of Ferreau, Bock
// and Diehl 2008, Int. J. Robust Nonlinear Control 18(8)): solve() takes it, and keeps the
// Cholesky factor of the free block from one solve to the next.
#pragma once

#include <dmpc/core/types.hpp>
#include <dmpc/solvers/qp.hpp>

#include <cmath>
#include <limits>
#include <vector>

namespace dmpc {

/// Settings of ActiveSetBoxQpSolver; validated by setup() (fields "settings.max_iterations",
/// "settings.tolerance", "settings.max_condition").
template <typename Scalar>
struct ActiveSetSettings {
  /// Active-set changes (bounds added + bounds dropped) per solve, >= 1. A cold start needs
  /// about as many as there are active bounds at the optimum, a wrong warm start up to twice
  /// the number of variables.
  Index max_iterations = 10000;
  /// Relative tolerance on the sign of the multipliers, > 0 and finite (see
  /// ActiveSetBoxQpSolver::solve). The method is exact, so the default is a small multiple
  /// of the rounding error: 1000 eps (2.2e-13 for double, 1.2e-4 for float).
  Scalar tolerance = Scalar(1000) * std::numeric_limits<Scalar>::epsilon();
  /// condition_estimate() above this sets ill_conditioned(); > 1 and finite. Default
  /// 1 / sqrt(eps) (6.7e7 for double, 2.9e3 for float): beyond it, the free variables of the
  /// answer may have lost more than half of their digits.
  Scalar max_condition = Scalar(1) / std::sqrt(std::numeric_limits<Scalar>::epsilon());
};

/// Primal active-set method for  min 0.5 z'Hz + f'z  s.t.  lower <= z <= upper, H symmetric
/// positive definite (Nocedal & Wright 2006, Alg. 16.3, on bounds):
///  1. from a feasible z and a working set W (variables held at a bound), the free variables
///     F take the minimiser of the QP with W held, x_F = -H_FF^{-1} (f_F + H_FW z_W);
///  2. the step p = x_F - z_F is shortened to the longest feasible one (ratio test); a
///     blocking bound joins W (a partial step), otherwise z_F = x_F (a full step);
///  3. after a full step, the multipliers of W are the gradient entries g_W = (Hz + f)_W: if
///     every one has the right sign (g_i >= 0 at a lower bound, <= 0 at an upper one) within
///     the tolerance, z is the optimum (KKT); else the bound with the most negative
///     multiplier leaves W.
/// The objective decreases strictly on every step of nonzero length, so a working set never
/// comes back, except through steps of length zero at a degenerate point; while the steps
/// have length zero, the bound that joins or leaves is the one of smallest index (Bland's
/// rule, 1977), which excludes cycling. Ties in the ratio test go to the smallest index too.
///
/// The free block is kept as a Cholesky factor H_FF = L L' in the order the variables became
/// free (Gill, Golub, Murray, Saunders 1974, Math. Comp. 28): a variable that becomes free is
/// a new last row of L (one triangular solve, O(|F|^2)); a variable that joins W is a deleted
/// row and column k of L, which leaves the trailing block to be updated by the rank-one
/// change L33 L33' + l32 l32' (O((|F| - k) |F|) with the shift of the rows below k). Nothing
/// is refactored while the method runs, and the factor is kept from one solve to the next: a
/// warm start that differs from the previous final working set in a few variables costs a few
/// such updates (a full refactorisation, |F|^3 / 6, when it differs in many).
template <typename Scalar>
class ActiveSetBoxQpSolver {
 public:
  /// The settings type (ActiveSetSettings).
  using Settings = ActiveSetSettings<Scalar>;
  /// A working set: one BoundState per variable.
  using ActiveSet = std::vector<BoundState>;

  ActiveSetBoxQpSolver() = default;
  /// setup(H, settings).
  explicit ActiveSetBoxQpSolver(const Matrix<Scalar>& H, const Settings& settings = Settings()) {
    setup(H, settings);
  }

  /// Validates H exactly as BoxQpSolver::setup does (non-empty, square, finite, symmetric to
  /// sqrt(eps) max|H_ij|, lambda_min > n eps lambda_max; field "H") and the settings; uses
  /// 0.5 (H + H'). Factors H once and preallocates all workspace; the working set is then
  /// empty (every variable free).
  void setup(const Matrix<Scalar>& H, const Settings& settings = Settings());

  /// Solves from the working set `warm` (size n, or empty for "every variable free") and the
  /// point `z` (size n, finite): a variable marked Lower (Upper) starts at its lower (upper)
  /// bound, unless that bound is infinite (it then starts free), a free one at z_i projected
  /// into [lower_i, upper_i]; a variable with lower_i == upper_i is always held. Any working
  /// set is accepted (right, wrong, empty or full) and leads to the same optimum; the closer it
  /// is to the final one, the fewer iterations. `z` holds the solution on return, and
  /// active_set() the final working set, to warm start the next solve. `warm` may be
  /// active_set() itself.
  ///
  /// `lower` may hold -infinity and `upper` +infinity. Throws InvalidArgument for a wrong size
  /// or a non-finite entry ("f", "z"), a wrong size ("warm", "lower", "upper"), NaN or an
  /// impossible infinity in a bound ("lower[i]", "upper[i]") and lower[i] > upper[i]
  /// ("lower[i]"); throws std::logic_error before setup().
  ///
  /// Stopping criterion (Solved): z is the minimiser with the final working set held, and
  /// every held bound's multiplier has the right sign within
  ///   tolerance * max(1, ||f||_inf, ||Hz||_inf);
  /// z is then a KKT point, the optimum up to rounding. result.iterations counts active-set
  /// changes in the method (not the changes the warm start made to the stored factor);
  /// primal_residual is the (zero) bound violation; dual_residual is the largest KKT violation
  /// with the multipliers of multipliers(): |(Hz + f)_i| on free variables, the wrong-signed
  /// part of (Hz + f)_i on held ones. IterationLimit: settings.max_iterations changes were made
  /// first, z is the last (feasible) iterate. NumericalFailure: a non-finite value, or a free
  /// block whose Cholesky factor broke down (z is then the last finite feasible iterate).
  /// Allocation-free.
  QpResult<Scalar> solve(const Eigen::Ref<const Vector<Scalar>>& f,
                         const Eigen::Ref<const Vector<Scalar>>& lower,
                         const Eigen::Ref<const Vector<Scalar>>& upper,
                         Eigen::Ref<Vector<Scalar>> z, const ActiveSet& warm);

  /// solve(f, lower, upper, z, active_set()): warm started from the final working set of the
  /// previous solve (every variable free after setup()) and from z.
  QpResult<Scalar> solve(const Eigen::Ref<const Vector<Scalar>>& f,
                         const Eigen::Ref<const Vector<Scalar>>& lower,
                         const Eigen::Ref<const Vector<Scalar>>& upper,
                         Eigen::Ref<Vector<Scalar>> z) {
    return solve(f, lower, upper, z, state_);
  }

  /// The working set at the end of the last solve (size n; every variable free after setup()).
  /// At a Solved return, Lower / Upper are exactly the variables held at a bound.
  const ActiveSet& active_set() const { return state_; }
  /// Multipliers lambda (size n) of the last solve, in DenseQpSolver's convention
  /// H z + f + lambda = 0 with lambda_i <= 0 at a lower bound, >= 0 at an upper bound (any sign
  /// for a fixed variable), 0 for a free variable.
  const Vector<Scalar>& multipliers() const { return lambda_; }
  /// Estimate of the 2-norm condition number of the final free block H_FF of the last solve:
  /// (max_i L_ii / min_i L_ii)^2 of its Cholesky factor, a lower bound on cond(H_FF), which is
  /// itself at most cond(H) = lipschitz() / strong_convexity() (Cauchy interlacing). 1 when no
  /// variable is free.
  Scalar condition_estimate() const { return condition_; }
  /// condition_estimate() > settings.max_condition: the answer's free variables may be
  /// inaccurate even though the KKT conditions hold.
  bool ill_conditioned() const { return condition_ > settings_.max_condition; }

  /// setup() has run.
  bool is_setup() const { return n_ > 0; }
  /// n, the number of variables (0 before setup()).
  Index size() const { return n_; }
  /// The settings of the last setup().
  const Settings& settings() const { return settings_; }
  Scalar lipschitz() const { return L_; }          ///< lambda_max(H)
  Scalar strong_convexity() const { return mu_; }  ///< lambda_min(H)

 private:
  // Factor maintenance (the invariants: state_[i] == Free exactly when pos_[i] >= 0, and
  // free_[pos_[i]] == i, while factor_valid_).
  bool append_free(Index i);  // variable i becomes the last row of L; false on breakdown
  void remove_free(Index i);  // deletes i's row and column from L (rank-one update)
  bool refactor();            // L from scratch for the free variables in index order
  bool sync_factor();         // brings L to the free set of state_ (updates or refactor)
  void update_condition();

  Settings settings_;
  Index n_ = 0;
  Index nf_ = 0;  // number of free variables = size of the factor
  bool factor_valid_ = false;
  Matrix<Scalar> H_;
  Matrix<Scalar> chol_;  // L of H_FF in its top-left nf_ x nf_ lower triangle
  Matrix<Scalar> full_;  // L of H (every variable free, index order), copied on cold starts
  Scalar L_ = 0, mu_ = 0, condition_ = 1;
  // r_ = f + H_{:,W} z_W; x_: the reduced minimiser in factor order; g_ = H z + f.
  Vector<Scalar> z_, r_, x_, g_, w_, lambda_;
  Eigen::Matrix<Index, Eigen::Dynamic, 1> free_;  // factor position -> variable
  Eigen::Matrix<Index, Eigen::Dynamic, 1> pos_;   // variable -> factor position, -1 when held
  ActiveSet state_;                               // the working set
};

#ifndef DMPC_HEADER_ONLY
extern template class ActiveSetBoxQpSolver<double>;
extern template class ActiveSetBoxQpSolver<float>;
#endif

}  // namespace dmpc

#ifdef DMPC_HEADER_ONLY
#include "active_set-inl.hpp"
#endif
