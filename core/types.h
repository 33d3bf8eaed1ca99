// Plain data types shared by the stages of the IAMRI pipeline.
//
// Coordinate conventions: image pixels with x to the right, y down, origin at the centre of the
// top-left pixel. "Level coordinates" are pixels of one pyramid level; "image coordinates" are
// pixels of the input image (pyramid level 0). A pyramid level k is the input scaled by 1/T^k.
// Angles are degrees in [0, 360), measured from +x towards +y (clockwise on screen), the
// convention of cv::KeyPoint::angle.
#ifndef IAMRI_CORE_TYPES_H_
#define IAMRI_CORE_TYPES_H_

#include <cstdint>
#include <functional>
#include <iterator>
#include <memory>
#include <opencv2/core.hpp>
#include <optional>
#include <string>
#include <vector>

#include "absl/status/status.h"
#include "core/member_count.h"

namespace iamri {

// A corner found on one pyramid level, in level coordinates.
struct LevelCorner {
  cv::Point2f pt;
  float fast_score = 0.0f;  // Sum of the segment-test excesses over the threshold (gray levels).
  float harris = 0.0f;      // Harris response (k = 0.04) on a 7x7 window.
  float angle = 0.0f;       // Intensity-centroid orientation, degrees.
  bool enhanced = false;    // Found in an enhanced node (§2.2), on its enhanced pixels.
};

// Features of one image: keypoints in image coordinates (cv::KeyPoint::octave holds the
// pyramid level, ::size the patch diameter in image pixels, ::response the Harris response)
// and their 256-bit rBRIEF descriptors, one 32-byte CV_8U row per keypoint.
struct Features {
  cv::Size image_size;
  // The 8-bit gray image the features were extracted from (a frame's shares the caller's
  // pixels; empty in a prepared template, which keeps only the pyramid levels the refinement
  // uses). Used by the photometric refinement and the second look.
  cv::Mat image;
  std::vector<cv::KeyPoint> keypoints;
  cv::Mat descriptors;
};

// Asked between the expensive steps of a call (pyramid levels, templates, RANSAC rounds): OK to
// go on, or the status the call stops with and returns (Cancelled, DeadlineExceeded). An empty
// check never stops. It is asked from the calling thread, and from the threads of the call's
// ParallelFor when it has one, and must be cheap (it may be asked hundreds of times per call).
using ContinueCheck = std::function<absl::Status()>;

// Runs task(0), ..., task(count - 1), each exactly once, some of them at the same time on other
// threads if it can, and returns when every one has returned. The tasks never throw; a task may
// call it again (a template's task splits its second look). The server's worker pool runs the
// tasks on its idle workers, and on workers that become idle meanwhile
// (server/identification/worker_pool.h).
using ParallelFor = std::function<void(int count, const std::function<void(int)>& task)>;

// OK when `check` is empty, else its answer.
inline absl::Status AskToContinue(const ContinueCheck& check) {
  return check ? check() : absl::OkStatus();
}

// A putative match between a template keypoint and a frame keypoint.
struct Match {
  int template_index = 0;
  int frame_index = 0;
  int distance = 0;  // Hamming distance in bits, 0..256.
};

// Wall-clock milliseconds spent per stage; stages that did not run stay 0.
struct StageTimings {
  double queue_ms = 0.0;   // Filled by the server: time the frame waited for a worker.
  double decode_ms = 0.0;  // Filled by callers that decode images (server, CLI).
  double pyramid_ms = 0.0;
  double fast_ms = 0.0;  // Adaptive-threshold FAST, orientation and Harris response.
  double quadtree_ms = 0.0;
  double enhancement_ms = 0.0;  // Includes the re-detection in enhanced nodes.
  double descriptor_ms = 0.0;
  double matching_ms = 0.0;
  double ransac_ms = 0.0;  // The improved RANSAC of the first look (robust_homography.h).
  // Confirming each first-look estimate: photometric refinement and its verification, outline,
  // centre and score.
  double refinement_ms = 0.0;
  double second_look_ms = 0.0;  // Everything done in candidate regions (core/second_look.h).
  double tracking_ms = 0.0;  // Following the tracks of a stream (core/tracker.h).
  // With a lens (core/lens.h): undistorting the frame's keypoints and resampling the frame into
  // the rectified image.
  double lens_ms = 0.0;
  // Wall-clock time of the identification itself, from the frame's pixels to the answer:
  // decode_ms and queue_ms excluded. Not the sum of the stages: split frames run stages at
  // once (their times then add up to more), and work between stages is in no stage.
  double total_ms = 0.0;

  // Adds every field of `other` to this one (the parts of a call that ran apart).
  void Add(const StageTimings& other);
};

// Every member of StageTimings once: `name` is its field of frame.proto's Timings without the
// "_ms", `json_key` its key in the command line's "timing_ms" (null: not shown there). Add, the
// proto conversions of the server and the client library and the JSON walk this table, so a new
// timing is its member, its row and its proto field (a member without a row does not compile).
struct StageTimingField {
  const char* name;
  const char* json_key;
  double StageTimings::*member;
};
inline constexpr StageTimingField kStageTimingFields[] = {
    {"queue", nullptr, &StageTimings::queue_ms},
    {"decode", "decode", &StageTimings::decode_ms},
    {"pyramid", "pyramid", &StageTimings::pyramid_ms},
    {"fast", "fast", &StageTimings::fast_ms},
    {"quadtree", "quadtree", &StageTimings::quadtree_ms},
    {"enhancement", "enhancement", &StageTimings::enhancement_ms},
    {"descriptor", "descriptors", &StageTimings::descriptor_ms},
    {"matching", "matching", &StageTimings::matching_ms},
    {"ransac", "ransac", &StageTimings::ransac_ms},
    {"refinement", "refinement", &StageTimings::refinement_ms},
    {"second_look", "second_look", &StageTimings::second_look_ms},
    {"tracking", "tracking", &StageTimings::tracking_ms},
    {"lens", "lens", &StageTimings::lens_ms},
    {"total", "total", &StageTimings::total_ms},
};
static_assert(internal::MemberCount<StageTimings>() == std::size(kStageTimingFields),
              "every member of StageTimings needs its row in kStageTimingFields");

inline void StageTimings::Add(const StageTimings& other) {
  for (const StageTimingField& field : kStageTimingFields) {
    this->*field.member += other.*field.member;
  }
}

// Physical size of a module face (what a template image shows edge to edge), millimetres.
struct PhysicalSize {
  double width_mm = 0.0;
  double height_mm = 0.0;
};

// The lens between the scene and the frame's pixels (core/lens.h).
enum class LensModel {
  // A pinhole with OpenCV's radial-tangential distortion (cv::projectPoints): ROS camera_info's
  // plumb_bob (k1, k2, p1, p2[, k3]) and rational_polynomial (k1, k2, p1, p2, k3, k4, k5, k6).
  kPinhole,
  // The equidistant fisheye (Kannala-Brandt, k1..k4) of cv::fisheye: ROS's equidistant.
  kFisheye,
};

// A camera: frame pixels x = fx * u' + cx, y = fy * v' + cy, where (u', v') is the normalised
// point as the lens bends it (`lens`, `distortion`).
struct CameraIntrinsics {
  double fx = 0.0;
  double fy = 0.0;
  double cx = 0.0;
  double cy = 0.0;
  LensModel lens = LensModel::kPinhole;
  // Pinhole: none (no distortion), 4, 5 or 8 values as above. Fisheye: k1, k2, k3, k4.
  std::vector<double> distortion;
};

// Where a body is in space: x_camera = rotation * x_body + translation_mm. Camera frame:
// OpenCV's (x right, y down, z forward). The body frame of a detection's pose is its face's
// (Detection::pose): origin at the centre of the template image, x along its columns, y along
// its rows, z = x cross y (into the face), millimetres; that of a module detection's pose is the
// module's own (ModuleDetection::module_pose).
struct Pose {
  cv::Matx33d rotation = cv::Matx33d::eye();
  cv::Vec3d translation_mm;
  double reprojection_px = 0.0;  // RMS reprojection error of the points it was fitted to.
  // The two planar solutions explain the points about equally well (PoseOptions).
  bool ambiguous = false;
};

// A rigid motion between two frames, millimetres: x_to = rotation * x_from + translation_mm.
// A module face's placement on the module's body (face frame -> module frame) and a camera's
// mounting on its observer's body (camera frame -> observer frame) are such motions.
struct RigidTransform {
  cv::Matx33d rotation = cv::Matx33d::eye();
  cv::Vec3d translation_mm;
};

// One face of a module: a registered template (with its physical size) placed on the body. The
// face frame is the template's pose frame (origin at the image centre, x along its columns, y
// along its rows, z = x cross y pointing into the body).
struct ModuleFace {
  std::string id;           // Unique within its module.
  std::string template_id;  // The template that holds the face's image and physical size.
  RigidTransform placement;  // Face frame -> module frame.
};

// A robot module as a body with one or more faces. Module frame: the body's own, millimetres.
struct Module {
  std::string id;  // Validated like a template id (core/template_id.h).
  std::string display_name;
  int64_t version = 0;  // 1 at registration, +1 per overwrite; 0 where no store holds it.
  std::vector<ModuleFace> faces;
  int64_t registered_unix_ms = 0;  // Registration of this version; 0 where no store holds it.
};

// A template (robot module) found in a frame.
struct Detection {
  std::string template_id;
  // Template::version of the template that matched (the registry's version of the id: 1 at
  // registration, +1 per overwrite); 0 for a template that no registry holds (offline CLI).
  int64_t template_version = 0;
  // Maps template pixels to frame pixels: s * [x' y' 1]^T = H [x y 1]^T, normalised to h33 = 1.
  cv::Matx33d homography = cv::Matx33d::eye();
  std::vector<cv::Point2d> outline;  // Template outline mapped into the frame, frame pixels.
  cv::Point2d center;                // Centroid of `outline` (eqs. 11-12), frame pixels.
  int matches = 0;                   // Putative matches considered for this template.
  int inliers = 0;                   // Matches consistent with `homography`.
  double score = 0.0;                // Confidence in [0, 1]; see IdentifierOptions.
  // The share of the module's face that was seen, in [0, 1]: inside the frame and agreeing with
  // the template (photometric verification, RefinementOptions::judge_visible_part); without
  // the verification, the share of the outline's area inside the frame. Below 1 for a module
  // partly hidden by another object or cut by the frame's edge, whose outline and centre are
  // still the whole face's.
  double visible_fraction = 1.0;
  // Inlier correspondences (template pixel, frame pixel); filled when requested.
  std::vector<std::pair<cv::Point2f, cv::Point2f>> inlier_pairs;
  // Set when the camera and the template's physical size are known (core/pose.h).
  std::optional<Pose> pose;
  // In a stream (core/tracker.h): the track the detection belongs to (> 0, the same while the
  // module stays in view) and whether it was found by following that track from the previous
  // frame (tracked) or by a detection in the whole frame (detected). 0 and false elsewhere.
  int64_t track_id = 0;
  bool tracked = false;
};

// What a docking controller steers by: where a module's origin is, and how its body is turned,
// seen from the observer (the body that carries the camera). Observer frame: x forward, y left,
// z up, millimetres (core/guidance.h).
struct Guidance {
  double distance_mm = 0.0;    // From the observer's origin to the module's origin.
  double bearing_deg = 0.0;    // Of the module's origin about observer z from observer x,
                               // positive to the left; (-180, 180].
  double elevation_deg = 0.0;  // Of the module's origin above the observer's x-y plane,
                               // positive up; [-90, 90].
  double yaw_deg = 0.0;        // Of the module's x axis about observer z from observer x,
                               // positive to the left; (-180, 180].
};

// A module found in a frame: the detections of the faces seen, fitted together as one body
// (core/module_pose.h).
struct ModuleDetection {
  std::string module_id;
  int64_t module_version = 0;  // Module::version of the module that matched.
  std::vector<std::string> faces;  // Ids of the faces seen (ModuleFace::id), most inliers first.
  // face_detections[i] is the detection of faces[i]'s template (outline, homography, face pose).
  std::vector<Detection> face_detections;
  // The module frame in the camera frame, fitted jointly to the inliers of every face seen,
  // with its reprojection error and whether it is ambiguous; set when the camera is known.
  std::optional<Pose> module_pose;
  // With IdentifyOptions::camera_mount and a module_pose: the module frame in the observer's
  // frame (x_observer = rotation * x_module + translation_mm) and the guidance to the module.
  std::optional<RigidTransform> observer_pose;
  std::optional<Guidance> guidance;
  // In a stream (core/tracker.h): the module's track (> 0, the same while it stays in view);
  // 0 elsewhere.
  int64_t track_id = 0;
};

// The stage that rejected a candidate instance of a template (IdentifyOptions::explain).
enum class RejectionStage {
  kTooFewMatches,       // Fewer putative matches than a model needs (ransac.min_inliers).
  kRobustFit,           // The robust fit found no model with enough inliers.
  kOutlineImplausible,  // The models fitted map the outline implausibly (IsPlausibleHomography).
  kVerification,        // The photometric verification rejected the model (RefinementOptions).
  kDuplicate,           // The model is an instance found already (IdentifierOptions).
};

// A candidate instance of a template that was not reported, and why.
struct RejectedCandidate {
  RejectionStage stage = RejectionStage::kTooFewMatches;
  std::string reason;  // What the stage said.
  // Detection's meanings, for the candidate's model; 0 where the stage had none.
  int matches = 0;
  int inliers = 0;
  double score = 0.0;
  double visible_fraction = 0.0;
  // The candidate model's outline and centre in the frame; empty outline without a model.
  std::vector<cv::Point2d> outline;
  cv::Point2d center;
};

// Why a template was not found, or not found more often (IdentifyOptions::explain).
struct TemplateExplanation {
  std::string template_id;
  // The best rejected candidates (most inliers, then most matches, first), at most
  // kMaxExplainedCandidates.
  std::vector<RejectedCandidate> rejected;
};
inline constexpr int kMaxExplainedCandidates = 3;

// "too_few_matches", "robust_fit", "outline_implausible", "verification", "duplicate".
inline const char* RejectionStageName(RejectionStage stage) {
  switch (stage) {
    case RejectionStage::kTooFewMatches:
      return "too_few_matches";
    case RejectionStage::kRobustFit:
      return "robust_fit";
    case RejectionStage::kOutlineImplausible:
      return "outline_implausible";
    case RejectionStage::kVerification:
      return "verification";
    case RejectionStage::kDuplicate:
      return "duplicate";
  }
  return "unknown";
}

// What to look for in a frame (Identifier::Identify). The server and the clients extend it with
// the template ids to look for (client::IdentifyOptions, iamri.v1.IdentifyOptions).
struct IdentifyOptions {
  // Instances per template; 0 uses IdentifierOptions::max_instances. Capped by it.
  int max_instances = 0;
  // Fill Detection::inlier_pairs.
  bool include_inlier_pairs = false;
  // The camera that took the frame: detections of templates with a physical size get a pose
  // (core/pose.h); with a lens (core/lens.h) the frame is identified in the rectified image.
  // InvalidArgument when its values are out of range.
  std::optional<CameraIntrinsics> camera;
  // Modules to find: the detections of their faces' templates (which must be among the
  // templates identified) become module detections (IdentifyResult::modules), with a module
  // pose when the camera is known (core/module_pose.h).
  std::vector<std::shared_ptr<const Module>> modules;
  // The camera frame in the observer's frame (the camera's mounting on the body that carries
  // it): module detections with a pose then also get observer_pose and guidance.
  std::optional<RigidTransform> camera_mount;
  // Asked before each template and each RANSAC round (and between the frame's pyramid levels
  // in Identify); its non-OK answer is returned. Empty: the call runs to its end.
  ContinueCheck should_continue;
  // Runs the independent parts of a call at once: in Identify the frame's pyramid levels, then
  // its descriptors beside its fine features (FeatureExtractor::Extract); each template (when
  // there are several); in each template's second look its candidate regions
  // (Identifier::EstimateAhead). The detections are the same, in the same order, as one after
  // another; the stage timings then add up the tasks' times, and may exceed total_ms. Empty:
  // one after another.
  ParallelFor parallel_for;
  // Fill IdentifyResult::explanations: why templates were not found. Off: nothing is
  // recorded.
  bool explain = false;
};

// The answer to one frame (Identifier::Identify, the server, the client library).
struct IdentifyResult {
  // Per template in the given (or index) order, best score first.
  std::vector<Detection> detections;
  // Per module in IdentifyOptions::modules' order, best first; the detections of their faces
  // are there (ModuleDetection::face_detections), not in `detections`.
  std::vector<ModuleDetection> modules;
  StageTimings timings;
  int frame_features = 0;  // Features extracted from the frame.
  // Templates identified one by one: all given, or the candidates of a template index.
  int identified_templates = 0;
  // With IdentifyOptions::explain: per template identified, in the order of `detections`.
  std::vector<TemplateExplanation> explanations;
};

// The answer to one frame of a stream (Tracker::Track).
struct TrackedFrame {
  IdentifyResult result;
  // The whole frame was identified (a periodic full frame, a lost track, a failed
  // verification, or no track yet); else every detection was found by its track.
  bool full_detection = false;
  // With TrackerOptions::defer_full_frames, instead of the above: a whole frame is due, for
  // the caller's Tracker::IdentifyDeferred (when a core is free).
  bool full_frame_deferred = false;
};

}  // namespace iamri

#endif  // IAMRI_CORE_TYPES_H_
