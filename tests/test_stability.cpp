// Stability check (Theorem 6, conventions section 4) confirmed by simulation, and the paper's
// own form (25) shown to have the same nonzero spectrum.
#include <dmpc/analysis/simulation.hpp>
#include <dmpc/analysis/stability.hpp>

#include <gtest/gtest.h>

#include <cstdio>
#include <cstdlib>
#include <fstream>
#include <sstream>
#include <string>
#include <vector>

#include "test_systems.hpp"

namespace {

using namespace dmpc_test;
using dmpc::Scheme;
using Tuning = dmpc::Tuning<double>;

// The extended state z(k) of conventions section 4, rebuilt from a simulation log alone:
// the augmented state [x_m(k) - x_m(k-1) ; y(k)] of every subsystem, then the messages of k-1.
Vec extended_state(const dmpc::CoupledModel<double>& m, const dmpc::SimulationLog<double>& log,
                   Index k, Scheme s) {
  std::vector<double> z;
  auto push = [&](const Vec& v) { z.insert(z.end(), v.data(), v.data() + v.size()); };
  if (s == Scheme::Centralized) {  // merged model: [dx_m ; y] of the whole plant
    push(log.x.col(k) - log.x.col(k - 1));
    push(log.y.col(k));
  } else {
    for (Index i = 0; i < m.subsystems(); ++i) {
      const Index o = m.state_offset(i), n = m.states(i);
      push(log.x.col(k).segment(o, n) - log.x.col(k - 1).segment(o, n));
      push(log.y.col(k).segment(m.output_offset(i), m.outputs(i)));
    }
    for (const auto& msg : log.messages[static_cast<size_t>(k - 1)]) push(msg.payload);
  }
  return Eigen::Map<Vec>(z.data(), static_cast<Index>(z.size()));
}

void confirm_by_simulation(const dmpc::CoupledModel<double>& m, const Tuning& t, Scheme s,
                           bool expect_stable) {
  auto ctl = dmpc::make_controller(m, t, s);
  const auto report = dmpc::check_stability(*ctl);
  EXPECT_EQ(report.stable, expect_stable)
      << dmpc::to_string(s) << " rho=" << report.spectral_radius;
  std::mt19937 gen(23);
  const Index K = 160;
  const auto log =
      dmpc::simulate<double>(m, *ctl, random_vector(gen, m.total_states()),
                             Vec::Zero(m.total_inputs()), K,
                             dmpc::constant_reference<double>(Vec::Zero(m.total_outputs())));
  // The simulated loop is exactly z(k+1) = M z(k) ...
  for (Index k = 2; k < 30; ++k) {
    const Vec z = extended_state(m, log, k, s), z1 = extended_state(m, log, k + 1, s);
    ASSERT_EQ(z.size(), report.closed_loop.rows());
    EXPECT_LT((report.closed_loop * z - z1).norm(), 1e-9 * (1 + z1.norm())) << "k=" << k;
  }
  // ... and it decays or grows at the rate of the spectral radius.
  const Index k1 = 60, k2 = K - 1;
  const double rate =
      std::pow(extended_state(m, log, k2, s).norm() / extended_state(m, log, k1, s).norm(),
               1.0 / double(k2 - k1));
  EXPECT_NEAR(rate, report.spectral_radius, 0.02 * report.spectral_radius) << dmpc::to_string(s);
}

TEST(Stability, StableCaseDecaysAtTheSpectralRadius) {
  const auto m = three_subsystems();
  const Tuning t =
      Tuning::uniform(m, {.horizon = dmpc::Horizon::make(12, 3), .move_weight = 0.1, .beta = 0.7});
  for (Scheme s : {Scheme::Centralized, Scheme::Distributed, Scheme::PlanningSet})
    confirm_by_simulation(m, t, s, true);
}

TEST(Stability, UnstableCaseGrowsAtTheSpectralRadius) {
  // Strong input coupling: CMPC stabilises it, the noniterative distributed laws do not.
  const auto m = two_tanks(2.0);
  const Tuning t =
      Tuning::uniform(m, {.horizon = dmpc::Horizon::make(10, 2), .move_weight = 0.1, .beta = 0.5});
  confirm_by_simulation(m, t, Scheme::Centralized, true);
  confirm_by_simulation(m, t, Scheme::Distributed, false);
  confirm_by_simulation(m, t, Scheme::PlanningSet, false);
}

// One subsystem (issue 13's fuzzing: the distributed certificates segfaulted on it, writing a
// message block nobody sends). DMPC then solves CMPC's problem: the same spectral radius.
TEST(Stability, OneSubsystemIsCertifiedAndMatchesTheSimulation) {
  const auto m = dmpc::merge_subsystems(three_subsystems());
  ASSERT_EQ(m.subsystems(), 1);
  const Tuning t =
      Tuning::uniform(m, {.horizon = dmpc::Horizon::make(12, 3), .move_weight = 0.1, .beta = 0.7});
  for (Scheme s : {Scheme::Centralized, Scheme::Distributed, Scheme::PlanningSet})
    confirm_by_simulation(m, t, s, true);
  const double cmpc =
      dmpc::check_stability(*dmpc::make_controller(m, t, Scheme::Centralized)).spectral_radius;
  const double dmpc =
      dmpc::check_stability(*dmpc::make_controller(m, t, Scheme::Distributed)).spectral_radius;
  EXPECT_NEAR(dmpc, cmpc, 1e-12);
}

// Nonzero eigenvalues of two matrices agree as multisets (greedy nearest matching).
void expect_same_nonzero_spectrum(const Mat& a, const Mat& b, double tol) {
  auto nonzero = [](const Mat& M) {
    const auto ev = dmpc::sorted_eigenvalues<double>(M);
    std::vector<std::complex<double>> out;
    for (Index k = 0; k < ev.size(); ++k)
      if (std::abs(ev(k)) > 1e-7) out.push_back(ev(k));
    return out;
  };
  auto ea = nonzero(a), eb = nonzero(b);
  ASSERT_EQ(ea.size(), eb.size());
  for (const auto& x : ea) {
    auto best = eb.begin();
    for (auto it = eb.begin(); it != eb.end(); ++it)
      if (std::abs(*it - x) < std::abs(*best - x)) best = it;
    EXPECT_LT(std::abs(*best - x), tol) << "eigenvalue " << x;
    eb.erase(best);
  }
}

TEST(Stability, PaperFormHasTheSameNonzeroSpectrum) {
  const auto m = three_subsystems();
  for (auto ip : {dmpc::InteractionPrediction::Shifted, dmpc::InteractionPrediction::PaperLiteral})
    for (auto mp : {dmpc::MovePenalty::PlanningSet, dmpc::MovePenalty::PaperPrinted}) {
      Tuning t = Tuning::uniform(m, {.horizon = dmpc::Horizon::make(10, 3), .move_weight = 0.1});
      t.beta = {0.5, 0.9, 1.1};
      t.interaction = ip;
      t.move_penalty = mp;
      dmpc::DistributedMpc<double> ctl(m, t, Scheme::PlanningSet);
      const Mat ours = ctl.closed_loop_matrix();
      const Mat paper = dmpc::paper_form_closed_loop(m, t);
      // + X(k,Np|k-1) (Np x 13 augmented states) + dU(k-1|k-1) (4 inputs)
      EXPECT_EQ(paper.rows(), ours.rows() + 10 * 13 + 4);
      expect_same_nonzero_spectrum(ours, paper, 1e-8);
    }
}

TEST(Stability, VariantsChangeTheVerdictInput) {
  // The paper-literal interaction prediction is a different closed loop (different spectrum).
  const auto m = three_subsystems();
  Tuning t =
      Tuning::uniform(m, {.horizon = dmpc::Horizon::make(10, 3), .move_weight = 0.1, .beta = 0.9});
  dmpc::DistributedMpc<double> a(m, t, Scheme::PlanningSet);
  t.interaction = dmpc::InteractionPrediction::PaperLiteral;
  dmpc::DistributedMpc<double> b(m, t, Scheme::PlanningSet);
  EXPECT_GT(std::abs(dmpc::check_stability<double>(a).spectral_radius -
                     dmpc::check_stability<double>(b).spectral_radius),
            1e-6);
}

TEST(Stability, FloatAgreesWithDouble) {
  const auto m = two_tanks(2.0);
  std::vector<dmpc::Subsystem<float>> subs;
  for (Index i = 0; i < 2; ++i) {
    const auto& s = m.subsystem(i);
    subs.push_back({s.A.cast<float>(),
                    {m.input_matrix(i, 0).cast<float>(), m.input_matrix(i, 1).cast<float>()},
                    s.C.cast<float>()});
  }
  const auto mf = dmpc::make_model(subs, 1.0f);
  const auto tf = dmpc::Tuning<float>::uniform(
      mf, {.horizon = dmpc::Horizon::make(10, 2), .move_weight = 0.1f, .beta = 0.5f});
  const auto td =
      Tuning::uniform(m, {.horizon = dmpc::Horizon::make(10, 2), .move_weight = 0.1, .beta = 0.5});
  for (Scheme s : {Scheme::Centralized, Scheme::Distributed, Scheme::PlanningSet}) {
    const float rf = dmpc::check_stability(*dmpc::make_controller(mf, tf, s)).spectral_radius;
    const double rd = dmpc::check_stability(*dmpc::make_controller(m, td, s)).spectral_radius;
    EXPECT_NEAR(rf, rd, 1e-3);
  }
}

}  // namespace

// ---------------------------------------------------------------------------------------------
// Simulation helpers (issue 11, part 4): a plant callback, schedules, the steady state of a
// set-point, metrics, CSV and gnuplot files. Each is checked against a hand-written version.
namespace sim {

Tuning tuning_of(const dmpc::CoupledModel<double>& m) {
  return Tuning::uniform(m,
                         {.horizon = dmpc::Horizon::make(12, 3), .move_weight = 0.1, .beta = 0.7});
}

TEST(Simulation, PlantCallbackEqualsAHandRolledLoop) {
  const auto m = three_subsystems();
  const Mat A = m.stacked_A(), B = m.stacked_B();
  // A plant the model does not describe: saturating actuators.
  auto plant = [&](Index, const Vec& x, const Vec& u, Vec& x_next) {
    x_next = A * x + B * u.array().tanh().matrix();
  };
  std::mt19937 gen(5);
  const Vec x0 = random_vector(gen, m.total_states()), r = random_vector(gen, m.total_outputs());
  const Index K = 40;
  for (Scheme s : {Scheme::Centralized, Scheme::PlanningSet}) {
    auto ctl = dmpc::make_controller(m, tuning_of(m), s);
    const auto log = dmpc::simulate<double>(plant, *ctl, x0, Vec::Zero(m.total_inputs()), K,
                                            dmpc::constant_reference<double>(r));
    // The loop by hand, with a second controller object.
    auto hand = dmpc::make_controller(m, tuning_of(m), s);
    hand->reset(x0, Vec::Zero(m.total_inputs()));
    Mat preview(m.total_outputs(), tuning_of(m).horizon.prediction);
    preview.colwise() = r;
    Vec x = x0, u(m.total_inputs());
    for (Index k = 0; k < K; ++k) {
      hand->step(x, preview, u);
      EXPECT_LT((log.u.col(k) - u).norm(), 1e-12 * (1 + u.norm())) << "k=" << k;
      x = A * x + B * u.array().tanh().matrix();
      EXPECT_LT((log.x.col(k + 1) - x).norm(), 1e-12 * (1 + x.norm())) << "k=" << k;
    }
    EXPECT_LT((log.y.col(K) - m.stacked_C() * x).norm(), 1e-12 * (1 + x.norm()));
  }
  // The linear plant as a callback is the model overload.
  auto ctl = dmpc::make_controller(m, tuning_of(m), Scheme::Distributed);
  auto linear = [&](Index, const Vec& x, const Vec& u, Vec& x_next) { x_next = A * x + B * u; };
  const auto a = dmpc::simulate<double>(linear, *ctl, x0, Vec::Zero(m.total_inputs()), K,
                                        dmpc::constant_reference<double>(r));
  const auto b = dmpc::simulate<double>(m, *ctl, x0, Vec::Zero(m.total_inputs()), K,
                                        dmpc::constant_reference<double>(r));
  EXPECT_LT((a.x - b.x).norm(), 1e-12 * (1 + b.x.norm()));
  EXPECT_EQ(a.numbers_sent, b.numbers_sent);
  // A plant model with other output matrices: its outputs are recorded, not the controller's.
  std::vector<dmpc::Subsystem<double>> other;
  for (Index i = 0; i < m.subsystems(); ++i) {
    auto sub = m.subsystem(i);
    sub.C *= 2.0;
    other.push_back(sub);
  }
  const auto doubled = dmpc::make_model(std::move(other), 1.0);
  const auto c = dmpc::simulate<double>(doubled, *ctl, x0, Vec::Zero(m.total_inputs()), K,
                                        dmpc::constant_reference<double>(r));
  for (Index k = 0; k <= K; ++k)
    EXPECT_LT((c.y.col(k) - doubled.stacked_C() * c.x.col(k)).norm(), 1e-12 * (1 + c.x.norm()));
  // A plant that writes the wrong size or a NaN is named, with the sample.
  auto short_state = [](Index, const Vec&, const Vec&, Vec& x_next) { x_next = Vec::Zero(1); };
  auto nan_at_3 = [&](Index k, const Vec& x, const Vec& u, Vec& x_next) {
    x_next = A * x + B * u;
    if (k == 3) x_next(0) = std::nan("");
  };
  for (const dmpc::PlantFunction<double>& bad :
       {dmpc::PlantFunction<double>(short_state), dmpc::PlantFunction<double>(nan_at_3)}) {
    try {
      (void)dmpc::simulate<double>(bad, *ctl, x0, Vec::Zero(m.total_inputs()), K,
                                   dmpc::constant_reference<double>(r));
      ADD_FAILURE() << "no exception";
    } catch (const dmpc::InvalidArgument& e) {
      EXPECT_EQ(e.field(), "plant");
    }
  }
  EXPECT_THROW((void)dmpc::simulate<double>(dmpc::PlantFunction<double>(), *ctl, x0,
                                            Vec::Zero(m.total_inputs()), K,
                                            dmpc::constant_reference<double>(r)),
               dmpc::InvalidArgument);
}

TEST(Simulation, ScheduleReferencePreviewsTheComingSteps) {
  using Step = dmpc::ReferenceStep<double>;
  const std::vector<Step> schedule = {{0, Vec::Constant(1, 1.0)},
                                      {3, Vec::Constant(1, 2.0)},
                                      {5, Vec::Constant(1, -1.0)}};
  auto r_of = [](Index sample) { return sample < 3 ? 1.0 : sample < 5 ? 2.0 : -1.0; };
  const auto with_preview = dmpc::schedule_reference(schedule, true);
  const auto held = dmpc::schedule_reference(schedule, false);
  Mat preview(1, 6);
  for (Index k = 0; k < 8; ++k) {
    with_preview(k, preview);
    for (Index l = 0; l < 6; ++l) EXPECT_EQ(preview(0, l), r_of(k + l + 1)) << k << "," << l;
    held(k, preview);
    for (Index l = 0; l < 6; ++l) EXPECT_EQ(preview(0, l), r_of(k + 1)) << k << "," << l;
  }
  auto field_of = [](const std::vector<Step>& s) {
    try {
      (void)dmpc::schedule_reference(s);
    } catch (const dmpc::InvalidArgument& e) {
      return e.field();
    }
    return std::string("no exception");
  };
  EXPECT_EQ(field_of({}), "schedule");
  EXPECT_EQ(field_of({{1, Vec::Ones(1)}}), "schedule[0].from");
  EXPECT_EQ(field_of({{0, Vec::Ones(1)}, {0, Vec::Ones(1)}}), "schedule[1].from");
  EXPECT_EQ(field_of({{0, Vec::Ones(1)}, {2, Vec::Ones(2)}}), "schedule[1].r");
  EXPECT_EQ(field_of({{0, Vec::Constant(1, std::nan(""))}}), "schedule[0].r");
}

TEST(Simulation, SteadyStateHoldsTheSetPointAndIsWhereTheLoopSettles) {
  const auto m = three_subsystems();
  std::mt19937 gen(9);
  const Vec r = random_vector(gen, m.total_outputs());
  const auto ss = dmpc::steady_state(m, r);
  ASSERT_TRUE(ss.exact);
  const Mat A = m.stacked_A(), B = m.stacked_B(), C = m.stacked_C();
  EXPECT_LT((A * ss.x + B * ss.u - ss.x).norm(), 1e-10 * (1 + ss.x.norm()));
  EXPECT_LT((C * ss.x - r).norm(), 1e-10 * (1 + r.norm()));
  // The controllers' integrators find the same steady input by themselves.
  auto ctl = dmpc::make_controller(m, tuning_of(m), Scheme::Distributed);
  const auto log = dmpc::simulate<double>(m, *ctl, Vec::Zero(m.total_states()),
                                          Vec::Zero(m.total_inputs()), 400,
                                          dmpc::constant_reference<double>(r));
  EXPECT_LT((log.u.col(399) - ss.u).norm(), 1e-6 * (1 + ss.u.norm()));
  EXPECT_THROW((void)dmpc::steady_state(m, Vec(Vec::Zero(1))), dmpc::InvalidArgument);
}

TEST(Simulation, MetricsOfAHandBuiltLog) {
  dmpc::SimulationLog<double> log;
  log.y.resize(1, 4);
  log.y << 0.0, 0.5, 2.0, 1.0;  // y(0..3)
  log.r.resize(1, 3);
  log.r << 1.0, 1.0, 1.0;  // r(1..3)
  log.u.resize(2, 3);
  log.u << 1.0, -2.0, 0.5,  //
      0.0, 3.0, 3.0;
  log.x.resize(1, 4);
  const auto m = dmpc::run_metrics(log, 2.0, Vec(Vec::Constant(2, 1.0)));
  // e(1..3) = -0.5, 1, 0.
  EXPECT_DOUBLE_EQ(m.iae(0), 2.0 * (0.5 + 1.0 + 0.0));
  EXPECT_DOUBLE_EQ(m.ise(0), 2.0 * (0.25 + 1.0));
  EXPECT_DOUBLE_EQ(m.max_abs_error(0), 1.0);
  EXPECT_DOUBLE_EQ(m.input_integral(0), 2.0 * (2.0 - 1.0 + 1.5));
  EXPECT_DOUBLE_EQ(m.input_abs_integral(0), 2.0 * (2.0 + 1.0 + 1.5));
  EXPECT_DOUBLE_EQ(m.input_integral(1), 2.0 * (1.0 + 4.0 + 4.0));
  EXPECT_DOUBLE_EQ(m.total_variation(0), 3.0 + 2.5);
  EXPECT_DOUBLE_EQ(m.total_variation(1), 3.0);
  EXPECT_THROW((void)dmpc::run_metrics(log, 0.0), dmpc::InvalidArgument);
  EXPECT_THROW((void)dmpc::run_metrics(log, 1.0, Vec(Vec::Zero(3))), dmpc::InvalidArgument);
}

TEST(Simulation, CsvReadsBackExactlyAndTheGnuplotScriptPlotsIt) {
  const auto m = two_tanks();
  auto ctl = dmpc::make_controller(m, tuning_of(m), Scheme::PlanningSet);
  std::mt19937 gen(3);
  const auto log = dmpc::simulate<double>(m, *ctl, random_vector(gen, m.total_states()),
                                          Vec::Zero(m.total_inputs()), 30,
                                          dmpc::constant_reference<double>(Vec::Ones(2)));
  std::ostringstream csv;
  dmpc::write_csv(csv, log, 0.5);
  std::istringstream in(csv.str());
  std::string line;
  std::getline(in, line);
  EXPECT_EQ(line, "t,x0,x1,x2,x3,y0,y1,r0,r1,u0,u1");
  for (Index k = 0; k <= 30; ++k) {
    ASSERT_TRUE(std::getline(in, line)) << k;
    std::vector<std::string> fields;
    std::stringstream ss(line);
    for (std::string f; std::getline(ss, f, ',');) fields.push_back(f);
    if (k == 30) fields.resize(11);  // the trailing empty fields of the last row
    ASSERT_EQ(fields.size(), 11u) << line;
    EXPECT_EQ(std::stod(fields[0]), 0.5 * double(k));
    for (Index i = 0; i < 4; ++i) EXPECT_EQ(std::stod(fields[1 + i]), log.x(i, k));
    for (Index i = 0; i < 2; ++i) EXPECT_EQ(std::stod(fields[5 + i]), log.y(i, k));
    for (Index i = 0; i < 2; ++i) {
      if (k == 30) {
        EXPECT_TRUE(fields[7 + i].empty() && fields[9 + i].empty());
        continue;
      }
      EXPECT_EQ(std::stod(fields[7 + i]), log.r(i, k));
      EXPECT_EQ(std::stod(fields[9 + i]), log.u(i, k));
    }
  }
  std::ostringstream gp;
  dmpc::write_gnuplot_script(gp, log, "run.csv", "run.png");
  // The columns it plots are those the header names y0, r0, u1 (counted from 1).
  EXPECT_NE(gp.str().find("'run.csv' using 1:6 with lines title 'y0'"), std::string::npos);
  EXPECT_NE(gp.str().find("'' using 1:8 with lines dashtype 2 title 'r0'"), std::string::npos);
  EXPECT_NE(gp.str().find("using 1:11 with steps title 'u1'"), std::string::npos);
  if (std::system("gnuplot --version > /dev/null 2>&1") != 0)
    GTEST_SKIP() << "gnuplot is not installed (scripts/dev.sh deps installs gnuplot-nox)";
  const std::string dir = ::testing::TempDir();
  {
    std::ofstream(dir + "dmpc_sim.csv") << csv.str();
    std::ofstream script(dir + "dmpc_sim.gp");
    dmpc::write_gnuplot_script(script, log, dir + "dmpc_sim.csv", dir + "dmpc_sim.png");
  }
  std::remove((dir + "dmpc_sim.png").c_str());
  ASSERT_EQ(std::system(("gnuplot " + dir + "dmpc_sim.gp").c_str()), 0);
  std::ifstream png(dir + "dmpc_sim.png", std::ios::binary);
  char magic[4] = {};
  png.read(magic, 4);
  EXPECT_EQ(std::string(magic + 1, 3), "PNG");
}

}  // namespace sim
