// JSON configuration reader (dmpc::io, docs/config_format.md). Expected values are written
// out here or computed with the core API on matrices built by hand, never by the reader.
#include <dmpc/analysis/stability.hpp>
#include <dmpc/analysis/tuning_search.hpp>
#include <dmpc/io/config.hpp>
#include <dmpc/model/discretize.hpp>

#include <gtest/gtest.h>

#include <cmath>
#include <cstdint>
#include <cstdio>
#include <fstream>
#include <functional>
#include <limits>
#include <string>

#include "support/matrix_literal.hpp"

namespace {

using dmpc::Index;
using json = nlohmann::json;
using Mat = dmpc::Matrix<double>;

json J(const char* text) { return json::parse(text); }

// Equal sizes and entries (Eigen's == does not check sizes).
template <typename A, typename B>
::testing::AssertionResult Same(const A& a, const B& b) {
  if (a.rows() != b.rows() || a.cols() != b.cols())
    return ::testing::AssertionFailure()
           << "sizes " << a.rows() << "x" << a.cols() << " and " << b.rows() << "x" << b.cols();
  if (!(a == b)) return ::testing::AssertionFailure() << "\n" << a << "\nand\n" << b;
  return ::testing::AssertionSuccess();
}

using dmpc_test::mat;

// Two discrete-time subsystems: 2 states and 1 input, 1 state and 1 input; u_1 acts on
// subsystem 0, u_0 does not act on subsystem 1. Non-default options on purpose.
const char* const kTwo = R"({
  "description": "test",
  "model": {
    "time": "discrete",
    "subsystems": [
      {"A": [[0.9, 0.1], [0.0, 0.8]], "B": {"0": [[0.0], [1.0]], "1": [[0.2], [0.0]]},
       "C": [[1.0, 0.0]]},
      {"A": [[0.7]], "B": {"1": [[0.5]]}, "C": [[2.0]]}
    ]
  },
  "tuning": {
    "prediction_horizon": 8, "control_horizon": 3,
    "weights": [{"Q": [[1.0]], "R": [[0.1]]}, {"Q": 2.0, "R": 0.5}],
    "beta": [0.5, 0.9],
    "interaction_prediction": "paper_literal",
    "move_penalty": "paper_printed"
  }
})";

dmpc::CoupledModel<double> two_by_hand() {
  std::vector<dmpc::Subsystem<double>> subs(2);
  subs[0].A = mat(2, 2, {0.9, 0.1, 0.0, 0.8});
  subs[0].B = {mat(2, 1, {0.0, 1.0}), mat(2, 1, {0.2, 0.0})};
  subs[0].C = mat(1, 2, {1.0, 0.0});
  subs[1].A = mat(1, 1, {0.7});
  subs[1].B = {Mat(), mat(1, 1, {0.5})};
  subs[1].C = mat(1, 1, {2.0});
  return dmpc::make_model(subs);
}

dmpc::Tuning<double> two_tuning_by_hand() {
  dmpc::Tuning<double> t;
  t.horizon = dmpc::Horizon::make(8, 3);
  t.weights = {dmpc::Weights<double>::make(mat(1, 1, {1.0}), mat(1, 1, {0.1})),
               dmpc::Weights<double>::make(mat(1, 1, {2.0}), mat(1, 1, {0.5}))};
  t.beta = {0.5, 0.9};
  t.interaction = dmpc::InteractionPrediction::PaperLiteral;
  t.move_penalty = dmpc::MovePenalty::PaperPrinted;
  return t;
}

// The field() of the InvalidArgument that parsing throws, or a marker if it throws none.
std::string field_of(const std::function<void()>& parse) {
  try {
    parse();
  } catch (const dmpc::InvalidArgument& e) {
    return e.field();
  } catch (const std::exception& e) {
    return std::string("<other exception: ") + e.what() + ">";
  }
  return "<no exception>";
}

std::string field_of(const json& j) {
  return field_of([&] { (void)dmpc::io::parse_config(j); });
}

std::string text_field_of(const std::string& text) {
  return field_of([&] { (void)dmpc::io::parse_config_text(text); });
}

// kTwo with one edit applied.
json two_with(const std::function<void(json&)>& edit) {
  json j = json::parse(kTwo);
  edit(j);
  return j;
}

// kTwo as text with the JSON string "@@" replaced by raw text (for what JSON cannot hold).
std::string two_text_with(const std::function<void(json&)>& place, const std::string& raw) {
  json j = json::parse(kTwo);
  place(j);
  std::string text = j.dump();
  const auto at = text.find("\"@@\"");
  return text.replace(at, 4, raw);
}

std::string temp_path(const std::string& name) {
  return ::testing::TempDir() + "dmpc_test_io_" + name;
}

void write_file(const std::string& path, const std::string& text) {
  std::ofstream(path, std::ios::binary) << text;
}

TEST(Io, DiscreteConfigGivesTheWrittenMatrices) {
  const auto c = dmpc::io::parse_config(json::parse(kTwo));
  ASSERT_EQ(c.model.subsystems(), 2);
  const auto& s0 = c.model.subsystem(0);
  const auto& s1 = c.model.subsystem(1);
  EXPECT_TRUE(Same(s0.A, mat(2, 2, {0.9, 0.1, 0.0, 0.8})));
  EXPECT_TRUE(Same(c.model.input_matrix(0, 0), mat(2, 1, {0.0, 1.0})));
  EXPECT_TRUE(Same(c.model.input_matrix(0, 1), mat(2, 1, {0.2, 0.0})));
  EXPECT_TRUE(Same(s0.C, mat(1, 2, {1.0, 0.0})));
  EXPECT_TRUE(Same(s1.A, mat(1, 1, {0.7})));
  EXPECT_TRUE(Same(c.model.input_matrix(1, 0),
                   mat(1, 1, {0.0})));  // missing key: not coupled, a zero block
  EXPECT_TRUE(Same(c.model.input_matrix(1, 1), mat(1, 1, {0.5})));
  EXPECT_TRUE(Same(s1.C, mat(1, 1, {2.0})));
  EXPECT_TRUE(c.model.coupled(0, 1));
  EXPECT_FALSE(c.model.coupled(1, 0));
  EXPECT_EQ(c.time, dmpc::io::TimeDomain::Discrete);
  EXPECT_FALSE(c.sample_time.has_value());
  EXPECT_EQ(c.description, "test");

  EXPECT_EQ(c.tuning.horizon.prediction, 8);
  EXPECT_EQ(c.tuning.horizon.control, 3);
  ASSERT_EQ(c.tuning.weights.size(), 2u);
  EXPECT_TRUE(Same(c.tuning.weights[0].Q, mat(1, 1, {1.0})));
  EXPECT_TRUE(Same(c.tuning.weights[0].R, mat(1, 1, {0.1})));
  EXPECT_TRUE(Same(c.tuning.weights[1].Q, mat(1, 1, {2.0})));  // scalar q means q I
  EXPECT_TRUE(Same(c.tuning.weights[1].R, mat(1, 1, {0.5})));
  EXPECT_EQ(c.tuning.beta, (std::vector<double>{0.5, 0.9}));
  EXPECT_EQ(c.tuning.interaction, dmpc::InteractionPrediction::PaperLiteral);
  EXPECT_EQ(c.tuning.move_penalty, dmpc::MovePenalty::PaperPrinted);
}

TEST(Io, StabilityReportEqualsTheCoreOnHandBuiltMatrices) {
  const auto c = dmpc::io::parse_config(json::parse(kTwo));
  const auto model = two_by_hand();
  const auto tuning = two_tuning_by_hand();
  for (auto scheme :
       {dmpc::Scheme::Centralized, dmpc::Scheme::Distributed, dmpc::Scheme::PlanningSet}) {
    SCOPED_TRACE(dmpc::to_string(scheme));
    const auto expected = dmpc::check_stability(*dmpc::make_controller(model, tuning, scheme));
    const auto got = dmpc::check_stability(*dmpc::make_controller(c.model, c.tuning, scheme));
    EXPECT_TRUE(Same(got.closed_loop, expected.closed_loop));
    EXPECT_TRUE(Same(got.eigenvalues, expected.eigenvalues));
    EXPECT_EQ(got.spectral_radius, expected.spectral_radius);
    EXPECT_EQ(got.stable, expected.stable);

    const json j = dmpc::io::stability_to_json(got, true);
    EXPECT_EQ(j.at("spectral_radius").get<double>(), expected.spectral_radius);
    EXPECT_EQ(j.at("stable").get<bool>(), expected.stable);
    EXPECT_EQ(j.at("closed_loop_size").get<Index>(), expected.closed_loop.rows());
    ASSERT_EQ(j.at("eigenvalues").size(), static_cast<std::size_t>(expected.eigenvalues.size()));
    for (Index k = 0; k < expected.eigenvalues.size(); ++k) {
      EXPECT_EQ(j["eigenvalues"][k][0].get<double>(), expected.eigenvalues(k).real());
      EXPECT_EQ(j["eigenvalues"][k][1].get<double>(), expected.eigenvalues(k).imag());
    }
    EXPECT_FALSE(dmpc::io::stability_to_json(got, false).contains("eigenvalues"));
  }
}

TEST(Io, ContinuousConfigEqualsZohOfTheSameMatrices) {
  const char* text = R"({
    "model": {
      "time": "continuous", "sample_time": 0.5,
      "subsystems": [
        {"A": [[-1.0, 0.5], [0.0, -0.2]], "B": {"0": [[0.0], [1.0]], "2": [[0.3], [0.0]]},
         "C": [[1.0, 0.0]]},
        {"A": [[-0.4]], "B": {"1": [[1.0, 0.5]]}, "C": [[1.0]]},
        {"A": [[-0.1, 0.0, 0.2], [0.0, -0.3, 0.0], [0.1, 0.0, -0.6]],
         "B": {"1": [[0.0, 0.1], [0.2, 0.0], [0.0, 0.0]], "2": [[1.0], [0.0], [0.5]]},
         "C": [[0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]}
      ]
    },
    "tuning": {"prediction_horizon": 6, "control_horizon": 2,
               "weights": {"Q": 1.0, "R": 0.1}, "beta": 1.0}
  })";
  const auto c = dmpc::io::parse_config_text(text);

  std::vector<dmpc::Subsystem<double>> subs(3);
  subs[0] = {mat(2, 2, {-1.0, 0.5, 0.0, -0.2}),
             {mat(2, 1, {0.0, 1.0}), Mat(), mat(2, 1, {0.3, 0.0})},
             mat(1, 2, {1.0, 0.0})};
  subs[1] = {mat(1, 1, {-0.4}), {Mat(), mat(1, 2, {1.0, 0.5}), Mat()}, mat(1, 1, {1.0})};
  subs[2] = {mat(3, 3, {-0.1, 0.0, 0.2, 0.0, -0.3, 0.0, 0.1, 0.0, -0.6}),
             {Mat(), mat(3, 2, {0.0, 0.1, 0.2, 0.0, 0.0, 0.0}), mat(3, 1, {1.0, 0.0, 0.5})},
             mat(2, 3, {0.0, 1.0, 0.0, 0.0, 0.0, 1.0})};
  const auto expected = dmpc::discretize_zoh(dmpc::make_model(subs), 0.5);

  EXPECT_EQ(c.time, dmpc::io::TimeDomain::Continuous);
  ASSERT_TRUE(c.sample_time.has_value());
  EXPECT_EQ(*c.sample_time, 0.5);
  ASSERT_EQ(c.model.subsystems(), 3);
  for (Index i = 0; i < 3; ++i) {
    SCOPED_TRACE(i);
    EXPECT_TRUE(Same(c.model.subsystem(i).A, expected.subsystem(i).A));
    EXPECT_TRUE(Same(c.model.subsystem(i).C, expected.subsystem(i).C));
    for (Index j = 0; j < 3; ++j) {
      EXPECT_TRUE(Same(c.model.input_matrix(i, static_cast<std::size_t>(j)),
                       expected.input_matrix(i, static_cast<std::size_t>(j))));
      EXPECT_EQ(c.model.coupled(i, j), expected.coupled(i, j));
    }
  }
  // Scalar and uniform forms expand to one entry per subsystem of that subsystem's sizes.
  ASSERT_EQ(c.tuning.weights.size(), 3u);
  EXPECT_TRUE(Same(c.tuning.weights[2].Q, Mat::Identity(2, 2)));
  EXPECT_TRUE(Same(c.tuning.weights[1].R, 0.1 * Mat::Identity(2, 2)));
  EXPECT_EQ(c.tuning.beta, (std::vector<double>{1.0, 1.0, 1.0}));
  EXPECT_EQ(c.tuning.interaction, dmpc::InteractionPrediction::Shifted);  // the defaults
  EXPECT_EQ(c.tuning.move_penalty, dmpc::MovePenalty::PlanningSet);

  const json s = dmpc::io::model_summary_to_json(c);
  EXPECT_EQ(s.at("states"), json::parse("[2, 1, 3]"));
  EXPECT_EQ(s.at("inputs"), json::parse("[1, 2, 1]"));
  EXPECT_EQ(s.at("outputs"), json::parse("[1, 1, 2]"));
  EXPECT_EQ(s.at("coupled_from"), json::parse("[[2], [], [1]]"));
  EXPECT_EQ(s.at("time"), "continuous");
}

TEST(Io, TuningJsonIsAcceptedBack) {
  const auto c = dmpc::io::parse_config(json::parse(kTwo));
  const auto back = dmpc::io::parse_config(
      two_with([&](json& j) { j["tuning"] = dmpc::io::tuning_to_json(c.tuning); }));
  const auto expected = two_tuning_by_hand();
  EXPECT_EQ(back.tuning.horizon.prediction, expected.horizon.prediction);
  EXPECT_EQ(back.tuning.horizon.control, expected.horizon.control);
  for (std::size_t i = 0; i < 2; ++i) {
    EXPECT_TRUE(Same(back.tuning.weights[i].Q, expected.weights[i].Q));
    EXPECT_TRUE(Same(back.tuning.weights[i].R, expected.weights[i].R));
  }
  EXPECT_EQ(back.tuning.beta, expected.beta);
  EXPECT_EQ(back.tuning.interaction, expected.interaction);
  EXPECT_EQ(back.tuning.move_penalty, expected.move_penalty);
}

TEST(Io, TerminalCostIsReadAndChangesTheCheck) {
  const auto plain = dmpc::io::parse_config(json::parse(kTwo));
  EXPECT_EQ(plain.tuning.terminal_cost, dmpc::TerminalCost::None);
  const auto riccati =
      dmpc::io::parse_config(two_with([](json& j) { j["tuning"]["terminal_cost"] = "riccati"; }));
  EXPECT_EQ(riccati.tuning.terminal_cost, dmpc::TerminalCost::Riccati);
  // The same verdict as the core with the terminal cost set by hand.
  auto t = two_tuning_by_hand();
  t.terminal_cost = dmpc::TerminalCost::Riccati;
  const auto direct =
      dmpc::check_stability(*dmpc::make_controller(two_by_hand(), t, dmpc::Scheme::Centralized));
  const auto read = dmpc::check_stability(
      *dmpc::make_controller(riccati.model, riccati.tuning, dmpc::Scheme::Centralized));
  EXPECT_EQ(direct.spectral_radius, read.spectral_radius);
  EXPECT_EQ(field_of(two_with([](json& j) { j["tuning"]["terminal_cost"] = "lqr"; })),
            "tuning.terminal_cost");
}

TEST(Io, FileTextAndDocumentGiveTheSameConfig) {
  const std::string path = temp_path("two.json");
  write_file(path, kTwo);
  const auto from_file = dmpc::io::load_config(path);
  std::remove(path.c_str());
  const auto model = two_by_hand();
  for (Index i = 0; i < 2; ++i) {
    EXPECT_TRUE(Same(from_file.model.subsystem(i).A, model.subsystem(i).A));
    for (std::size_t j = 0; j < 2; ++j)
      EXPECT_TRUE(Same(from_file.model.input_matrix(i, j), model.input_matrix(i, j)));
    EXPECT_TRUE(Same(from_file.model.subsystem(i).C, model.subsystem(i).C));
  }
  EXPECT_EQ(from_file.tuning.beta, two_tuning_by_hand().beta);
}

TEST(Io, MalformedInputNamesTheJsonPath) {
  using dmpc::io::parse_config;
  // Structure: types, keys, rows.
  EXPECT_EQ(field_of(json::parse("[1, 2]")), "config");
  EXPECT_EQ(field_of(two_with([](json& j) { j.erase("model"); })), "model");
  EXPECT_EQ(field_of(two_with([](json& j) { j.erase("tuning"); })), "tuning");
  EXPECT_EQ(field_of(two_with([](json& j) { j["model"] = json::array(); })), "model");
  EXPECT_EQ(field_of(two_with([](json& j) { j["tunning"] = j["tuning"]; })), "tunning");
  EXPECT_EQ(field_of(two_with([](json& j) { j["tuning"]["beta_"] = 1.0; })), "tuning.beta_");
  EXPECT_EQ(field_of(two_with([](json& j) { j["model"]["subsystems"][1]["D"] = 0; })),
            "model.subsystems[1].D");
  EXPECT_EQ(field_of(two_with([](json& j) { j["model"]["subsystems"][0]["A"][1][0] = "nan"; })),
            "model.subsystems[0].A[1][0]");
  EXPECT_EQ(field_of(two_with([](json& j) { j["model"]["subsystems"][0]["A"][0][1] = true; })),
            "model.subsystems[0].A[0][1]");
  EXPECT_EQ(field_of(two_with([](json& j) { j["model"]["subsystems"][0]["A"][1] = J("[0.8]"); })),
            "model.subsystems[0].A[1]");  // ragged rows
  EXPECT_EQ(field_of(two_with([](json& j) { j["model"]["subsystems"][1]["C"] = json::array(); })),
            "model.subsystems[1].C");  // empty matrix
  EXPECT_EQ(field_of(two_with([](json& j) { j["model"]["subsystems"][1]["C"] = J("[[]]"); })),
            "model.subsystems[1].C[0]");  // empty row
  EXPECT_EQ(field_of(two_with([](json& j) { j["model"]["subsystems"][1]["A"] = 0.7; })),
            "model.subsystems[1].A");  // a scalar is not a matrix
  EXPECT_EQ(field_of(
                two_with([](json& j) { j["model"]["subsystems"][1]["B"]["2"] = J("[[0.1]]"); })),
            "model.subsystems[1].B.2");  // no subsystem 2
  EXPECT_EQ(field_of(
                two_with([](json& j) { j["model"]["subsystems"][1]["B"]["01"] = J("[[0.1]]"); })),
            "model.subsystems[1].B.01");  // not the canonical index
  EXPECT_EQ(field_of(two_with([](json& j) { j["model"]["time"] = "hybrid"; })), "model.time");
  EXPECT_EQ(field_of(two_with([](json& j) { j["model"]["time"] = "continuous"; })),
            "model.sample_time");  // continuous needs a sample time
  EXPECT_EQ(field_of(two_with([](json& j) { j["tuning"]["control_horizon"] = "3"; })),
            "tuning.control_horizon");
  EXPECT_EQ(field_of(two_with([](json& j) { j["tuning"]["control_horizon"] = 2.5; })),
            "tuning.control_horizon");
  EXPECT_EQ(field_of(two_with([](json& j) { j["tuning"]["interaction_prediction"] = "shifted2"; })),
            "tuning.interaction_prediction");
  EXPECT_EQ(field_of(two_with([](json& j) { j["tuning"]["move_penalty"] = 1; })),
            "tuning.move_penalty");
  EXPECT_EQ(field_of(two_with([](json& j) { j["tuning"]["beta"] = "0.5"; })), "tuning.beta");
  EXPECT_EQ(field_of(two_with([](json& j) { j["tuning"]["beta"][0] = std::nan(""); })),
            "tuning.beta[0]");  // a document built in code can hold NaN
  EXPECT_EQ(field_of(two_with([](json& j) { j["model"]["subsystems"][1]["A"][0][0] = HUGE_VAL; })),
            "model.subsystems[1].A[0][0]");

  // Meaning, checked by the core and mapped onto the JSON path.
  EXPECT_EQ(field_of(two_with([](json& j) { j["model"]["subsystems"] = json::array(); })),
            "model.subsystems");
  EXPECT_EQ(field_of(
                two_with([](json& j) { j["model"]["subsystems"][1]["C"] = J("[[1.0, 0.0]]"); })),
            "model.subsystems[1].C");  // 2 columns for 1 state
  EXPECT_EQ(field_of(two_with([](json& j) { j["model"]["subsystems"][1]["B"].erase("1"); })),
            "model.subsystems[1].B.1");  // own input block missing
  EXPECT_EQ(field_of(
                two_with([](json& j) { j["model"]["subsystems"][0]["B"]["1"] = J("[[0.2]]"); })),
            "model.subsystems[0].B.1");  // 1 row for 2 states
  EXPECT_EQ(field_of(two_with([](json& j) {
              j["model"]["time"] = "continuous";
              j["model"]["sample_time"] = -1.0;
            })),
            "model.sample_time");
  EXPECT_EQ(field_of(two_with([](json& j) { j["tuning"]["prediction_horizon"] = 2; })),
            "tuning.prediction_horizon");  // Np < Nu
  EXPECT_EQ(field_of(two_with([](json& j) { j["tuning"]["control_horizon"] = 0; })),
            "tuning.control_horizon");  // Nu = 0
  EXPECT_EQ(field_of(two_with([](json& j) {
              j["model"]["subsystems"][0]["C"] = J("[[1.0, 0.0], [0.0, 1.0]]");
              j["tuning"]["weights"][0]["Q"] = J("[[1.0, 0.5], [0.0, 1.0]]");
            })),
            "tuning.weights[0].Q");  // not symmetric
  EXPECT_EQ(field_of(two_with([](json& j) {
              j["model"]["subsystems"][0]["C"] = J("[[1.0, 0.0], [0.0, 1.0]]");
              j["tuning"]["weights"][0]["Q"] = J("[[1.0, 2.0], [2.0, 1.0]]");
            })),
            "tuning.weights[0].Q");  // indefinite (eigenvalues 3, -1)
  EXPECT_EQ(field_of(two_with([](json& j) { j["tuning"]["weights"][1]["Q"] = -1.0; })),
            "tuning.weights[1].Q");  // q I with q < 0
  EXPECT_EQ(field_of(two_with([](json& j) { j["tuning"]["weights"][0]["R"] = J("[[0.0]]"); })),
            "tuning.weights[0].R");  // not positive definite
  EXPECT_EQ(field_of(two_with([](json& j) { j["tuning"]["weights"][1]["R"] = 0.0; })),
            "tuning.weights[1].R");
  EXPECT_EQ(field_of(two_with([](json& j) { j["tuning"]["weights"][0]["Q"] = J("[[1.0, 0.0]]"); })),
            "tuning.weights[0].Q");  // 1x2 for one output
  EXPECT_EQ(field_of(two_with([](json& j) { j["tuning"]["weights"].erase(1); })), "tuning.weights");
  EXPECT_EQ(field_of(
                two_with([](json& j) { j["tuning"]["weights"] = J(R"({"Q": 1.0, "R": -0.1})"); })),
            "tuning.weights.R");  // the one-for-all form
  EXPECT_EQ(field_of(two_with([](json& j) { j["tuning"]["beta"] = J("[0.5]"); })), "tuning.beta");

  // What only the text can hold.
  EXPECT_EQ(text_field_of(two_text_with([](json& j) { j["tuning"]["beta"][1] = "@@"; }, "1e999")),
            "tuning.beta[1]");  // overflows a double
  EXPECT_EQ(text_field_of(two_text_with([](json& j) { j["tuning"]["beta"] = "@@"; }, "-1e999")),
            "tuning.beta");
  EXPECT_EQ(text_field_of(two_text_with(
                [](json& j) { j["model"]["subsystems"][1]["A"][0][0] = "@@"; }, "1e400")),
            "model.subsystems[1].A[0][0]");
  EXPECT_EQ(text_field_of(
                two_text_with([](json& j) { j["model"]["subsystems"][0]["B"]["0"] = "@@"; },
                              "[[0.0], [1.0]], \"0\": [[0.0], [2.0]]")),
            "model.subsystems[0].B.0");                                            // duplicate key
  EXPECT_EQ(text_field_of("{\"model\": {\"time\": \"discrete\",, }}"), "config");  // bad JSON text
  EXPECT_EQ(text_field_of(""), "config");
  EXPECT_EQ(field_of([] { (void)dmpc::io::load_config(temp_path("does_not_exist.json")); }),
            "config");  // missing file
  EXPECT_EQ(field_of([] { (void)dmpc::io::load_config(::testing::TempDir()); }), "config");
}

// Issue 13's fuzzing findings: inputs that cost unbounded time or memory are refused first.
TEST(Io, LimitsRefuseCostlyInputsBeforeTheWork) {
  // Nesting: rejected at the first level too deep, naming its path (20000 levels took 5-10 s
  // and 780 MB to reject when every level copied the whole path).
  const std::string deep = std::string(20000, '[') + std::string(20000, ']');
  EXPECT_EQ(
      text_field_of(deep), "[0]" + [] {
        std::string p;
        for (int i = 1; i < 32; ++i) p += "[0]";
        return p;
      }());
  dmpc::io::ReadLimits shallow;
  shallow.max_depth = 5;  // kTwo needs 7: { model { subsystems [ { B { "0" [ [
  EXPECT_EQ(field_of([&] { (void)dmpc::io::parse_config_text(kTwo, "kTwo", shallow); }),
            "model.subsystems[0].A[0]");
  shallow.max_depth = 6;
  EXPECT_EQ(field_of([&] { (void)dmpc::io::parse_config_text(kTwo, "kTwo", shallow); }),
            "model.subsystems[0].B.0[0]");
  shallow.max_depth = 7;
  EXPECT_NO_THROW((void)dmpc::io::parse_config_text(kTwo, "kTwo", shallow));
  dmpc::io::ReadLimits small;
  small.max_bytes = 100;
  EXPECT_EQ(field_of([&] { (void)dmpc::io::parse_config_text(kTwo, "kTwo", small); }), "config");

  // Horizons: Np beyond WorkLimits::max_horizon names the horizon (INT64_MAX overflowed the
  // size of the prediction matrices); a horizon whose build is too costly names the tuning.
  EXPECT_EQ(field_of(two_with([](json& j) {
              j["tuning"]["prediction_horizon"] = std::numeric_limits<std::int64_t>::max();
            })),
            "tuning.prediction_horizon");
  const json long_horizons = [] {
    json j = json::parse(kTwo);
    j["tuning"]["prediction_horizon"] = 600;
    j["tuning"]["control_horizon"] = 600;
    return j;
  }();
  EXPECT_EQ(field_of(long_horizons), "tuning");
  dmpc::io::ReadLimits generous;
  generous.work.max_elements = 1e12;
  generous.work.max_flops = 1e15;
  EXPECT_EQ(field_of([&] { (void)dmpc::io::parse_config(long_horizons, generous); }),
            "<no exception>");  // the check reads sizes only: nothing was built
}

TEST(Io, MessagesKeepTheReason) {
  const auto what = [](const std::function<void()>& parse) -> std::string {
    try {
      parse();
    } catch (const dmpc::InvalidArgument& e) {
      return e.what();
    }
    return "";
  };
  // The core's reason survives the path rewrite.
  const std::string q = what([] {
    (void)dmpc::io::parse_config(two_with([](json& j) {
      j["model"]["subsystems"][0]["C"] = J("[[1.0, 0.0], [0.0, 1.0]]");
      j["tuning"]["weights"][0]["Q"] = J("[[1.0, 0.5], [0.0, 1.0]]");
    }));
  });
  EXPECT_EQ(q, "dmpc: tuning.weights[0].Q: is not symmetric");
  // The parser's message with the byte position.
  const std::string bad =
      what([] { (void)dmpc::io::parse_config_text("{\"a\": [1, 2,, 3]}", "x.json"); });
  EXPECT_NE(bad.find("'x.json' is not valid JSON"), std::string::npos) << bad;
  EXPECT_NE(bad.find("(byte 13)"), std::string::npos) << bad;
  // The path of an unreadable file.
  const std::string path = temp_path("does_not_exist.json");
  EXPECT_NE(what([&] { (void)dmpc::io::load_config(path); }).find(path), std::string::npos);
  // The name of an unknown key and the allowed ones.
  const std::string key =
      what([] { (void)dmpc::io::parse_config(two_with([](json& j) { j["modle"] = 1; })); });
  EXPECT_EQ(key, "dmpc: modle: unknown key (allowed here: description, model, tuning, estimator)");
}

}  // namespace

namespace {

// kTwo with an estimator section: subsystem 0 measures its output, with an output
// disturbance; W a number with its own disturbance block, V a number and a matrix.
json two_with_estimator() {
  return two_with([](json& j) {
    j["estimator"] = J(R"({"disturbance": "output", "subsystems": [
        {"measured_outputs": [0], "W": 1e-3, "W_disturbance": 1e-2, "V": 0.5},
        {"W": [[1e-3, 0.0], [0.0, 2e-2]], "V": [[0.25]]}]})");
  });
}

TEST(Io, EstimatorSectionGivesTheWrittenFilters) {
  const auto c = dmpc::io::parse_config(two_with_estimator());
  ASSERT_EQ(c.estimators.size(), 2u);
  EXPECT_EQ(c.estimators[0].disturbance.kind, dmpc::DisturbanceKind::Output);
  EXPECT_EQ(c.estimators[0].measured_outputs, std::vector<Index>{0});
  // W = diag(1e-3 I_2, 1e-2) on [x_0 ; d_0], V = 0.5, as written.
  EXPECT_TRUE(Same(c.estimators[0].W, mat(3, 3, {1e-3, 0, 0, 0, 1e-3, 0, 0, 0, 1e-2})));
  EXPECT_TRUE(Same(c.estimators[0].V, mat(1, 1, {0.5})));
  EXPECT_TRUE(c.estimators[1].measured_outputs.empty());
  EXPECT_TRUE(Same(c.estimators[1].W, mat(2, 2, {1e-3, 0, 0, 2e-2})));
  EXPECT_TRUE(Same(c.estimators[1].V, mat(1, 1, {0.25})));
  // Without the section: none.
  EXPECT_TRUE(dmpc::io::parse_config(J(kTwo)).estimators.empty());
}

TEST(Io, BadEstimatorSectionNamesTheJsonPath) {
  auto with = [](const std::function<void(json&)>& edit) {
    json j = two_with_estimator();
    edit(j["estimator"]);
    return field_of(j);
  };
  EXPECT_EQ(with([](json& e) { e["filter"] = 1; }), "estimator.filter");
  EXPECT_EQ(with([](json& e) { e["disturbance"] = "state"; }), "estimator.disturbance");
  EXPECT_EQ(with([](json& e) { e.erase("subsystems"); }), "estimator.subsystems");
  EXPECT_EQ(with([](json& e) { e["subsystems"].erase(1); }), "estimator.subsystems");
  EXPECT_EQ(with([](json& e) { e["subsystems"][0]["V"] = -1.0; }), "estimator.subsystems[0].V");
  EXPECT_EQ(with([](json& e) { e["subsystems"][1]["W"] = J("[[1.0]]"); }),
            "estimator.subsystems[1].W");  // 1x1, the filter has 2 states
  EXPECT_EQ(with([](json& e) { e["subsystems"][0]["measured_outputs"] = J("[1]"); }),
            "estimator.subsystems[0].measured_outputs[0]");  // one output only
  EXPECT_EQ(with([](json& e) { e["subsystems"][1]["W_disturbance"] = 1.0; }),
            "estimator.subsystems[1].W_disturbance");  // W is a matrix there
  EXPECT_EQ(with([](json& e) { e["subsystems"][1].erase("V"); }), "estimator.subsystems[1].V");
  // An integrator: an output disturbance cannot be told from it (the detectability condition).
  json integ = two_with_estimator();
  integ["model"]["subsystems"][1]["A"] = J("[[1.0]]");
  EXPECT_EQ(field_of(integ), "estimator.disturbance");
}

// dmpc-tune --out: the tuning found by the search, written with config_to_json, reads back as
// the same model and tuning, with the same certificate for every scheme.
TEST(ConfigIo, TunedConfigurationRoundTrips) {
  const auto c = dmpc::io::parse_config(J(kTwo));
  dmpc::TuningSearchSpec<double> spec;
  spec.margin = 0.05;
  spec.max_prediction = 30;
  spec.performance_samples = 40;
  const auto r = dmpc::search_tuning(c.model, c.tuning, spec);
  ASSERT_TRUE(r.found) << r.limit;
  const json written = dmpc::io::config_to_json(c.model, r.tuning, 2.5, "tuned");
  const auto back = dmpc::io::parse_config_text(written.dump(2));
  EXPECT_EQ(back.description, "tuned");
  ASSERT_TRUE(back.sample_time);
  EXPECT_EQ(*back.sample_time, 2.5);
  EXPECT_TRUE(Same(Mat(back.model.sparse_A()), Mat(c.model.sparse_A())));
  EXPECT_TRUE(Same(Mat(back.model.sparse_B()), Mat(c.model.sparse_B())));
  EXPECT_TRUE(Same(Mat(back.model.sparse_C()), Mat(c.model.sparse_C())));
  EXPECT_EQ(back.tuning.horizon.prediction, r.tuning.horizon.prediction);
  EXPECT_EQ(back.tuning.horizon.control, r.tuning.horizon.control);
  EXPECT_EQ(back.tuning.beta, r.tuning.beta);
  EXPECT_EQ(back.tuning.terminal_cost, r.tuning.terminal_cost);
  EXPECT_EQ(back.tuning.interaction, r.tuning.interaction);
  EXPECT_EQ(back.tuning.move_penalty, r.tuning.move_penalty);
  for (size_t i = 0; i < r.tuning.weights.size(); ++i) {
    EXPECT_TRUE(Same(back.tuning.weights[i].Q, r.tuning.weights[i].Q));
    EXPECT_TRUE(Same(back.tuning.weights[i].R, r.tuning.weights[i].R));
  }
  for (const auto& v : r.best->verdicts) {
    const auto rep =
        dmpc::check_stability(*dmpc::make_controller(back.model, back.tuning, v.scheme));
    EXPECT_EQ(rep.spectral_radius, v.spectral_radius) << dmpc::to_string(v.scheme);
  }
}

}  // namespace
