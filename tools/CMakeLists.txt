# Command-line tools on top of the JSON configuration reader dmpc::io (io/,
# docs/config_format.md). CLI11 enters the build only here.
if(NOT TARGET dmpc::io)
  message(FATAL_ERROR "dmpc: the tools (DMPC_BUILD_TOOLS) need dmpc::io: turn DMPC_BUILD_IO on")
endif()
find_package(CLI11 REQUIRED)

add_executable(dmpc-stability dmpc_stability.cpp)
target_link_libraries(dmpc-stability PRIVATE dmpc::io CLI11::CLI11)
add_executable(dmpc-tune dmpc_tune.cpp)
target_link_libraries(dmpc-tune PRIVATE dmpc::io CLI11::CLI11)
if(DMPC_INSTALL)
  install(TARGETS dmpc-stability dmpc-tune RUNTIME DESTINATION ${CMAKE_INSTALL_BINDIR})
endif()

if(DMPC_BUILD_TESTS)

  # Runs the command after "--" and checks its exit code, text in stdout/stderr and, with
  # EXPECT_CONTROLLERS, that stdout is JSON with that many controllers, each with a boolean
  # "stable" and a numeric "spectral_radius". Generated here to keep the source tree small.
  set(_expect ${CMAKE_CURRENT_BINARY_DIR}/expect_exit.cmake)
  file(WRITE ${_expect} [=[
set(cmd "")
set(after OFF)
math(EXPR last "${CMAKE_ARGC} - 1")
foreach(i RANGE 1 ${last})
  if(after)
    list(APPEND cmd "${CMAKE_ARGV${i}}")
  elseif("${CMAKE_ARGV${i}}" STREQUAL "--")
    set(after ON)
  endif()
endforeach()
execute_process(COMMAND ${cmd} RESULT_VARIABLE code OUTPUT_VARIABLE out ERROR_VARIABLE err)
set(report "command: ${cmd}\nexit code: ${code}\nstdout:\n${out}\nstderr:\n${err}")
if(NOT "${code}" STREQUAL "${EXPECT_CODE}")
  message(FATAL_ERROR "expected exit code ${EXPECT_CODE}\n${report}")
endif()
foreach(stream STDOUT STDERR)
  if(DEFINED EXPECT_${stream})
    string(TOLOWER ${stream} s)
    if(s STREQUAL "stdout")
      set(text "${out}")
    else()
      set(text "${err}")
    endif()
    string(FIND "${text}" "${EXPECT_${stream}}" at)
    if(at EQUAL -1)
      message(FATAL_ERROR "expected '${EXPECT_${stream}}' in ${s}\n${report}")
    endif()
  endif()
endforeach()
if(DEFINED EXPECT_CONTROLLERS)
  string(JSON n ERROR_VARIABLE jerr LENGTH "${out}" controllers)
  if(jerr OR NOT n EQUAL EXPECT_CONTROLLERS)
    message(FATAL_ERROR "expected JSON with ${EXPECT_CONTROLLERS} controllers (${jerr})\n${report}")
  endif()
  math(EXPR lastc "${n} - 1")
  foreach(k RANGE 0 ${lastc})
    string(JSON name MEMBER "${out}" controllers ${k})
    string(JSON t1 TYPE "${out}" controllers ${name} stable)
    string(JSON t2 TYPE "${out}" controllers ${name} spectral_radius)
    if(NOT t1 STREQUAL "BOOLEAN" OR NOT t2 STREQUAL "NUMBER")
      message(FATAL_ERROR "controller ${name}: stable is ${t1}, spectral_radius is ${t2}\n${report}")
    endif()
  endforeach()
endif()
# With EXPECT_SENSITIVITY: every controller has a "sensitivity" entry with a numeric
# d_rho_d_r_scale, and d_rho_d_beta is an array for cpdmpc, null for the others.
if(EXPECT_SENSITIVITY)
  string(JSON n LENGTH "${out}" controllers)
  math(EXPR lastc "${n} - 1")
  foreach(k RANGE 0 ${lastc})
    string(JSON name MEMBER "${out}" controllers ${k})
    string(JSON ts ERROR_VARIABLE jerr TYPE "${out}" controllers ${name} sensitivity d_rho_d_r_scale)
    string(JSON tb ERROR_VARIABLE jerr2 TYPE "${out}" controllers ${name} sensitivity d_rho_d_beta)
    if(name STREQUAL "cpdmpc")
      set(want_b ARRAY)
    else()
      set(want_b NULL)
    endif()
    if(jerr OR jerr2 OR NOT ts STREQUAL "NUMBER" OR NOT tb STREQUAL want_b)
      message(FATAL_ERROR "controller ${name}: sensitivity d_rho_d_r_scale is ${ts}, d_rho_d_beta is ${tb} (expected NUMBER, ${want_b}) ${jerr} ${jerr2}\n${report}")
    endif()
  endforeach()
endif()
]=])

  # Malformed inputs: a syntax error, and a well-formed file whose R is not positive definite.
  set(_bad_syntax ${CMAKE_CURRENT_BINARY_DIR}/bad_syntax.json)
  file(WRITE ${_bad_syntax} [=[{"model": {"time": "discrete",, "subsystems": []}}]=])
  set(_bad_weight ${CMAKE_CURRENT_BINARY_DIR}/bad_weight.json)
  file(WRITE ${_bad_weight} [=[{
  "model": {"time": "discrete", "sample_time": 1.0,
            "subsystems": [{"A": [[0.9]], "B": {"0": [[1.0]]}, "C": [[1.0]]}]},
  "tuning": {"prediction_horizon": 5, "control_horizon": 2,
             "weights": [{"Q": 1.0, "R": 0.0}], "beta": 1.0}
}]=])

  set(_tool $<TARGET_FILE:dmpc-stability>)
  set(_configs ${PROJECT_SOURCE_DIR}/examples/configs)
  foreach(example two_tanks three_subsystems_continuous)
    add_test(NAME dmpc-stability.${example}
             COMMAND ${CMAKE_COMMAND} -DEXPECT_CODE=0 -DEXPECT_CONTROLLERS=3 -P ${_expect}
                     -- ${_tool} ${_configs}/${example}.json --eigenvalues)
  endforeach()
  # The estimator section: the certificate with the filters is reported next to the nominal one.
  add_test(NAME dmpc-stability.two_tanks_estimator
           COMMAND ${CMAKE_COMMAND} -DEXPECT_CODE=0 -DEXPECT_CONTROLLERS=3
                   -DEXPECT_STDOUT=with_estimators -P ${_expect}
                   -- ${_tool} ${_configs}/two_tanks_estimator.json)
  # Bounds, fallbacks and solver settings (issue 11 part 4): accepted, the controllers built
  # with them, the settings echoed; an inverted bound is named by its JSON path.
  add_test(NAME dmpc-stability.two_tanks_bounds
           COMMAND ${CMAKE_COMMAND} -DEXPECT_CODE=0 -DEXPECT_CONTROLLERS=3
                   "-DEXPECT_STDOUT=\"box_solver\": \"dual_active_set\"" -P ${_expect}
                   -- ${_tool} ${_configs}/two_tanks_bounds.json)
  set(_bad_bound ${CMAKE_CURRENT_BINARY_DIR}/bad_bound.json)
  file(WRITE ${_bad_bound} [=[{
  "model": {"time": "discrete", "sample_time": 1.0,
            "subsystems": [{"A": [[0.9]], "B": {"0": [[1.0]]}, "C": [[1.0]]}]},
  "tuning": {"prediction_horizon": 5, "control_horizon": 2,
             "weights": [{"Q": 1.0, "R": 0.1}], "beta": 1.0,
             "bounds": [{"u_min": [1.0], "u_max": [0.5]}]}
}]=])
  add_test(NAME dmpc-stability.bad_bound
           COMMAND ${CMAKE_COMMAND} -DEXPECT_CODE=2 "-DEXPECT_STDERR=tuning.bounds[0].u_min[0]"
                   -P ${_expect} -- ${_tool} ${_bad_bound})
  set(_bad_estimator ${CMAKE_CURRENT_BINARY_DIR}/bad_estimator.json)
  file(WRITE ${_bad_estimator} [=[{
  "model": {"time": "discrete", "sample_time": 1.0,
            "subsystems": [{"A": [[0.9]], "B": {"0": [[1.0]]}, "C": [[1.0]]}]},
  "tuning": {"prediction_horizon": 5, "control_horizon": 2,
             "weights": [{"Q": 1.0, "R": 1.0}], "beta": 1.0},
  "estimator": {"disturbance": "output", "subsystems": [{"W": 1e-3, "V": -1.0}]}
}]=])
  add_test(NAME dmpc-stability.bad_estimator
           COMMAND ${CMAKE_COMMAND} -DEXPECT_CODE=2 "-DEXPECT_STDERR=estimator.subsystems[0].V"
                   -P ${_expect} -- ${_tool} ${_bad_estimator})
  # Measured disturbances (an "F" per subsystem): certified as without them (the closed loop
  # does not depend on w), the summary lists them; an F with the wrong rows is named.
  set(_disturbed ${CMAKE_CURRENT_BINARY_DIR}/two_tanks_disturbed.json)
  file(WRITE ${_disturbed} [=[{
  "model": {"time": "discrete", "sample_time": 5.0,
            "subsystems": [{"A": [[0.95]], "B": {"0": [[0.10]], "1": [[0.02]]}, "C": [[1.0]],
                            "F": [[0.05, -0.01]]},
                           {"A": [[0.90]], "B": {"0": [[0.03]], "1": [[0.08]]}, "C": [[1.0]],
                            "F": [[0.02]]}]},
  "tuning": {"prediction_horizon": 10, "control_horizon": 3,
             "weights": [{"Q": 1.0, "R": 0.1}, {"Q": 1.0, "R": 0.1}], "beta": [0.5, 0.5]}
}]=])
  add_test(NAME dmpc-stability.disturbance
           COMMAND ${CMAKE_COMMAND} -DEXPECT_CODE=0 -DEXPECT_CONTROLLERS=3
                   "-DEXPECT_STDOUT=\"disturbances\": [2, 1]" -P ${_expect}
                   -- ${_tool} ${_disturbed} --failures --loss 0.1)
  set(_bad_disturbance ${CMAKE_CURRENT_BINARY_DIR}/bad_disturbance.json)
  file(WRITE ${_bad_disturbance} [=[{
  "model": {"time": "discrete", "sample_time": 1.0,
            "subsystems": [{"A": [[0.9]], "B": {"0": [[1.0]]}, "C": [[1.0]],
                            "F": [[1.0], [0.5]]}]},
  "tuning": {"prediction_horizon": 5, "control_horizon": 2,
             "weights": [{"Q": 1.0, "R": 1.0}], "beta": 1.0}
}]=])
  add_test(NAME dmpc-stability.bad_disturbance
           COMMAND ${CMAKE_COMMAND} -DEXPECT_CODE=2
                   "-DEXPECT_STDERR=model.subsystems[0].F: has size 2x1, expected 1x1"
                   -P ${_expect} -- ${_tool} ${_bad_disturbance})
  # --sensitivity: d rho / d beta_i (CP-DMPC) and d rho / d(R scale) for each controller.
  add_test(NAME dmpc-stability.sensitivity
           COMMAND ${CMAKE_COMMAND} -DEXPECT_CODE=0 -DEXPECT_CONTROLLERS=3 -DEXPECT_SENSITIVITY=ON
                   "-DEXPECT_STDOUT=first-order eigenvalue perturbation" -P ${_expect}
                   -- ${_tool} ${_configs}/two_tanks.json --sensitivity)
  add_test(NAME dmpc-stability.sensitivity_too_large
           COMMAND ${CMAKE_COMMAND} -DEXPECT_CODE=3 -DEXPECT_STDERR=options.max_dimension
                   -P ${_expect} -- ${_tool} ${_configs}/two_tanks.json --sensitivity
                   --sensitivity-max-dimension 3)
  # Each local controller dead in turn (issue 13 part 4).
  add_test(NAME dmpc-stability.failures
           COMMAND ${CMAKE_COMMAND} -DEXPECT_CODE=0 -DEXPECT_CONTROLLERS=3
                   -DEXPECT_STDOUT=dead_plant_radius -P ${_expect}
                   -- ${_tool} ${_configs}/two_tanks.json --failures)
  add_test(NAME dmpc-stability.one_controller
           COMMAND ${CMAKE_COMMAND} -DEXPECT_CODE=0 -DEXPECT_CONTROLLERS=1 -P ${_expect}
                   -- ${_tool} --config ${_configs}/two_tanks.json --controllers cpdmpc)
  add_test(NAME dmpc-stability.bad_syntax
           COMMAND ${CMAKE_COMMAND} -DEXPECT_CODE=2 -DEXPECT_STDERR=byte -P ${_expect}
                   -- ${_tool} ${_bad_syntax})
  add_test(NAME dmpc-stability.bad_weight
           COMMAND ${CMAKE_COMMAND} -DEXPECT_CODE=2 "-DEXPECT_STDERR=tuning.weights[0].R" -P ${_expect}
                   -- ${_tool} ${_bad_weight})
  add_test(NAME dmpc-stability.missing_file
           COMMAND ${CMAKE_COMMAND} -DEXPECT_CODE=2 -DEXPECT_STDERR=does_not_exist.json -P ${_expect}
                   -- ${_tool} ${CMAKE_CURRENT_BINARY_DIR}/does_not_exist.json)
  add_test(NAME dmpc-stability.bad_command_line
           COMMAND ${CMAKE_COMMAND} -DEXPECT_CODE=1 -DEXPECT_STDERR=lqr -P ${_expect}
                   -- ${_tool} ${_configs}/two_tanks.json --controllers cmpc,lqr)
  add_test(NAME dmpc-stability.help
           COMMAND ${CMAKE_COMMAND} -DEXPECT_CODE=0 -DEXPECT_STDOUT=--controllers -P ${_expect}
                   -- ${_tool} --help)

  # dmpc-tune --pairing-report (docs/tuning.md). The four-tank numbers are analytic (Johansson
  # 2000): lambda_11 = gamma_a gamma_b / (gamma_a + gamma_b - 1) = -0.4 for q_a on h1, so
  # NI = 1 / lambda = -2.5 for that pairing and 1 / (1 - lambda) = 0.7143 for the other.
  set(_tune $<TARGET_FILE:dmpc-tune>)
  add_test(NAME dmpc-tune.two_tanks
           COMMAND ${CMAKE_COMMAND} -DEXPECT_CODE=0 -DEXPECT_STDOUT=compatible -P ${_expect}
                   -- ${_tune} ${_configs}/two_tanks.json --pairing-report
                      --out ${CMAKE_CURRENT_BINARY_DIR}/two_tanks_pairing.json)
  add_test(NAME dmpc-tune.four_tank_qa_to_1
           COMMAND ${CMAKE_COMMAND} -DEXPECT_CODE=0
                   "-DEXPECT_STDOUT=y0 <- u0, y1 <- u1: NI = -2.5 < 0" -P ${_expect}
                   -- ${_tune} ${_configs}/four_tank_qa_to_1.json --pairing-report)
  add_test(NAME dmpc-tune.four_tank_qb_to_1
           COMMAND ${CMAKE_COMMAND} -DEXPECT_CODE=0
                   "-DEXPECT_STDOUT=y0 <- u0, y1 <- u1: NI = 0.7143 > 0" -P ${_expect}
                   -- ${_tune} ${_configs}/four_tank_qb_to_1.json --pairing-report
                      --frequency 0.01)
  set(_integrating ${CMAKE_CURRENT_BINARY_DIR}/integrating.json)
  file(WRITE ${_integrating} [=[{
  "model": {"time": "discrete", "sample_time": 1.0,
            "subsystems": [{"A": [[1.0]], "B": {"0": [[1.0]]}, "C": [[1.0]]}]},
  "tuning": {"prediction_horizon": 5, "control_horizon": 2,
             "weights": [{"Q": 1.0, "R": 1.0}], "beta": 1.0}
}]=])
  add_test(NAME dmpc-tune.integrating
           COMMAND ${CMAKE_COMMAND} -DEXPECT_CODE=2 "-DEXPECT_STDERR=model.subsystems[0].A"
                   -P ${_expect} -- ${_tune} ${_integrating} --pairing-report --frequency 0.1)
  set(_wide ${CMAKE_CURRENT_BINARY_DIR}/wide.json)
  file(WRITE ${_wide} [=[{
  "model": {"time": "discrete", "sample_time": 1.0,
            "subsystems": [{"A": [[0.5]], "B": {"0": [[1.0, 0.5]]}, "C": [[1.0]]}]},
  "tuning": {"prediction_horizon": 5, "control_horizon": 2,
             "weights": [{"Q": 1.0, "R": 1.0}], "beta": 1.0}
}]=])
  add_test(NAME dmpc-tune.not_square
           COMMAND ${CMAKE_COMMAND} -DEXPECT_CODE=2 "-DEXPECT_STDERR=model: has 1 outputs and 2"
                   -P ${_expect} -- ${_tune} ${_wide} --pairing-report)
  add_test(NAME dmpc-tune.bad_syntax
           COMMAND ${CMAKE_COMMAND} -DEXPECT_CODE=2 -DEXPECT_STDERR=byte -P ${_expect}
                   -- ${_tune} ${_bad_syntax} --pairing-report)
  add_test(NAME dmpc-tune.no_mode
           COMMAND ${CMAKE_COMMAND} -DEXPECT_CODE=1 -DEXPECT_STDERR=--pairing-report -P ${_expect}
                   -- ${_tune} ${_configs}/two_tanks.json)
  add_test(NAME dmpc-tune.help
           COMMAND ${CMAKE_COMMAND} -DEXPECT_CODE=0 -DEXPECT_STDOUT=--pairing-report -P ${_expect}
                   -- ${_tune} --help)
  # dmpc-tune --scheme (the certified tuning search): the exit code, and that every certificate
  # of the best tuning in the report agrees with dmpc-stability on the tool's own output file.
  set(_agree ${CMAKE_CURRENT_BINARY_DIR}/tune_agrees.cmake)
  file(WRITE ${_agree} [=[
execute_process(COMMAND ${TUNE} ${CONFIG} --scheme ${SCHEME} --margin ${MARGIN} --out ${OUT}
                RESULT_VARIABLE code OUTPUT_VARIABLE out ERROR_VARIABLE err)
set(report "dmpc-tune exit code: ${code}\nstdout:\n${out}\nstderr:\n${err}")
if(NOT "${code}" STREQUAL "${EXPECT_CODE}")
  message(FATAL_ERROR "expected exit code ${EXPECT_CODE}\n${report}")
endif()
if(DEFINED EXPECT_STDOUT)
  string(FIND "${out}" "${EXPECT_STDOUT}" at)
  if(at EQUAL -1)
    message(FATAL_ERROR "expected '${EXPECT_STDOUT}' in stdout\n${report}")
  endif()
endif()
string(REGEX REPLACE "\\.json$" ".report.json" report_path "${OUT}")
file(READ ${report_path} rj)
if(NOT "${code}" STREQUAL "0")
  return()
endif()
execute_process(COMMAND ${STABILITY} ${OUT} RESULT_VARIABLE scode OUTPUT_VARIABLE sout)
if(NOT scode EQUAL 0)
  message(FATAL_ERROR "dmpc-stability ${OUT} exited ${scode}\n${sout}")
endif()
string(JSON n LENGTH "${rj}" schemes)
math(EXPR last "${n} - 1")
foreach(k RANGE 0 ${last})
  string(JSON name GET "${rj}" schemes ${k})
  string(JSON a GET "${rj}" best certificates ${name} spectral_radius)
  string(JSON b GET "${sout}" controllers ${name} spectral_radius)
  if(NOT "${a}" STREQUAL "${b}")
    message(FATAL_ERROR "${name}: the report says ${a}, dmpc-stability on ${OUT} says ${b}")
  endif()
endforeach()
]=])
  foreach(example two_tanks four_tank_qb_to_1)
    add_test(NAME dmpc-tune.search_${example}
             COMMAND ${CMAKE_COMMAND} -DTUNE=${_tune} -DSTABILITY=${_tool}
                     -DCONFIG=${_configs}/${example}.json -DSCHEME=all -DMARGIN=0.01
                     -DOUT=${CMAKE_CURRENT_BINARY_DIR}/${example}_tuned.json -DEXPECT_CODE=0
                     -P ${_agree})
  endforeach()
  # A model with measured disturbances: searched with w = 0 (said on stdout), F kept in the
  # output, whose certificates dmpc-stability confirms; the pairing report takes it too.
  add_test(NAME dmpc-tune.search_disturbance
           COMMAND ${CMAKE_COMMAND} -DTUNE=${_tune} -DSTABILITY=${_tool} -DCONFIG=${_disturbed}
                   -DSCHEME=all -DMARGIN=0.01
                   -DOUT=${CMAKE_CURRENT_BINARY_DIR}/two_tanks_disturbed_tuned.json
                   -DEXPECT_CODE=0 "-DEXPECT_STDOUT=performance with the measured disturbances at 0"
                   -P ${_agree})
  add_test(NAME dmpc-tune.disturbance_pairing
           COMMAND ${CMAKE_COMMAND} -DEXPECT_CODE=0 -DEXPECT_STDOUT=compatible -P ${_expect}
                   -- ${_tune} ${_disturbed} --pairing-report)
  # The other four-tank pairing: no tuning certifies CP-DMPC, and the report says why.
  add_test(NAME dmpc-tune.search_four_tank_qa_to_1
           COMMAND ${CMAKE_COMMAND} -DTUNE=${_tune} -DSTABILITY=${_tool}
                   -DCONFIG=${_configs}/four_tank_qa_to_1.json -DSCHEME=cpdmpc -DMARGIN=0
                   -DOUT=${CMAKE_CURRENT_BINARY_DIR}/four_tank_qa_to_1_tuned.json -DEXPECT_CODE=4
                   "-DEXPECT_STDOUT=the limit is the pairing" -P ${_agree})
  add_test(NAME dmpc-tune.search_bad_margin
           COMMAND ${CMAKE_COMMAND} -DEXPECT_CODE=1 -DEXPECT_STDERR=--margin -P ${_expect}
                   -- ${_tune} ${_configs}/two_tanks.json --scheme all --margin 1.5
                      --out ${CMAKE_CURRENT_BINARY_DIR}/bad_margin.json)
  add_test(NAME dmpc-tune.search_needs_out
           COMMAND ${CMAKE_COMMAND} -DEXPECT_CODE=1 -DEXPECT_STDERR=--out -P ${_expect}
                   -- ${_tune} ${_configs}/two_tanks.json --scheme all)
endif()
