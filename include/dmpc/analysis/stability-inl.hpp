// Analysis layer: the stability check (Theorem 6) and the paper-form closed loop (25)
// (definitions of stability.hpp).
#pragma once

#include <dmpc/analysis/stability.hpp>
#include <dmpc/prediction/prediction.hpp>

#include <Eigen/Cholesky>
#include <Eigen/Eigenvalues>

#include <algorithm>
#include <cmath>
#include <limits>
#include <numeric>
#include <string>
#include <utility>
#include <vector>

namespace dmpc {

namespace detail {
/// The solver's facts into the report, and the verdict (Theorem 6): converged and < 1.
template <typename Scalar>
void fill_report(SpectralResult<Scalar>&& s, const SparseMatrix<Scalar>& sparse,
                 StabilityReport<Scalar>& r) {
  r.eigenvalues = std::move(s.eigenvalues);
  r.spectral_radius = s.spectral_radius;
  r.method = s.method;
  r.converged = s.converged;
  r.residual = s.residual;
  r.iterations = s.iterations;
  r.tolerance = s.tolerance;
  r.dimension = sparse.rows();
  r.nonzeros = sparse.nonZeros();
  r.note = std::move(s.note);
  r.stable = r.converged && r.spectral_radius < Scalar(1);
}
}  // namespace detail

namespace detail {
// check_stability on the closed loop `sparse` of `controller`; `dense()` gives its dense form.
template <typename Scalar, typename Dense>
StabilityReport<Scalar> certify(const Controller<Scalar>& controller,
                                const SparseMatrix<Scalar>& sparse, const Dense& dense,
                                const SpectralOptions& options);
}  // namespace detail

template <typename Scalar>
StabilityReport<Scalar> check_stability(const Controller<Scalar>& controller,
                                        const SpectralOptions& options) {
  return detail::certify(
      controller, controller.closed_loop_sparse(),
      [&controller] { return controller.closed_loop_matrix(); }, options);
}

template <typename Scalar>
StabilityReport<Scalar> check_stability(const Controller<Scalar>& controller,
                                        const CoupledModel<Scalar>& plant,
                                        const SpectralOptions& options) {
  const SparseMatrix<Scalar> sparse = controller.closed_loop_sparse_on(plant);
  return detail::certify(
      controller, sparse, [&sparse] { return Matrix<Scalar>(sparse); }, options);
}

template <typename Scalar, typename Dense>
StabilityReport<Scalar> detail::certify(const Controller<Scalar>& controller,
                                        const SparseMatrix<Scalar>& sparse, const Dense& dense,
                                        const SpectralOptions& options) {
  StabilityReport<Scalar> r;
  r.scheme = controller.scheme();
  if (sparse.rows() != sparse.cols())
    throw NumericalError("closed_loop_sparse() is " + detail::dims(sparse.rows(), sparse.cols()) +
                         ", not square");
  // Decides the method (and refuses a Dense request over the memory limit) before any dense
  // matrix is built.
  const MethodChoice choice = choose_method(sparse.rows(), sizeof(Scalar), options);
  SpectralResult<Scalar> s;
  if (choice.method == EigenMethod::Dense) {
    r.closed_loop = dense();
    if (r.closed_loop.rows() != sparse.rows() || r.closed_loop.cols() != sparse.cols())
      throw NumericalError("closed_loop_matrix() is " +
                           detail::dims(r.closed_loop.rows(), r.closed_loop.cols()) +
                           ", closed_loop_sparse() " + detail::dims(sparse.rows(), sparse.cols()));
    s = dense_spectral_radius(r.closed_loop);
    s.note = choice.note;
  } else {
    s = spectral_radius(sparse, options);
  }
  detail::fill_report(std::move(s), sparse, r);
  r.layout = controller.closed_loop_layout();
  if (r.layout.size() != r.dimension)
    throw NumericalError("closed_loop_layout() has " + std::to_string(r.layout.size()) +
                         " entries, closed_loop_sparse() " + std::to_string(r.dimension) + " rows");
  return r;
}

namespace detail {

// One controller block of the loop with estimators: the law, the plant state and output rows
// it covers, and the physical output matrix its law applies to the state it is given.
template <typename Scalar>
struct FeedbackBlock {
  const LocalController<Scalar>* law = nullptr;
  Index xs = 0, n = 0, ys = 0, ny = 0;
  Matrix<Scalar> C;
};

// |a - b| <= sqrt(eps) max(1, |b|) entrywise (max norms): the estimator was built on this model.
template <typename Scalar>
void require_same_matrix(const Matrix<Scalar>& a, const Matrix<Scalar>& b,
                         const std::string& field) {
  if (a.rows() != b.rows() || a.cols() != b.cols())
    throw InvalidArgument(field, "is " + dims(a.rows(), a.cols()) +
                                     ", the controller's model has " + dims(b.rows(), b.cols()));
  if (a.size() == 0) return;
  const Scalar tol = std::sqrt(std::numeric_limits<Scalar>::epsilon()) *
                     std::max(Scalar(1), b.cwiseAbs().maxCoeff());
  if (!((a - b).cwiseAbs().maxCoeff() <= tol))
    throw InvalidArgument(field,
                          "differs from the controller's model: the estimator must be built "
                          "on the model the controller was built on");
}

// Where each estimator of the loop with estimators sits in the plant (state rows qx, output
// rows qy), after checking that the estimators are one per subsystem or one centralized and
// built on the controller's model.
struct EstimatorPlacement {
  bool centralized = false;
  std::vector<Index> qx, qy;
};

template <typename Scalar>
EstimatorPlacement place_estimators(const CoupledModel<Scalar>& model,
                                    const std::vector<LocalEstimator<Scalar>>& estimators) {
  const Index N = model.subsystems();
  const Index nq = static_cast<Index>(estimators.size());
  if (nq == 0)
    throw InvalidArgument("estimators", "are empty: give one per subsystem or one centralized");
  const bool centralized = nq == 1 && estimators[0].states() == model.total_states() &&
                           estimators[0].inputs() == model.total_inputs();
  if (!centralized && nq != N)
    throw InvalidArgument("estimators", "are " + std::to_string(nq) + ": give one per subsystem (" +
                                            std::to_string(N) +
                                            ") or one centralized estimator of the stacked plant");

  // Where each estimator sits in the plant: state rows, output rows; and its model checked.
  std::vector<Index> qx(static_cast<size_t>(nq)), qy(static_cast<size_t>(nq));
  for (Index q = 0; q < nq; ++q) {
    const auto& e = estimators[static_cast<size_t>(q)];
    const std::string f = detail::indexed("estimators", q);
    Matrix<Scalar> A, B, Bn, An, F, C;
    std::vector<Index> state_nbrs;
    if (centralized) {
      A = model.stacked_A();
      B = model.stacked_B();
      Bn = Matrix<Scalar>::Zero(model.total_states(), 0);
      An = Matrix<Scalar>::Zero(model.total_states(), 0);
      F = model.has_disturbances() ? Matrix<Scalar>(model.sparse_F())
                                   : Matrix<Scalar>::Zero(model.total_states(), 0);
      C = model.stacked_C();
      qx[0] = 0;
      qy[0] = 0;
    } else {
      if (e.id() != q || e.states() != model.states(q) || e.inputs() != model.inputs(q))
        throw InvalidArgument(f, "is the estimator of subsystem " + std::to_string(e.id()) + " (" +
                                     std::to_string(e.states()) + " states, " +
                                     std::to_string(e.inputs()) + " inputs), expected subsystem " +
                                     std::to_string(q) + " (" + std::to_string(model.states(q)) +
                                     " states, " + std::to_string(model.inputs(q)) + " inputs)");
      A = model.subsystem(q).A;
      B = model.own_input(q);
      Bn = Matrix<Scalar>::Zero(model.states(q), e.neighbour_inputs());
      Index col = 0;
      for (Index j : e.neighbours()) {
        const Matrix<Scalar>* b = model.input_block(q, j);
        if (col + model.inputs(j) > Bn.cols()) break;  // sizes differ: reported below
        if (b) Bn.middleCols(col, model.inputs(j)) = *b;
        col += model.inputs(j);
      }
      // The neighbours' state blocks A_qj (state coupling), in the model's sorted order.
      Index nxn = 0;
      for (const auto& sc : model.subsystem(q).state_couplings) {
        state_nbrs.push_back(sc.from);
        nxn += sc.A.cols();
      }
      An = Matrix<Scalar>::Zero(model.states(q), nxn);
      col = 0;
      for (const auto& sc : model.subsystem(q).state_couplings) {
        An.middleCols(col, sc.A.cols()) = sc.A;
        col += sc.A.cols();
      }
      F = model.subsystem(q).F.cols() > 0 ? model.subsystem(q).F
                                          : Matrix<Scalar>::Zero(model.states(q), 0);
      C = model.subsystem(q).C;
      qx[static_cast<size_t>(q)] = model.state_offset(q);
      qy[static_cast<size_t>(q)] = model.output_offset(q);
    }
    const Index n = e.states();
    detail::require_same_matrix<Scalar>(e.A().topLeftCorner(n, n), A, f + ".A");
    detail::require_same_matrix<Scalar>(e.B(), B, f + ".B");
    detail::require_same_matrix<Scalar>(e.neighbour_B(), Bn, f + ".neighbour_B");
    if (e.state_neighbours() != state_nbrs)
      throw InvalidArgument(f + ".state_neighbours",
                            "differ from the subsystems whose states act on subsystem " +
                                std::to_string(q) + " in the controller's model");
    detail::require_same_matrix<Scalar>(e.neighbour_A(), An, f + ".neighbour_A");
    // w is measured: it is not part of the error dynamics, but a filter built for another F
    // would not estimate this plant.
    detail::require_same_matrix<Scalar>(e.F(), F, f + ".F");
    Matrix<Scalar> Cm(static_cast<Index>(e.measured_outputs().size()), n);
    for (size_t r = 0; r < e.measured_outputs().size(); ++r) {
      const Index row = e.measured_outputs()[r];
      if (row < 0 || row >= C.rows())
        throw InvalidArgument(f + ".C", "measures an output the model does not have");
      Cm.row(static_cast<Index>(r)) = C.row(row);
    }
    detail::require_same_matrix<Scalar>(e.C().leftCols(n), Cm, f + ".C");
  }

  EstimatorPlacement placement;
  placement.centralized = centralized;
  placement.qx = std::move(qx);
  placement.qy = std::move(qy);
  return placement;
}

}  // namespace detail

template <typename Scalar>
SparseMatrix<Scalar> closed_loop_with_estimators(
    const Controller<Scalar>& controller, const std::vector<LocalEstimator<Scalar>>& estimators) {
  const CoupledModel<Scalar>& model = controller.model();
  const Index N = model.subsystems();
  const Index nq = static_cast<Index>(estimators.size());
  const detail::EstimatorPlacement placement = detail::place_estimators(model, estimators);
  const std::vector<Index>& qx = placement.qx;
  const std::vector<Index>& qy = placement.qy;

  // The controller blocks (the local laws, or the merged law of CMPC).
  std::vector<detail::FeedbackBlock<Scalar>> blocks;
  if (const auto* cm = dynamic_cast<const CentralizedMpc<Scalar>*>(&controller)) {
    blocks.push_back(
        {&cm->law(), 0, model.total_states(), 0, model.total_outputs(), model.stacked_C()});
  } else if (const auto* dm = dynamic_cast<const DistributedMpc<Scalar>*>(&controller)) {
    for (Index i = 0; i < N; ++i)
      blocks.push_back({&dm->local(i), model.state_offset(i), model.states(i),
                        model.output_offset(i), model.outputs(i), model.subsystem(i).C});
  } else {
    throw InvalidArgument("controller", "is neither CentralizedMpc nor DistributedMpc");
  }
  const Index Nc = static_cast<Index>(blocks.size());

  // Offsets in z = [x_a ; m ; e ; e_x(k-1)] and in the stacked decisions theta.
  std::vector<Index> ao(static_cast<size_t>(Nc) + 1, 0), mo(static_cast<size_t>(Nc) + 1, 0),
      to(static_cast<size_t>(Nc) + 1, 0), eo(static_cast<size_t>(nq) + 1, 0);
  for (Index c = 0; c < Nc; ++c) {
    const auto& l = *blocks[static_cast<size_t>(c)].law;
    const auto uc = static_cast<size_t>(c);
    // The rows of theta_c: the decision, and with state coupling the message's state part
    // after it (m_c = [theta_c ; state part], the message gains of the law).
    const Index rows = l.state_gain().rows() + l.state_message_size();
    if (l.message_size() > 0 && l.message_size() != rows)
      throw NumericalError("controller " + std::to_string(c) + ": message size " +
                           std::to_string(l.message_size()) + " is not its decision size " +
                           std::to_string(l.state_gain().rows()) + " plus its state part " +
                           std::to_string(l.state_message_size()));
    ao[uc + 1] = ao[uc] + l.augmented().A.rows();
    mo[uc + 1] = mo[uc] + l.message_size();
    to[uc + 1] = to[uc] + rows;
  }
  for (Index q = 0; q < nq; ++q)
    eo[static_cast<size_t>(q) + 1] = eo[static_cast<size_t>(q)] +
                                     estimators[static_cast<size_t>(q)].A().rows();
  const Index na = ao.back(), nm = mo.back(), ne = eo.back(), nx = model.total_states();
  const Index m0 = na, e0 = na + nm, p0 = na + nm + ne, n = p0 + nx, nt = to.back();
  // The column of e_x(k) of plant state row r, and which estimator covers output row y.
  std::vector<Index> ex_col(static_cast<size_t>(nx)),
      est_of_output(static_cast<size_t>(model.total_outputs()));
  for (Index q = 0; q < nq; ++q) {
    const auto& e = estimators[static_cast<size_t>(q)];
    for (Index r = 0; r < e.states(); ++r)
      ex_col[static_cast<size_t>(qx[static_cast<size_t>(q)] + r)] = e0 +
                                                                    eo[static_cast<size_t>(q)] + r;
    const Index ny_q = e.disturbance_model().Cd.rows();
    for (Index r = 0; r < ny_q; ++r)
      est_of_output[static_cast<size_t>(qy[static_cast<size_t>(q)] + r)] = q;
  }

  using Triplet = Eigen::Triplet<Scalar, Index>;
  std::vector<Triplet> base, theta, input;
  auto add = [](std::vector<Triplet>& t, Index r0, Index c0, const Matrix<Scalar>& M, Scalar sign) {
    for (Index c = 0; c < M.cols(); ++c)
      for (Index r = 0; r < M.rows(); ++r)
        if (M(r, c) != Scalar(0)) t.emplace_back(r0 + r, c0 + c, sign * M(r, c));
  };

  for (Index c = 0; c < Nc; ++c) {
    const auto uc = static_cast<size_t>(c);
    const auto& b = blocks[uc];
    const auto& l = *b.law;
    const auto& a = l.augmented();
    // With a state part in the message, theta_c = m_c = [decision ; state part] and its gains
    // are the message gains (the decision gains are their first rows).
    const bool state_part = l.state_message_size() > 0;
    const Matrix<Scalar> Kx = state_part ? l.message_state_gain() : l.state_gain();
    // The plant: x_a(k+1) = A x_a(k) + sum_j A_cj x_a,j(k) + sum_j B_cj du_j(k), du_j the first
    // n_uj rows of theta_j, A_cj the state couplings on neighbour j's augmented state.
    add(base, ao[uc], ao[uc], a.A, Scalar(1));
    for (const auto& sc : a.state_couplings)
      add(base, ao[uc], ao[static_cast<size_t>(sc.from)], sc.A, Scalar(1));
    add(input, ao[uc], to[uc], a.B, Scalar(1));
    for (const auto& cp : a.couplings)
      add(input, ao[uc], to[static_cast<size_t>(cp.from)], cp.B, Scalar(1));
    // The messages: m_c(k) = theta_c(k).
    if (l.message_size() > 0)
      add(input, m0 + mo[uc], to[uc], Matrix<Scalar>::Identity(l.message_size(), l.message_size()),
          Scalar(1));
    // theta_c = K_r Y^d - K_x x^_a - sum_l K_cl(1) m_l(k-1), the law on the estimates:
    // x^_a = x_a - [e_x(k) - e_x(k-1) ; C e_x(k)], Y^d = r - C_d d^ = C_d e_d (r = 0) at every
    // step of the horizon. The state part of a message is computed from x^_a as well.
    add(theta, to[uc], ao[uc], Kx, Scalar(-1));
    for (Index peer : l.neighbours())
      add(theta, to[uc], m0 + mo[static_cast<size_t>(peer)],
          state_part ? l.message_peer_gain(peer, 1) : l.peer_gain(peer, 1), Scalar(-1));
    const Matrix<Scalar> Kdx = Kx.leftCols(b.n);
    const Matrix<Scalar> Gx = Kdx + Kx.rightCols(b.ny) * b.C;  // on e_x(k)
    for (Index col = 0; col < b.n; ++col) {
      const Index ce = ex_col[static_cast<size_t>(b.xs + col)], cp = p0 + b.xs + col;
      for (Index r = 0; r < Gx.rows(); ++r) {
        if (Gx(r, col) != Scalar(0)) theta.emplace_back(to[uc] + r, ce, Gx(r, col));
        if (Kdx(r, col) != Scalar(0)) theta.emplace_back(to[uc] + r, cp, -Kdx(r, col));
      }
    }
    // K_r summed over the horizon's steps (Y^d is time-major: column s ny + r is r_r(k+s+1)).
    // A message's state part moves with Y^d too when it is a predicted trajectory.
    const Matrix<Scalar> Kr = state_part ? l.message_reference_gain() : l.reference_gain();
    const Index steps = b.ny > 0 ? Kr.cols() / b.ny : 0;
    Matrix<Scalar> KrS = Matrix<Scalar>::Zero(Kr.rows(), b.ny);
    for (Index s = 0; s < steps; ++s) KrS += Kr.middleCols(s * b.ny, b.ny);
    // Each estimator whose outputs overlap this block's: its C_d rows on e_d(k).
    Index y = b.ys;
    while (y < b.ys + b.ny) {
      const Index q = est_of_output[static_cast<size_t>(y)];
      const auto& e = estimators[static_cast<size_t>(q)];
      const Matrix<Scalar>& Cd = e.disturbance_model().Cd;
      const Index qy0 = qy[static_cast<size_t>(q)];
      const Index hi = std::min(b.ys + b.ny, qy0 + Cd.rows());
      if (Cd.cols() > 0) {
        const Matrix<Scalar> G = KrS.middleCols(y - b.ys, hi - y) * Cd.middleRows(y - qy0, hi - y);
        add(theta, to[uc], e0 + eo[static_cast<size_t>(q)] + e.states(), G, Scalar(1));
      }
      y = hi;
    }
  }
  // The estimators: e(k+1) = (I - L C) A e(k), and e_x(k) becomes e_x(k-1).
  for (Index q = 0; q < nq; ++q) {
    const auto uq = static_cast<size_t>(q);
    const auto& e = estimators[uq];
    const Index nz = e.A().rows();
    const Matrix<Scalar> E = (Matrix<Scalar>::Identity(nz, nz) - e.gain().L * e.C()) * e.A();
    add(base, e0 + eo[uq], e0 + eo[uq], E, Scalar(1));
    // State coupling: the prior uses the neighbours' a-posteriori estimates, so
    // e_q(k+1) += (I - L C) [A_qj ; 0] e_x,j(k) (estimator j is subsystem j's: place_estimators).
    if (!e.state_neighbours().empty()) {
      const Matrix<Scalar> ILC =
          (Matrix<Scalar>::Identity(nz, nz) - e.gain().L * e.C()).leftCols(e.states());
      Index col = 0;
      for (Index j : e.state_neighbours()) {
        const Index nxj = estimators[static_cast<size_t>(j)].states();
        add(base, e0 + eo[uq], e0 + eo[static_cast<size_t>(j)],
            Matrix<Scalar>(ILC * e.neighbour_A().middleCols(col, nxj)), Scalar(1));
        col += nxj;
      }
    }
    for (Index r = 0; r < e.states(); ++r)
      base.emplace_back(p0 + qx[uq] + r, e0 + eo[uq] + r, Scalar(1));
  }
  SparseMatrix<Scalar> M(n, n), T(nt, n), In(n, nt);
  M.setFromTriplets(base.begin(), base.end());
  T.setFromTriplets(theta.begin(), theta.end());
  In.setFromTriplets(input.begin(), input.end());
  // The du_j rows beyond n_uj of theta_j never act on the plant; In reads only the first ones.
  SparseMatrix<Scalar> loop = M + SparseMatrix<Scalar>(In * T);
  loop.makeCompressed();
  return loop;
}

template <typename Scalar>
ClosedLoopLayout closed_loop_with_estimators_layout(
    const Controller<Scalar>& controller, const std::vector<LocalEstimator<Scalar>>& estimators) {
  const CoupledModel<Scalar>& model = controller.model();
  const detail::EstimatorPlacement placement = detail::place_estimators(model, estimators);
  const Index nq = static_cast<Index>(estimators.size());
  // [x_a ; m(k-1)]: the controller's own loop, re-laid with the estimators as owners.
  const ClosedLoopLayout base = controller.closed_loop_layout();
  ClosedLoopLayout layout(base.scheme(), base.subsystems(), nq);
  for (const auto& seg : base.segments()) layout.append(seg.block, seg.owner, seg.range.size);
  for (Index j = 0; j < base.subsystems(); ++j)
    if (!base.listeners(j).empty()) layout.set_listeners(j, base.listeners(j));
  // e(k): per estimator [x - x^ ; -d^]; e_x(k-1): the state parts, in plant state order.
  for (Index q = 0; q < nq; ++q) {
    const auto& e = estimators[static_cast<size_t>(q)];
    layout.append(ZBlock::StateError, q, e.states());
    layout.append(ZBlock::DisturbanceError, q, e.A().rows() - e.states());
  }
  for (Index q = 0; q < nq; ++q) {
    if (placement.qx[static_cast<size_t>(q)] != layout.previous_errors().size)
      throw NumericalError("estimator " + std::to_string(q) + " does not follow its predecessor" +
                           " in plant state order");
    layout.append(ZBlock::PreviousStateError, q, estimators[static_cast<size_t>(q)].states());
  }
  return layout;
}

template <typename Scalar>
StabilityReport<Scalar> check_stability(const Controller<Scalar>& controller,
                                        const std::vector<LocalEstimator<Scalar>>& estimators,
                                        const SpectralOptions& options) {
  StabilityReport<Scalar> r;
  r.scheme = controller.scheme();
  const SparseMatrix<Scalar> sparse = closed_loop_with_estimators(controller, estimators);
  const MethodChoice choice = choose_method(sparse.rows(), sizeof(Scalar), options);
  SpectralResult<Scalar> s;
  if (choice.method == EigenMethod::Dense) {
    r.closed_loop = Matrix<Scalar>(sparse);
    s = dense_spectral_radius(r.closed_loop);
    s.note = choice.note;
  } else {
    s = spectral_radius(sparse, options);
  }
  detail::fill_report(std::move(s), sparse, r);
  r.layout = closed_loop_with_estimators_layout(controller, estimators);
  if (r.layout.size() != r.dimension)
    throw NumericalError("closed_loop_with_estimators_layout() has " +
                         std::to_string(r.layout.size()) + " entries, the loop " +
                         std::to_string(r.dimension) + " rows");
  return r;
}

template <typename Scalar>
Scalar estimation_error_radius(const std::vector<LocalEstimator<Scalar>>& estimators) {
  if (estimators.empty()) throw InvalidArgument("estimators", "are empty");
  const bool coupled = std::any_of(estimators.begin(), estimators.end(),
                                   [](const auto& e) { return !e.state_neighbours().empty(); });
  if (!coupled) {  // decoupled errors: each filter's (I - L C) A on its own, dense
    Scalar rho = 0;
    for (const auto& e : estimators) {
      const Index nz = e.A().rows();
      const Matrix<Scalar> E = (Matrix<Scalar>::Identity(nz, nz) - e.gain().L * e.C()) * e.A();
      if (nz > 0) rho = std::max(rho, std::abs(sorted_eigenvalues(E)(0)));
    }
    return rho;
  }
  // State coupling: e(k|k) = (I - L C) A_full e(k-1|k-1), A_full the estimators' own blocks
  // [[A_ii, Bd_i], [0, I]] on the diagonal and [A_ij ; 0] on estimator j's state columns,
  // estimators[j] the estimator of subsystem j. Assembled sparse from the estimators' blocks.
  const Index nq = static_cast<Index>(estimators.size());
  std::vector<Index> eo(static_cast<size_t>(nq) + 1, 0);
  for (Index q = 0; q < nq; ++q) {
    const auto& e = estimators[static_cast<size_t>(q)];
    if (e.id() != q)
      throw InvalidArgument(detail::indexed("estimators", q),
                            "is the estimator of subsystem " + std::to_string(e.id()) +
                                ": with state coupling give one estimator per subsystem, in order");
    eo[static_cast<size_t>(q) + 1] = eo[static_cast<size_t>(q)] + e.A().rows();
  }
  std::vector<Eigen::Triplet<Scalar, Index>> t;
  auto add = [&t](Index r0, Index c0, const Matrix<Scalar>& M) {
    for (Index c = 0; c < M.cols(); ++c)
      for (Index r = 0; r < M.rows(); ++r)
        if (M(r, c) != Scalar(0)) t.emplace_back(r0 + r, c0 + c, M(r, c));
  };
  for (Index q = 0; q < nq; ++q) {
    const auto& e = estimators[static_cast<size_t>(q)];
    const Index nz = e.A().rows();
    const Matrix<Scalar> ILC = Matrix<Scalar>::Identity(nz, nz) - e.gain().L * e.C();
    add(eo[static_cast<size_t>(q)], eo[static_cast<size_t>(q)], Matrix<Scalar>(ILC * e.A()));
    Index col = 0;
    for (Index j : e.state_neighbours()) {
      if (j < 0 || j >= nq)
        throw InvalidArgument(detail::indexed("estimators", q),
                              "uses the state of subsystem " + std::to_string(j) +
                                  ", which has no estimator here");
      const Index nxj = estimators[static_cast<size_t>(j)].states();
      if (col + nxj > e.neighbour_A().cols())
        throw InvalidArgument(detail::indexed("estimators", q),
                              "has neighbour blocks that do not match the states of estimator " +
                                  std::to_string(j));
      add(eo[static_cast<size_t>(q)], eo[static_cast<size_t>(j)],
          Matrix<Scalar>(ILC.leftCols(e.states()) * e.neighbour_A().middleCols(col, nxj)));
      col += nxj;
    }
    if (col != e.neighbour_A().cols())
      throw InvalidArgument(detail::indexed("estimators", q),
                            "has neighbour blocks that do not match its neighbours' states");
  }
  SparseMatrix<Scalar> E(eo.back(), eo.back());
  E.setFromTriplets(t.begin(), t.end());
  E.makeCompressed();
  const SpectralResult<Scalar> r = spectral_radius(E);  // dense when small, Arnoldi when large
  if (!r.converged)
    throw NumericalError("the coupled estimation error's spectral radius did not converge (" +
                         r.note + ")");
  return r.spectral_radius;
}

template <typename Scalar>
Matrix<Scalar> paper_form_closed_loop(const CoupledModel<Scalar>& model,
                                      const Tuning<Scalar>& tuning) {
  detail::require_input_coupled(model, "paper_form_closed_loop (eq. 25)");
  validate(tuning, model, Scheme::PlanningSet);
  const auto aug = augment(model);
  const Index N = model.subsystems();
  const Index Np = tuning.horizon.prediction, Nu = tuning.horizon.control;
  const bool literal = tuning.interaction == InteractionPrediction::PaperLiteral;
  // Row offsets of the stacked blocks: states (nx_i), predictions (Np nx_i), outputs
  // (Np ny_i), plans (Nu nu_j) and decisions (nu_j).
  std::vector<Index> xo, po, yo, uo, doff;
  Index nx = 0, np = 0, ny = 0, nuU = 0, nd = 0;
  for (Index i = 0; i < N; ++i) {
    xo.push_back(nx);
    po.push_back(np);
    yo.push_back(ny);
    uo.push_back(nuU);
    doff.push_back(nd);
    nx += aug.states(i);
    np += Np * aug.states(i);
    ny += Np * model.outputs(i);
    nuU += Nu * model.inputs(i);
    nd += model.inputs(i);
  }
  Matrix<Scalar> S = Matrix<Scalar>::Zero(np, nx), T = Matrix<Scalar>::Zero(np, np),
                 Cbar = Matrix<Scalar>::Zero(ny, np), Bbar = Matrix<Scalar>::Zero(np, nuU),
                 Bleft = Matrix<Scalar>::Zero(np, nuU), E = Matrix<Scalar>::Zero(nuU, nd),
                 Epsi = Matrix<Scalar>::Zero(nuU, nd);
  for (Index i = 0; i < N; ++i) {
    const auto& a = aug.subsystems[static_cast<size_t>(i)];
    const Index n = a.A.rows(), q = a.C.rows(), m = model.inputs(i);
    S.block(po[i], xo[i], Np * n, n) = prediction_S<Scalar>(a.A, Np);       // (14g-h)
    T.block(po[i], po[i], Np * n, Np * n) = prediction_T<Scalar>(a.A, Np);  // (14i-j)
    Cbar.block(yo[i], po[i], Np * q, Np * n) = repeat_diagonal<Scalar>(a.C, Np);
    const Matrix<Scalar> own = move_to_state_input<Scalar>(a.B, Np, Nu);
    Bbar.block(po[i], uo[i], own.rows(), own.cols()) = own;  // (14k-l)
    for (const auto& c : a.couplings) {                      // (14c-d)
      const Matrix<Scalar> blk = move_to_state_input<Scalar>(c.B, Np, Nu);
      Bleft.block(po[i], uo[c.from], blk.rows(), blk.cols()) = blk;
    }
    const Matrix<Scalar> Ei = planning_set_E<Scalar>(m, Nu, tuning.beta[static_cast<size_t>(i)]);
    E.block(uo[i], doff[i], Nu * m, m) = Ei;  // (14e-f)
    Epsi.block(uo[i], doff[i], Nu * m,
               m) = literal ? Ei : Matrix<Scalar>(plan_shift<Scalar>(m, Nu, 1) * Ei);
  }
  // Xi = diag(Kbar_i), Kbar_i = (Phi_ii^T Qbar Phi_ii + penalty)^-1 Phi_ii^T Qbar (eq. 23).
  const Matrix<Scalar> Phi = Cbar * T * Bbar * E;  // block diagonal: Phi_ii
  Matrix<Scalar> Xi = Matrix<Scalar>::Zero(nd, ny);
  for (Index i = 0; i < N; ++i) {
    const auto& w = tuning.weights[static_cast<size_t>(i)];
    const Index m = model.inputs(i), q = model.outputs(i);
    const Matrix<Scalar> Phii = Phi.block(yo[i], doff[i], Np * q, m);
    const Matrix<Scalar> Qbar = repeat_diagonal<Scalar>(w.Q, Np);
    const Matrix<Scalar> Ei = E.block(uo[i], doff[i], Nu * m, m);
    const Matrix<Scalar> penalty =
        tuning.move_penalty == MovePenalty::PaperPrinted
            ? w.R
            : Matrix<Scalar>(Ei.transpose() * repeat_diagonal<Scalar>(w.R, Nu) * Ei);
    const Matrix<Scalar> H = Phii.transpose() * Qbar * Phii + penalty;
    Xi.block(doff[i], yo[i], m, Np * q) = H.llt().solve(Phii.transpose() * Qbar);
  }
  const Matrix<Scalar> Theta = -Xi * Cbar * S;  // (24)
  const Matrix<Scalar> Psi = -Xi * Cbar * T * Bleft * Epsi;
  const Matrix<Scalar> A = aug.dense_A();  // an oracle for small plants: dense on purpose
  const Matrix<Scalar> B = aug.dense_B();
  const Index n = nx + np + 2 * nd;
  Matrix<Scalar> M = Matrix<Scalar>::Zero(n, n);
  // Block rows of (25): x, X(k,Np|k-1), dU(k|k), dU(k-1|k-1).
  M.block(0, 0, nx, nx) = A;
  M.block(0, nx + np, nx, nd) = B;
  M.block(nx, 0, np, nx) = S;
  M.block(nx, nx + np, np, nd) = T * Bbar * E;
  M.block(nx, nx + np + nd, np, nd) = T * Bleft * Epsi;
  M.block(nx + np, 0, nd, nx) = Theta * A;
  M.block(nx + np, nx + np, nd, nd) = Theta * B + Psi;
  M.block(nx + np + nd, nx + np, nd, nd).setIdentity();
  return M;
}

}  // namespace dmpc
