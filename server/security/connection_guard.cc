#include "server/security/connection_guard.h"

#include <arpa/inet.h>
#include <fcntl.h>
#include <netdb.h>
#include <netinet/in.h>
#include <netinet/tcp.h>
#include <poll.h>
#include <sys/eventfd.h>
#include <sys/resource.h>
#include <sys/socket.h>
#include <sys/stat.h>
#include <unistd.h>

#include <cerrno>
#include <chrono>
#include <cstring>
#include <utility>

#include "absl/container/flat_hash_map.h"
#include "absl/strings/str_format.h"
#include "absl/strings/match.h"

namespace iamri::server {
namespace {

using SteadyClock = std::chrono::steady_clock;

// How often the open connections are checked for ones gRPC has closed, and how long the loop
// waits before it tries again when the process has no descriptor to spare.
constexpr std::chrono::milliseconds kCheckInterval{1000};
constexpr int kOutOfDescriptorsWaitMs = 100;

// The peer's address without its port; an IPv4 address mapped into IPv6 as IPv4.
std::string PeerAddress(const sockaddr_storage& address) {
  char text[INET6_ADDRSTRLEN] = {};
  if (address.ss_family == AF_INET) {
    const auto& v4 = reinterpret_cast<const sockaddr_in&>(address);
    inet_ntop(AF_INET, &v4.sin_addr, text, sizeof(text));
    return text;
  }
  if (address.ss_family == AF_INET6) {
    const auto& v6 = reinterpret_cast<const sockaddr_in6&>(address);
    if (IN6_IS_ADDR_V4MAPPED(&v6.sin6_addr)) {
      inet_ntop(AF_INET, &v6.sin6_addr.s6_addr[12], text, sizeof(text));
    } else {
      inet_ntop(AF_INET6, &v6.sin6_addr, text, sizeof(text));
    }
    return text;
  }
  return "";
}

// The inode of the socket behind `fd`; 0 when `fd` is not open.
ino_t InodeOf(int fd) {
  struct stat st;
  if (fstat(fd, &st) != 0 || !S_ISSOCK(st.st_mode)) return 0;
  return st.st_ino;
}

// A listening TCP socket on address:port, close-on-exec and non-blocking; sets *bound_port.
absl::StatusOr<int> Listen(const std::string& address, int port, int backlog, int* bound_port) {
  addrinfo hints;
  std::memset(&hints, 0, sizeof(hints));
  hints.ai_family = AF_UNSPEC;
  hints.ai_socktype = SOCK_STREAM;
  hints.ai_flags = AI_NUMERICHOST | AI_NUMERICSERV | AI_PASSIVE;
  addrinfo* found = nullptr;
  const std::string name = absl::StrFormat("%s port %d", address, port);
  if (getaddrinfo(address.c_str(), std::to_string(port).c_str(), &hints, &found) != 0 ||
      found == nullptr) {
    return absl::UnavailableError(
        absl::StrFormat("cannot listen on %s: not an IPv4 or IPv6 address", name));
  }
  const int fd = socket(found->ai_family, SOCK_STREAM | SOCK_CLOEXEC | SOCK_NONBLOCK, 0);
  const int one = 1;
  const bool ok = fd >= 0 &&
                  setsockopt(fd, SOL_SOCKET, SO_REUSEADDR, &one, sizeof(one)) == 0 &&
                  bind(fd, found->ai_addr, found->ai_addrlen) == 0 && listen(fd, backlog) == 0;
  const int error = errno;
  freeaddrinfo(found);
  if (!ok) {
    if (fd >= 0) close(fd);
    return absl::UnavailableError(absl::StrFormat(
        "cannot listen on %s (in use, or not an address of this machine): %s", name,
        std::strerror(error)));
  }
  sockaddr_storage local;
  socklen_t length = sizeof(local);
  getsockname(fd, reinterpret_cast<sockaddr*>(&local), &length);
  *bound_port = ntohs(local.ss_family == AF_INET6
                          ? reinterpret_cast<const sockaddr_in6&>(local).sin6_port
                          : reinterpret_cast<const sockaddr_in&>(local).sin_port);
  return fd;
}

}  // namespace

const char* ConnectionRefusalName(ConnectionRefusal refusal) {
  switch (refusal) {
    case ConnectionRefusal::kTotal:
      return "total";
    case ConnectionRefusal::kPerPeer:
      return "per_peer";
    case ConnectionRefusal::kDescriptors:
      return "descriptors";
  }
  return "unknown";
}

int RaiseDescriptorLimit() {
  rlimit limit;
  if (getrlimit(RLIMIT_NOFILE, &limit) != 0) return 1024;
  if (limit.rlim_cur < limit.rlim_max) {
    rlimit raised = limit;
    raised.rlim_cur = limit.rlim_max;
    if (setrlimit(RLIMIT_NOFILE, &raised) == 0) limit = raised;
  }
  constexpr rlim_t kMax = 1 << 30;
  return static_cast<int>(limit.rlim_cur == RLIM_INFINITY ? kMax : std::min(limit.rlim_cur, kMax));
}

absl::Status ConnectionGuard::Options::Validate() const {
  if (max_connections < 1) {
    return absl::InvalidArgumentError(
        absl::StrFormat("max connections must be >= 1, got %d", max_connections));
  }
  if (max_connections_per_peer < 1 || max_connections_per_peer > max_connections) {
    return absl::InvalidArgumentError(
        absl::StrFormat("max connections per peer must be in [1, max connections %d], got %d",
                        max_connections, max_connections_per_peer));
  }
  if (backlog < 1) {
    return absl::InvalidArgumentError(absl::StrFormat("backlog must be >= 1, got %d", backlog));
  }
  return absl::OkStatus();
}

// The connections handed over: descriptor -> the socket's inode and its peer, and the count per
// peer.
class ConnectionGuard::Table {
 public:
  struct Entry {
    ino_t inode = 0;
    std::string peer;
  };

  int size() const { return static_cast<int>(entries_.size()); }
  int from(const std::string& peer) const {
    const auto found = per_peer_.find(peer);
    return found == per_peer_.end() ? 0 : found->second;
  }

  // Drops the connections whose descriptor is no longer their socket.
  void Sweep() {
    for (auto it = entries_.begin(); it != entries_.end();) {
      if (InodeOf(it->first) != it->second.inode) {
        Forget(it->second.peer);
        entries_.erase(it++);
      } else {
        ++it;
      }
    }
    last_sweep_ = SteadyClock::now();
  }
  bool SweepDue() const { return SteadyClock::now() - last_sweep_ >= kCheckInterval; }

  // A new connection on `fd` (an older one on the same descriptor has been closed).
  void Add(int fd, ino_t inode, const std::string& peer) {
    if (const auto old = entries_.find(fd); old != entries_.end()) {
      Forget(old->second.peer);
      entries_.erase(old);
    }
    entries_[fd] = Entry{inode, peer};
    ++per_peer_[peer];
  }

 private:
  void Forget(const std::string& peer) {
    const auto found = per_peer_.find(peer);
    if (found != per_peer_.end() && --found->second == 0) per_peer_.erase(found);
  }

  absl::flat_hash_map<int, Entry> entries_;
  absl::flat_hash_map<std::string, int> per_peer_;
  SteadyClock::time_point last_sweep_ = SteadyClock::now();
};

ConnectionGuard::ConnectionGuard(const Options& options, OnRefused on_refused)
    : options_(options), on_refused_(std::move(on_refused)), table_(std::make_unique<Table>()) {}

ConnectionGuard::~ConnectionGuard() {
  Stop();
  if (spare_fd_ >= 0) close(spare_fd_);
  if (wake_fd_ >= 0) close(wake_fd_);
}

absl::StatusOr<std::unique_ptr<ConnectionGuard>> ConnectionGuard::Start(const Options& options,
                                                                        std::vector<Port> ports,
                                                                        OnRefused on_refused) {
  if (absl::Status valid = options.Validate(); !valid.ok()) return valid;
  std::unique_ptr<ConnectionGuard> guard(new ConnectionGuard(options, std::move(on_refused)));
  for (Port& port : ports) {
    Listener listener;
    absl::StatusOr<int> fd = Listen(port.address, port.port, options.backlog, &listener.port);
    if (!fd.ok()) {
      for (const Listener& l : guard->listeners_) close(l.fd);
      guard->listeners_.clear();
      return fd.status();
    }
    listener.fd = *fd;
    listener.hand_over = std::move(port.hand_over);
    guard->listeners_.push_back(std::move(listener));
  }
  guard->wake_fd_ = eventfd(0, EFD_CLOEXEC | EFD_NONBLOCK);
  guard->spare_fd_ = ::open("/dev/null", O_RDONLY | O_CLOEXEC);
  if (guard->wake_fd_ < 0) {
    return absl::InternalError(absl::StrCat("eventfd: ", std::strerror(errno)));
  }
  guard->thread_ = std::thread([g = guard.get()] { g->Run(); });
  return guard;
}

void ConnectionGuard::Stop() {
  if (stopped_) return;
  stopped_ = true;
  if (thread_.joinable()) {
    const uint64_t one = 1;
    if (write(wake_fd_, &one, sizeof(one)) < 0) {
      // An eventfd write fails only when its counter would overflow: the thread is awake.
    }
    thread_.join();
  }
  for (Listener& listener : listeners_) {
    close(listener.fd);
    listener.fd = -1;
  }
}

void ConnectionGuard::Run() {
  std::vector<pollfd> polled;
  for (const Listener& listener : listeners_) polled.push_back({listener.fd, POLLIN, 0});
  polled.push_back({wake_fd_, POLLIN, 0});
  const int wait_ms = static_cast<int>(kCheckInterval.count());
  for (;;) {
    const int ready = poll(polled.data(), polled.size(), spare_fd_ < 0 ? kOutOfDescriptorsWaitMs
                                                                      : wait_ms);
    if (polled.back().revents != 0) return;
    if (ready < 0 && errno != EINTR) return;
    if (spare_fd_ < 0) spare_fd_ = ::open("/dev/null", O_RDONLY | O_CLOEXEC);
    if (table_->SweepDue()) {
      table_->Sweep();
      open_.store(table_->size(), std::memory_order_relaxed);
    }
    for (size_t i = 0; i < listeners_.size(); ++i) {
      if (polled[i].revents != 0) AcceptAll(listeners_[i]);
    }
  }
}

void ConnectionGuard::AcceptAll(const Listener& listener) {
  for (;;) {
    sockaddr_storage address;
    socklen_t length = sizeof(address);
    const int fd = accept4(listener.fd, reinterpret_cast<sockaddr*>(&address), &length,
                           SOCK_CLOEXEC | SOCK_NONBLOCK);
    if (fd < 0) {
      if (errno == EINTR || errno == ECONNABORTED) continue;
      if ((errno == EMFILE || errno == ENFILE) && spare_fd_ >= 0) {
        // Out of descriptors: the spare one makes room to take the connection off the queue and
        // close it, so that the kernel does not keep offering it.
        close(spare_fd_);
        spare_fd_ = -1;
        const int waiting = accept4(listener.fd, nullptr, nullptr, SOCK_CLOEXEC);
        if (waiting >= 0) close(waiting);
        Refuse(ConnectionRefusal::kDescriptors, "");
        spare_fd_ = ::open("/dev/null", O_RDONLY | O_CLOEXEC);
        if (spare_fd_ < 0) return;  // Run() waits a little and tries again.
        continue;
      }
      return;  // EAGAIN: nothing more waits; otherwise poll() again.
    }
    const std::string peer = PeerAddress(address);
    const bool over_total = table_->size() >= options_.max_connections;
    const bool over_peer = table_->from(peer) >= options_.max_connections_per_peer;
    if (over_total || over_peer) {
      // The counts may hold connections gRPC has closed since the last check.
      table_->Sweep();
      open_.store(table_->size(), std::memory_order_relaxed);
    }
    if (table_->size() >= options_.max_connections) {
      close(fd);
      Refuse(ConnectionRefusal::kTotal, peer);
      continue;
    }
    if (table_->from(peer) >= options_.max_connections_per_peer) {
      close(fd);
      Refuse(ConnectionRefusal::kPerPeer, peer);
      continue;
    }
    const int one = 1;
    setsockopt(fd, IPPROTO_TCP, TCP_NODELAY, &one, sizeof(one));
    table_->Add(fd, InodeOf(fd), peer);
    open_.store(table_->size(), std::memory_order_relaxed);
    listener.hand_over(fd, listener.fd);
  }
}

void ConnectionGuard::Refuse(ConnectionRefusal refusal, const std::string& peer) {
  refused_[static_cast<int>(refusal)].fetch_add(1, std::memory_order_relaxed);
  if (on_refused_) on_refused_(refusal, peer);
}

}  // namespace iamri::server
