#include "core/template_index.h"

#include <algorithm>
#include <array>
#include <limits>
#include <numeric>
#include <utility>

#include "absl/strings/str_cat.h"
#include "core/descriptor.h"
#include "core/identifier.h"
#include "core/matching.h"
#include "core/robust_homography.h"

namespace iamri {
namespace {

// Chunks of 16 bits: a table of 65536 buckets holds 2000 templates' features at about 60 per
// bucket, and a chunk survives 40 differing bits of 256 often enough (see the header).
constexpr int kChunkBytes = 2;
constexpr int kChunks = kDescriptorBytes / kChunkBytes;
constexpr size_t kBuckets = size_t{1} << (8 * kChunkBytes);
constexpr uint32_t kPrefetchAhead = 16;

inline uint32_t ChunkValue(const unsigned char* descriptor, int chunk) {
  return static_cast<uint32_t>(descriptor[kChunkBytes * chunk]) |
         (static_cast<uint32_t>(descriptor[kChunkBytes * chunk + 1]) << 8);
}

}  // namespace

absl::Status TemplateIndexOptions::Validate() const {
  if (max_distance < 1 || max_distance > kDescriptorBits) {
    return absl::InvalidArgumentError(
        absl::StrCat("index.max_distance must be in [1, 256], got ", max_distance));
  }
  if (nearest_margin < 0) {
    return absl::InvalidArgumentError(
        absl::StrCat("index.nearest_margin must be >= 0, got ", nearest_margin));
  }
  if (competitor_margin < 0) {
    return absl::InvalidArgumentError(
        absl::StrCat("index.competitor_margin must be >= 0, got ", competitor_margin));
  }
  if (min_templates < 0) {
    return absl::InvalidArgumentError(
        absl::StrCat("index.min_templates must be >= 0, got ", min_templates));
  }
  if (min_votes < 2) {
    return absl::InvalidArgumentError(
        absl::StrCat("index.min_votes must be >= 2, got ", min_votes));
  }
  return absl::OkStatus();
}

absl::StatusOr<TemplateIndex> TemplateIndex::Build(
    std::vector<std::shared_ptr<const Template>> templates, const TemplateIndexOptions& options) {
  if (absl::Status status = options.Validate(); !status.ok()) return status;
  TemplateIndex index;
  index.options_ = options;
  size_t total = 0;
  for (const std::shared_ptr<const Template>& t : templates) {
    if (t == nullptr) return absl::InvalidArgumentError("template index: null template");
    const cv::Mat& d = t->features.descriptors;
    if (!d.empty() && (d.cols != kDescriptorBytes || d.type() != CV_8UC1)) {
      return absl::InvalidArgumentError(absl::StrCat(
          "template index: template '", t->id, "' has descriptors of ", d.cols, " columns"));
    }
    total += static_cast<size_t>(d.rows);
  }
  if (total >= std::numeric_limits<uint32_t>::max()) {
    return absl::ResourceExhaustedError("template index: too many template features");
  }
  index.templates_ = std::move(templates);
  // Below min_templates Candidates answers every template without a look at the tables: none is
  // built (16 tables of 65 537 offsets, 4 MB, on every registry rebuild otherwise).
  if (!index.Votes()) return index;
  index.descriptors_.create(static_cast<int>(total), kDescriptorBytes, CV_8UC1);
  index.owner_.reserve(total);
  for (size_t t = 0; t < index.templates_.size(); ++t) {
    const cv::Mat& d = index.templates_[t]->features.descriptors;
    index.first_.push_back(static_cast<uint32_t>(index.owner_.size()));
    if (d.rows > 0) {
      d.copyTo(index.descriptors_.rowRange(static_cast<int>(index.owner_.size()),
                                           static_cast<int>(index.owner_.size()) + d.rows));
    }
    index.owner_.insert(index.owner_.end(), d.rows, static_cast<uint32_t>(t));
  }
  // Each table by a counting sort over its chunk values: features in index order per bucket.
  index.offsets_.assign(kChunks, std::vector<uint32_t>(kBuckets + 1, 0));
  index.entries_.assign(kChunks, std::vector<uint32_t>(total));
  for (int c = 0; c < kChunks; ++c) {
    std::vector<uint32_t>& offsets = index.offsets_[c];
    for (size_t g = 0; g < total; ++g) {
      ++offsets[ChunkValue(index.descriptors_.ptr<unsigned char>(static_cast<int>(g)), c) + 1];
    }
    for (size_t v = 0; v < kBuckets; ++v) offsets[v + 1] += offsets[v];
    std::vector<uint32_t> fill(offsets.begin(), offsets.end() - 1);
    for (size_t g = 0; g < total; ++g) {
      const uint32_t v = ChunkValue(index.descriptors_.ptr<unsigned char>(static_cast<int>(g)), c);
      index.entries_[c][fill[v]++] = static_cast<uint32_t>(g);
    }
  }
  return index;
}

namespace {

// The few nearest template features a frame feature has met so far: (distance, feature g),
// nearest first, each feature once (the tables find a pair once per chunk they share).
class NearestFeatures {
 public:
  static constexpr int kKept = 4;

  void Add(int d, uint32_t g) {
    if (size_ == kKept && d >= hits_[kKept - 1].first) return;
    for (int i = 0; i < size_; ++i) {
      if (hits_[i].second == g) return;
    }
    int i = size_ < kKept ? size_++ : kKept - 1;
    for (; i > 0 && hits_[i - 1].first > d; --i) hits_[i] = hits_[i - 1];
    hits_[i] = {d, g};
  }
  int size() const { return size_; }
  // Only when size() > 0.
  int distance(int i) const { return hits_[i].first; }
  uint32_t feature(int i) const { return hits_[i].second; }

 private:
  std::array<std::pair<int, uint32_t>, kKept> hits_;
  int size_ = 0;
};

// Whether a frame feature's nearest template feature is nearer by at least `margin` bits than
// every competitor: a feature of another template, unless its descriptor is the very same (one
// module registered under two ids). Only the kept nearest features are looked at; where they
// hold no competitor, the frame feature votes, as without the test.
bool LeadsCompetitors(const NearestFeatures& n, int margin, const std::vector<uint32_t>& owner,
                      const cv::Mat& descriptors) {
  if (margin == 0) return true;
  const uint32_t nearest = n.feature(0);
  const unsigned char* nearest_descriptor =
      descriptors.ptr<unsigned char>(static_cast<int>(nearest));
  for (int i = 1; i < n.size(); ++i) {
    const uint32_t g = n.feature(i);
    if (owner[g] == owner[nearest] ||
        HammingDistance(descriptors.ptr<unsigned char>(static_cast<int>(g)),
                        nearest_descriptor) == 0) {
      continue;
    }
    return n.distance(i) - n.distance(0) >= margin;
  }
  return true;
}

// A pair of a frame feature f and a template feature g of the index, d bits apart.
struct Hit {
  int f;
  uint32_t g;
  int d;
};

// Compares each frame descriptor with the template features of the buckets its chunk values
// select: the features within max_distance go to its NearestFeatures, and the pairs within
// nearest_margin of its nearest one so far to `hits` (that distance only falls, so a pair left
// out could never be kept). Bucket by bucket: the frame features sharing a chunk value are
// compared with that bucket's template features together, so each template descriptor is read
// once per bucket (chunk values are far from uniform: the common ones fill large buckets that
// many frame features look up).
void CompareBuckets(const cv::Mat& frame_descriptors,
                    const std::vector<std::vector<uint32_t>>& offsets_by_chunk,
                    const std::vector<std::vector<uint32_t>>& entries_by_chunk,
                    const cv::Mat& descriptors, const TemplateIndexOptions& options,
                    std::vector<NearestFeatures>* nearest, std::vector<Hit>* hits) {
  const int frames = frame_descriptors.rows;
  std::vector<std::pair<uint32_t, int>> by_value(frames);  // (chunk value, frame feature).
  for (int c = 0; c < kChunks; ++c) {
    for (int f = 0; f < frames; ++f) {
      by_value[f] = {ChunkValue(frame_descriptors.ptr<unsigned char>(f), c), f};
    }
    std::sort(by_value.begin(), by_value.end());
    const std::vector<uint32_t>& offsets = offsets_by_chunk[c];
    const std::vector<uint32_t>& entries = entries_by_chunk[c];
    for (int run = 0, end = 0; run < frames; run = end) {
      const uint32_t v = by_value[run].first;
      while (end < frames && by_value[end].first == v) ++end;
      for (uint32_t e = offsets[v]; e < offsets[v + 1]; ++e) {
        // The bucket's features lie anywhere in the descriptor copy (56 MB at 1000 templates):
        // asked for 16 entries ahead, they are mostly in cache when compared (1000 templates:
        // 284 -> 144 ms per frame; 32 ahead 148, 8 ahead 156).
        if (e + kPrefetchAhead < offsets[v + 1]) {
          __builtin_prefetch(
              descriptors.ptr<unsigned char>(static_cast<int>(entries[e + kPrefetchAhead])));
        }
        const uint32_t g = entries[e];
        const unsigned char* feature = descriptors.ptr<unsigned char>(static_cast<int>(g));
        for (int i = run; i < end; ++i) {
          const int f = by_value[i].second;
          const int d = HammingDistance(frame_descriptors.ptr<unsigned char>(f), feature);
          if (d >= options.max_distance) continue;
          NearestFeatures& n = (*nearest)[f];
          n.Add(d, g);
          if (d - n.distance(0) <= options.nearest_margin) hits->push_back(Hit{f, g, d});
        }
      }
    }
  }
}

}  // namespace

std::vector<std::vector<Match>> TemplateIndex::MatchFrame(const cv::Mat& frame_descriptors) const {
  std::vector<std::vector<Match>> matches(templates_.size());
  if (frame_descriptors.empty() || frame_descriptors.cols != kDescriptorBytes ||
      owner_.empty()) {
    return matches;
  }
  const int frames = frame_descriptors.rows;
  std::vector<NearestFeatures> nearest(frames);
  std::vector<Hit> hits;
  CompareBuckets(frame_descriptors, offsets_, entries_, descriptors_, options_, &nearest, &hits);
  std::vector<char> votes(frames);
  for (int f = 0; f < frames; ++f) {
    votes[f] = nearest[f].size() > 0 &&
               LeadsCompetitors(nearest[f], options_.competitor_margin, owner_, descriptors_);
  }
  // A pair sharing several chunks is found in each of their tables.
  std::sort(hits.begin(), hits.end(),
            [](const Hit& a, const Hit& b) { return a.f != b.f ? a.f < b.f : a.g < b.g; });
  for (size_t i = 0; i < hits.size(); ++i) {
    const Hit& hit = hits[i];
    if (!votes[hit.f]) continue;
    if (i > 0 && hits[i - 1].f == hit.f && hits[i - 1].g == hit.g) continue;
    if (hit.d - nearest[hit.f].distance(0) > options_.nearest_margin) continue;
    const uint32_t t = owner_[hit.g];
    matches[t].push_back(Match{static_cast<int>(hit.g - first_[t]), hit.f, hit.d});
  }
  return matches;
}

std::vector<int> TemplateIndex::Candidates(const Features& frame,
                                           const SecondLookOptions& bins) const {
  std::vector<int> candidates;
  if (!Votes()) {
    candidates.resize(templates_.size());
    std::iota(candidates.begin(), candidates.end(), 0);
    return candidates;
  }
  SecondLookOptions vote = bins;
  vote.min_votes = options_.min_votes;
  vote.max_module_diameter_px = std::numeric_limits<double>::infinity();
  const std::vector<std::vector<Match>> matches = MatchFrame(frame.descriptors);
  for (size_t t = 0; t < templates_.size(); ++t) {
    if (static_cast<int>(matches[t].size()) < options_.min_votes) continue;
    const Template& module = *templates_[t];
    const std::vector<Correspondence> correspondences =
        MakeCorrespondences(module.features.keypoints, frame.keypoints, matches[t]);
    if (NextCandidate(correspondences, module.outline, frame.image_size, vote)) {
      candidates.push_back(static_cast<int>(t));
    }
  }
  return candidates;
}

size_t TemplateIndex::MemoryBytes() const {
  size_t bytes = descriptors_.total() + (first_.size() + owner_.size()) * sizeof(uint32_t);
  for (int c = 0; c < static_cast<int>(offsets_.size()); ++c) {
    bytes += (offsets_[c].size() + entries_[c].size()) * sizeof(uint32_t);
  }
  return bytes;
}

}  // namespace iamri
