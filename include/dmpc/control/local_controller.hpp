// One local controller of DMPC or CP-DMPC (and, on the merged model, the centralized MPC).
#pragma once

#include <dmpc/control/constrained_solver.hpp>
#include <dmpc/control/message.hpp>
#include <dmpc/control/tuning.hpp>
#include <dmpc/model/augmented.hpp>

#include <algorithm>
#include <memory>
#include <string>
#include <utility>
#include <vector>

namespace dmpc {

namespace detail {
/// Checks a disturbance argument of a step (`what`: a subsystem's or the whole plant's): n_w
/// rows, 1 column (the measurement) or Np (a forecast), finite; InvalidArgument
/// "disturbance" otherwise.
template <typename Scalar>
void check_disturbance_argument(Index nw, Index Np, const Eigen::Ref<const Matrix<Scalar>>& w) {
  if (w.rows() != nw || (w.cols() != 1 && w.cols() != Np))
    throw InvalidArgument("disturbance",
                          "must be " + std::to_string(nw) + " x 1 (the measurement) or " +
                              std::to_string(nw) + " x " + std::to_string(Np) +
                              " (a forecast over Np), is " + dims(w.rows(), w.cols()));
  require_finite(w, "disturbance");
}
/// Throws InvalidArgument("disturbance") for a step without disturbances where subsystem
/// `subsystem` (-1: the model) has nw > 0 of them. The message is built only then: the online
/// step allocates nothing.
inline void require_no_disturbance_argument(Index nw, Index subsystem) {
  if (nw > 0)
    throw InvalidArgument(
        "disturbance",
        (subsystem < 0 ? std::string("the model") : "subsystem " + std::to_string(subsystem)) +
            " has " + std::to_string(nw) + " measured disturbance(s): step with them");
}
}  // namespace detail

namespace detail {
/// n rounded up to whole `bytes` (a power of two): where the parts of an online block start.
template <typename Scalar>
constexpr Index online_round_up(Index n, Index bytes = EIGEN_DEFAULT_ALIGN_BYTES) {
  const Index per =
      bytes >= static_cast<Index>(sizeof(Scalar)) ? bytes / static_cast<Index>(sizeof(Scalar)) : 1;
  return (n + per - 1) / per * per;
}

/// The numbers a local controller's online step reads and writes, in one block: its own, or a
/// slice of a plant-wide arena (DistributedMpc places its controllers' blocks in a row, so that
/// a large plant streams through memory in controller order). Copying makes an owning copy;
/// moving keeps the block where it is.
template <typename Scalar>
// operator=(OnlineStorage) by value is both the copy and the move assignment (copy and swap),
// which the rule-of-five check does not recognise.
// NOLINTNEXTLINE(cppcoreguidelines-special-member-functions)
class OnlineStorage {
 public:
  OnlineStorage() = default;
  explicit OnlineStorage(Index size)
      : own_(static_cast<size_t>(size), Scalar(0)), data_(own_.data()), size_(size) {}
  OnlineStorage(const OnlineStorage& o)
      : own_(o.data_, o.data_ + o.size_), data_(own_.data()), size_(o.size_) {}
  OnlineStorage(OnlineStorage&& o) noexcept
      : own_(std::move(o.own_)), data_(o.data_), size_(o.size_) {
    o.data_ = nullptr;
    o.size_ = 0;
  }
  ~OnlineStorage() = default;
  // One assignment for copies and moves (copy and swap).
  OnlineStorage& operator=(OnlineStorage o) noexcept {
    swap(o);
    return *this;
  }
  void swap(OnlineStorage& o) noexcept {
    own_.swap(o.own_);
    std::swap(data_, o.data_);
    std::swap(size_, o.size_);
  }
  /// Moves the block to `where` (size() numbers, owned by the caller, outliving this).
  void place_at(Scalar* where) {
    std::copy(data_, data_ + size_, where);
    std::vector<Scalar>().swap(own_);
    data_ = where;
  }
  Scalar* data() { return data_; }
  const Scalar* data() const { return data_; }
  Index size() const { return size_; }

 private:
  std::vector<Scalar> own_;
  Scalar* data_ = nullptr;
  Index size_ = 0;
};

/// A value on the heap with value semantics (copying copies the value), empty until
/// emplace(): a member that most objects never need costs one pointer.
template <typename T>
class OptionalBox {
 public:
  OptionalBox() = default;
  OptionalBox(const OptionalBox& o) : p_(o.p_ ? std::make_unique<T>(*o.p_) : nullptr) {}
  OptionalBox(OptionalBox&&) noexcept = default;
  ~OptionalBox() = default;
  OptionalBox& operator=(const OptionalBox& o) {
    if (this != &o) p_ = o.p_ ? std::make_unique<T>(*o.p_) : nullptr;
    return *this;
  }
  OptionalBox& operator=(OptionalBox&&) noexcept = default;
  explicit operator bool() const { return p_ != nullptr; }
  T& emplace() {
    p_ = std::make_unique<T>();
    return *p_;
  }
  T& operator*() { return *p_; }
  const T& operator*() const { return *p_; }
  T* operator->() { return p_.get(); }
  const T* operator->() const { return p_.get(); }

 private:
  std::unique_ptr<T> p_;
};

/// A value on the heap with value semantics (copying copies the value): keeps large, rarely
/// used members out of an object that many of its kind are stepped through in a row.
template <typename T>
class Boxed : public OptionalBox<T> {
 public:
  Boxed() { this->emplace(); }
};
}  // namespace detail

/// What one local step produces.
template <typename Scalar>
struct LocalStep {
  Vector<Scalar> du;          ///< the applied move du_i(k|k)
  Vector<Scalar> u;           ///< u_i(k) = u_i(k-1) + du_i(k|k)
  Message<Scalar> message;    ///< what it broadcasts for sample k
  StepReport<Scalar> report;  ///< how the bounds were met (Unconstrained without bounds)
};

/// The unconstrained local law, all of it computed at construction (offline):
///   theta_i = K_r Y^d_i - K_x x_i(k) - sum_j K_ij(age_j) m_j,             (eq. 23)
/// where theta_i is the decision (DMPC: the plan over Nu; CP-DMPC: d_i), x_i the augmented
/// state (eq. 3), m_j the newest message of peer j and age_j = k - (its sample). The first
/// n_ui entries of theta_i are the applied move in both schemes (E_i starts with I, eq. 14e).
///
/// A plant coupled through its states (issue 11): a neighbour j whose state enters through
/// A_m,ij sends, after its plan, what Tuning::state_message says (its predicted trajectory
/// dx_m,j(k+1..k+Np|k), or its dx_m,j(k) for the receiver to roll out under its plan); the
/// receiver predicts dx_m,j(k+l), l = 0..Np-1, from it, shifted by the message's age, and the
/// term A_ij x_j of its augmented model enters its prediction as a known sequence, exactly as
/// the neighbours' moves do. The message m_i = [theta_i ; extra_i] is linear in the same
/// inputs as theta_i: its extra rows are more rows of the one fused product (message gains).
template <typename Scalar>
class LocalController {
 public:
  /// Controller of subsystem `id` of `model`. `scheme` is Distributed or PlanningSet; a
  /// Centralized controller is this class on the merged one-subsystem model. Checks only the
  /// parts of `tuning` that belong to this controller and its neighbours (weights[id],
  /// bounds[id], beta of id and its neighbours), so that building all N controllers costs
  /// O(N), not O(N^2); validate(tuning, model, scheme) checks the whole tuning once.
  /// Checks first that its build stays within `limits` (check_work).
  /// Construction uses the recursion of the prediction matrices (Markov parameters
  /// C A^l B, eqs. 14g-14k, 18) and never forms the dense Np*n x Np*n Toeplitz T_i.
  static LocalController make(const CoupledModel<Scalar>& model, Index id,
                              const Tuning<Scalar>& tuning, Scheme scheme,
                              const SolverOptions<Scalar>& solver = {},
                              const WorkLimits& limits = {});

  /// i: the subsystem this controller controls (its id in messages).
  Index id() const { return id_; }
  /// Distributed, PlanningSet, or Centralized (on the merged model).
  Scheme scheme() const { return scheme_; }
  Index states() const { return nx_; }  ///< physical states n_x,i
  /// n_ui: the inputs this controller moves.
  Index inputs() const { return nu_; }
  /// n_yi: the outputs in its cost.
  Index outputs() const { return ny_; }
  /// Np and Nu.
  const Horizon& horizon() const { return horizon_; }
  /// n_wi: the measured disturbances its step takes (0: none).
  Index disturbances() const { return nw_; }
  /// Numbers in each broadcast: Nu * n_ui (DMPC), n_ui (CP-DMPC); 0 when nobody listens.
  /// With a state-coupled listener, state_message_size() more.
  Index message_size() const { return message_size_; }
  /// The numbers after the plan in each broadcast: Np n_x,i (StateMessage::Trajectory) or
  /// n_x,i (StatePlusPlan) when a listener's dynamics contain this subsystem's state; else 0.
  Index state_message_size() const { return extra_rows_; }
  /// The peers whose messages this controller uses: the j whose input or state acts on
  /// subsystem i, sorted. Slot k of an inbox belongs to neighbours()[k].
  const std::vector<Index>& neighbours() const { return neighbours_; }
  /// The peers that use this controller's messages (its out-neighbours), sorted.
  const std::vector<Index>& listeners() const { return listeners_; }
  /// n_uj of neighbours()[slot], the peer's input count.
  Index neighbour_inputs(Index slot) const { return links_[static_cast<size_t>(slot)].inputs; }
  /// True when this controller needs the messages of peer j (u_j or x_j acts on it).
  bool listens_to(Index j) const { return slot_of(j) >= 0; }
  /// Slot of peer j in this controller's inbox, or -1 when it does not listen to j.
  Index slot_of(Index j) const;
  /// An inbox with one preallocated slot per neighbour (sender set, payload sized).
  Inbox<Scalar> make_inbox() const;

  /// Sets x_m,i(k-1) and u_i(k-1) and forgets every message received. Sample indices keep
  /// counting, so messages from before the reset are ignored. Without a reset, the first step
  /// takes x_m,i(k-1) = x_m,i(k) and u_i(k-1) = 0; after one, the first step takes
  /// w_i(k-1) = w_i(k) (no disturbance change) unless it is given here.
  void reset(const Vector<Scalar>& x_prev, const Vector<Scalar>& u_prev);
  /// The same with the measured disturbance w_i(k-1) (n_wi entries).
  void reset(const Vector<Scalar>& x_prev, const Vector<Scalar>& u_prev,
             const Vector<Scalar>& w_prev);

  /// One sample, allocation-free: `x` is the measured physical state x_m,i(k), `reference` is
  /// (n_yi x Np) with column l = r_i(k+l+1), `inbox` what arrived from the peers (slot k from
  /// neighbours()[k]). Messages in the inbox newer than what the controller holds replace it;
  /// a wrong sender, a payload of the wrong size or a non-finite entry throws InvalidArgument
  /// naming "inbox[k]..." and leaves the controller as it was. A non-finite measurement or
  /// reference throws InvalidArgument naming "x" or "reference" (found from the result: a
  /// non-finite input always makes the decision non-finite, so valid input costs no scan).
  const LocalStep<Scalar>& step(const Eigen::Ref<const Vector<Scalar>>& x,
                                const Eigen::Ref<const Matrix<Scalar>>& reference,
                                const Inbox<Scalar>& inbox);
  /// The same for a subsystem with measured disturbances: `disturbance` is (n_wi x 1), the
  /// measurement w_i(k) held over the horizon, or (n_wi x Np), column l = w_i(k+l) (a
  /// forecast whose column 0 is the measurement). The step without it throws
  /// InvalidArgument("disturbance") when n_wi > 0; a wrong size or a non-finite entry too.
  const LocalStep<Scalar>& step(const Eigen::Ref<const Vector<Scalar>>& x,
                                const Eigen::Ref<const Matrix<Scalar>>& reference,
                                const Eigen::Ref<const Matrix<Scalar>>& disturbance,
                                const Inbox<Scalar>& inbox);

  /// The same law on a given augmented state x_i(k) = [dx_m,i ; y_i] (eq. 3).
  const LocalStep<Scalar>& step_augmented(const Eigen::Ref<const Vector<Scalar>>& x_aug,
                                          const Eigen::Ref<const Matrix<Scalar>>& reference,
                                          const Inbox<Scalar>& inbox);
  /// The same with the measured disturbance, as in step(x, reference, disturbance, inbox).
  const LocalStep<Scalar>& step_augmented(const Eigen::Ref<const Vector<Scalar>>& x_aug,
                                          const Eigen::Ref<const Matrix<Scalar>>& reference,
                                          const Eigen::Ref<const Matrix<Scalar>>& disturbance,
                                          const Inbox<Scalar>& inbox);

  // -- in-process pieces (a caller that runs its own exchange in one process) --------------
  // The peers' messages are written straight into the law's input vector (deliver), the step
  // is split into compute (no state change) and commit, so that a whole plant is checked
  // before any controller moves on. Every message delivered is fresh (age 1). DistributedMpc
  // does the same with precomputed deliveries into its arena.
  /// Writes peer neighbours()[slot]'s message of the sample just computed.
  /// Throws InvalidArgument for a slot out of range or a payload of the wrong size.
  void deliver(Index slot, const Eigen::Ref<const Vector<Scalar>>& payload) {
    if (slot < 0 || slot >= static_cast<Index>(links_.size()))
      throw InvalidArgument("slot", "is not a neighbour slot of controller " + std::to_string(id_));
    const auto& link = links_[static_cast<size_t>(slot)];
    detail::require_length(payload.size(), link.message_size, "payload");
    Scalar* to = online_.data() + layout_.input + link.offset;
    const Scalar* from = payload.data();
    for (Index k = 0; k < link.message_size; ++k) to[k] = from[k];
  }
  /// Computes the decision for measurement x and reference, changing no state. Returns false
  /// when the decision is not finite (then diagnose() names the bad input).
  bool compute(const Eigen::Ref<const Vector<Scalar>>& x,
               const Eigen::Ref<const Matrix<Scalar>>& reference);
  /// The same with the measured disturbance (checked as step() checks it).
  bool compute(const Eigen::Ref<const Vector<Scalar>>& x,
               const Eigen::Ref<const Matrix<Scalar>>& reference,
               const Eigen::Ref<const Matrix<Scalar>>& disturbance);
  /// The same on raw storage, unchecked (the caller guarantees the sizes): x (n_xi numbers),
  /// reference column l at reference + l * stride; with n_wi > 0, disturbance column l (of
  /// disturbance_cols, 1 or Np) at disturbance + l * disturbance_stride.
  bool compute(const Scalar* x, const Scalar* reference, Index reference_stride,
               const Scalar* disturbance = nullptr, Index disturbance_stride = 0,
               Index disturbance_cols = 0);
  /// Applies what compute() found: x_m,i(k-1) <- x, u_i(k) = u_i(k-1) + du, sample + 1.
  const LocalStep<Scalar>& commit(const Eigen::Ref<const Vector<Scalar>>& x) {
    detail::require_length(x.size(), states(), "x");
    commit(x.data());
    return last_step();
  }
  /// The same on raw storage, unchecked (x holds n_xi numbers); last_step() is brought up to
  /// date only when asked for, so that a plant of many controllers touches nothing else.
  void commit(const Scalar* x);
  /// After compute() returned false: throws InvalidArgument naming `x_field` or
  /// `reference_field` if one of them is not finite, else NumericalError.
  [[noreturn]] void diagnose(const Eigen::Ref<const Vector<Scalar>>& x,
                             const Eigen::Ref<const Matrix<Scalar>>& reference, const char* x_field,
                             const char* reference_field) const;
  /// The message of the last step (its payload is the decision, message_size() numbers).
  const Message<Scalar>& message() const { return last_step().message; }
  /// The last committed step (du, u, message, report). Filled from the online storage when
  /// asked for after a raw commit: a const call that writes, so not for concurrent readers.
  const LocalStep<Scalar>& last_step() const {
    if (out_stale_) refresh_last_step();
    return out_;
  }

  // -- a dead peer (issue 13, part 4) ---------------------------------------------------------
  // For controllers stepped with step() / step_augmented() (an exchange between processes or
  // threads); DistributedMpc's in-process loop has no dead peers.
  /// Declares neighbour j dead: from the next step on its messages are not used, and its moves
  /// over the control horizon, du_j(k), ..., du_j(k+Nu-1), are those of its fallback
  /// (Tuning::fallbacks[j]) from `applied`, the input the plant applied to it last (u_j(k-1)):
  /// a known input, whose gain K Z_j was computed at construction (zero moves for a holding
  /// peer: the survivors' loop of check_failure_modes). Call it again before every step while
  /// j is dead, with the newest applied input (a ramp moves). The first call on a controller
  /// without declared fallbacks allocates; no later one does. Throws InvalidArgument naming
  /// "j" (not a neighbour) or "applied" (size n_uj, finite).
  void declare_dead(Index j, const Eigen::Ref<const Vector<Scalar>>& applied);
  /// The same for a peer whose fallback holds (no applied input is needed); throws
  /// InvalidArgument naming "applied" when j's fallback is not Hold.
  void declare_dead(Index j);
  /// Neighbour j is alive again: its messages are used again from the next fresh one on (a
  /// revived peer starts from the input applied to it, so nothing jumps). No-op if not dead.
  void declare_alive(Index j);
  /// True while neighbour j is declared dead.
  bool is_dead(Index j) const;
  /// True when neighbour j's fallback moves (SafeValue, Ramp): declaring it dead needs the
  /// input applied to it.
  bool fallback_moves(Index j) const;

  // -- offline data, for analysis and constrained solvers --------------------------------
  /// The augmented model of subsystem i (eq. 7) the law was built on.
  const AugmentedSubsystem<Scalar>& augmented() const { return aug_; }
  /// theta = plan_map * decision gives the plan over Nu (I for DMPC, E_i for CP-DMPC).
  const Matrix<Scalar>& plan_map() const { return plan_map_; }
  /// Phi: predicted outputs per unit decision, Cbar T Bbar G (eqs. 18, 21).
  const Matrix<Scalar>& output_map() const { return phi_; }
  /// Hessian H = Phi^T Qbar Phi + (move penalty) of the local cost (eq. 21, up to a factor 2).
  const Matrix<Scalar>& hessian() const { return hessian_; }
  /// K_r of the law above: the decision per unit reference Y^d_i (the Kbar_i of eq. 23).
  const Matrix<Scalar>& reference_gain() const { return k_ref_; }
  /// K_x of the law above: the decision per unit augmented state x_i(k) (Kbar_i Cbar_i S_i,
  /// eq. 23).
  const Matrix<Scalar>& state_gain() const { return k_state_; }
  /// K_ij(age), age >= 1; an empty matrix when j is not listened to; ages > Nu give zero.
  const Matrix<Scalar>& peer_gain(Index j, Index age) const;
  /// @{
  /// The whole broadcast m_i = [theta_i ; state part] as the law gives it (state coupling):
  ///   m_i = K^m_r Y^d_i - K^m_x x_i(k) - sum_j K^m_ij(age_j) m_j.
  /// Its first decision rows are reference_gain(), state_gain(), peer_gain(); the state part
  /// follows (state_message_size() rows). For a controller without a state part these are
  /// copies of the decision gains. Offline data (each call builds the matrix).
  Matrix<Scalar> message_state_gain() const;
  Matrix<Scalar> message_peer_gain(Index j, Index age) const;
  /// K^m_r: the decision rows are reference_gain(); a predicted trajectory (Trajectory) moves
  /// with the reference through the plan, a current state (StatePlusPlan) does not (zero rows).
  Matrix<Scalar> message_reference_gain() const;
  /// @}
  /// The sample index the next step will carry.
  std::int64_t sample() const { return sample_; }
  /// The decision of the last compute (before truncation to the applied move). A controller
  /// that broadcasts nothing computes only its first n_ui entries online, unless full plans
  /// are on. A view into the controller's online storage.
  Eigen::Map<const Vector<Scalar>> decision() const {
    return Eigen::Map<const Vector<Scalar>>(online_.data() + layout_.theta, theta_rows_);
  }
  /// A bound schedule (a comfort band by day and by night): new values for the bounds the
  /// controller was built with, from the next step on. The kinds must be those of
  /// construction (input, move, output bounds present or not; else InvalidArgument naming
  /// "bounds[i]"), and the values are checked as at construction (a bad schedule changes
  /// nothing). The constrained step takes the new values in place, keeping its factors (only a
  /// changed output_penalty_quadratic sets it up again), and forgets its warm start. Allocates
  /// a little: call it between steps, not in a hard real-time loop.
  void set_bounds(const Bounds<Scalar>& bounds);
  /// The bounds in force (those of construction or of the last set_bounds()).
  const Bounds<Scalar>& bounds() const { return bounds_; }
  /// Compute the whole plan at every step even when nobody receives it (for logging, tests).
  void set_full_plan(bool on) { full_plan_ = on; }
  /// How the bounds are met (ConstraintPath::None without bounds).
  detail::ConstraintPath constraint_path() const { return constraints_->path(); }
  /// The terminal weight P (empty without a terminal cost).
  const Matrix<Scalar>& terminal_weight() const { return terminal_; }

 private:
  template <typename>
  friend class DistributedMpc;  // lays the controllers' online storage out in one arena
  template <typename>
  friend class CentralizedMpc;  // reads the applied input straight from the online block
  using RowMajorMatrix = Eigen::Matrix<Scalar, Eigen::Dynamic, Eigen::Dynamic, Eigen::RowMajor>;
  struct PeerLink {
    Index peer = -1;
    Index message_size = 0;
    Index inputs = 0;                          // n_uj
    std::vector<Matrix<Scalar>> gain_by_age;   // index age-1, age = 1..Nu
    std::vector<Matrix<Scalar>> extra_by_age;  // the state part's rows (empty: none or zero)
    Message<Scalar> held;                      // newest message received from this peer
    std::vector<Matrix<Scalar>> free_by_age;   // its share of the free output response
    Index offset = 0;                          // where its payload sits in the law's input
  };
  // Where each online quantity sits in online_ (in numbers): everything a step reads or
  // writes is in one block, so that N controllers laid out in a row stream through memory.
  struct OnlineLayout {
    Index input = 0;   // [Y^d ; x_aug ; fresh messages...], cols_ numbers
    Index fused = 0;   // the fused law, theta_rows_ x cols_, row-major
    Index theta = 0;   // the decision, theta_rows_
    Index x_prev = 0;  // x_m,i(k-1), nx_
    Index C = 0;       // C_m,i, ny_ x nx_ column-major
    Index u = 0;       // u_i(k-1), nu_
    Index last = 0;    // the committed decision's head: du_i(k|k), then the message
    Index w_prev = 0;  // w_i(k-1), nw_
    Index size = 0;
  };

  // The dead peers' state (issue 13, part 4), per link; allocated only when the tuning
  // declares a fallback that moves or a peer is declared dead.
  struct DeadPeers {
    std::vector<char> dead;                       // declared dead
    Index count = 0;                              // how many are
    std::vector<InputFallback<Scalar>> fallback;  // Tuning::fallbacks[j] (Hold without)
    std::vector<Matrix<Scalar>> gain;             // K Z_j per unit du_j(k..k+Nu-1); empty: holds
    std::vector<Matrix<Scalar>> free;             // Z_j's output rows (output bounds only)
    std::vector<Vector<Scalar>> moves;            // the known moves, Nu n_uj
  };
  DeadPeers& dead_peers();              // allocates on first use
  Index neighbour_slot(Index j) const;  // slot_of(j), or InvalidArgument naming "j"
  void mark_dead(size_t k);             // link k declared dead (dead_ exists)
  bool link_dead(size_t k) const { return dead_ && dead_->dead[k] != 0; }
  void absorb(const Inbox<Scalar>& inbox);
  void load_held_messages();
  // What the constrained solver is set up from: this controller's maps with `bounds`.
  detail::ConstraintData<Scalar> constraint_data(const Bounds<Scalar>& bounds) const;
  // The step's pieces, inlined into the in-process loop of DistributedMpc (controller-inl.hpp).
  DMPC_ALWAYS_INLINE bool compute_in_place(const Scalar* x, const Scalar* reference,
                                           Index reference_stride,
                                           const Scalar* disturbance = nullptr,
                                           Index disturbance_stride = 0,
                                           Index disturbance_cols = 0);
  // Writes [w(k-1); w(k); ...; w(k+Np-1)] into the law's input (n_wi > 0).
  void load_disturbance(const Scalar* w, Index stride, Index cols);
  // Checks a disturbance argument: n_wi rows, 1 or Np columns, finite.
  // Throws InvalidArgument("disturbance") when n_wi > 0 (a step without one).
  DMPC_ALWAYS_INLINE bool compute_from_input(bool exchange_path);
  DMPC_ALWAYS_INLINE void commit_in_place(const Scalar* x);
  DMPC_ALWAYS_INLINE void finish();  // u_i += du, keeps the committed decision, sample + 1
  void refresh_last_step() const;
  Eigen::Map<Vector<Scalar>> input() { return {online_.data() + layout_.input, cols_}; }
  Eigen::Map<Vector<Scalar>> theta() { return {online_.data() + layout_.theta, theta_rows_}; }
  Eigen::Map<Vector<Scalar>> extra() {
    return {online_.data() + layout_.theta + theta_rows_, extra_rows_};
  }
  Eigen::Map<const Matrix<Scalar>> output_matrix() const {
    return {online_.data() + layout_.C, ny_, nx_};
  }
  Eigen::Map<Vector<Scalar>> x_prev() { return {online_.data() + layout_.x_prev, nx_}; }
  Eigen::Map<Vector<Scalar>> applied() { return {online_.data() + layout_.u, nu_}; }

  // Hot members first (what every online step reads), so that they share a few cache lines:
  // a plant of 10,000 controllers does not fit in the caches.
  std::int64_t sample_ = 0;
  std::int64_t reset_sample_ = 0;
  Index id_ = 0;
  Index nu_ = 0, nx_ = 0, ny_ = 0;
  Index message_size_ = 0;
  Index state_offset_ = 0;  // where x_aug starts in the law's input (after Y^d)
  Index cols_ = 0;          // length of the law's input
  Index theta_rows_ = 0;    // rows of the decision
  Index extra_rows_ = 0;    // rows of the state part of the message, after the decision
  Index nw_ = 0;            // measured disturbances
  Index dist_offset_ = 0;   // where [w(k-1); w(k); ...] starts in the law's input
  Index rows_ = 0;          // decision rows computed by the last compute()
  Horizon horizon_;
  bool have_prev_ = false;
  bool have_w_prev_ = false;
  bool full_plan_ = false;
  bool constrained_ = false;  // constraints_->active(), cached
  mutable bool out_stale_ = false;
  Scheme scheme_ = Scheme::Distributed;
  OnlineLayout layout_;
  // The whole online law as one product theta = fused * input, input = [Y^d; x_aug; m_j...]
  // (fresh messages; older ones are corrected with their own gains). Row-major: each decision
  // entry is one contiguous dot product (the law has few rows and many columns).
  detail::OnlineStorage<Scalar> online_;
  mutable LocalStep<Scalar> out_;
  std::vector<Index> neighbours_, listeners_;
  std::vector<PeerLink> links_;  // one per neighbour, same order
  // offline data
  AugmentedSubsystem<Scalar> aug_;
  Vector<Scalar> y_free_;
  Matrix<Scalar> plan_map_, phi_, hessian_, k_ref_, k_state_;
  Matrix<Scalar> zero_gain_, terminal_, free_state_;
  // The state part of the message: its state gain (extra_rows_ x n_aug), and its change per
  // unit decision (Trajectory: the own plan's effect, to follow a constrained decision).
  Matrix<Scalar> extra_state_, extra_per_decision_;
  Vector<Scalar> unconstrained_theta_;  // the decision before the constrained solve
  // The free output response y_free = free_fused_ * [x; m_j...] (output bounds only).
  Matrix<Scalar> free_fused_;
  // About 1.3 KB, used only with bounds: boxed, so that a plant's controllers stay dense.
  detail::Boxed<detail::ConstrainedSolver<Scalar>> constraints_;
  // What set_bounds() sets the constrained step up with again.
  Bounds<Scalar> bounds_;
  Scalar beta_ = Scalar(1);
  ConstraintHandling handling_ = ConstraintHandling::Exact;
  SolverOptions<Scalar> solver_;
  detail::OptionalBox<DeadPeers> dead_;
};

#ifndef DMPC_HEADER_ONLY
extern template class LocalController<double>;
extern template class LocalController<float>;
#endif

}  // namespace dmpc

#ifdef DMPC_HEADER_ONLY
#include "local_controller-inl.hpp"
#endif
