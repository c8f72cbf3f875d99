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
#include <cstring>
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
    "sample_time": 5.0,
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
  return dmpc::make_model(subs, 5.0);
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
  EXPECT_EQ(c.sample_time, 5.0);
  EXPECT_EQ(c.model.sample_time(), 5.0);  // the model carries it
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
  EXPECT_EQ(field_of(two_with([](json& j) {
              j["model"]["time"] = "continuous";
              j["model"].erase("sample_time");
            })),
            "model.sample_time");  // continuous needs a sample time
  EXPECT_EQ(field_of(two_with([](json& j) { j["model"].erase("sample_time"); })),
            "model.sample_time");  // so does a discrete one: the controllers need it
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
  EXPECT_EQ(key,
            "dmpc: modle: unknown key (allowed here: description, model, tuning, estimator, "
            "solver)");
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

// Issue 11, part 4: bounds, constraint handling, fallbacks and the solver settings in the
// format (docs/config_format.md), read in double and float, written back exactly.
namespace {

const double kInf = std::numeric_limits<double>::infinity();

// kTwo with every new section, non-default values everywhere, numbers that print long (0.1,
// 1/3), a tiny one (1e-300) and infinite bounds (null).
json two_with_everything() {
  return two_with([](json& j) {
    json& t = j["tuning"];
    t["bounds"] = json::array();
    t["bounds"].push_back({{"u_min", {-0.1}},
                           {"u_max", {1.0 / 3.0}},
                           {"du_min", {nullptr}},
                           {"du_max", {1e-300}},
                           {"y_min", {nullptr}},
                           {"y_max", {2.5}},
                           {"output_penalty", 0.1},
                           {"output_penalty_quadratic", 1.0 / 3.0}});
    t["bounds"].push_back(
        {{"u_max", {0.7}}, {"du_min", {-0.05}}, {"du_max", {nullptr}}, {"output_penalty", -0.0}});
    t["constraint_handling"] = "saturate";
    t["fallbacks"] = json::array();
    t["fallbacks"].push_back({{"kind", "ramp"}, {"value", {0.1}}, {"rate", {1.0 / 3.0}}});
    t["fallbacks"].push_back({{"kind", "safe_value"}, {"value", {-1e-300}}});
    j["solver"] = {{"max_iterations", 77},
                   {"tolerance", 1e-12 / 3},
                   {"box_solver", "fast_gradient"}};
  });
}

// The same with the numbers that are not floats (1e-300, -1e-300) replaced by floats, and a
// tolerance float can honour.
json two_with_everything_float() {
  json j = two_with_everything();
  j["tuning"]["bounds"][0]["du_max"] = {1e-30};
  j["tuning"]["fallbacks"][1]["value"] = {-1e-30};
  j["solver"]["tolerance"] = 2e-6;  // above float's smallest, 10 eps
  return j;
}

// The same bits (stricter than ==: -0.0 is not 0.0).
template <typename S>
bool same_bits(S a, S b) {
  return std::memcmp(&a, &b, sizeof(S)) == 0;
}

// Equal entries, bit for bit, and equal sizes.
template <typename A, typename B>
::testing::AssertionResult SameVector(const A& a, const B& b) {
  if (a.size() != b.size())
    return ::testing::AssertionFailure() << "sizes " << a.size() << " and " << b.size();
  for (Index k = 0; k < a.size(); ++k)
    if (!(a(k) == b(k)) || !same_bits(a(k), b(k)))
      return ::testing::AssertionFailure() << "entry " << k << ": " << a(k) << " and " << b(k);
  return ::testing::AssertionSuccess();
}

// Every field of two tunings, compared with ==.
template <typename S>
void expect_same_tuning(const dmpc::Tuning<S>& a, const dmpc::Tuning<S>& b) {
  EXPECT_EQ(a.horizon.prediction, b.horizon.prediction);
  EXPECT_EQ(a.horizon.control, b.horizon.control);
  ASSERT_EQ(a.weights.size(), b.weights.size());
  for (std::size_t i = 0; i < a.weights.size(); ++i) {
    EXPECT_TRUE(Same(a.weights[i].Q, b.weights[i].Q)) << i;
    EXPECT_TRUE(Same(a.weights[i].R, b.weights[i].R)) << i;
  }
  EXPECT_EQ(a.beta, b.beta);
  EXPECT_EQ(a.interaction, b.interaction);
  EXPECT_EQ(a.move_penalty, b.move_penalty);
  EXPECT_EQ(a.terminal_cost, b.terminal_cost);
  EXPECT_EQ(a.constraint_handling, b.constraint_handling);
  ASSERT_EQ(a.bounds.size(), b.bounds.size());
  for (std::size_t i = 0; i < a.bounds.size(); ++i) {
    SCOPED_TRACE("bounds " + std::to_string(i));
    EXPECT_TRUE(SameVector(a.bounds[i].u_min, b.bounds[i].u_min));
    EXPECT_TRUE(SameVector(a.bounds[i].u_max, b.bounds[i].u_max));
    EXPECT_TRUE(SameVector(a.bounds[i].du_min, b.bounds[i].du_min));
    EXPECT_TRUE(SameVector(a.bounds[i].du_max, b.bounds[i].du_max));
    EXPECT_TRUE(SameVector(a.bounds[i].y_min, b.bounds[i].y_min));
    EXPECT_TRUE(SameVector(a.bounds[i].y_max, b.bounds[i].y_max));
    EXPECT_TRUE(same_bits(a.bounds[i].output_penalty, b.bounds[i].output_penalty));
    EXPECT_TRUE(
        same_bits(a.bounds[i].output_penalty_quadratic, b.bounds[i].output_penalty_quadratic));
  }
  ASSERT_EQ(a.fallbacks.size(), b.fallbacks.size());
  for (std::size_t i = 0; i < a.fallbacks.size(); ++i) {
    SCOPED_TRACE("fallback " + std::to_string(i));
    EXPECT_EQ(a.fallbacks[i].kind, b.fallbacks[i].kind);
    EXPECT_TRUE(SameVector(a.fallbacks[i].value, b.fallbacks[i].value));
    EXPECT_TRUE(SameVector(a.fallbacks[i].rate, b.fallbacks[i].rate));
  }
}

template <typename S>
void expect_same_solver(const dmpc::SolverOptions<S>& a, const dmpc::SolverOptions<S>& b) {
  EXPECT_EQ(a.max_iterations, b.max_iterations);
  EXPECT_EQ(a.tolerance, b.tolerance);
  EXPECT_TRUE(same_bits(a.tolerance, b.tolerance));
  EXPECT_EQ(a.box_solver, b.box_solver);
}

dmpc::Vector<double> vec(std::initializer_list<double> v) {
  dmpc::Vector<double> out(static_cast<Index>(v.size()));
  Index k = 0;
  for (double x : v) out(k++) = x;
  return out;
}

TEST(ConfigBounds, EveryNewSectionReadsAsWritten) {
  const auto c = dmpc::io::parse_config(two_with_everything());
  // What the file says, written out by hand.
  dmpc::Tuning<double> expected = two_tuning_by_hand();
  expected.bounds.resize(2);
  expected.bounds[0].u_min = vec({-0.1});
  expected.bounds[0].u_max = vec({1.0 / 3.0});
  expected.bounds[0].du_min = vec({-kInf});
  expected.bounds[0].du_max = vec({1e-300});
  expected.bounds[0].y_min = vec({-kInf});
  expected.bounds[0].y_max = vec({2.5});
  expected.bounds[0].output_penalty = 0.1;
  expected.bounds[0].output_penalty_quadratic = 1.0 / 3.0;
  expected.bounds[1].u_max = vec({0.7});
  expected.bounds[1].du_min = vec({-0.05});
  expected.bounds[1].du_max = vec({kInf});
  expected.bounds[1].output_penalty = -0.0;  // allowed (>= 0), and its sign survives
  // expected.bounds[1].output_penalty_quadratic: the default
  expected.constraint_handling = dmpc::ConstraintHandling::Saturate;
  expected.fallbacks = {dmpc::InputFallback<double>::ramp(vec({0.1}), vec({1.0 / 3.0})),
                        dmpc::InputFallback<double>::safe_value(vec({-1e-300}))};
  expect_same_tuning(c.tuning, expected);
  dmpc::SolverOptions<double> solver;
  solver.max_iterations = 77;
  solver.tolerance = 1e-12 / 3;
  solver.box_solver = dmpc::BoxSolver::FastGradient;
  expect_same_solver(c.solver, solver);
  // Without the sections: no bounds, no fallbacks, exact handling, the default solver.
  const auto plain = dmpc::io::parse_config(J(kTwo));
  EXPECT_TRUE(plain.tuning.bounds.empty());
  EXPECT_TRUE(plain.tuning.fallbacks.empty());
  EXPECT_EQ(plain.tuning.constraint_handling, dmpc::ConstraintHandling::Exact);
  expect_same_solver(plain.solver, dmpc::SolverOptions<double>{});
  // The scalar form: one number for every entry; an empty array: no bound of that kind.
  const auto scalar = dmpc::io::parse_config(
      two_with([](json& j) { j["tuning"]["bounds"] = J(R"([{"u_max": 0.5, "y_min": []}, {}])"); }));
  EXPECT_TRUE(SameVector(scalar.tuning.bounds[0].u_max, vec({0.5})));
  EXPECT_EQ(scalar.tuning.bounds[0].y_min.size(), 0);
  EXPECT_TRUE(scalar.tuning.bounds[1].empty());
}

TEST(ConfigBounds, ParseWriteParseIsExact) {
  const auto first = dmpc::io::parse_config(two_with_everything());
  const json written = dmpc::io::config_to_json(first);
  // Through the text (the shortest round-trip printing of every double) and through the
  // json value itself (infinities are null in both).
  for (const auto& back :
       {dmpc::io::parse_config_text(written.dump()), dmpc::io::parse_config_text(written.dump(2)),
        dmpc::io::parse_config(written)}) {
    expect_same_tuning(back.tuning, first.tuning);
    expect_same_solver(back.solver, first.solver);
    EXPECT_EQ(back.description, first.description);
    for (Index i = 0; i < 2; ++i) {
      EXPECT_TRUE(Same(back.model.subsystem(i).A, first.model.subsystem(i).A));
      EXPECT_TRUE(Same(back.model.subsystem(i).C, first.model.subsystem(i).C));
      for (std::size_t j = 0; j < 2; ++j)
        EXPECT_TRUE(Same(back.model.input_matrix(i, j), first.model.input_matrix(i, j)));
    }
  }
  EXPECT_EQ(written["tuning"]["bounds"][0]["du_min"], J("[null]"));
  EXPECT_NE(written.dump().find("\"output_penalty\":-0.0"), std::string::npos);
  EXPECT_NE(written.dump().find("0.3333333333333333"), std::string::npos);
  // The second trip writes the same document.
  EXPECT_EQ(dmpc::io::config_to_json(dmpc::io::parse_config(written)), written);
  // The estimator section and the float writer survive a round trip as well.
  const auto est = dmpc::io::parse_config(two_with_estimator());
  const auto est_back = dmpc::io::parse_config(dmpc::io::config_to_json(est));
  ASSERT_EQ(est_back.estimators.size(), 2u);
  for (std::size_t i = 0; i < 2; ++i) {
    EXPECT_EQ(est_back.estimators[i].measured_outputs, est.estimators[i].measured_outputs);
    EXPECT_TRUE(Same(est_back.estimators[i].W, est.estimators[i].W));
    EXPECT_TRUE(Same(est_back.estimators[i].V, est.estimators[i].V));
    EXPECT_EQ(est_back.estimators[i].disturbance.kind, est.estimators[i].disturbance.kind);
  }
  const auto f = dmpc::io::parse_config<float>(two_with_everything_float());
  const auto f_back = dmpc::io::parse_config_text<float>(dmpc::io::config_to_json(f).dump());
  expect_same_tuning(f_back.tuning, f.tuning);
  expect_same_solver(f_back.solver, f.solver);
  // The old writer of the tuning alone keeps everything too.
  const auto t_back = dmpc::io::parse_config(
      two_with([&](json& j) { j["tuning"] = dmpc::io::tuning_to_json(first.tuning); }));
  expect_same_tuning(t_back.tuning, first.tuning);
}

struct BadField {
  const char* what;
  std::function<void(json&)> edit;
  const char* field;
};

TEST(ConfigBounds, EachBadNewFieldIsNamedByItsPath) {
  const std::vector<BadField> cases = {
      {"bounds not an array", [](json& j) { j["tuning"]["bounds"] = 1; }, "tuning.bounds"},
      {"bounds count", [](json& j) { j["tuning"]["bounds"].erase(1); }, "tuning.bounds"},
      {"bounds entry type", [](json& j) { j["tuning"]["bounds"][0] = json::array(); },
       "tuning.bounds[0]"},
      {"unknown bound", [](json& j) { j["tuning"]["bounds"][0]["v_max"] = J("[1]"); },
       "tuning.bounds[0].v_max"},
      {"string entry", [](json& j) { j["tuning"]["bounds"][1]["u_max"][0] = "1"; },
       "tuning.bounds[1].u_max[0]"},
      {"bool entry", [](json& j) { j["tuning"]["bounds"][0]["y_max"][0] = true; },
       "tuning.bounds[0].y_max[0]"},
      {"NaN entry", [](json& j) { j["tuning"]["bounds"][0]["du_min"][0] = std::nan(""); },
       "tuning.bounds[0].du_min[0]"},
      {"vector type", [](json& j) { j["tuning"]["bounds"][1]["u_max"] = "x"; },
       "tuning.bounds[1].u_max"},
      {"vector null", [](json& j) { j["tuning"]["bounds"][1]["u_max"] = nullptr; },
       "tuning.bounds[1].u_max"},
      {"vector size", [](json& j) { j["tuning"]["bounds"][1]["u_max"] = J("[1, 2]"); },
       "tuning.bounds[1].u_max"},
      {"output vector size", [](json& j) { j["tuning"]["bounds"][0]["y_max"] = J("[1, 2]"); },
       "tuning.bounds[0].y_max"},
      {"inverted input bounds", [](json& j) { j["tuning"]["bounds"][1]["u_min"] = J("[0.8]"); },
       "tuning.bounds[1].u_min[0]"},
      {"inverted, one number", [](json& j) { j["tuning"]["bounds"][1]["u_min"] = 0.8; },
       "tuning.bounds[1].u_min"},
      {"inverted move bounds", [](json& j) { j["tuning"]["bounds"][1]["du_max"] = J("[-0.1]"); },
       "tuning.bounds[1].du_min[0]"},
      {"negative penalty", [](json& j) { j["tuning"]["bounds"][0]["output_penalty"] = -1.0; },
       "tuning.bounds[0].output_penalty"},
      {"zero quadratic penalty",
       [](json& j) { j["tuning"]["bounds"][0]["output_penalty_quadratic"] = 0.0; },
       "tuning.bounds[0].output_penalty_quadratic"},
      {"penalty type", [](json& j) { j["tuning"]["bounds"][1]["output_penalty"] = J("[1]"); },
       "tuning.bounds[1].output_penalty"},
      {"handling name", [](json& j) { j["tuning"]["constraint_handling"] = "clip"; },
       "tuning.constraint_handling"},
      {"handling type", [](json& j) { j["tuning"]["constraint_handling"] = true; },
       "tuning.constraint_handling"},
      {"fallbacks type", [](json& j) { j["tuning"]["fallbacks"] = json::object(); },
       "tuning.fallbacks"},
      {"fallbacks count", [](json& j) { j["tuning"]["fallbacks"].erase(0); }, "tuning.fallbacks"},
      {"fallback kind", [](json& j) { j["tuning"]["fallbacks"][0]["kind"] = "stop"; },
       "tuning.fallbacks[0].kind"},
      {"fallback no kind", [](json& j) { j["tuning"]["fallbacks"][1].erase("kind"); },
       "tuning.fallbacks[1].kind"},
      {"fallback unknown key", [](json& j) { j["tuning"]["fallbacks"][1]["samples"] = 3; },
       "tuning.fallbacks[1].samples"},
      {"ramp without rate", [](json& j) { j["tuning"]["fallbacks"][0].erase("rate"); },
       "tuning.fallbacks[0].rate"},
      {"ramp rate zero", [](json& j) { j["tuning"]["fallbacks"][0]["rate"] = J("[0.0]"); },
       "tuning.fallbacks[0].rate[0]"},
      {"ramp rate size", [](json& j) { j["tuning"]["fallbacks"][0]["rate"] = J("[1, 1]"); },
       "tuning.fallbacks[0].rate"},
      {"safe value without value", [](json& j) { j["tuning"]["fallbacks"][1].erase("value"); },
       "tuning.fallbacks[1].value"},
      {"safe value size", [](json& j) { j["tuning"]["fallbacks"][1]["value"] = J("[0, 0]"); },
       "tuning.fallbacks[1].value"},
      {"safe value above u_max", [](json& j) { j["tuning"]["fallbacks"][1]["value"] = J("[5]"); },
       "tuning.fallbacks[1].value[0]"},
      {"ramp target below u_min",
       [](json& j) { j["tuning"]["fallbacks"][0]["value"] = J("[-0.5]"); },
       "tuning.fallbacks[0].value[0]"},
      {"value entry type", [](json& j) { j["tuning"]["fallbacks"][1]["value"][0] = "0"; },
       "tuning.fallbacks[1].value[0]"},
      {"hold with a value",
       [](json& j) { j["tuning"]["fallbacks"][1] = J(R"({"kind": "hold", "value": [0]})"); },
       "tuning.fallbacks[1].value"},
      {"safe value with a rate", [](json& j) { j["tuning"]["fallbacks"][1]["rate"] = J("[1]"); },
       "tuning.fallbacks[1].rate"},
      {"solver type", [](json& j) { j["solver"] = json::array(); }, "solver"},
      {"solver unknown key", [](json& j) { j["solver"]["iterations"] = 5; }, "solver.iterations"},
      {"tolerance zero", [](json& j) { j["solver"]["tolerance"] = 0.0; }, "solver.tolerance"},
      {"tolerance negative", [](json& j) { j["solver"]["tolerance"] = -1e-9; }, "solver.tolerance"},
      {"tolerance type", [](json& j) { j["solver"]["tolerance"] = "1e-9"; }, "solver.tolerance"},
      {"max_iterations zero", [](json& j) { j["solver"]["max_iterations"] = 0; },
       "solver.max_iterations"},
      {"max_iterations not integer", [](json& j) { j["solver"]["max_iterations"] = 1.5; },
       "solver.max_iterations"},
      {"box solver name", [](json& j) { j["solver"]["box_solver"] = "qpoases"; },
       "solver.box_solver"},
  };
  for (const auto& c : cases) {
    json j = two_with_everything();
    c.edit(j);
    EXPECT_EQ(field_of(j), c.field) << c.what;
    json f = two_with_everything_float();
    c.edit(f);
    EXPECT_EQ(field_of([&] { (void)dmpc::io::parse_config<float>(f); }), c.field)
        << c.what << " (float)";
  }
  // What only the text can hold: numbers that overflow a double.
  const auto text_with = [](const std::function<void(json&)>& place, const std::string& raw) {
    json j = two_with_everything();
    place(j);
    std::string text = j.dump();
    const auto at = text.find("\"@@\"");
    return text.replace(at, 4, raw);
  };
  EXPECT_EQ(text_field_of(
                text_with([](json& j) { j["tuning"]["bounds"][1]["u_max"][0] = "@@"; }, "1e999")),
            "tuning.bounds[1].u_max[0]");
  EXPECT_EQ(text_field_of(text_with([](json& j) { j["solver"]["tolerance"] = "@@"; }, "1e400")),
            "solver.tolerance");
  // The validators' messages are the library's own.
  try {
    (void)dmpc::io::parse_config(two_with([](json& j) { j["solver"] = {{"tolerance", 0.0}}; }));
    ADD_FAILURE() << "no exception";
  } catch (const dmpc::InvalidArgument& e) {
    EXPECT_STREQ(e.what(), "dmpc: solver.tolerance: must be finite and > 0");
  }
  try {
    json j = two_with_everything();
    j["tuning"]["bounds"][1]["u_min"] = J("[0.8]");
    (void)dmpc::io::parse_config(j);
    ADD_FAILURE() << "no exception";
  } catch (const dmpc::InvalidArgument& e) {
    EXPECT_STREQ(e.what(),
                 "dmpc: tuning.bounds[1].u_min[0]: entry 0 exceeds u_max (inverted bounds)");
  }
}

template <typename Fm, typename Dm>
::testing::AssertionResult CastEqual(const Fm& f, const Dm& d) {
  return Same(f, d.template cast<float>().eval());
}

TEST(ConfigFloat, FloatConfigIsTheDoubleConfigCast) {
  const json j = two_with_everything_float();
  const auto d = dmpc::io::parse_config(j);
  const auto f = dmpc::io::parse_config<float>(j);
  ASSERT_EQ(f.model.subsystems(), 2);
  for (Index i = 0; i < 2; ++i) {
    EXPECT_TRUE(CastEqual(f.model.subsystem(i).A, d.model.subsystem(i).A));
    EXPECT_TRUE(CastEqual(f.model.subsystem(i).C, d.model.subsystem(i).C));
    for (std::size_t k = 0; k < 2; ++k)
      EXPECT_TRUE(CastEqual(f.model.input_matrix(i, k), d.model.input_matrix(i, k)));
  }
  EXPECT_EQ(f.description, d.description);
  // The tuning, every field, cast from the double one.
  dmpc::Tuning<float> cast;
  cast.horizon = d.tuning.horizon;
  for (const auto& w : d.tuning.weights)
    cast.weights.push_back(dmpc::Weights<float>{w.Q.cast<float>(), w.R.cast<float>()});
  for (double b : d.tuning.beta) cast.beta.push_back(static_cast<float>(b));
  cast.interaction = d.tuning.interaction;
  cast.move_penalty = d.tuning.move_penalty;
  cast.terminal_cost = d.tuning.terminal_cost;
  cast.constraint_handling = d.tuning.constraint_handling;
  for (const auto& b : d.tuning.bounds) {
    dmpc::Bounds<float> c;
    c.u_min = b.u_min.cast<float>();
    c.u_max = b.u_max.cast<float>();
    c.du_min = b.du_min.cast<float>();
    c.du_max = b.du_max.cast<float>();
    c.y_min = b.y_min.cast<float>();
    c.y_max = b.y_max.cast<float>();
    c.output_penalty = static_cast<float>(b.output_penalty);
    c.output_penalty_quadratic = static_cast<float>(b.output_penalty_quadratic);
    cast.bounds.push_back(c);
  }
  EXPECT_TRUE(std::isinf(cast.bounds[0].du_min(0)));  // null: -inf in both
  for (const auto& fb : d.tuning.fallbacks) {
    dmpc::InputFallback<float> c;
    c.kind = static_cast<dmpc::InputFallback<float>::Kind>(fb.kind);
    c.value = fb.value.cast<float>();
    c.rate = fb.rate.cast<float>();
    cast.fallbacks.push_back(c);
  }
  expect_same_tuning(f.tuning, cast);
  EXPECT_EQ(f.solver.max_iterations, d.solver.max_iterations);
  EXPECT_EQ(f.solver.tolerance, static_cast<float>(d.solver.tolerance));
  EXPECT_EQ(f.solver.box_solver, d.solver.box_solver);
  // Without a "solver" section the tolerance is float's own default, not double's cast.
  const auto plain = dmpc::io::parse_config<float>(J(kTwo));
  EXPECT_EQ(plain.solver.tolerance, dmpc::SolverOptions<float>{}.tolerance);
  EXPECT_EQ(plain.solver.tolerance, 1e-5f);
  EXPECT_NE(plain.solver.tolerance,
            static_cast<float>(dmpc::io::parse_config(J(kTwo)).solver.tolerance));
  // A continuous model with an estimator section, from a file, in float: ZOH in float.
  json cont = two_with_estimator();
  cont["model"]["time"] = "continuous";
  cont["model"]["sample_time"] = 0.5;
  cont["model"]["subsystems"][0]["A"] = J("[[-1.0, 0.5], [0.0, -0.2]]");
  cont["model"]["subsystems"][1]["A"] = J("[[-0.4]]");
  const std::string path = temp_path("float.json");
  write_file(path, cont.dump());
  const auto fc = dmpc::io::load_config<float>(path);
  std::remove(path.c_str());
  json disc = cont;
  disc["model"]["time"] = "discrete";
  disc.erase("estimator");
  // The continuous matrices read as written, then discretised here (a model read as discrete
  // carries its sample time, so it is rebuilt without one first).
  const auto raw = dmpc::io::parse_config<float>(disc).model;
  std::vector<dmpc::Subsystem<float>> raw_subs;
  for (Index i = 0; i < raw.subsystems(); ++i) raw_subs.push_back(raw.subsystem(i));
  const auto expected = dmpc::discretize_zoh(dmpc::make_model(std::move(raw_subs)), 0.5f);
  EXPECT_EQ(fc.estimators.size(), 2u);
  for (Index i = 0; i < 2; ++i) {
    EXPECT_TRUE(Same(fc.model.subsystem(i).A, expected.subsystem(i).A));
    for (std::size_t k = 0; k < 2; ++k)
      EXPECT_TRUE(Same(fc.model.input_matrix(i, k), expected.input_matrix(i, k)));
  }
}

TEST(ConfigFloat, NumbersThatAreNotFloatsAreNamed) {
  struct Case {
    const char* what;
    std::function<void(json&)> edit;
    const char* field;
  };
  const std::vector<Case> cases = {
      {"bound overflow", [](json& j) { j["tuning"]["bounds"][1]["u_max"][0] = 1e39; },
       "tuning.bounds[1].u_max[0]"},
      {"negative overflow", [](json& j) { j["tuning"]["bounds"][0]["u_min"][0] = -1e300; },
       "tuning.bounds[0].u_min[0]"},
      {"bound underflow", [](json& j) { j["tuning"]["bounds"][0]["du_max"][0] = 1e-300; },
       "tuning.bounds[0].du_max[0]"},
      {"matrix overflow", [](json& j) { j["model"]["subsystems"][0]["A"][0][1] = 4e38; },
       "model.subsystems[0].A[0][1]"},
      {"matrix underflow", [](json& j) { j["model"]["subsystems"][1]["C"][0][0] = 1e-50; },
       "model.subsystems[1].C[0][0]"},
      {"scalar weight", [](json& j) { j["tuning"]["weights"][1]["Q"] = 1e39; },
       "tuning.weights[1].Q"},
      {"beta", [](json& j) { j["tuning"]["beta"][1] = 1e-46; }, "tuning.beta[1]"},
      {"tolerance underflow", [](json& j) { j["solver"]["tolerance"] = 1e-300; },
       "solver.tolerance"},
      {"fallback value", [](json& j) { j["tuning"]["fallbacks"][1]["value"][0] = -1e-300; },
       "tuning.fallbacks[1].value[0]"},
  };
  for (const auto& c : cases) {
    json j = two_with_everything();
    j["tuning"]["bounds"][0]["du_max"] = {0.5};
    j["tuning"]["fallbacks"][1]["value"] = {0.0};
    j["solver"]["tolerance"] = 2e-6;
    EXPECT_EQ(field_of([&] { (void)dmpc::io::parse_config<float>(j); }), "<no exception>");
    c.edit(j);
    EXPECT_EQ(field_of([&] { (void)dmpc::io::parse_config<float>(j); }), c.field) << c.what;
  }
  // The largest float and the smallest nonzero one are floats; just past them is not.
  json edge = two_with_everything();
  edge["tuning"]["bounds"][1]["u_max"] = {3.4028235e38};  // rounds to FLT_MAX
  edge["model"]["subsystems"][1]["C"] = {{1.5e-45}};      // rounds to the smallest subnormal
  edge["solver"]["tolerance"] = 2e-6;
  edge["tuning"]["fallbacks"][1]["value"] = {0.0};
  edge["tuning"]["bounds"][0]["du_max"] = {0.5};
  const auto f = dmpc::io::parse_config<float>(edge);
  EXPECT_EQ(f.tuning.bounds[1].u_max(0), std::numeric_limits<float>::max());
  EXPECT_EQ(f.model.subsystem(1).C(0, 0), std::numeric_limits<float>::denorm_min());
  edge["tuning"]["bounds"][1]["u_max"] = {3.4028236e38};
  EXPECT_EQ(field_of([&] { (void)dmpc::io::parse_config<float>(edge); }),
            "tuning.bounds[1].u_max[0]");
  // The message says what happened.
  try {
    json j = edge;
    j["tuning"]["bounds"][1]["u_max"] = {1e39};
    (void)dmpc::io::parse_config<float>(j);
    ADD_FAILURE() << "no exception";
  } catch (const dmpc::InvalidArgument& e) {
    EXPECT_NE(std::string(e.what()).find("overflows a float"), std::string::npos) << e.what();
  }
}

// Independent of the reader's own view: the bounds read from JSON are the ones the controllers
// enforce. A reference far away drives the unconstrained move beyond u_max; with the bounds
// read from the file, the first input of CMPC and DMPC is u_max (the dual active-set method the
// "solver" section asks for), and CP-DMPC's plan reaches u_max at its last input (the exact
// closed-form clamp).
TEST(ConfigBounds, ControllersEnforceTheBoundsReadFromJson) {
  const json j = two_with([](json& c) {
    c["tuning"]["bounds"] = J(R"([{"u_max": [0.3], "u_min": [null]}, {"u_max": 0.2}])");
    c["solver"] = {{"box_solver", "dual_active_set"}, {"max_iterations", 500}};
  });
  const auto bounded = dmpc::io::parse_config(j);
  const auto free = dmpc::io::parse_config(J(kTwo));
  const dmpc::Vector<double> x0 = dmpc::Vector<double>::Zero(3);
  const dmpc::Vector<double> u0 = dmpc::Vector<double>::Zero(2);
  const Mat reference = Mat::Constant(2, bounded.tuning.horizon.prediction, 10.0);
  const double u_max[2] = {0.3, 0.2};
  for (auto scheme :
       {dmpc::Scheme::Centralized, dmpc::Scheme::Distributed, dmpc::Scheme::PlanningSet}) {
    SCOPED_TRACE(dmpc::to_string(scheme));
    dmpc::Vector<double> u(2);
    const auto open = dmpc::make_controller(free.model, free.tuning, scheme);
    open->reset(x0, u0);
    open->step(x0, reference, u);
    for (Index i = 0; i < 2; ++i) EXPECT_GT(u(i), u_max[i] + 0.1) << "unconstrained " << i;

    dmpc::ControllerOptions<double> options;
    options.solver = bounded.solver;
    const auto c = dmpc::make_controller(bounded.model, bounded.tuning, scheme, options);
    c->reset(x0, u0);
    c->step(x0, reference, u);
    for (Index i = 0; i < 2; ++i) {
      // CP-DMPC plans u(k+l) = u(k-1) + (1 + beta + ... + beta^l) d (eq. 13), so the bound
      // holds at the plan's last input: d = u_max / (1 + beta + beta^2) with Nu = 3.
      const double b = bounded.tuning.beta[static_cast<std::size_t>(i)];
      const double expected = scheme == dmpc::Scheme::PlanningSet ? u_max[i] / (1 + b + b * b)
                                                                  : u_max[i];
      EXPECT_LE(u(i), u_max[i] + 1e-12) << i;
      EXPECT_NEAR(u(i), expected, 1e-9) << i;
    }
    for (const auto& r : c->last_reports()) EXPECT_EQ(r.status, dmpc::StepStatus::Solved);
  }
}

}  // namespace

// Coupling through the states in the format: "A" as an object of blocks keyed like "B"
// (docs/config_format.md, "model"), tuning.state_message, written back exactly.
namespace {

// Three discrete subsystems (2, 1, 1 states; one input each). x_1 acts on subsystem 0 (A_01,
// 2x1); x_0 and x_2 act on subsystem 1 (A_10 1x2, A_12 1x1, keys out of order in the file);
// subsystem 2 has a keyed A with a zero neighbour block only (no coupling: dropped); u_2
// acts on subsystem 1. Numbers that print long (1/3) and a tiny one (1e-300).
const char* const kStateCoupled = R"({
  "model": {
    "time": "discrete",
    "sample_time": 0.5,
    "subsystems": [
      {"A": {"0": [[0.9, 0.1], [0.0, 0.8]], "1": [[0.1], [0.3333333333333333]]},
       "B": {"0": [[0.0], [1.0]]}, "C": [[1.0, 0.0]]},
      {"A": {"2": [[1e-300]], "1": [[0.7]], "0": [[0.05, -0.02]]},
       "B": {"1": [[0.5]], "2": [[0.2]]}, "C": [[2.0]]},
      {"A": {"2": [[0.6]], "0": [[0.0, 0.0]]}, "B": {"2": [[1.0]]}, "C": [[1.0]]}
    ]
  },
  "tuning": {
    "prediction_horizon": 8, "control_horizon": 3,
    "weights": {"Q": 1.0, "R": 0.1},
    "beta": 0.5,
    "state_message": "state_plus_plan"
  }
})";

// The same model built with the core API (make_model), not by the reader.
dmpc::CoupledModel<double> state_coupled_by_hand() {
  std::vector<dmpc::Subsystem<double>> subs(3);
  subs[0].A = mat(2, 2, {0.9, 0.1, 0.0, 0.8});
  subs[0].couplings = {{0, mat(2, 1, {0.0, 1.0})}};
  subs[0].C = mat(1, 2, {1.0, 0.0});
  subs[0].state_couplings = {{1, mat(2, 1, {0.1, 1.0 / 3.0})}};
  subs[1].A = mat(1, 1, {0.7});
  subs[1].couplings = {{1, mat(1, 1, {0.5})}, {2, mat(1, 1, {0.2})}};
  subs[1].C = mat(1, 1, {2.0});
  subs[1].state_couplings = {{0, mat(1, 2, {0.05, -0.02})}, {2, mat(1, 1, {1e-300})}};
  subs[2].A = mat(1, 1, {0.6});
  subs[2].couplings = {{2, mat(1, 1, {1.0})}};
  subs[2].C = mat(1, 1, {1.0});
  return dmpc::make_model(subs, 0.5);
}

json state_coupled_with(const std::function<void(json&)>& edit) {
  json j = json::parse(kStateCoupled);
  edit(j);
  return j;
}

// Every block of two models, bit for bit: A, C, F, every B_ij and A_ij (present or absent
// alike), the sample time and the coupling graph.
template <typename S>
void expect_same_model(const dmpc::CoupledModel<S>& a, const dmpc::CoupledModel<S>& b) {
  ASSERT_EQ(a.subsystems(), b.subsystems());
  EXPECT_EQ(a.state_coupled(), b.state_coupled());
  EXPECT_EQ(a.state_coupling_blocks(), b.state_coupling_blocks());
  EXPECT_EQ(a.total_disturbances(), b.total_disturbances());
  ASSERT_EQ(a.sample_time().has_value(), b.sample_time().has_value());
  if (a.sample_time()) {
    EXPECT_TRUE(same_bits(*a.sample_time(), *b.sample_time()));
  }
  const auto same_matrix = [](const dmpc::Matrix<S>& x, const dmpc::Matrix<S>& y) {
    if (!Same(x, y)) return false;
    for (Index r = 0; r < x.rows(); ++r)
      for (Index c = 0; c < x.cols(); ++c)
        if (!same_bits(x(r, c), y(r, c))) return false;
    return true;
  };
  for (Index i = 0; i < a.subsystems(); ++i) {
    SCOPED_TRACE("subsystem " + std::to_string(i));
    EXPECT_TRUE(same_matrix(a.subsystem(i).A, b.subsystem(i).A));
    EXPECT_TRUE(same_matrix(a.subsystem(i).C, b.subsystem(i).C));
    EXPECT_EQ(a.disturbances(i), b.disturbances(i));
    EXPECT_TRUE(same_matrix(a.subsystem(i).F, b.subsystem(i).F));
    EXPECT_EQ(a.graph().in(i), b.graph().in(i));
    for (Index j = 0; j < a.subsystems(); ++j) {
      SCOPED_TRACE("block " + std::to_string(j));
      const auto* ba = a.input_block(i, j);
      const auto* bb = b.input_block(i, j);
      ASSERT_EQ(ba == nullptr, bb == nullptr);
      if (ba) {
        EXPECT_TRUE(same_matrix(*ba, *bb));
      }
      const auto* sa = a.state_block(i, j);
      const auto* sb = b.state_block(i, j);
      ASSERT_EQ(sa == nullptr, sb == nullptr);
      if (sa) {
        EXPECT_TRUE(same_matrix(*sa, *sb));
      }
    }
  }
}

TEST(ConfigStateCoupling, KeyedAGivesTheModelBuiltWithMakeModel) {
  const auto c = dmpc::io::parse_config(J(kStateCoupled));
  const auto expected = state_coupled_by_hand();
  expect_same_model(c.model, expected);
  // What the file says, entry by entry (not only "equal to make_model").
  ASSERT_TRUE(c.model.state_coupled());
  EXPECT_EQ(c.model.state_coupling_blocks(), 3);  // the zero block of subsystem 2 is dropped
  ASSERT_NE(c.model.state_block(0, 1), nullptr);
  EXPECT_EQ((*c.model.state_block(0, 1))(1, 0), 1.0 / 3.0);
  ASSERT_NE(c.model.state_block(1, 0), nullptr);
  EXPECT_TRUE(Same(*c.model.state_block(1, 0), mat(1, 2, {0.05, -0.02})));
  ASSERT_NE(c.model.state_block(1, 2), nullptr);
  EXPECT_EQ((*c.model.state_block(1, 2))(0, 0), 1e-300);
  EXPECT_EQ(c.model.state_block(2, 0), nullptr);
  EXPECT_EQ(c.model.state_block(0, 2), nullptr);
  EXPECT_TRUE(Same(c.model.subsystem(1).A, mat(1, 1, {0.7})));
  EXPECT_EQ(c.model.graph().in(1), (std::vector<Index>{0, 2}));
  EXPECT_EQ(c.model.graph().in(2), std::vector<Index>{});
  EXPECT_TRUE(Same(Mat(c.model.sparse_A()), Mat(expected.sparse_A())));
  EXPECT_EQ(c.tuning.state_message, dmpc::StateMessage::StatePlusPlan);
  // Optional: the default is the state-plus-plan message.
  const auto d = dmpc::io::parse_config(
      state_coupled_with([](json& j) { j["tuning"].erase("state_message"); }));
  EXPECT_EQ(d.tuning.state_message, dmpc::StateMessage::StatePlusPlan);
  EXPECT_EQ(dmpc::io::parse_config(state_coupled_with([](json& j) {
              j["tuning"]["state_message"] = "trajectory";
            })).tuning.state_message,
            dmpc::StateMessage::Trajectory);
  // A keyed A with the own block alone is the plain matrix: no state coupling.
  const auto own_only = dmpc::io::parse_config(two_with([](json& j) {
    const json a = j["model"]["subsystems"][0]["A"];
    j["model"]["subsystems"][0]["A"] = {{"0", a}};
  }));
  EXPECT_FALSE(own_only.model.state_coupled());
  expect_same_model(own_only.model, two_by_hand());
  // The text reader gives the same model as the document reader.
  expect_same_model(dmpc::io::parse_config_text(kStateCoupled).model, expected);
}

TEST(ConfigStateCoupling, ParseWriteParseIsExact) {
  const auto first = dmpc::io::parse_config(J(kStateCoupled));
  const json written = dmpc::io::config_to_json(first);
  // A is keyed exactly where the model is state-coupled, the own block under the own index.
  const json& subs = written["model"]["subsystems"];
  ASSERT_TRUE(subs[0]["A"].is_object());
  EXPECT_EQ(subs[0]["A"].size(), 2u);
  EXPECT_EQ(subs[0]["A"]["0"], J("[[0.9, 0.1], [0.0, 0.8]]"));
  EXPECT_EQ(subs[0]["A"]["1"], J("[[0.1], [0.3333333333333333]]"));
  ASSERT_TRUE(subs[1]["A"].is_object());
  EXPECT_EQ(subs[1]["A"], J(R"({"0": [[0.05, -0.02]], "1": [[0.7]], "2": [[1e-300]]})"));
  EXPECT_EQ(subs[2]["A"], J("[[0.6]]"));  // its only neighbour block was zero
  EXPECT_EQ(written["tuning"]["state_message"], "state_plus_plan");
  for (const auto& back :
       {dmpc::io::parse_config_text(written.dump()), dmpc::io::parse_config_text(written.dump(2)),
        dmpc::io::parse_config(written)}) {
    expect_same_model(back.model, first.model);
    expect_same_tuning(back.tuning, first.tuning);
    EXPECT_EQ(back.tuning.state_message, dmpc::StateMessage::StatePlusPlan);
  }
  EXPECT_EQ(dmpc::io::config_to_json(dmpc::io::parse_config(written)), written);
  // The model-and-tuning writer does the same.
  const json plain = dmpc::io::config_to_json(first.model, first.tuning);
  EXPECT_EQ(plain["model"], written["model"]);
  expect_same_model(dmpc::io::parse_config(plain).model, first.model);
  // A state-coupled model writes the state message even when it is the default ...
  const auto traj = dmpc::io::parse_config(
      state_coupled_with([](json& j) { j["tuning"].erase("state_message"); }));
  const json traj_written = dmpc::io::config_to_json(traj);
  EXPECT_EQ(traj_written["tuning"]["state_message"], "state_plus_plan");
  EXPECT_EQ(dmpc::io::parse_config(traj_written).tuning.state_message,
            dmpc::StateMessage::StatePlusPlan);
  // ... an input-coupled one only when it is not (so the files written before are unchanged),
  // and its A stays a plain matrix.
  const auto two = dmpc::io::parse_config(J(kTwo));
  const json two_written = dmpc::io::config_to_json(two);
  EXPECT_EQ(two_written["tuning"].count("state_message"), 0u);
  EXPECT_EQ(dmpc::io::tuning_to_json(two.tuning).count("state_message"), 0u);
  for (const auto& s : two_written["model"]["subsystems"]) EXPECT_TRUE(s["A"].is_array());
  auto two_spp = two;
  two_spp.tuning.state_message = dmpc::StateMessage::Trajectory;  // not the default
  EXPECT_EQ(dmpc::io::tuning_to_json(two_spp.tuning)["state_message"], "trajectory");
  EXPECT_EQ(dmpc::io::parse_config(dmpc::io::config_to_json(two_spp)).tuning.state_message,
            dmpc::StateMessage::Trajectory);
  // The tuning written alone, under the state-coupled model.
  const auto t_back = dmpc::io::parse_config(
      state_coupled_with([&](json& j) { j["tuning"] = dmpc::io::tuning_to_json(first.tuning); }));
  expect_same_tuning(t_back.tuning, first.tuning);
  EXPECT_EQ(t_back.tuning.state_message, dmpc::StateMessage::StatePlusPlan);
}

TEST(ConfigStateCoupling, FloatReaderAndWriter) {
  // 1e-300 is not a float: named at its path, inside the block.
  EXPECT_EQ(field_of([] { (void)dmpc::io::parse_config<float>(J(kStateCoupled)); }),
            "model.subsystems[1].A.2[0][0]");
  const json j =
      state_coupled_with([](json& c) { c["model"]["subsystems"][1]["A"]["2"] = J("[[1e-30]]"); });
  const auto d = dmpc::io::parse_config(j);
  const auto f = dmpc::io::parse_config<float>(j);
  // The double model cast element-wise (the core's cast, its blocks and graph included).
  expect_same_model(f.model, d.model.cast<float>());
  ASSERT_NE(f.model.state_block(1, 2), nullptr);
  EXPECT_EQ((*f.model.state_block(1, 2))(0, 0), 1e-30f);
  EXPECT_EQ((*f.model.state_block(0, 1))(1, 0), static_cast<float>(1.0 / 3.0));
  EXPECT_EQ(f.tuning.state_message, dmpc::StateMessage::StatePlusPlan);
  // Written and read back in float: the same bits.
  const json written = dmpc::io::config_to_json(f);
  EXPECT_TRUE(written["model"]["subsystems"][1]["A"].is_object());
  const auto back = dmpc::io::parse_config_text<float>(written.dump());
  expect_same_model(back.model, f.model);
  EXPECT_EQ(back.tuning.state_message, dmpc::StateMessage::StatePlusPlan);
}

// The continuous-time state-coupled configuration of the tests below (kStateCoupled with
// continuous own blocks) and the same blocks built with the core API.
json continuous_state_coupled(const std::function<void(json&)>& more = {}) {
  return state_coupled_with([&](json& j) {
    j["model"]["time"] = "continuous";
    j["model"]["subsystems"][0]["A"]["0"] = J("[[-1.0, 0.5], [0.0, -0.2]]");
    j["model"]["subsystems"][1]["A"]["1"] = J("[[-0.4]]");
    j["model"]["subsystems"][1]["A"]["2"] = J("[[0.3]]");
    j["model"]["subsystems"][2]["A"]["2"] = J("[[-0.6]]");
    if (more) more(j);
  });
}

std::vector<dmpc::Subsystem<double>> continuous_state_coupled_subsystems() {
  std::vector<dmpc::Subsystem<double>> subs(3);
  subs[0].A = mat(2, 2, {-1.0, 0.5, 0.0, -0.2});
  subs[0].couplings = {{0, mat(2, 1, {0.0, 1.0})}};
  subs[0].C = mat(1, 2, {1.0, 0.0});
  subs[0].state_couplings = {{1, mat(2, 1, {0.1, 1.0 / 3.0})}};
  subs[1].A = mat(1, 1, {-0.4});
  subs[1].couplings = {{1, mat(1, 1, {0.5})}, {2, mat(1, 1, {0.2})}};
  subs[1].C = mat(1, 1, {2.0});
  subs[1].state_couplings = {{0, mat(1, 2, {0.05, -0.02})}, {2, mat(1, 1, {0.3})}};
  subs[2].A = mat(1, 1, {-0.6});
  subs[2].couplings = {{2, mat(1, 1, {1.0})}};
  subs[2].C = mat(1, 1, {1.0});
  return subs;
}

TEST(ConfigStateCoupling, ContinuousModelIsDiscretisedWithTheNeighbourPattern) {
  json cont = continuous_state_coupled();
  const auto c = dmpc::io::parse_config(cont);
  // The same continuous blocks built with the core API, discretised with the default options
  // (ZohPattern::Neighbours).
  const auto subs = continuous_state_coupled_subsystems();
  const auto expected = dmpc::discretize_zoh(dmpc::make_model(subs), 0.5);
  EXPECT_EQ(c.time, dmpc::io::TimeDomain::Continuous);
  ASSERT_TRUE(c.model.state_coupled());
  expect_same_model(c.model, expected);
  // Neighbour pattern: no block for a pair the continuous model does not couple (0 <- 2).
  EXPECT_EQ(c.model.state_block(0, 2), nullptr);
  EXPECT_EQ(c.model.input_block(0, 2), nullptr);
  EXPECT_NE(c.model.state_block(1, 2), nullptr);
  // Written as the discrete model: keyed A, read back the same.
  const json written = dmpc::io::config_to_json(c);
  EXPECT_EQ(written["model"]["time"], "discrete");
  expect_same_model(dmpc::io::parse_config(written).model, c.model);
  // A discretisation that overflows names the subsystem's A (its blocks are the ZOH's own).
  json big = cont;
  big["model"]["subsystems"][0]["A"]["0"] = J("[[2000.0, 0.0], [0.0, -0.2]]");
  try {
    (void)dmpc::io::parse_config(big);
    ADD_FAILURE() << "no exception";
  } catch (const dmpc::InvalidArgument& e) {
    EXPECT_EQ(e.field(), "model.subsystems[0].A");
    EXPECT_NE(std::string(e.what()).find("(after ZOH discretisation)"), std::string::npos)
        << e.what();
  }
}

TEST(ConfigStateCoupling, BadBlocksAreNamedByTheirJsonPath) {
  struct Case {
    const char* what;
    std::function<void(json&)> edit;
    const char* field;
  };
  const auto sub = [](json& j, int i) -> json& { return j["model"]["subsystems"][i]; };
  const std::vector<Case> cases = {
      {"neighbour block of the wrong width (A_10 is 1x2)",
       [&](json& j) { sub(j, 1)["A"]["0"] = J("[[0.05]]"); }, "model.subsystems[1].A.0"},
      {"the second neighbour block of the wrong size (A_12 is 1x1)",
       [&](json& j) { sub(j, 1)["A"]["2"] = J("[[0.1, 0.2]]"); }, "model.subsystems[1].A.2"},
      {"neighbour block of the wrong height (A_01 is 2x1)",
       [&](json& j) { sub(j, 0)["A"]["1"] = J("[[0.1]]"); }, "model.subsystems[0].A.1"},
      {"a zero block must still have its size",
       [&](json& j) { sub(j, 2)["A"]["0"] = J("[[0.0]]"); }, "model.subsystems[2].A.0"},
      {"own block not square, keyed form",
       [&](json& j) { sub(j, 0)["A"]["0"] = J("[[0.9, 0.1]]"); }, "model.subsystems[0].A.0"},
      {"key not a subsystem", [&](json& j) { sub(j, 1)["A"]["3"] = J("[[0.1]]"); },
       "model.subsystems[1].A.3"},
      {"key not canonical", [&](json& j) { sub(j, 1)["A"]["01"] = J("[[0.1]]"); },
       "model.subsystems[1].A.01"},
      {"key not a number", [&](json& j) { sub(j, 1)["A"]["x"] = J("[[0.1]]"); },
       "model.subsystems[1].A.x"},
      {"negative key", [&](json& j) { sub(j, 1)["A"]["-1"] = J("[[0.1]]"); },
       "model.subsystems[1].A.-1"},
      {"missing own block", [&](json& j) { sub(j, 1)["A"].erase("1"); }, "model.subsystems[1].A.1"},
      {"empty object: the own block is missing", [&](json& j) { sub(j, 0)["A"] = json::object(); },
       "model.subsystems[0].A.0"},
      {"entry not a number", [&](json& j) { sub(j, 0)["A"]["1"][1][0] = "0.3"; },
       "model.subsystems[0].A.1[1][0]"},
      {"ragged block", [&](json& j) { sub(j, 1)["A"]["0"] = J("[[0.05, -0.02], [1.0]]"); },
       "model.subsystems[1].A.0[1]"},
      {"block not a matrix", [&](json& j) { sub(j, 1)["A"]["0"] = 0.05; },
       "model.subsystems[1].A.0"},
      {"A neither matrix nor object", [&](json& j) { sub(j, 1)["A"] = "0.7"; },
       "model.subsystems[1].A"},
      {"B still named next to a keyed A", [&](json& j) { sub(j, 1)["B"]["2"] = J("[[0.2, 0.1]]"); },
       "model.subsystems[1].B.2"},
      {"B's own input still required", [&](json& j) { sub(j, 1)["B"].erase("1"); },
       "model.subsystems[1].B.1"},
      {"unknown state message", [](json& j) { j["tuning"]["state_message"] = "trajectories"; },
       "tuning.state_message"},
      {"state message not a string", [](json& j) { j["tuning"]["state_message"] = 1; },
       "tuning.state_message"},
  };
  for (const auto& c : cases) {
    SCOPED_TRACE(c.what);
    EXPECT_EQ(field_of(state_coupled_with(c.edit)), c.field);
    // The float reader names the same node (on the file without its one non-float, 1e-300).
    json f =
        state_coupled_with([](json& j) { j["model"]["subsystems"][1]["A"]["2"] = J("[[1e-30]]"); });
    c.edit(f);
    EXPECT_EQ(field_of([&] { (void)dmpc::io::parse_config<float>(f); }), c.field);
  }
  // The unknown state message in an input-coupled configuration too.
  EXPECT_EQ(field_of(two_with([](json& j) { j["tuning"]["state_message"] = "plan"; })),
            "tuning.state_message");
  // A missing own block is reported as missing, not as a size error.
  try {
    (void)dmpc::io::parse_config(state_coupled_with([&](json& j) { sub(j, 1)["A"].erase("1"); }));
    ADD_FAILURE() << "no exception";
  } catch (const dmpc::InvalidArgument& e) {
    EXPECT_EQ(std::string(e.what()).rfind("dmpc: model.subsystems[1].A.1: is missing", 0), 0u)
        << e.what();
  }
  // The core's reason survives the path rewrite.
  try {
    (void)dmpc::io::parse_config(
        state_coupled_with([&](json& j) { sub(j, 1)["A"]["2"] = J("[[0.1, 0.2]]"); }));
    ADD_FAILURE() << "no exception";
  } catch (const dmpc::InvalidArgument& e) {
    EXPECT_NE(std::string(e.what()).find("1x2"), std::string::npos) << e.what();
  }
  // The own key (or any key) twice in the text: a duplicate key, named (a parsed document has
  // kept one of them and cannot tell).
  std::string text = kStateCoupled;
  const std::string own = R"("1": [[0.7]],)";
  const auto at = text.find(own);
  ASSERT_NE(at, std::string::npos);
  EXPECT_EQ(text_field_of(std::string(text).insert(at, own)), "model.subsystems[1].A.1");
  const std::string neighbour = R"("0": [[0.05, -0.02]])";
  const auto at2 = text.find(neighbour);
  ASSERT_NE(at2, std::string::npos);
  EXPECT_EQ(text_field_of(std::string(text).insert(at2, neighbour + ", ")),
            "model.subsystems[1].A.0");
  // The unchanged text reads (the edits above are what fail).
  EXPECT_EQ(text_field_of(text), "<no exception>");
}

}  // namespace

// Measured disturbances in the format: an optional "F" per subsystem (docs/config_format.md,
// "model"), written only where a subsystem has one, discretised with a continuous model.
namespace {

// kTwo with a measured disturbance on subsystem 0 only: F_0 is 2x2 (n_w,0 = 2), with a number
// that prints long (1/3) and a tiny one (-1e-300); subsystem 1 has none.
json disturbed_with(const std::function<void(json&)>& edit = {}) {
  json j = json::parse(kTwo);
  j["model"]["subsystems"][0]["F"] = J("[[0.5, 0.3333333333333333], [-1e-300, 2.0]]");
  if (edit) edit(j);
  return j;
}

// The same with -1e-30 for -1e-300 (a float), for the float reader.
json float_disturbed_with(const std::function<void(json&)>& edit = {}) {
  json j = disturbed_with();
  j["model"]["subsystems"][0]["F"][1][0] = -1e-30;
  if (edit) edit(j);
  return j;
}

// The model of disturbed_with() built with the core API (make_model), not by the reader.
dmpc::CoupledModel<double> disturbed_by_hand() {
  std::vector<dmpc::Subsystem<double>> subs(2);
  subs[0].A = mat(2, 2, {0.9, 0.1, 0.0, 0.8});
  subs[0].B = {mat(2, 1, {0.0, 1.0}), mat(2, 1, {0.2, 0.0})};
  subs[0].C = mat(1, 2, {1.0, 0.0});
  subs[0].F = mat(2, 2, {0.5, 1.0 / 3.0, -1e-300, 2.0});
  subs[1].A = mat(1, 1, {0.7});
  subs[1].B = {Mat(), mat(1, 1, {0.5})};
  subs[1].C = mat(1, 1, {2.0});
  return dmpc::make_model(subs, 5.0);
}

TEST(ConfigDisturbance, FGivesTheModelBuiltWithMakeModel) {
  const auto c = dmpc::io::parse_config(disturbed_with());
  const auto expected = disturbed_by_hand();
  expect_same_model(c.model, expected);
  // What the file says, entry by entry (not only "equal to make_model").
  ASSERT_TRUE(c.model.has_disturbances());
  EXPECT_EQ(c.model.total_disturbances(), 2);
  EXPECT_EQ(c.model.disturbances(0), 2);
  EXPECT_EQ(c.model.disturbances(1), 0);
  const Mat& F0 = c.model.subsystem(0).F;
  ASSERT_EQ(F0.rows(), 2);
  ASSERT_EQ(F0.cols(), 2);
  EXPECT_EQ(F0(0, 0), 0.5);
  EXPECT_EQ(F0(0, 1), 1.0 / 3.0);
  EXPECT_EQ(F0(1, 0), -1e-300);
  EXPECT_EQ(F0(1, 1), 2.0);
  EXPECT_EQ(c.model.subsystem(1).F.cols(), 0);
  EXPECT_TRUE(Same(Mat(c.model.sparse_F()), mat(3, 2, {0.5, 1.0 / 3.0, -1e-300, 2.0, 0.0, 0.0})));
  // F changes neither A, B, C nor the coupling graph.
  expect_same_model(dmpc::io::parse_config(disturbed_with([](json& j) {
                      j["model"]["subsystems"][0].erase("F");
                    })).model,
                    two_by_hand());
  EXPECT_FALSE(dmpc::io::parse_config(J(kTwo)).model.has_disturbances());
  // On subsystem 1 only: its w is the first (and only) entry of the stacked w.
  const auto one = dmpc::io::parse_config(
      two_with([](json& j) { j["model"]["subsystems"][1]["F"] = J("[[0.25, -4.0]]"); }));
  EXPECT_EQ(one.model.disturbances(0), 0);
  EXPECT_EQ(one.model.disturbances(1), 2);
  EXPECT_EQ(one.model.disturbance_offset(1), 0);
  EXPECT_TRUE(Same(one.model.subsystem(1).F, mat(1, 2, {0.25, -4.0})));
  EXPECT_TRUE(Same(Mat(one.model.sparse_F()), mat(3, 2, {0.0, 0.0, 0.0, 0.0, 0.25, -4.0})));
  // The text reader gives the same model as the document reader.
  expect_same_model(dmpc::io::parse_config_text(disturbed_with().dump()).model, expected);
}

TEST(ConfigDisturbance, ControllersOfTheConfigNeedTheDisturbanceAndCertifyAsWithout) {
  const auto c = dmpc::io::parse_config(disturbed_with());
  const auto plain = dmpc::io::parse_config(J(kTwo));
  for (const auto scheme :
       {dmpc::Scheme::Centralized, dmpc::Scheme::Distributed, dmpc::Scheme::PlanningSet}) {
    SCOPED_TRACE(dmpc::to_string(scheme));
    const auto controller = dmpc::make_controller(c.model, c.tuning, scheme);
    ASSERT_EQ(controller->model().total_disturbances(), 2);
    controller->reset(dmpc::Vector<double>::Zero(3), dmpc::Vector<double>::Zero(2));
    const dmpc::Vector<double> x = dmpc::Vector<double>::Zero(3);
    const Mat r = Mat::Ones(2, 8);
    dmpc::Vector<double> u(2);
    // The step without the disturbance refuses this model by name ...
    EXPECT_EQ(field_of([&] { controller->step(x, r, u); }), "disturbance");
    // ... the step with the measurement (n_w x 1) or a forecast (n_w x Np) works.
    controller->step(x, r, Mat::Ones(2, 1), u);
    EXPECT_TRUE(u.allFinite());
    controller->step(x, r, Mat::Ones(2, 8), u);
    EXPECT_TRUE(u.allFinite());
    EXPECT_EQ(field_of([&] { controller->step(x, r, Mat::Ones(1, 1), u); }), "disturbance");
    // The certificate does not depend on w: the one of the same model without F.
    const auto with = dmpc::check_stability(*controller);
    const auto without =
        dmpc::check_stability(*dmpc::make_controller(plain.model, plain.tuning, scheme));
    EXPECT_EQ(with.dimension, without.dimension);
    EXPECT_NEAR(with.spectral_radius, without.spectral_radius, 1e-12);
  }
}

TEST(ConfigDisturbance, ParseWriteParseIsExact) {
  const auto first = dmpc::io::parse_config(disturbed_with());
  const json written = dmpc::io::config_to_json(first);
  // F exactly where a subsystem has one, as the file wrote it.
  const json& subs = written["model"]["subsystems"];
  ASSERT_EQ(subs[0].count("F"), 1u);
  EXPECT_EQ(subs[0]["F"], J("[[0.5, 0.3333333333333333], [-1e-300, 2.0]]"));
  EXPECT_EQ(subs[1].count("F"), 0u);
  for (const auto& back :
       {dmpc::io::parse_config_text(written.dump()), dmpc::io::parse_config_text(written.dump(2)),
        dmpc::io::parse_config(written)}) {
    expect_same_model(back.model, first.model);
    expect_same_tuning(back.tuning, first.tuning);
  }
  EXPECT_EQ(dmpc::io::config_to_json(dmpc::io::parse_config(written)), written);
  // The model-and-tuning writer does the same.
  const json plain = dmpc::io::config_to_json(first.model, first.tuning);
  EXPECT_EQ(plain["model"], written["model"]);
  expect_same_model(dmpc::io::parse_config(plain).model, first.model);
  // Without F the written file is the one written before F existed: no "F" key anywhere, and
  // the same text as the configuration with F taken out of the model.
  const auto two = dmpc::io::parse_config(J(kTwo));
  const json two_written = dmpc::io::config_to_json(two);
  for (const auto& s : two_written["model"]["subsystems"]) EXPECT_EQ(s.count("F"), 0u);
  json stripped = written;
  stripped["model"]["subsystems"][0].erase("F");
  EXPECT_EQ(two_written.dump(), stripped.dump());
  // The tool's model summary names the disturbances only for a model that has them.
  EXPECT_EQ(dmpc::io::model_summary_to_json(first)["disturbances"], J("[2, 0]"));
  EXPECT_EQ(dmpc::io::model_summary_to_json(two).count("disturbances"), 0u);
}

TEST(ConfigDisturbance, FloatReaderAndWriter) {
  // -1e-300 is not a float: named at its path, inside F.
  EXPECT_EQ(field_of([] { (void)dmpc::io::parse_config<float>(disturbed_with()); }),
            "model.subsystems[0].F[1][0]");
  EXPECT_EQ(field_of([] {
              (void)dmpc::io::parse_config<float>(float_disturbed_with(
                  [](json& j) { j["model"]["subsystems"][0]["F"][0][1] = 1e39; }));
            }),
            "model.subsystems[0].F[0][1]");
  const json j = float_disturbed_with();
  const auto d = dmpc::io::parse_config(j);
  const auto f = dmpc::io::parse_config<float>(j);
  // The double model cast element-wise (the core's cast, F included).
  expect_same_model(f.model, d.model.cast<float>());
  ASSERT_EQ(f.model.disturbances(0), 2);
  EXPECT_EQ(f.model.disturbances(1), 0);
  EXPECT_EQ(f.model.subsystem(0).F(1, 0), -1e-30f);
  EXPECT_EQ(f.model.subsystem(0).F(0, 1), static_cast<float>(1.0 / 3.0));
  // Written and read back in float: the same bits.
  const json written = dmpc::io::config_to_json(f);
  EXPECT_EQ(written["model"]["subsystems"][0]["F"][0][1],
            static_cast<double>(static_cast<float>(1.0 / 3.0)));
  EXPECT_EQ(written["model"]["subsystems"][1].count("F"), 0u);
  const auto back = dmpc::io::parse_config_text<float>(written.dump());
  expect_same_model(back.model, f.model);
  EXPECT_EQ(dmpc::io::config_to_json(back), written);
}

TEST(ConfigDisturbance, ContinuousModelDiscretisesF) {
  json cont = two_with([](json& j) {
    j["model"]["time"] = "continuous";
    j["model"]["subsystems"][0]["A"] = J("[[-1.0, 0.5], [0.0, -0.2]]");
    j["model"]["subsystems"][0]["F"] = J("[[1.0], [0.5]]");
    j["model"]["subsystems"][1]["A"] = J("[[-0.4]]");
    j["model"]["subsystems"][1]["F"] = J("[[0.25, -1.0]]");
  });
  const auto c = dmpc::io::parse_config(cont);
  // The same continuous matrices built with the core API, discretised by the core.
  std::vector<dmpc::Subsystem<double>> subs(2);
  subs[0].A = mat(2, 2, {-1.0, 0.5, 0.0, -0.2});
  subs[0].B = {mat(2, 1, {0.0, 1.0}), mat(2, 1, {0.2, 0.0})};
  subs[0].C = mat(1, 2, {1.0, 0.0});
  subs[0].F = mat(2, 1, {1.0, 0.5});
  subs[1].A = mat(1, 1, {-0.4});
  subs[1].B = {Mat(), mat(1, 1, {0.5})};
  subs[1].C = mat(1, 1, {2.0});
  subs[1].F = mat(1, 2, {0.25, -1.0});
  const auto expected = dmpc::discretize_zoh(dmpc::make_model(subs), 5.0);
  EXPECT_EQ(c.time, dmpc::io::TimeDomain::Continuous);
  expect_same_model(c.model, expected);
  // Not the continuous F: held over the sample, F_d = int_0^Ts exp(a t) dt F_c for the scalar
  // subsystem 1, (exp(a Ts) - 1) / a F_c.
  const double gain = (std::exp(-0.4 * 5.0) - 1.0) / -0.4;
  ASSERT_EQ(c.model.disturbances(1), 2);
  EXPECT_NEAR(c.model.subsystem(1).F(0, 0), gain * 0.25, 1e-14);
  EXPECT_NEAR(c.model.subsystem(1).F(0, 1), gain * -1.0, 1e-14);
  ASSERT_EQ(c.model.disturbances(0), 1);
  EXPECT_NE(c.model.subsystem(0).F(0, 0), 1.0);
  // Written as the discrete model, F included, and read back the same.
  const json written = dmpc::io::config_to_json(c);
  EXPECT_EQ(written["model"]["time"], "discrete");
  EXPECT_EQ(written["model"]["subsystems"][1]["F"][0][0], c.model.subsystem(1).F(0, 0));
  expect_same_model(dmpc::io::parse_config(written).model, c.model);
  // In float, discretised in float: the core's float ZOH of the float model.
  const auto cf = dmpc::io::parse_config<float>(cont);
  std::vector<dmpc::Subsystem<float>> fsubs;
  for (const auto& s : subs) fsubs.push_back(s.cast<float>());
  expect_same_model(cf.model, dmpc::discretize_zoh(dmpc::make_model(fsubs), 5.0f));
}

TEST(ConfigDisturbance, StateCoupledContinuousModelDiscretisesF) {
  json cont =
      continuous_state_coupled([](json& j) { j["model"]["subsystems"][1]["F"] = J("[[0.7]]"); });
  const auto c = dmpc::io::parse_config(cont);
  auto subs = continuous_state_coupled_subsystems();
  subs[1].F = mat(1, 1, {0.7});
  const auto expected = dmpc::discretize_zoh(dmpc::make_model(subs), 0.5);
  expect_same_model(c.model, expected);
  ASSERT_EQ(c.model.disturbances(1), 1);
  EXPECT_NE(c.model.subsystem(1).F(0, 0), 0.7);
  // The writer keys A and writes F; read back the same.
  const json written = dmpc::io::config_to_json(c);
  EXPECT_TRUE(written["model"]["subsystems"][1]["A"].is_object());
  EXPECT_EQ(written["model"]["subsystems"][1].count("F"), 1u);
  EXPECT_EQ(written["model"]["subsystems"][0].count("F"), 0u);
  expect_same_model(dmpc::io::parse_config(written).model, c.model);
}

TEST(ConfigDisturbance, BadFIsNamedByItsJsonPath) {
  struct Case {
    const char* what;
    std::function<void(json&)> edit;
    const char* field;
  };
  const auto F = [](json& j, int i) -> json& { return j["model"]["subsystems"][i]["F"]; };
  const std::vector<Case> cases = {
      {"one row for two states", [&](json& j) { F(j, 0) = J("[[0.5, 0.3]]"); },
       "model.subsystems[0].F"},
      {"three rows for two states", [&](json& j) { F(j, 0) = J("[[0.5], [0.3], [1.0]]"); },
       "model.subsystems[0].F"},
      {"two rows for one state, subsystem 1", [&](json& j) { F(j, 1) = J("[[1.0], [2.0]]"); },
       "model.subsystems[1].F"},
      {"entry a numeric string",
       [&](json& j) {
         F(j, 0)[0][0] = "0.5";
       },
       "model.subsystems[0].F[0][0]"},
      {"entry the string nan",
       [&](json& j) {
         F(j, 0)[1][1] = "nan";
       },
       "model.subsystems[0].F[1][1]"},
      {"entry null",
       [&](json& j) {
         F(j, 0)[0][1] = nullptr;
       },
       "model.subsystems[0].F[0][1]"},
      {"entry a boolean",
       [&](json& j) {
         F(j, 0)[1][0] = true;
       },
       "model.subsystems[0].F[1][0]"},
      {"entry NaN (a document built in code)",
       [&](json& j) {
         F(j, 0)[0][0] = std::numeric_limits<double>::quiet_NaN();
       },
       "model.subsystems[0].F[0][0]"},
      {"entry Inf (a document built in code)",
       [&](json& j) {
         F(j, 0)[1][1] = std::numeric_limits<double>::infinity();
       },
       "model.subsystems[0].F[1][1]"},
      {"F the string nan", [&](json& j) { F(j, 0) = "nan"; }, "model.subsystems[0].F"},
      {"F a number", [&](json& j) { F(j, 0) = 0.5; }, "model.subsystems[0].F"},
      {"F null", [&](json& j) { F(j, 0) = nullptr; }, "model.subsystems[0].F"},
      {"F keyed like B", [&](json& j) { F(j, 0) = J(R"({"0": [[1.0], [0.0]]})"); },
       "model.subsystems[0].F"},
      {"F empty", [&](json& j) { F(j, 0) = json::array(); }, "model.subsystems[0].F"},
      {"F with an empty row", [&](json& j) { F(j, 0) = J("[[], []]"); },
       "model.subsystems[0].F[0]"},
      {"F ragged", [&](json& j) { F(j, 0) = J("[[0.5, 0.3], [1.0]]"); },
       "model.subsystems[0].F[1]"},
      {"F a row not an array", [&](json& j) { F(j, 0) = J("[[0.5, 0.3], 1.0]"); },
       "model.subsystems[0].F[1]"},
      {"key misspelt", [](json& j) { j["model"]["subsystems"][0]["f"] = J("[[1.0], [0.0]]"); },
       "model.subsystems[0].f"},
  };
  for (const auto& c : cases) {
    SCOPED_TRACE(c.what);
    EXPECT_EQ(field_of(disturbed_with(c.edit)), c.field);
    EXPECT_EQ(field_of([&] { (void)dmpc::io::parse_config<float>(float_disturbed_with(c.edit)); }),
              c.field);
  }
  // The unchanged files read (the edits above are what fail).
  EXPECT_EQ(field_of(disturbed_with()), "<no exception>");
  EXPECT_EQ(field_of([] { (void)dmpc::io::parse_config<float>(float_disturbed_with()); }),
            "<no exception>");
  // The core's reason survives the path rewrite.
  try {
    (void)dmpc::io::parse_config(disturbed_with([&](json& j) { F(j, 0) = J("[[0.5, 0.3]]"); }));
    ADD_FAILURE() << "no exception";
  } catch (const dmpc::InvalidArgument& e) {
    EXPECT_EQ(std::string(e.what()).rfind("dmpc: model.subsystems[0].F: has size 1x2", 0), 0u)
        << e.what();
  }
  // In the text: a number that overflows a double, F twice (a duplicate key).
  std::string text =
      disturbed_with([](json& j) { j["model"]["subsystems"][0]["F"][1][0] = "@@"; }).dump();
  text.replace(text.find("\"@@\""), 4, "1e999");
  EXPECT_EQ(text_field_of(text), "model.subsystems[0].F[1][0]");
  std::string twice = disturbed_with().dump();
  const std::string f_key = R"("F":)";
  const auto at = twice.find(f_key);
  ASSERT_NE(at, std::string::npos);
  EXPECT_EQ(text_field_of(twice.insert(at, R"("F": [[1.0], [0.0]],)")), "model.subsystems[0].F");
}

}  // namespace
