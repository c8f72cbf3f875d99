find_package(benchmark REQUIRED)

add_executable(bench_controllers bench_controllers.cpp)
target_link_libraries(bench_controllers PRIVATE dmpc::dmpc benchmark::benchmark benchmark::benchmark_main)
# The building benchmark on the plant module when it is built (DMPC_BUILD_PLANTS).
if(TARGET dmpc::building)
  target_link_libraries(bench_controllers PRIVATE dmpc::building)
  target_compile_definitions(bench_controllers PRIVATE DMPC_BENCH_BUILDING=1)
endif()

# Closed-loop QP sequences through every dmpc QP solver (issue 12, docs/solvers.md); the
# four-tank sequences need the linearised model of dmpc::plants (DMPC_BUILD_PLANTS).
add_executable(bench_qp bench_qp.cpp)
target_link_libraries(bench_qp PRIVATE dmpc::dmpc benchmark::benchmark)
if(TARGET dmpc::plants)
  target_link_libraries(bench_qp PRIVATE dmpc::plants)
  target_compile_definitions(bench_qp PRIVATE DMPC_BENCH_FOUR_TANK=1)
endif()

# Optional comparisons, compiled from source trees outside the project into bench_qp only
# (never a dependency of the library, never committed): -DDMPC_COMPARE_QPOASES_DIR=<qpOASES
# source tree>, -DDMPC_COMPARE_OSQP_DIR=<OSQP 1.x source tree> (with
# -DDMPC_COMPARE_QDLDL_DIR=<qdldl source tree> when OSQP cannot download qdldl itself). Each is
# built by its own CMake project (ExternalProject, Release, static), with its own flags.
set(DMPC_COMPARE_QPOASES_DIR "" CACHE PATH "qpOASES source tree for bench_qp's comparison")
set(DMPC_COMPARE_OSQP_DIR "" CACHE PATH "OSQP source tree for bench_qp's comparison")
set(DMPC_COMPARE_QDLDL_DIR "" CACHE PATH "qdldl source tree for OSQP (offline builds)")
if(DMPC_COMPARE_QPOASES_DIR OR DMPC_COMPARE_OSQP_DIR)
  include(ExternalProject)
endif()
if(DMPC_COMPARE_QPOASES_DIR)
  set(_qpoases_prefix ${CMAKE_CURRENT_BINARY_DIR}/qpoases)
  ExternalProject_Add(compare_qpoases
    SOURCE_DIR ${DMPC_COMPARE_QPOASES_DIR}
    PREFIX ${_qpoases_prefix}
    CMAKE_ARGS -DCMAKE_BUILD_TYPE=Release -DCMAKE_INSTALL_PREFIX=${_qpoases_prefix}/install
               -DBUILD_SHARED_LIBS=OFF -DQPOASES_BUILD_EXAMPLES=OFF
               -DCMAKE_POSITION_INDEPENDENT_CODE=ON
    BUILD_BYPRODUCTS ${_qpoases_prefix}/install/lib/libqpOASES.a)
  file(MAKE_DIRECTORY ${_qpoases_prefix}/install/include)
  add_library(compare_qpoases_lib STATIC IMPORTED)
  set_target_properties(compare_qpoases_lib PROPERTIES
    IMPORTED_LOCATION ${_qpoases_prefix}/install/lib/libqpOASES.a
    INTERFACE_INCLUDE_DIRECTORIES ${_qpoases_prefix}/install/include)
  add_dependencies(bench_qp compare_qpoases)
  target_link_libraries(bench_qp PRIVATE compare_qpoases_lib)
  target_compile_definitions(bench_qp PRIVATE DMPC_BENCH_QPOASES=1)
endif()
if(DMPC_COMPARE_OSQP_DIR)
  set(_osqp_prefix ${CMAKE_CURRENT_BINARY_DIR}/osqp)
  set(_osqp_args -DCMAKE_BUILD_TYPE=Release -DCMAKE_INSTALL_PREFIX=${_osqp_prefix}/install
                 -DOSQP_BUILD_SHARED_LIB=OFF -DOSQP_BUILD_STATIC_LIB=ON
                 -DOSQP_BUILD_DEMO_EXE=OFF -DOSQP_BUILD_UNITTESTS=OFF
                 -DOSQP_ENABLE_PRINTING=OFF -DOSQP_ENABLE_PROFILING=OFF
                 -DOSQP_ENABLE_INTERRUPT=OFF -DCMAKE_POSITION_INDEPENDENT_CODE=ON)
  if(DMPC_COMPARE_QDLDL_DIR)
    list(APPEND _osqp_args -DFETCHCONTENT_SOURCE_DIR_QDLDL=${DMPC_COMPARE_QDLDL_DIR})
  endif()
  ExternalProject_Add(compare_osqp
    SOURCE_DIR ${DMPC_COMPARE_OSQP_DIR}
    PREFIX ${_osqp_prefix}
    CMAKE_ARGS ${_osqp_args}
    BUILD_BYPRODUCTS ${_osqp_prefix}/install/lib/libosqpstatic.a)
  file(MAKE_DIRECTORY ${_osqp_prefix}/install/include/osqp)
  add_library(compare_osqp_lib STATIC IMPORTED)
  set_target_properties(compare_osqp_lib PROPERTIES
    IMPORTED_LOCATION ${_osqp_prefix}/install/lib/libosqpstatic.a
    INTERFACE_INCLUDE_DIRECTORIES ${_osqp_prefix}/install/include/osqp)
  add_dependencies(bench_qp compare_osqp)
  target_link_libraries(bench_qp PRIVATE compare_osqp_lib m)
  target_compile_definitions(bench_qp PRIVATE DMPC_BENCH_OSQP=1)
endif()

# One local solve of each multirobot variant (paper section 5.2); needs the robots plant module.
if(TARGET dmpc::robots)
  add_executable(bench_robots bench_robots.cpp)
  target_link_libraries(bench_robots PRIVATE dmpc::robots benchmark::benchmark benchmark::benchmark_main)
endif()

# The full 6000 s four-tank closed loop of each controller, CVODE plant included (paper
# section 5.1, docs/four_tank.md); needs the four-tank plant module.
if(TARGET dmpc::plants)
  add_executable(bench_four_tank bench_four_tank.cpp)
  target_link_libraries(bench_four_tank PRIVATE dmpc::plants benchmark::benchmark benchmark::benchmark_main)
endif()

# How every cost grows with the number of subsystems (docs/scale.md): `bench_scale --sweep DIR`.
find_package(CLI11 REQUIRED)
find_package(nlohmann_json 3 REQUIRED)
add_executable(bench_scale bench_scale.cpp)
target_link_libraries(bench_scale PRIVATE dmpc::dmpc benchmark::benchmark CLI11::CLI11
                                          nlohmann_json::nlohmann_json)
