// What the command-line tools share: their exit codes, how they print a bad field and how
// they write a file.
#pragma once

#include <dmpc/core/types.hpp>
#include <dmpc/io/config.hpp>

#include <fstream>
#include <sstream>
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

/// A JSON document as the tools print and write it: io::write_json's layout, then a newline.
inline std::string json_text(const nlohmann::json& j) {
  std::ostringstream os;
  io::write_json(os, j, 0);
  os << "\n";
  return os.str();
}

/// Writes `text` to `path` (binary: the same bytes on every platform). False when the file
/// cannot be written; the caller names it in its message.
inline bool write_file(const std::string& path, const std::string& text) {
  std::ofstream file(path, std::ios::binary);
  file << text;
  file.close();
  return static_cast<bool>(file);
}

}  // namespace dmpc::tools
