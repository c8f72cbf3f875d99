// The loops of a deployment on top of ZmqNode (docs/distributed.md, "Library pieces"):
//   * ControllerNode<Scalar>  one local controller per node: per sample, the plant's
//                             measurement, the round for the peers' plans (deadline, misses,
//                             dead peers as ZmqNode handles them), the step, its plan and move;
//   * PlantNode               the plant's loop: measurement out, the moves in (the last one held
//                             for a controller whose move is missing), the plant advanced;
//   * stats_json              a node's counters as JSON text, for reports.
// Both loops are generic: the application maps measurements to states and moves to the plant
// through callbacks (ControllerNodeIo, PlantNodeIo).
#pragma once

#include <dmpc/control/fallback.hpp>
#include <dmpc/control/local_controller.hpp>
#include <dmpc/transport/zmq_exchange.hpp>

#include <chrono>
#include <cstdint>
#include <functional>
#include <memory>
#include <string>
#include <vector>

namespace dmpc {

/// How a node's loop ended.
enum class NodeStatus {
  Done,             ///< every sample ran
  HandshakeFailed,  ///< a required peer was not through within the handshake timeout
  PlantLost,        ///< a controller got no measurement within measurement_timeout
};
/// "done", "handshake_failed", "plant_lost".
const char* to_string(NodeStatus status);

// ---------------------------------------------------------------------------------------------
// ControllerNode

/// Controller node settings besides its ZmqNode's (NodeSettings) and its LocalController's.
struct ControllerNodeOptions {
  /// Node id of the plant that sends the measurements and takes the moves; -1: the node after
  /// the controllers (message_sizes.size()).
  int plant = -1;
  std::uint32_t measurement_size = 0;  ///< numbers in each Measurement frame, >= 1
  std::int64_t samples = 0;            ///< the loop runs global samples up to samples-1, >= 1
  std::chrono::milliseconds plan_deadline{200};  ///< a round's wait for the peers' plans
  /// Without a measurement for this long the loop stops (PlantLost): it cannot control blind.
  std::chrono::milliseconds measurement_timeout{5000};
  /// The handshake's limit (HandshakeFailed beyond it).
  std::chrono::milliseconds handshake_timeout{10000};
  /// Join a running loop: handshake with the plant only (the linked controllers for up to
  /// rejoin_grace more), start at the newest measurement's sample k0 with the state and held
  /// input it carries, and do not wait in the first round (the plans of k0-1 went out before
  /// this node was connected).
  bool rejoin = false;
  /// With rejoin: how long the handshake waits for the linked controllers after the plant.
  std::chrono::milliseconds rejoin_grace{1000};
  /// After the last round: keep answering and receiving this long, then count every plan that
  /// came too late as stale (as the rounds do).
  std::chrono::milliseconds drain{250};
  /// Throws InvalidArgument naming "options.<field>".
  void validate() const;
};

/// The application's side of a controller node. Measurements are the plant's frames (its
/// layout, measurement_size numbers); every callback runs in the node's thread.
template <typename Scalar>
struct ControllerNodeIo {
  /// Writes x_m,i(k), this controller's measured state, from the measurement of sample k.
  /// Required.
  std::function<void(std::int64_t k, const std::vector<double>& measurement,
                     Eigen::Ref<Vector<Scalar>> x)>
      state;
  /// Writes the reference of sample k, (n_yi x Np) with column l = r_i(k+l+1). Required.
  std::function<void(std::int64_t k, Eigen::Ref<Matrix<Scalar>> reference)> reference;
  /// Writes u_i(k0-1), the input the plant holds for this controller, from the measurement a
  /// joiner starts with. Required with options.rejoin.
  std::function<void(const std::vector<double>& measurement, Eigen::Ref<Vector<Scalar>> u)>
      held_input;
  /// Writes u_j(k-1), the input the plant applied to neighbour j, from the measurement of
  /// sample k: a survivor takes a dead peer's fallback from it (LocalController::declare_dead).
  /// Required when a neighbour's fallback moves (Tuning::fallbacks: SafeValue, Ramp).
  std::function<void(Index j, const std::vector<double>& measurement, Eigen::Ref<Vector<Scalar>> u)>
      peer_input;
  /// Called at the start of the round of sample k (fault injection, pacing). May be empty.
  std::function<void(std::int64_t k)> before_round;
  /// Called after the step of sample k, once its plan and move are sent. May be empty.
  std::function<void(std::int64_t k, const LocalStep<Scalar>& step)> on_step;
};

/// How ControllerNode::run ended.
struct ControllerNodeResult {
  /// Done, HandshakeFailed or PlantLost.
  NodeStatus status = NodeStatus::Done;
  /// The loop started: the handshake succeeded and, for a joiner, a measurement came. When
  /// false, nothing was sent but hellos and the counters cover the handshake only.
  bool started = false;
  std::int64_t first_sample = 0;  ///< 0, or a joiner's k0
  std::int64_t samples_done = 0;  ///< steps taken
  /// Steps taken with at least one neighbour declared dead (its fallback a known input).
  std::int64_t steps_with_dead_peer = 0;
  TcpCounters tcp_at_start;  ///< the node's TCP counters after the handshake
};

/// One local controller on its node. The node must be linked to the plant and to the
/// controller's neighbours (neighbourhood_links does both). Not thread-safe: one thread.
///
///   auto node = std::make_shared<ZmqNode>(settings);       // binds, connects
///   auto cn = ControllerNode<double>::make(node, std::move(local), message_sizes, options);
///   ControllerNodeResult r = cn.run(io);                    // handshake, the rounds, drain
///   ... read node->stats() ...
///   cn.leave();                                             // bye: peers stop waiting
template <typename Scalar>
class ControllerNode {
 public:
  /// message_sizes[j]: numbers controller j broadcasts (as ZmqExchange). Declares the frame
  /// sizes to the node, so make it before anything runs the node's handshake. Throws
  /// InvalidArgument naming "options.<field>", "node", "local" or "message_sizes...".
  static ControllerNode make(std::shared_ptr<ZmqNode> node, LocalController<Scalar> local,
                             std::vector<Index> message_sizes, ControllerNodeOptions options);

  /// Handshake, then per global sample k: before_round(k); the measurement of k (waits up to
  /// measurement_timeout); state(k); the round for the plans of k-1 (ZmqExchange::collect,
  /// plan_deadline; a missing plan leaves the older one, shifted); a neighbour the node holds
  /// dead (NodeSettings::dead_after missed rounds, or gone) is declared dead to the controller
  /// with its applied input (peer_input), and alive again once the node hears from it (issue 13,
  /// part 4); reference(k); step; publish
  /// the plan; send the move u_i(k) to the plant; on_step. Then drains (options.drain) and
  /// refreshes the TCP counters. Throws InvalidArgument naming "io.<callback>" when a required
  /// callback is empty; exceptions of the callbacks and of the step propagate. Run once.
  ControllerNodeResult run(const ControllerNodeIo<Scalar>& io);

  /// Says bye (after the stats have been read: the bye is counted in them).
  void leave() { node_->send_bye(); }

  /// The controller's node.
  ZmqNode& node() { return *node_; }
  /// The controller's node.
  const ZmqNode& node() const { return *node_; }
  /// The local controller the node runs.
  LocalController<Scalar>& local() { return local_; }
  /// The options, as validated.
  const ControllerNodeOptions& options() const { return options_; }

 private:
  ControllerNode(std::shared_ptr<ZmqNode> node, LocalController<Scalar> local,
                 std::vector<Index> message_sizes, ControllerNodeOptions options);

  std::shared_ptr<ZmqNode> node_;
  LocalController<Scalar> local_;
  ControllerNodeOptions options_;
  ZmqExchange<Scalar> exchange_;
  Inbox<Scalar> inbox_;
  Vector<Scalar> x_, u_prev_;
  std::vector<Vector<Scalar>> peer_u_;  // u_j(k-1) of each neighbour, for its fallback
  Matrix<Scalar> reference_;
  std::vector<double> move_;  // u_i(k) as the wire's doubles
  bool ran_ = false;
};

extern template class ControllerNode<double>;
extern template class ControllerNode<float>;

// ---------------------------------------------------------------------------------------------
// PlantNode

/// Plant node settings besides its ZmqNode's (NodeSettings).
struct PlantNodeOptions {
  /// Numbers in controller j's move, j = 0..N-1 (controller j is node j); each >= 1.
  std::vector<Index> input_sizes;
  /// The held inputs before a controller's first move, stacked in controller order; empty:
  /// zeros.
  std::vector<double> initial_inputs;
  /// What the plant applies to controller j's inputs while the node holds j dead (dead_after
  /// missed rounds) or gone, in its move's units (issue 13, part 4): empty, hold every input;
  /// else one per controller (the Tuning::fallbacks the controllers were built with).
  std::vector<InputFallback<double>> fallbacks;
  std::uint32_t measurement_size = 0;            ///< numbers in each Measurement frame, >= 1
  std::int64_t samples = 0;                      ///< samples 0..samples-1, >= 1
  std::chrono::milliseconds move_deadline{300};  ///< a round's wait for the moves
  /// The handshake's limit (HandshakeFailed beyond it).
  std::chrono::milliseconds handshake_timeout{10000};
  /// Sample k starts at start + k period (wall clock pacing); 0: as fast as the moves come.
  std::chrono::nanoseconds period{0};
  /// After the last round: keep answering this long, then count late moves as stale.
  std::chrono::milliseconds drain{250};
  /// Throws InvalidArgument naming "options.<field>".
  void validate() const;
};

/// The application's side of a plant node (its thread).
struct PlantNodeIo {
  /// Writes the measurement of sample k (measurement_size numbers). Required.
  std::function<void(std::int64_t k, double* measurement)> measure;
  /// Advances the plant over sample k with u, every controller's input stacked in controller
  /// order (a controller whose move of k did not arrive keeps its last one, zero-order hold,
  /// or once it is dead follows its fallback); fresh[j]: controller j's move of k arrived.
  /// Required.
  std::function<void(std::int64_t k, const Vector<double>& u, const std::vector<bool>& fresh)>
      advance;
};

/// Wall time of the plant's rounds, measurement sent until every move is in (or the
/// deadline), in microseconds; p50 etc. are elements of the sorted times (index
/// floor(q (n-1))).
struct RoundTimes {
  /// @{
  /// The mean, the 50th, 90th and 99th percentiles, and the largest round time [us].
  double mean = 0, p50 = 0, p90 = 0, p99 = 0, max = 0;
  /// @}
};

/// How PlantNode::run ended.
struct PlantNodeResult {
  /// Done or HandshakeFailed.
  NodeStatus status = NodeStatus::Done;
  /// Samples the plant advanced over.
  std::int64_t samples_done = 0;
  /// Per controller: the samples its input followed the fallback (it was dead or gone).
  std::vector<std::int64_t> fallback_samples;
  /// The rounds' wall times [us].
  RoundTimes round_us;
  double wall_seconds = 0;   ///< from the first sample to the end of the drain
  TcpCounters tcp_at_start;  ///< the node's TCP counters after the handshake
};

/// The plant's node: linked to every controller 0..N-1, it takes their Move frames.
class PlantNode {
 public:
  /// Declares the move sizes to the node (so before its handshake). Throws InvalidArgument
  /// naming "options.<field>" or "node".
  static PlantNode make(std::shared_ptr<ZmqNode> node, PlantNodeOptions options);

  /// Handshake with every controller, then per sample k: (pacing) measure(k), send it, the
  /// round for the moves of k (move_deadline), advance(k, held inputs, fresh). Then drains and
  /// refreshes the TCP counters. Throws InvalidArgument naming "io.<callback>" for an empty
  /// callback; exceptions of the callbacks propagate. Run once.
  PlantNodeResult run(const PlantNodeIo& io);

  /// Says bye: the controllers waiting for a measurement stop at once.
  void leave() { node_->send_bye(); }

  /// The plant's node.
  ZmqNode& node() { return *node_; }
  /// The plant's node.
  const ZmqNode& node() const { return *node_; }
  /// The options, as validated.
  const PlantNodeOptions& options() const { return options_; }

 private:
  PlantNode(std::shared_ptr<ZmqNode> node, PlantNodeOptions options);

  std::shared_ptr<ZmqNode> node_;
  PlantNodeOptions options_;
  std::vector<int> controllers_;
  std::vector<Index> offsets_;
  std::vector<double> measurement_;
  Vector<double> u_;
  std::vector<bool> fresh_;
  bool ran_ = false;
};

// ---------------------------------------------------------------------------------------------

/// The node's counters (NodeStats) as one JSON object: rejected per reason and in total,
/// ignored, before_hello, sent frames/bytes/payload bytes and dropped per kind, drop_log, delayed,
/// curve (enabled, admitted, refused), handshake_failures, per peer (null for this node) its
/// accepted frames per kind, misses, stale, early, overflow, dead, left, left_at, dead_events,
/// revivals, restarts, dead_at, revived_at; the TCP counters since `since` (connections: the
/// current count) and the incarnation.
std::string stats_json(const ZmqNode& node, const TcpCounters& since);

}  // namespace dmpc
