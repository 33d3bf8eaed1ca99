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

#include "absl/status/statusor.h"
#include "absl/strings/str_format.h"
#include "absl/strings/string_view.h"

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

// Writes one line: `message` (from the server's own code, escaped too) and `fields`.
void LogLine(LogLevel level, absl::string_view message, const LogFields& fields = LogFields());

template <typename... Args>
void Log(LogLevel level, const absl::FormatSpec<Args...>& format, const Args&... args) {
  if (LogEnabled(level)) LogLine(level, absl::StrFormat(format, args...));
}

}  // namespace iamri::server

#endif  // IAMRI_SERVER_LOG_H_
