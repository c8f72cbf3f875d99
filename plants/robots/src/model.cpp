// Robot and target models (eqs. 35-37), radio energy (eq. 39), settings validation and the
// Monte-Carlo perturbation of the multirobot scenario.
#include <dmpc/plants/robots/tracking.hpp>

#include "checks.hpp"

#include <cmath>
#include <limits>
#include <random>
#include <sstream>

namespace dmpc {
namespace plants {
namespace robots {

namespace {

using checks::num;
using checks::require_positive;
void require_nonnegative(double v, const std::string& field) {
  if (!std::isfinite(v) || !(v >= 0))
    throw InvalidArgument(field, "must be >= 0 and finite, is " + num(v));
}
void require_finite2(const Vec2& v, const std::string& field) {
  if (!std::isfinite(v.x()) || !std::isfinite(v.y()))
    throw InvalidArgument(field, "is not finite (" + num(v.x()) + ", " + num(v.y()) + ")");
}

}  // namespace

// ---------------------------------------------------------------------------------------------
// Models

Vec2 robot_step(const Vec2& position, const Vec2& velocity, double Ts) {
  return position + Ts * velocity;  // eq. (35)
}

Eigen::Matrix4d target_transition(double Ts) {
  require_positive(Ts, "Ts");
  Eigen::Matrix4d F = Eigen::Matrix4d::Identity();  // eq. (37)
  F(0, 2) = Ts;
  F(1, 3) = Ts;
  return F;
}

Vec4 target_step(const Vec4& target, double Ts) {
  // F x of eq. (36) written out: position advances by Ts times the (constant) velocity.
  Vec4 next = target;
  next(0) += Ts * target(2);
  next(1) += Ts * target(3);
  return next;
}

// ---------------------------------------------------------------------------------------------
// Radio, eq. (39)

void RadioSettings::validate() const {
  require_nonnegative(alpha1, "radio.alpha1");
  require_nonnegative(alpha2, "radio.alpha2");
  require_nonnegative(path_loss_exponent, "radio.path_loss_exponent");
  require_nonnegative(rx_energy_per_bit, "radio.rx_energy_per_bit");
  if (bits_per_number < 1)
    throw InvalidArgument("radio.bits_per_number",
                          "must be >= 1, is " + std::to_string(bits_per_number));
}

double transmit_energy(const RadioSettings& radio, double distance, double bits) {
  return (radio.alpha1 + radio.alpha2 * std::pow(distance, radio.path_loss_exponent)) * bits;
}

double receive_energy(const RadioSettings& radio, double bits) {
  return radio.rx_energy_per_bit * bits;
}

double broadcast_energy(const RadioSettings& radio, const std::vector<Vec2>& positions,
                        Index sender, double bits) {
  double e = 0;
  const Index N = static_cast<Index>(positions.size());
  for (Index j = 0; j < N; ++j) {
    if (j == sender) continue;
    // Conventions section 7: one transmission and one reception per peer.
    const double d =
        (positions[static_cast<size_t>(j)] - positions[static_cast<size_t>(sender)]).norm();
    e += transmit_energy(radio, d, bits) + receive_energy(radio, bits);
  }
  return e;
}

// ---------------------------------------------------------------------------------------------
// Settings

void Scenario::validate() const {
  require_positive(Ts, "scenario.Ts");
  if (steps < 1)
    throw InvalidArgument("scenario.steps", "must be >= 1, is " + std::to_string(steps));
  if (robot_start.empty()) throw InvalidArgument("scenario.robot_start", "has zero robots");
  for (size_t i = 0; i < robot_start.size(); ++i)
    require_finite2(robot_start[i], detail::indexed("scenario.robot_start", static_cast<Index>(i)));
  require_finite2(target_start, "scenario.target_start");
  require_finite2(target_velocity, "scenario.target_velocity");
  require_positive(v_max, "scenario.v_max");
  require_nonnegative(collision_distance, "scenario.collision_distance");
}

void validate_scheme(Scheme scheme, const std::string& field) {
  if (scheme == Scheme::Distributed || scheme == Scheme::PlanningSet) return;
  throw InvalidArgument(field, std::string("must be dmpc or cpdmpc (the robots have no ") +
                                   to_string(scheme) + ")");
}

void ControllerSettings::validate() const {
  if (Nu < 1) throw InvalidArgument("controller.Nu", "must be >= 1, is " + std::to_string(Nu));
  if (Np < 1) throw InvalidArgument("controller.Np", "must be >= 1, is " + std::to_string(Np));
  if (Np < Nu)
    throw InvalidArgument("controller.Nu", "must not exceed Np (Np = " + std::to_string(Np) +
                                               ", Nu = " + std::to_string(Nu) + ")");
  require_nonnegative(standoff_weight, "controller.standoff_weight");
  require_nonnegative(move_weight, "controller.move_weight");
  require_nonnegative(standoff_radius, "controller.standoff_radius");
  require_positive(safety_distance, "controller.safety_distance");
  require_nonnegative(collision_weight, "controller.collision_weight");
  // beta >= 0 keeps every c_l = sum beta^m >= 1 > 0, so the velocity box maps to a box on d.
  require_nonnegative(beta, "controller.beta");
  fgm.validate("controller.fgm");
}

void Perturbation::validate() const {
  require_nonnegative(target_velocity_std, "perturbation.target_velocity_std");
  require_nonnegative(target_start_std, "perturbation.target_start_std");
  require_nonnegative(robot_start_std, "perturbation.robot_start_std");
}

Scenario perturbed(const Scenario& base, const Perturbation& perturbation, std::uint64_t seed,
                   Index run) {
  base.validate();
  perturbation.validate();
  if (run < 0) throw InvalidArgument("run", "must be >= 0, is " + std::to_string(run));
  // One generator per run, its seed a fixed mix of (seed, run): runs are independent of how
  // many are made and of their order.
  std::mt19937_64 rng(seed * 0x9E3779B97F4A7C15ULL + static_cast<std::uint64_t>(run) + 1);
  auto uniform01 = [&rng]() {  // in (0, 1]: 53 random bits
    return (static_cast<double>(rng() >> 11) + 1.0) * 0x1.0p-53;
  };
  auto normal_pair = [&]() {  // Box-Muller
    const double u1 = uniform01(), u2 = uniform01();
    const double rad = std::sqrt(-2.0 * std::log(u1));
    const double ang = 2.0 * 3.14159265358979323846 * u2;
    return Vec2(rad * std::cos(ang), rad * std::sin(ang));
  };
  Scenario s = base;
  s.target_velocity += perturbation.target_velocity_std * normal_pair();
  s.target_start += perturbation.target_start_std * normal_pair();
  for (auto& p : s.robot_start) p += perturbation.robot_start_std * normal_pair();
  return s;
}

}  // namespace robots
}  // namespace plants
}  // namespace dmpc
