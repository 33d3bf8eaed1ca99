// Tracking in streams (issue 12): a generated 30 fps sequence with truth per frame, followed by
// core/tracker.h with each local search and without tracking (every frame identified whole).
//
// The sequence (180 frames, 848 x 800, the envelope sets' camera and 425 x 270 mm module):
// module A (box face) approaches from 1800 to 800 mm while it moves across the frame, turns
// (roll 10 -> 100 degrees) and tilts back and forth (+-20 and +-15 degrees); module B (starry
// night face) enters from the right at frame 50 and leaves on the left by frame 150; an object
// passes in front of the whole of A during frames 110-117; the light's gain and gradient change
// from frame to frame, with sensor noise.
//
// Per mode: per-frame centre error of each module while it is fully in view and not hidden,
// % of those frames within 5 px, frames lost (no detection of the module within half its
// diameter), re-acquisition delay of A after the occlusion (frames after the first frame it is
// visible again), track-id changes, and CPU ms per frame split by tracked frames (every module
// followed by its track) and detected frames (the whole frame identified), in the same run.
// In the deferred mode (TrackerOptions::defer_full_frames) the frames are given at 30 frames/s
// of wall time and a second thread identifies the deferred whole frames meanwhile, as a
// server's background thread does; its CPU time per whole frame counts as a detected frame's.
// That row depends on the machine's speed: the slower the whole frame, the later the modules
// it finds are reported.
// Writes tracking.csv (one row per mode) and tracking_frames.csv (per frame and module).
#include <time.h>

#include <algorithm>
#include <chrono>
#include <cmath>
#include <fstream>
#include <future>
#include <iostream>
#include <map>
#include <opencv2/core/utility.hpp>
#include <opencv2/imgcodecs.hpp>
#include <opencv2/imgproc.hpp>
#include <optional>
#include <string>
#include <thread>
#include <vector>

#include "absl/flags/flag.h"
#include "absl/flags/parse.h"
#include "absl/strings/str_format.h"
#include "bench/synthetic.h"
#include "core/identifier.h"
#include "core/outline.h"
#include "core/tracker.h"

ABSL_FLAG(std::string, data_dir, IAMRI_DATA_DIR, "opencv-doc data folder");
ABSL_FLAG(std::string, out_dir, ".", "where tracking.csv and tracking_frames.csv go");
ABSL_FLAG(int, frames, 180, "frames of the sequence (30 fps)");
ABSL_FLAG(std::vector<std::string>, modes,
          std::vector<std::string>({"flow", "region", "whole", "deferred"}),
          "modes to run: flow (optical flow), region (region search), whole (no tracking), "
          "deferred (optical flow, frames paced at 30 fps, whole frames identified on a second "
          "thread)");
ABSL_FLAG(int, stride, 1,
          "give the tracker every stride-th frame only and report the others skipped "
          "(Tracker::Skip), as a server that skips stale frames does");
ABSL_FLAG(std::string, write_sequence, "",
          "also write the frames (frame_NNN.png and frame_NNN.jpg) and templates (<id>.png) "
          "there, e.g. for `iamri load` over the ordered sequence");

namespace iamri::bench {
namespace {

constexpr double kPi = 3.14159265358979323846;
constexpr double kWithinPx = 5.0;
constexpr int kOcclusionBegin = 110;
constexpr int kOcclusionEnd = 118;  // First frame A is visible again.
constexpr int kBEnter = 50;
constexpr int kBLeave = 150;
// The JPEG copies of the sequence's frames (--write_sequence).
constexpr int kSequenceJpegQuality = 95;
constexpr int kTemplateWidthA = 480;
constexpr int kTemplateWidthB = 400;

struct Module {
  std::string id;
  cv::Mat face;  // The photograph's crop, rendered from.
  cv::Mat template_image;
};

struct Truth {
  bool present = false;    // Some of it is in the frame (not hidden).
  bool visible = false;    // All of it is in the frame and not hidden.
  cv::Matx33d homography;  // Template pixels -> frame pixels.
  cv::Point2d center;
  double diameter = 0.0;
};

// CPU milliseconds of the calling thread.
double CpuMs() {
  timespec t{};
  clock_gettime(CLOCK_THREAD_CPUTIME_ID, &t);
  return t.tv_sec * 1e3 + t.tv_nsec / 1e6;
}

ModulePose PoseA(int f) {
  ModulePose pose;
  pose.distance_mm = 1800.0 - 1000.0 * f / 179.0;
  pose.roll_deg = 10.0 + 0.5 * f;
  pose.tilt_x_deg = 20.0 * std::sin(2 * kPi * f / 120.0);
  pose.tilt_y_deg = 15.0 * std::cos(2 * kPi * f / 150.0);
  pose.center_px = {260.0 + 2.0 * f, 300.0 + 110.0 * std::sin(2 * kPi * f / 180.0)};
  return pose;
}

ModulePose PoseB(int f) {
  ModulePose pose;
  pose.distance_mm = 1500.0;
  pose.roll_deg = -20.0 + 0.3 * f;
  pose.tilt_x_deg = 10.0;
  pose.center_px = {1000.0 - 11.5 * (f - kBEnter), 690.0};
  return pose;
}

Truth MakeTruth(const cv::Matx33d& h, cv::Size template_size, cv::Size frame, bool hidden) {
  Truth truth;
  truth.homography = h;
  const std::vector<cv::Point2d> outline = MapPoints(h, RectangleOutline(template_size));
  truth.center = PolygonCentroid(outline);
  truth.diameter = PolygonDiameter(outline);
  int inside = 0;
  for (const cv::Point2d& p : outline) {
    inside += p.x >= 0 && p.y >= 0 && p.x < frame.width && p.y < frame.height;
  }
  const cv::Rect box = cv::boundingRect(std::vector<cv::Point2f>(outline.begin(), outline.end()));
  truth.present = !hidden && (box & cv::Rect(cv::Point(0, 0), frame)).area() > 0;
  truth.visible = !hidden && inside == static_cast<int>(outline.size());
  return truth;
}

// Pastes `face` through template -> frame homography `h` (template of `template_size`).
void Paste(const cv::Mat& face, cv::Size template_size, const cv::Matx33d& h, cv::Mat* frame) {
  const double sx = static_cast<double>(template_size.width) / face.cols;
  const double sy = static_cast<double>(template_size.height) / face.rows;
  const cv::Matx33d face_to_template(sx, 0, 0.5 * sx - 0.5, 0, sy, 0.5 * sy - 0.5, 0, 0, 1);
  const cv::Matx33d m = h * face_to_template;
  cv::Mat warped, mask;
  cv::warpPerspective(face, warped, m, frame->size(), cv::INTER_AREA);
  cv::warpPerspective(cv::Mat(face.size(), CV_8U, cv::Scalar(255)), mask, m, frame->size(),
                      cv::INTER_NEAREST);
  warped.copyTo(*frame, mask);
}

// Frame f and the truth of both modules.
cv::Mat RenderFrame(int f, const std::vector<Module>& modules, const cv::Mat& background,
                    const cv::Mat& occluder, const CameraModel& camera,
                    const ModuleGeometry& geometry, std::vector<Truth>* truths) {
  cv::Mat frame;
  cv::resize(background, frame, camera.frame, 0, 0, cv::INTER_AREA);
  truths->assign(2, Truth());
  const cv::Matx33d ha =
      ModuleHomography(camera, geometry, PoseA(f), modules[0].template_image.size());
  Paste(modules[0].face, modules[0].template_image.size(), ha, &frame);
  const bool hidden = f >= kOcclusionBegin && f < kOcclusionEnd;
  (*truths)[0] = MakeTruth(ha, modules[0].template_image.size(), camera.frame, hidden);
  if (hidden) {
    // An object passes in front of the whole of A, left to right.
    const double side = (*truths)[0].diameter * 1.15;
    const double progress = (f - kOcclusionBegin + 0.5) / (kOcclusionEnd - kOcclusionBegin);
    const cv::Point2d c = (*truths)[0].center + cv::Point2d((progress - 0.5) * 0.1 * side, 0);
    cv::Rect cover(cvRound(c.x - side / 2), cvRound(c.y - side / 2), cvRound(side), cvRound(side));
    cover &= cv::Rect(cv::Point(0, 0), frame.size());
    cv::Mat patch;
    cv::resize(occluder, patch, cover.size(), 0, 0, cv::INTER_AREA);
    patch.copyTo(frame(cover));
  }
  if (f >= kBEnter && f < kBLeave) {
    const cv::Matx33d hb =
        ModuleHomography(camera, geometry, PoseB(f), modules[1].template_image.size());
    Paste(modules[1].face, modules[1].template_image.size(), hb, &frame);
    (*truths)[1] = MakeTruth(hb, modules[1].template_image.size(), camera.frame, false);
  }
  // Changing light: a global gain and a left-right gradient that sweeps, then sensor noise.
  cv::Mat light(frame.size(), CV_32F);
  const double gain = 0.85 + 0.3 * std::sin(2 * kPi * f / 90.0);
  const double tilt = 0.35 * std::sin(2 * kPi * f / 70.0);
  for (int x = 0; x < frame.cols; ++x) {
    light.col(x).setTo(gain * (1.0 + tilt * (2.0 * x / frame.cols - 1.0)));
  }
  cv::Mat lit;
  frame.convertTo(lit, CV_32F);
  lit = lit.mul(light);
  cv::Mat noise(frame.size(), CV_32F);
  cv::RNG rng(1000 + f);
  rng.fill(noise, cv::RNG::NORMAL, 0.0, 2.0);
  lit += noise;
  lit.convertTo(frame, CV_8U);
  return frame;
}

struct ModeResult {
  std::string mode;
  int visible = 0, found = 0, within = 0;
  std::vector<double> errors;
  int reacquire = -1;  // Frames after kOcclusionEnd; -1: never.
  bool same_id_after_occlusion = false;
  int id_changes = 0;
  int false_detections = 0;
  std::vector<double> tracked_ms, detected_ms;
};

double Median(std::vector<double> v) {
  if (v.empty()) return NAN;
  std::sort(v.begin(), v.end());
  return v[v.size() / 2];
}
double Percentile(std::vector<double> v, double p) {
  if (v.empty()) return NAN;
  std::sort(v.begin(), v.end());
  return v[std::min(v.size() - 1, static_cast<size_t>(p * v.size()))];
}

// Scores one frame's detections against the truth; appends the per-frame lines.
void Score(int f, const std::vector<Module>& modules, const std::vector<Truth>& truths,
           const std::vector<Detection>& detections, ModeResult* r, std::vector<int64_t>* ids,
           std::ofstream* frames_csv) {
  std::vector<bool> used(detections.size(), false);
  for (size_t m = 0; m < modules.size(); ++m) {
    const Truth& t = truths[m];
    int best = -1;
    double best_error = INFINITY;
    for (size_t i = 0; i < detections.size(); ++i) {
      if (detections[i].template_id != modules[m].id) continue;
      const double e = cv::norm(detections[i].center - t.center);
      if (t.present && e < t.diameter / 2 && e < best_error) {
        best = static_cast<int>(i);
        best_error = e;
      }
    }
    if (best >= 0) used[best] = true;
    if (!t.visible) continue;
    ++r->visible;
    const bool found = best >= 0;
    *frames_csv << absl::StrFormat("%s,%d,%s,%d,%s,%d,%d\n", r->mode, f, modules[m].id, found,
                                   found ? absl::StrFormat("%.3f", best_error) : "",
                                   found ? detections[best].track_id : 0,
                                   found && detections[best].tracked);
    if (!found) continue;
    ++r->found;
    r->errors.push_back(best_error);
    r->within += best_error <= kWithinPx;
    const int64_t id = detections[best].track_id;
    if (m == 0 && f >= kOcclusionEnd && r->reacquire < 0) {
      r->reacquire = f - kOcclusionEnd;
      r->same_id_after_occlusion = id == (*ids)[m];
    } else if ((*ids)[m] != 0 && id != (*ids)[m]) {
      ++r->id_changes;
    }
    (*ids)[m] = id;
  }
  for (bool u : used) r->false_detections += u ? 0 : 1;
}

ModeResult RunMode(const std::string& mode, const Identifier& identifier,
                   const TrackerOptions& options, const std::vector<Module>& modules,
                   const std::vector<const Template*>& templates,
                   const std::vector<cv::Mat>& frames,
                   const std::vector<std::vector<Truth>>& truths, std::ofstream* frames_csv) {
  ModeResult r;
  r.mode = mode;
  absl::StatusOr<std::unique_ptr<Tracker>> tracker = Tracker::Create(&identifier, options);
  if (!tracker.ok()) {
    std::cerr << tracker.status() << "\n";
    return r;
  }
  std::vector<int64_t> ids(modules.size(), 0);
  const int stride = std::max(1, absl::GetFlag(FLAGS_stride));
  // The deferred mode: the frames' wall-clock pace, and the identification running on a second
  // thread (its CPU milliseconds).
  const auto start = std::chrono::steady_clock::now();
  const auto period = std::chrono::microseconds(1000000 / 30);
  std::future<double> deferred;
  const auto collect = [&](bool wait) {
    if (deferred.valid() &&
        (wait || deferred.wait_for(std::chrono::seconds(0)) == std::future_status::ready)) {
      r.detected_ms.push_back(deferred.get());
    }
  };
  for (size_t f = 0; f < frames.size(); f += stride) {
    if (f > 0) (*tracker)->Skip(stride - 1);
    if (options.defer_full_frames) {
      std::this_thread::sleep_until(start + period * static_cast<int64_t>(f));
      collect(false);
    }
    const double begin = CpuMs();
    absl::StatusOr<TrackedFrame> answer =
        (*tracker)->Track(frames[f], templates, IdentifyOptions());
    const double ms = CpuMs() - begin;
    if (!answer.ok()) {
      std::cerr << "frame " << f << ": " << answer.status() << "\n";
      continue;
    }
    (answer->full_detection ? r.detected_ms : r.tracked_ms).push_back(ms);
    if (answer->full_frame_deferred) {
      collect(true);
      deferred = std::async(std::launch::async, [&tracker, &templates] {
        const double identify_begin = CpuMs();
        const absl::Status identified = (*tracker)->IdentifyDeferred(templates, {});
        if (!identified.ok()) std::cerr << "deferred: " << identified << "\n";
        return CpuMs() - identify_begin;
      });
    }
    Score(static_cast<int>(f), modules, truths[f], answer->result.detections, &r, &ids, frames_csv);
  }
  collect(true);
  return r;
}

int Main() {
  cv::setNumThreads(1);
  const std::string data = absl::GetFlag(FLAGS_data_dir);
  EnvelopeOptions envelope;
  envelope.textures = {"box.png", "starry_night.jpg"};
  absl::StatusOr<std::vector<ModuleTexture>> textures = LoadModuleTextures(data, envelope);
  envelope.backgrounds = {"building.jpg", "board.jpg"};
  absl::StatusOr<std::vector<NamedImage>> backgrounds = LoadEnvelopeBackgrounds(data, envelope);
  if (!textures.ok() || !backgrounds.ok()) {
    std::cerr << "tracking: " << (textures.ok() ? backgrounds.status() : textures.status()) << "\n";
    return 1;
  }
  absl::StatusOr<Identifier> identifier = Identifier::Create(IdentifierOptions());
  if (!identifier.ok()) return 1;
  std::vector<Module> modules;
  std::vector<Template> prepared;
  const int widths[] = {kTemplateWidthA, kTemplateWidthB};
  for (int i = 0; i < 2; ++i) {
    Module m;
    m.id = (*textures)[i].name;
    m.face = (*textures)[i].face;
    const int w = widths[i];
    cv::resize(m.face, m.template_image,
               cv::Size(w, cvRound(w * static_cast<double>(m.face.rows) / m.face.cols)), 0, 0,
               cv::INTER_AREA);
    absl::StatusOr<Template> t = identifier->PrepareTemplate(m.id, m.template_image);
    if (!t.ok()) {
      std::cerr << t.status() << "\n";
      return 1;
    }
    prepared.push_back(*std::move(t));
    modules.push_back(std::move(m));
  }
  const std::vector<const Template*> templates = {&prepared[0], &prepared[1]};
  std::vector<cv::Mat> frames;
  std::vector<std::vector<Truth>> truths(absl::GetFlag(FLAGS_frames));
  for (int f = 0; f < absl::GetFlag(FLAGS_frames); ++f) {
    frames.push_back(RenderFrame(f, modules, (*backgrounds)[0].gray, (*backgrounds)[1].gray,
                                 envelope.camera, envelope.module, &truths[f]));
  }
  if (const std::string folder = absl::GetFlag(FLAGS_write_sequence); !folder.empty()) {
    // PNG (lossless) and JPEG of quality kSequenceJpegQuality (what a camera streams).
    for (size_t f = 0; f < frames.size(); ++f) {
      cv::imwrite(absl::StrFormat("%s/frame_%03d.png", folder, f), frames[f]);
      cv::imwrite(absl::StrFormat("%s/frame_%03d.jpg", folder, f), frames[f],
                  {cv::IMWRITE_JPEG_QUALITY, kSequenceJpegQuality});
    }
    for (const Module& m : modules) cv::imwrite(folder + "/" + m.id + ".png", m.template_image);
  }
  const std::string out = absl::GetFlag(FLAGS_out_dir);
  std::ofstream frames_csv(out + "/tracking_frames.csv");
  frames_csv << "mode,frame,module,found,center_error_px,track_id,tracked\n";
  std::vector<std::pair<std::string, TrackerOptions>> modes;
  const std::vector<std::string> wanted = absl::GetFlag(FLAGS_modes);
  const auto want = [&](const char* mode) {
    return std::find(wanted.begin(), wanted.end(), mode) != wanted.end();
  };
  if (want("flow")) modes.emplace_back("optical flow", TrackerOptions());
  if (want("region")) {
    TrackerOptions region;
    region.local_search = LocalSearch::kRegion;
    modes.emplace_back("region search", region);
  }
  if (want("whole")) {
    TrackerOptions every;
    every.full_frame_every = 1;
    modes.emplace_back("no tracking (every frame whole)", every);
  }
  if (want("deferred")) {
    TrackerOptions deferred;
    deferred.defer_full_frames = true;
    modes.emplace_back("optical flow; whole frames deferred to a second thread at 30 fps",
                       deferred);
  }
  std::ofstream csv(out + "/tracking.csv");
  csv << "mode,frames,visible,found,within_5px_pct,median_error_px,p95_error_px,frames_lost,"
         "reacquire_frames,same_id_after_occlusion,id_changes,false_detections,tracked_frames,"
         "detected_frames,tracked_cpu_ms,detected_cpu_ms\n";
  for (const auto& [name, options] : modes) {
    const ModeResult r =
        RunMode(name, *identifier, options, modules, templates, frames, truths, &frames_csv);
    const std::string line = absl::StrFormat(
        "%s,%d,%d,%d,%.2f,%.3f,%.3f,%d,%d,%d,%d,%d,%d,%d,%.2f,%.2f", r.mode, frames.size(),
        r.visible, r.found, r.visible ? 100.0 * r.within / r.visible : 0.0, Median(r.errors),
        Percentile(r.errors, 0.95), r.visible - r.found, r.reacquire, r.same_id_after_occlusion,
        r.id_changes, r.false_detections, r.tracked_ms.size(), r.detected_ms.size(),
        Median(r.tracked_ms), Median(r.detected_ms));
    csv << line << "\n";
    std::cout << line << std::endl;
  }
  return 0;
}

}  // namespace
}  // namespace iamri::bench

int main(int argc, char** argv) {
  absl::ParseCommandLine(argc, argv);
  return iamri::bench::Main();
}
