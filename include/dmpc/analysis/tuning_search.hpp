// The certified tuning search (issue 15, part 2): horizons, a common scale of the move weights,
// beta_i (CP-DMPC) and the terminal cost for which the certificate of every requested scheme
// (Theorem 6, check_stability) has spectral radius <= 1 - margin, and among those the one of
// least step-response cost of the unconstrained linear closed loop.
//
// The performance measure J (smaller is better) of a tuning under one scheme: for each output
// j of the whole plant, the unconstrained closed loop of the linear model (simulate(), from
// rest, x(-1) = x(0) = 0, u(-1) = 0) follows the reference r = e_j (a unit step on output j,
// previewed from k = 0) for K = TuningSearchSpec::performance_samples samples, and
//   J = sum_j [ sum_{k=0..K} e(k)' Q e(k) + sum_{k=0..K-1} du(k)' R du(k) ],  e = y - r,
// with Q and R the START tuning's weights, block diagonal over the subsystems (fixed, so the
// R scale the search varies does not change the yardstick). A tuning's measure is the largest
// J over the requested schemes (the worst controller). Only certified tunings are simulated.
//
// The algorithm (no grid), for each terminal cost and control horizon in the spec:
//  1. Stabilising the parameters at the longest horizon Np_max (and, when that fails, at the
//     start's Np): from the start tuning's R scale s (= 1) and beta, Newton steps on the
//     failing scheme's excess g = rho - (1 - margin) along the certificate's gradient
//     (certificate_sensitivity: d rho / d log s and, for CP-DMPC, d rho / d beta_i):
//     dtheta = -(g + 0.02) grad / |grad|^2 (aimed 0.02 below the bound), each step clamped
//     (log s by at most ln 10, beta_i by at most 0.5, both into their ranges); a radius that
//     is not differentiable, or a failed mean-square check, falls back to s -> 10 s.
//  2. Bisection on Np in [Np_min, Np_max] for the smallest Np that certifies at those
//     parameters (the radius is monotone in Np in practice; every candidate is checked, none
//     assumed), then Np doubled from there to Np_max (longer horizons usually perform better).
//  3. Bisection of log s towards the start scale (s = 1) while the certificate holds (the
//     measure is weighted by the start R, so s near 1 is usually cheaper).
//  4. A pattern search on log s for the measure at that Np (steps of ln 10 both ways, halved
//     when neither improves, down to ln 10 / 8), every step certified or rejected: the worst
//     scheme of a distributed set is often better damped at a heavier R.
// Every evaluation checks the schemes in order of how often each has failed so far (the most
// often failing first; ties: CP-DMPC, DMPC, CMPC) and stops at the first that fails (early
// rejection: the others are "not checked").
#pragma once

#include <dmpc/analysis/loss.hpp>
#include <dmpc/analysis/pairing.hpp>
#include <dmpc/analysis/sensitivity.hpp>
#include <dmpc/analysis/simulation.hpp>
#include <dmpc/analysis/stability.hpp>

#include <optional>
#include <string>
#include <vector>

namespace dmpc {

/// What search_tuning searches and what it requires.
template <typename Scalar>
struct TuningSearchSpec {
  /// The schemes that must all be certified (non-empty, no repeats).
  std::vector<Scheme> schemes = {Scheme::Centralized, Scheme::Distributed, Scheme::PlanningSet};
  /// Required: spectral radius <= 1 - margin for every scheme. In [0, 1).
  Scalar margin = 0;
  /// Np range (1 <= min_prediction <= max_prediction <= limits.max_horizon); Np >= Nu is
  /// enforced per candidate.
  Index min_prediction = 1;
  Index max_prediction = 200;  ///< the longest Np tried (see min_prediction)
  /// The control horizons tried (each >= 1, <= max_prediction); empty: the start's Nu.
  std::vector<Index> control_horizons;
  /// The range of the common factor s of R_i -> s R_start,i (0 < min <= 1 <= max, finite).
  Scalar min_r_scale = Scalar(1e-3);
  Scalar max_r_scale = Scalar(1e4);  ///< the largest s tried (see min_r_scale)
  /// The range of every beta_i (CP-DMPC; min <= max, finite, min >= 0).
  Scalar min_beta = 0;
  Scalar max_beta = 1;  ///< the largest beta_i tried (see min_beta)
  /// The terminal costs tried, in order (non-empty, no repeats).
  std::vector<TerminalCost> terminal_costs = {TerminalCost::None, TerminalCost::Riccati};
  /// K of the measure (file comment), >= 1.
  Index performance_samples = 200;
  /// Newton steps of stage 1 per (terminal cost, Nu) (>= 1).
  Index max_parameter_steps = 8;
  /// Bisection steps of stage 3 (>= 0).
  Index r_scale_bisections = 6;
  /// The most certificate evaluations (controller builds) of the whole search (>= 1).
  Index max_evaluations = 2000;
  /// When set: DMPC and CP-DMPC must also be mean-square stable (check_mean_square) with this
  /// loss probability on every link, in [0, 1]; checked after the nominal certificate. CMPC
  /// exchanges no messages and is exempt.
  std::optional<Scalar> loss;
  /// Options of the mean-square check.
  LossOptions loss_options;
  /// What one controller may cost (make_controller); max_prediction must be within
  /// limits.max_horizon.
  WorkLimits limits;
};

/// Throws InvalidArgument naming the field ("margin", "min_prediction", "max_prediction",
/// "control_horizons[k]", "min_r_scale", "max_r_scale", "min_beta", "max_beta", "schemes",
/// "terminal_costs", "performance_samples", "max_parameter_steps", "r_scale_bisections",
/// "max_evaluations", "loss", "limits.*").
template <typename Scalar>
void validate(const TuningSearchSpec<Scalar>& spec);

/// The certificate of one scheme at one candidate.
template <typename Scalar>
struct SchemeVerdict {
  Scheme scheme = Scheme::Centralized;  ///< the scheme this verdict is of
  /// False: not checked (an earlier scheme failed first).
  bool checked = false;
  Scalar spectral_radius = 0;  ///< check_stability's (when checked)
  bool converged = false;      ///< the eigenvalue solver converged
  /// Set when spec.loss is and the scheme exchanges messages: sqrt(rho(T2)) at that loss.
  std::optional<Scalar> mean_square_radius;
  /// spectral_radius <= 1 - margin, converged, and mean-square stable when required.
  bool certified = false;
};

/// One candidate the search evaluated.
template <typename Scalar>
struct TuningCandidate {
  Index prediction = 0;                             ///< Np
  Index control = 0;                                ///< Nu
  Scalar r_scale = 1;                               ///< s in R_i = s R_start,i
  std::vector<Scalar> beta;                         ///< beta_i
  TerminalCost terminal_cost = TerminalCost::None;  ///< the terminal cost
  std::string stage;                                ///< "start", "parameters", "horizon", "r_scale"
  std::vector<SchemeVerdict<Scalar>> verdicts;      ///< in spec.schemes order
  bool certified = false;                           ///< every scheme certified
  /// The measure (file comment) when certified, else nullopt.
  std::optional<Scalar> performance;
};

/// What search_tuning found.
template <typename Scalar>
struct TuningSearchResult {
  /// A certified tuning was found.
  bool found = false;
  /// The best certified tuning (least performance), else the start tuning.
  Tuning<Scalar> tuning;
  /// Its candidate (verdicts of every scheme, performance) when found.
  std::optional<TuningCandidate<Scalar>> best;
  /// Every candidate evaluated, in order.
  std::vector<TuningCandidate<Scalar>> trace;
  /// Per requested scheme (spec.schemes order), the smallest spectral radius seen (infinite
  /// when never checked: see scheme_checked).
  std::vector<Scalar> best_radius;
  /// Per requested scheme: checked on at least one candidate.
  std::vector<bool> scheme_checked;
  /// The smallest over candidates of the largest radius over the schemes checked there.
  Scalar best_worst_radius = 0;
  /// What limits the search when nothing certifies (the schemes that never certified, and
  /// the pairing analysis' verdict on the configured pairing); empty when found.
  std::string limit;
  /// The configured pairing's verdict (analyze_pairings) when it was consulted.
  std::optional<PairingVerdict> pairing_verdict;
  Index evaluations = 0;  ///< controllers built
};

/// The step-response measure J of one controller (file comment), with the yardstick weights
/// Q and R (block diagonal over the subsystems, sizes n_y and n_u). Throws InvalidArgument
/// ("samples", "Q", "R") for bad arguments; NumericalError when J is not finite.
template <typename Scalar>
Scalar step_response_cost(Controller<Scalar>& controller, const Matrix<Scalar>& Q,
                          const Matrix<Scalar>& R, Index samples);

/// The search of the file comment from `start` (validated against `model` for every
/// scheme; its Q, R and beta are where the search begins, its bounds are ignored: the
/// certificate is of the unconstrained loop). Throws InvalidArgument naming the field for a
/// bad spec (validate) or start tuning.
template <typename Scalar>
TuningSearchResult<Scalar> search_tuning(const CoupledModel<Scalar>& model,
                                         const Tuning<Scalar>& start,
                                         const TuningSearchSpec<Scalar>& spec);

#ifndef DMPC_HEADER_ONLY
extern template void validate(const TuningSearchSpec<double>&);
extern template void validate(const TuningSearchSpec<float>&);
extern template double step_response_cost(Controller<double>&, const Matrix<double>&,
                                          const Matrix<double>&, Index);
extern template float step_response_cost(Controller<float>&, const Matrix<float>&,
                                         const Matrix<float>&, Index);
extern template TuningSearchResult<double> search_tuning(const CoupledModel<double>&,
                                                         const Tuning<double>&,
                                                         const TuningSearchSpec<double>&);
extern template TuningSearchResult<float> search_tuning(const CoupledModel<float>&,
                                                        const Tuning<float>&,
                                                        const TuningSearchSpec<float>&);
#endif

}  // namespace dmpc

#ifdef DMPC_HEADER_ONLY
#include "tuning_search-inl.hpp"
#endif
