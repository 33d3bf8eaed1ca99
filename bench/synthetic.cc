#include "bench/synthetic.h"

#include <algorithm>
#include <cmath>
#include <filesystem>
#include <fstream>
#include <iterator>
#include <opencv2/imgcodecs.hpp>
#include <opencv2/imgproc.hpp>
#include <sstream>

#include "absl/strings/numbers.h"
#include "absl/strings/str_cat.h"
#include "absl/strings/str_format.h"
#include "absl/strings/str_join.h"
#include "absl/strings/str_split.h"
#include "absl/strings/strip.h"
#include "core/outline.h"

namespace iamri::bench {
namespace {

constexpr double kPi = 3.14159265358979323846;
constexpr double kMaxGray = 255.0;

// Seeds: set s, frame i draws from base_seed + kSeedStride * s + i.
constexpr uint64_t kSeedStride = 1000;

// Geometry of the template in the frame, per set: scale (relative to the resized template),
// in-plane rotation (degrees) and perspective tilt (relative shortening of one edge).
struct GeometryRange {
  double min_scale, max_scale;
  double max_angle_deg;
  double max_tilt;
};
// Light and Blur: moderate pose, the condition under test is the photometry.
constexpr GeometryRange kModeratePose = {0.6, 1.0, 30.0, 0.25};
// Scale: the range 0.25-1.2, spread evenly over the frames; wider rotation.
constexpr GeometryRange kScalePose = {0.25, 1.2, 45.0, 0.15};
// Pixels kept between the placed template and the frame edge.
constexpr double kPlacementMarginPx = 8.0;

// Sensor noise standard deviations, gray levels.
constexpr double kLightNoise = 2.0;
constexpr double kScaleNoise = 2.0;
constexpr double kBlurNoise = 3.0;

// Light fields of the Light set, cycled over the frames.
enum LightMode {
  kGradient,
  kSpotlight,
  kShadowBands,
  kOverExposure,
  kUnderExposure,
  kGamma,
  kNumLightModes
};

// Gain ranges of the light fields (multiplicative, 1 = unchanged).
constexpr double kGradientLow[2] = {0.25, 0.5};
constexpr double kGradientHigh[2] = {1.1, 1.5};
constexpr double kSpotBase[2] = {0.25, 0.45};
constexpr double kSpotAmplitude[2] = {0.9, 1.4};
constexpr double kSpotSigmaPx[2] = {150.0, 280.0};
constexpr int kMinBands = 2;
constexpr int kMaxBands = 3;
constexpr double kBandWidthPx[2] = {50.0, 110.0};
constexpr double kBandGain[2] = {0.25, 0.45};
constexpr double kBandSoftnessPx = 8.0;  // Gaussian sigma of the band edges.
constexpr double kOverGain[2] = {1.8, 2.6};
constexpr double kOverOffset[2] = {10.0, 40.0};
constexpr double kUnderGain[2] = {0.18, 0.32};
constexpr double kGammaBright[2] = {0.35, 0.55};
constexpr double kGammaDark[2] = {1.9, 2.6};
// Mild global gain of the Scale set.
constexpr double kScaleGain[2] = {0.85, 1.15};
// Blur set: Gaussian sigma (px), motion-blur length (px) and JPEG quality.
constexpr double kGaussianSigmaPx[2] = {1.0, 3.5};
constexpr int kMotionLengthPx[2] = {7, 21};
constexpr int kJpegQuality[2] = {30, 70};

double Uniform(cv::RNG& rng, const double (&range)[2]) { return rng.uniform(range[0], range[1]); }

cv::Mat ResizeToLongSide(const cv::Mat& gray, int long_side) {
  const double scale = static_cast<double>(long_side) / std::max(gray.cols, gray.rows);
  cv::Mat out;
  cv::resize(gray, out, cv::Size(), scale, scale, scale < 1.0 ? cv::INTER_AREA : cv::INTER_CUBIC);
  return out;
}

absl::StatusOr<std::vector<NamedImage>> LoadImages(const std::string& data_dir,
                                                   const std::vector<std::string>& files) {
  std::vector<NamedImage> out;
  for (const std::string& file : files) {
    const std::string path = data_dir + "/" + file;
    cv::Mat gray = cv::imread(path, cv::IMREAD_GRAYSCALE);
    if (gray.empty()) {
      return absl::NotFoundError(
          absl::StrCat("cannot read ", path, " (run scripts/fetch-data.sh)"));
    }
    out.push_back({std::filesystem::path(file).stem().string(), gray});
  }
  return out;
}

// A random crop of the background scaled to cover the frame.
cv::Mat BackgroundCrop(const cv::Mat& background, cv::Size frame, cv::RNG& rng) {
  const double scale = std::max(static_cast<double>(frame.width) / background.cols,
                                static_cast<double>(frame.height) / background.rows);
  cv::Mat scaled;
  cv::resize(background, scaled,
             cv::Size(std::max(frame.width, static_cast<int>(std::ceil(background.cols * scale))),
                      std::max(frame.height, static_cast<int>(std::ceil(background.rows * scale)))),
             0, 0, cv::INTER_CUBIC);
  const int x = rng.uniform(0, scaled.cols - frame.width + 1);
  const int y = rng.uniform(0, scaled.rows - frame.height + 1);
  return scaled(cv::Rect(x, y, frame.width, frame.height)).clone();
}

// Template -> frame homography for the given pose: the template rectangle is scaled, one pair of
// opposite edges is shortened / lengthened by `tilt` (a perspective tilt about the other axis),
// rotated, and placed at a random position inside the frame.
cv::Matx33d PlaceTemplate(cv::Size tsize, double scale, double angle_deg, double tilt,
                          bool tilt_about_x, cv::Size frame, cv::RNG& rng) {
  const double w = tsize.width;
  const double h = tsize.height;
  const std::vector<cv::Point2f> source = {{0, 0},
                                           {static_cast<float>(w), 0},
                                           {static_cast<float>(w), static_cast<float>(h)},
                                           {0, static_cast<float>(h)}};
  const double c = std::cos(angle_deg * kPi / 180.0);
  const double s = std::sin(angle_deg * kPi / 180.0);
  std::vector<cv::Point2d> local;
  for (const cv::Point2f& p : source) {
    double x = (p.x - w / 2.0) * scale;
    double y = (p.y - h / 2.0) * scale;
    if (tilt_about_x) {
      x *= y < 0.0 ? 1.0 - tilt : 1.0 + tilt;  // Top edge farther away, bottom edge closer.
    } else {
      y *= x < 0.0 ? 1.0 - tilt : 1.0 + tilt;
    }
    local.emplace_back(c * x - s * y, s * x + c * y);
  }
  double ex = 0.0;
  double ey = 0.0;
  for (const cv::Point2d& p : local) {
    ex = std::max(ex, std::abs(p.x));
    ey = std::max(ey, std::abs(p.y));
  }
  auto position = [&](double extent, int side) {
    const double lo = extent + kPlacementMarginPx;
    const double hi = side - extent - kPlacementMarginPx;
    return lo < hi ? rng.uniform(lo, hi) : side / 2.0;
  };
  const double cx = position(ex, frame.width);
  const double cy = position(ey, frame.height);
  std::vector<cv::Point2f> target;
  for (const cv::Point2d& p : local) {
    target.emplace_back(static_cast<float>(cx + p.x), static_cast<float>(cy + p.y));
  }
  return cv::Matx33d(cv::getPerspectiveTransform(source, target));
}

// Pastes the warped template over `frame` (CV_32F) with an anti-aliased mask.
void Composite(const cv::Mat& template_gray, const cv::Matx33d& h, cv::Mat* frame) {
  cv::Mat t32;
  template_gray.convertTo(t32, CV_32F);
  cv::Mat warped;
  cv::Mat mask;
  cv::warpPerspective(t32, warped, cv::Mat(h), frame->size(), cv::INTER_LINEAR, cv::BORDER_CONSTANT,
                      0);
  cv::warpPerspective(cv::Mat::ones(template_gray.size(), CV_32F), mask, cv::Mat(h), frame->size(),
                      cv::INTER_LINEAR, cv::BORDER_CONSTANT, 0);
  *frame = frame->mul(1.0 - mask) + warped;
}

// Coordinate along a direction, per pixel: x cos(theta) + y sin(theta).
cv::Mat Projection(cv::Size size, double theta) {
  cv::Mat out(size, CV_32F);
  const float c = static_cast<float>(std::cos(theta));
  const float s = static_cast<float>(std::sin(theta));
  for (int y = 0; y < size.height; ++y) {
    float* row = out.ptr<float>(y);
    for (int x = 0; x < size.width; ++x) row[x] = c * x + s * y;
  }
  return out;
}

std::string ApplyLightField(int mode, cv::RNG& rng, cv::Mat* frame) {
  const cv::Size size = frame->size();
  switch (mode) {
    case kGradient: {
      const double theta = rng.uniform(0.0, 2.0 * kPi);
      const double low = Uniform(rng, kGradientLow);
      const double high = Uniform(rng, kGradientHigh);
      cv::Mat t = Projection(size, theta);
      double min_t = 0.0;
      double max_t = 0.0;
      cv::minMaxLoc(t, &min_t, &max_t);
      cv::Mat gain = (t - min_t) * ((high - low) / std::max(1.0, max_t - min_t)) + low;
      *frame = frame->mul(gain);
      return absl::StrFormat("gradient %.2f-%.2f at %.0f deg", low, high, theta * 180.0 / kPi);
    }
    case kSpotlight: {
      const double base = Uniform(rng, kSpotBase);
      const double amplitude = Uniform(rng, kSpotAmplitude);
      const double sigma = Uniform(rng, kSpotSigmaPx);
      const double cx = rng.uniform(0.0, static_cast<double>(size.width));
      const double cy = rng.uniform(0.0, static_cast<double>(size.height));
      cv::Mat gain(size, CV_32F);
      for (int y = 0; y < size.height; ++y) {
        float* row = gain.ptr<float>(y);
        for (int x = 0; x < size.width; ++x) {
          const double r2 = (x - cx) * (x - cx) + (y - cy) * (y - cy);
          row[x] = static_cast<float>(base + amplitude * std::exp(-r2 / (2.0 * sigma * sigma)));
        }
      }
      *frame = frame->mul(gain);
      return absl::StrFormat("spotlight base %.2f amplitude %.2f sigma %.0f px at (%.0f, %.0f)",
                             base, amplitude, sigma, cx, cy);
    }
    case kShadowBands: {
      const int bands = rng.uniform(kMinBands, kMaxBands + 1);
      const double theta = rng.uniform(0.0, kPi);
      cv::Mat t = Projection(size, theta);
      cv::Mat gain(size, CV_32F, cv::Scalar(1.0));
      double min_t = 0.0;
      double max_t = 0.0;
      cv::minMaxLoc(t, &min_t, &max_t);
      std::string desc =
          absl::StrFormat("%d shadow bands at %.0f deg:", bands, theta * 180.0 / kPi);
      for (int b = 0; b < bands; ++b) {
        const double centre = rng.uniform(min_t, max_t);
        const double width = Uniform(rng, kBandWidthPx);
        const double band_gain = Uniform(rng, kBandGain);
        cv::Mat inside = cv::abs(t - centre) < width / 2.0;  // 255 inside the band.
        gain.setTo(band_gain, inside);
        absl::StrAppendFormat(&desc, "%s width %.0f gain %.2f", b == 0 ? "" : ",", width,
                              band_gain);
      }
      cv::GaussianBlur(gain, gain, cv::Size(), kBandSoftnessPx);
      *frame = frame->mul(gain);
      return desc;
    }
    case kOverExposure: {
      const double gain = Uniform(rng, kOverGain);
      const double offset = Uniform(rng, kOverOffset);
      *frame = *frame * gain + offset;
      return absl::StrFormat("over-exposure gain %.2f offset %.0f (clipped)", gain, offset);
    }
    case kUnderExposure: {
      const double gain = Uniform(rng, kUnderGain);
      *frame = *frame * gain;
      return absl::StrFormat("under-exposure gain %.2f", gain);
    }
    case kGamma:
    default: {
      const bool bright = rng.uniform(0, 2) == 0;
      const double gamma = bright ? Uniform(rng, kGammaBright) : Uniform(rng, kGammaDark);
      cv::Mat normalised = *frame / kMaxGray;
      cv::max(normalised, 0.0, normalised);
      cv::pow(normalised, gamma, normalised);
      *frame = normalised * kMaxGray;
      return absl::StrFormat("gamma %.2f", gamma);
    }
  }
}

std::string AddNoise(double sigma, cv::RNG& rng, cv::Mat* frame) {
  cv::Mat noise(frame->size(), CV_32F);
  rng.fill(noise, cv::RNG::NORMAL, 0.0, sigma);
  *frame += noise;
  return absl::StrFormat("noise %.0f", sigma);
}

void GaussianBlurFrame(double sigma, cv::Mat* frame) {
  cv::GaussianBlur(*frame, *frame, cv::Size(), sigma);
}

// Linear motion blur: an anti-aliased line of `length` px at `theta` radians as the kernel.
void MotionBlurFrame(int length, double theta, cv::Mat* frame) {
  cv::Mat kernel = cv::Mat::zeros(length, length, CV_32F);
  const double half = (length - 1) / 2.0;
  const cv::Point2d d(std::cos(theta) * half, std::sin(theta) * half);
  // Anti-aliased line drawn at 8x sub-pixel precision (cv::line shift = 3).
  constexpr int kShift = 3;
  constexpr double kSubpixel = 1 << kShift;
  cv::line(kernel, cv::Point(cvRound((half - d.x) * kSubpixel), cvRound((half - d.y) * kSubpixel)),
           cv::Point(cvRound((half + d.x) * kSubpixel), cvRound((half + d.y) * kSubpixel)),
           cv::Scalar(1.0), 1, cv::LINE_AA, kShift);
  kernel /= cv::sum(kernel)[0];
  cv::filter2D(*frame, *frame, -1, kernel, cv::Point(-1, -1), 0, cv::BORDER_REFLECT_101);
}

std::string ApplyBlur(int index, cv::RNG& rng, cv::Mat* frame) {
  if (index % 2 == 0) {
    const double sigma = Uniform(rng, kGaussianSigmaPx);
    GaussianBlurFrame(sigma, frame);
    return absl::StrFormat("gaussian blur sigma %.1f px", sigma);
  }
  const int length = rng.uniform(kMotionLengthPx[0], kMotionLengthPx[1] + 1);
  const double theta = rng.uniform(0.0, kPi);
  MotionBlurFrame(length, theta, frame);
  return absl::StrFormat("motion blur %d px at %.0f deg", length, theta * 180.0 / kPi);
}

// Back to 8 bits, saturating: clips under- and over-exposure.
cv::Mat Quantize(const cv::Mat& frame32) {
  cv::Mat out;
  frame32.convertTo(out, CV_8U);
  return out;
}

void JpegEncodeDecode(int quality, cv::Mat* gray8) {
  std::vector<unsigned char> buffer;
  cv::imencode(".jpg", *gray8, buffer, {cv::IMWRITE_JPEG_QUALITY, quality});
  *gray8 = cv::imdecode(buffer, cv::IMREAD_GRAYSCALE);
}

std::string JpegRoundTrip(cv::RNG& rng, cv::Mat* gray8) {
  const int quality = rng.uniform(kJpegQuality[0], kJpegQuality[1] + 1);
  JpegEncodeDecode(quality, gray8);
  return absl::StrFormat("jpeg quality %d", quality);
}

int SetIndex(Condition condition) { return static_cast<int>(condition); }

// ------------------------------------------------------------------ truth.csv

constexpr int kHomographyEntries = 9;
constexpr const char* kHomographyColumns[kHomographyEntries] = {"h11", "h12", "h13", "h21", "h22",
                                                                "h23", "h31", "h32", "h33"};
// The pose bench's columns (envelope sets), after the photometry's.
constexpr const char* kCameraColumns[4] = {"fx", "fy", "cx", "cy"};
constexpr const char* kRotationColumns[9] = {"r11", "r12", "r13", "r21", "r22",
                                             "r23", "r31", "r32", "r33"};
constexpr const char* kTranslationColumns[3] = {"tx_mm", "ty_mm", "tz_mm"};
constexpr const char* kFisheyeColumns[4] = {"fisheye_k1", "fisheye_k2", "fisheye_k3",
                                            "fisheye_k4"};

void WriteTruthHeader(std::ostream& csv) {
  csv << "frame,clean,template,has_template";
  for (const char* column : kHomographyColumns) csv << ',' << column;
  csv << ",instance,template_width_px,module_width_px,distance_mm,tilt_x_deg,tilt_y_deg,"
         "roll_deg,gaussian_sigma_px,motion_px,noise_sigma,jpeg_quality,light_strength,gamma";
  for (const char* column : kCameraColumns) csv << ',' << column;
  csv << ",module_width_mm,module_height_mm";
  for (const char* column : kRotationColumns) csv << ',' << column;
  for (const char* column : kTranslationColumns) csv << ',' << column;
  for (const char* column : kFisheyeColumns) csv << ',' << column;
  csv << ",degradation\n";
}

void WriteTruthLine(const FrameTruth& t, std::ostream& csv) {
  csv << t.frame << ',' << t.clean << ',' << t.template_name << ',' << (t.has_template ? 1 : 0);
  for (int k = 0; k < kHomographyEntries; ++k) {
    csv << ',' << absl::StrFormat("%.10g", t.homography.val[k]);
  }
  const Photometry& p = t.photometry;
  csv << absl::StrFormat(",%d,%d,%.3f,%.1f,%.2f,%.2f,%.2f,%.2f,%.1f,%.2f,%d,%.3f,%.3f", t.instance,
                         t.template_width_px, t.module_width_px, t.pose.distance_mm,
                         t.pose.tilt_x_deg, t.pose.tilt_y_deg, t.pose.roll_deg,
                         p.gaussian_sigma_px, p.motion_px, p.noise_sigma, p.jpeg_quality,
                         p.light_strength, p.gamma);
  for (int k = 0; k < 4; ++k) csv << ',' << absl::StrFormat("%.10g", t.camera[k]);
  csv << absl::StrFormat(",%.10g,%.10g", t.module_width_mm, t.module_height_mm);
  for (int k = 0; k < 9; ++k) csv << ',' << absl::StrFormat("%.12g", t.rotation.val[k]);
  for (int k = 0; k < 3; ++k) csv << ',' << absl::StrFormat("%.12g", t.translation_mm[k]);
  for (int k = 0; k < 4; ++k) csv << ',' << absl::StrFormat("%.10g", t.fisheye_k[k]);
  csv << ",\"" << t.degradation << "\"\n";
}

// Reads the named columns of one truth line; columns absent from `header` keep their defaults.
class TruthFields {
 public:
  TruthFields(const std::vector<std::string>& header, const std::vector<std::string>& fields)
      : header_(header), fields_(fields) {}

  bool Has(absl::string_view column) const { return Index(column) >= 0; }
  std::string Text(absl::string_view column) const {
    const int i = Index(column);
    return i < 0 ? std::string() : fields_[i];
  }
  // False when the column is present but not a number.
  bool Number(absl::string_view column, double* value) const {
    const int i = Index(column);
    return i < 0 || absl::SimpleAtod(fields_[i], value);
  }
  bool Integer(absl::string_view column, int* value) const {
    const int i = Index(column);
    return i < 0 || absl::SimpleAtoi(fields_[i], value);
  }

 private:
  int Index(absl::string_view column) const {
    for (size_t i = 0; i < header_.size(); ++i) {
      if (header_[i] == column) return static_cast<int>(i);
    }
    return -1;
  }
  const std::vector<std::string>& header_;
  const std::vector<std::string>& fields_;
};

absl::StatusOr<FrameTruth> ParseTruthLine(const std::vector<std::string>& header,
                                          const std::vector<std::string>& fields) {
  if (fields.size() != header.size()) return absl::DataLossError("wrong number of fields");
  const TruthFields f(header, fields);
  for (const char* required : {"frame", "template", "has_template"}) {
    if (!f.Has(required)) return absl::DataLossError(absl::StrCat("no column ", required));
  }
  FrameTruth t;
  t.frame = f.Text("frame");
  t.clean = f.Text("clean");
  t.template_name = f.Text("template");
  t.has_template = f.Text("has_template") == "1";
  bool ok = true;
  for (int k = 0; k < kHomographyEntries; ++k) {
    ok =
        ok && f.Has(kHomographyColumns[k]) && f.Number(kHomographyColumns[k], &t.homography.val[k]);
  }
  Photometry& p = t.photometry;
  ok = ok && f.Integer("instance", &t.instance) &&
       f.Integer("template_width_px", &t.template_width_px) &&
       f.Number("module_width_px", &t.module_width_px) &&
       f.Number("distance_mm", &t.pose.distance_mm) && f.Number("tilt_x_deg", &t.pose.tilt_x_deg) &&
       f.Number("tilt_y_deg", &t.pose.tilt_y_deg) && f.Number("roll_deg", &t.pose.roll_deg) &&
       f.Number("gaussian_sigma_px", &p.gaussian_sigma_px) && f.Number("motion_px", &p.motion_px) &&
       f.Number("noise_sigma", &p.noise_sigma) && f.Integer("jpeg_quality", &p.jpeg_quality) &&
       f.Number("light_strength", &p.light_strength) && f.Number("gamma", &p.gamma);
  for (int k = 0; k < 4; ++k) ok = ok && f.Number(kCameraColumns[k], &t.camera[k]);
  ok = ok && f.Number("module_width_mm", &t.module_width_mm) &&
       f.Number("module_height_mm", &t.module_height_mm);
  for (int k = 0; k < 9; ++k) ok = ok && f.Number(kRotationColumns[k], &t.rotation.val[k]);
  for (int k = 0; k < 3; ++k) ok = ok && f.Number(kTranslationColumns[k], &t.translation_mm[k]);
  for (int k = 0; k < 4; ++k) ok = ok && f.Number(kFisheyeColumns[k], &t.fisheye_k[k]);
  if (!ok) return absl::DataLossError("a number does not parse");
  t.degradation =
      std::string(absl::StripSuffix(absl::StripPrefix(f.Text("degradation"), "\""), "\""));
  return t;
}

}  // namespace

std::string ConditionName(Condition condition) {
  switch (condition) {
    case Condition::kLight:
      return "light";
    case Condition::kScale:
      return "scale";
    case Condition::kBlur:
      return "blur";
  }
  return "unknown";
}

absl::StatusOr<std::vector<NamedImage>> LoadTemplates(const std::string& data_dir,
                                                      const DatasetOptions& options) {
  absl::StatusOr<std::vector<NamedImage>> images = LoadImages(data_dir, options.templates);
  if (!images.ok()) return images.status();
  for (NamedImage& image : *images) {
    image.gray = ResizeToLongSide(image.gray, options.template_long_side_px);
  }
  return images;
}

absl::StatusOr<std::vector<NamedImage>> LoadBackgrounds(const std::string& data_dir,
                                                        const DatasetOptions& options) {
  return LoadImages(data_dir, options.backgrounds);
}

cv::Mat RenderFrame(Condition condition, int index, const std::vector<NamedImage>& templates,
                    const std::vector<NamedImage>& backgrounds, const DatasetOptions& options,
                    FrameTruth* truth, cv::Mat* clean) {
  cv::RNG rng(options.base_seed + kSeedStride * SetIndex(condition) + index);
  const cv::Size frame_size(options.frame_width, options.frame_height);
  const int background = rng.uniform(0, static_cast<int>(backgrounds.size()));
  cv::Mat frame;
  BackgroundCrop(backgrounds[background].gray, frame_size, rng).convertTo(frame, CV_32F);

  const NamedImage& tmpl = templates[index % templates.size()];
  truth->frame = absl::StrFormat("frame_%03d.png", index);
  truth->clean = absl::StrFormat("clean_%03d.png", index);
  truth->template_name = tmpl.name;
  truth->has_template = index < options.positives;
  std::vector<std::string> steps = {absl::StrCat("background ", backgrounds[background].name)};
  if (truth->has_template) {
    const GeometryRange& range = condition == Condition::kScale ? kScalePose : kModeratePose;
    double scale = rng.uniform(range.min_scale, range.max_scale);
    if (condition == Condition::kScale && options.positives > 1) {
      scale =
          range.min_scale + (range.max_scale - range.min_scale) * index / (options.positives - 1.0);
    }
    const double angle = rng.uniform(-range.max_angle_deg, range.max_angle_deg);
    const double tilt = rng.uniform(0.0, range.max_tilt);
    const bool about_x = rng.uniform(0, 2) == 0;
    truth->homography =
        PlaceTemplate(tmpl.gray.size(), scale, angle, tilt, about_x, frame_size, rng);
    Composite(tmpl.gray, truth->homography, &frame);
    steps.push_back(absl::StrFormat("%s scale %.2f rotation %.0f deg tilt %.2f", tmpl.name, scale,
                                    angle, tilt));
  }
  if (clean != nullptr) *clean = Quantize(frame);
  cv::Mat gray;
  switch (condition) {
    case Condition::kLight:
      steps.push_back(ApplyLightField(index % kNumLightModes, rng, &frame));
      steps.push_back(AddNoise(kLightNoise, rng, &frame));
      gray = Quantize(frame);
      break;
    case Condition::kScale: {
      const double gain = Uniform(rng, kScaleGain);
      frame *= gain;
      steps.push_back(absl::StrFormat("gain %.2f", gain));
      steps.push_back(AddNoise(kScaleNoise, rng, &frame));
      gray = Quantize(frame);
      break;
    }
    case Condition::kBlur:
      steps.push_back(ApplyBlur(index, rng, &frame));
      steps.push_back(AddNoise(kBlurNoise, rng, &frame));
      gray = Quantize(frame);
      steps.push_back(JpegRoundTrip(rng, &gray));
      break;
  }
  truth->degradation = absl::StrJoin(steps, "; ");
  return gray;
}

absl::Status WriteDataset(Condition condition, const std::string& folder,
                          const std::vector<NamedImage>& templates,
                          const std::vector<NamedImage>& backgrounds,
                          const DatasetOptions& options) {
  std::error_code error;
  std::filesystem::create_directories(folder + "/templates", error);
  if (error)
    return absl::InternalError(absl::StrCat("cannot create ", folder, ": ", error.message()));
  for (const NamedImage& t : templates) {
    if (!cv::imwrite(folder + "/templates/" + t.name + ".png", t.gray)) {
      return absl::InternalError(absl::StrCat("cannot write template ", t.name));
    }
  }
  std::ofstream csv(folder + "/truth.csv");
  WriteTruthHeader(csv);
  for (int i = 0; i < options.positives + options.negatives; ++i) {
    FrameTruth truth;
    cv::Mat clean;
    const cv::Mat gray = RenderFrame(condition, i, templates, backgrounds, options, &truth, &clean);
    if (!cv::imwrite(folder + "/" + truth.frame, gray) ||
        !cv::imwrite(folder + "/" + truth.clean, clean)) {
      return absl::InternalError(absl::StrCat("cannot write ", folder, "/", truth.frame));
    }
    WriteTruthLine(truth, csv);
  }
  if (!csv) return absl::InternalError(absl::StrCat("cannot write ", folder, "/truth.csv"));
  return absl::OkStatus();
}

absl::StatusOr<Dataset> ReadDataset(const std::string& folder, const std::string& name) {
  Dataset dataset;
  dataset.name = name;
  dataset.folder = folder;
  std::ifstream csv(folder + "/truth.csv");
  if (!csv) return absl::NotFoundError(absl::StrCat("no ", folder, "/truth.csv"));
  std::string line;
  std::getline(csv, line);
  const std::vector<std::string> header = absl::StrSplit(line, ',');
  if (header.empty() || header.back() != "degradation") {
    return absl::DataLossError(absl::StrCat("bad header in ", folder, "/truth.csv: ", line));
  }
  while (std::getline(csv, line)) {
    if (line.empty()) continue;
    // The degradation (last) may hold commas: split off the fields before it only.
    const std::vector<std::string> fields =
        absl::StrSplit(line, absl::MaxSplits(',', static_cast<int>(header.size()) - 1));
    absl::StatusOr<FrameTruth> truth = ParseTruthLine(header, fields);
    if (!truth.ok()) {
      return absl::DataLossError(
          absl::StrCat("bad line in ", folder, "/truth.csv: ", line, " (", truth.status().message(),
                       ")"));
    }
    dataset.frames.push_back(*std::move(truth));
  }
  for (const auto& entry : std::filesystem::directory_iterator(folder + "/templates")) {
    cv::Mat gray = cv::imread(entry.path().string(), cv::IMREAD_GRAYSCALE);
    if (gray.empty())
      return absl::DataLossError(absl::StrCat("cannot read ", entry.path().string()));
    dataset.templates.push_back({entry.path().stem().string(), gray});
  }
  std::sort(dataset.templates.begin(), dataset.templates.end(),
            [](const NamedImage& a, const NamedImage& b) { return a.name < b.name; });
  return dataset;
}


// ------------------------------------------------------------------ envelope sets (issue 8)

namespace {

struct Range {
  double lo;
  double hi;
};

// What each envelope case varies. Widths are ModuleWidthPx in the frame.
struct CaseSpec {
  Range width_px;
  bool spread_widths;       // Spread evenly over the frames (one module each), else at random.
  double max_tilt_deg;      // About each axis, either sign.
  int templates_per_frame;  // 0 (no module), 1, or 2 different ones (env_mixed).
  int min_instances;        // Per template and frame.
  int max_instances;
  bool blur;                // Gaussian (even frames) or motion blur (odd), spread over the ranges.
  bool binned_light;        // Light strength spread over the kLightStrengthEdges bins.
  Range light_strength;     // Else drawn at random from this range (0: a mild global gain).
  Range noise_sigma;
  Range jpeg_quality;
  // Real views (issue 34), spread evenly over the frames; 0 where the case does not vary them.
  Range steep_tilt_deg = {0.0, 0.0};  // About one axis (alternately x and y), either sign.
  Range occluded = {0.0, 0.0};        // Fraction of the face an occluder covers.
  Range in_view = {0.0, 0.0};         // Fraction of the face inside the frame (cut by its edge).
};

// Moderate photometry that every frame gets: sensor noise and a light JPEG.
constexpr Range kModerateNoise = {1.0, 2.5};
constexpr Range kModerateJpeg = {85.0, 95.0};
// env_blur's ranges (the issue's: Gaussian sigma up to 3.5, motion up to 21 px, noise up to 5,
// JPEG quality down to 75).
constexpr Range kEnvGaussianSigma = {1.0, 3.5};
constexpr Range kEnvMotionPx = {7.0, 21.0};
constexpr Range kEnvBlurNoise = {2.0, 5.0};
constexpr Range kEnvBlurJpeg = {75.0, 90.0};
// Global gamma of the light fields (env_light; env_none takes a milder one).
constexpr Range kEnvGamma = {0.7, 1.5};
constexpr Range kMildGamma = {0.8, 1.25};
// Frames without a light field get a global gain in this range.
constexpr Range kMildGain = {0.85, 1.15};
// Tilt of the cases that do not vary it.
constexpr double kModerateTiltDeg = 20.0;
constexpr double kFullTiltDeg = 45.0;
// env_fisheye's tilt about each axis, either sign.
constexpr double kFisheyeTiltDeg = 30.0;
constexpr Range kNoLight = {0.0, 0.0};
// The real views of issue 34: the steep tilt (the other axis stays within a few degrees), the
// share of the face an occluder hides, the share of a face cut by the frame's edge in view.
constexpr Range kNoTilt = {0.0, 0.0};
constexpr Range kEnvSteepTilt = {50.0, 75.0};
constexpr double kSteepOtherAxisDeg = 5.0;
constexpr Range kEnvOccluded = {0.30, 0.60};
constexpr Range kEnvInView = {0.35, 0.70};

CaseSpec SpecOf(EnvelopeCase c) {
  // width, spread, tilt, templates, instances, blur, binned light, light, noise, jpeg
  switch (c) {
    case EnvelopeCase::kNear:
      return {{150, 400}, true, kModerateTiltDeg, 1, 1, 1, false, false, kNoLight, kModerateNoise,
              kModerateJpeg};
    case EnvelopeCase::kFar:
      return {{64, 165}, true, kModerateTiltDeg, 1, 1, 1, false, false, kNoLight, kModerateNoise,
              kModerateJpeg};
    case EnvelopeCase::kTilt:
      return {{150, 300}, false, kFullTiltDeg, 1, 1, 1, false, false, kNoLight, kModerateNoise,
              kModerateJpeg};
    case EnvelopeCase::kBlur:
      return {{150, 300}, false, kModerateTiltDeg, 1, 1, 1, true, false, kNoLight, kEnvBlurNoise,
              kEnvBlurJpeg};
    case EnvelopeCase::kLight:
      return {{150, 300}, false, kModerateTiltDeg, 1, 1, 1, false, true, kNoLight, kModerateNoise,
              kModerateJpeg};
    case EnvelopeCase::kMulti:
      return {{100, 220}, false, kModerateTiltDeg, 1, 2, 4, false, false, kNoLight,
              kModerateNoise, kModerateJpeg};
    case EnvelopeCase::kMixed:
      return {{100, 220}, false, kModerateTiltDeg, 2, 1, 2, false, false, kNoLight,
              kModerateNoise, kModerateJpeg};
    case EnvelopeCase::kFisheye:  // Widths in raw frame pixels, as the lens shows the module.
      return {{120, 300}, false, kFisheyeTiltDeg, 1, 1, 1, false, false, kNoLight, kModerateNoise,
              kModerateJpeg};
    case EnvelopeCase::kOccluded:
      return {{150, 300}, false, kModerateTiltDeg, 1, 1, 1, false, false, kNoLight,
              kModerateNoise, kModerateJpeg, kNoTilt, kEnvOccluded, kNoLight};
    case EnvelopeCase::kEdge:
      return {{200, 400}, false, kModerateTiltDeg, 1, 1, 1, false, false, kNoLight,
              kModerateNoise, kModerateJpeg, kNoTilt, kNoLight, kEnvInView};
    case EnvelopeCase::kSteep:
      return {{180, 320}, false, kSteepOtherAxisDeg, 1, 1, 1, false, false, kNoLight,
              kModerateNoise, kModerateJpeg, kEnvSteepTilt, kNoLight, kNoLight};
    case EnvelopeCase::kPlain:
      return {{150, 300}, false, kModerateTiltDeg, 1, 1, 1, false, false, kNoLight,
              kModerateNoise, kModerateJpeg};
    case EnvelopeCase::kNone:
    default:
      return {{0, 0}, false, 0.0, 0, 0, 0, false, false, {0.0, 0.8}, kModerateNoise,
              kModerateJpeg};
  }
}

// Light field shapes (env_light, env_none): shadow band width, spotlight sigma, edge softness.
constexpr Range kEnvBandWidthPx = {60.0, 160.0};
constexpr Range kEnvSpotSigmaPx = {120.0, 260.0};
constexpr double kEnvBandSoftnessPx = 8.0;

// Placement: pixels kept free at the frame edge and between modules (as a fraction of the
// module's own extent), tries per width, and the shrink applied when no place is found.
constexpr double kEnvMarginPx = 8.0;
constexpr double kEnvGapFactor = 1.15;
constexpr int kPlacementTries = 300;
constexpr double kPlacementShrink = 0.9;
// Fixed-point iterations solving the distance for a module width.
constexpr int kDistanceIterations = 8;
// Faces are warped onto a canvas this many times finer than the frame, then area-averaged.
constexpr int kSupersample = 2;
// Faces larger than this many texture pixels per canvas pixel are first area-reduced.
constexpr double kMaxTextureOversampling = 1.5;
constexpr double kDegreesPerRadian = 180.0 / kPi;

double Draw(cv::RNG& rng, Range r) { return r.lo < r.hi ? rng.uniform(r.lo, r.hi) : r.lo; }

// Value `k` of `n` spread evenly over [lo, hi].
double Spread(Range r, int k, int n) { return n > 1 ? r.lo + (r.hi - r.lo) * k / (n - 1.0) : r.lo; }

// Maps pixel-centre coordinates of an image of size `from` onto an image of size `to` showing
// the same picture (cv::resize's convention).
cv::Matx33d ResizeMap(cv::Size from, cv::Size to) {
  const double sx = static_cast<double>(to.width) / from.width;
  const double sy = static_cast<double>(to.height) / from.height;
  return cv::Matx33d(sx, 0, 0.5 * sx - 0.5, 0, sy, 0.5 * sy - 0.5, 0, 0, 1);
}

cv::Matx33d Translation(double dx, double dy) { return cv::Matx33d(1, 0, dx, 0, 1, dy, 0, 0, 1); }

cv::Size TemplateSize(const cv::Mat& face, int width) {
  return cv::Size(width, std::max(1, static_cast<int>(std::lround(
                                         static_cast<double>(width) * face.rows / face.cols))));
}

bool InsideFrame(absl::Span<const cv::Point2d> outline, cv::Size frame) {
  for (const cv::Point2d& p : outline) {
    if (p.x < kEnvMarginPx || p.y < kEnvMarginPx || p.x > frame.width - 1 - kEnvMarginPx ||
        p.y > frame.height - 1 - kEnvMarginPx) {
      return false;
    }
  }
  return true;
}

// `outline` grown about its centroid by `factor`.
std::vector<cv::Point2d> Grown(absl::Span<const cv::Point2d> outline, double factor) {
  const cv::Point2d c = PolygonCentroid(outline);
  std::vector<cv::Point2d> out;
  for (const cv::Point2d& p : outline) out.push_back(c + (p - c) * factor);
  return out;
}

bool ClearOf(absl::Span<const cv::Point2d> outline,
             const std::vector<std::vector<cv::Point2d>>& taken) {
  const std::vector<cv::Point2d> grown = Grown(outline, kEnvGapFactor);
  for (const std::vector<cv::Point2d>& other : taken) {
    if (ConvexIoU(grown, Grown(other, kEnvGapFactor)) > 0.0) return false;
  }
  return true;
}

// The distance at which the module, in `pose` otherwise, is `width_px` wide.
double DistanceForWidth(const EnvelopeOptions& o, ModulePose pose, cv::Size template_size,
                        double width_px) {
  double distance = o.camera.focal_px * o.module.width_mm / width_px;
  for (int k = 0; k < kDistanceIterations; ++k) {
    pose.distance_mm = distance;
    distance *= ModuleWidthPx(ModuleHomography(o.camera, o.module, pose, template_size),
                              template_size) /
                width_px;
  }
  return distance;
}

struct Placement {
  ModulePose pose;
  cv::Matx33d homography;
  std::vector<cv::Point2d> outline;  // Frame pixels.
};

// How a module is placed: its tilt (at random up to max_tilt_deg about each axis, or
// steep_tilt_deg about one axis), and either inside the frame or with in_view_fraction of its
// face in view (within kInViewTolerance).
struct PlacementSpec {
  double width_px = 0.0;
  double max_tilt_deg = 0.0;
  double steep_tilt_deg = 0.0;  // 0: none.
  bool steep_about_x = false;
  double in_view_fraction = 0.0;  // 0: inside the frame.
};
constexpr double kInViewTolerance = 0.02;
// Bisection steps moving a module across the frame's edge to its in-view fraction.
constexpr int kInViewSteps = 30;

// Moves the module of `p` (centre, pose otherwise as drawn) along a random direction out of the
// frame until `fraction` of its face stays in view; false when none does.
bool CutByEdge(const EnvelopeOptions& o, cv::Size template_size, double fraction, cv::RNG& rng,
               Placement* p) {
  const cv::Size frame = o.camera.frame;
  const double theta = rng.uniform(0.0, 2.0 * kPi);
  const cv::Point2d start = p->pose.center_px;
  const cv::Point2d direction(std::cos(theta), std::sin(theta));
  const auto place = [&](double t) {
    p->pose.center_px = start + direction * t;
    p->homography = ModuleHomography(o.camera, o.module, p->pose, template_size);
    p->outline = MapPoints(p->homography, RectangleOutline(template_size));
    return InFrameFraction(p->outline, frame);
  };
  double lo = 0.0;
  double hi = std::hypot(frame.width, frame.height);
  if (place(lo) < fraction || place(hi) > fraction) return false;
  for (int step = 0; step < kInViewSteps; ++step) {
    const double mid = 0.5 * (lo + hi);
    (place(mid) > fraction ? lo : hi) = mid;
  }
  return std::abs(place(0.5 * (lo + hi)) - fraction) < kInViewTolerance;
}

// A pose showing the module about `width_px` wide (narrower when it does not fit), inside the
// frame (or cut by its edge as asked) and clear of the `taken` outlines.
Placement PlaceModule(const EnvelopeOptions& o, cv::Size template_size, PlacementSpec spec,
                      const std::vector<std::vector<cv::Point2d>>& taken, cv::RNG& rng) {
  const cv::Size frame = o.camera.frame;
  Placement p;
  for (;; spec.width_px *= kPlacementShrink) {
    for (int attempt = 0; attempt < kPlacementTries; ++attempt) {
      p.pose.tilt_x_deg = rng.uniform(-spec.max_tilt_deg, spec.max_tilt_deg);
      p.pose.tilt_y_deg = rng.uniform(-spec.max_tilt_deg, spec.max_tilt_deg);
      if (spec.steep_tilt_deg > 0.0) {
        const double steep = rng.uniform(0, 2) == 0 ? spec.steep_tilt_deg : -spec.steep_tilt_deg;
        (spec.steep_about_x ? p.pose.tilt_x_deg : p.pose.tilt_y_deg) = steep;
      }
      p.pose.roll_deg = rng.uniform(-180.0, 180.0);
      p.pose.center_px = {rng.uniform(0.0, frame.width - 1.0),
                          rng.uniform(0.0, frame.height - 1.0)};
      // A steep module is as far as it would be that wide without its steep tilt (its width
      // tilted about y would be foreshortened).
      ModulePose sized = p.pose;
      if (spec.steep_tilt_deg > 0.0) {
        (spec.steep_about_x ? sized.tilt_x_deg : sized.tilt_y_deg) = 0.0;
      }
      p.pose.distance_mm = DistanceForWidth(o, sized, template_size, spec.width_px);
      p.homography = ModuleHomography(o.camera, o.module, p.pose, template_size);
      p.outline = MapPoints(p.homography, RectangleOutline(template_size));
      if (!InsideFrame(p.outline, frame) || !ClearOf(p.outline, taken)) continue;
      if (spec.in_view_fraction > 0.0 &&
          !CutByEdge(o, template_size, spec.in_view_fraction, rng, &p)) {
        continue;
      }
      return p;
    }
  }
}

// An object in front of the module hiding `fraction` of its face (frame pixels): a rectangle
// of a random orientation, 0.6-1.5 times the module's diameter long and wide, slid along its
// short axis until it covers that share of `outline`.
std::vector<cv::Point2d> PlaceOccluder(absl::Span<const cv::Point2d> outline, double fraction,
                                       cv::RNG& rng) {
  constexpr Range kOccluderSize = {0.6, 1.5};
  const double diameter = PolygonDiameter(outline);
  const double area = std::abs(SignedArea(outline));
  const cv::Point2d centre = PolygonCentroid(outline);
  const double theta = rng.uniform(0.0, 2.0 * kPi);
  const cv::Point2d across(std::cos(theta), std::sin(theta));
  const cv::Point2d along(-across.y, across.x);
  const double half_length = 0.5 * diameter * Draw(rng, kOccluderSize) + 0.5 * diameter;
  const double half_width = 0.5 * diameter * Draw(rng, kOccluderSize);
  const double shift_along = rng.uniform(-0.2, 0.2) * diameter;
  std::vector<cv::Point2d> occluder;
  const auto place = [&](double t) {
    const cv::Point2d c = centre + across * t + along * shift_along;
    occluder = {c - across * half_width - along * half_length,
                c + across * half_width - along * half_length,
                c + across * half_width + along * half_length,
                c - across * half_width + along * half_length};
    return ConvexIntersectionArea(outline, occluder) / area;
  };
  double lo = 0.0;  // Covers the most here (or all), and nothing at hi.
  double hi = half_width + diameter;
  for (int step = 0; step < kInViewSteps; ++step) {
    const double mid = 0.5 * (lo + hi);
    (place(mid) > fraction ? lo : hi) = mid;
  }
  place(0.5 * (lo + hi));
  return occluder;
}

// Paints `occluder` (frame pixels, anti-aliased edges) onto `frame` (CV_32F): every second one
// shows a crop of the photograph `texture`, the others a flat coat with a soft shading.
void PaintOccluder(absl::Span<const cv::Point2d> occluder, const cv::Mat& texture, bool textured,
                   cv::RNG& rng, cv::Mat* frame) {
  cv::Mat paint;
  if (textured) {
    BackgroundCrop(texture, frame->size(), rng).convertTo(paint, CV_32F);
  } else {
    cv::Mat ramp = Projection(frame->size(), rng.uniform(0.0, 2.0 * kPi));
    cv::normalize(ramp, ramp, 0.0, 1.0, cv::NORM_MINMAX);
    const double level = rng.uniform(40.0, 215.0);
    paint = level + (ramp - 0.5) * rng.uniform(10.0, 40.0);
  }
  cv::Mat mask = cv::Mat::zeros(frame->size() * kSupersample, CV_8U);
  std::vector<cv::Point> polygon;
  for (const cv::Point2d& p : occluder) {
    polygon.emplace_back(cvRound((p.x + 0.5) * kSupersample - 0.5),
                         cvRound((p.y + 0.5) * kSupersample - 0.5));
  }
  cv::fillConvexPoly(mask, polygon, cv::Scalar(255), cv::LINE_AA);
  cv::Mat coverage;
  mask.convertTo(coverage, CV_32F, 1.0 / 255.0);
  cv::resize(coverage, coverage, frame->size(), 0, 0, cv::INTER_AREA);
  *frame = frame->mul(1.0 - coverage) + paint.mul(coverage);
}

// Gradient + spotlight + shadow band of strength s: gain = (1 - s max(ramp, band)) (1 + s spot),
// ramp rising 0 -> 1 across the frame, band 1 inside a soft-edged shadow band, spot a Gaussian
// spotlight peaking at 1; so the darkest light is 1 - s and the brightest 1 + s of the unlit
// level. Then a global gamma (gray = 255 (gray / 255)^gamma).
std::string ApplyEnvelopeLight(double strength, double gamma, cv::RNG& rng, cv::Mat* frame) {
  const cv::Size size = frame->size();
  cv::Mat ramp = Projection(size, rng.uniform(0.0, 2.0 * kPi));
  cv::normalize(ramp, ramp, 0.0, 1.0, cv::NORM_MINMAX);
  const double band_theta = rng.uniform(0.0, kPi);
  cv::Mat across = Projection(size, band_theta);
  double lo = 0.0;
  double hi = 0.0;
  cv::minMaxLoc(across, &lo, &hi);
  const double band_centre = rng.uniform(lo, hi);
  const double band_width = Draw(rng, kEnvBandWidthPx);
  cv::Mat band = cv::Mat::zeros(size, CV_32F);
  const cv::Mat inside = cv::abs(across - band_centre) < band_width / 2.0;  // 255 inside.
  band.setTo(1.0, inside);
  cv::GaussianBlur(band, band, cv::Size(), kEnvBandSoftnessPx);
  const cv::Point2d spot(rng.uniform(0.0, size.width - 1.0), rng.uniform(0.0, size.height - 1.0));
  const double sigma = Draw(rng, kEnvSpotSigmaPx);
  cv::Mat gain(size, CV_32F);
  for (int y = 0; y < size.height; ++y) {
    const float* r = ramp.ptr<float>(y);
    const float* b = band.ptr<float>(y);
    float* g = gain.ptr<float>(y);
    for (int x = 0; x < size.width; ++x) {
      const double d2 = (x - spot.x) * (x - spot.x) + (y - spot.y) * (y - spot.y);
      const double lit = 1.0 + strength * std::exp(-d2 / (2.0 * sigma * sigma));
      g[x] = static_cast<float>((1.0 - strength * std::max(r[x], b[x])) * lit);
    }
  }
  *frame = frame->mul(gain);
  cv::Mat normalised = cv::max(*frame / kMaxGray, 0.0);
  cv::pow(normalised, gamma, normalised);
  *frame = normalised * kMaxGray;
  return absl::StrFormat(
      "light strength %.2f (band %.0f px at %.0f deg, spot sigma %.0f px at (%.0f, %.0f)), "
      "gamma %.2f",
      strength, band_width, band_theta * kDegreesPerRadian, sigma, spot.x, spot.y, gamma);
}

// Light strength of frame `index` of env_light: each bin gets an equal share of the frames.
double BinnedStrength(int index, int frames) {
  constexpr int kBins = static_cast<int>(std::size(kLightStrengthEdges)) - 1;
  const int per_bin = std::max(1, frames / kBins);
  const int bin = std::min(kBins - 1, index / per_bin);
  const int k = index - bin * per_bin;
  // Evenly inside [lo, hi): the last bin reaches its upper edge.
  const Range r = {kLightStrengthEdges[bin], kLightStrengthEdges[bin + 1]};
  return bin == kBins - 1 ? Spread(r, k, per_bin) : r.lo + (r.hi - r.lo) * k / per_bin;
}

// Light, blur, noise (and the JPEG of the caller) of one frame; fills `photometry`.
std::vector<std::string> Degrade(const CaseSpec& spec, int index, int frames, cv::RNG& rng,
                                 cv::Mat* frame, Photometry* photometry) {
  std::vector<std::string> steps;
  Photometry& p = *photometry;
  if (spec.binned_light || spec.light_strength.hi > 0.0) {
    p.light_strength = spec.binned_light ? BinnedStrength(index, frames)
                                         : Draw(rng, spec.light_strength);
    p.gamma = Draw(rng, spec.binned_light ? kEnvGamma : kMildGamma);
    steps.push_back(ApplyEnvelopeLight(p.light_strength, p.gamma, rng, frame));
  } else {
    const double gain = Draw(rng, kMildGain);
    *frame *= gain;
    steps.push_back(absl::StrFormat("gain %.2f", gain));
  }
  if (spec.blur && index % 2 == 0) {
    p.gaussian_sigma_px = Spread(kEnvGaussianSigma, index / 2, (frames + 1) / 2);
    GaussianBlurFrame(p.gaussian_sigma_px, frame);
    steps.push_back(absl::StrFormat("gaussian blur sigma %.2f px", p.gaussian_sigma_px));
  } else if (spec.blur) {
    const int length = static_cast<int>(std::lround(Spread(kEnvMotionPx, index / 2, frames / 2)));
    const double theta = rng.uniform(0.0, kPi);
    p.motion_px = length;
    MotionBlurFrame(length, theta, frame);
    steps.push_back(absl::StrFormat("motion blur %d px at %.0f deg", length,
                                    theta * kDegreesPerRadian));
  }
  p.noise_sigma = Draw(rng, spec.noise_sigma);
  steps.push_back(AddNoise(p.noise_sigma, rng, frame));
  p.jpeg_quality = static_cast<int>(std::lround(Draw(rng, spec.jpeg_quality)));
  return steps;
}

// Which textures frame `index` shows, and how many instances of each.
std::vector<std::pair<int, int>> FrameContent(const CaseSpec& spec, int index, int textures) {
  std::vector<std::pair<int, int>> content;
  if (spec.templates_per_frame == 0) return content;
  const int first = index % textures;
  const int span = spec.max_instances - spec.min_instances + 1;
  if (spec.templates_per_frame == 1) {
    content.emplace_back(first, spec.min_instances + index % span);
    return content;
  }
  // Two different textures; their instance counts run through every combination.
  const int second = (first + 1 + (index / textures) % (textures - 1)) % textures;
  content.emplace_back(first, spec.min_instances + index % span);
  content.emplace_back(second, spec.min_instances + (index / span) % span);
  return content;
}

}  // namespace

cv::Mat CropToAspect(const cv::Mat& photo, const ModuleGeometry& module) {
  const double aspect = module.width_mm / module.height_mm;
  int w = photo.cols;
  int h = static_cast<int>(std::lround(w / aspect));
  if (h > photo.rows) {
    h = photo.rows;
    w = static_cast<int>(std::lround(h * aspect));
  }
  return photo(cv::Rect((photo.cols - w) / 2, (photo.rows - h) / 2, w, h)).clone();
}

void CompositeFace(const cv::Mat& face, cv::Size template_size, const cv::Matx33d& homography,
                   cv::Mat* frame) {
  const cv::Matx33d to_canvas = ResizeMap(frame->size(), frame->size() * kSupersample);
  cv::Matx33d face_to_canvas =
      to_canvas * homography * ResizeMap(face.size(), template_size);
  const std::vector<cv::Point2d> outline = MapPoints(face_to_canvas, RectangleOutline(face.size()));
  // Reduce the face first where it has far more pixels than the canvas area it covers.
  const double ratio = PolygonDiameter(RectangleOutline(face.size())) / PolygonDiameter(outline);
  cv::Mat texture;
  face.convertTo(texture, CV_32F);
  if (ratio > kMaxTextureOversampling) {
    const cv::Size reduced(std::max(2, cvRound(face.cols * kMaxTextureOversampling / ratio)),
                           std::max(2, cvRound(face.rows * kMaxTextureOversampling / ratio)));
    cv::resize(texture, texture, reduced, 0, 0, cv::INTER_AREA);
    face_to_canvas = face_to_canvas * ResizeMap(reduced, face.size());
  }
  // The canvas region of the module, on whole frame pixels.
  cv::Rect2d box = cv::boundingRect(std::vector<cv::Point2f>(outline.begin(), outline.end()));
  const int x0 = std::max(0, static_cast<int>(std::floor(box.x / kSupersample)) - 1);
  const int y0 = std::max(0, static_cast<int>(std::floor(box.y / kSupersample)) - 1);
  const int x1 = std::min(frame->cols, static_cast<int>(std::ceil(box.br().x / kSupersample)) + 2);
  const int y1 = std::min(frame->rows, static_cast<int>(std::ceil(box.br().y / kSupersample)) + 2);
  if (x1 <= x0 || y1 <= y0) return;
  const cv::Rect roi(x0, y0, x1 - x0, y1 - y0);
  const cv::Matx33d to_roi =
      Translation(-x0 * kSupersample, -y0 * kSupersample) * face_to_canvas;
  const cv::Size canvas = roi.size() * kSupersample;
  cv::Mat warped;
  cv::Mat mask;
  cv::warpPerspective(texture, warped, cv::Mat(to_roi), canvas, cv::INTER_LINEAR,
                      cv::BORDER_CONSTANT, 0);
  cv::warpPerspective(cv::Mat::ones(texture.size(), CV_32F), mask, cv::Mat(to_roi), canvas,
                      cv::INTER_LINEAR, cv::BORDER_CONSTANT, 0);
  cv::resize(warped, warped, roi.size(), 0, 0, cv::INTER_AREA);
  cv::resize(mask, mask, roi.size(), 0, 0, cv::INTER_AREA);
  cv::Mat target = (*frame)(roi);
  cv::Mat blended = target.mul(1.0 - mask) + warped;
  blended.copyTo(target);
}

std::string EnvelopeCaseName(EnvelopeCase envelope_case) {
  switch (envelope_case) {
    case EnvelopeCase::kNear:
      return "env_near";
    case EnvelopeCase::kFar:
      return "env_far";
    case EnvelopeCase::kTilt:
      return "env_tilt";
    case EnvelopeCase::kBlur:
      return "env_blur";
    case EnvelopeCase::kLight:
      return "env_light";
    case EnvelopeCase::kMulti:
      return "env_multi";
    case EnvelopeCase::kMixed:
      return "env_mixed";
    case EnvelopeCase::kNone:
      return "env_none";
    case EnvelopeCase::kFisheye:
      return "env_fisheye";
    case EnvelopeCase::kOccluded:
      return "env_occluded";
    case EnvelopeCase::kEdge:
      return "env_edge";
    case EnvelopeCase::kSteep:
      return "env_steep";
    case EnvelopeCase::kPlain:
      return "env_plain";
  }
  return "unknown";
}

absl::StatusOr<EnvelopeCase> ParseEnvelopeCase(absl::string_view name) {
  for (EnvelopeCase c : kAllEnvelopeCases) {
    if (EnvelopeCaseName(c) == name) return c;
  }
  return absl::InvalidArgumentError(absl::StrCat("unknown envelope set ", name));
}

cv::Matx33d CameraModel::Intrinsics() const {
  return cv::Matx33d(focal_px, 0, (frame.width - 1) / 2.0, 0, focal_px, (frame.height - 1) / 2.0,
                     0, 0, 1);
}

cv::Matx33d ModuleRotation(const ModulePose& pose) {
  const double ax = pose.tilt_x_deg / kDegreesPerRadian;
  const double ay = pose.tilt_y_deg / kDegreesPerRadian;
  const double az = pose.roll_deg / kDegreesPerRadian;
  const cv::Matx33d rx(1, 0, 0, 0, std::cos(ax), -std::sin(ax), 0, std::sin(ax), std::cos(ax));
  const cv::Matx33d ry(std::cos(ay), 0, std::sin(ay), 0, 1, 0, -std::sin(ay), 0, std::cos(ay));
  const cv::Matx33d rz(std::cos(az), -std::sin(az), 0, std::sin(az), std::cos(az), 0, 0, 0, 1);
  return rz * ry * rx;
}

cv::Vec3d ModuleTranslation(const CameraModel& camera, const ModulePose& pose) {
  const cv::Vec3d ray =
      camera.Intrinsics().inv() * cv::Vec3d(pose.center_px.x, pose.center_px.y, 1.0);
  return ray * (pose.distance_mm / ray[2]);
}

cv::Matx33d PlaneHomography(const cv::Matx33d& k, const ModuleGeometry& module,
                            const cv::Matx33d& r, const cv::Vec3d& t, cv::Size template_size) {
  // Template pixel centres -> module millimetres: the pixels tile the face edge to edge.
  const double sx = module.width_mm / template_size.width;
  const double sy = module.height_mm / template_size.height;
  const cv::Matx33d to_module(sx, 0, 0.5 * sx - module.width_mm / 2.0, 0, sy,
                              0.5 * sy - module.height_mm / 2.0, 0, 0, 1);
  const cv::Matx33d plane(r(0, 0), r(0, 1), t[0], r(1, 0), r(1, 1), t[1], r(2, 0), r(2, 1), t[2]);
  cv::Matx33d h = k * plane * to_module;
  return h * (1.0 / h(2, 2));
}

cv::Matx33d ModuleHomography(const CameraModel& camera, const ModuleGeometry& module,
                             const ModulePose& pose, cv::Size template_size) {
  return PlaneHomography(camera.Intrinsics(), module, ModuleRotation(pose),
                         ModuleTranslation(camera, pose), template_size);
}

double ModuleWidthPx(const cv::Matx33d& homography, cv::Size template_size) {
  const std::vector<cv::Point2d> p = MapPoints(homography, RectangleOutline(template_size));
  return 0.5 * (cv::norm(p[1] - p[0]) + cv::norm(p[2] - p[3]));
}

absl::StatusOr<std::vector<ModuleTexture>> LoadModuleTextures(const std::string& data_dir,
                                                              const EnvelopeOptions& options) {
  absl::StatusOr<std::vector<NamedImage>> photos = LoadImages(data_dir, options.textures);
  if (!photos.ok()) return photos.status();
  std::vector<ModuleTexture> out;
  for (const NamedImage& photo : *photos) {
    out.push_back({photo.name, CropToAspect(photo.gray, options.module)});
  }
  return out;
}

namespace {

// The plates of env_plain, millimetres on a face of the module's size drawn at this many pixels
// per millimetre: the rim's width, the bolts' inset and radius, the logo's and the label's
// widths.
constexpr double kPlatePxPerMm = 3.0;
constexpr double kPlateRimMm = 12.0;
constexpr double kPlateBoltInsetMm = 28.0;
constexpr double kPlateBoltRadiusMm = 9.0;
constexpr double kPlateLogoMm = 90.0;
constexpr double kPlateLabelWidthMm = 150.0;
constexpr double kPlateLabelHeightMm = 45.0;

// `image` resized to `width` px wide (its aspect kept) and pasted with its top-left at `at`.
void Paste(const cv::Mat& image, int width, cv::Point at, cv::Mat* plate) {
  const int height = std::max(1, cvRound(static_cast<double>(width) * image.rows / image.cols));
  cv::Mat resized;
  cv::resize(image, resized, cv::Size(width, height), 0, 0, cv::INTER_AREA);
  const cv::Rect box = cv::Rect(at, resized.size()) & cv::Rect(0, 0, plate->cols, plate->rows);
  resized(cv::Rect(0, 0, box.width, box.height)).copyTo((*plate)(box));
}

// Plate `k`: its coat, rim and bolts, the logo and the label (a strip of `text`).
cv::Mat DrawPlate(int k, const cv::Mat& logo, const cv::Mat& text,
                  const ModuleGeometry& module) {
  const auto px = [](double mm) { return static_cast<int>(std::lround(mm * kPlatePxPerMm)); };
  const cv::Size size(px(module.width_mm), px(module.height_mm));
  const double coat = 95.0 + 30.0 * k;  // Each plate its own coat.
  cv::Mat shade = Projection(size, 0.7 + 1.3 * k);
  cv::normalize(shade, shade, -12.0, 12.0, cv::NORM_MINMAX);
  cv::Mat plate32 = coat + shade;
  cv::Mat plate;
  plate32.convertTo(plate, CV_8U);
  const cv::Scalar rim(k % 2 == 0 ? coat - 55.0 : coat + 55.0);
  const int rim_px = px(kPlateRimMm);
  cv::rectangle(plate, cv::Rect(0, 0, size.width, size.height), rim, 2 * rim_px);
  cv::rectangle(plate, cv::Rect(rim_px, rim_px, size.width - 2 * rim_px, size.height - 2 * rim_px),
                cv::Scalar(coat - 25.0), 2, cv::LINE_AA);
  const int inset = px(kPlateBoltInsetMm);
  for (const cv::Point c : {cv::Point(inset, inset), cv::Point(size.width - inset, inset),
                            cv::Point(size.width - inset, size.height - inset),
                            cv::Point(inset, size.height - inset)}) {
    cv::circle(plate, c, px(kPlateBoltRadiusMm), cv::Scalar(60), cv::FILLED, cv::LINE_AA);
    cv::circle(plate, c, px(kPlateBoltRadiusMm * 0.6), cv::Scalar(200), cv::FILLED, cv::LINE_AA);
    // A hex socket, turned per plate and bolt.
    const double turn = 0.4 * k + 0.01 * c.x;
    std::vector<cv::Point> hex;
    for (int v = 0; v < 6; ++v) {
      const double a = turn + v * kPi / 3.0;
      hex.emplace_back(c.x + cvRound(px(kPlateBoltRadiusMm * 0.35) * std::cos(a)),
                       c.y + cvRound(px(kPlateBoltRadiusMm * 0.35) * std::sin(a)));
    }
    cv::fillConvexPoly(plate, hex, cv::Scalar(40), cv::LINE_AA);
  }
  // Logo and label on either side, which side and how high per plate.
  const int logo_x = k % 2 == 0 ? px(45.0) : size.width - px(45.0 + kPlateLogoMm);
  const int label_x = k % 2 == 0 ? size.width - px(45.0 + kPlateLabelWidthMm) : px(45.0);
  Paste(logo, px(kPlateLogoMm), cv::Point(logo_x, px(60.0 + 25.0 * (k % 3))), &plate);
  const int label_y = px(150.0 - 40.0 * (k % 3));
  const cv::Rect label(label_x, label_y, px(kPlateLabelWidthMm), px(kPlateLabelHeightMm));
  cv::rectangle(plate, label, cv::Scalar(235), cv::FILLED);
  // The label's print: a strip of the page, a different one per plate.
  const int strip_h = text.cols * label.height / label.width;
  const int strip_y = std::min(text.rows - strip_h, (k + 1) * text.rows / 6);
  cv::Mat strip = text(cv::Rect(0, std::max(0, strip_y), text.cols, strip_h));
  cv::Mat printed;
  cv::resize(strip, printed, label.size() - cv::Size(px(8.0), px(8.0)), 0, 0, cv::INTER_AREA);
  // Dark print on the light label, whatever the page's polarity.
  if (cv::mean(printed)[0] < 128.0) printed = 255 - printed;
  cv::Mat print_area = plate(cv::Rect(label.tl() + cv::Point(px(4.0), px(4.0)), printed.size()));
  cv::min(print_area, printed, print_area);
  return plate;
}

}  // namespace

absl::StatusOr<std::vector<ModuleTexture>> LoadPlainPlates(const std::string& data_dir,
                                                           const EnvelopeOptions& options) {
  absl::StatusOr<std::vector<NamedImage>> logos = LoadImages(data_dir, options.logos);
  if (!logos.ok()) return logos.status();
  absl::StatusOr<std::vector<NamedImage>> text = LoadImages(data_dir, {options.label_text});
  if (!text.ok()) return text.status();
  std::vector<ModuleTexture> out;
  for (int k = 0; k < static_cast<int>(logos->size()); ++k) {
    out.push_back({absl::StrCat("plate-", (*logos)[k].name),
                   DrawPlate(k, (*logos)[k].gray, text->front().gray, options.module)});
  }
  return out;
}

absl::StatusOr<std::vector<ModuleTexture>> LoadEnvelopeFaces(EnvelopeCase envelope_case,
                                                             const std::string& data_dir,
                                                             const EnvelopeOptions& options) {
  return envelope_case == EnvelopeCase::kPlain ? LoadPlainPlates(data_dir, options)
                                               : LoadModuleTextures(data_dir, options);
}

absl::StatusOr<std::vector<NamedImage>> CrowdTemplates(const std::string& data_dir, int count,
                                                       const EnvelopeOptions& options) {
  constexpr int kMinWidthPx = 160;
  constexpr int kMaxWidthPx = 480;
  for (const std::string& c : options.crowd) {
    for (const auto* shown : {&options.textures, &options.backgrounds}) {
      if (std::find(shown->begin(), shown->end(), c) != shown->end()) {
        return absl::InvalidArgumentError(absl::StrCat(c, " is shown in the frames"));
      }
    }
  }
  absl::StatusOr<std::vector<NamedImage>> photographs = LoadImages(data_dir, options.crowd);
  if (!photographs.ok()) return photographs.status();
  const double aspect = options.module.height_mm / options.module.width_mm;
  cv::RNG rng(options.base_seed + 7);
  std::vector<NamedImage> crowd;
  for (int k = 0; k < count && !photographs->empty(); ++k) {
    const cv::Mat& photo = (*photographs)[k % photographs->size()].gray;
    const int widest = std::min(photo.cols, static_cast<int>(photo.rows / aspect));
    const int width = std::min(widest, rng.uniform(kMinWidthPx, kMaxWidthPx + 1));
    const int height = static_cast<int>(std::lround(width * aspect));
    const cv::Rect crop(rng.uniform(0, photo.cols - width + 1),
                        rng.uniform(0, photo.rows - height + 1), width, height);
    crowd.push_back({absl::StrCat("crowd-", k), photo(crop).clone()});
  }
  return crowd;
}

absl::StatusOr<std::vector<NamedImage>> LoadEnvelopeBackgrounds(const std::string& data_dir,
                                                                const EnvelopeOptions& options) {
  for (const std::string& b : options.backgrounds) {
    if (std::find(options.textures.begin(), options.textures.end(), b) != options.textures.end()) {
      return absl::InvalidArgumentError(absl::StrCat(b, " is both a texture and a background"));
    }
  }
  return LoadImages(data_dir, options.backgrounds);
}

int EnvelopeTemplateWidth(EnvelopeCase envelope_case, int texture_index,
                          const EnvelopeOptions& options) {
  // 13 is coprime with 32: k -> 13 k mod 32 visits every slot once.
  constexpr int kSlots = 32;
  constexpr int kStride = 13;
  constexpr int kTexturesPerCase = 4;
  const int k = static_cast<int>(envelope_case) * kTexturesPerCase + texture_index;
  const int slot = (kStride * k) % kSlots;
  return static_cast<int>(std::lround(
      Spread({static_cast<double>(options.min_template_width_px),
              static_cast<double>(options.max_template_width_px)},
             slot, kSlots)));
}

std::vector<NamedImage> EnvelopeTemplates(EnvelopeCase envelope_case,
                                          const std::vector<ModuleTexture>& textures,
                                          const EnvelopeOptions& options) {
  std::vector<NamedImage> out;
  for (size_t i = 0; i < textures.size(); ++i) {
    const cv::Mat& face = textures[i].face;
    const cv::Size size =
        TemplateSize(face, EnvelopeTemplateWidth(envelope_case, static_cast<int>(i), options));
    cv::Mat gray;
    cv::resize(face, gray, size, 0, 0, size.width < face.cols ? cv::INTER_AREA : cv::INTER_CUBIC);
    out.push_back({textures[i].name, gray});
  }
  return out;
}

int EnvelopeFrameCount(EnvelopeCase envelope_case, const EnvelopeOptions& options) {
  switch (envelope_case) {
    case EnvelopeCase::kLight:
      return options.light_frames;
    case EnvelopeCase::kMulti:
    case EnvelopeCase::kMixed:
      return options.multi_frames;
    case EnvelopeCase::kNone:
      return options.none_frames;
    default:
      return options.single_frames;
  }
}

namespace {

// env_fisheye's outline samples per edge when a placement is checked and its width measured.
constexpr int kFisheyePlacementSamples = 16;
// Off-axis jitter of the module's centre around its spread angle, degrees.
constexpr double kFisheyeCenterJitterDeg = 4.0;
// The lens shows the background up to this far off its axis.
constexpr double kBackgroundMaxAngleDeg = 85.0;

struct FisheyePlacement {
  ModulePose pose;  // center_px unused: the centre's direction is in `translation_mm`.
  cv::Matx33d rotation;
  cv::Vec3d translation_mm;
  double width_px = 0.0;  // Mean of the top and bottom edges' chords in the frame.
};

// The module's width in the frame (as FisheyePlacement::width_px).
double FisheyeWidthPx(const FisheyeCamera& lens, const ModuleGeometry& module,
                      const cv::Matx33d& rotation, const cv::Vec3d& translation_mm) {
  const std::vector<cv::Point2d> o =
      OutlineThroughLens(lens, module, rotation, translation_mm, kFisheyePlacementSamples);
  const int n = kFisheyePlacementSamples;
  return 0.5 * (cv::norm(o[n] - o[0]) + cv::norm(o[2 * n] - o[3 * n]));
}

// Whether every point of the face is seen within `max_angle_deg` of the axis and its outline
// lies inside the frame, kEnvMarginPx from its edge.
bool FisheyeFits(const EnvelopeOptions& o, const cv::Matx33d& rotation,
                 const cv::Vec3d& translation_mm) {
  const double w = o.module.width_mm / 2.0, h = o.module.height_mm / 2.0;
  for (const cv::Vec3d& corner : {cv::Vec3d(-w, -h, 0), cv::Vec3d(w, -h, 0), cv::Vec3d(w, h, 0),
                                  cv::Vec3d(-w, h, 0)}) {
    if (FisheyeCamera::AngleDeg(rotation * corner + translation_mm) >
        o.fisheye_max_face_angle_deg) {
      return false;
    }
  }
  return InsideFrame(OutlineThroughLens(o.fisheye, o.module, rotation, translation_mm,
                                        kFisheyePlacementSamples),
                     o.fisheye.frame);
}

// A pose seen `width_px` wide (narrower when none fits) with its centre about `center_deg` off
// the axis, at a random azimuth, tilt and roll.
FisheyePlacement PlaceThroughLens(const EnvelopeOptions& o, double width_px, double center_deg,
                                  double max_tilt_deg, cv::RNG& rng) {
  FisheyePlacement p;
  for (;; width_px *= kPlacementShrink) {
    for (int attempt = 0; attempt < kPlacementTries; ++attempt) {
      p.pose.tilt_x_deg = rng.uniform(-max_tilt_deg, max_tilt_deg);
      p.pose.tilt_y_deg = rng.uniform(-max_tilt_deg, max_tilt_deg);
      p.pose.roll_deg = rng.uniform(-180.0, 180.0);
      const double theta = std::max(0.0, center_deg + rng.uniform(-kFisheyeCenterJitterDeg,
                                                                  kFisheyeCenterJitterDeg)) /
                           kDegreesPerRadian;
      const double phi = rng.uniform(0.0, 2.0 * kPi);
      const cv::Vec3d ray(std::sin(theta) * std::cos(phi), std::sin(theta) * std::sin(phi),
                          std::cos(theta));
      p.rotation = ModuleRotation(p.pose);
      // The distance along the ray at which the module is width_px wide.
      double distance = o.fisheye.fx * o.module.width_mm / width_px;
      for (int k = 0; k < kDistanceIterations; ++k) {
        distance *= FisheyeWidthPx(o.fisheye, o.module, p.rotation, ray * distance) / width_px;
      }
      p.translation_mm = ray * distance;
      p.pose.distance_mm = p.translation_mm[2];
      p.width_px = FisheyeWidthPx(o.fisheye, o.module, p.rotation, p.translation_mm);
      if (FisheyeFits(o, p.rotation, p.translation_mm)) return p;
    }
  }
}

// `photo` (CV_8UC1, the frame's size) as the scene around the camera, seen through the lens:
// the photograph is laid over the directions up to kBackgroundMaxAngleDeg off the axis by
// angle (its centre on the axis, its sides at that angle: no plane's pinhole view, whose edge
// the lens would shrink to aliasing), and the frame is black where the lens forms no image (its
// corners). CV_32F.
cv::Mat BackgroundThroughLens(const cv::Mat& photo, const FisheyeCamera& lens) {
  cv::Mat map_x(lens.frame, CV_32F), map_y(lens.frame, CV_32F);
  cv::Mat seen(lens.frame, CV_32F, cv::Scalar(0));
  for (int row = 0; row < lens.frame.height; ++row) {
    for (int col = 0; col < lens.frame.width; ++col) {
      const std::optional<cv::Vec3d> ray = lens.Ray(cv::Point2d(col, row));
      const double angle = ray ? FisheyeCamera::AngleDeg(*ray) : 0.0;
      const double sideways = ray ? std::hypot((*ray)[0], (*ray)[1]) : 0.0;
      const bool hit = ray && angle < kBackgroundMaxAngleDeg;
      const double x =
          hit && sideways > 0 ? (*ray)[0] / sideways * angle / kBackgroundMaxAngleDeg : 0.0;
      const double y =
          hit && sideways > 0 ? (*ray)[1] / sideways * angle / kBackgroundMaxAngleDeg : 0.0;
      map_x.at<float>(row, col) = static_cast<float>((x + 1.0) * 0.5 * photo.cols - 0.5);
      map_y.at<float>(row, col) = static_cast<float>((y + 1.0) * 0.5 * photo.rows - 0.5);
      seen.at<float>(row, col) = hit ? 1.0f : 0.0f;
    }
  }
  cv::Mat source, frame;
  photo.convertTo(source, CV_32F);
  cv::remap(source, frame, map_x, map_y, cv::INTER_LINEAR, cv::BORDER_REFLECT_101);
  return frame.mul(seen);
}

// env_fisheye's frame `index`: one module, rendered through the lens per pixel on a
// background photograph taken as the lens's image, then the moderate photometry of the other
// single-module cases.
cv::Mat RenderFisheyeFrame(int index, const std::vector<ModuleTexture>& textures,
                           const std::vector<NamedImage>& backgrounds,
                           const EnvelopeOptions& options, std::vector<FrameTruth>* truths,
                           cv::Mat* clean) {
  const EnvelopeCase c = EnvelopeCase::kFisheye;
  const CaseSpec spec = SpecOf(c);
  const int frames = EnvelopeFrameCount(c, options);
  const FisheyeCamera& lens = options.fisheye;
  cv::RNG rng(options.base_seed + kSeedStride * static_cast<int>(c) + index);
  const int background = rng.uniform(0, static_cast<int>(backgrounds.size()));
  cv::Mat frame = BackgroundThroughLens(
      BackgroundCrop(backgrounds[background].gray, lens.frame, rng), lens);
  std::vector<std::string> steps = {absl::StrCat("background ", backgrounds[background].name)};
  const int texture = index % static_cast<int>(textures.size());
  const int width = EnvelopeTemplateWidth(c, texture, options);
  const cv::Size template_size = TemplateSize(textures[texture].face, width);
  const double center_deg =
      Spread({0.0, options.fisheye_max_center_angle_deg}, index, frames);
  const FisheyePlacement p = PlaceThroughLens(options, Draw(rng, spec.width_px), center_deg,
                                              spec.max_tilt_deg, rng);
  CompositeFaceThroughLens(textures[texture].face, lens, options.module, p.rotation,
                           p.translation_mm, &frame);
  FrameTruth t;
  t.template_name = textures[texture].name;
  t.has_template = true;
  const cv::Matx33d k(lens.fx, 0, lens.cx, 0, lens.fy, lens.cy, 0, 0, 1);
  t.homography = PlaneHomography(k, options.module, p.rotation, p.translation_mm, template_size);
  t.template_width_px = width;
  t.module_width_px = p.width_px;
  t.pose = p.pose;
  t.camera = {lens.fx, lens.fy, lens.cx, lens.cy};
  t.fisheye_k = lens.k;
  t.module_width_mm = options.module.width_mm;
  t.module_height_mm = options.module.height_mm;
  t.rotation = p.rotation;
  t.translation_mm = p.translation_mm;
  steps.push_back(absl::StrFormat(
      "%s %.0f px wide at %.0f mm, %.0f deg off axis, tilt %.0f / %.0f deg, roll %.0f deg "
      "(through the fisheye)",
      t.template_name, t.module_width_px, cv::norm(p.translation_mm),
      FisheyeCamera::AngleDeg(p.translation_mm), p.pose.tilt_x_deg, p.pose.tilt_y_deg,
      p.pose.roll_deg));
  if (clean != nullptr) *clean = Quantize(frame);
  Photometry photometry;
  for (std::string& step : Degrade(spec, index, frames, rng, &frame, &photometry)) {
    steps.push_back(std::move(step));
  }
  cv::Mat gray = Quantize(frame);
  JpegEncodeDecode(photometry.jpeg_quality, &gray);
  steps.push_back(absl::StrFormat("jpeg quality %d", photometry.jpeg_quality));
  t.frame = absl::StrFormat("frame_%03d.png", index);
  t.clean = absl::StrFormat("clean_%03d.png", index);
  t.photometry = photometry;
  t.degradation = absl::StrJoin(steps, "; ");
  *truths = {t};
  return gray;
}

}  // namespace

cv::Mat RenderEnvelopeFrame(EnvelopeCase envelope_case, int index,
                            const std::vector<ModuleTexture>& textures,
                            const std::vector<NamedImage>& backgrounds,
                            const EnvelopeOptions& options, std::vector<FrameTruth>* truths,
                            cv::Mat* clean) {
  if (envelope_case == EnvelopeCase::kFisheye) {
    return RenderFisheyeFrame(index, textures, backgrounds, options, truths, clean);
  }
  const CaseSpec spec = SpecOf(envelope_case);
  const int frames = EnvelopeFrameCount(envelope_case, options);
  cv::RNG rng(options.base_seed + kSeedStride * static_cast<int>(envelope_case) + index);
  const int background = rng.uniform(0, static_cast<int>(backgrounds.size()));
  cv::Mat frame;
  BackgroundCrop(backgrounds[background].gray, options.camera.frame, rng)
      .convertTo(frame, CV_32F);
  std::vector<std::string> steps = {absl::StrCat("background ", backgrounds[background].name)};
  truths->clear();
  std::vector<std::vector<cv::Point2d>> taken;
  for (const auto& [texture, instances] :
       FrameContent(spec, index, static_cast<int>(textures.size()))) {
    const int width = EnvelopeTemplateWidth(envelope_case, texture, options);
    const cv::Size template_size = TemplateSize(textures[texture].face, width);
    for (int k = 0; k < instances; ++k) {
      PlacementSpec placement;
      placement.width_px = spec.spread_widths ? Spread(spec.width_px, index, frames)
                                              : Draw(rng, spec.width_px);
      placement.max_tilt_deg = spec.max_tilt_deg;
      placement.steep_tilt_deg = Spread(spec.steep_tilt_deg, index, frames);
      placement.steep_about_x = index % 2 == 0;
      placement.in_view_fraction = Spread(spec.in_view, index, frames);
      const Placement p = PlaceModule(options, template_size, placement, taken, rng);
      taken.push_back(p.outline);
      CompositeFace(textures[texture].face, template_size, p.homography, &frame);
      if (placement.in_view_fraction > 0.0) {
        steps.push_back(absl::StrFormat("%.0f %% of the face in view",
                                        100.0 * InFrameFraction(p.outline, frame.size())));
      }
      if (const double hidden = Spread(spec.occluded, index, frames); hidden > 0.0) {
        // Never the frame's own background: the occluder stands out as an object.
        const int photo = (background + 1 + rng.uniform(0, std::max(1, static_cast<int>(
                                                              backgrounds.size()) - 1))) %
                          static_cast<int>(backgrounds.size());
        const std::vector<cv::Point2d> occluder = PlaceOccluder(p.outline, hidden, rng);
        PaintOccluder(occluder, backgrounds[photo].gray, index % 2 == 0, rng, &frame);
        const double covered = ConvexIntersectionArea(p.outline, occluder) /
                               std::abs(SignedArea(p.outline));
        steps.push_back(absl::StrFormat(
            "%.0f %% of the face hidden by a %s occluder", 100.0 * covered,
            index % 2 == 0 ? absl::StrCat(backgrounds[photo].name, " textured") : "flat"));
      }
      FrameTruth t;
      t.template_name = textures[texture].name;
      t.has_template = true;
      t.homography = p.homography;
      t.instance = static_cast<int>(truths->size());
      t.template_width_px = width;
      t.module_width_px = ModuleWidthPx(p.homography, template_size);
      t.pose = p.pose;
      const cv::Matx33d intrinsics = options.camera.Intrinsics();
      t.camera = {intrinsics(0, 0), intrinsics(1, 1), intrinsics(0, 2), intrinsics(1, 2)};
      t.module_width_mm = options.module.width_mm;
      t.module_height_mm = options.module.height_mm;
      t.rotation = ModuleRotation(p.pose);
      t.translation_mm = ModuleTranslation(options.camera, p.pose);
      truths->push_back(t);
      steps.push_back(absl::StrFormat(
          "%s %.0f px wide at %.0f mm, tilt %.0f / %.0f deg, roll %.0f deg", t.template_name,
          t.module_width_px, p.pose.distance_mm, p.pose.tilt_x_deg, p.pose.tilt_y_deg,
          p.pose.roll_deg));
    }
  }
  if (truths->empty()) truths->push_back(FrameTruth());
  if (clean != nullptr) *clean = Quantize(frame);
  Photometry photometry;
  for (std::string& step : Degrade(spec, index, frames, rng, &frame, &photometry)) {
    steps.push_back(std::move(step));
  }
  cv::Mat gray = Quantize(frame);
  JpegEncodeDecode(photometry.jpeg_quality, &gray);
  steps.push_back(absl::StrFormat("jpeg quality %d", photometry.jpeg_quality));
  const std::string degradation = absl::StrJoin(steps, "; ");
  for (FrameTruth& t : *truths) {
    t.frame = absl::StrFormat("frame_%03d.png", index);
    t.clean = absl::StrFormat("clean_%03d.png", index);
    t.photometry = photometry;
    t.degradation = degradation;
  }
  return gray;
}

absl::Status WriteEnvelopeDataset(EnvelopeCase envelope_case, const std::string& folder,
                                  const std::vector<ModuleTexture>& textures,
                                  const std::vector<NamedImage>& backgrounds,
                                  const EnvelopeOptions& options) {
  std::error_code error;
  std::filesystem::remove_all(folder, error);
  std::filesystem::create_directories(folder + "/templates", error);
  if (error) {
    return absl::InternalError(absl::StrCat("cannot create ", folder, ": ", error.message()));
  }
  for (const NamedImage& t : EnvelopeTemplates(envelope_case, textures, options)) {
    if (!cv::imwrite(folder + "/templates/" + t.name + ".png", t.gray)) {
      return absl::InternalError(absl::StrCat("cannot write template ", t.name));
    }
  }
  std::ofstream csv(folder + "/truth.csv");
  WriteTruthHeader(csv);
  for (int i = 0; i < EnvelopeFrameCount(envelope_case, options); ++i) {
    std::vector<FrameTruth> truths;
    cv::Mat clean;
    const cv::Mat gray =
        RenderEnvelopeFrame(envelope_case, i, textures, backgrounds, options, &truths, &clean);
    const std::string& name = truths.front().frame;
    if (!cv::imwrite(folder + "/" + name, gray) ||
        !cv::imwrite(folder + "/" + truths.front().clean, clean)) {
      return absl::InternalError(absl::StrCat("cannot write ", folder, "/", name));
    }
    for (const FrameTruth& t : truths) WriteTruthLine(t, csv);
  }
  if (!csv) return absl::InternalError(absl::StrCat("cannot write ", folder, "/truth.csv"));
  return absl::OkStatus();
}

namespace {

// Bisection steps inverting the fisheye's theta_d (2^-50 of 90 degrees).
constexpr int kRayBisections = 50;
// Outline points per edge that bound the region a face is rendered in.
constexpr int kBoundingOutlinePoints = 32;
// Where a sub-pixel ray misses the face: a texture coordinate far outside it.
constexpr float kMissed = -1.0e6f;

double FisheyeRadius(const cv::Vec4d& k, double theta) {
  const double t2 = theta * theta;
  return theta * (1.0 + t2 * (k[0] + t2 * (k[1] + t2 * (k[2] + t2 * k[3]))));
}

}  // namespace

cv::Point2d FisheyeCamera::Project(const cv::Vec3d& point) const {
  const double r = std::hypot(point[0], point[1]);
  if (r == 0.0) return {cx, cy};
  const double theta_d = FisheyeRadius(k, std::atan2(r, point[2]));
  return {fx * theta_d * point[0] / r + cx, fy * theta_d * point[1] / r + cy};
}

std::optional<cv::Vec3d> FisheyeCamera::Ray(const cv::Point2d& p) const {
  const double x = (p.x - cx) / fx;
  const double y = (p.y - cy) / fy;
  const double theta_d = std::hypot(x, y);
  if (theta_d == 0.0) return cv::Vec3d(0.0, 0.0, 1.0);
  double lo = 0.0;
  double hi = kPi / 2.0;
  if (FisheyeRadius(k, hi) < theta_d) return std::nullopt;
  for (int i = 0; i < kRayBisections; ++i) {
    const double mid = 0.5 * (lo + hi);
    (FisheyeRadius(k, mid) < theta_d ? lo : hi) = mid;
  }
  const double theta = 0.5 * (lo + hi);
  return cv::Vec3d(std::sin(theta) * x / theta_d, std::sin(theta) * y / theta_d, std::cos(theta));
}

double FisheyeCamera::AngleDeg(const cv::Vec3d& ray) {
  return std::atan2(std::hypot(ray[0], ray[1]), ray[2]) * kDegreesPerRadian;
}

std::vector<cv::Point2d> OutlineThroughLens(const FisheyeCamera& lens, const ModuleGeometry& module,
                                            const cv::Matx33d& rotation,
                                            const cv::Vec3d& translation_mm, int per_edge) {
  const double w = module.width_mm / 2.0;
  const double h = module.height_mm / 2.0;
  const cv::Vec3d corners[4] = {{-w, -h, 0.0}, {w, -h, 0.0}, {w, h, 0.0}, {-w, h, 0.0}};
  std::vector<cv::Point2d> outline;
  for (int e = 0; e < 4; ++e) {
    for (int s = 0; s < per_edge; ++s) {
      const cv::Vec3d m = corners[e] + (corners[(e + 1) % 4] - corners[e]) *
                                           (static_cast<double>(s) / per_edge);
      outline.push_back(lens.Project(rotation * m + translation_mm));
    }
  }
  return outline;
}

void CompositeFaceThroughLens(const cv::Mat& face, const FisheyeCamera& lens,
                              const ModuleGeometry& module, const cv::Matx33d& rotation,
                              const cv::Vec3d& translation_mm, cv::Mat* frame) {
  const std::vector<cv::Point2d> outline =
      OutlineThroughLens(lens, module, rotation, translation_mm, kBoundingOutlinePoints);
  const cv::Rect2d box = cv::boundingRect(std::vector<cv::Point2f>(outline.begin(), outline.end()));
  const int x0 = std::max(0, static_cast<int>(std::floor(box.x)) - 2);
  const int y0 = std::max(0, static_cast<int>(std::floor(box.y)) - 2);
  const int x1 = std::min(frame->cols, static_cast<int>(std::ceil(box.br().x)) + 3);
  const int y1 = std::min(frame->rows, static_cast<int>(std::ceil(box.br().y)) + 3);
  if (x1 <= x0 || y1 <= y0) return;
  const cv::Rect roi(x0, y0, x1 - x0, y1 - y0);
  // Reduce the face first where it has far more pixels than the sub-pixel rays that see it.
  cv::Mat texture;
  face.convertTo(texture, CV_32F);
  const double ratio =
      face.cols / (0.5 * (cv::norm(outline[kBoundingOutlinePoints] - outline[0]) +
                          cv::norm(outline[2 * kBoundingOutlinePoints] -
                                   outline[3 * kBoundingOutlinePoints])) *
                   kSupersample);
  if (ratio > kMaxTextureOversampling) {
    const cv::Size reduced(std::max(2, cvRound(face.cols * kMaxTextureOversampling / ratio)),
                           std::max(2, cvRound(face.rows * kMaxTextureOversampling / ratio)));
    cv::resize(texture, texture, reduced, 0, 0, cv::INTER_AREA);
  }
  const cv::Vec3d normal(rotation(0, 2), rotation(1, 2), rotation(2, 2));
  const double offset = normal.dot(translation_mm);
  const cv::Size canvas = roi.size() * kSupersample;
  cv::Mat map_x(canvas, CV_32F), map_y(canvas, CV_32F);
  for (int row = 0; row < canvas.height; ++row) {
    for (int col = 0; col < canvas.width; ++col) {
      // Sub-pixel centres: frame pixel u spans [u - 0.5, u + 0.5].
      const cv::Point2d p(x0 - 0.5 + (col + 0.5) / kSupersample,
                          y0 - 0.5 + (row + 0.5) / kSupersample);
      float u = kMissed, v = kMissed;
      if (const std::optional<cv::Vec3d> ray = lens.Ray(p); ray && normal.dot(*ray) != 0.0) {
        const double along = offset / normal.dot(*ray);
        if (along > 0.0) {
          const cv::Vec3d m = rotation.t() * (*ray * along - translation_mm);
          u = static_cast<float>((m[0] / module.width_mm + 0.5) * texture.cols - 0.5);
          v = static_cast<float>((m[1] / module.height_mm + 0.5) * texture.rows - 0.5);
        }
      }
      map_x.at<float>(row, col) = u;
      map_y.at<float>(row, col) = v;
    }
  }
  cv::Mat warped, mask;
  cv::remap(texture, warped, map_x, map_y, cv::INTER_LINEAR, cv::BORDER_CONSTANT, 0);
  cv::remap(cv::Mat::ones(texture.size(), CV_32F), mask, map_x, map_y, cv::INTER_LINEAR,
            cv::BORDER_CONSTANT, 0);
  cv::resize(warped, warped, roi.size(), 0, 0, cv::INTER_AREA);
  cv::resize(mask, mask, roi.size(), 0, 0, cv::INTER_AREA);
  cv::Mat target = (*frame)(roi);
  cv::Mat blended = target.mul(1.0 - mask) + warped;
  blended.copyTo(target);
}

}  // namespace iamri::bench
