// The server's log lines and its metrics endpoint, through a real in-process server: what a
// hostile client can do to them (issue 10) and what an operator reads from them (issue 13).
#include <arpa/inet.h>
#include <fcntl.h>
#include <gtest/gtest.h>
#include <netinet/in.h>
#include <sys/socket.h>
#include <unistd.h>

#include <nlohmann/json.hpp>
#include <string>
#include <vector>

#include "absl/strings/match.h"
#include "absl/strings/str_split.h"
#include "server/api/grpc_services.h"
#include "server/observability/log.h"
#include "tests/server/test_util.h"

namespace iamri::server::testing {
namespace {

// The log lines written while `calls` runs (stderr of this process).
std::vector<std::string> LogLinesOf(const std::function<void()>& calls) {
  ::testing::internal::CaptureStderr();
  calls();
  const std::string text = ::testing::internal::GetCapturedStderr();
  return absl::StrSplit(text, '\n', absl::SkipEmpty());
}

grpc::Status GetTemplate(const Running& running, const std::string& id,
                         std::string* request_id = nullptr) {
  v1::GetTemplateRequest request;
  request.set_id(id);
  v1::TemplateInfo response;
  grpc::ClientContext context;
  const grpc::Status status = running.templates->GetTemplate(&context, request, &response);
  if (request_id != nullptr) {
    for (const auto* metadata :
         {&context.GetServerInitialMetadata(), &context.GetServerTrailingMetadata()}) {
      auto it = metadata->find(kRequestIdKey);
      if (it != metadata->end()) *request_id = std::string(it->second.data(), it->second.size());
    }
  }
  return status;
}

class ObservabilityTest : public ::testing::Test {
 protected:
  void TearDown() override {
    SetLogFormat(LogFormat::kText);
    SetLogLevel(LogLevel::kInfo);
  }
  const std::string dir_ = MakeTempDir("observability");
};

// Issue 10: "a template id holding a newline and a fake log line: the forged line appears in
// the server log as its own entry (ids are logged unescaped, ANSI escapes too)".
TEST_F(ObservabilityTest, AnIdCannotForgeALogLineOrColourTheTerminal) {
  Running running = StartServer(TestOptions(dir_));
  ASSERT_NE(running.server, nullptr);
  const std::string forged = "2026-01-01T00:00:00.000Z ERROR forged entry";
  const std::vector<std::string> lines = LogLinesOf([&] {
    EXPECT_FALSE(GetTemplate(running, "box\n" + forged + "\x1b[31m").ok());
  });
  ASSERT_EQ(lines.size(), 1u) << "one request, one line";
  EXPECT_NE(lines[0].find("GetTemplate"), std::string::npos) << lines[0];
  EXPECT_FALSE(absl::StartsWith(lines[0], forged));
  EXPECT_EQ(lines[0].find('\x1b'), std::string::npos) << "raw ANSI escape in the log";
}

// Issue 10: "GetTemplate with a 15 MiB id; Identify with 200 000 unknown ids: the log grew by
// 15.7 MB and 12.2 MB: ids are logged whole".
TEST_F(ObservabilityTest, HugeIdsAreCutInTheLog) {
  Running running = StartServer(TestOptions(dir_));
  ASSERT_NE(running.server, nullptr);
  const std::vector<std::string> lines = LogLinesOf([&] {
    EXPECT_FALSE(GetTemplate(running, std::string(1 << 20, 'a')).ok());
    v1::IdentifyRequest request;
    *request.mutable_frame() = EncodedImage(LoadGray("box.png"));
    for (int i = 0; i < 20000; ++i) {
      request.mutable_options()->add_template_ids("unknown-" + std::to_string(i));
    }
    v1::IdentifyResponse response;
    grpc::ClientContext context;
    EXPECT_FALSE(running.identification->Identify(&context, request, &response).ok());
  });
  ASSERT_EQ(lines.size(), 2u);
  for (const std::string& line : lines) {
    EXPECT_LT(line.size(), 8 * kMaxLogValueBytes) << line.substr(0, 300);
  }
  EXPECT_NE(lines[0].find("1048576 bytes"), std::string::npos) << "the cut says how long it was";
  EXPECT_NE(lines[1].find("templates=20000"), std::string::npos) << lines[1].substr(0, 300);
}

TEST_F(ObservabilityTest, JsonLinesCarryTheRequestIdOfTheResponse) {
  Running running = StartServer(TestOptions(dir_));
  ASSERT_NE(running.server, nullptr);
  SetLogFormat(LogFormat::kJson);
  std::string request_id;
  const std::vector<std::string> lines = LogLinesOf([&] {
    EXPECT_EQ(GetTemplate(running, "no-such\nid\x01", &request_id).error_code(),
              grpc::StatusCode::INVALID_ARGUMENT);
  });
  ASSERT_EQ(lines.size(), 1u);
  ASSERT_FALSE(request_id.empty()) << "no " << kRequestIdKey << " in the response metadata";
  const nlohmann::json line = nlohmann::json::parse(lines[0]);
  EXPECT_EQ(line.at("request_id"), request_id);
  EXPECT_EQ(line.at("method"), "GetTemplate");
  EXPECT_EQ(line.at("code"), "INVALID_ARGUMENT");
  EXPECT_EQ(line.at("template"), "no-such\nid\x01");  // Whole, in JSON's own escapes.
  EXPECT_TRUE(line.contains("latency_ms"));
  EXPECT_TRUE(line.contains("error"));
}

// A TCP connection to 127.0.0.1:port that sends nothing.
int IdleConnection(int port) {
  const int fd = socket(AF_INET, SOCK_STREAM, 0);
  sockaddr_in address{};
  address.sin_family = AF_INET;
  address.sin_port = htons(static_cast<uint16_t>(port));
  inet_pton(AF_INET, "127.0.0.1", &address.sin_addr);
  EXPECT_EQ(connect(fd, reinterpret_cast<sockaddr*>(&address), sizeof(address)), 0);
  return fd;
}

// True while the server keeps `fd` open (nothing to read, not closed).
bool StillOpen(int fd) {
  char byte = 0;
  return recv(fd, &byte, 1, MSG_DONTWAIT) < 0 && (errno == EAGAIN || errno == EWOULDBLOCK);
}

// Issue 10: "the metrics endpoint: one connection at a time; a slow client holds it; served on
// the gRPC listen address".
TEST_F(ObservabilityTest, MetricsHaveTheirOwnAddressAndASlowClientHoldsNothing) {
  Server::Options options = TestOptions(dir_);
  options.listen = "127.0.0.2";  // gRPC elsewhere; metrics on the default 127.0.0.1.
  Running running = StartServer(options);
  ASSERT_NE(running.server, nullptr);
  EXPECT_EQ(options.metrics_listen, "127.0.0.1");
  const int port = running.server->metrics_port();
  const int idle = IdleConnection(port);
  const int partial = IdleConnection(port);
  ASSERT_GT(send(partial, "GET /met", 8, 0), 0);
  // Answered while the two slow clients are connected, and they are still connected after.
  EXPECT_NE(HttpGet(port, "/metrics").find("200 OK"), std::string::npos);
  EXPECT_TRUE(StillOpen(idle));
  EXPECT_TRUE(StillOpen(partial));
  // The request timeout drops a client that never completes its request (blocking read: the
  // server closes the connection, recv returns 0 or an error, never data).
  char byte = 0;
  EXPECT_LE(recv(idle, &byte, 1, 0), 0);
  close(idle);
  close(partial);
}

}  // namespace
}  // namespace iamri::server::testing
