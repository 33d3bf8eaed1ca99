// The stages every extractor shares in the benchmarks: pyramid, rBRIEF descriptors (core),
// Hamming matching with the §2.3 acceptance rule (core) and a robust homography estimator:
// IAMRI's improved RANSAC, or OpenCV's findHomography with RANSAC or USAC_MAGSAC on the same
// correspondences.
#ifndef IAMRI_BENCH_PIPELINE_H_
#define IAMRI_BENCH_PIPELINE_H_

#include <cstdint>
#include <opencv2/core.hpp>
#include <opencv2/features2d.hpp>
#include <optional>
#include <string>
#include <utility>
#include <vector>

#include "absl/status/statusor.h"
#include "absl/types/span.h"
#include "bench/extractors.h"
#include "core/descriptor.h"
#include "core/matching.h"
#include "core/robust_homography.h"
#include "core/timing.h"
#include "core/types.h"

namespace iamri::bench {

// Milliseconds of one extraction: wall-clock per stage and in total, and the CPU time of the
// calling thread in total (the steadier figure on a shared machine; everything runs on it).
struct ExtractionTimes {
  double pyramid_ms = 0.0;
  double detect_ms = 0.0;
  double descriptor_ms = 0.0;
  double total_ms = 0.0;
  double cpu_ms = 0.0;
};

struct ExtractedFeatures {
  Features features;
  ExtractionTimes times;
};

// Pyramid (the extractor's options), keypoints, then shared descriptors. `gray` is CV_8UC1.
absl::StatusOr<ExtractedFeatures> ExtractWith(const KeypointExtractor& extractor,
                                              const cv::Mat& gray,
                                              const DescriptorOptions& descriptor_options = {});

// Matches template -> frame features (one candidate per template feature) and packs them as
// correspondences for the estimators with core's MakeCorrespondences (positions, angles,
// levels and patch sizes: the improved RANSAC's spatial vote needs the sizes for the scale).
std::vector<Correspondence> MatchFeatures(const Features& template_features,
                                          const Features& frame_features,
                                          const MatchingOptions& options = {});

enum class Estimator { kImprovedRansac, kRansac, kMagsac };

inline constexpr Estimator kAllEstimators[] = {Estimator::kImprovedRansac, Estimator::kRansac,
                                               Estimator::kMagsac};

// "improved-RANSAC", "RANSAC-2000", "MAGSAC".
std::string EstimatorName(Estimator estimator);

struct EstimatorOptions {
  // IAMRI's improved RANSAC (core defaults: 10 iterations, 3 px). Its inlier threshold, minimum
  // inlier count and plausibility checks are also applied to OpenCV's estimators, so that a
  // "found" model means the same for all three.
  RobustHomographyOptions improved;
  // cv::findHomography(RANSAC): iterations (issue 3: 2000) and confidence (OpenCV's default).
  int ransac_iterations = 2000;
  double ransac_confidence = 0.995;
  // cv::findHomography(USAC_MAGSAC): the same iteration cap and confidence.
  int magsac_iterations = 2000;
  double magsac_confidence = 0.995;
};

struct EstimateResult {
  bool found = false;
  cv::Matx33d homography = cv::Matx33d::eye();  // Template -> frame.
  std::vector<int> inliers;                     // Kept correspondences (empty if not found).
  double ms = 0.0;
};

// Runs one estimator. `outline` is the template outline (template pixels) for the plausibility
// check.
EstimateResult Estimate(Estimator estimator, absl::Span<const Correspondence> correspondences,
                        absl::Span<const cv::Point2d> outline, const EstimatorOptions& options);

// ------------------------------------------------------------------ anchors (issue 8)
//
// OpenCV's own detectors as anchors for the envelope sets, several instances per template:
//   SIFT + MAGSAC: cv::SIFT with its default parameters, cv::findHomography(USAC_MAGSAC);
//   ORB + RANSAC:  cv::ORB with 2000 features (IAMRI's frame budget) and its other defaults,
//                  cv::findHomography(RANSAC).
// Matching runs from the frame to each template: every frame feature takes its two nearest
// template features (L2 for SIFT, Hamming for ORB) and is kept when the nearest is closer than
// `ratio` times the second (Lowe's test). Matching that way round keeps the matches of every
// instance of a template: from the template side, two instances would give each template
// feature two equally near frame features and the ratio test would drop both. Then, per
// template, up to `max_instances` times: fit a homography on the remaining matches; stop unless
// it has min_inliers inliers and maps the template's outline to a plausible quadrilateral
// (core's IsPlausibleHomography); otherwise report it and drop its inliers and every match whose
// frame point lies inside its outline.

// Lowe's ratio test: each descriptor of `query` with its nearest neighbour among `train`
// (cv::BFMatcher with `norm`, two nearest), kept when the nearest is closer than `ratio` times the
// second; the matched keypoints' points are appended, query side to *query_pts, train side to
// *train_pts.
void RatioTestMatches(const std::vector<cv::KeyPoint>& query_keypoints,
                      const cv::Mat& query_descriptors,
                      const std::vector<cv::KeyPoint>& train_keypoints,
                      const cv::Mat& train_descriptors, int norm, double ratio,
                      std::vector<cv::Point2f>* query_pts, std::vector<cv::Point2f>* train_pts);

struct AnchorOptions {
  double ratio = 0.8;
  // Reprojection threshold of cv::findHomography, frame px (OpenCV's default, 3).
  double threshold_px = 3.0;
  // Iteration cap and confidence. Above OpenCV's defaults (2000, 0.995): a module 64-165 px
  // wide has some 15-40 inliers among a few hundred ratio-test matches, and with 2000 iterations
  // whether it is found was a matter of the random draw (9 to 19 of 20 on env_far between
  // draws).
  int max_iterations = 20000;
  double confidence = 0.999;
  // OpenCV's estimators draw from cv::theRNG(); it is reset to this seed before every fit so
  // that a result does not depend on what ran before in the process.
  uint64_t seed = 0x5eed;
  int min_inliers = 10;
  int max_instances = 4;
  // Plausibility: minimal outline area (frame px^2) and side-scale bound. The bound is wider
  // than the core's 20, because the envelope shows 1500 px templates 64 px wide (1/23) and
  // tilted by 45 degrees on top.
  double min_area_px2 = 100.0;
  double max_side_scale = 50.0;
  // cv::ORB's feature budget (frames and templates).
  int orb_features = 2000;
};

struct AnchorDetection {
  std::string template_name;
  // Template -> frame (through a fisheye: -> the rectified image, SetFisheye).
  cv::Matx33d homography = cv::Matx33d::eye();
  std::vector<cv::Point2d> outline;  // Frame pixels.
  // PolygonCentroid of the outline (through a fisheye: of the rectified outline, then
  // distorted into the frame).
  cv::Point2d center;
  int inliers = 0;
  // The inliers: template pixel, frame point as fitted (rectified through a fisheye).
  std::vector<std::pair<cv::Point2f, cv::Point2f>> inlier_pairs;
};

class AnchorDetector {
 public:
  enum class Kind { kSiftMagsac, kOrbRansac };

  AnchorDetector(Kind kind, const AnchorOptions& options = {});

  // Extracts a template's features once (8-bit gray).
  void AddTemplate(const std::string& name, const cv::Mat& gray);

  // The frames come through an equidistant fisheye (cv::fisheye's model, camera matrix `k`,
  // coefficients `d`): the matched frame points are undistorted with cv::fisheye before the
  // fit, which is made in the rectified image (the pinhole of the same `k`); outlines and
  // centres are distorted back into the frame.
  void SetFisheye(const cv::Matx33d& k, const cv::Vec4d& d);
  // Every instance of every template in `frame` (8-bit gray).
  std::vector<AnchorDetection> Detect(const cv::Mat& frame) const;

 private:
  struct Prepared {
    std::string name;
    std::vector<cv::KeyPoint> keypoints;
    cv::Mat descriptors;
    std::vector<cv::Point2d> outline;  // Template pixels.
  };

  void DetectInstances(const Prepared& t, std::vector<cv::Point2f> template_pts,
                       std::vector<cv::Point2f> frame_pts,
                       std::vector<AnchorDetection>* out) const;

  // Frame pixels of rectified points (SetFisheye).
  std::vector<cv::Point2d> Distort(const std::vector<cv::Point2d>& rectified) const;

  Kind kind_;
  AnchorOptions options_;
  std::optional<std::pair<cv::Matx33d, cv::Vec4d>> fisheye_;
  cv::Ptr<cv::Feature2D> features_;
  std::vector<Prepared> templates_;
};

// Wall-clock time: Clock and MillisecondsSince of core/timing.h.

// CPU time of the calling thread (CLOCK_THREAD_CPUTIME_ID), and milliseconds of it since `start`.
int64_t ThreadCpuNs();
double CpuMillisecondsSince(int64_t start_cpu_ns);

}  // namespace iamri::bench

#endif  // IAMRI_BENCH_PIPELINE_H_
