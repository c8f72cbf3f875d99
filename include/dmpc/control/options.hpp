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
/// (docs/constraints.md).
enum class BoxSolver {
  FastGradient,   ///< default: projected fast gradient method on the Jacobi-scaled box QP
  DualActiveSet,  ///< the dense dual active-set method (Goldfarb-Idnani) of general problems
};
/// "fast_gradient" or "dual_active_set".
inline const char* to_string(BoxSolver s) {
  switch (s) {
    case BoxSolver::FastGradient: return "fast_gradient";
    case BoxSolver::DualActiveSet: return "dual_active_set";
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
  BoxSolver box_solver = BoxSolver::FastGradient;  ///< how box-constrained steps are solved
};

/// Throws InvalidArgument naming "solver.max_iterations" or "solver.tolerance".
template <typename Scalar>
void validate(const SolverOptions<Scalar>& solver) {
  if (solver.max_iterations < 1) throw InvalidArgument("solver.max_iterations", "must be >= 1");
  if (!(std::isfinite(static_cast<double>(solver.tolerance)) && solver.tolerance > Scalar(0)))
    throw InvalidArgument("solver.tolerance", "must be finite and > 0");
  if (solver.box_solver != BoxSolver::FastGradient && solver.box_solver != BoxSolver::DualActiveSet)
    throw InvalidArgument("solver.box_solver", "is not a BoxSolver value");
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
};

}  // namespace dmpc
