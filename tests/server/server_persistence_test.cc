// Persistence: templates survive a restart with the same identification results, a corrupt or
// unopenable store is a clear startup error, and a server killed with SIGKILL in the middle of
// registrations restarts with a consistent store.
#include <gtest/gtest.h>
#include <signal.h>
#include <spawn.h>
#include <sqlite3.h>
#include <sys/wait.h>
#include <unistd.h>

#include <atomic>
#include <cstdio>
#include <filesystem>
#include <fstream>
#include <map>
#include <regex>
#include <string>
#include <thread>
#include <vector>

#include "server/store/sqlite_template_store.h"
#include "tests/server/test_util.h"

extern char** environ;

namespace iamri::server::testing {
namespace {

const cv::Size kCanvas(848, 800);

v1::IdentifyResponse IdentifyOrDie(Running& running, const v1::Image& frame) {
  v1::IdentifyRequest request;
  *request.mutable_frame() = frame;
  v1::IdentifyResponse response;
  grpc::ClientContext context;
  const grpc::Status status = running.identification->Identify(&context, request, &response);
  EXPECT_TRUE(status.ok()) << status.error_message();
  return response;
}

std::vector<v1::TemplateInfo> ListAll(Running& running) {
  grpc::ClientContext context;
  v1::ListTemplatesRequest request;
  v1::ListTemplatesResponse response;
  EXPECT_TRUE(running.templates->ListTemplates(&context, request, &response).ok());
  return {response.templates().begin(), response.templates().end()};
}

TEST(PersistenceTest, RestartKeepsTemplatesAndResults) {
  const cv::Mat box = LoadGray("box.png");
  ASSERT_FALSE(box.empty());
  const Server::Options options = TestOptions(MakeTempDir("restart"));
  const SyntheticFrame frame = WarpIntoCanvas(box, kCanvas, 30.0, 0.9, {420.0, 400.0});
  std::vector<v1::TemplateInfo> before;
  v1::IdentifyResponse first;
  {
    Running running = StartServer(options);
    ASSERT_NE(running.server, nullptr);
    ASSERT_TRUE(Register(running.templates.get(), "box", box).ok());
    v1::RegisterTemplateRequest request;
    request.set_id("box-inner");
    // Probe: a name holding a NUL byte read back whole until a restart, then cut at the NUL.
    // NUL is refused (names are text in every store); every other byte comes back as sent.
    request.set_display_name(std::string("inner\0part", 10));
    *request.mutable_image() = RawImage(box);
    {
      v1::RegisterTemplateResponse refused;
      grpc::ClientContext context;
      const grpc::Status status =
          running.templates->RegisterTemplate(&context, request, &refused);
      EXPECT_EQ(status.error_code(), grpc::StatusCode::INVALID_ARGUMENT);
      EXPECT_NE(status.error_message().find("NUL"), std::string::npos) << status.error_message();
    }
    request.set_display_name("inner part \xc3\xa4\t\x01\n\x7f 'quoted' \"end\"");
    *request.mutable_image() = RawImage(box);
    for (auto [x, y] : {std::pair{20.0, 20.0}, {300.0, 25.0}, {290.0, 200.0}, {25.0, 190.0}}) {
      v1::Point* p = request.add_outline();
      p->set_x(x);
      p->set_y(y);
    }
    request.mutable_physical_size()->set_width_mm(150.0);
    request.mutable_physical_size()->set_height_mm(100.0);
    v1::RegisterTemplateResponse response;
    grpc::ClientContext context;
    ASSERT_TRUE(running.templates->RegisterTemplate(&context, request, &response).ok());
    ASSERT_TRUE(Register(running.templates.get(), "box", box, true).ok());  // Version 2.
    before = ListAll(running);
    first = IdentifyOrDie(running, RawImage(frame.image));
    ASSERT_TRUE(running.server->Shutdown().ok());
  }
  Running running = StartServer(options);
  ASSERT_NE(running.server, nullptr);
  const std::vector<v1::TemplateInfo> after = ListAll(running);
  ASSERT_EQ(after.size(), 2u);
  ASSERT_EQ(before.size(), 2u);
  for (size_t i = 0; i < after.size(); ++i) {
    EXPECT_EQ(after[i].SerializeAsString(), before[i].SerializeAsString()) << after[i].id();
  }
  EXPECT_EQ(after[0].version(), 2);
  EXPECT_TRUE(after[1].has_physical_size());
  const v1::IdentifyResponse second = IdentifyOrDie(running, RawImage(frame.image));
  ASSERT_EQ(second.detections_size(), first.detections_size());
  ASSERT_GE(second.detections_size(), 1);
  for (int d = 0; d < second.detections_size(); ++d) {
    EXPECT_EQ(second.detections(d).template_id(), first.detections(d).template_id());
    EXPECT_EQ(second.detections(d).inliers(), first.detections(d).inliers());
    for (int i = 0; i < 9; ++i) {
      EXPECT_DOUBLE_EQ(second.detections(d).homography(i), first.detections(d).homography(i));
    }
  }
}

TEST(PersistenceTest, CorruptRowIsAStartupErrorNamingFileAndRow) {
  const cv::Mat box = LoadGray("box.png");
  const Server::Options options = TestOptions(MakeTempDir("corrupt"));
  {
    Running running = StartServer(options);
    ASSERT_NE(running.server, nullptr);
    ASSERT_TRUE(Register(running.templates.get(), "box", box).ok());
    ASSERT_TRUE(Register(running.templates.get(), "crm-2", box).ok());
  }
  const std::string path =
      (std::filesystem::path(options.data_dir) / SqliteTemplateStore::kFileName).string();
  sqlite3* db = nullptr;
  ASSERT_EQ(sqlite3_open(path.c_str(), &db), SQLITE_OK);
  ASSERT_EQ(sqlite3_exec(db, "UPDATE templates SET image_png = X'00112233' WHERE id = 'crm-2'",
                         nullptr, nullptr, nullptr),
            SQLITE_OK);
  sqlite3_close(db);
  const absl::StatusOr<std::unique_ptr<Server>> server = Server::Start(options);
  ASSERT_FALSE(server.ok());
  EXPECT_EQ(server.status().code(), absl::StatusCode::kDataLoss);
  EXPECT_NE(server.status().message().find(path), std::string::npos) << server.status();
  EXPECT_NE(server.status().message().find("row 2 (id \"crm-2\")"), std::string::npos)
      << server.status();
}

TEST(PersistenceTest, UnopenableStoreIsAStartupError) {
  const std::string dir = MakeTempDir("unopenable");
  const std::string file = dir + "/not-a-dir";
  std::ofstream(file) << "x";
  absl::StatusOr<std::unique_ptr<Server>> server = Server::Start(TestOptions(file));
  ASSERT_FALSE(server.ok());
  EXPECT_EQ(server.status().code(), absl::StatusCode::kUnavailable);
  EXPECT_NE(server.status().message().find(file), std::string::npos) << server.status();

  const std::string garbage_dir = dir + "/garbage";
  std::filesystem::create_directories(garbage_dir);
  std::ofstream(garbage_dir + "/" + SqliteTemplateStore::kFileName) << std::string(4096, 'g');
  server = Server::Start(TestOptions(garbage_dir));
  ASSERT_FALSE(server.ok());
  EXPECT_EQ(server.status().code(), absl::StatusCode::kDataLoss) << server.status();
  EXPECT_NE(server.status().message().find(SqliteTemplateStore::kFileName), std::string::npos);
}

// The iamri-server binary as a child process; its port is read from its log.
class ChildServer {
 public:
  explicit ChildServer(const std::string& data_dir) {
    int pipe_fds[2];
    EXPECT_EQ(pipe(pipe_fds), 0);
    posix_spawn_file_actions_t actions;
    posix_spawn_file_actions_init(&actions);
    posix_spawn_file_actions_adddup2(&actions, pipe_fds[1], STDERR_FILENO);
    posix_spawn_file_actions_addclose(&actions, pipe_fds[0]);
    const std::string data_flag = "--data-dir=" + data_dir;
    std::vector<std::string> args = {IAMRI_SERVER_BINARY, data_flag,     "--port=0",
                                     "--metrics-port=-1", "--workers=2", "--log-level=info"};
    std::vector<char*> argv;
    for (std::string& a : args) argv.push_back(a.data());
    argv.push_back(nullptr);
    EXPECT_EQ(posix_spawn(&pid_, IAMRI_SERVER_BINARY, &actions, nullptr, argv.data(), environ), 0);
    posix_spawn_file_actions_destroy(&actions);
    close(pipe_fds[1]);
    log_ = fdopen(pipe_fds[0], "r");
    const std::regex listening("listening on 127\\.0\\.0\\.1:([0-9]+)");
    char line[4096];
    while (port_ == 0 && std::fgets(line, sizeof(line), log_) != nullptr) {
      std::cmatch match;
      if (std::regex_search(line, match, listening)) port_ = std::stoi(match[1].str());
    }
    // Keep draining the log so that the child never blocks on a full pipe.
    drain_ = std::thread([f = log_] {
      char buffer[4096];
      while (std::fgets(buffer, sizeof(buffer), f) != nullptr) {
      }
    });
  }

  ~ChildServer() {
    if (pid_ > 0) Kill();
    if (drain_.joinable()) drain_.join();
    if (log_ != nullptr) std::fclose(log_);
  }

  void Kill() {
    kill(pid_, SIGKILL);
    int status = 0;
    waitpid(pid_, &status, 0);
    EXPECT_TRUE(WIFSIGNALED(status));
    pid_ = -1;
  }

  int port() const { return port_; }

 private:
  pid_t pid_ = -1;
  int port_ = 0;
  FILE* log_ = nullptr;
  std::thread drain_;
};

TEST(PersistenceTest, SigkillDuringRegistrationsLeavesAConsistentStore) {
  const cv::Mat box = LoadGray("box.png");
  ASSERT_FALSE(box.empty());
  const std::string dir = MakeTempDir("sigkill");
  constexpr int kWriters = 3;
  constexpr int kIdsPerWriter = 4;
  // Acknowledged registrations before the kill; then the kill lands amid further ones.
  constexpr int kAcksBeforeKill = 12;
  std::map<std::string, int64_t> acked;  // id -> highest acknowledged version
  absl::Mutex mu;
  std::atomic<int> acks{0};
  std::atomic<bool> stop{false};
  std::atomic<int> writing{kWriters};
  {
    ChildServer child(dir);
    ASSERT_GT(child.port(), 0);
    auto channel = Connect("127.0.0.1:" + std::to_string(child.port()));
    std::vector<std::thread> writers;
    for (int w = 0; w < kWriters; ++w) {
      writers.emplace_back([&, w] {
        auto stub = v1::TemplateService::NewStub(channel);
        for (int i = 0; !stop; ++i) {
          const std::string id = "w" + std::to_string(w) + "-" + std::to_string(i % kIdsPerWriter);
          v1::RegisterTemplateResponse response;
          if (!Register(stub.get(), id, box, true, &response).ok()) break;  // Killed.
          absl::MutexLock lock(&mu);
          acked[id] = std::max(acked[id], response.template_info().version());
          ++acks;
        }
        --writing;
      });
    }
    while (acks < kAcksBeforeKill && writing > 0) std::this_thread::yield();
    ASSERT_GE(acks.load(), kAcksBeforeKill) << "registrations failed before the kill";
    child.Kill();
    stop = true;
    for (std::thread& t : writers) t.join();
  }
  // Restart in-process on the same store: every row must load and prepare.
  Running running = StartServer(TestOptions(dir));
  ASSERT_NE(running.server, nullptr);
  std::map<std::string, int64_t> stored;
  for (const v1::TemplateInfo& info : ListAll(running)) {
    stored[info.id()] = info.version();
    EXPECT_GE(info.feature_count(), 20) << info.id();
  }
  absl::MutexLock lock(&mu);
  for (const auto& [id, version] : acked) {
    ASSERT_EQ(stored.count(id), 1u) << id << " was acknowledged but is gone";
    // An acknowledged version is durable; one more may have committed without its answer.
    EXPECT_GE(stored[id], version) << id;
    EXPECT_LE(stored[id], version + 1) << id;
  }
  const SyntheticFrame frame = WarpIntoCanvas(box, kCanvas, 0.0, 1.0, {400.0, 400.0});
  v1::IdentifyRequest request;
  *request.mutable_frame() = RawImage(frame.image);
  request.mutable_options()->add_template_ids(stored.begin()->first);
  v1::IdentifyResponse response;
  grpc::ClientContext context;
  ASSERT_TRUE(running.identification->Identify(&context, request, &response).ok());
  EXPECT_EQ(response.detections_size(), 1);
}

}  // namespace
}  // namespace iamri::server::testing
