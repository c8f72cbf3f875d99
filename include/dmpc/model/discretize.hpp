// Zero-order-hold discretisation of continuous-time models.
#pragma once

#include <dmpc/model/subsystem.hpp>

#include <algorithm>
#include <vector>

namespace dmpc {

/// A discrete-time system x(k+1) = A x(k) + B u(k), the result of discretize_zoh.
template <typename Scalar>
struct DiscreteSystem {
  /// exp(Ac Ts).
  Matrix<Scalar> A;
  /// int_0^Ts exp(Ac t) dt Bc.
  Matrix<Scalar> B;
};

/// Exact ZOH of dx/dt = Ac x + Bc u over a sample time Ts > 0:
/// exp([[Ac, Bc], [0, 0]] Ts) = [[A, B], [0, I]].
template <typename Scalar>
DiscreteSystem<Scalar> discretize_zoh(const Matrix<Scalar>& Ac, const Matrix<Scalar>& Bc,
                                      detail::NonDeduced<Scalar> Ts);

/// Which blocks the ZOH of a model coupled through its states keeps. The exact ZOH
/// exp(A_c Ts) of a state-coupled plant couples every subsystem with every other one that a
/// path of state couplings reaches (fill-in: a block of order Ts^d / d! for a path of length d).
enum class ZohPattern {
  /// Keep the continuous model's neighbour pattern (default): subsystem i's discrete blocks
  /// A_d,ij, B_d,ij are kept for j = i and j in graph().in(i) only, each one computed from the
  /// exact exponential of i's neighbourhood of `ZohOptions::hops` state-coupling steps (its
  /// error against the exact ZOH is of order Ts^(2 hops + 1)); the blocks of longer paths are
  /// dropped. Work and memory grow with the number of subsystems times a neighbourhood, so
  /// any N; the dropped blocks are the approximation that check_stability against the
  /// Exact model (small plants) covers.
  Neighbours,
  /// The exact ZOH of the whole plant: one dense exponential, every nonzero block kept (the
  /// coupling graph fills in). For plants up to ZohOptions::max_exact_states states.
  Exact,
};

/// Options of discretize_zoh for models coupled through their states (an input-coupled model
/// is discretised exactly per subsystem whatever they say).
struct ZohOptions {
  /// Which blocks are kept (see ZohPattern).
  ZohPattern pattern = ZohPattern::Neighbours;
  /// Neighbours: the state-coupling steps around subsystem i in its local exponential (>= 1).
  Index hops = 2;
  /// Exact: the largest total state count accepted (the dense exponential needs
  /// (n + m)^2 numbers); above it InvalidArgument("options.pattern").
  Index max_exact_states = 4000;
};

/// The state neighbourhoods of a model: the subsystems whose states reach subsystem i in at most
/// `hops` state-coupling steps (i included), the set whose exponential ZohPattern::Neighbours
/// computes i's blocks from. Breadth-first over the state couplings, its buffers reused from
/// call to call, so each call costs O(its neighbourhood), not O(N).
template <typename Scalar>
class StateNeighbourhood {
 public:
  /// For `model` (kept by reference: it must outlive this).
  explicit StateNeighbourhood(const CoupledModel<Scalar>& model)
      : model_(model), seen_(static_cast<size_t>(model.subsystems()), 0) {}
  /// The neighbourhood of i within `hops` steps, sorted (valid until the next call).
  const std::vector<Index>& of(Index i, Index hops) {
    nodes_.assign(1, i);
    frontier_.assign(1, i);
    seen_[static_cast<size_t>(i)] = 1;
    for (Index h = 0; h < hops && !frontier_.empty(); ++h) {
      next_.clear();
      for (Index q : frontier_)
        for (const auto& sc : model_.subsystem(q).state_couplings)
          if (!seen_[static_cast<size_t>(sc.from)]) {
            seen_[static_cast<size_t>(sc.from)] = 1;
            next_.push_back(sc.from);
            nodes_.push_back(sc.from);
          }
      frontier_.swap(next_);
    }
    for (Index q : nodes_) seen_[static_cast<size_t>(q)] = 0;
    std::sort(nodes_.begin(), nodes_.end());
    return nodes_;
  }

 private:
  const CoupledModel<Scalar>& model_;
  std::vector<char> seen_;
  std::vector<Index> nodes_, frontier_, next_;
};

/// ZOH of a continuous-time coupled model with sample time Ts; C is unchanged. A measured
/// disturbance is held over the sample as an input is (F_d = int_0^Ts exp(A_c t) dt F_c); in a
/// state-coupled model only subsystem i's own F_d,ii is kept, since its controller does not
/// know the neighbours' w_j (their effect on x_i, of order Ts^2, is dropped).
/// Input coupling only (the paper's model): subsystem i is discretised from A_i and its own
/// input blocks B_m,ij together, which is exact for every block (a zero block stays zero).
/// Coupled through the states: as `options` says (ZohPattern).
template <typename Scalar>
CoupledModel<Scalar> discretize_zoh(const CoupledModel<Scalar>& continuous,
                                    detail::NonDeduced<Scalar> Ts, const ZohOptions& options = {});

#ifndef DMPC_HEADER_ONLY
extern template DiscreteSystem<double> discretize_zoh(const Matrix<double>&, const Matrix<double>&,
                                                      double);
extern template DiscreteSystem<float> discretize_zoh(const Matrix<float>&, const Matrix<float>&,
                                                     float);
extern template CoupledModel<double> discretize_zoh(const CoupledModel<double>&, double,
                                                    const ZohOptions&);
extern template CoupledModel<float> discretize_zoh(const CoupledModel<float>&, float,
                                                   const ZohOptions&);
#endif

}  // namespace dmpc

#ifdef DMPC_HEADER_ONLY
#include "discretize-inl.hpp"
#endif
