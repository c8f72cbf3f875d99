// Analysis layer: the certified tuning search (definitions of tuning_search.hpp).
#pragma once

#include <dmpc/analysis/tuning_search.hpp>
// detail::format_number, shared with the pairing report's messages.
#include <dmpc/analysis/pairing-inl.hpp>

#include <Eigen/Eigenvalues>

#include <algorithm>
#include <cmath>
#include <limits>
#include <memory>
#include <sstream>
#include <string>
#include <utility>
#include <vector>

namespace dmpc {

template <typename Scalar>
void validate(const TuningSearchSpec<Scalar>& spec) {
  validate(spec.limits);
  if (spec.schemes.empty()) throw InvalidArgument("schemes", "must name at least one scheme");
  for (size_t a = 0; a < spec.schemes.size(); ++a)
    for (size_t b = a + 1; b < spec.schemes.size(); ++b)
      if (spec.schemes[a] == spec.schemes[b])
        throw InvalidArgument("schemes", std::string(to_string(spec.schemes[a])) + " repeated");
  if (!(spec.margin >= 0 && spec.margin < 1)) throw InvalidArgument("margin", "must be in [0, 1)");
  if (spec.min_prediction < 1) throw InvalidArgument("min_prediction", "must be >= 1");
  if (spec.max_prediction < spec.min_prediction)
    throw InvalidArgument("max_prediction", "must be >= min_prediction");
  if (spec.max_prediction > spec.limits.max_horizon)
    throw InvalidArgument("max_prediction", "exceeds limits.max_horizon (" +
                                                std::to_string(spec.limits.max_horizon) + ")");
  for (size_t k = 0; k < spec.control_horizons.size(); ++k) {
    const Index nu = spec.control_horizons[k];
    if (nu < 1 || nu > spec.max_prediction)
      throw InvalidArgument("control_horizons[" + std::to_string(k) + "]",
                            "must be in [1, max_prediction]");
  }
  if (!(std::isfinite(spec.min_r_scale) && spec.min_r_scale > 0 && spec.min_r_scale <= 1))
    throw InvalidArgument("min_r_scale", "must be finite and in (0, 1]");
  if (!(std::isfinite(spec.max_r_scale) && spec.max_r_scale >= 1))
    throw InvalidArgument("max_r_scale", "must be finite and >= 1");
  if (!(std::isfinite(spec.min_beta) && spec.min_beta >= 0))
    throw InvalidArgument("min_beta", "must be finite and >= 0");
  if (!(std::isfinite(spec.max_beta) && spec.max_beta >= spec.min_beta))
    throw InvalidArgument("max_beta", "must be finite and >= min_beta");
  if (spec.terminal_costs.empty())
    throw InvalidArgument("terminal_costs", "must name at least one terminal cost");
  if (spec.terminal_costs.size() == 2 && spec.terminal_costs[0] == spec.terminal_costs[1])
    throw InvalidArgument("terminal_costs", "repeated");
  if (spec.terminal_costs.size() > 2) throw InvalidArgument("terminal_costs", "repeated");
  if (spec.performance_samples < 1) throw InvalidArgument("performance_samples", "must be >= 1");
  if (spec.max_parameter_steps < 1) throw InvalidArgument("max_parameter_steps", "must be >= 1");
  if (spec.r_scale_bisections < 0) throw InvalidArgument("r_scale_bisections", "must be >= 0");
  if (spec.max_evaluations < 1) throw InvalidArgument("max_evaluations", "must be >= 1");
  if (spec.loss && !(*spec.loss >= 0 && *spec.loss <= 1))
    throw InvalidArgument("loss", "must be in [0, 1]");
}

template <typename Scalar>
Scalar step_response_cost(Controller<Scalar>& controller, const Matrix<Scalar>& Q,
                          const Matrix<Scalar>& R, Index samples) {
  const CoupledModel<Scalar>& model = controller.model();
  const Index ny = model.total_outputs(), nu = model.total_inputs();
  if (samples < 1) throw InvalidArgument("samples", "must be >= 1");
  if (Q.rows() != ny || Q.cols() != ny) throw InvalidArgument("Q", "must be n_y x n_y");
  if (R.rows() != nu || R.cols() != nu) throw InvalidArgument("R", "must be n_u x n_u");
  const Vector<Scalar> x0 = Vector<Scalar>::Zero(model.total_states());
  const Vector<Scalar> u0 = Vector<Scalar>::Zero(nu);
  Scalar cost = 0;
  for (Index j = 0; j < ny; ++j) {
    const Vector<Scalar> r = Vector<Scalar>::Unit(ny, j);
    const auto log = simulate(model, controller, x0, u0, samples, constant_reference(r), false);
    for (Index k = 0; k <= samples; ++k) {
      const Vector<Scalar> e = log.y.col(k) - r;
      cost += e.dot(Q * e);
    }
    for (Index k = 0; k < samples; ++k) {
      const Vector<Scalar> du = k == 0 ? Vector<Scalar>(log.u.col(0))
                                       : Vector<Scalar>(log.u.col(k) - log.u.col(k - 1));
      cost += du.dot(R * du);
    }
  }
  if (!std::isfinite(cost)) throw NumericalError("step_response_cost: the cost is not finite");
  return cost;
}

namespace detail {

// Block diagonal of the subsystems' Q (outputs) or R (inputs).
template <typename Scalar>
Matrix<Scalar> stacked_weight(const Tuning<Scalar>& t, bool outputs) {
  Index n = 0;
  for (const auto& w : t.weights) n += outputs ? w.Q.rows() : w.R.rows();
  Matrix<Scalar> M = Matrix<Scalar>::Zero(n, n);
  Index at = 0;
  for (const auto& w : t.weights) {
    const Matrix<Scalar>& b = outputs ? w.Q : w.R;
    M.block(at, at, b.rows(), b.cols()) = b;
    at += b.rows();
  }
  return M;
}

// Earlier schemes in this order are tried first when their failure counts tie: CP-DMPC fails
// most often in practice, CMPC least.
inline int scheme_priority(Scheme s) {
  switch (s) {
    case Scheme::PlanningSet: return 0;
    case Scheme::Distributed: return 1;
    case Scheme::Centralized: return 2;
  }
  return 3;
}

template <typename Scalar>
class TuningSearcher {
 public:
  TuningSearcher(const CoupledModel<Scalar>& model, const Tuning<Scalar>& start,
                 const TuningSearchSpec<Scalar>& spec)
      : model_(model), start_(start), spec_(spec), failures_(3, 0) {
    Q_ = stacked_weight(start, true);
    R_ = stacked_weight(start, false);
    result_.tuning = start;
    result_.best_radius.assign(spec.schemes.size(), std::numeric_limits<Scalar>::infinity());
    result_.scheme_checked.assign(spec.schemes.size(), false);
    result_.best_worst_radius = std::numeric_limits<Scalar>::infinity();
  }

  bool exhausted() const { return result_.evaluations >= spec_.max_evaluations; }

  Tuning<Scalar> tuning_of(const TuningCandidate<Scalar>& c) const {
    Tuning<Scalar> t = start_;
    t.horizon = Horizon::make(c.prediction, c.control);
    for (size_t i = 0; i < t.weights.size(); ++i) t.weights[i].R = c.r_scale * start_.weights[i].R;
    t.beta = c.beta;
    t.terminal_cost = c.terminal_cost;
    t.bounds.clear();  // the certificate is of the unconstrained loop
    return t;
  }

  // Certificate of every scheme (most often failing first, stop at the first failure), then
  // the measure when all pass. Records the candidate in the trace.
  TuningCandidate<Scalar> evaluate(TuningCandidate<Scalar> c) {
    // A point evaluated before (the pattern search returns to its centre) is not rebuilt.
    for (const auto& e : result_.trace)
      if (e.prediction == c.prediction && e.control == c.control && e.r_scale == c.r_scale &&
          e.beta == c.beta && e.terminal_cost == c.terminal_cost)
        return e;
    const Tuning<Scalar> t = tuning_of(c);
    c.certified = false;
    c.performance.reset();
    std::vector<size_t> order(spec_.schemes.size());
    for (size_t k = 0; k < order.size(); ++k) order[k] = k;
    std::stable_sort(order.begin(), order.end(), [&](size_t a, size_t b) {
      const Scheme sa = spec_.schemes[a], sb = spec_.schemes[b];
      const Index fa = failures_[static_cast<size_t>(sa)], fb = failures_[static_cast<size_t>(sb)];
      if (fa != fb) return fa > fb;
      return scheme_priority(sa) < scheme_priority(sb);
    });
    c.verdicts.assign(spec_.schemes.size(), SchemeVerdict<Scalar>{});
    for (size_t k = 0; k < spec_.schemes.size(); ++k) c.verdicts[k].scheme = spec_.schemes[k];
    std::vector<std::unique_ptr<Controller<Scalar>>> controllers;
    bool all = true;
    Scalar worst = 0;
    ControllerOptions<Scalar> options;
    options.limits = spec_.limits;
    for (size_t k : order) {
      if (exhausted()) {
        all = false;
        budget_hit_ = true;
        break;
      }
      SchemeVerdict<Scalar>& v = c.verdicts[k];
      ++result_.evaluations;
      v.checked = true;
      try {
        auto controller = make_controller(model_, t, v.scheme, options);
        const StabilityReport<Scalar> rep = check_stability(*controller);
        v.spectral_radius = rep.spectral_radius;
        v.converged = rep.converged;
        v.certified = rep.converged && std::isfinite(rep.spectral_radius) &&
                      rep.spectral_radius <= 1 - spec_.margin;
        if (v.certified && spec_.loss && v.scheme != Scheme::Centralized) {
          const MeanSquareReport<Scalar> ms = check_mean_square(*controller, *spec_.loss,
                                                                spec_.loss_options);
          v.mean_square_radius = ms.spectral_radius;
          v.certified = ms.stable;
        }
        controllers.push_back(std::move(controller));
      } catch (const NumericalError&) {
        // The controller cannot be built here (a Riccati equation without solution, say).
        v.spectral_radius = std::numeric_limits<Scalar>::infinity();
        v.certified = false;
      }
      worst = std::max(worst, v.spectral_radius);
      const size_t s = static_cast<size_t>(
          std::find(spec_.schemes.begin(), spec_.schemes.end(), v.scheme) - spec_.schemes.begin());
      result_.best_radius[s] = std::min(result_.best_radius[s], v.spectral_radius);
      result_.scheme_checked[s] = true;
      if (!v.certified) {
        ++failures_[static_cast<size_t>(v.scheme)];
        all = false;
        break;
      }
    }
    result_.best_worst_radius = std::min(result_.best_worst_radius, worst);
    c.certified = all;
    if (all) {
      Scalar perf = 0;
      for (auto& controller : controllers)
        perf = std::max(perf, step_response_cost(*controller, Q_, R_, spec_.performance_samples));
      c.performance = perf;
      if (!result_.best || perf < *result_.best->performance) {
        result_.best = c;
        result_.tuning = t;
        result_.found = true;
      }
    }
    result_.trace.push_back(c);
    return c;
  }

  // The first failing scheme of a candidate (the one stage 1 steers by), or -1.
  static int failing(const TuningCandidate<Scalar>& c) {
    for (size_t k = 0; k < c.verdicts.size(); ++k)
      if (c.verdicts[k].checked && !c.verdicts[k].certified) return static_cast<int>(k);
    return -1;
  }

  // Stage 1 (file comment): Newton steps on the failing scheme's excess at Np_max.
  std::optional<TuningCandidate<Scalar>> stabilise(TuningCandidate<Scalar> c) {
    const Scalar target = 1 - spec_.margin;
    const Scalar log_min = std::log(spec_.min_r_scale), log_max = std::log(spec_.max_r_scale);
    const Scalar max_log_step = std::log(Scalar(10));
    for (Index step = 0; step < spec_.max_parameter_steps && !exhausted(); ++step) {
      c.stage = "parameters";
      const TuningCandidate<Scalar> e = evaluate(c);
      if (e.certified) return e;
      const int f = failing(e);
      if (f < 0) return std::nullopt;  // budget
      const SchemeVerdict<Scalar>& v = e.verdicts[static_cast<size_t>(f)];
      const Scalar excess = v.spectral_radius - target;
      Scalar log_s = std::log(c.r_scale);
      std::vector<Scalar> beta = c.beta;
      bool stepped = false;
      if (std::isfinite(excess) && !v.mean_square_radius) {
        try {
          SensitivityOptions so;
          so.limits = spec_.limits;
          const CertificateSensitivity<Scalar> sens = certificate_sensitivity(model_, tuning_of(c),
                                                                              v.scheme, so);
          if (sens.differentiable && sens.d_rho_d_r_scale) {
            // d rho / ds at s = 1 of R -> s R is d rho / d log s at the current scale.
            Scalar norm2 = *sens.d_rho_d_r_scale * *sens.d_rho_d_r_scale;
            if (sens.d_rho_d_beta)
              for (Scalar g : *sens.d_rho_d_beta) norm2 += g * g;
            if (norm2 > 0 && std::isfinite(norm2)) {
              // Newton: dtheta = -g grad / |grad|^2, aimed 0.02 below the bound: aimed at the
              // bound itself the steps only approach it.
              const Scalar factor = -(excess + Scalar(0.02)) / norm2;
              log_s += std::clamp(factor * *sens.d_rho_d_r_scale, -max_log_step, max_log_step);
              if (sens.d_rho_d_beta)
                for (size_t i = 0; i < beta.size(); ++i)
                  beta[i] = std::clamp(beta[i] + std::clamp(factor * (*sens.d_rho_d_beta)[i],
                                                            Scalar(-0.5), Scalar(0.5)),
                                       spec_.min_beta, spec_.max_beta);
              stepped = true;
            }
          }
        } catch (const NumericalError&) {
        }
      }
      if (!stepped) log_s += max_log_step;  // fallback: a heavier move penalty
      log_s = std::clamp(log_s, log_min, log_max);
      const Scalar new_scale = std::exp(log_s);
      if (std::abs(new_scale - c.r_scale) <= Scalar(1e-6) * c.r_scale && beta == c.beta)
        return std::nullopt;  // pinned at the ranges' ends
      c.r_scale = new_scale;
      c.beta = beta;
    }
    return std::nullopt;
  }

  // Stage 2: the smallest certifying Np by bisection, then doubling towards Np_max.
  TuningCandidate<Scalar> horizons(const TuningCandidate<Scalar>& certified_at_max) {
    TuningCandidate<Scalar> c = certified_at_max;
    c.stage = "horizon";
    Index lo = std::max(spec_.min_prediction, c.control), hi = certified_at_max.prediction;
    while (lo < hi && !exhausted()) {
      c.prediction = lo + (hi - lo) / 2;
      if (evaluate(c).certified)
        hi = c.prediction;
      else
        lo = c.prediction + 1;
    }
    TuningCandidate<Scalar> best = certified_at_max;
    auto consider = [&](const TuningCandidate<Scalar>& e) {
      if (e.certified && *e.performance < *best.performance) best = e;
    };
    for (const auto& e : result_.trace)
      if (e.certified && e.r_scale == c.r_scale && e.beta == c.beta &&
          e.terminal_cost == c.terminal_cost && e.control == c.control)
        consider(e);
    for (Index np = 2 * hi; np < certified_at_max.prediction && !exhausted(); np *= 2) {
      c.prediction = np;
      consider(evaluate(c));
    }
    return best;
  }

  // Stage 3: bisection of log s towards the start scale while the certificate holds.
  void towards_start_scale(TuningCandidate<Scalar> c) {
    c.stage = "r_scale";
    Scalar certified = std::log(c.r_scale), goal = 0;
    for (Index k = 0; k < spec_.r_scale_bisections && !exhausted(); ++k) {
      if (std::abs(certified - goal) < Scalar(1e-3)) break;
      const Scalar mid = (certified + goal) / 2;
      c.r_scale = std::exp(mid);
      if (evaluate(c).certified)
        certified = mid;
      else
        goal = mid;
    }
  }

  // Stage 4: a pattern search on log s for the measure, the certificate a constraint: from
  // the best certified candidate of this (terminal cost, Nu), steps of ln 10 both ways, the
  // step halved when neither improves, down to ln 10 / 8.
  void refine_r_scale(Index np, TerminalCost tc, Index nu) {
    const TuningCandidate<Scalar>* from = nullptr;
    for (const auto& e : result_.trace)
      if (e.certified && e.terminal_cost == tc && e.control == nu && e.prediction == np &&
          (!from || *e.performance < *from->performance))
        from = &e;
    if (!from) return;
    TuningCandidate<Scalar> best = *from;
    best.stage = "r_scale";
    const Scalar log_min = std::log(spec_.min_r_scale), log_max = std::log(spec_.max_r_scale);
    Scalar step = std::log(Scalar(10));
    while (step >= std::log(Scalar(10)) / 8 && !exhausted()) {
      bool moved = false;
      for (Scalar direction : {Scalar(1), Scalar(-1)}) {
        const Scalar log_s = std::log(best.r_scale) + direction * step;
        if (log_s > log_max + Scalar(1e-9) || log_s < log_min - Scalar(1e-9) || exhausted())
          continue;
        TuningCandidate<Scalar> c = best;
        c.r_scale = std::exp(std::clamp(log_s, log_min, log_max));
        const TuningCandidate<Scalar> e = evaluate(c);
        if (e.certified && *e.performance < *best.performance) {
          best = e;
          moved = true;
          break;
        }
      }
      if (!moved) step /= 2;
    }
  }

  void run() {
    TuningCandidate<Scalar> s;
    s.prediction = start_.horizon.prediction;
    s.control = start_.horizon.control;
    s.r_scale = 1;
    s.beta = start_.beta;
    s.terminal_cost = start_.terminal_cost;
    s.stage = "start";
    evaluate(s);
    std::vector<Index> nus = spec_.control_horizons;
    if (nus.empty()) nus.push_back(start_.horizon.control);
    std::vector<Scalar> beta0 = start_.beta;
    for (Scalar& b : beta0) b = std::clamp(b, spec_.min_beta, spec_.max_beta);
    for (TerminalCost tc : spec_.terminal_costs)
      for (Index nu : nus) {
        if (exhausted()) return;
        // Steered at Np_max first; if that fails, at the start's Np as well (the radius is not
        // monotone in Np everywhere: a short horizon can be the better one).
        for (Index np :
             {spec_.max_prediction,
              std::clamp(start_.horizon.prediction, spec_.min_prediction, spec_.max_prediction)}) {
          TuningCandidate<Scalar> c = s;
          c.terminal_cost = tc;
          c.control = nu;
          c.prediction = np;
          c.beta = beta0;
          if (nu > c.prediction || exhausted()) continue;
          const auto steered = stabilise(c);
          if (!steered) continue;
          const TuningCandidate<Scalar> best_np = horizons(*steered);
          towards_start_scale(best_np);
          refine_r_scale(best_np.prediction, tc, nu);
          break;
        }
      }
  }

  void explain() {
    if (result_.found) return;
    std::ostringstream os;
    os << "no candidate certifies every scheme with spectral radius <= "
       << format_number(1 - spec_.margin) << ":";
    bool distributed_fails = false;
    for (size_t k = 0; k < spec_.schemes.size(); ++k) {
      bool certified = false;
      for (const auto& c : result_.trace) certified = certified || c.verdicts[k].certified;
      if (!certified && !result_.scheme_checked[k]) {
        os << " " << to_string(spec_.schemes[k])
           << " never checked (an earlier scheme failed on every candidate);";
      } else if (!certified) {
        os << " " << to_string(spec_.schemes[k]) << " never certified (best spectral radius "
           << format_number(result_.best_radius[k]) << ");";
        distributed_fails = distributed_fails || spec_.schemes[k] != Scheme::Centralized;
      }
    }
    if (budget_hit_) os << " the evaluation budget (" << spec_.max_evaluations << ") ran out;";
    // The pairing's steady-state conditions (pairing.hpp): frequency-independent verdicts; the
    // frequency only sets the second RGA, here the plant's slowest mode.
    try {
      Scalar rho_a = 0;
      for (Index i = 0; i < model_.subsystems(); ++i)
        if (model_.subsystem(i).A.size() > 0)
          rho_a = std::max<Scalar>(rho_a,
                                   Eigen::EigenSolver<Matrix<Scalar>>(model_.subsystem(i).A, false)
                                       .eigenvalues()
                                       .cwiseAbs()
                                       .maxCoeff());
      const Scalar pi = Scalar(3.14159265358979323846);
      const Scalar w = rho_a > 0 && rho_a < 1 ? std::min(pi, -std::log(rho_a)) : pi / 2;
      const PairingReport<Scalar> pr = analyze_pairings(model_, w);
      const PairingCandidate<Scalar>& configured = pr.candidates.front();
      result_.pairing_verdict = configured.verdict;
      if (configured.verdict != PairingVerdict::Compatible && distributed_fails) {
        os << " the limit is the pairing: " << configured.explanation;
        for (const auto& other : pr.candidates)
          if (!other.configured && other.verdict == PairingVerdict::Compatible) {
            os << "; another pairing (input blocks";
            for (Index b : other.input_block) os << " " << b;
            os << ") passes the conditions";
            break;
          }
      } else if (distributed_fails) {
        os << " the configured pairing passes the steady-state conditions ("
           << configured.explanation << "), so the limit is the search space";
      } else {
        os << " only CMPC fails, which the pairing does not concern: the limit is the search "
              "space";
      }
    } catch (const InvalidArgument& e) {
      os << " (no pairing analysis: " << e.what() << ")";
    }
    result_.limit = os.str();
  }

  TuningSearchResult<Scalar> take() { return std::move(result_); }

 private:
  const CoupledModel<Scalar>& model_;
  const Tuning<Scalar>& start_;
  const TuningSearchSpec<Scalar>& spec_;
  Matrix<Scalar> Q_, R_;
  std::vector<Index> failures_;  // per Scheme value
  bool budget_hit_ = false;
  TuningSearchResult<Scalar> result_;
};

}  // namespace detail

template <typename Scalar>
TuningSearchResult<Scalar> search_tuning(const CoupledModel<Scalar>& model,
                                         const Tuning<Scalar>& start,
                                         const TuningSearchSpec<Scalar>& spec) {
  validate(spec);
  for (Scheme s : {Scheme::Centralized, Scheme::Distributed, Scheme::PlanningSet})
    validate(start, model, s);
  detail::TuningSearcher<Scalar> searcher(model, start, spec);
  searcher.run();
  searcher.explain();
  return searcher.take();
}

}  // namespace dmpc
