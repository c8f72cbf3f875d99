add_executable(quickstart quickstart.cpp)
target_link_libraries(quickstart PRIVATE dmpc::dmpc)

# Multirobot target tracking (paper section 5.2, Figures 10-13): needs the robots plant module.
if(TARGET dmpc::robots)
  find_package(CLI11 REQUIRED)
  find_package(nlohmann_json 3.11 REQUIRED)
  find_program(GNUPLOT gnuplot)
  add_executable(multirobot multirobot.cpp)
  target_link_libraries(multirobot PRIVATE dmpc::robots CLI11::CLI11 nlohmann_json::nlohmann_json)
  # The figures come from examples/plots/multirobot.gp; without gnuplot the example still writes
  # the CSV and JSON files and says the PNGs were skipped.
  target_compile_definitions(multirobot PRIVATE
    DMPC_MULTIROBOT_GP="${CMAKE_CURRENT_SOURCE_DIR}/plots/multirobot.gp"
    DMPC_GNUPLOT="$<$<BOOL:${GNUPLOT}>:${GNUPLOT}>")
  # The figures of docs/multirobot.md (writes into docs/figures/multirobot/).
  add_custom_target(figures_multirobot
    COMMAND multirobot --out ${PROJECT_SOURCE_DIR}/docs/figures/multirobot
    WORKING_DIRECTORY ${PROJECT_SOURCE_DIR}
    COMMENT "multirobot: Figures 10-13 into docs/figures/multirobot"
    VERBATIM)
  if(DMPC_BUILD_TESTS)
    add_test(NAME multirobot_summary
             COMMAND ${CMAKE_COMMAND} -DEXE=$<TARGET_FILE:multirobot>
                     -DOUT=${CMAKE_CURRENT_BINARY_DIR}/multirobot-smoke
                     -P ${CMAKE_CURRENT_SOURCE_DIR}/multirobot_check.cmake)
    set_tests_properties(multirobot_summary PROPERTIES TIMEOUT 60)
  endif()
endif()

# Four-tank reproduction (paper section 5.1, Figures 6-9): needs the four-tank plant module.
if(TARGET dmpc::plants)
  find_package(CLI11 REQUIRED)
  find_package(nlohmann_json 3 REQUIRED)
  add_executable(four_tank four_tank.cpp)
  target_link_libraries(four_tank PRIVATE dmpc::plants CLI11::CLI11 nlohmann_json::nlohmann_json)
  if(TARGET dmpc::io)  # --write-config (the configuration format and its reader)
    target_link_libraries(four_tank PRIVATE dmpc::io)
    target_compile_definitions(four_tank PRIVATE DMPC_FOUR_TANK_HAVE_IO)
    # The round trip: the file read back gives every controller the same certificate (the
    # program compares them and exits 3 otherwise). The script comes from tools/.
    set(_expect ${CMAKE_BINARY_DIR}/tools/expect_exit.cmake)
    if(DMPC_BUILD_TESTS AND EXISTS ${_expect})
      foreach(_pairing qa-to-1 qb-to-1)
        add_test(NAME four_tank.write_config.${_pairing}
                 COMMAND ${CMAKE_COMMAND} -DEXPECT_CODE=0 "-DEXPECT_STDOUT=cpdmpc" -P ${_expect}
                         -- $<TARGET_FILE:four_tank> --pairing ${_pairing}
                            --write-config ${CMAKE_CURRENT_BINARY_DIR}/four_tank_${_pairing}.json)
      endforeach()
    endif()
  endif()
  # Figures 6-9 (docs/four_tank.md) into ${CMAKE_BINARY_DIR}/four_tank/<run>/: the paper's
  # tuning under both pairings and the certified tuning. Nothing is written into the source
  # tree; docs/figures/four_tank/ holds copies made by hand (command in docs/four_tank.md).
  find_program(GNUPLOT gnuplot)
  if(GNUPLOT)
    set(_ft_out ${CMAKE_BINARY_DIR}/four_tank)
    set(_ft_gp ${CMAKE_CURRENT_SOURCE_DIR}/plots/four_tank.gp)
    set(_ft_commands)
    foreach(run paper-qa paper-qb certified)
      if(run STREQUAL "paper-qa")
        set(_args --pairing qa-to-1)
        set(_label "paper tuning, qa-to-1")
      elseif(run STREQUAL "paper-qb")
        set(_args --pairing qb-to-1)
        set(_label "paper tuning, qb-to-1")
      else()
        set(_args --pairing qb-to-1 --np 120 --r 1 --terminal-cost riccati)
        set(_label "certified: qb-to-1, Np 120, R 1, Riccati")
      endif()
      list(APPEND _ft_commands
        COMMAND four_tank ${_args} --out ${_ft_out}/${run}
        COMMAND ${GNUPLOT} -e "dir='${_ft_out}/${run}'" -e "label='${_label}'" ${_ft_gp})
    endforeach()
    add_custom_target(figures_four_tank ${_ft_commands}
      DEPENDS four_tank ${_ft_gp}
      COMMENT "four_tank: Figures 6-9 into ${_ft_out}"
      VERBATIM)
    if(NOT TARGET figures)
      add_custom_target(figures)
    endif()
    add_dependencies(figures figures_four_tank)
  endif()
endif()

# A building heated by distributed MPC (issue 11): needs the building plant module.
if(TARGET dmpc::building)
  find_package(CLI11 REQUIRED)
  find_package(nlohmann_json 3 REQUIRED)
  add_executable(building building.cpp)
  target_link_libraries(building PRIVATE dmpc::building CLI11::CLI11 nlohmann_json::nlohmann_json)
  if(DMPC_BUILD_TESTS)
    add_test(NAME building_summary
             COMMAND ${CMAKE_COMMAND} -DEXE=$<TARGET_FILE:building>
                     -DOUT=${CMAKE_CURRENT_BINARY_DIR}/building-smoke
                     -P ${CMAKE_CURRENT_SOURCE_DIR}/building_check.cmake)
    set_tests_properties(building_summary PROPERTIES TIMEOUT 120)
  endif()
endif()
