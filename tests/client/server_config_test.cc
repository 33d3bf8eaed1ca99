// iamri-server --config FILE: the identifier options of a config file take effect in a real
// server process, flags override the file, and bad files stop the start naming the field.
#include <gtest/gtest.h>

#include <cstdlib>
#include <fstream>
#include <string>
#include <vector>

#include "iamri/client.h"
#include "tests/client/test_support.h"

namespace iamri::testing {
namespace {

std::string WriteConfig(const std::string& dir, const std::string& text) {
  const std::string path = dir + "/server.cfg";
  std::ofstream(path) << text;
  return path;
}

std::unique_ptr<client::Client> ClientOf(const ServerProcess& server) {
  client::ClientOptions options;
  options.address = server.address();
  absl::StatusOr<std::unique_ptr<client::Client>> client = client::Client::Connect(options);
  EXPECT_TRUE(client.ok()) << client.status();
  return client.ok() ? *std::move(client) : nullptr;
}

client::TemplateSpec Box() {
  client::TemplateSpec spec;
  spec.id = "box";
  spec.image = client::Frame::Encoded([] {
    std::ifstream in(DataPath("box.png"), std::ios::binary);
    return std::string(std::istreambuf_iterator<char>(in), {});
  }());
  return spec;
}

TEST(ServerConfig, IdentifierOptionsTakeEffectAndFlagsOverrideTheFile) {
  const std::string dir = MakeTempDir();
  // max_templates 0 alone would be refused: the flag below overrides it.
  const std::string config = WriteConfig(dir, R"(
    max_templates: 0
    identifier {
      frame { num_features: 300 fine_features: 0 }
      max_instances: 1
    }
  )");
  absl::StatusOr<std::unique_ptr<ServerProcess>> server =
      ServerProcess::Start(dir + "/data", 0, {"--config=" + config, "--max-templates=5"});
  ASSERT_TRUE(server.ok()) << server.status();
  std::unique_ptr<client::Client> client = ClientOf(**server);
  ASSERT_NE(client, nullptr);
  ASSERT_TRUE(client->RegisterTemplate(Box()).ok());
  const Scene scene = MakeScene(Similarity(0.8, 15.0, 300.0, 250.0));
  client::IdentifyOptions look_for;
  absl::StatusOr<IdentifyResult> result =
      client->Identify(client::Frame::Pixels(scene.image), look_for);
  ASSERT_TRUE(result.ok()) << result.status();
  EXPECT_GT(result->frame_features, 0);
  EXPECT_LE(result->frame_features, 300);  // The defaults extract 2000 + 1000 fine features.
  EXPECT_EQ(result->detections.size(), 1u);

  // An identifier option that refuses every template shows through the API.
  const std::string strict_dir = MakeTempDir();
  const std::string strict =
      WriteConfig(strict_dir, "identifier { min_template_features: 100000 }\n");
  absl::StatusOr<std::unique_ptr<ServerProcess>> strict_server =
      ServerProcess::Start(strict_dir + "/data", 0, {"--config=" + strict});
  ASSERT_TRUE(strict_server.ok()) << strict_server.status();
  std::unique_ptr<client::Client> strict_client = ClientOf(**strict_server);
  ASSERT_NE(strict_client, nullptr);
  EXPECT_EQ(strict_client->RegisterTemplate(Box()).status().code(),
            absl::StatusCode::kFailedPrecondition);
}

// Every options struct of core/ has its block, the ones added last included: a file setting each
// to its default starts a server that identifies (the tables of server/identifier_config.cc also
// check at each start that the proto and the structs agree).
TEST(ServerConfig, EveryOptionsBlockHasItsFields) {
  const std::string dir = MakeTempDir();
  const std::string config = WriteConfig(dir, R"(
    identifier {
      refinement { border_px: 10 judge_visible_part: true occlusion_grid: 12 }
      second_look { large_module_px: 240 large_module_min_score: 8 }
      template_views { enabled: true tilts: [1.6, 2.2, 3.4] azimuth_step_deg: 72 }
      pose { ambiguity_ratio: 1.5 same_solution_deg: 1 refine_iterations: 20 }
      lens { max_field_angle_deg: 70 outline_step_px: 6 max_round_trip_px: 0.5 }
      module_pose { max_face_reprojection_px: 2 refine_iterations: 30 look_for_faces: true
                    realign_border_px: 4 fit_point_area_px: 5000 }
    }
  )");
  absl::StatusOr<std::unique_ptr<ServerProcess>> server =
      ServerProcess::Start(dir + "/data", 0, {"--config=" + config});
  ASSERT_TRUE(server.ok()) << server.status();
  std::unique_ptr<client::Client> client = ClientOf(**server);
  ASSERT_NE(client, nullptr);
  ASSERT_TRUE(client->RegisterTemplate(Box()).ok());
  const Scene scene = MakeScene(Similarity(0.8, 15.0, 300.0, 250.0));
  absl::StatusOr<IdentifyResult> result =
      client->Identify(client::Frame::Pixels(scene.image), client::IdentifyOptions());
  ASSERT_TRUE(result.ok()) << result.status();
  EXPECT_EQ(result->detections.size(), 1u);
}

// split_frames from the file, and --split-frames over it; the start log says which, and both
// identify.
TEST(ServerConfig, SplitFramesFromTheFileAndTheFlag) {
  const std::string dir = MakeTempDir();
  const std::string config = WriteConfig(dir, "split_frames: false\n");
  const Scene scene = MakeScene(Similarity(0.8, 15.0, 300.0, 250.0));
  const struct {
    const char* flag;
    const char* logged;
  } cases[] = {{"", "one frame per worker"}, {"--split-frames", "frames split over the idle ones"}};
  for (const auto& c : cases) {
    const std::string data = MakeTempDir() + "/data";
    std::vector<std::string> flags = {"--config=" + config, "--log-level=info", "--workers=2"};
    if (*c.flag != '\0') flags.push_back(c.flag);
    absl::StatusOr<std::unique_ptr<ServerProcess>> server = ServerProcess::Start(data, 0, flags);
    ASSERT_TRUE(server.ok()) << server.status();
    std::unique_ptr<client::Client> client = ClientOf(**server);
    ASSERT_NE(client, nullptr);
    ASSERT_TRUE(client->RegisterTemplate(Box()).ok());
    absl::StatusOr<IdentifyResult> result =
        client->Identify(client::Frame::Pixels(scene.image), client::IdentifyOptions());
    ASSERT_TRUE(result.ok()) << result.status();
    EXPECT_EQ(result->detections.size(), 1u) << c.logged;
    (*server)->Stop();
    const std::string log = ReadWhole(ServerProcess::LogPath(data));
    EXPECT_NE(log.find(c.logged), std::string::npos) << log;
  }
}

TEST(ServerConfig, BadFilesStopTheStartNamingTheField) {
  const std::string dir = MakeTempDir();
  const struct {
    const char* text;
    const char* named;
  } cases[] = {
      {"identifier { matching { no_such_option: 1 } }", "no_such_option"},
      {"identifier { matching { max_distance: 999 } }", "identifier.matching"},
      {"identifier { ransac { inlier_threshold_px: -1 } }", "identifier.ransac"},
      {"identifier { frame { pyramid { scale_factor: 0.5 } } }", "identifier.frame.pyramid"},
      {"identifier { refinement { border_px: -1 } }",
       "identifier.refinement: refinement.border_px"},
      {"identifier { second_look { large_module_px: -1 } }", "second_look.large_module_px"},
      {"identifier { pose { refine_iterations: -1 } }", "identifier.pose: pose.refine_iterations"},
      {"identifier { template_views { tilts: 0.5 } }", "identifier.template_views"},
      {"workers: -3", "workers"},
      {"grace_period: \"soon\"", "grace_period"},
      {"preset: \"fastest\"", "preset"},
      {"log_format: \"xml\"", "log format"},
  };
  for (const auto& c : cases) {
    const CliResult run = RunServerBinary({"--config=" + WriteConfig(dir, c.text),
                                           "--data-dir=" + dir + "/data", "--port=0"});
    EXPECT_EQ(run.exit_code, 2) << c.text << "\n" << run.err;
    EXPECT_NE(run.err.find(c.named), std::string::npos) << c.text << "\n" << run.err;
  }
  const CliResult missing = RunServerBinary({"--config=" + dir + "/none.cfg"});
  EXPECT_EQ(missing.exit_code, 2);
  EXPECT_NE(missing.err.find("none.cfg"), std::string::npos) << missing.err;
}

// A flag from a --flagfile, from the environment (--fromenv) or spelled with one dash overrides
// the config file like one on the command line (issue 36 row 8): the file's max_templates 0
// alone stops the start, and the flag's 1 holds one template and refuses a second.
TEST(ServerConfig, FlagsFromAFlagFileTheEnvironmentOrOneDashOverrideTheFile) {
  const std::string dir = MakeTempDir();
  const std::string config = WriteConfig(dir, "max_templates: 0\n");
  const std::string flag_file = dir + "/server.flags";
  std::ofstream(flag_file) << "--max_templates=1\n";
  ASSERT_EQ(setenv("FLAGS_max_templates", "1", 1), 0);
  const std::vector<std::string> ways[] = {
      {"--flagfile=" + flag_file}, {"--fromenv=max_templates"}, {"-max-templates=1"}};
  for (const std::vector<std::string>& way : ways) {
    std::vector<std::string> flags = {"--config=" + config};
    flags.insert(flags.end(), way.begin(), way.end());
    absl::StatusOr<std::unique_ptr<ServerProcess>> server =
        ServerProcess::Start(MakeTempDir() + "/data", 0, flags);
    ASSERT_TRUE(server.ok()) << way[0] << ": " << server.status();
    std::unique_ptr<client::Client> client = ClientOf(**server);
    ASSERT_NE(client, nullptr);
    EXPECT_TRUE(client->RegisterTemplate(Box()).ok()) << way[0];
    client::TemplateSpec second = Box();
    second.id = "box2";
    EXPECT_EQ(client->RegisterTemplate(second).status().code(),
              absl::StatusCode::kResourceExhausted)
        << way[0];
  }
  unsetenv("FLAGS_max_templates");
}

TEST(ServerConfig, HelpListsTheServersFlags) {
  const CliResult help = RunServerBinary({"--help"});
  for (const char* flag : {"--config", "--port", "--data_dir", "--metrics_listen", "--log_format",
                           "--preset", "--workers"}) {
    EXPECT_NE(help.out.find(flag), std::string::npos) << flag << "\n" << help.out << help.err;
  }
}

}  // namespace
}  // namespace iamri::testing
