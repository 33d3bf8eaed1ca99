// One stream of frames (IdentifyStream, BatchIdentify) without its transport: the frames read
// wait in a queue, up to max_in_flight of them are identified on the worker pool at once and
// their answers are sent in the order they finish (with max_in_flight 1 that is request order).
// With skip_stale (from the first frame) the session reads on while a frame is worked on, and
// when the worker gets free only the newest waiting frame is worked on; the older ones are
// answered as skipped. With tracking (from the first frame) the stream's modules are followed
// by one tracker, used by one frame at a time, whose deferred whole frames run on the pool's
// background threads beside the stream. Reading stops while max_in_flight + read_ahead frames
// are read and unanswered (not with skip_stale) or max_queued frames and answers wait, so that
// a client that does not read its answers cannot make the server buffer without bound.
//
// The transport (the gRPC reactor, or a test) carries the reads and writes; the session decides
// when each starts and calls its transport outside the session's lock, so that a transport may
// call the session back from inside any of its calls.
//
// Thread-safety: every method may be called from any thread; the transport calls OnFrame /
// OnReadEnd / OnUnreadable once per ReadNext, OnWriteDone once per Send.
#ifndef IAMRI_SERVER_IDENTIFICATION_STREAM_SESSION_H_
#define IAMRI_SERVER_IDENTIFICATION_STREAM_SESSION_H_

#include <atomic>
#include <cstddef>
#include <cstdint>
#include <deque>
#include <functional>
#include <memory>
#include <optional>
#include <string>
#include <vector>

#include "absl/base/thread_annotations.h"
#include "absl/container/flat_hash_set.h"
#include "absl/status/status.h"
#include "absl/status/statusor.h"
#include "absl/synchronization/mutex.h"
#include "core/timing.h"
#include "core/tracker.h"
#include "core/types.h"
#include "server/identification/admission.h"
#include "server/identification/frame_decoder.h"
#include "server/identification/identification_engine.h"
#include "server/identification/worker_pool.h"
#include "server/observability/metrics.h"

namespace iamri::server {

// One frame read from the stream.
struct StreamFrame {
  uint64_t frame_id = 0;
  // Owns the bytes `image` views (the request message); dropped once the frame is stale.
  std::shared_ptr<const void> owner;
  // The size of the request message `owner` holds (for Admission).
  int64_t request_bytes = 0;
  ImageInput image;
  // What to look for; empty: every registered template and module.
  Targets targets;
  // A frame without a camera (or camera mount) uses the last one the stream gave.
  iamri::IdentifyOptions options;
  // Why `options` could not be read from the request (a malformed camera mount): the frame's
  // answer. OK otherwise.
  absl::Status options_error;
};

// How the stream is worked on; only its first frame's count.
struct StreamSettings {
  bool skip_stale = false;
  // How the stream's modules are followed; nullopt: every frame identified whole.
  std::optional<iamri::TrackerOptions> tracking;
};

// The answer for one frame.
struct StreamAnswer {
  uint64_t frame_id = 0;
  // Skipped as stale: result is OK and empty.
  bool skipped = false;
  // The frame's identification, its timings with queue_ms (read to start of work); or why not.
  absl::StatusOr<iamri::IdentifyResult> result;
};

// What a finished stream did, for its log line.
struct StreamSummary {
  int frames = 0;   // Frames read.
  int skipped = 0;  // Answered as skipped.
  int errors = 0;   // Answered with an error.
};

// What carries a session's frames and answers: each call starts one operation, which ends with
// the session call named.
class StreamTransport {
 public:
  virtual ~StreamTransport() = default;
  // Reads the next message: StreamSession::OnFrame, OnReadEnd or OnUnreadable.
  virtual void ReadNext() = 0;
  // Writes `answer`: StreamSession::OnWriteDone. An error: nothing was started (the answer
  // cannot be sent); the session then reads no more and finishes with that error.
  virtual absl::Status Send(const StreamAnswer& answer) = 0;
  // Ends the stream with `status` (after every answer was written): StreamSession::OnClosed,
  // once the transport is done with the call.
  virtual void Close(const absl::Status& status, const StreamSummary& summary) = 0;
  // The session and its transport will not be called again and no job of the session is left
  // in the pool: both may be destroyed now (the session's last call).
  virtual void Release() = 0;
};

// IdentifyStream's frames read ahead of the one being worked on, unless configured otherwise:
// the one default of Server::Options::stream_read_ahead, the services' context and the session.
inline constexpr int kDefaultStreamReadAhead = 2;

class OpenStreams;

class StreamSession {
 public:
  struct Options {
    // For metrics and log lines: the stream's method and its call's request id.
    std::string method;
    std::string request_id;
    // The client's address, for Admission.
    std::string peer;
    // Frames identified at once (>= 1).
    int max_in_flight = 1;
    // Frames read ahead of those being worked on (without skip_stale).
    int read_ahead = kDefaultStreamReadAhead;
    // Frames and answers waiting at most.
    size_t max_queued = 64;
  };

  // `engine`, `pool`, `metrics` and `transport` must outlive the session. `call_check` says
  // whether the call may go on (deadline, server shutdown); the session adds its cancellation.
  // `open_streams` (may be null) holds the session from Start() until its release, so that a
  // shutdown can end it (OpenStreams::EndAll). `admission` (may be null: every frame) counts
  // each frame's request bytes from when it is read, and admits the frame before it goes to the
  // pool; a refused frame is answered with the refusal.
  StreamSession(const IdentificationEngine* engine, WorkerPool* pool, Metrics* metrics,
                Options options, iamri::ContinueCheck call_check, StreamTransport* transport,
                OpenStreams* open_streams = nullptr, Admission* admission = nullptr);

  StreamSession(const StreamSession&) = delete;
  StreamSession& operator=(const StreamSession&) = delete;

  // Starts reading; when the open streams are being ended, ends the stream at once with
  // their reason instead.
  void Start();
  // Ends the stream at once with `status` (a refused call), reading nothing.
  void Refuse(const absl::Status& status);

  // Transport: a frame was read. `settings` count for the stream's first frame only.
  void OnFrame(StreamFrame frame, const StreamSettings& settings);
  // Transport: the client closed its side (no further frame).
  void OnReadEnd();
  // Transport: a message that is not a frame (`why`): nothing after it is read, every frame
  // read before it is answered and the stream ends with INVALID_ARGUMENT.
  void OnUnreadable(const absl::Status& why);
  // Transport: the last Send ended; !ok: the client is gone.
  void OnWriteDone(bool ok);
  // Transport: the call was cancelled (the client went away, or its deadline passed).
  void OnCancel();
  // Transport: done with the call (after Close, or after the call ended without it).
  void OnClosed();

 private:
  friend class OpenStreams;

  struct Pending {
    StreamFrame frame;
    // The frame's request bytes, reserved from the admission when it was read (null: none).
    std::shared_ptr<const Admission::Ticket> bytes;
    Clock::time_point received;
    // Frames of the stream skipped as stale just before this one (the tracker's motion model
    // predicts over them).
    int skipped_before = 0;
  };
  // Transport operations decided under mu_, started after releasing it.
  struct Actions {
    bool read = false;
    const StreamAnswer* send = nullptr;
    std::optional<absl::Status> close;
    StreamSummary summary;
    bool release = false;
  };

  // Applies `change` (under mu_), then starts what the new state calls for.
  void Update(const std::function<void()>& change);
  absl::Status CheckContinue() const;
  void EndReading(absl::Status error) ABSL_EXCLUSIVE_LOCKS_REQUIRED(mu_);
  void Answer(StreamAnswer answer) ABSL_EXCLUSIVE_LOCKS_REQUIRED(mu_);
  void StartTracking(const StreamSettings& settings) ABSL_EXCLUSIVE_LOCKS_REQUIRED(mu_);
  void SkipStale() ABSL_EXCLUSIVE_LOCKS_REQUIRED(mu_);
  void SubmitFrames() ABSL_EXCLUSIVE_LOCKS_REQUIRED(mu_);
  bool WantsFrame() const ABSL_EXCLUSIVE_LOCKS_REQUIRED(mu_);
  Actions Pump() ABSL_EXCLUSIVE_LOCKS_REQUIRED(mu_);
  // Starts `actions` (mu_ not held); the session may be destroyed once it returns.
  void Run(Actions actions);
  // The pool's jobs.
  StreamAnswer Identify(const Pending& pending);
  void Defer(const iamri::IdentifyOptions& options, const Targets& targets);
  void OnJobDone(std::optional<StreamAnswer> answer);
  // OpenStreams::EndAll: Hold() keeps the session from being released (false: it is being
  // released already); Stop() ends it with `why` like OnUnreadable, frames read and not yet
  // started answered with `why`, and lets it go (the hold's end).
  bool Hold();
  void Stop(const absl::Status& why);

  const IdentificationEngine* const engine_;
  WorkerPool* const pool_;
  Metrics* const metrics_;
  const Options options_;
  const iamri::ContinueCheck call_check_;
  StreamTransport* const transport_;
  OpenStreams* const open_streams_;
  Admission* const admission_;
  std::atomic<bool> cancelled_{false};

  absl::Mutex mu_;
  bool reading_ ABSL_GUARDED_BY(mu_) = false;
  bool read_closed_ ABSL_GUARDED_BY(mu_) = false;
  bool sending_ ABSL_GUARDED_BY(mu_) = false;
  bool client_gone_ ABSL_GUARDED_BY(mu_) = false;
  bool close_called_ ABSL_GUARDED_BY(mu_) = false;
  bool closed_ ABSL_GUARDED_BY(mu_) = false;
  bool released_ ABSL_GUARDED_BY(mu_) = false;
  bool skip_stale_ ABSL_GUARDED_BY(mu_) = false;
  // Jobs of the session in the pool: frames being identified, and deferred whole frames.
  int in_flight_ ABSL_GUARDED_BY(mu_) = 0;
  int background_ ABSL_GUARDED_BY(mu_) = 0;
  // Holds of OpenStreams::EndAll, which keep the session from being released.
  int held_ ABSL_GUARDED_BY(mu_) = 0;
  std::deque<Pending> pending_ ABSL_GUARDED_BY(mu_);
  std::deque<StreamAnswer> answers_ ABSL_GUARDED_BY(mu_);  // Front is being sent.
  // Why reading ended early; the stream's status once all is answered.
  absl::Status stream_error_ ABSL_GUARDED_BY(mu_);
  StreamSummary summary_ ABSL_GUARDED_BY(mu_);
  std::optional<iamri::CameraIntrinsics> camera_ ABSL_GUARDED_BY(mu_);
  std::optional<RigidTransform> camera_mount_ ABSL_GUARDED_BY(mu_);

  // The stream's tracking state: written once, by the first frame, before any job is submitted
  // (the pool's queue orders it before every job); then only read. Null: not tracked.
  std::unique_ptr<iamri::Tracker> tracker_;
  absl::Status tracking_status_;
  // Taken by the one frame that uses the tracker (never by untracked frames, which run at once
  // up to max_in_flight). The tracker's deferred whole frames run beside it (the Tracker is
  // thread-safe for that).
  absl::Mutex tracker_mu_;
};

// The sessions of a server's open streams, so that its shutdown ends them at once (an open
// stream would otherwise wait for its client's next frame until the grace period is over).
//
// Thread-safety: thread-safe. Lock order: this object's lock, then a session's.
class OpenStreams {
 public:
  // Every open session, and every session started from now on, ends with `why` (the stream's
  // status, e.g. UNAVAILABLE): reading stops, the frames being identified are answered (they
  // stop at their next check once the call's own check says so), frames read and not started
  // are answered `why`.
  void EndAll(const absl::Status& why);

 private:
  friend class StreamSession;
  // OK, or the reason the open streams are being ended (the session ends at once).
  absl::Status Add(StreamSession* session);
  void Remove(StreamSession* session);

  absl::Mutex mu_;
  absl::flat_hash_set<StreamSession*> sessions_ ABSL_GUARDED_BY(mu_);
  absl::Status ending_ ABSL_GUARDED_BY(mu_);
};

}  // namespace iamri::server

#endif  // IAMRI_SERVER_IDENTIFICATION_STREAM_SESSION_H_
