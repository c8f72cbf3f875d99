// Quickstart: the three controllers of the paper on a small two-subsystem plant.
// Prints each controller's stability verdict (Theorem 6), tracking error and communication, and
// writes the closed-loop trajectories to quickstart.csv (or the folder given as argument).
#include <dmpc/dmpc.hpp>

#include <cmath>
#include <fstream>
#include <iomanip>
#include <iostream>
#include <string>

int main(int argc, char** argv) {
  using Mat = dmpc::Matrix<double>;
  using Vec = dmpc::Vector<double>;
  const std::string out_dir = argc > 1 ? argv[1] : ".";

  // Two tank pairs (a small linear four-tank): each subsystem's pump fills its lower tank, the
  // other subsystem's pump fills its upper tank (input coupling, eqs. 33-34 in spirit).
  auto pair = [](double t_low, double t_up, double own, double other) {
    dmpc::Subsystem<double> s;
    s.A = (Mat(2, 2) << -1.0 / t_low, 1.0 / t_up, 0.0, -1.0 / t_up).finished();
    s.C = (Mat(1, 2) << 1.0, 0.0).finished();
    return std::make_pair(s, std::make_pair(Mat((Mat(2, 1) << own, 0.0).finished()),
                                            Mat((Mat(2, 1) << 0.0, other).finished())));
  };
  auto [s0, b0] = pair(60.0, 90.0, 0.010, 0.006);
  auto [s1, b1] = pair(70.0, 95.0, 0.012, 0.005);
  s0.B = {b0.first, b0.second};
  s1.B = {b1.second, b1.first};
  const auto model = dmpc::discretize_zoh(dmpc::make_model<double>({s0, s1}), 5.0);
  dmpc::UniformTuning<double> spec;  // named fields: Np 15, Nu 4, Q = I, R = 0.01 I, beta 0.5
  spec.horizon = dmpc::Horizon::make(15, 4);
  spec.move_weight = 0.01;
  spec.beta = 0.5;
  const auto tuning = dmpc::Tuning<double>::uniform(model, spec);

  // Set-point steps on both outputs.
  const dmpc::Index steps = 600;
  auto reference = [](dmpc::Index k, Mat& preview) {
    Vec r(2);
    r << (k < 200 ? 0.1 : -0.05), (k < 400 ? 0.05 : 0.1);
    preview.colwise() = r;  // no preview: the current set-point over the whole horizon
  };
  std::ofstream csv(out_dir + "/quickstart.csv");
  csv << "controller,k,y1,y2,r1,r2,u1,u2\n";
  std::cout << std::left << std::setw(8) << "scheme" << std::setw(16) << "spectral_radius"
            << std::setw(8) << "stable" << std::setw(14) << "IAE"
            << "numbers_sent/sample\n";
  for (auto scheme :
       {dmpc::Scheme::Centralized, dmpc::Scheme::Distributed, dmpc::Scheme::PlanningSet}) {
    auto controller = dmpc::make_controller(model, tuning, scheme);
    const auto report = dmpc::check_stability(*controller);
    const auto log = dmpc::simulate<double>(model, *controller, Vec::Zero(4), Vec::Zero(2), steps,
                                            reference);
    double iae = 0;
    for (dmpc::Index k = 0; k < steps; ++k) {
      iae += (log.y.col(k + 1) - log.r.col(k)).cwiseAbs().sum();
      csv << controller->name() << "," << k + 1 << "," << log.y(0, k + 1) << "," << log.y(1, k + 1)
          << "," << log.r(0, k) << "," << log.r(1, k) << "," << log.u(0, k) << "," << log.u(1, k)
          << "\n";
    }
    std::cout << std::setw(8) << controller->name() << std::setw(16) << report.spectral_radius
              << std::setw(8) << (report.stable ? "yes" : "no") << std::setw(14) << iae
              << controller->numbers_sent_per_sample() << "\n";
  }
  std::cout << "trajectories written to " << out_dir << "/quickstart.csv\n";
  return 0;
}
