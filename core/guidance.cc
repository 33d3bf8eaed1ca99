#include "core/guidance.h"

#include <cmath>

#include "core/module.h"

namespace iamri {
namespace {

constexpr double kDegreesPerRadian = 180.0 / CV_PI;

}  // namespace

RigidTransform ObserverPose(const RigidTransform& camera_mount, const Pose& module_pose) {
  return Compose(camera_mount, ToRigidTransform(module_pose));
}

Guidance GuidanceTo(const RigidTransform& observer_pose) {
  const cv::Vec3d& t = observer_pose.translation_mm;
  const cv::Matx33d& r = observer_pose.rotation;
  Guidance g;
  g.distance_mm = cv::norm(t);
  g.bearing_deg = std::atan2(t[1], t[0]) * kDegreesPerRadian;
  g.elevation_deg = std::atan2(t[2], std::hypot(t[0], t[1])) * kDegreesPerRadian;
  g.yaw_deg = std::atan2(r(1, 0), r(0, 0)) * kDegreesPerRadian;
  return g;
}

void AddGuidance(const RigidTransform& camera_mount, std::vector<ModuleDetection>* modules) {
  for (ModuleDetection& m : *modules) {
    if (!m.module_pose) continue;
    m.observer_pose = ObserverPose(camera_mount, *m.module_pose);
    m.guidance = GuidanceTo(*m.observer_pose);
  }
}

}  // namespace iamri
