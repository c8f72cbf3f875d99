// The compiled library, third part: the definitions of the pairing analysis (analysis/
// pairing.hpp) and the tuning search (analysis/tuning_search.hpp), instantiated once for double and
// float; the header declares the same instantiations `extern template`. Its own translation unit,
// so that a change here does not recompile the rest of the analysis layer
// (src/instantiations_analysis.cpp).

#ifdef DMPC_HEADER_ONLY
#error "src/ is the compiled library; header-only mode (DMPC_HEADER_ONLY) compiles nothing here"
#endif

#include <dmpc/analysis/pairing-inl.hpp>
#include <dmpc/analysis/tuning_search-inl.hpp>

#include <complex>
#include <string>
#include <vector>

namespace dmpc {

// The argument is a type, which cannot be parenthesised.
// NOLINTBEGIN(bugprone-macro-parentheses)
#define DMPC_INSTANTIATE_PAIRING(S)                                                             \
  template ComplexMatrix<S> frequency_response(const CoupledModel<S>&, std::complex<S>);        \
  template Matrix<S> steady_state_gain(const CoupledModel<S>&);                                 \
  template Matrix<S> relative_gain_array(const Matrix<S>&, const std::string&);                 \
  template ComplexMatrix<S> relative_gain_array(const ComplexMatrix<S>&, const std::string&);   \
  template S niederlinski_index(const Matrix<S>&, const std::vector<Index>&,                    \
                                const std::vector<Index>&, const std::vector<Index>&);          \
  template PairingReport<S> analyze_pairings(const CoupledModel<S>&, S, const PairingOptions&); \
  template S closed_loop_bandwidth(S);                                                          \
  template void validate(const TuningSearchSpec<S>&);                                           \
  template S step_response_cost(Controller<S>&, const Matrix<S>&, const Matrix<S>&, Index);     \
  template TuningSearchResult<S> search_tuning(const CoupledModel<S>&, const Tuning<S>&,        \
                                               const TuningSearchSpec<S>&);
// NOLINTEND(bugprone-macro-parentheses)
DMPC_INSTANTIATE_PAIRING(double)
#ifndef DMPC_NO_FLOAT_INSTANTIATIONS  // option DMPC_INSTANTIATE_FLOAT
DMPC_INSTANTIATE_PAIRING(float)
#endif
#undef DMPC_INSTANTIATE_PAIRING

}  // namespace dmpc
