// A building heated by distributed MPC (issue 11): zones coupled through their shared walls
// (state coupling), the outdoor temperature a measured, forecast disturbance, heating 0-5 kW
// per zone, the comfort band soft output bounds that follow the time of day.
//   building [--out DIR] [--hours 48] [--zones 6] [--grid-rows 25 --grid-cols 40]
// writes DIR/<case>.csv (+ .gp, and .png with gnuplot) and DIR/summary.json.
#include <dmpc/dmpc.hpp>
#include <dmpc/plants/building.hpp>

#include <CLI/CLI.hpp>
#include <nlohmann/json.hpp>

#include <cmath>
#include <cstdlib>
#include <fstream>
#include <iostream>

namespace b = dmpc::plants::building;
using Mat = dmpc::Matrix<double>;
using Vec = dmpc::Vector<double>;
using dmpc::Index;

int main(int argc, char** argv) {
  CLI::App app{"Distributed MPC of a building (zones on a line, then on a grid)"};
  std::string out = "out/building";
  double hours = 48;
  Index zones = 6, grid_rows = 25, grid_cols = 40;
  app.add_option("--out", out, "output folder");
  app.add_option("--hours", hours, "simulated time [h]");
  app.add_option("--zones", zones, "zones on the line");
  app.add_option("--grid-rows", grid_rows, "grid rows (0: no grid run)");
  app.add_option("--grid-cols", grid_cols, "grid columns");
  CLI11_PARSE(app, argc, argv);
  std::system(("mkdir -p '" + out + "'").c_str());
  const b::Parameters p;
  const double Ts_h = 1.0 / 6;  // 10 min
  const auto steps = static_cast<Index>(std::lround(hours / Ts_h));
  auto hour = [&](Index k) { return static_cast<double>(k) * Ts_h; };  // t of sample k [h]
  nlohmann::json summary;

  // One run: controllers built on the neighbour pattern, the plant `plant` in the loop.
  auto run = [&](const std::string& name, const b::Layout& layout,
                 const dmpc::CoupledModel<double>& plant, dmpc::Scheme scheme,
                 dmpc::StateMessage message, bool plots) {
    const auto model = b::model(layout, p);
    dmpc::UniformTuning<double> spec;
    spec.horizon = dmpc::Horizon::make(36, 4);  // 6 h ahead, 4 moves
    spec.move_weight = 0.05;
    spec.beta = 0.7;
    auto tuning = dmpc::Tuning<double>::uniform(model, spec);
    tuning.bounds = b::bounds(layout, p, 0.0);  // the band of midnight; changed below
    tuning.state_message = message;
    auto controller = dmpc::make_controller(model, tuning, scheme);
    const auto rho = dmpc::check_stability(*controller, plant);  // the real plant in the loop
    dmpc::SimulationInputs<double> in;
    in.reference = [&](Index k, Mat& r) {  // 0.5 K above the band's lower edge, previewed
      for (Index l = 0; l < r.cols(); ++l)
        r.col(l).setConstant(b::comfort_band(hour(k + l + 1), p).lower + 0.5);
    };
    in.disturbance = [&](Index k, Mat& w) {  // the outdoor temperature, forecast over Np
      for (Index l = 0; l < w.cols(); ++l)
        w.col(l).setConstant(b::outdoor_temperature(hour(k + l), p));
    };
    in.forecast_columns = tuning.horizon.prediction;
    in.before_step = [&](Index k, dmpc::Controller<double>& c) {  // the band of the hour
      const auto band = b::comfort_band(hour(k), p), before = b::comfort_band(hour(k - 1), p);
      if (k > 0 && band.lower != before.lower) c.set_bounds(b::bounds(layout, p, hour(k)));
    };
    in.record_messages = false;
    // Start at rest at 19 deg C: the heating that holds a uniform 19 deg C against each
    // zone's own losses to outdoors (the interior walls then carry nothing).
    const double T_out0 = b::outdoor_temperature(0, p), T0 = 19;
    Vec u0(layout.zones());
    for (Index i = 0; i < layout.zones(); ++i)
      u0(i) = (p.ventilation_conductance + p.roof_floor_conductance +
               static_cast<double>(b::exterior_sides(layout, i)) *
                   (p.window_conductance + p.facade_conductance)) *
              (T0 - T_out0);
    const Vec x0 = b::steady_state(layout, p, T_out0, u0);
    const auto log = dmpc::simulate<double>(plant, *controller, x0, u0, steps, in);
    const Vec t = Vec::LinSpaced(steps + 1, 0, hour(steps));
    nlohmann::json j = {
        {"scheme", controller->name()},
        {"state_message", scheme == dmpc::Scheme::Centralized ? "none" : dmpc::to_string(message)},
        {"zones", layout.zones()},
        {"spectral_radius_exact_plant", rho.spectral_radius},
        {"certificate", rho.stable ? "stable" : "not certified"},
        {"certificate_method", rho.method == dmpc::EigenMethod::Dense ? "dense" : "sparse"},
        {"numbers_per_sample", controller->numbers_sent_per_sample()},
        {"energy_kwh", b::energy_kwh(log.u, Ts_h * 3600)},
        {"comfort_violation_kelvin_hours", b::comfort_violation_kelvin_hours(log.y, t, p)}};
    std::cout << name << ": " << j.dump() << "\n";
    summary[name] = j;
    if (!plots) return;
    std::ofstream csv(out + "/" + name + ".csv");
    dmpc::write_csv(csv, log, Ts_h);
    std::ofstream gp(out + "/" + name + ".gp");
    dmpc::write_gnuplot_script(gp, log, out + "/" + name + ".csv", out + "/" + name + ".png");
    gp.close();
    if (std::system("command -v gnuplot >/dev/null 2>&1") == 0)
      std::system(("gnuplot '" + out + "/" + name + ".gp'").c_str());
  };

  // Six zones on a line for 48 h, every scheme and both state messages; the plant is the exact
  // ZOH with its fill-in, the controllers' model the neighbour pattern.
  const auto line = b::Layout::line(zones);
  dmpc::ZohOptions exact;
  exact.pattern = dmpc::ZohPattern::Exact;
  const auto exact_plant = b::model(line, p, 600, exact);
  using S = dmpc::Scheme;
  using M = dmpc::StateMessage;
  run("line_cmpc", line, exact_plant, S::Centralized, M::Trajectory, true);
  for (auto [scheme, label] :
       {std::pair{S::Distributed, "dmpc"}, std::pair{S::PlanningSet, "cpdmpc"}}) {
    run(std::string("line_") + label + "_trajectory", line, exact_plant, scheme, M::Trajectory,
        true);
    run(std::string("line_") + label + "_state_plus_plan", line, exact_plant, scheme,
        M::StatePlusPlan, true);
  }
  // A grid of zones with the distributed schemes (the plant: the neighbour-pattern model; an
  // exact ZOH of the whole grid would be one dense exponential of every state).
  if (grid_rows > 0) {
    const auto grid = b::Layout::grid(grid_rows, grid_cols);
    const auto grid_plant = b::model(grid, p);
    for (auto [scheme, label] :
         {std::pair{S::Distributed, "dmpc"}, std::pair{S::PlanningSet, "cpdmpc"}}) {
      run(std::string("grid_") + label + "_trajectory", grid, grid_plant, scheme, M::Trajectory,
          false);
      run(std::string("grid_") + label + "_state_plus_plan", grid, grid_plant, scheme,
          M::StatePlusPlan, false);
    }
  }
  std::ofstream(out + "/summary.json") << summary.dump(2) << "\n";
}
