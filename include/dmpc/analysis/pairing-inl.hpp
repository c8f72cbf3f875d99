// Analysis layer: the pairing analysis (definitions of pairing.hpp).
#pragma once

#include <dmpc/analysis/pairing.hpp>

#include <Eigen/Eigenvalues>
#include <Eigen/LU>
#include <Eigen/SVD>

#include <algorithm>
#include <cmath>
#include <iomanip>
#include <limits>
#include <sstream>
#include <string>
#include <utility>
#include <vector>

namespace dmpc {

namespace detail {

template <typename T>
bool entry_finite(const T& v) {
  return std::isfinite(v);
}
template <typename Scalar>
bool entry_finite(const std::complex<Scalar>& v) {
  return std::isfinite(v.real()) && std::isfinite(v.imag());
}

template <typename T>
bool all_entries_finite(const Eigen::Matrix<T, Eigen::Dynamic, Eigen::Dynamic>& M) {
  for (Index c = 0; c < M.cols(); ++c)
    for (Index r = 0; r < M.rows(); ++r)
      if (!entry_finite(M(r, c))) return false;
  return true;
}

// Smallest and largest singular value of a square M (0, 0 for an empty M).
template <typename T>
std::pair<typename Eigen::NumTraits<T>::Real, typename Eigen::NumTraits<T>::Real> singular_range(
    const Eigen::Matrix<T, Eigen::Dynamic, Eigen::Dynamic>& M) {
  using Real = typename Eigen::NumTraits<T>::Real;
  if (M.size() == 0) return {Real(0), Real(0)};
  const Eigen::JacobiSVD<Eigen::Matrix<T, Eigen::Dynamic, Eigen::Dynamic>> svd(M);
  const auto& s = svd.singularValues();
  return {s.minCoeff(), s.maxCoeff()};
}

// Singular to working precision: sigma_min <= n eps sigma_max (or M == 0).
template <typename Real>
bool numerically_singular(Real smin, Real smax, Index n) {
  return !(smax > Real(0)) ||
         smin <= static_cast<Real>(n) * std::numeric_limits<Real>::epsilon() * smax;
}

template <typename Scalar>
std::string format_number(Scalar v) {
  std::ostringstream os;
  os << std::setprecision(4) << static_cast<double>(v);
  return os.str();
}

template <typename Scalar>
std::string format_complex(const std::complex<Scalar>& z) {
  std::ostringstream os;
  os << std::setprecision(6) << '(' << static_cast<double>(z.real()) << ", "
     << static_cast<double>(z.imag()) << ')';
  return os.str();
}

// G(z), with the message of a singular zI - A_i naming the field subsystems[i].A.
template <typename Scalar>
ComplexMatrix<Scalar> response(const CoupledModel<Scalar>& model, std::complex<Scalar> z) {
  using C = std::complex<Scalar>;
  using CMatrix = ComplexMatrix<Scalar>;
  if (!entry_finite(z)) throw InvalidArgument("z", "is not finite");
  detail::require_input_coupled(model, "the pairing analysis");
  CMatrix G = CMatrix::Zero(model.total_outputs(), model.total_inputs());
  for (Index i = 0; i < model.subsystems(); ++i) {
    const Subsystem<Scalar>& s = model.subsystem(i);
    const Index n = s.A.rows();
    const CMatrix M = z * CMatrix::Identity(n, n) - s.A.template cast<C>();
    const auto [smin, smax] = singular_range(M);
    // Relative to the size of what was subtracted (for 1x1 blocks smin == smax always).
    const Scalar scale = n > 0 ? std::max({smax, std::abs(z), s.A.cwiseAbs().maxCoeff()})
                               : Scalar(0);
    if (n > 0 && numerically_singular(smin, scale, n)) {
      const std::string field = "subsystems[" + std::to_string(i) + "].A";
      if (z == C(1))
        throw InvalidArgument(field, "I - A is singular (smallest singular value " +
                                         format_number(smin) + ", largest " + format_number(smax) +
                                         "): A has an eigenvalue at 1, an integrating "
                                         "subsystem, which has no steady-state gain");
      throw InvalidArgument(field, "zI - A is singular at z = " + format_complex(z) +
                                       " (smallest singular value " + format_number(smin) +
                                       "): A has an eigenvalue there");
    }
    if (n == 0) continue;
    const Eigen::PartialPivLU<CMatrix> lu(M);
    const CMatrix Ci = s.C.template cast<C>();
    for (const Coupling<Scalar>& c : s.couplings)
      G.block(model.output_offset(i), model.input_offset(c.from), s.C.rows(),
              c.B.cols()) = Ci * lu.solve(c.B.template cast<C>());
  }
  return G;
}

template <typename T>
Eigen::Matrix<T, Eigen::Dynamic, Eigen::Dynamic> rga(
    const Eigen::Matrix<T, Eigen::Dynamic, Eigen::Dynamic>& G, const std::string& field) {
  if (G.rows() != G.cols())
    throw InvalidArgument(field, "is " + dims(G.rows(), G.cols()) +
                                     ", not square: the relative gain array is computed for "
                                     "square gains only (no pseudo-inverse RGA)");
  if (G.size() == 0) throw InvalidArgument(field, "is empty");
  if (!all_entries_finite(G)) throw InvalidArgument(field, "has a non-finite entry");
  const auto [smin, smax] = singular_range(G);
  if (numerically_singular(smin, smax, G.rows()))
    throw InvalidArgument(field, "is singular (smallest singular value " + format_number(smin) +
                                     ", largest " + format_number(smax) +
                                     "): the relative gain array does not exist");
  const Eigen::Matrix<T, Eigen::Dynamic, Eigen::Dynamic> inverse = G.fullPivLu().inverse();
  return G.cwiseProduct(inverse.transpose());
}

// The reordered G P (paired column blocks on the diagonal, at the row offsets).
template <typename T>
Eigen::Matrix<T, Eigen::Dynamic, Eigen::Dynamic> paired_on_diagonal(
    const Eigen::Matrix<T, Eigen::Dynamic, Eigen::Dynamic>& G,
    const std::vector<Index>& row_offsets, const std::vector<Index>& col_offsets,
    const std::vector<Index>& pairing) {
  Eigen::Matrix<T, Eigen::Dynamic, Eigen::Dynamic> GP(G.rows(), G.cols());
  for (std::size_t i = 0; i < pairing.size(); ++i) {
    const Index w = row_offsets[i + 1] - row_offsets[i];
    GP.middleCols(row_offsets[i],
                  w) = G.middleCols(col_offsets[static_cast<std::size_t>(pairing[i])], w);
  }
  return GP;
}

// NI of a validated pairing; false when a paired block is singular (relative to G's norm).
template <typename Scalar>
bool niederlinski(const Matrix<Scalar>& G, const std::vector<Index>& row_offsets,
                  const std::vector<Index>& col_offsets, const std::vector<Index>& pairing,
                  Scalar& ni, Index& singular_block) {
  const Matrix<Scalar> GP = paired_on_diagonal(G, row_offsets, col_offsets, pairing);
  const Scalar gmax = singular_range(G).second;
  Scalar product = 1;
  for (std::size_t i = 0; i < pairing.size(); ++i) {
    const Index w = row_offsets[i + 1] - row_offsets[i];
    const Matrix<Scalar> block = GP.block(row_offsets[i], row_offsets[i], w, w);
    const Scalar smin = singular_range(block).first;
    if (numerically_singular(smin, gmax, w)) {
      singular_block = static_cast<Index>(i);
      return false;
    }
    product *= block.fullPivLu().determinant();
  }
  ni = GP.fullPivLu().determinant() / product;
  return true;
}

// Offsets: blocks + 1 entries, from 0 to `size`, strictly increasing.
inline void check_offsets(const std::vector<Index>& offsets, std::size_t blocks, Index size,
                          const std::string& field) {
  if (offsets.size() != blocks + 1)
    throw InvalidArgument(field, "has " + std::to_string(offsets.size()) + " entries, expected " +
                                     std::to_string(blocks + 1) + " (one per block and the end)");
  if (offsets.front() != 0 || offsets.back() != size)
    throw InvalidArgument(field, "must start at 0 and end at " + std::to_string(size));
  for (std::size_t k = 0; k + 1 < offsets.size(); ++k)
    if (offsets[k + 1] <= offsets[k])
      throw InvalidArgument(field, "is not strictly increasing at entry " + std::to_string(k));
}

// Every assignment of input blocks to subsystems with matching sizes, lexicographic, by
// backtracking (only the matching ones are visited); throws past max_pairings.
template <typename Scalar>
void enumerate_pairings(const CoupledModel<Scalar>& model, Index max_pairings,
                        std::vector<Index>& current, std::vector<bool>& used,
                        std::vector<std::vector<Index>>& out) {
  const Index N = model.subsystems();
  const Index i = static_cast<Index>(current.size());
  if (i == N) {
    if (static_cast<Index>(out.size()) >= max_pairings)
      throw InvalidArgument("max_pairings", "more than " + std::to_string(max_pairings) +
                                                " candidate pairings; raise it to enumerate them");
    out.push_back(current);
    return;
  }
  for (Index j = 0; j < N; ++j) {
    if (used[static_cast<std::size_t>(j)] || model.inputs(j) != model.outputs(i)) continue;
    used[static_cast<std::size_t>(j)] = true;
    current.push_back(j);
    enumerate_pairings(model, max_pairings, current, used, out);
    current.pop_back();
    used[static_cast<std::size_t>(j)] = false;
  }
}

}  // namespace detail

template <typename Scalar>
ComplexMatrix<Scalar> frequency_response(const CoupledModel<Scalar>& model,
                                         std::complex<Scalar> z) {
  return detail::response(model, z);
}

template <typename Scalar>
Matrix<Scalar> steady_state_gain(const CoupledModel<Scalar>& model) {
  return detail::response(model, std::complex<Scalar>(1)).real();
}

template <typename Scalar>
Matrix<Scalar> relative_gain_array(const Matrix<Scalar>& G, const std::string& field) {
  return detail::rga(G, field);
}

template <typename Scalar>
ComplexMatrix<Scalar> relative_gain_array(const ComplexMatrix<Scalar>& G,
                                          const std::string& field) {
  return detail::rga(G, field);
}

template <typename Scalar>
Scalar niederlinski_index(const Matrix<Scalar>& G, const std::vector<Index>& row_offsets,
                          const std::vector<Index>& col_offsets,
                          const std::vector<Index>& pairing) {
  if (G.rows() != G.cols() || G.size() == 0)
    throw InvalidArgument("G", "is " + detail::dims(G.rows(), G.cols()) +
                                   ", not square: the Niederlinski index needs a square gain");
  if (!detail::all_entries_finite(G)) throw InvalidArgument("G", "has a non-finite entry");
  if (pairing.empty()) throw InvalidArgument("pairing", "is empty");
  detail::check_offsets(row_offsets, pairing.size(), G.rows(), "row_offsets");
  detail::check_offsets(col_offsets, pairing.size(), G.cols(), "col_offsets");
  std::vector<bool> seen(pairing.size(), false);
  for (std::size_t i = 0; i < pairing.size(); ++i) {
    const Index j = pairing[i];
    if (j < 0 || j >= static_cast<Index>(pairing.size()) || seen[static_cast<std::size_t>(j)])
      throw InvalidArgument("pairing", "is not a permutation of the blocks (entry " +
                                           std::to_string(i) + " is " + std::to_string(j) + ")");
    seen[static_cast<std::size_t>(j)] = true;
    const Index rows = row_offsets[i + 1] - row_offsets[i];
    const Index cols = col_offsets[static_cast<std::size_t>(j) + 1] -
                       col_offsets[static_cast<std::size_t>(j)];
    if (rows != cols)
      throw InvalidArgument("pairing", "pairs output block " + std::to_string(i) + " (" +
                                           std::to_string(rows) + " rows) with input block " +
                                           std::to_string(j) + " (" + std::to_string(cols) +
                                           " columns): paired blocks must be square");
  }
  Scalar ni = 0;
  Index singular = -1;
  if (!detail::niederlinski(G, row_offsets, col_offsets, pairing, ni, singular))
    throw InvalidArgument("pairing", "the paired block " + std::to_string(singular) +
                                         " of G is singular: the Niederlinski index does not "
                                         "exist");
  return ni;
}

template <typename Scalar>
PairingReport<Scalar> analyze_pairings(const CoupledModel<Scalar>& model, Scalar frequency,
                                       const PairingOptions& options) {
  using C = std::complex<Scalar>;
  const Scalar pi = static_cast<Scalar>(3.14159265358979323846);
  if (!(std::isfinite(frequency) && frequency > 0 && frequency <= pi))
    throw InvalidArgument("frequency", "is " + detail::format_number(frequency) +
                                           " rad/sample, must be in (0, pi]");
  if (options.max_pairings < 1) throw InvalidArgument("max_pairings", "must be >= 1");
  const Index N = model.subsystems();
  if (N < 1) throw InvalidArgument("model", "has no subsystem");
  if (model.total_outputs() != model.total_inputs())
    throw InvalidArgument("model", "has " + std::to_string(model.total_outputs()) +
                                       " outputs and " + std::to_string(model.total_inputs()) +
                                       " inputs: a pairing needs a square plant");

  PairingReport<Scalar> r;
  r.frequency = frequency;
  for (Index i = 0; i < N; ++i) {
    const Matrix<Scalar>& A = model.subsystem(i).A;
    if (A.size() == 0) continue;
    const Eigen::EigenSolver<Matrix<Scalar>> es(A, false);
    r.plant_spectral_radius = std::max(r.plant_spectral_radius,
                                       es.eigenvalues().cwiseAbs().maxCoeff());
  }
  r.plant_stable = r.plant_spectral_radius < Scalar(1);

  r.steady_state_gain = steady_state_gain(model);
  r.rga = relative_gain_array(r.steady_state_gain, "G");
  r.gain_at_frequency = frequency_response(model, std::polar(Scalar(1), frequency));
  r.rga_at_frequency = relative_gain_array(r.gain_at_frequency, "G");
  r.rga_magnitude_at_frequency = r.rga_at_frequency.cwiseAbs();
  const Matrix<Scalar> inverse = r.steady_state_gain.fullPivLu().inverse();
  const ComplexMatrix<Scalar> inverse_w = r.gain_at_frequency.fullPivLu().inverse();

  std::vector<std::vector<Index>> pairings;
  {
    std::vector<Index> current;
    std::vector<bool> used(static_cast<std::size_t>(N), false);
    detail::enumerate_pairings(model, options.max_pairings, current, used, pairings);
  }
  if (pairings.empty())
    throw InvalidArgument("model",
                          "no assignment of input blocks to subsystems has matching "
                          "sizes (outputs of i == inputs of the block paired with i)");
  std::vector<Index> identity(static_cast<std::size_t>(N));
  for (Index i = 0; i < N; ++i) identity[static_cast<std::size_t>(i)] = i;
  const auto own = std::find(pairings.begin(), pairings.end(), identity);
  if (own != pairings.end()) std::rotate(pairings.begin(), own, own + 1);

  std::vector<Index> row_offsets, col_offsets;
  for (Index i = 0; i <= N; ++i) {
    row_offsets.push_back(i < N ? model.output_offset(i) : model.total_outputs());
    col_offsets.push_back(i < N ? model.input_offset(i) : model.total_inputs());
  }

  for (const std::vector<Index>& p : pairings) {
    PairingCandidate<Scalar> c;
    c.input_block = p;
    c.configured = p == identity;
    Matrix<Scalar> P = Matrix<Scalar>::Zero(r.rga.rows(), r.rga.cols());
    Scalar block_number = 0, block_number_w = 0;
    bool negative_gain = false;
    std::string gains;
    for (Index i = 0; i < N; ++i) {
      const Index j = p[static_cast<std::size_t>(i)];
      const Index ro = model.output_offset(i), co = model.input_offset(j), w = model.outputs(i);
      PairedBlock<Scalar> b;
      b.subsystem = i;
      b.input_block = j;
      b.gain = r.steady_state_gain.block(ro, co, w, w);
      b.block_relative_gain = b.gain * inverse.block(co, ro, w, w);
      const ComplexMatrix<Scalar> brg_w = r.gain_at_frequency.block(ro, co, w, w) *
                                          inverse_w.block(co, ro, w, w);
      if (w == 1) {
        b.relative_gain = b.block_relative_gain(0, 0);
        b.relative_gain_magnitude_at_frequency = std::abs(brg_w(0, 0));
      } else {
        c.scalar_blocks = false;
        b.relative_gain = b.block_relative_gain.fullPivLu().determinant();
        b.relative_gain_magnitude_at_frequency = std::abs(brg_w.fullPivLu().determinant());
      }
      if (w == 1 && b.relative_gain < 0) negative_gain = true;
      const Matrix<Scalar> I = Matrix<Scalar>::Identity(w, w);
      block_number += (b.block_relative_gain - I).cwiseAbs().sum();
      block_number_w += (brg_w - I.template cast<C>()).cwiseAbs().sum();
      for (Index k = 0; k < w; ++k) P(ro + k, co + k) = 1;
      gains += (i ? ", " : "") + detail::format_number(b.relative_gain);
      c.blocks.push_back(std::move(b));
    }
    if (c.scalar_blocks) {
      c.rga_number = (r.rga - P).cwiseAbs().sum();
      c.rga_number_at_frequency = (r.rga_at_frequency - P.template cast<C>()).cwiseAbs().sum();
    } else {
      c.rga_number = block_number;
      c.rga_number_at_frequency = block_number_w;
    }
    Index singular = -1;
    const bool exists = detail::niederlinski(r.steady_state_gain, row_offsets, col_offsets, p,
                                             c.niederlinski, singular);
    const std::string what = c.scalar_blocks ? "paired relative gains"
                                             : "det of the block relative gains";
    std::string e;
    const std::string ni = "NI = " + detail::format_number(c.niederlinski);
    std::string paired = what;
    paired += " ";
    paired += gains;
    if (!r.plant_stable) {
      e += "the plant is not stable (spectral radius ";
      e += detail::format_number(r.plant_spectral_radius);
      e += " >= 1), so the theorems' hypothesis fails and the verdict is only indicative; ";
    }
    if (!exists) {
      c.niederlinski = 0;
      c.verdict = PairingVerdict::PairedGainSingular;
      e += "the steady-state gain of paired block ";
      e += std::to_string(singular);
      e += " is singular: that subsystem has no steady-state gain to control with";
    } else if (c.niederlinski < 0) {
      c.verdict = PairingVerdict::IntegralUnstable;
      e += ni;
      e += " < 0: decentralised integral control with this pairing is unstable, or loses "
           "stability when a loop is detuned or opened, for every tuning (Niederlinski; NI > 0 "
           "is necessary); ";
      e += paired;
    } else if (negative_gain) {
      c.verdict = PairingVerdict::NoIntegrity;
      e += ni;
      e += " > 0 but ";
      e += paired;
      e += " include a negative one: no integrity (the loop is unstable alone, or opening or "
           "saturating it destabilises the rest)";
    } else {
      c.verdict = PairingVerdict::Compatible;
      e += ni;
      e += " > 0, ";
      e += paired;
      if (c.scalar_blocks) e += " all > 0";
      e += ": the necessary conditions for decentralised integral control hold";
      e += N == 2 && c.scalar_blocks ? " (sufficient for a 2x2)" : " (not sufficient)";
    }
    c.explanation = std::move(e);
    r.candidates.push_back(std::move(c));
  }
  return r;
}

template <typename Scalar>
Scalar closed_loop_bandwidth(Scalar spectral_radius) {
  if (!(std::isfinite(spectral_radius) && spectral_radius > 0 && spectral_radius < 1))
    throw InvalidArgument("spectral_radius",
                          "is " + detail::format_number(spectral_radius) +
                              ", must be in (0, 1): an unstable (or deadbeat) loop has no "
                              "dominant time constant");
  const Scalar pi = static_cast<Scalar>(3.14159265358979323846);
  return std::min(pi, -std::log(spectral_radius));
}

}  // namespace dmpc
