#include "server/identification/stream_session.h"

#include <utility>
#include <vector>

#include "absl/strings/str_cat.h"
#include "server/observability/log.h"

namespace iamri::server {

StreamSession::StreamSession(const IdentificationEngine* engine, WorkerPool* pool, Metrics* metrics,
                             Options options, iamri::ContinueCheck call_check,
                             StreamTransport* transport, OpenStreams* open_streams,
                             Admission* admission)
    : engine_(engine),
      pool_(pool),
      metrics_(metrics),
      options_(std::move(options)),
      call_check_(std::move(call_check)),
      transport_(transport),
      open_streams_(open_streams),
      admission_(admission) {}

void StreamSession::Start() {
  if (open_streams_ != nullptr) {
    if (absl::Status ending = open_streams_->Add(this); !ending.ok()) {
      Refuse(ending);
      return;
    }
  }
  {
    absl::MutexLock lock(&mu_);
    // Ended by OpenStreams::EndAll since it was added: closed already, nothing to read.
    if (close_called_) return;
    reading_ = true;
  }
  transport_->ReadNext();
}

void StreamSession::Refuse(const absl::Status& status) {
  {
    absl::MutexLock lock(&mu_);
    close_called_ = true;
  }
  transport_->Close(status, StreamSummary());
}

void StreamSession::OnFrame(StreamFrame frame, const StreamSettings& settings) {
  Update([&]() ABSL_EXCLUSIVE_LOCKS_REQUIRED(mu_) {
    reading_ = false;
    if (summary_.frames == 0) {
      skip_stale_ = settings.skip_stale;
      StartTracking(settings);
    }
    ++summary_.frames;
    if (frame.options.camera) {
      camera_ = frame.options.camera;
    } else {
      frame.options.camera = camera_;
    }
    if (frame.options.camera_mount) {
      camera_mount_ = frame.options.camera_mount;
    } else {
      frame.options.camera_mount = camera_mount_;
    }
    // Its bytes are held from now on (read ahead of its job, they count like a job's); refused,
    // it is answered so and the frames waiting stay as they were.
    std::shared_ptr<const Admission::Ticket> bytes;
    if (admission_ != nullptr) {
      absl::StatusOr<Admission::Ticket> reserved = admission_->Reserve(frame.request_bytes);
      if (!reserved.ok()) {
        metrics_->RecordFrame(options_.method, reserved.status().code(), 0.0, 0);
        Answer(StreamAnswer{frame.frame_id, false, reserved.status()});
        return;
      }
      bytes = std::make_shared<const Admission::Ticket>(*std::move(reserved));
    }
    if (skip_stale_) {
      // Every waiting frame is stale now: keep its id for the answer, free its pixels.
      for (Pending& older : pending_) {
        older.frame.owner.reset();
        older.frame.image = NoImage{};
        older.bytes.reset();
      }
    }
    pending_.push_back(Pending{std::move(frame), std::move(bytes), Clock::now()});
  });
}

void StreamSession::OnReadEnd() {
  Update([&]() ABSL_EXCLUSIVE_LOCKS_REQUIRED(mu_) {
    reading_ = false;
    read_closed_ = true;
  });
}

void StreamSession::OnUnreadable(const absl::Status& why) {
  Update([&]() ABSL_EXCLUSIVE_LOCKS_REQUIRED(mu_) {
    reading_ = false;
    EndReading(absl::Status(
        why.code(), absl::StrCat("stream message ", summary_.frames + 1, ": ", why.message(),
                                 "; the stream ends there, nothing after it "
                                 "was read")));
  });
}

void StreamSession::OnWriteDone(bool ok) {
  Update([&]() ABSL_EXCLUSIVE_LOCKS_REQUIRED(mu_) {
    sending_ = false;
    answers_.pop_front();
    if (!ok) client_gone_ = true;
  });
}

void StreamSession::OnCancel() {
  cancelled_.store(true);
  Update([] {});
}

void StreamSession::OnClosed() {
  Update([&]() ABSL_EXCLUSIVE_LOCKS_REQUIRED(mu_) { closed_ = true; });
}

bool StreamSession::Hold() {
  absl::MutexLock lock(&mu_);
  if (released_) return false;
  ++held_;
  return true;
}

void StreamSession::Stop(const absl::Status& why) {
  Update([&]() ABSL_EXCLUSIVE_LOCKS_REQUIRED(mu_) {
    --held_;
    if (close_called_) return;
    EndReading(why);
    for (Pending& pending : pending_) {
      metrics_->RecordFrame(options_.method, why.code(), 0.0, 0);
      Answer(StreamAnswer{pending.frame.frame_id, false, why});
    }
    pending_.clear();
  });
}

void StreamSession::Update(const std::function<void()>& change) {
  Actions actions;
  {
    absl::MutexLock lock(&mu_);
    change();
    actions = Pump();
  }
  Run(std::move(actions));
}

absl::Status StreamSession::CheckContinue() const {
  // The call's own checks first: on shutdown the client gets the reason the log shows, before
  // gRPC cancels the call.
  if (absl::Status status = iamri::AskToContinue(call_check_); !status.ok()) return status;
  if (cancelled_.load()) return absl::CancelledError("the call was cancelled");
  return absl::OkStatus();
}

void StreamSession::EndReading(absl::Status error) {
  read_closed_ = true;
  if (stream_error_.ok()) stream_error_ = std::move(error);
}

void StreamSession::Answer(StreamAnswer answer) {
  if (answer.skipped) {
    ++summary_.skipped;
    metrics_->RecordSkippedFrame(options_.method);
  } else if (!answer.result.ok()) {
    ++summary_.errors;
  }
  answers_.push_back(std::move(answer));
}

void StreamSession::StartTracking(const StreamSettings& settings) {
  if (!settings.tracking) return;
  absl::StatusOr<std::unique_ptr<iamri::Tracker>> tracker = engine_->NewTracker(*settings.tracking);
  if (tracker.ok()) {
    tracker_ = *std::move(tracker);
  } else {
    tracking_status_ =
        absl::InvalidArgumentError(absl::StrCat("stream tracking: ", tracker.status().message()));
  }
}

void StreamSession::SkipStale() {
  if (!skip_stale_ || in_flight_ != 0) return;
  int skipped_now = 0;
  while (pending_.size() > 1) {
    StreamAnswer skipped;
    skipped.frame_id = pending_.front().frame.frame_id;
    skipped.skipped = true;
    skipped.result = iamri::IdentifyResult();
    Answer(std::move(skipped));
    skipped_now += 1 + pending_.front().skipped_before;
    pending_.pop_front();
  }
  if (!pending_.empty()) pending_.front().skipped_before += skipped_now;
}

void StreamSession::SubmitFrames() {
  while (in_flight_ < options_.max_in_flight && !pending_.empty()) {
    auto next = std::make_shared<const Pending>(std::move(pending_.front()));
    pending_.pop_front();
    std::shared_ptr<const Admission::Ticket> ticket;
    if (admission_ != nullptr) {
      absl::StatusOr<Admission::Ticket> admitted = admission_->Admit(options_.peer, 0);
      if (!admitted.ok()) {
        metrics_->RecordFrame(options_.method, admitted.status().code(), 0.0, 0);
        Answer(StreamAnswer{next->frame.frame_id, false, admitted.status()});
        continue;
      }
      ticket = std::make_shared<const Admission::Ticket>(*std::move(admitted));
    }
    // The tickets (the job's, and its frame's bytes in `next`) are given back when the job is
    // destroyed, after its answer.
    const absl::Status submitted =
        pool_->TrySubmit([this, next, ticket] { OnJobDone(Identify(*next)); });
    if (submitted.ok()) {
      ++in_flight_;
      continue;
    }
    metrics_->RecordFrame(options_.method, submitted.code(), 0.0, 0);
    Answer(StreamAnswer{next->frame.frame_id, false, submitted});
  }
}

bool StreamSession::WantsFrame() const {
  if (reading_ || read_closed_ || pending_.size() + answers_.size() >= options_.max_queued) {
    return false;
  }
  const size_t window = static_cast<size_t>(options_.max_in_flight + options_.read_ahead);
  return skip_stale_ || in_flight_ + pending_.size() < window;
}

StreamSession::Actions StreamSession::Pump() {
  Actions actions;
  if (close_called_) {
    actions.release =
        !released_ && closed_ && in_flight_ == 0 && background_ == 0 && held_ == 0;
    released_ = released_ || actions.release;
    return actions;
  }
  const bool stopping = cancelled_.load() || client_gone_;
  if (stopping) {
    pending_.clear();
  } else {
    SkipStale();
    SubmitFrames();
    if (WantsFrame()) {
      reading_ = true;
      actions.read = true;
    }
    if (!sending_ && !answers_.empty()) {
      sending_ = true;
      actions.send = &answers_.front();
    }
  }
  const bool drained = read_closed_ && pending_.empty() && in_flight_ == 0 && answers_.empty();
  if (!sending_ && (stopping || drained)) {
    close_called_ = true;
    absl::Status status = stream_error_;
    if (stopping) {
      status = CheckContinue();
      if (status.ok()) status = absl::CancelledError("the client went away");
    }
    actions.close = std::move(status);
    actions.summary = summary_;
  }
  return actions;
}

void StreamSession::Run(Actions actions) {
  while (true) {
    if (actions.release) {
      if (open_streams_ != nullptr) open_streams_->Remove(this);
      transport_->Release();  // Last: the session may be destroyed.
      return;
    }
    if (actions.read) transport_->ReadNext();
    absl::Status sent;
    if (actions.send != nullptr) sent = transport_->Send(*actions.send);
    if (sent.ok()) {
      // Last: the transport may call OnClosed from inside Close.
      if (actions.close) transport_->Close(*actions.close, actions.summary);
      return;
    }
    absl::MutexLock lock(&mu_);
    sending_ = false;
    answers_.pop_front();
    EndReading(sent);
    actions = Pump();
  }
}

StreamAnswer StreamSession::Identify(const Pending& pending) {
  const double queue_ms = MillisecondsSince(pending.received);
  const StreamFrame& frame = pending.frame;
  StreamAnswer answer{frame.frame_id, false, absl::UnknownError("not identified")};
  bool deferred = false;  // The tracker deferred a whole frame.
  const auto check = [this] { return CheckContinue(); };
  if (!tracking_status_.ok()) {
    answer.result = tracking_status_;
  } else if (!frame.options_error.ok()) {
    answer.result = frame.options_error;
  } else if (tracker_ == nullptr) {
    answer.result = engine_->Run(frame.image, frame.targets, frame.options, check);
  } else {
    absl::MutexLock lock(&tracker_mu_);
    tracker_->Skip(pending.skipped_before);
    absl::StatusOr<iamri::TrackedFrame> tracked =
        engine_->RunTracked(frame.image, frame.targets, frame.options, check, tracker_.get());
    if (tracked.ok()) {
      answer.result = std::move(tracked->result);
      deferred = tracked->full_frame_deferred;
    } else {
      answer.result = tracked.status();
    }
  }
  if (deferred) Defer(frame.options, frame.targets);
  const absl::Status status = answer.result.status();
  int detections = 0;
  if (answer.result.ok()) {
    answer.result->timings.queue_ms = queue_ms;
    detections = static_cast<int>(answer.result->detections.size());
  }
  metrics_->RecordFrame(options_.method, status.code(),
                        MillisecondsSince(pending.received) / 1000.0, detections);
  LogLine(LogLevel::kDebug, "frame",
          LogFields()
              .Add("request_id", options_.request_id)
              .Add("method", options_.method)
              .Add("frame_id", static_cast<int64_t>(frame.frame_id))
              .Add("code", absl::StatusCodeToString(status.code()))
              .Add("detections", detections));
  return answer;
}

void StreamSession::Defer(const iamri::IdentifyOptions& options, const Targets& targets) {
  {
    absl::MutexLock lock(&mu_);
    ++background_;
  }
  auto identify = [this, targets, options] {
    const Clock::time_point start = Clock::now();
    const absl::Status identified = engine_->IdentifyDeferred(
        targets, options, [this] { return CheckContinue(); }, tracker_.get());
    LogLine(LogLevel::kDebug, "deferred full frame",
            LogFields()
                .Add("request_id", options_.request_id)
                .Add("code", absl::StatusCodeToString(identified.code()))
                .Add("ms", MillisecondsSince(start)));
    OnJobDone(std::nullopt);
  };
  const absl::Status submitted =
      pool_->TrySubmit(std::move(identify), WorkerPool::Priority::kBackground);
  if (!submitted.ok()) {
    tracker_->CancelDeferred();
    OnJobDone(std::nullopt);
  }
}

void StreamSession::OnJobDone(std::optional<StreamAnswer> answer) {
  Update([&]() ABSL_EXCLUSIVE_LOCKS_REQUIRED(mu_) {
    if (answer) {
      --in_flight_;
      if (!close_called_) Answer(*std::move(answer));
    } else {
      --background_;
    }
  });
}

void OpenStreams::EndAll(const absl::Status& why) {
  std::vector<StreamSession*> held;
  {
    absl::MutexLock lock(&mu_);
    ending_ = why;
    for (StreamSession* session : sessions_) {
      // A session being released is removed and destroyed once this lock is free: not touched.
      if (session->Hold()) held.push_back(session);
    }
  }
  // Outside the lock: a stopped session may be released at once, which removes it.
  for (StreamSession* session : held) session->Stop(why);
}

absl::Status OpenStreams::Add(StreamSession* session) {
  absl::MutexLock lock(&mu_);
  if (!ending_.ok()) return ending_;
  sessions_.insert(session);
  return absl::OkStatus();
}

void OpenStreams::Remove(StreamSession* session) {
  absl::MutexLock lock(&mu_);
  sessions_.erase(session);
}

}  // namespace iamri::server
