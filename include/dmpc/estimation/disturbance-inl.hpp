// Estimation layer: the offset-free disturbance model and the target calculation (definitions
// of disturbance.hpp).
#pragma once

#include <dmpc/estimation/disturbance.hpp>

#include <Eigen/QR>
#include <Eigen/SVD>

#include <algorithm>
#include <cmath>
#include <limits>
#include <string>

#include "kalman-inl.hpp"  // detail::estimation_field

namespace dmpc {

namespace detail {

/// The numerical rank of M: singular values above max(rows, cols) * 10 eps * sigma_max.
template <typename Scalar>
Index numerical_rank(const Matrix<Scalar>& M) {
  if (M.size() == 0) return 0;
  const Eigen::JacobiSVD<Matrix<Scalar>> svd(M);
  const auto& sv = svd.singularValues();
  if (!(sv(0) > Scalar(0))) return 0;
  const Scalar tol = Scalar(10) * static_cast<Scalar>(std::max(M.rows(), M.cols())) *
                     std::numeric_limits<Scalar>::epsilon() * sv(0);
  Index r = 0;
  for (Index k = 0; k < sv.size(); ++k)
    if (sv(k) > tol) ++r;
  return r;
}

/// Checks an output list: each in [0, outputs), strictly increasing. Empty means all.
inline void require_output_rows(const std::vector<Index>& rows, Index outputs,
                                const std::string& field) {
  for (size_t k = 0; k < rows.size(); ++k) {
    const std::string f = indexed(field, static_cast<Index>(k));
    if (rows[k] < 0 || rows[k] >= outputs)
      throw InvalidArgument(f, "is " + std::to_string(rows[k]) + ", not an output in [0, " +
                                   std::to_string(outputs) + ")");
    if (k > 0 && rows[k] <= rows[k - 1])
      throw InvalidArgument(f, "the measured outputs must be sorted and unique");
  }
}

/// The rows `rows` of M (all of them when `rows` is empty).
template <typename Scalar>
Matrix<Scalar> select_rows(const Matrix<Scalar>& M, const std::vector<Index>& rows) {
  if (rows.empty()) return M;
  Matrix<Scalar> out(static_cast<Index>(rows.size()), M.cols());
  // A matrix without columns has no storage: M.row(r) would offset a null pointer (UB that
  // clang's -fsanitize=pointer-overflow reports; an input-free subsystem's B).
  if (M.cols() == 0) return out;
  for (size_t k = 0; k < rows.size(); ++k) out.row(static_cast<Index>(k)) = M.row(rows[k]);
  return out;
}

}  // namespace detail

template <typename Scalar>
DisturbanceModel<Scalar> make_disturbance_model(const Matrix<Scalar>& A, const Matrix<Scalar>& B,
                                                const Matrix<Scalar>& C,
                                                const std::vector<Index>& measured,
                                                const DisturbanceSpec<Scalar>& spec,
                                                const std::string& field) {
  const Index n = A.rows(), ny = C.rows();
  if (n < 1 || A.cols() != n) throw InvalidArgument("A", "must be square and non-empty");
  detail::require_finite(A, "A");
  detail::require_size(B, n, B.cols(), "B");
  detail::require_finite(B, "B");
  detail::require_size(C, ny, n, "C");
  detail::require_finite(C, "C");
  detail::require_output_rows(measured, ny, "measured_outputs");
  const std::string fBd = detail::estimation_field(field, "Bd");
  const std::string fCd = detail::estimation_field(field, "Cd");
  const bool custom = spec.kind == DisturbanceKind::Custom;
  if (!custom && (spec.Bd.size() > 0 || spec.Cd.size() > 0))
    throw InvalidArgument(spec.Bd.size() > 0 ? fBd : fCd,
                          "is given, but the disturbance kind is not Custom");
  const Index nm = measured.empty() ? ny : static_cast<Index>(measured.size());
  DisturbanceModel<Scalar> dm;
  switch (spec.kind) {
    case DisturbanceKind::None:
      dm.Bd = Matrix<Scalar>::Zero(n, 0);
      dm.Cd = Matrix<Scalar>::Zero(ny, 0);
      return dm;
    case DisturbanceKind::Output:  // y = C x + d on the measured outputs (Bd = 0)
      dm.Bd = Matrix<Scalar>::Zero(n, nm);
      dm.Cd = Matrix<Scalar>::Zero(ny, nm);
      for (Index k = 0; k < nm; ++k)
        dm.Cd(measured.empty() ? k : measured[static_cast<size_t>(k)], k) = Scalar(1);
      break;
    case DisturbanceKind::Input:  // x(k+1) = A x + B (u + d) (Cd = 0)
      dm.Bd = B;
      dm.Cd = Matrix<Scalar>::Zero(ny, B.cols());
      break;
    case DisturbanceKind::Custom: {
      if (spec.Bd.size() == 0 && spec.Cd.size() == 0)
        throw InvalidArgument(fBd, "a Custom disturbance model needs Bd or Cd");
      const Index nd = spec.Bd.size() > 0 ? spec.Bd.cols() : spec.Cd.cols();
      dm.Bd = spec.Bd.size() > 0 ? spec.Bd : Matrix<Scalar>::Zero(n, nd);
      dm.Cd = spec.Cd.size() > 0 ? spec.Cd : Matrix<Scalar>::Zero(ny, nd);
      detail::require_size(dm.Bd, n, nd, fBd);
      detail::require_finite(dm.Bd, fBd);
      detail::require_size(dm.Cd, ny, nd, fCd);
      detail::require_finite(dm.Cd, fCd);
      break;
    }
  }
  const std::string where = custom ? fBd : detail::estimation_field(field, "kind");
  const Index nd = dm.size();
  if (nd < 1) throw InvalidArgument(where, "gives no disturbance state (n_d = 0)");
  // More disturbances than measurements can never be told apart (Pannocchia and Rawlings 2003).
  if (nd > nm)
    throw InvalidArgument(where, std::to_string(nd) + " disturbance states exceed the " +
                                     std::to_string(nm) +
                                     " measured outputs: the augmented model is not detectable");
  // Detectability of the augmented pair given that of (C_m, A): the Hautus test at the new
  // eigenvalue 1, rank [[A - I, Bd], [C_m, Cd_m]] = n_x + n_d (Pannocchia and Rawlings 2003,
  // Lemma 1; Maeder, Borrelli and Morari 2009, Lemma 1).
  Matrix<Scalar> T(n + nm, n + nd);
  T.topLeftCorner(n, n) = A - Matrix<Scalar>::Identity(n, n);
  T.topRightCorner(n, nd) = dm.Bd;
  T.bottomLeftCorner(nm, n) = detail::select_rows(C, measured);
  T.bottomRightCorner(nm, nd) = detail::select_rows(dm.Cd, measured);
  const Index rank = detail::numerical_rank(T);
  if (rank < n + nd)
    throw InvalidArgument(where,
                          "makes the augmented model undetectable: rank [[A - I, Bd], [C, "
                          "Cd]] = " +
                              std::to_string(rank) + " < n_x + n_d = " + std::to_string(n + nd) +
                              " (a disturbance indistinguishable from a state, e.g. an "
                              "output disturbance on an integrating plant)");
  return dm;
}

template <typename Scalar>
DisturbanceModel<Scalar> stack_disturbance_models(
    const CoupledModel<Scalar>& model, const std::vector<DisturbanceModel<Scalar>>& models) {
  const Index N = model.subsystems();
  if (static_cast<Index>(models.size()) != N)
    throw InvalidArgument("disturbances", "has " + std::to_string(models.size()) +
                                              " models, expected one per subsystem (" +
                                              std::to_string(N) + ")");
  Index nd = 0;
  for (Index i = 0; i < N; ++i) {
    const auto& m = models[static_cast<size_t>(i)];
    const std::string f = detail::indexed("disturbances", i);
    detail::require_size(m.Bd, model.states(i), m.Bd.cols(), f + ".Bd");
    detail::require_size(m.Cd, model.outputs(i), m.Bd.cols(), f + ".Cd");
    nd += m.size();
  }
  DisturbanceModel<Scalar> out;
  out.Bd = Matrix<Scalar>::Zero(model.total_states(), nd);
  out.Cd = Matrix<Scalar>::Zero(model.total_outputs(), nd);
  Index col = 0;
  for (Index i = 0; i < N; ++i) {
    const auto& m = models[static_cast<size_t>(i)];
    out.Bd.block(model.state_offset(i), col, m.Bd.rows(), m.size()) = m.Bd;
    out.Cd.block(model.output_offset(i), col, m.Cd.rows(), m.size()) = m.Cd;
    col += m.size();
  }
  return out;
}

template <typename Scalar>
TargetCalculator<Scalar> TargetCalculator<Scalar>::make(const Matrix<Scalar>& A,
                                                        const Matrix<Scalar>& B,
                                                        const Matrix<Scalar>& C,
                                                        const Matrix<Scalar>& H,
                                                        const DisturbanceModel<Scalar>& disturbance,
                                                        const std::string& field) {
  auto name = [&field](const char* part) { return detail::estimation_field(field, part); };
  const Index n = A.rows(), nu = B.cols(), ny = C.rows();
  if (n < 1 || A.cols() != n) throw InvalidArgument(name("A"), "must be square and non-empty");
  detail::require_finite(A, name("A"));
  if (nu < 1) throw InvalidArgument(name("B"), "has no inputs");
  detail::require_size(B, n, nu, name("B"));
  detail::require_finite(B, name("B"));
  if (ny < 1) throw InvalidArgument(name("C"), "has no outputs");
  detail::require_size(C, ny, n, name("C"));
  detail::require_finite(C, name("C"));
  const Matrix<Scalar> Hm = H.size() == 0 ? Matrix<Scalar>::Identity(ny, ny) : H;
  const Index nr = Hm.rows();
  if (nr < 1) throw InvalidArgument(name("H"), "selects no controlled output");
  detail::require_size(Hm, nr, ny, name("H"));
  detail::require_finite(Hm, name("H"));
  const Index nd = disturbance.Bd.cols();
  detail::require_size(disturbance.Bd, n, nd, name("Bd"));
  detail::require_finite(disturbance.Bd, name("Bd"));
  detail::require_size(disturbance.Cd, ny, nd, name("Cd"));
  detail::require_finite(disturbance.Cd, name("Cd"));

  TargetCalculator t;
  t.nx_ = n;
  t.nu_ = nu;
  t.nr_ = nr;
  t.nd_ = nd;
  // Pannocchia and Rawlings 2003, eq. (12): the steady state of the disturbed model with the
  // controlled outputs at their set-points.
  t.M_ = Matrix<Scalar>::Zero(n + nr, n + nu);
  t.M_.topLeftCorner(n, n) = Matrix<Scalar>::Identity(n, n) - A;
  t.M_.topRightCorner(n, nu) = -B;
  t.M_.bottomLeftCorner(nr, n) = Hm * C;
  const Eigen::CompleteOrthogonalDecomposition<Matrix<Scalar>> cod(t.M_);
  t.pinv_ = cod.pseudoInverse();  // minimum-norm least squares
  t.always_exact_ = detail::numerical_rank(t.M_) == n + nr;
  t.Bd_ = disturbance.Bd;
  t.HCd_ = Hm * disturbance.Cd;
  t.sol_ = Vector<Scalar>::Zero(n + nu);
  t.rhs_ = Vector<Scalar>::Zero(n + nr);
  t.res_ = Vector<Scalar>::Zero(n + nr);
  t.target_.x = Vector<Scalar>::Zero(n);
  t.target_.u = Vector<Scalar>::Zero(nu);
  return t;
}

template <typename Scalar>
TargetCalculator<Scalar> TargetCalculator<Scalar>::make(const CoupledModel<Scalar>& model,
                                                        const Matrix<Scalar>& H,
                                                        const DisturbanceModel<Scalar>& disturbance,
                                                        const std::string& field) {
  return make(model.stacked_A(), model.stacked_B(), model.stacked_C(), H, disturbance, field);
}

template <typename Scalar>
const SteadyTarget<Scalar>& TargetCalculator<Scalar>::compute(
    const Eigen::Ref<const Vector<Scalar>>& r, const Eigen::Ref<const Vector<Scalar>>& d) {
  detail::require_length(r.size(), nr_, "r");
  detail::require_length(d.size(), nd_, "d");
  if (!r.allFinite()) throw InvalidArgument("r", "has a non-finite entry");
  if (!d.allFinite()) throw InvalidArgument("d", "has a non-finite entry");
  rhs_.tail(nr_) = r;
  if (nd_ > 0) {
    rhs_.head(nx_).noalias() = Bd_ * d;
    rhs_.tail(nr_).noalias() -= HCd_ * d;
  } else {
    rhs_.head(nx_).setZero();
  }
  sol_.noalias() = pinv_ * rhs_;
  res_.noalias() = M_ * sol_;
  res_ -= rhs_;
  target_.residual = res_.norm() / std::max(Scalar(1), rhs_.norm());
  target_.exact = target_.residual <= std::sqrt(std::numeric_limits<Scalar>::epsilon());
  target_.x = sol_.head(nx_);
  target_.u = sol_.tail(nu_);
  return target_;
}

}  // namespace dmpc
