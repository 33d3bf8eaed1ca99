// Beyond the paper (issue 34): views of a template synthesised at registration, tilted as a
// steep camera sees the face. A face tilted 50-75 degrees away from the camera is compressed
// about 1.6-3.9 times along one direction of the image; rBRIEF patches, invariant to rotation
// and scale but not to such a squash, then no longer match those of the frontal template.
// As ASIFT (Morel and Yu, 2009) does, affine tilts t of the template image along several
// directions simulate those views; unlike ASIFT, on the template side only: a frame is
// extracted once and pays only in matching. Each view's features are kept apart from the
// template's own, in the view's pixels, where their orientations and patch sizes hold: the
// improved RANSAC's direction and spatial filters assume one similarity per match, which a
// view's features placed back on the frontal template break. They are matched and fitted as a
// template of their own (the view of the outline), the model mapped back through the view's
// affine map, and consulted only for a template the frontal features found nowhere in the
// frame, so that they cannot mislead the frontal fit where it succeeds (mixed into the
// template's features they cost modules elsewhere: env_multi, env_far). Registration extracts
// every view once.
#ifndef IAMRI_CORE_TEMPLATE_VIEWS_H_
#define IAMRI_CORE_TEMPLATE_VIEWS_H_

#include <opencv2/core.hpp>
#include <vector>

#include "absl/status/status.h"
#include "absl/status/statusor.h"
#include "absl/types/span.h"
#include "core/extractor.h"
#include "core/types.h"

namespace iamri {

struct TemplateViewsOptions {
  // On: steep faces (50-75 degrees) the frontal template misses are found through the views,
  // and no row of the envelope loses a module for them (docs/results.md, the harness's configs
  // default and no-template-views). Registration pays their extraction; a frame pays their
  // matching only for a template it does not show frontally (a frame without the module pays
  // it in full).
  bool enabled = true;
  // The tilts t = 1 / cos(theta) simulated: 1.6 (51 degrees), 2.2 (63 degrees) and 3.4 (73
  // degrees). Faces up to about 45 degrees (t 1.4) match the frontal template, those at 50
  // degrees no longer (without the first tilt, env_steep's 50-55 degree faces were missed);
  // between the tilts, a view's patches still match over about a factor sqrt(2) of squash
  // either way, as ASIFT's sampling of t in powers of sqrt(2) relies on.
  std::vector<double> tilts = {1.6, 2.2, 3.4};
  // The directions of the squash per tilt: every azimuth_step_deg / t degrees over 180 (ASIFT:
  // 72 / t).
  double azimuth_step_deg = 72.0;
  // Features kept per view: each view adds as many descriptors to match, for a frame that does
  // not show the template frontally. A small steep face holds few true matches, so a larger
  // budget per view finds more of them (a test pins modules at 60-72 degrees that 150 misses);
  // a larger one still found no more on held-out frames. The price: more matching for frames
  // without the module, more extraction at registration (bench/microbench BM_PrepareTemplate,
  // docs/results.md).
  int features_per_view = 450;
  // Views are extracted on a pyramid whose base is at most this long side: their budget goes
  // to the scales steep modules are seen at (150-600 px), not to a large template's finest.
  int max_view_side_px = 640;

  absl::Status Validate() const;
};

// One simulated view: view pixels = affine * template pixels (2 x 3).
struct TemplateView {
  double tilt = 1.0;
  double azimuth_deg = 0.0;
  cv::Matx23d affine;
  cv::Size size;  // Of the view image.
};

// The views `options` simulate for a template of `template_size`, tilts in order, then
// azimuths.
std::vector<TemplateView> TemplateViews(cv::Size template_size,
                                        const TemplateViewsOptions& options);

// The template image seen in `view`: anti-aliased across the squash (a Gaussian of
// 0.8 sqrt(t^2 - 1) px, as ASIFT), then warped.
cv::Mat RenderView(const cv::Mat& image, const TemplateView& view);

// The features of one view of a template, in the view's pixels.
struct ViewFeatures {
  cv::Matx33d to_view = cv::Matx33d::eye();  // Template pixels -> view pixels (affine).
  std::vector<cv::Point2d> outline;          // The template's outline in view pixels.
  Features features;
};

// The features of `view` of `image` (8-bit gray) whose template pixels lie inside `outline`,
// extracted by `extractor`, in view pixels.
absl::StatusOr<ViewFeatures> ExtractViewFeatures(const FeatureExtractor& extractor,
                                                 const cv::Mat& image,
                                                 absl::Span<const cv::Point2d> outline,
                                                 const TemplateView& view);

}  // namespace iamri

#endif  // IAMRI_CORE_TEMPLATE_VIEWS_H_
