// Discrete algebraic Riccati equation by the structure-preserving doubling algorithm
// (SDA; Chu, Fan, Lin 2005): A_{k+1} = A_k W^-1 A_k, G_{k+1} = G_k + A_k W^-1 G_k A_k',
// H_{k+1} = H_k + A_k' H_k W^-1 A_k with W = I + G_k H_k, starting from A, B R^-1 B', Q;
// H_k converges quadratically to the stabilising P. (Definitions of riccati.hpp.)
#pragma once

#include <dmpc/solvers/riccati.hpp>

#include <Eigen/Cholesky>
#include <Eigen/LU>

#include <algorithm>
#include <type_traits>

namespace dmpc {

template <typename Scalar>
Matrix<Scalar> solve_dare(const Matrix<Scalar>& A, const Matrix<Scalar>& B, const Matrix<Scalar>& Q,
                          const Matrix<Scalar>& R, Index max_iterations) {
  const Index n = A.rows(), m = B.cols();
  if (n < 1 || A.cols() != n) throw InvalidArgument("A", "must be square and non-empty");
  detail::require_finite(A, "A");
  detail::require_size(B, n, m, "B");
  detail::require_finite(B, "B");
  detail::require_size(Q, n, n, "Q");
  detail::require_finite(Q, "Q");
  detail::require_size(R, m, m, "R");
  detail::require_finite(R, "R");
  Eigen::LLT<Matrix<Scalar>> r(R);
  if (r.info() != Eigen::Success) throw InvalidArgument("R", "is not positive definite");
  Matrix<Scalar> Ak = A;
  Matrix<Scalar> Gk = B * r.solve(B.transpose());
  Matrix<Scalar> Hk = Scalar(0.5) * (Q + Q.transpose());
  const Matrix<Scalar> I = Matrix<Scalar>::Identity(n, n);
  const Scalar tol = Scalar(std::is_same<Scalar, float>::value ? 1e-6 : 1e-14);
  for (Index it = 0; it < max_iterations; ++it) {
    Eigen::PartialPivLU<Matrix<Scalar>> W(I + Gk * Hk);
    const Matrix<Scalar> WA = W.solve(Ak);  // W^-1 A_k
    const Matrix<Scalar> WG = W.solve(Gk);  // W^-1 G_k
    const Matrix<Scalar> Hn = Hk + Ak.transpose() * Hk * WA;
    Gk = Gk + Ak * WG * Ak.transpose();
    Ak = Ak * WA;
    const Scalar change = (Hn - Hk).cwiseAbs().maxCoeff();
    Hk = Scalar(0.5) * (Hn + Hn.transpose());
    if (!Hk.allFinite()) break;
    if (change <= tol * std::max(Scalar(1), Hk.cwiseAbs().maxCoeff())) return Hk;
  }
  throw NumericalError(
      "the Riccati equation did not converge (is (A, B) stabilisable and (A, Q) detectable?)");
}

template <typename Scalar>
Scalar dare_residual(const Matrix<Scalar>& A, const Matrix<Scalar>& B, const Matrix<Scalar>& Q,
                     const Matrix<Scalar>& R, const Matrix<Scalar>& P) {
  const Matrix<Scalar> BtPA = B.transpose() * P * A;
  const Matrix<Scalar> res = A.transpose() * P * A -
                             BtPA.transpose() * (R + B.transpose() * P * B).ldlt().solve(BtPA) + Q -
                             P;
  return res.cwiseAbs().maxCoeff() / std::max(Scalar(1), P.cwiseAbs().maxCoeff());
}

}  // namespace dmpc
