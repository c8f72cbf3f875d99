// NeighbourInputs (neighbour_inputs.hpp).
#pragma once

#include <dmpc/estimation/neighbour_inputs.hpp>

#include <cmath>
#include <string>

namespace dmpc {

template <typename Scalar>
NeighbourInputs<Scalar> NeighbourInputs<Scalar>::make(const CoupledModel<Scalar>& model, Index id,
                                                      const Tuning<Scalar>& tuning, Scheme scheme) {
  if (id < 0 || id >= model.subsystems())
    throw InvalidArgument("id", "is not a subsystem of the model");
  if (scheme == Scheme::Centralized)
    throw InvalidArgument("scheme", "CMPC sends no messages: its inputs are its own");
  detail::require_input_coupled(model, "NeighbourInputs");
  Horizon::make(tuning.horizon.prediction, tuning.horizon.control);  // names "horizon..."
  NeighbourInputs n;
  n.scheme_ = scheme;
  n.control_horizon_ = tuning.horizon.control;
  n.neighbours_ = model.graph().in(id);
  Index offset = 0;
  for (Index j : n.neighbours_) {
    Peer p;
    p.inputs = model.inputs(j);
    p.offset = offset;
    offset += p.inputs;
    // The message: the plan over Nu (DMPC) or d_j (CP-DMPC), as the controllers send it.
    p.message_size = scheme == Scheme::Distributed ? n.control_horizon_ * p.inputs : p.inputs;
    if (scheme == Scheme::PlanningSet) {
      if (static_cast<Index>(tuning.beta.size()) != model.subsystems())
        throw InvalidArgument("beta", "must have one entry per subsystem");
      p.beta = tuning.beta[static_cast<size_t>(j)];
      detail::require_finite_scalar(p.beta, detail::indexed("beta", j));
    }
    p.held.sender = j;
    p.held.payload.setZero(p.message_size);
    n.peers_.push_back(std::move(p));
  }
  n.inputs_.setZero(offset);
  return n;
}

template <typename Scalar>
void NeighbourInputs<Scalar>::reset(const Eigen::Ref<const Vector<Scalar>>& inputs,
                                    std::int64_t k) {
  detail::require_length(inputs.size(), size(), "inputs");
  detail::require_finite(inputs, "inputs");
  if (k < 0) throw InvalidArgument("k", "must be >= 0");
  inputs_ = inputs;
  sample_ = k;
  reset_sample_ = k;
  first_ = true;
  for (auto& p : peers_) p.held.sample = -1;
}

template <typename Scalar>
const Vector<Scalar>& NeighbourInputs<Scalar>::update(const Inbox<Scalar>& inbox) {
  if (inbox.size() != peers_.size())
    throw InvalidArgument("inbox", "must have one slot per neighbour (" +
                                       std::to_string(peers_.size()) + "), has " +
                                       std::to_string(inbox.size()));
  // The messages used: of an earlier sample, newer than the one held (as the controllers).
  auto usable = [&](const Message<Scalar>& m, const Peer& p) {
    return m.sample >= reset_sample_ && m.sample < sample_ && m.sample > p.held.sample;
  };
  for (size_t n = 0; n < peers_.size(); ++n)
    if (usable(inbox[n], peers_[n]))
      detail::check_inbox_message(inbox[n], static_cast<Index>(n), neighbours_[n],
                                  peers_[n].message_size);
  for (size_t n = 0; n < peers_.size(); ++n) {
    Peer& p = peers_[n];
    const auto& m = inbox[n];
    if (usable(m, p)) {
      p.held.sample = m.sample;
      p.held.payload = m.payload;
    }
    if (first_ || p.held.sample < 0) continue;  // nothing heard: no move predicted
    // The move of k-1 from the plan of sample s: its entry l = k-1-s.
    const std::int64_t l = sample_ - 1 - p.held.sample;
    if (l >= control_horizon_) continue;  // beyond the plan: du = 0
    auto u = inputs_.segment(p.offset, p.inputs);
    if (scheme_ == Scheme::Distributed)
      u += p.held.payload.segment(static_cast<Index>(l) * p.inputs, p.inputs);
    else
      u += std::pow(p.beta, static_cast<Scalar>(l)) * p.held.payload;  // eq. (13)
  }
  first_ = false;
  ++sample_;
  return inputs_;
}

}  // namespace dmpc
