// The benchmark harness of issue 3: runs every extractor (ORB, MA, Y-ORB, S-ORB, IAMRI) with the
// shared descriptor, matching and homography stages, and IAMRI's full Identifier, over
//   - the generated Light / Scale / Blur sets (iamri_make_datasets),
//   - the Oxford affine benchmark (img1 against img2..img6 of each sequence), when present,
//   - box.png in box_in_scene.png (opencv-doc), against a SIFT reference homography,
//   - the envelope sets env_* (issue 8): per configuration (--configs) the module instances
//     found within 5 px of their true centre, false detections, duplicates and time per frame,
//     and on env_light the illumination ablation per light-strength bin; with --configs pose,
//     the pose error of the default configuration given the sets' camera and module size, beside
//     cv::solvePnP (SOLVEPNP_IPPE) on the true corners (pose.csv),
// and writes CSV files into --out_dir for bench/report.py. Single-threaded (cv::setNumThreads(1)),
// with the heap settings the server runs with (core/heap.h, KeepFreedMemory): by glibc's defaults
// each frame's large buffers would be faulted in afresh, at 15 us per 4 KiB page on this VM (on
// the Scale set IAMRI's Extract then took 17.8 instead of 9.8 ms of CPU per frame).
//
//   iamri_bench_harness --datasets_dir=.cache/datasets --out_dir=build/bench-results
//   iamri_bench_harness --sets=env_far --configs=default     # one envelope row, quickly
#include <algorithm>
#include <filesystem>
#include <fstream>
#include <iterator>
#include <iostream>
#include <limits>
#include <map>
#include <memory>
#include <opencv2/calib3d.hpp>
#include <opencv2/core.hpp>
#include <opencv2/features2d.hpp>
#include <opencv2/imgcodecs.hpp>
#include <optional>
#include <string>
#include <utility>
#include <vector>

#include "absl/flags/flag.h"
#include "absl/flags/parse.h"
#include "absl/status/status.h"
#include "absl/strings/match.h"
#include "absl/strings/numbers.h"
#include "absl/strings/str_cat.h"
#include "absl/strings/str_format.h"
#include "absl/strings/str_join.h"
#include "absl/strings/str_split.h"
#include "absl/types/span.h"
#include "bench/extractors.h"
#include "bench/metrics.h"
#include "bench/pipeline.h"
#include "bench/synthetic.h"
#include "core/heap.h"
#include "core/identifier.h"
#include "core/outline.h"
#include "core/pose.h"

ABSL_FLAG(std::string, datasets_dir, ".cache/datasets",
          "Folder of the generated light/scale/blur sets");
ABSL_FLAG(std::string, oxford_dir, IAMRI_OXFORD_DIR,
          "Folder of the Oxford affine benchmark (skipped when absent)");
ABSL_FLAG(std::string, data_dir, IAMRI_DATA_DIR, "Folder of the opencv-doc photographs");
ABSL_FLAG(std::string, out_dir, "build/bench-results", "Folder the CSV files are written to");
ABSL_FLAG(std::string, sets,
          "light,scale,blur,oxford,box,env_near,env_far,env_tilt,env_blur,env_light,env_multi,"
          "env_mixed,env_none,env_fisheye,env_occluded,env_edge,env_steep,env_plain",
          "Comma-separated sets to run");
ABSL_FLAG(std::string, configs,
          "default,paper,no-second-look,index,crowd,sift,orb,ablation,pose",
          "Configurations run on the envelope sets: default, paper (IAMRI presets), "
          "no-second-look (the defaults without core/second_look.h), no-template-views "
          "(the defaults without core/template_views.h's views), index (the "
          "defaults through the template index; index-N: its vote forced, min_votes N; crowd: "
          "through the index beside --crowd_templates templates of other modules), sift "
          "(SIFT + MAGSAC), orb (ORB + RANSAC), ablation (env_light: enhancement off / paper / "
          "ours), pose (default given the camera and module size: pose.csv)");
ABSL_FLAG(int, crowd_templates, 100,
          "Templates of other modules (bench/synthetic.h CrowdTemplates) registered beside each "
          "set's own in the 'crowd' configuration");
ABSL_FLAG(int, table_images, 3,
          "Light frames of the per-image uniformity and time table (the paper's Table 2 uses 3)");
ABSL_FLAG(int, timing_repeats, 5,
          "Timed repetitions (median reported) of the extractions of the Table 2 frames");

namespace iamri::bench {
namespace {

constexpr double kNaN = std::numeric_limits<double>::quiet_NaN();
constexpr int kOxfordImages = 6;

// SIFT reference for box / box_in_scene: Lowe's ratio test (0.75) and a RANSAC fit with a
// 1.5 px threshold, many iterations and high confidence; it stands in for the missing ground
// truth and is labelled "reference" in the results.
constexpr double kSiftRatio = 0.75;
constexpr double kReferenceThresholdPx = 1.5;
constexpr int kReferenceIterations = 20000;
constexpr double kReferenceConfidence = 0.9999;

std::string Num(double value) {
  if (std::isnan(value)) return "nan";
  if (std::isinf(value)) return value < 0 ? "-inf" : "inf";
  return absl::StrFormat("%.6g", value);
}

class Csv {
 public:
  Csv(const std::string& path, const std::vector<std::string>& header) : out_(path) { Row(header); }
  void Row(const std::vector<std::string>& fields) { out_ << absl::StrJoin(fields, ",") << "\n"; }
  bool ok() const { return static_cast<bool>(out_); }

 private:
  std::ofstream out_;
};

std::vector<cv::Point2f> Points(const std::vector<cv::KeyPoint>& keypoints) {
  std::vector<cv::Point2f> out;
  out.reserve(keypoints.size());
  for (const cv::KeyPoint& kp : keypoints) out.push_back(kp.pt);
  return out;
}

double Median(std::vector<double> values) {
  if (values.empty()) return kNaN;
  std::sort(values.begin(), values.end());
  const size_t n = values.size();
  return n % 2 == 1 ? values[n / 2] : 0.5 * (values[n / 2 - 1] + values[n / 2]);
}

// One evaluation unit: a template (or reference image) against a frame.
struct Pair {
  std::string dataset;
  std::string image;         // Frame name.
  std::string template_key;  // Cache key of the template features; also the template id.
  cv::Mat template_gray;
  cv::Mat frame_gray;
  // The frame before photometric degradation (generated sets; empty otherwise). Detection is
  // also scored from it to the frame, through the identity.
  cv::Mat clean_gray;
  bool has_template = false;  // The frame shows the template, with true (or reference) H.
  cv::Matx33d homography = cv::Matx33d::eye();
  bool table = false;      // A Table 2 frame: timed with repetitions.
  bool overlay = false;    // Keypoints written for the Fig. 8 overlays.
  bool uniformity = true;  // Frame uniformity recorded.
};

class Harness {
 public:
  static absl::StatusOr<std::unique_ptr<Harness>> Create(const std::string& out_dir) {
    absl::StatusOr<std::vector<std::unique_ptr<KeypointExtractor>>> extractors =
        MakeAllExtractors();
    if (!extractors.ok()) return extractors.status();
    absl::StatusOr<Identifier> identifier = Identifier::Create(IdentifierOptions());
    if (!identifier.ok()) return identifier.status();
    absl::StatusOr<FeatureExtractor> iamri = FeatureExtractor::Create(ExtractorOptions());
    if (!iamri.ok()) return iamri.status();
    return std::unique_ptr<Harness>(
        new Harness(out_dir, *std::move(extractors), *std::move(identifier), *std::move(iamri)));
  }

  // Uniformity of a reference image that is not itself a frame (Oxford img1).
  absl::Status RecordUniformity(const std::string& dataset, const std::string& image,
                                const cv::Mat& gray) {
    for (const auto& extractor : extractors_) {
      absl::StatusOr<ExtractedFeatures> f = ExtractWith(*extractor, gray);
      if (!f.ok()) return f.status();
      WriteUniformity(dataset, image, extractor->name(), gray.size(), *f, f->times.total_ms,
                      f->times.cpu_ms, false);
    }
    return absl::OkStatus();
  }

  // The full Identifier on `dataset`'s frames with the template so far: located within the
  // guidance bound / frames, then each frame's centre error (px; "-": not found).
  std::string IdentifierSummary(const std::string& dataset) const {
    const auto t = identifier_tallies_.find(dataset);
    if (t == identifier_tallies_.end()) return "no frame with the template";
    return absl::StrCat(t->second.located, "/", t->second.frames, " within ", kGuidanceBoundPx,
                        " px (", absl::StrJoin(t->second.errors, ", "), " px)");
  }
  // Located / frames of the full Identifier over the datasets starting with `prefix`.
  std::pair<int, int> IdentifierLocated(const std::string& prefix) const {
    std::pair<int, int> total{0, 0};
    for (const auto& [dataset, tally] : identifier_tallies_) {
      if (!absl::StartsWith(dataset, prefix)) continue;
      total.first += tally.located;
      total.second += tally.frames;
    }
    return total;
  }

  absl::Status Evaluate(const Pair& pair) {
    const std::vector<cv::Point2d> outline = RectangleOutline(pair.template_gray.size());
    const std::vector<cv::Point2d> true_outline = MapPoints(pair.homography, outline);
    const int repeats = pair.table ? timing_repeats_ : 1;
    for (const auto& extractor : extractors_) {
      const std::string name = extractor->name();
      auto cached = template_features_.find({name, pair.template_key});
      if (cached == template_features_.end()) {
        absl::StatusOr<ExtractedFeatures> t = ExtractWith(*extractor, pair.template_gray);
        if (!t.ok()) return t.status();
        cached = template_features_.emplace(std::make_pair(name, pair.template_key), *t).first;
      }
      const Features& tf = cached->second.features;
      std::vector<double> totals;
      std::vector<double> cpus;
      absl::StatusOr<ExtractedFeatures> f;
      for (int r = 0; r < repeats; ++r) {
        f = ExtractWith(*extractor, pair.frame_gray);
        if (!f.ok()) return f.status();
        totals.push_back(f->times.total_ms);
        cpus.push_back(f->times.cpu_ms);
      }
      const Features& ff = f->features;
      if (pair.uniformity) {
        WriteUniformity(pair.dataset, pair.image, name, pair.frame_gray.size(), *f, Median(totals),
                        Median(cpus), pair.table);
      }
      if (pair.overlay) {
        for (const cv::KeyPoint& kp : ff.keypoints) {
          keypoints_.Row({pair.dataset, pair.image, name, Num(kp.pt.x), Num(kp.pt.y),
                          absl::StrCat(kp.octave)});
        }
      }
      if (pair.has_template) {
        WriteDetection(pair, name, pair.dataset.rfind("oxford-", 0) == 0 ? "img1" : "template",
                       EvaluateDetection(Points(tf.keypoints), tf.image_size, Points(ff.keypoints),
                                         ff.image_size, pair.homography));
      }
      if (!pair.clean_gray.empty()) {
        absl::StatusOr<ExtractedFeatures> c = ExtractWith(*extractor, pair.clean_gray);
        if (!c.ok()) return c.status();
        WriteDetection(pair, name, "clean",
                       EvaluateDetection(Points(c->features.keypoints), c->features.image_size,
                                         Points(ff.keypoints), ff.image_size, cv::Matx33d::eye()));
      }
      const Clock::time_point match_start = Clock::now();
      const std::vector<Correspondence> correspondences = MatchFeatures(tf, ff);
      const double match_ms = MillisecondsSince(match_start);
      std::vector<cv::Point2f> template_pts;
      std::vector<cv::Point2f> frame_pts;
      for (const Correspondence& c : correspondences) {
        template_pts.push_back(c.template_pt);
        frame_pts.push_back(c.frame_pt);
      }
      for (Estimator estimator : kAllEstimators) {
        const EstimateResult r = Estimate(estimator, correspondences, outline, estimator_options_);
        const std::string estimator_name = EstimatorName(estimator);
        if (pair.has_template) {
          const MatchingScore m =
              EvaluateMatching(template_pts, frame_pts, r.inliers, pair.homography);
          matching_.Row({pair.dataset, pair.image, name, estimator_name, absl::StrCat(m.putative),
                         absl::StrCat(m.correct_putative), absl::StrCat(m.kept),
                         absl::StrCat(m.correct_kept), Num(m.precision), Num(m.recall), Num(m.f),
                         r.found ? "1" : "0", Num(match_ms), Num(r.ms)});
        }
        WriteLocalization(pair, name, estimator_name, r.found, true_outline,
                          r.found ? MapPoints(r.homography, outline) : std::vector<cv::Point2d>());
      }
    }
    return EvaluateIdentifier(pair, true_outline, repeats);
  }

  bool ok() const {
    return uniformity_.ok() && detection_.ok() && matching_.ok() && localization_.ok() &&
           timing_.ok() && keypoints_.ok() && identification_.ok();
  }

 private:
  Harness(const std::string& out_dir, std::vector<std::unique_ptr<KeypointExtractor>> extractors,
          Identifier identifier, FeatureExtractor iamri)
      : extractors_(std::move(extractors)),
        identifier_(std::move(identifier)),
        iamri_(std::move(iamri)),
        timing_repeats_(std::max(1, absl::GetFlag(FLAGS_timing_repeats))),
        uniformity_(out_dir + "/uniformity.csv",
                    {"dataset", "image", "extractor", "keypoints", "u", "grid_cv", "pyramid_ms",
                     "detect_ms", "descriptor_ms", "total_ms", "cpu_ms", "table"}),
        detection_(out_dir + "/detection.csv",
                   {"dataset", "image", "reference", "extractor", "tp", "fp", "fn", "tn",
                    "precision", "recall", "accuracy", "f1"}),
        matching_(
            out_dir + "/matching.csv",
            {"dataset", "image", "extractor", "estimator", "putative", "correct_putative", "kept",
             "correct_kept", "precision", "recall", "f", "found", "matching_ms", "estimator_ms"}),
        localization_(out_dir + "/localization.csv",
                      {"dataset", "image", "extractor", "estimator", "has_template", "found",
                       "center_px", "mean_corner_px"}),
        timing_(out_dir + "/timing.csv",
                {"dataset", "image", "method", "width", "height", "keypoints", "total_ms", "cpu_ms",
                 "pyramid_ms", "fast_ms", "quadtree_ms", "enhancement_ms", "descriptor_ms",
                 "matching_ms", "ransac_ms", "refinement_ms", "second_look_ms", "table"}),
        keypoints_(out_dir + "/keypoints.csv",
                   {"dataset", "image", "extractor", "x", "y", "level"}),
        identification_(out_dir + "/identification.csv",
                        {"dataset", "image", "template", "kind", "x0", "y0", "x1", "y1"}) {}

  // For the Fig. 11 plot: the Identifier's inlier pairs (kind "inlier": template x0 y0 -> frame
  // x1 y1) and the true and found outlines (kinds "true" / "found": edges from vertex x0 y0 to
  // the next vertex x1 y1), untimed.
  absl::Status WriteIdentification(const Pair& pair, absl::Span<const Template* const> templates,
                                   const std::vector<cv::Point2d>& true_outline) {
    IdentifyOptions options;
    options.include_inlier_pairs = true;
    absl::StatusOr<IdentifyResult> result =
        identifier_.Identify(pair.frame_gray, templates, options);
    if (!result.ok()) return result.status();
    auto edges = [&](const std::string& kind, const std::vector<cv::Point2d>& outline) {
      for (size_t i = 0; i < outline.size(); ++i) {
        const cv::Point2d& a = outline[i];
        const cv::Point2d& b = outline[(i + 1) % outline.size()];
        identification_.Row({pair.dataset, pair.image, pair.template_key, kind, Num(a.x), Num(a.y),
                             Num(b.x), Num(b.y)});
      }
    };
    if (pair.has_template) edges("true", true_outline);
    if (!result->detections.empty()) {
      const Detection& d = result->detections.front();
      edges("found", d.outline);
      for (const auto& [t, f] : d.inlier_pairs) {
        identification_.Row({pair.dataset, pair.image, pair.template_key, "inlier", Num(t.x),
                             Num(t.y), Num(f.x), Num(f.y)});
      }
    }
    return absl::OkStatus();
  }

  void WriteUniformity(const std::string& dataset, const std::string& image,
                       const std::string& extractor, cv::Size size, const ExtractedFeatures& f,
                       double total_ms, double cpu_ms, bool table) {
    const Uniformity u = ComputeUniformity(Points(f.features.keypoints), size);
    uniformity_.Row({dataset, image, extractor, absl::StrCat(f.features.keypoints.size()), Num(u.u),
                     Num(u.grid_cv), Num(f.times.pyramid_ms), Num(f.times.detect_ms),
                     Num(f.times.descriptor_ms), Num(total_ms), Num(cpu_ms), table ? "1" : "0"});
  }

  // `reference`: what image A was: "template", "clean" (the undegraded frame) or "img1".
  void WriteDetection(const Pair& pair, const std::string& extractor, const std::string& reference,
                      const DetectionScore& d) {
    detection_.Row({pair.dataset, pair.image, reference, extractor, absl::StrCat(d.tp),
                    absl::StrCat(d.fp), absl::StrCat(d.fn), absl::StrCat(d.tn), Num(d.precision),
                    Num(d.recall), Num(d.accuracy), Num(d.f1)});
  }

  // Returns the centre error (NaN when not found or without the template).
  double WriteLocalization(const Pair& pair, const std::string& extractor,
                           const std::string& estimator, bool found,
                           const std::vector<cv::Point2d>& true_outline,
                           const std::vector<cv::Point2d>& found_outline) {
    double center = kNaN;
    double corner = kNaN;
    if (found && pair.has_template) {
      const LocalizationError e = EvaluateLocalization(true_outline, found_outline);
      center = e.center_px;
      corner = e.mean_corner_px;
    }
    localization_.Row({pair.dataset, pair.image, extractor, estimator,
                       pair.has_template ? "1" : "0", found ? "1" : "0", Num(center), Num(corner)});
    return center;
  }

  void WriteTiming(const Pair& pair, const std::string& method, int keypoints,
                   const std::vector<double>& totals, const std::vector<double>& cpus,
                   const StageTimings& t) {
    timing_.Row({pair.dataset, pair.image, method, absl::StrCat(pair.frame_gray.cols),
                 absl::StrCat(pair.frame_gray.rows), absl::StrCat(keypoints), Num(Median(totals)),
                 Num(Median(cpus)), Num(t.pyramid_ms), Num(t.fast_ms), Num(t.quadtree_ms),
                 Num(t.enhancement_ms), Num(t.descriptor_ms), Num(t.matching_ms), Num(t.ransac_ms),
                 Num(t.refinement_ms), Num(t.second_look_ms), pair.table ? "1" : "0"});
  }

  // The full Identifier (localization), and per-frame times of IAMRI's own Extract and of
  // cv::ORB detectAndCompute on the same frame.
  absl::Status EvaluateIdentifier(const Pair& pair, const std::vector<cv::Point2d>& true_outline,
                                  int repeats) {
    auto cached = templates_.find(pair.template_key);
    if (cached == templates_.end()) {
      absl::StatusOr<Template> t =
          identifier_.PrepareTemplate(pair.template_key, pair.template_gray);
      if (!t.ok()) return t.status();
      cached = templates_.emplace(pair.template_key, *std::move(t)).first;
    }
    const Template* templates[] = {&cached->second};
    std::vector<double> totals;
    std::vector<double> cpus;
    absl::StatusOr<IdentifyResult> result;
    for (int r = 0; r < repeats; ++r) {
      const Clock::time_point start = Clock::now();
      const int64_t start_cpu = ThreadCpuNs();
      result = identifier_.Identify(pair.frame_gray, templates, IdentifyOptions());
      if (!result.ok()) return result.status();
      totals.push_back(MillisecondsSince(start));
      cpus.push_back(CpuMillisecondsSince(start_cpu));
    }
    const bool found = !result->detections.empty();
    const double center =
        WriteLocalization(pair, "IAMRI", "Identifier", found, true_outline,
                          found ? result->detections.front().outline : std::vector<cv::Point2d>());
    if (pair.has_template) {
      IdentifierTally& tally = identifier_tallies_[pair.dataset];
      ++tally.frames;
      tally.located += center <= kGuidanceBoundPx;  // NaN: not located.
      tally.errors.push_back(
          absl::StrCat(pair.image, " ", found ? absl::StrFormat("%.2f", center) : "-"));
    }
    WriteTiming(pair, "IAMRI Identify", result->frame_features, totals, cpus, result->timings);
    if (pair.overlay) {
      if (absl::Status s = WriteIdentification(pair, templates, true_outline); !s.ok()) return s;
    }

    totals.clear();
    cpus.clear();
    absl::StatusOr<Extraction> extraction;
    for (int r = 0; r < repeats; ++r) {
      const int64_t start_cpu = ThreadCpuNs();
      extraction = iamri_.Extract(pair.frame_gray);
      if (!extraction.ok()) return extraction.status();
      totals.push_back(extraction->timings.total_ms);
      cpus.push_back(CpuMillisecondsSince(start_cpu));
    }
    WriteTiming(pair, "IAMRI Extract", static_cast<int>(extraction->features.keypoints.size()),
                totals, cpus, extraction->timings);

    totals.clear();
    cpus.clear();
    cv::Ptr<cv::ORB> orb = MakeCvOrb();
    std::vector<cv::KeyPoint> keypoints;
    for (int r = 0; r < repeats; ++r) {
      cv::Mat descriptors;
      keypoints.clear();
      const Clock::time_point start = Clock::now();
      const int64_t start_cpu = ThreadCpuNs();
      orb->detectAndCompute(pair.frame_gray, cv::noArray(), keypoints, descriptors);
      totals.push_back(MillisecondsSince(start));
      cpus.push_back(CpuMillisecondsSince(start_cpu));
    }
    WriteTiming(pair, "cv::ORB detectAndCompute", static_cast<int>(keypoints.size()), totals, cpus,
                StageTimings());
    return absl::OkStatus();
  }

  struct IdentifierTally {
    int frames = 0;
    int located = 0;
    std::vector<std::string> errors;  // "image error" per frame.
  };

  std::vector<std::unique_ptr<KeypointExtractor>> extractors_;
  Identifier identifier_;
  std::map<std::string, IdentifierTally> identifier_tallies_;
  FeatureExtractor iamri_;
  int timing_repeats_;
  EstimatorOptions estimator_options_;
  std::map<std::pair<std::string, std::string>, ExtractedFeatures> template_features_;
  std::map<std::string, Template> templates_;
  Csv uniformity_;
  Csv detection_;
  Csv matching_;
  Csv localization_;
  Csv timing_;
  Csv keypoints_;
  Csv identification_;
};

absl::Status RunGenerated(Harness& harness, const std::string& folder, const std::string& name) {
  absl::StatusOr<Dataset> dataset = ReadDataset(folder, name);
  if (!dataset.ok()) return dataset.status();
  std::map<std::string, cv::Mat> templates;
  for (const NamedImage& t : dataset->templates) templates[t.name] = t.gray;
  const int table_images = absl::GetFlag(FLAGS_table_images);
  int index = 0;
  for (const FrameTruth& truth : dataset->frames) {
    Pair pair;
    pair.dataset = name;
    pair.image = truth.frame;
    pair.template_key = absl::StrCat(name, ".", truth.template_name);
    const auto t = templates.find(truth.template_name);
    if (t == templates.end()) {
      return absl::DataLossError(absl::StrCat(name, ": no template ", truth.template_name));
    }
    pair.template_gray = t->second;
    pair.frame_gray = cv::imread(folder + "/" + truth.frame, cv::IMREAD_GRAYSCALE);
    if (pair.frame_gray.empty()) {
      return absl::NotFoundError(absl::StrCat("cannot read ", folder, "/", truth.frame));
    }
    pair.clean_gray = cv::imread(folder + "/" + truth.clean, cv::IMREAD_GRAYSCALE);
    if (pair.clean_gray.empty()) {
      return absl::NotFoundError(absl::StrCat("cannot read ", folder, "/", truth.clean));
    }
    pair.has_template = truth.has_template;
    pair.homography = truth.homography;
    pair.table = name == "light" && index < table_images;
    pair.overlay = pair.table;
    if (absl::Status s = harness.Evaluate(pair); !s.ok()) return s;
    ++index;
  }
  std::cout << "harness: " << name << ": " << index << " frames\n";
  return absl::OkStatus();
}

absl::StatusOr<cv::Matx33d> ReadMatrix(const std::string& path) {
  std::ifstream in(path);
  cv::Matx33d h;
  for (int k = 0; k < 9; ++k) {
    if (!(in >> h.val[k])) return absl::DataLossError(absl::StrCat("cannot read ", path));
  }
  return h;
}

absl::Status RunOxford(Harness& harness, const std::string& root) {
  std::vector<std::string> sequences;
  for (const auto& entry : std::filesystem::directory_iterator(root)) {
    if (entry.is_directory()) sequences.push_back(entry.path().filename().string());
  }
  std::sort(sequences.begin(), sequences.end());
  for (const std::string& sequence : sequences) {
    const std::string folder = root + "/" + sequence;
    const cv::Mat first = cv::imread(folder + "/img1.png", cv::IMREAD_GRAYSCALE);
    if (first.empty())
      return absl::NotFoundError(absl::StrCat("cannot read ", folder, "/img1.png"));
    const std::string dataset = absl::StrCat("oxford-", sequence);
    if (absl::Status s = harness.RecordUniformity(dataset, "img1.png", first); !s.ok()) return s;
    for (int k = 2; k <= kOxfordImages; ++k) {
      absl::StatusOr<cv::Matx33d> h = ReadMatrix(absl::StrCat(folder, "/H1to", k, "p"));
      if (!h.ok()) return h.status();
      Pair pair;
      pair.dataset = dataset;
      pair.image = absl::StrCat("img", k, ".png");
      pair.template_key = absl::StrCat(dataset, ".img1");
      pair.template_gray = first;
      pair.frame_gray = cv::imread(absl::StrCat(folder, "/img", k, ".png"), cv::IMREAD_GRAYSCALE);
      if (pair.frame_gray.empty()) {
        return absl::NotFoundError(absl::StrCat("cannot read ", folder, "/img", k, ".png"));
      }
      pair.has_template = true;
      pair.homography = *h;
      if (absl::Status s = harness.Evaluate(pair); !s.ok()) return s;
    }
    std::cout << "harness: " << dataset << ": img1 against img2..img6; IAMRI Identifier "
              << harness.IdentifierSummary(dataset) << "\n";
  }
  const auto [located, frames] = harness.IdentifierLocated("oxford-");
  std::cout << "harness: oxford: IAMRI Identifier " << located << "/" << frames << " within "
            << kGuidanceBoundPx << " px\n";
  return absl::OkStatus();
}

// A SIFT + RANSAC homography of box.png into box_in_scene.png, standing in for ground truth.
absl::StatusOr<cv::Matx33d> SiftReference(const cv::Mat& box, const cv::Mat& scene) {
  cv::Ptr<cv::SIFT> sift = cv::SIFT::create();
  std::vector<cv::KeyPoint> kb;
  std::vector<cv::KeyPoint> ks;
  cv::Mat db;
  cv::Mat ds;
  sift->detectAndCompute(box, cv::noArray(), kb, db);
  sift->detectAndCompute(scene, cv::noArray(), ks, ds);
  std::vector<cv::Point2f> from;
  std::vector<cv::Point2f> to;
  RatioTestMatches(kb, db, ks, ds, cv::NORM_L2, kSiftRatio, &from, &to);
  cv::Mat mask;
  cv::Mat h = cv::findHomography(from, to, cv::RANSAC, kReferenceThresholdPx, mask,
                                 kReferenceIterations, kReferenceConfidence);
  if (h.empty()) return absl::InternalError("box: no SIFT reference homography");
  std::cout << "harness: box: SIFT reference from " << cv::countNonZero(mask) << " of "
            << from.size() << " ratio-test matches\n";
  cv::Matx33d out(h);
  return out * (1.0 / out(2, 2));
}

absl::Status RunBox(Harness& harness, const std::string& data_dir, const std::string& out_dir) {
  Pair pair;
  pair.dataset = "box";
  pair.image = "box_in_scene.png";
  pair.template_key = "box.box";
  pair.template_gray = cv::imread(data_dir + "/box.png", cv::IMREAD_GRAYSCALE);
  pair.frame_gray = cv::imread(data_dir + "/box_in_scene.png", cv::IMREAD_GRAYSCALE);
  if (pair.template_gray.empty() || pair.frame_gray.empty()) {
    return absl::NotFoundError(absl::StrCat("box.png / box_in_scene.png not in ", data_dir,
                                            " (run scripts/fetch-data.sh)"));
  }
  absl::StatusOr<cv::Matx33d> h = SiftReference(pair.template_gray, pair.frame_gray);
  if (!h.ok()) return h.status();
  std::ofstream reference(out_dir + "/box_reference.csv");
  reference << "h11,h12,h13,h21,h22,h23,h31,h32,h33\n";
  for (int k = 0; k < 9; ++k) reference << (k ? "," : "") << Num(h->val[k]);
  reference << "\n";
  pair.has_template = true;
  pair.homography = *h;
  return harness.Evaluate(pair);
}

// ------------------------------------------------------------------ envelope sets (issue 8)

// Instances per template a configuration may report per frame (the sets hold up to 4).
constexpr int kEnvelopeMaxInstances = 4;
// A detection counts for a true module when its centre is within the paper's guidance bound
// (§3.2) of the true centre.
constexpr double kEnvelopeBoundPx = kGuidanceBoundPx;
// The illumination ablation's variants (AblationOptions).
constexpr const char* kAblationVariants[] = {"off", "paper", "ours"};

// What the envelope rows score of any configuration's detections.
struct FoundModule {
  std::string template_name;
  cv::Point2d center;
  std::optional<Pose> pose;  // IAMRI given a camera and the module's size (the pose bench).
};

// The camera and the module face the pose bench gives IAMRI.
struct PoseSetup {
  CameraIntrinsics camera;
  PhysicalSize size;
};

// A configuration under test: takes the set's templates once, then finds modules in frames.
class ModuleFinder {
 public:
  virtual ~ModuleFinder() = default;
  virtual absl::Status AddTemplate(const std::string& name, const cv::Mat& gray) = 0;
  virtual absl::StatusOr<std::vector<FoundModule>> Find(const cv::Mat& frame) = 0;
  // The frames come through `lens` (env_fisheye): found in its geometry, reported in the frame.
  virtual void SetLens(const CameraIntrinsics& lens) = 0;
};

// The lens of a set's camera when its truth has one (env_fisheye), else nullopt.
std::optional<CameraIntrinsics> LensOf(const FrameTruth& truth) {
  if (std::isnan(truth.fisheye_k[0])) return std::nullopt;
  const cv::Vec4d& k = truth.fisheye_k;
  return CameraIntrinsics{truth.camera[0], truth.camera[1], truth.camera[2], truth.camera[3],
                          LensModel::kFisheye, {k[0], k[1], k[2], k[3]}};
}

// IAMRI: one Identify call per frame with every template of the set.
class IamriFinder : public ModuleFinder {
 public:
  // With `pose`, every template gets its physical size and every frame the camera; with
  // `through_index`, frames are identified through the template index (Identifier::BuildIndex)
  // over the set's templates and `crowd` (templates of modules no frame shows, registered
  // before the first frame), as the server identifies.
  static absl::StatusOr<std::unique_ptr<ModuleFinder>> Create(
      const IdentifierOptions& options, std::optional<PoseSetup> pose = std::nullopt,
      bool through_index = false, std::vector<NamedImage> crowd = {}) {
    absl::StatusOr<Identifier> identifier = Identifier::Create(options);
    if (!identifier.ok()) return identifier.status();
    return std::unique_ptr<ModuleFinder>(new IamriFinder(*std::move(identifier), std::move(pose),
                                                         through_index, std::move(crowd)));
  }

  // A template the identifier refuses (too little texture) is reported and left out: its
  // modules then count as not found.
  absl::Status AddTemplate(const std::string& name, const cv::Mat& gray) override {
    absl::StatusOr<Template> t = identifier_.PrepareTemplate(name, gray);
    if (absl::IsFailedPrecondition(t.status())) {
      std::cout << "harness: template " << name << " refused: " << t.status() << "\n";
      return absl::OkStatus();
    }
    if (!t.ok()) return t.status();
    if (pose_) t->physical_size = pose_->size;
    templates_.push_back(std::make_shared<const Template>(*std::move(t)));
    index_.reset();
    return absl::OkStatus();
  }

  absl::StatusOr<std::vector<FoundModule>> Find(const cv::Mat& frame) override {
    for (const NamedImage& t : crowd_) {
      if (absl::Status s = AddTemplate(t.name, t.gray); !s.ok()) return s;
    }
    crowd_.clear();
    IdentifyOptions options;
    options.max_instances = kEnvelopeMaxInstances;
    if (pose_) {
      options.camera = pose_->camera;
    } else {
      options.camera = lens_;
    }
    absl::StatusOr<IdentifyResult> result;
    if (through_index_) {
      if (!index_) {
        absl::StatusOr<TemplateIndex> index = identifier_.BuildIndex(templates_);
        if (!index.ok()) return index.status();
        index_ = std::make_unique<TemplateIndex>(*std::move(index));
      }
      result = identifier_.Identify(frame, *index_, options);
    } else {
      std::vector<const Template*> templates;
      for (const auto& t : templates_) templates.push_back(t.get());
      result = identifier_.Identify(frame, templates, options);
    }
    if (!result.ok()) return result.status();
    std::vector<FoundModule> found;
    for (const Detection& d : result->detections) {
      found.push_back({d.template_id, d.center, d.pose});
    }
    return found;
  }

  void SetLens(const CameraIntrinsics& lens) override { lens_ = lens; }

 private:
  IamriFinder(Identifier identifier, std::optional<PoseSetup> pose, bool through_index,
              std::vector<NamedImage> crowd)
      : identifier_(std::move(identifier)),
        pose_(std::move(pose)),
        through_index_(through_index),
        crowd_(std::move(crowd)) {}
  Identifier identifier_;
  std::optional<PoseSetup> pose_;
  bool through_index_;
  std::vector<NamedImage> crowd_;  // Not yet registered.
  std::vector<std::shared_ptr<const Template>> templates_;
  std::unique_ptr<TemplateIndex> index_;  // Built at the first frame after a template change.
  std::optional<CameraIntrinsics> lens_;
};


// SIFT + MAGSAC or ORB + RANSAC (bench/pipeline.h). With `pose`, each detection's pose is
// cv::solvePnP (SOLVEPNP_IPPE) on its inliers (template pixels on the module's face, frame
// points as fitted: rectified through a lens) with the setup's camera matrix.
class AnchorFinder : public ModuleFinder {
 public:
  explicit AnchorFinder(AnchorDetector::Kind kind, std::optional<PoseSetup> pose = std::nullopt)
      : detector_(kind), pose_(std::move(pose)) {}

  absl::Status AddTemplate(const std::string& name, const cv::Mat& gray) override {
    detector_.AddTemplate(name, gray);
    sizes_[name] = gray.size();
    return absl::OkStatus();
  }

  absl::StatusOr<std::vector<FoundModule>> Find(const cv::Mat& frame) override {
    std::vector<FoundModule> found;
    for (const AnchorDetection& d : detector_.Detect(frame)) {
      found.push_back({d.template_name, d.center, pose_ ? PoseOf(d) : std::nullopt});
    }
    return found;
  }

  void SetLens(const CameraIntrinsics& lens) override {
    if (lens.lens != LensModel::kFisheye) return;
    detector_.SetFisheye(CameraMatrix(lens), cv::Vec4d(lens.distortion.data()));
  }

 private:
  std::optional<Pose> PoseOf(const AnchorDetection& d) const {
    std::vector<cv::Point3d> object;
    std::vector<cv::Point2d> image;
    for (const auto& [t, f] : d.inlier_pairs) {
      object.push_back(ModulePoint(cv::Point2d(t), sizes_.at(d.template_name), pose_->size));
      image.emplace_back(f);
    }
    cv::Vec3d rvec, tvec;
    if (!cv::solvePnP(object, image, CameraMatrix(pose_->camera), cv::noArray(), rvec, tvec, false,
                      cv::SOLVEPNP_IPPE)) {
      return std::nullopt;
    }
    Pose pose;
    cv::Rodrigues(rvec, pose.rotation);
    pose.translation_mm = tvec;
    return pose;
  }

  AnchorDetector detector_;
  std::optional<PoseSetup> pose_;
  std::map<std::string, cv::Size> sizes_;
};

// The configurations that identify through the template index (see MakeFinder).
constexpr const char* kIndexConfig = "index";
constexpr const char* kCrowdConfig = "crowd";
// The defaults without the second look (core/second_look.h): what that look finds, beside what
// it costs (bench/microbench.cc, BM_IamriIdentify/no-second-look).
constexpr const char* kNoSecondLookConfig = "no-second-look";
// The defaults without the template views (core/template_views.h): what they find on steep
// faces and elsewhere, beside what they cost (BM_PrepareTemplate/no-template-views).
constexpr const char* kNoTemplateViewsConfig = "no-template-views";

// What the "paper" configuration is, for the report (meta.csv).
constexpr const char* kPaperPresetSource = "IdentifierOptions::Preset(\"paper\")";

// The named IAMRI configurations ("default", "paper": core's presets).
absl::StatusOr<IdentifierOptions> PresetOptions(const std::string& name) {
  return IdentifierOptions::Preset(name);
}

// The ablation's variants: the defaults with the enhancement switched off ("off"), with the
// paper preset's enhancement ("paper"), or as they are ("ours").
absl::StatusOr<IdentifierOptions> AblationOptions(const std::string& variant) {
  IdentifierOptions options;
  if (variant == "off") {
    options.frame.enhancement.enabled = false;
    options.templates.enhancement.enabled = false;
  } else if (variant == "paper") {
    absl::StatusOr<IdentifierOptions> paper = PresetOptions("paper");
    if (!paper.ok()) return paper.status();
    options.frame.enhancement = paper->frame.enhancement;
    options.templates.enhancement = paper->templates.enhancement;
  } else if (variant != "ours") {
    return absl::InvalidArgumentError(absl::StrCat("unknown ablation variant ", variant));
  }
  return options;
}

absl::StatusOr<std::unique_ptr<ModuleFinder>> MakeFinder(const std::string& config) {
  if (config == "sift") {
    return std::unique_ptr<ModuleFinder>(new AnchorFinder(AnchorDetector::Kind::kSiftMagsac));
  }
  if (config == "orb") {
    return std::unique_ptr<ModuleFinder>(new AnchorFinder(AnchorDetector::Kind::kOrbRansac));
  }
  if (config == kNoSecondLookConfig) {
    IdentifierOptions options;
    options.second_look.enabled = false;
    return IamriFinder::Create(options);
  }
  if (config == kNoTemplateViewsConfig) {
    IdentifierOptions options;
    options.template_views.enabled = false;
    return IamriFinder::Create(options);
  }
  // "crowd": the defaults through the template index, which holds --crowd_templates templates
  // of other modules beside the set's own, as a server knowing many module types.
  if (config == kCrowdConfig) {
    absl::StatusOr<std::vector<NamedImage>> crowd = CrowdTemplates(
        absl::GetFlag(FLAGS_data_dir), absl::GetFlag(FLAGS_crowd_templates), EnvelopeOptions());
    if (!crowd.ok()) return crowd.status();
    return IamriFinder::Create(IdentifierOptions(), std::nullopt, /*through_index=*/true,
                               *std::move(crowd));
  }
  // "index": the defaults through the template index, as the server identifies (every template
  // below index.min_templates); "index-N": the index's vote forced (min_templates 1) with
  // index.min_votes = N.
  if (absl::StartsWith(config, kIndexConfig)) {
    IdentifierOptions options;
    const std::string votes = config.substr(std::string(kIndexConfig).size());
    if (!votes.empty()) {
      if (votes[0] != '-' || !absl::SimpleAtoi(votes.substr(1), &options.index.min_votes)) {
        return absl::InvalidArgumentError(absl::StrCat("unknown configuration '", config, "'"));
      }
      options.index.min_templates = 1;
    }
    return IamriFinder::Create(options, std::nullopt, /*through_index=*/true);
  }
  absl::StatusOr<IdentifierOptions> options = PresetOptions(config);
  if (!options.ok()) return options.status();
  return IamriFinder::Create(*options);
}

// One frame of an envelope set, with its true modules (none on a frame without).
struct EnvelopeFrame {
  std::string name;
  cv::Mat gray;
  std::vector<FrameTruth> modules;
  std::vector<cv::Point2d> centres;  // Of the modules' true outlines (PolygonCentroid).
  std::vector<cv::Size> template_sizes;  // Of the modules' templates.
  Photometry photometry;
};

absl::StatusOr<std::vector<EnvelopeFrame>> ReadEnvelopeFrames(const Dataset& dataset) {
  std::map<std::string, cv::Size> sizes;
  for (const NamedImage& t : dataset.templates) sizes[t.name] = t.gray.size();
  std::vector<EnvelopeFrame> frames;
  for (const FrameTruth& truth : dataset.frames) {
    if (frames.empty() || frames.back().name != truth.frame) {
      EnvelopeFrame frame;
      frame.name = truth.frame;
      frame.photometry = truth.photometry;
      frame.gray = cv::imread(dataset.folder + "/" + truth.frame, cv::IMREAD_GRAYSCALE);
      if (frame.gray.empty()) {
        return absl::NotFoundError(absl::StrCat("cannot read ", dataset.folder, "/", truth.frame));
      }
      frames.push_back(std::move(frame));
    }
    if (!truth.has_template) continue;
    const auto size = sizes.find(truth.template_name);
    if (size == sizes.end()) {
      return absl::DataLossError(absl::StrCat(dataset.name, ": no template ", truth.template_name));
    }
    frames.back().modules.push_back(truth);
    cv::Point2d centre =
        PolygonCentroid(MapPoints(truth.homography, RectangleOutline(size->second)));
    if (const std::optional<CameraIntrinsics> lens = LensOf(truth)) {
      // The homography is the rectified image's: the centre as the lens shows it.
      centre = ProjectCameraPoints(*lens, {cv::Point3d((centre.x - lens->cx) / lens->fx,
                                                        (centre.y - lens->cy) / lens->fy, 1.0)})
                   .front();
    }
    frames.back().centres.push_back(centre);
    frames.back().template_sizes.push_back(size->second);
  }
  return frames;
}

// Per true module: the centre error of its best detection within the bound (NaN when none)
// and of the nearest detection of its template at any distance (NaN when there is none);
// detections of a template farther than the bound from all its modules are false, further
// detections within the bound of a module already found are duplicates.
struct FrameScore {
  std::vector<double> error_px;
  std::vector<int> matched;  // Per true module: the index of that best detection, or -1.
  std::vector<double> nearest_px;
  int false_detections = 0;
  int duplicates = 0;
  double ms = 0.0;
};

FrameScore ScoreFrame(const EnvelopeFrame& frame, const std::vector<FoundModule>& found) {
  const size_t n = frame.modules.size();
  const std::vector<cv::Point2d>& centres = frame.centres;
  FrameScore score;
  score.error_px.assign(n, kNaN);
  score.nearest_px.assign(n, kNaN);
  score.matched.assign(n, -1);
  std::vector<int> hits(n, 0);
  for (size_t k = 0; k < found.size(); ++k) {
    const FoundModule& f = found[k];
    int best = -1;
    double best_px = std::numeric_limits<double>::infinity();
    for (size_t i = 0; i < n; ++i) {
      if (frame.modules[i].template_name != f.template_name) continue;
      const double px = cv::norm(f.center - centres[i]);
      if (!(score.nearest_px[i] <= px)) score.nearest_px[i] = px;
      if (px < best_px) {
        best_px = px;
        best = static_cast<int>(i);
      }
    }
    if (best < 0 || best_px > kEnvelopeBoundPx) {
      ++score.false_detections;
      continue;
    }
    if (hits[best]++ > 0) ++score.duplicates;
    if (!(score.error_px[best] <= best_px)) {
      score.error_px[best] = best_px;
      score.matched[best] = static_cast<int>(k);
    }
  }
  return score;
}

// Sums of frame scores: a row of envelope.csv or ablation.csv.
struct Tally {
  int frames = 0;
  int instances = 0;
  int found = 0;
  int false_detections = 0;
  int duplicates = 0;
  std::vector<double> errors;
  std::vector<double> ms;

  void Add(const FrameScore& s) {
    ++frames;
    instances += static_cast<int>(s.error_px.size());
    for (double e : s.error_px) {
      if (std::isnan(e)) continue;
      ++found;
      errors.push_back(e);
    }
    false_detections += s.false_detections;
    duplicates += s.duplicates;
    ms.push_back(s.ms);
  }

  std::vector<std::string> Fields() const {
    return {absl::StrCat(frames),           absl::StrCat(instances), absl::StrCat(found),
            Num(Median(errors)),            absl::StrCat(false_detections),
            absl::StrCat(duplicates),       Num(Median(ms))};
  }

  std::string Summary() const {
    return absl::StrFormat("%d/%d within %.0fpx, median %s px, %d false, %d dup, %.0f ms", found,
                           instances, kEnvelopeBoundPx,
                           errors.empty() ? "-" : absl::StrFormat("%.2f", Median(errors)),
                           false_detections, duplicates, Median(ms));
  }
};

// The pose IPPE finds from the four corners of the template mapped by the true homography, with
// the sets' camera (the ceiling of any pose from a detection's outline).
absl::StatusOr<Pose> PoseFromTrueCorners(const FrameTruth& truth, cv::Size template_size,
                                         const PoseSetup& setup) {
  const std::vector<cv::Point2d> corners = RectangleOutline(template_size);
  std::vector<cv::Point3d> object;
  for (const cv::Point2d& c : corners) object.push_back(ModulePoint(c, template_size, setup.size));
  const std::vector<cv::Point2d> image = MapPoints(truth.homography, corners);
  cv::Vec3d rvec;
  cv::Vec3d tvec;
  if (!cv::solvePnP(object, image, CameraMatrix(setup.camera), cv::noArray(), rvec, tvec, false,
                    cv::SOLVEPNP_IPPE)) {
    return absl::InternalError("solvePnP (IPPE) found no pose");
  }
  Pose pose;
  cv::Rodrigues(rvec, pose.rotation);
  pose.translation_mm = tvec;
  return pose;
}

// Issue 34's pose bound: within this rotation error and translation error (% of the distance).
constexpr double kPoseBoundDeg = 2.0;
constexpr double kPoseBoundPct = 2.0;

bool WithinPoseBound(const Pose& pose, const FrameTruth& truth) {
  return RotationErrorDeg(pose.rotation, truth.rotation) <= kPoseBoundDeg &&
         TranslationErrorPercent(pose.translation_mm, truth.translation_mm) <= kPoseBoundPct;
}

// Rotation (degrees) and translation (% of distance) errors of poses against the truth.
struct PoseErrors {
  std::vector<double> rotation_deg;
  std::vector<double> translation_pct;

  void Add(const Pose& pose, const FrameTruth& truth) {
    rotation_deg.push_back(RotationErrorDeg(pose.rotation, truth.rotation));
    translation_pct.push_back(TranslationErrorPercent(pose.translation_mm, truth.translation_mm));
  }
  static double Max(const std::vector<double>& v) {
    return v.empty() ? kNaN : *std::max_element(v.begin(), v.end());
  }
  std::vector<std::string> Fields() const {
    return {Num(Median(rotation_deg)), Num(Max(rotation_deg)), Num(Median(translation_pct)),
            Num(Max(translation_pct))};
  }
};

const std::vector<std::string> kTallyColumns = {
    "frames", "instances", "found", "median_center_px", "false", "duplicates", "median_ms"};

std::vector<std::string> Header(std::vector<std::string> first) {
  first.insert(first.end(), kTallyColumns.begin(), kTallyColumns.end());
  return first;
}

class EnvelopeRun {
 public:
  explicit EnvelopeRun(const std::string& out_dir)
      : envelope_(out_dir + "/envelope.csv", Header({"set", "config"})),
        ablation_(out_dir + "/ablation.csv",
                  Header({"set", "variant", "strength_lo", "strength_hi"})),
        instances_(out_dir + "/envelope_instances.csv",
                   {"set", "config", "frame", "template", "instance", "module_width_px",
                    "template_width_px", "tilt_x_deg", "tilt_y_deg", "gaussian_sigma_px",
                    "motion_px", "noise_sigma", "light_strength", "found", "error_px",
                    "nearest_px"}),
        frames_(out_dir + "/envelope_frames.csv",
                {"set", "config", "frame", "instances", "found", "false", "duplicates", "ms",
                 "light_strength"}),
        pose_(out_dir + "/pose.csv",
              {"set", "instances", "found", "with_pose", "ambiguous", "median_rotation_deg",
               "max_rotation_deg", "median_translation_pct", "max_translation_pct",
               "ceiling_median_rotation_deg", "ceiling_max_rotation_deg",
               "ceiling_median_translation_pct", "ceiling_max_translation_pct", "within_bound",
               "sift_found", "sift_within", "orb_found", "orb_within"}) {}

  bool ok() const {
    return envelope_.ok() && ablation_.ok() && instances_.ok() && frames_.ok() && pose_.ok();
  }

  absl::Status RunSet(const std::string& folder, const std::string& name,
                      const std::vector<std::string>& configs) {
    absl::StatusOr<Dataset> dataset = ReadDataset(folder, name);
    if (!dataset.ok()) return dataset.status();
    absl::StatusOr<std::vector<EnvelopeFrame>> frames = ReadEnvelopeFrames(*dataset);
    if (!frames.ok()) return frames.status();
    for (const std::string& config : configs) {
      if (config == "ablation") {
        if (name != "env_light") continue;
        if (absl::Status s = RunAblation(*dataset, *frames); !s.ok()) return s;
        continue;
      }
      if (config == "pose") {
        if (absl::Status s = RunPose(*dataset, *frames); !s.ok()) return s;
        continue;
      }
      absl::StatusOr<std::unique_ptr<ModuleFinder>> finder = MakeFinder(config);
      if (!finder.ok()) return finder.status();
      if (!dataset->frames.empty()) {
        if (const std::optional<CameraIntrinsics> lens = LensOf(dataset->frames.front())) {
          (*finder)->SetLens(*lens);
        }
      }
      absl::StatusOr<std::vector<FrameScore>> scores =
          Evaluate(**finder, *dataset, *frames, config);
      if (!scores.ok()) return scores.status();
      Tally tally;
      for (const FrameScore& s : *scores) tally.Add(s);
      std::vector<std::string> row = {name, config};
      for (std::string& field : tally.Fields()) row.push_back(std::move(field));
      envelope_.Row(row);
      std::cout << name << " " << config << ": " << tally.Summary() << std::endl;
    }
    return absl::OkStatus();
  }

 private:
  // Every frame through `finder`, timed; writes the per-instance and per-frame rows.
  absl::StatusOr<std::vector<FrameScore>> Evaluate(ModuleFinder& finder, const Dataset& dataset,
                                                   const std::vector<EnvelopeFrame>& frames,
                                                   const std::string& config) {
    for (const NamedImage& t : dataset.templates) {
      if (absl::Status s = finder.AddTemplate(t.name, t.gray); !s.ok()) return s;
    }
    std::vector<FrameScore> scores;
    bool warned = false;
    for (const EnvelopeFrame& frame : frames) {
      // Each configuration sees its own copy: a finder that wrote into its input would
      // otherwise change the frames of the configurations after it.
      const cv::Mat input = frame.gray.clone();
      const Clock::time_point start = Clock::now();
      absl::StatusOr<std::vector<FoundModule>> found = finder.Find(input);
      const double ms = MillisecondsSince(start);
      if (!found.ok()) return found.status();
      if (!warned && cv::norm(input, frame.gray, cv::NORM_INF) != 0.0) {
        std::cout << "harness: " << config << " changed the pixels of its input frame "
                  << frame.name << " (" << dataset.name << ")\n";
        warned = true;
      }
      FrameScore score = ScoreFrame(frame, *found);
      score.ms = ms;
      WriteFrameRows(dataset.name, config, frame, score);
      scores.push_back(std::move(score));
    }
    return scores;
  }

  void WriteFrameRows(const std::string& set, const std::string& config,
                      const EnvelopeFrame& frame, const FrameScore& score) {
    int found = 0;
    for (size_t i = 0; i < frame.modules.size(); ++i) {
      const FrameTruth& m = frame.modules[i];
      const bool hit = !std::isnan(score.error_px[i]);
      found += hit ? 1 : 0;
      instances_.Row({set, config, frame.name, m.template_name, absl::StrCat(m.instance),
                      Num(m.module_width_px), absl::StrCat(m.template_width_px),
                      Num(m.pose.tilt_x_deg), Num(m.pose.tilt_y_deg),
                      Num(m.photometry.gaussian_sigma_px), Num(m.photometry.motion_px),
                      Num(m.photometry.noise_sigma), Num(m.photometry.light_strength),
                      hit ? "1" : "0", Num(score.error_px[i]), Num(score.nearest_px[i])});
    }
    frames_.Row({set, config, frame.name, absl::StrCat(frame.modules.size()), absl::StrCat(found),
                 absl::StrCat(score.false_detections), absl::StrCat(score.duplicates),
                 Num(score.ms), Num(frame.photometry.light_strength)});
  }

  // The pose bench: the default configuration given the set's camera and module size; per
  // module found within the bound, its pose against the truth, and the IPPE ceiling's.
  absl::Status RunPose(const Dataset& dataset, const std::vector<EnvelopeFrame>& frames) {
    const FrameTruth* any = nullptr;
    for (const EnvelopeFrame& f : frames) {
      if (!f.modules.empty()) any = &f.modules.front();
    }
    if (any == nullptr) return absl::OkStatus();  // env_none: no module, no pose.
    if (std::isnan(any->camera[0]) || std::isnan(any->translation_mm[0])) {
      return absl::FailedPreconditionError(absl::StrCat(
          dataset.name, ": truth.csv has no camera or pose columns; run iamri_make_datasets"));
    }
    PoseSetup setup;
    const std::optional<CameraIntrinsics> lens = LensOf(*any);
    setup.camera = lens.value_or(
        CameraIntrinsics{any->camera[0], any->camera[1], any->camera[2], any->camera[3],
                         LensModel::kPinhole, {}});
    setup.size = {any->module_width_mm, any->module_height_mm};
    absl::StatusOr<std::unique_ptr<ModuleFinder>> finder =
        IamriFinder::Create(IdentifierOptions(), setup);
    if (!finder.ok()) return finder.status();
    for (const NamedImage& t : dataset.templates) {
      if (absl::Status s = (*finder)->AddTemplate(t.name, t.gray); !s.ok()) return s;
    }
    int instances = 0, found = 0, with_pose = 0, ambiguous = 0, within = 0;
    PoseErrors iamri, ceiling;
    for (const EnvelopeFrame& frame : frames) {
      absl::StatusOr<std::vector<FoundModule>> detections = (*finder)->Find(frame.gray.clone());
      if (!detections.ok()) return detections.status();
      const FrameScore score = ScoreFrame(frame, *detections);
      instances += static_cast<int>(frame.modules.size());
      for (size_t i = 0; i < frame.modules.size(); ++i) {
        if (score.matched[i] < 0) continue;
        ++found;
        absl::StatusOr<Pose> best =
            PoseFromTrueCorners(frame.modules[i], frame.template_sizes[i], setup);
        if (!best.ok()) return best.status();
        ceiling.Add(*best, frame.modules[i]);
        const std::optional<Pose>& pose = (*detections)[score.matched[i]].pose;
        if (!pose) continue;
        ++with_pose;
        ambiguous += pose->ambiguous ? 1 : 0;
        iamri.Add(*pose, frame.modules[i]);
        within += WithinPoseBound(*pose, frame.modules[i]) ? 1 : 0;
      }
    }
    std::vector<std::string> row = {dataset.name, absl::StrCat(instances), absl::StrCat(found),
                                    absl::StrCat(with_pose), absl::StrCat(ambiguous)};
    for (std::string& field : iamri.Fields()) row.push_back(std::move(field));
    for (std::string& field : ceiling.Fields()) row.push_back(std::move(field));
    row.push_back(absl::StrCat(within));
    // Through a lens (env_fisheye), the anchors' poses beside (IPPE on their inliers).
    for (AnchorDetector::Kind kind :
         {AnchorDetector::Kind::kSiftMagsac, AnchorDetector::Kind::kOrbRansac}) {
      if (!lens) {
        row.insert(row.end(), {"", ""});
        continue;
      }
      AnchorFinder anchor(kind, setup);
      anchor.SetLens(*lens);
      for (const NamedImage& t : dataset.templates) {
        if (absl::Status s = anchor.AddTemplate(t.name, t.gray); !s.ok()) return s;
      }
      int anchor_found = 0, anchor_within = 0;
      for (const EnvelopeFrame& frame : frames) {
        absl::StatusOr<std::vector<FoundModule>> detections = anchor.Find(frame.gray.clone());
        if (!detections.ok()) return detections.status();
        const FrameScore score = ScoreFrame(frame, *detections);
        for (size_t i = 0; i < frame.modules.size(); ++i) {
          if (score.matched[i] < 0) continue;
          ++anchor_found;
          const std::optional<Pose>& pose = (*detections)[score.matched[i]].pose;
          anchor_within += pose && WithinPoseBound(*pose, frame.modules[i]) ? 1 : 0;
        }
      }
      row.insert(row.end(), {absl::StrCat(anchor_found), absl::StrCat(anchor_within)});
      std::cout << absl::StrFormat("%s pose, %s: %d found, %d posed within %.0f deg and %.0f %%\n",
                                   dataset.name,
                                   kind == AnchorDetector::Kind::kSiftMagsac ? "SIFT + MAGSAC"
                                                                             : "ORB + RANSAC",
                                   anchor_found, anchor_within, kPoseBoundDeg, kPoseBoundPct);
    }
    pose_.Row(row);
    std::cout << absl::StrFormat(
        "%s pose: %d/%d found, %d with a pose (%d ambiguous); median rotation %s deg, "
        "translation %s %%; IPPE on the true corners %s deg, %s %%\n",
        dataset.name, found, instances, with_pose, ambiguous, Num(Median(iamri.rotation_deg)),
        Num(Median(iamri.translation_pct)), Num(Median(ceiling.rotation_deg)),
        Num(Median(ceiling.translation_pct)));
    return absl::OkStatus();
  }

  // env_light with the enhancement off / as the paper sets it / ours, per strength bin.
  absl::Status RunAblation(const Dataset& dataset, const std::vector<EnvelopeFrame>& frames) {
    constexpr int kBins = static_cast<int>(std::size(kLightStrengthEdges)) - 1;
    for (const char* variant : kAblationVariants) {
      absl::StatusOr<IdentifierOptions> options = AblationOptions(variant);
      if (!options.ok()) return options.status();
      absl::StatusOr<std::unique_ptr<ModuleFinder>> finder = IamriFinder::Create(*options);
      if (!finder.ok()) return finder.status();
      const std::string config = absl::StrCat("ablation-", variant);
      absl::StatusOr<std::vector<FrameScore>> scores = Evaluate(**finder, dataset, frames, config);
      if (!scores.ok()) return scores.status();
      std::vector<Tally> bins(kBins);
      for (size_t i = 0; i < frames.size(); ++i) {
        bins[StrengthBin(frames[i].photometry.light_strength)].Add((*scores)[i]);
      }
      for (int b = 0; b < kBins; ++b) {
        std::vector<std::string> row = {dataset.name, variant, Num(kLightStrengthEdges[b]),
                                        Num(kLightStrengthEdges[b + 1])};
        for (std::string& field : bins[b].Fields()) row.push_back(std::move(field));
        ablation_.Row(row);
        std::cout << absl::StrFormat("%s ablation %s, strength %.2f-%.2f: %s\n", dataset.name,
                                     variant, kLightStrengthEdges[b], kLightStrengthEdges[b + 1],
                                     bins[b].Summary());
      }
    }
    return absl::OkStatus();
  }

  // The bin [edge b, edge b+1) holding `strength`; the last bin includes its upper edge, and
  // strengths outside the edges go to the nearest bin.
  static int StrengthBin(double strength) {
    constexpr int kBins = static_cast<int>(std::size(kLightStrengthEdges)) - 1;
    int bin = 0;
    while (bin + 1 < kBins && strength >= kLightStrengthEdges[bin + 1]) ++bin;
    return bin;
  }

  Csv envelope_;
  Csv ablation_;
  Csv instances_;
  Csv frames_;
  Csv pose_;
};

absl::StatusOr<std::vector<std::string>> ParseConfigs(const std::string& flag) {
  const std::vector<std::string> configs = absl::StrSplit(flag, ',', absl::SkipEmpty());
  for (const std::string& c : configs) {
    if (c == "ablation" || c == "pose") continue;
    // Whatever MakeFinder refuses is unknown (or out of range).
    if (absl::Status status = MakeFinder(c).status(); !status.ok()) return status;
  }
  return configs;
}

int Main() {
  cv::setNumThreads(1);
  iamri::KeepFreedMemory();
  const std::string out_dir = absl::GetFlag(FLAGS_out_dir);
  std::filesystem::create_directories(out_dir);
  absl::StatusOr<std::unique_ptr<Harness>> harness = Harness::Create(out_dir);
  if (!harness.ok()) {
    std::cerr << "harness: " << harness.status() << "\n";
    return 1;
  }
  std::ofstream meta(out_dir + "/meta.csv");
  meta << "key,value\nopencv," << cv::getVersionString() << "\nthreads," << cv::getNumThreads()
       << "\n";
  const std::vector<std::string> sets = absl::StrSplit(absl::GetFlag(FLAGS_sets), ',');
  absl::StatusOr<std::vector<std::string>> configs = ParseConfigs(absl::GetFlag(FLAGS_configs));
  if (!configs.ok()) {
    std::cerr << "harness: --configs: " << configs.status() << "\n";
    return 1;
  }
  EnvelopeRun envelope(out_dir);
  meta << "paper_preset," << kPaperPresetSource << "\n";
  meta << "crowd_templates," << absl::GetFlag(FLAGS_crowd_templates) << "\n";
  const AnchorOptions anchor;
  meta << absl::StrFormat(
      "anchor_settings,cv::SIFT (defaults) and cv::ORB (%d features); frame -> template matching "
      "with Lowe's ratio %.2f; cv::findHomography USAC_MAGSAC / RANSAC at %.0f px with up to %d "
      "iterations (confidence %.3f); a model needs %d inliers and a plausible outline\n",
      anchor.orb_features, anchor.ratio, anchor.threshold_px, anchor.max_iterations,
      anchor.confidence, anchor.min_inliers);
  for (const std::string& set : sets) {
    absl::Status status;
    if (ParseEnvelopeCase(set).ok()) {
      status = envelope.RunSet(absl::GetFlag(FLAGS_datasets_dir) + "/" + set, set, *configs);
    } else if (set == "light" || set == "scale" || set == "blur") {
      status = RunGenerated(**harness, absl::GetFlag(FLAGS_datasets_dir) + "/" + set, set);
    } else if (set == "oxford") {
      const std::string root = absl::GetFlag(FLAGS_oxford_dir);
      if (!std::filesystem::is_directory(root)) {
        std::cout << "harness: the Oxford affine benchmark is absent (" << root
                  << "); skipped. Download it from the Oxford VGG site and pass --oxford_dir.\n";
        meta << "oxford,absent\n";
        continue;
      }
      meta << "oxford,present\n";
      status = RunOxford(**harness, root);
    } else if (set == "box") {
      status = RunBox(**harness, absl::GetFlag(FLAGS_data_dir), out_dir);
    } else {
      status = absl::InvalidArgumentError(absl::StrCat("unknown set ", set));
    }
    if (!status.ok()) {
      std::cerr << "harness: " << set << ": " << status << "\n";
      return 1;
    }
  }
  if (!(*harness)->ok() || !envelope.ok() || !meta) {
    std::cerr << "harness: writing the CSV files into " << out_dir << " failed\n";
    return 1;
  }
  std::cout << "harness: CSV files in " << out_dir << "\n";
  return 0;
}

}  // namespace
}  // namespace iamri::bench

int main(int argc, char** argv) {
  absl::ParseCommandLine(argc, argv);
  return iamri::bench::Main();
}
