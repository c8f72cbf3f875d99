// Links the ZeroMQ transport dmpc::zmq like a user would (its headers, libzmq through the
// package's find_dependency(cppzmq)): two nodes on loopback ports it picks, a handshake and one
// round, and a process started by the launcher.
#include <dmpc/transport/local_launch.hpp>
#include <dmpc/transport/zmq_exchange.hpp>
#include <dmpc/transport/zmq_nodes.hpp>

#include <chrono>
#include <iostream>
#include <memory>
#include <thread>

int main() {
  int failures = 0;
  auto check = [&failures](bool ok, const char* what) {
    std::cout << (ok ? "ok   " : "FAIL ") << what << "\n";
    failures += ok ? 0 : 1;
  };
  using dmpc::wire::Kind;
  const auto ports = dmpc::free_loopback_ports(2);
  check(ports.size() == 2, "two loopback ports");
  if (ports.size() != 2) return 1;
  dmpc::NodeSettings s;
  for (int p : ports) s.endpoints.push_back("tcp://127.0.0.1:" + std::to_string(p));
  s.log = false;
  s.linger_ms = 100;
  auto a = std::make_shared<dmpc::ZmqNode>(s);
  s.id = 1;
  auto b = std::make_shared<dmpc::ZmqNode>(s);
  a->expect(Kind::Plan, 1, 1);
  std::thread tb([&] { b->handshake(std::chrono::seconds(10)); });
  const bool through = a->handshake(std::chrono::seconds(10));
  tb.join();
  check(through, "handshake");
  const double plan = 0.25;
  b->send(Kind::Plan, 0, &plan, 1);
  const int got = a->gather(Kind::Plan, 0, {1},
                            dmpc::ZmqNode::Clock::now() + std::chrono::seconds(5));
  check(got == 1 && a->latest(Kind::Plan, 1).payload == std::vector<double>{0.25},
        "one plan over TCP");

  dmpc::LaunchOptions o;
  o.program = "/bin/sh";
  const auto r = dmpc::launch_local_processes({{"shell", {"-c", "exit 5"}, ""}}, o);
  check(r.processes.size() == 1 && r.processes[0].exit_code == 5, "launcher exit code");
  check(std::string(dmpc::to_string(dmpc::NodeStatus::PlantLost)) == "plant_lost",
        "node status names");
  return failures == 0 ? 0 : 1;
}
