// The neighbours' applied inputs (and, with state coupling, their states) rebuilt from the
// messages a local controller already receives (issue 14, part 1; issue 11): the known inputs
// of a local estimator without a link to the plant's actuators or to the neighbours' filters.
#pragma once

#include <dmpc/control/message.hpp>
#include <dmpc/control/tuning.hpp>
#include <dmpc/model/subsystem.hpp>

#include <cstdint>
#include <vector>

namespace dmpc {

/// u_j(k-1) of every input neighbour j of subsystem i (a block B_ij: LocalEstimator's
/// neighbours() order), and x_j(k-1) of every state neighbour (a block A_ij: LocalEstimator's
/// state_neighbours() order), from the peers' messages. The first move of a plan is the move
/// the peer applied (E_j starts with I, eq. 14e), so
///   u_j(k-1) = u_j(k-2) + du_j(k-1|s),
/// where s is the sample of the newest message of j that arrived before k: its first move when
/// s = k-1 (exact), else its plan's move l = k-1-s (DMPC: entry l of the plan; CP-DMPC:
/// beta_j^l d_j, eq. 13), and 0 for l >= Nu, as the controllers predict it. A lost message
/// leaves its prediction error in u_j for good (later messages carry moves, not inputs): the
/// rebuilt input is exact without loss and drifts by the errors of the moves it had to predict.
///
/// State coupling (issue 11): a message is [plan ; state part] (LocalController), and
///   x_j(k-1) = x_j(k-2) + dx_j(k-1),
/// x_j being the state the sender's controller was stepped with (in output feedback its
/// estimate x^_j(k-1|k-1), what LocalEstimator's full update takes). The tuning's
/// state_message says what dx_j(k-1) is:
///  * StatePlusPlan: the state part of the message of k-1 is dx_j(k-1) itself (exact); when
///    the newest message held is older (s < k-1), dx_j is rolled out from its dx_j(s) under
///    j's own dynamics and plan, dx_j(t+1) = A_jj dx_j(t) + B_jj du_j(t|s) (du as above);
///  * Trajectory: entry (k-1) - s - 1 of the trajectory dx_j(s+1..s+Np|s) of the newest
///    message of a sample s <= k-2 (zero beyond Np): the sender's prediction, not exact even
///    without loss.
/// Before any message dx_j = 0. A lost message leaves its error in x_j for good, as in u_j.
/// Nothing it holds grows with N: the neighbours' sizes only. Online: allocation-free.
template <typename Scalar>
class NeighbourInputs {
 public:
  NeighbourInputs() = default;
  /// For subsystem `id` of `model` under `scheme` (Distributed or PlanningSet; the tuning's
  /// horizon, its state_message and, for CP-DMPC, its beta of the neighbours). Throws
  /// InvalidArgument naming "id", "scheme", "horizon" or "beta[j]".
  static NeighbourInputs make(const CoupledModel<Scalar>& model, Index id,
                              const Tuning<Scalar>& tuning, Scheme scheme);

  /// The slots of an inbox: the j whose input or state acts on subsystem i (graph().in(i),
  /// sorted, LocalController::neighbours()); slot n of an inbox is neighbours()[n].
  const std::vector<Index>& neighbours() const { return neighbours_; }
  /// The j whose inputs act on subsystem i (a block B_ij), sorted: the order of inputs().
  /// neighbours() without state coupling.
  const std::vector<Index>& input_neighbours() const { return input_neighbours_; }
  /// The j whose states act on subsystem i (a block A_ij), sorted: the order of states().
  /// Empty without state coupling.
  const std::vector<Index>& state_neighbours() const { return state_neighbours_; }
  /// The numbers of slot n's messages (plan and state part), as the controller expects them.
  Index message_size(Index slot) const { return peers_[static_cast<size_t>(slot)].message_size; }
  /// The stacked length of inputs(): the sum of n_u,j over input_neighbours().
  Index size() const { return inputs_.size(); }
  /// The stacked length of states(): the sum of n_x,j over state_neighbours().
  Index state_size() const { return states_.size(); }
  /// The sample of the next update.
  std::int64_t sample() const { return sample_; }

  /// The next update is of sample k, with u_j(k-1) = `inputs` (stacked): forgets every message
  /// held. Throws InvalidArgument naming "inputs" (size, finite), "states" (needed with state
  /// neighbours: the overload below) or "k" (< 0).
  void reset(const Eigen::Ref<const Vector<Scalar>>& inputs, std::int64_t k);
  /// The same with x_j(k-1) = `states` (stacked in state_neighbours() order): the x_prev the
  /// peers' controllers were reset with at k (without a reset their first message carries
  /// dx = 0: give their first state). Throws InvalidArgument naming "inputs", "states" or "k".
  void reset(const Eigen::Ref<const Vector<Scalar>>& inputs,
             const Eigen::Ref<const Vector<Scalar>>& states, std::int64_t k);

  /// Sample k = sample(): takes from `inbox` (slot n from neighbours()[n]) every message of a
  /// sample before k newer than the one held, and returns u_j(k-1) stacked (states() is then
  /// x_j(k-1)). The first update after construction (u = 0, x = 0, k = 0) or reset() returns
  /// the values given there. A wrong slot count, sender, size or a non-finite payload throws
  /// InvalidArgument naming "inbox" or "inbox[n]..." and changes nothing.
  const Vector<Scalar>& update(const Inbox<Scalar>& inbox);
  /// The u_j(k-1) of the last update (stacked, input_neighbours() order).
  const Vector<Scalar>& inputs() const { return inputs_; }
  /// The x_j(k-1) of the last update (stacked, state_neighbours() order; empty without state
  /// coupling): LocalEstimator's neighbour_states.
  const Vector<Scalar>& states() const { return states_; }

 private:
  struct Peer {
    Index inputs = 0, plan_size = 0, message_size = 0;
    Index offset = -1;        // in inputs_; -1: no B_ij
    Index state_offset = -1;  // in states_; -1: no A_ij
    Index nx = 0;
    Scalar beta = 1;       // CP-DMPC's beta_j (eq. 13); unused for DMPC
    Message<Scalar> held;  // newest message received from this peer
    // State neighbours: A_jj, B_jj (StatePlusPlan roll-out), the predicted dx_j(dx_sample),
    // a scratch vector, and (Trajectory) the newest message of a sample <= k-2.
    Matrix<Scalar> A, B;
    Vector<Scalar> dx, scratch;
    std::int64_t dx_sample = -1;
    Message<Scalar> older;
  };
  // Adds to `out` the move du_j(s+l|s) of the held plan (zero for l >= Nu).
  template <typename Out>
  void add_move(const Peer& p, std::int64_t l, Out&& out) const;
  void forget();
  std::vector<Index> neighbours_, input_neighbours_, state_neighbours_;
  std::vector<Peer> peers_;
  Vector<Scalar> inputs_, states_;
  Index control_horizon_ = 1, prediction_horizon_ = 1;
  Scheme scheme_ = Scheme::Distributed;
  bool trajectory_ = false;
  std::int64_t sample_ = 0, reset_sample_ = 0;
  bool first_ = true;  // the next update adds no move
};

#ifndef DMPC_HEADER_ONLY
extern template class NeighbourInputs<double>;
extern template class NeighbourInputs<float>;
#endif

}  // namespace dmpc

#ifdef DMPC_HEADER_ONLY
#include "neighbour_inputs-inl.hpp"
#endif
