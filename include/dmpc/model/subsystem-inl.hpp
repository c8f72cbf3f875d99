// Model layer: the coupling graph, the validated coupled model (definitions of subsystem.hpp).
#pragma once

#include <dmpc/model/subsystem.hpp>

#include <algorithm>
#include <cmath>
#include <string>
#include <utility>

namespace dmpc {

// ---------------------------------------------------------------------------- graph
DMPC_FUNC CouplingGraph::CouplingGraph(std::vector<std::vector<Index>> in_lists)
    : in_(std::move(in_lists)) {
  const Index N = static_cast<Index>(in_.size());
  std::vector<Index> out_count(static_cast<size_t>(N), 0);
  for (const auto& list : in_)
    for (Index j : list) ++out_count[static_cast<size_t>(j)];
  out_.resize(static_cast<size_t>(N));
  for (Index j = 0; j < N; ++j)
    out_[static_cast<size_t>(j)].reserve(static_cast<size_t>(out_count[static_cast<size_t>(j)]));
  for (Index i = 0; i < N; ++i)  // increasing i: every out-list comes out sorted
    for (Index j : in_[static_cast<size_t>(i)]) out_[static_cast<size_t>(j)].push_back(i);
  edges_ = 0;
  for (const auto& list : in_) edges_ += static_cast<Index>(list.size());
}

DMPC_FUNC bool CouplingGraph::has_edge(Index j, Index i) const {
  if (i < 0 || i >= nodes()) return false;
  const auto& list = in_[static_cast<size_t>(i)];
  return std::binary_search(list.begin(), list.end(), j);
}

// ---------------------------------------------------------------------------- model
template <typename Scalar>
const Matrix<Scalar>& CoupledModel<Scalar>::own_input(Index i) const {
  const auto ui = static_cast<size_t>(i);
  return subs_[ui].couplings[static_cast<size_t>(own_slot_[ui])].B;
}

template <typename Scalar>
const Matrix<Scalar>* CoupledModel<Scalar>::input_block(Index i, Index j) const {
  const auto& c = subsystem(i).couplings;
  auto it = std::lower_bound(c.begin(), c.end(), j,
                             [](const Coupling<Scalar>& a, Index v) { return a.from < v; });
  return (it != c.end() && it->from == j) ? &it->B : nullptr;
}

template <typename Scalar>
const Matrix<Scalar>* CoupledModel<Scalar>::state_block(Index i, Index j) const {
  const auto& c = subsystem(i).state_couplings;
  auto it = std::lower_bound(c.begin(), c.end(), j,
                             [](const StateCoupling<Scalar>& a, Index v) { return a.from < v; });
  return (it != c.end() && it->from == j) ? &it->A : nullptr;
}

namespace detail {
// Also used by augmented-inl.hpp.
template <typename Scalar>
using Triplets = std::vector<Eigen::Triplet<Scalar, Index>>;

template <typename Scalar, typename Derived>
void add_block(Triplets<Scalar>& t, Index r0, Index c0, const Eigen::MatrixBase<Derived>& M) {
  for (Index c = 0; c < M.cols(); ++c)
    for (Index r = 0; r < M.rows(); ++r)
      if (M(r, c) != Scalar(0)) t.emplace_back(r0 + r, c0 + c, M(r, c));
}

template <typename Scalar>
SparseMatrix<Scalar> from_triplets(Index rows, Index cols, const Triplets<Scalar>& t) {
  SparseMatrix<Scalar> S(rows, cols);
  S.setFromTriplets(t.begin(), t.end());
  return S;
}
}  // namespace detail

template <typename Scalar>
SparseMatrix<Scalar> CoupledModel<Scalar>::sparse_A() const {
  detail::Triplets<Scalar> t;
  for (Index i = 0; i < subsystems(); ++i) {
    detail::add_block(t, state_offset(i), state_offset(i), subsystem(i).A);
    for (const auto& c : subsystem(i).state_couplings)
      detail::add_block(t, state_offset(i), state_offset(c.from), c.A);
  }
  return detail::from_triplets(total_states(), total_states(), t);
}
template <typename Scalar>
SparseMatrix<Scalar> CoupledModel<Scalar>::sparse_B() const {
  detail::Triplets<Scalar> t;
  for (Index i = 0; i < subsystems(); ++i)
    for (const auto& c : subsystem(i).couplings)
      detail::add_block(t, state_offset(i), input_offset(c.from), c.B);
  return detail::from_triplets(total_states(), total_inputs(), t);
}
template <typename Scalar>
SparseMatrix<Scalar> CoupledModel<Scalar>::sparse_C() const {
  detail::Triplets<Scalar> t;
  for (Index i = 0; i < subsystems(); ++i)
    detail::add_block(t, output_offset(i), state_offset(i), subsystem(i).C);
  return detail::from_triplets(total_outputs(), total_states(), t);
}
template <typename Scalar>
SparseMatrix<Scalar> CoupledModel<Scalar>::sparse_F() const {
  detail::Triplets<Scalar> t;
  for (Index i = 0; i < subsystems(); ++i)
    detail::add_block(t, state_offset(i), disturbance_offset(i), subsystem(i).F);
  return detail::from_triplets(total_states(), total_disturbances(), t);
}
template <typename Scalar>
Matrix<Scalar> CoupledModel<Scalar>::stacked_A() const {
  return Matrix<Scalar>(sparse_A());
}
template <typename Scalar>
Matrix<Scalar> CoupledModel<Scalar>::stacked_B() const {
  return Matrix<Scalar>(sparse_B());
}
template <typename Scalar>
Matrix<Scalar> CoupledModel<Scalar>::stacked_C() const {
  return Matrix<Scalar>(sparse_C());
}

template <typename Scalar>
CoupledModel<Scalar> make_model(std::vector<Subsystem<Scalar>> subsystems,
                                std::optional<detail::NonDeduced<Scalar>> sample_time) {
  using detail::indexed;
  if (sample_time && !(std::isfinite(static_cast<double>(*sample_time)) && *sample_time > 0))
    throw InvalidArgument("sample_time", "must be finite and > 0");
  const Index N = static_cast<Index>(subsystems.size());
  if (N < 1) throw InvalidArgument("subsystems", "at least one subsystem is required");
  // Pass 1: shapes of A and C, which form each subsystem uses, and its input size (from its
  // own block): every subsystem owns >= 1 input.
  std::vector<Index> nu(static_cast<size_t>(N));
  for (Index i = 0; i < N; ++i) {
    auto& s = subsystems[static_cast<size_t>(i)];
    const std::string f = indexed("subsystems", i);
    if (s.A.rows() < 1 || s.A.rows() != s.A.cols())
      throw InvalidArgument(f + ".A", "must be square and non-empty, has size " +
                                          detail::dims(s.A.rows(), s.A.cols()));
    detail::require_finite(s.A, f + ".A");
    if (s.C.rows() < 1) throw InvalidArgument(f + ".C", "must have at least one output row");
    detail::require_size(s.C, s.C.rows(), s.A.rows(), f + ".C");
    detail::require_finite(s.C, f + ".C");
    if (s.F.cols() > 0) {  // 0 columns: no measured disturbance
      detail::require_size(s.F, s.A.rows(), s.F.cols(), f + ".F");
      detail::require_finite(s.F, f + ".F");
    }
    if (!s.B.empty() && !s.couplings.empty())
      throw InvalidArgument(f, "gives both B (dense form) and couplings (sparse form); use one");
    if (s.B.empty() && s.couplings.empty())
      throw InvalidArgument(f + ".couplings", "is empty: the own input (from = " +
                                                  std::to_string(i) + ") is required");
    if (!s.B.empty()) {
      if (static_cast<Index>(s.B.size()) != N)
        throw InvalidArgument(f + ".B", "must have one block per subsystem (" + std::to_string(N) +
                                            "), has " + std::to_string(s.B.size()));
      const auto& Bii = s.B[static_cast<size_t>(i)];
      if (Bii.cols() < 1)
        throw InvalidArgument(indexed(f + ".B", i), "the own input block must have >= 1 column");
      nu[static_cast<size_t>(i)] = Bii.cols();
    } else {
      Index own = -1;
      for (size_t k = 0; k < s.couplings.size(); ++k)
        if (s.couplings[k].from == i) {
          if (own >= 0)
            throw InvalidArgument(indexed(f + ".couplings", static_cast<Index>(k)) + ".from",
                                  "duplicates couplings[" + std::to_string(own) + "] (from " +
                                      std::to_string(i) + ")");
          own = static_cast<Index>(k);
        }
      if (own < 0)
        throw InvalidArgument(f + ".couplings", "has no entry from " + std::to_string(i) +
                                                    " (the subsystem's own input)");
      const auto& Bii = s.couplings[static_cast<size_t>(own)].B;
      if (Bii.cols() < 1)
        throw InvalidArgument(indexed(f + ".couplings", own) + ".B",
                              "the own input block must have >= 1 column");
      nu[static_cast<size_t>(i)] = Bii.cols();
    }
  }
  // Pass 2: every block against the sizes, into the sparse form sorted by `from`.
  CoupledModel<Scalar> m;
  m.own_slot_.resize(static_cast<size_t>(N));
  std::vector<std::vector<Index>> in_lists(static_cast<size_t>(N));
  for (Index i = 0; i < N; ++i) {
    auto& s = subsystems[static_cast<size_t>(i)];
    const std::string f = indexed("subsystems", i);
    std::vector<Coupling<Scalar>> blocks;
    auto check_block = [&](const Matrix<Scalar>& Bij, Index j, const std::string& fb) {
      detail::require_size(Bij, s.A.rows(), nu[static_cast<size_t>(j)], fb);
      detail::require_finite(Bij, fb);
    };
    if (!s.B.empty()) {
      for (Index j = 0; j < N; ++j) {
        auto& Bij = s.B[static_cast<size_t>(j)];
        if (Bij.size() == 0 && j != i) continue;  // empty: not coupled
        check_block(Bij, j, indexed(f + ".B", j));
        if (j != i && (Bij.array() == Scalar(0)).all()) continue;  // a zero block is no coupling
        blocks.push_back(Coupling<Scalar>{j, std::move(Bij)});
      }
    } else {
      for (size_t k = 0; k < s.couplings.size(); ++k) {
        auto& c = s.couplings[k];
        const std::string fc = indexed(f + ".couplings", static_cast<Index>(k));
        if (c.from < 0 || c.from >= N)
          throw InvalidArgument(fc + ".from", "is " + std::to_string(c.from) +
                                                  ", not a subsystem (0.." + std::to_string(N - 1) +
                                                  ")");
        check_block(c.B, c.from, fc + ".B");
      }
      std::vector<size_t> order(s.couplings.size());
      for (size_t k = 0; k < order.size(); ++k) order[k] = k;
      std::sort(order.begin(), order.end(),
                [&](size_t a, size_t b) { return s.couplings[a].from < s.couplings[b].from; });
      for (size_t k = 1; k < order.size(); ++k)
        if (s.couplings[order[k]].from == s.couplings[order[k - 1]].from) {
          const size_t later = std::max(order[k], order[k - 1]),
                       first = std::min(order[k], order[k - 1]);
          throw InvalidArgument(indexed(f + ".couplings", static_cast<Index>(later)) + ".from",
                                "duplicates couplings[" + std::to_string(first) + "] (from " +
                                    std::to_string(s.couplings[later].from) + ")");
        }
      for (size_t k : order) {
        auto& c = s.couplings[k];
        if (c.from != i && (c.B.array() == Scalar(0)).all()) continue;
        blocks.push_back(std::move(c));
      }
    }
    // State coupling blocks A_m,ij: j != i, sized n_x,i x n_x,j, sorted, zeros dropped.
    std::vector<size_t> sorder(s.state_couplings.size());
    for (size_t k = 0; k < sorder.size(); ++k) {
      auto& c = s.state_couplings[k];
      const std::string fc = indexed(f + ".state_couplings", static_cast<Index>(k));
      if (c.from < 0 || c.from >= N)
        throw InvalidArgument(fc + ".from", "is " + std::to_string(c.from) +
                                                ", not a subsystem (0.." + std::to_string(N - 1) +
                                                ")");
      if (c.from == i)
        throw InvalidArgument(fc + ".from", "is the subsystem itself (" + std::to_string(i) +
                                                "): its own dynamics are A");
      detail::require_size(c.A, s.A.rows(), subsystems[static_cast<size_t>(c.from)].A.rows(),
                           fc + ".A");
      detail::require_finite(c.A, fc + ".A");
      sorder[k] = k;
    }
    std::sort(sorder.begin(), sorder.end(), [&](size_t a, size_t b) {
      return s.state_couplings[a].from < s.state_couplings[b].from;
    });
    for (size_t k = 1; k < sorder.size(); ++k)
      if (s.state_couplings[sorder[k]].from == s.state_couplings[sorder[k - 1]].from) {
        const size_t later = std::max(sorder[k], sorder[k - 1]),
                     first = std::min(sorder[k], sorder[k - 1]);
        throw InvalidArgument(indexed(f + ".state_couplings", static_cast<Index>(later)) + ".from",
                              "duplicates state_couplings[" + std::to_string(first) + "] (from " +
                                  std::to_string(s.state_couplings[later].from) + ")");
      }
    std::vector<StateCoupling<Scalar>> state_blocks;
    for (size_t k : sorder) {
      auto& c = s.state_couplings[k];
      if ((c.A.array() == Scalar(0)).all()) continue;  // a zero block is no coupling
      state_blocks.push_back(std::move(c));
    }
    // The in-list: every j whose input or state acts on i (sorted union).
    auto& in = in_lists[static_cast<size_t>(i)];
    for (size_t k = 0; k < blocks.size(); ++k) {
      if (blocks[k].from == i)
        m.own_slot_[static_cast<size_t>(i)] = static_cast<Index>(k);
      else
        in.push_back(blocks[k].from);
    }
    if (!state_blocks.empty()) {
      std::vector<Index> merged;
      merged.reserve(in.size() + state_blocks.size());
      size_t a = 0, b = 0;
      while (a < in.size() || b < state_blocks.size()) {
        const Index next = (b == state_blocks.size() ||
                            (a < in.size() && in[a] <= state_blocks[b].from))
                               ? in[a]
                               : state_blocks[b].from;
        if (a < in.size() && in[a] == next) ++a;
        if (b < state_blocks.size() && state_blocks[b].from == next) ++b;
        merged.push_back(next);
      }
      in.swap(merged);
    }
    m.state_blocks_ += static_cast<Index>(state_blocks.size());
    s.B.clear();
    s.B.shrink_to_fit();
    s.couplings = std::move(blocks);
    s.state_couplings = std::move(state_blocks);
  }
  m.subs_ = std::move(subsystems);
  m.graph_ = CouplingGraph(std::move(in_lists));
  m.state_offsets_.assign(static_cast<size_t>(N) + 1, 0);
  m.input_offsets_.assign(static_cast<size_t>(N) + 1, 0);
  m.output_offsets_.assign(static_cast<size_t>(N) + 1, 0);
  m.disturbance_offsets_.assign(static_cast<size_t>(N) + 1, 0);
  for (Index i = 0; i < N; ++i) {
    const auto ui = static_cast<size_t>(i);
    if (m.subs_[ui].F.cols() == 0) m.subs_[ui].F.resize(m.subs_[ui].A.rows(), 0);
    m.disturbance_offsets_[ui + 1] = m.disturbance_offsets_[ui] + m.subs_[ui].F.cols();
    m.state_offsets_[ui + 1] = m.state_offsets_[ui] + m.subs_[ui].A.rows();
    m.input_offsets_[ui + 1] = m.input_offsets_[ui] + nu[ui];
    m.output_offsets_[ui + 1] = m.output_offsets_[ui] + m.subs_[ui].C.rows();
  }
  m.sample_time_ = sample_time;
  return m;
}

template <typename Scalar>
CoupledModel<Scalar> make_single_model(const Matrix<Scalar>& A, const Matrix<Scalar>& B,
                                       const Matrix<Scalar>& C,
                                       std::optional<detail::NonDeduced<Scalar>> sample_time) {
  Subsystem<Scalar> s;
  s.A = A;
  s.C = C;
  s.couplings.push_back(Coupling<Scalar>{0, B});
  return make_model<Scalar>({std::move(s)}, sample_time);
}

template <typename Scalar>
CoupledModel<Scalar> merge_subsystems(const CoupledModel<Scalar>& model) {
  if (!model.has_disturbances())
    return make_single_model<Scalar>(model.stacked_A(), model.stacked_B(), model.stacked_C(),
                                     model.sample_time());
  Subsystem<Scalar> s;  // with the stacked measured disturbances, blkdiag(F_m,i)
  s.A = model.stacked_A();
  s.C = model.stacked_C();
  s.F = Matrix<Scalar>(model.sparse_F());
  s.couplings.push_back(Coupling<Scalar>{0, model.stacked_B()});
  return make_model<Scalar>({std::move(s)}, model.sample_time());
}

}  // namespace dmpc
