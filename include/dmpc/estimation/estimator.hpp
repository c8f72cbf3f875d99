// Estimation layer: the local steady-state Kalman filter of one subsystem (or of the whole
// plant, for CMPC), with an optional offset-free disturbance model.
#pragma once

#include <dmpc/estimation/disturbance.hpp>
#include <dmpc/estimation/kalman.hpp>
#include <dmpc/model/subsystem.hpp>

#include <string>
#include <utility>
#include <vector>

namespace dmpc {

/// How a local estimator is configured.
template <typename Scalar>
struct EstimatorSettings {
  /// The rows of C_i that are measured, sorted and unique; empty: every output.
  std::vector<Index> measured_outputs;
  /// Process noise covariance of the estimator's state [x_i ; d_i] ((n_x + n_d) square,
  /// symmetric positive semidefinite). The disturbance block must be positive definite for a
  /// stable filter: it is what lets the estimate of d move.
  Matrix<Scalar> W;
  /// Measurement noise covariance of the measured outputs (n_m square, symmetric positive
  /// definite).
  Matrix<Scalar> V;
  /// The offset-free disturbance model (default: none).
  DisturbanceSpec<Scalar> disturbance;

  /// The settings in NewScalar, e.g. `settings.cast<float>()`: measured_outputs and the
  /// disturbance kind copied, W, V, Bd and Cd converted entry by entry (not validated again:
  /// LocalEstimator::make does). Throws InvalidArgument naming `field` + ".W", ".V",
  /// ".disturbance.Bd" or ".disturbance.Cd" (as LocalEstimator::make names them) when a finite
  /// entry overflows NewScalar or a nonzero one underflows to 0.
  template <typename NewScalar>
  EstimatorSettings<NewScalar> cast(const std::string& field = "estimator") const {
    auto name = [&field](const char* part) { return field.empty() ? part : field + "." + part; };
    EstimatorSettings<NewScalar> s;
    s.measured_outputs = measured_outputs;
    s.W = detail::convert_matrix<NewScalar>(W, name("W"));
    s.V = detail::convert_matrix<NewScalar>(V, name("V"));
    s.disturbance = disturbance.template cast<NewScalar>(name("disturbance"));
    return s;
  }
};

/// The steady-state Kalman filter of subsystem i of an input-coupled model (paper eq. 1),
///   x_i(k+1) = A_ii x_i + B_ii u_i + sum_j B_ij u_j + Bd d_i,   d_i(k+1) = d_i(k),
///   y_m,i    = C_m,i x_i + Cd_m,i d_i,
/// where the neighbours' applied inputs u_j (j in graph().in(i)) are known inputs (a local
/// controller has them from the messages it already receives: u_j(k-1) = u_j(k-2) plus the
/// first move of peer j's plan), so the filter of each subsystem is exact on its own: with
/// input coupling only, the estimation errors of the subsystems are decoupled. The gain comes from
/// design_kalman on the estimator's model; the online update is a few matrix-vector products into
/// preallocated storage (no heap allocation), and nothing it holds grows with N: only the own and
/// the neighbours' sizes.
///
/// Each sample k:  update(y(k), u_i(k-1), u_neighbours(k-1))  predicts x^(k|k-1) with the
/// inputs applied at k-1 and corrects it with y(k); estimate() is then x^_i(k|k), the state a
/// controller uses at k. The first update after construction or reset() corrects the given
/// prior x^(k|k-1) without a prediction (the inputs are checked, not used).
template <typename Scalar>
class LocalEstimator {
 public:
  LocalEstimator() = default;
  /// The estimator of subsystem `id` of `model`. Throws InvalidArgument naming `id`,
  /// `field`.measured_outputs[k], `field`.W, `field`.V, `field`.disturbance.kind/.Bd/.Cd, or
  /// `field`.measured_outputs when (C_m,i, A_ii) is not detectable; NumericalError when the
  /// filter Riccati equation has no stabilising solution (see design_kalman).
  static LocalEstimator make(const CoupledModel<Scalar>& model, Index id,
                             const EstimatorSettings<Scalar>& settings,
                             const std::string& field = "estimator");
  /// The centralized estimator (for CMPC): the whole stacked plant as one subsystem that owns
  /// every input; `measured_outputs` index the stacked outputs, an Input disturbance has one
  /// state per plant input. Dense in the plant's size (small and medium plants).
  static LocalEstimator centralized(const CoupledModel<Scalar>& model,
                                    const EstimatorSettings<Scalar>& settings,
                                    const std::string& field = "estimator");

  /// i, the subsystem estimated (0 for the centralized estimator).
  Index id() const { return id_; }
  Index states() const { return nx_; }        ///< n_x,i
  Index disturbances() const { return nd_; }  ///< n_d,i
  Index inputs() const { return nu_; }        ///< n_u,i, the own inputs
  /// n_m,i, the measured outputs (the length of y in update()).
  Index measurements() const { return nm_; }
  /// The measured rows of C_i, sorted (all of them when none was given).
  const std::vector<Index>& measured_outputs() const { return measured_; }
  /// The j whose inputs act on subsystem i (graph().in(i)), sorted: the order of the stacked
  /// neighbour inputs in update().
  const std::vector<Index>& neighbours() const { return neighbours_; }
  /// The length of the stacked neighbour inputs (sum of n_u,j over neighbours()).
  Index neighbour_inputs() const { return nbr_u_.size(); }

  /// The filter's gain and Riccati solution on the estimator's state [x_i ; d_i].
  const KalmanGain<Scalar>& gain() const { return gain_; }
  /// The estimator's transition matrix [[A_ii, Bd], [0, I]].
  const Matrix<Scalar>& A() const { return A_; }
  /// The own input matrix B_ii (n_x rows: the inputs do not act on d).
  const Matrix<Scalar>& B() const { return B_; }
  /// The neighbours' input blocks side by side, [B_ij1, B_ij2, ...] in neighbours() order.
  const Matrix<Scalar>& neighbour_B() const { return Bn_; }
  /// The measurement matrix [C_m,i, Cd_m,i].
  const Matrix<Scalar>& C() const { return C_; }
  /// The disturbance model (Bd, Cd over all outputs of the subsystem).
  const DisturbanceModel<Scalar>& disturbance_model() const { return dist_; }

  /// Sets the prior x^(k|k-1) = x (n_x) and d^(k|k-1) = d (n_d; empty: zero); the next update
  /// corrects it without predicting. Throws InvalidArgument naming "x" or "d".
  void reset(const Vector<Scalar>& x, const Vector<Scalar>& d = Vector<Scalar>());

  /// One sample: predicts with the inputs of k-1 (own u, n_u; the neighbours' stacked in
  /// neighbours() order), corrects with the measured outputs y(k) (n_m), and returns the
  /// estimate [x^(k|k) ; d^(k|k)]. Allocation-free. A wrong length or a non-finite entry
  /// throws InvalidArgument naming "y", "u" or "neighbour_inputs" and changes nothing.
  const Vector<Scalar>& update(const Eigen::Ref<const Vector<Scalar>>& y,
                               const Eigen::Ref<const Vector<Scalar>>& u,
                               const Eigen::Ref<const Vector<Scalar>>& neighbour_inputs);
  /// The same for an estimator without neighbours (the centralized one, or an uncoupled
  /// subsystem); throws InvalidArgument naming "neighbour_inputs" when it has some.
  const Vector<Scalar>& update(const Eigen::Ref<const Vector<Scalar>>& y,
                               const Eigen::Ref<const Vector<Scalar>>& u);
  /// The same, reading the own and the neighbours' inputs from the stacked plant input u(k-1)
  /// (length: the model's total inputs; a convenience for simulations in one process).
  const Vector<Scalar>& update_from_plant(const Eigen::Ref<const Vector<Scalar>>& y,
                                          const Eigen::Ref<const Vector<Scalar>>& u_plant);

  /// The estimate [x^(k|k) ; d^(k|k)] of the last update (the prior before the first one).
  const Vector<Scalar>& estimate() const { return posterior_; }
  /// x^_i(k|k), the state part of estimate() (a view).
  Eigen::Map<const Vector<Scalar>> state() const {
    return Eigen::Map<const Vector<Scalar>>(posterior_.data(), nx_);
  }
  /// d^_i(k|k), the disturbance part of estimate() (a view).
  Eigen::Map<const Vector<Scalar>> disturbance() const {
    return Eigen::Map<const Vector<Scalar>>(posterior_.data() + nx_, nd_);
  }
  /// The prior x^(k|k-1) (with d) the last update corrected.
  const Vector<Scalar>& prior() const { return prior_; }

 private:
  void check_online(const Eigen::Ref<const Vector<Scalar>>& y,
                    const Eigen::Ref<const Vector<Scalar>>& u) const;
  const Vector<Scalar>& predict_correct(const Eigen::Ref<const Vector<Scalar>>& y,
                                        const Eigen::Ref<const Vector<Scalar>>& u);

  Index id_ = 0, nx_ = 0, nd_ = 0, nu_ = 0, nm_ = 0;
  Index total_inputs_ = 0, own_offset_ = 0;  // where u_i sits in the stacked plant input
  std::vector<Index> measured_, neighbours_;
  std::vector<std::pair<Index, Index>> nbr_slices_;  // (offset in the plant input, n_u,j)
  KalmanGain<Scalar> gain_;
  DisturbanceModel<Scalar> dist_;
  Matrix<Scalar> A_, B_, Bn_, C_, L_;
  Vector<Scalar> prior_, posterior_, innovation_, nbr_u_;
  bool predict_next_ = false;  // false right after construction or reset(): correct only
};

#ifndef DMPC_HEADER_ONLY
extern template class LocalEstimator<double>;
extern template class LocalEstimator<float>;
#endif

}  // namespace dmpc

#ifdef DMPC_HEADER_ONLY
#include "estimator-inl.hpp"
#endif
