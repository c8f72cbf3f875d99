// Multirobot target tracking, the paper's section 5.2 (eqs. 35-39, Figures 10-13), with the
// binding readings of docs/conventions.md section 7:
//  * robots are single integrators P_i(k+1) = P_i(k) + Ts v_i(k) (eq. 35), |v_x|, |v_y| <= v_max;
//  * the target is the constant-velocity model x_t(k+1) = F x_t(k) (eqs. 36-37);
//  * robot i minimises the nonlinear local cost
//      sum_{l=1..Np} [ q (|P_i(k+l) - P_t(k+l)| - R_s)^2                       (eq. 38)
//                      + w_c sum_{j != i} h(|P_i(k+l) - P_j(k+l|k-1)|^2) ]   (collision)
//      + r sum_{l=0..Nu-1} |v_i(k+l) - v_i(k+l-1)|^2                          (move penalty)
//    where P_j(k+l|k-1) is what robot j's last message predicts, and
//    h(s) = max(0, 1 - s / d_s^2)^2 is a squared hinge on the squared distance (C^1 everywhere,
//    zero beyond the safety distance d_s);
//  * traditional DMPC decides the velocities V = [v(k); ...; v(k+Nu-1)] (a box), CP-DMPC decides
//    d_i only, with the planning set dv(k+l) = beta^l d_i (eq. 13), i.e.
//    v(k+l) = v(k-1) + c_l d_i, c_l = sum_{m=0..l} beta^m (beta = 1: c_l = l + 1), so the box on
//    the velocities is an exact box on d_i (the intersection over l of the per-step intervals);
//    beyond Nu the velocity is held (moves are zero, conventions section 2);
//  * the two are the core's Scheme::Distributed and Scheme::PlanningSet (there is no CMPC
//    here), and the planning-set coefficients come from the core's E_i (planning_set_E, eq. 14e);
//  * both are solved by the same projected fast gradient method with a safeguarded step
//    (fgm.hpp: a robot-side adapter until the core's solver takes a non-quadratic cost);
//  * every sample each robot broadcasts its position and its plan (DMPC: Nu x 2 moves; CP-DMPC:
//    d_i and beta_i) as a dmpc::Message<double>; the radio energy is eq. (39).
//
// Units: metres, seconds, m/s, joules, bits. Index order of a robot's plan is time-major,
// [v_x(k), v_y(k), v_x(k+1), ...].
#pragma once

#include <dmpc/control/message.hpp>
#include <dmpc/control/tuning.hpp>
#include <dmpc/core/types.hpp>
#include <dmpc/plants/robots/fgm.hpp>

#include <Eigen/Core>

#include <cstdint>
#include <functional>
#include <string>
#include <vector>

namespace dmpc {
namespace plants {
namespace robots {

/// A position P = (P_x, P_y) [m] or a velocity (v_x, v_y) [m/s].
using Vec2 = Eigen::Vector2d;
using Vec4 = Eigen::Vector4d;  ///< target state (P_x, P_y, v_x, v_y), eq. (36)

// ---------------------------------------------------------------------------------------------
// Models, eqs. (35)-(37)

/// Eq. (35): P(k+1) = P(k) + Ts v(k).
Vec2 robot_step(const Vec2& position, const Vec2& velocity, double Ts);
/// Eq. (37): F = [I, Ts I; 0, I] (4x4). Throws InvalidArgument("Ts") unless Ts > 0 and finite.
Eigen::Matrix4d target_transition(double Ts);
/// Eq. (36): x_t(k+1) = F x_t(k).
Vec4 target_step(const Vec4& target, double Ts);

// ---------------------------------------------------------------------------------------------
// Radio energy, eq. (39)

/// Settings of the first-order radio model of eq. (39) and of the message encoding.
struct RadioSettings {
  double alpha1 = 45e-9;              ///< electronics energy [J/bit]
  double alpha2 = 10e-12;             ///< amplifier energy [J/bit/m^n]
  double path_loss_exponent = 2;      ///< n [-]
  double rx_energy_per_bit = 135e-9;  ///< E_rx [J/bit]
  Index bits_per_number = 64;         ///< r = numbers * bits_per_number [bit]
  /// Throws InvalidArgument("radio.<field>") for a negative or non-finite constant, n < 0, or
  /// bits_per_number < 1.
  void validate() const;
};

/// E_tx(i, j) = (alpha1 + alpha2 d^n) r of eq. (39) for one transmission of `bits` over d [m].
double transmit_energy(const RadioSettings& radio, double distance, double bits);
/// E_rx r: one reception of `bits`.
double receive_energy(const RadioSettings& radio, double bits);
/// One broadcast of `bits` from robot `sender` to the other N-1 robots at `positions`: N-1
/// transmissions (each at its own distance) and N-1 receptions. Allocation-free.
double broadcast_energy(const RadioSettings& radio, const std::vector<Vec2>& positions,
                        Index sender, double bits);

// ---------------------------------------------------------------------------------------------
// Scenario (the world) and controller settings

/// The tracking scenario. Defaults: the paper's starts (section 5.2), Ts = 1 s, t = 0..30 s.
struct Scenario {
  double Ts = 1.0;   ///< sampling time [s], > 0
  Index steps = 30;  ///< samples simulated (t = 0, Ts, ..., steps Ts), >= 1
  std::vector<Vec2> robot_start{Vec2(20, 0), Vec2(-20, 0), Vec2(0, -10)};  ///< [m]
  Vec2 target_start{-10, -10};                                             ///< [m]
  /// [m/s]. Not given by the paper; chosen so that the target crosses the area diagonally,
  /// from (-10, -10) to (10, 10) in the 30 s run (conventions section 7).
  Vec2 target_velocity{2.0 / 3.0, 2.0 / 3.0};
  double v_max = 2.0;  ///< |v_x|, |v_y| <= v_max [m/s], > 0
  /// Two robots closer than this have collided [m] (for the assessment only; the controllers
  /// use ControllerSettings::safety_distance). >= 0.
  double collision_distance = 2.0;

  /// N, the number of robots (robot_start's size).
  Index robots() const { return static_cast<Index>(robot_start.size()); }
  /// Throws InvalidArgument("scenario.<field>"): Ts, steps, robot_start (empty: zero robots),
  /// robot_start[i] (not finite), target_start, target_velocity, v_max, collision_distance.
  void validate() const;
};

/// Which local problem, as the core's dmpc::Scheme (dmpc/control/tuning.hpp; to_string gives
/// "dmpc" / "cpdmpc", parse_scheme reads them):
///  - Scheme::Distributed: traditional noniterative DMPC, decides v(k..k+Nu-1), sends Nu x 2
///    moves;
///  - Scheme::PlanningSet: CP-DMPC, decides d_i, v(k+l) = v(k-1) + c_l d_i, sends d_i and beta_i.
/// Scheme::Centralized has no robot counterpart (the paper compares the two distributed ones):
/// throws InvalidArgument(field) for it.
void validate_scheme(Scheme scheme, const std::string& field = "scheme");

/// The local problem of robot i (conventions section 7). Defaults: the paper's Q_i = R_i = I,
/// Np = Nu = 4, beta = 1 (section 5.2.1); the rest is not given by the paper.
struct ControllerSettings {
  Index Np = 4;                     ///< prediction horizon, >= Nu
  Index Nu = 4;                     ///< control horizon, >= 1
  double standoff_weight = 1.0;     ///< q of eq. (38) (Q_i = I) [1/m^2], >= 0
  double move_weight = 1.0;         ///< r, R_i = r I_2 on the velocity moves [s^2/m^2], >= 0
  double standoff_radius = 5.0;     ///< R_s of eq. (38) [m], >= 0
  double safety_distance = 4.0;     ///< d_s: the collision penalty acts below it [m], > 0
  double collision_weight = 100.0;  ///< w_c: the penalty at contact [-], >= 0
  double beta = 1.0;                ///< planning-set ratio of eq. (13), >= 0 (CP-DMPC)
  /// CP-DMPC: send beta_i in every message (true, paper Algorithm 1 step 4 and conventions
  /// section 7) or only in the first one (false; later messages are d_i and the position).
  bool send_beta_every_sample = true;
  /// The local solver's settings.
  FgmSettings fgm;
  /// Throws InvalidArgument("controller.<field>"): Np, Nu ("controller.Nu" when Np < Nu),
  /// standoff_weight, move_weight, standoff_radius, safety_distance, collision_weight, beta,
  /// and "controller.fgm.<field>".
  void validate() const;
};

// ---------------------------------------------------------------------------------------------
// The local cost of robot i

/// Robot i's cost at one sample as a SmoothObjective of its decision z (DMPC: z = V, 2 Nu
/// numbers; CP-DMPC: z = d_i, 2 numbers). Construct once, then per sample set_state() and fill
/// the target and peer predictions; evaluate() is allocation-free.
class TrackingCost : public SmoothObjective {
 public:
  /// `peers` = N - 1 (may be 0). Validates the settings, Ts and the scheme.
  TrackingCost(const ControllerSettings& settings, double Ts, Index peers, Scheme scheme);

  /// P_i(k) and v_i(k-1).
  void set_state(const Vec2& position, const Vec2& previous_velocity);
  /// Target positions P_t(k+l), l = 1..Np, as columns 0..Np-1 (eqs. 36-37 rolled out).
  void set_target(const Vec4& target_now);
  /// Predicted positions of peer p, column l-1 = P_p(k+l), l = 1..Np (writable, 2 x Np).
  Eigen::Ref<Eigen::Matrix2Xd> peer_prediction(Index p);

  /// The decision's size: 2 Nu (DMPC) or 2 (CP-DMPC).
  Index size() const override { return n_; }
  double evaluate(const Eigen::Ref<const Eigen::VectorXd>& z,
                  Eigen::Ref<Eigen::VectorXd> gradient) override;

  /// The plan's velocities V (2 Nu) for decision z.
  void velocities(const Eigen::Ref<const Eigen::VectorXd>& z, Eigen::Ref<Eigen::VectorXd> V) const;
  /// The box on z that is exactly |v_x|, |v_y| <= v_max over the plan (CP-DMPC: per component
  /// of d the intersection over l of [(-v_max - v(k-1)) / c_l, (v_max - v(k-1)) / c_l]).
  void bounds(double v_max, Eigen::Ref<Eigen::VectorXd> lower,
              Eigen::Ref<Eigen::VectorXd> upper) const;

  /// The three parts of the cost at z.
  struct Terms {
    /// @{
    /// The stand-off term of eq. (38), the collision penalty, the move penalty.
    double standoff = 0, collision = 0, move = 0;
    /// @}
  };
  /// The cost at z split into its Terms (their sum is evaluate()'s value).
  Terms terms(const Eigen::Ref<const Eigen::VectorXd>& z);

  /// Distributed or PlanningSet.
  Scheme scheme() const { return scheme_; }
  /// The settings, as validated.
  const ControllerSettings& settings() const { return s_; }
  /// c_l = sum_{m=0..l} beta^m, l = 0..Nu-1: the core's planning_set_E (eq. 14e) accumulated.
  const Eigen::VectorXd& planning_coefficients() const { return c_; }

 private:
  double rollout(const Eigen::Ref<const Eigen::VectorXd>& z, bool with_gradient, Terms* terms);

  ControllerSettings s_;
  double Ts_;
  Index peers_, n_;
  Scheme scheme_;
  Vec2 P0_ = Vec2::Zero(), v_prev_ = Vec2::Zero();
  Eigen::Matrix2Xd target_, peers_pred_, gP_;
  Eigen::VectorXd c_, V_, gV_;
};

// ---------------------------------------------------------------------------------------------
// A robot's local controller (Algorithm 1, nonlinear)

/// What one local solve did.
struct SolveInfo {
  /// What the solver reported.
  FgmResult fgm;
  double objective = 0;  ///< the local cost at the chosen plan
};

/// Robot i's local controller: builds its TrackingCost from its measurement and the peers'
/// messages of k-1, solves it with ProjectedFgm, and broadcasts its position and plan.
class LocalController {
 public:
  /// Robot `id` of scenario.robots(). Validates everything; preallocates every workspace.
  LocalController(Index id, const Scenario& scenario, const ControllerSettings& settings,
                  Scheme scheme);

  /// Back to sample 0: v_i(-1) = 0; before the first message each peer is assumed to stand at its
  /// start position (known from set-up, like beta).
  void reset();

  /// One sample k: `position` = P_i(k), `target` = x_t(k) (measured), `inbox[j]` = what robot j
  /// broadcast at k-1 (sample < 0: nothing yet). Rebuilds each peer's predicted positions from
  /// its position and plan (the peer's base velocity v_j(k-2) is the difference of its last two
  /// broadcast positions over Ts, or 0 before that), warm-starts from the shifted previous
  /// solution, solves, and prepares the message. Throws InvalidArgument for a wrong inbox size
  /// ("inbox"), a message from another sample than k-1 ("inbox[j].sample"), a payload of the
  /// wrong size or with a beta that is negative or not finite ("inbox[j].payload").
  /// Allocation-free, except that with send_beta_every_sample = false the message shrinks
  /// once, at k = 1, and that a peer announcing a beta other than its last one (initially this
  /// robot's own) has its planning-set coefficients rebuilt (planning_set_E allocates).
  const SolveInfo& step(std::int64_t k, const Vec2& position, const Vec4& target,
                        const Inbox<double>& inbox);

  /// v_i(k) to apply (the first velocity of the plan).
  Vec2 velocity() const { return V_.head<2>(); }
  /// The plan's velocities v_i(k..k+Nu-1), time-major.
  const Eigen::VectorXd& plan() const { return V_; }
  /// The decision z of the last solve (DMPC: V; CP-DMPC: d_i).
  const Eigen::VectorXd& decision() const { return z_; }
  /// The message broadcast at the last step: payload = [P_x, P_y, dv_x(k), dv_y(k), ...,
  /// dv_y(k+Nu-1)] (DMPC, 2 + 2 Nu numbers) or [P_x, P_y, d_x, d_y, beta] (CP-DMPC, 5 numbers;
  /// 4 without beta).
  const Message<double>& message() const { return msg_; }
  /// The local cost of the last step (its state, target and peer predictions).
  TrackingCost& cost() { return cost_; }
  /// i, the robot this controller drives.
  Index id() const { return id_; }
  /// Distributed or PlanningSet.
  Scheme scheme() const { return scheme_; }

 private:
  void predict_peer(Index j, Index slot, std::int64_t k, const Message<double>& m);

  Index id_, N_;
  Scenario scenario_;
  ControllerSettings s_;
  Scheme scheme_;
  TrackingCost cost_;
  ProjectedFgm fgm_;
  SolveInfo info_;
  Eigen::VectorXd z_, lower_, upper_, V_;
  Vec2 v_prev_ = Vec2::Zero();
  double lipschitz_ = 0;
  bool first_ = true;
  Message<double> msg_;
  // Per peer j: the positions in its last two messages (samples s and s-1, if both arrived).
  Eigen::Matrix2Xd last_peer_pos_, prev_peer_pos_;
  std::vector<std::int64_t> last_peer_sample_;
  std::vector<char> prev_peer_valid_;
  // Per peer j: the beta it announced last and its planning coefficients c_l (column j).
  std::vector<double> peer_beta_;
  Eigen::MatrixXd peer_c_;
};

// ---------------------------------------------------------------------------------------------
// Closed loop

/// One closed-loop run: N robots, one in-process exchange per sample.
struct RunResult {
  /// The scheme the robots ran.
  Scheme scheme = Scheme::Distributed;
  /// @{
  /// N and the samples simulated.
  Index robots = 0, steps = 0;
  /// @}
  /// Row k = t = k Ts: [P_1x, P_1y, ..., P_Nx, P_Ny] ((steps + 1) x 2N).
  Eigen::MatrixXd positions;
  /// Row k = v_i(k) applied over [k Ts, (k+1) Ts) (steps x 2N).
  Eigen::MatrixXd velocities;
  /// Row k = x_t(k) = (P_x, P_y, v_x, v_y) ((steps + 1) x 4).
  Eigen::MatrixXd target;
  /// Closed-loop performance index: sum_{k=1..steps} sum_i [ q (|P_i(k) - P_t(k)| - R_s)^2
  /// + r |v_i(k-1) - v_i(k-2)|^2 ], v_i(-1) = 0 (the realised eq. (38) plus move penalty).
  double performance_index = 0;
  /// The collision penalty w_c h(.) realised over the same samples, each pair once.
  double collision_cost = 0;
  /// Row k: numbers each robot broadcast at sample k (steps x N).
  Eigen::MatrixXd numbers_sent;
  /// Radio energy of all broadcasts at sample k (eq. 39, distances at sample k) [J].
  Eigen::VectorXd energy_per_sample;
  double energy_total = 0;  ///< [J]
  /// Wall time of LocalController::step per robot per sample (steps x N) [s].
  Eigen::MatrixXd solve_time;
  Eigen::MatrixXd iterations;   ///< FGM iterations (steps x N)
  Eigen::MatrixXd evaluations;  ///< cost evaluations (steps x N)
  /// @{
  /// Local solves that ended Converged, IterationLimit, NumericalFailure.
  Index converged = 0, iteration_limit = 0, numerical_failure = 0;  ///< solve statuses
  /// @}
  double min_pair_distance = 0;  ///< over t = 0..steps Ts [m] (+inf for one robot)
  /// |P_i - P_t| - R_s at the end, per robot [m].
  Eigen::VectorXd final_standoff_error;
};

/// Called by simulate() after every local solve, outside the timed part: sample k, robot i, its
/// controller (whose cost() still holds the problem just solved, for analyses such as
/// restarting the solver elsewhere) and what the solve did.
using SolveObserver =
    std::function<void(Index k, Index robot, LocalController& controller, const SolveInfo& info)>;

/// Simulates `scenario` under `scheme` (Distributed or PlanningSet). Validates everything first.
RunResult simulate(const Scenario& scenario, const ControllerSettings& settings, Scheme scheme,
                   const RadioSettings& radio = RadioSettings(),
                   const SolveObserver& observer = nullptr);

/// How the Monte-Carlo study perturbs the scenario: independent normal perturbations of the
/// target velocity, the target start and every robot start (standard deviations per component).
struct Perturbation {
  double target_velocity_std = 0.2;  ///< [m/s]
  double target_start_std = 1.0;     ///< [m]
  double robot_start_std = 1.0;      ///< [m]
  void validate() const;             ///< "perturbation.<field>": >= 0 and finite
};
/// Run `run` of the study with `seed`: base plus perturbations drawn from std::mt19937_64
/// (seeded with seed and run) through Box-Muller, so the draws are the same on every platform
/// (std::normal_distribution is not specified exactly).
Scenario perturbed(const Scenario& base, const Perturbation& perturbation, std::uint64_t seed,
                   Index run);

}  // namespace robots
}  // namespace plants
}  // namespace dmpc
