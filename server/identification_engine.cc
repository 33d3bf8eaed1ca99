#include "server/identification_engine.h"

#include <memory>

#include "absl/strings/str_format.h"
#include "absl/time/clock.h"
#include "absl/time/time.h"

namespace iamri::server {

IdentificationEngine::IdentificationEngine(const iamri::Identifier* identifier,
                                           const TemplateRegistry* registry,
                                           const DecodeLimits& limits)
    : identifier_(identifier), registry_(registry), limits_(limits) {}

absl::StatusOr<iamri::IdentifyResult> IdentificationEngine::Run(
    const ImageInput& image, const IdentifyParams& params,
    const iamri::ContinueCheck& should_continue) const {
  if (params.max_instances < 0) {
    return absl::InvalidArgumentError(
        absl::StrFormat("max_instances must be >= 0, got %d", params.max_instances));
  }
  // The snapshot keeps these templates alive even if they are replaced meanwhile.
  absl::StatusOr<std::vector<std::shared_ptr<const RegisteredTemplate>>> snapshot =
      registry_->Resolve(params.template_ids);
  if (!snapshot.ok()) return snapshot.status();
  std::vector<const iamri::Template*> templates;
  templates.reserve(snapshot->size());
  for (const auto& entry : *snapshot) templates.push_back(entry->prepared.get());

  if (absl::Status status = should_continue(); !status.ok()) return status;
  const absl::Time decode_start = absl::Now();
  absl::StatusOr<cv::Mat> frame = DecodeImage(image, limits_);
  if (!frame.ok()) return frame.status();
  const double decode_ms = absl::ToDoubleMilliseconds(absl::Now() - decode_start);

  iamri::IdentifyResult result;
  if (templates.empty()) {  // Nothing registered: nothing to find.
    result.timings.decode_ms = decode_ms;
    return result;
  }
  if (absl::Status status = should_continue(); !status.ok()) return status;
  const absl::Time start = absl::Now();
  absl::StatusOr<iamri::Extraction> extraction =
      identifier_->ExtractFrame(*frame, should_continue);
  if (!extraction.ok()) return extraction.status();
  iamri::IdentifyOptions options;
  options.max_instances = params.max_instances;
  options.include_inlier_pairs = params.include_matches;
  options.should_continue = should_continue;
  absl::StatusOr<iamri::IdentifyResult> identified =
      identifier_->IdentifyFeatures(extraction->features, templates, options);
  if (!identified.ok()) return identified.status();
  result = *std::move(identified);
  const iamri::StageTimings& e = extraction->timings;
  result.timings.pyramid_ms = e.pyramid_ms;
  result.timings.fast_ms = e.fast_ms;
  result.timings.quadtree_ms = e.quadtree_ms;
  result.timings.enhancement_ms = e.enhancement_ms;
  result.timings.descriptor_ms = e.descriptor_ms;
  result.timings.decode_ms = decode_ms;
  result.timings.total_ms = absl::ToDoubleMilliseconds(absl::Now() - start);
  result.frame_features = static_cast<int>(extraction->features.keypoints.size());
  return result;
}

}  // namespace iamri::server
