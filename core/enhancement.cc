#include "core/enhancement.h"

#include <algorithm>
#include <array>
#include <cmath>
#include <cstdint>
#include <opencv2/imgproc.hpp>

#include "absl/strings/str_cat.h"
#include "core/cv_guard.h"

namespace iamri {
namespace {

constexpr int kGrayLevels = 256;
constexpr double kMaxGray = 255.0;  // s_max of eq. (5).
// Radius of the neighbourhood averaged at each pattern sample (3 x 3 pixels).
constexpr int kSampleRadius = 1;
// Lines of the pattern: the two diagonals, the horizontal and the vertical centre line.
constexpr int kPatternLines = 4;

}  // namespace

absl::Status EnhancementOptions::Validate() const {
  if (!(dark_threshold >= 0.0 && dark_threshold <= bright_threshold &&
        bright_threshold <= kMaxGray)) {
    return absl::InvalidArgumentError(
        absl::StrCat("enhancement thresholds must satisfy 0 <= dark_threshold (", dark_threshold,
                     ") <= bright_threshold (", bright_threshold, ") <= 255"));
  }
  if (samples_per_line < 2) {
    return absl::InvalidArgumentError(
        absl::StrCat("enhancement.samples_per_line must be >= 2, got ", samples_per_line));
  }
  if (!(clahe_clip_limit > 0.0)) {
    return absl::InvalidArgumentError(
        absl::StrCat("enhancement.clahe_clip_limit must be > 0, got ", clahe_clip_limit));
  }
  if (clahe_tiles < 1) {
    return absl::InvalidArgumentError(
        absl::StrCat("enhancement.clahe_tiles must be >= 1, got ", clahe_tiles));
  }
  if (max_sparse_corners < 0) {
    return absl::InvalidArgumentError(absl::StrCat(
        "enhancement.max_sparse_corners must be >= 0, got ", max_sparse_corners));
  }
  if (min_node_side_px < 2 * kSampleRadius + 1) {
    return absl::InvalidArgumentError(
        absl::StrCat("enhancement.min_node_side_px must be >= 3, got ", min_node_side_px));
  }
  return absl::OkStatus();
}

std::vector<cv::Point> BrightnessSamplePoints(const cv::Rect& node, int samples_per_line) {
  std::vector<cv::Point> points;
  points.reserve(static_cast<size_t>(kPatternLines) * samples_per_line);
  // Samples stay kSampleRadius inside the node so that their 3x3 neighbourhood does too.
  const double x0 = node.x + kSampleRadius;
  const double y0 = node.y + kSampleRadius;
  const double x1 = node.x + node.width - 1 - kSampleRadius;
  const double y1 = node.y + node.height - 1 - kSampleRadius;
  const double cx = (x0 + x1) / 2.0;
  const double cy = (y0 + y1) / 2.0;
  for (int i = 0; i < samples_per_line; ++i) {
    const double t = static_cast<double>(i) / (samples_per_line - 1);
    const double x = x0 + t * (x1 - x0);
    const double y = y0 + t * (y1 - y0);
    points.emplace_back(static_cast<int>(std::lround(x)), static_cast<int>(std::lround(y)));
    points.emplace_back(static_cast<int>(std::lround(x)),
                        static_cast<int>(std::lround(y1 - t * (y1 - y0))));
    points.emplace_back(static_cast<int>(std::lround(x)), static_cast<int>(std::lround(cy)));
    points.emplace_back(static_cast<int>(std::lround(cx)), static_cast<int>(std::lround(y)));
  }
  return points;
}

double NodeAverageBrightness(const cv::Mat& image, const cv::Rect& node, int samples_per_line) {
  const std::vector<cv::Point> points = BrightnessSamplePoints(node, samples_per_line);
  double total = 0.0;
  const cv::Rect bounds(0, 0, image.cols, image.rows);
  int used = 0;
  for (const cv::Point& p : points) {
    const cv::Rect window = cv::Rect(p.x - kSampleRadius, p.y - kSampleRadius,
                                     2 * kSampleRadius + 1, 2 * kSampleRadius + 1) &
                            bounds;
    if (window.area() == 0) continue;
    // \overline{I_j}: the sample's 3x3 mean (as cv::mean computes it: the exact sum times
    // 1 / n, bit for bit; summed here directly, without cv::mean's per-call set-up).
    int sum = 0;
    for (int y = window.y; y < window.y + window.height; ++y) {
      const uint8_t* row = image.ptr<uint8_t>(y);
      for (int x = window.x; x < window.x + window.width; ++x) sum += row[x];
    }
    total += sum * (1.0 / window.area());
    ++used;
  }
  return used > 0 ? total / used : 0.0;
}

NodeBrightness ClassifyBrightness(double average, const EnhancementOptions& options) {
  if (average > options.bright_threshold) return NodeBrightness::kBright;
  if (average < options.dark_threshold) return NodeBrightness::kDark;
  return NodeBrightness::kNormal;
}

std::vector<unsigned char> AdaptiveGammaTable(const cv::Mat& patch) {
  // Integer counts, in kTables interleaved tables so that a run of equal pixels does not wait
  // on its own stores (a patch of a bright node is mostly one level); exact, so P(s) is the
  // same as from counting in doubles.
  constexpr int kTables = 4;
  std::array<std::array<uint32_t, kGrayLevels>, kTables> counts{};
  for (int y = 0; y < patch.rows; ++y) {
    const uint8_t* row = patch.ptr<uint8_t>(y);
    int x = 0;
    for (; x + kTables <= patch.cols; x += kTables) {
      for (int k = 0; k < kTables; ++k) ++counts[k][row[x + k]];
    }
    for (; x < patch.cols; ++x) ++counts[0][row[x]];
  }
  std::vector<double> histogram(kGrayLevels, 0.0);
  for (int s = 0; s < kGrayLevels; ++s) {
    uint32_t count = 0;
    for (int k = 0; k < kTables; ++k) count += counts[k][s];
    histogram[s] = static_cast<double>(count);
  }
  const double total = static_cast<double>(patch.total());
  std::vector<unsigned char> table(kGrayLevels);
  for (int s = 0; s < kGrayLevels; ++s) table[s] = static_cast<unsigned char>(s);
  if (total == 0.0) return table;
  for (double& p : histogram) p /= total;  // P(s), eq. (9).
  const auto [min_it, max_it] = std::minmax_element(histogram.begin(), histogram.end());
  const double p_min = *min_it;
  const double p_max = *max_it;
  if (p_max <= p_min) return table;
  std::vector<double> weighted(kGrayLevels);
  double weighted_total = 0.0;  // D of eq. (8).
  for (int s = 0; s < kGrayLevels; ++s) {
    weighted[s] = (histogram[s] - p_min) / (p_max - p_min);  // P_w(s), eq. (7).
    weighted_total += weighted[s];
  }
  double cumulative = 0.0;
  for (int s = 0; s < kGrayLevels; ++s) {
    cumulative += weighted[s];
    const double gamma = 1.0 - cumulative / weighted_total;  // eq. (6), cumulative reading.
    const double corrected = kMaxGray * std::pow(s / kMaxGray, gamma);  // eq. (5).
    table[s] = cv::saturate_cast<unsigned char>(std::lround(corrected));
  }
  return table;
}

cv::Mat DarkenBrightPatch(const cv::Mat& patch) {
  // G raises every value (gamma <= 1 on [0, 1]); a bright node must get darker (§2.2), so the
  // curve runs on the inverted patch, whose dark end is the node's bright end, and the result
  // is inverted back: bright values come down, their detail spread over more gray levels.
  cv::Mat inverted;
  cv::bitwise_not(patch, inverted);
  const std::vector<unsigned char> table = AdaptiveGammaTable(inverted);
  cv::Mat corrected;
  cv::LUT(inverted, cv::Mat(1, kGrayLevels, CV_8U, const_cast<unsigned char*>(table.data())),
          corrected);
  cv::Mat result;
  cv::bitwise_not(corrected, result);
  return result;
}

cv::Mat EnhanceDarkPatch(const cv::Mat& patch, const EnhancementOptions& options) {
  cv::Ptr<cv::CLAHE> clahe =
      cv::createCLAHE(options.clahe_clip_limit, cv::Size(options.clahe_tiles, options.clahe_tiles));
  cv::Mat result;
  clahe->apply(patch, result);
  return result;
}

absl::StatusOr<cv::Mat> EnhanceNode(const cv::Mat& image, const cv::Rect& node, int margin,
                                    const EnhancementOptions& options, NodeBrightness* brightness,
                                    cv::Rect* enhanced_region) {
  if (image.empty() || image.type() != CV_8UC1) {
    return absl::InvalidArgumentError("enhancement needs a non-empty 8-bit single-channel image");
  }
  const cv::Rect bounds(0, 0, image.cols, image.rows);
  const cv::Rect clipped = node & bounds;
  *brightness = NodeBrightness::kNormal;
  *enhanced_region = cv::Rect();
  if (clipped.width < options.min_node_side_px || clipped.height < options.min_node_side_px) {
    return cv::Mat();
  }
  return internal::GuardOpenCv("enhancement", [&]() -> absl::StatusOr<cv::Mat> {
    *brightness = ClassifyBrightness(
        NodeAverageBrightness(image, clipped, options.samples_per_line), options);
    if (*brightness == NodeBrightness::kNormal) return cv::Mat();
    const cv::Rect grown = cv::Rect(clipped.x - margin, clipped.y - margin,
                                    clipped.width + 2 * margin, clipped.height + 2 * margin) &
                           bounds;
    *enhanced_region = grown;
    return *brightness == NodeBrightness::kBright ? DarkenBrightPatch(image(grown))
                                                  : EnhanceDarkPatch(image(grown), options);
  });
}

}  // namespace iamri
