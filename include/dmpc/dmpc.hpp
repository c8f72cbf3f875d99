// dmpc: distributed model predictive control with a control planning set (CP-DMPC).
// The umbrella header: model, prediction, control, estimation, transport and analysis layers.
#pragma once

// In layer order, not alphabetical:
// clang-format off
#include <dmpc/core/types.hpp>
#include <dmpc/model/subsystem.hpp>
#include <dmpc/model/augmented.hpp>
#include <dmpc/model/discretize.hpp>
#include <dmpc/prediction/prediction.hpp>
#include <dmpc/control/tuning.hpp>
#include <dmpc/control/message.hpp>
#include <dmpc/control/exchange.hpp>
#include <dmpc/control/local_controller.hpp>
#include <dmpc/control/closed_loop_layout.hpp>
#include <dmpc/control/controller.hpp>
#include <dmpc/control/options.hpp>
#include <dmpc/estimation/kalman.hpp>
#include <dmpc/estimation/disturbance.hpp>
#include <dmpc/estimation/estimator.hpp>
#include <dmpc/estimation/neighbour_inputs.hpp>
#include <dmpc/transport/exchange.hpp>
#include <dmpc/analysis/stability.hpp>
#include <dmpc/analysis/simulation.hpp>
#include <dmpc/analysis/loss.hpp>
#include <dmpc/analysis/pairing.hpp>
#include <dmpc/analysis/sensitivity.hpp>
#include <dmpc/analysis/tuning_search.hpp>
#include <dmpc/version.hpp>
// clang-format on

// Eigen's dense module (decompositions, eigenvalues, inverse) for the user's own matrix code:
// the layers include only what they use, Eigen/Core at the least.
#include <Eigen/Dense>
