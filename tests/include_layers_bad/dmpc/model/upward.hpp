// Fixture of the include_layers_detects_upward test: a model header that includes a control
// header, which tests/include_layers.cmake must reject.
#pragma once

#include <dmpc/control/level.hpp>
