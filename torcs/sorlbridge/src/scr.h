// sorlbridge: the SCR text protocol, parse and format (pure functions, no TORCS types).
// See docs/torcs-protocol.md.
#pragma once

#include <cstddef>

namespace sorl {

constexpr int kNumRanges = 19;
constexpr int kNumOpponents = 36;
constexpr int kNumFocus = 5;
constexpr size_t kMaxDatagram = 4096;  // larger datagrams are ignored (garbled)

extern const double kDefaultAngles[kNumRanges];

// The handshake "ID(init a1 ... aN)", N <= 19, angles in degrees within [-180, 180]. Missing
// angles are filled with kDefaultAngles. Returns false if msg is not a well-formed init.
bool parse_init(const char* msg, size_t len, double angles[kNumRanges]);

// True when msg looks like a handshake (contains "(init"), well-formed or not.
bool looks_like_init(const char* msg, size_t len);

// One client action. has_* says whether the field was present; absent fields keep the previous
// action's value (see merge()).
struct Action {
    double accel = 0, brake = 0, steer = 0, clutch = 0, focus = 0;
    int gear = 0, meta = 0, autogear = 0;
    long step = -1;
    bool has_accel = false, has_brake = false, has_steer = false, has_clutch = false,
         has_focus = false, has_gear = false, has_meta = false, has_autogear = false,
         has_step = false;
};

// Parses "(name v ...)(name v ...)..." (whitespace allowed between groups, trailing NULs and
// whitespace allowed). Unknown names are ignored; known ones take their first value, which must
// be a finite number (integers for gear/meta/autogear/step). Values are clamped to the protocol
// ranges. Returns false (and leaves *out unspecified) on anything malformed.
bool parse_action(const char* msg, size_t len, Action* out);

// Applies the fields present in `upd` onto `cur` (meta is not sticky: it is taken from upd).
void merge(Action* cur, const Action& upd);

struct Observation {
    double angle = 0, curLapTime = 0, lastLapTime = 0, damage = 0, distFromStart = 0,
           distRaced = 0, fuel = 0, rpm = 0, speedX = 0, speedY = 0, speedZ = 0, trackPos = 0,
           z = 0;
    int gear = 0, racePos = 1;
    double opponents[kNumOpponents];
    double track[kNumRanges];
    double wheelSpinVel[4] = {0, 0, 0, 0};
    double focus[kNumFocus];
    // extras
    long step = 0;
    double time = 0;
    int collision = 0, state = 0;
    double x = 0, y = 0, yaw = 0;
    Observation();
};

// Formats an observation; returns the length written (without the NUL), always < cap, or 0 if
// cap is too small. Non-finite values are written as 0 so that every client can parse them.
size_t format_observation(const Observation& o, char* buf, size_t cap);

}  // namespace sorl
