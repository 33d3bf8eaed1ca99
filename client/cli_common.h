// Pieces shared by the server subcommands of the `iamri` command line: global flags, turning
// statuses into one clear line, files, latency statistics.
#ifndef IAMRI_CLIENT_CLI_COMMON_H_
#define IAMRI_CLIENT_CLI_COMMON_H_

#include <cstddef>
#include <memory>
#include <opencv2/core.hpp>
#include <optional>
#include <ostream>
#include <string>
#include <string_view>
#include <vector>

#include "absl/status/status.h"
#include "absl/status/statusor.h"
#include "absl/time/time.h"
#include "client/camera_options.h"
#include "client/json.h"
#include "core/identifier.h"
#include "iamri/client.h"

namespace iamri::cli {

// Exit codes of the `iamri` command: 0 done; 1 a call the server refused or that failed (its
// status code name is printed beside the message), a frame or file that could not be used;
// 2 a usage error; 3 the server could not be reached (nothing listens at the address).
inline constexpr int kExitOk = 0;
inline constexpr int kExitFailed = 1;
inline constexpr int kExitUsage = 2;
inline constexpr int kExitUnreachable = 3;

// Server address when neither --server nor IAMRI_SERVER is given.
inline constexpr char kDefaultServer[] = "localhost:50051";
// Environment variable holding the server address.
inline constexpr char kServerEnv[] = "IAMRI_SERVER";
// Environment variables of the TLS CA file (--tls-ca) and of the bearer token itself
// (--token-file names a file holding it).
inline constexpr char kTlsCaEnv[] = "IAMRI_TLS_CA";
inline constexpr char kTokenEnv[] = "IAMRI_TOKEN";

// Flags every server subcommand understands.
struct GlobalFlags {
  std::string server;  // --server, else $IAMRI_SERVER, else kDefaultServer.
  // --deadline of every unary call (all retries included); streams take it only when given.
  absl::Duration deadline = absl::Seconds(30);
  bool deadline_given = false;
  bool json = false;  // --json
  // --tls-ca, else $IAMRI_TLS_CA; empty: plaintext. --tls-cert and --tls-key: mutual TLS.
  std::string tls_ca;
  std::string tls_cert;
  std::string tls_key;
  // --token-file (its first line), else $IAMRI_TOKEN; empty sends none.
  std::string token_file;
  std::string token;
};

// The defaults, with the server address from the environment.
GlobalFlags DefaultGlobalFlags();

// Walks a subcommand's arguments. Usage errors are kept for the caller to report.
class ArgReader {
 public:
  explicit ArgReader(const std::vector<std::string>& args) : args_(args) {}

  bool Done() const { return index_ >= args_.size(); }
  // The current argument; advances.
  const std::string& Next() { return args_[index_++]; }
  // The value of the option just read into `out`; false (and a usage error) when missing.
  bool Value(const std::string& option, std::string* out);
  bool IntValue(const std::string& option, int min, int* out);
  bool DoubleValue(const std::string& option, double min, double* out);
  // Handles --server, --deadline, --json, --tls-ca, --tls-cert, --tls-key and --token-file;
  // true when `arg` was one of them.
  bool Global(const std::string& arg, GlobalFlags* flags);
  // --full-frames inline|deferred (client::StreamOptions::defer_full_frames).
  bool FullFramesValue(const std::string& option, bool* defer_full_frames);
  // Handles --template-id ID and --module-id ID (repeatable), --max-instances N, --camera ...
  // or --camera-file ... (CameraOption; the file's camera mount too, unless --camera-mount is
  // given, before or after), and --camera-mount r11,...,r33,tx,ty,tz; true when `arg` was one.
  bool IdentifyOption(const std::string& arg, client::IdentifyOptions* options);

  // --camera-mount was read (IdentifyOption), not only a camera file's mount.
  bool camera_mount_given() const { return camera_mount_given_; }

  // Empty while no usage error happened.
  const std::string& error() const { return error_; }
  void Fail(std::string message) {
    if (error_.empty()) error_ = std::move(message);
  }

 private:
  const std::vector<std::string>& args_;
  size_t index_ = 0;
  std::string error_;
  bool camera_mount_given_ = false;  // --camera-mount was read (it wins over a file's).
};

// What `--camera TEXT` (ParseCamera) or `--camera-file FILE` (ReadCameraFile) says, `option`
// being one of the two: the camera and, from a file that gives it, the camera's mount.
struct CameraArgument {
  CameraIntrinsics camera;
  std::optional<RigidTransform> camera_mount;
};
// The error names the problem.
absl::StatusOr<CameraArgument> CameraOption(const std::string& option, const std::string& value);

// True for "-x" and "--x" (but not "-", which some tools read as stdin).
bool IsOption(const std::string& arg);

// Prints "iamri: <problem>" and `usage` to stderr; returns kExitUsage.
int UsageError(std::string_view problem, std::string_view usage);

// A client for flags.server with flags.deadline; an error line on `err` (and nullptr) otherwise.
std::unique_ptr<client::Client> ConnectOrReport(const GlobalFlags& flags, std::ostream& err);

// `text` from a server (a template's display name, its id) made safe for a terminal: control
// bytes (below 0x20, 0x7f) and backslashes written as C escapes (\x1b, \n, \\), so that it
// can neither move the cursor, clear the screen nor start a line of its own. UTF-8 stays.
std::string TerminalSafe(std::string_view text);

// One line (no trailing newline) for a failed call: the status code's name (as gRPC names it,
// "UNAUTHENTICATED"), what went wrong, where, what to do.
std::string Explain(const absl::Status& status, const std::string& server);

// True when `status` says nobody answered at the server's address (the client library's
// "cannot reach" UNAVAILABLE), not that the server refused or failed the call.
bool IsUnreachable(const absl::Status& status);

// The exit code of a command ended by the failed call `status`: kExitUnreachable or
// kExitFailed.
int ExitCodeFor(const absl::Status& status);

// The whole file; NotFound ("no such file: PATH") or Unavailable when it cannot be read.
absl::StatusOr<std::string> ReadFileBytes(const std::string& path);

// The one decoding rule of every image file the command line reads (frames, templates, module
// faces, the pictures it annotates): pixels in the order the file stores them, EXIF orientation
// never applied. It is the server's rule (server/identification/frame_decoder.h), so that a
// frame identified offline and through a server gives the same coordinates, and an outline is
// drawn on the pixels it was found in. `flags` is cv::IMREAD_COLOR (8-bit BGR) or
// cv::IMREAD_GRAYSCALE; an empty Mat when the bytes cannot be decoded.
cv::Mat DecodeImageBytes(std::string_view bytes, int flags);
// The file at `path` decoded by DecodeImageBytes; an empty Mat when it cannot be read or decoded.
cv::Mat ReadImage(const std::string& path, int flags);

// Image files (by extension, case-insensitive) of each folder, recursively, and every named
// file as it is; sorted within each folder. NotFound for an argument that does not exist.
absl::StatusOr<std::vector<std::string>> CollectImages(const std::vector<std::string>& inputs);


// Ctrl-C: after InstallInterruptHandler(), each SIGINT adds one to Interrupts() instead of
// ending the process; RestoreInterruptHandler() gives SIGINT its default action back.
// Async-signal-safe (a lock-free atomic counter); call both from the main thread.
void InstallInterruptHandler();
void RestoreInterruptHandler();
int Interrupts();

// Latencies, milliseconds; not thread-safe.
class LatencyStats {
 public:
  void Add(double ms) { samples_.push_back(ms); }
  size_t count() const { return samples_.size(); }
  // Nearest-rank percentile, q in [0, 100]; 0 when empty.
  double Percentile(double q) const;
  double Max() const;
  // "p50 12.3 ms, p90 ..., p99 ..., max ..." or "no answers".
  std::string Summary() const;
  // {"p50":..,"p90":..,"p99":..,"max":..}
  Json JsonObject() const;

 private:
  mutable std::vector<double> samples_;
};

}  // namespace iamri::cli

#endif  // IAMRI_CLIENT_CLI_COMMON_H_
