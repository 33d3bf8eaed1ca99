#include "server/identification/worker_pool.h"

#include <pthread.h>
#include <sched.h>
#include <sys/resource.h>
#include <unistd.h>

#include <algorithm>
#include <atomic>
#include <memory>
#include <utility>

#include "absl/strings/str_format.h"
#include "core/heap.h"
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
  if (warm_heap_bytes < 0 || warm_heap_bytes >= kMmapThreshold) {
    return absl::InvalidArgumentError(absl::StrFormat(
        "warm heap bytes must be in [0, %d) (a block the heap serves), got %d", kMmapThreshold,
        warm_heap_bytes));
  }
  return absl::OkStatus();
}

namespace {

// Linux's SCHED_IDLE: the thread runs only on a core nothing else wants (below nice 19, which
// still takes a share beside other threads, and below a whole server started at nice 19). Nice
// 19 where that is refused. Lowering one's own priority is always permitted; were both
// refused, background jobs would only compete as equals.
void LowerThisThreadsPriority() {
  sched_param param{};
  param.sched_priority = 0;
  if (pthread_setschedparam(pthread_self(), SCHED_IDLE, &param) == 0) return;
  setpriority(PRIO_PROCESS, static_cast<id_t>(gettid()), 19);
}

// Faults in `bytes` of this thread's heap and frees them. A first touch of a page costs a page
// fault, and on a virtual machine a dear one: 15 us per 4 KiB page on the 2-core VM of
// docs/results.md, so the 5-10 MB a followed frame first allocates (decoded pixels, the
// optical-flow pyramid) cost 25-60 ms in each worker's first frames, and a stream-load run's
// p99 latency doubled. One block (below glibc's mmap threshold, so that it comes from the arena
// and goes back to it whole: blocks of 1 MiB left one of them unmapped again), written through
// a volatile pointer, so that no write is elided.
void WarmHeap(int64_t bytes) {
  if (bytes == 0) return;
  constexpr int64_t kPage = 4096;
  const std::unique_ptr<char[]> block(new char[bytes]);
  volatile char* pages = block.get();
  for (int64_t i = 0; i < bytes; i += kPage) pages[i] = 0;
}

}  // namespace

// The tasks of one ParallelFor call, shared by its caller and the idle workers that help. The
// tasks are claimed in order through an atomic counter; a worker that claims after every task
// was claimed (even after the call returned) gets none and never reads `task`. Returned tasks
// are counted under the pool's mutex of normal jobs (`mu`), which its caller waits on.
class WorkerPool::TaskBatch {
 public:
  TaskBatch(int count, const std::function<void(int)>* task, absl::Mutex* mu)
      : count_(count), task_(task), mu_(mu) {}

  // Runs one unclaimed task; false when none was left.
  bool RunOne() {
    const int i = next_.fetch_add(1, std::memory_order_relaxed);
    if (i >= count_) return false;
    (*task_)(i);
    absl::MutexLock lock(mu_);
    ++done_;
    return true;
  }

  // Whether a task is left to claim (it may be claimed before the caller claims it).
  bool HasUnclaimed() const { return next_.load(std::memory_order_relaxed) < count_; }

  // Whether every task has returned (their writes are then visible to the caller).
  bool AllDone() const ABSL_EXCLUSIVE_LOCKS_REQUIRED(mu_) { return done_ == count_; }

 private:
  const int count_;
  const std::function<void(int)>* const task_;  // Read only for claimed tasks (i < count_).
  std::atomic<int> next_{0};
  absl::Mutex* const mu_;
  int done_ ABSL_GUARDED_BY(mu_) = 0;
};

absl::StatusOr<std::unique_ptr<WorkerPool>> WorkerPool::Create(const Options& options) {
  IAMRI_RETURN_IF_ERROR(options.Validate());
  std::unique_ptr<WorkerPool> pool(new WorkerPool(options));
  pool->threads_.reserve(2 * options.workers);
  for (int i = 0; i < options.workers; ++i) {
    pool->threads_.emplace_back([p = pool.get()] {
      WarmHeap(p->options_.warm_heap_bytes);
      p->WorkerLoop(Priority::kNormal);
    });
    pool->threads_.emplace_back([p = pool.get()] {
      LowerThisThreadsPriority();
      p->WorkerLoop(Priority::kBackground);
    });
  }
  return pool;
}

WorkerPool::WorkerPool(const Options& options) : options_(options) {}

WorkerPool::~WorkerPool() { Shutdown(); }

absl::Status WorkerPool::TrySubmit(std::function<void()> job, Priority priority) {
  Lane& lane = LaneOf(priority);
  absl::MutexLock lock(&lane.mu);
  if (lane.stopping) return absl::UnavailableError("the server is shutting down");
  // Every thread of the lane busy (or about to pick up a queued job) and queue_depth jobs
  // waiting.
  if (lane.running + static_cast<int>(lane.queue.size()) >=
      options_.workers + options_.queue_depth) {
    return absl::ResourceExhaustedError(absl::StrFormat(
        "%swork queue full: %d workers busy and %d jobs waiting (limit --queue-depth=%d); retry "
        "later",
        priority == Priority::kNormal ? "" : "background ", lane.running, lane.queue.size(),
        options_.queue_depth));
  }
  lane.queue.push_back(std::move(job));
  return absl::OkStatus();
}

void WorkerPool::ParallelFor(int count, const std::function<void(int)>& task) {
  if (count <= 0) return;
  const auto batch = std::make_shared<TaskBatch>(count, &task, &normal_.mu);
  const bool shared = count > 1;
  if (shared) {
    absl::MutexLock lock(&normal_.mu);
    open_batches_.push_back(batch);  // Wakes the idle workers (WorkerLoop's condition).
  }
  while (batch->RunOne()) {
  }
  if (shared) {
    absl::MutexLock lock(&normal_.mu);
    open_batches_.erase(std::find(open_batches_.begin(), open_batches_.end(), batch));
  }
  // While the helpers finish the tasks they took, this thread helps the other calls in
  // progress, one task at a time (one template's second look while the other template's task
  // is left to finish).
  while (const std::shared_ptr<TaskBatch> other = NextToHelp(*batch)) other->RunOne();
}

std::shared_ptr<WorkerPool::TaskBatch> WorkerPool::NextToHelp(const TaskBatch& batch) const {
  absl::MutexLock lock(&normal_.mu);
  const auto ready = [&]() ABSL_EXCLUSIVE_LOCKS_REQUIRED(normal_.mu) {
    return batch.AllDone() || OpenBatch() != nullptr;
  };
  normal_.mu.Await(absl::Condition(&ready));
  return batch.AllDone() ? nullptr : OpenBatch();
}

std::shared_ptr<WorkerPool::TaskBatch> WorkerPool::OpenBatch() const {
  for (const std::shared_ptr<TaskBatch>& batch : open_batches_) {
    if (batch->HasUnclaimed()) return batch;
  }
  return nullptr;
}

iamri::ParallelFor WorkerPool::AsParallelFor() {
  return [this](int count, const std::function<void(int)>& task) { ParallelFor(count, task); };
}

void WorkerPool::WorkerLoop(Priority priority) {
  Lane& lane = LaneOf(priority);
  // Only the normal workers help ParallelFor calls: a background thread's help would run at
  // the lowest priority of the OS while the caller waits for it.
  const bool helps = priority == Priority::kNormal;  // Then lane is normal_.
  for (;;) {
    std::function<void()> job;
    std::shared_ptr<TaskBatch> batch;
    {
      absl::MutexLock lock(&lane.mu);
      const auto ready = [&]() ABSL_EXCLUSIVE_LOCKS_REQUIRED(lane.mu) {
        return lane.stopping || !lane.queue.empty() || (helps && OpenBatch() != nullptr);
      };
      lane.mu.Await(absl::Condition(&ready));
      if (!lane.queue.empty()) {
        job = std::move(lane.queue.front());
        lane.queue.pop_front();
      } else if (lane.stopping) {
        return;  // Stopping and drained.
      } else {
        batch = OpenBatch();
        if (batch == nullptr) continue;  // Claimed by others meanwhile.
      }
      ++lane.running;
    }
    // One task at a time, so that a job queued meanwhile waits for at most one task.
    if (job) {
      job();
    } else {
      batch->RunOne();
    }
    job = nullptr;  // Destroy captures outside the lock.
    batch = nullptr;
    absl::MutexLock lock(&lane.mu);
    --lane.running;
  }
}

void WorkerPool::Shutdown() {
  absl::MutexLock join_lock(&join_mu_);
  for (Lane* lane : {&normal_, &background_}) {
    absl::MutexLock lock(&lane->mu);
    lane->stopping = true;
  }
  for (std::thread& t : threads_) {
    if (t.joinable()) t.join();
  }
  threads_.clear();
}

int WorkerPool::queued() const {
  absl::MutexLock lock(&normal_.mu);
  return static_cast<int>(normal_.queue.size());
}

int WorkerPool::running() const {
  absl::MutexLock lock(&normal_.mu);
  return normal_.running;
}

}  // namespace iamri::server
