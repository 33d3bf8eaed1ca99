// Docking guidance (issue 35): what a docking controller steers by, from a module's pose in the
// camera frame and the camera's mounting on the observer (the body that carries the camera).
//
//   observer frame: x forward, y left, z up (the body's own, millimetres)
//   camera frame:   x right, y down, z forward (OpenCV's)
//   camera mount:   camera frame -> observer frame (x_observer = R x_camera + t)
//   module pose:    module frame -> camera frame
//   observer pose:  module frame -> observer frame = mount o module pose
//
// From the observer pose: distance_mm = |t|; bearing_deg = atan2(t_y, t_x) (positive to the
// left); elevation_deg = atan2(t_z, |t_xy|) (positive up); yaw_deg = atan2(R_yx, R_xx), the
// angle of the module's x axis about the observer's z from the observer's x.
#ifndef IAMRI_CORE_GUIDANCE_H_
#define IAMRI_CORE_GUIDANCE_H_

#include "core/types.h"

namespace iamri {

// The module frame in the observer frame.
RigidTransform ObserverPose(const RigidTransform& camera_mount, const Pose& module_pose);

// The guidance to a module at `observer_pose` (module frame -> observer frame).
Guidance GuidanceTo(const RigidTransform& observer_pose);

// Sets observer_pose and guidance of every module detection with a module pose.
void AddGuidance(const RigidTransform& camera_mount, std::vector<ModuleDetection>* modules);

}  // namespace iamri

#endif  // IAMRI_CORE_GUIDANCE_H_
