#include "gearbox.h"

namespace sorl {

namespace {
constexpr double kUpshift = 0.93;    // of the rev limiter: shift up above this
constexpr double kDownshift = 0.62;  // shift down when the lower gear would stay below this
constexpr double kHold = 0.25;       // s between shifts
}  // namespace

int AutoGear::next(const tCarElt* car, double dt) {
    int gear = car->_gear;
    const int top = car->_gearNb - 1 - car->_gearOffset;  // highest forward gear
    if (hold_ > 0) hold_ -= dt;
    if (gear <= 0) {
        hold_ = kHold;
        return 1;
    }
    if (hold_ > 0) return gear;
    const double wr = car->_wheelRadius(REAR_RGT) > 0 ? car->_wheelRadius(REAR_RGT) : 0.3;
    const double v = car->_speed_x > 0 ? car->_speed_x : 0.0;
    const double redline = car->_enginerpmRedLine > 0 ? car->_enginerpmRedLine : 1.0;
    auto omega = [&](int g) { return v * car->_gearRatio[g + car->_gearOffset] / wr; };
    if (gear < top && (omega(gear) > kUpshift * redline || car->_enginerpm > kUpshift * redline)) {
        hold_ = kHold;
        return gear + 1;
    }
    if (gear > 1 && omega(gear - 1) < kDownshift * redline) {
        hold_ = kHold;
        return gear - 1;
    }
    return gear;
}

}  // namespace sorl
