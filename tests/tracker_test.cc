// Tracking in streams (core/tracker.h) on generated sequences with known truth: a track kept
// through a moving, turning, approaching module under changing light; a lost track found again
// after an occlusion; a wrong prediction rejected; bad options.
#include "core/tracker.h"

#include <gtest/gtest.h>

#include <atomic>
#include <cmath>
#include <memory>
#include <thread>
#include <opencv2/imgproc.hpp>
#include <vector>

#include "tests/scene.h"

namespace iamri {
namespace {

using testing::ComposeScene;
using testing::LoadPhoto;
using testing::PlaceTemplate;
using testing::TrueCenter;

// The paper's bound on the centre error (§3.2, "within 2.5 pixels").
constexpr double kMaxCenterErrorPx = 2.5;

class TrackerTest : public ::testing::Test {
 protected:
  void SetUp() override {
    box_ = LoadPhoto("box.png");
    background_ = LoadPhoto("fruits.jpg");
    other_ = LoadPhoto("graf1.png");
    ASSERT_FALSE(box_.empty());
    ASSERT_FALSE(background_.empty());
    ASSERT_FALSE(other_.empty());
    absl::StatusOr<Identifier> identifier = Identifier::Create(IdentifierOptions());
    ASSERT_TRUE(identifier.ok()) << identifier.status();
    identifier_.emplace(std::move(*identifier));
    absl::StatusOr<Template> prepared = identifier_->PrepareTemplate("box", box_);
    ASSERT_TRUE(prepared.ok()) << prepared.status();
    template_.emplace(std::move(*prepared));
  }

  std::unique_ptr<Tracker> NewTracker(const TrackerOptions& options = TrackerOptions()) {
    absl::StatusOr<std::unique_ptr<Tracker>> tracker = Tracker::Create(&*identifier_, options);
    EXPECT_TRUE(tracker.ok()) << tracker.status();
    return tracker.ok() ? *std::move(tracker) : nullptr;
  }

  // Frame i of a sequence: the box moving right and down, turning, approaching, under a light
  // whose gain changes from frame to frame.
  cv::Matx33d Placement(int i) const {
    return PlaceTemplate(box_.size(), 0.8 + 0.006 * i, 20.0 + 0.8 * i, 0.05,
                         {260.0 + 6.0 * i, 330.0 + 2.5 * i});
  }
  cv::Mat Frame(const std::vector<cv::Matx33d>& placements, int i) const {
    cv::Mat frame = ComposeScene(background_, box_, placements);
    frame.convertTo(frame, -1, 0.85 + 0.25 * std::sin(i * 0.3), 10.0);
    return frame;
  }

  TrackedFrame Track(Tracker* tracker, const cv::Mat& frame) {
    const Template* templates[] = {&*template_};
    absl::StatusOr<TrackedFrame> answer = tracker->Track(frame, templates, IdentifyOptions());
    EXPECT_TRUE(answer.ok()) << answer.status();
    return answer.ok() ? *std::move(answer) : TrackedFrame();
  }

  double CenterError(const Detection& d, const cv::Matx33d& truth) const {
    const cv::Point2d expected = TrueCenter(box_.size(), truth);
    return std::hypot(d.center.x - expected.x, d.center.y - expected.y);
  }

  cv::Mat box_;
  cv::Mat background_;
  cv::Mat other_;
  std::optional<Identifier> identifier_;
  std::optional<Template> template_;
};

TEST_F(TrackerTest, KnownTrackKeptThroughSequence) {
  std::unique_ptr<Tracker> tracker = NewTracker();
  constexpr int kFrames = 40;
  int tracked = 0;
  int64_t track_id = 0;
  for (int i = 0; i < kFrames; ++i) {
    const TrackedFrame answer = Track(tracker.get(), Frame({Placement(i)}, i));
    ASSERT_EQ(answer.result.detections.size(), 1u) << "frame " << i;
    const Detection& d = answer.result.detections[0];
    if (i == 0) track_id = d.track_id;
    EXPECT_GT(d.track_id, 0);
    EXPECT_EQ(d.track_id, track_id) << "frame " << i;
    EXPECT_LT(CenterError(d, Placement(i)), kMaxCenterErrorPx) << "frame " << i;
    EXPECT_EQ(d.tracked, !answer.full_detection) << "frame " << i;
    tracked += d.tracked ? 1 : 0;
  }
  // Only the periodic full frames (1 in full_frame_every) are detected.
  const int full =
      (kFrames + TrackerOptions().full_frame_every - 1) / TrackerOptions().full_frame_every;
  EXPECT_EQ(tracked, kFrames - full);
}

TEST_F(TrackerTest, LostTrackFoundAgainAfterOcclusion) {
  const TrackerOptions options;
  std::unique_ptr<Tracker> tracker = NewTracker(options);
  constexpr int kVisibleAgain = 13;
  int64_t track_id = 0;
  int found_again = -1;
  for (int i = 0; i < 24; ++i) {
    const bool occluded = i >= 8 && i < kVisibleAgain;
    cv::Mat frame = Frame({Placement(i)}, i);
    if (occluded) {
      // An object passes in front of the whole module.
      const std::vector<cv::Point2d> outline = testing::TrueOutline(box_.size(), Placement(i));
      const cv::Rect box =
          cv::boundingRect(std::vector<cv::Point2f>(outline.begin(), outline.end()));
      const cv::Matx33d cover = PlaceTemplate(other_.size(), 1.3 * box.width / other_.cols, 0.0,
                                              0.0, TrueCenter(box_.size(), Placement(i)));
      cv::Mat occluder;
      cv::warpPerspective(other_, occluder, cover, frame.size());
      cv::Mat mask;
      cv::warpPerspective(cv::Mat(other_.size(), CV_8U, cv::Scalar(255)), mask, cover,
                          frame.size());
      occluder.copyTo(frame, mask);
    }
    const TrackedFrame answer = Track(tracker.get(), frame);
    if (occluded) {
      EXPECT_TRUE(answer.result.detections.empty()) << "frame " << i;
      // The whole frame once the track fails, then every lost_full_frame_every frames.
      EXPECT_EQ(answer.full_detection, (i - 8) % options.lost_full_frame_every == 0)
          << "frame " << i;
      continue;
    }
    if (i >= kVisibleAgain && found_again < 0) {
      // Found again by its flow from the last frame it was seen on, or by the next whole
      // frame, at most lost_full_frame_every frames later.
      if (answer.result.detections.empty()) {
        EXPECT_LT(i, kVisibleAgain + options.lost_full_frame_every - 1) << "frame " << i;
        continue;
      }
      found_again = i;
    }
    ASSERT_EQ(answer.result.detections.size(), 1u) << "frame " << i;
    const Detection& d = answer.result.detections[0];
    if (i == 0) track_id = d.track_id;
    // Under the id it had: the module is where its track was going.
    EXPECT_EQ(d.track_id, track_id) << "frame " << i;
    EXPECT_LT(CenterError(d, Placement(i)), kMaxCenterErrorPx) << "frame " << i;
    if (found_again >= 0 && i > found_again) {
      EXPECT_TRUE(d.tracked) << "frame " << i;
    }
  }
  EXPECT_GE(found_again, kVisibleAgain);
}

TEST_F(TrackerTest, WrongPredictionIsRejected) {
  TrackerOptions options;
  options.lost_full_frame_every = 1;  // The whole frame while the track is lost.
  std::unique_ptr<Tracker> tracker = NewTracker(options);
  for (int i = 0; i < 5; ++i) {
    ASSERT_EQ(Track(tracker.get(), Frame({Placement(i)}, i)).result.detections.size(), 1u);
  }
  // Where the track predicts the box another picture lies, moving as the box would have: the
  // local search cannot verify it, so nothing is reported there.
  cv::Mat frame;
  cv::resize(background_, frame, testing::kFrameSize, 0, 0, cv::INTER_AREA);
  const cv::Matx33d predicted = Placement(5);
  cv::Mat impostor;
  cv::resize(other_, impostor, box_.size(), 0, 0, cv::INTER_AREA);
  frame = ComposeScene(frame, impostor, {predicted});
  TrackedFrame answer = Track(tracker.get(), frame);
  EXPECT_TRUE(answer.result.detections.empty());
  EXPECT_TRUE(answer.full_detection);
  // The box reappears far away: detected there, as a new track.
  const cv::Matx33d elsewhere = PlaceTemplate(box_.size(), 0.9, -30.0, 0.0, {600, 560});
  answer = Track(tracker.get(), Frame({elsewhere}, 6));
  ASSERT_EQ(answer.result.detections.size(), 1u);
  const Detection& d = answer.result.detections[0];
  EXPECT_FALSE(d.tracked);
  EXPECT_LT(CenterError(d, elsewhere), kMaxCenterErrorPx);
}

TEST_F(TrackerTest, BothLocalSearchesFollowTheModule) {
  for (LocalSearch search : {LocalSearch::kOpticalFlow, LocalSearch::kRegion}) {
    TrackerOptions options;
    options.local_search = search;
    std::unique_ptr<Tracker> tracker = NewTracker(options);
    for (int i = 0; i < 6; ++i) {
      const TrackedFrame answer = Track(tracker.get(), Frame({Placement(i)}, i));
      ASSERT_EQ(answer.result.detections.size(), 1u) << "frame " << i;
      EXPECT_EQ(answer.result.detections[0].tracked, i > 0) << "frame " << i;
      EXPECT_LT(CenterError(answer.result.detections[0], Placement(i)), kMaxCenterErrorPx);
    }
  }
}

TEST_F(TrackerTest, TwoInstancesKeepTheirIds) {
  std::unique_ptr<Tracker> tracker = NewTracker();
  int64_t first = 0;
  int64_t second = 0;
  for (int i = 0; i < 12; ++i) {
    const cv::Matx33d a = PlaceTemplate(box_.size(), 0.55, 10.0 + i, 0.0, {220.0 + 4 * i, 250});
    const cv::Matx33d b = PlaceTemplate(box_.size(), 0.55, -20.0 - i, 0.0, {640.0 - 4 * i, 560});
    const TrackedFrame answer = Track(tracker.get(), Frame({a, b}, i));
    ASSERT_EQ(answer.result.detections.size(), 2u) << "frame " << i;
    for (const Detection& d : answer.result.detections) {
      const bool is_a = CenterError(d, a) < kMaxCenterErrorPx;
      EXPECT_TRUE(is_a || CenterError(d, b) < kMaxCenterErrorPx);
      int64_t& id = is_a ? first : second;
      if (i == 0) id = d.track_id;
      EXPECT_EQ(d.track_id, id) << "frame " << i;
    }
  }
  EXPECT_NE(first, second);
}

// Deferred whole frames: each is identified 3 frames after it was deferred (as a server's free
// core would), on the newest frame then; every frame is answered by its tracks alone, with
// one stable track id.
TEST_F(TrackerTest, DeferredFullFramesAreIdentifiedOnTheNewestFrame) {
  TrackerOptions options;
  options.defer_full_frames = true;
  std::unique_ptr<Tracker> tracker = NewTracker(options);
  const Template* templates[] = {&*template_};
  constexpr int kLatencyFrames = 3;
  constexpr int kFrames = 40;
  int deferred_at = -1;
  int deferred_frames = 0;
  int64_t track_id = 0;
  for (int i = 0; i < kFrames; ++i) {
    if (deferred_at >= 0 && i - deferred_at == kLatencyFrames) {
      ASSERT_TRUE(tracker->IdentifyDeferred(templates, {}).ok());
      deferred_at = -1;
    }
    const TrackedFrame answer = Track(tracker.get(), Frame({Placement(i)}, i));
    EXPECT_FALSE(answer.full_detection);
    if (answer.full_frame_deferred) {
      ASSERT_LT(deferred_at, 0) << "frame " << i << ": a second frame deferred";
      deferred_at = i;
      ++deferred_frames;
    }
    if (i < kLatencyFrames) {
      EXPECT_TRUE(answer.result.detections.empty()) << "frame " << i;
      continue;
    }
    ASSERT_EQ(answer.result.detections.size(), 1u) << "frame " << i;
    const Detection& d = answer.result.detections[0];
    if (track_id == 0) track_id = d.track_id;
    EXPECT_EQ(d.track_id, track_id) << "frame " << i;
    EXPECT_TRUE(d.tracked) << "frame " << i;
    EXPECT_LT(CenterError(d, Placement(i)), kMaxCenterErrorPx) << "frame " << i;
  }
  // The first whole frame, then one per full_frame_every frames.
  EXPECT_EQ(deferred_frames, 1 + (kFrames - 1) / TrackerOptions().full_frame_every);
}

// The identification on another thread while the stream goes on: what it finds is followed
// through the frames given meanwhile and reported on the next ones.
TEST_F(TrackerTest, DeferredFrameIdentifiedWhileTheStreamGoesOn) {
  TrackerOptions options;
  options.defer_full_frames = true;
  std::unique_ptr<Tracker> tracker = NewTracker(options);
  const Template* templates[] = {&*template_};
  ASSERT_TRUE(Track(tracker.get(), Frame({Placement(0)}, 0)).full_frame_deferred);
  absl::Status identified;
  std::atomic<bool> done{false};
  std::thread background([&] {
    identified = tracker->IdentifyDeferred(templates, {});
    done = true;
  });
  // At most 8 frames meanwhile (however slow the identification is, e.g. under a sanitizer):
  // the tracker keeps max_lost_frames + 1 of them to follow through.
  int i = 1;
  for (; !done.load() && i <= 8; ++i) Track(tracker.get(), Frame({Placement(i)}, i));
  background.join();
  ASSERT_TRUE(identified.ok()) << identified;
  for (const int end = i + 5; i < end; ++i) {
    const TrackedFrame answer = Track(tracker.get(), Frame({Placement(i)}, i));
    ASSERT_EQ(answer.result.detections.size(), 1u) << "frame " << i;
    EXPECT_LT(CenterError(answer.result.detections[0], Placement(i)), kMaxCenterErrorPx);
  }
}

TEST_F(TrackerTest, CancelledDeferredFrameLetsTheNextOneBeDeferred) {
  TrackerOptions options;
  options.defer_full_frames = true;
  std::unique_ptr<Tracker> tracker = NewTracker(options);
  const Template* templates[] = {&*template_};
  EXPECT_EQ(tracker->IdentifyDeferred(templates, {}).code(),
            absl::StatusCode::kFailedPrecondition);
  EXPECT_TRUE(Track(tracker.get(), Frame({Placement(0)}, 0)).full_frame_deferred);
  EXPECT_FALSE(Track(tracker.get(), Frame({Placement(1)}, 1)).full_frame_deferred);  // One.
  tracker->CancelDeferred();
  const TrackedFrame next = Track(tracker.get(), Frame({Placement(2)}, 2));
  EXPECT_TRUE(next.result.detections.empty());
  EXPECT_TRUE(next.full_frame_deferred);
}

TEST(TrackerOptionsTest, RejectsBadOptions) {
  TrackerOptions options;
  EXPECT_TRUE(options.Validate().ok());
  options.full_frame_every = 0;
  EXPECT_EQ(options.Validate().code(), absl::StatusCode::kInvalidArgument);
  options = TrackerOptions();
  options.flow_window_px = 20;
  EXPECT_EQ(options.Validate().code(), absl::StatusCode::kInvalidArgument);
  options = TrackerOptions();
  options.verify_iterations = 0;
  EXPECT_EQ(options.Validate().code(), absl::StatusCode::kInvalidArgument);
  options = TrackerOptions();
  options.lost_full_frame_every = 0;
  EXPECT_EQ(options.Validate().code(), absl::StatusCode::kInvalidArgument);
  EXPECT_EQ(Tracker::Create(nullptr, TrackerOptions()).status().code(),
            absl::StatusCode::kInvalidArgument);
}

}  // namespace
}  // namespace iamri
