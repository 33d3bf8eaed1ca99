// The stages every extractor shares in the benchmarks: pyramid, rBRIEF descriptors (core),
// Hamming matching with the §2.3 acceptance rule (core) and a robust homography estimator:
// IAMRI's improved RANSAC, or OpenCV's findHomography with RANSAC or USAC_MAGSAC on the same
// correspondences.
#ifndef IAMRI_BENCH_PIPELINE_H_
#define IAMRI_BENCH_PIPELINE_H_

#include <opencv2/core.hpp>
#include <string>
#include <vector>

#include "absl/status/statusor.h"
#include "absl/types/span.h"
#include "bench/extractors.h"
#include "core/descriptor.h"
#include "core/matching.h"
#include "core/robust_homography.h"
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

// Milliseconds since `start` (std::chrono::steady_clock).
double MillisecondsSince(int64_t start_ns);
int64_t NowNs();

// CPU time of the calling thread (CLOCK_THREAD_CPUTIME_ID), and milliseconds of it since `start`.
int64_t ThreadCpuNs();
double CpuMillisecondsSince(int64_t start_cpu_ns);

}  // namespace iamri::bench

#endif  // IAMRI_BENCH_PIPELINE_H_
