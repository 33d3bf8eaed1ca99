#include "server/identification/identification_engine.h"

#include <memory>
#include <utility>

#include "absl/strings/str_format.h"
#include "core/status_macros.h"
#include "core/timing.h"

namespace iamri::server {

IdentificationEngine::IdentificationEngine(const iamri::Identifier* identifier,
                                           const TemplateRegistry* registry,
                                           const DecodeLimits& limits,
                                           iamri::ParallelFor parallel_for)
    : identifier_(identifier),
      registry_(registry),
      limits_(limits),
      parallel_for_(std::move(parallel_for)) {}

absl::StatusOr<IdentificationEngine::Selection> IdentificationEngine::Select(
    const std::vector<std::string>& template_ids) const {
  // Every registered template is searched through the registry's index; templates asked for
  // by id are identified one by one.
  Selection selection;
  if (template_ids.empty()) {
    selection.index = registry_->Index();
    return selection;
  }
  IAMRI_ASSIGN_OR_RETURN(selection.snapshot, registry_->Resolve(template_ids));
  selection.templates.reserve(selection.snapshot.size());
  for (const auto& entry : selection.snapshot) {
    selection.templates.push_back(entry->prepared.get());
  }
  return selection;
}

absl::StatusOr<iamri::IdentifyOptions> IdentificationEngine::Checked(
    const iamri::IdentifyOptions& options, const iamri::ContinueCheck& should_continue) {
  if (options.max_instances < 0) {
    return absl::InvalidArgumentError(
        absl::StrFormat("max_instances must be >= 0, got %d", options.max_instances));
  }
  iamri::IdentifyOptions checked = options;
  checked.should_continue = should_continue;
  return checked;
}

absl::StatusOr<IdentificationEngine::Decoded> IdentificationEngine::Decode(
    const ImageInput& image, const std::vector<std::string>& template_ids,
    const iamri::IdentifyOptions& options, const iamri::ContinueCheck& should_continue) const {
  Decoded decoded;
  IAMRI_ASSIGN_OR_RETURN(decoded.options, Checked(options, should_continue));
  decoded.options.parallel_for = parallel_for_;
  IAMRI_ASSIGN_OR_RETURN(decoded.selection, Select(template_ids));
  IAMRI_RETURN_IF_ERROR(iamri::AskToContinue(should_continue));
  const Clock::time_point decode_start = Clock::now();
  IAMRI_ASSIGN_OR_RETURN(decoded.frame, DecodeImage(image, limits_));
  decoded.decode_ms = MillisecondsSince(decode_start);
  return decoded;
}

absl::StatusOr<iamri::IdentifyResult> IdentificationEngine::Run(
    const ImageInput& image, const std::vector<std::string>& template_ids,
    const iamri::IdentifyOptions& options, const iamri::ContinueCheck& should_continue) const {
  IAMRI_ASSIGN_OR_RETURN(const Decoded decoded,
                         Decode(image, template_ids, options, should_continue));
  const Selection& selection = decoded.selection;
  iamri::IdentifyResult result;
  if (selection.empty()) {  // Nothing registered: nothing to find.
    result.timings.decode_ms = decoded.decode_ms;
    return result;
  }
  IAMRI_RETURN_IF_ERROR(iamri::AskToContinue(should_continue));
  // The identifier's own Identify: extraction (with the options' check and parallel_for) and
  // matching, its timings and total_ms (decode excluded).
  IAMRI_ASSIGN_OR_RETURN(
      result, selection.index
                  ? identifier_->Identify(decoded.frame, *selection.index, decoded.options)
                  : identifier_->Identify(decoded.frame, selection.templates, decoded.options));
  result.timings.decode_ms = decoded.decode_ms;
  return result;
}

absl::StatusOr<iamri::TrackedFrame> IdentificationEngine::RunTracked(
    const ImageInput& image, const std::vector<std::string>& template_ids,
    const iamri::IdentifyOptions& options, const iamri::ContinueCheck& should_continue,
    iamri::Tracker* tracker) const {
  IAMRI_ASSIGN_OR_RETURN(const Decoded decoded,
                         Decode(image, template_ids, options, should_continue));
  const Selection& selection = decoded.selection;
  iamri::TrackedFrame tracked;
  if (!selection.empty()) {
    IAMRI_RETURN_IF_ERROR(iamri::AskToContinue(should_continue));
    IAMRI_ASSIGN_OR_RETURN(
        tracked, selection.index
                     ? tracker->Track(decoded.frame, *selection.index, decoded.options)
                     : tracker->Track(decoded.frame, selection.templates, decoded.options));
  }
  tracked.result.timings.decode_ms = decoded.decode_ms;
  return tracked;
}

absl::Status IdentificationEngine::IdentifyDeferred(const std::vector<std::string>& template_ids,
                                                   const iamri::IdentifyOptions& options,
                                                   const iamri::ContinueCheck& should_continue,
                                                   iamri::Tracker* tracker) const {
  absl::StatusOr<iamri::IdentifyOptions> checked = Checked(options, should_continue);
  if (checked.ok()) checked->parallel_for = nullptr;  // Background work: one thread.
  absl::StatusOr<Selection> selection =
      checked.ok() ? Select(template_ids) : absl::StatusOr<Selection>(checked.status());
  if (!selection.ok() || selection->empty()) {
    tracker->CancelDeferred();
    return selection.status();
  }
  return selection->index ? tracker->IdentifyDeferred(*selection->index, *checked)
                          : tracker->IdentifyDeferred(selection->templates, *checked);
}

absl::StatusOr<std::unique_ptr<iamri::Tracker>> IdentificationEngine::NewTracker(
    const iamri::TrackerOptions& options) const {
  return iamri::Tracker::Create(identifier_, options);
}

}  // namespace iamri::server
