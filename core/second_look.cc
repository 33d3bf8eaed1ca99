#include "core/second_look.h"

#include <algorithm>
#include <cmath>
#include <cstdint>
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
};

// The hash of a bin: one multiply per field and a final mix (cheaper than absl::Hash's mixing
// of four fields; looking bins up is most of the cost of counting votes).
struct BinKeyHash {
  size_t operator()(const BinKey& k) const {
    uint64_t h = static_cast<uint64_t>(k.x) * 0x9E3779B97F4A7C15ull +
                 static_cast<uint64_t>(k.y) * 0xC2B2AE3D27D4EB4Full +
                 static_cast<uint64_t>(static_cast<int64_t>(k.scale)) * 0x165667B19E3779F9ull +
                 static_cast<uint64_t>(static_cast<int64_t>(k.rotation)) * 0x27D4EB2F165667C5ull;
    h ^= h >> 31;
    h *= 0xBF58476D1CE4E5B9ull;
    return static_cast<size_t>(h ^ (h >> 29));
  }
};
// An int per bin: a count, or an index.
using BinMap = absl::flat_hash_map<BinKey, int, BinKeyHash>;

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

// Calls `visit` with each bin of `key`'s scale within one bin of `key` in rotation (circular,
// `bins` rotation bins) and in position: 27 offsets, so that with fewer than three rotation
// bins one bin is visited once per offset that reaches it.
template <typename Visit>
void ForEachNeighbourBin(const BinKey& key, int bins, Visit visit) {
  for (int dr = -1; dr <= 1; ++dr) {
    for (long long dx = -1; dx <= 1; ++dx) {
      for (long long dy = -1; dy <= 1; ++dy) {
        visit(BinKey{key.scale, (key.rotation + dr + bins) % bins, key.x + dx, key.y + dy});
      }
    }
  }
}

// Votes in the neighbourhood of `key` (see IsNeighbour), from the votes' reach.
int NeighbourhoodCount(const BinMap& reach, const BinKey& key,
                       const SecondLookOptions& options) {
  int count = 0;
  ForEachNeighbourBin(key, RotationBins(options), [&](const BinKey& bin) {
    const auto it = reach.find(bin);
    if (it != reach.end()) count += it->second;
  });
  return count;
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
  return std::min(CountDistinct(std::move(frame_points)),
                  CountDistinct(std::move(template_points)));
}

double Median(std::vector<double> values) {
  const size_t middle = values.size() / 2;
  std::nth_element(values.begin(), values.begin() + middle, values.end());
  return values[middle];
}

}  // namespace

int RotationBins(const SecondLookOptions& options) {
  return std::max(1,
                  static_cast<int>(std::lround(kFullTurnDegrees / options.rotation_bin_degrees)));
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
  if (!(scale_bin_octaves > 0.0) ||
      !(rotation_bin_degrees > 0.0 && rotation_bin_degrees <= 180.0) ||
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
  if (!(large_module_px >= 0.0) || !(large_module_min_score >= 0.0)) {
    return absl::InvalidArgumentError(absl::StrCat(
        "second_look.large_module_px and large_module_min_score must be >= 0, got ",
        large_module_px, " and ", large_module_min_score));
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

// The finder's votes and their counts. A vote leaves the counts when its correspondence is
// taken or set aside, so that the counts are always those of the correspondences left (as if
// they were counted again).
struct CandidateFinder::Counts {
  bool usable = false;  // The outline has >= 3 points.
  std::vector<char> left;   // Per correspondence: neither taken nor set aside.
  int left_count = 0;
  std::vector<int> vote_of;  // Per correspondence: its vote, or -1 (a module too large).
  std::vector<Vote> votes;
  std::vector<int> voters;     // The correspondence of each vote.
  std::vector<int> vote_keys;  // The index in `keys` of each vote's bin.
  // The bins holding votes, sorted, each once; the votes left in each one's own bin and in
  // its neighbourhood (+-1 in every dimension, rotation circular).
  std::vector<BinKey> keys;
  BinMap key_index;  // Each key's index in `keys`.
  std::vector<int> own_votes;
  std::vector<int> neighbourhood_votes;
  // Votes left per (scale, rotation) bin; only looked up.
  absl::flat_hash_map<std::pair<int, int>, int> slabs;
  // Position bin side of each scale, computed once.
  absl::flat_hash_map<int, double> bin_sides;

  double BinSide(int scale, double template_diameter, const SecondLookOptions& options) {
    const auto [it, inserted] = bin_sides.try_emplace(scale, 0.0);
    if (inserted) it->second = PositionBin(scale, template_diameter, options);
    return it->second;
  }
  // The bin of scale `scale` holding `vote`'s centre, at `vote`'s rotation.
  BinKey ReachBin(const Vote& vote, int scale, double template_diameter,
                  const SecondLookOptions& options) {
    const double bin = BinSide(scale, template_diameter, options);
    return {scale, vote.key.rotation, static_cast<long long>(std::floor(vote.center.x / bin)),
            static_cast<long long>(std::floor(vote.center.y / bin))};
  }
};

CandidateFinder::CandidateFinder(absl::Span<const Correspondence> correspondences,
                                 absl::Span<const cv::Point2d> outline, cv::Size frame_size,
                                 const SecondLookOptions& options)
    : correspondences_(correspondences),
      frame_size_(frame_size),
      options_(&options),
      counts_(std::make_unique<Counts>()) {
  Counts& c = *counts_;
  c.left.assign(correspondences.size(), 1);
  c.left_count = static_cast<int>(correspondences.size());
  c.vote_of.assign(correspondences.size(), -1);
  c.usable = outline.size() >= 3;
  if (!c.usable) return;
  const cv::Point2d reference = PolygonCentroid(outline);
  template_diameter_ = PolygonDiameter(outline);
  // Each correspondence votes, with its own rotation and scale, for the module's centre, scale
  // and rotation (a Hough transform over similarity transforms); the position bins are a
  // fraction of the module diameter at the vote's scale bin.
  // Modules predicted larger than max_module_diameter_px hold enough frame features for the
  // first look; their votes are left out.
  for (size_t i = 0; i < correspondences.size(); ++i) {
    const Vote vote = CastVote(correspondences[i], reference, template_diameter_, options);
    if (vote.diameter > options.max_module_diameter_px) continue;
    c.vote_of[i] = static_cast<int>(c.votes.size());
    c.votes.push_back(vote);
    c.voters.push_back(static_cast<int>(i));
    c.keys.push_back(vote.key);
  }
  std::sort(c.keys.begin(), c.keys.end());
  c.keys.erase(std::unique(c.keys.begin(), c.keys.end()), c.keys.end());
  c.key_index.reserve(c.keys.size());
  for (int k = 0; k < static_cast<int>(c.keys.size()); ++k) c.key_index[c.keys[k]] = k;
  c.own_votes.assign(c.keys.size(), 0);
  for (const Vote& vote : c.votes) {
    const int k = c.key_index.at(vote.key);
    c.vote_keys.push_back(k);
    ++c.own_votes[k];
    ++c.slabs[{vote.key.scale, vote.key.rotation}];
  }
  // Every vote counted once for each key scale it neighbours, in that scale's position bins,
  // so that a neighbourhood's count is a sum of 27 bins.
  BinMap reach;
  reach.reserve(3 * c.votes.size());
  for (const Vote& vote : c.votes) {
    for (int ds = -1; ds <= 1; ++ds) {
      ++reach[c.ReachBin(vote, vote.key.scale + ds, template_diameter_, options)];
    }
  }
  c.neighbourhood_votes.reserve(c.keys.size());
  for (const BinKey& key : c.keys) {
    c.neighbourhood_votes.push_back(NeighbourhoodCount(reach, key, options));
  }
}

CandidateFinder::~CandidateFinder() = default;

CandidateFinder::CandidateFinder(const CandidateFinder& o)
    : correspondences_(o.correspondences_),
      frame_size_(o.frame_size_),
      options_(o.options_),
      template_diameter_(o.template_diameter_),
      counts_(std::make_unique<Counts>(*o.counts_)) {}

void CandidateFinder::Remove(int correspondence) {
  Counts& c = *counts_;
  c.left[correspondence] = 0;
  --c.left_count;
  const int v = c.vote_of[correspondence];
  if (v < 0) return;
  const Vote& vote = c.votes[v];
  --c.own_votes[c.vote_keys[v]];
  --c.slabs[{vote.key.scale, vote.key.rotation}];
  // The keys whose neighbourhood sums one of the vote's reach bins, as often as it does.
  const int bins = RotationBins(*options_);
  for (int ds = -1; ds <= 1; ++ds) {
    const BinKey reached = c.ReachBin(vote, vote.key.scale + ds, template_diameter_, *options_);
    ForEachNeighbourBin(reached, bins, [&](const BinKey& key) {
      const auto it = c.key_index.find(key);
      if (it != c.key_index.end()) --c.neighbourhood_votes[it->second];
    });
  }
}

int CandidateFinder::SetAside(absl::Span<const int> indices,
                              absl::Span<const cv::Point2d> outline) {
  Counts& c = *counts_;
  int removed = 0;
  for (int i : indices) {
    if (!c.left[i]) continue;
    Remove(i);
    ++removed;
  }
  if (outline.size() < 3) return removed;
  for (int i = 0; i < static_cast<int>(correspondences_.size()); ++i) {
    const cv::Point2d p(correspondences_[i].frame_pt.x, correspondences_[i].frame_pt.y);
    if (c.left[i] && ConvexContains(outline, p)) {
      Remove(i);
      ++removed;
    }
  }
  return removed;
}

std::optional<CandidateRegion> CandidateFinder::Next() {
  const Counts& c = *counts_;
  const SecondLookOptions& options = *options_;
  if (!c.usable || c.left_count < options.min_votes) return std::nullopt;
  // The bins whose neighbourhoods hold the most votes, beyond what random votes would put
  // there, are examined; random votes crowd into a neighbourhood as easily as true ones, but
  // true ones also agree on one similarity: the peak is the examined bin with the largest
  // such agreement. The votes random votes would give depend on a bin's scale and rotation
  // alone (and the keys are sorted): once per slab.
  const double frame_area = static_cast<double>(frame_size_.area());
  std::vector<std::pair<double, BinKey>> ranked;
  ranked.reserve(c.keys.size());
  double expected = 0.0;
  const BinKey* slab = nullptr;
  for (size_t k = 0; k < c.keys.size(); ++k) {
    if (c.own_votes[k] == 0) continue;
    const BinKey& key = c.keys[k];
    if (slab == nullptr || key.scale != slab->scale || key.rotation != slab->rotation) {
      expected = ExpectedRandomVotes(c.slabs, key, template_diameter_, frame_area, options);
      slab = &key;
    }
    ranked.emplace_back((c.neighbourhood_votes[k] - expected) / std::sqrt(expected + 1.0), key);
  }
  const size_t examined = std::min(ranked.size(), static_cast<size_t>(options.examined_bins));
  std::partial_sort(ranked.begin(), ranked.begin() + examined, ranked.end(),
                    [](const auto& a, const auto& b) { return a.first > b.first; });
  // The votes left within one bin of a key in every dimension (rotation circular).
  const int bins = RotationBins(options);
  const auto neighbourhood = [&](const BinKey& key) {
    std::vector<int> votes;
    const double bin = PositionBin(key.scale, template_diameter_, options);
    for (int i = 0; i < static_cast<int>(c.votes.size()); ++i) {
      if (c.left[c.voters[i]] && IsNeighbour(c.votes[i], key, bins, bin)) votes.push_back(i);
    }
    return votes;
  };
  // The peak: its score and bin.
  const std::pair<double, BinKey>* best = nullptr;
  for (size_t r = 0; r < examined && best == nullptr; ++r) {
    std::vector<int> members;
    for (int i : neighbourhood(ranked[r].second)) members.push_back(c.voters[i]);
    const double rotation = (ranked[r].second.rotation + 0.5) * options.rotation_bin_degrees;
    const int seed = BestSimilaritySeed(correspondences_, members, rotation, template_diameter_,
                                        options.agreement_fraction)
                         .first;
    const int support = DistinctSupporters(correspondences_, members, seed, rotation,
                                           template_diameter_, options.agreement_fraction);
    if (support >= options.min_votes) best = &ranked[r];
  }
  if (best == nullptr) return std::nullopt;
  std::vector<int> members;
  std::vector<double> xs;
  std::vector<double> ys;
  std::vector<double> diameters;
  for (int i : neighbourhood(best->second)) {
    members.push_back(c.voters[i]);
    xs.push_back(c.votes[i].center.x);
    ys.push_back(c.votes[i].center.y);
    diameters.push_back(c.votes[i].diameter);
  }
  CandidateRegion candidate = RegionAround(cv::Point2d(Median(xs), Median(ys)),
                                           Median(diameters), frame_size_, options);
  candidate.members = std::move(members);
  candidate.score = best->first;
  SetAside(candidate.members, {});
  return candidate;
}

std::optional<CandidateRegion> NextCandidate(absl::Span<const Correspondence> correspondences,
                                             absl::Span<const cv::Point2d> outline,
                                             cv::Size frame_size,
                                             const SecondLookOptions& options) {
  return CandidateFinder(correspondences, outline, frame_size, options).Next();
}

bool WorthLookingAt(const CandidateRegion& candidate, const SecondLookOptions& options) {
  return candidate.module_diameter_px <= options.large_module_px ||
         candidate.score >= options.large_module_min_score;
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
