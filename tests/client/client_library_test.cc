// The C++ client library against a real iamri-server process: identification, templates,
// streams, and a server restart between two calls that the retry on UNAVAILABLE bridges.
#include <gtest/gtest.h>

#include <cmath>
#include <filesystem>
#include <fstream>
#include <opencv2/imgcodecs.hpp>
#include <opencv2/imgproc.hpp>
#include <sstream>
#include <thread>

#include "absl/strings/match.h"
#include "absl/strings/str_cat.h"
#include "iamri/client.h"
#include "tests/client/test_support.h"

namespace iamri::testing {
namespace {

constexpr double kCenterTolerancePx = 2.5;  // As the core's end-to-end tests.
constexpr int kStreamFrames = 4;

std::string FileBytes(const std::string& path) {
  std::ifstream in(path, std::ios::binary);
  std::ostringstream bytes;
  bytes << in.rdbuf();
  return bytes.str();
}

std::unique_ptr<client::Client> Connect(const client::ClientOptions& options) {
  absl::StatusOr<std::unique_ptr<client::Client>> c = client::Client::Connect(options);
  EXPECT_TRUE(c.ok()) << c.status();
  return c.ok() ? *std::move(c) : nullptr;
}

client::TemplateSpec BoxSpec() {
  client::TemplateSpec spec;
  spec.id = "box";
  spec.display_name = "Cardboard box";
  spec.image = client::Frame::Encoded(FileBytes(DataPath("box.png")));
  spec.physical_size = PhysicalSize{120.0, 80.0};
  return spec;
}

void ExpectFound(const absl::StatusOr<IdentifyResult>& result, const Scene& scene) {
  ASSERT_TRUE(result.ok()) << result.status();
  ASSERT_EQ(result->detections.size(), 1u);
  const Detection& d = result->detections[0];
  EXPECT_EQ(d.template_id, "box");
  EXPECT_LT(std::hypot(d.center.x - scene.center.x, d.center.y - scene.center.y),
            kCenterTolerancePx);
  EXPECT_EQ(d.outline.size(), 4u);
  EXPECT_GT(d.inliers, 0);
  EXPECT_GT(result->timings.total_ms, 0.0);
}

TEST(ClientOptions, RejectsValuesOutOfRange) {
  client::ClientOptions options;
  EXPECT_TRUE(options.Validate().ok());
  options.max_attempts = 0;
  EXPECT_EQ(options.Validate().code(), absl::StatusCode::kInvalidArgument);
  options.max_attempts = 6;  // Beyond gRPC's bound on retryPolicy.maxAttempts.
  EXPECT_EQ(options.Validate().code(), absl::StatusCode::kInvalidArgument);
  options = {};
  options.initial_backoff = absl::ZeroDuration();  // gRPC's retryPolicy needs it positive.
  EXPECT_EQ(options.Validate().code(), absl::StatusCode::kInvalidArgument);
  options = {};
  options.deadline = absl::ZeroDuration();
  EXPECT_EQ(client::Client::Connect(options).status().code(), absl::StatusCode::kInvalidArgument);
  options = {};
  options.max_backoff = absl::Milliseconds(1);
  EXPECT_EQ(options.Validate().code(), absl::StatusCode::kInvalidArgument);
  options = {};
  options.address.clear();
  EXPECT_EQ(options.Validate().code(), absl::StatusCode::kInvalidArgument);
}

TEST(ClientLibrary, UnreachableServerIsUnavailableNamingTheAddress) {
  client::ClientOptions options;
  options.address = "127.0.0.1:" + std::to_string(PickFreePort());
  options.max_attempts = 2;
  std::unique_ptr<client::Client> c = Connect(options);
  ASSERT_NE(c, nullptr);
  const absl::StatusOr<client::ServingStatus> health = c->Health();
  EXPECT_EQ(health.status().code(), absl::StatusCode::kUnavailable);
  EXPECT_TRUE(absl::StrContains(health.status().message(), options.address)) << health.status();
  EXPECT_FALSE(absl::StrContains(health.status().message(), "ipv4:")) << health.status();
}

TEST(ClientLibrary, RefusesFramesOfOtherPixelTypes) {
  client::ClientOptions options;
  options.address = "127.0.0.1:" + std::to_string(PickFreePort());
  std::unique_ptr<client::Client> c = Connect(options);
  ASSERT_NE(c, nullptr);
  const cv::Mat floats(8, 8, CV_32F, cv::Scalar(0.5));
  EXPECT_EQ(c->Identify(client::Frame::Pixels(floats), {}).status().code(),
            absl::StatusCode::kInvalidArgument);
  EXPECT_EQ(c->Identify(client::Frame::Pixels(cv::Mat()), {}).status().code(),
            absl::StatusCode::kInvalidArgument);
}

TEST(ClientLibrary, AddressListsNeedHostAndPortAndResolvableNames) {
  client::ClientOptions options;
  options.address = "127.0.0.1:50051,no-port";
  EXPECT_EQ(client::Client::Connect(options).status().code(), absl::StatusCode::kInvalidArgument);
  options.address = "127.0.0.1:50051,no-such-host.invalid:50051";
  const absl::Status unresolved = client::Client::Connect(options).status();
  EXPECT_EQ(unresolved.code(), absl::StatusCode::kUnavailable);
  EXPECT_TRUE(absl::StrContains(unresolved.message(), "no-such-host.invalid")) << unresolved;
}

TEST(ClientLibrary, AnAddressListReachesTheReplicaThatIsUp) {
  const std::string dir = MakeTempDir();
  absl::StatusOr<std::unique_ptr<ServerProcess>> server = ServerProcess::Start(dir + "/data");
  ASSERT_TRUE(server.ok()) << server.status();
  // A dead address first, a name second: calls are balanced over both and land on the live one.
  client::ClientOptions options;
  options.address =
      absl::StrCat("127.0.0.1:", PickFreePort(), ", localhost:", (*server)->port());
  std::unique_ptr<client::Client> c = Connect(options);
  ASSERT_NE(c, nullptr);
  for (int i = 0; i < 4; ++i) {
    absl::StatusOr<client::ServingStatus> health = c->Health();
    ASSERT_TRUE(health.ok()) << health.status();
    EXPECT_EQ(*health, client::ServingStatus::kServing);
  }
  // The command line takes the same list from IAMRI_SERVER.
  const CliResult cli = RunCli({"health"}, {"IAMRI_SERVER=" + options.address});
  EXPECT_EQ(cli.exit_code, 0) << cli.err;
  std::filesystem::remove_all(dir);
}

class ClientAgainstServer : public ::testing::Test {
 protected:
  void SetUp() override {
    dir_ = MakeTempDir();
    absl::StatusOr<std::unique_ptr<ServerProcess>> server = ServerProcess::Start(data_dir());
    ASSERT_TRUE(server.ok()) << server.status();
    server_ = *std::move(server);
    client::ClientOptions options;
    options.address = server_->address();
    client_ = Connect(options);
    ASSERT_NE(client_, nullptr);
  }
  void TearDown() override {
    client_.reset();
    if (server_ != nullptr) server_->Stop();
    std::filesystem::remove_all(dir_);
  }
  std::string data_dir() const { return dir_ + "/data"; }

  std::string dir_;
  std::unique_ptr<ServerProcess> server_;
  std::unique_ptr<client::Client> client_;
};

TEST_F(ClientAgainstServer, TemplatesAndIdentification) {
  absl::StatusOr<TemplateInfo> added = client_->RegisterTemplate(BoxSpec());
  ASSERT_TRUE(added.ok()) << added.status();
  EXPECT_EQ(added->version, 1);
  EXPECT_EQ(added->image_size, cv::Size(324, 223));
  // The same registration again (a retry) is answered with the template held; other content
  // under the same id is refused.
  absl::StatusOr<TemplateInfo> again = client_->RegisterTemplate(BoxSpec());
  ASSERT_TRUE(again.ok()) << again.status();
  EXPECT_EQ(again->version, 1);
  client::TemplateSpec renamed = BoxSpec();
  renamed.display_name = "Another box";
  EXPECT_EQ(client_->RegisterTemplate(renamed).status().code(), absl::StatusCode::kAlreadyExists);

  absl::StatusOr<std::vector<TemplateInfo>> all = client_->ListTemplates();
  ASSERT_TRUE(all.ok()) << all.status();
  ASSERT_EQ(all->size(), 1u);
  EXPECT_EQ((*all)[0].display_name, "Cardboard box");
  ASSERT_TRUE((*all)[0].physical_size.has_value());
  EXPECT_DOUBLE_EQ((*all)[0].physical_size->width_mm, 120.0);

  const Scene scene = MakeScene(Similarity(0.8, 15.0, 300.0, 250.0));
  client::IdentifyOptions look_for;
  look_for.template_ids = {"box"};
  look_for.include_inlier_pairs = true;
  // Raw pixels (gray and BGR) and encoded bytes give the same module.
  ExpectFound(client_->Identify(client::Frame::Pixels(scene.image), look_for), scene);
  cv::Mat gray;
  cv::cvtColor(scene.image, gray, cv::COLOR_BGR2GRAY);
  ExpectFound(client_->Identify(client::Frame::Pixels(gray), look_for), scene);
  std::vector<uchar> png;
  cv::imencode(".png", scene.image, png);
  const absl::StatusOr<IdentifyResult> encoded =
      client_->Identify(client::Frame::Encoded(std::string(png.begin(), png.end())), look_for);
  ExpectFound(encoded, scene);
  ASSERT_TRUE(encoded.ok());
  EXPECT_FALSE(encoded->detections[0].inlier_pairs.empty());

  look_for.template_ids = {"nope"};
  const absl::StatusOr<IdentifyResult> unknown =
      client_->Identify(client::Frame::Pixels(scene.image), look_for);
  EXPECT_EQ(unknown.status().code(), absl::StatusCode::kNotFound);
  EXPECT_TRUE(absl::StrContains(unknown.status().message(), "nope")) << unknown.status();

  EXPECT_TRUE(client_->DeleteTemplate("box").ok());
  EXPECT_EQ(client_->GetTemplate("box").status().code(), absl::StatusCode::kNotFound);
}

TEST_F(ClientAgainstServer, StreamAnswersEveryFrameInOrder) {
  ASSERT_TRUE(client_->RegisterTemplate(BoxSpec()).ok());
  absl::StatusOr<std::unique_ptr<client::Stream>> stream = client_->OpenStream({});
  ASSERT_TRUE(stream.ok()) << stream.status();
  std::vector<Scene> scenes;
  for (int i = 0; i < kStreamFrames; ++i) {
    scenes.push_back(MakeScene(Similarity(0.8, 5.0 * i, 250.0 + 20.0 * i, 300.0)));
    const uint64_t id = 100 + i;
    ASSERT_TRUE((*stream)->Write(id, client::Frame::Pixels(scenes.back().image), {}).ok());
  }
  // A frame that is not an image: answered with an error, and the stream goes on.
  ASSERT_TRUE((*stream)->Write(200, client::Frame::Encoded("not an image"), {}).ok());
  ASSERT_TRUE((*stream)->WritesDone().ok());
  for (int i = 0; i < kStreamFrames; ++i) {
    std::optional<client::FrameOutcome> outcome = (*stream)->Read();
    ASSERT_TRUE(outcome.has_value());
    EXPECT_EQ(outcome->frame_id, static_cast<uint64_t>(100 + i));
    EXPECT_FALSE(outcome->skipped);
    ExpectFound(outcome->status.ok() ? absl::StatusOr<IdentifyResult>(outcome->result)
                                     : absl::StatusOr<IdentifyResult>(outcome->status),
                scenes[i]);
  }
  std::optional<client::FrameOutcome> bad = (*stream)->Read();
  ASSERT_TRUE(bad.has_value());
  EXPECT_EQ(bad->frame_id, 200u);
  EXPECT_EQ(bad->status.code(), absl::StatusCode::kInvalidArgument);
  EXPECT_FALSE((*stream)->Read().has_value());
  EXPECT_TRUE((*stream)->Finish().ok());
}

// Tracking in the stream (core/tracker.h) through the real server: one track id while the
// module stays in view, every frame after the first found by its track; none without tracking.
TEST_F(ClientAgainstServer, StreamFollowsTheModuleUnderOneTrackId) {
  ASSERT_TRUE(client_->RegisterTemplate(BoxSpec()).ok());
  for (const bool tracking : {true, false}) {
    client::StreamOptions options;
    options.tracking = tracking;
    options.full_frame_every = 100;
    absl::StatusOr<std::unique_ptr<client::Stream>> stream = client_->OpenStream(options);
    ASSERT_TRUE(stream.ok()) << stream.status();
    constexpr int kFrames = 8;
    std::vector<Scene> scenes;
    for (int i = 0; i < kFrames; ++i) {
      scenes.push_back(MakeScene(Similarity(0.8, 2.0 * i, 250.0 + 8.0 * i, 300.0 + 3.0 * i)));
      ASSERT_TRUE((*stream)->Write(i, client::Frame::Pixels(scenes.back().image), {}).ok());
    }
    ASSERT_TRUE((*stream)->WritesDone().ok());
    int64_t track_id = 0;
    for (int i = 0; i < kFrames; ++i) {
      std::optional<client::FrameOutcome> outcome = (*stream)->Read();
      ASSERT_TRUE(outcome.has_value());
      ASSERT_TRUE(outcome->status.ok()) << outcome->status;
      ExpectFound(outcome->result, scenes[i]);
      if (outcome->result.detections.empty()) continue;
      const Detection& d = outcome->result.detections[0];
      if (i == 0) track_id = d.track_id;
      EXPECT_EQ(d.track_id, track_id) << "frame " << i;
      EXPECT_EQ(d.tracked, tracking && i > 0) << "frame " << i;
    }
    EXPECT_EQ(track_id > 0, tracking);
    EXPECT_FALSE((*stream)->Read().has_value());
    EXPECT_TRUE((*stream)->Finish().ok());
  }
}

// Deferred whole frames through the real server: the first frame's whole identification runs
// on a background thread while the next frames are answered (without the module); once it is
// given back, every frame reports the module, found by its track, under one track id.
TEST_F(ClientAgainstServer, DeferredFullFramesAreReportedByTheirTracks) {
  ASSERT_TRUE(client_->RegisterTemplate(BoxSpec()).ok());
  client::StreamOptions options;
  options.defer_full_frames = true;
  options.full_frame_every = 100;
  absl::StatusOr<std::unique_ptr<client::Stream>> stream = client_->OpenStream(options);
  ASSERT_TRUE(stream.ok()) << stream.status();
  // Frames are sent one at a time until the module shows up (the background identification
  // takes what it takes), then kFollowed more.
  constexpr int kMaxFrames = 300;
  constexpr int kFollowed = 6;
  int first_found = -1;
  int64_t track_id = 0;
  int i = 0;
  for (; i < kMaxFrames; ++i) {
    const Scene scene = MakeScene(Similarity(0.8, 0.1 * i, 250.0 + 0.5 * i, 300.0 + 0.2 * i));
    ASSERT_TRUE((*stream)->Write(i, client::Frame::Pixels(scene.image), {}).ok());
    std::optional<client::FrameOutcome> outcome = (*stream)->Read();
    ASSERT_TRUE(outcome.has_value());
    ASSERT_TRUE(outcome->status.ok()) << outcome->status;
    if (outcome->result.detections.empty()) {
      ASSERT_LT(first_found, 0) << "frame " << i << ": the track was lost";
      continue;
    }
    ExpectFound(outcome->result, scene);
    const Detection& d = outcome->result.detections[0];
    if (first_found < 0) {
      first_found = i;
      track_id = d.track_id;
    }
    EXPECT_TRUE(d.tracked) << "frame " << i;
    EXPECT_EQ(d.track_id, track_id) << "frame " << i;
    if (i - first_found == kFollowed) break;
  }
  EXPECT_GT(first_found, 0);  // Never in the deferred frame's own answer.
  EXPECT_EQ(i - first_found, kFollowed);
  EXPECT_GT(track_id, 0);
  ASSERT_TRUE((*stream)->WritesDone().ok());
  EXPECT_FALSE((*stream)->Read().has_value());
  EXPECT_TRUE((*stream)->Finish().ok());
}

TEST_F(ClientAgainstServer, SurvivesAServerRestartBetweenTwoCalls) {
  ASSERT_TRUE(client_->RegisterTemplate(BoxSpec()).ok());
  const Scene scene = MakeScene(Similarity(1.0, -10.0, 200.0, 300.0));
  client::IdentifyOptions look_for;
  look_for.template_ids = {"box"};
  ExpectFound(client_->Identify(client::Frame::Pixels(scene.image), look_for), scene);

  // A client that waits for a server for as long as its deadline allows.
  client::ClientOptions patient;
  patient.address = server_->address();
  patient.wait_for_ready = true;
  patient.max_reconnect_backoff = absl::Milliseconds(200);
  patient.deadline = absl::Seconds(60);
  std::unique_ptr<client::Client> waiting = Connect(patient);
  ASSERT_NE(waiting, nullptr);
  ExpectFound(waiting->Identify(client::Frame::Pixels(scene.image), look_for), scene);

  // The server is gone: a client that does not wait, without retries, sees UNAVAILABLE at
  // once ...
  const int port = server_->port();
  server_->Stop();
  client::ClientOptions impatient = patient;
  impatient.wait_for_ready = false;
  impatient.max_attempts = 1;
  std::unique_ptr<client::Client> once = Connect(impatient);
  ASSERT_NE(once, nullptr);
  EXPECT_EQ(once->Identify(client::Frame::Pixels(scene.image), look_for).status().code(),
            absl::StatusCode::kUnavailable);

  // ... while the waiting client's call, made while the server is down, is answered by the
  // server started again on the same port and data.
  absl::StatusOr<std::unique_ptr<ServerProcess>> restarted;
  std::thread restart([&] { restarted = ServerProcess::Start(data_dir(), port); });
  const absl::StatusOr<IdentifyResult> after =
      waiting->Identify(client::Frame::Pixels(scene.image), look_for);
  restart.join();
  ASSERT_TRUE(restarted.ok()) << restarted.status();
  server_ = *std::move(restarted);
  ExpectFound(after, scene);
  // The first client, connected before the restart, works again too.
  ExpectFound(client_->Identify(client::Frame::Pixels(scene.image), look_for), scene);
}

}  // namespace
}  // namespace iamri::testing
