// The nonlinear local cost of robot i and its local controller (DMPC and CP-DMPC), see
// tracking.hpp and docs/conventions.md section 7.
#include <dmpc/plants/robots/tracking.hpp>

#include <dmpc/prediction/prediction.hpp>

#include <algorithm>
#include <cmath>
#include <limits>

namespace dmpc {
namespace plants {
namespace robots {

namespace {
// c_l = sum_{m=0..l} beta^m, l = 0..Nu-1, into c (size Nu): the planning set dv(k+l) = beta^l d
// of eq. (13), whose moves are the core's E_i (eq. 14e, planning_set_E), accumulated into the
// velocities v(k+l) = v(k-1) + c_l d.
void accumulate_planning_set(double beta, Index Nu, Eigen::Ref<Eigen::VectorXd> c) {
  const Matrix<double> E = planning_set_E<double>(1, Nu, beta);
  double sum = 0;
  for (Index l = 0; l < Nu; ++l) {
    sum += E(l, 0);
    c[l] = sum;
  }
}
}  // namespace

// ---------------------------------------------------------------------------------------------
// TrackingCost

TrackingCost::TrackingCost(const ControllerSettings& settings, double Ts, Index peers,
                           Scheme scheme)
    : s_(settings), Ts_(Ts), peers_(peers), scheme_(scheme) {
  settings.validate();
  validate_scheme(scheme);
  if (!std::isfinite(Ts) || !(Ts > 0)) throw InvalidArgument("Ts", "must be > 0 and finite");
  if (peers < 0) throw InvalidArgument("peers", "must be >= 0");
  const Index Np = s_.Np, Nu = s_.Nu;
  n_ = scheme == Scheme::Distributed ? 2 * Nu : 2;
  target_.setZero(2, Np);
  peers_pred_.setZero(2, Np * peers_);
  gP_.setZero(2, Np);
  V_.setZero(2 * Nu);
  gV_.setZero(2 * Nu);
  c_.resize(Nu);
  accumulate_planning_set(s_.beta, Nu, c_);
}

void TrackingCost::set_state(const Vec2& position, const Vec2& previous_velocity) {
  P0_ = position;
  v_prev_ = previous_velocity;
}

void TrackingCost::set_target(const Vec4& target_now) {
  // Eqs. (36)-(37) rolled out: P_t(k+l) = P_t(k) + l Ts v_t.
  for (Index l = 0; l < s_.Np; ++l)
    target_.col(l) = target_now.head<2>() +
                     (static_cast<double>(l + 1) * Ts_) * target_now.tail<2>();
}

Eigen::Ref<Eigen::Matrix2Xd> TrackingCost::peer_prediction(Index p) {
  if (p < 0 || p >= peers_) throw InvalidArgument("peer", "index out of range");
  return peers_pred_.middleCols(p * s_.Np, s_.Np);
}

void TrackingCost::velocities(const Eigen::Ref<const Eigen::VectorXd>& z,
                              Eigen::Ref<Eigen::VectorXd> V) const {
  if (scheme_ == Scheme::Distributed) {
    V = z;
    return;
  }
  for (Index l = 0; l < s_.Nu; ++l) V.segment<2>(2 * l) = v_prev_ + c_[l] * z.head<2>();
}

void TrackingCost::bounds(double v_max, Eigen::Ref<Eigen::VectorXd> lower,
                          Eigen::Ref<Eigen::VectorXd> upper) const {
  if (scheme_ == Scheme::Distributed) {
    lower.setConstant(-v_max);
    upper.setConstant(v_max);
    return;
  }
  // -v_max <= v(k-1) + c_l d <= v_max for all l, c_l >= 1 > 0: an interval per component of d
  // for each l, and their intersection is the exact feasible box (it contains d = 0 whenever
  // v(k-1) is feasible).
  for (Index a = 0; a < 2; ++a) {
    double lo = -std::numeric_limits<double>::infinity(),
           hi = std::numeric_limits<double>::infinity();
    for (Index l = 0; l < s_.Nu; ++l) {
      lo = std::max(lo, (-v_max - v_prev_[a]) / c_[l]);
      hi = std::min(hi, (v_max - v_prev_[a]) / c_[l]);
    }
    lower[a] = lo;
    upper[a] = std::max(lo, hi);  // equal only if v(k-1) sits outside the box by rounding
  }
}

double TrackingCost::rollout(const Eigen::Ref<const Eigen::VectorXd>& z, bool with_gradient,
                             Terms* terms) {
  const Index Np = s_.Np, Nu = s_.Nu;
  const double q = s_.standoff_weight, r = s_.move_weight, Rs = s_.standoff_radius;
  const double ds2 = s_.safety_distance * s_.safety_distance, wc = s_.collision_weight;
  velocities(z, V_);
  double standoff = 0, collision = 0, move = 0;
  Vec2 P = P0_;
  for (Index l = 0; l < Np; ++l) {
    // Eq. (35) over the horizon, velocity held beyond Nu: P here is P(k+l+1).
    P += Ts_ * V_.segment<2>(2 * std::min(l, Nu - 1));
    // Stand-off, eq. (38). At P = P_t it is not differentiable; 0 is a subgradient.
    const Vec2 e = P - target_.col(l);
    const double dist = e.norm();
    const double err = dist - Rs;
    standoff += q * err * err;
    Vec2 g = Vec2::Zero();
    if (with_gradient && dist > 0) g = (2 * q * err / dist) * e;
    // Collision: w_c max(0, 1 - |D|^2 / d_s^2)^2 against each peer's predicted position.
    for (Index p = 0; p < peers_; ++p) {
      const Vec2 D = P - peers_pred_.col(p * Np + l);
      const double s2 = D.squaredNorm();
      if (s2 < ds2) {
        const double h = 1 - s2 / ds2;
        collision += wc * h * h;
        if (with_gradient) g += (-4 * wc * h / ds2) * D;
      }
    }
    if (with_gradient) gP_.col(l) = g;
  }
  if (with_gradient) gV_.setZero();
  for (Index l = 0; l < Nu; ++l) {
    const Vec2 dv = V_.segment<2>(2 * l) - (l == 0 ? v_prev_ : Vec2(V_.segment<2>(2 * l - 2)));
    move += r * dv.squaredNorm();
    if (with_gradient) {
      gV_.segment<2>(2 * l) += 2 * r * dv;
      if (l > 0) gV_.segment<2>(2 * l - 2) -= 2 * r * dv;
    }
  }
  if (with_gradient) {
    // dP(k+l+1)/dv(k+m) = Ts I for m <= l: accumulate the position gradients backwards.
    Vec2 S = Vec2::Zero();
    for (Index l = Np - 1; l >= 0; --l) {
      S += gP_.col(l);
      gV_.segment<2>(2 * std::min(l, Nu - 1)) += Ts_ * S;
    }
  }
  if (terms) {
    terms->standoff = standoff;
    terms->collision = collision;
    terms->move = move;
  }
  return standoff + collision + move;
}

double TrackingCost::evaluate(const Eigen::Ref<const Eigen::VectorXd>& z,
                              Eigen::Ref<Eigen::VectorXd> gradient) {
  const double J = rollout(z, true, nullptr);
  if (scheme_ == Scheme::Distributed) {
    gradient = gV_;
  } else {
    // Chain rule through v(k+l) = v(k-1) + c_l d.
    Vec2 g = Vec2::Zero();
    for (Index l = 0; l < s_.Nu; ++l) g += c_[l] * gV_.segment<2>(2 * l);
    gradient = g;
  }
  return J;
}

TrackingCost::Terms TrackingCost::terms(const Eigen::Ref<const Eigen::VectorXd>& z) {
  Terms t;
  rollout(z, false, &t);
  return t;
}

// ---------------------------------------------------------------------------------------------
// LocalController

namespace {
// Validates the scenario before any member is built from it; returns the settings.
const ControllerSettings& validated(const Scenario& scenario, const ControllerSettings& settings) {
  scenario.validate();
  settings.validate();
  return settings;
}

Index payload_size(const ControllerSettings& s, Scheme scheme, bool with_beta) {
  return scheme == Scheme::Distributed ? 2 + 2 * s.Nu : (with_beta ? 5 : 4);
}
}  // namespace

LocalController::LocalController(Index id, const Scenario& scenario,
                                 const ControllerSettings& settings, Scheme scheme)
    : id_(id),
      N_(scenario.robots()),
      scenario_(scenario),
      s_(settings),
      scheme_(scheme),
      cost_(validated(scenario, settings), scenario.Ts, std::max<Index>(scenario.robots() - 1, 0),
            scheme) {
  if (id < 0 || id >= N_)
    throw InvalidArgument("id",
                          "must be in [0, " + std::to_string(N_) + "), is " + std::to_string(id));
  fgm_.setup(cost_.size(), s_.fgm);
  z_.setZero(cost_.size());
  lower_.setZero(cost_.size());
  upper_.setZero(cost_.size());
  V_.setZero(2 * s_.Nu);
  last_peer_pos_.setZero(2, N_);
  prev_peer_pos_.setZero(2, N_);
  last_peer_sample_.assign(static_cast<size_t>(N_), -1);
  prev_peer_valid_.assign(static_cast<size_t>(N_), 0);
  // Until a peer says otherwise, its beta is taken to be this robot's own (known from set-up).
  peer_beta_.assign(static_cast<size_t>(N_), s_.beta);
  peer_c_.resize(s_.Nu, N_);
  peer_c_.colwise() = cost_.planning_coefficients();
  reset();
}

void LocalController::reset() {
  v_prev_.setZero();
  z_.setZero();
  V_.setZero();
  lipschitz_ = 0;
  first_ = true;
  std::fill(last_peer_sample_.begin(), last_peer_sample_.end(), -1);
  std::fill(prev_peer_valid_.begin(), prev_peer_valid_.end(), 0);
  msg_.sender = id_;
  msg_.sample = -1;
  msg_.payload.setZero(payload_size(s_, scheme_, true));
}

void LocalController::predict_peer(Index j, Index slot, std::int64_t k, const Message<double>& m) {
  auto pred = cost_.peer_prediction(slot);
  const Index Np = s_.Np, Nu = s_.Nu;
  if (m.sample < 0) {
    // Nothing heard yet: the peer is assumed to stand at its start position (known at set-up).
    pred.colwise() = scenario_.robot_start[static_cast<size_t>(j)];
    return;
  }
  if (m.sample != k - 1)
    throw InvalidArgument(detail::indexed("inbox", j) + ".sample",
                          "must be " + std::to_string(k - 1) + " (the previous sample), is " +
                              std::to_string(m.sample));
  const Index n = m.payload.size();
  const bool ok = scheme_ == Scheme::Distributed ? n == 2 + 2 * Nu : (n == 4 || n == 5);
  if (!ok)
    throw InvalidArgument(detail::indexed("inbox", j) + ".payload",
                          "has " + std::to_string(n) + " numbers");

  const size_t js = static_cast<size_t>(j);
  const Vec2 pos = m.payload.head<2>();
  if (m.sample > last_peer_sample_[js]) {  // a new message: slide the two-position window
    prev_peer_valid_[js] =
        (last_peer_sample_[js] >= 0 && m.sample == last_peer_sample_[js] + 1) ? 1 : 0;
    prev_peer_pos_.col(j) = last_peer_pos_.col(j);
    last_peer_pos_.col(j) = pos;
    last_peer_sample_[js] = m.sample;
  }
  // The peer's plan starts from v_j(k-2), which is not in the message: for a single integrator
  // it is the difference of its last two broadcast positions over Ts (0 before that: v(-1) = 0).
  const Vec2 base = prev_peer_valid_[js] ? Vec2((pos - prev_peer_pos_.col(j)) / scenario_.Ts)
                                         : Vec2::Zero();
  if (scheme_ == Scheme::PlanningSet && n == 5) {
    // A peer that sends beta only once (send_beta_every_sample = false) keeps the last one.
    const double beta = m.payload[4];
    if (!std::isfinite(beta) || beta < 0)
      throw InvalidArgument(detail::indexed("inbox", j) + ".payload",
                            "carries beta = " + std::to_string(beta) +
                                " (must be >= 0 and finite)");
    if (beta != peer_beta_[js]) {
      accumulate_planning_set(beta, Nu, peer_c_.col(j));
      peer_beta_[js] = beta;
    }
  }
  // v_j(k-1+l) from the plan made at k-1 (held beyond it), then P_j(k+l) = P_j(k+l-1) + Ts
  // v_j(k-1+l).
  Vec2 v = base, P = pos;
  for (Index l = 0; l <= Np; ++l) {
    const Index m_idx = std::min(l, Nu - 1);
    if (scheme_ == Scheme::Distributed) {
      if (l < Nu) v += m.payload.segment<2>(2 + 2 * l);
    } else {
      v = base + peer_c_(m_idx, j) * m.payload.segment<2>(2);
    }
    P += scenario_.Ts * v;
    if (l >= 1) pred.col(l - 1) = P;
  }
}

const SolveInfo& LocalController::step(std::int64_t k, const Vec2& position, const Vec4& target,
                                       const Inbox<double>& inbox) {
  if (static_cast<Index>(inbox.size()) != N_)
    throw InvalidArgument("inbox", "has " + std::to_string(inbox.size()) + " slots, expected " +
                                       std::to_string(N_));
  const Index Nu = s_.Nu;
  cost_.set_state(position, v_prev_);
  cost_.set_target(target);
  for (Index j = 0, slot = 0; j < N_; ++j) {
    if (j == id_) continue;
    predict_peer(j, slot++, k, inbox[static_cast<size_t>(j)]);
  }
  cost_.bounds(scenario_.v_max, lower_, upper_);

  // Warm start: the previous solution shifted by one sample.
  if (first_) {
    if (scheme_ == Scheme::Distributed)
      for (Index l = 0; l < Nu; ++l) z_.segment<2>(2 * l) = v_prev_;  // zero moves
    else
      z_.setZero();
  } else if (scheme_ == Scheme::Distributed) {
    for (Index l = 0; l + 1 < Nu; ++l) z_.segment<2>(2 * l) = z_.segment<2>(2 * l + 2);
  } else {
    // Plan made at k-1 re-expressed from v(k-1): v(k+l|k-1) = v(k-1) + beta c_l d(k-1).
    z_ *= s_.beta;
  }
  info_.fgm = fgm_.solve(cost_, lower_, upper_, z_, lipschitz_);
  if (std::isfinite(info_.fgm.lipschitz) && info_.fgm.lipschitz > 0)
    lipschitz_ = info_.fgm.lipschitz;
  info_.objective = info_.fgm.objective;
  cost_.velocities(z_, V_);
  // The box on d is exact, so this clamp removes rounding only (at most an ulp).
  V_ = V_.cwiseMax(-scenario_.v_max).cwiseMin(scenario_.v_max);

  msg_.sender = id_;
  msg_.sample = k;
  if (scheme_ == Scheme::PlanningSet && !s_.send_beta_every_sample && !first_ &&
      msg_.payload.size() == 5)
    msg_.payload.conservativeResize(4);  // beta went out with the first message
  msg_.payload.head<2>() = position;
  if (scheme_ == Scheme::Distributed) {
    for (Index l = 0; l < Nu; ++l)
      msg_.payload.segment<2>(2 + 2 * l) = V_.segment<2>(2 * l) -
                                           (l == 0 ? v_prev_ : Vec2(V_.segment<2>(2 * l - 2)));
  } else {
    msg_.payload.segment<2>(2) = z_.head<2>();
    if (msg_.payload.size() == 5) msg_.payload[4] = s_.beta;
  }
  v_prev_ = V_.head<2>();
  first_ = false;
  return info_;
}

}  // namespace robots
}  // namespace plants
}  // namespace dmpc
