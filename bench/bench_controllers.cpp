// One online step of each controller on a four-tank-sized model (two subsystems, four states,
// two inputs, Np = 15, Nu = 4), next to a bare Eigen matrix-vector product of the same total
// gain size: the floor any implementation of the same law must pay.
#include <dmpc/dmpc.hpp>

#include <benchmark/benchmark.h>
#ifdef DMPC_BENCH_BUILDING
#include <dmpc/plants/building.hpp>
#endif

#include <algorithm>
#include <chrono>
#include <cmath>
#include <memory>
#include <vector>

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

// A building of six zones on a line (issue 11 part 4): per zone the zone temperature T_z
// (air and furniture, C_z = 3 MJ/K) and the temperature T_w of its walls (C_w = 30 MJ/K);
// zone-wall conductance K_zw = 500 W/K, wall-outdoor K_wo = 100 W/K, and the shared walls of
// neighbouring zones exchange K_ww = 80 W/K. Heating power u_i in kW into zone i. Continuous:
//   C_z dT_z,i/dt = K_zw (T_w,i - T_z,i) + 1000 u_i
//   C_w dT_w,i/dt = K_zw (T_z,i - T_w,i) + K_wo (T_o - T_w,i) + K_ww sum_nbr (T_w,j - T_w,i)
// (time constants: zone 1.7 h, walls about 14 h), ZOH at 600 s. Deviation variables around
// 22 C in every zone at T_o = 5 C, which takes P0 = K_wo (22 - 5) / (1 + K_wo / K_zw) = 1.417 kW
// per zone, so the 0-5 kW heaters are -1.417..3.583 kW and the comfort band 20-24 C is -2..+2.
// The whole building is one subsystem (12 states, 6 inputs, 6 outputs: the zone temperatures)
// for CMPC. `outdoor` returns the ZOH input matrix of T_o (12 x 1), the plant's disturbance.
constexpr double kBuildingP0 = 100.0 * 17.0 / 1.2 / 1000.0;  // kW per zone at the operating point
dmpc::CoupledModel<double> building(Mat* outdoor = nullptr) {
  const int zones = 6, nx = 2 * zones;
  const double Cz = 3e6, Cw = 3e7, Kzw = 500, Kwo = 100, Kww = 80;
  Mat Ac = Mat::Zero(nx, nx), Bc = Mat::Zero(nx, zones + 1);  // last column: T_o
  for (int i = 0; i < zones; ++i) {
    const int z = 2 * i, w = 2 * i + 1;
    Ac(z, z) = -Kzw / Cz;
    Ac(z, w) = Kzw / Cz;
    Bc(z, i) = 1000.0 / Cz;
    Ac(w, z) = Kzw / Cw;
    Ac(w, w) = -(Kzw + Kwo) / Cw;
    Bc(w, zones) = Kwo / Cw;
    for (int j : {i - 1, i + 1}) {
      if (j < 0 || j >= zones) continue;
      Ac(w, w) -= Kww / Cw;
      Ac(w, 2 * j + 1) = Kww / Cw;
    }
  }
  const auto d = dmpc::discretize_zoh<double>(Ac, Bc, 600.0);
  if (outdoor) *outdoor = d.B.rightCols(1);
  dmpc::Subsystem<double> s;
  s.A = d.A;
  s.B = {d.B.leftCols(zones)};
  s.C = Mat::Zero(zones, nx);
  for (int i = 0; i < zones; ++i) s.C(i, 2 * i) = 1;
  return dmpc::make_model(std::vector<dmpc::Subsystem<double>>{s}, 600.0);
}

// The building's reference for zone i at sample k (deviation from 22 C), one day = 144
// samples: a night set-back to 18 C (hours 0-6, below the band: its lower bound holds the
// zones at 20 C), 22 C, then 25 C in zones 0-2 (hours 12-18, above the band: its upper bound
// holds them at 24 C), 22 C again.
double building_reference(int i, long k) {
  const long h = (k % 144) / 6;
  if (h < 6) return -4.0;
  if (h >= 12 && h < 18 && i < 3) return 3.0;
  return 0.0;
}

// Sorts the per-step times (us) and sets the counters median_us, p90_us, max_us and
// over_100us (the steps slower than 100 us).
void step_time_counters(benchmark::State& state, std::vector<double>& times) {
  std::sort(times.begin(), times.end());
  const auto pct = [&](double q) {
    return times.empty() ? 0.0
                         : times[static_cast<size_t>(q * static_cast<double>(times.size() - 1))];
  };
  state.counters["median_us"] = pct(0.5);
  state.counters["p90_us"] = pct(0.9);
  state.counters["max_us"] = times.empty() ? 0.0 : times.back();
  state.counters["over_100us"] =
      static_cast<double>(times.end() - std::upper_bound(times.begin(), times.end(), 100.0));
}

// CMPC of the building with the heater range (hard) and the comfort band 20-24 C (soft, the
// default penalties) over Np = 36 (6 h), Nu = 4, Q = I, R = 0.1 I, the reference schedule
// previewed over the horizon. The linear plant sees an outdoor temperature 5 C +- 5 C (a
// daily sine) that the controller does not know. Each iteration is one closed-loop step
// (controller and plant) continuing the loop, so the solver's warm starts carry over as in a
// real run; the counters give the median and the 90th percentile of the step time (us), the
// solver iterations per step, and the share of steps whose plan presses against the band
// (status SoftViolated, or a predicted output at a bound: max_output_violation or a zone
// within 0.01 K of the band).
void run_building(benchmark::State& state, bool soft) {
  Mat Bo;
  const auto model = building(&Bo);
  dmpc::UniformTuning<double> spec;
  spec.horizon = dmpc::Horizon::make(36, 4);
  spec.output_weight = 1;
  spec.move_weight = 0.1;
  auto tuning = dmpc::Tuning<double>::uniform(model, spec);
  dmpc::Bounds<double> b;
  b.u_min = Vec::Constant(6, -kBuildingP0);
  b.u_max = Vec::Constant(6, 5.0 - kBuildingP0);
  if (soft) {
    b.y_min = Vec::Constant(6, -2.0);
    b.y_max = Vec::Constant(6, 2.0);
  }
  tuning.bounds = {b};
  auto ctl = dmpc::make_controller(model, tuning, dmpc::Scheme::Centralized);
  const Mat A = model.stacked_A(), B = model.stacked_B(), C = model.stacked_C();
  Vec x = Vec::Zero(12), next(12), u = Vec::Zero(6);
  Mat ref(6, 36);
  ctl->reset(x, u);
  std::vector<double> times;
  times.reserve(static_cast<size_t>(state.max_iterations));
  long k = 0;
  double iterations = 0, at_band = 0;
  for (auto _ : state) {
    for (int l = 0; l < 36; ++l)
      for (int i = 0; i < 6; ++i) ref(i, l) = building_reference(i, k + 1 + l);
    const auto t0 = std::chrono::steady_clock::now();
    ctl->step(x, ref, u);
    const auto t1 = std::chrono::steady_clock::now();
    benchmark::DoNotOptimize(u.data());
    times.push_back(std::chrono::duration<double, std::micro>(t1 - t0).count());
    const auto& r = ctl->last_reports()[0];
    iterations += static_cast<double>(r.iterations);
    const Vec y = C * x;
    at_band += (y.cwiseAbs().array() >= 2.0 - 0.01).any() ? 1 : 0;
    next.noalias() = A * x;
    next.noalias() += B * u;
    next += Bo * (5.0 * std::sin(2 * 3.14159265358979 * static_cast<double>(k) / 144.0));
    x.swap(next);
    ++k;
  }
  step_time_counters(state, times);
  state.counters["iterations"] = benchmark::Counter(iterations, benchmark::Counter::kAvgIterations);
  state.counters["at_band"] = benchmark::Counter(at_band, benchmark::Counter::kAvgIterations);
}

#ifdef DMPC_BENCH_BUILDING
// The same on the plant module (plants/building): the six zones of examples/building.cpp, one
// subsystem per zone coupled through the states, the outdoor temperature a measured disturbance
// forecast over the horizon, heaters 0-5 kW (hard), the comfort band of the hour (soft, changed
// by set_bounds when it changes), the reference 0.5 K above its lower edge, Np = 36, Nu = 4,
// move weight 0.05, beta 0.7: the example's run, with the exact ZOH of the building as the
// plant. Counters as run_building's; `at_band`: the share of steps whose solver reports the
// soft band active (status SoftViolated) or a predicted violation.
// The controller of examples/building.cpp for the six zones (the neighbour-pattern model, the
// band of midnight).
std::unique_ptr<dmpc::Controller<double>> building_plant_controller(dmpc::Scheme scheme) {
  namespace bp = dmpc::plants::building;
  const bp::Parameters p;
  const auto layout = bp::Layout::line(6);
  const auto model = bp::model(layout, p);
  dmpc::UniformTuning<double> spec;
  spec.horizon = dmpc::Horizon::make(36, 4);
  spec.move_weight = 0.05;
  spec.beta = 0.7;
  auto tuning = dmpc::Tuning<double>::uniform(model, spec);
  tuning.bounds = bp::bounds(layout, p, 0.0);
  return dmpc::make_controller(model, tuning, scheme);
}

void run_building_plant(benchmark::State& state, dmpc::Scheme scheme) {
  namespace bp = dmpc::plants::building;
  using dmpc::Index;
  const bp::Parameters p;
  const auto layout = bp::Layout::line(6);
  dmpc::ZohOptions exact;
  exact.pattern = dmpc::ZohPattern::Exact;
  const auto plant = bp::model(layout, p, 600, exact);
  auto ctl = building_plant_controller(scheme);
  const double Ts_h = 1.0 / 6;
  const Mat A = plant.stacked_A(), B = plant.stacked_B(), F = Mat(plant.sparse_F());
  const double T_out0 = bp::outdoor_temperature(0, p);
  Vec u(6);
  for (Index i = 0; i < 6; ++i)
    u(i) = (p.ventilation_conductance + p.roof_floor_conductance +
            static_cast<double>(bp::exterior_sides(layout, i)) *
                (p.window_conductance + p.facade_conductance)) *
           (19.0 - T_out0);
  Vec x = bp::steady_state(layout, p, T_out0, u), next(12);
  Mat ref(6, 36), w(6, 36);
  ctl->reset(x, u);
  std::vector<double> times;
  times.reserve(static_cast<size_t>(state.max_iterations));
  Index k = 0;
  double at_band = 0;
  for (auto _ : state) {
    const double t = static_cast<double>(k) * Ts_h;
    if (k > 0 && bp::comfort_band(t, p).lower != bp::comfort_band(t - Ts_h, p).lower)
      ctl->set_bounds(bp::bounds(layout, p, t));
    for (Index l = 0; l < 36; ++l) {
      ref.col(l).setConstant(bp::comfort_band(t + static_cast<double>(l + 1) * Ts_h, p).lower +
                             0.5);
      w.col(l).setConstant(bp::outdoor_temperature(t + static_cast<double>(l) * Ts_h, p));
    }
    const auto t0 = std::chrono::steady_clock::now();
    ctl->step(x, ref, w, u);
    const auto t1 = std::chrono::steady_clock::now();
    benchmark::DoNotOptimize(u.data());
    times.push_back(std::chrono::duration<double, std::micro>(t1 - t0).count());
    for (const auto& r : ctl->last_reports())
      if (r.status == dmpc::StepStatus::SoftViolated || r.max_output_violation > 0) {
        at_band += 1;
        break;
      }
    next.noalias() = A * x;
    next.noalias() += B * u;
    next.noalias() += F * w.col(0);
    x.swap(next);
    ++k;
  }
  step_time_counters(state, times);
  state.counters["at_band"] = benchmark::Counter(at_band, benchmark::Counter::kAvgIterations);
}

// A change of the comfort band (set_bounds) on the same controllers, alternating the day and
// the night band: the cost run_building_plant pays four times in two days.
void run_building_set_bounds(benchmark::State& state, dmpc::Scheme scheme) {
  namespace bp = dmpc::plants::building;
  const bp::Parameters p;
  const auto layout = bp::Layout::line(6);
  auto ctl = building_plant_controller(scheme);
  const auto night = bp::bounds(layout, p, 0.0), day = bp::bounds(layout, p, 12.0);
  bool is_day = false;
  for (auto _ : state) {
    is_day = !is_day;
    ctl->set_bounds(is_day ? day : night);
    benchmark::ClobberMemory();
  }
}
#endif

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

// Two days of the building (288 samples of 10 min) per run.
BENCHMARK_CAPTURE(run_building, cmpc_heaters, false)->Iterations(288);
BENCHMARK_CAPTURE(run_building, cmpc_heaters_comfort_band, true)->Iterations(288);

#ifdef DMPC_BENCH_BUILDING
// The six zones of examples/building.cpp on the plant module, two days per run.
BENCHMARK_CAPTURE(run_building_plant, cmpc, dmpc::Scheme::Centralized)->Iterations(288);
BENCHMARK_CAPTURE(run_building_plant, dmpc, dmpc::Scheme::Distributed)->Iterations(288);
BENCHMARK_CAPTURE(run_building_plant, cpdmpc, dmpc::Scheme::PlanningSet)->Iterations(288);
BENCHMARK_CAPTURE(run_building_set_bounds, cmpc, dmpc::Scheme::Centralized);
BENCHMARK_CAPTURE(run_building_set_bounds, dmpc, dmpc::Scheme::Distributed);
BENCHMARK_CAPTURE(run_building_set_bounds, cpdmpc, dmpc::Scheme::PlanningSet);
#endif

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
