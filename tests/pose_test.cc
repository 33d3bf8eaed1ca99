// Poses: a module rendered at a known pose through a known camera is identified and its pose
// recovered; the ambiguity flag; bad cameras and sizes.
#include "core/pose.h"

#include <gtest/gtest.h>

#include <cmath>
#include <opencv2/calib3d.hpp>
#include <vector>

#include "core/identifier.h"
#include "core/outline.h"
#include "core/tracker.h"
#include "tests/scene.h"

namespace iamri {
namespace {

using testing::ComposeScene;
using testing::kFrameSize;
using testing::LoadPhoto;

constexpr double kDegreesPerRadian = 180.0 / CV_PI;
// The targets: median rotation error <= 1 degree, translation <= 1 % of the distance.
constexpr double kMaxRotationDeg = 1.0;
constexpr double kMaxTranslationFraction = 0.01;

CameraIntrinsics TestCamera() {
  CameraIntrinsics camera;
  camera.fx = 620.0;
  camera.fy = 625.0;
  camera.cx = 421.0;
  camera.cy = 402.5;
  return camera;
}

cv::Matx33d TrueHomography(const CameraIntrinsics& c, const cv::Matx33d& r, const cv::Vec3d& t,
                           cv::Size size, const PhysicalSize& face) {
  return testing::PoseHomography(CameraMatrix(c), r, t, size, {face.width_mm, face.height_mm});
}

double RotationErrorDeg(const cv::Matx33d& a, const cv::Matx33d& b) {
  const cv::Matx33d d = a.t() * b;
  const double c = std::clamp((cv::trace(d) - 1.0) / 2.0, -1.0, 1.0);
  return std::acos(c) * kDegreesPerRadian;
}

class PoseTest : public ::testing::Test {
 protected:
  void SetUp() override {
    box_ = LoadPhoto("box.png");
    background_ = LoadPhoto("fruits.jpg");
    ASSERT_FALSE(box_.empty());
    absl::StatusOr<Identifier> identifier = Identifier::Create(IdentifierOptions());
    ASSERT_TRUE(identifier.ok()) << identifier.status();
    identifier_.emplace(std::move(*identifier));
    absl::StatusOr<Template> prepared = identifier_->PrepareTemplate("box", box_);
    ASSERT_TRUE(prepared.ok()) << prepared.status();
    prepared->physical_size = face_;
    template_.emplace(std::move(*prepared));
    absl::StatusOr<PoseEstimator> estimator = PoseEstimator::Create(PoseOptions(), TestCamera());
    ASSERT_TRUE(estimator.ok()) << estimator.status();
    estimator_.emplace(std::move(*estimator));
  }

  // Identifies the box rendered at (r, t) and returns the detections with poses.
  std::vector<Detection> Find(const cv::Matx33d& r, const cv::Vec3d& t) {
    const cv::Matx33d h = TrueHomography(TestCamera(), r, t, box_.size(), face_);
    const cv::Mat frame = ComposeScene(background_, box_, {h});
    const Template* templates[] = {&*template_};
    IdentifyOptions options;
    options.camera = TestCamera();
    absl::StatusOr<IdentifyResult> result = identifier_->Identify(frame, templates, options);
    EXPECT_TRUE(result.ok()) << result.status();
    if (!result.ok()) return {};
    for (const Detection& d : result->detections) EXPECT_TRUE(d.inlier_pairs.empty());
    return result->detections;
  }

  cv::Mat box_;
  cv::Mat background_;
  const PhysicalSize face_{96.0, 72.0};  // box.png is 324 x 223 px; any aspect works.
  std::optional<Identifier> identifier_;
  std::optional<Template> template_;
  std::optional<PoseEstimator> estimator_;
};

TEST_F(PoseTest, KnownPoseRecoveredOnGeneratedScene) {
  const cv::Matx33d r = testing::RotationXYZ(25.0, -15.0, 30.0);
  const cv::Vec3d t(40.0, -25.0, 260.0);
  const std::vector<Detection> found = Find(r, t);
  ASSERT_EQ(found.size(), 1u);
  ASSERT_TRUE(found[0].pose.has_value());
  const Pose& pose = *found[0].pose;
  const double rotation_deg = RotationErrorDeg(pose.rotation, r);
  const double translation = cv::norm(pose.translation_mm - t) / cv::norm(t);
  EXPECT_LT(rotation_deg, kMaxRotationDeg);
  EXPECT_LT(translation, kMaxTranslationFraction);
  EXPECT_LT(pose.reprojection_px, 2.0);
  EXPECT_FALSE(pose.ambiguous);
  RecordProperty("rotation_error_deg", std::to_string(rotation_deg));
  RecordProperty("translation_error_percent", std::to_string(100.0 * translation));
}

// A stream: the box approaching and turning, followed by a tracker given the camera. Every
// frame's detection carries a pose; those its track found (not the whole frame) are held to the
// same bounds as the detected ones.
TEST_F(PoseTest, TrackedDetectionsCarryCorrectPoses) {
  absl::StatusOr<std::unique_ptr<Tracker>> tracker =
      Tracker::Create(&*identifier_, TrackerOptions());
  ASSERT_TRUE(tracker.ok()) << tracker.status();
  const Template* templates[] = {&*template_};
  IdentifyOptions options;
  options.camera = TestCamera();
  int tracked = 0;
  for (int i = 0; i < 8; ++i) {
    const cv::Matx33d r = testing::RotationXYZ(20.0 - 1.5 * i, -12.0 + i, 25.0 + 2.0 * i);
    const cv::Vec3d t(30.0 - 3.0 * i, -20.0 + 2.0 * i, 280.0 - 4.0 * i);
    const cv::Matx33d h = TrueHomography(TestCamera(), r, t, box_.size(), face_);
    const cv::Mat frame = ComposeScene(background_, box_, {h});
    absl::StatusOr<TrackedFrame> answer = (*tracker)->Track(frame, templates, options);
    ASSERT_TRUE(answer.ok()) << answer.status();
    ASSERT_EQ(answer->result.detections.size(), 1u) << "frame " << i;
    const Detection& d = answer->result.detections[0];
    EXPECT_EQ(d.tracked, i > 0) << "frame " << i;
    tracked += d.tracked ? 1 : 0;
    EXPECT_TRUE(d.inlier_pairs.empty()) << "frame " << i;
    ASSERT_TRUE(d.pose.has_value()) << "frame " << i;
    EXPECT_LT(RotationErrorDeg(d.pose->rotation, r), kMaxRotationDeg) << "frame " << i;
    EXPECT_LT(cv::norm(d.pose->translation_mm - t) / cv::norm(t), kMaxTranslationFraction)
        << "frame " << i;
    EXPECT_LT(d.pose->reprojection_px, 2.0) << "frame " << i;
  }
  EXPECT_EQ(tracked, 7);
}

TEST_F(PoseTest, NoPoseWithoutPhysicalSize) {
  Template unsized = *template_;
  unsized.physical_size.reset();
  const cv::Matx33d h =
      TrueHomography(TestCamera(), testing::RotationXYZ(10, 0, 0), {0, 0, 300}, box_.size(), face_);
  const Template* templates[] = {&unsized};
  IdentifyOptions options;
  options.include_inlier_pairs = true;
  options.camera = TestCamera();
  const cv::Mat frame = ComposeScene(background_, box_, {h});
  absl::StatusOr<IdentifyResult> result = identifier_->Identify(frame, templates, options);
  ASSERT_TRUE(result.ok()) << result.status();
  ASSERT_EQ(result->detections.size(), 1u);
  EXPECT_FALSE(result->detections[0].pose.has_value());
  EXPECT_FALSE(result->detections[0].inlier_pairs.empty());
  EXPECT_FALSE(estimator_->Estimate(result->detections[0], unsized).ok());
  // A camera out of range is the caller's error.
  options.camera->fy = -1.0;
  EXPECT_EQ(identifier_->Identify(frame, templates, options).status().code(),
            absl::StatusCode::kInvalidArgument);
}

// Points of the face projected exactly, plus noise: a far module seen face on hardly shows the
// sign of its tilt (ambiguous); a near, strongly tilted one does not.
Detection SyntheticDetection(const Template& t, const cv::Matx33d& r, const cv::Vec3d& tv,
                             double noise_px) {
  Detection d;
  d.template_id = t.id;
  const cv::Matx33d h = TrueHomography(TestCamera(), r, tv, t.image_size, *t.physical_size);
  cv::RNG rng(7);
  for (int y = 0; y < 5; ++y) {
    for (int x = 0; x < 5; ++x) {
      const cv::Point2d p(t.image_size.width * (x + 0.5) / 5, t.image_size.height * (y + 0.5) / 5);
      const cv::Point2d q = MapPoints(h, {p})[0];
      d.inlier_pairs.emplace_back(cv::Point2f(p), cv::Point2f(q.x + rng.gaussian(noise_px),
                                                               q.y + rng.gaussian(noise_px)));
    }
  }
  // The homography a detection would have: fitted to those points.
  std::vector<cv::Point2f> from, to;
  for (const auto& [p, q] : d.inlier_pairs) {
    from.push_back(p);
    to.push_back(q);
  }
  d.homography = cv::Matx33d(cv::findHomography(from, to));
  return d;
}

TEST_F(PoseTest, AmbiguityFlag) {
  absl::StatusOr<Pose> far = estimator_->Estimate(
      SyntheticDetection(*template_, testing::RotationXYZ(3, 0, 0), {0, 0, 3000}, 0.5), *template_);
  ASSERT_TRUE(far.ok()) << far.status();
  EXPECT_TRUE(far->ambiguous);
  absl::StatusOr<Pose> near = estimator_->Estimate(
      SyntheticDetection(*template_, testing::RotationXYZ(40, 20, 0), {0, 0, 250}, 0.5),
      *template_);
  ASSERT_TRUE(near.ok()) << near.status();
  EXPECT_FALSE(near->ambiguous);
  EXPECT_LT(RotationErrorDeg(near->rotation, testing::RotationXYZ(40, 20, 0)), kMaxRotationDeg);
}

TEST(PoseValidation, BadCameraAndSize) {
  CameraIntrinsics camera = TestCamera();
  EXPECT_TRUE(ValidateCameraIntrinsics(camera).ok());
  camera.distortion = {0.1, 0.01, 0.0};
  EXPECT_EQ(ValidateCameraIntrinsics(camera).code(), absl::StatusCode::kInvalidArgument);
  camera.distortion = {0.1, 0.01, 0.0, 0.0, 0.001};
  EXPECT_TRUE(ValidateCameraIntrinsics(camera).ok());
  camera.fx = 0.0;
  EXPECT_EQ(ValidateCameraIntrinsics(camera).code(), absl::StatusCode::kInvalidArgument);
  EXPECT_FALSE(PoseEstimator::Create(PoseOptions(), camera).ok());
  camera = TestCamera();
  camera.cy = NAN;
  EXPECT_EQ(ValidateCameraIntrinsics(camera).code(), absl::StatusCode::kInvalidArgument);
  EXPECT_EQ(ValidatePhysicalSize({0.0, 10.0}).code(), absl::StatusCode::kInvalidArgument);
  EXPECT_EQ(ValidatePhysicalSize({10.0, INFINITY}).code(), absl::StatusCode::kInvalidArgument);
  EXPECT_TRUE(ValidatePhysicalSize({10.0, 5.0}).ok());
  PoseOptions options;
  options.ambiguity_ratio = 0.5;
  EXPECT_EQ(options.Validate().code(), absl::StatusCode::kInvalidArgument);
}

}  // namespace
}  // namespace iamri
