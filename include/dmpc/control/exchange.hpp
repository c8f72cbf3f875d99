// The exchange interface: how the once-per-sample messages travel between local controllers.
// Transports implement it from above (InProcessExchange in <dmpc/transport/exchange.hpp>,
// ZmqExchange in the dmpc::zmq component).
#pragma once

#include <dmpc/control/message.hpp>

#include <cstdint>

namespace dmpc {

/// One small interface for every transport. A round of sample k is: each controller `collect`s
/// what its peers published for sample k-1 (or earlier), steps, and `publish`es its message.
template <typename Scalar>
class Exchange {
 public:
  virtual ~Exchange() = default;
  /// Send a message to the peers that listen to its sender (its out-neighbours).
  virtual void publish(const Message<Scalar>& message) = 0;
  /// Fill each slot of `inbox` (preallocated, one per peer the receiver listens to, `sender`
  /// set) with the newest message that sender has published so far; a slot whose sender
  /// published nothing keeps sample = -1. Work is proportional to the slots, never to N.
  virtual void collect(Index receiver, std::int64_t sample, Inbox<Scalar>& inbox) = 0;
};

}  // namespace dmpc
