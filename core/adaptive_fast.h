// Stage 2 (§2.1): oriented FAST-12 with a per-cell adaptive threshold (eq. 3).
#ifndef IAMRI_CORE_ADAPTIVE_FAST_H_
#define IAMRI_CORE_ADAPTIVE_FAST_H_

#include <cstdint>
#include <opencv2/core.hpp>
#include <vector>

#include "absl/status/status.h"
#include "absl/status/statusor.h"
#include "core/types.h"

namespace iamri {

struct AdaptiveFastOptions {
  // Side of the square detection cells in level pixels (§2.1: 30 x 30). The leftover strip at
  // the right and bottom edge is merged into the last cell of its row / column.
  int cell_size = 30;
  // Contiguous circle pixels that must all be brighter or all darker (§2.1: 12 of 16).
  int arc_length = 12;
  // When a cell yields fewer corners than its share, T_a is halved and the cell searched
  // again (§2.1), at most this many times ...
  int max_halvings = 3;
  // ... and never below this floor, in gray levels, so that sensor noise in flat cells is not
  // taken for corners.
  double min_threshold = 2.0;
  // Cells whose mean gray value is below this use it as the denominator of eq. (3), guarding
  // the division for black cells.
  double min_mean = 1.0;
  // After non-maximum suppression a cell passes on at most this many corners (or twice its
  // share, when that is more), its strongest by FAST score, to the Harris response and the
  // quadtree. The deepest quadtree leaf is about one
  // cell, so it keeps one of them; 6 leaves room for the Harris ranking to disagree with the
  // FAST score, while eq. (3)'s low thresholds would otherwise pass ~20 corners per cell.
  int max_corners_per_cell = 6;
  // Pixels kept free at every level edge: the 31-pixel orientation and descriptor patch must
  // fit around each corner (radius 15 plus one).
  int border_px = 16;
  // Radius of the circular patch of the intensity-centroid orientation (ORB: 15).
  int orientation_radius = 15;
  // Window side and k of the Harris response kept with each corner (ORB: 7 and 0.04).
  int harris_block = 7;
  double harris_k = 0.04;

  absl::Status Validate() const;
};

// The detection grid of a region: cells of cell_size, the remainder merged into the last
// row / column. Every pixel of `region` belongs to exactly one cell.
std::vector<cv::Rect> GridCells(const cv::Rect& region, int cell_size);

// T_a of eq. (3): variance / mean of the gray values inside `cell`, the mean guarded by
// min_mean. `image` is CV_8UC1.
double AdaptiveThreshold(const cv::Mat& image, const cv::Rect& cell, double min_mean);

// Segment test at (x, y): true when `arc_length` contiguous pixels of the 16-pixel radius-3
// Bresenham circle are all > I_p + threshold or all < I_p - threshold. (x, y) must be at least
// 3 pixels from the image edge. `score` (optional) receives the FAST score.
bool SegmentTest(const cv::Mat& image, int x, int y, double threshold, int arc_length,
                 float* score);

// Result of adaptive FAST in one region of one level.
struct FastResult {
  std::vector<LevelCorner> corners;  // After non-maximum suppression, level coordinates.
  int halvings = 0;  // Total number of threshold halvings over all cells.
};

// Runs the adaptive segment test in every grid cell of `region` (clipped to the border), with
// 3x3 non-maximum suppression on the FAST score, keeps each cell's max_corners_per_cell
// strongest and computes the Harris response of every corner kept (orientation is left to the
// caller, for the corners the quadtree keeps). A cell with fewer than `per_cell_target` corners is
// searched again at T_a / 2.
absl::StatusOr<FastResult> DetectAdaptiveFast(const cv::Mat& image, const cv::Rect& region,
                                              int per_cell_target,
                                              const AdaptiveFastOptions& options);

// Harris corner response (det - k trace^2) of the structure tensor summed over a block x block
// window of Sobel gradients centred at (x, y), gradients normalised to gray levels per pixel.
float HarrisResponse(const cv::Mat& image, int x, int y, int block, double k);

namespace internal {
// A segment-test kernel: the FAST score (as SegmentTest's, 0 when no corner) at integer
// threshold `t` and arc length `arc` of the `width` pixels row[0 .. width - 1], into out[];
// `offsets` are the 16 circle pixels' offsets from a pixel, and the image holds `readable`
// pixels from `row` on whose circles lie inside it (a kernel may score, and drop, pixels up to
// there).
using RowScoresFn = void (*)(const uint8_t* row, const int* offsets, int width, int readable,
                             int t, int arc, uint16_t* out);
struct RowScoreKernel {
  const char* name;
  RowScoresFn row_scores;
};
// The kernels this CPU runs (chosen at run time), the one detection uses first; all give the
// same scores (tests compare them).
const std::vector<RowScoreKernel>& RowScoreKernels();

// A local-maximum kernel: for every i < width whose score row[i] beats its 8 neighbours in
// rows up[], row[] and down[] (which hold i - 1 and i + width; strictly those earlier in raster
// order, equal or more the later ones, so that one pixel of a plateau survives, and a zero
// never does), in order of i, writes (x0 + i, y) to points[] and row[i] to scores[] (room for
// `width` each, all of which it may write); returns how many.
using LocalMaximaFn = int (*)(const uint16_t* up, const uint16_t* row, const uint16_t* down,
                              int width, int x0, int y, cv::Point* points, uint16_t* scores);
struct LocalMaximaKernel {
  const char* name;
  LocalMaximaFn local_maxima;
};
// As RowScoreKernels: the kernels this CPU runs, the one detection uses first; all give the
// same lists (tests compare them).
const std::vector<LocalMaximaKernel>& LocalMaximaKernels();
}  // namespace internal

}  // namespace iamri

#endif  // IAMRI_CORE_ADAPTIVE_FAST_H_
