#include "server/identification/admission.h"

#include <utility>

#include "absl/strings/str_format.h"
#include "core/status_macros.h"

namespace iamri::server {

absl::Status Admission::Options::Validate() const {
  if (max_jobs < 1) {
    return absl::InvalidArgumentError(absl::StrFormat("max jobs must be >= 1, got %d", max_jobs));
  }
  if (max_jobs_per_peer < 1) {
    return absl::InvalidArgumentError(
        absl::StrFormat("max jobs per peer must be >= 1, got %d", max_jobs_per_peer));
  }
  if (max_bytes < 1) {
    return absl::InvalidArgumentError(
        absl::StrFormat("admitted request bytes must be >= 1, got %d", max_bytes));
  }
  return absl::OkStatus();
}

Admission::Ticket::Ticket(Admission* admission, std::optional<std::string> peer, int64_t bytes)
    : admission_(admission), peer_(std::move(peer)), bytes_(bytes) {}

Admission::Ticket::Ticket(Ticket&& other) noexcept
    : admission_(std::exchange(other.admission_, nullptr)),
      peer_(std::move(other.peer_)),
      bytes_(other.bytes_) {}

Admission::Ticket::~Ticket() {
  if (admission_ != nullptr) admission_->Release(peer_, bytes_);
}

absl::StatusOr<Admission::Ticket> Admission::Admit(absl::string_view peer, int64_t bytes) {
  absl::MutexLock lock(&mu_);
  const auto found = jobs_.find(peer);
  const int held = found == jobs_.end() ? 0 : found->second;
  // Beyond its share, a peer takes a place only while a share is left for the others (a full
  // pool refuses the job itself).
  if (held >= options_.max_jobs_per_peer && jobs_total_ < options_.max_jobs &&
      jobs_total_ + 1 > options_.max_jobs - options_.max_jobs_per_peer) {
    return absl::ResourceExhaustedError(absl::StrFormat(
        "this client address has %d calls queued or running, beyond its share of %d "
        "(--max-jobs-per-peer), and the places left are kept for other clients; send it again "
        "when one has ended",
        held, options_.max_jobs_per_peer));
  }
  IAMRI_RETURN_IF_ERROR(CheckBytes(bytes));
  ++jobs_[peer];
  ++jobs_total_;
  bytes_ += bytes;
  return Ticket(this, std::string(peer), bytes);
}

absl::StatusOr<Admission::Ticket> Admission::Reserve(int64_t bytes) {
  absl::MutexLock lock(&mu_);
  IAMRI_RETURN_IF_ERROR(CheckBytes(bytes));
  bytes_ += bytes;
  return Ticket(this, std::nullopt, bytes);
}

absl::Status Admission::CheckBytes(int64_t bytes) const {
  if (bytes_ > 0 && bytes_ + bytes > options_.max_bytes) {
    return absl::ResourceExhaustedError(absl::StrFormat(
        "the calls queued or running hold %d bytes of requests and this one %d, beyond the %d "
        "they may hold (half of --memory-quota-bytes); send it again later",
        bytes_, bytes, options_.max_bytes));
  }
  return absl::OkStatus();
}

int64_t Admission::bytes() const {
  absl::MutexLock lock(&mu_);
  return bytes_;
}

void Admission::Release(const std::optional<std::string>& peer, int64_t bytes) {
  absl::MutexLock lock(&mu_);
  bytes_ -= bytes;
  if (!peer) return;
  --jobs_total_;
  const auto found = jobs_.find(*peer);
  if (found != jobs_.end() && --found->second == 0) jobs_.erase(found);
}

}  // namespace iamri::server
