#include "server/server_config.h"

#include <google/protobuf/descriptor.h>
#include <google/protobuf/io/tokenizer.h>
#include <google/protobuf/text_format.h>

#include <fstream>
#include <sstream>
#include <utility>

#include "absl/strings/str_cat.h"
#include "absl/strings/str_format.h"
#include "absl/strings/str_join.h"
#include "core/status_macros.h"
#include "server/config_table.h"
#include "server/identifier_config.h"

namespace iamri::server {
namespace {

// Collects the parser's complaints as "SOURCE:LINE:COLUMN: message".
class ErrorCollector : public google::protobuf::io::ErrorCollector {
 public:
  explicit ErrorCollector(absl::string_view source) : source_(source) {}
  void AddError(int line, int column, const std::string& message) override {
    errors_.push_back(absl::StrFormat("%s:%d:%d: %s", source_, line + 1, column + 1, message));
  }
  void AddWarning(int line, int column, const std::string& message) override {
    AddError(line, column, message);
  }
  std::string Text() const { return absl::StrJoin(errors_, "; "); }

 private:
  std::string source_;
  std::vector<std::string> errors_;
};

}  // namespace

namespace config_table {

using Options = Server::Options;

// tls_cert, tls_key and tls_client_ca: the members of Options::tls.
template <std::string TlsOptions::*kMember>
absl::Status SetTls(const Message& message, const FieldDescriptor& field, Options* options) {
  const google::protobuf::Reflection& reflection = *message.GetReflection();
  if (reflection.HasField(message, &field)) {
    options->tls.*kMember = reflection.GetString(message, &field);
  }
  return absl::OkStatus();
}

// The identifier's starting point, before its block: "default" when not given.
absl::Status SetPreset(const Message& message, const FieldDescriptor& field, Options* options) {
  const google::protobuf::Reflection& reflection = *message.GetReflection();
  if (!reflection.HasField(message, &field)) return absl::OkStatus();
  absl::StatusOr<IdentifierOptions> preset =
      IdentifierOptions::Preset(reflection.GetString(message, &field));
  if (!preset.ok()) {
    return absl::InvalidArgumentError(absl::StrCat("preset: ", preset.status().message()));
  }
  options->identifier = *std::move(preset);
  return absl::OkStatus();
}

// The identifier block over the preset's values, checked and validated given or not.
absl::Status SetIdentifier(const Message& message, const FieldDescriptor& field, Options* options) {
  return ApplyIdentifierConfig(static_cast<const v1::IdentifierOptions&>(
                                   message.GetReflection()->GetMessage(message, &field)),
                               &options->identifier);
}

template <>
struct Table<Options> {
  using S = Options;
  static_assert(internal::MemberCount<TlsOptions>() == 3, "each TLS option needs its row below");
  // The three TLS fields set one member, tls; preset sets identifier before its block does;
  // the log settings are no server option (ToServerSettings reads them).
  static constexpr size_t kRowsBeyondMembers = 5;
  // In the order they are applied.
  static constexpr Row<S> kRows[] = {
      {"listen", &S::listen},
      {"port", &S::port},
      {"data_dir", &S::data_dir},
      {"store", &S::store},
      {"resync_interval", &S::resync_interval},
      {"workers", &S::workers},
      {"queue_depth", &S::queue_depth},
      {"max_jobs_per_peer", &S::max_jobs_per_peer},
      {"split_frames", &S::split_frames},
      {"warm_heap_bytes", &S::warm_heap_bytes},
      {"max_frame_bytes", &S::max_frame_bytes},
      {"max_frame_pixels", &S::max_frame_pixels},
      {"max_templates", &S::max_templates},
      {"grace_period", &S::grace_period},
      {"metrics_listen", &S::metrics_listen},
      {"metrics_port", &S::metrics_port},
      {"stream_read_ahead", &S::stream_read_ahead},
      {"batch_max_in_flight", &S::batch_max_in_flight},
      {"max_concurrent_streams", &S::max_concurrent_streams},
      {"memory_quota_bytes", &S::memory_quota_bytes},
      {"max_connections", &S::max_connections},
      {"max_connections_per_peer", &S::max_connections_per_peer},
      {"handshake_timeout", &S::handshake_timeout},
      {"max_connection_idle", &S::max_connection_idle},
      {"reflection", &S::reflection},
      {"tls_cert", &SetTls<&TlsOptions::cert_file>},
      {"tls_key", &SetTls<&TlsOptions::key_file>},
      {"tls_client_ca", &SetTls<&TlsOptions::client_ca_file>},
      {"health_port", &S::health_port},
      {"auth_tokens", &S::auth_tokens},
      {"preset", &SetPreset},
      {"identifier", &SetIdentifier},
      {"log_level", ReadElsewhere{}},
      {"log_format", ReadElsewhere{}},
  };
};

}  // namespace config_table

absl::StatusOr<v1::ServerConfig> ParseServerConfig(absl::string_view text,
                                                   absl::string_view source) {
  v1::ServerConfig config;
  ErrorCollector errors(source);
  google::protobuf::TextFormat::Parser parser;
  parser.RecordErrorsTo(&errors);
  if (!parser.ParseFromString(std::string(text), &config)) {
    return absl::InvalidArgumentError(absl::StrCat("config ", errors.Text()));
  }
  return config;
}

absl::StatusOr<v1::ServerConfig> ReadServerConfig(const std::string& path) {
  std::ifstream in(path, std::ios::binary);
  if (!in) return absl::NotFoundError(absl::StrCat("cannot read the config file ", path));
  std::ostringstream text;
  text << in.rdbuf();
  return ParseServerConfig(text.str(), path);
}

absl::Status SetConfigField(absl::string_view name, const std::string& value,
                            v1::ServerConfig* config) {
  const google::protobuf::FieldDescriptor* field =
      v1::ServerConfig::descriptor()->FindFieldByName(std::string(name));
  if (field == nullptr || field->message_type() != nullptr) {
    return absl::NotFoundError(absl::StrCat("ServerConfig has no field ", name));
  }
  if (field->type() == google::protobuf::FieldDescriptor::TYPE_STRING) {
    config->GetReflection()->SetString(config, field, value);
    return absl::OkStatus();
  }
  if (!google::protobuf::TextFormat::ParseFieldValueFromString(value, field, config)) {
    return absl::InvalidArgumentError(absl::StrFormat("--%s: bad value \"%s\"", name, value));
  }
  return absl::OkStatus();
}

absl::StatusOr<ServerSettings> ToServerSettings(const v1::ServerConfig& config) {
  ServerSettings settings;
  if (config.has_log_level()) {
    IAMRI_ASSIGN_OR_RETURN(settings.log_level, ParseLogLevel(config.log_level()));
  }
  if (config.has_log_format()) {
    IAMRI_ASSIGN_OR_RETURN(settings.log_format, ParseLogFormat(config.log_format()));
  }
  IAMRI_RETURN_IF_ERROR(config_table::ApplyBlock(config, "", &settings.server));
  return settings;
}

}  // namespace iamri::server
