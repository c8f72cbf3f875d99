// The compiled library, second part: the definitions of the analysis layer (stability check,
// spectral radius, simulation), instantiated once for double and float; the headers declare
// the same instantiations `extern template`. The layers below come from
// src/instantiations.cpp.

#ifdef DMPC_HEADER_ONLY
#error "src/ is the compiled library; header-only mode (DMPC_HEADER_ONLY) compiles nothing here"
#endif

#include <dmpc/analysis/simulation-inl.hpp>
#include <dmpc/analysis/spectral-inl.hpp>
#include <dmpc/analysis/stability-inl.hpp>

namespace dmpc {

#define DMPC_INSTANTIATE(S)                                                                    \
  template ComplexVector<S> sorted_eigenvalues(const Matrix<S>&);                              \
  template SpectralResult<S> spectral_radius(const SparseMatrix<S>&, const SpectralOptions&);  \
  template SpectralResult<S> dense_spectral_radius(const Matrix<S>&);                          \
  template StabilityReport<S> check_stability(const Controller<S>&, const SpectralOptions&);   \
  template Matrix<S> paper_form_closed_loop(const CoupledModel<S>&, const Tuning<S>&);         \
  template SimulationLog<S> simulate(const CoupledModel<S>&, Controller<S>&, const Vector<S>&, \
                                     const Vector<S>&, Index, const ReferenceFunction<S>&, bool);
DMPC_INSTANTIATE(double)
DMPC_INSTANTIATE(float)
#undef DMPC_INSTANTIATE

}  // namespace dmpc
