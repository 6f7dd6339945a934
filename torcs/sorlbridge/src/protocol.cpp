#include "protocol.h"

#include <cerrno>
#include <cstdio>
#include <cstring>

namespace sorl {

namespace {

bool same_addr(const sockaddr_in& a, const sockaddr_in& b) {
    return a.sin_addr.s_addr == b.sin_addr.s_addr && a.sin_port == b.sin_port;
}

}  // namespace

Client::Client() {
    for (int i = 0; i < kNumRanges; ++i) angles[i] = kDefaultAngles[i];
}

int Link::open(int port, int timeout_ms) {
    timeout_ms_ = timeout_ms;
    return net_.open(port);
}

bool Link::wait_for_client(Client* c) {
    receive(c, 0, nullptr);
    return c->identified;
}

bool Link::exchange(Client* c, const char* obs, size_t len, long step, Action* got) {
    net_.send(obs, len);
    return receive(c, step, got);
}

void Link::send_text(const char* s) { net_.send(s, std::strlen(s)); }

void Link::note_garbled(const char* what, long n) {
    if (counters_.garbled++ == 0)
        std::fprintf(stderr, "sorlbridge: ignoring %s datagram of %ld bytes (reported once)\n",
                     what, n);
}

bool Link::handle_init(Client* c, const char* buf, long n, const sockaddr_in& from) {
    if (!looks_like_init(buf, static_cast<size_t>(n))) return false;
    double angles[kNumRanges];
    if (!parse_init(buf, static_cast<size_t>(n), angles)) {
        note_garbled("malformed init", n);
        return true;
    }
    if (c->identified && !same_addr(from, net_.peer()) &&
        monotonic_ms() - c->heard_ms <= timeout_ms_) {
        // Any local socket could otherwise take the race from a client that is still talking
        // (it would stop getting observations). A client that went silent past the timeout
        // may be replaced: that is a client restarted on a new socket.
        ++counters_.foreign;
        return true;
    }
    if (!c->identified) {
        std::memcpy(c->angles, angles, sizeof angles);
        c->identified = true;
    }
    // A repeated init (the client's retry, or a silent client restarted on a new socket) is
    // answered again and makes its sender the peer, but resets nothing.
    net_.set_peer(from);
    c->heard_ms = monotonic_ms();
    send_text("***identified***");
    return true;
}

bool Link::receive(Client* c, long step, Action* got) {
    const bool handshake = got == nullptr;
    const long deadline = monotonic_ms() + timeout_ms_;
    for (;;) {
        if (handshake && c->identified) return true;
        long left = deadline - monotonic_ms();
        if (left <= 0) return false;
        sockaddr_in from{};
        long n = net_.recv(rx_, sizeof rx_, static_cast<int>(left), &from);
        if (n == UdpServer::kTimeout) return false;
        if (n == UdpServer::kError) {
            std::fprintf(stderr, "sorlbridge: socket error%s: %s\n",
                         handshake ? " while waiting for the client" : "", std::strerror(errno));
            return false;
        }
        if (n > static_cast<long>(kMaxDatagram)) {
            note_garbled("oversized", n);
            continue;
        }
        if (handle_init(c, rx_, n, from)) continue;
        if (handshake) {
            note_garbled("pre-handshake", n);
            continue;
        }
        if (!same_addr(from, net_.peer())) {
            ++counters_.foreign;  // not from the identified client: ignored
            continue;
        }
        c->heard_ms = monotonic_ms();
        Action a;
        if (!parse_action(rx_, static_cast<size_t>(n), &a)) {
            note_garbled("malformed", n);
            continue;
        }
        if (a.has_step && a.step != step) {
            ++counters_.late;  // the answer to an earlier observation: discard, keep waiting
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

}  // namespace sorl
