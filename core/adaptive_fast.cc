#include "core/adaptive_fast.h"

#include <algorithm>
#include <array>
#include <cmath>
#include <cstdint>
#include <opencv2/core.hpp>
#include <opencv2/core/hal/intrin.hpp>
#if defined(__x86_64__) && defined(__GNUC__)
#include <immintrin.h>
#endif

#include "absl/base/attributes.h"
#include "absl/strings/str_cat.h"
#include "core/cv_guard.h"

namespace iamri {
namespace {

// The 16-pixel Bresenham circle of radius 3, clockwise from the top (x right, y down).
constexpr int kCirclePixels = 16;
constexpr std::array<int, kCirclePixels> kCircleDx = {0, 1,  2,  3,  3,  3,  2,  1,
                                                      0, -1, -2, -3, -3, -3, -2, -1};
constexpr std::array<int, kCirclePixels> kCircleDy = {-3, -3, -2, -1, 0, 1,  2,  3,
                                                      3,  3,  2,  1,  0, -1, -2, -3};
constexpr int kCircleRadius = 3;
// Arcs are tested by doubling: runs of 2, 4 and 8 contiguous circle pixels, then two runs of 8
// that overlap to cover the arc (arc_length is in [9, 16]).
constexpr int kLongRun = 8;
// A cell asked for n features passes on at least this many times n corners.
constexpr int kCornersPerTargetFeature = 2;
// Sobel kernels sum to 8 on each side; dividing by it gives gray levels per pixel.
constexpr float kSobelNorm = 1.0f / 8.0f;
// Scores and thresholds fit in 8 bits: a threshold of 255 or more admits no corner.
constexpr int kMaxGray = 255;

using Offsets = std::array<int, kCirclePixels>;

Offsets CircleOffsets(size_t step) {
  Offsets offsets{};
  for (int i = 0; i < kCirclePixels; ++i) {
    offsets[i] = kCircleDy[i] * static_cast<int>(step) + kCircleDx[i];
  }
  return offsets;
}

// The circle mask rotated by n positions (bit i moves to bit i - n, circularly).
inline uint32_t Rotate(uint32_t mask, int n) {
  return ((mask >> n) | (mask << (kCirclePixels - n))) & ((1u << kCirclePixels) - 1);
}

// True when `mask` holds `arc` contiguous set bits, circularly.
inline bool HasContiguousArc(uint32_t mask, int arc) {
  const uint32_t run2 = mask & Rotate(mask, 1);
  const uint32_t run4 = run2 & Rotate(run2, 2);
  const uint32_t run8 = run4 & Rotate(run4, 4);
  return (run8 & Rotate(run8, arc - kLongRun)) != 0;
}

// FAST score of the pixel at p with the integer threshold t, 0 when it is not a corner: a circle
// pixel counts as brighter when I > I_p + t, i.e. I - I_p > t; for integer I and real T_a this
// equals I - I_p > floor(T_a). The score is the larger summed excess over the threshold of the
// sides that hold an arc (Rosten), plus one so that a corner exactly at the threshold still
// scores above empty pixels.
int PixelScore(const uint8_t* p, const Offsets& offsets, int t, int arc) {
  const int high = p[0] + t;
  const int low = p[0] - t;
  uint32_t bright = 0;
  uint32_t dark = 0;
  int bright_sum = 0;
  int dark_sum = 0;
  for (int i = 0; i < kCirclePixels; ++i) {
    const int v = p[offsets[i]];
    if (v > high) {
      bright |= 1u << i;
      bright_sum += v - high;
    } else if (v < low) {
      dark |= 1u << i;
      dark_sum += low - v;
    }
  }
  const bool is_bright = HasContiguousArc(bright, arc);
  const bool is_dark = HasContiguousArc(dark, arc);
  if (!is_bright && !is_dark) return 0;
  return 1 + std::max(is_bright ? bright_sum : 0, is_dark ? dark_sum : 0);
}

#if CV_SIMD128
constexpr int kLanes = cv::v_uint8x16::nlanes;
constexpr int kHalfLanes = kLanes / 2;
constexpr int kBitsPerByte = 8;
constexpr uint16_t kFullMask = 0xFFFF;

// The 16-bit circle masks of 8 pixels (one per lane), rotated by n positions.
inline cv::v_uint16x8 Rotate(const cv::v_uint16x8& mask, int n) {
  return (mask >> n) | (mask << (kCirclePixels - n));
}

// 0xFFFF in the lanes whose circle mask holds `arc` contiguous set bits: HasContiguousArc on
// 8 pixels at once.
inline cv::v_uint16x8 ArcLanes(const cv::v_uint16x8& mask, int arc) {
  const cv::v_uint16x8 run2 = mask & Rotate(mask, 1);
  const cv::v_uint16x8 run4 = run2 & Rotate(run2, 2);
  const cv::v_uint16x8 run8 = run4 & Rotate(run4, 4);
  return ~((run8 & Rotate(run8, arc - kLongRun)) == cv::v_setzero_u16());
}

// Interleaves the masks of circle pixels 0-7 (low) and 8-15 (high), one bit per circle pixel
// and one byte per image pixel, into the 16-bit circle masks of pixels 0-7 and 8-15.
inline void JoinMasks(const cv::v_uint8x16& low, const cv::v_uint8x16& high,
                      cv::v_uint16x8* first, cv::v_uint16x8* second) {
  cv::v_uint8x16 a;
  cv::v_uint8x16 b;
  cv::v_zip(low, high, a, b);
  *first = cv::v_reinterpret_as_u16(a);
  *second = cv::v_reinterpret_as_u16(b);
}

// Summed excess over the threshold of the circle pixels of p[0..15] on one side (bright: the
// saturating v - high; dark: low - v), in 16 bits (at most 16 x 255), pixels 0-7 and 8-15.
template <bool kBright>
inline void ExcessSums(const uint8_t* p, const Offsets& offsets, const cv::v_uint8x16& high,
                       const cv::v_uint8x16& low, cv::v_uint16x8* sum) {
  sum[0] = cv::v_setzero_u16();
  sum[1] = cv::v_setzero_u16();
  for (int k = 0; k < kCirclePixels; ++k) {
    const cv::v_uint8x16 v = cv::v_load(p + offsets[k]);
    const cv::v_uint8x16 excess = kBright ? v - high : low - v;  // Saturating.
    cv::v_uint16x8 lo;
    cv::v_uint16x8 hi;
    cv::v_expand(excess, lo, hi);
    sum[0] += lo;
    sum[1] += hi;
  }
}

// PixelScore of the 16 pixels p[0..15] into out[0..15]. 8-bit saturating arithmetic is exact
// here: the saturating difference v - (I_p + t) is the excess of a brighter circle pixel and 0
// for every other one, also when I_p + t saturates (no pixel exceeds 255); likewise
// (I_p - t) - v for the darker ones. A circle pixel is brighter when its excess is non-zero.
// The arcs are found first; the excess sums, which cost more, only for a side on which some
// of the 16 pixels is a corner (most blocks hold no corner of one side, many of either).
void BlockScores(const uint8_t* p, const Offsets& offsets, const cv::v_uint8x16& threshold,
                 int arc, uint16_t* out) {
  const cv::v_uint8x16 center = cv::v_load(p);
  const cv::v_uint8x16 high = center + threshold;  // Saturating.
  const cv::v_uint8x16 low = center - threshold;   // Saturating.
  const cv::v_uint8x16 zero = cv::v_setzero_u8();
  // Bit k % 8 of byte j: circle pixel k of image pixel j is NOT brighter (darker); k < 8 in
  // the first vector of each pair, k >= 8 in the second.
  cv::v_uint8x16 not_bright[2] = {zero, zero};
  cv::v_uint8x16 not_dark[2] = {zero, zero};
  for (int k = 0; k < kCirclePixels; ++k) {
    const cv::v_uint8x16 v = cv::v_load(p + offsets[k]);
    const cv::v_uint8x16 bit = cv::v_setall_u8(static_cast<uint8_t>(1u << (k % kBitsPerByte)));
    not_bright[k / kBitsPerByte] |= ((v - high) == zero) & bit;
    not_dark[k / kBitsPerByte] |= ((low - v) == zero) & bit;
  }
  cv::v_uint16x8 bright_mask[2];
  cv::v_uint16x8 dark_mask[2];
  JoinMasks(not_bright[0], not_bright[1], &bright_mask[0], &bright_mask[1]);
  JoinMasks(not_dark[0], not_dark[1], &dark_mask[0], &dark_mask[1]);
  const cv::v_uint16x8 full = cv::v_setall_u16(kFullMask);
  cv::v_uint16x8 is_bright[2];
  cv::v_uint16x8 is_dark[2];
  for (int h = 0; h < 2; ++h) {
    is_bright[h] = ArcLanes(bright_mask[h] ^ full, arc);
    is_dark[h] = ArcLanes(dark_mask[h] ^ full, arc);
  }
  const bool any_bright = cv::v_check_any(is_bright[0] | is_bright[1]);
  const bool any_dark = cv::v_check_any(is_dark[0] | is_dark[1]);
  cv::v_uint16x8 bright_sum[2] = {cv::v_setzero_u16(), cv::v_setzero_u16()};
  cv::v_uint16x8 dark_sum[2] = {cv::v_setzero_u16(), cv::v_setzero_u16()};
  if (any_bright) ExcessSums<true>(p, offsets, high, low, bright_sum);
  if (any_dark) ExcessSums<false>(p, offsets, high, low, dark_sum);
  const cv::v_uint16x8 one = cv::v_setall_u16(1);
  for (int h = 0; h < 2; ++h) {
    const cv::v_uint16x8 best =
        cv::v_max(bright_sum[h] & is_bright[h], dark_sum[h] & is_dark[h]);
    cv::v_store(out + h * kHalfLanes, (best + one) & (is_bright[h] | is_dark[h]));
  }
}
#endif

// PixelScore of the `width` pixels row[0 .. width - 1] into out[], one pixel at a time.
void ScalarRowScores(const uint8_t* row, const int* offsets, int width, int /*readable*/, int t,
                     int arc, uint16_t* out) {
  Offsets circle;
  std::copy(offsets, offsets + kCirclePixels, circle.begin());
  for (int i = 0; i < width; ++i) {
    out[i] = static_cast<uint16_t>(PixelScore(row + i, circle, t, arc));
  }
}

#if CV_SIMD128
// The same in blocks of 16 pixels (OpenCV's universal intrinsics).
void Simd128RowScores(const uint8_t* row, const int* offsets, int width, int readable, int t,
                      int arc, uint16_t* out) {
  if (width < kLanes) {
    ScalarRowScores(row, offsets, width, readable, t, arc, out);
    return;
  }
  Offsets circle;
  std::copy(offsets, offsets + kCirclePixels, circle.begin());
  const cv::v_uint8x16 threshold = cv::v_setall_u8(static_cast<uint8_t>(std::min(t, kMaxGray)));
  for (int i = 0; i < width; i += kLanes) {
    // The last block overlaps the previous one instead of leaving a scalar tail.
    const int start = std::min(i, width - kLanes);
    BlockScores(row + start, circle, threshold, arc, out + start);
  }
}
#endif

#if defined(__x86_64__) && defined(__GNUC__)
// BlockScores on 32 pixels with AVX2, chosen at run time: the same steps on 256-bit registers.
// The byte-to-16-bit unpacking works within each 128-bit half, so the 16-bit lanes of the
// first register hold pixels 0-7 and 16-23, of the second 8-15 and 24-31, until the store.
constexpr int kWideLanes = 32;

__attribute__((target("avx2"))) inline __m256i RotateWide(__m256i mask, int n) {
  return _mm256_or_si256(_mm256_srl_epi16(mask, _mm_cvtsi32_si128(n)),
                         _mm256_sll_epi16(mask, _mm_cvtsi32_si128(kCirclePixels - n)));
}

__attribute__((target("avx2"))) inline __m256i ArcLanesWide(__m256i mask, int arc) {
  const __m256i run2 = _mm256_and_si256(mask, RotateWide(mask, 1));
  const __m256i run4 = _mm256_and_si256(run2, RotateWide(run2, 2));
  const __m256i run8 = _mm256_and_si256(run4, RotateWide(run4, 4));
  const __m256i arcs = _mm256_and_si256(run8, RotateWide(run8, arc - kLongRun));
  return _mm256_xor_si256(_mm256_cmpeq_epi16(arcs, _mm256_setzero_si256()),
                          _mm256_set1_epi16(-1));
}

template <bool kBright>
__attribute__((target("avx2"))) inline void ExcessSumsWide(const uint8_t* p, const int* offsets,
                                                          __m256i high, __m256i low,
                                                          __m256i* sum) {
  const __m256i zero = _mm256_setzero_si256();
  sum[0] = zero;
  sum[1] = zero;
  for (int k = 0; k < kCirclePixels; ++k) {
    const __m256i v = _mm256_loadu_si256(reinterpret_cast<const __m256i*>(p + offsets[k]));
    const __m256i excess = kBright ? _mm256_subs_epu8(v, high) : _mm256_subs_epu8(low, v);
    sum[0] = _mm256_add_epi16(sum[0], _mm256_unpacklo_epi8(excess, zero));
    sum[1] = _mm256_add_epi16(sum[1], _mm256_unpackhi_epi8(excess, zero));
  }
}

__attribute__((target("avx2"))) void BlockScoresWide(const uint8_t* p, const int* offsets,
                                                     __m256i threshold, int arc, uint16_t* out) {
  const __m256i center = _mm256_loadu_si256(reinterpret_cast<const __m256i*>(p));
  const __m256i high = _mm256_adds_epu8(center, threshold);
  const __m256i low = _mm256_subs_epu8(center, threshold);
  const __m256i zero = _mm256_setzero_si256();
  __m256i not_bright[2] = {zero, zero};
  __m256i not_dark[2] = {zero, zero};
  for (int k = 0; k < kCirclePixels; ++k) {
    const __m256i v = _mm256_loadu_si256(reinterpret_cast<const __m256i*>(p + offsets[k]));
    const __m256i bit = _mm256_set1_epi8(static_cast<char>(1u << (k % kBitsPerByte)));
    __m256i& b = not_bright[k / kBitsPerByte];
    __m256i& d = not_dark[k / kBitsPerByte];
    b = _mm256_or_si256(b,
                        _mm256_and_si256(_mm256_cmpeq_epi8(_mm256_subs_epu8(v, high), zero), bit));
    d = _mm256_or_si256(d,
                        _mm256_and_si256(_mm256_cmpeq_epi8(_mm256_subs_epu8(low, v), zero), bit));
  }
  const __m256i full = _mm256_set1_epi16(-1);
  const __m256i bright_mask[2] = {
      _mm256_xor_si256(_mm256_unpacklo_epi8(not_bright[0], not_bright[1]), full),
      _mm256_xor_si256(_mm256_unpackhi_epi8(not_bright[0], not_bright[1]), full)};
  const __m256i dark_mask[2] = {
      _mm256_xor_si256(_mm256_unpacklo_epi8(not_dark[0], not_dark[1]), full),
      _mm256_xor_si256(_mm256_unpackhi_epi8(not_dark[0], not_dark[1]), full)};
  const __m256i is_bright[2] = {ArcLanesWide(bright_mask[0], arc),
                                ArcLanesWide(bright_mask[1], arc)};
  const __m256i is_dark[2] = {ArcLanesWide(dark_mask[0], arc), ArcLanesWide(dark_mask[1], arc)};
  const __m256i any_bright = _mm256_or_si256(is_bright[0], is_bright[1]);
  const __m256i any_dark = _mm256_or_si256(is_dark[0], is_dark[1]);
  __m256i bright_sum[2] = {zero, zero};
  __m256i dark_sum[2] = {zero, zero};
  if (!_mm256_testz_si256(any_bright, any_bright)) {
    ExcessSumsWide<true>(p, offsets, high, low, bright_sum);
  }
  if (!_mm256_testz_si256(any_dark, any_dark)) {
    ExcessSumsWide<false>(p, offsets, high, low, dark_sum);
  }
  const __m256i one = _mm256_set1_epi16(1);
  __m256i scores[2];
  for (int h = 0; h < 2; ++h) {
    const __m256i best = _mm256_max_epu16(_mm256_and_si256(bright_sum[h], is_bright[h]),
                                          _mm256_and_si256(dark_sum[h], is_dark[h]));
    scores[h] = _mm256_and_si256(_mm256_add_epi16(best, one),
                                 _mm256_or_si256(is_bright[h], is_dark[h]));
  }
  _mm256_storeu_si256(reinterpret_cast<__m256i*>(out),
                      _mm256_permute2x128_si256(scores[0], scores[1], 0x20));
  _mm256_storeu_si256(reinterpret_cast<__m256i*>(out + kWideLanes / 2),
                      _mm256_permute2x128_si256(scores[0], scores[1], 0x31));
}

// Blocks of 32: a row shorter than a block (a 30-pixel cell) is scored as a whole block when
// the image holds `readable` >= 32 pixels from its start, and the extra scores are dropped.
__attribute__((target("avx2"))) void Avx2RowScores(const uint8_t* row, const int* offsets,
                                                   int width, int readable, int t, int arc,
                                                   uint16_t* out) {
  if (readable < kWideLanes) {
#if CV_SIMD128
    Simd128RowScores(row, offsets, width, readable, t, arc, out);
#else
    ScalarRowScores(row, offsets, width, readable, t, arc, out);
#endif
    return;
  }
  const __m256i threshold = _mm256_set1_epi8(static_cast<char>(std::min(t, kMaxGray)));
  for (int i = 0; i < width; i += kWideLanes) {
    const int start = std::min(i, readable - kWideLanes);
    if (start + kWideLanes <= width) {
      BlockScoresWide(row + start, offsets, threshold, arc, out + start);
    } else {
      uint16_t block[kWideLanes];
      BlockScoresWide(row + start, offsets, threshold, arc, block);
      std::copy(block, block + (width - start), out + start);
    }
  }
}
// AVX-512 (BW): the 32 pixels of a block as 16-bit lanes of one register, widened on load, so
// that the thresholds, the circle masks, the arc test and the excess sums all run on one
// register instead of four, and whether a circle pixel is brighter (darker) is a mask register
// that sets its bit of the circle mask in one masked add. Sums stay exact in 16 bits (at most
// 16 x 255); c + t is not clamped to 255 as in the 8-bit kernels, which changes no answer: no
// pixel exceeds 255, and a pixel's excess over a threshold above it is 0 either way. Loads and
// the store are masked to the block's `width` pixels, so no pixel past them is read.
constexpr int kWordLanes = 32;

__attribute__((target("avx512f,avx512bw"))) inline __m512i RotateWords(__m512i mask, int n) {
  return _mm512_or_si512(_mm512_srl_epi16(mask, _mm_cvtsi32_si128(n)),
                         _mm512_sll_epi16(mask, _mm_cvtsi32_si128(kCirclePixels - n)));
}

// Lanes whose circle mask holds `arc` contiguous set bits (ArcLanes on 32 pixels).
__attribute__((target("avx512f,avx512bw"))) inline __mmask32 ArcWords(__m512i mask, int arc) {
  const __m512i run2 = _mm512_and_si512(mask, RotateWords(mask, 1));
  const __m512i run4 = _mm512_and_si512(run2, RotateWords(run2, 2));
  const __m512i run8 = _mm512_and_si512(run4, RotateWords(run4, 4));
  const __m512i arcs = _mm512_and_si512(run8, RotateWords(run8, arc - kLongRun));
  return _mm512_test_epi16_mask(arcs, arcs);
}

__attribute__((target("avx512f,avx512bw,avx512vl"))) inline __m512i LoadWords(const uint8_t* p,
                                                                   __mmask32 lanes) {
  return _mm512_cvtepu8_epi16(_mm256_maskz_loadu_epi8(lanes, p));
}

__attribute__((target("avx512f,avx512bw,avx512vl"))) void BlockScoresWords(
    const uint8_t* p, const int* offsets, __m512i threshold, int arc, __mmask32 lanes,
    uint16_t* out) {
  const __m512i center = LoadWords(p, lanes);
  const __m512i high = _mm512_add_epi16(center, threshold);
  const __m512i low = _mm512_subs_epu16(center, threshold);
  __m512i bright = _mm512_setzero_si512();
  __m512i dark = _mm512_setzero_si512();
  for (int k = 0; k < kCirclePixels; ++k) {
    const __m512i v = LoadWords(p + offsets[k], lanes);
    const __m512i bit = _mm512_set1_epi16(static_cast<int16_t>(1u << k));
    bright = _mm512_mask_add_epi16(bright, _mm512_cmpgt_epu16_mask(v, high), bright, bit);
    dark = _mm512_mask_add_epi16(dark, _mm512_cmplt_epu16_mask(v, low), dark, bit);
  }
  const __mmask32 is_bright = ArcWords(bright, arc);
  const __mmask32 is_dark = ArcWords(dark, arc);
  __m512i bright_sum = _mm512_setzero_si512();
  __m512i dark_sum = _mm512_setzero_si512();
  if (is_bright != 0 || is_dark != 0) {
    for (int k = 0; k < kCirclePixels; ++k) {
      const __m512i v = LoadWords(p + offsets[k], lanes);
      bright_sum = _mm512_add_epi16(bright_sum, _mm512_subs_epu16(v, high));
      dark_sum = _mm512_add_epi16(dark_sum, _mm512_subs_epu16(low, v));
    }
  }
  const __m512i best = _mm512_max_epu16(_mm512_maskz_mov_epi16(is_bright, bright_sum),
                                        _mm512_maskz_mov_epi16(is_dark, dark_sum));
  const __m512i scores =
      _mm512_maskz_add_epi16(is_bright | is_dark, best, _mm512_set1_epi16(1));
  _mm512_mask_storeu_epi16(out, lanes, scores);
}

__attribute__((target("avx512f,avx512bw,avx512vl"))) void Avx512RowScores(
    const uint8_t* row, const int* offsets, int width, int /*readable*/, int t, int arc,
    uint16_t* out) {
  const __m512i threshold = _mm512_set1_epi16(static_cast<int16_t>(std::min(t, kMaxGray)));
  for (int i = 0; i < width; i += kWordLanes) {
    const int valid = std::min(kWordLanes, width - i);
    const __mmask32 lanes =
        valid == kWordLanes ? ~__mmask32{0} : (__mmask32{1} << valid) - 1;
    BlockScoresWords(row + i, offsets, threshold, arc, lanes, out + i);
  }
}
#endif

std::vector<internal::RowScoreKernel> DetectRowScoreKernels() {
  std::vector<internal::RowScoreKernel> kernels;
#if defined(__x86_64__) && defined(__GNUC__)
  __builtin_cpu_init();
  if (__builtin_cpu_supports("avx512f") && __builtin_cpu_supports("avx512bw") &&
      __builtin_cpu_supports("avx512vl")) {
    kernels.push_back({"avx512", Avx512RowScores});
  }
  if (__builtin_cpu_supports("avx2")) kernels.push_back({"avx2", Avx2RowScores});
#endif
#if CV_SIMD128
  kernels.push_back({"simd128", Simd128RowScores});
#endif
  kernels.push_back({"scalar", ScalarRowScores});
  return kernels;
}

internal::RowScoresFn RowScores() {
  static const internal::RowScoresFn chosen = internal::RowScoreKernels().front().row_scores;
  return chosen;
}

int IntegerThreshold(double threshold) { return static_cast<int>(std::floor(threshold)); }

// True when the score row[i] beats its 8 neighbours in rows up[], row[] and down[]. A pixel
// must exceed its neighbours earlier in raster order strictly and equal or exceed the later
// ones, so that exactly one pixel of a plateau survives.
ABSL_ATTRIBUTE_ALWAYS_INLINE inline bool BeatsNeighbours(const uint16_t* up, const uint16_t* row,
                                                         const uint16_t* down, int i) {
  const uint16_t s = row[i];
  // Bitwise, not short-circuit: all eight compares always run, so a candidate costs no
  // mispredicted branch (which way the first compare goes is a coin toss among clustered
  // corners); the answer is the same.
  return (s > up[i - 1]) & (s > up[i]) & (s > up[i + 1]) & (s > row[i - 1]) &
         (s >= row[i + 1]) & (s >= down[i - 1]) & (s >= down[i]) & (s >= down[i + 1]);
}

// BeatsNeighbours at (x, y) of the score map.
ABSL_ATTRIBUTE_ALWAYS_INLINE inline bool IsLocalMaximum(const cv::Mat1w& scores, int x, int y) {
  return BeatsNeighbours(scores.ptr<uint16_t>(y - 1), scores.ptr<uint16_t>(y),
                         scores.ptr<uint16_t>(y + 1), x);
}

}  // namespace

namespace internal {
const std::vector<RowScoreKernel>& RowScoreKernels() {
  static const std::vector<RowScoreKernel>* const kernels =
      new std::vector<RowScoreKernel>(DetectRowScoreKernels());
  return *kernels;
}

}  // namespace internal

absl::Status AdaptiveFastOptions::Validate() const {
  if (cell_size < 2 * kCircleRadius + 1) {
    return absl::InvalidArgumentError(
        absl::StrCat("fast.cell_size must be >= 7 pixels, got ", cell_size));
  }
  if (arc_length < 9 || arc_length > kCirclePixels) {
    return absl::InvalidArgumentError(
        absl::StrCat("fast.arc_length must be in [9, 16], got ", arc_length));
  }
  if (max_halvings < 0 || max_halvings > 16) {
    return absl::InvalidArgumentError(
        absl::StrCat("fast.max_halvings must be in [0, 16], got ", max_halvings));
  }
  if (!(min_threshold >= 0.0 && min_threshold < 255.0)) {
    return absl::InvalidArgumentError(
        absl::StrCat("fast.min_threshold must be in [0, 255), got ", min_threshold));
  }
  if (!(min_mean > 0.0)) {
    return absl::InvalidArgumentError(absl::StrCat("fast.min_mean must be > 0, got ", min_mean));
  }
  if (max_corners_per_cell < 1) {
    return absl::InvalidArgumentError(
        absl::StrCat("fast.max_corners_per_cell must be >= 1, got ", max_corners_per_cell));
  }
  if (orientation_radius < kCircleRadius) {
    return absl::InvalidArgumentError(
        absl::StrCat("fast.orientation_radius must be >= 3, got ", orientation_radius));
  }
  if (harris_block < 3 || harris_block % 2 == 0) {
    return absl::InvalidArgumentError(
        absl::StrCat("fast.harris_block must be odd and >= 3, got ", harris_block));
  }
  const int needed = std::max({orientation_radius, harris_block / 2 + 1, kCircleRadius}) + 1;
  if (border_px < needed) {
    return absl::InvalidArgumentError(
        absl::StrCat("fast.border_px must be >= ", needed,
                     " to fit the orientation and Harris windows, got ", border_px));
  }
  return absl::OkStatus();
}

std::vector<cv::Rect> GridCells(const cv::Rect& region, int cell_size) {
  std::vector<cv::Rect> cells;
  if (region.width <= 0 || region.height <= 0 || cell_size <= 0) return cells;
  const int columns = std::max(1, region.width / cell_size);
  const int rows = std::max(1, region.height / cell_size);
  cells.reserve(static_cast<size_t>(columns) * rows);
  for (int r = 0; r < rows; ++r) {
    const int y0 = region.y + r * cell_size;
    const int y1 = (r == rows - 1) ? region.y + region.height : y0 + cell_size;
    for (int c = 0; c < columns; ++c) {
      const int x0 = region.x + c * cell_size;
      const int x1 = (c == columns - 1) ? region.x + region.width : x0 + cell_size;
      cells.emplace_back(x0, y0, x1 - x0, y1 - y0);
    }
  }
  return cells;
}

namespace {

// Exact sums of the gray values and of their squares over `cell`, added to *sum, *squares.
void AddCellSums(const cv::Mat& image, const cv::Rect& cell, int64_t* sum, int64_t* squares) {
  // Pixels from the cell's left edge to the image's right edge, which the last block may read.
  [[maybe_unused]] const int readable = image.cols - cell.x;
  int x_vector = 0;  // Pixels of each row the vector loop covers.
#if CV_SIMD128
  // A block adds at most 16 x 255^2 to the squares: 4096 blocks stay below 2^32, which the sum
  // of the lanes (read as unsigned) holds, so the lanes are emptied into the totals by then.
  constexpr int kMaxBlocks = 4096;
  const int full_blocks = cell.width / kLanes;
  const bool masked_tail = cell.width % kLanes != 0 && full_blocks * kLanes + kLanes <= readable;
  const int blocks_per_row = full_blocks + (masked_tail ? 1 : 0);
  x_vector = masked_tail ? cell.width : full_blocks * kLanes;
  static const uint8_t kLaneIndex[kLanes] = {0, 1, 2, 3, 4, 5, 6, 7,
                                             8, 9, 10, 11, 12, 13, 14, 15};
  // The tail as one block with the pixels past the cell zeroed.
  const cv::v_uint8x16 keep = cv::v_load(kLaneIndex) <
                              cv::v_setall_u8(static_cast<uint8_t>(cell.width % kLanes));
  cv::v_uint32x4 sums = cv::v_setzero_u32();
  cv::v_int32x4 products = cv::v_setzero_s32();
  int blocks = 0;
  const auto flush = [&]() {
    *sum += cv::v_reduce_sum(sums);
    *squares += static_cast<uint32_t>(cv::v_reduce_sum(products));
    sums = cv::v_setzero_u32();
    products = cv::v_setzero_s32();
    blocks = 0;
  };
  const auto add_block = [&](const cv::v_uint8x16& pixels) {
    cv::v_uint16x8 low;
    cv::v_uint16x8 high;
    cv::v_expand(pixels, low, high);
    sums += cv::v_dotprod_expand(pixels, cv::v_setall_u8(1));
    products += cv::v_dotprod(cv::v_reinterpret_as_s16(low), cv::v_reinterpret_as_s16(low)) +
                cv::v_dotprod(cv::v_reinterpret_as_s16(high), cv::v_reinterpret_as_s16(high));
  };
  for (int y = cell.y; y < cell.y + cell.height; ++y) {
    if (blocks + blocks_per_row > kMaxBlocks) flush();
    const uint8_t* row = image.ptr<uint8_t>(y) + cell.x;
    for (int b = 0; b < full_blocks; ++b) add_block(cv::v_load(row + b * kLanes));
    if (masked_tail) add_block(cv::v_load(row + full_blocks * kLanes) & keep);
    blocks += blocks_per_row;
  }
  flush();
#endif
  for (int y = cell.y; y < cell.y + cell.height; ++y) {
    const uint8_t* row = image.ptr<uint8_t>(y) + cell.x;
    for (int x = x_vector; x < cell.width; ++x) {
      *sum += row[x];
      *squares += static_cast<uint32_t>(row[x]) * row[x];
    }
  }
}

// Local-maximum listing (internal::LocalMaximaFn).

// Without wide vectors, the 8 comparisons cost more than most pixels need: the corners (a few
// percent of the pixels) are listed first, then tested. Both loops are branch-free (whether a
// pixel is a corner or survives is too irregular for a branch to predict): every position is
// written and the count moves past the listed ones only. points[] holds the corners' offsets
// in between.
int ScalarLocalMaxima(const uint16_t* up, const uint16_t* row, const uint16_t* down, int width,
                      int x0, int y, cv::Point* points, uint16_t* scores) {
  int corners = 0;
  for (int i = 0; i < width; ++i) {
    points[corners].x = i;
    corners += row[i] != 0;
  }
  int n = 0;
  for (int c = 0; c < corners; ++c) {
    const int i = points[c].x;
    points[n] = cv::Point(x0 + i, y);
    scores[n] = row[i];
    n += BeatsNeighbours(up, row, down, i);
  }
  return n;
}

#if defined(__x86_64__) && defined(__GNUC__)
// AVX-512: the 8 comparisons of 32 pixels at once, on masked loads of the three rows; the few
// local maxima are then listed from the mask.
__attribute__((target("avx512f,avx512bw"))) inline __m512i LoadScores(const uint16_t* p,
                                                                    __mmask32 lanes) {
  return _mm512_maskz_loadu_epi16(lanes, p);
}

__attribute__((target("avx512f,avx512bw"))) int Avx512LocalMaxima(
    const uint16_t* up, const uint16_t* row, const uint16_t* down, int width, int x0, int y,
    cv::Point* points, uint16_t* scores) {
  constexpr int kBlock = 32;
  int n = 0;
  for (int i = 0; i < width; i += kBlock) {
    const int valid = std::min(kBlock, width - i);
    const __mmask32 lanes = valid == kBlock ? ~__mmask32{0} : (__mmask32{1} << valid) - 1;
    const uint16_t* u = up + i;
    const uint16_t* r = row + i;
    const uint16_t* d = down + i;
    const __m512i s = LoadScores(r, lanes);
    uint32_t maxima = _mm512_mask_cmpgt_epu16_mask(lanes, s, LoadScores(u - 1, lanes)) &
                      _mm512_cmpgt_epu16_mask(s, LoadScores(u, lanes)) &
                      _mm512_cmpgt_epu16_mask(s, LoadScores(u + 1, lanes)) &
                      _mm512_cmpgt_epu16_mask(s, LoadScores(r - 1, lanes)) &
                      _mm512_cmpge_epu16_mask(s, LoadScores(r + 1, lanes)) &
                      _mm512_cmpge_epu16_mask(s, LoadScores(d - 1, lanes)) &
                      _mm512_cmpge_epu16_mask(s, LoadScores(d, lanes)) &
                      _mm512_cmpge_epu16_mask(s, LoadScores(d + 1, lanes));
    while (maxima != 0) {
      const int j = i + __builtin_ctz(maxima);
      points[n] = cv::Point(x0 + j, y);
      scores[n] = row[j];
      ++n;
      maxima &= maxima - 1;
    }
  }
  return n;
}
// AVX2: the same on 16 pixels at once. Scores stay below 2^15 (at most 1 + 16 x 255), so the
// signed 16-bit comparisons order them as unsigned ones; s >= a is "not a > s". A row is
// covered by blocks of 16, the last one ending at the row's end (its pixels already covered
// are masked off), so that nothing past the row's neighbour column is read; a row shorter
// than a block goes to the scalar kernel.
constexpr int kAvx2ScoreLanes = 16;

__attribute__((target("avx2"))) inline __m256i LoadScores16(const uint16_t* p) {
  return _mm256_loadu_si256(reinterpret_cast<const __m256i*>(p));
}

__attribute__((target("avx2,bmi2"))) int Avx2LocalMaxima(const uint16_t* up, const uint16_t* row,
                                                          const uint16_t* down, int width, int x0,
                                                          int y, cv::Point* points,
                                                          uint16_t* scores) {
  if (width < kAvx2ScoreLanes) {
    return ScalarLocalMaxima(up, row, down, width, x0, y, points, scores);
  }
  constexpr uint32_t kEvenBits = 0x55555555u;  // One bit of each 16-bit lane's two.
  int n = 0;
  for (int i = 0; i < width; i += kAvx2ScoreLanes) {
    const int start = std::min(i, width - kAvx2ScoreLanes);
    const uint16_t* u = up + start;
    const uint16_t* r = row + start;
    const uint16_t* d = down + start;
    const __m256i s = LoadScores16(r);
    const __m256i above = _mm256_and_si256(
        _mm256_and_si256(_mm256_cmpgt_epi16(s, LoadScores16(u - 1)),
                         _mm256_cmpgt_epi16(s, LoadScores16(u))),
        _mm256_and_si256(_mm256_cmpgt_epi16(s, LoadScores16(u + 1)),
                         _mm256_cmpgt_epi16(s, LoadScores16(r - 1))));
    const __m256i beaten = _mm256_or_si256(
        _mm256_or_si256(_mm256_cmpgt_epi16(LoadScores16(r + 1), s),
                        _mm256_cmpgt_epi16(LoadScores16(d - 1), s)),
        _mm256_or_si256(_mm256_cmpgt_epi16(LoadScores16(d), s),
                        _mm256_cmpgt_epi16(LoadScores16(d + 1), s)));
    uint32_t maxima = _pext_u32(
        static_cast<uint32_t>(_mm256_movemask_epi8(_mm256_andnot_si256(beaten, above))),
        kEvenBits);
    maxima &= ~0u << (i - start);  // Pixels the previous block covered.
    while (maxima != 0) {
      const int j = start + __builtin_ctz(maxima);
      points[n] = cv::Point(x0 + j, y);
      scores[n] = row[j];
      ++n;
      maxima &= maxima - 1;
    }
  }
  return n;
}
#endif

std::vector<internal::LocalMaximaKernel> DetectLocalMaximaKernels() {
  std::vector<internal::LocalMaximaKernel> kernels;
#if defined(__x86_64__) && defined(__GNUC__)
  __builtin_cpu_init();
  if (__builtin_cpu_supports("avx512f") && __builtin_cpu_supports("avx512bw")) {
    kernels.push_back({"avx512", Avx512LocalMaxima});
  }
  if (__builtin_cpu_supports("avx2") && __builtin_cpu_supports("bmi2")) {
    kernels.push_back({"avx2", Avx2LocalMaxima});
  }
#endif
  kernels.push_back({"scalar", ScalarLocalMaxima});
  return kernels;
}

}  // namespace

namespace internal {
const std::vector<LocalMaximaKernel>& LocalMaximaKernels() {
  static const std::vector<LocalMaximaKernel>* const kernels =
      new std::vector<LocalMaximaKernel>(DetectLocalMaximaKernels());
  return *kernels;
}
}  // namespace internal

double AdaptiveThreshold(const cv::Mat& image, const cv::Rect& cell, double min_mean) {
  if (cell.area() <= 0) return 0.0;
  // Exact integer sums of the gray values and of their squares, then the population variance
  // (1/n, as eq. 3) in the same floating-point steps as cv::meanStdDev, which this replaces:
  // bit for bit the same T_a (tests/adaptive_fast_test.cc) without its per-call set-up, which
  // dominated on 30 x 30 cells.
  int64_t sum = 0;
  int64_t squares = 0;
  AddCellSums(image, cell, &sum, &squares);
  const double scale = 1.0 / cell.area();
  const double mean = static_cast<double>(sum) * scale;
  const double deviation =
      std::sqrt(std::max(static_cast<double>(squares) * scale - mean * mean, 0.0));
  return deviation * deviation / std::max(mean, min_mean);
}

bool SegmentTest(const cv::Mat& image, int x, int y, double threshold, int arc_length,
                 float* score) {
  const int s = PixelScore(image.ptr<uint8_t>(y) + x, CircleOffsets(image.step[0]),
                           IntegerThreshold(threshold), arc_length);
  if (s > 0 && score != nullptr) *score = static_cast<float>(s);
  return s > 0;
}

namespace {

// Sums over the window of the products of the Sobel gradients (in units of 1/8 gray level per
// pixel: the kernel's integer sums), exact integers.
struct StructureSums {
  int64_t xx = 0;
  int64_t yy = 0;
  int64_t xy = 0;
};

StructureSums ScalarStructureSums(const cv::Mat& image, int x, int y, int block) {
  const int half = block / 2;
  const size_t step = image.step[0];
  StructureSums s;
  for (int v = -half; v <= half; ++v) {
    const uint8_t* row = image.ptr<uint8_t>(y + v) + x;
    for (int u = -half; u <= half; ++u) {
      const uint8_t* p = row + u;
      const uint8_t* above = p - step;
      const uint8_t* below = p + step;
      const int gx = (above[1] + 2 * p[1] + below[1]) - (above[-1] + 2 * p[-1] + below[-1]);
      const int gy = (below[-1] + 2 * below[0] + below[1]) - (above[-1] + 2 * above[0] + above[1]);
      s.xx += gx * gx;
      s.yy += gy * gy;
      s.xy += gx * gy;
    }
  }
  return s;
}

#if CV_SIMD128
// The 7 x 7 window (the default) in 8-lane rows of 16-bit gradients, lane 7 masked off. Reads
// x - 4 .. x + 5 on rows y - 4 .. y + 4: inside the detector's border (half the window + 2).
constexpr int kVectorBlock = 7;

StructureSums VectorStructureSums(const cv::Mat& image, int x, int y) {
  constexpr int kHalf = kVectorBlock / 2;
  const size_t step = image.step[0];
  static const int16_t kLaneMask[8] = {-1, -1, -1, -1, -1, -1, -1, 0};
  const cv::v_int16x8 mask = cv::v_load(kLaneMask);
  auto load = [](const uint8_t* p) { return cv::v_reinterpret_as_s16(cv::v_load_expand(p)); };
  cv::v_int32x4 xx = cv::v_setzero_s32();
  cv::v_int32x4 yy = cv::v_setzero_s32();
  cv::v_int32x4 xy = cv::v_setzero_s32();
  for (int v = -kHalf; v <= kHalf; ++v) {
    // Lane i is the pixel u = i - kHalf of row v.
    const uint8_t* p = image.ptr<uint8_t>(y + v) + x - kHalf;
    const uint8_t* above = p - step;
    const uint8_t* below = p + step;
    const cv::v_int16x8 right = load(above + 1) + load(p + 1) + load(p + 1) + load(below + 1);
    const cv::v_int16x8 left = load(above - 1) + load(p - 1) + load(p - 1) + load(below - 1);
    const cv::v_int16x8 down = load(below - 1) + load(below) + load(below) + load(below + 1);
    const cv::v_int16x8 up = load(above - 1) + load(above) + load(above) + load(above + 1);
    const cv::v_int16x8 gx = (right - left) & mask;
    const cv::v_int16x8 gy = (down - up) & mask;
    xx += cv::v_dotprod(gx, gx);
    yy += cv::v_dotprod(gy, gy);
    xy += cv::v_dotprod(gx, gy);
  }
  return StructureSums{cv::v_reduce_sum(xx), cv::v_reduce_sum(yy), cv::v_reduce_sum(xy)};
}
#endif

}  // namespace

float HarrisResponse(const cv::Mat& image, int x, int y, int block, double k) {
#if CV_SIMD128
  const StructureSums s = block == kVectorBlock ? VectorStructureSums(image, x, y)
                                                : ScalarStructureSums(image, x, y, block);
#else
  const StructureSums s = ScalarStructureSums(image, x, y, block);
#endif
  // Gray levels per pixel: the Sobel sums / 8, so the products / 64.
  constexpr float kProductNorm = kSobelNorm * kSobelNorm;
  const float sxx = static_cast<float>(s.xx) * kProductNorm;
  const float syy = static_cast<float>(s.yy) * kProductNorm;
  const float sxy = static_cast<float>(s.xy) * kProductNorm;
  const float trace = sxx + syy;
  return sxx * syy - sxy * sxy - static_cast<float>(k) * trace * trace;
}

namespace {

// The candidate corners of a detection: positions in the score map's coordinates and scores,
// cell by cell (those of cells[k] at begin[k] .. begin[k + 1]), of the corners that beat their
// 8 neighbours when their cell was scored. A corner that does not then never does: the cells
// scored before it are final and those after it still hold zeros, which scoring can only
// raise. [0, count) are in use, the rest is room the lists are written into.
struct Candidates {
  std::vector<cv::Point> points;
  std::vector<uint16_t> scores;
  size_t count = 0;
  std::vector<size_t> begin;
};

// Scores `cell` into the map (`padded` is the map's rectangle in the image), halving its
// threshold until it holds per_cell_target local maxima (eq. 3); appends them to the
// candidates and returns how many halvings it took.
int ScoreCell(const cv::Mat& image, const cv::Rect& cell, const cv::Rect& padded,
              const Offsets& offsets, int per_cell_target, const AdaptiveFastOptions& options,
              cv::Mat1w* scores, Candidates* candidates) {
  const internal::RowScoresFn row_scores_of = RowScores();
  static const internal::LocalMaximaFn local_maxima =
      internal::LocalMaximaKernels().front().local_maxima;
  const size_t cell_begin = candidates->count;
  candidates->begin.push_back(cell_begin);
  // Room for every pixel of the cell, grown geometrically (each growth zeroes what it adds).
  const size_t room = cell_begin + static_cast<size_t>(cell.area());
  if (candidates->points.size() < room) {
    const size_t grown = std::max(room, 2 * candidates->points.size());
    candidates->points.resize(grown);
    candidates->scores.resize(grown);
  }
  const int x0 = cell.x - padded.x;
  double threshold =
      std::max(options.min_threshold, AdaptiveThreshold(image, cell, options.min_mean));
  for (int attempt = 0;; ++attempt) {
    const int t = IntegerThreshold(threshold);
    // The kernel writes the cell's whole row of the map: a second attempt leaves nothing of
    // the first.
    for (int y = cell.y; y < cell.y + cell.height; ++y) {
      row_scores_of(image.ptr<uint8_t>(y) + cell.x, offsets.data(), cell.width,
                    image.cols - kCircleRadius - cell.x, t, options.arc_length,
                    scores->ptr<uint16_t>(y - padded.y) + x0);
    }
    size_t& count = candidates->count;
    count = cell_begin;
    for (int y = cell.y - padded.y; y < cell.y + cell.height - padded.y; ++y) {
      count += local_maxima(scores->ptr<uint16_t>(y - 1) + x0, scores->ptr<uint16_t>(y) + x0,
                            scores->ptr<uint16_t>(y + 1) + x0, cell.width, x0, y,
                            candidates->points.data() + count, candidates->scores.data() + count);
    }
    const int found = static_cast<int>(count - cell_begin);
    const double next = std::max(options.min_threshold, threshold / 2.0);
    if (found >= per_cell_target || attempt >= options.max_halvings ||
        IntegerThreshold(next) >= t) {
      return attempt;
    }
    threshold = next;
  }
}

// Non-maximum suppression over the whole map, then per cell the strongest corners (at most
// `keep_at_most`) by FAST score, with their Harris responses.
std::vector<LevelCorner> StrongestCorners(const cv::Mat& image, const std::vector<cv::Rect>& cells,
                                          const cv::Rect& padded, const cv::Mat1w& scores,
                                          const Candidates& candidates, size_t keep_at_most,
                                          const AdaptiveFastOptions& options) {
  std::vector<LevelCorner> corners;
  // A survivor as its score (high half) and its index among the cell's candidates (low half):
  // the sort compares the scores only, so its permutation is what it would be on the scores
  // themselves, and it moves one integer instead of a score and a position.
  constexpr int kIndexBits = 32;
  std::vector<uint64_t> survivors;
  for (size_t k = 0; k < cells.size(); ++k) {
    // A corner short of its cell's last row and column has its 8 neighbours in its own cell
    // or in cells scored before it, so the test made when its cell was scored stands; the
    // others are tested again now that the cells to the right and below are scored.
    const int last_x = cells[k].x + cells[k].width - 1 - padded.x;
    const int last_y = cells[k].y + cells[k].height - 1 - padded.y;
    const size_t begin = candidates.begin[k];
    survivors.clear();
    for (size_t i = begin; i < candidates.begin[k + 1]; ++i) {
      const cv::Point& c = candidates.points[i];
      const bool settled = c.x < last_x && c.y < last_y;
      if (settled || IsLocalMaximum(scores, c.x, c.y)) {
        survivors.push_back((uint64_t{candidates.scores[i]} << kIndexBits) | (i - begin));
      }
    }
    const size_t keep = std::min(survivors.size(), keep_at_most);
    std::partial_sort(survivors.begin(), survivors.begin() + keep, survivors.end(),
                      [](uint64_t a, uint64_t b) { return (a >> kIndexBits) > (b >> kIndexBits); });
    for (size_t i = 0; i < keep; ++i) {
      const size_t candidate = begin + (survivors[i] & ((uint64_t{1} << kIndexBits) - 1));
      LevelCorner corner;
      const int x = candidates.points[candidate].x + padded.x;
      const int y = candidates.points[candidate].y + padded.y;
      corner.pt = cv::Point2f(static_cast<float>(x), static_cast<float>(y));
      corner.fast_score = static_cast<float>(candidates.scores[candidate]);
      corner.harris = HarrisResponse(image, x, y, options.harris_block, options.harris_k);
      corners.push_back(corner);
    }
  }
  return corners;
}

}  // namespace

absl::StatusOr<FastResult> DetectAdaptiveFast(const cv::Mat& image, const cv::Rect& region,
                                              int per_cell_target,
                                              const AdaptiveFastOptions& options) {
  if (image.empty() || image.type() != CV_8UC1) {
    return absl::InvalidArgumentError("adaptive FAST needs a non-empty 8-bit single-channel image");
  }
  const cv::Rect inner(options.border_px, options.border_px, image.cols - 2 * options.border_px,
                       image.rows - 2 * options.border_px);
  const cv::Rect area = region & inner;
  FastResult result;
  if (area.width <= 0 || area.height <= 0) return result;

  const Offsets offsets = CircleOffsets(image.step[0]);
  // Scores live on a map one pixel larger than `area` on each side so that the 3x3
  // non-maximum suppression reads zeros outside it.
  const cv::Rect padded(area.x - 1, area.y - 1, area.width + 2, area.height + 2);
  cv::Mat1w scores(padded.size(), 0);
  const std::vector<cv::Rect> cells = GridCells(area, options.cell_size);
  Candidates candidates;
  candidates.begin.reserve(cells.size() + 1);
  for (const cv::Rect& cell : cells) {
    result.halvings += ScoreCell(image, cell, padded, offsets, per_cell_target, options, &scores,
                                 &candidates);
  }
  candidates.begin.push_back(candidates.count);
  const size_t keep_at_most = static_cast<size_t>(
      std::max(options.max_corners_per_cell, kCornersPerTargetFeature * per_cell_target));
  result.corners =
      StrongestCorners(image, cells, padded, scores, candidates, keep_at_most, options);
  return result;
}

}  // namespace iamri
