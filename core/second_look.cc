#include "core/second_look.h"

#include <algorithm>
#include <cmath>
#include <map>
#include <numeric>
#include <tuple>
#include <opencv2/imgproc.hpp>

#include "absl/strings/str_cat.h"
#include "core/cv_guard.h"
#include "core/outline.h"

namespace iamri {
namespace {

// Region extraction: features in the region, and pyramid levels. The region is already resized
// to the predicted module scale, so a few levels cover the error of that prediction; the
// template pyramid covers the rest.
constexpr int kRegionFeatures = 1000;
constexpr int kRegionLevels = 3;
// Regions smaller than this (either side, pixels after resizing) cannot hold a detection.
constexpr int kMinRegionSidePx = 64;

constexpr double kFullTurnDegrees = 360.0;

// A similarity vote: bins of log2 scale, rotation and centre position.
struct BinKey {
  int scale = 0;
  int rotation = 0;
  long long x = 0;
  long long y = 0;
  bool operator<(const BinKey& o) const {
    return std::tie(scale, rotation, x, y) < std::tie(o.scale, o.rotation, o.x, o.y);
  }
};

struct Vote {
  BinKey key;
  cv::Point2d center;     // Predicted module centre, frame pixels.
  double diameter = 0.0;  // Predicted module diameter, frame pixels.
};

double PositionBin(int scale_bin, double template_diameter, const SecondLookOptions& options) {
  const double bin_scale = std::exp2((scale_bin + 0.5) * options.scale_bin_octaves);
  return std::max(1.0, options.position_bin_fraction * bin_scale * template_diameter);
}

Vote CastVote(const Correspondence& c, const cv::Point2d& reference, double template_diameter,
              const SecondLookOptions& options) {
  double rotation = std::fmod(c.frame_angle - c.template_angle, kFullTurnDegrees);
  if (rotation < 0.0) rotation += kFullTurnDegrees;
  const double scale = CorrespondenceScale(c);
  Vote vote;
  vote.center = PredictedReference(c, rotation, reference);
  vote.diameter = scale * template_diameter;
  vote.key.scale = static_cast<int>(std::floor(std::log2(scale) / options.scale_bin_octaves));
  vote.key.rotation =
      static_cast<int>(rotation / options.rotation_bin_degrees) % RotationBins(options);
  // Position bins sized for the centre of the scale bin, so that all votes of a bin share them.
  const double bin = PositionBin(vote.key.scale, template_diameter, options);
  vote.key.x = static_cast<long long>(std::floor(vote.center.x / bin));
  vote.key.y = static_cast<long long>(std::floor(vote.center.y / bin));
  return vote;
}

// The votes within one bin of `key` in every dimension (rotation circular).
std::vector<int> Neighbourhood(const std::vector<Vote>& votes, const BinKey& key,
                               const SecondLookOptions& options) {
  const int bins = RotationBins(options);
  std::vector<int> members;
  for (int i = 0; i < static_cast<int>(votes.size()); ++i) {
    const BinKey& k = votes[i].key;
    const int turn = (k.rotation - key.rotation + bins) % bins;
    if (std::abs(k.scale - key.scale) <= 1 && std::min(turn, bins - turn) <= 1 &&
        std::abs(k.x - key.x) <= 1 && std::abs(k.y - key.y) <= 1) {
      members.push_back(i);
    }
  }
  return members;
}

// Several template features may match one frame feature; a cluster counts it once.
int DistinctFramePoints(absl::Span<const Correspondence> correspondences,
                        const std::vector<int>& voters, const std::vector<int>& members) {
  std::vector<std::pair<float, float>> points;
  points.reserve(members.size());
  for (int i : members) {
    const cv::Point2f& p = correspondences[voters[i]].frame_pt;
    points.emplace_back(p.x, p.y);
  }
  std::sort(points.begin(), points.end());
  return static_cast<int>(std::unique(points.begin(), points.end()) - points.begin());
}

// Votes a neighbourhood of `key` would receive if the votes of its scale and rotation bins
// fell uniformly over the frame.
double ExpectedRandomVotes(const std::map<std::pair<int, int>, int>& slabs, const BinKey& key,
                           double template_diameter, double frame_area,
                           const SecondLookOptions& options) {
  const int bins = RotationBins(options);
  double expected = 0.0;
  for (int ds = -1; ds <= 1; ++ds) {
    const double side = 3.0 * PositionBin(key.scale + ds, template_diameter, options);
    for (int dr = -1; dr <= 1; ++dr) {
      const auto it = slabs.find({key.scale + ds, (key.rotation + dr + bins) % bins});
      if (it != slabs.end()) expected += it->second * std::min(1.0, side * side / frame_area);
    }
  }
  return expected;
}

double Median(std::vector<double> values) {
  const size_t middle = values.size() / 2;
  std::nth_element(values.begin(), values.begin() + middle, values.end());
  return values[middle];
}

}  // namespace

int RotationBins(const SecondLookOptions& options) {
  return std::max(1, static_cast<int>(std::lround(kFullTurnDegrees / options.rotation_bin_degrees)));
}

ExtractorOptions SecondLookOptions::DefaultRegionExtraction() {
  ExtractorOptions options;
  options.num_features = kRegionFeatures;
  options.pyramid.num_levels_override = kRegionLevels;
  return options;
}

absl::Status SecondLookOptions::Validate() const {
  if (min_votes < 2) {
    return absl::InvalidArgumentError(
        absl::StrCat("second_look.min_votes must be >= 2, got ", min_votes));
  }
  if (max_candidates < 0) {
    return absl::InvalidArgumentError(
        absl::StrCat("second_look.max_candidates must be >= 0, got ", max_candidates));
  }
  if (!(scale_bin_octaves > 0.0) || !(rotation_bin_degrees > 0.0 && rotation_bin_degrees <= 180.0) ||
      !(position_bin_fraction > 0.0)) {
    return absl::InvalidArgumentError(absl::StrCat(
        "second_look bins must be > 0 (rotation at most 180 degrees), got scale ",
        scale_bin_octaves, ", rotation ", rotation_bin_degrees, ", position ",
        position_bin_fraction));
  }
  if (!(region_diameters >= 1.0)) {
    return absl::InvalidArgumentError(
        absl::StrCat("second_look.region_diameters must be >= 1, got ", region_diameters));
  }
  if (!(target_diameter_px > 0.0) || !(max_upsampling >= 1.0 && max_upsampling <= 4.0)) {
    return absl::InvalidArgumentError(absl::StrCat(
        "second_look.target_diameter_px must be > 0 and max_upsampling in [1, 4], got ",
        target_diameter_px, " and ", max_upsampling));
  }
  if (max_region_pixels < kMinRegionSidePx * kMinRegionSidePx) {
    return absl::InvalidArgumentError(absl::StrCat("second_look.max_region_pixels must be >= ",
                                                   kMinRegionSidePx * kMinRegionSidePx, ", got ",
                                                   max_region_pixels));
  }
  return extraction.Validate();
}

std::optional<CandidateRegion> NextCandidate(absl::Span<const Correspondence> correspondences,
                                             absl::Span<const cv::Point2d> outline,
                                             cv::Size frame_size,
                                             const SecondLookOptions& options) {
  if (static_cast<int>(correspondences.size()) < options.min_votes || outline.size() < 3) {
    return std::nullopt;
  }
  const cv::Point2d reference = PolygonCentroid(outline);
  const double template_diameter = PolygonDiameter(outline);
  // Each correspondence votes, with its own rotation and scale, for the module's centre, scale
  // and rotation (a Hough transform over similarity transforms); the position bins are a
  // fraction of the module diameter at the vote's scale bin.
  // Modules predicted larger than max_module_diameter_px hold enough frame features for the
  // first look; their votes are left out.
  std::vector<Vote> votes;
  std::map<BinKey, int> histogram;
  std::map<std::pair<int, int>, int> slabs;  // Votes per (scale, rotation) bin.
  std::vector<int> voters;
  for (size_t i = 0; i < correspondences.size(); ++i) {
    const Vote vote = CastVote(correspondences[i], reference, template_diameter, options);
    if (vote.diameter > options.max_module_diameter_px) continue;
    votes.push_back(vote);
    voters.push_back(static_cast<int>(i));
    ++histogram[vote.key];
    ++slabs[{vote.key.scale, vote.key.rotation}];
  }
  // The peak: the bin whose neighbourhood (+-1 in every dimension, rotation circular) holds
  // the most votes from distinct frame points beyond what votes spread uniformly over the
  // frame would put there (coarse bins gather more random votes).
  const double frame_area = static_cast<double>(frame_size.area());
  BinKey best{};
  int best_votes = 0;
  double best_excess = 0.0;
  for (const auto& [key, count] : histogram) {
    if (count < 1) continue;
    const std::vector<int> members = Neighbourhood(votes, key, options);
    const int distinct = DistinctFramePoints(correspondences, voters, members);
    const double excess =
        distinct - ExpectedRandomVotes(slabs, key, template_diameter, frame_area, options);
    if (excess > best_excess) {
      best_excess = excess;
      best_votes = distinct;
      best = key;
    }
  }
  if (best_votes < options.min_votes) return std::nullopt;
  CandidateRegion candidate;
  std::vector<double> xs;
  std::vector<double> ys;
  std::vector<double> diameters;
  for (int i : Neighbourhood(votes, best, options)) {
    candidate.members.push_back(voters[i]);
    xs.push_back(votes[i].center.x);
    ys.push_back(votes[i].center.y);
    diameters.push_back(votes[i].diameter);
  }
  const double diameter = Median(diameters);
  const double side = options.region_diameters * diameter;
  const cv::Point2d center(Median(xs), Median(ys));
  const cv::Rect wanted(static_cast<int>(std::floor(center.x - side / 2)),
                        static_cast<int>(std::floor(center.y - side / 2)),
                        static_cast<int>(std::ceil(side)), static_cast<int>(std::ceil(side)));
  candidate.region = wanted & cv::Rect(cv::Point(0, 0), frame_size);
  double resize = std::min(options.max_upsampling, options.target_diameter_px / diameter);
  const double pixels = static_cast<double>(candidate.region.area()) * resize * resize;
  if (pixels > options.max_region_pixels) resize *= std::sqrt(options.max_region_pixels / pixels);
  candidate.resize = resize;
  return candidate;
}

absl::StatusOr<Features> ExtractRegion(const FeatureExtractor& extractor, const cv::Mat& frame,
                                       const CandidateRegion& candidate) {
  const cv::Size size(static_cast<int>(std::lround(candidate.region.width * candidate.resize)),
                      static_cast<int>(std::lround(candidate.region.height * candidate.resize)));
  Features features;
  if (std::min(size.width, size.height) < kMinRegionSidePx) return features;
  absl::StatusOr<cv::Mat> resized = internal::GuardOpenCv("second look", [&]() {
    cv::Mat out;
    cv::resize(frame(candidate.region), out, size, 0, 0,
               candidate.resize > 1.0 ? cv::INTER_LINEAR : cv::INTER_AREA);
    return absl::StatusOr<cv::Mat>(out);
  });
  if (!resized.ok()) return resized.status();
  absl::StatusOr<Extraction> extraction = extractor.Extract(*resized);
  if (!extraction.ok()) return extraction.status();
  features = std::move(extraction->features);
  features.image = cv::Mat();
  features.image_size = frame.size();
  // Region pixel centres to frame pixel centres, per axis: x = (x_r + 1/2) / f - 1/2 + x0.
  const double fx = static_cast<double>(size.width) / candidate.region.width;
  const double fy = static_cast<double>(size.height) / candidate.region.height;
  for (cv::KeyPoint& kp : features.keypoints) {
    kp.pt.x = static_cast<float>((kp.pt.x + 0.5) / fx - 0.5 + candidate.region.x);
    kp.pt.y = static_cast<float>((kp.pt.y + 0.5) / fy - 0.5 + candidate.region.y);
    kp.size = static_cast<float>(kp.size / std::sqrt(fx * fy));
  }
  return features;
}

}  // namespace iamri
