// The discrete algebraic Riccati equation, for the optional terminal cost.
#pragma once

#include <dmpc/core/types.hpp>

namespace dmpc {

/// The stabilising solution P of  P = A'PA - A'PB (R + B'PB)^-1 B'PA + Q  (Q symmetric PSD,
/// R symmetric PD, (A, B) stabilisable, (A, Q) detectable), by the structure-preserving
/// doubling algorithm (quadratic convergence). Throws NumericalError if it does not converge
/// (e.g. an unstabilisable pair) and InvalidArgument for bad sizes or entries.
template <typename Scalar>
Matrix<Scalar> solve_dare(const Matrix<Scalar>& A, const Matrix<Scalar>& B, const Matrix<Scalar>& Q,
                          const Matrix<Scalar>& R, Index max_iterations = 100);

/// Relative residual |A'PA - A'PB (R + B'PB)^-1 B'PA + Q - P| / max(1, |P|) (max norm).
template <typename Scalar>
Scalar dare_residual(const Matrix<Scalar>& A, const Matrix<Scalar>& B, const Matrix<Scalar>& Q,
                     const Matrix<Scalar>& R, const Matrix<Scalar>& P);

#ifndef DMPC_HEADER_ONLY
extern template Matrix<double> solve_dare(const Matrix<double>&, const Matrix<double>&,
                                          const Matrix<double>&, const Matrix<double>&, Index);
extern template Matrix<float> solve_dare(const Matrix<float>&, const Matrix<float>&,
                                         const Matrix<float>&, const Matrix<float>&, Index);
extern template double dare_residual(const Matrix<double>&, const Matrix<double>&,
                                     const Matrix<double>&, const Matrix<double>&,
                                     const Matrix<double>&);
extern template float dare_residual(const Matrix<float>&, const Matrix<float>&,
                                    const Matrix<float>&, const Matrix<float>&,
                                    const Matrix<float>&);
#endif

}  // namespace dmpc

#ifdef DMPC_HEADER_ONLY
#include "riccati-inl.hpp"
#endif
