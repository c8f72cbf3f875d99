// ControllerNode and PlantNode: the per-sample loops of a deployment on top of ZmqNode, and a
// node's counters as JSON. Everything a round touches is sized in make()/run() before the
// first sample, so the loops add no allocation to what ZmqNode does.
#include <dmpc/transport/zmq_nodes.hpp>

#include <algorithm>
#include <sstream>
#include <thread>

namespace dmpc {

namespace {

using Clock = ZmqNode::Clock;
using ms = std::chrono::milliseconds;
using wire::Kind;

void require_non_negative(ms d, const char* field) {
  if (d.count() < 0) throw InvalidArgument(field, "is negative");
}

}  // namespace

const char* to_string(NodeStatus status) {
  switch (status) {
    case NodeStatus::Done: return "done";
    case NodeStatus::HandshakeFailed: return "handshake_failed";
    case NodeStatus::PlantLost: return "plant_lost";
  }
  return "unknown";
}

// ---------------------------------------------------------------------------------------------
// ControllerNode

void ControllerNodeOptions::validate() const {
  if (plant < -1) throw InvalidArgument("options.plant", "must be a node id or -1");
  if (measurement_size < 1) throw InvalidArgument("options.measurement_size", "must be >= 1");
  if (samples < 1) throw InvalidArgument("options.samples", "must be >= 1");
  require_non_negative(plan_deadline, "options.plan_deadline");
  require_non_negative(measurement_timeout, "options.measurement_timeout");
  require_non_negative(handshake_timeout, "options.handshake_timeout");
  require_non_negative(rejoin_grace, "options.rejoin_grace");
  require_non_negative(drain, "options.drain");
}

template <typename Scalar>
ControllerNode<Scalar> ControllerNode<Scalar>::make(std::shared_ptr<ZmqNode> node,
                                                    LocalController<Scalar> local,
                                                    std::vector<Index> message_sizes,
                                                    ControllerNodeOptions options) {
  options.validate();
  if (!node) throw InvalidArgument("node", "is null");
  if (node->id() != local.id())
    throw InvalidArgument("local", "is controller " + std::to_string(local.id()) +
                                       ", the node is node " + std::to_string(node->id()));
  const int controllers = static_cast<int>(message_sizes.size());
  if (options.plant == -1) options.plant = controllers;
  if (options.plant < controllers || options.plant >= node->nodes())
    throw InvalidArgument("options.plant", "node " + std::to_string(options.plant) +
                                               " is not a node after the controllers");
  if (!node->linked(options.plant))
    throw InvalidArgument("options.plant", "is not linked to this node (NodeSettings::links)");
  if (options.measurement_size > node->settings().max_numbers)
    throw InvalidArgument("options.measurement_size", "exceeds the node's max_numbers");
  return ControllerNode(std::move(node), std::move(local), std::move(message_sizes), options);
}

template <typename Scalar>
ControllerNode<Scalar>::ControllerNode(std::shared_ptr<ZmqNode> node, LocalController<Scalar> local,
                                       std::vector<Index> message_sizes,
                                       ControllerNodeOptions options)
    : node_(node),
      local_(std::move(local)),
      options_(options),
      exchange_(node, std::move(message_sizes), options.plan_deadline, local_.neighbours()),
      inbox_(local_.make_inbox()),
      x_(Vector<Scalar>::Zero(local_.states())),
      u_prev_(Vector<Scalar>::Zero(local_.inputs())),
      peer_u_(local_.neighbours().size()),
      reference_(Matrix<Scalar>::Zero(local_.outputs(), local_.horizon().prediction)),
      move_(static_cast<size_t>(local_.inputs()), 0.0) {
  node_->expect(Kind::Measurement, options_.plant, options_.measurement_size);
  for (size_t n = 0; n < peer_u_.size(); ++n)
    peer_u_[n].setZero(local_.neighbour_inputs(static_cast<Index>(n)));
}

template <typename Scalar>
ControllerNodeResult ControllerNode<Scalar>::run(const ControllerNodeIo<Scalar>& io) {
  if (!io.state) throw InvalidArgument("io.state", "is empty");
  if (!io.reference) throw InvalidArgument("io.reference", "is empty");
  if (options_.rejoin && !io.held_input)
    throw InvalidArgument("io.held_input", "is empty (required with options.rejoin)");
  for (Index j : local_.neighbours())
    if (local_.fallback_moves(j) && !io.peer_input)
      throw InvalidArgument("io.peer_input", "is empty (required: neighbour " + std::to_string(j) +
                                                 "'s fallback moves)");
  if (ran_) throw InvalidArgument("run", "was called before: a controller node runs once");
  ran_ = true;
  const int plant = options_.plant;
  const std::vector<int> plant_only{plant};
  ControllerNodeResult r;

  // A joiner needs the plant; the peers that are running answer its hellos within the grace.
  bool through = false;
  if (options_.rejoin) {
    std::vector<int> peers;
    for (int j : node_->links())
      if (j != plant) peers.push_back(j);
    through = node_->handshake(plant_only, options_.handshake_timeout, peers,
                               options_.rejoin_grace);
  } else {
    through = node_->handshake(options_.handshake_timeout);
  }
  if (!through) {
    r.status = NodeStatus::HandshakeFailed;
    return r;
  }
  node_->meter();
  r.tcp_at_start = node_->stats().tcp;

  std::int64_t k0 = 0;
  if (options_.rejoin) {
    // The newest measurement gives the sample, the state and the input held for this
    // controller: u_i(k0-1) of the velocity form (eq. 3) starts from it.
    k0 = node_->gather_newest(Kind::Measurement, plant,
                              Clock::now() + options_.measurement_timeout);
    if (k0 < 0) {
      r.status = NodeStatus::PlantLost;
      return r;
    }
    const auto& m = node_->latest(Kind::Measurement, plant).payload;
    io.state(k0, m, x_);
    io.held_input(m, u_prev_);
    local_.reset(x_, u_prev_);
    exchange_.set_sample_offset(k0);
  } else {
    local_.reset(x_, u_prev_);  // at rest: x_m,i(-1) = 0, u_i(-1) = 0
  }
  r.started = true;
  r.first_sample = k0;

  for (std::int64_t k = k0; k < options_.samples; ++k) {
    if (io.before_round) io.before_round(k);
    const bool first_of_joiner = options_.rejoin && k == k0;  // already holds measurement k0
    if (!first_of_joiner && node_->gather(Kind::Measurement, k, plant_only,
                                          Clock::now() + options_.measurement_timeout) != 1) {
      r.status = NodeStatus::PlantLost;
      break;
    }
    io.state(k, node_->latest(Kind::Measurement, plant).payload, x_);
    io.reference(k, reference_);
    // A joiner's first round does not wait: waiting would leave it behind the running loop.
    exchange_.set_deadline(first_of_joiner ? ms(0) : options_.plan_deadline);
    exchange_.collect(local_.id(), local_.sample(), inbox_);
    bool dead_peer = false;
    for (size_t n = 0; n < peer_u_.size(); ++n) {  // issue 13, part 4: dead peers' fallbacks
      const Index j = local_.neighbours()[n];
      if (node_->alive(static_cast<int>(j))) {
        local_.declare_alive(j);
        continue;
      }
      dead_peer = true;
      if (local_.fallback_moves(j)) {
        io.peer_input(j, node_->latest(Kind::Measurement, plant).payload, peer_u_[n]);
        local_.declare_dead(j, peer_u_[n]);
      } else {
        local_.declare_dead(j);
      }
    }
    r.steps_with_dead_peer += dead_peer ? 1 : 0;
    const auto& step = local_.step(x_, reference_, inbox_);
    exchange_.publish(step.message);
    for (size_t i = 0; i < move_.size(); ++i)
      move_[i] = static_cast<double>(step.u(static_cast<Index>(i)));
    node_->send(Kind::Move, k, move_.data(), move_.size());
    if (io.on_step) io.on_step(k, step);
    ++r.samples_done;
  }
  // Plans too late for the last round still arrive: count them as stale, as in the rounds.
  node_->pump(options_.drain);
  node_->discard_stale(Kind::Plan, options_.samples - 1);
  node_->meter();
  return r;
}

template class ControllerNode<double>;
template class ControllerNode<float>;

// ---------------------------------------------------------------------------------------------
// PlantNode

void PlantNodeOptions::validate() const {
  if (input_sizes.empty()) throw InvalidArgument("options.input_sizes", "is empty");
  Index total = 0;
  for (size_t j = 0; j < input_sizes.size(); ++j) {
    if (input_sizes[j] < 1)
      throw InvalidArgument(detail::indexed("options.input_sizes", static_cast<Index>(j)),
                            "must be >= 1");
    total += input_sizes[j];
  }
  if (!initial_inputs.empty() && static_cast<Index>(initial_inputs.size()) != total)
    throw InvalidArgument("options.initial_inputs", "has " + std::to_string(initial_inputs.size()) +
                                                        " numbers, the moves " +
                                                        std::to_string(total));
  if (!fallbacks.empty() && fallbacks.size() != input_sizes.size())
    throw InvalidArgument("options.fallbacks", "must be empty or have one entry per controller (" +
                                                   std::to_string(input_sizes.size()) + ")");
  for (size_t j = 0; j < fallbacks.size(); ++j)
    fallbacks[j].validate(input_sizes[j], {}, {},
                          detail::indexed("options.fallbacks", static_cast<Index>(j)));
  if (measurement_size < 1) throw InvalidArgument("options.measurement_size", "must be >= 1");
  if (samples < 1) throw InvalidArgument("options.samples", "must be >= 1");
  require_non_negative(move_deadline, "options.move_deadline");
  require_non_negative(handshake_timeout, "options.handshake_timeout");
  if (period.count() < 0) throw InvalidArgument("options.period", "is negative");
  require_non_negative(drain, "options.drain");
}

PlantNode PlantNode::make(std::shared_ptr<ZmqNode> node, PlantNodeOptions options) {
  options.validate();
  if (!node) throw InvalidArgument("node", "is null");
  const int controllers = static_cast<int>(options.input_sizes.size());
  if (node->id() < controllers)
    throw InvalidArgument("node", "is node " + std::to_string(node->id()) +
                                      ", one of the controllers 0.." +
                                      std::to_string(controllers - 1));
  for (int j = 0; j < controllers; ++j)
    if (!node->linked(j))
      throw InvalidArgument("node", "is not linked to controller " + std::to_string(j) +
                                        " (NodeSettings::links)");
  return PlantNode(std::move(node), std::move(options));
}

PlantNode::PlantNode(std::shared_ptr<ZmqNode> node, PlantNodeOptions options)
    : node_(std::move(node)), options_(std::move(options)) {
  Index offset = 0;
  for (size_t j = 0; j < options_.input_sizes.size(); ++j) {
    controllers_.push_back(static_cast<int>(j));
    offsets_.push_back(offset);
    offset += options_.input_sizes[j];
    node_->expect(Kind::Move, static_cast<int>(j),
                  static_cast<std::uint32_t>(options_.input_sizes[j]));
  }
  if (options_.initial_inputs.empty())
    u_ = Vector<double>::Zero(offset);
  else
    u_ = Eigen::Map<const Vector<double>>(options_.initial_inputs.data(), offset);
  measurement_.assign(options_.measurement_size, 0.0);
  fresh_.assign(controllers_.size(), false);
}

PlantNodeResult PlantNode::run(const PlantNodeIo& io) {
  if (!io.measure) throw InvalidArgument("io.measure", "is empty");
  if (!io.advance) throw InvalidArgument("io.advance", "is empty");
  if (ran_) throw InvalidArgument("run", "was called before: a plant node runs once");
  ran_ = true;
  PlantNodeResult r;
  if (!node_->handshake(options_.handshake_timeout)) {  // its links: every controller
    r.status = NodeStatus::HandshakeFailed;
    return r;
  }
  node_->meter();
  r.tcp_at_start = node_->stats().tcp;

  std::vector<double> round_us;
  round_us.reserve(static_cast<size_t>(options_.samples));
  r.fallback_samples.assign(controllers_.size(), 0);
  const auto start = Clock::now();
  for (std::int64_t k = 0; k < options_.samples; ++k) {
    if (options_.period.count() > 0)
      std::this_thread::sleep_until(
          start + std::chrono::duration_cast<Clock::duration>(options_.period * k));
    io.measure(k, measurement_.data());
    const auto t0 = Clock::now();
    node_->send(Kind::Measurement, k, measurement_.data(), measurement_.size());
    node_->gather(Kind::Move, k, controllers_, Clock::now() + options_.move_deadline);
    round_us.push_back(std::chrono::duration<double, std::micro>(Clock::now() - t0).count());
    for (size_t j = 0; j < controllers_.size(); ++j) {
      const auto& mv = node_->latest(Kind::Move, controllers_[j]);
      fresh_[j] = mv.sample == k;
      if (fresh_[j]) {
        for (size_t i = 0; i < mv.payload.size(); ++i)
          u_(offsets_[j] + static_cast<Index>(i)) = mv.payload[i];
      } else if (!node_->alive(controllers_[j])) {  // dead or gone: its fallback
        if (!options_.fallbacks.empty()) {
          auto uj = u_.segment(offsets_[j], options_.input_sizes[j]);
          options_.fallbacks[j].next_input(uj, uj);
        }
        ++r.fallback_samples[j];
      }  // else a late move: the input is held (ZOH)
    }
    io.advance(k, u_, fresh_);
    ++r.samples_done;
  }
  node_->pump(options_.drain);
  node_->discard_stale(Kind::Move, options_.samples);
  node_->meter();

  std::vector<double> sorted = round_us;
  std::sort(sorted.begin(), sorted.end());
  auto at = [&sorted](double q) {
    return sorted.empty() ? 0.0
                          : sorted[static_cast<size_t>(q * static_cast<double>(sorted.size() - 1))];
  };
  for (double v : round_us) r.round_us.mean += v / static_cast<double>(round_us.size());
  r.round_us.p50 = at(0.5);
  r.round_us.p90 = at(0.9);
  r.round_us.p99 = at(0.99);
  r.round_us.max = at(1.0);
  r.wall_seconds = std::chrono::duration<double>(Clock::now() - start).count();
  return r;
}

// ---------------------------------------------------------------------------------------------

std::string stats_json(const ZmqNode& node, const TcpCounters& since) {
  const NodeStats& s = node.stats();
  std::ostringstream o;
  // Every value is an integer, a bool or a reason/kind name (lower case, no escapes needed).
  auto kind = [](int k) { return wire::to_string(static_cast<Kind>(k)); };
  o << "{\"rejected\":{";
  for (int r = 1; r < wire::kRejectReasons; ++r)
    o << (r > 1 ? "," : "") << '"' << wire::to_string(static_cast<wire::Reject>(r))
      << "\":" << s.rejected[static_cast<size_t>(r)];
  o << "},\"rejected_total\":" << s.rejected_total() << ",\"ignored\":" << s.ignored
    << ",\"before_hello\":" << s.before_hello << ",\"sent\":{";
  for (int k = 1; k < wire::kKindSlots; ++k) {
    const auto i = static_cast<size_t>(k);
    o << (k > 1 ? "," : "") << '"' << kind(k) << "\":{\"frames\":" << s.sent_frames[i]
      << ",\"bytes\":" << s.sent_bytes[i] << ",\"payload_bytes\":" << s.sent_payload_bytes[i]
      << '}';
  }
  o << "},\"dropped\":{";
  for (int k = 1; k < wire::kKindSlots; ++k)
    o << (k > 1 ? "," : "") << '"' << kind(k) << "\":" << s.dropped[static_cast<size_t>(k)];
  o << "},\"drop_log\":[";
  for (size_t d = 0; d < s.drop_log.size(); ++d)
    o << (d ? "," : "") << "[\"" << wire::to_string(s.drop_log[d].first) << "\","
      << s.drop_log[d].second << ']';
  o << "],\"delayed\":" << s.delayed
    << ",\"curve\":{\"enabled\":" << (node.settings().curve.enabled ? "true" : "false")
    << ",\"admitted\":" << s.curve_admitted << ",\"refused\":" << s.curve_refused
    << "},\"handshake_failures\":" << s.handshake_failures << ",\"peers\":[";
  for (size_t i = 0; i < s.peers.size(); ++i) {
    o << (i ? "," : "");
    if (static_cast<int>(i) == node.id()) {
      o << "null";
      continue;
    }
    const PeerStats& p = s.peers[i];
    o << "{\"accepted\":{";
    for (int k = 1; k < wire::kKindSlots; ++k)
      o << (k > 1 ? "," : "") << '"' << kind(k) << "\":" << p.accepted[static_cast<size_t>(k)];
    o << "},\"misses\":" << p.misses << ",\"stale\":" << p.stale << ",\"early\":" << p.early
      << ",\"overflow\":" << p.overflow << ",\"dead\":" << (p.dead ? "true" : "false")
      << ",\"left\":" << (p.left ? "true" : "false") << ",\"left_at\":" << p.left_at
      << ",\"dead_events\":" << p.dead_events << ",\"revivals\":" << p.revivals
      << ",\"restarts\":" << p.restarts << ",\"dead_at\":" << p.dead_at
      << ",\"revived_at\":" << p.revived_at << '}';
  }
  const TcpCounters& t = s.tcp;
  o << "],\"tcp\":{\"bytes_sent\":" << t.bytes_sent - since.bytes_sent
    << ",\"bytes_received\":" << t.bytes_received - since.bytes_received
    << ",\"segments_out\":" << t.segments_out - since.segments_out
    << ",\"segments_in\":" << t.segments_in - since.segments_in
    << ",\"header_bytes_out\":" << t.header_bytes_out - since.header_bytes_out
    << ",\"connections\":" << t.connections << "},\"incarnation\":" << node.incarnation() << '}';
  return o.str();
}

}  // namespace dmpc
