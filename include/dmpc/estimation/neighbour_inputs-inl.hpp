// NeighbourInputs (neighbour_inputs.hpp).
#pragma once

#include <dmpc/estimation/neighbour_inputs.hpp>

#include <cmath>
#include <string>
#include <utility>

namespace dmpc {

template <typename Scalar>
NeighbourInputs<Scalar> NeighbourInputs<Scalar>::make(const CoupledModel<Scalar>& model, Index id,
                                                      const Tuning<Scalar>& tuning, Scheme scheme) {
  if (id < 0 || id >= model.subsystems())
    throw InvalidArgument("id", "is not a subsystem of the model");
  if (scheme == Scheme::Centralized)
    throw InvalidArgument("scheme", "CMPC sends no messages: its inputs are its own");
  Horizon::make(tuning.horizon.prediction, tuning.horizon.control);  // names "horizon..."
  NeighbourInputs n;
  n.scheme_ = scheme;
  n.control_horizon_ = tuning.horizon.control;
  n.prediction_horizon_ = tuning.horizon.prediction;
  n.trajectory_ = tuning.state_message == StateMessage::Trajectory;
  n.neighbours_ = model.graph().in(id);
  // The state part of j's broadcast, as LocalController::make sizes it.
  auto extra_rows_of = [&](Index j) {
    return detail::state_message_rows(model, j, tuning.state_message, n.prediction_horizon_);
  };
  Index offset = 0, state_offset = 0;
  for (Index j : n.neighbours_) {
    Peer p;
    p.inputs = model.inputs(j);
    // The plan over Nu (DMPC) or d_j (CP-DMPC), as the controllers send it, then the state part.
    p.plan_size = scheme == Scheme::Distributed ? n.control_horizon_ * p.inputs : p.inputs;
    p.message_size = p.plan_size + extra_rows_of(j);
    if (scheme == Scheme::PlanningSet) {
      if (static_cast<Index>(tuning.beta.size()) != model.subsystems())
        throw InvalidArgument("beta", "must have one entry per subsystem");
      p.beta = tuning.beta[static_cast<size_t>(j)];
      detail::require_finite_scalar(p.beta, detail::indexed("beta", j));
    }
    if (model.input_block(id, j) != nullptr) {
      p.offset = offset;
      offset += p.inputs;
      n.input_neighbours_.push_back(j);
    }
    if (model.state_block(id, j) != nullptr) {
      p.nx = model.states(j);
      p.state_offset = state_offset;
      state_offset += p.nx;
      n.state_neighbours_.push_back(j);
      p.A = model.subsystem(j).A;
      p.B = model.own_input(j);
      p.dx.setZero(p.nx);
      p.scratch.setZero(p.nx);
      p.older.sender = j;
      p.older.payload.setZero(p.message_size);
    }
    p.held.sender = j;
    p.held.payload.setZero(p.message_size);
    n.peers_.push_back(std::move(p));
  }
  n.inputs_.setZero(offset);
  n.states_.setZero(state_offset);
  return n;
}

template <typename Scalar>
void NeighbourInputs<Scalar>::forget() {
  first_ = true;
  for (auto& p : peers_) {
    p.held.sample = -1;
    p.older.sample = -1;
    p.dx_sample = -1;
    p.dx.setZero();
  }
}

template <typename Scalar>
void NeighbourInputs<Scalar>::reset(const Eigen::Ref<const Vector<Scalar>>& inputs,
                                    std::int64_t k) {
  if (states_.size() > 0)
    throw InvalidArgument("states",
                          "are needed: the states of " + std::to_string(state_neighbours_.size()) +
                              " neighbours act on this subsystem (use reset with states)");
  reset(inputs, Vector<Scalar>(), k);
}

template <typename Scalar>
void NeighbourInputs<Scalar>::reset(const Eigen::Ref<const Vector<Scalar>>& inputs,
                                    const Eigen::Ref<const Vector<Scalar>>& states,
                                    std::int64_t k) {
  detail::require_length(inputs.size(), size(), "inputs");
  detail::require_finite(inputs, "inputs");
  detail::require_length(states.size(), state_size(), "states");
  detail::require_finite(states, "states");
  if (k < 0) throw InvalidArgument("k", "must be >= 0");
  inputs_ = inputs;
  states_ = states;
  sample_ = k;
  reset_sample_ = k;
  forget();
}

template <typename Scalar>
template <typename Out>
void NeighbourInputs<Scalar>::add_move(const Peer& p, std::int64_t l, Out&& out) const {
  if (l < 0 || l >= control_horizon_) return;  // beyond the plan: du = 0
  if (scheme_ == Scheme::Distributed)
    out.noalias() += p.B * p.held.payload.segment(static_cast<Index>(l) * p.inputs, p.inputs);
  else
    out.noalias() += (std::pow(p.beta, static_cast<Scalar>(l)) * p.B) *
                     p.held.payload.head(p.inputs);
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
  const std::int64_t k = sample_;
  // Trajectory: the newest message of a sample <= k-2 gives dx_j(k-1).
  auto keep_older = [&](Peer& p) {
    if (p.held.sample >= 0 && p.held.sample <= k - 2 && p.held.sample > p.older.sample) {
      p.older.sample = p.held.sample;
      p.older.payload = p.held.payload;
    }
  };
  for (size_t n = 0; n < peers_.size(); ++n) {
    Peer& p = peers_[n];
    const auto& m = inbox[n];
    const bool state = p.state_offset >= 0;
    if (state && trajectory_) keep_older(p);
    if (usable(m, p)) {
      p.held.sample = m.sample;
      p.held.payload = m.payload;
      if (state && !trajectory_) {  // its dx_j(s), where the roll-out starts again
        p.dx = m.payload.segment(p.plan_size, p.nx);
        p.dx_sample = m.sample;
      }
    }
    if (state && trajectory_) keep_older(p);
    if (first_) continue;
    if (p.offset >= 0 && p.held.sample >= 0) {
      // The move of k-1 from the plan of sample s: its entry l = k-1-s.
      const std::int64_t l = k - 1 - p.held.sample;
      if (l < control_horizon_) {
        auto u = inputs_.segment(p.offset, p.inputs);
        if (scheme_ == Scheme::Distributed)
          u += p.held.payload.segment(static_cast<Index>(l) * p.inputs, p.inputs);
        else
          u += std::pow(p.beta, static_cast<Scalar>(l)) * p.held.payload.head(p.inputs);  // (13)
      }
    }
    if (!state) continue;
    auto x = states_.segment(p.state_offset, p.nx);
    if (trajectory_) {
      if (p.older.sample < 0) continue;               // nothing heard: dx = 0
      const std::int64_t e = k - 2 - p.older.sample;  // entry 0 is dx_j(s+1|s)
      if (e < prediction_horizon_)
        x += p.older.payload.segment(p.plan_size + static_cast<Index>(e) * p.nx, p.nx);
      continue;
    }
    if (p.held.sample < 0) continue;  // nothing heard: dx = 0
    // StatePlusPlan: dx_j(t+1) = A_jj dx_j(t) + B_jj du_j(t|s) up to t + 1 = k-1.
    while (p.dx_sample < k - 1) {
      p.scratch.noalias() = p.A * p.dx;
      add_move(p, p.dx_sample - p.held.sample, p.scratch);
      p.dx.swap(p.scratch);
      ++p.dx_sample;
    }
    x += p.dx;
  }
  first_ = false;
  ++sample_;
  return inputs_;
}

}  // namespace dmpc
