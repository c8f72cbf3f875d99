// Pairing analysis of a coupled model (issue 15, part 1): the plant's frequency response, the
// relative gain array (RGA) at steady state and at a frequency, the Niederlinski index, and for
// every candidate pairing of input blocks to subsystems whether it passes the steady-state
// conditions for decentralised integral control.
//
// The theorems used (Skogestad & Postlethwaite, "Multivariable Feedback Control", 2nd ed. 2005,
// section 10.6; Grosdidier, Morari & Holt, Ind. Eng. Chem. Fundam. 24 (1985) 221-235), for a
// stable plant G (every |eig(A)| < 1 here) under a decentralised controller with integral
// action in every loop (the discrete plant's steady state is z = 1):
//  * Niederlinski: if NI = det G(1) / prod det G_ii(1) < 0 (paired blocks on the diagonal), the
//    closed loop is unstable, or becomes unstable when loops are detuned or opened, for EVERY
//    such controller: NI > 0 is NECESSARY for decentralised integral controllability (DIC).
//    For 2x2 plants with scalar blocks NI > 0 is also SUFFICIENT for DIC. For blocks larger than
//    1x1 the block form (Manousiouthakis, Savage & Arkun 1986) is the same necessary condition.
//  * Negative paired relative gain: if a paired lambda_ii(1) < 0, the closed loop with integral
//    action has at least one of: it is unstable; the loop with the negative gain is unstable
//    alone; it becomes unstable when that loop is opened (saturates, fails). So lambda_ii(1) > 0
//    for every pair is NECESSARY for DIC (integrity); it is not sufficient for n >= 3.
// Neither condition says anything about controllers that are not decentralised (CMPC, or
// DMPC / CP-DMPC, which exchange their plans): for those the conditions describe what the
// local loops face when the exchanged information is poor; the certificate (stability.hpp) is
// the verdict on the controller actually configured.
#pragma once

#include <dmpc/model/subsystem.hpp>

#include <complex>
#include <string>
#include <vector>

namespace dmpc {

/// A dense complex matrix (frequency responses, the RGA at a frequency).
template <typename Scalar>
using ComplexMatrix = Eigen::Matrix<std::complex<Scalar>, Eigen::Dynamic, Eigen::Dynamic>;

/// G(z) = C (zI - A)^{-1} B of the whole coupled model (paper eq. 1, physical model, not the
/// velocity form): rows are the outputs stacked by subsystem (model.output_offset), columns the
/// inputs stacked by owner subsystem (model.input_offset). A is block diagonal (the subsystems
/// couple through inputs only), so each subsystem's rows come from its own (zI - A_i) solve.
/// Throws InvalidArgument("subsystems[i].A") when zI - A_i is singular (z an eigenvalue of
/// A_i, to working precision: smallest singular value <= n eps max(largest, |z|, max |A_i|)),
/// and
/// InvalidArgument("z") for a non-finite z.
template <typename Scalar>
ComplexMatrix<Scalar> frequency_response(const CoupledModel<Scalar>& model, std::complex<Scalar> z);

/// The steady-state gain G(1) = C (I - A)^{-1} B (real). Throws InvalidArgument
/// ("subsystems[i].A") when I - A_i is singular: an integrating subsystem has no steady-state
/// gain, and the steady-state RGA and Niederlinski index do not exist for it.
template <typename Scalar>
Matrix<Scalar> steady_state_gain(const CoupledModel<Scalar>& model);

/// The relative gain array Lambda = G .* (G^{-1})^T (Bristol 1966) of a square nonsingular G:
/// Lambda(i, j) is the gain from input j to output i with the other loops open, divided by that
/// gain with the other outputs held perfectly. Every row and every column sums to 1. Only
/// square G: a non-square G throws InvalidArgument(field) (no pseudo-inverse RGA); a singular
/// G (rank-deficient to working precision, judged by the singular values) or a non-finite entry
/// throws InvalidArgument(field) too.
template <typename Scalar>
Matrix<Scalar> relative_gain_array(const Matrix<Scalar>& G, const std::string& field = "G");

/// The RGA of a complex G (a frequency response): the same formula, entries complex. Throws as
/// the real one.
template <typename Scalar>
ComplexMatrix<Scalar> relative_gain_array(const ComplexMatrix<Scalar>& G,
                                          const std::string& field = "G");

/// The Niederlinski index of a pairing in which output block i (rows from row_offsets[i] to
/// row_offsets[i+1]-1) is paired with input block pairing[i] (columns from
/// col_offsets[pairing[i]]): NI = det(G P) / prod_i det(G_i,pairing[i]), where G P reorders the
/// column blocks so the paired blocks lie on the diagonal (so the sign of the permutation is
/// included: for a 2x2 with the off-diagonal pairing NI = -det G / (g12 g21)). With 1x1 blocks this
/// is the classic index det G / prod g_ii of the reordered G. Offsets have one more entry than
/// blocks, start at 0 and end at G's size; pairing must be a permutation whose paired blocks are
/// square. Throws InvalidArgument naming "G", "row_offsets", "col_offsets" or "pairing" (the
/// offending argument); a paired block that is singular throws InvalidArgument("pairing") as well
/// (the index does not exist: that pairing has no gain to control with).
template <typename Scalar>
Scalar niederlinski_index(const Matrix<Scalar>& G, const std::vector<Index>& row_offsets,
                          const std::vector<Index>& col_offsets, const std::vector<Index>& pairing);

/// What the steady-state conditions say about one pairing (see the file comment for the
/// theorems and whether each is necessary or sufficient).
enum class PairingVerdict {
  /// NI > 0 and every paired relative gain > 0 (scalar blocks), or NI > 0 (blocks): the
  /// necessary conditions for decentralised integral control hold (sufficient only for 2x2).
  Compatible,
  /// NI > 0 but a paired relative gain is negative: no integrity (losing or saturating that
  /// loop destabilises the rest, or the loop is unstable alone).
  NoIntegrity,
  /// NI < 0: decentralised integral control with this pairing is unstable, or loses stability
  /// when loops are detuned or opened, for every tuning.
  IntegralUnstable,
  /// A paired block of G(1) is singular: the index does not exist, nothing to control with.
  PairedGainSingular,
};
/// "compatible", "no_integrity", "integral_unstable" or "paired_gain_singular".
inline const char* to_string(PairingVerdict verdict) {
  switch (verdict) {
    case PairingVerdict::Compatible: return "compatible";
    case PairingVerdict::NoIntegrity: return "no_integrity";
    case PairingVerdict::IntegralUnstable: return "integral_unstable";
    case PairingVerdict::PairedGainSingular: return "paired_gain_singular";
  }
  return "?";
}

/// One paired block of a candidate pairing.
template <typename Scalar>
struct PairedBlock {
  /// The subsystem whose outputs are paired.
  Index subsystem = 0;
  /// The subsystem that owns the input block paired with them.
  Index input_block = 0;
  /// G_ij(1): the steady-state gain from that input block to those outputs.
  Matrix<Scalar> gain;
  /// The block relative gain G_ij(1) (G(1)^{-1})_ji (square, outputs x outputs); for 1x1 blocks
  /// its single entry is the relative gain lambda_ij(1) of the RGA.
  Matrix<Scalar> block_relative_gain;
  /// 1x1 blocks: lambda_ij(1). Larger blocks: det of block_relative_gain (reported only; no
  /// integrity theorem is applied to it).
  Scalar relative_gain = 0;
  /// |lambda_ij| of the RGA at the report's frequency (1x1 blocks; larger blocks: |det| of the
  /// complex block relative gain there).
  Scalar relative_gain_magnitude_at_frequency = 0;
};

/// One candidate pairing: subsystem i's outputs controlled with the input block owned by
/// subsystem input_block[i].
template <typename Scalar>
struct PairingCandidate {
  /// input_block[i]: the owner (in the model) of the input block paired with subsystem i.
  std::vector<Index> input_block;
  /// True for the model's own pairing (input_block[i] == i for every i).
  bool configured = false;
  /// The paired blocks, one per subsystem, in subsystem order.
  std::vector<PairedBlock<Scalar>> blocks;
  /// Niederlinski index at steady state (0 when verdict == PairedGainSingular).
  Scalar niederlinski = 0;
  /// Every paired block is 1x1 (the relative-gain integrity condition is then applied).
  bool scalar_blocks = true;
  /// RGA number at steady state. Scalar blocks: sum |Lambda(1) - P| over all entries, P the
  /// pairing's 0/1 matrix (0 for a perfectly decoupled pairing; Skogestad & Postlethwaite,
  /// section 10.6). Larger blocks: sum over the paired blocks of sum |BRG_i - I| (BRG_i the
  /// block relative gain; a definition of this library, 0 when the blocks are decoupled).
  Scalar rga_number = 0;
  /// The same at the report's frequency (Lambda(e^{j w}), entries complex, |.| the modulus).
  Scalar rga_number_at_frequency = 0;
  /// The verdict of the steady-state conditions.
  PairingVerdict verdict = PairingVerdict::Compatible;
  /// One sentence with the numbers behind the verdict.
  std::string explanation;
};

/// Options of analyze_pairings.
struct PairingOptions {
  /// The most candidate pairings enumerated (N! permutations of the input blocks at most);
  /// more throws InvalidArgument("max_pairings").
  Index max_pairings = 40320;
};

/// The pairing analysis of a model.
template <typename Scalar>
struct PairingReport {
  /// The steady-state gain G(1) (outputs stacked by subsystem x inputs stacked by owner).
  Matrix<Scalar> steady_state_gain;
  /// The RGA of G(1).
  Matrix<Scalar> rga;
  /// The frequency of the second RGA, in radians per sample (z = e^{j frequency}).
  Scalar frequency = 0;
  /// G(e^{j frequency}).
  ComplexMatrix<Scalar> gain_at_frequency;
  /// The RGA of G(e^{j frequency}).
  ComplexMatrix<Scalar> rga_at_frequency;
  /// Entrywise |rga_at_frequency|.
  Matrix<Scalar> rga_magnitude_at_frequency;
  /// The spectral radius of the plant's A: the theorems assume < 1 (a stable plant).
  Scalar plant_spectral_radius = 0;
  /// plant_spectral_radius < 1: the hypothesis of the theorems holds.
  bool plant_stable = false;
  /// Every pairing of input blocks to subsystems with matching sizes (outputs(i) ==
  /// inputs(input_block[i])), the configured one first, then in lexicographic order.
  std::vector<PairingCandidate<Scalar>> candidates;
};

/// The pairing analysis of `model` at steady state and at `frequency` (radians per sample,
/// in (0, pi]; see closed_loop_bandwidth for the default the tools use). Needs a square G:
/// throws InvalidArgument("model") when the total outputs differ from the total inputs or no
/// pairing has matching block sizes, InvalidArgument("subsystems[i].A") for an integrating
/// subsystem (I - A_i singular) or an A_i with an eigenvalue at e^{j frequency},
/// InvalidArgument("frequency") outside (0, pi], InvalidArgument("G") when G(1) or G(e^{jw}) is
/// singular, InvalidArgument("max_pairings") for too many candidates.
template <typename Scalar>
PairingReport<Scalar> analyze_pairings(const CoupledModel<Scalar>& model, Scalar frequency,
                                       const PairingOptions& options = {});

/// The closed-loop bandwidth used by the pairing report, in radians per sample: the inverse of
/// the dominant time constant of a closed loop with spectral radius rho, -ln(rho) (a first-order
/// loop with pole rho has |1 - rho e^{-jw}| growing past that frequency). Needs 0 < rho < 1:
/// throws InvalidArgument("spectral_radius") otherwise (an unstable loop has no bandwidth).
/// The result is capped at pi (the Nyquist frequency).
template <typename Scalar>
Scalar closed_loop_bandwidth(Scalar spectral_radius);

#ifndef DMPC_HEADER_ONLY
extern template ComplexMatrix<double> frequency_response(const CoupledModel<double>&,
                                                         std::complex<double>);
extern template ComplexMatrix<float> frequency_response(const CoupledModel<float>&,
                                                        std::complex<float>);
extern template Matrix<double> steady_state_gain(const CoupledModel<double>&);
extern template Matrix<float> steady_state_gain(const CoupledModel<float>&);
extern template Matrix<double> relative_gain_array(const Matrix<double>&, const std::string&);
extern template Matrix<float> relative_gain_array(const Matrix<float>&, const std::string&);
extern template ComplexMatrix<double> relative_gain_array(const ComplexMatrix<double>&,
                                                          const std::string&);
extern template ComplexMatrix<float> relative_gain_array(const ComplexMatrix<float>&,
                                                         const std::string&);
extern template double niederlinski_index(const Matrix<double>&, const std::vector<Index>&,
                                          const std::vector<Index>&, const std::vector<Index>&);
extern template float niederlinski_index(const Matrix<float>&, const std::vector<Index>&,
                                         const std::vector<Index>&, const std::vector<Index>&);
extern template PairingReport<double> analyze_pairings(const CoupledModel<double>&, double,
                                                       const PairingOptions&);
extern template PairingReport<float> analyze_pairings(const CoupledModel<float>&, float,
                                                      const PairingOptions&);
extern template double closed_loop_bandwidth(double);
extern template float closed_loop_bandwidth(float);
#endif

}  // namespace dmpc

#ifdef DMPC_HEADER_ONLY
#include "pairing-inl.hpp"
#endif
