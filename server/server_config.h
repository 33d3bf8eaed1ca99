// The server's configuration file (proto/iamri/v1/server_config.proto, protobuf text format)
// and the command-line flags, into Server::Options and the log settings.
//
// Precedence: the C++ defaults, then the preset (`preset`, "default" when not given), then the
// file's fields, then the flags given on the command line (each flag sets the ServerConfig field
// of its name). Thread-safety: stateless functions.
#ifndef IAMRI_SERVER_SERVER_CONFIG_H_
#define IAMRI_SERVER_SERVER_CONFIG_H_

#include <string>

#include "absl/status/statusor.h"
#include "absl/strings/string_view.h"
#include "iamri/v1/server_config.pb.h"
#include "server/observability/log.h"
#include "server/server.h"

namespace iamri::server {

struct ServerSettings {
  Server::Options server;
  LogLevel log_level = LogLevel::kInfo;
  LogFormat log_format = LogFormat::kText;
};

// Parses `text` (protobuf text format). InvalidArgument naming `source`, the line and column and
// the problem (an unknown field is named).
absl::StatusOr<v1::ServerConfig> ParseServerConfig(absl::string_view text,
                                                   absl::string_view source);
// Reads and parses the file at `path`; NotFound when it cannot be read.
absl::StatusOr<v1::ServerConfig> ReadServerConfig(const std::string& path);

// Sets the field `name` of `config` from a flag's text (`value` as the flag prints it).
// NotFound when ServerConfig has no such field; InvalidArgument for a value of the wrong type.
absl::Status SetConfigField(absl::string_view name, const std::string& value,
                            v1::ServerConfig* config);

// The settings `config` describes. InvalidArgument naming the field for a value out of range
// (each options struct's Validate()), a bad duration, preset, log level or format.
absl::StatusOr<ServerSettings> ToServerSettings(const v1::ServerConfig& config);

}  // namespace iamri::server

#endif  // IAMRI_SERVER_SERVER_CONFIG_H_
