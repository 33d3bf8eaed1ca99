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
// With defer_full_frames the tracker never identifies a whole frame itself: when one is due it
// hands the frame to its caller (TrackedFrame::deferred), who identifies it when a core is free
// and gives the detections back (AddDeferredFullFrame). They start or revive tracks on that
// older frame, and the next frames follow those tracks from it by optical flow, verified on each
// frame as always; so a frame is answered in the time of its tracks alone, and a module that
// entered is reported from the first frame after its whole frame was identified.
// Every reported detection says whether its track found it (tracked) or the whole frame did
// (detected), and carries its track's id, which stays the same while the module stays in view
// (and across a loss of at most max_lost_frames frames, when it is found again where its track
// was going).
//
// Thread-safety: a Tracker is the state of one stream and is not thread-safe; the Identifier it
// uses is immutable and may be shared by any number of trackers.
//
// Example:
//   absl::StatusOr<Tracker> tracker = Tracker::Create(&identifier, TrackerOptions());
//   for (const cv::Mat& frame : stream) {
//     absl::StatusOr<TrackedFrame> answer = tracker->Track(frame, {&module}, {});
//   }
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

#include "absl/status/status.h"
#include "absl/status/statusor.h"
#include "absl/types/span.h"
#include "core/identifier.h"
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
  int flow_points = 50;
  double flow_quality = 0.01;
  double flow_min_distance_px = 6.0;
  int flow_border_px = 3;
  int flow_window_px = 21;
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
  // The whole frames are identified by the caller, at most one at a time (see above; a
  // server's stream answers each frame by its tracks while its whole frames wait for a free
  // core). false: Track identifies them itself, in the frame's own answer.
  bool defer_full_frames = false;

  absl::Status Validate() const;
};

// A whole frame a tracker deferred: identify `gray` (Identifier::Identify over the templates
// of the Track call that deferred it), then give the outcome to AddDeferredFullFrame.
struct DeferredFullFrame {
  cv::Mat gray;
  // The tracker's own numbers of the frame (its motion model's and its given frames').
  int64_t frame_number = 0;
  int64_t given = 0;
  // The frame's optical-flow pyramid, which its new tracks are followed from.
  std::shared_ptr<const std::vector<cv::Mat>> pyramid;
};

class Tracker {
 public:
  // `identifier` must outlive the tracker. InvalidArgument for bad options or a null identifier.
  static absl::StatusOr<Tracker> Create(const Identifier* identifier,
                                        const TrackerOptions& options);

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
  // The outcome of identifying `deferred` whole (TrackedFrame::deferred of an earlier Track):
  // each detection continues the track it coincides with, unless that track was verified on
  // `deferred`'s frame or after it, or starts a new one; the next Track follows them from that
  // frame. An error only lets the next whole frame be deferred. A frame of another size than
  // the stream's is ignored. Every deferred frame must be given back, an error when it could
  // not be identified: until then no other frame is deferred.
  void AddDeferredFullFrame(const DeferredFullFrame& deferred,
                            const absl::StatusOr<IdentifyResult>& result);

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
    // This frame: the predicted homography and outline, and whether a detection was assigned.
    cv::Matx33d predicted = cv::Matx33d::eye();
    std::vector<cv::Point2d> predicted_outline;
    bool found = false;
  };
  using FullDetection = std::function<absl::StatusOr<IdentifyResult>()>;

  Tracker(const Identifier* identifier, const TrackerOptions& options)
      : identifier_(identifier), options_(options) {}

  absl::StatusOr<TrackedFrame> Run(const cv::Mat& frame,
                                   absl::Span<const Template* const> templates,
                                   const IdentifyOptions& identify_options,
                                   const FullDetection& detect);
  // Forgets tracks that are lost too long or whose template is not among `templates`, and
  // predicts the others.
  void PrepareTracks(absl::Span<const Template* const> templates, cv::Size frame_size);
  // What FollowTracks saw: whether some track was not followed, and whether one of those was
  // verified on the frame before (it was lost just now).
  struct FollowOutcome {
    bool some_failed = false;
    bool just_lost = false;
  };
  // Follows every track not found yet by its local search; adds what is verified to `found`.
  absl::StatusOr<FollowOutcome> FollowTracks(absl::Span<const Template* const> templates,
                                    const cv::Mat& gray, const ContinueCheck& should_continue,
                                    std::vector<Detection>* found);
  absl::StatusOr<std::optional<Detection>> Follow(const TrackState& track, const Template& t,
                                                  const cv::Mat& gray) const;
  std::optional<Detection> FollowByFlow(const TrackState& track, const Template& t,
                                        const cv::Mat& gray) const;
  // Gives the detections of a full frame their tracks (new ones when none continues); drops
  // those that repeat a detection in `found`; appends the others to `found`.
  void Associate(std::vector<Detection> detected, std::vector<Detection>* found);
  // The index in tracks_ of the track of `d`'s template whose predicted or last centre lies
  // within association_fraction of its diameter from d's centre (the nearest), or -1; tracks
  // already found this frame are passed over.
  int AssociatedTrack(const Detection& d) const;
  // Whether the whole frame is due after a frame whose tracks were followed with `followed`.
  bool FullFrameDue(const FollowOutcome& followed) const;
  // Records `detection` (verified on `gray`) as its track's newest state.
  void Update(const Detection& detection, const cv::Mat& gray);
  // Records `homography` (verified on `gray` with its optical-flow `pyramid`, frame numbers
  // `frame_number` and `given`) as `track`'s newest state.
  void Record(TrackState* track, const cv::Matx33d& homography, std::vector<cv::Point2d> outline,
              const cv::Mat& gray, std::shared_ptr<const std::vector<cv::Mat>> pyramid,
              int64_t frame_number, int64_t given);

  const Identifier* identifier_;
  TrackerOptions options_;
  int64_t frame_number_ = 0;
  // Frames given to Track so far (max_lost_frames and lost tracks count given frames: a server
  // that skips frames while it identifies a whole one would otherwise forget its tracks).
  int64_t given_frames_ = 0;
  // Frames given since the last one identified whole (full_frame_every and
  // lost_full_frame_every count given frames: a server that skips frames while it identifies a
  // whole one would otherwise identify whole ever more often).
  int64_t frames_since_full_ = 0;
  int64_t next_track_id_ = 1;
  cv::Size frame_size_;
  std::vector<TrackState> tracks_;
  // The optical-flow pyramid of this frame (kOpticalFlow).
  std::shared_ptr<const std::vector<cv::Mat>> pyramid_;
  // defer_full_frames: a deferred whole frame has not been given back yet.
  bool deferred_pending_ = false;
};

}  // namespace iamri

#endif  // IAMRI_CORE_TRACKER_H_
