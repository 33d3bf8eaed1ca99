#include "core/photometric_refinement.h"

#include <algorithm>
#include <cmath>
#include <opencv2/imgproc.hpp>
#include <vector>

#include "absl/strings/str_cat.h"
#include "core/outline.h"

namespace iamri {
namespace {

constexpr int kMinGaussFilter = 1;
// |h33| below this cannot be normalised to 1.
constexpr double kMinH33 = 1e-12;

// Maps level-L pixels to template pixels (pixel centres): x_t = (x_L + 1/2) s - 1/2.
cv::Matx33d LevelToTemplate(double s) {
  const double shift = 0.5 * s - 0.5;
  return cv::Matx33d(s, 0, shift, 0, s, shift, 0, 0, 1);
}

// The blur of HighPass is taken after this many halvings at most, each while the image keeps
// at least kMinHalvedSide pixels a side and the blur left to do at least one pixel.
constexpr int kMaxHalvings = 3;
constexpr int kMinHalvedSide = 8;

// `image` (8-bit) minus its Gaussian blur of the given sigma, as 32-bit float. The blur is
// taken at a lower resolution: n halvings by cv::pyrDown and n doublings back by cv::pyrUp
// (each a 5-tap binomial of variance 1 in the pixels of the finer image, centred alike both
// ways) blur by a variance of 2 (4^n - 1) / 3 full-resolution pixels squared, and a Gaussian at
// the coarsest size adds the rest. For sigma 8: 2 halvings, a Gaussian of sigma 1.84 on a
// sixteenth of the pixels instead of a 65-tap filter on all of them.
cv::Mat HighPass(const cv::Mat& image, double sigma) {
  cv::Mat value;
  image.convertTo(value, CV_32F);
  const auto rest = [sigma](int halvings) {  // Sigma left to blur, in halved pixels.
    const double done = 2.0 * ((1 << (2 * halvings)) - 1) / 3.0;
    return sigma * sigma > done ? std::sqrt(sigma * sigma - done) / (1 << halvings) : 0.0;
  };
  std::vector<cv::Mat> sizes = {value};
  while (static_cast<int>(sizes.size()) <= kMaxHalvings &&
         std::min(sizes.back().cols, sizes.back().rows) >= 2 * kMinHalvedSide &&
         rest(static_cast<int>(sizes.size())) >= 1.0) {
    cv::Mat half;
    cv::pyrDown(sizes.back(), half, cv::Size(), cv::BORDER_REFLECT_101);
    sizes.push_back(half);
  }
  const int halvings = static_cast<int>(sizes.size()) - 1;
  cv::Mat low;
  const double left = rest(halvings);
  cv::GaussianBlur(sizes.back(), low, cv::Size(), left, left, cv::BORDER_REFLECT_101);
  for (int level = halvings - 1; level >= 0; --level) {
    cv::Mat doubled;
    cv::pyrUp(low, doubled, sizes[level].size(), cv::BORDER_REFLECT_101);
    low = doubled;
  }
  return value - low;
}

}  // namespace

absl::Status RefinementOptions::Validate() const {
  if (max_iterations < 1) {
    return absl::InvalidArgumentError(
        absl::StrCat("refinement.max_iterations must be >= 1, got ", max_iterations));
  }
  if (!(epsilon > 0.0)) {
    return absl::InvalidArgumentError(
        absl::StrCat("refinement.epsilon must be > 0, got ", epsilon));
  }
  if (gauss_filter_size < kMinGaussFilter || gauss_filter_size % 2 == 0) {
    return absl::InvalidArgumentError(
        absl::StrCat("refinement.gauss_filter_size must be odd and >= 1, got ", gauss_filter_size));
  }
  if (!(high_pass_sigma_px > 0.0)) {
    return absl::InvalidArgumentError(
        absl::StrCat("refinement.high_pass_sigma_px must be > 0, got ", high_pass_sigma_px));
  }
  if (crop_margin_px < 0) {
    return absl::InvalidArgumentError(
        absl::StrCat("refinement.crop_margin_px must be >= 0, got ", crop_margin_px));
  }
  if (border_px < 0) {
    return absl::InvalidArgumentError(
        absl::StrCat("refinement.border_px must be >= 0, got ", border_px));
  }
  if (coarse_levels < 0) {
    return absl::InvalidArgumentError(
        absl::StrCat("refinement.coarse_levels must be >= 0, got ", coarse_levels));
  }
  if (max_template_pixels < 1) {
    return absl::InvalidArgumentError(
        absl::StrCat("refinement.max_template_pixels must be >= 1, got ", max_template_pixels));
  }
  if (!(min_correlation >= -1.0 && min_correlation <= 1.0)) {
    return absl::InvalidArgumentError(
        absl::StrCat("refinement.min_correlation must be in [-1, 1], got ", min_correlation));
  }
  if (occlusion_grid < 1 || occlusion_rounds < 1) {
    return absl::InvalidArgumentError(absl::StrCat(
        "refinement.occlusion_grid and occlusion_rounds must be >= 1, got ", occlusion_grid,
        " and ", occlusion_rounds));
  }
  for (const auto& [name, value] : {std::pair{"max_cell_disagreement", max_cell_disagreement},
                                    std::pair{"max_enclosed_disagreement",
                                              max_enclosed_disagreement},
                                    std::pair{"min_visible_fraction", min_visible_fraction},
                                    std::pair{"realign_below_visible_fraction",
                                              realign_below_visible_fraction},
                                    std::pair{"min_visible_texture", min_visible_texture}}) {
    if (!(value >= 0.0 && value <= 1.0)) {
      return absl::InvalidArgumentError(
          absl::StrCat("refinement.", name, " must be in [0, 1], got ", value));
    }
  }
  if (!(max_corner_shift_fraction > 0.0)) {
    return absl::InvalidArgumentError(absl::StrCat(
        "refinement.max_corner_shift_fraction must be > 0, got ", max_corner_shift_fraction));
  }
  return absl::OkStatus();
}

namespace {

// Inverse-compositional ECC (Evangelidis and Psarakis, 2008, with the roles of the images
// swapped as in Baker and Matthews, 2004): the template's Jacobian and Hessian are computed once
// per level, and each iteration warps only the frame region once. OpenCV's findTransformECC is
// forward-additive: it warps the region and both of its gradients and rebuilds the Jacobian and
// Hessian at every iteration, four times the warping of this loop.
constexpr int kParams = 8;
using Vec8 = cv::Vec<double, kParams>;
using Mat8 = cv::Matx<double, kParams, kParams>;

// The template side of one level, fixed while the warp moves: the filtered, high-passed level at
// its pixels inside the outline, and there the template's gradient times the derivative of the
// warp at the identity, in coordinates centred on the level (better conditioned).
struct TemplateSide {
  cv::Size size;
  cv::Matx33d centred_to_level;      // x_L = x_c + centre.
  std::vector<cv::Point2d> outline;  // Level pixels.
  std::vector<int> offsets;          // y * cols + x of each pixel used.
  cv::Mat values;                    // 1 x n, CV_32F.
  cv::Mat jacobian;                  // kParams x n, CV_32F: a row per warp parameter.
};

// Sums over the template pixels in use (all, or those whose warp falls inside the region).
struct TemplateSums {
  double count = 0.0;
  double mean = 0.0;
  double norm2 = 0.0;  // Sum of (t - mean)^2.
  Vec8 jacobian_sum;
  Vec8 projection;  // J^T (t - mean).
  Mat8 inverse_hessian;
};

TemplateSide MakeTemplateSide(const cv::Mat& level_image, const cv::Matx33d& template_to_level,
                              absl::Span<const cv::Point2d> outline,
                              const RefinementOptions& options) {
  TemplateSide side;
  side.size = level_image.size();
  const double cx = 0.5 * (level_image.cols - 1);
  const double cy = 0.5 * (level_image.rows - 1);
  side.centred_to_level = cv::Matx33d(1, 0, cx, 0, 1, cy, 0, 0, 1);
  side.outline = MapPoints(template_to_level, outline);
  cv::Mat value = HighPass(level_image, options.high_pass_sigma_px);
  const cv::Size filter(options.gauss_filter_size, options.gauss_filter_size);
  cv::GaussianBlur(value, value, filter, 0, 0);
  cv::Mat gx;
  cv::Mat gy;
  cv::Sobel(value, gx, CV_32F, 1, 0, 1, 0.5);
  cv::Sobel(value, gy, CV_32F, 0, 1, 1, 0.5);
  cv::Mat mask(side.size, CV_8U, cv::Scalar(0));
  std::vector<cv::Point> polygon;
  for (const cv::Point2d& p : side.outline) polygon.emplace_back(cvRound(p.x), cvRound(p.y));
  cv::fillConvexPoly(mask, polygon, cv::Scalar(255));
  // Without the outline's border band: there the frame's high-pass mixes in the background
  // and the template's its mirror image.
  const int band = std::min(options.border_px, std::min(side.size.width, side.size.height) / 6);
  if (band > 0) {
    const cv::Mat square =
        cv::getStructuringElement(cv::MORPH_RECT, cv::Size(2 * band + 1, 2 * band + 1));
    cv::erode(mask, mask, square, cv::Point(-1, -1), 1, cv::BORDER_CONSTANT, cv::Scalar(0));
  }
  for (int y = 0; y < side.size.height; ++y) {
    const uchar* inside = mask.ptr<uchar>(y);
    for (int x = 0; x < side.size.width; ++x) {
      if (inside[x] != 0) side.offsets.push_back(y * side.size.width + x);
    }
  }
  const int n = static_cast<int>(side.offsets.size());
  side.values.create(1, n, CV_32F);
  side.jacobian.create(kParams, n, CV_32F);
  for (int i = 0; i < n; ++i) {
    const int x = side.offsets[i] % side.size.width;
    const int y = side.offsets[i] / side.size.width;
    const float xc = static_cast<float>(x - cx);
    const float yc = static_cast<float>(y - cy);
    const float ux = gx.at<float>(y, x);
    const float uy = gy.at<float>(y, x);
    const float radial = -(ux * xc + uy * yc);
    const float row[kParams] = {ux * xc, ux * yc, ux,          uy * xc,
                                uy * yc, uy,      radial * xc, radial * yc};
    side.values.at<float>(i) = value.at<float>(y, x);
    for (int a = 0; a < kParams; ++a) side.jacobian.at<float>(a, i) = row[a];
  }
  return side;
}

// The pixels of `side` that `valid` marks, copied through row pointers (Mat::at per pixel and
// parameter was most of the refinement's time in the sanitizer builds).
TemplateSide Subset(const TemplateSide& side, const std::vector<uchar>& valid) {
  TemplateSide subset{side.size, side.centred_to_level, side.outline, {}, {}, {}};
  std::vector<int> kept;
  kept.reserve(valid.size());
  for (size_t i = 0; i < valid.size(); ++i) {
    if (valid[i] != 0) kept.push_back(static_cast<int>(i));
  }
  const int n = static_cast<int>(kept.size());
  subset.values.create(1, n, CV_32F);
  subset.jacobian.create(kParams, n, CV_32F);
  if (n == 0) return subset;
  subset.offsets.resize(n);
  const float* values = side.values.ptr<float>();
  float* kept_values = subset.values.ptr<float>();
  for (int k = 0; k < n; ++k) {
    subset.offsets[k] = side.offsets[kept[k]];
    kept_values[k] = values[kept[k]];
  }
  for (int a = 0; a < kParams; ++a) {
    const float* row = side.jacobian.ptr<float>(a);
    float* kept_row = subset.jacobian.ptr<float>(a);
    for (int k = 0; k < n; ++k) kept_row[k] = row[kept[k]];
  }
  return subset;
}

// The sums over the pixels of `side` (dot products of its rows, in SIMD through OpenCV).
// NotFound when they are too few or carry no texture to align.
absl::StatusOr<TemplateSums> SumTemplate(const TemplateSide& side) {
  TemplateSums sums;
  sums.count = static_cast<double>(side.offsets.size());
  if (sums.count < kParams) return absl::NotFoundError("refinement: too few pixels to align");
  Vec8 weighted;
  Mat8 hessian;
  for (int a = 0; a < kParams; ++a) {
    const cv::Mat row = side.jacobian.row(a);
    sums.jacobian_sum[a] = cv::sum(row)[0];
    weighted[a] = row.dot(side.values);
    for (int b = a; b < kParams; ++b) hessian(a, b) = hessian(b, a) = row.dot(side.jacobian.row(b));
  }
  // The Hessian of the zero-mean Jacobian: sum of J J^T minus count times mean(J) mean(J)^T.
  hessian -= sums.jacobian_sum * sums.jacobian_sum.t() * (1.0 / sums.count);
  sums.mean = cv::sum(side.values)[0] / sums.count;
  sums.norm2 = side.values.dot(side.values) - sums.count * sums.mean * sums.mean;
  sums.projection = weighted - sums.mean * sums.jacobian_sum;
  bool invertible = false;
  sums.inverse_hessian = hessian.inv(cv::DECOMP_CHOLESKY, &invertible);
  if (!invertible || !(sums.norm2 > 0.0)) {
    return absl::NotFoundError("refinement: the template has no texture to align");
  }
  return sums;
}

}  // namespace

struct RefinementCache::Level {
  // What the entry was made from (the pixels shared, so that they outlive it).
  cv::Mat image;
  double scale = 1.0;
  std::vector<cv::Point2d> outline;
  double high_pass_sigma_px = 0.0;
  int gauss_filter_size = 0;
  int border_px = 0;
  // What it holds: every pixel in use, and their sums.
  TemplateSide whole;
  absl::StatusOr<TemplateSums> sums;

  bool Matches(const Pyramid& pyramid, int level, absl::Span<const cv::Point2d> from,
               const RefinementOptions& options) const {
    const cv::Mat& other = pyramid.levels[level];
    return image.data == other.data && image.size() == other.size() &&
           image.step == other.step && scale == pyramid.scales[level] &&
           std::equal(outline.begin(), outline.end(), from.begin(), from.end()) &&
           high_pass_sigma_px == options.high_pass_sigma_px &&
           gauss_filter_size == options.gauss_filter_size && border_px == options.border_px;
  }
};

std::shared_ptr<const RefinementCache::Level> RefinementCache::Get(
    const Pyramid& template_pyramid, int level, absl::Span<const cv::Point2d> outline,
    const RefinementOptions& options) {
  for (const std::shared_ptr<const Level>& entry : levels_) {
    if (entry->Matches(template_pyramid, level, outline, options)) return entry;
  }
  auto made = std::make_shared<Level>();
  made->image = template_pyramid.levels[level];
  made->scale = template_pyramid.scales[level];
  made->outline.assign(outline.begin(), outline.end());
  made->high_pass_sigma_px = options.high_pass_sigma_px;
  made->gauss_filter_size = options.gauss_filter_size;
  made->border_px = options.border_px;
  made->whole = MakeTemplateSide(made->image, LevelToTemplate(made->scale).inv(), outline, options);
  made->sums = SumTemplate(made->whole);
  // Pixels OpenCV did not allocate (made->image.u == nullptr) may be freed and their address
  // reused by another template while the entry lives.
  if (made->image.u != nullptr) {
    if (levels_.size() == kMaxLevels) levels_.erase(levels_.begin());
    levels_.push_back(made);
  }
  return made;
}

namespace {

// Which template pixels `level_to_region` maps inside `region` (with room for bilinear
// interpolation); empty when all of them do, which the outline's corners decide (a homography
// with a positive denominator there maps the convex outline onto the convex hull of the images
// of its corners).
std::vector<uchar> ValidPixels(const TemplateSide& side, const cv::Matx33d& level_to_region,
                               cv::Size region) {
  const auto inside = [&](double x, double y) {
    const cv::Vec3d q = level_to_region * cv::Vec3d(x, y, 1.0);
    if (!(q[2] > 0.0)) return false;
    const double u = q[0] / q[2];
    const double v = q[1] / q[2];
    return u >= 0.0 && v >= 0.0 && u <= region.width - 1.0 && v <= region.height - 1.0;
  };
  if (std::all_of(side.outline.begin(), side.outline.end(),
                  [&](const cv::Point2d& p) { return inside(p.x, p.y); })) {
    return {};
  }
  std::vector<uchar> valid(side.offsets.size());
  for (size_t i = 0; i < side.offsets.size(); ++i) {
    valid[i] = inside(side.offsets[i] % side.size.width, side.offsets[i] / side.size.width);
  }
  return valid;
}

// One step: the correlation of the warped region with the template, and the update of the
// warp's centred parameters (InvalidArgument-free: NotFound when ECC cannot go on).
struct Step {
  double correlation = 0.0;
  Vec8 update;
};

absl::StatusOr<Step> EvaluateStep(const TemplateSide& side, const TemplateSums& sums,
                                  const cv::Mat& warped) {
  const float* image = warped.ptr<float>();
  cv::Mat values(1, static_cast<int>(side.offsets.size()), CV_32F);
  float* gathered = values.ptr<float>();
  for (size_t i = 0; i < side.offsets.size(); ++i) gathered[i] = image[side.offsets[i]];
  Vec8 weighted;
  for (int a = 0; a < kParams; ++a) weighted[a] = side.jacobian.row(a).dot(values);
  const double mean = cv::sum(values)[0] / sums.count;
  const double norm2 = values.dot(values) - sums.count * mean * mean;
  const double correlation = values.dot(side.values) - sums.count * sums.mean * mean;
  const Vec8 projection = weighted - mean * sums.jacobian_sum;
  Step step;
  step.correlation = correlation / std::sqrt(sums.norm2 * norm2);
  if (!std::isfinite(step.correlation)) {
    return absl::NotFoundError("refinement: ECC met a flat region");
  }
  const Vec8 solved = sums.inverse_hessian * sums.projection;
  const double lambda_d = correlation - projection.dot(solved);
  if (!(lambda_d > 0.0)) {
    return absl::NotFoundError("refinement: ECC would lower the correlation (no overlap)");
  }
  const double lambda = (sums.norm2 - sums.projection.dot(solved)) / lambda_d;
  step.update = sums.inverse_hessian * (lambda * projection - sums.projection);
  return step;
}

// The centred warp composed with the inverse of the update: W <- W o W(update)^-1.
cv::Matx33d Compose(const cv::Matx33d& centred, const Vec8& u) {
  const cv::Matx33d delta(1.0 + u[0], u[1], u[2], u[3], 1.0 + u[4], u[5], u[6], u[7], 1.0);
  cv::Matx33d next = centred * delta.inv();
  return next * (1.0 / next(2, 2));
}

// A run gives up (NotFound) after this many updates when its correlation is still below
// kHopelessFraction of options.min_correlation and a rise kept up to the last iteration would leave
// it short of min_correlation: the final pass's last rise (its correlation decides the detection),
// the coarse pass's steepest so far (its result is only a start, which a slow climb still improves;
// giving up leaves the start where it was, as its failure does). Traced with bench/harness (default
// column) over the envelope sets and seven more seeds of them: of the 1 359 final passes that
// passed, the 448 still running after 3 updates were all at 0.40 or more (one climbed from a
// plateau at 0.50 to 0.99 in its last 8 iterations), while 91 of the 243 that failed ran all 20
// iterations, at 0.16 typically; the rule gives up 181 of the 243, 24 % of the final passes'
// iterations. Over those sets and seeds (1 592 modules, default and crowd columns) it found one
// module more than running every pass out, and changed no other; the coarse pass on its last rise
// lost one module there instead.
constexpr int kUpdatesBeforeGivingUp = 3;
constexpr double kHopelessFraction = 0.5;

// One ECC run of the template level `prepared` against `region` (the high-passed,
// Gaussian-filtered frame region; `to_region` maps frame pixels to its pixels), from `start`
// (template -> frame pixels); a run that cannot reach options.min_correlation stops early (see
// kUpdatesBeforeGivingUp), as the final pass when `final_pass`.
absl::StatusOr<Refinement> AlignLevel(const RefinementCache::Level& prepared,
                                      const cv::Mat& region, const cv::Matx33d& to_region,
                                      const cv::Matx33d& start, const RefinementOptions& options,
                                      bool final_pass, const std::vector<uchar>& keep = {}) {
  const cv::Matx33d to_template = LevelToTemplate(prepared.scale);
  const TemplateSide& whole = prepared.whole;
  cv::Matx33d centred = to_region * start * to_template * whole.centred_to_level;
  centred *= 1.0 / centred(2, 2);
  const cv::Matx33d centring = whole.centred_to_level.inv();
  // The pixels in use: all of the template's (`valid` empty), or (near the region's edges)
  // those whose warp falls inside the region, chosen at every iteration where that changes.
  std::vector<uchar> valid;
  TemplateSide subset;
  const TemplateSide* side = &whole;
  absl::StatusOr<TemplateSums> sums = prepared.sums;
  double last = 0.0;
  double steepest_rise = 0.0;
  cv::Mat warped;
  for (int iteration = 0;; ++iteration) {
    const cv::Matx33d level_to_region = centred * centring;
    std::vector<uchar> now = ValidPixels(whole, level_to_region, region.size());
    if (!keep.empty()) {
      if (now.empty()) now.assign(keep.size(), 1);
      for (size_t i = 0; i < now.size(); ++i) now[i] &= keep[i];
    }
    if (now != valid) {
      valid = std::move(now);
      side = valid.empty() ? &whole : &(subset = Subset(whole, valid));
      sums = valid.empty() ? prepared.sums : SumTemplate(*side);
    }
    if (!sums.ok()) return sums.status();
    cv::warpPerspective(region, warped, cv::Mat(level_to_region), whole.size,
                        cv::INTER_LINEAR | cv::WARP_INVERSE_MAP, cv::BORDER_CONSTANT);
    absl::StatusOr<Step> step = EvaluateStep(*side, *sums, warped);
    if (!step.ok()) return step.status();
    const bool converged = iteration > 0 && std::abs(step->correlation - last) < options.epsilon;
    if (converged || iteration == options.max_iterations) {
      cv::Matx33d refined = to_region.inv() * level_to_region * to_template.inv();
      if (!std::isfinite(refined(2, 2)) || std::abs(refined(2, 2)) < kMinH33) {
        return absl::NotFoundError("refinement: degenerate result");
      }
      refined *= 1.0 / refined(2, 2);
      return Refinement{refined, step->correlation};
    }
    const double rise = step->correlation - last;
    if (iteration > 0) steepest_rise = std::max(steepest_rise, rise);
    if (iteration >= kUpdatesBeforeGivingUp &&
        step->correlation < kHopelessFraction * options.min_correlation &&
        step->correlation +
                (options.max_iterations - iteration) *
                    (final_pass ? std::max(0.0, rise) : steepest_rise) <
            options.min_correlation) {
      return absl::NotFoundError(absl::StrCat("refinement: correlation ", step->correlation,
                                              " cannot reach ", options.min_correlation));
    }
    last = step->correlation;
    centred = Compose(centred, step->update);
  }
}

// Which pixels of the face are seen (inside the region and agreeing with the template, in
// cells; see RefinementOptions) under `homography`, judged with the pixels `in_use` marks (all
// inside the region when empty) as the part the values are normalised over.
struct Visibility {
  std::vector<uchar> keep;  // Per pixel of the face: in an agreeing cell, inside the region.
  double fraction = 0.0;    // Of the face's pixels.
  double texture = 0.0;     // Share of the template's energy inside the region that is kept.
  // Share of that energy in disagreeing cells that no path of disagreeing cells links to the
  // face's edge (or the frame's).
  double enclosed = 0.0;
};

// A module whose outline spans fewer frame pixels than this is verified on its whole face only:
// too few pixels to judge which part is seen (on env_far, 64-165 px wide, judging the part seen
// gave a false detection and found no module more).
constexpr double kMinPartialDiameterPx = 150.0;

// The normalised disagreement a cell holding no texture on either side still has (the n * 0.5
// of RefinementOptions).
constexpr double kFlatCellAllowance = 0.5;

Visibility JudgeVisibility(const TemplateSide& whole, const cv::Mat& region,
                           const cv::Matx33d& level_to_region, const std::vector<uchar>& in_use,
                           const RefinementOptions& options) {
  const size_t n = whole.offsets.size();
  Visibility v;
  std::vector<uchar> inside = ValidPixels(whole, level_to_region, region.size());
  if (inside.empty()) inside.assign(n, 1);
  cv::Mat warped;
  cv::warpPerspective(region, warped, cv::Mat(level_to_region), whole.size,
                      cv::INTER_LINEAR | cv::WARP_INVERSE_MAP, cv::BORDER_CONSTANT);
  const float* image = warped.ptr<float>();
  const float* t = whole.values.ptr<float>();
  // Means and deviations over the part in use.
  double st = 0, stt = 0, sf = 0, sff = 0, count = 0;
  for (size_t i = 0; i < n; ++i) {
    if (!inside[i] || (!in_use.empty() && !in_use[i])) continue;
    const double f = image[whole.offsets[i]];
    st += t[i];
    stt += t[i] * t[i];
    sf += f;
    sff += f * f;
    ++count;
  }
  v.keep.assign(n, 0);
  if (count < kParams) return v;
  const double mt = st / count;
  const double mf = sf / count;
  const double dt = std::sqrt(std::max(1e-12, stt / count - mt * mt));
  const double df = std::sqrt(std::max(1e-12, sff / count - mf * mf));
  const int cell = std::max(
      1, static_cast<int>(std::lround(std::sqrt(static_cast<double>(n)) / options.occlusion_grid)));
  const int cols = (whole.size.width + cell - 1) / cell;
  const int rows = (whole.size.height + cell - 1) / cell;
  struct Cell {
    double diff = 0, energy = 0, template_energy = 0, pixels = 0;
  };
  std::vector<Cell> cells(static_cast<size_t>(cols) * rows);
  std::vector<int> cell_of(n);
  double template_energy = 0.0;
  for (size_t i = 0; i < n; ++i) {
    const int x = whole.offsets[i] % whole.size.width;
    const int y = whole.offsets[i] / whole.size.width;
    cell_of[i] = (y / cell) * cols + x / cell;
    if (!inside[i]) continue;
    const double a = (t[i] - mt) / dt;
    const double b = (image[whole.offsets[i]] - mf) / df;
    Cell& c = cells[cell_of[i]];
    c.diff += (a - b) * (a - b);
    c.energy += a * a + b * b;
    c.template_energy += a * a;
    c.pixels += 1;
    template_energy += a * a;
  }
  double kept = 0.0;
  double kept_energy = 0.0;
  std::vector<uchar> agrees(cells.size());
  for (size_t c = 0; c < cells.size(); ++c) {
    const Cell& k = cells[c];
    agrees[c] = k.pixels > 0 && k.diff <= options.max_cell_disagreement *
                                              (k.energy + kFlatCellAllowance * k.pixels);
    if (agrees[c]) kept_energy += k.template_energy;
  }
  for (size_t i = 0; i < n; ++i) {
    v.keep[i] = inside[i] && agrees[cell_of[i]];
    kept += v.keep[i];
  }
  v.fraction = kept / static_cast<double>(n);
  v.texture = template_energy > 0.0 ? kept_energy / template_energy : 0.0;
  // Disagreeing cells reached from the face's edge: flood fill from those beside a cell with
  // no face pixel in the frame (or the grid's edge), through disagreeing cells.
  const auto disagrees = [&](int c) { return cells[c].pixels > 0 && !agrees[c]; };
  std::vector<uchar> reached(cells.size(), 0);
  std::vector<int> stack;
  const int steps[4][2] = {{1, 0}, {-1, 0}, {0, 1}, {0, -1}};
  for (int c = 0; c < static_cast<int>(cells.size()); ++c) {
    if (!disagrees(c)) continue;
    const int x = c % cols;
    const int y = c / cols;
    for (const auto& s : steps) {
      const int nx = x + s[0];
      const int ny = y + s[1];
      if (nx < 0 || ny < 0 || nx >= cols || ny >= rows || cells[ny * cols + nx].pixels == 0) {
        reached[c] = 1;
        stack.push_back(c);
        break;
      }
    }
  }
  while (!stack.empty()) {
    const int c = stack.back();
    stack.pop_back();
    for (const auto& s : steps) {
      const int nx = c % cols + s[0];
      const int ny = c / cols + s[1];
      if (nx < 0 || ny < 0 || nx >= cols || ny >= rows) continue;
      const int next = ny * cols + nx;
      if (!reached[next] && disagrees(next)) {
        reached[next] = 1;
        stack.push_back(next);
      }
    }
  }
  double enclosed_energy = 0.0;
  for (int c = 0; c < static_cast<int>(cells.size()); ++c) {
    if (disagrees(c) && !reached[c]) enclosed_energy += cells[c].template_energy;
  }
  v.enclosed = template_energy > 0.0 ? enclosed_energy / template_energy : 0.0;
  return v;
}

// The part of the face seen under `refined`'s model, as its visible fraction.
void SetVisibleFraction(const RefinementCache::Level& prepared, const cv::Mat& region,
                        const cv::Matx33d& to_region, const RefinementOptions& options,
                        Refinement* refined) {
  const cv::Matx33d level_to_region =
      to_region * refined->homography * LevelToTemplate(prepared.scale);
  refined->visible_fraction =
      JudgeVisibility(prepared.whole, region, level_to_region, {}, options).fraction;
}

// ECC on the agreeing cells of the face only, from `start`, judged again after each round
// (RefinementOptions::occlusion_rounds); NotFound when the part seen is too small or too
// plain, or fails ECC.
absl::StatusOr<Refinement> AlignVisiblePart(const RefinementCache::Level& prepared,
                                            const cv::Mat& region, const cv::Matx33d& to_region,
                                            const cv::Matx33d& start,
                                            const RefinementOptions& options) {
  const cv::Matx33d to_template = LevelToTemplate(prepared.scale);
  Refinement refined{start, 0.0, 0.0};
  std::vector<uchar> in_use;
  for (int round = 0; round <= options.occlusion_rounds; ++round) {
    const Visibility seen = JudgeVisibility(prepared.whole, region,
                                            to_region * refined.homography * to_template, in_use,
                                            options);
    if (seen.fraction < options.min_visible_fraction) {
      return absl::NotFoundError(absl::StrCat("refinement: ", seen.fraction,
                                              " of the face seen, below ",
                                              options.min_visible_fraction));
    }
    if (seen.texture < options.min_visible_texture) {
      return absl::NotFoundError(absl::StrCat("refinement: the part seen holds ", seen.texture,
                                              " of the face's texture, below ",
                                              options.min_visible_texture));
    }
    if (seen.enclosed > options.max_enclosed_disagreement) {
      return absl::NotFoundError(absl::StrCat(
          "refinement: ", seen.enclosed,
          " of the face's texture disagrees inside the face, away from its edges (another face, "
          "not a hidden part of this one); at most ",
          options.max_enclosed_disagreement));
    }
    if (round == options.occlusion_rounds) {
      refined.visible_fraction = seen.fraction;
      return refined;
    }
    in_use = seen.keep;
    absl::StatusOr<Refinement> aligned = AlignLevel(prepared, region, to_region,
                                                    refined.homography, options,
                                                    /*final_pass=*/true, in_use);
    if (!aligned.ok()) return aligned.status();
    refined.homography = aligned->homography;
    refined.correlation = aligned->correlation;
  }
  return refined;
}

}  // namespace

absl::StatusOr<Refinement> RefineHomography(const Pyramid& template_pyramid,
                                            absl::Span<const cv::Point2d> outline,
                                            const cv::Mat& frame, const cv::Matx33d& homography,
                                            const RefinementOptions& options,
                                            RefinementCache* cache) {
  if (template_pyramid.levels.empty() || outline.size() < 3 || frame.empty() ||
      frame.type() != CV_8UC1) {
    return absl::InvalidArgumentError(
        "refinement needs a template pyramid, outline and gray frame");
  }
  // The coarsest level that is still at least as fine as the module in the frame, made
  // coarser while it has too many pixels.
  const double module_scale = LocalScale(homography, PolygonCentroid(outline));
  const int levels = static_cast<int>(template_pyramid.levels.size());
  int level = 0;
  while (level + 1 < levels && 1.0 / template_pyramid.scales[level + 1] >= module_scale) ++level;
  while (level + 1 < levels && template_pyramid.levels[level].total() >
                                   static_cast<size_t>(options.max_template_pixels)) {
    ++level;
  }

  // Work on the frame's crop around the module, shrunk to the template level's resolution when
  // the module is finer there (else the frame would carry detail the template level lacks),
  // both images high-passed (the image minus its Gaussian blur): a light gradient across the
  // module has no high frequencies, so ECC aligns texture instead of bending the warp to follow
  // the light.
  const std::vector<cv::Point2d> placed = MapPoints(homography, outline);
  std::vector<cv::Point> corners;
  for (const cv::Point2d& p : placed) corners.emplace_back(cvRound(p.x), cvRound(p.y));
  const int margin = options.crop_margin_px;
  const cv::Rect box = cv::boundingRect(corners);
  const cv::Rect crop =
      cv::Rect(box.x - margin, box.y - margin, box.width + 2 * margin, box.height + 2 * margin) &
      cv::Rect(0, 0, frame.cols, frame.rows);
  if (crop.width < options.gauss_filter_size || crop.height < options.gauss_filter_size) {
    return absl::NotFoundError("refinement: the module lies outside the frame");
  }
  const double shrink = template_pyramid.scales[level] * module_scale;
  cv::Mat region = frame(crop);
  if (shrink > 1.0) {
    const cv::Size size(std::max(1, static_cast<int>(std::lround(crop.width / shrink))),
                        std::max(1, static_cast<int>(std::lround(crop.height / shrink))));
    cv::resize(frame(crop), region, size, 0, 0, cv::INTER_AREA);
  }
  if (region.cols < options.gauss_filter_size || region.rows < options.gauss_filter_size) {
    return absl::NotFoundError("refinement: the module is too small to refine");
  }
  // Frame pixel centres to work pixel centres: x_w = (x - crop.x + 1/2) / f - 1/2.
  const double fx = static_cast<double>(crop.width) / region.cols;
  const double fy = static_cast<double>(crop.height) / region.rows;
  const cv::Matx33d to_work(1.0 / fx, 0, (0.5 - crop.x) / fx - 0.5, 0, 1.0 / fy,
                            (0.5 - crop.y) / fy - 0.5, 0, 0, 1);
  cv::Mat work = HighPass(region, options.high_pass_sigma_px);
  const cv::Size filter(options.gauss_filter_size, options.gauss_filter_size);
  cv::GaussianBlur(work, work, filter, 0, 0);

  // Coarse to fine: a coarser level first widens the basin of convergence; its failure only
  // leaves the start where it was. ECC reads the template's pixels inside its outline.
  RefinementCache call_cache;
  if (cache == nullptr) cache = &call_cache;
  cv::Matx33d current = homography;
  const int coarse = std::min(levels - 1, level + options.coarse_levels);
  if (coarse > level) {
    absl::StatusOr<Refinement> rough = AlignLevel(
        *cache->Get(template_pyramid, coarse, outline, options), work, to_work, current, options,
        /*final_pass=*/false);
    if (rough.ok()) current = rough->homography;
  }
  const RefinementCache::Level& prepared = *cache->Get(template_pyramid, level, outline, options);
  absl::StatusOr<Refinement> fine =
      AlignLevel(prepared, work, to_work, current, options, /*final_pass=*/true);
  const bool whole_face = fine.ok() && fine->correlation >= options.min_correlation;
  const bool partial_size = PolygonDiameter(placed) >= kMinPartialDiameterPx;
  if (whole_face && options.judge_visible_part) {
    SetVisibleFraction(prepared, work, to_work, options, &*fine);
    if (fine->visible_fraction < options.realign_below_visible_fraction && partial_size) {
      // Partly hidden: aligned again on the part seen, from the estimate.
      absl::StatusOr<Refinement> part =
          AlignVisiblePart(prepared, work, to_work, homography, options);
      if (part.ok() && part->correlation >= options.min_correlation) fine = *std::move(part);
    }
  } else if (!whole_face && options.judge_visible_part && partial_size) {
    // Part of the face may be hidden: ECC again on the part that agrees, from where the
    // coarse pass left the model (the whole-face pass may have drifted away from it).
    fine = AlignVisiblePart(prepared, work, to_work, current, options);
  }
  if (!fine.ok()) return fine.status();
  if (!(fine->correlation >= options.min_correlation)) {
    return absl::NotFoundError(absl::StrCat("refinement: correlation ", fine->correlation,
                                            " below ", options.min_correlation));
  }
  // The shift of the part of the outline inside the frame: corners far outside it swing with
  // any change of perspective the part in view leaves open.
  std::vector<cv::Point2d> in_view = ConvexIntersection(placed, RectangleOutline(frame.size()));
  if (in_view.empty()) in_view = placed;
  const std::vector<cv::Point2d> after =
      MapPoints(fine->homography, MapPoints(homography.inv(), in_view));
  double shift = 0.0;
  for (size_t i = 0; i < in_view.size(); ++i) {
    shift = std::max(shift, std::hypot(after[i].x - in_view[i].x, after[i].y - in_view[i].y));
  }
  if (!(shift <= options.max_corner_shift_fraction * PolygonDiameter(placed))) {
    return absl::NotFoundError(
        absl::StrCat("refinement: corners moved ", shift, " px, more than allowed"));
  }
  return *fine;
}

}  // namespace iamri
