// The stream session (server/identification/stream_session.h) without gRPC: a real engine,
// registry and worker pool, and a loopback transport that plays a client sending a script of
// messages as fast as the session reads them and reading every answer at once.
#include "server/identification/stream_session.h"

#include <gtest/gtest.h>

#include <deque>
#include <functional>
#include <memory>
#include <opencv2/imgproc.hpp>
#include <set>
#include <string>
#include <thread>
#include <utility>
#include <vector>

#include "absl/base/thread_annotations.h"
#include "absl/synchronization/mutex.h"
#include "absl/time/time.h"
#include "server/store/sqlite_template_store.h"
#include "server/store/template_registry.h"
#include "tests/server/test_util.h"

namespace iamri::server::testing {
namespace {

// One message of the client's script: a frame, or bytes that are no frame (`unreadable`).
struct Message {
  uint64_t frame_id = 0;
  std::shared_ptr<const std::string> png;
  bool unreadable = false;
  // The client sends nothing more and keeps the stream open: this read never ends.
  bool silent = false;
};

// The client's side of a stream, with its own "network" thread: every operation the session
// starts ends on that thread, after the call that started it has returned (as gRPC's do).
class LoopbackTransport final : public StreamTransport {
 public:
  LoopbackTransport(std::vector<Message> script, StreamSettings settings)
      : script_(std::move(script)), settings_(std::move(settings)), thread_([this] { Loop(); }) {}
  ~LoopbackTransport() override { Stop(); }

  void set_session(StreamSession* session) { session_ = session; }

  void ReadNext() override {
    Post([this] {
      if (next_ == script_.size()) {
        session_->OnReadEnd();
        return;
      }
      const Message& message = script_[next_++];
      if (next_ == script_.size()) SetFlag(&all_read_);
      if (message.silent) return;
      if (message.unreadable) {
        session_->OnUnreadable(absl::InvalidArgumentError("not a frame"));
        return;
      }
      StreamFrame frame;
      frame.frame_id = message.frame_id;
      frame.image = EncodedImageView{*message.png};
      frame.owner = message.png;
      frame.request_bytes = static_cast<int64_t>(message.png->size());
      session_->OnFrame(std::move(frame), settings_);
    });
  }

  absl::Status Send(const StreamAnswer& answer) override {
    {
      absl::MutexLock lock(&mu_);
      answers_.push_back(answer);
    }
    Post([this] { session_->OnWriteDone(true); });
    return absl::OkStatus();
  }

  void Close(const absl::Status& status, const StreamSummary& summary) override {
    {
      absl::MutexLock lock(&mu_);
      status_ = status;
      summary_ = summary;
    }
    Post([this] { session_->OnClosed(); });
  }

  void Release() override { SetFlag(&released_); }

  // False when `timeout` passed first.
  bool WaitForRelease(absl::Duration timeout) { return WaitFlag(&released_, timeout); }
  bool WaitUntilAllRead(absl::Duration timeout) { return WaitFlag(&all_read_, timeout); }
  // False when `timeout` passed before `count` answers were sent.
  bool WaitForAnswers(size_t count, absl::Duration timeout) {
    absl::MutexLock lock(&mu_);
    const auto enough = [this, count]() ABSL_EXCLUSIVE_LOCKS_REQUIRED(mu_) {
      return answers_.size() >= count;
    };
    return mu_.AwaitWithTimeout(absl::Condition(&enough), timeout);
  }

  // Ends the network thread (the session is not called any more).
  void Stop() {
    {
      absl::MutexLock lock(&mu_);
      stopping_ = true;
    }
    if (thread_.joinable()) thread_.join();
  }

  std::vector<StreamAnswer> answers() {
    absl::MutexLock lock(&mu_);
    return answers_;
  }
  absl::Status status() {
    absl::MutexLock lock(&mu_);
    return status_;
  }
  StreamSummary summary() {
    absl::MutexLock lock(&mu_);
    return summary_;
  }

 private:
  void Post(std::function<void()> event) {
    absl::MutexLock lock(&mu_);
    events_.push_back(std::move(event));
  }
  void Loop() {
    while (true) {
      std::function<void()> event;
      {
        absl::MutexLock lock(&mu_);
        mu_.Await(absl::Condition(
            +[](LoopbackTransport* t) ABSL_EXCLUSIVE_LOCKS_REQUIRED(t->mu_) {
              return t->stopping_ || !t->events_.empty();
            },
            this));
        if (events_.empty()) return;
        event = std::move(events_.front());
        events_.pop_front();
      }
      event();
    }
  }
  void SetFlag(bool* flag) {
    absl::MutexLock lock(&mu_);
    *flag = true;
  }
  bool WaitFlag(bool* flag, absl::Duration timeout) {
    absl::MutexLock lock(&mu_);
    return mu_.AwaitWithTimeout(absl::Condition(flag), timeout);
  }

  const std::vector<Message> script_;
  const StreamSettings settings_;
  StreamSession* session_ = nullptr;
  size_t next_ = 0;  // Only the network thread reads and writes it.
  absl::Mutex mu_;
  std::deque<std::function<void()>> events_ ABSL_GUARDED_BY(mu_);
  bool stopping_ ABSL_GUARDED_BY(mu_) = false;
  bool all_read_ ABSL_GUARDED_BY(mu_) = false;
  bool released_ ABSL_GUARDED_BY(mu_) = false;
  std::vector<StreamAnswer> answers_ ABSL_GUARDED_BY(mu_);
  absl::Status status_ ABSL_GUARDED_BY(mu_) = absl::UnknownError("not closed");
  StreamSummary summary_ ABSL_GUARDED_BY(mu_);
  std::thread thread_;
};

// The box registered, an engine over it and a pool of `workers`.
class StreamSessionTest : public ::testing::Test {
 protected:
  void SetUp() override {
    auto identifier = iamri::Identifier::Create({});
    ASSERT_TRUE(identifier.ok()) << identifier.status();
    identifier_ = std::make_unique<iamri::Identifier>(*std::move(identifier));
    auto store = SqliteTemplateStore::Open(MakeTempDir("stream_session"));
    ASSERT_TRUE(store.ok()) << store.status();
    store_ = *std::move(store);
    auto registry = TemplateRegistry::Create({}, identifier_.get(), store_.get());
    ASSERT_TRUE(registry.ok()) << registry.status();
    registry_ = *std::move(registry);
    box_ = LoadGray("box.png");
    TemplateSpec spec;
    spec.id = "box";
    spec.image = box_;
    ASSERT_TRUE(registry_->Register(spec).ok());
    engine_ =
        std::make_unique<IdentificationEngine>(identifier_.get(), registry_.get(), DecodeLimits());
  }

  void StartPool(int workers) {
    WorkerPool::Options options;
    options.workers = workers;
    auto pool = WorkerPool::Create(options);
    ASSERT_TRUE(pool.ok()) << pool.status();
    pool_ = *std::move(pool);
  }

  // The box on a canvas, moved right by `dx` pixels, as PNG.
  std::shared_ptr<const std::string> Frame(double dx) const {
    const SyntheticFrame frame =
        WarpIntoCanvas(box_, cv::Size(640, 480), 10.0, 0.9, {300.0 + dx, 240.0});
    return std::make_shared<const std::string>(EncodePng(frame.image));
  }

  // `count` frames, ids from 0, the box moving right by 3 pixels a frame.
  std::vector<Message> MovingBox(uint64_t count) const {
    std::vector<Message> script;
    for (uint64_t id = 0; id < count; ++id) script.push_back({id, Frame(3.0 * id)});
    return script;
  }

  // Runs the session over `script` to its end; the transport holds what it answered.
  void RunStream(LoopbackTransport* transport, StreamSession::Options options,
                 iamri::ContinueCheck call_check) {
    StreamSession session(engine_.get(), pool_.get(), &metrics_, std::move(options),
                          std::move(call_check), transport, &open_streams_);
    transport->set_session(&session);
    session.Start();
    EXPECT_TRUE(transport->WaitForRelease(absl::Minutes(2)));
    transport->Stop();
  }

  std::unique_ptr<iamri::Identifier> identifier_;
  std::unique_ptr<TemplateStore> store_;
  std::unique_ptr<TemplateRegistry> registry_;
  cv::Mat box_;
  std::unique_ptr<IdentificationEngine> engine_;
  Metrics metrics_{[] { return Metrics::Gauges(); }};
  std::unique_ptr<WorkerPool> pool_;
  OpenStreams open_streams_;
};

StreamSession::Options SessionOptions(int max_in_flight, int read_ahead) {
  StreamSession::Options options;
  options.method = "Test";
  options.request_id = "test";
  options.max_in_flight = max_in_flight;
  options.read_ahead = read_ahead;
  return options;
}

// Row 1 of issue 36: the frames of one untracked call are identified at the same time, up to
// max_in_flight (the engine is not held by one frame). Each frame's first continue check waits
// (up to a time limit) for a frame on another thread to be inside the engine too.
TEST_F(StreamSessionTest, FramesOfOneCallAreInTheEngineAtOnce) {
  StartPool(2);
  absl::Mutex mu;
  std::set<std::thread::id> inside;
  std::set<std::thread::id> waited;  // Each thread waits once, at its frame's first check.
  bool met = false;
  const iamri::ContinueCheck meet = [&]() -> absl::Status {
    absl::MutexLock lock(&mu);
    if (met || !waited.insert(std::this_thread::get_id()).second) return absl::OkStatus();
    inside.insert(std::this_thread::get_id());
    if (inside.size() >= 2) {
      met = true;
      return absl::OkStatus();
    }
    mu.AwaitWithTimeout(absl::Condition(&met), absl::Seconds(10));
    inside.erase(std::this_thread::get_id());
    return absl::OkStatus();
  };
  LoopbackTransport transport({{1, Frame(0)}, {2, Frame(20)}}, StreamSettings());
  RunStream(&transport, SessionOptions(2, 0), meet);
  {
    absl::MutexLock lock(&mu);
    EXPECT_TRUE(met) << "the second frame entered the engine only after the first had left";
  }
  const std::vector<StreamAnswer> answers = transport.answers();
  ASSERT_EQ(answers.size(), 2u);
  for (const StreamAnswer& answer : answers) {
    ASSERT_TRUE(answer.result.ok()) << answer.result.status();
    EXPECT_EQ(answer.result->detections.size(), 1u);
  }
  EXPECT_TRUE(transport.status().ok()) << transport.status();
}

// One frame at a time: every frame answered, in request order, with its id and queue time.
TEST_F(StreamSessionTest, OneAtATimeAnswersInRequestOrder) {
  StartPool(2);
  std::vector<Message> script;
  for (uint64_t id = 10; id < 15; ++id) script.push_back({id, Frame(5.0 * (id - 10))});
  LoopbackTransport transport(script, StreamSettings());
  RunStream(&transport, SessionOptions(1, 1), {});
  const std::vector<StreamAnswer> answers = transport.answers();
  ASSERT_EQ(answers.size(), 5u);
  for (size_t i = 0; i < answers.size(); ++i) {
    EXPECT_EQ(answers[i].frame_id, 10 + i);
    EXPECT_FALSE(answers[i].skipped);
    ASSERT_TRUE(answers[i].result.ok()) << answers[i].result.status();
    EXPECT_EQ(answers[i].result->detections.size(), 1u);
    EXPECT_GE(answers[i].result->timings.queue_ms, 0.0);
  }
  EXPECT_TRUE(transport.status().ok()) << transport.status();
  EXPECT_EQ(transport.summary().frames, 5);
  EXPECT_EQ(transport.summary().errors, 0);
}

// skip_stale: the frames that arrived while the first was worked on are answered as skipped,
// except the newest, which is identified next.
TEST_F(StreamSessionTest, StaleFramesAreSkippedAndTheNewestIdentified) {
  StartPool(1);
  std::vector<Message> script;
  for (uint64_t id = 1; id <= 6; ++id) script.push_back({id, Frame(0)});
  StreamSettings settings;
  settings.skip_stale = true;
  LoopbackTransport transport(script, settings);
  // The first frame waits until every frame is read.
  LoopbackTransport* client = &transport;
  RunStream(&transport, SessionOptions(1, 0), [client] {
    EXPECT_TRUE(client->WaitUntilAllRead(absl::Seconds(30)));
    return absl::OkStatus();
  });
  const std::vector<StreamAnswer> answers = transport.answers();
  ASSERT_EQ(answers.size(), 6u);
  for (size_t i = 0; i < answers.size(); ++i) {
    EXPECT_EQ(answers[i].frame_id, i + 1);
    ASSERT_TRUE(answers[i].result.ok()) << answers[i].result.status();
    const bool identified = i == 0 || i == 5;
    EXPECT_EQ(answers[i].skipped, !identified) << i;
    EXPECT_EQ(answers[i].result->detections.size(), identified ? 1u : 0u) << i;
  }
  EXPECT_EQ(transport.summary().skipped, 4);
}

// A tracked stream: the first frame is identified whole and starts the module's track, the next
// frames follow it (same track id, tracked).
TEST_F(StreamSessionTest, TrackedStreamFollowsTheModule) {
  StartPool(1);
  StreamSettings settings;
  settings.tracking = iamri::TrackerOptions();
  settings.tracking->full_frame_every = 10;
  LoopbackTransport transport(MovingBox(6), settings);
  RunStream(&transport, SessionOptions(1, 1), {});
  const std::vector<StreamAnswer> answers = transport.answers();
  ASSERT_EQ(answers.size(), 6u);
  for (size_t i = 0; i < answers.size(); ++i) {
    EXPECT_EQ(answers[i].frame_id, i);
    ASSERT_TRUE(answers[i].result.ok()) << answers[i].result.status();
    ASSERT_EQ(answers[i].result->detections.size(), 1u) << i;
    const iamri::Detection& detection = answers[i].result->detections[0];
    EXPECT_EQ(detection.track_id, answers[0].result->detections[0].track_id) << i;
    EXPECT_GT(detection.track_id, 0);
    EXPECT_EQ(detection.tracked, i > 0) << i;
  }
  EXPECT_TRUE(transport.status().ok()) << transport.status();
}

// Whole frames deferred to the background threads: every frame is answered, and the session is
// released (its transport freed) only after its deferred frames are done.
TEST_F(StreamSessionTest, DeferredWholeFramesRunBesideTheStream) {
  StartPool(1);
  StreamSettings settings;
  settings.tracking = iamri::TrackerOptions();
  settings.tracking->full_frame_every = 3;
  settings.tracking->defer_full_frames = true;
  LoopbackTransport transport(MovingBox(8), settings);
  RunStream(&transport, SessionOptions(1, 1), {});
  const std::vector<StreamAnswer> answers = transport.answers();
  ASSERT_EQ(answers.size(), 8u);
  for (size_t i = 0; i < answers.size(); ++i) {
    EXPECT_EQ(answers[i].frame_id, i);
    EXPECT_TRUE(answers[i].result.ok()) << answers[i].result.status();
  }
  EXPECT_TRUE(transport.status().ok()) << transport.status();
}

// A message that is not a frame: the frames before it are answered, nothing after it is read,
// and the stream ends with INVALID_ARGUMENT naming the message.
TEST_F(StreamSessionTest, UnreadableMessageEndsTheStreamAfterTheFramesBeforeIt) {
  StartPool(2);
  Message bad;
  bad.unreadable = true;
  LoopbackTransport transport({{1, Frame(0)}, {2, Frame(5)}, bad, {4, Frame(10)}},
                              StreamSettings());
  RunStream(&transport, SessionOptions(1, 1), {});
  const std::vector<StreamAnswer> answers = transport.answers();
  ASSERT_EQ(answers.size(), 2u);
  EXPECT_EQ(answers[0].frame_id, 1u);
  EXPECT_EQ(answers[1].frame_id, 2u);
  EXPECT_EQ(transport.status().code(), absl::StatusCode::kInvalidArgument);
  EXPECT_NE(transport.status().message().find("stream message 3: not a frame"), std::string::npos)
      << transport.status();
}

// A stopped call (the continue check answers an error, as at the server's shutdown): the frame
// is answered with that error and the stream ends.
TEST_F(StreamSessionTest, AStoppedCallAnswersItsReason) {
  StartPool(1);
  LoopbackTransport transport({{7, Frame(0)}}, StreamSettings());
  RunStream(&transport, SessionOptions(1, 0),
            [] { return absl::UnavailableError("shutting down"); });
  const std::vector<StreamAnswer> answers = transport.answers();
  ASSERT_EQ(answers.size(), 1u);
  EXPECT_EQ(answers[0].result.status().code(), absl::StatusCode::kUnavailable);
  EXPECT_EQ(transport.summary().errors, 1);
}

// A refused call reads nothing and is released once the transport is done.
TEST_F(StreamSessionTest, ARefusedCallReadsNothing) {
  StartPool(1);
  LoopbackTransport transport({{1, Frame(0)}}, StreamSettings());
  StreamSession session(engine_.get(), pool_.get(), &metrics_, SessionOptions(1, 0), {},
                        &transport);
  transport.set_session(&session);
  session.Refuse(absl::UnauthenticatedError("no token"));
  EXPECT_TRUE(transport.WaitForRelease(absl::Minutes(1)));
  transport.Stop();
  EXPECT_EQ(transport.status().code(), absl::StatusCode::kUnauthenticated);
  EXPECT_TRUE(transport.answers().empty());
  EXPECT_EQ(transport.summary().frames, 0);
}

// Row 5 of issue 38: a frame read ahead of its job holds its request bytes in the admission
// from when it is read. With room for two frames' bytes, the third frame, read while the first
// is worked on and the second waits, is refused RESOURCE_EXHAUSTED at once; the first two are
// answered, and every byte is given back at the end.
TEST_F(StreamSessionTest, FramesReadAheadHoldTheirBytes) {
  StartPool(1);
  const std::shared_ptr<const std::string> png = Frame(0);
  const int64_t frame_bytes = static_cast<int64_t>(png->size());
  Admission::Options limits;
  limits.max_bytes = 2 * frame_bytes + 1;
  Admission admission(limits);
  LoopbackTransport transport({{1, png}, {2, png}, {3, png}}, StreamSettings());
  // The first frame's first check (on the one worker) waits for the refusal to be sent.
  bool waited = false;
  int64_t held_at_refusal = -1;
  const iamri::ContinueCheck wait_for_refusal = [&]() -> absl::Status {
    if (!waited) {
      waited = true;
      EXPECT_TRUE(transport.WaitForAnswers(1, absl::Seconds(10)))
          << "the third frame was not refused while the first was worked on";
      held_at_refusal = admission.bytes();
    }
    return absl::OkStatus();
  };
  StreamSession session(engine_.get(), pool_.get(), &metrics_, SessionOptions(1, 2),
                        wait_for_refusal, &transport, &open_streams_, &admission);
  transport.set_session(&session);
  session.Start();
  EXPECT_TRUE(transport.WaitForRelease(absl::Minutes(2)));
  transport.Stop();
  const std::vector<StreamAnswer> answers = transport.answers();
  ASSERT_EQ(answers.size(), 3u);
  EXPECT_EQ(answers[0].frame_id, 3u);
  EXPECT_EQ(answers[0].result.status().code(), absl::StatusCode::kResourceExhausted)
      << answers[0].result.status();
  for (size_t i = 1; i < answers.size(); ++i) {
    EXPECT_EQ(answers[i].frame_id, i);
    EXPECT_TRUE(answers[i].result.ok()) << answers[i].result.status();
  }
  EXPECT_EQ(held_at_refusal, 2 * frame_bytes);
  // A job's tickets go with the job, which its worker destroys after the answer: joined, every
  // job is gone.
  pool_.reset();
  EXPECT_EQ(admission.bytes(), 0);
}

// Row 8 of issue 38: the server's shutdown ends an open stream whose client sends nothing more
// (its read would wait until gRPC cancels the call); the frame read before is answered, and a
// stream started afterwards is ended at once.
TEST_F(StreamSessionTest, EndAllEndsAnOpenStreamAndTheStreamsStartedAfter) {
  StartPool(1);
  Message silent;
  silent.silent = true;
  LoopbackTransport transport({{1, Frame(0)}, silent}, StreamSettings());
  StreamSession session(engine_.get(), pool_.get(), &metrics_, SessionOptions(1, 0), {},
                        &transport, &open_streams_);
  transport.set_session(&session);
  session.Start();
  ASSERT_TRUE(transport.WaitUntilAllRead(absl::Minutes(1)));
  open_streams_.EndAll(absl::UnavailableError("shutting down"));
  EXPECT_TRUE(transport.WaitForRelease(absl::Minutes(1)));
  transport.Stop();
  EXPECT_EQ(transport.status().code(), absl::StatusCode::kUnavailable) << transport.status();
  ASSERT_EQ(transport.answers().size(), 1u);
  EXPECT_EQ(transport.answers()[0].frame_id, 1u);

  LoopbackTransport later({{2, Frame(0)}}, StreamSettings());
  RunStream(&later, SessionOptions(1, 0), {});
  EXPECT_EQ(later.status().code(), absl::StatusCode::kUnavailable) << later.status();
  EXPECT_TRUE(later.answers().empty());
  EXPECT_EQ(later.summary().frames, 0);
}

}  // namespace
}  // namespace iamri::server::testing
