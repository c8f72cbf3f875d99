// Stability check of the unconstrained closed loop (Theorem 6, eqs. 25-27; conventions section 4).
#pragma once

#include <dmpc/analysis/spectral.hpp>
#include <dmpc/control/controller.hpp>

#include <complex>
#include <string>

namespace dmpc {

/// The verdict of check_stability on one controller (Theorem 6): the spectral radius of its
/// unconstrained linear closed loop and how it was computed.
template <typename Scalar>
struct StabilityReport {
  /// The controller checked.
  Scheme scheme = Scheme::Centralized;
  /// M of z(k+1) = M z(k), dense: filled only when the dense path ran (method == Dense);
  /// empty (0 x 0) after the sparse path. `dimension` is its size either way.
  Matrix<Scalar> closed_loop;
  /// Dense: all eigenvalues; sparse: the few of largest modulus the Krylov solver computed
  /// (SpectralOptions::eigenvalues). Sorted by decreasing modulus.
  ComplexVector<Scalar> eigenvalues;
  /// Not converged: the solver's best estimate (see SpectralResult::spectral_radius).
  Scalar spectral_radius = 0;
  /// converged && spectral_radius < 1 (asymptotic stability, Theorem 6): an unconverged
  /// estimate never certifies stability.
  bool stable = false;
  // The solver's facts (SpectralResult).
  EigenMethod method = EigenMethod::Dense;  ///< the method that ran (never Auto)
  /// The solver converged (SpectralResult::converged).
  bool converged = false;
  Scalar residual = 0;   ///< sparse: residual of the top Ritz pair (SpectralResult::residual)
  Index iterations = 0;  ///< Arnoldi iterations (restarts + 1), 0 for dense
  double tolerance = 0;  ///< sparse: the relative residual tolerance met (SpectralResult)
  Index dimension = 0;   ///< size of z
  Index nonzeros = 0;    ///< stored entries of closed_loop_sparse()
  std::string note;      ///< fallbacks, retries, why it did not converge
};

/// The check for the controller as configured. The method follows `options` (Auto: dense up
/// to options.dense_max_dimension, else sparse; see choose_method): the sparse path runs the
/// Krylov solver on controller.closed_loop_sparse(); the dense one runs Eigen::EigenSolver on
/// controller.closed_loop_matrix(), kept in report.closed_loop. closed_loop_sparse() is always
/// built first: it gives dimension and nonzeros and decides the method before any dense
/// matrix exists. A Dense request over options.dense_memory_limit_bytes throws
/// InvalidArgument("method"); non-convergence is reported (converged = false, stable = false).
template <typename Scalar>
StabilityReport<Scalar> check_stability(const Controller<Scalar>& controller,
                                        const SpectralOptions& options = {});

/// The CP-DMPC closed-loop matrix in the paper's own form (25), state
/// [x(k); X(k,Np|k-1); dU(k|k); dU(k-1|k-1)], built from the stacked matrices of eq. (14)
/// (S, T, Cbar, Bbar, B<-, E), independently of the local controllers. The interaction term
/// uses the tuning's InteractionPrediction, so Psi = -Xi Cbar T B<- E' with E' the shifted E
/// by default (the printed (24) drops the minus sign that (23) implies).
template <typename Scalar>
Matrix<Scalar> paper_form_closed_loop(const CoupledModel<Scalar>& model,
                                      const Tuning<Scalar>& tuning);

#ifndef DMPC_HEADER_ONLY
extern template StabilityReport<double> check_stability(const Controller<double>&,
                                                        const SpectralOptions&);
extern template StabilityReport<float> check_stability(const Controller<float>&,
                                                       const SpectralOptions&);
extern template Matrix<double> paper_form_closed_loop(const CoupledModel<double>&,
                                                      const Tuning<double>&);
extern template Matrix<float> paper_form_closed_loop(const CoupledModel<float>&,
                                                     const Tuning<float>&);
#endif

}  // namespace dmpc

#ifdef DMPC_HEADER_ONLY
#include "stability-inl.hpp"
#endif
