// Names of the constraint handling modes and step statuses (definitions of constraints.hpp).
#pragma once

#include <dmpc/control/constraints.hpp>

namespace dmpc {

DMPC_FUNC const char* to_string(ConstraintHandling h) {
  return h == ConstraintHandling::Exact ? "exact" : "saturate";
}

DMPC_FUNC const char* to_string(StepStatus s) {
  switch (s) {
    case StepStatus::Unconstrained: return "unconstrained";
    case StepStatus::Solved: return "solved";
    case StepStatus::SoftViolated: return "soft_violated";
    case StepStatus::Saturated: return "saturated";
    case StepStatus::IterationLimit: return "iteration_limit";
    case StepStatus::Infeasible: return "infeasible";
  }
  return "unknown";
}

}  // namespace dmpc
