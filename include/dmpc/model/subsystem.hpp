// Model layer: N coupled subsystems (paper eq. 1, extended by coupling through the states),
// validated, stored sparsely.
#pragma once

#include <dmpc/core/types.hpp>

#include <Eigen/SparseCore>

#include <optional>
#include <string>
#include <vector>

namespace dmpc {

/// The sparse matrix type of the model and the closed loops (column-major, Index indices).
template <typename Scalar>
using SparseMatrix = Eigen::SparseMatrix<Scalar, Eigen::ColMajor, Index>;

/// One input block acting on a subsystem: u_from enters subsystem i through B (the B_m,ij of
/// eq. 1a with j = from).
template <typename Scalar>
struct Coupling {
  /// j: the subsystem whose input u_j acts through this block.
  Index from = -1;
  /// B_m,ij (states of i x inputs of j).
  Matrix<Scalar> B;

  /// The block in NewScalar (`from` copied, every entry of B converted). Throws
  /// InvalidArgument naming `field` + ".B" when a finite entry overflows NewScalar or a nonzero
  /// one underflows to 0.
  template <typename NewScalar>
  Coupling<NewScalar> cast(const std::string& field = "coupling") const {
    return Coupling<NewScalar>{from, detail::convert_matrix<NewScalar>(B, field + ".B")};
  }
};

/// One neighbour state acting on a subsystem: x_m,from enters subsystem i through A (the
/// A_m,ij of x_m,i(k+1) = A_m,ii x_m,i(k) + sum_{j != i} A_m,ij x_m,j(k) + ..., j = from):
/// coupling through the states (heat through a shared wall, flow between reaches), beyond the
/// paper's input coupling (issue 11).
template <typename Scalar>
struct StateCoupling {
  /// j: the subsystem whose state x_m,j acts through this block (never i itself: that is A).
  Index from = -1;
  /// A_m,ij (states of i x states of j).
  Matrix<Scalar> A;

  /// The block in NewScalar (`from` copied, every entry of A converted); throws
  /// InvalidArgument naming `field` + ".A" as Coupling::cast does.
  template <typename NewScalar>
  StateCoupling<NewScalar> cast(const std::string& field = "state_coupling") const {
    return StateCoupling<NewScalar>{from, detail::convert_matrix<NewScalar>(A, field + ".A")};
  }
};

/// One subsystem's physical model, paper eq. (1), with coupling through the states and a
/// measured disturbance:
///   x_m,i(k+1) = A x_m,i(k) + sum_{j != i} A_m,ij x_m,j(k) + sum_j B_m,ij u_j(k) + F w_i(k),
///   y_i(k) = C x_m,i(k).
/// Without `state_couplings` this is the paper's input-coupled eq. (1).
/// Two ways to give the input blocks (use one):
///  * sparse: `couplings` lists the (j, B_m,ij) pairs that act on this subsystem, its own
///    input (j = i) included; nothing else is stored or visited;
///  * dense (small plants): `B` has one entry per subsystem j, an empty (0x0) entry meaning
///    u_j does not act on this subsystem.
/// `make_model` turns either into the sparse form: in a validated model `B` is empty and
/// `couplings` holds the own input and every nonzero neighbour block, sorted by `from`.
template <typename Scalar>
struct Subsystem {
  /// A_m,i (square, n_x,i x n_x,i).
  Matrix<Scalar> A;
  /// Dense form: B_m,ij for every subsystem j (0x0 when u_j does not act on i); empty otherwise.
  std::vector<Matrix<Scalar>> B;
  /// C_m,i (n_y,i x n_x,i).
  Matrix<Scalar> C;
  /// Sparse form: the (j, B_m,ij) blocks that act on this subsystem, the own input included.
  std::vector<Coupling<Scalar>> couplings;
  /// The (j, A_m,ij) blocks, j != i, of the neighbour states that act on this subsystem (empty:
  /// input coupling only, the paper's case). make_model sorts them by `from` and drops zeros.
  std::vector<StateCoupling<Scalar>> state_couplings;
  /// F_m,i (n_x,i x n_w,i): the measured disturbance w_i (an outdoor temperature, a known
  /// load) that subsystem i's controller knows now and may have a forecast of; empty (0
  /// columns): none.
  Matrix<Scalar> F;

  /// The subsystem in NewScalar, e.g. `s.cast<float>()`: A, every B[j], C and every coupling
  /// block converted entry by entry (as Eigen's cast), empty blocks and `from` copied. Throws
  /// InvalidArgument naming the matrix (`field` + ".A", ".B[j]", ".C", ".couplings[k].B",
  /// ".state_couplings[k].A") when
  /// a finite entry overflows NewScalar (would become inf) or a nonzero one underflows to 0.
  template <typename NewScalar>
  Subsystem<NewScalar> cast(const std::string& field = "subsystem") const {
    Subsystem<NewScalar> s;
    s.A = detail::convert_matrix<NewScalar>(A, field + ".A");
    s.B.reserve(B.size());
    for (size_t j = 0; j < B.size(); ++j)
      s.B.push_back(
          detail::convert_matrix<NewScalar>(B[j], detail::indexed(field + ".B", Index(j))));
    s.C = detail::convert_matrix<NewScalar>(C, field + ".C");
    s.F = detail::convert_matrix<NewScalar>(F, field + ".F");
    s.couplings.reserve(couplings.size());
    for (size_t k = 0; k < couplings.size(); ++k)
      s.couplings.push_back(
          couplings[k].template cast<NewScalar>(detail::indexed(field + ".couplings", Index(k))));
    s.state_couplings.reserve(state_couplings.size());
    for (size_t k = 0; k < state_couplings.size(); ++k)
      s.state_couplings.push_back(state_couplings[k].template cast<NewScalar>(
          detail::indexed(field + ".state_couplings", Index(k))));
    return s;
  }
};

/// Who influences whom. An edge j -> i means subsystem j acts on subsystem i: u_j enters
/// subsystem i through B_m,ij, or x_m,j through A_m,ij, or both (one edge either way).
/// in(i) are the j that act on i, out(j) the i that j acts on; both sorted, self excluded.
class CouplingGraph {
 public:
  CouplingGraph() = default;
  /// Builds the graph of `nodes` nodes from the in-lists (each sorted, unique, self excluded).
  explicit CouplingGraph(std::vector<std::vector<Index>> in_lists);
  /// The number of nodes (subsystems).
  Index nodes() const { return static_cast<Index>(in_.size()); }
  /// The j that act on i, sorted.
  const std::vector<Index>& in(Index i) const { return in_[static_cast<size_t>(i)]; }
  /// The i that j acts on, sorted.
  const std::vector<Index>& out(Index j) const { return out_[static_cast<size_t>(j)]; }
  /// The number of edges (ordered pairs j -> i, i != j).
  Index edges() const { return edges_; }
  /// True when j acts on i (binary search in in(i)); false for i == j.
  bool has_edge(Index j, Index i) const;

 private:
  std::vector<std::vector<Index>> in_, out_;
  Index edges_ = 0;
};

/// N coupled subsystems with consistent sizes. Build with `make_model`, which validates.
/// Memory and every query grow with the number of couplings, never with N^2 (except the
/// dense `stacked_*` helpers, which are meant for small plants and oracles).
template <typename Scalar>
class CoupledModel {
 public:
  CoupledModel() = default;

  /// N, the number of subsystems.
  Index subsystems() const { return static_cast<Index>(subs_.size()); }
  /// Subsystem i in the sparse form (see Subsystem): `B` empty, `couplings` sorted by `from`.
  const Subsystem<Scalar>& subsystem(Index i) const { return subs_.at(static_cast<size_t>(i)); }
  /// n_x,i: the physical states of subsystem i.
  Index states(Index i) const { return subsystem(i).A.rows(); }
  /// n_u,j: the inputs subsystem j owns.
  Index inputs(Index j) const { return own_input(j).cols(); }
  /// n_y,i: the outputs of subsystem i.
  Index outputs(Index i) const { return subsystem(i).C.rows(); }
  /// The states of all subsystems together (length of the stacked x_m).
  Index total_states() const { return state_offsets_.back(); }
  /// The inputs of all subsystems together (length of the stacked u).
  Index total_inputs() const { return input_offsets_.back(); }
  /// The outputs of all subsystems together (length of the stacked y).
  Index total_outputs() const { return output_offsets_.back(); }
  /// n_w,i: the measured disturbances of subsystem i (F.cols(), 0 without).
  Index disturbances(Index i) const { return subsystem(i).F.cols(); }
  /// The measured disturbances of all subsystems together (length of the stacked w).
  Index total_disturbances() const { return disturbance_offsets_.back(); }
  /// Where subsystem i's block starts in the stacked w.
  Index disturbance_offset(Index i) const { return disturbance_offsets_[static_cast<size_t>(i)]; }
  /// True when some subsystem has a measured disturbance.
  bool has_disturbances() const { return total_disturbances() > 0; }
  /// @{
  /// Offsets of subsystem i's block in stacked state, input and output vectors.
  Index state_offset(Index i) const { return state_offsets_[static_cast<size_t>(i)]; }
  Index input_offset(Index j) const { return input_offsets_[static_cast<size_t>(j)]; }
  Index output_offset(Index i) const { return output_offsets_[static_cast<size_t>(i)]; }
  /// @}

  /// B_m,ii: subsystem i's own input matrix.
  const Matrix<Scalar>& own_input(Index i) const;
  /// B_m,ij, or nullptr when u_j does not act on subsystem i (j == i gives the own block).
  const Matrix<Scalar>* input_block(Index i, Index j) const;
  /// B_m,ij as a dense block, zero when uncoupled (a copy: for small plants and tests).
  Matrix<Scalar> input_matrix(Index i, Index j) const {
    const Matrix<Scalar>* b = input_block(i, j);
    return b ? *b : Matrix<Scalar>::Zero(states(i), inputs(j));
  }
  /// A_m,ij (i != j), or nullptr when x_m,j does not act on subsystem i.
  const Matrix<Scalar>* state_block(Index i, Index j) const;
  /// True when subsystem j acts on subsystem i (i != j) through its input, its state or both.
  bool coupled(Index i, Index j) const { return i != j && graph_.has_edge(j, i); }
  /// The coupling graph: graph().in(i) are the subsystems whose inputs or states act on i.
  const CouplingGraph& graph() const { return graph_; }
  /// The number of couplings i != j (edges of graph(), input and state coupling together).
  Index couplings() const { return graph_.edges(); }
  /// True when some subsystem has a state coupling block A_m,ij: the plant is coupled through
  /// its states, not (only) through its inputs as in the paper.
  bool state_coupled() const { return state_blocks_ > 0; }
  /// The number of state coupling blocks A_m,ij in the model.
  Index state_coupling_blocks() const { return state_blocks_; }

  /// The sample time of a discrete-time model (make_model(subsystems, Ts), discretize_zoh), in
  /// the unit the caller uses for time; empty for a model built without one, which is taken as
  /// continuous-time: discretize_zoh accepts only such a model, the controllers and estimators
  /// only a model with a sample time.
  const std::optional<Scalar>& sample_time() const { return sample_time_; }
  /// True when the model carries a sample time (a discrete-time model).
  bool is_discrete() const { return sample_time_.has_value(); }

  /// @{
  /// The stacked physical model x_m(k+1) = A x_m(k) + B u(k), y = C x_m, as sparse matrices
  /// (nonzeros: the blocks that exist).
  SparseMatrix<Scalar> sparse_A() const;
  SparseMatrix<Scalar> sparse_B() const;
  SparseMatrix<Scalar> sparse_C() const;
  /// blkdiag(F_m,i): x_m(k+1) += F w(k) (total_states() x total_disturbances()).
  SparseMatrix<Scalar> sparse_F() const;
  /// @}
  /// @{
  /// The same, dense (memory grows with N^2: for small plants and tests).
  Matrix<Scalar> stacked_A() const;
  Matrix<Scalar> stacked_B() const;
  Matrix<Scalar> stacked_C() const;
  /// @}

  /// The model in NewScalar, e.g. `model.cast<float>()` (Eigen style): every matrix of every
  /// subsystem converted entry by entry; the sizes, offsets and the coupling graph copied (a
  /// nonzero block stays nonzero or the cast throws, so the graph still holds). Nothing is
  /// validated again. Throws InvalidArgument naming the matrix, e.g. "subsystems[2].A" or
  /// "subsystems[0].couplings[1].B" (k: the position in subsystem(i).couplings), when a finite
  /// entry overflows NewScalar (would become inf) or a nonzero one underflows to 0.
  template <typename NewScalar>
  CoupledModel<NewScalar> cast() const {
    CoupledModel<NewScalar> m;
    m.subs_.reserve(subs_.size());
    for (size_t i = 0; i < subs_.size(); ++i)
      m.subs_.push_back(subs_[i].template cast<NewScalar>(detail::indexed("subsystems", Index(i))));
    m.own_slot_ = own_slot_;
    m.state_offsets_ = state_offsets_;
    m.input_offsets_ = input_offsets_;
    m.output_offsets_ = output_offsets_;
    m.disturbance_offsets_ = disturbance_offsets_;
    m.graph_ = graph_;
    m.state_blocks_ = state_blocks_;
    if (sample_time_) m.sample_time_ = static_cast<NewScalar>(*sample_time_);
    return m;
  }

  template <typename S>
  friend CoupledModel<S> make_model(std::vector<Subsystem<S>> subsystems,
                                    std::optional<detail::NonDeduced<S>> sample_time);
  template <typename S>
  friend class CoupledModel;

 private:
  std::vector<Subsystem<Scalar>> subs_;
  std::vector<Index> own_slot_;  // where the own block sits in subs_[i].couplings
  std::vector<Index> state_offsets_{0}, input_offsets_{0}, output_offsets_{0};
  std::vector<Index> disturbance_offsets_{0};
  CouplingGraph graph_;
  Index state_blocks_ = 0;
  std::optional<Scalar> sample_time_;  // empty: continuous-time (or no sample time given)
};

/// Validates sizes and finiteness and stores the model sparsely (zero neighbour blocks are
/// dropped: they are no coupling). Throws InvalidArgument naming the field, e.g.
/// "subsystems[2].B[0]" (dense form), "subsystems[2].couplings[1].from" (sparse form) or
/// "subsystems[1].state_couplings[0].A" or "subsystems[0].F".
/// `sample_time`: the sample time of discrete-time matrices (finite, > 0, else
/// InvalidArgument "sample_time"); without it the matrices are taken as continuous-time, for
/// discretize_zoh, and no controller accepts the model.
template <typename Scalar>
CoupledModel<Scalar> make_model(std::vector<Subsystem<Scalar>> subsystems,
                                std::optional<detail::NonDeduced<Scalar>> sample_time = {});

/// Convenience: one subsystem that owns all inputs (the centralized view of a plant), with
/// the sample time as in make_model.
template <typename Scalar>
CoupledModel<Scalar> make_single_model(const Matrix<Scalar>& A, const Matrix<Scalar>& B,
                                       const Matrix<Scalar>& C,
                                       std::optional<detail::NonDeduced<Scalar>> sample_time = {});

/// The whole plant as one subsystem that owns every input (what CMPC and the centralized
/// estimator work on): the stacked A (with any state couplings), B, C and, with measured
/// disturbances, F = blkdiag(F_i) on the stacked w; the model's sample time.
template <typename Scalar>
CoupledModel<Scalar> merge_subsystems(const CoupledModel<Scalar>& model);

namespace detail {
/// Throws InvalidArgument("<field>.sample_time") unless `model` carries a sample time: what the
/// controllers and estimators check, so that a continuous-time model is never controlled or
/// certified as if it were discrete.
template <typename Scalar>
void require_discrete(const CoupledModel<Scalar>& model, const std::string& field = "model") {
  if (!model.is_discrete())
    throw InvalidArgument(field + ".sample_time",
                          "the model has no sample time: it is taken as continuous-time. "
                          "Discretise it (discretize_zoh(model, Ts)) or, if its matrices are "
                          "discrete-time, build it with make_model(subsystems, Ts)");
}

/// Throws InvalidArgument("<field>") when `model` is coupled through its states: for the parts
/// of dmpc that handle the paper's input coupling only (named in the message), so that a
/// state-coupled plant is refused rather than silently treated as input-coupled.
template <typename Scalar>
void require_input_coupled(const CoupledModel<Scalar>& model, const std::string& what,
                           const std::string& field = "model") {
  if (model.state_coupled())
    throw InvalidArgument(field, what + " handles input coupling only; the model has " +
                                     std::to_string(model.state_coupling_blocks()) +
                                     " state coupling block(s) A_m,ij");
}

/// Throws InvalidArgument("<field>") when `model` has measured disturbances: for the parts of
/// dmpc that do not take F w yet (named in the message), so that their estimates are not
/// silently biased by an input they leave out.
template <typename Scalar>
void require_no_measured_disturbance(const CoupledModel<Scalar>& model, const std::string& what,
                                     const std::string& field = "model") {
  if (model.has_disturbances())
    throw InvalidArgument(field, what +
                                     " does not take measured disturbances yet; the model "
                                     "has " +
                                     std::to_string(model.total_disturbances()));
}
}  // namespace detail

#ifndef DMPC_HEADER_ONLY
extern template class CoupledModel<double>;
extern template class CoupledModel<float>;
extern template CoupledModel<double> make_model(std::vector<Subsystem<double>>,
                                                std::optional<double>);
extern template CoupledModel<float> make_model(std::vector<Subsystem<float>>, std::optional<float>);
extern template CoupledModel<double> make_single_model(const Matrix<double>&, const Matrix<double>&,
                                                       const Matrix<double>&,
                                                       std::optional<double>);
extern template CoupledModel<float> make_single_model(const Matrix<float>&, const Matrix<float>&,
                                                      const Matrix<float>&, std::optional<float>);
extern template CoupledModel<double> merge_subsystems(const CoupledModel<double>&);
extern template CoupledModel<float> merge_subsystems(const CoupledModel<float>&);
#endif

}  // namespace dmpc

#ifdef DMPC_HEADER_ONLY
#include "subsystem-inl.hpp"
#endif
