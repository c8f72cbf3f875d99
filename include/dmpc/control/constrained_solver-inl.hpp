// The constrained local step (conventions section 5) (definitions of constrained_solver.hpp).
#pragma once

#include <dmpc/control/constrained_solver.hpp>

#include <algorithm>
#include <cmath>
#include <limits>
#include <string>

namespace dmpc {

namespace detail {

DMPC_FUNC const char* to_string(ConstraintPath p) {
  switch (p) {
    case ConstraintPath::None: return "none";
    case ConstraintPath::Saturate: return "saturate";
    case ConstraintPath::Clamp: return "clamp";
    case ConstraintPath::Scalar1D: return "scalar_1d";
    case ConstraintPath::BoxDecision: return "box_fgm_decision";
    case ConstraintPath::BoxLevels: return "box_fgm_levels";
    case ConstraintPath::Dense: return "dense_qp";
  }
  return "unknown";
}

constexpr double kInf = std::numeric_limits<double>::infinity();

// Fills [lo, hi] (n entries) from optional bound vectors, checking sizes, NaN and order.
template <typename Scalar>
void bound_pair(const Vector<Scalar>& mn, const Vector<Scalar>& mx, Index n,
                const std::string& field, const char* lo_name, const char* hi_name,
                Vector<Scalar>& lo, Vector<Scalar>& hi) {
  const Scalar inf = std::numeric_limits<Scalar>::infinity();
  lo = Vector<Scalar>::Constant(n, -inf);
  hi = Vector<Scalar>::Constant(n, inf);
  if (mn.size() > 0) {
    detail::require_size(mn, n, 1, field + "." + lo_name);
    for (Index i = 0; i < n; ++i)
      if (std::isnan(static_cast<double>(mn(i))) || mn(i) == inf)
        throw InvalidArgument(field + "." + lo_name,
                              "entry " + std::to_string(i) + " is NaN or +inf");
    lo = mn;
  }
  if (mx.size() > 0) {
    detail::require_size(mx, n, 1, field + "." + hi_name);
    for (Index i = 0; i < n; ++i)
      if (std::isnan(static_cast<double>(mx(i))) || mx(i) == -inf)
        throw InvalidArgument(field + "." + hi_name,
                              "entry " + std::to_string(i) + " is NaN or -inf");
    hi = mx;
  }
  for (Index i = 0; i < n; ++i)
    if (lo(i) > hi(i))
      throw InvalidArgument(field + "." + lo_name, "entry " + std::to_string(i) + " exceeds " +
                                                       hi_name + " (inverted bounds)");
}

template <typename Scalar>
Vector<Scalar> repeat(const Vector<Scalar>& v, Index times) {
  Vector<Scalar> out(v.size() * times);
  for (Index l = 0; l < times; ++l) out.segment(l * v.size(), v.size()) = v;
  return out;
}

template <typename Scalar>
void check_bounds(const Bounds<Scalar>& b, Index nu, Index ny, const std::string& field) {
  Vector<Scalar> lo, hi;
  bound_pair(b.u_min, b.u_max, nu, field, "u_min", "u_max", lo, hi);
  bound_pair(b.du_min, b.du_max, nu, field, "du_min", "du_max", lo, hi);
  bound_pair(b.y_min, b.y_max, ny, field, "y_min", "y_max", lo, hi);
  if (!(std::isfinite(static_cast<double>(b.output_penalty)) && b.output_penalty >= Scalar(0)))
    throw InvalidArgument(field + ".output_penalty", "must be finite and >= 0");
  if (!(std::isfinite(static_cast<double>(b.output_penalty_quadratic)) &&
        b.output_penalty_quadratic > Scalar(0)))
    throw InvalidArgument(field + ".output_penalty_quadratic", "must be finite and > 0");
}

template <typename Scalar>
void ConstrainedSolver<Scalar>::setup(const ConstraintData<Scalar>& data,
                                      const std::string& field) {
  d_ = data;
  const auto& b = d_.bounds;
  check_bounds(b, d_.nu, d_.ny, field);
  bound_pair(b.u_min, b.u_max, d_.nu, field, "u_min", "u_max", u_lo_, u_hi_);
  bound_pair(b.du_min, b.du_max, d_.nu, field, "du_min", "du_max", du_lo_, du_hi_);
  bound_pair(b.y_min, b.y_max, d_.ny, field, "y_min", "y_max", y_lo_, y_hi_);
  validate(d_.solver);

  nd_ = d_.plan_map.cols();
  const Index nu = d_.nu, Nu = d_.Nu, Np = d_.Np, ny = d_.ny;
  const bool has_u = b.has_input_bounds(), has_du = b.has_move_bounds(),
             has_y = b.has_output_bounds();
  needs_free_output_ = false;
  nsoft_ = 0;
  if (b.empty()) {
    path_ = ConstraintPath::None;
  } else if (d_.handling == ConstraintHandling::Saturate) {
    path_ = ConstraintPath::Saturate;
  } else if (d_.planning_set) {
    if (!has_y)
      path_ = nu == 1 ? ConstraintPath::Clamp : ConstraintPath::BoxDecision;
    else
      path_ = nu == 1 ? ConstraintPath::Scalar1D : ConstraintPath::Dense;
  } else {
    if (has_y || (has_u && has_du))
      path_ = ConstraintPath::Dense;
    else if (has_du)
      path_ = ConstraintPath::BoxDecision;
    else
      path_ = ConstraintPath::BoxLevels;
  }
  const bool box = path_ == ConstraintPath::BoxDecision || path_ == ConstraintPath::BoxLevels;
  if (box && d_.solver.box_solver == BoxSolver::DualActiveSet) path_ = ConstraintPath::Dense;
  // Planning set: du(k+l) = beta^l d and u(k+l) = u(k-1) + (sum_{m<=l} beta^m) d (eq. 13).
  du_coef_.resize(Nu);
  u_coef_.resize(Nu);
  Scalar p = 1, s = 0;
  for (Index l = 0; l < Nu; ++l, p *= d_.beta) {
    du_coef_(l) = p;
    s += p;
    u_coef_(l) = s;
  }
  BoxQpSettings<Scalar> bs;
  bs.max_iterations = d_.solver.max_iterations;
  bs.tolerance = d_.solver.tolerance;
  // Jacobi scaling z = D y keeps the box a box and lowers the condition number L/mu that sets
  // the fast gradient method's rate (Richter, Jones, Morari 2012).
  use_active_set_ = box && d_.solver.box_solver == BoxSolver::ActiveSet;
  working_.clear();
  auto setup_box = [&](const Matrix<Scalar>& Hb) {
    scale_ = Hb.diagonal().cwiseSqrt().cwiseInverse();
    if (use_active_set_) {
      ActiveSetSettings<Scalar> as;
      as.max_iterations = d_.solver.max_iterations;
      active_set_.setup(scale_.asDiagonal() * Hb * scale_.asDiagonal(), as);
      working_.assign(static_cast<std::size_t>(Hb.rows()), BoundState::Free);
    } else {
      box_.setup(scale_.asDiagonal() * Hb * scale_.asDiagonal(), bs);
    }
  };
  if (path_ == ConstraintPath::BoxDecision) setup_box(d_.hessian);
  if (path_ == ConstraintPath::BoxLevels) {
    // theta = D z - c with z the input levels over Nu and c = [u(k-1); 0; ...]
    levels_from_decision_ = Matrix<Scalar>::Identity(Nu * nu, Nu * nu);
    for (Index l = 1; l < Nu; ++l)
      levels_from_decision_.block(l * nu, (l - 1) * nu, nu, nu) = -Matrix<Scalar>::Identity(nu, nu);
    hessian_levels_map_ = levels_from_decision_.transpose() * d_.hessian;
    const Matrix<Scalar> Hz = hessian_levels_map_ * levels_from_decision_;
    setup_box(Scalar(0.5) * (Hz + Hz.transpose()));
  }
  if (path_ == ConstraintPath::Scalar1D) {
    needs_free_output_ = true;
    breaks_.resize(2 * Np * ny);
  }
  if (path_ == ConstraintPath::Dense) {
    needs_free_output_ = has_y;
    nsoft_ = has_y ? Np * ny : 0;
    const Index n = nd_ + nsoft_;
    Index rows = 0;
    row_du_ = has_du ? rows : -1;
    rows += has_du ? Nu * nu : 0;
    row_u_ = has_u ? rows : -1;
    rows += has_u ? Nu * nu : 0;
    row_y_ = has_y ? rows : -1;
    rows += has_y ? 2 * Np * ny : 0;
    row_s_ = has_y ? rows : -1;
    rows += nsoft_;
    Matrix<Scalar> G = Matrix<Scalar>::Zero(rows, n);
    if (has_du) G.block(row_du_, 0, Nu * nu, nd_) = d_.plan_map;
    if (has_u) {  // cumulative sums of the plan: u(k+l) - u(k-1)
      Matrix<Scalar> L = Matrix<Scalar>::Zero(Nu * nu, Nu * nu);
      for (Index l = 0; l < Nu; ++l)
        for (Index m = 0; m <= l; ++m) L.block(l * nu, m * nu, nu, nu).setIdentity();
      G.block(row_u_, 0, Nu * nu, nd_) = L * d_.plan_map;
    }
    if (has_y) {  // y + s >= y_min and y - s <= y_max, s >= 0 (one slack per output and step)
      G.block(row_y_, 0, Np * ny, nd_) = d_.output_map;
      G.block(row_y_, nd_, Np * ny, nsoft_).setIdentity();
      G.block(row_y_ + Np * ny, 0, Np * ny, nd_) = d_.output_map;
      G.block(row_y_ + Np * ny, nd_, Np * ny, nsoft_) = -Matrix<Scalar>::Identity(nsoft_, nsoft_);
      G.block(row_s_, nd_, nsoft_, nsoft_).setIdentity();
    }
    Matrix<Scalar> H = Matrix<Scalar>::Zero(n, n);
    H.topLeftCorner(nd_, nd_) = d_.hessian;
    // The QP is half the cost (11a): a violation v costs rho v + rho2 v^2 there.
    if (nsoft_ > 0)
      H.bottomRightCorner(nsoft_, nsoft_).diagonal().setConstant(b.output_penalty_quadratic);
    DenseQpSettings<Scalar> ds;
    ds.max_iterations = d_.solver.max_iterations;
    ds.tolerance = d_.solver.tolerance;
    dense_.setup(H, G, ds);
    lo_.resize(rows);
    hi_.resize(rows);
    z_.setZero(n);
    f_.setZero(n);
  } else {
    const Index n = nd_;
    lo_.resize(n);
    hi_.resize(n);
    z_.setZero(n);
    f_.setZero(n);
  }
  warm_.setZero(z_.size());
  theta_unc_.setZero(nd_);
  (void)kInf;
}

template <typename Scalar>
bool ConstrainedSolver<Scalar>::decision_box(const Eigen::Ref<const Vector<Scalar>>& u_prev) {
  // Every planning-set bound is an interval in each component of d (conventions section 5).
  const Scalar inf = std::numeric_limits<Scalar>::infinity();
  bool feasible = true;
  for (Index c = 0; c < d_.nu; ++c) {
    Scalar lo = -inf, hi = inf;
    auto meet = [&](Scalar a, Scalar L, Scalar U) {  // a d in [L, U]
      if (a > Scalar(0)) {
        lo = std::max(lo, L / a);
        hi = std::min(hi, U / a);
      } else if (a < Scalar(0)) {
        lo = std::max(lo, U / a);
        hi = std::min(hi, L / a);
      } else if (L > Scalar(0) || U < Scalar(0)) {
        feasible = false;
      }
    };
    for (Index l = 0; l < d_.Nu; ++l) {
      meet(du_coef_(l), du_lo_(c), du_hi_(c));
      meet(u_coef_(l), u_lo_(c) - u_prev(c), u_hi_(c) - u_prev(c));
    }
    lo_(c) = lo;
    hi_(c) = hi;
    if (lo > hi) feasible = false;
  }
  return feasible;
}

template <typename Scalar>
bool ConstrainedSolver<Scalar>::saturate_first_move(
    Eigen::Ref<Vector<Scalar>> theta, const Eigen::Ref<const Vector<Scalar>>& u_prev) const {
  // The move is changed only where a bound is active: recomputing du as (u_prev + du) - u_prev
  // would round it, and report a clip, even when nothing was clipped.
  bool clipped = false;
  for (Index c = 0; c < d_.nu; ++c) {
    Scalar du = std::min(std::max(theta(c), du_lo_(c)), du_hi_(c));
    const Scalar u = u_prev(c) + du;
    if (u < u_lo_(c))
      du = u_lo_(c) - u_prev(c);  // input limits win
    else if (u > u_hi_(c))
      du = u_hi_(c) - u_prev(c);
    if (du != theta(c)) clipped = true;
    theta(c) = du;
  }
  return clipped;
}

template <typename Scalar>
Scalar ConstrainedSolver<Scalar>::scalar_soft_minimum(
    Scalar h, Scalar f, Scalar lo, Scalar hi, const Eigen::Ref<const Vector<Scalar>>& y_free,
    Scalar& violation) {
  // Minimise 0.5 h d^2 + f d + sum_r (rho/2 v_r + rho2/2 v_r^2), v_r = max(0, a_r d - b_r), over
  // [lo, hi]: convex and piecewise quadratic, so walk its pieces between the breakpoints b_r/a_r.
  const Scalar rho = d_.bounds.output_penalty, rho2 = d_.bounds.output_penalty_quadratic;
  const Index m = d_.Np * d_.ny;
  auto row = [&](Index k, Scalar& a, Scalar& bb) {  // k < m: lower bounds, k >= m: upper
    const Index r = k % m, c = r % d_.ny;
    const Scalar phi = d_.output_map(r, 0);
    if (k < m) {
      a = -phi;
      bb = y_free(r) - y_lo_(c);
    } else {
      a = phi;
      bb = y_hi_(c) - y_free(r);
    }
  };
  Index nb = 0;
  for (Index k = 0; k < 2 * m; ++k) {
    Scalar a, bb;
    row(k, a, bb);
    if (a != Scalar(0) && std::isfinite(static_cast<double>(bb))) {
      const Scalar t = bb / a;
      if (t > lo && t < hi) breaks_(nb++) = t;
    }
  }
  std::sort(breaks_.data(), breaks_.data() + nb);
  Scalar start = lo, best = lo;
  for (Index seg = 0; seg <= nb; ++seg) {
    const Scalar end = seg < nb ? breaks_(seg) : hi;
    Scalar probe;
    if (std::isfinite(static_cast<double>(start)) && std::isfinite(static_cast<double>(end)))
      probe = (start + end) / 2;
    else if (std::isfinite(static_cast<double>(end)))
      probe = end - 1;
    else if (std::isfinite(static_cast<double>(start)))
      probe = start + 1;
    else
      probe = 0;
    Scalar alpha = h, gamma = f;
    for (Index k = 0; k < 2 * m; ++k) {
      Scalar a, bb;
      row(k, a, bb);
      if (a * probe - bb > Scalar(0)) {
        alpha += rho2 * a * a;
        gamma += a * (rho / 2 - rho2 * bb);
      }
    }
    const Scalar root = -gamma / alpha;
    best = std::min(std::max(root, start), end);
    if (root < end || seg == nb) break;  // the derivative turns non-negative in this piece
    start = end;
  }
  violation = 0;
  for (Index k = 0; k < 2 * m; ++k) {
    Scalar a, bb;
    row(k, a, bb);
    violation = std::max(violation, a * best - bb);
  }
  return best;
}

template <typename Scalar>
void ConstrainedSolver<Scalar>::reset() {
  warm_.setZero();
  std::fill(working_.begin(), working_.end(), BoundState::Free);
  dense_.reset_warm_start();
}

template <typename Scalar>
StepReport<Scalar> ConstrainedSolver<Scalar>::solve(
    Eigen::Ref<Vector<Scalar>> theta, const Eigen::Ref<const Vector<Scalar>>& u_prev,
    const Eigen::Ref<const Vector<Scalar>>& y_free) {
  StepReport<Scalar> rep;
  const Index nu = d_.nu, Nu = d_.Nu;
  const Scalar inf = std::numeric_limits<Scalar>::infinity();
  theta_unc_ = theta;
  // A defined answer: the unconstrained decision with its first move clipped. What is applied
  // and what is broadcast stay one plan (see the Saturate case): DMPC keeps the unconstrained
  // tail du_i(k+1..k+Nu-1|k), CP-DMPC broadcasts the clipped d_i = du_i(k|k).
  auto fallback = [&](StepStatus status) {
    theta = theta_unc_;
    saturate_first_move(theta, u_prev);
    rep.status = status;
    return rep;
  };
  auto solve_box = [&]() {  // the box problem in the scaled variable y = D^-1 z
    f_.array() *= scale_.array();
    lo_.array() /= scale_.array();
    hi_.array() /= scale_.array();
    z_.array() /= scale_.array();
    QpResult<Scalar> r;
    if (use_active_set_) {
      // Warm start: the previous sample's final working set as it is (bench_qp measured it
      // ahead of the shifted one) and the shifted previous solution for the free variables.
      r = active_set_.solve(f_, lo_, hi_, z_, working_);
      working_ = active_set_.active_set();  // same size: no allocation
    } else {
      r = box_.solve(f_, lo_, hi_, z_);
    }
    z_.array() *= scale_.array();
    return r;
  };
  // The unconstrained optimum is feasible: no bound is active at the optimum.
  auto clear_working_set = [&]() { std::fill(working_.begin(), working_.end(), BoundState::Free); };
  auto from_qp = [&](const QpResult<Scalar>& r) {
    rep.iterations = r.iterations;
    if (r.status == QpStatus::Solved) {
      rep.status = StepStatus::Solved;
    } else if (r.status == QpStatus::IterationLimit) {
      rep.status = StepStatus::IterationLimit;
    } else {
      return false;
    }
    return true;
  };
  switch (path_) {
    case ConstraintPath::None: rep.status = StepStatus::Unconstrained; return rep;
    case ConstraintPath::Saturate:
      // Only the applied move is clipped; theta is both the applied move (its first n_ui rows)
      // and the broadcast, so the broadcast must be the plan of the move actually applied,
      // else the peers predict an input that the plant never gets (conventions section 3).
      // DMPC: the plan is theta itself, so the message is the clipped du_i(k|k) followed by
      // the unconstrained optimum's tail du_i(k+1..k+Nu-1|k), unchanged.
      // CP-DMPC: the plan is du_i(k+l|k) = beta_i^l d_i with d_i = du_i(k|k) (eqs. 13, 14e), so
      // the broadcast d_i is the clipped first move itself, and the plan a receiver rebuilds
      // from it, beta_j^l d_j (eq. 13; used shifted one sample in eqs. 15-17), is the plan whose
      // first move was applied. (The unclipped d_i would keep the optimal tail but announce a
      // first move that never happened; a planning-set plan cannot carry both.)
      rep.status = saturate_first_move(theta, u_prev) ? StepStatus::Saturated
                                                      : StepStatus::Unconstrained;
      return rep;
    case ConstraintPath::Clamp: {
      // n_ui = 1: the cost is a convex parabola in d, so its minimiser over an interval is the
      // clamp of the unconstrained minimiser (docs/constraints.md).
      if (!decision_box(u_prev)) return fallback(StepStatus::Infeasible);
      theta(0) = std::min(std::max(theta(0), lo_(0)), hi_(0));
      rep.status = StepStatus::Solved;
      return rep;
    }
    case ConstraintPath::Scalar1D: {
      if (!decision_box(u_prev)) return fallback(StepStatus::Infeasible);
      const Scalar h = d_.hessian(0, 0);
      Scalar viol = 0;
      theta(0) = scalar_soft_minimum(h, -h * theta_unc_(0), lo_(0), hi_(0), y_free, viol);
      rep.max_output_violation = std::max(Scalar(0), viol);
      rep.status = rep.max_output_violation > d_.solver.tolerance ? StepStatus::SoftViolated
                                                                  : StepStatus::Solved;
      return rep;
    }
    case ConstraintPath::BoxDecision: {
      if (d_.planning_set) {
        if (!decision_box(u_prev)) return fallback(StepStatus::Infeasible);
      } else {
        for (Index l = 0; l < Nu; ++l) {
          lo_.segment(l * nu, nu) = du_lo_;
          hi_.segment(l * nu, nu) = du_hi_;
        }
      }
      // A feasible unconstrained optimum is the constrained one: no iterations needed.
      if ((theta.array() >= lo_.array()).all() && (theta.array() <= hi_.array()).all()) {
        warm_ = theta;
        clear_working_set();
        rep.status = StepStatus::Solved;
        return rep;
      }
      if (!d_.planning_set) {
        // warm start: the previous plan shifted by one sample (the last move 0)
        for (Index l = 0; l + 1 < Nu; ++l) z_.segment(l * nu, nu) = warm_.segment((l + 1) * nu, nu);
        z_.tail(nu).setZero();
      }
      if (d_.planning_set) z_ = warm_;
      f_.noalias() = -d_.hessian * theta_unc_;
      const auto r = solve_box();
      if (!from_qp(r)) return fallback(StepStatus::Infeasible);
      theta = z_;
      warm_ = z_;
      return rep;
    }
    case ConstraintPath::BoxLevels: {
      for (Index l = 0; l < Nu; ++l) {
        lo_.segment(l * nu, nu) = u_lo_;
        hi_.segment(l * nu, nu) = u_hi_;
      }
      // Levels of the unconstrained plan: if they are feasible, that plan is the optimum.
      bool inside = true;
      for (Index l = 0; l < Nu; ++l)
        for (Index c = 0; c < nu; ++c) {
          const Index k = l * nu + c;
          z_(k) = (l ? z_(k - nu) : u_prev(c)) + theta_unc_(k);
          inside = inside && z_(k) >= u_lo_(c) && z_(k) <= u_hi_(c);
        }
      if (inside) {
        warm_ = z_;
        clear_working_set();
        rep.status = StepStatus::Solved;
        return rep;
      }
      theta_unc_.head(nu) += u_prev;  // theta + c
      f_.noalias() = -hessian_levels_map_ * theta_unc_;
      theta_unc_.head(nu) -= u_prev;
      // warm start: the previous levels shifted by one sample, the last one repeated
      for (Index l = 0; l + 1 < Nu; ++l) z_.segment(l * nu, nu) = warm_.segment((l + 1) * nu, nu);
      z_.tail(nu) = warm_.tail(nu);
      const auto r = solve_box();
      if (!from_qp(r)) return fallback(StepStatus::Infeasible);
      warm_ = z_;
      theta.noalias() = levels_from_decision_ * z_;
      theta.head(nu) -= u_prev;
      return rep;
    }
    case ConstraintPath::Dense: {
      const Index Np = d_.Np, ny = d_.ny;
      f_.head(nd_).noalias() = -d_.hessian * theta_unc_;
      if (nsoft_ > 0) f_.tail(nsoft_).setConstant(d_.bounds.output_penalty / 2);
      for (Index l = 0; l < Nu; ++l) {
        if (row_du_ >= 0) {
          lo_.segment(row_du_ + l * nu, nu) = du_lo_;
          hi_.segment(row_du_ + l * nu, nu) = du_hi_;
        }
        if (row_u_ >= 0) {
          lo_.segment(row_u_ + l * nu, nu) = u_lo_ - u_prev;
          hi_.segment(row_u_ + l * nu, nu) = u_hi_ - u_prev;
        }
      }
      if (row_y_ >= 0) {
        for (Index l = 0; l < Np; ++l)
          for (Index c = 0; c < ny; ++c) {
            const Index r = l * ny + c;
            lo_(row_y_ + r) = y_lo_(c) - y_free(r);
            hi_(row_y_ + r) = inf;
            lo_(row_y_ + Np * ny + r) = -inf;
            hi_(row_y_ + Np * ny + r) = y_hi_(c) - y_free(r);
          }
        lo_.segment(row_s_, nsoft_).setZero();
        hi_.segment(row_s_, nsoft_).setConstant(inf);
      }
      // Warm from the previous sample's active rows and factors (H and G are fixed): the
      // same optimum as a cold solve, fewer active-set changes (DenseQpSolver::solve_warm).
      const auto r = dense_.solve_warm(f_, lo_, hi_, z_);
      if (!from_qp(r)) return fallback(StepStatus::Infeasible);
      theta = z_.head(nd_);
      if (nsoft_ > 0) {
        rep.max_output_violation = std::max(Scalar(0), z_.tail(nsoft_).maxCoeff());
        if (rep.status == StepStatus::Solved && rep.max_output_violation > d_.solver.tolerance)
          rep.status = StepStatus::SoftViolated;
      }
      if (rep.status == StepStatus::IterationLimit) saturate_first_move(theta, u_prev);
      return rep;
    }
  }
  return rep;
}

}  // namespace detail
}  // namespace dmpc
