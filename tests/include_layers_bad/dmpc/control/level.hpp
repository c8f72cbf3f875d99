// Fixture of the include_layers_detects_upward test: a control header with a downward include
// (allowed).
#pragma once

#include <dmpc/core/types.hpp>
