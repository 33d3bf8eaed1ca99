// The second look's geometry (core/second_look.h): which region of the frame a candidate module
// gets, how far it is resized, and where the similarity vote puts a planted module.
#include "core/second_look.h"

#include <gtest/gtest.h>

#include <cmath>
#include <random>
#include <vector>

#include "core/outline.h"

namespace iamri {
namespace {

const cv::Size kFrame(848, 800);

TEST(SecondLookRegionTest, SmallModulesAreEnlargedFully) {
  const SecondLookOptions options;
  // A far module, predicted 100 px across: a square of 1.8 diameters, enlarged 2 x.
  const CandidateRegion far = RegionAround({400, 400}, 100.0, kFrame, options);
  EXPECT_DOUBLE_EQ(far.resize, options.max_upsampling);
  EXPECT_NEAR(far.region.width, options.region_diameters * 100.0, 1.0);
  EXPECT_EQ(far.region.width, far.region.height);
  // At small_module_px itself, still enlarged fully (192 / 160 would give only 1.2 x).
  EXPECT_DOUBLE_EQ(RegionAround({400, 400}, options.small_module_px, kFrame, options).resize,
                   options.max_upsampling);
}

TEST(SecondLookRegionTest, LargerModulesAreResizedToTheTargetDiameter) {
  const SecondLookOptions options;
  for (double diameter : {200.0, 300.0, 400.0}) {
    const CandidateRegion candidate = RegionAround({424, 400}, diameter, kFrame, options);
    EXPECT_NEAR(candidate.resize * diameter, options.target_diameter_px, 1e-9) << diameter;
    EXPECT_DOUBLE_EQ(candidate.module_diameter_px, diameter);
  }
}

TEST(SecondLookRegionTest, RegionStaysInsideTheFrameAndItsPixelBudget) {
  SecondLookOptions options;
  const CandidateRegion corner = RegionAround({10, 790}, 200.0, kFrame, options);
  EXPECT_EQ(corner.region & cv::Rect(cv::Point(0, 0), kFrame), corner.region);
  EXPECT_EQ(corner.region.x, 0);
  EXPECT_EQ(corner.region.y + corner.region.height, kFrame.height);
  // A budget smaller than the resized region shrinks it to the budget.
  options.max_region_pixels = 20000;
  const CandidateRegion capped = RegionAround({424, 400}, 300.0, kFrame, options);
  EXPECT_NEAR(capped.region.area() * capped.resize * capped.resize, 20000.0, 20000.0 * 0.02);
}

// Correspondences of a module whose template (`template_size`) appears in the frame under a
// similarity: `scale`, `rotation_degrees`, template centre at `frame_center`.
std::vector<Correspondence> PlantModule(cv::Size template_size, double scale,
                                        double rotation_degrees, const cv::Point2d& frame_center,
                                        int count, std::mt19937* rng) {
  std::uniform_real_distribution<float> x(0.0f, static_cast<float>(template_size.width));
  std::uniform_real_distribution<float> y(0.0f, static_cast<float>(template_size.height));
  const double radians = rotation_degrees * CV_PI / 180.0;
  const cv::Point2d center(template_size.width / 2.0, template_size.height / 2.0);
  std::vector<Correspondence> planted;
  for (int i = 0; i < count; ++i) {
    Correspondence c;
    c.template_pt = cv::Point2f(x(*rng), y(*rng));
    const cv::Point2d d = cv::Point2d(c.template_pt.x, c.template_pt.y) - center;
    c.frame_pt = cv::Point2f(
        static_cast<float>(frame_center.x +
                           scale * (std::cos(radians) * d.x - std::sin(radians) * d.y)),
        static_cast<float>(frame_center.y +
                           scale * (std::sin(radians) * d.x + std::cos(radians) * d.y)));
    c.template_angle = 40.0f;
    c.frame_angle = static_cast<float>(40.0 + rotation_degrees);
    c.template_size = 62.0f;
    c.frame_size = static_cast<float>(62.0 * scale);
    planted.push_back(c);
  }
  return planted;
}

TEST(SecondLookCandidateTest, FindsAPlantedFarModuleAmongRandomMatches) {
  std::mt19937 rng(7);
  const cv::Size template_size(600, 400);
  const std::vector<cv::Point2d> outline = {{0, 0}, {600, 0}, {600, 400}, {0, 400}};
  // The module at a quarter of its template size (150 px wide, 180 px across) at (300, 500).
  std::vector<Correspondence> correspondences =
      PlantModule(template_size, 0.25, 30.0, {300, 500}, 12, &rng);
  std::uniform_real_distribution<float> u(0.0f, 1.0f);
  for (int i = 0; i < 300; ++i) {
    Correspondence c;
    c.template_pt = cv::Point2f(600 * u(rng), 400 * u(rng));
    c.frame_pt = cv::Point2f(848 * u(rng), 800 * u(rng));
    c.template_angle = 360 * u(rng);
    c.frame_angle = 360 * u(rng);
    c.template_size = 31.0f * (1 + 3 * u(rng));
    c.frame_size = 31.0f * (1 + 3 * u(rng));
    correspondences.push_back(c);
  }
  const std::optional<CandidateRegion> candidate =
      NextCandidate(correspondences, outline, kFrame, SecondLookOptions());
  ASSERT_TRUE(candidate.has_value());
  EXPECT_LT(cv::norm(candidate->module_center - cv::Point2d(300, 500)), 10.0);
  EXPECT_NEAR(candidate->module_diameter_px, 0.25 * std::hypot(600.0, 400.0), 5.0);
  int planted_members = 0;
  for (int i : candidate->members) planted_members += i < 12;
  EXPECT_EQ(planted_members, 12);
}

TEST(SecondLookCandidateTest, NoCandidateFromFewerThanMinVotes) {
  std::mt19937 rng(8);
  const SecondLookOptions options;
  const std::vector<Correspondence> few =
      PlantModule({600, 400}, 0.25, 0.0, {300, 500}, options.min_votes - 1, &rng);
  EXPECT_FALSE(NextCandidate(few, {{0, 0}, {600, 0}, {600, 400}, {0, 400}}, kFrame, options));
}

// Random matches over the whole frame, as a frame's chance matches fall.
void AddRandomMatches(int count, std::mt19937* rng, std::vector<Correspondence>* out) {
  std::uniform_real_distribution<float> u(0.0f, 1.0f);
  for (int i = 0; i < count; ++i) {
    Correspondence c;
    c.template_pt = cv::Point2f(600 * u(*rng), 400 * u(*rng));
    c.frame_pt = cv::Point2f(848 * u(*rng), 800 * u(*rng));
    c.template_angle = 360 * u(*rng);
    c.frame_angle = 360 * u(*rng);
    c.template_size = 31.0f * (1 + 3 * u(*rng));
    c.frame_size = 31.0f * (1 + 3 * u(*rng));
    out->push_back(c);
  }
}

// A large module (half its template size, 360 px across) is looked at when many matches agree
// on it, and passed over when only a few do, as chance clusters; a far module is looked at
// however few agree on it.
TEST(SecondLookCandidateTest, LargeModulesAreLookedAtOnlyWhenTheirClusterIsStrong) {
  const std::vector<cv::Point2d> outline = {{0, 0}, {600, 0}, {600, 400}, {0, 400}};
  const SecondLookOptions options;
  for (const auto& [scale, planted, worth] :
       {std::tuple{0.5, 60, true}, std::tuple{0.5, 4, false}, std::tuple{0.25, 4, true}}) {
    std::mt19937 rng(11);
    std::vector<Correspondence> correspondences =
        PlantModule({600, 400}, scale, 20.0, {420, 400}, planted, &rng);
    AddRandomMatches(200, &rng, &correspondences);
    const std::optional<CandidateRegion> candidate =
        NextCandidate(correspondences, outline, kFrame, options);
    ASSERT_TRUE(candidate.has_value()) << scale << " " << planted;
    EXPECT_LT(cv::norm(candidate->module_center - cv::Point2d(420, 400)), 20.0)
        << scale << " " << planted;
    EXPECT_EQ(candidate->module_diameter_px > options.large_module_px, scale == 0.5);
    EXPECT_EQ(candidate->score >= options.large_module_min_score, planted == 60)
        << scale << " " << planted << " score " << candidate->score;
    EXPECT_EQ(WorthLookingAt(*candidate, options), worth) << scale << " " << planted;
  }
}

// Planted modules among random matches crowded into one corner of the frame (so that chance
// clusters overlap the modules' votes and each other): the finder's candidates, one after
// another and after a set-aside outline, are those NextCandidate finds when it recounts the
// correspondences left each time; and a copy goes on from where its original was.
TEST(SecondLookCandidateTest, FinderGivesWhatARecountOfTheCorrespondencesLeftGives) {
  const cv::Size template_size(600, 400);
  const std::vector<cv::Point2d> outline = {{0, 0}, {600, 0}, {600, 400}, {0, 400}};
  // An outline set aside after the first candidate (frame pixels).
  const std::vector<cv::Point2d> module = {{100, 100}, {260, 100}, {260, 260}, {100, 260}};
  int candidates = 0;
  for (int scene = 0; scene < 12; ++scene) {
    std::mt19937 rng(100 + scene);
    std::vector<Correspondence> all =
        PlantModule(template_size, 0.25, 30.0, {200, 200}, 12, &rng);
    for (const Correspondence& c : PlantModule(template_size, 0.25, 30.0, {240, 230}, 8, &rng)) {
      all.push_back(c);
    }
    for (const Correspondence& c : PlantModule(template_size, 0.2, 95.0, {120, 300}, 6, &rng)) {
      all.push_back(c);
    }
    std::uniform_real_distribution<float> u(0.0f, 1.0f);
    for (int i = 0; i < 500; ++i) {
      Correspondence c;
      c.template_pt = cv::Point2f(600 * u(rng), 400 * u(rng));
      c.frame_pt = cv::Point2f(350 * u(rng), 350 * u(rng));
      c.template_angle = 360 * u(rng);
      c.frame_angle = c.template_angle + 60 * u(rng);
      c.template_size = 62.0f;
      c.frame_size = 62.0f * (0.2f + 0.1f * u(rng));
      all.push_back(c);
    }
    // With one bin examined, a count that kept votes taken would examine a bin left empty.
    SecondLookOptions options;
    options.examined_bins = scene % 2 == 0 ? 1 : 8;
    CandidateFinder finder(all, outline, kFrame, options);
    std::vector<int> left(all.size());  // Indices into `all` of the correspondences left.
    for (int i = 0; i < static_cast<int>(all.size()); ++i) left[i] = i;
    std::optional<CandidateFinder> copy;
    for (int round = 0; round < 6; ++round) {
      std::vector<Correspondence> rest;
      for (int i : left) rest.push_back(all[i]);
      const std::optional<CandidateRegion> recounted =
          NextCandidate(rest, outline, kFrame, options);
      if (round == 2) copy.emplace(finder);
      const std::optional<CandidateRegion> next = finder.Next();
      ASSERT_EQ(next.has_value(), recounted.has_value()) << scene << " " << round;
      if (!next) break;
      ++candidates;
      EXPECT_EQ(next->region, recounted->region) << scene << " " << round;
      EXPECT_EQ(next->module_center, recounted->module_center) << scene << " " << round;
      std::vector<int> members;
      for (int i : recounted->members) members.push_back(left[i]);
      EXPECT_EQ(next->members, members) << scene << " " << round;
      std::vector<char> drop(all.size(), 0);
      for (int i : members) drop[i] = 1;
      if (round == 0) {
        int inside = 0;
        for (int i : left) {
          const bool in = ConvexContains(module, cv::Point2d(all[i].frame_pt.x, all[i].frame_pt.y));
          inside += in && !drop[i];
          drop[i] |= in;
        }
        EXPECT_EQ(finder.SetAside({}, module), inside);
      }
      std::vector<int> kept;
      for (int i : left) {
        if (!drop[i]) kept.push_back(i);
      }
      left = std::move(kept);
      if (round == 2) {
        const std::optional<CandidateRegion> again = copy->Next();
        ASSERT_TRUE(again.has_value());
        EXPECT_EQ(again->members, next->members);
      }
    }
    // Taken correspondences are not set aside again.
    EXPECT_EQ(finder.SetAside({0, 1, 2}, {}), 0) << scene;
  }
  EXPECT_GE(candidates, 24);
}

TEST(SecondLookOptionsTest, ValidateNamesTheBadField) {
  EXPECT_TRUE(SecondLookOptions().Validate().ok());
  SecondLookOptions options;
  options.small_module_px = -1.0;
  EXPECT_NE(options.Validate().message().find("small_module_px"), std::string::npos);
  options = SecondLookOptions();
  options.target_diameter_px = 0.0;
  EXPECT_NE(options.Validate().message().find("target_diameter_px"), std::string::npos);
  options = SecondLookOptions();
  options.region_diameters = 0.5;
  EXPECT_NE(options.Validate().message().find("region_diameters"), std::string::npos);
  options = SecondLookOptions();
  options.large_module_min_score = -1.0;
  EXPECT_NE(options.Validate().message().find("large_module_min_score"), std::string::npos);
}

}  // namespace
}  // namespace iamri
