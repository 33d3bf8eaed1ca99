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

// The k nearest rows offered so far, nearest first (of equal distances, the one offered
// first), in the caller's arrays. A row enters only below limit(): the kernel's limit, then,
// once k rows are held, the k-th distance.
class NearestList {
 public:
  NearestList(int limit, int k, int* rows, int* distances)
      : limit_(k > 0 ? limit : 0), k_(k), rows_(rows), distances_(distances) {}
  int limit() const { return limit_; }
  int size() const { return size_; }

  void Offer(int row, int distance) {
    if (distance >= limit_) return;
    int pos = size_ < k_ ? size_++ : k_ - 1;
    for (; pos > 0 && distances_[pos - 1] > distance; --pos) {
      distances_[pos] = distances_[pos - 1];
      rows_[pos] = rows_[pos - 1];
    }
    distances_[pos] = distance;
    rows_[pos] = row;
    if (size_ == k_) limit_ = distances_[k_ - 1];
  }

 private:
  int limit_;
  int k_;
  int* rows_;
  int* distances_;
  int size_ = 0;
};

// The k nearest rows below `limit`, with the portable count.
int PortableNearestRows(const unsigned char* query, const SlicedDescriptors& rows, int limit,
                        int k, int* nearest, int* distances) {
  const std::array<uint64_t, kWords> q = DescriptorWords(query);
  NearestList list(limit, k, nearest, distances);
  for (int r = 0; r < rows.rows(); ++r) {
    int d = 0;
    for (int w = 0; w < kWords; ++w) d += PopCount64(q[w] ^ RowWord(rows, r, w));
    list.Offer(r, d);
  }
  return list.size();
}

#if defined(__x86_64__) && defined(__GNUC__)
// The same with the POPCNT instruction (every x86-64 CPU since 2008 has it, but it is not in
// the x86-64 baseline the library is compiled for).
__attribute__((target("popcnt"))) int PopcntNearestRows(const unsigned char* query,
                                                        const SlicedDescriptors& rows, int limit,
                                                        int k, int* nearest, int* distances) {
  const std::array<uint64_t, kWords> q = DescriptorWords(query);
  NearestList list(limit, k, nearest, distances);
  for (int r = 0; r < rows.rows(); ++r) {
    int d = 0;
    for (int w = 0; w < kWords; ++w) d += __builtin_popcountll(q[w] ^ RowWord(rows, r, w));
    list.Offer(r, d);
  }
  return list.size();
}

// Offers the rows first + i for the bits i of `below` (rows past `rows` dropped), with their
// distances from `sums`, in row order.
inline void OfferBelow(unsigned below, const int64_t* sums, int first, int rows,
                       NearestList* list) {
  if (rows - first < kGroupRows) below &= (1u << (rows - first)) - 1;
  for (; below != 0; below &= below - 1) {
    const int i = __builtin_ctz(below);
    list->Offer(first + i, static_cast<int>(sums[i]));
  }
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

__attribute__((target("avx2"))) int Avx2NearestRows(const unsigned char* query,
                                                    const SlicedDescriptors& rows, int limit,
                                                    int k, int* nearest, int* distances) {
  const std::array<uint64_t, kWords> words = DescriptorWords(query);
  __m256i q[kWords];
  for (int w = 0; w < kWords; ++w) q[w] = _mm256_set1_epi64x(static_cast<long long>(words[w]));
  NearestList list(limit, k, nearest, distances);
  __m256i limits = _mm256_set1_epi64x(list.limit());
  constexpr int kHalf = kGroupRows / 2;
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
    OfferBelow(below, d, first, rows.rows(), &list);
    limits = _mm256_set1_epi64x(list.limit());
  }
  return list.size();
}

// AVX-512: a group of eight rows in one register, counted by VPOPCNTQ.
__attribute__((target("avx512f,avx512vpopcntdq"))) int Avx512NearestRows(
    const unsigned char* query, const SlicedDescriptors& rows, int limit, int k, int* nearest,
    int* distances) {
  const std::array<uint64_t, kWords> words = DescriptorWords(query);
  __m512i q[kWords];
  for (int w = 0; w < kWords; ++w) q[w] = _mm512_set1_epi64(static_cast<long long>(words[w]));
  NearestList list(limit, k, nearest, distances);
  __m512i limits = _mm512_set1_epi64(list.limit());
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
    OfferBelow(below, d, first, rows.rows(), &list);
    limits = _mm512_set1_epi64(list.limit());
  }
  return list.size();
}

std::vector<internal::DistanceKernel> DetectKernels() {
  __builtin_cpu_init();
  std::vector<internal::DistanceKernel> kernels;
  if (__builtin_cpu_supports("avx512f") && __builtin_cpu_supports("avx512vpopcntdq")) {
    kernels.push_back({"avx512-vpopcntdq", Avx512NearestRows});
  }
  if (__builtin_cpu_supports("avx2")) kernels.push_back({"avx2", Avx2NearestRows});
  if (__builtin_cpu_supports("popcnt")) kernels.push_back({"popcnt", PopcntNearestRows});
  kernels.push_back({"portable", PortableNearestRows});
  return kernels;
}
#else
std::vector<internal::DistanceKernel> DetectKernels() {
  return {{"portable", PortableNearestRows}};
}
#endif

internal::NearestRowsFn NearestRows() {
  static const internal::NearestRowsFn chosen = internal::DistanceKernels().front().nearest_rows;
  return chosen;
}

// Appends, for every template row, its k nearest frame rows below `limit` (ordered by
// template row, then distance); returns the smallest of their distances (kDescriptorBits + 1
// when there is none).
int NearestCandidates(const cv::Mat& template_descriptors, const SlicedDescriptors& frame, int k,
                      int limit, std::vector<Match>* candidates) {
  const internal::NearestRowsFn nearest_rows = NearestRows();
  std::vector<int> rows(k);
  std::vector<int> distances(k);
  int global_min = kDescriptorBits + 1;
  for (int t = 0; t < template_descriptors.rows; ++t) {
    const int n = nearest_rows(template_descriptors.ptr<unsigned char>(t), frame, limit, k,
                               rows.data(), distances.data());
    for (int i = 0; i < n; ++i) candidates->push_back(Match{t, rows[i], distances[i]});
    if (n > 0) global_min = std::min(global_min, distances[0]);
  }
  return global_min;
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
  const SlicedDescriptors frame(frame_descriptors);
  // §2.3: a match is kept when its distance is below twice the minimum, with the floor; that
  // limit is never above max_distance nor below `lowest`.
  const auto acceptance = [&](int global_min) {
    return std::min<double>(
        options.max_distance,
        std::max<double>(options.min_distance_factor * global_min, options.distance_floor));
  };
  const int lowest = std::min(options.max_distance, options.distance_floor);
  // The k nearest frame rows of each template row below `lowest` are those below any higher
  // limit that are below `lowest`, and their minimum is the minimum of all rows whenever any
  // row is that close: when that minimum keeps the limit at `lowest`, they are the matches.
  // Only otherwise is the search repeated below max_distance. Searching below the lower limit
  // first makes the kernels hand over fewer rows before they hold k (the same matches as
  // comparing every row).
  std::vector<Match> candidates;
  int global_min = NearestCandidates(template_descriptors, frame, k, lowest, &candidates);
  if (acceptance(global_min) > lowest) {
    candidates.clear();
    global_min =
        NearestCandidates(template_descriptors, frame, k, options.max_distance, &candidates);
  }
  const double limit = acceptance(global_min);
  for (const Match& m : candidates) {
    if (m.distance < limit) matches.push_back(m);
  }
  return matches;
}

}  // namespace iamri
