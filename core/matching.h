// Stage 6 (§2.3): brute-force Hamming matching, template -> frame, with the "less than twice
// the minimum distance" acceptance rule.
#ifndef IAMRI_CORE_MATCHING_H_
#define IAMRI_CORE_MATCHING_H_

#include <opencv2/core.hpp>
#include <vector>

#include "absl/status/status.h"
#include "core/types.h"

namespace iamri {

struct MatchingOptions {
  // A match is kept when its distance is below factor x the smallest distance of all matches
  // (§2.3: twice the minimum) ...
  double min_distance_factor = 2.0;
  // ... or below this floor in bits: the minimum can be 0 (an exact duplicate), which would
  // otherwise reject every other match. 64 of 256 bits is where true ORB matches under strong
  // light change and blur still lie, while random descriptor pairs average 128.
  int distance_floor = 64;
  // Matches at or above this distance are never kept, whatever the minimum.
  int max_distance = 80;

  absl::Status Validate() const;
};

// For every template descriptor, its `candidates_per_feature` nearest frame descriptors that
// pass the acceptance rule, ordered by (template_index, distance). Several candidates per
// template feature let several identical modules in one frame each collect their matches.
std::vector<Match> MatchDescriptors(const cv::Mat& template_descriptors,
                                    const cv::Mat& frame_descriptors, int candidates_per_feature,
                                    const MatchingOptions& options);

// Hamming distance of two 32-byte descriptors.
int HammingDistance(const unsigned char* a, const unsigned char* b);

namespace internal {
// A distance kernel: the rows among `rows` 32-byte descriptors starting at `first`, `step`
// bytes apart, whose Hamming distance to `query` is below `limit` — their indices into
// `close_rows` and distances into `distances` (room for `rows` each), in row order; returns
// how many.
using CloseRowsFn = int (*)(const unsigned char* query, const unsigned char* first, size_t step,
                            int rows, int limit, int* close_rows, int* distances);
struct DistanceKernel {
  const char* name;
  CloseRowsFn close_rows;
};
// The kernels this CPU runs (chosen at run time), the one matching uses first; every kernel
// gives the same rows and distances (tests compare them).
const std::vector<DistanceKernel>& DistanceKernels();
}  // namespace internal

}  // namespace iamri

#endif  // IAMRI_CORE_MATCHING_H_
