// Stage 5 (§2.3): 256-bit rBRIEF descriptors, steered by each keypoint's orientation and taken
// on the pyramid level the keypoint was found on. The binary tests are OpenCV's ORB pattern,
// computed by cv::ORB on our keypoints.
#ifndef IAMRI_CORE_DESCRIPTOR_H_
#define IAMRI_CORE_DESCRIPTOR_H_

#include <opencv2/core.hpp>
#include <vector>

#include "absl/status/status.h"
#include "core/pyramid.h"

namespace iamri {

struct DescriptorOptions {
  // Side of the square patch the binary tests are drawn in, level pixels (ORB: 31).
  int patch_size = 31;

  absl::Status Validate() const;
};

// Bytes and bits per descriptor.
inline constexpr int kDescriptorBytes = 32;
inline constexpr int kDescriptorBits = 8 * kDescriptorBytes;

// Computes descriptors for `keypoints` (image coordinates, octave = level). Keypoints whose
// patch does not fit their level are removed; on return `keypoints` and the rows of
// `descriptors` (CV_8UC1, 32 columns) correspond one to one. Thread-safe.
absl::Status ComputeDescriptors(const Pyramid& pyramid, const DescriptorOptions& options,
                                std::vector<cv::KeyPoint>* keypoints, cv::Mat* descriptors);

}  // namespace iamri

#endif  // IAMRI_CORE_DESCRIPTOR_H_
