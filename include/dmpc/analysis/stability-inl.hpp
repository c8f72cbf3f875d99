// Analysis layer: the stability check (Theorem 6) and the paper-form closed loop (25)
// (definitions of stability.hpp).
#pragma once

#include <dmpc/analysis/stability.hpp>
#include <dmpc/prediction/prediction.hpp>

#include <Eigen/Cholesky>
#include <Eigen/Eigenvalues>

#include <algorithm>
#include <numeric>
#include <utility>
#include <vector>

namespace dmpc {

template <typename Scalar>
StabilityReport<Scalar> check_stability(const Controller<Scalar>& controller,
                                        const SpectralOptions& options) {
  StabilityReport<Scalar> r;
  r.scheme = controller.scheme();
  const SparseMatrix<Scalar> sparse = controller.closed_loop_sparse();
  if (sparse.rows() != sparse.cols())
    throw NumericalError("closed_loop_sparse() is " + detail::dims(sparse.rows(), sparse.cols()) +
                         ", not square");
  // Decides the method (and refuses a Dense request over the memory limit) before any dense
  // matrix is built.
  const MethodChoice choice = choose_method(sparse.rows(), sizeof(Scalar), options);
  SpectralResult<Scalar> s;
  if (choice.method == EigenMethod::Dense) {
    r.closed_loop = controller.closed_loop_matrix();
    if (r.closed_loop.rows() != sparse.rows() || r.closed_loop.cols() != sparse.cols())
      throw NumericalError("closed_loop_matrix() is " +
                           detail::dims(r.closed_loop.rows(), r.closed_loop.cols()) +
                           ", closed_loop_sparse() " + detail::dims(sparse.rows(), sparse.cols()));
    s = dense_spectral_radius(r.closed_loop);
    s.note = choice.note;
  } else {
    s = spectral_radius(sparse, options);
  }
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
  return r;
}

template <typename Scalar>
Matrix<Scalar> paper_form_closed_loop(const CoupledModel<Scalar>& model,
                                      const Tuning<Scalar>& tuning) {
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
