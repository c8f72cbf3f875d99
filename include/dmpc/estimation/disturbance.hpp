// Estimation layer: the offset-free disturbance model and the steady-state target calculation
// (Pannocchia and Rawlings 2003; Maeder, Borrelli and Morari 2009).
#pragma once

#include <dmpc/model/subsystem.hpp>

#include <string>
#include <vector>

namespace dmpc {

/// Which constant disturbance d (d(k+1) = d(k)) augments a model
///   x(k+1) = A x + B u + Bd d,   y = C x + Cd d.
enum class DisturbanceKind {
  None,    ///< no disturbance states (n_d = 0)
  Output,  ///< one per measured output: Bd = 0, Cd = the columns of I of the measured outputs
  Input,   ///< one per own input: Bd = B (the own input matrix), Cd = 0
  Custom,  ///< the user's Bd (n_x x n_d) and Cd (n_y x n_d); an empty one means zero
};

/// What a configuration asks for: the kind, and Bd, Cd for DisturbanceKind::Custom.
template <typename Scalar>
struct DisturbanceSpec {
  DisturbanceKind kind = DisturbanceKind::None;  ///< the kind of disturbance model
  Matrix<Scalar> Bd;  ///< Custom: how d enters the states (n_x x n_d); empty: zero
  Matrix<Scalar> Cd;  ///< Custom: how d enters all n_y outputs (n_y x n_d); empty: zero

  /// The spec in NewScalar: the kind copied, Bd and Cd converted entry by entry. Throws
  /// InvalidArgument naming `field` + ".Bd" or ".Cd" when a finite entry overflows NewScalar
  /// or a nonzero one underflows to 0.
  template <typename NewScalar>
  DisturbanceSpec<NewScalar> cast(const std::string& field = "disturbance") const {
    DisturbanceSpec<NewScalar> d;
    d.kind = kind;
    d.Bd = detail::convert_matrix<NewScalar>(Bd, field + ".Bd");
    d.Cd = detail::convert_matrix<NewScalar>(Cd, field + ".Cd");
    return d;
  }
};

/// A resolved, checked disturbance model: x(k+1) = A x + B u + Bd d, y = C x + Cd d, d constant.
template <typename Scalar>
struct DisturbanceModel {
  Matrix<Scalar> Bd;  ///< n_x x n_d
  Matrix<Scalar> Cd;  ///< n_y x n_d (all outputs, measured or not)
  /// n_d, the number of disturbance states.
  Index size() const { return Bd.cols(); }
};

/// Resolves `spec` for the model (A, B, C) of which the output rows `measured` (sorted,
/// unique; empty: all) are measured, and checks that the augmented model is detectable where
/// the plant is (Pannocchia and Rawlings 2003, Lemma 1; Maeder et al. 2009, Lemma 1):
///   n_d <= n_measured   and   rank [[A - I, Bd], [C_m, Cd_m]] = n_x + n_d,
/// with C_m, Cd_m the measured rows. Throws InvalidArgument naming `field`.kind (a built-in
/// kind that fails the condition, e.g. an output disturbance on a plant with an integrator),
/// `field`.Bd or `field`.Cd (a Custom model of the wrong size, non-finite, or failing the
/// condition). Whether (C_m, A) itself is detectable is the estimator's check.
template <typename Scalar>
DisturbanceModel<Scalar> make_disturbance_model(const Matrix<Scalar>& A, const Matrix<Scalar>& B,
                                                const Matrix<Scalar>& C,
                                                const std::vector<Index>& measured,
                                                const DisturbanceSpec<Scalar>& spec,
                                                const std::string& field = "disturbance");

/// The disturbance models of subsystems 0..N-1 of `model` as one model of the stacked plant:
/// Bd block-diagonal in the subsystems' state rows, Cd in their output rows, d stacked in
/// subsystem order (for the centralized target of a plant with local estimators). Throws
/// InvalidArgument naming "disturbances" or "disturbances[i].Bd"/".Cd" for wrong sizes.
template <typename Scalar>
DisturbanceModel<Scalar> stack_disturbance_models(
    const CoupledModel<Scalar>& model, const std::vector<DisturbanceModel<Scalar>>& models);

/// A steady-state target (x_s, u_s) of the target calculation.
template <typename Scalar>
struct SteadyTarget {
  Vector<Scalar> x;  ///< x_s
  Vector<Scalar> u;  ///< u_s
  /// |M [x_s; u_s] - rhs| / max(1, |rhs|) (2-norms): 0 up to rounding when the equations
  /// have an exact solution, the least-squares misfit otherwise.
  Scalar residual = 0;
  /// True when the residual is below sqrt(eps): the set-point is reachable exactly.
  bool exact = true;
};

/// The target calculation of offset-free MPC (Muske and Badgwell 2002; Pannocchia and Rawlings
/// 2003, eq. (12)): given the set-point r of the controlled outputs z = H y and the disturbance
/// estimate d^, the steady state and input solve
///   [[I - A, -B], [H C, 0]] [x_s; u_s] = [Bd d^; r - H Cd d^],
/// in the least-squares sense with the smallest norm when the system is not square or not of
/// full rank. The pseudo-inverse is computed at construction (complete orthogonal
/// decomposition), so compute() is a few matrix-vector products into preallocated storage.
/// For a plant of N subsystems this is the centralized calculation over the stacked model;
/// docs/api.md ("Estimation") says what a distributed one needs.
template <typename Scalar>
class TargetCalculator {
 public:
  TargetCalculator() = default;
  /// The calculation for x(k+1) = A x + B u + Bd d, y = C x + Cd d and z = H y (H: n_r x n_y;
  /// empty: H = I, every output controlled). Throws InvalidArgument naming `field`.A, .B, .C,
  /// .H, .Bd or .Cd for wrong sizes or non-finite entries.
  static TargetCalculator make(const Matrix<Scalar>& A, const Matrix<Scalar>& B,
                               const Matrix<Scalar>& C, const Matrix<Scalar>& H,
                               const DisturbanceModel<Scalar>& disturbance,
                               const std::string& field = "target");
  /// The same on the stacked model of a plant (dense: for small and medium plants).
  static TargetCalculator make(const CoupledModel<Scalar>& model, const Matrix<Scalar>& H,
                               const DisturbanceModel<Scalar>& disturbance,
                               const std::string& field = "target");

  Index states() const { return nx_; }        ///< n_x
  Index inputs() const { return nu_; }        ///< n_u
  Index references() const { return nr_; }    ///< n_r, the controlled outputs
  Index disturbances() const { return nd_; }  ///< n_d
  /// True when the steady-state equations have full row rank: every (r, d^) has an exact
  /// target. It fails, for example, with more controlled outputs than inputs, or with an
  /// integrator that no input can hold still.
  bool always_exact() const { return always_exact_; }

  /// The target for set-point r (n_r) and disturbance estimate d (n_d), allocation-free.
  /// Throws InvalidArgument naming "r" or "d" for a wrong length or a non-finite entry.
  const SteadyTarget<Scalar>& compute(const Eigen::Ref<const Vector<Scalar>>& r,
                                      const Eigen::Ref<const Vector<Scalar>>& d);
  /// The last target computed.
  const SteadyTarget<Scalar>& target() const { return target_; }

 private:
  Index nx_ = 0, nu_ = 0, nr_ = 0, nd_ = 0;
  bool always_exact_ = true;
  Matrix<Scalar> M_;         // [[I - A, -B], [H C, 0]]
  Matrix<Scalar> pinv_;      // its (minimum-norm least-squares) pseudo-inverse
  Matrix<Scalar> Bd_, HCd_;  // rhs = [Bd d; r - H Cd d]
  Vector<Scalar> sol_, rhs_, res_;
  SteadyTarget<Scalar> target_;
};

#ifndef DMPC_HEADER_ONLY
extern template struct DisturbanceModel<double>;
extern template struct DisturbanceModel<float>;
extern template DisturbanceModel<double> make_disturbance_model(
    const Matrix<double>&, const Matrix<double>&, const Matrix<double>&, const std::vector<Index>&,
    const DisturbanceSpec<double>&, const std::string&);
extern template DisturbanceModel<float> make_disturbance_model(
    const Matrix<float>&, const Matrix<float>&, const Matrix<float>&, const std::vector<Index>&,
    const DisturbanceSpec<float>&, const std::string&);
extern template DisturbanceModel<double> stack_disturbance_models(
    const CoupledModel<double>&, const std::vector<DisturbanceModel<double>>&);
extern template DisturbanceModel<float> stack_disturbance_models(
    const CoupledModel<float>&, const std::vector<DisturbanceModel<float>>&);
extern template class TargetCalculator<double>;
extern template class TargetCalculator<float>;
#endif

}  // namespace dmpc

#ifdef DMPC_HEADER_ONLY
#include "disturbance-inl.hpp"
#endif
