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
#include "absl/time/time.h"
#include "core/status_macros.h"
#include "server/identifier_config.h"

namespace iamri::server {
namespace {

// Copies a field of a config message into the options struct of the same name when it is set.
#define IAMRI_CONFIG_SET(message, options, field) \
  if ((message).has_##field()) (options).field = (message).field()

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

absl::Status SetDuration(const v1::ServerConfig& config, const char* name, absl::Duration* out) {
  const google::protobuf::FieldDescriptor* field =
      v1::ServerConfig::descriptor()->FindFieldByName(name);
  const google::protobuf::Reflection* reflection = config.GetReflection();
  if (!reflection->HasField(config, field)) return absl::OkStatus();
  const std::string text = reflection->GetString(config, field);
  if (!absl::ParseDuration(text, out)) {
    return absl::InvalidArgumentError(
        absl::StrFormat("%s: \"%s\" is not a duration (e.g. \"10s\", \"500ms\")", name, text));
  }
  return absl::OkStatus();
}

}  // namespace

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
  Server::Options& o = settings.server;
  IAMRI_CONFIG_SET(config, o, listen);
  IAMRI_CONFIG_SET(config, o, port);
  IAMRI_CONFIG_SET(config, o, data_dir);
  IAMRI_CONFIG_SET(config, o, store);
  IAMRI_RETURN_IF_ERROR(SetDuration(config, "resync_interval", &o.resync_interval));
  IAMRI_CONFIG_SET(config, o, workers);
  IAMRI_CONFIG_SET(config, o, queue_depth);
  IAMRI_CONFIG_SET(config, o, max_jobs_per_peer);
  IAMRI_CONFIG_SET(config, o, split_frames);
  IAMRI_CONFIG_SET(config, o, warm_heap_bytes);
  IAMRI_CONFIG_SET(config, o, max_frame_bytes);
  IAMRI_CONFIG_SET(config, o, max_frame_pixels);
  IAMRI_CONFIG_SET(config, o, max_templates);
  IAMRI_RETURN_IF_ERROR(SetDuration(config, "grace_period", &o.grace_period));
  IAMRI_CONFIG_SET(config, o, metrics_listen);
  IAMRI_CONFIG_SET(config, o, metrics_port);
  IAMRI_CONFIG_SET(config, o, stream_read_ahead);
  IAMRI_CONFIG_SET(config, o, batch_max_in_flight);
  IAMRI_CONFIG_SET(config, o, max_concurrent_streams);
  IAMRI_CONFIG_SET(config, o, memory_quota_bytes);
  IAMRI_CONFIG_SET(config, o, max_connections);
  IAMRI_CONFIG_SET(config, o, max_connections_per_peer);
  IAMRI_RETURN_IF_ERROR(SetDuration(config, "handshake_timeout", &o.handshake_timeout));
  IAMRI_CONFIG_SET(config, o, reflection);
  if (config.has_tls_cert()) o.tls.cert_file = config.tls_cert();
  if (config.has_tls_key()) o.tls.key_file = config.tls_key();
  if (config.has_tls_client_ca()) o.tls.client_ca_file = config.tls_client_ca();
  IAMRI_CONFIG_SET(config, o, auth_tokens);
  IAMRI_CONFIG_SET(config, o, health_port);
  IAMRI_ASSIGN_OR_RETURN(o.identifier, ToIdentifierOptions(config));
  if (config.has_log_level()) {
    IAMRI_ASSIGN_OR_RETURN(settings.log_level, ParseLogLevel(config.log_level()));
  }
  if (config.has_log_format()) {
    IAMRI_ASSIGN_OR_RETURN(settings.log_format, ParseLogFormat(config.log_format()));
  }
  IAMRI_RETURN_IF_ERROR(o.Validate());
  return settings;
}

}  // namespace iamri::server
