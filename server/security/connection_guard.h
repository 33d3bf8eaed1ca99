// The server's own accept loop: it listens on the gRPC ports, counts the connections it hands
// over (in all and per peer address) and refuses, by closing at once, those beyond the limits,
// so that no peer can use up the process's file descriptors. It keeps accepting whatever happens:
// when the process is out of descriptors (EMFILE, ENFILE) it closes a spare descriptor, accepts
// and closes the waiting connection, and takes the spare again.
//
// Why our own: gRPC 1.51 stops accepting on a listening port for good after accept() fails with
// EMFILE, and has no connection limit. The accepted sockets go to gRPC through its external
// connection acceptor (grpc::experimental::ExternalConnectionAcceptor), with the port's
// credentials (TLS included): gRPC then serves them as if it had accepted them.
//
// gRPC closes connections without telling: a connection counts as open while its descriptor is
// the socket that was handed over (same inode); the guard checks that once a second, and before
// refusing one, so a closed connection frees its place within a second.
//
// Domain-free: no gRPC here (the caller's hand-over function is). Thread-safety: one thread of
// its own accepts; the accessors from any thread.
#ifndef IAMRI_SERVER_SECURITY_CONNECTION_GUARD_H_
#define IAMRI_SERVER_SECURITY_CONNECTION_GUARD_H_

#include <atomic>
#include <cstdint>
#include <functional>
#include <memory>
#include <string>
#include <thread>
#include <vector>

#include "absl/status/status.h"
#include "absl/status/statusor.h"

namespace iamri::server {

// Why a connection was refused.
enum class ConnectionRefusal { kTotal = 0, kPerPeer = 1, kDescriptors = 2 };
inline constexpr int kConnectionRefusals = 3;
// "total", "per_peer", "descriptors" (the metrics' and the log's reason).
const char* ConnectionRefusalName(ConnectionRefusal refusal);

// The soft limit of file descriptors of this process, raised to the hard limit first (a
// server's usual first step; the hard limit is the operator's).
int RaiseDescriptorLimit();

class ConnectionGuard {
 public:
  struct Options {
    // Connections open at once, over every port; beyond, new ones are closed at once.
    int max_connections = 768;
    // Connections open at once from one peer address (IPv4 or IPv6, without the port).
    int max_connections_per_peer = 192;
    // The kernel's queue of connections not yet accepted, per port (listen()).
    int backlog = 1024;

    absl::Status Validate() const;
  };

  // One listening port: an IPv4 or IPv6 literal and a port (0 picks a free one); `hand_over`
  // takes each accepted connection's descriptor (non-blocking, close-on-exec) and owns it.
  struct Port {
    std::string address;
    int port = 0;
    std::function<void(int fd, int listener_fd)> hand_over;
  };

  // `on_refused`, called on the guard's thread for each refused connection, with the peer
  // address ("" when unknown), is for the log.
  using OnRefused = std::function<void(ConnectionRefusal, const std::string& peer)>;

  // Binds and listens on every port, then accepts on its thread. Unavailable naming the address
  // when one cannot be bound.
  static absl::StatusOr<std::unique_ptr<ConnectionGuard>> Start(const Options& options,
                                                                std::vector<Port> ports,
                                                                OnRefused on_refused);
  // Stop().
  ~ConnectionGuard();

  ConnectionGuard(const ConnectionGuard&) = delete;
  ConnectionGuard& operator=(const ConnectionGuard&) = delete;

  // Stops accepting and closes the listening sockets (connections handed over stay gRPC's).
  // Idempotent.
  void Stop();

  // The bound port of ports[i].
  int port(size_t i) const { return listeners_[i].port; }
  // Connections handed over and still open, as of the last check (within a second).
  int open() const { return open_.load(std::memory_order_relaxed); }
  // Connections refused so far for `refusal`.
  int64_t refused(ConnectionRefusal refusal) const {
    return refused_[static_cast<int>(refusal)].load(std::memory_order_relaxed);
  }
  const Options& options() const { return options_; }

 private:
  struct Listener {
    int fd = -1;
    int port = 0;
    std::function<void(int fd, int listener_fd)> hand_over;
  };
  class Table;

  ConnectionGuard(const Options& options, OnRefused on_refused);
  void Run();
  // Accepts what is waiting on `listener`, until the kernel has nothing more.
  void AcceptAll(const Listener& listener);
  void Refuse(ConnectionRefusal refusal, const std::string& peer);

  const Options options_;
  const OnRefused on_refused_;
  std::vector<Listener> listeners_;
  std::unique_ptr<Table> table_;  // The guard's thread's only.
  int wake_fd_ = -1;              // An eventfd: Stop() wakes the thread.
  int spare_fd_ = -1;             // Given up to accept when out of descriptors.
  std::atomic<int> open_{0};
  std::atomic<int64_t> refused_[kConnectionRefusals] = {};
  std::thread thread_;
  bool stopped_ = false;
};

}  // namespace iamri::server

#endif  // IAMRI_SERVER_SECURITY_CONNECTION_GUARD_H_
