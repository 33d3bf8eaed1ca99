// Real views (issue 34), each capability pinned on a scene with known truth: a module 40 %
// hidden by another object found with its whole outline, one cut by the frame's edge, a plain
// plate (little texture), a face seen at 65 degrees, a frame where the occluder alone, hiding
// the whole face, gives no detection, and the explanation of a template that was not found
// (IdentifyOptions::explain).
#include <gtest/gtest.h>

#include <cmath>
#include <opencv2/imgproc.hpp>
#include <optional>
#include <string>
#include <vector>

#include "bench/synthetic.h"
#include "core/identifier.h"
#include "core/outline.h"
#include "tests/scene.h"

namespace iamri {
namespace {

using testing::BlurAndNoise;
using testing::ComposeScene;
using testing::LoadPhoto;
using testing::PlaceTemplate;
using testing::TrueCenter;
using testing::TrueOutline;

// The success bound: the centre within 5 px of the truth; the whole outline (hidden
// corners included) within twice that.
constexpr double kMaxCenterErrorPx = 5.0;
constexpr double kMaxCornerErrorPx = 10.0;

// The share of the template, in template pixels from its left edge, that `hidden` covers.
std::vector<cv::Point2d> LeftPart(cv::Size template_size, double hidden) {
  const double w = template_size.width * hidden;
  const double h = template_size.height;
  // Past the template's other edges, so that only the covered share is set by `hidden`.
  return {{-200.0, -200.0}, {w, -200.0}, {w, h + 200.0}, {-200.0, h + 200.0}};
}

// `frame` with `occluder` (frame pixels, convex) showing `object` (another photograph,
// resized to the frame) instead: another object in front of the module.
cv::Mat Occlude(const cv::Mat& frame, const cv::Mat& object,
                const std::vector<cv::Point2d>& occluder) {
  cv::Mat paint;
  cv::resize(object, paint, frame.size(), 0, 0, cv::INTER_AREA);
  cv::Mat mask = cv::Mat::zeros(frame.size(), CV_8U);
  std::vector<cv::Point> polygon;
  for (const cv::Point2d& p : occluder) polygon.emplace_back(cvRound(p.x), cvRound(p.y));
  cv::fillConvexPoly(mask, polygon, cv::Scalar(255), cv::LINE_AA);
  cv::Mat out = frame.clone();
  paint.copyTo(out, mask);
  return out;
}

class RealViewsTest : public ::testing::Test {
 protected:
  void SetUp() override {
    box_ = LoadPhoto("box.png");
    background_ = LoadPhoto("fruits.jpg");
    occluder_ = LoadPhoto("building.jpg");
    absl::StatusOr<Identifier> identifier = Identifier::Create(IdentifierOptions());
    ASSERT_TRUE(identifier.ok()) << identifier.status();
    identifier_.emplace(std::move(*identifier));
    absl::StatusOr<Template> prepared = identifier_->PrepareTemplate("box", box_);
    ASSERT_TRUE(prepared.ok()) << prepared.status();
    box_template_.emplace(std::move(*prepared));
  }

  std::vector<Detection> Find(const cv::Mat& frame, const Template& t) {
    const Template* templates[] = {&t};
    absl::StatusOr<IdentifyResult> result = identifier_->Identify(frame, templates, {});
    EXPECT_TRUE(result.ok()) << result.status();
    return result.ok() ? result->detections : std::vector<Detection>();
  }

  // Expects exactly one detection, with its centre and whole outline where `truth` puts the
  // template's, and returns it.
  std::optional<Detection> ExpectFoundWhole(const std::vector<Detection>& found, cv::Size size,
                                            const cv::Matx33d& truth) {
    EXPECT_EQ(found.size(), 1u);
    if (found.empty()) return std::nullopt;
    const Detection& d = found.front();
    const cv::Point2d center = TrueCenter(size, truth);
    EXPECT_LT(std::hypot(d.center.x - center.x, d.center.y - center.y), kMaxCenterErrorPx);
    const std::vector<cv::Point2d> outline = TrueOutline(size, truth);
    EXPECT_EQ(d.outline.size(), outline.size());
    for (size_t i = 0; i < std::min(d.outline.size(), outline.size()); ++i) {
      EXPECT_LT(cv::norm(d.outline[i] - outline[i]), kMaxCornerErrorPx) << "corner " << i;
    }
    return d;
  }

  cv::Mat box_;
  cv::Mat background_;
  cv::Mat occluder_;
  std::optional<Identifier> identifier_;
  std::optional<Template> box_template_;
};

TEST_F(RealViewsTest, FindsAModuleFortyPercentHiddenWithItsWholeOutline) {
  const cv::Matx33d truth = PlaceTemplate(box_.size(), 0.8, 15.0, 0.05, {420, 380});
  const cv::Mat frame = BlurAndNoise(
      Occlude(ComposeScene(background_, box_, {truth}), occluder_,
              MapPoints(truth, LeftPart(box_.size(), 0.4))),
      0.0, 2.0, 11);
  const std::optional<Detection> d = ExpectFoundWhole(Find(frame, *box_template_), box_.size(),
                                                      truth);
  ASSERT_TRUE(d.has_value());
  // About 60 % of the face is seen (cells along the occluder's edge, and plain ones the
  // occluder covers with a plain part of its own, may count as seen).
  EXPECT_GT(d->visible_fraction, 0.45);
  EXPECT_LT(d->visible_fraction, 0.8);
}

TEST_F(RealViewsTest, FindsAModuleCutByTheFrameEdge) {
  // The module's centre on the right edge: about half of its face in view.
  const cv::Matx33d truth = PlaceTemplate(box_.size(), 0.9, -10.0, 0.05, {830, 420});
  const double in_view = InFrameFraction(TrueOutline(box_.size(), truth), testing::kFrameSize);
  ASSERT_GT(in_view, 0.35);
  ASSERT_LT(in_view, 0.7);
  const cv::Mat frame = BlurAndNoise(ComposeScene(background_, box_, {truth}), 0.0, 2.0, 12);
  const std::optional<Detection> d = ExpectFoundWhole(Find(frame, *box_template_), box_.size(),
                                                      truth);
  ASSERT_TRUE(d.has_value());
  EXPECT_LE(d->visible_fraction, in_view + 0.05);
  EXPECT_GT(d->visible_fraction, in_view - 0.2);
  // Inside the frame the whole face is seen.
  const cv::Matx33d inside = PlaceTemplate(box_.size(), 0.9, -10.0, 0.05, {420, 420});
  const std::optional<Detection> whole = ExpectFoundWhole(
      Find(BlurAndNoise(ComposeScene(background_, box_, {inside}), 0.0, 2.0, 12), *box_template_),
      box_.size(), inside);
  ASSERT_TRUE(whole.has_value());
  EXPECT_GT(whole->visible_fraction, 0.85);
}

TEST_F(RealViewsTest, FindsAPlainPlate) {
  // A plate with a rim, four bolts, a logo and a label (bench/synthetic.h LoadPlainPlates).
  absl::StatusOr<std::vector<bench::ModuleTexture>> plates =
      bench::LoadPlainPlates(IAMRI_DATA_DIR, bench::EnvelopeOptions());
  ASSERT_TRUE(plates.ok()) << plates.status();
  cv::Mat plate;
  cv::resize(plates->front().face, plate, cv::Size(600, 381), 0, 0, cv::INTER_AREA);
  absl::StatusOr<Template> prepared = identifier_->PrepareTemplate("plate", plate);
  ASSERT_TRUE(prepared.ok()) << prepared.status();
  const cv::Matx33d truth = PlaceTemplate(plate.size(), 0.45, 30.0, 0.1, {400, 430});
  const cv::Mat frame = BlurAndNoise(ComposeScene(background_, plate, {truth}), 0.0, 2.0, 13);
  ExpectFoundWhole(Find(frame, *prepared), plate.size(), truth);
}

TEST_F(RealViewsTest, FindsAModuleSeenAtSixtyFiveDegrees) {
  // The box face on a 425 x 270 mm module 650 mm in front of the camera, tilted 65 degrees
  // about its horizontal axis: squashed 2.4 times from top to bottom, beyond what the frontal
  // template's patches match; its template views (core/template_views.h) find it.
  bench::ModulePose pose;
  pose.distance_mm = 650.0;
  pose.tilt_x_deg = 65.0;
  pose.roll_deg = 10.0;
  pose.center_px = {430.0, 400.0};
  const cv::Matx33d truth =
      bench::ModuleHomography(bench::CameraModel(), bench::ModuleGeometry(), pose, box_.size());
  const cv::Mat frame = BlurAndNoise(ComposeScene(background_, box_, {truth}), 0.0, 2.0, 16);
  const std::optional<Detection> d = ExpectFoundWhole(Find(frame, *box_template_), box_.size(),
                                                      truth);
  ASSERT_TRUE(d.has_value());
  EXPECT_GT(d->visible_fraction, 0.5);
  // The frontal template alone does not find it.
  IdentifierOptions frontal;
  frontal.template_views.enabled = false;
  absl::StatusOr<Identifier> without = Identifier::Create(frontal);
  ASSERT_TRUE(without.ok()) << without.status();
  absl::StatusOr<Template> box = without->PrepareTemplate("box", box_);
  ASSERT_TRUE(box.ok()) << box.status();
  EXPECT_TRUE(box->views.empty());
  const Template* templates[] = {&*box};
  absl::StatusOr<IdentifyResult> result = without->Identify(frame, templates, {});
  ASSERT_TRUE(result.ok()) << result.status();
  EXPECT_TRUE(result->detections.empty());
}

TEST_F(RealViewsTest, TheOccluderAloneGivesNoDetection) {
  // The same scene as the 40 % one, the occluder grown over the whole face: nothing is seen,
  // nothing may be found; nor in the occluder's photograph alone.
  const cv::Matx33d truth = PlaceTemplate(box_.size(), 0.8, 15.0, 0.05, {420, 380});
  const cv::Mat hidden = BlurAndNoise(
      Occlude(ComposeScene(background_, box_, {truth}), occluder_,
              MapPoints(truth, LeftPart(box_.size(), 1.5))),
      0.0, 2.0, 14);
  EXPECT_TRUE(Find(hidden, *box_template_).empty());
  cv::Mat alone;
  cv::resize(occluder_, alone, testing::kFrameSize, 0, 0, cv::INTER_AREA);
  EXPECT_TRUE(Find(BlurAndNoise(alone, 0.0, 2.0, 15), *box_template_).empty());
}

TEST_F(RealViewsTest, ExplainSaysWhyAModuleWasNotFound) {
  // The module 40 % hidden, its template asked for with the frame's own box template: one
  // detection and nothing explained for it but candidates beyond; the whole face hidden: no
  // detection, and the explanation names the template with the stage of each candidate.
  const cv::Matx33d truth = PlaceTemplate(box_.size(), 0.8, 15.0, 0.05, {420, 380});
  const cv::Mat hidden = BlurAndNoise(
      Occlude(ComposeScene(background_, box_, {truth}), occluder_,
              MapPoints(truth, LeftPart(box_.size(), 1.5))),
      0.0, 2.0, 14);
  const Template* templates[] = {&*box_template_};
  IdentifyOptions options;
  absl::StatusOr<IdentifyResult> quiet = identifier_->Identify(hidden, templates, options);
  ASSERT_TRUE(quiet.ok()) << quiet.status();
  EXPECT_TRUE(quiet->explanations.empty()) << "off by default";
  options.explain = true;
  absl::StatusOr<IdentifyResult> explained = identifier_->Identify(hidden, templates, options);
  ASSERT_TRUE(explained.ok()) << explained.status();
  EXPECT_TRUE(explained->detections.empty());
  ASSERT_EQ(explained->explanations.size(), 1u);
  const TemplateExplanation& e = explained->explanations.front();
  EXPECT_EQ(e.template_id, "box");
  ASSERT_FALSE(e.rejected.empty());
  EXPECT_LE(e.rejected.size(), static_cast<size_t>(kMaxExplainedCandidates));
  for (size_t i = 0; i < e.rejected.size(); ++i) {
    const RejectedCandidate& c = e.rejected[i];
    EXPECT_FALSE(c.reason.empty());
    EXPECT_GE(c.matches, c.inliers);
    if (i > 0) {
      EXPECT_LE(c.inliers, e.rejected[i - 1].inliers) << "most inliers first";
    }
    // A candidate with a model has its outline; the others have none.
    const bool has_model = c.stage == RejectionStage::kVerification ||
                           c.stage == RejectionStage::kDuplicate;
    if (has_model) {
      EXPECT_EQ(c.outline.size(), 4u);
    }
    if (c.stage == RejectionStage::kTooFewMatches) {
      EXPECT_TRUE(c.outline.empty());
    }
  }
  // Explaining changes no detection.
  const cv::Mat partly = BlurAndNoise(
      Occlude(ComposeScene(background_, box_, {truth}), occluder_,
              MapPoints(truth, LeftPart(box_.size(), 0.4))),
      0.0, 2.0, 11);
  absl::StatusOr<IdentifyResult> found = identifier_->Identify(partly, templates, options);
  ASSERT_TRUE(found.ok()) << found.status();
  ExpectFoundWhole(found->detections, box_.size(), truth);
}

TEST_F(RealViewsTest, FindsSmallerModulesSeenAtSixtyToSeventyDegreesThroughTheirViews) {
  // Faces 1200-1600 mm away, tilted 64-72 degrees about their horizontal axis: 180-245 px wide
  // and 55-100 px high. Their views hold enough of their features for them at the default
  // budget (TemplateViewsOptions::features_per_view); a third of that budget per view finds
  // fewer of them.
  struct Case {
    const char* photo;
    double distance_mm;
    double tilt_deg;
  };
  const Case cases[] = {{"box.png", 1200.0, 64.0},   {"box.png", 1200.0, 68.0},
                        {"box.png", 1600.0, 64.0},   {"box.png", 1600.0, 68.0},
                        {"pic1.png", 1200.0, 64.0},  {"graf1.png", 1200.0, 64.0},
                        {"graf1.png", 1200.0, 68.0}, {"graf1.png", 1200.0, 72.0}};
  IdentifierOptions fewer;
  fewer.template_views.features_per_view = TemplateViewsOptions().features_per_view / 3;
  absl::StatusOr<Identifier> few = Identifier::Create(fewer);
  ASSERT_TRUE(few.ok()) << few.status();
  int found = 0;
  int found_with_fewer = 0;
  for (const Case& c : cases) {
    const cv::Mat image = LoadPhoto(c.photo);
    ASSERT_FALSE(image.empty()) << c.photo;
    bench::ModulePose pose;
    pose.distance_mm = c.distance_mm;
    pose.tilt_x_deg = c.tilt_deg;
    pose.roll_deg = 10.0;
    pose.center_px = {430.0, 400.0};
    const cv::Matx33d truth = bench::ModuleHomography(bench::CameraModel(),
                                                      bench::ModuleGeometry(), pose, image.size());
    const cv::Mat frame = BlurAndNoise(ComposeScene(background_, image, {truth}), 0.0, 2.0, 17);
    const cv::Point2d center = TrueCenter(image.size(), truth);
    const auto located = [&](const Identifier& identifier) {
      absl::StatusOr<Template> t = identifier.PrepareTemplate("m", image);
      EXPECT_TRUE(t.ok()) << t.status();
      if (!t.ok()) return false;
      const Template* templates[] = {&*t};
      absl::StatusOr<IdentifyResult> result = identifier.Identify(frame, templates, {});
      EXPECT_TRUE(result.ok()) << result.status();
      return result.ok() && result->detections.size() == 1 &&
             cv::norm(result->detections[0].center - center) < kMaxCenterErrorPx;
    };
    found += located(*identifier_);
    found_with_fewer += located(*few);
  }
  // Over 48 such faces (box, pic1, graf1 and starry_night at 900, 1200 and 1600 mm, tilted
  // 60, 64, 68 and 72 degrees) the default found 42, a third of the budget 34 (never one the
  // default missed); these are 8 of the difference.
  EXPECT_EQ(found, 8);
  EXPECT_LE(found_with_fewer, 2);
}

}  // namespace
}  // namespace iamri
