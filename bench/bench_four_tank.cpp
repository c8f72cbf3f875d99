// The full 6000 s closed loop of the paper's section 5.1 (1200 samples of Ts = 5 s) for each
// controller, plant integration (CVODE, eq. 29) included: what one run of `four_tank` costs per
// controller. Two tunings: the paper's as printed (pairing qa-to-1) and the one docs/four_tank.md
// certifies (qb-to-1, Np = 120, R = 1, Riccati terminal cost). Counters: IAE [m s] of the run
// and the CVODE steps it took. The loop is the plant module's driver (run_closed_loop), the one
// `four_tank` runs; it also times every step and records every sample, which is small next to
// the integration.
#include <dmpc/dmpc.hpp>
#include <dmpc/plants/four_tank.hpp>

#include <benchmark/benchmark.h>

namespace {

namespace pl = dmpc::plants::four_tank;

constexpr double kTs = 5.0;      // [s]
constexpr long kSamples = 1200;  // 6000 s

struct Spec {
  pl::Pairing pairing;
  int np;
  double r;
  dmpc::TerminalCost terminal;
};
const Spec kPaper{pl::Pairing::QaToSubsystem1, 15, 0.01, dmpc::TerminalCost::None};
const Spec kCertified{pl::Pairing::QbToSubsystem1, 120, 1.0, dmpc::TerminalCost::Riccati};

void closed_loop(benchmark::State& state, dmpc::Scheme scheme, const Spec& spec) {
  const pl::FourTankParameters p;
  const auto model = pl::subsystem_model_zoh(p, spec.pairing, kTs);
  pl::TuningOptions t;  // the paper's weights, pump limits exact (conventions sections 5, 6)
  t.pairing = spec.pairing;
  t.np = spec.np;
  t.r = spec.r;
  t.terminal_cost = spec.terminal;
  auto c = dmpc::make_controller(model, pl::make_tuning(model, t, p),
                                 scheme);  // offline: not timed
  pl::ClosedLoopOptions o;                 // Table 2, Ts = 5 s, 1200 samples, no preview
  o.pairing = spec.pairing;
  o.Ts_seconds = kTs;
  o.samples = kSamples;
  double iae = 0, cvode_steps = 0;
  for (auto _ : state) {
    const pl::ClosedLoopResult r = pl::run_closed_loop(*c, o);  // a fresh plant, c reset
    benchmark::DoNotOptimize(r.samples.data());
    if (!r.completed) state.SkipWithError(r.error.c_str());
    // Not DoNotOptimize(iae): with it, GCC 12 reported a garbage IAE counter (about 1e-310).
    iae = r.iae;
    cvode_steps = static_cast<double>(r.cvode_steps);
  }
  state.counters["iae_m_s"] = iae;
  state.counters["cvode_steps"] = cvode_steps;
}

}  // namespace

BENCHMARK_CAPTURE(closed_loop, paper_cmpc, dmpc::Scheme::Centralized, kPaper)
    ->Unit(benchmark::kMillisecond)
    ->Iterations(3);
BENCHMARK_CAPTURE(closed_loop, paper_dmpc, dmpc::Scheme::Distributed, kPaper)
    ->Unit(benchmark::kMillisecond)
    ->Iterations(3);
BENCHMARK_CAPTURE(closed_loop, paper_cpdmpc, dmpc::Scheme::PlanningSet, kPaper)
    ->Unit(benchmark::kMillisecond)
    ->Iterations(3);
BENCHMARK_CAPTURE(closed_loop, certified_cmpc, dmpc::Scheme::Centralized, kCertified)
    ->Unit(benchmark::kMillisecond)
    ->Iterations(3);
BENCHMARK_CAPTURE(closed_loop, certified_dmpc, dmpc::Scheme::Distributed, kCertified)
    ->Unit(benchmark::kMillisecond)
    ->Iterations(3);
BENCHMARK_CAPTURE(closed_loop, certified_cpdmpc, dmpc::Scheme::PlanningSet, kCertified)
    ->Unit(benchmark::kMillisecond)
    ->Iterations(3);
