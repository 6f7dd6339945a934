// sorlbridge: the observation of one step, from TORCS's car and race situation (the sensors in
// sensors.h: range finders, angle, trackPos) plus the distance raced.
#pragma once

#include <car.h>
#include <raceman.h>
#include <track.h>

#include "scr.h"

namespace sorl {

// distRaced as SCR defines it: the distance covered along the track since the first step of the
// race (negative when driving backwards), summed from distFromStart across the start line.
class Odometer {
public:
    // The distance raced after a step that ended at dist_from_start (m).
    double update(double dist_from_start, const tTrack* track);

private:
    double prev_dfs_ = -1;  // distFromStart at the previous observation
    double raced_ = 0;
};

// Fills *o for observation number `step`, with the range finders at angles_deg. Clears the car's
// collision flags: the robot is their only reader in console mode, so they hold one step each.
void fill_observation(tCarElt* car, const tSituation* s, const tTrack* track,
                      const double angles_deg[kNumRanges], long step, Odometer* odometer,
                      Observation* o);

}  // namespace sorl
