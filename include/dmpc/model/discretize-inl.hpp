// Model layer: zero-order-hold discretisation (definitions of discretize.hpp).
#pragma once

#include <dmpc/model/discretize.hpp>

#include <unsupported/Eigen/MatrixFunctions>

#include <string>
#include <utility>
#include <vector>

namespace dmpc {

template <typename Scalar>
DiscreteSystem<Scalar> discretize_zoh(const Matrix<Scalar>& Ac, const Matrix<Scalar>& Bc,
                                      detail::NonDeduced<Scalar> Ts) {
  if (Ac.rows() < 1 || Ac.rows() != Ac.cols())
    throw InvalidArgument("Ac", "must be square and non-empty, has size " +
                                    detail::dims(Ac.rows(), Ac.cols()));
  detail::require_finite(Ac, "Ac");
  if (Bc.rows() != Ac.rows())
    throw InvalidArgument("Bc", "must have " + std::to_string(Ac.rows()) + " rows, has " +
                                    std::to_string(Bc.rows()));
  detail::require_finite(Bc, "Bc");
  if (!(std::isfinite(static_cast<double>(Ts)) && Ts > Scalar(0)))
    throw InvalidArgument("Ts", "must be a finite positive sample time");
  const Index n = Ac.rows(), m = Bc.cols();
  // Van Loan: the exponential of the block matrix carries the exact ZOH input matrix.
  Matrix<Scalar> M = Matrix<Scalar>::Zero(n + m, n + m);
  M.topLeftCorner(n, n) = Ac * Ts;
  M.topRightCorner(n, m) = Bc * Ts;
  const Matrix<Scalar> E = M.exp();
  return {E.topLeftCorner(n, n), E.topRightCorner(n, m)};
}

template <typename Scalar>
CoupledModel<Scalar> discretize_zoh(const CoupledModel<Scalar>& continuous,
                                    detail::NonDeduced<Scalar> Ts) {
  if (continuous.is_discrete())
    throw InvalidArgument("continuous", "is already discrete-time (sample time " +
                                            std::to_string(*continuous.sample_time()) +
                                            "): discretising it again would be wrong");
  // Subsystem i needs only A_i and its own input blocks: the exponential of the block
  // matrix of [A_i, B_i,j1 .. B_i,jm] is exact for each block, and a zero block stays zero.
  std::vector<Subsystem<Scalar>> subs;
  const Index N = continuous.subsystems();
  subs.reserve(static_cast<size_t>(N));
  for (Index i = 0; i < N; ++i) {
    const auto& s = continuous.subsystem(i);
    Index cols = 0;
    for (const auto& c : s.couplings) cols += c.B.cols();
    Matrix<Scalar> Bc(s.A.rows(), cols);
    Index at = 0;
    for (const auto& c : s.couplings) {
      Bc.middleCols(at, c.B.cols()) = c.B;
      at += c.B.cols();
    }
    const auto d = discretize_zoh<Scalar>(s.A, Bc, Ts);
    Subsystem<Scalar> out;
    out.A = d.A;
    out.C = s.C;
    at = 0;
    for (const auto& c : s.couplings) {
      out.couplings.push_back(Coupling<Scalar>{c.from, d.B.middleCols(at, c.B.cols())});
      at += c.B.cols();
    }
    subs.push_back(std::move(out));
  }
  return make_model(std::move(subs), Ts);
}

}  // namespace dmpc
