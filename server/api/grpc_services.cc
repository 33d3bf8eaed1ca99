#include "server/api/grpc_services.h"

#include <atomic>
#include <chrono>
#include <deque>
#include <functional>
#include <memory>
#include <optional>
#include <random>
#include <string>
#include <utility>

#include <grpc/grpc_security_constants.h>

#include "absl/base/thread_annotations.h"
#include "absl/strings/str_format.h"
#include "absl/strings/str_join.h"
#include "absl/synchronization/mutex.h"
#include "core/status_macros.h"
#include "core/timing.h"
#include "server/api/grpc_status.h"
#include "server/observability/log.h"
#include "server/api/proto_convert.h"

namespace iamri::server {
namespace {

using SystemTime = std::chrono::system_clock::time_point;

// Answers of one stream waiting to be written; no further frame is read beyond this, so a
// client that does not read its answers cannot make the server buffer without bound.
constexpr size_t kMaxQueuedAnswers = 64;

absl::Status CheckCall(const ServiceContext* c, bool cancelled, SystemTime deadline) {
  const int64_t stop_at = c->stop_at_unix_ns.load(std::memory_order_relaxed);
  if (stop_at != 0 && absl::GetCurrentTimeNanos() >= stop_at) {
    // Answered before gRPC cancels the call, so that the client gets the reason the log shows.
    return absl::UnavailableError(
        "the server is shutting down and the call did not finish within its grace period; "
        "send it again");
  }
  if (std::chrono::system_clock::now() >= deadline) {
    return absl::DeadlineExceededError("the call's deadline passed before its work was done");
  }
  if (cancelled) return absl::CancelledError("the call was cancelled");
  return absl::OkStatus();
}

LogLevel LevelFor(absl::StatusCode code) {
  switch (code) {
    case absl::StatusCode::kOk:
    case absl::StatusCode::kInvalidArgument:
    case absl::StatusCode::kNotFound:
    case absl::StatusCode::kAlreadyExists:
    case absl::StatusCode::kFailedPrecondition:
    case absl::StatusCode::kCancelled:
    case absl::StatusCode::kOutOfRange:
      return LogLevel::kInfo;
    case absl::StatusCode::kResourceExhausted:
    case absl::StatusCode::kUnauthenticated:
    case absl::StatusCode::kPermissionDenied:
    case absl::StatusCode::kDeadlineExceeded:
    case absl::StatusCode::kUnavailable:
      return LogLevel::kWarning;
    default:
      return LogLevel::kError;
  }
}

// The templates asked for, for the log: how many, and their ids (cut when written).
void AddTemplates(const google::protobuf::RepeatedPtrField<std::string>& ids, LogFields* fields) {
  fields->Add("templates", ids.size());
  if (!ids.empty()) fields->Add("template_ids", absl::StrJoin(ids, ","));
}

// A new random request id, 16 hex digits.
std::string NewRequestId() {
  thread_local std::mt19937_64 random{std::random_device{}()};
  return absl::StrFormat("%016x", random());
}

// The call's `authorization` metadata value; empty when it has none.
absl::string_view Authorization(const grpc::CallbackServerContext* ctx) {
  const auto& metadata = ctx->client_metadata();
  const auto found = metadata.find("authorization");
  if (found == metadata.end()) return {};
  return absl::string_view(found->second.data(), found->second.size());
}

// True when the call's connection is TLS (gRPC's transport security type "ssl").
bool ArrivedOverTls(const grpc::CallbackServerContext& ctx) {
  const std::shared_ptr<const grpc::AuthContext> auth = ctx.auth_context();
  if (auth == nullptr) return false;
  for (const grpc::string_ref& type :
       auth->FindPropertyValues(GRPC_TRANSPORT_SECURITY_TYPE_PROPERTY_NAME)) {
    if (type == GRPC_SSL_TRANSPORT_SECURITY_TYPE) return true;
  }
  return false;
}

// The caller's principal (its token's name, for the log), or why it may not make the call;
// an unnamed principal when the server needs no tokens.
absl::StatusOr<Principal> Authorize(const ServiceContext* c, const grpc::CallbackServerContext* ctx,
                                    Role required) {
  if (c->require_tls && !ArrivedOverTls(*ctx)) {
    return absl::UnauthenticatedError(
        "this port is plaintext and serves only the health service: call the API over TLS on "
        "the server's gRPC port");
  }
  if (c->tokens == nullptr) return Principal{};
  return c->tokens->Authorize(Authorization(ctx), required);
}

// Records the metrics and writes the one log line of a finished call. The call's request id is
// in the log line and in the response's initial and trailing metadata (kRequestIdKey). Also
// authorizes the call (`required`): allowed() is checked before any work.
class CallLog {
 public:
  CallLog(const ServiceContext* c, const char* method, grpc::CallbackServerContext* ctx,
          Role required)
      : c_(c),
        method_(method),
        peer_(ctx->peer()),
        request_id_(NewRequestId()),
        start_(Clock::now()),
        principal_(Authorize(c, ctx, required)) {
    ctx->AddInitialMetadata(kRequestIdKey, request_id_);
    ctx->AddTrailingMetadata(kRequestIdKey, request_id_);
  }

  // OK, or UNAUTHENTICATED / PERMISSION_DENIED.
  absl::Status allowed() const { return principal_.status(); }

  void Finish(const absl::Status& status, const LogFields& details) const {
    const double ms = MillisecondsSince(start_);
    c_->metrics->RecordCall(method_, status.code(), ms / 1000.0);
    LogFields fields;
    fields.Add("request_id", request_id_)
        .Add("method", method_)
        .Add("peer", peer_);
    if (principal_.ok() && !principal_->name.empty()) fields.Add("client", principal_->name);
    fields.Add("code", absl::StatusCodeToString(status.code()))
        .Add("latency_ms", ms);
    for (const auto& [key, value] : details.fields()) {
      std::visit([&, k = key](const auto& v) { fields.Add(k, v); }, value);
    }
    if (!status.ok()) fields.Add("error", status.message());
    LogLine(LevelFor(status.code()), "rpc", fields);
  }

  const char* method() const { return method_; }
  const std::string& request_id() const { return request_id_; }

 private:
  const ServiceContext* const c_;
  const char* const method_;
  const std::string peer_;
  const std::string request_id_;
  const Clock::time_point start_;
  const absl::StatusOr<Principal> principal_;
};

// The one parser of every method's requests: `bytes` parsed as `message` the way gRPC's typed
// methods parse them (grpc::SerializationTraits, reading the call's slices in place; the copy of
// the ByteBuffer shares them). INVALID_ARGUMENT naming the message type and the size when the
// bytes are not that message.
absl::Status ParseRequest(const grpc::ByteBuffer& bytes, google::protobuf::MessageLite* message) {
  grpc::ByteBuffer shared(bytes);
  const size_t size = shared.Length();
  if (grpc::SerializationTraits<google::protobuf::MessageLite>::Deserialize(&shared, message)
          .ok()) {
    return absl::OkStatus();
  }
  return absl::InvalidArgumentError(absl::StrFormat(
      "the request is not a valid %s protobuf (%d bytes)", message->GetTypeName(), size));
}

// `message` serialized into `bytes` the way gRPC's typed methods serialize a response (it fails
// only for a message over protobuf's 2 GiB limit).
absl::Status SerializeResponse(const google::protobuf::MessageLite& message,
                               grpc::ByteBuffer* bytes) {
  bool own_buffer = false;
  if (grpc::SerializationTraits<google::protobuf::MessageLite>::Serialize(message, bytes,
                                                                          &own_buffer)
          .ok()) {
    return absl::OkStatus();
  }
  return absl::InternalError(absl::StrFormat("a %s of %d bytes could not be serialized",
                                             message.GetTypeName(), message.ByteSizeLong()));
}

void FinishUnary(grpc::ServerUnaryReactor* reactor, const CallLog& log, const absl::Status& status,
                 const LogFields& details) {
  log.Finish(status, details);
  reactor->Finish(ToGrpcStatus(status));
}

// What a unary call does with its request: fills the response and `details` (for the log line).
template <typename Request, typename Response>
using UnaryWork =
    std::function<absl::Status(const Request& request, Response* response, LogFields* details)>;

// Where a unary call's work runs: the pool for anything that waits for the CPU or a disk.
enum class RunOn { kReactionThread, kPool };

// One unary call: authorizes it, parses its request, runs `work` (on the pool: RESOURCE_EXHAUSTED
// at once when the queue is full) and finishes the call with its status and, when OK, the
// serialized response.
template <typename Request, typename Response>
grpc::ServerUnaryReactor* ServeUnary(const ServiceContext* c, grpc::CallbackServerContext* ctx,
                                     const char* method, Role required, RunOn run_on,
                                     const grpc::ByteBuffer* request_bytes,
                                     grpc::ByteBuffer* response_bytes,
                                     UnaryWork<Request, Response> work) {
  grpc::ServerUnaryReactor* reactor = ctx->DefaultReactor();
  auto log = std::make_shared<const CallLog>(c, method, ctx, required);
  if (!log->allowed().ok()) {
    FinishUnary(reactor, *log, log->allowed(), LogFields());
    return reactor;
  }
  auto request = std::make_shared<Request>();
  if (const absl::Status parsed = ParseRequest(*request_bytes, request.get()); !parsed.ok()) {
    FinishUnary(reactor, *log, parsed, LogFields());
    return reactor;
  }
  auto run = [c, ctx, reactor, log, request, response_bytes, work = std::move(work)] {
    absl::Status status = CheckCall(c, ctx->IsCancelled(), ctx->deadline());
    LogFields details;
    Response response;
    if (status.ok()) status = work(*request, &response, &details);
    if (status.ok()) status = SerializeResponse(response, response_bytes);
    FinishUnary(reactor, *log, status, details);
  };
  if (run_on == RunOn::kReactionThread) {
    run();
    return reactor;
  }
  const absl::Status submitted = c->pool->TrySubmit(std::move(run));
  if (!submitted.ok()) FinishUnary(reactor, *log, submitted, LogFields());
  return reactor;
}

bool SkipStale(const v1::IdentifyStreamRequest& request) { return request.skip_stale(); }
bool SkipStale(const v1::BatchIdentifyRequest&) { return false; }

// How the stream's modules are followed (from its first request); nullopt: not at all (batches
// are not ordered).
std::optional<iamri::TrackerOptions> Tracking(const v1::IdentifyStreamRequest& request) {
  if (request.tracking().disabled()) return std::nullopt;
  return ToTrackerOptions(request.tracking());
}
std::optional<iamri::TrackerOptions> Tracking(const v1::BatchIdentifyRequest&) {
  return std::nullopt;
}

// Both streaming methods: reads frames, works on up to max_in_flight of them at once on the
// pool and writes the answers in the order they finish. With max_in_flight == 1 that is request
// order. With skip_stale (read from the first request) the stream reads on while a frame is
// worked on, and when the worker gets free only the newest waiting frame is worked on; the
// older ones are answered as skipped. A message that is not a Request ends the stream: nothing
// after it is read, every frame read before it is answered, and the call finishes with
// INVALID_ARGUMENT.
//
// All gRPC operations are started outside mu_ (gRPC may run reactions inline). The reactor
// deletes itself once gRPC is done with it (OnDone) and no job of it is left in the pool.
template <typename Request>
class FrameStreamReactor final : public RawBidiReactor {
 public:
  FrameStreamReactor(const ServiceContext* c, grpc::CallbackServerContext* ctx, const char* method,
                     int max_in_flight, int read_ahead)
      : c_(c),
        log_(c, method, ctx, Role::kReader),
        deadline_(ctx->deadline()),
        max_in_flight_(max_in_flight),
        read_ahead_(read_ahead) {
    constructed_.store(true, std::memory_order_release);
    if (const absl::Status allowed = log_.allowed(); !allowed.ok()) {
      {
        absl::MutexLock lock(&mu_);
        finish_called_ = true;
      }
      log_.Finish(allowed, LogFields());
      this->Finish(ToGrpcStatus(allowed));
      return;
    }
    {
      absl::MutexLock lock(&mu_);
      reading_ = true;
    }
    this->StartRead(&read_buffer_);
  }

  void OnReadDone(bool ok) override {
    SeeConstruction();
    // Parsed outside mu_ (a frame may be megabytes): read_buffer_ is this reaction's until the
    // next StartRead, which only the Pump below decides.
    Request request;
    const absl::Status parsed = ok ? ParseRequest(read_buffer_, &request) : absl::OkStatus();
    read_buffer_.Clear();
    Actions actions;
    {
      absl::MutexLock lock(&mu_);
      reading_ = false;
      if (!ok) {
        read_closed_ = true;
      } else if (!parsed.ok()) {
        EndReading(absl::InvalidArgumentError(
            absl::StrCat("stream message ", frames_ + 1, ": ", parsed.message(),
                         "; the stream ends there, nothing after it was read")));
      } else {
        if (frames_ == 0) {
          skip_stale_ = SkipStale(request);
          StartTracking(request);
        }
        ++frames_;
        KeepCamera(&request);
        if (skip_stale_) {
          // Every waiting frame is stale now: keep its id for the answer, free its pixels.
          for (Pending& older : pending_) older.request.reset();
        }
        const uint64_t frame_id = request.frame_id();
        pending_.push_back(
            Pending{frame_id, std::make_shared<const Request>(std::move(request)), Clock::now()});
      }
      actions = Pump();
    }
    Run(actions);
  }

  void OnWriteDone(bool ok) override {
    SeeConstruction();
    Actions actions;
    {
      absl::MutexLock lock(&mu_);
      writing_ = false;
      out_.pop_front();
      if (!ok) client_gone_ = true;
      actions = Pump();
    }
    Run(actions);
  }

  void OnCancel() override {
    SeeConstruction();
    cancelled_.store(true);
    Actions actions;
    {
      absl::MutexLock lock(&mu_);
      actions = Pump();
    }
    Run(actions);
  }

  void OnDone() override {
    SeeConstruction();
    bool destroy = false;
    {
      absl::MutexLock lock(&mu_);
      done_ = true;
      destroy = in_flight_ == 0 && background_ == 0;
    }
    if (destroy) delete this;
  }

 private:
  struct Pending {
    uint64_t frame_id = 0;
    std::shared_ptr<const Request> request;  // Null once the frame is known to be stale.
    Clock::time_point received;
    // Frames of the stream skipped as stale just before this one (the tracker's motion model
    // predicts over them).
    int skipped_before = 0;
  };
  // gRPC operations decided under mu_, started after releasing it.
  struct Actions {
    bool read = false;
    const grpc::ByteBuffer* write = nullptr;
    std::optional<grpc::Status> finish;
  };

  void Run(const Actions& actions) {
    if (actions.read) this->StartRead(&read_buffer_);
    if (actions.write != nullptr) this->StartWrite(actions.write);
    if (actions.finish) this->Finish(*actions.finish);  // Last: `this` may be deleted after.
  }

  absl::Status CheckContinue() const { return CheckCall(c_, cancelled_.load(), deadline_); }

  // Reads no further message; the call finishes with `error` once every frame read is answered.
  void EndReading(absl::Status error) ABSL_EXCLUSIVE_LOCKS_REQUIRED(mu_) {
    read_closed_ = true;
    if (stream_error_.ok()) stream_error_ = std::move(error);
  }

  // `result` serialized at the end of the answers to write.
  void Queue(const v1::FrameResult& result) ABSL_EXCLUSIVE_LOCKS_REQUIRED(mu_) {
    out_.emplace_back();
    const absl::Status serialized = SerializeResponse(result, &out_.back());
    if (serialized.ok()) return;
    out_.pop_back();
    EndReading(serialized);
  }

  // A frame without a camera uses the last one the stream gave.
  void KeepCamera(Request* request) ABSL_EXCLUSIVE_LOCKS_REQUIRED(mu_) {
    if (request->options().has_camera()) {
      camera_ = request->options().camera();
    } else if (camera_) {
      *request->mutable_options()->mutable_camera() = *camera_;
    }
  }

  // The stream's tracker, when its first request asks for tracking (no identification here).
  void StartTracking(const Request& first) {
    const std::optional<iamri::TrackerOptions> options = Tracking(first);
    if (!options) return;
    absl::MutexLock lock(&tracker_mu_);
    absl::StatusOr<std::unique_ptr<iamri::Tracker>> tracker = c_->engine->NewTracker(*options);
    if (tracker.ok()) {
      tracker_ = *std::move(tracker);
    } else {
      tracking_status_ = absl::InvalidArgumentError(
          absl::StrCat("stream tracking: ", tracker.status().message()));
    }
  }

  // Worker thread: identify one frame (with the stream's tracker, one frame at a time).
  v1::FrameResult Process(const Pending& pending) {
    const double queue_ms = MillisecondsSince(pending.received);
    v1::FrameResult result;
    result.set_frame_id(pending.request->frame_id());
    const v1::IdentifyOptions& options = pending.request->options();
    absl::StatusOr<iamri::IdentifyResult> identified;
    iamri::Tracker* deferring = nullptr;  // The tracker deferred a whole frame.
    {
      absl::MutexLock lock(&tracker_mu_);
      const ImageInput image = ToImageInput(pending.request->frame());
      const auto check = [this] { return CheckContinue(); };
      if (!tracking_status_.ok()) {
        identified = tracking_status_;
      } else if (!tracker_) {
        identified = c_->engine->Run(image, ToTemplateIds(options), ToIdentifyOptions(options),
                                     check);
      } else {
        tracker_->Skip(pending.skipped_before);
        absl::StatusOr<iamri::TrackedFrame> tracked = c_->engine->RunTracked(
            image, ToTemplateIds(options), ToIdentifyOptions(options), check, tracker_.get());
        identified = tracked.ok() ? absl::StatusOr<iamri::IdentifyResult>(
                                        std::move(tracked->result))
                                  : tracked.status();
        if (tracked.ok() && tracked->full_frame_deferred) deferring = tracker_.get();
      }
    }
    if (deferring != nullptr) Defer(deferring, options);
    const absl::Status status = identified.status();
    ToProto(status, result.mutable_status());
    int detections = 0;
    if (identified.ok()) {
      identified->timings.queue_ms = queue_ms;
      ToProto(*identified, result.mutable_result());
      detections = static_cast<int>(identified->detections.size());
    }
    c_->metrics->RecordFrame(log_.method(), status.code(),
                             MillisecondsSince(pending.received) / 1000.0, detections);
    LogLine(LogLevel::kDebug, "frame",
            LogFields()
                .Add("request_id", log_.request_id())
                .Add("method", log_.method())
                .Add("frame_id", static_cast<int64_t>(pending.request->frame_id()))
                .Add("code", absl::StatusCodeToString(status.code()))
                .Add("detections", detections));
    return result;
  }

  // Worker thread: the whole frame `tracker` deferred is identified by a background thread of
  // the pool (as the CPU the workers leave allows) while the stream's frames go on.
  void Defer(iamri::Tracker* tracker, const v1::IdentifyOptions& options) {
    {
      absl::MutexLock lock(&mu_);
      ++background_;
    }
    auto identify = [this, tracker, ids = ToTemplateIds(options),
                     look_for = ToIdentifyOptions(options)] {
      const Clock::time_point start = Clock::now();
      const absl::Status identified = c_->engine->IdentifyDeferred(
          ids, look_for, [this] { return CheckContinue(); }, tracker);
      LogLine(LogLevel::kDebug, "deferred full frame",
              LogFields()
                  .Add("request_id", log_.request_id())
                  .Add("code", absl::StatusCodeToString(identified.code()))
                  .Add("ms", MillisecondsSince(start)));
      OnBackgroundDone();
    };
    const absl::Status submitted =
        c_->pool->TrySubmit(std::move(identify), WorkerPool::Priority::kBackground);
    if (!submitted.ok()) {
      tracker->CancelDeferred();
      OnBackgroundDone();
    }
  }

  void OnBackgroundDone() {
    bool destroy = false;
    {
      absl::MutexLock lock(&mu_);
      --background_;
      destroy = done_ && in_flight_ == 0 && background_ == 0;
    }
    if (destroy) delete this;
  }

  void OnFrameDone(v1::FrameResult result) {
    Actions actions;
    bool destroy = false;
    {
      absl::MutexLock lock(&mu_);
      --in_flight_;
      if (!finish_called_) {
        if (result.status().code() != 0) ++errors_;
        Queue(result);
        actions = Pump();
      }
      destroy = done_ && in_flight_ == 0 && background_ == 0;
    }
    if (destroy) {
      delete this;
      return;
    }
    Run(actions);
  }

  Actions Pump() ABSL_EXCLUSIVE_LOCKS_REQUIRED(mu_) {
    Actions actions;
    if (finish_called_) return actions;
    const bool stopping = cancelled_.load() || client_gone_;
    if (stopping) {
      pending_.clear();
    } else {
      if (skip_stale_ && in_flight_ == 0) {
        int skipped_now = 0;
        while (pending_.size() > 1) {
          v1::FrameResult skipped;
          skipped.set_frame_id(pending_.front().frame_id);
          skipped.set_skipped(true);
          skipped.mutable_status()->set_code(0);
          Queue(skipped);
          c_->metrics->RecordSkippedFrame(log_.method());
          ++skipped_;
          skipped_now += 1 + pending_.front().skipped_before;
          pending_.pop_front();
        }
        if (!pending_.empty()) pending_.front().skipped_before += skipped_now;
      }
      while (in_flight_ < max_in_flight_ && !pending_.empty()) {
        Pending next = std::move(pending_.front());
        pending_.pop_front();
        const uint64_t frame_id = next.frame_id;
        absl::Status submitted = c_->pool->TrySubmit([this, next] { OnFrameDone(Process(next)); });
        if (submitted.ok()) {
          ++in_flight_;
        } else {
          v1::FrameResult refused;
          refused.set_frame_id(frame_id);
          ToProto(submitted, refused.mutable_status());
          c_->metrics->RecordFrame(log_.method(), submitted.code(), 0.0, 0);
          ++errors_;
          Queue(refused);
        }
      }
      const size_t window = static_cast<size_t>(max_in_flight_ + read_ahead_);
      if (!reading_ && !read_closed_ && pending_.size() + out_.size() < kMaxQueuedAnswers &&
          (skip_stale_ || in_flight_ + pending_.size() < window)) {
        reading_ = true;
        actions.read = true;
      }
      if (!writing_ && !out_.empty()) {
        writing_ = true;
        actions.write = &out_.front();
      }
    }
    const bool drained = read_closed_ && pending_.empty() && in_flight_ == 0 && out_.empty();
    if (!writing_ && (stopping || drained)) {
      finish_called_ = true;
      absl::Status status = stream_error_;
      if (stopping) {
        status = CheckContinue();
        if (status.ok()) status = absl::CancelledError("the client went away");
      }
      log_.Finish(status,
                  LogFields().Add("frames", frames_).Add("skipped", skipped_).Add("errors", errors_));
      actions.finish = ToGrpcStatus(status);
    }
    return actions;
  }

  const ServiceContext* const c_;
  const CallLog log_;
  const SystemTime deadline_;
  const int max_in_flight_;
  const int read_ahead_;
  std::atomic<bool> cancelled_{false};
  // gRPC hands the reactor from the thread that constructed it to the threads that call it
  // back through synchronisation inside libgrpc, which ThreadSanitizer does not see (Debian's
  // gRPC is not built with it): every reaction first acquires what the constructor released,
  // so that TSan sees the construction (mu_ included) ordered before it. One atomic load.
  std::atomic<bool> constructed_{false};
  void SeeConstruction() const {
    static_cast<void>(constructed_.load(std::memory_order_acquire));
  }
  grpc::ByteBuffer read_buffer_;  // Owned by gRPC while reading_.

  absl::Mutex mu_;
  bool reading_ ABSL_GUARDED_BY(mu_) = false;
  bool read_closed_ ABSL_GUARDED_BY(mu_) = false;
  bool writing_ ABSL_GUARDED_BY(mu_) = false;
  bool client_gone_ ABSL_GUARDED_BY(mu_) = false;
  bool finish_called_ ABSL_GUARDED_BY(mu_) = false;
  bool done_ ABSL_GUARDED_BY(mu_) = false;
  bool skip_stale_ ABSL_GUARDED_BY(mu_) = false;
  int in_flight_ ABSL_GUARDED_BY(mu_) = 0;
  // Deferred whole frames not yet given back to the tracker (at most one).
  int background_ ABSL_GUARDED_BY(mu_) = 0;
  std::deque<Pending> pending_ ABSL_GUARDED_BY(mu_);
  std::deque<grpc::ByteBuffer> out_ ABSL_GUARDED_BY(mu_);  // Serialized; front is being written.
  // Why reading ended early (a malformed message); the call's status once all is answered.
  absl::Status stream_error_ ABSL_GUARDED_BY(mu_);
  int frames_ ABSL_GUARDED_BY(mu_) = 0;
  int skipped_ ABSL_GUARDED_BY(mu_) = 0;
  int errors_ ABSL_GUARDED_BY(mu_) = 0;
  std::optional<v1::CameraIntrinsics> camera_ ABSL_GUARDED_BY(mu_);
  // The stream's tracking state; taken by the one frame being worked on (IdentifyStream works
  // on one frame at a time).
  absl::Mutex tracker_mu_;
  // Set once, by the first request. Its deferred whole frames are identified beside the frames
  // (the Tracker is thread-safe for that).
  std::unique_ptr<iamri::Tracker> tracker_ ABSL_GUARDED_BY(tracker_mu_);
  absl::Status tracking_status_ ABSL_GUARDED_BY(tracker_mu_);
};

}  // namespace

grpc::ServerUnaryReactor* TemplateServiceImpl::RegisterTemplate(grpc::CallbackServerContext* ctx,
                                                                const grpc::ByteBuffer* request,
                                                                grpc::ByteBuffer* response) {
  const ServiceContext* c = c_;
  return ServeUnary<v1::RegisterTemplateRequest, v1::RegisterTemplateResponse>(
      c_, ctx, "RegisterTemplate", Role::kAdmin, RunOn::kPool, request, response,
      [c](const v1::RegisterTemplateRequest& request, v1::RegisterTemplateResponse* response,
          LogFields* details) {
        details->Add("template", request.id());
        TemplateSpec spec = ToTemplateSpec(request);
        absl::StatusOr<cv::Mat> image = DecodeImage(ToImageInput(request.image()), c->limits);
        if (!image.ok()) {
          return absl::Status(image.status().code(),
                              absl::StrCat("template image: ", image.status().message()));
        }
        spec.image = *std::move(image);
        IAMRI_ASSIGN_OR_RETURN(const TemplateInfo info, c->registry->Register(spec));
        ToProto(info, response->mutable_template_info());
        details->Add("version", info.version).Add("features", info.feature_count);
        return absl::OkStatus();
      });
}

grpc::ServerUnaryReactor* TemplateServiceImpl::GetTemplate(grpc::CallbackServerContext* ctx,
                                                           const grpc::ByteBuffer* request,
                                                           grpc::ByteBuffer* response) {
  const ServiceContext* c = c_;
  return ServeUnary<v1::GetTemplateRequest, v1::TemplateInfo>(
      c_, ctx, "GetTemplate", Role::kReader, RunOn::kReactionThread, request, response,
      [c](const v1::GetTemplateRequest& request, v1::TemplateInfo* response, LogFields* details) {
        details->Add("template", request.id());
        IAMRI_ASSIGN_OR_RETURN(const TemplateInfo info, c->registry->Get(request.id()));
        ToProto(info, response);
        if (!request.include_image()) return absl::OkStatus();
        IAMRI_ASSIGN_OR_RETURN(const std::vector<std::shared_ptr<const RegisteredTemplate>> found,
                               c->registry->Resolve({request.id()}));
        IAMRI_ASSIGN_OR_RETURN(const std::string png, c->registry->StoredImagePng(*found.front()));
        AddImageAndKeypoints(*found.front()->prepared, png, response);
        return absl::OkStatus();
      });
}

grpc::ServerUnaryReactor* TemplateServiceImpl::ListTemplates(grpc::CallbackServerContext* ctx,
                                                             const grpc::ByteBuffer* request,
                                                             grpc::ByteBuffer* response) {
  const ServiceContext* c = c_;
  return ServeUnary<v1::ListTemplatesRequest, v1::ListTemplatesResponse>(
      c_, ctx, "ListTemplates", Role::kReader, RunOn::kReactionThread, request, response,
      [c](const v1::ListTemplatesRequest& request, v1::ListTemplatesResponse* response,
          LogFields* details) {
        IAMRI_ASSIGN_OR_RETURN(const TemplatePage page,
                               c->registry->List(request.page_size(), request.page_token()));
        for (const TemplateInfo& info : page.templates) ToProto(info, response->add_templates());
        response->set_next_page_token(page.next_page_token);
        details->Add("templates", static_cast<int64_t>(page.templates.size()));
        return absl::OkStatus();
      });
}

grpc::ServerUnaryReactor* TemplateServiceImpl::DeleteTemplate(grpc::CallbackServerContext* ctx,
                                                              const grpc::ByteBuffer* request,
                                                              grpc::ByteBuffer* response) {
  const ServiceContext* c = c_;
  // On the pool: the store write waits for the disk.
  return ServeUnary<v1::DeleteTemplateRequest, v1::DeleteTemplateResponse>(
      c_, ctx, "DeleteTemplate", Role::kAdmin, RunOn::kPool, request, response,
      [c](const v1::DeleteTemplateRequest& request, v1::DeleteTemplateResponse*,
          LogFields* details) {
        details->Add("template", request.id());
        return c->registry->Delete(request.id());
      });
}

grpc::ServerUnaryReactor* IdentificationServiceImpl::Identify(grpc::CallbackServerContext* ctx,
                                                              const grpc::ByteBuffer* request,
                                                              grpc::ByteBuffer* response) {
  const ServiceContext* c = c_;
  const Clock::time_point received = Clock::now();
  return ServeUnary<v1::IdentifyRequest, v1::IdentifyResponse>(
      c_, ctx, "Identify", Role::kReader, RunOn::kPool, request, response,
      [c, ctx, received](const v1::IdentifyRequest& request, v1::IdentifyResponse* response,
                         LogFields* details) {
        const double queue_ms = MillisecondsSince(received);
        const v1::IdentifyOptions& options = request.options();
        AddTemplates(options.template_ids(), details);
        absl::StatusOr<iamri::IdentifyResult> result = c->engine->Run(
            ToImageInput(request.frame()), ToTemplateIds(options), ToIdentifyOptions(options),
            [c, ctx] { return CheckCall(c, ctx->IsCancelled(), ctx->deadline()); });
        const int detections = result.ok() ? static_cast<int>(result->detections.size()) : 0;
        c->metrics->RecordFrame("Identify", result.status().code(),
                                MillisecondsSince(received) / 1000.0, detections);
        if (!result.ok()) return result.status();
        result->timings.queue_ms = queue_ms;
        ToProto(*result, response);
        details->Add("detections", detections).Add("features", result->frame_features);
        return absl::OkStatus();
      });
}

RawBidiReactor* IdentificationServiceImpl::IdentifyStream(grpc::CallbackServerContext* ctx) {
  // One frame at a time per stream keeps the answers in request order.
  return new FrameStreamReactor<v1::IdentifyStreamRequest>(c_, ctx, "IdentifyStream", 1,
                                                           c_->stream_read_ahead);
}

RawBidiReactor* IdentificationServiceImpl::BatchIdentify(grpc::CallbackServerContext* ctx) {
  return new FrameStreamReactor<v1::BatchIdentifyRequest>(c_, ctx, "BatchIdentify",
                                                          c_->batch_max_in_flight, 0);
}

}  // namespace iamri::server
