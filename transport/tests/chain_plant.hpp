// The chain plant of the transport tests: N subsystems of 2 states and 1 input each, u_i acting
// on i-1, i, i+1 (sparse couplings), and its linear plant step, block by block (O(couplings)).
#pragma once

#include <dmpc/control/controller.hpp>
#include <dmpc/model/subsystem.hpp>

#include <cmath>
#include <functional>
#include <utility>
#include <vector>

namespace dmpc_transport_test {

/// A(0,1) of subsystem i is 0.1 + a_spread * i, its own input's second entry 0.05 + b_spread * i.
inline dmpc::CoupledModel<double> chain_model(int n, double a_spread, double b_spread) {
  std::vector<dmpc::Subsystem<double>> subs(static_cast<size_t>(n));
  for (int i = 0; i < n; ++i) {
    auto& s = subs[static_cast<size_t>(i)];
    s.A.resize(2, 2);
    s.A << 0.9, 0.1 + a_spread * i, -0.05, 0.8;
    s.C.resize(1, 2);
    s.C << 1.0, 0.0;
    auto block = [](double a, double b) {
      dmpc::Matrix<double> B(2, 1);
      B << a, b;
      return B;
    };
    if (i > 0) s.couplings.push_back({i - 1, block(0.02, 0.01)});
    s.couplings.push_back({i, block(0.1, 0.05 + b_spread * i)});
    if (i + 1 < n) s.couplings.push_back({i + 1, block(0.015, -0.01)});
  }
  return dmpc::make_model(std::move(subs), 1.0);
}

/// The linear plant x(k+1) = A x(k) + B u(k), block by block.
inline dmpc::Vector<double> plant_step(const dmpc::CoupledModel<double>& m,
                                       const dmpc::Vector<double>& x,
                                       const dmpc::Vector<double>& u) {
  dmpc::Vector<double> next(x.size());
  for (dmpc::Index i = 0; i < m.subsystems(); ++i) {
    const auto& s = m.subsystem(i);
    auto xi = next.segment(m.state_offset(i), m.states(i));
    xi = s.A * x.segment(m.state_offset(i), m.states(i));
    for (const auto& c : s.couplings)
      xi += c.B * u.segment(m.input_offset(c.from), m.inputs(c.from));
  }
  return next;
}

/// The initial state of the transport tests: x_k(0) = 0.1 cos(1.3 k).
inline dmpc::Vector<double> initial_state(const dmpc::CoupledModel<double>& m) {
  dmpc::Vector<double> x(m.total_states());
  for (dmpc::Index k = 0; k < x.size(); ++k) x(k) = 0.1 * std::cos(1.3 * static_cast<double>(k));
  return x;
}

/// The oracle of the transport tests: the same loop in one process with the core's own
/// in-process exchange, from initial_state(), subsystem i tracking the constant
/// reference_of(i); the applied moves of every sample.
inline std::vector<dmpc::Vector<double>> in_process_moves(
    const dmpc::CoupledModel<double>& model, const dmpc::Tuning<double>& tuning,
    dmpc::Scheme scheme, int samples, const std::function<double(dmpc::Index)>& reference_of) {
  dmpc::DistributedMpc<double> c(model, tuning, scheme);
  c.reset(dmpc::Vector<double>::Zero(model.total_states()),
          dmpc::Vector<double>::Zero(model.total_inputs()));
  dmpc::Matrix<double> ref(model.total_outputs(), tuning.horizon.prediction);
  for (dmpc::Index i = 0; i < model.subsystems(); ++i) ref.row(i).setConstant(reference_of(i));
  dmpc::Vector<double> x = initial_state(model), u(model.total_inputs());
  std::vector<dmpc::Vector<double>> us;
  for (int k = 0; k < samples; ++k) {
    c.step(x, ref, u);
    us.push_back(u);
    x = plant_step(model, x, u);
  }
  return us;
}

}  // namespace dmpc_transport_test
