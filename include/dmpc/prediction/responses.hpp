// Prediction layer: the responses of the tracked quantities that every local law is built
// from (eqs. 14g, 14i-14k, 18). Templates only, defined here: LocalController::make
// (control/local_controller-inl.hpp) and the sensitivity of the certificate
// (analysis/sensitivity-inl.hpp) are compiled in different units and use the same code.
#pragma once

#include <dmpc/model/subsystem.hpp>

namespace dmpc::detail {

/// Response of the tracked quantities z = [y(k+1); ...; y(k+Np); (x(k+Np) with a terminal
/// cost)] to a move plan [du(k); ...; du(k+Nu-1)] entering through Bx (eqs. 14i-14k, 18):
/// block (r, c) = C A^(r-c) Bx for r >= c, from the Markov parameters A^l Bx computed by
/// recursion, so the dense Np*n x Np*n Toeplitz T_i is never formed.
template <typename Scalar>
Matrix<Scalar> plan_response(const Matrix<Scalar>& A, const Matrix<Scalar>& C,
                             const Matrix<Scalar>& Bx, Index Np, Index Nu, bool terminal) {
  const Index ny = C.rows(), nx = A.rows(), m = Bx.cols();
  Matrix<Scalar> Z = Matrix<Scalar>::Zero(Np * ny + (terminal ? nx : 0), Nu * m);
  Matrix<Scalar> P = Bx, CP(ny, m), next(nx, m);
  for (Index l = 0; l < Np; ++l) {  // P = A^l Bx
    CP.noalias() = C * P;
    for (Index c = 0; c < Nu && l + c < Np; ++c) Z.block((l + c) * ny, c * m, ny, m) = CP;
    if (terminal && Np - 1 - l < Nu) Z.block(Np * ny, (Np - 1 - l) * m, nx, m) = P;
    if (l + 1 < Np) {
      next.noalias() = A * P;
      P.swap(next);
    }
  }
  return Z;
}

/// The free response of z to the state: [C A; C A^2; ...; C A^Np; (A^Np)] (eq. 14g).
template <typename Scalar>
Matrix<Scalar> state_response(const Matrix<Scalar>& A, const Matrix<Scalar>& C, Index Np,
                              bool terminal) {
  const Index ny = C.rows(), nx = A.rows();
  Matrix<Scalar> Z(Np * ny + (terminal ? nx : 0), nx);
  Matrix<Scalar> P = A, next(nx, nx);
  for (Index l = 0; l < Np; ++l) {  // P = A^(l+1)
    Z.middleRows(l * ny, ny).noalias() = C * P;
    if (l + 1 < Np) {
      next.noalias() = A * P;
      P.swap(next);
    }
  }
  if (terminal) Z.bottomRows(nx) = P;
  return Z;
}

/// Wz Z for the block-diagonal weight Wz = blkdiag(Q, ..., Q, P) of the tracked quantities.
template <typename Scalar>
Matrix<Scalar> weigh(const Matrix<Scalar>& Z, const Matrix<Scalar>& Q, const Matrix<Scalar>& P,
                     Index Np) {
  const Index ny = Q.rows();
  Matrix<Scalar> W(Z.rows(), Z.cols());
  for (Index l = 0; l < Np; ++l) W.middleRows(l * ny, ny).noalias() = Q * Z.middleRows(l * ny, ny);
  if (P.size()) W.bottomRows(P.rows()).noalias() = P * Z.bottomRows(P.rows());
  return W;
}

}  // namespace dmpc::detail
