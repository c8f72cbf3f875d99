// Mean-square stability under message loss (definitions of loss.hpp).
//
// The loop. Receiver i uses, on link i <- j, the newest message of j it has; at sample k its age
// a = k - (its sample) is 1 when the message of k-1 arrived, and otherwise one more than on the
// link's previous sample, up to Nu + 1 (nothing usable: the controllers drop a plan older than
// Nu samples). With the last Nu messages of every sender in the state,
//   z(k) = [x_aug(k) ; m_j(k-1), ..., m_j(k-Nu) for every sender j],
// the unconstrained loop (conventions section 4, with the age-dependent gains of the
// controllers, LocalController::peer_gain(j, a)) is z(k+1) = M(a(k)) z(k):
//   theta_i(k) = -Kx_i x_aug,i(k) - sum_{j in in(i), a_ij <= Nu} K_ij(a_ij) m_j(k - a_ij),
//   x_aug,i(k+1) = A_i x_aug,i + sum_{j in {i} U in(i)} B_ij [theta_j(k)]_{first n_uj rows},
//   m_i(k) = theta_i(k), and the older messages shift down by one.
// With state coupling (issue 11) the plant row gains sum_j [[A_ij, 0], [C_i A_ij, 0]] x_aug,j,
// and a sender with a state part broadcasts m_i = [theta_i ; its predicted states], which the
// law gives with more rows (LocalController::message_state_gain, message_peer_gain(j, a)); the
// receivers read it at its age as they read the plan (a message older than Nu is dropped whole,
// as the controllers do).
// Each link loses each sample's message independently with probability p_l, so the ages are a
// Markov chain: a' = 1 with probability 1 - p_l, else min(a + 1, Nu + 1). That makes the loop a
// Markov jump linear system (Costa, Fragoso and Marques, "Discrete-Time Markov Jump Linear
// Systems", 2005, ch. 3): with X_m(k) = E[z z' 1{a(k) = m}] and mu_m(k) = E[z 1{a(k) = m}],
//   X_m'(k+1) = sum_m P(m, m') M_m X_m M_m',     mu_m'(k+1) = sum_m P(m, m') M_m mu_m,
// and the loop is mean-square stable iff the spectral radius of the first map (T2) is < 1.
//
// A fixed delay of d samples on every link (LossOptions::delay): the message of sample k - 1
// arrives, if at all, at sample k + d, with age d + 1. The newest message held is then of age
// d + 1 when the message of k - 1 - d arrived at k, else one more than before, up to Nu + 1:
// a' = d + 1 with probability 1 - p_l, else min(a + 1, Nu + 1), the ages d + 1..Nu + 1. z and
// the mode matrices stay as they are: the messages of ages 1..d are the ones on their way, the
// ages d + 1..Nu the ones that can be read, so z must hold every message of age up to Nu, the
// last Nu. With d >= Nu no message is ever read (one mode, every age Nu + 1): the loop without
// messages, and the message history in z is a shift register nothing reads (zero eigenvalues).
#pragma once

#include <dmpc/analysis/loss.hpp>
#include <dmpc/analysis/spectra-inl.hpp>
#include <dmpc/analysis/spectral.hpp>
#include <dmpc/analysis/stability.hpp>

#include <Eigen/Eigenvalues>

#include <algorithm>
#include <cmath>
#include <limits>
#include <random>
#include <sstream>

namespace dmpc {

DMPC_FUNC const char* to_string(LossMethod method) {
  switch (method) {
    case LossMethod::Auto: return "auto";
    case LossMethod::Exact: return "exact";
    case LossMethod::MonteCarlo: return "monte_carlo";
  }
  return "?";
}

namespace detail {

/// The layout of z and the links of a distributed controller (see the top of this file).
template <typename Scalar>
struct LossLoop {
  const DistributedMpc<Scalar>* controller = nullptr;
  Index N = 0, Nu = 0, n = 0;
  std::vector<Index> xo;  // offset of x_aug,i in z (N + 1 entries)
  std::vector<Index> ho;  // offset of sender i's history block, -1 when i sends nothing
  std::vector<std::pair<Index, Index>> links;  // (i, j): i listens to j
  std::vector<Index> link_start;               // links of receiver i: [link_start[i], [i+1])
  mutable std::vector<Vector<Scalar>> theta;   // workspace: the messages of one step
  // State coupling: a sender with a state part broadcasts m_i = [theta_i ; state part], all of
  // it linear in the law's inputs (LocalController::message_state_gain, message_peer_gain).
  // Its whole-message gains, per controller (empty: no state part, theta_i alone) and per
  // link and age 1..Nu (link order). Input-only loops hold none of them.
  std::vector<Matrix<Scalar>> message_state_gain;
  std::vector<std::vector<Matrix<Scalar>>> message_peer_gain;
};

template <typename Scalar>
LossLoop<Scalar> make_loss_loop(const DistributedMpc<Scalar>& c) {
  LossLoop<Scalar> L;
  L.controller = &c;
  L.N = c.model().subsystems();
  L.Nu = c.tuning().horizon.control;
  L.xo.assign(static_cast<size_t>(L.N) + 1, 0);
  L.ho.assign(static_cast<size_t>(L.N), -1);
  L.link_start.assign(static_cast<size_t>(L.N) + 1, 0);
  for (Index i = 0; i < L.N; ++i) {
    const auto ui = static_cast<size_t>(i);
    L.xo[ui + 1] = L.xo[ui] + c.local(i).augmented().A.rows();
  }
  Index n = L.xo.back();
  for (Index i = 0; i < L.N; ++i) {
    const auto& li = c.local(i);
    if (li.message_size() > 0) {
      L.ho[static_cast<size_t>(i)] = n;
      n = n + detail::checked_product(L.Nu, li.message_size(), "horizon.control");
    }
    for (Index j : li.neighbours()) L.links.emplace_back(i, j);
    L.link_start[static_cast<size_t>(i) + 1] = static_cast<Index>(L.links.size());
  }
  L.n = n;
  L.theta.resize(static_cast<size_t>(L.N));
  L.message_state_gain.resize(static_cast<size_t>(L.N));
  L.message_peer_gain.resize(L.links.size());
  for (Index i = 0; i < L.N; ++i) {
    const auto& li = c.local(i);
    const auto ui = static_cast<size_t>(i);
    L.theta[ui].setZero(li.state_gain().rows() + li.state_message_size());
    if (li.state_message_size() == 0) continue;
    L.message_state_gain[ui] = li.message_state_gain();
    for (Index l = L.link_start[ui]; l < L.link_start[ui + 1]; ++l)
      for (Index a = 1; a <= L.Nu; ++a)
        L.message_peer_gain[static_cast<size_t>(l)].push_back(
            li.message_peer_gain(L.links[static_cast<size_t>(l)].second, a));
  }
  return L;
}

/// out = M(ages) in, from the controllers' gains (no matrix formed): the one definition of a
/// mode, used by the simulation, the mode matrices and the operators alike.
template <typename Scalar>
void apply_mode(const LossLoop<Scalar>& L, const Index* ages,
                const Eigen::Ref<const Vector<Scalar>>& in, Eigen::Ref<Vector<Scalar>> out) {
  const auto& c = *L.controller;
  for (Index i = 0; i < L.N; ++i) {
    const auto ui = static_cast<size_t>(i);
    const auto& li = c.local(i);
    auto& th = L.theta[ui];
    const bool state_part = li.state_message_size() > 0;
    th.noalias() = -(state_part ? L.message_state_gain[ui] : li.state_gain()) *
                   in.segment(L.xo[ui], L.xo[ui + 1] - L.xo[ui]);
    for (Index l = L.link_start[ui]; l < L.link_start[ui + 1]; ++l) {
      const Index a = ages[l], j = L.links[static_cast<size_t>(l)].second;
      if (a > L.Nu) continue;  // nothing usable on this link
      const Index ms = c.local(j).message_size();
      const Matrix<Scalar>& K =
          state_part ? L.message_peer_gain[static_cast<size_t>(l)][static_cast<size_t>(a - 1)]
                     : li.peer_gain(j, a);
      th.noalias() -= K * in.segment(L.ho[static_cast<size_t>(j)] + (a - 1) * ms, ms);
    }
  }
  for (Index i = 0; i < L.N; ++i) {
    const auto ui = static_cast<size_t>(i);
    const auto& a = c.local(i).augmented();
    const Index nxa = L.xo[ui + 1] - L.xo[ui];
    auto xi = out.segment(L.xo[ui], nxa);
    xi.noalias() = a.A * in.segment(L.xo[ui], nxa);
    for (const auto& sc : a.state_couplings) {  // x_aug,i += [[A_ij, 0], [C_i A_ij, 0]] x_aug,j
      const auto uj = static_cast<size_t>(sc.from);
      xi.noalias() += sc.A * in.segment(L.xo[uj], L.xo[uj + 1] - L.xo[uj]);
    }
    xi.noalias() += a.B * L.theta[ui].head(c.local(i).inputs());
    for (const auto& cp : a.couplings)
      xi.noalias() += cp.B * L.theta[static_cast<size_t>(cp.from)].head(c.local(cp.from).inputs());
    const Index h = L.ho[ui];
    if (h < 0) continue;
    const Index ms = c.local(i).message_size();
    // Older messages shift down one block; the new one enters block 1.
    for (Index b = L.Nu - 1; b >= 1; --b)
      out.segment(h + b * ms, ms) = in.segment(h + (b - 1) * ms, ms);
    out.segment(h, ms) = L.theta[ui];
  }
}

/// The youngest age a message can have under a fixed delay: delay + 1, or Nu + 1 (nothing
/// usable) when delay >= Nu.
inline Index freshest_age(Index Nu, Index delay) { return std::min(delay, Nu) + 1; }

/// The mixed-radix mode <-> ages map (the ages freshest..Nu + 1 on each link, radix
/// Nu + 2 - freshest) and the chain's transitions.
template <typename Scalar>
struct LossChain {
  Index links = 0, radix = 0, modes = 0, freshest = 1;
  std::vector<Scalar> p;  // per link
  // successors of mode m: [succ_start[m], succ_start[m+1]) in succ / prob
  std::vector<Index> succ_start, succ;
  std::vector<Scalar> prob;

  void ages_of(Index m, Index* ages) const {
    for (Index l = 0; l < links; ++l, m /= radix) ages[l] = m % radix + freshest;
  }
};

template <typename Scalar>
LossChain<Scalar> make_loss_chain(Index links, Index Nu, Index delay,
                                  const std::vector<Scalar>& p) {
  LossChain<Scalar> ch;
  ch.links = links;
  ch.freshest = freshest_age(Nu, delay);
  ch.radix = Nu + 2 - ch.freshest;
  ch.p = p;
  Index modes = 1;
  for (Index l = 0; l < links; ++l) modes *= ch.radix;
  ch.modes = modes;
  std::vector<Index> a(static_cast<size_t>(links)), b(static_cast<size_t>(links));
  ch.succ_start.push_back(0);
  for (Index m = 0; m < modes; ++m) {
    ch.ages_of(m, a.data());
    for (Index mask = 0; mask < (Index(1) << links); ++mask) {  // links that deliver
      Scalar pr = 1;
      Index target = 0, scale = 1;
      for (Index l = 0; l < links; ++l, scale *= ch.radix) {
        const bool arrives = ((mask >> l) & 1) != 0;
        pr *= arrives ? Scalar(1) - p[static_cast<size_t>(l)] : p[static_cast<size_t>(l)];
        const Index next = arrives ? ch.freshest : std::min(a[static_cast<size_t>(l)] + 1, Nu + 1);
        target += (next - ch.freshest) * scale;
      }
      if (pr == Scalar(0)) continue;
      ch.succ.push_back(target);
      ch.prob.push_back(pr);
    }
    ch.succ_start.push_back(static_cast<Index>(ch.succ.size()));
  }
  return ch;
}

/// The first- (Second = false) or second-moment operator as a Spectra operator on the
/// stacked mu_m (n each) or X_m (n x n each, column-major).
template <typename S, bool Second>
class MomentOperator {
 public:
  using Scalar = S;
  MomentOperator(const std::vector<Matrix<S>>& modes, const LossChain<S>& chain, Index n)
      : modes_(modes),
        chain_(chain),
        n_(n),
        block_(Second ? n * n : n),
        work_(n, Second ? n : 1),
        image_(n, Second ? n : 1) {}
  Index rows() const { return block_ * chain_.modes; }
  Index cols() const { return rows(); }
  void perform_op(const S* x, S* y) const {
    std::fill(y, y + rows(), S(0));
    const Index cols = Second ? n_ : 1;
    for (Index m = 0; m < chain_.modes; ++m) {
      const Eigen::Map<const Matrix<S>> X(x + m * block_, n_, cols);
      const Matrix<S>& M = modes_[static_cast<size_t>(m)];
      if (Second) {
        work_.noalias() = M * X;
        image_.noalias() = work_ * M.transpose();
      } else {
        image_.noalias() = M * X;
      }
      for (Index s = chain_.succ_start[static_cast<size_t>(m)];
           s < chain_.succ_start[static_cast<size_t>(m) + 1]; ++s) {
        Eigen::Map<Matrix<S>> Y(y + chain_.succ[static_cast<size_t>(s)] * block_, n_, cols);
        Y += chain_.prob[static_cast<size_t>(s)] * image_;
      }
    }
  }

 private:
  const std::vector<Matrix<S>>& modes_;
  const LossChain<S>& chain_;
  Index n_, block_;
  mutable Matrix<S> work_, image_;
};

/// The spectral radius of a moment operator: dense eigenvalues up to 100 unknowns (the
/// operator applied to the unit vectors), else Arnoldi (Spectra) for the values of largest
/// modulus. Sets `converged`.
template <typename S, bool Second>
S moment_radius(MomentOperator<S, Second>& op, const LossOptions& o, bool& converged,
                std::string& note) {
  const Index D = op.rows();
  if (D <= 100) {
    Matrix<S> T(D, D);
    Vector<S> e = Vector<S>::Zero(D);
    for (Index c = 0; c < D; ++c) {
      e(c) = S(1);
      op.perform_op(e.data(), T.col(c).data());
      e(c) = S(0);
    }
    const auto ev = sorted_eigenvalues<S>(T);
    converged = true;
    return ev.size() > 0 ? std::abs(ev(0)) : S(0);
  }
  // One value is enough (the radius of a positive operator is an eigenvalue, Krein-Rutman);
  // a wide subspace, since its spectrum (products of closed-loop eigenvalues) is clustered.
  const Index nev = 2, ncv = std::min<Index>(D, 80);
  Spectra::GenEigsSolver<MomentOperator<S, Second>> eigs(op, nev, ncv);
  eigs.init();
  const S tol = std::max(static_cast<S>(o.tolerance), S(100) * std::numeric_limits<S>::epsilon());
  eigs.compute(Spectra::SortRule::LargestMagn, o.max_iterations, tol);
  converged = eigs.info() == Spectra::CompInfo::Successful;
  S rho = 0;
  const auto ev = eigs.eigenvalues();
  for (Index k = 0; k < ev.size(); ++k) rho = std::max(rho, static_cast<S>(std::abs(ev(k))));
  if (!converged) note += "Arnoldi did not converge; the radius is the best Ritz estimate. ";
  return rho;
}

template <typename Scalar>
const DistributedMpc<Scalar>& distributed(
    const Controller<Scalar>& c, const char* what =
                                     "mean-square stability under loss needs DMPC or CP-DMPC (CMPC "
                                     "exchanges no messages)") {
  const auto* d = dynamic_cast<const DistributedMpc<Scalar>*>(&c);
  if (d == nullptr) throw InvalidArgument("controller", what);
  return *d;
}

template <typename Scalar>
void validate_loss_options(const LossOptions& o) {
  if (o.method != LossMethod::Auto && o.method != LossMethod::Exact &&
      o.method != LossMethod::MonteCarlo)
    throw InvalidArgument("options.method", "is not a LossMethod");
  if (!(o.exact_max_dimension >= 0))
    throw InvalidArgument("options.exact_max_dimension", "must be >= 0");
  if (!(o.tolerance > 0) || !std::isfinite(o.tolerance))
    throw InvalidArgument("options.tolerance", "must be positive and finite");
  if (o.max_iterations < 1) throw InvalidArgument("options.max_iterations", "must be >= 1");
  if (o.batches < 2) throw InvalidArgument("options.batches", "must be >= 2");
  if (o.paths < o.batches) throw InvalidArgument("options.paths", "must be >= options.batches");
  if (o.steps < 4) throw InvalidArgument("options.steps", "must be >= 4");
  if (!(o.loss_tolerance > 0) || !(o.loss_tolerance < 1))
    throw InvalidArgument("options.loss_tolerance", "must be in (0, 1)");
  if (o.delay < 0 || o.delay > LossOptions::kMaxDelay)
    throw InvalidArgument("options.delay", "must be in 0.." +
                                               std::to_string(LossOptions::kMaxDelay) +
                                               " samples, is " + std::to_string(o.delay));
}

/// Monte Carlo: random loss sequences of the linear loop from one random initial state,
/// scaled per path (a log-norm kept beside a unit vector, so that neither overflows).
template <typename Scalar>
void monte_carlo(const LossLoop<Scalar>& L, const std::vector<Scalar>& p, const LossOptions& o,
                 MeanSquareReport<Scalar>& r) {
  std::mt19937_64 gen(o.seed);
  std::normal_distribution<double> normal;
  std::uniform_real_distribution<double> uniform(0.0, 1.0);
  const Index n = L.n, K = o.steps, K1 = K / 2, links = static_cast<Index>(L.links.size());
  Vector<Scalar> z0(n);
  for (Index k = 0; k < n; ++k) z0(k) = static_cast<Scalar>(normal(gen));
  z0 /= z0.norm();
  const Index per_batch = o.paths / o.batches;
  std::vector<double> rates;
  // Mean of the paths at K1 and K (log-scaled sums), for the first moment.
  Vector<double> mean1 = Vector<double>::Zero(n), mean2 = Vector<double>::Zero(n);
  double mean_scale1 = -std::numeric_limits<double>::infinity(), mean_scale2 = mean_scale1;
  auto accumulate = [](Vector<double>& acc, double& scale, const Vector<Scalar>& z, double lg) {
    if (lg > scale) {
      if (std::isfinite(scale)) acc *= std::exp(scale - lg);
      scale = lg;
    }
    acc += std::exp(lg - scale) * z.template cast<double>();
  };
  Vector<Scalar> z(n), next(n);
  const Index freshest = freshest_age(L.Nu, o.delay);
  std::vector<Index> ages(static_cast<size_t>(links), freshest);
  for (Index b = 0; b < o.batches; ++b) {
    // log of sum over the batch of ||z_K1||^2 and ||z_K||^2
    double s1 = -std::numeric_limits<double>::infinity(), s2 = s1;
    auto lse = [](double acc, double v) {
      if (!std::isfinite(acc)) return v;
      const double m = std::max(acc, v);
      return m + std::log(std::exp(acc - m) + std::exp(v - m));
    };
    for (Index q = 0; q < per_batch; ++q) {
      z = z0;
      double lg = 0;  // log ||z||
      std::fill(ages.begin(), ages.end(), freshest);
      for (Index k = 1; k <= K; ++k) {
        apply_mode<Scalar>(L, ages.data(), z, next);
        const double nn = static_cast<double>(next.norm());
        if (!(nn > 0) || !std::isfinite(nn)) {
          lg = -std::numeric_limits<double>::infinity();
          break;
        }
        z = next / static_cast<Scalar>(nn);
        lg += std::log(nn);
        for (Index l = 0; l < links; ++l) {  // the ages of sample k
          const bool arrives = uniform(gen) >= static_cast<double>(p[static_cast<size_t>(l)]);
          ages[static_cast<size_t>(l)] =
              arrives ? freshest : std::min(ages[static_cast<size_t>(l)] + 1, L.Nu + 1);
        }
        if (k == K1) {
          s1 = lse(s1, 2 * lg);
          accumulate(mean1, mean_scale1, z, lg);
        }
      }
      if (std::isfinite(lg)) {
        s2 = lse(s2, 2 * lg);
        accumulate(mean2, mean_scale2, z, lg);
      }
    }
    rates.push_back(std::exp((s2 - s1) / (2.0 * static_cast<double>(K - K1))));
  }
  double mean = 0, var = 0;
  for (double v : rates) mean += v;
  mean /= static_cast<double>(rates.size());
  for (double v : rates) var += (v - mean) * (v - mean);
  var /= static_cast<double>(rates.size() - 1);
  const double half = 2.0 * std::sqrt(var / static_cast<double>(rates.size()));
  r.spectral_radius = static_cast<Scalar>(mean);
  r.confidence_low = static_cast<Scalar>(mean - half);
  r.confidence_high = static_cast<Scalar>(mean + half);
  const double m1 = std::log(mean1.norm()) + mean_scale1, m2 = std::log(mean2.norm()) + mean_scale2;
  r.mean_spectral_radius = static_cast<Scalar>(std::exp((m2 - m1) / static_cast<double>(K - K1)));
  r.stable = r.confidence_high < Scalar(1);
  r.converged = true;
  r.method = LossMethod::MonteCarlo;
}

}  // namespace detail

template <typename Scalar>
std::vector<std::pair<Index, Index>> loss_links(const DistributedMpc<Scalar>& controller) {
  return detail::make_loss_loop(controller).links;
}

template <typename Scalar>
Matrix<Scalar> loss_mode_matrix(const DistributedMpc<Scalar>& controller,
                                const std::vector<Index>& ages) {
  const auto L = detail::make_loss_loop(controller);
  if (ages.size() != L.links.size())
    throw InvalidArgument("ages", "must have one entry per link (" +
                                      std::to_string(L.links.size()) + "), has " +
                                      std::to_string(ages.size()));
  for (size_t l = 0; l < ages.size(); ++l)
    if (ages[l] < 1 || ages[l] > L.Nu + 1)
      throw InvalidArgument(detail::indexed("ages", static_cast<Index>(l)),
                            "must be in 1..Nu+1 = " + std::to_string(L.Nu + 1));
  Matrix<Scalar> M(L.n, L.n);
  Vector<Scalar> e = Vector<Scalar>::Zero(L.n);
  for (Index c = 0; c < L.n; ++c) {
    e(c) = Scalar(1);
    detail::apply_mode<Scalar>(L, ages.data(), e, M.col(c));
    e(c) = Scalar(0);
  }
  return M;
}

template <typename Scalar>
MeanSquareReport<Scalar> check_mean_square(const Controller<Scalar>& controller,
                                           const std::vector<Scalar>& link_loss,
                                           const LossOptions& options) {
  detail::validate_loss_options<Scalar>(options);
  const auto& c = detail::distributed(controller);
  const auto L = detail::make_loss_loop(c);
  const Index links = static_cast<Index>(L.links.size());
  if (static_cast<Index>(link_loss.size()) != links)
    throw InvalidArgument("link_loss", "must have one probability per link (" +
                                           std::to_string(links) + "), has " +
                                           std::to_string(link_loss.size()));
  MeanSquareReport<Scalar> r;
  for (Index l = 0; l < links; ++l) {
    const Scalar p = link_loss[static_cast<size_t>(l)];
    if (!(p >= Scalar(0) && p <= Scalar(1)))
      throw InvalidArgument(detail::indexed("link_loss", l), "must be in [0, 1]");
    r.loss = std::max(r.loss, p);
  }
  r.links = links;
  r.dimension = L.n;
  r.delay = options.delay;
  r.modes = std::pow(static_cast<double>(L.Nu + 2 - detail::freshest_age(L.Nu, options.delay)),
                     static_cast<double>(links));
  const double second_dimension = r.modes * static_cast<double>(L.n) * static_cast<double>(L.n);
  LossMethod method = options.method;
  if (method == LossMethod::Auto) {
    method = (second_dimension <= options.exact_max_dimension && links < 20)
                 ? LossMethod::Exact
                 : LossMethod::MonteCarlo;
    if (method == LossMethod::MonteCarlo) {
      std::ostringstream s;
      s << "the second-moment operator has " << second_dimension << " unknowns (modes " << r.modes
        << " x n^2), more than exact_max_dimension = " << options.exact_max_dimension
        << ": Monte Carlo estimate. ";
      r.note += s.str();
    }
  }
  if (method == LossMethod::MonteCarlo) {
    detail::monte_carlo(L, link_loss, options, r);
    return r;
  }
  if (links >= 20 || second_dimension > 1e9)
    throw InvalidArgument("options.method", "Exact would need an operator of " +
                                                std::to_string(second_dimension) +
                                                " unknowns; use MonteCarlo");
  const auto chain = detail::make_loss_chain<Scalar>(links, L.Nu, options.delay, link_loss);
  std::vector<Matrix<Scalar>> modes(static_cast<size_t>(chain.modes));
  std::vector<Index> ages(static_cast<size_t>(links));
  for (Index m = 0; m < chain.modes; ++m) {
    chain.ages_of(m, ages.data());
    modes[static_cast<size_t>(m)] = loss_mode_matrix(c, ages);
  }
  bool c1 = false, c2 = false;
  detail::MomentOperator<Scalar, false> first(modes, chain, L.n);
  detail::MomentOperator<Scalar, true> second(modes, chain, L.n);
  r.mean_spectral_radius = detail::moment_radius(first, options, c1, r.note);
  r.spectral_radius = std::sqrt(detail::moment_radius(second, options, c2, r.note));
  r.confidence_low = r.confidence_high = r.spectral_radius;
  r.converged = c1 && c2;
  r.stable = r.converged && r.spectral_radius < Scalar(1);
  r.method = LossMethod::Exact;
  return r;
}

template <typename Scalar>
MeanSquareReport<Scalar> check_mean_square(const Controller<Scalar>& controller,
                                           detail::NonDeduced<Scalar> loss,
                                           const LossOptions& options) {
  if (!(loss >= Scalar(0) && loss <= Scalar(1))) throw InvalidArgument("loss", "must be in [0, 1]");
  const auto& c = detail::distributed(controller);
  const auto links = detail::make_loss_loop(c).links.size();
  return check_mean_square(controller, std::vector<Scalar>(links, loss), options);
}

template <typename Scalar>
FailureReport<Scalar> check_failure_modes(const Controller<Scalar>& controller,
                                          const std::vector<Index>& dead,
                                          const SpectralOptions& options) {
  const auto& c = detail::distributed(
      controller, "failure modes need DMPC or CP-DMPC (CMPC has no local controller to lose)");
  const Index N = c.model().subsystems();
  std::vector<Index> which = dead;
  if (which.empty())
    for (Index i = 0; i < N; ++i) which.push_back(i);
  for (size_t k = 0; k < which.size(); ++k)
    if (which[k] < 0 || which[k] >= N)
      throw InvalidArgument(detail::indexed("dead", static_cast<Index>(k)),
                            "must be a subsystem index in 0.." + std::to_string(N - 1) + ", is " +
                                std::to_string(which[k]));
  // One mode per controller: a repeated index would report the same mode twice. O(N).
  std::vector<Index> first(static_cast<size_t>(N), -1);
  for (size_t k = 0; k < which.size(); ++k) {
    Index& f = first[static_cast<size_t>(which[k])];
    if (f >= 0)
      throw InvalidArgument(detail::indexed("dead", static_cast<Index>(k)),
                            "repeats dead[" + std::to_string(f) +
                                "] = " + std::to_string(which[k]));
    f = static_cast<Index>(k);
  }
  FailureReport<Scalar> r;
  r.all_stable = true;
  for (const Index i : which) {
    FailureMode<Scalar> m;
    m.dead = i;
    m.survivors = spectral_radius(c.closed_loop_sparse(std::vector<Index>{i}), options);
    m.dead_plant_radius = dense_spectral_radius(c.model().subsystem(i).A).spectral_radius;
    m.stable = m.survivors.converged && m.survivors.spectral_radius < Scalar(1) &&
               m.dead_plant_radius < Scalar(1);
    r.all_stable = r.all_stable && m.stable;
    r.modes.push_back(std::move(m));
  }
  return r;
}

namespace detail {
// The scan and bisection of max_loss over the verdicts of `check(p, options)`.
template <typename Scalar, typename Check>
MaxLossReport<Scalar> max_loss_scan(const LossOptions& options, Check check) {
  validate_loss_options<Scalar>(options);
  MaxLossReport<Scalar> r;
  // A verdict, not a radius to 1e-11: a looser Arnoldi tolerance is enough and much cheaper
  // (the second-moment spectrum, products of closed-loop eigenvalues, is clustered).
  LossOptions verdict = options;
  verdict.tolerance = std::max(options.tolerance, 1e-8);
  auto stable = [&](Scalar p) {
    ++r.evaluations;
    const MeanSquareReport<Scalar> m = check(p, verdict);
    r.method = m.method;
    return m.stable;
  };
  r.stable_without_loss = stable(Scalar(0));
  if (!r.stable_without_loss) return r;  // max_loss = 0
  Scalar last_stable = 0, first_unstable = -1;
  for (int k = 1; k <= 20; ++k) {
    const Scalar p = Scalar(k) / Scalar(20);
    if (stable(p)) {
      last_stable = p;
    } else {
      first_unstable = p;
      break;
    }
  }
  if (first_unstable < 0) {
    r.stable_at_total_loss = true;
    r.max_loss = 1;
    return r;
  }
  while (first_unstable - last_stable > static_cast<Scalar>(options.loss_tolerance)) {
    const Scalar mid = (last_stable + first_unstable) / 2;
    (stable(mid) ? last_stable : first_unstable) = mid;
  }
  r.max_loss = last_stable;
  return r;
}
}  // namespace detail

template <typename Scalar>
MaxLossReport<Scalar> max_loss(const Controller<Scalar>& controller, const LossOptions& options) {
  return detail::max_loss_scan<Scalar>(options, [&](Scalar p, const LossOptions& o) {
    return check_mean_square(controller, p, o);
  });
}

namespace detail {
// The check with filters of error radius f from the controllers' check: the diagonal blocks of
// the block-triangular moment operators (loss.hpp).
template <typename Scalar>
MeanSquareReport<Scalar> with_filters(MeanSquareReport<Scalar> r, Scalar f) {
  using std::sqrt;
  r.estimation_error_radius = f;
  const Scalar mean = r.mean_spectral_radius;
  auto combine = [f, mean](Scalar controllers) {
    return std::max({controllers, sqrt(mean * f), f});
  };
  r.spectral_radius = combine(r.spectral_radius);
  r.confidence_low = combine(r.confidence_low);
  r.confidence_high = combine(r.confidence_high);
  r.mean_spectral_radius = std::max(mean, f);
  r.stable = r.method == LossMethod::Exact ? r.converged && r.spectral_radius < Scalar(1)
                                           : r.confidence_high < Scalar(1);
  return r;
}

// Validates the estimators against the controller exactly as the nominal check does, and
// returns their error radius, which the loss does not change.
template <typename Scalar>
Scalar filters_radius(const Controller<Scalar>& controller,
                      const std::vector<LocalEstimator<Scalar>>& estimators) {
  (void)closed_loop_with_estimators(controller, estimators);
  return estimation_error_radius(estimators);
}
}  // namespace detail

template <typename Scalar>
MeanSquareReport<Scalar> check_mean_square(const Controller<Scalar>& controller,
                                           const std::vector<LocalEstimator<Scalar>>& estimators,
                                           detail::NonDeduced<Scalar> loss,
                                           const LossOptions& options) {
  const Scalar f = detail::filters_radius(controller, estimators);
  return detail::with_filters(check_mean_square(controller, loss, options), f);
}

template <typename Scalar>
MaxLossReport<Scalar> max_loss(const Controller<Scalar>& controller,
                               const std::vector<LocalEstimator<Scalar>>& estimators,
                               const LossOptions& options) {
  const Scalar f = detail::filters_radius(controller, estimators);  // once, not per verdict
  return detail::max_loss_scan<Scalar>(options, [&](Scalar p, const LossOptions& o) {
    return detail::with_filters(check_mean_square(controller, p, o), f);
  });
}

}  // namespace dmpc
