// The multirobot plant module (paper section 5.2), namespace dmpc::plants::robots:
//  - dmpc/plants/robots/tracking.hpp  robot and target models, radio energy, the local cost, the
//                                     local controller, the closed loop, the Monte-Carlo draws
//  - dmpc/plants/robots/fgm.hpp       the projected fast gradient method for that non-convex cost
//                                     (a robot-side adapter until the core's solver takes it)
#pragma once

#include <dmpc/plants/robots/fgm.hpp>
#include <dmpc/plants/robots/tracking.hpp>
