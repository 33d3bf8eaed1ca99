#include "core/robust_homography.h"

#include <Eigen/Dense>
#include <algorithm>
#include <array>
#include <cmath>
#include <limits>
#include <map>
#include <numeric>
#include <opencv2/calib3d.hpp>
#include <random>

#include "absl/strings/str_cat.h"
#include "core/cv_guard.h"
#include "core/outline.h"

namespace iamri {
namespace {

constexpr int kMinimalSample = 4;
constexpr double kFullTurnDegrees = 360.0;
constexpr double kDegreesToRadians = 3.14159265358979323846 / 180.0;
// Sample points closer than this (px) or triangles smaller than this (px^2) are degenerate.
constexpr double kMinSampleSpread = 1.0;
constexpr double kMinTriangleArea = 2.0;
// |h33| below this cannot be normalised to 1.
constexpr double kMinH33 = 1e-12;
// Smallest determinant of the normalised H: below it the map is near-singular.
constexpr double kMinDeterminant = 1e-8;
// The first RANSAC sample is drawn from this many best-distance correspondences, growing
// linearly to the whole filtered set at the last iteration (progressive sampling).
constexpr int kInitialSamplePool = 12;
// Threshold multipliers of the local optimisation of each new best RANSAC model.
constexpr double kLocalOptimisationScales[] = {2.0, 1.5, 1.0, 1.0};
// Sample draws attempted per iteration before giving up on a non-degenerate sample.
constexpr int kSampleAttempts = 50;

double ReprojectionError2(const cv::Matx33d& h, const Correspondence& c) {
  const cv::Vec3d q = h * cv::Vec3d(c.template_pt.x, c.template_pt.y, 1.0);
  if (q[2] <= 0.0) return std::numeric_limits<double>::infinity();
  const double dx = q[0] / q[2] - c.frame_pt.x;
  const double dy = q[1] / q[2] - c.frame_pt.y;
  return dx * dx + dy * dy;
}

// Hartley normalisation: translate to the centroid, scale to mean distance sqrt(2).
Eigen::Matrix3d NormalisingTransform(absl::Span<const cv::Point2d> points) {
  double mx = 0.0;
  double my = 0.0;
  for (const cv::Point2d& p : points) {
    mx += p.x;
    my += p.y;
  }
  mx /= static_cast<double>(points.size());
  my /= static_cast<double>(points.size());
  double mean_distance = 0.0;
  for (const cv::Point2d& p : points) mean_distance += std::hypot(p.x - mx, p.y - my);
  mean_distance /= static_cast<double>(points.size());
  const double s = mean_distance > 0.0 ? std::sqrt(2.0) / mean_distance : 1.0;
  Eigen::Matrix3d t;
  t << s, 0.0, -s * mx, 0.0, s, -s * my, 0.0, 0.0, 1.0;
  return t;
}

bool SampleIsDegenerate(const std::array<cv::Point2d, kMinimalSample>& points) {
  for (int a = 0; a < kMinimalSample; ++a) {
    for (int b = a + 1; b < kMinimalSample; ++b) {
      if (std::hypot(points[a].x - points[b].x, points[a].y - points[b].y) < kMinSampleSpread) {
        return true;
      }
      for (int c = b + 1; c < kMinimalSample; ++c) {
        const double area = std::abs((points[b].x - points[a].x) * (points[c].y - points[a].y) -
                                     (points[b].y - points[a].y) * (points[c].x - points[a].x)) /
                            2.0;
        if (area < kMinTriangleArea) return true;
      }
    }
  }
  return false;
}

// MSAC cost of a model on `indices`: squared reprojection errors truncated at threshold2.
double MsacCost(const cv::Matx33d& h, absl::Span<const Correspondence> correspondences,
                absl::Span<const int> indices, double threshold2) {
  double cost = 0.0;
  for (int i : indices) cost += std::min(ReprojectionError2(h, correspondences[i]), threshold2);
  return cost;
}

std::vector<int> Inliers(const cv::Matx33d& h, absl::Span<const Correspondence> correspondences,
                         double threshold2) {
  std::vector<int> inliers;
  for (int i = 0; i < static_cast<int>(correspondences.size()); ++i) {
    if (ReprojectionError2(h, correspondences[i]) < threshold2) inliers.push_back(i);
  }
  return inliers;
}

// Least-squares refit on `inliers` with Levenberg-Marquardt refinement of the reprojection
// error (cv::findHomography, method 0).
bool Refit(absl::Span<const Correspondence> correspondences, const std::vector<int>& inliers,
           cv::Matx33d* h) {
  if (static_cast<int>(inliers.size()) < kMinimalSample) return false;
  std::vector<cv::Point2f> from;
  std::vector<cv::Point2f> to;
  from.reserve(inliers.size());
  to.reserve(inliers.size());
  for (int i : inliers) {
    from.push_back(correspondences[i].template_pt);
    to.push_back(correspondences[i].frame_pt);
  }
  const cv::Mat fitted = cv::findHomography(from, to, 0);
  if (fitted.empty()) return false;
  cv::Matx33d candidate;
  fitted.convertTo(cv::Mat(3, 3, CV_64F, candidate.val), CV_64F);
  if (std::abs(candidate(2, 2)) < kMinH33) return false;
  *h = candidate * (1.0 / candidate(2, 2));
  return true;
}

// Orders `indices` for progressive sampling. Each correspondence, with the dominant rotation
// and its own scale, implies a similarity template -> frame; the one most others agree with
// (within `tolerance_fraction` of the predicted outline diagonal) seeds an affine fit by least
// squares on its supporters, and the correspondences are ordered by their residual under that
// affine map, best first.
std::vector<int> OrderByLocalAgreement(absl::Span<const Correspondence> correspondences,
                                       const std::vector<int>& indices, double rotation_degrees,
                                       double template_diagonal, double tolerance_fraction) {
  const int n = static_cast<int>(indices.size());
  if (n < kMinimalSample) return indices;
  const int best_seed = BestSimilaritySeed(correspondences, indices, rotation_degrees,
                                           template_diagonal, tolerance_fraction)
                            .first;
  const Correspondence& seed = correspondences[indices[best_seed]];
  const SeedSimilarity similarity(seed, rotation_degrees);
  const double seed_scale = CorrespondenceScale(seed);
  const double tolerance = tolerance_fraction * seed_scale * template_diagonal;
  // Least-squares affine map on the seed's supporters: [x' y']^T = A [x y 1]^T.
  Eigen::Matrix3d normal = Eigen::Matrix3d::Zero();
  Eigen::Vector3d rhs_x = Eigen::Vector3d::Zero();
  Eigen::Vector3d rhs_y = Eigen::Vector3d::Zero();
  int supporters = 0;
  for (int b = 0; b < n; ++b) {
    const Correspondence& m = correspondences[indices[b]];
    if (similarity.Residual(m) >= tolerance) continue;
    const Eigen::Vector3d p(m.template_pt.x, m.template_pt.y, 1.0);
    normal += p * p.transpose();
    rhs_x += p * m.frame_pt.x;
    rhs_y += p * m.frame_pt.y;
    ++supporters;
  }
  std::vector<double> residual(n);
  const Eigen::FullPivLU<Eigen::Matrix3d> lu(normal);
  if (supporters >= kMinimalSample && lu.isInvertible()) {
    const Eigen::Vector3d ax = lu.solve(rhs_x);
    const Eigen::Vector3d ay = lu.solve(rhs_y);
    for (int b = 0; b < n; ++b) {
      const Correspondence& m = correspondences[indices[b]];
      const Eigen::Vector3d p(m.template_pt.x, m.template_pt.y, 1.0);
      residual[b] = std::hypot(ax.dot(p) - m.frame_pt.x, ay.dot(p) - m.frame_pt.y);
    }
  } else {
    for (int b = 0; b < n; ++b)
      residual[b] = similarity.Residual(correspondences[indices[b]]);
  }
  std::vector<int> order(n);
  std::iota(order.begin(), order.end(), 0);
  std::stable_sort(order.begin(), order.end(),
                   [&residual](int a, int b) { return residual[a] < residual[b]; });
  std::vector<int> ordered;
  ordered.reserve(n);
  for (int b : order) ordered.push_back(indices[b]);
  return ordered;
}

}  // namespace

absl::Status RobustHomographyOptions::Validate() const {
  if (direction_bins < 3) {
    return absl::InvalidArgumentError(
        absl::StrCat("ransac.direction_bins must be >= 3, got ", direction_bins));
  }
  if (!(vote_bin_fraction > 0.0)) {
    return absl::InvalidArgumentError(
        absl::StrCat("ransac.vote_bin_fraction must be > 0, got ", vote_bin_fraction));
  }
  if (!(agreement_tolerance_fraction > 0.0)) {
    return absl::InvalidArgumentError(absl::StrCat(
        "ransac.agreement_tolerance_fraction must be > 0, got ", agreement_tolerance_fraction));
  }
  if (!(min_vote_bin_px > 0.0)) {
    return absl::InvalidArgumentError(
        absl::StrCat("ransac.min_vote_bin_px must be > 0, got ", min_vote_bin_px));
  }
  if (max_iterations < 1) {
    return absl::InvalidArgumentError(
        absl::StrCat("ransac.max_iterations must be >= 1, got ", max_iterations));
  }
  if (!(inlier_threshold_px > 0.0)) {
    return absl::InvalidArgumentError(
        absl::StrCat("ransac.inlier_threshold_px must be > 0, got ", inlier_threshold_px));
  }
  if (refine_rounds < 0) {
    return absl::InvalidArgumentError(
        absl::StrCat("ransac.refine_rounds must be >= 0, got ", refine_rounds));
  }
  if (min_inliers < kMinimalSample) {
    return absl::InvalidArgumentError(
        absl::StrCat("ransac.min_inliers must be >= 4, got ", min_inliers));
  }
  if (!(min_area_px2 >= 0.0)) {
    return absl::InvalidArgumentError(
        absl::StrCat("ransac.min_area_px2 must be >= 0, got ", min_area_px2));
  }
  if (!(max_side_scale > 1.0)) {
    return absl::InvalidArgumentError(
        absl::StrCat("ransac.max_side_scale must be > 1, got ", max_side_scale));
  }
  return absl::OkStatus();
}

std::vector<Correspondence> MakeCorrespondences(const std::vector<cv::KeyPoint>& template_keypoints,
                                                const std::vector<cv::KeyPoint>& frame_keypoints,
                                                absl::Span<const Match> matches) {
  std::vector<Correspondence> correspondences;
  correspondences.reserve(matches.size());
  for (const Match& m : matches) {
    const cv::KeyPoint& a = template_keypoints[m.template_index];
    const cv::KeyPoint& b = frame_keypoints[m.frame_index];
    correspondences.push_back(
        Correspondence{a.pt, b.pt, a.angle, b.angle, m.distance, a.size, b.size});
  }
  return correspondences;
}

std::vector<int> DirectionFilter(absl::Span<const Correspondence> correspondences,
                                 absl::Span<const int> indices, int bins,
                                 double* dominant_degrees) {
  std::vector<int> histogram(bins, 0);
  std::vector<int> bin_of(indices.size());
  std::vector<double> rotation(indices.size());
  const double bin_width = kFullTurnDegrees / bins;
  for (size_t i = 0; i < indices.size(); ++i) {
    const Correspondence& c = correspondences[indices[i]];
    const double difference = CorrespondenceRotation(c);
    rotation[i] = difference;
    bin_of[i] = std::min(bins - 1, static_cast<int>(difference / bin_width));
    ++histogram[bin_of[i]];
  }
  const int peak =
      static_cast<int>(std::max_element(histogram.begin(), histogram.end()) - histogram.begin());
  std::vector<int> kept;
  double sum_cos = 0.0;
  double sum_sin = 0.0;
  for (size_t i = 0; i < indices.size(); ++i) {
    const int circular =
        std::min((bin_of[i] - peak + bins) % bins, (peak - bin_of[i] + bins) % bins);
    if (circular > 1) continue;
    kept.push_back(indices[i]);
    sum_cos += std::cos(rotation[i] * kDegreesToRadians);
    sum_sin += std::sin(rotation[i] * kDegreesToRadians);
  }
  if (dominant_degrees != nullptr) {
    *dominant_degrees = kept.empty() ? 0.0 : std::atan2(sum_sin, sum_cos) / kDegreesToRadians;
  }
  return kept;
}

SeedSimilarity::SeedSimilarity(const Correspondence& seed, double rotation_degrees)
    : seed_(seed),
      cos_(std::cos(rotation_degrees * kDegreesToRadians)),
      sin_(std::sin(rotation_degrees * kDegreesToRadians)),
      scale_(CorrespondenceScale(seed)) {}

double CorrespondenceRotation(const Correspondence& c) {
  double rotation = std::fmod(c.frame_angle - c.template_angle, kFullTurnDegrees);
  if (rotation < 0.0) rotation += kFullTurnDegrees;
  return rotation;
}

double CorrespondenceScale(const Correspondence& c) {
  return c.template_size > 0.0f ? c.frame_size / c.template_size : 1.0;
}

cv::Point2d PredictedReference(const Correspondence& c, double rotation_degrees,
                               const cv::Point2d& reference) {
  const double cs = std::cos(rotation_degrees * kDegreesToRadians);
  const double sn = std::sin(rotation_degrees * kDegreesToRadians);
  const double scale = CorrespondenceScale(c);
  const double dx = reference.x - c.template_pt.x;
  const double dy = reference.y - c.template_pt.y;
  return {c.frame_pt.x + scale * (cs * dx - sn * dy), c.frame_pt.y + scale * (sn * dx + cs * dy)};
}

std::pair<int, int> BestSimilaritySeed(absl::Span<const Correspondence> correspondences,
                                       absl::Span<const int> indices, double rotation_degrees,
                                       double template_diameter, double tolerance_fraction) {
  const int n = static_cast<int>(indices.size());
  std::pair<int, int> best{0, 0};
  for (int a = 0; a < n; ++a) {
    const Correspondence& seed = correspondences[indices[a]];
    const double tolerance = tolerance_fraction * CorrespondenceScale(seed) * template_diameter;
    const SeedSimilarity similarity(seed, rotation_degrees);
    int support = 0;
    for (int b = 0; b < n; ++b)
      support += similarity.Within(correspondences[indices[b]], tolerance);
    if (support > best.second) best = {a, support};
  }
  return best;
}

std::vector<int> SpatialFilter(absl::Span<const Correspondence> correspondences,
                               absl::Span<const int> indices, double rotation_degrees,
                               absl::Span<const cv::Point2d> outline, double bin_fraction,
                               double min_bin_px) {
  if (indices.empty() || outline.size() < 3) return {};
  const cv::Point2d reference = PolygonCentroid(outline);
  const double diagonal = PolygonDiameter(outline);
  // Predicted reference point per match and the median predicted object scale.
  std::vector<cv::Point2d> predicted(indices.size());
  std::vector<double> scales(indices.size());
  for (size_t i = 0; i < indices.size(); ++i) {
    const Correspondence& m = correspondences[indices[i]];
    predicted[i] = PredictedReference(m, rotation_degrees, reference);
    scales[i] = CorrespondenceScale(m);
  }
  std::nth_element(scales.begin(), scales.begin() + scales.size() / 2, scales.end());
  const double bin = std::max(min_bin_px, bin_fraction * diagonal * scales[scales.size() / 2]);
  // Sparse 2D histogram of the predictions; the peak is the bin whose 3 x 3 neighbourhood
  // holds the most votes.
  std::vector<std::pair<long long, long long>> bin_xy(indices.size());
  std::map<std::pair<long long, long long>, int> votes;
  for (size_t i = 0; i < indices.size(); ++i) {
    bin_xy[i] = {static_cast<long long>(std::floor(predicted[i].x / bin)),
                 static_cast<long long>(std::floor(predicted[i].y / bin))};
    ++votes[bin_xy[i]];
  }
  long long best_x = 0;
  long long best_y = 0;
  int best_votes = -1;
  for (const auto& [cell, count] : votes) {
    int total = 0;
    for (long long dy = -1; dy <= 1; ++dy) {
      for (long long dx = -1; dx <= 1; ++dx) {
        const auto it = votes.find({cell.first + dx, cell.second + dy});
        if (it != votes.end()) total += it->second;
      }
    }
    if (total > best_votes) {
      best_votes = total;
      best_x = cell.first;
      best_y = cell.second;
    }
  }
  std::vector<size_t> members;
  for (size_t i = 0; i < indices.size(); ++i) {
    if (std::abs(bin_xy[i].first - best_x) <= 1 && std::abs(bin_xy[i].second - best_y) <= 1) {
      members.push_back(i);
    }
  }
  // Closest agreement first: distance of each prediction to the members' coordinate-wise
  // median, which true matches crowd around.
  std::vector<double> xs;
  std::vector<double> ys;
  for (size_t i : members) {
    xs.push_back(predicted[i].x);
    ys.push_back(predicted[i].y);
  }
  std::nth_element(xs.begin(), xs.begin() + xs.size() / 2, xs.end());
  std::nth_element(ys.begin(), ys.begin() + ys.size() / 2, ys.end());
  const cv::Point2d center(xs[xs.size() / 2], ys[ys.size() / 2]);
  std::vector<double> distance(indices.size());
  for (size_t i : members) {
    distance[i] = std::hypot(predicted[i].x - center.x, predicted[i].y - center.y);
  }
  std::stable_sort(members.begin(), members.end(),
                   [&distance](size_t a, size_t b) { return distance[a] < distance[b]; });
  std::vector<int> kept;
  kept.reserve(members.size());
  for (size_t i : members) kept.push_back(indices[i]);
  return kept;
}

bool FitHomography(absl::Span<const cv::Point2d> from, absl::Span<const cv::Point2d> to,
                   cv::Matx33d* homography) {
  if (from.size() != to.size() || from.size() < kMinimalSample) return false;
  const Eigen::Matrix3d t_from = NormalisingTransform(from);
  const Eigen::Matrix3d t_to = NormalisingTransform(to);
  // Accumulate A^T A of the DLT system; its eigenvector of the smallest eigenvalue is h.
  Eigen::Matrix<double, 9, 9> ata = Eigen::Matrix<double, 9, 9>::Zero();
  for (size_t i = 0; i < from.size(); ++i) {
    const Eigen::Vector3d p = t_from * Eigen::Vector3d(from[i].x, from[i].y, 1.0);
    const Eigen::Vector3d q = t_to * Eigen::Vector3d(to[i].x, to[i].y, 1.0);
    Eigen::Matrix<double, 9, 1> row_x;
    Eigen::Matrix<double, 9, 1> row_y;
    row_x << -p.x(), -p.y(), -1.0, 0.0, 0.0, 0.0, q.x() * p.x(), q.x() * p.y(), q.x();
    row_y << 0.0, 0.0, 0.0, -p.x(), -p.y(), -1.0, q.y() * p.x(), q.y() * p.y(), q.y();
    ata += row_x * row_x.transpose() + row_y * row_y.transpose();
  }
  const Eigen::SelfAdjointEigenSolver<Eigen::Matrix<double, 9, 9>> solver(ata);
  if (solver.info() != Eigen::Success) return false;
  const Eigen::Matrix<double, 9, 1> h = solver.eigenvectors().col(0);
  Eigen::Matrix3d hn;
  hn << h(0), h(1), h(2), h(3), h(4), h(5), h(6), h(7), h(8);
  const Eigen::Matrix3d full = t_to.inverse() * hn * t_from;
  if (!full.allFinite() || std::abs(full(2, 2)) < kMinH33) return false;
  const Eigen::Matrix3d normalised = full / full(2, 2);
  for (int r = 0; r < 3; ++r) {
    for (int c = 0; c < 3; ++c) (*homography)(r, c) = normalised(r, c);
  }
  return true;
}

bool IsPlausibleHomography(const cv::Matx33d& homography, absl::Span<const cv::Point2d> outline,
                           double min_area_px2, double max_side_scale) {
  if (outline.size() < 3) return false;
  for (int i = 0; i < 9; ++i) {
    if (!std::isfinite(homography.val[i])) return false;
  }
  if (std::abs(cv::determinant(homography)) < kMinDeterminant) return false;
  for (const cv::Point2d& p : outline) {
    const double w = homography(2, 0) * p.x + homography(2, 1) * p.y + homography(2, 2);
    if (w <= 0.0) return false;
  }
  const std::vector<cv::Point2d> mapped = MapPoints(homography, outline);
  if (!IsConvexPolygon(mapped)) return false;
  if (std::abs(SignedArea(mapped)) < min_area_px2) return false;
  const size_t n = outline.size();
  double min_ratio = std::numeric_limits<double>::infinity();
  double max_ratio = 0.0;
  for (size_t i = 0; i < n; ++i) {
    const cv::Point2d a = outline[i] - outline[(i + 1) % n];
    const cv::Point2d b = mapped[i] - mapped[(i + 1) % n];
    const double original = std::hypot(a.x, a.y);
    if (original <= 0.0) return false;
    const double ratio = std::hypot(b.x, b.y) / original;
    min_ratio = std::min(min_ratio, ratio);
    max_ratio = std::max(max_ratio, ratio);
  }
  // Sides scaled too differently (one shrunk to a sliver while another grows) or too much
  // overall are not a view of a rigid planar module.
  return max_ratio <= max_side_scale && min_ratio >= 1.0 / max_side_scale &&
         max_ratio / min_ratio <= max_side_scale;
}

namespace {

// Local optimisation of a new best model (LO-RANSAC): refits `model` on its inliers among
// `filtered` under a threshold shrinking from kLocalOptimisationScales[0] x the inlier threshold
// to 1 x, while the MSAC cost (`cost`) falls and the model stays plausible.
void LocallyOptimise(absl::Span<const Correspondence> correspondences,
                     absl::Span<const int> filtered, absl::Span<const cv::Point2d> outline,
                     const RobustHomographyOptions& options, cv::Matx33d* model, double* cost) {
  const double threshold2 = options.inlier_threshold_px * options.inlier_threshold_px;
  for (double scale : kLocalOptimisationScales) {
    const double loose2 = threshold2 * scale * scale;
    std::vector<cv::Point2d> inlier_from;
    std::vector<cv::Point2d> inlier_to;
    for (int i : filtered) {
      if (ReprojectionError2(*model, correspondences[i]) < loose2) {
        inlier_from.emplace_back(correspondences[i].template_pt);
        inlier_to.emplace_back(correspondences[i].frame_pt);
      }
    }
    cv::Matx33d refined;
    if (!FitHomography(inlier_from, inlier_to, &refined) ||
        !IsPlausibleHomography(refined, outline, options.min_area_px2, options.max_side_scale)) {
      return;
    }
    const double refined_cost = MsacCost(refined, correspondences, filtered, threshold2);
    if (refined_cost >= *cost) return;
    *model = refined;
    *cost = refined_cost;
  }
}

// Re-scores every correspondence against `model` and refits on all its inliers, up to
// refine_rounds times, while the inliers do not shrink and the model stays plausible; returns
// the inliers of the final `model`.
std::vector<int> RefitOnAllInliers(absl::Span<const Correspondence> correspondences,
                                   absl::Span<const cv::Point2d> outline,
                                   const RobustHomographyOptions& options, cv::Matx33d* model) {
  const double threshold2 = options.inlier_threshold_px * options.inlier_threshold_px;
  std::vector<int> inliers = Inliers(*model, correspondences, threshold2);
  for (int round = 0; round < options.refine_rounds; ++round) {
    cv::Matx33d refined;
    if (!Refit(correspondences, inliers, &refined)) break;
    if (!IsPlausibleHomography(refined, outline, options.min_area_px2, options.max_side_scale)) {
      break;
    }
    std::vector<int> next = Inliers(refined, correspondences, threshold2);
    if (next.size() < inliers.size()) break;
    *model = refined;
    const bool stable = next == inliers;
    inliers = std::move(next);
    if (stable) break;
  }
  return inliers;
}

}  // namespace

absl::StatusOr<HomographyEstimate> EstimateHomography(
    absl::Span<const Correspondence> correspondences, absl::Span<const cv::Point2d> outline,
    const RobustHomographyOptions& options, RejectedFit* rejected) {
  RejectedFit ignored;
  RejectedFit& why = rejected != nullptr ? *rejected : ignored;
  if (outline.size() < 3) {
    return absl::InvalidArgumentError("homography: the outline needs at least 3 points");
  }
  return internal::GuardOpenCv("homography", [&]() -> absl::StatusOr<HomographyEstimate> {
    HomographyEstimate estimate;
    std::vector<int> all(correspondences.size());
    std::iota(all.begin(), all.end(), 0);
    double rotation = 0.0;
    const std::vector<int> directed =
        DirectionFilter(correspondences, all, options.direction_bins, &rotation);
    std::vector<int> filtered = SpatialFilter(correspondences, directed, rotation, outline,
                                              options.vote_bin_fraction, options.min_vote_bin_px);
    const int n = static_cast<int>(filtered.size());
    why.filtered = n;
    if (n < kMinimalSample) {
      return absl::NotFoundError(
          absl::StrCat("homography: only ", n, " correspondences survive the filters"));
    }
    filtered = OrderByLocalAgreement(correspondences, filtered, rotation, PolygonDiameter(outline),
                                     options.agreement_tolerance_fraction);

    std::mt19937_64 rng(options.seed);
    const double threshold2 = options.inlier_threshold_px * options.inlier_threshold_px;
    cv::Matx33d best;
    double best_cost = std::numeric_limits<double>::infinity();
    bool have_model = false;
    for (int iteration = 0; iteration < options.max_iterations; ++iteration) {
      const int pool = std::clamp(kInitialSamplePool + (n - kInitialSamplePool) * iteration /
                                                           std::max(1, options.max_iterations - 1),
                                  kMinimalSample, n);
      std::uniform_int_distribution<int> pick(0, pool - 1);
      std::array<int, kMinimalSample> sample{};
      std::array<cv::Point2d, kMinimalSample> from{};
      std::array<cv::Point2d, kMinimalSample> to{};
      bool found_sample = false;
      for (int attempt = 0; attempt < kSampleAttempts && !found_sample; ++attempt) {
        for (int s = 0; s < kMinimalSample; ++s) sample[s] = filtered[pick(rng)];
        for (int s = 0; s < kMinimalSample; ++s) {
          from[s] = correspondences[sample[s]].template_pt;
          to[s] = correspondences[sample[s]].frame_pt;
        }
        found_sample = !SampleIsDegenerate(from) && !SampleIsDegenerate(to);
      }
      if (!found_sample) continue;
      cv::Matx33d model;
      if (!FitHomography(from, to, &model)) continue;
      if (!IsPlausibleHomography(model, outline, options.min_area_px2, options.max_side_scale)) {
        continue;
      }
      double cost = MsacCost(model, correspondences, filtered, threshold2);
      if (cost >= best_cost) continue;
      LocallyOptimise(correspondences, filtered, outline, options, &model, &cost);
      best_cost = cost;
      best = model;
      have_model = true;
    }
    if (!have_model) {
      why.outline_implausible = true;
      return absl::NotFoundError("homography: no plausible model in the RANSAC iterations");
    }
    std::vector<int> inliers = RefitOnAllInliers(correspondences, outline, options, &best);
    why.homography = best;
    why.inliers = static_cast<int>(inliers.size());
    if (static_cast<int>(inliers.size()) < options.min_inliers) {
      return absl::NotFoundError(absl::StrCat("homography: ", inliers.size(),
                                              " inliers, fewer than the ", options.min_inliers,
                                              " required"));
    }
    if (!IsPlausibleHomography(best, outline, options.min_area_px2, options.max_side_scale)) {
      why.outline_implausible = true;
      return absl::NotFoundError("homography: the refined model is degenerate");
    }
    estimate.homography = best;
    estimate.inliers = std::move(inliers);
    return estimate;
  });
}

}  // namespace iamri
