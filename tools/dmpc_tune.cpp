// dmpc-tune: the tuning assistant of issue 15. Today one mode, --pairing-report: for a model and
// tuning read from JSON (docs/config_format.md) it prints, as a table, the pairing analysis
// (dmpc/analysis/pairing.hpp): the steady-state gain and relative gain array (RGA), the RGA at
// the closed-loop bandwidth, and for every candidate pairing of input blocks to subsystems the
// Niederlinski index, the paired relative gains and the verdict of the steady-state conditions
// for decentralised integral control; next to them the certificate (Theorem 6) of each
// controller with the configured tuning. --out writes the same as JSON (docs/tuning.md).
// Mode two, --scheme cmpc|dmpc|cpdmpc|all --margin M [--loss P] --out TUNED.json: the certified
// tuning search (dmpc/analysis/tuning_search.hpp); TUNED.json is a configuration of the same
// model with the tuning found, TUNED.report.json beside it the trace, the best and its
// certificates, re-checked on TUNED.json as read back. A model with measured disturbances (F)
// is searched with them at 0 (the certificates do not depend on w); TUNED.json keeps F.
//
// Exit status: 0 success, 1 bad command line, 2 bad configuration (the message on stderr
// names the JSON path of the offending field; a model the analysis cannot take, e.g. an
// integrating subsystem or a non-square plant, counts as one), 3 any other failure, 4 the
// search found no certified tuning.
#include <dmpc/analysis/pairing.hpp>
#include <dmpc/analysis/stability.hpp>
#include <dmpc/analysis/tuning_search.hpp>
#include <dmpc/io/config.hpp>

#include <CLI/CLI.hpp>
#include <Eigen/Eigenvalues>

#include <algorithm>
#include <chrono>
#include <cmath>
#include <exception>
#include <fstream>
#include <iomanip>
#include <iostream>
#include <optional>
#include <sstream>
#include <string>
#include <utility>
#include <vector>

#include "tool_common.hpp"

namespace {

using json = nlohmann::ordered_json;
using Mat = dmpc::Matrix<double>;

using dmpc::tools::json_text;
using dmpc::tools::kExitBadConfig;
using dmpc::tools::kExitFailure;
using dmpc::tools::kExitNotCertified;
using dmpc::tools::kExitUsage;
using dmpc::tools::problem_of;
using dmpc::tools::write_file;
constexpr double kPi = 3.14159265358979323846;

// "y0 <- u1, y1 <- u0": subsystem i's outputs with the input block owned by subsystem p[i].
std::string pairing_label(const std::vector<dmpc::Index>& p) {
  std::string s;
  for (std::size_t i = 0; i < p.size(); ++i)
    s += (i ? ", " : "") + std::string("y") + std::to_string(i) + " <- u" + std::to_string(p[i]);
  return s;
}

std::string number(double v, int precision = 5) {
  std::ostringstream os;
  os << std::setprecision(precision) << v;
  return os.str();
}

void print_matrix(std::ostream& os, const std::string& title, const Mat& m) {
  os << title << "\n";
  for (Eigen::Index i = 0; i < m.rows(); ++i) {
    os << "  ";
    for (Eigen::Index j = 0; j < m.cols(); ++j) os << std::setw(13) << number(m(i, j), 6);
    os << "\n";
  }
}

// Rows y<i>.<k> and columns u<j>.<k> of the stacked gain: who each index belongs to.
json labels(const dmpc::CoupledModel<double>& m, bool outputs) {
  json l = json::array();
  for (dmpc::Index i = 0; i < m.subsystems(); ++i) {
    const dmpc::Index n = outputs ? m.outputs(i) : m.inputs(i);
    for (dmpc::Index k = 0; k < n; ++k)
      l.push_back((outputs ? "y" : "u") + std::to_string(i) + "." + std::to_string(k));
  }
  return l;
}

double plant_spectral_radius(const dmpc::CoupledModel<double>& m) {
  double rho = 0;
  for (dmpc::Index i = 0; i < m.subsystems(); ++i) {
    const Mat& A = m.subsystem(i).A;
    if (A.size() == 0) continue;
    rho = std::max(rho, Eigen::EigenSolver<Mat>(A, false).eigenvalues().cwiseAbs().maxCoeff());
  }
  return rho;
}

// The analysis' field names are the core's (subsystems[i].A, model, G): as JSON paths.
std::string config_path_of(const std::string& field) {
  if (field.rfind("subsystems", 0) == 0) return "model." + field;
  if (field == "G") return "model (its gain)";
  return field;
}

// The search's settings from the command line.
struct SearchArguments {
  std::string scheme;  // cmpc, dmpc, cpdmpc or all
  double margin = 0;
  std::optional<double> loss;
  std::string out;
  dmpc::Index max_prediction = 200;
  dmpc::Index max_evaluations = 2000;
  std::string trace_csv;  // --trace-csv: the trace as CSV (for a plot)
};

// One row per candidate: index, stage, Np, Nu, R scale, terminal cost (0 none, 1 riccati), the
// radius of each scheme (empty when not checked), certified (0/1), the measure (empty if none).
bool write_trace_csv(const std::string& path, const dmpc::TuningSearchResult<double>& r,
                     const std::vector<dmpc::Scheme>& schemes) {
  std::ofstream f(path, std::ios::binary);
  f << "index,stage,np,nu,r_scale,terminal_cost";
  for (auto s : schemes) f << "," << dmpc::to_string(s) << "_radius";
  f << ",certified,performance\n" << std::setprecision(10);
  for (size_t k = 0; k < r.trace.size(); ++k) {
    const auto& c = r.trace[k];
    f << k << "," << c.stage << "," << c.prediction << "," << c.control << "," << c.r_scale << ","
      << (c.terminal_cost == dmpc::TerminalCost::Riccati ? 1 : 0);
    for (const auto& v : c.verdicts) {
      f << ",";
      if (v.checked && std::isfinite(v.spectral_radius)) f << v.spectral_radius;
    }
    f << "," << (c.certified ? 1 : 0) << ",";
    if (c.performance) f << *c.performance;
    f << "\n";
  }
  f.close();
  return static_cast<bool>(f);
}

std::string terminal_name(dmpc::TerminalCost t) {
  return t == dmpc::TerminalCost::Riccati ? "riccati" : "none";
}

json candidate_json(const dmpc::TuningCandidate<double>& c) {
  json j;
  j["stage"] = c.stage;
  j["prediction_horizon"] = c.prediction;
  j["control_horizon"] = c.control;
  j["r_scale"] = c.r_scale;
  j["beta"] = c.beta;
  j["terminal_cost"] = terminal_name(c.terminal_cost);
  json v = json::object();
  for (const auto& s : c.verdicts) {
    if (!s.checked) {
      v[dmpc::to_string(s.scheme)] = "not checked";
      continue;
    }
    json sj{{"spectral_radius",
             std::isfinite(s.spectral_radius) ? json(s.spectral_radius) : json("not built")},
            {"converged", s.converged},
            {"certified", s.certified}};
    if (s.mean_square_radius) sj["mean_square_radius"] = *s.mean_square_radius;
    v[dmpc::to_string(s.scheme)] = std::move(sj);
  }
  j["certificates"] = std::move(v);
  j["certified"] = c.certified;
  j["performance"] = c.performance ? json(*c.performance) : json(nullptr);
  return j;
}

std::string verdict_cell(const dmpc::SchemeVerdict<double>& v) {
  if (!v.checked) return "-";
  if (!std::isfinite(v.spectral_radius)) return "not built";
  return number(v.spectral_radius, 5) + (v.certified ? "" : "!");
}

// "TUNED.json" -> "TUNED.report.json".
std::string report_path_of(const std::string& out) {
  const std::string ext = ".json";
  if (out.size() > ext.size() && out.compare(out.size() - ext.size(), ext.size(), ext) == 0)
    return out.substr(0, out.size() - ext.size()) + ".report.json";
  return out + ".report.json";
}

// The model without its measured disturbances (every F with 0 columns), all else unchanged.
dmpc::CoupledModel<double> without_disturbances(const dmpc::CoupledModel<double>& model) {
  std::vector<dmpc::Subsystem<double>> subs;
  subs.reserve(static_cast<std::size_t>(model.subsystems()));
  for (dmpc::Index i = 0; i < model.subsystems(); ++i) {
    dmpc::Subsystem<double> s = model.subsystem(i);
    s.F.resize(s.A.rows(), 0);
    subs.push_back(std::move(s));
  }
  return dmpc::make_model(std::move(subs), model.sample_time());
}

int run_search(const dmpc::io::Config<double>& config, const std::string& config_path,
               const SearchArguments& a, const dmpc::io::ReadLimits& limits) {
  dmpc::TuningSearchSpec<double> spec;
  if (a.scheme == "all")
    spec.schemes = {dmpc::Scheme::Centralized, dmpc::Scheme::Distributed,
                    dmpc::Scheme::PlanningSet};
  else
    spec.schemes = {dmpc::parse_scheme(a.scheme, "--scheme")};
  spec.margin = a.margin;
  spec.loss = a.loss;
  spec.max_prediction = a.max_prediction;
  spec.max_evaluations = a.max_evaluations;
  // Nu: the configuration's, then 1, 2 and twice the configuration's (each once, <= Np_max).
  const dmpc::Index nu0 = config.tuning.horizon.control;
  for (dmpc::Index nu : {nu0, dmpc::Index(1), dmpc::Index(2), 2 * nu0})
    if (nu <= spec.max_prediction &&
        std::find(spec.control_horizons.begin(), spec.control_horizons.end(), nu) ==
            spec.control_horizons.end())
      spec.control_horizons.push_back(nu);
  spec.limits = limits.work;
  dmpc::TuningSearchResult<double> r;
  // The performance measure steps the controllers without measured disturbances, which a
  // model with F refuses; the certificates do not depend on w. Such a model is searched
  // without F, i.e. its step responses are those with w = 0. TUNED.json keeps F.
  const bool disturbed = config.model.has_disturbances();
  std::optional<dmpc::CoupledModel<double>> stripped;
  if (disturbed) stripped = without_disturbances(config.model);
  const dmpc::CoupledModel<double>& searched = disturbed ? *stripped : config.model;
  const auto t0 = std::chrono::steady_clock::now();
  try {
    r = dmpc::search_tuning(searched, config.tuning, spec);
  } catch (const dmpc::InvalidArgument& e) {
    std::cerr << "dmpc-tune: the search cannot take these settings: " << e.field() << ": "
              << problem_of(e) << "\n";
    return kExitUsage;
  } catch (const std::exception& e) {
    std::cerr << "dmpc-tune: " << e.what() << "\n";
    return kExitFailure;
  }
  const double seconds =
      std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();

  json terminal_names = json::array();
  for (auto t : spec.terminal_costs) terminal_names.push_back(terminal_name(t));
  json report;
  report["config"] = config_path;
  report["schemes"] = json::array();
  for (auto s : spec.schemes) report["schemes"].push_back(dmpc::to_string(s));
  report["margin"] = spec.margin;
  report["required_spectral_radius"] = 1 - spec.margin;
  report["loss"] = spec.loss ? json(*spec.loss) : json(nullptr);
  report["search_space"] = {{"prediction_horizon", {spec.min_prediction, spec.max_prediction}},
                            {"control_horizon", spec.control_horizons},
                            {"r_scale", {spec.min_r_scale, spec.max_r_scale}},
                            {"beta", {spec.min_beta, spec.max_beta}},
                            {"terminal_cost", terminal_names},
                            {"max_evaluations", spec.max_evaluations}};
  report["performance_measure"] =
      "sum over the outputs j of the unconstrained linear closed loop's response to a unit "
      "reference step on output j from rest, over K = " +
      std::to_string(spec.performance_samples) +
      " samples, of sum_k e'Qe + du'R du (e = y - r; Q, R the configuration's own weights), the "
      "largest over the schemes (dmpc/analysis/tuning_search.hpp)" +
      std::string(disturbed ? "; the model's measured disturbances w held at 0" : "");
  report["start"] = dmpc::io::tuning_to_json(config.tuning);
  report["found"] = r.found;
  report["evaluations"] = r.evaluations;
  report["search_seconds"] = seconds;
  json best_radius = json::object();
  for (size_t k = 0; k < spec.schemes.size(); ++k)
    best_radius[dmpc::to_string(spec.schemes[k])] = r.scheme_checked[k] ? json(r.best_radius[k])
                                                                        : json("not checked");
  report["best_radius_per_scheme"] = best_radius;
  report["best_worst_radius"] = r.best_worst_radius;
  if (r.pairing_verdict) report["configured_pairing"] = dmpc::to_string(*r.pairing_verdict);
  json trace = json::array();
  for (const auto& c : r.trace) trace.push_back(candidate_json(c));
  report["trace"] = std::move(trace);

  std::ostream& os = std::cout;
  os << "dmpc-tune search: " << config_path << ", schemes " << a.scheme
     << ", spectral radius <= " << number(1 - spec.margin, 6);
  if (spec.loss) os << ", mean-square stable at loss " << number(*spec.loss);
  if (disturbed) os << ", performance with the measured disturbances at 0";
  os << "\n";
  os << std::setw(4) << "#" << std::setw(12) << "stage" << std::setw(6) << "Np" << std::setw(4)
     << "Nu" << std::setw(11) << "R scale" << std::setw(20) << "beta" << std::setw(9) << "P_N";
  for (auto s : spec.schemes) os << std::setw(11) << dmpc::to_string(s);
  os << std::setw(13) << "performance\n";
  for (size_t k = 0; k < r.trace.size(); ++k) {
    const auto& c = r.trace[k];
    std::string beta;
    for (double b : c.beta) beta += (beta.empty() ? "" : ",") + number(b, 3);
    os << std::setw(4) << k << std::setw(12) << c.stage << std::setw(6) << c.prediction
       << std::setw(4) << c.control << std::setw(11) << number(c.r_scale, 4) << std::setw(20)
       << beta << std::setw(9) << terminal_name(c.terminal_cost);
    for (const auto& v : c.verdicts) os << std::setw(11) << verdict_cell(v);
    os << std::setw(12) << (c.performance ? number(*c.performance, 6) : "-") << "\n";
  }
  os << "(radius! = not certified, - = not checked: an earlier scheme failed first)\n";
  os << r.trace.size() << " candidates, " << r.evaluations << " certificates, "
     << number(seconds, 3) << " s\n";

  const std::string report_path = report_path_of(a.out);
  if (!a.trace_csv.empty() && !write_trace_csv(a.trace_csv, r, spec.schemes)) {
    std::cerr << "dmpc-tune: cannot write '" << a.trace_csv << "'\n";
    return kExitFailure;
  }
  if (!r.found) {
    report["limit"] = r.limit;
    os << "NO CERTIFIED TUNING: best spectral radius";
    for (size_t k = 0; k < spec.schemes.size(); ++k)
      os << " " << dmpc::to_string(spec.schemes[k]) << " "
         << (r.scheme_checked[k] ? number(r.best_radius[k], 6) : "not checked");
    os << "\n" << r.limit << "\n";
    if (!write_file(report_path, json_text(report))) {
      std::cerr << "dmpc-tune: cannot write '" << report_path << "'\n";
      return kExitFailure;
    }
    os << "wrote " << report_path << " (no " << a.out << ")\n";
    return kExitNotCertified;
  }

  // TUNED.json: the same model with the tuning found; read back and certified again.
  const std::string description = "Written by dmpc-tune --scheme " + a.scheme + " --margin " +
                                  number(spec.margin) + " from " + config_path +
                                  (config.description.empty() ? "" : ": " + config.description);
  // The configuration as read (model, bounds, solver settings, estimator) with the tuning found.
  dmpc::io::Config<double> tuned_config = config;
  tuned_config.tuning = r.tuning;
  tuned_config.description = description;
  const nlohmann::json tuned = dmpc::io::config_to_json(tuned_config);
  if (!write_file(a.out, tuned.dump(2) + "\n")) {
    std::cerr << "dmpc-tune: cannot write '" << a.out << "'\n";
    return kExitFailure;
  }
  json best = candidate_json(*r.best);
  best["tuning"] = dmpc::io::tuning_to_json(r.tuning);
  json reread = json::object();
  bool agree = true;
  try {
    const auto back = dmpc::io::load_config(a.out, limits);
    for (const auto& v : r.best->verdicts) {
      dmpc::ControllerOptions<double> options;
      options.limits = limits.work;
      const auto rep =
          dmpc::check_stability(*dmpc::make_controller(back.model, back.tuning, v.scheme, options));
      reread[dmpc::to_string(v.scheme)] = rep.spectral_radius;
      agree = agree && rep.spectral_radius == v.spectral_radius;
    }
  } catch (const std::exception& e) {
    std::cerr << "dmpc-tune: reading back '" << a.out << "': " << e.what() << "\n";
    return kExitFailure;
  }
  best["spectral_radius_from_output_file"] = reread;
  report["best"] = std::move(best);
  report["output"] = a.out;
  if (!write_file(report_path, json_text(report))) {
    std::cerr << "dmpc-tune: cannot write '" << report_path << "'\n";
    return kExitFailure;
  }
  os << "best: Np " << r.best->prediction << ", Nu " << r.best->control << ", R scale "
     << number(r.best->r_scale, 6) << ", beta";
  for (double b : r.best->beta) os << " " << number(b, 4);
  os << ", terminal cost " << terminal_name(r.best->terminal_cost) << "; certificates";
  for (const auto& v : r.best->verdicts)
    os << " " << dmpc::to_string(v.scheme) << " " << number(v.spectral_radius, 6);
  os << "; performance " << number(*r.best->performance, 6) << "\n";
  os << "wrote " << a.out << " and " << report_path << "\n";
  if (!agree) {
    std::cerr << "dmpc-tune: the certificate of '" << a.out
              << "' as read back differs from the search's\n";
    return kExitFailure;
  }
  return 0;
}

}  // namespace

int main(int argc, char** argv) {
  CLI::App app{
      "Tuning assistant (issue 15). --pairing-report: the relative gain array at steady state "
      "and at the closed-loop bandwidth, the Niederlinski index and, for every pairing of input "
      "blocks to subsystems, whether it passes the steady-state conditions for decentralised "
      "integral control, for a model and tuning read from a JSON file (docs/config_format.md; "
      "docs/tuning.md).",
      "dmpc-tune"};
  std::string config_path;
  std::string output_path;
  bool pairing_report = false;
  std::optional<double> frequency;
  app.add_option("config,-c,--config", config_path, "The JSON configuration file")->required();
  app.add_flag("--pairing-report", pairing_report,
               "Print the pairing analysis as a table (and with --out write it as JSON)");
  app.add_option("--out", output_path,
                 "--pairing-report: write the report as JSON to this file. --scheme: the tuned "
                 "configuration (required), with the report beside it (NAME.report.json)");
  SearchArguments search;
  app.add_option("--scheme", search.scheme,
                 "Search a tuning certified for this scheme (cmpc, dmpc, cpdmpc) or all three")
      ->check(CLI::IsMember({"cmpc", "dmpc", "cpdmpc", "all"}));
  app.add_option("--margin", search.margin,
                 "--scheme: require spectral radius <= 1 - margin, margin in [0, 1)")
      ->check(CLI::Range(0.0, 0.999999))
      ->capture_default_str();
  app.add_option("--loss", search.loss,
                 "--scheme: also require DMPC and CP-DMPC mean-square stable at this message "
                 "loss probability on every link (analysis/loss.hpp)")
      ->check(CLI::Range(0.0, 1.0));
  app.add_option("--max-np", search.max_prediction, "--scheme: the longest Np searched")
      ->check(CLI::PositiveNumber)
      ->capture_default_str();
  app.add_option("--trace-csv", search.trace_csv,
                 "--scheme: also write the trace as CSV (examples/plots/tuning.gp plots it)");
  app.add_option("--max-evaluations", search.max_evaluations,
                 "--scheme: the most certificates computed")
      ->check(CLI::PositiveNumber)
      ->capture_default_str();
  app.add_option("--frequency", frequency,
                 "The frequency of the second RGA, in rad per time unit of the model's "
                 "sample_time (rad per sample when the file gives none); default: the closed-loop "
                 "bandwidth -ln(rho) of the configured CMPC, or the plant's slowest mode when "
                 "that loop is not stable")
      ->check(CLI::PositiveNumber);
  dmpc::io::ReadLimits limits;
  app.add_option("--max-bytes", limits.max_bytes, "Largest configuration file, in bytes")
      ->capture_default_str();
  app.add_option("--max-horizon", limits.work.max_horizon, "Largest prediction horizon")
      ->check(CLI::PositiveNumber)
      ->capture_default_str();
  app.footer(
      "Exit status: 0 success, 1 bad command line, 2 bad configuration, 3 other failure, 4 the "
      "search (--scheme) found no certified tuning.");
  try {
    app.parse(argc, argv);
  } catch (const CLI::ParseError& e) {
    return app.exit(e) == 0 ? 0 : kExitUsage;  // --help exits 0
  }
  const bool searching = !search.scheme.empty();
  if (!pairing_report && !searching) {
    std::cerr << "dmpc-tune: nothing to do: give --pairing-report or --scheme (see --help)\n";
    return kExitUsage;
  }
  if (pairing_report && searching) {
    std::cerr << "dmpc-tune: --pairing-report and --scheme are two modes: give one\n";
    return kExitUsage;
  }
  if (searching && output_path.empty()) {
    std::cerr << "dmpc-tune: --scheme needs --out TUNED.json\n";
    return kExitUsage;
  }
  if (!searching && search.loss) {
    std::cerr << "dmpc-tune: --loss belongs to --scheme\n";
    return kExitUsage;
  }

  dmpc::io::Config<double> config;
  try {
    config = dmpc::io::load_config(config_path, limits);
  } catch (const dmpc::InvalidArgument& e) {
    std::cerr << "dmpc-tune: invalid configuration: " << e.field() << ": " << problem_of(e) << "\n";
    return kExitBadConfig;
  }
  if (searching) {
    search.out = output_path;
    return run_search(config, config_path, search, limits);
  }
  const dmpc::CoupledModel<double>& model = config.model;
  const double ts = config.sample_time ? *config.sample_time : 1.0;
  const std::string unit = config.sample_time ? "rad per time unit of sample_time" : "rad/sample";

  json out;
  out["config"] = config_path;
  if (!config.description.empty()) out["description"] = config.description;
  out["model"] = dmpc::io::model_summary_to_json(config);
  out["tuning"] = dmpc::io::tuning_to_json(config.tuning);
  json certificates = json::object();
  double cmpc_rho = -1;
  try {
    for (const char* name : {"cmpc", "dmpc", "cpdmpc"}) {
      dmpc::ControllerOptions<double> options;
      options.limits = limits.work;
      const auto controller = dmpc::make_controller(model, config.tuning,
                                                    dmpc::parse_scheme(name, "scheme"), options);
      const auto report = dmpc::check_stability(*controller);
      certificates[name] = {{"spectral_radius", report.spectral_radius}, {"stable", report.stable}};
      if (std::string(name) == "cmpc" && report.converged) cmpc_rho = report.spectral_radius;
    }
  } catch (const std::exception& e) {
    std::cerr << "dmpc-tune: " << e.what() << "\n";
    return kExitFailure;
  }

  // The frequency of the second RGA, in rad/sample, and where it came from.
  json fj;
  double theta = 0;
  if (frequency) {
    theta = *frequency * ts;
    fj["source"] = "--frequency";
    fj["definition"] = config.sample_time
                           ? "given on the command line, in rad per time unit of sample_time"
                           : "given on the command line, in rad/sample (the file has no "
                             "sample_time)";
  } else if (cmpc_rho > 0 && cmpc_rho < 1) {
    theta = dmpc::closed_loop_bandwidth(cmpc_rho);
    fj["source"] = "cmpc_closed_loop";
    fj["definition"] =
        "-ln(rho) rad/sample, rho the spectral radius of the configured CMPC's closed loop: the "
        "inverse of its dominant time constant in samples";
  } else {
    const double rho_a = plant_spectral_radius(model);
    if (!(rho_a > 0 && rho_a < 1)) {
      std::cerr << "dmpc-tune: the configured CMPC is not stable (spectral radius "
                << number(cmpc_rho) << ") and the plant has no stable slowest mode (spectral "
                << "radius " << number(rho_a) << "): give --frequency\n";
      return kExitUsage;
    }
    theta = std::min(kPi, -std::log(rho_a));
    fj["source"] = "open_loop_plant";
    fj["definition"] =
        "the configured CMPC is not stable (spectral radius " + number(cmpc_rho) +
        "), so it has no bandwidth: -ln(rho_A) rad/sample instead, rho_A the spectral radius of "
        "the plant's A (its slowest mode)";
  }
  if (!(theta > 0 && theta <= kPi)) {
    std::cerr << "dmpc-tune: --frequency " << number(*frequency) << " is " << number(theta)
              << " rad/sample, must be in (0, pi]\n";
    return kExitUsage;
  }
  fj["rad_per_sample"] = theta;
  if (config.sample_time) fj["rad_per_time_unit"] = theta / ts;

  dmpc::PairingReport<double> r;
  try {
    r = dmpc::analyze_pairings(model, theta);
  } catch (const dmpc::InvalidArgument& e) {
    std::cerr << "dmpc-tune: the pairing analysis cannot take this configuration: "
              << config_path_of(e.field()) << ": " << problem_of(e) << "\n";
    return kExitBadConfig;
  }

  out["frequency"] = std::move(fj);
  out["plant"] = {{"spectral_radius", r.plant_spectral_radius}, {"stable", r.plant_stable}};
  out["rows"] = labels(model, true);
  out["columns"] = labels(model, false);
  out["steady_state_gain"] = dmpc::io::matrix_to_json(r.steady_state_gain);
  out["rga"] = dmpc::io::matrix_to_json(r.rga);
  out["rga_magnitude_at_frequency"] = dmpc::io::matrix_to_json(r.rga_magnitude_at_frequency);
  json candidates = json::array();
  for (const auto& c : r.candidates) {
    json cj;
    cj["pairing"] = pairing_label(c.input_block);
    cj["input_block"] = c.input_block;
    cj["configured"] = c.configured;
    if (c.verdict == dmpc::PairingVerdict::PairedGainSingular)
      cj["niederlinski"] = nullptr;
    else
      cj["niederlinski"] = c.niederlinski;
    cj["scalar_blocks"] = c.scalar_blocks;
    cj["rga_number"] = c.rga_number;
    cj["rga_number_at_frequency"] = c.rga_number_at_frequency;
    cj["verdict"] = dmpc::to_string(c.verdict);
    cj["explanation"] = c.explanation;
    json blocks = json::array();
    for (const auto& b : c.blocks) {
      json bj{{"subsystem", b.subsystem},
              {"input_block", b.input_block},
              {"relative_gain", b.relative_gain},
              {"relative_gain_magnitude_at_frequency", b.relative_gain_magnitude_at_frequency},
              {"gain", dmpc::io::matrix_to_json(b.gain)}};
      if (b.gain.size() > 1)
        bj["block_relative_gain"] = dmpc::io::matrix_to_json(b.block_relative_gain);
      blocks.push_back(std::move(bj));
    }
    cj["blocks"] = std::move(blocks);
    candidates.push_back(std::move(cj));
  }
  out["candidates"] = std::move(candidates);
  out["certificates"] = certificates;
  out["conditions"] =
      "For a stable plant under decentralised control with integral action in every loop: "
      "NI < 0 means unstable (or unstable once a loop is detuned or opened) for every tuning, "
      "so NI > 0 is necessary (Niederlinski; Grosdidier, Morari & Holt 1985); a negative paired "
      "relative gain means no integrity, so positive paired gains are necessary too; for a 2x2 "
      "with scalar blocks NI > 0 is also sufficient. They do not judge controllers that exchange "
      "plans (DMPC, CP-DMPC) or CMPC: the certificates do.";

  // The table.
  std::ostream& os = std::cout;
  os << "dmpc-tune pairing report: " << config_path << "\n";
  os << "plant: " << model.subsystems() << " subsystems, spectral radius of A "
     << number(r.plant_spectral_radius, 6) << (r.plant_stable ? " (stable)" : " (NOT stable)")
     << "\n";
  os << "frequency: " << number(theta) << " rad/sample";
  if (config.sample_time) os << " = " << number(theta / ts) << " " << unit;
  os << " (" << out["frequency"]["source"].get<std::string>() << ")\n";
  print_matrix(os, "steady-state gain G(1) (rows y by subsystem, columns u by owner):",
               r.steady_state_gain);
  print_matrix(os, "RGA at steady state:", r.rga);
  print_matrix(os, "|RGA| at the frequency:", r.rga_magnitude_at_frequency);
  os << std::left << std::setw(24) << "pairing" << std::setw(6) << "conf" << std::right
     << std::setw(12) << "NI" << std::setw(22) << "paired lambda(1)" << std::setw(22)
     << "|lambda(jw)|" << std::setw(10) << "RGA no." << std::setw(12) << "RGA no.(w)"
     << "  verdict\n";
  for (const auto& c : r.candidates) {
    std::string l, lw;
    for (const auto& b : c.blocks) {
      l += (l.empty() ? "" : ", ") + number(b.relative_gain, 4);
      lw += (lw.empty() ? "" : ", ") + number(b.relative_gain_magnitude_at_frequency, 4);
    }
    os << std::left << std::setw(24) << pairing_label(c.input_block) << std::setw(6)
       << (c.configured ? "yes" : "") << std::right << std::setw(12)
       << (c.verdict == dmpc::PairingVerdict::PairedGainSingular ? "-" : number(c.niederlinski))
       << std::setw(22) << l << std::setw(22) << lw << std::setw(10) << number(c.rga_number, 4)
       << std::setw(12) << number(c.rga_number_at_frequency, 4) << "  "
       << dmpc::to_string(c.verdict) << "\n";
  }
  for (const auto& c : r.candidates)
    os << "  " << pairing_label(c.input_block) << ": " << c.explanation << "\n";
  os << "certificates of the configured tuning (Theorem 6, spectral radius):";
  for (const auto& item : certificates.items())
    os << " " << item.key() << " " << number(item.value()["spectral_radius"].get<double>(), 6)
       << (item.value()["stable"].get<bool>() ? " stable" : " UNSTABLE") << ";";
  os << "\n" << std::flush;
  if (!std::cout) {
    std::cerr << "dmpc-tune: cannot write to standard output\n";
    return kExitFailure;
  }

  if (!output_path.empty() && !write_file(output_path, json_text(out))) {
    std::cerr << "dmpc-tune: cannot write '" << output_path << "'\n";
    return kExitFailure;
  }
  return 0;
}
