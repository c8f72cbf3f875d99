// Model layer: validation, eq. (7) augmentation against the original model, ZOH discretisation.
#include <dmpc/model/augmented.hpp>
#include <dmpc/model/discretize.hpp>
// Every header, for test_model_header_only: with header_only_second_unit.cpp it makes two
// units that include the whole library (a non-inline definition in a header fails the link).
#include <dmpc/dmpc.hpp>

#include <gtest/gtest.h>

#include <cmath>
#include <limits>
#include <random>
#include <string>
#include <utility>
#include <vector>

namespace {

using dmpc::Index;
using Mat = dmpc::Matrix<double>;
using Vec = dmpc::Vector<double>;

// Three subsystems of unequal sizes (3, 2, 4 states; 1, 2, 1 inputs; 1, 2, 2 outputs) with
// sparse coupling: u_2 does not act on subsystem 0 and u_0 does not act on subsystem 2.
dmpc::CoupledModel<double> three_subsystems(unsigned seed = 7) {
  std::mt19937 gen(seed);
  std::normal_distribution<double> n(0.0, 0.3);
  auto rnd = [&](Index r, Index c) {
    Mat m(r, c);
    for (Index i = 0; i < r; ++i)
      for (Index j = 0; j < c; ++j) m(i, j) = n(gen);
    return m;
  };
  const Index nx[3] = {3, 2, 4}, nu[3] = {1, 2, 1}, ny[3] = {1, 2, 2};
  std::vector<dmpc::Subsystem<double>> subs;
  for (Index i = 0; i < 3; ++i) {
    dmpc::Subsystem<double> s;
    s.A = rnd(nx[i], nx[i]);
    s.C = rnd(ny[i], nx[i]);
    for (Index j = 0; j < 3; ++j) {
      if ((i == 0 && j == 2) || (i == 2 && j == 0))
        s.B.emplace_back();  // uncoupled
      else
        s.B.push_back(rnd(nx[i], nu[j]));
    }
    subs.push_back(s);
  }
  return dmpc::make_model(std::move(subs));
}

TEST(Model, SizesOffsetsAndSparseCoupling) {
  const auto m = three_subsystems();
  EXPECT_EQ(m.subsystems(), 3);
  EXPECT_EQ(m.total_states(), 9);
  EXPECT_EQ(m.total_inputs(), 4);
  EXPECT_EQ(m.total_outputs(), 5);
  EXPECT_EQ(m.input_offset(2), 3);
  EXPECT_FALSE(m.coupled(0, 2));
  EXPECT_FALSE(m.coupled(2, 0));
  EXPECT_TRUE(m.coupled(1, 0));
  EXPECT_EQ(m.input_matrix(0, 2).rows(), 3);
  EXPECT_EQ(m.input_matrix(0, 2).cols(), 1);
  EXPECT_TRUE(m.input_matrix(0, 2).isZero(0.0));
}

// The augmented model driven by du reproduces the original model driven by u (eqs. 2-7).
TEST(Model, AugmentedModelReproducesOriginalTrajectory) {
  const auto m = three_subsystems();
  const auto aug = dmpc::augment(m);
  const Mat A = m.stacked_A(), B = m.stacked_B(), C = m.stacked_C();
  const Mat Aa = aug.dense_A(), Ba = aug.dense_B(), Ca = aug.dense_C();
  std::mt19937 gen(3);
  std::normal_distribution<double> n(0.0, 1.0);
  Vec xm = Vec::NullaryExpr(9, [&] { return n(gen); });
  Vec u_prev = Vec::NullaryExpr(4, [&] { return n(gen); });
  // Start the augmented state one step in: x(1) from x_m(0), x_m(1).
  Vec xm_next = A * xm + B * u_prev;
  Vec z(Aa.rows());
  for (Index i = 0; i < 3; ++i) {
    const auto& s = m.subsystem(i);
    const Vec xi = dmpc::augmented_state<double>(s, xm_next.segment(m.state_offset(i), s.A.rows()),
                                                 xm.segment(m.state_offset(i), s.A.rows()));
    z.segment(aug.state_offset(i), xi.size()) = xi;
  }
  xm = xm_next;
  for (int k = 0; k < 25; ++k) {
    const Vec u = Vec::NullaryExpr(4, [&] { return n(gen); });
    const Vec du = u - u_prev;
    xm_next = A * xm + B * u;
    z = Aa * z + Ba * du;
    // Outputs agree, and so does the state increment of every subsystem.
    EXPECT_LT((Ca * z - C * xm_next).norm(), 1e-9 * (1 + xm_next.norm())) << "k=" << k;
    for (Index i = 0; i < 3; ++i) {
      const Index nx = m.states(i);
      const Vec dx = xm_next.segment(m.state_offset(i), nx) - xm.segment(m.state_offset(i), nx);
      EXPECT_LT((z.segment(aug.state_offset(i), nx) - dx).norm(), 1e-9 * (1 + dx.norm()));
    }
    xm = xm_next;
    u_prev = u;
  }
}

// ZOH of a scalar integrator-with-decay has the closed form a = e^{-T/tau}, b = tau (1 - a).
TEST(Model, ZohMatchesAnalyticFirstOrder) {
  const double tau = 3.7, T = 0.9;
  Mat Ac(1, 1), Bc(1, 1);
  Ac << -1.0 / tau;
  Bc << 1.0;
  const auto d = dmpc::discretize_zoh<double>(Ac, Bc, T);
  EXPECT_NEAR(d.A(0, 0), std::exp(-T / tau), 1e-14);
  EXPECT_NEAR(d.B(0, 0), tau * (1 - std::exp(-T / tau)), 1e-13);
}

// ZOH of a double integrator: A = [[1, T], [0, 1]], B = [T^2/2, T].
TEST(Model, ZohMatchesDoubleIntegrator) {
  Mat Ac(2, 2), Bc(2, 1);
  Ac << 0, 1, 0, 0;
  Bc << 0, 1;
  const auto d = dmpc::discretize_zoh<double>(Ac, Bc, 0.5);
  EXPECT_NEAR(d.A(0, 1), 0.5, 1e-14);
  EXPECT_NEAR(d.B(0, 0), 0.125, 1e-14);
  EXPECT_NEAR(d.B(1, 0), 0.5, 1e-14);
  const auto df = dmpc::discretize_zoh<float>(Ac.cast<float>(), Bc.cast<float>(), 0.5f);
  EXPECT_NEAR(df.B(0, 0), 0.125f, 1e-6f);
}

// The sample time takes no part in deduction: a float model with a double literal compiles
// (it was a deduction error) and gives the float discretisation.
TEST(Model, ZohOfAFloatModelTakesADoubleSampleTime) {
  using MatF = dmpc::Matrix<float>;
  const MatF Ac = (MatF(2, 2) << 0, 1, 0, 0).finished(), Bc = (MatF(2, 1) << 0, 1).finished();
  const auto d = dmpc::discretize_zoh(Ac, Bc, 0.5);
  EXPECT_NEAR(d.B(0, 0), 0.125f, 1e-6f);
  std::vector<dmpc::Subsystem<float>> subs(2);
  for (int i = 0; i < 2; ++i) {
    subs[i].A = Ac;
    subs[i].B = {Bc, MatF::Zero(2, 1)};
    if (i == 1) std::swap(subs[i].B[0], subs[i].B[1]);
    subs[i].C = MatF::Identity(2, 2);
  }
  const auto m = dmpc::discretize_zoh(dmpc::make_model(std::move(subs)), 0.5);
  EXPECT_NEAR(m.subsystem(1).A(0, 1), 0.5f, 1e-6f);
  EXPECT_NEAR(m.input_matrix(1, 1)(0, 0), 0.125f, 1e-6f);
}

TEST(Model, ZohOfCoupledModelKeepsCouplingPattern) {
  auto m = three_subsystems();
  const auto d = dmpc::discretize_zoh(m, 0.1);
  EXPECT_FALSE(d.coupled(0, 2));
  EXPECT_TRUE(d.coupled(1, 0));
  // Per subsystem it equals the discretisation of [B_i0 .. B_iN] as one input matrix.
  const auto& s = m.subsystem(1);
  Mat Bc(s.A.rows(), 4);
  Bc << m.input_matrix(1, 0), m.input_matrix(1, 1), m.input_matrix(1, 2);
  const auto ref = dmpc::discretize_zoh<double>(s.A, Bc, 0.1);
  EXPECT_LT((d.input_matrix(1, 1) - ref.B.middleCols(1, 2)).norm(), 1e-14);
}

// Issue 11, part 4: a continuous-time model was accepted by make_controller and certified
// "stable". A model now carries its sample time, and only a model with one is controlled.
TEST(ModelSampleTime, OnlyDiscreteModelsAreControlledOrFiltered) {
  const auto continuous = three_subsystems();  // make_model without a sample time
  EXPECT_FALSE(continuous.is_discrete());
  const auto discrete = dmpc::discretize_zoh(continuous, 0.1);
  ASSERT_TRUE(discrete.is_discrete());
  EXPECT_EQ(*discrete.sample_time(), 0.1);
  EXPECT_EQ(*discrete.cast<float>().sample_time(), 0.1f);
  const auto tuning = dmpc::Tuning<double>::uniform(discrete, {dmpc::Horizon::make(8, 2)});
  auto field_of = [](auto&& f) {
    try {
      f();
    } catch (const dmpc::InvalidArgument& e) {
      return e.field();
    }
    return std::string("no exception");
  };
  for (auto scheme :
       {dmpc::Scheme::Centralized, dmpc::Scheme::Distributed, dmpc::Scheme::PlanningSet}) {
    EXPECT_EQ(field_of([&] { (void)dmpc::make_controller(continuous, tuning, scheme); }),
              "model.sample_time");
    EXPECT_NE(dmpc::make_controller(discrete, tuning, scheme), nullptr);
  }
  EXPECT_EQ(field_of([&] {
              (void)dmpc::LocalController<double>::make(continuous, 0, tuning,
                                                        dmpc::Scheme::Distributed);
            }),
            "model.sample_time");
  dmpc::EstimatorSettings<double> filter;
  filter.W = Mat::Identity(3, 3);
  filter.V = Mat::Identity(1, 1);
  EXPECT_EQ(field_of([&] { (void)dmpc::LocalEstimator<double>::make(continuous, 0, filter); }),
            "model.sample_time");
  // Discretising twice would be wrong, and the sample time is validated.
  EXPECT_EQ(field_of([&] { (void)dmpc::discretize_zoh(discrete, 0.1); }), "continuous");
  std::vector<dmpc::Subsystem<double>> subs(1);
  subs[0].A = Mat::Constant(1, 1, 0.5);
  subs[0].couplings.push_back({0, Mat::Ones(1, 1)});
  subs[0].C = Mat::Ones(1, 1);
  for (double bad : {0.0, -1.0, std::nan(""), std::numeric_limits<double>::infinity()})
    EXPECT_EQ(field_of([&] { (void)dmpc::make_model(subs, bad); }), "sample_time") << bad;
  EXPECT_EQ(*dmpc::make_model(subs, 2.5).sample_time(), 2.5);
  EXPECT_EQ(*dmpc::make_single_model<double>(subs[0].A, subs[0].couplings[0].B, subs[0].C, 2.5)
                 .sample_time(),
            2.5);
}

TEST(ModelErrors, NamesTheOffendingField) {
  auto bad = [](auto mutate, const std::string& field) {
    std::vector<dmpc::Subsystem<double>> subs(2);
    for (int i = 0; i < 2; ++i) {
      subs[i].A = Mat::Identity(2, 2);
      subs[i].B = {Mat::Ones(2, 1), Mat::Ones(2, 1)};
      subs[i].C = Mat::Ones(1, 2);
    }
    mutate(subs);
    try {
      dmpc::make_model(subs);
      ADD_FAILURE() << "no exception for " << field;
    } catch (const dmpc::InvalidArgument& e) {
      EXPECT_EQ(e.field(), field) << e.what();
    }
  };
  bad([](auto& s) { s[1].A = Mat::Identity(2, 3); }, "subsystems[1].A");
  bad([](auto& s) { s[0].A(0, 1) = std::nan(""); }, "subsystems[0].A");
  bad([](auto& s) { s[1].B[0] = Mat::Ones(3, 1); }, "subsystems[1].B[0]");
  bad([](auto& s) { s[0].B[1](1, 0) = INFINITY; }, "subsystems[0].B[1]");
  bad([](auto& s) { s[0].B.pop_back(); }, "subsystems[0].B");
  bad([](auto& s) { s[1].C = Mat::Ones(1, 3); }, "subsystems[1].C");
  bad([](auto& s) { s[1].B[1] = Mat(); }, "subsystems[1].B[1]");
  EXPECT_THROW(dmpc::make_model<double>({}), dmpc::InvalidArgument);
  EXPECT_THROW(dmpc::discretize_zoh<double>(Mat::Identity(2, 2), Mat::Ones(2, 1), -1.0),
               dmpc::InvalidArgument);
}

// Issue 11, part 4: model.cast<float>() converts every matrix as static_cast of each entry and
// copies the structure; back in double it is the original within float rounding.
TEST(ModelCast, RoundTripIsTheEntrywiseStaticCast) {
  const auto m = three_subsystems();
  const auto f = m.cast<float>();
  const auto back = f.cast<double>();
  ASSERT_EQ(f.subsystems(), m.subsystems());
  EXPECT_EQ(f.couplings(), m.couplings());
  for (Index i = 0; i < m.subsystems(); ++i) {
    EXPECT_EQ(f.state_offset(i), m.state_offset(i));
    EXPECT_EQ(f.input_offset(i), m.input_offset(i));
    EXPECT_EQ(f.output_offset(i), m.output_offset(i));
    EXPECT_EQ(f.graph().in(i), m.graph().in(i));
    EXPECT_EQ(f.graph().out(i), m.graph().out(i));
    for (Index j = 0; j < m.subsystems(); ++j) EXPECT_EQ(f.coupled(i, j), m.coupled(i, j));
    const auto& sd = m.subsystem(i);
    const auto& sf = f.subsystem(i);
    ASSERT_EQ(sf.couplings.size(), sd.couplings.size());
    std::vector<std::pair<const Mat*, const dmpc::Matrix<float>*>> pairs = {{&sd.A, &sf.A},
                                                                            {&sd.C, &sf.C}};
    for (size_t k = 0; k < sd.couplings.size(); ++k) {
      EXPECT_EQ(sf.couplings[k].from, sd.couplings[k].from);
      pairs.emplace_back(&sd.couplings[k].B, &sf.couplings[k].B);
    }
    for (const auto& [d, fl] : pairs) {
      ASSERT_EQ(fl->rows(), d->rows());
      ASSERT_EQ(fl->cols(), d->cols());
      for (Index c = 0; c < d->cols(); ++c)
        for (Index r = 0; r < d->rows(); ++r) {
          const double x = (*d)(r, c);
          EXPECT_EQ((*fl)(r, c), static_cast<float>(x));  // the independent check
          // and back in double: x within half a float ulp (round to nearest)
          EXPECT_LE(std::abs(static_cast<double>((*fl)(r, c)) - x),
                    0.5 * static_cast<double>(std::numeric_limits<float>::epsilon()) * std::abs(x));
        }
    }
    // double -> float -> double: entry by entry the double of the float
    EXPECT_EQ(back.subsystem(i).A, sf.A.cast<double>());
    EXPECT_EQ(back.subsystem(i).C, sf.C.cast<double>());
    for (Index j = 0; j < m.subsystems(); ++j)
      EXPECT_EQ(back.input_matrix(i, j), f.input_matrix(i, j).cast<double>());
  }
  EXPECT_EQ(back.stacked_B(), m.stacked_B().cast<float>().cast<double>());
  // A model already in float converts to itself.
  EXPECT_EQ(f.cast<float>().stacked_A(), f.stacked_A());
  // An unvalidated subsystem in the dense form: empty blocks stay empty.
  dmpc::Subsystem<double> s{Mat::Identity(2, 2) * 0.3, {Mat::Ones(2, 1), Mat()}, Mat::Ones(1, 2)};
  const auto sf = s.cast<float>();
  ASSERT_EQ(sf.B.size(), 2u);
  EXPECT_EQ(sf.B[1].size(), 0);
  EXPECT_EQ(sf.A(0, 0), static_cast<float>(0.3));
}

// A finite entry that overflows float, or a nonzero one that underflows to 0, is an error
// naming the matrix as make_model would.
TEST(ModelCast, OverflowAndUnderflowAreNamed) {
  auto cast_fails = [](auto mutate, const std::string& field, const char* what) {
    std::vector<dmpc::Subsystem<double>> subs(3);
    for (Index i = 0; i < 3; ++i) {
      auto& s = subs[static_cast<size_t>(i)];
      s.A = Mat::Identity(2, 2) * 0.5;
      s.C = Mat::Ones(1, 2);
      for (Index j = 0; j < 3; ++j)
        s.couplings.push_back({j, Mat::Ones(2, 1) * (j == i ? 1 : 0.1)});
    }
    mutate(subs);
    const auto m = dmpc::make_model(subs);  // valid in double
    try {
      m.cast<float>();
      ADD_FAILURE() << "no exception for " << field;
    } catch (const dmpc::InvalidArgument& e) {
      EXPECT_EQ(e.field(), field) << e.what();
      EXPECT_NE(std::string(e.what()).find(what), std::string::npos) << e.what();
      EXPECT_NE(std::string(e.what()).find("float"), std::string::npos) << e.what();
    }
  };
  cast_fails([](auto& s) { s[2].A(1, 0) = 1e300; }, "subsystems[2].A", "overflows");
  cast_fails([](auto& s) { s[1].A(0, 1) = 1e-300; }, "subsystems[1].A", "underflows to 0");
  cast_fails([](auto& s) { s[0].C(0, 1) = -4e38; }, "subsystems[0].C", "overflows");
  // couplings[k]: k is the position in the validated (sorted) subsystem(i).couplings
  cast_fails([](auto& s) { s[0].couplings[2].B(1, 0) = 1e-46; }, "subsystems[0].couplings[2].B",
             "underflows to 0");
  cast_fails([](auto& s) { s[1].couplings[1].B(0, 0) = 1e39; }, "subsystems[1].couplings[1].B",
             "overflows");
  // A float subnormal is not zero: allowed.
  std::vector<dmpc::Subsystem<double>> subs(1);
  subs[0] = {Mat::Identity(1, 1) * 1e-40, {Mat::Ones(1, 1)}, Mat::Ones(1, 1)};
  EXPECT_GT(dmpc::make_model(subs).cast<float>().subsystem(0).A(0, 0), 0.0f);
  // The unvalidated subsystem names its own blocks.
  dmpc::Subsystem<double> s{Mat::Identity(2, 2),
                            {Mat::Ones(2, 1), Mat::Ones(2, 1) * 1e300},
                            Mat::Ones(1, 2)};
  try {
    s.cast<float>("subsystems[4]");
    ADD_FAILURE() << "no exception";
  } catch (const dmpc::InvalidArgument& e) {
    EXPECT_EQ(e.field(), "subsystems[4].B[1]") << e.what();
  }
}

#ifdef DMPC_HEADER_ONLY
// Header-only mode has every Scalar: double -> long double -> double is exact, and a long double
// beyond double's range is named.
TEST(ModelCast, AnyScalarInHeaderOnlyMode) {
  const auto m = three_subsystems();
  const auto l = m.cast<long double>();
  EXPECT_EQ(l.stacked_A(), m.stacked_A().cast<long double>());
  EXPECT_EQ(l.cast<double>().stacked_B(), m.stacked_B());
  // (make_model validates through double, so the subsystem is cast unvalidated.)
  dmpc::Subsystem<long double> s;
  s.A = dmpc::Matrix<long double>::Constant(1, 1, 1e400L);
  s.couplings = {{0, dmpc::Matrix<long double>::Ones(1, 1)}};
  s.C = dmpc::Matrix<long double>::Ones(1, 1);
  try {
    s.cast<double>("subsystems[0]");
    ADD_FAILURE() << "no exception";
  } catch (const dmpc::InvalidArgument& e) {
    EXPECT_EQ(e.field(), "subsystems[0].A") << e.what();
    EXPECT_NE(std::string(e.what()).find("overflows double"), std::string::npos) << e.what();
  }
}
#endif

}  // namespace
