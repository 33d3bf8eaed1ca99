#include "server/api/grpc_services.h"

#include <atomic>
#include <chrono>
#include <deque>
#include <functional>
#include <memory>
#include <random>
#include <string>
#include <utility>

#include <grpc/grpc_security_constants.h>

#include "absl/base/thread_annotations.h"
#include "absl/strings/match.h"
#include "absl/strings/str_cat.h"
#include "absl/strings/str_format.h"
#include "absl/strings/str_join.h"
#include "absl/strings/strip.h"
#include "absl/synchronization/mutex.h"
#include "absl/time/clock.h"
#include "absl/time/time.h"
#include "core/status_macros.h"
#include "core/timing.h"
#include "server/api/grpc_status.h"
#include "server/observability/log.h"
#include "server/api/proto_convert.h"
#include "server/identification/stream_session.h"

namespace iamri::server {
namespace {

using SystemTime = std::chrono::system_clock::time_point;

// Answers of one stream waiting to be written; no further frame is read beyond this, so a
// client that does not read its answers cannot make the server buffer without bound.
constexpr size_t kMaxQueuedAnswers = 64;

// GetTemplate with its image: reads of a template that was overwritten between resolving it
// and reading its image, at most, a little further apart each time, before the call answers
// ABORTED.
constexpr int kTemplateReadAttempts = 3;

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

// A cancellation this close to the call's deadline is the deadline's: the client's deadline
// started before the request reached the server (connection set-up and the network included),
// so its client gives up a little before the server's copy of the deadline passes.
constexpr absl::Duration kDeadlineSlack = absl::Seconds(1);

// What the client of a call that gRPC cancelled saw: the server's shutdown (UNAVAILABLE), its
// deadline, or its own cancellation (or it went away).
absl::Status CancelledCallStatus(const ServiceContext* c, SystemTime deadline) {
  const int64_t stop_at = c->stop_at_unix_ns.load(std::memory_order_relaxed);
  if (stop_at != 0 && absl::GetCurrentTimeNanos() >= stop_at) {
    return absl::UnavailableError("the server is shutting down; the call was cut at the end of "
                                  "its grace period");
  }
  if (absl::FromChrono(deadline) - absl::Now() < kDeadlineSlack) {
    return absl::DeadlineExceededError("the call's deadline passed");
  }
  return absl::CancelledError("the client cancelled the call or went away");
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
    case absl::StatusCode::kAborted:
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

// gRPC's peer text without the scheme and the port: "ipv4:10.0.0.7:5123" -> "10.0.0.7",
// "ipv6:[::1]:5123" -> "::1".
absl::string_view PeerAddress(absl::string_view peer) {
  if (const size_t colon = peer.find(':'); colon != absl::string_view::npos) {
    peer.remove_prefix(colon + 1);
  }
  if (absl::ConsumePrefix(&peer, "[")) return peer.substr(0, peer.find(']'));
  const size_t port = peer.rfind(':');
  return port == absl::string_view::npos ? peer : peer.substr(0, port);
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
    int64_t suppressed = 0;
    if (!status.ok() && c_->rejection_log != nullptr &&
        !c_->rejection_log->Admit(
            absl::StrCat(PeerAddress(peer_), " ", method_, " ",
                         absl::StatusCodeToString(status.code())),
            &suppressed)) {
      return;
    }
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
    if (suppressed > 0) fields.Add("suppressed", suppressed);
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
                                     const char* method, Role required,
                                     const std::function<RunOn(const Request&)>& run_on_for,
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
  const RunOn run_on = run_on_for(*request);
  // A pool job is admitted first (its peer's share, the memory its request holds: gRPC's copy
  // until the call finishes and the parsed one); the ticket goes with the job.
  std::shared_ptr<const Admission::Ticket> ticket;
  if (run_on == RunOn::kPool && c->admission != nullptr) {
    absl::StatusOr<Admission::Ticket> admitted = c->admission->Admit(
        PeerAddress(ctx->peer()), 2 * static_cast<int64_t>(request_bytes->Length()));
    if (!admitted.ok()) {
      FinishUnary(reactor, *log, admitted.status(), LogFields());
      return reactor;
    }
    ticket = std::make_shared<const Admission::Ticket>(*std::move(admitted));
  }
  auto run = [c, ctx, reactor, log, request, response_bytes, ticket, work = std::move(work)] {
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

// The same, every request run on `run_on`.
template <typename Request, typename Response>
grpc::ServerUnaryReactor* ServeUnary(const ServiceContext* c, grpc::CallbackServerContext* ctx,
                                     const char* method, Role required, RunOn run_on,
                                     const grpc::ByteBuffer* request_bytes,
                                     grpc::ByteBuffer* response_bytes,
                                     UnaryWork<Request, Response> work) {
  return ServeUnary<Request, Response>(
      c, ctx, method, required, [run_on](const Request&) { return run_on; }, request_bytes,
      response_bytes, std::move(work));
}

// How the stream is worked on, from its first request: batches are not ordered, so neither
// skipped as stale nor tracked.
StreamSettings Settings(const v1::IdentifyStreamRequest& request) {
  StreamSettings settings;
  settings.skip_stale = request.skip_stale();
  if (!request.tracking().disabled()) settings.tracking = ToTrackerOptions(request.tracking());
  return settings;
}
StreamSettings Settings(const v1::BatchIdentifyRequest&) { return StreamSettings(); }

// The frame of a stream request; the frame owns the request its image views.
template <typename Request>
StreamFrame ToStreamFrame(Request request) {
  auto owner = std::make_shared<const Request>(std::move(request));
  StreamFrame frame;
  frame.frame_id = owner->frame_id();
  frame.request_bytes = static_cast<int64_t>(owner->ByteSizeLong());
  frame.image = ToImageInput(owner->frame());
  frame.targets = ToTargets(owner->options());
  absl::StatusOr<iamri::IdentifyOptions> options = ToIdentifyOptions(owner->options());
  if (options.ok()) {
    frame.options = *std::move(options);
  } else {
    frame.options_error = options.status();
  }
  frame.owner = std::move(owner);
  return frame;
}

// Both streaming methods: the stream's gRPC reads, writes and finish, for a StreamSession
// (server/identification/stream_session.h), which schedules the frames. Every message is parsed
// here: one that is not a Request ends the stream (the session answers what was read before it
// and finishes with INVALID_ARGUMENT).
//
// The reactor deletes itself when the session releases it: gRPC is done with the call
// (OnDone) and no job of the session is left in the pool.
template <typename Request>
class FrameStreamReactor final : public RawBidiReactor, private StreamTransport {
 public:
  FrameStreamReactor(const ServiceContext* c, grpc::CallbackServerContext* ctx, const char* method,
                     int max_in_flight, int read_ahead)
      : c_(c),
        ctx_(ctx),
        log_(c, method, ctx, Role::kReader),
        session_(c->engine, c->pool, c->metrics,
                 StreamSession::Options{method, log_.request_id(),
                                        std::string(PeerAddress(ctx->peer())), max_in_flight,
                                        read_ahead, kMaxQueuedAnswers},
                 [c, deadline = ctx->deadline()] { return CheckCall(c, false, deadline); }, this,
                 c->open_streams, c->admission) {
    constructed_.store(true, std::memory_order_release);
    if (const absl::Status allowed = log_.allowed(); !allowed.ok()) {
      session_.Refuse(allowed);
      return;
    }
    session_.Start();
  }

  void OnReadDone(bool ok) override {
    SeeConstruction();
    if (!ok) {
      session_.OnReadEnd();
      return;
    }
    // read_buffer_ is this reaction's until the next ReadNext, which the session starts only
    // after one of the calls below.
    Request request;
    const absl::Status parsed = ParseRequest(read_buffer_, &request);
    read_buffer_.Clear();
    if (!parsed.ok()) {
      session_.OnUnreadable(parsed);
      return;
    }
    const StreamSettings settings = Settings(request);
    session_.OnFrame(ToStreamFrame(std::move(request)), settings);
  }

  void OnWriteDone(bool ok) override {
    SeeConstruction();
    session_.OnWriteDone(ok);
  }

  void OnCancel() override {
    SeeConstruction();
    session_.OnCancel();
  }

  void OnDone() override {
    SeeConstruction();
    // Logged now, as the client saw it: a call cancelled before its status reached the client
    // (its deadline, the client gone, the server's shutdown) ended for the client with that
    // reason, whatever the session closed it with (a failed read looks like the client's
    // half-close). gRPC knows that once the call is done.
    if (closed_.load(std::memory_order_acquire)) {
      const absl::Status status =
          ctx_->IsCancelled() ? CancelledCallStatus(c_, ctx_->deadline()) : closed_with_;
      log_.Finish(status, LogFields()
                              .Add("frames", summary_.frames)
                              .Add("skipped", summary_.skipped)
                              .Add("errors", summary_.errors));
    }
    session_.OnClosed();
  }

 private:
  void ReadNext() override { this->StartRead(&read_buffer_); }

  absl::Status Send(const StreamAnswer& answer) override {
    v1::FrameResult result;
    result.set_frame_id(answer.frame_id);
    result.set_skipped(answer.skipped);
    ToProto(answer.result.status(), result.mutable_status());
    if (answer.result.ok() && !answer.skipped) ToProto(*answer.result, result.mutable_result());
    write_buffer_.Clear();
    IAMRI_RETURN_IF_ERROR(SerializeResponse(result, &write_buffer_));
    this->StartWrite(&write_buffer_);
    return absl::OkStatus();
  }

  void Close(const absl::Status& status, const StreamSummary& summary) override {
    closed_with_ = status;
    summary_ = summary;
    closed_.store(true, std::memory_order_release);
    this->Finish(ToGrpcStatus(status));
  }

  void Release() override { delete this; }

  const ServiceContext* const c_;
  grpc::CallbackServerContext* const ctx_;
  const CallLog log_;
  // What Close finished the call with, written before Finish and read in OnDone, which gRPC
  // calls after it on another thread. closed_ (released by Close, acquired by OnDone) says that
  // Close ran and orders these writes before the reads for ThreadSanitizer too, which does not
  // see libgrpc's own synchronisation (see constructed_).
  absl::Status closed_with_;
  StreamSummary summary_;
  std::atomic<bool> closed_{false};
  // gRPC hands the reactor from the thread that constructed it to the threads that call it
  // back through synchronisation inside libgrpc, which ThreadSanitizer does not see (Debian's
  // gRPC is not built with it): every reaction first acquires what the constructor released,
  // so that TSan sees the construction (the session's included) ordered before it. One atomic
  // load.
  std::atomic<bool> constructed_{false};
  void SeeConstruction() const {
    static_cast<void>(constructed_.load(std::memory_order_acquire));
  }
  grpc::ByteBuffer read_buffer_;   // Owned by gRPC while a read is started.
  grpc::ByteBuffer write_buffer_;  // Owned by gRPC while a write is started.
  StreamSession session_;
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
  // The info alone is in memory; the image is read from the store, on the pool.
  return ServeUnary<v1::GetTemplateRequest, v1::TemplateInfo>(
      c_, ctx, "GetTemplate", Role::kReader,
      [](const v1::GetTemplateRequest& request) {
        return request.include_image() ? RunOn::kPool : RunOn::kReactionThread;
      },
      request, response,
      [c](const v1::GetTemplateRequest& request, v1::TemplateInfo* response, LogFields* details) {
        details->Add("template", request.id());
        if (!request.include_image()) {
          IAMRI_ASSIGN_OR_RETURN(const TemplateInfo info, c->registry->Get(request.id()));
          ToProto(info, response);
          return absl::OkStatus();
        }
        // Info, image and features of one version: the one held when resolved, whose image the
        // store still holds (an overwrite in between is read again).
        absl::Status read;
        for (int attempt = 0; attempt < kTemplateReadAttempts; ++attempt) {
          IAMRI_ASSIGN_OR_RETURN(
              const std::vector<std::shared_ptr<const RegisteredTemplate>> found,
              c->registry->Resolve({request.id()}));
          const RegisteredTemplate& held = *found.front();
          absl::StatusOr<std::string> png = c->registry->StoredImagePng(held);
          if (png.ok()) {
            ToProto(held.info, response);
            AddImageAndKeypoints(*held.prepared, *png, response);
            return absl::OkStatus();
          }
          read = png.status();
          if (!absl::IsAborted(read)) break;
          // The registration that wrote the store commits its version in a moment.
          absl::SleepFor(absl::Milliseconds(10 * (attempt + 1)));
        }
        return read;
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

grpc::ServerUnaryReactor* TemplateServiceImpl::RegisterModule(grpc::CallbackServerContext* ctx,
                                                              const grpc::ByteBuffer* request,
                                                              grpc::ByteBuffer* response) {
  const ServiceContext* c = c_;
  // On the pool: the store write waits for the disk.
  return ServeUnary<v1::RegisterModuleRequest, v1::RegisterModuleResponse>(
      c_, ctx, "RegisterModule", Role::kAdmin, RunOn::kPool, request, response,
      [c](const v1::RegisterModuleRequest& request, v1::RegisterModuleResponse* response,
          LogFields* details) {
        details->Add("module", request.module().id());
        IAMRI_ASSIGN_OR_RETURN(const Module module, ToModule(request.module()));
        IAMRI_ASSIGN_OR_RETURN(const Module held,
                               c->registry->RegisterModule(module, request.overwrite()));
        ToProto(held, response->mutable_module());
        details->Add("version", held.version).Add("faces", static_cast<int64_t>(held.faces.size()));
        return absl::OkStatus();
      });
}

grpc::ServerUnaryReactor* TemplateServiceImpl::GetModule(grpc::CallbackServerContext* ctx,
                                                         const grpc::ByteBuffer* request,
                                                         grpc::ByteBuffer* response) {
  const ServiceContext* c = c_;
  return ServeUnary<v1::GetModuleRequest, v1::Module>(
      c_, ctx, "GetModule", Role::kReader, RunOn::kReactionThread, request, response,
      [c](const v1::GetModuleRequest& request, v1::Module* response, LogFields* details) {
        details->Add("module", request.id());
        IAMRI_ASSIGN_OR_RETURN(const Module module, c->registry->GetModule(request.id()));
        ToProto(module, response);
        return absl::OkStatus();
      });
}

grpc::ServerUnaryReactor* TemplateServiceImpl::ListModules(grpc::CallbackServerContext* ctx,
                                                           const grpc::ByteBuffer* request,
                                                           grpc::ByteBuffer* response) {
  const ServiceContext* c = c_;
  return ServeUnary<v1::ListModulesRequest, v1::ListModulesResponse>(
      c_, ctx, "ListModules", Role::kReader, RunOn::kReactionThread, request, response,
      [c](const v1::ListModulesRequest& request, v1::ListModulesResponse* response,
          LogFields* details) {
        IAMRI_ASSIGN_OR_RETURN(const ModulePage page,
                               c->registry->ListModules(request.page_size(), request.page_token()));
        for (const Module& module : page.modules) ToProto(module, response->add_modules());
        response->set_next_page_token(page.next_page_token);
        details->Add("modules", static_cast<int64_t>(page.modules.size()));
        return absl::OkStatus();
      });
}

grpc::ServerUnaryReactor* TemplateServiceImpl::DeleteModule(grpc::CallbackServerContext* ctx,
                                                            const grpc::ByteBuffer* request,
                                                            grpc::ByteBuffer* response) {
  const ServiceContext* c = c_;
  // On the pool: the store write waits for the disk.
  return ServeUnary<v1::DeleteModuleRequest, v1::DeleteModuleResponse>(
      c_, ctx, "DeleteModule", Role::kAdmin, RunOn::kPool, request, response,
      [c](const v1::DeleteModuleRequest& request, v1::DeleteModuleResponse*, LogFields* details) {
        details->Add("module", request.id());
        return c->registry->DeleteModule(request.id());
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
        const absl::StatusOr<iamri::IdentifyOptions> look_for = ToIdentifyOptions(options);
        absl::StatusOr<iamri::IdentifyResult> result =
            look_for.ok()
                ? c->engine->Run(
                      ToImageInput(request.frame()), ToTargets(options), *look_for,
                      [c, ctx] { return CheckCall(c, ctx->IsCancelled(), ctx->deadline()); })
                : absl::StatusOr<iamri::IdentifyResult>(look_for.status());
        const int detections = result.ok() ? static_cast<int>(result->detections.size()) : 0;
        c->metrics->RecordFrame("Identify", result.status().code(),
                                MillisecondsSince(received) / 1000.0, detections);
        if (!result.ok()) return result.status();
        result->timings.queue_ms = queue_ms;
        ToProto(*result, response);
        details->Add("detections", detections)
            .Add("modules", static_cast<int64_t>(result->modules.size()))
            .Add("features", result->frame_features);
        return absl::OkStatus();
      });
}

RawBidiReactor* IdentificationServiceImpl::IdentifyStream(grpc::CallbackServerContext* ctx) {
  // One frame at a time per stream keeps the answers in request order.
  return new FrameStreamReactor<v1::IdentifyStreamRequest>(c_, ctx, "IdentifyStream", 1,
                                                           c_->stream_read_ahead);
}

RawBidiReactor* IdentificationServiceImpl::BatchIdentify(grpc::CallbackServerContext* ctx) {
  const int in_flight = c_->batch_max_in_flight > 0 ? c_->batch_max_in_flight
                                                   : c_->pool->options().workers;
  return new FrameStreamReactor<v1::BatchIdentifyRequest>(c_, ctx, "BatchIdentify", in_flight,
                                                          0);
}

}  // namespace iamri::server
