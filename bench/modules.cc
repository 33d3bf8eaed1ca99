// The module bench (issue 35): a generated box module (bench/module_scene.h: 425 x 270 x 180 mm,
// 5 faces textured with opencv-doc photographs) seen from viewpoints all around it, 0.5-3.4 m
// away, through the envelope sets' camera (848 x 800, f = 620 px) mounted on an observer; truth
// per frame is the module pose and the guidance. Each frame is identified with the module
// (IdentifyOptions::modules, camera and camera_mount) and, beside it, as a user scripting the
// single-face command line would: the face detection with most inliers, its own pose carried
// through its placement.
//
// Views, in turn: one face (straight at a side or end, +-20 degrees), two faces (at a vertical
// edge between two, +-12 degrees, low), two faces (a side and the top, 35-50 degrees up). Then a
// stream of 150 frames (30 fps) of the far module (its 425 mm side 100-120 px wide, 2.2-2.6 m)
// through core/tracker.h while the observer circles slowly, one face in view: the ambiguity over
// time.
//
// Writes modules_frames.csv (per frame) and modules_stream.csv (per stream frame), and prints a
// summary.
#include <algorithm>
#include <chrono>
#include <cmath>
#include <fstream>
#include <iostream>
#include <memory>
#include <opencv2/imgcodecs.hpp>
#include <opencv2/imgproc.hpp>
#include <string>
#include <vector>

#include "absl/flags/flag.h"
#include "absl/flags/parse.h"
#include "absl/strings/str_format.h"
#include "bench/metrics.h"
#include "bench/module_scene.h"
#include "bench/synthetic.h"
#include "core/identifier.h"
#include "core/module.h"
#include "core/tracker.h"

ABSL_FLAG(std::string, data_dir, IAMRI_DATA_DIR, "opencv-doc data folder");
ABSL_FLAG(std::string, out_dir, ".", "where modules_frames.csv and modules_stream.csv go");
ABSL_FLAG(int, frames, 96, "frames of the views around the module");
ABSL_FLAG(int, stream_frames, 150, "frames of the stream of the far module");
ABSL_FLAG(int, faces, 5, "textured faces of the box (3-5)");
ABSL_FLAG(std::string, write_frames, "", "also write the view frames there (view_NNN.png)");

namespace iamri::bench {
namespace {

constexpr double kDegreesPerRadian = 180.0 / CV_PI;
constexpr uint64_t kSeed = 20261225;
// A face is in view when it faces the camera within this angle (and its centre is in the frame).
constexpr double kInViewIncidenceDeg = 75.0;
// Sensor: a slight blur and noise.
constexpr double kBlurSigmaPx = 0.6;
constexpr double kNoiseSigma = 2.0;

const std::vector<std::string> kBackgrounds = {"building.jpg", "home.jpg",  "stuff.jpg",
                                               "aero1.jpg",    "board.jpg", "leuvenA.jpg"};

// The camera on the observer: 300 mm above its origin, 100 mm forward, looking forward and
// 10 degrees down.
RigidTransform CameraMount() { return ForwardCameraMount(10.0, {100.0, 0.0, 300.0}); }

// The guidance of issue 35's interface, from the true module pose in the observer frame, stated
// here apart from core/guidance.h.
Guidance TrueGuidance(const RigidTransform& in_observer) {
  const cv::Vec3d& t = in_observer.translation_mm;
  Guidance g;
  g.distance_mm = std::sqrt(t.dot(t));
  g.bearing_deg = std::atan2(t[1], t[0]) * kDegreesPerRadian;
  g.elevation_deg = std::atan2(t[2], std::sqrt(t[0] * t[0] + t[1] * t[1])) * kDegreesPerRadian;
  // The module's x axis in the observer frame, about z from the observer's x.
  g.yaw_deg =
      std::atan2(in_observer.rotation(1, 0), in_observer.rotation(0, 0)) * kDegreesPerRadian;
  return g;
}

// cv::RNG's first draws follow its seed closely: frame seeds are spread by a multiplicative hash.
uint64_t Seed(int index) { return (kSeed + static_cast<uint64_t>(index)) * 0x9E3779B97F4A7C15ull; }

double AngleDiffDeg(double a, double b) {
  double d = std::fmod(a - b + 540.0, 360.0) - 180.0;
  return std::abs(d);
}

cv::Vec3d Eye(double azimuth_deg, double elevation_deg, double distance_mm) {
  const double a = azimuth_deg / kDegreesPerRadian;
  const double e = elevation_deg / kDegreesPerRadian;
  return distance_mm * cv::Vec3d(std::cos(e) * std::cos(a), std::cos(e) * std::sin(a), std::sin(e));
}

cv::Mat Degrade(const cv::Mat& frame, cv::RNG& rng) {
  cv::Mat f;
  frame.convertTo(f, CV_32F);
  cv::GaussianBlur(f, f, cv::Size(0, 0), kBlurSigmaPx);
  cv::Mat noise(f.size(), CV_32F);
  rng.fill(noise, cv::RNG::NORMAL, 0.0, kNoiseSigma);
  f += noise;
  cv::Mat out;
  f.convertTo(out, CV_8U);
  return out;
}

struct Setup {
  BoxModule box;
  std::optional<Identifier> identifier;
  std::vector<std::unique_ptr<Template>> templates;
  std::vector<const Template*> pointers;
  std::shared_ptr<const Module> module;
  CameraModel camera;
  CameraIntrinsics intrinsics;
  RigidTransform mount = CameraMount();
  std::vector<cv::Mat> backgrounds;
};

absl::Status Prepare(Setup* s) {
  absl::StatusOr<BoxModule> box =
      MakeBoxModule(absl::GetFlag(FLAGS_data_dir), absl::GetFlag(FLAGS_faces));
  if (!box.ok()) return box.status();
  s->box = std::move(*box);
  absl::StatusOr<Identifier> identifier = Identifier::Create(IdentifierOptions());
  if (!identifier.ok()) return identifier.status();
  s->identifier.emplace(std::move(*identifier));
  for (size_t f = 0; f < s->box.module.faces.size(); ++f) {
    absl::StatusOr<Template> t =
        s->identifier->PrepareTemplate(s->box.module.faces[f].template_id, s->box.images[f]);
    if (!t.ok()) return t.status();
    t->physical_size = s->box.sizes[f];
    s->templates.push_back(std::make_unique<Template>(std::move(*t)));
    s->pointers.push_back(s->templates.back().get());
  }
  s->module = std::make_shared<const Module>(s->box.module);
  s->intrinsics.fx = s->intrinsics.fy = s->camera.focal_px;
  s->intrinsics.cx = (s->camera.frame.width - 1) / 2.0;
  s->intrinsics.cy = (s->camera.frame.height - 1) / 2.0;
  for (const std::string& name : kBackgrounds) {
    const cv::Mat b = cv::imread(absl::GetFlag(FLAGS_data_dir) + "/" + name, cv::IMREAD_GRAYSCALE);
    if (b.empty()) return absl::NotFoundError("cannot read background " + name);
    s->backgrounds.push_back(b);
  }
  return absl::OkStatus();
}

// The module pose of a view: kind 0 one face, 1 a vertical edge, 2 a side and the top.
RigidTransform ViewPose(int index, cv::RNG& rng, int* kind) {
  *kind = index % 3;
  const int side = rng.uniform(0, 4);
  double azimuth = 0.0, elevation = 0.0;
  if (*kind == 0) {
    azimuth = 90.0 * side + rng.uniform(-20.0, 20.0);
    elevation = rng.uniform(-5.0, 15.0);
  } else if (*kind == 1) {
    azimuth = 45.0 + 90.0 * side + rng.uniform(-12.0, 12.0);
    elevation = rng.uniform(0.0, 15.0);
  } else {
    azimuth = 90.0 * side + rng.uniform(-12.0, 12.0);
    elevation = rng.uniform(35.0, 50.0);
  }
  const double distance = rng.uniform(500.0, 3400.0);
  const cv::Vec3d target(rng.uniform(-60.0, 60.0), rng.uniform(-60.0, 60.0),
                         rng.uniform(-40.0, 40.0));
  return LookAt(Eye(azimuth, elevation, distance), target, rng.uniform(-8.0, 8.0));
}

// Errors of `pose` (module frame -> camera) against `truth`.
struct PoseErrors {
  bool found = false;
  double rotation_deg = NAN;
  double translation_pct = NAN;
};

PoseErrors Errors(const RigidTransform& pose, const RigidTransform& truth) {
  return {true, RotationErrorDeg(pose.rotation, truth.rotation),
          TranslationErrorPercent(pose.translation_mm, truth.translation_mm)};
}

// The single-face user's module pose: the face detection with most inliers, its own pose
// through its placement.
PoseErrors FaceByFace(const Setup& s, const IdentifyResult& result, const RigidTransform& truth) {
  const Detection* best = nullptr;
  std::vector<const Detection*> all;
  for (const Detection& d : result.detections) all.push_back(&d);
  for (const ModuleDetection& m : result.modules) {
    for (const Detection& d : m.face_detections) all.push_back(&d);
  }
  for (const Detection* d : all) {
    if (d->inliers > 0 && d->pose && (best == nullptr || d->inliers > best->inliers)) best = d;
  }
  if (best == nullptr) return {};
  for (const ModuleFace& face : s.box.module.faces) {
    if (face.template_id == best->template_id) {
      return Errors(Compose(ToRigidTransform(*best->pose), Inverse(face.placement)), truth);
    }
  }
  return {};
}

std::string Num(double v) { return std::isnan(v) ? "" : absl::StrFormat("%.5g", v); }

int RunViews(Setup& s) {
  if (!absl::GetFlag(FLAGS_write_frames).empty()) {
    for (size_t f = 0; f < s.box.images.size(); ++f) {
      cv::imwrite(absl::StrFormat("%s/%s.png", absl::GetFlag(FLAGS_write_frames),
                                  s.box.module.faces[f].template_id),
                  s.box.images[f]);
    }
  }
  std::ofstream csv(absl::GetFlag(FLAGS_out_dir) + "/modules_frames.csv");
  csv << "frame,kind,faces_in_view,largest_face_px,distance_mm,found,faces_used,faces_detected,"
         "rotation_deg,translation_pct,ambiguous,reprojection_px,baseline_found,"
         "baseline_rotation_deg,baseline_translation_pct,guidance_distance_pct,"
         "guidance_bearing_deg,guidance_elevation_deg,guidance_yaw_deg,ms\n";
  const int frames = absl::GetFlag(FLAGS_frames);
  for (int i = 0; i < frames; ++i) {
    cv::RNG rng(Seed(i));
    int kind = 0;
    RigidTransform truth;
    std::vector<FaceInView> seen;
    cv::Mat frame;
    // Viewpoints whose module lies outside the frame are drawn again.
    for (int attempt = 0; attempt < 50; ++attempt) {
      truth = ViewPose(i, rng, &kind);
      frame = RenderModule(s.box, s.camera, truth, s.backgrounds[i % s.backgrounds.size()], &seen);
      if (FacesInView(seen, kInViewIncidenceDeg) > 0) break;
    }
    frame = Degrade(frame, rng);
    if (!absl::GetFlag(FLAGS_write_frames).empty()) {
      cv::imwrite(absl::StrFormat("%s/view_%03d.png", absl::GetFlag(FLAGS_write_frames), i), frame);
    }
    double largest = 0.0;
    for (const FaceInView& v : seen) {
      if (v.incidence_deg <= kInViewIncidenceDeg) largest = std::max(largest, v.width_px);
    }
    IdentifyOptions options;
    options.camera = s.intrinsics;
    options.modules = {s.module};
    options.camera_mount = s.mount;
    const auto begin = std::chrono::steady_clock::now();
    absl::StatusOr<IdentifyResult> result = s.identifier->Identify(frame, s.pointers, options);
    const double ms =
        std::chrono::duration<double, std::milli>(std::chrono::steady_clock::now() - begin).count();
    if (!result.ok()) {
      std::cerr << "frame " << i << ": " << result.status() << "\n";
      return 1;
    }
    PoseErrors errors;
    int faces_used = 0, faces_detected = 0;
    bool ambiguous = false;
    double reprojection = NAN;
    double g_distance = NAN, g_bearing = NAN, g_elevation = NAN, g_yaw = NAN;
    if (!result->modules.empty() && result->modules.front().module_pose) {
      const ModuleDetection& m = result->modules.front();
      errors = Errors(ToRigidTransform(*m.module_pose), truth);
      faces_used = static_cast<int>(m.faces.size());
      for (const Detection& d : m.face_detections) faces_detected += d.inliers > 0;
      ambiguous = m.module_pose->ambiguous;
      reprojection = m.module_pose->reprojection_px;
      const Guidance want = TrueGuidance(Compose(s.mount, truth));
      const Guidance& got = *m.guidance;
      g_distance = 100.0 * std::abs(got.distance_mm - want.distance_mm) / want.distance_mm;
      g_bearing = AngleDiffDeg(got.bearing_deg, want.bearing_deg);
      g_elevation = AngleDiffDeg(got.elevation_deg, want.elevation_deg);
      g_yaw = AngleDiffDeg(got.yaw_deg, want.yaw_deg);
    }
    const PoseErrors baseline = FaceByFace(s, *result, truth);
    csv << i << "," << kind << "," << FacesInView(seen, kInViewIncidenceDeg) << "," << Num(largest)
        << "," << Num(cv::norm(truth.translation_mm)) << "," << errors.found << "," << faces_used
        << "," << faces_detected << "," << Num(errors.rotation_deg) << ","
        << Num(errors.translation_pct) << "," << ambiguous << "," << Num(reprojection) << ","
        << baseline.found << "," << Num(baseline.rotation_deg) << ","
        << Num(baseline.translation_pct) << "," << Num(g_distance) << "," << Num(g_bearing) << ","
        << Num(g_elevation) << "," << Num(g_yaw) << "," << Num(ms) << "\n";
  }
  return 0;
}

int RunStream(Setup& s) {
  std::ofstream csv(absl::GetFlag(FLAGS_out_dir) + "/modules_stream.csv");
  csv << "frame,largest_face_px,distance_mm,found,faces_used,rotation_deg,translation_pct,"
         "ambiguous,single_ambiguous,single_rotation_deg\n";
  absl::StatusOr<std::unique_ptr<Tracker>> tracker =
      Tracker::Create(&*s.identifier, TrackerOptions());
  if (!tracker.ok()) {
    std::cerr << tracker.status() << "\n";
    return 1;
  }
  const int frames = absl::GetFlag(FLAGS_stream_frames);
  cv::RNG rng(Seed(100000));
  for (int i = 0; i < frames; ++i) {
    // The observer circles the module's left side (425 x 180 mm) from 15 degrees towards its
    // front to 15 towards its back, 2.6 m to 2.2 m away (the side 100-120 px wide), its camera
    // bobbing slightly.
    const double u = frames > 1 ? i / (frames - 1.0) : 0.0;
    const double azimuth = 75.0 + 30.0 * u;
    const double distance = 2600.0 - 400.0 * u;
    const RigidTransform truth =
        LookAt(Eye(azimuth, 6.0 + 2.0 * std::sin(u * 6.0), distance),
               {0.0, 40.0 * std::sin(u * 4.0), 0.0}, 2.0 * std::sin(u * 5.0));
    std::vector<FaceInView> seen;
    cv::Mat frame = RenderModule(s.box, s.camera, truth, s.backgrounds[0], &seen);
    frame = Degrade(frame, rng);
    double largest = 0.0;
    for (const FaceInView& v : seen) largest = std::max(largest, v.width_px);
    IdentifyOptions options;
    options.camera = s.intrinsics;
    options.modules = {s.module};
    absl::StatusOr<TrackedFrame> tracked = (*tracker)->Track(frame, s.pointers, options);
    if (!tracked.ok()) {
      std::cerr << "stream frame " << i << ": " << tracked.status() << "\n";
      return 1;
    }
    // The same frame alone, for the ambiguity without history.
    absl::StatusOr<IdentifyResult> single = s.identifier->Identify(frame, s.pointers, options);
    const bool single_posed =
        single.ok() && !single->modules.empty() && single->modules.front().module_pose;
    const bool single_ambiguous = single_posed && single->modules.front().module_pose->ambiguous;
    const double single_rotation =
        single_posed
            ? RotationErrorDeg(single->modules.front().module_pose->rotation, truth.rotation)
            : NAN;
    PoseErrors errors;
    int faces_used = 0;
    bool ambiguous = false;
    const IdentifyResult& r = tracked->result;
    if (!r.modules.empty() && r.modules.front().module_pose) {
      errors = Errors(ToRigidTransform(*r.modules.front().module_pose), truth);
      faces_used = static_cast<int>(r.modules.front().faces.size());
      ambiguous = r.modules.front().module_pose->ambiguous;
    }
    csv << i << "," << Num(largest) << "," << Num(cv::norm(truth.translation_mm)) << ","
        << errors.found << "," << faces_used << "," << Num(errors.rotation_deg) << ","
        << Num(errors.translation_pct) << "," << ambiguous << "," << single_ambiguous << ","
        << Num(single_rotation) << "\n";
  }
  return 0;
}

}  // namespace
}  // namespace iamri::bench

int main(int argc, char** argv) {
  absl::ParseCommandLine(argc, argv);
  iamri::bench::Setup setup;
  if (absl::Status status = iamri::bench::Prepare(&setup); !status.ok()) {
    std::cerr << "iamri_bench_modules: " << status << "\n";
    return 1;
  }
  if (int rc = iamri::bench::RunViews(setup); rc != 0) return rc;
  return iamri::bench::RunStream(setup);
}
