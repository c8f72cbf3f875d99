# ctest driver: configure, build and run the consumer project.
#   -DMODE=installed -DDMPC_BUILD_DIR=... -DWORK_DIR=... [-DWITH_PLANTS=ON] [-DWITH_ZMQ=ON]
#                                     install dmpc, then find_package (and use the plant modules,
#                                     the ZeroMQ transport)
#   -DMODE=subdirectory -DDMPC_SOURCE_DIR=... -DWORK_DIR=...
#   -DMODE=installed ... -DCORE_ONLY=ON   the components' dependencies hidden: the consumer of
#                                     dmpc::dmpc alone must configure, build and run
#   -DMODE=installed ... -DREQUIRE=plants -DHIDE=SUNDIALS -DEXPECT_ERROR=<regex>
#                                     configuring must fail with that message
# Both modes build and run the compiled consumer (dmpc::dmpc); the installed mode also the
# header-only one (dmpc::header_only, long double: one heavy translation unit, so not twice).
file(REMOVE_RECURSE ${WORK_DIR})
set(consumer_src ${CMAKE_CURRENT_LIST_DIR})
if(MODE STREQUAL "installed")
  execute_process(COMMAND ${CMAKE_COMMAND} --install ${DMPC_BUILD_DIR} --prefix ${WORK_DIR}/prefix
                  RESULT_VARIABLE rc)
  if(rc)
    message(FATAL_ERROR "install failed: ${rc}")
  endif()
  # Installed beside the headers and the libraries: the generated version header, the licence.
  foreach(f include/dmpc/version.hpp share/doc/dmpc/LICENSE)
    if(NOT EXISTS ${WORK_DIR}/prefix/${f})
      message(FATAL_ERROR "the installed package has no ${f}")
    endif()
  endforeach()
  set(args -DCMAKE_PREFIX_PATH=${WORK_DIR}/prefix)
  set(components "")
  if(CORE_ONLY)
    # Every dependency of a component, hidden from find_package (dmpc::robots has none).
    set(HIDE SUNDIALS cppzmq ZeroMQ nlohmann_json Spectra)
    list(APPEND args -DDMPC_CONSUMER_CORE_ONLY=ON -DDMPC_CONSUMER_HEADER_ONLY=OFF)
  elseif(REQUIRE)
    set(components ${REQUIRE})
  else()
    if(WITH_PLANTS)
      list(APPEND components plants robots building)
    endif()
    if(WITH_ZMQ)
      list(APPEND components zmq)
    endif()
    if(components)
      list(APPEND components header_only)  # the installed mode builds the header-only consumer
    endif()
  endif()
  foreach(package IN LISTS HIDE)
    list(APPEND args -DCMAKE_DISABLE_FIND_PACKAGE_${package}=ON)
  endforeach()
  list(JOIN components "," components)  # one argument; the consumer splits it
  # No build type either: the consumers are compiled at -O0 (the header-only one, long double,
  # is the heaviest unit of the test), and the imported Release libraries are found all the
  # same (a configuration the package lacks maps to the one it has).
  list(APPEND args "-DDMPC_CONSUMER_COMPONENTS=${components}" -DCMAKE_BUILD_TYPE=None)
else()
  # No build type: this rebuilds the core from source, and -O0 without debug information
  # compiles it fastest; the consumer uses double only, so the float instantiations are left
  # out (DMPC_INSTANTIATE_FLOAT, which this also tests).
  set(args -DDMPC_SOURCE_DIR=${DMPC_SOURCE_DIR} -DDMPC_BUILD_PLANTS=OFF -DDMPC_BUILD_TOOLS=OFF
           -DDMPC_BUILD_IO=OFF -DDMPC_BUILD_ZMQ=OFF -DCMAKE_BUILD_TYPE=None
           -DDMPC_INSTANTIATE_FLOAT=OFF -DDMPC_CONSUMER_HEADER_ONLY=OFF)
endif()
execute_process(COMMAND ${CMAKE_COMMAND} -S ${consumer_src} -B ${WORK_DIR}/build
                        -DCMAKE_BUILD_TYPE=Release ${args} RESULT_VARIABLE rc
                        OUTPUT_VARIABLE out ERROR_VARIABLE out)
if(EXPECT_ERROR)
  if(NOT rc)
    message(FATAL_ERROR "configure succeeded, expected it to fail with: ${EXPECT_ERROR}\n${out}")
  endif()
  if(NOT out MATCHES "${EXPECT_ERROR}")
    message(FATAL_ERROR "configure failed without the message ${EXPECT_ERROR}:\n${out}")
  endif()
  return()
endif()
if(rc)
  message(FATAL_ERROR "configure failed: ${rc}\n${out}")
endif()
execute_process(COMMAND ${CMAKE_COMMAND} --build ${WORK_DIR}/build -j2 RESULT_VARIABLE rc)
if(rc)
  message(FATAL_ERROR "build failed: ${rc}")
endif()
set(exes consumer)
if(MODE STREQUAL "installed" AND NOT CORE_ONLY)
  list(APPEND exes consumer_header_only)
endif()
# Runs one consumer of the build; fails the test when it fails.
function(run_consumer exe)
  execute_process(COMMAND ${WORK_DIR}/build/${exe} RESULT_VARIABLE rc)
  if(rc)
    message(FATAL_ERROR "${exe} failed: ${rc}")
  endif()
endfunction()
foreach(exe IN LISTS exes)
  run_consumer(${exe})
endforeach()
# The plant modules, installed with the package when they were built (the add_subdirectory mode
# builds without them).
if(MODE STREQUAL "installed" AND WITH_PLANTS)
  if(NOT EXISTS ${WORK_DIR}/build/consumer_plants)
    message(FATAL_ERROR "the installed package has no dmpc::plants / dmpc::robots / dmpc::building")
  endif()
  run_consumer(consumer_plants)
endif()
if(MODE STREQUAL "installed" AND WITH_ZMQ)
  if(NOT EXISTS ${WORK_DIR}/build/consumer_zmq)
    message(FATAL_ERROR "the installed package has no dmpc::zmq")
  endif()
  run_consumer(consumer_zmq)
endif()
