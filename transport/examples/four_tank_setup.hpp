// What four_tank_distributed.cpp builds on besides dmpc::zmq: its options and command line,
// the four-tank problem every process builds, and the launcher's report (the in-process run on
// the plant module's driver, the comparison with it, bytes per sample, drops against misses,
// the printed summary). The report is JSON (nlohmann), which is why it is the example's and
// not dmpc::zmq's.
#pragma once

#include <dmpc/plants/four_tank.hpp>
#include <dmpc/transport/local_launch.hpp>
#include <dmpc/transport/zmq_exchange.hpp>
#include <dmpc/transport/zmq_nodes.hpp>

#include <nlohmann/json.hpp>

#include <chrono>
#include <cstdint>
#include <string>
#include <vector>

namespace CLI {
class App;
}

namespace four_tank_example {

using json = nlohmann::json;
namespace pl = dmpc::plants::four_tank;

/// The tuning options every node and the in-process run share (set-up knowledge).
struct ProblemSettings {
  std::string pairing = "qa";  // pump of subsystem 1: qa or qb
  int np = 15;
  double r = 0.01;
  std::string terminal_cost = "none";
  // What the plant applies to a dead controller's pump, which the survivors then take as a
  // known input (issue 13, part 4): hold, safe (q0 at once) or ramp (to q0, a full pump range
  // in fallback_ramp_samples samples).
  std::string fallback = "hold";
  int fallback_ramp_samples = 40;
};

/// The command line (add_options has the help text of each).
struct Options {
  std::string role = "launcher", scheme = "both", bind, workdir, out, report;
  int id = 0, samples = 1200, base_port = 5600, deadline_ms = 200, move_deadline_ms = -1,
      plant_timeout_ms = 5000, handshake_timeout_ms = 10000, dead_after = 5, restart_after_ms = -1,
      timeout_s = 60;
  ProblemSettings problem;
  std::vector<std::string> endpoints, drop_kinds{"plan"}, die_at, inject, inject_keys;
  std::string curve_keys, curve_keygen;  // CURVE key directory; where --curve-keygen writes
  double drop = 0.0, delay_ms = 0.0, period_ms = 0.0;
  std::uint64_t seed = 1;
  std::int64_t die_at_sample = -1;
  // Soak (launcher): SIGKILL a controller at kill_first (-1: kill_every) and every kill_every
  // samples after (0: never), which one (-1: 0, 1, 0, ... in turn); resident memory of every
  // process every monitor_every samples (0: no monitor); the plant's progress file (node role
  // plant, set by the launcher).
  int kill_every = 0, kill_first = -1, kill_controller = -1, monitor_every = 0;
  std::string progress;
  bool subscribe_all = false, rejoin = false, quiet = false;
};
void add_options(CLI::App& app, Options& o);
/// What the launcher passes on to every node process of a run of `scheme`.
std::vector<std::string> node_args(const Options& o, const std::string& scheme);
/// Controller i's extra arguments (--die-at i:k becomes --die-at-sample k), N lists.
std::vector<std::vector<std::string>> controller_args(const Options& o, int N);
/// One scheme's run: its processes (name, exit code, signal, status) and what each wrote
/// ("nodes"), before the analysis.
json run_record(const std::string& scheme, int samples, const dmpc::LocalDeployment& plan,
                const dmpc::LaunchResult& launched);
struct Problem;

/// Throws InvalidArgument naming the option when the soak options (--kill-every,
/// --kill-first, --kill-controller, --monitor-every) do not fit together or with the others.
void validate_soak_options(const Options& o, int N);

/// The plant's current sample, shared with the launcher through a file holding one int64 at
/// offset 0 (pwrite, pread): the launcher places its kills and memory samples by sample, not by
/// wall time. The launcher creates it (-1), the plant opens it to write. Empty path: inert.
class ProgressFile {
 public:
  ProgressFile(const std::string& path, bool plant);
  ~ProgressFile();
  ProgressFile(const ProgressFile&) = delete;
  ProgressFile& operator=(const ProgressFile&) = delete;
  void write(std::int64_t k) const;
  std::int64_t read() const;  ///< -1 before the plant's first sample

 private:
  int fd_ = -1;
};

/// The launcher's soak monitor, called from launch_local_processes's on_poll: every
/// monitor_every samples of the plant it records each running process's VmRSS (and the
/// launcher's own), and at kill_first and every kill_every samples after it returns the
/// controller to SIGKILL.
class Monitor {
 public:
  Monitor(const Options& o, int N, const std::string& progress_path);
  std::vector<std::string> poll(const std::vector<dmpc::ProcessOutcome>& running);
  /// {"rss": [{"sample", "t_s", "kib": {name: KiB}}], "kills": [{"sample", "t_s", "process"}]}
  json record() const { return {{"rss", rss_}, {"kills", kills_}}; }

 private:
  int N_, kill_every_, kill_controller_, every_;
  ProgressFile progress_;
  std::int64_t next_rss_, next_kill_;
  int kills_done_ = 0;
  std::chrono::steady_clock::time_point t0_ = std::chrono::steady_clock::now();
  json rss_ = json::array(), kills_ = json::array();
};

/// The soak report of a monitored run (after analyse): memory per process, kills and
/// restarts, rounds that missed their deadline, tracking error per set-point phase and per
/// block between kills, the pumps against their bounds. docs/faults.md, "Soak".
json soak_analysis(const Problem& pb, const Options& o, const json& run);
void print_soak(const json& soak);
/// The RSS series as a table (sample, then one column per process, KiB; "-" when not
/// running) for gnuplot.
void write_rss_table(const json& soak, const std::string& path);

/// Every process of the run exited 0, except the controllers --die-at killed (kills_intended).
bool ended_as_intended(const json& run, bool kills_intended);

struct Problem {
  pl::FourTankParameters p;
  pl::Pairing pairing = pl::Pairing::QaToSubsystem1;
  dmpc::Scheme scheme = dmpc::Scheme::PlanningSet;
  double Ts = 5.0;
  dmpc::CoupledModel<double> model;
  dmpc::Tuning<double> tuning;
  pl::OperatingPoint op;
  int N = 0;

  Problem(const ProblemSettings& s, const std::string& scheme_name);
  // Deviation state in subsystem order (x1, x3 | x2, x4), as the plant header defines it.
  Eigen::Vector4d state(const Eigen::Vector4d& h) const { return pl::controller_state(op, h); }
  // Output reference of sample k: r(k+1) (conventions section 6), as a deviation.
  Eigen::Vector2d reference(std::int64_t k) const {
    return pl::controller_reference(op, static_cast<double>(k + 1) * Ts);
  }
  Eigen::Vector2d flows(const Eigen::Vector2d& u_subsystem) const {
    return pl::plant_flows(op, u_subsystem, pairing);
  }
  // Controller i's part of the state and of the held input u = q - q0 (subsystem order), from
  // a measurement [h1..h4, q_a, q_b].
  dmpc::Vector<double> local_state(const std::vector<double>& m, int i) const {
    return state(Eigen::Vector4d(m[0], m[1], m[2], m[3]))
        .segment(model.state_offset(i), model.states(i));
  }
  dmpc::Vector<double> held_input(const std::vector<double>& m, int i) const {
    const Eigen::Vector2d u = pl::inputs_to_subsystem_order(Eigen::Vector2d(m[4], m[5]) - op.q,
                                                            pairing);
    return u.segment(model.input_offset(i), model.inputs(i));
  }
  std::vector<dmpc::Index> message_sizes() const;
};

/// The same loop in one process (dmpc::DistributedMpc on the plant module's driver).
struct Trajectory {
  std::vector<Eigen::Vector4d> h;  // K + 1 levels
  std::vector<Eigen::Vector2d> u;  // K moves (subsystem order, deviation)
  std::vector<Eigen::Vector2d> du;
  dmpc::Index numbers_per_sample = 0;
};
Trajectory run_in_process(const Problem& pb, int samples);

/// Adds "analysis" to one scheme's run (its "nodes" are the processes' result files):
/// equality with the in-process loop, tracking, bytes per sample, drops and misses.
json analyse(const Problem& pb, int samples, bool subscribe_all, json run, const Trajectory& ip);
void print_summary(const json& run, int samples);

/// The plant's and the controllers' loop options from the command line (measurements:
/// [h1..h4, q_a, q_b], levels at k and flows applied over the last interval).
dmpc::PlantNodeOptions plant_options(const Options& o, const Problem& pb);
dmpc::ControllerNodeOptions controller_options(const Options& o);
/// Node `id` of the deployment (controllers 0..N-1, the plant N), linked to its neighbourhood;
/// fault injection on the controllers' frames only.
dmpc::NodeSettings node_settings(const Options& o, const Problem& pb, int id);

void write_json(const std::string& path, const json& j);  // atomically; nothing when path is empty
json read_json(const std::string& path);                  // null when missing or not JSON

}  // namespace four_tank_example
