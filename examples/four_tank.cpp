// four_tank: the paper's section 5.1 (Figures 6-9). CMPC, traditional DMPC and CP-DMPC control
// the NONLINEAR four-tank plant (eq. 29, integrated by CVODE) through the linear subsystem
// models of eqs. (30)-(34), ZOH-discretised at Ts = 5 s, with the rig's pump limits as hard
// input bounds. Writes one CSV per controller and summary.json (docs/four_tank.md).
//
// Units: times in s at this program's boundary (the plant module converts to hours inside the
// ODE, conventions section 6), levels in m, flows in m^3/h. The controllers work in deviation
// variables x = h - h0, u = q - q0 (eq. 30), in subsystem order (states x1, x3 | x2, x4; input
// of subsystem i = the pump it owns under --pairing).
//
// Exit status: 0 success, 1 bad command line, 3 a closed-loop run failed (integration error or
// an exception from a controller) or the output could not be written.
#include <dmpc/dmpc.hpp>
#include <dmpc/plants/four_tank.hpp>  // the plant and its closed-loop driver
#ifdef DMPC_FOUR_TANK_HAVE_IO
#include <dmpc/io/config.hpp>  // --write-config: the configuration format and its reader
#endif

#include <CLI/CLI.hpp>
#include <nlohmann/json.hpp>

#include <algorithm>
#include <chrono>
#include <cmath>
#include <cstdint>
#include <exception>
#include <filesystem>
#include <fstream>
#include <iomanip>
#include <iostream>
#include <limits>
#include <regex>
#include <sstream>
#include <string>
#include <vector>

namespace {

namespace pl = dmpc::plants::four_tank;
using Vec = dmpc::Vector<double>;
using Mat = dmpc::Matrix<double>;
using json = nlohmann::ordered_json;  // summary.json keeps the order written

constexpr int kExitUsage = 1;
constexpr int kExitFailure = 3;
constexpr double kTs = 5.0;  // sampling time [s], paper section 5.1.2

struct Settings {
  std::string pairing = "qa-to-1";
  int np = 15;
  int nu = 4;
  double beta = 0.1;
  double q = 1.0;
  double r = 0.01;
  std::string terminal_cost = "none";
  std::string constraints = "qp";
  std::string box_solver = "active_set";  // dmpc::to_string(dmpc::BoxSolver)
  std::vector<std::string> controllers{"cmpc", "dmpc", "cpdmpc"};
  bool stability_only = false;
  double message_loss = -1;  // < 0: no mean-square check under message loss
  std::string loss_curve;
  bool preview = false;
  double duration_s = 6000.0;
  std::string out = "four_tank_out";
  std::string write_config;  // --write-config FILE: the linear model and tuning as a config
  std::string tuning_from;   // --tuning-from FILE: Np, Nu, Q, R, beta, terminal cost from a config
  // Output feedback (docs/estimation.md).
  std::string measure = "states";
  std::string neighbour_inputs = "applied";  // the filters' neighbour inputs: applied, messages
  double noise_std = 0.0;
  std::uint64_t noise_seed = 1;
  std::string pump_loss;  // "qa:0.1@2000": q_a delivers 10 % less from t = 2000 s
  std::string disturbance_model = "input";
  double kalman_w = 1e-4;   // process noise std of each level per sample [m]
  double kalman_wd = 1e-3;  // random-walk std of each disturbance state per sample
  double kalman_v = 0.0;  // measurement noise std the filter assumes [m]; 0: --noise-std or 0.1 mm
  pl::PumpLoss loss{};    // parsed from pump_loss

  bool output_feedback() const { return measure == "levels" || noise_std > 0 || loss.fraction > 0; }
  double filter_v() const { return kalman_v > 0 ? kalman_v : (noise_std > 0 ? noise_std : 1e-4); }
};

// The mean-square check under loss p (analysis/loss.hpp) and the largest loss it survives.
// The check under message loss, of the controllers' loop or (est not empty) of the loop with
// the filters.
json mean_square_json(const dmpc::Controller<double>& c, double p,
                      const std::vector<dmpc::LocalEstimator<double>>& est) {
  const auto ms = est.empty() ? dmpc::check_mean_square<double>(c, p)
                              : dmpc::check_mean_square<double>(c, est, p);
  const auto ml = est.empty() ? dmpc::max_loss(c) : dmpc::max_loss(c, est);
  json j{{"loss", p},
         {"spectral_radius", ms.spectral_radius},
         {"mean_spectral_radius", ms.mean_spectral_radius},
         {"stable", ms.stable},
         {"max_loss", ml.max_loss},
         {"method", dmpc::to_string(ms.method)}};
  if (ms.method == dmpc::LossMethod::MonteCarlo)
    j["confidence_interval"] = {ms.confidence_low, ms.confidence_high};
  if (!est.empty()) j["estimation_error_radius"] = ms.estimation_error_radius;
  std::cout << (est.empty() ? "  mean-square" : ", with estimators") << " at loss " << p << ": "
            << ms.spectral_radius << (ms.stable ? " stable" : " UNSTABLE") << ", max_loss "
            << ml.max_loss;
  return j;
}

void write_loss_curve(const std::string& path, const dmpc::CoupledModel<double>& model,
                      const dmpc::Tuning<double>& tuning) {
  const dmpc::DistributedMpc<double> dmpc_c(model, tuning, dmpc::Scheme::Distributed);
  const dmpc::DistributedMpc<double> cp_c(model, tuning, dmpc::Scheme::PlanningSet);
  std::ofstream f(path);
  f << "loss,dmpc_ms_radius,dmpc_mean_radius,cpdmpc_ms_radius,cpdmpc_mean_radius\n";
  f << std::setprecision(10);
  dmpc::LossOptions o;
  o.tolerance = 1e-8;  // a curve for a figure: radii to 1e-8
  for (int k = 0; k <= 50; ++k) {
    const double p = k / 50.0;
    const auto a = dmpc::check_mean_square<double>(dmpc_c, p, o);
    const auto b = dmpc::check_mean_square<double>(cp_c, p, o);
    f << p << ',' << a.spectral_radius << ',' << a.mean_spectral_radius << ',' << b.spectral_radius
      << ',' << b.mean_spectral_radius << '\n';
  }
  if (!f) throw std::runtime_error("cannot write " + path);
}

// "qa:F@T" or "qb:F@T": pump q_a (q_b) delivers the fraction F less from t = T s.
bool parse_pump_loss(const std::string& text, pl::PumpLoss& loss) {
  static const std::regex re(
      R"(^(qa|qb):([0-9]*\.?[0-9]+(?:[eE][-+]?[0-9]+)?)@([0-9]*\.?[0-9]+(?:[eE][-+]?[0-9]+)?)$)");
  std::smatch m;
  if (!std::regex_match(text, m, re)) return false;
  loss.pump = m[1] == "qa" ? 0 : 1;
  loss.fraction = std::stod(m[2]);
  loss.from_s = std::stod(m[3]);
  return loss.fraction >= 0.0 && loss.fraction < 1.0;
}

// The estimators for a controller: local filters (DMPC, CP-DMPC) or a centralized one (CMPC),
// every output (h1, h2) measured, W = diag(w^2 I, wd^2 I), V = v^2 I.
std::vector<dmpc::LocalEstimator<double>> make_estimators(const Settings& s,
                                                          const dmpc::CoupledModel<double>& model,
                                                          dmpc::Scheme scheme) {
  dmpc::DisturbanceKind kind = dmpc::DisturbanceKind::None;
  if (s.disturbance_model == "output") kind = dmpc::DisturbanceKind::Output;
  if (s.disturbance_model == "input") kind = dmpc::DisturbanceKind::Input;
  auto settings = [&](Eigen::Index nx, Eigen::Index ny, Eigen::Index nu) {
    dmpc::EstimatorSettings<double> e;
    e.disturbance.kind = kind;
    const Eigen::Index nd = kind == dmpc::DisturbanceKind::Output  ? ny
                            : kind == dmpc::DisturbanceKind::Input ? nu
                                                                   : 0;
    e.W = Mat::Identity(nx + nd, nx + nd) * (s.kalman_w * s.kalman_w);
    e.W.bottomRightCorner(nd, nd) = Mat::Identity(nd, nd) * (s.kalman_wd * s.kalman_wd);
    e.V = Mat::Identity(ny, ny) * (s.filter_v() * s.filter_v());
    return e;
  };
  std::vector<dmpc::LocalEstimator<double>> est;
  if (scheme == dmpc::Scheme::Centralized) {
    est.push_back(dmpc::LocalEstimator<double>::centralized(
        model, settings(model.total_states(), model.total_outputs(), model.total_inputs()),
        "--disturbance-model"));
  } else {
    for (Eigen::Index i = 0; i < model.subsystems(); ++i)
      est.push_back(dmpc::LocalEstimator<double>::make(
          model, i, settings(model.states(i), model.outputs(i), model.inputs(i)),
          "--disturbance-model"));
  }
  return est;
}

pl::Pairing parse_pairing(const std::string& s) {
  return s == "qb-to-1" ? pl::Pairing::QbToSubsystem1 : pl::Pairing::QaToSubsystem1;
}

pl::TuningOptions tuning_options(const Settings& s, const pl::FourTankLimits& lim) {
  pl::TuningOptions t;
  t.pairing = parse_pairing(s.pairing);
  t.np = s.np;
  t.nu = s.nu;
  t.q = s.q;
  t.r = s.r;
  t.beta = s.beta;
  t.terminal_cost = s.terminal_cost == "riccati" ? dmpc::TerminalCost::Riccati
                                                 : dmpc::TerminalCost::None;
  t.pump_limits = s.constraints != "none";
  t.constraint_handling = s.constraints == "saturate" ? dmpc::ConstraintHandling::Saturate
                                                      : dmpc::ConstraintHandling::Exact;
  t.limits = lim;
  return t;
}

dmpc::ControllerOptions<double> controller_options(const Settings& s) {
  dmpc::ControllerOptions<double> o;
  for (auto solver :
       {dmpc::BoxSolver::ActiveSet, dmpc::BoxSolver::FastGradient, dmpc::BoxSolver::DualActiveSet})
    if (s.box_solver == dmpc::to_string(solver)) o.solver.box_solver = solver;
  return o;
}

const dmpc::StepStatus kStatuses[] = {
    dmpc::StepStatus::Unconstrained,  dmpc::StepStatus::Solved,
    dmpc::StepStatus::SoftViolated,   dmpc::StepStatus::Saturated,
    dmpc::StepStatus::IterationLimit, dmpc::StepStatus::Infeasible};

// The shared four-tank closed loop (plants/four_tank), with a progress line on stderr.
pl::ClosedLoopResult run_closed_loop(dmpc::Controller<double>& c, const pl::FourTankParameters& p,
                                     const pl::FourTankLimits& lim, pl::Pairing pairing,
                                     long samples, bool preview, const std::string& label,
                                     const Settings& settings,
                                     const std::vector<dmpc::LocalEstimator<double>>& est) {
  pl::ClosedLoopOptions o;
  o.estimators = est;
  o.neighbour_inputs_from_messages = settings.neighbour_inputs == "messages";
  o.noise_std_m = settings.noise_std;
  o.noise_seed = settings.noise_seed;
  o.pump_loss = settings.loss;
  o.parameters = p;
  o.simulator.limits = lim;
  o.pairing = pairing;
  o.Ts_seconds = kTs;
  o.samples = samples;
  o.preview = preview;
  const long progress_every = std::max(1L, samples / 20);
  o.on_sample = [&](const pl::ClosedLoopSample& s, const dmpc::Controller<double>&) {
    if ((s.k + 1) % progress_every == 0 || s.k + 1 == samples)
      std::cerr << "\r  " << std::left << std::setw(7) << label << std::right
                << " t = " << std::setw(5) << static_cast<long>(kTs * static_cast<double>(s.k + 1))
                << " / " << static_cast<long>(kTs * static_cast<double>(samples)) << " s"
                << std::flush;
  };
  pl::ClosedLoopResult res = pl::run_closed_loop(c, o);
  std::cerr << "\n";
  return res;
}

double percentile(std::vector<double> v, double p) {  // nearest rank
  if (v.empty()) return std::numeric_limits<double>::quiet_NaN();
  std::sort(v.begin(), v.end());
  const auto rank = static_cast<size_t>(std::ceil(p * static_cast<double>(v.size())));
  return v[std::min(v.size(), std::max<size_t>(rank, 1)) - 1];
}

json levels_json(const pl::Levels& h) { return json::array({h(0), h(1), h(2), h(3)}); }

json json_number(double v) { return std::isfinite(v) ? json(v) : json(nullptr); }

void write_csv(const std::string& path, const pl::ClosedLoopResult& res, bool feedback) {
  std::ofstream f(path, std::ios::binary);
  f << "t_s,h1_m,h2_m,h3_m,h4_m,qa_m3h,qb_m3h,r1_m,r2_m,dqa_m3h,dqb_m3h,solve_time_us,numbers_"
       "sent";
  const Eigen::Index nd = res.samples.empty() ? 0 : res.samples.front().d_hat.size();
  if (feedback) {
    // Output feedback: what was measured, what the controller was given, the estimation error
    // h - h^, the disturbance estimates and the flows the pumps delivered.
    f << ",y1_m,y2_m,h1_hat_m,h2_hat_m,h3_hat_m,h4_hat_m,err1_m,err2_m,err3_m,err4_m";
    for (Eigen::Index q = 0; q < nd; ++q) f << ",d" << q + 1;
    f << ",qa_delivered_m3h,qb_delivered_m3h";
  }
  f << "\n";
  f << std::setprecision(10);
  for (const pl::ClosedLoopSample& w : res.samples) {
    f << w.t_seconds << ',' << w.h_m(0) << ',' << w.h_m(1) << ',' << w.h_m(2) << ',' << w.h_m(3)
      << ',' << w.q_m3_per_h(0) << ',' << w.q_m3_per_h(1) << ',' << w.r_m(0) << ',' << w.r_m(1)
      << ',' << w.dq_m3_per_h(0) << ',' << w.dq_m3_per_h(1) << ',';
    if (std::isfinite(w.step_us)) f << w.step_us;  // empty on the last row: no step there
    f << ',' << w.numbers_sent;
    if (feedback) {
      f << ',' << w.y_m(0) << ',' << w.y_m(1);
      for (int i = 0; i < 4; ++i) f << ',' << w.h_hat_m(i);
      for (int i = 0; i < 4; ++i) f << ',' << w.h_m(i) - w.h_hat_m(i);
      for (Eigen::Index q = 0; q < nd; ++q) f << ',' << (q < w.d_hat.size() ? w.d_hat(q) : 0.0);
      f << ',' << w.q_delivered_m3_per_h(0) << ',' << w.q_delivered_m3_per_h(1);
    }
    f << '\n';
  }
  f.close();
  if (!f) throw std::runtime_error("cannot write '" + path + "'");
}

// Performance of a run against the set-points at the sampling instants k = 1..K (the initial
// state k = 0 is the operating point and excluded; the driver computes IAE and ISE so). Each
// sample weighs Ts = 5 s.
void add_performance(json& j, const pl::ClosedLoopResult& res) {
  std::vector<double> step_us;  // the K steps (the last record has none)
  for (const auto& w : res.samples)
    if (std::isfinite(w.step_us)) step_us.push_back(w.step_us);
  j["iae"] = json_number(res.iae);
  j["ise"] = json_number(res.ise);
  j["max_bound_violation"] = res.max_bound_violation;
  j["flow_violation_steps"] = res.flow_violation_steps;
  j["level_limit_violation_steps"] = res.level_violation_steps;
  j["solve_time_us"] = {{"median", json_number(percentile(step_us, 0.5))},
                        {"p99", json_number(percentile(step_us, 0.99))},
                        {"max", json_number(percentile(step_us, 1.0))}};
  j["final_levels"] = levels_json(res.samples.back().h_m);
  j["final_time_s"] = res.samples.back().t_seconds;
  // Error h - r at the end of each set-point phase that the run reaches (the set-point at a
  // boundary is still the one of the phase that ends there).
  json phases = json::array();
  for (double t_end : {1000.0, 3000.0, 6000.0}) {
    const auto k = static_cast<size_t>(std::llround(t_end / kTs));
    if (k >= res.samples.size()) break;
    const pl::ClosedLoopSample& w = res.samples[k];
    phases.push_back(
        {{"t_s", w.t_seconds}, {"e1_m", w.h_m(0) - w.r_m(0)}, {"e2_m", w.h_m(1) - w.r_m(1)}});
  }
  j["phase_end_errors"] = std::move(phases);
  json counts = json::object();
  for (auto s : kStatuses) counts[dmpc::to_string(s)] = res.status_count(s);
  j["status_counts"] = std::move(counts);
  j["completed"] = res.completed;
  if (!res.completed) j["error"] = res.error;
}

// Output feedback: the mean error over the last 100 s of each set-point phase, the estimation
// error and the final disturbance estimate.
void add_feedback_performance(json& j, const pl::ClosedLoopResult& res) {
  json phases = json::array();
  for (double t_end : {1000.0, 3000.0, 6000.0}) {
    const auto k_end = static_cast<size_t>(std::llround(t_end / kTs));
    if (k_end >= res.samples.size()) break;
    const auto n = static_cast<size_t>(std::llround(100.0 / kTs));  // t in (t_end - 100, t_end]
    double e1 = 0, e2 = 0;
    for (size_t k = k_end + 1 - n; k <= k_end; ++k) {
      e1 += res.samples[k].h_m(0) - res.samples[k].r_m(0);
      e2 += res.samples[k].h_m(1) - res.samples[k].r_m(1);
    }
    phases.push_back({{"t_s", res.samples[k_end].t_seconds},
                      {"mean_e1_m", e1 / static_cast<double>(n)},
                      {"mean_e2_m", e2 / static_cast<double>(n)}});
  }
  j["phase_end_mean_errors"] = std::move(phases);
  Eigen::Vector4d sq = Eigen::Vector4d::Zero(), mx = Eigen::Vector4d::Zero();
  for (const auto& w : res.samples) {
    const Eigen::Vector4d e = w.h_m - w.h_hat_m;
    sq += e.cwiseProduct(e);
    mx = mx.cwiseMax(e.cwiseAbs());
  }
  sq /= static_cast<double>(res.samples.size());
  j["estimation_error_rms_m"] = levels_json(sq.cwiseSqrt());
  j["estimation_error_max_m"] = levels_json(mx);
  json d = json::array();
  const auto& last = res.samples.back();
  for (Eigen::Index q = 0; q < last.d_hat.size(); ++q) d.push_back(last.d_hat(q));
  j["final_disturbance_estimate"] = std::move(d);
}

json scenario_json(const Settings& s, const pl::FourTankParameters& params,
                   const pl::OperatingPoint& op, const pl::FourTankLimits& lim, long samples) {
  json j;
  j["plant"] = "four-tank, paper section 5.1: nonlinear eq. (29) integrated by CVODE";
  j["model"] = "linearised eqs. (30)-(34) at the operating point, ZOH at ts_s, deviation variables";
  j["pairing"] = s.pairing;
  j["pairing_meaning"] = s.pairing == "qb-to-1"
                             ? "subsystem 1 (tanks 1,3; output h1) owns q_b, subsystem 2 owns q_a"
                             : "subsystem 1 (tanks 1,3; output h1) owns q_a, subsystem 2 owns q_b";
  j["ts_s"] = kTs;
  j["duration_s"] = kTs * static_cast<double>(samples);
  j["samples"] = samples;
  j["np"] = s.np;
  j["nu"] = s.nu;
  j["q_weight"] = s.q;  // Q_i of (11a), per step, on h_i - r_i [1/m^2]
  j["r_weight"] = s.r;  // R_i of (11a), per step, on the move [1/(m^3/h)^2]
  j["beta"] = s.beta;
  j["terminal_cost"] = s.terminal_cost;
  j["constraints"] = s.constraints;
  j["box_solver"] = s.box_solver;
  j["preview"] = s.preview;
  j["controllers"] = s.controllers;
  j["operating_point"] = {{"h_m", levels_json(op.h)}, {"q_m3_per_h", {op.q(0), op.q(1)}}};
  // The model's right-half-plane zero bounds how fast any loop rejects a disturbance
  // (docs/estimation.md): s0, its time constant, and the per-sample rate exp(-s0 Ts).
  if (const auto s0_per_h = pl::nonminimum_phase_zero_per_hour(params)) {
    const double s0 = *s0_per_h / 3600.0;
    j["nonminimum_phase_zero"] = {{"s0_per_s", s0},
                                  {"time_constant_s", 1.0 / s0},
                                  {"mirrored_rate_per_sample", std::exp(-s0 * kTs)}};
  }
  j["pump_limits_m3_per_h"] = {{"q_a", {lim.q_min, lim.qa_max}}, {"q_b", {lim.q_min, lim.qb_max}}};
  j["level_limits_m"] = {{"tanks12", {lim.level_min, lim.level_max_tanks12}},
                         {"tanks34", {lim.level_min, lim.level_max_tanks34}}};
  j["setpoints_m"] = json::array({{{"from_s", 0}, {"to_s", 1000}, {"r1", 0.65}, {"r2", 0.65}},
                                  {{"from_s", 1000}, {"to_s", 3000}, {"r1", 0.30}, {"r2", 0.30}},
                                  {{"from_s", 3000}, {"to_s", 6000}, {"r1", 0.50}, {"r2", 0.75}}});
  j["units"] = {{"q_weight", "1/m^2 (per step)"},
                {"r_weight", "1/(m^3/h)^2 (per step)"},
                {"iae", "m*s"},
                {"ise", "m^2*s"},
                {"max_bound_violation", "m^3/h"},
                {"solve_time_us",
                 "microseconds, std::chrono::steady_clock around Controller::step"},
                {"final_levels", "m (h1, h2, h3, h4)"},
                {"phase_end_errors", "m (h - r at the sampling instant)"},
                {"status_counts",
                 "local problems per status over the run (CMPC 1, DMPC/CP-DMPC 2 per sample)"},
                {"spectral_radius", "- (unconstrained linear closed loop, check_stability)"}};
  if (s.output_feedback()) {
    json m;
    m["measure"] = s.measure;
    if (s.neighbour_inputs != "applied") m["neighbour_inputs"] = s.neighbour_inputs;
    m["measured"] = s.measure == "levels" ? json::array({"h1", "h2"})
                                          : json::array({"h1", "h2", "h3", "h4"});
    m["noise_std_m"] = s.noise_std;
    m["noise_seed"] = s.noise_seed;
    m["pump_loss"] = s.loss.fraction > 0 ? json{{"pump", s.loss.pump == 0 ? "q_a" : "q_b"},
                                                {"fraction", s.loss.fraction},
                                                {"from_s", s.loss.from_s}}
                                         : json(nullptr);
    if (s.measure == "levels") {
      m["estimators"] = "local Kalman filters (dmpc, cpdmpc), one centralized (cmpc)";
      m["disturbance_model"] = s.disturbance_model;
      m["kalman_w_state_m"] = s.kalman_w;
      m["kalman_w_disturbance"] = s.kalman_wd;
      m["kalman_v_m"] = s.filter_v();
    }
    j["output_feedback"] = std::move(m);
  }
  return j;
}

#ifdef DMPC_FOUR_TANK_HAVE_IO
// --write-config: the controllers' linear model (eqs. 30-34, ZOH at Ts, subsystem order) and the
// tuning as a configuration (docs/config_format.md), then the round trip: the file is read back
// with dmpc::io::load_config and every controller's certificate from it is compared with the one
// from the model in memory. The pump bounds are written too ("tuning.bounds", in the
// controllers' input variables; the certificate is of the unconstrained loop, which they do not
// change). Returns false when the certificates differ.
bool write_config_file(const std::string& path, const Settings& s,
                       const dmpc::CoupledModel<double>& model,
                       const dmpc::Tuning<double>& tuning) {
  const std::string description =
      "Four-tank (paper section 5.1), written by four_tank --write-config: the controllers' "
      "linear model, eqs. (30)-(34) linearised at the operating point, ZOH at Ts = 5 s (the "
      "sample_time label is in seconds), deviation variables x = h - h0 [m], u = q - q0 [m^3/h], "
      "states (x1, x3 | x2, x4), outputs (h1 | h2); pairing " +
      s.pairing + " (" +
      (s.pairing == "qb-to-1" ? "subsystem 0 (tanks 1, 3) owns q_b, subsystem 1 owns q_a"
                              : "subsystem 0 (tanks 1, 3) owns q_a, subsystem 1 owns q_b") +
      "). Tuning Np " + std::to_string(s.np) + ", Nu " + std::to_string(s.nu) + ", Q " +
      json(s.q).dump() + ", R " + json(s.r).dump() + ", beta " + json(s.beta).dump() +
      ", terminal cost " + s.terminal_cost +
      "; tuning.bounds (unless --constraints none): the pump limits as bounds on u.";
  const nlohmann::json config = dmpc::io::config_to_json(model, tuning, kTs, description);
  {
    std::ofstream f(path, std::ios::binary);
    f << config.dump(2) << "\n";
    f.close();
    if (!f) throw std::runtime_error("cannot write '" + path + "'");
  }
  const auto loaded = dmpc::io::load_config(path);
  bool same = true;
  std::cout << "wrote " << path << "; certificate from memory / from the file:\n";
  for (const char* name : {"cmpc", "dmpc", "cpdmpc"}) {
    const dmpc::Scheme scheme = dmpc::parse_scheme(name, "scheme");
    const double a =
        dmpc::check_stability(*dmpc::make_controller(model, tuning, scheme)).spectral_radius;
    const double b =
        dmpc::check_stability(*dmpc::make_controller(loaded.model, loaded.tuning, scheme))
            .spectral_radius;
    const bool ok = std::abs(a - b) <= 1e-12 * std::max(1.0, std::abs(a));
    same = same && ok;
    std::cout << std::left << std::setw(7) << name << std::right << " " << std::setprecision(12)
              << a << " / " << b << (ok ? "  same" : "  DIFFERENT") << std::defaultfloat << "\n";
  }
  return same;
}
#endif
}  // namespace

int main(int argc, char** argv) {
  Settings s;
  CLI::App app{
      "Four-tank reproduction (paper section 5.1, Figures 6-9): CMPC, DMPC and CP-DMPC "
      "on the nonlinear plant (CVODE) with the pump limits as hard bounds. Writes "
      "<controller>.csv and summary.json into --out.",
      "four_tank"};
  app.add_option("--pairing", s.pairing, "Pump owned by subsystem 1 (tanks 1, 3; output h1)")
      ->check(CLI::IsMember({"qa-to-1", "qb-to-1"}))
      ->capture_default_str();
  app.add_option("--np", s.np, "Prediction horizon Np [samples]")
      ->check(CLI::Range(1, 1000))
      ->capture_default_str();
  app.add_option("--nu", s.nu, "Control horizon Nu [samples], <= Np")
      ->check(CLI::Range(1, 1000))
      ->capture_default_str();
  app.add_option("--beta", s.beta, "CP-DMPC planning-set parameter (eq. 13)")
      ->capture_default_str();
  app.add_option("--q", s.q, "Output weight Q_i (per step, m^-2)")
      ->check(CLI::NonNegativeNumber)
      ->capture_default_str();
  app.add_option("--r", s.r, "Move weight R_i (per step, (m^3/h)^-2)")
      ->check(CLI::PositiveNumber)
      ->capture_default_str();
  app.add_option("--terminal-cost", s.terminal_cost, "Terminal cost on x(k+Np)")
      ->check(CLI::IsMember({"none", "riccati"}))
      ->capture_default_str();
  app.add_option("--constraints", s.constraints,
                 "Pump limits: qp = exact constrained problem, saturate = clip the unconstrained "
                 "move (not a constrained MPC), none = unconstrained")
      ->check(CLI::IsMember({"qp", "saturate", "none"}))
      ->capture_default_str();
  app.add_option("--box-solver", s.box_solver,
                 "Solver of the box-constrained steps (--constraints qp): the exact warm-started "
                 "active set, the fast gradient method, or the dual active set (docs/solvers.md)")
      ->check(CLI::IsMember({"active_set", "fast_gradient", "dual_active_set"}))
      ->capture_default_str();
  app.add_option("--controllers", s.controllers, "Comma-separated controllers to run")
      ->delimiter(',')
      ->check(CLI::IsMember({"cmpc", "dmpc", "cpdmpc"}))
      ->capture_default_str();
  app.add_flag("--stability-only", s.stability_only,
               "Only the stability check (Theorem 6) of each controller; no simulation");
  app.add_option("--loss", s.message_loss,
                 "Also certify DMPC and CP-DMPC for mean-square stability when every link loses "
                 "each message with this probability (\"mean_square\" in summary.json, with "
                 "max_loss)")
      ->check(CLI::Range(0.0, 1.0));
  app.add_option("--loss-curve", s.loss_curve,
                 "Write the mean-square radius of DMPC and CP-DMPC for loss 0, 0.02, ..., 1 to "
                 "this CSV (docs/faults.md)");
  app.add_flag("--preview", s.preview,
               "Give the controllers the set-point schedule over the horizon (default: r(k+1) "
               "held constant)");
  app.add_option("--duration", s.duration_s, "Simulated time [s], a multiple of Ts = 5 s")
      ->check(CLI::PositiveNumber)
      ->capture_default_str();
  app.add_option("--out", s.out, "Output directory (created)")->capture_default_str();
  app.add_option("--write-config", s.write_config,
                 "Write the linear model and the tuning as a configuration file "
                 "(docs/config_format.md), check that it reads back to the same certificates, "
                 "and exit (no simulation)");
  app.add_option("--tuning-from", s.tuning_from,
                 "Take Np, Nu, Q, R, beta per subsystem, the terminal cost and the CP-DMPC "
                 "options from this configuration (e.g. dmpc-tune --out); its model must have "
                 "the four-tank's sizes. Overrides --np, --nu, --q, --r, --beta, --terminal-cost");
  app.add_option("--measure", s.measure,
                 "states: the controllers get the four levels; levels: only h1, h2 are measured "
                 "and Kalman filters estimate the state (docs/estimation.md)")
      ->check(CLI::IsMember({"states", "levels"}))
      ->capture_default_str();
  app.add_option("--neighbour-inputs", s.neighbour_inputs,
                 "With --measure levels, DMPC and CP-DMPC: the local filters take the "
                 "neighbours' inputs from the plant (applied) or rebuild them from the messages "
                 "received (messages: the first moves of the plans; CMPC's filter is central)")
      ->check(CLI::IsMember({"applied", "messages"}))
      ->capture_default_str();
  app.add_option("--noise-std", s.noise_std,
                 "Measurement noise std on every measured level [m] (white, Gaussian)")
      ->check(CLI::NonNegativeNumber)
      ->capture_default_str();
  app.add_option("--noise-seed", s.noise_seed, "Seed of the measurement noise")
      ->capture_default_str();
  app.add_option("--pump-loss", s.pump_loss,
                 "PUMP:F@T, PUMP qa or qb: the pump delivers the fraction F less from t = T s "
                 "(e.g. qa:0.1@2000)");
  app.add_option("--disturbance-model", s.disturbance_model,
                 "With --measure levels: the filters' offset-free disturbance model")
      ->check(CLI::IsMember({"output", "input", "none"}))
      ->capture_default_str();
  app.add_option("--kalman-w", s.kalman_w, "Filter: process noise std of each level [m/sample]")
      ->check(CLI::PositiveNumber)
      ->capture_default_str();
  app.add_option("--kalman-wd", s.kalman_wd,
                 "Filter: random-walk std of each disturbance state [per sample]")
      ->check(CLI::PositiveNumber)
      ->capture_default_str();
  app.add_option("--kalman-v", s.kalman_v,
                 "Filter: measurement noise std assumed [m]; 0: --noise-std, or 1e-4 without noise")
      ->check(CLI::NonNegativeNumber)
      ->capture_default_str();
  app.footer("Exit status: 0 success, 1 bad command line, 3 a run failed or output not written.");
  try {
    app.parse(argc, argv);
  } catch (const CLI::ParseError& e) {
    return app.exit(e) == 0 ? 0 : kExitUsage;
  }
  if (s.nu > s.np) {
    std::cerr << "four_tank: --nu (" << s.nu << ") must not exceed --np (" << s.np << ")\n";
    return kExitUsage;
  }
  const double ks = s.duration_s / kTs;
  const long samples = std::lround(ks);
  if (samples < 1 || std::abs(ks - static_cast<double>(samples)) > 1e-9) {
    std::cerr << "four_tank: --duration must be a positive multiple of Ts = 5 s\n";
    return kExitUsage;
  }
  if (!s.pump_loss.empty() && !parse_pump_loss(s.pump_loss, s.loss)) {
    std::cerr << "four_tank: --pump-loss must be qa:F@T or qb:F@T with 0 <= F < 1 (e.g. "
                 "qa:0.1@2000), is '"
              << s.pump_loss << "'\n";
    return kExitUsage;
  }
  std::vector<std::string> names;  // each controller once, in the order asked
  for (const auto& c : s.controllers)
    if (std::find(names.begin(), names.end(), c) == names.end()) names.push_back(c);
  s.controllers = names;

  const pl::FourTankParameters params;  // Table 2
  const pl::FourTankLimits limits;      // HD-MPC rig
  const pl::Pairing pairing = parse_pairing(s.pairing);
  int status = 0;
  json summary;
  try {
    const pl::OperatingPoint op = pl::operating_point(params);
    // Every controller uses the same two-subsystem model (eqs. 33-34); CMPC merges it.
    const auto model = pl::subsystem_model_zoh(params, pairing, kTs);
    auto tuning = pl::make_tuning(model, tuning_options(s, limits), params);
    if (!s.tuning_from.empty()) {
#ifdef DMPC_FOUR_TANK_HAVE_IO
      const auto from = dmpc::io::load_config(s.tuning_from);
      for (Eigen::Index i = 0; i < model.subsystems(); ++i)
        if (from.model.subsystems() != model.subsystems() ||
            from.model.states(i) != model.states(i) || from.model.inputs(i) != model.inputs(i) ||
            from.model.outputs(i) != model.outputs(i))
          throw std::runtime_error("--tuning-from " + s.tuning_from +
                                   ": its model does not have the four-tank's sizes (2 "
                                   "subsystems of 2 states, 1 input, 1 output)");
      // Only the horizons, weights and planning-set options are taken from the file: the pump
      // bounds and their handling stay the four-tank's (--constraints, --box-solver).
      tuning.horizon = from.tuning.horizon;
      tuning.weights = from.tuning.weights;
      tuning.beta = from.tuning.beta;
      tuning.terminal_cost = from.tuning.terminal_cost;
      tuning.interaction = from.tuning.interaction;
      tuning.move_penalty = from.tuning.move_penalty;
      std::cout << "tuning from " << s.tuning_from << ": Np " << tuning.horizon.prediction
                << ", Nu " << tuning.horizon.control << ", R " << tuning.weights[0].R(0, 0) << " | "
                << tuning.weights[1].R(0, 0) << ", beta " << tuning.beta[0] << " | "
                << tuning.beta[1] << ", terminal cost "
                << (tuning.terminal_cost == dmpc::TerminalCost::Riccati ? "riccati" : "none")
                << "\n";
#else
      std::cerr << "four_tank: --tuning-from needs dmpc::io (DMPC_BUILD_IO)\n";
      return kExitUsage;
#endif
    }
    if (!s.write_config.empty()) {
#ifdef DMPC_FOUR_TANK_HAVE_IO
      return write_config_file(s.write_config, s, model, tuning) ? 0 : kExitFailure;
#else
      std::cerr << "four_tank: --write-config needs dmpc::io (DMPC_BUILD_IO)\n";
      return kExitUsage;
#endif
    }
    std::filesystem::create_directories(s.out);
    summary["scenario"] = scenario_json(s, params, op, limits, samples);
    json controllers = json::object();
    for (const auto& name : names) {
      const dmpc::Scheme scheme = dmpc::parse_scheme(name, "--controllers");
      auto c = dmpc::make_controller(model, tuning, scheme, controller_options(s));
      const auto report = dmpc::check_stability(*c);
      std::vector<dmpc::LocalEstimator<double>> est;
      if (s.measure == "levels") est = make_estimators(s, model, scheme);
      json j;
      j["spectral_radius"] = report.spectral_radius;
      j["stable"] = report.stable;
      json top = json::array();
      for (Eigen::Index e = 0; e < std::min<Eigen::Index>(4, report.eigenvalues.size()); ++e)
        top.push_back({report.eigenvalues(e).real(), report.eigenvalues(e).imag()});
      j["largest_eigenvalues"] = std::move(top);
      j["numbers_sent_per_sample"] = c->numbers_sent_per_sample();
      std::cout << std::left << std::setw(7) << name << std::right << " spectral radius "
                << std::setprecision(6) << std::fixed << report.spectral_radius
                << (report.stable ? "  stable  " : "  UNSTABLE") << std::defaultfloat;
      if (s.message_loss >= 0 && name != "cmpc")
        j["mean_square"] = mean_square_json(*c, s.message_loss, {});
#ifdef DMPC_FOUR_TANK_HAVE_IO
      // Each controller dead in turn, its pump held (issue 13 part 4).
      if (name != "cmpc")
        j["failure_modes"] = dmpc::io::failure_modes_to_json(dmpc::check_failure_modes(*c));
#endif
      if (!est.empty()) {
        // The certificate of the loop with the estimators (check_stability with estimators).
        const auto with = dmpc::check_stability(*c, est);
        json cj;
        cj["spectral_radius"] = with.spectral_radius;
        cj["stable"] = with.stable;
        cj["estimation_error_radius"] = dmpc::estimation_error_radius(est);
        cj["dimension"] = with.dimension;
        std::cout << ", with estimators " << std::setprecision(6) << std::fixed
                  << with.spectral_radius << (with.stable ? "  stable" : "  UNSTABLE")
                  << std::defaultfloat;
        if (s.message_loss >= 0 && name != "cmpc")
          cj["mean_square"] = mean_square_json(*c, s.message_loss, est);
        j["certificate_with_estimators"] = std::move(cj);
      }
      if (!s.stability_only) {
        std::cout << std::endl;
        const pl::ClosedLoopResult res = run_closed_loop(*c, params, limits, pairing, samples,
                                                         s.preview, name, s, est);
        write_csv((std::filesystem::path(s.out) / (name + ".csv")).string(), res,
                  s.output_feedback());
        add_performance(j, res);
        if (s.output_feedback()) add_feedback_performance(j, res);
        if (!res.completed) {
          std::cerr << "four_tank: " << name << " failed " << res.error << "\n";
          status = kExitFailure;
        }
        std::cout << "        IAE " << std::setprecision(5) << j["iae"].dump()
                  << " m*s, median step " << std::setprecision(3)
                  << j["solve_time_us"]["median"].dump() << " us, sends "
                  << c->numbers_sent_per_sample() << " numbers/sample";
      }
      std::cout << "\n";
      controllers[name] = std::move(j);
    }
    summary["controllers"] = std::move(controllers);
    if (!s.loss_curve.empty()) write_loss_curve(s.loss_curve, model, tuning);
    const std::string path = (std::filesystem::path(s.out) / "summary.json").string();
    std::ofstream f(path, std::ios::binary);
    f << summary.dump(2) << "\n";
    f.close();
    if (!f) throw std::runtime_error("cannot write '" + path + "'");
  } catch (const std::exception& e) {
    std::cerr << "four_tank: " << e.what() << "\n";
    return kExitFailure;
  }
  return status;
}
