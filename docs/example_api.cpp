// A short tour of the dmpc API (docs/api.md). Built and run as the test `doc_example`.
#include <dmpc/dmpc.hpp>

#include <iostream>

int main() {
  using Mat = dmpc::Matrix<double>;
  using Vec = dmpc::Vector<double>;

  // 1. Two input-coupled subsystems (eq. 1), given in continuous time and discretised (ZOH).
  //    B[j] is how u_j acts on the subsystem; an empty matrix would mean "not coupled".
  dmpc::Subsystem<double> s0{(Mat(2, 2) << -0.02, 0.01, 0.0, -0.01).finished(),
                             {(Mat(2, 1) << 0.05, 0.0).finished(),
                              (Mat(2, 1) << 0.0, 0.03).finished()},
                             (Mat(1, 2) << 1.0, 0.0).finished()};
  dmpc::Subsystem<double> s1{(Mat(2, 2) << -0.025, 0.012, 0.0, -0.012).finished(),
                             {(Mat(2, 1) << 0.0, 0.02).finished(),
                              (Mat(2, 1) << 0.04, 0.0).finished()},
                             (Mat(1, 2) << 1.0, 0.0).finished()};
  const auto continuous = dmpc::make_model<double>({s0, s1});  // validates every block
  const auto model = dmpc::discretize_zoh(continuous, 5.0);

  // 2. Tuning: horizons, per-subsystem weights Q_i, R_i and planning-set beta_i.
  dmpc::UniformTuning<double> spec;  // named fields: Np 15, Nu 4, Q = I, R = 0.01 I, beta 0.5
  spec.horizon = dmpc::Horizon::make(15, 4);
  spec.move_weight = 0.01;
  spec.beta = 0.5;
  auto tuning = dmpc::Tuning<double>::uniform(model, spec);

  // 3. The three controllers behind one interface, and the stability check (Theorem 6).
  int failures = 0;
  for (auto scheme :
       {dmpc::Scheme::Centralized, dmpc::Scheme::Distributed, dmpc::Scheme::PlanningSet}) {
    auto controller = dmpc::make_controller(model, tuning, scheme);
    const auto report = dmpc::check_stability(*controller);
    // 4. Closed loop on the linear model, reference 1 on both outputs.
    const auto log = dmpc::simulate<double>(model, *controller, Vec::Zero(4), Vec::Zero(2), 600,
                                            dmpc::constant_reference<double>(Vec::Ones(2)));
    const double error = (log.y.col(600) - Vec::Ones(2)).norm();
    std::cout << controller->name() << ": spectral radius " << report.spectral_radius
              << (report.stable ? " (stable)" : " (unstable)") << ", final error " << error
              << ", numbers sent per sample " << controller->numbers_sent_per_sample() << "\n";
    if (report.stable != (error < 1e-3)) ++failures;  // the verdict must match the simulation
  }

  // 5. One local CP-DMPC controller as it would run in its own process: it takes its own
  //    measurement and the messages received at k-1, and returns its move and its message.
  auto local = dmpc::LocalController<double>::make(model, 0, tuning, dmpc::Scheme::PlanningSet);
  auto inbox = local.make_inbox();          // one slot per neighbour (here: subsystem 1)
  local.reset(Vec::Zero(2), Vec::Zero(1));  // x_m,0(k-1), u_0(k-1)
  const Mat reference = Mat::Ones(1, 15);   // r_0(k+1) .. r_0(k+Np)
  const auto& out = local.step(Vec::Zero(2), reference, inbox);
  std::cout << "local controller 0: du = " << out.du.transpose() << ", broadcasts "
            << out.message.numbers() << " number(s) for sample " << out.message.sample << "\n";
  return failures;
}
