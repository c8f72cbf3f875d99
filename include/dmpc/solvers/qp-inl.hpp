// Dense QP solvers: projected fast gradient (box) and Goldfarb-Idnani (general), see qp.hpp
// (definitions of qp.hpp).
#pragma once

#include <dmpc/solvers/qp.hpp>

#include <Eigen/Eigenvalues>

#include <algorithm>
#include <sstream>
#include <stdexcept>
#include <string>

namespace dmpc {

namespace detail {

template <typename Scalar>
using ConstRef = Eigen::Ref<const Vector<Scalar>>;

template <typename Scalar>
std::string num(Scalar v) {
  std::ostringstream s;
  s.precision(6);
  s << static_cast<double>(v);
  return s.str();
}

template <typename Scalar>
Scalar inf() {
  return std::numeric_limits<Scalar>::infinity();
}

// Non-finite values are reported as +infinity, never as NaN.
template <typename Scalar>
Scalar finite_or_inf(Scalar v) {
  return std::isfinite(v) ? v : inf<Scalar>();
}

template <typename Scalar>
void validate_settings(Index max_iterations, Scalar tolerance) {
  if (max_iterations < 1)
    throw InvalidArgument("settings.max_iterations",
                          "must be >= 1, is " + std::to_string(max_iterations));
  if (!std::isfinite(tolerance) || !(tolerance > 0))
    throw InvalidArgument("settings.tolerance",
                          "must be positive and finite, is " + num(tolerance));
}

// Validates H and returns its symmetric part; writes lambda_min and lambda_max.
template <typename Scalar>
Matrix<Scalar> validate_hessian(const Matrix<Scalar>& H, Scalar& mu, Scalar& L) {
  if (H.size() == 0) throw InvalidArgument("H", "is empty");
  if (H.rows() != H.cols())
    throw InvalidArgument("H", "must be square, has size " + detail::dims(H.rows(), H.cols()));
  detail::require_finite(H, "H");
  const Scalar eps = std::numeric_limits<Scalar>::epsilon();
  const Scalar asym = (H - H.transpose()).cwiseAbs().maxCoeff();
  const Scalar hmax = H.cwiseAbs().maxCoeff();
  if (asym > std::sqrt(eps) * hmax)
    throw InvalidArgument("H", "is not symmetric (max |H - H'| = " + num(asym) +
                                   ", max |H| = " + num(hmax) + ")");
  Matrix<Scalar> Hs = Scalar(0.5) * (H + H.transpose());
  Eigen::SelfAdjointEigenSolver<Matrix<Scalar>> eig(Hs, Eigen::EigenvaluesOnly);
  if (eig.info() != Eigen::Success) throw InvalidArgument("H", "eigenvalue computation failed");
  mu = eig.eigenvalues().minCoeff();
  L = eig.eigenvalues().maxCoeff();
  // Semidefinite is not enough: FGM needs mu > 0 for its rate, GI needs the Cholesky factor.
  if (!(L > 0) || !(mu > Scalar(H.rows()) * eps * L))
    throw InvalidArgument("H", "is not positive definite (lambda_min = " + num(mu) +
                                   ", lambda_max = " + num(L) + ")");
  return Hs;
}

template <typename Scalar>
void validate_vector(const ConstRef<Scalar>& v, Index n, const char* field) {
  detail::require_size(v, n, 1, field);
  detail::require_finite(v, field);
}

// lower may be -inf, upper +inf; NaN, lower = +inf, upper = -inf and lower > upper are errors.
template <typename Scalar>
void validate_bounds(const ConstRef<Scalar>& lower, const ConstRef<Scalar>& upper, Index m) {
  detail::require_size(lower, m, 1, "lower");
  detail::require_size(upper, m, 1, "upper");
  for (Index i = 0; i < m; ++i) {
    const Scalar l = lower[i], u = upper[i];
    if (std::isnan(l)) throw InvalidArgument(detail::indexed("lower", i), "is NaN");
    if (std::isnan(u)) throw InvalidArgument(detail::indexed("upper", i), "is NaN");
    if (l == inf<Scalar>()) throw InvalidArgument(detail::indexed("lower", i), "is +infinity");
    if (u == -inf<Scalar>()) throw InvalidArgument(detail::indexed("upper", i), "is -infinity");
    if (l > u)
      throw InvalidArgument(detail::indexed("lower", i), "exceeds " + detail::indexed("upper", i) +
                                                             " (" + num(l) + " > " + num(u) + ")");
  }
}

// Givens rotation (c, s) with [c s; -s c] [a; b] = [h; 0], h = hypot(a, b) >= 0.
template <typename Scalar>
Scalar givens(Scalar a, Scalar b, Scalar& c, Scalar& s) {
  const Scalar h = std::hypot(a, b);
  if (h == 0) {
    c = 1;
    s = 0;
  } else {
    c = a / h;
    s = b / h;
  }
  return h;
}

// J <- J Q' on columns (i, k) for the rotation Q = [c s; -s c], which keeps J'N = Q (J'N).
template <typename Scalar>
void rotate_columns(Matrix<Scalar>& J, Index i, Index k, Scalar c, Scalar s) {
  for (Index r = 0; r < J.rows(); ++r) {
    const Scalar a = J(r, i), b = J(r, k);
    J(r, i) = c * a + s * b;
    J(r, k) = -s * a + c * b;
  }
}

}  // namespace detail

// ---------------------------------------------------------------------------------------------
// BoxQpSolver: Richter, Jones, Morari (2012), fast gradient method, constant step scheme.

template <typename Scalar>
void BoxQpSolver<Scalar>::setup(const Matrix<Scalar>& H, const Settings& settings) {
  detail::validate_settings(settings.max_iterations, settings.tolerance);
  if (settings.stopping != FgmStopping::Relative && settings.stopping != FgmStopping::Absolute &&
      settings.stopping != FgmStopping::Certified)
    throw InvalidArgument("settings.stopping", "is not an FgmStopping value");
  if (settings.stopping != FgmStopping::Relative &&
      (!std::isfinite(settings.accuracy) || !(settings.accuracy > 0)))
    throw InvalidArgument("settings.accuracy",
                          "must be positive and finite, is " + detail::num(settings.accuracy));
  Scalar mu = 0, L = 0;
  Matrix<Scalar> Hs = detail::validate_hessian(H, mu, L);
  settings_ = settings;
  n_ = H.rows();
  H_ = std::move(Hs);
  L_ = L;
  mu_ = mu;
  // Constant momentum for strongly convex f (Nesterov's constant step scheme III).
  beta_ = (std::sqrt(L) - std::sqrt(mu)) / (std::sqrt(L) + std::sqrt(mu));
  for (Vector<Scalar>* v : {&z_, &z_prev_, &y_, &w_, &Hy_, &g_, &Hv_, &gv_, &wv_}) v->setZero(n_);
  state_.assign(static_cast<std::size_t>(n_), BoundState::Free);
}

template <typename Scalar>
typename BoxQpSolver<Scalar>::Eval BoxQpSolver<Scalar>::evaluate(
    const Vector<Scalar>& point, const detail::ConstRef<Scalar>& f,
    const detail::ConstRef<Scalar>& lower, const detail::ConstRef<Scalar>& upper) {
  Hv_.noalias() = H_ * point;
  gv_ = Hv_ + f;
  wv_ = point - (Scalar(1) / L_) * gv_;  // same rounding as the step in solve()
  wv_ = wv_.cwiseMax(lower).cwiseMin(upper);
  Eval e;
  e.gradient_map = L_ * (point - wv_).template lpNorm<Eigen::Infinity>();
  e.gradient_map_2 = L_ * (point - wv_).norm();
  e.scale = std::max(
      {Scalar(1), f.template lpNorm<Eigen::Infinity>(), Hv_.template lpNorm<Eigen::Infinity>()});
  e.objective = point.dot(Scalar(0.5) * Hv_ + f);
  return e;
}

template <typename Scalar>
bool BoxQpSolver<Scalar>::passes(Scalar map_inf, Scalar map_2, Scalar scale) const {
  if (settings_.stopping == FgmStopping::Relative) return map_inf <= settings_.tolerance * scale;
  return map_2 <= mu_ * settings_.accuracy;  // ||z - z*||_2 <= ||g(z)||_2 / mu (qp.hpp)
}

template <typename Scalar>
Index BoxQpSolver<Scalar>::certified_iterations(Scalar accuracy, Scalar diameter) const {
  if (!is_setup())
    throw std::logic_error("dmpc: BoxQpSolver::certified_iterations called before setup()");
  if (!std::isfinite(accuracy) || !(accuracy > 0))
    throw InvalidArgument("accuracy", "must be positive and finite, is " + detail::num(accuracy));
  if (!std::isfinite(diameter) || !(diameter >= 0))
    throw InvalidArgument("diameter", "must be >= 0 and finite, is " + detail::num(diameter));
  if (diameter <= accuracy) return 0;  // z_0 and z* both lie in the box
  const double kappa = static_cast<double>(L_) / static_cast<double>(mu_);
  const double inv_sqrt_kappa = 1.0 / std::sqrt(kappa);
  if (!(inv_sqrt_kappa < 1.0)) return 1;  // H = L I: one projected gradient step is exact
  // ||z_k - z*||^2 <= kappa q^(k-1) diameter^2, q = 1 - 1 / sqrt(kappa)
  const double log_ratio = std::log(kappa) + 2.0 * (std::log(static_cast<double>(diameter)) -
                                                    std::log(static_cast<double>(accuracy)));
  const double steps = 1.0 + std::ceil(log_ratio / -std::log1p(-inv_sqrt_kappa));
  if (!(steps < 0.5 * static_cast<double>(std::numeric_limits<Index>::max())))
    return std::numeric_limits<Index>::max();
  return static_cast<Index>(steps);
}

template <typename Scalar>
QpResult<Scalar> BoxQpSolver<Scalar>::solve(const detail::ConstRef<Scalar>& f,
                                            const detail::ConstRef<Scalar>& lower,
                                            const detail::ConstRef<Scalar>& upper,
                                            Eigen::Ref<Vector<Scalar>> z) {
  if (!is_setup()) throw std::logic_error("dmpc: BoxQpSolver::solve called before setup()");
  detail::validate_vector<Scalar>(f, n_, "f");
  detail::validate_bounds<Scalar>(lower, upper, n_);
  detail::require_size(z, n_, 1, "z");
  detail::require_finite(z, "z");

  const Scalar inv_L = Scalar(1) / L_;
  const Scalar f_norm = f.template lpNorm<Eigen::Infinity>();
  const bool relative = settings_.stopping == FgmStopping::Relative;
  const bool certified = settings_.stopping == FgmStopping::Certified;
  Index budget = settings_.max_iterations;
  bool certified_reached = false;
  if (certified) {
    Scalar d2 = 0;
    for (Index i = 0; i < n_; ++i) {
      if (!std::isfinite(lower[i]))
        throw InvalidArgument(detail::indexed("lower", i),
                              "must be finite for settings.stopping = certified");
      if (!std::isfinite(upper[i]))
        throw InvalidArgument(detail::indexed("upper", i),
                              "must be finite for settings.stopping = certified");
      d2 += (upper[i] - lower[i]) * (upper[i] - lower[i]);
    }
    const Index needed = certified_iterations(settings_.accuracy, std::sqrt(d2));
    certified_reached = needed <= settings_.max_iterations;
    budget = std::min(needed, settings_.max_iterations);
  }

  z_ = z.cwiseMax(lower).cwiseMin(upper);  // z_0 = P(warm start), y_0 = z_0
  y_ = z_;
  QpStatus status = QpStatus::IterationLimit;
  Index k = 0;
  if (certified) {
    // A fixed number of steps; the momentum restarts after the first (y_1 = z_1).
    status = certified_reached ? QpStatus::Solved : QpStatus::IterationLimit;
    while (k < budget) {
      Hy_.noalias() = H_ * y_;
      g_ = Hy_ + f;
      w_ = y_ - inv_L * g_;
      w_ = w_.cwiseMax(lower).cwiseMin(upper);
      if (!std::isfinite(w_.sum())) {
        status = QpStatus::NumericalFailure;  // z_ is still the last finite iterate
        break;
      }
      z_prev_ = k == 0 ? w_ : z_;
      z_ = w_;
      ++k;
      if (k < budget) y_ = z_ + beta_ * (z_ - z_prev_);
    }
  }
  if (!certified) {
    for (;;) {
      // Gradient step from y_k: w = z_{k+1} = P(y_k - grad(y_k) / L).
      Hy_.noalias() = H_ * y_;
      g_ = Hy_ + f;
      w_ = y_ - inv_L * g_;
      w_ = w_.cwiseMax(lower).cwiseMin(upper);
      const Scalar map_y = L_ * (y_ - w_).template lpNorm<Eigen::Infinity>();
      const Scalar map_y_2 = relative ? map_y : L_ * (y_ - w_).norm();
      const Scalar scale_y = std::max({Scalar(1), f_norm, Hy_.template lpNorm<Eigen::Infinity>()});
      if (!std::isfinite(map_y) || !std::isfinite(scale_y)) {
        status = QpStatus::NumericalFailure;  // z_ is still the last finite iterate
        break;
      }
      const bool hint = passes(map_y, map_y_2, scale_y);
      // y_0 = z_0, so at k = 0 this is the criterion on the warm start itself.
      if (k == 0 && hint) {
        status = QpStatus::Solved;
        break;
      }
      z_prev_ = z_;
      z_ = w_;
      ++k;
      // The gradient map at y_k is a cheap hint; confirm the criterion on z_{k+1} itself.
      if (hint) {
        const Eval e = evaluate(z_, f, lower, upper);
        if (!std::isfinite(e.gradient_map) || !std::isfinite(e.scale)) {
          status = QpStatus::NumericalFailure;
          break;
        }
        if (passes(e.gradient_map, e.gradient_map_2, e.scale)) {
          status = QpStatus::Solved;
          break;
        }
      }
      if (k >= settings_.max_iterations) break;
      y_ = z_ + beta_ * (z_ - z_prev_);  // momentum step
    }
  }

  z = z_;
  for (Index i = 0; i < n_; ++i)
    state_[static_cast<std::size_t>(i)] = z_[i] == lower[i]   ? BoundState::Lower
                                          : z_[i] == upper[i] ? BoundState::Upper
                                                              : BoundState::Free;
  const Eval e = evaluate(z_, f, lower, upper);
  QpResult<Scalar> res;
  res.status = status;
  res.iterations = k;
  res.primal_residual = std::max({Scalar(0), (lower - z_).maxCoeff(), (z_ - upper).maxCoeff()});
  res.dual_residual = detail::finite_or_inf(e.gradient_map);
  res.objective = detail::finite_or_inf(e.objective);
  // Certified: the run-time bound of Absolute holds wherever the loop stopped.
  const bool met = std::isfinite(e.gradient_map) && std::isfinite(e.objective) &&
                   passes(e.gradient_map, e.gradient_map_2, e.scale);
  // The criterion is a property of the returned z: report Solved exactly when it holds there.
  if (status == QpStatus::IterationLimit && met) res.status = QpStatus::Solved;
  if (!std::isfinite(e.gradient_map) || !std::isfinite(e.objective))
    res.status = QpStatus::NumericalFailure;
  return res;
}

template <typename Scalar>
QpResult<Scalar> BoxQpSolver<Scalar>::solve(const detail::ConstRef<Scalar>& f,
                                            const detail::ConstRef<Scalar>& lower,
                                            const detail::ConstRef<Scalar>& upper,
                                            Eigen::Ref<Vector<Scalar>> z,
                                            const std::vector<BoundState>& warm) {
  if (!warm.empty() && static_cast<Index>(warm.size()) != n_)
    throw InvalidArgument("warm", "has " + std::to_string(warm.size()) + " entries, expected " +
                                      std::to_string(n_) + " (or none)");
  if (z.size() == n_ && lower.size() == n_ && upper.size() == n_)
    for (std::size_t i = 0; i < warm.size(); ++i) {
      const auto k = static_cast<Index>(i);
      if (warm[i] == BoundState::Lower && std::isfinite(lower[k])) z[k] = lower[k];
      if (warm[i] == BoundState::Upper && std::isfinite(upper[k])) z[k] = upper[k];
    }
  return solve(f, lower, upper, z);  // validates everything (sizes, NaN) before any step
}

// ---------------------------------------------------------------------------------------------
// DenseQpSolver: Goldfarb & Idnani (1983), dual active-set method with J = L^{-T} Q, J'N = [R;0].

template <typename Scalar>
void DenseQpSolver<Scalar>::setup(const Matrix<Scalar>& H, const Matrix<Scalar>& G,
                                  const Settings& settings) {
  detail::validate_settings(settings.max_iterations, settings.tolerance);
  Scalar mu = 0, L = 0;
  Matrix<Scalar> Hs = detail::validate_hessian(H, mu, L);
  const Index n = H.rows();
  if (G.cols() != n)
    throw InvalidArgument("G", "has size " + detail::dims(G.rows(), G.cols()) + ", expected " +
                                   std::to_string(n) + " columns");
  detail::require_finite(G, "G");
  Eigen::LLT<Matrix<Scalar>> llt(Hs);
  if (llt.info() != Eigen::Success) throw InvalidArgument("H", "Cholesky factorisation failed");

  settings_ = settings;
  n_ = n;
  m_ = G.rows();
  q_ = 0;
  H_ = std::move(Hs);
  // The factor is kept as a plain matrix: a default-constructed Eigen::LLT member has an
  // uninitialised status that copying a solver would read (UBSan flags it).
  chol_ = llt.matrixL();
  Gt_ = G.transpose();
  // J0 = L^{-T}: the initial J of the method (empty active set, Q = I).
  J0_ = llt.matrixU().solve(Matrix<Scalar>::Identity(n, n));
  J_ = J0_;
  R_.setZero(n, n);
  row_norm_.resize(m_);
  for (Index i = 0; i < m_; ++i) {
    const Scalar nrm = Gt_.col(i).norm();
    row_norm_[i] = nrm > 0 ? nrm : Scalar(1);
  }
  for (Vector<Scalar>* v : {&x_, &x_backup_, &d_, &step_, &r_, &u_, &np_, &work_}) v->setZero(n);
  Gx_.setZero(m_);
  lambda_.setZero(m_);
  active_row_.assign(static_cast<size_t>(n), 0);
  active_sign_.assign(static_cast<size_t>(n), Scalar(1));
  active_eq_.assign(static_cast<size_t>(n), 0);
  is_active_.assign(static_cast<size_t>(m_), 0);
  active_out_.clear();
  active_out_.reserve(static_cast<size_t>(n));
  warm_valid_ = false;
  changes_since_rebuild_ = 0;
}

// Adds constraint (row, sign) after a full step: rotate d = J'n+ so that d_{q+1..n-1} = 0,
// then R gains the column d_{0..q} (GI step 2(c), "add p to A").
template <typename Scalar>
void DenseQpSolver<Scalar>::add_constraint(Index row, Scalar sign, bool equality,
                                           Scalar multiplier) {
  for (Index i = n_ - 1; i > q_; --i) {
    Scalar c, s;
    d_[i - 1] = detail::givens(d_[i - 1], d_[i], c, s);
    d_[i] = 0;
    detail::rotate_columns(J_, i - 1, i, c, s);
  }
  R_.col(q_).head(q_ + 1) = d_.head(q_ + 1);
  u_[q_] = multiplier;
  const size_t j = static_cast<size_t>(q_);
  active_row_[j] = row;
  active_sign_[j] = sign;
  active_eq_[j] = equality ? 1 : 0;
  is_active_[static_cast<size_t>(row)] = 1;
  ++q_;
  ++changes_since_rebuild_;
}

// Drops active constraint l (GI step 2(c), "drop k from A"): delete column l of R and
// restore the triangle with Givens rotations on rows (j, j+1), applied to J's columns too.
template <typename Scalar>
void DenseQpSolver<Scalar>::drop_constraint(Index l) {
  is_active_[static_cast<size_t>(active_row_[static_cast<size_t>(l)])] = 0;
  for (Index j = l; j + 1 < q_; ++j) {
    R_.col(j).head(j + 2) = R_.col(j + 1).head(j + 2);
    u_[j] = u_[j + 1];
    const size_t a = static_cast<size_t>(j), b = a + 1;
    active_row_[a] = active_row_[b];
    active_sign_[a] = active_sign_[b];
    active_eq_[a] = active_eq_[b];
  }
  for (Index j = l; j + 1 < q_; ++j) {
    Scalar c, s;
    R_(j, j) = detail::givens(R_(j, j), R_(j + 1, j), c, s);
    R_(j + 1, j) = 0;
    for (Index k = j + 1; k + 1 < q_; ++k) {
      const Scalar a = R_(j, k), b = R_(j + 1, k);
      R_(j, k) = c * a + s * b;
      R_(j + 1, k) = -s * a + c * b;
    }
    detail::rotate_columns(J_, j, j + 1, c, s);
  }
  --q_;
  R_.col(q_).setZero();
  ++changes_since_rebuild_;
}

template <typename Scalar>
Scalar DenseQpSolver<Scalar>::active_bound(Index j, const detail::ConstRef<Scalar>& lower,
                                           const detail::ConstRef<Scalar>& upper) const {
  const size_t a = static_cast<size_t>(j);
  const Index row = active_row_[a];
  return active_sign_[a] > 0 ? lower[row] : -upper[row];
}

template <typename Scalar>
void DenseQpSolver<Scalar>::start_cold(const detail::ConstRef<Scalar>& f) {
  // Step 0: unconstrained minimiser, empty active set.
  x_ = -f;
  chol_.template triangularView<Eigen::Lower>().solveInPlace(x_);
  chol_.transpose().template triangularView<Eigen::Upper>().solveInPlace(x_);
  J_ = J0_;
  R_.setZero();
  q_ = 0;
  changes_since_rebuild_ = 0;
  std::fill(is_active_.begin(), is_active_.end(), 0);
}

// Adds (row, sign) to the factors as GI step 2(c) does, without a primal or dual step: d = J'n+,
// rotations, R gains a column. A row with an infinite bound on that side, or dependent on the
// active ones, is not added (returns false).
template <typename Scalar>
bool DenseQpSolver<Scalar>::hold_row(Index row, Scalar sign, const detail::ConstRef<Scalar>& lower,
                                     const detail::ConstRef<Scalar>& upper) {
  const Scalar dep_tol = std::sqrt(std::numeric_limits<Scalar>::epsilon());
  if (q_ >= n_ || !std::isfinite(sign > 0 ? lower[row] : upper[row])) return false;
  np_ = sign * Gt_.col(row);
  d_.noalias() = J_.transpose() * np_;
  if (d_.tail(n_ - q_).norm() <= dep_tol * d_.norm()) return false;
  add_constraint(row, sign, lower[row] == upper[row], Scalar(0));
  return true;
}

// The factors from J0 for the rows listed in active_row_[0..q_), in order.
template <typename Scalar>
void DenseQpSolver<Scalar>::rebuild_factors(const detail::ConstRef<Scalar>& lower,
                                            const detail::ConstRef<Scalar>& upper) {
  const Index listed = q_;
  J_ = J0_;
  R_.setZero();
  q_ = 0;
  std::fill(is_active_.begin(), is_active_.end(), 0);
  // hold_row writes entry q_ <= k: the entries still to be read are not touched.
  for (Index k = 0; k < listed; ++k) {
    const size_t a = static_cast<size_t>(k);
    hold_row(active_row_[a], active_sign_[a], lower, upper);
  }
  changes_since_rebuild_ = 0;
}

// Hot start from the kept factors (see solve_warm in qp.hpp): with H x + f = N u and
// N' x = b on the active set, H^{-1} = J J' and J1' N = R give x = x0 + J1 w, u = R^{-1} w,
// R' w = b - N' x0. A row with a negative multiplier is dropped (the most negative first) and
// the rest recomputed, until the point is dual feasible (Goldfarb & Idnani 1983, the S-pair).
template <typename Scalar>
Index DenseQpSolver<Scalar>::start_warm(const detail::ConstRef<Scalar>& f,
                                        const detail::ConstRef<Scalar>& lower,
                                        const detail::ConstRef<Scalar>& upper) {
  // A row whose bound became infinite cannot be held; the type (equality or not) follows the
  // new bounds. Then, every 10 n changes, fresh factors.
  bool lost_row = false;
  for (Index j = 0; j < q_; ++j) {
    const size_t a = static_cast<size_t>(j);
    const Index row = active_row_[a];
    active_eq_[a] = lower[row] == upper[row] ? 1 : 0;
    if (!std::isfinite(active_bound(j, lower, upper))) lost_row = true;
  }
  if (lost_row || changes_since_rebuild_ > 10 * n_) rebuild_factors(lower, upper);

  x_ = -f;
  chol_.template triangularView<Eigen::Lower>().solveInPlace(x_);
  chol_.transpose().template triangularView<Eigen::Upper>().solveInPlace(x_);
  Index drops = 0;
  while (q_ > 0) {
    for (Index j = 0; j < q_; ++j) {
      const size_t a = static_cast<size_t>(j);
      r_[j] = active_bound(j, lower, upper) - active_sign_[a] * Gt_.col(active_row_[a]).dot(x_);
    }
    auto Rq = R_.topLeftCorner(q_, q_);
    Rq.transpose().template triangularView<Eigen::Lower>().solveInPlace(r_.head(q_));  // w
    u_.head(q_) = r_.head(q_);
    Rq.template triangularView<Eigen::Upper>().solveInPlace(u_.head(q_));
    Index worst = -1;
    Scalar most_negative = 0;
    for (Index j = 0; j < q_; ++j) {
      if (active_eq_[static_cast<size_t>(j)] || !(u_[j] < most_negative)) continue;
      most_negative = u_[j];
      worst = j;
    }
    if (worst < 0) break;
    drop_constraint(worst);
    ++drops;
  }
  if (q_ > 0) x_.noalias() += J_.leftCols(q_) * r_.head(q_);
  return drops;
}

template <typename Scalar>
QpResult<Scalar> DenseQpSolver<Scalar>::solve(const detail::ConstRef<Scalar>& f,
                                              const detail::ConstRef<Scalar>& lower,
                                              const detail::ConstRef<Scalar>& upper,
                                              Eigen::Ref<Vector<Scalar>> z) {
  if (!is_setup()) throw std::logic_error("dmpc: DenseQpSolver::solve called before setup()");
  detail::validate_vector<Scalar>(f, n_, "f");
  detail::validate_bounds<Scalar>(lower, upper, m_);
  detail::require_size(z, n_, 1, "z");
  start_cold(f);
  return iterate(f, lower, upper, z, QpStatus::Solved, 0);
}

template <typename Scalar>
QpResult<Scalar> DenseQpSolver<Scalar>::solve_warm(const detail::ConstRef<Scalar>& f,
                                                   const detail::ConstRef<Scalar>& lower,
                                                   const detail::ConstRef<Scalar>& upper,
                                                   Eigen::Ref<Vector<Scalar>> z) {
  if (!is_setup()) throw std::logic_error("dmpc: DenseQpSolver::solve_warm called before setup()");
  detail::validate_vector<Scalar>(f, n_, "f");
  detail::validate_bounds<Scalar>(lower, upper, m_);
  detail::require_size(z, n_, 1, "z");
  if (!warm_valid_) {
    start_cold(f);
    return iterate(f, lower, upper, z, QpStatus::Solved, 0);
  }
  const Index drops = start_warm(f, lower, upper);
  return iterate(f, lower, upper, z, QpStatus::Solved, drops);
}

template <typename Scalar>
QpResult<Scalar> DenseQpSolver<Scalar>::solve(const detail::ConstRef<Scalar>& f,
                                              const detail::ConstRef<Scalar>& lower,
                                              const detail::ConstRef<Scalar>& upper,
                                              Eigen::Ref<Vector<Scalar>> z,
                                              const std::vector<ActiveRow>& warm) {
  if (!is_setup()) throw std::logic_error("dmpc: DenseQpSolver::solve called before setup()");
  detail::validate_vector<Scalar>(f, n_, "f");
  detail::validate_bounds<Scalar>(lower, upper, m_);
  detail::require_size(z, n_, 1, "z");
  // Validate before touching the factors: is_active_ is scratch here.
  std::fill(is_active_.begin(), is_active_.end(), 0);
  for (const ActiveRow& w : warm) {
    if (w.row < 0 || w.row >= m_) {
      warm_valid_ = false;
      throw InvalidArgument("warm", "holds row " + std::to_string(w.row) +
                                        ", expected 0 <= row < " + std::to_string(m_));
    }
    if (is_active_[static_cast<size_t>(w.row)]) {
      std::fill(is_active_.begin(), is_active_.end(), 0);
      warm_valid_ = false;
      throw InvalidArgument("warm", "lists row " + std::to_string(w.row) + " twice");
    }
    is_active_[static_cast<size_t>(w.row)] = 1;
  }
  J_ = J0_;
  R_.setZero();
  q_ = 0;
  changes_since_rebuild_ = 0;
  std::fill(is_active_.begin(), is_active_.end(), 0);
  for (const ActiveRow& w : warm) hold_row(w.row, w.upper ? Scalar(-1) : Scalar(1), lower, upper);
  const Index drops = start_warm(f, lower, upper);
  return iterate(f, lower, upper, z, QpStatus::Solved, drops);
}

template <typename Scalar>
QpResult<Scalar> DenseQpSolver<Scalar>::iterate(const detail::ConstRef<Scalar>& f,
                                                const detail::ConstRef<Scalar>& lower,
                                                const detail::ConstRef<Scalar>& upper,
                                                Eigen::Ref<Vector<Scalar>> z, QpStatus status,
                                                Index iterations) {
  const Scalar tol = settings_.tolerance;
  const Scalar dep_tol = std::sqrt(std::numeric_limits<Scalar>::epsilon());
  const Index n = n_, m = m_;
  auto threshold = [tol](Scalar bound) { return tol * std::max(Scalar(1), std::abs(bound)); };
  if (!x_.allFinite()) {
    x_.setZero();
    status = QpStatus::NumericalFailure;
  }

  Index next_eq = 0;  // equality rows are added first, in order
  while (status == QpStatus::Solved) {
    // Step 1: choose a violated constraint p (normal s*G_row, bound s*b_row), or stop.
    Index row = -1;
    Scalar sign = 1;
    bool equality = false;
    while (next_eq < m &&
           (lower[next_eq] != upper[next_eq] || is_active_[static_cast<size_t>(next_eq)]))
      ++next_eq;
    if (next_eq < m) {
      row = next_eq++;
      equality = true;
      sign = Gt_.col(row).dot(x_) <= lower[row] ? Scalar(1) : Scalar(-1);
    } else {
      Gx_.noalias() = Gt_.transpose() * x_;
      Scalar worst = 0;
      for (Index i = 0; i < m; ++i) {
        if (is_active_[static_cast<size_t>(i)] || lower[i] == upper[i]) continue;
        const Scalar below = lower[i] - Gx_[i], above = Gx_[i] - upper[i];
        if (below > threshold(lower[i]) && below / row_norm_[i] > worst) {
          worst = below / row_norm_[i];
          row = i;
          sign = 1;
        }
        if (above > threshold(upper[i]) && above / row_norm_[i] > worst) {
          worst = above / row_norm_[i];
          row = i;
          sign = -1;
        }
      }
      if (row < 0) break;  // primal feasible and dual feasible: optimal
    }
    const Scalar b = sign * (sign > 0 ? lower[row] : upper[row]);
    np_ = sign * Gt_.col(row);
    Scalar u_plus = 0;  // multiplier of p while it is being added

    // Step 2: move towards satisfying p, dropping constraints whose multipliers hit zero.
    for (;;) {
      // (a) primal direction step_ = J2 J2' n+, dual direction r = R^{-1} J1' n+.
      d_.noalias() = J_.transpose() * np_;
      const Index nfree = n - q_;
      const Scalar d2_sq = d_.tail(nfree).squaredNorm();
      const bool dependent = nfree == 0 || std::sqrt(d2_sq) <= dep_tol * d_.norm();
      const Scalar s = np_.dot(x_) - b;                                 // < 0 while p is violated
      if (equality && dependent && std::abs(s) <= threshold(b)) break;  // implied by the others
      if (q_ > 0) {
        r_.head(q_) = d_.head(q_);
        R_.topLeftCorner(q_, q_).template triangularView<Eigen::Upper>().solveInPlace(r_.head(q_));
      }
      // (b) partial step t1 (largest step keeping active inequality multipliers >= 0) and
      // full step t2 (makes p active).
      Scalar t1 = detail::inf<Scalar>();
      Index l = -1;
      for (Index j = 0; j < q_; ++j) {
        if (active_eq_[static_cast<size_t>(j)] || !(r_[j] > 0)) continue;
        const Scalar t = std::max(u_[j], Scalar(0)) / r_[j];
        if (t < t1) {
          t1 = t;
          l = j;
        }
      }
      Scalar t2 = detail::inf<Scalar>();
      if (!dependent) {
        step_.noalias() = J_.rightCols(nfree) * d_.tail(nfree);
        t2 = -s / d2_sq;  // step_' n+ = ||d2||^2
      }
      // (c) no step in either space: the dual is unbounded, the primal infeasible.
      if (l < 0 && dependent) {
        status = QpStatus::Infeasible;
        break;
      }
      if (iterations >= settings_.max_iterations) {
        status = QpStatus::IterationLimit;
        break;
      }
      ++iterations;
      if (dependent) {  // dual step only, then drop l
        u_.head(q_) -= t1 * r_.head(q_);
        u_plus += t1;
        drop_constraint(l);
        continue;
      }
      const Scalar t = std::min(t1, t2);
      x_backup_ = x_;
      x_ += t * step_;
      u_.head(q_) -= t * r_.head(q_);
      u_plus += t;
      if (!x_.allFinite() || !std::isfinite(u_plus) || !u_.head(q_).allFinite()) {
        x_ = x_backup_;
        status = QpStatus::NumericalFailure;
        break;
      }
      if (t2 <= t1) {  // full step: p becomes active
        add_constraint(row, sign, equality, u_plus);
        break;
      }
      u_[l] = 0;
      drop_constraint(l);  // partial step
    }
  }

  // Multipliers in the convention H z + f + G' lambda = 0 (GI has H x + f = N u, N_j = s_j G_j').
  lambda_.setZero();
  for (Index j = 0; j < q_; ++j) {
    const size_t a = static_cast<size_t>(j);
    lambda_[active_row_[a]] = -active_sign_[a] * u_[j];
  }
  z = x_;
  work_.noalias() = H_ * x_;
  QpResult<Scalar> res;
  res.status = status;
  res.iterations = iterations;
  res.objective = detail::finite_or_inf(x_.dot(Scalar(0.5) * work_ + f));
  work_ += f;
  work_.noalias() += Gt_ * lambda_;
  res.dual_residual = detail::finite_or_inf(work_.template lpNorm<Eigen::Infinity>());
  Gx_.noalias() = Gt_.transpose() * x_;
  Scalar viol = 0;
  for (Index i = 0; i < m; ++i) viol = std::max({viol, lower[i] - Gx_[i], Gx_[i] - upper[i]});
  res.primal_residual = detail::finite_or_inf(viol);
  if (status == QpStatus::Solved &&
      !(std::isfinite(res.objective) && std::isfinite(res.dual_residual) && lambda_.allFinite()))
    res.status = QpStatus::NumericalFailure;
  // The factors are consistent after every exit, but only a finished solve is a good start.
  warm_valid_ = res.status == QpStatus::Solved || res.status == QpStatus::Infeasible;
  active_out_.resize(static_cast<size_t>(q_));  // within the capacity n: no allocation
  for (Index j = 0; j < q_; ++j) {
    const size_t a = static_cast<size_t>(j);
    active_out_[a].row = active_row_[a];
    active_out_[a].upper = active_sign_[a] < 0;
  }
  return res;
}

}  // namespace dmpc
