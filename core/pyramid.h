// Stage 1 (§2.1): the Gaussian-blurred image pyramid whose depth follows eq. (2).
#ifndef IAMRI_CORE_PYRAMID_H_
#define IAMRI_CORE_PYRAMID_H_

#include <opencv2/core.hpp>
#include <vector>

#include "absl/status/status.h"
#include "absl/status/statusor.h"

namespace iamri {

struct PyramidOptions {
  // T, the scale factor between consecutive levels (§2.1; ORB's 1.2).
  double scale_factor = 1.2;
  // f in eq. (2): the camera frame rate, Hz (the paper's RealSense T265 runs at 30 Hz).
  double frame_rate_hz = 30.0;
  // mu in eq. (2), "set to 12" in §2.1.
  double mu = 12.0;
  // When > 0, the number of levels K used instead of eq. (2) (still clamped below).
  int num_levels_override = 0;
  // K is clamped to [min_levels, max_levels] (the reading: [1, 8]).
  int min_levels = 1;
  int max_levels = 8;
  // Levels whose shorter side would fall below this many pixels are not built: a level must
  // hold at least one 31-pixel descriptor patch plus the detection border.
  int min_level_side_px = 48;
  // Standard deviation, in level-0 pixels, of the Gaussian blur of O_1 (§2.1). It suppresses
  // sensor noise before the segment test; 0 disables the blur.
  double blur_sigma = 1.0;
  // Resolution of level 0 (beyond the paper; 0 disables either). An image whose longer side
  // exceeds max_base_side_px is first shrunk to it: a module never shows finer detail than a
  // frame holds, so finer levels only cost time and memory. An image whose longer side is
  // below upsample_below_px is enlarged towards it, at most by max_upsampling, so that a small
  // template still meets a module that fills much of the frame. Scales stay relative to the
  // input image: scales[0] is then not 1.
  int max_base_side_px = 0;
  int upsample_below_px = 0;
  double max_upsampling = 2.0;

  absl::Status Validate() const;
};

// Level k is the blurred input resized by 1/scales[k]; scales[0] == 1 unless the options
// resize the base (max_base_side_px, upsample_below_px), and scales[k] = scales[0] T^k. A level
// pixel centre (x, y) is the image pixel centre ((x + 1/2) scales[k] - 1/2, ...).
struct Pyramid {
  std::vector<cv::Mat> levels;  // CV_8UC1.
  std::vector<double> scales;
};

// K of eq. (2): floor(log2(min(rows, cols))) - floor(mu / f) - 3, clamped to
// [min_levels, max_levels], or the override when set.
int NumPyramidLevels(cv::Size image_size, const PyramidOptions& options);

// scales[0] of the pyramid of an image of this size: > 1 when the base is shrunk, < 1 when
// it is enlarged.
double PyramidBaseScale(cv::Size image_size, const PyramidOptions& options);

// Builds the pyramid of an 8-bit single-channel image. Fails with InvalidArgument on an empty,
// non-CV_8UC1 or too small image. Thread-safe (no shared state).
absl::StatusOr<Pyramid> BuildPyramid(const cv::Mat& gray, const PyramidOptions& options);

}  // namespace iamri

#endif  // IAMRI_CORE_PYRAMID_H_
