// Plain data types shared by the stages of the IAMRI pipeline.
//
// Coordinate conventions: image pixels with x to the right, y down, origin at the centre of the
// top-left pixel. "Level coordinates" are pixels of one pyramid level; "image coordinates" are
// pixels of the input image (pyramid level 0). A pyramid level k is the input scaled by 1/T^k.
// Angles are degrees in [0, 360), measured from +x towards +y (clockwise on screen), the
// convention of cv::KeyPoint::angle.
#ifndef IAMRI_CORE_TYPES_H_
#define IAMRI_CORE_TYPES_H_

#include <cstdint>
#include <opencv2/core.hpp>
#include <optional>
#include <string>
#include <vector>

namespace iamri {

// A corner found on one pyramid level, in level coordinates.
struct LevelCorner {
  cv::Point2f pt;
  float fast_score = 0.0f;  // Sum of the segment-test excesses over the threshold (gray levels).
  float harris = 0.0f;      // Harris response (k = 0.04) on a 7x7 window.
  float angle = 0.0f;       // Intensity-centroid orientation, degrees.
  bool enhanced = false;    // Found in an enhanced node (§2.2), on its enhanced pixels.
};

// Features of one image: keypoints in image coordinates (cv::KeyPoint::octave holds the
// pyramid level, ::size the patch diameter in image pixels, ::response the Harris response)
// and their 256-bit rBRIEF descriptors, one 32-byte CV_8U row per keypoint.
struct Features {
  cv::Size image_size;
  // The 8-bit gray image the features were extracted from (a frame's shares the caller's
  // pixels; empty in a prepared template, which keeps only the pyramid levels the refinement
  // uses). Used by the photometric refinement and the second look.
  cv::Mat image;
  std::vector<cv::KeyPoint> keypoints;
  cv::Mat descriptors;
};

// A putative match between a template keypoint and a frame keypoint.
struct Match {
  int template_index = 0;
  int frame_index = 0;
  int distance = 0;  // Hamming distance in bits, 0..256.
};

// Wall-clock milliseconds spent per stage; stages that did not run stay 0.
struct StageTimings {
  double queue_ms = 0.0;   // Filled by the server: time the frame waited for a worker.
  double decode_ms = 0.0;  // Filled by callers that decode images (server, CLI).
  double pyramid_ms = 0.0;
  double fast_ms = 0.0;  // Adaptive-threshold FAST, orientation and Harris response.
  double quadtree_ms = 0.0;
  double enhancement_ms = 0.0;  // Includes the re-detection in enhanced nodes.
  double descriptor_ms = 0.0;
  double matching_ms = 0.0;
  double ransac_ms = 0.0;  // Improved RANSAC, refinement, outline and centre.
  double second_look_ms = 0.0;  // Everything done in candidate regions (core/second_look.h).
  double total_ms = 0.0;
};

// A template (robot module) found in a frame.
struct Detection {
  std::string template_id;
  // Maps template pixels to frame pixels: s * [x' y' 1]^T = H [x y 1]^T, normalised to h33 = 1.
  cv::Matx33d homography = cv::Matx33d::eye();
  std::vector<cv::Point2d> outline;  // Template outline mapped into the frame, frame pixels.
  cv::Point2d center;                // Centroid of `outline` (eqs. 11-12), frame pixels.
  int matches = 0;                   // Putative matches considered for this template.
  int inliers = 0;                   // Matches consistent with `homography`.
  double score = 0.0;                // Confidence in [0, 1]; see IdentifierOptions.
  // Inlier correspondences (template pixel, frame pixel); filled when requested.
  std::vector<std::pair<cv::Point2f, cv::Point2f>> inlier_pairs;
};

// What to look for in a frame (Identifier::Identify). The server and the clients extend it with
// the template ids to look for (client::IdentifyOptions, iamri.v1.IdentifyOptions).
struct IdentifyOptions {
  // Instances per template; 0 uses IdentifierOptions::max_instances. Capped by it.
  int max_instances = 0;
  // Fill Detection::inlier_pairs.
  bool include_inlier_pairs = false;
};

// The answer to one frame (Identifier::Identify, the server, the client library).
struct IdentifyResult {
  // Per template in the given (or index) order, best score first.
  std::vector<Detection> detections;
  StageTimings timings;
  int frame_features = 0;  // Features extracted from the frame.
  // Templates identified one by one: all given, or the candidates of a template index.
  int identified_templates = 0;
};

// Physical size of a module's template face, millimetres.
struct PhysicalSize {
  double width_mm = 0.0;
  double height_mm = 0.0;
};

// A registered template as a template store holds it and clients see it (the server's registry,
// the client library, the command line).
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

#endif  // IAMRI_CORE_TYPES_H_
