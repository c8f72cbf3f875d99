# dmpc_add_test comes from cmake/DmpcComponent.cmake. Keep test executables few and focused:
# Eigen templates compile slowly.

# -- core ---------------------------------------------------------------------
dmpc_add_test(test_model SOURCES test_model.cpp LIBS dmpc::dmpc)
dmpc_add_test(test_prediction SOURCES test_prediction.cpp LIBS dmpc::dmpc)
dmpc_add_test(test_control SOURCES test_control.cpp LIBS dmpc::dmpc)
dmpc_add_test(test_qp SOURCES test_qp.cpp LIBS dmpc::dmpc)
dmpc_add_test(test_active_set SOURCES test_active_set.cpp LIBS dmpc::dmpc)
dmpc_add_test(test_stability SOURCES test_stability.cpp LIBS dmpc::dmpc)
dmpc_add_test(test_loss SOURCES test_loss.cpp LIBS dmpc::dmpc)
dmpc_add_test(test_sensitivity SOURCES test_sensitivity.cpp LIBS dmpc::dmpc)
dmpc_add_test(test_spectral SOURCES test_spectral.cpp LIBS dmpc::dmpc)
dmpc_add_test(test_constraints SOURCES test_constraints.cpp LIBS dmpc::dmpc)
dmpc_add_test(test_soft_box SOURCES test_soft_box.cpp LIBS dmpc::dmpc)
dmpc_add_test(test_state_coupling SOURCES test_state_coupling.cpp LIBS dmpc::dmpc)
dmpc_add_test(test_alloc SOURCES test_alloc.cpp LIBS dmpc::dmpc)
dmpc_add_test(test_scale SOURCES test_scale.cpp LIBS dmpc::dmpc)
dmpc_add_test(test_estimation SOURCES test_estimation.cpp LIBS dmpc::dmpc)
dmpc_add_test(test_output_feedback SOURCES test_output_feedback.cpp LIBS dmpc::dmpc)
dmpc_add_test(test_version SOURCES test_version.cpp LIBS dmpc::dmpc)
target_compile_definitions(test_version PRIVATE DMPC_TEST_PROJECT_VERSION="${PROJECT_VERSION}")
# Pairing analysis (issue 15): with the plant module, also the four-tank's analytic RGA.
dmpc_add_test(test_pairing SOURCES test_pairing.cpp LIBS dmpc::dmpc)
if(TARGET dmpc::plants)
  target_link_libraries(test_pairing PRIVATE dmpc::plants)
  target_compile_definitions(test_pairing PRIVATE DMPC_TEST_HAVE_FOUR_TANK)
endif()

# -- header-only mode (dmpc::header_only: every definition from the headers) ------------------
# test_model again, with a second translation unit that includes the whole library: a
# definition in a header that is not inline (a missing DMPC_FUNC) is then defined twice and the
# link fails. Instantiating the rest of the library for another Scalar is the installed
# header-only consumer's job (tests/consumer, long double: the three controllers and the
# stability check); a header-only test_stability would compile the whole library again for
# double (about a sixth of the release build) and check nothing the compiled tests do not.
option(DMPC_TEST_HEADER_ONLY "Also build test_model against dmpc::header_only" ON)
if(DMPC_TEST_HEADER_ONLY)
  dmpc_add_test(test_model_header_only SOURCES test_model.cpp header_only_second_unit.cpp
                LIBS dmpc::header_only TEST_PREFIX "header_only.")
endif()

# -- the include graph of include/dmpc/ points one way (model -> ... -> analysis -> transport)
add_test(NAME include_layers
         COMMAND ${CMAKE_COMMAND} -DINCLUDE_DIR=${PROJECT_SOURCE_DIR}/include
                 -P ${CMAKE_CURRENT_SOURCE_DIR}/include_layers.cmake)
# ... and the check can fail: a fixture with a model header that includes a control header.
add_test(NAME include_layers_detects_upward
         COMMAND ${CMAKE_COMMAND} -DINCLUDE_DIR=${CMAKE_CURRENT_SOURCE_DIR}/include_layers_bad
                 -P ${CMAKE_CURRENT_SOURCE_DIR}/include_layers.cmake)
set_tests_properties(include_layers_detects_upward PROPERTIES
  PASS_REGULAR_EXPRESSION "dmpc/model/upward.hpp \\(model\\) includes dmpc/control/level.hpp \\(control\\): a higher layer")

# -- the documented API example compiles and runs ------------------------------
add_executable(doc_example ${PROJECT_SOURCE_DIR}/docs/example_api.cpp)
target_link_libraries(doc_example PRIVATE dmpc::dmpc)
add_test(NAME doc_example COMMAND doc_example)

# -- a downstream project against the installed package and via add_subdirectory
if(DMPC_INSTALL)
  # With the plant modules built, the consumer also links them from the installed package.
  if(TARGET dmpc_plants AND TARGET dmpc_robots)
    set(_with_plants ON)
  else()
    set(_with_plants OFF)
  endif()
  if(TARGET dmpc_zmq)
    set(_with_zmq ON)
  else()
    set(_with_zmq OFF)
  endif()
  add_test(NAME consumer_find_package
           COMMAND ${CMAKE_COMMAND} -DMODE=installed -DDMPC_BUILD_DIR=${PROJECT_BINARY_DIR}
                   -DWORK_DIR=${CMAKE_CURRENT_BINARY_DIR}/consumer-installed
                   -DWITH_PLANTS=${_with_plants} -DWITH_ZMQ=${_with_zmq}
                   -P ${CMAKE_CURRENT_SOURCE_DIR}/consumer/run_consumer.cmake)
  set_tests_properties(consumer_find_package PROPERTIES TIMEOUT 600 COST 900)
  # The core alone with every component's dependency hidden (issue 11: find_package(dmpc)
  # must not need SUNDIALS, ZeroMQ, nlohmann-json or Spectra for dmpc::dmpc).
  add_test(NAME consumer_core_only
           COMMAND ${CMAKE_COMMAND} -DMODE=installed -DDMPC_BUILD_DIR=${PROJECT_BINARY_DIR}
                   -DWORK_DIR=${CMAKE_CURRENT_BINARY_DIR}/consumer-core-only -DCORE_ONLY=ON
                   -P ${CMAKE_CURRENT_SOURCE_DIR}/consumer/run_consumer.cmake)
  set_tests_properties(consumer_core_only PROPERTIES TIMEOUT 600)
  if(_with_plants)
    # A requested component whose dependency is missing fails the find_package, by name.
    add_test(NAME consumer_missing_dependency
             COMMAND ${CMAKE_COMMAND} -DMODE=installed -DDMPC_BUILD_DIR=${PROJECT_BINARY_DIR}
                     -DWORK_DIR=${CMAKE_CURRENT_BINARY_DIR}/consumer-missing -DREQUIRE=plants
                     -DHIDE=SUNDIALS "-DEXPECT_ERROR=component plants .dmpc::plants. needs SUNDIALS 6"
                     -P ${CMAKE_CURRENT_SOURCE_DIR}/consumer/run_consumer.cmake)
  endif()
endif()
add_test(NAME consumer_add_subdirectory
         COMMAND ${CMAKE_COMMAND} -DMODE=subdirectory -DDMPC_SOURCE_DIR=${PROJECT_SOURCE_DIR}
                 -DWORK_DIR=${CMAKE_CURRENT_BINARY_DIR}/consumer-subdir
                 -P ${CMAKE_CURRENT_SOURCE_DIR}/consumer/run_consumer.cmake)
# The two consumers that compile the most start first (COST), beside the short tests.
set_tests_properties(consumer_add_subdirectory PROPERTIES TIMEOUT 900 COST 1000)

# -- four-tank reproduction (paper section 5.1, docs/four_tank.md): closed loop on the CVODE plant
if(TARGET dmpc::plants)
  # The sparse certificate against the dense one on controllers (four-tank, chains).
  dmpc_add_test(test_certificate SOURCES test_certificate.cpp LIBS dmpc::plants)
  find_package(nlohmann_json 3 REQUIRED)
  dmpc_add_test(test_four_tank_closed_loop SOURCES test_four_tank_closed_loop.cpp
                LIBS dmpc::plants nlohmann_json::nlohmann_json)
  if(TARGET four_tank)
    # The program's own tests (a shortened run, --stability-only, bad arguments) run it.
    target_compile_definitions(test_four_tank_closed_loop PRIVATE
      DMPC_FOUR_TANK_EXE="$<TARGET_FILE:four_tank>")
    add_dependencies(test_four_tank_closed_loop four_tank)
  endif()
endif()
