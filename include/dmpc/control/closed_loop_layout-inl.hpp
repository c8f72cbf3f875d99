// Control layer: the layout of the closed loop's extended state z (definitions of
// closed_loop_layout.hpp).
#pragma once

#include <dmpc/control/closed_loop_layout.hpp>

#include <algorithm>
#include <string>
#include <utility>
#include <vector>

namespace dmpc {

DMPC_FUNC const char* to_string(ZBlock block) {
  switch (block) {
    case ZBlock::Move: return "dx";
    case ZBlock::Output: return "y";
    case ZBlock::Message: return "msg";
    case ZBlock::StateError: return "ex";
    case ZBlock::DisturbanceError: return "ed";
    case ZBlock::PreviousStateError: return "ex_prev";
  }
  return "?";
}

DMPC_FUNC ClosedLoopLayout::ClosedLoopLayout(Scheme scheme, Index subsystems, Index estimators)
    : scheme_(scheme), subsystems_(subsystems), estimators_(estimators) {
  if (subsystems < 0) throw InvalidArgument("subsystems", "must be >= 0");
  if (estimators < 0) throw InvalidArgument("estimators", "must be >= 0");
  for (size_t b = 0; b < by_owner_.size(); ++b)
    by_owner_[b].assign(static_cast<size_t>(b < 3 ? subsystems : estimators), IndexRange{-1, 0});
}

DMPC_FUNC int ClosedLoopLayout::part_of(ZBlock block) {
  switch (block) {
    case ZBlock::Move:
    case ZBlock::Output: return 0;
    case ZBlock::Message: return 1;
    case ZBlock::StateError:
    case ZBlock::DisturbanceError: return 2;
    case ZBlock::PreviousStateError: return 3;
  }
  return 3;
}

DMPC_FUNC std::vector<IndexRange>& ClosedLoopLayout::owners(ZBlock block) {
  return by_owner_[static_cast<size_t>(block)];
}

DMPC_FUNC const std::vector<IndexRange>& ClosedLoopLayout::owners(ZBlock block) const {
  return by_owner_[static_cast<size_t>(block)];
}

DMPC_FUNC void ClosedLoopLayout::append(ZBlock block, Index owner, Index size) {
  auto& ranges = owners(block);
  if (owner < 0 || owner >= static_cast<Index>(ranges.size()))
    throw InvalidArgument("owner", "is " + std::to_string(owner) + ", the " + to_string(block) +
                                       " blocks have owners 0.." +
                                       std::to_string(static_cast<Index>(ranges.size()) - 1));
  if (size < 0) throw InvalidArgument("size", "must be >= 0");
  const int p = part_of(block);
  if (p < last_part_)
    throw InvalidArgument("block", std::string(to_string(block)) +
                                       " comes after a later part of z (states, messages, "
                                       "errors, previous errors)");
  auto& r = ranges[static_cast<size_t>(owner)];
  if (r.start >= 0)
    throw InvalidArgument("block", std::string(to_string(block)) + "[" + std::to_string(owner) +
                                       "] is already in the layout");
  for (int q = 0; q <= p; ++q)
    if (part_start_[static_cast<size_t>(q)] < 0) part_start_[static_cast<size_t>(q)] = size_;
  last_part_ = p;
  r = IndexRange{size_, size};
  if (size > 0) segments_.push_back(ZSegment{block, owner, r});
  size_ += size;
}

DMPC_FUNC void ClosedLoopLayout::set_listeners(Index sender, std::vector<Index> listeners) {
  if (sender < 0 || sender >= subsystems_)
    throw InvalidArgument("sender", "is " + std::to_string(sender) + ", not a subsystem in 0.." +
                                        std::to_string(subsystems_ - 1));
  if (listeners_.empty()) listeners_.resize(static_cast<size_t>(subsystems_));
  listeners_[static_cast<size_t>(sender)] = std::move(listeners);
}

DMPC_FUNC const std::vector<Index>& ClosedLoopLayout::listeners(Index j) const {
  if (j < 0 || j >= subsystems_)
    throw InvalidArgument("sender", "is " + std::to_string(j) + ", not a subsystem in 0.." +
                                        std::to_string(subsystems_ - 1));
  static const std::vector<Index> none;
  return listeners_.empty() ? none : listeners_[static_cast<size_t>(j)];
}

DMPC_FUNC IndexRange ClosedLoopLayout::part(int p) const {
  const auto up = static_cast<size_t>(p);
  const Index start = part_start_[up] >= 0 ? part_start_[up] : size_;
  const Index end = up + 1 < part_start_.size() && part_start_[up + 1] >= 0 ? part_start_[up + 1]
                                                                            : size_;
  return IndexRange{start, end - start};
}

DMPC_FUNC IndexRange ClosedLoopLayout::range(ZBlock block, Index owner) const {
  const auto& ranges = owners(block);
  if (owner < 0 || owner >= static_cast<Index>(ranges.size()))
    throw InvalidArgument("owner", "is " + std::to_string(owner) + ", the " + to_string(block) +
                                       " blocks have owners 0.." +
                                       std::to_string(static_cast<Index>(ranges.size()) - 1));
  const IndexRange r = ranges[static_cast<size_t>(owner)];
  return r.start >= 0 ? r : IndexRange{part(part_of(block)).start, 0};
}

DMPC_FUNC ZEntry ClosedLoopLayout::locate(Index k) const {
  if (k < 0 || k >= size_)
    throw InvalidArgument("k", "is " + std::to_string(k) + ", z has " + std::to_string(size_) +
                                   " entries");
  // The last segment starting at or before k (the segments cover z without gaps).
  auto it = std::upper_bound(segments_.begin(), segments_.end(), k,
                             [](Index v, const ZSegment& s) { return v < s.range.start; });
  const ZSegment& s = *(it - 1);
  return ZEntry{s.block, s.owner, k - s.range.start};
}

DMPC_FUNC std::string ClosedLoopLayout::name(Index k) const {
  const ZEntry e = locate(k);
  return std::string(to_string(e.block)) + "[" + std::to_string(e.owner) + "][" +
         std::to_string(e.component) + "]";
}

DMPC_FUNC std::vector<std::string> ClosedLoopLayout::names() const {
  std::vector<std::string> out;
  out.reserve(static_cast<size_t>(size_));
  for (const auto& s : segments_) {
    const std::string head = std::string(to_string(s.block)) + "[" + std::to_string(s.owner) + "][";
    for (Index c = 0; c < s.range.size; ++c) out.push_back(head + std::to_string(c) + "]");
  }
  return out;
}

DMPC_FUNC std::string ClosedLoopLayout::describe() const {
  std::string out = std::string(dmpc::to_string(scheme_)) + ": z has " + std::to_string(size_) +
                    " entries\n";
  for (const auto& s : segments_) {
    out += "[" + std::to_string(s.range.start) + ", " + std::to_string(s.range.end()) + ") " +
           to_string(s.block) + "[" + std::to_string(s.owner) + "]";
    if (s.block == ZBlock::Message) {
      const auto& ls = listeners(s.owner);
      if (!ls.empty()) {
        out += " ->";
        for (Index l : ls) out += " " + std::to_string(l);
      }
    }
    out += "\n";
  }
  return out;
}

}  // namespace dmpc
