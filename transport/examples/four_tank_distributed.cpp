// four_tank_distributed: the four-tank closed loop of the paper's section 5.1 with each local
// controller in its own process and the plant in another, over ZeroMQ on 127.0.0.1, next to the
// same loop in one process (dmpc::DistributedMpc). Unconstrained CP-DMPC and DMPC on the
// linearised ZOH model, the nonlinear CVODE plant, Np = 15, Nu = 4, Q = 1, R = 0.01, beta = 0.1,
// Ts = 5 s, set-points of dmpc::plants::four_tank::setpoint (r(k+1) held over the horizon).
//
//   four_tank_distributed [--scheme both] [--samples 1200] [--drop 0.2] [--die-at 1:200] ...
//   four_tank_distributed --curve-keygen DIR, then four_tank_distributed --curve-keys DIR ...
//
// A program on dmpc::zmq's pieces: the launcher starts it as `--role plant` (a PlantNode) and
// `--role controller --id i` (a ControllerNode) with plan_local_deployment and
// launch_local_processes, then runs the in-process loop and reports. Options, problem and report:
// four_tank_setup.hpp. docs/distributed.md has the protocol and the measured figures.
#include "four_tank_setup.hpp"

#include <dmpc/transport/local_launch.hpp>
#include <dmpc/transport/zmq_nodes.hpp>

#include <CLI/CLI.hpp>

#include <algorithm>
#include <cstdio>
#include <cstdlib>
#include <iostream>
#include <stdexcept>

#include <signal.h>
#include <unistd.h>

namespace {

using namespace four_tank_example;
using ms = std::chrono::milliseconds;

constexpr int kExitUsage = 2, kExitHandshake = 3, kExitPlantLost = 4, kExitError = 5, kExitBind = 6;

// A flat history as rows of `width`.
template <typename T>
json rows(const std::vector<T>& flat, size_t width) {
  json r = json::array();
  for (size_t i = 0; i + width <= flat.size(); i += width)
    r.push_back(std::vector<T>(flat.begin() + static_cast<std::ptrdiff_t>(i),
                               flat.begin() + static_cast<std::ptrdiff_t>(i + width)));
  return r;
}

// --role plant: measures [h1..h4, q_a, q_b] (plant_options), applies the moves. The history is
// kept in flat arrays reserved up front and turned into JSON at the end, so that the plant's
// resident memory stays flat over a long run (the soak's leak check reads it).
dmpc::NodeStatus run_plant(const Options& o, const Problem& pb, std::shared_ptr<dmpc::ZmqNode> node,
                           json& out) {
  auto plant = dmpc::PlantNode::make(node, plant_options(o, pb));
  pl::FourTankSimulator sim(pb.p);
  Eigen::Vector2d q = pb.op.q;
  const auto K = static_cast<size_t>(o.samples), n = static_cast<size_t>(pb.N);
  std::vector<double> levels, inputs;
  std::vector<int> arrived;
  levels.reserve(4 * (K + 1));
  inputs.reserve(2 * K);
  arrived.reserve(n * K);
  const ProgressFile progress(o.progress, true);
  dmpc::PlantNodeIo io;
  io.measure = [&](std::int64_t k, double* m) {
    progress.write(k);
    for (int i = 0; i < 6; ++i) m[i] = i < 4 ? sim.levels()(i) : q(i - 4);
  };
  io.advance = [&](std::int64_t, const dmpc::Vector<double>& u, const std::vector<bool>& fresh) {
    for (int i = 0; i < 4; ++i) levels.push_back(sim.levels()(i));
    inputs.insert(inputs.end(), {u(0), u(1)});
    arrived.insert(arrived.end(), fresh.begin(), fresh.end());
    q = pb.flows(u);  // a missing move: the controller's last input is held
    sim.step(q, pb.Ts);
  };
  const auto r = plant.run(io);
  if (r.status != dmpc::NodeStatus::Done) return r.status;
  for (int i = 0; i < 4; ++i) levels.push_back(sim.levels()(i));
  const auto& t = r.round_us;
  out.update({{"levels", rows(levels, 4)},
              {"u", rows(inputs, 2)},
              {"arrived", rows(arrived, n)},
              {"fallback_samples", r.fallback_samples},
              {"wall_s", r.wall_seconds},
              {"round_us",
               {{"mean", t.mean}, {"p50", t.p50}, {"p90", t.p90}, {"p99", t.p99}, {"max", t.max}}},
              {"node", json::parse(dmpc::stats_json(*node, r.tcp_at_start))}});
  return r.status;
}

// --role controller --id i: controller i on the deviation state of its tanks.
dmpc::NodeStatus run_controller(const Options& o, const Problem& pb,
                                std::shared_ptr<dmpc::ZmqNode> node, json& out) {
  const int me = o.id;
  auto controller = dmpc::ControllerNode<double>::make(
      node, dmpc::LocalController<double>::make(pb.model, me, pb.tuning, pb.scheme),
      pb.message_sizes(), controller_options(o));
  const auto width = static_cast<size_t>(pb.model.inputs(me));
  std::vector<double> us, dus;  // flat, reserved: flat resident memory (see run_plant)
  us.reserve(width * static_cast<size_t>(o.samples));
  dus.reserve(width * static_cast<size_t>(o.samples));
  dmpc::ControllerNodeIo<double> io;
  io.state = [&](std::int64_t, const std::vector<double>& m, Eigen::Ref<dmpc::Vector<double>> x) {
    x = pb.local_state(m, me);
  };
  io.reference = [&](std::int64_t k, Eigen::Ref<dmpc::Matrix<double>> ref) {
    ref.setConstant(pb.reference(k)(me));
  };
  io.held_input = [&](const std::vector<double>& m, Eigen::Ref<dmpc::Vector<double>> u) {
    u = pb.held_input(m, me);
  };
  io.peer_input = [&](dmpc::Index j, const std::vector<double>& m,
                      Eigen::Ref<dmpc::Vector<double>> u) {
    u = pb.held_input(m, static_cast<int>(j));
  };
  io.before_round = [&](std::int64_t k) {  // fault injection: kill -9 of this controller
    if (k == o.die_at_sample) {
      std::fflush(nullptr);
      kill(getpid(), SIGKILL);
    }
  };
  io.on_step = [&](std::int64_t, const dmpc::LocalStep<double>& s) {
    us.insert(us.end(), s.u.data(), s.u.data() + s.u.size());
    dus.insert(dus.end(), s.du.data(), s.du.data() + s.du.size());
  };
  const auto r = controller.run(io);
  out.update({{"id", me}, {"rejoin", o.rejoin}});
  if (r.started)
    out.update({{"first_sample", r.first_sample},
                {"samples_done", r.samples_done},
                {"steps_with_dead_peer", r.steps_with_dead_peer},
                {"u", rows(us, width)},
                {"du", rows(dus, width)},
                {"node", json::parse(dmpc::stats_json(*node, r.tcp_at_start))}});
  return r.status;
}

int run_node(const Options& o) {
  if (!dmpc::end_with_launcher(std::chrono::seconds(o.timeout_s))) return kExitError;
  const Problem pb(o.problem, o.scheme);
  const bool plant = o.role == "plant";
  if (!plant && (o.id < 0 || o.id >= pb.N)) return kExitUsage;
  if (static_cast<int>(o.endpoints.size()) != pb.N + 1) {
    std::cerr << o.role << ": --endpoints needs " << pb.N + 1 << " entries\n";
    return kExitUsage;
  }
  std::shared_ptr<dmpc::ZmqNode> node;
  try {
    node = std::make_shared<dmpc::ZmqNode>(node_settings(o, pb, plant ? pb.N : o.id));
  } catch (const dmpc::TransportError& e) {
    std::cerr << e.what() << "\n";
    return kExitBind;
  }
  json out = {{"role", o.role}, {"scheme", o.scheme}};
  const dmpc::NodeStatus status = plant ? run_plant(o, pb, node, out)
                                        : run_controller(o, pb, node, out);
  out["status"] = dmpc::to_string(status);
  if (out.contains("node")) node->send_bye();  // after the counters: the bye is counted
  write_json(o.out, out);
  return status == dmpc::NodeStatus::Done              ? 0
         : status == dmpc::NodeStatus::HandshakeFailed ? kExitHandshake
                                                       : kExitPlantLost;
}

// One scheme: the plant and the controllers as processes, then what they wrote. With
// --kill-every the launcher SIGKILLs a controller every that many samples (by the plant's
// progress file) and samples every process's resident memory every --monitor-every samples.
json run_distributed(const Options& o, const std::string& scheme, int& next_port,
                     const Problem& pb) {
  dmpc::LocalDeploymentOptions d;
  d.controllers = pb.N;
  d.ports.first = next_port;
  d.ports.last = std::min(next_port + 3999, 65535);
  d.results = o.workdir + "/" + scheme + "-";
  d.timeout = std::chrono::seconds(o.timeout_s + 5);
  d.restart_after = ms(o.restart_after_ms);
  if (o.kill_every > 0) d.max_restarts = o.samples / o.kill_every + 1;
  d.controller_args = controller_args(o, pb.N);
  d.args = node_args(o, scheme);
  d.curve_keys = o.curve_keys;
  const std::string progress_path = d.results + "progress";
  if (o.monitor_every > 0) d.args.insert(d.args.end(), {"--progress", progress_path});
  dmpc::LocalDeployment plan = dmpc::plan_local_deployment(d);
  next_port = plan.ports.back() + 1;
  write_json(d.results + "endpoints.json",
             {{"endpoints", plan.endpoints}});  // for tests that talk to the nodes
  Monitor monitor(o, pb.N, progress_path);
  if (o.monitor_every > 0)
    plan.launch.on_poll = [&monitor](const std::vector<dmpc::ProcessOutcome>& running) {
      return monitor.poll(running);
    };
  json run = run_record(scheme, o.samples, plan,
                        dmpc::launch_local_processes(plan.processes, plan.launch));
  if (o.monitor_every > 0) run["monitor"] = monitor.record();
  return run;
}

int run_launcher(Options o) {
  const std::vector<std::string> schemes = o.scheme == "both"
                                               ? std::vector<std::string>{"cpdmpc", "dmpc"}
                                               : std::vector<std::string>{o.scheme};
  validate_soak_options(o, Problem(o.problem, "cpdmpc").N);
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
    const Problem pb(o.problem, scheme);
    json run = run_distributed(o, scheme, next_port, pb);
    run = analyse(pb, o.samples, o.subscribe_all, run, run_in_process(pb, o.samples));
    if (run.contains("monitor")) run["soak"] = soak_analysis(pb, o, run);
    if (!o.quiet) print_summary(run, o.samples);
    if (!o.quiet && run.contains("soak")) print_soak(run["soak"]);
    if (run.contains("soak")) write_rss_table(run["soak"], o.workdir + "/" + scheme + "-rss.tsv");
    ok = ok && ended_as_intended(run, !o.die_at.empty() || o.kill_every > 0);
    report["runs"].push_back(run);
  }
  report["ok"] = ok;
  write_json(o.report, report);
  return ok ? 0 : 1;
}

}  // namespace

int main(int argc, char** argv) {
  Options o;
  CLI::App app{
      "Four-tank closed loop (paper section 5.1) with each local controller in its own "
      "process over ZeroMQ on 127.0.0.1, compared with the in-process run"};
  add_options(app, o);
  try {
    app.parse(argc, argv);
  } catch (const CLI::ParseError& e) {
    return app.exit(e) == 0 ? 0 : kExitUsage;
  }
  try {
    if (!o.curve_keygen.empty()) {
      const int nodes = Problem(o.problem, "cpdmpc").N + 1;  // the controllers and the plant
      dmpc::write_curve_keys(o.curve_keygen, nodes);
      std::cout << "wrote CURVE key pairs of nodes 0.." << nodes - 1 << " to " << o.curve_keygen
                << "\n";
      return 0;
    }
    return o.role == "launcher" ? run_launcher(o) : run_node(o);
  } catch (const std::exception& e) {
    std::cerr << "four_tank_distributed (" << o.role << "): " << e.what() << "\n";
    return kExitError;
  }
}
