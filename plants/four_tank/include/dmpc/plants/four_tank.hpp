// The four-tank plant module (paper section 5.1), namespace dmpc::plants::four_tank:
//  - dmpc/plants/four_tank/plant.hpp        nonlinear model, linearisation, subsystems, set-points,
//                                           CVODE simulator
//  - dmpc/plants/four_tank/closed_loop.hpp  the closed-loop driver every four-tank program uses
#pragma once

#include <dmpc/plants/four_tank/closed_loop.hpp>
#include <dmpc/plants/four_tank/plant.hpp>
