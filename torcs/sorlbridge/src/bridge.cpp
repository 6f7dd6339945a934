// sorlbridge: TORCS robot module entry and callbacks. One driver (index 0) whose controls come
// from an SCR client over UDP; see docs/torcs-protocol.md for the contract. The protocol is
// protocol.cpp, the observation observation.cpp; this file only answers TORCS's calls.
//
// How a race ends: the robot sets RM_CAR_STATE_FINISH on its car. The race engine's ReSortCars()
// turns "every car finished" into RM_RACE_ENDED at the end of the same simulation step, and the
// console (-r) state machine then runs RaceEnd -> PostRace -> EventShutdown and returns from
// main(), so torcs-bin exits on its own. This is used for meta 1, for a client that stopped
// answering, and for a missing handshake; TORCS ends the race itself on laps done, damage, or the
// lap time limit.
//
// Fork server (SORL_BRIDGE_FORK=1): the process that TORCS launched answers each handshake in
// cb_new_race, then forks; the child drives the race, and the parent waits for it to end and
// serves the next handshake. Every race starts from a copy of the same process, just after the
// track, the car and the robot were loaded and just before the physics starts: the state a fresh
// launch reaches at that point, without the ~15 ms launch (issue 10). meta 1 ends a forked race
// at once (_exit): nothing of it is kept.
#include <cerrno>
#include <cstdio>
#include <cstdlib>
#include <cstring>

#include <signal.h>
#include <sys/prctl.h>
#include <sys/wait.h>
#include <unistd.h>

#include <car.h>
#include <raceman.h>
#include <robot.h>
#include <tgf.h>
#include <track.h>

#include "gearbox.h"
#include "observation.h"
#include "protocol.h"
#include "scr.h"

namespace {

using sorl::Action;
using sorl::Observation;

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

// Everything that belongs to one race; cb_new_race starts each race with a fresh one.
struct Race {
    sorl::Client client;
    bool ended = false;          // race end requested by the robot (meta, timeouts, no client)
    bool restart_sent = false;   // ***restart*** already sent (meta 1)
    long step = 0;               // number of observations sent
    Action act;                  // the action in force
    sorl::AutoGear autogear;
    sorl::Odometer odometer;
};

struct Bridge {
    // configuration (environment, read at each new track)
    int port = 3001;
    int timeout_ms = 10000;
    int max_timeouts = 3;
    bool fork_server = false;
    pid_t launcher = 0;  // the process that launched TORCS
    // state
    bool forked_race = false;  // this process is a race forked by the fork server
    sorl::Link link;
    tTrack* track = nullptr;
    Race race;
    // counters (the protocol's own are in link.counters())
    long timeouts = 0, consecutive_timeouts = 0;
    char tx[sorl::kMaxDatagram];
};

Bridge* g = nullptr;

void print_counters() {
    const sorl::Counters& c = g->link.counters();
    if (g->link.is_open())
        std::fprintf(stderr,
                     "sorlbridge: port %d: %ld steps, %ld timeouts, %ld garbled, %ld late, "
                     "%ld foreign\n",
                     g->port, g->race.step, g->timeouts, c.garbled, c.late, c.foreign);
}

void end_race(tCarElt* car, const char* why) {
    if (!g->race.ended && why) std::fprintf(stderr, "sorlbridge: ending the race: %s\n", why);
    g->race.ended = true;
    car->_state |= RM_CAR_STATE_FINISH;
}

void apply(tCarElt* car, tSituation* s) {
    const Action& a = g->race.act;
    car->_steerCmd = static_cast<tdble>(a.steer);
    car->_accelCmd = static_cast<tdble>(a.accel);
    car->_brakeCmd = static_cast<tdble>(a.brake);
    car->_clutchCmd = static_cast<tdble>(a.clutch);
    if (a.autogear && a.gear == 0)
        car->_gearCmd = g->race.autogear.next(car, s->deltaTime > 0 ? s->deltaTime : 0.02);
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
    g->fork_server = env_long("SORL_BRIDGE_FORK", 0, 0, 1) == 1;
    g->launcher = getppid();
    int err = g->link.open(g->port, g->timeout_ms);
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

// The fork server's loop. Returns in a forked race once its client has identified, or in this
// process when fork() fails (that race then runs here, as without the server).
void serve_races() {
    const pid_t server = getpid();
    // The server dies with the process that launched it (the launcher also asks for this where
    // setpriv exists), or it would wait for clients forever.
    prctl(PR_SET_PDEATHSIG, SIGKILL);
    if (getppid() != g->launcher) _exit(0);
    for (;;) {
        g->race = Race{};
        // No client is no reason to end: the next episode may come after an evaluation or a
        // checkpoint.
        for (;;) {
            const long t0 = sorl::monotonic_ms();
            if (g->link.wait_for_client(&g->race.client)) break;
            if (sorl::monotonic_ms() - t0 < 5) usleep(5000);  // a socket error: do not spin
        }
        std::fflush(nullptr);  // the child must not write the parent's buffered output again
        const pid_t pid = fork();
        if (pid == 0) {
            prctl(PR_SET_PDEATHSIG, SIGKILL);  // a race dies with its server
            if (getppid() != server) _exit(0);  // the server died before that took effect
            g->forked_race = true;
            return;
        }
        if (pid < 0) {
            std::fprintf(stderr, "sorlbridge: fork failed (%s): this race runs unforked\n",
                         std::strerror(errno));
            return;
        }
        int status = 0;
        while (waitpid(pid, &status, 0) < 0 && errno == EINTR) {
        }
    }
}

void cb_new_race(int /*index*/, tCarElt* /*car*/, tSituation* /*s*/) {
    g->race = Race{};
    if (g->fork_server) {
        serve_races();
        return;
    }
    if (!g->link.wait_for_client(&g->race.client))
        std::fprintf(stderr, "sorlbridge: no client identified on port %d within %d ms\n",
                     g->port, g->timeout_ms);
}

void cb_drive(int /*index*/, tCarElt* car, tSituation* s) {
    Race& r = g->race;
    if (r.ended || !r.client.identified) {
        hold_still(car);
        if (!r.ended) end_race(car, nullptr);
        car->_state |= RM_CAR_STATE_FINISH;
        return;
    }
    if (s->currentTime < 0) {  // countdown: no observation, the car is held
        hold_still(car);
        return;
    }
    Observation o;
    sorl::fill_observation(car, s, g->track, r.client.angles, r.step, &r.odometer, &o);
    size_t len = sorl::format_observation(o, g->tx, sizeof g->tx);
    Action a;
    if (len > 0 && g->link.exchange(&r.client, g->tx, len, r.step, &a)) {
        g->consecutive_timeouts = 0;
        sorl::merge(&r.act, a);
    } else {
        ++g->timeouts;
        ++g->consecutive_timeouts;
        r.act.meta = 0;
    }
    ++r.step;
    apply(car, s);
    if (r.act.meta == 1) {
        g->link.send_text("***restart***");
        r.restart_sent = true;
        if (g->forked_race) {  // a copy: no results or shutdown of its own to run
            print_counters();
            std::fflush(nullptr);
            _exit(0);
        }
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
    if (g->race.client.identified && !g->race.restart_sent) g->link.send_text("***shutdown***");
    print_counters();
    g->link.close();
    g->race.client.identified = false;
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
        g->link.close();
        delete g;
        g = nullptr;
    }
    return 0;
}
