// The neighbours' applied inputs rebuilt from the messages a local controller already receives
// (issue 14, part 1): the known inputs of a local estimator without a link to the plant's
// actuators.
#pragma once

#include <dmpc/control/message.hpp>
#include <dmpc/control/tuning.hpp>
#include <dmpc/model/subsystem.hpp>

#include <cstdint>
#include <vector>

namespace dmpc {

/// u_j(k-1) of every neighbour j of subsystem i (graph().in(i), sorted: LocalEstimator's and
/// LocalController's order), from the peers' messages. The first move of a plan is the move
/// the peer applied (E_j starts with I, eq. 14e), so
///   u_j(k-1) = u_j(k-2) + du_j(k-1|s),
/// where s is the sample of the newest message of j that arrived before k: its first move when
/// s = k-1 (exact), else its plan's move l = k-1-s (DMPC: entry l of the plan; CP-DMPC:
/// beta_j^l d_j, eq. 13), and 0 for l >= Nu, as the controllers predict it. A lost message
/// leaves its prediction error in u_j for good (later messages carry moves, not inputs): the
/// rebuilt input is exact without loss and drifts by the errors of the moves it had to predict.
/// Nothing it holds grows with N: the neighbours' sizes only. Online: allocation-free.
template <typename Scalar>
class NeighbourInputs {
 public:
  NeighbourInputs() = default;
  /// For subsystem `id` of `model` under `scheme` (Distributed or PlanningSet; the tuning's
  /// horizon and, for CP-DMPC, its beta of the neighbours). Throws InvalidArgument naming "id",
  /// "scheme", "horizon" or "beta[j]".
  static NeighbourInputs make(const CoupledModel<Scalar>& model, Index id,
                              const Tuning<Scalar>& tuning, Scheme scheme);

  /// The j whose inputs act on subsystem i, sorted; slot n of an inbox is neighbours()[n].
  const std::vector<Index>& neighbours() const { return neighbours_; }
  /// The stacked length: the sum of n_u,j over neighbours().
  Index size() const { return inputs_.size(); }
  /// The sample of the next update.
  std::int64_t sample() const { return sample_; }

  /// The next update is of sample k, with u_j(k-1) = `inputs` (stacked): forgets every message
  /// held. Throws InvalidArgument naming "inputs" (size, finite) or "k" (< 0).
  void reset(const Eigen::Ref<const Vector<Scalar>>& inputs, std::int64_t k);

  /// Sample k = sample(): takes from `inbox` (slot n from neighbours()[n]) every message of a
  /// sample before k newer than the one held, and returns u_j(k-1) stacked. The first update
  /// after construction (u = 0, k = 0) or reset() returns the inputs given there. A wrong
  /// sender, size or a non-finite payload throws InvalidArgument naming "inbox[n]..." and
  /// changes nothing.
  const Vector<Scalar>& update(const Inbox<Scalar>& inbox);
  /// The u_j(k-1) of the last update (stacked).
  const Vector<Scalar>& inputs() const { return inputs_; }

 private:
  struct Peer {
    Index inputs = 0, offset = 0, message_size = 0;
    Scalar beta = 1;       // CP-DMPC's beta_j (eq. 13); unused for DMPC
    Message<Scalar> held;  // newest message received from this peer
  };
  std::vector<Index> neighbours_;
  std::vector<Peer> peers_;
  Vector<Scalar> inputs_;
  Index control_horizon_ = 1;
  Scheme scheme_ = Scheme::Distributed;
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
