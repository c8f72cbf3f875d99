// Links dmpc::dmpc like a user would, and checks a result known without dmpc: for the scalar
// plant x(k+1) = a x(k) + b u(k), y = x, at rest (dx = 0) the velocity form predicts
// y(k+1) = y(k) + b du(k); with Np = Nu = 1 and R -> 0 the optimal move is (r - y(k)) / b.
#include <dmpc/dmpc.hpp>
#include <dmpc/version.hpp>

#include <cmath>
#include <cstring>
#include <iostream>

int main() {
  std::cout << "dmpc " << dmpc::version_string() << "\n";
#ifdef DMPC_CONSUMER_PACKAGE_VERSION
  // The installed header and the package's version file must agree (both from project()).
  if (std::strcmp(dmpc::version_string(), DMPC_CONSUMER_PACKAGE_VERSION) != 0) {
    std::cout << "package version " << DMPC_CONSUMER_PACKAGE_VERSION << " differs\n";
    return 1;
  }
#endif
  using Mat = dmpc::Matrix<double>;
  using Vec = dmpc::Vector<double>;
  const double a = 0.8, b = 0.5, r = 1.0;
  const auto model = dmpc::make_single_model<double>(Mat::Constant(1, 1, a), Mat::Constant(1, 1, b),
                                                     Mat::Constant(1, 1, 1.0), 1.0);
  dmpc::UniformTuning<double> spec;  // C++17: fields set by name
  spec.horizon = dmpc::Horizon::make(1, 1);
  spec.move_weight = 1e-12;
  const auto tuning = dmpc::Tuning<double>::uniform(model, spec);
  auto ctl = dmpc::make_controller(model, tuning, dmpc::Scheme::Centralized);
  ctl->reset(Vec::Zero(1), Vec::Zero(1));
  Vec u(1);
  ctl->step(Vec::Zero(1), Mat::Constant(1, 1, r), u);
  const double expected = r / b;  // y(k+1) = y(k) + b du at rest reaches r in one step
  std::cout << "u = " << u(0) << ", expected " << expected << "\n";
  return std::abs(u(0) - expected) < 1e-6 ? 0 : 1;
}
