// sorlbridge: range finders. There is no ray-cast API in TORCS, so each ray is marched through
// the track's local frame: a step is as long as the lateral margin to the nearest edge (the ray
// cannot leave the track within less than that, up to the edge curvature at segment joins), never
// shorter than kMinStep; the first sample outside is bracketed by bisection to kRangeTol.
#include "sensors.h"

#include <cmath>
#include <robottools.h>

namespace sorl {

namespace {

constexpr double kMinStep = 0.4;   // m; thinner off-track slivers could be stepped over
constexpr double kMaxStep = 25.0;  // m

// Lateral margin (m) to the nearer edge of the main segment; negative when outside.
double margin(tTrackSeg** seg, double x, double y) {
    tTrkLocPos p;
    RtTrackGlobal2Local(*seg, static_cast<tdble>(x), static_cast<tdble>(y), &p, TR_LPOS_MAIN);
    *seg = p.seg;
    return p.toRight < p.toLeft ? p.toRight : p.toLeft;
}

}  // namespace

double track_pos(const tCarElt* car) {
    double w = car->_trkPos.seg->width;
    if (!(w > 0)) return 0.0;
    return 2.0 * car->_trkPos.toMiddle / w;
}

double track_angle(const tCarElt* car) {
    tTrkLocPos p = car->_trkPos;
    double a = RtTrackSideTgAngleL(&p) - car->_yaw;
    while (a > M_PI) a -= 2 * M_PI;
    while (a < -M_PI) a += 2 * M_PI;
    return a;
}

double march_ray(tTrackSeg* seg, double x, double y, double dir, double range, int* calls) {
    const double dx = std::cos(dir), dy = std::sin(dir);
    double t_in = 0.0;  // last distance known inside
    tTrackSeg* s_in = seg;
    double m = margin(&s_in, x, y);
    ++*calls;
    if (m < 0) return 0.0;
    for (;;) {
        if (t_in >= range) return range;
        double step = m;
        if (step < kMinStep) step = kMinStep;
        if (step > kMaxStep) step = kMaxStep;
        double t = t_in + step;
        if (t > range) t = range;
        tTrackSeg* s = s_in;
        double mt = margin(&s, x + t * dx, y + t * dy);
        ++*calls;
        if (mt >= 0) {
            t_in = t;
            s_in = s;
            m = mt;
            continue;
        }
        // Edge between t_in (inside) and t (outside): bisect.
        double t_out = t;
        while (t_out - t_in > kRangeTol) {
            double mid = 0.5 * (t_in + t_out);
            tTrackSeg* sm = s_in;
            double mm = margin(&sm, x + mid * dx, y + mid * dy);
            ++*calls;
            if (mm >= 0) {
                t_in = mid;
                s_in = sm;
            } else {
                t_out = mid;
            }
        }
        return 0.5 * (t_in + t_out);
    }
}

int range_finders(const tCarElt* car, const double angles_deg[kNumRanges],
                  double out[kNumRanges]) {
    double tp = track_pos(car);
    if (tp > 1.0 || tp < -1.0) {
        for (int i = 0; i < kNumRanges; ++i) out[i] = -1.0;
        return 0;
    }
    int calls = 0;
    const double x = car->_pos_X, y = car->_pos_Y, yaw = car->_yaw;
    for (int i = 0; i < kNumRanges; ++i) {
        double dir = yaw - angles_deg[i] * (M_PI / 180.0);
        out[i] = march_ray(car->_trkPos.seg, x, y, dir, kRangeMax, &calls);
    }
    return calls;
}

}  // namespace sorl
