# The ZeroMQ transport (docs/distributed.md): dmpc::zmq implements dmpc::Exchange over PUB/SUB
# sockets, with the node loops and the local launcher on top. Optional: without Debian's
# libzmq3-dev + cppzmq-dev this directory adds nothing.
find_package(cppzmq QUIET)
if(NOT cppzmq_FOUND)
  message(STATUS "dmpc: cppzmq not found, the ZeroMQ transport (dmpc::zmq) is skipped")
  return()
endif()

# The public headers do not include zmq.hpp, so cppzmq is private. A static dmpc_zmq carries
# $<LINK_ONLY:cppzmq> (hence libzmq) in its interface, so consumers need cppzmq found too.
dmpc_add_component(dmpc_zmq EXPORT_NAME zmq
  SOURCES src/wire.cpp src/zmq_node.cpp src/zmq_exchange.cpp src/tcp_meter.cpp
          src/zmq_nodes.cpp src/local_launch.cpp src/curve.cpp
  INCLUDE_DIR ${CMAKE_CURRENT_SOURCE_DIR}/include
  PUBLIC_LIBS dmpc::dmpc PRIVATE_LIBS cppzmq
  DEPENDENCY "cppzmq")

# -- tests without the four-tank plant -----------------------------------------------------
if(DMPC_BUILD_TESTS)
  dmpc_add_test(test_zmq_wire SOURCES tests/test_wire.cpp LIBS dmpc::zmq)
  # A chain of 32 controller nodes (threads) and a plant node over loopback: neighbourhood
  # links, O(couplings) connections, moves equal to the in-process run.
  dmpc_add_test(test_zmq_chain SOURCES tests/test_chain.cpp LIBS dmpc::zmq SERIAL)
  # The library pieces: ports, option checks, ControllerNode + PlantNode over loopback
  # (threads), the launcher on /bin/sh processes.
  dmpc_add_test(test_zmq_runtime SOURCES tests/test_runtime.cpp LIBS dmpc::zmq SERIAL)
  # It checks that docs/distributed.md quotes its usage example verbatim.
  target_compile_definitions(test_zmq_runtime PRIVATE
    DMPC_THIS_TEST_SOURCE="${CMAKE_CURRENT_SOURCE_DIR}/tests/test_runtime.cpp"
    DMPC_DISTRIBUTED_DOC="${PROJECT_SOURCE_DIR}/docs/distributed.md")
  # Authenticated links (CURVE): the loop unchanged, intruders without a listed key shut out,
  # bad keys named. cppzmq directly: the intruders are raw ZeroMQ sockets.
  dmpc_add_test(test_zmq_curve SOURCES tests/test_curve.cpp LIBS dmpc::zmq cppzmq SERIAL)
endif()

# -- round-trip benchmark ------------------------------------------------------------------
option(DMPC_ZMQ_BENCHMARKS "Build bench_exchange even when DMPC_BUILD_BENCHMARKS is off" OFF)
if(DMPC_BUILD_BENCHMARKS OR DMPC_ZMQ_BENCHMARKS)
  find_package(benchmark REQUIRED)
  add_executable(bench_exchange bench/bench_exchange.cpp)
  target_link_libraries(bench_exchange PRIVATE dmpc::zmq benchmark::benchmark)
endif()

# -- the four-tank example and the multi-process tests -------------------------------------
# They drive the four-tank plant: the top level adds plants/ before this directory, so
# dmpc::plants exists here when the plant modules are built (DMPC_BUILD_PLANTS, CVODE).
if((DMPC_BUILD_EXAMPLES OR DMPC_BUILD_TESTS) AND NOT TARGET dmpc::plants)
  message(STATUS "dmpc: no dmpc::plants, four_tank_distributed and its tests are skipped")
elseif(DMPC_BUILD_EXAMPLES OR DMPC_BUILD_TESTS)
  find_package(CLI11 REQUIRED)
  find_package(nlohmann_json 3 REQUIRED)
  add_executable(four_tank_distributed examples/four_tank_distributed.cpp examples/four_tank_setup.cpp)
  target_link_libraries(four_tank_distributed PRIVATE dmpc::zmq dmpc::plants CLI11::CLI11
                                                      nlohmann_json::nlohmann_json)
  if(DMPC_BUILD_TESTS)
    find_package(GTest REQUIRED)
    include(GoogleTest)
    add_executable(test_zmq_processes tests/test_processes.cpp)
    # cppzmq directly too: the malformed-frame test sends from a raw ZeroMQ socket.
    target_link_libraries(test_zmq_processes PRIVATE dmpc::zmq dmpc::plants cppzmq nlohmann_json::nlohmann_json
                                                     GTest::gtest GTest::gtest_main)
    target_compile_definitions(test_zmq_processes PRIVATE
      DMPC_FOUR_TANK_DISTRIBUTED="$<TARGET_FILE:four_tank_distributed>")
    add_dependencies(test_zmq_processes four_tank_distributed)
    # Real processes with deadlines: alone, not beside the other tests.
    gtest_discover_tests(test_zmq_processes DISCOVERY_TIMEOUT 60
                         PROPERTIES TIMEOUT 120 RUN_SERIAL TRUE)
    # scripts/soak.sh itself, tiny (the shortened soak's checks are the Processes.Soak* test):
    # it runs, every process ends as intended, both kills and restarts are in its summary.
    set(_soak_out "${CMAKE_CURRENT_BINARY_DIR}/soak_script_test")
    add_test(NAME soak_script
             COMMAND bash -c "\"$0\" --bin \"$1\" --out \"$2\" --samples 600 --kill-every 200 --kill-first 200 \
                      --period-ms 5 --restart-after-ms 100 --monitor-every 50 --deadline-ms 30 \
                      --move-deadline-ms 60 && grep -q 'kills 2, restarts 2' \"$2/summary.txt\""
                     "${PROJECT_SOURCE_DIR}/scripts/soak.sh" "$<TARGET_FILE:four_tank_distributed>"
                     "${_soak_out}")
    set_tests_properties(soak_script PROPERTIES TIMEOUT 120 RUN_SERIAL TRUE)
  endif()
endif()
