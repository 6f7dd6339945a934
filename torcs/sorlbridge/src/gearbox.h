// sorlbridge: a simple automatic gearbox for clients that send (gear 0)(autogear 1).
#pragma once

#include <car.h>

namespace sorl {

class AutoGear {
public:
    // Chooses the gear for this step from the engine speed the current and neighbouring gears
    // would give at the car's speed; hysteresis plus a short hold after each shift avoid hunting.
    int next(const tCarElt* car, double dt);

private:
    double hold_ = 0.0;  // s left before another shift is allowed
};

}  // namespace sorl
