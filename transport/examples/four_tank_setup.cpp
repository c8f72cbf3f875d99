// four_tank_distributed's options, problem and report (four_tank_setup.hpp).
#include "four_tank_setup.hpp"

#include <CLI/CLI.hpp>

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <fstream>
#include <limits>
#include <stdexcept>

#include <fcntl.h>
#include <signal.h>
#include <unistd.h>

namespace four_tank_example {

Problem::Problem(const ProblemSettings& o, const std::string& scheme_name) {
  pairing = o.pairing == "qb" ? pl::Pairing::QbToSubsystem1 : pl::Pairing::QaToSubsystem1;
  scheme = dmpc::parse_scheme(scheme_name, "scheme");
  model = pl::subsystem_model_zoh(p, pairing, Ts);
  pl::TuningOptions t;  // the paper's Nu = 4, Q = 1, beta = 0.1; unconstrained
  t.pairing = pairing;
  t.np = o.np;
  t.r = o.r;
  if (o.terminal_cost == "riccati") t.terminal_cost = dmpc::TerminalCost::Riccati;
  t.pump_limits = false;
  tuning = pl::make_tuning(model, t, p);
  op = pl::operating_point(p);
  N = static_cast<int>(model.subsystems());
  // The fallback value is the operating point's flow: u = q - q0 = 0 (subsystem order).
  const Eigen::Vector2d range = pl::inputs_to_subsystem_order(pl::FourTankLimits{}.q_max(),
                                                              pairing);
  for (int i = 0; i < N && o.fallback != "hold"; ++i) {
    const dmpc::Index ni = model.inputs(i), at = model.input_offset(i);
    const std::string field = dmpc::detail::indexed("fallbacks", i);
    if (o.fallback == "safe")
      tuning.fallbacks.push_back(
          dmpc::InputFallback<double>::safe_value(dmpc::Vector<double>::Zero(ni), field));
    else
      tuning.fallbacks.push_back(dmpc::InputFallback<double>::ramp(
          dmpc::Vector<double>::Zero(ni), range.segment(at, ni) / o.fallback_ramp_samples, field));
  }
}

std::vector<dmpc::Index> Problem::message_sizes() const {
  std::vector<dmpc::Index> s;
  for (int j = 0; j < N; ++j)
    s.push_back(dmpc::LocalController<double>::make(model, j, tuning, scheme).message_size());
  return s;
}

void add_options(CLI::App& app, Options& o) {
  app.option_defaults()->always_capture_default();
  app.add_option("--role", o.role,
                 "launcher (default), plant or controller (started by the launcher)")
      ->check(CLI::IsMember({"launcher", "plant", "controller"}));
  app.add_option("--id", o.id, "controller index (role controller)");
  app.add_option("--scheme", o.scheme, "cpdmpc, dmpc or both (launcher)")
      ->check(CLI::IsMember({"cpdmpc", "dmpc", "both"}));
  app.add_option("--pairing", o.problem.pairing, "pump of subsystem 1: qa or qb")
      ->check(CLI::IsMember({"qa", "qb"}));
  app.add_option("--np", o.problem.np, "prediction horizon Np (the paper: 15; Nu = 4 always)")
      ->check(CLI::Range(4, 1000));
  app.add_option("--r", o.problem.r, "move weight R (the paper: 0.01; Q = 1, beta = 0.1 always)")
      ->check(CLI::PositiveNumber);
  app.add_option("--terminal-cost", o.problem.terminal_cost, "none (the paper) or riccati")
      ->check(CLI::IsMember({"none", "riccati"}));
  app.add_option("--fallback", o.problem.fallback,
                 "what the plant applies to a dead controller's pump, and the survivors "
                 "predict: hold its last flow, safe (the operating point's flow q0 at once) or "
                 "ramp (to q0 at a full pump range per --fallback-ramp-samples)")
      ->check(CLI::IsMember({"hold", "safe", "ramp"}));
  app.add_option("--fallback-ramp-samples", o.problem.fallback_ramp_samples,
                 "with --fallback ramp: samples a move across the whole pump range takes")
      ->check(CLI::Range(1, 100000));
  app.add_option("--samples", o.samples, "samples of Ts = 5 s (1200 = the 6000 s schedule)")
      ->check(CLI::Range(1, 100000));
  app.add_option("--base-port", o.base_port,
                 "first port tried; free ones are taken upwards (127.0.0.1)")
      ->check(CLI::Range(1024, 65000));
  app.add_option("--endpoints", o.endpoints,
                 "every node's PUB endpoint, controllers then plant (node roles)")
      ->delimiter(',');
  app.add_option("--bind", o.bind,
                 "(node roles) what to bind instead of this node's own --endpoints entry");
  app.add_option("--deadline-ms", o.deadline_ms,
                 "a controller's wait for its peers' plans per round")
      ->check(CLI::Range(0, 60000));
  app.add_option("--move-deadline-ms", o.move_deadline_ms,
                 "the plant's wait for the moves (-1: deadline + 100)");
  app.add_option("--plant-timeout-ms", o.plant_timeout_ms,
                 "a controller gives up after this long without a measurement");
  app.add_option("--handshake-timeout-ms", o.handshake_timeout_ms, "start-up handshake limit");
  app.add_option("--dead-after", o.dead_after, "consecutive missed rounds before a peer is dead")
      ->check(CLI::Range(1, 1000000));
  app.add_option("--drop", o.drop,
                 "probability that a controller's frame is dropped (fault injection)")
      ->check(CLI::Range(0.0, 1.0));
  app.add_option("--drop-kinds", o.drop_kinds,
                 "frames subject to --drop and --delay-ms: plan, move")
      ->delimiter(',');
  app.add_option("--seed", o.seed, "seed of the drop decisions (combined with the node id)");
  app.add_option("--delay-ms", o.delay_ms, "latency added to those frames")
      ->check(CLI::Range(0.0, 60000.0));
  app.add_option("--die-at", o.die_at,
                 "controller:sample, that controller kills itself (SIGKILL) there")
      ->delimiter(',');
  app.add_option("--die-at-sample", o.die_at_sample,
                 "(role controller) SIGKILL itself at this sample");
  app.add_option("--restart-after-ms", o.restart_after_ms,
                 "restart a SIGKILLed controller after this delay (-1: never)");
  app.add_option("--kill-every", o.kill_every,
                 "(launcher, soak) SIGKILL a controller from the launcher every this many samples "
                 "and restart it after --restart-after-ms (0: never)")
      ->check(CLI::Range(0, 100000));
  app.add_option("--kill-first", o.kill_first,
                 "(launcher, soak) the sample of the first --kill-every kill (-1: --kill-every)");
  app.add_option("--kill-controller", o.kill_controller,
                 "(launcher, soak) the controller --kill-every kills (-1: 0, 1, 0, ... in turn)");
  app.add_option("--monitor-every", o.monitor_every,
                 "(launcher, soak) record every process's resident memory every this many "
                 "samples and add the soak report (0: no monitor)")
      ->check(CLI::Range(0, 100000));
  app.add_option("--progress", o.progress,
                 "(role plant) write the current sample here for the launcher's monitor");
  app.add_option("--inject", o.inject, "extra publisher endpoints every node subscribes to (tests)")
      ->delimiter(',');
  app.add_option("--inject-keys", o.inject_keys,
                 "with --curve-keys: the public key (Z85) of each --inject publisher")
      ->delimiter(',');
  app.add_option("--curve-keys", o.curve_keys,
                 "authenticated, encrypted links (CURVE): the directory of the key files "
                 "node<i>.key and node<i>.key_secret (controllers 0..N-1, the plant N); the "
                 "launcher passes it to every node");
  app.add_option("--curve-keygen", o.curve_keygen,
                 "write a new key pair for every node of the deployment into this directory "
                 "(created, mode 0700; existing key files are never overwritten) and exit");
  app.add_flag("--subscribe-all", o.subscribe_all,
               "subscribe to every frame (no per-kind prefix filter)");
  app.add_option("--period-ms", o.period_ms,
                 "the plant paces samples to this wall-clock period (0: as fast as possible)");
  app.add_option("--timeout-s", o.timeout_s, "every process ends by itself after this")
      ->check(CLI::Range(1, 3600));
  app.add_option("--workdir", o.workdir,
                 "where the processes write their results (default: a new /tmp dir)");
  app.add_option("--out", o.out, "(node roles) result file");
  app.add_option("--report", o.report, "write the launcher's report as JSON here");
  app.add_flag("--rejoin", o.rejoin, "(role controller) join a running loop");
  app.add_flag("--quiet", o.quiet, "no summary, no per-peer log lines");
}

std::vector<std::string> node_args(const Options& o, const std::string& scheme) {
  auto exact = [](double v) {  // a double as text that parses back to the same double
    char buf[32];
    std::snprintf(buf, sizeof buf, "%.17g", v);
    return std::string(buf);
  };
  auto list = [](const std::vector<std::string>& v) {
    std::string s;
    for (const auto& x : v) s += (s.empty() ? "" : ",") + x;
    return s;
  };
  std::vector<std::string> a = {"--scheme",
                                scheme,
                                "--pairing",
                                o.problem.pairing,
                                "--np",
                                std::to_string(o.problem.np),
                                "--r",
                                exact(o.problem.r),
                                "--terminal-cost",
                                o.problem.terminal_cost,
                                "--fallback",
                                o.problem.fallback,
                                "--fallback-ramp-samples",
                                std::to_string(o.problem.fallback_ramp_samples),
                                "--samples",
                                std::to_string(o.samples),
                                "--deadline-ms",
                                std::to_string(o.deadline_ms),
                                "--move-deadline-ms",
                                std::to_string(o.move_deadline_ms),
                                "--plant-timeout-ms",
                                std::to_string(o.plant_timeout_ms),
                                "--handshake-timeout-ms",
                                std::to_string(o.handshake_timeout_ms),
                                "--dead-after",
                                std::to_string(o.dead_after),
                                "--drop",
                                exact(o.drop),
                                "--drop-kinds",
                                list(o.drop_kinds),
                                "--seed",
                                std::to_string(o.seed),
                                "--delay-ms",
                                exact(o.delay_ms),
                                "--period-ms",
                                exact(o.period_ms),
                                "--timeout-s",
                                std::to_string(o.timeout_s)};
  if (!o.inject.empty()) a.insert(a.end(), {"--inject", list(o.inject)});
  if (!o.inject_keys.empty()) a.insert(a.end(), {"--inject-keys", list(o.inject_keys)});
  if (o.subscribe_all) a.push_back("--subscribe-all");
  if (o.quiet) a.push_back("--quiet");
  return a;
}

std::vector<std::vector<std::string>> controller_args(const Options& o, int N) {
  std::vector<std::vector<std::string>> args(static_cast<size_t>(N));
  for (const auto& d : o.die_at) {
    const auto c = d.find(':');
    if (c == std::string::npos)
      throw dmpc::InvalidArgument("die-at", "'" + d + "' is not controller:sample");
    const int i = std::stoi(d.substr(0, c));
    if (i < 0 || i >= N) throw dmpc::InvalidArgument("die-at", "'" + d + "' names no controller");
    args[static_cast<size_t>(i)] = {"--die-at-sample", std::to_string(std::stoll(d.substr(c + 1)))};
  }
  return args;
}

json run_record(const std::string& scheme, int samples, const dmpc::LocalDeployment& plan,
                const dmpc::LaunchResult& launched) {
  json r = {{"scheme", scheme},
            {"samples", samples},
            {"endpoints", plan.endpoints},
            {"timed_out", launched.timed_out},
            {"wall_s", launched.wall_seconds},
            {"processes", json::array()}};
  for (const auto& p : launched.processes) {
    const json j = read_json(p.result_file);
    r["processes"].push_back(
        {{"name", p.name},
         {"exit_code", p.exit_code},
         {"signal", p.signal},
         {"status", j.is_object() && j.contains("status") ? j["status"] : json(nullptr)}});
    r["nodes"][p.name] = j;
  }
  return r;
}

void validate_soak_options(const Options& o, int N) {
  // A paced run longer than the processes' lifetime would end in SIGALRM, not in a report.
  if (o.period_ms * o.samples >= 1000.0 * o.timeout_s)
    throw dmpc::InvalidArgument("timeout-s", std::to_string(o.timeout_s) +
                                                 " s is shorter than --samples x --period-ms");
  if (o.kill_controller < -1 || o.kill_controller >= N)
    throw dmpc::InvalidArgument("kill-controller", "must be -1 (in turn) or a controller 0 .. " +
                                                       std::to_string(N - 1));
  if (o.kill_every == 0) {
    if (o.kill_first != -1) throw dmpc::InvalidArgument("kill-first", "needs --kill-every");
    return;
  }
  if (o.kill_first != -1 && (o.kill_first < 1 || o.kill_first >= o.samples))
    throw dmpc::InvalidArgument("kill-first", "must be -1 or in 1 .. --samples - 1");
  if (o.kill_every >= o.samples)
    throw dmpc::InvalidArgument("kill-every", "must be below --samples (" +
                                                  std::to_string(o.samples) + ") to kill at all");
  if (o.restart_after_ms < 0)
    throw dmpc::InvalidArgument("kill-every", "needs --restart-after-ms >= 0 (the restart)");
  if (o.monitor_every < 1)
    throw dmpc::InvalidArgument("kill-every",
                                "needs --monitor-every >= 1 (the kills are placed by the plant's "
                                "progress, which the monitor reads)");
  if (!o.die_at.empty()) throw dmpc::InvalidArgument("kill-every", "is not for use with --die-at");
}

ProgressFile::ProgressFile(const std::string& path, bool plant) {
  if (path.empty()) return;
  fd_ = plant ? ::open(path.c_str(), O_WRONLY | O_CLOEXEC)
              : ::open(path.c_str(), O_RDWR | O_CREAT | O_TRUNC | O_CLOEXEC, 0600);
  if (fd_ < 0) throw std::runtime_error("cannot open the progress file " + path);
  if (!plant) write(-1);
}

ProgressFile::~ProgressFile() {
  if (fd_ >= 0) ::close(fd_);
}

void ProgressFile::write(std::int64_t k) const {
  // 8 bytes at offset 0 of a regular file: the reader sees the old or the new value.
  if (fd_ >= 0 && ::pwrite(fd_, &k, sizeof k, 0) != static_cast<ssize_t>(sizeof k))
    throw std::runtime_error("cannot write the progress file");
}

std::int64_t ProgressFile::read() const {
  std::int64_t k = -1;
  if (fd_ < 0 || ::pread(fd_, &k, sizeof k, 0) != static_cast<ssize_t>(sizeof k)) return -1;
  return k;
}

Monitor::Monitor(const Options& o, int N, const std::string& progress_path)
    : N_(N),
      kill_every_(o.kill_every),
      kill_controller_(o.kill_controller),
      every_(o.monitor_every),
      progress_(o.monitor_every > 0 ? progress_path : std::string(), false),
      next_rss_(o.monitor_every),
      next_kill_(o.kill_every <= 0  ? -1
                 : o.kill_first > 0 ? o.kill_first
                                    : o.kill_every) {}

std::vector<std::string> Monitor::poll(const std::vector<dmpc::ProcessOutcome>& running) {
  const std::int64_t k = progress_.read();
  const double t = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0_).count();
  if (every_ > 0 && k >= next_rss_) {
    json kib = {{"launcher", dmpc::resident_kib(static_cast<int>(::getpid()))}};
    for (const auto& p : running) {
      const long r = dmpc::resident_kib(p.pid);
      if (r >= 0) kib[p.name] = r;
    }
    rss_.push_back({{"sample", k}, {"t_s", t}, {"kib", kib}});
    next_rss_ = (k / every_ + 1) * every_;
  }
  std::vector<std::string> kill;
  if (next_kill_ > 0 && k >= next_kill_) {
    const int i = kill_controller_ >= 0 ? kill_controller_ : kills_done_ % N_;
    const std::string base = "controller" + std::to_string(i);
    for (const auto& p : running)  // its current incarnation: the first start or a joiner
      if (p.name == base || p.name.rfind(base + "-rejoin", 0) == 0) kill.push_back(p.name);
    if (!kill.empty()) {  // else it is still being restarted: kill it at the next poll
      kills_.push_back({{"sample", k}, {"t_s", t}, {"process", kill.front()}});
      ++kills_done_;
      next_kill_ += kill_every_;
    }
  }
  return kill;
}

namespace {

// The set-point of h1, h2 at sample k (levels[k] is the level at t = k Ts).
Eigen::Vector2d setpoint_at(const Problem& pb, std::int64_t k) {
  return pl::setpoint(static_cast<double>(k) * pb.Ts);
}

// Tracking over samples [from, to) of the plant's levels: mean and largest |h_i - r_i|
// (i = 1, 2), and the mean over the last tenth (where a block between kills has recovered).
json tracking(const Problem& pb, const json& levels, std::int64_t from, std::int64_t to) {
  double mae[2] = {0, 0}, worst[2] = {0, 0}, tail[2] = {0, 0};
  const std::int64_t tail_from = to - std::max<std::int64_t>((to - from) / 10, 1);
  for (std::int64_t k = from; k < to; ++k) {
    const Eigen::Vector2d r = setpoint_at(pb, k);
    for (int i = 0; i < 2; ++i) {
      const double e =
          std::abs(levels[static_cast<size_t>(k)][static_cast<size_t>(i)].get<double>() - r(i));
      mae[i] += e / static_cast<double>(to - from);
      worst[i] = std::max(worst[i], e);
      if (k >= tail_from) tail[i] += e / static_cast<double>(to - tail_from);
    }
  }
  return {{"from", from},
          {"to", to},
          {"mae_m", {mae[0], mae[1]}},
          {"max_abs_m", {worst[0], worst[1]}},
          {"mae_last_tenth_m", {tail[0], tail[1]}}};
}

}  // namespace

json soak_analysis(const Problem& pb, const Options& o, const json& run) {
  json s = {{"samples", o.samples},
            {"period_ms", o.period_ms},
            {"drop", o.drop},
            {"kill_every", o.kill_every},
            {"kill_first", o.kill_first > 0 ? o.kill_first : o.kill_every},
            {"restart_after_ms", o.restart_after_ms},
            {"deadline_ms", o.deadline_ms},
            {"move_deadline_ms",
             o.move_deadline_ms >= 0 ? o.move_deadline_ms : o.deadline_ms + 100},
            {"wall_s", run["wall_s"]}};
  const json& mon = run["monitor"];
  s["rss"] = mon["rss"];
  // Memory per process: the first sample after warm-up (its first record) and the last.
  json mem = json::object();
  for (const auto& r : mon["rss"])
    for (auto it = r["kib"].begin(); it != r["kib"].end(); ++it) {
      json& m = mem[it.key()];
      if (!m.contains("first_kib")) m = {{"first_sample", r["sample"]}, {"first_kib", it.value()}};
      m["last_sample"] = r["sample"];
      m["last_kib"] = it.value();
      m["max_kib"] = std::max(m.value("max_kib", 0L), it.value().get<long>());
    }
  s["memory"] = mem;

  const json& nodes = run["nodes"];
  // Restarts: every joiner, when it started and how it ended.
  json restarts = json::array();
  for (const auto& p : run["processes"]) {
    const std::string name = p["name"].get<std::string>();
    if (name.find("-rejoin") == std::string::npos) continue;
    const json& n = nodes.contains(name) ? nodes[name] : json(nullptr);
    const std::int64_t k0 =
        n.is_object() && n.contains("first_sample") ? n["first_sample"].get<std::int64_t>() : -1;
    restarts.push_back({{"process", name},
                        {"first_sample", k0},
                        {"exit_code", p["exit_code"]},
                        {"signal", p["signal"]},
                        {"status", p["status"]}});
  }
  s["restarts"] = restarts;

  // Rounds that missed their deadline. The plant: rounds where a controller's move was not in
  // by the move deadline (moves are not dropped unless --drop-kinds says so), split into those
  // of an outage and the others, which are timing misses of the loop. The outage of a kill of
  // controller i: the longest run of i's missing moves that starts within 2 samples before
  // and 10 after the kill's sample (the monitor reads the plant's progress a poll late; a
  // timing miss may come just before), up to the joiner's first move. The kill record gets
  // both ends.
  const json& plant = nodes.contains("plant") ? nodes["plant"] : json(nullptr);
  const auto K = static_cast<std::int64_t>(o.samples);
  const bool have_arrived = plant.is_object() && plant.contains("arrived") &&
                            static_cast<std::int64_t>(plant["arrived"].size()) == K;
  auto arrived = [&](std::int64_t k, int i) {
    return plant["arrived"][static_cast<size_t>(k)][static_cast<size_t>(i)].get<int>() == 1;
  };
  std::vector<char> outage(static_cast<size_t>(K), 0);
  json kills = mon["kills"];
  for (auto& kill : kills) {
    if (!have_arrived) break;
    const std::string name = kill["process"].get<std::string>();
    const int i = std::stoi(name.substr(std::string("controller").size()));
    const auto k_kill = kill["sample"].get<std::int64_t>();
    std::int64_t from = -1, to = -1;
    for (std::int64_t k = std::max<std::int64_t>(k_kill - 2, 0); k < std::min(k_kill + 11, K);
         ++k) {
      if (arrived(k, i)) continue;
      std::int64_t e = k;  // the run of misses from k (the earliest start of a run is longest)
      while (e < K && !arrived(e, i)) ++e;
      if (e - k > to - from) from = k, to = e;
    }
    if (from < 0) continue;  // no move lost: the kill came after the last round
    for (std::int64_t k = from; k < to; ++k) outage[static_cast<size_t>(k)] = 1;
    kill["moves_lost_from"] = from;
    kill["moves_back_at"] = to < K ? json(to) : json(nullptr);
  }
  s["kills"] = kills;
  std::int64_t missed = 0, missed_outage = 0, outage_rounds = 0;
  for (std::int64_t k = 0; have_arrived && k < K; ++k) {
    bool all = true;
    for (int i = 0; i < pb.N; ++i) all = all && arrived(k, i);
    const bool out = outage[static_cast<size_t>(k)] != 0;
    outage_rounds += out ? 1 : 0;
    if (!all) ++(out ? missed_outage : missed);
  }
  json per_process = json::object();
  for (auto it = nodes.begin(); it != nodes.end(); ++it) {
    if (!it.value().is_object() || !it.value().contains("node")) continue;
    std::int64_t m = 0, stale = 0;
    const json& peers = it.value()["node"]["peers"];
    for (int j = 0; j < pb.N && j < static_cast<int>(peers.size()); ++j)
      if (!peers[static_cast<size_t>(j)].is_null()) {
        m += peers[static_cast<size_t>(j)]["misses"].get<std::int64_t>();
        stale += peers[static_cast<size_t>(j)]["stale"].get<std::int64_t>();
      }
    // A controller's misses are its peers' plans (5 % of them dropped on purpose); the
    // plant's are the controllers' moves.
    per_process[it.key()] = {{"misses", m}, {"stale", stale}};
  }
  const auto plant_count = [&](std::int64_t n) { return have_arrived ? json(n) : json(nullptr); };
  s["missed_rounds"] = {{"plant_rounds", plant_count(K)},  // null: the plant wrote no result
                        {"plant_outside_outages", plant_count(missed)},
                        {"plant_in_outages", plant_count(missed_outage)},
                        {"outage_rounds", plant_count(outage_rounds)},
                        {"per_process", per_process},
                        {"plan_drops", run["analysis"]["faults"]["drops_plan"]},
                        {"plan_misses", run["analysis"]["faults"]["misses_plan"]}};
  if (plant.is_object() && plant.contains("round_us")) s["plant_round_us"] = plant["round_us"];

  // Tracking per set-point phase and per block between kills, and the pumps' bounds.
  if (plant.is_object() && plant.contains("levels") &&
      static_cast<std::int64_t>(plant["levels"].size()) == K + 1) {
    const json& levels = plant["levels"];
    json phases = json::array();
    std::int64_t from = 1;
    for (std::int64_t k = 2; k <= K + 1; ++k)
      if (k == K + 1 || setpoint_at(pb, k) != setpoint_at(pb, from)) {
        json t = tracking(pb, levels, from, k);
        const Eigen::Vector2d r = setpoint_at(pb, from);
        t["setpoint_m"] = {r(0), r(1)};
        phases.push_back(t);
        from = k;
      }
    s["phases"] = phases;
    // Blocks: from each kill to the next (the first from sample 1, the last to the end).
    std::vector<std::int64_t> edges = {1};
    for (const auto& kill : mon["kills"]) edges.push_back(kill["sample"].get<std::int64_t>());
    edges.push_back(K + 1);
    json blocks = json::array();
    for (size_t e = 0; e + 1 < edges.size(); ++e)
      if (edges[e + 1] > edges[e]) blocks.push_back(tracking(pb, levels, edges[e], edges[e + 1]));
    s["blocks"] = blocks;
    const pl::FourTankLimits lim;
    const pl::Flows qmax = lim.q_max();
    double violation = -std::numeric_limits<double>::infinity();
    for (const auto& u : plant["u"]) {
      const Eigen::Vector2d q = pb.flows(Eigen::Vector2d(u[0].get<double>(), u[1].get<double>()));
      for (int j = 0; j < 2; ++j)
        violation = std::max({violation, lim.q_min - q(j), q(j) - qmax(j)});
    }
    s["max_pump_bound_violation_m3_per_h"] = violation;  // <= 0: within [q_min, q_max]
  }
  return s;
}

void print_soak(const json& s) {
  std::printf(
      "   soak: %lld samples at %.3g ms, drop %.3g, a kill every %d samples (restart after %d ms), "
      "%.1f s wall\n",
      static_cast<long long>(s["samples"].get<std::int64_t>()), s["period_ms"].get<double>(),
      s["drop"].get<double>(), s["kill_every"].get<int>(), s["restart_after_ms"].get<int>(),
      s["wall_s"].get<double>());
  for (auto it = s["memory"].begin(); it != s["memory"].end(); ++it)
    std::printf("   rss %-22s %6ld KiB at sample %6lld -> %6ld KiB at %6lld (max %ld)\n",
                it.key().c_str(), it.value()["first_kib"].get<long>(),
                static_cast<long long>(it.value()["first_sample"].get<std::int64_t>()),
                it.value()["last_kib"].get<long>(),
                static_cast<long long>(it.value()["last_sample"].get<std::int64_t>()),
                it.value()["max_kib"].get<long>());
  const json& m = s["missed_rounds"];
  const auto n = [&](const char* k) {  // -1: not known (the plant wrote no result)
    return m[k].is_number() ? static_cast<long long>(m[k].get<std::int64_t>()) : -1LL;
  };
  std::printf(
      "   kills %zu, restarts %zu | plant rounds missing a move: %lld outside outages, %lld in "
      "%lld outage rounds | plan drops %lld, plan misses %lld\n",
      s["kills"].size(), s["restarts"].size(), n("plant_outside_outages"), n("plant_in_outages"),
      n("outage_rounds"), n("plan_drops"), n("plan_misses"));
  for (const char* part : {"phases", "blocks"}) {
    if (!s.contains(part)) continue;
    for (const auto& t : s[part])
      std::printf(
          "   %-6s %6lld..%6lld: MAE h1 %.4f h2 %.4f m, max %.4f %.4f, last tenth %.4f %.4f\n",
          part, static_cast<long long>(t["from"].get<std::int64_t>()),
          static_cast<long long>(t["to"].get<std::int64_t>()), t["mae_m"][0].get<double>(),
          t["mae_m"][1].get<double>(), t["max_abs_m"][0].get<double>(),
          t["max_abs_m"][1].get<double>(), t["mae_last_tenth_m"][0].get<double>(),
          t["mae_last_tenth_m"][1].get<double>());
  }
  if (s.contains("max_pump_bound_violation_m3_per_h"))
    std::printf("   pumps: largest excess over [q_min, q_max] %.4f m^3/h (<= 0: within)\n",
                s["max_pump_bound_violation_m3_per_h"].get<double>());
}

void write_rss_table(const json& s, const std::string& path) {
  std::vector<std::string> names;
  for (auto it = s["memory"].begin(); it != s["memory"].end(); ++it) names.push_back(it.key());
  std::ofstream f(path);
  f << "sample";  // a header gnuplot reads (columnheader), not a comment
  for (const auto& n : names) f << "\t" << n;
  f << "\n";
  for (const auto& r : s["rss"]) {
    f << r["sample"].get<std::int64_t>();
    for (const auto& n : names)
      f << "\t" << (r["kib"].contains(n) ? std::to_string(r["kib"][n].get<long>()) : "-");
    f << "\n";
  }
}

bool ended_as_intended(const json& run, bool kills_intended) {
  bool ok = true;
  for (const auto& p : run["processes"]) {
    const bool intended_kill = p["signal"].get<int>() == SIGKILL && kills_intended &&
                               !run["timed_out"].get<bool>();
    if (!intended_kill && (p["exit_code"].get<int>() != 0 || p["signal"].get<int>() != 0))
      ok = false;
  }
  return ok;
}

dmpc::PlantNodeOptions plant_options(const Options& o, const Problem& pb) {
  using ms = std::chrono::milliseconds;
  dmpc::PlantNodeOptions p;
  for (int j = 0; j < pb.N; ++j) p.input_sizes.push_back(pb.model.inputs(j));
  p.measurement_size = 6;
  p.samples = o.samples;
  p.move_deadline = ms(o.move_deadline_ms >= 0 ? o.move_deadline_ms : o.deadline_ms + 100);
  p.handshake_timeout = ms(o.handshake_timeout_ms);
  p.period = std::chrono::duration_cast<std::chrono::nanoseconds>(
      std::chrono::duration<double, std::milli>(o.period_ms));
  p.drain = std::min(p.move_deadline, ms(250));
  p.fallbacks = pb.tuning.fallbacks;  // in the controllers' units: u = q - q0
  return p;
}

dmpc::ControllerNodeOptions controller_options(const Options& o) {
  using ms = std::chrono::milliseconds;
  dmpc::ControllerNodeOptions c;
  c.measurement_size = 6;
  c.samples = o.samples;
  c.plan_deadline = ms(o.deadline_ms);
  c.measurement_timeout = ms(o.plant_timeout_ms);
  c.handshake_timeout = ms(o.handshake_timeout_ms);
  c.rejoin = o.rejoin;
  c.drain = std::min(c.plan_deadline, ms(250));
  return c;
}

dmpc::NodeSettings node_settings(const Options& o, const Problem& pb, int id) {
  using dmpc::wire::Kind;
  dmpc::NodeSettings s;
  s.id = id;
  s.endpoints = o.endpoints;
  s.links = dmpc::neighbourhood_links(pb.model, id, pb.N);
  s.bind = o.bind;
  s.extra_connect = o.inject;
  if (!o.subscribe_all)
    s.subscribe = id == pb.N ? std::vector<Kind>{Kind::Move}
                             : std::vector<Kind>{Kind::Plan, Kind::Measurement};
  s.dead_after = o.dead_after;
  s.faults.kinds.clear();
  for (const auto& k : o.drop_kinds) {
    if (k == "plan")
      s.faults.kinds.push_back(Kind::Plan);
    else if (k == "move")
      s.faults.kinds.push_back(Kind::Move);
    else
      throw dmpc::InvalidArgument("drop-kinds", "'" + k + "' is not plan or move");
  }
  s.faults.seed = o.seed;
  if (id < pb.N) {  // the plant's measurements are never dropped (see --drop-kinds)
    s.faults.drop_probability = o.drop;
    s.faults.delay = std::chrono::microseconds(static_cast<std::int64_t>(o.delay_ms * 1000.0));
  }
  s.log = !o.quiet;
  if (!o.curve_keys.empty()) {
    s.curve = dmpc::load_curve_keys(o.curve_keys, id, pb.N + 1);
    s.curve.extra_server_keys = o.inject_keys;
  }
  return s;
}

void write_json(const std::string& path, const json& j) {
  if (path.empty()) return;
  const std::string tmp = path + ".tmp";
  {
    std::ofstream f(tmp);
    f << j.dump(1) << "\n";
  }
  std::rename(tmp.c_str(), path.c_str());  // readers never see half a file
}

json read_json(const std::string& path) {
  std::ifstream f(path);
  if (!f) return nullptr;
  try {
    return json::parse(f);
  } catch (...) {
    return nullptr;
  }
}

Trajectory run_in_process(const Problem& pb, int samples) {
  dmpc::DistributedMpc<double> c(pb.model, pb.tuning, pb.scheme);
  pl::ClosedLoopOptions o;
  o.parameters = pb.p;
  o.pairing = pb.pairing;
  o.Ts_seconds = pb.Ts;
  o.samples = samples;
  Trajectory t;
  t.numbers_per_sample = c.numbers_sent_per_sample();
  o.on_sample = [&t](const pl::ClosedLoopSample&, const dmpc::Controller<double>& ctl) {
    Eigen::Vector2d du;  // each controller's first move (DMPC) or d_i (CP-DMPC) of the sample
    for (int i = 0; i < 2; ++i) du(i) = ctl.last_messages()[static_cast<size_t>(i)].payload(0);
    t.du.push_back(du);
  };
  const pl::ClosedLoopResult r = pl::run_closed_loop(c, o);
  if (!r.completed) throw std::runtime_error("in-process run failed " + r.error);
  for (const auto& w : r.samples) t.h.push_back(w.h_m);  // K + 1 levels
  for (int k = 0; k < samples; ++k) t.u.push_back(r.samples[static_cast<size_t>(k)].u);
  return t;
}

namespace {
double get(const json& j, std::initializer_list<const char*> path, double fallback = 0.0) {
  const json* p = &j;
  for (const char* k : path) {
    if (!p->is_object() || !p->contains(k)) return fallback;
    p = &(*p)[k];
  }
  return p->is_number() ? p->get<double>() : fallback;
}
}  // namespace

json analyse(const Problem& pb, int samples, bool subscribe_all, json run, const Trajectory& ip) {
  const int K = samples;
  const json& nodes = run["nodes"];
  const json& plant = nodes.contains("plant") ? nodes["plant"] : json(nullptr);
  json a;
  // -- equality with the in-process run
  double du_diff = 0, u_diff = 0, u_ctrl_diff = 0, h_diff = 0;
  int compared = 0, first_divergence = -1;
  if (plant.is_object() && plant.contains("u")) {
    const auto& u = plant["u"];
    const auto& lv = plant["levels"];
    for (int k = 0; k < K && k < static_cast<int>(u.size()); ++k) {
      for (int i = 0; i < 2; ++i) {
        const double d = std::abs(u[static_cast<size_t>(k)][static_cast<size_t>(i)].get<double>() -
                                  ip.u[static_cast<size_t>(k)](i));
        u_diff = std::max(u_diff, d);
        if (d > 1e-12 && first_divergence < 0) first_divergence = k;
      }
      ++compared;
    }
    for (int k = 0; k <= K && k < static_cast<int>(lv.size()); ++k)
      for (int i = 0; i < 4; ++i)
        h_diff = std::max(
            h_diff, std::abs(lv[static_cast<size_t>(k)][static_cast<size_t>(i)].get<double>() -
                             ip.h[static_cast<size_t>(k)](i)));
  }
  int ctrl_compared = 0;
  for (int i = 0; i < pb.N; ++i) {
    const std::string name = "controller" + std::to_string(i);
    if (!nodes.contains(name) || !nodes[name].is_object() || !nodes[name].contains("u")) continue;
    const auto& c = nodes[name];
    const auto k0 = c["first_sample"].get<std::int64_t>();
    for (size_t n = 0; n < c["u"].size(); ++n) {
      const auto k = static_cast<size_t>(k0) + n;
      u_ctrl_diff = std::max(u_ctrl_diff, std::abs(c["u"][n][0].get<double>() - ip.u[k](i)));
      du_diff = std::max(du_diff, std::abs(c["du"][n][0].get<double>() - ip.du[k](i)));
      ++ctrl_compared;
    }
  }
  // Tracking: RMS of (h1, h2) - set-point over samples 1..K, both loops.
  auto rms = [&](auto level_at) {
    double s = 0;
    for (int k = 1; k <= K; ++k) {
      const Eigen::Vector2d r = pl::setpoint(static_cast<double>(k) * pb.Ts);
      for (int i = 0; i < 2; ++i) s += std::pow(level_at(k, i) - r(i), 2);
    }
    return std::sqrt(s / (2.0 * K));
  };
  a["comparison"] = {
      {"max_abs_u_applied_diff", u_diff},    {"max_abs_u_controller_diff", u_ctrl_diff},
      {"max_abs_du_diff", du_diff},          {"max_abs_level_diff_m", h_diff},
      {"plant_samples_compared", compared},  {"controller_samples_compared", ctrl_compared},
      {"first_divergence", first_divergence}};
  a["tracking_rms_m"] = {
      {"in_process", rms([&](int k, int i) { return ip.h[static_cast<size_t>(k)](i); })}};
  if (plant.is_object() && plant.contains("levels") &&
      static_cast<int>(plant["levels"].size()) == K + 1)
    a["tracking_rms_m"]["multi_process"] = rms([&](int k, int i) {
      return plant["levels"][static_cast<size_t>(k)][static_cast<size_t>(i)].get<double>();
    });

  // -- bytes per sample
  const double payload_ip = 8.0 * static_cast<double>(ip.numbers_per_sample);
  double plan_payload = 0, plan_frames = 0, all_frames = 0, tcp = 0, hdr = 0, segs = 0,
         zmtp_model = 0;
  for (auto it = nodes.begin(); it != nodes.end(); ++it) {
    if (!it.value().is_object() || !it.value().contains("node")) continue;
    const json& n = it.value()["node"];
    plan_payload += get(n, {"sent", "plan", "payload_bytes"});
    plan_frames += get(n, {"sent", "plan", "bytes"});
    // The controllers linked to this node (for a controller: its neighbourhood without the
    // plant; nodes are named "controller<i>[-rejoin]" and "plant").
    int linked_controllers = pb.N;
    if (it.key().rfind("controller", 0) == 0)
      linked_controllers =
          static_cast<int>(
              dmpc::neighbourhood_links(pb.model, std::stoi(it.key().substr(10)), pb.N).size()) -
          1;
    for (const char* k : {"plan", "measurement", "move"}) {
      const double bytes = get(n, {"sent", k, "bytes"}), frames = get(n, {"sent", k, "frames"});
      all_frames += bytes;
      // ZMTP 3 puts a 2-byte header on a short frame; the publisher sends each frame once per
      // subscriber of its kind (its linked peers that take that kind).
      int fanout = 1;
      if (std::string(k) == "plan") fanout = linked_controllers + (subscribe_all ? 1 : 0);
      if (std::string(k) == "measurement") fanout = pb.N;
      if (std::string(k) == "move") fanout = 1 + (subscribe_all ? linked_controllers : 0);
      zmtp_model += (bytes + 2.0 * frames) * fanout;
    }
    tcp += get(n, {"tcp", "bytes_sent"});
    hdr += get(n, {"tcp", "header_bytes_out"});
    segs += get(n, {"tcp", "segments_out"});
  }
  a["bytes_per_sample"] = {{"in_process_payload", payload_ip}, {"plan_payload", plan_payload / K},
                           {"plan_frames", plan_frames / K},   {"all_frames", all_frames / K},
                           {"zmtp_model", zmtp_model / K},     {"tcp_payload_measured", tcp / K},
                           {"ip_measured", (tcp + hdr) / K},   {"tcp_segments", segs / K}};

  // -- faults: what the senders dropped against what the receivers missed
  std::int64_t drops_plan = 0, drops_move = 0, drops_plan_needed = 0, misses_ctrl = 0,
               misses_plant = 0, stale = 0, rejected = 0;
  for (auto it = nodes.begin(); it != nodes.end(); ++it) {
    if (!it.value().is_object() || !it.value().contains("node")) continue;
    const json& n = it.value()["node"];
    for (const auto& d : n["drop_log"]) {
      if (d[0] == "plan") {
        ++drops_plan;
        if (d[1].get<std::int64_t>() <= K - 2)
          ++drops_plan_needed;  // the last plan is never collected
      } else if (d[0] == "move") {
        ++drops_move;
      }
    }
    rejected += n["rejected_total"].get<std::int64_t>();
    const bool is_plant = it.key() == "plant";
    for (const auto& p : n["peers"]) {
      if (p.is_null()) continue;
      (is_plant ? misses_plant : misses_ctrl) += p["misses"].get<std::int64_t>();
      stale += p["stale"].get<std::int64_t>();
    }
  }
  // A controller also gathers measurements from the plant, which are never dropped: count the
  // misses of plans only (controller peers) there.
  misses_ctrl = 0;
  for (auto it = nodes.begin(); it != nodes.end(); ++it) {  // every start and joiner
    if (it.key().rfind("controller", 0) != 0 || !it.value().is_object() ||
        !it.value().contains("node"))
      continue;
    const auto& peers = it.value()["node"]["peers"];
    for (int j = 0; j < pb.N; ++j)
      if (!peers[static_cast<size_t>(j)].is_null())
        misses_ctrl += peers[static_cast<size_t>(j)]["misses"].get<std::int64_t>();
  }
  a["faults"] = {{"drops_plan", drops_plan},    {"drops_plan_needed", drops_plan_needed},
                 {"drops_move", drops_move},    {"misses_plan", misses_ctrl},
                 {"misses_move", misses_plant}, {"stale", stale},
                 {"rejected", rejected}};
  run["analysis"] = a;
  return run;
}

void print_summary(const json& r, int samples) {
  const auto& a = r["analysis"];
  const auto& c = a["comparison"];
  const auto& b = a["bytes_per_sample"];
  const auto& f = a["faults"];
  std::printf(
      "\n== %s: %d samples, plant + %zu controllers as processes on 127.0.0.1 (%.2f s wall)\n",
      r["scheme"].get<std::string>().c_str(), samples, r["processes"].size() - 1,
      r["wall_s"].get<double>());
  for (const auto& p : r["processes"])
    std::printf("   %-20s exit %d signal %d status %s\n", p["name"].get<std::string>().c_str(),
                p["exit_code"].get<int>(), p["signal"].get<int>(),
                p["status"].is_string() ? p["status"].get<std::string>().c_str() : "-");
  std::printf(
      "   vs in-process DistributedMpc: max |u diff| applied %.3g, controllers %.3g, |du diff| "
      "%.3g, levels %.3g m"
      " (first sample differing: %d)\n",
      c["max_abs_u_applied_diff"].get<double>(), c["max_abs_u_controller_diff"].get<double>(),
      c["max_abs_du_diff"].get<double>(), c["max_abs_level_diff_m"].get<double>(),
      c["first_divergence"].get<int>());
  std::printf("   tracking RMS (h1, h2 - r): in-process %.4f m, multi-process %.4f m\n",
              a["tracking_rms_m"]["in_process"].get<double>(),
              a["tracking_rms_m"].contains("multi_process")
                  ? a["tracking_rms_m"]["multi_process"].get<double>()
                  : std::numeric_limits<double>::quiet_NaN());
  std::printf(
      "   bytes per sample: in-process payload %.0f | plan payload %.1f, plan frames %.1f, all "
      "frames %.1f,"
      " ZMTP model %.1f, TCP measured %.1f, IP measured %.1f (%.1f segments)\n",
      b["in_process_payload"].get<double>(), b["plan_payload"].get<double>(),
      b["plan_frames"].get<double>(), b["all_frames"].get<double>(), b["zmtp_model"].get<double>(),
      b["tcp_payload_measured"].get<double>(), b["ip_measured"].get<double>(),
      b["tcp_segments"].get<double>());
  std::printf(
      "   faults: plan drops %lld (needed %lld), move drops %lld | misses: plans %lld, moves %lld "
      "| stale %lld | rejected frames %lld\n",
      static_cast<long long>(f["drops_plan"].get<std::int64_t>()),
      static_cast<long long>(f["drops_plan_needed"].get<std::int64_t>()),
      static_cast<long long>(f["drops_move"].get<std::int64_t>()),
      static_cast<long long>(f["misses_plan"].get<std::int64_t>()),
      static_cast<long long>(f["misses_move"].get<std::int64_t>()),
      static_cast<long long>(f["stale"].get<std::int64_t>()),
      static_cast<long long>(f["rejected"].get<std::int64_t>()));
  const auto& nodes = r["nodes"];
  for (auto it = nodes.begin(); it != nodes.end(); ++it) {
    if (!it.value().is_object() || !it.value().contains("node")) continue;
    const auto& peers = it.value()["node"]["peers"];
    for (size_t j = 0; j < peers.size(); ++j) {
      const auto& p = peers[j];
      if (p.is_null() || p["dead_events"].get<int>() == 0) continue;
      std::printf(
          "   %s: peer %zu dead at sample %lld (%lld misses, revived %lld times, last at %lld)\n",
          it.key().c_str(), j, static_cast<long long>(p["dead_at"].get<std::int64_t>()),
          static_cast<long long>(p["misses"].get<std::int64_t>()),
          static_cast<long long>(p["revivals"].get<std::int64_t>()),
          static_cast<long long>(p["revived_at"].get<std::int64_t>()));
    }
  }
  if (nodes.contains("plant") && nodes["plant"].is_object() &&
      nodes["plant"].contains("round_us")) {
    const auto& ru = nodes["plant"]["round_us"];
    std::printf(
        "   plant round (measurement out -> every move in): mean %.0f us, p50 %.0f, p99 %.0f, max "
        "%.0f\n",
        ru["mean"].get<double>(), ru["p50"].get<double>(), ru["p99"].get<double>(),
        ru["max"].get<double>());
  }
}

}  // namespace four_tank_example
