// dmpc::Exchange over a ZmqNode: the plans of Algorithm 1 (step 6) as Plan frames; and the
// neighbourhood links of a deployment derived from the coupling graph.
#include <dmpc/transport/zmq_exchange.hpp>

#include <algorithm>
#include <cmath>
#include <limits>

namespace dmpc {

std::vector<int> neighbourhood_links(const CouplingGraph& graph, int node, int plant) {
  const Index N = graph.nodes();
  if (plant >= 0 && plant < N) throw InvalidArgument("plant", "is one of the controllers");
  std::vector<int> links;
  if (plant >= 0 && node == plant) {
    links.reserve(static_cast<size_t>(N));
    for (Index j = 0; j < N; ++j) links.push_back(static_cast<int>(j));
    return links;
  }
  if (node < 0 || node >= N) throw InvalidArgument("node", "is neither a controller nor the plant");
  const auto& in = graph.in(node);
  const auto& out = graph.out(node);
  links.reserve(in.size() + out.size() + 1);
  // Both lists are sorted: merge them without duplicates.
  size_t a = 0, b = 0;
  while (a < in.size() || b < out.size()) {
    Index next = 0;
    if (b == out.size() || (a < in.size() && in[a] < out[b]))
      next = in[a++];
    else if (a == in.size() || out[b] < in[a])
      next = out[b++];
    else {
      next = in[a];
      ++a;
      ++b;
    }
    links.push_back(static_cast<int>(next));
  }
  if (plant >= 0) links.push_back(plant);  // plant >= N: after every controller, still sorted
  return links;
}

template <typename Scalar>
ZmqExchange<Scalar>::ZmqExchange(std::shared_ptr<ZmqNode> node, std::vector<Index> message_sizes,
                                 std::chrono::milliseconds deadline, std::vector<Index> senders)
    : node_(std::move(node)), sizes_(std::move(message_sizes)), deadline_(deadline) {
  if (!node_) throw InvalidArgument("node", "is null");
  const Index N = static_cast<Index>(sizes_.size());
  const Index me = node_->id();
  if (me >= N) throw InvalidArgument("node.id", "is not a controller (one of message_sizes)");
  if (N > node_->nodes()) throw InvalidArgument("message_sizes", "has more controllers than nodes");
  if (deadline.count() < 0) throw InvalidArgument("deadline", "is negative");
  for (Index j = 0; j < N; ++j)
    if (sizes_[static_cast<size_t>(j)] < 0)
      throw InvalidArgument(detail::indexed("message_sizes", j), "is negative");
  for (size_t k = 0; k < senders.size(); ++k) {
    const Index j = senders[k];
    const std::string field = detail::indexed("senders", static_cast<Index>(k));
    if (j < 0 || j >= N || j == me) throw InvalidArgument(field, "is not another controller");
    if (!node_->linked(static_cast<int>(j)))
      throw InvalidArgument(field, "controller " + std::to_string(j) +
                                       " is not linked to this node (NodeSettings::links)");
    from_.push_back(static_cast<int>(j));
  }
  std::sort(from_.begin(), from_.end());
  if (std::adjacent_find(from_.begin(), from_.end()) != from_.end())
    throw InvalidArgument("senders", "lists a controller twice");
  for (int j : from_)
    node_->expect(wire::Kind::Plan, j, static_cast<std::uint32_t>(sizes_[static_cast<size_t>(j)]));
  buffer_.resize(static_cast<size_t>(sizes_[static_cast<size_t>(me)]));
}

template <typename Scalar>
void ZmqExchange<Scalar>::publish(const Message<Scalar>& m) {
  const Index me = node_->id();
  if (m.sender != me) throw InvalidArgument("message.sender", "is not this node's controller");
  if (m.payload.size() != static_cast<Index>(buffer_.size()))
    throw InvalidArgument("message.payload", "has " + std::to_string(m.payload.size()) +
                                                 " numbers, expected " +
                                                 std::to_string(buffer_.size()));
  if (m.sample < 0) throw InvalidArgument("message.sample", "is negative");
  for (size_t i = 0; i < buffer_.size(); ++i)
    buffer_[i] = static_cast<double>(m.payload(static_cast<Index>(i)));
  node_->send(wire::Kind::Plan, m.sample + offset_, buffer_.data(), buffer_.size());
}

template <typename Scalar>
void ZmqExchange<Scalar>::collect(Index receiver, std::int64_t sample, Inbox<Scalar>& inbox) {
  if (receiver != node_->id()) throw InvalidArgument("receiver", "is not this node's controller");
  // Every slot must belong to a sender (checked before the round: a bad inbox changes nothing).
  for (size_t k = 0; k < inbox.size(); ++k) {
    const Index j = inbox[k].sender;
    if (j < 0 || j > std::numeric_limits<int>::max() ||
        !std::binary_search(from_.begin(), from_.end(), static_cast<int>(j)))
      throw InvalidArgument(detail::indexed("inbox", static_cast<Index>(k)) + ".sender",
                            "is not a sender of this exchange (controller " +
                                std::to_string(receiver) + ")");
  }
  const std::int64_t wanted = sample + offset_ - 1;  // the plans broadcast at k-1
  if (wanted >= 0 && !from_.empty())
    node_->gather(wire::Kind::Plan, wanted, from_, ZmqNode::Clock::now() + deadline_);
  else
    node_->pump(std::chrono::milliseconds(0));  // nothing due yet; still answer hellos
  for (auto& slot : inbox) {
    const auto& mail = node_->latest(wire::Kind::Plan, static_cast<int>(slot.sender));
    const std::int64_t local = mail.sample - offset_;
    if (mail.sample < 0 || local < 0) continue;  // nothing yet, or from before this node joined
    if (slot.sample == local) continue;          // already delivered
    const Index n = static_cast<Index>(mail.payload.size());
    // A finite double beyond float range is no float message (and casting it would be UB).
    bool representable = true;
    for (double v : mail.payload)
      representable = representable &&
                      std::abs(v) <= static_cast<double>(std::numeric_limits<Scalar>::max());
    if (!representable) continue;
    slot.sample = local;
    if (slot.payload.size() != n) slot.payload.resize(n);  // preallocated inboxes: no-op
    for (Index i = 0; i < n; ++i)
      slot.payload(i) = static_cast<Scalar>(mail.payload[static_cast<size_t>(i)]);
  }
}

template class ZmqExchange<double>;
template class ZmqExchange<float>;

}  // namespace dmpc
