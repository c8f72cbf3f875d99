# A building of office zones on a line or a grid (RC network, coupled through the states:
# heat across the shared interior walls), namespace dmpc::plants::building: the continuous and
# the ZOH model, the daily outdoor cycle, the comfort band, the bounds, the steady state and
# the energy and comfort metrics. Links only the core; exported as dmpc::building.
dmpc_add_component(dmpc_building EXPORT_NAME building
  SOURCES src/building.cpp
  INCLUDE_DIR ${CMAKE_CURRENT_SOURCE_DIR}/include
  PUBLIC_LIBS dmpc::dmpc)

if(DMPC_BUILD_TESTS)
  dmpc_add_test(test_building SOURCES tests/test_building.cpp LIBS dmpc::building)
endif()
