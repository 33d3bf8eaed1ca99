// The plain C++ form of the API's messages that the server and the client library share and
// the algorithm (core/) has no use for: what iamri.v1.TemplateInfo (template_service.proto)
// carries. The server's registry answers it, its gRPC adapter converts it, and the client
// library returns it; none of core/ includes this header.
#ifndef IAMRI_PROTO_IAMRI_TEMPLATE_INFO_H_
#define IAMRI_PROTO_IAMRI_TEMPLATE_INFO_H_

#include <cstdint>
#include <opencv2/core.hpp>
#include <optional>
#include <string>
#include <vector>

#include "core/types.h"

namespace iamri {

// A registered template as the server holds it and clients see it (the server's registry, the
// client library, the command line).
struct TemplateInfo {
  std::string id;
  std::string display_name;
  int64_t version = 0;  // 1 at registration, +1 per overwrite.
  int feature_count = 0;
  cv::Size image_size;               // Template image, pixels.
  std::vector<cv::Point2d> outline;  // Template pixels; the image rectangle when none was given.
  std::optional<PhysicalSize> physical_size;
  int64_t registered_unix_ms = 0;  // Registration of this version.
  // Only when asked for (GetTemplate with include_image): the 8-bit gray template image and its
  // features (template pixels; octave = pyramid level, response = Harris response).
  cv::Mat image;
  std::vector<cv::KeyPoint> keypoints;
};

}  // namespace iamri

#endif  // IAMRI_PROTO_IAMRI_TEMPLATE_INFO_H_
