#include "core/robust_homography.h"

#include <gtest/gtest.h>

#include <cmath>

#include "core/outline.h"

namespace iamri {
namespace {

const cv::Size kTemplateSize(320, 240);

// A true homography with rotation, scale 0.8 and some perspective.
cv::Matx33d TrueHomography() {
  return cv::Matx33d(0.72, -0.28, 210.0, 0.25, 0.74, 160.0, 0.0002, -0.0001, 1.0);
}

// `inliers` correspondences consistent with H (with 0.5 px noise), plus `outliers` random
// ones; angles and sizes as keypoints would carry them.
std::vector<Correspondence> Correspondences(int inliers, int outliers, uint64_t seed) {
  cv::RNG rng(seed);
  const cv::Matx33d h = TrueHomography();
  const double rotation = std::atan2(0.25, 0.72) * 180.0 / 3.14159265358979323846;
  std::vector<Correspondence> out;
  for (int i = 0; i < inliers + outliers; ++i) {
    Correspondence c;
    c.template_pt = cv::Point2f(rng.uniform(0.0f, 320.0f), rng.uniform(0.0f, 240.0f));
    c.template_angle = rng.uniform(0.0f, 360.0f);
    c.template_size = 31.0f;
    if (i < inliers) {
      const std::vector<cv::Point2d> q =
          MapPoints(h, std::vector<cv::Point2d>{cv::Point2d(c.template_pt)});
      c.frame_pt = cv::Point2f(static_cast<float>(q[0].x + rng.gaussian(0.5)),
                               static_cast<float>(q[0].y + rng.gaussian(0.5)));
      c.frame_angle = std::fmod(c.template_angle + static_cast<float>(rotation) + 360.0f, 360.0f);
      c.frame_size = 31.0f * 0.8f;
    } else {
      c.frame_pt = cv::Point2f(rng.uniform(0.0f, 848.0f), rng.uniform(0.0f, 800.0f));
      c.frame_angle = rng.uniform(0.0f, 360.0f);
      c.frame_size = 31.0f * static_cast<float>(std::pow(1.2, rng.uniform(0, 6)));
    }
    c.distance = rng.uniform(20, 70);
    out.push_back(c);
  }
  // Mix them so that the order carries no information.
  for (size_t i = out.size() - 1; i > 0; --i)
    std::swap(out[i], out[rng.uniform(0, static_cast<int>(i) + 1)]);
  return out;
}

double MeanCornerError(const cv::Matx33d& estimate) {
  const std::vector<cv::Point2d> outline = RectangleOutline(kTemplateSize);
  const std::vector<cv::Point2d> a = MapPoints(estimate, outline);
  const std::vector<cv::Point2d> b = MapPoints(TrueHomography(), outline);
  double total = 0.0;
  for (size_t i = 0; i < a.size(); ++i) total += std::hypot(a[i].x - b[i].x, a[i].y - b[i].y);
  return total / static_cast<double>(a.size());
}

TEST(RobustHomographyTest, RecoversAKnownHomographyWithHalfOutliers) {
  for (uint64_t seed : {1u, 2u, 3u, 4u, 5u}) {
    const std::vector<Correspondence> c = Correspondences(100, 100, seed);
    absl::StatusOr<HomographyEstimate> estimate =
        EstimateHomography(c, RectangleOutline(kTemplateSize), RobustHomographyOptions());
    ASSERT_TRUE(estimate.ok()) << estimate.status();
    EXPECT_LT(MeanCornerError(estimate->homography), 1.0) << "seed " << seed;
    EXPECT_GE(estimate->inliers.size(), 95u);
    EXPECT_LE(estimate->inliers.size(), 110u);
    EXPECT_EQ(estimate->homography(2, 2), 1.0);
  }
}

TEST(RobustHomographyTest, FiltersRemoveMostOutliers) {
  const std::vector<Correspondence> c = Correspondences(60, 240, 9);
  std::vector<int> all(c.size());
  for (size_t i = 0; i < all.size(); ++i) all[i] = static_cast<int>(i);
  double rotation = 0.0;
  const std::vector<int> directed = DirectionFilter(c, all, 30, &rotation);
  EXPECT_NEAR(rotation, std::atan2(0.25, 0.72) * 180.0 / 3.14159265358979323846, 1.0);
  EXPECT_LT(directed.size(), 60u + 240u / 5u);
  const std::vector<int> spatial =
      SpatialFilter(c, directed, rotation, RectangleOutline(kTemplateSize), 0.25, 8.0);
  int true_kept = 0;
  for (int i : spatial) {
    const std::vector<cv::Point2d> q =
        MapPoints(TrueHomography(), std::vector<cv::Point2d>{cv::Point2d(c[i].template_pt)});
    true_kept += std::hypot(q[0].x - c[i].frame_pt.x, q[0].y - c[i].frame_pt.y) < 3.0;
  }
  EXPECT_GE(true_kept, 55);
  EXPECT_GT(static_cast<double>(true_kept) / spatial.size(), 0.7);
}

TEST(RobustHomographyTest, DeterministicForASeed) {
  const std::vector<Correspondence> c = Correspondences(50, 80, 6);
  const RobustHomographyOptions options;
  absl::StatusOr<HomographyEstimate> a =
      EstimateHomography(c, RectangleOutline(kTemplateSize), options);
  absl::StatusOr<HomographyEstimate> b =
      EstimateHomography(c, RectangleOutline(kTemplateSize), options);
  ASSERT_TRUE(a.ok() && b.ok());
  EXPECT_EQ(a->inliers, b->inliers);
  for (int i = 0; i < 9; ++i) EXPECT_EQ(a->homography.val[i], b->homography.val[i]);
}

TEST(RobustHomographyTest, PureOutliersFindNothing) {
  const std::vector<Correspondence> c = Correspondences(0, 400, 7);
  EXPECT_TRUE(absl::IsNotFound(
      EstimateHomography(c, RectangleOutline(kTemplateSize), RobustHomographyOptions()).status()));
}

TEST(RobustHomographyTest, CollinearPointsFindNothing) {
  std::vector<Correspondence> c;
  for (int i = 0; i < 50; ++i) {
    Correspondence m;
    m.template_pt = cv::Point2f(3.0f * i, 2.0f * i);
    m.frame_pt = cv::Point2f(100.0f + 3.0f * i, 50.0f + 2.0f * i);
    c.push_back(m);
  }
  EXPECT_FALSE(
      EstimateHomography(c, RectangleOutline(kTemplateSize), RobustHomographyOptions()).ok());
}

TEST(FitHomographyTest, ExactOnFourPoints) {
  const std::vector<cv::Point2d> from = {{0, 0}, {320, 0}, {320, 240}, {0, 240}};
  const std::vector<cv::Point2d> to = MapPoints(TrueHomography(), from);
  cv::Matx33d h;
  ASSERT_TRUE(FitHomography(from, to, &h));
  EXPECT_LT(MeanCornerError(h), 1e-6);
  const std::vector<cv::Point2d> line = {{0, 0}, {1, 1}, {2, 2}, {3, 3}};
  EXPECT_FALSE(FitHomography(line, line, &h) &&
               IsPlausibleHomography(h, RectangleOutline(kTemplateSize), 100.0, 20.0));
}

TEST(IsPlausibleHomographyTest, RejectsDegenerateModels) {
  const std::vector<cv::Point2d> outline = RectangleOutline(kTemplateSize);
  EXPECT_TRUE(IsPlausibleHomography(TrueHomography(), outline, 100.0, 20.0));
  const cv::Matx33d tiny(0.01, 0, 5, 0, 0.01, 5, 0, 0, 1);
  EXPECT_FALSE(IsPlausibleHomography(tiny, outline, 100.0, 20.0));  // Area below 100 px^2.
  const cv::Matx33d singular(1, 2, 0, 2, 4, 0, 0, 0, 1);
  EXPECT_FALSE(IsPlausibleHomography(singular, outline, 100.0, 20.0));
  // Strong perspective that puts part of the outline behind the camera.
  const cv::Matx33d behind(1, 0, 0, 0, 1, 0, -0.006, 0, 1);
  EXPECT_FALSE(IsPlausibleHomography(behind, outline, 100.0, 20.0));
  // A map that twists the rectangle into a bow tie.
  const std::vector<cv::Point2d> twisted = {{0, 0}, {320, 240}, {320, 0}, {0, 240}};
  cv::Matx33d bow;
  ASSERT_TRUE(FitHomography(outline, twisted, &bow));
  EXPECT_FALSE(IsPlausibleHomography(bow, outline, 100.0, 20.0));
}

// The residual written out once more, independently of SeedSimilarity: the reference below.
double ReferenceResidual(const Correspondence& seed, const Correspondence& other,
                         double rotation_degrees) {
  constexpr double kDegreesToRadians = 3.14159265358979323846 / 180.0;
  const double c = std::cos(rotation_degrees * kDegreesToRadians);
  const double s = std::sin(rotation_degrees * kDegreesToRadians);
  const double scale = CorrespondenceScale(seed);
  const double dx = other.template_pt.x - seed.template_pt.x;
  const double dy = other.template_pt.y - seed.template_pt.y;
  const double px = seed.frame_pt.x + scale * (c * dx - s * dy);
  const double py = seed.frame_pt.y + scale * (s * dx + c * dy);
  return std::hypot(px - other.frame_pt.x, py - other.frame_pt.y);
}

// SeedSimilarity's Residual is the reference's, bit for bit, and Within is Residual < tolerance,
// also for tolerances at the residual itself and one rounding step either side of it, where the
// squares alone could err.
TEST(SeedSimilarityTest, WithinAgreesWithTheResidualAtEveryTolerance) {
  const std::vector<Correspondence> all = Correspondences(60, 60, 11);
  int compared = 0;
  for (size_t a = 0; a < all.size(); a += 7) {
    const double rotation = CorrespondenceRotation(all[a]);
    const SeedSimilarity similarity(all[a], rotation);
    for (const Correspondence& other : all) {
      const double residual = ReferenceResidual(all[a], other, rotation);
      EXPECT_EQ(similarity.Residual(other), residual);
      const double tolerances[] = {residual, std::nextafter(residual, 0.0),
                                   std::nextafter(residual, 1e300), 0.5 * residual,
                                   2.0 * residual, 0.0};
      for (double tolerance : tolerances) {
        ASSERT_EQ(similarity.Within(other, tolerance), residual < tolerance)
            << "residual " << residual << ", tolerance " << tolerance;
        ++compared;
      }
    }
  }
  EXPECT_EQ(compared, 18 * 120 * 6);
}

}  // namespace
}  // namespace iamri
