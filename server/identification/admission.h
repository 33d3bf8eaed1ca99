// Admission of work to the worker pool: what one peer address may hold of the pool, and what
// all admitted calls together may hold of memory, decided before a job takes a queue place.
// A peer address holds up to max_jobs_per_peer jobs at once (queued or running), and more only
// while as many places of the pool are left for the others: so that one client, whatever its
// number of connections, cannot fill the queue before the others, and a lone client may still use
// most of the pool;
// and the request bytes the admitted jobs hold stay within max_bytes, so that a burst of large
// frames is refused at admission instead of being parsed and held beyond the memory quota. A job
// beyond either is refused RESOURCE_EXHAUSTED at once (the client sends it again later).
//
// Thread-safety: thread-safe; a Ticket may be destroyed on any thread.
#ifndef IAMRI_SERVER_IDENTIFICATION_ADMISSION_H_
#define IAMRI_SERVER_IDENTIFICATION_ADMISSION_H_

#include <cstdint>
#include <optional>
#include <string>

#include "absl/base/thread_annotations.h"
#include "absl/container/flat_hash_map.h"
#include "absl/status/status.h"
#include "absl/status/statusor.h"
#include "absl/strings/string_view.h"
#include "absl/synchronization/mutex.h"

namespace iamri::server {

class Admission {
 public:
  struct Options {
    // The pool's places: workers + queue depth (>= 1). Jobs beyond them are admitted, for the
    // pool to refuse (its queue is full).
    int max_jobs = 66;
    // Jobs of one peer address admitted at once while fewer than this many places would be left
    // for the others (>= 1).
    int max_jobs_per_peer = 16;
    // Request bytes all admitted jobs hold at once (>= 1); a single job larger than this is
    // admitted when nothing else is, so that a frame within the size limits is never refused
    // for good.
    int64_t max_bytes = int64_t{512} << 20;

    absl::Status Validate() const;
  };

  // A job's admission (or a request's bytes, Reserve): held while the job is queued or running,
  // given back when destroyed.
  class Ticket {
   public:
    Ticket(Ticket&& other) noexcept;
    Ticket& operator=(Ticket&&) = delete;
    Ticket(const Ticket&) = delete;
    ~Ticket();

   private:
    friend class Admission;
    Ticket(Admission* admission, std::optional<std::string> peer, int64_t bytes);
    Admission* admission_;  // Null once moved from.
    std::optional<std::string> peer_;  // The job's peer; none: bytes only (Reserve).
    int64_t bytes_;
  };

  explicit Admission(const Options& options) : options_(options) {}

  // A ticket for a job of `peer` (an address, as the connection limits count it) holding
  // `bytes` of request; ResourceExhausted naming the limit (and its flag) otherwise.
  absl::StatusOr<Ticket> Admit(absl::string_view peer, int64_t bytes);
  // A ticket for `bytes` of request held before its job is admitted (a stream's frames read
  // ahead), counted like an admitted job's; ResourceExhausted beyond max_bytes. The job is then
  // admitted with Admit(peer, 0).
  absl::StatusOr<Ticket> Reserve(int64_t bytes);

  // Request bytes the admitted jobs hold now.
  int64_t bytes() const;

  const Options& options() const { return options_; }

 private:
  // ResourceExhausted when `bytes` more would go beyond max_bytes.
  absl::Status CheckBytes(int64_t bytes) const ABSL_EXCLUSIVE_LOCKS_REQUIRED(mu_);
  void Release(const std::optional<std::string>& peer, int64_t bytes);

  const Options options_;
  mutable absl::Mutex mu_;
  absl::flat_hash_map<std::string, int> jobs_ ABSL_GUARDED_BY(mu_);  // Per peer; no zeros.
  int jobs_total_ ABSL_GUARDED_BY(mu_) = 0;
  int64_t bytes_ ABSL_GUARDED_BY(mu_) = 0;
};

}  // namespace iamri::server

#endif  // IAMRI_SERVER_IDENTIFICATION_ADMISSION_H_
