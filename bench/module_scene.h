// The generated module of issue 35's bench and tests: a box of 425 x 270 x 180 mm (a chain-type
// module), with 3 to 5 textured faces (real photographs of Debian's opencv-doc, one per face),
// seen through a pinhole camera (CameraModel) from any viewpoint. Faces are rendered far to near,
// those turned away from the camera not at all, so that the faces hide one another as a solid
// box's do; truth per frame is the module pose and which faces are in view.
//
// Module frame: origin at the box's centre, x along its length (425 mm, "forward"), y along its
// width (270 mm, to the left), z up (180 mm). The faces, in order: top (z = +90), front (x =
// +212.5), left (y = +135), right (y = -135), back (x = -212.5); each face frame as core's:
// origin at the face's centre, x along the image's columns, y along its rows (down the face as
// seen from outside: -z on the sides, -y on the top), z into the body.
#ifndef IAMRI_BENCH_MODULE_SCENE_H_
#define IAMRI_BENCH_MODULE_SCENE_H_

#include <opencv2/core.hpp>
#include <string>
#include <vector>

#include "absl/status/statusor.h"
#include "bench/synthetic.h"
#include "core/types.h"

namespace iamri::bench {

struct BoxModuleOptions {
  double length_mm = 425.0;
  double width_mm = 270.0;
  double height_mm = 180.0;
  std::string id = "crm-box";
  // One photograph per face, in the face order above (opencv-doc file names); none of them a
  // background of the module bench.
  std::vector<std::string> textures = {"graf1.png", "box.png", "starry_night.jpg", "messi5.jpg",
                                       "fruits.jpg"};
};

struct BoxModule {
  Module module;                    // Template ids FaceTemplateId(id, face id).
  std::vector<PhysicalSize> sizes;  // Per face.
  // Per face: the photograph cropped to the face's aspect (8-bit gray), both the template the
  // identifier is given and the texture the renderer draws.
  std::vector<cv::Mat> images;
};

// The box with its first `faces` (3 to 5) faces; InvalidArgument / NotFound otherwise.
absl::StatusOr<BoxModule> MakeBoxModule(const std::string& data_dir, int faces,
                                        const BoxModuleOptions& options = {});

// A face as a frame shows it.
struct FaceInView {
  int face = 0;                // Index into module.faces.
  double incidence_deg = 0.0;  // Between the face's outward normal and the ray to its centre.
  double width_px = 0.0;       // Mean length of its top and bottom edges in the frame.
  cv::Matx33d homography;      // Template pixels -> frame pixels.
};

// The camera that looks from `eye` (module frame, mm) at `target` (module frame), with the
// frame's rows running down along the module's -z as seen (roll 0) turned by `roll_deg`:
// the module frame in the camera frame.
RigidTransform LookAt(const cv::Vec3d& eye, const cv::Vec3d& target, double roll_deg);

// The rotation whose columns are `x`, `y`, `z` (a frame's axes given in another).
cv::Matx33d FromAxes(const cv::Vec3d& x, const cv::Vec3d& y, const cv::Vec3d& z);

// A camera mounted on an observer (observer frame: x forward, y left, z up) at `position_mm`,
// looking forward and `pitch_down_deg` down, level (its x axis the observer's -y): the camera
// frame in the observer frame.
RigidTransform ForwardCameraMount(double pitch_down_deg, const cv::Vec3d& position_mm);

// `background` (gray, any size; resized to fill the frame) with the module drawn at
// `module_pose` (module frame -> camera frame): the faces turned towards the camera, far to
// near; `seen` receives them (those whose centre lies in the frame). 8-bit gray.
cv::Mat RenderModule(const BoxModule& box, const CameraModel& camera,
                     const RigidTransform& module_pose, const cv::Mat& background,
                     std::vector<FaceInView>* seen);

// Faces of `seen` that count as in view: facing the camera within `max_incidence_deg`.
int FacesInView(const std::vector<FaceInView>& seen, double max_incidence_deg);

}  // namespace iamri::bench

#endif  // IAMRI_BENCH_MODULE_SCENE_H_
