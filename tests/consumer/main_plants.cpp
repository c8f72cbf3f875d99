// Links the plant modules dmpc::plants, dmpc::robots and dmpc::building like a user would,
// through their part headers and their umbrella headers, and checks results known without dmpc.
#include <dmpc/plants/building.hpp>
#include <dmpc/plants/four_tank.hpp>
#include <dmpc/plants/four_tank/closed_loop.hpp>
#include <dmpc/plants/four_tank/plant.hpp>
#include <dmpc/plants/robots.hpp>
#include <dmpc/plants/robots/fgm.hpp>
#include <dmpc/plants/robots/tracking.hpp>

#include <cmath>
#include <iostream>

int main() {
  namespace ft = dmpc::plants::four_tank;
  namespace rb = dmpc::plants::robots;
  int failures = 0;
  auto check = [&failures](bool ok, const char* what) {
    std::cout << (ok ? "ok   " : "FAIL ") << what << "\n";
    failures += ok ? 0 : 1;
  };

  // Tank 3 is fed by (1 - gamma_b) q_b only: at rest a3 sqrt(2 g h3) = (1 - gamma_b) q_b0.
  const ft::FourTankParameters p;
  const double in3 = (1.0 - p.gamma_b) * p.qb0 / p.a3;
  check(std::abs(ft::operating_point(p).h(2) - in3 * in3 / (2.0 * p.g)) < 1e-12, "four-tank h3^0");

  // Two samples of CMPC on the CVODE plant through the closed-loop driver.
  const auto model = ft::subsystem_model_zoh(p, ft::Pairing::QaToSubsystem1, 5.0);
  auto c = dmpc::make_controller(model, ft::make_tuning(model, ft::TuningOptions{}),
                                 dmpc::Scheme::Centralized);
  ft::ClosedLoopOptions o;
  o.samples = 2;
  const ft::ClosedLoopResult r = ft::run_closed_loop(*c, o);
  check(r.completed && r.samples.size() == 3 && r.samples.back().t_seconds == 10.0,
        "four-tank closed loop");

  // Eq. (35): P(k+1) = P(k) + Ts v(k).
  check(rb::robot_step(rb::Vec2(1, 2), rb::Vec2(3, 4), 0.5) == rb::Vec2(2.5, 4.0), "robot step");
  rb::validate_scheme(dmpc::Scheme::PlanningSet);

  // One zone heated by q: at rest q flows out through K_zo and through K_zw, K_wo in series.
  namespace bd = dmpc::plants::building;
  const bd::Parameters bp;
  const bd::Layout one = bd::Layout::line(1);  // four facade sides
  const double Kzo = bp.ventilation_conductance + 4 * bp.window_conductance;
  const double Kwo = bp.roof_floor_conductance + 4 * bp.facade_conductance;
  const double UA = Kzo + bp.zone_wall_conductance * Kwo / (bp.zone_wall_conductance + Kwo);
  const Eigen::VectorXd x = bd::steady_state(one, bp, 0.0, Eigen::VectorXd::Constant(1, 2.0));
  check(std::abs(x(0) - 2.0 / UA) < 1e-9, "building steady state");
  check(bd::model(bd::Layout::grid(2, 2), bp).subsystems() == 4, "building model");
  return failures == 0 ? 0 : 1;
}
