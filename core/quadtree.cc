#include "core/quadtree.h"

#include <algorithm>
#include <array>
#include <cmath>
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
  // The candidates grouped by root, each group in the candidates' order (a counting sort).
  std::vector<int> root_of(candidates.size());
  std::vector<int> starts(root_count + 1, 0);
  for (int i = 0; i < static_cast<int>(candidates.size()); ++i) {
    root_of[i] = RootIndex(root_count, region, candidates[i].pt);
    ++starts[root_of[i] + 1];
  }
  for (int r = 0; r < root_count; ++r) starts[r + 1] += starts[r];
  std::vector<int> members(candidates.size());
  for (int r = 0; r < root_count; ++r) nodes[r].begin = nodes[r].end = starts[r];
  for (int i = 0; i < static_cast<int>(candidates.size()); ++i) {
    members[nodes[root_of[i]].end++] = i;
  }
  int non_empty = 0;
  for (const Node& node : nodes) non_empty += node.size() > 0;

  // Split generation by generation, the most populated nodes first, until every node holds at
  // most one corner, the depth limit is met or the non-empty nodes reach the budget.
  bool budget_reached = non_empty >= budget;
  std::vector<int> child_of(candidates.size());  // Per position in `members`, while splitting.
  std::vector<int> held(candidates.size());      // A copy of the range being split.
  while (!budget_reached) {
    std::vector<int> expandable;
    for (int i = 0; i < static_cast<int>(nodes.size()); ++i) {
      const Node& node = nodes[i];
      if (!node.split && node.size() > 1 && node.depth < options.max_depth) {
        expandable.push_back(i);
      }
    }
    if (expandable.empty()) break;
    std::stable_sort(expandable.begin(), expandable.end(), [&nodes](int a, int b) {
      return nodes[a].size() > nodes[b].size();
    });
    for (int index : expandable) {
      const Node parent = nodes[index];
      const float half_w = parent.region.width / 2.0f;
      const float half_h = parent.region.height / 2.0f;
      const cv::Point2f mid(parent.region.x + half_w, parent.region.y + half_h);
      // The parent's range partitioned by child, keeping the candidates' order in each.
      std::array<int, kChildren> counts{};
      for (int m = parent.begin; m < parent.end; ++m) {
        const cv::Point2f& pt = candidates[members[m]].pt;
        child_of[m] = (pt.x >= mid.x ? 1 : 0) | (pt.y >= mid.y ? 2 : 0);
        ++counts[child_of[m]];
      }
      std::array<Node, kChildren> children;
      std::array<int, kChildren> next{};
      for (int c = 0, at = parent.begin; c < kChildren; at += counts[c], ++c) {
        const bool right = (c & 1) != 0;
        const bool bottom = (c & 2) != 0;
        children[c].region = cv::Rect2f(right ? mid.x : parent.region.x,
                                        bottom ? mid.y : parent.region.y, half_w, half_h);
        children[c].depth = parent.depth + 1;
        children[c].begin = at;
        children[c].end = at + counts[c];
        next[c] = at;
      }
      std::copy(members.begin() + parent.begin, members.begin() + parent.end,
                held.begin() + parent.begin);
      for (int m = parent.begin; m < parent.end; ++m) members[next[child_of[m]]++] = held[m];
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
