// C++ client of the iamri identification server, for module controllers that link it directly.
// No protobuf or gRPC types appear here; results use the core library's plain types.
//
// Thread-safety: a Client is thread-safe; any number of threads may call it at once (they share
// one HTTP/2 channel). A Stream is used by at most one writing and one reading thread at a time.
//
// Failure behaviour: every call has a deadline (ClientOptions::deadline, all attempts
// included). Idempotent calls (Identify, GetTemplate, ListTemplates, GetModule, ListModules,
// Health) are retried on UNAVAILABLE by gRPC (the channel's service config `retryPolicy`), with
// bounded, jittered exponential backoff, on another replica when several are given; nothing is
// retried after a deadline, and RegisterTemplate, DeleteTemplate, RegisterModule, DeleteModule
// and streams are never retried.
// Errors are absl::Status values with the server's canonical code; an unreachable server is
// kUnavailable with a message naming the address, and a TLS mismatch (a plaintext client at a TLS
// server, or the reverse, a refused certificate) kUnavailable saying so.
//
// Example:
//   iamri::client::ClientOptions options;
//   options.address = "localhost:50051";
//   absl::StatusOr<std::unique_ptr<iamri::client::Client>> client =
//       iamri::client::Client::Connect(options);
//   if (!client.ok()) return client.status();
//   iamri::client::IdentifyOptions look_for;
//   look_for.template_ids = {"crm-1"};
//   look_for.max_instances = 2;
//   absl::StatusOr<iamri::IdentifyResult> result =
//       (*client)->Identify(iamri::client::Frame::Pixels(camera_image), look_for);
//   if (result.ok()) {
//     for (const iamri::Detection& d : result->detections) Steer(d.center);
//   }
#ifndef IAMRI_CLIENT_INCLUDE_IAMRI_CLIENT_H_
#define IAMRI_CLIENT_INCLUDE_IAMRI_CLIENT_H_

#include <cstdint>
#include <memory>
#include <opencv2/core.hpp>
#include <optional>
#include <string>
#include <vector>

#include "absl/status/status.h"
#include "absl/status/statusor.h"
#include "absl/time/time.h"
#include "core/types.h"
#include "proto/iamri/template_info.h"

namespace iamri::client {

struct ClientOptions {
  // Server address: HOST:PORT, or several replicas as HOST1:PORT,HOST2:PORT. Calls are
  // balanced round-robin over every address (all addresses of a DNS name too); a replica that
  // fails is skipped, and an idempotent call that failed on it is retried on another one.
  std::string address = "localhost:50051";
  // Deadline of every unary call, all retry attempts and backoff included.
  absl::Duration deadline = absl::Seconds(30);
  // Attempts of an idempotent call that keeps failing with UNAVAILABLE: 1 (no retry) to 5
  // (gRPC's bound on retryPolicy.maxAttempts).
  int max_attempts = 5;
  // Wait before the first retry (> 0); each further wait is multiplied by backoff_multiplier,
  // up to max_backoff (gRPC adds jitter to each).
  absl::Duration initial_backoff = absl::Milliseconds(100);
  double backoff_multiplier = 2.0;
  absl::Duration max_backoff = absl::Seconds(2);
  // Idempotent calls that find no server ready (down, starting, restarting) wait for one until
  // their deadline instead of failing with UNAVAILABLE at once (gRPC's waitForReady).
  bool wait_for_ready = false;
  // Upper bound of the channel's reconnection backoff after the server went away, so that a
  // restarted server is found again quickly.
  absl::Duration max_reconnect_backoff = absl::Seconds(1);
  // Largest answer accepted from the server, bytes (64 MiB).
  int max_receive_bytes = 64 << 20;
  // TLS: PEM file of the CA certificate(s) the server's certificate must be signed by; empty
  // for a plaintext channel. The server's certificate must name the host of `address`.
  std::string tls_ca_file;
  // Mutual TLS: this client's PEM certificate chain and private key (both or neither; need
  // tls_ca_file).
  std::string tls_cert_file;
  std::string tls_key_file;
  // Bearer token sent with every call as `authorization: Bearer TOKEN` (servers started with
  // --auth-tokens); empty sends none. Over a plaintext channel anyone on the network can read
  // it.
  std::string token;

  // InvalidArgument when a value is out of range.
  absl::Status Validate() const;
};

// A frame (or template image) to send: decoded pixels or the bytes of an encoded image file.
struct Frame {
  // 8-bit gray or BGR pixels, sent uncompressed (no encoding on the module computer).
  static Frame Pixels(cv::Mat image);
  // JPEG, PNG or anything else the server's OpenCV decodes; decoding happens on the server.
  static Frame Encoded(std::string bytes);

  cv::Mat pixels;
  std::string encoded;  // Used when non-empty; `pixels` otherwise.
};

// What to look for in a frame: the server's templates of `template_ids` and modules of
// `module_ids` (with their faces' templates); every template and every module when both are
// empty. With the core's options (max_instances: 0 uses the server's default, which also caps
// it; include_inlier_pairs fills Detection::inlier_pairs with template pixel, frame pixel;
// camera: detections of templates registered with a physical size get Detection::pose, module
// detections get ModuleDetection::module_pose; camera_mount: module detections with a pose also
// get observer_pose and guidance; in a stream or batch frames without a camera or mount use the
// last one written). `modules` is not sent: the server's registered modules are used.
struct IdentifyOptions : iamri::IdentifyOptions {
  std::vector<std::string> template_ids;
  std::vector<std::string> module_ids;
};

// The answer to a frame is an iamri::IdentifyResult (core/types.h): the detections, the
// server's milliseconds per stage (queue_ms: the wait for a worker) and the frame's features.

// A template to register.
struct TemplateSpec {
  // 1 to 64 characters of [A-Za-z0-9._-], starting with a letter or digit.
  std::string id;
  std::string display_name;
  Frame image;
  // Convex outline in template pixels (>= 3 points); empty means the image rectangle.
  std::vector<cv::Point2d> outline;
  // Physical size of the module face; none when unknown.
  std::optional<PhysicalSize> physical_size;
  // Replace an existing template of the same id (its version goes up by one).
  bool overwrite = false;
};

// A registered template as the server holds it: iamri::TemplateInfo
// (proto/iamri/template_info.h). A module (its faces placed on registered templates) is an
// iamri::Module (core/types.h), its version and registration time set by the server.

enum class ServingStatus { kUnknown, kServing, kNotServing, kServiceUnknown };

// The answer to one frame of a stream or batch.
struct FrameOutcome {
  uint64_t frame_id = 0;
  // Why this frame was not identified; OK otherwise. The stream goes on either way.
  absl::Status status;
  // The server skipped the frame as stale (status OK, result empty).
  bool skipped = false;
  IdentifyResult result;
};

struct StreamOptions {
  // Deadline of the whole stream; infinite by default (a camera stream has no natural end).
  absl::Duration deadline = absl::InfiniteDuration();
  // IdentifyStream only: the server answers frames that are stale when it gets to them as
  // skipped and works on the newest.
  bool skip_stale = false;
  // IdentifyStream only: follow each module from frame to frame (Detection::track_id and
  // ::tracked; core/tracker.h), identifying the whole frame at least every full_frame_every
  // frames (0: the server's default, 15); false identifies every frame whole.
  bool tracking = true;
  int full_frame_every = 0;
  // IdentifyStream with tracking: the whole frames are identified apart from the answers, by
  // the server's background threads; every answer comes in its tracks' time (core/tracker.h,
  // TrackerOptions::defer_full_frames).
  bool defer_full_frames = false;
};

// One IdentifyStream or BatchIdentify call. Write() and Read() may run on two threads at once;
// each of them on at most one thread at a time. Not retried: a broken stream ends with
// Finish() returning the error.
class Stream {
 public:
  class Impl;
  explicit Stream(std::unique_ptr<Impl> impl);
  ~Stream();  // Cancels the call if Finish() was not reached.

  Stream(const Stream&) = delete;
  Stream& operator=(const Stream&) = delete;

  // Sends one frame tagged with `frame_id`. Blocks while the server's flow control says so.
  // Unavailable when the stream is broken (Finish() tells why).
  absl::Status Write(uint64_t frame_id, const Frame& frame, const IdentifyOptions& options);
  // No more frames will be written.
  absl::Status WritesDone();
  // Blocks for the next answer (IdentifyStream: in request order; BatchIdentify: as they
  // finish); std::nullopt once the server has closed the stream.
  std::optional<FrameOutcome> Read();
  // After Read() returned nullopt: the call's final status.
  absl::Status Finish();
  // Cancels the call from any thread; pending Write()/Read() return soon after.
  void Cancel();

 private:
  std::unique_ptr<Impl> impl_;
};

class Client {
 public:
  class Impl;

  // Creates the channel to options.address; connects lazily, so an unreachable server shows
  // at the first call. InvalidArgument for bad options, Unavailable when a name of an
  // address list cannot be resolved.
  static absl::StatusOr<std::unique_ptr<Client>> Connect(const ClientOptions& options);

  explicit Client(std::unique_ptr<Impl> impl);
  ~Client();

  Client(const Client&) = delete;
  Client& operator=(const Client&) = delete;

  const ClientOptions& options() const;

  // Identifies the templates in one frame (retried on UNAVAILABLE).
  absl::StatusOr<IdentifyResult> Identify(const Frame& frame, const IdentifyOptions& options);

  // Not retried. AlreadyExists when the id is taken and spec.overwrite is false.
  absl::StatusOr<TemplateInfo> RegisterTemplate(const TemplateSpec& spec);
  // NotFound for an unknown id (retried on UNAVAILABLE).
  absl::StatusOr<TemplateInfo> GetTemplate(const std::string& id, bool include_image = false);
  // Every template ordered by id, all pages (each page retried on UNAVAILABLE).
  absl::StatusOr<std::vector<TemplateInfo>> ListTemplates();
  // Not retried. NotFound for an unknown id; FailedPrecondition while a module has the
  // template as a face.
  absl::Status DeleteTemplate(const std::string& id);

  // Not retried. The module as the server holds it (version, registration time, placements
  // made exactly orthonormal). AlreadyExists when the id is taken and !overwrite (unless the
  // same module is held), FailedPrecondition when a face's template is not registered or has
  // no physical size, InvalidArgument for a bad module (ValidateModule, core/module.h).
  absl::StatusOr<Module> RegisterModule(const Module& module, bool overwrite = false);
  // NotFound for an unknown id (retried on UNAVAILABLE).
  absl::StatusOr<Module> GetModule(const std::string& id);
  // Every module ordered by id, all pages (each page retried on UNAVAILABLE).
  absl::StatusOr<std::vector<Module>> ListModules();
  // Not retried. NotFound for an unknown id; the module's templates stay registered.
  absl::Status DeleteModule(const std::string& id);

  // The standard grpc.health.v1 check of the whole server (retried on UNAVAILABLE).
  absl::StatusOr<ServingStatus> Health();

  // Opens a camera stream (IdentifyStream) or a batch (BatchIdentify).
  absl::StatusOr<std::unique_ptr<Stream>> OpenStream(const StreamOptions& options);
  absl::StatusOr<std::unique_ptr<Stream>> OpenBatch(const StreamOptions& options);

 private:
  std::unique_ptr<Impl> impl_;
};

}  // namespace iamri::client

#endif  // IAMRI_CLIENT_INCLUDE_IAMRI_CLIENT_H_
