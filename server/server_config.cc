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
#include "core/identifier.h"
#include "core/status_macros.h"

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

void Apply(const v1::PyramidOptions& c, PyramidOptions* o) {
  IAMRI_CONFIG_SET(c, *o, scale_factor);
  IAMRI_CONFIG_SET(c, *o, frame_rate_hz);
  IAMRI_CONFIG_SET(c, *o, mu);
  IAMRI_CONFIG_SET(c, *o, num_levels_override);
  IAMRI_CONFIG_SET(c, *o, min_levels);
  IAMRI_CONFIG_SET(c, *o, max_levels);
  IAMRI_CONFIG_SET(c, *o, min_level_side_px);
  IAMRI_CONFIG_SET(c, *o, blur_sigma);
  IAMRI_CONFIG_SET(c, *o, max_base_side_px);
  IAMRI_CONFIG_SET(c, *o, upsample_below_px);
  IAMRI_CONFIG_SET(c, *o, max_upsampling);
}

void Apply(const v1::AdaptiveFastOptions& c, AdaptiveFastOptions* o) {
  IAMRI_CONFIG_SET(c, *o, cell_size);
  IAMRI_CONFIG_SET(c, *o, arc_length);
  IAMRI_CONFIG_SET(c, *o, max_halvings);
  IAMRI_CONFIG_SET(c, *o, min_threshold);
  IAMRI_CONFIG_SET(c, *o, min_mean);
  IAMRI_CONFIG_SET(c, *o, max_corners_per_cell);
  IAMRI_CONFIG_SET(c, *o, border_px);
  IAMRI_CONFIG_SET(c, *o, orientation_radius);
  IAMRI_CONFIG_SET(c, *o, harris_block);
  IAMRI_CONFIG_SET(c, *o, harris_k);
}

void Apply(const v1::EnhancementOptions& c, EnhancementOptions* o) {
  IAMRI_CONFIG_SET(c, *o, enabled);
  IAMRI_CONFIG_SET(c, *o, max_sparse_corners);
  IAMRI_CONFIG_SET(c, *o, only_under_budget);
  IAMRI_CONFIG_SET(c, *o, bright_threshold);
  IAMRI_CONFIG_SET(c, *o, dark_threshold);
  IAMRI_CONFIG_SET(c, *o, samples_per_line);
  IAMRI_CONFIG_SET(c, *o, clahe_clip_limit);
  IAMRI_CONFIG_SET(c, *o, clahe_tiles);
  IAMRI_CONFIG_SET(c, *o, min_node_side_px);
}

void Apply(const v1::ExtractorOptions& c, ExtractorOptions* o) {
  IAMRI_CONFIG_SET(c, *o, num_features);
  IAMRI_CONFIG_SET(c, *o, fine_features);
  Apply(c.pyramid(), &o->pyramid);
  Apply(c.fast(), &o->fast);
  IAMRI_CONFIG_SET(c.quadtree(), o->quadtree, max_depth);
  Apply(c.enhancement(), &o->enhancement);
  IAMRI_CONFIG_SET(c.descriptor_options(), o->descriptor, patch_size);
}

void Apply(const v1::MatchingOptions& c, MatchingOptions* o) {
  IAMRI_CONFIG_SET(c, *o, min_distance_factor);
  IAMRI_CONFIG_SET(c, *o, distance_floor);
  IAMRI_CONFIG_SET(c, *o, max_distance);
}

void Apply(const v1::RobustHomographyOptions& c, RobustHomographyOptions* o) {
  IAMRI_CONFIG_SET(c, *o, direction_bins);
  IAMRI_CONFIG_SET(c, *o, vote_bin_fraction);
  IAMRI_CONFIG_SET(c, *o, min_vote_bin_px);
  IAMRI_CONFIG_SET(c, *o, agreement_tolerance_fraction);
  IAMRI_CONFIG_SET(c, *o, max_iterations);
  IAMRI_CONFIG_SET(c, *o, inlier_threshold_px);
  IAMRI_CONFIG_SET(c, *o, refine_rounds);
  IAMRI_CONFIG_SET(c, *o, min_inliers);
  IAMRI_CONFIG_SET(c, *o, min_area_px2);
  IAMRI_CONFIG_SET(c, *o, max_side_scale);
  IAMRI_CONFIG_SET(c, *o, seed);
}

void Apply(const v1::RefinementOptions& c, RefinementOptions* o) {
  IAMRI_CONFIG_SET(c, *o, enabled);
  IAMRI_CONFIG_SET(c, *o, max_iterations);
  IAMRI_CONFIG_SET(c, *o, epsilon);
  IAMRI_CONFIG_SET(c, *o, gauss_filter_size);
  IAMRI_CONFIG_SET(c, *o, high_pass_sigma_px);
  IAMRI_CONFIG_SET(c, *o, crop_margin_px);
  IAMRI_CONFIG_SET(c, *o, max_template_pixels);
  IAMRI_CONFIG_SET(c, *o, coarse_levels);
  IAMRI_CONFIG_SET(c, *o, min_correlation);
  IAMRI_CONFIG_SET(c, *o, drop_unverified);
  IAMRI_CONFIG_SET(c, *o, max_corner_shift_fraction);
}

void Apply(const v1::SecondLookOptions& c, SecondLookOptions* o) {
  IAMRI_CONFIG_SET(c, *o, enabled);
  IAMRI_CONFIG_SET(c, *o, min_votes);
  IAMRI_CONFIG_SET(c, *o, scale_bin_octaves);
  IAMRI_CONFIG_SET(c, *o, rotation_bin_degrees);
  IAMRI_CONFIG_SET(c, *o, position_bin_fraction);
  IAMRI_CONFIG_SET(c, *o, max_module_diameter_px);
  IAMRI_CONFIG_SET(c, *o, examined_bins);
  IAMRI_CONFIG_SET(c, *o, agreement_fraction);
  IAMRI_CONFIG_SET(c, *o, max_candidates);
  IAMRI_CONFIG_SET(c, *o, region_diameters);
  IAMRI_CONFIG_SET(c, *o, target_diameter_px);
  IAMRI_CONFIG_SET(c, *o, max_upsampling);
  IAMRI_CONFIG_SET(c, *o, small_module_px);
  IAMRI_CONFIG_SET(c, *o, max_region_pixels);
  IAMRI_CONFIG_SET(c, *o, level_tolerance);
  Apply(c.extraction(), &o->extraction);
}

void Apply(const v1::TemplateIndexOptions& c, TemplateIndexOptions* o) {
  IAMRI_CONFIG_SET(c, *o, max_distance);
  IAMRI_CONFIG_SET(c, *o, min_votes);
  IAMRI_CONFIG_SET(c, *o, min_templates);
  IAMRI_CONFIG_SET(c, *o, nearest_margin);
  IAMRI_CONFIG_SET(c, *o, competitor_margin);
}

// The identifier options: the preset, then the config's fields, each block validated with its
// own Validate() and named in the error.
absl::StatusOr<IdentifierOptions> ToIdentifierOptions(const v1::ServerConfig& config) {
  absl::StatusOr<IdentifierOptions> preset =
      IdentifierOptions::Preset(config.has_preset() ? config.preset() : "default");
  if (!preset.ok())
    return absl::InvalidArgumentError(absl::StrCat("preset: ", preset.status().message()));
  IdentifierOptions o = *std::move(preset);
  const v1::IdentifierOptions& c = config.identifier();
  Apply(c.frame(), &o.frame);
  Apply(c.templates(), &o.templates);
  Apply(c.matching(), &o.matching);
  Apply(c.ransac(), &o.ransac);
  Apply(c.refinement(), &o.refinement);
  Apply(c.second_look(), &o.second_look);
  Apply(c.index(), &o.index);
  IAMRI_CONFIG_SET(c, o, max_instances);
  IAMRI_CONFIG_SET(c, o, duplicate_iou);
  IAMRI_CONFIG_SET(c, o, unverified_min_inliers);
  IAMRI_CONFIG_SET(c, o, min_template_features);
  IAMRI_CONFIG_SET(c, o, score_inlier_scale);
  const std::pair<const char*, absl::Status> blocks[] = {
      {"identifier.frame", o.frame.Validate()},
      {"identifier.templates", o.templates.Validate()},
      {"identifier.matching", o.matching.Validate()},
      {"identifier.ransac", o.ransac.Validate()},
      {"identifier.refinement", o.refinement.Validate()},
      {"identifier.second_look", o.second_look.Validate()},
      {"identifier.index", o.index.Validate()},
      {"identifier", o.Validate()},
  };
  for (const auto& [name, status] : blocks) {
    if (!status.ok()) {
      return absl::InvalidArgumentError(absl::StrCat(name, ": ", status.message()));
    }
  }
  return o;
}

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
