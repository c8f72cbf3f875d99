// Tests of the building plant module. Every expected value comes from the test's own
// arithmetic: the conductance network written out by hand, the neighbours of a grid cell
// counted here, the exact ZOH of the stacked plant by a dense matrix exponential, and metrics
// on inputs small enough to integrate by hand.
#include <dmpc/control/controller.hpp>
#include <dmpc/plants/building.hpp>

#include <gtest/gtest.h>

#include <unsupported/Eigen/MatrixFunctions>

#include <algorithm>
#include <cmath>
#include <iostream>
#include <limits>
#include <set>
#include <vector>

#include "support/expect_field.hpp"

namespace {

namespace bd = dmpc::plants::building;
using dmpc::Index;
using dmpc_test::expect_field;
using Eigen::MatrixXd;
using Eigen::VectorXd;

// The test's own count of the grid neighbours of (r, c) (4-neighbourhood).
Index hand_neighbours(Index rows, Index cols, Index r, Index c) {
  return (r > 0) + (r + 1 < rows) + (c > 0) + (c + 1 < cols);
}

// Zone-outdoor and wall-outdoor conductances of a zone with e facade sides [kW/K].
double hand_Kzo(const bd::Parameters& p, Index e) {
  return p.ventilation_conductance + static_cast<double>(e) * p.window_conductance;
}
double hand_Kwo(const bd::Parameters& p, Index e) {
  return p.roof_floor_conductance + static_cast<double>(e) * p.facade_conductance;
}

// Stacked disturbance matrix as a dense matrix (total_states x zones).
MatrixXd dense_F(const dmpc::CoupledModel<double>& m) { return MatrixXd(m.sparse_F()); }

// Fixed point of x = A x + B u + F w of a discrete model.
VectorXd fixed_point(const dmpc::CoupledModel<double>& m, const VectorXd& u, const VectorXd& w) {
  const MatrixXd A = m.stacked_A();
  const MatrixXd I = MatrixXd::Identity(A.rows(), A.cols());
  return (I - A).fullPivLu().solve(m.stacked_B() * u + dense_F(m) * w);
}

// ---------------------------------------------------------------------------------------------
// Analytic heat balance of a line of two zones

TEST(Building, TwoZoneSteadyStateByHand) {
  const bd::Parameters p;
  const bd::Layout layout = bd::Layout::line(2);
  const double To = -3.0, q0 = 2.0, q1 = 0.5;
  // Each zone has one neighbour, so three facade sides (north, south, its end).
  const double Kzo = hand_Kzo(p, 3), Kwo = hand_Kwo(p, 3);
  const double Kzw = p.zone_wall_conductance, Kzz = p.interior_wall_conductance;
  // Heat balance of the nodes (Tz0, Tw0, Tz1, Tw1) [kW]: sum of the flows in = 0.
  Eigen::Matrix4d K;
  K << Kzw + Kzo + Kzz, -Kzw, -Kzz, 0,  //
      -Kzw, Kzw + Kwo, 0, 0,            //
      -Kzz, 0, Kzw + Kzo + Kzz, -Kzw,   //
      0, 0, -Kzw, Kzw + Kwo;
  const Eigen::Vector4d rhs(q0 + Kzo * To, Kwo * To, q1 + Kzo * To, Kwo * To);
  const Eigen::Vector4d x_hand = K.fullPivLu().solve(rhs);
  // The heated zone is warmer than the other one, both warmer than outdoors.
  ASSERT_GT(x_hand(0), x_hand(2));
  ASSERT_GT(x_hand(2), To);

  const VectorXd q = Eigen::Vector2d(q0, q1);
  const VectorXd x = bd::steady_state(layout, p, To, q);
  ASSERT_EQ(x.size(), 4);
  EXPECT_LT((x - x_hand).cwiseAbs().maxCoeff(), 1e-10) << x.transpose();

  // Every derivative of the continuous model is zero there.
  const auto c = bd::continuous_model(layout, p);
  const VectorXd w = VectorXd::Constant(2, To);
  const VectorXd dx = c.stacked_A() * x_hand + c.stacked_B() * q + dense_F(c) * w;
  EXPECT_LT(dx.cwiseAbs().maxCoeff(), 1e-12) << dx.transpose();

  // ... and it is the fixed point of the discrete model (600 s).
  const auto d = bd::model(layout, p);
  ASSERT_TRUE(d.is_discrete());
  EXPECT_DOUBLE_EQ(*d.sample_time(), 600.0 / 3600.0);
  const VectorXd xd = fixed_point(d, q, w);
  EXPECT_LT((xd - x_hand).cwiseAbs().maxCoeff(), 1e-8) << xd.transpose();

  // The core's ZOH alone keeps only each zone's own F block, which loses the outdoor heat that
  // reaches a zone through its neighbour within the sample: its fixed point is off (model()
  // sums those blocks, which is why the one above holds).
  const auto core = dmpc::discretize_zoh(c, 600.0 / 3600.0);
  const double core_err = (fixed_point(core, q, w) - x_hand).cwiseAbs().maxCoeff();
  std::cout << "two zones: fixed point of discretize_zoh alone - steady state, max |.| [K]: "
            << core_err << "\n";
  EXPECT_GT(core_err, 1e-3);
}

// The discrete model of a line of three against the exact ZOH of the stacked plant (a dense
// matrix exponential here), the outdoor temperature one column acting on every zone. The
// neighbour pattern keeps the blocks of neighbours and adds the fill-in between zones 0 and 2
// to the block of their common neighbour 1; the Exact pattern keeps everything. Both have the
// exact response to T_out, and every row of [A_d, F_d] sums to one.
TEST(Building, DiscreteModelAgainstExactZohOfSmallLine) {
  const bd::Parameters p;
  const bd::Layout layout = bd::Layout::line(3);
  const auto c = bd::continuous_model(layout, p);
  const double Ts = 600.0 / 3600.0;
  const Index n = c.total_states(), m = c.total_inputs();
  MatrixXd M = MatrixXd::Zero(n + m + 1, n + m + 1);
  M.topLeftCorner(n, n) = c.stacked_A() * Ts;
  M.block(0, n, n, m) = c.stacked_B() * Ts;
  M.block(0, n + m, n, 1) = dense_F(c).rowwise().sum() * Ts;
  const MatrixXd E = M.exp();
  const MatrixXd Ae = E.topLeftCorner(n, n), Be = E.block(0, n, n, m);
  const VectorXd Fe = E.block(0, n + m, n, 1);
  ASSERT_GT(Ae.block(0, 4, 2, 2).cwiseAbs().maxCoeff(), 1e-6);  // real fill-in between 0 and 2

  const auto d = bd::model(layout, p);
  const MatrixXd Ad = d.stacked_A(), Bd = d.stacked_B();
  auto blk = [](const MatrixXd& X, Index i, Index j) { return X.block(2 * i, 2 * j, 2, 2); };
  auto near = [](const MatrixXd& X, const MatrixXd& Y) { return (X - Y).cwiseAbs().maxCoeff(); };
  for (Index i = 0; i < 3; ++i) EXPECT_LT(near(blk(Ad, i, i), blk(Ae, i, i)), 1e-12) << i;
  EXPECT_LT(near(blk(Ad, 1, 0), blk(Ae, 1, 0)), 1e-12);
  EXPECT_LT(near(blk(Ad, 1, 2), blk(Ae, 1, 2)), 1e-12);
  EXPECT_LT(near(blk(Ad, 0, 1), blk(Ae, 0, 1) + blk(Ae, 0, 2)), 1e-12);
  EXPECT_LT(near(blk(Ad, 2, 1), blk(Ae, 2, 1) + blk(Ae, 2, 0)), 1e-12);
  EXPECT_EQ(blk(Ad, 0, 2).cwiseAbs().maxCoeff(), 0.0);
  EXPECT_EQ(blk(Ad, 2, 0).cwiseAbs().maxCoeff(), 0.0);
  for (Index i = 0; i < 3; ++i)
    for (Index j = 0; j < 3; ++j) {
      if (std::abs(i - j) <= 1) {
        EXPECT_LT(near(Bd.block(2 * i, j, 2, 1), Be.block(2 * i, j, 2, 1)), 1e-12) << i << j;
      } else {
        EXPECT_EQ(Bd.block(2 * i, j, 2, 1).cwiseAbs().maxCoeff(), 0.0);
      }
    }
  EXPECT_LT(near(dense_F(d).rowwise().sum(), Fe), 1e-12);
  const VectorXd rows = Ad.rowwise().sum() + dense_F(d).rowwise().sum();
  EXPECT_LT((rows.array() - 1.0).abs().maxCoeff(), 1e-14);

  dmpc::ZohOptions exact;
  exact.pattern = dmpc::ZohPattern::Exact;
  const auto de = bd::model(layout, p, 600.0, exact);
  EXPECT_LT(near(de.stacked_A(), Ae), 1e-12);
  EXPECT_LT(near(de.stacked_B(), Be), 1e-12);
  EXPECT_LT(near(dense_F(de).rowwise().sum(), Fe), 1e-12);
}

// The discrete fixed point against the continuous steady state on a 3 x 4 grid: exact with the
// Exact pattern, within the dropped fill-in with the neighbour pattern (default).
TEST(Building, DiscreteFixedPointOfGrid) {
  const bd::Parameters p;
  const bd::Layout layout = bd::Layout::grid(3, 4);
  VectorXd q(12);
  for (Index i = 0; i < 12; ++i) q(i) = 0.5 + 0.3 * static_cast<double>(i % 5);
  const double To = -4.0;
  const VectorXd w = VectorXd::Constant(12, To);
  const VectorXd xs = bd::steady_state(layout, p, To, q);
  dmpc::ZohOptions exact;
  exact.pattern = dmpc::ZohPattern::Exact;
  const double err_exact =
      (fixed_point(bd::model(layout, p, 600.0, exact), q, w) - xs).cwiseAbs().maxCoeff();
  EXPECT_LT(err_exact, 1e-8);
  const auto d = bd::model(layout, p);
  const double err_nbr = (fixed_point(d, q, w) - xs).cwiseAbs().maxCoeff();
  // The core's neighbour pattern alone drops the fill-in and each zone's neighbours' F blocks.
  const auto core = dmpc::discretize_zoh(bd::continuous_model(layout, p), 600.0 / 3600.0);
  const double err_core = (fixed_point(core, q, w) - xs).cwiseAbs().maxCoeff();
  std::cout << "3x4 grid: discrete fixed point - steady state, max |.| [K]: exact " << err_exact
            << ", neighbour pattern " << err_nbr << ", discretize_zoh alone " << err_core << "\n";
  EXPECT_LT(err_nbr, 0.05);
  EXPECT_GT(err_core, 0.1);
  // Without heating the building at T_out stays there (rows of [A_d, F_d] sum to one).
  const VectorXd x0 = fixed_point(d, VectorXd::Zero(12), w);
  EXPECT_LT((x0.array() - To).abs().maxCoeff(), 1e-10);
}

TEST(Building, ContinuousBlocksByHand) {
  const bd::Parameters p;
  const bd::Layout layout = bd::Layout::grid(3, 4);
  const auto c = bd::continuous_model(layout, p);
  ASSERT_FALSE(c.is_discrete());
  ASSERT_TRUE(c.state_coupled());
  // Corner zone 0: two neighbours (1, 4), two facade sides.
  const double Kzo = hand_Kzo(p, 2), Kwo = hand_Kwo(p, 2);
  const double Cz = p.zone_capacity, Cw = p.wall_capacity, Kzw = p.zone_wall_conductance;
  const auto& s = c.subsystem(0);
  EXPECT_NEAR(s.A(0, 0), -(Kzw + Kzo + 2 * p.interior_wall_conductance) / Cz, 1e-15);
  EXPECT_NEAR(s.A(0, 1), Kzw / Cz, 1e-15);
  EXPECT_NEAR(s.A(1, 0), Kzw / Cw, 1e-15);
  EXPECT_NEAR(s.A(1, 1), -(Kzw + Kwo) / Cw, 1e-15);
  EXPECT_NEAR(c.own_input(0)(0, 0), 1.0 / Cz, 1e-15);
  EXPECT_EQ(c.own_input(0)(1, 0), 0.0);
  EXPECT_NEAR(s.F(0, 0), Kzo / Cz, 1e-15);
  EXPECT_NEAR(s.F(1, 0), Kwo / Cw, 1e-15);
  EXPECT_EQ(s.C(0, 0), 1.0);
  EXPECT_EQ(s.C(0, 1), 0.0);
  const auto* a01 = c.state_block(0, 1);
  ASSERT_NE(a01, nullptr);
  EXPECT_NEAR((*a01)(0, 0), p.interior_wall_conductance / Cz, 1e-15);
  EXPECT_EQ((*a01)(0, 1), 0.0);
  EXPECT_EQ((*a01)(1, 0), 0.0);
  EXPECT_EQ((*a01)(1, 1), 0.0);
  EXPECT_EQ(c.state_block(0, 5), nullptr);  // diagonal neighbour: no shared wall
  // Every node at the outdoor temperature is at rest: each row of [A, F] sums to zero (the
  // interior walls and the zone-wall surfaces move no heat between equal temperatures).
  const VectorXd rowsum = c.stacked_A().rowwise().sum() + dense_F(c).rowwise().sum();
  EXPECT_LT(rowsum.cwiseAbs().maxCoeff(), 1e-14);
}

// ---------------------------------------------------------------------------------------------
// Energy conservation

TEST(Building, SteadyStateHeatingEqualsLossToOutdoors) {
  const bd::Parameters p;
  for (const bd::Layout& layout : {bd::Layout::line(2), bd::Layout::grid(3, 4)}) {
    const Index N = layout.zones();
    VectorXd q(N);
    for (Index i = 0; i < N; ++i) q(i) = 0.3 + 0.2 * static_cast<double>(i);
    const double To = -5.0;
    const VectorXd x = bd::steady_state(layout, p, To, q);
    double loss = 0.0;
    for (Index r = 0; r < layout.rows; ++r)
      for (Index cc = 0; cc < layout.cols; ++cc) {
        const Index i = r * layout.cols + cc;
        const Index e = 4 - hand_neighbours(layout.rows, layout.cols, r, cc);
        loss += hand_Kzo(p, e) * (x(2 * i) - To) + hand_Kwo(p, e) * (x(2 * i + 1) - To);
      }
    EXPECT_NEAR(loss, q.sum(), 1e-10 * q.sum()) << "zones " << N;
  }
  // Without heating everything sits at the outdoor temperature.
  const bd::Layout l = bd::Layout::grid(2, 3);
  const VectorXd x0 = bd::steady_state(l, p, 4.5, VectorXd::Zero(6));
  EXPECT_LT((x0.array() - 4.5).abs().maxCoeff(), 1e-12);
}

// ---------------------------------------------------------------------------------------------
// The coupling graph

TEST(Building, GridNeighbours) {
  const bd::Parameters p;
  const bd::Layout layout = bd::Layout::grid(3, 4);
  const auto c = bd::continuous_model(layout, p);
  const auto d = bd::model(layout, p);
  ASSERT_EQ(c.subsystems(), 12);
  Index edges = 0;
  for (Index r = 0; r < 3; ++r)
    for (Index cc = 0; cc < 4; ++cc) {
      const Index i = bd::zone_index(layout, r, cc);
      EXPECT_EQ(i, r * 4 + cc);
      std::vector<Index> expect;
      if (r > 0) expect.push_back(i - 4);
      if (cc > 0) expect.push_back(i - 1);
      if (cc < 3) expect.push_back(i + 1);
      if (r < 2) expect.push_back(i + 4);
      EXPECT_EQ(c.graph().in(i), expect) << "zone " << i;
      EXPECT_EQ(d.graph().in(i), expect) << "zone " << i;  // the neighbour pattern is kept
      EXPECT_EQ(bd::neighbours(layout, i), expect) << "zone " << i;
      EXPECT_EQ(bd::exterior_sides(layout, i), 4 - static_cast<Index>(expect.size()));
      edges += static_cast<Index>(expect.size());
    }
  // Interior zones (1, 1) and (1, 2) have four neighbours, the corners two, the edges three.
  EXPECT_EQ(c.graph().in(bd::zone_index(layout, 1, 1)).size(), 4u);
  EXPECT_EQ(c.graph().in(bd::zone_index(layout, 1, 2)).size(), 4u);
  for (auto rc : {std::pair<Index, Index>{0, 0}, {0, 3}, {2, 0}, {2, 3}}) {
    const Index i = bd::zone_index(layout, rc.first, rc.second);
    EXPECT_EQ(c.graph().in(i).size(), 2u);
    EXPECT_EQ(bd::exterior_sides(layout, i), 2);
  }
  EXPECT_EQ(c.graph().in(bd::zone_index(layout, 0, 1)).size(), 3u);
  EXPECT_EQ(bd::exterior_sides(layout, bd::zone_index(layout, 1, 1)), 0);
  // 2 (rows (cols - 1) + cols (rows - 1)) directed edges.
  EXPECT_EQ(edges, 2 * (3 * 3 + 4 * 2));
  EXPECT_EQ(c.couplings(), edges);
  EXPECT_EQ(c.state_coupling_blocks(), edges);
  EXPECT_EQ(d.couplings(), edges);
  // A line: the ends have three facade sides, the rest two.
  const bd::Layout line = bd::Layout::line(5);
  EXPECT_EQ(bd::exterior_sides(line, 0), 3);
  EXPECT_EQ(bd::exterior_sides(line, 2), 2);
  EXPECT_EQ(bd::exterior_sides(line, 4), 3);
  EXPECT_EQ(bd::exterior_sides(bd::Layout::line(1), 0), 4);
}

TEST(Building, ThousandZoneGridBuildsAndDiscretises) {
  const bd::Parameters p;
  const bd::Layout layout = bd::Layout::grid(25, 40);
  const Index N = 1000, edges = 2 * (25 * 39 + 40 * 24);
  const auto c = bd::continuous_model(layout, p);
  EXPECT_EQ(c.subsystems(), N);
  EXPECT_EQ(c.total_states(), 2 * N);
  EXPECT_EQ(c.total_disturbances(), N);
  EXPECT_EQ(c.couplings(), edges);
  EXPECT_LE(c.couplings(), 4 * N);
  const auto d = bd::model(layout, p);
  EXPECT_EQ(d.subsystems(), N);
  EXPECT_EQ(d.couplings(), edges);
  EXPECT_EQ(d.state_coupling_blocks(), edges);
  EXPECT_TRUE(d.is_discrete());
  // Every row of [A_d, F_d] sums to one and every entry of A_d is >= 0 (so its spectral radius
  // is below one: each row sum of A_d is 1 - F_d < 1).
  const dmpc::SparseMatrix<double> Ad = d.sparse_A();
  const VectorXd rows = Ad * VectorXd::Ones(2 * N) +
                        d.sparse_F() * VectorXd::Ones(d.total_disturbances());
  EXPECT_LT((rows.array() - 1.0).abs().maxCoeff(), 1e-13);
  double min_entry = 0.0;
  for (Index k = 0; k < Ad.outerSize(); ++k)
    for (dmpc::SparseMatrix<double>::InnerIterator it(Ad, k); it; ++it)
      min_entry = std::min(min_entry, it.value());
  EXPECT_GE(min_entry, 0.0);
  // The steady state of the big network balances too.
  const VectorXd q = VectorXd::Constant(N, 1.0);
  const VectorXd x = bd::steady_state(layout, p, 0.0, q);
  double loss = 0.0;
  for (Index r = 0; r < 25; ++r)
    for (Index cc = 0; cc < 40; ++cc) {
      const Index i = r * 40 + cc, e = 4 - hand_neighbours(25, 40, r, cc);
      loss += hand_Kzo(p, e) * x(2 * i) + hand_Kwo(p, e) * x(2 * i + 1);
    }
  EXPECT_NEAR(loss, 1000.0, 1e-8);
  // A line of 1000 as well.
  EXPECT_EQ(bd::model(bd::Layout::line(1000), p).couplings(), 2 * 999);
}

// ---------------------------------------------------------------------------------------------
// Daily cycle, comfort band, bounds

TEST(Building, OutdoorCycleMinimumAtDocumentedHour) {
  bd::Parameters p;
  for (double coldest : {5.0, 3.5, 23.0}) {
    p.outdoor_coldest_hour = coldest;
    double best_t = -1, best = std::numeric_limits<double>::infinity();
    double worst_t = -1, worst = -best;
    for (int k = 0; k < 24 * 60; ++k) {  // every minute of a day
      const double t = k / 60.0, T = bd::outdoor_temperature(t, p);
      if (T < best) {
        best = T;
        best_t = t;
      }
      if (T > worst) {
        worst = T;
        worst_t = t;
      }
    }
    EXPECT_NEAR(best_t, coldest, 1e-9);
    EXPECT_NEAR(best, p.outdoor_mean - p.outdoor_amplitude, 1e-12);
    EXPECT_NEAR(worst_t, std::fmod(coldest + 12.0, 24.0), 1e-9);
    EXPECT_NEAR(worst, p.outdoor_mean + p.outdoor_amplitude, 1e-12);
    // 24 h periodic; the mean at a quarter day from the minimum.
    EXPECT_NEAR(bd::outdoor_temperature(coldest + 48.0, p), best, 1e-12);
    EXPECT_NEAR(bd::outdoor_temperature(coldest + 6.0, p), p.outdoor_mean, 1e-12);
  }
}

TEST(Building, ComfortBandAndBounds) {
  const bd::Parameters p;
  auto is_comfort = [&](double t) {
    const bd::ComfortBand b = bd::comfort_band(t, p);
    return b.lower == 21.0 && b.upper == 24.0;
  };
  auto is_setback = [&](double t) {
    const bd::ComfortBand b = bd::comfort_band(t, p);
    return b.lower == 18.0 && b.upper == 26.0;
  };
  EXPECT_TRUE(is_setback(6.99));
  EXPECT_TRUE(is_comfort(7.0));
  EXPECT_TRUE(is_comfort(18.99));
  EXPECT_TRUE(is_setback(19.0));
  EXPECT_TRUE(is_setback(0.0));
  EXPECT_TRUE(is_comfort(31.0));   // 7 h of the next day
  EXPECT_TRUE(is_comfort(-17.0));  // 7 h of the day before
  EXPECT_TRUE(is_setback(-0.5));

  const bd::Layout layout = bd::Layout::grid(2, 3);
  const auto b = bd::bounds(layout, p);
  ASSERT_EQ(b.size(), 6u);
  for (const auto& bi : b) {
    ASSERT_EQ(bi.u_min.size(), 1);
    ASSERT_EQ(bi.u_max.size(), 1);
    ASSERT_EQ(bi.y_min.size(), 1);
    ASSERT_EQ(bi.y_max.size(), 1);
    EXPECT_EQ(bi.u_min(0), 0.0);
    EXPECT_EQ(bi.u_max(0), 5.0);
    EXPECT_EQ(bi.y_min(0), 21.0);
    EXPECT_EQ(bi.y_max(0), 24.0);
    EXPECT_FALSE(bi.has_move_bounds());
  }
  const auto night = bd::bounds(layout, p, 2.0);
  EXPECT_EQ(night[3].y_min(0), 18.0);
  EXPECT_EQ(night[3].y_max(0), 26.0);
}

// The core's controllers take the discrete model with the bounds (one per zone): a closed
// loop on the model itself, the outdoor temperature held at -2 deg C (the controllers do not
// see it: their velocity form rejects it as a constant disturbance), from the steady state
// with 1 kW per zone (about 11 deg C) to 22 deg C in every zone. The heaters stay in [0, 5] kW.
TEST(Building, CoreControllersTakeModelAndBounds) {
  const bd::Parameters p;
  const bd::Layout layout = bd::Layout::line(3);
  const auto m = bd::model(layout, p);
  dmpc::UniformTuning<double> spec;
  spec.horizon = dmpc::Horizon::make(24, 4);
  spec.move_weight = 0.1;
  auto t = dmpc::Tuning<double>::uniform(m, spec);
  t.bounds = bd::bounds(layout, p);
  const double To = -2.0;
  const VectorXd u0 = VectorXd::Constant(3, 1.0), w = VectorXd::Constant(3, To);
  const VectorXd x0 = bd::steady_state(layout, p, To, u0);
  const MatrixXd A = m.stacked_A(), B = m.stacked_B(), F = dense_F(m), C = m.stacked_C();
  const MatrixXd r = MatrixXd::Constant(3, t.horizon.prediction, 22.0);
  for (auto scheme :
       {dmpc::Scheme::Centralized, dmpc::Scheme::Distributed, dmpc::Scheme::PlanningSet}) {
    SCOPED_TRACE(dmpc::to_string(scheme));
    auto c = dmpc::make_controller(m, t, scheme);
    VectorXd x = x0, u = u0;
    c->reset(x, u);
    double umin = 1e300, umax = -1e300;
    EXPECT_THROW(c->step(x, r, u), dmpc::InvalidArgument);  // the outdoor temperature is due
    for (int k = 0; k < 6 * 48; ++k) {  // two days, the measured outdoor temperature given
      c->step(x, r, w, u);
      umin = std::min(umin, u.minCoeff());
      umax = std::max(umax, u.maxCoeff());
      x = A * x + B * u + F * w;
    }
    EXPECT_GE(umin, -1e-9);
    EXPECT_LE(umax, 5.0 + 1e-9);
    EXPECT_GT(umax, 4.99);  // the heaters start at (CP-DMPC: close to) full power
    EXPECT_LT(((C * x).array() - 22.0).abs().maxCoeff(), 0.05) << (C * x).transpose();
  }
}

// ---------------------------------------------------------------------------------------------
// Metrics on hand-computed inputs

TEST(Building, EnergyByHand) {
  MatrixXd q(2, 3);
  q << 1.0, 2.0, 3.0, 0.0, 0.5, 1.5;
  EXPECT_NEAR(bd::energy_kwh(q, 600.0), 8.0 / 6.0, 1e-14);  // 8 kW-samples of 1/6 h
  const VectorXd one = Eigen::Vector3d(2.0, 2.0, 2.0);
  EXPECT_NEAR(bd::energy_kwh(one, 3600.0), 6.0, 1e-14);
  EXPECT_EQ(bd::energy_kwh(MatrixXd(0, 0), 600.0), 0.0);
}

TEST(Building, ComfortViolationByHand) {
  // Zone 0: 1 K below, inside, 1 K above; zone 1 always inside. Times 0, 0.5, 1.5 h:
  // 0.5 (1 + 0) / 2 + 1.0 (0 + 1) / 2 = 0.75 K h.
  MatrixXd T(2, 3);
  T << 20.0, 22.0, 25.0, 21.0, 24.0, 22.5;
  const VectorXd t = Eigen::Vector3d(0.0, 0.5, 1.5);
  EXPECT_NEAR(bd::comfort_violation_kelvin_hours(T, t, bd::ComfortBand{21.0, 24.0}), 0.75, 1e-14);
  // A wider band: nothing.
  EXPECT_EQ(bd::comfort_violation_kelvin_hours(T, t, bd::ComfortBand{18.0, 26.0}), 0.0);
  // One time: no interval.
  EXPECT_EQ(bd::comfort_violation_kelvin_hours(MatrixXd::Constant(1, 1, 10.0),
                                               VectorXd::Constant(1, 3.0),
                                               bd::ComfortBand{21.0, 24.0}),
            0.0);
  // The band of the time of day: 20 deg C at 6, 7, 8 h is inside the setback band at 6 h and
  // 1 K below the comfort band at 7 and 8 h: 1 (0 + 1) / 2 + 1 (1 + 1) / 2 = 1.5 K h.
  const bd::Parameters p;
  const MatrixXd T20 = MatrixXd::Constant(1, 3, 20.0);
  EXPECT_NEAR(bd::comfort_violation_kelvin_hours(T20, Eigen::Vector3d(6.0, 7.0, 8.0), p), 1.5,
              1e-14);
}

// ---------------------------------------------------------------------------------------------
// Bad input

TEST(Building, BadInputNamesTheField) {
  const bd::Parameters good;
  const bd::Layout line = bd::Layout::line(3);
  expect_field([] { bd::Layout::line(0); }, "layout.cols");
  expect_field([] { bd::Layout::grid(0, 3); }, "layout.rows");
  expect_field([] { bd::Layout::grid(2, -1); }, "layout.cols");
  expect_field([&] { bd::continuous_model(bd::Layout{-2, 3}, good); }, "layout.rows");
  expect_field([] { bd::Layout::grid(std::numeric_limits<Index>::max() / 2, 3); }, "layout");

  auto with = [&](double bd::Parameters::*field, double v) {
    bd::Parameters p = good;
    p.*field = v;
    return p;
  };
  const double nan = std::numeric_limits<double>::quiet_NaN();
  const struct {
    double bd::Parameters::*field;
    double value;
    const char* name;
  } cases[] = {
      {&bd::Parameters::zone_capacity, 0.0, "params.zone_capacity"},
      {&bd::Parameters::wall_capacity, -1.0, "params.wall_capacity"},
      {&bd::Parameters::wall_capacity, nan, "params.wall_capacity"},
      {&bd::Parameters::zone_wall_conductance, 0.0, "params.zone_wall_conductance"},
      {&bd::Parameters::facade_conductance, -0.01, "params.facade_conductance"},
      {&bd::Parameters::roof_floor_conductance, nan, "params.roof_floor_conductance"},
      {&bd::Parameters::window_conductance, 0.0, "params.window_conductance"},
      {&bd::Parameters::ventilation_conductance, -1.0, "params.ventilation_conductance"},
      {&bd::Parameters::interior_wall_conductance, 0.0, "params.interior_wall_conductance"},
      {&bd::Parameters::interior_wall_conductance, std::numeric_limits<double>::infinity(),
       "params.interior_wall_conductance"},
      {&bd::Parameters::heater_max, 0.0, "params.heater_max"},
      {&bd::Parameters::outdoor_mean, nan, "params.outdoor_mean"},
      {&bd::Parameters::outdoor_amplitude, -1.0, "params.outdoor_amplitude"},
      {&bd::Parameters::outdoor_coldest_hour, 24.0, "params.outdoor_coldest_hour"},
      {&bd::Parameters::occupied_start_hour, -1.0, "params.occupied_start_hour"},
      {&bd::Parameters::occupied_end_hour, 6.0, "params.occupied_end_hour"},
      {&bd::Parameters::comfort_upper, 20.0, "params.comfort_upper"},
      {&bd::Parameters::comfort_lower, nan, "params.comfort_lower"},
      {&bd::Parameters::setback_lower, 22.0, "params.setback_lower"},
      {&bd::Parameters::setback_upper, 23.0, "params.setback_upper"},
  };
  for (const auto& k : cases) {
    SCOPED_TRACE(k.name);
    const bd::Parameters p = with(k.field, k.value);
    expect_field([&] { p.validate(); }, k.name);
    expect_field([&] { bd::continuous_model(line, p); }, k.name);
    expect_field([&] { bd::model(line, p); }, k.name);
    expect_field([&] { bd::steady_state(line, p, 0.0, VectorXd::Zero(3)); }, k.name);
    expect_field([&] { bd::outdoor_temperature(1.0, p); }, k.name);
    expect_field([&] { bd::bounds(line, p); }, k.name);
  }
  good.validate();  // the defaults are valid

  expect_field([&] { bd::model(line, good, 0.0); }, "Ts_seconds");
  expect_field([&] { bd::model(line, good, nan); }, "Ts_seconds");
  expect_field([&] { bd::steady_state(line, good, nan, VectorXd::Zero(3)); }, "T_out");
  expect_field([&] { bd::steady_state(line, good, 0.0, VectorXd::Zero(2)); }, "q");
  expect_field([&] { bd::steady_state(line, good, 0.0, VectorXd::Constant(3, nan)); }, "q");
  expect_field([&] { bd::zone_index(line, 1, 0); }, "r");
  expect_field([&] { bd::zone_index(line, 0, 3); }, "c");
  expect_field([&] { bd::neighbours(line, 3); }, "zone");
  expect_field([&] { bd::exterior_sides(line, -1); }, "zone");
  expect_field([&] { bd::outdoor_temperature(nan, good); }, "t_hours");
  expect_field([&] { bd::comfort_band(nan, good); }, "t_hours");
  expect_field([&] { bd::bounds(line, good, nan); }, "t_hours");
  expect_field([&] { bd::energy_kwh(VectorXd::Constant(2, nan), 600.0); }, "power_kw");
  expect_field([&] { bd::energy_kwh(VectorXd::Ones(2), -600.0); }, "Ts_seconds");
  const MatrixXd T = MatrixXd::Constant(1, 2, 20.0);
  const bd::ComfortBand band{21.0, 24.0};
  expect_field([&] { bd::comfort_violation_kelvin_hours(T, VectorXd::Zero(3), band); },
               "temperatures");
  expect_field([&] { bd::comfort_violation_kelvin_hours(T, Eigen::Vector2d(1.0, 1.0), band); },
               "t_hours");
  expect_field([&] { bd::comfort_violation_kelvin_hours(T, Eigen::Vector2d(0.0, nan), band); },
               "t_hours");
  expect_field(
      [&] {
        bd::comfort_violation_kelvin_hours(MatrixXd::Constant(1, 2, nan), Eigen::Vector2d(0.0, 1.0),
                                           band);
      },
      "temperatures");
  expect_field(
      [&] {
        bd::comfort_violation_kelvin_hours(T, Eigen::Vector2d(0.0, 1.0),
                                           bd::ComfortBand{24.0, 21.0});
      },
      "band");
}

}  // namespace
