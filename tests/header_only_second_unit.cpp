// The second translation unit of test_model_header_only. Like test_model.cpp it includes every
// header of the library, in header-only mode: a definition in a header that is not inline
// (DMPC_FUNC missing) is then defined in both units, and the link fails.
#include <dmpc/dmpc.hpp>

#include <gtest/gtest.h>

TEST(HeaderOnly, SecondUnitLinks) {
  EXPECT_STREQ(dmpc::to_string(dmpc::Scheme::PlanningSet), "cpdmpc");
  EXPECT_EQ(dmpc::parse_scheme("dmpc"), dmpc::Scheme::Distributed);
  EXPECT_EQ(dmpc::Horizon::make(5, 2).control, 2);
  EXPECT_STREQ(dmpc::to_string(dmpc::LossMethod::MonteCarlo), "monte_carlo");
}
