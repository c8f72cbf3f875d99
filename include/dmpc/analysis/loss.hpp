// Mean-square stability of DMPC and CP-DMPC under message loss (issue 13, part 1): the
// unconstrained closed loop as a Markov jump linear system whose mode is the age of the newest
// message on every link. And the single-failure modes (issue 13, part 4): the loop after a
// local controller has died and the plant holds its input.
#pragma once

#include <dmpc/analysis/spectral.hpp>
#include <dmpc/control/controller.hpp>
#include <dmpc/estimation/estimator.hpp>

#include <cstdint>
#include <string>
#include <utility>
#include <vector>

namespace dmpc {

/// How check_mean_square computes its numbers.
enum class LossMethod {
  Auto,        ///< Exact up to LossOptions::exact_max_dimension, else MonteCarlo
  Exact,       ///< the spectral radii of the moment operators, by Arnoldi on the operators
  MonteCarlo,  ///< an estimate from random loss sequences, with a confidence interval
};
/// "auto", "exact" or "monte_carlo".
const char* to_string(LossMethod method);

/// Settings of check_mean_square and max_loss.
struct LossOptions {
  /// Exact, MonteCarlo, or Auto (Exact when the second-moment operator's dimension,
  /// modes x n^2, is at most exact_max_dimension).
  LossMethod method = LossMethod::Auto;
  /// The largest modes x n^2 Auto computes exactly (the operator is applied as a map, never
  /// formed: memory about (modes x n^2) x 25 numbers for the Krylov basis).
  double exact_max_dimension = 2e6;
  /// Arnoldi: relative residual of the dominant Ritz value.
  double tolerance = 1e-11;
  /// Arnoldi: restarts.
  Index max_iterations = 3000;
  /// Monte Carlo: independent loss sequences, each simulated for `steps` samples from a random
  /// initial state; the growth rate is read over the second half. Where the modes differ
  /// widely the second moment is carried by rare long runs of loss, and the estimate is low
  /// (optimistic) and its interval too narrow (docs/faults.md): prefer Exact.
  Index paths = 2000;
  /// Monte Carlo: the paths are split into this many groups for the confidence interval.
  Index batches = 20;
  /// Monte Carlo: samples per path (>= 4).
  Index steps = 200;
  /// Monte Carlo: the seed of the loss sequences and of the initial state.
  std::uint64_t seed = 1;
  /// max_loss: the bisection stops when the bracket is narrower than this.
  double loss_tolerance = 1e-4;
  /// A fixed delay of `delay` samples on every link: the message broadcast at sample k - 1 can
  /// first be used at sample k + delay, with age delay + 1 (0: no delay). The ages are then
  /// delay + 1..Nu + 1 and the chain is a' = delay + 1 with probability 1 - p, else
  /// min(a + 1, Nu + 1). With delay >= Nu no message is ever usable: the loop is the one
  /// without messages (every age Nu + 1), whatever the loss. (With the shifted interaction
  /// reading, the default, a message of age Nu has nothing left either, peer_gain(j, Nu) = 0,
  /// so delay = Nu - 1 gives that loop too.) In 0..kMaxDelay (InvalidArgument
  /// "options.delay").
  Index delay = 0;
  /// The largest `delay` accepted, in samples (any delay >= Nu gives the same loop).
  static constexpr Index kMaxDelay = 1000000;
};

/// The verdict under independent message loss (every link i <- j loses each sample's message
/// with its probability; the receiver uses the newest message it has, of age a, shifted by a as
/// the controllers do; after Nu samples without one nothing of it is left), with every message
/// LossOptions::delay samples late.
template <typename Scalar>
struct MeanSquareReport {
  /// The loss probability of every link (the largest one when they differ).
  Scalar loss = 0;
  /// sqrt(rho(T2)), T2 the second-moment operator: mean-square stable iff < 1. At loss 0 it
  /// equals the nominal spectral radius (check_stability); with a delay d, the spectral radius
  /// of the one mode with every age d + 1 (Nu + 1 when d >= Nu).
  Scalar spectral_radius = 0;
  /// rho(T1), T1 the first-moment operator: the mean converges iff < 1.
  Scalar mean_spectral_radius = 0;
  /// Exact: converged and spectral_radius < 1. MonteCarlo: the upper end of the confidence
  /// interval < 1.
  bool stable = false;
  /// The method that ran (never Auto).
  LossMethod method = LossMethod::Exact;
  /// Exact: Arnoldi converged for both operators. MonteCarlo: true.
  bool converged = false;
  /// MonteCarlo: the lower end of a 95 % confidence interval of spectral_radius (mean of the
  /// batches' rates - 2 standard errors); Exact: spectral_radius.
  Scalar confidence_low = 0;
  /// The upper end of that interval (+ 2 standard errors); Exact: spectral_radius.
  Scalar confidence_high = 0;
  /// Links (i listens to j).
  Index links = 0;
  /// Modes: (Nu + 1 - min(delay, Nu))^links, as a double (it may not fit an Index).
  double modes = 0;
  /// The size n of the extended state [augmented states; the last Nu messages of every
  /// sender] (the same for every delay: the messages of ages 1..delay are still on their way).
  Index dimension = 0;
  /// LossOptions::delay of the check.
  Index delay = 0;
  /// The check with estimators: estimation_error_radius(estimators), the filters' part, which
  /// the loss does not change. 0 for the check without estimators.
  Scalar estimation_error_radius = 0;
  std::string note;  ///< why Auto chose Monte Carlo, non-convergence
};

/// The links of a distributed controller in the order of per-link loss probabilities:
/// (receiver i, sender j) for i = 0..N-1, j over local(i).neighbours().
template <typename Scalar>
std::vector<std::pair<Index, Index>> loss_links(const DistributedMpc<Scalar>& controller);

/// The closed-loop matrix of one mode: z(k+1) = M(ages) z(k) for the extended state
/// z = [x_aug,0 ; ... ; x_aug,N-1 ; m_j(k-1), ..., m_j(k-Nu) for every sender j], with
/// `ages[l]` in 1..Nu+1 the age of the newest message on link l (loss_links order; Nu+1:
/// nothing usable). A fixed delay d does not change the matrices, only which ages occur
/// (d + 1..Nu + 1). For tests and for users who want the modes themselves.
template <typename Scalar>
Matrix<Scalar> loss_mode_matrix(const DistributedMpc<Scalar>& controller,
                                const std::vector<Index>& ages);

/// Mean-square check with one loss probability for every link. `controller` must be DMPC or
/// CP-DMPC (InvalidArgument "controller" otherwise); `loss` in [0, 1] ("loss").
template <typename Scalar>
MeanSquareReport<Scalar> check_mean_square(const Controller<Scalar>& controller,
                                           detail::NonDeduced<Scalar> loss,
                                           const LossOptions& options = {});
/// The same with one probability per link (loss_links order, "link_loss").
template <typename Scalar>
MeanSquareReport<Scalar> check_mean_square(const Controller<Scalar>& controller,
                                           const std::vector<Scalar>& link_loss,
                                           const LossOptions& options = {});

/// Mean-square check of the loop with estimators (output feedback, issue 14), wired as
/// closed_loop_with_estimators() describes, under the loss of check_mean_square: `estimators`
/// one per subsystem or one centralized, validated as there (InvalidArgument naming
/// "estimators", "estimators[q]", ...).
///
/// The filters read the applied inputs, not the messages, so their errors obey
/// e(k+1) = F e(k), F = blockdiag((I - L_q C_q) A_q), whatever the loss: the jump system in
/// [z ; e] is block triangular with a mode-independent lower block. Its moment operators are
/// then block triangular too, with the diagonal blocks T2 (the controllers' loop, as without
/// estimators), Y_m -> sum_m P(m, m') M_m Y_m F' on the cross moments E[z e' 1{m}] (the
/// spectrum of T1 times that of F) and X -> F X F'. So
///   spectral_radius = max(sqrt(rho(T2)), sqrt(rho(T1) rho(F)), rho(F)),
///   mean_spectral_radius = max(rho(T1), rho(F)),
/// with rho(F) = estimation_error_radius(estimators) (reported). At loss 0 without delay this
/// is check_stability(controller, estimators).spectral_radius. Monte Carlo: the interval of the
/// controllers' part, each end combined the same way. Filters that read their neighbours'
/// inputs from the messages would couple e to the loss; that wiring is not modelled.
template <typename Scalar>
MeanSquareReport<Scalar> check_mean_square(const Controller<Scalar>& controller,
                                           const std::vector<LocalEstimator<Scalar>>& estimators,
                                           detail::NonDeduced<Scalar> loss,
                                           const LossOptions& options = {});

/// The largest common loss probability at which the loop is still mean-square stable.
template <typename Scalar>
struct MaxLossReport {
  /// Stable for every p in [0, max_loss] on the scan, and unstable just above (within
  /// loss_tolerance); 0 when unstable at p = 0, 1 when stable at p = 1.
  Scalar max_loss = 0;
  bool stable_without_loss = false;  ///< mean-square stable at p = 0 (= nominally stable)
  /// Stable at p = 1 (no message ever arrives); only known when the scan got there.
  bool stable_at_total_loss = false;
  /// The method of the verdicts (never Auto).
  LossMethod method = LossMethod::Exact;
  Index evaluations = 0;  ///< check_mean_square calls
};

/// max_loss by a scan of p = 0, 0.05, ..., 1 to the first unstable point, then bisection
/// between it and the last stable one to options.loss_tolerance (each verdict with the Arnoldi
/// tolerance max(options.tolerance, 1e-8)), with options.delay at every p. The scan finds the
/// first crossing even where the radius is not monotone in p.
template <typename Scalar>
MaxLossReport<Scalar> max_loss(const Controller<Scalar>& controller,
                               const LossOptions& options = {});
/// max_loss of the loop with estimators (the check with estimators above at every p). The
/// filters' part does not depend on p: it is max_loss(controller) when
/// estimation_error_radius(estimators) < 1, and 0 otherwise.
template <typename Scalar>
MaxLossReport<Scalar> max_loss(const Controller<Scalar>& controller,
                               const std::vector<LocalEstimator<Scalar>>& estimators,
                               const LossOptions& options = {});

/// One single-failure mode of check_failure_modes: controller `dead` is silent and the plant
/// holds its input.
template <typename Scalar>
struct FailureMode {
  /// The controller that died.
  Index dead = 0;
  /// The survivors' loop, DistributedMpc::closed_loop_sparse({dead}): its spectral radius.
  SpectralResult<Scalar> survivors;
  /// rho(A_dead) of the dead subsystem's own model (eq. 1): with its input held, its states
  /// follow the survivors' inputs through A_dead alone, so they settle iff this is < 1. (Its
  /// outputs then settle at an offset from their set-points: nothing regulates them.)
  Scalar dead_plant_radius = 0;
  /// survivors.converged, survivors.spectral_radius < 1 and dead_plant_radius < 1.
  bool stable = false;
};

/// The verdicts of check_failure_modes, one per failure checked.
template <typename Scalar>
struct FailureReport {
  /// In the order asked for (every controller, in order, when none was named).
  std::vector<FailureMode<Scalar>> modes;
  /// Every mode stable.
  bool all_stable = false;
};

/// The single-failure modes of a DMPC or CP-DMPC controller (InvalidArgument "controller"
/// otherwise) under the "hold" fallback: for each controller in `dead` (default: every one),
/// the survivors' unconstrained loop with its input held and its messages gone, and its own
/// plant's radius. A safe value or a ramp to it changes only the forcing the survivors see (a
/// known input sequence), not these loops. Each mode is one spectral_radius on a matrix the
/// size of the plant's loop: checking all N modes of a large plant costs N of those, so name
/// the ones wanted. An index out of range or repeated throws InvalidArgument("dead[k]").
template <typename Scalar>
FailureReport<Scalar> check_failure_modes(const Controller<Scalar>& controller,
                                          const std::vector<Index>& dead = {},
                                          const SpectralOptions& options = {});

#ifndef DMPC_HEADER_ONLY
extern template FailureReport<double> check_failure_modes(const Controller<double>&,
                                                          const std::vector<Index>&,
                                                          const SpectralOptions&);
extern template FailureReport<float> check_failure_modes(const Controller<float>&,
                                                         const std::vector<Index>&,
                                                         const SpectralOptions&);
extern template std::vector<std::pair<Index, Index>> loss_links(const DistributedMpc<double>&);
extern template std::vector<std::pair<Index, Index>> loss_links(const DistributedMpc<float>&);
extern template Matrix<double> loss_mode_matrix(const DistributedMpc<double>&,
                                                const std::vector<Index>&);
extern template Matrix<float> loss_mode_matrix(const DistributedMpc<float>&,
                                               const std::vector<Index>&);
extern template MeanSquareReport<double> check_mean_square(const Controller<double>&, double,
                                                           const LossOptions&);
extern template MeanSquareReport<float> check_mean_square(const Controller<float>&, float,
                                                          const LossOptions&);
extern template MeanSquareReport<double> check_mean_square(const Controller<double>&,
                                                           const std::vector<double>&,
                                                           const LossOptions&);
extern template MeanSquareReport<float> check_mean_square(const Controller<float>&,
                                                          const std::vector<float>&,
                                                          const LossOptions&);
extern template MaxLossReport<double> max_loss(const Controller<double>&, const LossOptions&);
extern template MaxLossReport<float> max_loss(const Controller<float>&, const LossOptions&);
extern template MeanSquareReport<double> check_mean_square(
    const Controller<double>&, const std::vector<LocalEstimator<double>>&, double,
    const LossOptions&);
extern template MeanSquareReport<float> check_mean_square(const Controller<float>&,
                                                          const std::vector<LocalEstimator<float>>&,
                                                          float, const LossOptions&);
extern template MaxLossReport<double> max_loss(const Controller<double>&,
                                               const std::vector<LocalEstimator<double>>&,
                                               const LossOptions&);
extern template MaxLossReport<float> max_loss(const Controller<float>&,
                                              const std::vector<LocalEstimator<float>>&,
                                              const LossOptions&);
#endif

}  // namespace dmpc

#ifdef DMPC_HEADER_ONLY
#include "loss-inl.hpp"
#endif
