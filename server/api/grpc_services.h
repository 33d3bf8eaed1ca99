// The thin gRPC adapter: callback-API services that turn requests into domain calls, run every
// expensive step on the worker pool (never on a gRPC reaction thread) and turn domain statuses
// into gRPC statuses (through ToGrpcStatus only).
//
// Every method is a raw callback method (grpc::ByteBuffer in and out): the adapter parses each
// request itself, so that bytes that are not the request message are answered INVALID_ARGUMENT
// with a message and logged like every call. (With gRPC 1.51's typed callback methods gRPC parses
// the request first and answers a failure UNIMPLEMENTED with no message, and on a stream a failed
// read looks like the client's half-close; our own grpc::SerializationTraits would not change
// that, since the callback handler drops the status they return.) Requests are parsed and
// responses serialized with gRPC's own protobuf traits: the same work as the typed methods, no
// extra copy. Reflection is unaffected: it describes the services' real message types from the
// generated descriptors.
//
// Thread-safety: the services are stateless besides the shared ServiceContext; each stream
// reactor's state is its StreamSession's (server/identification/stream_session.h), which guards
// it with a mutex.
#ifndef IAMRI_SERVER_GRPC_SERVICES_H_
#define IAMRI_SERVER_GRPC_SERVICES_H_

#include <grpcpp/grpcpp.h>

#include <atomic>
#include <cstdint>

#include "iamri/v1/identification_service.grpc.pb.h"
#include "iamri/v1/template_service.grpc.pb.h"
#include "server/identification/admission.h"
#include "server/identification/frame_decoder.h"
#include "server/identification/identification_engine.h"
#include "server/identification/stream_session.h"
#include "server/identification/worker_pool.h"
#include "server/observability/log.h"
#include "server/observability/metrics.h"
#include "server/security/auth_tokens.h"
#include "server/store/template_registry.h"

namespace iamri::server {

// Response metadata key of the request id every call gets (also in its log line).
inline constexpr char kRequestIdKey[] = "x-request-id";

// What the services work with; everything pointed to outlives the services and every job they
// have submitted (the pool is shut down before they are destroyed).
struct ServiceContext {
  TemplateRegistry* registry = nullptr;
  const IdentificationEngine* engine = nullptr;
  WorkerPool* pool = nullptr;
  Metrics* metrics = nullptr;
  // The log lines of calls that did not end OK, per peer address, method and status code;
  // null: every call's line is written.
  LogRateLimiter* rejection_log = nullptr;
  // Role tokens every call of these services needs; null: every call is allowed.
  const TokenFile* tokens = nullptr;
  // Calls must arrive over TLS (the server has TLS and may also listen on a plaintext health
  // port); others are refused UNAUTHENTICATED.
  bool require_tls = false;
  // Limits of template images.
  DecodeLimits limits;
  // IdentifyStream: frames read ahead of the one being worked on (without skip_stale).
  int stream_read_ahead = kDefaultStreamReadAhead;
  // BatchIdentify: frames of one batch in the pool at once; 0 means the pool's worker count
  // (Server::Options::batch_max_in_flight).
  int batch_max_in_flight = 0;
  // Admits the pool's jobs (per peer address and by request bytes); null: every job.
  Admission* admission = nullptr;
  // The open streams' sessions, which the server's shutdown ends at once.
  OpenStreams* open_streams = nullptr;
  // Set by the server's shutdown (absl::GetCurrentTimeNanos; 0 until then): calls still running
  // at that time stop at their next check and answer UNAVAILABLE, before the grace period ends.
  std::atomic<int64_t> stop_at_unix_ns{0};
};

// TemplateService with every method raw.
using RawTemplateService = v1::TemplateService::WithRawCallbackMethod_RegisterTemplate<
    v1::TemplateService::WithRawCallbackMethod_GetTemplate<
        v1::TemplateService::WithRawCallbackMethod_ListTemplates<
            v1::TemplateService::WithRawCallbackMethod_DeleteTemplate<
                v1::TemplateService::WithRawCallbackMethod_RegisterModule<
                    v1::TemplateService::WithRawCallbackMethod_GetModule<
                        v1::TemplateService::WithRawCallbackMethod_ListModules<
                            v1::TemplateService::WithRawCallbackMethod_DeleteModule<
                                v1::TemplateService::Service>>>>>>>>;

// IdentificationService with every method raw.
using RawIdentificationService = v1::IdentificationService::WithRawCallbackMethod_Identify<
    v1::IdentificationService::WithRawCallbackMethod_IdentifyStream<
        v1::IdentificationService::WithRawCallbackMethod_BatchIdentify<
            v1::IdentificationService::Service>>>;

// The bidirectional streams' reactor type.
using RawBidiReactor = grpc::ServerBidiReactor<grpc::ByteBuffer, grpc::ByteBuffer>;

// Request: v1::RegisterTemplateRequest, response: v1::RegisterTemplateResponse; and so on, as
// in proto/iamri/v1/template_service.proto.
class TemplateServiceImpl final : public RawTemplateService {
 public:
  explicit TemplateServiceImpl(const ServiceContext* context) : c_(context) {}

  grpc::ServerUnaryReactor* RegisterTemplate(grpc::CallbackServerContext* ctx,
                                             const grpc::ByteBuffer* request,
                                             grpc::ByteBuffer* response) override;
  grpc::ServerUnaryReactor* GetTemplate(grpc::CallbackServerContext* ctx,
                                        const grpc::ByteBuffer* request,
                                        grpc::ByteBuffer* response) override;
  grpc::ServerUnaryReactor* ListTemplates(grpc::CallbackServerContext* ctx,
                                          const grpc::ByteBuffer* request,
                                          grpc::ByteBuffer* response) override;
  grpc::ServerUnaryReactor* DeleteTemplate(grpc::CallbackServerContext* ctx,
                                           const grpc::ByteBuffer* request,
                                           grpc::ByteBuffer* response) override;
  // Modules: v1::RegisterModuleRequest -> v1::RegisterModuleResponse, and so on; the roles of
  // the template methods (admin registers and deletes, reader reads).
  grpc::ServerUnaryReactor* RegisterModule(grpc::CallbackServerContext* ctx,
                                           const grpc::ByteBuffer* request,
                                           grpc::ByteBuffer* response) override;
  grpc::ServerUnaryReactor* GetModule(grpc::CallbackServerContext* ctx,
                                      const grpc::ByteBuffer* request,
                                      grpc::ByteBuffer* response) override;
  grpc::ServerUnaryReactor* ListModules(grpc::CallbackServerContext* ctx,
                                        const grpc::ByteBuffer* request,
                                        grpc::ByteBuffer* response) override;
  grpc::ServerUnaryReactor* DeleteModule(grpc::CallbackServerContext* ctx,
                                         const grpc::ByteBuffer* request,
                                         grpc::ByteBuffer* response) override;

 private:
  const ServiceContext* const c_;
};

// Identify: v1::IdentifyRequest -> v1::IdentifyResponse; IdentifyStream: v1::IdentifyStreamRequest
// -> v1::FrameResult; BatchIdentify: v1::BatchIdentifyRequest -> v1::FrameResult. A stream
// message that is not its request message ends the stream with INVALID_ARGUMENT once every frame
// read before it is answered (nothing after it is read: its frame id is unknown, so no answer
// could name the frame).
class IdentificationServiceImpl final : public RawIdentificationService {
 public:
  explicit IdentificationServiceImpl(const ServiceContext* context) : c_(context) {}

  grpc::ServerUnaryReactor* Identify(grpc::CallbackServerContext* ctx,
                                     const grpc::ByteBuffer* request,
                                     grpc::ByteBuffer* response) override;
  RawBidiReactor* IdentifyStream(grpc::CallbackServerContext* ctx) override;
  RawBidiReactor* BatchIdentify(grpc::CallbackServerContext* ctx) override;

 private:
  const ServiceContext* const c_;
};

}  // namespace iamri::server

#endif  // IAMRI_SERVER_GRPC_SERVICES_H_
