// Stability check of the unconstrained closed loop (Theorem 6, eqs. 25-27; conventions section 4).
#pragma once

#include <dmpc/analysis/spectral.hpp>
#include <dmpc/control/controller.hpp>
#include <dmpc/estimation/estimator.hpp>

#include <complex>
#include <string>
#include <vector>

namespace dmpc {

/// The verdict of check_stability on one controller (Theorem 6): the spectral radius of its
/// unconstrained linear closed loop and how it was computed.
template <typename Scalar>
struct StabilityReport {
  /// The controller checked.
  Scheme scheme = Scheme::Centralized;
  /// M of z(k+1) = M z(k), dense: filled only when the dense path ran (method == Dense);
  /// empty (0 x 0) after the sparse path. `dimension` is its size either way.
  Matrix<Scalar> closed_loop;
  /// Dense: all eigenvalues; sparse: the few of largest modulus the Krylov solver computed
  /// (SpectralOptions::eigenvalues). Sorted by decreasing modulus.
  ComplexVector<Scalar> eigenvalues;
  /// Not converged: the solver's best estimate (see SpectralResult::spectral_radius).
  Scalar spectral_radius = 0;
  /// converged && spectral_radius < 1 (asymptotic stability, Theorem 6): an unconverged
  /// estimate never certifies stability.
  bool stable = false;
  // The solver's facts (SpectralResult).
  EigenMethod method = EigenMethod::Dense;  ///< the method that ran (never Auto)
  /// The solver converged (SpectralResult::converged).
  bool converged = false;
  Scalar residual = 0;   ///< sparse: residual of the top Ritz pair (SpectralResult::residual)
  Index iterations = 0;  ///< Arnoldi iterations (restarts + 1), 0 for dense
  double tolerance = 0;  ///< sparse: the relative residual tolerance met (SpectralResult)
  Index dimension = 0;   ///< size of z
  Index nonzeros = 0;    ///< stored entries of closed_loop_sparse()
  std::string note;      ///< fallbacks, retries, why it did not converge
  /// Which entries of z are whose (controller.closed_loop_layout(), or
  /// closed_loop_with_estimators_layout for the check with estimators): the rows and columns
  /// of closed_loop, the components of an eigenvector. Its size() is `dimension`.
  ClosedLoopLayout layout;
};

/// The check for the controller as configured. The method follows `options` (Auto: dense up
/// to options.dense_max_dimension, else sparse; see choose_method): the sparse path runs the
/// Krylov solver on controller.closed_loop_sparse(); the dense one runs Eigen::EigenSolver on
/// controller.closed_loop_matrix(), kept in report.closed_loop. closed_loop_sparse() is always
/// built first: it gives dimension and nonzeros and decides the method before any dense
/// matrix exists. A Dense request over options.dense_memory_limit_bytes throws
/// InvalidArgument("method"); non-convergence is reported (converged = false, stable = false).
template <typename Scalar>
StabilityReport<Scalar> check_stability(const Controller<Scalar>& controller,
                                        const SpectralOptions& options = {});

/// The check of the controller with another plant in its loop (Controller::closed_loop_sparse_on):
/// for example the exact ZOH of a state-coupled plant (ZohPattern::Exact, with its fill-in)
/// against controllers built on the neighbour pattern, so that the pattern's approximation is
/// covered by the certificate. The method follows `options` as above; the dense path builds the
/// dense matrix from the sparse one.
template <typename Scalar>
StabilityReport<Scalar> check_stability(const Controller<Scalar>& controller,
                                        const CoupledModel<Scalar>& plant,
                                        const SpectralOptions& options = {});

/// The CP-DMPC closed-loop matrix in the paper's own form (25), state
/// [x(k); X(k,Np|k-1); dU(k|k); dU(k-1|k-1)], built from the stacked matrices of eq. (14)
/// (S, T, Cbar, Bbar, B<-, E), independently of the local controllers. The interaction term
/// uses the tuning's InteractionPrediction, so Psi = -Xi Cbar T B<- E' with E' the shifted E
/// by default (the printed (24) drops the minus sign that (23) implies).
template <typename Scalar>
Matrix<Scalar> paper_form_closed_loop(const CoupledModel<Scalar>& model,
                                      const Tuning<Scalar>& tuning);

/// The unconstrained linear closed loop of the plant model, the estimators and the controller
/// fed with the estimates (output feedback, issue 14), sparse: its nonzeros grow with the
/// number of couplings, as closed_loop_sparse() does.
///
/// The wiring it describes, at each sample k: every estimator updates with the measured outputs
/// y(k) and the inputs applied at k-1 (its own and its neighbours', exactly as applied); the
/// controller is stepped with the estimated state x^(k|k) (stacked) and with the reference
/// shifted by the estimated disturbance, r - C_d d^(k|k) (subsystem i's outputs by its own
/// C_d,i d^_i; the velocity-form law needs no other target: its embedded integrator holds any
/// steady input, so only the output target moves). The plant is controller.model().
///
/// `estimators`: either one per subsystem, estimators[i] built by LocalEstimator::make(model,
/// i, ...) (DMPC, CP-DMPC, or CMPC fed the stacked local estimates), or one built by
/// LocalEstimator::centralized(model, ...) (CMPC, or distributed controllers each fed its
/// part of the centralized estimate). With or without a disturbance model.
///
/// State z = [x_a ; m(k-1) ; e(k) ; e_x(k-1)]: x_a the plant's augmented state of eq. (7) in
/// the controller's coordinates (as in closed_loop_sparse(): per subsystem, or the merged one
/// for CMPC), m the messages, e = [x - x^ ; 0 - d^] each estimator's a-posteriori error (the
/// plant has d = 0) and e_x(k-1) its state part one sample earlier, stacked in plant state order
/// (the controller differences x^(k) - x^(k-1)). With the applied inputs known to the filters
/// each error obeys e(k+1) = (I - L C) A e(k) on its own; the matrix is block triangular, and
/// its spectrum is that of closed_loop_sparse(), of the filters and n_x zeros (the separation
/// principle; tests/test_output_feedback.cpp checks it against a simulation of the objects).
///
/// State coupling (issue 11): the plant rows carry the blocks A_ij on neighbour j's augmented
/// state (as closed_loop_sparse() does), a controller's message is [decision ; state part]
/// with the message gains (message_state_gain(), message_peer_gain(j, 1)) applied to the
/// estimate, so its rows get the same error columns, and each local filter is fed its
/// neighbours' a-posteriori estimates of k-1: the errors are coupled,
/// e_i(k+1) = (I - L_i C_i) ([[A_ii, Bd], [0, I]] e_i(k) + sum_j [A_ij ; 0] e_x,j(k)), and
/// the filters' part of the spectrum is that of this coupled matrix (estimation_error_radius).
/// Measured disturbances do not enter: w is known to the filters and the controllers.
/// Throws InvalidArgument naming "estimators" (none, or neither of the two forms; or
/// estimators with a disturbance model for a controller that sends its state trajectory,
/// StateMessage::Trajectory, whose reference shift is not modelled), "estimators[q]" (the
/// wrong subsystem or sizes), "estimators[q].A", ".B", ".neighbour_B", ".state_neighbours",
/// ".neighbour_A", ".F" or ".C" (an estimator built on a different model than the
/// controller's).
template <typename Scalar>
SparseMatrix<Scalar> closed_loop_with_estimators(
    const Controller<Scalar>& controller, const std::vector<LocalEstimator<Scalar>>& estimators);

/// The layout of the state z = [x_a ; m(k-1) ; e(k) ; e_x(k-1)] of
/// closed_loop_with_estimators(controller, estimators): the first two parts are
/// controller.closed_loop_layout() (states(), messages()); errors() holds per estimator q its
/// StateError (x - x^, estimators[q].states() entries) and then its DisturbanceError (-d^, the
/// rest of estimators[q].A()), previous_errors() per estimator its PreviousStateError
/// (e_x(k-1), in plant state order). Its size() is the matrix's. O(N + couplings); validates
/// the estimators as closed_loop_with_estimators does and throws the same errors.
template <typename Scalar>
ClosedLoopLayout closed_loop_with_estimators_layout(
    const Controller<Scalar>& controller, const std::vector<LocalEstimator<Scalar>>& estimators);

/// check_stability of the loop with estimators: the spectral radius of
/// closed_loop_with_estimators(controller, estimators), dense or sparse as `options` say
/// (closed_loop is filled on the dense path). Throws as closed_loop_with_estimators.
template <typename Scalar>
StabilityReport<Scalar> check_stability(const Controller<Scalar>& controller,
                                        const std::vector<LocalEstimator<Scalar>>& estimators,
                                        const SpectralOptions& options = {});

/// The spectral radius of the estimators' a-posteriori error dynamics: the filters' part of
/// the spectrum of closed_loop_with_estimators. Without state coupling the errors are
/// decoupled: the largest radius of the matrices (I - L C) A (each dense, of its own size).
/// With state coupling (some estimator has state_neighbours()) they are coupled,
/// e(k|k) = (I - L C) A_full e(k-1|k-1) with [A_ij ; 0] on neighbour j's state columns: the
/// radius of that matrix, assembled sparse from the estimators' blocks (estimators[j] must be
/// subsystem j's) and computed by spectral_radius (dense when small, Arnoldi when large).
/// Throws InvalidArgument naming "estimators" when there are none, "estimators[q]" when the
/// estimators are not one per subsystem in order (state coupling), NumericalError when the
/// sparse solver does not converge.
template <typename Scalar>
Scalar estimation_error_radius(const std::vector<LocalEstimator<Scalar>>& estimators);

#ifndef DMPC_HEADER_ONLY
extern template StabilityReport<double> check_stability(const Controller<double>&,
                                                        const SpectralOptions&);
extern template StabilityReport<float> check_stability(const Controller<float>&,
                                                       const SpectralOptions&);
extern template StabilityReport<double> check_stability(const Controller<double>&,
                                                        const CoupledModel<double>&,
                                                        const SpectralOptions&);
extern template StabilityReport<float> check_stability(const Controller<float>&,
                                                       const CoupledModel<float>&,
                                                       const SpectralOptions&);
extern template Matrix<double> paper_form_closed_loop(const CoupledModel<double>&,
                                                      const Tuning<double>&);
extern template Matrix<float> paper_form_closed_loop(const CoupledModel<float>&,
                                                     const Tuning<float>&);
extern template SparseMatrix<double> closed_loop_with_estimators(
    const Controller<double>&, const std::vector<LocalEstimator<double>>&);
extern template SparseMatrix<float> closed_loop_with_estimators(
    const Controller<float>&, const std::vector<LocalEstimator<float>>&);
extern template ClosedLoopLayout closed_loop_with_estimators_layout(
    const Controller<double>&, const std::vector<LocalEstimator<double>>&);
extern template ClosedLoopLayout closed_loop_with_estimators_layout(
    const Controller<float>&, const std::vector<LocalEstimator<float>>&);
extern template StabilityReport<double> check_stability(const Controller<double>&,
                                                        const std::vector<LocalEstimator<double>>&,
                                                        const SpectralOptions&);
extern template StabilityReport<float> check_stability(const Controller<float>&,
                                                       const std::vector<LocalEstimator<float>>&,
                                                       const SpectralOptions&);
extern template double estimation_error_radius(const std::vector<LocalEstimator<double>>&);
extern template float estimation_error_radius(const std::vector<LocalEstimator<float>>&);
#endif

}  // namespace dmpc

#ifdef DMPC_HEADER_ONLY
#include "stability-inl.hpp"
#endif
