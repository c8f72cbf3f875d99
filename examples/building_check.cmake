# ctest driver of the building example: a short run (3 zones for 4 h, a 2 x 3 grid), then
# checks that summary.json parses and that every case was certified stable against its plant
# and kept its heaters' energy positive.
#   cmake -DEXE=... -DOUT=... -P building_check.cmake
file(REMOVE_RECURSE ${OUT})
execute_process(COMMAND ${EXE} --out ${OUT} --hours 4 --zones 3 --grid-rows 2 --grid-cols 3
                RESULT_VARIABLE rc)
if(NOT rc EQUAL 0)
  message(FATAL_ERROR "building exited with ${rc}")
endif()
file(READ ${OUT}/summary.json text)
foreach(c line_cmpc line_dmpc_trajectory line_dmpc_state_plus_plan line_cpdmpc_trajectory
          line_cpdmpc_state_plus_plan grid_dmpc_state_plus_plan grid_cpdmpc_state_plus_plan)
  string(JSON verdict ERROR_VARIABLE err GET "${text}" ${c} certificate)
  if(err OR NOT verdict STREQUAL "stable")
    message(FATAL_ERROR "summary.json: ${c}.certificate is '${verdict}' (${err})")
  endif()
  string(JSON energy ERROR_VARIABLE err GET "${text}" ${c} energy_kwh)
  if(err OR NOT energy GREATER 0)
    message(FATAL_ERROR "summary.json: ${c}.energy_kwh is '${energy}' (${err})")
  endif()
endforeach()
if(NOT EXISTS ${OUT}/line_cmpc.csv)
  message(FATAL_ERROR "no ${OUT}/line_cmpc.csv")
endif()
