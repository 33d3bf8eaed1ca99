// What the libFuzzer targets share: a failed invariant that libFuzzer records as a crash, the
// small decode limits they run with, a textured template image made from a fixed seed, and a
// real registry on a SQLite store in a fresh temporary folder.
#ifndef IAMRI_TESTS_FUZZ_FUZZ_SUPPORT_H_
#define IAMRI_TESTS_FUZZ_FUZZ_SUPPORT_H_

#include <memory>
#include <opencv2/core.hpp>
#include <string>

#include "absl/status/status.h"
#include "core/identifier.h"
#include "server/identification/frame_decoder.h"
#include "server/store/sqlite_template_store.h"
#include "server/store/template_registry.h"

namespace iamri::fuzz {

// Aborts with `what` (and `status` when given) unless `condition` holds: libFuzzer keeps the
// input as a crash.
void Check(bool condition, const char* what, const absl::Status& status = absl::OkStatus());

// Aborts on a status no input may cause: Internal, Unknown or DataLoss (a store or code
// defect), or OK with a message.
void CheckExpectedError(const absl::Status& status, const char* where);

// The side of the largest square image the targets decode (96 x 96 pixels), and of the fuzz
// template (48 x 48, the smallest of these textures that registers with the default options:
// 40 x 40 has too few features): an execution through the whole pipeline under ASan + UBSan
// costs tens of milliseconds, and most executions reach it (docs/reliability.md).
inline constexpr int kFrameSide = 96;
inline constexpr int kTemplateSide = 48;

// The server's decoder with a smaller pixel limit (kFrameSide x kFrameSide), so that an
// execution stays in the milliseconds; the code paths are those of the default limits.
server::DecodeLimits FuzzLimits();

// A kTemplateSide x kTemplateSide gray image of random blocks and circles (fixed seed), with
// more than the features a template needs.
cv::Mat TexturedTemplate();

// The default identifier, a SQLite store in a new folder under $TMPDIR (removed at exit) and a
// registry over it; aborts when any of them cannot be made.
struct Registry {
  std::unique_ptr<iamri::Identifier> identifier;
  std::unique_ptr<server::SqliteTemplateStore> store;
  std::unique_ptr<server::TemplateRegistry> registry;
};
Registry MakeRegistry();

}  // namespace iamri::fuzz

#endif  // IAMRI_TESTS_FUZZ_FUZZ_SUPPORT_H_
