#include "core/module_pose.h"

#include <algorithm>
#include <cmath>
#include <opencv2/calib3d.hpp>
#include <utility>

#include "absl/strings/str_cat.h"
#include "core/cv_guard.h"
#include "core/guidance.h"
#include "core/module.h"
#include "core/outline.h"
#include "core/photometric_refinement.h"
#include "core/template.h"

namespace iamri {
namespace {

// Rodrigues vector and translation of a rigid motion, as OpenCV's calib3d takes them.
struct Motion {
  cv::Mat rvec;
  cv::Mat tvec;
};

Motion ToMotion(const RigidTransform& transform) {
  Motion m;
  cv::Rodrigues(cv::Mat(transform.rotation), m.rvec);
  m.tvec = cv::Mat(transform.translation_mm).clone();
  return m;
}

// Points of one face carried into the module frame.
std::vector<cv::Point3d> InModule(const RigidTransform& placement,
                                  const std::vector<cv::Point3d>& face_points) {
  std::vector<cv::Point3d> out;
  out.reserve(face_points.size());
  for (const cv::Point3d& p : face_points) {
    const cv::Vec3d x = placement.rotation * cv::Vec3d(p.x, p.y, p.z) + placement.translation_mm;
    out.emplace_back(x[0], x[1], x[2]);
  }
  return out;
}

// RMS reprojection error of `object` -> `image` under `m`.
double Rms(const std::vector<cv::Point3d>& object, const std::vector<cv::Point2d>& image,
           const cv::Matx33d& k, const std::vector<double>& distortion, const Motion& m) {
  return RmsReprojectionPx(object, image, k, distortion, m.rvec, m.tvec);
}

// A refined start: its motion and RMS errors on all fitted and all measured points.
struct Candidate {
  Motion motion;
  double fit_rms = 0.0;
  double measured_rms = 0.0;
};

Pose CandidatePose(const Candidate& c) {
  Pose pose = ToPose(FromRodrigues(c.motion.rvec, c.motion.tvec));
  pose.reprojection_px = c.measured_rms;
  return pose;
}

}  // namespace

absl::Status ModulePoseOptions::Validate() const {
  if (!(realign_high_pass_sigma_px > 0.0)) {
    return absl::InvalidArgumentError(
        absl::StrCat("module_pose.realign_high_pass_sigma_px must be > 0, got ",
                     realign_high_pass_sigma_px));
  }
  if (realign_border_px < 0) {
    return absl::InvalidArgumentError(
        absl::StrCat("module_pose.realign_border_px must be >= 0, got ", realign_border_px));
  }
  if (!(fit_point_area_px > 0.0)) {
    return absl::InvalidArgumentError(
        absl::StrCat("module_pose.fit_point_area_px must be > 0, got ", fit_point_area_px));
  }
  if (!(max_face_reprojection_px > 0.0)) {
    return absl::InvalidArgumentError(absl::StrCat(
        "module_pose.max_face_reprojection_px must be > 0, got ", max_face_reprojection_px));
  }
  if (refine_iterations < 0) {
    return absl::InvalidArgumentError(
        absl::StrCat("module_pose.refine_iterations must be >= 0, got ", refine_iterations));
  }
  return absl::OkStatus();
}

absl::StatusOr<ModulePoseEstimator> ModulePoseEstimator::Create(const ModulePoseOptions& options,
                                                                const PoseOptions& pose_options,
                                                                const CameraIntrinsics& camera) {
  if (absl::Status status = options.Validate(); !status.ok()) return status;
  if (absl::Status status = pose_options.Validate(); !status.ok()) return status;
  absl::StatusOr<PoseEstimator> face_poses = PoseEstimator::Create(pose_options, camera);
  if (!face_poses.ok()) return face_poses.status();
  return ModulePoseEstimator(options, pose_options, camera, *std::move(face_poses));
}

absl::StatusOr<ModuleFit> ModulePoseEstimator::Fit(absl::Span<const FaceView> faces,
                                                   absl::Span<const RigidTransform> starts) const {
  if (faces.empty()) return absl::InvalidArgumentError("a module pose needs a face");
  for (const FaceView& face : faces) {
    if (face.points.fit_object.size() < 4) {
      return absl::InvalidArgumentError("a module pose needs 4 points on each face");
    }
  }
  const cv::Matx33d k = CameraMatrix(camera_);
  const std::vector<double>& distortion = camera_.distortion;
  return internal::GuardOpenCv("module pose", [&]() -> absl::StatusOr<ModuleFit> {
    // Every face's points in the module frame, fitted and measured, and per face its range.
    std::vector<cv::Point3d> fit_object, measured_object;
    std::vector<cv::Point2d> fit_image, measured_image;
    std::vector<std::vector<cv::Point3d>> face_object;
    for (const FaceView& face : faces) {
      face_object.push_back(InModule(face.placement, face.points.fit_object));
      fit_object.insert(fit_object.end(), face_object.back().begin(), face_object.back().end());
      fit_image.insert(fit_image.end(), face.points.fit_image.begin(), face.points.fit_image.end());
      const std::vector<cv::Point3d> measured =
          InModule(face.placement, face.points.measured_object);
      measured_object.insert(measured_object.end(), measured.begin(), measured.end());
      measured_image.insert(measured_image.end(), face.points.measured_image.begin(),
                            face.points.measured_image.end());
    }
    const cv::TermCriteria criteria(cv::TermCriteria::COUNT | cv::TermCriteria::EPS,
                                    options_.refine_iterations, 1e-10);
    std::vector<RigidTransform> all_starts;
    for (const FaceView& face : faces) {
      std::vector<cv::Mat> rvecs, tvecs;
      const int found = cv::solvePnPGeneric(face.points.fit_object, face.points.fit_image, k,
                                            distortion, rvecs, tvecs, false, cv::SOLVEPNP_IPPE);
      for (int i = 0; i < found; ++i) {
        // Face frame -> camera, then module -> camera through the placement's inverse.
        const RigidTransform face_pose = FromRodrigues(rvecs[i], tvecs[i]);
        all_starts.push_back(Compose(face_pose, Inverse(face.placement)));
      }
    }
    all_starts.insert(all_starts.end(), starts.begin(), starts.end());
    std::vector<Candidate> candidates;
    for (const RigidTransform& start : all_starts) {
      Candidate c{ToMotion(start), 0.0, 0.0};
      if (options_.refine_iterations > 0) {
        cv::solvePnPRefineLM(fit_object, fit_image, k, distortion, c.motion.rvec, c.motion.tvec,
                             criteria);
      }
      c.fit_rms = Rms(fit_object, fit_image, k, distortion, c.motion);
      c.measured_rms = Rms(measured_object, measured_image, k, distortion, c.motion);
      candidates.push_back(std::move(c));
    }
    if (candidates.empty()) return absl::InternalError("module pose: planar PnP found no pose");
    std::sort(candidates.begin(), candidates.end(),
              [](const Candidate& a, const Candidate& b) { return a.fit_rms < b.fit_rms; });
    ModuleFit fit;
    fit.pose = CandidatePose(candidates.front());
    for (size_t i = 1; i < candidates.size(); ++i) {
      const Pose other = CandidatePose(candidates[i]);
      if (RotationAngleDeg(fit.pose.rotation, other.rotation) > pose_options_.same_solution_deg) {
        fit.other = other;
        break;
      }
    }
    fit.pose.ambiguous =
        fit.other.has_value() &&
        fit.other->reprojection_px < pose_options_.ambiguity_ratio * fit.pose.reprojection_px;
    size_t begin = 0;
    for (size_t f = 0; f < faces.size(); ++f) {
      const std::vector<cv::Point2d> image(fit_image.begin() + begin,
                                           fit_image.begin() + begin + face_object[f].size());
      begin += face_object[f].size();
      fit.face_fit_rms.push_back(
          Rms(face_object[f], image, k, distortion, candidates.front().motion));
    }
    return fit;
  });
}

namespace {

// The fit points of `detection` of template `t` (see ModulePoseOptions::fit_point_area_px): its
// outline corners and a grid over its template, both where its homography puts them, the grid's
// side growing with the face's area in the frame; judged on its inliers as found, or on the fit
// points for a face of the module look, which has none (PosePointsAt).
PoseCorrespondences FacePoints(const Detection& detection, const Template& t,
                               double fit_point_area_px) {
  const double area = std::abs(SignedArea(detection.outline));
  const int side = std::max(2, static_cast<int>(std::lround(std::sqrt(area / fit_point_area_px))));
  std::vector<cv::Point2d> template_points = t.outline;
  for (int i = 0; i < side; ++i) {
    for (int j = 0; j < side; ++j) {
      template_points.emplace_back((j + 0.5) * t.image_size.width / side - 0.5,
                                   (i + 0.5) * t.image_size.height / side - 0.5);
    }
  }
  return PosePointsAt(detection, t, template_points);
}

// `detection` of template `t` realigned on search.frame (ModulePoseOptions::realign_faces), its
// outline, centre and pose following; unchanged when the alignment fails.
void Realign(const Template& t, const ModuleSearch& search, Detection* detection) {
  RefinementOptions options = search.refinement;
  options.gauss_filter_size = 1;
  options.coarse_levels = 0;
  options.high_pass_sigma_px = search.estimator->options().realign_high_pass_sigma_px;
  options.border_px = search.estimator->options().realign_border_px;
  absl::StatusOr<Refinement> refined =
      RefineHomography(t.pyramid, t.outline, search.frame, detection->homography, options);
  if (!refined.ok()) return;
  detection->homography = refined->homography;
  detection->outline = MapPoints(detection->homography, t.outline);
  detection->center = PolygonCentroid(detection->outline);
  absl::StatusOr<Pose> own = search.estimator->face_poses().Estimate(*detection, t);
  if (own.ok()) detection->pose = *own;
}

// A module instance being assembled: its faces (indices into the module's faces), their
// detections (indices into the detections) and its fit.
struct Instance {
  std::vector<int> faces;
  std::vector<int> detections;
  std::optional<ModuleFit> fit;
  int inliers = 0;
};

// The joint fit of `faces` seen by `detection_indices` (parallel), by search.estimator from the
// search's predictions of `module` as well; nullopt when it fails or some face is not explained
// within the options' bound. A face alone is judged on the points of its own pose (PosePoints:
// its outline corners and inliers) fitted alone: the outline corners and grid it is posed on
// weigh its corners more, and they stray from any planar pose by pixels when the face's image
// shows a slightly other aspect than its size's, which the face's own pose tolerates.
std::optional<ModuleFit> FitInstance(const Module& module,
                                     const std::vector<const Template*>& face_templates,
                                     const std::vector<int>& faces,
                                     const std::vector<int>& detection_indices,
                                     const std::vector<Detection>& detections,
                                     const ModuleSearch& search) {
  std::vector<FaceView> views;
  for (size_t i = 0; i < faces.size(); ++i) {
    views.push_back({module.faces[faces[i]].placement,
                     FacePoints(detections[detection_indices[i]], *face_templates[faces[i]],
                                search.estimator->options().fit_point_area_px)});
  }
  std::vector<RigidTransform> starts;
  for (const ModulePrediction& p : search.predictions) {
    if (p.module_id == module.id) starts.push_back(p.pose);
  }
  absl::StatusOr<ModuleFit> fit = search.estimator->Fit(views, starts);
  if (!fit.ok()) return std::nullopt;
  std::vector<double> judged = fit->face_fit_rms;
  if (faces.size() == 1) {
    const FaceView own{module.faces[faces[0]].placement,
                       PosePoints(detections[detection_indices[0]], *face_templates[faces[0]])};
    absl::StatusOr<ModuleFit> alone = search.estimator->Fit({own}, starts);
    if (!alone.ok()) return std::nullopt;
    judged = alone->face_fit_rms;
  }
  for (double rms : judged) {
    if (!(rms <= search.estimator->options().max_face_reprojection_px)) return std::nullopt;
  }
  return *std::move(fit);
}

// The instances of `module` among `detections`; `candidates` are (face, detection) pairs,
// most inliers first.
std::vector<Instance> Assemble(const Module& module,
                               const std::vector<const Template*>& face_templates,
                               const std::vector<std::pair<int, int>>& candidates,
                               const ModuleSearch& search,
                               const std::vector<Detection>& detections) {
  std::vector<Instance> instances;
  for (const auto& [face, detection] : candidates) {
    const int inliers = detections[detection].inliers;
    if (search.estimator == nullptr) {
      // Without a camera, one instance: the best detection of each face.
      if (instances.empty()) instances.emplace_back();
      Instance& only = instances.front();
      if (std::find(only.faces.begin(), only.faces.end(), face) != only.faces.end()) continue;
      only.faces.push_back(face);
      only.detections.push_back(detection);
      only.inliers += inliers;
      continue;
    }
    // The instance this face's detection fits best (lowest joint error).
    int best = -1;
    std::optional<ModuleFit> best_fit;
    for (size_t i = 0; i < instances.size(); ++i) {
      const Instance& instance = instances[i];
      if (std::find(instance.faces.begin(), instance.faces.end(), face) != instance.faces.end()) {
        continue;
      }
      std::vector<int> faces = instance.faces;
      std::vector<int> indices = instance.detections;
      faces.push_back(face);
      indices.push_back(detection);
      std::optional<ModuleFit> fit =
          FitInstance(module, face_templates, faces, indices, detections, search);
      if (fit && (!best_fit || fit->pose.reprojection_px < best_fit->pose.reprojection_px)) {
        best = static_cast<int>(i);
        best_fit = std::move(fit);
      }
    }
    if (best >= 0) {
      Instance& instance = instances[best];
      instance.faces.push_back(face);
      instance.detections.push_back(detection);
      instance.fit = std::move(best_fit);
      instance.inliers += inliers;
      continue;
    }
    if (static_cast<int>(instances.size()) >= search.max_instances) continue;
    std::optional<ModuleFit> fit =
        FitInstance(module, face_templates, {face}, {detection}, detections, search);
    if (!fit) continue;
    instances.push_back({{face}, {detection}, std::move(fit), inliers});
  }
  return instances;
}

// Template pixels -> frame pixels of face `face` (template `t`) of a module at `pose`, seen by
// `camera` without its distortion; nullopt when the face is turned away by more than the look's
// incidence, lies behind the camera, is narrower than the look's width or centred outside the
// frame.
std::optional<cv::Matx33d> PredictFace(const ModuleFace& face, const Template& t, const Pose& pose,
                                       const CameraIntrinsics& camera,
                                       const ModulePoseOptions& options, cv::Size frame_size) {
  const RigidTransform face_pose = Compose(ToRigidTransform(pose), face.placement);
  const cv::Vec3d& c = face_pose.translation_mm;
  const cv::Vec3d inward(face_pose.rotation(0, 2), face_pose.rotation(1, 2),
                         face_pose.rotation(2, 2));
  const double cosine = inward.dot(c) / cv::norm(c);
  if (c[2] <= 0.0 || cosine < std::cos(options.look_max_incidence_deg * CV_PI / 180.0)) {
    return std::nullopt;
  }
  const PhysicalSize& size = *t.physical_size;
  const double sx = size.width_mm / t.image_size.width;
  const double sy = size.height_mm / t.image_size.height;
  const cv::Matx33d to_face(sx, 0, -(t.image_size.width - 1) / 2.0 * sx, 0, sy,
                            -(t.image_size.height - 1) / 2.0 * sy, 0, 0, 1);
  const cv::Matx33d& r = face_pose.rotation;
  const cv::Matx33d plane(r(0, 0), r(0, 1), c[0], r(1, 0), r(1, 1), c[1], r(2, 0), r(2, 1), c[2]);
  cv::Matx33d h = CameraMatrix(camera) * plane * to_face;
  h *= 1.0 / h(2, 2);
  const std::vector<cv::Point2d> corners = MapPoints(h, RectangleOutline(t.image_size));
  const double width =
      0.5 * (cv::norm(corners[1] - corners[0]) + cv::norm(corners[2] - corners[3]));
  const cv::Point2d center = PolygonCentroid(corners);
  if (!(width >= options.look_min_width_px) ||
      !cv::Rect2d(0, 0, frame_size.width, frame_size.height).contains(center)) {
    return std::nullopt;
  }
  return h;
}

// The faces of `module` that `instance` lacks, found by the module look from `pose`.
std::vector<std::pair<int, Detection>> LookForFaces(
    const Module& module, const std::vector<const Template*>& face_templates,
    const Instance& instance, const Pose& pose, const ModuleSearch& search,
    const CameraIntrinsics& camera) {
  std::vector<std::pair<int, Detection>> found;
  for (size_t f = 0; f < module.faces.size(); ++f) {
    const Template* t = face_templates[f];
    if (t == nullptr || std::find(instance.faces.begin(), instance.faces.end(),
                                  static_cast<int>(f)) != instance.faces.end()) {
      continue;
    }
    const std::optional<cv::Matx33d> predicted = PredictFace(
        module.faces[f], *t, pose, camera, search.estimator->options(), search.frame.size());
    if (!predicted) continue;
    absl::StatusOr<Refinement> refined =
        RefineHomography(t->pyramid, t->outline, search.frame, *predicted, search.refinement);
    if (!refined.ok()) continue;
    Detection d;
    d.template_id = t->id;
    d.template_version = t->version;
    d.homography = refined->homography;
    d.outline = MapPoints(d.homography, t->outline);
    d.center = PolygonCentroid(d.outline);
    d.score = std::max(0.0, refined->correlation);
    if (search.estimator->options().realign_faces) Realign(*t, search, &d);
    found.emplace_back(static_cast<int>(f), std::move(d));
  }
  return found;
}

// The module look for `instance` (see ModulePoseOptions::look_for_faces): from its pose and,
// when there is one, its other planar solution; the faces found from the one that finds more
// join the instance (appended to `detections`) when the joint fit explains them all.
void Look(const Module& module, const std::vector<const Template*>& face_templates,
          const ModuleSearch& search, const CameraIntrinsics& camera, Instance* instance,
          std::vector<Detection>* detections) {
  std::vector<std::pair<int, Detection>> found =
      LookForFaces(module, face_templates, *instance, instance->fit->pose, search, camera);
  if (instance->fit->other) {
    std::vector<std::pair<int, Detection>> from_other =
        LookForFaces(module, face_templates, *instance, *instance->fit->other, search, camera);
    if (from_other.size() > found.size()) found = std::move(from_other);
  }
  if (found.empty()) return;
  Instance grown = *instance;
  for (auto& [face, detection] : found) {
    grown.faces.push_back(face);
    grown.detections.push_back(static_cast<int>(detections->size()));
    detections->push_back(std::move(detection));
  }
  grown.fit =
      FitInstance(module, face_templates, grown.faces, grown.detections, *detections, search);
  if (grown.fit) *instance = std::move(grown);
}

}  // namespace

std::vector<ModuleDetection> FindModules(absl::Span<const std::shared_ptr<const Module>> modules,
                                         absl::Span<const Template* const> templates,
                                         const ModuleSearch& search,
                                         std::vector<Detection>* detections,
                                         std::vector<std::optional<Pose>>* others) {
  if (others != nullptr) others->clear();
  std::vector<ModuleDetection> found;
  std::vector<bool> taken(detections->size(), false);
  const bool can_align =
      search.estimator != nullptr && search.refinement.enabled && !search.frame.empty();
  const bool look = can_align && search.estimator->options().look_for_faces;
  const bool realign = can_align && search.estimator->options().realign_faces;
  for (const std::shared_ptr<const Module>& module : modules) {
    if (module == nullptr) continue;
    // Each face's template (null when not given, or, for a pose, without a physical size).
    std::vector<const Template*> face_templates;
    for (const ModuleFace& face : module->faces) {
      const auto it = std::find_if(templates.begin(), templates.end(),
                                   [&](const Template* t) { return t->id == face.template_id; });
      const bool usable = it != templates.end() &&
                          (search.estimator == nullptr || (*it)->physical_size.has_value());
      face_templates.push_back(usable ? *it : nullptr);
    }
    std::vector<std::pair<int, int>> candidates;  // (face, detection)
    for (size_t d = 0; d < taken.size(); ++d) {
      if (taken[d]) continue;
      for (size_t f = 0; f < module->faces.size(); ++f) {
        if (face_templates[f] != nullptr &&
            (*detections)[d].template_id == module->faces[f].template_id) {
          candidates.emplace_back(static_cast<int>(f), static_cast<int>(d));
        }
      }
    }
    if (realign) {
      for (const auto& [face, detection] : candidates) {
        Realign(*face_templates[face], search, &(*detections)[detection]);
      }
    }
    std::stable_sort(candidates.begin(), candidates.end(), [&](const auto& a, const auto& b) {
      return (*detections)[a.second].inliers > (*detections)[b.second].inliers;
    });
    std::vector<Instance> instances =
        Assemble(*module, face_templates, candidates, search, *detections);
    std::stable_sort(instances.begin(), instances.end(),
                     [](const Instance& a, const Instance& b) { return a.inliers > b.inliers; });
    for (Instance& instance : instances) {
      if (look && instance.fit) {
        Look(*module, face_templates, search, search.estimator->camera(), &instance, detections);
      }
      ModuleDetection m;
      m.module_id = module->id;
      m.module_version = module->version;
      for (size_t i = 0; i < instance.faces.size(); ++i) {
        const int d = instance.detections[i];
        Detection& face_detection = (*detections)[d];
        if (instance.fit && !face_detection.pose) {
          // A face of the look: its own pose, from its refined homography.
          absl::StatusOr<Pose> own = search.estimator->face_poses().Estimate(
              face_detection, *face_templates[instance.faces[i]]);
          if (own.ok()) face_detection.pose = *own;
        }
        m.faces.push_back(module->faces[instance.faces[i]].id);
        m.face_detections.push_back(std::move(face_detection));
        if (d < static_cast<int>(taken.size())) taken[d] = true;
      }
      if (instance.fit) m.module_pose = instance.fit->pose;
      if (others != nullptr) {
        others->push_back(instance.fit ? instance.fit->other : std::nullopt);
      }
      found.push_back(std::move(m));
    }
  }
  std::vector<Detection> rest;
  for (size_t d = 0; d < taken.size(); ++d) {
    if (!taken[d]) rest.push_back(std::move((*detections)[d]));
  }
  *detections = std::move(rest);
  return found;
}

absl::Status ValidateModuleOptions(const IdentifyOptions& identify_options) {
  for (const std::shared_ptr<const Module>& module : identify_options.modules) {
    if (module == nullptr) return absl::InvalidArgumentError("identify: null module");
    if (absl::Status status = ValidateModule(*module); !status.ok()) return status;
  }
  if (identify_options.camera_mount) {
    return ValidateRigidTransform(*identify_options.camera_mount, "camera mount");
  }
  return absl::OkStatus();
}

absl::Status AddModules(const IdentifyOptions& identify_options, const ModulePoseOptions& options,
                        const PoseOptions& pose_options, int max_instances, const cv::Mat& frame,
                        const RefinementOptions& refinement,
                        absl::Span<const Template* const> templates, IdentifyResult* result,
                        std::vector<std::optional<Pose>>* others,
                        std::vector<ModulePrediction> predictions) {
  if (identify_options.modules.empty()) return absl::OkStatus();
  if (absl::Status status = ValidateModuleOptions(identify_options); !status.ok()) return status;
  std::optional<ModulePoseEstimator> estimator;
  if (identify_options.camera) {
    absl::StatusOr<ModulePoseEstimator> created =
        ModulePoseEstimator::Create(options, pose_options, *identify_options.camera);
    if (!created.ok()) return created.status();
    estimator.emplace(*std::move(created));
  }
  ModuleSearch search;
  search.estimator = estimator ? &*estimator : nullptr;
  search.max_instances = max_instances;
  search.frame = frame;
  search.refinement = refinement;
  search.predictions = std::move(predictions);
  result->modules =
      FindModules(identify_options.modules, templates, search, &result->detections, others);
  if (identify_options.camera_mount) AddGuidance(*identify_options.camera_mount, &result->modules);
  return absl::OkStatus();
}

void ClearInlierPairs(IdentifyResult* result) {
  for (Detection& d : result->detections) d.inlier_pairs.clear();
  for (ModuleDetection& m : result->modules) {
    for (Detection& d : m.face_detections) d.inlier_pairs.clear();
  }
}

}  // namespace iamri
