// The compiled library, first part: the definitions of the model, prediction, solver and
// control layers (the -inl.hpp files), instantiated once for double and float; the headers
// declare the same instantiations `extern template`. The analysis layer is compiled in
// src/instantiations_analysis.cpp, so that the two halves build in parallel.
#ifdef DMPC_HEADER_ONLY
#error "src/ is the compiled library; header-only mode (DMPC_HEADER_ONLY) compiles nothing here"
#endif

#include <dmpc/control/closed_loop_layout-inl.hpp>
#include <dmpc/control/constrained_solver-inl.hpp>
#include <dmpc/control/constraints-inl.hpp>
#include <dmpc/control/controller-inl.hpp>
#include <dmpc/control/local_controller-inl.hpp>
#include <dmpc/control/tuning-inl.hpp>
#include <dmpc/model/augmented-inl.hpp>
#include <dmpc/model/discretize-inl.hpp>
#include <dmpc/model/subsystem-inl.hpp>
#include <dmpc/prediction/prediction-inl.hpp>
#include <dmpc/solvers/active_set-inl.hpp>
#include <dmpc/solvers/qp-inl.hpp>
#include <dmpc/solvers/riccati-inl.hpp>

#include <memory>
#include <string>
#include <vector>

namespace dmpc {

// The argument is a type, which cannot be parenthesised.
// NOLINTBEGIN(bugprone-macro-parentheses)
#define DMPC_INSTANTIATE(S)                                                                        \
  /* model/ */                                                                                     \
  template class CoupledModel<S>;                                                                  \
  template CoupledModel<S> make_model(std::vector<Subsystem<S>>, std::optional<S>);                \
  template CoupledModel<S> make_single_model(const Matrix<S>&, const Matrix<S>&, const Matrix<S>&, \
                                             std::optional<S>);                                    \
  template CoupledModel<S> merge_subsystems(const CoupledModel<S>&);                               \
  template struct AugmentedModel<S>;                                                               \
  template AugmentedSubsystem<S> augment(const CoupledModel<S>&, Index);                           \
  template AugmentedModel<S> augment(const CoupledModel<S>&);                                      \
  template Vector<S> augmented_state(const Subsystem<S>&, const Vector<S>&, const Vector<S>&);     \
  template DiscreteSystem<S> discretize_zoh(const Matrix<S>&, const Matrix<S>&, S);                \
  template CoupledModel<S> discretize_zoh(const CoupledModel<S>&, S, const ZohOptions&);           \
  /* prediction/ */                                                                                \
  template Matrix<S> repeat_diagonal(const Matrix<S>&, Index);                                     \
  template Matrix<S> prediction_S(const Matrix<S>&, Index);                                        \
  template Matrix<S> prediction_T(const Matrix<S>&, Index);                                        \
  template Matrix<S> horizon_extension(Index, Index, Index);                                       \
  template Matrix<S> move_to_state_input(const Matrix<S>&, Index, Index);                          \
  template Matrix<S> planning_set_E(Index, Index, S);                                              \
  template Matrix<S> plan_shift(Index, Index, Index);                                              \
  /* solvers/ */                                                                                   \
  template class BoxQpSolver<S>;                                                                   \
  template class DenseQpSolver<S>;                                                                 \
  template Matrix<S> solve_dare(const Matrix<S>&, const Matrix<S>&, const Matrix<S>&,              \
                                const Matrix<S>&, Index);                                          \
  template S dare_residual(const Matrix<S>&, const Matrix<S>&, const Matrix<S>&, const Matrix<S>&, \
                           const Matrix<S>&);                                                      \
  /* control/ */                                                                                   \
  template void detail::check_bounds(const Bounds<S>&, Index, Index, const std::string&);          \
  template class detail::ConstrainedSolver<S>;                                                     \
  template struct Weights<S>;                                                                      \
  template struct Tuning<S>;                                                                       \
  template void validate(const Tuning<S>&, const CoupledModel<S>&, Scheme);                        \
  template BuildWork estimate_build_work(const CoupledModel<S>&, const Tuning<S>&, Scheme, Index); \
  template void check_work(const CoupledModel<S>&, const Tuning<S>&, Scheme, const WorkLimits&);   \
  template class LocalController<S>;                                                               \
  template class CentralizedMpc<S>;                                                                \
  template class DistributedMpc<S>;                                                                \
  template std::unique_ptr<Controller<S>> make_controller(const CoupledModel<S>&,                  \
                                                          const Tuning<S>&, Scheme,                \
                                                          const ControllerOptions<S>&);            \
  template Tuning<S> merge_tuning(const Tuning<S>&);                                               \
  template Bounds<S> merge_bounds(const std::vector<Bounds<S>>&, const std::vector<Weights<S>>&);  \
  /* solvers/active_set (issue 12) */                                                              \
  template class ActiveSetBoxQpSolver<S>;
// NOLINTEND(bugprone-macro-parentheses)
DMPC_INSTANTIATE(double)
#ifndef DMPC_NO_FLOAT_INSTANTIATIONS  // option DMPC_INSTANTIATE_FLOAT
DMPC_INSTANTIATE(float)
#endif
#undef DMPC_INSTANTIATE

}  // namespace dmpc
