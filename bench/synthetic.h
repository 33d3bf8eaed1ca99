// The generated Light / Scale / Blur datasets (§3, issue 3): templates and backgrounds from
// Debian's opencv-doc photographs; each frame is a background with a template warped in through a
// known homography, then degraded. Frames are 848 x 800 like the paper's camera; every random
// choice comes from a cv::RNG seeded per (set, frame), so the sets are reproducible.
//
// On disk (WriteDataset / ReadDataset), a set is a folder holding
//   templates/<name>.png  the templates as the identifier is given them (8-bit gray),
//   frame_NNN.png         the frames (8-bit gray, lossless),
//   clean_NNN.png         the same frames before any photometric degradation (same pixels
//                         geometrically: the identity maps a clean frame onto its frame),
//   truth.csv             one line per frame and module instance: frame, clean, template,
//                         has_template (0/1), h11..h33 (template pixels -> frame pixels), the
//                         envelope columns below (envelope sets only), degradation (last,
//                         quoted). A frame holding several modules repeats its name; a frame
//                         holding none has one has_template = 0 line.
//
// The envelope sets (issue 8, env_*) are rendered differently: a pinhole camera (CameraModel)
// looks at planar modules (ModuleGeometry) at known 3D poses (ModulePose); their truth adds the
// columns instance, template_width_px, module_width_px, distance_mm, tilt_x_deg, tilt_y_deg,
// roll_deg, gaussian_sigma_px, motion_px, noise_sigma, jpeg_quality, light_strength, gamma, and
// for the pose bench the camera (fx, fy, cx, cy; no distortion), the module face
// (module_width_mm, module_height_mm) and the true pose (r11..r33, tx_mm, ty_mm, tz_mm:
// x_camera = R x_module + t in core/pose.h's frames).
// ReadDataset reads both layouts (columns are found by their header names).
#ifndef IAMRI_BENCH_SYNTHETIC_H_
#define IAMRI_BENCH_SYNTHETIC_H_

#include <cstdint>
#include <limits>
#include <opencv2/core.hpp>
#include <optional>
#include <string>
#include <vector>

#include "absl/status/status.h"
#include "absl/status/statusor.h"
#include "absl/strings/string_view.h"

namespace iamri::bench {

enum class Condition { kLight, kScale, kBlur };

// "light", "scale", "blur".
std::string ConditionName(Condition condition);

struct DatasetOptions {
  // Frame size: the paper's RealSense T265 images (Table 1: 848 x 800).
  int frame_width = 848;
  int frame_height = 800;
  // Frames with a template, and frames of background only (for false detections).
  int positives = 24;
  int negatives = 6;
  // Templates are resized so that their longer side has this many pixels; the Scale set's
  // scale factors are relative to it.
  int template_long_side_px = 360;
  // Base seed; set s, frame i uses base_seed + 1000 * s + i.
  uint64_t base_seed = 20240331;
  // Template and background photographs (file names inside the opencv-doc data folder).
  std::vector<std::string> templates = {"box.png", "graf1.png", "butterfly.jpg"};
  std::vector<std::string> backgrounds = {"building.jpg", "fruits.jpg",      "home.jpg",
                                          "stuff.jpg",    "aero1.jpg",       "messi5.jpg",
                                          "baboon.jpg",   "starry_night.jpg"};
};

struct NamedImage {
  std::string name;  // File stem, e.g. "box".
  cv::Mat gray;      // CV_8UC1.
};

// Where a module sits in front of the camera (envelope sets).
struct ModulePose {
  double distance_mm = 0.0;  // Depth (camera z) of the module's centre.
  double tilt_x_deg = 0.0;   // Rotation about the module's horizontal axis (top away: > 0).
  double tilt_y_deg = 0.0;   // Rotation about the module's vertical axis.
  double roll_deg = 0.0;     // In-plane rotation, about the optical axis.
  cv::Point2d center_px;     // Where the module's centre is seen (frame pixels).
};

// The photometric degradations of an envelope frame; 0 (gamma 1) when not applied.
struct Photometry {
  double gaussian_sigma_px = 0.0;
  double motion_px = 0.0;  // Length of the linear motion-blur kernel.
  double noise_sigma = 0.0;
  int jpeg_quality = 0;        // 0: no JPEG round trip.
  double light_strength = 0.0;  // Light field (gradient + spotlight + shadow band), 0..0.95.
  double gamma = 1.0;
};

struct FrameTruth {
  std::string frame;          // File name, e.g. "frame_003.png".
  std::string clean;          // The undegraded frame, e.g. "clean_003.png".
  std::string template_name;  // The template placed (positives) or searched for (negatives).
  bool has_template = false;
  cv::Matx33d homography = cv::Matx33d::eye();  // Template -> frame (positives only).
  std::string degradation;                      // Human-readable list of what was applied.
  // Envelope sets only (left at these values in the Light / Scale / Blur sets).
  int instance = 0;            // Index of the module in its frame.
  int template_width_px = 0;   // Width of the template image the identifier is given.
  double module_width_px = std::numeric_limits<double>::quiet_NaN();  // ModuleWidthPx.
  ModulePose pose;             // center_px is not stored (the homography holds it).
  Photometry photometry;
  // The camera's fx, fy, cx, cy (pixels), the face's size and the true pose (envelope sets;
  // NaN elsewhere).
  cv::Vec4d camera = cv::Vec4d::all(std::numeric_limits<double>::quiet_NaN());
  double module_width_mm = std::numeric_limits<double>::quiet_NaN();
  double module_height_mm = std::numeric_limits<double>::quiet_NaN();
  cv::Matx33d rotation = cv::Matx33d::all(std::numeric_limits<double>::quiet_NaN());
  cv::Vec3d translation_mm = cv::Vec3d::all(std::numeric_limits<double>::quiet_NaN());
  // The camera's equidistant fisheye k1..k4 (env_fisheye; NaN for a pinhole camera).
  cv::Vec4d fisheye_k = cv::Vec4d::all(std::numeric_limits<double>::quiet_NaN());
};

struct Dataset {
  std::string name;
  std::vector<NamedImage> templates;
  std::vector<FrameTruth> frames;
  std::string folder;  // Where the frames are (ReadDataset).
};

// Loads (and resizes) the templates and the backgrounds of `options` from `data_dir`.
absl::StatusOr<std::vector<NamedImage>> LoadTemplates(const std::string& data_dir,
                                                      const DatasetOptions& options);
absl::StatusOr<std::vector<NamedImage>> LoadBackgrounds(const std::string& data_dir,
                                                        const DatasetOptions& options);

// Renders frame `index` of the set (indices >= positives are negatives). Deterministic.
// `clean` (optional) receives the frame before photometric degradation.
cv::Mat RenderFrame(Condition condition, int index, const std::vector<NamedImage>& templates,
                    const std::vector<NamedImage>& backgrounds, const DatasetOptions& options,
                    FrameTruth* truth, cv::Mat* clean = nullptr);

// Renders the whole set into `folder` (created if needed).
absl::Status WriteDataset(Condition condition, const std::string& folder,
                          const std::vector<NamedImage>& templates,
                          const std::vector<NamedImage>& backgrounds,
                          const DatasetOptions& options);

// Reads a set written by WriteDataset (templates and truth; frames are read on demand).
absl::StatusOr<Dataset> ReadDataset(const std::string& folder, const std::string& name);

// ------------------------------------------------------------------ envelope sets (issue 8)
//
// What a robot's camera sees: modules 64-400 px wide, tilted up to 45 degrees about both axes
// at any in-plane rotation, blurred, in strong non-uniform light, several per frame, or none.
// Each case is its own set (EnvelopeCaseName). A frame is a background photograph, with module
// faces projected in through a pinhole camera (f = 620 px, principal point at the frame centre,
// no distortion) from known 3D poses, then a light field, blur, noise and JPEG. The module is a
// 425 x 270 mm plane; its face is the texture photograph centre-cropped to 425:270 (the
// photograph's aspect is not kept: the crop drops what does not fit). The identifier is given
// the face resized to a template width between 200 and 1500 px, one width per (case, texture),
// spread over that range (EnvelopeTemplateWidth). Faces are rendered from the photograph at its
// own resolution, not from the (possibly up- or down-sampled) template, anti-aliased by a 2 x 2
// supersampled warp. Pixel coordinates are pixel centres throughout (template and frame).

// env_fisheye (issue 34) is rendered apart: through the T265's fisheye lens (FisheyeCamera
// below) per pixel, not warped by a homography; its truth adds the lens's k1..k4, and its
// homography is the rectified image's (the pinhole of the same fx, fy, cx, cy). The other real
// views of issue 34 follow the envelope of issue 8: kOccluded (30-60 % of the face hidden by
// another object), kEdge (the module cut by the frame's edge, 35-70 % of its face in view),
// kSteep (the face tilted 50-75 degrees), kPlain (low-texture plates, LoadPlainPlates).
enum class EnvelopeCase {
  kNear, kFar, kTilt, kBlur, kLight, kMulti, kMixed, kNone, kFisheye, kOccluded, kEdge, kSteep,
  kPlain
};

inline constexpr EnvelopeCase kAllEnvelopeCases[] = {
    EnvelopeCase::kNear,     EnvelopeCase::kFar,   EnvelopeCase::kTilt,  EnvelopeCase::kBlur,
    EnvelopeCase::kLight,    EnvelopeCase::kMulti, EnvelopeCase::kMixed, EnvelopeCase::kNone,
    EnvelopeCase::kFisheye,  EnvelopeCase::kOccluded, EnvelopeCase::kEdge, EnvelopeCase::kSteep,
    EnvelopeCase::kPlain};

// "env_near", "env_far", "env_tilt", "env_blur", "env_light", "env_multi", "env_mixed",
// "env_none", "env_fisheye", "env_occluded", "env_edge", "env_steep", "env_plain".
std::string EnvelopeCaseName(EnvelopeCase envelope_case);
// The inverse; InvalidArgument for any other name.
absl::StatusOr<EnvelopeCase> ParseEnvelopeCase(absl::string_view name);

struct CameraModel {
  double focal_px = 620.0;  // Both axes (square pixels).
  cv::Size frame = {848, 800};
  // Intrinsics; the principal point is the frame centre ((w - 1) / 2, (h - 1) / 2).
  cv::Matx33d Intrinsics() const;
};

struct ModuleGeometry {
  double width_mm = 425.0;
  double height_mm = 270.0;
};

// The module's rotation in the camera frame: tilt about x, then y, then roll (R = Rz Ry Rx).
cv::Matx33d ModuleRotation(const ModulePose& pose);
// The module centre in the camera frame: distance_mm along the ray through center_px.
cv::Vec3d ModuleTranslation(const CameraModel& camera, const ModulePose& pose);

// Template pixels -> image pixels of the pinhole camera `k` for a template of `template_size`
// that shows the whole module face at pose (rotation, translation_mm): H = K [r1 r2 t] M, with M
// mapping template pixels onto the module plane (millimetres, origin at the module centre, the
// template's pixels spanning the face edge to edge).
cv::Matx33d PlaneHomography(const cv::Matx33d& k, const ModuleGeometry& module,
                            const cv::Matx33d& rotation, const cv::Vec3d& translation_mm,
                            cv::Size template_size);

// Template pixels -> frame pixels for a template of `template_size` that shows the whole module
// face: H = K [r1 r2 t] M, with M mapping template pixels onto the module plane (millimetres,
// origin at the module centre, the template's pixels spanning the face edge to edge), R =
// ModuleRotation and t = ModuleTranslation.
cv::Matx33d ModuleHomography(const CameraModel& camera, const ModuleGeometry& module,
                             const ModulePose& pose, cv::Size template_size);

// Width of a module in the frame: the mean length of its two long edges (the top and bottom
// sides of the template) mapped by `homography`, frame pixels.
double ModuleWidthPx(const cv::Matx33d& homography, cv::Size template_size);

// ------------------------------------------------------------------ the fisheye lens (issue 34)
//
// The seed's camera, a RealSense T265: an equidistant fisheye (Kannala-Brandt, cv::fisheye's
// model), stated here apart from core and OpenCV. A ray at angle theta from the optical axis and
// azimuth phi lands at normalised radius theta_d = theta (1 + k1 theta^2 + k2 theta^4 +
// k3 theta^6 + k4 theta^8), pixel (fx theta_d cos phi + cx, fy theta_d sin phi + cy).
struct FisheyeCamera {
  double fx = 284.9;
  double fy = 286.1;
  double cx = 425.2;
  double cy = 398.2;
  cv::Vec4d k = {-0.00659, 0.04348, -0.04098, 0.00768};
  cv::Size frame = {848, 800};

  // The frame pixel of a camera-frame point (z > 0).
  cv::Point2d Project(const cv::Vec3d& point) const;
  // The unit ray seen at frame pixel `p` (theta_d inverted by bisection), or nullopt outside
  // the lens's image (theta_d beyond the model's value at 90 degrees).
  std::optional<cv::Vec3d> Ray(const cv::Point2d& p) const;
  // The angle of `ray` from the optical axis, degrees.
  static double AngleDeg(const cv::Vec3d& ray);
};

struct EnvelopeOptions {
  CameraModel camera;
  // env_fisheye's camera.
  FisheyeCamera fisheye;
  ModuleGeometry module;
  // Case c, frame i draws from base_seed + 1000 * c + i.
  uint64_t base_seed = 20240801;
  // Module faces: printed packaging, a fine painting, a page of text, sparse line art (opencv-doc
  // file names). Never used as backgrounds.
  std::vector<std::string> textures = {"box.png", "starry_night.jpg", "imageTextN.png",
                                       "pic1.png"};
  std::vector<std::string> backgrounds = {"building.jpg", "fruits.jpg",   "home.jpg",
                                          "stuff.jpg",    "aero1.jpg",    "messi5.jpg",
                                          "baboon.jpg",   "graf1.png",    "board.jpg",
                                          "leuvenA.jpg",  "pca_test1.jpg", "squirrel_cls.jpg"};
  // Faces of other modules, which no frame shows (CrowdTemplates): photographs that are neither
  // textures nor backgrounds, nor another view of one (graf3, leuvenB, box_in_scene, ...).
  std::vector<std::string> crowd = {"HappyFish.jpg", "apple.jpg",     "basketball1.png",
                                    "blox.jpg",      "cards.png",     "chicky_512.png",
                                    "ela_original.jpg", "orange.jpg", "rubberwhale1.png",
                                    "smarties.png",  "sudoku.png",    "notes.png",
                                    "text_defocus.jpg", "aloeL.jpg",  "Blender_Suzanne1.jpg",
                                    "left01.jpg",    "licenseplate_motion.jpg", "digits.png"};
  // The plates of env_plain: their logos and the page their labels are cut from (opencv-doc).
  std::vector<std::string> logos = {"opencv-logo.png", "LinuxLogo.jpg", "WindowsLogo.jpg",
                                    "opencv-logo-white.png"};
  std::string label_text = "imageTextR.png";
  // Template widths given to the identifier are spread over this range.
  int min_template_width_px = 200;
  int max_template_width_px = 1500;
  // Frames per set: the single-module cases, env_light (a multiple of its 3 strength bins),
  // env_multi and env_mixed, env_none.
  int single_frames = 20;
  int light_frames = 24;
  int multi_frames = 16;
  int none_frames = 12;
  // env_fisheye: the module's centre is seen up to this far off the lens's axis (spread over
  // the frames), and no point of its face farther than max_face_angle_deg (the identifier's
  // rectified image reaches 70 degrees, core/lens.h).
  double fisheye_max_center_angle_deg = 55.0;
  double fisheye_max_face_angle_deg = 66.0;
};

// The light-strength bins of env_light: frames are spread evenly over each bin in turn (so that
// every bin has the same number of frames), and the report bins by the same edges.
inline constexpr double kLightStrengthEdges[] = {0.2, 0.5, 0.8, 0.95};

// A module face: the texture photograph centre-cropped to the module's aspect, at the
// photograph's resolution.
struct ModuleTexture {
  std::string name;  // File stem, e.g. "box".
  cv::Mat face;      // CV_8UC1.
};

// The centred crop of `photo` with the aspect width_mm : height_mm.
cv::Mat CropToAspect(const cv::Mat& photo, const ModuleGeometry& module);

// Composites the face, seen through `homography` (template pixels -> frame pixels, for a template
// of `template_size`), onto `frame` (CV_32F): warped onto a 2 x 2 supersampled canvas around the
// face, with an anti-aliased coverage mask, then area-averaged to frame pixels.
void CompositeFace(const cv::Mat& face, cv::Size template_size, const cv::Matx33d& homography,
                   cv::Mat* frame);

absl::StatusOr<std::vector<ModuleTexture>> LoadModuleTextures(const std::string& data_dir,
                                                              const EnvelopeOptions& options);
// The faces of env_plain: plates of the module's aspect with little texture, each a flat
// coat with a slight shading, a rim, four bolts, one logo (options.logos) and one printed
// label (a strip of options.label_text), laid out differently per plate.
absl::StatusOr<std::vector<ModuleTexture>> LoadPlainPlates(const std::string& data_dir,
                                                           const EnvelopeOptions& options);
// The faces `envelope_case` shows: the plates for kPlain, else the textures.
absl::StatusOr<std::vector<ModuleTexture>> LoadEnvelopeFaces(EnvelopeCase envelope_case,
                                                             const std::string& data_dir,
                                                             const EnvelopeOptions& options);
absl::StatusOr<std::vector<NamedImage>> LoadEnvelopeBackgrounds(const std::string& data_dir,
                                                                const EnvelopeOptions& options);

// `count` templates of modules that no envelope frame shows, named "crowd-K": crops of the
// module's aspect, 160-480 px wide, at seeded positions in options.crowd's photographs taken in
// turn. A server holding many module types holds such templates beside those a frame shows.
absl::StatusOr<std::vector<NamedImage>> CrowdTemplates(const std::string& data_dir, int count,
                                                       const EnvelopeOptions& options);

// Width of the template of texture `texture_index` in `envelope_case`, within the options'
// range; the 8 cases x 4 textures take 32 widths spread evenly over it, in a scrambled order.
int EnvelopeTemplateWidth(EnvelopeCase envelope_case, int texture_index,
                          const EnvelopeOptions& options);

// The templates the identifier is given in `envelope_case`: every face resized to its width.
std::vector<NamedImage> EnvelopeTemplates(EnvelopeCase envelope_case,
                                          const std::vector<ModuleTexture>& textures,
                                          const EnvelopeOptions& options);

int EnvelopeFrameCount(EnvelopeCase envelope_case, const EnvelopeOptions& options);

// Renders frame `index` of the case; `truths` receives one line per module instance (one
// has_template = 0 line when there is none). `clean` (optional) receives the frame before any
// photometric change (light, blur, noise, JPEG). Deterministic.
cv::Mat RenderEnvelopeFrame(EnvelopeCase envelope_case, int index,
                            const std::vector<ModuleTexture>& textures,
                            const std::vector<NamedImage>& backgrounds,
                            const EnvelopeOptions& options, std::vector<FrameTruth>* truths,
                            cv::Mat* clean = nullptr);

// Renders the whole set into `folder` (created if needed), in the layout above.
absl::Status WriteEnvelopeDataset(EnvelopeCase envelope_case, const std::string& folder,
                                  const std::vector<ModuleTexture>& textures,
                                  const std::vector<NamedImage>& backgrounds,
                                  const EnvelopeOptions& options);

// Composites the module face (`face` spans the module's width_mm x height_mm edge to edge) at
// pose x_camera = rotation * x_module + translation_mm onto `frame` (CV_32F, the lens's frame
// size), rendered through the lens per pixel: each frame pixel's 2 x 2 sub-pixel rays meet the
// module's plane, and the face is sampled there (bilinear, from a reduced face where the
// module is small), with the fraction of rays that hit it as coverage.
void CompositeFaceThroughLens(const cv::Mat& face, const FisheyeCamera& lens,
                              const ModuleGeometry& module, const cv::Matx33d& rotation,
                              const cv::Vec3d& translation_mm, cv::Mat* frame);

// The module's outline in the frame as the lens bends it: `per_edge` points on each edge of
// the face (top, right, bottom, left from the top-left corner), frame pixels.
std::vector<cv::Point2d> OutlineThroughLens(const FisheyeCamera& lens, const ModuleGeometry& module,
                                            const cv::Matx33d& rotation,
                                            const cv::Vec3d& translation_mm, int per_edge);

}  // namespace iamri::bench

#endif  // IAMRI_BENCH_SYNTHETIC_H_
