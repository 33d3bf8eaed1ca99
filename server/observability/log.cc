#include "server/observability/log.h"

#include <fcntl.h>
#include <unistd.h>

#include <atomic>
#include <cerrno>
#include <cstdio>
#include <cstring>
#include <thread>
#include <nlohmann/json.hpp>

#include "absl/status/status.h"
#include "absl/strings/ascii.h"
#include "absl/strings/escaping.h"
#include "absl/strings/str_cat.h"
#include "absl/synchronization/mutex.h"
#include "absl/time/clock.h"
#include "absl/time/time.h"

namespace iamri::server {
namespace {

std::atomic<int> g_level{static_cast<int>(LogLevel::kInfo)};
std::atomic<int> g_format{static_cast<int>(LogFormat::kText)};
// Where log lines go: stderr, or the descriptor stderr had before CaptureLibraryOutput().
std::atomic<int> g_output_fd{STDERR_FILENO};

absl::Mutex& OutputMutex() {
  static absl::Mutex* mu = new absl::Mutex();
  return *mu;
}

const char* LevelName(LogLevel level) {
  switch (level) {
    case LogLevel::kDebug:
      return "DEBUG";
    case LogLevel::kInfo:
      return "INFO";
    case LogLevel::kWarning:
      return "WARNING";
    case LogLevel::kError:
      return "ERROR";
  }
  return "?";
}

// `value` cut to kMaxLogValueBytes, with a note of its length when cut.
std::string Cut(absl::string_view value) {
  if (value.size() <= kMaxLogValueBytes) return std::string(value);
  return absl::StrCat(value.substr(0, kMaxLogValueBytes), "...(", value.size(), " bytes)");
}

std::string TextLine(absl::string_view time, LogLevel level, absl::string_view message,
                     const LogFields& fields) {
  std::string line = absl::StrCat(time, " ", LevelName(level), " ", EscapeLogValue(message));
  for (const auto& [key, value] : fields.fields()) {
    absl::StrAppend(&line, " ", key, "=");
    if (const auto* s = std::get_if<std::string>(&value)) {
      absl::StrAppend(&line, "\"", EscapeLogValue(*s), "\"");
    } else if (const auto* i = std::get_if<int64_t>(&value)) {
      absl::StrAppend(&line, *i);
    } else {
      absl::StrAppend(&line, absl::StrFormat("%.1f", std::get<double>(value)));
    }
  }
  return line;
}

std::string JsonLine(absl::string_view time, LogLevel level, absl::string_view message,
                     const LogFields& fields) {
  nlohmann::ordered_json line;
  line["time"] = time;
  line["level"] = LevelName(level);
  line["message"] = Cut(message);
  for (const auto& [key, value] : fields.fields()) {
    std::visit(
        [&, k = key](const auto& v) {
          if constexpr (std::is_same_v<std::decay_t<decltype(v)>, std::string>) {
            line[k] = Cut(v);
          } else {
            line[k] = v;
          }
        },
        value);
  }
  // Bytes that are not UTF-8 become U+FFFD instead of failing the line.
  return line.dump(-1, ' ', false, nlohmann::ordered_json::error_handler_t::replace);
}

}  // namespace

absl::StatusOr<LogLevel> ParseLogLevel(absl::string_view name) {
  const std::string lower = absl::AsciiStrToLower(name);
  if (lower == "debug") return LogLevel::kDebug;
  if (lower == "info") return LogLevel::kInfo;
  if (lower == "warning") return LogLevel::kWarning;
  if (lower == "error") return LogLevel::kError;
  return absl::InvalidArgumentError(absl::StrFormat(
      "unknown log level \"%s\"; use debug, info, warning or error", EscapeLogValue(name)));
}

absl::StatusOr<LogFormat> ParseLogFormat(absl::string_view name) {
  const std::string lower = absl::AsciiStrToLower(name);
  if (lower == "text") return LogFormat::kText;
  if (lower == "json") return LogFormat::kJson;
  return absl::InvalidArgumentError(
      absl::StrFormat("unknown log format \"%s\"; use text or json", EscapeLogValue(name)));
}

void SetLogLevel(LogLevel level) { g_level.store(static_cast<int>(level)); }

bool LogEnabled(LogLevel level) { return static_cast<int>(level) >= g_level.load(); }

void SetLogFormat(LogFormat format) { g_format.store(static_cast<int>(format)); }

std::string EscapeLogValue(absl::string_view value) { return absl::CHexEscape(Cut(value)); }

LogFields& LogFields::Add(absl::string_view key, absl::string_view value) {
  fields_.emplace_back(std::string(key), std::string(value));
  return *this;
}

LogFields& LogFields::Add(absl::string_view key, int64_t value) {
  fields_.emplace_back(std::string(key), value);
  return *this;
}

LogFields& LogFields::Add(absl::string_view key, double value) {
  fields_.emplace_back(std::string(key), value);
  return *this;
}

void LogLine(LogLevel level, absl::string_view message, const LogFields& fields) {
  if (!LogEnabled(level)) return;
  const std::string time =
      absl::FormatTime("%Y-%m-%dT%H:%M:%E3SZ", absl::Now(), absl::UTCTimeZone());
  const std::string line =
      absl::StrCat(static_cast<LogFormat>(g_format.load()) == LogFormat::kJson
                       ? JsonLine(time, level, message, fields)
                       : TextLine(time, level, message, fields),
                   "\n");
  absl::MutexLock lock(&OutputMutex());
  const int fd = g_output_fd.load();
  for (size_t written = 0; written < line.size();) {
    const ssize_t n = write(fd, line.data() + written, line.size() - written);
    if (n < 0 && errno == EINTR) continue;
    if (n <= 0) break;
    written += static_cast<size_t>(n);
  }
}

absl::Status CaptureLibraryOutput() {
  int pipe_fds[2];
  if (pipe2(pipe_fds, O_CLOEXEC) != 0) {
    return absl::InternalError(absl::StrCat("pipe: ", std::strerror(errno)));
  }
  const int log_fd = fcntl(STDERR_FILENO, F_DUPFD_CLOEXEC, 3);
  if (log_fd < 0 || dup2(pipe_fds[1], STDERR_FILENO) < 0) {
    const int error = errno;
    close(pipe_fds[0]);
    close(pipe_fds[1]);
    if (log_fd >= 0) close(log_fd);
    return absl::InternalError(absl::StrCat("cannot redirect stderr: ", std::strerror(error)));
  }
  close(pipe_fds[1]);
  std::fflush(stderr);
  g_output_fd.store(log_fd);
  // Reads what libraries write to stderr, one log line per non-blank line, for the life of the
  // process.
  std::thread([read_fd = pipe_fds[0]] {
    std::string pending;
    char buffer[4096];
    for (;;) {
      const ssize_t n = read(read_fd, buffer, sizeof(buffer));
      if (n < 0 && errno == EINTR) continue;
      if (n <= 0) return;
      pending.append(buffer, static_cast<size_t>(n));
      for (size_t end; (end = pending.find('\n')) != std::string::npos;) {
        const absl::string_view text = absl::StripAsciiWhitespace(
            absl::string_view(pending).substr(0, end));
        if (!text.empty()) {
          LogLine(LogLevel::kWarning, "library output", LogFields().Add("text", text));
        }
        pending.erase(0, end + 1);
      }
      // A line longer than the log keeps is written in parts.
      if (pending.size() > kMaxLogValueBytes) {
        LogLine(LogLevel::kWarning, "library output", LogFields().Add("text", pending));
        pending.clear();
      }
    }
  }).detach();
  return absl::OkStatus();
}

bool LogRateLimiter::Admit(absl::string_view key, int64_t* suppressed) {
  const int64_t now = absl::ToUnixSeconds(absl::Now());
  absl::MutexLock lock(&mu_);
  if (now != second_) {
    second_ = now;
    written_ = 0;
    if (static_cast<int>(keys_.size()) > options_.max_keys) {
      absl::erase_if(keys_, [now](const auto& entry) { return entry.second.second < now - 1; });
    }
  }
  if (static_cast<int>(keys_.size()) >= options_.max_keys && !keys_.contains(key)) {
    ++suppressed_total_;
    return false;
  }
  KeyState& state = keys_[key];
  if (state.second != now) {
    state.second = now;
    state.written = 0;
  }
  if (state.written >= options_.per_key_per_second || written_ >= options_.total_per_second) {
    ++state.suppressed;
    ++suppressed_total_;
    return false;
  }
  ++state.written;
  ++written_;
  *suppressed = state.suppressed;
  state.suppressed = 0;
  return true;
}

int64_t LogRateLimiter::suppressed_total() const {
  absl::MutexLock lock(&mu_);
  return suppressed_total_;
}

}  // namespace iamri::server
