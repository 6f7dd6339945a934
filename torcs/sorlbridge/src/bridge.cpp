// sorlbridge: TORCS robot module entry and callbacks. One driver (index 0) whose controls come
// from an SCR client over UDP; see docs/torcs-protocol.md for the contract.
//
// How a race ends: the robot sets RM_CAR_STATE_FINISH on its car. The race engine's ReSortCars()
// turns "every car finished" into RM_RACE_ENDED at the end of the same simulation step, and the
// console (-r) state machine then runs RaceEnd -> PostRace -> EventShutdown and returns from
// main(), so torcs-bin exits on its own. This is used for meta 1, for a client that stopped
// answering, and for a missing handshake; TORCS ends the race itself on laps done, damage, or the
// lap time limit.
#include <cerrno>
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <cstring>

#include <car.h>
#include <raceman.h>
#include <robot.h>
#include <robottools.h>
#include <tgf.h>
#include <track.h>

#include "gearbox.h"
#include "net.h"
#include "scr.h"
#include "sensors.h"

namespace {

using sorl::Action;
using sorl::Observation;
using sorl::UdpServer;

long env_long(const char* name, long def, long lo, long hi) {
    const char* s = std::getenv(name);
    if (!s || !*s) return def;
    char* end = nullptr;
    errno = 0;
    long v = std::strtol(s, &end, 10);
    if (errno || *end || v < lo || v > hi) {
        std::fprintf(stderr, "sorlbridge: ignoring bad %s=%s (using %ld)\n", name, s, def);
        return def;
    }
    return v;
}

struct Bridge {
    // configuration (environment, read at each new track)
    int port = 3001;
    int timeout_ms = 10000;
    int max_timeouts = 3;
    // state
    UdpServer net;
    tTrack* track = nullptr;
    double angles[sorl::kNumRanges];
    bool identified = false;
    long peer_heard_ms = 0;      // when the identified client last sent anything
    bool ended = false;          // race end requested by the robot (meta, timeouts, no client)
    bool restart_sent = false;   // ***restart*** already sent (meta 1)
    long step = 0;               // number of observations sent
    Action act;                  // the action in force
    sorl::AutoGear autogear;
    double prev_dfs = -1;        // distFromStart at the previous observation
    double dist_raced = 0;
    // counters
    long garbled = 0, late = 0, timeouts = 0, consecutive_timeouts = 0, foreign = 0;
    char rx[sorl::kMaxDatagram + 2];
    char tx[sorl::kMaxDatagram];
};

Bridge* g = nullptr;

void note_garbled(const char* what, long n) {
    if (g->garbled++ == 0)
        std::fprintf(stderr, "sorlbridge: ignoring %s datagram of %ld bytes (reported once)\n",
                     what, n);
}

void send_text(const char* s, const sockaddr_in* to = nullptr) {
    g->net.send(s, std::strlen(s), to);
}

void end_race(tCarElt* car, const char* why) {
    if (!g->ended && why) std::fprintf(stderr, "sorlbridge: ending the race: %s\n", why);
    g->ended = true;
    car->_state |= RM_CAR_STATE_FINISH;
}

bool same_addr(const sockaddr_in& a, const sockaddr_in& b) {
    return a.sin_addr.s_addr == b.sin_addr.s_addr && a.sin_port == b.sin_port;
}

// Handles a datagram that is not an answer to the current step. Returns true if it was an init.
bool handle_init(const char* buf, long n, const sockaddr_in& from) {
    if (!sorl::looks_like_init(buf, static_cast<size_t>(n))) return false;
    double angles[sorl::kNumRanges];
    if (!sorl::parse_init(buf, static_cast<size_t>(n), angles)) {
        note_garbled("malformed init", n);
        return true;
    }
    if (g->identified && !same_addr(from, g->net.peer()) &&
        sorl::monotonic_ms() - g->peer_heard_ms <= g->timeout_ms) {
        // Any local socket could otherwise take the race from a client that is still talking
        // (it would stop getting observations). A client that went silent past the timeout
        // may be replaced: that is a client restarted on a new socket.
        ++g->foreign;
        return true;
    }
    if (!g->identified) {
        std::memcpy(g->angles, angles, sizeof angles);
        g->identified = true;
    }
    // A repeated init (the client's retry, or a silent client restarted on a new socket) is
    // answered again and makes its sender the peer, but resets nothing.
    g->net.set_peer(from);
    g->peer_heard_ms = sorl::monotonic_ms();
    send_text("***identified***");
    return true;
}

// Waits for the handshake (at most timeout_ms).
void wait_for_client() {
    const long deadline = sorl::monotonic_ms() + g->timeout_ms;
    while (!g->identified) {
        long left = deadline - sorl::monotonic_ms();
        if (left <= 0) return;
        sockaddr_in from{};
        long n = g->net.recv(g->rx, sizeof g->rx, static_cast<int>(left), &from);
        if (n == UdpServer::kTimeout) return;
        if (n == UdpServer::kError) {
            std::fprintf(stderr, "sorlbridge: socket error while waiting for the client: %s\n",
                         std::strerror(errno));
            return;
        }
        if (n > static_cast<long>(sorl::kMaxDatagram)) {
            note_garbled("oversized", n);
            continue;
        }
        if (!handle_init(g->rx, n, from)) note_garbled("pre-handshake", n);
    }
}

// Sends the observation and waits for the answer to this step. Returns true if an action arrived.
bool exchange(size_t len, Action* got) {
    g->net.send(g->tx, len);
    const long deadline = sorl::monotonic_ms() + g->timeout_ms;
    for (;;) {
        long left = deadline - sorl::monotonic_ms();
        if (left <= 0) return false;
        sockaddr_in from{};
        long n = g->net.recv(g->rx, sizeof g->rx, static_cast<int>(left), &from);
        if (n == UdpServer::kTimeout) return false;
        if (n == UdpServer::kError) {
            std::fprintf(stderr, "sorlbridge: socket error: %s\n", std::strerror(errno));
            return false;
        }
        if (n > static_cast<long>(sorl::kMaxDatagram)) {
            note_garbled("oversized", n);
            continue;
        }
        if (handle_init(g->rx, n, from)) continue;
        if (!same_addr(from, g->net.peer())) {
            ++g->foreign;  // not from the identified client: ignored
            continue;
        }
        g->peer_heard_ms = sorl::monotonic_ms();
        Action a;
        if (!sorl::parse_action(g->rx, static_cast<size_t>(n), &a)) {
            note_garbled("malformed", n);
            continue;
        }
        if (a.has_step && a.step != g->step) {
            ++g->late;  // the answer to an earlier observation: discard, keep waiting
            if (a.has_meta && a.meta == 1) {
                // ...except a request to end the race, which holds whatever step it names
                // (a client may send it before reading the observation already queued).
                Action end;
                end.has_meta = true;
                end.meta = 1;
                *got = end;
                return true;
            }
            continue;
        }
        *got = a;
        return true;
    }
}

void fill_observation(tCarElt* car, tSituation* s, Observation* o) {
    o->angle = sorl::track_angle(car);
    o->curLapTime = car->_curLapTime;
    o->lastLapTime = car->_lastLapTime;
    o->damage = car->_dammage;
    o->distFromStart = car->_distFromStartLine;
    // distRaced as SCR defines it: distance covered along the track since the first step.
    double dfs = car->_distFromStartLine;
    if (g->prev_dfs >= 0 && g->track) {
        double d = dfs - g->prev_dfs;
        const double L = g->track->length;
        if (d > L / 2) d -= L;
        if (d < -L / 2) d += L;
        g->dist_raced += d;
    }
    g->prev_dfs = dfs;
    o->distRaced = g->dist_raced;
    o->fuel = car->_fuel;
    o->gear = car->_gear;
    o->racePos = car->_pos;
    o->rpm = car->_enginerpm * 10.0;  // SCR's scale (rad/s x 10), which SCR clients expect
    o->speedX = car->_speed_x * 3.6;
    o->speedY = car->_speed_y * 3.6;
    o->speedZ = car->_speed_z * 3.6;
    o->trackPos = sorl::track_pos(car);
    sorl::range_finders(car, g->angles, o->track);
    for (int i = 0; i < 4; ++i) o->wheelSpinVel[i] = car->_wheelSpinVel(i);
    tTrkLocPos p = car->_trkPos;
    o->z = car->_pos_Z - RtTrackHeightL(&p);
    o->step = g->step;
    o->time = s->currentTime;
    o->collision = car->priv.collision;
    car->priv.collision = 0;  // we are its only consumer in console mode: flags per step
    o->state = car->_state;
    o->x = car->_pos_X;
    o->y = car->_pos_Y;
    o->yaw = car->_yaw;
}

void apply(tCarElt* car, tSituation* s) {
    const Action& a = g->act;
    car->_steerCmd = static_cast<tdble>(a.steer);
    car->_accelCmd = static_cast<tdble>(a.accel);
    car->_brakeCmd = static_cast<tdble>(a.brake);
    car->_clutchCmd = static_cast<tdble>(a.clutch);
    if (a.autogear && a.gear == 0)
        car->_gearCmd = g->autogear.next(car, s->deltaTime > 0 ? s->deltaTime : 0.02);
    else
        car->_gearCmd = a.gear;
}

void hold_still(tCarElt* car) {
    car->_steerCmd = 0;
    car->_accelCmd = 0;
    car->_brakeCmd = 1;
    car->_clutchCmd = 0;
    car->_gearCmd = 0;
}

// ---- TORCS callbacks ------------------------------------------------------------------------

void cb_new_track(int /*index*/, tTrack* track, void* /*carHandle*/, void** carParmHandle,
                  tSituation* /*s*/) {
    *carParmHandle = nullptr;  // the stock car setup, unchanged
    g->track = track;
    g->port = static_cast<int>(env_long("SORL_BRIDGE_PORT", 3001, 1, 65535));
    g->timeout_ms = static_cast<int>(env_long("SORL_BRIDGE_TIMEOUT_MS", 10000, 1, 86400000));
    g->max_timeouts = static_cast<int>(env_long("SORL_BRIDGE_MAX_TIMEOUTS", 3, 0, 1000000000));
    int err = g->net.open(g->port);
    if (err == EADDRINUSE) {
        std::fprintf(stderr, "sorlbridge: port %d in use\n", g->port);
        std::fflush(stderr);
        std::exit(2);
    }
    if (err) {
        std::fprintf(stderr, "sorlbridge: cannot bind 127.0.0.1:%d: %s\n", g->port,
                     std::strerror(err));
        std::fflush(stderr);
        std::exit(2);
    }
}

void cb_new_race(int /*index*/, tCarElt* /*car*/, tSituation* /*s*/) {
    g->identified = false;
    g->ended = false;
    g->restart_sent = false;
    g->step = 0;
    g->act = Action();
    g->autogear.reset();
    g->prev_dfs = -1;
    g->dist_raced = 0;
    for (int i = 0; i < sorl::kNumRanges; ++i) g->angles[i] = sorl::kDefaultAngles[i];
    wait_for_client();
    if (!g->identified)
        std::fprintf(stderr, "sorlbridge: no client identified on port %d within %d ms\n",
                     g->port, g->timeout_ms);
}

void cb_drive(int /*index*/, tCarElt* car, tSituation* s) {
    if (g->ended || !g->identified) {
        hold_still(car);
        if (!g->ended) end_race(car, nullptr);
        car->_state |= RM_CAR_STATE_FINISH;
        return;
    }
    if (s->currentTime < 0) {  // countdown: no observation, the car is held
        hold_still(car);
        return;
    }
    Observation o;
    fill_observation(car, s, &o);
    size_t len = sorl::format_observation(o, g->tx, sizeof g->tx);
    Action a;
    if (len > 0 && exchange(len, &a)) {
        g->consecutive_timeouts = 0;
        sorl::merge(&g->act, a);
    } else {
        ++g->timeouts;
        ++g->consecutive_timeouts;
        g->act.meta = 0;
    }
    ++g->step;
    apply(car, s);
    if (g->act.meta == 1) {
        send_text("***restart***");
        g->restart_sent = true;
        end_race(car, nullptr);
        return;
    }
    if (g->max_timeouts > 0 && g->consecutive_timeouts >= g->max_timeouts) {
        char why[96];
        std::snprintf(why, sizeof why, "no answer to %ld observations in a row",
                      g->consecutive_timeouts);
        end_race(car, why);
    }
}

void cb_end_race(int /*index*/, tCarElt* /*car*/, tSituation* /*s*/) {}

int cb_pit_cmd(int /*index*/, tCarElt* /*car*/, tSituation* /*s*/) { return ROB_PIT_IM; }

void cb_shutdown(int /*index*/) {
    if (!g) return;
    if (g->identified && !g->restart_sent) send_text("***shutdown***");
    if (g->net.is_open())
        std::fprintf(stderr,
                     "sorlbridge: port %d: %ld steps, %ld timeouts, %ld garbled, %ld late, "
                     "%ld foreign\n",
                     g->port, g->step, g->timeouts, g->garbled, g->late, g->foreign);
    g->net.close();
    g->identified = false;
}

int init_funcs(int index, void* pt) {
    tRobotItf* itf = static_cast<tRobotItf*>(pt);
    itf->rbNewTrack = cb_new_track;
    itf->rbNewRace = cb_new_race;
    itf->rbDrive = cb_drive;
    itf->rbPitCmd = cb_pit_cmd;
    itf->rbEndRace = cb_end_race;
    itf->rbShutdown = cb_shutdown;
    itf->index = index;
    return 0;
}

}  // namespace

// Module entry: TORCS looks up the symbol named after the .so file.
#define SORL_EXPORT extern "C" __attribute__((visibility("default")))

SORL_EXPORT int sorlbridge(tModInfo* modInfo) {
    std::memset(modInfo, 0, MAX_MOD_ITF * sizeof(tModInfo));
    if (!g) g = new Bridge();
    modInfo[0].name = strdup("sorlbridge");  // TORCS free()s name and desc
    modInfo[0].desc = strdup("SCR protocol bridge for sorl");
    modInfo[0].fctInit = init_funcs;
    modInfo[0].gfId = ROB_IDENT;
    modInfo[0].index = 0;
    return 0;
}

SORL_EXPORT int sorlbridgeShut() {
    if (g) {
        g->net.close();
        delete g;
        g = nullptr;
    }
    return 0;
}
