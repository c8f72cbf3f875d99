// The default transport: the in-process implementation of the exchange interface
// (<dmpc/control/exchange.hpp>).
#pragma once

#include <dmpc/control/exchange.hpp>

#include <string>
#include <vector>

namespace dmpc {

/// The default in-process exchange: one mailbox per sender, holding its newest message.
/// Preallocated from the message sizes, so publish and collect allocate nothing.
template <typename Scalar>
class InProcessExchange final : public Exchange<Scalar> {
 public:
  /// One mailbox per sender j, sized message_sizes[j] (Controller's message sizes).
  explicit InProcessExchange(const std::vector<Index>& message_sizes) {
    mailbox_.resize(message_sizes.size());
    for (size_t j = 0; j < message_sizes.size(); ++j) {
      mailbox_[j].sender = static_cast<Index>(j);
      mailbox_[j].payload.setZero(message_sizes[j]);
    }
  }

  void publish(const Message<Scalar>& m) override {
    if (m.sender < 0 || m.sender >= static_cast<Index>(mailbox_.size()))
      throw InvalidArgument("message.sender", "is not a known controller");
    auto& box = mailbox_[static_cast<size_t>(m.sender)];
    if (m.payload.size() != box.payload.size())
      throw InvalidArgument("message.payload", "has " + std::to_string(m.payload.size()) +
                                                   " numbers, expected " +
                                                   std::to_string(box.payload.size()));
    box.sample = m.sample;
    box.payload = m.payload;  // same size: no allocation
  }

  void collect(Index receiver, std::int64_t /*sample*/, Inbox<Scalar>& inbox) override {
    for (size_t k = 0; k < inbox.size(); ++k) {
      auto& slot = inbox[k];
      if (slot.sender < 0 || slot.sender >= static_cast<Index>(mailbox_.size()) ||
          slot.sender == receiver)
        throw InvalidArgument(detail::indexed("inbox", static_cast<Index>(k)) + ".sender",
                              "is not a peer of controller " + std::to_string(receiver));
      const auto& box = mailbox_[static_cast<size_t>(slot.sender)];
      if (box.sample < 0) continue;
      slot.sample = box.sample;
      slot.payload = box.payload;  // preallocated to the same size: no allocation
    }
  }

 private:
  std::vector<Message<Scalar>> mailbox_;
};

}  // namespace dmpc
