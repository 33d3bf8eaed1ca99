// Tracking in streams (issue 12, beyond the paper): the frames of one camera stream follow each
// other, so the previous frames say where each module is about to be. A Tracker keeps one track
// per module in view (its id, its last verified homographies, the points it follows) and, for
// each frame:
//   1. predicts every track's homography (constant velocity of the template's corners, fitted
//      over the last motion_history verified frames);
//   2. searches each track locally: optical flow (cv::calcOpticalFlowPyrLK, forward-backward
//      checked) of points chosen on the module in the previous frame, from where the prediction
//      puts them, and a robust fit (cv::findHomography, RANSAC) of the frame-to-frame motion;
//      or, with LocalSearch::kRegion, the identifier's own search of the region around the
//      predicted outline (Identifier::IdentifyInRegion);
//   3. verifies the homography on this frame: the photometric refinement against the template's
//      pixels (core/photometric_refinement.h) must accept it, as it must accept every detection
//      (the region search verifies through the identifier itself). A track never survives on
//      its prediction: a track that fails is not reported in that frame;
//   4. identifies the whole frame (Identifier::Identify) when a track fails, every
//      lost_full_frame_every frames while one stays lost (it is also followed from the last
//      frame it was verified on), when there is no track, or every full_frame_every frames
//      (modules that entered); detections
//      there continue the track they coincide with (its predicted or last centre, same template)
//      or start a new one.
// With defer_full_frames, Track never identifies a whole frame: when one is due it says so
// (TrackedFrame::full_frame_deferred), and the caller runs IdentifyDeferred when a core is free,
// on another thread if it likes, while Track goes on. That identifies the newest frame given
// whole and follows what it finds by optical flow through the frames given meanwhile; the next
// Track follows them through the frames given since, starts or revives their tracks there, and
// verifies and reports them as always. So a frame
// is answered in the time of its tracks alone, and a module that entered is reported a whole
// identification's time later than without deferral.
// Every reported detection says whether its track found it (tracked) or the whole frame did
// (detected), and carries its track's id, which stays the same while the module stays in view
// (and across a loss of at most max_lost_frames frames, when it is found again where its track
// was going).
//
// Thread-safety: a Tracker is the state of one stream. Track and Skip are called for one frame
// at a time; IdentifyDeferred and CancelDeferred may be called from another thread at the same
// time (the state is under a mutex, which IdentifyDeferred does not hold while it identifies or
// follows: it may run at a lower priority than Track without keeping Track waiting).
// The Identifier it uses is immutable and may be shared by any number of trackers.
//
// Example:
//   absl::StatusOr<std::unique_ptr<Tracker>> tracker = Tracker::Create(&identifier, {});
//   for (const cv::Mat& frame : stream) {
//     absl::StatusOr<TrackedFrame> answer = tracker->Track(frame, {&module}, {});
//   }
//
// With a camera that has a lens (core/lens.h) the stream is followed on its rectified image:
// each frame is resampled into it, the tracks' homographies, flow and verification live there,
// and the answer is reported in the frame like Identify's.
#ifndef IAMRI_CORE_TRACKER_H_
#define IAMRI_CORE_TRACKER_H_

#include <cstdint>
#include <deque>
#include <functional>
#include <memory>
#include <opencv2/core.hpp>
#include <optional>
#include <string>
#include <utility>
#include <vector>

#include "absl/base/thread_annotations.h"
#include "absl/status/status.h"
#include "absl/status/statusor.h"
#include "absl/synchronization/mutex.h"
#include "absl/types/span.h"
#include "core/identifier.h"
#include "core/photometric_refinement.h"
#include "core/template_index.h"
#include "core/types.h"

namespace iamri {

// How a track is searched for in the next frame.
enum class LocalSearch {
  // Optical flow of points on the module, a robust fit of their motion, the photometric
  // verification: a few milliseconds per track.
  kOpticalFlow,
  // The identifier's search of the region around the predicted outline (features of the
  // region, matching, improved RANSAC, verification): about the cost of a second look.
  kRegion,
};

struct TrackerOptions {
  LocalSearch local_search = LocalSearch::kOpticalFlow;
  // The whole frame is identified at least every this many frames, so that modules entering
  // the view are found (15: twice a second at 30 fps); 1 identifies every frame.
  int full_frame_every = 15;
  // The motion model is fitted to at most this many last verified homographies of a track
  // (1: the module is predicted where it was).
  int motion_history = 3;
  // Optical flow: up to this many points per track, chosen on the module (inside its outline
  // shrunk by flow_border_px) by cv::goodFeaturesToTrack with this quality level and minimum
  // distance; followed over a pyramid of flow_levels levels with windows of flow_window_px.
  // 50: on bench/tracking.cc's sequence as accurate as 100 points, at half the flow's cost.
  // Windows of 15 px: on that sequence (every frame, every 2nd, every 3rd) the same frames
  // within 5 px and the same median error as OpenCV's default 21, at 0.81 of Follow's
  // instructions (callgrind); 2 levels instead of 3 cost 0.85 and leave less room for motion the
  // prediction misses.
  int flow_points = 50;
  double flow_quality = 0.01;
  double flow_min_distance_px = 6.0;
  int flow_border_px = 3;
  int flow_window_px = 15;
  int flow_levels = 3;
  // A point is kept when following it back from this frame lands within this distance of
  // where it started (forward-backward check).
  double flow_max_backward_error_px = 1.0;
  // The frame-to-frame homography of the kept points (RANSAC, this reprojection threshold)
  // must have at least flow_min_inliers inliers and this fraction of the kept points.
  double flow_ransac_threshold_px = 2.0;
  int flow_min_inliers = 12;
  double flow_min_inlier_fraction = 0.5;
  // A detection of the whole frame continues a track of its template when its centre lies
  // within this fraction of the track's module diameter of the track's predicted (or last)
  // centre.
  double association_fraction = 0.5;
  // The verification of a followed track is the identifier's photometric refinement with
  // these many ECC iterations and coarser passes (the flow's homography is already within a
  // pixel or two, so that neither a wider basin nor more iterations are needed; on
  // bench/tracking.cc's sequence 5 and 0 are as accurate as the detection's 20 and 2, at half
  // the cost).
  int verify_iterations = 5;
  int verify_coarse_levels = 0;
  // A track not verified for more than this many frames (given to Track) is forgotten; so is
  // a track whose predicted centre has left the frame.
  int max_lost_frames = 15;
  // When a track fails, the whole frame is identified at once; while it stays lost, its flow is
  // tried from the last frame it was verified on, and the whole frame is identified again
  // every this many frames (1: every frame), so that it is found again within as many frames.
  int lost_full_frame_every = 3;
  // The whole frames are identified by IdentifyDeferred, at most one at a time (see above; a
  // server's stream answers each frame by its tracks while its whole frames wait for a free
  // core). false: Track identifies them itself, in the frame's own answer.
  bool defer_full_frames = false;

  absl::Status Validate() const;
};

class Tracker {
 public:
  // `identifier` must outlive the tracker. InvalidArgument for bad options or a null identifier.
  static absl::StatusOr<std::unique_ptr<Tracker>> Create(const Identifier* identifier,
                                                         const TrackerOptions& options);
  Tracker(const Tracker&) = delete;
  Tracker& operator=(const Tracker&) = delete;

  const TrackerOptions& options() const { return options_; }

  // The detections of `templates` in the next frame of the stream (8-bit gray or BGR, the same
  // size as the previous frames; a frame of another size starts the tracks afresh). Per
  // template in the given order, best score first, each with its track id and tracked flag;
  // `identify_options` as for Identifier::Identify (max_instances applies to full frames).
  // Tracks of templates not given are forgotten. Errors: those of Identifier::Identify.
  // The frame numbers of the stream (motion model, max_lost_frames) count the frames given
  // here and those reported by Skip.
  absl::StatusOr<TrackedFrame> Track(const cv::Mat& frame,
                                     absl::Span<const Template* const> templates,
                                     const IdentifyOptions& identify_options);
  // The same over every template of `index` (full frames identify through the index).
  absl::StatusOr<TrackedFrame> Track(const cv::Mat& frame, const TemplateIndex& index,
                                     const IdentifyOptions& identify_options);
  // The stream dropped `frames` frames (>= 0) since the last one given (a server that skips
  // stale frames): the motion model predicts that much further.
  void Skip(int frames);
  // After an answer with full_frame_deferred: identifies the newest frame given whole
  // (Identifier::Identify over `templates`) and follows each detection through the frames given
  // since; the next Track continues the track it then coincides with (unless that track was
  // verified on the identified frame or after it) or starts one. Errors: FailedPrecondition when
  // no whole
  // frame is deferred; those of Identify (the next whole frame may be deferred then). Every
  // deferred frame must be identified or cancelled: until then no other is deferred.
  absl::Status IdentifyDeferred(absl::Span<const Template* const> templates,
                                const IdentifyOptions& identify_options);
  // The same over every template of `index`.
  absl::Status IdentifyDeferred(const TemplateIndex& index,
                                const IdentifyOptions& identify_options);
  // The deferred whole frame will not be identified (its caller could not run it).
  void CancelDeferred();

 private:
  struct TrackState {
    int64_t id = 0;
    std::string template_id;
    // Frame numbers and homographies of the last verified frames, oldest first, and the
    // given_frames_ count of the newest.
    std::deque<std::pair<int64_t, cv::Matx33d>> history;
    int64_t last_given = 0;
    // Flow points on the module in the frame of history.back() (frame pixels), and that
    // frame's optical-flow pyramid (kOpticalFlow), so that the track can be followed from it
    // after frames it was lost in.
    std::vector<cv::Point2f> points;
    std::shared_ptr<const std::vector<cv::Mat>> pyramid;
    // The template outline under history.back() (frame pixels).
    std::vector<cv::Point2d> last_outline;
    // The template side of the verification, kept from frame to frame.
    RefinementCache refinement;
    // This frame: the predicted homography and outline, and whether a detection was assigned.
    cv::Matx33d predicted = cv::Matx33d::eye();
    std::vector<cv::Point2d> predicted_outline;
    bool found = false;
  };
  using FullDetection = std::function<absl::StatusOr<IdentifyResult>()>;
  using FrameDetection =
      std::function<absl::StatusOr<IdentifyResult>(const cv::Mat&, const IdentifyOptions&)>;

  Tracker(const Identifier* identifier, const TrackerOptions& options)
      : identifier_(identifier), options_(options) {}

  absl::StatusOr<TrackedFrame> Run(const cv::Mat& frame,
                                   absl::Span<const Template* const> templates,
                                   const IdentifyOptions& identify_options,
                                   const FullDetection& detect) ABSL_EXCLUSIVE_LOCKS_REQUIRED(mu_);
  // Identifies the deferred frame with `detect`, given `identify_options` (with the canvas's
  // camera when the frame was rectified: its pixels are the lens's rectified image already).
  absl::Status RunDeferred(const IdentifyOptions& identify_options, const FrameDetection& detect)
      ABSL_LOCKS_EXCLUDED(mu_);
  // The poses of the tracked detections in `found` (the whole frame's have theirs) with a
  // camera; their inlier pairs dropped unless asked for (kept for the modules' poses). With a
  // `lens` (may be null) `found` is on its canvas (Run reports the answer in the frame at the
  // end, Lens::ToFrame).
  absl::Status FinishDetections(absl::Span<const Template* const> templates,
                                const IdentifyOptions& identify_options, const Lens* lens,
                                std::vector<Detection>* found) const;
  // A module seen in the stream (issue 35): the face tracks it was last seen with, and its two
  // planar solutions followed as branches with the evidence for the chosen one.
  struct ModuleTrack {
    int64_t id = 0;
    std::string module_id;
    std::vector<int64_t> face_tracks;
    int64_t last_given = 0;
    // The last two rotations of each branch (the chosen and the other planar solution), the
    // newest first: each is predicted at constant angular velocity, so that the branches keep
    // their identities where they cross (a face seen straight on, where both solutions meet).
    std::vector<cv::Matx33d> chosen;
    std::vector<cv::Matx33d> alternative;
    // The last pose's translation (the branches' predictions keep it: the fit refines it).
    cv::Vec3d translation_mm;
    // Sum over the frames of 2 log(other's RMS error / chosen's), capped at
    // kMaxModuleEvidence times the single-frame threshold 2 log(PoseOptions::ambiguity_ratio);
    // the pose is ambiguous while it is below that threshold. A frame whose starts all join in
    // one pose (no other planar solution: unambiguous by the single-frame rule) counts as much
    // as that threshold.
    double evidence = 0.0;
  };
  static constexpr double kMaxModuleEvidence = 4.0;
  // The module detections of IdentifyOptions::modules among result's detections (AddModules,
  // on `gray`, each track's branches predicted as starts of the fits), each continuing its
  // module track (or a new one), its planar ambiguity settled by the track's history (Settle);
  // the inlier pairs dropped unless asked for.
  absl::Status FinishModules(const cv::Mat& gray, absl::Span<const Template* const> templates,
                             const IdentifyOptions& identify_options, IdentifyResult* result)
      ABSL_EXCLUSIVE_LOCKS_REQUIRED(mu_);
  // The index in module_tracks_ of the track `m` continues (one of its face tracks; not one
  // `continued` already), or of a new one.
  int ModuleTrackOf(const ModuleDetection& m, const std::vector<bool>& continued)
      ABSL_EXCLUSIVE_LOCKS_REQUIRED(mu_);
  // Adds this frame's evidence (pose against its other planar solution) to `track`'s branches,
  // and makes `pose` the chosen branch's solution, ambiguous while the evidence is short of
  // `threshold`. Branches within `same_solution_deg` of each other are one pose.
  static void Settle(double threshold, double same_solution_deg, const std::optional<Pose>& other,
                     ModuleTrack* track, Pose* pose);
  // Forgets tracks that are lost too long or whose template is not among `templates`, and
  // predicts the others.
  void PrepareTracks(absl::Span<const Template* const> templates, cv::Size frame_size)
      ABSL_EXCLUSIVE_LOCKS_REQUIRED(mu_);
  // What FollowTracks saw: whether some track was not followed, and whether one of those was
  // verified on the frame before (it was lost just now).
  struct FollowOutcome {
    bool some_failed = false;
    bool just_lost = false;
  };
  // Follows every track not found yet by its local search; adds what is verified to `found`.
  absl::StatusOr<FollowOutcome> FollowTracks(absl::Span<const Template* const> templates,
                                             const cv::Mat& gray,
                                             const ContinueCheck& should_continue,
                                             std::vector<Detection>* found)
      ABSL_EXCLUSIVE_LOCKS_REQUIRED(mu_);
  absl::StatusOr<std::optional<Detection>> Follow(TrackState& track, const Template& t,
                                                  const cv::Mat& gray) const
      ABSL_EXCLUSIVE_LOCKS_REQUIRED(mu_);
  std::optional<Detection> FollowByFlow(TrackState& track, const Template& t,
                                        const cv::Mat& gray) const
      ABSL_EXCLUSIVE_LOCKS_REQUIRED(mu_);
  // One optical-flow step of `points` from one frame's pyramid to another's, started where
  // `guess` maps them, forward-backward checked, and the robust fit of the motion.
  struct FlowStep {
    std::vector<cv::Point2f> from;
    std::vector<cv::Point2f> to;
    std::vector<uchar> inlier;
    int inliers = 0;
    cv::Matx33d motion;
  };
  std::optional<FlowStep> FlowBetween(const std::vector<cv::Mat>& from_pyramid,
                                      const std::vector<cv::Mat>& to_pyramid,
                                      const std::vector<cv::Point2f>& points,
                                      const cv::Matx33d& guess) const;
  // A frame given (defer_full_frames): its numbers (frame_number_, given_frames_), pixels and
  // optical-flow pyramid (none in later_frames_ but for the newest).
  struct GivenFrame {
    int64_t frame_number = 0;
    int64_t given = 0;
    cv::Mat gray;
    std::shared_ptr<const std::vector<cv::Mat>> pyramid;
    // The lens whose rectified image `gray` is (null without one).
    std::shared_ptr<const Lens> lens;
  };
  // A module's homography and outline on a given frame.
  struct Placed {
    cv::Matx33d homography;
    std::vector<cv::Point2d> outline;
    GivenFrame frame;
  };
  // The optical-flow pyramid of `gray` (with its derivatives; kOpticalFlow). May throw.
  std::shared_ptr<const std::vector<cv::Mat>> FlowPyramid(const cv::Mat& gray) const;
  // `at` followed frame by frame through those of `later` given after its frame, as far as the
  // optical flow holds (building the pyramids of those that have none). Reads only options_:
  // may run without mu_.
  Placed CatchUp(Placed at, absl::Span<const GivenFrame> later) const;
  // A deferred whole frame's detections (found on the frame given as `identified`, of
  // `frame_size`), placed where IdentifyDeferred followed them, through the frames given until
  // `followed_to`; the next Track adopts them.
  struct Adoption {
    std::vector<Detection> detected;
    std::vector<Placed> placed;
    int64_t identified = 0;
    int64_t followed_to = 0;
    cv::Size frame_size;
  };
  // IdentifyDeferred follows its detections through the frames given meanwhile in at most this
  // many rounds (more come while it follows); Track follows the rest.
  static constexpr int kCatchUpRounds = 3;
  // `adoption`'s detections that reached its followed_to, followed through the frames of
  // `later` given after it. Reads only options_: may run without mu_.
  void FollowAdoption(absl::Span<const GivenFrame> later, Adoption* adoption) const;
  // Track's first step when IdentifyDeferred has left an adoption: follows it through the
  // frames given since (at the caller's priority: IdentifyDeferred may run on a low-priority
  // thread, and would keep Track waiting if it did this under mu_), adopts it and ends the
  // deferral.
  void FinishAdoption() ABSL_EXCLUSIVE_LOCKS_REQUIRED(mu_);
  // No whole frame deferred or identified any more; the later frames go.
  void EndDeferral() ABSL_EXCLUSIVE_LOCKS_REQUIRED(mu_);
  // Appends a new track of `template_id` (the next id) to tracks_; its index.
  int StartTrack(const std::string& template_id) ABSL_EXCLUSIVE_LOCKS_REQUIRED(mu_);
  // Starts or revives the tracks of `detected` (found on the frame given as `identified`),
  // each placed at `placed`.
  void Adopt(const std::vector<Detection>& detected, const std::vector<Placed>& placed,
             int64_t identified) ABSL_EXCLUSIVE_LOCKS_REQUIRED(mu_);
  // Gives the detections of a full frame their tracks (new ones when none continues); drops
  // those that repeat a detection in `found`; appends the others to `found`.
  void Associate(std::vector<Detection> detected, std::vector<Detection>* found)
      ABSL_EXCLUSIVE_LOCKS_REQUIRED(mu_);
  // The index in tracks_ of the track of `d`'s template whose predicted or last centre lies
  // within association_fraction of its diameter from d's centre (the nearest), or -1; tracks
  // already found this frame are passed over.
  int AssociatedTrack(const Detection& d) const ABSL_EXCLUSIVE_LOCKS_REQUIRED(mu_);
  // defer_full_frames: keeps this frame (`gray`) as the newest (and as a later frame while a
  // whole one is identified); defers a whole frame when `due` and none is; true when it did.
  bool KeepForDeferral(const cv::Mat& gray, std::shared_ptr<const Lens> lens, bool due)
      ABSL_EXCLUSIVE_LOCKS_REQUIRED(mu_);
  // Whether the whole frame is due after a frame whose tracks were followed with `followed`.
  bool FullFrameDue(const FollowOutcome& followed) const ABSL_EXCLUSIVE_LOCKS_REQUIRED(mu_);
  // Records `detection` (verified on `gray`) as its track's newest state.
  void Update(const Detection& detection, const cv::Mat& gray) ABSL_EXCLUSIVE_LOCKS_REQUIRED(mu_);
  // Records `homography` (verified on `gray` with its optical-flow `pyramid`, frame numbers
  // `frame_number` and `given`) as `track`'s newest state.
  void Record(TrackState* track, const cv::Matx33d& homography, std::vector<cv::Point2d> outline,
              const cv::Mat& gray, std::shared_ptr<const std::vector<cv::Mat>> pyramid,
              int64_t frame_number, int64_t given) ABSL_EXCLUSIVE_LOCKS_REQUIRED(mu_);

  const Identifier* const identifier_;
  const TrackerOptions options_;
  // The stream's state: taken by each Track and Skip whole, and by IdentifyDeferred only to
  // read the frames and leave its adoption.
  absl::Mutex mu_;
  int64_t frame_number_ ABSL_GUARDED_BY(mu_) = 0;
  // Frames given to Track so far (max_lost_frames and lost tracks count given frames: a server
  // that skips frames while it identifies a whole one would otherwise forget its tracks).
  int64_t given_frames_ ABSL_GUARDED_BY(mu_) = 0;
  // Frames given since the last one identified whole (full_frame_every and
  // lost_full_frame_every count given frames: a server that skips frames while it identifies a
  // whole one would otherwise identify whole ever more often).
  int64_t frames_since_full_ ABSL_GUARDED_BY(mu_) = 0;
  int64_t next_track_id_ ABSL_GUARDED_BY(mu_) = 1;
  cv::Size frame_size_ ABSL_GUARDED_BY(mu_);
  std::vector<TrackState> tracks_ ABSL_GUARDED_BY(mu_);
  std::vector<ModuleTrack> module_tracks_ ABSL_GUARDED_BY(mu_);
  // The optical-flow pyramid of this frame (kOpticalFlow).
  std::shared_ptr<const std::vector<cv::Mat>> pyramid_ ABSL_GUARDED_BY(mu_);
  // defer_full_frames: the newest frame; whether a whole frame is deferred and not yet
  // adopted; while IdentifyDeferred identifies one and until Track adopts what it found, the
  // frames given since (oldest first; at most max_lost_frames + 1, thinned to every other one
  // when more come), through which its detections are followed.
  GivenFrame newest_ ABSL_GUARDED_BY(mu_);
  bool deferred_pending_ ABSL_GUARDED_BY(mu_) = false;
  bool identifying_ ABSL_GUARDED_BY(mu_) = false;
  std::deque<GivenFrame> later_frames_ ABSL_GUARDED_BY(mu_);
  std::optional<Adoption> adoption_ ABSL_GUARDED_BY(mu_);
};

}  // namespace iamri

#endif  // IAMRI_CORE_TRACKER_H_
