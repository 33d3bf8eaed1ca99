// Stage 6 (§2.3): brute-force Hamming matching, template -> frame, with the "less than twice
// the minimum distance" acceptance rule.
#ifndef IAMRI_CORE_MATCHING_H_
#define IAMRI_CORE_MATCHING_H_

#include <cstdint>
#include <opencv2/core.hpp>
#include <vector>

#include "absl/status/status.h"
#include "core/descriptor.h"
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
// Descriptors in the layout the distance kernels read: rows in groups of kGroupRows, each
// group holding the first 64-bit word of its rows, then the second, and so on, so that one
// vector holds the same word of several rows and their distances add up lane by lane without
// a sum across lanes. The last group's missing rows are zero (kernels leave them out).
class SlicedDescriptors {
 public:
  static constexpr int kGroupRows = 8;
  static constexpr int kWords = kDescriptorBytes / 8;

  // `descriptors`: CV_8U, kDescriptorBytes columns, any row step.
  explicit SlicedDescriptors(const cv::Mat& descriptors);
  int rows() const { return rows_; }
  // Word w of rows g * kGroupRows .. g * kGroupRows + kGroupRows - 1 starts at
  // words() + (g * kWords + w) * kGroupRows.
  const uint64_t* words() const { return words_.data(); }

 private:
  int rows_;
  std::vector<uint64_t> words_;
};

// A distance kernel: the `k` rows of `rows` nearest to the 32-byte `query` among those whose
// Hamming distance to it is below `limit`, nearest first (of equal distances, the earlier
// row) — their indices into `nearest` and distances into `distances` (room for k each);
// returns how many. Once k rows are held, only a nearer row can enter, so the kernel compares
// the rest against that distance: few rows pass it, however many lie below `limit`.
using NearestRowsFn = int (*)(const unsigned char* query, const SlicedDescriptors& rows, int limit,
                              int k, int* nearest, int* distances);
struct DistanceKernel {
  const char* name;
  NearestRowsFn nearest_rows;
};
// The kernels this CPU runs (chosen at run time), the one matching uses first; every kernel
// gives the same rows and distances (tests compare them).
const std::vector<DistanceKernel>& DistanceKernels();
}  // namespace internal

}  // namespace iamri

#endif  // IAMRI_CORE_MATCHING_H_
