// Control layer: the three controllers of the whole plant, CMPC, DMPC and CP-DMPC
// (definitions of controller.hpp).
#pragma once

#include <dmpc/control/controller.hpp>

#include <algorithm>
#include <cstdint>
#include <exception>
#include <limits>
#include <string>
#include <thread>
#include <utility>

namespace dmpc {

// ---------------------------------------------------------------------------- CMPC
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
  if (!tuning.bounds.empty()) t.bounds.push_back(merge_bounds(tuning.bounds, tuning.weights));
  return t;
}

template <typename Scalar>
Bounds<Scalar> merge_bounds(const std::vector<Bounds<Scalar>>& bounds,
                            const std::vector<Weights<Scalar>>& weights) {
  // Stack the bounds; a missing kind becomes -inf/+inf for that subsystem; the strictest
  // output penalty of the subsystems applies to all.
  const Scalar inf = std::numeric_limits<Scalar>::infinity();
  Bounds<Scalar> b;
  b.output_penalty = 0;
  b.output_penalty_quadratic = 0;
  auto stack = [&](auto member, Index n_of, Scalar fill, bool any, Vector<Scalar>& out) {
    if (!any) return;
    std::vector<Scalar> v;
    for (size_t i = 0; i < bounds.size(); ++i) {
      const Vector<Scalar>& src = bounds[i].*member;
      const Index n = n_of == 0 ? weights[i].R.rows() : weights[i].Q.rows();
      for (Index k = 0; k < n; ++k) v.push_back(src.size() ? src(k) : fill);
    }
    out = Eigen::Map<Vector<Scalar>>(v.data(), static_cast<Index>(v.size()));
  };
  bool u = false, du = false, y = false;
  for (const auto& bi : bounds) {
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
  return b;
}

template <typename Scalar>
CentralizedMpc<Scalar>::CentralizedMpc(const CoupledModel<Scalar>& model,
                                       const Tuning<Scalar>& tuning,
                                       const SolverOptions<Scalar>& solver,
                                       const WorkLimits& limits)
    : model_(model), tuning_(tuning) {
  validate(tuning, model, Scheme::Centralized);
  validate(solver);
  check_work(model, tuning, Scheme::Centralized, limits);  // before the merge allocates
  // Built after the checks above, so not in the member initialisers.
  // NOLINTNEXTLINE(cppcoreguidelines-prefer-member-initializer)
  law_ = LocalController<Scalar>::make(merge_subsystems(model), 0, merge_tuning(tuning),
                                       Scheme::Centralized, solver, limits);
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
  detail::require_no_disturbance_argument(model_.total_disturbances(), -1);
  step(x, reference, Matrix<Scalar>(), u);
}

template <typename Scalar>
void CentralizedMpc<Scalar>::step(const Eigen::Ref<const Vector<Scalar>>& x,
                                  const Eigen::Ref<const Matrix<Scalar>>& reference,
                                  const Eigen::Ref<const Matrix<Scalar>>& disturbance,
                                  Eigen::Ref<Vector<Scalar>> u) {
  detail::require_length(u.size(), model_.total_inputs(), "u");
  detail::require_length(x.size(), law_.states(), "x");
  detail::require_size(reference, law_.outputs(), tuning_.horizon.prediction, "reference");
  if (model_.has_disturbances())
    detail::check_disturbance_argument<Scalar>(model_.total_disturbances(),
                                               tuning_.horizon.prediction, disturbance);
  if (!law_.compute(x.data(), reference.data(), reference.outerStride(), disturbance.data(),
                    disturbance.outerStride(), disturbance.cols()))
    law_.diagnose(x, reference, "x", "reference");
  law_.commit(x.data());
  const Scalar* applied = law_.online_.data() + law_.layout_.u;
  Scalar* ud = u.data();
  for (Index r = 0; r < law_.nu_; ++r) ud[r] = applied[r];
  this->reports_[0] = law_.out_.report;
}

namespace detail {
/// The checks of a bound schedule for the whole plant: one Bounds per subsystem, each valid
/// for its sizes (named "bounds[i]..."), and the tuning built with bounds.
template <typename Scalar>
void check_bound_schedule(const CoupledModel<Scalar>& model, const Tuning<Scalar>& tuning,
                          const std::vector<Bounds<Scalar>>& bounds) {
  if (tuning.bounds.empty())
    throw InvalidArgument("bounds",
                          "the controller was built without bounds: a schedule can "
                          "only change their values");
  if (static_cast<Index>(bounds.size()) != model.subsystems())
    throw InvalidArgument("bounds", "must have one entry per subsystem (" +
                                        std::to_string(model.subsystems()) + "), has " +
                                        std::to_string(bounds.size()));
  for (Index i = 0; i < model.subsystems(); ++i)
    check_bounds(bounds[static_cast<size_t>(i)], model.inputs(i), model.outputs(i),
                 indexed("bounds", i));
}

}  // namespace detail

template <typename Scalar>
void CentralizedMpc<Scalar>::set_bounds(const std::vector<Bounds<Scalar>>& bounds) {
  detail::check_bound_schedule(model_, tuning_, bounds);
  for (size_t i = 0; i < bounds.size(); ++i)
    detail::require_same_kinds(tuning_.bounds[i], bounds[i], static_cast<Index>(i));
  law_.set_bounds(merge_bounds(bounds, tuning_.weights));
  tuning_.bounds = bounds;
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

namespace detail {
/// Throws InvalidArgument("plant") unless `plant` has `model`'s subsystem sizes.
template <typename Scalar>
void require_same_sizes(const CoupledModel<Scalar>& plant, const CoupledModel<Scalar>& model) {
  if (plant.subsystems() != model.subsystems())
    throw InvalidArgument("plant", "has " + std::to_string(plant.subsystems()) +
                                       " subsystems, the controller's model " +
                                       std::to_string(model.subsystems()));
  for (Index i = 0; i < model.subsystems(); ++i)
    if (plant.states(i) != model.states(i) || plant.inputs(i) != model.inputs(i) ||
        plant.outputs(i) != model.outputs(i))
      throw InvalidArgument("plant", "subsystem " + std::to_string(i) +
                                         " differs in size from the controller's model");
}
}  // namespace detail

template <typename Scalar>
SparseMatrix<Scalar> CentralizedMpc<Scalar>::closed_loop_sparse_on(
    const CoupledModel<Scalar>& plant) const {
  detail::require_same_sizes(plant, model_);
  const auto a = augment(merge_subsystems(plant), 0);  // the plant's merged [dx_m ; y]
  const Matrix<Scalar> M = a.A - a.B * law_.state_gain().topRows(law_.inputs());
  return M.sparseView();
}

template <typename Scalar>
ClosedLoopLayout CentralizedMpc<Scalar>::closed_loop_layout() const {
  // The merged model's augmented state [dx_m ; y] (eq. 3 of the stacked plant).
  const Index N = model_.subsystems();
  ClosedLoopLayout layout(Scheme::Centralized, N);
  for (Index i = 0; i < N; ++i) layout.append(ZBlock::Move, i, model_.states(i));
  for (Index i = 0; i < N; ++i) layout.append(ZBlock::Output, i, model_.outputs(i));
  if (layout.size() != law_.augmented().A.rows())
    throw NumericalError("closed_loop_layout(): " + std::to_string(layout.size()) +
                         " entries, the merged augmented state has " +
                         std::to_string(law_.augmented().A.rows()));
  return layout;
}

// ---------------------------------------------------------------------------- DMPC, CP-DMPC
template <typename Scalar>
DistributedMpc<Scalar>::DistributedMpc(const CoupledModel<Scalar>& model,
                                       const Tuning<Scalar>& tuning, Scheme scheme,
                                       const ControllerOptions<Scalar>& options)
    : model_(model), tuning_(tuning), scheme_(scheme), exchange_(options.exchange) {
  if (scheme == Scheme::Centralized)
    throw InvalidArgument("scheme", "DistributedMpc is for dmpc or cpdmpc; use CentralizedMpc");
  validate(tuning, model, scheme);  // once for the whole plant; each local checks only its part
  validate(options.solver);
  check_work(model, tuning, scheme, options.limits);  // every controller, before any is built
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
                                                                        options.solver,
                                                                        options.limits);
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
void DistributedMpc<Scalar>::set_bounds(const std::vector<Bounds<Scalar>>& bounds) {
  detail::check_bound_schedule(model_, tuning_, bounds);
  // Values and kinds checked for every subsystem first, so that a bad entry changes nothing.
  for (size_t i = 0; i < bounds.size(); ++i)
    detail::require_same_kinds(tuning_.bounds[i], bounds[i], static_cast<Index>(i));
  for (size_t i = 0; i < locals_.size(); ++i) locals_[i].set_bounds(bounds[i]);
  tuning_.bounds = bounds;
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
  detail::require_no_disturbance_argument(model_.total_disturbances(), -1);
  step(x, reference, Matrix<Scalar>(), u);
}

template <typename Scalar>
void DistributedMpc<Scalar>::step(const Eigen::Ref<const Vector<Scalar>>& x,
                                  const Eigen::Ref<const Matrix<Scalar>>& reference,
                                  const Eigen::Ref<const Matrix<Scalar>>& disturbance,
                                  Eigen::Ref<Vector<Scalar>> u) {
  detail::require_length(x.size(), model_.total_states(), "x");
  detail::require_length(u.size(), model_.total_inputs(), "u");
  detail::require_size(reference, model_.total_outputs(), tuning_.horizon.prediction, "reference");
  if (model_.has_disturbances())
    detail::check_disturbance_argument<Scalar>(model_.total_disturbances(),
                                               tuning_.horizon.prediction, disturbance);
  if (exchange_)
    step_exchange(x, reference, disturbance, u);
  else
    step_in_process(x, reference, disturbance, u);
  ++sample_;
}

template <typename Scalar>
void DistributedMpc<Scalar>::step_in_process(const Eigen::Ref<const Vector<Scalar>>& x,
                                             const Eigen::Ref<const Matrix<Scalar>>& reference,
                                             const Eigen::Ref<const Matrix<Scalar>>& disturbance,
                                             Eigen::Ref<Vector<Scalar>> u) {
  const Index N = model_.subsystems();
  // 1. Every controller computes from what its neighbours delivered at k-1 (Algorithm 1,
  //    steps 3-6); nothing changes state yet.
  const Scalar* xd = x.data();
  const Scalar* rd = reference.data();
  const Index rstride = reference.outerStride();
  const Scalar* wd = disturbance.data();
  const Index wstride = disturbance.outerStride(), wcols = disturbance.cols();
  bool finite = true;
  for (Index i = 0; i < N; ++i)
    finite &= locals_[static_cast<size_t>(i)].compute_in_place(
        xd + model_.state_offset(i), rd + model_.output_offset(i), rstride,
        wd ? wd + model_.disturbance_offset(i) : nullptr, wstride, wcols);
  if (!finite) {
    for (Index i = 0; i < N; ++i) {
      const auto xi = x.segment(model_.state_offset(i), model_.states(i));
      const auto ri = reference.middleRows(model_.output_offset(i), model_.outputs(i));
      const auto& li = locals_[static_cast<size_t>(i)];
      const bool ok =
          li.disturbances() > 0
              ? locals_[static_cast<size_t>(i)].compute(
                    xi, ri, disturbance.middleRows(model_.disturbance_offset(i), li.disturbances()))
              : locals_[static_cast<size_t>(i)].compute(xi, ri);
      if (!xi.allFinite() || !ri.allFinite() || !ok) {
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
                                           const Eigen::Ref<const Matrix<Scalar>>& disturbance,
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
                               disturbance.middleRows(model_.disturbance_offset(i),
                                                      model_.disturbances(i)),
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
  return closed_loop_sparse(std::vector<Index>{});
}

template <typename Scalar>
SparseMatrix<Scalar> DistributedMpc<Scalar>::closed_loop_sparse(
    const std::vector<Index>& silent) const {
  return closed_loop_impl(silent, nullptr);
}

template <typename Scalar>
SparseMatrix<Scalar> DistributedMpc<Scalar>::closed_loop_sparse_on(
    const CoupledModel<Scalar>& plant) const {
  detail::require_same_sizes(plant, model_);
  const auto a = augment(plant);
  return closed_loop_impl(std::vector<Index>{}, &a);
}

template <typename Scalar>
SparseMatrix<Scalar> DistributedMpc<Scalar>::closed_loop_impl(
    const std::vector<Index>& silent, const AugmentedModel<Scalar>* plant) const {
  // z = [x ; m_1(k-1) ; ... ; m_N(k-1)] with x the stacked augmented state (eq. 8).
  //   m(k) = Theta x(k) + Psi m(k-1),  du(k) = F m(k),  x(k+1) = A x(k) + B du(k)
  //   => z(k+1) = [[A + B F Theta, B F Psi], [Theta, Psi]] z(k)      (conventions section 4)
  // Block row of subsystem i: x_i(k+1) = A_i x_i + sum_{j in {i} U in(i)} B_ij du_j(k), and
  // du_j(k) = first n_uj rows of theta_j = -K_x,j x_j - sum_{l in in(j)} K_jl m_l (+ reference).
  // A controller whose message nobody uses (message size 0) still moves: its decision rows
  // are taken from its own law, so its message part of z is empty. A silent controller has no
  // block (its du is 0 and nobody reads its state or message); a survivor's message that only
  // silent controllers listened to has none either.
  const Index N = model_.subsystems();
  std::vector<char> dead(static_cast<size_t>(N), 0);
  for (size_t k = 0; k < silent.size(); ++k) {
    const Index i = silent[k];
    if (i < 0 || i >= N)
      throw InvalidArgument(detail::indexed("silent", static_cast<Index>(k)),
                            "must be a subsystem index in 0.." + std::to_string(N - 1) + ", is " +
                                std::to_string(i));
    if (dead[static_cast<size_t>(i)] != 0)
      throw InvalidArgument(detail::indexed("silent", static_cast<Index>(k)),
                            "names subsystem " + std::to_string(i) + " twice");
    dead[static_cast<size_t>(i)] = 1;
  }
  if (!silent.empty() && model_.state_coupled())
    throw InvalidArgument("silent",
                          "silent controllers are modelled for input-coupled plants only: a "
                          "silent subsystem's state still acts on its neighbours");
  auto alive = [&](Index i) { return dead[static_cast<size_t>(i)] == 0; };
  auto heard = [&](Index i) {  // the message of i has a living listener
    const auto& ls = locals_[static_cast<size_t>(i)].listeners();
    return alive(i) && std::any_of(ls.begin(), ls.end(), alive);
  };
  std::vector<Index> xo(static_cast<size_t>(N) + 1, 0), mo(static_cast<size_t>(N) + 1, 0);
  for (Index i = 0; i < N; ++i) {
    const auto& l = locals_[static_cast<size_t>(i)];
    xo[static_cast<size_t>(i) + 1] = xo[static_cast<size_t>(i)] +
                                     (alive(i) ? l.augmented().A.rows() : 0);
    mo[static_cast<size_t>(i) + 1] = mo[static_cast<size_t>(i)] + (heard(i) ? l.message_size() : 0);
  }
  const Index nx = xo.back(), nm = mo.back(), n = nx + nm;
  std::vector<Eigen::Triplet<Scalar, Index>> t;
  auto add = [&](Index r0, Index c0, const Matrix<Scalar>& M, Scalar sign) {
    for (Index c = 0; c < M.cols(); ++c)
      for (Index r = 0; r < M.rows(); ++r)
        if (M(r, c) != Scalar(0)) t.emplace_back(r0 + r, c0 + c, sign * M(r, c));
  };
  for (Index i = 0; i < N; ++i) {
    if (!alive(i)) continue;
    const auto ui = static_cast<size_t>(i);
    const auto& li = locals_[ui];
    const auto& a = plant ? plant->subsystems[ui] : li.augmented();
    add(xo[ui], xo[ui], a.A, Scalar(1));
    for (const auto& sc : a.state_couplings)  // x_i(k+1) += A_ij x_j(k) (state coupling)
      add(xo[ui], xo[static_cast<size_t>(sc.from)], sc.A, Scalar(1));
    // Inputs acting on x_i: its own (j = i) and its neighbours' moves (none from the dead).
    auto input_terms = [&](Index j, const Matrix<Scalar>& Bij) {
      if (!alive(j)) return;
      const auto& lj = locals_[static_cast<size_t>(j)];
      const Index nuj = lj.inputs();
      // du_j = -Kx_j[first nuj rows] x_j - sum_l K_jl(1)[first nuj rows] m_l
      add(xo[ui], xo[static_cast<size_t>(j)], Matrix<Scalar>(Bij * lj.state_gain().topRows(nuj)),
          Scalar(-1));
      for (Index l : lj.neighbours())
        if (alive(l))
          add(xo[ui], nx + mo[static_cast<size_t>(l)],
              Matrix<Scalar>(Bij * lj.peer_gain(l, 1).topRows(nuj)), Scalar(-1));
    };
    input_terms(i, a.B);
    for (const auto& c : a.couplings) input_terms(c.from, c.B);
    // The message row: m_i(k) = theta_i = -Kx_i x_i - sum_l K_il(1) m_l(k-1).
    if (heard(i) && li.state_message_size() == 0) {
      add(nx + mo[ui], xo[ui], li.state_gain(), Scalar(-1));
      for (Index l : li.neighbours())
        if (alive(l))
          add(nx + mo[ui], nx + mo[static_cast<size_t>(l)], li.peer_gain(l, 1), Scalar(-1));
    } else if (heard(i)) {  // m_i = [theta_i ; state part]: the message gains
      add(nx + mo[ui], xo[ui], li.message_state_gain(), Scalar(-1));
      for (Index l : li.neighbours())
        add(nx + mo[ui], nx + mo[static_cast<size_t>(l)], li.message_peer_gain(l, 1), Scalar(-1));
    }
  }
  SparseMatrix<Scalar> M(n, n);
  M.setFromTriplets(t.begin(), t.end());
  return M;
}

template <typename Scalar>
ClosedLoopLayout DistributedMpc<Scalar>::closed_loop_layout() const {
  // The order of closed_loop_sparse(): every augmented state [dx_m,i ; y_i], then every
  // message (message_size() is 0 for a controller nobody listens to: an empty slot).
  const Index N = model_.subsystems();
  ClosedLoopLayout layout(scheme_, N);
  for (Index i = 0; i < N; ++i) {
    const auto& l = locals_[static_cast<size_t>(i)];
    const Index n = l.augmented().A.rows();
    if (n != l.states() + l.outputs())
      throw NumericalError("controller " + std::to_string(i) + ": augmented state of " +
                           std::to_string(n) + " entries, not n_x + n_y");
    layout.append(ZBlock::Move, i, l.states());
    layout.append(ZBlock::Output, i, l.outputs());
  }
  for (Index i = 0; i < N; ++i) {
    const auto& l = locals_[static_cast<size_t>(i)];
    layout.append(ZBlock::Message, i, l.listeners().empty() ? 0 : l.message_size());
    if (!l.listeners().empty()) layout.set_listeners(i, l.listeners());
  }
  return layout;
}

template <typename Scalar>
Matrix<Scalar> DistributedMpc<Scalar>::closed_loop_matrix() const {
  return Matrix<Scalar>(closed_loop_sparse());
}

template <typename Scalar>
std::unique_ptr<Controller<Scalar>> make_controller(const CoupledModel<Scalar>& model,
                                                    const Tuning<Scalar>& tuning, Scheme scheme,
                                                    const ControllerOptions<Scalar>& options) {
  detail::require_discrete(model);
  if (scheme == Scheme::Centralized) {
    if (options.exchange)
      throw InvalidArgument("options.exchange", "CMPC exchanges no messages: leave it null");
    return std::make_unique<CentralizedMpc<Scalar>>(model, tuning, options.solver, options.limits);
  }
  return std::make_unique<DistributedMpc<Scalar>>(model, tuning, scheme, options);
}

}  // namespace dmpc
