// JSON configuration reader and stability report writer (docs/config_format.md).
//
// Two layers of checks: this file checks the JSON structure (objects, keys, types, rows) and
// names the exact JSON node; the core factories (make_model, discretize_zoh, validate, which
// uses Horizon::make and Weights::make) check the meaning, and their field names are mapped
// onto the JSON paths here, so there is one source of truth for what a valid model is.
#include <dmpc/io/config.hpp>

#include <dmpc/model/discretize.hpp>

#include <algorithm>
#include <cmath>
#include <cstdint>
#include <filesystem>
#include <fstream>
#include <initializer_list>
#include <iterator>
#include <limits>
#include <set>
#include <type_traits>
#include <utility>
#include <vector>

namespace dmpc::io {

const char* to_string(TimeDomain t) {
  return t == TimeDomain::Continuous ? "continuous" : "discrete";
}

namespace {

using json = nlohmann::json;

std::string key_path(const std::string& parent, const std::string& key) {
  return parent.empty() ? key : parent + "." + key;
}

std::string index_path(const std::string& parent, std::size_t i) {
  return parent + "[" + std::to_string(i) + "]";
}

[[noreturn]] void fail(const std::string& path, const std::string& problem) {
  throw InvalidArgument(path, problem);
}

std::string type_of(const json& j) { return j.is_number() ? "number" : std::string(j.type_name()); }

// The problem text of a core exception, without its "dmpc: field: " prefix.
std::string problem_of(const InvalidArgument& e) {
  const std::string prefix = "dmpc: " + e.field() + ": ";
  const std::string what = e.what();
  return what.compare(0, prefix.size(), prefix) == 0 ? what.substr(prefix.size()) : what;
}

// nlohmann messages start with "[json.exception.<kind>.<id>] "; the rest is what a user needs.
std::string parser_message(const json::exception& e) {
  const std::string what = e.what();
  const auto end = what.find("] ");
  return (what.rfind("[json.exception.", 0) == 0 && end != std::string::npos) ? what.substr(end + 2)
                                                                              : what;
}

// Checks that `j` is an object whose keys are all in `allowed` (a typo must not be ignored).
// The document itself has the empty path: its keys are named bare, and it is called "config".
void require_object(const json& j, const std::string& path,
                    std::initializer_list<const char*> allowed) {
  if (!j.is_object())
    fail(path.empty() ? "config" : path, "must be a JSON object, is " + type_of(j));
  for (const auto& item : j.items()) {
    bool known = false;
    for (const char* a : allowed) known = known || item.key() == a;
    if (!known) {
      std::string list;
      for (const char* a : allowed) list += (list.empty() ? "" : ", ") + std::string(a);
      fail(key_path(path, item.key()), "unknown key (allowed here: " + list + ")");
    }
  }
}

const json& member(const json& object, const std::string& path, const char* key) {
  const auto it = object.find(key);
  if (it == object.end()) fail(key_path(path, key), "is missing");
  return *it;
}

const json* optional_member(const json& object, const char* key) {
  const auto it = object.find(key);
  return it == object.end() ? nullptr : &*it;
}

// A JSON number as a Scalar. For float, the double the parser read is rounded to the nearest
// float; a number that overflows a float, or a nonzero one that rounds to 0, is an error.
template <typename Scalar>
Scalar narrow(double v, const std::string& path) {
  if constexpr (std::is_same<Scalar, double>::value) {
    (void)path;
    return v;
  } else {
    // 0x1.ffffffp+127 is the midpoint between FLT_MAX and the next power of two: from it on,
    // round-to-nearest gives inf (checked before the cast, which would be undefined there).
    if (std::abs(v) >= 0x1.ffffffp+127)
      fail(path, json(v).dump() + " overflows a float (largest " +
                     json(double(std::numeric_limits<float>::max())).dump() + ")");
    const auto f = static_cast<Scalar>(v);
    if (f == Scalar(0) && v != 0)
      fail(path, json(v).dump() + " underflows a float to 0 (smallest nonzero " +
                     json(double(std::numeric_limits<float>::denorm_min())).dump() + ")");
    return f;
  }
}

template <typename Scalar = double>
Scalar read_number(const json& j, const std::string& path) {
  // Strings such as "nan" or "1.0" are rejected here: only JSON numbers are numbers.
  if (!j.is_number()) fail(path, "must be a number, is " + type_of(j));
  const double v = j.get<double>();
  // A json built in code can hold NaN or Inf; text cannot (parse_config_text rejects overflow).
  if (!std::isfinite(v)) fail(path, "is not finite");
  return narrow<Scalar>(v, path);
}

Index read_integer(const json& j, const std::string& path) {
  if (j.is_number_unsigned()) {
    const auto u = j.get<std::uint64_t>();
    if (u > static_cast<std::uint64_t>(std::numeric_limits<Index>::max()))
      fail(path, "is too large");
    return static_cast<Index>(u);
  }
  if (j.is_number_integer()) return static_cast<Index>(j.get<std::int64_t>());
  if (j.is_number()) fail(path, "must be an integer, is " + j.dump());
  fail(path, "must be an integer, is " + type_of(j));
}

std::string read_string(const json& j, const std::string& path) {
  if (!j.is_string()) fail(path, "must be a string, is " + type_of(j));
  return j.get<std::string>();
}

// A matrix is a non-empty array of non-empty rows of equal length.
template <typename Scalar>
Matrix<Scalar> read_matrix(const json& j, const std::string& path) {
  if (!j.is_array()) fail(path, "must be a matrix (an array of rows), is " + type_of(j));
  if (j.empty()) fail(path, "is an empty matrix");
  const std::size_t rows = j.size();
  std::size_t cols = 0;
  Matrix<Scalar> M;
  for (std::size_t r = 0; r < rows; ++r) {
    const json& row = j[r];
    const std::string rp = index_path(path, r);
    if (!row.is_array()) fail(rp, "must be a matrix row (an array of numbers), is " + type_of(row));
    if (row.empty()) fail(rp, "is an empty row");
    if (r == 0) {
      cols = row.size();
      M.resize(static_cast<Index>(rows), static_cast<Index>(cols));
    } else if (row.size() != cols) {
      fail(rp, "has " + std::to_string(row.size()) + (row.size() == 1 ? " entry" : " entries") +
                   ", row 0 has " + std::to_string(cols) + " (ragged rows)");
    }
    for (std::size_t c = 0; c < cols; ++c)
      M(static_cast<Index>(r), static_cast<Index>(c)) = read_number<Scalar>(row[c],
                                                                            index_path(rp, c));
  }
  return M;
}

// A weight is a matrix, or a number q meaning q I of size n.
template <typename Scalar>
Matrix<Scalar> read_weight(const json& j, const std::string& path, Index n) {
  if (j.is_number()) return read_number<Scalar>(j, path) * Matrix<Scalar>::Identity(n, n);
  return read_matrix<Scalar>(j, path);
}

// The key of a B or keyed A object: the canonical decimal index of a subsystem ("0", "1", ...,
// no sign, no leading zeros, < N); anything else fails at `kp`, the key's path.
Index subsystem_key(const std::string& key, const std::string& kp, std::size_t N) {
  bool digits = !key.empty() && key.size() <= 9 && (key.size() == 1 || key[0] != '0');
  for (char ch : key) digits = digits && ch >= '0' && ch <= '9';
  if (!digits || std::stoul(key) >= N)
    fail(kp, "is not a subsystem index (0.." + std::to_string(N - 1) + ")");
  return static_cast<Index>(std::stoul(key));
}

// B is keyed by the canonical decimal index of the subsystem whose input acts ("0", "1", ...).
// The B object {"j": B_ij, ...} as the sparse couplings of the core, sorted by j (a missing
// key: u_j does not act on this subsystem). Work grows with the keys present, never with N.
template <typename Scalar>
std::vector<Coupling<Scalar>> read_coupling(const json& j, const std::string& path, std::size_t N) {
  if (!j.is_object())
    fail(path, "must be an object keyed by subsystem index (\"0\", \"1\", ...), is " + type_of(j));
  std::vector<Coupling<Scalar>> couplings;
  for (const auto& item : j.items()) {
    const std::string kp = key_path(path, item.key());
    couplings.push_back(
        Coupling<Scalar>{subsystem_key(item.key(), kp, N), read_matrix<Scalar>(item.value(), kp)});
  }
  std::sort(couplings.begin(), couplings.end(),
            [](const Coupling<Scalar>& a, const Coupling<Scalar>& b) { return a.from < b.from; });
  return couplings;
}

// "A" of subsystem i: a matrix (its own A_m,ii, the paper's input-coupled model) or, coupled
// through the states, an object keyed like B by the subsystem whose state acts: the own key
// "i" is A_m,ii (required), every other key j the block A_m,ij, returned in `state_couplings`
// sorted by j (a missing key: x_m,j does not act on i). Returns A_m,ii; `keyed` tells which
// form the file used (for the error paths).
template <typename Scalar>
Matrix<Scalar> read_state_matrix(const json& j, const std::string& path, std::size_t i,
                                 std::size_t N, std::vector<StateCoupling<Scalar>>& state_couplings,
                                 bool& keyed) {
  keyed = j.is_object();
  if (j.is_array()) return read_matrix<Scalar>(j, path);
  if (!keyed)
    fail(path,
         "must be a matrix (an array of rows) or an object of blocks keyed by subsystem index "
         "(\"0\", \"1\", ...), is " +
             type_of(j));
  Matrix<Scalar> own;
  bool has_own = false;
  for (const auto& item : j.items()) {
    const std::string kp = key_path(path, item.key());
    const Index from = subsystem_key(item.key(), kp, N);
    Matrix<Scalar> block = read_matrix<Scalar>(item.value(), kp);
    if (from == static_cast<Index>(i)) {
      own = std::move(block);
      has_own = true;
    } else {
      state_couplings.push_back(StateCoupling<Scalar>{from, std::move(block)});
    }
  }
  if (!has_own)
    fail(key_path(path, std::to_string(i)),
         "is missing: the own block A_m,ii is required when A is given as an object of blocks");
  std::sort(state_couplings.begin(), state_couplings.end(),
            [](const StateCoupling<Scalar>& a, const StateCoupling<Scalar>& b) {
              return a.from < b.from;
            });
  return own;
}

// How the file keyed each subsystem's blocks, to name a core field by its JSON path: the keys
// of B (`inputs[i]`, increasing: the order of the core's couplings), the neighbour keys of a
// keyed A (`states[i]`, increasing: the order of its state_couplings) and whether A was keyed
// at all (`keyed_A[i]`: its own block is then the node "A.i"). `exact` false: the blocks are
// not the file's (the ZOH of a state-coupled model has blocks of its own), so a field names the
// whole B or A of its subsystem.
struct ModelKeys {
  std::vector<std::vector<Index>> inputs, states;
  std::vector<char> keyed_A;
  bool exact = true;

  // Appends the keys of the next subsystem (its blocks sorted by `from`, as the reader and
  // make_model keep them).
  template <typename Scalar>
  void add(const Subsystem<Scalar>& sub) {
    inputs.emplace_back();
    for (const auto& c : sub.couplings) inputs.back().push_back(c.from);
    states.emplace_back();
    for (const auto& c : sub.state_couplings) states.back().push_back(c.from);
  }
};

// Core field "subsystems[i].couplings[k]..." is the JSON node "model.subsystems[i].B.j", with j
// the k-th key of that subsystem's B object in increasing order; "subsystems[i].
// state_couplings[k]..." is "model.subsystems[i].A.j", j the k-th neighbour key of its keyed A;
// "subsystems[i].A" is "model.subsystems[i].A.i" when A is keyed.
std::string model_path(const std::string& field, const ModelKeys& keys = {}) {
  if (field == "Ts") return "model.sample_time";
  if (field == "Ac" || field == "Bc") return "model.subsystems";  // unreachable after make_model
  const std::string head = "subsystems[";
  const auto close_i = field.find(']');
  if (field.compare(0, head.size(), head) != 0 || close_i == std::string::npos ||
      close_i == head.size())
    return "model." + field;
  const std::string sub = field.substr(0, close_i + 1);  // "subsystems[i]"
  const std::string index = field.substr(head.size(), close_i - head.size());
  const std::size_t i = std::stoul(index);
  const std::string rest = field.substr(close_i + 1);
  // "<list>[k]<tail>" of subsystem i -> "model.subsystems[i].<key>.j<tail>", j = froms[i][k];
  // the tails ".B"/".A" (the block itself) and ".from" name the key.
  const auto block = [&](const std::string& list, const char* block_tail, const char* key,
                         const std::vector<std::vector<Index>>& froms) -> std::string {
    const std::string marker = "." + list + "[";
    const auto close = rest.find(']');
    const std::size_t k = std::stoul(rest.substr(marker.size(), close - marker.size()));
    std::string tail = rest.substr(close + 1);
    if (tail == block_tail || tail == ".from") tail.clear();
    const std::string node = "model." + sub + "." + key;
    if (keys.exact && i < froms.size() && k < froms[i].size())
      return node + "." + std::to_string(froms[i][k]) + tail;
    return node;
  };
  if (rest.compare(0, 11, ".couplings[") == 0) return block("couplings", ".B", "B", keys.inputs);
  if (rest.compare(0, 17, ".state_couplings[") == 0)
    return block("state_couplings", ".A", "A", keys.states);
  // Only a missing own input names the whole list: the absent key "i" of that B object.
  if (rest == ".couplings") return "model." + sub + ".B." + index;
  if (rest == ".state_couplings") return "model." + sub + ".A";
  if (rest == ".A" && keys.exact && i < keys.keyed_A.size() && keys.keyed_A[i])
    return "model." + sub + ".A." + index;
  return "model." + field;
}

template <typename Scalar>
CoupledModel<Scalar> make_model_at_paths(std::vector<Subsystem<Scalar>> subs,
                                         std::optional<Scalar> sample_time,
                                         const std::vector<char>& keyed_A) {
  ModelKeys keys;
  for (const auto& sub : subs) keys.add(sub);
  keys.keyed_A = keyed_A;
  try {
    return make_model(std::move(subs), sample_time);
  } catch (const InvalidArgument& e) {
    throw InvalidArgument(model_path(e.field(), keys), problem_of(e));
  }
}

template <typename Scalar>
Config<Scalar> read_model(const json& j, Config<Scalar> config) {
  const std::string path = "model";
  require_object(j, path, {"time", "sample_time", "subsystems"});
  const std::string tp = key_path(path, "time");
  const std::string time = read_string(member(j, path, "time"), tp);
  if (time == "discrete")
    config.time = TimeDomain::Discrete;
  else if (time == "continuous")
    config.time = TimeDomain::Continuous;
  else
    fail(tp, "'" + time + "' is not one of discrete, continuous");

  const std::string sp = key_path(path, "sample_time");
  if (const json* ts = optional_member(j, "sample_time")) {
    config.sample_time = read_number<Scalar>(*ts, sp);
    // For a continuous model discretize_zoh checks this; a discrete one is only labelled.
    if (config.time == TimeDomain::Discrete && !(*config.sample_time > 0))
      fail(sp, "must be a finite positive sample time");
  } else if (config.time == TimeDomain::Continuous) {
    fail(sp, "is required for a continuous-time model (ZOH discretisation)");
  } else {
    fail(sp, "is required for a discrete-time model: the controllers need the sample time");
  }

  const std::string ssp = key_path(path, "subsystems");
  const json& list = member(j, path, "subsystems");
  if (!list.is_array()) fail(ssp, "must be an array of subsystems, is " + type_of(list));
  std::vector<Subsystem<Scalar>> subs;
  std::vector<char> keyed_A;  // per subsystem: A given as an object of blocks
  for (std::size_t i = 0; i < list.size(); ++i) {
    const std::string ip = index_path(ssp, i);
    const json& s = list[i];
    require_object(s, ip, {"A", "B", "C", "F"});
    Subsystem<Scalar> sub;
    bool keyed = false;
    sub.A = read_state_matrix<Scalar>(member(s, ip, "A"), key_path(ip, "A"), i, list.size(),
                                      sub.state_couplings, keyed);
    keyed_A.push_back(keyed ? 1 : 0);
    sub.couplings = read_coupling<Scalar>(member(s, ip, "B"), key_path(ip, "B"), list.size());
    sub.C = read_matrix<Scalar>(member(s, ip, "C"), key_path(ip, "C"));
    // The measured disturbance: optional (absent: none); make_model checks its n_x,i rows,
    // field "subsystems[i].F", which model_path names "model.subsystems[i].F".
    if (const json* f = optional_member(s, "F")) sub.F = read_matrix<Scalar>(*f, key_path(ip, "F"));
    subs.push_back(std::move(sub));
  }
  // A discrete model carries its sample time; a continuous one gets it from discretize_zoh.
  config.model = make_model_at_paths(std::move(subs),
                                     config.time == TimeDomain::Discrete ? config.sample_time
                                                                         : std::optional<Scalar>(),
                                     keyed_A);

  if (config.time == TimeDomain::Continuous) {
    // Input coupling: the discrete model has the continuous one's blocks, so its fields are the
    // file's keys. Coupled through the states (ZohPattern::Neighbours, the default), its blocks
    // are its own: a field names the subsystem's whole A or B.
    ModelKeys keys;
    for (Index i = 0; i < config.model.subsystems(); ++i) keys.add(config.model.subsystem(i));
    keys.keyed_A = keyed_A;
    keys.exact = !config.model.state_coupled();
    try {
      config.model = discretize_zoh(config.model, *config.sample_time);
    } catch (const InvalidArgument& e) {
      // The input was validated above, so a failure here is the discretised model's (overflow).
      const bool input = e.field() == "Ts";
      throw InvalidArgument(model_path(e.field(), keys),
                            problem_of(e) + (input ? "" : " (after ZOH discretisation)"));
    }
  }
  return config;
}

InteractionPrediction read_interaction(const json& j, const std::string& path) {
  const std::string s = read_string(j, path);
  if (s == "shifted") return InteractionPrediction::Shifted;
  if (s == "paper_literal") return InteractionPrediction::PaperLiteral;
  fail(path, "'" + s + "' is not one of shifted, paper_literal");
}

MovePenalty read_move_penalty(const json& j, const std::string& path) {
  const std::string s = read_string(j, path);
  if (s == "planning_set") return MovePenalty::PlanningSet;
  if (s == "paper_printed") return MovePenalty::PaperPrinted;
  fail(path, "'" + s + "' is not one of planning_set, paper_printed");
}

TerminalCost read_terminal_cost(const json& j, const std::string& path) {
  const std::string s = read_string(j, path);
  if (s == "none") return TerminalCost::None;
  if (s == "riccati") return TerminalCost::Riccati;
  fail(path, "'" + s + "' is not one of none, riccati");
}

const char* interaction_name(InteractionPrediction p) {
  return p == InteractionPrediction::PaperLiteral ? "paper_literal" : "shifted";
}

const char* move_penalty_name(MovePenalty m) {
  return m == MovePenalty::PaperPrinted ? "paper_printed" : "planning_set";
}

template <typename Scalar>
Weights<Scalar> read_weights_entry(const json& j, const std::string& path,
                                   const CoupledModel<Scalar>& m, Index i) {
  require_object(j, path, {"Q", "R"});
  // Not Weights::make here: validate() below runs it after the size checks.
  return Weights<Scalar>{
      read_weight<Scalar>(member(j, path, "Q"), key_path(path, "Q"), m.outputs(i)),
      read_weight<Scalar>(member(j, path, "R"), key_path(path, "R"), m.inputs(i))};
}

ConstraintHandling read_constraint_handling(const json& j, const std::string& path) {
  const std::string s = read_string(j, path);
  if (s == to_string(ConstraintHandling::Exact)) return ConstraintHandling::Exact;
  if (s == to_string(ConstraintHandling::Saturate)) return ConstraintHandling::Saturate;
  fail(path, "'" + s + "' is not one of exact, saturate");
}

BoxSolver read_box_solver(const json& j, const std::string& path) {
  const std::string s = read_string(j, path);
  for (BoxSolver b : {BoxSolver::FastGradient, BoxSolver::DualActiveSet, BoxSolver::ActiveSet})
    if (s == to_string(b)) return b;
  fail(path, "'" + s + "' is not one of fast_gradient, dual_active_set, active_set");
}

template <typename Kind>
const char* fallback_kind_name(Kind k) {
  return k == Kind::SafeValue ? "safe_value" : k == Kind::Ramp ? "ramp" : "hold";
}

// A vector of a bounds entry: an array with one entry per input (or output), null meaning
// unbounded on that side (`unbounded`, -inf for a lower bound, +inf for an upper one), or a
// number meaning that value for all `n` entries. The paths given as a number are recorded in
// `scalar_paths` (an entry-level error then names the number itself).
template <typename Scalar>
Vector<Scalar> read_bound_vector(const json& j, const std::string& path, Index n, Scalar unbounded,
                                 std::set<std::string>& scalar_paths) {
  if (j.is_number()) {
    scalar_paths.insert(path);
    return Vector<Scalar>::Constant(n, read_number<Scalar>(j, path));
  }
  if (!j.is_array())
    fail(path, "must be an array of numbers (null: unbounded) or one number for all entries, is " +
                   type_of(j));
  Vector<Scalar> v(static_cast<Index>(j.size()));
  for (std::size_t k = 0; k < j.size(); ++k)
    v(static_cast<Index>(k)) = j[k].is_null() ? unbounded
                                              : read_number<Scalar>(j[k], index_path(path, k));
  return v;
}

// One entry of "tuning.bounds": the fields of Bounds<Scalar> (constraints.hpp), sizes from
// subsystem i; checked by validate() (detail::check_bounds) afterwards.
template <typename Scalar>
Bounds<Scalar> read_bounds_entry(const json& j, const std::string& path,
                                 const CoupledModel<Scalar>& m, Index i,
                                 std::set<std::string>& scalar_paths) {
  require_object(j, path,
                 {"u_min", "u_max", "du_min", "du_max", "y_min", "y_max", "output_penalty",
                  "output_penalty_quadratic"});
  const Scalar inf = std::numeric_limits<Scalar>::infinity();
  Bounds<Scalar> b;
  const auto vec = [&](const char* key, Index n, Scalar unbounded, Vector<Scalar>& out) {
    if (const json* v = optional_member(j, key))
      out = read_bound_vector<Scalar>(*v, key_path(path, key), n, unbounded, scalar_paths);
  };
  vec("u_min", m.inputs(i), -inf, b.u_min);
  vec("u_max", m.inputs(i), inf, b.u_max);
  vec("du_min", m.inputs(i), -inf, b.du_min);
  vec("du_max", m.inputs(i), inf, b.du_max);
  vec("y_min", m.outputs(i), -inf, b.y_min);
  vec("y_max", m.outputs(i), inf, b.y_max);
  if (const json* p = optional_member(j, "output_penalty"))
    b.output_penalty = read_number<Scalar>(*p, key_path(path, "output_penalty"));
  if (const json* p = optional_member(j, "output_penalty_quadratic"))
    b.output_penalty_quadratic = read_number<Scalar>(*p,
                                                     key_path(path, "output_penalty_quadratic"));
  return b;
}

template <typename Scalar>
Vector<Scalar> read_vector(const json& j, const std::string& path) {
  if (!j.is_array()) fail(path, "must be an array of numbers, is " + type_of(j));
  Vector<Scalar> v(static_cast<Index>(j.size()));
  for (std::size_t k = 0; k < j.size(); ++k)
    v(static_cast<Index>(k)) = read_number<Scalar>(j[k], index_path(path, k));
  return v;
}

// One entry of "tuning.fallbacks" (InputFallback, fallback.hpp): {"kind": "hold"},
// {"kind": "safe_value", "value": [...]} or {"kind": "ramp", "value": [...], "rate": [...]};
// checked by validate() (InputFallback::validate) afterwards.
template <typename Scalar>
InputFallback<Scalar> read_fallback_entry(const json& j, const std::string& path) {
  using Kind = typename InputFallback<Scalar>::Kind;
  require_object(j, path, {"kind", "value", "rate"});
  const std::string kp = key_path(path, "kind");
  const std::string kind = read_string(member(j, path, "kind"), kp);
  InputFallback<Scalar> f;
  if (kind == "hold")
    f.kind = Kind::Hold;
  else if (kind == "safe_value")
    f.kind = Kind::SafeValue;
  else if (kind == "ramp")
    f.kind = Kind::Ramp;
  else
    fail(kp, "'" + kind + "' is not one of hold, safe_value, ramp");
  if (f.kind == Kind::Hold) {
    if (optional_member(j, "value")) fail(key_path(path, "value"), "is not used by kind hold");
  } else {
    f.value = read_vector<Scalar>(member(j, path, "value"), key_path(path, "value"));
  }
  if (f.kind == Kind::Ramp) {
    f.rate = read_vector<Scalar>(member(j, path, "rate"), key_path(path, "rate"));
  } else if (optional_member(j, "rate")) {
    fail(key_path(path, "rate"), "is only used by kind ramp");
  }
  return f;
}

// "entry r ..." at the start of a core message names entry r of the vector `field`.
std::string with_entry(const std::string& field, const std::string& problem) {
  const std::string prefix = "entry ";
  if (problem.compare(0, prefix.size(), prefix) != 0) return field;
  std::size_t end = prefix.size();
  while (end < problem.size() && problem[end] >= '0' && problem[end] <= '9') ++end;
  if (end == prefix.size() || end >= problem.size() || problem[end] != ' ') return field;
  return field + "[" + problem.substr(prefix.size(), end - prefix.size()) + "]";
}

template <typename Scalar>
Tuning<Scalar> read_tuning(const json& j, const CoupledModel<Scalar>& model,
                           const WorkLimits& limits) {
  const std::string path = "tuning";
  require_object(j, path,
                 {"prediction_horizon", "control_horizon", "weights", "beta",
                  "interaction_prediction", "move_penalty", "state_message", "terminal_cost",
                  "bounds", "constraint_handling", "fallbacks"});
  Tuning<Scalar> t;
  const std::string pp = key_path(path, "prediction_horizon");
  const std::string cp = key_path(path, "control_horizon");
  t.horizon.prediction = read_integer(member(j, path, "prediction_horizon"), pp);
  t.horizon.control = read_integer(member(j, path, "control_horizon"), cp);

  const Index N = model.subsystems();
  const std::string wp = key_path(path, "weights");
  const json& w = member(j, path, "weights");
  const bool uniform_weights = w.is_object();  // one {"Q", "R"} for every subsystem
  if (uniform_weights) {
    for (Index i = 0; i < N; ++i) t.weights.push_back(read_weights_entry(w, wp, model, i));
  } else if (w.is_array()) {
    // An entry beyond the model's subsystems is read with the last subsystem's sizes (for a
    // scalar weight); validate() then reports the count.
    for (std::size_t i = 0; i < w.size(); ++i) {
      const Index si = std::min<Index>(static_cast<Index>(i), N - 1);
      t.weights.push_back(read_weights_entry(w[i], index_path(wp, i), model, si));
    }
  } else {
    fail(wp,
         "must be an array with one {\"Q\", \"R\"} per subsystem, or one such object for all, is " +
             type_of(w));
  }

  const std::string bp = key_path(path, "beta");
  const json& b = member(j, path, "beta");
  const bool uniform_beta = b.is_number();
  if (uniform_beta) {
    t.beta.assign(static_cast<std::size_t>(N), read_number<Scalar>(b, bp));
  } else if (b.is_array()) {
    for (std::size_t i = 0; i < b.size(); ++i)
      t.beta.push_back(read_number<Scalar>(b[i], index_path(bp, i)));
  } else {
    fail(bp, "must be a number or an array with one number per subsystem, is " + type_of(b));
  }

  if (const json* ip = optional_member(j, "interaction_prediction"))
    t.interaction = read_interaction(*ip, key_path(path, "interaction_prediction"));
  if (const json* mp = optional_member(j, "move_penalty"))
    t.move_penalty = read_move_penalty(*mp, key_path(path, "move_penalty"));
  if (const json* sm = optional_member(j, "state_message")) {
    const std::string smp = key_path(path, "state_message");
    t.state_message = parse_state_message(read_string(*sm, smp), smp);
  }
  if (const json* tc = optional_member(j, "terminal_cost"))
    t.terminal_cost = read_terminal_cost(*tc, key_path(path, "terminal_cost"));

  // Bounds, their handling and the fallbacks (constraints.hpp, fallback.hpp). An entry beyond
  // the model's subsystems is read with the last subsystem's sizes; validate() reports the count.
  std::set<std::string> scalar_paths;  // bound vectors written as one number
  if (const json* bj = optional_member(j, "bounds")) {
    const std::string bnp = key_path(path, "bounds");
    if (!bj->is_array())
      fail(bnp, "must be an array with one object per subsystem (or empty), is " + type_of(*bj));
    for (std::size_t i = 0; i < bj->size(); ++i) {
      const Index si = std::min<Index>(static_cast<Index>(i), N - 1);
      t.bounds.push_back(read_bounds_entry((*bj)[i], index_path(bnp, i), model, si, scalar_paths));
    }
  }
  if (const json* ch = optional_member(j, "constraint_handling"))
    t.constraint_handling = read_constraint_handling(*ch, key_path(path, "constraint_handling"));
  if (const json* fj = optional_member(j, "fallbacks")) {
    const std::string fp = key_path(path, "fallbacks");
    if (!fj->is_array())
      fail(fp, "must be an array with one object per subsystem (or empty), is " + type_of(*fj));
    for (std::size_t i = 0; i < fj->size(); ++i)
      t.fallbacks.push_back(read_fallback_entry<Scalar>((*fj)[i], index_path(fp, i)));
  }

  try {
    // PlanningSet checks everything (beta included); the other schemes need a subset.
    validate(t, model, Scheme::PlanningSet);
    // The work each scheme's controllers would ask for, before any of them is built.
    for (Scheme s : {Scheme::Centralized, Scheme::Distributed, Scheme::PlanningSet})
      check_work(model, t, s, limits);
  } catch (const InvalidArgument& e) {
    const std::string& f = e.field();
    std::string jp;
    if (f == "horizon")
      jp = path;  // the horizons and the model together: the tuning as a whole
    else if (f == "horizon.control")
      jp = cp;
    else if (f == "horizon.prediction")
      jp = pp;
    else if (f.rfind("weights[", 0) == 0 && uniform_weights)
      jp = wp + f.substr(f.find(']') + 1);  // "weights[i].Q" -> "tuning.weights.Q"
    else if (f.rfind("beta[", 0) == 0 && uniform_beta)
      jp = bp;
    else
      jp = key_path(path, f);
    // "bounds[i].u_min" with "entry r exceeds u_max": the entry, unless written as one number.
    if (f.rfind("bounds[", 0) == 0 && f.find('.') != std::string::npos &&
        scalar_paths.count(jp) == 0)
      jp = with_entry(jp, problem_of(e));
    throw InvalidArgument(jp, problem_of(e));
  }
  return t;
}

// The optional top-level "solver" section (SolverOptions, control/options.hpp), checked by
// dmpc::validate(SolverOptions), whose field names ("solver.tolerance", ...) are the JSON paths.
template <typename Scalar>
SolverOptions<Scalar> read_solver(const json& j) {
  const std::string path = "solver";
  require_object(j, path, {"max_iterations", "tolerance", "box_solver"});
  SolverOptions<Scalar> s;
  if (const json* m = optional_member(j, "max_iterations"))
    s.max_iterations = read_integer(*m, key_path(path, "max_iterations"));
  if (const json* tol = optional_member(j, "tolerance"))
    s.tolerance = read_number<Scalar>(*tol, key_path(path, "tolerance"));
  if (const json* bs = optional_member(j, "box_solver"))
    s.box_solver = read_box_solver(*bs, key_path(path, "box_solver"));
  validate(s);
  return s;
}

// Tracks the JSON path while the parser runs, to reject duplicate keys, to bound the nesting
// depth and to name the value being parsed when the parser itself fails inside it (number
// overflow). A frame holds only its own key or index: the path string is built when an error
// needs it, so tracking costs O(1) per event and O(depth) memory whatever the depth.
class PathTracker {
 public:
  explicit PathTracker(std::size_t max_depth) : max_depth_(max_depth) {}

  bool operator()(int depth, json::parse_event_t event, json& parsed) {
    switch (event) {
      case json::parse_event_t::object_start:
      case json::parse_event_t::array_start:
        // Checked as the level opens, before the parser allocates anything inside it.
        if (depth < 0 || static_cast<std::size_t>(depth) >= max_depth_)
          fail(current(), "nested deeper than the limit ReadLimits::max_depth = " +
                              std::to_string(max_depth_));
        frames_.push_back(Frame{event == json::parse_event_t::object_start, {}, 0, {}});
        break;
      case json::parse_event_t::key: {
        Frame& f = frames_.back();
        f.key = parsed.get<std::string>();
        if (!f.keys.insert(f.key).second)
          fail(current(), "duplicate key (a JSON object must not repeat a key)");
        break;
      }
      case json::parse_event_t::value: advance(); break;
      case json::parse_event_t::object_end:
      case json::parse_event_t::array_end:
        frames_.pop_back();
        advance();
        break;
    }
    return true;
  }

  /// The path of the value the parser is reading now ("config" outside every value).
  std::string current() const {
    if (frames_.empty()) return "config";
    std::string path;
    for (const Frame& f : frames_)
      path = f.object ? key_path(path, f.key) : index_path(path, f.next);
    return path;
  }

 private:
  struct Frame {
    bool object;
    std::string key;       // the last key read (objects)
    std::size_t next = 0;  // the index of the next element (arrays)
    std::set<std::string> keys;
  };
  void advance() {
    if (!frames_.empty() && !frames_.back().object) ++frames_.back().next;
  }
  std::size_t max_depth_;
  std::vector<Frame> frames_;
};

// The optional "estimator" section (docs/config_format.md): the disturbance model for all
// subsystems and one filter per subsystem. Each filter is built here (LocalEstimator::make
// checks sizes, definiteness and detectability), its errors named by their JSON path.
template <typename Scalar>
std::vector<EstimatorSettings<Scalar>> read_estimator(const json& j,
                                                      const CoupledModel<Scalar>& model) {
  const std::string path = "estimator";
  require_object(j, path, {"disturbance", "subsystems"});
  DisturbanceKind kind = DisturbanceKind::None;
  if (const json* d = optional_member(j, "disturbance")) {
    const std::string dp = key_path(path, "disturbance");
    const std::string v = read_string(*d, dp);
    if (v == "output")
      kind = DisturbanceKind::Output;
    else if (v == "input")
      kind = DisturbanceKind::Input;
    else if (v != "none")
      fail(dp, "must be \"none\", \"output\" or \"input\", is \"" + v + "\"");
  }
  const std::string sp = key_path(path, "subsystems");
  const json& subs = member(j, path, "subsystems");
  if (!subs.is_array())
    fail(sp, "must be an array (one filter per subsystem), is " + type_of(subs));
  const auto N = static_cast<std::size_t>(model.subsystems());
  if (subs.size() != N)
    fail(sp, "has " + std::to_string(subs.size()) + " entries, the model " + std::to_string(N) +
                 " subsystems");
  std::vector<EstimatorSettings<Scalar>> out;
  out.reserve(N);
  for (std::size_t i = 0; i < N; ++i) {
    const std::string ip = index_path(sp, i);
    const json& e = subs[i];
    require_object(e, ip, {"measured_outputs", "W", "W_disturbance", "V"});
    const auto id = static_cast<Index>(i);
    EstimatorSettings<Scalar> s;
    s.disturbance.kind = kind;
    if (const json* m = optional_member(e, "measured_outputs")) {
      const std::string mp = key_path(ip, "measured_outputs");
      if (!m->is_array()) fail(mp, "must be an array of output indices, is " + type_of(*m));
      if (m->size() > static_cast<std::size_t>(model.outputs(id)))
        fail(mp, "lists more outputs than subsystem " + std::to_string(i) + " has");
      for (std::size_t k = 0; k < m->size(); ++k)
        s.measured_outputs.push_back(read_integer((*m)[k], index_path(mp, k)));
    }
    const Index nm = s.measured_outputs.empty() ? model.outputs(id)
                                                : static_cast<Index>(s.measured_outputs.size());
    const Index nd = kind == DisturbanceKind::Output  ? nm
                     : kind == DisturbanceKind::Input ? model.inputs(id)
                                                      : 0;
    const Index nz = model.states(id) + nd;
    const json& w = member(e, ip, "W");
    const std::string wp = key_path(ip, "W");
    if (w.is_number()) {
      s.W = read_number<Scalar>(w, wp) * Matrix<Scalar>::Identity(nz, nz);
      if (const json* wd = optional_member(e, "W_disturbance"))
        s.W.bottomRightCorner(nd, nd) = read_number<Scalar>(*wd, key_path(ip, "W_disturbance")) *
                                        Matrix<Scalar>::Identity(nd, nd);
    } else {
      if (optional_member(e, "W_disturbance"))
        fail(key_path(ip, "W_disturbance"),
             "is for a W given as a number; put it into the matrix W");
      s.W = read_matrix<Scalar>(w, wp);
    }
    s.V = read_weight<Scalar>(member(e, ip, "V"), key_path(ip, "V"), nm);
    // Build it once: the estimator's own checks, under this entry's path (the disturbance
    // kind is the section's).
    try {
      (void)LocalEstimator<Scalar>::make(model, id, s, ip);
    } catch (const InvalidArgument& err) {
      if (err.field() == key_path(ip, "disturbance.kind"))
        fail(key_path(path, "disturbance"),
             "subsystem " + std::to_string(i) + ": " + problem_of(err));
      throw;
    } catch (const NumericalError& err) {
      fail(ip, err.what());
    }
    out.push_back(std::move(s));
  }
  return out;
}

}  // namespace

void write_json(std::ostream& os, const json& j, int indent) {
  const auto scalar = [](const json& e) { return !e.is_structured(); };
  const std::string pad(static_cast<std::size_t>(indent) + 2, ' ');
  if (j.is_array() && std::all_of(j.begin(), j.end(), scalar)) {
    os << '[';
    for (std::size_t k = 0; k < j.size(); ++k) os << (k ? ", " : "") << j[k].dump();
    os << ']';
  } else if (j.is_array()) {
    os << "[\n";
    for (std::size_t k = 0; k < j.size(); ++k) {
      os << pad;
      write_json(os, j[k], indent + 2);
      os << (k + 1 < j.size() ? ",\n" : "\n");
    }
    os << std::string(static_cast<std::size_t>(indent), ' ') << ']';
  } else if (j.is_object() && !j.empty()) {
    os << "{\n";
    std::size_t k = 0;
    for (const auto& item : j.items()) {
      os << pad << json(item.key()).dump() << ": ";
      write_json(os, item.value(), indent + 2);
      os << (++k < j.size() ? ",\n" : "\n");
    }
    os << std::string(static_cast<std::size_t>(indent), ' ') << '}';
  } else {
    os << j.dump();
  }
}

template <typename Scalar>
Config<Scalar> parse_config(const json& document, const ReadLimits& limits) {
  require_object(document, "", {"description", "model", "tuning", "estimator", "solver"});
  Config<Scalar> config;
  if (const json* d = optional_member(document, "description"))
    config.description = read_string(*d, "description");
  config = read_model(member(document, "", "model"), std::move(config));
  config.tuning = read_tuning(member(document, "", "tuning"), config.model, limits.work);
  if (const json* e = optional_member(document, "estimator"))
    config.estimators = read_estimator(*e, config.model);
  if (const json* so = optional_member(document, "solver"))
    config.solver = read_solver<Scalar>(*so);
  return config;
}

template <typename Scalar>
Config<Scalar> parse_config_text(const std::string& text, const std::string& source,
                                 const ReadLimits& limits) {
  if (text.size() > limits.max_bytes)
    fail("config", "'" + source + "' has " + std::to_string(text.size()) +
                       " bytes, more than the limit ReadLimits::max_bytes = " +
                       std::to_string(limits.max_bytes));
  PathTracker tracker(limits.max_depth);
  json document;
  try {
    document = json::parse(text, [&tracker](int depth, json::parse_event_t event, json& parsed) {
      return tracker(depth, event, parsed);
    });
  } catch (const json::parse_error& e) {
    fail("config", "'" + source + "' is not valid JSON: " + parser_message(e) + " (byte " +
                       std::to_string(e.byte) + ")");
  } catch (const json::out_of_range& e) {
    // nlohmann rejects numbers that overflow a double (e.g. 1e999) here, not with Inf.
    fail(tracker.current(), parser_message(e) + ": not a finite number");
  } catch (const json::exception& e) {
    fail("config", "'" + source + "' could not be parsed: " + parser_message(e));
  }
  return parse_config<Scalar>(document, limits);
}

template <typename Scalar>
Config<Scalar> load_config(const std::string& path, const ReadLimits& limits) {
  std::error_code ec;
  if (std::filesystem::is_directory(path, ec)) fail("config", "'" + path + "' is a directory");
  // Refuse an oversized file before reading it (a regular file reports its size).
  const auto size = std::filesystem::file_size(path, ec);
  if (!ec && size > limits.max_bytes)
    fail("config", "'" + path + "' has " + std::to_string(size) +
                       " bytes, more than the limit ReadLimits::max_bytes = " +
                       std::to_string(limits.max_bytes));
  std::ifstream in(path, std::ios::binary);
  if (!in) fail("config", "cannot open '" + path + "' for reading");
  std::string text((std::istreambuf_iterator<char>(in)), std::istreambuf_iterator<char>());
  if (in.bad()) fail("config", "error while reading '" + path + "'");
  return parse_config_text<Scalar>(text, path, limits);
}

json stability_to_json(const StabilityReport<double>& report, bool eigenvalues) {
  json j;
  j["spectral_radius"] = report.spectral_radius;
  j["stable"] = report.stable;
  j["closed_loop_size"] = report.dimension;
  if (eigenvalues) {
    json list = json::array();
    for (Index k = 0; k < report.eigenvalues.size(); ++k)
      list.push_back(json::array({report.eigenvalues(k).real(), report.eigenvalues(k).imag()}));
    j["eigenvalues"] = std::move(list);
  }
  return j;
}

json failure_modes_to_json(const FailureReport<double>& report) {
  json modes = json::array();
  for (const auto& m : report.modes)
    modes.push_back({{"dead", m.dead},
                     {"spectral_radius", m.survivors.spectral_radius},
                     {"dead_plant_radius", m.dead_plant_radius},
                     {"stable", m.stable},
                     {"converged", m.survivors.converged}});
  return modes;
}

json mean_square_to_json(const MeanSquareReport<double>& ms, const MaxLossReport<double>& ml,
                         bool with_estimators) {
  json j{{"loss", ms.loss},
         {"spectral_radius", ms.spectral_radius},
         {"mean_spectral_radius", ms.mean_spectral_radius},
         {"stable", ms.stable},
         {"max_loss", ml.max_loss},
         {"method", to_string(ms.method)},
         {"modes", ms.modes},
         {"dimension", ms.dimension}};
  if (ms.method == LossMethod::MonteCarlo)
    j["confidence_interval"] = {ms.confidence_low, ms.confidence_high};
  if (with_estimators) j["estimation_error_radius"] = ms.estimation_error_radius;
  if (ms.delay > 0) j["delay"] = ms.delay;
  return j;
}

json model_summary_to_json(const Config<double>& config) {
  const auto& m = config.model;
  json j;
  j["time"] = to_string(config.time);
  if (config.sample_time) j["sample_time"] = *config.sample_time;
  j["subsystems"] = m.subsystems();
  json states = json::array(), inputs = json::array(), outputs = json::array(),
       coupled = json::array();
  for (Index i = 0; i < m.subsystems(); ++i) {
    states.push_back(m.states(i));
    inputs.push_back(m.inputs(i));
    outputs.push_back(m.outputs(i));
    json from = json::array();
    for (Index k : m.graph().in(i)) from.push_back(k);
    coupled.push_back(std::move(from));
  }
  j["states"] = std::move(states);
  j["inputs"] = std::move(inputs);
  j["outputs"] = std::move(outputs);
  j["coupled_from"] = std::move(coupled);
  // Only for a model with measured disturbances (the summaries of the others are unchanged).
  if (m.has_disturbances()) {
    json disturbances = json::array();
    for (Index i = 0; i < m.subsystems(); ++i) disturbances.push_back(m.disturbances(i));
    j["disturbances"] = std::move(disturbances);
  }
  return j;
}

namespace {

template <typename Scalar>
json matrix_json(const Matrix<Scalar>& M) {
  json rows = json::array();
  for (Index r = 0; r < M.rows(); ++r) {
    json row = json::array();
    // A float widens to double exactly; the writer prints the shortest text of that double.
    for (Index c = 0; c < M.cols(); ++c) row.push_back(static_cast<double>(M(r, c)));
    rows.push_back(std::move(row));
  }
  return rows;
}

// A bound vector: one entry per input or output, an infinite one as null (what the reader
// takes for unbounded on that side; validate() keeps +inf out of a lower bound and -inf out
// of an upper one).
template <typename Scalar>
json bound_vector_json(const Vector<Scalar>& v) {
  json a = json::array();
  for (Index k = 0; k < v.size(); ++k)
    a.push_back(std::isinf(static_cast<double>(v(k))) ? json(nullptr)
                                                      : json(static_cast<double>(v(k))));
  return a;
}

template <typename Scalar>
json vector_json(const Vector<Scalar>& v) {
  json a = json::array();
  for (Index k = 0; k < v.size(); ++k) a.push_back(static_cast<double>(v(k)));
  return a;
}

template <typename Scalar>
json bounds_json(const Bounds<Scalar>& b) {
  json j = json::object();
  const auto vec = [&j](const char* key, const Vector<Scalar>& v) {
    if (v.size() > 0) j[key] = bound_vector_json(v);  // empty: no bound of that kind
  };
  vec("u_min", b.u_min);
  vec("u_max", b.u_max);
  vec("du_min", b.du_min);
  vec("du_max", b.du_max);
  vec("y_min", b.y_min);
  vec("y_max", b.y_max);
  j["output_penalty"] = static_cast<double>(b.output_penalty);
  j["output_penalty_quadratic"] = static_cast<double>(b.output_penalty_quadratic);
  return j;
}

template <typename Scalar>
json fallback_json(const InputFallback<Scalar>& f) {
  using Kind = typename InputFallback<Scalar>::Kind;
  json j = {{"kind", fallback_kind_name(f.kind)}};
  if (f.kind != Kind::Hold) j["value"] = vector_json(f.value);
  if (f.kind == Kind::Ramp) j["rate"] = vector_json(f.rate);
  return j;
}

template <typename Scalar>
json model_json(const CoupledModel<Scalar>& model, std::optional<Scalar> sample_time) {
  json subsystems = json::array();
  for (Index i = 0; i < model.subsystems(); ++i) {
    const auto& sub = model.subsystem(i);
    json b = json::object();
    for (const auto& c : sub.couplings) b[std::to_string(c.from)] = matrix_json(c.B);
    // Input coupling only: A is the plain matrix (as before state coupling existed); coupled
    // through the states: the object of blocks keyed like B, the own one under "i".
    json a = json::object();
    if (sub.state_couplings.empty()) {
      a = matrix_json(sub.A);
    } else {
      a[std::to_string(i)] = matrix_json(sub.A);
      for (const auto& c : sub.state_couplings) a[std::to_string(c.from)] = matrix_json(c.A);
    }
    json entry = {{"A", std::move(a)}, {"B", std::move(b)}, {"C", matrix_json(sub.C)}};
    // F only for a subsystem with a measured disturbance (0 columns: none), so the files of a
    // model without are what they were before F existed.
    if (sub.F.cols() > 0) entry["F"] = matrix_json(sub.F);
    subsystems.push_back(std::move(entry));
  }
  json m = {{"time", "discrete"}};
  // The model's own sample time unless the caller gives one (a reader requires it).
  if (!sample_time) sample_time = model.sample_time();
  if (sample_time) m["sample_time"] = static_cast<double>(*sample_time);
  m["subsystems"] = std::move(subsystems);
  return m;
}

// The "estimator" section of the filters as read (a matrix W and V, the disturbance kind).
template <typename Scalar>
json estimator_json(const std::vector<EstimatorSettings<Scalar>>& filters) {
  const DisturbanceKind kind = filters.front().disturbance.kind;
  json subs = json::array();
  for (std::size_t i = 0; i < filters.size(); ++i) {
    const auto& f = filters[i];
    if (f.disturbance.kind != kind || kind == DisturbanceKind::Custom)
      fail("estimator.disturbance",
           "subsystem " + std::to_string(i) +
               ": the format holds one disturbance model of kind none, output or input for "
               "every filter");
    json e = json::object();
    if (!f.measured_outputs.empty()) e["measured_outputs"] = f.measured_outputs;
    e["W"] = matrix_json(f.W);
    e["V"] = matrix_json(f.V);
    subs.push_back(std::move(e));
  }
  const char* name = kind == DisturbanceKind::Output  ? "output"
                     : kind == DisturbanceKind::Input ? "input"
                                                      : "none";
  return {{"disturbance", name}, {"subsystems", std::move(subs)}};
}

}  // namespace

json matrix_to_json(const Matrix<double>& M) { return matrix_json(M); }

template <typename Scalar>
json tuning_to_json(const Tuning<Scalar>& tuning) {
  json j;
  j["prediction_horizon"] = tuning.horizon.prediction;
  j["control_horizon"] = tuning.horizon.control;
  json weights = json::array();
  for (const auto& w : tuning.weights)
    weights.push_back({{"Q", matrix_json(w.Q)}, {"R", matrix_json(w.R)}});
  j["weights"] = std::move(weights);
  json beta = json::array();
  for (Scalar b : tuning.beta) beta.push_back(static_cast<double>(b));
  j["beta"] = std::move(beta);
  j["interaction_prediction"] = interaction_name(tuning.interaction);
  j["move_penalty"] = move_penalty_name(tuning.move_penalty);
  // Only when not the default: the tuning of an input-coupled plant (which ignores it) is
  // written as before; config_to_json writes it for a state-coupled model whatever it is.
  if (tuning.state_message != StateMessage::StatePlusPlan)  // the default: written only if not
    j["state_message"] = to_string(tuning.state_message);
  j["terminal_cost"] = tuning.terminal_cost == TerminalCost::Riccati ? "riccati" : "none";
  j["constraint_handling"] = to_string(tuning.constraint_handling);
  if (!tuning.bounds.empty()) {
    json bounds = json::array();
    for (const auto& b : tuning.bounds) bounds.push_back(bounds_json(b));
    j["bounds"] = std::move(bounds);
  }
  if (!tuning.fallbacks.empty()) {
    json fallbacks = json::array();
    for (const auto& f : tuning.fallbacks) fallbacks.push_back(fallback_json(f));
    j["fallbacks"] = std::move(fallbacks);
  }
  return j;
}

namespace {
// The tuning of a whole configuration: tuning_to_json, plus "state_message" (even the default)
// when the model is coupled through its states, where it matters.
template <typename Scalar>
json tuning_json(const Tuning<Scalar>& tuning, const CoupledModel<Scalar>& model) {
  json j = tuning_to_json(tuning);
  if (model.state_coupled()) j["state_message"] = to_string(tuning.state_message);
  return j;
}
}  // namespace

template <typename Scalar>
json solver_to_json(const SolverOptions<Scalar>& solver) {
  return {{"max_iterations", solver.max_iterations},
          {"tolerance", static_cast<double>(solver.tolerance)},
          {"box_solver", to_string(solver.box_solver)}};
}

json config_to_json(const CoupledModel<double>& model, const Tuning<double>& tuning,
                    std::optional<double> sample_time, const std::string& description) {
  json config;
  if (!description.empty()) config["description"] = description;
  config["model"] = model_json(model, sample_time);
  config["tuning"] = tuning_json(tuning, model);
  return config;
}

template <typename Scalar>
json config_to_json(const Config<Scalar>& c) {
  json config;
  if (!c.description.empty()) config["description"] = c.description;
  config["model"] = model_json(c.model, c.sample_time);
  config["tuning"] = tuning_json(c.tuning, c.model);
  config["solver"] = solver_to_json(c.solver);
  if (!c.estimators.empty()) config["estimator"] = estimator_json(c.estimators);
  return config;
}

// The reader and the writers exist for double and float (docs/config_format.md).
template Config<double> parse_config(const json&, const ReadLimits&);
template Config<float> parse_config(const json&, const ReadLimits&);
template Config<double> parse_config_text(const std::string&, const std::string&,
                                          const ReadLimits&);
template Config<float> parse_config_text(const std::string&, const std::string&, const ReadLimits&);
template Config<double> load_config(const std::string&, const ReadLimits&);
template Config<float> load_config(const std::string&, const ReadLimits&);
template json tuning_to_json(const Tuning<double>&);
template json tuning_to_json(const Tuning<float>&);
template json solver_to_json(const SolverOptions<double>&);
template json solver_to_json(const SolverOptions<float>&);
template json config_to_json(const Config<double>&);
template json config_to_json(const Config<float>&);

}  // namespace dmpc::io
