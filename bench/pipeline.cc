#include "bench/pipeline.h"

#include <time.h>

#include <chrono>
#include <opencv2/calib3d.hpp>
#include <utility>

#include "core/pyramid.h"

namespace iamri::bench {

int64_t NowNs() {
  return std::chrono::duration_cast<std::chrono::nanoseconds>(
             std::chrono::steady_clock::now().time_since_epoch())
      .count();
}

namespace {
constexpr double kNsPerMs = 1e6;
constexpr int64_t kNsPerS = 1000000000;
}  // namespace

double MillisecondsSince(int64_t start_ns) {
  return static_cast<double>(NowNs() - start_ns) / kNsPerMs;
}

int64_t ThreadCpuNs() {
  timespec t{};
  clock_gettime(CLOCK_THREAD_CPUTIME_ID, &t);
  return static_cast<int64_t>(t.tv_sec) * kNsPerS + t.tv_nsec;
}

double CpuMillisecondsSince(int64_t start_cpu_ns) {
  return static_cast<double>(ThreadCpuNs() - start_cpu_ns) / kNsPerMs;
}

absl::StatusOr<ExtractedFeatures> ExtractWith(const KeypointExtractor& extractor,
                                              const cv::Mat& gray,
                                              const DescriptorOptions& descriptor_options) {
  ExtractedFeatures out;
  out.features.image_size = gray.size();
  const int64_t begin = NowNs();
  const int64_t begin_cpu = ThreadCpuNs();
  absl::StatusOr<Pyramid> pyramid = BuildPyramid(gray, extractor.pyramid_options());
  if (!pyramid.ok()) return pyramid.status();
  out.times.pyramid_ms = MillisecondsSince(begin);
  int64_t start = NowNs();
  absl::StatusOr<std::vector<cv::KeyPoint>> keypoints = extractor.Detect(gray, *pyramid);
  if (!keypoints.ok()) return keypoints.status();
  out.times.detect_ms = MillisecondsSince(start);
  start = NowNs();
  out.features.keypoints = *std::move(keypoints);
  if (absl::Status status = ComputeDescriptors(*pyramid, descriptor_options,
                                               &out.features.keypoints, &out.features.descriptors);
      !status.ok()) {
    return status;
  }
  out.times.descriptor_ms = MillisecondsSince(start);
  out.times.total_ms = MillisecondsSince(begin);
  out.times.cpu_ms = CpuMillisecondsSince(begin_cpu);
  return out;
}

std::vector<Correspondence> MatchFeatures(const Features& template_features,
                                          const Features& frame_features,
                                          const MatchingOptions& options) {
  if (template_features.descriptors.empty() || frame_features.descriptors.empty()) return {};
  const std::vector<Match> matches =
      MatchDescriptors(template_features.descriptors, frame_features.descriptors,
                       /*candidates_per_feature=*/1, options);
  return MakeCorrespondences(template_features.keypoints, frame_features.keypoints, matches);
}

std::string EstimatorName(Estimator estimator) {
  switch (estimator) {
    case Estimator::kImprovedRansac:
      return "improved-RANSAC";
    case Estimator::kRansac:
      return "RANSAC-2000";
    case Estimator::kMagsac:
      return "MAGSAC";
  }
  return "unknown";
}

namespace {

// Four point pairs determine a homography.
constexpr int kMinimalSample = 4;

EstimateResult EstimateOpenCv(int method, int iterations, double confidence,
                              absl::Span<const Correspondence> correspondences,
                              absl::Span<const cv::Point2d> outline,
                              const RobustHomographyOptions& improved) {
  EstimateResult result;
  if (static_cast<int>(correspondences.size()) < kMinimalSample) return result;
  std::vector<cv::Point2f> from;
  std::vector<cv::Point2f> to;
  for (const Correspondence& c : correspondences) {
    from.push_back(c.template_pt);
    to.push_back(c.frame_pt);
  }
  cv::Mat mask;
  cv::Mat h;
  try {
    h = cv::findHomography(from, to, method, improved.inlier_threshold_px, mask, iterations,
                           confidence);
  } catch (const cv::Exception&) {
    return result;  // A degenerate input is "not found", as for the improved RANSAC.
  }
  if (h.empty()) return result;
  cv::Matx33d homography(h);
  if (homography(2, 2) != 0.0) homography *= 1.0 / homography(2, 2);
  for (int i = 0; i < mask.rows; ++i) {
    if (mask.at<unsigned char>(i) != 0) result.inliers.push_back(i);
  }
  result.homography = homography;
  result.found =
      static_cast<int>(result.inliers.size()) >= improved.min_inliers &&
      IsPlausibleHomography(homography, outline, improved.min_area_px2, improved.max_side_scale);
  if (!result.found) result.inliers.clear();
  return result;
}

}  // namespace

EstimateResult Estimate(Estimator estimator, absl::Span<const Correspondence> correspondences,
                        absl::Span<const cv::Point2d> outline, const EstimatorOptions& options) {
  const int64_t start = NowNs();
  EstimateResult result;
  switch (estimator) {
    case Estimator::kImprovedRansac: {
      absl::StatusOr<HomographyEstimate> estimate =
          EstimateHomography(correspondences, outline, options.improved);
      if (estimate.ok()) {
        result.found = true;
        result.homography = estimate->homography;
        result.inliers = std::move(estimate->inliers);
      }
      break;
    }
    case Estimator::kRansac:
      result = EstimateOpenCv(cv::RANSAC, options.ransac_iterations, options.ransac_confidence,
                              correspondences, outline, options.improved);
      break;
    case Estimator::kMagsac:
      result = EstimateOpenCv(cv::USAC_MAGSAC, options.magsac_iterations, options.magsac_confidence,
                              correspondences, outline, options.improved);
      break;
  }
  result.ms = MillisecondsSince(start);
  return result;
}

}  // namespace iamri::bench
