// Multirobot target tracking, the paper's section 5.2 and Figures 10-13: traditional DMPC
// against CP-DMPC on three robots tracking one target (nonlinear local costs solved by the
// projected fast gradient method, radio energy of eq. 39).
//
//   multirobot --out DIR [--runs 50] [--seed 1] [--controllers dmpc,cpdmpc] ...
//
// Writes into DIR:
//   trajectories_<c>.csv      default scenario, one row per t = 0..30 s        (Figures 10, 11)
//   montecarlo_<c>.csv        one row per perturbed run                        (Figure 12)
//   horizon_<c>.csv           default scenario for Np = Nu = 2..20             (Figure 13)
//   summary.json              every setting and every number behind the figures
//   fig10_scenario.png, fig11_snapshots_<c>.png, fig12_montecarlo.png, fig13_horizon.png
//                             (by examples/plots/multirobot.gp, if gnuplot is installed)
#include <dmpc/plants/robots.hpp>

#include <CLI/CLI.hpp>
#include <nlohmann/json.hpp>

#include <algorithm>
#include <cmath>
#include <cstdlib>
#include <filesystem>
#include <fstream>
#include <iomanip>
#include <iostream>
#include <random>
#include <sstream>
#include <string>
#include <vector>

#ifndef DMPC_GNUPLOT
#define DMPC_GNUPLOT ""
#endif
#ifndef DMPC_MULTIROBOT_GP
#define DMPC_MULTIROBOT_GP ""
#endif

namespace fs = std::filesystem;
using json = nlohmann::json;
using namespace dmpc::plants::robots;
using dmpc::Index;
using dmpc::Scheme;

namespace {

struct Stats {
  double mean = 0, std = 0, min = 0, max = 0, median = 0;
};

Stats stats(std::vector<double> v) {
  Stats s;
  if (v.empty()) return s;
  double sum = 0;
  for (double x : v) sum += x;
  s.mean = sum / static_cast<double>(v.size());
  double sq = 0;
  for (double x : v) sq += (x - s.mean) * (x - s.mean);
  s.std = v.size() > 1 ? std::sqrt(sq / static_cast<double>(v.size() - 1)) : 0.0;
  std::sort(v.begin(), v.end());
  s.min = v.front();
  s.max = v.back();
  const size_t n = v.size();
  s.median = n % 2 ? v[n / 2] : 0.5 * (v[n / 2 - 1] + v[n / 2]);
  return s;
}

json to_json(const Stats& s) {
  return {{"mean", s.mean}, {"std", s.std}, {"min", s.min}, {"max", s.max}, {"median", s.median}};
}

std::vector<double> to_vector(const Eigen::VectorXd& v) {
  return std::vector<double>(v.data(), v.data() + v.size());
}

// Per-run scalars, as they go into the CSVs and summary.json.
struct RunNumbers {
  double performance_index, collision_cost, energy_mJ, time_us, median_time_us, iterations,
      evaluations, min_pair, max_final_error;
  Index converged, iteration_limit, numerical_failure;
};

RunNumbers numbers(const RunResult& r) {
  RunNumbers n;
  n.performance_index = r.performance_index;
  n.collision_cost = r.collision_cost;
  n.energy_mJ = r.energy_total * 1e3;
  n.time_us = r.solve_time.mean() * 1e6;
  std::vector<double> t(r.solve_time.data(), r.solve_time.data() + r.solve_time.size());
  n.median_time_us = stats(t).median * 1e6;
  n.iterations = r.iterations.mean();
  n.evaluations = r.evaluations.mean();
  n.min_pair = r.min_pair_distance;
  n.max_final_error = r.final_standoff_error.cwiseAbs().maxCoeff();
  n.converged = r.converged;
  n.iteration_limit = r.iteration_limit;
  n.numerical_failure = r.numerical_failure;
  return n;
}

json to_json(const RunNumbers& n) {
  return {{"performance_index", n.performance_index},
          {"collision_cost", n.collision_cost},
          {"energy_mJ", n.energy_mJ},
          {"solve_time_us_mean", n.time_us},
          {"solve_time_us_median", n.median_time_us},
          {"iterations_mean", n.iterations},
          {"evaluations_mean", n.evaluations},
          {"min_pair_distance_m", n.min_pair},
          {"max_final_standoff_error_m", n.max_final_error},
          {"solves_converged", n.converged},
          {"solves_iteration_limit", n.iteration_limit},
          {"solves_numerical_failure", n.numerical_failure}};
}

void write_trajectories(const fs::path& file, const RunResult& r, double Ts, double Rs) {
  std::ofstream o(file);
  o << std::setprecision(10);
  o << "t,target_x,target_y";
  for (Index i = 0; i < r.robots; ++i) o << ",robot" << i + 1 << "_x,robot" << i + 1 << "_y";
  o << ",min_pair_distance";
  for (Index i = 0; i < r.robots; ++i) o << ",standoff_error" << i + 1;
  o << ",energy_J,numbers_per_robot\n";
  for (Index k = 0; k <= r.steps; ++k) {
    o << static_cast<double>(k) * Ts << ',' << r.target(k, 0) << ',' << r.target(k, 1);
    for (Index i = 0; i < r.robots; ++i)
      o << ',' << r.positions(k, 2 * i) << ',' << r.positions(k, 2 * i + 1);
    double m = std::numeric_limits<double>::infinity();
    for (Index i = 0; i < r.robots; ++i)
      for (Index j = i + 1; j < r.robots; ++j)
        m = std::min(
            m,
            (r.positions.row(k).segment<2>(2 * i) - r.positions.row(k).segment<2>(2 * j)).norm());
    o << ',' << (std::isfinite(m) ? m : 0.0);
    for (Index i = 0; i < r.robots; ++i)
      o << ',' << (r.positions.row(k).segment<2>(2 * i) - r.target.row(k).head<2>()).norm() - Rs;
    // Energy and message size of the exchange made at sample k (none after the last sample).
    if (k < r.steps)
      o << ',' << r.energy_per_sample[k] << ',' << r.numbers_sent(k, 0) << '\n';
    else
      o << ",0,0\n";
  }
}

// Wall times are noisy on a shared machine (preemption adds tens of microseconds to a solve of
// a few). The closed loop is deterministic, so it is run `repeats` times and each solve keeps the
// minimum of its times; everything else is identical between the repeats.
RunResult simulate_timed(const Scenario& s, const ControllerSettings& c, Scheme v,
                         const RadioSettings& radio, int repeats) {
  RunResult r = simulate(s, c, v, radio);
  for (int k = 1; k < repeats; ++k)
    r.solve_time = r.solve_time.cwiseMin(simulate(s, c, v, radio).solve_time);
  return r;
}

// --local-minima N: the local problem is not convex, so the warm-started FGM may stop in a
// local minimum that is worse than another one. After each solve of one closed loop, the same
// problem is solved again from N starts drawn uniformly in its box; a solve counts as "in a
// worse local minimum" when a converged restart is lower by more than 1e-6 max(1, |f|). The
// closed loop itself is not changed. The draws are std::mt19937_64 bits, so the same everywhere.
struct LocalMinima {
  Index solves = 0;        // solves that ended above a lower local minimum
  double largest_gap = 0;  // f(warm-started solve) - f(best restart), the largest
  double largest_gap_relative = 0;
  Index sample = -1, robot = -1;  // where the largest gap was
};

LocalMinima check_local_minima(const Scenario& s, const ControllerSettings& c, Scheme v,
                               const RadioSettings& radio, int starts, std::uint64_t seed) {
  LocalMinima out;
  std::mt19937_64 rng(seed);
  auto uniform01 = [&rng]() { return static_cast<double>(rng() >> 11) * 0x1.0p-53; };
  ProjectedFgm fgm;
  Eigen::VectorXd lower, upper, z;
  simulate(s, c, v, radio, [&](Index k, Index i, LocalController& ctl, const SolveInfo& info) {
    TrackingCost& f = ctl.cost();
    const Index n = f.size();
    if (fgm.size() != n) fgm.setup(n, c.fgm);
    lower.resize(n);
    upper.resize(n);
    z.resize(n);
    f.bounds(s.v_max, lower, upper);
    double best = info.objective;
    for (int t = 0; t < starts; ++t) {
      for (Index j = 0; j < n; ++j) z[j] = lower[j] + (upper[j] - lower[j]) * uniform01();
      const FgmResult r = fgm.solve(f, lower, upper, z);
      if (r.status == FgmStatus::Converged) best = std::min(best, r.objective);
    }
    const double gap = info.objective - best;
    if (gap > 1e-6 * std::max(1.0, std::abs(info.objective))) {
      ++out.solves;
      if (gap > out.largest_gap) {
        out.largest_gap = gap;
        out.largest_gap_relative = gap / info.objective;
        out.sample = k;
        out.robot = i;
      }
    }
  });
  return out;
}

json to_json(const LocalMinima& m) {
  return {{"solves_in_worse_minimum", m.solves},
          {"largest_gap", m.largest_gap},
          {"largest_gap_relative", m.largest_gap_relative},
          {"largest_gap_sample", m.sample},
          {"largest_gap_robot", m.robot + 1}};
}

void progress(const std::string& what, int done, int total) {
  std::cerr << "\rmultirobot: " << what << ' ' << done << '/' << total << "          "
            << std::flush;
}

std::string shell_quote(const std::string& s) {
  std::string q = "'";
  for (char c : s) {
    if (c == '\'')
      q += "'\\''";
    else
      q += c;
  }
  return q + "'";
}

}  // namespace

int main(int argc, char** argv) {
  std::string out = "multirobot-out", controllers = "dmpc,cpdmpc", gnuplot = DMPC_GNUPLOT,
              script = DMPC_MULTIROBOT_GP;
  int runs = 50, horizon_min = 2, horizon_max = 20, repeats = 3, local_minima = 0;
  std::uint64_t seed = 1;
  Index bits = 64;
  double beta = 1.0;
  bool beta_once = false, no_plots = false;

  CLI::App app{
      "Multirobot target tracking (paper section 5.2, Figures 10-13): DMPC against CP-DMPC with "
      "the projected fast gradient method; closed-loop cost, radio energy (eq. 39) and "
      "computation time, a seeded Monte-Carlo study and a horizon sweep."};
  app.add_option("--out", out, "Output folder (created)")->capture_default_str();
  app.add_option("--runs", runs, "Monte-Carlo runs")
      ->check(CLI::Range(1, 100000))
      ->capture_default_str();
  app.add_option("--seed", seed, "Seed of the Monte-Carlo perturbations")->capture_default_str();
  app.add_option("--controllers", controllers, "Comma-separated list of dmpc, cpdmpc")
      ->capture_default_str();
  app.add_option("--horizon-min", horizon_min, "Smallest Np = Nu of the horizon sweep")
      ->check(CLI::Range(1, 1000))
      ->capture_default_str();
  app.add_option("--horizon-max", horizon_max, "Largest Np = Nu of the horizon sweep")
      ->check(CLI::Range(1, 1000))
      ->capture_default_str();
  app.add_option("--timing-repeats", repeats,
                 "Closed loops run per case; each solve's time is the minimum over them")
      ->check(CLI::Range(1, 100))
      ->capture_default_str();
  app.add_option("--bits-per-number", bits, "Bits per transmitted number")
      ->check(CLI::PositiveNumber)
      ->capture_default_str();
  app.add_option("--beta", beta, "CP-DMPC planning-set ratio beta (eq. 13)")->capture_default_str();
  app.add_flag("--beta-once", beta_once, "CP-DMPC sends beta only in its first message");
  app.add_option("--local-minima", local_minima,
                 "Re-solve every local problem of the default scenario and the Monte-Carlo runs "
                 "from this many random starts and report the solves that ended in a worse local "
                 "minimum (0: off)")
      ->check(CLI::Range(0, 100000))
      ->capture_default_str();
  app.add_flag("--no-plots", no_plots, "Do not run gnuplot");
  app.add_option("--gnuplot", gnuplot, "gnuplot executable")->capture_default_str();
  app.add_option("--script", script, "gnuplot script (examples/plots/multirobot.gp)")
      ->capture_default_str();
  CLI11_PARSE(app, argc, argv);

  std::vector<Scheme> variants;
  try {
    std::stringstream ss(controllers);
    std::string item;
    while (std::getline(ss, item, ','))
      if (!item.empty()) {
        variants.push_back(dmpc::parse_scheme(item, "controllers"));
        validate_scheme(variants.back(), "controllers");
      }
    if (variants.empty()) throw dmpc::InvalidArgument("controllers", "is empty");
    if (horizon_min > horizon_max)
      throw dmpc::InvalidArgument("horizon-min", "exceeds --horizon-max");
  } catch (const dmpc::InvalidArgument& e) {
    std::cerr << "multirobot: " << e.what() << '\n';
    return 2;
  }

  const Scenario scenario;
  ControllerSettings settings;
  settings.beta = beta;
  settings.send_beta_every_sample = !beta_once;
  RadioSettings radio;
  radio.bits_per_number = bits;
  const Perturbation perturbation;
  try {
    scenario.validate();
    settings.validate();
    radio.validate();
  } catch (const dmpc::InvalidArgument& e) {
    std::cerr << "multirobot: " << e.what() << '\n';
    return 2;
  }
  const fs::path dir(out);
  fs::create_directories(dir);

  json summary;
  summary["paper"] =
      "W. Chen, Improved Distributed Model Predictive Control with Control Planning Set, section "
      "5.2";
  summary["command"] = [&] {
    std::string c;
    for (int i = 0; i < argc; ++i) c += (i ? " " : "") + std::string(argv[i]);
    return c;
  }();
  json& js = summary["settings"];
  js["scenario"] = {{"Ts_s", scenario.Ts},
                    {"steps", scenario.steps},
                    {"robot_start_m", json::array()},
                    {"target_start_m", {scenario.target_start.x(), scenario.target_start.y()}},
                    {"target_velocity_m_per_s",
                     {scenario.target_velocity.x(), scenario.target_velocity.y()}},
                    {"v_max_m_per_s", scenario.v_max},
                    {"collision_distance_m", scenario.collision_distance}};
  for (const auto& p : scenario.robot_start)
    js["scenario"]["robot_start_m"].push_back({p.x(), p.y()});
  js["controller"] = {{"Np", settings.Np},
                      {"Nu", settings.Nu},
                      {"standoff_weight_q", settings.standoff_weight},
                      {"move_weight_r", settings.move_weight},
                      {"standoff_radius_m", settings.standoff_radius},
                      {"safety_distance_m", settings.safety_distance},
                      {"collision_weight", settings.collision_weight},
                      {"beta", settings.beta},
                      {"send_beta_every_sample", settings.send_beta_every_sample},
                      {"fgm",
                       {{"max_iterations", settings.fgm.max_iterations},
                        {"tolerance", settings.fgm.tolerance},
                        {"initial_lipschitz", settings.fgm.initial_lipschitz},
                        {"lipschitz_shrink", settings.fgm.lipschitz_shrink},
                        {"lipschitz_grow", settings.fgm.lipschitz_grow},
                        {"max_backtracks", settings.fgm.max_backtracks}}}};
  js["radio"] = {{"alpha1_J_per_bit", radio.alpha1},
                 {"alpha2_J_per_bit_per_m_n", radio.alpha2},
                 {"path_loss_exponent", radio.path_loss_exponent},
                 {"rx_J_per_bit", radio.rx_energy_per_bit},
                 {"bits_per_number", radio.bits_per_number}};
  js["montecarlo"] = {
      {"runs", runs},
      {"seed", seed},
      {"generator",
       "std::mt19937_64 seeded with seed * 0x9E3779B97F4A7C15 + run + 1, Box-Muller normals"},
      {"target_velocity_std_m_per_s", perturbation.target_velocity_std},
      {"target_start_std_m", perturbation.target_start_std},
      {"robot_start_std_m", perturbation.robot_start_std}};
  js["timing"] = {{"clock",
                   "std::chrono::steady_clock around LocalController::step (build the peer "
                   "predictions, solve, write the message)"},
                  {"repeats", repeats},
                  {"per_solve", "minimum over the repeats"}};
  js["horizon_sweep"] = {{"Np_equals_Nu_from", horizon_min},
                         {"to", horizon_max},
                         {"scenario", "default"}};
  js["controllers"] = json::array();
  for (Scheme v : variants) js["controllers"].push_back(to_string(v));

  try {
    // 1. Default scenario (Figures 10 and 11).
    for (Scheme v : variants) {
      progress(std::string("default scenario ") + to_string(v), 0, 1);
      const RunResult r = simulate_timed(scenario, settings, v, radio, repeats);
      write_trajectories(dir / (std::string("trajectories_") + to_string(v) + ".csv"), r,
                         scenario.Ts, settings.standoff_radius);
      json d = to_json(numbers(r));
      d["final_standoff_error_m"] = to_vector(r.final_standoff_error);
      d["energy_per_sample_J"] = to_vector(r.energy_per_sample);
      d["numbers_per_message"] = r.numbers_sent(std::min<Index>(1, r.steps - 1), 0);
      d["bits_per_message"] = r.numbers_sent(std::min<Index>(1, r.steps - 1), 0) *
                              static_cast<double>(bits);
      d["numbers_first_message"] = r.numbers_sent(0, 0);
      json snaps = json::array();
      for (Index t : {1, 10, 20, 30}) {
        if (t > r.steps) continue;
        json s = {{"t_s", static_cast<double>(t) * scenario.Ts},
                  {"target_m", {r.target(t, 0), r.target(t, 1)}},
                  {"robots_m", json::array()}};
        for (Index i = 0; i < r.robots; ++i)
          s["robots_m"].push_back({r.positions(t, 2 * i), r.positions(t, 2 * i + 1)});
        snaps.push_back(s);
      }
      d["snapshots"] = snaps;
      if (local_minima > 0)
        d["local_minima"] =
            to_json(check_local_minima(scenario, settings, v, radio, local_minima, seed));
      summary["default_scenario"][to_string(v)] = d;
    }

    // 2. Monte-Carlo study (Figure 12).
    std::vector<std::vector<RunNumbers>> mc(variants.size());
    std::vector<std::vector<LocalMinima>> minima(variants.size());
    json perturbed_runs = json::array();
    for (int run = 0; run < runs; ++run) {
      progress("monte carlo run", run, runs);
      const Scenario s = perturbed(scenario, perturbation, seed, run);
      json pr = {{"run", run},
                 {"target_velocity_m_per_s", {s.target_velocity.x(), s.target_velocity.y()}},
                 {"target_start_m", {s.target_start.x(), s.target_start.y()}},
                 {"robot_start_m", json::array()}};
      for (const auto& p : s.robot_start) pr["robot_start_m"].push_back({p.x(), p.y()});
      perturbed_runs.push_back(pr);
      for (size_t c = 0; c < variants.size(); ++c) {
        mc[c].push_back(numbers(simulate_timed(s, settings, variants[c], radio, repeats)));
        if (local_minima > 0)
          minima[c].push_back(check_local_minima(s, settings, variants[c], radio, local_minima,
                                                 seed * 0x9E3779B97F4A7C15ULL +
                                                     static_cast<std::uint64_t>(run) + 1));
      }
    }
    progress("monte carlo run", runs, runs);
    summary["montecarlo"]["scenarios"] = perturbed_runs;
    for (size_t c = 0; c < variants.size(); ++c) {
      const std::string name = to_string(variants[c]);
      std::ofstream o(dir / ("montecarlo_" + name + ".csv"));
      o << std::setprecision(10);
      o << "run,performance_index,energy_mJ,solve_time_us_mean,solve_time_us_median,iterations_"
           "mean,"
           "evaluations_mean,min_pair_distance_m,collision_cost,max_final_standoff_error_m,"
           "solves_not_converged\n";
      json runs_json = json::array();
      std::vector<double> J, E, T, It, Ev, D;
      Index not_converged = 0, collided = 0;
      for (int run = 0; run < runs; ++run) {
        const RunNumbers& n = mc[c][static_cast<size_t>(run)];
        o << run << ',' << n.performance_index << ',' << n.energy_mJ << ',' << n.time_us << ','
          << n.median_time_us << ',' << n.iterations << ',' << n.evaluations << ',' << n.min_pair
          << ',' << n.collision_cost << ',' << n.max_final_error << ','
          << n.iteration_limit + n.numerical_failure << '\n';
        runs_json.push_back(to_json(n));
        J.push_back(n.performance_index);
        E.push_back(n.energy_mJ);
        T.push_back(n.time_us);
        It.push_back(n.iterations);
        Ev.push_back(n.evaluations);
        D.push_back(n.min_pair);
        not_converged += n.iteration_limit + n.numerical_failure;
        if (n.min_pair < scenario.collision_distance) ++collided;
      }
      json& m = summary["montecarlo"][name];
      m["runs"] = runs_json;
      m["performance_index"] = to_json(stats(J));
      m["energy_mJ"] = to_json(stats(E));
      m["solve_time_us_per_robot_per_sample"] = to_json(stats(T));
      m["iterations_per_solve"] = to_json(stats(It));
      m["evaluations_per_solve"] = to_json(stats(Ev));
      m["min_pair_distance_m"] = to_json(stats(D));
      m["runs_with_collision"] = collided;
      m["solves_not_converged"] = not_converged;
      if (local_minima > 0) {
        json lm = {{"starts_per_solve", local_minima}, {"runs", json::array()}};
        Index affected = 0, solves = 0;
        for (int run = 0; run < runs; ++run) {
          const LocalMinima& x = minima[c][static_cast<size_t>(run)];
          json e = to_json(x);
          e["run"] = run;
          lm["runs"].push_back(e);
          affected += x.solves > 0;
          solves += x.solves;
        }
        lm["runs_with_a_worse_minimum"] = affected;
        lm["solves_in_worse_minimum"] = solves;
        m["local_minima"] = lm;
      }
    }
    if (variants.size() == 2 && variants[0] != variants[1]) {
      // Paired comparison, run by run: how often is CP-DMPC lower than DMPC?
      const size_t d = variants[0] == Scheme::Distributed ? 0 : 1, c = 1 - d;
      Index j_lower = 0, e_lower = 0, t_lower = 0, ev_lower = 0;
      for (int run = 0; run < runs; ++run) {
        const auto& a = mc[d][static_cast<size_t>(run)];
        const auto& b = mc[c][static_cast<size_t>(run)];
        j_lower += b.performance_index < a.performance_index;
        e_lower += b.energy_mJ < a.energy_mJ;
        t_lower += b.time_us < a.time_us;
        ev_lower += b.evaluations < a.evaluations;
      }
      const json& md = summary["montecarlo"]["dmpc"];
      const json& mcp = summary["montecarlo"]["cpdmpc"];
      summary["montecarlo"]["comparison"] = {
          {"runs_cpdmpc_lower_performance_index", j_lower},
          {"runs_cpdmpc_lower_energy", e_lower},
          {"runs_cpdmpc_lower_solve_time", t_lower},
          {"runs_cpdmpc_fewer_evaluations", ev_lower},
          {"ratio_mean_performance_index_cpdmpc_over_dmpc",
           mcp["performance_index"]["mean"].get<double>() /
               md["performance_index"]["mean"].get<double>()},
          {"ratio_mean_energy_cpdmpc_over_dmpc",
           mcp["energy_mJ"]["mean"].get<double>() / md["energy_mJ"]["mean"].get<double>()},
          {"ratio_mean_solve_time_cpdmpc_over_dmpc",
           mcp["solve_time_us_per_robot_per_sample"]["mean"].get<double>() /
               md["solve_time_us_per_robot_per_sample"]["mean"].get<double>()},
          {"ratio_mean_evaluations_cpdmpc_over_dmpc",
           mcp["evaluations_per_solve"]["mean"].get<double>() /
               md["evaluations_per_solve"]["mean"].get<double>()}};
    }

    // 3. Horizon sweep (Figure 13): Np = Nu = h on the default scenario.
    const int hs = horizon_max - horizon_min + 1;
    for (size_t c = 0; c < variants.size(); ++c) {
      const std::string name = to_string(variants[c]);
      std::ofstream o(dir / ("horizon_" + name + ".csv"));
      o << std::setprecision(10)
        << "Np,Nu,energy_mJ,numbers_per_message,performance_index,solve_time_us_mean,evaluations_"
           "mean,min_pair_distance_m\n";
      json h = json::array();
      for (int n = horizon_min; n <= horizon_max; ++n) {
        progress("horizon sweep " + name, n - horizon_min, hs);
        ControllerSettings sh = settings;
        sh.Np = sh.Nu = n;
        const RunResult r = simulate_timed(scenario, sh, variants[c], radio, repeats);
        const RunNumbers rn = numbers(r);
        const double nums = r.numbers_sent(std::min<Index>(1, r.steps - 1), 0);
        o << n << ',' << n << ',' << rn.energy_mJ << ',' << nums << ',' << rn.performance_index
          << ',' << rn.time_us << ',' << rn.evaluations << ',' << rn.min_pair << '\n';
        json e = to_json(rn);
        e["Np"] = n;
        e["Nu"] = n;
        e["numbers_per_message"] = nums;
        h.push_back(e);
      }
      summary["horizon_sweep"][name] = h;
    }
    progress("done", 1, 1);
    std::cerr << '\n';
  } catch (const std::exception& e) {
    std::cerr << "\nmultirobot: " << e.what() << '\n';
    return 1;
  }

  // 4. Figures.
  int rc = 0;
  std::string plots = "skipped";
  if (no_plots) {
    std::cerr << "multirobot: PNGs skipped (--no-plots)\n";
    plots = "skipped (--no-plots)";
  } else if (gnuplot.empty() || !fs::exists(gnuplot)) {
    std::cerr << "multirobot: gnuplot not found, PNGs skipped (CSV and JSON written)\n";
    plots = "skipped (gnuplot not found)";
  } else if (script.empty() || !fs::exists(script)) {
    std::cerr << "multirobot: gnuplot script not found (" << script << "), PNGs skipped\n";
    plots = "skipped (script not found)";
  } else {
    std::string ctrls;
    for (Scheme v : variants) ctrls += std::string(ctrls.empty() ? "" : " ") + to_string(v);
    std::ostringstream vars;
    vars << "outdir='" << dir.string() << "'; N=" << scenario.robots()
         << "; Rs=" << settings.standoff_radius << "; T=" << scenario.steps << "; ctrls='" << ctrls
         << "'";
    const std::string cmd = shell_quote(gnuplot) + " -e " + shell_quote(vars.str()) + " " +
                            shell_quote(script);
    const int status = std::system(cmd.c_str());
    if (status != 0) {
      std::cerr << "multirobot: gnuplot failed (" << status << "): " << cmd << '\n';
      plots = "failed";
      rc = 3;
    } else {
      plots = "written";
      std::cerr << "multirobot: PNGs written by " << script << '\n';
    }
  }
  summary["plots"] = plots;
  std::ofstream(dir / "summary.json") << summary.dump(2) << '\n';
  std::cerr << "multirobot: wrote " << (dir / "summary.json").string() << '\n';
  return rc;
}
