// sorlbridge: UDP server socket on 127.0.0.1 (no SO_REUSEADDR).
#pragma once

#include <netinet/in.h>
#include <cstddef>

namespace sorl {

// Monotonic clock, milliseconds.
long monotonic_ms();

class UdpServer {
public:
    UdpServer() = default;
    ~UdpServer();
    UdpServer(const UdpServer&) = delete;
    UdpServer& operator=(const UdpServer&) = delete;

    // Binds 127.0.0.1:port. Returns 0, or the errno of the failed call (EADDRINUSE when taken).
    int open(int port);
    void close();
    bool is_open() const { return fd_ >= 0; }

    static constexpr long kTimeout = -1;
    static constexpr long kError = -2;

    // Waits up to timeout_ms (< 0: forever) for one datagram. Returns its real length (possibly
    // 0; the copy in buf is cut to cap-1 bytes and NUL-terminated, so a result >= cap means the
    // datagram was oversized), kTimeout when none came in time, kError on a socket error.
    long recv(char* buf, size_t cap, int timeout_ms, sockaddr_in* from);

    // Sends to the given address (or to the peer when to == nullptr). Errors are ignored: UDP to a
    // vanished client just drops.
    void send(const char* data, size_t len, const sockaddr_in* to = nullptr);

    void set_peer(const sockaddr_in& a) { peer_ = a; has_peer_ = true; }
    bool has_peer() const { return has_peer_; }
    const sockaddr_in& peer() const { return peer_; }

private:
    int fd_ = -1;
    sockaddr_in peer_{};
    bool has_peer_ = false;
};

}  // namespace sorl
