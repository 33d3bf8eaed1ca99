#include "client/json.h"

#include <charconv>
#include <cmath>
#include <cstdio>

#include "absl/strings/str_cat.h"

namespace iamri::cli {
namespace {

constexpr char kReplacement[] = "\xEF\xBF\xBD";  // U+FFFD in UTF-8.
constexpr unsigned char kFirstPrintable = 0x20;

// Length of the valid UTF-8 sequence starting at text[i], or 0.
size_t Utf8SequenceLength(std::string_view text, size_t i) {
  const unsigned char lead = static_cast<unsigned char>(text[i]);
  size_t length = 0;
  if (lead < 0x80) return 1;
  if ((lead & 0xE0) == 0xC0 && lead >= 0xC2)
    length = 2;
  else if ((lead & 0xF0) == 0xE0)
    length = 3;
  else if ((lead & 0xF8) == 0xF0 && lead <= 0xF4)
    length = 4;
  else
    return 0;
  if (i + length > text.size()) return 0;
  for (size_t k = 1; k < length; ++k) {
    if ((static_cast<unsigned char>(text[i + k]) & 0xC0) != 0x80) return 0;
  }
  return length;
}

std::string PointJson(double x, double y) {
  return absl::StrCat("[", JsonNumber(x), ",", JsonNumber(y), "]");
}

std::string NumbersJson(const double* values, int count) {
  std::string out = "[";
  for (int i = 0; i < count; ++i) absl::StrAppend(&out, i > 0 ? "," : "", JsonNumber(values[i]));
  return out + "]";
}

std::string PoseJson(const Pose& pose) {
  return absl::StrCat("{\"rotation\":", NumbersJson(pose.rotation.val, 9),
                      ",\"translation_mm\":", NumbersJson(pose.translation_mm.val, 3),
                      ",\"reprojection_px\":", JsonNumber(pose.reprojection_px),
                      ",\"ambiguous\":", pose.ambiguous ? "true" : "false", "}");
}

}  // namespace

std::string JsonString(std::string_view text) {
  std::string out = "\"";
  for (size_t i = 0; i < text.size();) {
    const char c = text[i];
    const unsigned char u = static_cast<unsigned char>(c);
    if (c == '"' || c == '\\') {
      out += '\\';
      out += c;
      ++i;
    } else if (c == '\n') {
      out += "\\n";
      ++i;
    } else if (c == '\t') {
      out += "\\t";
      ++i;
    } else if (c == '\r') {
      out += "\\r";
      ++i;
    } else if (u < kFirstPrintable) {
      char buffer[8];
      std::snprintf(buffer, sizeof(buffer), "\\u%04x", u);
      out += buffer;
      ++i;
    } else {
      const size_t length = Utf8SequenceLength(text, i);
      if (length == 0) {
        out += kReplacement;
        ++i;
      } else {
        out.append(text.substr(i, length));
        i += length;
      }
    }
  }
  out += '"';
  return out;
}

std::string JsonNumber(double value) {
  if (!std::isfinite(value)) return "null";
  char buffer[32];
  const auto [end, error] = std::to_chars(buffer, buffer + sizeof(buffer), value);
  if (error != std::errc()) return "null";
  return std::string(buffer, end);
}

std::string DetectionJson(const Detection& detection) {
  std::string homography;
  for (int i = 0; i < 9; ++i) {
    absl::StrAppend(&homography, i > 0 ? "," : "", JsonNumber(detection.homography.val[i]));
  }
  std::string corners;
  for (size_t i = 0; i < detection.outline.size(); ++i) {
    absl::StrAppend(&corners, i > 0 ? "," : "",
                    PointJson(detection.outline[i].x, detection.outline[i].y));
  }
  return absl::StrCat("{\"template_id\":", JsonString(detection.template_id),
                      ",\"found\":true,\"homography\":[", homography, "],\"corners\":[", corners,
                      "],\"center\":", PointJson(detection.center.x, detection.center.y),
                      ",\"matches\":", detection.matches, ",\"inliers\":", detection.inliers,
                      ",\"score\":", JsonNumber(detection.score),
                      detection.pose ? absl::StrCat(",\"pose\":", PoseJson(*detection.pose)) : "",
                      detection.track_id > 0
                          ? absl::StrCat(",\"track_id\":", detection.track_id,
                                         ",\"tracked\":", detection.tracked ? "true" : "false")
                          : "",
                      "}");
}

std::string TimingsJson(const StageTimings& t) {
  return absl::StrCat(
      "{\"decode\":", JsonNumber(t.decode_ms), ",\"pyramid\":", JsonNumber(t.pyramid_ms),
      ",\"fast\":", JsonNumber(t.fast_ms), ",\"quadtree\":", JsonNumber(t.quadtree_ms),
      ",\"enhancement\":", JsonNumber(t.enhancement_ms),
      ",\"descriptors\":", JsonNumber(t.descriptor_ms), ",\"matching\":", JsonNumber(t.matching_ms),
      ",\"ransac\":", JsonNumber(t.ransac_ms), ",\"second_look\":", JsonNumber(t.second_look_ms),
      ",\"tracking\":", JsonNumber(t.tracking_ms),
      ",\"total\":", JsonNumber(t.total_ms), "}");
}

std::string FrameResultJson(std::string_view frame, const IdentifyResult& result) {
  std::string detections;
  for (size_t i = 0; i < result.detections.size(); ++i) {
    absl::StrAppend(&detections, i > 0 ? "," : "", DetectionJson(result.detections[i]));
  }
  return absl::StrCat("{\"frame\":", JsonString(frame), ",\"ok\":true,\"detections\":[", detections,
                      "],\"timing_ms\":", TimingsJson(result.timings), "}");
}

std::string FrameErrorJson(std::string_view frame, std::string_view error) {
  return absl::StrCat("{\"frame\":", JsonString(frame),
                      ",\"ok\":false,\"error\":", JsonString(error), "}");
}

}  // namespace iamri::cli
