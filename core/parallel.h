// Running the independent parts of one call as tasks of an iamri::ParallelFor (core/types.h).
#ifndef IAMRI_CORE_PARALLEL_H_
#define IAMRI_CORE_PARALLEL_H_

#include <functional>

#include "absl/status/status.h"
#include "core/types.h"

namespace iamri {

// Runs task(0), ..., task(count - 1) through `parallel_for`, or in turn on this thread when it
// is empty, and returns the error of the lowest-numbered task that failed (OK when none did).
// Once a task has failed, the tasks not yet started are not run (one after another: none after
// it), so that one non-OK answer of a ContinueCheck stops the call. `task` must not throw.
absl::Status RunTasks(const ParallelFor& parallel_for, int count,
                      const std::function<absl::Status(int)>& task);

}  // namespace iamri

#endif  // IAMRI_CORE_PARALLEL_H_
