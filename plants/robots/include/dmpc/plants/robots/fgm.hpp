// ROBOT-SIDE ADAPTER, pending a core API: a projected fast gradient method for a smooth,
// possibly non-convex cost over a box.
//
// The mathematics is the core's (dmpc/solvers/qp.hpp, BoxQpSolver: the projected fast gradient
// method of Richter, Jones, Morari 2012), but the core solves only a fixed strictly convex
// quadratic 0.5 z'Hz + f'z, with L = lambda_max(H) and mu = lambda_min(H) computed once in
// setup() and a constant momentum. The robots' local cost (tracking.hpp) is neither quadratic
// nor convex, so it needs (1) an objective given by a callback returning f and its gradient,
// (2) a step 1/L from backtracking on a local Lipschitz estimate instead of lambda_max(H), and
// (3) Nesterov's momentum with a monotone restart instead of the constant strongly convex one.
// Until the core offers such an entry point (the API this adapter would then forward to is
// described in CHANGELOG.md, "Plants"), it lives here. Nothing else in the robots module
// duplicates core solver code.
#pragma once

#include <dmpc/core/types.hpp>

#include <Eigen/Core>

#include <string>
#include <vector>

namespace dmpc {
namespace plants {
/// The multirobot target tracking of the paper's section 5.2 (target dmpc::robots).
namespace robots {

/// Settings of the projected fast gradient method (ProjectedFgm).
struct FgmSettings {
  Index max_iterations = 2000;  ///< gradient steps per solve, >= 1
  /// Stationarity tolerance: ||z - P(z - grad f(z))||_inf <= tolerance (units of the gradient;
  /// for a box this is the KKT residual). > 0 and finite.
  double tolerance = 1e-6;
  double initial_lipschitz = 1.0;  ///< first local Lipschitz estimate L, > 0
  /// Each iteration first tries L * shrink (0 < shrink <= 1), so that L can follow the local
  /// curvature down again after a stiff region; backtracking multiplies by grow (> 1).
  double lipschitz_shrink = 0.8;
  /// The factor of L on each backtracking step, > 1 (see lipschitz_shrink).
  double lipschitz_grow = 2.0;
  Index max_backtracks = 60;  ///< per iteration, >= 1; exceeding it is a NumericalFailure
  /// Throws InvalidArgument("<prefix>.<field>"), prefix "fgm" by default.
  void validate(const std::string& prefix = "fgm") const;
};

/// How a solve ended (the core's QpStatus without Infeasible: a box is never empty here).
enum class FgmStatus {
  Converged,         ///< the stationarity criterion holds at the returned z
  IterationLimit,    ///< max_iterations reached first; z is the last accepted iterate
  NumericalFailure,  ///< a non-finite value, or no step passed the backtracking test
};
/// "Converged", "IterationLimit" or "NumericalFailure".
const char* to_string(FgmStatus status) noexcept;

/// The outcome of one ProjectedFgm::solve, about the returned z.
struct FgmResult {
  /// How the solve ended.
  FgmStatus status = FgmStatus::NumericalFailure;
  Index iterations = 0;     ///< gradient steps taken (accepted or rejected by the restart test)
  Index evaluations = 0;    ///< calls of SmoothObjective::evaluate
  Index restarts = 0;       ///< momentum restarts (the monotonicity safeguard fired)
  double objective = 0;     ///< f at the returned z
  double stationarity = 0;  ///< ||z - P(z - grad f(z))||_inf at the returned z
  double lipschitz = 0;     ///< the final local Lipschitz estimate
};

/// A smooth cost f(z) on R^n. evaluate() must be allocation-free for the solver to be.
class SmoothObjective {
 public:
  virtual ~SmoothObjective() = default;
  /// n, the number of variables.
  virtual Index size() const = 0;
  /// Returns f(z) and writes grad f(z) into `gradient` (size n).
  virtual double evaluate(const Eigen::Ref<const Eigen::VectorXd>& z,
                          Eigen::Ref<Eigen::VectorXd> gradient) = 0;
};

/// Projected fast gradient method (Nesterov 1983; Richter, Jones, Morari 2012) for
///   min f(z)  s.t.  lower <= z <= upper,
/// f smooth but not necessarily convex. The constant step 1/L of the QP case (BoxQpSolver) is
/// replaced by a safeguarded step, since a nonconvex f has no global L:
///  1. backtracking on a local Lipschitz estimate: the step from y_k,
///       z+ = P(y_k - grad f(y_k) / L),
///     is accepted only if the quadratic upper model holds there,
///       f(z+) <= f(y_k) + grad f(y_k)'(z+ - y_k) + L/2 |z+ - y_k|^2   (else L <- grow L);
///  2. monotone restart (O'Donoghue and Candes 2015): if f(z+) > f(z_k) the momentum is dropped
///     (y_k = z_k, t = 1) and the step is redone from z_k. From y = z_k the model test implies
///     f(z+) <= f(z_k) - L/2 |z+ - z_k|^2, so every accepted iterate satisfies
///       f(z_{k+1}) <= f(z_k) + 1e-12 max(1, |f(z_k)|).
///     The 1e-12 band is the rounding floor of f: where a change of f is that small, both tests
///     use the change integrated from the gradients instead, (g(z) + g(z+))'(z+ - z) / 2
///     (Hager and Zhang 2005's approximate Wolfe test); without it the solver stalls there,
///     with L driven up by rounding noise.
/// Momentum: y_{k+1} = z_{k+1} + (t_k - 1)/t_{k+1} (z_{k+1} - z_k), t_{k+1} = (1 + sqrt(1 + 4
/// t_k^2))/2. Every iterate z_k is feasible. Stopping: ||z - P(z - grad f(z))||_inf <= tolerance at
/// an accepted iterate (for a box this is exactly the first-order KKT residual).
class ProjectedFgm {
 public:
  ProjectedFgm() = default;
  /// setup(n, settings).
  explicit ProjectedFgm(Index n, const FgmSettings& settings = FgmSettings()) {
    setup(n, settings);
  }
  /// Validates the settings (fields "fgm.<field>") and n >= 1 ("n"); preallocates.
  void setup(Index n, const FgmSettings& settings = FgmSettings());
  /// Keep every accepted iterate and its cost (preallocated here for max_iterations + 1), for
  /// tests and plots. Off by default.
  void enable_trace(bool on);

  /// Solves from the warm start `z` (size n, finite; projected into the box first), which holds
  /// the solution on return. `lipschitz` > 0 replaces settings.initial_lipschitz as the first
  /// estimate (pass the previous solve's result.lipschitz to warm-start it too). Bounds may be
  /// infinite; throws InvalidArgument for a size mismatch ("z", "lower", "upper"), a NaN, an
  /// impossible infinity or lower > upper ("lower[i]" / "upper[i]"), f.size() != n ("f").
  /// Throws std::logic_error before setup(). Allocation-free.
  FgmResult solve(SmoothObjective& f, const Eigen::Ref<const Eigen::VectorXd>& lower,
                  const Eigen::Ref<const Eigen::VectorXd>& upper, Eigen::Ref<Eigen::VectorXd> z,
                  double lipschitz = 0);

  /// n (0 before setup()).
  Index size() const { return n_; }
  /// The settings of the last setup().
  const FgmSettings& settings() const { return settings_; }
  /// With enable_trace(true): f(z_0), f(z_1), ... of the last solve (accepted iterates only)
  /// and the iterates themselves, column k = z_k.
  const std::vector<double>& trace_objective() const { return trace_f_; }
  /// The iterates of trace_objective(), column k = z_k (n x iterates).
  Eigen::Ref<const Eigen::MatrixXd> trace_iterates() const {
    return trace_z_.leftCols(static_cast<Index>(trace_f_.size()));
  }

 private:
  double stationarity(const Eigen::VectorXd& z, const Eigen::VectorXd& g,
                      const Eigen::Ref<const Eigen::VectorXd>& lower,
                      const Eigen::Ref<const Eigen::VectorXd>& upper) const;
  void record(const Eigen::VectorXd& z, double f);

  FgmSettings settings_;
  Index n_ = 0;
  bool trace_ = false;
  Eigen::VectorXd z_, z_prev_, y_, w_, gz_, gy_, gw_;
  std::vector<double> trace_f_;
  Eigen::MatrixXd trace_z_;
};

}  // namespace robots
}  // namespace plants
}  // namespace dmpc
