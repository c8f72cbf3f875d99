// The compiled library, second part: the definitions of the analysis layer (stability check,
// spectral radius, simulation, loss, sensitivity of the certificate) and of the estimation layer
// (Kalman filter, local estimators, disturbance model, target calculation), instantiated once for
// double and float; the headers declare the same instantiations `extern template`. The layers below
// come from src/instantiations.cpp.

#ifdef DMPC_HEADER_ONLY
#error "src/ is the compiled library; header-only mode (DMPC_HEADER_ONLY) compiles nothing here"
#endif

#include <dmpc/analysis/loss-inl.hpp>
#include <dmpc/analysis/sensitivity-inl.hpp>
#include <dmpc/analysis/simulation-inl.hpp>
#include <dmpc/analysis/spectral-inl.hpp>
#include <dmpc/analysis/stability-inl.hpp>
#include <dmpc/estimation/disturbance-inl.hpp>
#include <dmpc/estimation/estimator-inl.hpp>
#include <dmpc/estimation/kalman-inl.hpp>
#include <dmpc/estimation/neighbour_inputs-inl.hpp>

#include <string>
#include <utility>
#include <vector>

namespace dmpc {

#define DMPC_INSTANTIATE(S)                                                                       \
  template ComplexVector<S> sorted_eigenvalues(const Matrix<S>&);                                 \
  template SpectralResult<S> spectral_radius(const SparseMatrix<S>&, const SpectralOptions&);     \
  template SpectralResult<S> dense_spectral_radius(const Matrix<S>&);                             \
  template StabilityReport<S> check_stability(const Controller<S>&, const SpectralOptions&);      \
  template StabilityReport<S> check_stability(const Controller<S>&, const CoupledModel<S>&,       \
                                              const SpectralOptions&);                            \
  template Matrix<S> paper_form_closed_loop(const CoupledModel<S>&, const Tuning<S>&);            \
  template SimulationLog<S> simulate(const CoupledModel<S>&, Controller<S>&, const Vector<S>&,    \
                                     const Vector<S>&, Index, const ReferenceFunction<S>&, bool); \
  template SimulationLog<S> simulate(const PlantFunction<S>&, Controller<S>&, const Vector<S>&,   \
                                     const Vector<S>&, Index, const ReferenceFunction<S>&, bool); \
  template SimulationLog<S> simulate(const CoupledModel<S>&, Controller<S>&, const Vector<S>&,    \
                                     const Vector<S>&, Index, const ReferenceFunction<S>&,        \
                                     const DisturbanceFunction<S>&, Index, bool);                 \
  template SimulationLog<S> simulate(const CoupledModel<S>&, Controller<S>&, const Vector<S>&,    \
                                     const Vector<S>&, Index, const SimulationInputs<S>&);        \
  template ReferenceFunction<S> schedule_reference(const std::vector<ReferenceStep<S>>&, bool);   \
  template SteadyTarget<S> steady_state(const CoupledModel<S>&, const Vector<S>&);                \
  template RunMetrics<S> run_metrics(const SimulationLog<S>&, S, const Vector<S>&);               \
  template void write_csv(std::ostream&, const SimulationLog<S>&, S);                             \
  template void write_gnuplot_script(std::ostream&, const SimulationLog<S>&, const std::string&,  \
                                     const std::string&);
DMPC_INSTANTIATE(double)
#ifndef DMPC_NO_FLOAT_INSTANTIATIONS  // option DMPC_INSTANTIATE_FLOAT
DMPC_INSTANTIATE(float)
#endif
#undef DMPC_INSTANTIATE

/* estimation/ : its own macro, so that the analysis macro above is untouched by it. */
// The argument is a type, which cannot be parenthesised.
// NOLINTBEGIN(bugprone-macro-parentheses)
#define DMPC_INSTANTIATE_ESTIMATION(S)                                                             \
  /* estimation/ */                                                                                \
  template struct KalmanGain<S>;                                                                   \
  template KalmanGain<S> design_kalman(const Matrix<S>&, const Matrix<S>&, const Matrix<S>&,       \
                                       const Matrix<S>&, const std::string&);                      \
  template S kalman_residual(const Matrix<S>&, const Matrix<S>&, const Matrix<S>&,                 \
                             const Matrix<S>&, const Matrix<S>&);                                  \
  template bool is_detectable(const Matrix<S>&, const Matrix<S>&);                                 \
  template struct DisturbanceModel<S>;                                                             \
  template DisturbanceModel<S> make_disturbance_model(const Matrix<S>&, const Matrix<S>&,          \
                                                      const Matrix<S>&, const std::vector<Index>&, \
                                                      const DisturbanceSpec<S>&,                   \
                                                      const std::string&);                         \
  template DisturbanceModel<S> stack_disturbance_models(const CoupledModel<S>&,                    \
                                                        const std::vector<DisturbanceModel<S>>&);  \
  template class TargetCalculator<S>;                                                              \
  template class LocalEstimator<S>;                                                                \
  template class NeighbourInputs<S>;                                                               \
  /* analysis/ with estimators (stability.hpp) */                                                  \
  template SparseMatrix<S> closed_loop_with_estimators(const Controller<S>&,                       \
                                                       const std::vector<LocalEstimator<S>>&);     \
  template ClosedLoopLayout closed_loop_with_estimators_layout(                                    \
      const Controller<S>&, const std::vector<LocalEstimator<S>>&);                                \
  template StabilityReport<S> check_stability(const Controller<S>&,                                \
                                              const std::vector<LocalEstimator<S>>&,               \
                                              const SpectralOptions&);                             \
  template S estimation_error_radius(const std::vector<LocalEstimator<S>>&);
// NOLINTEND(bugprone-macro-parentheses)
DMPC_INSTANTIATE_ESTIMATION(double)
#ifndef DMPC_NO_FLOAT_INSTANTIATIONS  // option DMPC_INSTANTIATE_FLOAT
DMPC_INSTANTIATE_ESTIMATION(float)
#endif
#undef DMPC_INSTANTIATE_ESTIMATION

/* analysis/loss : mean-square stability under message loss, the single-failure modes. */
// NOLINTBEGIN(bugprone-macro-parentheses)
#define DMPC_INSTANTIATE_LOSS(S)                                                                  \
  template std::vector<std::pair<Index, Index>> loss_links(const DistributedMpc<S>&);             \
  template Matrix<S> loss_mode_matrix(const DistributedMpc<S>&, const std::vector<Index>&);       \
  template MeanSquareReport<S> check_mean_square(const Controller<S>&, S, const LossOptions&);    \
  template MeanSquareReport<S> check_mean_square(const Controller<S>&, const std::vector<S>&,     \
                                                 const LossOptions&);                             \
  template MaxLossReport<S> max_loss(const Controller<S>&, const LossOptions&);                   \
  template MeanSquareReport<S> check_mean_square(const Controller<S>&,                            \
                                                 const std::vector<LocalEstimator<S>>&, S,        \
                                                 const LossOptions&);                             \
  template MaxLossReport<S> max_loss(const Controller<S>&, const std::vector<LocalEstimator<S>>&, \
                                     const LossOptions&);                                         \
  template FailureReport<S> check_failure_modes(const Controller<S>&, const std::vector<Index>&,  \
                                                const SpectralOptions&);
// NOLINTEND(bugprone-macro-parentheses)
DMPC_INSTANTIATE_LOSS(double)
#ifndef DMPC_NO_FLOAT_INSTANTIATIONS  // option DMPC_INSTANTIATE_FLOAT
DMPC_INSTANTIATE_LOSS(float)
#endif
#undef DMPC_INSTANTIATE_LOSS

/* analysis/sensitivity : the derivative of the certificate (issue 15, part 3). */
// NOLINTBEGIN(bugprone-macro-parentheses)
#define DMPC_INSTANTIATE_SENSITIVITY(S)                                                \
  template ClosedLoopDerivative<S> closed_loop_derivative(const CoupledModel<S>&,      \
                                                          const Tuning<S>&, Scheme,    \
                                                          const SensitivityParameter&, \
                                                          const SensitivityOptions&);  \
  template CertificateSensitivity<S> certificate_sensitivity(const CoupledModel<S>&,   \
                                                             const Tuning<S>&, Scheme, \
                                                             const SensitivityOptions&);
// NOLINTEND(bugprone-macro-parentheses)
DMPC_INSTANTIATE_SENSITIVITY(double)
#ifndef DMPC_NO_FLOAT_INSTANTIATIONS  // option DMPC_INSTANTIATE_FLOAT
DMPC_INSTANTIATE_SENSITIVITY(float)
#endif
#undef DMPC_INSTANTIATE_SENSITIVITY

}  // namespace dmpc
