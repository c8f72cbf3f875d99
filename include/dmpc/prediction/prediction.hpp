// Prediction layer: the matrices of the paper's eq. (14) and the planning set.
//
// Ordering conventions (used everywhere in dmpc):
//  * a move sequence over the control horizon is time-major: [du(k); du(k+1); ...; du(k+Nu-1)];
//  * a predicted state sequence is [x(k+1); ...; x(k+Np)] and a predicted output or reference
//    sequence is [y(k+1); ...; y(k+Np)], so an (ny x Np) reference matrix stored column-major is
//    exactly the stacked vector Y^d.
#pragma once

#include <dmpc/core/types.hpp>

namespace dmpc {

/// diag_n(M): n copies of M on the block diagonal.
template <typename Scalar>
Matrix<Scalar> repeat_diagonal(const Matrix<Scalar>& M, Index n);

/// S_i = [A; A^2; ...; A^Np], eq. (14g).
template <typename Scalar>
Matrix<Scalar> prediction_S(const Matrix<Scalar>& A, Index Np);

/// T_i, eq. (14i): lower block-triangular Toeplitz of A^0 ... A^(Np-1), so that
/// [x(k+1); ...; x(k+Np)] = S x(k) + T [v(k); ...; v(k+Np-1)] for x(k+1) = A x(k) + v(k).
template <typename Scalar>
Matrix<Scalar> prediction_T(const Matrix<Scalar>& A, Index Np);

/// Gamma, eq. (14b): (Np*nu x Nu*nu), maps the Nu moves of the control horizon to the Np moves
/// of the prediction horizon, the moves beyond Nu being zero.
template <typename Scalar>
Matrix<Scalar> horizon_extension(Index nu, Index Np, Index Nu);

/// diag_Np(B) Gamma, eq. (14k) for B = B_ii (and the blocks of eq. 14c for B = B_ij):
/// maps a move plan over Nu to the input terms [B du(k); ...; B du(k+Np-1)].
template <typename Scalar>
Matrix<Scalar> move_to_state_input(const Matrix<Scalar>& B, Index Np, Index Nu);

/// Planning-set matrix E_i = [I; beta I; ...; beta^(Nu-1) I], eq. (14e) (Nu*nu x nu).
template <typename Scalar>
Matrix<Scalar> planning_set_E(Index nu, Index Nu, Scalar beta);

/// Shift of a move plan by `steps` samples: the plan made at k-steps, seen from k:
/// (shift * U)[l] = U[l + steps] for l + steps < Nu, and 0 beyond (Nu*nu x Nu*nu).
template <typename Scalar>
Matrix<Scalar> plan_shift(Index nu, Index Nu, Index steps);

#ifndef DMPC_HEADER_ONLY
extern template Matrix<double> repeat_diagonal(const Matrix<double>&, Index);
extern template Matrix<float> repeat_diagonal(const Matrix<float>&, Index);
extern template Matrix<double> prediction_S(const Matrix<double>&, Index);
extern template Matrix<float> prediction_S(const Matrix<float>&, Index);
extern template Matrix<double> prediction_T(const Matrix<double>&, Index);
extern template Matrix<float> prediction_T(const Matrix<float>&, Index);
extern template Matrix<double> horizon_extension(Index, Index, Index);
extern template Matrix<float> horizon_extension(Index, Index, Index);
extern template Matrix<double> move_to_state_input(const Matrix<double>&, Index, Index);
extern template Matrix<float> move_to_state_input(const Matrix<float>&, Index, Index);
extern template Matrix<double> planning_set_E(Index, Index, double);
extern template Matrix<float> planning_set_E(Index, Index, float);
extern template Matrix<double> plan_shift(Index, Index, Index);
extern template Matrix<float> plan_shift(Index, Index, Index);
#endif

}  // namespace dmpc

#ifdef DMPC_HEADER_ONLY
#include "prediction-inl.hpp"
#endif
