#include "core/photometric_refinement.h"

#include <gtest/gtest.h>

#include <algorithm>
#include <cmath>
#include <opencv2/imgproc.hpp>

#include "core/outline.h"
#include "tests/scene.h"

namespace iamri {
namespace {

class PhotometricRefinementTest : public ::testing::Test {
 protected:
  void SetUp() override {
    box_ = testing::LoadPhoto("box.png");
    ASSERT_FALSE(box_.empty());
    PyramidOptions options;
    options.num_levels_override = 8;
    absl::StatusOr<Pyramid> pyramid = BuildPyramid(box_, options);
    ASSERT_TRUE(pyramid.ok());
    pyramid_ = std::move(*pyramid);
    outline_ = RectangleOutline(box_.size());
  }

  double CenterError(const cv::Matx33d& estimate, const cv::Matx33d& truth) {
    const cv::Point2d a = PolygonCentroid(MapPoints(estimate, outline_));
    const cv::Point2d b = PolygonCentroid(MapPoints(truth, outline_));
    return std::hypot(a.x - b.x, a.y - b.y);
  }

  cv::Mat box_;
  Pyramid pyramid_;
  std::vector<cv::Point2d> outline_;
};

TEST_F(PhotometricRefinementTest, RemovesAFewPixelsOfErrorUnderLightAndBlur) {
  const cv::Mat background = testing::LoadPhoto("fruits.jpg");
  const cv::Matx33d truth = testing::PlaceTemplate(box_.size(), 0.7, 35.0, 0.1, {420, 380});
  const cv::Mat frame = testing::BlurAndNoise(
      testing::ApplyLightField(testing::ComposeScene(background, box_, {truth}), 0.4, 1.6), 1.5,
      2.0, 8);
  // The feature-based model is a few pixels off.
  const cv::Matx33d off = cv::Matx33d(1, 0, -3.0, 0, 1, 2.5, 0, 0, 1) * truth;
  const double before = CenterError(off, truth);
  ASSERT_GT(before, 3.0);
  absl::StatusOr<Refinement> refined =
      RefineHomography(pyramid_, outline_, frame, off, RefinementOptions());
  ASSERT_TRUE(refined.ok()) << refined.status();
  const double after = CenterError(refined->homography, truth);
  // 3.9 px -> 0.04 px (template level 1 of the 60000-pixel cap). OpenCV's findTransformECC,
  // masked on the frame side and without the outline's border band, ended 1.27 px off.
  EXPECT_LT(after, 0.25);
  EXPECT_LT(after, before / 10.0);
  EXPECT_GT(refined->correlation, 0.6);
  EXPECT_DOUBLE_EQ(refined->homography(2, 2), 1.0);
}

TEST_F(PhotometricRefinementTest, RefinesAModulePartlyOutsideTheFrame) {
  // A corner of the module lies outside the frame: ECC then uses only the template pixels
  // that fall inside it.
  const cv::Mat background = testing::LoadPhoto("fruits.jpg");
  const cv::Matx33d truth = testing::PlaceTemplate(box_.size(), 0.9, 20.0, 0.1, {70, 90});
  const cv::Mat frame = testing::BlurAndNoise(
      testing::ApplyLightField(testing::ComposeScene(background, box_, {truth}), 0.6, 1.3), 1.0,
      2.0, 9);
  const std::vector<cv::Point2d> placed = MapPoints(truth, outline_);
  ASSERT_TRUE(std::any_of(placed.begin(), placed.end(),
                          [](const cv::Point2d& p) { return p.x < 0.0 || p.y < 0.0; }));
  const cv::Matx33d off = cv::Matx33d(1, 0, 2.0, 0, 1, -2.5, 0, 0, 1) * truth;
  absl::StatusOr<Refinement> refined =
      RefineHomography(pyramid_, outline_, frame, off, RefinementOptions());
  ASSERT_TRUE(refined.ok()) << refined.status();
  EXPECT_LT(CenterError(refined->homography, truth), 0.5);
  EXPECT_GT(refined->correlation, 0.6);
}

TEST_F(PhotometricRefinementTest, AlignsAFaceHalfHiddenByATexturedObjectOnItsPartSeen) {
  // The left 55 % of the module's box is covered by a patch of another photograph. ECC over
  // the whole face still reaches min_correlation there, but the occluder's texture pulls it;
  // realigned on the part seen, the model stays on the module.
  const cv::Mat background = testing::LoadPhoto("fruits.jpg");
  const cv::Mat occluder = testing::LoadPhoto("baboon.jpg");
  ASSERT_FALSE(occluder.empty());
  const cv::Matx33d truth = testing::PlaceTemplate(box_.size(), 1.0, 15.0, 0.1, {420, 400});
  cv::Mat frame = testing::ComposeScene(background, box_, {truth});
  std::vector<cv::Point> corners;
  for (const cv::Point2d& p : MapPoints(truth, outline_)) corners.emplace_back(p);
  const cv::Rect box = cv::boundingRect(corners);
  const cv::Rect hidden(box.x - 10, box.y - 10, static_cast<int>(0.55 * box.width) + 10,
                        box.height + 20);
  occluder(cv::Rect(0, 0, hidden.width, hidden.height)).copyTo(frame(hidden));
  frame = testing::BlurAndNoise(frame, 1.0, 2.0, 11);
  const cv::Matx33d off = cv::Matx33d(1, 0, 1.5, 0, 1, -1.5, 0, 0, 1) * truth;
  RefinementOptions whole;
  whole.realign_below_visible_fraction = 0.0;
  absl::StatusOr<Refinement> pulled = RefineHomography(pyramid_, outline_, frame, off, whole);
  absl::StatusOr<Refinement> refined =
      RefineHomography(pyramid_, outline_, frame, off, RefinementOptions());
  ASSERT_TRUE(refined.ok()) << refined.status();
  EXPECT_LT(refined->visible_fraction, RefinementOptions().realign_below_visible_fraction);
  EXPECT_GT(refined->visible_fraction, 0.3);
  EXPECT_LT(CenterError(refined->homography, truth), 1.0);
  // Without realigning, the whole face's model is the one kept, further off.
  ASSERT_TRUE(pulled.ok()) << pulled.status();
  EXPECT_GT(CenterError(pulled->homography, truth), 2.0 * CenterError(refined->homography, truth));
}

TEST_F(PhotometricRefinementTest, RejectsAModelThatShowsNoModule) {
  const cv::Mat background = testing::LoadPhoto("fruits.jpg");
  const cv::Mat frame = testing::ComposeScene(background, box_, {});
  const cv::Matx33d nowhere = testing::PlaceTemplate(box_.size(), 0.8, 10.0, 0.0, {400, 400});
  const absl::Status status =
      RefineHomography(pyramid_, outline_, frame, nowhere, RefinementOptions()).status();
  EXPECT_TRUE(absl::IsNotFound(status)) << status;
  // The whole face fails; then the search for a visible part of it finds too little of the face
  // agreeing with the template to be a module partly hidden.
  EXPECT_NE(status.message().find("of the face seen, below"), absl::string_view::npos) << status;
}

// A cache gives the results of no cache, whether its entries are new or kept, and never
// gives the entries of one template to another: here a second pyramid of the same size, level
// for level, whose pixels are the box's mirror image.
TEST_F(PhotometricRefinementTest, ACacheGivesTheResultsOfNoCacheForEveryTemplate) {
  const cv::Mat background = testing::LoadPhoto("fruits.jpg");
  const cv::Matx33d truth = testing::PlaceTemplate(box_.size(), 0.7, 35.0, 0.1, {420, 380});
  cv::Mat mirrored;
  cv::flip(box_, mirrored, 1);
  PyramidOptions pyramid_options;
  pyramid_options.num_levels_override = 8;
  absl::StatusOr<Pyramid> other = BuildPyramid(mirrored, pyramid_options);
  ASSERT_TRUE(other.ok());
  const cv::Matx33d off = cv::Matx33d(1, 0, -3.0, 0, 1, 2.5, 0, 0, 1) * truth;
  RefinementCache cache;
  for (const Pyramid* pyramid : {&pyramid_, &*other, &pyramid_, &*other}) {
    const cv::Mat shown = pyramid == &pyramid_ ? box_ : mirrored;
    const cv::Mat frame = testing::ComposeScene(background, shown, {truth});
    absl::StatusOr<Refinement> alone =
        RefineHomography(*pyramid, outline_, frame, off, RefinementOptions());
    absl::StatusOr<Refinement> cached =
        RefineHomography(*pyramid, outline_, frame, off, RefinementOptions(), &cache);
    ASSERT_TRUE(alone.ok()) << alone.status();
    ASSERT_TRUE(cached.ok()) << cached.status();
    EXPECT_EQ(cached->correlation, alone->correlation);
    EXPECT_EQ(cv::norm(cached->homography - alone->homography, cv::NORM_INF), 0.0);
    EXPECT_LT(CenterError(cached->homography, truth), 0.25);
  }
  // Another border band is another template side.
  RefinementOptions narrow;
  narrow.border_px = 3;
  const cv::Mat frame = testing::ComposeScene(background, box_, {truth});
  absl::StatusOr<Refinement> alone = RefineHomography(pyramid_, outline_, frame, off, narrow);
  absl::StatusOr<Refinement> cached =
      RefineHomography(pyramid_, outline_, frame, off, narrow, &cache);
  ASSERT_TRUE(alone.ok() && cached.ok());
  EXPECT_EQ(cached->correlation, alone->correlation);
}

TEST_F(PhotometricRefinementTest, RejectsBadInput) {
  EXPECT_EQ(RefineHomography(pyramid_, outline_, cv::Mat(), cv::Matx33d::eye(), RefinementOptions())
                .status()
                .code(),
            absl::StatusCode::kInvalidArgument);
  RefinementOptions options;
  options.gauss_filter_size = 4;
  EXPECT_FALSE(options.Validate().ok());
  options = RefinementOptions();
  options.border_px = -1;
  EXPECT_FALSE(options.Validate().ok());
  EXPECT_TRUE(RefinementOptions().Validate().ok());
}

}  // namespace
}  // namespace iamri
