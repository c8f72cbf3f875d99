// Small dense convex QP solvers (no QP solver is packaged for Debian 12):
//  - BoxQpSolver:   projected fast gradient method (Richter, Jones, Morari 2012, IEEE TAC 57(6))
//                   for  min 0.5 z'Hz + f'z  s.t.  lower <= z <= upper.
//  - DenseQpSolver: dual active-set method of Goldfarb and Idnani (1983, Math. Prog. 27)
//                   for  min 0.5 z'Hz + f'z  s.t.  lower <= G z <= upper  (row-wise).
// Both need H symmetric positive definite. H (and G) are fixed by setup(), which validates
// them, factors once and preallocates; solve() then allocates no memory.
#pragma once

#include <dmpc/core/types.hpp>

#include <Eigen/Cholesky>

#include <cmath>
#include <limits>
#include <vector>

namespace dmpc {

/// How a QP solve (BoxQpSolver, DenseQpSolver) ended.
enum class QpStatus {
  Solved,            ///< the documented stopping criterion of the solver is met
  IterationLimit,    ///< settings.max_iterations reached first; z is the last iterate
  Infeasible,        ///< the constraints admit no point (DenseQpSolver only)
  NumericalFailure,  ///< a non-finite value appeared; z is the last finite iterate (or zero)
};

/// "Solved", "IterationLimit", "Infeasible" or "NumericalFailure".
inline const char* to_string(QpStatus status) noexcept {
  switch (status) {
    case QpStatus::Solved: return "Solved";
    case QpStatus::IterationLimit: return "IterationLimit";
    case QpStatus::Infeasible: return "Infeasible";
    case QpStatus::NumericalFailure: return "NumericalFailure";
  }
  return "Unknown";
}

/// Where a variable stands in a working set: the box solvers' warm starts (BoxQpSolver,
/// ActiveSetBoxQpSolver: one per variable; DenseQpSolver lists its active rows, ActiveRow).
enum class BoundState : signed char {
  Free = 0,   ///< not held at a bound: moves with the Newton step of the free variables
  Lower = 1,  ///< held at its lower bound (also a fixed variable, lower == upper)
  Upper = 2,  ///< held at its upper bound
};

/// "free", "lower" or "upper".
inline const char* to_string(BoundState state) noexcept {
  switch (state) {
    case BoundState::Free: return "free";
    case BoundState::Lower: return "lower";
    case BoundState::Upper: return "upper";
  }
  return "unknown";
}

/// Outcome of one solve. The residuals and the objective belong to the returned z and are
/// never NaN: a value that would not be finite is reported as +infinity (status then says
/// NumericalFailure).
template <typename Scalar>
struct QpResult {
  /// How the solve ended.
  QpStatus status = QpStatus::NumericalFailure;
  /// The solver's iterations (gradient steps, or active-set changes); see the solver.
  Index iterations = 0;
  Scalar primal_residual = 0;  ///< max constraint violation (absolute)
  Scalar dual_residual = 0;    ///< solver-specific stationarity measure, see the solver
  Scalar objective = 0;        ///< 0.5 z'Hz + f'z at the returned z
};

namespace detail {
/// sqrt(machine epsilon): 1.5e-8 for double, 3.5e-4 for float.
template <typename Scalar>
Scalar default_qp_tolerance() {
  return std::sqrt(std::numeric_limits<Scalar>::epsilon());
}
}  // namespace detail

/// How BoxQpSolver decides that it is done (see BoxQpSolver::solve for what each guarantees).
enum class FgmStopping {
  /// Default: the gradient map, relative to the size of the gradient, below `tolerance`. Cheap,
  /// but says nothing absolute about the distance to the optimum.
  Relative,
  /// ||z - z*||_2 <= `accuracy`, certified at run time by the gradient map and the strong
  /// convexity of the QP: ||z - z*||_2 <= ||g(z)||_2 / mu.
  Absolute,
  /// A fixed number of steps, certified_iterations(accuracy, diameter of the box), computed
  /// before the first step from the worst-case rate (Richter, Jones, Morari 2012): no test in
  /// the loop, the same count for every QP with the same box; then ||z - z*||_2 <= `accuracy`.
  Certified,
};

/// "relative", "absolute" or "certified".
inline const char* to_string(FgmStopping stopping) noexcept {
  switch (stopping) {
    case FgmStopping::Relative: return "relative";
    case FgmStopping::Absolute: return "absolute";
    case FgmStopping::Certified: return "certified";
  }
  return "unknown";
}

/// Settings of BoxQpSolver; validated by setup() (fields "settings.max_iterations",
/// "settings.tolerance", "settings.stopping", "settings.accuracy").
template <typename Scalar>
struct BoxQpSettings {
  Index max_iterations = 10000;  ///< gradient steps, >= 1
  /// Relative tolerance on the gradient map, > 0 and finite (FgmStopping::Relative; see
  /// BoxQpSolver::solve).
  Scalar tolerance = detail::default_qp_tolerance<Scalar>();
  /// The stopping rule; the default keeps the relative rule.
  FgmStopping stopping = FgmStopping::Relative;
  /// FgmStopping::Absolute and Certified: the guaranteed bound on the Euclidean distance
  /// ||z - z*||_2 of the returned z to the exact optimum z*, > 0 and finite (checked only for
  /// those rules). Below about eps * ||H z* + f|| / mu, rounding in the gradient map can keep
  /// Absolute from ever stopping (IterationLimit).
  Scalar accuracy = Scalar(1e-6);
};

/// Settings of DenseQpSolver; validated by setup().
template <typename Scalar>
struct DenseQpSettings {
  Index max_iterations = 1000;  ///< active-set changes (additions + drops), >= 1
  /// Relative primal feasibility tolerance, > 0 and finite (see DenseQpSolver::solve).
  Scalar tolerance = detail::default_qp_tolerance<Scalar>();
};

/// Projected fast gradient method for  min 0.5 z'Hz + f'z  s.t.  lower <= z <= upper,
/// H symmetric positive definite (Richter, Jones, Morari 2012, Alg. "FGM" with the constant
/// momentum of the strongly convex case):
///   z_{k+1} = P(y_k - (H y_k + f) / L),   y_{k+1} = z_{k+1} + beta (z_{k+1} - z_k),
///   L = lambda_max(H), mu = lambda_min(H), beta = (sqrt(L) - sqrt(mu)) / (sqrt(L) + sqrt(mu)),
/// P the projection onto the box. Every iterate z_k is feasible.
template <typename Scalar>
class BoxQpSolver {
 public:
  /// The settings type (BoxQpSettings).
  using Settings = BoxQpSettings<Scalar>;
  /// A working set: one BoundState per variable (as ActiveSetBoxQpSolver's).
  using ActiveSet = std::vector<BoundState>;

  BoxQpSolver() = default;
  /// setup(H, settings).
  explicit BoxQpSolver(const Matrix<Scalar>& H, const Settings& settings = Settings()) {
    setup(H, settings);
  }

  /// Validates H (non-empty, square, finite, symmetric to a relative tolerance sqrt(eps) of
  /// max|H_ij|, positive definite: lambda_min > n eps lambda_max) and the settings; throws
  /// InvalidArgument naming "H" or "settings.<field>". Uses 0.5 (H + H'). Computes L, mu and
  /// beta once and preallocates all workspace.
  void setup(const Matrix<Scalar>& H, const Settings& settings = Settings());

  /// Solves for the current H. `z` is the warm start on entry (projected into the box first;
  /// it must have size n and be finite) and holds the solution on return. `lower` may hold
  /// -infinity and `upper` +infinity for an unbounded side; lower[i] == upper[i] fixes z_i.
  /// Throws InvalidArgument for a wrong size or non-finite entry ("f", "z", "lower", "upper"),
  /// NaN or an impossible infinity in a bound ("lower[i]", "upper[i]") and lower[i] > upper[i]
  /// ("lower[i]"); throws std::logic_error before setup().
  ///
  /// Stopping criterion (Solved), with the gradient map at the returned z
  ///   g(z) = L (z - P(z - (Hz + f) / L)),
  /// which is 0 exactly at the optimum z* and, unlike the raw gradient, continuous at the
  /// bounds:
  ///  - FgmStopping::Relative (default): ||g(z)||_inf <= tolerance * max(1, ||f||_inf,
  ///    ||Hz||_inf). The answer is within ||g(z)||_2 / mu of z* (below), but that bound is not
  ///    what the tolerance sets: on an ill-conditioned H it can be far larger than tolerance.
  ///  - FgmStopping::Absolute: ||g(z)||_2 <= mu * accuracy, which guarantees
  ///    ||z - z*||_2 <= accuracy. Proof: z+ = P(z - (Hz + f) / L) is the exact minimiser of the
  ///    same box QP with f replaced by f - e, e = (I - H / L) g(z) (its optimality condition),
  ///    and the minimiser of a mu-strongly convex QP moves by at most ||e||_2 / mu when f moves
  ///    by e, so ||z+ - z*||_2 <= (1 - mu / L) ||g(z)||_2 / mu; with ||z - z+||_2 = ||g||_2 / L,
  ///    ||z - z*||_2 <= ||g(z)||_2 / mu. (Up to the rounding in computing g(z) and mu.)
  ///  In both, the test is tried on z_{k+1} (one extra product) only when the gradient map at
  ///  y_k already passes; a warm start that passes is returned with 0 iterations.
  ///  - FgmStopping::Certified: exactly certified_iterations(accuracy, ||upper - lower||_2)
  ///    steps, with no test in the loop, the momentum restarted after the first step (y_1 =
  ///    z_1); then ||z - z*||_2 <= accuracy for every f and every warm start in the box (see
  ///    certified_iterations). Needs finite bounds (else InvalidArgument naming "lower[i]" or
  ///    "upper[i]"); IterationLimit when the count exceeds settings.max_iterations (z is then
  ///    the iterate after max_iterations steps).
  /// result.iterations counts gradient steps; dual_residual = ||g(z)||_inf; primal_residual is
  /// the (zero) bound violation. Allocation-free.
  QpResult<Scalar> solve(const Eigen::Ref<const Vector<Scalar>>& f,
                         const Eigen::Ref<const Vector<Scalar>>& lower,
                         const Eigen::Ref<const Vector<Scalar>>& upper,
                         Eigen::Ref<Vector<Scalar>> z);

  /// The same, warm started from a working set as ActiveSetBoxQpSolver is (the box solvers'
  /// common interface): a variable marked Lower (Upper) in `warm` (size n, or empty) starts at
  /// that bound when it is finite, the others at z; then as solve(). The method itself keeps no
  /// working set. Throws InvalidArgument("warm") for a wrong size. Allocation-free.
  QpResult<Scalar> solve(const Eigen::Ref<const Vector<Scalar>>& f,
                         const Eigen::Ref<const Vector<Scalar>>& lower,
                         const Eigen::Ref<const Vector<Scalar>>& upper,
                         Eigen::Ref<Vector<Scalar>> z, const ActiveSet& warm);

  /// The bounds the answer of the last solve sits on (size n; every variable Free after
  /// setup()): Lower where z_i == lower_i, Upper where z_i == upper_i (the projection puts an
  /// iterate exactly on a bound), Free elsewhere. A warm start for the next solve, of this or
  /// of another box solver.
  const ActiveSet& active_set() const { return state_; }

  /// setup() has run.
  bool is_setup() const { return n_ > 0; }
  /// n, the number of variables (0 before setup()).
  Index size() const { return n_; }
  /// The settings of the last setup().
  const Settings& settings() const { return settings_; }
  Scalar lipschitz() const { return L_; }          ///< lambda_max(H)
  Scalar strong_convexity() const { return mu_; }  ///< lambda_min(H)
  Scalar momentum() const { return beta_; }        ///< (sqrt(L) - sqrt(mu)) / (sqrt(L) + sqrt(mu))

  /// The worst-case number of steps after which ||z_k - z*||_2 <= accuracy for every QP with
  /// this H, any f and any start in a box of Euclidean diameter `diameter` (= ||upper -
  /// lower||_2), for the iteration of FgmStopping::Certified (momentum restarted after the
  /// first step). With kappa = L / mu and q = 1 - 1 / sqrt(kappa):
  ///   0 if diameter <= accuracy, else 1 if q = 0, else 1 + ceil(ln(kappa diameter^2 /
  ///   accuracy^2) / -ln q).
  /// Derivation, in the manner of Richter, Jones and Morari (2012, IEEE TAC 57(6)): the first
  /// step z_1 = P(z_0 - (H z_0 + f) / L) satisfies f(z_1) - f* + L/2 ||z_1 - z*||^2 <=
  /// L/2 ||z_0 - z*||^2 (the proximal-gradient inequality, Beck 2017, Thm 10.16); from z_1 the
  /// constant-momentum scheme (Nesterov 2004, scheme 2.2.19 with the gradient mapping of
  /// section 2.2.4) gives f(z_k) - f* <= q^(k-1) (f(z_1) - f* + mu/2 ||z_1 - z*||^2); strong
  /// convexity at the constrained optimum gives mu/2 ||z_k - z*||^2 <= f(z_k) - f*; and
  /// ||z_0 - z*||_2 <= diameter. So ||z_k - z*||^2 <= kappa q^(k-1) diameter^2. Throws
  /// InvalidArgument naming "accuracy" or "diameter" unless both are > 0 and finite (and
  /// std::logic_error before setup()); returns std::numeric_limits<Index>::max() when the count
  /// does not fit in an Index.
  Index certified_iterations(Scalar accuracy, Scalar diameter) const;

 private:
  struct Eval {
    Scalar gradient_map = 0, gradient_map_2 = 0, scale = 0, objective = 0;  // _2: 2-norm
  };
  // The test of the stopping rule on an evaluated point (Relative or Absolute).
  bool passes(Scalar map_inf, Scalar map_2, Scalar scale) const;
  // Gradient map, its scale and the objective at `point` (uses Hv_, gv_, wv_).
  Eval evaluate(const Vector<Scalar>& point, const Eigen::Ref<const Vector<Scalar>>& f,
                const Eigen::Ref<const Vector<Scalar>>& lower,
                const Eigen::Ref<const Vector<Scalar>>& upper);

  Settings settings_;
  Index n_ = 0;
  Matrix<Scalar> H_;
  Scalar L_ = 0, mu_ = 0, beta_ = 0;
  Vector<Scalar> z_, z_prev_, y_, w_, Hy_, g_, Hv_, gv_, wv_;
  ActiveSet state_;  // active_set()
};

/// One row of a DenseQpSolver active set: the row of G and the bound it is held at.
struct ActiveRow {
  Index row = 0;       ///< row of G, 0 <= row < m
  bool upper = false;  ///< held at upper[row] (G_row z = upper[row]), else at lower[row]
};

/// Goldfarb-Idnani dual active-set method for
///   min 0.5 z'Hz + f'z   s.t.   lower <= G z <= upper   (row-wise, G is m x n, m >= 0),
/// H symmetric positive definite. A row may be one-sided (-inf / +inf) or an equality
/// (lower == upper). Starts at the unconstrained minimiser -H^{-1} f and adds violated
/// constraints one at a time while keeping the multipliers dual feasible, dropping a
/// constraint when its multiplier reaches zero; exact after finitely many steps. The
/// Cholesky factor H = L L' and J0 = L^{-T} are computed once in setup(); the active set is
/// kept as the QR-like factors J, R of the method (J'N = [R; 0] for the active normals N),
/// updated with Givens rotations.
template <typename Scalar>
class DenseQpSolver {
 public:
  /// The settings type (DenseQpSettings).
  using Settings = DenseQpSettings<Scalar>;
  /// A working set: the active rows with their sides (the solvers' common warm-start
  /// interface, docs/solvers.md).
  using ActiveSet = std::vector<ActiveRow>;

  DenseQpSolver() = default;
  /// setup(H, G, settings).
  DenseQpSolver(const Matrix<Scalar>& H, const Matrix<Scalar>& G,
                const Settings& settings = Settings()) {
    setup(H, G, settings);
  }

  /// Validates H exactly as BoxQpSolver::setup does, G (n columns, finite; field "G") and the
  /// settings. Factors H and preallocates for all m rows (at most n are ever active).
  void setup(const Matrix<Scalar>& H, const Matrix<Scalar>& G,
             const Settings& settings = Settings());

  /// Solves for the fixed H, G. `z` (size n) is output only: the dual method always starts
  /// from the unconstrained minimiser. Input validation as BoxQpSolver::solve, with bounds of
  /// size m.
  ///
  /// Stopping criterion (Solved): no row is violated by more than
  ///   tolerance * max(1, |bound_i|)
  /// (the most violated row, measured by violation / ||G_i||, is added next). Equality rows
  /// are added first. Multipliers stay dual feasible throughout, so Solved means KKT holds up
  /// to rounding. Infeasible: the chosen violated row is linearly dependent on the active ones
  /// (sine of the angle in the H^{-1} metric <= sqrt(eps)) and no active inequality can be
  /// dropped, i.e. the dual step is unbounded. result.iterations counts active-set changes;
  /// primal_residual = max_i violation_i; dual_residual = ||H z + f + G' lambda||_inf.
  /// Allocation-free.
  QpResult<Scalar> solve(const Eigen::Ref<const Vector<Scalar>>& f,
                         const Eigen::Ref<const Vector<Scalar>>& lower,
                         const Eigen::Ref<const Vector<Scalar>>& upper,
                         Eigen::Ref<Vector<Scalar>> z);

  /// Warm-started solve (Goldfarb & Idnani 1983 allow any start that is dual feasible; the
  /// hot start of Ferreau, Bock, Diehl 2008): H and G are fixed, so the factors J, R of the
  /// final active set of the previous solve stay valid and are kept. From them the minimiser
  /// of the QP with those rows held as equalities follows for the new f in O(n^2):
  ///   x = x0 + J1 w,  u = R^{-1} w,  R' w = b - N' x0,  x0 = -H^{-1} f
  /// (J1: the first q columns of J, N the active normals, b their bounds). Inequality rows
  /// whose multiplier u is negative (or whose bound is now infinite) are dropped one at a time,
  /// the most negative first, until every multiplier has the right sign: x is then the optimum
  /// of the QP restricted to the remaining rows, the invariant of the dual method, and the
  /// ordinary iteration adds violated rows from there. The answer is the one of solve() (the
  /// same optimum, up to rounding); only the path differs. Cold (as solve()) after setup(),
  /// reset_warm_start() and a solve that ended IterationLimit or NumericalFailure. The factors
  /// are rebuilt from the active rows every 10 n active-set changes so rounding in the
  /// rotations cannot accumulate. result.iterations counts the drops of the warm start too.
  /// Same validation, criterion and results as solve(). Allocation-free.
  QpResult<Scalar> solve_warm(const Eigen::Ref<const Vector<Scalar>>& f,
                              const Eigen::Ref<const Vector<Scalar>>& lower,
                              const Eigen::Ref<const Vector<Scalar>>& upper,
                              Eigen::Ref<Vector<Scalar>> z);

  /// Solve warm started from the caller's active set `warm`: rows of G held at the given
  /// bound (any order, each row at most once, 0 <= row < m). The factors are built for them
  /// (O(n^2) per row); a row whose bound on the given side is infinite, or whose normal is
  /// linearly dependent on the rows before it (sine in the H^{-1} metric <= sqrt(eps)), is left
  /// out, so the active set the method starts from is always linearly independent. Equality
  /// rows (lower == upper) are held whether listed or not. Then as solve_warm(): any warm set
  /// (right, wrong, empty, full) leads to the same optimum. Throws InvalidArgument ("warm")
  /// for a row out of range or listed twice, besides the validation of solve(). `warm` may be
  /// active_set() itself. Allocation-free.
  QpResult<Scalar> solve(const Eigen::Ref<const Vector<Scalar>>& f,
                         const Eigen::Ref<const Vector<Scalar>>& lower,
                         const Eigen::Ref<const Vector<Scalar>>& upper,
                         Eigen::Ref<Vector<Scalar>> z, const std::vector<ActiveRow>& warm);

  /// Makes the next solve_warm() start cold (from the unconstrained minimiser).
  void reset_warm_start() { warm_valid_ = false; }

  /// The active rows at the end of the last solve (at most n, linearly independent), in the
  /// order they were added; a warm start for solve(..., warm). At a Solved return they hold
  /// with equality; a multiplier may be zero there at a degenerate optimum.
  const std::vector<ActiveRow>& active_set() const { return active_out_; }

  /// Multipliers lambda (size m) of the last solve, convention H z + f + G' lambda = 0 with
  /// lambda_i <= 0 when row i sits at its lower bound, lambda_i >= 0 at its upper bound, any
  /// sign for an equality row, and 0 for an inactive row. Meaningful when status is Solved.
  const Vector<Scalar>& multipliers() const { return lambda_; }
  /// Number of active constraints at the end of the last solve.
  Index active_set_size() const { return q_; }

  /// setup() has run.
  bool is_setup() const { return n_ > 0; }
  /// n, the number of variables (0 before setup()).
  Index size() const { return n_; }
  /// m, the rows of G (the constraints lower <= G z <= upper).
  Index constraints() const { return m_; }
  /// The settings of the last setup().
  const Settings& settings() const { return settings_; }

 private:
  void add_constraint(Index row, Scalar sign, bool equality, Scalar multiplier);
  void drop_constraint(Index l);
  // Bound of active row j on its side, times its sign (the b of s G_row z >= b).
  Scalar active_bound(Index j, const Eigen::Ref<const Vector<Scalar>>& lower,
                      const Eigen::Ref<const Vector<Scalar>>& upper) const;
  // Holds (row, sign) in the factors without a step; false (not held) for an infinite bound,
  // a dependent normal or a full active set.
  bool hold_row(Index row, Scalar sign, const Eigen::Ref<const Vector<Scalar>>& lower,
                const Eigen::Ref<const Vector<Scalar>>& upper);
  // Rebuilds J, R from J0 for the q_ rows in active_row_/active_sign_, leaving out rows with
  // an infinite bound or a dependent normal.
  void rebuild_factors(const Eigen::Ref<const Vector<Scalar>>& lower,
                       const Eigen::Ref<const Vector<Scalar>>& upper);
  // Cold start: x = -H^{-1} f, empty active set.
  void start_cold(const Eigen::Ref<const Vector<Scalar>>& f);
  // Warm start from the kept factors (see solve_warm); returns the drops made.
  Index start_warm(const Eigen::Ref<const Vector<Scalar>>& f,
                   const Eigen::Ref<const Vector<Scalar>>& lower,
                   const Eigen::Ref<const Vector<Scalar>>& upper);
  // The dual active-set iteration from the current x_, factors and multipliers, and results.
  QpResult<Scalar> iterate(const Eigen::Ref<const Vector<Scalar>>& f,
                           const Eigen::Ref<const Vector<Scalar>>& lower,
                           const Eigen::Ref<const Vector<Scalar>>& upper,
                           Eigen::Ref<Vector<Scalar>> z, QpStatus status, Index iterations);

  Settings settings_;
  Index n_ = 0, m_ = 0, q_ = 0;
  Matrix<Scalar> H_, Gt_, J0_, J_, R_;  // Gt_ = G' so that rows of G are contiguous
  Matrix<Scalar> chol_;                 // lower Cholesky factor L of H = L L'
  Vector<Scalar> row_norm_, x_, x_backup_, d_, step_, r_, u_, np_, Gx_, lambda_, work_;
  std::vector<Index> active_row_;      // size n: row of G of active constraint j < q_
  std::vector<Scalar> active_sign_;    // +1: lower bound (normal G_i), -1: upper (normal -G_i)
  std::vector<char> active_eq_;        // equality constraints are never dropped
  std::vector<char> is_active_;        // size m
  std::vector<ActiveRow> active_out_;  // capacity n, see active_set()
  bool warm_valid_ = false;            // the kept factors belong to a finished solve of this H, G
  Index changes_since_rebuild_ = 0;    // active-set changes applied to J, R since J0
};

#ifndef DMPC_HEADER_ONLY
extern template class BoxQpSolver<double>;
extern template class BoxQpSolver<float>;
extern template class DenseQpSolver<double>;
extern template class DenseQpSolver<float>;
#endif

}  // namespace dmpc

#ifdef DMPC_HEADER_ONLY
#include "qp-inl.hpp"
#endif
