#include "core/template_index.h"

#include <algorithm>
#include <array>
#include <atomic>
#include <cstring>
#include <limits>
#include <numeric>
#include <utility>

#include "absl/base/thread_annotations.h"
#include "absl/strings/str_cat.h"
#include "absl/synchronization/mutex.h"
#include "core/descriptor.h"
#include "core/matching.h"
#include "core/robust_homography.h"
#include "core/status_macros.h"
#include "core/template.h"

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

namespace internal {

// The descriptor copy and the 16 tables that an index and the indexes With makes from it share.
// Features 0 .. built_ - 1 fill each table's buckets in feature order (a counting sort);
// features appended later, up to capacity_, follow each bucket in a chain, in feature order. A
// feature's descriptor, owner and chain link are written before any index that sees it is made,
// and never again, except the link of a chain's last feature (or an empty chain's head), which
// an append sets and a reader meets as an atomic.
class IndexTables {
 public:
  static constexpr uint32_t kEnd = std::numeric_limits<uint32_t>::max();

  // The tables over `templates`' features (`total` of them, descriptors checked), room made for
  // as many again to be appended.
  IndexTables(const std::vector<std::shared_ptr<const Template>>& templates, size_t total);

  const unsigned char* Descriptor(uint32_t g) const {
    return descriptors_.ptr<unsigned char>(static_cast<int>(g));
  }
  uint32_t Owner(uint32_t g) const { return owner_[g]; }

  // Calls visit(g) for the features g < bound whose chunk c has value v, in feature order.
  template <typename Visit>
  void ForEachInBucket(int c, uint32_t v, uint32_t bound, const Visit& visit) const;

  // Appends `descriptors` as features of `slot`, after the first `expected` features; false
  // (nothing appended) when the tables hold other features beyond those (an index made from an
  // older one) or have no room left.
  bool Append(uint32_t expected, const cv::Mat& descriptors, uint32_t slot);

  // Bytes holding the first `features` features.
  size_t MemoryBytes(uint32_t features) const;

 private:
  uint32_t built_ = 0;
  uint32_t capacity_ = 0;
  cv::Mat descriptors_;  // capacity_ rows of 32 bytes; the first features filled.
  std::unique_ptr<uint32_t[]> owner_;  // Per feature, its slot.
  // Table c: the built features whose chunk c has value v are entries_[c][offsets_[c][v] ...
  // offsets_[c][v + 1]).
  std::vector<std::vector<uint32_t>> offsets_;
  std::vector<std::vector<uint32_t>> entries_;
  // Chains, made at the first append: heads_[c * kBuckets + v] is the first appended feature of
  // bucket v of table c (as g - built_), next_[c][e] the one after e; kEnd ends a chain.
  std::unique_ptr<std::atomic<uint32_t>[]> heads_;
  std::vector<std::unique_ptr<std::atomic<uint32_t>[]>> next_;

  absl::Mutex append_mu_;
  uint32_t size_ ABSL_GUARDED_BY(append_mu_) = 0;  // Features written.
  // Per bucket, the last feature of its chain (as g - built_).
  std::unique_ptr<uint32_t[]> tails_ ABSL_GUARDED_BY(append_mu_);
};

IndexTables::IndexTables(const std::vector<std::shared_ptr<const Template>>& templates,
                         size_t total)
    : built_(static_cast<uint32_t>(total)),
      capacity_(static_cast<uint32_t>(
          std::min<size_t>(2 * std::max<size_t>(total, kBuckets), kEnd - 1))),
      owner_(new uint32_t[capacity_]),
      size_(static_cast<uint32_t>(total)) {
  // Rows beyond the built ones are only reserved: the memory is touched when appended.
  descriptors_.create(static_cast<int>(capacity_), kDescriptorBytes, CV_8UC1);
  uint32_t g = 0;
  for (size_t t = 0; t < templates.size(); ++t) {
    const cv::Mat& d = templates[t]->features.descriptors;
    if (d.rows > 0)
      d.copyTo(descriptors_.rowRange(static_cast<int>(g), static_cast<int>(g) + d.rows));
    std::fill(owner_.get() + g, owner_.get() + g + d.rows, static_cast<uint32_t>(t));
    g += static_cast<uint32_t>(d.rows);
  }
  // Each table by a counting sort over its chunk values: features in index order per bucket.
  offsets_.assign(kChunks, std::vector<uint32_t>(kBuckets + 1, 0));
  entries_.assign(kChunks, std::vector<uint32_t>(total));
  for (int c = 0; c < kChunks; ++c) {
    std::vector<uint32_t>& offsets = offsets_[c];
    for (uint32_t f = 0; f < built_; ++f) ++offsets[ChunkValue(Descriptor(f), c) + 1];
    for (size_t v = 0; v < kBuckets; ++v) offsets[v + 1] += offsets[v];
    std::vector<uint32_t> fill(offsets.begin(), offsets.end() - 1);
    for (uint32_t f = 0; f < built_; ++f) entries_[c][fill[ChunkValue(Descriptor(f), c)]++] = f;
  }
}

template <typename Visit>
void IndexTables::ForEachInBucket(int c, uint32_t v, uint32_t bound, const Visit& visit) const {
  const std::vector<uint32_t>& entries = entries_[c];
  const uint32_t end = offsets_[c][v + 1];
  for (uint32_t e = offsets_[c][v]; e < end; ++e) {
    // The bucket's features lie anywhere in the descriptor copy (56 MB at 1000 templates):
    // asked for 16 entries ahead, they are mostly in cache when compared (1000 templates:
    // 284 -> 144 ms per frame; 32 ahead 148, 8 ahead 156).
    if (e + kPrefetchAhead < end) __builtin_prefetch(Descriptor(entries[e + kPrefetchAhead]));
    visit(entries[e]);
  }
  if (bound <= built_) return;
  for (uint32_t e = heads_[c * kBuckets + v].load(std::memory_order_acquire);
       e != kEnd && built_ + e < bound; e = next_[c][e].load(std::memory_order_acquire)) {
    visit(built_ + e);
  }
}

bool IndexTables::Append(uint32_t expected, const cv::Mat& descriptors, uint32_t slot) {
  absl::MutexLock lock(&append_mu_);
  if (size_ != expected || capacity_ - size_ < static_cast<uint32_t>(descriptors.rows)) {
    return false;
  }
  if (heads_ == nullptr) {
    const size_t buckets = kChunks * kBuckets;
    heads_.reset(new std::atomic<uint32_t>[buckets]);
    for (size_t b = 0; b < buckets; ++b) heads_[b].store(kEnd, std::memory_order_relaxed);
    tails_.reset(new uint32_t[buckets]);
    std::fill(tails_.get(), tails_.get() + buckets, kEnd);
    for (int c = 0; c < kChunks; ++c)
      next_.emplace_back(new std::atomic<uint32_t>[capacity_ - built_]);
  }
  for (int r = 0; r < descriptors.rows; ++r) {
    const uint32_t g = size_ + static_cast<uint32_t>(r);
    unsigned char* row = descriptors_.ptr<unsigned char>(static_cast<int>(g));
    std::memcpy(row, descriptors.ptr<unsigned char>(r), kDescriptorBytes);
    owner_[g] = slot;
    const uint32_t e = g - built_;
    for (int c = 0; c < kChunks; ++c) {
      next_[c][e].store(kEnd, std::memory_order_relaxed);
      uint32_t& tail = tails_[c * kBuckets + ChunkValue(row, c)];
      std::atomic<uint32_t>& link = tail == kEnd ? heads_[c * kBuckets + ChunkValue(row, c)]
                                                 : next_[c][tail];
      link.store(e, std::memory_order_release);
      tail = e;
    }
  }
  size_ += static_cast<uint32_t>(descriptors.rows);
  return true;
}

size_t IndexTables::MemoryBytes(uint32_t features) const {
  size_t bytes = size_t{features} * (kDescriptorBytes + sizeof(uint32_t));
  for (int c = 0; c < kChunks; ++c) {
    bytes += (offsets_[c].size() + entries_[c].size()) * sizeof(uint32_t);
  }
  if (features > built_) {
    bytes += size_t{kChunks} * (2 * kBuckets + (features - built_)) * sizeof(uint32_t);
  }
  return bytes;
}

}  // namespace internal

namespace {

// InvalidArgument for a null template or descriptors of another shape than the index's.
absl::Status CheckTemplate(const Template* t) {
  if (t == nullptr) return absl::InvalidArgumentError("template index: null template");
  const cv::Mat& d = t->features.descriptors;
  if (!d.empty() && (d.cols != kDescriptorBytes || d.type() != CV_8UC1)) {
    return absl::InvalidArgumentError(absl::StrCat(
        "template index: template '", t->id, "' has descriptors of ", d.cols, " columns"));
  }
  return absl::OkStatus();
}

}  // namespace

absl::StatusOr<TemplateIndex> TemplateIndex::Build(
    std::vector<std::shared_ptr<const Template>> templates, const TemplateIndexOptions& options) {
  if (absl::Status status = options.Validate(); !status.ok()) return status;
  TemplateIndex index;
  index.options_ = options;
  size_t total = 0;
  for (const std::shared_ptr<const Template>& t : templates) {
    if (absl::Status status = CheckTemplate(t.get()); !status.ok()) return status;
    index.first_.push_back(static_cast<uint32_t>(total));
    total += static_cast<size_t>(t->features.descriptors.rows);
  }
  // Room to append as many again (internal::IndexTables), within the 32-bit feature numbers.
  if (total >= std::numeric_limits<uint32_t>::max() / 4) {
    return absl::ResourceExhaustedError("template index: too many template features");
  }
  index.templates_ = std::move(templates);
  index.position_of_slot_.resize(index.templates_.size());
  std::iota(index.position_of_slot_.begin(), index.position_of_slot_.end(), 0);
  // Below min_templates Candidates answers every template without a look at the tables: none is
  // built (16 tables of 65 537 offsets, 4 MB, on every registry change otherwise).
  if (!index.Votes()) return index;
  index.tables_ = std::make_shared<internal::IndexTables>(index.templates_, total);
  index.features_ = static_cast<uint32_t>(total);
  return index;
}

absl::StatusOr<TemplateIndex> TemplateIndex::With(std::shared_ptr<const Template> added,
                                                  size_t position,
                                                  const Template* removed) const {
  if (added != nullptr) IAMRI_RETURN_IF_ERROR(CheckTemplate(added.get()));
  std::vector<std::shared_ptr<const Template>> templates;
  templates.reserve(templates_.size() + 1);
  int removed_position = -1;
  for (size_t t = 0; t < templates_.size(); ++t) {
    if (templates_[t].get() == removed) {
      removed_position = static_cast<int>(t);
    } else {
      templates.push_back(templates_[t]);
    }
  }
  if (removed != nullptr && removed_position < 0) {
    return absl::InvalidArgumentError(
        absl::StrCat("template index: template '", removed->id, "' is not in the index"));
  }
  position = std::min(position, templates.size());
  if (added != nullptr) templates.insert(templates.begin() + position, added);
  const uint32_t added_features = added == nullptr ? 0 : added->features.descriptors.rows;
  const uint32_t dead_features =
      dead_features_ + (removed == nullptr ? 0 : removed->features.descriptors.rows);
  const uint32_t live_features = features_ + added_features - dead_features;
  // Built again when it would not vote, when the dead features outnumber half the live ones,
  // or when the tables take no more (full, or grown by another index meanwhile).
  const uint32_t slot = static_cast<uint32_t>(position_of_slot_.size());
  if (tables_ == nullptr || static_cast<int>(templates.size()) < options_.min_templates ||
      2 * size_t{dead_features} > live_features ||
      (added != nullptr && !tables_->Append(features_, added->features.descriptors, slot))) {
    return Build(std::move(templates), options_);
  }
  TemplateIndex index;
  index.options_ = options_;
  index.templates_ = std::move(templates);
  index.position_of_slot_ = position_of_slot_;
  for (int32_t& p : index.position_of_slot_) {
    if (p < 0) continue;
    if (p == removed_position) {
      p = -1;
      continue;
    }
    if (removed_position >= 0 && p > removed_position) --p;
    if (added != nullptr && p >= static_cast<int32_t>(position)) ++p;
  }
  index.first_ = first_;
  if (added != nullptr) {
    index.position_of_slot_.push_back(static_cast<int32_t>(position));
    index.first_.push_back(features_);
  }
  index.tables_ = tables_;
  index.features_ = features_ + added_features;
  index.dead_features_ = dead_features;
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
bool LeadsCompetitors(const NearestFeatures& n, int margin, const internal::IndexTables& tables) {
  if (margin == 0) return true;
  const uint32_t nearest = n.feature(0);
  const unsigned char* nearest_descriptor = tables.Descriptor(nearest);
  for (int i = 1; i < n.size(); ++i) {
    const uint32_t g = n.feature(i);
    if (tables.Owner(g) == tables.Owner(nearest) ||
        HammingDistance(tables.Descriptor(g), nearest_descriptor) == 0) {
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
// select (the first `features` of `tables`, those of removed slots left out): the features
// within max_distance go to its NearestFeatures, and the pairs within nearest_margin of its
// nearest one so far to `hits` (that distance only falls, so a pair left out could never be
// kept). Bucket by bucket: the frame features sharing a chunk value are compared with that
// bucket's template features together, so each template descriptor is read once per bucket
// (chunk values are far from uniform: the common ones fill large buckets that many frame
// features look up).
void CompareBuckets(const cv::Mat& frame_descriptors, const internal::IndexTables& tables,
                    uint32_t features, const std::vector<int32_t>* position_of_slot,
                    const TemplateIndexOptions& options, std::vector<NearestFeatures>* nearest,
                    std::vector<Hit>* hits) {
  const int frames = frame_descriptors.rows;
  std::vector<std::pair<uint32_t, int>> by_value(frames);  // (chunk value, frame feature).
  for (int c = 0; c < kChunks; ++c) {
    for (int f = 0; f < frames; ++f) {
      by_value[f] = {ChunkValue(frame_descriptors.ptr<unsigned char>(f), c), f};
    }
    std::sort(by_value.begin(), by_value.end());
    for (int run = 0, end = 0; run < frames; run = end) {
      const uint32_t v = by_value[run].first;
      while (end < frames && by_value[end].first == v) ++end;
      tables.ForEachInBucket(c, v, features, [&](uint32_t g) {
        if (position_of_slot != nullptr && (*position_of_slot)[tables.Owner(g)] < 0) return;
        const unsigned char* feature = tables.Descriptor(g);
        for (int i = run; i < end; ++i) {
          const int f = by_value[i].second;
          const int d = HammingDistance(frame_descriptors.ptr<unsigned char>(f), feature);
          if (d >= options.max_distance) continue;
          NearestFeatures& n = (*nearest)[f];
          n.Add(d, g);
          if (d - n.distance(0) <= options.nearest_margin) hits->push_back(Hit{f, g, d});
        }
      });
    }
  }
}

}  // namespace

std::vector<std::vector<Match>> TemplateIndex::MatchFrame(const cv::Mat& frame_descriptors) const {
  std::vector<std::vector<Match>> matches(templates_.size());
  if (frame_descriptors.empty() || frame_descriptors.cols != kDescriptorBytes ||
      tables_ == nullptr || features_ == dead_features_) {
    return matches;
  }
  const int frames = frame_descriptors.rows;
  std::vector<NearestFeatures> nearest(frames);
  std::vector<Hit> hits;
  CompareBuckets(frame_descriptors, *tables_, features_,
                 dead_features_ > 0 ? &position_of_slot_ : nullptr, options_, &nearest, &hits);
  std::vector<char> votes(frames);
  for (int f = 0; f < frames; ++f) {
    votes[f] = nearest[f].size() > 0 &&
               LeadsCompetitors(nearest[f], options_.competitor_margin, *tables_);
  }
  // A pair sharing several chunks is found in each of their tables.
  std::sort(hits.begin(), hits.end(),
            [](const Hit& a, const Hit& b) { return a.f != b.f ? a.f < b.f : a.g < b.g; });
  for (size_t i = 0; i < hits.size(); ++i) {
    const Hit& hit = hits[i];
    if (!votes[hit.f]) continue;
    if (i > 0 && hits[i - 1].f == hit.f && hits[i - 1].g == hit.g) continue;
    if (hit.d - nearest[hit.f].distance(0) > options_.nearest_margin) continue;
    const uint32_t slot = tables_->Owner(hit.g);
    matches[position_of_slot_[slot]].push_back(
        Match{static_cast<int>(hit.g - first_[slot]), hit.f, hit.d});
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
  return tables_ == nullptr ? 0 : tables_->MemoryBytes(features_);
}

}  // namespace iamri
