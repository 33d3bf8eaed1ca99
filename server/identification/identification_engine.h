// Identification of one frame, start to end: resolve the templates, decode the image within
// limits, extract the frame's features, match against the templates. Knows no gRPC types; the
// caller runs it on a worker thread.
//
// Thread-safety: Run() is const and may be called from any number of threads at once.
#ifndef IAMRI_SERVER_IDENTIFICATION_ENGINE_H_
#define IAMRI_SERVER_IDENTIFICATION_ENGINE_H_

#include <memory>
#include <string>
#include <vector>

#include "absl/status/status.h"
#include "absl/status/statusor.h"
#include "core/identifier.h"
#include "core/tracker.h"
#include "server/identification/frame_decoder.h"
#include "server/store/template_registry.h"

namespace iamri::server {

// What to look for in a frame (iamri.v1.IdentifyOptions' ids): the templates of template_ids and
// the modules of module_ids with their faces' templates; every template and every module when
// both are empty.
struct Targets {
  std::vector<std::string> template_ids;
  std::vector<std::string> module_ids;
};

class IdentificationEngine {
 public:
  // `identifier` and `registry` must outlive the engine. `parallel_for` (may be empty) is how
  // Run and RunTracked split one frame's parts over threads (iamri::IdentifyOptions); never
  // IdentifyDeferred, whose background work must not take the workers.
  IdentificationEngine(const iamri::Identifier* identifier, const TemplateRegistry* registry,
                       const DecodeLimits& limits, iamri::ParallelFor parallel_for = {});

  // Identifies the templates and modules of `targets` in `image` (`options.max_instances` 0:
  // the identifier's default, which also caps it; options.modules is set from `targets`).
  // `should_continue` (may be empty: never stops) is asked before decoding and then inside the
  // pipeline (pyramid levels, templates, RANSAC rounds; see iamri::IdentifyOptions); a non-OK
  // answer stops the work and is returned. Errors: NotFound (unknown template or module),
  // InvalidArgument (bad parameters or image, see DecodeImage), core errors. timings.decode_ms
  // and timings.total_ms (decode excluded) are wall-clock milliseconds.
  absl::StatusOr<iamri::IdentifyResult> Run(const ImageInput& image, const Targets& targets,
                                            const iamri::IdentifyOptions& options,
                                            const iamri::ContinueCheck& should_continue) const;

  // The same for the next frame of the stream whose state is `tracker` (used by one frame at a
  // time): its modules are followed from the previous frames (core/tracker.h) and each
  // detection carries its track id and tracked flag. With the tracker's defer_full_frames, a
  // whole frame that is due is only flagged (TrackedFrame::full_frame_deferred), for
  // IdentifyDeferred.
  absl::StatusOr<iamri::TrackedFrame> RunTracked(const ImageInput& image, const Targets& targets,
                                                 const iamri::IdentifyOptions& options,
                                                 const iamri::ContinueCheck& should_continue,
                                                 iamri::Tracker* tracker) const;

  // The whole frame `tracker` deferred (iamri::Tracker::IdentifyDeferred), over the templates
  // and modules of `targets` as they are registered now. May run while the stream's next frames go
  // through RunTracked.
  absl::Status IdentifyDeferred(const Targets& targets, const iamri::IdentifyOptions& options,
                                const iamri::ContinueCheck& should_continue,
                                iamri::Tracker* tracker) const;

  // A tracker for one stream, over this engine's identifier. InvalidArgument for bad options.
  absl::StatusOr<std::unique_ptr<iamri::Tracker>> NewTracker(
      const iamri::TrackerOptions& options) const;

  const DecodeLimits& limits() const { return limits_; }

 private:
  // The templates to look for: the registry's index (every registered one), or those asked
  // for by id, kept alive by `snapshot` even if they are replaced meanwhile; and the modules.
  struct Selection {
    std::shared_ptr<const iamri::TemplateIndex> index;
    std::vector<std::shared_ptr<const RegisteredTemplate>> snapshot;
    std::vector<const iamri::Template*> templates;
    std::vector<std::shared_ptr<const Module>> modules;
    bool empty() const { return index ? index->templates().empty() : templates.empty(); }
  };
  absl::StatusOr<Selection> Select(const Targets& targets) const;
  // Keeps the modules whose every face's template is among `templates` (a module registered
  // after the index was taken waits for the next frame).
  static void KeepModulesOf(const std::vector<std::shared_ptr<const iamri::Template>>& templates,
                            std::vector<std::shared_ptr<const Module>>* modules);
  // What Run and RunTracked start with: the options checked (with parallel_for_), the
  // templates selected, the image decoded within limits (and its wall-clock milliseconds).
  struct Decoded {
    iamri::IdentifyOptions options;
    Selection selection;
    cv::Mat frame;
    double decode_ms = 0.0;
  };
  absl::StatusOr<Decoded> Decode(const ImageInput& image, const Targets& targets,
                                 const iamri::IdentifyOptions& options,
                                 const iamri::ContinueCheck& should_continue) const;
  // `options` checked, with `should_continue` as its continue check.
  static absl::StatusOr<iamri::IdentifyOptions> Checked(
      const iamri::IdentifyOptions& options, const iamri::ContinueCheck& should_continue);

  const iamri::Identifier* const identifier_;
  const TemplateRegistry* const registry_;
  const DecodeLimits limits_;
  const iamri::ParallelFor parallel_for_;
};

}  // namespace iamri::server

#endif  // IAMRI_SERVER_IDENTIFICATION_ENGINE_H_
