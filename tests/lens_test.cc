// The lens stage (core/lens.h) on generated images: the T265's fisheye model against the
// bench's own statement of it (bench/synthetic.h), the rectified image against a pinhole
// rendering of the same face, and identification through the lens on a frame rendered per
// pixel through it.
#include "core/lens.h"

#include <gtest/gtest.h>

#include <cmath>
#include <opencv2/imgproc.hpp>

#include "bench/synthetic.h"
#include "core/identifier.h"
#include "core/outline.h"
#include "core/tracker.h"
#include "tests/scene.h"

namespace iamri {
namespace {

using bench::FisheyeCamera;

CameraIntrinsics T265() {
  const FisheyeCamera lens;
  CameraIntrinsics camera{lens.fx,
                          lens.fy,
                          lens.cx,
                          lens.cy,
                          LensModel::kFisheye,
                          {lens.k[0], lens.k[1], lens.k[2], lens.k[3]}};
  return camera;
}

double RotationErrorDeg(const cv::Matx33d& a, const cv::Matx33d& b) {
  const double c = std::clamp((cv::trace(a.t() * b) - 1.0) / 2.0, -1.0, 1.0);
  return std::acos(c) * 180.0 / CV_PI;
}

TEST(LensTest, ValidatesEachModelsCoefficients) {
  CameraIntrinsics camera = T265();
  EXPECT_TRUE(ValidateCameraIntrinsics(camera).ok());
  camera.distortion.push_back(0.0);
  EXPECT_EQ(ValidateCameraIntrinsics(camera).code(), absl::StatusCode::kInvalidArgument);
  camera.lens = LensModel::kPinhole;
  EXPECT_TRUE(ValidateCameraIntrinsics(camera).ok());  // plumb_bob's 5.
  camera.distortion.assign(8, 0.01);
  EXPECT_TRUE(ValidateCameraIntrinsics(camera).ok());  // rational_polynomial's 8.
  camera.distortion.assign(6, 0.01);
  EXPECT_EQ(ValidateCameraIntrinsics(camera).code(), absl::StatusCode::kInvalidArgument);
  LensOptions options;
  options.max_field_angle_deg = 90.0;
  EXPECT_EQ(options.Validate().code(), absl::StatusCode::kInvalidArgument);
}

TEST(LensTest, HasLensOnlyWhenTheCameraBends) {
  CameraIntrinsics camera{600, 600, 424, 400, LensModel::kPinhole, {}};
  EXPECT_FALSE(HasLens(camera));
  camera.distortion = {0.0, 0.0, 0.0, 0.0};
  EXPECT_FALSE(HasLens(camera));
  EXPECT_EQ(Lens::Create(camera, {848, 800}).status().code(), absl::StatusCode::kInvalidArgument);
  camera.distortion = {-0.1, 0.0, 0.0, 0.0};
  EXPECT_TRUE(HasLens(camera));
  EXPECT_TRUE(HasLens(T265()));
}

TEST(LensTest, FisheyeMatchesTheLensModelBothWays) {
  const FisheyeCamera model;
  absl::StatusOr<Lens> lens = Lens::Create(T265(), model.frame);
  ASSERT_TRUE(lens.ok()) << lens.status();
  // The canvas reaches beyond the frame (a pinhole image grows as tan(angle)).
  EXPECT_GT(lens->canvas_size().width, 3 * model.frame.width / 2);
  const cv::Point2d offset = lens->canvas_offset();
  std::vector<cv::Point2d> canvas_points;
  std::vector<cv::Point2d> expected;
  for (double angle_deg : {0.0, 20.0, 45.0, 65.0}) {
    for (double azimuth_deg = 0.0; azimuth_deg < 360.0; azimuth_deg += 40.0) {
      const double theta = angle_deg * CV_PI / 180.0, phi = azimuth_deg * CV_PI / 180.0;
      const cv::Vec3d ray(std::sin(theta) * std::cos(phi), std::sin(theta) * std::sin(phi),
                          std::cos(theta));
      canvas_points.emplace_back(model.fx * ray[0] / ray[2] + model.cx + offset.x,
                                 model.fy * ray[1] / ray[2] + model.cy + offset.y);
      expected.push_back(model.Project(ray));
    }
  }
  const std::vector<cv::Point2d> distorted = lens->Distort(canvas_points);
  std::vector<cv::Point2f> raw;
  for (size_t i = 0; i < distorted.size(); ++i) {
    EXPECT_LT(cv::norm(distorted[i] - expected[i]), 1e-6) << i;
    raw.emplace_back(distorted[i]);
  }
  std::vector<bool> valid;
  const std::vector<cv::Point2f> back = lens->Undistort(raw, &valid);
  for (size_t i = 0; i < back.size(); ++i) {
    EXPECT_TRUE(valid[i]) << i;
    EXPECT_LT(cv::norm(cv::Point2d(back[i]) - canvas_points[i]), 0.01) << i;
  }
  // A frame corner lies outside the lens's image: no ray, not kept.
  lens->Undistort({cv::Point2f(0.0f, 0.0f)}, &valid);
  EXPECT_FALSE(valid[0]);
}

TEST(LensTest, RectifiedImageIsThePinholeView) {
  const FisheyeCamera model;
  const cv::Mat face = testing::LoadPhoto("box.png");
  const bench::ModuleGeometry module;
  const cv::Matx33d rotation = testing::RotationXYZ(20.0, -30.0, 15.0);
  const cv::Vec3d translation(300.0, -150.0, 900.0);  // About 21 degrees off axis.
  cv::Mat raw(model.frame, CV_32F, cv::Scalar(0));
  bench::CompositeFaceThroughLens(face, model, module, rotation, translation, &raw);
  absl::StatusOr<Lens> lens = Lens::Create(T265(), model.frame);
  ASSERT_TRUE(lens.ok()) << lens.status();
  cv::Mat raw8;
  raw.convertTo(raw8, CV_8U);
  const cv::Mat rectified = lens->Rectify(raw8);
  ASSERT_EQ(rectified.size(), lens->canvas_size());
  // The same face through the canvas's pinhole.
  const CameraIntrinsics& c = lens->canvas_camera();
  const cv::Matx33d h = testing::PoseHomography(CameraMatrix(c), rotation, translation, face.size(),
                                                {module.width_mm, module.height_mm});
  cv::Mat pinhole;
  cv::warpPerspective(face, pinhole, cv::Mat(h), lens->canvas_size(), cv::INTER_AREA);
  // Compared inside the face, away from its edge.
  cv::Mat inside = cv::Mat::zeros(lens->canvas_size(), CV_8U);
  std::vector<cv::Point> polygon;
  for (const cv::Point2d& p : testing::TrueOutline(face.size(), h)) polygon.emplace_back(p);
  cv::fillConvexPoly(inside, polygon, cv::Scalar(255));
  cv::erode(inside, inside, cv::Mat(), cv::Point(-1, -1), 4);
  cv::Mat a, b;
  cv::GaussianBlur(rectified, a, cv::Size(5, 5), 1.5);
  cv::GaussianBlur(pinhole, b, cv::Size(5, 5), 1.5);
  cv::Mat difference;
  cv::absdiff(a, b, difference);
  EXPECT_LT(cv::mean(difference, inside)[0], 8.0);
}

class FisheyeIdentifyTest : public ::testing::Test {
 protected:
  void SetUp() override {
    face_ = testing::LoadPhoto("box.png");
    const cv::Mat background = testing::LoadPhoto("building.jpg");
    cv::Mat scene;
    cv::resize(background, scene, model_.frame);
    scene.convertTo(frame_, CV_32F);
    rotation_ = testing::RotationXYZ(-15.0, 25.0, 30.0);
    // The face's centre 40 degrees off axis, 700 mm away.
    translation_ = cv::Vec3d(-450.0, 330.0, 700.0);
    bench::CompositeFaceThroughLens(face_, model_, module_, rotation_, translation_, &frame_);
    frame_.convertTo(frame_, CV_8U);
    absl::StatusOr<Identifier> identifier = Identifier::Create(IdentifierOptions());
    ASSERT_TRUE(identifier.ok());
    identifier_.emplace(*std::move(identifier));
    absl::StatusOr<Template> t = identifier_->PrepareTemplate("box", face_);
    ASSERT_TRUE(t.ok()) << t.status();
    t->physical_size = PhysicalSize{module_.width_mm, module_.height_mm};
    template_.emplace(*std::move(t));
  }

  const FisheyeCamera model_;
  const bench::ModuleGeometry module_;
  cv::Mat face_;
  cv::Mat frame_;
  cv::Matx33d rotation_;
  cv::Vec3d translation_;
  std::optional<Identifier> identifier_;
  std::optional<Template> template_;
};

TEST_F(FisheyeIdentifyTest, PosesAndOutlinesInTheLensGeometry) {
  IdentifyOptions options;
  options.camera = T265();
  const Template* templates[] = {&*template_};
  absl::StatusOr<IdentifyResult> result = identifier_->Identify(frame_, templates, options);
  ASSERT_TRUE(result.ok()) << result.status();
  ASSERT_EQ(result->detections.size(), 1u);
  const Detection& d = result->detections[0];
  ASSERT_TRUE(d.pose.has_value());
  EXPECT_LT(RotationErrorDeg(d.pose->rotation, rotation_), 2.0);
  EXPECT_LT(cv::norm(d.pose->translation_mm - translation_) / cv::norm(translation_), 0.02);
  // The homography is the rectified image's (the camera's own fx, fy, cx, cy).
  const cv::Matx33d truth =
      testing::PoseHomography(CameraMatrix(T265()), rotation_, translation_, face_.size(),
                              {module_.width_mm, module_.height_mm});
  const std::vector<cv::Point2d> found = MapPoints(d.homography, RectangleOutline(face_.size()));
  const std::vector<cv::Point2d> expected = testing::TrueOutline(face_.size(), truth);
  for (size_t i = 0; i < 4; ++i) EXPECT_LT(cv::norm(found[i] - expected[i]), 4.0) << i;
  // The outline is bent as the lens bends the face's edges: every sample lies on the true
  // curve, the corners among them.
  ASSERT_GT(d.outline.size(), 40u);
  const std::vector<cv::Point2d> curve =
      bench::OutlineThroughLens(model_, module_, rotation_, translation_, 400);
  for (const cv::Point2d& p : d.outline) {
    double nearest = 1e9;
    for (const cv::Point2d& q : curve) nearest = std::min(nearest, cv::norm(p - q));
    EXPECT_LT(nearest, 3.0) << p;
  }
  const cv::Point2d corner = model_.Project(
      rotation_ * cv::Vec3d(-module_.width_mm / 2, -module_.height_mm / 2, 0) + translation_);
  EXPECT_LT(cv::norm(d.outline.front() - corner), 3.0);
  // The centre: the centroid of the outline in the rectified image (eqs. 11-12), as the lens
  // shows it.
  absl::StatusOr<Lens> lens = Lens::Create(T265(), model_.frame);
  ASSERT_TRUE(lens.ok());
  const cv::Point2d offset = lens->canvas_offset();
  std::vector<cv::Point2d> on_canvas;
  for (const cv::Point2d& p : expected) on_canvas.push_back(p + offset);
  EXPECT_LT(cv::norm(d.center - lens->Distort({PolygonCentroid(on_canvas)}).front()), 3.0);
}

TEST_F(FisheyeIdentifyTest, WithoutALensNothingChanges) {
  const Template* templates[] = {&*template_};
  IdentifyOptions pinhole;
  pinhole.camera =
      CameraIntrinsics{model_.fx, model_.fy, model_.cx, model_.cy, LensModel::kPinhole, {}};
  IdentifyOptions zeros = pinhole;
  zeros.camera->distortion = {0.0, 0.0, 0.0, 0.0, 0.0};
  absl::StatusOr<IdentifyResult> a = identifier_->Identify(frame_, templates, pinhole);
  absl::StatusOr<IdentifyResult> b = identifier_->Identify(frame_, templates, zeros);
  ASSERT_TRUE(a.ok() && b.ok());
  ASSERT_EQ(a->detections.size(), b->detections.size());
  for (size_t i = 0; i < a->detections.size(); ++i) {
    EXPECT_EQ(a->detections[i].outline, b->detections[i].outline);
    EXPECT_EQ(a->detections[i].inliers, b->detections[i].inliers);
  }
  EXPECT_EQ(a->timings.lens_ms, 0.0);
}

// A stream through the fisheye: the frames after the first are followed by their track on the
// rectified image, and reported in the frame with their poses.
TEST_F(FisheyeIdentifyTest, TracksThroughTheLens) {
  const cv::Mat background = testing::LoadPhoto("building.jpg");
  absl::StatusOr<std::unique_ptr<Tracker>> tracker =
      Tracker::Create(&*identifier_, TrackerOptions());
  ASSERT_TRUE(tracker.ok());
  IdentifyOptions options;
  options.camera = T265();
  const Template* templates[] = {&*template_};
  for (int i = 0; i < 3; ++i) {
    const cv::Vec3d t = translation_ + cv::Vec3d(12.0 * i, -6.0 * i, 0.0);
    cv::Mat frame;
    cv::resize(background, frame, model_.frame);
    frame.convertTo(frame, CV_32F);
    bench::CompositeFaceThroughLens(face_, model_, module_, rotation_, t, &frame);
    frame.convertTo(frame, CV_8U);
    absl::StatusOr<TrackedFrame> tracked = (*tracker)->Track(frame, templates, options);
    ASSERT_TRUE(tracked.ok()) << tracked.status();
    ASSERT_EQ(tracked->result.detections.size(), 1u) << i;
    const Detection& d = tracked->result.detections[0];
    EXPECT_EQ(d.tracked, i > 0) << i;
    ASSERT_TRUE(d.pose.has_value()) << i;
    EXPECT_LT(RotationErrorDeg(d.pose->rotation, rotation_), 2.0) << i;
    EXPECT_LT(cv::norm(d.pose->translation_mm - t) / cv::norm(t), 0.02) << i;
    EXPECT_LT(cv::norm(d.center - model_.Project(t)), 15.0) << i;
    EXPECT_GT(d.outline.size(), 40u) << i;
  }
}

}  // namespace
}  // namespace iamri
