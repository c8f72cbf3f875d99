// dmpc-stability: reads a model and a tuning from JSON (docs/config_format.md) and prints,
// as JSON, the stability verdict of each requested controller: the spectral radius of its
// unconstrained closed loop (Theorem 6, eqs. 25-27; conventions section 4) and, with
// --sensitivity, its derivatives with respect to beta_i and the R scale
// (docs/stability_sensitivity.md); with --failures, each local controller dead in turn with
// its input held (docs/faults.md); with --loss, the mean-square check under message loss
// (with --delay, every message that many samples late).
//
// Exit status: 0 success, 1 bad command line, 2 bad configuration (the message on stderr
// names the JSON path of the offending field), 3 any other failure (e.g. writing the output).
#include <dmpc/analysis/loss.hpp>
#include <dmpc/analysis/sensitivity.hpp>
#include <dmpc/analysis/stability.hpp>
#include <dmpc/io/config.hpp>

#include <CLI/CLI.hpp>

#include <algorithm>
#include <cmath>
#include <exception>
#include <fstream>
#include <iostream>
#include <optional>
#include <sstream>
#include <string>
#include <vector>

#include "tool_common.hpp"

namespace {

using dmpc::tools::kExitBadConfig;
using dmpc::tools::kExitFailure;
using dmpc::tools::kExitUsage;
using dmpc::tools::problem_of;

// The "sensitivity" entry of one controller (docs/stability_sensitivity.md).
nlohmann::json sensitivity_to_json(const dmpc::CertificateSensitivity<double>& s) {
  nlohmann::json j;
  j["method"] = dmpc::sensitivity_method();
  j["differentiable"] = s.differentiable;
  j["d_rho_d_beta"] = s.d_rho_d_beta ? nlohmann::json(*s.d_rho_d_beta) : nlohmann::json(nullptr);
  j["d_rho_d_r_scale"] = s.d_rho_d_r_scale ? nlohmann::json(*s.d_rho_d_r_scale)
                                           : nlohmann::json(nullptr);
  j["spectral_radius"] = s.spectral_radius;
  j["dominant_eigenvalue"] = {s.dominant_eigenvalue.real(), s.dominant_eigenvalue.imag()};
  j["conjugate_pair"] = s.conjugate_pair;
  j["modulus_gap"] = s.modulus_gap;
  j["condition_number"] = std::isfinite(s.condition_number) ? nlohmann::json(s.condition_number)
                                                            : nlohmann::json(nullptr);
  if (!s.note.empty()) j["note"] = s.note;
  return j;
}

}  // namespace

int main(int argc, char** argv) {
  CLI::App app{
      "Prints, as JSON, the stability verdict (spectral radius of the unconstrained "
      "closed loop) of CMPC, DMPC and CP-DMPC for a model and tuning read from a JSON "
      "file (format: docs/config_format.md).",
      "dmpc-stability"};
  std::string config_path;
  std::string output_path;
  std::vector<std::string> controllers{"cmpc", "dmpc", "cpdmpc"};
  bool eigenvalues = false;
  app.add_option("config,-c,--config", config_path, "The JSON configuration file")->required();
  app.add_option("--controllers", controllers, "Comma-separated controllers to check")
      ->delimiter(',')
      ->check(CLI::IsMember({"cmpc", "dmpc", "cpdmpc"}))
      ->capture_default_str();
  app.add_flag("--eigenvalues", eigenvalues,
               "Include the closed-loop eigenvalues as [re, im], by decreasing modulus");
  app.add_option("-o,--output", output_path, "Write the JSON to this file instead of stdout");
  bool sensitivity = false;
  dmpc::SensitivityOptions sensitivity_options;
  app.add_flag("--sensitivity", sensitivity,
               "Also report d rho / d beta_i (CP-DMPC) and d rho / d(R scale) by first-order "
               "eigenvalue perturbation (dense)");
  app.add_option("--sensitivity-max-dimension", sensitivity_options.max_dimension,
                 "Largest closed loop the dense sensitivity computation handles")
      ->check(CLI::PositiveNumber)
      ->capture_default_str();
  bool failures = false;
  app.add_flag("--failures", failures,
               "Also check DMPC and CP-DMPC with each local controller dead and its input held "
               "(\"failure_modes\"; one eigenvalue problem per subsystem)");
  std::optional<double> loss;
  auto* loss_option =
      app.add_option("--loss", loss,
                     "Also check DMPC and CP-DMPC for mean-square stability when every link "
                     "loses each message with this probability, and report max_loss")
          ->check(CLI::Range(0.0, 1.0));
  dmpc::LossOptions loss_options;
  app.add_option("--delay", loss_options.delay,
                 "With --loss: every message arrives this many samples late (age delay + 1)")
      ->check(CLI::Range(dmpc::Index(0), dmpc::LossOptions::kMaxDelay))
      ->needs(loss_option)
      ->capture_default_str();
  // What a configuration may ask for (it may come from anyone): checked before the work.
  dmpc::io::ReadLimits limits;
  app.add_option("--max-bytes", limits.max_bytes, "Largest configuration file, in bytes")
      ->capture_default_str();
  app.add_option("--max-depth", limits.max_depth, "Deepest nesting of JSON objects and arrays")
      ->check(CLI::PositiveNumber)
      ->capture_default_str();
  app.add_option("--max-horizon", limits.work.max_horizon, "Largest prediction horizon")
      ->check(CLI::PositiveNumber)
      ->capture_default_str();
  app.add_option("--max-elements", limits.work.max_elements,
                 "Most numbers one controller's build may hold (estimated)")
      ->check(CLI::PositiveNumber)
      ->capture_default_str();
  app.add_option("--max-flops", limits.work.max_flops,
                 "Most floating-point operations of one controller's build (estimated)")
      ->check(CLI::PositiveNumber)
      ->capture_default_str();
  app.footer("Exit status: 0 success, 1 bad command line, 2 bad configuration, 3 other failure.");
  try {
    app.parse(argc, argv);
  } catch (const CLI::ParseError& e) {
    return app.exit(e) == 0 ? 0 : kExitUsage;  // --help exits 0
  }

  dmpc::io::Config<double> config;
  try {
    config = dmpc::io::load_config(config_path, limits);
  } catch (const dmpc::InvalidArgument& e) {
    std::cerr << "dmpc-stability: invalid configuration: " << e.field() << ": " << problem_of(e)
              << "\n";
    return kExitBadConfig;
  }

  // Each controller once, in the order asked.
  std::vector<std::string> names;
  for (const auto& c : controllers)
    if (std::find(names.begin(), names.end(), c) == names.end()) names.push_back(c);

  nlohmann::json out;
  out["model"] = dmpc::io::model_summary_to_json(config);
  out["tuning"] = dmpc::io::tuning_to_json(config.tuning);
  out["solver"] = dmpc::io::solver_to_json(config.solver);
  if (!config.description.empty()) out["description"] = config.description;
  nlohmann::json checks = nlohmann::json::object();
  try {
    for (const auto& name : names) {
      // The controllers are built with the file's bounds and solver settings (they are
      // checked while building); the verdict is the unconstrained loop's (conventions 4).
      dmpc::ControllerOptions<double> options;
      options.solver = config.solver;
      options.limits = limits.work;
      const auto controller = dmpc::make_controller(config.model, config.tuning,
                                                    dmpc::parse_scheme(name, "--controllers"),
                                                    options);
      nlohmann::json j = dmpc::io::stability_to_json(dmpc::check_stability(*controller),
                                                     eigenvalues);
      j["numbers_sent_per_sample"] = controller->numbers_sent_per_sample();
      if (sensitivity) {
        sensitivity_options.limits = limits.work;
        j["sensitivity"] = sensitivity_to_json(dmpc::certificate_sensitivity(
            config.model, config.tuning, controller->scheme(), sensitivity_options));
      }
      if (failures && name != "cmpc")
        j["failure_modes"] =
            dmpc::io::failure_modes_to_json(dmpc::check_failure_modes(*controller));
      if (loss && name != "cmpc") {
        j["mean_square"] = dmpc::io::mean_square_to_json(
            dmpc::check_mean_square<double>(*controller, *loss, loss_options),
            dmpc::max_loss(*controller, loss_options), false);
      }
      if (!config.estimators.empty()) {
        // The certificate of the loop with the configuration's filters (one per subsystem;
        // CMPC is fed their stacked estimates, docs/config_format.md "estimator").
        std::vector<dmpc::LocalEstimator<double>> est;
        for (dmpc::Index i = 0; i < config.model.subsystems(); ++i)
          est.push_back(dmpc::LocalEstimator<double>::make(
              config.model, i, config.estimators[static_cast<size_t>(i)]));
        nlohmann::json w = dmpc::io::stability_to_json(dmpc::check_stability(*controller, est),
                                                       eigenvalues);
        w["estimation_error_radius"] = dmpc::estimation_error_radius(est);
        // Under loss: the loop with the filters (they read the applied inputs, so the loss
        // leaves their errors alone; docs/faults.md).
        if (loss && name != "cmpc")
          w["mean_square"] = dmpc::io::mean_square_to_json(
              dmpc::check_mean_square<double>(*controller, est, *loss, loss_options),
              dmpc::max_loss(*controller, est, loss_options), true);
        j["with_estimators"] = std::move(w);
      }
      checks[name] = std::move(j);
    }
  } catch (const std::exception& e) {
    std::cerr << "dmpc-stability: " << e.what() << "\n";
    return kExitFailure;
  }
  out["controllers"] = std::move(checks);

  const std::string text = dmpc::tools::json_text(out);
  if (output_path.empty()) {
    std::cout << text << std::flush;
    if (!std::cout) {
      std::cerr << "dmpc-stability: cannot write to standard output\n";
      return kExitFailure;
    }
  } else if (!dmpc::tools::write_file(output_path, text)) {
    std::cerr << "dmpc-stability: cannot write '" << output_path << "'\n";
    return kExitFailure;
  }
  return 0;
}
