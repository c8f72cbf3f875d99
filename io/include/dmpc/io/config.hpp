// Reading a coupled model and a tuning from JSON (docs/config_format.md), and writing
// stability reports as JSON. Part of the separate target dmpc::io (needs nlohmann-json).
#pragma once

#include <dmpc/analysis/loss.hpp>
#include <dmpc/analysis/stability.hpp>
#include <dmpc/control/options.hpp>
#include <dmpc/control/tuning.hpp>
#include <dmpc/estimation/estimator.hpp>
#include <dmpc/model/subsystem.hpp>

#include <nlohmann/json.hpp>

#include <cstddef>
#include <optional>
#include <ostream>
#include <string>
#include <vector>

/// The JSON model-and-tuning format of dmpc-stability (docs/config_format.md; target dmpc::io).
namespace dmpc::io {

/// How the model in a config was given. The model in Config is always discrete-time.
enum class TimeDomain {
  Discrete,    ///< matrices used as written
  Continuous,  ///< matrices discretised with dmpc::discretize_zoh over "sample_time"
};
/// "discrete" or "continuous".
const char* to_string(TimeDomain t);

/// A parsed, validated configuration.
template <typename Scalar>
struct Config {
  CoupledModel<Scalar> model;  ///< discrete-time (after ZOH when the file is continuous-time)
  Tuning<Scalar> tuning;       ///< validated against `model` for every scheme
  /// Whether the file gave a continuous-time model (discretised here) or a discrete one.
  TimeDomain time = TimeDomain::Discrete;
  /// The file's "sample_time", required (the discrete model carries it: model.sample_time()).
  std::optional<Scalar> sample_time;
  std::string description;  ///< the optional top-level "description"
  /// The optional "estimator" section: one filter per subsystem (measured outputs, W, V, the
  /// disturbance model), each checked by building it (LocalEstimator::make). Empty: no section.
  std::vector<EstimatorSettings<Scalar>> estimators;
  /// The optional top-level "solver" section (how constrained steps are solved), checked by
  /// dmpc::validate(SolverOptions). A field the file omits keeps SolverOptions<Scalar>'s
  /// default (so a float configuration's tolerance defaults to float's, 1e-5).
  SolverOptions<Scalar> solver;
};

/// Limits on what reading a configuration may cost, checked before the work they bound (a
/// configuration may come from an untrusted source). Every one can be raised.
struct ReadLimits {
  std::size_t max_bytes = std::size_t(64) << 20;  ///< the text: 64 MiB
  std::size_t max_depth = 32;  ///< nesting of objects and arrays (a valid file needs 5)
  WorkLimits work;             ///< what each scheme's controllers may cost (check_work)
};

/// Builds a Config from a parsed JSON document. Every malformed or invalid input throws
/// dmpc::InvalidArgument whose field() is the JSON path of the offending node, e.g.
/// "model.subsystems[1].A[0][2]", "model.subsystems[0].B.1", "model.subsystems[0].A.1" (a
/// state coupling block, when A is given as an object of blocks), "tuning.weights[0].R",
/// "tuning.bounds[1].u_max[0]", "tuning.fallbacks[0].rate[0]", "solver.tolerance",
/// "estimator.subsystems[0].W", "estimator.disturbance", "model.subsystems[0].F" (a measured
/// disturbance matrix whose rows are not the subsystem's states);
/// "config" for the document as a whole. A tuning whose controllers would exceed
/// `limits.work` (check_work, for each of the three schemes) fails with field "tuning".
/// `Scalar` is double (the default) or float: a float configuration is read from the same
/// numbers, each rounded to the nearest float; a number that overflows a float, or a nonzero
/// number that rounds to 0 in a float, fails naming its path. Defined (instantiated) for
/// double and float only.
template <typename Scalar = double>
Config<Scalar> parse_config(const nlohmann::json& document, const ReadLimits& limits = {});

/// Parses JSON text, then as parse_config. Also rejects duplicate object keys (which the
/// JSON parser would otherwise resolve silently) and numbers that overflow a double, naming
/// their JSON path; syntax errors throw with field "config", the parser's message and the
/// byte position. `source` names the text in messages (a file name, say). A text longer than
/// limits.max_bytes or nested deeper than limits.max_depth fails with field "config" or the
/// path of the level that is too deep, in time linear in the text. `Scalar`: as parse_config.
template <typename Scalar = double>
Config<Scalar> parse_config_text(const std::string& text, const std::string& source = "<text>",
                                 const ReadLimits& limits = {});

/// Reads and parses a file; an unreadable file throws with field "config", naming the path.
/// `Scalar`: as parse_config.
template <typename Scalar = double>
Config<Scalar> load_config(const std::string& path, const ReadLimits& limits = {});

/// {"spectral_radius", "stable", "closed_loop_size"} and, if asked,
/// "eigenvalues": [[re, im], ...] sorted by decreasing modulus (as in the report).
nlohmann::json stability_to_json(const StabilityReport<double>& report, bool eigenvalues);

/// A matrix as the format writes it: an array of rows.
nlohmann::json matrix_to_json(const Matrix<double>& M);

/// JSON with two-space indentation, but an array of scalars on one line, so that a matrix
/// prints one row per line and an eigenvalue as [re, im] (the tools' output). `indent`: the
/// column the value starts at.
void write_json(std::ostream& os, const nlohmann::json& j, int indent = 0);

/// The single-failure modes (check_failure_modes): an array with one {"dead",
/// "spectral_radius" (the survivors' loop), "dead_plant_radius", "stable", "converged"} per
/// mode.
nlohmann::json failure_modes_to_json(const FailureReport<double>& report);

/// The check under message loss (check_mean_square, max_loss): {"loss", "spectral_radius",
/// "mean_spectral_radius", "stable", "max_loss", "method", "modes", "dimension"}, plus
/// "confidence_interval" for a Monte Carlo estimate, "estimation_error_radius" for the
/// check with estimators and "delay" (samples) for a check with a fixed delay.
nlohmann::json mean_square_to_json(const MeanSquareReport<double>& report,
                                   const MaxLossReport<double>& max_loss, bool with_estimators);

/// The sizes of the model: {"time", "sample_time" (if any), "subsystems", "states", "inputs",
/// "outputs" (one entry per subsystem, physical model), "coupled_from" (for each i, the j != i
/// whose input or state acts on i)}, plus "disturbances" (n_w,i per subsystem) for a model
/// with measured disturbances.
nlohmann::json model_summary_to_json(const Config<double>& config);

/// The tuning in the input format, fully expanded (matrices, one beta per subsystem, the
/// enum defaults, "constraint_handling"; "bounds" and "fallbacks" when not empty;
/// "state_message" when it is not the default, trajectory), so that
/// parse_config accepts it back as the same tuning, bit for bit (the JSON numbers are written
/// with the shortest text that reads back as the same double; an infinite bound is null).
/// Scalar: double or float.
template <typename Scalar>
nlohmann::json tuning_to_json(const Tuning<Scalar>& tuning);

/// The "solver" section: {"max_iterations", "tolerance", "box_solver"}, every field written.
template <typename Scalar>
nlohmann::json solver_to_json(const SolverOptions<Scalar>& solver);

/// A whole configuration in the input format, which parse_config reads back as the same model
/// and tuning: "description" (when not empty), the model as discrete-time matrices (A, B by
/// owner of the input, C per subsystem; A a plain matrix without state coupling, else the
/// object of blocks keyed by the subsystem whose state acts; "sample_time": the argument, else
/// the model's; "F" only for a subsystem with a measured disturbance) and the tuning by
/// tuning_to_json, plus "state_message" (even the default) when the model is coupled through
/// its states. No "solver" section: a reader takes the defaults.
/// What four_tank --write-config writes.
nlohmann::json config_to_json(const CoupledModel<double>& model, const Tuning<double>& tuning,
                              std::optional<double> sample_time = std::nullopt,
                              const std::string& description = "");

/// The whole Config in the input format, which parse_config<Scalar> reads back as the same
/// Config (the model as its discrete-time matrices, "time" always "discrete"): as the
/// overload above plus "solver" (solver_to_json) and, when there are filters, "estimator".
/// A filter with a disturbance model the format cannot hold (DisturbanceKind::Custom) throws
/// InvalidArgument naming "estimator.disturbance". What dmpc-tune --out writes.
template <typename Scalar>
nlohmann::json config_to_json(const Config<Scalar>& config);

}  // namespace dmpc::io
