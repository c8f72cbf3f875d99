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

/// The steady-state Kalman filter of subsystem i (paper eq. 1, with coupling through the
/// states and a measured disturbance),
///   x_i(k+1) = A_ii x_i + sum_j A_ij x_j + B_ii u_i + sum_j B_ij u_j + F_i w_i + Bd d_i,
///   d_i(k+1) = d_i(k),   y_m,i = C_m,i x_i + Cd_m,i d_i,
/// where the neighbours' applied inputs u_j (j in neighbours()), the neighbours' a-posteriori
/// estimates x^_j(k-1|k-1) (j in state_neighbours(), state coupling) and the measured
/// disturbance w_i are known inputs (a local controller has the inputs from the messages it
/// already receives: u_j(k-1) = u_j(k-2) plus the first move of peer j's plan; the neighbour
/// estimates are what the neighbours' filters send). With input coupling only the estimation
/// errors of the subsystems are decoupled; with state coupling they are coupled through A_ij
/// (estimation_error_radius covers the coupled error). The gain comes from design_kalman on the
/// estimator's own model [[A_ii, Bd], [0, I]] (the neighbour states are inputs to it); the
/// online update is a few matrix-vector products into preallocated storage (no heap
/// allocation), and nothing it holds grows with N: only the own and the neighbours' sizes.
///
/// Each sample k:  update(y(k), u_i(k-1), u_neighbours(k-1) [, x^_neighbours(k-1|k-1), w_i(k-1)])
/// predicts x^(k|k-1) with the inputs applied at k-1 and corrects it with y(k); estimate() is
/// then x^_i(k|k), the state a controller uses at k. The first update after construction or
/// reset() corrects the given prior x^(k|k-1) without a prediction (the inputs are checked, not
/// used).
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
  /// every input, the state couplings inside its A and the measured disturbances stacked in
  /// its F (blkdiag F_i: w is the stacked plant w); `measured_outputs` index the stacked
  /// outputs, an Input disturbance has one state per plant input. Dense in the plant's size
  /// (small and medium plants).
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
  /// The j whose inputs act on subsystem i (a block B_ij; graph().in(i) without state
  /// coupling), sorted: the order of the stacked neighbour inputs in update().
  const std::vector<Index>& neighbours() const { return neighbours_; }
  /// The length of the stacked neighbour inputs (sum of n_u,j over neighbours()).
  Index neighbour_inputs() const { return nbr_u_.size(); }
  /// The j whose states act on subsystem i (a nonzero A_ij), sorted: the order of the stacked
  /// neighbour estimates in update(). Empty without state coupling (and for centralized()).
  const std::vector<Index>& state_neighbours() const { return state_neighbours_; }
  /// The length of the stacked neighbour estimates (sum of n_x,j over state_neighbours()).
  Index neighbour_states() const { return nbr_x_.size(); }
  /// n_w,i, the measured disturbances (the length of w in update(); 0 without F).
  Index disturbance_inputs() const { return w_.size(); }

  /// The filter's gain and Riccati solution on the estimator's state [x_i ; d_i].
  const KalmanGain<Scalar>& gain() const { return gain_; }
  /// The estimator's transition matrix [[A_ii, Bd], [0, I]].
  const Matrix<Scalar>& A() const { return A_; }
  /// The own input matrix B_ii (n_x rows: the inputs do not act on d).
  const Matrix<Scalar>& B() const { return B_; }
  /// The neighbours' input blocks side by side, [B_ij1, B_ij2, ...] in neighbours() order.
  const Matrix<Scalar>& neighbour_B() const { return Bn_; }
  /// The neighbours' state blocks side by side, [A_ij1, A_ij2, ...] in state_neighbours()
  /// order (n_x rows).
  const Matrix<Scalar>& neighbour_A() const { return An_; }
  /// The measured disturbance matrix F_i (n_x x n_w; 0 columns without).
  const Matrix<Scalar>& F() const { return F_; }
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
  /// throws InvalidArgument naming "y", "u" or "neighbour_inputs" and changes nothing; so does
  /// an estimator that needs more (InvalidArgument naming "neighbour_states" or "w": use the
  /// full update below).
  const Vector<Scalar>& update(const Eigen::Ref<const Vector<Scalar>>& y,
                               const Eigen::Ref<const Vector<Scalar>>& u,
                               const Eigen::Ref<const Vector<Scalar>>& neighbour_inputs);
  /// The same for an estimator without neighbours (the centralized one, or an uncoupled
  /// subsystem); throws InvalidArgument naming "neighbour_inputs" when it has some.
  const Vector<Scalar>& update(const Eigen::Ref<const Vector<Scalar>>& y,
                               const Eigen::Ref<const Vector<Scalar>>& u);
  /// The full update: also the neighbours' a-posteriori estimates x^_j(k-1|k-1) of the
  /// previous sample, stacked in state_neighbours() order (neighbour_states() entries; empty
  /// without state coupling), and the measured disturbance w_i(k-1) (disturbance_inputs()
  /// entries; empty without F):
  ///   x^(k|k-1) = A_ii x^(k-1|k-1) + sum_j A_ij x^_j(k-1|k-1) + B_ii u_i + sum_j B_ij u_j + F w_i.
  /// Allocation-free; throws InvalidArgument naming "y", "u", "neighbour_inputs",
  /// "neighbour_states" or "w" (wrong length, non-finite entry) and changes nothing.
  const Vector<Scalar>& update(const Eigen::Ref<const Vector<Scalar>>& y,
                               const Eigen::Ref<const Vector<Scalar>>& u,
                               const Eigen::Ref<const Vector<Scalar>>& neighbour_inputs,
                               const Eigen::Ref<const Vector<Scalar>>& neighbour_states,
                               const Eigen::Ref<const Vector<Scalar>>& w);
  /// The same, reading the own and the neighbours' inputs from the stacked plant input u(k-1)
  /// (length: the model's total inputs; a convenience for simulations in one process). Throws
  /// InvalidArgument naming "w_plant" or "xhat_prev" when the estimator needs them (the
  /// overloads below).
  const Vector<Scalar>& update_from_plant(const Eigen::Ref<const Vector<Scalar>>& y,
                                          const Eigen::Ref<const Vector<Scalar>>& u_plant);
  /// The same with the stacked measured disturbance w(k-1) of the plant (length: the model's
  /// total_disturbances(); only this subsystem's block is read).
  const Vector<Scalar>& update_from_plant(const Eigen::Ref<const Vector<Scalar>>& y,
                                          const Eigen::Ref<const Vector<Scalar>>& u_plant,
                                          const Eigen::Ref<const Vector<Scalar>>& w_plant);
  /// The same with the stacked previous a-posteriori estimates of all subsystems, x^(k-1|k-1)
  /// in plant state order (length: the model's total_states(); the state_neighbours()' blocks
  /// are read). In one process: every estimator's state() of the previous sample, stacked
  /// before any of them updates.
  const Vector<Scalar>& update_from_plant(const Eigen::Ref<const Vector<Scalar>>& y,
                                          const Eigen::Ref<const Vector<Scalar>>& u_plant,
                                          const Eigen::Ref<const Vector<Scalar>>& w_plant,
                                          const Eigen::Ref<const Vector<Scalar>>& xhat_prev);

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
  void check_plain() const;  // the short updates: no neighbour states, no w needed
  void check_known(const Eigen::Ref<const Vector<Scalar>>& v, Index n, const char* field) const;
  const Vector<Scalar>& predict_correct(const Eigen::Ref<const Vector<Scalar>>& y,
                                        const Eigen::Ref<const Vector<Scalar>>& u);
  const Vector<Scalar>& from_plant(const Eigen::Ref<const Vector<Scalar>>& y,
                                   const Eigen::Ref<const Vector<Scalar>>& u_plant,
                                   const Eigen::Ref<const Vector<Scalar>>* w_plant,
                                   const Eigen::Ref<const Vector<Scalar>>* xhat_prev);

  Index id_ = 0, nx_ = 0, nd_ = 0, nu_ = 0, nm_ = 0;
  Index total_inputs_ = 0, own_offset_ = 0;  // where u_i sits in the stacked plant input
  Index total_states_ = 0, total_w_ = 0, w_offset_ = 0;  // the stacked plant x and w
  std::vector<Index> measured_, neighbours_, state_neighbours_;
  std::vector<std::pair<Index, Index>> nbr_slices_;    // (offset in the plant input, n_u,j)
  std::vector<std::pair<Index, Index>> state_slices_;  // (offset in the plant state, n_x,j)
  KalmanGain<Scalar> gain_;
  DisturbanceModel<Scalar> dist_;
  Matrix<Scalar> A_, B_, Bn_, An_, F_, C_, L_;
  Vector<Scalar> prior_, posterior_, innovation_, nbr_u_, nbr_x_, w_;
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
