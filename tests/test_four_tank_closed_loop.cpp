// The four-tank reproduction (paper section 5.1, docs/four_tank.md) end to end: the three
// controllers on the NONLINEAR plant (CVODE) under the pump limits, the stability verdicts the
// doc reports, and the `four_tank` program's summary.json.
//
// The closed loop is the plant module's driver (dmpc::plants::four_tank::run_closed_loop), the
// one the program uses too; the driver itself is checked against a replay in
// plants/four_tank/tests/test_driver.cpp. Here the program's IAE and final levels are checked
// against a driver run with the tuning the test states itself, and the IAE is summed by the
// test from the recorded levels.
#include <dmpc/dmpc.hpp>
#include <dmpc/plants/four_tank.hpp>

#include <gtest/gtest.h>
#include <nlohmann/json.hpp>

#include <algorithm>
#include <cmath>
#include <cstdlib>
#include <filesystem>
#include <fstream>
#include <ostream>
#include <sstream>
#include <string>
#include <vector>

#include <unistd.h>  // getpid: scratch directories per test process

#if defined(__SANITIZE_ADDRESS__)
#define DMPC_FT_SLOW 1
#elif defined(__has_feature)
#if __has_feature(address_sanitizer)
#define DMPC_FT_SLOW 1
#endif
#endif
#if !defined(DMPC_FT_SLOW) && !defined(NDEBUG)
#define DMPC_FT_SLOW 1
#endif

// Test names show the scheme ("cmpc"), not the enum's bytes.
namespace dmpc {
inline void PrintTo(Scheme s, std::ostream* os) { *os << to_string(s); }
}  // namespace dmpc

namespace {

namespace pl = dmpc::plants::four_tank;
using Vec = dmpc::Vector<double>;
using Mat = dmpc::Matrix<double>;
using json = nlohmann::json;

constexpr double kTs = 5.0;  // [s]

struct TuningSpec {
  pl::Pairing pairing;
  int np, nu;
  double q, r, beta;
  dmpc::TerminalCost terminal;
};

// The paper's section 5.1.2 tuning, as printed.
TuningSpec paper(pl::Pairing p) { return {p, 15, 4, 1.0, 0.01, 0.1, dmpc::TerminalCost::None}; }
// The tuning docs/four_tank.md selects from the grid: certified stable for all three
// controllers by check_stability, and within 1 mm at the end of every set-point phase.
TuningSpec certified() {
  return {pl::Pairing::QbToSubsystem1, 120, 4, 1.0, 1.0, 0.1, dmpc::TerminalCost::Riccati};
}

const dmpc::Scheme kSchemes[] = {dmpc::Scheme::Centralized, dmpc::Scheme::Distributed,
                                 dmpc::Scheme::PlanningSet};

// The spec, with the pump limits as exact hard bounds on u = q - q0 of the pump each subsystem
// owns.
dmpc::Tuning<double> make_tuning(const dmpc::CoupledModel<double>& model, const TuningSpec& s) {
  pl::TuningOptions t;
  t.pairing = s.pairing;
  t.np = s.np;
  t.nu = s.nu;
  t.q = s.q;
  t.r = s.r;
  t.beta = s.beta;
  t.terminal_cost = s.terminal;
  return pl::make_tuning(model, t);
}

struct LoopResult {
  std::vector<pl::Levels> h;      // levels at t = 0, Ts, ..., K Ts
  double max_pump_violation = 0;  // [m^3/h]
  double iae = 0;                 // sum_{k=1..K} (|e1| + |e2|) Ts [m s], summed here
};

LoopResult closed_loop(const TuningSpec& s, dmpc::Scheme scheme, long samples) {
  const pl::FourTankParameters p;
  const auto model = pl::subsystem_model_zoh(p, s.pairing, kTs);
  auto c = dmpc::make_controller(model, make_tuning(model, s), scheme);
  pl::ClosedLoopOptions o;
  o.pairing = s.pairing;
  o.Ts_seconds = kTs;
  o.samples = samples;
  const pl::ClosedLoopResult res = pl::run_closed_loop(*c, o);
  EXPECT_TRUE(res.completed) << res.error;
  LoopResult run;
  run.max_pump_violation = res.max_bound_violation;
  for (const auto& w : res.samples) run.h.push_back(w.h_m);
  for (long k = 1; k <= samples && k < static_cast<long>(res.samples.size()); ++k) {
    const Eigen::Vector2d r = pl::setpoint(kTs * static_cast<double>(k));
    const pl::Levels& h = run.h[static_cast<size_t>(k)];
    run.iae += (std::abs(h(0) - r(0)) + std::abs(h(1) - r(1))) * kTs;
  }
  return run;
}

double spectral_radius(const TuningSpec& s, dmpc::Scheme scheme) {
  const auto model = pl::subsystem_model_zoh(pl::FourTankParameters{}, s.pairing, kTs);
  auto c = dmpc::make_controller(model, make_tuning(model, s), scheme);
  return dmpc::check_stability(*c).spectral_radius;
}

// -------------------------------------------------------------------------------------------
// Stability verdicts that docs/four_tank.md reports.

TEST(FourTankStability, PaperTuningIsNotCertifiedUnderEitherPairing) {
  // Conventions section 4: the paper's tuning is not assumed stabilising; the check finds an
  // unstable unconstrained closed loop for every controller and both pairings.
  for (auto pairing : {pl::Pairing::QaToSubsystem1, pl::Pairing::QbToSubsystem1})
    for (auto scheme : kSchemes)
      EXPECT_GT(spectral_radius(paper(pairing), scheme), 1.0)
          << dmpc::to_string(scheme) << " " << pl::to_string(pairing);
}

TEST(FourTankStability, SelectedTuningIsCertifiedForAllThree) {
  for (auto scheme : kSchemes)
    EXPECT_LT(spectral_radius(certified(), scheme), 1.0) << dmpc::to_string(scheme);
}

TEST(FourTankStability, CentralizedVerdictDoesNotDependOnPairing) {
  // CMPC solves one problem over both pumps: the pairing only permutes its inputs.
  EXPECT_NEAR(spectral_radius(paper(pl::Pairing::QaToSubsystem1), dmpc::Scheme::Centralized),
              spectral_radius(paper(pl::Pairing::QbToSubsystem1), dmpc::Scheme::Centralized), 1e-9);
}

// -------------------------------------------------------------------------------------------
// Closed loop on the nonlinear plant under the certified tuning.

class FourTankClosedLoop : public ::testing::TestWithParam<dmpc::Scheme> {};

TEST_P(FourTankClosedLoop, CertifiedTuningSettlesWithinOneMillimetreAndRespectsPumps) {
  // Shortened under sanitizers/Debug: 0-3000 s still contains the 0.65 -> 0.30 m change.
#ifdef DMPC_FT_SLOW
  const double duration_s = 3000.0;
#else
  const double duration_s = 6000.0;
#endif
  const long samples = std::lround(duration_s / kTs);
  const LoopResult run = closed_loop(certified(), GetParam(), samples);
  const Eigen::Vector2d r = pl::setpoint(duration_s);
  const pl::Levels& h = run.h.back();
  EXPECT_NEAR(h(0), r(0), 1e-3) << "h1 at " << duration_s << " s";
  EXPECT_NEAR(h(1), r(1), 1e-3) << "h2 at " << duration_s << " s";
  // Exact constrained solves: the applied flows stay in the pump range (up to rounding of
  // q0 + u, far below the 1e-9 m^3/h allowed here).
  EXPECT_LE(run.max_pump_violation, 1e-9);
  // The set-point change was actually followed: at 1000 s both levels are near 0.65 m, and
  // 250 s after the change both are well below it.
  EXPECT_NEAR(run.h[200](0), 0.65, 1e-3);
  EXPECT_LT(run.h[250](0), 0.5);
  EXPECT_LT(run.h[250](1), 0.5);
}

INSTANTIATE_TEST_SUITE_P(AllControllers, FourTankClosedLoop, ::testing::ValuesIn(kSchemes),
                         [](const auto& case_info) {
                           return std::string(dmpc::to_string(case_info.param));
                         });

// -------------------------------------------------------------------------------------------
// The program: a shortened run writes the documented summary.json.

#ifdef DMPC_FOUR_TANK_EXE
std::filesystem::path scratch(const std::string& name) {
  // Per process, so that parallel ctest runs (and other build trees) do not collide.
  const auto dir = std::filesystem::temp_directory_path() /
                   ("dmpc_four_tank_" + name + "_" + std::to_string(::getpid()));
  std::filesystem::remove_all(dir);
  return dir;
}

int run_program(const std::string& args, const std::filesystem::path& log) {
  const std::string cmd = std::string("\"") + DMPC_FOUR_TANK_EXE + "\" " + args + " > \"" +
                          log.string() + "\" 2>&1";
  const int rc = std::system(cmd.c_str());
#ifdef WEXITSTATUS
  return rc == -1 ? -1 : WEXITSTATUS(rc);
#else
  return rc;
#endif
}

std::string slurp(const std::filesystem::path& p) {
  std::ifstream f(p);
  std::stringstream s;
  s << f.rdbuf();
  return s.str();
}

TEST(FourTankProgram, ShortRunWritesTheDocumentedSummary) {
  const auto dir = scratch("short");
  const auto log = std::filesystem::temp_directory_path() / (dir.filename().string() + ".log");
  ASSERT_EQ(run_program("--duration 1500 --out \"" + dir.string() + "\"", log), 0) << slurp(log);
  std::ifstream f(dir / "summary.json");
  ASSERT_TRUE(f) << "no summary.json; output:\n" << slurp(log);
  const json j = json::parse(f);

  const json& sc = j.at("scenario");
  EXPECT_EQ(sc.at("duration_s").get<double>(), 1500.0);
  EXPECT_EQ(sc.at("samples").get<long>(), 300);
  EXPECT_EQ(sc.at("ts_s").get<double>(), 5.0);
  EXPECT_EQ(sc.at("np").get<int>(), 15);
  EXPECT_EQ(sc.at("nu").get<int>(), 4);
  EXPECT_EQ(sc.at("q_weight").get<double>(), 1.0);
  EXPECT_EQ(sc.at("r_weight").get<double>(), 0.01);
  EXPECT_EQ(sc.at("beta").get<double>(), 0.1);
  EXPECT_EQ(sc.at("pairing").get<std::string>(), "qa-to-1");
  EXPECT_EQ(sc.at("constraints").get<std::string>(), "qp");
  EXPECT_FALSE(sc.at("preview").get<bool>());
  EXPECT_TRUE(sc.at("units").is_object());

  const std::pair<const char*, long> expected_sent[] = {{"cmpc", 0}, {"dmpc", 8}, {"cpdmpc", 2}};
  const char* statuses[] = {"unconstrained", "solved",          "soft_violated",
                            "saturated",     "iteration_limit", "infeasible"};
  for (const auto& [name, sent] : expected_sent) {
    SCOPED_TRACE(name);
    const json& c = j.at("controllers").at(name);
    EXPECT_TRUE(c.at("spectral_radius").is_number());
    EXPECT_TRUE(c.at("stable").is_boolean());
    EXPECT_EQ(c.at("stable").get<bool>(), c.at("spectral_radius").get<double>() < 1.0);
    EXPECT_GE(c.at("iae").get<double>(), 0.0);
    EXPECT_GE(c.at("ise").get<double>(), 0.0);
    EXPECT_LE(c.at("max_bound_violation").get<double>(), 1e-9);
    EXPECT_EQ(c.at("numbers_sent_per_sample").get<long>(), sent);
    EXPECT_GT(c.at("solve_time_us").at("median").get<double>(), 0.0);
    EXPECT_GE(c.at("solve_time_us").at("p99").get<double>(),
              c.at("solve_time_us").at("median").get<double>());
    ASSERT_EQ(c.at("final_levels").size(), 4u);
    for (const auto& h : c.at("final_levels")) EXPECT_GT(h.get<double>(), -1e-6);
    EXPECT_EQ(c.at("final_time_s").get<double>(), 1500.0);
    ASSERT_EQ(c.at("phase_end_errors").size(), 1u);  // only t = 1000 s lies in a 1500 s run
    EXPECT_EQ(c.at("phase_end_errors")[0].at("t_s").get<double>(), 1000.0);
    long total = 0;
    for (const char* st : statuses) total += c.at("status_counts").at(st).get<long>();
    EXPECT_EQ(total, 300L * (std::string(name) == "cmpc" ? 1 : 2));
    EXPECT_TRUE(c.at("completed").get<bool>());

    // The program's IAE and final levels equal those of the driver run with the paper's tuning
    // as this test states it (the IAE summed here from the recorded levels).
    const LoopResult run = closed_loop(paper(pl::Pairing::QaToSubsystem1), dmpc::parse_scheme(name),
                                       300);
    EXPECT_NEAR(c.at("iae").get<double>(), run.iae, 1e-9 * (1.0 + run.iae));
    for (int i = 0; i < 4; ++i)
      EXPECT_NEAR(c.at("final_levels")[static_cast<size_t>(i)].get<double>(), run.h.back()(i),
                  1e-12);

    // One CSV row per sampling instant 0..K, plus the header.
    const std::string csv = slurp(dir / (std::string(name) + ".csv"));
    EXPECT_EQ(std::count(csv.begin(), csv.end(), '\n'), 302);
    EXPECT_EQ(csv.rfind("t_s,h1_m,h2_m,h3_m,h4_m,qa_m3h,qb_m3h,r1_m,r2_m,", 0), 0u);
  }
  std::filesystem::remove_all(dir);
  std::filesystem::remove(log);
}

TEST(FourTankProgram, StabilityOnlyWritesOnlyTheVerdicts) {
  const auto dir = scratch("stab");
  const auto log = std::filesystem::temp_directory_path() / (dir.filename().string() + ".log");
  ASSERT_EQ(run_program("--stability-only --pairing qb-to-1 --np 120 --r 1 --terminal-cost riccati "
                        "--controllers dmpc,cpdmpc --out \"" +
                            dir.string() + "\"",
                        log),
            0)
      << slurp(log);
  std::ifstream f(dir / "summary.json");
  ASSERT_TRUE(f);
  const json j = json::parse(f);
  ASSERT_EQ(j.at("controllers").size(), 2u);
  for (const char* name : {"dmpc", "cpdmpc"}) {
    const json& c = j.at("controllers").at(name);
    EXPECT_TRUE(c.at("stable").get<bool>()) << name;
    EXPECT_NEAR(c.at("spectral_radius").get<double>(),
                spectral_radius(certified(), dmpc::parse_scheme(name)), 1e-12);
    EXPECT_FALSE(c.contains("iae"));
  }
  EXPECT_FALSE(std::filesystem::exists(dir / "dmpc.csv"));
  std::filesystem::remove_all(dir);
  std::filesystem::remove(log);
}

// Output feedback: a short run with h1, h2 measured, noise and a pump loss writes the extra
// columns and keys; the measured and delivered columns are what the options say.
TEST(FourTankProgram, OutputFeedbackRunWritesEstimatesAndCertificate) {
  const auto dir = scratch("feedback");
  const auto log = std::filesystem::temp_directory_path() / (dir.filename().string() + ".log");
  ASSERT_EQ(run_program("--pairing qb-to-1 --np 120 --r 1 --terminal-cost riccati --controllers "
                        "cpdmpc --duration 1100 --measure levels --noise-std 0.001 "
                        "--pump-loss qa:0.1@500 --out \"" +
                            dir.string() + "\"",
                        log),
            0)
      << slurp(log);
  std::ifstream f(dir / "summary.json");
  ASSERT_TRUE(f) << slurp(log);
  const json j = json::parse(f);
  const json& fb = j.at("scenario").at("output_feedback");
  EXPECT_EQ(fb.at("measure").get<std::string>(), "levels");
  EXPECT_EQ(fb.at("pump_loss").at("fraction").get<double>(), 0.1);
  const json& c = j.at("controllers").at("cpdmpc");
  const json& w = c.at("certificate_with_estimators");
  EXPECT_TRUE(w.at("stable").get<bool>());
  // The certificate with estimators is the larger of the nominal one and the filters' radius.
  EXPECT_NEAR(w.at("spectral_radius").get<double>(),
              std::max(c.at("spectral_radius").get<double>(),
                       w.at("estimation_error_radius").get<double>()),
              1e-9);
  ASSERT_EQ(c.at("phase_end_mean_errors").size(), 1u);  // t = 1000 s
  EXPECT_EQ(c.at("phase_end_mean_errors")[0].at("t_s").get<double>(), 1000.0);
  EXPECT_TRUE(c.at("phase_end_mean_errors")[0].at("mean_e2_m").is_number());
  EXPECT_EQ(c.at("final_disturbance_estimate").size(), 2u);  // one input disturbance per pump
  const std::string csv = slurp(dir / "cpdmpc.csv");
  const std::string header = csv.substr(0, csv.find('\n'));
  EXPECT_NE(header.find(",y1_m,y2_m,h1_hat_m,h2_hat_m,h3_hat_m,h4_hat_m,err1_m,"),
            std::string::npos)
      << header;
  EXPECT_NE(header.find(",d1,d2,qa_delivered_m3h,qb_delivered_m3h"), std::string::npos) << header;
  // Row of t = 600 s: q_a delivered is 0.9 of what was asked; y1 differs from h1 by the noise.
  std::stringstream rows(csv);
  std::string line;
  for (int i = 0; i <= 121; ++i) std::getline(rows, line);
  std::vector<double> v;
  std::stringstream cells(line);
  for (std::string cell; std::getline(cells, cell, ',');)
    v.push_back(cell.empty() ? 0 : std::stod(cell));
  ASSERT_EQ(v.size(), 27u) << line;
  EXPECT_EQ(v[0], 600.0);
  EXPECT_NEAR(v[25], 0.9 * v[5], 1e-8);  // qa_delivered, qa (10 significant digits)
  EXPECT_NEAR(v[26], v[6], 1e-8);
  EXPECT_GT(std::abs(v[13] - v[1]), 0.0);
  EXPECT_LT(std::abs(v[13] - v[1]), 6e-3);
  std::filesystem::remove_all(dir);
  std::filesystem::remove(log);
}

TEST(FourTankProgram, BadCommandLineExitsWithOne) {
  const auto log = std::filesystem::temp_directory_path() /
                   ("dmpc_four_tank_bad_" + std::to_string(::getpid()) + ".log");
  EXPECT_EQ(run_program("--pairing qc-to-1", log), 1) << slurp(log);
  EXPECT_EQ(run_program("--duration 7", log), 1) << slurp(log);
  EXPECT_EQ(run_program("--pump-loss qa:1.5@100", log), 1) << slurp(log);
  EXPECT_EQ(run_program("--pump-loss qc:0.1@100", log), 1) << slurp(log);
  EXPECT_EQ(run_program("--measure some", log), 1) << slurp(log);
  EXPECT_EQ(run_program("--help", log), 0);
  EXPECT_NE(slurp(log).find("--stability-only"), std::string::npos);
  std::filesystem::remove(log);
}
#endif

// Issue 11, part 4, on the four-tank: the linear ZOH model with the paper's tuning and the pump
// limits as hard bounds, 288 samples from the operating point (the pumps run into their limits
// after the start and the set-point switch at 1000 s). CMPC in float built from
// model.cast<float>(), tuning.cast<float>() and the double solver options cast to float solves
// every step (double's tolerance 1e-9 copied into float made the fast gradient method stop at
// its iteration limit in 11 of these 288 steps) and, given the same measured states, applies
// the double controller's flows: within float accuracy for the exact active-set methods
// (measured 6e-6 m^3/h), within the fast gradient method's own stopping accuracy for it
// (measured 2.8e-3 m^3/h at float's relative tolerance 1e-5).
TEST(FourTankCast, FloatCmpcFromTheCastDoubleConfigurationSolvesEveryStep) {
  const pl::FourTankParameters p;
  const auto model = pl::subsystem_model_zoh(p, pl::Pairing::QbToSubsystem1, kTs);
  const auto tuning = make_tuning(model, paper(pl::Pairing::QbToSubsystem1));
  ASSERT_EQ(tuning.bounds.size(), 2u);
  const auto model_f = model.cast<float>();
  const auto tuning_f = tuning.cast<float>();
  const pl::Levels h0 = pl::operating_point(p).h;
  const Mat A = model.stacked_A(), B = model.stacked_B();
  const dmpc::Index Np = tuning.horizon.prediction;
  struct Case {
    dmpc::BoxSolver solver;
    double flows;  // [m^3/h] allowed difference of the applied flows
  };
  for (const Case c :
       {Case{dmpc::BoxSolver::ActiveSet, 1e-4}, Case{dmpc::BoxSolver::DualActiveSet, 1e-4},
        Case{dmpc::BoxSolver::FastGradient, 1e-2}}) {
    dmpc::ControllerOptions<double> od;
    od.solver.box_solver = c.solver;
    dmpc::ControllerOptions<float> of;
    of.solver = od.solver.cast<float>();
    ASSERT_EQ(of.solver.tolerance, dmpc::SolverOptions<float>{}.tolerance);
    auto cd = dmpc::make_controller(model, tuning, dmpc::Scheme::Centralized, od);
    auto cf = dmpc::make_controller(model_f, tuning_f, dmpc::Scheme::Centralized, of);
    Vec x = Vec::Zero(4), ud(2);
    dmpc::Vector<float> uf(2);
    cd->reset(x, Vec::Zero(2));
    cf->reset(x.cast<float>(), dmpc::Vector<float>::Zero(2));
    int limited = 0, at_bound = 0;
    double worst = 0;
    for (int k = 0; k < 288; ++k) {
      const Eigen::Vector2d r = pl::setpoint(kTs * (k + 1)) - h0.head<2>();  // r(k+1), held
      const Mat ref = r.replicate(1, Np);
      cd->step(x, ref, ud);
      cf->step(x.cast<float>(), ref.cast<float>(), uf);
      limited += cf->last_reports()[0].status == dmpc::StepStatus::IterationLimit;
      EXPECT_NE(cd->last_reports()[0].status, dmpc::StepStatus::IterationLimit) << k;
      worst = std::max(worst, (uf.cast<double>() - ud).cwiseAbs().maxCoeff());
      for (dmpc::Index i = 0; i < 2; ++i) {
        const auto& b = tuning.bounds[static_cast<size_t>(i)];
        at_bound += std::abs(ud(i) - b.u_min(0)) < 1e-9 || std::abs(ud(i) - b.u_max(0)) < 1e-9;
      }
      x = A * x + B * ud;
    }
    EXPECT_EQ(limited, 0) << dmpc::to_string(c.solver);
    EXPECT_GT(at_bound, 0) << "the pump limits must bind";
    EXPECT_LT(worst, c.flows) << dmpc::to_string(c.solver) << " [m^3/h]";
  }
}

}  // namespace
