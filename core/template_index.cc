#include "core/template_index.h"

#include <algorithm>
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

std::vector<std::vector<Match>> TemplateIndex::MatchFrame(const cv::Mat& frame_descriptors) const {
  std::vector<std::vector<Match>> matches(templates_.size());
  if (frame_descriptors.empty() || frame_descriptors.cols != kDescriptorBytes ||
      owner_.empty()) {
    return matches;
  }
  std::vector<std::pair<uint32_t, int>> hits;  // (feature g, distance) of one frame feature.
  for (int f = 0; f < frame_descriptors.rows; ++f) {
    const unsigned char* query = frame_descriptors.ptr<unsigned char>(f);
    hits.clear();
    for (int c = 0; c < kChunks; ++c) {
      const uint32_t v = ChunkValue(query, c);
      const std::vector<uint32_t>& entries = entries_[c];
      for (uint32_t e = offsets_[c][v]; e < offsets_[c][v + 1]; ++e) {
        const uint32_t g = entries[e];
        const int d = HammingDistance(query, descriptors_.ptr<unsigned char>(static_cast<int>(g)));
        if (d < options_.max_distance) hits.emplace_back(g, d);
      }
    }
    // A pair sharing several chunks is found in each of their tables.
    std::sort(hits.begin(), hits.end());
    hits.erase(std::unique(hits.begin(), hits.end()), hits.end());
    int nearest = options_.max_distance;
    for (const auto& hit : hits) nearest = std::min(nearest, hit.second);
    for (const auto& [g, d] : hits) {
      if (d > nearest + options_.nearest_margin) continue;
      const uint32_t t = owner_[g];
      matches[t].push_back(Match{static_cast<int>(g - first_[t]), f, d});
    }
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
