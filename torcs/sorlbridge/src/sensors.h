// sorlbridge: SCR sensors computed from TORCS state: range finders (ray marching with
// RtTrackGlobal2Local), angle to the track axis, lateral position.
#pragma once

#include <car.h>
#include <track.h>

#include "scr.h"

namespace sorl {

constexpr double kRangeMax = 200.0;  // m
constexpr double kRangeTol = 0.02;   // m, bisection stops below this bracket width

// Lateral position: 0 on the axis, +1 on the left edge, -1 on the right edge.
double track_pos(const tCarElt* car);

// Angle between the car's heading and the track axis, rad in [-pi, pi] (SCR sign).
double track_angle(const tCarElt* car);

// Distance (m) from the car's centre to the track edge along each ray, rays at angles_deg
// relative to the heading, SCR convention: positive angles point to the car's right (-90 = left).
// The result is kRangeMax when no edge is met within range. If the car itself is off the track
// (|trackPos| > 1) every range is -1, as in SCR. Returns the number of Global2Local calls made.
int range_finders(const tCarElt* car, const double angles_deg[kNumRanges],
                  double out[kNumRanges]);

// One ray from (x, y) in world direction `dir` (rad), starting the segment search at `seg`.
double march_ray(tTrackSeg* seg, double x, double y, double dir, double range, int* calls);

}  // namespace sorl
