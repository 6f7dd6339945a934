// sorlbridge: SCR message parsing and formatting. Every input is untrusted: bounded scans only,
// no exceptions, no allocation.
#include "scr.h"

#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <cstring>

namespace sorl {

const double kDefaultAngles[kNumRanges] = {-90, -75, -60, -45, -30, -20, -15, -10, -5, 0,
                                           5,   10,  15,  20,  30,  45,  60,  75,  90};

namespace {

bool is_space(char c) { return c == ' ' || c == '\t' || c == '\n' || c == '\r'; }

// Length without trailing NULs and whitespace.
size_t trimmed_len(const char* s, size_t len) {
    while (len > 0 && (s[len - 1] == '\0' || is_space(s[len - 1]))) --len;
    return len;
}

// Parses one number token in s[i, end); token ends at whitespace or ')'. Returns false unless the
// whole token is a finite number. strtod needs a NUL-terminated string, so copy the token.
bool number(const char* s, size_t* i, size_t end, double* v) {
    size_t b = *i;
    size_t e = b;
    while (e < end && !is_space(s[e]) && s[e] != ')' && s[e] != '(') ++e;
    size_t n = e - b;
    if (n == 0 || n > 40) return false;
    char tok[48];
    std::memcpy(tok, s + b, n);
    tok[n] = '\0';
    for (size_t k = 0; k < n; ++k) {  // plain decimal syntax only (no hex, inf, nan)
        char c = tok[k];
        if (!((c >= '0' && c <= '9') || c == '.' || c == '-' || c == '+' || c == 'e' ||
              c == 'E'))
            return false;
    }
    char* stop = nullptr;
    double d = std::strtod(tok, &stop);
    if (stop != tok + n || !std::isfinite(d)) return false;
    *v = d;
    *i = e;
    return true;
}

void skip_space(const char* s, size_t* i, size_t end) {
    while (*i < end && is_space(s[*i])) ++*i;
}

double clampd(double v, double lo, double hi) { return v < lo ? lo : (v > hi ? hi : v); }

bool integral(double v) { return std::fabs(v) < 1e15 && v == std::floor(v); }

}  // namespace

bool looks_like_init(const char* msg, size_t len) {
    for (size_t i = 0; i + 5 <= len; ++i)
        if (std::memcmp(msg + i, "(init", 5) == 0) return true;
    return false;
}

bool parse_init(const char* msg, size_t len, double angles[kNumRanges]) {
    if (len > kMaxDatagram) return false;
    size_t end = trimmed_len(msg, len);
    size_t open = 0;
    for (;;) {  // identifier: any printable characters without parentheses or whitespace
        if (open >= end) return false;
        char c = msg[open];
        if (c == '(') break;
        if (c == ')' || is_space(c) || c < 33 || c > 126) return false;
        ++open;
    }
    if (end - open < 6 || std::memcmp(msg + open, "(init", 5) != 0) return false;
    if (msg[end - 1] != ')') return false;
    size_t i = open + 5;
    size_t close = end - 1;
    if (i < close && !is_space(msg[i])) return false;  // "(initX" is not an init
    double got[kNumRanges];
    int n = 0;
    for (;;) {
        skip_space(msg, &i, close);
        if (i >= close) break;
        if (n == kNumRanges) return false;
        double v;
        if (!number(msg, &i, close, &v) || v < -180.0 || v > 180.0) return false;
        got[n++] = v;
    }
    for (int k = 0; k < kNumRanges; ++k) angles[k] = k < n ? got[k] : kDefaultAngles[k];
    return true;
}

bool parse_action(const char* msg, size_t len, Action* out) {
    if (len > kMaxDatagram) return false;
    size_t end = trimmed_len(msg, len);
    Action a;
    size_t i = 0;
    int groups = 0;
    for (;;) {
        skip_space(msg, &i, end);
        if (i >= end) break;
        if (msg[i] != '(') return false;
        ++i;
        size_t nb = i;
        while (i < end && ((msg[i] >= 'a' && msg[i] <= 'z') || (msg[i] >= 'A' && msg[i] <= 'Z') ||
                           (msg[i] >= '0' && msg[i] <= '9') || msg[i] == '_'))
            ++i;
        size_t nlen = i - nb;
        if (nlen == 0 || nlen > 32) return false;
        if (!((msg[nb] >= 'a' && msg[nb] <= 'z') || (msg[nb] >= 'A' && msg[nb] <= 'Z')))
            return false;
        double first = 0;
        int nvals = 0;
        for (;;) {
            size_t before = i;
            skip_space(msg, &i, end);
            if (i >= end) return false;  // unterminated group
            if (msg[i] == ')') {
                ++i;
                break;
            }
            if (i == before) return false;  // values must be separated by whitespace
            double v;
            if (!number(msg, &i, end, &v)) return false;
            if (nvals++ == 0) first = v;
        }
        if (nvals == 0) return false;
        const char* nm = msg + nb;
        auto is = [&](const char* k) { return std::strlen(k) == nlen && !std::memcmp(nm, k, nlen); };
        if (is("accel")) {
            a.accel = clampd(first, 0, 1), a.has_accel = true;
        } else if (is("brake")) {
            a.brake = clampd(first, 0, 1), a.has_brake = true;
        } else if (is("steer")) {
            a.steer = clampd(first, -1, 1), a.has_steer = true;
        } else if (is("clutch")) {
            a.clutch = clampd(first, 0, 1), a.has_clutch = true;
        } else if (is("focus")) {
            a.focus = clampd(first, -360, 360), a.has_focus = true;
        } else if (is("gear")) {
            if (!integral(first)) return false;
            a.gear = static_cast<int>(clampd(first, -1, 6)), a.has_gear = true;
        } else if (is("meta")) {
            if (!integral(first)) return false;
            a.meta = first != 0 ? 1 : 0, a.has_meta = true;
        } else if (is("autogear")) {
            if (!integral(first)) return false;
            a.autogear = first != 0 ? 1 : 0, a.has_autogear = true;
        } else if (is("step")) {
            if (!integral(first) || first < 0) return false;
            a.step = static_cast<long>(first), a.has_step = true;
        }
        ++groups;
    }
    if (groups == 0) return false;
    *out = a;
    return true;
}

void merge(Action* cur, const Action& u) {
    if (u.has_accel) cur->accel = u.accel;
    if (u.has_brake) cur->brake = u.brake;
    if (u.has_steer) cur->steer = u.steer;
    if (u.has_clutch) cur->clutch = u.clutch;
    if (u.has_focus) cur->focus = u.focus;
    if (u.has_gear) cur->gear = u.gear;
    if (u.has_autogear) cur->autogear = u.autogear;
    cur->meta = u.has_meta ? u.meta : 0;
    cur->step = u.has_step ? u.step : -1;
}

Observation::Observation() {
    for (double& v : opponents) v = 200.0;
    for (double& v : track) v = 200.0;
    for (double& v : focus) v = -1.0;
}

namespace {

struct Writer {
    char* buf;
    size_t cap;
    size_t len = 0;
    bool overflow = false;

    void raw(const char* s) {
        size_t n = std::strlen(s);
        if (len + n >= cap) {
            overflow = true;
            return;
        }
        std::memcpy(buf + len, s, n);
        len += n;
    }
    void num(double v) {
        if (!std::isfinite(v)) v = 0.0;
        if (v == 0.0) v = 0.0;  // no "-0"
        char t[40];
        int n = std::snprintf(t, sizeof t, " %.7g", v);
        if (n <= 0) return;
        raw(t);
    }
    void inum(long v) {
        char t[32];
        std::snprintf(t, sizeof t, " %ld", v);
        raw(t);
    }
    void group(const char* name, const double* v, int n) {
        raw("(");
        raw(name);
        for (int i = 0; i < n; ++i) num(v[i]);
        raw(")");
    }
    void group(const char* name, double v) { group(name, &v, 1); }
    void igroup(const char* name, long v) {
        raw("(");
        raw(name);
        inum(v);
        raw(")");
    }
};

}  // namespace

size_t format_observation(const Observation& o, char* buf, size_t cap) {
    if (cap == 0) return 0;
    Writer w{buf, cap};
    w.group("angle", o.angle);
    w.group("curLapTime", o.curLapTime);
    w.group("damage", o.damage);
    w.group("distFromStart", o.distFromStart);
    w.group("distRaced", o.distRaced);
    w.group("fuel", o.fuel);
    w.igroup("gear", o.gear);
    w.group("lastLapTime", o.lastLapTime);
    w.group("opponents", o.opponents, kNumOpponents);
    w.igroup("racePos", o.racePos);
    w.group("rpm", o.rpm);
    w.group("speedX", o.speedX);
    w.group("speedY", o.speedY);
    w.group("speedZ", o.speedZ);
    w.group("track", o.track, kNumRanges);
    w.group("trackPos", o.trackPos);
    w.group("wheelSpinVel", o.wheelSpinVel, 4);
    w.group("z", o.z);
    w.group("focus", o.focus, kNumFocus);
    w.igroup("step", o.step);
    w.group("time", o.time);
    w.igroup("collision", o.collision);
    w.igroup("state", o.state);
    w.group("x", o.x);
    w.group("y", o.y);
    w.group("yaw", o.yaw);
    if (w.overflow) {
        buf[0] = '\0';
        return 0;
    }
    buf[w.len] = '\0';
    return w.len;
}

}  // namespace sorl
