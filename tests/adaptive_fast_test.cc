#include "core/adaptive_fast.h"

#include <gtest/gtest.h>

#include <algorithm>
#include <array>
#include <cmath>
#include <cstdint>
#include <opencv2/imgproc.hpp>
#include <set>
#include <string>
#include <utility>

namespace iamri {
namespace {

// The radius-3 circle written out independently of the implementation, clockwise from top.
const std::array<cv::Point, 16> kCircle = {{{0, -3},
                                            {1, -3},
                                            {2, -2},
                                            {3, -1},
                                            {3, 0},
                                            {3, 1},
                                            {2, 2},
                                            {1, 3},
                                            {0, 3},
                                            {-1, 3},
                                            {-2, 2},
                                            {-3, 1},
                                            {-3, 0},
                                            {-3, -1},
                                            {-2, -2},
                                            {-1, -3}}};

// Brute force: any start position with `arc` consecutive pixels all brighter (or all darker)
// than I_p +- t, compared in real numbers.
bool BruteForceSegmentTest(const cv::Mat& image, int x, int y, double t, int arc) {
  const double center = image.at<uint8_t>(y, x);
  for (int sign : {1, -1}) {
    for (int start = 0; start < 16; ++start) {
      bool all = true;
      for (int k = 0; k < arc && all; ++k) {
        const cv::Point o = kCircle[(start + k) % 16];
        const double v = image.at<uint8_t>(y + o.y, x + o.x);
        all = sign > 0 ? v > center + t : v < center - t;
      }
      if (all) return true;
    }
  }
  return false;
}

TEST(SegmentTestTest, MatchesBruteForceOnRandomImages) {
  cv::RNG rng(12345);
  int corners = 0;
  for (int trial = 0; trial < 6; ++trial) {
    cv::Mat image(64, 64, CV_8U);
    // Blocky random images give many genuine corners; plain noise gives few.
    cv::Mat small(8, 8, CV_8U);
    rng.fill(small, cv::RNG::UNIFORM, 0, 256);
    cv::resize(small, image, image.size(), 0, 0, cv::INTER_NEAREST);
    cv::Mat noise(image.size(), CV_8U);
    rng.fill(noise, cv::RNG::UNIFORM, 0, 12);
    image += noise;
    for (double t : {0.0, 2.5, 7.0, 20.0, 41.9}) {
      for (int arc : {9, 12}) {
        for (int y = 3; y < image.rows - 3; ++y) {
          for (int x = 3; x < image.cols - 3; ++x) {
            const bool expected = BruteForceSegmentTest(image, x, y, t, arc);
            ASSERT_EQ(SegmentTest(image, x, y, t, arc, nullptr), expected)
                << "x=" << x << " y=" << y << " t=" << t << " arc=" << arc;
            corners += expected;
          }
        }
      }
    }
  }
  EXPECT_GT(corners, 1000);  // The comparison exercised both outcomes.
}

// Every segment-test kernel this CPU runs gives SegmentTest's score at every pixel: rows
// shorter and longer than the kernels' blocks, starting anywhere, with and without room to
// score a whole block past the row's end, at thresholds from 0 to 255 and every arc length.
TEST(RowScoreKernelsTest, AgreeWithTheSegmentTest) {
  cv::Mat image(40, 120, CV_8U);
  cv::RNG(31).fill(image, cv::RNG::UNIFORM, 0, 256);
  cv::Mat smooth;
  cv::GaussianBlur(image, smooth, cv::Size(5, 5), 1.0);
  std::vector<int> offsets(16);
  const int dx[16] = {0, 1, 2, 3, 3, 3, 2, 1, 0, -1, -2, -3, -3, -3, -2, -1};
  const int dy[16] = {-3, -3, -2, -1, 0, 1, 2, 3, 3, 3, 2, 1, 0, -1, -2, -3};
  ASSERT_GE(internal::RowScoreKernels().size(), 2u);
  int corners = 0;
  for (const cv::Mat& img : {image, smooth}) {
    for (int i = 0; i < 16; ++i) offsets[i] = dy[i] * static_cast<int>(img.step[0]) + dx[i];
    for (const internal::RowScoreKernel& kernel : internal::RowScoreKernels()) {
      for (int arc : {9, 12, 16}) {
        for (int t : {0, 5, 20, 60, 255}) {
          for (int y = 3; y < img.rows - 3; y += 5) {
            for (int x : {3, 4, 17, 40, 81}) {
              for (int width : {1, 15, 16, 17, 30, 31, 32, 33, 36, 63, 64, 65}) {
                if (x + width > img.cols - 3) continue;
                const int readable = img.cols - 3 - x;
                std::vector<uint16_t> out(width, 9999);
                kernel.row_scores(img.ptr<uint8_t>(y) + x, offsets.data(), width, readable, t,
                                  arc, out.data());
                for (int i = 0; i < width; ++i) {
                  float score = 0.0f;
                  const bool corner = SegmentTest(img, x + i, y, t, arc, &score);
                  ASSERT_EQ(out[i], corner ? static_cast<uint16_t>(score) : 0)
                      << kernel.name << " x " << x + i << " y " << y << " t " << t << " arc "
                      << arc << " width " << width;
                  corners += corner;
                }
              }
            }
          }
        }
      }
    }
  }
  EXPECT_GT(corners, 1000);
}

// Every local-maximum kernel this CPU runs against a plain loop, on rows of every width around
// the vector kernel's 32 pixels, with few and many distinct scores (plateaus) and zeros.
TEST(LocalMaximaKernelsTest, AgreeWithAPlainLoop) {
  cv::RNG rng(32);
  ASSERT_FALSE(internal::LocalMaximaKernels().empty());
  int listed = 0;
  for (const internal::LocalMaximaKernel& kernel : internal::LocalMaximaKernels()) {
    for (int width : {1, 7, 8, 15, 16, 17, 30, 31, 32, 33, 63, 64, 65, 96, 101}) {
      for (int levels : {2, 4, 600}) {
        for (double density : {0.1, 0.5, 1.0}) {
          // Three rows of width + 2 (one more on each side).
          std::vector<uint16_t> map(3 * (width + 2));
          for (uint16_t& s : map) {
            s = rng.uniform(0.0, 1.0) < density ? static_cast<uint16_t>(rng.uniform(1, levels))
                                                : 0;
          }
          const uint16_t* up = map.data() + 1;
          const uint16_t* row = up + width + 2;
          const uint16_t* down = row + width + 2;
          std::vector<cv::Point> expected_points;
          std::vector<uint16_t> expected_scores;
          for (int i = 0; i < width; ++i) {
            const uint16_t s = row[i];
            if (s > up[i - 1] && s > up[i] && s > up[i + 1] && s > row[i - 1] &&
                s >= row[i + 1] && s >= down[i - 1] && s >= down[i] && s >= down[i + 1]) {
              expected_points.emplace_back(40 + i, 13);
              expected_scores.push_back(s);
            }
          }
          std::vector<cv::Point> points(width, cv::Point(-1, -1));
          std::vector<uint16_t> scores(width, 9999);
          const int n =
              kernel.local_maxima(up, row, down, width, 40, 13, points.data(), scores.data());
          points.resize(n);
          scores.resize(n);
          EXPECT_EQ(points, expected_points)
              << kernel.name << " width " << width << " levels " << levels << " density "
              << density;
          EXPECT_EQ(scores, expected_scores) << kernel.name << " width " << width;
          listed += n;
        }
      }
    }
  }
  EXPECT_GT(listed, 300);
}

TEST(SegmentTestTest, TwelveIsStricterThanNine) {
  // A bright wedge covering 10 circle pixels: FAST-9 fires, FAST-12 does not.
  cv::Mat image(9, 9, CV_8U, cv::Scalar(50));
  for (int k = 0; k < 10; ++k) {
    const cv::Point o = kCircle[k];
    image.at<uint8_t>(4 + o.y, 4 + o.x) = 200;
  }
  EXPECT_TRUE(SegmentTest(image, 4, 4, 20.0, 9, nullptr));
  EXPECT_FALSE(SegmentTest(image, 4, 4, 20.0, 12, nullptr));
}

TEST(AdaptiveThresholdTest, EqualsVarianceOverMean) {
  cv::RNG rng(7);
  cv::Mat image(90, 90, CV_8U);
  rng.fill(image, cv::RNG::UNIFORM, 10, 200);
  const cv::Rect cell(30, 30, 30, 30);
  double sum = 0.0;
  for (int y = cell.y; y < cell.br().y; ++y) {
    for (int x = cell.x; x < cell.br().x; ++x) sum += image.at<uint8_t>(y, x);
  }
  const double mean = sum / cell.area();
  double squares = 0.0;
  for (int y = cell.y; y < cell.br().y; ++y) {
    for (int x = cell.x; x < cell.br().x; ++x) {
      squares += (image.at<uint8_t>(y, x) - mean) * (image.at<uint8_t>(y, x) - mean);
    }
  }
  const double expected = (squares / cell.area()) / mean;  // eq. (3)
  EXPECT_NEAR(AdaptiveThreshold(image, cell, 1.0), expected, 1e-9 * expected);
}

// Bit for bit what cv::meanStdDev gives, on cells of every shape the grid makes (the merged
// last cells are up to twice as large) and on flat, dark and saturated content.
TEST(AdaptiveThresholdTest, SameBitsAsMeanStdDev) {
  cv::RNG rng(11);
  cv::Mat image(240, 260, CV_8U);
  for (int trial = 0; trial < 2000; ++trial) {
    const int low = rng.uniform(0, 256);
    const int high = std::min(256, low + rng.uniform(1, 257));
    rng.fill(image, cv::RNG::UNIFORM, low, high);
    const cv::Rect cell(rng.uniform(0, 100), rng.uniform(0, 100), rng.uniform(1, 120),
                        rng.uniform(1, 120));
    cv::Scalar mean;
    cv::Scalar deviation;
    cv::meanStdDev(image(cell), mean, deviation);
    const double expected = deviation[0] * deviation[0] / std::max(mean[0], 1.0);
    ASSERT_EQ(AdaptiveThreshold(image, cell, 1.0), expected) << "trial " << trial;
  }
  // Cells that end at the image's last column and row (no pixel to read past them).
  for (int width = 1; width <= 40; ++width) {
    const cv::Rect cell(image.cols - width, image.rows - 31, width, 31);
    cv::Scalar mean;
    cv::Scalar deviation;
    cv::meanStdDev(image(cell), mean, deviation);
    const double expected = deviation[0] * deviation[0] / std::max(mean[0], 1.0);
    ASSERT_EQ(AdaptiveThreshold(image, cell, 1.0), expected) << "width " << width;
  }
}

// Cells far larger than the grid's, bright enough that the squares of one vector lane pass
// 2^31: the same T_a as exact 64-bit sums give, with eq. 3's steps.
TEST(AdaptiveThresholdTest, LargeBrightCellsStayExact) {
  cv::RNG rng(12);
  cv::Mat image(700, 650, CV_8U);
  rng.fill(image, cv::RNG::UNIFORM, 200, 256);
  for (const cv::Rect& cell : {cv::Rect(0, 0, 650, 700), cv::Rect(3, 5, 641, 690),
                               cv::Rect(17, 0, 633, 700)}) {
    int64_t sum = 0;
    int64_t squares = 0;
    for (int y = cell.y; y < cell.y + cell.height; ++y) {
      for (int x = cell.x; x < cell.x + cell.width; ++x) {
        sum += image.at<uint8_t>(y, x);
        squares += image.at<uint8_t>(y, x) * image.at<uint8_t>(y, x);
      }
    }
    const double scale = 1.0 / cell.area();
    const double mean = static_cast<double>(sum) * scale;
    const double deviation =
        std::sqrt(std::max(static_cast<double>(squares) * scale - mean * mean, 0.0));
    EXPECT_EQ(AdaptiveThreshold(image, cell, 1.0), deviation * deviation / std::max(mean, 1.0))
        << cell;
  }
}

TEST(AdaptiveThresholdTest, GuardsBlackCells) {
  const cv::Mat black(30, 30, CV_8U, cv::Scalar(0));
  EXPECT_EQ(AdaptiveThreshold(black, cv::Rect(0, 0, 30, 30), 1.0), 0.0);
  cv::Mat dim = black.clone();
  dim.at<uint8_t>(0, 0) = 90;  // mean 0.1, variance 8.99: guarded mean 1 gives 8.99.
  EXPECT_NEAR(AdaptiveThreshold(dim, cv::Rect(0, 0, 30, 30), 1.0), 8.99, 1e-9);
}

TEST(GridCellsTest, LeftoverStripsMergeIntoTheLastCells) {
  const std::vector<cv::Rect> cells = GridCells(cv::Rect(16, 16, 816, 768), 30);
  // 816 / 30 = 27 columns (the last 36 wide), 768 / 30 = 25 rows (the last 48 high).
  ASSERT_EQ(cells.size(), 27u * 25u);
  int area = 0;
  for (const cv::Rect& c : cells) {
    area += c.area();
    EXPECT_GE(c.width, 30);
    EXPECT_LT(c.width, 60);
    EXPECT_GE(c.height, 30);
    EXPECT_LT(c.height, 60);
  }
  EXPECT_EQ(area, 816 * 768);
  EXPECT_EQ(cells.back().br(), cv::Point(16 + 816, 16 + 768));
  EXPECT_EQ(GridCells(cv::Rect(0, 0, 20, 20), 30).size(), 1u);
}

// Smooth random texture (cubic interpolation of random values): its peaks and pits are the
// blob-like corners FAST-12 fires on.
cv::Mat Texture(cv::Size size, double amplitude, uint64_t seed) {
  cv::RNG rng(seed);
  cv::Mat small(size.height / 6, size.width / 6, CV_32F);
  rng.fill(small, cv::RNG::UNIFORM, -amplitude, amplitude);
  cv::Mat texture;
  cv::resize(small, texture, size, 0, 0, cv::INTER_CUBIC);
  return texture;
}

// Vertical bars of 60 and 180 every 15 pixels carry low-contrast blobs (+-12): the bars make
// the cell variance, and so T_a of eq. (3), large (about 30), hiding the blobs until T_a is
// halved.
cv::Mat BarsWithFaintBlobs() {
  const cv::Mat blobs = Texture(cv::Size(240, 240), 12.0, 21);
  cv::Mat image(240, 240, CV_8U);
  for (int y = 0; y < image.rows; ++y) {
    for (int x = 0; x < image.cols; ++x) {
      const double bar = (x / 15) % 2 == 0 ? 60.0 : 180.0;
      image.at<uint8_t>(y, x) = cv::saturate_cast<uint8_t>(bar + blobs.at<float>(y, x));
    }
  }
  return image;
}

TEST(DetectAdaptiveFastTest, HalvingRecoversLowContrastCells) {
  const cv::Mat image = BarsWithFaintBlobs();
  AdaptiveFastOptions no_halving;
  no_halving.max_halvings = 0;
  no_halving.min_threshold = 0.0;
  AdaptiveFastOptions halving = no_halving;
  halving.max_halvings = 3;
  const cv::Rect all(0, 0, image.cols, image.rows);
  absl::StatusOr<FastResult> without = DetectAdaptiveFast(image, all, 4, no_halving);
  absl::StatusOr<FastResult> with = DetectAdaptiveFast(image, all, 4, halving);
  ASSERT_TRUE(without.ok());
  ASSERT_TRUE(with.ok());
  EXPECT_EQ(without->halvings, 0);
  EXPECT_GT(with->halvings, 0);
  EXPECT_GT(with->corners.size(), 2 * without->corners.size() + 10);
}

TEST(DetectAdaptiveFastTest, CornersAreSuppressedLocalMaximaInsideTheBorder) {
  cv::Mat image;
  Texture(cv::Size(320, 240), 100.0, 99).convertTo(image, CV_8U, 1.0, 128.0);
  const AdaptiveFastOptions options;
  absl::StatusOr<FastResult> result =
      DetectAdaptiveFast(image, cv::Rect(0, 0, image.cols, image.rows), 2, options);
  ASSERT_TRUE(result.ok());
  ASSERT_GT(result->corners.size(), 20u);
  std::set<std::pair<int, int>> seen;
  for (const LevelCorner& c : result->corners) {
    const int x = static_cast<int>(c.pt.x);
    const int y = static_cast<int>(c.pt.y);
    EXPECT_GE(x, options.border_px);
    EXPECT_GE(y, options.border_px);
    EXPECT_LT(x, image.cols - options.border_px);
    EXPECT_LT(y, image.rows - options.border_px);
    EXPECT_GT(c.fast_score, 0.0f);
    seen.insert({x, y});
  }
  // Non-maximum suppression: no two corners are 8-neighbours.
  for (const auto& [x, y] : seen) {
    for (int dy = -1; dy <= 1; ++dy) {
      for (int dx = -1; dx <= 1; ++dx) {
        if (dx != 0 || dy != 0) {
          EXPECT_EQ(seen.count({x + dx, y + dy}), 0u);
        }
      }
    }
  }
}

// ---------------------------------------------------------------------------------------------
// Reference implementation of DetectAdaptiveFast, written for clarity, not speed: every pixel
// of a cell gets the brute-force segment test at floor(T_a), the FAST score is summed over the
// whole circle, and the cells are processed in raster order with the same halving rule. The
// optimised detector must reproduce it corner for corner, bit for bit.

// Sum over the circle of the excess of the brighter (sign +1) or darker (sign -1) pixels over
// the integer threshold t.
int ReferenceExcess(const cv::Mat& image, int x, int y, int t, int sign) {
  const int center = image.at<uint8_t>(y, x);
  int sum = 0;
  for (const cv::Point& o : kCircle) {
    const int v = image.at<uint8_t>(y + o.y, x + o.x);
    const int excess = sign > 0 ? v - (center + t) : (center - t) - v;
    if (excess > 0) sum += excess;
  }
  return sum;
}

bool ReferenceArc(const cv::Mat& image, int x, int y, int t, int arc, int sign) {
  const int center = image.at<uint8_t>(y, x);
  for (int start = 0; start < 16; ++start) {
    bool all = true;
    for (int k = 0; k < arc && all; ++k) {
      const cv::Point o = kCircle[(start + k) % 16];
      const int v = image.at<uint8_t>(y + o.y, x + o.x);
      all = sign > 0 ? v > center + t : v < center - t;
    }
    if (all) return true;
  }
  return false;
}

// FAST score at integer threshold t, 0 when (x, y) is not a corner.
float ReferenceScore(const cv::Mat& image, int x, int y, int t, int arc) {
  const bool bright = ReferenceArc(image, x, y, t, arc, 1);
  const bool dark = ReferenceArc(image, x, y, t, arc, -1);
  if (!bright && !dark) return 0.0f;
  return 1.0f + static_cast<float>(std::max(bright ? ReferenceExcess(image, x, y, t, 1) : 0,
                                            dark ? ReferenceExcess(image, x, y, t, -1) : 0));
}

// The Harris response with the arithmetic (and so the rounding) of the detector's contract:
// exact integer sums of the Sobel products, scaled by 1/64 into float at the end.
float ReferenceHarris(const cv::Mat& image, int x, int y, int block, double k) {
  long xx = 0;
  long yy = 0;
  long xy = 0;
  for (int v = -block / 2; v <= block / 2; ++v) {
    for (int u = -block / 2; u <= block / 2; ++u) {
      auto at = [&](int du, int dv) {
        return static_cast<int>(image.at<uint8_t>(y + v + dv, x + u + du));
      };
      const long gx =
          (at(1, -1) + 2 * at(1, 0) + at(1, 1)) - (at(-1, -1) + 2 * at(-1, 0) + at(-1, 1));
      const long gy =
          (at(-1, 1) + 2 * at(0, 1) + at(1, 1)) - (at(-1, -1) + 2 * at(0, -1) + at(1, -1));
      xx += gx * gx;
      yy += gy * gy;
      xy += gx * gy;
    }
  }
  const float sxx = static_cast<float>(xx) / 64.0f;
  const float syy = static_cast<float>(yy) / 64.0f;
  const float sxy = static_cast<float>(xy) / 64.0f;
  const float trace = sxx + syy;
  return sxx * syy - sxy * sxy - static_cast<float>(k) * trace * trace;
}

// Strict maximum over the neighbours before it in raster order, >= over those after it.
bool ReferenceLocalMaximum(const cv::Mat1f& s, int x, int y) {
  const float v = s(y, x);
  for (int dy = -1; dy <= 1; ++dy) {
    for (int dx = -1; dx <= 1; ++dx) {
      if (dx == 0 && dy == 0) continue;
      const bool before = dy < 0 || (dy == 0 && dx < 0);
      if (before ? !(v > s(y + dy, x + dx)) : !(v >= s(y + dy, x + dx))) return false;
    }
  }
  return true;
}

FastResult ReferenceDetect(const cv::Mat& image, const cv::Rect& region, int per_cell_target,
                           const AdaptiveFastOptions& o) {
  FastResult result;
  const cv::Rect inner(o.border_px, o.border_px, image.cols - 2 * o.border_px,
                       image.rows - 2 * o.border_px);
  const cv::Rect area = region & inner;
  if (area.width <= 0 || area.height <= 0) return result;
  // One pixel of zeros around `area`; map coordinates are image coordinates + 1 - area.tl().
  cv::Mat1f s(area.height + 2, area.width + 2, 0.0f);
  const cv::Point shift = cv::Point(1, 1) - area.tl();
  const std::vector<cv::Rect> cells = GridCells(area, o.cell_size);
  std::vector<std::vector<cv::Point>> cell_corners(cells.size());
  for (size_t k = 0; k < cells.size(); ++k) {
    const cv::Rect& cell = cells[k];
    double threshold = std::max(o.min_threshold, AdaptiveThreshold(image, cell, o.min_mean));
    for (int attempt = 0;; ++attempt) {
      const int t = static_cast<int>(std::floor(threshold));
      cell_corners[k].clear();
      s(cell + shift).setTo(0.0f);
      for (int y = cell.y; y < cell.br().y; ++y) {
        for (int x = cell.x; x < cell.br().x; ++x) {
          const float score = ReferenceScore(image, x, y, t, o.arc_length);
          if (score > 0.0f) {
            s(y + shift.y, x + shift.x) = score;
            cell_corners[k].push_back(cv::Point(x, y) + shift);
          }
        }
      }
      // Counted while the later cells are still empty.
      int found = 0;
      for (const cv::Point& p : cell_corners[k]) found += ReferenceLocalMaximum(s, p.x, p.y);
      const double next = std::max(o.min_threshold, threshold / 2.0);
      if (found >= per_cell_target || attempt >= o.max_halvings ||
          static_cast<int>(std::floor(next)) >= t) {
        break;
      }
      threshold = next;
      ++result.halvings;
    }
  }
  const size_t cap = static_cast<size_t>(std::max(o.max_corners_per_cell, 2 * per_cell_target));
  for (size_t k = 0; k < cells.size(); ++k) {
    std::vector<std::pair<float, cv::Point>> kept;
    for (const cv::Point& p : cell_corners[k]) {
      if (ReferenceLocalMaximum(s, p.x, p.y)) kept.emplace_back(s(p.y, p.x), p - shift);
    }
    // Strongest first. Equal scores keep the order std::partial_sort gives them from raster
    // order: part of the contract, since the cap may fall between equal scores.
    const size_t keep = std::min(kept.size(), cap);
    std::partial_sort(kept.begin(), kept.begin() + keep, kept.end(),
                      [](const auto& a, const auto& b) { return a.first > b.first; });
    kept.resize(keep);
    for (const auto& [score, p] : kept) {
      LevelCorner c;
      c.pt = cv::Point2f(static_cast<float>(p.x), static_cast<float>(p.y));
      c.fast_score = score;
      c.harris = ReferenceHarris(image, p.x, p.y, o.harris_block, o.harris_k);
      result.corners.push_back(c);
    }
  }
  return result;
}

// Test images: each exercises a different path of the detector.
std::vector<std::pair<std::string, cv::Mat>> ReferenceImages() {
  std::vector<std::pair<std::string, cv::Mat>> images;
  cv::RNG rng(2024);
  cv::Mat noise(130, 170, CV_8U);
  rng.fill(noise, cv::RNG::UNIFORM, 0, 256);
  images.emplace_back("noise", noise);
  cv::Mat faint(130, 170, CV_8U);
  rng.fill(faint, cv::RNG::NORMAL, 128, 3);
  images.emplace_back("faint noise", faint);
  cv::Mat gradient(120, 160, CV_8U);
  for (int y = 0; y < gradient.rows; ++y) {
    for (int x = 0; x < gradient.cols; ++x)
      gradient.at<uint8_t>(y, x) = cv::saturate_cast<uint8_t>(x + y / 2);
  }
  images.emplace_back("gradient", gradient);
  cv::Mat checker(140, 150, CV_8U);
  for (int y = 0; y < checker.rows; ++y) {
    for (int x = 0; x < checker.cols; ++x) {
      checker.at<uint8_t>(y, x) = ((x / 7 + y / 5) % 2) ? 200 : 40;
    }
  }
  images.emplace_back("checkerboard", checker);
  cv::Mat lit;
  Texture(cv::Size(180, 150), 90.0, 5).convertTo(lit, CV_8U, 1.0, 128.0);
  cv::Mat dark_bright = lit.clone();
  dark_bright(cv::Rect(0, 0, 90, 150)) *= 0.08;  // Nearly black left half ...
  dark_bright(cv::Rect(90, 0, 90, 150)) = dark_bright(cv::Rect(90, 0, 90, 150)) * 0.1 + 225;
  images.emplace_back("texture", lit);
  images.emplace_back("dark and bright", dark_bright);  // ... and a nearly white right half.
  cv::Mat saturated = lit * 3 - 200;  // Clipped at 0 and 255.
  images.emplace_back("saturated", saturated);
  images.emplace_back("bars with faint blobs", BarsWithFaintBlobs());
  cv::Mat blocks(8, 10, CV_8U);
  rng.fill(blocks, cv::RNG::UNIFORM, 0, 256);
  cv::Mat blocky;
  cv::resize(blocks, blocky, cv::Size(170, 136), 0, 0, cv::INTER_NEAREST);
  images.emplace_back("blocks", blocky);
  return images;
}

void ExpectSameCorners(const FastResult& expected, const FastResult& actual,
                       const std::string& what) {
  EXPECT_EQ(actual.halvings, expected.halvings) << what;
  ASSERT_EQ(actual.corners.size(), expected.corners.size()) << what;
  for (size_t i = 0; i < expected.corners.size(); ++i) {
    const LevelCorner& e = expected.corners[i];
    const LevelCorner& a = actual.corners[i];
    ASSERT_EQ(a.pt, e.pt) << what << " corner " << i;
    // Bit-identical, not merely close.
    ASSERT_EQ(a.fast_score, e.fast_score) << what << " corner " << i;
    ASSERT_EQ(a.harris, e.harris) << what << " corner " << i;
    ASSERT_EQ(a.angle, e.angle) << what << " corner " << i;
  }
}

TEST(DetectAdaptiveFastTest, MatchesTheReferenceCornerForCorner) {
  struct Variant {
    std::string name;
    AdaptiveFastOptions options;
    int target;
  };
  std::vector<Variant> variants;
  variants.push_back({"defaults", AdaptiveFastOptions(), 2});
  AdaptiveFastOptions o;
  o.min_threshold = 0.0;
  o.max_halvings = 5;
  variants.push_back({"no floor, 5 halvings", o, 6});
  o = AdaptiveFastOptions();
  o.arc_length = 9;
  o.cell_size = 17;
  o.max_corners_per_cell = 2;
  variants.push_back({"FAST-9, 17-pixel cells", o, 1});
  o = AdaptiveFastOptions();
  o.arc_length = 16;
  o.min_threshold = 7.5;
  o.max_halvings = 0;
  variants.push_back({"FAST-16, no halving", o, 3});
  o = AdaptiveFastOptions();
  o.border_px = 5;  // The least that fits the 7 x 7 Harris window and its Sobel ring.
  o.orientation_radius = 4;
  o.cell_size = 40;
  o.max_corners_per_cell = 50;
  o.min_mean = 30.0;
  variants.push_back({"border 5, 40-pixel cells", o, 20});
  for (const Variant& v : variants) ASSERT_TRUE(v.options.Validate().ok()) << v.name;
  int total = 0;
  for (const auto& [image_name, image] : ReferenceImages()) {
    for (const Variant& v : variants) {
      // The whole image, and a region that cuts cells off at an odd place.
      const cv::Rect regions[] = {cv::Rect(0, 0, image.cols, image.rows),
                                  cv::Rect(21, 19, image.cols - 40, image.rows - 33)};
      for (const cv::Rect& region : regions) {
        const std::string what = image_name + " / " + v.name + " / region " +
                                 std::to_string(region.x) + "," + std::to_string(region.y);
        absl::StatusOr<FastResult> actual = DetectAdaptiveFast(image, region, v.target, v.options);
        ASSERT_TRUE(actual.ok()) << what;
        const FastResult expected = ReferenceDetect(image, region, v.target, v.options);
        ExpectSameCorners(expected, *actual, what);
        total += static_cast<int>(expected.corners.size());
      }
    }
  }
  EXPECT_GT(total, 5000);  // The comparison had corners to compare.
}

TEST(DetectAdaptiveFastTest, MatchesTheReferenceOnAnImageView) {
  // A view into a larger image: rows are not contiguous (step != cols).
  cv::Mat big;
  Texture(cv::Size(300, 200), 100.0, 77).convertTo(big, CV_8U, 1.0, 128.0);
  const cv::Mat view = big(cv::Rect(37, 23, 201, 151));
  ASSERT_FALSE(view.isContinuous());
  const AdaptiveFastOptions options;
  const cv::Rect all(0, 0, view.cols, view.rows);
  absl::StatusOr<FastResult> actual = DetectAdaptiveFast(view, all, 3, options);
  ASSERT_TRUE(actual.ok());
  const FastResult expected = ReferenceDetect(view, all, 3, options);
  EXPECT_GT(expected.corners.size(), 20u);
  ExpectSameCorners(expected, *actual, "view");
}

TEST(HarrisResponseTest, CornerBeatsEdgeBeatsFlat) {
  cv::Mat image(40, 40, CV_8U, cv::Scalar(30));
  image(cv::Rect(20, 20, 20, 20)).setTo(220);  // A corner at (20, 20).
  const float corner = HarrisResponse(image, 20, 20, 7, 0.04);
  const float edge = HarrisResponse(image, 20, 32, 7, 0.04);
  const float flat = HarrisResponse(image, 8, 8, 7, 0.04);
  EXPECT_GT(corner, 0.0f);
  EXPECT_LT(edge, 0.0f);  // An edge has one large eigenvalue: det - k tr^2 < 0.
  EXPECT_EQ(flat, 0.0f);
}

// Every window size (7, the default, has a vector path; the others the scalar one) gives the
// reference's value at every position the detector's border allows, on random pixels.
TEST(HarrisResponseTest, SameAsTheReferenceForEveryWindow) {
  cv::RNG rng(11);
  cv::Mat image(40, 53, CV_8U);
  rng.fill(image, cv::RNG::UNIFORM, 0, 256);
  for (int block : {3, 5, 7, 9}) {
    const int border = block / 2 + 2;
    for (int y = border; y < image.rows - border; ++y) {
      for (int x = border; x < image.cols - border; ++x) {
        ASSERT_EQ(HarrisResponse(image, x, y, block, 0.04),
                  ReferenceHarris(image, x, y, block, 0.04))
            << "block " << block << " at " << x << "," << y;
      }
    }
  }
}

TEST(AdaptiveFastOptionsTest, Validate) {
  EXPECT_TRUE(AdaptiveFastOptions().Validate().ok());
  AdaptiveFastOptions options;
  options.arc_length = 17;
  EXPECT_FALSE(options.Validate().ok());
  options = AdaptiveFastOptions();
  options.border_px = 4;
  EXPECT_FALSE(options.Validate().ok());
  options = AdaptiveFastOptions();
  options.harris_block = 4;
  EXPECT_FALSE(options.Validate().ok());
}

}  // namespace
}  // namespace iamri
