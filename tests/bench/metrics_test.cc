#include "bench/metrics.h"

#include <gtest/gtest.h>

#include <cmath>
#include <vector>

namespace iamri::bench {
namespace {

constexpr double kEps = 1e-9;

// Points at the centres of an n x n grid of cells covering a side x side image.
std::vector<cv::Point2f> GridPoints(int n, float side) {
  std::vector<cv::Point2f> points;
  const float cell = side / n;
  for (int y = 0; y < n; ++y) {
    for (int x = 0; x < n; ++x) points.emplace_back((x + 0.5f) * cell, (y + 0.5f) * cell);
  }
  return points;
}

TEST(UniformityTest, HandComputedFourPoints) {
  // Four points at the centres of the quadrants of a 100 x 100 image.
  const std::vector<cv::Point2f> points = {{25, 25}, {75, 25}, {25, 75}, {75, 75}};
  const Uniformity u = ComputeUniformity(points, cv::Size(100, 100));
  // Halves: 2 / 2 each way. Main diagonal: only (75, 25) lies strictly above; (25, 25) and
  // (75, 75) are on it and go below. Anti-diagonal: only (25, 25) above. All four lie in the
  // centre square [14.6, 85.4)^2.
  const std::array<int, kNumUniformityBins> expected = {2, 2, 2, 2, 1, 3, 1, 3, 4, 0};
  EXPECT_EQ(u.bins, expected);
  EXPECT_EQ(u.points, 4);
  // Mean 2; squared deviations 0,0,0,0,1,1,1,1,4,4 sum to 12; V = 12 / 10.
  EXPECT_NEAR(u.variance, 1.2, kEps);
  EXPECT_NEAR(u.u, 101.0 * std::log10(1.2), kEps);
  // 4 x 4 grid: four cells with one point, twelve empty; mean 1/4, variance 3/16.
  EXPECT_NEAR(u.grid_cv, std::sqrt(3.0 / 16.0) / 0.25, kEps);
}

TEST(UniformityTest, UniformSetBeatsClusteredSet) {
  const std::vector<cv::Point2f> uniform = GridPoints(20, 400.0f);
  std::vector<cv::Point2f> clustered;
  for (const cv::Point2f& p : uniform) clustered.emplace_back(p.x / 4.0f, p.y / 4.0f);
  const Uniformity a = ComputeUniformity(uniform, cv::Size(400, 400));
  const Uniformity b = ComputeUniformity(clustered, cv::Size(400, 400));
  ASSERT_EQ(a.points, 400);
  ASSERT_EQ(b.points, 400);
  // The perfect grid splits every halving 200 / 200 and fills the 4 x 4 grid evenly.
  for (int bin = kLeft; bin <= kBottom; ++bin) EXPECT_EQ(a.bins[bin], 200);
  EXPECT_NEAR(a.grid_cv, 0.0, kEps);
  // All clustered points sit in the top-left 100 x 100 corner: one grid cell holds all.
  EXPECT_NEAR(b.grid_cv, std::sqrt(15.0), kEps);
  EXPECT_LT(a.u, b.u);
  EXPECT_LT(a.variance, b.variance);
}

TEST(UniformityTest, IgnoresOutsidePointsAndHandlesEmpty) {
  const std::vector<cv::Point2f> outside = {{-1, 5}, {5, -1}, {100, 5}, {5, 100}};
  const Uniformity u = ComputeUniformity(outside, cv::Size(100, 100));
  EXPECT_EQ(u.points, 0);
  EXPECT_EQ(u.variance, 0.0);
  EXPECT_TRUE(std::isinf(u.u) && u.u < 0);
  EXPECT_TRUE(std::isnan(u.grid_cv));
}

TEST(UniformityTest, EqualAreaCentreSplitsUniformSetEvenly) {
  // With the default 1/sqrt(2) centre, a fine uniform grid has about half its points inside.
  const Uniformity u = ComputeUniformity(GridPoints(100, 1000.0f), cv::Size(1000, 1000));
  EXPECT_NEAR(u.bins[kCenter], u.bins[kPeriphery], 0.02 * u.points);
}

TEST(MapPointTest, BehindTheCameraIsRejected) {
  // w = 1 - x: points with x >= 1 map to or behind the line at infinity.
  const cv::Matx33d h(1, 0, 0, 0, 1, 0, -1, 0, 1);
  EXPECT_FALSE(MapPoint(h, cv::Point2d(2, 0)).has_value());
  const std::optional<cv::Point2d> q = MapPoint(h, cv::Point2d(0.5, 1));
  ASSERT_TRUE(q.has_value());
  EXPECT_NEAR(q->x, 1.0, kEps);
  EXPECT_NEAR(q->y, 2.0, kEps);
}

TEST(DetectionTest, HandComputedTranslation) {
  // B is A shifted 10 px to the right.
  const cv::Matx33d h(1, 0, 10, 0, 1, 0, 0, 0, 1);
  const std::vector<cv::Point2f> a = {
      {20, 20},  // -> (30, 20); B has (31, 20): TP.
      {50, 50},  // -> (60, 50); nothing near: FP.
      {95, 50},  // -> (105, 50), outside B: not visible, not counted.
  };
  const std::vector<cv::Point2f> b = {
      {31, 20},  // Paired with A's first point.
      {5, 50},   // Its preimage (-5, 50) is outside A: not in the overlap, not counted.
      {70, 70},  // In the overlap, unpaired: FN.
  };
  const DetectionScore s = EvaluateDetection(a, cv::Size(100, 100), b, cv::Size(100, 100), h);
  EXPECT_EQ(s.tp, 1);
  EXPECT_EQ(s.fp, 1);
  EXPECT_EQ(s.fn, 1);
  // 6-px sites of B: 17 x 17; centres with x >= 10 (15 columns) are in the overlap, 255 sites;
  // three of them hold a keypoint: (30, 20)/(31, 20), (60, 50) and (70, 70).
  EXPECT_EQ(s.tn, 252);
  EXPECT_NEAR(s.precision, 0.5, kEps);
  EXPECT_NEAR(s.recall, 0.5, kEps);
  EXPECT_NEAR(s.f1, 0.5, kEps);
  EXPECT_NEAR(s.accuracy, 253.0 / 255.0, kEps);
}

TEST(DetectionTest, PairsAreOneToOneAndWithinTolerance) {
  const cv::Matx33d identity = cv::Matx33d::eye();
  // Two A points within 3 px of the single B point: only the closer one is a TP.
  const std::vector<cv::Point2f> a = {{50, 50}, {52, 50}, {80, 80}};
  const std::vector<cv::Point2f> b = {{51.5f, 50}, {83.5f, 80}};  // (80, 80) is 3.5 px away.
  const DetectionScore s =
      EvaluateDetection(a, cv::Size(100, 100), b, cv::Size(100, 100), identity);
  EXPECT_EQ(s.tp, 1);
  EXPECT_EQ(s.fp, 2);
  EXPECT_EQ(s.fn, 1);
  EXPECT_NEAR(s.precision, 1.0 / 3.0, kEps);
  EXPECT_NEAR(s.recall, 0.5, kEps);
}

TEST(DetectionTest, IdenticalSetsArePerfect) {
  const std::vector<cv::Point2f> points = GridPoints(10, 100.0f);
  const DetectionScore s =
      EvaluateDetection(points, cv::Size(100, 100), points, cv::Size(100, 100), cv::Matx33d::eye());
  EXPECT_EQ(s.tp, 100);
  EXPECT_EQ(s.fp, 0);
  EXPECT_EQ(s.fn, 0);
  EXPECT_DOUBLE_EQ(s.precision, 1.0);
  EXPECT_DOUBLE_EQ(s.recall, 1.0);
  EXPECT_DOUBLE_EQ(s.f1, 1.0);
  EXPECT_DOUBLE_EQ(s.accuracy, 1.0);
}

TEST(DetectionTest, PooledCountsGiveRatios) {
  DetectionScore s;
  s.tp = 30;
  s.fp = 10;
  s.fn = 20;
  s.tn = 40;
  FinishDetectionScore(&s);
  EXPECT_NEAR(s.precision, 0.75, kEps);
  EXPECT_NEAR(s.recall, 0.6, kEps);
  EXPECT_NEAR(s.accuracy, 0.7, kEps);
  EXPECT_NEAR(s.f1, 2 * 0.75 * 0.6 / 1.35, kEps);
}

TEST(MatchingTest, HandComputedPrecisionRecallF) {
  const cv::Matx33d identity = cv::Matx33d::eye();
  const std::vector<cv::Point2f> t = {{10, 10}, {20, 20}, {30, 30}, {40, 40}, {50, 50}, {60, 60}};
  // Errors 0, 1, 2.9 (correct), 3.0 (not: the bound is strict), 5, 10 (wrong).
  const std::vector<cv::Point2f> f = {{10, 10}, {21, 20}, {30, 32.9f},
                                      {43, 40}, {55, 50}, {60, 70}};
  const std::vector<int> kept = {0, 1, 3, 1};  // The duplicate 1 is counted once.
  const MatchingScore s = EvaluateMatching(t, f, kept, identity);
  EXPECT_EQ(s.putative, 6);
  EXPECT_EQ(s.correct_putative, 3);
  EXPECT_EQ(s.kept, 3);
  EXPECT_EQ(s.correct_kept, 2);
  EXPECT_NEAR(s.precision, 2.0 / 3.0, kEps);  // P_T = 2, P_F = 1.
  EXPECT_NEAR(s.recall, 2.0 / 3.0, kEps);     // P_T = 2, N_F = 1 (index 2 not kept).
  EXPECT_NEAR(s.f, 2.0 / 3.0, kEps);
}

TEST(MatchingTest, NothingKeptScoresZero) {
  const std::vector<cv::Point2f> t = {{10, 10}};
  const MatchingScore s = EvaluateMatching(t, t, {}, cv::Matx33d::eye());
  EXPECT_EQ(s.correct_putative, 1);
  EXPECT_EQ(s.precision, 0.0);
  EXPECT_EQ(s.recall, 0.0);
  EXPECT_EQ(s.f, 0.0);
}

TEST(MatchingTest, CorrectnessUsesTheTrueHomography) {
  const cv::Matx33d scale2(2, 0, 0, 0, 2, 0, 0, 0, 1);
  EXPECT_TRUE(IsCorrectMatch({10, 10}, {21, 20}, scale2, 3.0));
  EXPECT_FALSE(IsCorrectMatch({10, 10}, {10, 10}, scale2, 3.0));
}

TEST(LocalizationTest, ShiftedOutline) {
  const std::vector<cv::Point2d> truth = {{0, 0}, {10, 0}, {10, 10}, {0, 10}};
  std::vector<cv::Point2d> found;
  for (const cv::Point2d& p : truth) found.push_back(p + cv::Point2d(3, 4));
  const LocalizationError e = EvaluateLocalization(truth, found);
  EXPECT_NEAR(e.center_px, 5.0, kEps);
  EXPECT_NEAR(e.mean_corner_px, 5.0, kEps);
  EXPECT_LE(e.center_px, kGuidanceBoundPx);
}

TEST(LocalizationTest, CentreErrorIsTheCentroidNotTheCornerMean) {
  // One corner moved by 8 px along x: the mean corner error is 8 / 4, and the centroid moves
  // as the shoelace formula (eqs. 11-12) says, not as the corner mean would.
  const std::vector<cv::Point2d> truth = {{0, 0}, {12, 0}, {12, 12}, {0, 12}};
  const std::vector<cv::Point2d> found = {{0, 0}, {20, 0}, {12, 12}, {0, 12}};
  const LocalizationError e = EvaluateLocalization(truth, found);
  EXPECT_NEAR(e.mean_corner_px, 2.0, kEps);
  // Found polygon: twice the area 384, centroid x = 9408 / 1152 = 49 / 6, y = 6336 / 1152 =
  // 5.5 (the vertex mean would be (8, 6)); the truth's centroid is (6, 6).
  EXPECT_NEAR(e.center_px, std::hypot(49.0 / 6.0 - 6.0, 0.5), kEps);
}

// The rotation by `degrees` about `axis` (Rodrigues' formula).
cv::Matx33d RotationAbout(cv::Vec3d axis, double degrees) {
  axis /= cv::norm(axis);
  const double a = degrees * CV_PI / 180.0;
  const cv::Matx33d cross(0, -axis[2], axis[1], axis[2], 0, -axis[0], -axis[1], axis[0], 0);
  return cv::Matx33d::eye() * std::cos(a) + cross * std::sin(a) +
         (axis * axis.t()) * (1.0 - std::cos(a));
}

TEST(PoseErrorTest, RotationErrorIsTheAngleBetweenTheRotations) {
  const cv::Matx33d truth = RotationAbout({0.3, -0.5, 0.8}, 40.0);
  EXPECT_NEAR(RotationErrorDeg(truth, truth), 0.0, 1e-6);
  // A further 2.5 degrees about any axis, on either side.
  EXPECT_NEAR(RotationErrorDeg(RotationAbout({1, 2, 3}, 2.5) * truth, truth), 2.5, 1e-9);
  EXPECT_NEAR(RotationErrorDeg(truth * RotationAbout({0, 1, 0}, -7.0), truth), 7.0, 1e-9);
  EXPECT_NEAR(RotationErrorDeg(RotationAbout({0, 0, 1}, 180.0), cv::Matx33d::eye()), 180.0, 1e-6);
}

TEST(PoseErrorTest, TranslationErrorIsAPercentOfTheDistance) {
  EXPECT_DOUBLE_EQ(TranslationErrorPercent({0, 0, 2000}, {0, 0, 2000}), 0.0);
  EXPECT_NEAR(TranslationErrorPercent({30, 0, 2040}, {0, 0, 2000}), 2.5, 1e-12);  // 50 of 2000.
}

}  // namespace
}  // namespace iamri::bench
