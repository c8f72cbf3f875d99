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
    case ConstraintPath::SoftBox: return "soft_box";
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
      path_ = nu == 1 ? ConstraintPath::Scalar1D : ConstraintPath::SoftBox;
  } else {
    if (has_u && has_du)
      path_ = ConstraintPath::Dense;
    else if (has_y)
      path_ = ConstraintPath::SoftBox;  // the hard bounds are a box in the moves or the levels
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
  soft_levels_ = path_ == ConstraintPath::SoftBox && !d_.planning_set && has_u;
  if (path_ == ConstraintPath::BoxLevels || soft_levels_) {
    // theta = D z - c with z the input levels over Nu and c = [u(k-1); 0; ...]
    levels_from_decision_ = Matrix<Scalar>::Identity(Nu * nu, Nu * nu);
    for (Index l = 1; l < Nu; ++l)
      levels_from_decision_.block(l * nu, (l - 1) * nu, nu, nu) = -Matrix<Scalar>::Identity(nu, nu);
    hessian_levels_map_ = levels_from_decision_.transpose() * d_.hessian;
  }
  if (path_ == ConstraintPath::BoxLevels) {
    const Matrix<Scalar> Hz = hessian_levels_map_ * levels_from_decision_;
    setup_box(Scalar(0.5) * (Hz + Hz.transpose()));
  }
  if (path_ == ConstraintPath::SoftBox) {
    // The penalised cost over a box in z: z = theta (moves, d_i) or the levels (theta = D z - c).
    needs_free_output_ = true;
    const Index m = Np * ny;
    if (soft_levels_) {
      const Matrix<Scalar> Hz = hessian_levels_map_ * levels_from_decision_;
      sb_H_ = Scalar(0.5) * (Hz + Hz.transpose());
      sb_A_ = d_.output_map * levels_from_decision_;
    } else {
      sb_H_ = d_.hessian;
      sb_A_ = d_.output_map;
    }
    sb_At_ = sb_A_.transpose();
    sb_M_ = sb_H_;
    sb_L_.setZero(nd_, nd_);
    sb_Y_.setZero(nd_, nd_);
    sb_S_.setZero(nd_, nd_);
    sb_lo_row_.resize(m);
    sb_hi_row_.resize(m);
    sb_rnorm_ = sb_A_.rowwise().norm();
    for (Index r = 0; r < m; ++r) {
      sb_lo_row_(r) = y_lo_(r % ny);
      sb_hi_row_(r) = y_hi_(r % ny);
    }
    for (Vector<Scalar>* v : {&sb_y0_, &sb_t_, &sb_dt_, &sb_coef_}) v->setZero(m);
    for (Vector<Scalar>* v : {&sb_fv_, &sb_z_, &sb_zs_, &sb_p_, &sb_g_, &sb_v_, &sb_w_, &sb_b_,
                              &sb_lo_, &sb_hi_, &sb_f_})
      v->setZero(nd_);
    sb_row_.assign(static_cast<std::size_t>(m), 0);
    sb_var_.assign(static_cast<std::size_t>(nd_), 0);
    sb_free_.assign(static_cast<std::size_t>(nd_), 0);
    sb_kink_.assign(static_cast<std::size_t>(nd_), 0);
    sb_kink_.clear();  // capacity nd: at most nd independent kinks (no allocation later)
    sb_updates_ = 0;
  }
  if (path_ == ConstraintPath::Scalar1D) {
    needs_free_output_ = true;
    breaks_.resize(2 * Np * ny);
  }
  setup_dense_ = path_ == ConstraintPath::Dense || path_ == ConstraintPath::SoftBox;
  if (setup_dense_) {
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
bool ConstrainedSolver<Scalar>::update_bounds(const Bounds<Scalar>& b, const std::string& field) {
  check_bounds(b, d_.nu, d_.ny, field);
  // The dense QP's Hessian holds the quadratic penalty (setup); everything else setup builds
  // (paths, factors, maps) depends on the kinds of bounds only, never on their values.
  if (b.output_penalty_quadratic != d_.bounds.output_penalty_quadratic) return false;
  bound_pair(b.u_min, b.u_max, d_.nu, field, "u_min", "u_max", u_lo_, u_hi_);
  bound_pair(b.du_min, b.du_max, d_.nu, field, "du_min", "du_max", du_lo_, du_hi_);
  bound_pair(b.y_min, b.y_max, d_.ny, field, "y_min", "y_max", y_lo_, y_hi_);
  d_.bounds = b;
  if (path_ == ConstraintPath::SoftBox)
    for (Index r = 0; r < sb_lo_row_.size(); ++r) {
      sb_lo_row_(r) = y_lo_(r % d_.ny);
      sb_hi_row_(r) = y_hi_(r % d_.ny);
    }
  // The warm start of the old bounds is forgotten: after a large change (the comfort band of
  // the night) it costs more active-set iterations than a cold start (bench_controllers
  // run_building_plant: 43-49 instead of 25 at the band's change), and the next solve is then
  // the one a new set-up would make.
  reset();
  return true;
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

// SoftBox (docs/constraints.md, "Soft output bounds at building size"): the Dense QP's problem
// with its slacks eliminated, s_r = dist(t_r, [y_lo, y_hi]) (one slack per output and step, as
// there), so that the decision z (nd numbers) is all that remains:
//   min 0.5 z'Hz + f'z + sum_r p(t_r),  t_r = y0_r + a_r'z,  lo <= z <= hi,
//   p(t) = (rho/2) v + (rho2/2) v^2,  v = max(0, y_lo - t, t - y_hi).
// p is convex and piecewise quadratic; its kinks are the band's edges. A working set fixes
// variables at their bounds and holds rows at a kink (a_r'z = kink - y0_r); every other row is
// in one regime, inside the band (p = 0) or beyond one edge (p quadratic, rho2 a_r a_r' in the
// model Hessian M). KKT of the problem at z: the gradient of the smooth part plus
// sum_kinks a_r w_r plus the bound multipliers vanishes, with w_r in the subdifferential of p
// at the kink ([0, rho/2] at y_hi, [-rho/2, 0] at y_lo) and the bound multipliers of the right
// sign. Every answer of this path satisfies these conditions (to the tolerances below), so it
// is the optimum of the strictly convex problem, the Dense path's.
namespace soft {
constexpr signed char kFree = 0, kAtLow = 1, kAtHigh = 2, kViolLow = 3, kViolHigh = 4;
inline bool violated(signed char s) { return s == kViolLow || s == kViolHigh; }
inline bool kink(signed char s) { return s == kAtLow || s == kAtHigh; }
}  // namespace soft

template <typename Scalar>
void ConstrainedSolver<Scalar>::soft_set_row(Index r, signed char state) {
  signed char& old = sb_row_[static_cast<std::size_t>(r)];
  if (soft::violated(old) != soft::violated(state)) {
    const Scalar c = soft::violated(state) ? d_.bounds.output_penalty_quadratic
                                           : -d_.bounds.output_penalty_quadratic;
    sb_M_.template selfadjointView<Eigen::Lower>().rankUpdate(sb_At_.col(r), c);
    ++sb_updates_;
  }
  old = state;
}

// The subdifferential of p at row r's kink: [cap(false), cap(true)].
template <typename Scalar>
Scalar ConstrainedSolver<Scalar>::soft_row_cap(Index r, bool high) const {
  const Scalar half = d_.bounds.output_penalty / 2;
  const signed char s = sb_row_[static_cast<std::size_t>(r)];
  const bool both = sb_lo_row_(r) == sb_hi_row_(r);
  if (high) return s == soft::kAtHigh || both ? half : Scalar(0);
  return s == soft::kAtLow || both ? -half : Scalar(0);
}

// The minimiser sb_zs_ of the model (M, the regimes' linear terms) with the working set held,
// the kink multipliers sb_w_ (order of sb_kink_) and the gradient sb_g_ of the Lagrangian
// without the bound multipliers (so -sb_g_ at a fixed variable is its multiplier). A Cholesky
// factor of M_FF and of the Schur complement of the kinks, no allocation. False when a pivot
// is not positive (kinks dependent to rounding).
template <typename Scalar>
bool ConstrainedSolver<Scalar>::soft_model(Index& solves) {
  ++solves;
  const Index nd = nd_, m = sb_A_.rows(), k = static_cast<Index>(sb_kink_.size());
  const Scalar rho_l = d_.bounds.output_penalty / 2, rho2 = d_.bounds.output_penalty_quadratic;
  for (Index r = 0; r < m; ++r) {
    const signed char s = sb_row_[static_cast<std::size_t>(r)];
    sb_coef_(r) = s == soft::kViolHigh  ? rho_l + rho2 * (sb_y0_(r) - sb_hi_row_(r))
                  : s == soft::kViolLow ? -rho_l + rho2 * (sb_y0_(r) - sb_lo_row_(r))
                                        : Scalar(0);
  }
  sb_fv_ = sb_f_;
  sb_fv_.noalias() += sb_At_ * sb_coef_;
  Index nf = 0;
  sb_p_ = sb_z_;  // the fixed part of z
  for (Index i = 0; i < nd; ++i)
    if (sb_var_[static_cast<std::size_t>(i)] == 0) {
      sb_free_[static_cast<std::size_t>(nf++)] = i;
      sb_p_(i) = 0;
    }
  sb_g_.noalias() = sb_M_.template selfadjointView<Eigen::Lower>() * sb_p_;
  sb_g_ += sb_fv_;
  const Scalar tiny = std::numeric_limits<Scalar>::epsilon() * Scalar(16);
  // L L' = M_FF (lower triangle of M, free indices ascending)
  for (Index j = 0; j < nf; ++j) {
    const Index fj = sb_free_[static_cast<std::size_t>(j)];
    Scalar d = sb_M_(fj, fj);
    for (Index p = 0; p < j; ++p) d -= sb_L_(j, p) * sb_L_(j, p);
    if (!(d > tiny * sb_M_(fj, fj))) return false;
    d = std::sqrt(d);
    sb_L_(j, j) = d;
    for (Index i = j + 1; i < nf; ++i) {
      Scalar v = sb_M_(sb_free_[static_cast<std::size_t>(i)], fj);
      for (Index p = 0; p < j; ++p) v -= sb_L_(i, p) * sb_L_(j, p);
      sb_L_(i, j) = v / d;
    }
  }
  auto forward = [&](Scalar* x) {  // x <- L^{-1} x
    for (Index i = 0; i < nf; ++i) {
      Scalar v = x[i];
      for (Index p = 0; p < i; ++p) v -= sb_L_(i, p) * x[p];
      x[i] = v / sb_L_(i, i);
    }
  };
  for (Index i = 0; i < nf; ++i) sb_v_(i) = -sb_g_(sb_free_[static_cast<std::size_t>(i)]);
  forward(sb_v_.data());
  if (k > nf) return false;
  if (k > 0) {
    for (Index j = 0; j < k; ++j) {
      const Index r = sb_kink_[static_cast<std::size_t>(j)];
      const signed char s = sb_row_[static_cast<std::size_t>(r)];
      const Scalar kink = s == soft::kAtHigh ? sb_hi_row_(r) : sb_lo_row_(r);
      // a_F' z_F = kink - y0 - a_X' z_X
      sb_b_(j) = kink - sb_y0_(r) - sb_At_.col(r).dot(sb_p_);
      for (Index i = 0; i < nf; ++i) sb_Y_(i, j) = sb_At_(sb_free_[static_cast<std::size_t>(i)], r);
      forward(&sb_Y_(0, j));
    }
    // S = Y'Y, S w = Y'v - b, then v <- v - Y w
    for (Index j = 0; j < k; ++j) {
      for (Index i = j; i < k; ++i) sb_S_(i, j) = sb_Y_.col(i).head(nf).dot(sb_Y_.col(j).head(nf));
      sb_w_(j) = sb_Y_.col(j).head(nf).dot(sb_v_.head(nf)) - sb_b_(j);
    }
    for (Index j = 0; j < k; ++j) {
      Scalar d = sb_S_(j, j);
      for (Index p = 0; p < j; ++p) d -= sb_S_(j, p) * sb_S_(j, p);
      if (!(d > Scalar(1e3) * tiny * sb_S_(j, j))) return false;
      d = std::sqrt(d);
      sb_S_(j, j) = d;
      for (Index i = j + 1; i < k; ++i) {
        Scalar v = sb_S_(i, j);
        for (Index p = 0; p < j; ++p) v -= sb_S_(i, p) * sb_S_(j, p);
        sb_S_(i, j) = v / d;
      }
    }
    for (Index i = 0; i < k; ++i) {  // forward, then backward with S's factor
      Scalar v = sb_w_(i);
      for (Index p = 0; p < i; ++p) v -= sb_S_(i, p) * sb_w_(p);
      sb_w_(i) = v / sb_S_(i, i);
    }
    for (Index i = k - 1; i >= 0; --i) {
      Scalar v = sb_w_(i);
      for (Index p = i + 1; p < k; ++p) v -= sb_S_(p, i) * sb_w_(p);
      sb_w_(i) = v / sb_S_(i, i);
    }
    for (Index j = 0; j < k; ++j) sb_v_.head(nf) -= sb_w_(j) * sb_Y_.col(j).head(nf);
  }
  for (Index i = nf - 1; i >= 0; --i) {  // z_F = L^{-T} v
    Scalar v = sb_v_(i);
    for (Index p = i + 1; p < nf; ++p) v -= sb_L_(p, i) * sb_v_(p);
    sb_v_(i) = v / sb_L_(i, i);
  }
  sb_zs_ = sb_p_;
  for (Index i = 0; i < nf; ++i) sb_zs_(sb_free_[static_cast<std::size_t>(i)]) = sb_v_(i);
  // gradient of the Lagrangian without the bound multipliers
  sb_g_.noalias() = sb_M_.template selfadjointView<Eigen::Lower>() * sb_zs_;
  sb_g_ += sb_fv_;
  for (Index j = 0; j < k; ++j)
    sb_g_ += sb_w_(j) * sb_At_.col(sb_kink_[static_cast<std::size_t>(j)]);
  return sb_zs_.allFinite() && sb_w_.head(k).allFinite();
}

template <typename Scalar>
bool ConstrainedSolver<Scalar>::solve_soft_box(Index& iterations) {
  using namespace soft;
  const Index nd = nd_, m = sb_A_.rows();
  const Scalar tol = d_.solver.tolerance;
  const Scalar rho_l = d_.bounds.output_penalty / 2;
  auto tol_at = [&](Scalar b) { return tol * std::max(Scalar(1), std::abs(b)); };
  const Scalar tol_mult = Scalar(1e3) * std::numeric_limits<Scalar>::epsilon() *
                          std::max({Scalar(1), rho_l, sb_f_.template lpNorm<Eigen::Infinity>(),
                                    sb_H_.diagonal().maxCoeff()});
  auto var_state = [&](Index i) -> signed char& { return sb_var_[static_cast<std::size_t>(i)]; };
  auto row_state = [&](Index r) -> signed char { return sb_row_[static_cast<std::size_t>(r)]; };
  // The held variable (rel_var) or kinked output (rel_kink) whose multiplier has the wrong sign
  // by the most, more than tol_mult: the one to release; both -1 when none has.
  auto most_wrong_multiplier = [&](Index& rel_var, Index& rel_kink) {
    Scalar worst = tol_mult;
    rel_var = -1;
    rel_kink = -1;
    for (Index i = 0; i < nd; ++i) {
      const signed char v = var_state(i);
      if (v == 0 || sb_lo_(i) == sb_hi_(i)) continue;
      const Scalar e = v == 1 ? -sb_g_(i)
                              : sb_g_(i);  // > 0: the multiplier -g_i has the wrong sign
      if (e > worst) worst = e, rel_var = i, rel_kink = -1;
    }
    for (std::size_t j = 0; j < sb_kink_.size(); ++j) {
      const Index r = sb_kink_[j];
      const Scalar w = sb_w_(static_cast<Index>(j));
      const Scalar e = std::max(w - soft_row_cap(r, true), soft_row_cap(r, false) - w);
      if (e > worst) worst = e, rel_kink = static_cast<Index>(j), rel_var = -1;
    }
  };
  // Releases kinked output j of sb_kink_ (its multiplier w has the wrong sign): the row leaves
  // the band edge, to the violated side its multiplier points to or to free, and the kink list.
  // Returns the row's state before the release.
  auto release_kink = [&](Index j) -> signed char {
    const Index r = sb_kink_[static_cast<std::size_t>(j)];
    const Scalar w = sb_w_(j);
    const Scalar hi = soft_row_cap(r, true), lo = soft_row_cap(r, false);
    const signed char before = row_state(r);
    signed char next = kFree;
    if (w > hi) next = before == kAtHigh || hi > 0 ? kViolHigh : kFree;
    if (w < lo) next = before == kAtLow || lo < 0 ? kViolLow : kFree;
    soft_set_row(r, next);
    sb_kink_.erase(sb_kink_.begin() + j);
    return before;
  };
  auto rebuild_kinks = [&]() {
    sb_kink_.clear();
    for (Index r = 0; r < m; ++r)
      if (kink(row_state(r)) && static_cast<Index>(sb_kink_.size()) < nd)
        sb_kink_.push_back(r);
      else if (kink(row_state(r)))
        soft_set_row(r, kFree);
  };
  if (sb_updates_ > 8 * nd) {  // fresh M, so that rounding in the rank-one changes stays small
    sb_M_ = sb_H_;
    for (Index r = 0; r < m; ++r)
      if (violated(row_state(r)))
        sb_M_.template selfadjointView<Eigen::Lower>().rankUpdate(
            sb_At_.col(r), d_.bounds.output_penalty_quadratic);
    sb_updates_ = 0;
  }
  // Warm start: the previous sample's working set and regimes as they are (shifting them by
  // one sample measured 8 times slower on the building of bench_controllers: the optimal
  // working set there moves little in the horizon's own index from one sample to the next).
  // Rows held at an edge that does not exist; fixed variables at an infinite bound: released.
  for (Index r = 0; r < m; ++r) {
    const signed char s = row_state(r);
    if ((s == kAtHigh || s == kViolHigh) && !std::isfinite(static_cast<double>(sb_hi_row_(r))))
      soft_set_row(r, kFree);
    if ((s == kAtLow || s == kViolLow) && !std::isfinite(static_cast<double>(sb_lo_row_(r))))
      soft_set_row(r, kFree);
  }
  auto place_fixed = [&]() {
    for (Index i = 0; i < nd; ++i) {
      signed char& v = var_state(i);
      if (sb_lo_(i) == sb_hi_(i) && v == 0) v = 1;
      if (v == 1 && !std::isfinite(static_cast<double>(sb_lo_(i)))) v = 0;
      if (v == 2 && !std::isfinite(static_cast<double>(sb_hi_(i)))) v = 0;
      if (v == 1) sb_z_(i) = sb_lo_(i);
      if (v == 2) sb_z_(i) = sb_hi_(i);
    }
  };
  place_fixed();
  rebuild_kinks();

  // Phase 1: from the guessed working set, one change per solve of the model: first the most
  // wrong multiplier (as DenseQpSolver's warm start drops the negative ones first), then the
  // condition of the answer's position that is violated most (a variable outside its box; a
  // row beyond an edge that its regime does not price, which is held at that edge; a row
  // priced beyond an edge that is back inside, held there too). An answer with nothing to
  // change satisfies KKT: done. At most 4 nd + 8 solves, then phase 2.
  // The last change (kind, index, former state), undone when the model cannot be solved after
  // it: the answer before it then meets the working set, and phase 2 may start there.
  enum { kNone, kVar, kRow, kRelease } last = kNone;
  Index last_index = -1;
  signed char last_state = 0;
  bool inside = false;  // the last answer lies in the box
  const Index passes = 4 * nd + 8;
  bool phase1 = true, from_answer = false;
  for (Index pass = 0; pass < passes && phase1; ++pass) {
    if (!soft_model(iterations)) {
      if (last == kVar) var_state(last_index) = last_state;
      if (last == kRow) soft_set_row(last_index, last_state), sb_kink_.pop_back();
      if (last == kRelease) soft_set_row(last_index, last_state), sb_kink_.push_back(last_index);
      from_answer = last != kNone && inside;
      break;
    }
    last = kNone;
    inside = true;
    for (Index i = 0; i < nd; ++i)
      if (var_state(i) == 0 &&
          (sb_zs_(i) < sb_lo_(i) - tol_at(sb_lo_(i)) || sb_zs_(i) > sb_hi_(i) + tol_at(sb_hi_(i))))
        inside = false;
    Index rel_var = -1, rel_kink = -1;
    most_wrong_multiplier(rel_var, rel_kink);
    if (rel_var >= 0) {
      last = kVar, last_index = rel_var, last_state = var_state(rel_var);
      var_state(rel_var) = 0;
      continue;
    }
    if (rel_kink >= 0) {
      last = kRelease, last_index = sb_kink_[static_cast<std::size_t>(rel_kink)];
      last_state = release_kink(rel_kink);
      continue;
    }
    sb_t_ = sb_y0_;
    sb_t_.noalias() += sb_A_ * sb_zs_;
    Scalar most = 0;
    Index add_var = -1, add_row = -1;
    signed char side = 0;
    for (Index i = 0; i < nd; ++i) {
      if (var_state(i) != 0) continue;
      const Scalar below = sb_lo_(i) - sb_zs_(i), above = sb_zs_(i) - sb_hi_(i);
      if (below > tol_at(sb_lo_(i)) && below > most) most = below, add_var = i, side = 1;
      if (above > tol_at(sb_hi_(i)) && above > most) most = above, add_var = i, side = 2;
    }
    for (Index r = 0; r < m; ++r) {
      const signed char st = row_state(r);
      if (kink(st)) continue;
      const Scalar t = sb_t_(r), lo = sb_lo_row_(r), hi = sb_hi_row_(r);
      const bool above = t > hi + tol_at(hi), below = t < lo - tol_at(lo);
      if (sb_rnorm_(r) == 0) {  // the decision does not move this output: its regime is fixed
        soft_set_row(r, above ? kViolHigh : below ? kViolLow : kFree);
        continue;
      }
      Scalar e = 0;
      signed char at = 0;
      if (st == kFree && above) e = t - hi, at = kAtHigh;
      if (st == kFree && below) e = lo - t, at = kAtLow;
      if (st == kViolHigh && t < hi - tol_at(hi)) e = hi - t, at = kAtHigh;
      if (st == kViolLow && t > lo + tol_at(lo)) e = t - lo, at = kAtLow;
      e /= sb_rnorm_(r);
      if (at != 0 && e > most) most = e, add_var = -1, add_row = r, side = at;
    }
    if (add_var >= 0) {
      last = kVar, last_index = add_var, last_state = 0;
      var_state(add_var) = side;
      sb_z_(add_var) = side == 1 ? sb_lo_(add_var) : sb_hi_(add_var);
    } else if (add_row >= 0) {
      if (static_cast<Index>(sb_kink_.size()) >= nd) {
        phase1 = false;
        from_answer = inside;
      } else {
        last = kRow, last_index = add_row, last_state = row_state(add_row);
        soft_set_row(add_row, side);
        sb_kink_.push_back(add_row);
      }
    } else {
      sb_z_ = sb_zs_.cwiseMax(sb_lo_).cwiseMin(sb_hi_);
      sb_t_ = sb_y0_;
      sb_t_.noalias() += sb_A_ * sb_z_;
      return true;
    }
  }
  // Phase 2 from the last point projected into the box, no kinks held, every row in the
  // regime of its position there.
  // Phase 2 starts from the last answer when it lies in the box (it meets the held kinks and
  // bounds; the other rows take the regime of their position there), else from the last point
  // projected into the box with no kinks held.
  if (from_answer) {
    sb_z_ = sb_zs_.cwiseMax(sb_lo_).cwiseMin(sb_hi_);
    sb_t_ = sb_y0_;
    sb_t_.noalias() += sb_A_ * sb_z_;
    for (Index r = 0; r < m; ++r)
      if (!kink(row_state(r)))
        soft_set_row(r, sb_t_(r) > sb_hi_row_(r)   ? kViolHigh
                        : sb_t_(r) < sb_lo_row_(r) ? kViolLow
                                                   : kFree);
  } else {
    sb_z_ = sb_z_.cwiseMax(sb_lo_).cwiseMin(sb_hi_);
    if (!sb_z_.allFinite()) return false;
    for (Index i = 0; i < nd; ++i)
      var_state(i) = sb_z_(i) == sb_lo_(i) ? 1 : sb_z_(i) == sb_hi_(i) ? 2 : 0;
    sb_t_ = sb_y0_;
    sb_t_.noalias() += sb_A_ * sb_z_;
    for (Index r = 0; r < m; ++r)
      soft_set_row(r, sb_t_(r) > sb_hi_row_(r)   ? kViolHigh
                      : sb_t_(r) < sb_lo_row_(r) ? kViolLow
                                                 : kFree);
    sb_kink_.clear();
  }
  // Phase 2: the primal active-set method (Nocedal & Wright 2006, Alg. 16.3, with the kinks as
  // the constraints that join and leave).
  const Index limit = d_.solver.max_iterations;
  for (Index it = 0; it < limit; ++it) {
    if (!soft_model(iterations)) return false;
    sb_p_ = sb_zs_ - sb_z_;
    sb_dt_.noalias() = sb_A_ * sb_p_;
    Scalar alpha = 1;
    Index block_var = -1, block_row = -1;
    signed char block_side = 0;
    // A step of rounding size only (the working set determines z, or z is its minimiser) is
    // the full step: no bound or edge can block it (a blocking row would be dependent).
    Index held = static_cast<Index>(sb_kink_.size());
    for (Index i = 0; i < nd; ++i) held += var_state(i) != 0 ? 1 : 0;
    const bool negligible = held >= nd ||
                            sb_p_.template lpNorm<Eigen::Infinity>() <=
                                Scalar(100) * std::numeric_limits<Scalar>::epsilon() *
                                    (Scalar(1) + sb_z_.template lpNorm<Eigen::Infinity>());
    for (Index i = 0; i < nd && !negligible; ++i) {
      if (var_state(i) != 0) continue;
      const Scalar p = sb_p_(i);
      Scalar a = alpha;
      if (p < 0 && std::isfinite(static_cast<double>(sb_lo_(i))))
        a = (sb_lo_(i) - sb_z_(i)) / p;
      else if (p > 0 && std::isfinite(static_cast<double>(sb_hi_(i))))
        a = (sb_hi_(i) - sb_z_(i)) / p;
      a = std::max(a, Scalar(0));
      if (a < alpha) alpha = a, block_var = i, block_side = p < 0 ? 1 : 2;
    }
    for (Index r = 0; r < m && !negligible; ++r) {
      const signed char s = row_state(r);
      const Scalar dt = sb_dt_(r), t = sb_t_(r);
      if (kink(s) || dt == 0) continue;
      Scalar a = alpha;
      signed char side = 0;
      if (dt > 0 && (s == kFree || s == kViolLow)) {
        const Scalar edge = s == kFree ? sb_hi_row_(r) : sb_lo_row_(r);
        if (std::isfinite(static_cast<double>(edge)))
          a = (edge - t) / dt, side = s == kFree ? kAtHigh : kAtLow;
      } else if (dt < 0 && (s == kFree || s == kViolHigh)) {
        const Scalar edge = s == kFree ? sb_lo_row_(r) : sb_hi_row_(r);
        if (std::isfinite(static_cast<double>(edge)))
          a = (edge - t) / dt, side = s == kFree ? kAtLow : kAtHigh;
      }
      if (side == 0) continue;
      a = std::max(a, Scalar(0));
      if (a < alpha) alpha = a, block_var = -1, block_row = r, block_side = side;
    }
    sb_z_ += alpha * sb_p_;
    sb_t_ += alpha * sb_dt_;
    if (block_var >= 0) {
      var_state(block_var) = block_side;
      sb_z_(block_var) = block_side == 1 ? sb_lo_(block_var) : sb_hi_(block_var);
      continue;
    }
    if (block_row >= 0) {
      if (static_cast<Index>(sb_kink_.size()) >= nd) return false;
      soft_set_row(block_row, block_side);
      sb_t_(block_row) = block_side == kAtHigh ? sb_hi_row_(block_row) : sb_lo_row_(block_row);
      sb_kink_.push_back(block_row);
      continue;
    }
    // Full step: z is the model's minimiser; release the most wrong multiplier, if any.
    sb_z_ = sb_zs_;
    Index rel_var = -1, rel_kink = -1;
    most_wrong_multiplier(rel_var, rel_kink);
    if (rel_var >= 0) {
      var_state(rel_var) = 0;
    } else if (rel_kink >= 0) {
      release_kink(rel_kink);
    } else {
      sb_t_ = sb_y0_;
      sb_t_.noalias() += sb_A_ * sb_z_;
      return true;
    }
  }
  return false;
}

template <typename Scalar>
void ConstrainedSolver<Scalar>::reset() {
  warm_.setZero();
  std::fill(working_.begin(), working_.end(), BoundState::Free);
  dense_.reset_warm_start();
  if (path_ == ConstraintPath::SoftBox) {
    std::fill(sb_row_.begin(), sb_row_.end(), 0);
    std::fill(sb_var_.begin(), sb_var_.end(), 0);
    sb_M_ = sb_H_;
    sb_updates_ = 0;
  }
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
  // The dense QP with one slack per output and step (Goldfarb-Idnani, warm).
  auto solve_dense = [&]() {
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
    case ConstraintPath::Dense: return solve_dense();
    case ConstraintPath::SoftBox: {
      const Index Np = d_.Np, ny = d_.ny, m = Np * ny;
      // The box in z and the outputs t = y0 + A z.
      if (d_.planning_set) {
        if (!decision_box(u_prev)) return fallback(StepStatus::Infeasible);
        sb_lo_ = lo_.head(nd_);
        sb_hi_ = hi_.head(nd_);
      } else {
        const Vector<Scalar>& lo = soft_levels_ ? u_lo_ : du_lo_;
        const Vector<Scalar>& hi = soft_levels_ ? u_hi_ : du_hi_;
        for (Index l = 0; l < Nu; ++l) {
          sb_lo_.segment(l * nu, nu) = lo;
          sb_hi_.segment(l * nu, nu) = hi;
        }
      }
      sb_y0_ = y_free.head(m);
      if (soft_levels_) {
        // theta = D z - c, c = [u(k-1); 0; ...]: f_z = -D'H (theta_unc + c), y0 = y_free - Phi c
        theta_unc_.head(nu) += u_prev;
        sb_f_.noalias() = -hessian_levels_map_ * theta_unc_;
        theta_unc_.head(nu) -= u_prev;
        sb_y0_.noalias() -= d_.output_map.leftCols(nu) * u_prev;
      } else {
        sb_f_.noalias() = -d_.hessian * theta_unc_;
      }
      Index its = 0;
      if (!solve_soft_box(its)) {
        // Not expected (a numerical breakdown or the iteration limit): the same problem by
        // the dense QP, which then owns the step; the active-set state starts afresh.
        std::fill(sb_row_.begin(), sb_row_.end(), 0);
        std::fill(sb_var_.begin(), sb_var_.end(), 0);
        sb_M_ = sb_H_;
        sb_updates_ = 0;
        rep = solve_dense();
        rep.iterations += its;
        return rep;
      }
      rep.iterations = its;
      if (soft_levels_) {
        theta.noalias() = levels_from_decision_ * sb_z_;
        theta.head(nu) -= u_prev;
      } else {
        theta = sb_z_;
      }
      Scalar viol = 0;
      for (Index r = 0; r < m; ++r)
        viol = std::max({viol, sb_lo_row_(r) - sb_t_(r), sb_t_(r) - sb_hi_row_(r)});
      rep.max_output_violation = viol;
      rep.status = viol > d_.solver.tolerance ? StepStatus::SoftViolated : StepStatus::Solved;
      return rep;
    }
  }
  return rep;
}

}  // namespace detail
}  // namespace dmpc
