// The server's domain parts without gRPC: worker pool, image headers and decoding.
#include <gtest/gtest.h>

#include <atomic>
#include <opencv2/imgcodecs.hpp>
#include <string>
#include <vector>

#include "absl/synchronization/notification.h"
#include "server/frame_decoder.h"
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

}  // namespace
}  // namespace iamri::server::testing
