// Parts of a call run as tasks (core/parallel.h): RunTasks' order of errors and its stop after a
// failure, and the same features and detections from Extract and Identify with a ParallelFor
// as without one.
#include "core/parallel.h"

#include <gtest/gtest.h>

#include <atomic>
#include <chrono>
#include <thread>
#include <vector>

#include "absl/synchronization/barrier.h"
#include "core/identifier.h"
#include "tests/scene.h"

namespace iamri {
namespace {

// A ParallelFor with a thread per task, all started at once.
void ThreadPerTask(int count, const std::function<void(int)>& task) {
  std::vector<std::thread> threads;
  threads.reserve(count);
  for (int i = 0; i < count; ++i) threads.emplace_back(task, i);
  for (std::thread& t : threads) t.join();
}

// A ParallelFor that runs the tasks in order on one other thread.
void OneOtherThread(int count, const std::function<void(int)>& task) {
  std::thread([&] {
    for (int i = 0; i < count; ++i) task(i);
  }).join();
}

TEST(RunTasksTest, WithoutParallelForRunsInOrderAndStopsAtTheFirstError) {
  std::vector<int> order;
  const absl::Status status = RunTasks({}, 5, [&](int i) {
    order.push_back(i);
    return i == 2 ? absl::DeadlineExceededError("deadline") : absl::OkStatus();
  });
  EXPECT_TRUE(absl::IsDeadlineExceeded(status)) << status;
  EXPECT_EQ(order, (std::vector<int>{0, 1, 2}));
  order.clear();
  EXPECT_TRUE(RunTasks({}, 3, [&](int i) {
                order.push_back(i);
                return absl::OkStatus();
              }).ok());
  EXPECT_EQ(order, (std::vector<int>{0, 1, 2}));
}

// Tasks 1 and 3 both fail, 3 first: the answer is task 1's, as one after another.
TEST(RunTasksTest, ReturnsTheLowestNumberedErrorWhateverFinishedFirst) {
  constexpr int kTasks = 5;
  absl::Barrier* all_started = new absl::Barrier(kTasks);
  std::atomic<int> ran{0};
  const absl::Status status = RunTasks(ThreadPerTask, kTasks, [&](int i) -> absl::Status {
    if (all_started->Block()) delete all_started;
    ++ran;
    if (i == 3) return absl::InternalError("task 3");
    if (i == 1) {
      std::this_thread::sleep_for(std::chrono::milliseconds(50));
      return absl::DeadlineExceededError("task 1");
    }
    return absl::OkStatus();
  });
  EXPECT_EQ(status, absl::DeadlineExceededError("task 1"));
  EXPECT_EQ(ran.load(), kTasks);
}

TEST(RunTasksTest, TasksNotStartedWhenOneFailedAreNotRun) {
  std::vector<int> ran;
  const absl::Status status = RunTasks(OneOtherThread, 6, [&](int i) {
    ran.push_back(i);
    return i == 1 ? absl::CancelledError("cancelled") : absl::OkStatus();
  });
  EXPECT_TRUE(absl::IsCancelled(status)) << status;
  EXPECT_EQ(ran, (std::vector<int>{0, 1}));
}

// Detections equal, field by field.
void ExpectSameDetections(const std::vector<Detection>& a, const std::vector<Detection>& b,
                          int frame) {
  ASSERT_EQ(a.size(), b.size()) << "frame " << frame;
  for (size_t i = 0; i < a.size(); ++i) {
    EXPECT_EQ(a[i].template_id, b[i].template_id) << frame << " " << i;
    EXPECT_EQ(cv::norm(a[i].homography, b[i].homography, cv::NORM_INF), 0.0) << frame << " " << i;
    EXPECT_EQ(a[i].inliers, b[i].inliers) << frame << " " << i;
    EXPECT_EQ(a[i].matches, b[i].matches) << frame << " " << i;
  }
}

class ParallelIdentifyTest : public ::testing::Test {
 protected:
  void SetUp() override {
    box_ = testing::LoadPhoto("box.png");
    graf_ = testing::LoadPhoto("graf1.png");
    background_ = testing::LoadPhoto("fruits.jpg");
    ASSERT_FALSE(box_.empty() || graf_.empty() || background_.empty());
    absl::StatusOr<Identifier> identifier = Identifier::Create(IdentifierOptions());
    ASSERT_TRUE(identifier.ok()) << identifier.status();
    identifier_.emplace(std::move(*identifier));
    for (const auto& [id, image] : {std::pair<const char*, cv::Mat>{"box", box_},
                                    std::pair<const char*, cv::Mat>{"graf", graf_}}) {
      absl::StatusOr<Template> prepared = identifier_->PrepareTemplate(id, image);
      ASSERT_TRUE(prepared.ok()) << prepared.status();
      templates_.push_back(std::move(*prepared));
    }
  }

  // The detections of `templates` in `frame`, identified one after another and with a
  // ParallelFor; checks that both give the same.
  std::vector<Detection> IdentifyBothWays(const cv::Mat& frame,
                                          const std::vector<const Template*>& templates,
                                          int frame_index) {
    IdentifyOptions options;
    absl::StatusOr<IdentifyResult> one_after_another =
        identifier_->Identify(frame, templates, options);
    options.parallel_for = ThreadPerTask;
    absl::StatusOr<IdentifyResult> on_threads = identifier_->Identify(frame, templates, options);
    EXPECT_TRUE(one_after_another.ok() && on_threads.ok()) << frame_index;
    if (!one_after_another.ok() || !on_threads.ok()) return {};
    ExpectSameDetections(one_after_another->detections, on_threads->detections, frame_index);
    EXPECT_EQ(one_after_another->frame_features, on_threads->frame_features) << frame_index;
    return one_after_another->detections;
  }

  cv::Mat box_, graf_, background_;
  std::optional<Identifier> identifier_;
  std::vector<Template> templates_;
};

// Two box modules (one far) and a small graffiti module: the same features, in the same order,
// and the same detections, bit for bit, whether the parts run on threads or one after another.
TEST_F(ParallelIdentifyTest, SameFeaturesAndDetectionsAsOneAfterAnother) {
  const cv::Mat with_boxes = testing::ComposeScene(
      background_, box_,
      {testing::PlaceTemplate(box_.size(), 0.9, 15.0, 0.1, {300, 300}),
       testing::PlaceTemplate(box_.size(), 0.35, -30.0, 0.0, {640, 600})});
  const cv::Mat frame = testing::ComposeScene(
      with_boxes, graf_, {testing::PlaceTemplate(graf_.size(), 0.25, 5.0, 0.0, {650, 200})});

  absl::StatusOr<Extraction> alone = identifier_->ExtractFrame(frame);
  absl::StatusOr<Extraction> split = identifier_->ExtractFrame(frame, {}, ThreadPerTask);
  ASSERT_TRUE(alone.ok() && split.ok());
  ASSERT_EQ(alone->features.keypoints.size(), split->features.keypoints.size());
  for (size_t i = 0; i < alone->features.keypoints.size(); ++i) {
    const cv::KeyPoint& a = alone->features.keypoints[i];
    const cv::KeyPoint& b = split->features.keypoints[i];
    ASSERT_TRUE(a.pt == b.pt && a.angle == b.angle && a.octave == b.octave) << i;
  }
  EXPECT_EQ(cv::norm(alone->features.descriptors, split->features.descriptors, cv::NORM_L1), 0.0);

  // The box alone (its second look's regions as tasks), and both (each template a task, whose
  // second look splits again).
  for (const std::vector<const Template*>& templates :
       {std::vector<const Template*>{&templates_[0]},
        std::vector<const Template*>{&templates_[0], &templates_[1]}}) {
    // Both boxes, and the graffiti.
    EXPECT_GE(IdentifyBothWays(frame, templates, 0).size(), templates.size() + 1);
  }
}

// Three boxes per frame, 90-230 px wide, most of them left to the second look (whose regions'
// estimates are made ahead on threads, some then set aside by an earlier region's estimate):
// the same detections with a ParallelFor as without, frame by frame.
TEST_F(ParallelIdentifyTest, SameDetectionsOnFramesOfSeveralSmallModules) {
  const std::vector<const Template*> templates = {&templates_[0]};
  const cv::Point2d centers[] = {{200, 220}, {620, 260}, {420, 600}};
  int detections = 0;
  for (int frame_index = 0; frame_index < 6; ++frame_index) {
    std::vector<cv::Matx33d> placed;
    for (int k = 0; k < 3; ++k) {
      const double scale = 0.28 + 0.07 * ((frame_index + 2 * k) % 6);
      placed.push_back(testing::PlaceTemplate(box_.size(), scale, 40.0 * k - 25.0 * frame_index,
                                              0.1 * (k % 2), centers[k]));
    }
    const cv::Mat frame = testing::ComposeScene(background_, box_, placed);
    detections += static_cast<int>(IdentifyBothWays(frame, templates, frame_index).size());
  }
  // Of 18 modules, 17 found today; the first look alone finds 12: the second look is at work.
  EXPECT_GE(detections, 15);
}

// A non-OK continue check stops a split call too, with its answer.
TEST_F(ParallelIdentifyTest, StopsWithTheContinueChecksAnswer) {
  const cv::Mat frame = testing::ComposeScene(
      background_, box_, {testing::PlaceTemplate(box_.size(), 0.8, 10.0, 0.0, {420, 400})});
  const std::vector<const Template*> templates = {&templates_[0], &templates_[1]};
  for (const int stop_at : {1, 5, 12}) {
    std::atomic<int> asked{0};
    IdentifyOptions options;
    options.parallel_for = ThreadPerTask;
    options.should_continue = [&asked, stop_at]() -> absl::Status {
      return ++asked >= stop_at ? absl::DeadlineExceededError("deadline") : absl::OkStatus();
    };
    absl::StatusOr<IdentifyResult> stopped = identifier_->Identify(frame, templates, options);
    EXPECT_TRUE(absl::IsDeadlineExceeded(stopped.status())) << stop_at << " " << stopped.status();
  }
}

}  // namespace
}  // namespace iamri
