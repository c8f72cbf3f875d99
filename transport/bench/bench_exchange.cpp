// Round-trip time of one exchange on loopback TCP: N ZmqNodes (one thread and one ZeroMQ context
// each, as if they were processes) each publish a plan and collect every peer's, N = 2, 4, 8.
// One iteration = one all-to-all round (the sample-to-sample latency of Algorithm 1's step 6).
#include <dmpc/transport/zmq_exchange.hpp>

#include <benchmark/benchmark.h>

#include <atomic>
#include <memory>
#include <thread>
#include <vector>

#include <arpa/inet.h>
#include <netinet/in.h>
#include <sys/socket.h>
#include <unistd.h>

namespace {

void BM_Exchange(benchmark::State& state) {
  const int N = static_cast<int>(state.range(0));
  const dmpc::Index numbers = state.range(1);
  const auto ports = dmpc::free_loopback_ports(N);
  if (static_cast<int>(ports.size()) != N) {
    state.SkipWithError("no free ports");
    return;
  }
  std::vector<std::string> endpoints;
  for (int p : ports) endpoints.push_back("tcp://127.0.0.1:" + std::to_string(p));
  const std::vector<dmpc::Index> sizes(static_cast<size_t>(N), numbers);
  std::vector<std::shared_ptr<dmpc::ZmqNode>> nodes;
  std::vector<std::unique_ptr<dmpc::ZmqExchange<double>>> ex;
  auto others = [N](int i) {
    std::vector<dmpc::Index> v;
    for (int j = 0; j < N; ++j)
      if (j != i) v.push_back(j);
    return v;
  };
  // Inboxes as the core makes them: one slot per sender, sender preset.
  auto inbox_of = [&](int i) {
    dmpc::Inbox<double> inbox;
    for (dmpc::Index j : others(i)) {
      dmpc::Message<double> slot;
      slot.sender = j;
      slot.payload.setZero(numbers);
      inbox.push_back(slot);
    }
    return inbox;
  };
  for (int i = 0; i < N; ++i) {
    dmpc::NodeSettings s;
    s.id = i;
    s.endpoints = endpoints;
    s.subscribe = {dmpc::wire::Kind::Plan};
    s.linger_ms = 0;
    s.log = false;
    nodes.push_back(std::make_shared<dmpc::ZmqNode>(s));
    ex.push_back(std::make_unique<dmpc::ZmqExchange<double>>(
        nodes.back(), sizes, std::chrono::milliseconds(2000), others(i)));
  }
  {
    std::vector<int> everyone;
    std::vector<std::thread> hs;
    std::atomic<int> through{0};
    for (int i = 0; i < N; ++i)
      hs.emplace_back([&, i] {
        std::vector<int> peers;
        for (int j = 0; j < N; ++j)
          if (j != i) peers.push_back(j);
        if (nodes[static_cast<size_t>(i)]->handshake(peers, std::chrono::seconds(20))) ++through;
      });
    for (auto& t : hs) t.join();
    if (through != N) {
      state.SkipWithError("handshake failed");
      return;
    }
  }
  // Peers 1..N-1 run rounds until told to stop; node 0 runs in the benchmark loop.
  std::atomic<bool> stop{false};
  std::vector<std::thread> peers;
  for (int i = 1; i < N; ++i)
    peers.emplace_back([&, i] {
      dmpc::Message<double> m;
      m.sender = i;
      m.payload = dmpc::Vector<double>::Constant(numbers, 0.5);
      dmpc::Inbox<double> inbox = inbox_of(i);
      for (std::int64_t k = 0; !stop.load(); ++k) {
        m.sample = k;
        ex[static_cast<size_t>(i)]->publish(m);
        ex[static_cast<size_t>(i)]->collect(i, k + 1, inbox);  // waits for every peer's sample k
      }
    });
  dmpc::Message<double> m;
  m.sender = 0;
  m.payload = dmpc::Vector<double>::Constant(numbers, 0.5);
  dmpc::Inbox<double> inbox = inbox_of(0);
  std::int64_t k = 0;
  for (auto _ : state) {
    m.sample = k;
    ex[0]->publish(m);
    ex[0]->collect(0, k + 1, inbox);
    ++k;
  }
  stop = true;
  // One more round releases the peers waiting for node 0's last plan.
  m.sample = k;
  ex[0]->publish(m);
  for (auto& t : peers) t.join();
  std::int64_t misses = 0;
  for (int j = 1; j < N; ++j) misses += nodes[0]->stats().peers[static_cast<size_t>(j)].misses;
  state.counters["misses"] = static_cast<double>(misses);
  state.counters["frame_bytes"] =
      static_cast<double>(dmpc::wire::frame_bytes(static_cast<size_t>(numbers)));
}

// (N peers, numbers per plan): 1 = CP-DMPC with n_ui = 1, 4 = DMPC with Nu = 4.
BENCHMARK(BM_Exchange)
    ->ArgsProduct({{2, 4, 8}, {1, 4}})
    ->ArgNames({"N", "numbers"})
    ->UseRealTime()
    ->Unit(benchmark::kMicrosecond)
    ->MinTime(1.0);

}  // namespace

BENCHMARK_MAIN();
