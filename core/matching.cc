#include "core/matching.h"

#include <algorithm>
#include <cstdint>
#include <cstring>
#include <opencv2/core/hal/intrin.hpp>
#if defined(__x86_64__) && defined(__GNUC__)
#include <immintrin.h>
#endif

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

// The rows among `rows` descriptors starting at `first`, `step` bytes apart, whose distance to
// `query` is below `limit`, with the portable count.
int PortableCloseRows(const unsigned char* query, const unsigned char* first, size_t step,
                      int rows, int limit, int* close_rows, int* distances) {
  const Query q(query);
  int n = 0;
  for (int r = 0; r < rows; ++r) {
    const int d = q.DistanceTo(first + r * step);
    if (d < limit) {
      close_rows[n] = r;
      distances[n++] = d;
    }
  }
  return n;
}

#if defined(__x86_64__) && defined(__GNUC__)
// The same with the POPCNT instruction (every x86-64 CPU since 2008 has it, but it is not in
// the x86-64 baseline the library is compiled for): four 64-bit counts per pair.
__attribute__((target("popcnt"))) int PopcntCloseRows(const unsigned char* query,
                                                      const unsigned char* first, size_t step,
                                                      int rows, int limit, int* close_rows,
                                                      int* distances) {
  const auto word = [](const unsigned char* p, int i) {
    uint64_t w;
    std::memcpy(&w, p + i * sizeof(uint64_t), sizeof(w));
    return w;
  };
  const uint64_t q0 = word(query, 0);
  const uint64_t q1 = word(query, 1);
  const uint64_t q2 = word(query, 2);
  const uint64_t q3 = word(query, 3);
  int n = 0;
  for (int r = 0; r < rows; ++r) {
    const unsigned char* d = first + r * step;
    const int distance =
        __builtin_popcountll(q0 ^ word(d, 0)) + __builtin_popcountll(q1 ^ word(d, 1)) +
        __builtin_popcountll(q2 ^ word(d, 2)) + __builtin_popcountll(q3 ^ word(d, 3));
    if (distance < limit) {
      close_rows[n] = r;
      distances[n++] = distance;
    }
  }
  return n;
}

// AVX2 and AVX-512 kernels: four descriptors per step, one 256-bit register each. Their
// per-word counts (4 x 64 bits each) are summed across words for all four at once, compared
// with the limit together, and only the (rare) rows below it are written out.

// The sums of the four 64-bit lanes of each of s0..s3, as the four lanes of the result.
__attribute__((target("avx2"))) inline __m256i SumLanes(__m256i s0, __m256i s1, __m256i s2,
                                                       __m256i s3) {
  // Per 128-bit half: [s0 (lanes 0+1 | 2+3), s1 (the same)], and for s2, s3.
  const __m256i a = _mm256_add_epi64(_mm256_unpacklo_epi64(s0, s1), _mm256_unpackhi_epi64(s0, s1));
  const __m256i b = _mm256_add_epi64(_mm256_unpacklo_epi64(s2, s3), _mm256_unpackhi_epi64(s2, s3));
  return _mm256_add_epi64(_mm256_permute2x128_si256(a, b, 0x20),
                          _mm256_permute2x128_si256(a, b, 0x31));
}

// Appends rows row..row+3 whose distance (lanes of `sums`) is below `limit`; returns the count.
__attribute__((target("avx2"))) inline int EmitClose(__m256i sums, __m256i limit, int row,
                                                    int* close_rows, int* distances, int n) {
  const int below =
      _mm256_movemask_pd(_mm256_castsi256_pd(_mm256_cmpgt_epi64(limit, sums)));
  if (below == 0) return n;
  alignas(32) int64_t d[4];
  _mm256_store_si256(reinterpret_cast<__m256i*>(d), sums);
  for (int i = 0; i < 4; ++i) {
    if ((below >> i) & 1) {
      close_rows[n] = row + i;
      distances[n++] = static_cast<int>(d[i]);
    }
  }
  return n;
}

// The rows left after the last full step of four, with POPCNT.
inline int CloseTail(const unsigned char* query, const unsigned char* first, size_t step,
                     int row, int rows, int limit, int* close_rows, int* distances, int n) {
  const int added = PopcntCloseRows(query, first + row * step, step, rows - row, limit,
                                    close_rows + n, distances + n);
  for (int i = n; i < n + added; ++i) close_rows[i] += row;
  return n + added;
}

__attribute__((target("avx2"))) inline __m256i LoadXor(__m256i q, const unsigned char* d) {
  return _mm256_xor_si256(q, _mm256_loadu_si256(reinterpret_cast<const __m256i*>(d)));
}

// Bits set per 64-bit lane with AVX2: a 16-entry table of nibble counts, summed per lane.
__attribute__((target("avx2"))) inline __m256i LaneCountsAvx2(__m256i x) {
  const __m256i table =
      _mm256_setr_epi8(0, 1, 1, 2, 1, 2, 2, 3, 1, 2, 2, 3, 2, 3, 3, 4, 0, 1, 1, 2, 1, 2, 2, 3, 1,
                       2, 2, 3, 2, 3, 3, 4);
  const __m256i nibble = _mm256_set1_epi8(0x0F);
  const __m256i low = _mm256_shuffle_epi8(table, _mm256_and_si256(x, nibble));
  const __m256i high =
      _mm256_shuffle_epi8(table, _mm256_and_si256(_mm256_srli_epi16(x, 4), nibble));
  return _mm256_sad_epu8(_mm256_add_epi8(low, high), _mm256_setzero_si256());
}

// Bits set per 64-bit lane with AVX-512's population count on 256-bit registers (VPOPCNTDQ + VL).
__attribute__((target("avx2,avx512f,avx512vl,avx512vpopcntdq"))) inline __m256i LaneCountsAvx512(
    __m256i x) {
  return _mm256_popcnt_epi64(x);
}

// The loop of both kernels, counting with `kLaneCounts`. Forced inline into each kernel, so that
// it is compiled for that kernel's target. kLaneCounts cannot be forced (GCC refuses an AVX-512
// callee in this AVX2 body) but is inlined once the loop sits in its kernel: neither count is
// left out of line in matching.cc.o.
template <__m256i (*kLaneCounts)(__m256i)>
__attribute__((target("avx2,popcnt"), always_inline)) inline int WideCloseRows(
    const unsigned char* query, const unsigned char* first, size_t step, int rows, int limit,
    int* close_rows, int* distances) {
  const __m256i q = _mm256_loadu_si256(reinterpret_cast<const __m256i*>(query));
  const __m256i limits = _mm256_set1_epi64x(limit);
  int n = 0;
  int r = 0;
  for (; r + 4 <= rows; r += 4) {
    const unsigned char* d = first + r * step;
    const __m256i sums =
        SumLanes(kLaneCounts(LoadXor(q, d)), kLaneCounts(LoadXor(q, d + step)),
                 kLaneCounts(LoadXor(q, d + 2 * step)), kLaneCounts(LoadXor(q, d + 3 * step)));
    n = EmitClose(sums, limits, r, close_rows, distances, n);
  }
  return CloseTail(query, first, step, r, rows, limit, close_rows, distances, n);
}

__attribute__((target("avx2,popcnt"))) int Avx2CloseRows(const unsigned char* query,
                                                         const unsigned char* first, size_t step,
                                                         int rows, int limit, int* close_rows,
                                                         int* distances) {
  return WideCloseRows<LaneCountsAvx2>(query, first, step, rows, limit, close_rows, distances);
}

__attribute__((target("avx2,popcnt,avx512f,avx512vl,avx512vpopcntdq"))) int Avx512CloseRows(
    const unsigned char* query, const unsigned char* first, size_t step, int rows, int limit,
    int* close_rows, int* distances) {
  return WideCloseRows<LaneCountsAvx512>(query, first, step, rows, limit, close_rows, distances);
}

std::vector<internal::DistanceKernel> DetectKernels() {
  __builtin_cpu_init();
  std::vector<internal::DistanceKernel> kernels;
  if (__builtin_cpu_supports("avx512vpopcntdq") && __builtin_cpu_supports("avx512vl")) {
    kernels.push_back({"avx512-vpopcntdq", Avx512CloseRows});
  }
  if (__builtin_cpu_supports("avx2") && __builtin_cpu_supports("popcnt")) {
    kernels.push_back({"avx2", Avx2CloseRows});
  }
  if (__builtin_cpu_supports("popcnt")) kernels.push_back({"popcnt", PopcntCloseRows});
  kernels.push_back({"portable", PortableCloseRows});
  return kernels;
}
#else
std::vector<internal::DistanceKernel> DetectKernels() { return {{"portable", PortableCloseRows}}; }
#endif

internal::CloseRowsFn CloseRows() {
  static const internal::CloseRowsFn chosen = internal::DistanceKernels().front().close_rows;
  return chosen;
}

}  // namespace

namespace internal {
const std::vector<DistanceKernel>& DistanceKernels() {
  static const std::vector<DistanceKernel>* const kernels =
      new std::vector<DistanceKernel>(DetectKernels());
  return *kernels;
}
}  // namespace internal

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
  int row = 0;
  int distance = 0;
  CloseRows()(a, b, 0, 1, kDescriptorBits + 1, &row, &distance);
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
  // Only frame rows closer than max_distance can pass the acceptance rule below (its limit is
  // at most max_distance), so the kernel hands over only those; the k best among them, and the
  // minimum, are those of all rows whenever any row is that close (and nothing passes
  // otherwise): the same matches as comparing every row.
  std::vector<int> close_rows(frame_descriptors.rows);
  std::vector<int> distances(frame_descriptors.rows);
  const internal::CloseRowsFn close = CloseRows();
  for (int t = 0; t < template_descriptors.rows; ++t) {
    const int n = close(template_descriptors.ptr<unsigned char>(t),
                        frame_descriptors.ptr<unsigned char>(0), frame_descriptors.step[0],
                        frame_descriptors.rows, options.max_distance, close_rows.data(),
                        distances.data());
    int filled = 0;
    for (int i = 0; i < n; ++i) {
      const int d = distances[i];
      if (filled == k && d >= best[k - 1].distance) continue;
      // Insertion into the sorted list of the k best.
      int pos = filled < k ? filled++ : k - 1;
      while (pos > 0 && best[pos - 1].distance > d) {
        best[pos] = best[pos - 1];
        --pos;
      }
      best[pos] = Match{t, close_rows[i], d};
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
