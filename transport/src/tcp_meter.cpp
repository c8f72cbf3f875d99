// Kernel byte and segment counters of one TCP socket (Linux TCP_INFO). A separate file because
// <linux/tcp.h> (which has the 64-bit byte counters) clashes with <netinet/tcp.h>.
#include <cstdint>

#include <arpa/inet.h>
#include <linux/tcp.h>
#include <netinet/in.h>
#include <sys/socket.h>
#include <unistd.h>

#include <dmpc/transport/zmq_exchange.hpp>

#include <cstddef>

namespace dmpc {
namespace detail {

struct TcpReading {
  std::int64_t bytes_sent = 0, bytes_received = 0, segments_out = 0, segments_in = 0;
  int header_bytes = 40;
};

bool read_tcp_info(int fd, TcpReading& out) {
  if (fd < 0) return false;
  struct tcp_info ti {};
  socklen_t len = sizeof ti;
  if (getsockopt(fd, IPPROTO_TCP, TCP_INFO, &ti, &len) != 0) return false;
  // Older kernels fill less of the structure; the counters used here arrived in Linux 4.2.
  if (len < offsetof(struct tcp_info, tcpi_segs_in) + sizeof ti.tcpi_segs_in) return false;
  out.bytes_sent = static_cast<std::int64_t>(ti.tcpi_bytes_acked);
  out.bytes_received = static_cast<std::int64_t>(ti.tcpi_bytes_received);
  out.segments_out = ti.tcpi_segs_out;
  out.segments_in = ti.tcpi_segs_in;
  // IPv4 (20) + TCP (20) headers, + 12 bytes when the timestamp option is on (loopback: on).
  out.header_bytes = 40 + ((ti.tcpi_options & TCPI_OPT_TIMESTAMPS) ? 12 : 0);
  return true;
}

}  // namespace detail
std::vector<int> free_loopback_ports(int count) {
  std::vector<int> fds, ports;
  for (int i = 0; i < count; ++i) {
    const int fd = ::socket(AF_INET, SOCK_STREAM, 0);
    sockaddr_in a{};
    a.sin_family = AF_INET;
    a.sin_addr.s_addr = htonl(INADDR_LOOPBACK);  // loopback only
    a.sin_port = 0;
    if (fd < 0) break;
    fds.push_back(fd);
    if (::bind(fd, reinterpret_cast<sockaddr*>(&a), sizeof a) != 0) break;
    socklen_t len = sizeof a;
    ::getsockname(fd, reinterpret_cast<sockaddr*>(&a), &len);
    ports.push_back(ntohs(a.sin_port));
  }
  for (int fd : fds) ::close(fd);
  return ports;
}

}  // namespace dmpc
