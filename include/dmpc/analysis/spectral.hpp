// Spectral radius of a (closed-loop) matrix: dense QR (Eigen::EigenSolver), the oracle and
// the default for small problems, or implicitly restarted Arnoldi for the eigenvalues of
// largest modulus (Spectra, used only in spectral-inl.hpp: code that links the compiled
// library needs no Spectra; header-only mode needs its headers).
#pragma once

#include <dmpc/model/subsystem.hpp>

#include <complex>
#include <cstddef>
#include <string>

namespace dmpc {

/// A column of complex numbers (eigenvalues).
template <typename Scalar>
using ComplexVector = Eigen::Matrix<std::complex<Scalar>, Eigen::Dynamic, 1>;

/// Eigenvalues of a square matrix (Eigen::EigenSolver), sorted by decreasing modulus.
/// Throws InvalidArgument("matrix") if not square, NumericalError if QR does not converge.
template <typename Scalar>
ComplexVector<Scalar> sorted_eigenvalues(const Matrix<Scalar>& M);

/// How spectral_radius computes eigenvalues.
enum class EigenMethod {
  Auto,    ///< Dense up to SpectralOptions::dense_max_dimension (and the memory limit), else Sparse
  Dense,   ///< all eigenvalues, Eigen::EigenSolver on the dense matrix: O(n^2) memory, O(n^3) time
  Sparse,  ///< a few eigenvalues of largest modulus, Arnoldi on the sparse matrix (Spectra)
};
/// "Auto", "Dense" or "Sparse".
const char* to_string(EigenMethod method);

/// How spectral_radius and check_stability compute the spectral radius.
struct SpectralOptions {
  /// Dense, Sparse, or Auto (chosen by size and memory, see choose_method).
  EigenMethod method = EigenMethod::Auto;
  /// Auto runs Dense up to this dimension (if it also fits dense_memory_limit_bytes).
  Index dense_max_dimension = 1500;
  /// Dense needs about dense_memory_bytes(n) bytes; an explicit Dense request needing more is
  /// refused (InvalidArgument naming "method", with the estimate), Auto then goes Sparse.
  double dense_memory_limit_bytes = 4e9;
  /// nev: eigenvalues of largest modulus the Krylov solver must converge. More than one, so
  /// that a complex pair or a cluster of nearly equal moduli is resolved as a whole.
  Index eigenvalues = 6;
  /// ncv: Krylov subspace dimension; 0 = max(2 nev + 1, 60). Capped at n; must exceed nev + 1.
  /// A cluster of nearly equal moduli needs ncv well above its size: a cluster of 10 within
  /// 1e-6 (tests/test_spectral.cpp) takes 1000+ restarts at ncv = 20, 30 at 40, 13 at 60.
  Index krylov_dimension = 0;
  /// Implicit restarts of the Arnoldi factorization at the loosest tolerance; the tighter
  /// rungs get max_iterations * min(1, 2000 / n) (at least 30).
  Index max_iterations = 1000;
  /// Not converged: start again with ncv doubled (capped at n), at most this many times
  /// (`note` says so). The worst case costs (1 + krylov_retries) max_iterations restarts.
  Index krylov_retries = 1;
  /// Relative residual a Ritz value must reach to count as converged (Spectra's tol). Raised
  /// to 100 machine epsilons of Scalar when smaller (float: 1.2e-5), which `note` reports.
  double tolerance = 1e-10;
  /// When `tolerance` is not met within the work budget (a band of nearly equal moduli, as on
  /// long chains), the solver tries again at 100 times looser tolerances up to this one;
  /// SpectralResult::tolerance says which was met. Equal to `tolerance`: no ladder.
  double loosest_tolerance = 1e-6;
};

/// The spectral radius of a matrix with what the eigenvalue solver did to get it.
template <typename Scalar>
struct SpectralResult {
  EigenMethod method = EigenMethod::Dense;  ///< the method that actually ran (never Auto)
  /// Largest modulus among `eigenvalues`. Not converged: the largest modulus among the Ritz
  /// values the solver had (an estimate, possibly far off). Dense QR failure: NaN.
  Scalar spectral_radius = 0;
  /// Dense: all n; Sparse: the nev Ritz values of largest modulus (converged or not).
  /// Sorted by decreasing modulus.
  ComplexVector<Scalar> eigenvalues;
  /// Dense: QR converged. Sparse: Spectra reported success for all nev requested values.
  bool converged = false;
  /// Sparse: ||M x - theta x|| for the unit Ritz vector x of the value of largest modulus
  /// theta: for a normal M an eigenvalue lies within it of theta (non-normal: within the
  /// residual's pseudospectrum). Converged: at most tolerance |theta|. Dense: 0.
  Scalar residual = 0;
  Index iterations = 0;              ///< Spectra's iterations (restarts + 1), all attempts; 0 dense
  Index matrix_vector_products = 0;  ///< sparse only
  Index converged_eigenvalues = 0;   ///< how many of `eigenvalues` met the tolerance
  /// The relative residual tolerance the converged Ritz values met (dense: 0; not converged:
  /// 0). The eigenvalue error is of this order times the eigenvalue's condition number.
  double tolerance = 0;
  /// n, the size of the matrix.
  Index dimension = 0;
  Index nonzeros = 0;  ///< stored entries of the sparse matrix (dense input: n^2)
  std::string note;    ///< why a fallback ran, why it did not converge, ...
};

/// Bytes the dense path needs for an n x n matrix: the dense matrix and EigenSolver's work
/// arrays (about 6 n^2 scalars).
double dense_memory_bytes(Index n, std::size_t scalar_bytes);

/// The method spectral_radius runs for an n x n matrix and why: Auto resolved; Sparse falls
/// back to Dense when n is too small for the Krylov solver (n < nev + 3), saying so in `note`.
/// Validates the options (InvalidArgument naming "options.<field>") and refuses a Dense
/// request over the memory limit (InvalidArgument naming "method").
struct MethodChoice {
  /// Dense or Sparse (never Auto).
  EigenMethod method = EigenMethod::Dense;
  /// Why, when it is not what was asked for (a fallback); empty otherwise.
  std::string note;
};
/// See MethodChoice.
MethodChoice choose_method(Index n, std::size_t scalar_bytes, const SpectralOptions& options);

/// Spectral radius of a square sparse matrix with the method choose_method picks. Non-square
/// or non-finite input throws InvalidArgument("matrix"); n = 0 gives radius 0 with no
/// eigenvalues; a matrix whose stored entries are all zero gives radius 0 without iterating.
/// Non-convergence is reported (converged = false, with the best estimate), never thrown.
template <typename Scalar>
SpectralResult<Scalar> spectral_radius(const SparseMatrix<Scalar>& M,
                                       const SpectralOptions& options = {});

/// The dense oracle on a dense matrix (no memory check: the matrix exists already).
template <typename Scalar>
SpectralResult<Scalar> dense_spectral_radius(const Matrix<Scalar>& M);

#ifndef DMPC_HEADER_ONLY
extern template ComplexVector<double> sorted_eigenvalues(const Matrix<double>&);
extern template ComplexVector<float> sorted_eigenvalues(const Matrix<float>&);
extern template SpectralResult<double> spectral_radius(const SparseMatrix<double>&,
                                                       const SpectralOptions&);
extern template SpectralResult<float> spectral_radius(const SparseMatrix<float>&,
                                                      const SpectralOptions&);
extern template SpectralResult<double> dense_spectral_radius(const Matrix<double>&);
extern template SpectralResult<float> dense_spectral_radius(const Matrix<float>&);
#endif

}  // namespace dmpc

#ifdef DMPC_HEADER_ONLY
#include "spectral-inl.hpp"
#endif
