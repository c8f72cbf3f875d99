// Sensitivity of the stability certificate (issue 15, part 3): the derivative of the spectral
// radius of the unconstrained closed loop (Theorem 6, conventions section 4) with respect to
// the planning-set parameters beta_i (eqs. 13-23) and to a common scale of the move weights R_i
// (11a), by first-order eigenvalue perturbation with the derivative of the closed-loop matrix
// taken analytically (docs/stability_sensitivity.md).
#pragma once

#include <dmpc/analysis/spectral.hpp>
#include <dmpc/control/controller.hpp>

#include <complex>
#include <optional>
#include <string>
#include <vector>

namespace dmpc {

/// The tuning parameter a derivative is taken with respect to.
struct SensitivityParameter {
  /// Which parameter.
  enum class Kind {
    Beta,    ///< beta_i of subsystem `subsystem` (CP-DMPC only: eqs. 13-17)
    RScale,  ///< s in R_i -> s R_i for every subsystem at once, at s = 1 (all schemes)
  };
  /// Beta or RScale.
  Kind kind = Kind::RScale;
  /// The i of beta_i (Beta only).
  Index subsystem = 0;
  /// d/d beta_i.
  static SensitivityParameter beta(Index i) { return {Kind::Beta, i}; }
  /// d/ds of R_i -> s R_i (every i) at s = 1.
  static SensitivityParameter r_scale() { return {Kind::RScale, 0}; }
};

/// What the sensitivity computation may cost and when a derivative is refused.
struct SensitivityOptions {
  /// Largest closed loop (the size of z) handled: the computation is dense (two
  /// Eigen::EigenSolver runs with eigenvectors, O(n^3) time, and one dense n x n matrix per
  /// parameter, O(n^2) memory). The default is check_stability's dense limit
  /// (SpectralOptions::dense_max_dimension). A larger loop throws InvalidArgument naming
  /// "options.max_dimension".
  Index max_dimension = 1500;
  /// Two eigenvalues whose moduli differ by less than tie_tolerance * rho (and that are not a
  /// complex-conjugate pair) are tied for the spectral radius: rho = max of their moduli is
  /// then not differentiable and no derivative is reported. In (0, 1).
  double tie_tolerance = 1e-8;
  /// The dominant eigenvalue counts as defective (not differentiable) when its condition
  /// number |u| |v| / |u^T v| exceeds this; 0: 0.01 / sqrt(machine epsilon of Scalar)
  /// (6.7e5 in double, 29 in float). A defective eigenvalue computed in floating point shows
  /// a condition number near 1 / sqrt(epsilon).
  double max_condition = 0;
  /// What building one controller may cost (passed to make_controller).
  WorkLimits limits;
};

/// The closed-loop matrix M of z(k+1) = M z(k) (conventions section 4, the z of
/// Controller::closed_loop_matrix()) and its derivative dM/dtheta for one parameter.
template <typename Scalar>
struct ClosedLoopDerivative {
  /// M, rebuilt by the sensitivity code's own construction of the gains (which
  /// certificate_sensitivity checks against the controller's closed_loop_matrix()).
  Matrix<Scalar> closed_loop;
  /// dM/dtheta, from the derivative of that construction (same size as closed_loop).
  Matrix<Scalar> derivative;
};

/// The closed loop of `scheme` for this model and tuning and its derivative with respect to
/// `parameter`, both dense. The gains are those of LocalController::make (eq. 23 with the
/// planning set E(beta_i) of eq. 14e, the move penalty and interaction prediction of the
/// tuning, the optional Riccati terminal cost) and the derivative is analytic: dE/dbeta,
/// dH = d(Z'WZ + penalty), dK = H^-1 (dF - dH K) for K = H^-1 F, the peers' reconstruction
/// matrices du_j(k+l|k-1) = beta_j^(l+s) d_j(k-1) and, with TerminalCost::Riccati, dP from the
/// Stein equation dP = Acl' dP Acl + K_lqr' dR K_lqr of the Riccati equation.
/// Throws InvalidArgument naming the field for a bad model or tuning (as validate: e.g.
/// "beta[1]" not finite; for CP-DMPC also "beta[i]" so large that beta^(Nu-1) overflows
/// Scalar), "parameter" for Beta under a scheme that has no beta (CMPC, DMPC),
/// "parameter.subsystem" for a subsystem out of range, "options.<field>" for bad options or a
/// closed loop larger than options.max_dimension.
template <typename Scalar>
ClosedLoopDerivative<Scalar> closed_loop_derivative(const CoupledModel<Scalar>& model,
                                                    const Tuning<Scalar>& tuning, Scheme scheme,
                                                    const SensitivityParameter& parameter,
                                                    const SensitivityOptions& options = {});

/// The sensitivity of the certificate rho = spectral radius of M (check_stability) of one
/// controller. With lambda the dominant eigenvalue, v and u its right and left eigenvectors
/// (M v = lambda v, M^T u = lambda u):
///   d lambda = u^T dM v / (u^T v),   d rho = Re(conj(lambda) d lambda) / |lambda|.
/// A complex-conjugate dominant pair is fine (both give the same d rho); a tie of moduli
/// between eigenvalues that are not conjugates, a defective (or numerically defective)
/// dominant eigenvalue and rho = 0 are not differentiable: `differentiable` is false, `note`
/// says why, and no derivative is reported.
template <typename Scalar>
struct CertificateSensitivity {
  /// The controller.
  Scheme scheme = Scheme::Centralized;
  /// rho, the spectral radius of the controller's closed_loop_matrix() (dense eigenvalues).
  Scalar spectral_radius = 0;
  /// The dominant eigenvalue lambda (|lambda| = rho); of a conjugate pair, the one with
  /// positive imaginary part.
  std::complex<Scalar> dominant_eigenvalue{0, 0};
  /// lambda is one of a complex-conjugate pair.
  bool conjugate_pair = false;
  /// (rho - |mu|) / rho for the largest modulus |mu| among the other eigenvalues (the
  /// conjugate partner excluded); 0 for a tie, 1 when there is no other eigenvalue.
  Scalar modulus_gap = 0;
  /// The condition number |u| |v| / |u^T v| of lambda (1 for a normal matrix); infinite when
  /// it was not computed (rho = 0, or a tie).
  Scalar condition_number = 0;
  /// rho is differentiable at this tuning (see the class comment); else `note` says why.
  bool differentiable = false;
  /// True for CP-DMPC only: beta_i enters nothing else (the CMPC and DMPC laws never read it).
  bool beta_enters = false;
  /// d rho / d beta_i, one per subsystem: set for CP-DMPC when differentiable, else empty
  /// (nullopt): beta does not enter (CMPC, DMPC) or rho is not differentiable.
  std::optional<std::vector<Scalar>> d_rho_d_beta;
  /// d lambda / d beta_i, alongside d_rho_d_beta.
  std::optional<std::vector<std::complex<Scalar>>> d_lambda_d_beta;
  /// d rho / ds for R_i -> s R_i (every i) at s = 1; nullopt when not differentiable.
  std::optional<Scalar> d_rho_d_r_scale;
  /// d lambda / ds, alongside d_rho_d_r_scale.
  std::optional<std::complex<Scalar>> d_lambda_d_r_scale;
  /// The size of z.
  Index dimension = 0;
  /// max |M_sens - M| / max(1, max |M|) of the sensitivity code's M against the controller's
  /// closed_loop_matrix(); over sqrt(epsilon) throws NumericalError.
  Scalar reconstruction_error = 0;
  /// Why not differentiable; what beta does under this scheme.
  std::string note;
};

/// The sensitivity of the certificate of `scheme` for this model and tuning: builds the
/// controller (make_controller with options.limits), takes rho and the dominant eigenpair of
/// its closed_loop_matrix() and the analytic dM/dtheta of closed_loop_derivative for every
/// beta_i (CP-DMPC) and for the R scale. Throws as closed_loop_derivative; NumericalError if
/// the eigenvalue solver fails or the sensitivity code's M disagrees with the controller's.
template <typename Scalar>
CertificateSensitivity<Scalar> certificate_sensitivity(const CoupledModel<Scalar>& model,
                                                       const Tuning<Scalar>& tuning, Scheme scheme,
                                                       const SensitivityOptions& options = {});

/// "first-order eigenvalue perturbation": the method, as dmpc-stability --sensitivity prints it.
inline const char* sensitivity_method() { return "first-order eigenvalue perturbation"; }

#ifndef DMPC_HEADER_ONLY
extern template ClosedLoopDerivative<double> closed_loop_derivative(const CoupledModel<double>&,
                                                                    const Tuning<double>&, Scheme,
                                                                    const SensitivityParameter&,
                                                                    const SensitivityOptions&);
extern template ClosedLoopDerivative<float> closed_loop_derivative(const CoupledModel<float>&,
                                                                   const Tuning<float>&, Scheme,
                                                                   const SensitivityParameter&,
                                                                   const SensitivityOptions&);
extern template CertificateSensitivity<double> certificate_sensitivity(const CoupledModel<double>&,
                                                                       const Tuning<double>&,
                                                                       Scheme,
                                                                       const SensitivityOptions&);
extern template CertificateSensitivity<float> certificate_sensitivity(const CoupledModel<float>&,
                                                                      const Tuning<float>&, Scheme,
                                                                      const SensitivityOptions&);
#endif

}  // namespace dmpc

#ifdef DMPC_HEADER_ONLY
#include "sensitivity-inl.hpp"
#endif
