// A prepared template (Identifier::PrepareTemplate makes one): what the stages that work on
// templates (pose, module pose, the template index) read, in a header below the identifier's.
#ifndef IAMRI_CORE_TEMPLATE_H_
#define IAMRI_CORE_TEMPLATE_H_

#include <cstdint>
#include <opencv2/core.hpp>
#include <optional>
#include <string>
#include <vector>

#include "core/pyramid.h"
#include "core/template_views.h"
#include "core/types.h"

namespace iamri {

// A prepared template; immutable and cheap to share by pointer.
struct Template {
  std::string id;
  // Set by the owner after PrepareTemplate (the server's registry: TemplateInfo::version, the
  // store's version of the id); 0 when no registry holds the template. Copied into detections.
  int64_t version = 0;
  cv::Size image_size;
  std::vector<cv::Point2d> outline;  // Template pixels; the image rectangle unless given.
  Features features;
  // The features of its views (IdentifierOptions::template_views), each in its view's pixels.
  std::vector<ViewFeatures> views;
  Pyramid pyramid;  // The template's pyramid, for the photometric refinement.
  // The face the image shows, when known (set by the caller after PrepareTemplate): needed for
  // poses (core/pose.h).
  std::optional<PhysicalSize> physical_size;
};

}  // namespace iamri

#endif  // IAMRI_CORE_TEMPLATE_H_
