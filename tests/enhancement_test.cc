#include "core/enhancement.h"

#include <gtest/gtest.h>

#include <opencv2/imgproc.hpp>

#include "core/extractor.h"
#include "tests/scene.h"

namespace iamri {
namespace {

// Smooth random texture with values in [low, high].
cv::Mat Texture(cv::Size size, int low, int high, uint64_t seed) {
  cv::RNG rng(seed);
  cv::Mat small(size.height / 8, size.width / 8, CV_8U);
  rng.fill(small, cv::RNG::UNIFORM, low, high + 1);
  cv::Mat texture;
  cv::resize(small, texture, size, 0, 0, cv::INTER_CUBIC);
  return texture;
}

double LocalContrast(const cv::Mat& image) {
  cv::Mat gx;
  cv::Mat gy;
  cv::Sobel(image, gx, CV_32F, 1, 0);
  cv::Sobel(image, gy, CV_32F, 0, 1);
  cv::Mat magnitude;
  cv::magnitude(gx, gy, magnitude);
  return cv::mean(magnitude)[0];
}

TEST(EnhancementTest, BrightNodeGetsDarker) {
  const cv::Mat bright = Texture(cv::Size(96, 96), 170, 250, 1);
  const EnhancementOptions options;
  NodeBrightness kind;
  cv::Rect region;
  absl::StatusOr<cv::Mat> out =
      EnhanceNode(bright, cv::Rect(0, 0, 96, 96), 0, options, &kind, &region);
  ASSERT_TRUE(out.ok()) << out.status();
  EXPECT_EQ(kind, NodeBrightness::kBright);
  ASSERT_EQ(out->size(), bright.size());
  EXPECT_LT(cv::mean(*out)[0], cv::mean(bright)[0] - 10.0);
}

TEST(EnhancementTest, DarkNodeGainsLocalContrast) {
  const cv::Mat dark = Texture(cv::Size(96, 96), 5, 40, 2);
  const EnhancementOptions options;
  NodeBrightness kind;
  cv::Rect region;
  absl::StatusOr<cv::Mat> out =
      EnhanceNode(dark, cv::Rect(0, 0, 96, 96), 0, options, &kind, &region);
  ASSERT_TRUE(out.ok()) << out.status();
  EXPECT_EQ(kind, NodeBrightness::kDark);
  EXPECT_GT(LocalContrast(*out), 1.5 * LocalContrast(dark));
}

TEST(EnhancementTest, NormalNodeIsUntouched) {
  const cv::Mat normal = Texture(cv::Size(96, 96), 95, 125, 3);
  NodeBrightness kind;
  cv::Rect region;
  absl::StatusOr<cv::Mat> out =
      EnhanceNode(normal, cv::Rect(0, 0, 96, 96), 0, EnhancementOptions(), &kind, &region);
  ASSERT_TRUE(out.ok());
  EXPECT_EQ(kind, NodeBrightness::kNormal);
  EXPECT_TRUE(out->empty());
}

TEST(EnhancementTest, MarginGrowsTheEnhancedRegionInsideTheImage) {
  const cv::Mat dark = Texture(cv::Size(200, 200), 5, 40, 4);
  NodeBrightness kind;
  cv::Rect region;
  absl::StatusOr<cv::Mat> out =
      EnhanceNode(dark, cv::Rect(10, 50, 60, 60), 16, EnhancementOptions(), &kind, &region);
  ASSERT_TRUE(out.ok());
  EXPECT_EQ(region, cv::Rect(0, 34, 86, 92));
  EXPECT_EQ(out->size(), region.size());
}

TEST(EnhancementTest, ClassificationUsesTheThresholds) {
  EnhancementOptions options;
  options.bright_threshold = 120.0;  // The paper's t1 and t2.
  options.dark_threshold = 100.0;
  EXPECT_EQ(ClassifyBrightness(121, options), NodeBrightness::kBright);
  EXPECT_EQ(ClassifyBrightness(120, options), NodeBrightness::kNormal);
  EXPECT_EQ(ClassifyBrightness(100, options), NodeBrightness::kNormal);
  EXPECT_EQ(ClassifyBrightness(99, options), NodeBrightness::kDark);
}

TEST(EnhancementTest, SamplePatternCoversDiagonalsAndCross) {
  const cv::Rect node(10, 20, 50, 30);
  const std::vector<cv::Point> points = BrightnessSamplePoints(node, 16);
  EXPECT_EQ(points.size(), 64u);
  for (const cv::Point& p : points) {
    EXPECT_TRUE(cv::Rect(node.x + 1, node.y + 1, node.width - 2, node.height - 2).contains(p));
  }
  // The average brightness reads the pattern, not the whole node: a node that is dark only
  // off the pattern still reads bright.
  cv::Mat image(100, 100, CV_8U, cv::Scalar(200));
  EXPECT_NEAR(NodeAverageBrightness(image, node, 16), 200.0, 1e-9);
}

// The sample means are cv::mean's, bit for bit, also where a window is clipped by the image.
TEST(EnhancementTest, AverageBrightnessSameBitsAsCvMean) {
  cv::RNG rng(5);
  cv::Mat image(64, 80, CV_8U);
  rng.fill(image, cv::RNG::UNIFORM, 0, 256);
  for (int trial = 0; trial < 500; ++trial) {
    const cv::Rect node(rng.uniform(-4, 60), rng.uniform(-4, 50), rng.uniform(3, 40),
                        rng.uniform(3, 40));
    const std::vector<cv::Point> points = BrightnessSamplePoints(node, 8);
    double total = 0.0;
    int used = 0;
    for (const cv::Point& p : points) {
      const cv::Rect window = cv::Rect(p.x - 1, p.y - 1, 3, 3) & cv::Rect(0, 0, 80, 64);
      if (window.area() == 0) continue;
      total += cv::mean(image(window))[0];
      ++used;
    }
    ASSERT_EQ(NodeAverageBrightness(image, node, 8), used > 0 ? total / used : 0.0)
        << "trial " << trial;
  }
}

TEST(AdaptiveGammaTest, TableIsMonotoneAndBrightens) {
  const cv::Mat patch = Texture(cv::Size(64, 64), 20, 120, 5);
  const std::vector<unsigned char> table = AdaptiveGammaTable(patch);
  ASSERT_EQ(table.size(), 256u);
  for (int s = 1; s < 256; ++s) EXPECT_GE(table[s], table[s - 1]);
  for (int s = 0; s < 256; ++s) EXPECT_GE(table[s], s);  // gamma(s) <= 1 raises values.
  EXPECT_EQ(table[255], 255);
  // Every gray level equally often: Pmax == Pmin, and the curve is the identity.
  cv::Mat ramp(16, 16, CV_8U);
  for (int i = 0; i < 256; ++i) ramp.at<uint8_t>(i / 16, i % 16) = static_cast<uint8_t>(i);
  const std::vector<unsigned char> identity = AdaptiveGammaTable(ramp);
  for (int s = 0; s < 256; ++s) EXPECT_EQ(identity[s], s);
}

// A textured frame lit badly: the left part nearly black (gray values 1 to 6), the right part
// over-exposed (values 249 to 255), only a narrow strip in between well lit.
cv::Mat DarkAndOverexposedFrame() {
  cv::Mat frame = Texture(testing::kFrameSize, 40, 220, 6);
  cv::Mat left = frame(cv::Rect(0, 0, 400, 800));
  left.convertTo(left, CV_8U, 0.03, 0);
  cv::Mat right = frame(cv::Rect(480, 0, 368, 800));
  right.convertTo(right, CV_8U, 0.03, 248);
  return frame;
}

TEST(EnhancementTest, RaisesKeptFeaturesInADarkAndOverexposedFrame) {
  const cv::Mat frame = DarkAndOverexposedFrame();
  ExtractorOptions with;
  ExtractorOptions without;
  without.enhancement.enabled = false;
  absl::StatusOr<Extraction> enhanced = FeatureExtractor::Create(with)->Extract(frame);
  absl::StatusOr<Extraction> plain = FeatureExtractor::Create(without)->Extract(frame);
  ASSERT_TRUE(enhanced.ok()) << enhanced.status();
  ASSERT_TRUE(plain.ok()) << plain.status();
  int enhanced_nodes = 0;
  for (const LevelStats& level : enhanced->levels) enhanced_nodes += level.enhanced_nodes;
  EXPECT_GT(enhanced_nodes, 0);
  EXPECT_GT(enhanced->features.keypoints.size(), plain->features.keypoints.size());
  RecordProperty("features_with_enhancement", std::to_string(enhanced->features.keypoints.size()));
  RecordProperty("features_without_enhancement", std::to_string(plain->features.keypoints.size()));
}

}  // namespace
}  // namespace iamri
