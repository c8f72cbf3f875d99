// How a controller is solved and built, apart from the control problem it solves (Tuning).
#pragma once

#include <dmpc/core/types.hpp>

#include <cmath>
#include <limits>
#include <memory>
#include <sstream>
#include <type_traits>

namespace dmpc {

template <typename Scalar>
class Exchange;

/// Which method solves a box-constrained step (only input bounds, or only move bounds, of
/// DMPC and CMPC; hard bounds of CP-DMPC with several inputs). The CP-DMPC one-input cases
/// have exact closed forms; soft output bounds over such a box go to the soft-box active-set
/// path, and input and move bounds together to the dual active-set method, whatever is chosen
/// here (docs/constraints.md, docs/solvers.md).
enum class BoxSolver {
  FastGradient,   ///< projected fast gradient method on the Jacobi-scaled box QP
  DualActiveSet,  ///< the dense dual active-set method (Goldfarb-Idnani) of general problems
  /// The warm-started primal active-set method (ActiveSetBoxQpSolver) on the Jacobi-scaled box
  /// QP, exact (its own tolerance, 1000 eps, on the multipliers' signs; SolverOptions::tolerance
  /// is not used). The controller keeps the working set of the previous sample and the Cholesky
  /// factor of its free block, and clears the working set on reset(). The default.
  ActiveSet,
};
/// "fast_gradient", "dual_active_set" or "active_set".
inline const char* to_string(BoxSolver s) {
  switch (s) {
    case BoxSolver::FastGradient: return "fast_gradient";
    case BoxSolver::DualActiveSet: return "dual_active_set";
    case BoxSolver::ActiveSet: return "active_set";
  }
  return "?";
}

namespace detail {
template <typename Scalar>
void check_solver_tolerance(Scalar tolerance);
}  // namespace detail

/// Solver settings of the constrained step: not part of the control problem (Tuning), so the
/// same tuning can be solved differently and certified once.
template <typename Scalar>
struct SolverOptions {
  /// The default tolerance of Scalar: 1e-5 for float, 1e-9 otherwise.
  static Scalar default_tolerance() {
    return Scalar(std::is_same<Scalar, float>::value ? 1e-5 : 1e-9);
  }
  /// The smallest tolerance Scalar can honour, 10 epsilon (float 1.19e-6, double 2.2e-15).
  /// Both iterative solvers compare a number computed in Scalar with tolerance * scale: the
  /// fast gradient method its gradient map L |z - P(z - g/L)| with tolerance * max(1, |f|,
  /// |H z|), the dual active-set method a row's violation with tolerance * max(1, |bound|).
  /// At an exact solution these numbers are not 0 but rounding noise of several eps * scale
  /// (H z and g = H z + f round once each, the inner products add up to n roundings, the
  /// projected step and its difference with z round again; the Jacobi scaling keeps L |z|
  /// near |H z|), so a tolerance below about 10 eps is met only by chance and the solver runs
  /// to max_iterations (issue 11: float with double's 1e-9, below float's eps 1.2e-7, hit the
  /// limit in 151 of 288 CMPC steps). The bound is an order of magnitude below float's
  /// default and six below double's.
  static Scalar min_tolerance() { return Scalar(10) * std::numeric_limits<Scalar>::epsilon(); }

  Index max_iterations = 2000;  ///< per constrained solve, >= 1
  /// Stopping tolerance of the iterative solvers, finite and >= min_tolerance() (the FGM's is
  /// relative to the size of the gradient map; the active-set method's is its feasibility
  /// tolerance).
  Scalar tolerance = default_tolerance();
  BoxSolver box_solver = BoxSolver::ActiveSet;  ///< how box-constrained steps are solved

  /// The options for a controller in NewScalar, e.g. `SolverOptions<double>{}.cast<float>()`.
  /// max_iterations and box_solver are copied. The tolerance is not copied blindly (a double
  /// tolerance can lie below what float can reach):
  ///  * equal to Scalar's default_tolerance() (left at the default or set to that value: the
  ///    two cannot be told apart): it becomes NewScalar's default_tolerance() (double's 1e-9
  ///    becomes float's 1e-5, and back);
  ///  * any other value is converted, and must be at least NewScalar's min_tolerance():
  ///    else InvalidArgument naming "solver.tolerance" with the smallest allowed value (as
  ///    validate() of the result would; so a chosen double tolerance below 1.19e-6 must be
  ///    chosen again for float).
  template <typename NewScalar>
  SolverOptions<NewScalar> cast() const {
    SolverOptions<NewScalar> o;
    o.max_iterations = max_iterations;
    o.box_solver = box_solver;
    if (tolerance == default_tolerance()) {
      o.tolerance = SolverOptions<NewScalar>::default_tolerance();
    } else {
      o.tolerance = detail::convert_scalar<NewScalar>(tolerance, "solver.tolerance");
      detail::check_solver_tolerance(o.tolerance);
    }
    return o;
  }
};

namespace detail {
/// The tolerance part of validate(SolverOptions): finite, > 0 and >= min_tolerance().
template <typename Scalar>
void check_solver_tolerance(Scalar tolerance) {
  if (!(std::isfinite(static_cast<double>(tolerance)) && tolerance > Scalar(0)))
    throw InvalidArgument("solver.tolerance", "must be finite and > 0");
  const Scalar smallest = SolverOptions<Scalar>::min_tolerance();
  if (tolerance < smallest) {
    std::ostringstream s;
    s.precision(6);
    s << "is " << static_cast<long double>(tolerance) << ", below the smallest tolerance "
      << scalar_name<Scalar>() << " can honour, " << static_cast<long double>(smallest)
      << " (10 epsilon): the solvers' stopping tests would be decided by rounding and run "
         "to max_iterations";
    throw InvalidArgument("solver.tolerance", s.str());
  }
}
}  // namespace detail

/// Throws InvalidArgument naming "solver.max_iterations", "solver.tolerance" (not finite, not
/// > 0, or below SolverOptions::min_tolerance(), the message says that value) or
/// "solver.box_solver".
template <typename Scalar>
void validate(const SolverOptions<Scalar>& solver) {
  if (solver.max_iterations < 1) throw InvalidArgument("solver.max_iterations", "must be >= 1");
  detail::check_solver_tolerance(solver.tolerance);
  if (solver.box_solver != BoxSolver::FastGradient &&
      solver.box_solver != BoxSolver::DualActiveSet && solver.box_solver != BoxSolver::ActiveSet)
    throw InvalidArgument("solver.box_solver", "is not a BoxSolver value");
}

/// Limits on what building one controller may cost, checked from the sizes alone before
/// anything is allocated (check_work, tuning.hpp): a configuration from an untrusted source (a
/// file, a peer, a fuzzer) ends in an InvalidArgument naming "horizon.prediction" or
/// "horizon", not in std::bad_alloc, a signed overflow or minutes of computing. Raise them
/// for large centralized problems (bench_scale does); they bound one controller's build, so
/// a plant of many small controllers never meets them.
struct WorkLimits {
  /// Np (and so Nu) at most this.
  Index max_horizon = 100000;
  /// The numbers one controller's build holds at its peak (estimated): 2^27, 1 GiB of double.
  double max_elements = 134217728.0;
  /// The floating-point operations of one controller's build (estimated): 1e11, about 15 s on
  /// one core of the 2-core development machine (CMPC of a chain of 300, estimated at 9e10,
  /// builds in 13 s there).
  double max_flops = 1e11;
};

/// Throws InvalidArgument naming "limits.max_horizon", "limits.max_elements" or
/// "limits.max_flops" unless each is positive (and finite).
inline void validate(const WorkLimits& limits) {
  if (limits.max_horizon < 1) throw InvalidArgument("limits.max_horizon", "must be >= 1");
  if (!(std::isfinite(limits.max_elements) && limits.max_elements > 0))
    throw InvalidArgument("limits.max_elements", "must be finite and > 0");
  if (!(std::isfinite(limits.max_flops) && limits.max_flops > 0))
    throw InvalidArgument("limits.max_flops", "must be finite and > 0");
}

/// Everything make_controller takes besides the model, the tuning and the scheme.
template <typename Scalar>
struct ControllerOptions {
  SolverOptions<Scalar> solver;  ///< the constrained step's solver settings
  /// DMPC and CP-DMPC: the exchange that carries the messages (a ZeroMQ one, say); null: the
  /// in-process direct delivery. CMPC has no messages and refuses one.
  std::shared_ptr<Exchange<Scalar>> exchange;
  /// DMPC and CP-DMPC: threads that build the local controllers (0: one per core when there
  /// are many controllers).
  unsigned build_threads = 0;
  /// What one controller's build may cost (checked before anything is built).
  WorkLimits limits;
};

}  // namespace dmpc
