// Stage 6a (beyond the paper): one index over the descriptors of every registered template, so
// that a frame is matched once against all of them and only the templates it may hold go on to
// the per-template matching, RANSAC and second look (issue 9).
//
// The index is multi-index hashing (Norouzi et al., "Fast search in Hamming space with
// multi-index hashing", CVPR 2012): the 256-bit descriptor is cut into 16 chunks of 16 bits, and
// table c lists, for every value of chunk c, the template features holding it. A frame
// descriptor looks up its own 16 chunk values; every template feature found is compared over
// all 256 bits, and kept within max_distance. A pair that differs in d bits shares at least one
// whole chunk with probability about 1 - (1 - (1 - d / 256)^16)^16: 87 % at 32 bits, 66 % at
// 40, 44 % at 48, 27 % at 56, 15 % at 64, 8 % at 72 (exactly 1 below 16 bits).
//
// A frame feature votes only for the template features nearest to it in the whole index (within
// nearest_margin bits of its nearest one, over every template): where a module is in view its
// own features are nearer to the frame's than the chance matches of other modules' are, so the
// chance matches that similar textures of many templates hold are mostly left out. It votes at
// all only when that nearest feature leads the nearest feature of every other template by
// competitor_margin bits (Lowe's ratio test, as a difference, between templates): a chance
// match has chance matches of other templates about as near. A template
// is a candidate when the frame features voting for it agree on one similarity transform (the
// second look's Hough vote, NextCandidate, over every module size) with at least min_votes
// distinct supporters: a template in the frame collects such a cluster, one that is absent
// scatters its chance matches.
//
// Why hand-made and not cv::flann's LSH: FLANN draws its hash bits from the process-wide
// std::rand() state (the same templates give another index, and other candidates, depending on
// what ran before), answers k-nearest-neighbour rather than radius queries (the nearest features
// of 100 templates crowd out the one true match), and keeps its buckets in per-bucket vectors;
// here the tables are two flat arrays each, built deterministically by a counting sort.
//
// Registering templates one after another (the server's registry) does not rebuild the index:
// With appends the new template's features to the tables the previous index shares, behind the
// features it sees (each table's buckets continue in a chain of appended features), and marks a
// removed template's features dead; every index sees only the features it was made with. The
// tables are built again, from the live templates in index order, only when the appended
// features outnumber the built ones or the dead ones half the live ones, so a run of N
// registrations costs O(N) index work in all. An index answers as Build over the same
// templates would, save where equally near features of different templates tie for the few
// nearest a frame feature keeps: there the order the templates were added decides.
//
// Thread-safety: an index is immutable; every method is const and may be called from any number
// of threads at once, With included (appends to the shared tables are serialised among
// themselves, and never touch what an existing index reads).
#ifndef IAMRI_CORE_TEMPLATE_INDEX_H_
#define IAMRI_CORE_TEMPLATE_INDEX_H_

#include <cstdint>
#include <memory>
#include <opencv2/core.hpp>
#include <vector>

#include "absl/status/status.h"
#include "absl/status/statusor.h"
#include "core/second_look.h"
#include "core/types.h"

namespace iamri {

struct Template;  // core/template.h

namespace internal {
class IndexTables;  // core/template_index.cc
}  // namespace internal

struct TemplateIndexOptions {
  // A frame feature is matched to a template feature of the index within this many bits (of
  // 256). True matches of a module in the frame lie mostly below 40, those of a far or blurred
  // one beyond; every template feature holds a chance match of some frame feature from about 36
  // on, which the two tests below mostly leave out.
  int max_distance = 72;
  // A frame feature's matches are kept when they are within this many bits of its nearest one
  // (over every template of the index); 0 keeps its nearest ones only (ties kept), max_distance
  // or more every match.
  int nearest_margin = 0;
  // A frame feature votes only when its nearest template feature is at least this many bits
  // nearer than the nearest feature of any other template; a feature with the very same
  // descriptor is no competitor (one module registered under two ids: both keep their votes).
  // 0: every frame feature votes. Where the test has no competitor among the frame feature's
  // four nearest template features, it votes.
  int competitor_margin = 7;
  // A template is a candidate when at least this many distinct votes agree on one similarity.
  //
  // The defaults were chosen on the envelope's sets beside 100 templates of other modules
  // (bench/harness --configs=crowd: 199 modules in 148 frames, of which one template at a time
  // finds 173) and in bench/iamri_bench_templates (100 templates, 4 frames holding 1.5 of them);
  // crowd time is the sum of the sets' median identify times, two runs at a time on this 2-core
  // machine, x one template the templates bench's 100 templates against one in the same run:
  //   max_distance  nearest    competitor  min_votes  crowd found  crowd time  templates per
  //                 margin     margin                                          frame, x one
  //        40       every        -            8          131         4.7 s      26.75, 19.5 x
  //        48         0          0            3          155         2.4 s       5.50, 3.9 x
  //        56         0          4            3          157         0.7 s       2.00, 2.5 x
  //        64         0          4            3          158         0.8 s       2.25, 2.7 x
  //        64         0          5            3          158         0.6 s       2.00, 1.7 x
  //        64         0          6            3          157         0.6 s       1.75, 1.7 x
  //        64         0          8            3          154         0.5 s       1.50, 1.7 x
  //        72         0          6            3          158         0.6 s       1.75, 1.7 x
  //        72         0          7            3          158         0.5 s       1.50, 1.7 x
  //        (defaults) 80         0          6            3          157         0.6
  //        s       1.75, 1.7 x
  // (the first row is the index as it was first built, every pair within the radius voting;
  // the second the defaults before the competitor test.) Every row found the same detections
  // as one template at a time on the templates bench's 4 frames, and none made a false
  // detection. Without the competitor test, lower min_votes or wider radii found more modules
  // only by letting many more absent templates through (48 bits, min_votes 2: 159 found and a
  // false detection, 6.0 s; 64 bits, min_votes 3: 162, 4.3 s, 9.00 templates per frame).
  // Counting a competitor within more bits of the nearest feature as the same feature (not only
  // the very same descriptor) lets absent templates through again: 16 bits, 1.75 per frame on
  // the templates bench at competitor margin 8; 48 bits, 4.50.
  // These rows were measured with the second look of before c81b501 (regions for 320 px,
  // min_votes 4); with today's the defaults find 161 in the crowd (docs/results.md).
  // With few templates the vote keeps fewer out: ManyTemplatesTest's 18 photographs let
  // 2-6 through per frame (4-8 before the competitor test).
  int min_votes = 3;
  // Below this many templates the index does not vote: every template is a candidate
  // (Candidates), so every template is identified one by one, which is exact. The vote needs
  // matches within max_distance, and modules far away (64-165 px wide) rarely collect enough of
  // them: with the vote forced on the envelope's own four templates (bench/harness
  // --configs=index-3) 175 of its 199 modules are found, 177 one by one (env_far 13 / 15 of
  // 20). A robot's few module types are therefore identified exactly, and the index pays where
  // one-by-one identification would cost the most.
  int min_templates = 32;

  absl::Status Validate() const;
};

class TemplateIndex {
 public:
  // Indexes the descriptors of `templates` (kept alive by the index; their order is the index
  // order). InvalidArgument for a null template or bad options.
  static absl::StatusOr<TemplateIndex> Build(std::vector<std::shared_ptr<const Template>> templates,
                                             const TemplateIndexOptions& options);

  // This index with `removed` (a template of templates(), or null) taken out and `added` (or
  // null) put at `position` of templates() (at most its end); this index stays as it is.
  // InvalidArgument for a template this index does not hold, or descriptors of another shape.
  absl::StatusOr<TemplateIndex> With(std::shared_ptr<const Template> added, size_t position,
                                     const Template* removed) const;

  const std::vector<std::shared_ptr<const Template>>& templates() const { return templates_; }
  const TemplateIndexOptions& options() const { return options_; }

  // Whether the index votes: it holds at least min_templates templates. Only then are the
  // tables and the descriptor copy built.
  bool Votes() const { return static_cast<int>(templates_.size()) >= options_.min_templates; }

  // Per template (index order), the pairs of a frame descriptor and a template descriptor within
  // max_distance that the tables find and that are within nearest_margin of the frame
  // descriptor's nearest pair, for the frame descriptors whose nearest pair leads other
  // templates' by competitor_margin (Match::template_index is the template's own feature
  // index), ordered by frame index, then template feature. Empty lists when the index does not vote
  // (it has no tables then).
  std::vector<std::vector<Match>> MatchFrame(const cv::Mat& frame_descriptors) const;

  // Indices (index order) of the templates whose matches with `frame` (MatchFrame) hold a
  // cluster of min_votes distinct matches agreeing on one similarity; every template when the
  // index holds fewer than min_templates. `bins` gives the vote's bins
  // (scale, rotation, position, agreement); its vote threshold and module size limit are not
  // used.
  std::vector<int> Candidates(const Features& frame, const SecondLookOptions& bins) const;

  // Bytes of the tables and the descriptor copy that hold the features this index sees (not
  // the templates): 0 when the index does not vote.
  size_t MemoryBytes() const;

 private:
  TemplateIndex() = default;

  TemplateIndexOptions options_;
  std::vector<std::shared_ptr<const Template>> templates_;
  // Per slot of the tables (a template added, in order), its position in templates_, or -1
  // once removed; and its first feature: feature g of slot s is feature g - first_[s] of it.
  std::vector<int32_t> position_of_slot_;
  std::vector<uint32_t> first_;
  // The tables (null when the index does not vote), shared with the indexes made from this one
  // by With; this index sees their first `features_` features, `dead_features_` of them removed.
  std::shared_ptr<internal::IndexTables> tables_;
  uint32_t features_ = 0;
  uint32_t dead_features_ = 0;
};

}  // namespace iamri

#endif  // IAMRI_CORE_TEMPLATE_INDEX_H_
