// Modules through a real iamri-server process on each store (SQLite, and PostgreSQL on a
// throwaway cluster): `iamri module add` registers a module file's faces and the module, the
// module is listed, shown, versioned, kept across a restart and removed; a face's template
// cannot be deleted while its module holds it; the client library sees the same.
#include <gtest/gtest.h>

#include <filesystem>
#include <fstream>
#include <nlohmann/json.hpp>
#include <opencv2/imgcodecs.hpp>
#include <sstream>

#include "absl/strings/match.h"
#include "absl/strings/str_cat.h"
#include "tests/client/test_support.h"

namespace iamri::testing {
namespace {

using json = nlohmann::json;

std::vector<json> JsonLines(const std::string& text) {
  std::vector<json> out;
  std::istringstream in(text);
  for (std::string line; std::getline(in, line);) {
    if (!line.empty()) out.push_back(json::parse(line));
  }
  return out;
}

// One cluster for the program, started by the first PostgreSQL test.
PostgresCluster* Cluster() {
  static PostgresCluster* cluster = [] {
    absl::StatusOr<std::unique_ptr<PostgresCluster>> started = PostgresCluster::Start();
    EXPECT_TRUE(started.ok()) << started.status();
    return started.ok() ? started->release() : nullptr;
  }();
  return cluster;
}

// Stops the cluster when the program ends.
class ClusterEnvironment : public ::testing::Environment {
 public:
  void TearDown() override { delete Cluster(); }
};
const ::testing::Environment* const kEnvironment =
    ::testing::AddGlobalTestEnvironment(new ClusterEnvironment);

class ModulesTest : public ::testing::TestWithParam<std::string> {
 protected:
  void SetUp() override {
    dir_ = MakeTempDir();
    if (GetParam() == "postgresql") {
      ASSERT_NE(Cluster(), nullptr);
      static int databases = 0;
      absl::StatusOr<std::string> uri =
          Cluster()->CreateDatabase(absl::StrCat("modules", databases++));
      ASSERT_TRUE(uri.ok()) << uri.status();
      flags_ = {"--store=" + *uri};
    }
    ASSERT_NO_FATAL_FAILURE(StartServer());
    // The module file of issue 35's interface: two faces, images beside it.
    std::filesystem::create_directories(dir_ + "/crm/faces");
    const cv::Mat box = cv::imread(DataPath("box.png"), cv::IMREAD_GRAYSCALE);
    const cv::Mat scene = cv::imread(DataPath("box_in_scene.png"), cv::IMREAD_GRAYSCALE);
    ASSERT_FALSE(box.empty() || scene.empty()) << "run scripts/fetch-data.sh";
    WriteImage(dir_ + "/crm/faces/front.png", box);
    WriteImage(dir_ + "/crm/faces/top.png", scene(cv::Rect(200, 0, 300, 200)).clone());
    module_file_ = dir_ + "/crm/crm.yaml";
    WriteModuleFile("CRM module 7");
  }
  void TearDown() override {
    if (server_ != nullptr) server_->Stop();
    std::filesystem::remove_all(dir_);
  }

  void StartServer() {
    absl::StatusOr<std::unique_ptr<ServerProcess>> server =
        ServerProcess::Start(dir_ + "/data", 0, flags_);
    ASSERT_TRUE(server.ok()) << server.status();
    server_ = *std::move(server);
  }

  void WriteModuleFile(const std::string& name) {
    std::ofstream(module_file_) << "id: crm-07\n"
                                << "name: " << name << "\n"
                                << "faces:\n"
                                << "  - id: front\n"
                                << "    image: faces/front.png\n"
                                << "    size_mm: [425, 270]\n"
                                << "    rotation: [1, 0, 0, 0, 0, -1, 0, 1, 0]\n"
                                << "    translation_mm: [0, -90, 0]\n"
                                << "  - id: top\n"
                                << "    image: faces/top.png\n"
                                << "    size_mm: [425, 180]\n"
                                << "    rotation: [1, 0, 0, 0, -1, 0, 0, 0, -1]\n"
                                << "    translation_mm: [0, 0, 135]\n";
  }

  // `iamri ARGS... --server ADDRESS`
  CliResult Run(std::vector<std::string> args) {
    args.push_back("--server");
    args.push_back(server_->address());
    return RunCli(args);
  }

  std::string dir_;
  std::vector<std::string> flags_;
  std::string module_file_;
  std::unique_ptr<ServerProcess> server_;
};

TEST_P(ModulesTest, ModuleFileAddedListedShownVersionedKeptAndRemoved) {
  CliResult r = Run({"module", "add", module_file_});
  ASSERT_EQ(r.exit_code, 0) << r.err;
  EXPECT_TRUE(absl::StrContains(r.out, "registered module crm-07 version 1: 2 faces")) << r.out;
  // The faces are templates crm-07.FACE with their sizes.
  r = Run({"template", "list", "--json"});
  ASSERT_EQ(r.exit_code, 0) << r.err;
  std::vector<json> templates = JsonLines(r.out);
  ASSERT_EQ(templates.size(), 2u) << r.out;
  EXPECT_EQ(templates[0]["id"], "crm-07.front");
  EXPECT_EQ(templates[0]["size_mm"], json::array({425, 270}));
  EXPECT_EQ(templates[1]["id"], "crm-07.top");

  r = Run({"module", "list", "--json"});
  ASSERT_EQ(r.exit_code, 0) << r.err;
  std::vector<json> modules = JsonLines(r.out);
  ASSERT_EQ(modules.size(), 1u) << r.out;
  EXPECT_EQ(modules[0]["id"], "crm-07");
  EXPECT_EQ(modules[0]["name"], "CRM module 7");
  EXPECT_EQ(modules[0]["version"], 1);
  ASSERT_EQ(modules[0]["faces"].size(), 2u);
  EXPECT_EQ(modules[0]["faces"][1]["template_id"], "crm-07.top");
  EXPECT_EQ(modules[0]["faces"][1]["translation_mm"], json::array({0, 0, 135}));
  EXPECT_EQ(modules[0]["faces"][0]["rotation"], json::array({1, 0, 0, 0, 0, -1, 0, 1, 0}));

  // The same file again is a retry: nothing changes. Another name needs --overwrite.
  r = Run({"module", "add", module_file_});
  ASSERT_EQ(r.exit_code, 0) << r.err;
  EXPECT_TRUE(absl::StrContains(r.out, "module crm-07 version 1")) << r.out;
  WriteModuleFile("CRM module seven");
  r = Run({"module", "add", module_file_});
  EXPECT_EQ(r.exit_code, 1);
  EXPECT_TRUE(absl::StrContains(r.err, "overwrite")) << r.err;
  r = Run({"module", "add", module_file_, "--overwrite"});
  ASSERT_EQ(r.exit_code, 0) << r.err;
  EXPECT_TRUE(absl::StrContains(r.out, "module crm-07 version 2")) << r.out;

  // Identify against the server: the module, its pose and, with the mount, the guidance.
  const Scene scene = MakeScene(Similarity(0.9, 15.0, 424.0, 400.0));
  WriteImage(dir_ + "/scene.png", scene.image);
  r = Run({"identify", "--camera", "800,800,424,400", "--camera-mount",
           "0,0,1,-1,0,0,0,-1,0,100,0,50", "--json", dir_ + "/scene.png"});
  ASSERT_EQ(r.exit_code, 0) << r.err;
  std::vector<json> frames = JsonLines(r.out);
  ASSERT_EQ(frames.size(), 1u) << r.out;
  ASSERT_EQ(frames[0]["modules"].size(), 1u) << r.out;
  const json& found = frames[0]["modules"][0];
  EXPECT_EQ(found["module_id"], "crm-07");
  EXPECT_EQ(found["faces"], json::array({"front"}));
  EXPECT_TRUE(found.contains("module_pose")) << found;
  ASSERT_TRUE(found.contains("guidance")) << found;
  EXPECT_GT(found["guidance"]["distance_mm"].get<double>(), 100.0);
  // The same camera and mount from a camera file: the same answer.
  const json guidance = found["guidance"];
  std::ofstream(dir_ + "/camera.yaml")
      << "image_width: 848\nimage_height: 800\ncamera_matrix:\n  data: [800, 0, 424, 0, 800, "
         "400, 0, 0, 1]\ndistortion_model: plumb_bob\ndistortion_coefficients:\n  data: []\n"
         "camera_mount:\n  rotation: [0, 0, 1, -1, 0, 0, 0, -1, 0]\n  translation_mm: [100, 0, "
         "50]\n";
  r = Run({"identify", "--camera-file", dir_ + "/camera.yaml", "--json", dir_ + "/scene.png"});
  ASSERT_EQ(r.exit_code, 0) << r.err;
  frames = JsonLines(r.out);
  ASSERT_EQ(frames.size(), 1u) << r.out;
  ASSERT_EQ(frames[0]["modules"].size(), 1u) << r.out;
  EXPECT_EQ(frames[0]["modules"][0]["guidance"], guidance) << r.out;
  r = Run({"identify", "--camera-mount", "1,0,0", dir_ + "/scene.png"});
  EXPECT_EQ(r.exit_code, 2);
  EXPECT_TRUE(absl::StrContains(r.err, "--camera-mount")) << r.err;

  // A face's template stays while the module has it.
  r = Run({"template", "rm", "crm-07.top"});
  EXPECT_EQ(r.exit_code, 1);
  EXPECT_TRUE(absl::StrContains(r.err, "face of module \"crm-07\"")) << r.err;

  // Kept across a restart.
  server_->Stop();
  ASSERT_NO_FATAL_FAILURE(StartServer());
  r = Run({"module", "show", "crm-07", "--json"});
  ASSERT_EQ(r.exit_code, 0) << r.err;
  modules = JsonLines(r.out);
  ASSERT_EQ(modules.size(), 1u);
  EXPECT_EQ(modules[0]["version"], 2);
  EXPECT_EQ(modules[0]["name"], "CRM module seven");
  r = Run({"module", "show", "crm-07"});
  ASSERT_EQ(r.exit_code, 0) << r.err;
  EXPECT_TRUE(absl::StrContains(r.out, "top (template crm-07.top)")) << r.out;

  // The library sees the same module.
  client::ClientOptions options;
  options.address = server_->address();
  absl::StatusOr<std::unique_ptr<client::Client>> client = client::Client::Connect(options);
  ASSERT_TRUE(client.ok()) << client.status();
  absl::StatusOr<std::vector<Module>> listed = (*client)->ListModules();
  ASSERT_TRUE(listed.ok()) << listed.status();
  ASSERT_EQ(listed->size(), 1u);
  EXPECT_EQ(listed->front().faces[0].placement.translation_mm, cv::Vec3d(0, -90, 0));
  EXPECT_EQ((*client)->GetModule("crm-08").status().code(), absl::StatusCode::kNotFound);

  // rm removes the module and the templates add registered.
  r = Run({"module", "rm", "crm-07"});
  ASSERT_EQ(r.exit_code, 0) << r.err;
  r = Run({"module", "list"});
  EXPECT_TRUE(absl::StrContains(r.out, "no modules registered")) << r.out;
  r = Run({"template", "list"});
  EXPECT_TRUE(absl::StrContains(r.out, "no templates registered")) << r.out;
  r = Run({"module", "rm", "crm-07"});
  EXPECT_EQ(r.exit_code, 1);
  EXPECT_TRUE(absl::StrContains(r.err, "no module with id \"crm-07\"")) << r.err;
}

TEST_P(ModulesTest, MalformedModuleFileIsRefusedWithItsLineAndRegistersNothing) {
  std::ofstream(module_file_, std::ios::app) << "    colour: red\n";
  CliResult r = Run({"module", "add", module_file_});
  EXPECT_EQ(r.exit_code, 1);
  EXPECT_TRUE(absl::StrContains(r.err, module_file_ + ":")) << r.err;
  r = Run({"template", "list"});
  EXPECT_TRUE(absl::StrContains(r.out, "no templates registered")) << r.out;
}

INSTANTIATE_TEST_SUITE_P(Stores, ModulesTest, ::testing::Values("sqlite", "postgresql"),
                         [](const ::testing::TestParamInfo<std::string>& info) {
                           return info.param;
                         });

}  // namespace
}  // namespace iamri::testing
