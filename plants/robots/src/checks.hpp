// Input checks shared by the robots' sources (private to the module).
#pragma once

#include <dmpc/core/types.hpp>

#include <cmath>
#include <sstream>
#include <string>

namespace dmpc {
namespace plants {
namespace robots {
namespace checks {

inline std::string num(double v) {
  std::ostringstream s;
  s.precision(6);
  s << v;
  return s.str();
}

inline void require_positive(double v, const std::string& field) {
  if (!std::isfinite(v) || !(v > 0))
    throw InvalidArgument(field, "must be > 0 and finite, is " + num(v));
}

}  // namespace checks
}  // namespace robots
}  // namespace plants
}  // namespace dmpc
