// Model layer: the augmented (velocity-form) model, eqs. (2)-(9) (definitions of augmented.hpp).
#pragma once

#include <dmpc/model/augmented.hpp>

#include "subsystem-inl.hpp"  // detail::Triplets, add_block, from_triplets

#include <utility>

namespace dmpc {

namespace detail {
template <typename Scalar>
Matrix<Scalar> augment_input(const Matrix<Scalar>& Bm, const Matrix<Scalar>& C) {
  // No columns (no measured disturbance): no storage, so no block of it may be taken.
  if (Bm.cols() == 0) return Matrix<Scalar>(Bm.rows() + C.rows(), 0);
  Matrix<Scalar> B(Bm.rows() + C.rows(), Bm.cols());  // [B_m,ij ; C_m B_m,ij] (eq. 7)
  B.topRows(Bm.rows()) = Bm;
  B.bottomRows(C.rows()).noalias() = C * Bm;
  return B;
}
}  // namespace detail

template <typename Scalar>
AugmentedSubsystem<Scalar> augment(const CoupledModel<Scalar>& model, Index i) {
  const auto& s = model.subsystem(i);
  const Index n = s.A.rows(), q = s.C.rows();
  AugmentedSubsystem<Scalar> a;
  a.A = Matrix<Scalar>::Zero(n + q, n + q);
  a.A.topLeftCorner(n, n) = s.A;
  a.A.bottomLeftCorner(q, n) = s.C * s.A;
  a.A.bottomRightCorner(q, q).setIdentity();
  for (const auto& c : s.couplings) {
    if (c.from == i)
      a.B = detail::augment_input(c.B, s.C);
    else
      a.couplings.push_back(Coupling<Scalar>{c.from, detail::augment_input(c.B, s.C)});
  }
  a.C = Matrix<Scalar>::Zero(q, n + q);
  a.C.rightCols(q).setIdentity();
  for (const auto& c : s.state_couplings) {  // [[A_m,ij, 0], [C_m A_m,ij, 0]]
    const Index nj = c.A.cols(), qj = model.outputs(c.from);
    Matrix<Scalar> Aij = Matrix<Scalar>::Zero(n + q, nj + qj);
    Aij.topLeftCorner(n, nj) = c.A;
    Aij.bottomLeftCorner(q, nj).noalias() = s.C * c.A;
    a.state_couplings.push_back(StateCoupling<Scalar>{c.from, std::move(Aij)});
  }
  a.F = detail::augment_input(s.F, s.C);  // [F_m ; C_m F_m], as an input block
  return a;
}

template <typename Scalar>
AugmentedModel<Scalar> augment(const CoupledModel<Scalar>& model) {
  AugmentedModel<Scalar> m;
  const Index N = model.subsystems();
  m.subsystems.reserve(static_cast<size_t>(N));
  for (Index i = 0; i < N; ++i) {
    m.subsystems.push_back(augment(model, i));
    m.state_offsets.push_back(m.state_offsets.back() + m.subsystems.back().A.rows());
    m.input_offsets.push_back(m.input_offsets.back() + model.inputs(i));
  }
  return m;
}

template <typename Scalar>
SparseMatrix<Scalar> AugmentedModel<Scalar>::sparse_A() const {
  detail::Triplets<Scalar> t;
  for (Index i = 0; i < subsystem_count(); ++i) {
    const auto& a = subsystems[static_cast<size_t>(i)];
    detail::add_block(t, state_offset(i), state_offset(i), a.A);
    for (const auto& c : a.state_couplings)
      detail::add_block(t, state_offset(i), state_offset(c.from), c.A);
  }
  return detail::from_triplets(total_states(), total_states(), t);
}
template <typename Scalar>
SparseMatrix<Scalar> AugmentedModel<Scalar>::sparse_B() const {
  detail::Triplets<Scalar> t;
  for (Index i = 0; i < subsystem_count(); ++i) {
    const auto& a = subsystems[static_cast<size_t>(i)];
    detail::add_block(t, state_offset(i), input_offsets[static_cast<size_t>(i)], a.B);
    for (const auto& c : a.couplings)
      detail::add_block(t, state_offset(i), input_offsets[static_cast<size_t>(c.from)], c.B);
  }
  return detail::from_triplets(total_states(), total_inputs(), t);
}
template <typename Scalar>
SparseMatrix<Scalar> AugmentedModel<Scalar>::sparse_C() const {
  detail::Triplets<Scalar> t;
  Index rows = 0;
  for (Index i = 0; i < subsystem_count(); ++i) {
    const auto& a = subsystems[static_cast<size_t>(i)];
    detail::add_block(t, rows, state_offset(i), a.C);
    rows += a.C.rows();
  }
  return detail::from_triplets(rows, total_states(), t);
}

template <typename Scalar>
Vector<Scalar> augmented_state(const Subsystem<Scalar>& s, const Vector<Scalar>& x_now,
                               const Vector<Scalar>& x_prev) {
  detail::require_size(x_now, s.A.rows(), 1, "x_now");
  detail::require_size(x_prev, s.A.rows(), 1, "x_prev");
  Vector<Scalar> x(s.A.rows() + s.C.rows());
  x.head(s.A.rows()) = x_now - x_prev;
  x.tail(s.C.rows()) = s.C * x_now;
  return x;
}

}  // namespace dmpc
