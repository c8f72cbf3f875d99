// four_tank_distributed: the four-tank closed loop of the paper's section 5.1 with each local
// controller in its own process and the plant in another, over ZeroMQ on 127.0.0.1, next to the
// same loop in one process (dmpc::DistributedMpc). Unconstrained CP-DMPC and DMPC on the
// linearised ZOH model, the nonlinear CVODE plant, Np = 15, Nu = 4, Q = 1, R = 0.01, beta = 0.1,
// Ts = 5 s, set-points of dmpc::plants::setpoint (r(k+1) held over the horizon).
//
//   four_tank_distributed [--scheme both] [--samples 1200] [--drop 0.2] [--die-at 1:200] ...
//
// The launcher forks/execs itself as `--role plant` and `--role controller --id i`, each with
// an alarm (--timeout-s) so that every process ends by itself, waits for them, runs the
// in-process loop and reports moves, levels, misses and bytes (text; JSON with --report).
// docs/distributed.md has the protocol and the measured figures.
#include <dmpc/control/controller.hpp>
#include <dmpc/plants/four_tank.hpp>
#include <dmpc/transport/zmq_exchange.hpp>

#include <CLI/CLI.hpp>
#include <nlohmann/json.hpp>

#include <algorithm>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <fstream>
#include <iostream>
#include <map>
#include <sstream>
#include <thread>

#include <arpa/inet.h>
#include <netinet/in.h>
#include <signal.h>
#include <spawn.h>
#include <sys/prctl.h>
#include <sys/socket.h>
#include <sys/wait.h>
#include <unistd.h>

extern char** environ;

namespace {

namespace pl = dmpc::plants;
using json = nlohmann::json;
using dmpc::wire::Kind;
using Clock = std::chrono::steady_clock;
using ms = std::chrono::milliseconds;

// Exit codes of the node processes.
constexpr int kExitOk = 0, kExitUsage = 2, kExitHandshake = 3, kExitPlantLost = 4,
              kExitError = 5, kExitBind = 6;

struct Options {
  std::string role = "launcher";
  int id = 0;
  std::string scheme = "both";
  std::string pairing = "qa";
  int np = 15;
  double r = 0.01;
  std::string terminal_cost = "none";
  int samples = 1200;
  int base_port = 5600;
  std::vector<std::string> endpoints;
  std::string bind;
  int deadline_ms = 200;
  int move_deadline_ms = -1;  // plant's wait for moves; default deadline + 100
  int plant_timeout_ms = 5000;
  int handshake_timeout_ms = 10000;
  int dead_after = 5;
  double drop = 0.0;
  std::vector<std::string> drop_kinds{"plan"};
  std::uint64_t seed = 1;
  double delay_ms = 0.0;
  std::vector<std::string> die_at;  // launcher: "controller:sample"
  std::int64_t die_at_sample = -1;  // controller role
  int restart_after_ms = -1;
  std::vector<std::string> inject;
  bool subscribe_all = false;
  double period_ms = 0.0;
  int timeout_s = 60;
  std::string workdir;
  std::string out;
  std::string report;
  bool rejoin = false;
  bool quiet = false;
};

// ------------------------------------------------------------------------------ the problem
struct Problem {
  pl::FourTankParameters p;
  pl::Pairing pairing = pl::Pairing::QaToSubsystem1;
  dmpc::Scheme scheme = dmpc::Scheme::PlanningSet;
  double Ts = 5.0;
  dmpc::CoupledModel<double> model;
  dmpc::Tuning<double> tuning;
  pl::OperatingPoint op;
  int N = 0;

  Problem(const Options& o, const std::string& scheme_name) {
    pairing = o.pairing == "qb" ? pl::Pairing::QbToSubsystem1 : pl::Pairing::QaToSubsystem1;
    scheme = dmpc::parse_scheme(scheme_name, "scheme");
    model = pl::subsystem_model_zoh(p, pairing, Ts);
    tuning = dmpc::Tuning<double>::uniform(model, dmpc::Horizon::make(o.np, 4), 1.0, o.r, 0.1);
    if (o.terminal_cost == "riccati") tuning.terminal_cost = dmpc::TerminalCost::Riccati;
    op = pl::operating_point(p);
    N = static_cast<int>(model.subsystems());
  }
  // Deviation state in subsystem order (x1, x3 | x2, x4), as the plant header defines it.
  Eigen::Vector4d state(const Eigen::Vector4d& h) const { return pl::states_to_subsystem_order(h - op.h); }
  // Output reference of sample k: r(k+1) (conventions section 6), as a deviation.
  Eigen::Vector2d reference(std::int64_t k) const {
    return pl::setpoint(static_cast<double>(k + 1) * Ts) - op.h.head<2>();
  }
  Eigen::Vector2d flows(const Eigen::Vector2d& u_subsystem) const {
    return op.q + pl::inputs_to_plant_order(u_subsystem, pairing);
  }
  std::vector<dmpc::Index> message_sizes() const {
    std::vector<dmpc::Index> s;
    for (int j = 0; j < N; ++j) s.push_back(dmpc::LocalController<double>::make(model, j, tuning, scheme).message_size());
    return s;
  }
};

// ------------------------------------------------------------------------------ JSON helpers
json tcp_json(const dmpc::TcpCounters& a, const dmpc::TcpCounters& b) {
  return {{"bytes_sent", b.bytes_sent - a.bytes_sent},
          {"bytes_received", b.bytes_received - a.bytes_received},
          {"segments_out", b.segments_out - a.segments_out},
          {"segments_in", b.segments_in - a.segments_in},
          {"header_bytes_out", b.header_bytes_out - a.header_bytes_out},
          {"connections", b.connections}};
}

json node_json(const dmpc::ZmqNode& node, const dmpc::TcpCounters& tcp0) {
  const auto& s = node.stats();
  json j;
  json rej = json::object();
  for (int r = 1; r < dmpc::wire::kRejectReasons; ++r)
    rej[dmpc::wire::to_string(static_cast<dmpc::wire::Reject>(r))] = s.rejected[static_cast<size_t>(r)];
  j["rejected"] = rej;
  j["rejected_total"] = s.rejected_total();
  j["ignored"] = s.ignored;
  j["before_hello"] = s.before_hello;
  json sent = json::object(), dropped = json::object();
  for (int k = 1; k < dmpc::wire::kKindSlots; ++k) {
    const auto kk = static_cast<size_t>(k);
    sent[dmpc::wire::to_string(static_cast<Kind>(k))] = {
        {"frames", s.sent_frames[kk]}, {"bytes", s.sent_bytes[kk]}, {"payload_bytes", s.sent_payload_bytes[kk]}};
    dropped[dmpc::wire::to_string(static_cast<Kind>(k))] = s.dropped[kk];
  }
  j["sent"] = sent;
  j["dropped"] = dropped;
  json log = json::array();
  for (const auto& d : s.drop_log) log.push_back({dmpc::wire::to_string(d.first), d.second});
  j["drop_log"] = log;
  j["delayed"] = s.delayed;
  json peers = json::array();
  for (int i = 0; i < static_cast<int>(s.peers.size()); ++i) {
    if (i == node.id()) {
      peers.push_back(nullptr);
      continue;
    }
    const auto& p = s.peers[static_cast<size_t>(i)];
    json acc = json::object();
    for (int k = 1; k < dmpc::wire::kKindSlots; ++k)
      acc[dmpc::wire::to_string(static_cast<Kind>(k))] = p.accepted[static_cast<size_t>(k)];
    peers.push_back({{"accepted", acc}, {"misses", p.misses}, {"stale", p.stale}, {"early", p.early},
                     {"overflow", p.overflow}, {"dead", p.dead}, {"left", p.left}, {"left_at", p.left_at},
                     {"dead_events", p.dead_events}, {"revivals", p.revivals},
                     {"restarts", p.restarts}, {"dead_at", p.dead_at}, {"revived_at", p.revived_at}});
  }
  j["peers"] = peers;
  j["tcp"] = tcp_json(tcp0, s.tcp);
  j["incarnation"] = node.incarnation();
  return j;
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

// Node `id` of the deployment (controllers 0..N-1, the plant N): linked to its neighbourhood.
dmpc::NodeSettings node_settings(const Options& o, const Problem& pb, int id, std::vector<Kind> subscribe) {
  dmpc::NodeSettings s;
  s.id = id;
  s.endpoints = o.endpoints;
  s.links = dmpc::neighbourhood_links(pb.model, id, pb.N);
  s.bind = o.bind;
  s.extra_connect = o.inject;
  if (!o.subscribe_all) s.subscribe = std::move(subscribe);
  s.dead_after = o.dead_after;
  s.faults.drop_probability = o.drop;
  s.faults.seed = o.seed;
  s.faults.delay = std::chrono::microseconds(static_cast<std::int64_t>(o.delay_ms * 1000.0));
  s.faults.kinds.clear();
  for (const auto& k : o.drop_kinds) {
    if (k == "plan") s.faults.kinds.push_back(Kind::Plan);
    else if (k == "move") s.faults.kinds.push_back(Kind::Move);
    else throw dmpc::InvalidArgument("drop-kinds", "'" + k + "' is not plan or move");
  }
  s.log = !o.quiet;
  return s;
}

void become_child(int timeout_s) {
  // Every node process ends by itself: SIGALRM's default action terminates it, and it dies
  // with the launcher (Linux parent-death signal).
  alarm(static_cast<unsigned>(timeout_s));
  prctl(PR_SET_PDEATHSIG, SIGKILL);
  if (getppid() == 1) _exit(kExitError);
}

// ------------------------------------------------------------------------------ controller
int run_controller(const Options& o) {
  become_child(o.timeout_s);
  const Problem pb(o, o.scheme);
  const int plant = pb.N, me = o.id;
  if (me < 0 || me >= pb.N) return kExitUsage;
  if (static_cast<int>(o.endpoints.size()) != pb.N + 1) {
    std::cerr << "controller: --endpoints needs " << pb.N + 1 << " entries\n";
    return kExitUsage;
  }
  auto local = dmpc::LocalController<double>::make(pb.model, me, pb.tuning, pb.scheme);
  const auto sizes = pb.message_sizes();

  std::shared_ptr<dmpc::ZmqNode> node;
  try {
    node = std::make_shared<dmpc::ZmqNode>(node_settings(o, pb, me, {Kind::Plan, Kind::Measurement}));
  } catch (const dmpc::TransportError& e) {
    std::cerr << e.what() << "\n";
    return kExitBind;
  }
  node->expect(Kind::Measurement, plant, 6);
  dmpc::ZmqExchange<double> exchange(node, sizes, ms(o.deadline_ms), local.neighbours());
  auto inbox = local.make_inbox();

  json out = {{"role", "controller"}, {"id", me}, {"scheme", o.scheme}, {"rejoin", o.rejoin}};
  std::vector<int> controllers;  // the linked ones
  for (int j : node->links())
    if (j != plant) controllers.push_back(j);
  const bool through = o.rejoin ? node->handshake({plant}, ms(o.handshake_timeout_ms), controllers, ms(1000))
                                : node->handshake(ms(o.handshake_timeout_ms));
  if (!through) {
    out["status"] = "handshake_failed";
    write_json(o.out, out);
    return kExitHandshake;
  }
  node->meter();
  const dmpc::TcpCounters tcp0 = node->stats().tcp;

  const auto s0 = pb.model.state_offset(me), ns = pb.model.states(me);
  const auto u0 = pb.model.input_offset(me), nu = pb.model.inputs(me);
  const auto Np = pb.tuning.horizon.prediction;
  dmpc::Matrix<double> ref(1, Np);
  std::int64_t k0 = 0;
  if (o.rejoin) {
    // Joining a running loop: the newest measurement gives the sample, the state and the
    // input the plant holds for this controller's pump.
    k0 = node->gather_newest(Kind::Measurement, plant, Clock::now() + ms(o.plant_timeout_ms));
    if (k0 < 0) {
      out["status"] = "plant_lost";
      write_json(o.out, out);
      return kExitPlantLost;
    }
    const auto& m = node->latest(Kind::Measurement, plant).payload;
    const Eigen::Vector4d h(m[0], m[1], m[2], m[3]);
    const Eigen::Vector2d u_sub = pl::inputs_to_subsystem_order(Eigen::Vector2d(m[4], m[5]) - pb.op.q, pb.pairing);
    local.reset(pb.state(h).segment(s0, ns), u_sub.segment(u0, nu));
    exchange.set_sample_offset(k0);
  } else {
    local.reset(dmpc::Vector<double>::Zero(ns), dmpc::Vector<double>::Zero(nu));
  }
  json us = json::array(), dus = json::array();
  std::string status = "done";
  std::int64_t done = 0;
  for (std::int64_t g = k0; g < o.samples; ++g) {
    if (g == o.die_at_sample) {
      std::fflush(nullptr);
      kill(getpid(), SIGKILL);  // fault injection: kill -9 of this controller
    }
    if (!(o.rejoin && g == k0) &&
        node->gather(Kind::Measurement, g, {plant}, Clock::now() + ms(o.plant_timeout_ms)) != 1) {
      status = "plant_lost";
      break;
    }
    const auto& m = node->latest(Kind::Measurement, plant).payload;
    const Eigen::Vector4d x = pb.state(Eigen::Vector4d(m[0], m[1], m[2], m[3]));
    ref.setConstant(pb.reference(g)(me));
    // A joiner's first round: the peers' plans of k0-1 went out before it was connected, so it
    // does not wait for them (waiting would leave it behind the running loop).
    exchange.set_deadline(ms(o.rejoin && g == k0 ? 0 : o.deadline_ms));
    exchange.collect(me, local.sample(), inbox);
    const auto& step = local.step(x.segment(s0, ns), ref, inbox);
    exchange.publish(step.message);
    node->send(Kind::Move, g, step.u.data(), static_cast<size_t>(step.u.size()));
    us.push_back(std::vector<double>(step.u.data(), step.u.data() + step.u.size()));
    dus.push_back(std::vector<double>(step.du.data(), step.du.data() + step.du.size()));
    ++done;
  }
  // Frames too late for the last round still arrive: count them as stale, as in the rounds.
  node->pump(ms(std::min(o.deadline_ms, 250)));
  node->discard_stale(Kind::Plan, o.samples - 1);
  node->meter();
  out["status"] = status;
  out["first_sample"] = k0;
  out["samples_done"] = done;
  out["u"] = us;
  out["du"] = dus;
  out["node"] = node_json(*node, tcp0);
  node->send_bye();
  write_json(o.out, out);
  return status == "done" ? kExitOk : kExitPlantLost;
}

// ------------------------------------------------------------------------------ plant
int run_plant(const Options& o) {
  become_child(o.timeout_s);
  const Problem pb(o, o.scheme);
  const int me = pb.N;
  if (static_cast<int>(o.endpoints.size()) != pb.N + 1) {
    std::cerr << "plant: --endpoints needs " << pb.N + 1 << " entries\n";
    return kExitUsage;
  }
  std::shared_ptr<dmpc::ZmqNode> node;
  try {
    Options no_faults = o;  // the plant's measurements are never dropped (see --drop-kinds)
    no_faults.drop = 0.0;
    no_faults.delay_ms = 0.0;
    node = std::make_shared<dmpc::ZmqNode>(node_settings(no_faults, pb, me, {Kind::Move}));
  } catch (const dmpc::TransportError& e) {
    std::cerr << e.what() << "\n";
    return kExitBind;
  }
  std::vector<int> controllers;
  for (int j = 0; j < pb.N; ++j) {
    controllers.push_back(j);
    node->expect(Kind::Move, j, static_cast<std::uint32_t>(pb.model.inputs(j)));
  }
  json out = {{"role", "plant"}, {"scheme", o.scheme}};
  if (!node->handshake(ms(o.handshake_timeout_ms))) {  // its links: every controller
    out["status"] = "handshake_failed";
    write_json(o.out, out);
    return kExitHandshake;
  }
  node->meter();
  const dmpc::TcpCounters tcp0 = node->stats().tcp;
  const int move_deadline = o.move_deadline_ms >= 0 ? o.move_deadline_ms : o.deadline_ms + 100;

  pl::FourTankSimulator sim(pb.p);
  Eigen::Vector2d u_held = Eigen::Vector2d::Zero();  // subsystem order; held when a move is missing
  Eigen::Vector2d q_applied = pb.op.q;
  json levels = json::array(), inputs = json::array(), arrived = json::array();
  std::vector<double> round_us;
  const auto start = Clock::now();
  const auto period = std::chrono::duration<double, std::milli>(o.period_ms);
  for (std::int64_t k = 0; k < o.samples; ++k) {
    if (o.period_ms > 0)
      std::this_thread::sleep_until(start + std::chrono::duration_cast<Clock::duration>(period * static_cast<double>(k)));
    const Eigen::Vector4d h = sim.levels();
    const double meas[6] = {h(0), h(1), h(2), h(3), q_applied(0), q_applied(1)};
    const auto t0 = Clock::now();
    node->send(Kind::Measurement, k, meas, 6);
    node->gather(Kind::Move, k, controllers, Clock::now() + ms(move_deadline));
    round_us.push_back(std::chrono::duration<double, std::micro>(Clock::now() - t0).count());
    std::vector<int> got;
    for (int j = 0; j < pb.N; ++j) {
      const auto& mv = node->latest(Kind::Move, j);
      const bool fresh = mv.sample == k;
      got.push_back(fresh ? 1 : 0);
      if (fresh)
        for (dmpc::Index i = 0; i < pb.model.inputs(j); ++i)
          u_held(pb.model.input_offset(j) + i) = mv.payload[static_cast<size_t>(i)];
    }
    q_applied = pb.flows(u_held);
    sim.step(q_applied, pb.Ts);
    levels.push_back({h(0), h(1), h(2), h(3)});
    inputs.push_back({u_held(0), u_held(1)});
    arrived.push_back(got);
  }
  const Eigen::Vector4d h = sim.levels();
  levels.push_back({h(0), h(1), h(2), h(3)});
  node->pump(ms(std::min(move_deadline, 250)));
  node->discard_stale(Kind::Move, o.samples);
  node->meter();
  std::vector<double> sorted = round_us;
  std::sort(sorted.begin(), sorted.end());
  auto pct = [&sorted](double q) {
    return sorted.empty() ? 0.0 : sorted[static_cast<size_t>(q * static_cast<double>(sorted.size() - 1))];
  };
  double mean = 0;
  for (double v : round_us) mean += v / static_cast<double>(round_us.size());
  out["status"] = "done";
  out["levels"] = levels;
  out["u"] = inputs;
  out["arrived"] = arrived;
  out["round_us"] = {{"mean", mean}, {"p50", pct(0.5)}, {"p90", pct(0.9)}, {"p99", pct(0.99)}, {"max", pct(1.0)}};
  out["wall_s"] = std::chrono::duration<double>(Clock::now() - start).count();
  out["node"] = node_json(*node, tcp0);
  node->send_bye();
  write_json(o.out, out);
  return kExitOk;
}

// ------------------------------------------------------------------------------ in process
struct Trajectory {
  std::vector<Eigen::Vector4d> h;  // K + 1 levels
  std::vector<Eigen::Vector2d> u;  // K moves (subsystem order, deviation)
  std::vector<Eigen::Vector2d> du;
  dmpc::Index numbers_per_sample = 0;
};

Trajectory run_in_process(const Problem& pb, int samples) {
  dmpc::DistributedMpc<double> c(pb.model, pb.tuning, pb.scheme);
  c.reset(dmpc::Vector<double>::Zero(4), dmpc::Vector<double>::Zero(2));
  pl::FourTankSimulator sim(pb.p);
  const auto Np = pb.tuning.horizon.prediction;
  dmpc::Matrix<double> ref(2, Np);
  dmpc::Vector<double> u(2);
  Trajectory t;
  t.numbers_per_sample = c.numbers_sent_per_sample();
  for (int k = 0; k < samples; ++k) {
    const Eigen::Vector4d h = sim.levels();
    const Eigen::Vector2d r = pb.reference(k);
    ref.row(0).setConstant(r(0));  // r(k+1) held over the horizon, row i = subsystem i
    ref.row(1).setConstant(r(1));
    c.step(pb.state(h), ref, u);
    Eigen::Vector2d du;
    for (int i = 0; i < 2; ++i) du(i) = c.last_messages()[static_cast<size_t>(i)].payload(0);
    t.h.push_back(h);
    t.u.push_back(u);
    t.du.push_back(du);
    sim.step(pb.flows(u), pb.Ts);
  }
  t.h.push_back(sim.levels());
  return t;
}

// ------------------------------------------------------------------------------ launcher
bool port_free(int port) {
  const int fd = ::socket(AF_INET, SOCK_STREAM, 0);
  if (fd < 0) return false;
  const int one = 1;
  ::setsockopt(fd, SOL_SOCKET, SO_REUSEADDR, &one, sizeof one);  // as ZeroMQ binds
  sockaddr_in a{};
  a.sin_family = AF_INET;
  a.sin_addr.s_addr = htonl(INADDR_LOOPBACK);
  a.sin_port = htons(static_cast<std::uint16_t>(port));
  const bool ok = ::bind(fd, reinterpret_cast<sockaddr*>(&a), sizeof a) == 0;
  ::close(fd);
  return ok;
}

std::vector<int> pick_ports(int& next, int count) {
  std::vector<int> ports;
  for (int tries = 0; static_cast<int>(ports.size()) < count && tries < 4000 && next < 65536; ++tries, ++next)
    if (port_free(next)) ports.push_back(next);
  if (static_cast<int>(ports.size()) < count) throw std::runtime_error("no free ports on 127.0.0.1");
  return ports;
}

std::string self_exe() {
  char buf[4096];
  const ssize_t n = ::readlink("/proc/self/exe", buf, sizeof buf - 1);
  if (n <= 0) throw std::runtime_error("cannot find /proc/self/exe");
  return std::string(buf, static_cast<size_t>(n));
}

pid_t spawn(const std::string& exe, const std::vector<std::string>& args) {
  std::vector<char*> argv;
  argv.push_back(const_cast<char*>(exe.c_str()));
  for (const auto& a : args) argv.push_back(const_cast<char*>(a.c_str()));
  argv.push_back(nullptr);
  pid_t pid = -1;
  if (posix_spawn(&pid, exe.c_str(), nullptr, nullptr, argv.data(), environ) != 0)
    throw std::runtime_error("posix_spawn failed");
  return pid;
}

// A double as text that parses back to the same double (std::to_string rounds to 6 decimals).
std::string exact(double v) {
  char buf[32];
  std::snprintf(buf, sizeof buf, "%.17g", v);
  return buf;
}

std::string join(const std::vector<std::string>& v) {
  std::string s;
  for (const auto& x : v) s += (s.empty() ? "" : ",") + x;
  return s;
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

struct Proc {
  std::string name;
  pid_t pid = -1;
  int exit_code = -1, signal = 0;
  bool running = false;
  std::string out;
};

json run_distributed(const Options& o, const std::string& scheme, int& next_port, const Problem& pb) {
  const auto ports = pick_ports(next_port, pb.N + 1);
  std::vector<std::string> endpoints;
  for (int p : ports) endpoints.push_back("tcp://127.0.0.1:" + std::to_string(p));  // loopback only
  std::map<int, std::int64_t> die;
  for (const auto& d : o.die_at) {
    const auto c = d.find(':');
    if (c == std::string::npos) throw dmpc::InvalidArgument("die-at", "'" + d + "' is not controller:sample");
    die[std::stoi(d.substr(0, c))] = std::stoll(d.substr(c + 1));
  }
  std::vector<std::string> common = {
      "--scheme", scheme, "--pairing", o.pairing, "--np", std::to_string(o.np),
      "--r", exact(o.r), "--terminal-cost", o.terminal_cost,
      "--samples", std::to_string(o.samples),
      "--endpoints", join(endpoints), "--deadline-ms", std::to_string(o.deadline_ms),
      "--move-deadline-ms", std::to_string(o.move_deadline_ms),
      "--plant-timeout-ms", std::to_string(o.plant_timeout_ms),
      "--handshake-timeout-ms", std::to_string(o.handshake_timeout_ms),
      "--dead-after", std::to_string(o.dead_after), "--drop", exact(o.drop),
      "--drop-kinds", join(o.drop_kinds), "--seed", std::to_string(o.seed),
      "--delay-ms", exact(o.delay_ms), "--period-ms", exact(o.period_ms),
      "--timeout-s", std::to_string(o.timeout_s)};
  if (!o.inject.empty()) common.insert(common.end(), {"--inject", join(o.inject)});
  if (o.subscribe_all) common.push_back("--subscribe-all");
  if (o.quiet) common.push_back("--quiet");
  const std::string exe = self_exe();
  const std::string prefix = o.workdir + "/" + scheme + "-";

  std::vector<Proc> procs;
  auto start_proc = [&](const std::string& name, std::vector<std::string> args, const std::string& out) {
    args.insert(args.end(), common.begin(), common.end());
    args.insert(args.end(), {"--out", out});
    std::remove(out.c_str());
    Proc p;
    p.name = name;
    p.out = out;
    p.pid = spawn(exe, args);
    p.running = true;
    procs.push_back(p);
  };
  start_proc("plant", {"--role", "plant"}, prefix + "plant.json");
  for (int i = 0; i < pb.N; ++i) {
    std::vector<std::string> a = {"--role", "controller", "--id", std::to_string(i)};
    if (die.count(i)) a.insert(a.end(), {"--die-at-sample", std::to_string(die[i])});
    start_proc("controller" + std::to_string(i), a, prefix + "controller" + std::to_string(i) + ".json");
  }
  // Write the endpoints for tests that talk to the nodes from outside.
  write_json(prefix + "endpoints.json", {{"endpoints", endpoints}});

  const auto t_start = Clock::now();
  const auto give_up = t_start + std::chrono::seconds(o.timeout_s + 5);
  struct Pending {
    int controller;
    Clock::time_point when;
  };
  std::vector<Pending> restarts;
  std::vector<int> restarted;
  bool timed_out = false;
  for (;;) {
    bool any = false;
    for (size_t n = 0; n < procs.size(); ++n) {
      auto& p = procs[n];
      if (!p.running) continue;
      int status = 0;
      const pid_t r = waitpid(p.pid, &status, WNOHANG);
      if (r == p.pid) {
        p.running = false;
        if (WIFEXITED(status)) p.exit_code = WEXITSTATUS(status);
        if (WIFSIGNALED(status)) p.signal = WTERMSIG(status);
        const bool controller = p.name.rfind("controller", 0) == 0 && p.name.find("rejoin") == std::string::npos;
        if (controller && p.signal == SIGKILL && o.restart_after_ms >= 0) {
          const int id = std::stoi(p.name.substr(10));
          restarts.push_back({id, Clock::now() + ms(o.restart_after_ms)});
        }
      } else {
        any = true;
      }
    }
    for (auto it = restarts.begin(); it != restarts.end();) {
      if (Clock::now() >= it->when) {
        const std::string name = "controller" + std::to_string(it->controller) + "-rejoin";
        start_proc(name, {"--role", "controller", "--id", std::to_string(it->controller), "--rejoin"},
                   prefix + name + ".json");
        restarted.push_back(it->controller);
        it = restarts.erase(it);
        any = true;
      } else {
        any = true;
        ++it;
      }
    }
    if (!any) break;
    if (Clock::now() > give_up) {
      timed_out = true;
      for (auto& p : procs)
        if (p.running) kill(p.pid, SIGKILL);
      for (auto& p : procs)
        if (p.running) {
          waitpid(p.pid, nullptr, 0);
          p.running = false;
          p.signal = SIGKILL;
        }
      break;
    }
    std::this_thread::sleep_for(ms(5));
  }
  const double wall = std::chrono::duration<double>(Clock::now() - t_start).count();

  json r;
  r["scheme"] = scheme;
  r["samples"] = o.samples;
  r["endpoints"] = endpoints;
  r["timed_out"] = timed_out;
  r["wall_s"] = wall;
  json procs_j = json::array();
  for (const auto& p : procs) {
    json j = read_json(p.out);
    procs_j.push_back({{"name", p.name}, {"exit_code", p.exit_code}, {"signal", p.signal},
                       {"status", j.is_object() && j.contains("status") ? j["status"] : json(nullptr)}});
    r["nodes"][p.name] = j;
  }
  r["processes"] = procs_j;
  return r;
}

double get(const json& j, std::initializer_list<const char*> path, double fallback = 0.0) {
  const json* p = &j;
  for (const char* k : path) {
    if (!p->is_object() || !p->contains(k)) return fallback;
    p = &(*p)[k];
  }
  return p->is_number() ? p->get<double>() : fallback;
}

// Everything the report says about one scheme: equality with the in-process loop, bytes,
// misses and drops.
json analyse(const Options& o, const Problem& pb, json run, const Trajectory& ip) {
  const int K = o.samples;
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
        const double d = std::abs(u[static_cast<size_t>(k)][static_cast<size_t>(i)].get<double>() - ip.u[static_cast<size_t>(k)](i));
        u_diff = std::max(u_diff, d);
        if (d > 1e-12 && first_divergence < 0) first_divergence = k;
      }
      ++compared;
    }
    for (int k = 0; k <= K && k < static_cast<int>(lv.size()); ++k)
      for (int i = 0; i < 4; ++i)
        h_diff = std::max(h_diff, std::abs(lv[static_cast<size_t>(k)][static_cast<size_t>(i)].get<double>() - ip.h[static_cast<size_t>(k)](i)));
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
  a["comparison"] = {{"max_abs_u_applied_diff", u_diff}, {"max_abs_u_controller_diff", u_ctrl_diff},
                     {"max_abs_du_diff", du_diff}, {"max_abs_level_diff_m", h_diff},
                     {"plant_samples_compared", compared}, {"controller_samples_compared", ctrl_compared},
                     {"first_divergence", first_divergence}};
  a["tracking_rms_m"] = {{"in_process", rms([&](int k, int i) { return ip.h[static_cast<size_t>(k)](i); })}};
  if (plant.is_object() && plant.contains("levels") && static_cast<int>(plant["levels"].size()) == K + 1)
    a["tracking_rms_m"]["multi_process"] = rms([&](int k, int i) { return plant["levels"][static_cast<size_t>(k)][static_cast<size_t>(i)].get<double>(); });

  // -- bytes per sample
  const double payload_ip = 8.0 * static_cast<double>(ip.numbers_per_sample);
  double plan_payload = 0, plan_frames = 0, all_frames = 0, tcp = 0, hdr = 0, segs = 0, zmtp_model = 0;
  for (auto it = nodes.begin(); it != nodes.end(); ++it) {
    if (!it.value().is_object() || !it.value().contains("node")) continue;
    const json& n = it.value()["node"];
    plan_payload += get(n, {"sent", "plan", "payload_bytes"});
    plan_frames += get(n, {"sent", "plan", "bytes"});
    // The controllers linked to this node (for a controller: its neighbourhood without the
    // plant; nodes are named "controller<i>[-rejoin]" and "plant").
    int linked_controllers = pb.N;
    if (it.key().rfind("controller", 0) == 0)
      linked_controllers = static_cast<int>(dmpc::neighbourhood_links(pb.model, std::stoi(it.key().substr(10)), pb.N).size()) - 1;
    for (const char* k : {"plan", "measurement", "move"}) {
      const double bytes = get(n, {"sent", k, "bytes"}), frames = get(n, {"sent", k, "frames"});
      all_frames += bytes;
      // ZMTP 3 puts a 2-byte header on a short frame; the publisher sends each frame once per
      // subscriber of its kind (its linked peers that take that kind).
      int fanout = 1;
      if (std::string(k) == "plan") fanout = linked_controllers + (o.subscribe_all ? 1 : 0);
      if (std::string(k) == "measurement") fanout = pb.N;
      if (std::string(k) == "move") fanout = 1 + (o.subscribe_all ? linked_controllers : 0);
      zmtp_model += (bytes + 2.0 * frames) * fanout;
    }
    tcp += get(n, {"tcp", "bytes_sent"});
    hdr += get(n, {"tcp", "header_bytes_out"});
    segs += get(n, {"tcp", "segments_out"});
  }
  a["bytes_per_sample"] = {
      {"in_process_payload", payload_ip},
      {"plan_payload", plan_payload / K},
      {"plan_frames", plan_frames / K},
      {"all_frames", all_frames / K},
      {"zmtp_model", zmtp_model / K},
      {"tcp_payload_measured", tcp / K},
      {"ip_measured", (tcp + hdr) / K},
      {"tcp_segments", segs / K}};

  // -- faults: what the senders dropped against what the receivers missed
  std::int64_t drops_plan = 0, drops_move = 0, drops_plan_needed = 0, misses_ctrl = 0, misses_plant = 0, stale = 0, rejected = 0;
  for (auto it = nodes.begin(); it != nodes.end(); ++it) {
    if (!it.value().is_object() || !it.value().contains("node")) continue;
    const json& n = it.value()["node"];
    for (const auto& d : n["drop_log"]) {
      if (d[0] == "plan") {
        ++drops_plan;
        if (d[1].get<std::int64_t>() <= K - 2) ++drops_plan_needed;  // the last plan is never collected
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
  for (int i = 0; i < pb.N; ++i)
    for (const std::string suffix : {"", "-rejoin"}) {
      const std::string name = "controller" + std::to_string(i) + suffix;
      if (!nodes.contains(name) || !nodes[name].is_object() || !nodes[name].contains("node")) continue;
      const auto& peers = nodes[name]["node"]["peers"];
      for (int j = 0; j < pb.N; ++j)
        if (!peers[static_cast<size_t>(j)].is_null()) misses_ctrl += peers[static_cast<size_t>(j)]["misses"].get<std::int64_t>();
    }
  a["faults"] = {{"drops_plan", drops_plan}, {"drops_plan_needed", drops_plan_needed},
                 {"drops_move", drops_move}, {"misses_plan", misses_ctrl},
                 {"misses_move", misses_plant}, {"stale", stale}, {"rejected", rejected}};
  run["analysis"] = a;
  return run;
}

void print_summary(const json& r, const Options& o) {
  const auto& a = r["analysis"];
  const auto& c = a["comparison"];
  const auto& b = a["bytes_per_sample"];
  const auto& f = a["faults"];
  std::printf("\n== %s: %d samples, plant + %zu controllers as processes on 127.0.0.1 (%.2f s wall)\n",
              r["scheme"].get<std::string>().c_str(), o.samples, r["processes"].size() - 1,
              r["wall_s"].get<double>());
  for (const auto& p : r["processes"])
    std::printf("   %-20s exit %d signal %d status %s\n", p["name"].get<std::string>().c_str(),
                p["exit_code"].get<int>(), p["signal"].get<int>(),
                p["status"].is_string() ? p["status"].get<std::string>().c_str() : "-");
  std::printf("   vs in-process DistributedMpc: max |u diff| applied %.3g, controllers %.3g, |du diff| %.3g, levels %.3g m"
              " (first sample differing: %d)\n",
              c["max_abs_u_applied_diff"].get<double>(), c["max_abs_u_controller_diff"].get<double>(),
              c["max_abs_du_diff"].get<double>(), c["max_abs_level_diff_m"].get<double>(),
              c["first_divergence"].get<int>());
  std::printf("   tracking RMS (h1, h2 - r): in-process %.4f m, multi-process %.4f m\n",
              a["tracking_rms_m"]["in_process"].get<double>(),
              a["tracking_rms_m"].contains("multi_process") ? a["tracking_rms_m"]["multi_process"].get<double>() : NAN);
  std::printf("   bytes per sample: in-process payload %.0f | plan payload %.1f, plan frames %.1f, all frames %.1f,"
              " ZMTP model %.1f, TCP measured %.1f, IP measured %.1f (%.1f segments)\n",
              b["in_process_payload"].get<double>(), b["plan_payload"].get<double>(),
              b["plan_frames"].get<double>(), b["all_frames"].get<double>(), b["zmtp_model"].get<double>(),
              b["tcp_payload_measured"].get<double>(), b["ip_measured"].get<double>(),
              b["tcp_segments"].get<double>());
  std::printf("   faults: plan drops %lld (needed %lld), move drops %lld | misses: plans %lld, moves %lld | stale %lld | rejected frames %lld\n",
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
      std::printf("   %s: peer %zu dead at sample %lld (%lld misses, revived %lld times, last at %lld)\n",
                  it.key().c_str(), j, static_cast<long long>(p["dead_at"].get<std::int64_t>()),
                  static_cast<long long>(p["misses"].get<std::int64_t>()),
                  static_cast<long long>(p["revivals"].get<std::int64_t>()),
                  static_cast<long long>(p["revived_at"].get<std::int64_t>()));
    }
  }
  if (nodes.contains("plant") && nodes["plant"].is_object() && nodes["plant"].contains("round_us")) {
    const auto& ru = nodes["plant"]["round_us"];
    std::printf("   plant round (measurement out -> every move in): mean %.0f us, p50 %.0f, p99 %.0f, max %.0f\n",
                ru["mean"].get<double>(), ru["p50"].get<double>(), ru["p99"].get<double>(), ru["max"].get<double>());
  }
}

int run_launcher(Options o) {
  std::vector<std::string> schemes;
  if (o.scheme == "both") schemes = {"cpdmpc", "dmpc"};
  else schemes = {o.scheme};
  alarm(static_cast<unsigned>((o.timeout_s + 15) * static_cast<int>(schemes.size()) + 15));
  if (o.workdir.empty()) {
    char tmpl[] = "/tmp/four_tank_distributed.XXXXXX";
    if (!mkdtemp(tmpl)) throw std::runtime_error("mkdtemp failed");
    o.workdir = tmpl;
  }
  int next_port = o.base_port;
  json report = {{"samples", o.samples}, {"workdir", o.workdir}, {"runs", json::array()}};
  bool ok = true;
  for (const auto& scheme : schemes) {
    const Problem pb(o, scheme);
    json run = run_distributed(o, scheme, next_port, pb);
    const Trajectory ip = run_in_process(pb, o.samples);
    run = analyse(o, pb, run, ip);
    if (!o.quiet) print_summary(run, o);
    for (const auto& p : run["processes"]) {
      const bool intended_kill = p["signal"].get<int>() == SIGKILL && !o.die_at.empty() && !run["timed_out"].get<bool>();
      if (!intended_kill && (p["exit_code"].get<int>() != 0 || p["signal"].get<int>() != 0)) ok = false;
    }
    report["runs"].push_back(run);
  }
  report["ok"] = ok;
  write_json(o.report, report);
  return ok ? 0 : 1;
}

}  // namespace

int main(int argc, char** argv) {
  Options o;
  CLI::App app{"Four-tank closed loop (paper section 5.1) with each local controller in its own "
               "process over ZeroMQ on 127.0.0.1, compared with the in-process run"};
  app.option_defaults()->always_capture_default();
  app.add_option("--role", o.role, "launcher (default), plant or controller (started by the launcher)")
      ->check(CLI::IsMember({"launcher", "plant", "controller"}));
  app.add_option("--id", o.id, "controller index (role controller)");
  app.add_option("--scheme", o.scheme, "cpdmpc, dmpc or both (launcher)")
      ->check(CLI::IsMember({"cpdmpc", "dmpc", "both"}));
  app.add_option("--pairing", o.pairing, "pump of subsystem 1: qa or qb")->check(CLI::IsMember({"qa", "qb"}));
  app.add_option("--np", o.np, "prediction horizon Np (the paper: 15; Nu = 4 always)")->check(CLI::Range(4, 1000));
  app.add_option("--r", o.r, "move weight R (the paper: 0.01; Q = 1, beta = 0.1 always)")->check(CLI::PositiveNumber);
  app.add_option("--terminal-cost", o.terminal_cost, "none (the paper) or riccati")
      ->check(CLI::IsMember({"none", "riccati"}));
  app.add_option("--samples", o.samples, "samples of Ts = 5 s (1200 = the 6000 s schedule)")->check(CLI::Range(1, 100000));
  app.add_option("--base-port", o.base_port, "first port tried; free ones are taken upwards (127.0.0.1)")->check(CLI::Range(1024, 65000));
  app.add_option("--endpoints", o.endpoints, "every node's PUB endpoint, controllers then plant (node roles)")->delimiter(',');
  app.add_option("--bind", o.bind, "(node roles) what to bind instead of this node's own --endpoints entry");
  app.add_option("--deadline-ms", o.deadline_ms, "a controller's wait for its peers' plans per round")->check(CLI::Range(0, 60000));
  app.add_option("--move-deadline-ms", o.move_deadline_ms, "the plant's wait for the moves (-1: deadline + 100)");
  app.add_option("--plant-timeout-ms", o.plant_timeout_ms, "a controller gives up after this long without a measurement");
  app.add_option("--handshake-timeout-ms", o.handshake_timeout_ms, "start-up handshake limit");
  app.add_option("--dead-after", o.dead_after, "consecutive missed rounds before a peer is dead")->check(CLI::Range(1, 1000000));
  app.add_option("--drop", o.drop, "probability that a controller's frame is dropped (fault injection)")->check(CLI::Range(0.0, 1.0));
  app.add_option("--drop-kinds", o.drop_kinds, "frames subject to --drop and --delay-ms: plan, move")->delimiter(',');
  app.add_option("--seed", o.seed, "seed of the drop decisions (combined with the node id)");
  app.add_option("--delay-ms", o.delay_ms, "latency added to those frames")->check(CLI::Range(0.0, 60000.0));
  app.add_option("--die-at", o.die_at, "controller:sample, that controller kills itself (SIGKILL) there")->delimiter(',');
  app.add_option("--die-at-sample", o.die_at_sample, "(role controller) SIGKILL itself at this sample");
  app.add_option("--restart-after-ms", o.restart_after_ms, "restart a SIGKILLed controller after this delay (-1: never)");
  app.add_option("--inject", o.inject, "extra publisher endpoints every node subscribes to (tests)")->delimiter(',');
  app.add_flag("--subscribe-all", o.subscribe_all, "subscribe to every frame (no per-kind prefix filter)");
  app.add_option("--period-ms", o.period_ms, "the plant paces samples to this wall-clock period (0: as fast as possible)");
  app.add_option("--timeout-s", o.timeout_s, "every process ends by itself after this")->check(CLI::Range(1, 3600));
  app.add_option("--workdir", o.workdir, "where the processes write their results (default: a new /tmp dir)");
  app.add_option("--out", o.out, "(node roles) result file");
  app.add_option("--report", o.report, "write the launcher's report as JSON here");
  app.add_flag("--rejoin", o.rejoin, "(role controller) join a running loop");
  app.add_flag("--quiet", o.quiet, "no summary, no per-peer log lines");
  try {
    app.parse(argc, argv);
  } catch (const CLI::ParseError& e) {
    return app.exit(e) == 0 ? 0 : kExitUsage;
  }
  try {
    if (o.role == "controller") return run_controller(o);
    if (o.role == "plant") return run_plant(o);
    return run_launcher(o);
  } catch (const std::exception& e) {
    std::cerr << "four_tank_distributed (" << o.role << "): " << e.what() << "\n";
    return kExitError;
  }
}
