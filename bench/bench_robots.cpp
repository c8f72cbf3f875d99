// One local solve of the multirobot problem (paper section 5.2) for each variant: robot 2's
// problem at sample 5 of the default scenario, solved from the same warm start every time
// (the previous solution shifted, as the controller does), for Np = Nu = 4 (the paper's), 12, 20.
#include <dmpc/plants/robots.hpp>

#include <benchmark/benchmark.h>

namespace {

using namespace dmpc::plants::robots;
using dmpc::Scheme;

struct Problem {
  TrackingCost cost;
  Eigen::VectorXd z0, lower, upper;
  double lipschitz;
};

// Runs the closed loop to sample k, then captures robot `id`'s problem of sample k.
Problem capture(Scheme v, dmpc::Index horizon, std::int64_t k, dmpc::Index id) {
  const Scenario sc;
  ControllerSettings s;
  s.Np = s.Nu = horizon;
  std::vector<LocalController> ctl;
  for (dmpc::Index i = 0; i < sc.robots(); ++i) ctl.emplace_back(i, sc, s, v);
  std::vector<Vec2> P(sc.robot_start);
  Vec4 xt;
  xt << sc.target_start, sc.target_velocity;
  dmpc::Inbox<double> inbox(sc.robot_start.size());
  Eigen::VectorXd before;
  double lipschitz = 0;
  for (std::int64_t j = 0; j <= k; ++j) {
    before = ctl[static_cast<size_t>(id)].decision();  // the previous solution
    for (dmpc::Index i = 0; i < sc.robots(); ++i) {
      const SolveInfo& info = ctl[static_cast<size_t>(i)].step(j, P[static_cast<size_t>(i)], xt,
                                                               inbox);
      if (i == id && j + 1 == k) lipschitz = info.fgm.lipschitz;
    }
    if (j == k) break;
    for (dmpc::Index i = 0; i < sc.robots(); ++i)
      inbox[static_cast<size_t>(i)] = ctl[static_cast<size_t>(i)].message();
    for (dmpc::Index i = 0; i < sc.robots(); ++i)
      P[static_cast<size_t>(i)] = robot_step(P[static_cast<size_t>(i)],
                                             ctl[static_cast<size_t>(i)].velocity(), sc.Ts);
    xt = target_step(xt, sc.Ts);
  }
  Problem p{ctl[static_cast<size_t>(id)].cost(), before, {}, {}, lipschitz};
  // The controller's warm start: shift (DMPC) or scale by beta (CP-DMPC) the previous solution.
  if (v == Scheme::Distributed)
    for (dmpc::Index l = 0; l + 1 < s.Nu; ++l) p.z0.segment<2>(2 * l) = p.z0.segment<2>(2 * l + 2);
  else
    p.z0 *= s.beta;
  p.lower.resize(p.cost.size());
  p.upper.resize(p.cost.size());
  p.cost.bounds(sc.v_max, p.lower, p.upper);
  return p;
}

void local_solve(benchmark::State& state, Scheme v) {
  const dmpc::Index horizon = state.range(0);
  Problem p = capture(v, horizon, 5, 1);
  ControllerSettings s;
  ProjectedFgm fgm(p.cost.size(), s.fgm);
  Eigen::VectorXd z = p.z0;
  FgmResult r;
  for (auto _ : state) {
    z = p.z0;
    r = fgm.solve(p.cost, p.lower, p.upper, z, p.lipschitz);
    benchmark::DoNotOptimize(z.data());
    benchmark::ClobberMemory();
  }
  state.counters["variables"] = static_cast<double>(p.cost.size());
  state.counters["iterations"] = static_cast<double>(r.iterations);
  state.counters["evaluations"] = static_cast<double>(r.evaluations);
  state.counters["converged"] = r.status == FgmStatus::Converged ? 1 : 0;
}

void BM_LocalSolveDmpc(benchmark::State& state) { local_solve(state, Scheme::Distributed); }
void BM_LocalSolveCpDmpc(benchmark::State& state) { local_solve(state, Scheme::PlanningSet); }

BENCHMARK(BM_LocalSolveDmpc)->Arg(4)->Arg(12)->Arg(20)->Unit(benchmark::kMicrosecond);
BENCHMARK(BM_LocalSolveCpDmpc)->Arg(4)->Arg(12)->Arg(20)->Unit(benchmark::kMicrosecond);

}  // namespace
