# Plant modules on top of the core, one directory each with include/, src/ and tests/:
#   four_tank/  dmpc::plants (namespace dmpc::plants::four_tank), paper section 5.1, needs CVODE
#   robots/     dmpc::robots (namespace dmpc::plants::robots), paper section 5.2
#   building/   dmpc::building (namespace dmpc::plants::building), zones coupled through the
#               states (heat across interior walls), links only the core
add_subdirectory(four_tank)
add_subdirectory(robots)
add_subdirectory(building)
