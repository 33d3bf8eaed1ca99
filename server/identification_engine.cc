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
    const ContinueCheck& should_continue) const {
  if (params.max_instances < 0) {
    return absl::InvalidArgumentError(
        absl::StrFormat("max_instances must be >= 0, got %d", params.max_instances));
  }
  // The snapshot keeps these templates alive even if they are replaced meanwhile. Every
  // registered template is searched through the registry's index; templates asked for by id
  // are identified one by one.
  std::shared_ptr<const iamri::TemplateIndex> index;
  std::vector<std::shared_ptr<const RegisteredTemplate>> snapshot;
  if (params.template_ids.empty()) {
    index = registry_->Index();
  } else {
    absl::StatusOr<std::vector<std::shared_ptr<const RegisteredTemplate>>> resolved =
        registry_->Resolve(params.template_ids);
    if (!resolved.ok()) return resolved.status();
    snapshot = *std::move(resolved);
  }
  std::vector<const iamri::Template*> templates;
  templates.reserve(snapshot.size());
  for (const auto& entry : snapshot) templates.push_back(entry->prepared.get());
  const bool nothing_to_find = index ? index->templates().empty() : templates.empty();

  if (absl::Status status = should_continue(); !status.ok()) return status;
  const absl::Time decode_start = absl::Now();
  absl::StatusOr<cv::Mat> frame = DecodeImage(image, limits_);
  if (!frame.ok()) return frame.status();
  const double decode_ms = absl::ToDoubleMilliseconds(absl::Now() - decode_start);

  iamri::IdentifyResult result;
  if (nothing_to_find) {  // Nothing registered: nothing to find.
    result.timings.decode_ms = decode_ms;
    return result;
  }
  if (absl::Status status = should_continue(); !status.ok()) return status;
  const absl::Time start = absl::Now();
  absl::StatusOr<iamri::Extraction> extraction = identifier_->ExtractFrame(*frame);
  if (!extraction.ok()) return extraction.status();
  if (absl::Status status = should_continue(); !status.ok()) return status;
  iamri::IdentifyOptions options;
  options.max_instances = params.max_instances;
  options.include_inlier_pairs = params.include_matches;
  absl::StatusOr<iamri::IdentifyResult> identified =
      index ? identifier_->IdentifyFeatures(extraction->features, *index, options)
            : identifier_->IdentifyFeatures(extraction->features, templates, options);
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
