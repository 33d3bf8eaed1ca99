#include "server/identification_engine.h"

#include <memory>

#include "absl/strings/str_format.h"
#include "core/status_macros.h"
#include "core/timing.h"

namespace iamri::server {

IdentificationEngine::IdentificationEngine(const iamri::Identifier* identifier,
                                           const TemplateRegistry* registry,
                                           const DecodeLimits& limits)
    : identifier_(identifier), registry_(registry), limits_(limits) {}

absl::StatusOr<iamri::IdentifyResult> IdentificationEngine::Run(
    const ImageInput& image, const std::vector<std::string>& template_ids,
    const iamri::IdentifyOptions& options, const iamri::ContinueCheck& should_continue,
    iamri::Tracker* tracker) const {
  if (options.max_instances < 0) {
    return absl::InvalidArgumentError(
        absl::StrFormat("max_instances must be >= 0, got %d", options.max_instances));
  }
  // The snapshot keeps these templates alive even if they are replaced meanwhile. Every
  // registered template is searched through the registry's index; templates asked for by id
  // are identified one by one.
  std::shared_ptr<const iamri::TemplateIndex> index;
  std::vector<std::shared_ptr<const RegisteredTemplate>> snapshot;
  if (template_ids.empty()) {
    index = registry_->Index();
  } else {
    IAMRI_ASSIGN_OR_RETURN(snapshot, registry_->Resolve(template_ids));
  }
  std::vector<const iamri::Template*> templates;
  templates.reserve(snapshot.size());
  for (const auto& entry : snapshot) templates.push_back(entry->prepared.get());
  const bool nothing_to_find = index ? index->templates().empty() : templates.empty();

  IAMRI_RETURN_IF_ERROR(should_continue());
  const Clock::time_point decode_start = Clock::now();
  IAMRI_ASSIGN_OR_RETURN(const cv::Mat frame, DecodeImage(image, limits_));
  const double decode_ms = MillisecondsSince(decode_start);

  iamri::IdentifyResult result;
  if (nothing_to_find) {  // Nothing registered: nothing to find.
    result.timings.decode_ms = decode_ms;
    return result;
  }
  IAMRI_RETURN_IF_ERROR(should_continue());
  iamri::IdentifyOptions checked = options;
  checked.should_continue = should_continue;
  if (tracker != nullptr) {
    IAMRI_ASSIGN_OR_RETURN(iamri::TrackedFrame tracked,
                           index ? tracker->Track(frame, *index, checked)
                                 : tracker->Track(frame, templates, checked));
    tracked.result.timings.decode_ms = decode_ms;
    return std::move(tracked.result);
  }
  const Clock::time_point start = Clock::now();
  IAMRI_ASSIGN_OR_RETURN(const iamri::Extraction extraction,
                         identifier_->ExtractFrame(frame, should_continue));
  IAMRI_ASSIGN_OR_RETURN(
      result, index ? identifier_->IdentifyFeatures(extraction.features, *index, checked)
                    : identifier_->IdentifyFeatures(extraction.features, templates, checked));
  const iamri::StageTimings& e = extraction.timings;
  result.timings.pyramid_ms = e.pyramid_ms;
  result.timings.fast_ms = e.fast_ms;
  result.timings.quadtree_ms = e.quadtree_ms;
  result.timings.enhancement_ms = e.enhancement_ms;
  result.timings.descriptor_ms = e.descriptor_ms;
  result.timings.decode_ms = decode_ms;
  result.timings.total_ms = MillisecondsSince(start);
  result.frame_features = static_cast<int>(extraction.features.keypoints.size());
  return result;
}

absl::StatusOr<iamri::Tracker> IdentificationEngine::NewTracker(
    const iamri::TrackerOptions& options) const {
  return iamri::Tracker::Create(identifier_, options);
}

}  // namespace iamri::server
