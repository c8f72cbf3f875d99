# The project's warning set: one INTERFACE target, dmpc_warnings, that dmpc_apply_warnings()
# links into every target this source tree defines. It is linked as $<BUILD_INTERFACE:...>, so
# it is neither exported nor seen by consumers (find_package or add_subdirectory): their code
# builds with their own flags.
#
# Third-party headers (Eigen, Spectra, GoogleTest, benchmark, cppzmq, CLI11, nlohmann-json,
# SUNDIALS) come in through imported targets or /usr/include, both searched as system
# directories (-isystem), so their warnings do not count.
option(DMPC_WARNINGS_AS_ERRORS "Treat the project's warnings as errors (CI turns this on)" OFF)

add_library(dmpc_warnings INTERFACE)
# Left out, with what they found in the tree when chosen (GCC 12):
#   -Wsign-conversion        141 places, 20 in the core: Eigen's signed Index against size_t
#   -Wuseless-cast           11 places, 2 in the core, GCC only: casts to Index of an Index
#   -Wmissing-declarations   transport/src/tcp_meter.cpp (read_tcp_info is declared by hand in
#                            zmq_node.cpp, not in a shared header): for the transport rework
#   -Wmissing-field-initializers (off): Subsystem{A, B, C} leaves `couplings` empty by design
#                            (docs/api.md)
if(CMAKE_CXX_COMPILER_ID MATCHES "GNU|Clang")
  target_compile_options(dmpc_warnings INTERFACE
    -Wall -Wextra -Wpedantic -Wshadow -Wconversion -Wdouble-promotion -Wnon-virtual-dtor
    -Woverloaded-virtual -Wcast-qual -Wold-style-cast -Wformat=2 -Wextra-semi -Wundef
    -Wzero-as-null-pointer-constant -Wsuggest-override -Wno-missing-field-initializers)
  if(CMAKE_CXX_COMPILER_ID STREQUAL "GNU")
    target_compile_options(dmpc_warnings INTERFACE -Wduplicated-cond -Wduplicated-branches -Wlogical-op)
  else()
    # clang's -Wconversion also warns on every Index -> size_t (std::vector subscripts); g++'s,
    # the one the warnings-as-errors build uses, does not: the same set in both.
    target_compile_options(dmpc_warnings INTERFACE -Wno-sign-conversion)
  endif()
  if(DMPC_WARNINGS_AS_ERRORS)
    target_compile_options(dmpc_warnings INTERFACE -Werror)
  endif()
endif()

# dmpc_apply_warnings(<dir>): links dmpc_warnings into every compiled target defined in <dir>
# and its subdirectories. Called once, at the end of the top-level CMakeLists.txt.
function(dmpc_apply_warnings dir)
  get_property(_targets DIRECTORY ${dir} PROPERTY BUILDSYSTEM_TARGETS)
  foreach(_t IN LISTS _targets)
    get_target_property(_type ${_t} TYPE)
    if(_type MATCHES "^(EXECUTABLE|STATIC_LIBRARY|SHARED_LIBRARY|MODULE_LIBRARY|OBJECT_LIBRARY)$")
      target_link_libraries(${_t} PRIVATE $<BUILD_INTERFACE:dmpc_warnings>)
    endif()
  endforeach()
  get_property(_subdirs DIRECTORY ${dir} PROPERTY SUBDIRECTORIES)
  foreach(_d IN LISTS _subdirs)
    dmpc_apply_warnings(${_d})
  endforeach()
endfunction()
