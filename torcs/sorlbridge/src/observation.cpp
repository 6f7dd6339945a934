#include "observation.h"

#include <robottools.h>

#include "sensors.h"

namespace sorl {

double Odometer::update(double dist_from_start, const tTrack* track) {
    if (prev_dfs_ >= 0 && track) {
        double d = dist_from_start - prev_dfs_;
        const double L = track->length;
        if (d > L / 2) d -= L;
        if (d < -L / 2) d += L;
        raced_ += d;
    }
    prev_dfs_ = dist_from_start;
    return raced_;
}

void fill_observation(tCarElt* car, const tSituation* s, const tTrack* track,
                      const double angles_deg[kNumRanges], long step, Odometer* odometer,
                      Observation* o) {
    o->angle = track_angle(car);
    o->curLapTime = car->_curLapTime;
    o->lastLapTime = car->_lastLapTime;
    o->damage = car->_dammage;
    o->distFromStart = car->_distFromStartLine;
    o->distRaced = odometer->update(car->_distFromStartLine, track);
    o->fuel = car->_fuel;
    o->gear = car->_gear;
    o->racePos = car->_pos;
    o->rpm = car->_enginerpm * 10.0;  // SCR's scale (rad/s x 10), which SCR clients expect
    o->speedX = car->_speed_x * 3.6;
    o->speedY = car->_speed_y * 3.6;
    o->speedZ = car->_speed_z * 3.6;
    o->trackPos = track_pos(car);
    range_finders(car, angles_deg, o->track);
    for (int i = 0; i < 4; ++i) o->wheelSpinVel[i] = car->_wheelSpinVel(i);
    tTrkLocPos p = car->_trkPos;
    o->z = car->_pos_Z - RtTrackHeightL(&p);
    o->step = step;
    o->time = s->currentTime;
    o->collision = car->priv.collision;
    car->priv.collision = 0;
    o->state = car->_state;
    o->x = car->_pos_X;
    o->y = car->_pos_Y;
    o->yaw = car->_yaw;
}

}  // namespace sorl
