// The library pieces a deployment is made of (zmq_nodes.hpp, local_launch.hpp): port selection,
// the option checks (every bad field named), ControllerNode and PlantNode over loopback TCP as
// threads of this process (moves equal to the in-process DistributedMpc; a controller that
// leaves is held and no longer waited for), and the launcher on /bin/sh processes (exit codes,
// signals, result files, timeout, restart, errors). The oracles are the core's in-process
// controller and the shell's own exit statuses, not the code under test.
#include <dmpc/control/controller.hpp>
#include <dmpc/transport/local_launch.hpp>
#include <dmpc/transport/zmq_nodes.hpp>

#include <gtest/gtest.h>

#include "chain_plant.hpp"
#include "support/expect_field.hpp"

#include <cerrno>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <fstream>
#include <functional>
#include <sstream>
#include <thread>

#include <arpa/inet.h>
#include <netinet/in.h>
#include <signal.h>
#include <sys/socket.h>
#include <unistd.h>

namespace {

using dmpc::Index;
using Clock = std::chrono::steady_clock;
using ms = std::chrono::milliseconds;

using dmpc_test::expect_field;

dmpc::CoupledModel<double> chain_model(int n) {
  return dmpc_transport_test::chain_model(n, 0.01, 0.01);
}
using dmpc_transport_test::in_process_moves;
using dmpc_transport_test::initial_state;
using dmpc_transport_test::plant_step;

double reference_of(Index i) { return 0.3 + 0.4 * std::sin(1.1 * static_cast<double>(i)); }

std::vector<std::string> loopback_endpoints(int n) {
  std::vector<std::string> e;
  for (int p : dmpc::free_loopback_ports(n)) e.push_back("tcp://127.0.0.1:" + std::to_string(p));
  return e;
}

// [docs/distributed.md: library pieces]
// Controller i of `model` as a node of its own (here a thread; in a deployment a process).
dmpc::ControllerNodeResult run_controller(const dmpc::CoupledModel<double>& model,
                                          const dmpc::Tuning<double>& tuning, dmpc::Scheme scheme,
                                          int i, const std::vector<std::string>& endpoints,
                                          int samples, std::vector<double>& moves,
                                          dmpc::NodeStats& stats) {
  const int plant = static_cast<int>(model.subsystems());  // the node after the controllers
  dmpc::NodeSettings s;
  s.id = i;
  s.endpoints = endpoints;  // every node's PUB: controllers 0..N-1, then the plant
  s.links = dmpc::neighbourhood_links(model, i, plant);  // coupled controllers + the plant
  s.log = false;
  auto node = std::make_shared<dmpc::ZmqNode>(s);  // binds endpoints[i], connects to its links
  std::vector<dmpc::Index> sizes;  // what every controller broadcasts (set-up knowledge)
  for (dmpc::Index j = 0; j < model.subsystems(); ++j)
    sizes.push_back(dmpc::LocalController<double>::make(model, j, tuning, scheme).message_size());
  dmpc::ControllerNodeOptions o;
  o.measurement_size = static_cast<std::uint32_t>(model.total_states());  // the whole state
  o.samples = samples;
  o.plan_deadline = ms(3000);  // generous: a miss would change the moves
  auto controller = dmpc::ControllerNode<double>::make(
      node, dmpc::LocalController<double>::make(model, i, tuning, scheme), sizes, o);
  dmpc::ControllerNodeIo<double> io;
  io.state = [&](std::int64_t, const std::vector<double>& m, Eigen::Ref<dmpc::Vector<double>> x) {
    x = Eigen::Map<const dmpc::Vector<double>>(m.data() + model.state_offset(i), model.states(i));
  };
  io.reference = [&](std::int64_t, Eigen::Ref<dmpc::Matrix<double>> r) {
    r.setConstant(reference_of(i));
  };
  io.on_step = [&](std::int64_t, const dmpc::LocalStep<double>& step) {
    moves.push_back(step.u(0));
  };
  const dmpc::ControllerNodeResult r = controller.run(io);  // handshake, the rounds, drain
  stats = node->stats();                                    // before the bye, which is counted
  controller.leave();                                       // the peers stop waiting for this node
  return r;
}

// The plant: sends its state, applies the moves (a missing one: the last, held).
dmpc::PlantNodeResult run_plant(const dmpc::CoupledModel<double>& model,
                                const std::vector<std::string>& endpoints, int samples,
                                std::vector<dmpc::Vector<double>>& applied,
                                std::vector<std::vector<bool>>& arrived, dmpc::NodeStats& stats) {
  const int plant = static_cast<int>(model.subsystems());
  dmpc::NodeSettings s;
  s.id = plant;
  s.endpoints = endpoints;
  s.links = dmpc::neighbourhood_links(model, plant, plant);  // every controller
  s.log = false;
  auto node = std::make_shared<dmpc::ZmqNode>(s);
  dmpc::PlantNodeOptions o;
  for (dmpc::Index j = 0; j < model.subsystems(); ++j) o.input_sizes.push_back(model.inputs(j));
  o.measurement_size = static_cast<std::uint32_t>(model.total_states());
  o.samples = samples;
  o.move_deadline = ms(3000);
  auto plant_node = dmpc::PlantNode::make(node, o);
  dmpc::Vector<double> x = initial_state(model);
  dmpc::PlantNodeIo io;
  io.measure = [&](std::int64_t, double* m) { dmpc::Vector<double>::Map(m, x.size()) = x; };
  io.advance = [&](std::int64_t, const dmpc::Vector<double>& u, const std::vector<bool>& fresh) {
    applied.push_back(u);
    arrived.push_back(fresh);
    x = plant_step(model, x, u);
  };
  const dmpc::PlantNodeResult r = plant_node.run(io);
  stats = node->stats();
  plant_node.leave();  // controllers still waiting for a measurement stop at once
  return r;
}
// [end]

struct LoopRun {
  std::vector<dmpc::ControllerNodeResult> controllers;
  std::vector<std::vector<double>> moves;
  std::vector<dmpc::NodeStats> controller_stats;
  dmpc::PlantNodeResult plant;
  dmpc::NodeStats plant_stats;
  std::vector<dmpc::Vector<double>> applied;
  std::vector<std::vector<bool>> arrived;
  std::vector<std::string> errors;
};

// Every controller in a thread, the plant in this one; controller i runs samples[i] samples.
LoopRun run_loop(const dmpc::CoupledModel<double>& model, const dmpc::Tuning<double>& tuning,
                 dmpc::Scheme scheme, const std::vector<int>& samples, int plant_samples) {
  const int N = static_cast<int>(model.subsystems());
  const auto endpoints = loopback_endpoints(N + 1);
  LoopRun run;
  run.controllers.resize(static_cast<size_t>(N));
  run.moves.resize(static_cast<size_t>(N));
  run.controller_stats.resize(static_cast<size_t>(N));
  run.errors.resize(static_cast<size_t>(N + 1));
  if (static_cast<int>(endpoints.size()) != N + 1) {
    run.errors[0] = "no free ports";
    return run;
  }
  std::vector<std::thread> threads;
  for (int i = 0; i < N; ++i)
    threads.emplace_back([&, i] {
      const auto u = static_cast<size_t>(i);
      try {
        run.controllers[u] = run_controller(model, tuning, scheme, i, endpoints, samples[u],
                                            run.moves[u], run.controller_stats[u]);
      } catch (const std::exception& e) {
        run.errors[u] = e.what();
      }
    });
  try {
    run.plant = run_plant(model, endpoints, plant_samples, run.applied, run.arrived,
                          run.plant_stats);
  } catch (const std::exception& e) {
    run.errors[static_cast<size_t>(N)] = e.what();
  }
  for (auto& t : threads) t.join();
  return run;
}

constexpr int kN = 3;
constexpr int kSamples = 30;

dmpc::Tuning<double> chain_tuning(const dmpc::CoupledModel<double>& model) {
  return dmpc::Tuning<double>::uniform(
      model, {.horizon = dmpc::Horizon::make(20, 4), .move_weight = 0.1, .beta = 0.9});
}

// -------------------------------------------------------------------------------------------
// The node loops

void check_equal_to_in_process(dmpc::Scheme scheme) {
  const auto model = chain_model(kN);
  const auto tuning = chain_tuning(model);
  const auto expected = in_process_moves(model, tuning, scheme, kSamples, reference_of);
  const LoopRun run = run_loop(model, tuning, scheme, std::vector<int>(kN, kSamples), kSamples);
  for (const auto& e : run.errors) ASSERT_EQ(e, "");
  EXPECT_EQ(run.plant.status, dmpc::NodeStatus::Done);
  EXPECT_EQ(run.plant.samples_done, kSamples);
  ASSERT_EQ(static_cast<int>(run.applied.size()), kSamples);
  for (int i = 0; i < kN; ++i) {
    const auto& c = run.controllers[static_cast<size_t>(i)];
    EXPECT_EQ(c.status, dmpc::NodeStatus::Done) << i;
    EXPECT_TRUE(c.started) << i;
    EXPECT_EQ(c.first_sample, 0) << i;
    EXPECT_EQ(c.samples_done, kSamples) << i;
    ASSERT_EQ(static_cast<int>(run.moves[static_cast<size_t>(i)].size()), kSamples) << i;
  }
  for (int k = 0; k < kSamples; ++k) {
    const auto ku = static_cast<size_t>(k);
    EXPECT_LE((run.applied[ku] - expected[ku]).cwiseAbs().maxCoeff(), 1e-12) << "sample " << k;
    for (int i = 0; i < kN; ++i) {
      EXPECT_TRUE(run.arrived[ku][static_cast<size_t>(i)]) << "sample " << k << " controller " << i;
      EXPECT_LE(std::abs(run.moves[static_cast<size_t>(i)][ku] - expected[ku](i)), 1e-12)
          << k << " " << i;
    }
  }
  EXPECT_GT(expected.back().cwiseAbs().maxCoeff(), 1e-3);  // the loop does move
  // No miss anywhere, every frame accepted; the round times are ordered statistics.
  for (int i = 0; i < kN; ++i)
    for (int j = 0; j <= kN; ++j) {
      if (j != i) {
        EXPECT_EQ(run.controller_stats[static_cast<size_t>(i)].peers[static_cast<size_t>(j)].misses,
                  0);
      }
    }
  for (int j = 0; j < kN; ++j) EXPECT_EQ(run.plant_stats.peers[static_cast<size_t>(j)].misses, 0);
  const auto& t = run.plant.round_us;
  EXPECT_GT(t.p50, 0.0);
  EXPECT_LE(t.p50, t.p90);
  EXPECT_LE(t.p90, t.p99);
  EXPECT_LE(t.p99, t.max);
  EXPECT_LE(t.mean, t.max);
  EXPECT_GT(run.plant.wall_seconds, 0.0);
}

TEST(NodeLoops, DmpcOverLoopbackEqualsInProcessRun) {
  check_equal_to_in_process(dmpc::Scheme::Distributed);
}
TEST(NodeLoops, CpDmpcOverLoopbackEqualsInProcessRun) {
  check_equal_to_in_process(dmpc::Scheme::PlanningSet);
}

// Controller 1 stops after 10 samples and says bye: until then the loop is the in-process one;
// afterwards the plant holds its last move (zero-order hold) and nobody waits for it or counts
// a miss (the bye names the last sample it sent).
TEST(NodeLoops, ControllerThatLeavesIsHeldAndNotWaitedFor) {
  const auto model = chain_model(kN);
  const auto tuning = chain_tuning(model);
  const auto scheme = dmpc::Scheme::PlanningSet;
  const int stop = 10;
  const auto expected = in_process_moves(model, tuning, scheme, kSamples, reference_of);
  const auto t0 = Clock::now();
  const LoopRun run = run_loop(model, tuning, scheme, {kSamples, stop, kSamples}, kSamples);
  const double seconds = std::chrono::duration<double>(Clock::now() - t0).count();
  for (const auto& e : run.errors) ASSERT_EQ(e, "");
  ASSERT_EQ(static_cast<int>(run.applied.size()), kSamples);
  EXPECT_EQ(run.controllers[1].samples_done, stop);
  EXPECT_EQ(run.controllers[0].samples_done, kSamples);
  EXPECT_EQ(run.controllers[2].samples_done, kSamples);
  for (int k = 0; k < stop; ++k)
    EXPECT_LE((run.applied[static_cast<size_t>(k)] - expected[static_cast<size_t>(k)])
                  .cwiseAbs()
                  .maxCoeff(),
              1e-12)
        << k;
  const double last = run.moves[1].back();
  for (int k = stop; k < kSamples; ++k) {
    EXPECT_FALSE(run.arrived[static_cast<size_t>(k)][1]) << k;
    EXPECT_TRUE(run.arrived[static_cast<size_t>(k)][0]) << k;
    EXPECT_EQ(run.applied[static_cast<size_t>(k)](1), last) << k;  // held, bit for bit
  }
  EXPECT_TRUE(run.plant_stats.peers[1].left);
  EXPECT_EQ(run.plant_stats.peers[1].left_at, stop - 1);
  EXPECT_EQ(run.plant_stats.peers[1].misses, 0);
  for (int i : {0, 2}) {
    EXPECT_TRUE(run.controller_stats[static_cast<size_t>(i)].peers[1].left) << i;
    EXPECT_EQ(run.controller_stats[static_cast<size_t>(i)].peers[1].misses, 0) << i;
  }
  // Not waited for: 20 rounds at the 3 s deadlines would take a minute.
  EXPECT_LT(seconds, 30.0);
}

TEST(NodeLoops, MakeAndRunCheckTheNodeAndTheCallbacks) {
  const auto model = chain_model(2);
  const auto tuning = chain_tuning(model);
  const auto endpoints = loopback_endpoints(3);
  ASSERT_EQ(endpoints.size(), 3u);
  dmpc::NodeSettings s;
  s.endpoints = endpoints;
  s.log = false;
  s.linger_ms = 0;
  s.id = 0;
  s.links = dmpc::neighbourhood_links(model, 0, 2);
  auto node0 = std::make_shared<dmpc::ZmqNode>(s);
  const auto scheme = dmpc::Scheme::PlanningSet;
  auto local = [&](Index i) {
    return dmpc::LocalController<double>::make(model, i, tuning, scheme);
  };
  const std::vector<Index> sizes{local(0).message_size(), local(1).message_size()};
  dmpc::ControllerNodeOptions o;
  o.measurement_size = 4;
  o.samples = 5;
  expect_field([&] { dmpc::ControllerNode<double>::make(nullptr, local(0), sizes, o); }, "node");
  expect_field([&] { dmpc::ControllerNode<double>::make(node0, local(1), sizes, o); }, "local");
  auto bad = o;
  bad.plant = 1;  // a controller
  expect_field([&] { dmpc::ControllerNode<double>::make(node0, local(0), sizes, bad); },
               "options.plant");
  bad.plant = 3;  // no such node
  expect_field([&] { dmpc::ControllerNode<double>::make(node0, local(0), sizes, bad); },
               "options.plant");
  bad = o;
  bad.measurement_size = 5000;
  expect_field([&] { dmpc::ControllerNode<double>::make(node0, local(0), sizes, bad); },
               "options.measurement_size");
  {
    // A controller linked to its peer only: the plant is not among its links.
    auto t = s;
    t.bind = "tcp://127.0.0.1:*";
    t.links = {1};
    auto unlinked = std::make_shared<dmpc::ZmqNode>(t);
    expect_field([&] { dmpc::ControllerNode<double>::make(unlinked, local(0), sizes, o); },
                 "options.plant");
  }
  auto cn = dmpc::ControllerNode<double>::make(node0, local(0), sizes, o);
  EXPECT_EQ(cn.options().plant, 2);  // -1: the node after the controllers
  dmpc::ControllerNodeIo<double> io;
  expect_field([&] { cn.run(io); }, "io.state");
  io.state = [](std::int64_t, const std::vector<double>&, Eigen::Ref<dmpc::Vector<double>>) {};
  expect_field([&] { cn.run(io); }, "io.reference");
  auto joiner_options = o;
  joiner_options.rejoin = true;
  auto joiner = dmpc::ControllerNode<double>::make(node0, local(0), sizes, joiner_options);
  io.reference = [](std::int64_t, Eigen::Ref<dmpc::Matrix<double>>) {};
  expect_field([&] { joiner.run(io); }, "io.held_input");

  // The plant node: not a controller's node, linked to every controller, callbacks given.
  dmpc::PlantNodeOptions po;
  po.input_sizes = {1, 1};
  po.measurement_size = 4;
  po.samples = 5;
  expect_field([&] { dmpc::PlantNode::make(node0, po); }, "node");
  s.id = 2;
  s.links = {0};
  auto half = std::make_shared<dmpc::ZmqNode>(s);
  expect_field([&] { dmpc::PlantNode::make(half, po); }, "node");
  s.bind = "tcp://127.0.0.1:*";
  s.links.clear();
  auto plant = dmpc::PlantNode::make(std::make_shared<dmpc::ZmqNode>(s), po);
  dmpc::PlantNodeIo pio;
  expect_field([&] { plant.run(pio); }, "io.measure");
  pio.measure = [](std::int64_t, double*) {};
  expect_field([&] { plant.run(pio); }, "io.advance");
}

TEST(Options, EveryBadFieldIsNamed) {
  dmpc::ControllerNodeOptions c;
  c.measurement_size = 1;
  c.samples = 1;
  EXPECT_NO_THROW(c.validate());
  auto bad_c = [&](const std::string& field,
                   const std::function<void(dmpc::ControllerNodeOptions&)>& f) {
    auto o = c;
    f(o);
    expect_field([&] { o.validate(); }, field);
  };
  bad_c("options.plant", [](auto& o) { o.plant = -2; });
  bad_c("options.measurement_size", [](auto& o) { o.measurement_size = 0; });
  bad_c("options.samples", [](auto& o) { o.samples = 0; });
  bad_c("options.plan_deadline", [](auto& o) { o.plan_deadline = ms(-1); });
  bad_c("options.measurement_timeout", [](auto& o) { o.measurement_timeout = ms(-1); });
  bad_c("options.handshake_timeout", [](auto& o) { o.handshake_timeout = ms(-1); });
  bad_c("options.rejoin_grace", [](auto& o) { o.rejoin_grace = ms(-1); });
  bad_c("options.drain", [](auto& o) { o.drain = ms(-1); });

  dmpc::PlantNodeOptions p;
  p.input_sizes = {1, 2};
  p.measurement_size = 1;
  p.samples = 1;
  EXPECT_NO_THROW(p.validate());
  auto bad_p = [&](const std::string& field,
                   const std::function<void(dmpc::PlantNodeOptions&)>& f) {
    auto o = p;
    f(o);
    expect_field([&] { o.validate(); }, field);
  };
  bad_p("options.input_sizes", [](auto& o) { o.input_sizes.clear(); });
  bad_p("options.input_sizes[1]", [](auto& o) { o.input_sizes[1] = 0; });
  bad_p("options.initial_inputs", [](auto& o) { o.initial_inputs = {1.0, 2.0}; });  // 3 needed
  bad_p("options.measurement_size", [](auto& o) { o.measurement_size = 0; });
  bad_p("options.samples", [](auto& o) { o.samples = 0; });
  bad_p("options.move_deadline", [](auto& o) { o.move_deadline = ms(-1); });
  bad_p("options.handshake_timeout", [](auto& o) { o.handshake_timeout = ms(-1); });
  bad_p("options.period", [](auto& o) { o.period = std::chrono::nanoseconds(-1); });
  bad_p("options.drain", [](auto& o) { o.drain = ms(-1); });

  dmpc::LaunchOptions l;
  EXPECT_NO_THROW(l.validate());
  auto bad_l = [&](const std::string& field, const std::function<void(dmpc::LaunchOptions&)>& f) {
    auto o = l;
    f(o);
    expect_field([&] { o.validate(); }, field);
  };
  bad_l("options.timeout", [](auto& o) { o.timeout = ms(-1); });
  bad_l("options.poll_interval", [](auto& o) { o.poll_interval = ms(0); });
  bad_l("options.restart_delay", [](auto& o) { o.restart_delay = ms(-1); });

  dmpc::LocalDeploymentOptions d;
  d.controllers = 2;
  d.results = "/tmp/x-";
  EXPECT_NO_THROW(d.validate());
  auto bad_d = [&](const std::string& field,
                   const std::function<void(dmpc::LocalDeploymentOptions&)>& f) {
    auto o = d;
    f(o);
    expect_field([&] { o.validate(); }, field);
    expect_field([&] { dmpc::plan_local_deployment(o); }, field);
  };
  bad_d("options.controllers", [](auto& o) { o.controllers = 0; });
  bad_d("options.ports.first", [](auto& o) { o.ports.first = 0; });
  bad_d("options.ports.last", [](auto& o) { o.ports.last = o.ports.first - 1; });
  bad_d("options.ports.host", [](auto& o) { o.ports.host = "localhost"; });
  bad_d("options.controller_args", [](auto& o) { o.controller_args = {{"--x"}}; });
  bad_d("options.results", [](auto& o) { o.results.clear(); });
  bad_d("options.timeout", [](auto& o) { o.timeout = ms(-1); });
  bad_d("options.max_restarts", [](auto& o) { o.max_restarts = -1; });
  bad_d("options.curve_keys", [](auto& o) { o.curve_keys = "/nonexistent/dmpc-keys"; });
  bad_d("options.curve_keys", [](auto& o) { o.curve_keys = "/bin/sh"; });  // not a directory

  expect_field([] { dmpc::end_with_launcher(std::chrono::seconds(0)); }, "lifetime");
}

// -------------------------------------------------------------------------------------------
// Ports

// A port this test holds (listening): nobody else can bind it while `fd` is open.
struct HeldPort {
  int fd = -1, port = 0;
  HeldPort() {
    fd = ::socket(AF_INET, SOCK_STREAM, 0);
    sockaddr_in a{};
    a.sin_family = AF_INET;
    a.sin_addr.s_addr = htonl(INADDR_LOOPBACK);
    if (fd < 0 || ::bind(fd, reinterpret_cast<sockaddr*>(&a), sizeof a) != 0 ||
        ::listen(fd, 1) != 0)
      return;
    socklen_t len = sizeof a;
    ::getsockname(fd, reinterpret_cast<sockaddr*>(&a), &len);
    port = ntohs(a.sin_port);
  }
  ~HeldPort() {
    if (fd >= 0) ::close(fd);
  }
};

TEST(Ports, FreePortsAreAscendingInRangeAndSkipTakenOnes) {
  const HeldPort held;
  ASSERT_GT(held.port, 0);
  dmpc::PortSearch s;
  s.count = 3;
  s.first = held.port;
  s.last = std::min(held.port + 400, 65535);
  const auto ports = dmpc::pick_free_ports(s);
  ASSERT_EQ(ports.size(), 3u);
  EXPECT_GT(ports[0], held.port);  // the held one is skipped
  EXPECT_LT(ports[0], ports[1]);
  EXPECT_LT(ports[1], ports[2]);
  EXPECT_LE(ports[2], s.last);
  // Only the held port in range: fewer than asked, a TransportError saying so.
  s.count = 1;
  s.last = held.port;
  try {
    dmpc::pick_free_ports(s);
    ADD_FAILURE() << "no TransportError";
  } catch (const dmpc::TransportError& e) {
    EXPECT_NE(std::string(e.what()).find("only 0 of 1 ports free"), std::string::npos) << e.what();
  }
}

TEST(Ports, BadSearchNamesTheField) {
  auto bad = [](const std::string& field, const std::function<void(dmpc::PortSearch&)>& f) {
    dmpc::PortSearch s;
    f(s);
    expect_field([&] { dmpc::pick_free_ports(s); }, field);
  };
  bad("search.count", [](auto& s) { s.count = 0; });
  bad("search.first", [](auto& s) { s.first = 0; });
  bad("search.first", [](auto& s) { s.first = 70000; });
  bad("search.last", [](auto& s) { s.last = s.first - 1; });
  bad("search.last", [](auto& s) { s.last = 65536; });
  bad("search.host", [](auto& s) { s.host = "localhost"; });
}

// -------------------------------------------------------------------------------------------
// The launcher, on /bin/sh

dmpc::LaunchOptions shell() {
  dmpc::LaunchOptions o;
  o.program = "/bin/sh";
  o.timeout = ms(20000);
  return o;
}

std::string temp_path(const std::string& name) {
  return "/tmp/dmpc_runtime_test_" + std::to_string(::getpid()) + "_" + name;
}

std::string contents(const std::string& path) {
  std::ifstream f(path);
  std::stringstream s;
  s << f.rdbuf();
  return s.str();
}

TEST(Launcher, ExitCodesSignalsAndResultFiles) {
  const std::string result = temp_path("result");
  { std::ofstream(result) << "stale\n"; }  // removed before the process starts
  const std::vector<dmpc::ProcessSpec> specs = {
      {"ok", {"-c", "exit 0"}, ""},
      {"three", {"-c", "exit 3"}, ""},
      {"killed", {"-c", "kill -9 $$"}, ""},
      {"writer", {"-c", "test -e \"$0\" || echo fresh > \"$0\"", result}, result}};
  const auto r = dmpc::launch_local_processes(specs, shell());
  EXPECT_FALSE(r.timed_out);
  ASSERT_EQ(r.processes.size(), 4u);
  EXPECT_EQ(r.processes[0].name, "ok");
  EXPECT_EQ(r.processes[0].exit_code, 0);
  EXPECT_EQ(r.processes[0].signal, 0);
  EXPECT_EQ(r.processes[1].exit_code, 3);
  EXPECT_EQ(r.processes[2].exit_code, -1);
  EXPECT_EQ(r.processes[2].signal, SIGKILL);
  EXPECT_FALSE(r.processes[2].killed_at_timeout);
  EXPECT_EQ(r.processes[3].exit_code, 0);
  EXPECT_EQ(r.processes[3].result_file, result);
  EXPECT_EQ(contents(result), "fresh\n");
  for (const auto& p : r.processes) EXPECT_GT(p.pid, 0);
  std::remove(result.c_str());
}

TEST(Launcher, TimeoutKillsWhatIsLeft) {
  auto o = shell();
  o.timeout = ms(300);
  const auto t0 = Clock::now();
  const auto r = dmpc::launch_local_processes(
      {{"quick", {"-c", "exit 0"}, ""}, {"sleeper", {"-c", "exec sleep 30"}, ""}}, o);
  EXPECT_LT(Clock::now() - t0, std::chrono::seconds(10));
  EXPECT_TRUE(r.timed_out);
  ASSERT_EQ(r.processes.size(), 2u);
  EXPECT_EQ(r.processes[0].exit_code, 0);
  EXPECT_FALSE(r.processes[0].killed_at_timeout);
  EXPECT_EQ(r.processes[1].signal, SIGKILL);
  EXPECT_TRUE(r.processes[1].killed_at_timeout);
  EXPECT_GE(r.wall_seconds, 0.3);
}

// on_poll kills from outside: the sleeper is SIGKILLed by the launcher (not by itself), reaped,
// and the restart rule sees that kill; resident_kib reads a live process's VmRSS and -1 after.
TEST(Launcher, OnPollKillsFromOutsideAndTheRuleRestarts) {
  auto o = shell();
  o.timeout = ms(20000);
  std::vector<long> rss;
  int polls = 0;
  o.on_poll = [&](const std::vector<dmpc::ProcessOutcome>& running) {
    std::vector<std::string> kill;
    for (const auto& p : running)
      if (p.name == "sleeper" && ++polls == 20) {
        rss.push_back(dmpc::resident_kib(p.pid));
        kill.push_back(p.name);
      }
    return kill;
  };
  o.restart = [](const dmpc::ProcessOutcome& p) -> std::optional<dmpc::ProcessSpec> {
    if (p.name == "sleeper" && p.signal == SIGKILL)
      return dmpc::ProcessSpec{"after", {"-c", "exit 0"}, ""};
    return std::nullopt;
  };
  const auto t0 = Clock::now();
  const auto r = dmpc::launch_local_processes({{"sleeper", {"-c", "exec sleep 30"}, ""}}, o);
  EXPECT_LT(Clock::now() - t0, std::chrono::seconds(10));
  EXPECT_FALSE(r.timed_out);
  ASSERT_EQ(r.processes.size(), 2u);
  EXPECT_EQ(r.processes[0].signal, SIGKILL);
  EXPECT_FALSE(r.processes[0].killed_at_timeout);
  EXPECT_EQ(r.processes[1].name, "after");
  EXPECT_EQ(r.processes[1].exit_code, 0);
  ASSERT_EQ(rss.size(), 1u);
  EXPECT_GT(rss[0], 0);  // sleep(1) is resident in some hundred KiB
  EXPECT_EQ(dmpc::resident_kib(r.processes[0].pid), -1);
  // A name that is not running is a bug of the callback, named.
  auto wrong = shell();
  wrong.on_poll = [](const std::vector<dmpc::ProcessOutcome>&) {
    return std::vector<std::string>{"nobody"};
  };
  expect_field(
      [&] {
        dmpc::launch_local_processes({{"sleeper", {"-c", "exec sleep 30"}, ""}}, wrong);
      },
      "on_poll");
  // A callback that throws: the exception comes through, and the sleeper was killed and
  // reaped first (its pid is gone), not left running.
  auto throwing = shell();
  int sleeper = -1;
  throwing.on_poll =
      [&sleeper](const std::vector<dmpc::ProcessOutcome>& running) -> std::vector<std::string> {
    sleeper = running.at(0).pid;
    throw std::runtime_error("monitor failed");
  };
  EXPECT_THROW(dmpc::launch_local_processes({{"sleeper", {"-c", "exec sleep 30"}, ""}}, throwing),
               std::runtime_error);
  ASSERT_GT(sleeper, 0);
  EXPECT_EQ(::kill(sleeper, 0), -1);
  EXPECT_EQ(errno, ESRCH);
}

TEST(Launcher, RestartsWhatTheRuleReturnsAfterTheDelay) {
  auto o = shell();
  o.restart_delay = ms(200);
  std::vector<std::string> seen;
  o.restart = [&seen](const dmpc::ProcessOutcome& p) -> std::optional<dmpc::ProcessSpec> {
    seen.push_back(p.name);
    if (p.name == "dies" && p.signal == SIGKILL)
      return dmpc::ProcessSpec{"dies-again", {"-c", "exit 7"}, ""};
    return std::nullopt;
  };
  const auto r = dmpc::launch_local_processes({{"dies", {"-c", "kill -9 $$"}, ""}}, o);
  EXPECT_FALSE(r.timed_out);
  ASSERT_EQ(r.processes.size(), 2u);
  EXPECT_EQ(r.processes[0].signal, SIGKILL);
  EXPECT_EQ(r.processes[1].name, "dies-again");
  EXPECT_EQ(r.processes[1].exit_code, 7);
  EXPECT_EQ(seen, (std::vector<std::string>{"dies", "dies-again"}));
  EXPECT_GE(r.wall_seconds, 0.2);
}

TEST(Launcher, ErrorsAreClear) {
  expect_field([] { dmpc::launch_local_processes({}, shell()); }, "processes");
  expect_field([] { dmpc::launch_local_processes({{"", {}, ""}}, shell()); }, "processes[0].name");
  expect_field(
      [] {
        dmpc::launch_local_processes({{"a", {"-c", "exit 0"}, ""}, {"a", {}, ""}}, shell());
      },
      "processes[1].name");
  auto bad = shell();
  bad.timeout = ms(-5);
  expect_field(
      [&] {
        dmpc::launch_local_processes({{"a", {"-c", "exit 0"}, ""}}, bad);
      },
      "options.timeout");
  // A program that cannot run: LaunchError naming it and the process.
  auto missing = shell();
  missing.program = "/nonexistent/dmpc-node";
  try {
    dmpc::launch_local_processes({{"plant", {}, ""}}, missing);
    ADD_FAILURE() << "no LaunchError";
  } catch (const dmpc::LaunchError& e) {
    const std::string what = e.what();
    EXPECT_NE(what.find("/nonexistent/dmpc-node"), std::string::npos) << what;
    EXPECT_NE(what.find("'plant'"), std::string::npos) << what;
  }
  // A restart under a name already used: the rest is killed, then InvalidArgument("restart").
  auto again = shell();
  again.restart = [](const dmpc::ProcessOutcome& p) -> std::optional<dmpc::ProcessSpec> {
    if (p.name == "first") return dmpc::ProcessSpec{"second", {"-c", "exit 0"}, ""};
    return std::nullopt;
  };
  const auto t0 = Clock::now();
  expect_field(
      [&] {
        dmpc::launch_local_processes(
            {{"first", {"-c", "exit 0"}, ""}, {"second", {"-c", "exec sleep 30"}, ""}}, again);
      },
      "restart");
  EXPECT_LT(Clock::now() - t0, std::chrono::seconds(10));  // the sleeper was killed, not waited for
}

// The command lines of a deployment: the node convention, in order, and the restart rule.
TEST(Launcher, DeploymentPlanWritesTheNodeCommandLines) {
  const HeldPort held;
  ASSERT_GT(held.port, 0);
  dmpc::LocalDeploymentOptions d;
  d.controllers = 2;
  d.ports.first = held.port;
  d.ports.last = std::min(held.port + 400, 65535);
  d.program = "/bin/true";
  d.args = {"--scheme", "cpdmpc"};
  d.controller_args = {{"--die-at-sample", "5"}, {}};
  d.results = "/tmp/run-";
  d.timeout = ms(1234);
  d.restart_after = ms(50);
  const auto plan = dmpc::plan_local_deployment(d);
  ASSERT_EQ(plan.ports.size(), 3u);
  EXPECT_GT(plan.ports[0], held.port);
  std::string list;
  for (size_t i = 0; i < 3; ++i) {
    EXPECT_EQ(plan.endpoints[i], "tcp://127.0.0.1:" + std::to_string(plan.ports[i]));
    list += (i ? "," : "") + plan.endpoints[i];
  }
  ASSERT_EQ(plan.processes.size(), 3u);
  using Args = std::vector<std::string>;
  EXPECT_EQ(plan.processes[0].name, "plant");
  EXPECT_EQ(plan.processes[0].args, (Args{"--role", "plant", "--scheme", "cpdmpc", "--endpoints",
                                          list, "--out", "/tmp/run-plant.json"}));
  EXPECT_EQ(plan.processes[0].result_file, "/tmp/run-plant.json");
  EXPECT_EQ(plan.processes[1].name, "controller0");
  EXPECT_EQ(plan.processes[1].args,
            (Args{"--role", "controller", "--id", "0", "--die-at-sample", "5", "--scheme", "cpdmpc",
                  "--endpoints", list, "--out", "/tmp/run-controller0.json"}));
  EXPECT_EQ(plan.processes[2].args,
            (Args{"--role", "controller", "--id", "1", "--scheme", "cpdmpc", "--endpoints", list,
                  "--out", "/tmp/run-controller1.json"}));
  EXPECT_EQ(plan.launch.program, "/bin/true");
  EXPECT_EQ(plan.launch.timeout, ms(1234));
  EXPECT_EQ(plan.launch.restart_delay, ms(50));
  ASSERT_TRUE(static_cast<bool>(plan.launch.restart));
  dmpc::ProcessOutcome ended;
  ended.name = "controller0";
  ended.signal = SIGKILL;
  const auto joiner = plan.launch.restart(ended);
  ASSERT_TRUE(joiner.has_value());
  EXPECT_EQ(joiner->name, "controller0-rejoin");
  EXPECT_EQ(joiner->args,
            (Args{"--role", "controller", "--id", "0", "--scheme", "cpdmpc", "--endpoints", list,
                  "--out", "/tmp/run-controller0-rejoin.json", "--rejoin"}));
  EXPECT_EQ(joiner->result_file, "/tmp/run-controller0-rejoin.json");
  ended.name = "controller0-rejoin";  // max_restarts = 1: a joiner is not restarted again
  EXPECT_FALSE(plan.launch.restart(ended).has_value());
  // max_restarts = 3: three joiners per controller, numbered from the second.
  d.max_restarts = 3;
  const auto repeated = dmpc::plan_local_deployment(d);
  std::vector<std::string> names;
  dmpc::ProcessOutcome last;
  last.name = "controller1";
  last.signal = SIGKILL;
  for (int n = 0; n < 4; ++n) {
    const auto next = repeated.launch.restart(last);
    if (!next) break;
    EXPECT_EQ(next->args.back(), "--rejoin");
    names.push_back(next->name);
    last.name = next->name;
  }
  EXPECT_EQ(names, (std::vector<std::string>{"controller1-rejoin", "controller1-rejoin2",
                                             "controller1-rejoin3"}));
  d.max_restarts = 1;
  ended.name = "plant";
  EXPECT_FALSE(plan.launch.restart(ended).has_value());
  ended.name = "controller1";
  ended.signal = 0;
  ended.exit_code = 4;  // only a SIGKILL brings a controller back
  EXPECT_FALSE(plan.launch.restart(ended).has_value());
  d.restart_after = ms(-1);
  EXPECT_FALSE(static_cast<bool>(dmpc::plan_local_deployment(d).launch.restart));
  // The CURVE key directory reaches every process, a joiner too.
  d.curve_keys = "/tmp";
  d.restart_after = ms(50);
  const auto secured = dmpc::plan_local_deployment(d);
  for (const auto& p : secured.processes) {
    ASSERT_GE(p.args.size(), 2u);
    EXPECT_EQ(Args(p.args.end() - 2, p.args.end()), (Args{"--curve-keys", "/tmp"})) << p.name;
  }
  ended.name = "controller1";
  ended.signal = SIGKILL;
  const auto secured_joiner = secured.launch.restart(ended);
  ASSERT_TRUE(secured_joiner.has_value());
  EXPECT_EQ(secured_joiner->args,
            (Args{"--role", "controller", "--id", "1", "--scheme", "cpdmpc", "--endpoints",
                  secured.endpoints[0] + "," + secured.endpoints[1] + "," + secured.endpoints[2],
                  "--out", "/tmp/run-controller1-rejoin.json", "--curve-keys", "/tmp",
                  "--rejoin"}));
}

// -------------------------------------------------------------------------------------------

// The usage example of docs/distributed.md is this file's code between the markers, verbatim.
TEST(Docs, UsageExampleIsThisTestsCode) {
  const std::string source = contents(DMPC_THIS_TEST_SOURCE);
  const std::string docs = contents(DMPC_DISTRIBUTED_DOC);
  const std::string begin = "// [docs/distributed.md: library pieces]\n", end = "// [end]\n";
  const auto a = source.find(begin), b = source.find(end);
  ASSERT_NE(a, std::string::npos);
  ASSERT_NE(b, std::string::npos);
  const std::string snippet = source.substr(a + begin.size(), b - a - begin.size());
  EXPECT_NE(docs.find("```cpp\n" + snippet + "```\n"), std::string::npos)
      << "docs/distributed.md does not quote this block of " << DMPC_THIS_TEST_SOURCE << ":\n"
      << snippet;
}

}  // namespace
