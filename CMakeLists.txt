cmake_minimum_required(VERSION 3.20)
project(dmpc VERSION 0.1.0 LANGUAGES CXX
        DESCRIPTION "Distributed model predictive control with a control planning set (CP-DMPC)")

# Defaults differ when dmpc is the top-level project or pulled in with add_subdirectory.
if(CMAKE_CURRENT_SOURCE_DIR STREQUAL CMAKE_SOURCE_DIR)
  set(DMPC_MASTER_PROJECT ON)
else()
  set(DMPC_MASTER_PROJECT OFF)
endif()

option(DMPC_BUILD_TESTS "Build the dmpc tests" ${DMPC_MASTER_PROJECT})
option(DMPC_BUILD_EXAMPLES "Build the dmpc examples" ${DMPC_MASTER_PROJECT})
option(DMPC_BUILD_BENCHMARKS "Build the dmpc benchmarks" ${DMPC_MASTER_PROJECT})
option(DMPC_BUILD_IO "Build the JSON configuration reader dmpc::io (needs nlohmann-json)" ${DMPC_MASTER_PROJECT})
option(DMPC_BUILD_TOOLS "Build the dmpc command-line tools (needs DMPC_BUILD_IO and CLI11)" ${DMPC_MASTER_PROJECT})
option(DMPC_INSTALL "Generate the install target" ${DMPC_MASTER_PROJECT})
option(DMPC_SANITIZE "Build with AddressSanitizer and UndefinedBehaviorSanitizer" OFF)
option(DMPC_FUZZ "Build the libFuzzer targets (needs clang; scripts/dev.sh fuzz)" OFF)
# The tests' own translation units (test code, gtest, the header-only test) at this
# optimization, after the build type's flags; the library, examples and benchmarks they link
# keep the build type's. The release preset uses -O1: the test units compile in about 25 %
# less CPU time than at -O3 and run the same checks (no fast-math: the same IEEE results).
set(DMPC_TEST_OPTIMIZATION "" CACHE STRING "Optimization flag of the test executables' own sources, e.g. -O1 (empty: the build type's)")

if(DMPC_MASTER_PROJECT AND NOT CMAKE_BUILD_TYPE AND NOT CMAKE_CONFIGURATION_TYPES)
  set(CMAKE_BUILD_TYPE Release CACHE STRING "Build type" FORCE)
endif()

include(GNUInstallDirs)
include(CMakePackageConfigHelpers)
include(cmake/DmpcComponent.cmake)
include(cmake/DmpcWarnings.cmake)

find_package(Eigen3 3.4 REQUIRED NO_MODULE)

if(DMPC_SANITIZE)
  add_compile_options(-fsanitize=address,undefined -fno-sanitize-recover=undefined -fno-omit-frame-pointer)
  add_link_options(-fsanitize=address,undefined)
endif()

# ---------------------------------------------------------------------------
# Core library, two ways (include/dmpc/core/config.hpp):
#  * dmpc::dmpc, compiled: the definitions (the -inl.hpp beside each header) are instantiated
#    for double and float once, in src/; the headers declare them extern template.
#  * dmpc::header_only, an INTERFACE target: DMPC_HEADER_ONLY makes every header include its
#    -inl.hpp, for any Scalar, with nothing to link.
# Both need Eigen; Spectra (header-only, the sparse stability certificate) is needed where
# analysis/spectral-inl.hpp is compiled: privately by dmpc::dmpc, by every consumer of
# dmpc::header_only.
find_package(Spectra 1.0 CONFIG REQUIRED)

# The generated <dmpc/version.hpp> (from project(VERSION)), in the build tree's include/.
set(DMPC_GENERATED_INCLUDE_DIR ${CMAKE_CURRENT_BINARY_DIR}/include)
configure_file(cmake/version.hpp.in ${DMPC_GENERATED_INCLUDE_DIR}/dmpc/version.hpp @ONLY)

# Three translation units (layers below analysis, analysis, the pairing analysis), so that the
# library builds on two cores at once.
set(DMPC_CORE_SOURCES
  src/instantiations.cpp
  src/instantiations_analysis.cpp
  src/instantiations_pairing.cpp)
add_library(dmpc ${DMPC_CORE_SOURCES})
add_library(dmpc::dmpc ALIAS dmpc)
# The float instantiations can be left out of dmpc::dmpc (half its build): code that uses
# float then fails to link (dmpc::header_only still has every Scalar).
option(DMPC_INSTANTIATE_FLOAT "Compile dmpc::dmpc for float as well as double" ON)
if(NOT DMPC_INSTANTIATE_FLOAT)
  target_compile_definitions(dmpc PRIVATE DMPC_NO_FLOAT_INSTANTIATIONS)
endif()
target_compile_features(dmpc PUBLIC cxx_std_17)
target_include_directories(dmpc PUBLIC
  $<BUILD_INTERFACE:${CMAKE_CURRENT_SOURCE_DIR}/include>
  $<BUILD_INTERFACE:${DMPC_GENERATED_INCLUDE_DIR}>
  $<INSTALL_INTERFACE:${CMAKE_INSTALL_INCLUDEDIR}>)
target_link_libraries(dmpc PUBLIC Eigen3::Eigen PRIVATE $<BUILD_INTERFACE:Spectra::Spectra>)
set_target_properties(dmpc PROPERTIES POSITION_INDEPENDENT_CODE ON EXPORT_NAME dmpc)

add_library(dmpc_header_only INTERFACE)
add_library(dmpc::header_only ALIAS dmpc_header_only)
target_compile_features(dmpc_header_only INTERFACE cxx_std_17)
target_compile_definitions(dmpc_header_only INTERFACE DMPC_HEADER_ONLY)
target_include_directories(dmpc_header_only INTERFACE
  $<BUILD_INTERFACE:${CMAKE_CURRENT_SOURCE_DIR}/include>
  $<BUILD_INTERFACE:${DMPC_GENERATED_INCLUDE_DIR}>
  $<INSTALL_INTERFACE:${CMAKE_INSTALL_INCLUDEDIR}>)
target_link_libraries(dmpc_header_only INTERFACE Eigen3::Eigen Spectra::Spectra)
set_target_properties(dmpc_header_only PROPERTIES EXPORT_NAME header_only)

# The package's components (io, plants, robots, zmq) register themselves with
# dmpc_add_component (cmake/): each in its own export set, with the package it depends on.
if(DMPC_BUILD_TESTS)
  enable_testing()
endif()
option(DMPC_BUILD_PLANTS "Build the plant modules (four-tank needs SUNDIALS CVODE)" ${DMPC_MASTER_PROJECT})
if(DMPC_BUILD_IO)
  add_subdirectory(io)
endif()
if(DMPC_BUILD_PLANTS)
  add_subdirectory(plants)
endif()
# After plants/: the distributed launcher drives the four-tank plant.
option(DMPC_BUILD_ZMQ "Build the ZeroMQ transport (needs libzmq and cppzmq)" ${DMPC_MASTER_PROJECT})
if(DMPC_BUILD_ZMQ)
  add_subdirectory(transport)
endif()

if(DMPC_BUILD_TOOLS)
  add_subdirectory(tools)
endif()
if(DMPC_BUILD_EXAMPLES)
  add_subdirectory(examples)
endif()
if(DMPC_BUILD_TESTS)
  add_subdirectory(tests)
endif()
if(DMPC_BUILD_TESTS OR DMPC_FUZZ)
  add_subdirectory(fuzz)
endif()
if(DMPC_BUILD_BENCHMARKS)
  add_subdirectory(bench)
endif()
# The API reference (target `doxygen`, and the test `doxygen` with the tests), when Doxygen is
# installed.
if(DMPC_MASTER_PROJECT)
  include(cmake/DmpcDoxygen.cmake)
endif()

# The warning set on every target of this tree (every subdirectory has been added above).
dmpc_apply_warnings(${CMAKE_CURRENT_SOURCE_DIR})

# ---------------------------------------------------------------------------
if(DMPC_INSTALL)
  set(DMPC_CMAKE_DIR ${CMAKE_INSTALL_LIBDIR}/cmake/dmpc)
  set(_destinations ARCHIVE DESTINATION ${CMAKE_INSTALL_LIBDIR}
                    LIBRARY DESTINATION ${CMAKE_INSTALL_LIBDIR}
                    RUNTIME DESTINATION ${CMAKE_INSTALL_BINDIR})
  install(TARGETS dmpc EXPORT dmpcTargets ${_destinations})
  install(DIRECTORY include/dmpc DESTINATION ${CMAKE_INSTALL_INCLUDEDIR})
  install(FILES ${DMPC_GENERATED_INCLUDE_DIR}/dmpc/version.hpp
          DESTINATION ${CMAKE_INSTALL_INCLUDEDIR}/dmpc)
  install(FILES LICENSE DESTINATION ${CMAKE_INSTALL_DOCDIR})
  install(EXPORT dmpcTargets NAMESPACE dmpc:: DESTINATION ${DMPC_CMAKE_DIR})
  # Every component in an export set of its own, so that the package config loads only those
  # a consumer wants and can: dmpc::dmpc alone needs nothing but Eigen. header_only is one
  # too (it needs Spectra's headers).
  install(TARGETS dmpc_header_only EXPORT dmpc_header_onlyTargets)
  install(EXPORT dmpc_header_onlyTargets NAMESPACE dmpc:: DESTINATION ${DMPC_CMAKE_DIR})
  set(DMPC_CONFIG_COMPONENTS "_dmpc_component(header_only \"Spectra 1.0 CONFIG\")\n")
  get_property(_components GLOBAL PROPERTY DMPC_COMPONENTS)
  foreach(_name IN LISTS _components)
    get_property(_target GLOBAL PROPERTY DMPC_COMPONENT_${_name}_TARGET)
    get_property(_dependency GLOBAL PROPERTY DMPC_COMPONENT_${_name}_DEPENDENCY)
    install(TARGETS ${_target} EXPORT dmpc_${_name}Targets ${_destinations})
    install(EXPORT dmpc_${_name}Targets NAMESPACE dmpc:: DESTINATION ${DMPC_CMAKE_DIR})
    string(APPEND DMPC_CONFIG_COMPONENTS "_dmpc_component(${_name} \"${_dependency}\")\n")
  endforeach()
  configure_package_config_file(cmake/dmpcConfig.cmake.in
    ${CMAKE_CURRENT_BINARY_DIR}/dmpcConfig.cmake
    INSTALL_DESTINATION ${DMPC_CMAKE_DIR})
  write_basic_package_version_file(${CMAKE_CURRENT_BINARY_DIR}/dmpcConfigVersion.cmake
    COMPATIBILITY SameMinorVersion)
  install(FILES ${CMAKE_CURRENT_BINARY_DIR}/dmpcConfig.cmake
                ${CMAKE_CURRENT_BINARY_DIR}/dmpcConfigVersion.cmake
          DESTINATION ${DMPC_CMAKE_DIR})
endif()
