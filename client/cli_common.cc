#include "client/cli_common.h"

#include <algorithm>
#include <atomic>
#include <cctype>
#include <cmath>
#include <csignal>
#include <cstdlib>
#include <filesystem>
#include <fstream>
#include <iostream>
#include <iterator>
#include <opencv2/imgcodecs.hpp>
#include <sstream>

#include "absl/strings/ascii.h"
#include "absl/strings/match.h"
#include "absl/strings/numbers.h"
#include "absl/strings/str_cat.h"
#include "absl/strings/str_format.h"
#include "absl/strings/str_split.h"
#include "core/pose.h"
#include "client/json.h"

namespace iamri::cli {
namespace {

// Extensions of the image files a folder given to `batch` contributes, lower case.
constexpr std::string_view kImageExtensions[] = {".png",  ".jpg", ".jpeg", ".bmp", ".tif", ".tiff",
                                                 ".webp", ".pgm", ".ppm",  ".pnm", ".pbm", ".jp2"};
constexpr double kPercentiles[] = {50.0, 90.0, 99.0};

std::atomic<int> interrupts{0};
static_assert(std::atomic<int>::is_always_lock_free, "the SIGINT handler needs a lock-free atomic");

extern "C" void CountInterrupt(int /*signal*/) { interrupts.fetch_add(1); }

bool IsImageFile(const std::filesystem::path& path) {
  const std::string extension = absl::AsciiStrToLower(path.extension().string());
  return std::find(std::begin(kImageExtensions), std::end(kImageExtensions), extension) !=
         std::end(kImageExtensions);
}

}  // namespace

GlobalFlags DefaultGlobalFlags() {
  GlobalFlags flags;
  const char* from_env = std::getenv(kServerEnv);
  flags.server = (from_env != nullptr && *from_env != '\0') ? from_env : kDefaultServer;
  if (const char* ca = std::getenv(kTlsCaEnv); ca != nullptr) flags.tls_ca = ca;
  if (const char* token = std::getenv(kTokenEnv); token != nullptr) flags.token = token;
  return flags;
}

bool ArgReader::Value(const std::string& option, std::string* out) {
  if (Done()) {
    Fail(absl::StrCat(option, " needs a value"));
    return false;
  }
  *out = Next();
  return true;
}

bool ArgReader::IntValue(const std::string& option, int min, int* out) {
  std::string text;
  if (!Value(option, &text)) return false;
  if (!absl::SimpleAtoi(text, out) || *out < min) {
    Fail(absl::StrCat(option, " needs an integer >= ", min, ", not \"", text, "\""));
    return false;
  }
  return true;
}

bool ArgReader::DoubleValue(const std::string& option, double min, double* out) {
  std::string text;
  if (!Value(option, &text)) return false;
  if (!absl::SimpleAtod(text, out) || !std::isfinite(*out) || *out < min) {
    Fail(absl::StrCat(option, " needs a number >= ", min, ", not \"", text, "\""));
    return false;
  }
  return true;
}

bool ArgReader::FullFramesValue(const std::string& option, bool* defer_full_frames) {
  std::string text;
  if (!Value(option, &text)) return false;
  if (text != "inline" && text != "deferred") {
    Fail(absl::StrCat(option, " needs inline or deferred, not \"", text, "\""));
    return false;
  }
  *defer_full_frames = text == "deferred";
  return true;
}

absl::StatusOr<CameraArgument> CameraOption(const std::string& option, const std::string& value) {
  if (option == "--camera-file") {
    absl::StatusOr<CameraFile> file = ReadCameraFile(value);
    if (!file.ok()) return file.status();
    return CameraArgument{file->camera, file->camera_mount};
  }
  absl::StatusOr<CameraIntrinsics> camera = ParseCamera(value);
  if (!camera.ok()) return camera.status();
  return CameraArgument{*std::move(camera), std::nullopt};
}

bool ArgReader::IdentifyOption(const std::string& arg, client::IdentifyOptions* options) {
  if (arg == "--camera" || arg == "--camera-file") {
    std::string text;
    if (!Value(arg, &text)) return true;
    absl::StatusOr<CameraArgument> camera = CameraOption(arg, text);
    if (!camera.ok()) {
      Fail(std::string(camera.status().message()));
      return true;
    }
    options->camera = camera->camera;
    if (camera->camera_mount && !camera_mount_given_) options->camera_mount = camera->camera_mount;
    return true;
  }
  if (arg == "--template-id") {
    std::string id;
    if (Value(arg, &id)) options->template_ids.push_back(id);
    return true;
  }
  if (arg == "--module-id") {
    std::string id;
    if (Value(arg, &id)) options->module_ids.push_back(id);
    return true;
  }
  if (arg == "--camera-mount") {
    std::string text;
    if (!Value(arg, &text)) return true;
    absl::StatusOr<RigidTransform> mount = ParseCameraMount(text);
    if (mount.ok()) {
      options->camera_mount = *mount;
      camera_mount_given_ = true;
    } else {
      Fail(std::string(mount.status().message()));
    }
    return true;
  }
  if (arg == "--max-instances") {
    IntValue(arg, 1, &options->max_instances);
    return true;
  }
  if (arg == "--explain") {
    options->explain = true;
    return true;
  }
  return false;
}

bool ArgReader::Global(const std::string& arg, GlobalFlags* flags) {
  if (arg == "--server") {
    Value(arg, &flags->server);
    return true;
  }
  for (auto [name, out] : {std::pair{"--tls-ca", &flags->tls_ca},
                           std::pair{"--tls-cert", &flags->tls_cert},
                           std::pair{"--tls-key", &flags->tls_key},
                           std::pair{"--token-file", &flags->token_file}}) {
    if (arg == name) {
      Value(arg, out);
      return true;
    }
  }
  if (arg == "--json") {
    flags->json = true;
    return true;
  }
  if (arg == "--deadline") {
    std::string text;
    if (!Value(arg, &text)) return true;
    double seconds = 0.0;
    absl::Duration duration;
    if (absl::SimpleAtod(text, &seconds) && std::isfinite(seconds)) {
      duration = absl::Seconds(seconds);
    } else if (!absl::ParseDuration(text, &duration)) {
      Fail(absl::StrCat("--deadline needs seconds or a duration like 500ms or 2m, not \"", text,
                        "\""));
      return true;
    }
    if (duration <= absl::ZeroDuration() || duration == absl::InfiniteDuration()) {
      Fail("--deadline must be positive and finite");
      return true;
    }
    flags->deadline = duration;
    flags->deadline_given = true;
    return true;
  }
  return false;
}

bool IsOption(const std::string& arg) { return arg.size() > 1 && arg[0] == '-'; }

int UsageError(std::string_view problem, std::string_view usage) {
  std::cerr << "iamri: " << problem << "\n" << usage;
  return kExitUsage;
}

// The token of --token-file (its first line, surrounding blanks dropped), else $IAMRI_TOKEN.
absl::StatusOr<std::string> Token(const GlobalFlags& flags) {
  if (flags.token_file.empty()) return flags.token;
  std::ifstream in(flags.token_file, std::ios::binary);
  std::string line;
  if (!in || !std::getline(in, line)) {
    return absl::NotFoundError(absl::StrCat("cannot read a token from ", flags.token_file));
  }
  return std::string(absl::StripAsciiWhitespace(line));
}

std::unique_ptr<client::Client> ConnectOrReport(const GlobalFlags& flags, std::ostream& err) {
  client::ClientOptions options;
  options.address = flags.server;
  options.deadline = flags.deadline;
  options.tls_ca_file = flags.tls_ca;
  options.tls_cert_file = flags.tls_cert;
  options.tls_key_file = flags.tls_key;
  absl::StatusOr<std::string> token = Token(flags);
  if (!token.ok()) {
    err << "iamri: " << token.status().message() << "\n";
    return nullptr;
  }
  options.token = *std::move(token);
  absl::StatusOr<std::unique_ptr<client::Client>> connected = client::Client::Connect(options);
  if (!connected.ok()) {
    // NotFound here is a local file (TLS), not a template on the server.
    err << "iamri: "
        << (absl::IsNotFound(connected.status()) ? std::string(connected.status().message())
                                                 : Explain(connected.status(), flags.server))
        << "\n";
    return nullptr;
  }
  return *std::move(connected);
}

std::string TerminalSafe(std::string_view text) {
  std::string out;
  out.reserve(text.size());
  for (const char ch : text) {
    const auto byte = static_cast<unsigned char>(ch);
    if (byte == '\\') {
      out += "\\\\";
    } else if (byte == '\n') {
      out += "\\n";
    } else if (byte == '\t') {
      out += "\\t";
    } else if (byte == '\r') {
      out += "\\r";
    } else if (byte < 0x20 || byte == 0x7f) {
      absl::StrAppendFormat(&out, "\\x%02x", byte);
    } else {
      out += ch;
    }
  }
  return out;
}

bool IsUnreachable(const absl::Status& status) {
  return absl::IsUnavailable(status) && absl::StartsWith(status.message(), "cannot reach");
}

int ExitCodeFor(const absl::Status& status) {
  if (status.ok()) return kExitOk;
  return IsUnreachable(status) ? kExitUnreachable : kExitFailed;
}

namespace {

// Explain's line without the code's name.
std::string ExplainMessage(const absl::Status& status, const std::string& server) {
  const std::string message(status.message());
  switch (status.code()) {
    case absl::StatusCode::kUnavailable:
      if (!IsUnreachable(status)) return message;  // E.g. a TLS mismatch.
      return absl::StrCat(message,
                          " Start it (iamri-server --data-dir DIR) or point --server HOST:PORT "
                          "or IAMRI_SERVER at it.");
    case absl::StatusCode::kUnauthenticated:
    case absl::StatusCode::kPermissionDenied:
      return absl::StrCat("the server at ", server, " refused the call: ", message);
    case absl::StatusCode::kNotFound:
      return absl::StrCat(message, " on the server at ", server,
                          "; `iamri template list` shows the registered templates.");
    case absl::StatusCode::kAlreadyExists:
      return absl::StrCat("on ", server, ": ", message,
                          " (iamri template add --overwrite does that).");
    case absl::StatusCode::kDeadlineExceeded:
      return absl::StrCat(message, "; raise --deadline or check the server's load.");
    case absl::StatusCode::kResourceExhausted:
      return absl::StrCat("the server at ", server, " is full: ", message,
                          "; retry later or lower the load.");
    default:
      return message;
  }
}

}  // namespace

std::string Explain(const absl::Status& status, const std::string& server) {
  return absl::StrCat(absl::StatusCodeToString(status.code()), ": ",
                      ExplainMessage(status, server));
}

absl::StatusOr<std::string> ReadFileBytes(const std::string& path) {
  std::error_code error;
  if (!std::filesystem::exists(path, error)) {
    return absl::NotFoundError(absl::StrCat("no such file: ", path));
  }
  if (std::filesystem::is_directory(path, error)) {
    return absl::InvalidArgumentError(absl::StrCat(path, " is a folder, not an image file"));
  }
  std::ifstream in(path, std::ios::binary);
  std::ostringstream bytes;
  bytes << in.rdbuf();
  if (!in.good() && !in.eof()) {
    return absl::UnavailableError(absl::StrCat("cannot read ", path));
  }
  return bytes.str();
}

cv::Mat DecodeImageBytes(std::string_view bytes, int flags) {
  if (bytes.empty()) return cv::Mat();
  const cv::Mat buffer(1, static_cast<int>(bytes.size()), CV_8UC1, const_cast<char*>(bytes.data()));
  try {
    return cv::imdecode(buffer, flags | cv::IMREAD_IGNORE_ORIENTATION);
  } catch (const cv::Exception&) {
    return cv::Mat();
  }
}

cv::Mat ReadImage(const std::string& path, int flags) {
  absl::StatusOr<std::string> bytes = ReadFileBytes(path);
  return bytes.ok() ? DecodeImageBytes(*bytes, flags) : cv::Mat();
}

absl::StatusOr<std::vector<std::string>> CollectImages(const std::vector<std::string>& inputs) {
  std::vector<std::string> files;
  for (const std::string& input : inputs) {
    std::error_code error;
    if (!std::filesystem::exists(input, error)) {
      return absl::NotFoundError(absl::StrCat("no such file or folder: ", input));
    }
    if (!std::filesystem::is_directory(input, error)) {
      files.push_back(input);
      continue;
    }
    std::vector<std::string> found;
    for (std::filesystem::recursive_directory_iterator it(input, error), end; !error && it != end;
         it.increment(error)) {
      if (it->is_regular_file(error) && IsImageFile(it->path())) {
        found.push_back(it->path().string());
      }
    }
    if (error) {
      return absl::UnavailableError(
          absl::StrCat("cannot list folder ", input, ": ", error.message()));
    }
    std::sort(found.begin(), found.end());
    files.insert(files.end(), found.begin(), found.end());
  }
  return files;
}

void InstallInterruptHandler() {
  interrupts.store(0);
  struct sigaction action = {};
  action.sa_handler = CountInterrupt;
  action.sa_flags = SA_RESTART;
  sigemptyset(&action.sa_mask);
  sigaction(SIGINT, &action, nullptr);
}

void RestoreInterruptHandler() { std::signal(SIGINT, SIG_DFL); }

int Interrupts() { return interrupts.load(); }

double LatencyStats::Percentile(double q) const {
  if (samples_.empty()) return 0.0;
  std::sort(samples_.begin(), samples_.end());
  const size_t rank = static_cast<size_t>(std::ceil(q / 100.0 * samples_.size()));
  return samples_[std::clamp<size_t>(rank, 1, samples_.size()) - 1];
}

double LatencyStats::Max() const {
  return samples_.empty() ? 0.0 : *std::max_element(samples_.begin(), samples_.end());
}

std::string LatencyStats::Summary() const {
  if (samples_.empty()) return "no answers";
  std::string out;
  for (double q : kPercentiles) absl::StrAppendFormat(&out, "p%.0f %.1f ms, ", q, Percentile(q));
  absl::StrAppendFormat(&out, "max %.1f ms", Max());
  return out;
}

Json LatencyStats::JsonObject() const {
  Json out = Json::object();
  for (double q : kPercentiles) out[absl::StrCat("p", static_cast<int>(q))] = Percentile(q);
  out["max"] = Max();
  return out;
}

}  // namespace iamri::cli
