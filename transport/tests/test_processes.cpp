// The distributed runtime as real processes on 127.0.0.1: every test runs four_tank_distributed
// (which forks/execs the plant and one process per controller), with a timeout, and reads its
// JSON report. Each test states what it proves.
#include <dmpc/plants/four_tank/plant.hpp>
#include <dmpc/transport/curve.hpp>
#include <dmpc/transport/zmq_exchange.hpp>

#include <gtest/gtest.h>
#include <nlohmann/json.hpp>
#include <zmq.hpp>

#include <algorithm>
#include <chrono>
#include <cstdio>
#include <cstdlib>
#include <filesystem>
#include <fstream>
#include <iostream>
#include <iterator>
#include <map>
#include <set>
#include <string>
#include <thread>
#include <type_traits>
#include <vector>

#include "../../tests/support/sanitized.hpp"

#include <fcntl.h>
#include <signal.h>
#include <spawn.h>
#include <sys/wait.h>
#include <unistd.h>

extern char** environ;

namespace {

using json = nlohmann::json;
using Clock = std::chrono::steady_clock;
using dmpc::wire::Kind;

// Ports: a per-process window, so that this binary and a sanitizer build running at the same
// time do not probe the same ports (the launcher also skips ports in use).
int next_base_port() {
  static int call = 0;
  return 20000 + static_cast<int>((static_cast<unsigned>(::getpid()) * 7919u) % 2000u) * 20 +
         5 * call++;
}

std::string temp_dir() {
  char tmpl[] = "/tmp/dmpc_zmq_test.XXXXXX";
  const char* d = ::mkdtemp(tmpl);
  return d ? d : "/tmp";
}

struct LauncherRun {
  int exit_code = -1;
  bool timed_out = false;
  json report;
  std::string dir;  // the processes' result files; kept when the test failed
  LauncherRun() = default;
  LauncherRun(LauncherRun&& o) noexcept
      : exit_code(o.exit_code),
        timed_out(o.timed_out),
        report(std::move(o.report)),
        dir(std::move(o.dir)) {
    o.dir.clear();
  }
  LauncherRun& operator=(LauncherRun&&) = delete;
  ~LauncherRun() {
    std::error_code ec;
    if (!dir.empty() && dir != "/tmp" && !::testing::Test::HasFailure())
      std::filesystem::remove_all(dir, ec);
  }
};

pid_t spawn_launcher(const std::vector<std::string>& args) {
  std::vector<char*> argv;
  static const std::string exe = DMPC_FOUR_TANK_DISTRIBUTED;
  argv.push_back(const_cast<char*>(exe.c_str()));
  for (const auto& a : args) argv.push_back(const_cast<char*>(a.c_str()));
  argv.push_back(nullptr);
  pid_t pid = -1;
  if (posix_spawn(&pid, exe.c_str(), nullptr, nullptr, argv.data(), environ) != 0) return -1;
  return pid;
}

// Runs the launcher with `args` (plus report, workdir, quiet, timeouts); `while_running` is
// called repeatedly until it exits (with the work directory, if it takes it). Kills it (and,
// through the parent-death signal, its children) after `timeout`.
template <typename Tick>
LauncherRun run_launcher(std::vector<std::string> args, std::chrono::seconds timeout,
                         Tick while_running) {
  LauncherRun r;
  r.dir = temp_dir();
  const std::string report = r.dir + "/report.json";
  args.insert(args.end(),
              {"--report", report, "--workdir", r.dir, "--quiet", "--base-port",
               std::to_string(next_base_port()), "--timeout-s", std::to_string(timeout.count())});
  const pid_t pid = spawn_launcher(args);
  if (pid <= 0) return r;
  const auto give_up = Clock::now() + timeout + std::chrono::seconds(10);
  for (;;) {
    int status = 0;
    if (waitpid(pid, &status, WNOHANG) == pid) {
      r.exit_code = WIFEXITED(status) ? WEXITSTATUS(status) : 128 + WTERMSIG(status);
      break;
    }
    if (Clock::now() > give_up) {
      kill(pid, SIGKILL);
      waitpid(pid, nullptr, 0);
      r.timed_out = true;
      break;
    }
    if constexpr (std::is_invocable_v<Tick, const std::string&>)
      while_running(r.dir);
    else
      while_running();
  }
  std::ifstream f(report);
  if (f) r.report = json::parse(f, nullptr, false);
  return r;
}

LauncherRun run_launcher(std::vector<std::string> args, std::chrono::seconds timeout) {
  return run_launcher(std::move(args), timeout,
                      [] { std::this_thread::sleep_for(std::chrono::milliseconds(10)); });
}

// The certified four-tank tuning of docs/four_tank.md (q_b to subsystem 1, Np 120, R 1, Riccati
// terminal cost) in front of `args`.
std::vector<std::string> certified_tuning(std::vector<std::string> args) {
  args.insert(args.begin(),
              {"--pairing", "qb", "--np", "120", "--r", "1", "--terminal-cost", "riccati"});
  return args;
}

const json& run_of(const LauncherRun& r, const std::string& scheme) {
  static const json none;
  if (!r.report.is_object()) return none;
  for (const auto& run : r.report["runs"])
    if (run["scheme"] == scheme) return run;
  return none;
}

const json& process(const json& run, const std::string& name) {
  static const json none;
  for (const auto& p : run["processes"])
    if (p["name"] == name) return p;
  return none;
}

// One wire frame as a node would send it (the tests forge and corrupt these).
std::vector<std::uint8_t> encoded_frame(Kind kind, std::uint16_t sender, std::uint32_t incarnation,
                                        std::int64_t sample, const std::vector<double>& payload) {
  dmpc::wire::Header h;
  h.kind = kind;
  h.sender = sender;
  h.incarnation = incarnation;
  h.sample = sample;
  std::vector<std::uint8_t> b;
  dmpc::wire::encode(h, payload.data(), payload.size(), b);
  return b;
}

// -------------------------------------------------------------------------------------------
// No faults: the multi-process closed loop is the in-process one, sample for sample (the same
// arithmetic runs; the wire carries IEEE doubles bit for bit), for both schemes, over the full
// 6000 s schedule. Also the bytes: the plan payload is the in-process payload (Remark 7: n_ui
// numbers for CP-DMPC, Nu n_ui for DMPC), each frame adds 28 bytes, and the kernel's TCP count
// is at least what the frames need.
TEST(Processes, LosslessLoopEqualsInProcessRun) {
  // Deadlines far above any round trip: a miss here would be a fault of the test machine.
  const LauncherRun r = run_launcher({"--scheme", "both", "--samples", "1200", "--deadline-ms",
                                      "3000", "--move-deadline-ms", "4000"},
                                     std::chrono::seconds(60));
  ASSERT_FALSE(r.timed_out);
  ASSERT_EQ(r.exit_code, 0) << r.report.dump(1).substr(0, 4000);
  for (const std::string scheme : {"cpdmpc", "dmpc"}) {
    const json& run = run_of(r, scheme);
    ASSERT_TRUE(run.is_object()) << scheme;
    const auto& c = run["analysis"]["comparison"];
    EXPECT_EQ(c["plant_samples_compared"], 1200) << scheme;
    EXPECT_EQ(c["controller_samples_compared"], 2400) << scheme;
    EXPECT_LE(c["max_abs_u_applied_diff"].get<double>(), 1e-12) << scheme;
    EXPECT_LE(c["max_abs_u_controller_diff"].get<double>(), 1e-12) << scheme;
    EXPECT_LE(c["max_abs_du_diff"].get<double>(), 1e-12) << scheme;
    EXPECT_LE(c["max_abs_level_diff_m"].get<double>(), 1e-12) << scheme;
    EXPECT_EQ(c["first_divergence"], -1) << scheme;
    const auto& f = run["analysis"]["faults"];
    EXPECT_EQ(f["misses_plan"], 0) << scheme;
    EXPECT_EQ(f["misses_move"], 0) << scheme;
    EXPECT_EQ(f["rejected"], 0) << scheme;
    const auto& b = run["analysis"]["bytes_per_sample"];
    const double payload = scheme == "cpdmpc" ? 16.0 : 64.0;  // 2 controllers x (1 | 4) x 8
    EXPECT_EQ(b["in_process_payload"].get<double>(), payload) << scheme;
    EXPECT_EQ(b["plan_payload"].get<double>(), payload) << scheme;
    EXPECT_EQ(b["plan_frames"].get<double>(), payload + 2 * 28.0) << scheme;
    EXPECT_GE(b["tcp_payload_measured"].get<double>(), b["all_frames"].get<double>()) << scheme;
  }
}

// 20 % of every controller's frames (plans to the peer, moves to the plant) dropped at the
// sender with a seeded PRNG: every drop is a miss at its receiver, and nothing else is: misses
// = drops logged by the senders + frames that came too late (stale; none expected on loopback,
// but a loaded machine may produce one). The loop stays within the stated bound of the
// lossless run: every tank level within 0.3 m of it at every sample (worst seen over the full
// 1200 samples, 3 seeds: 0.21 m, tank 3), tracking RMS of h1, h2 within 25 % (worst seen: +5 %).
TEST(Processes, TwentyPercentDropsAreCountedAndStayNearLossless) {
  const LauncherRun r = run_launcher({"--scheme", "both", "--samples", "300", "--deadline-ms", "10",
                                      "--move-deadline-ms", "25", "--drop", "0.2", "--drop-kinds",
                                      "plan,move", "--seed", "7"},
                                     std::chrono::seconds(60));
  ASSERT_FALSE(r.timed_out);
  ASSERT_EQ(r.exit_code, 0) << r.report.dump(1).substr(0, 4000);
  for (const std::string scheme : {"cpdmpc", "dmpc"}) {
    const json& run = run_of(r, scheme);
    ASSERT_TRUE(run.is_object()) << scheme;
    const auto& f = run["analysis"]["faults"];
    const auto drops = f["drops_plan_needed"].get<std::int64_t>() +
                       f["drops_move"].get<std::int64_t>();
    const auto misses = f["misses_plan"].get<std::int64_t>() + f["misses_move"].get<std::int64_t>();
    // 2 controllers x 2 frames x 300 samples, 20 %: about 240.
    EXPECT_GT(drops, 160) << scheme;
    EXPECT_LT(drops, 320) << scheme;
    EXPECT_EQ(misses, drops + f["stale"].get<std::int64_t>()) << scheme << ": " << f.dump();
    EXPECT_EQ(f["rejected"], 0) << scheme;
    const auto& c = run["analysis"]["comparison"];
    EXPECT_GE(c["first_divergence"].get<int>(), 0) << scheme;  // the drops did change the loop
    EXPECT_LE(c["max_abs_level_diff_m"].get<double>(), 0.3) << scheme;
    const auto& t = run["analysis"]["tracking_rms_m"];
    EXPECT_LE(t["multi_process"].get<double>(), 1.25 * t["in_process"].get<double>()) << scheme;
  }
}

// kill -9 of controller 1 at sample 100 (it SIGKILLs itself): controller 0 and the plant run to
// the end, detect the loss (dead after 5 consecutive missed rounds) and report it; until the
// kill the loop is the lossless one.
TEST(Processes, KillNineOfOneControllerOthersContinueAndReport) {
  const LauncherRun r =
      run_launcher({"--scheme", "cpdmpc", "--samples", "300", "--deadline-ms", "30",
                    "--move-deadline-ms", "60", "--die-at", "1:100", "--dead-after", "5"},
                   std::chrono::seconds(60));
  ASSERT_FALSE(r.timed_out);
  ASSERT_EQ(r.exit_code, 0) << r.report.dump(1).substr(0, 4000);
  const json& run = run_of(r, "cpdmpc");
  ASSERT_TRUE(run.is_object());
  EXPECT_EQ(process(run, "controller1")["signal"], SIGKILL);
  for (const std::string name : {"controller0", "plant"}) {
    EXPECT_EQ(process(run, name)["exit_code"], 0) << name;
    EXPECT_EQ(process(run, name)["signal"], 0) << name;
    EXPECT_EQ(process(run, name)["status"], "done") << name;
    const auto& peer = run["nodes"][name]["node"]["peers"][1];
    EXPECT_TRUE(peer["dead"].get<bool>()) << name;
    EXPECT_EQ(peer["dead_events"], 1) << name;
    // Its last frames are of sample 99 (a frame queued just before SIGKILL may be lost too).
    EXPECT_GE(peer["dead_at"].get<int>(), 98 + 4) << name;
    EXPECT_LE(peer["dead_at"].get<int>(), 99 + 5) << name;
    EXPECT_GE(peer["misses"].get<int>(), 199) << name;
  }
  EXPECT_EQ(run["nodes"]["controller0"]["samples_done"], 300);
  EXPECT_EQ(run["nodes"]["plant"]["levels"].size(), 301u);
  EXPECT_GE(run["analysis"]["comparison"]["first_divergence"].get<int>(), 99);
}

// A killed controller restarted by the launcher rejoins: its new hellos are answered, the
// survivors see a new incarnation, accept its plans again (revived) and wait for it; it finishes
// the run. Paced at 3 ms per sample so the restart lands mid-run.
TEST(Processes, RestartedControllerRejoins) {
  const LauncherRun r = run_launcher(
      {"--scheme", "cpdmpc", "--samples", "600", "--deadline-ms", "30", "--move-deadline-ms", "60",
       "--die-at", "1:100", "--dead-after", "3", "--restart-after-ms", "700", "--period-ms", "3"},
      std::chrono::seconds(60));
  ASSERT_FALSE(r.timed_out);
  ASSERT_EQ(r.exit_code, 0) << r.report.dump(1).substr(0, 4000);
  const json& run = run_of(r, "cpdmpc");
  ASSERT_TRUE(run.is_object());
  EXPECT_EQ(process(run, "controller1")["signal"], SIGKILL);
  const json& joiner = run["nodes"]["controller1-rejoin"];
  ASSERT_TRUE(joiner.is_object()) << run["processes"].dump();
  EXPECT_EQ(process(run, "controller1-rejoin")["exit_code"], 0);
  EXPECT_EQ(joiner["status"], "done");
  const int k0 = joiner["first_sample"].get<int>();
  EXPECT_GT(k0, 100);
  EXPECT_LT(k0, 560);
  EXPECT_EQ(joiner["samples_done"].get<int>(), 600 - k0);
  for (const std::string name : {"controller0", "plant"}) {
    const auto& peer = run["nodes"][name]["node"]["peers"][1];
    EXPECT_GE(peer["dead_events"].get<int>(), 1) << name;
    EXPECT_GE(peer["restarts"].get<int>(), 1) << name;
    EXPECT_GE(peer["revivals"].get<int>(), 1) << name;
    EXPECT_GE(peer["revived_at"].get<int>(), k0) << name;
    EXPECT_FALSE(peer["dead"].get<bool>()) << name;
  }
  // The plant applies the joiner's moves again up to the end.
  const auto& arrived = run["nodes"]["plant"]["arrived"];
  ASSERT_EQ(arrived.size(), 600u);
  int from_joiner = 0;
  for (int k = k0 + 5; k < 600; ++k) from_joiner += arrived[static_cast<size_t>(k)][1].get<int>();
  EXPECT_EQ(from_joiner, 600 - (k0 + 5));
}

// The dead-controller policy (issue 13, part 4) on the nonlinear plant: controller 1 is
// SIGKILLed at sample 700 (set-points 0.50 / 0.75 m) and restarted 1.5 s later (about 300
// samples at 5 ms). The plant ramps its pump to the operating point's flow q0 at a full pump
// range per 40 samples once it holds it dead; the survivor declares it dead too and takes that
// ramp as a known input; the joiner starts from the input actually applied. Both schemes, the
// certified tuning of docs/four_tank.md.
TEST(Processes, KilledControllerFallsBackToARampAndTheLoopRecovers) {
  namespace pl = dmpc::plants::four_tank;
  const int K = 1400, die = 700, ramp_samples = 40;
  const LauncherRun r = run_launcher(certified_tuning({"--scheme",
                                                       "both",
                                                       "--samples",
                                                       std::to_string(K),
                                                       "--period-ms",
                                                       "5",
                                                       "--deadline-ms",
                                                       "30",
                                                       "--move-deadline-ms",
                                                       "60",
                                                       "--dead-after",
                                                       "3",
                                                       "--die-at",
                                                       "1:" + std::to_string(die),
                                                       "--restart-after-ms",
                                                       "1500",
                                                       "--fallback",
                                                       "ramp",
                                                       "--fallback-ramp-samples",
                                                       std::to_string(ramp_samples)}),
                                     std::chrono::seconds(90));
  ASSERT_FALSE(r.timed_out);
  ASSERT_EQ(r.exit_code, 0) << r.report.dump(1).substr(0, 4000);
  const auto pairing = pl::Pairing::QbToSubsystem1;
  const pl::FourTankLimits limits;
  const pl::OperatingPoint op = pl::operating_point(pl::FourTankParameters{});
  // The ramp's rate, by hand: subsystem 1's pump range over 40 samples.
  const double rate = pl::inputs_to_subsystem_order(limits.q_max(), pairing)(1) / ramp_samples;
  for (const std::string scheme : {"cpdmpc", "dmpc"}) {
    SCOPED_TRACE(scheme);
    const json& run = run_of(r, scheme);
    ASSERT_TRUE(run.is_object());
    EXPECT_EQ(process(run, "controller1")["signal"], SIGKILL);
    const json& joiner = run["nodes"]["controller1-rejoin"];
    ASSERT_TRUE(joiner.is_object()) << run["processes"].dump();
    EXPECT_EQ(joiner["status"], "done");
    const int k0 = joiner["first_sample"].get<int>();
    EXPECT_GT(k0, die + 100);
    const json& plant = run["nodes"]["plant"];
    const json &u = plant["u"], &arrived = plant["arrived"], &levels = plant["levels"];
    ASSERT_EQ(u.size(), static_cast<size_t>(K));
    ASSERT_EQ(levels.size(), static_cast<size_t>(K + 1));

    // The plant: while controller 1 is silent its input is first held (until the node holds
    // it dead, 3 missed rounds), then follows the ramp rule exactly, and reaches q0 (u = 0).
    int ramped = 0, held = 0;
    for (int k = die - 2; k < k0; ++k) {
      const auto ku = static_cast<size_t>(k);
      if (arrived[ku][1].get<int>() != 0) continue;
      const double before = u[ku - 1][1].get<double>(), now = u[ku][1].get<double>();
      if (now == before && ramped == 0) {
        ++held;
        continue;
      }
      EXPECT_NEAR(now, before + std::clamp(-before, -rate, rate), 1e-12) << k;
      ++ramped;
    }
    EXPECT_LE(held, 4);
    // Every fallback sample of the plant is on the ramp (and the few held ones at the revival,
    // before the joiner's first move, are too: the ramp has ended at 0 by then).
    EXPECT_NEAR(ramped, plant["fallback_samples"][1].get<int>(), 6);
    EXPECT_GE(ramped, 250);
    EXPECT_EQ(u[static_cast<size_t>(k0 - 1)][1].get<double>(), 0.0);  // at q0 before the joiner
    // The survivor held it dead for as many steps as the plant (one round later at most).
    const int survivor = run["nodes"]["controller0"]["steps_with_dead_peer"].get<int>();
    EXPECT_NEAR(survivor, plant["fallback_samples"][1].get<int>(), 4);
    EXPECT_EQ(joiner["steps_with_dead_peer"].get<int>(), 0);

    // The pumps stay within [q_min, q_max] all through.
    for (int k = 0; k < K; ++k) {
      const auto ku = static_cast<size_t>(k);
      const Eigen::Vector2d q =
          op.q +
          pl::inputs_to_plant_order({u[ku][0].get<double>(), u[ku][1].get<double>()}, pairing);
      for (int p = 0; p < 2; ++p) {
        EXPECT_GE(q(p), limits.q_min) << k;
        EXPECT_LE(q(p), limits.q_max()(p)) << k;
      }
    }
    // The band during the outage: every tank within the rig's limits, and the survivor's level
    // h1 within 0.08 m of its set-point (seen 0.041 to 0.050 m; the dead side's h2 is not
    // regulated and drifts by 0.19 m). After the joiner: back on both set-points, within 5 mm
    // over the last 100 samples (seen 1.3e-4 m).
    const Eigen::Vector4d level_max = limits.level_max();
    double survivor_band = 0, settled = 0;
    for (int k = die; k <= K; ++k) {
      const auto ku = static_cast<size_t>(k);
      const Eigen::Vector2d ref = pl::setpoint(5.0 * k);
      for (int t = 0; t < 4; ++t) {
        EXPECT_GE(levels[ku][t].get<double>(), limits.level_min) << k << " tank " << t;
        EXPECT_LE(levels[ku][t].get<double>(), level_max(t)) << k << " tank " << t;
      }
      if (k < k0)
        survivor_band = std::max(survivor_band, std::abs(levels[ku][0].get<double>() - ref(0)));
      if (k >= K - 100)
        for (int i = 0; i < 2; ++i)
          settled = std::max(settled, std::abs(levels[ku][i].get<double>() - ref(i)));
    }
    EXPECT_LE(survivor_band, 0.08);
    EXPECT_LE(settled, 0.005);
  }
}

// Malformed and truncated frames sent from a raw ZeroMQ PUB socket of this test, which every
// node also subscribes to (--inject, --subscribe-all so that even a wrong magic reaches the
// decoder), all through the run: every one is rejected and counted by reason, no node crashes
// (nor on 2 MiB frames from a second socket, which ZeroMQ refuses before the decoder), and the
// loop is still the lossless one to the bit.
TEST(Processes, MalformedFramesAreRejectedCountedAndHarmless) {
  zmq::context_t ctx(1);
  zmq::socket_t pub(ctx, zmq::socket_type::pub);
  pub.set(zmq::sockopt::linger, 0);
  pub.bind("tcp://127.0.0.1:*");
  const std::string endpoint = pub.get(zmq::sockopt::last_endpoint);
  // Frames above ZMQ_MAXMSGSIZE come from a second socket: ZeroMQ treats one as a protocol
  // error and closes that connection for good (libzmq 4.3.4 does not reconnect after it), which
  // would otherwise cut the nodes off from the first socket's frames too.
  zmq::socket_t oversize(ctx, zmq::socket_type::pub);
  oversize.set(zmq::sockopt::linger, 0);
  oversize.bind("tcp://127.0.0.1:*");
  const std::string oversize_endpoint = oversize.get(zmq::sockopt::last_endpoint);
  const std::vector<std::uint8_t> huge(2 << 20, 0x44);

  auto frame = [](Kind kind, std::uint16_t sender, std::int64_t sample, std::vector<double> p,
                  std::uint32_t inc = 0x5EEDu) {
    return encoded_frame(kind, sender, inc, sample, p);
  };
  std::vector<std::vector<std::uint8_t>> bad;
  const auto good = frame(Kind::Plan, 1, 3, {0.5});
  bad.push_back({});                                                          // empty
  bad.push_back(std::vector<std::uint8_t>(good.begin(), good.begin() + 20));  // truncated header
  bad.push_back(std::vector<std::uint8_t>(good.begin(), good.end() - 1));     // truncated payload
  auto seal = [](std::vector<std::uint8_t> b) {
    dmpc::wire::seal(b);
    return b;
  };
  {
    auto b = good;
    b[0] = 'X';
    bad.push_back(seal(b));
  }  // magic
  {
    auto b = good;
    b[4] = 9;
    bad.push_back(seal(b));
  }  // version
  {
    auto b = good;
    b[5] = 77;
    bad.push_back(seal(b));
  }                                                  // kind
  bad.push_back(frame(Kind::Plan, 9, 3, {0.5}));     // sender range
  bad.push_back(frame(Kind::Plan, 1, 3, {0.5}, 0));  // incarnation 0
  bad.push_back(frame(Kind::Plan, 1, -4, {0.5}));    // sample
  {
    auto b = frame(Kind::Plan, 1, 3, {0.5});
    b[31] = 0x7F;
    b[30] = 0xF0;
    bad.push_back(seal(b));
  }  // Inf
  {
    auto b = good;
    b[26] ^= 1;
    bad.push_back(b);
  }  // checksum
  {
    auto b = good;
    b.push_back(0);
    bad.push_back(seal(b));
  }                                                                        // trailing byte
  bad.push_back(frame(Kind::Plan, 1, 3, std::vector<double>(5000, 1.0)));  // count too long
  bad.push_back(frame(Kind::Plan, 1, 3, {0.5, 0.5, 0.5}));                 // wrong size (node 0)
  bad.push_back(frame(Kind::Move, 0, 3, {0.5, 0.5}));                      // wrong size (plant)
  bad.push_back(frame(Kind::Hello, 1, 0, {1.0}));                          // bad hello
  bad.push_back(frame(Kind::Hello, 0, 0, {0.5, 0.0, 0.0, 1.0}));           // bad hello
  bad.push_back(frame(Kind::Plan, 1, 3, {0.5}));                           // unknown incarnation
  bad.push_back(frame(Kind::Plan, 0, 3, {0.5}));                           // own id at node 0
  bad.push_back(frame(Kind::Move, 2, 3, {0.5}));                           // own id at the plant
  bad.push_back(frame(Kind::Measurement, 2, 3, {1, 2, 3, 4, 5, 6}));       // unknown incarnation

  std::size_t n = 0;
  std::int64_t sent = 0;
  auto inject = [&] {
    const auto& b = bad[n++ % bad.size()];
    if (n % bad.size() == 0) {
      pub.send(zmq::buffer(good), zmq::send_flags::sndmore);  // a two-part message
      pub.send(zmq::buffer(good), zmq::send_flags::none);
      if (n % (20 * bad.size()) == 0) oversize.send(zmq::buffer(huge), zmq::send_flags::none);
    } else {
      pub.send(zmq::buffer(b), zmq::send_flags::none);
    }
    ++sent;
    std::this_thread::sleep_for(std::chrono::microseconds(300));
  };
  const LauncherRun r =
      run_launcher({"--scheme", "cpdmpc", "--samples", "400", "--deadline-ms", "3000",
                    "--move-deadline-ms", "4000", "--period-ms", "2", "--subscribe-all", "--inject",
                    endpoint + "," + oversize_endpoint},
                   std::chrono::seconds(60), inject);
  ASSERT_FALSE(r.timed_out);
  ASSERT_EQ(r.exit_code, 0) << r.report.dump(1).substr(0, 4000);
  const json& run = run_of(r, "cpdmpc");
  ASSERT_TRUE(run.is_object());
  for (const auto& p : run["processes"]) {
    EXPECT_EQ(p["exit_code"], 0) << p.dump();
    EXPECT_EQ(p["signal"], 0) << p.dump();
  }
  const auto& c = run["analysis"]["comparison"];
  EXPECT_LE(c["max_abs_u_applied_diff"].get<double>(), 1e-12);
  EXPECT_LE(c["max_abs_level_diff_m"].get<double>(), 1e-12);
  EXPECT_EQ(run["analysis"]["faults"]["misses_plan"], 0);
  // Reasons every node must have seen (they do not depend on who receives the frame) ...
  const char* structural[] = {"truncated",       "bad_magic",    "bad_version",  "too_long",
                              "length_mismatch", "bad_checksum", "unknown_kind", "bad_sender",
                              "bad_incarnation", "bad_sample",   "non_finite",   "multipart"};
  std::set<std::string> seen;
  for (const std::string name : {"controller0", "controller1", "plant"}) {
    const auto& rej = run["nodes"][name]["node"]["rejected"];
    for (const char* reason : structural)
      EXPECT_GT(rej[reason].get<int>(), 0) << name << " " << reason;
    for (auto it = rej.begin(); it != rej.end(); ++it)
      if (it.value().get<int>() > 0) seen.insert(it.key());
  }
  // ... and, over the nodes, every reason there is (but wrong_connection, which needs CURVE:
  // test_zmq_curve).
  for (int reason = 1; reason < dmpc::wire::kRejectReasons; ++reason) {
    const auto why = static_cast<dmpc::wire::Reject>(reason);
    if (why == dmpc::wire::Reject::WrongConnection) continue;
    EXPECT_TRUE(seen.count(dmpc::wire::to_string(why))) << dmpc::wire::to_string(why);
  }
  EXPECT_GT(sent, 100);
}

// -------------------------------------------------------------------------------------------
// Authenticated links: the launcher with --curve-keys (the keys written by --curve-keygen). The
// loop is still the in-process one to the bit, while sockets of this test process without a
// listed key try both ways in:
//  * readers subscribe to every node's PUB, one with a CURVE key pair of its own, one without
//    CURVE: they read nothing. A reader holding controller 0's key pair, which controller 1 and
//    the plant list, reads controller 1's plans and the plant's measurements: the readers work.
//  * every node also connects to two publishers of this test (--inject, --inject-keys). One
//    holds the plant's key pair and sends plans and moves with a bad checksum: every node
//    rejects them (bad_checksum), so a link with the listed key does deliver. The other claims
//    to be controller 1 (its public key is listed for it, its key pair is its own) and sends
//    hellos and plans of a new incarnation of controller 1, and frames of a sender 9: none of
//    them arrives (no bad_sender, no restart of controller 1); its handshakes fail.
TEST(Processes, CurveLinksShutOutProcessesWithoutAListedKey) {
  ASSERT_TRUE(dmpc::curve_available());
  const std::string keys = temp_dir() + "/keys";
  {
    const pid_t pid = spawn_launcher({"--curve-keygen", keys});
    ASSERT_GT(pid, 0);
    int status = 0;
    ASSERT_EQ(waitpid(pid, &status, 0), pid);
    ASSERT_TRUE(WIFEXITED(status) && WEXITSTATUS(status) == 0);
  }
  auto key_file = [](const std::string& path) {
    std::string k;
    std::ifstream(path) >> k;
    return k;
  };
  const int plant = 2;
  std::vector<std::string> pub_key;
  for (int i = 0; i <= plant; ++i)
    pub_key.push_back(key_file(dmpc::curve_public_key_file(keys, i)));
  const std::string plant_secret = key_file(dmpc::curve_secret_key_file(keys, plant));
  const std::string c0_secret = key_file(dmpc::curve_secret_key_file(keys, 0));
  for (const auto& k : pub_key) ASSERT_EQ(k.size(), 40u);
  ASSERT_EQ(dmpc::curve_public_key(plant_secret), pub_key[plant]);

  zmq::context_t ctx(1);
  auto publisher = [&ctx](const std::string& secret) {
    zmq::socket_t s(ctx, zmq::socket_type::pub);
    s.set(zmq::sockopt::linger, 0);
    s.set(zmq::sockopt::curve_server, true);
    s.set(zmq::sockopt::curve_secretkey, secret);
    s.bind("tcp://127.0.0.1:*");
    return s;
  };
  zmq::socket_t keyed = publisher(plant_secret);
  zmq::socket_t impostor = publisher(dmpc::make_curve_keypair().secret_key);
  const std::string inject = keyed.get(zmq::sockopt::last_endpoint) + "," +
                             impostor.get(zmq::sockopt::last_endpoint);
  auto frame = [](Kind kind, std::uint16_t sender, std::uint32_t inc, std::int64_t sample,
                  const std::vector<double>& p) {
    return encoded_frame(kind, sender, inc, sample, p);
  };
  auto corrupt = [](std::vector<std::uint8_t> b) {
    b[b.size() - 5] ^= 1;  // the payload's last byte: a bad checksum
    return b;
  };
  const std::vector<std::vector<std::uint8_t>> keyed_frames = {
      corrupt(frame(Kind::Plan, 1, 1, 3, {0.5})), corrupt(frame(Kind::Move, 0, 1, 3, {0.5}))};
  std::vector<std::vector<std::uint8_t>> impostor_frames = {
      frame(Kind::Hello, 1, 0xBAD, 0, {0.0, 0.0, 0.0, 1.0}), frame(Kind::Plan, 9, 0xBAD, 3, {0.5}),
      frame(Kind::Move, 9, 0xBAD, 3, {0.5})};

  // The readers: connected once the launcher has written the endpoints.
  zmq::socket_t own_key(ctx, zmq::socket_type::sub), no_curve(ctx, zmq::socket_type::sub),
      listed(ctx, zmq::socket_type::sub);
  const auto intruder = dmpc::make_curve_keypair();
  own_key.set(zmq::sockopt::curve_publickey, intruder.public_key);
  own_key.set(zmq::sockopt::curve_secretkey, intruder.secret_key);
  listed.set(zmq::sockopt::curve_publickey, pub_key[0]);
  listed.set(zmq::sockopt::curve_secretkey, c0_secret);
  for (auto* s : {&own_key, &no_curve, &listed}) {
    s->set(zmq::sockopt::linger, 0);
    s->set(zmq::sockopt::subscribe, "");
  }
  bool connected = false;
  std::int64_t read_own_key = 0, read_no_curve = 0, read_listed = 0, read_listed_plans = 0,
               sent = 0;
  auto tick = [&](const std::string& dir) {
    if (!connected) {
      const json e = [&] {
        std::ifstream f(dir + "/cpdmpc-endpoints.json");
        return f ? json::parse(f, nullptr, false) : json();
      }();
      if (e.is_object() && e["endpoints"].size() == 3) {
        for (int i = 0; i <= plant; ++i) {
          const std::string endpoint = e["endpoints"][static_cast<size_t>(i)];
          own_key.set(zmq::sockopt::curve_serverkey, pub_key[static_cast<size_t>(i)]);
          own_key.connect(endpoint);
          no_curve.connect(endpoint);
        }
        for (int i : {1, plant}) {  // controller 1 and the plant list controller 0's key
          listed.set(zmq::sockopt::curve_serverkey, pub_key[static_cast<size_t>(i)]);
          listed.connect(e["endpoints"][static_cast<size_t>(i)].get<std::string>());
        }
        connected = true;
      }
    }
    for (const auto& f : keyed_frames) keyed.send(zmq::buffer(f), zmq::send_flags::dontwait);
    impostor_frames.push_back(frame(Kind::Plan, 1, 0xBAD, sent, {0.5}));  // controller 1, new
    for (const auto& f : impostor_frames) impostor.send(zmq::buffer(f), zmq::send_flags::dontwait);
    impostor_frames.pop_back();
    ++sent;
    zmq::message_t m;
    while (own_key.recv(m, zmq::recv_flags::dontwait)) ++read_own_key;
    while (no_curve.recv(m, zmq::recv_flags::dontwait)) ++read_no_curve;
    while (listed.recv(m, zmq::recv_flags::dontwait)) {
      ++read_listed;
      const auto d = dmpc::wire::decode(m.data(), m.size(), {3, 4096});
      if (d.ok() && d.header.kind == Kind::Plan && d.header.sender == 1) ++read_listed_plans;
    }
    std::this_thread::sleep_for(std::chrono::milliseconds(2));
  };
  const LauncherRun r =
      run_launcher({"--scheme", "cpdmpc", "--samples", "400", "--deadline-ms", "3000",
                    "--move-deadline-ms", "4000", "--period-ms", "5", "--curve-keys", keys,
                    "--inject", inject, "--inject-keys", pub_key[plant] + "," + pub_key[1]},
                   std::chrono::seconds(60), tick);
  ASSERT_FALSE(r.timed_out);
  ASSERT_EQ(r.exit_code, 0) << r.report.dump(1).substr(0, 4000);
  const json& run = run_of(r, "cpdmpc");
  ASSERT_TRUE(run.is_object());
  const auto& c = run["analysis"]["comparison"];
  EXPECT_EQ(c["plant_samples_compared"], 400);
  EXPECT_LE(c["max_abs_u_applied_diff"].get<double>(), 1e-12);
  EXPECT_LE(c["max_abs_u_controller_diff"].get<double>(), 1e-12);
  EXPECT_LE(c["max_abs_level_diff_m"].get<double>(), 1e-12);
  EXPECT_EQ(c["first_divergence"], -1);
  EXPECT_EQ(run["analysis"]["faults"]["misses_plan"], 0);
  EXPECT_EQ(run["analysis"]["faults"]["misses_move"], 0);
  EXPECT_TRUE(connected);
  EXPECT_GT(sent, 100);
  EXPECT_GT(read_listed, 10);        // to a listed key: the plant's measurements, ...
  EXPECT_GT(read_listed_plans, 10);  // ... and controller 1's plans
  EXPECT_EQ(read_own_key, 0);
  EXPECT_EQ(read_no_curve, 0);
  for (const std::string name : {"controller0", "controller1", "plant"}) {
    const auto& n = run["nodes"][name]["node"];
    EXPECT_EQ(n["curve"]["enabled"], true) << name;
    EXPECT_GT(n["rejected"]["bad_checksum"].get<int>(), 0) << name;  // the keyed publisher
    EXPECT_EQ(n["rejected"]["bad_sender"], 0) << name;               // the impostor: nothing
    EXPECT_EQ(n["rejected"]["unknown_incarnation"], 0) << name;
    EXPECT_EQ(n["rejected"]["wrong_size"], 0) << name;
    EXPECT_GT(n["handshake_failures"].get<int>(), 0) << name;
    EXPECT_GE(n["curve"]["refused"].get<int>(), 1) << name;  // the reader with its own key
    for (const auto& p : n["peers"])
      if (p.is_object()) {
        EXPECT_EQ(p["restarts"], 0) << name;
      }
  }
  EXPECT_GE(run["nodes"]["controller0"]["node"]["peers"][1]["accepted"]["plan"].get<int>(), 399);
  std::error_code ec;
  if (!::testing::Test::HasFailure())
    std::filesystem::remove_all(std::filesystem::path(keys).parent_path(), ec);
}

// The soak's memory bound (below): no process that lived through >= 750 monitored samples
// grows by more than its history plus 1 MiB between its first record after warm-up and its
// last.
void check_memory_is_flat(const nlohmann::json& soak) {
  const long margin_kib = 1024;
  int checked = 0;
  std::map<std::string, std::pair<int, long>> first;  // after warm-up: sample, KiB
  for (const auto& rec : soak["rss"])
    for (auto it = rec["kib"].begin(); it != rec["kib"].end(); ++it)
      if (!first.count(it.key()) && rec["sample"].get<int>() >= 500)
        first[it.key()] = {rec["sample"].get<int>(), it.value().get<long>()};
  for (auto it = soak["memory"].begin(); it != soak["memory"].end(); ++it) {
    if (!first.count(it.key())) continue;
    const auto [k_first, kib_first] = first[it.key()];
    const int k_last = it.value()["last_sample"].get<int>();
    if (k_last - k_first < 750) continue;
    const long history_kib = (it.key() == "plant" ? 64 : 16) * (k_last - k_first) / 1024 + 1;
    EXPECT_LE(it.value()["last_kib"].get<long>() - kib_first, history_kib + margin_kib)
        << it.key() << ": " << it.value().dump();
    ++checked;
  }
  EXPECT_GE(checked, 4) << soak["memory"].dump();  // the launcher, the plant, 2+ controllers
}

// The soak (scripts/soak.sh, docs/faults.md "Soak") shortened: 3000 samples paced at 10 ms, the
// certified tuning of docs/four_tank.md, 5 % of the plans lost; the launcher SIGKILLs (kill -9
// from outside) controller 0 at sample 600 (the set-point switch, in the transient), controller
// 1 at 1600 and controller 0's joiner at 2600, and restarts each 300 ms later; it samples every
// process's VmRSS every 250 samples. Generous deadlines (plans 30 ms, moves 60 ms) for a loaded
// 2-core machine.
TEST(Processes, SoakShortRepeatedKillsRejoinMemoryFlatTracking) {
  const int K = 3000;
  const LauncherRun r = run_launcher(certified_tuning({"--scheme",
                                                       "cpdmpc",
                                                       "--samples",
                                                       std::to_string(K),
                                                       "--period-ms",
                                                       "10",
                                                       "--drop",
                                                       "0.05",
                                                       "--deadline-ms",
                                                       "30",
                                                       "--move-deadline-ms",
                                                       "60",
                                                       "--dead-after",
                                                       "3",
                                                       "--kill-every",
                                                       "1000",
                                                       "--kill-first",
                                                       "600",
                                                       "--restart-after-ms",
                                                       "300",
                                                       "--monitor-every",
                                                       "250"}),
                                     std::chrono::seconds(90));
  ASSERT_FALSE(r.timed_out);
  ASSERT_EQ(r.exit_code, 0) << r.report.dump(1).substr(0, 4000);
  const json& run = run_of(r, "cpdmpc");
  ASSERT_TRUE(run.is_object());
  const json& soak = run["soak"];
  ASSERT_TRUE(soak.is_object()) << run.dump(1).substr(0, 2000);

  // The kills: three, by the launcher, at the samples asked for (it polls every 5 ms, a sample
  // is 10 ms: a few samples late at most on a loaded machine), each followed by a joiner whose
  // moves reach the plant again within 300 samples (3 s: the 300 ms restart and the rejoin).
  const std::vector<std::string> killed = {"controller0", "controller1", "controller0-rejoin"};
  ASSERT_EQ(soak["kills"].size(), 3u) << soak["kills"].dump();
  for (size_t n = 0; n < 3; ++n) {
    const json& kill = soak["kills"][n];
    const int k = kill["sample"].get<int>(), at = 600 + 1000 * static_cast<int>(n);
    EXPECT_GE(k, at);
    EXPECT_LE(k, at + 20);
    EXPECT_EQ(kill["process"], killed[n]);
    EXPECT_EQ(process(run, killed[n])["signal"], SIGKILL);
    ASSERT_TRUE(kill["moves_back_at"].is_number()) << kill.dump();
    const int lost = kill["moves_lost_from"].get<int>(), back = kill["moves_back_at"].get<int>();
    EXPECT_GE(lost, k - 2) << kill.dump();
    EXPECT_GT(back, lost + 3) << kill.dump();  // the 300 ms restart alone is 30 samples
    EXPECT_LT(back, k + 300) << kill.dump();
  }
  // The restarts: three joiners; the two not killed ran to the end from their first sample.
  ASSERT_EQ(soak["restarts"].size(), 3u) << soak["restarts"].dump();
  const std::vector<std::string> joiners = {"controller0-rejoin", "controller1-rejoin",
                                            "controller0-rejoin2"};
  for (size_t n = 0; n < 3; ++n) EXPECT_EQ(soak["restarts"][n]["process"], joiners[n]);
  for (size_t n = 1; n < 3; ++n) {
    const json& j = soak["restarts"][n];
    EXPECT_EQ(j["exit_code"], 0) << j.dump();
    EXPECT_EQ(j["status"], "done") << j.dump();
    const int k0 = j["first_sample"].get<int>();
    EXPECT_GT(k0, soak["kills"][n]["sample"].get<int>());
    EXPECT_EQ(run["nodes"][joiners[n]]["samples_done"].get<int>(), K - k0);
  }
  EXPECT_EQ(process(run, "plant")["exit_code"], 0);

  // Memory: no process that lived through >= 750 monitored samples grows by more than its
  // history (the plant keeps 64 bytes a sample, a controller 16) plus 1 MiB between its first
  // record after warm-up (>= 500 samples in) and its last. Seen: the plant +216 KiB over 2000
  // samples, a controller at most +112 KiB. A leak of 1 KiB a round fails it.
  // Under AddressSanitizer resident memory says nothing about leaks (freed blocks wait in its
  // quarantine, up to 256 MB, and its shadow pages grow with use: the launcher gained 5.9 MB in
  // one such run); there LeakSanitizer checks every process that exits normally instead.
  if (dmpc_test::kSanitized) {
    std::cout << "[ SKIPPED  ] memory bound: AddressSanitizer build\n";
  } else {
    check_memory_is_flat(soak);
  }

  // Missed rounds: counted; outside the outages a move misses its 60 ms deadline in at most
  // 1 % of the rounds; the outages (rounds without the dead controller's move) are counted
  // apart, a few rounds each at least (a round waits 60 ms for the dead one's move until the
  // plant declares it dead).
  const json& m = soak["missed_rounds"];
  EXPECT_EQ(m["plant_rounds"], K);
  EXPECT_LE(m["plant_outside_outages"].get<int>(), K / 100) << m.dump();
  EXPECT_GE(m["outage_rounds"].get<int>(), 3 * 3) << m.dump();
  EXPECT_LE(m["outage_rounds"].get<int>(), 3 * 300) << m.dump();
  // The 5 % plan loss is there and counted. Only processes that ended write their drop log
  // (not the killed ones): 2.5 % to 7.5 % of the plans the two last joiners sent (about 1600,
  // so 80 +- 9 expected).
  int sent = 0;
  for (size_t n = 1; n < 3; ++n) sent += run["nodes"][joiners[n]]["samples_done"].get<int>();
  EXPECT_GE(sent, 1000);
  EXPECT_GE(m["plan_drops"].get<int>(), sent / 40) << m.dump();
  EXPECT_LE(m["plan_drops"].get<int>(), sent * 3 / 40) << m.dump();
  EXPECT_GE(m["plan_misses"].get<int>(), m["plan_drops"].get<int>()) << m.dump();

  // Tracking. Through the kill in the transient the loop tracks as well as the in-process one
  // without loss or kills (RMS of h1, h2 within 25 %; seen: 0.97 to 1.00 of it). From sample
  // 1000 (the switch at 600 settled) through the kills at steady state, h1 and h2 stay within
  // 0.01 m of (0.50, 0.75) (seen: 8e-5 m), and every block between kills ends recovered: mean
  // error over its last tenth below 5 mm (seen: 1.3e-4 m).
  const auto& t = run["analysis"]["tracking_rms_m"];
  EXPECT_LE(t["multi_process"].get<double>(), 1.25 * t["in_process"].get<double>());
  const json& levels = run["nodes"]["plant"]["levels"];
  ASSERT_EQ(levels.size(), static_cast<size_t>(K + 1));
  double worst = 0;
  for (int k = 1000; k <= K; ++k)
    for (int i = 0; i < 2; ++i) {
      const double ref = i == 0 ? 0.50 : 0.75;  // four_tank::setpoint after 3000 s
      worst = std::max(worst, std::abs(levels[static_cast<size_t>(k)][i].get<double>() - ref));
    }
  EXPECT_LE(worst, 0.01);
  ASSERT_EQ(soak["blocks"].size(), 4u);  // 1 | 600 | 1600 | 2600 .. 3000
  for (const auto& b : soak["blocks"])
    for (int i = 0; i < 2; ++i)
      EXPECT_LE(b["mae_last_tenth_m"][i].get<double>(), 0.005) << b.dump();
  ASSERT_EQ(soak["phases"].size(), 3u);  // 0.65 | 0.30 | (0.50, 0.75)
  // The pumps stay within [q_min, q_max].
  EXPECT_LE(soak["max_pump_bound_violation_m3_per_h"].get<double>(), 0.0);
}

// The soak options are checked before anything starts, each error naming its option.
TEST(Processes, SoakOptionsAreValidatedByName) {
  const std::vector<std::pair<std::vector<std::string>, std::string>> cases = {
      {{"--kill-every", "500", "--samples", "400", "--restart-after-ms", "10", "--monitor-every",
        "100"},
       "kill-every"},
      {{"--kill-every", "100", "--samples", "400", "--monitor-every", "100"}, "kill-every"},
      {{"--kill-every", "100", "--samples", "400", "--restart-after-ms", "10"}, "kill-every"},
      {{"--kill-every", "100", "--samples", "400", "--restart-after-ms", "10", "--monitor-every",
        "100", "--die-at", "1:50"},
       "kill-every"},
      {{"--kill-controller", "2"}, "kill-controller"},
      {{"--kill-first", "100"}, "kill-first"},
      {{"--kill-every", "100", "--kill-first", "500", "--samples", "400", "--restart-after-ms",
        "10", "--monitor-every", "100"},
       "kill-first"},
      {{"--monitor-every", "-1"}, "monitor-every"},
      {{"--samples", "3000", "--period-ms", "20", "--timeout-s", "60"}, "timeout-s"}};
  for (const auto& [args, option] : cases) {
    const std::string dir = temp_dir(), err = dir + "/stderr";
    std::vector<std::string> a = args;
    a.insert(a.end(), {"--scheme", "cpdmpc", "--quiet", "--workdir", dir});
    std::vector<char*> argv;
    static const std::string exe = DMPC_FOUR_TANK_DISTRIBUTED;
    argv.push_back(const_cast<char*>(exe.c_str()));
    for (const auto& x : a) argv.push_back(const_cast<char*>(x.c_str()));
    argv.push_back(nullptr);
    posix_spawn_file_actions_t fa;
    posix_spawn_file_actions_init(&fa);
    posix_spawn_file_actions_addopen(&fa, 2, err.c_str(), O_WRONLY | O_CREAT | O_TRUNC, 0600);
    pid_t pid = -1;
    ASSERT_EQ(posix_spawn(&pid, exe.c_str(), &fa, nullptr, argv.data(), environ), 0);
    posix_spawn_file_actions_destroy(&fa);
    int status = 0;
    waitpid(pid, &status, 0);
    std::ifstream f(err);
    const std::string text((std::istreambuf_iterator<char>(f)), std::istreambuf_iterator<char>());
    EXPECT_TRUE(WIFEXITED(status) && WEXITSTATUS(status) != 0) << option;
    EXPECT_NE(text.find(option), std::string::npos) << option << ": " << text;
    std::error_code ec;
    std::filesystem::remove_all(dir, ec);
  }
}

}  // namespace
