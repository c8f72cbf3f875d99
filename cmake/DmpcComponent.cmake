# Helpers shared by every part of the build.
#
# dmpc_add_component(<target> EXPORT_NAME <name> SOURCES <src>...
#                    [INCLUDE_DIR <dir>] [PUBLIC_LIBS <lib>...] [PRIVATE_LIBS <lib>...]
#                    [DEPENDENCY "<find_package arguments>"])
#   A library exported as dmpc::<name>: C++17, PIC, headers of INCLUDE_DIR installed, in an
#   export set of its own (dmpc_<name>Targets.cmake) that the package config loads when the
#   component is wanted and DEPENDENCY (e.g. "SUNDIALS 6") is found: find_package(dmpc
#   COMPONENTS <name>) requires it, a plain find_package(dmpc) takes it when it can.
#   (Warnings: every target gets dmpc_warnings from cmake/DmpcWarnings.cmake.)
function(dmpc_add_component target)
  cmake_parse_arguments(C "" "EXPORT_NAME;INCLUDE_DIR;DEPENDENCY" "SOURCES;PUBLIC_LIBS;PRIVATE_LIBS" ${ARGN})
  add_library(${target} ${C_SOURCES})
  add_library(dmpc::${C_EXPORT_NAME} ALIAS ${target})
  target_compile_features(${target} PUBLIC cxx_std_17)
  if(C_INCLUDE_DIR)
    target_include_directories(${target} PUBLIC
      $<BUILD_INTERFACE:${C_INCLUDE_DIR}>
      $<INSTALL_INTERFACE:${CMAKE_INSTALL_INCLUDEDIR}>)
    if(DMPC_INSTALL)
      install(DIRECTORY ${C_INCLUDE_DIR}/dmpc DESTINATION ${CMAKE_INSTALL_INCLUDEDIR})
    endif()
  endif()
  target_link_libraries(${target} PUBLIC ${C_PUBLIC_LIBS} PRIVATE ${C_PRIVATE_LIBS})
  set_target_properties(${target} PROPERTIES POSITION_INDEPENDENT_CODE ON EXPORT_NAME ${C_EXPORT_NAME})
  set_property(GLOBAL APPEND PROPERTY DMPC_COMPONENTS ${C_EXPORT_NAME})
  set_property(GLOBAL PROPERTY DMPC_COMPONENT_${C_EXPORT_NAME}_TARGET ${target})
  set_property(GLOBAL PROPERTY DMPC_COMPONENT_${C_EXPORT_NAME}_DEPENDENCY "${C_DEPENDENCY}")
endfunction()

# dmpc_add_test(<name> SOURCES <src>... LIBS <lib>... [TEST_PREFIX <prefix>] [SERIAL]): a
# GoogleTest executable whose tests ctest discovers (named <prefix><Suite>.<test>); it may
# include the shared test helpers of tests/ (tests/support/...). SERIAL: its tests run alone
# (the test presets run two at a time), for tests with wall-clock deadlines. The sources are
# compiled with DMPC_TEST_OPTIMIZATION after the build type's flags, when it is set.
function(dmpc_add_test name)
  cmake_parse_arguments(T "SERIAL" "TEST_PREFIX" "SOURCES;LIBS" ${ARGN})
  find_package(GTest REQUIRED)
  include(GoogleTest)
  add_executable(${name} ${T_SOURCES})
  # The tests name the fields of the options structs with C++20 designated initializers; the
  # library, its examples and the consumer tests are C++17.
  target_compile_features(${name} PRIVATE cxx_std_20)
  target_link_libraries(${name} PRIVATE ${T_LIBS} GTest::gtest GTest::gtest_main)
  target_include_directories(${name} PRIVATE ${PROJECT_SOURCE_DIR}/tests)
  if(DMPC_TEST_OPTIMIZATION)
    target_compile_options(${name} PRIVATE ${DMPC_TEST_OPTIMIZATION})
  endif()
  set(serial "")
  if(T_SERIAL)
    set(serial PROPERTIES RUN_SERIAL TRUE)
  endif()
  gtest_discover_tests(${name} DISCOVERY_TIMEOUT 60 TEST_PREFIX "${T_TEST_PREFIX}" ${serial})
endfunction()
