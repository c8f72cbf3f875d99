// The online step allocates no memory: every heap allocation of the process is counted by
// wrapping malloc and friends (glibc's __libc_* entry points), and none may happen in a step.
#include <dmpc/control/controller.hpp>

#include <gtest/gtest.h>

#include <cstdlib>
#include <vector>

#include "support/alloc_counter.hpp"
#include "test_systems.hpp"

namespace {

using namespace dmpc_test;
using dmpc::Scheme;

using Window = dmpc_test::AllocationWindow;

TEST(Allocation, TheCounterSeesAllocations) {
  if (!DMPC_COUNT_ALLOCATIONS) GTEST_SKIP() << "allocations are not counted under AddressSanitizer";
  Window w;
  std::vector<double>* v = new std::vector<double>(100);
  dmpc::Vector<double> e(50);
  const long n = w.stop();
  delete v;
  EXPECT_GE(n, 3);
}

TEST(Allocation, OnlineStepsAllocateNothing) {
  if (!DMPC_COUNT_ALLOCATIONS) GTEST_SKIP() << "allocations are not counted under AddressSanitizer";
  const auto m = three_subsystems();
  const auto t = dmpc::Tuning<double>::uniform(
      m, {.horizon = dmpc::Horizon::make(15, 4), .move_weight = 0.1, .beta = 0.7});
  for (Scheme s : {Scheme::Centralized, Scheme::Distributed, Scheme::PlanningSet}) {
    auto ctl = dmpc::make_controller(m, t, s);
    Vec x = Vec::Ones(m.total_states()), u(m.total_inputs());
    const Mat ref = Mat::Constant(m.total_outputs(), 15, 0.5);
    const Mat A = m.stacked_A(), B = m.stacked_B();
    Vec next(x.size());
    ctl->step(x, ref, u);  // the first step may size nothing either, but is not counted
    Window w;
    for (int k = 0; k < 200; ++k) {
      ctl->step(x, ref, u);
      next.noalias() = A * x;
      next.noalias() += B * u;
      x.swap(next);
    }
    EXPECT_EQ(w.stop(), 0) << dmpc::to_string(s);
    EXPECT_TRUE(x.allFinite());
  }
}

TEST(Allocation, ConstrainedStepsAllocateNothing) {
  if (!DMPC_COUNT_ALLOCATIONS) GTEST_SKIP() << "allocations are not counted under AddressSanitizer";
  const auto m = two_tanks(0.4);
  auto b = [](bool u, bool du, bool y) {
    dmpc::Bounds<double> out;
    if (u) {
      out.u_min = Vec::Constant(1, -0.3);
      out.u_max = Vec::Constant(1, 0.35);
    }
    if (du) {
      out.du_min = Vec::Constant(1, -0.02);
      out.du_max = Vec::Constant(1, 0.03);
    }
    if (y) {
      out.y_min = Vec::Constant(1, -0.6);
      out.y_max = Vec::Constant(1, 0.7);
    }
    return out;
  };
  // every path: clamp, scalar soft, box FGM / active set (moves, levels), dense QP, saturate
  for (auto bounds :
       {b(true, true, false), b(true, true, true), b(false, true, false), b(true, false, false)})
    for (Scheme s : {Scheme::Centralized, Scheme::Distributed, Scheme::PlanningSet})
      for (auto h : {dmpc::ConstraintHandling::Exact, dmpc::ConstraintHandling::Saturate})
        for (auto solver : {dmpc::BoxSolver::FastGradient, dmpc::BoxSolver::ActiveSet}) {
          auto t = dmpc::Tuning<double>::uniform(
              m, {.horizon = dmpc::Horizon::make(15, 4), .move_weight = 0.05, .beta = 0.7});
          t.bounds = {bounds, bounds};
          t.constraint_handling = h;
          dmpc::ControllerOptions<double> options;
          options.solver.box_solver = solver;
          auto ctl = dmpc::make_controller(m, t, s, options);
          Vec x = Vec::Zero(4), u(2), next(4);
          const Mat ref =
              (Mat(2, 15) << Mat::Constant(1, 15, 1.0), Mat::Constant(1, 15, -0.8)).finished();
          const Mat A = m.stacked_A(), B = m.stacked_B();
          ctl->step(x, ref, u);
          Window w;
          for (int k = 0; k < 100; ++k) {
            ctl->step(x, ref, u);
            next.noalias() = A * x;
            next.noalias() += B * u;
            x.swap(next);
          }
          EXPECT_EQ(w.stop(), 0) << dmpc::to_string(s) << " " << dmpc::to_string(h) << " "
                                 << dmpc::to_string(solver);
        }
}

// Soft outputs with box-shaped hard bounds (ConstraintPath::SoftBox): none, moves, input
// levels; the reference drives the outputs into the band so that the working set changes.
TEST(Allocation, SoftOutputBoxStepsAllocateNothing) {
  if (!DMPC_COUNT_ALLOCATIONS) GTEST_SKIP() << "allocations are not counted under AddressSanitizer";
  const auto m = two_tanks(0.4);
  for (int hard = 0; hard < 3; ++hard)
    for (Scheme s : {Scheme::Centralized, Scheme::Distributed}) {
      dmpc::Bounds<double> b;
      if (hard == 1) {
        b.du_min = Vec::Constant(1, -0.02);
        b.du_max = Vec::Constant(1, 0.03);
      }
      if (hard == 2) {
        b.u_min = Vec::Constant(1, -0.3);
        b.u_max = Vec::Constant(1, 0.35);
      }
      b.y_min = Vec::Constant(1, -0.6);
      b.y_max = Vec::Constant(1, 0.7);
      auto t = dmpc::Tuning<double>::uniform(
          m, {.horizon = dmpc::Horizon::make(15, 4), .move_weight = 0.05, .beta = 0.7});
      t.bounds = {b, b};
      auto ctl = dmpc::make_controller(m, t, s);
      Vec x = Vec::Zero(4), u(2), next(4);
      Mat ref(2, 15);
      const Mat A = m.stacked_A(), B = m.stacked_B();
      ref.setConstant(1.0);
      ctl->step(x, ref, u);
      Window w;
      for (int k = 0; k < 100; ++k) {
        ref.row(0).setConstant((k / 20) % 2 ? 1.0 : -1.0);
        ref.row(1).setConstant((k / 30) % 2 ? -0.8 : 0.9);
        ctl->step(x, ref, u);
        next.noalias() = A * x;
        next.noalias() += B * u;
        x.swap(next);
      }
      EXPECT_EQ(w.stop(), 0) << dmpc::to_string(s) << " hard " << hard;
    }
}

TEST(Allocation, LocalStepWithMessagesAllocatesNothing) {
  if (!DMPC_COUNT_ALLOCATIONS) GTEST_SKIP() << "allocations are not counted under AddressSanitizer";
  const auto m = three_subsystems();
  const auto t = dmpc::Tuning<double>::uniform(
      m, {.horizon = dmpc::Horizon::make(15, 4), .move_weight = 0.1, .beta = 0.7});
  auto local = dmpc::LocalController<double>::make(m, 1, t, Scheme::Distributed);
  auto inbox = local.make_inbox();
  const Vec x = Vec::Ones(2);
  const Mat ref = Mat::Zero(2, 15);
  local.step(x, ref, inbox);
  Window w;
  for (int k = 1; k < 100; ++k) {
    for (Index j : {0, 2}) {
      auto& slot = inbox[static_cast<size_t>(local.slot_of(j))];
      slot.sample = k - 1;
      slot.payload.setConstant(0.01 * k);
    }
    local.step(x, ref, inbox);
  }
  EXPECT_EQ(w.stop(), 0);
}

// A survivor with a dead peer (issue 13, part 4): declaring it dead at every step, with its
// applied input for a moving fallback, allocates only on the first declaration.
TEST(Allocation, StepsWithDeadPeersAllocateNothing) {
  if (!DMPC_COUNT_ALLOCATIONS) GTEST_SKIP() << "allocations are not counted under AddressSanitizer";
  const auto m = three_subsystems();
  auto t = dmpc::Tuning<double>::uniform(
      m, {.horizon = dmpc::Horizon::make(15, 4), .move_weight = 0.1, .beta = 0.7});
  t.fallbacks = {dmpc::InputFallback<double>::ramp(Vec::Ones(m.inputs(0)),
                                                   Vec::Constant(m.inputs(0), 0.1)),
                 dmpc::InputFallback<double>::hold(), dmpc::InputFallback<double>::hold()};
  for (const Scheme scheme : {Scheme::Distributed, Scheme::PlanningSet}) {
    auto local = dmpc::LocalController<double>::make(m, 1, t, scheme);
    auto inbox = local.make_inbox();
    const Vec x = Vec::Ones(2), applied = Vec::Zero(m.inputs(0));
    const Mat ref = Mat::Zero(2, 15);
    local.declare_dead(0, applied);
    local.declare_dead(2);
    local.step(x, ref, inbox);
    Window w;
    for (int k = 1; k < 100; ++k) {
      local.declare_dead(0, applied);  // a ramp: its applied input changes in a real run
      local.declare_dead(2);           // hold
      local.step(x, ref, inbox);
    }
    EXPECT_EQ(w.stop(), 0) << dmpc::to_string(scheme);
  }
}

}  // namespace
