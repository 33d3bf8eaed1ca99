// Several iamri-server processes on one PostgreSQL database (a throwaway cluster), reached by the
// client library through one address list: changes through one replica reach the others within
// a second; a replica killed with SIGKILL and a database restarted under load from four clients
// lose no answer and no committed template. Prints what it measured.
#include <gtest/gtest.h>

#include <algorithm>
#include <atomic>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <fstream>
#include <map>
#include <set>
#include <sstream>
#include <thread>

#include "absl/strings/str_cat.h"
#include "absl/strings/str_join.h"
#include "absl/synchronization/mutex.h"
#include "iamri/client.h"
#include "tests/client/test_support.h"

namespace iamri::testing {
namespace {

using Clock = std::chrono::steady_clock;

constexpr int kReplicas = 3;
// Changes reach every replica within this (the bound).
constexpr absl::Duration kPropagationBound = absl::Seconds(1);
// Shorter than the server's default (30 s) so that the safety net shows within the test.
constexpr char kResyncInterval[] = "2s";
constexpr double kCenterTolerancePx = 5.0;
constexpr int kLoadClients = 4;
constexpr auto kLoadDuration = std::chrono::seconds(30);
constexpr auto kKillAt = std::chrono::seconds(8);
constexpr auto kDatabaseRestartAt = std::chrono::seconds(18);
constexpr auto kDatabaseDownFor = std::chrono::seconds(2);
constexpr int kMeasuredChanges = 100;

std::string FileBytes(const std::string& path) {
  std::ifstream in(path, std::ios::binary);
  std::ostringstream bytes;
  bytes << in.rdbuf();
  return bytes.str();
}

double Ms(Clock::duration d) { return std::chrono::duration<double, std::milli>(d).count(); }

// A cluster, one database, kReplicas servers on it.
class ReplicasTest : public ::testing::Test {
 protected:
  void SetUp() override {
    absl::StatusOr<std::unique_ptr<PostgresCluster>> cluster = PostgresCluster::Start();
    ASSERT_TRUE(cluster.ok()) << cluster.status();
    cluster_ = *std::move(cluster);
    absl::StatusOr<std::string> uri = cluster_->CreateDatabase("iamri");
    ASSERT_TRUE(uri.ok()) << uri.status();
    for (int i = 0; i < kReplicas; ++i) {
      absl::StatusOr<std::unique_ptr<ServerProcess>> replica = ServerProcess::Start(
          MakeTempDir(), 0,
          {"--store=" + *uri, absl::StrCat("--resync-interval=", kResyncInterval), "--workers=1"});
      ASSERT_TRUE(replica.ok()) << replica.status();
      replicas_.push_back(*std::move(replica));
    }
  }

  // A client of one replica, or of all of them when i < 0.
  std::unique_ptr<client::Client> ClientOf(int i) {
    std::vector<std::string> addresses;
    for (int r = 0; r < kReplicas; ++r) {
      if (i < 0 || r == i) addresses.push_back(replicas_[r]->address());
    }
    client::ClientOptions options;
    options.address = absl::StrJoin(addresses, ",");
    absl::StatusOr<std::unique_ptr<client::Client>> c = client::Client::Connect(options);
    EXPECT_TRUE(c.ok()) << c.status();
    return c.ok() ? *std::move(c) : nullptr;
  }

  // Polls `c` until template `id` has `version` (0: is gone); the time it took, or nullopt when
  // it did not within `bound`.
  static std::optional<Clock::duration> WaitForVersion(client::Client& c, const std::string& id,
                                                       int64_t version, absl::Duration bound) {
    const Clock::time_point start = Clock::now();
    const Clock::time_point give_up = start + absl::ToChronoMilliseconds(bound);
    while (Clock::now() < give_up) {
      absl::StatusOr<iamri::TemplateInfo> info = c.GetTemplate(id);
      if (version == 0 ? absl::IsNotFound(info.status()) : info.ok() && info->version == version) {
        return Clock::now() - start;
      }
      std::this_thread::sleep_for(std::chrono::milliseconds(2));
    }
    return std::nullopt;
  }

  std::unique_ptr<PostgresCluster> cluster_;
  std::vector<std::unique_ptr<ServerProcess>> replicas_;
};

client::TemplateSpec BoxSpec(const std::string& id) {
  client::TemplateSpec spec;
  spec.id = id;
  spec.image = client::Frame::Encoded(FileBytes(DataPath("box.png")));
  return spec;
}

// True when `result` found box once, where `scene` put it.
bool FoundBox(const iamri::IdentifyResult& result, const Scene& scene) {
  return result.detections.size() == 1 && result.detections[0].template_id == "box" &&
         std::hypot(result.detections[0].center.x - scene.center.x,
                    result.detections[0].center.y - scene.center.y) < kCenterTolerancePx;
}

TEST_F(ReplicasTest, ChangesThroughOneReplicaReachTheOthersWithinOneSecond) {
  ASSERT_EQ(replicas_.size(), static_cast<size_t>(kReplicas));
  std::unique_ptr<client::Client> a = ClientOf(0);
  std::unique_ptr<client::Client> b = ClientOf(1);
  std::unique_ptr<client::Client> c = ClientOf(2);
  const Scene scene = MakeScene(Similarity(0.9, 20.0, 420.0, 400.0));
  client::IdentifyOptions look_for;
  look_for.template_ids = {"box"};

  ASSERT_TRUE(a->RegisterTemplate(BoxSpec("box")).ok());
  for (client::Client* other : {b.get(), c.get()}) {
    ASSERT_TRUE(WaitForVersion(*other, "box", 1, kPropagationBound).has_value());
    absl::StatusOr<iamri::IdentifyResult> result =
        other->Identify(client::Frame::Pixels(scene.image), look_for);
    ASSERT_TRUE(result.ok()) << result.status();
    EXPECT_TRUE(FoundBox(*result, scene));
  }
  ASSERT_TRUE(c->DeleteTemplate("box").ok());
  ASSERT_TRUE(WaitForVersion(*a, "box", 0, kPropagationBound).has_value());
  EXPECT_EQ(a->Identify(client::Frame::Pixels(scene.image), look_for).status().code(),
            absl::StatusCode::kNotFound);

  // The delay over many changes: registrations, overwrites and deletions through A, seen by B.
  client::TemplateSpec small = BoxSpec("small");
  small.image = client::Frame::Pixels(
      MakeScene(Similarity(0.5, 0.0, 100.0, 80.0)).image(cv::Rect(0, 0, 200, 160)).clone());
  std::vector<double> delays_ms;
  int64_t version = 0;
  for (int i = 0; i < kMeasuredChanges; ++i) {
    const bool remove = version > 0 && i % 3 == 2;
    if (remove) {
      ASSERT_TRUE(a->DeleteTemplate("small").ok());
      version = 0;
    } else {
      small.overwrite = version > 0;
      absl::StatusOr<iamri::TemplateInfo> info = a->RegisterTemplate(small);
      ASSERT_TRUE(info.ok()) << info.status();
      version = info->version;
    }
    std::optional<Clock::duration> delay = WaitForVersion(*b, "small", version, absl::Seconds(5));
    ASSERT_TRUE(delay.has_value()) << "change " << i << " never reached replica B";
    delays_ms.push_back(Ms(*delay));
  }
  std::sort(delays_ms.begin(), delays_ms.end());
  const double median = delays_ms[delays_ms.size() / 2];
  std::printf("propagation A -> B over %d changes (register / overwrite / delete): median %.1f ms, "
              "max %.1f ms\n",
              kMeasuredChanges, median, delays_ms.back());
  EXPECT_LT(delays_ms.back(), absl::ToDoubleMilliseconds(kPropagationBound));

  // The safety net: a row deleted beside the servers (no NOTIFY) is gone after a resync.
  ASSERT_TRUE(a->RegisterTemplate(BoxSpec("quiet")).ok());
  ASSERT_TRUE(WaitForVersion(*c, "quiet", 1, kPropagationBound).has_value());
  ASSERT_TRUE(cluster_->Execute("iamri", "DELETE FROM templates WHERE id = 'quiet'").ok());
  std::optional<Clock::duration> resynced = WaitForVersion(*c, "quiet", 0, absl::Seconds(10));
  ASSERT_TRUE(resynced.has_value()) << "a change without notice was never picked up";
  std::printf("change without notice seen by C after %.0f ms (resync interval %s)\n",
              Ms(*resynced), kResyncInterval);
}

// A module of one face, template "box.front" (box.png, 160 x 120 mm), upright before the module's
// origin.
iamri::Module BoxModule(const std::string& name) {
  iamri::Module module;
  module.id = "box";
  module.display_name = name;
  iamri::ModuleFace face;
  face.id = "front";
  face.template_id = "box.front";
  face.placement.translation_mm = cv::Vec3d(0, 0, -45);
  module.faces = {face};
  return module;
}

TEST_F(ReplicasTest, ModuleRegisteredOnOneReplicaIsIdentifiedAsAModuleOnAnotherWithinOneSecond) {
  ASSERT_EQ(replicas_.size(), static_cast<size_t>(kReplicas));
  std::unique_ptr<client::Client> a = ClientOf(0);
  std::unique_ptr<client::Client> b = ClientOf(1);
  client::TemplateSpec face = BoxSpec("box.front");
  face.physical_size = PhysicalSize{160.0, 120.0};
  ASSERT_TRUE(a->RegisterTemplate(face).ok());
  ASSERT_TRUE(WaitForVersion(*b, "box.front", 1, kPropagationBound).has_value());
  const Scene scene = MakeScene(Similarity(0.9, 20.0, 420.0, 400.0));
  client::IdentifyOptions look_for;
  CameraIntrinsics camera;
  camera.fx = camera.fy = 800.0;
  camera.cx = 424.0;
  camera.cy = 400.0;
  look_for.camera = camera;

  // Registered through A; B answers a frame with the module: the time from A's answer to the
  // first such answer of B (each Identify takes a frame's identification).
  absl::StatusOr<iamri::Module> registered = a->RegisterModule(BoxModule("v1"));
  ASSERT_TRUE(registered.ok()) << registered.status();
  const Clock::time_point start = Clock::now();
  std::optional<Clock::duration> identified;
  while (!identified && Clock::now() - start < std::chrono::seconds(10)) {
    absl::StatusOr<iamri::IdentifyResult> result =
        b->Identify(client::Frame::Pixels(scene.image), look_for);
    ASSERT_TRUE(result.ok()) << result.status();
    if (!result->modules.empty()) {
      identified = Clock::now() - start;
      const iamri::ModuleDetection& m = result->modules.front();
      EXPECT_EQ(m.module_id, "box");
      EXPECT_EQ(m.module_version, 1);
      EXPECT_EQ(m.faces, std::vector<std::string>{"front"});
      EXPECT_TRUE(m.module_pose.has_value());
      EXPECT_TRUE(result->detections.empty());  // The face's detection is the module's.
    }
  }
  ASSERT_TRUE(identified.has_value()) << "replica B never identified the module";
  std::printf("module registered through A identified as a module by B after %.0f ms\n",
              Ms(*identified));
  EXPECT_LT(Ms(*identified), absl::ToDoubleMilliseconds(kPropagationBound));

  // The delay of module changes over many of them (overwrites and deletions through A, seen
  // by B), and the template its face uses cannot be deleted through any replica meanwhile.
  std::vector<double> delays_ms;
  int64_t version = 1;
  for (int i = 0; i < kMeasuredChanges / 2; ++i) {
    const bool remove = version > 0 && i % 3 == 2;
    if (remove) {
      ASSERT_TRUE(a->DeleteModule("box").ok());
      version = 0;
    } else {
      absl::StatusOr<iamri::Module> held =
          a->RegisterModule(BoxModule(absl::StrCat("v", i)), version > 0);
      ASSERT_TRUE(held.ok()) << held.status();
      version = held->version;
    }
    const Clock::time_point changed = Clock::now();
    std::optional<Clock::duration> delay;
    while (!delay && Clock::now() - changed < std::chrono::seconds(5)) {
      absl::StatusOr<iamri::Module> seen = b->GetModule("box");
      if (version == 0 ? absl::IsNotFound(seen.status()) : seen.ok() && seen->version == version) {
        delay = Clock::now() - changed;
      } else {
        std::this_thread::sleep_for(std::chrono::milliseconds(2));
      }
    }
    ASSERT_TRUE(delay.has_value()) << "module change " << i << " never reached replica B";
    delays_ms.push_back(Ms(*delay));
    if (version > 0) {
      EXPECT_EQ(b->DeleteTemplate("box.front").code(), absl::StatusCode::kFailedPrecondition);
    }
  }
  std::sort(delays_ms.begin(), delays_ms.end());
  std::printf("module propagation A -> B over %zu changes (register / overwrite / delete): "
              "median %.1f ms, max %.1f ms\n",
              delays_ms.size(), delays_ms[delays_ms.size() / 2], delays_ms.back());
  EXPECT_LT(delays_ms.back(), absl::ToDoubleMilliseconds(kPropagationBound));
}

// What the load clients saw.
struct LoadCounts {
  int answered = 0;
  int wrong = 0;
  int failed = 0;
  double max_ms = 0.0;
  std::vector<std::string> errors;
};

TEST_F(ReplicasTest, SigkillAndDatabaseRestartUnderLoadLoseNothing) {
  ASSERT_EQ(replicas_.size(), static_cast<size_t>(kReplicas));
  std::unique_ptr<client::Client> all = ClientOf(-1);
  ASSERT_TRUE(all->RegisterTemplate(BoxSpec("box")).ok());
  for (int r = 0; r < kReplicas; ++r) {
    ASSERT_TRUE(WaitForVersion(*ClientOf(r), "box", 1, kPropagationBound).has_value());
  }
  const Scene scene = MakeScene(Similarity(0.9, 20.0, 420.0, 400.0));
  client::IdentifyOptions look_for;
  look_for.template_ids = {"box"};

  absl::Mutex mu;
  LoadCounts counts;
  std::set<std::string> acknowledged;  // Registrations answered OK.
  std::set<std::string> attempted;
  int refused = 0;
  const Clock::time_point start = Clock::now();
  const Clock::time_point end = start + kLoadDuration;
  std::vector<std::thread> threads;
  for (int i = 0; i < kLoadClients; ++i) {
    threads.emplace_back([&] {
      std::unique_ptr<client::Client> c = ClientOf(-1);
      while (Clock::now() < end) {
        const Clock::time_point t0 = Clock::now();
        absl::StatusOr<iamri::IdentifyResult> result =
            c->Identify(client::Frame::Pixels(scene.image), look_for);
        absl::MutexLock lock(&mu);
        counts.max_ms = std::max(counts.max_ms, Ms(Clock::now() - t0));
        if (!result.ok()) {
          ++counts.failed;
          counts.errors.push_back(result.status().ToString());
        } else {
          ++counts.answered;
          if (!FoundBox(*result, scene)) ++counts.wrong;
        }
      }
    });
  }
  // Registrations throughout, round-robin over the replicas (not retried: they may fail while
  // a replica or the database is down).
  threads.emplace_back([&] {
    std::unique_ptr<client::Client> c = ClientOf(-1);
    for (int i = 0; Clock::now() < end; ++i) {
      const std::string id = absl::StrCat("load-", i);
      {
        absl::MutexLock lock(&mu);
        attempted.insert(id);
      }
      const bool ok = c->RegisterTemplate(BoxSpec(id)).ok();
      absl::MutexLock lock(&mu);
      if (ok) {
        acknowledged.insert(id);
      } else {
        ++refused;
      }
      std::this_thread::sleep_for(std::chrono::milliseconds(200));
    }
  });
  std::this_thread::sleep_until(start + kKillAt);
  replicas_[1]->Kill();
  std::this_thread::sleep_until(start + kDatabaseRestartAt);
  ASSERT_TRUE(cluster_->Stop().ok());
  std::this_thread::sleep_for(kDatabaseDownFor);
  ASSERT_TRUE(cluster_->Resume().ok());
  for (std::thread& t : threads) t.join();

  absl::MutexLock lock(&mu);
  std::printf("load: %d clients for %lld s over %d replicas, replica B SIGKILLed at %lld s, "
              "database stopped at %lld s for %lld s: %d frames answered, %d wrong, %d failed, "
              "slowest %.0f ms; %zu registrations acknowledged, %d refused\n",
              kLoadClients, static_cast<long long>(kLoadDuration.count()), kReplicas,
              static_cast<long long>(kKillAt.count()),
              static_cast<long long>(kDatabaseRestartAt.count()),
              static_cast<long long>(kDatabaseDownFor.count()), counts.answered, counts.wrong,
              counts.failed, counts.max_ms, acknowledged.size(), refused);
  EXPECT_EQ(counts.wrong, 0);
  EXPECT_EQ(counts.failed, 0) << absl::StrJoin(counts.errors, "\n");
  EXPECT_GT(counts.answered, 0);
  EXPECT_GT(acknowledged.size(), 0u);
  EXPECT_GT(refused, 0) << "the database restart refused no registration: did it happen?";

  // The survivors reconnected: a change after the restart reaches both, and every acknowledged
  // registration is held by both (and by the database).
  ASSERT_TRUE(ClientOf(0)->RegisterTemplate(BoxSpec("after-restart")).ok());
  ASSERT_TRUE(WaitForVersion(*ClientOf(2), "after-restart", 1, kPropagationBound).has_value());
  for (int r : {0, 2}) {
    absl::StatusOr<std::vector<iamri::TemplateInfo>> held = ClientOf(r)->ListTemplates();
    ASSERT_TRUE(held.ok()) << held.status();
    std::set<std::string> ids;
    for (const iamri::TemplateInfo& info : *held) ids.insert(info.id);
    for (const std::string& id : acknowledged) {
      EXPECT_EQ(ids.count(id), 1u) << "replica " << r << " lost acknowledged " << id;
    }
    for (const std::string& id : ids) {  // Nothing that nobody registered.
      EXPECT_TRUE(attempted.count(id) == 1 || id == "box" || id == "after-restart") << id;
    }
  }
}

}  // namespace
}  // namespace iamri::testing
