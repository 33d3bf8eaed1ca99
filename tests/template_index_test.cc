// The index over many templates (core/template_index.h): what its tables find, and that
// identifying a frame over many templates through it finds exactly the detections of
// identifying it one template at a time.
#include "core/template_index.h"

#include <gtest/gtest.h>

#include <atomic>
#include <map>
#include <memory>
#include <opencv2/imgproc.hpp>
#include <random>
#include <set>
#include <string>
#include <thread>
#include <tuple>
#include <vector>

#include "core/descriptor.h"
#include "core/identifier.h"
#include "core/matching.h"
#include "tests/scene.h"

namespace iamri {
namespace {

using testing::ApplyLightField;
using testing::BlurAndNoise;
using testing::ComposeScene;
using testing::LoadPhoto;
using testing::PlaceTemplate;

// A template of `rows` random descriptors (keypoints at the origin: only descriptors matter).
std::shared_ptr<const Template> RandomTemplate(const std::string& id, int rows,
                                               std::mt19937* rng) {
  auto t = std::make_shared<Template>();
  t->id = id;
  t->features.descriptors.create(rows, kDescriptorBytes, CV_8UC1);
  for (int r = 0; r < rows; ++r) {
    for (int b = 0; b < kDescriptorBytes; ++b) {
      t->features.descriptors.at<unsigned char>(r, b) = static_cast<unsigned char>((*rng)() & 0xFF);
    }
  }
  t->features.keypoints.assign(rows, cv::KeyPoint(0.0f, 0.0f, 31.0f));
  return t;
}

// `count` templates "t0", "t1", ... of `rows` random descriptors each.
std::vector<std::shared_ptr<const Template>> RandomTemplates(int count, int rows,
                                                             std::mt19937* rng) {
  std::vector<std::shared_ptr<const Template>> templates;
  for (int t = 0; t < count; ++t) {
    templates.push_back(RandomTemplate("t" + std::to_string(t), rows, rng));
  }
  return templates;
}

// `row` of `from` with `bits` distinct bits flipped.
void CopyWithFlips(const cv::Mat& from, int row, int bits, std::mt19937* rng, cv::Mat* to,
                   int to_row) {
  from.row(row).copyTo(to->row(to_row));
  std::vector<int> positions(kDescriptorBits);
  for (int i = 0; i < kDescriptorBits; ++i) positions[i] = i;
  std::shuffle(positions.begin(), positions.end(), *rng);
  for (int i = 0; i < bits; ++i) {
    to->at<unsigned char>(to_row, positions[i] / 8) ^=
        static_cast<unsigned char>(1 << (positions[i] % 8));
  }
}

TEST(TemplateIndexTest, FindsEveryPairWithinFifteenBitsAndOnlyTruePairs) {
  std::mt19937 rng(7);
  const std::vector<std::shared_ptr<const Template>> templates = RandomTemplates(3, 500, &rng);
  TemplateIndexOptions options;
  options.max_distance = 60;
  options.nearest_margin = options.max_distance;  // Every pair within the radius.
  options.min_templates = 1;  // The tables are built only when the index votes.
  absl::StatusOr<TemplateIndex> index = TemplateIndex::Build(templates, options);
  ASSERT_TRUE(index.ok()) << index.status();
  // 300 frame descriptors: copies of template features with 0..40 bits flipped, and random ones.
  cv::Mat frame = RandomTemplate("frame", 400, &rng)->features.descriptors.clone();
  std::set<std::tuple<int, int, int>> planted;  // (template, feature, frame row) within 15 bits.
  for (int f = 0; f < 300; ++f) {
    const int t = f % 3;
    const int feature = (f * 7) % 500;
    const int bits = f % 41;
    CopyWithFlips(templates[t]->features.descriptors, feature, bits, &rng, &frame, f);
    if (bits <= 15) planted.insert({t, feature, f});
  }
  const std::vector<std::vector<Match>> found = index->MatchFrame(frame);
  ASSERT_EQ(found.size(), templates.size());
  std::set<std::tuple<int, int, int>> reported;
  for (int t = 0; t < 3; ++t) {
    for (const Match& m : found[t]) {
      const int d =
          HammingDistance(templates[t]->features.descriptors.ptr<unsigned char>(m.template_index),
                          frame.ptr<unsigned char>(m.frame_index));
      EXPECT_EQ(m.distance, d);
      EXPECT_LT(d, options.max_distance);
      EXPECT_TRUE(reported.insert({t, m.template_index, m.frame_index}).second) << "reported twice";
    }
  }
  for (const auto& pair : planted) EXPECT_EQ(reported.count(pair), 1u);
  // Beyond 15 bits the tables find most pairs, not all (the probability in the header).
  EXPECT_GT(reported.size(), planted.size());
}

// Two templates t0, t1 of 50 random features and 5 frame rows: row f is feature f of t0 with
// near[f] bits flipped, and t1's feature f that row with far[f] bits flipped (so that the pair
// differs in exactly far[f] bits). Every pair is within 15 bits, so the tables find it for sure
// (one of 16 chunks is left whole).
struct PlantedRows {
  std::vector<std::shared_ptr<const Template>> templates;
  cv::Mat frame;
};
PlantedRows PlantRows(uint32_t seed) {
  const std::vector<int> near = {2, 2, 8, 0, 1};
  const std::vector<int> far = {8, 9, 12, 6, 15};
  std::mt19937 rng(seed);
  PlantedRows planted{RandomTemplates(2, 50, &rng),
                      cv::Mat(static_cast<int>(near.size()), kDescriptorBytes, CV_8UC1)};
  auto t1 = std::make_shared<Template>(*planted.templates[1]);
  t1->features.descriptors = planted.templates[1]->features.descriptors.clone();
  for (int f = 0; f < planted.frame.rows; ++f) {
    CopyWithFlips(planted.templates[0]->features.descriptors, f, near[f], &rng, &planted.frame, f);
    CopyWithFlips(planted.frame, f, far[f], &rng, &t1->features.descriptors, f);
  }
  planted.templates[1] = t1;
  return planted;
}

// The frame rows of `matches`, in their order.
std::vector<int> Rows(const std::vector<Match>& matches) {
  std::vector<int> r;
  for (const Match& m : matches) r.push_back(m.frame_index);
  return r;
}

// A frame feature keeps only the pairs within nearest_margin bits of its nearest one, over every
// template: the chance matches of other templates are left out where its own template is nearer.
TEST(TemplateIndexTest, KeepsOnlyPairsNearTheNearestOne) {
  const PlantedRows planted = PlantRows(11);
  const std::vector<std::shared_ptr<const Template>>& templates = planted.templates;
  const cv::Mat& frame = planted.frame;
  TemplateIndexOptions options;
  options.min_templates = 1;
  options.nearest_margin = 6;
  options.competitor_margin = 0;  // Every frame feature votes.
  absl::StatusOr<TemplateIndex> index = TemplateIndex::Build(templates, options);
  ASSERT_TRUE(index.ok()) << index.status();
  const std::vector<std::vector<Match>> found = index->MatchFrame(frame);
  ASSERT_EQ(found.size(), 2u);
  // t1's pair is kept where it is within 6 bits of t0's: rows 0 (2 / 8), 2 (8 / 12), 3 (0 / 6).
  EXPECT_EQ(Rows(found[0]), (std::vector<int>{0, 1, 2, 3, 4}));
  EXPECT_EQ(Rows(found[1]), (std::vector<int>{0, 2, 3}));
  // With a margin of max_distance every pair within max_distance is kept.
  options.nearest_margin = options.max_distance;
  index = TemplateIndex::Build(templates, options);
  ASSERT_TRUE(index.ok()) << index.status();
  EXPECT_EQ(Rows(index->MatchFrame(frame)[1]), (std::vector<int>{0, 1, 2, 3, 4}));
}

// A frame feature votes only where its nearest template feature is nearer by competitor_margin
// bits than every other template's; the very same descriptor in another template (one module
// under two ids) is no competitor.
TEST(TemplateIndexTest, VotesOnlyWhereTheNearestTemplateLeadsTheOthers) {
  const PlantedRows planted = PlantRows(13);
  const std::vector<std::shared_ptr<const Template>>& templates = planted.templates;
  const cv::Mat& frame = planted.frame;
  TemplateIndexOptions options;
  options.min_templates = 1;
  options.competitor_margin = 6;
  absl::StatusOr<TemplateIndex> index = TemplateIndex::Build({templates[0], templates[1]}, options);
  ASSERT_TRUE(index.ok()) << index.status();
  std::vector<std::vector<Match>> found = index->MatchFrame(frame);
  ASSERT_EQ(found.size(), 2u);
  // t0 leads t1 by 6, 7, 4, 6 and 14 bits: row 2 does not vote.
  EXPECT_EQ(Rows(found[0]), (std::vector<int>{0, 1, 3, 4}));
  EXPECT_TRUE(found[1].empty());
  // A copy of t0 under another id: both keep every vote of t0.
  auto copy = std::make_shared<Template>(*templates[0]);
  copy->id = "t0-again";
  index = TemplateIndex::Build({templates[0], templates[1], copy}, options);
  ASSERT_TRUE(index.ok()) << index.status();
  found = index->MatchFrame(frame);
  ASSERT_EQ(found.size(), 3u);
  EXPECT_EQ(Rows(found[0]), (std::vector<int>{0, 1, 3, 4}));
  EXPECT_EQ(Rows(found[2]), (std::vector<int>{0, 1, 3, 4}));
  EXPECT_TRUE(found[1].empty());
  // Without the test every row votes for its nearest template.
  options.competitor_margin = 0;
  index = TemplateIndex::Build({templates[0], templates[1]}, options);
  ASSERT_TRUE(index.ok()) << index.status();
  EXPECT_EQ(Rows(index->MatchFrame(frame)[0]), (std::vector<int>{0, 1, 2, 3, 4}));
}

// Below min_templates every template is a candidate whatever the frame holds (exact
// identification) and the index holds no tables; from min_templates on the vote decides, and
// random descriptors win none.
TEST(TemplateIndexTest, EveryTemplateIsACandidateBelowMinTemplates) {
  std::mt19937 rng(5);
  const std::vector<std::shared_ptr<const Template>> templates = RandomTemplates(3, 200, &rng);
  Features frame;
  frame.descriptors = RandomTemplate("frame", 300, &rng)->features.descriptors;
  frame.keypoints.assign(300, cv::KeyPoint(10.0f, 10.0f, 31.0f));
  frame.image_size = cv::Size(640, 480);
  TemplateIndexOptions options;
  options.min_templates = 4;
  absl::StatusOr<TemplateIndex> few = TemplateIndex::Build(templates, options);
  ASSERT_TRUE(few.ok()) << few.status();
  EXPECT_EQ(few->Candidates(frame, SecondLookOptions()), (std::vector<int>{0, 1, 2}));
  EXPECT_FALSE(few->Votes());
  EXPECT_EQ(few->MemoryBytes(), 0u);
  const std::vector<std::vector<Match>> unmatched = few->MatchFrame(frame.descriptors);
  ASSERT_EQ(unmatched.size(), 3u);
  for (const std::vector<Match>& m : unmatched) EXPECT_TRUE(m.empty());
  options.min_templates = 3;
  absl::StatusOr<TemplateIndex> voting = TemplateIndex::Build(templates, options);
  ASSERT_TRUE(voting.ok()) << voting.status();
  EXPECT_TRUE(voting->Votes());
  // 16 tables of 65 537 offsets and 600 entries, and the 600 descriptors.
  EXPECT_GE(voting->MemoryBytes(), 16 * (65537 + 600) * sizeof(uint32_t) + 600 * 32);
  EXPECT_TRUE(voting->Candidates(frame, SecondLookOptions()).empty());
}

TEST(TemplateIndexTest, BadInputGivesClearStatuses) {
  EXPECT_EQ(TemplateIndex::Build({nullptr}, {}).status().code(),
            absl::StatusCode::kInvalidArgument);
  TemplateIndexOptions options;
  options.max_distance = 0;
  EXPECT_EQ(TemplateIndex::Build({}, options).status().code(), absl::StatusCode::kInvalidArgument);
  options = TemplateIndexOptions();
  options.nearest_margin = -1;
  EXPECT_EQ(TemplateIndex::Build({}, options).status().code(), absl::StatusCode::kInvalidArgument);
  options = TemplateIndexOptions();
  options.competitor_margin = -1;
  EXPECT_EQ(TemplateIndex::Build({}, options).status().code(), absl::StatusCode::kInvalidArgument);
  options = TemplateIndexOptions();
  options.min_votes = 1;
  EXPECT_EQ(TemplateIndex::Build({}, options).status().code(), absl::StatusCode::kInvalidArgument);
  absl::StatusOr<TemplateIndex> empty = TemplateIndex::Build({}, {});
  ASSERT_TRUE(empty.ok());
  std::mt19937 rng(3);
  EXPECT_TRUE(empty->MatchFrame(RandomTemplate("f", 10, &rng)->features.descriptors).empty());
}

// Per template (by id), its matches as (template feature, frame feature, distance).
using MatchSets = std::map<std::string, std::vector<std::tuple<int, int, int>>>;
MatchSets MatchesById(const TemplateIndex& index, const cv::Mat& frame) {
  const std::vector<std::vector<Match>> found = index.MatchFrame(frame);
  MatchSets sets;
  for (size_t t = 0; t < found.size(); ++t) {
    auto& set = sets[index.templates()[t]->id];
    for (const Match& m : found[t]) set.emplace_back(m.template_index, m.frame_index, m.distance);
  }
  return sets;
}

std::vector<std::string> Ids(const TemplateIndex& index) {
  std::vector<std::string> ids;
  for (const auto& t : index.templates()) ids.push_back(t->id);
  return ids;
}

// 300 frame descriptors: copies of the first features of `templates` with 0-30 bits flipped.
cv::Mat FrameOf(const std::vector<std::shared_ptr<const Template>>& templates, std::mt19937* rng) {
  cv::Mat frame(300, kDescriptorBytes, CV_8UC1);
  for (int f = 0; f < frame.rows; ++f) {
    const Template& t = *templates[f % templates.size()];
    CopyWithFlips(t.features.descriptors, f % t.features.descriptors.rows, f % 31, rng, &frame, f);
  }
  return frame;
}

// `count` random templates of `rows` features, a frame holding copies of their features, and
// options under which the index votes from one template on.
struct GrowingCase {
  std::vector<std::shared_ptr<const Template>> templates;
  cv::Mat frame;
  TemplateIndexOptions options;
};
GrowingCase MakeGrowingCase(uint32_t seed, int count, int rows) {
  std::mt19937 rng(seed);
  GrowingCase c;
  c.templates = RandomTemplates(count, rows, &rng);
  c.frame = FrameOf(c.templates, &rng);
  c.options.min_templates = 1;
  return c;
}

// Templates added one at a time (With, the tables grown, not rebuilt) answer as the index
// built at once over the same templates; removing them too, through the rebuild once half the
// features are dead; and every earlier index keeps answering as it did.
TEST(TemplateIndexTest, IndexGrownOneTemplateAtATimeAnswersAsBuiltAtOnce) {
  const GrowingCase c = MakeGrowingCase(17, 40, 300);
  const std::vector<std::shared_ptr<const Template>>& templates = c.templates;
  const cv::Mat& frame = c.frame;
  const TemplateIndexOptions& options = c.options;
  absl::StatusOr<TemplateIndex> grown = TemplateIndex::Build({}, options);
  ASSERT_TRUE(grown.ok()) << grown.status();
  std::vector<TemplateIndex> earlier;
  std::vector<MatchSets> earlier_answers;
  for (const std::shared_ptr<const Template>& t : templates) {
    absl::StatusOr<TemplateIndex> next = grown->With(t, grown->templates().size(), nullptr);
    ASSERT_TRUE(next.ok()) << next.status();
    earlier.push_back(*std::move(grown));
    earlier_answers.push_back(MatchesById(earlier.back(), frame));
    grown = *std::move(next);
    absl::StatusOr<TemplateIndex> built = TemplateIndex::Build(grown->templates(), options);
    ASSERT_TRUE(built.ok()) << built.status();
    ASSERT_EQ(MatchesById(*grown, frame), MatchesById(*built, frame)) << t->id;
  }
  for (size_t i = 0; i < earlier.size(); ++i) {
    EXPECT_EQ(MatchesById(earlier[i], frame), earlier_answers[i]) << i;
  }
  size_t matched = 0;
  for (const auto& [id, set] : MatchesById(*grown, frame)) matched += set.size();
  EXPECT_GT(matched, 100u);  // The frame's planted pairs are found.

  // Removing every other template: the dead features are left out until they are half the
  // live ones, then the tables are built again; either way the answer is the built index's.
  for (int t = 0; t < 40; t += 2) {
    absl::StatusOr<TemplateIndex> next = grown->With(nullptr, 0, templates[t].get());
    ASSERT_TRUE(next.ok()) << next.status();
    grown = *std::move(next);
    absl::StatusOr<TemplateIndex> built = TemplateIndex::Build(grown->templates(), options);
    ASSERT_TRUE(built.ok()) << built.status();
    ASSERT_EQ(MatchesById(*grown, frame), MatchesById(*built, frame)) << templates[t]->id;
  }
  EXPECT_EQ(grown->templates().size(), 20u);
  // A template put at a position: templates() in that order, its matches those it holds.
  absl::StatusOr<TemplateIndex> placed = grown->With(templates[0], 1, nullptr);
  ASSERT_TRUE(placed.ok()) << placed.status();
  EXPECT_EQ(Ids(*placed)[1], "t0");
  EXPECT_EQ(Ids(*placed)[0], "t1");
  EXPECT_FALSE(MatchesById(*placed, frame)["t0"].empty());
  // A template the index does not hold cannot be removed.
  EXPECT_EQ(grown->With(nullptr, 0, templates[0].get()).status().code(),
            absl::StatusCode::kInvalidArgument);
}

// Indexes read their tables while another index appends to them (run under TSan by
// scripts/sanitize.sh): each answers as it did alone.
TEST(TemplateIndexTest, IndexesReadWhileTheSharedTablesGrow) {
  const GrowingCase c = MakeGrowingCase(19, 60, 200);
  const std::vector<std::shared_ptr<const Template>>& templates = c.templates;
  const cv::Mat& frame = c.frame;
  const TemplateIndexOptions& options = c.options;
  absl::StatusOr<TemplateIndex> index = TemplateIndex::Build({templates[0]}, options);
  ASSERT_TRUE(index.ok()) << index.status();
  for (int t = 1; t < 20; ++t) {
    index = index->With(templates[t], t, nullptr);
    ASSERT_TRUE(index.ok()) << index.status();
  }
  const TemplateIndex reader = *index;
  const MatchSets expected = MatchesById(reader, frame);
  std::atomic<bool> done{false};
  int differing = 0;
  std::thread reading([&] {
    while (!done.load()) differing += MatchesById(reader, frame) != expected;
  });
  for (int t = 20; t < 60; ++t) {
    index = index->With(templates[t], t, nullptr);
    ASSERT_TRUE(index.ok()) << index.status();
  }
  done.store(true);
  reading.join();
  EXPECT_EQ(differing, 0);
  EXPECT_EQ(MatchesById(reader, frame), expected);
}

// Distinct templates (photographs and crops of them) and frames that hold some of them.
class ManyTemplatesTest : public ::testing::Test {
 protected:
  void SetUp() override {
    // The index's vote even for these 18 templates (by default it is consulted from 32 on).
    IdentifierOptions options;
    options.index.min_templates = 1;
    absl::StatusOr<Identifier> identifier = Identifier::Create(options);
    ASSERT_TRUE(identifier.ok()) << identifier.status();
    identifier_.emplace(std::move(*identifier));
    box_ = LoadPhoto("box.png");
    cv::resize(LoadPhoto("graf1.png"), graf_, cv::Size(400, 320), 0, 0, cv::INTER_AREA);
    background_ = LoadPhoto("fruits.jpg");
    Add("box", box_);
    Add("graf", graf_);
    for (const char* name : {"building.jpg", "home.jpg", "baboon.jpg", "starry_night.jpg",
                             "messi5.jpg", "aero1.jpg", "butterfly.jpg", "leuvenA.jpg"}) {
      const cv::Mat photo = LoadPhoto(name);
      // The photograph's halves, 400 px wide: other modules than the whole one.
      for (const int side : {0, 1}) {
        cv::Mat half;
        cv::resize(photo(cv::Rect(side * (photo.cols / 2), 0, photo.cols / 2, photo.rows)), half,
                   cv::Size(400, 400 * photo.rows / (photo.cols / 2)), 0, 0, cv::INTER_AREA);
        Add(std::string(name, std::string(name).find('.')) + (side == 0 ? "-left" : "-right"),
            half);
      }
    }
    absl::StatusOr<TemplateIndex> index = identifier_->BuildIndex(templates_);
    ASSERT_TRUE(index.ok()) << index.status();
    index_.emplace(std::move(*index));
  }

  void Add(const std::string& id, const cv::Mat& image) {
    absl::StatusOr<Template> prepared = identifier_->PrepareTemplate(id, image);
    ASSERT_TRUE(prepared.ok()) << prepared.status();
    templates_.push_back(std::make_shared<const Template>(std::move(*prepared)));
  }

  // Identifies `frame` through the index and one template at a time; expects the same
  // detections in the same order and returns them.
  std::vector<Detection> ExpectSameDetections(const cv::Mat& frame) {
    absl::StatusOr<IdentifyResult> many = identifier_->Identify(frame, *index_, {});
    EXPECT_TRUE(many.ok()) << many.status();
    if (!many.ok()) return {};
    std::vector<Detection> one_at_a_time;
    for (const std::shared_ptr<const Template>& t : templates_) {
      const Template* single[] = {t.get()};
      absl::StatusOr<IdentifyResult> one = identifier_->Identify(frame, single, {});
      EXPECT_TRUE(one.ok()) << one.status();
      if (!one.ok()) return {};
      for (const Detection& d : one->detections) one_at_a_time.push_back(d);
    }
    EXPECT_EQ(many->detections.size(), one_at_a_time.size());
    for (size_t i = 0; i < std::min(many->detections.size(), one_at_a_time.size()); ++i) {
      const Detection& a = many->detections[i];
      const Detection& b = one_at_a_time[i];
      EXPECT_EQ(a.template_id, b.template_id);
      EXPECT_EQ(a.inliers, b.inliers);
      EXPECT_EQ(a.matches, b.matches);
      EXPECT_EQ(a.score, b.score);
      for (int k = 0; k < 9; ++k) EXPECT_EQ(a.homography.val[k], b.homography.val[k]);
    }
    // The index's purpose: most templates are not identified one by one.
    EXPECT_LT(many->identified_templates, static_cast<int>(templates_.size()) / 2);
    return many->detections;
  }

  static int Count(const std::vector<Detection>& found, const std::string& id) {
    int n = 0;
    for (const Detection& d : found) n += d.template_id == id;
    return n;
  }

  std::optional<Identifier> identifier_;
  cv::Mat box_;
  cv::Mat graf_;
  cv::Mat background_;
  std::vector<std::shared_ptr<const Template>> templates_;
  std::optional<TemplateIndex> index_;
};

TEST_F(ManyTemplatesTest, TwoModulesUnderLightAndNoise) {
  cv::Mat frame =
      ComposeScene(background_, box_, {PlaceTemplate(box_.size(), 0.9, 20.0, 0.1, {250, 300})});
  frame = ComposeScene(frame, graf_, {PlaceTemplate(graf_.size(), 0.7, -35.0, -0.1, {600, 560})});
  frame = BlurAndNoise(ApplyLightField(frame, 0.5, 1.3), 1.0, 4.0, 11);
  const std::vector<Detection> found = ExpectSameDetections(frame);
  EXPECT_EQ(Count(found, "box"), 1);
  EXPECT_EQ(Count(found, "graf"), 1);
}

TEST_F(ManyTemplatesTest, AFarModuleAndTwoInstances) {
  const cv::Mat frame = ComposeScene(
      background_, box_,
      {PlaceTemplate(box_.size(), 0.35, 10.0, 0.0, {200, 200}),
       PlaceTemplate(box_.size(), 0.8, 60.0, 0.1, {560, 520}),
       PlaceTemplate(box_.size(), 0.7, -20.0, -0.1, {250, 620})});
  const std::vector<Detection> found = ExpectSameDetections(frame);
  EXPECT_GE(Count(found, "box"), 2);
}

TEST_F(ManyTemplatesTest, TheRealBoxScene) {
  const std::vector<Detection> found = ExpectSameDetections(LoadPhoto("box_in_scene.png"));
  EXPECT_EQ(Count(found, "box"), 1);
}

// One module registered under two ids: through the index both are found, as one at a time.
TEST_F(ManyTemplatesTest, OneModuleUnderTwoIds) {
  Add("box-again", box_);
  absl::StatusOr<TemplateIndex> index = identifier_->BuildIndex(templates_);
  ASSERT_TRUE(index.ok()) << index.status();
  index_.emplace(std::move(*index));
  cv::Mat frame =
      ComposeScene(background_, box_, {PlaceTemplate(box_.size(), 0.9, 20.0, 0.1, {250, 300})});
  frame = BlurAndNoise(ApplyLightField(frame, 0.5, 1.3), 1.0, 4.0, 11);
  const std::vector<Detection> found = ExpectSameDetections(frame);
  EXPECT_EQ(Count(found, "box"), 1);
  EXPECT_EQ(Count(found, "box-again"), 1);
}

TEST_F(ManyTemplatesTest, AFrameWithoutModules) {
  EXPECT_TRUE(ExpectSameDetections(ComposeScene(background_, box_, {})).empty());
}

}  // namespace
}  // namespace iamri
