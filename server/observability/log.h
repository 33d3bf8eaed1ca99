// The server's log: one line per event on stderr, as text ("TIME LEVEL message key=value ...")
// or as one JSON object per line (--log-format json). Every value that comes from a client (ids,
// names, error messages that quote them) is escaped (control characters, quotes, backslashes;
// JSON escapes its own) and cut to kMaxLogValueBytes, so that a request can neither forge a log
// line nor grow the log without bound: one request, one line, of bounded length.
// (Debian's Abseil 20220623 predates absl/log.)
//
// Thread-safety: all functions may be called from any thread; lines are never interleaved.
#ifndef IAMRI_SERVER_LOG_H_
#define IAMRI_SERVER_LOG_H_

#include <cstdint>
#include <string>
#include <utility>
#include <variant>
#include <vector>

#include "absl/base/thread_annotations.h"
#include "absl/container/flat_hash_map.h"
#include "absl/status/statusor.h"
#include "absl/strings/str_format.h"
#include "absl/strings/string_view.h"
#include "absl/synchronization/mutex.h"

namespace iamri::server {

enum class LogLevel { kDebug = 0, kInfo = 1, kWarning = 2, kError = 3 };
enum class LogFormat { kText, kJson };

// A logged string value is cut to this many bytes, and says how long it was.
inline constexpr size_t kMaxLogValueBytes = 200;

// Parses "debug", "info", "warning" or "error"; InvalidArgument otherwise.
absl::StatusOr<LogLevel> ParseLogLevel(absl::string_view name);
// Parses "text" or "json"; InvalidArgument otherwise.
absl::StatusOr<LogFormat> ParseLogFormat(absl::string_view name);

// Messages below `level` are dropped. Default: kInfo, text.
void SetLogLevel(LogLevel level);
bool LogEnabled(LogLevel level);
void SetLogFormat(LogFormat format);

// `value` cut to kMaxLogValueBytes (a longer one ends in "...(N bytes)"), control characters,
// quotes and backslashes escaped as C escapes.
std::string EscapeLogValue(absl::string_view value);

// The fields of one log line, in order.
class LogFields {
 public:
  using Value = std::variant<std::string, int64_t, double>;
  // A string from anywhere (escaped and cut when written).
  LogFields& Add(absl::string_view key, absl::string_view value);
  LogFields& Add(absl::string_view key, const char* value) {
    return Add(key, absl::string_view(value));
  }
  LogFields& Add(absl::string_view key, int64_t value);
  LogFields& Add(absl::string_view key, int value) { return Add(key, int64_t{value}); }
  LogFields& Add(absl::string_view key, double value);

  const std::vector<std::pair<std::string, Value>>& fields() const { return fields_; }

 private:
  std::vector<std::pair<std::string, Value>> fields_;
};

// What libraries (libpng, libjpeg, OpenCV, protobuf, gRPC) write to stderr, taken into the log:
// stderr becomes a pipe whose every non-blank line is logged as a WARNING "library output" with
// the line as `text` (escaped and cut like any value); log lines go to the descriptor stderr had.
// Once, at the start of a process, before its threads.
absl::Status CaptureLibraryOutput();

// Writes one line: `message` (from the server's own code, escaped too) and `fields`.
void LogLine(LogLevel level, absl::string_view message, const LogFields& fields = LogFields());

// Which lines of a flood get written: at most `per_key_per_second` a second for one key (a peer
// and a reason) and `total_per_second` a second over all keys. The lines left out are counted;
// the key's next line written says how many were (so a flood shows in the log as one line a
// second with its count). A client cannot grow the log faster than total_per_second lines.
class LogRateLimiter {
 public:
  struct Options {
    int per_key_per_second = 2;
    int total_per_second = 50;
    // Keys remembered at most; beyond, the quiet ones are forgotten (their counts stay in
    // suppressed_total()).
    int max_keys = 4096;
  };
  LogRateLimiter() : LogRateLimiter(Options()) {}
  explicit LogRateLimiter(const Options& options) : options_(options) {}

  // True when a line for `key` may be written now; then *suppressed is the number of its lines
  // left out since its last written one.
  bool Admit(absl::string_view key, int64_t* suppressed);
  // Lines left out so far.
  int64_t suppressed_total() const;

 private:
  struct KeyState {
    int64_t second = 0;  // Unix second of `written`.
    int written = 0;
    int64_t suppressed = 0;
  };
  const Options options_;
  mutable absl::Mutex mu_;
  absl::flat_hash_map<std::string, KeyState> keys_ ABSL_GUARDED_BY(mu_);
  int64_t second_ ABSL_GUARDED_BY(mu_) = 0;
  int written_ ABSL_GUARDED_BY(mu_) = 0;
  int64_t suppressed_total_ ABSL_GUARDED_BY(mu_) = 0;
};

template <typename... Args>
void Log(LogLevel level, const absl::FormatSpec<Args...>& format, const Args&... args) {
  if (LogEnabled(level)) LogLine(level, absl::StrFormat(format, args...));
}

}  // namespace iamri::server

#endif  // IAMRI_SERVER_LOG_H_
