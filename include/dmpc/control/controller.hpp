// One interface for the three controllers: CMPC, traditional DMPC and CP-DMPC.
#pragma once

#include <dmpc/control/closed_loop_layout.hpp>
#include <dmpc/control/exchange.hpp>
#include <dmpc/control/local_controller.hpp>

#include <memory>
#include <string>
#include <vector>

namespace dmpc {

/// A controller of the whole plant, as the closed-loop simulation and the examples see it.
template <typename Scalar>
class Controller {
 public:
  virtual ~Controller() = default;

  /// Which of the three controllers this is.
  virtual Scheme scheme() const = 0;
  /// to_string(scheme()): "cmpc", "dmpc" or "cpdmpc".
  const char* name() const { return to_string(scheme()); }
  /// The model the controller was built on (validated).
  virtual const CoupledModel<Scalar>& model() const = 0;
  /// The tuning the controller was built with (validated).
  virtual const Tuning<Scalar>& tuning() const = 0;

  /// x_m(k-1) and u(k-1), stacked over subsystems; forgets all messages.
  virtual void reset(const Vector<Scalar>& x_prev, const Vector<Scalar>& u_prev) = 0;

  /// One sample, allocation-free: measured physical state x_m(k) (stacked), reference preview
  /// (n_y x Np, column l = r(k+l+1), rows stacked by subsystem), writes u(k) into `u`.
  /// A model with measured disturbances throws InvalidArgument("disturbance"): use the step
  /// that takes them.
  virtual void step(const Eigen::Ref<const Vector<Scalar>>& x,
                    const Eigen::Ref<const Matrix<Scalar>>& reference,
                    Eigen::Ref<Vector<Scalar>> u) = 0;
  /// The same with the measured disturbances w (rows stacked by subsystem,
  /// model().total_disturbances() of them): (n_w x 1), the measurement w(k) held over the
  /// horizon, or (n_w x Np), column l = w(k+l), a forecast whose column 0 is the measurement.
  /// A wrong size or a non-finite entry throws InvalidArgument("disturbance").
  virtual void step(const Eigen::Ref<const Vector<Scalar>>& x,
                    const Eigen::Ref<const Matrix<Scalar>>& reference,
                    const Eigen::Ref<const Matrix<Scalar>>& disturbance,
                    Eigen::Ref<Vector<Scalar>> u) = 0;

  /// A bound schedule: one Bounds per subsystem, new values for the kinds of bounds the
  /// tuning was built with, from the next step on (LocalController::set_bounds; CMPC stacks
  /// them as at construction). Offline work between steps (allocates). tuning() reports them.
  virtual void set_bounds(const std::vector<Bounds<Scalar>>& bounds) = 0;

  /// The messages broadcast in the last step, one per local controller (empty for CMPC).
  virtual const std::vector<Message<Scalar>>& last_messages() const = 0;
  /// How each local problem met its bounds in the last step (one entry for CMPC).
  const std::vector<StepReport<Scalar>>& last_reports() const { return reports_; }
  /// Numbers broadcast per sample, all controllers together (a broadcast counted once).
  virtual Index numbers_sent_per_sample() const = 0;

  /// The unconstrained linear closed loop z(k+1) = M z(k) of conventions section 4, in the
  /// controller's own extended state: z = [x ; information last broadcast], x the augmented
  /// state of eqs. (2)-(9). Dense: memory grows with the square of the state; for large
  /// plants use closed_loop_sparse().
  virtual Matrix<Scalar> closed_loop_matrix() const = 0;
  /// The same matrix, sparse: for DMPC and CP-DMPC its nonzeros grow with the number of
  /// couplings (each block row holds a subsystem, its neighbours and their messages).
  virtual SparseMatrix<Scalar> closed_loop_sparse() const = 0;
  /// The same loop with another plant in it: the controller's rows are unchanged, the plant's
  /// are the augmented model (eq. 7) of `plant`, which must have the controller's model's
  /// sizes (states, inputs and outputs of each subsystem; else InvalidArgument("plant")) but
  /// may have other blocks: the exact ZOH of a state-coupled plant with its fill-in
  /// (ZohPattern::Exact) against controllers built on the neighbour pattern, a perturbed model.
  virtual SparseMatrix<Scalar> closed_loop_sparse_on(const CoupledModel<Scalar>& plant) const = 0;
  /// Which entries of z are whose: dx_m,i(k), y_i(k) per subsystem and each sender's message
  /// m_j(k-1) (ClosedLoopLayout; DMPC and CP-DMPC [dx_0 ; y_0 ; ... ; m_0 ; m_1 ; ...], CMPC
  /// the merged [dx_0 ; dx_1 ; ... ; y_0 ; y_1 ; ...]). Its size() is closed_loop_matrix().rows();
  /// built in O(N + couplings), without the matrix.
  virtual ClosedLoopLayout closed_loop_layout() const = 0;

 protected:
  // Declared because the virtual destructor would otherwise suppress the implicit moves, and
  // a derived controller's move would copy reports_ (and could throw).
  Controller() = default;                                  ///< for the derived controllers
  Controller(const Controller&) = default;                 ///< copies the reports
  Controller(Controller&&) noexcept = default;             ///< moves the reports
  Controller& operator=(const Controller&) = default;      ///< copies the reports
  Controller& operator=(Controller&&) noexcept = default;  ///< moves the reports

  /// Filled by step(), returned by last_reports().
  std::vector<StepReport<Scalar>> reports_;
};

/// CMPC (eq. 10): one problem over all subsystems' moves, the sum of the local costs (11a).
template <typename Scalar>
class CentralizedMpc final : public Controller<Scalar> {
 public:
  /// Validates model, tuning and solver options, merges the subsystems into one
  /// (merge_subsystems, merge_tuning) and builds the law offline.
  CentralizedMpc(const CoupledModel<Scalar>& model, const Tuning<Scalar>& tuning,
                 const SolverOptions<Scalar>& solver = {}, const WorkLimits& limits = {});

  Scheme scheme() const override { return Scheme::Centralized; }
  const CoupledModel<Scalar>& model() const override { return model_; }
  const Tuning<Scalar>& tuning() const override { return tuning_; }
  void reset(const Vector<Scalar>& x_prev, const Vector<Scalar>& u_prev) override;
  void step(const Eigen::Ref<const Vector<Scalar>>& x,
            const Eigen::Ref<const Matrix<Scalar>>& reference,
            Eigen::Ref<Vector<Scalar>> u) override;
  void step(const Eigen::Ref<const Vector<Scalar>>& x,
            const Eigen::Ref<const Matrix<Scalar>>& reference,
            const Eigen::Ref<const Matrix<Scalar>>& disturbance,
            Eigen::Ref<Vector<Scalar>> u) override;
  void set_bounds(const std::vector<Bounds<Scalar>>& bounds) override;
  const std::vector<Message<Scalar>>& last_messages() const override { return none_; }
  Index numbers_sent_per_sample() const override { return 0; }
  Matrix<Scalar> closed_loop_matrix() const override;
  SparseMatrix<Scalar> closed_loop_sparse() const override;
  SparseMatrix<Scalar> closed_loop_sparse_on(const CoupledModel<Scalar>& plant) const override;
  /// z = [dx_m ; y] of the merged model: dx(i) at model().state_offset(i), y(i) at
  /// model().total_states() + model().output_offset(i); no messages.
  ClosedLoopLayout closed_loop_layout() const override;

  /// The controller on the merged model (state order [dx_m ; y] of the stacked plant).
  const LocalController<Scalar>& law() const { return law_; }
  /// Compute the whole plan over Nu online (only the first move is needed otherwise).
  void set_full_plan(bool on) { law_.set_full_plan(on); }

 private:
  CoupledModel<Scalar> model_;
  Tuning<Scalar> tuning_;
  LocalController<Scalar> law_;
  Inbox<Scalar> inbox_;
  std::vector<Message<Scalar>> none_;
};

/// DMPC or CP-DMPC: N local controllers exchanging one message each per sample. Without an
/// Exchange the messages go straight from each sender to its listeners in process (the
/// default, allocation-free, O(couplings) per sample); with one, every controller collects
/// from it and publishes to it (ZeroMQ, a lossy test exchange, ...).
template <typename Scalar>
class DistributedMpc final : public Controller<Scalar> {
 public:
  /// `options`: solver settings, the exchange (null: in-process direct delivery) and the
  /// number of threads that build the local controllers.
  DistributedMpc(const CoupledModel<Scalar>& model, const Tuning<Scalar>& tuning, Scheme scheme,
                 const ControllerOptions<Scalar>& options = {});
  /// A copy has its own arena (the controllers' online storage is laid out again).
  DistributedMpc(const DistributedMpc& other);
  DistributedMpc& operator=(const DistributedMpc&) = delete;
  ~DistributedMpc() override = default;
  /// Moves the controllers with their arena.
  DistributedMpc(DistributedMpc&&) noexcept = default;  // the arena moves with its storage
  /// Moves the controllers with their arena.
  DistributedMpc& operator=(DistributedMpc&&) noexcept = default;

  Scheme scheme() const override { return scheme_; }
  const CoupledModel<Scalar>& model() const override { return model_; }
  const Tuning<Scalar>& tuning() const override { return tuning_; }
  void reset(const Vector<Scalar>& x_prev, const Vector<Scalar>& u_prev) override;
  /// One sample of every local controller. In process, the whole plant is computed, then
  /// checked (a non-finite measurement or reference names "x[i]" or "reference[i]"), then
  /// committed: a bad input leaves every controller as it was.
  void step(const Eigen::Ref<const Vector<Scalar>>& x,
            const Eigen::Ref<const Matrix<Scalar>>& reference,
            Eigen::Ref<Vector<Scalar>> u) override;
  /// The same with the measured disturbances (see Controller::step).
  void step(const Eigen::Ref<const Vector<Scalar>>& x,
            const Eigen::Ref<const Matrix<Scalar>>& reference,
            const Eigen::Ref<const Matrix<Scalar>>& disturbance,
            Eigen::Ref<Vector<Scalar>> u) override;
  void set_bounds(const std::vector<Bounds<Scalar>>& bounds) override;
  const std::vector<Message<Scalar>>& last_messages() const override;
  Index numbers_sent_per_sample() const override;
  Matrix<Scalar> closed_loop_matrix() const override;
  SparseMatrix<Scalar> closed_loop_sparse() const override;
  SparseMatrix<Scalar> closed_loop_sparse_on(const CoupledModel<Scalar>& plant) const override;
  /// z = [dx_0 ; y_0 ; ... ; dx_N-1 ; y_N-1 ; m_0 ; ... ; m_N-1]: each subsystem's augmented
  /// state (eq. 3), then each controller's last message (message_size() numbers: DMPC the plan
  /// over Nu, CP-DMPC d_j; none when nobody listens), with its listeners.
  ClosedLoopLayout closed_loop_layout() const override;
  /// The unconstrained closed loop after the controllers in `silent` have died with the
  /// plant holding their inputs (du = 0) and nothing of them heard any more (their messages
  /// absent, as after Nu samples of loss). Nobody reads a dead controller's blocks, so they are
  /// left out of z, and so is the message of a survivor that only dead controllers listened
  /// to: what remains is the survivors' loop. The dead subsystems' own states follow it
  /// through eig(A_i) (check_failure_modes). No new gains are needed: each local cost (11a)
  /// covers only the subsystem's own outputs and moves, so a survivor's law with a peer's
  /// moves known is its own law with that peer's message term replaced by the known moves
  /// (zero for a held input). Empty `silent`: closed_loop_sparse(). Throws
  /// InvalidArgument("silent[k]") for an index out of range or named twice.
  SparseMatrix<Scalar> closed_loop_sparse(const std::vector<Index>& silent) const;

  /// Local controller i (throws std::out_of_range for a bad i).
  const LocalController<Scalar>& local(Index i) const { return locals_.at(static_cast<size_t>(i)); }
  /// The size of each controller's message, in controller order (what an Exchange is built
  /// with, e.g. InProcessExchange).
  std::vector<Index> message_sizes() const;

 private:
  void step_in_process(const Eigen::Ref<const Vector<Scalar>>& x,
                       const Eigen::Ref<const Matrix<Scalar>>& reference,
                       const Eigen::Ref<const Matrix<Scalar>>& disturbance,
                       Eigen::Ref<Vector<Scalar>> u);
  void step_exchange(const Eigen::Ref<const Vector<Scalar>>& x,
                     const Eigen::Ref<const Matrix<Scalar>>& reference,
                     const Eigen::Ref<const Matrix<Scalar>>& disturbance,
                     Eigen::Ref<Vector<Scalar>> u);

  void place_online_storage();
  // closed_loop_sparse(silent) with the plant rows of `plant` (null: the controllers' model).
  SparseMatrix<Scalar> closed_loop_impl(const std::vector<Index>& silent,
                                        const AugmentedModel<Scalar>* plant) const;

  // One in-process delivery: arena[to + r] = arena[from + r], r < size (a sender's decision
  // head into a listener's law input).
  struct Delivery {
    Index to, from, size;
  };

  CoupledModel<Scalar> model_;
  Tuning<Scalar> tuning_;
  Scheme scheme_;
  std::vector<LocalController<Scalar>> locals_;
  std::vector<Scalar> arena_;           // every controller's online block, in order
  Index arena_start_ = 0;               // first cache-line-aligned number of arena_
  std::vector<Index> placement_;        // where controller i's block starts (from arena_start_)
  std::vector<Delivery> deliveries_;    // in-process exchange, grouped by listener
  std::vector<Index> delivery_end_;     // deliveries of listener i end at delivery_end_[i]
  std::vector<Inbox<Scalar>> inboxes_;  // exchange path only
  mutable std::vector<Message<Scalar>> sent_;  // filled when last_messages() is asked
  std::shared_ptr<Exchange<Scalar>> exchange_;
  std::int64_t sample_ = 0;
};

/// Builds the controller of the given scheme (validating model, tuning and options).
template <typename Scalar>
std::unique_ptr<Controller<Scalar>> make_controller(const CoupledModel<Scalar>& model,
                                                    const Tuning<Scalar>& tuning, Scheme scheme,
                                                    const ControllerOptions<Scalar>& options = {});

// merge_subsystems, the merged one-subsystem model CMPC solves, is in the model layer.

/// The bounds of merge_subsystems' model: the subsystems' bounds stacked, a kind missing in one
/// subsystem -inf/+inf there, the strictest output penalties for all (`weights` give the sizes).
template <typename Scalar>
Bounds<Scalar> merge_bounds(const std::vector<Bounds<Scalar>>& bounds,
                            const std::vector<Weights<Scalar>>& weights);
/// The tuning of merge_subsystems' model: Q and R block-diagonal over the subsystems, the
/// bounds stacked.
template <typename Scalar>
Tuning<Scalar> merge_tuning(const Tuning<Scalar>& tuning);

#ifndef DMPC_HEADER_ONLY
extern template class CentralizedMpc<double>;
extern template class CentralizedMpc<float>;
extern template class DistributedMpc<double>;
extern template class DistributedMpc<float>;
extern template std::unique_ptr<Controller<double>> make_controller(
    const CoupledModel<double>&, const Tuning<double>&, Scheme, const ControllerOptions<double>&);
extern template std::unique_ptr<Controller<float>> make_controller(const CoupledModel<float>&,
                                                                   const Tuning<float>&, Scheme,
                                                                   const ControllerOptions<float>&);
extern template Bounds<double> merge_bounds(const std::vector<Bounds<double>>&,
                                            const std::vector<Weights<double>>&);
extern template Bounds<float> merge_bounds(const std::vector<Bounds<float>>&,
                                           const std::vector<Weights<float>>&);
extern template Tuning<double> merge_tuning(const Tuning<double>&);
extern template Tuning<float> merge_tuning(const Tuning<float>&);
#endif

}  // namespace dmpc

#ifdef DMPC_HEADER_ONLY
#include "controller-inl.hpp"
#endif
