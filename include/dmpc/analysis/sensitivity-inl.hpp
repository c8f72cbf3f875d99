// Analysis layer: sensitivity of the stability certificate to beta_i and to the R scale
// (definitions of sensitivity.hpp; docs/stability_sensitivity.md).
#pragma once

#include <dmpc/analysis/sensitivity.hpp>
#include <dmpc/prediction/prediction.hpp>
#include <dmpc/prediction/responses.hpp>
#include <dmpc/solvers/riccati.hpp>

#include <Eigen/Cholesky>
#include <Eigen/Eigenvalues>

#include <algorithm>
#include <cmath>
#include <limits>
#include <string>
#include <utility>
#include <vector>

namespace dmpc {

namespace detail {

/// One unconstrained local law of LocalController::make (eq. 23), rebuilt with everything its
/// derivative needs. Tracked quantities z = [outputs over Np ; x(k+Np) with a terminal cost],
/// weighted by W = blkdiag(Qbar, P); plan = G theta (G = E(beta_i) for CP-DMPC, eq. 14e, else I).
///   H = (Zown G)' W (Zown G) + penalty,  K = H^-1 (W Zown G)',  K_x = K S_z,
///   K_ij(1) = K Z_ij Shift_s G_j   (the peers' moves rebuilt from their last message).
template <typename Scalar>
struct SensitivityLaw {
  AugmentedSubsystem<Scalar> aug;  // eq. (7)
  Matrix<Scalar> Q, R;             // the per-step weights of (11a)
  Matrix<Scalar> G;                // plan map of the own decision
  bool planning = false;           // CP-DMPC
  bool printed_penalty = false;    // MovePenalty::PaperPrinted (CP-DMPC only)
  bool terminal = false;           // TerminalCost::Riccati
  Index Np = 1, Nu = 1, nu = 0;
  std::vector<Index> neighbours;  // in(i), the order of aug.couplings
  Index message_size = 0;         // 0 when nobody listens
  Matrix<Scalar> Zown, Zplan, Sz, P, WZ, H, K, Kx;
  Eigen::LLT<Matrix<Scalar>> llt;
  Matrix<Scalar> Klqr, Acl;  // the terminal Riccati's gain and closed loop (for dP)
  // Per neighbour slot: Z_ij (the response to its moves), Shift_s, Shift_s G_j, K Z_ij, K_ij(1).
  std::vector<Matrix<Scalar>> Zpeer, shift, shift_G, KZ, peer;
};

/// The derivative of one law: dK_x and dK_ij(1) per neighbour; `zero` when nothing moves.
template <typename Scalar>
struct SensitivityLawDerivative {
  bool zero = true;
  Matrix<Scalar> dKx;
  std::vector<Matrix<Scalar>> dpeer;
};

/// dE/dbeta of the planning set E(beta) = [I ; beta I ; ... ; beta^(Nu-1) I] (eq. 14e):
/// block l is l beta^(l-1) I.
template <typename Scalar>
Matrix<Scalar> planning_set_dE(Index nu, Index Nu, Scalar beta) {
  Matrix<Scalar> dE = Matrix<Scalar>::Zero(Nu * nu, nu);
  Scalar p = Scalar(1);  // beta^(l-1)
  for (Index l = 1; l < Nu; ++l, p *= beta)
    dE.middleRows(l * nu, nu) = (Scalar(l) * p) * Matrix<Scalar>::Identity(nu, nu);
  return dE;
}

/// X = sum_k (A')^k Y A^k, the solution of the Stein equation X = A' X A + Y for a stable A,
/// by Smith's doubling (X <- X + A' X A, A <- A A: quadratic convergence).
template <typename Scalar>
Matrix<Scalar> solve_stein(const Matrix<Scalar>& A, const Matrix<Scalar>& Y) {
  Matrix<Scalar> X = Y, Ak = A, T;
  const Scalar eps = std::numeric_limits<Scalar>::epsilon();
  for (int it = 0; it < 64; ++it) {
    T.noalias() = Ak.transpose() * X * Ak;
    X += T;
    if (!T.allFinite()) break;
    if (T.cwiseAbs().maxCoeff() <= eps * X.cwiseAbs().maxCoeff()) return X;
    Ak = Ak * Ak;
  }
  throw NumericalError(
      "the derivative of the Riccati terminal cost did not converge (Stein equation of the "
      "Riccati closed loop, which must be stable)");
}

/// Builds law `id` of `model` (the merged one-subsystem model for CMPC) exactly as
/// LocalController::make does, in the same order of operations.
template <typename Scalar>
SensitivityLaw<Scalar> make_sensitivity_law(const CoupledModel<Scalar>& model, Index id,
                                            const Tuning<Scalar>& tuning, Scheme scheme) {
  SensitivityLaw<Scalar> L;
  const Index Np = tuning.horizon.prediction, Nu = tuning.horizon.control;
  L.Np = Np;
  L.Nu = Nu;
  L.planning = scheme == Scheme::PlanningSet;
  L.printed_penalty = L.planning && tuning.move_penalty == MovePenalty::PaperPrinted;
  L.terminal = tuning.terminal_cost == TerminalCost::Riccati;
  L.aug = augment(model, id);
  L.nu = model.inputs(id);
  L.neighbours = model.graph().in(id);
  const auto& w = tuning.weights[static_cast<size_t>(id)];
  L.Q = w.Q;
  L.R = w.R;
  auto plan_map_of = [&](Index j) -> Matrix<Scalar> {
    const Index nuj = model.inputs(j);
    if (L.planning) return planning_set_E<Scalar>(nuj, Nu, tuning.beta[static_cast<size_t>(j)]);
    return Matrix<Scalar>::Identity(Nu * nuj, Nu * nuj);
  };
  L.G = plan_map_of(id);
  L.message_size = model.graph().out(id).empty() ? 0 : L.G.cols();
  if (L.terminal) {
    L.P = solve_dare<Scalar>(L.aug.A, L.aug.B, L.aug.C.transpose() * w.Q * L.aug.C, w.R);
    // K_lqr = (R + B'PB)^-1 B'PA and A - B K_lqr, for the derivative of P.
    const Matrix<Scalar> BP = L.aug.B.transpose() * L.P;
    const Matrix<Scalar> S = w.R + BP * L.aug.B;
    L.Klqr = S.ldlt().solve(BP * L.aug.A);
    L.Acl = L.aug.A - L.aug.B * L.Klqr;
  }
  L.Zown = plan_response<Scalar>(L.aug.A, L.aug.C, L.aug.B, Np, Nu, L.terminal);
  L.Zplan = L.Zown * L.G;
  Matrix<Scalar> penalty;
  if (L.printed_penalty) {
    penalty = w.R;
  } else {
    penalty = Matrix<Scalar>::Zero(L.G.cols(), L.G.cols());
    for (Index l = 0; l < Nu; ++l) {
      const auto Gl = L.G.middleRows(l * L.nu, L.nu);
      penalty.noalias() += Gl.transpose() * w.R * Gl;
    }
  }
  L.WZ = weigh<Scalar>(L.Zplan, w.Q, L.P, Np);
  L.H.noalias() = L.Zplan.transpose() * L.WZ;
  L.H += penalty;
  L.llt.compute(L.H);
  if (L.llt.info() != Eigen::Success)
    throw NumericalError("the Hessian of subsystem " + std::to_string(id) +
                         " is not positive definite");
  L.K = L.llt.solve(L.WZ.transpose());
  L.Sz = state_response<Scalar>(L.aug.A, L.aug.C, Np, L.terminal);
  L.Kx.noalias() = L.K * L.Sz;
  const Index s = (L.planning && tuning.interaction == InteractionPrediction::PaperLiteral) ? 0 : 1;
  for (size_t k = 0; k < L.neighbours.size(); ++k) {
    const Index j = L.neighbours[k];
    const Matrix<Scalar> Gj = plan_map_of(j);
    const Matrix<Scalar> Zj = plan_response<Scalar>(L.aug.A, L.aug.C, L.aug.couplings[k].B, Np, Nu,
                                                    L.terminal);
    L.KZ.push_back(L.K * Zj);
    L.shift.push_back(plan_shift<Scalar>(model.inputs(j), Nu, s));
    L.shift_G.push_back(L.shift.back() * Gj);
    L.peer.push_back(L.KZ.back() * L.shift_G.back());
    L.Zpeer.push_back(Zj);
  }
  return L;
}

/// The derivative of law L when its own plan map moves by dG (null: fixed), its move weight by
/// dR (null: fixed; the terminal P follows through the Riccati equation) and the plan map of
/// neighbour slot k by dG_peer[k] (null: fixed).
template <typename Scalar>
SensitivityLawDerivative<Scalar> law_derivative(const SensitivityLaw<Scalar>& L,
                                                const Matrix<Scalar>* dG, const Matrix<Scalar>* dR,
                                                const std::vector<const Matrix<Scalar>*>& dG_peer) {
  SensitivityLawDerivative<Scalar> D;
  const size_t nn = L.neighbours.size();
  const Index rows = L.K.rows();
  const bool gain_moves = dG != nullptr || dR != nullptr;
  Matrix<Scalar> dK;
  if (gain_moves) {
    const Index nz = L.Zown.rows(), nd = L.G.cols();
    // dW = blkdiag(0, dP): dP = Acl' dP Acl + K_lqr' dR K_lqr (the Riccati equation
    // P = Acl' P Acl + K_lqr' R K_lqr + C'QC differentiated; K_lqr is optimal, so its own
    // derivative drops out).
    Matrix<Scalar> dP;
    if (L.terminal && dR) dP = solve_stein<Scalar>(L.Acl, L.Klqr.transpose() * (*dR) * L.Klqr);
    Matrix<Scalar> dZplan, dWZ = Matrix<Scalar>::Zero(nz, nd);
    if (dG) {
      dZplan = L.Zown * (*dG);
      dWZ += weigh<Scalar>(dZplan, L.Q, L.P, L.Np);
    }
    if (dP.size()) dWZ.bottomRows(dP.rows()).noalias() += dP * L.Zplan.bottomRows(dP.rows());
    // dH = dZ' W Z + Z' (W dZ + dW Z) + d(penalty).
    Matrix<Scalar> dH = L.Zplan.transpose() * dWZ;
    if (dG) dH.noalias() += dZplan.transpose() * L.WZ;
    if (L.printed_penalty) {
      if (dR) dH += *dR;
    } else {
      for (Index l = 0; l < L.Nu; ++l) {  // d(G' diag_Nu(R) G), block row by block row
        const auto Gl = L.G.middleRows(l * L.nu, L.nu);
        if (dG) {
          const auto dGl = dG->middleRows(l * L.nu, L.nu);
          const Matrix<Scalar> t = dGl.transpose() * L.R * Gl;
          dH += t + t.transpose();
        }
        if (dR) dH.noalias() += Gl.transpose() * (*dR) * Gl;
      }
    }
    // K = H^-1 F, F = WZ': dK = H^-1 (dF - dH K).
    dK = L.llt.solve(Matrix<Scalar>(dWZ.transpose() - dH * L.K));
    D.dKx.noalias() = dK * L.Sz;
    D.zero = false;
  } else {
    D.dKx = Matrix<Scalar>::Zero(rows, L.Sz.cols());
  }
  D.dpeer.resize(nn);
  for (size_t k = 0; k < nn; ++k) {
    // K_ij(1) = K Z_ij Shift G_j: d = dK Z_ij Shift G_j + K Z_ij Shift dG_j.
    Matrix<Scalar>& d = D.dpeer[k];
    if (gain_moves)
      d.noalias() = dK * (L.Zpeer[k] * L.shift_G[k]);
    else
      d = Matrix<Scalar>::Zero(L.peer[k].rows(), L.peer[k].cols());
    if (dG_peer.size() > k && dG_peer[k]) {
      d.noalias() += L.KZ[k] * (L.shift[k] * (*dG_peer[k]));
      D.zero = false;
    }
  }
  return D;
}

/// Every law of a controller (N for DMPC and CP-DMPC, one on the merged model for CMPC) and
/// where its blocks sit in z = [x ; m(k-1)] (conventions section 4).
template <typename Scalar>
struct SensitivitySystem {
  Scheme scheme = Scheme::Centralized;
  std::vector<SensitivityLaw<Scalar>> laws;
  std::vector<Index> xo, mo;  // N + 1 prefix sums of the augmented states and of the messages
  Index nx = 0, n = 0;
};

/// The size of z for `scheme`, from the sizes alone (before anything is built).
template <typename Scalar>
Index closed_loop_dimension(const CoupledModel<Scalar>& model, const Tuning<Scalar>& tuning,
                            Scheme scheme) {
  Index n = 0;
  for (Index i = 0; i < model.subsystems(); ++i) {
    n += model.states(i) + model.outputs(i);  // [dx_m ; y] (eq. 3)
    if (scheme != Scheme::Centralized && !model.graph().out(i).empty())
      n += scheme == Scheme::PlanningSet ? model.inputs(i)
                                         : tuning.horizon.control * model.inputs(i);
  }
  return n;
}

template <typename Scalar>
SensitivitySystem<Scalar> make_sensitivity_system(const CoupledModel<Scalar>& model,
                                                  const Tuning<Scalar>& tuning, Scheme scheme) {
  SensitivitySystem<Scalar> S;
  S.scheme = scheme;
  if (scheme == Scheme::Centralized) {
    S.laws.push_back(
        make_sensitivity_law<Scalar>(merge_subsystems(model), 0, merge_tuning(tuning), scheme));
  } else {
    for (Index i = 0; i < model.subsystems(); ++i)
      S.laws.push_back(make_sensitivity_law<Scalar>(model, i, tuning, scheme));
  }
  S.xo.assign(S.laws.size() + 1, 0);
  S.mo.assign(S.laws.size() + 1, 0);
  for (size_t i = 0; i < S.laws.size(); ++i) {
    S.xo[i + 1] = S.xo[i] + S.laws[i].aug.A.rows();
    S.mo[i + 1] = S.mo[i] + S.laws[i].message_size;
  }
  S.nx = S.xo.back();
  S.n = S.nx + S.mo.back();
  return S;
}

/// M (with_A, gains = the laws' K_x and K_ij(1)) or dM (derivatives: their dK_x, dK_ij(1)),
/// block by block as CentralizedMpc / DistributedMpc::closed_loop_sparse() build M:
///   x_i(k+1) = A_i x_i + sum_{j in {i} U in(i)} B_ij du_j,
///   du_j = first n_uj rows of theta_j = -K_x,j x_j - sum_{l in in(j)} K_jl(1) m_l(k-1),
///   m_i(k) = theta_i (when somebody listens to i).
template <typename Scalar>
Matrix<Scalar> assemble_closed_loop(
    const SensitivitySystem<Scalar>& S,
    const std::vector<SensitivityLawDerivative<Scalar>>* derivatives) {
  const bool value = derivatives == nullptr;
  auto zero = [&](size_t j) { return !value && (*derivatives)[j].zero; };
  auto kx = [&](size_t j) -> const Matrix<Scalar>& {
    return value ? S.laws[j].Kx : (*derivatives)[j].dKx;
  };
  auto peer = [&](size_t j, size_t k) -> const Matrix<Scalar>& {
    return value ? S.laws[j].peer[k] : (*derivatives)[j].dpeer[k];
  };
  if (S.scheme == Scheme::Centralized) {
    const auto& a = S.laws[0].aug;
    const Index nu = S.laws[0].nu;
    if (value) return a.A - a.B * kx(0).topRows(nu);
    if (zero(0)) return Matrix<Scalar>::Zero(a.A.rows(), a.A.cols());
    return -(a.B * kx(0).topRows(nu));
  }
  Matrix<Scalar> M = Matrix<Scalar>::Zero(S.n, S.n);
  for (size_t i = 0; i < S.laws.size(); ++i) {
    const auto& Li = S.laws[i];
    const auto& a = Li.aug;
    if (value) M.block(S.xo[i], S.xo[i], a.A.rows(), a.A.cols()) += a.A;
    auto input_terms = [&](size_t j, const Matrix<Scalar>& Bij) {
      if (zero(j)) return;
      const auto& Lj = S.laws[j];
      M.block(S.xo[i], S.xo[j], a.A.rows(), Lj.aug.A.rows()).noalias() -= Bij *
                                                                          kx(j).topRows(Lj.nu);
      for (size_t k = 0; k < Lj.neighbours.size(); ++k) {
        const auto l = static_cast<size_t>(Lj.neighbours[k]);
        M.block(S.xo[i], S.nx + S.mo[l], a.A.rows(), S.laws[l].message_size).noalias() -=
            Bij * peer(j, k).topRows(Lj.nu);
      }
    };
    input_terms(i, a.B);
    for (const auto& c : a.couplings) input_terms(static_cast<size_t>(c.from), c.B);
    if (Li.message_size > 0 && !zero(i)) {
      M.block(S.nx + S.mo[i], S.xo[i], Li.message_size, a.A.rows()) -= kx(i);
      for (size_t k = 0; k < Li.neighbours.size(); ++k) {
        const auto l = static_cast<size_t>(Li.neighbours[k]);
        M.block(S.nx + S.mo[i], S.nx + S.mo[l], Li.message_size, S.laws[l].message_size) -= peer(i,
                                                                                                 k);
      }
    }
  }
  return M;
}

/// The derivative of every law with respect to `p` (validated).
template <typename Scalar>
std::vector<SensitivityLawDerivative<Scalar>> law_derivatives(const SensitivitySystem<Scalar>& S,
                                                              const Tuning<Scalar>& tuning,
                                                              const SensitivityParameter& p) {
  std::vector<SensitivityLawDerivative<Scalar>> D(S.laws.size());
  if (p.kind == SensitivityParameter::Kind::RScale) {
    // d(s R_i)/ds = R_i for every law (CMPC: the merged block-diagonal R).
    for (size_t i = 0; i < S.laws.size(); ++i)
      D[i] = law_derivative<Scalar>(S.laws[i], nullptr, &S.laws[i].R, {});
    return D;
  }
  // beta_q moves E(beta_q): the own plan map of law q (eqs. 14e, 21-23) and the rebuilt plan
  // of q in every law that listens to q (eqs. 15-17; conventions section 3).
  const Index q = p.subsystem;
  const auto uq = static_cast<size_t>(q);
  const Matrix<Scalar> dE = planning_set_dE<Scalar>(S.laws[uq].nu, S.laws[uq].Nu, tuning.beta[uq]);
  for (size_t i = 0; i < S.laws.size(); ++i) {
    const auto& L = S.laws[i];
    if (i == uq) {
      D[i] = law_derivative<Scalar>(L, &dE, nullptr, {});
      continue;
    }
    const auto it = std::lower_bound(L.neighbours.begin(), L.neighbours.end(), q);
    if (it == L.neighbours.end() || *it != q) continue;  // does not listen to q: zero
    std::vector<const Matrix<Scalar>*> dG_peer(L.neighbours.size(), nullptr);
    dG_peer[static_cast<size_t>(it - L.neighbours.begin())] = &dE;
    D[i] = law_derivative<Scalar>(L, nullptr, nullptr, dG_peer);
  }
  return D;
}

/// The checks both entry points make before anything is built.
template <typename Scalar>
void check_sensitivity_input(const CoupledModel<Scalar>& model, const Tuning<Scalar>& tuning,
                             Scheme scheme, const SensitivityOptions& options) {
  detail::require_input_coupled(model, "the certificate sensitivity");
  if (options.max_dimension < 1) throw InvalidArgument("options.max_dimension", "must be >= 1");
  if (!(std::isfinite(options.tie_tolerance) && options.tie_tolerance > 0 &&
        options.tie_tolerance < 1))
    throw InvalidArgument("options.tie_tolerance", "must be finite and in (0, 1)");
  if (!(std::isfinite(options.max_condition) && options.max_condition >= 0))
    throw InvalidArgument("options.max_condition", "must be finite and >= 0");
  validate(options.limits);
  if (scheme != Scheme::Centralized && scheme != Scheme::Distributed &&
      scheme != Scheme::PlanningSet)
    throw InvalidArgument("scheme", "is not a Scheme value");
  validate(tuning, model, scheme);
  if (scheme == Scheme::PlanningSet) {
    // E(beta) and dE/dbeta (eq. 14e) must be finite: |beta|^(Nu-1) and (Nu-1) |beta|^(Nu-2)
    // within Scalar's range.
    const Index Nu = tuning.horizon.control;
    for (Index i = 0; i < model.subsystems(); ++i) {
      const double b = std::abs(static_cast<double>(tuning.beta[static_cast<size_t>(i)]));
      const double top = static_cast<double>(std::numeric_limits<Scalar>::max());
      const double lg = std::log(std::max(b, 1.0));
      if (Nu > 1 && (static_cast<double>(Nu - 1) * lg >= std::log(top) ||
                     std::log(static_cast<double>(Nu - 1)) + static_cast<double>(Nu - 2) * lg >=
                         std::log(top)))
        throw InvalidArgument(indexed("beta", i),
                              "is out of range: beta^(Nu-1) of the planning set (eq. 14e) or its "
                              "derivative overflows at Nu = " +
                                  std::to_string(Nu));
    }
  }
  check_work(model, tuning, scheme, options.limits);
  const Index n = closed_loop_dimension(model, tuning, scheme);
  if (n > options.max_dimension)
    throw InvalidArgument("options.max_dimension",
                          "the closed loop of " + std::string(to_string(scheme)) + " has " +
                              std::to_string(n) +
                              " states, more than the dense sensitivity "
                              "computation handles (" +
                              std::to_string(options.max_dimension) +
                              "); raise the limit (O(n^3) time, O(n^2) memory)");
}

template <typename Scalar>
void check_parameter(const CoupledModel<Scalar>& model, Scheme scheme,
                     const SensitivityParameter& p) {
  if (p.kind == SensitivityParameter::Kind::RScale) return;
  if (p.kind != SensitivityParameter::Kind::Beta)
    throw InvalidArgument("parameter.kind", "is not a SensitivityParameter::Kind value");
  if (scheme != Scheme::PlanningSet)
    throw InvalidArgument("parameter", std::string("beta enters only CP-DMPC (cpdmpc); ") +
                                           to_string(scheme) + " never reads it");
  if (p.subsystem < 0 || p.subsystem >= model.subsystems())
    throw InvalidArgument("parameter.subsystem",
                          "is " + std::to_string(p.subsystem) + ", the model has " +
                              std::to_string(model.subsystems()) + " subsystems");
}

}  // namespace detail

template <typename Scalar>
ClosedLoopDerivative<Scalar> closed_loop_derivative(const CoupledModel<Scalar>& model,
                                                    const Tuning<Scalar>& tuning, Scheme scheme,
                                                    const SensitivityParameter& parameter,
                                                    const SensitivityOptions& options) {
  detail::check_sensitivity_input(model, tuning, scheme, options);
  detail::check_parameter(model, scheme, parameter);
  const auto S = detail::make_sensitivity_system<Scalar>(model, tuning, scheme);
  const auto D = detail::law_derivatives<Scalar>(S, tuning, parameter);
  ClosedLoopDerivative<Scalar> r;
  r.closed_loop = detail::assemble_closed_loop<Scalar>(S, nullptr);
  r.derivative = detail::assemble_closed_loop<Scalar>(S, &D);
  return r;
}

template <typename Scalar>
CertificateSensitivity<Scalar> certificate_sensitivity(const CoupledModel<Scalar>& model,
                                                       const Tuning<Scalar>& tuning, Scheme scheme,
                                                       const SensitivityOptions& options) {
  using Complex = std::complex<Scalar>;
  using CVector = Eigen::Matrix<Complex, Eigen::Dynamic, 1>;
  detail::check_sensitivity_input(model, tuning, scheme, options);
  CertificateSensitivity<Scalar> r;
  r.scheme = scheme;
  r.beta_enters = scheme == Scheme::PlanningSet;
  r.condition_number = std::numeric_limits<Scalar>::infinity();  // until it is computed

  // The certificate as check_stability computes it: the controller's own closed loop.
  ControllerOptions<Scalar> copts;
  copts.limits = options.limits;
  const auto controller = make_controller(model, tuning, scheme, copts);
  const Matrix<Scalar> M = controller->closed_loop_matrix();
  r.dimension = M.rows();
  // The sensitivity code's own construction of M must reproduce it (it is what is
  // differentiated).
  const auto S = detail::make_sensitivity_system<Scalar>(model, tuning, scheme);
  const Matrix<Scalar> Ms = detail::assemble_closed_loop<Scalar>(S, nullptr);
  if (Ms.rows() != M.rows() || Ms.cols() != M.cols())
    throw NumericalError("the sensitivity code's closed loop is " +
                         detail::dims(Ms.rows(), Ms.cols()) + ", the controller's " +
                         detail::dims(M.rows(), M.cols()));
  const Scalar scale = std::max(Scalar(1), M.size() ? M.cwiseAbs().maxCoeff() : Scalar(0));
  r.reconstruction_error = M.size() ? (Ms - M).cwiseAbs().maxCoeff() / scale : Scalar(0);
  if (!(r.reconstruction_error <= std::sqrt(std::numeric_limits<Scalar>::epsilon())))
    throw NumericalError("the sensitivity code's closed loop differs from the controller's by " +
                         std::to_string(static_cast<double>(r.reconstruction_error)) +
                         " (relative): its gain construction is out of step with "
                         "LocalController::make");

  if (!r.beta_enters)
    r.note = std::string("beta does not enter ") + to_string(scheme) +
             ": only CP-DMPC's planning set and interaction prediction use it";
  // Not differentiable: no derivative is reported, the note says why.
  auto refuse = [&r](const std::string& why) {
    r.differentiable = false;
    r.note = r.note.empty() ? why : r.note + "; " + why;
    return r;
  };
  const Index n = M.rows();
  if (n == 0) return refuse("the closed loop is empty");
  Eigen::EigenSolver<Matrix<Scalar>> right(M, true);
  if (right.info() != Eigen::Success)
    throw NumericalError("the eigenvalue solver did not converge on the closed loop");
  const CVector ev = right.eigenvalues();
  Scalar rho = 0;
  for (Index i = 0; i < n; ++i) rho = std::max(rho, std::abs(ev(i)));
  r.spectral_radius = rho;
  if (!(rho > 0)) return refuse("rho = 0: |lambda| is not differentiable at 0");

  // The dominant eigenvalue (of a pair, the one with positive imaginary part) and every
  // eigenvalue within the tie tolerance of its modulus.
  const Scalar tie = static_cast<Scalar>(options.tie_tolerance) * rho;
  std::vector<Index> top;
  for (Index i = 0; i < n; ++i)
    if (std::abs(ev(i)) >= rho - tie) top.push_back(i);
  Index k = top.front();
  for (Index i : top)
    if (ev(i).imag() > ev(k).imag()) k = i;
  const Complex lambda = ev(k);
  r.dominant_eigenvalue = lambda;
  Index partner = -1;
  if (lambda.imag() > 0) {
    for (Index i : top)
      if (i != k && (partner < 0 || std::abs(ev(i) - std::conj(lambda)) <
                                        std::abs(ev(partner) - std::conj(lambda))))
        partner = i;
    if (partner >= 0 && !(std::abs(ev(partner) - std::conj(lambda)) <= tie)) partner = -1;
    r.conjugate_pair = partner >= 0;
  }
  Scalar next = -1;
  for (Index i = 0; i < n; ++i)
    if (i != k && i != partner) next = std::max(next, std::abs(ev(i)));
  r.modulus_gap = next < 0 ? Scalar(1) : std::max(Scalar(0), (rho - next) / rho);
  const size_t expected = lambda.imag() > 0 ? 2 : 1;
  if (top.size() > expected || (lambda.imag() > 0 && partner < 0))
    return refuse(std::to_string(top.size()) +
                  " eigenvalues share the largest modulus (within tie_tolerance) and are not one "
                  "conjugate pair: rho, their maximum, is not differentiable");

  // Left eigenvector u: M^T u = lambda u (w^H = u^T), from the eigenvalue of M^T closest to
  // lambda.
  Eigen::EigenSolver<Matrix<Scalar>> left(Matrix<Scalar>(M.transpose()), true);
  if (left.info() != Eigen::Success)
    throw NumericalError("the eigenvalue solver did not converge on the transposed closed loop");
  Index kl = 0;
  for (Index i = 1; i < n; ++i)
    if (std::abs(left.eigenvalues()(i) - lambda) < std::abs(left.eigenvalues()(kl) - lambda))
      kl = i;
  const CVector v = right.eigenvectors().col(k);
  const CVector u = left.eigenvectors().col(kl);
  const Complex uv = (u.array() * v.array()).sum();
  r.condition_number = u.norm() * v.norm() / std::abs(uv);
  const double max_condition =
      options.max_condition > 0
          ? options.max_condition
          : 0.01 / std::sqrt(static_cast<double>(std::numeric_limits<Scalar>::epsilon()));
  if (!(static_cast<double>(r.condition_number) <= max_condition))
    return refuse("the dominant eigenvalue is defective or nearly so (condition number " +
                  std::to_string(static_cast<double>(r.condition_number)) + " > max_condition " +
                  std::to_string(max_condition) + "): rho is not differentiable");
  r.differentiable = true;

  // d lambda = u^T dM v / (u^T v), d rho = Re(conj(lambda) d lambda) / |lambda|.
  const Matrix<Scalar> vr = v.real(), vi = v.imag();
  auto d_lambda = [&](const SensitivityParameter& p) {
    const auto D = detail::law_derivatives<Scalar>(S, tuning, p);
    const Matrix<Scalar> dM = detail::assemble_closed_loop<Scalar>(S, &D);
    const Matrix<Scalar> a = dM * vr, b = dM * vi;
    Complex num(0, 0);
    for (Index i = 0; i < n; ++i) num += u(i) * Complex(a(i, 0), b(i, 0));
    return num / uv;
  };
  auto d_rho = [&](const Complex& dl) { return std::real(std::conj(lambda) * dl) / rho; };
  const Complex ds = d_lambda(SensitivityParameter::r_scale());
  r.d_lambda_d_r_scale = ds;
  r.d_rho_d_r_scale = d_rho(ds);
  if (r.beta_enters) {
    std::vector<Scalar> drho;
    std::vector<Complex> dlam;
    for (Index i = 0; i < model.subsystems(); ++i) {
      const Complex dl = d_lambda(SensitivityParameter::beta(i));
      dlam.push_back(dl);
      drho.push_back(d_rho(dl));
    }
    r.d_rho_d_beta = std::move(drho);
    r.d_lambda_d_beta = std::move(dlam);
  }
  return r;
}

}  // namespace dmpc
