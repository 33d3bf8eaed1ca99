// A fixed set of worker threads fed by a bounded FIFO queue. Submission never blocks: when the
// queue is full the job is refused at once with RESOURCE_EXHAUSTED (backpressure to the caller).
// Background jobs (a stream's deferred whole frames) have their own queue and as many threads
// of their own, at the lowest scheduling priority of the OS (SCHED_IDLE on Linux, else nice
// 19): they use what CPU the workers leave, and a worker is never taken by one.
//
// Thread-safety: all methods may be called from any thread, including from a job.
#ifndef IAMRI_SERVER_WORKER_POOL_H_
#define IAMRI_SERVER_WORKER_POOL_H_

#include <cstdint>
#include <deque>
#include <functional>
#include <memory>
#include <thread>
#include <vector>

#include "absl/base/thread_annotations.h"
#include "absl/status/status.h"
#include "absl/status/statusor.h"
#include "absl/synchronization/mutex.h"
#include "core/types.h"

namespace iamri::server {

class WorkerPool {
 public:
  struct Options {
    // Worker threads (> 0).
    int workers = 1;
    // Jobs that may wait for a worker (>= 0); jobs being run do not count.
    int queue_depth = 64;
    // Heap each worker faults in once, when it starts, and frees again (bytes, in
    // [0, kMmapThreshold of core/heap.h)), so that the first jobs after a start find memory
    // already mapped instead of paying a page fault per 4 KiB (see WarmHeap in worker_pool.cc).
    // It stays with the worker's allocator arena (and resident) once KeepFreedMemory()
    // (core/heap.h) has run.
    int64_t warm_heap_bytes = 0;

    absl::Status Validate() const;
  };

  // Starts the workers. `options` must be valid (Create checks it).
  static absl::StatusOr<std::unique_ptr<WorkerPool>> Create(const Options& options);

  // Runs the queued jobs to the end, then joins the workers.
  ~WorkerPool();

  WorkerPool(const WorkerPool&) = delete;
  WorkerPool& operator=(const WorkerPool&) = delete;

  enum class Priority { kNormal, kBackground };

  // Queues `job` for the workers, or for the background threads. ResourceExhausted when
  // queue_depth jobs of that priority are already waiting (the message names the limit),
  // Unavailable after Shutdown(). A refused job is destroyed unrun.
  absl::Status TrySubmit(std::function<void()> job, Priority priority = Priority::kNormal);

  // iamri::ParallelFor over the idle workers: runs task(0), ..., task(count - 1) on the calling
  // thread (a job's, usually) and on the workers that are idle while it runs, and returns when
  // every task has returned. An idle worker takes the unclaimed tasks of any call in progress,
  // one at a time, and only while no job waits: so no job waits for a helping worker longer
  // than one task, and the cores are never asked for more threads than there are workers. A
  // worker that finishes its own part of a frame early thus helps with the rest of it; so does
  // a caller whose own tasks are all claimed while it waits for the helpers to return them. Never
  // blocks on a task no thread runs (the caller runs what nobody took): so it may be called
  // from a job, from any thread, from a task (nested: a thread waits only for tasks other
  // threads are running, so no cycle forms) and after Shutdown (then the caller runs all).
  // Tasks must not throw. Background jobs should not call it: their work would take the
  // workers' priority.
  void ParallelFor(int count, const std::function<void(int)>& task);
  // ParallelFor as an iamri::ParallelFor (IdentifyOptions::parallel_for); the pool must
  // outlive it.
  iamri::ParallelFor AsParallelFor();

  // Refuses new jobs, lets the queued and running ones finish and joins the workers.
  // Idempotent.
  void Shutdown();

  // Jobs waiting for a worker (a gauge for metrics; background jobs not counted).
  int queued() const;
  // Jobs being run by the workers right now.
  int running() const;
  const Options& options() const { return options_; }

 private:
  // The jobs of one priority, under a mutex of their own: a background thread, which may be
  // preempted at any instant and then wait long for a core, must never hold a lock the workers
  // and the submitters of normal jobs need (priority inversion).
  struct Lane {
    mutable absl::Mutex mu;
    std::deque<std::function<void()>> queue ABSL_GUARDED_BY(mu);
    int running ABSL_GUARDED_BY(mu) = 0;
    bool stopping ABSL_GUARDED_BY(mu) = false;
  };

  class TaskBatch;

  explicit WorkerPool(const Options& options);
  // The first call in progress with a task left to claim, or null.
  std::shared_ptr<TaskBatch> OpenBatch() const ABSL_EXCLUSIVE_LOCKS_REQUIRED(normal_.mu);
  // Waits until every task of `batch` has returned (then null; their writes are visible to the
  // caller) or another call has a task left to claim (then that call).
  std::shared_ptr<TaskBatch> NextToHelp(const TaskBatch& batch) const;
  void WorkerLoop(Priority priority);
  Lane& LaneOf(Priority priority) {
    return priority == Priority::kNormal ? normal_ : background_;
  }

  const Options options_;
  Lane normal_;
  Lane background_;
  // The ParallelFor calls whose callers are still claiming tasks.
  std::vector<std::shared_ptr<TaskBatch>> open_batches_ ABSL_GUARDED_BY(normal_.mu);
  std::vector<std::thread> threads_;  // Written only by Create() and Shutdown().
  absl::Mutex join_mu_;               // Serialises Shutdown().
};

}  // namespace iamri::server

#endif  // IAMRI_SERVER_WORKER_POOL_H_
