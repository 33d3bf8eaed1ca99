#include "core/quadtree.h"

#include <algorithm>
#include <array>
#include <cmath>
#include <numeric>
#include <utility>

#include "absl/strings/str_cat.h"

namespace iamri {
namespace {

// Deeper trees would split 848 x 800 frames below one pixel per leaf.
constexpr int kMaxSupportedDepth = 12;
constexpr int kChildren = 4;

// A node's candidates are a range of one array shared by all nodes (its children's ranges
// partition it), in the order of the candidates: one allocation instead of one per node.
struct Node {
  cv::Rect2f region;
  int depth = 0;
  int begin = 0;
  int end = 0;
  bool split = false;
  int size() const { return end - begin; }
};

std::vector<Node> RootNodes(const cv::Rect2f& region) {
  const bool wide = region.width >= region.height;
  const float longer = wide ? region.width : region.height;
  const float shorter = std::max(1.0f, wide ? region.height : region.width);
  const int count = std::max(1, static_cast<int>(std::lround(longer / shorter)));
  std::vector<Node> roots(count);
  const float step = longer / static_cast<float>(count);
  for (int i = 0; i < count; ++i) {
    roots[i].region = wide ? cv::Rect2f(region.x + i * step, region.y, step, region.height)
                           : cv::Rect2f(region.x, region.y + i * step, region.width, step);
  }
  return roots;
}

// Index of the root (one of `count` equal nodes in a row or column) holding `pt`.
int RootIndex(int count, const cv::Rect2f& region, const cv::Point2f& pt) {
  const bool wide = region.width >= region.height;
  const float offset = wide ? pt.x - region.x : pt.y - region.y;
  const float length = wide ? region.width : region.height;
  const int index = static_cast<int>(std::floor(offset / length * static_cast<float>(count)));
  return std::clamp(index, 0, count - 1);
}

// Reorders members[begin, end) by group, keeping the members' order within each group:
// group(member) is in [0, groups). On return ends[g] is where group g's range ends; it begins
// where group g - 1's ends, group 0 at `begin`. `group_of` and `held` are scratch the size of
// `members`.
template <typename Group>
void GroupStably(int begin, int end, int groups, Group group, int* ends, std::vector<int>* members,
                 std::vector<int>* group_of, std::vector<int>* held) {
  std::fill(ends, ends + groups, 0);
  for (int m = begin; m < end; ++m) {
    (*group_of)[m] = group((*members)[m]);
    ++ends[(*group_of)[m]];
  }
  // Each group's start; advanced past each member placed, it ends at the group's end.
  for (int g = 0, at = begin; g < groups; ++g) {
    const int count = ends[g];
    ends[g] = at;
    at += count;
  }
  std::copy(members->begin() + begin, members->begin() + end, held->begin() + begin);
  for (int m = begin; m < end; ++m) (*members)[ends[(*group_of)[m]]++] = (*held)[m];
}

}  // namespace

absl::Status QuadtreeOptions::Validate() const {
  if (max_depth < 0 || max_depth > kMaxSupportedDepth) {
    return absl::InvalidArgumentError(absl::StrCat("quadtree.max_depth must be in [0, ",
                                                   kMaxSupportedDepth, "], got ", max_depth));
  }
  return absl::OkStatus();
}

QuadtreeResult DistributeQuadtree(absl::Span<const LevelCorner> candidates,
                                  const cv::Rect2f& region, int budget,
                                  const QuadtreeOptions& options) {
  QuadtreeResult result;
  if (region.width <= 0 || region.height <= 0) return result;

  std::vector<Node> nodes = RootNodes(region);
  const int root_count = static_cast<int>(nodes.size());
  // The candidates grouped by root, each group in the candidates' order.
  std::vector<int> members(candidates.size());
  std::iota(members.begin(), members.end(), 0);
  std::vector<int> group_of(candidates.size());
  std::vector<int> held(candidates.size());
  std::vector<int> root_ends(root_count);
  GroupStably(
      0, static_cast<int>(members.size()), root_count,
      [&](int i) { return RootIndex(root_count, region, candidates[i].pt); }, root_ends.data(),
      &members, &group_of, &held);
  for (int r = 0; r < root_count; ++r) {
    nodes[r].begin = r == 0 ? 0 : root_ends[r - 1];
    nodes[r].end = root_ends[r];
  }
  int non_empty = 0;
  for (const Node& node : nodes) non_empty += node.size() > 0;

  // Split generation by generation, the most populated nodes first, until every node holds at
  // most one corner, the depth limit is met or the non-empty nodes reach the budget.
  bool budget_reached = non_empty >= budget;
  while (!budget_reached) {
    std::vector<int> expandable;
    for (int i = 0; i < static_cast<int>(nodes.size()); ++i) {
      const Node& node = nodes[i];
      if (!node.split && node.size() > 1 && node.depth < options.max_depth) {
        expandable.push_back(i);
      }
    }
    if (expandable.empty()) break;
    std::stable_sort(expandable.begin(), expandable.end(),
                     [&nodes](int a, int b) { return nodes[a].size() > nodes[b].size(); });
    for (int index : expandable) {
      const Node parent = nodes[index];
      const float half_w = parent.region.width / 2.0f;
      const float half_h = parent.region.height / 2.0f;
      const cv::Point2f mid(parent.region.x + half_w, parent.region.y + half_h);
      // The parent's range grouped by child, keeping the candidates' order in each.
      std::array<int, kChildren> child_ends;
      GroupStably(
          parent.begin, parent.end, kChildren,
          [&](int i) {
            const cv::Point2f& pt = candidates[i].pt;
            return (pt.x >= mid.x ? 1 : 0) | (pt.y >= mid.y ? 2 : 0);
          },
          child_ends.data(), &members, &group_of, &held);
      std::array<Node, kChildren> children;
      for (int c = 0; c < kChildren; ++c) {
        const bool right = (c & 1) != 0;
        const bool bottom = (c & 2) != 0;
        children[c].region = cv::Rect2f(right ? mid.x : parent.region.x,
                                        bottom ? mid.y : parent.region.y, half_w, half_h);
        children[c].depth = parent.depth + 1;
        children[c].begin = c == 0 ? parent.begin : child_ends[c - 1];
        children[c].end = child_ends[c];
      }
      nodes[index].split = true;
      --non_empty;
      for (const Node& child : children) {
        non_empty += child.size() > 0;
        nodes.push_back(child);
      }
      if (non_empty >= budget) {
        budget_reached = true;
        break;
      }
    }
  }

  for (const Node& node : nodes) {
    if (node.split) continue;
    QuadtreeLeaf leaf;
    leaf.region = node.region;
    leaf.depth = node.depth;
    leaf.candidates = node.size();
    for (int m = node.begin; m < node.end; ++m) {
      const int member = members[m];
      if (leaf.kept < 0 || candidates[member].harris > candidates[leaf.kept].harris) {
        leaf.kept = member;
      }
    }
    if (leaf.kept >= 0) result.kept.push_back(leaf.kept);
    result.leaves.push_back(leaf);
  }
  std::stable_sort(result.kept.begin(), result.kept.end(), [&candidates](int a, int b) {
    return candidates[a].harris > candidates[b].harris;
  });
  if (budget >= 0 && static_cast<int>(result.kept.size()) > budget) {
    std::vector<char> dropped(candidates.size(), 0);
    for (size_t i = budget; i < result.kept.size(); ++i) dropped[result.kept[i]] = 1;
    result.kept.resize(budget);
    for (QuadtreeLeaf& leaf : result.leaves) {
      if (leaf.kept >= 0 && dropped[leaf.kept]) leaf.kept = -1;
    }
  }
  return result;
}

}  // namespace iamri
