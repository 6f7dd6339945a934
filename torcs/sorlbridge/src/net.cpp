// sorlbridge: UDP plumbing. Blocking waits go through poll() with a timeout; no busy loop.
#include "net.h"

#include <arpa/inet.h>
#include <cerrno>
#include <cstring>
#include <ctime>
#include <poll.h>
#include <sys/socket.h>
#include <unistd.h>

namespace sorl {

UdpServer::~UdpServer() { close(); }

int UdpServer::open(int port) {
    close();
    int fd = ::socket(AF_INET, SOCK_DGRAM | SOCK_CLOEXEC, 0);
    if (fd < 0) return errno ? errno : EIO;
    // Deliberately no SO_REUSEADDR/SO_REUSEPORT: a second instance must fail, not share the port.
    sockaddr_in a{};
    a.sin_family = AF_INET;
    a.sin_port = htons(static_cast<uint16_t>(port));
    a.sin_addr.s_addr = htonl(INADDR_LOOPBACK);
    if (::bind(fd, reinterpret_cast<sockaddr*>(&a), sizeof a) < 0) {
        int e = errno;
        ::close(fd);
        return e ? e : EIO;
    }
    fd_ = fd;
    has_peer_ = false;
    return 0;
}

void UdpServer::close() {
    if (fd_ >= 0) ::close(fd_);
    fd_ = -1;
    has_peer_ = false;
}

long monotonic_ms() {
    timespec t;
    clock_gettime(CLOCK_MONOTONIC, &t);
    return t.tv_sec * 1000L + t.tv_nsec / 1000000L;
}

long UdpServer::recv(char* buf, size_t cap, int timeout_ms, sockaddr_in* from) {
    if (fd_ < 0 || cap < 2) return kError;
    long deadline = timeout_ms >= 0 ? monotonic_ms() + timeout_ms : 0;
    for (;;) {
        int wait = -1;
        if (timeout_ms >= 0) {
            long left = deadline - monotonic_ms();
            if (left < 0) left = 0;
            wait = static_cast<int>(left);
        }
        pollfd p{fd_, POLLIN, 0};
        int r = ::poll(&p, 1, wait);
        if (r < 0) {
            if (errno == EINTR) continue;
            return kError;
        }
        if (r == 0) return kTimeout;
        sockaddr_in src{};
        socklen_t slen = sizeof src;
        // MSG_TRUNC makes recvfrom return the real datagram size, so oversize is detectable.
        ssize_t n = ::recvfrom(fd_, buf, cap - 1, MSG_TRUNC | MSG_DONTWAIT,
                               reinterpret_cast<sockaddr*>(&src), &slen);
        if (n < 0) {
            if (errno == EINTR || errno == EAGAIN || errno == EWOULDBLOCK ||
                errno == ECONNREFUSED)
                continue;  // ICMP errors from an earlier send are not fatal for a server
            return kError;
        }
        size_t got = static_cast<size_t>(n) > cap - 1 ? cap - 1 : static_cast<size_t>(n);
        buf[got] = '\0';
        if (from) *from = src;
        return static_cast<long>(n);
    }
}

void UdpServer::send(const char* data, size_t len, const sockaddr_in* to) {
    if (fd_ < 0) return;
    const sockaddr_in* dst = to ? to : (has_peer_ ? &peer_ : nullptr);
    if (!dst) return;
    ::sendto(fd_, data, len, MSG_DONTWAIT | MSG_NOSIGNAL, reinterpret_cast<const sockaddr*>(dst),
             sizeof *dst);
}

}  // namespace sorl
