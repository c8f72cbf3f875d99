// How a controller is solved and built, apart from the control problem it solves (Tuning).
#pragma once

#include <dmpc/core/types.hpp>

#include <cmath>
#include <memory>
#include <type_traits>

namespace dmpc {

template <typename Scalar>
class Exchange;

/// Which method solves a box-constrained step (only input bounds, or only move bounds, of
/// DMPC and CMPC; hard bounds of CP-DMPC with several inputs). The CP-DMPC one-input cases
/// have exact closed forms and everything else goes to the dual active-set method either way
/// (docs/constraints.md, docs/solvers.md).
enum class BoxSolver {
  FastGradient,   ///< default: projected fast gradient method on the Jacobi-scaled box QP
  DualActiveSet,  ///< the dense dual active-set method (Goldfarb-Idnani) of general problems
  /// The warm-started primal active-set method (ActiveSetBoxQpSolver) on the Jacobi-scaled box
  /// QP, exact (its own tolerance, 1000 eps, on the multipliers' signs; SolverOptions::tolerance
  /// is not used). The controller keeps the working set of the previous sample and the Cholesky
  /// factor of its free block, and clears the working set on reset().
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

/// Solver settings of the constrained step: not part of the control problem (Tuning), so the
/// same tuning can be solved differently and certified once.
template <typename Scalar>
struct SolverOptions {
  Index max_iterations = 2000;  ///< per constrained solve, >= 1
  /// Stopping tolerance of the iterative solvers, finite and > 0 (the FGM's is relative to the
  /// size of the gradient map; the active-set method's is its feasibility tolerance).
  Scalar tolerance = Scalar(std::is_same<Scalar, float>::value ? 1e-5 : 1e-9);
  BoxSolver box_solver = BoxSolver::ActiveSet;  ///< how box-constrained steps are solved
};

/// Throws InvalidArgument naming "solver.max_iterations" or "solver.tolerance".
template <typename Scalar>
void validate(const SolverOptions<Scalar>& solver) {
  if (solver.max_iterations < 1) throw InvalidArgument("solver.max_iterations", "must be >= 1");
  if (!(std::isfinite(static_cast<double>(solver.tolerance)) && solver.tolerance > Scalar(0)))
    throw InvalidArgument("solver.tolerance", "must be finite and > 0");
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
