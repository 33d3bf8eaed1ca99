// End-to-end identification on scenes with known ground truth, the real box / box_in_scene
// pair, and bad input.
#include "core/identifier.h"

#include <gtest/gtest.h>

#include <cmath>
#include <opencv2/calib3d.hpp>
#include <opencv2/features2d.hpp>
#include <opencv2/imgproc.hpp>
#include <vector>

#include "bench/pipeline.h"
#include "core/outline.h"
#include "core/template_id.h"
#include "tests/scene.h"

namespace iamri {
namespace {

using testing::ApplyLightField;
using testing::BlurAndNoise;
using testing::ComposeScene;
using testing::kFrameSize;
using testing::LoadPhoto;
using testing::PlaceTemplate;
using testing::TrueCenter;

// The paper's bound on the centre error (§3.2, "within 2.5 pixels").
constexpr double kMaxCenterErrorPx = 2.5;

class IdentifierTest : public ::testing::Test {
 protected:
  void SetUp() override {
    box_ = LoadPhoto("box.png");
    background_ = LoadPhoto("fruits.jpg");
    ASSERT_FALSE(box_.empty());
    ASSERT_FALSE(background_.empty());
    absl::StatusOr<Identifier> identifier = Identifier::Create(IdentifierOptions());
    ASSERT_TRUE(identifier.ok()) << identifier.status();
    identifier_.emplace(std::move(*identifier));
    absl::StatusOr<Template> prepared = identifier_->PrepareTemplate("box", box_);
    ASSERT_TRUE(prepared.ok()) << prepared.status();
    template_.emplace(std::move(*prepared));
  }

  std::vector<Detection> Find(const cv::Mat& frame, int max_instances = 0) {
    const Template* templates[] = {&*template_};
    IdentifyOptions options;
    options.max_instances = max_instances;
    absl::StatusOr<IdentifyResult> result = identifier_->Identify(frame, templates, options);
    EXPECT_TRUE(result.ok()) << result.status();
    return result.ok() ? result->detections : std::vector<Detection>();
  }

  // Centre error of the single detection expected in a frame made with `truth`.
  double CenterError(const cv::Mat& frame, const cv::Matx33d& truth) {
    const std::vector<Detection> found = Find(frame);
    EXPECT_EQ(found.size(), 1u);
    if (found.empty()) return INFINITY;
    const cv::Point2d expected = TrueCenter(box_.size(), truth);
    return std::hypot(found[0].center.x - expected.x, found[0].center.y - expected.y);
  }

  cv::Mat box_;
  cv::Mat background_;
  std::optional<Identifier> identifier_;
  std::optional<Template> template_;
};

TEST_F(IdentifierTest, CenterWithinBoundUnderStrongNonUniformLight) {
  const cv::Matx33d truth = PlaceTemplate(box_.size(), 1.1, 25.0, 0.15, {430, 420});
  const cv::Mat frame = BlurAndNoise(
      ApplyLightField(ComposeScene(background_, box_, {truth}), 0.25, 1.9), 0.0, 2.0, 1);
  const double error = CenterError(frame, truth);
  EXPECT_LT(error, kMaxCenterErrorPx);
  RecordProperty("center_error_px", std::to_string(error));
}

TEST_F(IdentifierTest, CenterWithinBoundAtHalfScale) {
  const cv::Matx33d truth = PlaceTemplate(box_.size(), 0.5, -40.0, 0.1, {300, 500});
  const cv::Mat frame = BlurAndNoise(ComposeScene(background_, box_, {truth}), 0.0, 2.0, 2);
  const double error = CenterError(frame, truth);
  EXPECT_LT(error, kMaxCenterErrorPx);
  RecordProperty("center_error_px", std::to_string(error));
}

TEST_F(IdentifierTest, CenterWithinBoundUnderBlur) {
  const cv::Matx33d truth = PlaceTemplate(box_.size(), 0.9, 70.0, -0.15, {500, 380});
  const cv::Mat frame = BlurAndNoise(ComposeScene(background_, box_, {truth}), 2.0, 1.0, 3);
  const double error = CenterError(frame, truth);
  EXPECT_LT(error, kMaxCenterErrorPx);
  RecordProperty("center_error_px", std::to_string(error));
}

TEST_F(IdentifierTest, FindsTwoInstancesWithoutDuplicates) {
  const cv::Matx33d left = PlaceTemplate(box_.size(), 0.8, 10.0, 0.0, {220, 300});
  const cv::Matx33d right = PlaceTemplate(box_.size(), 0.7, -30.0, 0.1, {620, 560});
  const cv::Mat frame = BlurAndNoise(ComposeScene(background_, box_, {left, right}), 0.0, 2.0, 4);
  const std::vector<Detection> found = Find(frame);
  ASSERT_EQ(found.size(), 2u);
  std::vector<cv::Point2d> expected = {TrueCenter(box_.size(), left),
                                       TrueCenter(box_.size(), right)};
  for (const cv::Point2d& center : expected) {
    double nearest = INFINITY;
    for (const Detection& d : found) {
      nearest = std::min(nearest, std::hypot(d.center.x - center.x, d.center.y - center.y));
    }
    EXPECT_LT(nearest, kMaxCenterErrorPx);
  }
}

TEST_F(IdentifierTest, MaxInstancesCapsTheDetections) {
  const cv::Matx33d left = PlaceTemplate(box_.size(), 0.8, 10.0, 0.0, {220, 300});
  const cv::Matx33d right = PlaceTemplate(box_.size(), 0.7, -30.0, 0.1, {620, 560});
  const cv::Mat frame = ComposeScene(background_, box_, {left, right});
  EXPECT_EQ(Find(frame, 1).size(), 1u);
}

TEST_F(IdentifierTest, FindsNothingInAFrameWithoutTheTemplate) {
  const cv::Mat frame = BlurAndNoise(ComposeScene(background_, box_, {}), 0.0, 2.0, 5);
  EXPECT_TRUE(Find(frame).empty());
  const cv::Mat other = ComposeScene(LoadPhoto("graf1.png"), box_, {});
  EXPECT_TRUE(Find(other).empty());
}

// The check is asked between pyramid levels, templates and RANSAC rounds, and its first non-OK
// answer ends the call with that status: nothing runs after it.
TEST_F(IdentifierTest, StopsAtTheFirstNegativeAnswerOfTheContinueCheck) {
  const cv::Matx33d truth = PlaceTemplate(box_.size(), 0.8, 10.0, 0.0, {420, 400});
  const cv::Mat frame = ComposeScene(background_, box_, {truth});
  constexpr int kTemplates = 6;
  const std::vector<const Template*> templates(kTemplates, &*template_);
  int asked = 0;
  IdentifyOptions options;
  options.should_continue = [&asked] {
    ++asked;
    return absl::OkStatus();
  };
  absl::StatusOr<IdentifyResult> full = identifier_->Identify(frame, templates, options);
  ASSERT_TRUE(full.ok()) << full.status();
  const int asked_in_full_run = asked;
  // At least once per level of the frame's pyramid, per template and per RANSAC round.
  EXPECT_GT(asked_in_full_run, 2 * kTemplates);

  for (const int stop_at : {1, asked_in_full_run / 2}) {
    asked = 0;
    options.should_continue = [&asked, stop_at]() -> absl::Status {
      if (++asked < stop_at) return absl::OkStatus();
      return asked == stop_at ? absl::DeadlineExceededError("deadline")
                              : absl::InternalError("asked again after stopping");
    };
    absl::StatusOr<IdentifyResult> stopped = identifier_->Identify(frame, templates, options);
    EXPECT_TRUE(absl::IsDeadlineExceeded(stopped.status())) << stopped.status();
    EXPECT_EQ(asked, stop_at);
  }
}

TEST_F(IdentifierTest, AgreesWithSiftMagsacOnTheRealBoxScene) {
  const cv::Mat scene = LoadPhoto("box_in_scene.png");
  // Reference homography: SIFT, ratio test, USAC_MAGSAC.
  cv::Ptr<cv::SIFT> sift = cv::SIFT::create();
  std::vector<cv::KeyPoint> kb;
  std::vector<cv::KeyPoint> ks;
  cv::Mat db;
  cv::Mat ds;
  sift->detectAndCompute(box_, cv::noArray(), kb, db);
  sift->detectAndCompute(scene, cv::noArray(), ks, ds);
  std::vector<cv::Point2f> from;
  std::vector<cv::Point2f> to;
  bench::RatioTestMatches(kb, db, ks, ds, cv::NORM_L2, 0.75, &from, &to);
  ASSERT_GE(from.size(), 20u);
  const cv::Mat reference = cv::findHomography(from, to, cv::USAC_MAGSAC, 2.0);
  ASSERT_FALSE(reference.empty());
  const std::vector<cv::Point2d> expected =
      MapPoints(cv::Matx33d(reference), RectangleOutline(box_.size()));

  const std::vector<Detection> found = Find(scene);
  ASSERT_EQ(found.size(), 1u);
  double total = 0.0;
  for (size_t i = 0; i < expected.size(); ++i) {
    total +=
        std::hypot(found[0].outline[i].x - expected[i].x, found[0].outline[i].y - expected[i].y);
  }
  const double mean_corner_difference = total / static_cast<double>(expected.size());
  EXPECT_LT(mean_corner_difference, 3.0);
  RecordProperty("mean_corner_difference_px", std::to_string(mean_corner_difference));
}

TEST_F(IdentifierTest, BadInputGivesClearStatuses) {
  const Template* templates[] = {&*template_};
  EXPECT_EQ(identifier_->Identify(cv::Mat(), templates, {}).status().code(),
            absl::StatusCode::kInvalidArgument);
  EXPECT_EQ(
      identifier_->Identify(cv::Mat(1, 1, CV_8U, cv::Scalar(7)), templates, {}).status().code(),
      absl::StatusCode::kInvalidArgument);
  const absl::Status wide =
      identifier_->Identify(cv::Mat(kFrameSize, CV_16U, cv::Scalar(7)), templates, {}).status();
  EXPECT_EQ(wide.code(), absl::StatusCode::kInvalidArgument);
  EXPECT_NE(wide.message().find("8 bits"), std::string::npos) << wide.message();
  EXPECT_EQ(identifier_->Identify(cv::Mat(kFrameSize, CV_32FC1, cv::Scalar(0.5)), templates, {})
                .status()
                .code(),
            absl::StatusCode::kInvalidArgument);

  EXPECT_EQ(identifier_->PrepareTemplate("empty", cv::Mat()).status().code(),
            absl::StatusCode::kInvalidArgument);
  EXPECT_EQ(
      identifier_->PrepareTemplate("tiny", cv::Mat(1, 1, CV_8U, cv::Scalar(1))).status().code(),
      absl::StatusCode::kInvalidArgument);
  const absl::Status flat =
      identifier_->PrepareTemplate("flat", cv::Mat(200, 300, CV_8U, cv::Scalar(128))).status();
  EXPECT_EQ(flat.code(), absl::StatusCode::kFailedPrecondition) << flat;
  EXPECT_NE(flat.message().find("texture"), std::string::npos) << flat.message();
  EXPECT_EQ(identifier_->PrepareTemplate("bad id!", box_).status().code(),
            absl::StatusCode::kInvalidArgument);
  // The one id rule (core/template_id.h), as the server's registry applies it.
  EXPECT_EQ(identifier_->PrepareTemplate(std::string(kMaxTemplateIdLength + 1, 'a'), box_)
                .status()
                .code(),
            absl::StatusCode::kInvalidArgument);
  EXPECT_EQ(identifier_->PrepareTemplate("_box", box_).status().code(),
            absl::StatusCode::kInvalidArgument);
  EXPECT_EQ(identifier_->PrepareTemplate("box16", cv::Mat(box_.size(), CV_16U)).status().code(),
            absl::StatusCode::kInvalidArgument);
  const std::vector<cv::Point2d> bowtie = {{0, 0}, {100, 100}, {100, 0}, {0, 100}};
  EXPECT_EQ(identifier_->PrepareTemplate("bowtie", box_, bowtie).status().code(),
            absl::StatusCode::kInvalidArgument);
}

TEST_F(IdentifierTest, InvalidOptionsAreRejectedAtCreation) {
  IdentifierOptions options;
  options.max_instances = 0;
  EXPECT_EQ(Identifier::Create(options).status().code(), absl::StatusCode::kInvalidArgument);
  options = IdentifierOptions();
  options.frame.pyramid.scale_factor = 0.9;
  EXPECT_EQ(Identifier::Create(options).status().code(), absl::StatusCode::kInvalidArgument);
  options = IdentifierOptions();
  options.ransac.max_iterations = 0;
  EXPECT_EQ(Identifier::Create(options).status().code(), absl::StatusCode::kInvalidArgument);
  options = IdentifierOptions();
  options.unverified_min_inliers = options.ransac.min_inliers - 1;  // Neither 0 nor enough.
  EXPECT_EQ(Identifier::Create(options).status().code(), absl::StatusCode::kInvalidArgument);
}

// A detection the photometric refinement cannot verify is dropped, unless the caller keeps those
// with enough inliers (unverified_min_inliers). No correlation reaches 1, so nothing verifies.
TEST_F(IdentifierTest, UnverifiedDetectionsAreDroppedUnlessKeptByInliers) {
  const cv::Matx33d truth = PlaceTemplate(box_.size(), 0.9, 20.0, 0.1, {420, 400});
  const cv::Mat frame = BlurAndNoise(ComposeScene(background_, box_, {truth}), 0.0, 1.0, 4);
  const cv::Point2d expected = TrueCenter(box_.size(), truth);
  for (const int keep_from : {0, 30}) {
    IdentifierOptions options;
    options.refinement.min_correlation = 1.0;
    options.unverified_min_inliers = keep_from;
    absl::StatusOr<Identifier> identifier = Identifier::Create(options);
    ASSERT_TRUE(identifier.ok()) << identifier.status();
    absl::StatusOr<Template> box = identifier->PrepareTemplate("box", box_);
    ASSERT_TRUE(box.ok()) << box.status();
    const Template* templates[] = {&*box};
    absl::StatusOr<IdentifyResult> result = identifier->Identify(frame, templates, {});
    ASSERT_TRUE(result.ok()) << result.status();
    if (keep_from == 0) {
      EXPECT_TRUE(result->detections.empty()) << result->detections.size() << " detections";
      continue;
    }
    ASSERT_EQ(result->detections.size(), 1u);
    EXPECT_GE(result->detections[0].inliers, keep_from);
    EXPECT_LT(std::hypot(result->detections[0].center.x - expected.x,
                         result->detections[0].center.y - expected.y),
              kMaxCenterErrorPx);
  }
}

TEST_F(IdentifierTest, IsDeterministic) {
  const cv::Matx33d truth = PlaceTemplate(box_.size(), 0.9, 15.0, 0.05, {400, 400});
  const cv::Mat frame = ComposeScene(background_, box_, {truth});
  const std::vector<Detection> a = Find(frame);
  const std::vector<Detection> b = Find(frame);
  ASSERT_EQ(a.size(), b.size());
  for (size_t i = 0; i < a.size(); ++i) {
    EXPECT_EQ(a[i].inliers, b[i].inliers);
    for (int k = 0; k < 9; ++k) EXPECT_EQ(a[i].homography.val[k], b[i].homography.val[k]);
  }
}

}  // namespace
}  // namespace iamri
