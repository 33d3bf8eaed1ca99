#include "iamri/client.h"

#include <arpa/inet.h>
#include <google/protobuf/descriptor.h>
#include <google/protobuf/message.h>
#include <grpcpp/grpcpp.h>
#include <netdb.h>
#include <netinet/in.h>
#include <sys/socket.h>

#include <algorithm>
#include <fstream>
#include <opencv2/imgcodecs.hpp>
#include <sstream>
#include <type_traits>
#include <utility>

#include "absl/strings/match.h"
#include "absl/strings/str_cat.h"
#include "absl/strings/str_format.h"
#include "absl/strings/ascii.h"
#include "absl/strings/str_join.h"
#include "absl/strings/str_split.h"
#include "absl/types/span.h"
#include "client/tls_probe.h"
#include "core/status_macros.h"
#include "grpc/health/v1/health.grpc.pb.h"
#include "iamri/v1/identification_service.grpc.pb.h"
#include "iamri/v1/template_service.grpc.pb.h"

namespace iamri::client {
namespace {

namespace pb = ::iamri::v1;

constexpr int kHomographySize = 9;
constexpr int kRotationSize = 9;
constexpr int kTranslationSize = 3;
// Texts of gRPC's own UNAVAILABLE statuses that mean "nobody answered at that address".
constexpr absl::string_view kUnreachableHints[] = {
    "failed to connect", "Connection refused", "DNS resolution failed", "connections to all",
    "Socket closed",     "Connection reset",   "Broken pipe",           "No address"};

// Texts of gRPC's UNAVAILABLE statuses when a TLS client meets a plaintext server, or a server
// refused the handshake (no or a wrong client certificate, a certificate not signed by the CA).
constexpr absl::string_view kHandshakeHints[] = {"WRONG_VERSION_NUMBER", "Handshake failed",
                                                 "handshake failed", "SSL_ERROR", "CERTIFICATE",
                                                 "certificate"};

bool MentionsAny(const std::string& message, absl::Span<const absl::string_view> hints) {
  return std::any_of(hints.begin(), hints.end(),
                     [&](absl::string_view hint) { return absl::StrContains(message, hint); });
}

// The error of a call that found no usable connection, when TLS is the cause; OK when it is
// not. A plaintext client at a TLS server gets no gRPC answer (the server drops the
// connection, which gRPC reports like an unreachable server), and a failed handshake looks the
// same whether the server speaks no TLS or refused the certificates: the client asks the port
// itself (ServerSpeaksTls) to tell these apart.
absl::Status TlsMismatch(const std::string& message, const std::string& address, bool tls) {
  const bool handshake = MentionsAny(message, kHandshakeHints);
  const bool dropped = message.empty() || MentionsAny(message, kUnreachableHints);
  if (!handshake && !dropped) return absl::OkStatus();
  const bool server_tls = ServerSpeaksTls(address);
  if (tls && handshake && !server_tls) {
    return absl::UnavailableError(absl::StrCat(
        "the iamri server at ", address,
        " does not use TLS and this client does: drop --tls-ca / IAMRI_TLS_CA"));
  }
  if (tls && handshake) {
    return absl::UnavailableError(absl::StrCat(
        "the TLS handshake with the iamri server at ", address,
        " failed: its certificate is not signed by the CA given or does not name that host (",
        message, ")"));
  }
  if (tls && server_tls) {
    // TLS 1.3: the client's side of the handshake ends before the server checks its
    // certificate, so a refused client certificate shows as a dropped connection.
    return absl::UnavailableError(absl::StrCat(
        "the iamri server at ", address,
        " closed the TLS connection: it requires a client certificate signed by its CA "
        "(--tls-cert, --tls-key), and this client has none or one it does not accept"));
  }
  if (!tls && server_tls) {
    return absl::UnavailableError(absl::StrCat(
        "the iamri server at ", address,
        " uses TLS and this client does not: give --tls-ca FILE or IAMRI_TLS_CA (the CA of its "
        "certificate)"));
  }
  return absl::OkStatus();
}

// The canonical codes of gRPC and absl have the same numbers.
absl::Status FromGrpc(const grpc::Status& status, const std::string& address,
                      absl::Duration deadline, bool tls) {
  if (status.ok()) return absl::OkStatus();
  const std::string& message = status.error_message();
  switch (status.error_code()) {
    case grpc::StatusCode::UNAVAILABLE: {
      if (absl::Status mismatch = TlsMismatch(message, address, tls); !mismatch.ok()) {
        return mismatch;
      }
      if (message.empty() || MentionsAny(message, kUnreachableHints)) {
        return absl::UnavailableError(absl::StrCat("cannot reach the iamri server at ", address,
                                                   "; is iamri-server running there?"));
      }
      return absl::UnavailableError(
          absl::StrCat("the iamri server at ", address, " is unavailable: ", message));
    }
    case grpc::StatusCode::DEADLINE_EXCEEDED:
      return absl::DeadlineExceededError(absl::StrCat("no answer from the iamri server at ",
                                                      address, " within the deadline of ",
                                                      absl::FormatDuration(deadline)));
    case grpc::StatusCode::CANCELLED:
      return absl::CancelledError(absl::StrCat("call to ", address, " cancelled"));
    default:
      return absl::Status(static_cast<absl::StatusCode>(status.error_code()), message);
  }
}

// HOST:PORT split at the last colon; HOST keeps the brackets of an IPv6 literal.
bool SplitHostPort(absl::string_view entry, std::string* host, std::string* port) {
  const size_t colon = entry.rfind(':');
  if (colon == absl::string_view::npos || colon == 0 || colon + 1 == entry.size()) return false;
  *host = std::string(entry.substr(0, colon));
  *port = std::string(entry.substr(colon + 1));
  return true;
}

// The gRPC target of ClientOptions::address. One entry goes to gRPC as it is (its DNS resolver
// gives every address of a name, and re-resolves when connections fail). Several comma-separated
// HOST:PORT entries become one ipv4: (or ipv6:) list of literals, names resolved here, once,
// with getaddrinfo (all their addresses). The channel balances over the list with gRPC's
// round_robin policy.
absl::StatusOr<std::string> ChannelTarget(const std::string& address) {
  const std::vector<std::string> entries = absl::StrSplit(address, ',', absl::SkipWhitespace());
  if (entries.size() <= 1) return address;
  std::vector<std::string> v4;
  std::vector<std::string> v6;
  for (const std::string& raw : entries) {
    const std::string entry(absl::StripAsciiWhitespace(raw));
    std::string host;
    std::string port;
    if (!SplitHostPort(entry, &host, &port)) {
      return absl::InvalidArgumentError(
          absl::StrCat("server address \"", entry, "\" in \"", address, "\" is not HOST:PORT"));
    }
    if (absl::StartsWith(host, "[") && absl::EndsWith(host, "]")) {
      host = host.substr(1, host.size() - 2);
    }
    addrinfo hints = {};
    hints.ai_family = AF_UNSPEC;
    hints.ai_socktype = SOCK_STREAM;
    addrinfo* found = nullptr;
    if (const int rc = getaddrinfo(host.c_str(), port.c_str(), &hints, &found); rc != 0) {
      return absl::UnavailableError(absl::StrCat("cannot resolve the server address ", entry,
                                                 ": ", gai_strerror(rc)));
    }
    for (const addrinfo* a = found; a != nullptr; a = a->ai_next) {
      char text[INET6_ADDRSTRLEN] = {};
      if (a->ai_family == AF_INET) {
        inet_ntop(AF_INET, &reinterpret_cast<const sockaddr_in*>(a->ai_addr)->sin_addr, text,
                  sizeof(text));
        v4.push_back(absl::StrCat(text, ":", port));
      } else if (a->ai_family == AF_INET6) {
        inet_ntop(AF_INET6, &reinterpret_cast<const sockaddr_in6*>(a->ai_addr)->sin6_addr, text,
                  sizeof(text));
        v6.push_back(absl::StrCat("[", text, "]:", port));
      }
    }
    freeaddrinfo(found);
  }
  // One list holds one family: IPv4 when there is any.
  if (!v4.empty()) return absl::StrCat("ipv4:", absl::StrJoin(v4, ","));
  return absl::StrCat("ipv6:", absl::StrJoin(v6, ","));
}

absl::StatusOr<std::string> ReadPem(const std::string& path, const char* what) {
  std::ifstream in(path, std::ios::binary);
  if (!in) return absl::NotFoundError(absl::StrCat("cannot read the ", what, " file ", path));
  std::ostringstream text;
  text << in.rdbuf();
  return text.str();
}

// Plaintext, TLS (tls_ca_file) or mutual TLS (also tls_cert_file and tls_key_file).
absl::StatusOr<std::shared_ptr<grpc::ChannelCredentials>> ChannelCredentials(
    const ClientOptions& options) {
  if (options.tls_ca_file.empty()) return grpc::InsecureChannelCredentials();
  grpc::SslCredentialsOptions ssl;
  IAMRI_ASSIGN_OR_RETURN(ssl.pem_root_certs, ReadPem(options.tls_ca_file, "TLS CA"));
  if (!options.tls_cert_file.empty()) {
    IAMRI_ASSIGN_OR_RETURN(ssl.pem_cert_chain,
                           ReadPem(options.tls_cert_file, "TLS client certificate"));
    IAMRI_ASSIGN_OR_RETURN(ssl.pem_private_key, ReadPem(options.tls_key_file, "TLS client key"));
  }
  return grpc::SslCredentials(ssl);
}

absl::Status FrameStatusToAbsl(const pb::FrameStatus& status) {
  return absl::Status(static_cast<absl::StatusCode>(status.code()), status.message());
}

absl::Status FillImage(const Frame& frame, pb::Image* image) {
  if (!frame.encoded.empty()) {
    image->set_encoded(frame.encoded);
    return absl::OkStatus();
  }
  const cv::Mat& m = frame.pixels;
  if (m.empty()) return absl::InvalidArgumentError("empty frame: no pixels and no encoded bytes");
  if (m.type() != CV_8UC1 && m.type() != CV_8UC3) {
    return absl::InvalidArgumentError(
        absl::StrFormat("frame of OpenCV type %d: raw frames must be 8-bit gray or BGR", m.type()));
  }
  pb::RawImage* raw = image->mutable_raw();
  raw->set_width(m.cols);
  raw->set_height(m.rows);
  raw->set_stride(static_cast<int32_t>(m.step[0]));
  raw->set_format(m.channels() == 1 ? pb::PIXEL_FORMAT_GRAY8 : pb::PIXEL_FORMAT_BGR8);
  const size_t bytes = m.step[0] * (m.rows - 1) + m.cols * m.elemSize();
  raw->set_data(reinterpret_cast<const char*>(m.data), bytes);
  return absl::OkStatus();
}

void FillTransform(const RigidTransform& transform, pb::RigidTransform* out) {
  for (int i = 0; i < kRotationSize; ++i) out->add_rotation(transform.rotation.val[i]);
  for (int i = 0; i < kTranslationSize; ++i) out->add_translation_mm(transform.translation_mm[i]);
}

// Empty when the message has not 9 + 3 values (a server of another version).
std::optional<RigidTransform> ToTransform(const pb::RigidTransform& t) {
  if (t.rotation_size() != kRotationSize || t.translation_mm_size() != kTranslationSize) {
    return std::nullopt;
  }
  RigidTransform out;
  for (int i = 0; i < kRotationSize; ++i) out.rotation.val[i] = t.rotation(i);
  for (int i = 0; i < kTranslationSize; ++i) out.translation_mm[i] = t.translation_mm(i);
  return out;
}

void FillModule(const Module& module, pb::Module* out) {
  out->set_id(module.id);
  out->set_display_name(module.display_name);
  for (const ModuleFace& face : module.faces) {
    pb::ModuleFace* f = out->add_faces();
    f->set_id(face.id);
    f->set_template_id(face.template_id);
    FillTransform(face.placement, f->mutable_placement());
  }
}

Module ToModule(const pb::Module& module) {
  Module out;
  out.id = module.id();
  out.display_name = module.display_name();
  out.version = module.version();
  out.registered_unix_ms = module.registered_unix_ms();
  for (const pb::ModuleFace& face : module.faces()) {
    ModuleFace f;
    f.id = face.id();
    f.template_id = face.template_id();
    f.placement = ToTransform(face.placement()).value_or(RigidTransform{});
    out.faces.push_back(std::move(f));
  }
  return out;
}

void FillOptions(const IdentifyOptions& options, pb::IdentifyOptions* out) {
  for (const std::string& id : options.template_ids) out->add_template_ids(id);
  for (const std::string& id : options.module_ids) out->add_module_ids(id);
  if (options.camera_mount) FillTransform(*options.camera_mount, out->mutable_camera_mount());
  out->set_max_instances(options.max_instances);
  out->set_include_inlier_pairs(options.include_inlier_pairs);
  out->set_explain(options.explain);
  if (options.camera) {
    pb::CameraIntrinsics* camera = out->mutable_camera();
    camera->set_fx(options.camera->fx);
    camera->set_fy(options.camera->fy);
    camera->set_cx(options.camera->cx);
    camera->set_cy(options.camera->cy);
    for (double k : options.camera->distortion) camera->add_distortion(k);
    camera->set_lens(options.camera->lens == LensModel::kFisheye ? pb::LENS_MODEL_FISHEYE
                                                                 : pb::LENS_MODEL_PINHOLE);
  }
}

cv::Point2d ToPoint(const pb::Point& p) { return {p.x(), p.y()}; }

// Empty when the message has not 9 + 3 values (a server of another version).
std::optional<Pose> ToPose(const pb::Pose& p) {
  if (p.rotation_size() != kRotationSize || p.translation_mm_size() != kTranslationSize) {
    return std::nullopt;
  }
  Pose pose;
  for (int i = 0; i < kRotationSize; ++i) pose.rotation.val[i] = p.rotation(i);
  for (int i = 0; i < kTranslationSize; ++i) pose.translation_mm[i] = p.translation_mm(i);
  pose.reprojection_px = p.reprojection_px();
  pose.ambiguous = p.ambiguous();
  return pose;
}

Detection ToDetection(const pb::Detection& d) {
  Detection out;
  out.template_id = d.template_id();
  out.template_version = d.template_version();
  if (d.homography_size() == kHomographySize) {
    for (int i = 0; i < kHomographySize; ++i) out.homography.val[i] = d.homography(i);
  }
  for (const pb::Point& p : d.outline()) out.outline.push_back(ToPoint(p));
  out.center = ToPoint(d.center());
  out.matches = d.matches();
  out.inliers = d.inliers();
  out.score = d.score();
  out.visible_fraction = d.visible_fraction();
  for (const pb::MatchPair& pair : d.inlier_pairs()) {
    out.inlier_pairs.emplace_back(cv::Point2f(pair.template_point().x(), pair.template_point().y()),
                                  cv::Point2f(pair.frame_point().x(), pair.frame_point().y()));
  }
  if (d.has_pose()) out.pose = ToPose(d.pose());
  out.tracked = d.tracked();
  out.track_id = d.track_id();
  return out;
}

ModuleDetection ToModuleDetection(const pb::ModuleDetection& m) {
  ModuleDetection out;
  out.module_id = m.module_id();
  out.module_version = m.module_version();
  out.faces.assign(m.faces().begin(), m.faces().end());
  for (const pb::Detection& d : m.face_detections()) out.face_detections.push_back(ToDetection(d));
  if (m.has_module_pose()) out.module_pose = ToPose(m.module_pose());
  if (m.has_observer_pose()) out.observer_pose = ToTransform(m.observer_pose());
  if (m.has_guidance()) {
    out.guidance = Guidance{m.guidance().distance_mm(), m.guidance().bearing_deg(),
                            m.guidance().elevation_deg(), m.guidance().yaw_deg()};
  }
  out.track_id = m.track_id();
  return out;
}

IdentifyResult ToResult(const pb::IdentifyResponse& response) {
  IdentifyResult out;
  for (const pb::Detection& d : response.detections()) out.detections.push_back(ToDetection(d));
  for (const pb::ModuleDetection& m : response.modules()) {
    out.modules.push_back(ToModuleDetection(m));
  }
  // Each row's Timings field is NAME_ms (the server's proto_convert_test checks every one).
  for (const StageTimingField& f : kStageTimingFields) {
    out.timings.*f.member = response.timings().GetReflection()->GetDouble(
        response.timings(),
        pb::StageTimings::descriptor()->FindFieldByName(absl::StrCat(f.name, "_ms")));
  }
  out.frame_features = response.frame_features();
  for (const pb::TemplateExplanation& e : response.explanations()) {
    TemplateExplanation& explanation = out.explanations.emplace_back();
    explanation.template_id = e.template_id();
    for (const pb::RejectedCandidate& c : e.rejected()) {
      RejectedCandidate& candidate = explanation.rejected.emplace_back();
      // The proto's stages follow RejectionStage's order after UNSPECIFIED.
      candidate.stage = static_cast<RejectionStage>(std::max(0, static_cast<int>(c.stage()) - 1));
      candidate.reason = c.reason();
      candidate.matches = c.matches();
      candidate.inliers = c.inliers();
      candidate.score = c.score();
      candidate.visible_fraction = c.visible_fraction();
      for (const pb::Point& p : c.outline()) candidate.outline.push_back(ToPoint(p));
      candidate.center = ToPoint(c.center());
    }
  }
  return out;
}

TemplateInfo ToInfo(const pb::TemplateInfo& info) {
  TemplateInfo out;
  out.id = info.id();
  out.display_name = info.display_name();
  out.version = info.version();
  out.feature_count = info.feature_count();
  out.image_size = cv::Size(info.width(), info.height());
  for (const pb::Point& p : info.outline()) out.outline.push_back(ToPoint(p));
  if (info.has_physical_size()) {
    out.physical_size =
        PhysicalSize{info.physical_size().width_mm(), info.physical_size().height_mm()};
  }
  out.registered_unix_ms = info.registered_unix_ms();
  return out;
}

FrameOutcome ToOutcome(const pb::FrameResult& result) {
  FrameOutcome out;
  out.frame_id = result.frame_id();
  out.status = FrameStatusToAbsl(result.status());
  out.skipped = result.skipped();
  out.result = ToResult(result.result());
  return out;
}

// The per-stream options (the server reads them from the first request).
void SetStreamOptions(const StreamOptions& options, pb::IdentifyStreamRequest* request) {
  request->set_skip_stale(options.skip_stale);
  request->mutable_tracking()->set_disabled(!options.tracking);
  request->mutable_tracking()->set_full_frame_every(options.full_frame_every);
  request->mutable_tracking()->set_defer_full_frames(options.defer_full_frames);
}
void SetStreamOptions(const StreamOptions& /*options*/, pb::BatchIdentifyRequest* /*request*/) {}

ServingStatus ToServingStatus(grpc::health::v1::HealthCheckResponse::ServingStatus status) {
  switch (status) {
    case grpc::health::v1::HealthCheckResponse::SERVING:
      return ServingStatus::kServing;
    case grpc::health::v1::HealthCheckResponse::NOT_SERVING:
      return ServingStatus::kNotServing;
    case grpc::health::v1::HealthCheckResponse::SERVICE_UNKNOWN:
      return ServingStatus::kServiceUnknown;
    default:
      return ServingStatus::kUnknown;
  }
}

// gRPC's bound on retryPolicy.maxAttempts (gRFC A6: larger values are taken as 5).
constexpr int kMaxAttempts = 5;
// Requests up to this size are retried (a 16 MiB frame, the server's default limit, and more).
constexpr int kRetryBufferBytes = 64 << 20;

// A duration as the service config writes it ("0.100000s").
std::string JsonDuration(absl::Duration d) {
  return absl::StrFormat("\"%.6fs\"", absl::ToDoubleSeconds(d));
}

// The channel's service config: the idempotent methods retried on UNAVAILABLE (and waiting for
// a ready server when asked); the others neither.
std::string ServiceConfig(const ClientOptions& options) {
  const std::string identification = pb::IdentificationService::service_full_name();
  const std::string templates = pb::TemplateService::service_full_name();
  const std::pair<std::string, const char*> idempotent[] = {
      {identification, "Identify"},   {templates, "GetTemplate"}, {templates, "ListTemplates"},
      {templates, "GetModule"},       {templates, "ListModules"},
      {grpc::health::v1::Health::service_full_name(), "Check"}};
  std::vector<std::string> names;
  for (const auto& [service, method] : idempotent) {
    names.push_back(absl::StrFormat(R"({"service": "%s", "method": "%s"})", service, method));
  }
  std::string config = absl::StrCat(R"({"methodConfig": [{"name": [)", absl::StrJoin(names, ", "),
                                    "]");
  if (options.wait_for_ready) absl::StrAppend(&config, R"(, "waitForReady": true)");
  if (options.max_attempts > 1) {
    absl::StrAppend(&config, R"(, "retryPolicy": {"maxAttempts": )", options.max_attempts,
                    R"(, "initialBackoff": )", JsonDuration(options.initial_backoff),
                    R"(, "maxBackoff": )", JsonDuration(options.max_backoff),
                    R"(, "backoffMultiplier": )", options.backoff_multiplier,
                    R"(, "retryableStatusCodes": ["UNAVAILABLE"]})");
  }
  return absl::StrCat(config, "}]}");
}

}  // namespace

absl::Status ClientOptions::Validate() const {
  if (address.empty()) return absl::InvalidArgumentError("empty server address");
  if (deadline <= absl::ZeroDuration()) {
    return absl::InvalidArgumentError("the deadline must be positive");
  }
  if (max_attempts < 1 || max_attempts > kMaxAttempts) {
    return absl::InvalidArgumentError(
        absl::StrFormat("max_attempts must be in [1, %d], got %d", kMaxAttempts, max_attempts));
  }
  if (initial_backoff <= absl::ZeroDuration() || max_backoff < initial_backoff) {
    return absl::InvalidArgumentError("backoffs must satisfy 0 < initial <= max");
  }
  if (backoff_multiplier < 1.0) {
    return absl::InvalidArgumentError("backoff_multiplier must be >= 1");
  }
  if (max_reconnect_backoff <= absl::ZeroDuration()) {
    return absl::InvalidArgumentError("max_reconnect_backoff must be positive");
  }
  if (max_receive_bytes <= 0) return absl::InvalidArgumentError("max_receive_bytes must be > 0");
  if (tls_cert_file.empty() != tls_key_file.empty()) {
    return absl::InvalidArgumentError("a TLS client certificate needs its key, and the reverse");
  }
  if (!tls_cert_file.empty() && tls_ca_file.empty()) {
    return absl::InvalidArgumentError(
        "a TLS client certificate needs the server's CA (tls_ca_file)");
  }
  if (token.find_first_of("\r\n") != std::string::npos) {
    return absl::InvalidArgumentError("the token holds a line break");
  }
  return absl::OkStatus();
}

Frame Frame::Pixels(cv::Mat image) {
  Frame frame;
  frame.pixels = std::move(image);
  return frame;
}

Frame Frame::Encoded(std::string bytes) {
  Frame frame;
  frame.encoded = std::move(bytes);
  return frame;
}

// ----------------------------------------------------------------------------------------------
// Streams

class Stream::Impl {
 public:
  virtual ~Impl() = default;
  virtual absl::Status Write(uint64_t frame_id, const Frame& frame,
                             const IdentifyOptions& options) = 0;
  virtual absl::Status WritesDone() = 0;
  virtual std::optional<FrameOutcome> Read() = 0;
  virtual absl::Status Finish() = 0;
  virtual void Cancel() = 0;
};

namespace {

template <typename Request>
class StreamImpl : public Stream::Impl {
 public:
  using ReaderWriter = grpc::ClientReaderWriter<Request, pb::FrameResult>;

  StreamImpl(std::unique_ptr<grpc::ClientContext> context, std::string address, bool tls,
             const StreamOptions& options)
      : context_(std::move(context)), address_(std::move(address)), tls_(tls), options_(options) {}

  void Start(std::unique_ptr<ReaderWriter> stream) { stream_ = std::move(stream); }

  ~StreamImpl() override {
    if (finished_) return;
    context_->TryCancel();
    pb::FrameResult ignored;
    while (stream_->Read(&ignored)) {
    }
    stream_->Finish().ok();
  }

  absl::Status Write(uint64_t frame_id, const Frame& frame,
                     const IdentifyOptions& options) override {
    Request request;
    request.set_frame_id(frame_id);
    IAMRI_RETURN_IF_ERROR(FillImage(frame, request.mutable_frame()));
    FillOptions(options, request.mutable_options());
    SetStreamOptions(options_, &request);
    if (!stream_->Write(request)) {
      return absl::UnavailableError(
          absl::StrCat("the stream to ", address_, " was closed; its final status tells why"));
    }
    return absl::OkStatus();
  }

  absl::Status WritesDone() override {
    if (!stream_->WritesDone()) {
      return absl::UnavailableError(absl::StrCat("the stream to ", address_, " was closed"));
    }
    return absl::OkStatus();
  }

  std::optional<FrameOutcome> Read() override {
    pb::FrameResult result;
    if (!stream_->Read(&result)) return std::nullopt;
    return ToOutcome(result);
  }

  absl::Status Finish() override {
    if (!finished_) {
      finished_ = true;
      final_status_ = FromGrpc(stream_->Finish(), address_, options_.deadline, tls_);
    }
    return final_status_;
  }

  void Cancel() override { context_->TryCancel(); }

 private:
  std::unique_ptr<grpc::ClientContext> context_;
  std::string address_;
  bool tls_;
  StreamOptions options_;
  std::unique_ptr<ReaderWriter> stream_;
  bool finished_ = false;
  absl::Status final_status_;
};

}  // namespace

Stream::Stream(std::unique_ptr<Impl> impl) : impl_(std::move(impl)) {}
Stream::~Stream() = default;

absl::Status Stream::Write(uint64_t frame_id, const Frame& frame, const IdentifyOptions& options) {
  return impl_->Write(frame_id, frame, options);
}
absl::Status Stream::WritesDone() { return impl_->WritesDone(); }
std::optional<FrameOutcome> Stream::Read() { return impl_->Read(); }
absl::Status Stream::Finish() { return impl_->Finish(); }
void Stream::Cancel() { impl_->Cancel(); }

// ----------------------------------------------------------------------------------------------
// Client

class Client::Impl {
 public:
  Impl(const ClientOptions& options, std::shared_ptr<grpc::Channel> channel)
      : options_(options),
        channel_(channel),
        templates_(pb::TemplateService::NewStub(channel)),
        identification_(pb::IdentificationService::NewStub(channel)),
        health_(grpc::health::v1::Health::NewStub(channel)) {}

  const ClientOptions& options() const { return options_; }

  // Runs `call(context)` under the call's deadline (gRPC retries it, attempts included, as the
  // channel's service config says: ServiceConfig).
  template <typename Call>
  absl::Status Run(Call call) {
    grpc::ClientContext context;
    context.set_deadline(absl::ToChronoTime(absl::Now() + options_.deadline));
    AddToken(&context);
    return FromGrpc(call(&context), options_.address, options_.deadline,
                    !options_.tls_ca_file.empty());
  }

  void AddToken(grpc::ClientContext* context) const {
    if (!options_.token.empty()) {
      context->AddMetadata("authorization", absl::StrCat("Bearer ", options_.token));
    }
  }

  pb::TemplateService::Stub& templates() { return *templates_; }
  pb::IdentificationService::Stub& identification() { return *identification_; }
  grpc::health::v1::Health::Stub& health() { return *health_; }

  template <typename Request>
  absl::StatusOr<std::unique_ptr<Stream>> Open(const StreamOptions& options) {
    auto context = std::make_unique<grpc::ClientContext>();
    AddToken(context.get());
    if (options.deadline != absl::InfiniteDuration()) {
      context->set_deadline(absl::ToChronoTime(absl::Now() + options.deadline));
    }
    grpc::ClientContext* raw_context = context.get();
    auto impl =
        std::make_unique<StreamImpl<Request>>(std::move(context), options_.address,
                                              !options_.tls_ca_file.empty(), options);
    if constexpr (std::is_same_v<Request, pb::IdentifyStreamRequest>) {
      impl->Start(identification_->IdentifyStream(raw_context));
    } else {
      impl->Start(identification_->BatchIdentify(raw_context));
    }
    return std::make_unique<Stream>(std::move(impl));
  }

 private:
  ClientOptions options_;
  std::shared_ptr<grpc::Channel> channel_;
  std::unique_ptr<pb::TemplateService::Stub> templates_;
  std::unique_ptr<pb::IdentificationService::Stub> identification_;
  std::unique_ptr<grpc::health::v1::Health::Stub> health_;
};

absl::StatusOr<std::unique_ptr<Client>> Client::Connect(const ClientOptions& options) {
  IAMRI_RETURN_IF_ERROR(options.Validate());
  grpc::ChannelArguments arguments;
  arguments.SetMaxReceiveMessageSize(options.max_receive_bytes);
  arguments.SetMaxSendMessageSize(-1);
  const int reconnect_ms =
      static_cast<int>(absl::ToInt64Milliseconds(options.max_reconnect_backoff));
  arguments.SetInt(GRPC_ARG_INITIAL_RECONNECT_BACKOFF_MS, reconnect_ms);
  arguments.SetInt(GRPC_ARG_MAX_RECONNECT_BACKOFF_MS, reconnect_ms);
  // Calls go to every replica in turn; one that failed is skipped until it is back, so a
  // retried call lands on another replica.
  arguments.SetLoadBalancingPolicyName("round_robin");
  arguments.SetServiceConfigJSON(ServiceConfig(options));
  // gRPC retries a call only while it holds the whole request (256 KiB by default: less than
  // one raw camera frame).
  arguments.SetInt(GRPC_ARG_PER_RPC_RETRY_BUFFER_SIZE, kRetryBufferBytes);
  absl::StatusOr<std::string> target = ChannelTarget(options.address);
  if (!target.ok()) return target.status();
  IAMRI_ASSIGN_OR_RETURN(std::shared_ptr<grpc::ChannelCredentials> credentials,
                         ChannelCredentials(options));
  std::shared_ptr<grpc::Channel> channel =
      grpc::CreateCustomChannel(*target, credentials, arguments);
  return std::make_unique<Client>(std::make_unique<Impl>(options, std::move(channel)));
}

Client::Client(std::unique_ptr<Impl> impl) : impl_(std::move(impl)) {}
Client::~Client() = default;

const ClientOptions& Client::options() const { return impl_->options(); }

absl::StatusOr<IdentifyResult> Client::Identify(const Frame& frame,
                                                const IdentifyOptions& options) {
  pb::IdentifyRequest request;
  IAMRI_RETURN_IF_ERROR(FillImage(frame, request.mutable_frame()));
  FillOptions(options, request.mutable_options());
  pb::IdentifyResponse response;
  absl::Status status = impl_->Run([&](grpc::ClientContext* context) {
    return impl_->identification().Identify(context, request, &response);
  });
  if (!status.ok()) return status;
  return ToResult(response);
}

absl::StatusOr<TemplateInfo> Client::RegisterTemplate(const TemplateSpec& spec) {
  pb::RegisterTemplateRequest request;
  request.set_id(spec.id);
  request.set_display_name(spec.display_name);
  IAMRI_RETURN_IF_ERROR(FillImage(spec.image, request.mutable_image()));
  for (const cv::Point2d& p : spec.outline) {
    pb::Point* point = request.add_outline();
    point->set_x(p.x);
    point->set_y(p.y);
  }
  if (spec.physical_size) {
    request.mutable_physical_size()->set_width_mm(spec.physical_size->width_mm);
    request.mutable_physical_size()->set_height_mm(spec.physical_size->height_mm);
  }
  request.set_overwrite(spec.overwrite);
  pb::RegisterTemplateResponse response;
  absl::Status status = impl_->Run([&](grpc::ClientContext* context) {
    return impl_->templates().RegisterTemplate(context, request, &response);
  });
  if (!status.ok()) return status;
  return ToInfo(response.template_info());
}

absl::StatusOr<TemplateInfo> Client::GetTemplate(const std::string& id, bool include_image) {
  pb::GetTemplateRequest request;
  request.set_id(id);
  request.set_include_image(include_image);
  pb::TemplateInfo response;
  absl::Status status = impl_->Run([&](grpc::ClientContext* context) {
    return impl_->templates().GetTemplate(context, request, &response);
  });
  if (!status.ok()) return status;
  TemplateInfo info = ToInfo(response);
  if (include_image) {
    const std::string& png = response.image_png();
    try {
      info.image = cv::imdecode(
          cv::Mat(1, static_cast<int>(png.size()), CV_8U, const_cast<char*>(png.data())),
          cv::IMREAD_GRAYSCALE);
    } catch (const cv::Exception& e) {
      return absl::InternalError(
          absl::StrCat("the server's template image is unreadable: ", e.what()));
    }
    if (info.image.empty()) {
      return absl::InternalError("the server sent no readable template image");
    }
    for (const pb::TemplateKeypoint& k : response.keypoints()) {
      info.keypoints.emplace_back(cv::Point2f(k.x(), k.y()), k.size(), k.angle(), k.response(),
                                  k.level());
    }
  }
  return info;
}

absl::StatusOr<std::vector<TemplateInfo>> Client::ListTemplates() {
  std::vector<TemplateInfo> all;
  pb::ListTemplatesRequest request;
  do {
    pb::ListTemplatesResponse response;
    absl::Status status = impl_->Run([&](grpc::ClientContext* context) {
      return impl_->templates().ListTemplates(context, request, &response);
    });
    if (!status.ok()) return status;
    for (const pb::TemplateInfo& info : response.templates()) all.push_back(ToInfo(info));
    request.set_page_token(response.next_page_token());
  } while (!request.page_token().empty());
  return all;
}

absl::Status Client::DeleteTemplate(const std::string& id) {
  pb::DeleteTemplateRequest request;
  request.set_id(id);
  pb::DeleteTemplateResponse response;
  return impl_->Run([&](grpc::ClientContext* context) {
    return impl_->templates().DeleteTemplate(context, request, &response);
  });
}

absl::StatusOr<Module> Client::RegisterModule(const Module& module, bool overwrite) {
  pb::RegisterModuleRequest request;
  FillModule(module, request.mutable_module());
  request.set_overwrite(overwrite);
  pb::RegisterModuleResponse response;
  IAMRI_RETURN_IF_ERROR(impl_->Run([&](grpc::ClientContext* context) {
    return impl_->templates().RegisterModule(context, request, &response);
  }));
  return ToModule(response.module());
}

absl::StatusOr<Module> Client::GetModule(const std::string& id) {
  pb::GetModuleRequest request;
  request.set_id(id);
  pb::Module response;
  IAMRI_RETURN_IF_ERROR(impl_->Run([&](grpc::ClientContext* context) {
    return impl_->templates().GetModule(context, request, &response);
  }));
  return ToModule(response);
}

absl::StatusOr<std::vector<Module>> Client::ListModules() {
  std::vector<Module> all;
  pb::ListModulesRequest request;
  do {
    pb::ListModulesResponse response;
    IAMRI_RETURN_IF_ERROR(impl_->Run([&](grpc::ClientContext* context) {
      return impl_->templates().ListModules(context, request, &response);
    }));
    for (const pb::Module& module : response.modules()) all.push_back(ToModule(module));
    request.set_page_token(response.next_page_token());
  } while (!request.page_token().empty());
  return all;
}

absl::Status Client::DeleteModule(const std::string& id) {
  pb::DeleteModuleRequest request;
  request.set_id(id);
  pb::DeleteModuleResponse response;
  return impl_->Run([&](grpc::ClientContext* context) {
    return impl_->templates().DeleteModule(context, request, &response);
  });
}

absl::StatusOr<ServingStatus> Client::Health() {
  grpc::health::v1::HealthCheckRequest request;  // Service "": the whole server.
  grpc::health::v1::HealthCheckResponse response;
  IAMRI_RETURN_IF_ERROR(impl_->Run([&](grpc::ClientContext* context) {
    return impl_->health().Check(context, request, &response);
  }));
  return ToServingStatus(response.status());
}

absl::StatusOr<std::unique_ptr<Stream>> Client::OpenStream(const StreamOptions& options) {
  return impl_->Open<pb::IdentifyStreamRequest>(options);
}

absl::StatusOr<std::unique_ptr<Stream>> Client::OpenBatch(const StreamOptions& options) {
  return impl_->Open<pb::BatchIdentifyRequest>(options);
}

}  // namespace iamri::client
