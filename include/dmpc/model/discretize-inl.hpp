// Model layer: zero-order-hold discretisation (definitions of discretize.hpp).
#pragma once

#include <dmpc/model/discretize.hpp>

#include <unsupported/Eigen/MatrixFunctions>

#include <algorithm>
#include <cmath>
#include <string>
#include <utility>
#include <vector>

namespace dmpc {

template <typename Scalar>
DiscreteSystem<Scalar> discretize_zoh(const Matrix<Scalar>& Ac, const Matrix<Scalar>& Bc,
                                      detail::NonDeduced<Scalar> Ts) {
  if (Ac.rows() < 1 || Ac.rows() != Ac.cols())
    throw InvalidArgument("Ac", "must be square and non-empty, has size " +
                                    detail::dims(Ac.rows(), Ac.cols()));
  detail::require_finite(Ac, "Ac");
  if (Bc.rows() != Ac.rows())
    throw InvalidArgument("Bc", "must have " + std::to_string(Ac.rows()) + " rows, has " +
                                    std::to_string(Bc.rows()));
  detail::require_finite(Bc, "Bc");
  if (!(std::isfinite(static_cast<double>(Ts)) && Ts > Scalar(0)))
    throw InvalidArgument("Ts", "must be a finite positive sample time");
  const Index n = Ac.rows(), m = Bc.cols();
  // Van Loan: the exponential of the block matrix carries the exact ZOH input matrix.
  Matrix<Scalar> M = Matrix<Scalar>::Zero(n + m, n + m);
  M.topLeftCorner(n, n) = Ac * Ts;
  M.topRightCorner(n, m) = Bc * Ts;
  const Matrix<Scalar> E = M.exp();
  return {E.topLeftCorner(n, n), E.topRightCorner(n, m)};
}

namespace detail {

/// Subsystem blocks of the ZOH of a state-coupled model on the subsystems `nodes` (sorted):
/// one exponential of their states and of every input acting on them. Returns the discrete
/// rows of each node of `rows` (a subset of nodes) with the blocks that `keep(i, j)` allows.
template <typename Scalar, typename Keep>
void zoh_on_nodes(const CoupledModel<Scalar>& c, const std::vector<Index>& nodes,
                  const std::vector<Index>& rows, Scalar Ts, const Keep& keep,
                  std::vector<Subsystem<Scalar>>& out) {
  // Local state offsets, and the input owners acting on the nodes (sorted, unique).
  std::vector<Index> xoff(nodes.size() + 1, 0), owners;
  for (size_t a = 0; a < nodes.size(); ++a) {
    xoff[a + 1] = xoff[a] + c.states(nodes[a]);
    for (const auto& b : c.subsystem(nodes[a]).couplings) owners.push_back(b.from);
  }
  std::sort(owners.begin(), owners.end());
  owners.erase(std::unique(owners.begin(), owners.end()), owners.end());
  std::vector<Index> uoff(owners.size() + 1, 0);
  for (size_t a = 0; a < owners.size(); ++a) uoff[a + 1] = uoff[a] + c.inputs(owners[a]);
  auto local = [](const std::vector<Index>& list, Index j) {
    auto it = std::lower_bound(list.begin(), list.end(), j);
    return (it != list.end() && *it == j) ? static_cast<Index>(it - list.begin()) : Index(-1);
  };
  // The measured disturbances of the nodes follow the inputs, as inputs (w held over Ts).
  std::vector<Index> woff(nodes.size() + 1, 0);
  for (size_t a = 0; a < nodes.size(); ++a) woff[a + 1] = woff[a] + c.disturbances(nodes[a]);
  const Index n = xoff.back(), m = uoff.back() + woff.back();
  Matrix<Scalar> Ac = Matrix<Scalar>::Zero(n, n), Bc = Matrix<Scalar>::Zero(n, m);
  for (size_t a = 0; a < nodes.size(); ++a) {
    const auto& s = c.subsystem(nodes[a]);
    const Index r0 = xoff[a], nr = s.A.rows();
    Ac.block(r0, r0, nr, nr) = s.A;
    for (const auto& sc : s.state_couplings) {
      const Index b = local(nodes, sc.from);  // a neighbour outside the nodes is cut off
      if (b >= 0) Ac.block(r0, xoff[static_cast<size_t>(b)], nr, sc.A.cols()) = sc.A;
    }
    for (const auto& bc : s.couplings)
      Bc.block(r0, uoff[static_cast<size_t>(local(owners, bc.from))], nr, bc.B.cols()) = bc.B;
    if (s.F.cols() > 0) Bc.block(r0, uoff.back() + woff[a], nr, s.F.cols()) = s.F;
  }
  const auto d = discretize_zoh<Scalar>(Ac, Bc, Ts);
  for (Index i : rows) {
    const auto a = static_cast<size_t>(local(nodes, i));
    const auto& s = c.subsystem(i);
    const Index r0 = xoff[a], nr = s.A.rows();
    Subsystem<Scalar> sub;
    sub.C = s.C;
    for (size_t b = 0; b < nodes.size(); ++b) {
      const Index j = nodes[b];
      if (j == i) {
        sub.A = d.A.block(r0, xoff[b], nr, nr);
      } else if (keep(i, j)) {
        sub.state_couplings.push_back(
            StateCoupling<Scalar>{j, d.A.block(r0, xoff[b], nr, c.states(j))});
      }
    }
    for (size_t b = 0; b < owners.size(); ++b) {
      const Index j = owners[b];
      if (j == i || keep(i, j))
        sub.couplings.push_back(Coupling<Scalar>{j, d.B.block(r0, uoff[b], nr, c.inputs(j))});
    }
    // Only the own disturbance is kept: w_j reaches x_i through x_j (order Ts^2), and
    // controller i does not know w_j (see discretize.hpp).
    sub.F = d.B.block(r0, uoff.back() + woff[a], nr, s.F.cols());
    out[static_cast<size_t>(i)] = std::move(sub);
  }
}

}  // namespace detail

template <typename Scalar>
CoupledModel<Scalar> discretize_zoh(const CoupledModel<Scalar>& continuous,
                                    detail::NonDeduced<Scalar> Ts, const ZohOptions& options) {
  if (continuous.is_discrete())
    throw InvalidArgument("continuous", "is already discrete-time (sample time " +
                                            std::to_string(*continuous.sample_time()) +
                                            "): discretising it again would be wrong");
  const Index N = continuous.subsystems();
  if (continuous.state_coupled()) {
    if (!(std::isfinite(static_cast<double>(Ts)) && Ts > Scalar(0)))
      throw InvalidArgument("Ts", "must be a finite positive sample time");
    std::vector<Subsystem<Scalar>> subs(static_cast<size_t>(N));
    if (options.pattern == ZohPattern::Exact) {
      if (continuous.total_states() > options.max_exact_states)
        throw InvalidArgument("options.pattern",
                              "Exact needs one dense exponential of " +
                                  std::to_string(continuous.total_states()) +
                                  " states, more than options.max_exact_states (" +
                                  std::to_string(options.max_exact_states) + ")");
      std::vector<Index> all(static_cast<size_t>(N));
      for (Index i = 0; i < N; ++i) all[static_cast<size_t>(i)] = i;
      detail::zoh_on_nodes<Scalar>(
          continuous, all, all, Ts, [](Index, Index) { return true; }, subs);
    } else {
      if (options.hops < 1) throw InvalidArgument("options.hops", "must be >= 1");
      const auto& g = continuous.graph();
      auto keep = [&](Index i, Index j) { return g.has_edge(j, i); };
      StateNeighbourhood<Scalar> near(continuous);
      for (Index i = 0; i < N; ++i) {
        const auto& nodes = near.of(i, options.hops);
        detail::zoh_on_nodes<Scalar>(continuous, nodes, std::vector<Index>{i}, Ts, keep, subs);
      }
    }
    return make_model(std::move(subs), Ts);
  }
  // Subsystem i needs only A_i and its own input blocks: the exponential of the block
  // matrix of [A_i, B_i,j1 .. B_i,jm] is exact for each block, and a zero block stays zero.
  std::vector<Subsystem<Scalar>> subs;
  subs.reserve(static_cast<size_t>(N));
  for (Index i = 0; i < N; ++i) {
    const auto& s = continuous.subsystem(i);
    Index cols = 0;
    for (const auto& c : s.couplings) cols += c.B.cols();
    Matrix<Scalar> Bc(s.A.rows(), cols + s.F.cols());  // [B_i,j1 .. B_i,jm, F_i]
    Index at = 0;
    for (const auto& c : s.couplings) {
      Bc.middleCols(at, c.B.cols()) = c.B;
      at += c.B.cols();
    }
    Bc.rightCols(s.F.cols()) = s.F;
    const auto d = discretize_zoh<Scalar>(s.A, Bc, Ts);
    Subsystem<Scalar> out;
    out.A = d.A;
    out.C = s.C;
    at = 0;
    for (const auto& c : s.couplings) {
      out.couplings.push_back(Coupling<Scalar>{c.from, d.B.middleCols(at, c.B.cols())});
      at += c.B.cols();
    }
    out.F = d.B.rightCols(s.F.cols());  // a measured disturbance is held over Ts, as u is
    subs.push_back(std::move(out));
  }
  return make_model(std::move(subs), Ts);
}

}  // namespace dmpc
