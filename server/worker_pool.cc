#include "server/worker_pool.h"

#include <memory>
#include <utility>

#include "absl/strings/str_format.h"
#include "core/status_macros.h"

namespace iamri::server {

absl::Status WorkerPool::Options::Validate() const {
  if (workers <= 0) {
    return absl::InvalidArgumentError(absl::StrFormat("workers must be > 0, got %d", workers));
  }
  if (queue_depth < 0) {
    return absl::InvalidArgumentError(
        absl::StrFormat("queue depth must be >= 0, got %d", queue_depth));
  }
  return absl::OkStatus();
}

absl::StatusOr<std::unique_ptr<WorkerPool>> WorkerPool::Create(const Options& options) {
  IAMRI_RETURN_IF_ERROR(options.Validate());
  std::unique_ptr<WorkerPool> pool(new WorkerPool(options));
  pool->threads_.reserve(options.workers);
  for (int i = 0; i < options.workers; ++i) {
    pool->threads_.emplace_back([p = pool.get()] { p->WorkerLoop(); });
  }
  return pool;
}

WorkerPool::WorkerPool(const Options& options) : options_(options) {}

WorkerPool::~WorkerPool() { Shutdown(); }

absl::Status WorkerPool::TrySubmit(std::function<void()> job) {
  absl::MutexLock lock(&mu_);
  if (stopping_) return absl::UnavailableError("the server is shutting down");
  // Every worker busy (or about to pick up a queued job) and queue_depth jobs waiting.
  if (running_ + static_cast<int>(queue_.size()) >= options_.workers + options_.queue_depth) {
    return absl::ResourceExhaustedError(absl::StrFormat(
        "work queue full: %d workers busy and %d jobs waiting (limit --queue-depth=%d); retry "
        "later",
        running_, queue_.size(), options_.queue_depth));
  }
  queue_.push_back(std::move(job));
  return absl::OkStatus();
}

void WorkerPool::WorkerLoop() {
  for (;;) {
    std::function<void()> job;
    {
      absl::MutexLock lock(&mu_);
      mu_.Await(absl::Condition(
          +[](WorkerPool* p)
               ABSL_EXCLUSIVE_LOCKS_REQUIRED(p->mu_) { return p->stopping_ || !p->queue_.empty(); },
          this));
      if (queue_.empty()) return;  // Stopping and drained.
      job = std::move(queue_.front());
      queue_.pop_front();
      ++running_;
    }
    job();
    job = nullptr;  // Destroy captures outside the lock.
    absl::MutexLock lock(&mu_);
    --running_;
  }
}

void WorkerPool::Shutdown() {
  absl::MutexLock join_lock(&join_mu_);
  {
    absl::MutexLock lock(&mu_);
    stopping_ = true;
  }
  for (std::thread& t : threads_) {
    if (t.joinable()) t.join();
  }
  threads_.clear();
}

int WorkerPool::queued() const {
  absl::MutexLock lock(&mu_);
  return static_cast<int>(queue_.size());
}

int WorkerPool::running() const {
  absl::MutexLock lock(&mu_);
  return running_;
}

}  // namespace iamri::server
