# Plant modules on top of the core, one directory each with include/, src/ and tests/:
#   four_tank/  dmpc::plants (namespace dmpc::plants::four_tank), paper section 5.1, needs CVODE
#   robots/     dmpc::robots (namespace dmpc::plants::robots), paper section 5.2
add_subdirectory(four_tank)
add_subdirectory(robots)
