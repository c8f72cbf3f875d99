// One online step of each controller on a four-tank-sized model (two subsystems, four states,
// two inputs, Np = 15, Nu = 4), next to a bare Eigen matrix-vector product of the same total
// gain size: the floor any implementation of the same law must pay.
#include <dmpc/dmpc.hpp>

#include <benchmark/benchmark.h>

namespace {

using Mat = dmpc::Matrix<double>;
using Vec = dmpc::Vector<double>;

// A four-tank-like plant split as in the paper's eqs. (33)-(34) (minimum phase, weak coupling,
// so that every controller is stable on it; spectral radii about 0.966): subsystem i has a
// lower and an upper tank (2 states), owns one pump, and the other pump feeds its upper tank.
dmpc::CoupledModel<double> four_tank_sized() {
  std::vector<dmpc::Subsystem<double>> subs(2);
  for (int i = 0; i < 2; ++i) {
    Mat Ac(2, 2);
    Ac << -1.0 / (60 + 10 * i), 1.0 / (90 + 5 * i), 0.0, -1.0 / (90 + 5 * i);
    Mat Bc(2, 2);
    Bc << 0.3 + 0.1 * i, 0.0, 0.0, 0.15 - 0.05 * i;  // own pump on tank 1, other pump on tank 3
    const auto d = dmpc::discretize_zoh<double>(Ac, Bc, 5.0);
    subs[i].A = d.A;
    subs[i].B = i == 0 ? std::vector<Mat>{d.B.col(0), d.B.col(1)}
                       : std::vector<Mat>{d.B.col(1), d.B.col(0)};
    subs[i].C = (Mat(1, 2) << 1.0, 0.0).finished();
  }
  return dmpc::make_model(std::move(subs), 5.0);
}

// The tuning of the benchmarks: Np 15, Nu 4, Q = I, R = 0.01 I, beta 0.1.
dmpc::UniformTuning<double> four_tank_spec() {
  dmpc::UniformTuning<double> spec;
  spec.horizon = dmpc::Horizon::make(15, 4);
  spec.move_weight = 0.01;
  spec.beta = 0.1;
  return spec;
}

void run_step(benchmark::State& state, dmpc::Scheme scheme) {
  const auto model = four_tank_sized();
  const auto tuning = dmpc::Tuning<double>::uniform(model, four_tank_spec());
  auto ctl = dmpc::make_controller(model, tuning, scheme);
  Vec x = Vec::Constant(4, 0.01), u(2);
  const Mat ref = Mat::Constant(2, 15, 0.02);
  ctl->reset(Vec::Zero(4), Vec::Zero(2));
  for (auto _ : state) {
    ctl->step(x, ref, u);
    benchmark::DoNotOptimize(u.data());
    benchmark::ClobberMemory();
  }
  state.counters["numbers_sent"] = static_cast<double>(ctl->numbers_sent_per_sample());
}

// The floor: y = K v with K of (decision rows) x (reference + augmented state + messages), the
// shape of each scheme's fused law.
void run_floor(benchmark::State& state) {
  const Mat K = Mat::Random(state.range(0), state.range(1));
  const Vec v = Vec::Random(state.range(1));
  Vec y(state.range(0));
  for (auto _ : state) {
    y.noalias() = K * v;
    benchmark::DoNotOptimize(y.data());
    benchmark::ClobberMemory();
  }
}

// The same step with the pump limits active: a closed loop on the linear model whose set-point
// jumps between +-40 every 60 samples, so that the unconstrained law would exceed the pump range
// 0 <= q <= 3.26 (u = q - 1.63) after every jump. Each iteration is one controller step plus the
// plant update (two 4x4/4x2 products, ~20 ns). Reports the solver iterations per step and the
// share of steps with an input at a bound.
void run_constrained(benchmark::State& state, dmpc::Scheme scheme, bool bounded,
                     dmpc::BoxSolver box_solver = dmpc::SolverOptions<double>().box_solver) {
  const auto model = four_tank_sized();
  auto tuning = dmpc::Tuning<double>::uniform(model, four_tank_spec());
  if (bounded) {
    dmpc::Bounds<double> b;
    b.u_min = Vec::Constant(1, -1.63);
    b.u_max = Vec::Constant(1, 1.63);
    tuning.bounds = {b, b};
  }
  dmpc::ControllerOptions<double> options;
  options.solver.box_solver = box_solver;
  auto ctl = dmpc::make_controller(model, tuning, scheme, options);
  const Mat A = model.stacked_A(), B = model.stacked_B();
  Vec x = Vec::Zero(4), next(4), u = Vec::Zero(2);
  Mat ref(2, 15);
  ctl->reset(x, u);
  long k = 0;
  double iterations = 0, at_bound = 0;
  for (auto _ : state) {
    ref.setConstant((k / 60) % 2 ? -40.0 : 40.0);
    ctl->step(x, ref, u);
    benchmark::DoNotOptimize(u.data());
    for (const auto& r : ctl->last_reports()) iterations += static_cast<double>(r.iterations);
    at_bound += (u.cwiseAbs().array() >= 1.63 - 1e-9).any() ? 1 : 0;
    next.noalias() = A * x;
    next.noalias() += B * u;
    x.swap(next);
    ++k;
  }
  state.counters["iterations"] = benchmark::Counter(iterations, benchmark::Counter::kAvgIterations);
  state.counters["at_bound"] = benchmark::Counter(at_bound, benchmark::Counter::kAvgIterations);
}

// The estimators of four_tank_sized(): one per subsystem (local) or one of the stacked plant
// (centralized), every output measured, with an output disturbance state per output.
dmpc::LocalEstimator<double> four_tank_estimator(bool centralized) {
  const auto model = four_tank_sized();
  dmpc::EstimatorSettings<double> s;
  s.disturbance.kind = dmpc::DisturbanceKind::Output;
  const Eigen::Index nx = centralized ? 4 : 2, ny = centralized ? 2 : 1;
  s.W = 1e-8 * Mat::Identity(nx + ny, nx + ny);
  s.V = 1e-6 * Mat::Identity(ny, ny);
  return centralized ? dmpc::LocalEstimator<double>::centralized(model, s)
                     : dmpc::LocalEstimator<double>::make(model, 0, s);
}

// One online update of an estimator (predict with the inputs of k-1, correct with y(k)),
// issue 14 part 5: it must cost at most twice the bare products of its matrices below.
void run_estimator(benchmark::State& state, bool centralized) {
  auto est = four_tank_estimator(centralized);
  const Vec y = Vec::Constant(est.measurements(), 0.01), u = Vec::Constant(est.inputs(), 0.1);
  const Vec nbr = Vec::Constant(est.neighbour_inputs(), -0.1);
  est.update(y, u, nbr);
  for (auto _ : state) {
    if (centralized)
      est.update(y, u);
    else
      est.update(y, u, nbr);
    benchmark::DoNotOptimize(est.estimate().data());
    benchmark::ClobberMemory();
  }
  state.counters["states"] = static_cast<double>(est.A().rows());
}

// The floor of the same update: the same matrices (copies, plain Eigen), the same products,
// without the estimator's argument checks: prior = A z + B u (+ B_n u_n), innovation =
// y - C prior, z = prior + L innovation.
void run_estimator_floor(benchmark::State& state, bool centralized) {
  const auto est = four_tank_estimator(centralized);
  const Mat A = est.A(), B = est.B(), Bn = est.neighbour_B(), C = est.C(), L = est.gain().L;
  const Eigen::Index nx = est.states();
  const Vec y = Vec::Constant(est.measurements(), 0.01), u = Vec::Constant(est.inputs(), 0.1);
  const Vec nbr = Vec::Constant(est.neighbour_inputs(), -0.1);
  Vec z = Vec::Zero(A.rows()), prior(A.rows()), innovation(C.rows());
  for (auto _ : state) {
    prior.noalias() = A * z;
    prior.head(nx).noalias() += B * u;
    if (nbr.size() > 0) prior.head(nx).noalias() += Bn * nbr;
    innovation = y;
    innovation.noalias() -= C * prior;
    z = prior;
    z.noalias() += L * innovation;
    benchmark::DoNotOptimize(z.data());
    benchmark::ClobberMemory();
  }
}

}  // namespace

BENCHMARK_CAPTURE(run_estimator, local, false);
BENCHMARK_CAPTURE(run_estimator_floor, local, false);
BENCHMARK_CAPTURE(run_estimator, centralized, true);
BENCHMARK_CAPTURE(run_estimator_floor, centralized, true);

BENCHMARK_CAPTURE(run_constrained, cmpc_unconstrained, dmpc::Scheme::Centralized, false);
BENCHMARK_CAPTURE(run_constrained, cmpc_pump_limits, dmpc::Scheme::Centralized, true);
BENCHMARK_CAPTURE(run_constrained, dmpc_unconstrained, dmpc::Scheme::Distributed, false);
BENCHMARK_CAPTURE(run_constrained, dmpc_pump_limits, dmpc::Scheme::Distributed, true);
// The same box steps with BoxSolver::FastGradient (the default before the warm-started primal
// active set, which the ones above use, issue 12).
BENCHMARK_CAPTURE(run_constrained, cmpc_pump_limits_fgm, dmpc::Scheme::Centralized, true,
                  dmpc::BoxSolver::FastGradient);
BENCHMARK_CAPTURE(run_constrained, dmpc_pump_limits_fgm, dmpc::Scheme::Distributed, true,
                  dmpc::BoxSolver::FastGradient);
BENCHMARK_CAPTURE(run_constrained, cpdmpc_unconstrained, dmpc::Scheme::PlanningSet, false);
BENCHMARK_CAPTURE(run_constrained, cpdmpc_pump_limits, dmpc::Scheme::PlanningSet, true);

BENCHMARK_CAPTURE(run_step, cmpc, dmpc::Scheme::Centralized);
BENCHMARK_CAPTURE(run_step, dmpc, dmpc::Scheme::Distributed);
BENCHMARK_CAPTURE(run_step, cpdmpc, dmpc::Scheme::PlanningSet);
// CMPC online: 2 applied moves from 2*15 references + 6 augmented states.
BENCHMARK(run_floor)->Args({2, 36})->Name("floor_matvec/cmpc_2x36");
// DMPC, per subsystem: a plan of 4 from 15 references + 3 augmented states + a 4-move message;
// both subsystems together are one 8 x 22 product's worth of work.
BENCHMARK(run_floor)->Args({8, 22})->Name("floor_matvec/dmpc_2x(4x22)");
// CP-DMPC, per subsystem: d (1) from 15 + 3 + 1; both together.
BENCHMARK(run_floor)->Args({2, 19})->Name("floor_matvec/cpdmpc_2x(1x19)");
