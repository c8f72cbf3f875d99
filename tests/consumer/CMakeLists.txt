# A downstream project: uses dmpc through find_package (installed) or add_subdirectory.
cmake_minimum_required(VERSION 3.20)
project(dmpc_consumer LANGUAGES CXX)

set(DMPC_SOURCE_DIR "" CACHE PATH "Use dmpc through add_subdirectory from this source tree")
set(DMPC_CONSUMER_COMPONENTS "" CACHE STRING
    "The components find_package(dmpc) must find, separated by commas")
string(REPLACE "," ";" DMPC_CONSUMER_COMPONENTS "${DMPC_CONSUMER_COMPONENTS}")
option(DMPC_CONSUMER_CORE_ONLY "Fail unless the package gave dmpc::dmpc and no component" OFF)
if(DMPC_SOURCE_DIR)
  add_subdirectory(${DMPC_SOURCE_DIR} dmpc-build)
elseif(DMPC_CONSUMER_COMPONENTS)
  find_package(dmpc 0.1 REQUIRED COMPONENTS ${DMPC_CONSUMER_COMPONENTS})
else()
  find_package(dmpc 0.1 REQUIRED)
endif()
if(DMPC_CONSUMER_CORE_ONLY)
  # Run with the components' dependencies hidden: the package must still give the core.
  foreach(t dmpc::header_only dmpc::io dmpc::plants dmpc::zmq)
    if(TARGET ${t})
      message(FATAL_ERROR "${t} was loaded although its dependency is hidden")
    endif()
  endforeach()
  foreach(t dmpc::robots dmpc::building)
    if(NOT TARGET ${t})
      message(FATAL_ERROR "${t} (no dependency) was not loaded")
    endif()
  endforeach()
endif()

add_executable(consumer main.cpp)
target_link_libraries(consumer PRIVATE dmpc::dmpc)
# The version find_package read from dmpcConfigVersion.cmake; main.cpp compares the header's.
if(NOT DMPC_SOURCE_DIR)
  target_compile_definitions(consumer PRIVATE DMPC_CONSUMER_PACKAGE_VERSION="${dmpc_VERSION}")
endif()

# The header-only library: nothing of dmpc to link, instantiated here for long double.
option(DMPC_CONSUMER_HEADER_ONLY "Also build the header-only consumer (dmpc::header_only)" ON)
if(DMPC_CONSUMER_HEADER_ONLY)
  add_executable(consumer_header_only main_header_only.cpp)
  target_link_libraries(consumer_header_only PRIVATE dmpc::header_only)
endif()

# The plant modules, when the package has them (headers under dmpc/plants/).
if(TARGET dmpc::plants AND TARGET dmpc::robots AND TARGET dmpc::building)
  add_executable(consumer_plants main_plants.cpp)
  target_link_libraries(consumer_plants PRIVATE dmpc::plants dmpc::robots dmpc::building)
endif()

# The ZeroMQ transport, when the package has it (headers under dmpc/transport/).
if(TARGET dmpc::zmq)
  add_executable(consumer_zmq main_zmq.cpp)
  target_link_libraries(consumer_zmq PRIVATE dmpc::zmq)
endif()
