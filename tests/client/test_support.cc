#include "tests/client/test_support.h"

#include <arpa/inet.h>
#include <fcntl.h>
#include <gtest/gtest.h>
#include <netinet/in.h>
#include <pwd.h>
#include <signal.h>
#include <spawn.h>
#include <sys/socket.h>
#include <sys/wait.h>
#include <unistd.h>

#include <chrono>
#include <cmath>
#include <cstdlib>
#include <filesystem>
#include <fstream>
#include <opencv2/imgcodecs.hpp>
#include <opencv2/imgproc.hpp>
#include <sstream>
#include <thread>

#include "absl/strings/match.h"
#include "absl/strings/str_cat.h"
#include "absl/strings/str_join.h"
#include "iamri/client.h"

extern char** environ;

namespace iamri::testing {
namespace {

using Clock = std::chrono::steady_clock;

// How long a starting server may take to answer SERVING (it loads and prepares its templates).
constexpr std::chrono::seconds kStartTimeout(60);
// Pause between two health checks of a starting server.
constexpr std::chrono::milliseconds kHealthPoll(100);
// Deadline of one health check while waiting.
constexpr absl::Duration kHealthDeadline = absl::Seconds(2);
// Servers started on a picked port before giving up (another process may take the port).
constexpr int kStartAttempts = 5;
// Time a stopped server gets between SIGTERM and SIGKILL (it drains in-flight calls).
constexpr std::chrono::seconds kStopGrace(15);
constexpr std::chrono::milliseconds kExitPoll(20);
// Gray level of the scenes' background, and the amplitude of its gentle shading.
constexpr double kBackgroundGray = 110.0;
constexpr double kBackgroundShading = 30.0;

// Spawns `argv` with stdout and stderr to the given files; -1 on failure.
pid_t Spawn(const std::vector<std::string>& argv, const std::vector<std::string>& env,
            const std::string& out_path, const std::string& err_path) {
  posix_spawn_file_actions_t actions;
  posix_spawn_file_actions_init(&actions);
  posix_spawn_file_actions_addopen(&actions, STDIN_FILENO, "/dev/null", O_RDONLY, 0);
  posix_spawn_file_actions_addopen(&actions, STDOUT_FILENO, out_path.c_str(),
                                   O_WRONLY | O_CREAT | O_TRUNC, 0644);
  posix_spawn_file_actions_addopen(&actions, STDERR_FILENO, err_path.c_str(),
                                   O_WRONLY | O_CREAT | O_TRUNC, 0644);
  std::vector<char*> args;
  for (const std::string& a : argv) args.push_back(const_cast<char*>(a.c_str()));
  args.push_back(nullptr);
  std::vector<char*> envp;
  for (const std::string& e : env) envp.push_back(const_cast<char*>(e.c_str()));
  envp.push_back(nullptr);
  pid_t pid = -1;
  const int failed =
      posix_spawn(&pid, argv[0].c_str(), &actions, nullptr, args.data(), envp.data());
  posix_spawn_file_actions_destroy(&actions);
  return failed == 0 ? pid : -1;
}

// This process's environment without IAMRI_SERVER, plus `extra`.
std::vector<std::string> ChildEnvironment(const std::vector<std::string>& extra) {
  std::vector<std::string> env;
  for (char** e = environ; *e != nullptr; ++e) {
    if (!absl::StartsWith(*e, "IAMRI_SERVER=") && !absl::StartsWith(*e, "IAMRI_TLS_CA=") &&
        !absl::StartsWith(*e, "IAMRI_TOKEN=")) {
      env.push_back(*e);
    }
  }
  env.insert(env.end(), extra.begin(), extra.end());
  return env;
}

// True (and the status in *status) once `pid` has exited.
bool Exited(pid_t pid, int* status) { return waitpid(pid, status, WNOHANG) == pid; }

}  // namespace

std::string ReadWhole(const std::string& path) {
  std::ifstream in(path, std::ios::binary);
  std::ostringstream text;
  text << in.rdbuf();
  return text.str();
}

std::string DataPath(const std::string& name) {
  return (std::filesystem::path(IAMRI_DATA_DIR) / name).string();
}

std::string MakeTempDir() {
  std::string pattern =
      (std::filesystem::path(::testing::TempDir()) / "iamri-client-XXXXXX").string();
  const char* made = mkdtemp(pattern.data());
  EXPECT_NE(made, nullptr) << "mkdtemp " << pattern;
  return pattern;
}

int PickFreePort() {
  const int fd = socket(AF_INET, SOCK_STREAM, 0);
  sockaddr_in address = {};
  address.sin_family = AF_INET;
  address.sin_addr.s_addr = htonl(INADDR_LOOPBACK);
  address.sin_port = 0;
  socklen_t length = sizeof(address);
  int port = 0;
  if (bind(fd, reinterpret_cast<sockaddr*>(&address), sizeof(address)) == 0 &&
      getsockname(fd, reinterpret_cast<sockaddr*>(&address), &length) == 0) {
    port = ntohs(address.sin_port);
  }
  close(fd);
  return port;
}

absl::StatusOr<std::unique_ptr<ServerProcess>> ServerProcess::Start(
    const std::string& data_dir, int port, const std::vector<std::string>& flags,
    client::ClientOptions health_options) {
  const std::string log_path = LogPath(data_dir);
  std::string last_log;
  const int attempts = port == 0 ? kStartAttempts : 1;
  for (int attempt = 0; attempt < attempts; ++attempt) {
    const int chosen = port == 0 ? PickFreePort() : port;
    std::vector<std::string> argv = {IAMRI_SERVER_BINARY,         "--listen=127.0.0.1",
                                     absl::StrCat("--port=", chosen), "--data-dir=" + data_dir,
                                     "--metrics-port=-1",         "--log-level=warning"};
    argv.insert(argv.end(), flags.begin(), flags.end());
    const pid_t pid = Spawn(argv, ChildEnvironment({}), log_path, log_path);
    if (pid < 0) return absl::InternalError(absl::StrCat("cannot start ", IAMRI_SERVER_BINARY));
    auto server = std::unique_ptr<ServerProcess>(new ServerProcess(pid, chosen));
    client::ClientOptions options = health_options;
    options.address = server->address();
    options.deadline = kHealthDeadline;
    options.max_attempts = 1;
    absl::StatusOr<std::unique_ptr<client::Client>> health = client::Client::Connect(options);
    if (!health.ok()) return health.status();
    const Clock::time_point give_up = Clock::now() + kStartTimeout;
    int status = 0;
    while (Clock::now() < give_up) {
      if (Exited(pid, &status)) {
        server->pid_ = -1;  // Reaped already: it could not start (port taken, bad store).
        break;
      }
      absl::StatusOr<client::ServingStatus> serving = (*health)->Health();
      if (serving.ok() && *serving == client::ServingStatus::kServing) return server;
      std::this_thread::sleep_for(kHealthPoll);
    }
    server->Stop();
    last_log = ReadWhole(log_path);
  }
  return absl::UnavailableError(
      absl::StrCat("iamri-server did not become SERVING; its log:\n", last_log));
}

ServerProcess::~ServerProcess() { Stop(); }

void ServerProcess::Signal(int signal) {
  if (pid_ > 0) kill(pid_, signal);
}

void ServerProcess::Stop() {
  if (pid_ < 0) return;
  int status = 0;
  if (!Exited(pid_, &status)) {
    kill(pid_, SIGTERM);
    const Clock::time_point give_up = Clock::now() + kStopGrace;
    while (!Exited(pid_, &status)) {
      if (Clock::now() >= give_up) {
        kill(pid_, SIGKILL);
        waitpid(pid_, &status, 0);
        break;
      }
      std::this_thread::sleep_for(kExitPoll);
    }
  }
  pid_ = -1;
}

void ServerProcess::Kill() {
  if (pid_ < 0) return;
  kill(pid_, SIGKILL);
  int status = 0;
  waitpid(pid_, &status, 0);
  pid_ = -1;
}

std::string ServerProcess::address() const { return absl::StrCat("127.0.0.1:", port_); }

absl::StatusOr<std::unique_ptr<PostgresCluster>> PostgresCluster::Start() {
  std::string pattern = "/tmp/iamri-pg-XXXXXX";  // Short: PostgreSQL limits path lengths.
  if (mkdtemp(pattern.data()) == nullptr) return absl::InternalError("mkdtemp " + pattern);
  if (getuid() == 0) {
    const passwd* postgres = getpwnam("postgres");
    if (postgres == nullptr || chown(pattern.c_str(), postgres->pw_uid, postgres->pw_gid) != 0) {
      return absl::FailedPreconditionError(
          "running as root, the cluster needs the postgres user (Debian's postgresql-15)");
    }
  }
  std::unique_ptr<PostgresCluster> cluster(new PostgresCluster(pattern, PickFreePort()));
  const std::string data = cluster->folder_ + "/data";
  if (absl::Status status = cluster->Run({IAMRI_PG_BIN_DIR "/initdb", "-D", data, "-U", "iamri",
                                          "--auth=trust", "--no-sync", "--no-instructions"});
      !status.ok()) {
    return status;
  }
  if (absl::Status status = cluster->Resume(); !status.ok()) return status;
  return cluster;
}

PostgresCluster::~PostgresCluster() {
  if (running_) {
    Run({IAMRI_PG_BIN_DIR "/pg_ctl", "-D", folder_ + "/data", "-m", "immediate", "-w", "stop"})
        .IgnoreError();
  }
  std::error_code ignored;
  std::filesystem::remove_all(folder_, ignored);
  std::filesystem::remove(folder_ + ".log", ignored);
}

absl::Status PostgresCluster::Run(const std::vector<std::string>& argv) {
  std::vector<std::string> command;
  if (getuid() == 0) command = {"/usr/sbin/runuser", "-u", "postgres", "--"};
  command.insert(command.end(), argv.begin(), argv.end());
  const std::string log = folder_ + ".log";
  const pid_t pid = Spawn(command, ChildEnvironment({}), log, log);
  int status = 0;
  if (pid < 0 || waitpid(pid, &status, 0) != pid || !WIFEXITED(status) ||
      WEXITSTATUS(status) != 0) {
    return absl::InternalError(
        absl::StrCat(absl::StrJoin(command, " "), " failed:\n", ReadWhole(log)));
  }
  return absl::OkStatus();
}

absl::Status PostgresCluster::Stop() {
  absl::Status status =
      Run({IAMRI_PG_BIN_DIR "/pg_ctl", "-D", folder_ + "/data", "-m", "fast", "-w", "stop"});
  if (status.ok()) running_ = false;
  return status;
}

absl::Status PostgresCluster::Resume() {
  // fsync off: only an operating-system crash would lose data, which no test makes.
  const std::string options = absl::StrCat(
      "-p ", port_, " -c listen_addresses=127.0.0.1 -c unix_socket_directories='' -c fsync=off");
  absl::Status status = Run({IAMRI_PG_BIN_DIR "/pg_ctl", "-D", folder_ + "/data", "-l",
                             folder_ + "/server.log", "-o", options, "-w", "-t", "60", "start"});
  if (status.ok()) running_ = true;
  return status;
}

absl::StatusOr<std::string> PostgresCluster::CreateDatabase(const std::string& name) {
  absl::Status status = Run({IAMRI_PG_BIN_DIR "/createdb", "-h", "127.0.0.1", "-p",
                             absl::StrCat(port_), "-U", "iamri", name});
  if (!status.ok()) return status;
  return Uri(name);
}

absl::Status PostgresCluster::Execute(const std::string& name, const std::string& sql) {
  return Run({IAMRI_PG_BIN_DIR "/psql", "-X", "-q", "-v", "ON_ERROR_STOP=1", "-h", "127.0.0.1",
              "-p", absl::StrCat(port_), "-U", "iamri", "-d", name, "-c", sql});
}

std::string PostgresCluster::Uri(const std::string& name) const {
  return absl::StrCat("postgresql://iamri@127.0.0.1:", port_, "/", name);
}

namespace {

CliProcess StartProgram(const char* binary, const std::vector<std::string>& args,
                        const std::vector<std::string>& env) {
  CliProcess process;
  process.dir = MakeTempDir();
  std::vector<std::string> argv = {binary};
  argv.insert(argv.end(), args.begin(), args.end());
  process.pid =
      Spawn(argv, ChildEnvironment(env), process.dir + "/stdout", process.dir + "/stderr");
  EXPECT_GT(process.pid, 0) << "cannot start " << binary;
  return process;
}

}  // namespace

CliResult RunServerBinary(const std::vector<std::string>& args) {
  return WaitCli(StartProgram(IAMRI_SERVER_BINARY, args, {}));
}

CliProcess StartCli(const std::vector<std::string>& args, const std::vector<std::string>& env) {
  return StartProgram(IAMRI_CLI_BINARY, args, env);
}

CliResult WaitCli(const CliProcess& process) {
  CliResult result;
  if (process.pid > 0) {
    int status = 0;
    waitpid(process.pid, &status, 0);
    if (WIFEXITED(status)) result.exit_code = WEXITSTATUS(status);
    result.out = ReadWhole(process.dir + "/stdout");
    result.err = ReadWhole(process.dir + "/stderr");
  }
  std::filesystem::remove_all(process.dir);
  return result;
}

CliResult RunCli(const std::vector<std::string>& args, const std::vector<std::string>& env) {
  return WaitCli(StartCli(args, env));
}

Scene MakeScene(const cv::Matx33d& homography) {
  const cv::Mat box = cv::imread(DataPath("box.png"), cv::IMREAD_COLOR);
  Scene scene;
  scene.homography = homography;
  if (box.empty()) return scene;
  cv::Mat background(kSceneSize, CV_8UC3);
  for (int y = 0; y < kSceneSize.height; ++y) {
    const double gray =
        kBackgroundGray + kBackgroundShading * std::sin(CV_PI * y / kSceneSize.height);
    background.row(y).setTo(cv::Scalar::all(gray));
  }
  scene.image = background;
  cv::warpPerspective(box, scene.image, cv::Mat(homography), kSceneSize, cv::INTER_LINEAR,
                      cv::BORDER_TRANSPARENT);
  const std::vector<cv::Point2d> corners = {
      {0, 0}, {double(box.cols), 0}, {double(box.cols), double(box.rows)}, {0, double(box.rows)}};
  cv::perspectiveTransform(corners, scene.outline, cv::Mat(homography));
  // Polygon centroid (shoelace).
  double area2 = 0.0, cx = 0.0, cy = 0.0;
  for (size_t i = 0; i < scene.outline.size(); ++i) {
    const cv::Point2d& a = scene.outline[i];
    const cv::Point2d& b = scene.outline[(i + 1) % scene.outline.size()];
    const double cross = a.x * b.y - b.x * a.y;
    area2 += cross;
    cx += (a.x + b.x) * cross;
    cy += (a.y + b.y) * cross;
  }
  scene.center = {cx / (3.0 * area2), cy / (3.0 * area2)};
  return scene;
}

cv::Matx33d Similarity(double scale, double degrees, double tx, double ty) {
  const double r = degrees * CV_PI / 180.0;
  const double c = scale * std::cos(r), s = scale * std::sin(r);
  return cv::Matx33d(c, -s, tx, s, c, ty, 0, 0, 1);
}

void WriteImage(const std::string& path, const cv::Mat& image) {
  ASSERT_TRUE(cv::imwrite(path, image)) << "cannot write " << path;
}

}  // namespace iamri::testing
