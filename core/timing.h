// Wall-clock timing: the one MillisecondsSince of the project (core stages, server, benchmarks).
#ifndef IAMRI_CORE_TIMING_H_
#define IAMRI_CORE_TIMING_H_

#include <chrono>

namespace iamri {

using Clock = std::chrono::steady_clock;

// Milliseconds elapsed since `start`.
inline double MillisecondsSince(Clock::time_point start) {
  return std::chrono::duration<double, std::milli>(Clock::now() - start).count();
}

}  // namespace iamri

#endif  // IAMRI_CORE_TIMING_H_
