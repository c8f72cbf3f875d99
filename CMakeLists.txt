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
option(DMPC_BUILD_TOOLS "Build the dmpc command-line tools (needs CLI11, nlohmann-json)" ${DMPC_MASTER_PROJECT})
option(DMPC_INSTALL "Generate the install target" ${DMPC_MASTER_PROJECT})
option(DMPC_SANITIZE "Build with AddressSanitizer and UndefinedBehaviorSanitizer" OFF)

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
# Core library: links only Eigen. Heavy templates are instantiated for double
# and float once, in src/.
set(DMPC_CORE_SOURCES
  src/model.cpp
  src/prediction.cpp
  src/control.cpp
  src/constrained.cpp
  src/analysis.cpp
  src/spectral.cpp
  src/solvers.cpp
  src/riccati.cpp)
add_library(dmpc ${DMPC_CORE_SOURCES})
add_library(dmpc::dmpc ALIAS dmpc)
target_compile_features(dmpc PUBLIC cxx_std_17)
target_include_directories(dmpc PUBLIC
  $<BUILD_INTERFACE:${CMAKE_CURRENT_SOURCE_DIR}/include>
  $<INSTALL_INTERFACE:${CMAKE_INSTALL_INCLUDEDIR}>)
target_link_libraries(dmpc PUBLIC Eigen3::Eigen)
set_target_properties(dmpc PROPERTIES POSITION_INDEPENDENT_CODE ON EXPORT_NAME dmpc)
set(DMPC_EXPORT_TARGETS dmpc)
set(DMPC_CONFIG_DEPENDENCIES "find_dependency(Eigen3 3.4 NO_MODULE)\n")

# The generated <dmpc/version.hpp> (from project(VERSION)), in the build tree's include/.
set(DMPC_GENERATED_INCLUDE_DIR ${CMAKE_CURRENT_BINARY_DIR}/include)
configure_file(cmake/version.hpp.in ${DMPC_GENERATED_INCLUDE_DIR}/dmpc/version.hpp @ONLY)
target_include_directories(dmpc PUBLIC $<BUILD_INTERFACE:${DMPC_GENERATED_INCLUDE_DIR}>)

# Further exported targets register themselves with dmpc_add_component (cmake/), which
# records them for install(EXPORT) and their find_dependency lines for the config file.
if(DMPC_BUILD_TESTS)
  enable_testing()
endif()
option(DMPC_BUILD_PLANTS "Build the plant modules (four-tank needs SUNDIALS CVODE)" ${DMPC_MASTER_PROJECT})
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
  get_property(_components GLOBAL PROPERTY DMPC_EXPORT_TARGETS)
  get_property(_dependencies GLOBAL PROPERTY DMPC_CONFIG_DEPENDENCIES)
  list(APPEND DMPC_EXPORT_TARGETS ${_components})
  list(REMOVE_DUPLICATES DMPC_EXPORT_TARGETS)
  string(APPEND DMPC_CONFIG_DEPENDENCIES "${_dependencies}")
  set(DMPC_CMAKE_DIR ${CMAKE_INSTALL_LIBDIR}/cmake/dmpc)
  install(TARGETS ${DMPC_EXPORT_TARGETS} EXPORT dmpcTargets
    ARCHIVE DESTINATION ${CMAKE_INSTALL_LIBDIR}
    LIBRARY DESTINATION ${CMAKE_INSTALL_LIBDIR}
    RUNTIME DESTINATION ${CMAKE_INSTALL_BINDIR})
  install(DIRECTORY include/dmpc DESTINATION ${CMAKE_INSTALL_INCLUDEDIR})
  install(FILES ${DMPC_GENERATED_INCLUDE_DIR}/dmpc/version.hpp
          DESTINATION ${CMAKE_INSTALL_INCLUDEDIR}/dmpc)
  install(FILES LICENSE DESTINATION ${CMAKE_INSTALL_DOCDIR})
  install(EXPORT dmpcTargets NAMESPACE dmpc:: DESTINATION ${DMPC_CMAKE_DIR})
  configure_package_config_file(cmake/dmpcConfig.cmake.in
    ${CMAKE_CURRENT_BINARY_DIR}/dmpcConfig.cmake
    INSTALL_DESTINATION ${DMPC_CMAKE_DIR})
  write_basic_package_version_file(${CMAKE_CURRENT_BINARY_DIR}/dmpcConfigVersion.cmake
    COMPATIBILITY SameMinorVersion)
  install(FILES ${CMAKE_CURRENT_BINARY_DIR}/dmpcConfig.cmake
                ${CMAKE_CURRENT_BINARY_DIR}/dmpcConfigVersion.cmake
          DESTINATION ${DMPC_CMAKE_DIR})
endif()
