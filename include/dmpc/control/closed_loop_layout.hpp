// The layout of the extended state z of the unconstrained closed loop (conventions section 4):
// which entries of z are whose dx_m,i, y_i, message, or (the loop with estimators) estimation
// error. Built and held in O(N + couplings): one segment per nonempty block.
#pragma once

#include <dmpc/control/tuning.hpp>
#include <dmpc/core/config.hpp>
#include <dmpc/core/types.hpp>

#include <array>
#include <string>
#include <vector>

namespace dmpc {

/// A contiguous range [start, start + size) of entries of a vector.
struct IndexRange {
  Index start = 0;  ///< the first entry
  Index size = 0;   ///< how many entries
  /// One past the last entry.
  Index end() const { return start + size; }
  /// True when the range holds no entry.
  bool empty() const { return size == 0; }
  /// True when start <= k < end().
  bool contains(Index k) const { return k >= start && k < end(); }
};

/// Same start and size.
inline bool operator==(IndexRange a, IndexRange b) {
  return a.start == b.start && a.size == b.size;
}
/// Different start or size.
inline bool operator!=(IndexRange a, IndexRange b) { return !(a == b); }

/// What a block of the extended state z holds. Its owner is a subsystem (Move, Output), a
/// sender (Message) or an estimator (the three error blocks of closed_loop_with_estimators).
enum class ZBlock {
  Move,               ///< dx_m,i(k) = x_m,i(k) - x_m,i(k-1) of subsystem i ("dx")
  Output,             ///< y_i(k) = C_m,i x_m,i(k) of subsystem i ("y")
  Message,            ///< m_j(k-1): the payload controller j broadcast at k-1 ("msg")
  StateError,         ///< x - x^(k|k) on the states of estimator q ("ex")
  DisturbanceError,   ///< 0 - d^(k|k), the disturbance states of estimator q ("ed")
  PreviousStateError  ///< the StateError of estimator q one sample earlier ("ex_prev")
};

/// "dx", "y", "msg", "ex", "ed" or "ex_prev": the prefix of the names of ClosedLoopLayout.
const char* to_string(ZBlock block);

/// One nonempty block of z: the entries `range` are the `block` of `owner`.
struct ZSegment {
  ZBlock block = ZBlock::Move;  ///< what the entries are
  Index owner = 0;              ///< the subsystem, sender or estimator
  IndexRange range;             ///< where they are in z
};

/// One entry of z: entry `component` of the `block` of `owner`.
struct ZEntry {
  ZBlock block = ZBlock::Move;  ///< what the entry is
  Index owner = 0;              ///< the subsystem, sender or estimator
  Index component = 0;          ///< its index inside that block
};

/// Where each part of the extended state z of a closed loop sits: z(k+1) = M z(k) with
/// M = Controller::closed_loop_matrix() (or closed_loop_with_estimators). z is four parts in
/// this order, each of them possibly empty:
///   states()          the augmented states x(k): every dx_m,i(k) and y_i(k);
///   messages()        m(k-1): each sender's last broadcast, in sender order;
///   errors()          e(k) (loop with estimators): per estimator its StateError, then its
///                     DisturbanceError;
///   previous_errors() e_x(k-1) (loop with estimators): per estimator its PreviousStateError.
/// The order of the states differs between the schemes: DMPC and CP-DMPC hold
/// [dx_m,0 ; y_0 ; dx_m,1 ; y_1 ; ...] (the augmented state of each subsystem, eq. 3), CMPC the
/// merged model's [dx_m,0 ; dx_m,1 ; ... ; y_0 ; y_1 ; ...] (eq. 3 of the stacked plant); the
/// ranges are reported per subsystem either way. A message slot is the sender's, shared by all
/// its listeners (listeners()); a controller nobody listens to has an empty slot. Memory and
/// building time are O(N + couplings + estimators).
class ClosedLoopLayout {
 public:
  /// An empty layout (size 0, no subsystems).
  ClosedLoopLayout() = default;
  /// A layout to be filled by append(), for `subsystems` subsystems (owners of Move, Output
  /// and Message blocks) and `estimators` estimators (owners of the error blocks). Throws
  /// InvalidArgument naming "subsystems" or "estimators" for a negative count.
  ClosedLoopLayout(Scheme scheme, Index subsystems, Index estimators = 0);

  /// Puts the next `size` entries of z into the `block` of `owner` (for the implementers of
  /// Controller::closed_loop_layout()). The blocks must come in the order of the four parts
  /// (states, messages, errors, previous errors) and each (block, owner) at most once; throws
  /// InvalidArgument naming "block" (out of order, or again), "owner" (out of range) or
  /// "size" (negative).
  void append(ZBlock block, Index owner, Index size);
  /// The controllers that use sender j's message (sorted). Throws InvalidArgument("sender").
  void set_listeners(Index sender, std::vector<Index> listeners);

  /// The scheme of the controller whose loop this is.
  Scheme scheme() const { return scheme_; }
  /// N, the subsystems of the plant.
  Index subsystems() const { return subsystems_; }
  /// The estimators of the loop (0 without estimators; 1 for a centralized one).
  Index estimators() const { return estimators_; }
  /// The length of z: closed_loop_matrix().rows().
  Index size() const { return size_; }

  /// Where the `block` of `owner` is in z: an empty range (at the start of its part) if it has
  /// none. Throws InvalidArgument("owner") for an owner out of range.
  IndexRange range(ZBlock block, Index owner) const;
  /// dx_m,i(k) of subsystem i (for CMPC inside the merged dx block).
  IndexRange dx(Index i) const { return range(ZBlock::Move, i); }
  /// y_i(k) of subsystem i (for CMPC inside the merged y block).
  IndexRange y(Index i) const { return range(ZBlock::Output, i); }
  /// m_j(k-1), the message of sender j (empty for CMPC and when nobody listens to j).
  IndexRange message(Index j) const { return range(ZBlock::Message, j); }
  /// The controllers that use sender j's message (empty for CMPC). Throws
  /// InvalidArgument("sender") for a j out of range.
  const std::vector<Index>& listeners(Index j) const;

  /// The augmented states: every dx and y.
  IndexRange states() const { return part(0); }
  /// The messages m(k-1).
  IndexRange messages() const { return part(1); }
  /// The estimators' errors e(k) (empty without estimators).
  IndexRange errors() const { return part(2); }
  /// The estimators' state errors of k-1, e_x(k-1) (empty without estimators).
  IndexRange previous_errors() const { return part(3); }

  /// The nonempty blocks in the order of z; their ranges cover [0, size()) without gaps.
  const std::vector<ZSegment>& segments() const { return segments_; }
  /// Which block entry k of z belongs to (O(log N)). Throws InvalidArgument("k") for k
  /// outside [0, size()).
  ZEntry locate(Index k) const;
  /// The name of entry k: "dx[i][r]", "y[i][r]", "msg[j][r]", "ex[q][r]", "ed[q][r]" or
  /// "ex_prev[q][r]" (owner, then the component). Throws as locate().
  std::string name(Index k) const;
  /// name(k) for every entry of z, in order (unique).
  std::vector<std::string> names() const;
  /// One line per block, "[start, end) name(owner)" and the listeners of a message, after a
  /// first line with the scheme and the size: for a reader of an eigenvector or a matrix.
  std::string describe() const;

 private:
  static int part_of(ZBlock block);
  IndexRange part(int p) const;
  std::vector<IndexRange>& owners(ZBlock block);
  const std::vector<IndexRange>& owners(ZBlock block) const;

  Scheme scheme_ = Scheme::Centralized;
  Index subsystems_ = 0;
  Index estimators_ = 0;
  Index size_ = 0;
  int last_part_ = 0;
  std::array<Index, 4> part_start_{{-1, -1, -1, -1}};
  // Per block kind, per owner: its range (start -1: not appended).
  std::array<std::vector<IndexRange>, 6> by_owner_;
  std::vector<std::vector<Index>> listeners_;  // per sender; empty until set
  std::vector<ZSegment> segments_;
};

}  // namespace dmpc

#ifdef DMPC_HEADER_ONLY
#include "closed_loop_layout-inl.hpp"
#endif
