// The coupled a-posteriori error matrix of local filters on a state-coupled model, built by
// hand from the model's blocks and the filters' gains (an oracle for estimation_error_radius
// and the loop with estimators).
#pragma once

#include <dmpc/estimation/estimator.hpp>

#include <vector>

namespace dmpc_test {

/// (I - L C) A_full: A_full has [[A_ii, Bd_i], [0, I]] on the diagonal and [A_ij 0 ; 0 0] off
/// it (the neighbour's state columns); one filter per subsystem, in order.
inline dmpc::Matrix<double> coupled_error_matrix(
    const dmpc::CoupledModel<double>& m, const std::vector<dmpc::LocalEstimator<double>>& est) {
  using Mat = dmpc::Matrix<double>;
  using dmpc::Index;
  std::vector<Index> eo{0};
  for (const auto& e : est) eo.push_back(eo.back() + e.states() + e.disturbances());
  Mat Afull = Mat::Zero(eo.back(), eo.back()), ILC = Mat::Zero(eo.back(), eo.back());
  for (Index i = 0; i < m.subsystems(); ++i) {
    const auto& e = est[static_cast<size_t>(i)];
    const Index nx = m.states(i), nd = e.disturbances(), o = eo[static_cast<size_t>(i)];
    Afull.block(o, o, nx, nx) = m.subsystem(i).A;
    Afull.block(o, o + nx, nx, nd) = e.disturbance_model().Bd;
    Afull.block(o + nx, o + nx, nd, nd).setIdentity();
    for (Index j = 0; j < m.subsystems(); ++j)
      if (const Mat* Aij = m.state_block(i, j))
        Afull.block(o, eo[static_cast<size_t>(j)], nx, m.states(j)) = *Aij;
    Mat Ci = Mat::Zero(m.outputs(i), nx + nd);
    Ci.leftCols(nx) = m.subsystem(i).C;
    Ci.rightCols(nd) = e.disturbance_model().Cd;
    ILC.block(o, o, nx + nd, nx + nd) = Mat::Identity(nx + nd, nx + nd) - e.gain().L * Ci;
  }
  return ILC * Afull;
}

}  // namespace dmpc_test
