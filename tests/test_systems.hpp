// Test systems shared by the test programs (header-only, tiny).
#pragma once

#include <dmpc/control/tuning.hpp>
#include <dmpc/model/discretize.hpp>
#include <dmpc/model/subsystem.hpp>

#include <Eigen/Eigenvalues>

#include <random>
#include <vector>

namespace dmpc_test {

using dmpc::Index;
using Mat = dmpc::Matrix<double>;
using Vec = dmpc::Vector<double>;

inline Mat random_matrix(std::mt19937& gen, Index r, Index c, double sd = 0.3) {
  std::normal_distribution<double> n(0.0, sd);
  Mat m(r, c);
  for (Index i = 0; i < r; ++i)
    for (Index j = 0; j < c; ++j) m(i, j) = n(gen);
  return m;
}

inline Vec random_vector(std::mt19937& gen, Index n, double sd = 1.0) {
  return random_matrix(gen, n, 1, sd);
}

/// Three subsystems of unequal sizes (3, 2, 4 states; 1, 2, 1 inputs; 1, 2, 1 outputs), sparse
/// coupling (u_2 does not act on 0, u_0 not on 2), stable A_m with spectral radius `rho`.
inline dmpc::CoupledModel<double> three_subsystems(unsigned seed = 11, double rho = 0.9,
                                                   double coupling = 0.3) {
  std::mt19937 gen(seed);
  const Index nx[3] = {3, 2, 4}, nu[3] = {1, 2, 1}, ny[3] = {1, 2, 1};
  std::vector<dmpc::Subsystem<double>> subs;
  for (Index i = 0; i < 3; ++i) {
    dmpc::Subsystem<double> s;
    Mat A = random_matrix(gen, nx[i], nx[i], 1.0);
    const double r = A.eigenvalues().cwiseAbs().maxCoeff();
    s.A = A * (rho / r);
    s.C = random_matrix(gen, ny[i], nx[i], 1.0);
    for (Index j = 0; j < 3; ++j) {
      if ((i == 0 && j == 2) || (i == 2 && j == 0))
        s.B.emplace_back();
      else
        s.B.push_back(random_matrix(gen, nx[i], nu[j], j == i ? 1.0 : coupling));
    }
    subs.push_back(s);
  }
  return dmpc::make_model(std::move(subs), 1.0);
}

/// Two first-order-plus-lag subsystems (2 states, 1 input, 1 output each) with input coupling
/// `c`: a small four-tank-like plant.
inline dmpc::CoupledModel<double> two_tanks(double c = 0.4) {
  std::vector<dmpc::Subsystem<double>> subs(2);
  for (int i = 0; i < 2; ++i) {
    subs[i].A = Mat(2, 2);
    subs[i].A << 0.92, 0.06 + 0.02 * i, 0.0, 0.95 - 0.02 * i;
    Mat own(2, 1), other(2, 1);
    own << 0.5, 0.0;
    other << 0.0, c;
    subs[i].B = i == 0 ? std::vector<Mat>{own, other} : std::vector<Mat>{other, own};
    subs[i].C = Mat(1, 2);
    subs[i].C << 1.0, 0.0;
  }
  return dmpc::make_model(std::move(subs), 1.0);
}

/// Two one-state subsystems, input-coupled both ways with gain `c`; their loop under message
/// loss has a max_loss inside (0, 1) for DMPC (tests/test_loss.cpp).
inline dmpc::CoupledModel<double> two_scalar(double c) {
  std::vector<dmpc::Subsystem<double>> subs(2);
  for (int i = 0; i < 2; ++i) {
    subs[i].A = Mat::Constant(1, 1, i == 0 ? 0.9 : 0.8);
    const Mat own = Mat::Constant(1, 1, 0.5), other = Mat::Constant(1, 1, c);
    subs[i].B = i == 0 ? std::vector<Mat>{own, other} : std::vector<Mat>{other, own};
    subs[i].C = Mat::Identity(1, 1);
  }
  return dmpc::make_model(std::move(subs), 1.0);
}

/// A chain of N rooms coupled through their states (issue 11): zone and wall temperature, heat
/// through the shared walls (the wall of room i exchanges heat with the zones of rooms i-1 and
/// i+1), heating power on the zone, the zone temperature measured. Continuous time, hours.
struct RoomChain {
  double zone_wall = 0.8, wall_loss = 0.3, through_wall = 0.25, gain = 1.5;
};

/// With `outdoor`, the wall loses its heat to a measured outdoor temperature (F = [0 ;
/// wall_loss]) rather than to a fixed 0.
inline dmpc::CoupledModel<double> room_chain_continuous(Index N, const RoomChain& p = {},
                                                        bool outdoor = false) {
  std::vector<dmpc::Subsystem<double>> subs;
  for (Index i = 0; i < N; ++i) {
    dmpc::Subsystem<double> s;
    const double walls = (i > 0 ? 1 : 0) + (i + 1 < N ? 1 : 0);
    s.A.resize(2, 2);
    s.A << -p.zone_wall, p.zone_wall, p.zone_wall,
        -p.zone_wall - p.wall_loss - walls * p.through_wall;
    s.C = Mat::Zero(1, 2);
    s.C(0, 0) = 1;
    s.couplings.push_back({i, (Mat(2, 1) << p.gain, 0).finished()});
    if (outdoor) s.F = (Mat(2, 1) << 0, p.wall_loss).finished();
    for (Index j : {i - 1, i + 1})
      if (j >= 0 && j < N)
        s.state_couplings.push_back({j, (Mat(2, 2) << 0, 0, p.through_wall, 0).finished()});
    subs.push_back(std::move(s));
  }
  return dmpc::make_model(std::move(subs));
}

/// room_chain_continuous, ZOH-discretised at Ts hours (the neighbour pattern).
inline dmpc::CoupledModel<double> room_chain(Index N, double Ts = 0.25, bool outdoor = false) {
  return dmpc::discretize_zoh(room_chain_continuous(N, RoomChain{}, outdoor), Ts);
}

/// The tests' tuning of a room chain: Np = 12, Nu = 3, move weight 0.1, beta 0.6, `message`
/// after the plan.
inline dmpc::Tuning<double> room_chain_tuning(const dmpc::CoupledModel<double>& m,
                                              dmpc::StateMessage message) {
  dmpc::UniformTuning<double> spec;
  spec.horizon = dmpc::Horizon::make(12, 3);
  spec.move_weight = 0.1;
  spec.beta = 0.6;
  auto t = dmpc::Tuning<double>::uniform(m, spec);
  t.state_message = message;
  return t;
}

}  // namespace dmpc_test
