#include "core/second_look.h"

#include <algorithm>
#include <cmath>
#include <numeric>
#include <tuple>
#include <utility>
#include <opencv2/imgproc.hpp>

#include "absl/container/flat_hash_map.h"
#include "absl/strings/str_cat.h"
#include "core/cv_guard.h"
#include "core/outline.h"

namespace iamri {
namespace {

// Region extraction: features in the region, and pyramid levels. The region is already resized
// to the predicted module scale, so a few levels cover the error of that prediction; the
// template pyramid covers the rest. Measured as for SecondLookOptions::max_candidates: 700
// features found 6 fewer of the 512 modules found for 5 % less time per frame, 500 15 fewer
// for 9 %.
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
  bool operator==(const BinKey& o) const {
    return scale == o.scale && rotation == o.rotation && x == o.x && y == o.y;
  }
  template <typename H>
  friend H AbslHashValue(H h, const BinKey& k) {
    return H::combine(std::move(h), k.scale, k.rotation, k.x, k.y);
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
  const double rotation = CorrespondenceRotation(c);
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

// True when vote `v` lies within one bin of `key` in scale and rotation (circular, `bins`
// rotation bins) and in the 3 x 3 block of position bins (of side `bin`, key's scale's) around
// `key` (neighbouring scale bins have other position bins; the block is what they are compared
// with).
bool IsNeighbour(const Vote& v, const BinKey& key, int bins, double bin) {
  const int turn = (v.key.rotation - key.rotation + bins) % bins;
  if (std::abs(v.key.scale - key.scale) > 1 || std::min(turn, bins - turn) > 1) return false;
  return std::abs(static_cast<long long>(std::floor(v.center.x / bin)) - key.x) <= 1 &&
         std::abs(static_cast<long long>(std::floor(v.center.y / bin)) - key.y) <= 1;
}

// Votes in the neighbourhood of `key` (see IsNeighbour), from the votes' reach.
int NeighbourhoodCount(const absl::flat_hash_map<BinKey, int>& reach, const BinKey& key,
                       const SecondLookOptions& options) {
  const int bins = RotationBins(options);
  int count = 0;
  for (int dr = -1; dr <= 1; ++dr) {
    for (long long dx = -1; dx <= 1; ++dx) {
      for (long long dy = -1; dy <= 1; ++dy) {
        const auto it =
            reach.find({key.scale, (key.rotation + dr + bins) % bins, key.x + dx, key.y + dy});
        if (it != reach.end()) count += it->second;
      }
    }
  }
  return count;
}

// The votes within one bin of `key` in every dimension (rotation circular).
std::vector<int> Neighbourhood(const std::vector<Vote>& votes, const BinKey& key,
                               double template_diameter, const SecondLookOptions& options) {
  std::vector<int> members;
  const int bins = RotationBins(options);
  const double bin = PositionBin(key.scale, template_diameter, options);
  for (int i = 0; i < static_cast<int>(votes.size()); ++i) {
    if (IsNeighbour(votes[i], key, bins, bin)) members.push_back(i);
  }
  return members;
}

// Votes the neighbourhood of `key` would hold if the votes of its scale and rotation bins fell
// uniformly over the frame: coarse position bins gather more random votes than fine ones.
double ExpectedRandomVotes(const absl::flat_hash_map<std::pair<int, int>, int>& slabs,
                           const BinKey& key, double template_diameter, double frame_area,
                           const SecondLookOptions& options) {
  const int bins = RotationBins(options);
  double expected = 0.0;
  const double side = 3.0 * PositionBin(key.scale, template_diameter, options);
  for (int ds = -1; ds <= 1; ++ds) {
    for (int dr = -1; dr <= 1; ++dr) {
      const auto it = slabs.find({key.scale + ds, (key.rotation + dr + bins) % bins});
      if (it != slabs.end()) expected += it->second * std::min(1.0, side * side / frame_area);
    }
  }
  return expected;
}

int CountDistinct(std::vector<std::pair<float, float>> points) {
  std::sort(points.begin(), points.end());
  return static_cast<int>(std::unique(points.begin(), points.end()) - points.begin());
}

// Supporters of the similarity of members[seed] (see BestSimilaritySeed), counting each frame
// point and each template point once: many template features may match one blurred blob.
int DistinctSupporters(absl::Span<const Correspondence> correspondences,
                       const std::vector<int>& members, int seed, double rotation_degrees,
                       double template_diameter, double tolerance_fraction) {
  if (members.empty()) return 0;
  const Correspondence& s = correspondences[members[seed]];
  const double tolerance = tolerance_fraction * CorrespondenceScale(s) * template_diameter;
  const SeedSimilarity similarity(s, rotation_degrees);
  std::vector<std::pair<float, float>> frame_points;
  std::vector<std::pair<float, float>> template_points;
  for (int i : members) {
    const Correspondence& c = correspondences[i];
    if (similarity.Residual(c) >= tolerance) continue;
    frame_points.emplace_back(c.frame_pt.x, c.frame_pt.y);
    template_points.emplace_back(c.template_pt.x, c.template_pt.y);
  }
  return std::min(CountDistinct(std::move(frame_points)), CountDistinct(std::move(template_points)));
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
  if (examined_bins < 1 || !(agreement_fraction > 0.0)) {
    return absl::InvalidArgumentError(absl::StrCat(
        "second_look.examined_bins must be >= 1 and agreement_fraction > 0, got ", examined_bins,
        " and ", agreement_fraction));
  }
  if (!(level_tolerance >= 1.0)) {
    return absl::InvalidArgumentError(
        absl::StrCat("second_look.level_tolerance must be >= 1, got ", level_tolerance));
  }
  if (extraction.pyramid.num_levels_override < 1) {
    return absl::InvalidArgumentError(
        "second_look.extraction.pyramid.num_levels_override must be set (>= 1)");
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
  if (!(small_module_px >= 0.0)) {
    return absl::InvalidArgumentError(
        absl::StrCat("second_look.small_module_px must be >= 0, got ", small_module_px));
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
  std::vector<int> voters;  // The correspondence of each vote.
  std::vector<BinKey> keys;  // The bins holding votes, sorted, each once (below).
  for (size_t i = 0; i < correspondences.size(); ++i) {
    const Vote vote = CastVote(correspondences[i], reference, template_diameter, options);
    if (vote.diameter > options.max_module_diameter_px) continue;
    votes.push_back(vote);
    voters.push_back(static_cast<int>(i));
    keys.push_back(vote.key);
  }
  // The bins whose neighbourhoods (+-1 in every dimension, rotation circular) hold the most
  // votes are examined; random votes crowd into a neighbourhood as easily as true ones, but
  // true ones also agree on one similarity: the peak is the examined bin with the largest
  // such agreement.
  std::sort(keys.begin(), keys.end());
  keys.erase(std::unique(keys.begin(), keys.end()), keys.end());
  // Votes per (scale, rotation) bin; only looked up.
  absl::flat_hash_map<std::pair<int, int>, int> slabs;
  for (const Vote& vote : votes) ++slabs[{vote.key.scale, vote.key.rotation}];
  const double frame_area = static_cast<double>(frame_size.area());
  // Every vote counted once for each key scale it neighbours, in that scale's position bins,
  // so that a neighbourhood's count is a sum of 27 bins.
  // Only looked up (27 bins per examined key): a hash map.
  absl::flat_hash_map<BinKey, int> reach;
  reach.reserve(3 * votes.size());
  for (const Vote& vote : votes) {
    for (int ds = -1; ds <= 1; ++ds) {
      const int scale = vote.key.scale + ds;
      const double bin = PositionBin(scale, template_diameter, options);
      ++reach[{scale, vote.key.rotation, static_cast<long long>(std::floor(vote.center.x / bin)),
               static_cast<long long>(std::floor(vote.center.y / bin))}];
    }
  }
  std::vector<std::pair<double, BinKey>> ranked;
  for (const BinKey& key : keys) {
    const double count = NeighbourhoodCount(reach, key, options);
    const double expected =
        ExpectedRandomVotes(slabs, key, template_diameter, frame_area, options);
    ranked.emplace_back((count - expected) / std::sqrt(expected + 1.0), key);
  }
  const size_t examined = std::min(ranked.size(), static_cast<size_t>(options.examined_bins));
  std::partial_sort(ranked.begin(), ranked.begin() + examined, ranked.end(),
                    [](const auto& a, const auto& b) { return a.first > b.first; });
  BinKey best{};
  int best_support = 0;
  for (size_t r = 0; r < examined; ++r) {
    std::vector<int> members;
    for (int i : Neighbourhood(votes, ranked[r].second, template_diameter, options)) members.push_back(voters[i]);
    const double rotation = (ranked[r].second.rotation + 0.5) * options.rotation_bin_degrees;
    const int seed = BestSimilaritySeed(correspondences, members, rotation, template_diameter,
                                        options.agreement_fraction)
                         .first;
    const int support = DistinctSupporters(correspondences, members, seed, rotation,
                                           template_diameter, options.agreement_fraction);
    if (support >= options.min_votes) {
      best_support = support;
      best = ranked[r].second;
      break;
    }
  }
  if (best_support < options.min_votes) return std::nullopt;
  CandidateRegion candidate;
  std::vector<double> xs;
  std::vector<double> ys;
  std::vector<double> diameters;
  for (int i : Neighbourhood(votes, best, template_diameter, options)) {
    candidate.members.push_back(voters[i]);
    xs.push_back(votes[i].center.x);
    ys.push_back(votes[i].center.y);
    diameters.push_back(votes[i].diameter);
  }
  std::vector<int> members = std::move(candidate.members);
  candidate = RegionAround(cv::Point2d(Median(xs), Median(ys)), Median(diameters), frame_size,
                           options);
  candidate.members = std::move(members);
  return candidate;
}

CandidateRegion RegionAround(const cv::Point2d& center, double diameter, cv::Size frame_size,
                             const SecondLookOptions& options) {
  CandidateRegion candidate;
  const double side = options.region_diameters * diameter;
  const cv::Rect wanted(static_cast<int>(std::floor(center.x - side / 2)),
                        static_cast<int>(std::floor(center.y - side / 2)),
                        static_cast<int>(std::ceil(side)), static_cast<int>(std::ceil(side)));
  candidate.region = wanted & cv::Rect(cv::Point(0, 0), frame_size);
  double resize = diameter <= options.small_module_px
                      ? options.max_upsampling
                      : std::min(options.max_upsampling, options.target_diameter_px / diameter);
  const double pixels = static_cast<double>(candidate.region.area()) * resize * resize;
  if (pixels > options.max_region_pixels) resize *= std::sqrt(options.max_region_pixels / pixels);
  candidate.resize = resize;
  candidate.module_diameter_px = diameter;
  candidate.module_center = center;
  return candidate;
}

std::vector<int> LevelsForCandidate(const std::vector<cv::KeyPoint>& template_keypoints,
                                    double template_diameter, int patch_size,
                                    const CandidateRegion& candidate,
                                    const SecondLookOptions& options) {
  const double in_region = candidate.module_diameter_px * candidate.resize;
  const PyramidOptions& pyramid = options.extraction.pyramid;
  const double deepest = std::pow(pyramid.scale_factor, NumPyramidLevels({}, pyramid) - 1);
  const double low = in_region / deepest / options.level_tolerance;
  const double high = in_region * options.level_tolerance;
  std::vector<int> selected;
  for (int i = 0; i < static_cast<int>(template_keypoints.size()); ++i) {
    const double level_scale = template_keypoints[i].size / patch_size;
    const double seen = template_diameter / level_scale;
    if (seen >= low && seen <= high) selected.push_back(i);
  }
  return selected;
}

absl::StatusOr<Features> ExtractRegion(const FeatureExtractor& extractor, const cv::Mat& frame,
                                       const CandidateRegion& candidate) {
  const cv::Size size(static_cast<int>(std::lround(candidate.region.width * candidate.resize)),
                      static_cast<int>(std::lround(candidate.region.height * candidate.resize)));
  Features features;
  if (std::min(size.width, size.height) < kMinRegionSidePx) return features;
  absl::StatusOr<cv::Mat> resized = internal::GuardOpenCv("second look", [&]() {
    cv::Mat out;
    // Shrinking by area: linear interpolation down to half size (cheaper) found 5 fewer of the
    // 512 envelope modules found for 5 % less time per frame (as for max_candidates).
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
