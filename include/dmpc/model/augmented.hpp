// Velocity-form (augmented) model with embedded integrator, paper eqs. (2)-(9).
#pragma once

#include <dmpc/model/subsystem.hpp>

#include <vector>

namespace dmpc {

/// Subsystem i in augmented coordinates x_i = [dx_m,i ; y_i], input du_j (eq. 7):
///   A_i = [[A_m, 0], [C_m A_m, I]],  B_ij = [B_m,ij ; C_m B_m,ij],  C_i = [0, I].
/// `B` is the own block B_ii; `couplings` the B_ij of the neighbours (sorted by `from`).
/// A neighbour state x_m,j entering through A_m,ij gives, in the same coordinates,
///   dx_m,i(k+1) += A_m,ij dx_m,j(k),  y_i(k+1) += C_m A_m,ij dx_m,j(k),
/// the block A_ij = [[A_m,ij, 0], [C_m A_m,ij, 0]] on x_j = [dx_m,j ; y_j] (`state_couplings`).
template <typename Scalar>
struct AugmentedSubsystem {
  /// A_i = [[A_m, 0], [C_m A_m, I]].
  Matrix<Scalar> A;
  /// B_ii = [B_m,ii ; C_m B_m,ii], the own input.
  Matrix<Scalar> B;
  /// B_ij = [B_m,ij ; C_m B_m,ij] of the neighbours j that act on i, sorted by `from`.
  std::vector<Coupling<Scalar>> couplings;
  /// C_i = [0, I].
  Matrix<Scalar> C;
  /// A_ij = [[A_m,ij, 0], [C_m A_m,ij, 0]] of the neighbours j whose states act on i, sorted by
  /// `from` (n_x,i + n_y,i by n_x,j + n_y,j; empty for an input-coupled model).
  std::vector<StateCoupling<Scalar>> state_couplings;
  /// F_i = [F_m,i ; C_m F_m,i] on the disturbance's change dw_i(k) = w_i(k) - w_i(k-1)
  /// (n_x,i + n_y,i by n_w,i; no columns without a measured disturbance).
  Matrix<Scalar> F;
};

/// The augmented model of every subsystem; the centralized stacked model (eqs. 8-9) on demand,
/// sparse (for any N) or dense (small N).
template <typename Scalar>
struct AugmentedModel {
  /// Eq. (7) for every subsystem, in subsystem order.
  std::vector<AugmentedSubsystem<Scalar>> subsystems;
  std::vector<Index> state_offsets{0};  ///< N+1 prefix sums of the augmented state sizes
  std::vector<Index> input_offsets{0};  ///< N+1 prefix sums of the input sizes

  /// N.
  Index subsystem_count() const { return static_cast<Index>(subsystems.size()); }
  /// The augmented states of subsystem i, n_x,i + n_y,i.
  Index states(Index i) const { return subsystems[static_cast<size_t>(i)].A.rows(); }
  /// Where subsystem i's block starts in the stacked augmented state x of eq. (8).
  Index state_offset(Index i) const { return state_offsets[static_cast<size_t>(i)]; }
  /// The length of the stacked augmented state x of eq. (8).
  Index total_states() const { return state_offsets.back(); }
  /// The length of the stacked move du of eq. (8).
  Index total_inputs() const { return input_offsets.back(); }

  SparseMatrix<Scalar> sparse_A() const;  ///< blkdiag(A_i) and the A_ij blocks (eq. 8a)
  SparseMatrix<Scalar> sparse_B() const;  ///< [B_ij] blocks  (eq. 8a)
  SparseMatrix<Scalar> sparse_C() const;  ///< blkdiag(C_i)   (eq. 8b)
  /// @{
  /// sparse_A(), sparse_B(), sparse_C() as dense matrices (for small N and tests).
  Matrix<Scalar> dense_A() const { return Matrix<Scalar>(sparse_A()); }
  Matrix<Scalar> dense_B() const { return Matrix<Scalar>(sparse_B()); }
  Matrix<Scalar> dense_C() const { return Matrix<Scalar>(sparse_C()); }
  /// @}
};

/// Eq. (7) for subsystem i of a model.
template <typename Scalar>
AugmentedSubsystem<Scalar> augment(const CoupledModel<Scalar>& model, Index i);

/// Eqs. (7)-(9) for the whole model.
template <typename Scalar>
AugmentedModel<Scalar> augment(const CoupledModel<Scalar>& model);

/// The augmented state x_i(k) = [x_m,i(k) - x_m,i(k-1) ; C_m,i x_m,i(k)] (eq. 3).
template <typename Scalar>
Vector<Scalar> augmented_state(const Subsystem<Scalar>& s, const Vector<Scalar>& x_now,
                               const Vector<Scalar>& x_prev);

#ifndef DMPC_HEADER_ONLY
extern template struct AugmentedModel<double>;
extern template struct AugmentedModel<float>;
extern template AugmentedSubsystem<double> augment(const CoupledModel<double>&, Index);
extern template AugmentedSubsystem<float> augment(const CoupledModel<float>&, Index);
extern template AugmentedModel<double> augment(const CoupledModel<double>&);
extern template AugmentedModel<float> augment(const CoupledModel<float>&);
extern template Vector<double> augmented_state(const Subsystem<double>&, const Vector<double>&,
                                               const Vector<double>&);
extern template Vector<float> augmented_state(const Subsystem<float>&, const Vector<float>&,
                                              const Vector<float>&);
#endif

}  // namespace dmpc

#ifdef DMPC_HEADER_ONLY
#include "augmented-inl.hpp"
#endif
