# The ZeroMQ transport (docs/distributed.md): dmpc::zmq implements dmpc::Exchange over PUB/SUB
# sockets. Optional: without Debian's libzmq3-dev + cppzmq-dev this directory adds nothing.
find_package(cppzmq QUIET)
if(NOT cppzmq_FOUND)
  message(STATUS "dmpc: cppzmq not found, the ZeroMQ transport (dmpc::zmq) is skipped")
  return()
endif()

# The public header does not include zmq.hpp, so cppzmq is private. A static dmpc_zmq carries
# $<LINK_ONLY:cppzmq> (hence libzmq) in its interface, so consumers need cppzmq found too.
dmpc_add_component(dmpc_zmq EXPORT_NAME zmq
  SOURCES src/wire.cpp src/zmq_node.cpp src/zmq_exchange.cpp src/tcp_meter.cpp
  INCLUDE_DIR ${CMAKE_CURRENT_SOURCE_DIR}/include
  PUBLIC_LIBS dmpc::dmpc PRIVATE_LIBS cppzmq
  DEPENDENCY "find_dependency(cppzmq)")

# -- codec unit tests (no processes) -------------------------------------------------------
if(DMPC_BUILD_TESTS)
  dmpc_add_test(test_zmq_wire SOURCES tests/test_wire.cpp LIBS dmpc::zmq)
  # A chain of 32 controller nodes (threads) and a plant node over loopback: neighbourhood
  # links, O(couplings) connections, moves equal to the in-process run.
  dmpc_add_test(test_zmq_chain SOURCES tests/test_chain.cpp LIBS dmpc::zmq)
endif()

# -- round-trip benchmark ------------------------------------------------------------------
option(DMPC_ZMQ_BENCHMARKS "Build bench_exchange even when DMPC_BUILD_BENCHMARKS is off" OFF)
if(DMPC_BUILD_BENCHMARKS OR DMPC_ZMQ_BENCHMARKS)
  find_package(benchmark REQUIRED)
  add_executable(bench_exchange bench/bench_exchange.cpp)
  target_link_libraries(bench_exchange PRIVATE dmpc::zmq benchmark::benchmark)
endif()

# -- the four-tank launcher and the multi-process tests ------------------------------------
# They need dmpc::plants, whose directory the top level adds after this one, so they are
# defined at the end of the top-level directory (deferred call), when it is known whether
# dmpc::plants exists. The paths are baked in now (EVAL), the target test then.
function(dmpc_zmq_add_four_tank src bin)
  if(NOT (DMPC_BUILD_EXAMPLES OR DMPC_BUILD_TESTS))
    return()
  endif()
  if(NOT TARGET dmpc::plants)
    message(STATUS "dmpc: no dmpc::plants, four_tank_distributed and its tests are skipped")
    return()
  endif()
  find_package(CLI11 REQUIRED)
  find_package(nlohmann_json 3 REQUIRED)
  add_executable(four_tank_distributed ${src}/examples/four_tank_distributed.cpp)
  target_link_libraries(four_tank_distributed PRIVATE dmpc::zmq dmpc::plants CLI11::CLI11
                                                      nlohmann_json::nlohmann_json)
  set_target_properties(four_tank_distributed PROPERTIES RUNTIME_OUTPUT_DIRECTORY ${bin})
  if(CMAKE_CXX_COMPILER_ID MATCHES "GNU|Clang")
    target_compile_options(four_tank_distributed PRIVATE -Wall -Wextra -Wpedantic)
  endif()
  if(DMPC_BUILD_TESTS)
    find_package(GTest REQUIRED)
    find_package(cppzmq REQUIRED)  # imported targets are per directory: this is the top level
    include(GoogleTest)
    add_executable(test_zmq_processes ${src}/tests/test_processes.cpp)
    # cppzmq directly too: the malformed-frame test sends from a raw ZeroMQ socket.
    target_link_libraries(test_zmq_processes PRIVATE dmpc::zmq cppzmq nlohmann_json::nlohmann_json
                                                     GTest::gtest GTest::gtest_main)
    target_compile_definitions(test_zmq_processes PRIVATE
      DMPC_FOUR_TANK_DISTRIBUTED="$<TARGET_FILE:four_tank_distributed>")
    add_dependencies(test_zmq_processes four_tank_distributed)
    set_target_properties(test_zmq_processes PROPERTIES RUNTIME_OUTPUT_DIRECTORY ${bin})
    gtest_discover_tests(test_zmq_processes DISCOVERY_TIMEOUT 60 PROPERTIES TIMEOUT 120)
  endif()
endfunction()
cmake_language(EVAL CODE "cmake_language(DEFER DIRECTORY [[${PROJECT_SOURCE_DIR}]] CALL dmpc_zmq_add_four_tank [[${CMAKE_CURRENT_SOURCE_DIR}]] [[${CMAKE_CURRENT_BINARY_DIR}]])")
