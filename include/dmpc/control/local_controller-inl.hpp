// Control layer: one local controller, the unconstrained law of eq. (23) computed offline and
// its allocation-free online step (definitions of local_controller.hpp).
#pragma once

#include <dmpc/control/local_controller.hpp>
#include <dmpc/prediction/prediction.hpp>
#include <dmpc/prediction/responses.hpp>
#include <dmpc/solvers/riccati.hpp>

#include <Eigen/Cholesky>

#include <algorithm>
#include <cmath>
#include <cstdint>
#include <string>

#include "tuning-inl.hpp"  // detail::validate_shape, validate_weights, validate_beta

namespace dmpc {

namespace detail {

/// The parts of the tuning that belong to controller `id` (and its neighbours' beta); its
/// bounds are checked when the constrained step is set up.
template <typename Scalar>
void validate_local(const Tuning<Scalar>& tuning, const CoupledModel<Scalar>& model, Index id,
                    Scheme scheme) {
  validate_shape(tuning, model.subsystems(), scheme);
  validate_weights(tuning, model, id);
  if (scheme == Scheme::PlanningSet) {
    validate_beta(tuning, id);
    for (Index j : model.graph().in(id)) validate_beta(tuning, j);
  }
  validate_fallback(tuning, model, id);
  for (Index j : model.graph().in(id)) validate_fallback(tuning, model, j);
  if (model.state_coupled() && !tuning.fallbacks.empty())
    throw InvalidArgument("tuning.fallbacks",
                          "dead-peer fallbacks are for input-coupled plants only: a dead peer's "
                          "state still moves its neighbours, which a known input does not cover");
}

}  // namespace detail

template <typename Scalar>
LocalController<Scalar> LocalController<Scalar>::make(const CoupledModel<Scalar>& model, Index id,
                                                      const Tuning<Scalar>& tuning, Scheme scheme,
                                                      const SolverOptions<Scalar>& solver,
                                                      const WorkLimits& limits) {
  if (id < 0 || id >= model.subsystems())
    throw InvalidArgument("id", "is not a subsystem of the model");
  detail::require_discrete(model);
  if (scheme == Scheme::Centralized && model.subsystems() != 1)
    throw InvalidArgument("scheme", "a centralized law needs the merged one-subsystem model");
  detail::validate_local(tuning, model, id, scheme);
  detail::check_controller_work(model, tuning, scheme, id, limits);  // before any allocation
  const Index Np = tuning.horizon.prediction, Nu = tuning.horizon.control;
  const bool planning = scheme == Scheme::PlanningSet;
  const auto ui = static_cast<size_t>(id);

  LocalController c;
  c.id_ = id;
  c.scheme_ = scheme;
  c.horizon_ = tuning.horizon;
  const Matrix<Scalar>& Cm = model.subsystem(id).C;
  c.nx_ = Cm.cols();
  c.ny_ = Cm.rows();
  c.aug_ = augment(model, id);
  c.nu_ = model.inputs(id);
  c.neighbours_ = model.graph().in(id);
  c.listeners_ = model.graph().out(id);
  const auto& w = tuning.weights[ui];

  // Plan over Nu as a function of the decision: theta itself (DMPC), or E_i d_i (eq. 14e).
  auto plan_map_of = [&](Index j) -> Matrix<Scalar> {
    const Index nuj = model.inputs(j);
    if (planning) return planning_set_E<Scalar>(nuj, Nu, tuning.beta[static_cast<size_t>(j)]);
    return Matrix<Scalar>::Identity(Nu * nuj, Nu * nuj);
  };
  c.plan_map_ = plan_map_of(id);
  c.message_size_ = c.listeners_.empty() ? 0 : c.plan_map_.cols();

  // The tracked quantities z: the outputs over Np (11a) and, with a terminal cost, the last
  // predicted state against [0 ; r(k+Np)]; weighted by Wz = blkdiag(Qbar, P).
  const Index ny = c.outputs(), nxm = c.states();
  const bool terminal = tuning.terminal_cost == TerminalCost::Riccati;
  if (terminal)
    c.terminal_ = solve_dare<Scalar>(c.aug_.A, c.aug_.B, c.aug_.C.transpose() * w.Q * c.aug_.C,
                                     w.R);
  const Matrix<Scalar> Zown = detail::plan_response<Scalar>(c.aug_.A, c.aug_.C, c.aug_.B, Np, Nu,
                                                            terminal);
  const Matrix<Scalar> Zplan = Zown * c.plan_map_;  // Phi (eqs. 18, 21), plus the terminal rows
  c.phi_ = Zplan.topRows(Np * ny);

  // Hessian of (11a): Phi^T Qbar Phi + move penalty (eq. 21; conventions section 3).
  Matrix<Scalar> penalty;
  if (planning && tuning.move_penalty == MovePenalty::PaperPrinted) {
    penalty = w.R;
  } else {
    penalty = Matrix<Scalar>::Zero(c.plan_map_.cols(), c.plan_map_.cols());
    for (Index l = 0; l < Nu; ++l) {  // G^T diag_Nu(R) G, block row by block row
      const auto Gl = c.plan_map_.middleRows(l * c.nu_, c.nu_);
      penalty.noalias() += Gl.transpose() * w.R * Gl;
    }
  }
  const Matrix<Scalar> WZ = detail::weigh<Scalar>(Zplan, w.Q, c.terminal_, Np);
  c.hessian_.noalias() = Zplan.transpose() * WZ;
  c.hessian_ += penalty;
  Eigen::LLT<Matrix<Scalar>> llt(c.hessian_);
  if (llt.info() != Eigen::Success)
    throw NumericalError("the Hessian of subsystem " + std::to_string(id) +
                         " is not positive definite");
  // Kbar_i = H^-1 Phi^T Qbar (eq. 23), over all tracked quantities.
  const Matrix<Scalar> K = llt.solve(WZ.transpose());
  c.k_ref_ = K.leftCols(Np * ny);
  if (terminal) c.k_ref_.middleCols((Np - 1) * ny, ny) += K.middleCols(Np * ny + nxm, ny);
  const Matrix<Scalar> Sz = detail::state_response<Scalar>(c.aug_.A, c.aug_.C, Np, terminal);
  c.k_state_.noalias() = K * Sz;
  c.zero_gain_ = Matrix<Scalar>::Zero(c.k_ref_.rows(), 0);

  // Bounds (conventions section 5), set up once.
  c.beta_ = planning ? tuning.beta[ui] : Scalar(1);
  c.handling_ = tuning.constraint_handling;
  c.solver_ = solver;
  c.bounds_ = tuning.bounds.empty() ? Bounds<Scalar>{} : tuning.bounds[ui];
  c.constraints_->setup(c.constraint_data(c.bounds_), detail::indexed("bounds", id));
  c.constrained_ = c.constraints_->active();
  const bool free_output = c.constraints_->needs_free_output();
  if (free_output) c.free_state_ = Sz.topRows(Np * ny);

  // The state part of a broadcast (state coupling, issue 11 part 2): what subsystem j sends
  // after its plan when a listener's dynamics contain x_m,j.
  const bool trajectory = tuning.state_message == StateMessage::Trajectory;
  auto extra_rows_of = [&](Index j) {
    return detail::state_message_rows(model, j, tuning.state_message, Np);
  };
  c.extra_rows_ = c.listeners_.empty() ? 0 : extra_rows_of(id);
  if (c.extra_rows_ > 0) c.message_size_ += c.extra_rows_;
  // The own predicted dx_m,i(k+1..k+Np|k) = Sdx x_aug + Tdx (B_ii G theta + known sequences)
  // (eq. 14 with the output map [I 0] in place of C_i).
  Matrix<Scalar> Cdx = Matrix<Scalar>::Zero(nxm, c.aug_.A.rows());
  Cdx.leftCols(nxm).setIdentity();
  const bool own_trajectory = c.extra_rows_ > 0 && trajectory;
  if (own_trajectory) {
    c.extra_per_decision_ = detail::plan_response<Scalar>(c.aug_.A, Cdx, c.aug_.B, Np, Nu, false) *
                            c.plan_map_;
    // Subtracted in the law, as K_x is: extra = -extra_state_ x_aug - ...
    c.extra_state_ = c.extra_per_decision_ * c.k_state_ -
                     detail::state_response<Scalar>(c.aug_.A, Cdx, Np, false);
  } else if (c.extra_rows_ > 0) {  // StatePlusPlan: dx_m,i(k), the head of x_aug
    c.extra_state_ = -Cdx;
  }

  // Interaction prediction (eqs. 15-17, conventions section 3): a message of peer j that is
  // `age` samples old gives du_j(k+l) = [shift by (age - 1 + s)] * plan_map_j * m_j, with s = 1
  // for the shifted reading and s = 0 for the paper-literal CP-DMPC variant. Its state part
  // gives dx_m,j(k+l), l = 0..Np-1: the trajectory entries l + age - 1 (zero beyond Np), or the
  // roll-out of j's own dynamics from dx_m,j(k-age) under its plan, shifted the same way.
  const Index s = (planning && tuning.interaction == InteractionPrediction::PaperLiteral) ? 0 : 1;
  c.links_.resize(c.neighbours_.size());
  auto bit = c.aug_.couplings.begin();
  auto ait = c.aug_.state_couplings.begin();
  const Index zrows = Np * ny + (terminal ? c.aug_.A.rows() : 0);
  for (size_t k = 0; k < c.neighbours_.size(); ++k) {
    const Index j = c.neighbours_[k];
    auto& link = c.links_[k];
    link.peer = j;
    link.inputs = model.inputs(j);
    const Matrix<Scalar> Gj = plan_map_of(j);
    const Index plan_j = Gj.cols(), nxj = model.states(j);
    const Index extra_j = extra_rows_of(j);
    link.message_size = plan_j + extra_j;
    // Both block lists are sorted by `from`, as neighbours_ is.
    const Matrix<Scalar>* Bij = nullptr;
    const Matrix<Scalar>* Aij = nullptr;
    if (bit != c.aug_.couplings.end() && bit->from == j) Bij = &(bit++)->B;
    if (ait != c.aug_.state_couplings.end() && ait->from == j) Aij = &(ait++)->A;
    Matrix<Scalar> Zj, Dj, Zs, Ds, roll;
    if (Bij) {
      Zj = detail::plan_response<Scalar>(c.aug_.A, c.aug_.C, *Bij, Np, Nu, terminal);
      if (own_trajectory) Dj = detail::plan_response<Scalar>(c.aug_.A, Cdx, *Bij, Np, Nu, false);
    }
    if (Aij) {  // v(k+l) = A_ij,dx dx_m,j(k+l), l = 0..Np-1: a known sequence of Np terms
      const Matrix<Scalar> Adx = Aij->leftCols(nxj);
      Zs = detail::plan_response<Scalar>(c.aug_.A, c.aug_.C, Adx, Np, Np, terminal);
      if (own_trajectory) Ds = detail::plan_response<Scalar>(c.aug_.A, Cdx, Adx, Np, Np, false);
      if (!trajectory) {  // [plan_j ; dx_m,j] -> dx_m,j(t+1..t+Np) under j's own A, B
        const auto& sj = model.subsystem(j);
        const Matrix<Scalar> I = Matrix<Scalar>::Identity(nxj, nxj);
        roll.resize(Np * nxj, plan_j + nxj);
        roll.leftCols(plan_j) =
            detail::plan_response<Scalar>(sj.A, I, model.own_input(j), Np, Nu, false) * Gj;
        roll.rightCols(nxj) = detail::state_response<Scalar>(sj.A, I, Np, false);
      }
    }
    const Matrix<Scalar> KZ = Bij ? Matrix<Scalar>(K * Zj) : Matrix<Scalar>();
    // Input coupling only (the paper's case): the gains as products in this order, so that
    // every number of an input-coupled plant stays what it was.
    const bool input_only = Aij == nullptr && extra_j == 0 && !own_trajectory;
    for (Index age = 1; input_only && age <= Nu; ++age) {
      const Matrix<Scalar> P = plan_shift<Scalar>(model.inputs(j), Nu, age - 1 + s) * Gj;
      link.gain_by_age.push_back(KZ * P);
      if (free_output) link.free_by_age.push_back(Zj.topRows(Np * ny) * P);
    }
    for (Index age = 1; !input_only && age <= Nu; ++age) {
      Matrix<Scalar> Mz = Matrix<Scalar>::Zero(zrows, link.message_size);
      Matrix<Scalar> Md;
      if (own_trajectory) Md.setZero(Np * nxm, link.message_size);
      if (Bij) {
        const Matrix<Scalar> P = plan_shift<Scalar>(model.inputs(j), Nu, age - 1 + s) * Gj;
        Mz.leftCols(plan_j).noalias() += Zj * P;
        if (own_trajectory) Md.leftCols(plan_j).noalias() += Dj * P;
      }
      if (Aij) {
        const Matrix<Scalar> Sh = plan_shift<Scalar>(nxj, Np, age - 1);
        if (trajectory) {
          if (extra_j != Np * nxj)
            throw NumericalError("state message of peer " + std::to_string(j) + " has " +
                                 std::to_string(extra_j) + " numbers, not Np n_x");
          Mz.rightCols(extra_j).noalias() += Zs * Sh;
          if (own_trajectory) Md.rightCols(extra_j).noalias() += Ds * Sh;
        } else {
          const Matrix<Scalar> ShR = Sh * roll;
          Mz.noalias() += Zs * ShR;
          if (own_trajectory) Md.noalias() += Ds * ShR;
        }
      }
      const Matrix<Scalar> gain = K * Mz;
      if (own_trajectory) link.extra_by_age.push_back(c.extra_per_decision_ * gain - Md);
      link.gain_by_age.push_back(gain);
      if (free_output) link.free_by_age.push_back(Mz.topRows(Np * ny));
    }
    // A dead peer whose fallback moves is a known input du_j(k..k+Nu-1): the gain of its raw
    // moves, offline (issue 13, part 4).
    if (!tuning.fallbacks.empty() && !tuning.fallbacks[static_cast<size_t>(j)].holds()) {
      if (!Bij)
        throw NumericalError("peer " + std::to_string(j) + " has a moving fallback but no input " +
                             "coupling to subsystem " + std::to_string(id));
      auto& d = c.dead_peers();
      d.fallback[k] = tuning.fallbacks[static_cast<size_t>(j)];
      d.gain[k] = KZ;
      if (free_output) d.free[k] = Zj.topRows(Np * ny);
    }
    link.held.sender = j;
    link.held.payload.setZero(link.message_size);
  }

  // The measured disturbance (issue 11): the law's input holds [w(k-1); w(k); ...;
  // w(k+Np-1)], whose differences dw(k+l) = w(k+l) - w(k+l-1) enter the augmented model
  // through F_i = [F_m ; C_m F_m], a known sequence as the neighbours' moves are.
  c.nw_ = model.disturbances(id);
  Matrix<Scalar> k_dist, extra_dist, free_dist;
  if (c.nw_ > 0) {
    const Index nw = c.nw_;
    Matrix<Scalar> D = Matrix<Scalar>::Zero(Np * nw, (Np + 1) * nw);  // differences
    for (Index l = 0; l < Np; ++l) {
      D.block(l * nw, l * nw, nw, nw) = -Matrix<Scalar>::Identity(nw, nw);
      D.block(l * nw, (l + 1) * nw, nw, nw).setIdentity();
    }
    const Matrix<Scalar> Zw =
        detail::plan_response<Scalar>(c.aug_.A, c.aug_.C, c.aug_.F, Np, Np, terminal) * D;
    k_dist = K * Zw;  // subtracted, as K_x is
    if (own_trajectory)
      extra_dist = c.extra_per_decision_ * k_dist -
                   detail::plan_response<Scalar>(c.aug_.A, Cdx, c.aug_.F, Np, Np, false) * D;
    if (free_output) free_dist = Zw.topRows(Np * ny);
  }
  const Index nwseg = c.nw_ > 0 ? (Np + 1) * c.nw_ : 0;

  // Fuse the law into one matrix over [Y^d; x_aug; W; fresh messages] (one product online),
  // and lay out everything the online step touches in one block.
  const Index nref = c.k_ref_.cols(), nx_aug = c.k_state_.cols();
  c.dist_offset_ = nref + nx_aug;
  Index cols = nref + nx_aug + nwseg;
  for (auto& link : c.links_) {
    link.offset = cols;
    cols += link.message_size;
  }
  c.state_offset_ = nref;
  c.cols_ = cols;
  c.theta_rows_ = c.k_ref_.rows();
  const Index law_rows = c.theta_rows_ + c.extra_rows_;
  // Each part starts aligned as Eigen's own heap blocks do, packed, so that a step touches
  // few cache lines.
  auto& L = c.layout_;
  auto after = [](Index start, Index n) { return detail::online_round_up<Scalar>(start + n); };
  L.input = 0;
  L.fused = after(L.input, cols);
  L.theta = after(L.fused, law_rows * cols);
  L.x_prev = after(L.theta, law_rows);
  L.C = after(L.x_prev, c.nx_);
  L.u = after(L.C, c.ny_ * c.nx_);
  L.last = after(L.u, c.nu_);
  L.w_prev = after(L.last, std::max(c.nu_, c.message_size_));
  L.size = after(L.w_prev, c.nw_);
  c.online_ = detail::OnlineStorage<Scalar>(L.size);
  Eigen::Map<RowMajorMatrix> fused_all(c.online_.data() + L.fused, law_rows, cols);
  auto fused = fused_all.topRows(c.theta_rows_);
  fused.leftCols(nref) = c.k_ref_;
  fused.middleCols(nref, nx_aug) = -c.k_state_;
  if (nwseg > 0) fused.middleCols(c.dist_offset_, nwseg) = -k_dist;
  if (c.extra_rows_ > 0) {  // the state part of the message: more rows of the same product
    auto fx = fused_all.bottomRows(c.extra_rows_);
    fx.setZero();
    if (own_trajectory) fx.leftCols(nref).noalias() = c.extra_per_decision_ * c.k_ref_;
    fx.middleCols(nref, nx_aug) = -c.extra_state_;
    if (nwseg > 0 && own_trajectory) fx.middleCols(c.dist_offset_, nwseg) = -extra_dist;
    for (auto& link : c.links_)
      if (!link.extra_by_age.empty())
        fx.middleCols(link.offset, link.message_size) = -link.extra_by_age[0];
    if (own_trajectory && c.constrained_) c.unconstrained_theta_.setZero(c.theta_rows_);
  }
  if (free_output) {
    c.free_fused_.setZero(Np * ny, cols - nref);
    c.free_fused_.leftCols(nx_aug) = c.free_state_;
    if (nwseg > 0) c.free_fused_.middleCols(nx_aug, nwseg) = free_dist;
  }
  for (auto& link : c.links_) {
    fused.middleCols(link.offset, link.message_size) = -link.gain_by_age[0];
    if (free_output)
      c.free_fused_.middleCols(link.offset - nref, link.message_size) = link.free_by_age[0];
  }
  Eigen::Map<Matrix<Scalar>>(c.online_.data() + L.C, c.ny_, c.nx_) = Cm;

  // Preallocate the online workspace.
  c.y_free_.setZero(free_output ? Np * ny : 0);
  c.out_.du.setZero(c.nu_);
  c.out_.u.setZero(c.nu_);
  c.out_.message.sender = id;
  c.out_.message.payload.setZero(c.message_size_);
  return c;
}

template <typename Scalar>
detail::ConstraintData<Scalar> LocalController<Scalar>::constraint_data(
    const Bounds<Scalar>& bounds) const {
  detail::ConstraintData<Scalar> cd;
  cd.planning_set = scheme_ == Scheme::PlanningSet;
  cd.nu = nu_;
  cd.ny = ny_;
  cd.Np = horizon_.prediction;
  cd.Nu = horizon_.control;
  cd.beta = beta_;
  cd.plan_map = plan_map_;
  cd.output_map = phi_;
  cd.hessian = hessian_;
  cd.bounds = bounds;
  cd.handling = handling_;
  cd.solver = solver_;
  return cd;
}

template <typename Scalar>
void LocalController<Scalar>::set_bounds(const Bounds<Scalar>& bounds) {
  const std::string field = detail::indexed("bounds", id_);
  detail::require_same_kinds(bounds_, bounds, id_);
  // New values of the same kinds: the solver takes them in place (its factors kept) unless
  // the quadratic output penalty changed, which needs a new set-up.
  if (constraints_->update_bounds(bounds, field)) {
    bounds_ = bounds;
    return;
  }
  // A new solver, set up as at construction (checked first: a bad schedule changes nothing).
  detail::Boxed<detail::ConstrainedSolver<Scalar>> next;
  next->setup(constraint_data(bounds), field);
  if (next->path() != constraints_->path())
    throw NumericalError("set_bounds: the constrained path changed from " +
                         std::string(detail::to_string(constraints_->path())) + " to " +
                         detail::to_string(next->path()));
  constraints_ = std::move(next);
  bounds_ = bounds;
}

template <typename Scalar>
Index LocalController<Scalar>::slot_of(Index j) const {
  auto it = std::lower_bound(neighbours_.begin(), neighbours_.end(), j);
  return (it != neighbours_.end() && *it == j) ? static_cast<Index>(it - neighbours_.begin()) : -1;
}

template <typename Scalar>
Inbox<Scalar> LocalController<Scalar>::make_inbox() const {
  Inbox<Scalar> inbox(links_.size());
  for (size_t k = 0; k < links_.size(); ++k) {
    inbox[k].sender = links_[k].peer;
    inbox[k].payload.setZero(links_[k].message_size);
  }
  return inbox;
}

template <typename Scalar>
const Matrix<Scalar>& LocalController<Scalar>::peer_gain(Index j, Index age) const {
  const Index k = slot_of(j);
  if (k < 0 || age < 1 || age > horizon_.control) return zero_gain_;
  return links_[static_cast<size_t>(k)].gain_by_age[static_cast<size_t>(age - 1)];
}

template <typename Scalar>
Matrix<Scalar> LocalController<Scalar>::message_state_gain() const {
  Matrix<Scalar> G(theta_rows_ + extra_rows_, k_state_.cols());
  G.topRows(theta_rows_) = k_state_;
  if (extra_rows_ > 0) G.bottomRows(extra_rows_) = extra_state_;
  return G;
}

template <typename Scalar>
Matrix<Scalar> LocalController<Scalar>::message_reference_gain() const {
  Matrix<Scalar> G = Matrix<Scalar>::Zero(theta_rows_ + extra_rows_, k_ref_.cols());
  G.topRows(theta_rows_) = k_ref_;
  // The fused law's state-part rows on Y^d (Trajectory only; see make).
  if (extra_rows_ > 0 && extra_per_decision_.size() > 0)
    G.bottomRows(extra_rows_).noalias() = extra_per_decision_ * k_ref_;
  return G;
}

template <typename Scalar>
Matrix<Scalar> LocalController<Scalar>::message_peer_gain(Index j, Index age) const {
  const Index k = slot_of(j);
  if (k < 0 || age < 1 || age > horizon_.control)
    return Matrix<Scalar>::Zero(theta_rows_ + extra_rows_,
                                k < 0 ? 0 : links_[static_cast<size_t>(k)].message_size);
  const auto& link = links_[static_cast<size_t>(k)];
  Matrix<Scalar> G = Matrix<Scalar>::Zero(theta_rows_ + extra_rows_, link.message_size);
  G.topRows(theta_rows_) = link.gain_by_age[static_cast<size_t>(age - 1)];
  if (!link.extra_by_age.empty())
    G.bottomRows(extra_rows_) = link.extra_by_age[static_cast<size_t>(age - 1)];
  return G;
}

template <typename Scalar>
void LocalController<Scalar>::reset(const Vector<Scalar>& x_prev, const Vector<Scalar>& u_prev) {
  detail::require_size(x_prev, states(), 1, "x_prev");
  detail::require_size(u_prev, inputs(), 1, "u_prev");
  detail::require_finite(x_prev, "x_prev");
  detail::require_finite(u_prev, "u_prev");
  last_step();  // bring out_ up to date before the state changes
  this->x_prev() = x_prev;
  applied() = u_prev;
  out_.u = u_prev;
  have_prev_ = true;
  // The sample counter keeps running, so messages from before the reset are never used.
  reset_sample_ = sample_;
  have_w_prev_ = false;
  constraints_->reset();  // no warm start from before the reset
  for (auto& link : links_) {
    link.held.sample = -1;
    link.held.payload.setZero();
    input().segment(link.offset, link.message_size).setZero();
  }
}

template <typename Scalar>
void LocalController<Scalar>::reset(const Vector<Scalar>& x_prev, const Vector<Scalar>& u_prev,
                                    const Vector<Scalar>& w_prev) {
  detail::require_size(w_prev, nw_, 1, "w_prev");
  detail::require_finite(w_prev, "w_prev");
  reset(x_prev, u_prev);
  Eigen::Map<Vector<Scalar>>(online_.data() + layout_.w_prev, nw_) = w_prev;
  have_w_prev_ = nw_ > 0;
}

template <typename Scalar>
void LocalController<Scalar>::absorb(const Inbox<Scalar>& inbox) {
  if (inbox.size() != links_.size())
    throw InvalidArgument("inbox", "must have one slot per neighbour (" +
                                       std::to_string(links_.size()) + "), has " +
                                       std::to_string(inbox.size()));
  // Check every slot first, so that a bad message leaves the controller as it was.
  for (size_t k = 0; k < inbox.size(); ++k) {
    const auto& link = links_[k];
    const auto& m = inbox[k];
    // Only messages of earlier samples, newer than the one held, are used (noniterative).
    if (m.sample < reset_sample_ || m.sample >= sample_ || m.sample <= link.held.sample) continue;
    detail::check_inbox_message(m, static_cast<Index>(k), link.peer, link.message_size);
  }
  for (size_t k = 0; k < inbox.size(); ++k) {
    auto& link = links_[k];
    const auto& m = inbox[k];
    if (m.sample < reset_sample_ || m.sample >= sample_ || m.sample <= link.held.sample) continue;
    link.held.sample = m.sample;
    link.held.payload = m.payload;
  }
}

template <typename Scalar>
typename LocalController<Scalar>::DeadPeers& LocalController<Scalar>::dead_peers() {
  if (dead_) return *dead_;
  auto& d = dead_.emplace();
  const size_t n = links_.size();
  d.dead.assign(n, 0);
  d.fallback.resize(n);
  d.gain.resize(n);
  d.free.resize(n);
  d.moves.resize(n);
  for (size_t k = 0; k < n; ++k)
    d.moves[k].setZero(horizon_.control * neighbour_inputs(static_cast<Index>(k)));
  return d;
}

template <typename Scalar>
void LocalController<Scalar>::declare_dead(Index j,
                                           const Eigen::Ref<const Vector<Scalar>>& applied) {
  const auto k = static_cast<size_t>(neighbour_slot(j));
  auto& d = dead_peers();
  detail::require_length(applied.size(), neighbour_inputs(static_cast<Index>(k)), "applied");
  detail::require_finite(applied, "applied");
  if (!d.fallback[k].holds()) d.fallback[k].known_moves(applied, horizon_.control, d.moves[k]);
  mark_dead(k);
}

template <typename Scalar>
void LocalController<Scalar>::declare_dead(Index j) {
  const auto k = static_cast<size_t>(neighbour_slot(j));
  if (fallback_moves(j))
    throw InvalidArgument("applied", "peer " + std::to_string(j) +
                                         "'s fallback moves: give the input applied to it");
  dead_peers();  // allocates on the first call only
  mark_dead(k);
}

template <typename Scalar>
Index LocalController<Scalar>::neighbour_slot(Index j) const {
  const Index k = slot_of(j);
  if (k < 0)
    throw InvalidArgument("j", "controller " + std::to_string(id_) + " does not listen to " +
                                   std::to_string(j));
  return k;
}

template <typename Scalar>
void LocalController<Scalar>::mark_dead(size_t k) {
  auto& d = *dead_;
  if (d.dead[k]) return;
  d.dead[k] = 1;
  ++d.count;
  auto& link = links_[k];  // what it sent before its death is not used again
  link.held.sample = -1;
  link.held.payload.setZero();
  input().segment(link.offset, link.message_size).setZero();
}

template <typename Scalar>
void LocalController<Scalar>::declare_alive(Index j) {
  const Index k = neighbour_slot(j);
  if (!link_dead(static_cast<size_t>(k))) return;
  dead_->dead[static_cast<size_t>(k)] = 0;
  --dead_->count;
}

template <typename Scalar>
bool LocalController<Scalar>::is_dead(Index j) const {
  const Index k = slot_of(j);
  return k >= 0 && link_dead(static_cast<size_t>(k));
}

template <typename Scalar>
bool LocalController<Scalar>::fallback_moves(Index j) const {
  const Index k = slot_of(j);
  return k >= 0 && dead_ && !dead_->fallback[static_cast<size_t>(k)].holds();
}

template <typename Scalar>
void LocalController<Scalar>::load_held_messages() {
  for (size_t k = 0; k < links_.size(); ++k) {
    auto& link = links_[k];
    const bool fresh = link.held.sample >= 0 && sample_ - link.held.sample == 1 && !link_dead(k);
    if (fresh)
      input().segment(link.offset, link.message_size) = link.held.payload;
    else
      input().segment(link.offset, link.message_size).setZero();
  }
}

template <typename Scalar>
bool LocalController<Scalar>::compute(const Eigen::Ref<const Vector<Scalar>>& x,
                                      const Eigen::Ref<const Matrix<Scalar>>& reference) {
  detail::require_no_disturbance_argument(nw_, id_);
  detail::require_length(x.size(), states(), "x");
  detail::require_size(reference, outputs(), horizon_.prediction, "reference");
  return compute(x.data(), reference.data(), reference.outerStride());
}

template <typename Scalar>
bool LocalController<Scalar>::compute(const Eigen::Ref<const Vector<Scalar>>& x,
                                      const Eigen::Ref<const Matrix<Scalar>>& reference,
                                      const Eigen::Ref<const Matrix<Scalar>>& disturbance) {
  detail::require_length(x.size(), states(), "x");
  detail::require_size(reference, outputs(), horizon_.prediction, "reference");
  detail::check_disturbance_argument<Scalar>(nw_, horizon_.prediction, disturbance);
  return compute(x.data(), reference.data(), reference.outerStride(), disturbance.data(),
                 disturbance.outerStride(), disturbance.cols());
}

template <typename Scalar>
bool LocalController<Scalar>::compute(const Scalar* x, const Scalar* reference,
                                      Index reference_stride, const Scalar* disturbance,
                                      Index disturbance_stride, Index disturbance_cols) {
  return compute_in_place(x, reference, reference_stride, disturbance, disturbance_stride,
                          disturbance_cols);
}

template <typename Scalar>
void LocalController<Scalar>::load_disturbance(const Scalar* w, Index stride, Index cols) {
  // [w(k-1); w(k); w(k+1); ...; w(k+Np-1)]: a measurement alone is held over the horizon.
  Scalar* in = online_.data() + layout_.input + dist_offset_;
  const Scalar* prev = online_.data() + layout_.w_prev;
  const Index nw = nw_, Np = horizon_.prediction;
  for (Index r = 0; r < nw; ++r) in[r] = have_w_prev_ ? prev[r] : w[r];
  for (Index l = 0; l < Np; ++l) {
    const Scalar* col = w + std::min(l, cols - 1) * stride;
    for (Index r = 0; r < nw; ++r) in[(l + 1) * nw + r] = col[r];
  }
}

template <typename Scalar>
DMPC_ALWAYS_INLINE bool LocalController<Scalar>::compute_in_place(
    const Scalar* x, const Scalar* reference, Index reference_stride, const Scalar* disturbance,
    Index disturbance_stride, Index disturbance_cols) {
  // Plain loops over contiguous storage: at these sizes (a few states, one output, a few
  // dozen gains) Eigen's dynamic-size kernels cost more in dispatch than in arithmetic.
  const Index n = nx_, ny = ny_, Np = horizon_.prediction;
  Scalar* __restrict in = online_.data() + layout_.input;
  // A column-major (ny x Np) reference is Y^d (eq. 23).
  if (ny == 1) {
    for (Index c = 0; c < Np; ++c) in[c] = reference[c * reference_stride];
  } else {
    for (Index c = 0; c < Np; ++c)
      for (Index r = 0; r < ny; ++r) in[c * ny + r] = reference[c * reference_stride + r];
  }
  // x_aug = [x - x_prev ; C x] (eqs. 3, 5, 1b), straight into the law's input vector.
  Scalar* const block = online_.data();
  Scalar* __restrict xa = in + state_offset_;
  const Scalar* __restrict xp = block + layout_.x_prev;
  if (have_prev_)
    for (Index r = 0; r < n; ++r) xa[r] = x[r] - xp[r];
  else
    for (Index r = 0; r < n; ++r) xa[r] = Scalar(0);
  const Scalar* __restrict Cm = block + layout_.C;
  for (Index r = 0; r < ny; ++r) {
    Scalar y = Scalar(0);
    for (Index c = 0; c < n; ++c) y += Cm[c * ny + r] * x[c];
    xa[n + r] = y;
  }
  if (nw_ > 0) load_disturbance(disturbance, disturbance_stride, disturbance_cols);
  return compute_from_input(false);
}

template <typename Scalar>
DMPC_ALWAYS_INLINE bool LocalController<Scalar>::compute_from_input(bool exchange_path) {
  // eq. (23): theta = Kbar (Y^d - Cbar S x - Cbar T W), in one product. A controller that
  // broadcasts nothing (CMPC) needs only the applied move, unless bounds make the plan matter.
  const bool constrained = constrained_;
  rows_ = (message_size_ > 0 || full_plan_ || constrained) ? theta_rows_ : nu_;
  // The state part of the message (state coupling) follows the decision rows; it exists only
  // when somebody listens, and then rows_ is the whole decision.
  const Index law_rows = rows_ + extra_rows_;
  Scalar* const block = online_.data();
  const Eigen::Map<const Vector<Scalar>> in(block + layout_.input, cols_);
  const Eigen::Map<const RowMajorMatrix> K(block + layout_.fused, theta_rows_ + extra_rows_, cols_);
  Scalar* __restrict th = block + layout_.theta;
  if (law_rows <= 8) {  // a few rows: one contiguous dot product each beats the GEMV dispatch
    for (Index r = 0; r < law_rows; ++r) th[r] = K.row(r).dot(in.transpose());
  } else {
    Eigen::Map<Vector<Scalar>>(th, law_rows).noalias() = K.topRows(law_rows) * in;
  }
  auto theta_rows = theta().head(rows_);
  if (exchange_path) {
    // Messages older than one sample (lost or late): the peer's plan shifted by their age.
    for (size_t k = 0; k < links_.size(); ++k) {
      const auto& link = links_[k];
      if (link.held.sample < 0 || link_dead(k)) continue;
      const std::int64_t age = sample_ - link.held.sample;
      if (age <= 1 || age > horizon_.control) continue;  // fresh (done) or expired
      theta_rows.noalias() -= link.gain_by_age[static_cast<size_t>(age - 1)].topRows(rows_) *
                              link.held.payload;
      if (!link.extra_by_age.empty())
        extra().noalias() -= link.extra_by_age[static_cast<size_t>(age - 1)] * link.held.payload;
    }
    // Dead peers whose fallback moves: their known moves (issue 13, part 4).
    if (dead_ && dead_->count > 0)
      for (size_t k = 0; k < links_.size(); ++k)
        if (dead_->dead[k] && dead_->gain[k].size() > 0)
          theta_rows.noalias() -= dead_->gain[k].topRows(rows_) * dead_->moves[k];
  }
  // Every input entry meets every decision entry in a product (even a zero gain: 0 * NaN and
  // 0 * inf are NaN), so a finite decision proves finite inputs.
  bool finite = true;
  for (Index r = 0; r < law_rows; ++r) finite &= std::isfinite(th[r]);
  if (!finite) return false;
  if (constrained) {
    auto input_vector = input();
    if (constraints_->needs_free_output()) {  // outputs over Np with no own moves (eqs. 18-19)
      y_free_.noalias() = free_fused_ * input_vector.tail(cols_ - state_offset_);
      if (exchange_path)
        for (size_t k = 0; k < links_.size(); ++k) {
          const auto& link = links_[k];
          if (link_dead(k)) {
            if (dead_->free[k].size() > 0) y_free_.noalias() += dead_->free[k] * dead_->moves[k];
            continue;
          }
          if (link.held.sample < 0) continue;
          const std::int64_t age = sample_ - link.held.sample;
          if (age <= 1 || age > horizon_.control) continue;
          y_free_.noalias() += link.free_by_age[static_cast<size_t>(age - 1)] * link.held.payload;
        }
    }
    const bool follow = extra_per_decision_.size() > 0;
    if (follow) unconstrained_theta_ = theta();
    out_.report = constraints_->solve(theta(), applied(), y_free_);
    if (!theta().allFinite()) return false;
    // The predicted trajectory sent follows the decision actually taken.
    if (follow) {
      unconstrained_theta_ = theta() - unconstrained_theta_;
      extra().noalias() += extra_per_decision_ * unconstrained_theta_;
    }
  }
  return true;
}

template <typename Scalar>
void LocalController<Scalar>::diagnose(const Eigen::Ref<const Vector<Scalar>>& x,
                                       const Eigen::Ref<const Matrix<Scalar>>& reference,
                                       const char* x_field, const char* reference_field) const {
  for (Index r = 0; r < x.size(); ++r)
    if (!std::isfinite(static_cast<double>(x(r))))
      throw InvalidArgument(x_field, "entry " + std::to_string(r) + " is not finite");
  for (Index c = 0; c < reference.cols(); ++c)
    for (Index r = 0; r < reference.rows(); ++r)
      if (!std::isfinite(static_cast<double>(reference(r, c))))
        throw InvalidArgument(reference_field, "entry (" + std::to_string(r) + ", " +
                                                   std::to_string(c) + ") is not finite");
  throw NumericalError("controller " + std::to_string(id_) +
                       ": the decision is not finite although its inputs are (overflow)");
}

template <typename Scalar>
void LocalController<Scalar>::commit(const Scalar* x) {
  commit_in_place(x);
}

template <typename Scalar>
DMPC_ALWAYS_INLINE void LocalController<Scalar>::commit_in_place(const Scalar* x) {
  Scalar* xp = online_.data() + layout_.x_prev;
  for (Index r = 0; r < nx_; ++r) xp[r] = x[r];
  have_prev_ = true;
  finish();
}

template <typename Scalar>
const LocalStep<Scalar>& LocalController<Scalar>::step(
    const Eigen::Ref<const Vector<Scalar>>& x, const Eigen::Ref<const Matrix<Scalar>>& reference,
    const Inbox<Scalar>& inbox) {
  detail::require_no_disturbance_argument(nw_, id_);
  return step(x, reference, Matrix<Scalar>(), inbox);
}

template <typename Scalar>
const LocalStep<Scalar>& LocalController<Scalar>::step(
    const Eigen::Ref<const Vector<Scalar>>& x, const Eigen::Ref<const Matrix<Scalar>>& reference,
    const Eigen::Ref<const Matrix<Scalar>>& disturbance, const Inbox<Scalar>& inbox) {
  if (nw_ > 0) detail::check_disturbance_argument<Scalar>(nw_, horizon_.prediction, disturbance);
  detail::require_length(x.size(), states(), "x");
  detail::require_size(reference, outputs(), horizon_.prediction, "reference");
  absorb(inbox);
  load_held_messages();
  auto in = input();
  if (have_prev_)
    in.segment(state_offset_, nx_) = x - x_prev();
  else
    in.segment(state_offset_, nx_).setZero();
  in.segment(state_offset_ + nx_, ny_).noalias() = output_matrix() * x;
  Eigen::Map<Matrix<Scalar>>(in.data(), ny_, horizon_.prediction) = reference;
  if (nw_ > 0) load_disturbance(disturbance.data(), disturbance.outerStride(), disturbance.cols());
  if (!compute_from_input(true)) diagnose(x, reference, "x", "reference");
  commit(x.data());
  return last_step();
}

template <typename Scalar>
const LocalStep<Scalar>& LocalController<Scalar>::step_augmented(
    const Eigen::Ref<const Vector<Scalar>>& x_aug,
    const Eigen::Ref<const Matrix<Scalar>>& reference, const Inbox<Scalar>& inbox) {
  detail::require_no_disturbance_argument(nw_, id_);
  return step_augmented(x_aug, reference, Matrix<Scalar>(), inbox);
}

template <typename Scalar>
const LocalStep<Scalar>& LocalController<Scalar>::step_augmented(
    const Eigen::Ref<const Vector<Scalar>>& x_aug,
    const Eigen::Ref<const Matrix<Scalar>>& reference,
    const Eigen::Ref<const Matrix<Scalar>>& disturbance, const Inbox<Scalar>& inbox) {
  if (nw_ > 0) detail::check_disturbance_argument<Scalar>(nw_, horizon_.prediction, disturbance);
  detail::require_length(x_aug.size(), aug_.A.rows(), "x_aug");
  detail::require_size(reference, outputs(), horizon_.prediction, "reference");
  absorb(inbox);
  load_held_messages();
  auto in = input();
  in.segment(state_offset_, x_aug.size()) = x_aug;
  Eigen::Map<Matrix<Scalar>>(in.data(), outputs(), horizon_.prediction) = reference;
  if (nw_ > 0) load_disturbance(disturbance.data(), disturbance.outerStride(), disturbance.cols());
  if (!compute_from_input(true)) diagnose(x_aug, reference, "x_aug", "reference");
  finish();
  return last_step();
}

template <typename Scalar>
void LocalController<Scalar>::finish() {
  // Only the online block changes; out_ is filled from it when asked for (last_step()).
  Scalar* const block = online_.data();
  const Scalar* th = block + layout_.theta;
  Scalar* u = block + layout_.u;
  Scalar* last = block + layout_.last;
  for (Index r = 0; r < nu_; ++r) u[r] += th[r];  // eq. (4)
  const Index kept = std::max(nu_, message_size_);
  for (Index r = 0; r < kept; ++r) last[r] = th[r];
  if (nw_ > 0) {  // w_i(k) is w_i(k-1) of the next step
    const Scalar* wk = block + layout_.input + dist_offset_ + nw_;
    Scalar* wp = block + layout_.w_prev;
    for (Index r = 0; r < nw_; ++r) wp[r] = wk[r];
    have_w_prev_ = true;
  }
  out_stale_ = true;
  ++sample_;
}

template <typename Scalar>
void LocalController<Scalar>::refresh_last_step() const {
  const Scalar* const block = online_.data();
  const Scalar* last = block + layout_.last;
  for (Index r = 0; r < nu_; ++r) {
    out_.du(r) = last[r];
    out_.u(r) = block[layout_.u + r];
  }
  out_.message.sample = sample_ - 1;
  for (Index r = 0; r < message_size_; ++r) out_.message.payload(r) = last[r];
  out_stale_ = false;
}

}  // namespace dmpc
