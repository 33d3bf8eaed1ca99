#include "core/matching.h"

#include <gtest/gtest.h>

#include <algorithm>
#include <vector>

#include "core/descriptor.h"

namespace iamri {
namespace {

cv::Mat RandomDescriptors(int rows, uint64_t seed) {
  cv::Mat d(rows, kDescriptorBytes, CV_8U);
  cv::RNG(seed).fill(d, cv::RNG::UNIFORM, 0, 256);
  return d;
}

// Flips `bits` distinct bits of row `row`.
void FlipBits(cv::Mat* d, int row, int bits) {
  for (int b = 0; b < bits; ++b) d->at<uint8_t>(row, b / 8) ^= static_cast<uint8_t>(1 << (b % 8));
}

TEST(HammingDistanceTest, AgreesWithOpenCv) {
  const cv::Mat a = RandomDescriptors(50, 1);
  const cv::Mat b = RandomDescriptors(50, 2);
  for (int i = 0; i < 50; ++i) {
    EXPECT_EQ(HammingDistance(a.ptr<uint8_t>(i), b.ptr<uint8_t>(i)),
              static_cast<int>(cv::norm(a.row(i), b.row(i), cv::NORM_HAMMING)));
  }
}

TEST(MatchDescriptorsTest, KeepsMatchesBelowTwiceTheMinimumOrTheFloor) {
  const cv::Mat frame = RandomDescriptors(200, 3);
  cv::Mat templ(4, kDescriptorBytes, CV_8U);
  for (int r = 0; r < 4; ++r) frame.row(r * 10).copyTo(templ.row(r));
  FlipBits(&templ, 0, 40);  // Minimum distance 40: limit max(80, floor) capped by max_distance.
  FlipBits(&templ, 1, 70);
  FlipBits(&templ, 2, 79);
  FlipBits(&templ, 3, 85);
  MatchingOptions options;
  options.distance_floor = 20;
  options.max_distance = 256;
  std::vector<Match> matches = MatchDescriptors(templ, frame, 1, options);
  ASSERT_EQ(matches.size(), 3u);  // 40, 70 and 79 < 2 x 40; 85 is not.
  EXPECT_EQ(matches[0].frame_index, 0);
  EXPECT_EQ(matches[0].distance, 40);
  EXPECT_EQ(matches[2].distance, 79);
  // A minimum of 0 would reject everything else: the floor keeps matches below it.
  frame.row(50).copyTo(templ.row(3));
  options.distance_floor = 72;
  matches = MatchDescriptors(templ, frame, 1, options);
  ASSERT_EQ(matches.size(), 3u);  // 0, 40 and 70 < 72.
}

TEST(MatchDescriptorsTest, ReturnsTheKNearestPerTemplateFeature) {
  const cv::Mat frame = RandomDescriptors(100, 4);
  cv::Mat templ = frame.row(7).clone();
  cv::Mat copies = frame.clone();
  frame.row(7).copyTo(copies.row(30));
  FlipBits(&copies, 30, 3);
  MatchingOptions options;
  options.distance_floor = 64;
  const std::vector<Match> matches = MatchDescriptors(templ, copies, 2, options);
  ASSERT_EQ(matches.size(), 2u);
  EXPECT_EQ(matches[0].frame_index, 7);
  EXPECT_EQ(matches[0].distance, 0);
  EXPECT_EQ(matches[1].frame_index, 30);
  EXPECT_EQ(matches[1].distance, 3);
}

// Reference: every distance bit by bit, the k nearest by a stable sort on distance (equal
// distances keep the lower frame index first), then the acceptance rule.
std::vector<Match> ReferenceMatches(const cv::Mat& templ, const cv::Mat& frame, int k,
                                    const MatchingOptions& options) {
  std::vector<Match> candidates;
  int global_min = 257;
  for (int t = 0; t < templ.rows; ++t) {
    std::vector<Match> row;
    for (int f = 0; f < frame.rows; ++f) {
      int d = 0;
      for (int b = 0; b < 8 * kDescriptorBytes; ++b) {
        d += ((templ.at<uint8_t>(t, b / 8) ^ frame.at<uint8_t>(f, b / 8)) >> (b % 8)) & 1;
      }
      row.push_back(Match{t, f, d});
    }
    std::stable_sort(row.begin(), row.end(),
                     [](const Match& a, const Match& b) { return a.distance < b.distance; });
    row.resize(std::min<size_t>(row.size(), k));
    if (!row.empty()) global_min = std::min(global_min, row[0].distance);
    candidates.insert(candidates.end(), row.begin(), row.end());
  }
  const double limit = std::min<double>(
      options.max_distance,
      std::max<double>(options.min_distance_factor * global_min, options.distance_floor));
  std::vector<Match> kept;
  for (const Match& m : candidates) {
    if (m.distance < limit) kept.push_back(m);
  }
  return kept;
}

TEST(MatchDescriptorsTest, MatchesTheReference) {
  cv::RNG rng(77);
  const cv::Mat frame = RandomDescriptors(300, 8);
  cv::Mat templ = RandomDescriptors(60, 9);
  // Near copies at many distances, and exact duplicates, so that ties and the floor matter.
  for (int r = 0; r < templ.rows; r += 2) {
    frame.row(rng.uniform(0, frame.rows)).copyTo(templ.row(r));
    FlipBits(&templ, r, rng.uniform(0, 90));
  }
  cv::Mat frame_with_ties = frame.clone();
  for (int r = 0; r < 40; ++r) frame.row(r).copyTo(frame_with_ties.row(100 + r));
  // A view with a row step other than 32 bytes.
  cv::Mat wide(templ.rows, 3 * kDescriptorBytes, CV_8U, cv::Scalar(0));
  templ.copyTo(wide.colRange(kDescriptorBytes, 2 * kDescriptorBytes));
  const cv::Mat templ_view = wide.colRange(kDescriptorBytes, 2 * kDescriptorBytes);
  MatchingOptions wide_open;
  wide_open.distance_floor = 256;
  wide_open.max_distance = 257;
  int total = 0;
  for (const cv::Mat& f : {frame, frame_with_ties}) {
    for (const cv::Mat& t : {templ, templ_view}) {
      for (const MatchingOptions& options : {MatchingOptions(), wide_open}) {
        for (int k : {1, 2, 5}) {
          const std::vector<Match> expected = ReferenceMatches(t, f, k, options);
          const std::vector<Match> actual = MatchDescriptors(t, f, k, options);
          ASSERT_EQ(actual.size(), expected.size()) << "k=" << k;
          for (size_t i = 0; i < expected.size(); ++i) {
            ASSERT_EQ(actual[i].template_index, expected[i].template_index) << i;
            ASSERT_EQ(actual[i].frame_index, expected[i].frame_index) << i;
            ASSERT_EQ(actual[i].distance, expected[i].distance) << i;
          }
          total += static_cast<int>(expected.size());
        }
      }
    }
  }
  EXPECT_GT(total, 1000);
}

// Matching first searches below the lowest limit the acceptance rule can set; when the minimum
// distance raises the limit above it (no close pair, or none closer than half the floor), it
// searches again below max_distance. Both cases against the reference.
TEST(MatchDescriptorsTest, SearchesAgainWhenTheMinimumRaisesTheLimit) {
  const cv::Mat frame = RandomDescriptors(200, 31);
  MatchingOptions options;  // Floor 64, twice the minimum, below 80.
  for (int fewest_flips : {40, 66}) {
    cv::RNG rng(32);
    cv::Mat templ = RandomDescriptors(40, 33);
    for (int r = 0; r < templ.rows; ++r) {
      frame.row(rng.uniform(0, frame.rows)).copyTo(templ.row(r));
      FlipBits(&templ, r, rng.uniform(fewest_flips, 80));
    }
    for (int k : {1, 3}) {
      const std::vector<Match> expected = ReferenceMatches(templ, frame, k, options);
      const std::vector<Match> actual = MatchDescriptors(templ, frame, k, options);
      ASSERT_FALSE(expected.empty()) << fewest_flips;
      ASSERT_EQ(actual.size(), expected.size()) << fewest_flips << " k=" << k;
      for (size_t i = 0; i < expected.size(); ++i) {
        EXPECT_EQ(actual[i].template_index, expected[i].template_index) << i;
        EXPECT_EQ(actual[i].frame_index, expected[i].frame_index) << i;
        EXPECT_EQ(actual[i].distance, expected[i].distance) << i;
      }
      // Some match lies at or above the floor: only the second search finds it.
      const auto farthest = std::max_element(
          expected.begin(), expected.end(),
          [](const Match& a, const Match& b) { return a.distance < b.distance; });
      EXPECT_GE(farthest->distance, options.distance_floor) << fewest_flips;
    }
  }
}

// Every kernel this CPU runs against the bit-by-bit count: the same k nearest rows below the
// limit (of equal distances, the earlier row), nearest first, for row counts around the
// kernels' groups of eight, a row step other than 32 bytes, limits from nothing to everything,
// and k from one row to more than there are.
TEST(DistanceKernelsTest, AgreeWithTheBitCount) {
  cv::RNG rng(21);
  const cv::Mat queries = RandomDescriptors(20, 22);
  cv::Mat frame = RandomDescriptors(203, 23);
  for (int r = 0; r < frame.rows; r += 3) {
    queries.row(rng.uniform(0, queries.rows)).copyTo(frame.row(r));
    FlipBits(&frame, r, rng.uniform(0, 120));
  }
  // Equal distances: copies of earlier rows.
  for (int r = 10; r < frame.rows; r += 17) frame.row(r - 7).copyTo(frame.row(r));
  cv::Mat wide(frame.rows, 2 * kDescriptorBytes, CV_8U, cv::Scalar(0));
  frame.copyTo(wide.colRange(kDescriptorBytes / 2, kDescriptorBytes / 2 + kDescriptorBytes));
  const cv::Mat frame_view =
      wide.colRange(kDescriptorBytes / 2, kDescriptorBytes / 2 + kDescriptorBytes);
  ASSERT_FALSE(internal::DistanceKernels().empty());
  int compared = 0;
  for (const internal::DistanceKernel& kernel : internal::DistanceKernels()) {
    for (const cv::Mat& f : {frame, frame_view}) {
      for (int rows : {0, 1, 3, 4, 5, 7, 8, 9, 16, 202, 203}) {
        const internal::SlicedDescriptors sliced(f.rowRange(0, rows));
        ASSERT_EQ(sliced.rows(), rows);
        for (int limit : {0, 40, 80, 128, 257}) {
          for (int k : {1, 2, 4, 300}) {
            for (int q = 0; q < queries.rows; ++q) {
              std::vector<std::pair<int, int>> below;  // (distance, row)
              for (int r = 0; r < rows; ++r) {
                int d = 0;
                for (int b = 0; b < kDescriptorBits; ++b) {
                  d += ((queries.at<uint8_t>(q, b / 8) ^ f.at<uint8_t>(r, b / 8)) >> (b % 8)) & 1;
                }
                if (d < limit) below.emplace_back(d, r);
              }
              std::sort(below.begin(), below.end());
              below.resize(std::min<size_t>(below.size(), k));
              std::vector<int> expected_rows;
              std::vector<int> expected_distances;
              for (const auto& [d, r] : below) {
                expected_rows.push_back(r);
                expected_distances.push_back(d);
              }
              std::vector<int> nearest(k, -1);
              std::vector<int> distances(k, -1);
              const int n = kernel.nearest_rows(queries.ptr<uint8_t>(q), sliced, limit, k,
                                                nearest.data(), distances.data());
              ASSERT_EQ(n, static_cast<int>(expected_rows.size()))
                  << kernel.name << " rows " << rows << " limit " << limit << " k " << k;
              nearest.resize(n);
              distances.resize(n);
              EXPECT_EQ(nearest, expected_rows) << kernel.name;
              EXPECT_EQ(distances, expected_distances) << kernel.name;
              compared += n;
            }
          }
        }
      }
    }
  }
  EXPECT_GT(compared, 10000);
}

TEST(HammingDistanceTest, CountsEveryBit) {
  cv::Mat a(1, kDescriptorBytes, CV_8U, cv::Scalar(0));
  cv::Mat b = a.clone();
  for (int bit = 0; bit < 8 * kDescriptorBytes; ++bit) {
    b.at<uint8_t>(0, bit / 8) |= static_cast<uint8_t>(1 << (bit % 8));
    ASSERT_EQ(HammingDistance(a.ptr<uint8_t>(0), b.ptr<uint8_t>(0)), bit + 1);
  }
}

TEST(MatchDescriptorsTest, EmptyInputsGiveNoMatches) {
  EXPECT_TRUE(MatchDescriptors(cv::Mat(), RandomDescriptors(3, 5), 1, {}).empty());
  EXPECT_TRUE(MatchDescriptors(RandomDescriptors(3, 5), cv::Mat(), 1, {}).empty());
}

TEST(MatchingOptionsTest, Validate) {
  EXPECT_TRUE(MatchingOptions().Validate().ok());
  MatchingOptions options;
  options.min_distance_factor = 0.5;
  EXPECT_FALSE(options.Validate().ok());
  options = MatchingOptions();
  options.max_distance = 10;
  EXPECT_FALSE(options.Validate().ok());
}

}  // namespace
}  // namespace iamri
