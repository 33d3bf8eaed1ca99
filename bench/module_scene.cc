#include "bench/module_scene.h"

#include <algorithm>
#include <cmath>
#include <opencv2/imgcodecs.hpp>
#include <opencv2/imgproc.hpp>

#include "absl/strings/str_cat.h"
#include "core/module.h"
#include "core/outline.h"

namespace iamri::bench {
namespace {

constexpr double kDegreesPerRadian = 180.0 / CV_PI;

// A face of the box: id, its axes in the module frame (x, y; z = x cross y points inwards), its
// centre and its size along x and y.
struct FaceSpec {
  const char* id;
  cv::Vec3d x;
  cv::Vec3d y;
  int center_axis;  // 0, 1, 2: the module axis its centre lies on.
  double sign;      // Which end of that axis.
  int width_axis;   // Module axes its width and height run along.
  int height_axis;
};

// Outside views: the face's right is x, its down is y.
const FaceSpec kFaces[] = {
    {"top", {1, 0, 0}, {0, -1, 0}, 2, 1.0, 0, 1},
    {"front", {0, 1, 0}, {0, 0, -1}, 0, 1.0, 1, 2},
    {"left", {-1, 0, 0}, {0, 0, -1}, 1, 1.0, 0, 2},
    {"right", {1, 0, 0}, {0, 0, -1}, 1, -1.0, 0, 2},
    {"back", {0, -1, 0}, {0, 0, -1}, 0, -1.0, 1, 2},
};

}  // namespace

cv::Matx33d FromAxes(const cv::Vec3d& x, const cv::Vec3d& y, const cv::Vec3d& z) {
  return cv::Matx33d(x[0], y[0], z[0], x[1], y[1], z[1], x[2], y[2], z[2]);
}

RigidTransform ForwardCameraMount(double pitch_down_deg, const cv::Vec3d& position_mm) {
  const double pitch = pitch_down_deg / kDegreesPerRadian;
  const cv::Vec3d z(std::cos(pitch), 0.0, -std::sin(pitch));
  const cv::Vec3d x(0.0, -1.0, 0.0);
  return {FromAxes(x, z.cross(x), z), position_mm};
}

absl::StatusOr<BoxModule> MakeBoxModule(const std::string& data_dir, int faces,
                                        const BoxModuleOptions& options) {
  if (faces < 3 || faces > 5 || static_cast<int>(options.textures.size()) < faces) {
    return absl::InvalidArgumentError(absl::StrCat("a box module has 3 to 5 faces, got ", faces));
  }
  const double extent[3] = {options.length_mm, options.width_mm, options.height_mm};
  BoxModule box;
  box.module.id = options.id;
  box.module.display_name = "generated box module";
  for (int f = 0; f < faces; ++f) {
    const FaceSpec& spec = kFaces[f];
    ModuleFace face;
    face.id = spec.id;
    face.template_id = FaceTemplateId(options.id, spec.id);
    face.placement.rotation = FromAxes(spec.x, spec.y, spec.x.cross(spec.y));
    face.placement.translation_mm[spec.center_axis] = spec.sign * extent[spec.center_axis] / 2.0;
    const PhysicalSize size{extent[spec.width_axis], extent[spec.height_axis]};
    const std::string path = absl::StrCat(data_dir, "/", options.textures[f]);
    const cv::Mat photo = cv::imread(path, cv::IMREAD_GRAYSCALE);
    if (photo.empty()) {
      return absl::NotFoundError(
          absl::StrCat("cannot read ", path, " (run scripts/fetch-data.sh)"));
    }
    box.images.push_back(CropToAspect(photo, {size.width_mm, size.height_mm}));
    box.sizes.push_back(size);
    box.module.faces.push_back(std::move(face));
  }
  return box;
}

RigidTransform LookAt(const cv::Vec3d& eye, const cv::Vec3d& target, double roll_deg) {
  // Camera axes in the module frame: z towards the target, x to the right, y down.
  const cv::Vec3d z = cv::normalize(target - eye);
  cv::Vec3d x = z.cross(cv::Vec3d(0, 0, 1));
  if (cv::norm(x) < 1e-9) x = cv::Vec3d(1, 0, 0);  // Looking straight down or up.
  x = cv::normalize(x);
  const cv::Vec3d y = z.cross(x);
  const double a = roll_deg / kDegreesPerRadian;
  const cv::Vec3d xr = std::cos(a) * x + std::sin(a) * y;
  const cv::Vec3d yr = -std::sin(a) * x + std::cos(a) * y;
  const RigidTransform camera_in_module{FromAxes(xr, yr, z), eye};  // Camera -> module frame.
  return Inverse(camera_in_module);
}

cv::Mat RenderModule(const BoxModule& box, const CameraModel& camera,
                     const RigidTransform& module_pose, const cv::Mat& background,
                     std::vector<FaceInView>* seen) {
  cv::Mat frame;
  cv::resize(background, frame, camera.frame, 0, 0, cv::INTER_AREA);
  frame.convertTo(frame, CV_32F);
  const cv::Matx33d k = camera.Intrinsics();
  struct Drawn {
    double depth;
    FaceInView view;
  };
  std::vector<Drawn> drawn;
  for (size_t f = 0; f < box.module.faces.size(); ++f) {
    const RigidTransform face_pose = Compose(module_pose, box.module.faces[f].placement);
    const cv::Vec3d center = face_pose.translation_mm;
    const cv::Vec3d inward(face_pose.rotation(0, 2), face_pose.rotation(1, 2),
                           face_pose.rotation(2, 2));
    // Turned towards the camera when the inward normal points away from it, along the ray.
    const double cosine = inward.dot(center) / cv::norm(center);
    if (!(cosine > 0.0) || center[2] <= 0.0) continue;
    const cv::Size image = box.images[f].size();
    const double sx = box.sizes[f].width_mm / image.width;
    const double sy = box.sizes[f].height_mm / image.height;
    const cv::Matx33d to_face(sx, 0, (0.5 - image.width / 2.0) * sx, 0, sy,
                              (0.5 - image.height / 2.0) * sy, 0, 0, 1);
    const cv::Matx33d& r = face_pose.rotation;
    const cv::Matx33d plane(r(0, 0), r(0, 1), center[0], r(1, 0), r(1, 1), center[1], r(2, 0),
                            r(2, 1), center[2]);
    cv::Matx33d h = k * plane * to_face;
    h *= 1.0 / h(2, 2);
    FaceInView view;
    view.face = static_cast<int>(f);
    view.incidence_deg = std::acos(std::min(1.0, cosine)) * kDegreesPerRadian;
    view.width_px = ModuleWidthPx(h, image);
    view.homography = h;
    drawn.push_back({center[2], view});
  }
  std::sort(drawn.begin(), drawn.end(),
            [](const Drawn& a, const Drawn& b) { return a.depth > b.depth; });
  seen->clear();
  const cv::Rect2d inside(0, 0, camera.frame.width, camera.frame.height);
  for (const Drawn& d : drawn) {
    CompositeFace(box.images[d.view.face], box.images[d.view.face].size(), d.view.homography,
                  &frame);
    const cv::Point2d c = PolygonCentroid(
        MapPoints(d.view.homography, RectangleOutline(box.images[d.view.face].size())));
    if (inside.contains(c)) seen->push_back(d.view);
  }
  cv::Mat gray;
  frame.convertTo(gray, CV_8U);
  return gray;
}

int FacesInView(const std::vector<FaceInView>& seen, double max_incidence_deg) {
  return static_cast<int>(std::count_if(seen.begin(), seen.end(), [&](const FaceInView& v) {
    return v.incidence_deg <= max_incidence_deg;
  }));
}

}  // namespace iamri::bench
