#include "bench/metrics.h"

#include <algorithm>
#include <cmath>
#include <limits>
#include <numeric>
#include <tuple>
#include <unordered_map>
#include <unordered_set>

#include "core/outline.h"

namespace iamri::bench {
namespace {

// A projective depth (third homogeneous coordinate) below this, relative to the largest entry
// of H, is treated as the line at infinity.
constexpr double kMinProjectiveDepth = 1e-12;

// The uniformity factor of eq. (13) as printed.
constexpr double kUniformityFactor = 101.0;

double Ratio(double numerator, double denominator) {
  return denominator > 0.0 ? numerator / denominator : 0.0;
}

double Harmonic(double a, double b) { return a + b > 0.0 ? 2.0 * a * b / (a + b) : 0.0; }

// One key for the integer cell address (cx, cy); addresses of any realistic image fit 32 bits.
int64_t PackCell(int64_t cx, int64_t cy) {
  constexpr uint64_t kLow32 = 0xffffffffULL;
  return static_cast<int64_t>((static_cast<uint64_t>(cx) << 32) ^
                              (static_cast<uint64_t>(cy) & kLow32));
}

int64_t CellIndex(double coordinate, double side) {
  return static_cast<int64_t>(std::floor(coordinate / side));
}

// Key of the square cell of side `side` holding (x, y).
int64_t CellKey(double x, double y, double side) {
  return PackCell(CellIndex(x, side), CellIndex(y, side));
}

}  // namespace

Uniformity ComputeUniformity(absl::Span<const cv::Point2f> points, cv::Size image_size,
                             const UniformityOptions& options) {
  Uniformity result;
  const double w = image_size.width;
  const double h = image_size.height;
  const double cw = w * options.center_side_fraction;
  const double ch = h * options.center_side_fraction;
  const double cx0 = (w - cw) / 2.0;
  const double cy0 = (h - ch) / 2.0;
  const int g = std::max(1, options.grid_cells);
  std::vector<int> grid(static_cast<size_t>(g) * g, 0);
  for (const cv::Point2f& p : points) {
    const double x = p.x;
    const double y = p.y;
    if (!InsideImage(cv::Point2d(x, y), image_size)) continue;
    ++result.points;
    ++result.bins[x < w / 2.0 ? kLeft : kRight];
    ++result.bins[y < h / 2.0 ? kTop : kBottom];
    // Main diagonal y = x h / w: above it means y w < x h.
    ++result.bins[y * w < x * h ? kAboveMainDiagonal : kBelowMainDiagonal];
    // Anti-diagonal y = h - x h / w: above it means x h + y w < w h.
    ++result.bins[x * h + y * w < w * h ? kAboveAntiDiagonal : kBelowAntiDiagonal];
    const bool center = x >= cx0 && x < cx0 + cw && y >= cy0 && y < cy0 + ch;
    ++result.bins[center ? kCenter : kPeriphery];
    const int gx = std::min(g - 1, static_cast<int>(x / w * g));
    const int gy = std::min(g - 1, static_cast<int>(y / h * g));
    ++grid[static_cast<size_t>(gy) * g + gx];
  }
  const double mean = std::accumulate(result.bins.begin(), result.bins.end(), 0.0) /
                      static_cast<double>(kNumUniformityBins);
  double sum_sq = 0.0;
  for (int count : result.bins) sum_sq += (count - mean) * (count - mean);
  result.variance = sum_sq / kNumUniformityBins;
  result.u = result.variance > 0.0 ? kUniformityFactor * std::log10(result.variance)
                                   : -std::numeric_limits<double>::infinity();
  if (result.points == 0) {
    result.grid_cv = std::numeric_limits<double>::quiet_NaN();
  } else {
    const double grid_mean = static_cast<double>(result.points) / grid.size();
    double grid_sq = 0.0;
    for (int count : grid) grid_sq += (count - grid_mean) * (count - grid_mean);
    result.grid_cv = std::sqrt(grid_sq / grid.size()) / grid_mean;
  }
  return result;
}

std::optional<cv::Point2d> MapPoint(const cv::Matx33d& homography, const cv::Point2d& point) {
  const cv::Vec3d v = homography * cv::Vec3d(point.x, point.y, 1.0);
  double scale = 0.0;
  for (int i = 0; i < 9; ++i) scale = std::max(scale, std::abs(homography.val[i]));
  if (!(v[2] > kMinProjectiveDepth * scale)) return std::nullopt;
  return cv::Point2d(v[0] / v[2], v[1] / v[2]);
}

bool InsideImage(const cv::Point2d& point, cv::Size size) {
  return point.x >= 0.0 && point.y >= 0.0 && point.x < size.width && point.y < size.height;
}

DetectionScore EvaluateDetection(absl::Span<const cv::Point2f> keypoints_a, cv::Size size_a,
                                 absl::Span<const cv::Point2f> keypoints_b, cv::Size size_b,
                                 const cv::Matx33d& homography_ab,
                                 const DetectionOptions& options) {
  DetectionScore score;
  const double tol = options.tolerance_px;
  const cv::Matx33d inverse = homography_ab.inv();
  auto in_overlap = [&](const cv::Point2d& b_point) {
    if (!InsideImage(b_point, size_b)) return false;
    const std::optional<cv::Point2d> a_point = MapPoint(inverse, b_point);
    return a_point.has_value() && InsideImage(*a_point, size_a);
  };

  // Visible A keypoints, mapped into B.
  std::vector<cv::Point2d> mapped;
  for (const cv::Point2f& p : keypoints_a) {
    const std::optional<cv::Point2d> q = MapPoint(homography_ab, p);
    if (q.has_value() && InsideImage(*q, size_b)) mapped.push_back(*q);
  }
  // B keypoints, and a hash grid of them with cells of the tolerance.
  std::vector<cv::Point2d> b_points;
  std::vector<bool> b_in_overlap;
  std::unordered_map<int64_t, std::vector<int>> b_grid;
  for (const cv::Point2f& p : keypoints_b) {
    const cv::Point2d q(p.x, p.y);
    b_grid[CellKey(q.x, q.y, tol)].push_back(static_cast<int>(b_points.size()));
    b_points.push_back(q);
    b_in_overlap.push_back(in_overlap(q));
  }
  // Candidate pairs within the tolerance, closest first, then greedy one-to-one assignment.
  std::vector<std::tuple<double, int, int>> pairs;
  for (int i = 0; i < static_cast<int>(mapped.size()); ++i) {
    const cv::Point2d& q = mapped[i];
    const int64_t cx = CellIndex(q.x, tol);
    const int64_t cy = CellIndex(q.y, tol);
    for (int64_t dy = -1; dy <= 1; ++dy) {
      for (int64_t dx = -1; dx <= 1; ++dx) {
        const auto it = b_grid.find(PackCell(cx + dx, cy + dy));
        if (it == b_grid.end()) continue;
        for (int j : it->second) {
          const double d = cv::norm(q - b_points[j]);
          if (d <= tol) pairs.emplace_back(d, i, j);
        }
      }
    }
  }
  std::sort(pairs.begin(), pairs.end());
  std::vector<bool> a_used(mapped.size(), false);
  std::vector<bool> b_used(b_points.size(), false);
  for (const auto& [d, i, j] : pairs) {
    if (a_used[i] || b_used[j]) continue;
    a_used[i] = true;
    b_used[j] = true;
    ++score.tp;
  }
  score.fp = static_cast<int64_t>(mapped.size()) - score.tp;
  for (size_t j = 0; j < b_points.size(); ++j) {
    if (!b_used[j] && b_in_overlap[j]) ++score.fn;
  }
  // TN sites.
  const double side = options.site_side_px;
  std::unordered_set<int64_t> occupied;
  for (const cv::Point2d& q : mapped) occupied.insert(CellKey(q.x, q.y, side));
  for (const cv::Point2d& q : b_points) occupied.insert(CellKey(q.x, q.y, side));
  const int sites_x = static_cast<int>(std::ceil(size_b.width / side));
  const int sites_y = static_cast<int>(std::ceil(size_b.height / side));
  for (int sy = 0; sy < sites_y; ++sy) {
    for (int sx = 0; sx < sites_x; ++sx) {
      const cv::Point2d centre((sx + 0.5) * side, (sy + 0.5) * side);
      if (!in_overlap(centre)) continue;
      if (occupied.count(CellKey(centre.x, centre.y, side)) == 0) ++score.tn;
    }
  }
  FinishDetectionScore(&score);
  return score;
}

void FinishDetectionScore(DetectionScore* score) {
  const double tp = static_cast<double>(score->tp);
  score->precision = Ratio(tp, tp + score->fp);
  score->recall = Ratio(tp, tp + score->fn);
  score->accuracy =
      Ratio(tp + score->tn, tp + score->fp + score->fn + static_cast<double>(score->tn));
  score->f1 = Harmonic(score->precision, score->recall);
}

bool IsCorrectMatch(const cv::Point2f& template_pt, const cv::Point2f& frame_pt,
                    const cv::Matx33d& homography, double tolerance_px) {
  const std::optional<cv::Point2d> q = MapPoint(homography, template_pt);
  return q.has_value() && cv::norm(*q - cv::Point2d(frame_pt.x, frame_pt.y)) < tolerance_px;
}

MatchingScore EvaluateMatching(absl::Span<const cv::Point2f> template_pts,
                               absl::Span<const cv::Point2f> frame_pts, absl::Span<const int> kept,
                               const cv::Matx33d& homography, const MatchScoreOptions& options) {
  MatchingScore score;
  const size_t n = std::min(template_pts.size(), frame_pts.size());
  std::vector<bool> correct(n, false);
  for (size_t i = 0; i < n; ++i) {
    correct[i] = IsCorrectMatch(template_pts[i], frame_pts[i], homography, options.tolerance_px);
    if (correct[i]) ++score.correct_putative;
  }
  score.putative = static_cast<int64_t>(n);
  std::vector<bool> seen(n, false);
  for (int index : kept) {
    if (index < 0 || static_cast<size_t>(index) >= n || seen[index]) continue;
    seen[index] = true;
    ++score.kept;
    if (correct[index]) ++score.correct_kept;
  }
  FinishMatchingScore(&score);
  return score;
}

void FinishMatchingScore(MatchingScore* score) {
  score->precision = Ratio(static_cast<double>(score->correct_kept), score->kept);
  score->recall = Ratio(static_cast<double>(score->correct_kept), score->correct_putative);
  score->f = Harmonic(score->precision, score->recall);
}

LocalizationError EvaluateLocalization(absl::Span<const cv::Point2d> true_outline,
                                       absl::Span<const cv::Point2d> found_outline) {
  LocalizationError error;
  error.center_px = cv::norm(PolygonCentroid(true_outline) - PolygonCentroid(found_outline));
  const size_t n = std::min(true_outline.size(), found_outline.size());
  double sum = 0.0;
  for (size_t i = 0; i < n; ++i) sum += cv::norm(true_outline[i] - found_outline[i]);
  error.mean_corner_px = n > 0 ? sum / n : 0.0;
  return error;
}

double RotationErrorDeg(const cv::Matx33d& estimated, const cv::Matx33d& truth) {
  // atan2 of the sine (from the skew-symmetric part) and the cosine (from the trace): exact at
  // small angles, where acos of the trace alone loses half the digits.
  const cv::Matx33d d = estimated.t() * truth;
  const cv::Vec3d skew(d(2, 1) - d(1, 2), d(0, 2) - d(2, 0), d(1, 0) - d(0, 1));
  const double sine = 0.5 * cv::norm(skew);
  const double cosine = 0.5 * (cv::trace(d) - 1.0);
  return std::atan2(sine, cosine) * 180.0 / CV_PI;
}

double TranslationErrorPercent(const cv::Vec3d& estimated, const cv::Vec3d& truth) {
  return 100.0 * cv::norm(estimated - truth) / cv::norm(truth);
}

}  // namespace iamri::bench
