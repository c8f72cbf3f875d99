// Projected fast gradient method with backtracking and monotone restart, see fgm.hpp (a
// robot-side adapter until the core's solver takes a non-quadratic cost).
#include <dmpc/plants/robots/fgm.hpp>

#include "checks.hpp"

#include <algorithm>
#include <cmath>
#include <limits>
#include <sstream>
#include <stdexcept>

namespace dmpc {
namespace plants {
namespace robots {

namespace {

using checks::num;
using checks::require_positive;

using ConstRef = Eigen::Ref<const Eigen::VectorXd>;

void validate_bounds(const ConstRef& lower, const ConstRef& upper, Index n) {
  detail::require_size(lower, n, 1, "lower");
  detail::require_size(upper, n, 1, "upper");
  const double inf = std::numeric_limits<double>::infinity();
  for (Index i = 0; i < n; ++i) {
    const double l = lower[i], u = upper[i];
    if (std::isnan(l)) throw InvalidArgument(detail::indexed("lower", i), "is NaN");
    if (std::isnan(u)) throw InvalidArgument(detail::indexed("upper", i), "is NaN");
    if (l == inf) throw InvalidArgument(detail::indexed("lower", i), "is +infinity");
    if (u == -inf) throw InvalidArgument(detail::indexed("upper", i), "is -infinity");
    if (l > u)
      throw InvalidArgument(detail::indexed("lower", i), "exceeds " + detail::indexed("upper", i));
  }
}

// Rounding slack of the exact acceptance tests.
double slack(double f) {
  return 8 * std::numeric_limits<double>::epsilon() * std::max(1.0, std::abs(f));
}

// Near a stationary point the decrease a step can make, |g|^2 / (2L), falls below the rounding
// noise of f itself, and a test on f differences then fails at random and drives L up without
// bound (the solver stalls). Inside this band the tests use the change of f integrated from the
// gradients instead (trapezoid rule), the "approximate Wolfe" device of Hager and Zhang (2005,
// SIAM J. Optim. 16(1)), which has no cancellation.
double band(double f) { return 1e-12 * std::max(1.0, std::abs(f)); }

}  // namespace

const char* to_string(FgmStatus status) noexcept {
  switch (status) {
    case FgmStatus::Converged: return "Converged";
    case FgmStatus::IterationLimit: return "IterationLimit";
    case FgmStatus::NumericalFailure: return "NumericalFailure";
  }
  return "Unknown";
}

void FgmSettings::validate(const std::string& prefix) const {
  if (max_iterations < 1)
    throw InvalidArgument(prefix + ".max_iterations",
                          "must be >= 1, is " + std::to_string(max_iterations));
  require_positive(tolerance, prefix + ".tolerance");
  require_positive(initial_lipschitz, prefix + ".initial_lipschitz");
  if (!std::isfinite(lipschitz_shrink) || !(lipschitz_shrink > 0) || !(lipschitz_shrink <= 1))
    throw InvalidArgument(prefix + ".lipschitz_shrink",
                          "must be in (0, 1], is " + num(lipschitz_shrink));
  if (!std::isfinite(lipschitz_grow) || !(lipschitz_grow > 1))
    throw InvalidArgument(prefix + ".lipschitz_grow",
                          "must be > 1 and finite, is " + num(lipschitz_grow));
  if (max_backtracks < 1)
    throw InvalidArgument(prefix + ".max_backtracks",
                          "must be >= 1, is " + std::to_string(max_backtracks));
}

void ProjectedFgm::setup(Index n, const FgmSettings& settings) {
  settings.validate("fgm");
  if (n < 1) throw InvalidArgument("n", "must be >= 1, is " + std::to_string(n));
  settings_ = settings;
  n_ = n;
  for (Eigen::VectorXd* v : {&z_, &z_prev_, &y_, &w_, &gz_, &gy_, &gw_}) v->setZero(n_);
  enable_trace(trace_);
}

void ProjectedFgm::enable_trace(bool on) {
  trace_ = on;
  trace_f_.clear();
  if (on && n_ > 0) {
    trace_f_.reserve(static_cast<size_t>(settings_.max_iterations + 1));
    trace_z_.setZero(n_, settings_.max_iterations + 1);
  }
}

void ProjectedFgm::record(const Eigen::VectorXd& z, double f) {
  if (!trace_) return;
  trace_z_.col(static_cast<Index>(trace_f_.size())) = z;
  trace_f_.push_back(f);  // capacity reserved in enable_trace: no allocation
}

double ProjectedFgm::stationarity(const Eigen::VectorXd& z, const Eigen::VectorXd& g,
                                  const ConstRef& lower, const ConstRef& upper) const {
  // ||z - P(z - grad f(z))||_inf: |g_i| for a free component, the part of g_i that points out
  // of the box at an active bound, 0 when the bound blocks it (first-order KKT for a box).
  double m = 0;
  for (Index i = 0; i < n_; ++i) {
    const double p = std::min(std::max(z[i] - g[i], lower[i]), upper[i]);
    m = std::max(m, std::abs(z[i] - p));
  }
  return m;
}

FgmResult ProjectedFgm::solve(SmoothObjective& f, const ConstRef& lower, const ConstRef& upper,
                              Eigen::Ref<Eigen::VectorXd> z, double lipschitz) {
  if (n_ == 0) throw std::logic_error("dmpc: ProjectedFgm::solve called before setup()");
  if (f.size() != n_)
    throw InvalidArgument("f", "has size " + std::to_string(f.size()) + ", expected " +
                                   std::to_string(n_));
  validate_bounds(lower, upper, n_);
  detail::require_size(z, n_, 1, "z");
  detail::require_finite(z, "z");

  const double inf = std::numeric_limits<double>::infinity();
  const FgmSettings& s = settings_;
  trace_f_.clear();
  FgmResult r;

  z_ = z.cwiseMax(lower).cwiseMin(upper);
  double fz = f.evaluate(z_, gz_);
  r.evaluations = 1;
  if (!std::isfinite(fz) || !gz_.allFinite()) {
    r.status = FgmStatus::NumericalFailure;
    r.objective = inf;
    r.stationarity = inf;
    z = z_;
    return r;
  }
  record(z_, fz);
  double L = (std::isfinite(lipschitz) && lipschitz > 0) ? lipschitz : s.initial_lipschitz;
  double st = stationarity(z_, gz_, lower, upper);
  r.status = FgmStatus::IterationLimit;
  if (st <= s.tolerance) r.status = FgmStatus::Converged;

  // y_k and its f and gradient; at_z: y_k == z_k (first step, or just restarted).
  y_ = z_;
  gy_ = gz_;
  double fy = fz, t = 1;
  bool at_z = true;
  const double L_floor = 1e-12 * s.initial_lipschitz;
  // Restart the momentum from z_k (y_k = z_k, t = 1).
  auto restart = [&] {
    ++r.restarts;
    t = 1;
    y_ = z_;
    gy_ = gz_;
    fy = fz;
    at_z = true;
  };

  while (r.status == FgmStatus::IterationLimit && r.iterations < s.max_iterations) {
    ++r.iterations;
    L = std::max(L * s.lipschitz_shrink, L_floor);
    // Backtracking: grow L until the quadratic upper model holds at the projected step.
    bool accepted = false;
    double fw = inf;
    for (Index b = 0; b <= s.max_backtracks; ++b) {
      w_ = (y_ - gy_ / L).cwiseMax(lower).cwiseMin(upper);
      fw = f.evaluate(w_, gw_);
      ++r.evaluations;
      if (std::isfinite(fw) && gw_.allFinite()) {
        const double dd = (w_ - y_).squaredNorm();
        bool ok = fw <= fy + gy_.dot(w_ - y_) + 0.5 * L * dd + slack(fy);
        // In the noise band: f(w) - f(y) ~ (g(y) + g(w))'(w - y) / 2, so the model test becomes
        // the curvature test (g(w) - g(y))'(w - y) <= L |w - y|^2.
        if (!ok && std::abs(fw - fy) <= band(fy)) ok = (gw_ - gy_).dot(w_ - y_) <= L * dd;
        if (ok) {
          accepted = true;
          break;
        }
      }
      L *= s.lipschitz_grow;
    }
    if (!accepted) {
      r.status = FgmStatus::NumericalFailure;
      break;
    }
    bool descent = fw <= fz + slack(fz);
    if (!descent && fw <= fz + band(fz)) descent = (gz_ + gw_).dot(w_ - z_) <= 0;
    if (!descent) {
      // Momentum overshot: restart from z_k. From y = z_k the model test implies descent, so
      // this branch cannot repeat unless rounding breaks that implication.
      if (at_z) {
        r.status = FgmStatus::NumericalFailure;
        break;
      }
      restart();
      continue;
    }
    // Accept z_{k+1} = w.
    z_prev_ = z_;
    z_ = w_;
    gz_ = gw_;
    fz = fw;
    record(z_, fz);
    st = stationarity(z_, gz_, lower, upper);
    if (st <= s.tolerance) {
      r.status = FgmStatus::Converged;
      break;
    }
    const double t_next = 0.5 * (1 + std::sqrt(1 + 4 * t * t));
    const double momentum = (t - 1) / t_next;
    t = t_next;
    if (momentum == 0) {
      y_ = z_;
      gy_ = gz_;
      fy = fz;
      at_z = true;
    } else {
      y_ = z_ + momentum * (z_ - z_prev_);
      fy = f.evaluate(y_, gy_);
      ++r.evaluations;
      at_z = false;
      if (!std::isfinite(fy) || !gy_.allFinite()) restart();  // extrapolated point unusable
    }
  }

  z = z_;
  r.objective = fz;
  r.stationarity = st;
  r.lipschitz = L;
  return r;
}

}  // namespace robots
}  // namespace plants
}  // namespace dmpc
