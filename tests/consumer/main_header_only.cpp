// Links dmpc::header_only like a user would (nothing of dmpc to link) and instantiates the
// library for a scalar type the compiled library does not have, long double: the model, a
// controller of each scheme and the stability check. Checks a result known without dmpc: two
// stable, input-coupled scalar subsystems
//   x0(k+1) = 0.9 x0 + 0.5 u0 + 0.1 u1,   x1(k+1) = 0.8 x1 + 0.2 u0 + 0.6 u1,   y = x,
// each controller is certified stable (spectral radius < 1) and its closed loop reaches the
// set-point (1, -0.5) (the velocity form has integral action: no offset).
#ifndef DMPC_HEADER_ONLY
#error "this consumer is built against dmpc::header_only, which defines DMPC_HEADER_ONLY"
#endif

#include <dmpc/dmpc.hpp>

#include <cmath>
#include <iostream>
#include <type_traits>

int main() {
  using S = long double;
  static_assert(!std::is_same<S, double>::value, "not a scalar of the compiled library");
  using Mat = dmpc::Matrix<S>;
  using Vec = dmpc::Vector<S>;
  auto m = [](S v) { return Mat::Constant(1, 1, v); };
  dmpc::Subsystem<S> s0{m(0.9L), {m(0.5L), m(0.1L)}, m(1.0L), {}};
  dmpc::Subsystem<S> s1{m(0.8L), {m(0.2L), m(0.6L)}, m(1.0L), {}};
  const auto model = dmpc::make_model<S>({s0, s1}, S(1));
  dmpc::UniformTuning<S> spec;  // C++17: fields set by name
  spec.horizon = dmpc::Horizon::make(10, 3);
  spec.move_weight = 0.1L;
  spec.beta = 0.5L;
  const auto tuning = dmpc::Tuning<S>::uniform(model, spec);
  Vec target(2);
  target << 1.0L, -0.5L;

  int failures = 0;
  for (auto scheme :
       {dmpc::Scheme::Centralized, dmpc::Scheme::Distributed, dmpc::Scheme::PlanningSet}) {
    auto controller = dmpc::make_controller(model, tuning, scheme);
    const dmpc::StabilityReport<S> report = dmpc::check_stability(*controller);
    const auto log = dmpc::simulate<S>(model, *controller, Vec::Zero(2), Vec::Zero(2), 300,
                                       dmpc::constant_reference<S>(target), false);
    const S error = (log.y.col(300) - target).cwiseAbs().maxCoeff();
    const bool ok = report.stable && report.spectral_radius < S(1) && error < S(1e-6);
    std::cout << controller->name() << ": spectral radius "
              << static_cast<double>(report.spectral_radius)
              << (report.stable ? " (stable)" : " (unstable)") << ", final error "
              << static_cast<double>(error) << (ok ? "" : "  FAILED") << "\n";
    if (!ok) ++failures;
  }
  return failures;
}
