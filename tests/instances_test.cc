#include "core/instances.h"

#include <gtest/gtest.h>

#include "core/outline.h"

namespace iamri {
namespace {

// An instance whose outline is the square of side `side` at (x, y), with `inliers`.
Detection Square(double x, double y, double side, int inliers, const std::string& id = "m") {
  Detection d;
  d.template_id = id;
  d.outline = {{x, y}, {x + side, y}, {x + side, y + side}, {x, y + side}};
  d.center = PolygonCentroid(d.outline);
  d.inliers = inliers;
  return d;
}

TEST(InstancesTest, InstancesApartAreAllKept) {
  std::vector<Detection> found;
  EXPECT_TRUE(AddInstance(Square(0, 0, 100, 30), 0.2, &found, nullptr));
  EXPECT_TRUE(AddInstance(Square(300, 0, 100, 12), 0.2, &found, nullptr));
  EXPECT_EQ(found.size(), 2u);
}

TEST(InstancesTest, AWeakerOrEqualInstanceThatCoincidesIsADuplicate) {
  std::vector<Detection> found = {Square(0, 0, 100, 30)};
  // Its outline overlaps by more than the bound.
  Detection weaker = Square(10, 10, 100, 30);
  EXPECT_TRUE(IsDuplicate(found, weaker.outline, weaker.center, weaker.inliers, 0.2));
  std::vector<Detection> replaced;
  EXPECT_FALSE(AddInstance(std::move(weaker), 0.2, &found, &replaced));
  EXPECT_EQ(weaker.inliers, 30);  // Not added: left as it was.
  ASSERT_EQ(found.size(), 1u);
  EXPECT_EQ(found[0].outline[0], cv::Point2d(0, 0));
  EXPECT_TRUE(replaced.empty());
  // A centre alone (a candidate region's) inside an instance, whatever its inliers.
  EXPECT_TRUE(IsDuplicate(found, {}, {50, 50}, 0, 0.2));
  EXPECT_FALSE(IsDuplicate(found, {}, {150, 50}, 0, 0.2));
}

TEST(InstancesTest, AStrongerInstanceReplacesTheWeakerOnesItCoincidesWith) {
  // A chance fit found first: a large outline holding the module's centre.
  std::vector<Detection> found = {Square(0, 0, 300, 13), Square(1000, 0, 100, 40)};
  Detection module = Square(200, 200, 80, 17);
  EXPECT_FALSE(IsDuplicate(found, module.outline, module.center, module.inliers, 0.2));
  std::vector<Detection> replaced;
  EXPECT_TRUE(AddInstance(std::move(module), 0.2, &found, &replaced));
  ASSERT_EQ(found.size(), 2u);
  EXPECT_EQ(found[0].inliers, 40);  // The instance elsewhere stays.
  EXPECT_EQ(found[1].inliers, 17);
  ASSERT_EQ(replaced.size(), 1u);
  EXPECT_EQ(replaced[0].inliers, 13);
  // One that coincides with a weaker and a stronger instance is a duplicate of the stronger.
  found = {Square(0, 0, 100, 10), Square(60, 0, 100, 50)};
  Detection between = Square(30, 0, 100, 20);
  EXPECT_FALSE(AddInstance(std::move(between), 0.2, &found, &replaced));
  EXPECT_EQ(found.size(), 2u);
}

}  // namespace
}  // namespace iamri
