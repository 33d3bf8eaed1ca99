// The configuration file into the server's settings (server/server_config.cc), without a server
// process: every ServerConfig field reaches its option, and bad values are refused naming the
// field. The process tests (tests/client/server_config_test.cc) check that the options act.
#include <gtest/gtest.h>

#include <string>

#include "absl/strings/match.h"
#include "absl/time/time.h"
#include "server/server_config.h"

namespace iamri::server::testing {
namespace {

// Every field of ServerConfig, each at a value its C++ default is not.
constexpr char kEveryField[] = R"(
  listen: "0.0.0.0"
  port: 5001
  data_dir: "/tmp/iamri-settings"
  store: "sqlite:/tmp/iamri-settings/t.db"
  resync_interval: "45s"
  workers: 3
  queue_depth: 7
  max_frame_bytes: 1000000
  max_frame_pixels: 2000000
  max_templates: 12
  grace_period: "3s"
  metrics_listen: "::1"
  metrics_port: 9999
  stream_read_ahead: 5
  batch_max_in_flight: 6
  log_level: "warning"
  log_format: "json"
  preset: "paper"
  identifier { max_instances: 2 }
  tls_cert: "server.pem"
  tls_key: "server.key"
  tls_client_ca: "ca.pem"
  auth_tokens: "tokens.txt"
  max_concurrent_streams: 9
  memory_quota_bytes: 100000000
  health_port: 8081
  warm_heap_bytes: 4096
  split_frames: false
  max_connections: 200
  max_connections_per_peer: 20
  handshake_timeout: "4s"
  reflection: false
  max_jobs_per_peer: 11
  max_connection_idle: "50s"
)";

TEST(ServerSettingsTest, EveryFieldReachesItsOption) {
  absl::StatusOr<v1::ServerConfig> config = ParseServerConfig(kEveryField, "every field");
  ASSERT_TRUE(config.ok()) << config.status();
  // A field added to the proto must be added above (and to the checks below).
  std::vector<const google::protobuf::FieldDescriptor*> given;
  config->GetReflection()->ListFields(*config, &given);
  EXPECT_EQ(static_cast<int>(given.size()), v1::ServerConfig::descriptor()->field_count());

  absl::StatusOr<ServerSettings> settings = ToServerSettings(*config);
  ASSERT_TRUE(settings.ok()) << settings.status();
  const Server::Options& o = settings->server;
  EXPECT_EQ(o.listen, "0.0.0.0");
  EXPECT_EQ(o.port, 5001);
  EXPECT_EQ(o.data_dir, "/tmp/iamri-settings");
  EXPECT_EQ(o.store, "sqlite:/tmp/iamri-settings/t.db");
  EXPECT_EQ(o.resync_interval, absl::Seconds(45));
  EXPECT_EQ(o.workers, 3);
  EXPECT_EQ(o.queue_depth, 7);
  EXPECT_EQ(o.max_frame_bytes, 1000000);
  EXPECT_EQ(o.max_frame_pixels, 2000000);
  EXPECT_EQ(o.max_templates, 12);
  EXPECT_EQ(o.grace_period, absl::Seconds(3));
  EXPECT_EQ(o.metrics_listen, "::1");
  EXPECT_EQ(o.metrics_port, 9999);
  EXPECT_EQ(o.stream_read_ahead, 5);
  EXPECT_EQ(o.batch_max_in_flight, 6);
  EXPECT_EQ(settings->log_level, LogLevel::kWarning);
  EXPECT_EQ(settings->log_format, LogFormat::kJson);
  // The paper preset, then the block over it.
  absl::StatusOr<IdentifierOptions> paper = IdentifierOptions::Preset("paper");
  ASSERT_TRUE(paper.ok());
  EXPECT_EQ(o.identifier.matching.distance_floor, paper->matching.distance_floor);
  EXPECT_NE(o.identifier.matching.distance_floor, IdentifierOptions().matching.distance_floor);
  EXPECT_EQ(o.identifier.max_instances, 2);
  EXPECT_EQ(o.tls.cert_file, "server.pem");
  EXPECT_EQ(o.tls.key_file, "server.key");
  EXPECT_EQ(o.tls.client_ca_file, "ca.pem");
  EXPECT_EQ(o.auth_tokens, "tokens.txt");
  EXPECT_EQ(o.max_concurrent_streams, 9);
  EXPECT_EQ(o.memory_quota_bytes, 100000000);
  EXPECT_EQ(o.health_port, 8081);
  EXPECT_EQ(o.warm_heap_bytes, 4096);
  EXPECT_FALSE(o.split_frames);
  EXPECT_EQ(o.max_connections, 200);
  EXPECT_EQ(o.max_connections_per_peer, 20);
  EXPECT_EQ(o.handshake_timeout, absl::Seconds(4));
  EXPECT_FALSE(o.reflection);
  EXPECT_EQ(o.max_jobs_per_peer, 11);
  EXPECT_EQ(o.max_connection_idle, absl::Seconds(50));
}

TEST(ServerSettingsTest, AnEmptyFileKeepsTheDefaults) {
  absl::StatusOr<ServerSettings> settings = ToServerSettings(v1::ServerConfig());
  ASSERT_TRUE(settings.ok()) << settings.status();
  const Server::Options defaults;
  EXPECT_EQ(settings->server.port, defaults.port);
  EXPECT_EQ(settings->server.grace_period, defaults.grace_period);
  EXPECT_EQ(settings->server.tls.cert_file, "");
  EXPECT_EQ(settings->server.batch_max_in_flight, 0);  // The worker count.
  EXPECT_EQ(settings->server.identifier.matching.distance_floor,
            IdentifierOptions().matching.distance_floor);
  EXPECT_EQ(settings->log_level, LogLevel::kInfo);
}

TEST(ServerSettingsTest, BadValuesAreRefusedNamingTheField) {
  const struct {
    const char* text;
    const char* named;
  } cases[] = {
      {"resync_interval: \"often\"", "resync_interval"},
      {"handshake_timeout: \"12\"", "handshake_timeout"},
      {"preset: \"fastest\"", "preset"},
      {"log_level: \"loud\"", "log level"},
      {"batch_max_in_flight: -1", "batch in-flight"},
      {"tls_key: \"server.key\"", "key"},
      {"identifier { matching { max_distance: 999 } }", "identifier.matching"},
  };
  for (const auto& c : cases) {
    absl::StatusOr<v1::ServerConfig> config = ParseServerConfig(c.text, "case");
    ASSERT_TRUE(config.ok()) << c.text << ": " << config.status();
    absl::StatusOr<ServerSettings> settings = ToServerSettings(*config);
    EXPECT_EQ(settings.status().code(), absl::StatusCode::kInvalidArgument) << c.text;
    EXPECT_TRUE(absl::StrContains(settings.status().message(), c.named))
        << c.text << ": " << settings.status();
  }
}

}  // namespace
}  // namespace iamri::server::testing
