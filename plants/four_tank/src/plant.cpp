// Four-tank plant (paper section 5.1, eqs. 29-34), see plant.hpp for units and conventions.
#include <dmpc/plants/four_tank/plant.hpp>

#include <dmpc/model/discretize.hpp>

#include <cvode/cvode.h>
#include <nvector/nvector_serial.h>
#include <sundials/sundials_context.h>
#include <sunlinsol/sunlinsol_dense.h>
#include <sunmatrix/sunmatrix_dense.h>

#include <algorithm>
#include <cmath>
#include <cstdlib>
#include <iomanip>
#include <limits>
#include <sstream>
#include <type_traits>
#include <utility>

namespace dmpc {
namespace plants {
namespace four_tank {

namespace {

constexpr double kSecondsPerHour = 3600.0;

std::string num(double v) {
  std::ostringstream s;
  s << std::setprecision(12) << v;
  return s.str();
}

std::string vec(const Levels& h) {
  std::ostringstream s;
  s << std::setprecision(12) << "[" << h(0) << ", " << h(1) << ", " << h(2) << ", " << h(3) << "]";
  return s.str();
}

void require_positive(double v, const std::string& field) {
  if (!std::isfinite(v)) throw InvalidArgument(field, "is not finite (" + num(v) + ")");
  if (!(v > 0.0)) throw InvalidArgument(field, "must be > 0, is " + num(v));
}

void require_open_unit(double v, const std::string& field) {
  if (!std::isfinite(v)) throw InvalidArgument(field, "is not finite (" + num(v) + ")");
  if (!(v > 0.0 && v < 1.0)) throw InvalidArgument(field, "must be in (0, 1), is " + num(v));
}

void require_finite(double v, const std::string& field) {
  if (!std::isfinite(v)) throw InvalidArgument(field, "is not finite (" + num(v) + ")");
}

void require_seconds(double Ts_seconds, const std::string& field) {
  if (!(std::isfinite(Ts_seconds) && Ts_seconds > 0.0))
    throw InvalidArgument(field, "must be a finite sample time > 0 s, is " + num(Ts_seconds));
}

void validate_limits(const FourTankLimits& l, const std::string& prefix) {
  require_finite(l.qa_max, prefix + "qa_max");
  require_finite(l.qb_max, prefix + "qb_max");
  require_finite(l.q_min, prefix + "q_min");
  require_finite(l.level_min, prefix + "level_min");
  require_finite(l.level_max_tanks12, prefix + "level_max_tanks12");
  require_finite(l.level_max_tanks34, prefix + "level_max_tanks34");
  if (l.qa_max < l.q_min) throw InvalidArgument(prefix + "qa_max", "is below q_min");
  if (l.qb_max < l.q_min) throw InvalidArgument(prefix + "qb_max", "is below q_min");
  if (l.level_max_tanks12 < l.level_min)
    throw InvalidArgument(prefix + "level_max_tanks12", "is below level_min");
  if (l.level_max_tanks34 < l.level_min)
    throw InvalidArgument(prefix + "level_max_tanks34", "is below level_min");
}

const char* const kFlowNames[2] = {"q_a", "q_b"};

void require_finite_flows(const Flows& q) {
  for (int k = 0; k < 2; ++k)
    if (!std::isfinite(q(k)))
      throw InvalidArgument(kFlowNames[k], "is not finite (" + num(q(k)) + ")");
}

// Slope of the outflow term -(a_i/S) sqrt(2 g h_i) for h_i > 0: -(a_i/S) sqrt(g / (2 h_i)).
double outflow_slope(double a, double S, double g, double h) {
  return -(a / S) * std::sqrt(g / (2.0 * h));
}

// Index of tanks in a subsystem, plant order: subsystem 1 = tanks 1, 3; subsystem 2 = tanks 2, 4.
constexpr int kSubsystemTanks[2][2] = {{0, 2}, {1, 3}};
// Plant order index of the stacked subsystem-order state k: (x1, x3, x2, x4).
constexpr int kStateOrder[4] = {0, 2, 1, 3};

}  // namespace

// ---------------------------------------------------------------------------------------------

void FourTankParameters::validate() const {
  require_positive(a1, "a1");
  require_positive(a2, "a2");
  require_positive(a3, "a3");
  require_positive(a4, "a4");
  require_positive(S, "S");
  require_open_unit(gamma_a, "gamma_a");
  require_open_unit(gamma_b, "gamma_b");
  require_positive(g, "g");
  // Positive operating flows give positive operating levels, where the linearisation exists.
  require_positive(qa0, "qa0");
  require_positive(qb0, "qb0");
}

void FourTankLimits::validate() const { validate_limits(*this, ""); }

void SimulatorSettings::validate() const {
  require_positive(reltol, "reltol");
  require_positive(abstol_m, "abstol_m");
  if (max_steps < 1)
    throw InvalidArgument("max_steps", "must be >= 1, is " + std::to_string(max_steps));
  validate_limits(limits, "limits.");
}

LimitViolations check_limits(const FourTankLimits& limits, const Levels& h_m,
                             const Flows& q_m3_per_h) {
  LimitViolations v;
  const Flows qmax = limits.q_max();
  for (int k = 0; k < 2; ++k) {
    const double q = q_m3_per_h(k);
    v.flow[static_cast<size_t>(k)] = !(q >= limits.q_min && q <= qmax(k));  // NaN counts
  }
  const Levels hmax = limits.level_max();
  for (int i = 0; i < 4; ++i) {
    const double h = h_m(i);
    v.level[static_cast<size_t>(i)] = !(h >= limits.level_min && h <= hmax(i));
  }
  return v;
}

// ---------------------------------------------------------------------------------------------
// Eq. (29)

Levels rhs(const FourTankParameters& p, const Levels& h, const Flows& q) {
  // Torricelli outflow of each tank [m^3/h]; an empty tank (h <= 0) has none.
  const double c = std::sqrt(2.0 * p.g);
  const double out1 = p.a1 * c * std::sqrt(std::max(h(0), 0.0));
  const double out2 = p.a2 * c * std::sqrt(std::max(h(1), 0.0));
  const double out3 = p.a3 * c * std::sqrt(std::max(h(2), 0.0));
  const double out4 = p.a4 * c * std::sqrt(std::max(h(3), 0.0));
  const double qa = q(0), qb = q(1);
  Levels d;
  d(0) = (-out1 + out3 + p.gamma_a * qa) / p.S;
  d(1) = (-out2 + out4 + p.gamma_b * qb) / p.S;
  d(2) = (-out3 + (1.0 - p.gamma_b) * qb) / p.S;
  d(3) = (-out4 + (1.0 - p.gamma_a) * qa) / p.S;
  return d;
}

OperatingPoint operating_point(const FourTankParameters& p) {
  p.validate();
  // Steady state of (29): each tank's outflow a_i sqrt(2 g h_i) equals its inflow, so
  // h_i = (inflow_i / a_i)^2 / (2 g). Tanks 3 and 4 are fed by the pumps only; tanks 1 and 2
  // additionally by the outflow of tanks 3 and 4, which at steady state equals their inflow.
  const double two_g = 2.0 * p.g;
  const double in3 = (1.0 - p.gamma_b) * p.qb0;
  const double in4 = (1.0 - p.gamma_a) * p.qa0;
  const double in1 = p.gamma_a * p.qa0 + in3;
  const double in2 = p.gamma_b * p.qb0 + in4;
  auto level = [&](double inflow, double a) {
    const double r = inflow / a;
    return r * r / two_g;
  };
  OperatingPoint op;
  op.h = Levels(level(in1, p.a1), level(in2, p.a2), level(in3, p.a3), level(in4, p.a4));
  op.q = Flows(p.qa0, p.qb0);
  return op;
}

Jacobian jacobian(const FourTankParameters& p, const Levels& h, const Flows& q) {
  p.validate();
  for (int i = 0; i < 4; ++i) {
    const std::string f = detail::indexed("h", i);
    require_finite(h(i), f);
    if (!(h(i) > 0.0))
      throw InvalidArgument(f,
                            "must be > 0: the outflow sqrt(h) has no derivative at an empty "
                            "tank (is " +
                                num(h(i)) + " m)");
  }
  require_finite_flows(q);
  const Eigen::Vector4d a = p.outlet_areas();
  Jacobian J;
  J.A.setZero();
  for (int i = 0; i < 4; ++i) J.A(i, i) = outflow_slope(a(i), p.S, p.g, h(i));
  // Tanks 3 and 4 drain into tanks 1 and 2.
  J.A(0, 2) = -J.A(2, 2);
  J.A(1, 3) = -J.A(3, 3);
  J.B << p.gamma_a / p.S, 0.0, 0.0, p.gamma_b / p.S, 0.0, (1.0 - p.gamma_b) / p.S,
      (1.0 - p.gamma_a) / p.S, 0.0;
  return J;
}

Eigen::Vector4d time_constants_hours(const FourTankParameters& p) {
  const OperatingPoint op = operating_point(p);  // validates
  const Eigen::Vector4d a = p.outlet_areas();
  Eigen::Vector4d tau;
  // Corrected form of the tau under eq. (32): (S/a_i) sqrt(2 h_i^0 / g).
  for (int i = 0; i < 4; ++i) tau(i) = (p.S / a(i)) * std::sqrt(2.0 * op.h(i) / p.g);
  return tau;
}

LinearModel linearize(const FourTankParameters& p) {
  const Eigen::Vector4d tau = time_constants_hours(p);
  LinearModel m;
  // Eq. (32) with the corrected time constants.
  m.A = dmpc::Matrix<double>::Zero(4, 4);
  m.A(0, 0) = -1.0 / tau(0);
  m.A(0, 2) = 1.0 / tau(2);
  m.A(1, 1) = -1.0 / tau(1);
  m.A(1, 3) = 1.0 / tau(3);
  m.A(2, 2) = -1.0 / tau(2);
  m.A(3, 3) = -1.0 / tau(3);
  m.B = dmpc::Matrix<double>::Zero(4, 2);
  m.B(0, 0) = p.gamma_a / p.S;
  m.B(1, 1) = p.gamma_b / p.S;
  m.B(2, 1) = (1.0 - p.gamma_b) / p.S;
  m.B(3, 0) = (1.0 - p.gamma_a) / p.S;
  m.C = dmpc::Matrix<double>::Zero(2, 4);
  m.C(0, 0) = 1.0;
  m.C(1, 1) = 1.0;
  return m;
}

std::optional<double> nonminimum_phase_zero_per_hour(const FourTankParameters& p) {
  const Eigen::Vector4d tau = time_constants_hours(p);  // validates
  const double eta = (1.0 - p.gamma_a) * (1.0 - p.gamma_b) / (p.gamma_a * p.gamma_b);
  if (!(eta > 1.0)) return std::nullopt;  // gamma_a + gamma_b >= 1: both zeros are stable
  // tau_3 tau_4 s^2 + (tau_3 + tau_4) s + (1 - eta) = 0; the product of the roots is negative,
  // so exactly one is positive. Written as 2c / (-b - sqrt(b^2 - 4ac)) to avoid cancellation.
  const double a = tau(2) * tau(3), b = tau(2) + tau(3), c = 1.0 - eta;
  return 2.0 * c / (-b - std::sqrt(b * b - 4.0 * a * c));
}

// ---------------------------------------------------------------------------------------------
// Eqs. (33)-(34)

const char* to_string(Pairing pairing) {
  switch (pairing) {
    case Pairing::QaToSubsystem1: return "QaToSubsystem1";
    case Pairing::QbToSubsystem1: return "QbToSubsystem1";
  }
  return "?";
}

int owned_pump(int subsystem, Pairing pairing) {
  if (subsystem != 0 && subsystem != 1)
    throw InvalidArgument("subsystem", "must be 0 or 1, is " + std::to_string(subsystem));
  const int first = pairing == Pairing::QaToSubsystem1 ? 0 : 1;
  return subsystem == 0 ? first : 1 - first;
}

Eigen::Vector4d states_to_subsystem_order(const Eigen::Vector4d& plant_order) {
  Eigen::Vector4d s;
  for (int k = 0; k < 4; ++k) s(k) = plant_order(kStateOrder[k]);
  return s;
}

Eigen::Vector4d states_to_plant_order(const Eigen::Vector4d& subsystem_order) {
  Eigen::Vector4d x;
  for (int k = 0; k < 4; ++k) x(kStateOrder[k]) = subsystem_order(k);
  return x;
}

Eigen::Vector2d inputs_to_subsystem_order(const Eigen::Vector2d& plant_order, Pairing pairing) {
  return {plant_order(owned_pump(0, pairing)), plant_order(owned_pump(1, pairing))};
}

Eigen::Vector2d inputs_to_plant_order(const Eigen::Vector2d& subsystem_order, Pairing pairing) {
  Eigen::Vector2d u;
  u(owned_pump(0, pairing)) = subsystem_order(0);
  u(owned_pump(1, pairing)) = subsystem_order(1);
  return u;
}

dmpc::Matrix<double> state_permutation() {
  dmpc::Matrix<double> P = dmpc::Matrix<double>::Zero(4, 4);
  for (int k = 0; k < 4; ++k) P(k, kStateOrder[k]) = 1.0;
  return P;
}

dmpc::Matrix<double> input_permutation(Pairing pairing) {
  dmpc::Matrix<double> P = dmpc::Matrix<double>::Zero(2, 2);
  for (int i = 0; i < 2; ++i) P(i, owned_pump(i, pairing)) = 1.0;
  return P;
}

dmpc::CoupledModel<double> subsystem_model(const FourTankParameters& p, Pairing pairing) {
  const LinearModel c = linearize(p);
  // Subsystem i keeps the rows/columns of its two tanks; B_ij is the column of the pump that
  // subsystem j owns, restricted to subsystem i's tanks (eqs. 33-34). A has no entries between
  // the two subsystems' tanks, so the split is exact.
  std::vector<dmpc::Subsystem<double>> subs(2);
  for (int i = 0; i < 2; ++i) {
    auto& s = subs[static_cast<size_t>(i)];
    const int* tanks = kSubsystemTanks[i];
    s.A.resize(2, 2);
    for (int r = 0; r < 2; ++r)
      for (int k = 0; k < 2; ++k) s.A(r, k) = c.A(tanks[r], tanks[k]);
    for (int j = 0; j < 2; ++j) {
      dmpc::Matrix<double> Bij(2, 1);
      for (int r = 0; r < 2; ++r) Bij(r, 0) = c.B(tanks[r], owned_pump(j, pairing));
      s.B.push_back(std::move(Bij));
    }
    s.C = dmpc::Matrix<double>::Zero(1, 2);
    s.C(0, 0) = 1.0;  // output: the lower tank's level (h1 or h2)
  }
  return dmpc::make_model(std::move(subs));
}

dmpc::CoupledModel<double> subsystem_model_zoh(const FourTankParameters& p, Pairing pairing,
                                               double Ts_seconds) {
  require_seconds(Ts_seconds, "Ts_seconds");
  return dmpc::discretize_zoh(subsystem_model(p, pairing), Ts_seconds / kSecondsPerHour);
}

dmpc::CoupledModel<double> centralized_model(const FourTankParameters& p) {
  const LinearModel c = linearize(p);
  return dmpc::make_single_model(c.A, c.B, c.C);
}

dmpc::CoupledModel<double> centralized_model_zoh(const FourTankParameters& p, double Ts_seconds) {
  require_seconds(Ts_seconds, "Ts_seconds");
  return dmpc::discretize_zoh(centralized_model(p), Ts_seconds / kSecondsPerHour);
}

// ---------------------------------------------------------------------------------------------

Eigen::Vector2d setpoint(double t_seconds) {
  if (!(t_seconds >= 0.0))
    throw InvalidArgument("t_seconds", "must be finite and >= 0, is " + num(t_seconds));
  if (!std::isfinite(t_seconds)) throw InvalidArgument("t_seconds", "is not finite");
  // Conventions section 6: a switch takes effect after its boundary.
  if (t_seconds <= 1000.0) return {0.65, 0.65};
  if (t_seconds <= 3000.0) return {0.30, 0.30};
  return {0.50, 0.75};
}

// ---------------------------------------------------------------------------------------------
// Simulator

namespace {

struct ContextDeleter {
  void operator()(SUNContext c) const { SUNContext_Free(&c); }
};
struct VectorDeleter {
  void operator()(N_Vector v) const { N_VDestroy(v); }
};
struct MatrixDeleter {
  void operator()(SUNMatrix m) const { SUNMatDestroy(m); }
};
struct LinSolDeleter {
  void operator()(SUNLinearSolver s) const { SUNLinSolFree(s); }
};
struct CvodeDeleter {
  void operator()(void* mem) const { CVodeFree(&mem); }
};

using ContextPtr = std::unique_ptr<std::remove_pointer_t<SUNContext>, ContextDeleter>;
using VectorPtr = std::unique_ptr<std::remove_pointer_t<N_Vector>, VectorDeleter>;
using MatrixPtr = std::unique_ptr<std::remove_pointer_t<SUNMatrix>, MatrixDeleter>;
using LinSolPtr = std::unique_ptr<std::remove_pointer_t<SUNLinearSolver>, LinSolDeleter>;
using CvodePtr = std::unique_ptr<void, CvodeDeleter>;

void check_setup(int flag, const char* call) {
  if (flag < 0)
    throw std::runtime_error(std::string("dmpc::plants::four_tank: CVODE setup: ") + call +
                             " failed with flag " + std::to_string(flag));
}

template <typename T>
T* check_created(T* p, const char* call) {
  if (p == nullptr)
    throw std::runtime_error(std::string("dmpc::plants::four_tank: CVODE setup: ") + call +
                             " returned NULL");
  return p;
}

std::string flag_name(int flag) {
  // CVodeGetReturnFlagName hands back a malloc'd string (SUNDIALS 6).
  char* name = CVodeGetReturnFlagName(flag);
  if (name == nullptr) return "flag " + std::to_string(flag);
  std::string s = std::string(name) + " (" + std::to_string(flag) + ")";
  std::free(name);  // NOLINT(cppcoreguidelines-no-malloc): SUNDIALS allocated it with malloc
  return s;
}

}  // namespace

struct FourTankSimulator::Impl {
  FourTankParameters p;
  SimulatorSettings s;
  Levels h = Levels::Zero();
  double t_s = 0.0;
  Flows q = Flows::Zero();  // flows of the interval being integrated (read by the RHS)
  bool need_reinit = true;  // flows changed / state reset / after a failure
  double t_reinit_s = 0.0;  // wall time [s] of CVODE's t = 0 (the last re-initialisation)
  double t_cvode_h = 0.0;   // CVODE's current time [h] since the last re-initialisation
  LimitViolations last;
  long flow_violations = 0, level_violations = 0, steps = 0, cvode_steps = 0;
  std::string cvode_message;  // last message from CVODE's error handler

  // Declaration order matters: destroyed in reverse, the integrator before the objects it uses
  // and the context last.
  ContextPtr ctx;
  VectorPtr y;
  MatrixPtr J;
  LinSolPtr ls;
  CvodePtr mem;

  static int rhs_fn(sunrealtype, N_Vector y, N_Vector ydot, void* data) {
    const auto* self = static_cast<const Impl*>(data);
    const double* yv = N_VGetArrayPointer(y);
    double* dv = N_VGetArrayPointer(ydot);
    for (int i = 0; i < 4; ++i)
      if (!std::isfinite(yv[i])) return 1;  // recoverable: CVODE retries with a smaller step
    const Levels d = rhs(self->p, Eigen::Map<const Levels>(yv), self->q);
    for (int i = 0; i < 4; ++i) dv[i] = d(i);
    return 0;
  }

  // Newton-iteration matrix only, so it may differ from the true Jacobian where that does not
  // exist: at h_i <= 0 the clamped outflow is constant (slope 0); for tiny h_i > 0 the slope is
  // evaluated at no less than 1e-20 m to stay finite.
  static int jac_fn(sunrealtype, N_Vector y, N_Vector, SUNMatrix Jm, void* data, N_Vector, N_Vector,
                    N_Vector) {
    const auto* self = static_cast<const Impl*>(data);
    const double* yv = N_VGetArrayPointer(y);
    const Eigen::Vector4d a = self->p.outlet_areas();
    double slope[4];
    for (int i = 0; i < 4; ++i) {
      if (!std::isfinite(yv[i])) return 1;
      slope[i] = yv[i] > 0.0 ? outflow_slope(a(i), self->p.S, self->p.g, std::max(yv[i], 1e-20))
                             : 0.0;
    }
    for (sunindextype r = 0; r < 4; ++r)
      for (sunindextype c = 0; c < 4; ++c) SM_ELEMENT_D(Jm, r, c) = 0.0;
    for (sunindextype i = 0; i < 4; ++i) SM_ELEMENT_D(Jm, i, i) = slope[i];
    SM_ELEMENT_D(Jm, 0, 2) = -slope[2];
    SM_ELEMENT_D(Jm, 1, 3) = -slope[3];
    return 0;
  }

  // The signature is SUNDIALS' CVErrHandlerFn (a non-const msg).
  // NOLINTNEXTLINE(readability-non-const-parameter)
  static void err_fn(int, const char* module, const char* function, char* msg, void* data) {
    // Keep the message for the exception instead of printing it; must not throw into C.
    try {
      auto* self = static_cast<Impl*>(data);
      self->cvode_message = std::string(module ? module : "") + "::" + (function ? function : "") +
                            ": " + (msg ? msg : "");
    } catch (...) {
    }
  }

  void setup() {
    SUNContext c = nullptr;
    check_setup(SUNContext_Create(nullptr, &c), "SUNContext_Create");
    ctx.reset(c);
    y.reset(check_created(N_VNew_Serial(4, ctx.get()), "N_VNew_Serial"));
    write_y(h);
    mem.reset(check_created(CVodeCreate(CV_BDF, ctx.get()), "CVodeCreate"));
    check_setup(CVodeSetErrHandlerFn(mem.get(), &Impl::err_fn, this), "CVodeSetErrHandlerFn");
    check_setup(CVodeInit(mem.get(), &Impl::rhs_fn, 0.0, y.get()), "CVodeInit");
    check_setup(CVodeSetUserData(mem.get(), this), "CVodeSetUserData");
    check_setup(CVodeSStolerances(mem.get(), s.reltol, s.abstol_m), "CVodeSStolerances");
    J.reset(check_created(SUNDenseMatrix(4, 4, ctx.get()), "SUNDenseMatrix"));
    ls.reset(check_created(SUNLinSol_Dense(y.get(), J.get(), ctx.get()), "SUNLinSol_Dense"));
    check_setup(CVodeSetLinearSolver(mem.get(), ls.get(), J.get()), "CVodeSetLinearSolver");
    if (s.analytic_jacobian) check_setup(CVodeSetJacFn(mem.get(), &Impl::jac_fn), "CVodeSetJacFn");
    check_setup(CVodeSetMaxNumSteps(mem.get(), s.max_steps), "CVodeSetMaxNumSteps");
  }

  // Writes the levels into the CVODE state vector y: not const in meaning, although y is only
  // a handle.
  // NOLINTNEXTLINE(readability-make-member-function-const)
  void write_y(const Levels& v) {
    double* yv = N_VGetArrayPointer(y.get());
    for (int i = 0; i < 4; ++i) yv[i] = v(i);
  }
  Levels read_y() const {
    const double* yv = N_VGetArrayPointer(y.get());
    return Levels(yv[0], yv[1], yv[2], yv[3]);
  }

  [[noreturn]] void fail(const std::string& why, int flag, double t_fail_s, const Levels& state,
                         double t_end_s, const Flows& q_now) {
    need_reinit = true;  // CVODE's history no longer matches the (unchanged) state
    std::ostringstream m;
    m << std::setprecision(12) << "dmpc::plants::four_tank: integration failed at t = " << t_fail_s
      << " s (interval [" << t_s << ", " << t_end_s << "] s): " << why
      << "; state h = " << vec(state) << " m; flows q = [" << q_now(0) << ", " << q_now(1)
      << "] m^3/h";
    if (!cvode_message.empty()) m << "; CVODE says: " << cvode_message;
    throw IntegrationError(m.str(), t_fail_s, state, flag);
  }

  void step(const Flows& q_new, double dt_s) {
    require_finite_flows(q_new);
    if (!(std::isfinite(dt_s) && dt_s > 0.0))
      throw InvalidArgument("dt_seconds", "must be finite and > 0 s, is " + num(dt_s));
    // The RHS is discontinuous in time where the flows change: restart the multistep history
    // there instead of integrating across the jump.
    if (need_reinit || q_new(0) != q(0) || q_new(1) != q(1)) {
      q = q_new;
      write_y(h);
      check_setup(CVodeReInit(mem.get(), 0.0, y.get()), "CVodeReInit");
      t_reinit_s = t_s;
      t_cvode_h = 0.0;
      need_reinit = false;
    }
    const double t_end_s = t_s + dt_s;
    const double tout_h = t_cvode_h + dt_s / kSecondsPerHour;
    cvode_message.clear();
    check_setup(CVodeSetStopTime(mem.get(), tout_h), "CVodeSetStopTime");
    long nst0 = 0, nst1 = 0;
    CVodeGetNumSteps(mem.get(), &nst0);
    sunrealtype tret = t_cvode_h;
    const int flag = CVode(mem.get(), tout_h, y.get(), &tret, CV_NORMAL);
    CVodeGetNumSteps(mem.get(), &nst1);
    cvode_steps += nst1 - nst0;
    const Levels out = read_y();
    const double t_fail_s = t_reinit_s + tret * kSecondsPerHour;
    if (flag < 0) fail("CVode returned " + flag_name(flag), flag, t_fail_s, out, t_end_s, q_new);
    if (!out.allFinite()) fail("non-finite state", flag, t_fail_s, out, t_end_s, q_new);
    h = out;
    t_s = t_end_s;
    t_cvode_h = tout_h;
    ++steps;
    last = check_limits(s.limits, h, q_new);
    if (last.any_flow()) ++flow_violations;
    if (last.any_level()) ++level_violations;
  }
};

FourTankSimulator::FourTankSimulator(const FourTankParameters& p, const SimulatorSettings& s)
    : FourTankSimulator(p, operating_point(p).h, s) {}

FourTankSimulator::FourTankSimulator(const FourTankParameters& p, const Levels& h_initial_m,
                                     const SimulatorSettings& s)
    : impl_(std::make_unique<Impl>()) {
  p.validate();
  s.validate();
  for (int i = 0; i < 4; ++i) {
    const std::string f = detail::indexed("h_initial_m", i);
    require_finite(h_initial_m(i), f);
    if (h_initial_m(i) < 0.0) throw InvalidArgument(f, "a level cannot be negative");
  }
  impl_->p = p;
  impl_->s = s;
  impl_->h = h_initial_m;
  impl_->q = Flows(p.qa0, p.qb0);
  impl_->setup();
}

FourTankSimulator::~FourTankSimulator() = default;
FourTankSimulator::FourTankSimulator(FourTankSimulator&&) noexcept = default;
FourTankSimulator& FourTankSimulator::operator=(FourTankSimulator&&) noexcept = default;

const Levels& FourTankSimulator::step(const Flows& q_m3_per_h, double dt_seconds) {
  impl_->step(q_m3_per_h, dt_seconds);
  return impl_->h;
}

void FourTankSimulator::reset(const Levels& h_m, double t_seconds) {
  for (int i = 0; i < 4; ++i) {
    const std::string f = detail::indexed("h_m", i);
    require_finite(h_m(i), f);
    if (h_m(i) < 0.0) throw InvalidArgument(f, "a level cannot be negative");
  }
  require_finite(t_seconds, "t_seconds");
  impl_->h = h_m;
  impl_->t_s = t_seconds;
  impl_->need_reinit = true;
}

const Levels& FourTankSimulator::levels() const { return impl_->h; }
double FourTankSimulator::time_seconds() const { return impl_->t_s; }
const FourTankParameters& FourTankSimulator::parameters() const { return impl_->p; }
const SimulatorSettings& FourTankSimulator::settings() const { return impl_->s; }
const LimitViolations& FourTankSimulator::last_violations() const { return impl_->last; }
long FourTankSimulator::flow_violation_steps() const { return impl_->flow_violations; }
long FourTankSimulator::level_violation_steps() const { return impl_->level_violations; }
long FourTankSimulator::steps() const { return impl_->steps; }
long FourTankSimulator::cvode_steps() const { return impl_->cvode_steps; }

}  // namespace four_tank
}  // namespace plants
}  // namespace dmpc
