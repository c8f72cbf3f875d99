// The once-per-sample message a local controller broadcasts (paper Algorithm 1, step 6).
#pragma once

#include <dmpc/core/types.hpp>

#include <cstdint>
#include <string>
#include <vector>

namespace dmpc {

/// What controller `sender` broadcast at sample `sample`:
///  * DMPC: its whole plan [du_i(k|k); ...; du_i(k+Nu-1|k)] (Nu * n_ui numbers);
///  * CP-DMPC: d_i = du_i(k|k) only (n_ui numbers); beta_i is part of the configuration every
///    peer holds from set-up (it is "sent once").
/// sample < 0 means "nothing received yet".
template <typename Scalar>
struct Message {
  /// The id of the broadcasting local controller (its subsystem index).
  Index sender = -1;
  /// The sample k the message was computed at; < 0: nothing received yet.
  std::int64_t sample = -1;
  /// The plan (DMPC) or d_i (CP-DMPC), as above.
  Vector<Scalar> payload;

  /// The size of the payload: the numbers the message carries.
  Index numbers() const { return payload.size(); }
};

/// The messages a controller has received: one slot per peer it listens to (its in-neighbours,
/// in increasing id order), each slot's `sender` set when the inbox is made
/// (LocalController::make_inbox). A slot with sample < 0 holds nothing yet.
template <typename Scalar>
using Inbox = std::vector<Message<Scalar>>;

namespace detail {
/// Checks the message in slot k of an inbox before it is used: sent by `peer`, `size` numbers,
/// all finite. Throws InvalidArgument naming "inbox[k].sender" or "inbox[k].payload".
template <typename Scalar>
void check_inbox_message(const Message<Scalar>& m, Index k, Index peer, Index size) {
  const std::string f = indexed("inbox", k);
  if (m.sender != peer)
    throw InvalidArgument(f + ".sender",
                          "is " + std::to_string(m.sender) + ", expected " + std::to_string(peer));
  if (m.payload.size() != size)
    throw InvalidArgument(f + ".payload", "has " + std::to_string(m.payload.size()) +
                                              " numbers, expected " + std::to_string(size));
  if (!m.payload.allFinite()) throw InvalidArgument(f + ".payload", "is not finite");
}
}  // namespace detail

}  // namespace dmpc
