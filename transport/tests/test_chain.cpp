// ZeroMQ at scale: nodes connect only to their neighbourhood. A chain of 32 controllers (input i
// acts on subsystems i-1, i, i+1), each with its own ZmqNode, sockets and thread, and a linear
// plant node in the test thread, over loopback TCP: the moves equal the in-process
// DistributedMpc run sample by sample (both schemes), and every node holds exactly the
// connections of its neighbourhood (a controller 2 or 3 peers, the plant 32), not N - 1.
// Threads in one process rather than 33 processes: 2 shared cores would make those flaky.
#include <dmpc/control/controller.hpp>
#include <dmpc/transport/zmq_exchange.hpp>

#include <gtest/gtest.h>

#include "chain_plant.hpp"

#include <algorithm>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <memory>
#include <string>
#include <thread>
#include <vector>

namespace {

using dmpc::Index;
using dmpc::wire::Kind;
using Clock = std::chrono::steady_clock;
using ms = std::chrono::milliseconds;

constexpr int kChain = 32;

dmpc::CoupledModel<double> chain_model(int n) {
  return dmpc_transport_test::chain_model(n, 0.002, 0.001);
}
using dmpc_transport_test::in_process_moves;
using dmpc_transport_test::initial_state;
using dmpc_transport_test::plant_step;

double reference_of(int i) { return 0.2 + 0.5 * std::sin(0.7 * i); }

struct ControllerResult {
  std::string error;
  int samples_done = 0;
  std::vector<double> u;  // one per sample (n_ui = 1)
  dmpc::TcpCounters after_handshake, at_end;
  bool through = false;
};

struct ChainRun {
  std::vector<dmpc::Vector<double>> plant_u;  // the moves the plant applied
  std::vector<ControllerResult> controllers;
  dmpc::TcpCounters plant_after_handshake, plant_at_end;
  std::vector<std::vector<int>> links;  // per node
  std::string plant_error;
  double handshake_s = 0, loop_s = 0;
  std::int64_t plan_misses = 0, move_misses = 0, rejected = 0;
};

ChainRun run_chain(const dmpc::CoupledModel<double>& model, const dmpc::Tuning<double>& tuning,
                   dmpc::Scheme scheme, int samples) {
  const int N = static_cast<int>(model.subsystems());
  const int plant = N;
  const auto ports = dmpc::free_loopback_ports(N + 1);
  ChainRun run;
  if (static_cast<int>(ports.size()) != N + 1) {
    run.plant_error = "no free ports";
    return run;
  }
  std::vector<std::string> endpoints;
  for (int p : ports) endpoints.push_back("tcp://127.0.0.1:" + std::to_string(p));  // loopback only

  std::vector<dmpc::LocalController<double>> locals;
  std::vector<Index> sizes;
  for (int i = 0; i < N; ++i) {
    locals.push_back(dmpc::LocalController<double>::make(model, i, tuning, scheme));
    sizes.push_back(locals.back().message_size());
  }
  // Every node is created here (it binds and connects at once), then used by one thread only.
  std::vector<std::shared_ptr<dmpc::ZmqNode>> nodes;
  for (int id = 0; id <= N; ++id) {
    dmpc::NodeSettings s;
    s.id = id;
    s.endpoints = endpoints;
    s.links = dmpc::neighbourhood_links(model, id, plant);
    s.subscribe = id == plant ? std::vector<Kind>{Kind::Move}
                              : std::vector<Kind>{Kind::Plan, Kind::Measurement};
    s.linger_ms = 200;  // the last moves reach the plant before a socket closes
    s.log = false;
    run.links.push_back(s.links);
    nodes.push_back(std::make_shared<dmpc::ZmqNode>(s));
  }
  const auto nx = static_cast<std::uint32_t>(model.total_states());
  std::vector<std::unique_ptr<dmpc::ZmqExchange<double>>> exchanges;
  for (int i = 0; i < N; ++i) {
    nodes[static_cast<size_t>(i)]->expect(Kind::Measurement, plant, nx);
    exchanges.push_back(
        std::make_unique<dmpc::ZmqExchange<double>>(nodes[static_cast<size_t>(i)], sizes, ms(3000),
                                                    locals[static_cast<size_t>(i)].neighbours()));
  }
  for (int i = 0; i < N; ++i) nodes[static_cast<size_t>(plant)]->expect(Kind::Move, i, 1);

  const auto Np = tuning.horizon.prediction;
  run.controllers.resize(static_cast<size_t>(N));
  std::vector<std::thread> threads;
  for (int i = 0; i < N; ++i)
    threads.emplace_back([&, i] {
      auto& r = run.controllers[static_cast<size_t>(i)];
      try {
        auto& node = *nodes[static_cast<size_t>(i)];
        auto& ex = *exchanges[static_cast<size_t>(i)];
        auto& local = locals[static_cast<size_t>(i)];
        auto inbox = local.make_inbox();
        local.reset(dmpc::Vector<double>::Zero(2), dmpc::Vector<double>::Zero(1));
        dmpc::Matrix<double> ref = dmpc::Matrix<double>::Constant(1, Np, reference_of(i));
        r.through = node.handshake(ms(10000));
        if (!r.through) return;
        node.meter();
        r.after_handshake = node.stats().tcp;
        const auto s0 = model.state_offset(i);
        for (int k = 0; k < samples; ++k) {
          if (node.gather(Kind::Measurement, k, {plant}, Clock::now() + ms(3000)) != 1) {
            r.error = "no measurement at sample " + std::to_string(k);
            break;
          }
          const auto& m = node.latest(Kind::Measurement, plant).payload;
          const dmpc::Vector<double> x = Eigen::Map<const dmpc::Vector<double>>(m.data() + s0, 2);
          ex.collect(i, local.sample(), inbox);
          const auto& step = local.step(x, ref, inbox);
          ex.publish(step.message);
          node.send(Kind::Move, k, step.u.data(), static_cast<size_t>(step.u.size()));
          r.u.push_back(step.u(0));
          ++r.samples_done;
        }
        // Stay (answering, flushing) until the plant says bye: it returns at once then.
        node.gather(Kind::Measurement, samples, {plant}, Clock::now() + ms(3000));
        node.meter();
        r.at_end = node.stats().tcp;
      } catch (const std::exception& e) {
        r.error = e.what();
      }
    });

  // The plant, in this thread.
  auto& pnode = *nodes[static_cast<size_t>(plant)];
  const auto t0 = Clock::now();
  try {
    if (pnode.handshake(ms(10000))) {
      pnode.meter();
      run.plant_after_handshake = pnode.stats().tcp;
      const auto t1 = Clock::now();
      run.handshake_s = std::chrono::duration<double>(t1 - t0).count();
      std::vector<int> controllers;
      for (int i = 0; i < N; ++i) controllers.push_back(i);
      dmpc::Vector<double> x = initial_state(model), u = dmpc::Vector<double>::Zero(N);
      for (int k = 0; k < samples; ++k) {
        pnode.send(Kind::Measurement, k, x.data(), static_cast<size_t>(x.size()));
        const int got = pnode.gather(Kind::Move, k, controllers, Clock::now() + ms(3000));
        if (got != N) {
          run.plant_error = std::to_string(got) + " moves of " + std::to_string(N) + " at sample " +
                            std::to_string(k);
          break;
        }
        for (int i = 0; i < N; ++i) u(i) = pnode.latest(Kind::Move, i).payload[0];
        run.plant_u.push_back(u);
        x = plant_step(model, x, u);
      }
      run.loop_s = std::chrono::duration<double>(Clock::now() - t1).count();
      pnode.meter();
      run.plant_at_end = pnode.stats().tcp;
    } else {
      run.plant_error = "plant handshake failed";
    }
  } catch (const std::exception& e) {
    run.plant_error = e.what();
  }
  pnode.send_bye();  // releases every controller still waiting for a measurement
  for (auto& t : threads) t.join();
  for (int i = 0; i <= N; ++i) {
    const auto& st = nodes[static_cast<size_t>(i)]->stats();
    run.rejected += st.rejected_total();
    for (int j : run.links[static_cast<size_t>(i)])
      (i == plant ? run.move_misses
                  : run.plan_misses) += j == plant ? 0 : st.peers[static_cast<size_t>(j)].misses;
  }
  return run;
}

void check_chain(dmpc::Scheme scheme) {
  const auto model = chain_model(kChain);
  const auto tuning = dmpc::Tuning<double>::uniform(
      model, {.horizon = dmpc::Horizon::make(30, 4), .move_weight = 0.1, .beta = 0.9});
  const int samples = 40;
  const auto expected = in_process_moves(model, tuning, scheme, samples,
                                         [](Index i) { return reference_of(static_cast<int>(i)); });
  const ChainRun run = run_chain(model, tuning, scheme, samples);

  ASSERT_EQ(run.plant_error, "");
  for (int i = 0; i < kChain; ++i) {
    const auto& c = run.controllers[static_cast<size_t>(i)];
    EXPECT_TRUE(c.through) << "controller " << i;
    EXPECT_EQ(c.error, "") << "controller " << i;
    EXPECT_EQ(c.samples_done, samples) << "controller " << i;
  }
  ASSERT_EQ(static_cast<int>(run.plant_u.size()), samples);
  // The moves, sample by sample, as the plant applied them and as each controller computed them.
  double worst = 0;
  for (int k = 0; k < samples; ++k) {
    const double d = (run.plant_u[static_cast<size_t>(k)] - expected[static_cast<size_t>(k)])
                         .cwiseAbs()
                         .maxCoeff();
    EXPECT_LE(d, 1e-12) << "sample " << k;
    worst = std::max(worst, d);
    for (int i = 0; i < kChain; ++i) {
      const auto& u = run.controllers[static_cast<size_t>(i)].u;
      if (static_cast<int>(u.size()) > k) {
        EXPECT_LE(std::abs(u[static_cast<size_t>(k)] - expected[static_cast<size_t>(k)](i)), 1e-12)
            << "controller " << i << " sample " << k;
      }
    }
  }
  EXPECT_GT(expected.back().cwiseAbs().maxCoeff(), 1e-3);  // the loop does move
  EXPECT_EQ(run.plan_misses, 0);
  EXPECT_EQ(run.move_misses, 0);
  EXPECT_EQ(run.rejected, 0);

  // Connections: exactly the neighbourhood, both directions (this node's SUB to each linked
  // PUB, each linked SUB to this node's PUB).
  for (int i = 0; i <= kChain; ++i) {
    const auto& links = run.links[static_cast<size_t>(i)];
    const int expected_links = i == kChain ? kChain : (i == 0 || i == kChain - 1 ? 2 : 3);
    EXPECT_EQ(static_cast<int>(links.size()), expected_links) << "node " << i;
    const auto& a = i == kChain ? run.plant_after_handshake
                                : run.controllers[static_cast<size_t>(i)].after_handshake;
    const auto& b = i == kChain ? run.plant_at_end : run.controllers[static_cast<size_t>(i)].at_end;
    for (const auto* t : {&a, &b}) {
      EXPECT_EQ(t->connected, expected_links) << "node " << i;
      EXPECT_EQ(t->accepted, expected_links) << "node " << i;
      EXPECT_EQ(t->connections, 2 * expected_links) << "node " << i;
    }
  }
  std::printf(
      "[chain %s] N = %d, %d samples: handshake %.3f s, %.3f ms per sample (loop %.3f s), "
      "max |u - in-process| = %.3g; connections: controller 0 %d, controller 5 %d, plant %d\n",
      dmpc::to_string(scheme), kChain, samples, run.handshake_s, 1e3 * run.loop_s / samples,
      run.loop_s, worst, run.controllers[0].at_end.connections,
      run.controllers[5].at_end.connections, run.plant_at_end.connections);
  ::testing::Test::RecordProperty("ms_per_sample", std::to_string(1e3 * run.loop_s / samples));
}

// -------------------------------------------------------------------------------------------

TEST(Chain, NeighbourhoodLinksFollowTheCouplingGraph) {
  const auto model = chain_model(kChain);
  EXPECT_EQ(dmpc::neighbourhood_links(model, 0, kChain), (std::vector<int>{1, kChain}));
  EXPECT_EQ(dmpc::neighbourhood_links(model, 5, kChain), (std::vector<int>{4, 6, kChain}));
  EXPECT_EQ(dmpc::neighbourhood_links(model, kChain - 1, kChain),
            (std::vector<int>{kChain - 2, kChain}));
  EXPECT_EQ(dmpc::neighbourhood_links(model, 5), (std::vector<int>{4, 6}));  // no plant node
  const auto plant = dmpc::neighbourhood_links(model, kChain, kChain);
  ASSERT_EQ(static_cast<int>(plant.size()), kChain);
  for (int i = 0; i < kChain; ++i) EXPECT_EQ(plant[static_cast<size_t>(i)], i);

  // One-way coupling (u_0 acts on subsystem 1, nothing acts on 0): linked both ways all the
  // same (subsystem 1's controller needs 0's plans; 0 needs 1's acknowledgement).
  std::vector<dmpc::Subsystem<double>> subs(3);
  for (int i = 0; i < 3; ++i) {
    subs[static_cast<size_t>(i)].A = dmpc::Matrix<double>::Identity(1, 1) * 0.5;
    subs[static_cast<size_t>(i)].C = dmpc::Matrix<double>::Identity(1, 1);
    subs[static_cast<size_t>(i)].couplings.push_back({i, dmpc::Matrix<double>::Ones(1, 1)});
  }
  subs[1].couplings.insert(subs[1].couplings.begin(), {0, dmpc::Matrix<double>::Ones(1, 1) * 0.1});
  const auto oneway = dmpc::make_model(std::move(subs), 1.0);
  ASSERT_TRUE(oneway.coupled(1, 0));
  ASSERT_FALSE(oneway.coupled(0, 1));
  EXPECT_EQ(dmpc::neighbourhood_links(oneway, 0), (std::vector<int>{1}));
  EXPECT_EQ(dmpc::neighbourhood_links(oneway, 1), (std::vector<int>{0}));
  EXPECT_EQ(dmpc::neighbourhood_links(oneway, 2, 3), (std::vector<int>{3}));
  // Symmetric everywhere.
  for (int i = 0; i <= kChain; ++i)
    for (int j : dmpc::neighbourhood_links(model, i, kChain)) {
      const auto back = dmpc::neighbourhood_links(model, j, kChain);
      EXPECT_TRUE(std::binary_search(back.begin(), back.end(), i)) << i << " " << j;
    }
  EXPECT_THROW(dmpc::neighbourhood_links(model, 3, 4),
               dmpc::InvalidArgument);  // plant = controller
  EXPECT_THROW(dmpc::neighbourhood_links(model, kChain + 1, kChain), dmpc::InvalidArgument);
  EXPECT_THROW(dmpc::neighbourhood_links(model, -1), dmpc::InvalidArgument);
}

TEST(Chain, UnlinkedPeersAreRefused) {
  const auto ports = dmpc::free_loopback_ports(3);
  ASSERT_EQ(ports.size(), 3u);
  dmpc::NodeSettings s;
  for (int p : ports) s.endpoints.push_back("tcp://127.0.0.1:" + std::to_string(p));
  s.id = 0;
  s.links = {1};
  s.log = false;
  s.linger_ms = 0;
  auto node = std::make_shared<dmpc::ZmqNode>(s);
  EXPECT_EQ(node->links(), (std::vector<int>{1}));
  EXPECT_TRUE(node->linked(1));
  EXPECT_FALSE(node->linked(2));
  EXPECT_FALSE(node->linked(0));
  EXPECT_NO_THROW(node->expect(Kind::Plan, 1, 2));
  EXPECT_THROW(node->expect(Kind::Plan, 2, 2), dmpc::InvalidArgument);
  EXPECT_THROW(node->handshake({2}, ms(1)), dmpc::InvalidArgument);
  EXPECT_THROW(node->gather(Kind::Plan, 0, {2}, Clock::now()), dmpc::InvalidArgument);
  EXPECT_THROW(node->gather_newest(Kind::Plan, 2, Clock::now()), dmpc::InvalidArgument);
  EXPECT_THROW(node->latest(Kind::Plan, 2), dmpc::InvalidArgument);
  EXPECT_THROW(dmpc::ZmqExchange<double>(node, {1, 1, 1}, ms(1), {2}), dmpc::InvalidArgument);
  EXPECT_NO_THROW(dmpc::ZmqExchange<double>(node, {1, 1, 1}, ms(1), {1}));
  // The default is every other node.
  s.links.clear();
  s.bind = "tcp://127.0.0.1:*";
  dmpc::ZmqNode all(s);
  EXPECT_EQ(all.links(), (std::vector<int>{1, 2}));
}

TEST(Chain, ThirtyTwoControllersDmpcEqualInProcessRun) { check_chain(dmpc::Scheme::Distributed); }

TEST(Chain, ThirtyTwoControllersCpDmpcEqualInProcessRun) { check_chain(dmpc::Scheme::PlanningSet); }

}  // namespace
