#include "core/parallel.h"

#include <atomic>
#include <vector>

namespace iamri {

absl::Status RunTasks(const ParallelFor& parallel_for, int count,
                      const std::function<absl::Status(int)>& task) {
  if (!parallel_for || count <= 1) {
    for (int i = 0; i < count; ++i) {
      if (absl::Status status = task(i); !status.ok()) return status;
    }
    return absl::OkStatus();
  }
  std::vector<absl::Status> statuses(count);
  std::vector<char> skipped(count, 0);  // Not run after a failure: no answer of their own.
  std::atomic<bool> failed{false};
  parallel_for(count, [&](int i) {
    if (failed.load(std::memory_order_relaxed)) {
      skipped[i] = 1;
      return;
    }
    statuses[i] = task(i);
    if (!statuses[i].ok()) failed.store(true, std::memory_order_relaxed);
  });
  for (int i = 0; i < count; ++i) {
    if (!skipped[i] && !statuses[i].ok()) return statuses[i];
  }
  return absl::OkStatus();
}

}  // namespace iamri
