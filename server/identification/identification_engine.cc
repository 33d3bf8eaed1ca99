#include "server/identification/identification_engine.h"

#include <algorithm>
#include <memory>
#include <utility>

#include "absl/container/flat_hash_set.h"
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
    const Targets& targets) const {
  // Every registered template is searched through the registry's index; templates asked for
  // by id are identified one by one.
  Selection selection;
  if (targets.template_ids.empty() && targets.module_ids.empty()) {
    selection.index = registry_->Index();
    IAMRI_ASSIGN_OR_RETURN(selection.modules, registry_->ResolveModules({}));
    KeepModulesOf(selection.index->templates(), &selection.modules);
    return selection;
  }
  std::vector<std::string> template_ids = targets.template_ids;
  if (!targets.module_ids.empty()) {
    IAMRI_ASSIGN_OR_RETURN(selection.modules, registry_->ResolveModules(targets.module_ids));
    for (const auto& module : selection.modules) {
      for (const ModuleFace& face : module->faces) template_ids.push_back(face.template_id);
    }
  }
  IAMRI_ASSIGN_OR_RETURN(selection.snapshot, registry_->Resolve(template_ids));
  selection.templates.reserve(selection.snapshot.size());
  for (const auto& entry : selection.snapshot) {
    selection.templates.push_back(entry->prepared.get());
  }
  return selection;
}

void IdentificationEngine::KeepModulesOf(
    const std::vector<std::shared_ptr<const iamri::Template>>& templates,
    std::vector<std::shared_ptr<const Module>>* modules) {
  absl::flat_hash_set<absl::string_view> held;
  for (const auto& t : templates) held.insert(t->id);
  modules->erase(std::remove_if(modules->begin(), modules->end(),
                                [&](const std::shared_ptr<const Module>& module) {
                                  for (const ModuleFace& face : module->faces) {
                                    if (!held.contains(face.template_id)) return true;
                                  }
                                  return false;
                                }),
                 modules->end());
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
    const ImageInput& image, const Targets& targets, const iamri::IdentifyOptions& options,
    const iamri::ContinueCheck& should_continue) const {
  Decoded decoded;
  IAMRI_ASSIGN_OR_RETURN(decoded.options, Checked(options, should_continue));
  decoded.options.parallel_for = parallel_for_;
  IAMRI_ASSIGN_OR_RETURN(decoded.selection, Select(targets));
  decoded.options.modules = decoded.selection.modules;
  IAMRI_RETURN_IF_ERROR(iamri::AskToContinue(should_continue));
  const Clock::time_point decode_start = Clock::now();
  IAMRI_ASSIGN_OR_RETURN(decoded.frame, DecodeImage(image, limits_));
  decoded.decode_ms = MillisecondsSince(decode_start);
  return decoded;
}

absl::StatusOr<iamri::IdentifyResult> IdentificationEngine::Run(
    const ImageInput& image, const Targets& targets, const iamri::IdentifyOptions& options,
    const iamri::ContinueCheck& should_continue) const {
  IAMRI_ASSIGN_OR_RETURN(const Decoded decoded, Decode(image, targets, options, should_continue));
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
    const ImageInput& image, const Targets& targets, const iamri::IdentifyOptions& options,
    const iamri::ContinueCheck& should_continue, iamri::Tracker* tracker) const {
  IAMRI_ASSIGN_OR_RETURN(const Decoded decoded, Decode(image, targets, options, should_continue));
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

absl::Status IdentificationEngine::IdentifyDeferred(const Targets& targets,
                                                    const iamri::IdentifyOptions& options,
                                                    const iamri::ContinueCheck& should_continue,
                                                    iamri::Tracker* tracker) const {
  absl::StatusOr<iamri::IdentifyOptions> checked = Checked(options, should_continue);
  if (checked.ok()) checked->parallel_for = nullptr;  // Background work: one thread.
  absl::StatusOr<Selection> selection =
      checked.ok() ? Select(targets) : absl::StatusOr<Selection>(checked.status());
  if (!selection.ok() || selection->empty()) {
    tracker->CancelDeferred();
    return selection.status();
  }
  checked->modules = selection->modules;
  return selection->index ? tracker->IdentifyDeferred(*selection->index, *checked)
                          : tracker->IdentifyDeferred(selection->templates, *checked);
}

absl::StatusOr<std::unique_ptr<iamri::Tracker>> IdentificationEngine::NewTracker(
    const iamri::TrackerOptions& options) const {
  return iamri::Tracker::Create(identifier_, options);
}

}  // namespace iamri::server
