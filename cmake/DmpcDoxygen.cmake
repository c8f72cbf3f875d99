# The API reference: target `doxygen` (Doxygen, docs/Doxyfile.in), HTML in <build>/doc/html.
#
# Input: the public headers of every component, i.e. include/dmpc, <component>/include and
# plants/<plant>/include (found by glob, so a component moved into a directory of its own is
# picked up), the generated <dmpc/version.hpp>, and README.md as the main page. Definitions
# (*-inl.hpp) and the detail namespaces are left out. Every public declaration is documented:
# WARN_IF_UNDOCUMENTED is on, and with DMPC_DOXYGEN_WARN_AS_ERROR the target fails on any
# warning. The test `doxygen` (when the tests are built) always fails on a warning.
option(DMPC_DOXYGEN_WARN_AS_ERROR "Fail the doxygen target on any Doxygen warning" OFF)

find_package(Doxygen)
if(NOT DOXYGEN_FOUND)
  message(STATUS "dmpc: Doxygen not found, no `doxygen` target (apt-get install doxygen)")
  return()
endif()

file(GLOB _dmpc_doc_include_dirs LIST_DIRECTORIES true
     ${PROJECT_SOURCE_DIR}/include
     ${PROJECT_SOURCE_DIR}/*/include
     ${PROJECT_SOURCE_DIR}/plants/*/include)
# Not the generated include/ of a build tree configured inside the source tree.
foreach(_d IN LISTS _dmpc_doc_include_dirs)
  get_filename_component(_parent ${_d} DIRECTORY)
  if(NOT IS_DIRECTORY ${_d}/dmpc OR EXISTS ${_parent}/CMakeCache.txt)
    list(REMOVE_ITEM _dmpc_doc_include_dirs ${_d})
  endif()
endforeach()
list(APPEND _dmpc_doc_include_dirs ${DMPC_GENERATED_INCLUDE_DIR})
set(DMPC_DOXYGEN_INPUT "")
foreach(_d IN LISTS _dmpc_doc_include_dirs)
  string(APPEND DMPC_DOXYGEN_INPUT " \"${_d}\"")
endforeach()
set(DMPC_DOXYGEN_STRIP_FROM_INC_PATH "${DMPC_DOXYGEN_INPUT}")
string(APPEND DMPC_DOXYGEN_INPUT " \"${PROJECT_SOURCE_DIR}/README.md\"")
set(DMPC_DOXYGEN_OUTPUT_DIR ${PROJECT_BINARY_DIR}/doc)
if(DMPC_DOXYGEN_WARN_AS_ERROR)
  set(DMPC_DOXYGEN_WARN_AS_ERROR_VALUE FAIL_ON_WARNINGS)
else()
  set(DMPC_DOXYGEN_WARN_AS_ERROR_VALUE NO)
endif()
configure_file(${PROJECT_SOURCE_DIR}/docs/Doxyfile.in ${PROJECT_BINARY_DIR}/Doxyfile @ONLY)

add_custom_target(doxygen
  COMMAND Doxygen::doxygen ${PROJECT_BINARY_DIR}/Doxyfile
  WORKING_DIRECTORY ${PROJECT_SOURCE_DIR}
  COMMENT "API reference (Doxygen): ${DMPC_DOXYGEN_OUTPUT_DIR}/html/index.html"
  VERBATIM)

if(DMPC_BUILD_TESTS)
  # The same run into a directory of its own, failing on any warning whatever the option
  # says (a few seconds).
  file(WRITE ${PROJECT_BINARY_DIR}/Doxyfile.test
       "@INCLUDE = \"${PROJECT_BINARY_DIR}/Doxyfile\"\n"
       "OUTPUT_DIRECTORY = \"${PROJECT_BINARY_DIR}/doc-test\"\n"
       "WARN_AS_ERROR = FAIL_ON_WARNINGS\n")
  add_test(NAME doxygen COMMAND Doxygen::doxygen ${PROJECT_BINARY_DIR}/Doxyfile.test
           WORKING_DIRECTORY ${PROJECT_SOURCE_DIR})
endif()
