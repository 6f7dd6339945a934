// sorlbridge: the robot's side of the SCR client protocol over UDP (docs/torcs-protocol.md): the
// handshake, one observation/action exchange per step, and the control messages. One receive
// loop serves both the wait for the handshake and the wait for an action.
#pragma once

#include <netinet/in.h>
#include <cstddef>

#include "net.h"
#include "scr.h"

namespace sorl {

// What the robot knows of its client during one race; a fresh value forgets the client.
struct Client {
    bool identified = false;
    long heard_ms = 0;           // when the identified client last sent anything
    double angles[kNumRanges];   // the range-finder angles of its init
    Client();                    // angles: kDefaultAngles
};

// Datagrams ignored, counted over the whole process (reported at shutdown).
struct Counters {
    long garbled = 0, late = 0, foreign = 0;
};

class Link {
public:
    // Binds 127.0.0.1:port (0 or the errno, as UdpServer::open); timeout_ms bounds each wait.
    int open(int port, int timeout_ms);
    void close() { net_.close(); }
    bool is_open() const { return net_.is_open(); }

    // Waits (at most the timeout) for the handshake; returns c->identified.
    bool wait_for_client(Client* c);

    // Sends the observation of `step` and waits (at most the timeout) for the client's answer
    // to it. Returns true if an action arrived.
    bool exchange(Client* c, const char* obs, size_t len, long step, Action* got);

    // A control message ("***restart***", ...) to the identified client.
    void send_text(const char* s);

    const Counters& counters() const { return counters_; }

private:
    // The one receive loop. With got == nullptr: until c is identified; otherwise until the
    // answer to `step` arrives. Returns true when that happened within the timeout.
    bool receive(Client* c, long step, Action* got);
    // Handles a datagram that is not an answer to the current step. Returns true if it was an
    // init.
    bool handle_init(Client* c, const char* buf, long n, const sockaddr_in& from);
    void note_garbled(const char* what, long n);

    UdpServer net_;
    int timeout_ms_ = 10000;
    Counters counters_;
    char rx_[kMaxDatagram + 2];
};

}  // namespace sorl
