// What a robot's camera sees (issue 8), each capability pinned on a scene with known truth: a
// module 64 px wide, four instances of one module, linear motion blur of 21 px, two different
// modules in one frame, and frames without any module.
#include <gtest/gtest.h>

#include <cmath>
#include <opencv2/imgproc.hpp>
#include <optional>
#include <string>
#include <vector>

#include "core/identifier.h"
#include "core/outline.h"
#include "tests/scene.h"

namespace iamri {
namespace {

using testing::BlurAndNoise;
using testing::ComposeScene;
using testing::LoadPhoto;
using testing::MotionBlur;
using testing::PlaceTemplate;
using testing::TrueCenter;

// The success bound: the centre within 5 px of the truth.
constexpr double kMaxCenterErrorPx = 5.0;

class EnvelopeTest : public ::testing::Test {
 protected:
  void SetUp() override {
    box_ = LoadPhoto("box.png");
    cv::resize(LoadPhoto("graf1.png"), graf_, cv::Size(400, 320), 0, 0, cv::INTER_AREA);
    background_ = LoadPhoto("fruits.jpg");
    absl::StatusOr<Identifier> identifier = Identifier::Create(IdentifierOptions());
    ASSERT_TRUE(identifier.ok()) << identifier.status();
    identifier_.emplace(std::move(*identifier));
    for (const auto& [id, image] : {std::pair{"box", &box_}, std::pair{"graf", &graf_}}) {
      absl::StatusOr<Template> prepared = identifier_->PrepareTemplate(id, *image);
      ASSERT_TRUE(prepared.ok()) << prepared.status();
      templates_.push_back(std::move(*prepared));
    }
  }

  std::vector<Detection> Find(const cv::Mat& frame, std::vector<const Template*> templates) {
    absl::StatusOr<IdentifyResult> result = identifier_->Identify(frame, templates, {});
    EXPECT_TRUE(result.ok()) << result.status();
    return result.ok() ? result->detections : std::vector<Detection>();
  }

  // How many of `centers` one detection of `id` lies within the bound of; fails the test on a
  // detection that matches no centre or a centre matched twice.
  int CountFound(const std::vector<Detection>& found, const std::string& id,
                 const std::vector<cv::Point2d>& centers) {
    std::vector<int> hits(centers.size(), 0);
    for (const Detection& d : found) {
      if (d.template_id != id) continue;
      bool matched = false;
      for (size_t i = 0; i < centers.size(); ++i) {
        if (std::hypot(d.center.x - centers[i].x, d.center.y - centers[i].y) < kMaxCenterErrorPx) {
          ++hits[i];
          matched = true;
        }
      }
      EXPECT_TRUE(matched) << id << " detected at (" << d.center.x << ", " << d.center.y
                           << "), where there is none";
    }
    int count = 0;
    for (int h : hits) {
      EXPECT_LE(h, 1) << "duplicate detection";
      count += h > 0;
    }
    return count;
  }

  const Template* box() const { return &templates_[0]; }
  const Template* graf() const { return &templates_[1]; }

  cv::Mat box_;
  cv::Mat graf_;
  cv::Mat background_;
  std::optional<Identifier> identifier_;
  std::vector<Template> templates_;
};

TEST_F(EnvelopeTest, FindsMostModulesSixtyFourPixelsWide) {
  // At 64 x 44 pixels a module holds a handful of features at best: most placements, not all,
  // are found (issue 8's bench reports the rate); none gives a false detection.
  const double scale = 64.0 / box_.cols;
  int found = 0;
  int placements = 0;
  for (const cv::Point2d& where : {cv::Point2d(200, 600), cv::Point2d(620, 250),
                                   cv::Point2d(424, 400), cv::Point2d(150, 150),
                                   cv::Point2d(700, 650)}) {
    for (double degrees : {20.0, -70.0}) {
      const cv::Matx33d truth = PlaceTemplate(box_.size(), scale, degrees, 0.05, where);
      const cv::Mat frame = BlurAndNoise(ComposeScene(background_, box_, {truth}), 0.0, 2.0, 3);
      found += CountFound(Find(frame, {box()}), "box", {TrueCenter(box_.size(), truth)});
      ++placements;
    }
  }
  EXPECT_GE(found, 6) << "of " << placements;
  RecordProperty("found_of_10", std::to_string(found));
}

TEST_F(EnvelopeTest, FindsFourInstancesWithoutDuplicates) {
  const std::vector<cv::Matx33d> truths = {
      PlaceTemplate(box_.size(), 0.45, 10.0, 0.05, {200, 190}),
      PlaceTemplate(box_.size(), 0.55, -35.0, 0.1, {620, 200}),
      PlaceTemplate(box_.size(), 0.4, 120.0, 0.0, {210, 600}),
      PlaceTemplate(box_.size(), 0.5, 200.0, 0.08, {630, 600})};
  const cv::Mat frame = BlurAndNoise(ComposeScene(background_, box_, truths), 0.0, 2.0, 4);
  std::vector<cv::Point2d> centers;
  for (const cv::Matx33d& t : truths) centers.push_back(TrueCenter(box_.size(), t));
  EXPECT_EQ(CountFound(Find(frame, {box()}), "box", centers), 4);
}

TEST_F(EnvelopeTest, FindsAModuleUnderMotionBlurOfTwentyOnePixels) {
  const cv::Matx33d truth = PlaceTemplate(box_.size(), 0.9, -15.0, 0.1, {430, 400});
  const cv::Mat frame =
      BlurAndNoise(MotionBlur(ComposeScene(background_, box_, {truth}), 21, 30.0), 0.0, 3.0, 5);
  EXPECT_EQ(CountFound(Find(frame, {box()}), "box", {TrueCenter(box_.size(), truth)}), 1);
}

TEST_F(EnvelopeTest, FindsTwoDifferentModulesInOneFrame) {
  const cv::Matx33d box_truth = PlaceTemplate(box_.size(), 0.7, 25.0, 0.1, {230, 300});
  const cv::Matx33d graf_truth = PlaceTemplate(graf_.size(), 0.6, -50.0, 0.05, {600, 520});
  const cv::Mat frame = BlurAndNoise(
      ComposeScene(ComposeScene(background_, box_, {box_truth}), graf_, {graf_truth}), 0.0, 2.0,
      6);
  const std::vector<Detection> found = Find(frame, {box(), graf()});
  EXPECT_EQ(CountFound(found, "box", {TrueCenter(box_.size(), box_truth)}), 1);
  EXPECT_EQ(CountFound(found, "graf", {TrueCenter(graf_.size(), graf_truth)}), 1);
}

TEST_F(EnvelopeTest, FindsNothingInFramesWithoutAModule) {
  for (const char* name : {"fruits.jpg", "building.jpg", "baboon.jpg", "stuff.jpg"}) {
    cv::Mat frame;
    cv::resize(LoadPhoto(name), frame, testing::kFrameSize, 0, 0, cv::INTER_AREA);
    EXPECT_TRUE(Find(BlurAndNoise(frame, 0.0, 2.0, 7), {box(), graf()}).empty()) << name;
  }
}

TEST_F(EnvelopeTest, PaperPresetIsReachable) {
  absl::StatusOr<IdentifierOptions> paper = IdentifierOptions::Preset("paper");
  ASSERT_TRUE(paper.ok()) << paper.status();
  EXPECT_EQ(paper->frame.num_features, 1000);
  EXPECT_FALSE(paper->refinement.enabled);
  EXPECT_FALSE(paper->second_look.enabled);
  EXPECT_TRUE(Identifier::Create(*paper).ok());
  EXPECT_TRUE(IdentifierOptions::Preset("default").ok());
  EXPECT_EQ(IdentifierOptions::Preset("fastest").status().code(),
            absl::StatusCode::kInvalidArgument);
}

}  // namespace
}  // namespace iamri
