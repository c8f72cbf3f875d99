// What the command-line tools share: their exit codes and how they print a bad field.
#pragma once

#include <dmpc/core/types.hpp>

#include <string>

namespace dmpc::tools {

/// A bad command line (CLI11's message on stderr).
constexpr int kExitUsage = 1;
/// A bad configuration (stderr names the JSON path of the offending field).
constexpr int kExitBadConfig = 2;
/// Any other failure (writing the output, a numerical failure).
constexpr int kExitFailure = 3;
/// dmpc-tune --scheme: the search ran but found no tuning it could certify (the report says
/// the best spectral radius and what limits it).
constexpr int kExitNotCertified = 4;

/// what() without the library's "dmpc: <field>: " prefix, which the tools print separately.
inline std::string problem_of(const InvalidArgument& e) {
  const std::string prefix = "dmpc: " + e.field() + ": ";
  const std::string what = e.what();
  return what.compare(0, prefix.size(), prefix) == 0 ? what.substr(prefix.size()) : what;
}

}  // namespace dmpc::tools
