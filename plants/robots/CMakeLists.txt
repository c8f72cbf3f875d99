# Multirobot target tracking (paper section 5.2, eqs. 35-39), namespace dmpc::plants::robots:
# robot and target models, the nonlinear local problem of DMPC and CP-DMPC (the core's
# Scheme::Distributed / Scheme::PlanningSet and planning set), a projected fast gradient method
# for it (src/fgm.cpp, a robot-side adapter until the core's solver takes a non-quadratic cost),
# the radio energy of the exchange and the closed loop. Links only the core; the target keeps
# its exported name dmpc::robots.
dmpc_add_component(dmpc_robots EXPORT_NAME robots
  SOURCES src/model.cpp src/fgm.cpp src/tracking.cpp src/simulation.cpp
  INCLUDE_DIR ${CMAKE_CURRENT_SOURCE_DIR}/include
  PUBLIC_LIBS dmpc::dmpc)

if(DMPC_BUILD_TESTS)
  dmpc_add_test(test_robots SOURCES tests/test_robots.cpp LIBS dmpc::robots)
endif()
