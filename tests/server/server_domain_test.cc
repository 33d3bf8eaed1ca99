// The server's domain parts without gRPC: worker pool, image headers and decoding, the
// template registry's index.
#include <gtest/gtest.h>

#include <atomic>
#include <opencv2/imgcodecs.hpp>
#include <opencv2/imgproc.hpp>
#include <string>
#include <vector>

#include "absl/synchronization/notification.h"
#include "server/frame_decoder.h"
#include "server/identification_engine.h"
#include "server/sqlite_template_store.h"
#include "server/template_registry.h"
#include "server/worker_pool.h"
#include "tests/server/test_util.h"

namespace iamri::server::testing {
namespace {

TEST(WorkerPoolTest, RefusesAtOnceWhenWorkersAndQueueAreFull) {
  WorkerPool::Options options;
  options.workers = 1;
  options.queue_depth = 2;
  auto pool = WorkerPool::Create(options);
  ASSERT_TRUE(pool.ok());
  absl::Notification started, release;
  std::atomic<int> ran{0};
  ASSERT_TRUE((*pool)
                  ->TrySubmit([&] {
                    started.Notify();
                    release.WaitForNotification();
                    ++ran;
                  })
                  .ok());
  started.WaitForNotification();
  EXPECT_TRUE((*pool)->TrySubmit([&] { ++ran; }).ok());
  EXPECT_TRUE((*pool)->TrySubmit([&] { ++ran; }).ok());
  EXPECT_EQ((*pool)->queued(), 2);
  EXPECT_EQ((*pool)->running(), 1);
  const absl::Status refused = (*pool)->TrySubmit([&] { ++ran; });
  EXPECT_EQ(refused.code(), absl::StatusCode::kResourceExhausted);
  EXPECT_NE(refused.message().find("--queue-depth=2"), std::string::npos) << refused;
  release.Notify();
  (*pool)->Shutdown();
  EXPECT_EQ(ran.load(), 3);
  EXPECT_EQ((*pool)->TrySubmit([] {}).code(), absl::StatusCode::kUnavailable);
}

TEST(WorkerPoolTest, RejectsBadOptions) {
  WorkerPool::Options options;
  options.workers = 0;
  EXPECT_EQ(WorkerPool::Create(options).status().code(), absl::StatusCode::kInvalidArgument);
}

TEST(FrameDecoderTest, ReadsTheHeaderOfEveryFormat) {
  const cv::Mat box = LoadGray("box.png");
  ASSERT_FALSE(box.empty());
  for (const std::string ext : {".png", ".jpg", ".bmp", ".pgm", ".tiff", ".webp"}) {
    std::vector<unsigned char> bytes;
    ASSERT_TRUE(cv::imencode(ext, box, bytes)) << ext;
    const absl::string_view view(reinterpret_cast<const char*>(bytes.data()), bytes.size());
    absl::StatusOr<ImageHeader> header = ReadImageHeader(view);
    ASSERT_TRUE(header.ok()) << ext << ": " << header.status();
    EXPECT_EQ(header->width, box.cols) << ext;
    EXPECT_EQ(header->height, box.rows) << ext;
    absl::StatusOr<cv::Mat> decoded = DecodeImage(EncodedImageView{view}, DecodeLimits());
    ASSERT_TRUE(decoded.ok()) << ext << ": " << decoded.status();
    EXPECT_EQ(decoded->size(), box.size()) << ext;
  }
}

TEST(FrameDecoderTest, ChecksPixelLimitBeforeDecoding) {
  const cv::Mat box = LoadGray("box.png");
  std::vector<unsigned char> bytes;
  ASSERT_TRUE(cv::imencode(".jpg", box, bytes));
  DecodeLimits limits;
  limits.max_pixels = box.total() - 1;
  const absl::StatusOr<cv::Mat> decoded =
      DecodeImage(EncodedImageView{absl::string_view(reinterpret_cast<const char*>(bytes.data()),
                                                     bytes.size())},
                  limits);
  EXPECT_EQ(decoded.status().code(), absl::StatusCode::kInvalidArgument);
  EXPECT_NE(decoded.status().message().find("exceeds the limit"), std::string::npos);
}

TEST(FrameDecoderTest, RefusesHugeAndBrokenHeaders) {
  const std::string png_signature("\x89PNG\r\n\x1a\n", 8);
  const std::string ihdr = std::string("\0\0\0\x0dIHDR", 8);
  const std::vector<std::pair<std::string, std::string>> cases = {
      {"PNG signature only", png_signature},
      {"PNG of 4294967295 x 4294967295", png_signature + ihdr + std::string(8, '\xff')},
      {"PNG of 0 x 10", png_signature + ihdr + std::string("\0\0\0\0\0\0\0\x0a", 8)},
      {"JPEG without a frame header", std::string("\xff\xd8\xff\xda\0\x04\0\0", 8)},
      {"JPEG with a bad marker", std::string("\xff\xd8\x00\x01\x02\x03", 6)},
      {"WebP too short", std::string("RIFF\0\0\0\0WEBPVP8X", 16)},
      {"TIFF with its IFD past the end", std::string("II*\0\xff\xff\xff\x7f", 8)},
      {"PNM without a height", "P5 640"},
      {"unknown format", "GIF89a"},
  };
  for (const auto& [name, bytes] : cases) {
    const absl::StatusOr<cv::Mat> decoded = DecodeImage(EncodedImageView{bytes}, DecodeLimits());
    EXPECT_EQ(decoded.status().code(), absl::StatusCode::kInvalidArgument) << name;
  }
}

TEST(FrameDecoderTest, WrapsRawPixelsWithStride) {
  constexpr int kWidth = 5, kHeight = 3, kStride = 8;
  std::string data(kStride * kHeight, '\0');
  for (int y = 0; y < kHeight; ++y) {
    for (int x = 0; x < kWidth; ++x) data[y * kStride + x] = static_cast<char>(10 * y + x);
  }
  const RawImageView raw{kWidth, kHeight, kStride, 1, data};
  absl::StatusOr<cv::Mat> image = DecodeImage(raw, DecodeLimits());
  ASSERT_TRUE(image.ok()) << image.status();
  EXPECT_EQ(image->cols, kWidth);
  EXPECT_EQ(image->rows, kHeight);
  EXPECT_EQ(image->at<unsigned char>(2, 4), 24);
  // Without the padding of the last row is accepted too; one byte less is not.
  const RawImageView minimal{kWidth, kHeight, kStride, 1,
                             absl::string_view(data).substr(0, kStride * 2 + kWidth)};
  EXPECT_TRUE(DecodeImage(minimal, DecodeLimits()).ok());
  const RawImageView short_by_one{kWidth, kHeight, kStride, 1,
                                  absl::string_view(data).substr(0, kStride * 2 + kWidth - 1)};
  EXPECT_EQ(DecodeImage(short_by_one, DecodeLimits()).status().code(),
            absl::StatusCode::kInvalidArgument);
}

// Ids of the templates an index snapshot holds, in its order.
std::vector<std::string> IndexIds(const iamri::TemplateIndex& index) {
  std::vector<std::string> ids;
  for (const auto& t : index.templates()) ids.push_back(t->id);
  return ids;
}

TEST(TemplateRegistryTest, IndexFollowsRegistrationsAndOldSnapshotsStayIntact) {
  absl::StatusOr<iamri::Identifier> identifier = iamri::Identifier::Create({});
  ASSERT_TRUE(identifier.ok()) << identifier.status();
  auto store = SqliteTemplateStore::Open(MakeTempDir("registry"));
  ASSERT_TRUE(store.ok()) << store.status();
  auto registry = TemplateRegistry::Create({}, &*identifier, store->get());
  ASSERT_TRUE(registry.ok()) << registry.status();
  const std::shared_ptr<const iamri::TemplateIndex> empty = (*registry)->Index();
  ASSERT_NE(empty, nullptr);
  EXPECT_TRUE(empty->templates().empty());

  const cv::Mat box = LoadGray("box.png");
  cv::Mat graf;
  cv::resize(LoadGray("graf1.png"), graf, cv::Size(400, 320));
  TemplateSpec params;
  params.id = "graf";
  params.image = graf;
  ASSERT_TRUE((*registry)->Register(params).ok());
  params.id = "box";
  params.image = box;
  ASSERT_TRUE((*registry)->Register(params).ok());
  const std::shared_ptr<const iamri::TemplateIndex> both = (*registry)->Index();
  EXPECT_EQ(IndexIds(*both), (std::vector<std::string>{"box", "graf"}));  // Id order.
  EXPECT_TRUE(empty->templates().empty());

  // Identify over every registered template goes through the index and finds the box.
  const IdentificationEngine engine(&*identifier, registry->get(), DecodeLimits());
  const SyntheticFrame frame = WarpIntoCanvas(box, cv::Size(848, 800), 20.0, 1.0, {400, 380});
  const std::string png = EncodePng(frame.image);
  absl::StatusOr<iamri::IdentifyResult> found =
      engine.Run(EncodedImageView{png}, {}, iamri::IdentifyOptions(),
                 [] { return absl::OkStatus(); });
  ASSERT_TRUE(found.ok()) << found.status();
  ASSERT_EQ(found->detections.size(), 1u);
  EXPECT_EQ(found->detections[0].template_id, "box");
  EXPECT_EQ(found->identified_templates, 1);

  // Replacing a template puts its new version into a new index; deleting removes it.
  params.overwrite = true;
  ASSERT_TRUE((*registry)->Register(params).ok());
  const std::shared_ptr<const iamri::TemplateIndex> replaced = (*registry)->Index();
  EXPECT_EQ(IndexIds(*replaced), (std::vector<std::string>{"box", "graf"}));
  EXPECT_NE(replaced->templates()[0], both->templates()[0]);
  EXPECT_EQ(replaced->templates()[1], both->templates()[1]);
  ASSERT_TRUE((*registry)->Delete("graf").ok());
  EXPECT_EQ(IndexIds(*(*registry)->Index()), (std::vector<std::string>{"box"}));
  // The snapshots taken before still hold what they held.
  EXPECT_EQ(IndexIds(*both), (std::vector<std::string>{"box", "graf"}));

  // A registry loaded from the store builds its index at start.
  auto reloaded = TemplateRegistry::Create({}, &*identifier, store->get());
  ASSERT_TRUE(reloaded.ok()) << reloaded.status();
  EXPECT_EQ(IndexIds(*(*reloaded)->Index()), (std::vector<std::string>{"box"}));
}

}  // namespace
}  // namespace iamri::server::testing
