// Control layer: tuning validation, the local law (eq. 23) and the three controllers.
#include <dmpc/control/controller.hpp>
#include <dmpc/prediction/prediction.hpp>
#include <dmpc/solvers/riccati.hpp>

#include <Eigen/Cholesky>
#include <Eigen/Eigenvalues>

#include <algorithm>
#include <cstdint>
#include <exception>
#include <limits>
#include <thread>

namespace dmpc {

// ---------------------------------------------------------------------------- tuning
Horizon Horizon::make(Index prediction, Index control) {
  if (control < 1) throw InvalidArgument("horizon.control", "Nu must be >= 1");
  if (prediction < control) throw InvalidArgument("horizon.prediction", "Np must be >= Nu");
  return Horizon{prediction, control};
}

namespace {
template <typename Scalar>
Scalar symmetry_tolerance() {
  return Scalar(std::is_same<Scalar, float>::value ? 1e-5 : 1e-10);
}

template <typename Scalar>
void require_symmetric(const Matrix<Scalar>& M, const std::string& field) {
  if (M.rows() < 1 || M.rows() != M.cols())
    throw InvalidArgument(field, "must be square and non-empty, has size " +
                                     detail::dims(M.rows(), M.cols()));
  detail::require_finite(M, field);
  const Scalar scale = std::max(Scalar(1), M.cwiseAbs().maxCoeff());
  if ((M - M.transpose()).cwiseAbs().maxCoeff() > symmetry_tolerance<Scalar>() * scale)
    throw InvalidArgument(field, "is not symmetric");
}
}  // namespace

template <typename Scalar>
Weights<Scalar> Weights<Scalar>::make(Matrix<Scalar> Q, Matrix<Scalar> R, const std::string& field) {
  require_symmetric(Q, field + ".Q");
  require_symmetric(R, field + ".R");
  Eigen::SelfAdjointEigenSolver<Matrix<Scalar>> eq(Q, Eigen::EigenvaluesOnly);
  const Scalar qscale = std::max(Scalar(1), eq.eigenvalues().cwiseAbs().maxCoeff());
  if (eq.eigenvalues().minCoeff() < -symmetry_tolerance<Scalar>() * qscale)
    throw InvalidArgument(field + ".Q", "is not positive semidefinite (smallest eigenvalue " +
                                            std::to_string(eq.eigenvalues().minCoeff()) + ")");
  Eigen::SelfAdjointEigenSolver<Matrix<Scalar>> er(R, Eigen::EigenvaluesOnly);
  if (!(er.eigenvalues().minCoeff() > Scalar(0)))
    throw InvalidArgument(field + ".R", "is not positive definite (smallest eigenvalue " +
                                            std::to_string(er.eigenvalues().minCoeff()) + ")");
  return Weights{std::move(Q), std::move(R)};
}

template <typename Scalar>
Weights<Scalar> Weights<Scalar>::diagonal(Index outputs, Scalar q, Index inputs, Scalar r) {
  return make(q * Matrix<Scalar>::Identity(outputs, outputs),
              r * Matrix<Scalar>::Identity(inputs, inputs));
}

const char* to_string(Scheme s) {
  switch (s) {
    case Scheme::Centralized: return "cmpc";
    case Scheme::Distributed: return "dmpc";
    case Scheme::PlanningSet: return "cpdmpc";
  }
  return "unknown";
}

Scheme parse_scheme(const std::string& name, const std::string& field) {
  if (name == "cmpc") return Scheme::Centralized;
  if (name == "dmpc") return Scheme::Distributed;
  if (name == "cpdmpc") return Scheme::PlanningSet;
  throw InvalidArgument(field, "'" + name + "' is not one of cmpc, dmpc, cpdmpc");
}

template <typename Scalar>
Tuning<Scalar> Tuning<Scalar>::uniform(const CoupledModel<Scalar>& model,
                                       const UniformTuning<Scalar>& spec) {
  Tuning t;
  t.horizon = Horizon::make(spec.horizon.prediction, spec.horizon.control);
  for (Index i = 0; i < model.subsystems(); ++i) {
    t.weights.push_back(Weights<Scalar>::diagonal(model.outputs(i), spec.output_weight,
                                                  model.inputs(i), spec.move_weight));
    t.beta.push_back(spec.beta);
  }
  return t;
}

namespace {
/// What every check of a tuning starts with: horizons, one entry per subsystem in every list.
/// O(1) work whatever N is.
template <typename Scalar>
void validate_shape(const Tuning<Scalar>& tuning, Index N, Scheme scheme) {
  Horizon::make(tuning.horizon.prediction, tuning.horizon.control);
  auto per_subsystem = [N](size_t size, const char* field) {
    if (static_cast<Index>(size) != N)
      throw InvalidArgument(field, "must have one entry per subsystem (" + std::to_string(N) +
                                       "), has " + std::to_string(size));
  };
  per_subsystem(tuning.weights.size(), "weights");
  if (!tuning.bounds.empty() && static_cast<Index>(tuning.bounds.size()) != N)
    throw InvalidArgument("bounds", "must be empty or have one entry per subsystem (" +
                                        std::to_string(N) + "), has " + std::to_string(tuning.bounds.size()));
  if (scheme == Scheme::PlanningSet) per_subsystem(tuning.beta.size(), "beta");
}

/// The weights of subsystem i: sizes, symmetry, definiteness.
template <typename Scalar>
void validate_weights(const Tuning<Scalar>& tuning, const CoupledModel<Scalar>& model, Index i) {
  const auto& w = tuning.weights[static_cast<size_t>(i)];
  const std::string f = detail::indexed("weights", i);
  detail::require_size(w.Q, model.outputs(i), model.outputs(i), f + ".Q");
  detail::require_size(w.R, model.inputs(i), model.inputs(i), f + ".R");
  Weights<Scalar>::make(w.Q, w.R, f);
}

template <typename Scalar>
void validate_beta(const Tuning<Scalar>& tuning, Index i) {
  detail::require_finite_scalar(tuning.beta[static_cast<size_t>(i)], detail::indexed("beta", i));
}
}  // namespace

template <typename Scalar>
void validate(const Tuning<Scalar>& tuning, const CoupledModel<Scalar>& model, Scheme scheme) {
  const Index N = model.subsystems();
  validate_shape(tuning, N, scheme);
  for (Index i = 0; i < N; ++i) validate_weights(tuning, model, i);
  for (size_t i = 0; i < tuning.bounds.size(); ++i)
    detail::check_bounds(tuning.bounds[i], model.inputs(static_cast<Index>(i)),
                         model.outputs(static_cast<Index>(i)), detail::indexed("bounds", static_cast<Index>(i)));
  if (scheme == Scheme::PlanningSet)
    for (Index i = 0; i < N; ++i) validate_beta(tuning, i);
}

// ---------------------------------------------------------------------------- local law
namespace {

/// Response of the tracked quantities z = [y(k+1); ...; y(k+Np); (x(k+Np) with a terminal
/// cost)] to a move plan [du(k); ...; du(k+Nu-1)] entering through Bx (eqs. 14i-14k, 18):
/// block (r, c) = C A^(r-c) Bx for r >= c, from the Markov parameters A^l Bx computed by
/// recursion, so the dense Np*n x Np*n Toeplitz T_i is never formed.
template <typename Scalar>
Matrix<Scalar> plan_response(const Matrix<Scalar>& A, const Matrix<Scalar>& C, const Matrix<Scalar>& Bx,
                             Index Np, Index Nu, bool terminal) {
  const Index ny = C.rows(), nx = A.rows(), m = Bx.cols();
  Matrix<Scalar> Z = Matrix<Scalar>::Zero(Np * ny + (terminal ? nx : 0), Nu * m);
  Matrix<Scalar> P = Bx, CP(ny, m), next(nx, m);
  for (Index l = 0; l < Np; ++l) {  // P = A^l Bx
    CP.noalias() = C * P;
    for (Index c = 0; c < Nu && l + c < Np; ++c) Z.block((l + c) * ny, c * m, ny, m) = CP;
    if (terminal && Np - 1 - l < Nu) Z.block(Np * ny, (Np - 1 - l) * m, nx, m) = P;
    if (l + 1 < Np) {
      next.noalias() = A * P;
      P.swap(next);
    }
  }
  return Z;
}

/// The free response of z to the state: [C A; C A^2; ...; C A^Np; (A^Np)] (eq. 14g).
template <typename Scalar>
Matrix<Scalar> state_response(const Matrix<Scalar>& A, const Matrix<Scalar>& C, Index Np, bool terminal) {
  const Index ny = C.rows(), nx = A.rows();
  Matrix<Scalar> Z(Np * ny + (terminal ? nx : 0), nx);
  Matrix<Scalar> P = A, next(nx, nx);
  for (Index l = 0; l < Np; ++l) {  // P = A^(l+1)
    Z.middleRows(l * ny, ny).noalias() = C * P;
    if (l + 1 < Np) {
      next.noalias() = A * P;
      P.swap(next);
    }
  }
  if (terminal) Z.bottomRows(nx) = P;
  return Z;
}

/// Wz Z for the block-diagonal weight Wz = blkdiag(Q, ..., Q, P) of the tracked quantities.
template <typename Scalar>
Matrix<Scalar> weigh(const Matrix<Scalar>& Z, const Matrix<Scalar>& Q, const Matrix<Scalar>& P, Index Np) {
  const Index ny = Q.rows();
  Matrix<Scalar> W(Z.rows(), Z.cols());
  for (Index l = 0; l < Np; ++l) W.middleRows(l * ny, ny).noalias() = Q * Z.middleRows(l * ny, ny);
  if (P.size()) W.bottomRows(P.rows()).noalias() = P * Z.bottomRows(P.rows());
  return W;
}

/// The parts of the tuning that belong to controller `id` (and its neighbours' beta); its
/// bounds are checked when the constrained step is set up.
template <typename Scalar>
void validate_local(const Tuning<Scalar>& tuning, const CoupledModel<Scalar>& model, Index id, Scheme scheme) {
  validate_shape(tuning, model.subsystems(), scheme);
  validate_weights(tuning, model, id);
  if (scheme == Scheme::PlanningSet) {
    validate_beta(tuning, id);
    for (Index j : model.graph().in(id)) validate_beta(tuning, j);
  }
}

}  // namespace

template <typename Scalar>
LocalController<Scalar> LocalController<Scalar>::make(const CoupledModel<Scalar>& model, Index id,
                                                      const Tuning<Scalar>& tuning, Scheme scheme,
                                                      const SolverOptions<Scalar>& solver) {
  if (id < 0 || id >= model.subsystems())
    throw InvalidArgument("id", "is not a subsystem of the model");
  if (scheme == Scheme::Centralized && model.subsystems() != 1)
    throw InvalidArgument("scheme", "a centralized law needs the merged one-subsystem model");
  validate_local(tuning, model, id, scheme);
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
    c.terminal_ = solve_dare<Scalar>(c.aug_.A, c.aug_.B, c.aug_.C.transpose() * w.Q * c.aug_.C, w.R);
  const Matrix<Scalar> Zown = plan_response<Scalar>(c.aug_.A, c.aug_.C, c.aug_.B, Np, Nu, terminal);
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
  const Matrix<Scalar> WZ = weigh<Scalar>(Zplan, w.Q, c.terminal_, Np);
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
  const Matrix<Scalar> Sz = state_response<Scalar>(c.aug_.A, c.aug_.C, Np, terminal);
  c.k_state_.noalias() = K * Sz;
  c.zero_gain_ = Matrix<Scalar>::Zero(c.k_ref_.rows(), 0);

  // Bounds (conventions section 5), set up once.
  detail::ConstraintData<Scalar> cd;
  cd.planning_set = planning;
  cd.nu = c.nu_;
  cd.ny = ny;
  cd.Np = Np;
  cd.Nu = Nu;
  cd.beta = planning ? tuning.beta[ui] : Scalar(1);
  cd.plan_map = c.plan_map_;
  cd.output_map = c.phi_;
  cd.hessian = c.hessian_;
  if (!tuning.bounds.empty()) cd.bounds = tuning.bounds[ui];
  cd.handling = tuning.constraint_handling;
  cd.solver = solver;
  c.constraints_->setup(cd, detail::indexed("bounds", id));
  c.constrained_ = c.constraints_->active();
  const bool free_output = c.constraints_->needs_free_output();
  if (free_output) c.free_state_ = Sz.topRows(Np * ny);

  // Interaction prediction (eqs. 15-17, conventions section 3): a message of peer j that is
  // `age` samples old gives du_j(k+l) = [shift by (age - 1 + s)] * plan_map_j * m_j, with s = 1
  // for the shifted reading and s = 0 for the paper-literal CP-DMPC variant.
  const Index s = (planning && tuning.interaction == InteractionPrediction::PaperLiteral) ? 0 : 1;
  c.links_.resize(c.neighbours_.size());
  for (size_t k = 0; k < c.neighbours_.size(); ++k) {
    const Index j = c.neighbours_[k];
    auto& link = c.links_[k];
    link.peer = j;
    const Matrix<Scalar> Gj = plan_map_of(j);
    link.message_size = Gj.cols();
    const Matrix<Scalar>& Bij = c.aug_.couplings[k].B;  // same order as neighbours_
    const Matrix<Scalar> Zj = plan_response<Scalar>(c.aug_.A, c.aug_.C, Bij, Np, Nu, terminal);
    const Matrix<Scalar> KZ = K * Zj;
    for (Index age = 1; age <= Nu; ++age) {
      const Matrix<Scalar> P = plan_shift<Scalar>(model.inputs(j), Nu, age - 1 + s) * Gj;
      link.gain_by_age.push_back(KZ * P);
      if (free_output) link.free_by_age.push_back(Zj.topRows(Np * ny) * P);
    }
    link.held.sender = j;
    link.held.payload.setZero(link.message_size);
  }

  // Fuse the law into one matrix over [Y^d; x_aug; fresh messages] (one product online), and
  // lay out everything the online step touches in one block.
  const Index nref = c.k_ref_.cols(), nx_aug = c.k_state_.cols();
  Index cols = nref + nx_aug;
  for (auto& link : c.links_) {
    link.offset = cols;
    cols += link.message_size;
  }
  c.state_offset_ = nref;
  c.cols_ = cols;
  c.theta_rows_ = c.k_ref_.rows();
  // Each part starts aligned as Eigen's own heap blocks do, packed, so that a step touches
  // few cache lines.
  auto& L = c.layout_;
  auto after = [](Index start, Index n) { return detail::online_round_up<Scalar>(start + n); };
  L.input = 0;
  L.fused = after(L.input, cols);
  L.theta = after(L.fused, c.theta_rows_ * cols);
  L.x_prev = after(L.theta, c.theta_rows_);
  L.C = after(L.x_prev, c.nx_);
  L.u = after(L.C, c.ny_ * c.nx_);
  L.last = after(L.u, c.nu_);
  L.size = after(L.last, std::max(c.nu_, c.message_size_));
  c.online_ = detail::OnlineStorage<Scalar>(L.size);
  Eigen::Map<RowMajorMatrix> fused(c.online_.data() + L.fused, c.theta_rows_, cols);
  fused.leftCols(nref) = c.k_ref_;
  fused.middleCols(nref, nx_aug) = -c.k_state_;
  if (free_output) {
    c.free_fused_.setZero(Np * ny, cols - nref);
    c.free_fused_.leftCols(nx_aug) = c.free_state_;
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
  for (auto& link : links_) {
    link.held.sample = -1;
    link.held.payload.setZero();
    input().segment(link.offset, link.message_size).setZero();
  }
}

template <typename Scalar>
void LocalController<Scalar>::absorb(const Inbox<Scalar>& inbox) {
  if (inbox.size() != links_.size())
    throw InvalidArgument("inbox", "must have one slot per neighbour (" +
                                       std::to_string(links_.size()) + "), has " + std::to_string(inbox.size()));
  // Check every slot first, so that a bad message leaves the controller as it was.
  for (size_t k = 0; k < inbox.size(); ++k) {
    const auto& link = links_[k];
    const auto& m = inbox[k];
    // Only messages of earlier samples, newer than the one held, are used (noniterative).
    if (m.sample < reset_sample_ || m.sample >= sample_ || m.sample <= link.held.sample) continue;
    const std::string f = detail::indexed("inbox", static_cast<Index>(k));
    if (m.sender != link.peer)
      throw InvalidArgument(f + ".sender", "is " + std::to_string(m.sender) + ", expected " +
                                               std::to_string(link.peer));
    if (m.payload.size() != link.message_size)
      throw InvalidArgument(f + ".payload", "has " + std::to_string(m.payload.size()) +
                                                " numbers, expected " + std::to_string(link.message_size));
    if (!m.payload.allFinite()) throw InvalidArgument(f + ".payload", "is not finite");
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
void LocalController<Scalar>::load_held_messages() {
  for (auto& link : links_) {
    const bool fresh = link.held.sample >= 0 && sample_ - link.held.sample == 1;
    if (fresh) input().segment(link.offset, link.message_size) = link.held.payload;
    else input().segment(link.offset, link.message_size).setZero();
  }
}

template <typename Scalar>
bool LocalController<Scalar>::compute(const Eigen::Ref<const Vector<Scalar>>& x,
                                      const Eigen::Ref<const Matrix<Scalar>>& reference) {
  detail::require_length(x.size(), states(), "x");
  detail::require_size(reference, outputs(), horizon_.prediction, "reference");
  return compute(x.data(), reference.data(), reference.outerStride());
}

template <typename Scalar>
bool LocalController<Scalar>::compute(const Scalar* x, const Scalar* reference, Index reference_stride) {
  return compute_in_place(x, reference, reference_stride);
}

template <typename Scalar>
DMPC_ALWAYS_INLINE bool LocalController<Scalar>::compute_in_place(const Scalar* x, const Scalar* reference,
                                                                  Index reference_stride) {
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
  return compute_from_input(false);
}

template <typename Scalar>
DMPC_ALWAYS_INLINE bool LocalController<Scalar>::compute_from_input(bool exchange_path) {
  // eq. (23): theta = Kbar (Y^d - Cbar S x - Cbar T W), in one product. A controller that
  // broadcasts nothing (CMPC) needs only the applied move, unless bounds make the plan matter.
  const bool constrained = constrained_;
  rows_ = (message_size_ > 0 || full_plan_ || constrained) ? theta_rows_ : nu_;
  Scalar* const block = online_.data();
  const Eigen::Map<const Vector<Scalar>> in(block + layout_.input, cols_);
  const Eigen::Map<const RowMajorMatrix> K(block + layout_.fused, theta_rows_, cols_);
  Scalar* __restrict th = block + layout_.theta;
  if (rows_ <= 8) {  // a few rows: one contiguous dot product each beats the GEMV dispatch
    for (Index r = 0; r < rows_; ++r) th[r] = K.row(r).dot(in.transpose());
  } else {
    theta().head(rows_).noalias() = K.topRows(rows_) * in;
  }
  auto theta_rows = theta().head(rows_);
  if (exchange_path) {
    // Messages older than one sample (lost or late): the peer's plan shifted by their age.
    for (auto& link : links_) {
      if (link.held.sample < 0) continue;
      const std::int64_t age = sample_ - link.held.sample;
      if (age <= 1 || age > horizon_.control) continue;  // fresh (done) or expired
      theta_rows.noalias() -=
          link.gain_by_age[static_cast<size_t>(age - 1)].topRows(rows_) * link.held.payload;
    }
  }
  // Every input entry meets every decision entry in a product (even a zero gain: 0 * NaN and
  // 0 * inf are NaN), so a finite decision proves finite inputs.
  bool finite = true;
  for (Index r = 0; r < rows_; ++r) finite &= std::isfinite(th[r]);
  if (!finite) return false;
  if (constrained) {
    auto input_vector = input();
    if (constraints_->needs_free_output()) {  // outputs over Np with no own moves (eqs. 18-19)
      y_free_.noalias() = free_fused_ * input_vector.tail(cols_ - state_offset_);
      if (exchange_path)
        for (auto& link : links_) {
          if (link.held.sample < 0) continue;
          const std::int64_t age = sample_ - link.held.sample;
          if (age <= 1 || age > horizon_.control) continue;
          y_free_.noalias() += link.free_by_age[static_cast<size_t>(age - 1)] * link.held.payload;
        }
    }
    out_.report = constraints_->solve(theta(), applied(), y_free_);
    if (!theta().allFinite()) return false;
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
  detail::require_length(x.size(), states(), "x");
  detail::require_size(reference, outputs(), horizon_.prediction, "reference");
  absorb(inbox);
  load_held_messages();
  auto in = input();
  if (have_prev_) in.segment(state_offset_, nx_) = x - x_prev();
  else in.segment(state_offset_, nx_).setZero();
  in.segment(state_offset_ + nx_, ny_).noalias() = output_matrix() * x;
  Eigen::Map<Matrix<Scalar>>(in.data(), ny_, horizon_.prediction) = reference;
  if (!compute_from_input(true)) diagnose(x, reference, "x", "reference");
  commit(x.data());
  return last_step();
}

template <typename Scalar>
const LocalStep<Scalar>& LocalController<Scalar>::step_augmented(
    const Eigen::Ref<const Vector<Scalar>>& x_aug, const Eigen::Ref<const Matrix<Scalar>>& reference,
    const Inbox<Scalar>& inbox) {
  detail::require_length(x_aug.size(), aug_.A.rows(), "x_aug");
  detail::require_size(reference, outputs(), horizon_.prediction, "reference");
  absorb(inbox);
  load_held_messages();
  auto in = input();
  in.segment(state_offset_, x_aug.size()) = x_aug;
  Eigen::Map<Matrix<Scalar>>(in.data(), outputs(), horizon_.prediction) = reference;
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

// ---------------------------------------------------------------------------- CMPC
template <typename Scalar>
CoupledModel<Scalar> merge_subsystems(const CoupledModel<Scalar>& model) {
  return make_single_model<Scalar>(model.stacked_A(), model.stacked_B(), model.stacked_C());
}

template <typename Scalar>
Tuning<Scalar> merge_tuning(const Tuning<Scalar>& tuning) {
  Index ny = 0, nu = 0;
  for (const auto& w : tuning.weights) {
    ny += w.Q.rows();
    nu += w.R.rows();
  }
  Matrix<Scalar> Q = Matrix<Scalar>::Zero(ny, ny), R = Matrix<Scalar>::Zero(nu, nu);
  Index yo = 0, uo = 0;
  for (const auto& w : tuning.weights) {  // sum of the local costs (eq. 10a)
    Q.block(yo, yo, w.Q.rows(), w.Q.rows()) = w.Q;
    R.block(uo, uo, w.R.rows(), w.R.rows()) = w.R;
    yo += w.Q.rows();
    uo += w.R.rows();
  }
  Tuning<Scalar> t;
  t.horizon = tuning.horizon;
  t.weights.push_back(Weights<Scalar>{std::move(Q), std::move(R)});
  t.beta.push_back(Scalar(1));
  t.terminal_cost = tuning.terminal_cost;
  t.constraint_handling = tuning.constraint_handling;
  if (!tuning.bounds.empty()) {
    // Stack the bounds; a missing kind becomes -inf/+inf for that subsystem; the strictest
    // output penalty of the subsystems applies to all.
    const Scalar inf = std::numeric_limits<Scalar>::infinity();
    Bounds<Scalar> b;
    b.output_penalty = 0;
    b.output_penalty_quadratic = 0;
    auto stack = [&](auto member, Index n_of, Scalar fill, bool any, Vector<Scalar>& out) {
      if (!any) return;
      std::vector<Scalar> v;
      for (size_t i = 0; i < tuning.bounds.size(); ++i) {
        const Vector<Scalar>& src = tuning.bounds[i].*member;
        const Index n = n_of == 0 ? tuning.weights[i].R.rows() : tuning.weights[i].Q.rows();
        for (Index k = 0; k < n; ++k) v.push_back(src.size() ? src(k) : fill);
      }
      out = Eigen::Map<Vector<Scalar>>(v.data(), static_cast<Index>(v.size()));
    };
    bool u = false, du = false, y = false;
    for (const auto& bi : tuning.bounds) {
      u = u || bi.has_input_bounds();
      du = du || bi.has_move_bounds();
      y = y || bi.has_output_bounds();
      b.output_penalty = std::max(b.output_penalty, bi.output_penalty);
      b.output_penalty_quadratic = std::max(b.output_penalty_quadratic, bi.output_penalty_quadratic);
    }
    stack(&Bounds<Scalar>::u_min, 0, -inf, u, b.u_min);
    stack(&Bounds<Scalar>::u_max, 0, inf, u, b.u_max);
    stack(&Bounds<Scalar>::du_min, 0, -inf, du, b.du_min);
    stack(&Bounds<Scalar>::du_max, 0, inf, du, b.du_max);
    stack(&Bounds<Scalar>::y_min, 1, -inf, y, b.y_min);
    stack(&Bounds<Scalar>::y_max, 1, inf, y, b.y_max);
    t.bounds.push_back(std::move(b));
  }
  return t;
}

template <typename Scalar>
CentralizedMpc<Scalar>::CentralizedMpc(const CoupledModel<Scalar>& model, const Tuning<Scalar>& tuning,
                                       const SolverOptions<Scalar>& solver)
    : model_(model), tuning_(tuning) {
  validate(tuning, model, Scheme::Centralized);
  validate(solver);
  law_ = LocalController<Scalar>::make(merge_subsystems(model), 0, merge_tuning(tuning),
                                       Scheme::Centralized, solver);
  this->reports_.resize(1);
}

template <typename Scalar>
void CentralizedMpc<Scalar>::reset(const Vector<Scalar>& x_prev, const Vector<Scalar>& u_prev) {
  law_.reset(x_prev, u_prev);
}

template <typename Scalar>
void CentralizedMpc<Scalar>::step(const Eigen::Ref<const Vector<Scalar>>& x,
                                  const Eigen::Ref<const Matrix<Scalar>>& reference,
                                  Eigen::Ref<Vector<Scalar>> u) {
  detail::require_length(u.size(), model_.total_inputs(), "u");
  detail::require_length(x.size(), law_.states(), "x");
  detail::require_size(reference, law_.outputs(), tuning_.horizon.prediction, "reference");
  if (!law_.compute(x.data(), reference.data(), reference.outerStride()))
    law_.diagnose(x, reference, "x", "reference");
  law_.commit(x.data());
  const Scalar* applied = law_.online_.data() + law_.layout_.u;
  Scalar* ud = u.data();
  for (Index r = 0; r < law_.nu_; ++r) ud[r] = applied[r];
  this->reports_[0] = law_.out_.report;
}

template <typename Scalar>
Matrix<Scalar> CentralizedMpc<Scalar>::closed_loop_matrix() const {
  // z = x (merged augmented state): x(k+1) = (A - B [I 0] K_x) x(k)
  const auto& a = law_.augmented();
  return a.A - a.B * law_.state_gain().topRows(law_.inputs());
}

template <typename Scalar>
SparseMatrix<Scalar> CentralizedMpc<Scalar>::closed_loop_sparse() const {
  return closed_loop_matrix().sparseView();
}

// ---------------------------------------------------------------------------- DMPC, CP-DMPC
template <typename Scalar>
DistributedMpc<Scalar>::DistributedMpc(const CoupledModel<Scalar>& model, const Tuning<Scalar>& tuning,
                                       Scheme scheme, const ControllerOptions<Scalar>& options)
    : model_(model), tuning_(tuning), scheme_(scheme), exchange_(options.exchange) {
  if (scheme == Scheme::Centralized)
    throw InvalidArgument("scheme", "DistributedMpc is for dmpc or cpdmpc; use CentralizedMpc");
  validate(tuning, model, scheme);  // once for the whole plant; each local checks only its part
  validate(options.solver);
  const Index N = model.subsystems();
  locals_.resize(static_cast<size_t>(N));
  // The controllers are independent: build them in parallel (each touches only its slot).
  unsigned threads = options.build_threads;
  if (threads == 0) threads = N >= 256 ? std::max(1u, std::thread::hardware_concurrency()) : 1u;
  threads = static_cast<unsigned>(std::min<Index>(threads, N));
  std::vector<std::exception_ptr> errors(threads);
  std::vector<Index> failed(threads, N);
  auto build = [&](unsigned t) {
    for (Index i = static_cast<Index>(t); i < N; i += static_cast<Index>(threads)) {
      try {
        locals_[static_cast<size_t>(i)] = LocalController<Scalar>::make(model_, i, tuning_, scheme,
                                                                        options.solver);
      } catch (...) {
        errors[t] = std::current_exception();
        failed[t] = i;
        return;
      }
    }
  };
  if (threads <= 1) {
    build(0);
  } else {
    std::vector<std::thread> pool;
    for (unsigned t = 1; t < threads; ++t) pool.emplace_back(build, t);
    build(0);
    for (auto& th : pool) th.join();
  }
  // Report the failure of the lowest subsystem, whatever the thread count.
  unsigned first = 0;
  for (unsigned t = 1; t < threads; ++t)
    if (failed[t] < failed[first]) first = t;
  if (errors[first]) std::rethrow_exception(errors[first]);
  this->reports_.resize(static_cast<size_t>(N));
  place_online_storage();
  if (exchange_) {
    inboxes_.reserve(static_cast<size_t>(N));
    for (const auto& l : locals_) inboxes_.push_back(l.make_inbox());
  }
}

template <typename Scalar>
std::vector<Index> DistributedMpc<Scalar>::message_sizes() const {
  std::vector<Index> sizes;
  sizes.reserve(locals_.size());
  for (const auto& l : locals_) sizes.push_back(l.message_size());
  return sizes;
}

template <typename Scalar>
Index DistributedMpc<Scalar>::numbers_sent_per_sample() const {
  Index n = 0;
  for (const auto& l : locals_) n += l.message_size();
  return n;
}

template <typename Scalar>
const std::vector<Message<Scalar>>& DistributedMpc<Scalar>::last_messages() const {
  sent_.resize(locals_.size());
  for (size_t i = 0; i < locals_.size(); ++i) {
    const auto& m = locals_[i].message();
    sent_[i].sender = m.sender;
    sent_[i].sample = m.sample;
    sent_[i].payload = m.payload;
  }
  return sent_;
}

template <typename Scalar>
void DistributedMpc<Scalar>::reset(const Vector<Scalar>& x_prev, const Vector<Scalar>& u_prev) {
  detail::require_size(x_prev, model_.total_states(), 1, "x_prev");
  detail::require_size(u_prev, model_.total_inputs(), 1, "u_prev");
  for (Index i = 0; i < model_.subsystems(); ++i)
    locals_[static_cast<size_t>(i)].reset(x_prev.segment(model_.state_offset(i), model_.states(i)),
                                          u_prev.segment(model_.input_offset(i), model_.inputs(i)));
  // Sample indices keep running across a reset: what was exchanged before it is ignored.
}

template <typename Scalar>
void DistributedMpc<Scalar>::step(const Eigen::Ref<const Vector<Scalar>>& x,
                                  const Eigen::Ref<const Matrix<Scalar>>& reference,
                                  Eigen::Ref<Vector<Scalar>> u) {
  detail::require_length(x.size(), model_.total_states(), "x");
  detail::require_length(u.size(), model_.total_inputs(), "u");
  detail::require_size(reference, model_.total_outputs(), tuning_.horizon.prediction, "reference");
  if (exchange_) step_exchange(x, reference, u);
  else step_in_process(x, reference, u);
  ++sample_;
}

template <typename Scalar>
void DistributedMpc<Scalar>::step_in_process(const Eigen::Ref<const Vector<Scalar>>& x,
                                             const Eigen::Ref<const Matrix<Scalar>>& reference,
                                             Eigen::Ref<Vector<Scalar>> u) {
  const Index N = model_.subsystems();
  // 1. Every controller computes from what its neighbours delivered at k-1 (Algorithm 1,
  //    steps 3-6); nothing changes state yet.
  const Scalar* xd = x.data();
  const Scalar* rd = reference.data();
  const Index rstride = reference.outerStride();
  bool finite = true;
  for (Index i = 0; i < N; ++i)
    finite &= locals_[static_cast<size_t>(i)].compute_in_place(xd + model_.state_offset(i),
                                                               rd + model_.output_offset(i), rstride);
  if (!finite) {
    for (Index i = 0; i < N; ++i) {
      const auto xi = x.segment(model_.state_offset(i), model_.states(i));
      const auto ri = reference.middleRows(model_.output_offset(i), model_.outputs(i));
      if (!xi.allFinite() || !ri.allFinite() || !locals_[static_cast<size_t>(i)].compute(xi, ri)) {
        const std::string xf = detail::indexed("x", i), rf = detail::indexed("reference", i);
        locals_[static_cast<size_t>(i)].diagnose(xi, ri, xf.c_str(), rf.c_str());
      }
    }
  }
  // 2. Commit each controller and deliver to it the decisions its neighbours computed in
  //    pass 1 (one exchange per sample, assumption (c) of section 2.2): one more pass over
  //    the plant, not two, reading and writing only the arena.
  Scalar* const arena = arena_.data() + arena_start_;
  Scalar* ud = u.data();
  const Delivery* d = deliveries_.data();
  for (Index i = 0; i < N; ++i) {
    const auto ui = static_cast<size_t>(i);
    auto& local = locals_[ui];
    local.commit_in_place(xd + model_.state_offset(i));
    const Scalar* applied = arena + placement_[ui] + local.layout_.u;
    Scalar* to = ud + model_.input_offset(i);
    for (Index r = 0; r < local.nu_; ++r) to[r] = applied[r];
    if (local.constrained_) this->reports_[ui] = local.out_.report;
    for (const Delivery* end = deliveries_.data() + delivery_end_[ui]; d != end; ++d)
      for (Index r = 0; r < d->size; ++r) arena[d->to + r] = arena[d->from + r];
  }
}

template <typename Scalar>
void DistributedMpc<Scalar>::place_online_storage() {
  // One arena for every controller's online block, in controller order and each on a cache
  // line of its own, and the in-process deliveries as (to, from, size) triples in it.
  constexpr Index line = 64;
  const size_t N = locals_.size();
  placement_.assign(N, 0);
  Index total = 0;
  for (size_t i = 0; i < N; ++i) {
    placement_[i] = total;
    total = detail::online_round_up<Scalar>(total + locals_[i].online_.size(), line);
  }
  const Index pad = detail::online_round_up<Scalar>(1, line);
  arena_.assign(static_cast<size_t>(total + pad), Scalar(0));
  const auto misalign = reinterpret_cast<std::uintptr_t>(arena_.data()) % line;
  arena_start_ = misalign == 0 ? 0 : static_cast<Index>((line - misalign) / sizeof(Scalar));
  Scalar* const arena = arena_.data() + arena_start_;
  for (size_t i = 0; i < N; ++i) locals_[i].online_.place_at(arena + placement_[i]);
  deliveries_.clear();
  delivery_end_.assign(N, 0);
  for (size_t i = 0; i < N; ++i) {
    const auto& li = locals_[i];
    for (const auto& link : li.links_) {
      const auto uj = static_cast<size_t>(link.peer);
      const auto& lj = locals_[uj];
      if (link.message_size != lj.message_size_)
        throw NumericalError("controller " + std::to_string(i) + ": message size of peer " +
                             std::to_string(link.peer) + " does not match its sender");
      deliveries_.push_back(Delivery{placement_[i] + li.layout_.input + link.offset,
                                     placement_[uj] + lj.layout_.theta, link.message_size});
    }
    delivery_end_[i] = static_cast<Index>(deliveries_.size());
  }
}

template <typename Scalar>
DistributedMpc<Scalar>::DistributedMpc(const DistributedMpc& other)
    : Controller<Scalar>(other),
      model_(other.model_),
      tuning_(other.tuning_),
      scheme_(other.scheme_),
      locals_(other.locals_),
      inboxes_(other.inboxes_),
      sent_(other.sent_),
      exchange_(other.exchange_),
      sample_(other.sample_) {
  place_online_storage();
}

template <typename Scalar>
void DistributedMpc<Scalar>::step_exchange(const Eigen::Ref<const Vector<Scalar>>& x,
                                           const Eigen::Ref<const Matrix<Scalar>>& reference,
                                           Eigen::Ref<Vector<Scalar>> u) {
  const Index N = model_.subsystems();
  // Every controller first collects what was broadcast at k-1, then all step, then all
  // publish: one exchange per sample (assumption (c) of section 2.2).
  for (Index i = 0; i < N; ++i) exchange_->collect(i, sample_, inboxes_[static_cast<size_t>(i)]);
  for (Index i = 0; i < N; ++i) {
    const auto ui = static_cast<size_t>(i);
    const LocalStep<Scalar>* step = nullptr;
    try {
      step = &locals_[ui].step(x.segment(model_.state_offset(i), model_.states(i)),
                               reference.middleRows(model_.output_offset(i), model_.outputs(i)),
                               inboxes_[ui]);
    } catch (const InvalidArgument& e) {  // name the subsystem, as the in-process path does
      if (e.field() != "x" && e.field() != "reference") throw;
      const std::string what = e.what();
      const std::string prefix = "dmpc: " + e.field() + ": ";
      throw InvalidArgument(detail::indexed(e.field(), i), what.substr(prefix.size()));
    }
    const auto& out = *step;
    u.segment(model_.input_offset(i), model_.inputs(i)) = out.u;
    this->reports_[ui] = out.report;
  }
  for (const auto& l : locals_)
    if (l.message_size() > 0) exchange_->publish(l.message());
}

template <typename Scalar>
SparseMatrix<Scalar> DistributedMpc<Scalar>::closed_loop_sparse() const {
  // z = [x ; m_1(k-1) ; ... ; m_N(k-1)] with x the stacked augmented state (eq. 8).
  //   m(k) = Theta x(k) + Psi m(k-1),  du(k) = F m(k),  x(k+1) = A x(k) + B du(k)
  //   => z(k+1) = [[A + B F Theta, B F Psi], [Theta, Psi]] z(k)      (conventions section 4)
  // Block row of subsystem i: x_i(k+1) = A_i x_i + sum_{j in {i} U in(i)} B_ij du_j(k), and
  // du_j(k) = first n_uj rows of theta_j = -K_x,j x_j - sum_{l in in(j)} K_jl m_l (+ reference).
  // A controller whose message nobody uses (message size 0) still moves: its decision rows
  // are taken from its own law, so its message part of z is empty.
  const Index N = model_.subsystems();
  std::vector<Index> xo(static_cast<size_t>(N) + 1, 0), mo(static_cast<size_t>(N) + 1, 0);
  for (Index i = 0; i < N; ++i) {
    const auto& l = locals_[static_cast<size_t>(i)];
    xo[static_cast<size_t>(i) + 1] = xo[static_cast<size_t>(i)] + l.augmented().A.rows();
    mo[static_cast<size_t>(i) + 1] = mo[static_cast<size_t>(i)] + l.message_size();
  }
  const Index nx = xo.back(), nm = mo.back(), n = nx + nm;
  std::vector<Eigen::Triplet<Scalar, Index>> t;
  auto add = [&](Index r0, Index c0, const Matrix<Scalar>& M, Scalar sign) {
    for (Index c = 0; c < M.cols(); ++c)
      for (Index r = 0; r < M.rows(); ++r)
        if (M(r, c) != Scalar(0)) t.emplace_back(r0 + r, c0 + c, sign * M(r, c));
  };
  for (Index i = 0; i < N; ++i) {
    const auto ui = static_cast<size_t>(i);
    const auto& li = locals_[ui];
    const auto& a = li.augmented();
    add(xo[ui], xo[ui], a.A, Scalar(1));
    // Inputs acting on x_i: its own (j = i) and its neighbours' moves.
    auto input_terms = [&](Index j, const Matrix<Scalar>& Bij) {
      const auto& lj = locals_[static_cast<size_t>(j)];
      const Index nuj = lj.inputs();
      // du_j = -Kx_j[first nuj rows] x_j - sum_l K_jl(1)[first nuj rows] m_l
      add(xo[ui], xo[static_cast<size_t>(j)], Matrix<Scalar>(Bij * lj.state_gain().topRows(nuj)), Scalar(-1));
      for (Index l : lj.neighbours())
        add(xo[ui], nx + mo[static_cast<size_t>(l)],
            Matrix<Scalar>(Bij * lj.peer_gain(l, 1).topRows(nuj)), Scalar(-1));
    };
    input_terms(i, a.B);
    for (const auto& c : a.couplings) input_terms(c.from, c.B);
    // The message row: m_i(k) = theta_i = -Kx_i x_i - sum_l K_il(1) m_l(k-1).
    if (li.message_size() > 0) {
      add(nx + mo[ui], xo[ui], li.state_gain(), Scalar(-1));
      for (Index l : li.neighbours())
        add(nx + mo[ui], nx + mo[static_cast<size_t>(l)], li.peer_gain(l, 1), Scalar(-1));
    }
  }
  SparseMatrix<Scalar> M(n, n);
  M.setFromTriplets(t.begin(), t.end());
  return M;
}

template <typename Scalar>
Matrix<Scalar> DistributedMpc<Scalar>::closed_loop_matrix() const {
  return Matrix<Scalar>(closed_loop_sparse());
}

template <typename Scalar>
std::unique_ptr<Controller<Scalar>> make_controller(const CoupledModel<Scalar>& model,
                                                    const Tuning<Scalar>& tuning, Scheme scheme,
                                                    const ControllerOptions<Scalar>& options) {
  if (scheme == Scheme::Centralized) {
    if (options.exchange)
      throw InvalidArgument("options.exchange", "CMPC exchanges no messages: leave it null");
    return std::make_unique<CentralizedMpc<Scalar>>(model, tuning, options.solver);
  }
  return std::make_unique<DistributedMpc<Scalar>>(model, tuning, scheme, options);
}

#define DMPC_INSTANTIATE(S)                                                                      \
  template struct Weights<S>;                                                                    \
  template struct Tuning<S>;                                                                     \
  template void validate(const Tuning<S>&, const CoupledModel<S>&, Scheme);                      \
  template class LocalController<S>;                                                             \
  template class CentralizedMpc<S>;                                                              \
  template class DistributedMpc<S>;                                                              \
  template std::unique_ptr<Controller<S>> make_controller(                                       \
      const CoupledModel<S>&, const Tuning<S>&, Scheme, const ControllerOptions<S>&);            \
  template CoupledModel<S> merge_subsystems(const CoupledModel<S>&);                             \
  template Tuning<S> merge_tuning(const Tuning<S>&);
DMPC_INSTANTIATE(double)
DMPC_INSTANTIATE(float)
#undef DMPC_INSTANTIATE

}  // namespace dmpc
