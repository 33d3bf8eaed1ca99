#include "tests/fuzz/fuzz_support.h"

#include <cstdio>
#include <cstdlib>
#include <filesystem>
#include <opencv2/imgproc.hpp>
#include <string>
#include <utility>

namespace iamri::fuzz {
namespace {

std::string* temp_dir = nullptr;

void RemoveTempDir() {
  std::error_code ignored;
  std::filesystem::remove_all(*temp_dir, ignored);
}

}  // namespace

void Check(bool condition, const char* what, const absl::Status& status) {
  if (condition) return;
  std::fprintf(stderr, "fuzz invariant failed: %s (status: %s)\n", what,
               status.ToString().c_str());
  std::abort();
}

void CheckExpectedError(const absl::Status& status, const char* where) {
  const absl::StatusCode code = status.code();
  Check(code != absl::StatusCode::kInternal && code != absl::StatusCode::kUnknown &&
            code != absl::StatusCode::kDataLoss,
        where, status);
  Check(status.ok() || !status.message().empty(), "an error without a message", status);
}

server::DecodeLimits FuzzLimits() {
  server::DecodeLimits limits;
  limits.max_pixels = kFrameSide * kFrameSide;
  return limits;
}

cv::Mat TexturedTemplate() {
  cv::RNG rng(20261216);
  cv::Mat image(kTemplateSide, kTemplateSide, CV_8UC1);
  for (int y = 0; y < image.rows; y += 8) {
    for (int x = 0; x < image.cols; x += 8) {
      image(cv::Rect(x, y, 8, 8)).setTo(rng.uniform(0, 256));
    }
  }
  for (int i = 0; i < kTemplateSide / 4; ++i) {
    cv::circle(image, {rng.uniform(0, kTemplateSide), rng.uniform(0, kTemplateSide)},
               rng.uniform(3, 12), rng.uniform(0, 256), rng.uniform(1, 3));
  }
  return image;
}

Registry MakeRegistry() {
  const char* base = std::getenv("TMPDIR");
  std::string pattern = std::string(base ? base : "/tmp") + "/iamri-fuzz-XXXXXX";
  Check(mkdtemp(pattern.data()) != nullptr, "mkdtemp");
  temp_dir = new std::string(pattern);
  std::atexit(RemoveTempDir);

  Registry r;
  absl::StatusOr<iamri::Identifier> identifier = iamri::Identifier::Create({});
  Check(identifier.ok(), "Identifier::Create", identifier.status());
  r.identifier = std::make_unique<iamri::Identifier>(*std::move(identifier));
  absl::StatusOr<std::unique_ptr<server::SqliteTemplateStore>> store =
      server::SqliteTemplateStore::Open(*temp_dir);
  Check(store.ok(), "SqliteTemplateStore::Open", store.status());
  r.store = *std::move(store);
  absl::StatusOr<std::unique_ptr<server::TemplateRegistry>> registry =
      server::TemplateRegistry::Create({}, r.identifier.get(), r.store.get());
  Check(registry.ok(), "TemplateRegistry::Create", registry.status());
  r.registry = *std::move(registry);
  return r;
}

}  // namespace iamri::fuzz
