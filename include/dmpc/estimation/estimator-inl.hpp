// Estimation layer: the local steady-state Kalman filter (definitions of estimator.hpp).
#pragma once

#include <dmpc/estimation/estimator.hpp>

#include <complex>
#include <string>
#include <utility>
#include <vector>

#include "disturbance-inl.hpp"  // detail::require_output_rows, select_rows
#include "kalman-inl.hpp"       // detail::estimation_field, find_undetectable_mode

namespace dmpc {

template <typename Scalar>
LocalEstimator<Scalar> LocalEstimator<Scalar>::make(const CoupledModel<Scalar>& model, Index id,
                                                    const EstimatorSettings<Scalar>& settings,
                                                    const std::string& field) {
  if (id < 0 || id >= model.subsystems())
    throw InvalidArgument("id", "is " + std::to_string(id) + ", not a subsystem in [0, " +
                                    std::to_string(model.subsystems()) + ")");
  detail::require_discrete(model);
  auto name = [&field](const std::string& part) { return detail::estimation_field(field, part); };
  const Subsystem<Scalar>& s = model.subsystem(id);
  const Matrix<Scalar>& Bii = model.own_input(id);
  const Index nx = model.states(id), ny = model.outputs(id);
  detail::require_output_rows(settings.measured_outputs, ny, name("measured_outputs"));
  const Matrix<Scalar> Cm = detail::select_rows(s.C, settings.measured_outputs);
  // The plant part must be detectable from the chosen outputs (the disturbance part is the
  // rank condition of make_disturbance_model).
  std::complex<Scalar> mode;
  if (detail::find_undetectable_mode(s.A, Cm, mode))
    throw InvalidArgument(name("measured_outputs"),
                          "leave (C, A) of subsystem " + std::to_string(id) +
                              " undetectable: " + detail::describe_mode(mode) +
                              " is not observable from them and does not decay");

  LocalEstimator e;
  e.id_ = id;
  e.nx_ = nx;
  e.nu_ = Bii.cols();
  e.nm_ = Cm.rows();
  e.total_inputs_ = model.total_inputs();
  e.own_offset_ = model.input_offset(id);
  e.total_states_ = model.total_states();
  e.total_w_ = model.total_disturbances();
  e.w_offset_ = model.disturbance_offset(id);
  if (settings.measured_outputs.empty()) {
    e.measured_.resize(static_cast<size_t>(ny));
    for (Index k = 0; k < ny; ++k) e.measured_[static_cast<size_t>(k)] = k;
  } else {
    e.measured_ = settings.measured_outputs;
  }
  e.dist_ = make_disturbance_model(s.A, Bii, s.C, settings.measured_outputs, settings.disturbance,
                                   name("disturbance"));
  const Index nd = e.dist_.size(), nz = nx + nd;
  e.nd_ = nd;

  // The estimator's model of [x ; d]: d(k+1) = d(k) (Pannocchia and Rawlings 2003, eq. (4)).
  e.A_ = Matrix<Scalar>::Identity(nz, nz);
  e.A_.topLeftCorner(nx, nx) = s.A;
  e.A_.topRightCorner(nx, nd) = e.dist_.Bd;
  e.C_ = Matrix<Scalar>(e.nm_, nz);
  e.C_.leftCols(nx) = Cm;
  e.C_.rightCols(nd) = detail::select_rows(e.dist_.Cd, settings.measured_outputs);
  e.B_ = Bii;

  // Neighbours' inputs are known inputs: the blocks B_ij, j in graph().in(i).
  // (With state coupling graph().in(i) also holds the state-only neighbours: only the j with
  // a block B_ij are input neighbours. Without it the two lists are the same.)
  for (const auto& c : s.couplings)
    if (c.from != id) e.neighbours_.push_back(c.from);
  Index nn = 0;
  for (Index j : e.neighbours_) nn += model.inputs(j);
  e.Bn_ = Matrix<Scalar>::Zero(nx, nn);
  Index col = 0;
  for (Index j : e.neighbours_) {
    const Matrix<Scalar>* b = model.input_block(id, j);
    if (b) e.Bn_.middleCols(col, b->cols()) = *b;
    e.nbr_slices_.emplace_back(model.input_offset(j), model.inputs(j));
    col += model.inputs(j);
  }

  // Neighbours' states are known inputs too (state coupling): the blocks A_ij, sorted by j
  // (make_model sorts state_couplings by `from` and drops zero blocks).
  Index nxn = 0;
  for (const auto& sc : s.state_couplings) {
    e.state_neighbours_.push_back(sc.from);
    e.state_slices_.emplace_back(model.state_offset(sc.from), model.states(sc.from));
    nxn += model.states(sc.from);
  }
  e.An_ = Matrix<Scalar>::Zero(nx, nxn);
  col = 0;
  for (const auto& sc : s.state_couplings) {
    e.An_.middleCols(col, sc.A.cols()) = sc.A;
    col += sc.A.cols();
  }
  // The measured disturbance w_i(k-1) enters the prediction through F_i.
  e.F_ = s.F.cols() > 0 ? s.F : Matrix<Scalar>::Zero(nx, 0);

  e.gain_ = design_kalman(e.A_, e.C_, settings.W, settings.V, field);
  e.L_ = e.gain_.L;
  e.prior_ = Vector<Scalar>::Zero(nz);
  e.posterior_ = Vector<Scalar>::Zero(nz);
  e.innovation_ = Vector<Scalar>::Zero(e.nm_);
  e.nbr_u_ = Vector<Scalar>::Zero(nn);
  e.nbr_x_ = Vector<Scalar>::Zero(nxn);
  e.w_ = Vector<Scalar>::Zero(e.F_.cols());
  e.predict_next_ = false;
  return e;
}

template <typename Scalar>
LocalEstimator<Scalar> LocalEstimator<Scalar>::centralized(
    const CoupledModel<Scalar>& model, const EstimatorSettings<Scalar>& settings,
    const std::string& field) {
  if (model.subsystems() < 1) throw InvalidArgument("model", "has no subsystems");
  detail::require_discrete(model);
  // The stacked plant as one subsystem: its A holds the state couplings, its F = blkdiag F_i
  // takes the stacked w.
  return make(merge_subsystems(model), 0, settings, field);
}

template <typename Scalar>
void LocalEstimator<Scalar>::reset(const Vector<Scalar>& x, const Vector<Scalar>& d) {
  detail::require_length(x.size(), nx_, "x");
  if (!x.allFinite()) throw InvalidArgument("x", "has a non-finite entry");
  if (d.size() > 0) {
    detail::require_length(d.size(), nd_, "d");
    if (!d.allFinite()) throw InvalidArgument("d", "has a non-finite entry");
  }
  prior_.head(nx_) = x;
  if (d.size() > 0)
    prior_.tail(nd_) = d;
  else
    prior_.tail(nd_).setZero();
  posterior_ = prior_;
  predict_next_ = false;
}

template <typename Scalar>
void LocalEstimator<Scalar>::check_online(const Eigen::Ref<const Vector<Scalar>>& y,
                                          const Eigen::Ref<const Vector<Scalar>>& u) const {
  detail::require_length(y.size(), nm_, "y");
  detail::require_length(u.size(), nu_, "u");
  if (!y.allFinite()) throw InvalidArgument("y", "has a non-finite entry");
  if (!u.allFinite()) throw InvalidArgument("u", "has a non-finite entry");
}

template <typename Scalar>
void LocalEstimator<Scalar>::check_plain() const {
  if (nbr_x_.size() > 0)
    throw InvalidArgument("neighbour_states",
                          "are needed: the states of " + std::to_string(state_neighbours_.size()) +
                              " neighbours act on subsystem " + std::to_string(id_) +
                              " (use the update with neighbour_states and w)");
  if (w_.size() > 0)
    throw InvalidArgument("w", "is needed: subsystem " + std::to_string(id_) + " has " +
                                   std::to_string(w_.size()) +
                                   " measured disturbances (use the update with w)");
}

template <typename Scalar>
void LocalEstimator<Scalar>::check_known(const Eigen::Ref<const Vector<Scalar>>& v, Index n,
                                         const char* field) const {
  detail::require_length(v.size(), n, field);
  if (!v.allFinite()) throw InvalidArgument(field, "has a non-finite entry");
}

template <typename Scalar>
const Vector<Scalar>& LocalEstimator<Scalar>::update(
    const Eigen::Ref<const Vector<Scalar>>& y, const Eigen::Ref<const Vector<Scalar>>& u,
    const Eigen::Ref<const Vector<Scalar>>& neighbour_inputs) {
  check_plain();
  check_online(y, u);
  check_known(neighbour_inputs, nbr_u_.size(), "neighbour_inputs");
  nbr_u_ = neighbour_inputs;
  return predict_correct(y, u);
}

template <typename Scalar>
const Vector<Scalar>& LocalEstimator<Scalar>::update(const Eigen::Ref<const Vector<Scalar>>& y,
                                                     const Eigen::Ref<const Vector<Scalar>>& u) {
  if (nbr_u_.size() > 0)
    throw InvalidArgument("neighbour_inputs", "are needed: subsystem " + std::to_string(id_) +
                                                  " has " + std::to_string(neighbours_.size()) +
                                                  " neighbours");
  check_plain();
  check_online(y, u);
  return predict_correct(y, u);
}

template <typename Scalar>
const Vector<Scalar>& LocalEstimator<Scalar>::update(
    const Eigen::Ref<const Vector<Scalar>>& y, const Eigen::Ref<const Vector<Scalar>>& u,
    const Eigen::Ref<const Vector<Scalar>>& neighbour_inputs,
    const Eigen::Ref<const Vector<Scalar>>& neighbour_states,
    const Eigen::Ref<const Vector<Scalar>>& w) {
  check_online(y, u);
  check_known(neighbour_inputs, nbr_u_.size(), "neighbour_inputs");
  check_known(neighbour_states, nbr_x_.size(), "neighbour_states");
  check_known(w, w_.size(), "w");
  nbr_u_ = neighbour_inputs;
  nbr_x_ = neighbour_states;
  w_ = w;
  return predict_correct(y, u);
}

template <typename Scalar>
const Vector<Scalar>& LocalEstimator<Scalar>::update_from_plant(
    const Eigen::Ref<const Vector<Scalar>>& y, const Eigen::Ref<const Vector<Scalar>>& u_plant) {
  if (w_.size() > 0)
    throw InvalidArgument("w_plant", "is needed: subsystem " + std::to_string(id_) + " has " +
                                         std::to_string(w_.size()) + " measured disturbances");
  return from_plant(y, u_plant, nullptr, nullptr);
}

template <typename Scalar>
const Vector<Scalar>& LocalEstimator<Scalar>::update_from_plant(
    const Eigen::Ref<const Vector<Scalar>>& y, const Eigen::Ref<const Vector<Scalar>>& u_plant,
    const Eigen::Ref<const Vector<Scalar>>& w_plant) {
  return from_plant(y, u_plant, &w_plant, nullptr);
}

template <typename Scalar>
const Vector<Scalar>& LocalEstimator<Scalar>::update_from_plant(
    const Eigen::Ref<const Vector<Scalar>>& y, const Eigen::Ref<const Vector<Scalar>>& u_plant,
    const Eigen::Ref<const Vector<Scalar>>& w_plant,
    const Eigen::Ref<const Vector<Scalar>>& xhat_prev) {
  return from_plant(y, u_plant, &w_plant, &xhat_prev);
}

template <typename Scalar>
const Vector<Scalar>& LocalEstimator<Scalar>::from_plant(
    const Eigen::Ref<const Vector<Scalar>>& y, const Eigen::Ref<const Vector<Scalar>>& u_plant,
    const Eigen::Ref<const Vector<Scalar>>* w_plant,
    const Eigen::Ref<const Vector<Scalar>>* xhat_prev) {
  if (!xhat_prev && nbr_x_.size() > 0)
    throw InvalidArgument("xhat_prev", "is needed: the states of " +
                                           std::to_string(state_neighbours_.size()) +
                                           " neighbours act on subsystem " + std::to_string(id_));
  check_known(u_plant, total_inputs_, "u_plant");
  if (w_plant) check_known(*w_plant, total_w_, "w_plant");
  if (xhat_prev) check_known(*xhat_prev, total_states_, "xhat_prev");
  check_online(y, u_plant.segment(own_offset_, nu_));
  // The neighbours' parts of a stacked plant vector, side by side.
  auto gather = [](const Eigen::Ref<const Vector<Scalar>>& plant,
                   const std::vector<std::pair<Index, Index>>& slices, Vector<Scalar>& out) {
    Index at = 0;
    for (const auto& slice : slices) {
      out.segment(at, slice.second) = plant.segment(slice.first, slice.second);
      at += slice.second;
    }
  };
  gather(u_plant, nbr_slices_, nbr_u_);
  if (xhat_prev) gather(*xhat_prev, state_slices_, nbr_x_);
  if (w_plant && w_.size() > 0) w_ = w_plant->segment(w_offset_, w_.size());
  return predict_correct(y, u_plant.segment(own_offset_, nu_));
}

template <typename Scalar>
const Vector<Scalar>& LocalEstimator<Scalar>::predict_correct(
    const Eigen::Ref<const Vector<Scalar>>& y, const Eigen::Ref<const Vector<Scalar>>& u) {
  if (predict_next_) {
    // x^(k|k-1) = A x^(k-1|k-1) + sum_j A_ij x^_j(k-1|k-1) + B_ii u_i(k-1)
    //             + sum_j B_ij u_j(k-1) + F w_i(k-1); d^ is carried over.
    prior_.noalias() = A_ * posterior_;
    prior_.head(nx_).noalias() += B_ * u;
    if (nbr_u_.size() > 0) prior_.head(nx_).noalias() += Bn_ * nbr_u_;
    if (nbr_x_.size() > 0) prior_.head(nx_).noalias() += An_ * nbr_x_;
    if (w_.size() > 0) prior_.head(nx_).noalias() += F_ * w_;
  }
  // x^(k|k) = x^(k|k-1) + L (y(k) - C x^(k|k-1)).
  innovation_ = y;
  innovation_.noalias() -= C_ * prior_;
  posterior_ = prior_;
  posterior_.noalias() += L_ * innovation_;
  predict_next_ = true;
  return posterior_;
}

}  // namespace dmpc
