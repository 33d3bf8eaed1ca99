// Support of the client, store and replica tests: a real iamri-server process on a free loopback
// port, running the real `iamri` binary, a throwaway PostgreSQL cluster, and scenes generated
// from box.png with known homographies.
#ifndef IAMRI_TESTS_CLIENT_TEST_SUPPORT_H_
#define IAMRI_TESTS_CLIENT_TEST_SUPPORT_H_

#include <sys/types.h>

#include <memory>
#include <opencv2/core.hpp>
#include <string>
#include <utility>
#include <vector>

#include "absl/status/status.h"
#include "absl/status/statusor.h"
#include "iamri/client.h"

namespace iamri::testing {

// A photograph of the opencv-doc data folder (IAMRI_DATA_DIR).
std::string DataPath(const std::string& name);

// A fresh folder under the test's temporary directory.
std::string MakeTempDir();

// The whole content of the file at `path` (empty when it cannot be read).
std::string ReadWhole(const std::string& path);

// A TCP port that was free on 127.0.0.1 a moment ago (bound to port 0, then closed).
int PickFreePort();

// An iamri-server child process. Stop() (or the destructor, so also when a test fails) ends it
// with SIGTERM, then SIGKILL if it has not exited within the grace period.
class ServerProcess {
 public:
  // Starts the server on `data_dir` and waits until its health check answers SERVING. With
  // port 0 a free port is picked, and another one when the server cannot bind it (a race with
  // another process); with a given port only that one is tried. `flags` are added to the
  // command line (e.g. --store=...). Errors: the server exited or did not become SERVING in
  // time (the message quotes its log).
  // `health` is how the health check connects (TLS, client certificate); its address is set
  // here.
  static absl::StatusOr<std::unique_ptr<ServerProcess>> Start(
      const std::string& data_dir, int port = 0, const std::vector<std::string>& flags = {},
      client::ClientOptions health = {});
  ~ServerProcess();

  ServerProcess(const ServerProcess&) = delete;
  ServerProcess& operator=(const ServerProcess&) = delete;

  // Ends the process and waits for it; idempotent.
  void Stop();
  // SIGKILL, and waits for it.
  void Kill();
  // Sends `signal` (e.g. SIGHUP) to the running process.
  void Signal(int signal);

  int port() const { return port_; }
  std::string address() const;  // "127.0.0.1:PORT"
  // Its stdout and stderr: the file beside data_dir, DATA_DIR.server.log.
  static std::string LogPath(const std::string& data_dir) { return data_dir + ".server.log"; }

 private:
  ServerProcess(pid_t pid, int port) : pid_(pid), port_(port) {}
  pid_t pid_;
  int port_;
};

// A throwaway PostgreSQL cluster (Debian's postgresql-15): initdb in a fresh folder under /tmp,
// a free loopback port, no Unix socket, user "iamri" trusted. As root (CI) the cluster runs as
// the "postgres" system user through runuser, since PostgreSQL refuses to run as root. The
// destructor stops it and removes its folder.
class PostgresCluster {
 public:
  // Errors quote the log of initdb or pg_ctl.
  static absl::StatusOr<std::unique_ptr<PostgresCluster>> Start();
  ~PostgresCluster();

  PostgresCluster(const PostgresCluster&) = delete;
  PostgresCluster& operator=(const PostgresCluster&) = delete;

  // Stops the cluster (fast shutdown: clients are disconnected) and starts it again on the
  // same port.
  absl::Status Stop();
  absl::Status Resume();

  // Creates database `name`; returns its URI.
  absl::StatusOr<std::string> CreateDatabase(const std::string& name);
  // Runs `sql` in database `name` with psql (beside any server, e.g. to damage a row).
  absl::Status Execute(const std::string& name, const std::string& sql);
  // postgresql://iamri@127.0.0.1:PORT/NAME
  std::string Uri(const std::string& name) const;
  int port() const { return port_; }

 private:
  PostgresCluster(std::string folder, int port) : folder_(std::move(folder)), port_(port) {}
  // Runs a PostgreSQL program of the cluster's user; errors quote its output.
  absl::Status Run(const std::vector<std::string>& argv);

  const std::string folder_;
  const int port_;
  bool running_ = false;
};

struct CliResult {
  int exit_code = -1;  // -1 when the process did not exit normally.
  std::string out;
  std::string err;
};

// Runs the real `iamri` binary with `args` (IAMRI_SERVER, IAMRI_TLS_CA and IAMRI_TOKEN removed
// from its environment unless given in `env`, as NAME=VALUE entries) and collects its output.
CliResult RunCli(const std::vector<std::string>& args, const std::vector<std::string>& env = {});

// Runs the iamri-server binary with `args` until it exits (for start-up errors).
CliResult RunServerBinary(const std::vector<std::string>& args);

// The same in two steps, to signal the process while it runs: pid -1 when it did not start.
struct CliProcess {
  pid_t pid = -1;
  std::string dir;  // Holds its stdout and stderr files; removed by WaitCli().
};
CliProcess StartCli(const std::vector<std::string>& args, const std::vector<std::string>& env = {});
CliResult WaitCli(const CliProcess& process);

// Frame size of the generated scenes, pixels (the product's camera).
inline const cv::Size kSceneSize(848, 800);

// box.png warped by `homography` into a kSceneSize BGR frame on a smooth gray background; an
// empty image when box.png is missing (run scripts/fetch-data.sh).
struct Scene {
  cv::Mat image;
  cv::Matx33d homography;
  std::vector<cv::Point2d> outline;  // The template rectangle mapped into the frame.
  cv::Point2d center;                // Its polygon centroid.
};
Scene MakeScene(const cv::Matx33d& homography);

// A similarity: box.png scaled by `scale`, rotated by `degrees` and moved to (tx, ty).
cv::Matx33d Similarity(double scale, double degrees, double tx, double ty);

// Writes `image` as PNG; fails the test when it cannot.
void WriteImage(const std::string& path, const cv::Mat& image);

}  // namespace iamri::testing

#endif  // IAMRI_TESTS_CLIENT_TEST_SUPPORT_H_
