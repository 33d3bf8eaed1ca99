// The thin gRPC adapter: callback-API services that turn requests into domain calls, run every
// expensive step on the worker pool (never on a gRPC reaction thread) and turn domain statuses
// into gRPC statuses (through ToGrpcStatus only).
//
// Thread-safety: the services are stateless besides the shared ServiceContext; each stream
// reactor guards its own state with a mutex.
#ifndef IAMRI_SERVER_GRPC_SERVICES_H_
#define IAMRI_SERVER_GRPC_SERVICES_H_

#include <grpcpp/grpcpp.h>

#include <atomic>
#include <cstdint>

#include "iamri/v1/identification_service.grpc.pb.h"
#include "iamri/v1/template_service.grpc.pb.h"
#include "server/auth_tokens.h"
#include "server/frame_decoder.h"
#include "server/identification_engine.h"
#include "server/metrics.h"
#include "server/template_registry.h"
#include "server/worker_pool.h"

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
  // Role tokens every call of these services needs; null: every call is allowed.
  const TokenFile* tokens = nullptr;
  // Limits of template images.
  DecodeLimits limits;
  // IdentifyStream: frames read ahead of the one being worked on (without skip_stale).
  int stream_read_ahead = 1;
  // BatchIdentify: frames of one batch in the pool at once.
  int batch_max_in_flight = 1;
  // Set by the server's shutdown (absl::GetCurrentTimeNanos; 0 until then): calls still running
  // at that time stop at their next check and answer UNAVAILABLE, before the grace period ends.
  std::atomic<int64_t> stop_at_unix_ns{0};
};

class TemplateServiceImpl final : public v1::TemplateService::CallbackService {
 public:
  explicit TemplateServiceImpl(const ServiceContext* context) : c_(context) {}

  grpc::ServerUnaryReactor* RegisterTemplate(grpc::CallbackServerContext* ctx,
                                             const v1::RegisterTemplateRequest* request,
                                             v1::RegisterTemplateResponse* response) override;
  grpc::ServerUnaryReactor* GetTemplate(grpc::CallbackServerContext* ctx,
                                        const v1::GetTemplateRequest* request,
                                        v1::TemplateInfo* response) override;
  grpc::ServerUnaryReactor* ListTemplates(grpc::CallbackServerContext* ctx,
                                          const v1::ListTemplatesRequest* request,
                                          v1::ListTemplatesResponse* response) override;
  grpc::ServerUnaryReactor* DeleteTemplate(grpc::CallbackServerContext* ctx,
                                           const v1::DeleteTemplateRequest* request,
                                           v1::DeleteTemplateResponse* response) override;

 private:
  const ServiceContext* const c_;
};

class IdentificationServiceImpl final : public v1::IdentificationService::CallbackService {
 public:
  explicit IdentificationServiceImpl(const ServiceContext* context) : c_(context) {}

  grpc::ServerUnaryReactor* Identify(grpc::CallbackServerContext* ctx,
                                     const v1::IdentifyRequest* request,
                                     v1::IdentifyResponse* response) override;
  grpc::ServerBidiReactor<v1::IdentifyStreamRequest, v1::FrameResult>* IdentifyStream(
      grpc::CallbackServerContext* ctx) override;
  grpc::ServerBidiReactor<v1::BatchIdentifyRequest, v1::FrameResult>* BatchIdentify(
      grpc::CallbackServerContext* ctx) override;

 private:
  const ServiceContext* const c_;
};

}  // namespace iamri::server

#endif  // IAMRI_SERVER_GRPC_SERVICES_H_
