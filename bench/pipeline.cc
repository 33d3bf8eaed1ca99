#include "bench/pipeline.h"

#include <time.h>

#include <opencv2/calib3d.hpp>
#include <utility>

#include "core/outline.h"
#include "core/pyramid.h"

namespace iamri::bench {

namespace {
constexpr double kNsPerMs = 1e6;
constexpr int64_t kNsPerS = 1000000000;
}  // namespace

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
  const Clock::time_point begin = Clock::now();
  const int64_t begin_cpu = ThreadCpuNs();
  absl::StatusOr<Pyramid> pyramid = BuildPyramid(gray, extractor.pyramid_options());
  if (!pyramid.ok()) return pyramid.status();
  out.times.pyramid_ms = MillisecondsSince(begin);
  Clock::time_point start = Clock::now();
  absl::StatusOr<std::vector<cv::KeyPoint>> keypoints = extractor.Detect(gray, *pyramid);
  if (!keypoints.ok()) return keypoints.status();
  out.times.detect_ms = MillisecondsSince(start);
  start = Clock::now();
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
  const Clock::time_point start = Clock::now();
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

AnchorDetector::AnchorDetector(Kind kind, const AnchorOptions& options)
    : kind_(kind), options_(options) {
  if (kind == Kind::kSiftMagsac) {
    features_ = cv::SIFT::create();
  } else {
    features_ = cv::ORB::create(options.orb_features);
  }
}

void AnchorDetector::AddTemplate(const std::string& name, const cv::Mat& gray) {
  Prepared t;
  t.name = name;
  t.outline = RectangleOutline(gray.size());
  features_->detectAndCompute(gray, cv::noArray(), t.keypoints, t.descriptors);
  templates_.push_back(std::move(t));
}

void RatioTestMatches(const std::vector<cv::KeyPoint>& query_keypoints,
                      const cv::Mat& query_descriptors,
                      const std::vector<cv::KeyPoint>& train_keypoints,
                      const cv::Mat& train_descriptors, int norm, double ratio,
                      std::vector<cv::Point2f>* query_pts, std::vector<cv::Point2f>* train_pts) {
  constexpr int kNeighbours = 2;
  if (query_descriptors.empty() || train_descriptors.rows < kNeighbours) return;
  std::vector<std::vector<cv::DMatch>> knn;
  cv::BFMatcher(norm).knnMatch(query_descriptors, train_descriptors, knn, kNeighbours);
  for (const std::vector<cv::DMatch>& m : knn) {
    if (m.size() == kNeighbours && m[0].distance < ratio * m[1].distance) {
      query_pts->push_back(query_keypoints[m[0].queryIdx].pt);
      train_pts->push_back(train_keypoints[m[0].trainIdx].pt);
    }
  }
}

void AnchorDetector::SetFisheye(const cv::Matx33d& k, const cv::Vec4d& d) {
  fisheye_ = std::make_pair(k, d);
}

std::vector<cv::Point2d> AnchorDetector::Distort(const std::vector<cv::Point2d>& rectified) const {
  const auto& [k, d] = *fisheye_;
  std::vector<cv::Point2d> normalized;
  for (const cv::Point2d& p : rectified) {
    normalized.emplace_back((p.x - k(0, 2)) / k(0, 0), (p.y - k(1, 2)) / k(1, 1));
  }
  std::vector<cv::Point2d> out;
  if (!normalized.empty()) cv::fisheye::distortPoints(normalized, out, k, d);
  return out;
}

std::vector<AnchorDetection> AnchorDetector::Detect(const cv::Mat& frame) const {
  std::vector<cv::KeyPoint> keypoints;
  cv::Mat descriptors;
  features_->detectAndCompute(frame, cv::noArray(), keypoints, descriptors);
  std::vector<AnchorDetection> out;
  if (descriptors.empty()) return out;
  const int norm = kind_ == Kind::kSiftMagsac ? cv::NORM_L2 : cv::NORM_HAMMING;
  for (const Prepared& t : templates_) {
    std::vector<cv::Point2f> template_pts;
    std::vector<cv::Point2f> frame_pts;
    RatioTestMatches(keypoints, descriptors, t.keypoints, t.descriptors, norm, options_.ratio,
                     &frame_pts, &template_pts);
    if (frame_pts.empty()) continue;
    const size_t first = out.size();
    if (fisheye_) {
      std::vector<cv::Point2f> rectified;
      cv::fisheye::undistortPoints(frame_pts, rectified, fisheye_->first, fisheye_->second,
                                   cv::noArray(), fisheye_->first);
      frame_pts = std::move(rectified);
    }
    DetectInstances(t, std::move(template_pts), std::move(frame_pts), &out);
    if (!fisheye_) continue;
    for (size_t i = first; i < out.size(); ++i) {
      out[i].center = Distort({out[i].center}).front();
      out[i].outline = Distort(out[i].outline);
    }
  }
  return out;
}

void AnchorDetector::DetectInstances(const Prepared& t, std::vector<cv::Point2f> template_pts,
                                     std::vector<cv::Point2f> frame_pts,
                                     std::vector<AnchorDetection>* out) const {
  const int method = kind_ == Kind::kSiftMagsac ? cv::USAC_MAGSAC : cv::RANSAC;
  for (int instance = 0; instance < options_.max_instances; ++instance) {
    if (static_cast<int>(frame_pts.size()) < std::max(kMinimalSample, options_.min_inliers)) {
      return;
    }
    cv::Mat mask;
    cv::Mat h;
    cv::theRNG() = cv::RNG(options_.seed);
    try {
      h = cv::findHomography(template_pts, frame_pts, method, options_.threshold_px, mask,
                             options_.max_iterations, options_.confidence);
    } catch (const cv::Exception&) {
      return;  // Degenerate input: nothing more to find.
    }
    if (h.empty() || cv::countNonZero(mask) < options_.min_inliers) return;
    AnchorDetection d;
    d.template_name = t.name;
    d.homography = cv::Matx33d(h);
    if (!IsPlausibleHomography(d.homography, t.outline, options_.min_area_px2,
                               options_.max_side_scale)) {
      return;
    }
    d.outline = MapPoints(d.homography, t.outline);
    d.center = PolygonCentroid(d.outline);
    d.inliers = cv::countNonZero(mask);
    for (size_t i = 0; i < frame_pts.size(); ++i) {
      if (mask.at<unsigned char>(static_cast<int>(i)) != 0) {
        d.inlier_pairs.emplace_back(template_pts[i], frame_pts[i]);
      }
    }
    // Keep only the matches outside this instance that were not its inliers.
    size_t kept = 0;
    for (size_t i = 0; i < frame_pts.size(); ++i) {
      if (mask.at<unsigned char>(static_cast<int>(i)) != 0 ||
          ConvexContains(d.outline, cv::Point2d(frame_pts[i]))) {
        continue;
      }
      template_pts[kept] = template_pts[i];
      frame_pts[kept] = frame_pts[i];
      ++kept;
    }
    template_pts.resize(kept);
    frame_pts.resize(kept);
    out->push_back(std::move(d));
  }
}

}  // namespace iamri::bench
