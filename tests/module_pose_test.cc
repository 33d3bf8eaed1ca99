// Module poses (core/module_pose.h) and guidance (core/guidance.h) on generated scenes: a box
// module with textured faces (bench/module_scene.h) rendered at known poses; the module id and
// the camera mount validated.
#include "core/module_pose.h"

#include <gtest/gtest.h>

#include <algorithm>
#include <cmath>
#include <memory>
#include <optional>
#include <vector>

#include "absl/strings/match.h"
#include "bench/module_scene.h"
#include "core/guidance.h"
#include "core/identifier.h"
#include "core/module.h"
#include "core/template_id.h"
#include "core/tracker.h"
#include "tests/scene.h"

namespace iamri {
namespace {

constexpr double kDegreesPerRadian = 180.0 / CV_PI;

double RotationErrorDeg(const cv::Matx33d& a, const cv::Matx33d& b) {
  const cv::Matx33d d = a.t() * b;
  const double c = std::clamp((cv::trace(d) - 1.0) / 2.0, -1.0, 1.0);
  return std::acos(c) * kDegreesPerRadian;
}

double TranslationErrorFraction(const cv::Vec3d& a, const cv::Vec3d& b) {
  return cv::norm(a - b) / cv::norm(b);
}

// The camera position around the box (module frame): `azimuth_deg` about z from the module's x,
// `elevation_deg` above its x-y plane, `distance_mm` from its centre.
cv::Vec3d Eye(double azimuth_deg, double elevation_deg, double distance_mm) {
  const double a = azimuth_deg / kDegreesPerRadian;
  const double e = elevation_deg / kDegreesPerRadian;
  return distance_mm * cv::Vec3d(std::cos(e) * std::cos(a), std::cos(e) * std::sin(a), std::sin(e));
}

class ModulePoseTest : public ::testing::Test {
 protected:
  void SetUp() override {
    absl::StatusOr<bench::BoxModule> box = bench::MakeBoxModule(IAMRI_DATA_DIR, 5);
    ASSERT_TRUE(box.ok()) << box.status();
    box_ = std::move(*box);
    background_ = testing::LoadPhoto("building.jpg");
    absl::StatusOr<Identifier> identifier = Identifier::Create(IdentifierOptions());
    ASSERT_TRUE(identifier.ok()) << identifier.status();
    identifier_.emplace(std::move(*identifier));
    for (size_t f = 0; f < box_.module.faces.size(); ++f) {
      absl::StatusOr<Template> t =
          identifier_->PrepareTemplate(box_.module.faces[f].template_id, box_.images[f]);
      ASSERT_TRUE(t.ok()) << t.status();
      t->physical_size = box_.sizes[f];
      templates_.push_back(std::make_unique<Template>(std::move(*t)));
    }
    module_ = std::make_shared<const Module>(box_.module);
    camera_.fx = camera_.fy = scene_camera_.focal_px;
    camera_.cx = (scene_camera_.frame.width - 1) / 2.0;
    camera_.cy = (scene_camera_.frame.height - 1) / 2.0;
  }

  std::vector<const Template*> Templates() const {
    std::vector<const Template*> out;
    for (const auto& t : templates_) out.push_back(t.get());
    return out;
  }

  // The frame of the box at `truth` and its identification with the module.
  IdentifyResult Identify(const RigidTransform& truth, std::optional<RigidTransform> mount = {},
                          std::vector<bench::FaceInView>* seen_out = nullptr) {
    std::vector<bench::FaceInView> seen;
    const cv::Mat frame = bench::RenderModule(box_, scene_camera_, truth, background_, &seen);
    if (seen_out != nullptr) *seen_out = seen;
    IdentifyOptions options;
    options.camera = camera_;
    options.modules = {module_};
    options.camera_mount = mount;
    absl::StatusOr<IdentifyResult> result = identifier_->Identify(frame, Templates(), options);
    EXPECT_TRUE(result.ok()) << result.status();
    return result.ok() ? *std::move(result) : IdentifyResult();
  }

  // The face `face` detection's own pose carried through its placement: the module pose a
  // user gets from one face.
  RigidTransform FromFace(const ModuleDetection& m, size_t i) const {
    const auto face = std::find_if(box_.module.faces.begin(), box_.module.faces.end(),
                                   [&](const ModuleFace& f) { return f.id == m.faces[i]; });
    return Compose(ToRigidTransform(*m.face_detections[i].pose), Inverse(face->placement));
  }

  // A stream of the module's left side (425 x 180 mm) about 110 px wide, 2.4 m away, seen within
  // about 10 degrees of straight on while the observer circles slowly, tracked by `identifier`:
  // per frame after the first `settle`, the module pose's rotation error and ambiguity. The
  // face's two planar solutions lie some 15-20 degrees apart and explain its points about equally
  // well, frame by frame.
  struct StreamPose {
    double rotation_error_deg;
    bool ambiguous;
  };
  std::vector<StreamPose> Stream(const Identifier& identifier, int frames, int settle) {
    std::vector<StreamPose> out;
    absl::StatusOr<std::unique_ptr<Tracker>> tracker =
        Tracker::Create(&identifier, TrackerOptions());
    EXPECT_TRUE(tracker.ok()) << tracker.status();
    if (!tracker.ok()) return out;
    for (int i = 0; i < frames; ++i) {
      const RigidTransform truth =
          bench::LookAt(Eye(83.0 + 0.2 * i, 7.0, 2450.0 - 1.5 * i), {0, 20, 0}, 1.0);
      std::vector<bench::FaceInView> seen;
      const cv::Mat frame = bench::RenderModule(box_, scene_camera_, truth, background_, &seen);
      IdentifyOptions options;
      options.camera = camera_;
      options.modules = {module_};
      absl::StatusOr<TrackedFrame> tracked = (*tracker)->Track(frame, Templates(), options);
      EXPECT_TRUE(tracked.ok()) << tracked.status();
      if (!tracked.ok() || i < settle) continue;
      const std::vector<ModuleDetection>& modules = tracked->result.modules;
      EXPECT_EQ(modules.size(), 1u) << "frame " << i;
      if (modules.size() != 1 || !modules.front().module_pose) {
        ADD_FAILURE() << "frame " << i << " has no module pose";
        continue;
      }
      const Pose& pose = *modules.front().module_pose;
      out.push_back({RotationErrorDeg(pose.rotation, truth.rotation), pose.ambiguous});
    }
    return out;
  }

  bench::BoxModule box_;
  cv::Mat background_;
  std::optional<Identifier> identifier_;
  std::vector<std::unique_ptr<Template>> templates_;
  std::shared_ptr<const Module> module_;
  bench::CameraModel scene_camera_;
  CameraIntrinsics camera_;
};

TEST_F(ModulePoseTest, TwoFacesGiveABetterPoseThanTheBetterFaceAlone) {
  // Views between two faces, 1.2-1.8 m away: front and left, left and back, back and right,
  // right and front, each seen at about 45 degrees.
  double joint_sum = 0.0, best_face_sum = 0.0;
  int views = 0;
  for (double azimuth : {45.0, 135.0, 225.0, 315.0}) {
    for (double distance : {1200.0, 1800.0}) {
      const RigidTransform truth = bench::LookAt(Eye(azimuth, 10.0, distance), {0, 0, 0}, 3.0);
      const IdentifyResult result = Identify(truth);
      ASSERT_EQ(result.modules.size(), 1u) << azimuth << " " << distance;
      const ModuleDetection& m = result.modules.front();
      EXPECT_EQ(m.module_id, "crm-box");
      ASSERT_GE(m.faces.size(), 2u) << azimuth << " " << distance;
      ASSERT_TRUE(m.module_pose.has_value());
      EXPECT_FALSE(m.module_pose->ambiguous) << azimuth << " " << distance;
      const double joint = RotationErrorDeg(m.module_pose->rotation, truth.rotation);
      double best_face = 1e9;
      for (size_t i = 0; i < m.faces.size(); ++i) {
        ASSERT_TRUE(m.face_detections[i].pose.has_value());
        best_face = std::min(best_face, RotationErrorDeg(FromFace(m, i).rotation, truth.rotation));
      }
      EXPECT_LT(joint, 0.5) << azimuth << " " << distance;
      EXPECT_LT(TranslationErrorFraction(m.module_pose->translation_mm, truth.translation_mm),
                0.01);
      joint_sum += joint;
      best_face_sum += best_face;
      ++views;
    }
  }
  ASSERT_EQ(views, 8);
  // At least as good as the better face alone, over the views.
  EXPECT_LE(joint_sum, best_face_sum)
      << "joint " << joint_sum / views << " deg, better face " << best_face_sum / views << " deg";
}

TEST_F(ModulePoseTest, OneFaceIsCarriedThroughItsPlacement) {
  // Straight at the front face, 1.5 m away: only it in view.
  const RigidTransform truth = bench::LookAt(Eye(0.0, 8.0, 1500.0), {0, 0, 0}, -4.0);
  std::vector<bench::FaceInView> seen;
  const IdentifyResult result = Identify(truth, std::nullopt, &seen);
  ASSERT_EQ(result.modules.size(), 1u);
  const ModuleDetection& m = result.modules.front();
  ASSERT_EQ(m.faces, std::vector<std::string>{"front"});
  ASSERT_TRUE(m.module_pose.has_value());
  // One face seen nearly straight on, about 110 px wide: its tilt rests on a fraction of a
  // pixel of perspective.
  EXPECT_LT(RotationErrorDeg(m.module_pose->rotation, truth.rotation), 1.5);
  EXPECT_LT(TranslationErrorFraction(m.module_pose->translation_mm, truth.translation_mm), 0.01);
  EXPECT_TRUE(result.detections.empty());  // The face's detection is the module's.
  EXPECT_FALSE(m.observer_pose.has_value());
  EXPECT_FALSE(m.guidance.has_value());
}

TEST_F(ModulePoseTest, StreamOfAFarFaceSettlesOnItsTruePlanarSolution) {
  const std::vector<StreamPose> poses = Stream(*identifier_, 30, 5);
  ASSERT_EQ(poses.size(), 25u);
  double worst = 0.0;
  int ambiguous = 0;
  for (const StreamPose& p : poses) {
    worst = std::max(worst, p.rotation_error_deg);
    ambiguous += p.ambiguous;
  }
  // Never the other planar solution, and (nearly) never ambiguous after the first frames.
  EXPECT_LT(worst, 3.0);
  EXPECT_LE(ambiguous, 1);
}

TEST_F(ModulePoseTest, RealignmentBandKeepsAFarFacesBorder) {
  // The same stream with the realignment's ECC band (ModulePoseOptions::realign_border_px) and
  // with the detection's wider band (RefinementOptions::border_px): a small face's perspective
  // shows most at its border, and the wider band leaves that out.
  IdentifierOptions wide_options;
  wide_options.module_pose.realign_border_px = wide_options.refinement.border_px;
  ASSERT_GT(wide_options.module_pose.realign_border_px,
            IdentifierOptions().module_pose.realign_border_px);
  absl::StatusOr<Identifier> wide = Identifier::Create(wide_options);
  ASSERT_TRUE(wide.ok()) << wide.status();
  const auto mean_error = [](const std::vector<StreamPose>& poses) {
    double sum = 0.0;
    for (const StreamPose& p : poses) sum += p.rotation_error_deg;
    return poses.empty() ? 1e9 : sum / static_cast<double>(poses.size());
  };
  const std::vector<StreamPose> narrow_poses = Stream(*identifier_, 20, 5);
  const std::vector<StreamPose> wide_poses = Stream(*wide, 20, 5);
  ASSERT_EQ(narrow_poses.size(), 15u);
  ASSERT_EQ(wide_poses.size(), 15u);
  std::vector<double> errors;
  for (const StreamPose& p : narrow_poses) errors.push_back(p.rotation_error_deg);
  std::sort(errors.begin(), errors.end());
  // Within a degree in most frames (the face's tilt rests on a fraction of a pixel).
  EXPECT_LT(errors[errors.size() / 2], 1.0);
  EXPECT_LT(mean_error(narrow_poses), mean_error(wide_poses))
      << "narrow band " << mean_error(narrow_poses) << " deg, wide "
      << mean_error(wide_poses) << " deg";
}

TEST(ModulePoseOptionsTest, BadOptionsAreRefused) {
  ModulePoseOptions options;
  EXPECT_TRUE(options.Validate().ok());
  options.realign_border_px = -1;
  EXPECT_TRUE(absl::StrContains(options.Validate().message(), "realign_border_px"));
  options = ModulePoseOptions();
  options.fit_point_area_px = 0.0;
  EXPECT_TRUE(absl::StrContains(options.Validate().message(), "fit_point_area_px"));
}

TEST_F(ModulePoseTest, MountedCameraGuidanceMatchesTruth) {
  // The camera on the observer: 300 mm up, 120 mm forward, looking forward and 15 degrees down
  // (observer x forward, y left, z up; camera x right, y down, z forward).
  const RigidTransform mount = bench::ForwardCameraMount(15.0, {120.0, 0.0, 300.0});
  // The module 2 m ahead, 0.5 m to the left and 0.3 m below the observer's origin, turned by 30
  // degrees about the vertical: its front and left faces are in view.
  const double yaw = 30.0 / kDegreesPerRadian;
  RigidTransform module_in_observer;
  module_in_observer.rotation =
      cv::Matx33d(std::cos(yaw), -std::sin(yaw), 0, std::sin(yaw), std::cos(yaw), 0, 0, 0, 1);
  module_in_observer.translation_mm = {2000.0, 500.0, -300.0};
  // The module faces the observer with its front: turn it round.
  const cv::Matx33d half_turn(-1, 0, 0, 0, -1, 0, 0, 0, 1);
  module_in_observer.rotation = module_in_observer.rotation * half_turn;
  const RigidTransform truth = Compose(Inverse(mount), module_in_observer);

  const IdentifyResult result = Identify(truth, mount);
  ASSERT_EQ(result.modules.size(), 1u);
  const ModuleDetection& m = result.modules.front();
  ASSERT_TRUE(m.guidance.has_value());
  ASSERT_TRUE(m.observer_pose.has_value());
  const cv::Vec3d t = module_in_observer.translation_mm;
  const double distance = cv::norm(t);
  const double bearing = std::atan2(500.0, 2000.0) * kDegreesPerRadian;
  const double elevation = std::atan2(-300.0, std::hypot(2000.0, 500.0)) * kDegreesPerRadian;
  const double true_yaw = 30.0 + 180.0 - 360.0;  // The module's x points back at the observer.
  EXPECT_NEAR(m.guidance->distance_mm, distance, 0.005 * distance);
  EXPECT_NEAR(m.guidance->bearing_deg, bearing, 0.3);
  EXPECT_NEAR(m.guidance->elevation_deg, elevation, 0.3);
  EXPECT_NEAR(m.guidance->yaw_deg, true_yaw, 1.0);
  EXPECT_LT(RotationErrorDeg(m.observer_pose->rotation, module_in_observer.rotation), 1.0);
}

TEST(GuidanceTest, FollowsTheObserverFrame) {
  RigidTransform observer_pose;
  observer_pose.translation_mm = {1000.0, 1000.0, 0.0};  // Ahead and to the left.
  const double a = 90.0 / kDegreesPerRadian;
  observer_pose.rotation = cv::Matx33d(std::cos(a), -std::sin(a), 0, std::sin(a), std::cos(a), 0, 0,
                                       0, 1);  // The module's x points left.
  const Guidance g = GuidanceTo(observer_pose);
  EXPECT_NEAR(g.distance_mm, std::sqrt(2.0) * 1000.0, 1e-9);
  EXPECT_NEAR(g.bearing_deg, 45.0, 1e-9);
  EXPECT_NEAR(g.elevation_deg, 0.0, 1e-9);
  EXPECT_NEAR(g.yaw_deg, 90.0, 1e-9);
  observer_pose.translation_mm = {1000.0, 0.0, 1000.0};  // Ahead and above.
  EXPECT_NEAR(GuidanceTo(observer_pose).elevation_deg, 45.0, 1e-9);
  EXPECT_NEAR(GuidanceTo(observer_pose).bearing_deg, 0.0, 1e-9);
}

TEST_F(ModulePoseTest, WithoutACameraTheModuleIsNamedWithoutAPose) {
  const RigidTransform truth = bench::LookAt(Eye(315.0, 10.0, 1200.0), {0, 0, 0}, 0.0);
  std::vector<bench::FaceInView> seen;
  const cv::Mat frame = bench::RenderModule(box_, scene_camera_, truth, background_, &seen);
  IdentifyOptions options;
  options.modules = {module_};
  absl::StatusOr<IdentifyResult> result = identifier_->Identify(frame, Templates(), options);
  ASSERT_TRUE(result.ok()) << result.status();
  ASSERT_EQ(result->modules.size(), 1u);
  EXPECT_GE(result->modules.front().faces.size(), 2u);
  EXPECT_FALSE(result->modules.front().module_pose.has_value());
}

TEST(ModuleRulesTest, ModuleIdIsValidatedLikeATemplateId) {
  Module module;
  module.faces.push_back({"top", "crm.top", {}});
  for (const char* id : {"crm-07", "a", "crm_7.b"}) {
    module.id = id;
    EXPECT_TRUE(ValidateModule(module).ok()) << id;
    EXPECT_TRUE(ValidateTemplateId(id).ok()) << id;
  }
  for (const std::string& id : {std::string(""), std::string("-crm"), std::string("crm 07"),
                                std::string(65, 'm'), std::string("crm/07")}) {
    module.id = id;
    const absl::Status status = ValidateModule(module);
    EXPECT_EQ(status.code(), absl::StatusCode::kInvalidArgument) << id;
    // The same rule's message.
    EXPECT_TRUE(absl::StrContains(status.message(), ValidateTemplateId(id).message())) << id;
  }
  module.id = "crm";
  module.faces.push_back({"top", "crm.top2", {}});
  EXPECT_TRUE(absl::StrContains(ValidateModule(module).message(), "given twice"));
  module.faces.pop_back();
  module.faces[0].placement.rotation = cv::Matx33d(1, 0, 0, 0, 1, 0, 0, 0, -1);  // A reflection.
  EXPECT_EQ(ValidateModule(module).code(), absl::StatusCode::kInvalidArgument);
}

TEST_F(ModulePoseTest, BadModulesAndMountsAreRefused) {
  IdentifyOptions options;
  Module bad = box_.module;
  bad.id = "bad id";
  options.modules = {std::make_shared<const Module>(bad)};
  const cv::Mat frame(scene_camera_.frame, CV_8U, cv::Scalar(128));
  EXPECT_EQ(identifier_->Identify(frame, Templates(), options).status().code(),
            absl::StatusCode::kInvalidArgument);
  options.modules = {module_};
  RigidTransform mount;
  mount.rotation = cv::Matx33d(2, 0, 0, 0, 1, 0, 0, 0, 1);
  options.camera_mount = mount;
  const absl::Status status = identifier_->Identify(frame, Templates(), options).status();
  EXPECT_EQ(status.code(), absl::StatusCode::kInvalidArgument);
  EXPECT_TRUE(absl::StrContains(status.message(), "camera mount")) << status;
}

}  // namespace
}  // namespace iamri
