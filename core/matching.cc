#include "core/matching.h"

#include <algorithm>
#include <array>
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

using internal::SlicedDescriptors;
constexpr int kGroupRows = SlicedDescriptors::kGroupRows;
constexpr int kWords = SlicedDescriptors::kWords;
static_assert(kWords * sizeof(uint64_t) == kDescriptorBytes, "four words per descriptor");

// Bits set in v, by the parallel (SWAR) sum.
inline int PopCount64(uint64_t v) {
  v = v - ((v >> 1) & 0x5555555555555555ULL);
  v = (v & 0x3333333333333333ULL) + ((v >> 2) & 0x3333333333333333ULL);
  v = (v + (v >> 4)) & 0x0F0F0F0F0F0F0F0FULL;
  return static_cast<int>((v * 0x0101010101010101ULL) >> 56);
}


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

// The four words of the descriptor at d.
inline std::array<uint64_t, kWords> DescriptorWords(const unsigned char* d) {
  std::array<uint64_t, kWords> words;
  std::memcpy(words.data(), d, kDescriptorBytes);
  return words;
}

// Where word w of row r lies in SlicedDescriptors::words().
inline size_t SlicedIndex(int r, int w) {
  return static_cast<size_t>((r / kGroupRows) * kWords + w) * kGroupRows + r % kGroupRows;
}

inline uint64_t RowWord(const SlicedDescriptors& rows, int r, int w) {
  return rows.words()[SlicedIndex(r, w)];
}

// The rows of `rows` whose distance to `query` is below `limit`, with the portable count.
int PortableCloseRows(const unsigned char* query, const SlicedDescriptors& rows, int limit,
                      int* close_rows, int* distances) {
  const std::array<uint64_t, kWords> q = DescriptorWords(query);
  int n = 0;
  for (int r = 0; r < rows.rows(); ++r) {
    int d = 0;
    for (int w = 0; w < kWords; ++w) d += PopCount64(q[w] ^ RowWord(rows, r, w));
    if (d < limit) {
      close_rows[n] = r;
      distances[n++] = d;
    }
  }
  return n;
}

#if defined(__x86_64__) && defined(__GNUC__)
// The same with the POPCNT instruction (every x86-64 CPU since 2008 has it, but it is not in
// the x86-64 baseline the library is compiled for).
__attribute__((target("popcnt"))) int PopcntCloseRows(const unsigned char* query,
                                                      const SlicedDescriptors& rows, int limit,
                                                      int* close_rows, int* distances) {
  const std::array<uint64_t, kWords> q = DescriptorWords(query);
  int n = 0;
  for (int r = 0; r < rows.rows(); ++r) {
    int d = 0;
    for (int w = 0; w < kWords; ++w) d += __builtin_popcountll(q[w] ^ RowWord(rows, r, w));
    if (d < limit) {
      close_rows[n] = r;
      distances[n++] = d;
    }
  }
  return n;
}

// Appends the rows first + i for the bits i of `below` (rows past `rows` dropped), with their
// distances from `sums`; returns the new count.
inline int EmitClose(unsigned below, const int64_t* sums, int first, int rows, int* close_rows,
                     int* distances, int n) {
  if (rows - first < kGroupRows) below &= (1u << (rows - first)) - 1;
  for (; below != 0; below &= below - 1) {
    const int i = __builtin_ctz(below);
    close_rows[n] = first + i;
    distances[n++] = static_cast<int>(sums[i]);
  }
  return n;
}

// AVX2: a group of eight rows as two registers of four 64-bit lanes; bits set per lane by a
// 16-entry table of nibble counts, summed per lane.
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

__attribute__((target("avx2"))) int Avx2CloseRows(const unsigned char* query,
                                                  const SlicedDescriptors& rows, int limit,
                                                  int* close_rows, int* distances) {
  const std::array<uint64_t, kWords> words = DescriptorWords(query);
  __m256i q[kWords];
  for (int w = 0; w < kWords; ++w) q[w] = _mm256_set1_epi64x(static_cast<long long>(words[w]));
  const __m256i limits = _mm256_set1_epi64x(limit);
  constexpr int kHalf = kGroupRows / 2;
  int n = 0;
  const uint64_t* group = rows.words();
  for (int first = 0; first < rows.rows(); first += kGroupRows, group += kWords * kGroupRows) {
    __m256i sums[2];
    unsigned below = 0;
    for (int h = 0; h < 2; ++h) {
      sums[h] = _mm256_setzero_si256();
      for (int w = 0; w < kWords; ++w) {
        const __m256i x = _mm256_loadu_si256(
            reinterpret_cast<const __m256i*>(group + w * kGroupRows + h * kHalf));
        sums[h] = _mm256_add_epi64(sums[h], LaneCountsAvx2(_mm256_xor_si256(q[w], x)));
      }
      below |= static_cast<unsigned>(_mm256_movemask_pd(
                   _mm256_castsi256_pd(_mm256_cmpgt_epi64(limits, sums[h]))))
               << (h * kHalf);
    }
    if (below == 0) continue;
    alignas(32) int64_t d[kGroupRows];
    _mm256_store_si256(reinterpret_cast<__m256i*>(d), sums[0]);
    _mm256_store_si256(reinterpret_cast<__m256i*>(d + kHalf), sums[1]);
    n = EmitClose(below, d, first, rows.rows(), close_rows, distances, n);
  }
  return n;
}

// AVX-512: a group of eight rows in one register, counted by VPOPCNTQ.
__attribute__((target("avx512f,avx512vpopcntdq"))) int Avx512CloseRows(
    const unsigned char* query, const SlicedDescriptors& rows, int limit, int* close_rows,
    int* distances) {
  const std::array<uint64_t, kWords> words = DescriptorWords(query);
  __m512i q[kWords];
  for (int w = 0; w < kWords; ++w) q[w] = _mm512_set1_epi64(static_cast<long long>(words[w]));
  const __m512i limits = _mm512_set1_epi64(limit);
  int n = 0;
  const uint64_t* group = rows.words();
  for (int first = 0; first < rows.rows(); first += kGroupRows, group += kWords * kGroupRows) {
    __m512i sums = _mm512_setzero_si512();
    for (int w = 0; w < kWords; ++w) {
      const __m512i x = _mm512_loadu_si512(group + w * kGroupRows);
      sums = _mm512_add_epi64(sums, _mm512_popcnt_epi64(_mm512_xor_si512(q[w], x)));
    }
    const unsigned below = _mm512_cmplt_epi64_mask(sums, limits);
    if (below == 0) continue;
    alignas(64) int64_t d[kGroupRows];
    _mm512_store_si512(d, sums);
    n = EmitClose(below, d, first, rows.rows(), close_rows, distances, n);
  }
  return n;
}

std::vector<internal::DistanceKernel> DetectKernels() {
  __builtin_cpu_init();
  std::vector<internal::DistanceKernel> kernels;
  if (__builtin_cpu_supports("avx512f") && __builtin_cpu_supports("avx512vpopcntdq")) {
    kernels.push_back({"avx512-vpopcntdq", Avx512CloseRows});
  }
  if (__builtin_cpu_supports("avx2")) kernels.push_back({"avx2", Avx2CloseRows});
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
SlicedDescriptors::SlicedDescriptors(const cv::Mat& descriptors)
    : rows_(descriptors.rows),
      words_(static_cast<size_t>((descriptors.rows + kGroupRows - 1) / kGroupRows) * kWords *
                 kGroupRows,
             0) {
  for (int r = 0; r < rows_; ++r) {
    const std::array<uint64_t, kWords> row = DescriptorWords(descriptors.ptr<unsigned char>(r));
    for (int w = 0; w < kWords; ++w) {
      words_[SlicedIndex(r, w)] = row[w];
    }
  }
}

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
  return Query(a).DistanceTo(b);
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
  const SlicedDescriptors frame(frame_descriptors);
  for (int t = 0; t < template_descriptors.rows; ++t) {
    const int n = close(template_descriptors.ptr<unsigned char>(t), frame, options.max_distance,
                        close_rows.data(), distances.data());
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
