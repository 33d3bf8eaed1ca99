// Google Benchmark of the IAMRI stages and of whole frames on one generated 848 x 800 Light
// frame (bench/synthetic.h, frame 0), beside cv::ORB detectAndCompute and the baseline
// extractors on the same frame. Single-threaded (cv::setNumThreads(1)). After the table it
// prints the CPU-time ratio of every stage and of the whole frame (extraction, Identify) to
// cv::ORB's detectAndCompute measured in this run.
//
//   iamri_microbench [--benchmark_filter=...] [--benchmark_min_time=...]
#include <benchmark/benchmark.h>

#include <cstdio>
#include <cstdlib>
#include <map>
#include <memory>
#include <opencv2/calib3d.hpp>
#include <opencv2/core.hpp>
#include <opencv2/features2d.hpp>
#include <string>
#include <vector>

#include "bench/extractors.h"
#include "bench/pipeline.h"
#include "bench/synthetic.h"
#include "core/adaptive_fast.h"
#include "core/descriptor.h"
#include "core/enhancement.h"
#include "core/extractor.h"
#include "core/identifier.h"
#include "core/matching.h"
#include "core/outline.h"
#include "core/pyramid.h"
#include "core/quadtree.h"
#include "core/robust_homography.h"

namespace iamri::bench {
namespace {

// Nodes of the enhancement benchmark: the level-0 detection region cut into this many nodes per
// side, about the size of a depth-3 quadtree leaf on an 848 x 800 frame.
constexpr int kEnhancementNodesPerSide = 8;

void Fail(const std::string& what, const absl::Status& status) {
  std::fprintf(stderr, "microbench: %s: %s\n", what.c_str(), status.ToString().c_str());
  std::exit(1);
}

template <typename T>
T Check(const std::string& what, absl::StatusOr<T> value) {
  if (!value.ok()) Fail(what, value.status());
  return *std::move(value);
}

// The configurations the whole Identify is timed in: the defaults; the defaults without the
// second look (core/second_look.h), which shows what that look costs; the paper preset
// (IdentifierOptions::Preset("paper"): its 1000 features, no second look, no refinement, one
// instance), the configuration the paper times against ORB; the defaults without the
// template views (core/template_views.h), which shows what they cost a frame and, in
// BM_PrepareTemplate, a registration.
enum class IdentifyVariant { kDefault, kNoSecondLook, kPaper, kNoTemplateViews };
constexpr IdentifyVariant kIdentifyVariants[] = {
    IdentifyVariant::kDefault, IdentifyVariant::kNoSecondLook, IdentifyVariant::kPaper,
    IdentifyVariant::kNoTemplateViews};

IdentifierOptions IdentifyVariantOptions(IdentifyVariant variant) {
  IdentifierOptions options;
  switch (variant) {
    case IdentifyVariant::kDefault:
      break;
    case IdentifyVariant::kNoSecondLook:
      options.second_look.enabled = false;
      break;
    case IdentifyVariant::kPaper:
      options = Check("paper preset", IdentifierOptions::Preset("paper"));
      break;
    case IdentifyVariant::kNoTemplateViews:
      options.template_views.enabled = false;
      break;
  }
  return options;
}

// Everything the benchmarks share, built once.
struct Scene {
  cv::Mat frame;  // 848 x 800, CV_8UC1.
  cv::Mat template_gray;
  ExtractorOptions options;
  std::unique_ptr<FeatureExtractor> extractor;
  Pyramid pyramid;
  cv::Rect region;  // Level-0 detection region.
  int level0_budget = 0;
  int per_cell_target = 0;
  std::vector<LevelCorner> corners;  // Adaptive FAST on level 0.
  cv::Rect enhancement_node;         // A node that enhancement does not leave unchanged.
  std::vector<cv::KeyPoint> keypoints;
  Features frame_features;
  Features template_features;
  std::vector<Correspondence> correspondences;
  std::vector<cv::Point2d> outline;
  // The default Identifier's frame extraction (IdentifierOptions::frame: 2000 features and
  // 1000 fine ones), beside `extractor`'s ExtractorOptions{} (1000, as cv::ORB(1000)).
  std::unique_ptr<FeatureExtractor> identify_frame_extractor;
  // Identify's variants (IdentifyVariant), each with the template prepared by its own options.
  std::vector<std::unique_ptr<Identifier>> identifiers;
  std::vector<std::unique_ptr<Template>> prepared;
  std::vector<std::unique_ptr<KeypointExtractor>> extractors;
};

const Scene& GetScene() {
  static const Scene* scene = [] {
    auto s = std::make_unique<Scene>();
    const DatasetOptions dataset;
    const auto templates = Check("templates", LoadTemplates(IAMRI_DATA_DIR, dataset));
    const auto backgrounds = Check("backgrounds", LoadBackgrounds(IAMRI_DATA_DIR, dataset));
    FrameTruth truth;
    s->frame = RenderFrame(Condition::kLight, 0, templates, backgrounds, dataset, &truth);
    for (const NamedImage& t : templates) {
      if (t.name == truth.template_name) s->template_gray = t.gray;
    }
    s->extractor = std::make_unique<FeatureExtractor>(
        Check("extractor", FeatureExtractor::Create(s->options)));
    s->pyramid = Check("pyramid", BuildPyramid(s->frame, s->options.pyramid));
    const int border = s->options.fast.border_px;
    const cv::Mat& level0 = s->pyramid.levels[0];
    s->region = cv::Rect(border, border, level0.cols - 2 * border, level0.rows - 2 * border);
    s->level0_budget = FeatureExtractor::LevelBudgets(s->options.num_features,
                                                      static_cast<int>(s->pyramid.levels.size()),
                                                      s->options.pyramid.scale_factor)[0];
    const int cells = static_cast<int>(GridCells(s->region, s->options.fast.cell_size).size());
    s->per_cell_target = std::max(1, (s->level0_budget + cells - 1) / cells);
    s->corners =
        Check("fast", DetectAdaptiveFast(level0, s->region, s->per_cell_target, s->options.fast))
            .corners;
    // The first node of an 8 x 8 cut that is bright or dark.
    s->enhancement_node =
        cv::Rect(s->region.x, s->region.y, s->region.width / kEnhancementNodesPerSide,
                 s->region.height / kEnhancementNodesPerSide);
    for (int i = 0; i < kEnhancementNodesPerSide * kEnhancementNodesPerSide; ++i) {
      const cv::Rect node(s->region.x + (i % kEnhancementNodesPerSide) * s->enhancement_node.width,
                          s->region.y + (i / kEnhancementNodesPerSide) * s->enhancement_node.height,
                          s->enhancement_node.width, s->enhancement_node.height);
      const double average =
          NodeAverageBrightness(level0, node, s->options.enhancement.samples_per_line);
      if (ClassifyBrightness(average, s->options.enhancement) != NodeBrightness::kNormal) {
        s->enhancement_node = node;
        break;
      }
    }
    std::vector<LevelStats> stats;
    StageTimings timings;
    s->keypoints = Check("keypoints", s->extractor->DetectKeypoints(s->pyramid, &stats, &timings));
    s->frame_features = Check("extract", s->extractor->Extract(s->frame)).features;
    s->template_features = Check("template", s->extractor->Extract(s->template_gray)).features;
    s->correspondences = MatchFeatures(s->template_features, s->frame_features);
    s->outline = RectangleOutline(s->template_gray.size());
    s->identify_frame_extractor = std::make_unique<FeatureExtractor>(
        Check("frame extractor", FeatureExtractor::Create(IdentifierOptions().frame)));
    for (IdentifyVariant variant : kIdentifyVariants) {
      s->identifiers.push_back(std::make_unique<Identifier>(
          Check("identifier", Identifier::Create(IdentifyVariantOptions(variant)))));
      s->prepared.push_back(std::make_unique<Template>(
          Check("prepare", s->identifiers.back()->PrepareTemplate("module", s->template_gray))));
    }
    s->extractors = Check("extractors", MakeAllExtractors());
    return s.release();
  }();
  return *scene;
}

void BM_Pyramid(benchmark::State& state) {
  const Scene& s = GetScene();
  for (auto _ : state) benchmark::DoNotOptimize(BuildPyramid(s.frame, s.options.pyramid));
}

void BM_AdaptiveFastLevel0(benchmark::State& state) {
  const Scene& s = GetScene();
  for (auto _ : state) {
    benchmark::DoNotOptimize(
        DetectAdaptiveFast(s.pyramid.levels[0], s.region, s.per_cell_target, s.options.fast));
  }
  state.counters["corners"] = static_cast<double>(s.corners.size());
}

void BM_QuadtreeLevel0(benchmark::State& state) {
  const Scene& s = GetScene();
  for (auto _ : state) {
    benchmark::DoNotOptimize(
        DistributeQuadtree(s.corners, cv::Rect2f(s.region), s.level0_budget, s.options.quadtree));
  }
}

void BM_EnhanceNode(benchmark::State& state) {
  const Scene& s = GetScene();
  for (auto _ : state) {
    NodeBrightness brightness = NodeBrightness::kNormal;
    cv::Rect enhanced;
    benchmark::DoNotOptimize(EnhanceNode(s.pyramid.levels[0], s.enhancement_node,
                                         s.options.fast.border_px, s.options.enhancement,
                                         &brightness, &enhanced));
  }
}

void BM_KeypointsAllLevels(benchmark::State& state) {
  const Scene& s = GetScene();
  for (auto _ : state) {
    std::vector<LevelStats> stats;
    StageTimings timings;
    benchmark::DoNotOptimize(s.extractor->DetectKeypoints(s.pyramid, &stats, &timings));
  }
}

void BM_Descriptors(benchmark::State& state) {
  const Scene& s = GetScene();
  for (auto _ : state) {
    std::vector<cv::KeyPoint> keypoints = s.keypoints;
    cv::Mat descriptors;
    benchmark::DoNotOptimize(
        ComputeDescriptors(s.pyramid, s.options.descriptor, &keypoints, &descriptors));
  }
}

void BM_Matching(benchmark::State& state) {
  const Scene& s = GetScene();
  for (auto _ : state) {
    benchmark::DoNotOptimize(MatchDescriptors(s.template_features.descriptors,
                                              s.frame_features.descriptors, 1, MatchingOptions()));
  }
  state.counters["matches"] = static_cast<double>(s.correspondences.size());
}

void BM_Estimator(benchmark::State& state, Estimator estimator) {
  const Scene& s = GetScene();
  const EstimatorOptions options;
  for (auto _ : state) {
    benchmark::DoNotOptimize(Estimate(estimator, s.correspondences, s.outline, options));
  }
}

void BM_IamriExtract(benchmark::State& state) {
  const Scene& s = GetScene();
  for (auto _ : state) benchmark::DoNotOptimize(s.extractor->Extract(s.frame));
}

void BM_IamriExtractIdentifyFrame(benchmark::State& state) {
  const Scene& s = GetScene();
  for (auto _ : state) benchmark::DoNotOptimize(s.identify_frame_extractor->Extract(s.frame));
}

void BM_IamriIdentify(benchmark::State& state, IdentifyVariant variant) {
  const Scene& s = GetScene();
  const int i = static_cast<int>(variant);
  const Template* templates[] = {s.prepared[i].get()};
  for (auto _ : state) {
    benchmark::DoNotOptimize(s.identifiers[i]->Identify(s.frame, templates, IdentifyOptions()));
  }
}

// Registration of the scene's template: its extraction, pyramid and (when on) its views.
void BM_PrepareTemplate(benchmark::State& state, IdentifyVariant variant) {
  const Scene& s = GetScene();
  const Identifier& identifier = *s.identifiers[static_cast<int>(variant)];
  for (auto _ : state) {
    benchmark::DoNotOptimize(identifier.PrepareTemplate("module", s.template_gray));
  }
  state.counters["features"] =
      static_cast<double>(s.prepared[static_cast<int>(variant)]->features.keypoints.size());
}

void BM_CvOrbDetectAndCompute(benchmark::State& state) {
  const Scene& s = GetScene();
  cv::Ptr<cv::ORB> orb = MakeCvOrb();
  for (auto _ : state) {
    std::vector<cv::KeyPoint> keypoints;
    cv::Mat descriptors;
    orb->detectAndCompute(s.frame, cv::noArray(), keypoints, descriptors);
    benchmark::DoNotOptimize(descriptors.data);
  }
}

// Pyramid, keypoints and the shared descriptors, for each extractor of the comparison.
void BM_ExtractWith(benchmark::State& state, int index) {
  const Scene& s = GetScene();
  for (auto _ : state) benchmark::DoNotOptimize(ExtractWith(*s.extractors[index], s.frame));
}

// Console output, then the ratios of the whole-frame times against cv::ORB.
class RatioReporter : public benchmark::ConsoleReporter {
 public:
  void ReportRuns(const std::vector<Run>& runs) override {
    // With --benchmark_repetitions the median aggregate is used, otherwise the single run.
    for (const Run& run : runs) {
      if (run.error_occurred) continue;
      std::string name = run.benchmark_name();
      const Times times = {run.GetAdjustedRealTime(), run.GetAdjustedCPUTime()};
      if (run.run_type == Run::RT_Aggregate) {
        if (run.aggregate_name != kMedian) continue;
        name = name.substr(0, name.size() - kMedian.size() - 1);  // Drops "_median".
        medians_[name] = times;
      } else {
        times_[name] = times;
      }
    }
    ConsoleReporter::ReportRuns(runs);
  }
  void Finalize() override {
    ConsoleReporter::Finalize();
    for (const auto& [name, times] : medians_) times_[name] = times;
    const auto orb = times_.find(kReference);
    if (orb == times_.end() || orb->second.real <= 0.0 || orb->second.cpu <= 0.0) return;
    std::printf(
        "\nTime relative to %s (same run, same 848 x 800 frame%s).\n"
        "CPU is the figure to compare; a stage is one call (one level, node or template):\n",
        kReference, medians_.empty() ? "" : ", medians of the repetitions");
    std::printf("  %-36s %9s %9s\n", "", "CPU", "real");
    for (const auto& [name, times] : times_) {
      if (name == kReference) continue;
      std::printf("  %-36s %7.3f x %7.3f x\n", name.c_str(), times.cpu / orb->second.cpu,
                  times.real / orb->second.real);
    }
  }

 private:
  struct Times {
    double real = 0.0;
    double cpu = 0.0;
  };
  static constexpr const char* kReference = "BM_CvOrbDetectAndCompute";
  inline static const std::string kMedian = "median";
  std::map<std::string, Times> times_;
  std::map<std::string, Times> medians_;
};

void RegisterAll() {
  const auto ms = benchmark::kMillisecond;
  benchmark::RegisterBenchmark("BM_Pyramid", BM_Pyramid)->Unit(ms);
  benchmark::RegisterBenchmark("BM_AdaptiveFastLevel0", BM_AdaptiveFastLevel0)->Unit(ms);
  benchmark::RegisterBenchmark("BM_QuadtreeLevel0", BM_QuadtreeLevel0)->Unit(ms);
  benchmark::RegisterBenchmark("BM_EnhanceNode", BM_EnhanceNode)->Unit(ms);
  benchmark::RegisterBenchmark("BM_KeypointsAllLevels", BM_KeypointsAllLevels)->Unit(ms);
  benchmark::RegisterBenchmark("BM_Descriptors", BM_Descriptors)->Unit(ms);
  benchmark::RegisterBenchmark("BM_Matching", BM_Matching)->Unit(ms);
  for (Estimator e : kAllEstimators) {
    benchmark::RegisterBenchmark(("BM_Homography/" + EstimatorName(e)).c_str(), BM_Estimator, e)
        ->Unit(ms);
  }
  benchmark::RegisterBenchmark("BM_CvOrbDetectAndCompute", BM_CvOrbDetectAndCompute)->Unit(ms);
  benchmark::RegisterBenchmark("BM_ExtractIamri", BM_IamriExtract)->Unit(ms);
  benchmark::RegisterBenchmark("BM_ExtractIamri/identify-frame", BM_IamriExtractIdentifyFrame)
      ->Unit(ms);
  const Scene& scene = GetScene();
  for (int i = 0; i < static_cast<int>(scene.extractors.size()); ++i) {
    benchmark::RegisterBenchmark(("BM_ExtractWith/" + scene.extractors[i]->name()).c_str(),
                                 BM_ExtractWith, i)
        ->Unit(ms);
  }
  benchmark::RegisterBenchmark("BM_IamriIdentify", BM_IamriIdentify, IdentifyVariant::kDefault)
      ->Unit(ms);
  benchmark::RegisterBenchmark("BM_IamriIdentify/no-second-look", BM_IamriIdentify,
                               IdentifyVariant::kNoSecondLook)
      ->Unit(ms);
  benchmark::RegisterBenchmark("BM_IamriIdentify/paper", BM_IamriIdentify,
                               IdentifyVariant::kPaper)
      ->Unit(ms);
  benchmark::RegisterBenchmark("BM_IamriIdentify/no-template-views", BM_IamriIdentify,
                               IdentifyVariant::kNoTemplateViews)
      ->Unit(ms);
  benchmark::RegisterBenchmark("BM_PrepareTemplate", BM_PrepareTemplate,
                               IdentifyVariant::kDefault)
      ->Unit(ms);
  benchmark::RegisterBenchmark("BM_PrepareTemplate/no-template-views", BM_PrepareTemplate,
                               IdentifyVariant::kNoTemplateViews)
      ->Unit(ms);
}

}  // namespace
}  // namespace iamri::bench

int main(int argc, char** argv) {
  cv::setNumThreads(1);
  benchmark::Initialize(&argc, argv);
  if (benchmark::ReportUnrecognizedArguments(argc, argv)) return 1;
  iamri::bench::RegisterAll();
  iamri::bench::RatioReporter reporter;
  benchmark::RunSpecifiedBenchmarks(&reporter);
  benchmark::Shutdown();
  return 0;
}
