// Module pose (issue 35): a module is a body with several faces (types.h Module), each a
// template placed on it. The detections of its faces in one frame become one module detection
// whose pose (the module frame in the camera frame) is fitted jointly to the points of every face
// seen, each face's points carried through its placement into the module frame:
//   1. starts: both planar solutions (IPPE, cv::solvePnPGeneric) of each face alone, carried
//      through the face's placement;
//   2. each start refined by Levenberg-Marquardt (cv::solvePnPRefineLM) on all the faces' points
//      at once: with two faces or more the points are not coplanar, and the wrong planar
//      solution of one face does not explain the other;
//   2b. in a stream, each pose the stream predicts for the module (its track's branches,
//      core/tracker.h) is a start too: a near-frontal face's two planar solutions are two
//      shallow minima, and the IPPE starts may both fall into one of them;
//   3. the refined start with the lowest RMS error on the fitted points is the pose; it is
//      ambiguous when another, rotated by more than PoseOptions::same_solution_deg, explains the
//      measured points about as well (PoseOptions::ambiguity_ratio, the rule of core/pose.h).
// The points of each face are its outline corners and a grid over its template where its
// photometrically refined homography puts them, the grid's size growing with the face's area in
// the frame (ModulePoseOptions::fit_point_area_px), judged on its inliers as found (PosePoints).
// Several instances of one module (identical modules in view) are told apart by the fit itself: a
// face joins the instance whose joint pose explains it (FindModules).
//
// Thread-safety: a ModulePoseEstimator is immutable; its methods may be called from any thread.
#ifndef IAMRI_CORE_MODULE_POSE_H_
#define IAMRI_CORE_MODULE_POSE_H_

#include <memory>
#include <opencv2/core.hpp>
#include <optional>
#include <string>
#include <utility>
#include <vector>

#include "absl/status/status.h"
#include "absl/status/statusor.h"
#include "absl/types/span.h"
#include "core/photometric_refinement.h"
#include "core/pose.h"
#include "core/types.h"

namespace iamri {

struct Template;  // core/template.h

struct ModulePoseOptions {
  // A face detection joins a module instance when the joint pose of the instance with it
  // reprojects each of its faces' fitted points within this RMS error (pixels; a face alone, the
  // points of its own pose, core/pose.h PosePoints). The fitted
  // points follow refined homographies, which one pose explains to a small fraction of a pixel
  // when they belong to one body; a face of another instance (or a false detection) misses by
  // tens of pixels.
  double max_face_reprojection_px = 2.0;
  // Levenberg-Marquardt iterations of the joint refinement of each start.
  int refine_iterations = 30;
  // The module look: a face of a posed module that no detection found (seen edge-on, or too
  // small for the frame's features) is looked for where the module pose puts it, by the
  // photometric refinement from that prediction (core/photometric_refinement.h, which verifies
  // it as it verifies every detection; then realigned as a detection is, realign_faces), when
  // it faces the camera within look_max_incidence_deg and is at least look_min_width_px wide. Each
  // planar solution of an ambiguous pose is looked from: the wrong one puts the other faces where
  // they are not.
  bool look_for_faces = true;
  double look_max_incidence_deg = 80.0;
  double look_min_width_px = 32.0;
  // Before the fit, each face detection's homography is aligned once more by the photometric
  // refinement, from where the detection left it, without the Gaussian pre-filter and the
  // coarser passes (RefinementOptions::gauss_filter_size 1, coarse_levels 0) and with a
  // narrower high-pass (realign_high_pass_sigma_px instead of high_pass_sigma_px). The
  // detection's filters widen the basin of its alignment and keep light gradients out, but,
  // taken on the frame, they reach across a small face's outline and mix the background into
  // its border: a face 100 px wide then comes out tilted by degrees (its perspective is a
  // fraction of a pixel), often as its other planar solution. Started from a converged
  // alignment, the realignment needs no wide basin, and light hardly varies over the narrower
  // high-pass. A face keeps its detection's homography when the realignment fails.
  bool realign_faces = true;
  double realign_high_pass_sigma_px = 2.0;
  // The realignment's ECC leaves out this band inside the outline (RefinementOptions::border_px,
  // template-level pixels) instead of the detection's: the band keeps out the pixels the
  // high-pass mixes with the background, and the narrower high-pass reaches about
  // 2 * realign_high_pass_sigma_px. A wider band drops the face's border, where a small face's
  // perspective shows most.
  int realign_border_px = 4;
  // The joint fit weighs each face by the precision of its alignment, which grows with the
  // pixels it was aligned on: a face enters with its outline corners and a grid of
  // round(sqrt(area / fit_point_area_px)) points per side (at least 2) over its template, both
  // where its homography puts them (area: the face's outline in the frame, pixels). Its inliers
  // would weigh a face by its feature count instead (a face of the module look has none), and
  // crowd where its texture is. 5000: a face about 100 x 50 px enters with its corners and
  // 2 x 2 grid points, one of 300 x 200 px with its corners and 3 x 3.
  double fit_point_area_px = 5000.0;

  absl::Status Validate() const;
};

// A face seen in a frame: its placement on the module and the points of its detection.
struct FaceView {
  RigidTransform placement;    // Face frame -> module frame.
  PoseCorrespondences points;  // Face frame (PosePoints).
};

// A joint fit: the pose, and the best other solution that is a different pose (rotated by more
// than PoseOptions::same_solution_deg), when there is one, with its own reprojection error (a
// stream weighs the two over its frames, core/tracker.h).
struct ModuleFit {
  Pose pose;
  std::optional<Pose> other;
  // RMS error of each face's fitted points under `pose`, in the order of the faces given.
  std::vector<double> face_fit_rms;
};

class ModulePoseEstimator {
 public:
  // InvalidArgument for bad options or intrinsics.
  static absl::StatusOr<ModulePoseEstimator> Create(const ModulePoseOptions& options,
                                                    const PoseOptions& pose_options,
                                                    const CameraIntrinsics& camera);

  // The module pose fitted to `faces` (at least one), from the IPPE starts of each face and
  // `starts` (module frame -> camera frame). Internal when OpenCV finds no solution.
  absl::StatusOr<ModuleFit> Fit(absl::Span<const FaceView> faces,
                                absl::Span<const RigidTransform> starts = {}) const;

  const ModulePoseOptions& options() const { return options_; }
  const CameraIntrinsics& camera() const { return camera_; }
  // One face's own pose (core/pose.h).
  const PoseEstimator& face_poses() const { return face_poses_; }

 private:
  ModulePoseEstimator(const ModulePoseOptions& options, const PoseOptions& pose_options,
                      const CameraIntrinsics& camera, PoseEstimator face_poses)
      : options_(options),
        pose_options_(pose_options),
        camera_(camera),
        face_poses_(std::move(face_poses)) {}

  ModulePoseOptions options_;
  PoseOptions pose_options_;
  CameraIntrinsics camera_;
  PoseEstimator face_poses_;
};

// Where a stream expects a module in this frame (core/tracker.h): one start of its fit.
struct ModulePrediction {
  std::string module_id;
  RigidTransform pose;  // Module frame -> camera frame.
};

// What FindModules works with beside the detections.
struct ModuleSearch {
  // With a camera: the instances are told apart and posed. Null: no poses.
  const ModulePoseEstimator* estimator = nullptr;
  int max_instances = 1;
  // The frame (8-bit gray) and the refinement options of the module look; an empty frame or a
  // disabled refinement looks for no face.
  cv::Mat frame;
  RefinementOptions refinement;
  // Extra starts of the fits (a stream's predictions); a module without any has none.
  std::vector<ModulePrediction> predictions;
};

// Moves the detections of the faces of `modules` (templates found by id among `templates`)
// out of `detections` into module detections, per module in the given order, most inliers
// first; with an estimator, a frame and the refinement enabled, each face detection realigned
// first (ModulePoseOptions::realign_faces; its own pose then follows the new homography). With an
// estimator the face detections are grouped into at most max_instances instances by their joint
// fit, each instance gets the faces its module look finds and its module_pose (a face detection
// that joins no instance and finds no room for its own stays in `detections`); without, each module
// seen gets one detection of the best detection of each face, without a pose. The face detections
// need their inlier pairs (the points of the fit). A face found by the module look has no matches
// and no inliers, and its ECC correlation as score. `others` (optional) as in AddModules.
std::vector<ModuleDetection> FindModules(absl::Span<const std::shared_ptr<const Module>> modules,
                                         absl::Span<const Template* const> templates,
                                         const ModuleSearch& search,
                                         std::vector<Detection>* detections,
                                         std::vector<std::optional<Pose>>* others = nullptr);

// IdentifyOptions::modules found among `result`'s detections (FindModules, with a pose when
// IdentifyOptions::camera is set and with guidance when camera_mount is too, core/guidance.h),
// into result->modules. InvalidArgument for an invalid module or mount, or bad options.
// `frame`, `refinement` and `predictions` as in ModuleSearch. `others` (optional) receives per
// module detection its pose's other planar solution (ModuleFit::other), when it has one.
absl::Status AddModules(const IdentifyOptions& identify_options, const ModulePoseOptions& options,
                        const PoseOptions& pose_options, int max_instances, const cv::Mat& frame,
                        const RefinementOptions& refinement,
                        absl::Span<const Template* const> templates, IdentifyResult* result,
                        std::vector<std::optional<Pose>>* others = nullptr,
                        std::vector<ModulePrediction> predictions = {});

// Validates IdentifyOptions::modules (ValidateModule) and camera_mount.
absl::Status ValidateModuleOptions(const IdentifyOptions& identify_options);

// Clears the inlier pairs of every detection of `result`, module faces' included.
void ClearInlierPairs(IdentifyResult* result);

}  // namespace iamri

#endif  // IAMRI_CORE_MODULE_POSE_H_
