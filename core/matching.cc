#include "core/matching.h"

#include <algorithm>
#include <cstdint>
#include <cstring>
#include <opencv2/core/hal/intrin.hpp>

#include "absl/strings/str_cat.h"
#include "core/descriptor.h"

namespace iamri {
namespace {


#if CV_SIMD128
// A descriptor as two 16-byte vectors.
constexpr int kHalf = cv::v_uint8x16::nlanes;
static_assert(kDescriptorBytes == 2 * kHalf, "the kernel handles 32-byte descriptors");

// Shifts every byte right by n bits: a 16-bit shift, the bits that cross into a neighbouring
// byte are masked off by the caller.
template <int n>
inline cv::v_uint8x16 ShiftBytes(const cv::v_uint8x16& v) {
  return cv::v_reinterpret_as_u8(cv::v_shr<n>(cv::v_reinterpret_as_u16(v)));
}

// Bits set in the 32 bytes x0, x1, by the parallel (SWAR) sum on vectors: 2-bit, then 4-bit
// fields of each half, the halves added as nibbles (<= 8), then bytes (<= 16) summed by a sum of
// absolute differences. The u8 + and - of the universal intrinsics saturate; no field here
// underflows or exceeds 255, so they are exact.
inline int PopCount32(cv::v_uint8x16 x0, cv::v_uint8x16 x1) {
  const cv::v_uint8x16 m1 = cv::v_setall_u8(0x55);
  const cv::v_uint8x16 m2 = cv::v_setall_u8(0x33);
  const cv::v_uint8x16 m4 = cv::v_setall_u8(0x0F);
  x0 = x0 - (ShiftBytes<1>(x0) & m1);
  x1 = x1 - (ShiftBytes<1>(x1) & m1);
  x0 = (x0 & m2) + (ShiftBytes<2>(x0) & m2);
  x1 = (x1 & m2) + (ShiftBytes<2>(x1) & m2);
  const cv::v_uint8x16 nibbles = x0 + x1;
  return static_cast<int>(cv::v_reduce_sum((nibbles & m4) + (ShiftBytes<4>(nibbles) & m4)));
}

// One descriptor, loaded once and compared with many.
class Query {
 public:
  explicit Query(const unsigned char* d) : q0_(cv::v_load(d)), q1_(cv::v_load(d + kHalf)) {}
  int DistanceTo(const unsigned char* d) const {
    return PopCount32(q0_ ^ cv::v_load(d), q1_ ^ cv::v_load(d + kHalf));
  }

 private:
  cv::v_uint8x16 q0_;
  cv::v_uint8x16 q1_;
};
#else
// Without SIMD: 64-bit words and the scalar parallel sum.
constexpr int kWords = kDescriptorBytes / static_cast<int>(sizeof(uint64_t));

inline int PopCount64(uint64_t v) {
  v = v - ((v >> 1) & 0x5555555555555555ULL);
  v = (v & 0x3333333333333333ULL) + ((v >> 2) & 0x3333333333333333ULL);
  v = (v + (v >> 4)) & 0x0F0F0F0F0F0F0F0FULL;
  return static_cast<int>((v * 0x0101010101010101ULL) >> 56);
}

class Query {
 public:
  explicit Query(const unsigned char* d) : d_(d) {}
  int DistanceTo(const unsigned char* d) const {
    int distance = 0;
    for (int w = 0; w < kWords; ++w) {
      uint64_t x;
      uint64_t y;
      std::memcpy(&x, d_ + w * sizeof(uint64_t), sizeof(uint64_t));
      std::memcpy(&y, d + w * sizeof(uint64_t), sizeof(uint64_t));
      distance += PopCount64(x ^ y);
    }
    return distance;
  }

 private:
  const unsigned char* d_;
};
#endif

// Distances from `query` to `rows` descriptors starting at `first`, `step` bytes apart.
void PortableDistances(const unsigned char* query, const unsigned char* first, size_t step,
                       int rows, int* out) {
  const Query q(query);
  for (int r = 0; r < rows; ++r) out[r] = q.DistanceTo(first + r * step);
}

#if defined(__x86_64__) && defined(__GNUC__)
// The same with the POPCNT instruction (every x86-64 CPU since 2008 has it, but it is not in
// the x86-64 baseline the library is compiled for): chosen at run time when the CPU has it.
// Four 64-bit counts per pair instead of the vector parallel sum, about half the instructions.
__attribute__((target("popcnt"))) void PopcntDistances(const unsigned char* query,
                                                       const unsigned char* first, size_t step,
                                                       int rows, int* out) {
  const auto word = [](const unsigned char* p, int i) {
    uint64_t w;
    std::memcpy(&w, p + i * sizeof(uint64_t), sizeof(w));
    return w;
  };
  const uint64_t q0 = word(query, 0);
  const uint64_t q1 = word(query, 1);
  const uint64_t q2 = word(query, 2);
  const uint64_t q3 = word(query, 3);
  for (int r = 0; r < rows; ++r) {
    const unsigned char* d = first + r * step;
    out[r] = __builtin_popcountll(q0 ^ word(d, 0)) + __builtin_popcountll(q1 ^ word(d, 1)) +
             __builtin_popcountll(q2 ^ word(d, 2)) + __builtin_popcountll(q3 ^ word(d, 3));
  }
}

using DistancesFn = void (*)(const unsigned char*, const unsigned char*, size_t, int, int*);
DistancesFn Distances() {
  static const DistancesFn chosen = [] {
    __builtin_cpu_init();
    return __builtin_cpu_supports("popcnt") ? PopcntDistances : PortableDistances;
  }();
  return chosen;
}
#else
constexpr auto Distances = [] { return PortableDistances; };
#endif

}  // namespace

absl::Status MatchingOptions::Validate() const {
  if (!(min_distance_factor >= 1.0)) {
    return absl::InvalidArgumentError(
        absl::StrCat("matching.min_distance_factor must be >= 1, got ", min_distance_factor));
  }
  if (distance_floor < 0 || distance_floor > kDescriptorBits) {
    return absl::InvalidArgumentError(
        absl::StrCat("matching.distance_floor must be in [0, 256], got ", distance_floor));
  }
  if (max_distance < distance_floor || max_distance > kDescriptorBits + 1) {
    return absl::InvalidArgumentError(
        absl::StrCat("matching.max_distance must be in [distance_floor, 257], got ", max_distance));
  }
  return absl::OkStatus();
}

int HammingDistance(const unsigned char* a, const unsigned char* b) {
  int distance = 0;
  Distances()(a, b, 0, 1, &distance);
  return distance;
}

std::vector<Match> MatchDescriptors(const cv::Mat& template_descriptors,
                                    const cv::Mat& frame_descriptors, int candidates_per_feature,
                                    const MatchingOptions& options) {
  std::vector<Match> matches;
  if (template_descriptors.empty() || frame_descriptors.empty() || candidates_per_feature <= 0 ||
      template_descriptors.cols != kDescriptorBytes || frame_descriptors.cols != kDescriptorBytes) {
    return matches;
  }
  const int k = std::min(candidates_per_feature, frame_descriptors.rows);
  std::vector<Match> best(k);
  std::vector<Match> candidates;
  candidates.reserve(static_cast<size_t>(template_descriptors.rows) * k);
  int global_min = kDescriptorBits + 1;
  std::vector<int> distances(frame_descriptors.rows);
  for (int t = 0; t < template_descriptors.rows; ++t) {
    Distances()(template_descriptors.ptr<unsigned char>(t), frame_descriptors.ptr<unsigned char>(0),
               frame_descriptors.step[0], frame_descriptors.rows, distances.data());
    int filled = 0;
    for (int f = 0; f < frame_descriptors.rows; ++f) {
      const int d = distances[f];
      if (filled == k && d >= best[k - 1].distance) continue;
      // Insertion into the sorted list of the k best.
      int pos = filled < k ? filled++ : k - 1;
      while (pos > 0 && best[pos - 1].distance > d) {
        best[pos] = best[pos - 1];
        --pos;
      }
      best[pos] = Match{t, f, d};
    }
    for (int i = 0; i < filled; ++i) candidates.push_back(best[i]);
    if (filled > 0) global_min = std::min(global_min, best[0].distance);
  }
  // §2.3: keep a match when its distance is below twice the minimum, with the floor.
  const double limit = std::min<double>(
      options.max_distance,
      std::max<double>(options.min_distance_factor * global_min, options.distance_floor));
  for (const Match& m : candidates) {
    if (m.distance < limit) matches.push_back(m);
  }
  return matches;
}

}  // namespace iamri
