// The generated datasets (bench/synthetic.h): determinism and the ground truth they record, for
// the Light / Scale / Blur sets and the envelope sets env_*.
#include "bench/synthetic.h"

#include <gtest/gtest.h>

#include <cmath>
#include <filesystem>
#include <iterator>
#include <fstream>
#include <opencv2/imgproc.hpp>
#include <set>
#include <string>
#include <vector>

#include "core/outline.h"
#include "core/pose.h"

namespace iamri::bench {
namespace {

class SyntheticTest : public ::testing::Test {
 protected:
  void SetUp() override {
    absl::StatusOr<std::vector<NamedImage>> t = LoadTemplates(IAMRI_DATA_DIR, options_);
    absl::StatusOr<std::vector<NamedImage>> b = LoadBackgrounds(IAMRI_DATA_DIR, options_);
    ASSERT_TRUE(t.ok()) << t.status() << " (run scripts/fetch-data.sh)";
    ASSERT_TRUE(b.ok()) << b.status();
    templates_ = *t;
    backgrounds_ = *b;
  }

  const NamedImage& TemplateOf(const FrameTruth& truth) const {
    for (const NamedImage& t : templates_) {
      if (t.name == truth.template_name) return t;
    }
    return templates_.front();
  }

  DatasetOptions options_;
  std::vector<NamedImage> templates_;
  std::vector<NamedImage> backgrounds_;
};

TEST_F(SyntheticTest, FramesAreDeterministicAndDistinct) {
  FrameTruth a;
  FrameTruth b;
  FrameTruth c;
  const cv::Mat first = RenderFrame(Condition::kBlur, 3, templates_, backgrounds_, options_, &a);
  const cv::Mat again = RenderFrame(Condition::kBlur, 3, templates_, backgrounds_, options_, &b);
  const cv::Mat other = RenderFrame(Condition::kBlur, 4, templates_, backgrounds_, options_, &c);
  ASSERT_EQ(first.size(), cv::Size(options_.frame_width, options_.frame_height));
  ASSERT_EQ(first.type(), CV_8UC1);
  EXPECT_EQ(cv::norm(first, again, cv::NORM_INF), 0.0);
  EXPECT_EQ(a.homography, b.homography);
  EXPECT_EQ(a.degradation, b.degradation);
  EXPECT_GT(cv::norm(first, other, cv::NORM_L1), 0.0);
}

TEST_F(SyntheticTest, CleanFrameShowsTheTemplateThroughTheTrueHomography) {
  FrameTruth truth;
  cv::Mat clean;
  RenderFrame(Condition::kLight, 1, templates_, backgrounds_, options_, &truth, &clean);
  ASSERT_TRUE(truth.has_template);
  const cv::Mat& tmpl = TemplateOf(truth).gray;
  cv::Mat warped;
  cv::warpPerspective(tmpl, warped, cv::Mat(truth.homography), clean.size(), cv::INTER_LINEAR);
  // Inside the mapped outline, away from its anti-aliased edge, the clean frame is the warped
  // template up to rounding.
  cv::Mat mask = cv::Mat::zeros(clean.size(), CV_8UC1);
  std::vector<cv::Point> polygon;
  for (const cv::Point2d& p : MapPoints(truth.homography, RectangleOutline(tmpl.size()))) {
    polygon.emplace_back(cvRound(p.x), cvRound(p.y));
  }
  cv::fillConvexPoly(mask, polygon, cv::Scalar(255));
  constexpr int kEdgePx = 3;
  cv::erode(mask, mask, cv::Mat(), cv::Point(-1, -1), kEdgePx);
  ASSERT_GT(cv::countNonZero(mask), 1000);
  cv::Mat diff;
  cv::absdiff(clean, warped, diff);
  double max_diff = 0.0;
  cv::minMaxLoc(diff, nullptr, &max_diff, nullptr, nullptr, mask);
  EXPECT_LE(max_diff, 1.0);
}

TEST_F(SyntheticTest, ScaleSetFollowsItsSchedule) {
  // The tilt shortens one edge as much as it lengthens the opposite one and rotation keeps
  // areas, so the template's area in the frame is exactly scale^2 times its own.
  constexpr double kMinScale = 0.25;
  constexpr double kMaxScale = 1.2;
  for (int i : {0, options_.positives / 2, options_.positives - 1}) {
    FrameTruth truth;
    RenderFrame(Condition::kScale, i, templates_, backgrounds_, options_, &truth);
    const cv::Size size = TemplateOf(truth).gray.size();
    const double area = std::abs(SignedArea(MapPoints(truth.homography, RectangleOutline(size))));
    const double scale = kMinScale + (kMaxScale - kMinScale) * i / (options_.positives - 1.0);
    EXPECT_NEAR(area / size.area(), scale * scale, 1e-3) << "frame " << i;
  }
}

TEST_F(SyntheticTest, NegativesHaveNoTemplate) {
  FrameTruth truth;
  RenderFrame(Condition::kLight, options_.positives, templates_, backgrounds_, options_, &truth);
  EXPECT_FALSE(truth.has_template);
  EXPECT_EQ(truth.homography, cv::Matx33d::eye());
}

// ------------------------------------------------------------------ envelope sets

// Synthetic faces (so that pixels can be checked) on a black background.
class EnvelopeTest : public ::testing::Test {
 protected:
  void SetUp() override {
    // Left half bright, right half dark: shows position and orientation.
    for (const char* name : {"a", "b", "c", "d"}) {
      cv::Mat face(kFaceHeight, kFaceWidth, CV_8UC1, cv::Scalar(kDark));
      face.colRange(0, kFaceWidth / 2).setTo(kBright);
      textures_.push_back({name, face});
    }
    backgrounds_.push_back({"black", cv::Mat::zeros(600, 900, CV_8UC1)});
    // Fewer frames than the sets have, so that the tests stay quick; the spreads still reach
    // both ends of their ranges and every instance count.
    options_.single_frames = 5;
    options_.light_frames = 6;
    options_.multi_frames = 6;
  }

  std::vector<FrameTruth> Render(EnvelopeCase c, int index, cv::Mat* clean = nullptr,
                                 cv::Mat* frame = nullptr) const {
    std::vector<FrameTruth> truths;
    const cv::Mat gray = RenderEnvelopeFrame(c, index, textures_, backgrounds_, options_, &truths,
                                             clean);
    if (frame != nullptr) *frame = gray;
    return truths;
  }

  cv::Size TemplateSizeOf(EnvelopeCase c, const FrameTruth& t) const {
    for (const NamedImage& n : EnvelopeTemplates(c, textures_, options_)) {
      if (n.name == t.template_name) return n.gray.size();
    }
    return {};
  }

  std::vector<cv::Point2d> Outline(EnvelopeCase c, const FrameTruth& t) const {
    return MapPoints(t.homography, RectangleOutline(TemplateSizeOf(c, t)));
  }

  static constexpr int kFaceWidth = 425;
  static constexpr int kFaceHeight = 270;
  static constexpr int kBright = 250;
  static constexpr int kDark = 60;
  EnvelopeOptions options_;
  std::vector<ModuleTexture> textures_;
  std::vector<NamedImage> backgrounds_;
};

TEST(EnvelopeGeometry, FrontalModuleAtTheCentreIsFocalTimesSizeOverDistance) {
  const CameraModel camera;
  const ModuleGeometry module;
  ModulePose pose;
  pose.distance_mm = 2000.0;
  pose.center_px = {(camera.frame.width - 1) / 2.0, (camera.frame.height - 1) / 2.0};
  const cv::Size size(850, 540);
  const cv::Matx33d h = ModuleHomography(camera, module, pose, size);
  EXPECT_NEAR(ModuleWidthPx(h, size), camera.focal_px * module.width_mm / pose.distance_mm, 1e-6);
  // The template's centre (pixel centres: (w - 1) / 2) is seen at the principal point.
  const cv::Point2d c = MapPoints(h, {{(size.width - 1) / 2.0, (size.height - 1) / 2.0}})[0];
  EXPECT_NEAR(c.x, pose.center_px.x, 1e-6);
  EXPECT_NEAR(c.y, pose.center_px.y, 1e-6);
}

// The written pose (core/pose.h's module frame) explains the truth homography: each template
// pixel's module point, moved by R and t and projected by the camera, is where H maps the pixel.
TEST_F(EnvelopeTest, TruthPoseExplainsTheHomography) {
  for (EnvelopeCase c : {EnvelopeCase::kNear, EnvelopeCase::kTilt, EnvelopeCase::kMulti}) {
    for (const FrameTruth& t : Render(c, 3)) {
      const cv::Size size = TemplateSizeOf(c, t);
      const PhysicalSize face{t.module_width_mm, t.module_height_mm};
      EXPECT_NEAR(cv::determinant(t.rotation), 1.0, 1e-9);
      EXPECT_NEAR(t.translation_mm[2], t.pose.distance_mm, 1e-6);
      const cv::Matx33d k(t.camera[0], 0, t.camera[2], 0, t.camera[1], t.camera[3], 0, 0, 1);
      for (const cv::Point2d& p : {cv::Point2d(0, 0), cv::Point2d(size.width - 1.0, 0),
                                   cv::Point2d(size.width * 0.3, size.height * 0.8)}) {
        const cv::Point3d m = ModulePoint(p, size, face);
        const cv::Vec3d seen = k * (t.rotation * cv::Vec3d(m.x, m.y, m.z) + t.translation_mm);
        const cv::Point2d mapped = MapPoints(t.homography, {p})[0];
        EXPECT_NEAR(seen[0] / seen[2], mapped.x, 1e-6) << EnvelopeCaseName(c) << " " << p;
        EXPECT_NEAR(seen[1] / seen[2], mapped.y, 1e-6) << EnvelopeCaseName(c) << " " << p;
      }
    }
  }
}

// env_fisheye: the truth's homography is the rectified image's (the pinhole of the lens's fx,
// fy, cx, cy), and the frame shows the face where the lens puts it: the face's bright half at
// the lens's image of a point on it.
TEST_F(EnvelopeTest, FisheyeFramesShowTheFaceThroughTheLens) {
  const FisheyeCamera& lens = options_.fisheye;
  for (int index = 0; index < options_.single_frames; ++index) {
    cv::Mat frame;
    const std::vector<FrameTruth> truths = Render(EnvelopeCase::kFisheye, index, nullptr, &frame);
    ASSERT_EQ(truths.size(), 1u);
    const FrameTruth& t = truths[0];
    EXPECT_EQ(t.fisheye_k, lens.k);
    EXPECT_EQ(frame.size(), lens.frame);
    const cv::Size size = TemplateSizeOf(EnvelopeCase::kFisheye, t);
    const PhysicalSize face{t.module_width_mm, t.module_height_mm};
    const cv::Matx33d k(lens.fx, 0, lens.cx, 0, lens.fy, lens.cy, 0, 0, 1);
    // A point on the bright half (a quarter of the width in from the left edge).
    const cv::Point2d p(size.width * 0.25, size.height * 0.5);
    const cv::Point3d m = ModulePoint(p, size, face);
    const cv::Vec3d in_camera = t.rotation * cv::Vec3d(m.x, m.y, m.z) + t.translation_mm;
    const cv::Vec3d rectified = k * in_camera;
    const cv::Point2d mapped = MapPoints(t.homography, {p})[0];
    EXPECT_NEAR(rectified[0] / rectified[2], mapped.x, 1e-6) << index;
    EXPECT_NEAR(rectified[1] / rectified[2], mapped.y, 1e-6) << index;
    EXPECT_LE(FisheyeCamera::AngleDeg(t.translation_mm), options_.fisheye_max_center_angle_deg + 5)
        << index;
    const cv::Point2d seen = lens.Project(in_camera);
    EXPECT_GT(frame.at<uchar>(cvRound(seen.y), cvRound(seen.x)), (kBright + kDark) / 2) << index;
  }
}

TEST_F(EnvelopeTest, FramesAreDeterministicAndDistinct) {
  cv::Mat first;
  cv::Mat again;
  cv::Mat other;
  const std::vector<FrameTruth> a = Render(EnvelopeCase::kBlur, 3, nullptr, &first);
  const std::vector<FrameTruth> b = Render(EnvelopeCase::kBlur, 3, nullptr, &again);
  Render(EnvelopeCase::kBlur, 4, nullptr, &other);
  ASSERT_EQ(first.size(), options_.camera.frame);
  ASSERT_EQ(first.type(), CV_8UC1);
  EXPECT_EQ(cv::norm(first, again, cv::NORM_INF), 0.0);
  ASSERT_EQ(a.size(), b.size());
  EXPECT_EQ(a[0].homography, b[0].homography);
  EXPECT_EQ(a[0].degradation, b[0].degradation);
  EXPECT_GT(cv::norm(first, other, cv::NORM_L1), 0.0);
}

TEST_F(EnvelopeTest, TruthHomographyMapsTheFaceOntoTheRenderedModule) {
  for (EnvelopeCase c : {EnvelopeCase::kNear, EnvelopeCase::kTilt}) {
    cv::Mat clean;
    const std::vector<FrameTruth> truths = Render(c, 5, &clean);
    ASSERT_EQ(truths.size(), 1u);
    const FrameTruth& t = truths[0];
    const cv::Size size = TemplateSizeOf(c, t);
    // The face's physical corners are half a template pixel outside the corner pixel centres.
    const std::vector<cv::Point2d> corners = {{-0.5, -0.5},
                                              {size.width - 0.5, -0.5},
                                              {size.width - 0.5, size.height - 0.5},
                                              {-0.5, size.height - 0.5}};
    const std::vector<cv::Point2d> seen = MapPoints(t.homography, corners);
    const cv::Point2d centre = PolygonCentroid(seen);
    for (const cv::Point2d& p : seen) {
      const cv::Point2d out = (p - centre) * (1.0 / cv::norm(p - centre));
      constexpr double kOffsetPx = 2.5;
      const cv::Point2d inside = p - out * kOffsetPx;
      const cv::Point2d outside = p + out * kOffsetPx;
      EXPECT_GT(clean.at<unsigned char>(cvRound(inside.y), cvRound(inside.x)), kDark / 2)
          << "inside corner " << p;
      EXPECT_EQ(clean.at<unsigned char>(cvRound(outside.y), cvRound(outside.x)), 0)
          << "outside corner " << p;
    }
    // Left half bright, right half dark, where the homography says.
    const cv::Point2d left = MapPoints(t.homography, {{size.width * 0.25, size.height * 0.5}})[0];
    const cv::Point2d right = MapPoints(t.homography, {{size.width * 0.75, size.height * 0.5}})[0];
    EXPECT_NEAR(clean.at<unsigned char>(cvRound(left.y), cvRound(left.x)), kBright, 2);
    EXPECT_NEAR(clean.at<unsigned char>(cvRound(right.y), cvRound(right.x)), kDark, 2);
    // The rendered gray mass is what the two halves, mapped, cover (anti-aliased edges).
    const double split = -0.5 + size.width * (kFaceWidth / 2) / static_cast<double>(kFaceWidth);
    const std::vector<cv::Point2d> left_half = {
        corners[0], {split, -0.5}, {split, size.height - 0.5}, corners[3]};
    const std::vector<cv::Point2d> right_half = {
        {split, -0.5}, corners[1], corners[2], {split, size.height - 0.5}};
    const double expected = kBright * std::abs(SignedArea(MapPoints(t.homography, left_half))) +
                            kDark * std::abs(SignedArea(MapPoints(t.homography, right_half)));
    EXPECT_NEAR(cv::sum(clean)[0], expected, 0.005 * expected);
  }
}

TEST_F(EnvelopeTest, ModuleWidthsStayInTheirCaseRange) {
  struct Expected {
    EnvelopeCase c;
    double lo, hi;
  };
  for (const Expected& e : {Expected{EnvelopeCase::kFar, 64, 165},
                            Expected{EnvelopeCase::kNear, 150, 400},
                            Expected{EnvelopeCase::kMulti, 100, 220}}) {
    double smallest = 1e9;
    double largest = 0.0;
    for (int i = 0; i < EnvelopeFrameCount(e.c, options_); ++i) {
      for (const FrameTruth& t : Render(e.c, i)) {
        ASSERT_TRUE(t.has_template);
        EXPECT_NEAR(t.module_width_px, ModuleWidthPx(t.homography, TemplateSizeOf(e.c, t)), 1e-6);
        smallest = std::min(smallest, t.module_width_px);
        largest = std::max(largest, t.module_width_px);
        EXPECT_GE(t.module_width_px, e.lo - 0.5) << EnvelopeCaseName(e.c) << " frame " << i;
        EXPECT_LE(t.module_width_px, e.hi + 0.5) << EnvelopeCaseName(e.c) << " frame " << i;
      }
    }
    if (e.c != EnvelopeCase::kMulti) {  // Spread evenly: both ends are reached.
      EXPECT_NEAR(smallest, e.lo, 0.5);
      EXPECT_NEAR(largest, e.hi, 0.5);
    }
  }
}

TEST_F(EnvelopeTest, InstancesDoNotOverlap) {
  std::set<int> counts;
  for (EnvelopeCase c : {EnvelopeCase::kMulti, EnvelopeCase::kMixed}) {
    for (int i = 0; i < EnvelopeFrameCount(c, options_); ++i) {
      const std::vector<FrameTruth> truths = Render(c, i);
      std::set<std::string> names;
      for (const FrameTruth& t : truths) names.insert(t.template_name);
      EXPECT_EQ(names.size(), c == EnvelopeCase::kMulti ? 1u : 2u);
      EXPECT_GE(truths.size(), 2u);
      EXPECT_LE(truths.size(), 4u);
      if (c == EnvelopeCase::kMulti) counts.insert(static_cast<int>(truths.size()));
      for (size_t a = 0; a < truths.size(); ++a) {
        EXPECT_EQ(truths[a].instance, static_cast<int>(a));
        for (size_t b = a + 1; b < truths.size(); ++b) {
          EXPECT_EQ(ConvexIoU(Outline(c, truths[a]), Outline(c, truths[b])), 0.0)
              << EnvelopeCaseName(c) << " frame " << i;
        }
      }
    }
  }
  EXPECT_EQ(counts, (std::set<int>{2, 3, 4}));
}

TEST_F(EnvelopeTest, NegativesHoldNothing) {
  for (int i = 0; i < 3; ++i) {
    cv::Mat clean;
    const std::vector<FrameTruth> truths = Render(EnvelopeCase::kNone, i, &clean);
    ASSERT_EQ(truths.size(), 1u);
    EXPECT_FALSE(truths[0].has_template);
    EXPECT_TRUE(truths[0].template_name.empty());
    EXPECT_EQ(cv::countNonZero(clean), 0);  // Black background, no face.
  }
}

TEST_F(EnvelopeTest, LightStrengthFillsEveryBinEqually) {
  constexpr int kBins = static_cast<int>(std::size(kLightStrengthEdges)) - 1;
  std::vector<int> per_bin(kBins, 0);
  double strongest = 0.0;
  const int frames = EnvelopeFrameCount(EnvelopeCase::kLight, options_);
  for (int i = 0; i < frames; ++i) {
    const std::vector<FrameTruth> truths = Render(EnvelopeCase::kLight, i);
    const double s = truths[0].photometry.light_strength;
    strongest = std::max(strongest, s);
    EXPECT_GE(truths[0].photometry.gamma, 0.7);
    EXPECT_LE(truths[0].photometry.gamma, 1.5);
    int bin = 0;
    while (bin + 1 < kBins && s >= kLightStrengthEdges[bin + 1]) ++bin;
    ++per_bin[bin];
  }
  for (int b = 0; b < kBins; ++b) EXPECT_EQ(per_bin[b], frames / kBins) << "bin " << b;
  EXPECT_NEAR(strongest, 0.95, 1e-9);
}

TEST_F(EnvelopeTest, WrittenSetReadsBackAndOldLayoutStillReads) {
  const std::string folder = ::testing::TempDir() + "/env_mixed_test";
  EnvelopeOptions small = options_;
  small.multi_frames = 2;
  ASSERT_TRUE(
      WriteEnvelopeDataset(EnvelopeCase::kMixed, folder, textures_, backgrounds_, small).ok());
  absl::StatusOr<Dataset> read = ReadDataset(folder, "env_mixed");
  ASSERT_TRUE(read.ok()) << read.status();
  std::vector<FrameTruth> expected;
  for (int i = 0; i < 2; ++i) {
    std::vector<FrameTruth> truths;
    RenderEnvelopeFrame(EnvelopeCase::kMixed, i, textures_, backgrounds_, small, &truths);
    expected.insert(expected.end(), truths.begin(), truths.end());
  }
  ASSERT_EQ(read->frames.size(), expected.size());
  EXPECT_EQ(read->templates.size(), textures_.size());
  for (size_t i = 0; i < expected.size(); ++i) {
    const FrameTruth& a = read->frames[i];
    const FrameTruth& b = expected[i];
    EXPECT_EQ(a.frame, b.frame);
    EXPECT_EQ(a.template_name, b.template_name);
    EXPECT_EQ(a.instance, b.instance);
    EXPECT_EQ(a.template_width_px, b.template_width_px);
    EXPECT_NEAR(a.module_width_px, b.module_width_px, 1e-3);
    EXPECT_NEAR(a.photometry.noise_sigma, b.photometry.noise_sigma, 1e-2);
    EXPECT_EQ(a.photometry.jpeg_quality, b.photometry.jpeg_quality);
    EXPECT_EQ(a.degradation, b.degradation);
    for (int k = 0; k < 9; ++k) {  // Written with 10 significant digits.
      const double v = b.homography.val[k];
      EXPECT_NEAR(a.homography.val[k], v, 1e-9 * std::max(1.0, std::abs(v)));
    }
    if (!b.has_template) continue;  // No module: no camera or pose columns (nan).
    EXPECT_EQ(a.camera, b.camera);
    EXPECT_EQ(a.module_width_mm, b.module_width_mm);
    EXPECT_EQ(a.module_height_mm, b.module_height_mm);
    for (int k = 0; k < 9; ++k) EXPECT_NEAR(a.rotation.val[k], b.rotation.val[k], 1e-11);
    for (int k = 0; k < 3; ++k) EXPECT_NEAR(a.translation_mm[k], b.translation_mm[k], 1e-6);
  }
  // The layout before the envelope columns.
  const std::string old_folder = ::testing::TempDir() + "/old_layout_test";
  std::filesystem::create_directories(old_folder + "/templates");
  std::ofstream(old_folder + "/truth.csv")
      << "frame,clean,template,has_template,h11,h12,h13,h21,h22,h23,h31,h32,h33,degradation\n"
         "frame_000.png,clean_000.png,box,1,2,0,10,0,2,20,0,0,1,\"background x; a, b\"\n";
  absl::StatusOr<Dataset> old = ReadDataset(old_folder, "light");
  ASSERT_TRUE(old.ok()) << old.status();
  ASSERT_EQ(old->frames.size(), 1u);
  EXPECT_TRUE(old->frames[0].has_template);
  EXPECT_EQ(old->frames[0].homography, cv::Matx33d(2, 0, 10, 0, 2, 20, 0, 0, 1));
  EXPECT_EQ(old->frames[0].degradation, "background x; a, b");
  EXPECT_TRUE(std::isnan(old->frames[0].module_width_px));
}

}  // namespace
}  // namespace iamri::bench
