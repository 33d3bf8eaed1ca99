// Identify against many registered templates (issue 9): 1 / 10 / 100 / 1000 distinct templates
// (generated textures of random shapes and text, one seed each), frames holding one or two of
// them; per count, the CPU time of Identifier::Identify through the template index (median over
// the frames, single thread), the templates identified one by one, the resident memory of the
// process and the bytes held per template (features, pyramid, index). Up to --equality_max
// templates it also checks that the index finds the detections of one template at a time.
// Then the index work of registering the templates one after another, as the server's registry
// does: the index grown by TemplateIndex::With, against built again over every template held
// at each registration (the registry before issue 36 row 7).
//
//   iamri_bench_templates --counts=1,10,100,1000 --out=templates.csv
#include <algorithm>
#include <cstdio>
#include <ctime>
#include <fstream>
#include <memory>
#include <opencv2/imgproc.hpp>
#include <string>
#include <vector>

#include "absl/flags/flag.h"
#include "absl/flags/parse.h"
#include "absl/strings/numbers.h"
#include "absl/strings/str_split.h"
#include "core/identifier.h"

ABSL_FLAG(std::string, counts, "1,10,100,1000", "template counts, ascending");
ABSL_FLAG(int, frames, 4, "frames per count");
ABSL_FLAG(int, equality_max, 100, "largest count checked against one template at a time");
ABSL_FLAG(std::string, out, "templates.csv", "CSV output");
ABSL_FLAG(std::string, registration_out, "registration.csv",
          "CSV output of the registration table");
ABSL_FLAG(int, rebuild_stride, 10,
          "registration table: the index built again is timed at every N-th registration and "
          "that time counted for the N-1 before it; 1 times every one");

namespace iamri::bench {
namespace {

const cv::Size kFrameSize(848, 800);

double ThreadCpuMs() {
  timespec t{};
  clock_gettime(CLOCK_THREAD_CPUTIME_ID, &t);
  return t.tv_sec * 1e3 + t.tv_nsec / 1e6;
}

double ResidentMb() {
  std::ifstream statm("/proc/self/statm");
  long pages = 0;
  long resident = 0;
  statm >> pages >> resident;
  return resident * 4096.0 / (1 << 20);
}

// A textured module face: random filled shapes, lines and words on a random gray level.
cv::Mat Texture(int seed, cv::Size size) {
  cv::RNG rng(static_cast<uint64_t>(seed) * 7919 + 17);
  cv::Mat image(size, CV_8UC1, cv::Scalar(rng.uniform(40, 215)));
  for (int i = 0; i < 60; ++i) {
    const cv::Point p(rng.uniform(0, size.width), rng.uniform(0, size.height));
    const cv::Scalar gray(rng.uniform(0, 256));
    switch (rng.uniform(0, 4)) {
      case 0:
        cv::circle(image, p, rng.uniform(4, 40), gray, -1, cv::LINE_AA);
        break;
      case 1:
        cv::rectangle(image, p, p + cv::Point(rng.uniform(-50, 50), rng.uniform(-50, 50)), gray,
                      -1);
        break;
      case 2:
        cv::line(image, p, cv::Point(rng.uniform(0, size.width), rng.uniform(0, size.height)), gray,
                 rng.uniform(1, 6), cv::LINE_AA);
        break;
      default: {
        std::string word;
        for (int c = rng.uniform(2, 7); c > 0; --c)
          word += static_cast<char>('A' + rng.uniform(0, 26));
        cv::putText(image, word, p, rng.uniform(0, 8), rng.uniform(0.6, 2.0), gray,
                    rng.uniform(1, 4), cv::LINE_AA);
      }
    }
  }
  cv::GaussianBlur(image, image, cv::Size(3, 3), 0.7);
  return image;
}

// Frame f holds template f % 2 (and template 1 - f % 2 on odd frames, when there is one).
cv::Mat Frame(int f, const std::vector<cv::Mat>& images) {
  cv::Mat frame = Texture(1000000 + f, kFrameSize);
  cv::GaussianBlur(frame, frame, cv::Size(0, 0), 4.0);  // A background of other texture.
  auto paste = [&](const cv::Mat& image, double scale, double degrees, cv::Point2f center) {
    cv::Mat m = cv::getRotationMatrix2D(cv::Point2f(image.cols / 2.0f, image.rows / 2.0f), degrees,
                                        scale);
    m.at<double>(0, 2) += center.x - image.cols / 2.0;
    m.at<double>(1, 2) += center.y - image.rows / 2.0;
    cv::Mat mask(image.size(), CV_8UC1, cv::Scalar(255));
    cv::Mat warped;
    cv::Mat warped_mask;
    cv::warpAffine(image, warped, m, kFrameSize, cv::INTER_LINEAR);
    cv::warpAffine(mask, warped_mask, m, kFrameSize, cv::INTER_NEAREST);
    warped.copyTo(frame, warped_mask);
  };
  paste(images[0], 0.9 - 0.1 * f, 15.0 * f, cv::Point2f(300, 320));
  if (f % 2 == 1 && images.size() > 1) paste(images[1], 0.6, -20.0 * f, cv::Point2f(620, 580));
  return frame;
}

bool SameDetections(const std::vector<Detection>& a, const std::vector<Detection>& b) {
  if (a.size() != b.size()) return false;
  for (size_t i = 0; i < a.size(); ++i) {
    if (a[i].template_id != b[i].template_id || a[i].inliers != b[i].inliers ||
        a[i].homography != b[i].homography) {
      return false;
    }
  }
  return true;
}

// Stage times of Identify summed over frames, ms: the frame extraction and what follows it.
struct StageSums {
  double extraction = 0.0;
  double matching = 0.0;
  double ransac = 0.0;
  double refinement = 0.0;
  double second_look = 0.0;

  void Add(const StageTimings& t) {
    extraction += t.pyramid_ms + t.fast_ms + t.quadtree_ms + t.enhancement_ms + t.descriptor_ms;
    matching += t.matching_ms;
    ransac += t.ransac_ms;
    refinement += t.refinement_ms;
    second_look += t.second_look_ms;
  }
};

size_t TemplateBytes(const Template& t) {
  size_t bytes = t.features.descriptors.total() +
                 t.features.keypoints.size() * sizeof(cv::KeyPoint) + t.features.image.total();
  for (const cv::Mat& level : t.pyramid.levels) bytes += level.total();
  return bytes;
}

// The index work of registering `templates` one after another, CPU ms in all up to each of
// `counts`: the index grown (With, the new template put last) and built again over every
// template held (Build, timed every --rebuild_stride registrations and at each count).
int RegistrationTable(const Identifier& identifier,
                      const std::vector<std::shared_ptr<const Template>>& templates,
                      const std::vector<int>& counts) {
  const int stride = std::max(1, absl::GetFlag(FLAGS_rebuild_stride));
  absl::StatusOr<TemplateIndex> grown = identifier.BuildIndex({});
  if (!grown.ok()) return 1;
  double grown_ms = 0.0;
  double rebuilt_ms = 0.0;
  std::printf("\nregistering the templates one after another: index work in all, CPU ms\n");
  std::printf("%9s %12s %12s %12s %14s\n", "templates", "grown", "rebuilt", "rebuilt/grown",
              "grown per tmpl");
  std::ofstream csv(absl::GetFlag(FLAGS_registration_out));
  csv << "templates,grown_ms,rebuilt_ms\n";
  size_t next_count = 0;
  size_t last_timed = 0;
  for (size_t k = 1; k <= templates.size() && next_count < counts.size(); ++k) {
    double start = ThreadCpuMs();
    grown = grown->With(templates[k - 1], k - 1, nullptr);
    grown_ms += ThreadCpuMs() - start;
    if (!grown.ok()) return 1;
    if (k % stride == 0 || k == static_cast<size_t>(counts[next_count])) {
      const std::vector<std::shared_ptr<const Template>> held(templates.begin(),
                                                              templates.begin() + k);
      start = ThreadCpuMs();
      absl::StatusOr<TemplateIndex> rebuilt = identifier.BuildIndex(held);
      const double build_ms = ThreadCpuMs() - start;
      if (!rebuilt.ok()) return 1;
      // This build stands for each registration since the last one timed (a little more than
      // they cost: they held fewer templates).
      rebuilt_ms += build_ms * static_cast<double>(k - last_timed);
      last_timed = k;
    }
    if (k == static_cast<size_t>(counts[next_count])) {
      std::printf("%9zu %12.1f %12.1f %12.1f x %12.3f\n", k, grown_ms, rebuilt_ms,
                  rebuilt_ms / std::max(grown_ms, 1e-3), grown_ms / k);
      std::fflush(stdout);
      csv << k << ',' << grown_ms << ',' << rebuilt_ms << '\n';
      ++next_count;
    }
  }
  return 0;
}

int Run() {
  std::vector<int> counts;
  for (absl::string_view c : absl::StrSplit(absl::GetFlag(FLAGS_counts), ',')) {
    int n = 0;
    if (!absl::SimpleAtoi(c, &n) || n < 1 || (!counts.empty() && n <= counts.back())) {
      std::fprintf(stderr, "--counts: ascending positive integers\n");
      return 2;
    }
    counts.push_back(n);
  }
  cv::setNumThreads(1);
  absl::StatusOr<Identifier> identifier = Identifier::Create(IdentifierOptions());
  if (!identifier.ok()) return 1;
  std::vector<cv::Mat> images;
  std::vector<std::shared_ptr<const Template>> templates;
  size_t template_bytes = 0;
  const double rss_start = ResidentMb();
  std::ofstream csv(absl::GetFlag(FLAGS_out));
  csv << "templates,median_cpu_ms,median_wall_ms,identified_templates,detections,rss_mb,"
         "template_kb,index_kb,same_as_one_at_a_time,extraction_ms,matching_ms,ransac_ms,"
         "refinement_ms,second_look_ms\n";
  std::printf("%9s %12s %12s %11s %10s %9s %12s %10s %6s\n", "templates", "cpu ms", "wall ms",
              "identified", "detections", "RSS MB", "template kB", "index kB", "same");
  double base_cpu = 0.0;
  for (int count : counts) {
    while (static_cast<int>(templates.size()) < count) {
      const int i = static_cast<int>(templates.size());
      const cv::Mat image = Texture(i, cv::Size(320 + 40 * (i % 5), 240 + 30 * (i % 4)));
      if (i < 2) images.push_back(image);  // The frames show templates 0 and 1 only.
      absl::StatusOr<Template> t =
          identifier->PrepareTemplate("texture-" + std::to_string(i), image);
      if (!t.ok()) {
        std::fprintf(stderr, "template %d: %s\n", i, t.status().ToString().c_str());
        return 1;
      }
      template_bytes += TemplateBytes(*t);
      templates.push_back(std::make_shared<const Template>(*std::move(t)));
    }
    absl::StatusOr<TemplateIndex> index = identifier->BuildIndex(templates);
    if (!index.ok()) return 1;
    std::vector<double> cpu;
    std::vector<double> wall;
    int identified = 0;
    int detections = 0;
    int same = 0;
    StageSums stages;
    const bool check = count <= absl::GetFlag(FLAGS_equality_max);
    for (int f = 0; f < absl::GetFlag(FLAGS_frames); ++f) {
      const cv::Mat frame = Frame(f, images);
      const double start = ThreadCpuMs();
      absl::StatusOr<IdentifyResult> result = identifier->Identify(frame, *index, {});
      cpu.push_back(ThreadCpuMs() - start);
      if (!result.ok()) return 1;
      wall.push_back(result->timings.total_ms);
      stages.Add(result->timings);
      identified += result->identified_templates;
      detections += static_cast<int>(result->detections.size());
      if (!check) continue;
      std::vector<Detection> one_at_a_time;
      for (const auto& t : templates) {
        const Template* single[] = {t.get()};
        absl::StatusOr<IdentifyResult> one = identifier->Identify(frame, single, {});
        if (!one.ok()) return 1;
        for (const Detection& d : one->detections) one_at_a_time.push_back(d);
      }
      same += SameDetections(result->detections, one_at_a_time);
    }
    std::sort(cpu.begin(), cpu.end());
    std::sort(wall.begin(), wall.end());
    const double median_cpu = cpu[cpu.size() / 2];
    if (base_cpu == 0.0) base_cpu = median_cpu;
    const int frames = absl::GetFlag(FLAGS_frames);
    const std::string same_text =
        check ? std::to_string(same) + "/" + std::to_string(frames) : std::string("-");
    const double rss = ResidentMb() - rss_start;
    std::printf("%9d %12.1f %12.1f %11.2f %10.2f %9.1f %12.1f %10.1f %6s  (%.2f x one template)\n",
                count, median_cpu, wall[wall.size() / 2], static_cast<double>(identified) / frames,
                static_cast<double>(detections) / frames, rss, template_bytes / 1024.0 / count,
                index->MemoryBytes() / 1024.0 / count, same_text.c_str(), median_cpu / base_cpu);
    std::fflush(stdout);
    csv << count << ',' << median_cpu << ',' << wall[wall.size() / 2] << ','
        << static_cast<double>(identified) / frames << ','
        << static_cast<double>(detections) / frames << ',' << rss << ','
        << template_bytes / 1024.0 / count << ',' << index->MemoryBytes() / 1024.0 / count << ','
        << (check ? same_text : "") << ',' << stages.extraction / frames << ','
        << stages.matching / frames << ',' << stages.ransac / frames << ','
        << stages.refinement / frames << ',' << stages.second_look / frames << '\n';
    std::printf("%9s per frame: extraction %.1f, matching %.1f, ransac %.1f, refinement %.1f, "
                "second look %.1f ms (wall, mean)\n",
                "", stages.extraction / frames, stages.matching / frames,
                stages.ransac / frames, stages.refinement / frames,
                stages.second_look / frames);
  }
  return RegistrationTable(*identifier, templates, counts);
}

}  // namespace
}  // namespace iamri::bench

int main(int argc, char** argv) {
  absl::ParseCommandLine(argc, argv);
  return iamri::bench::Run();
}
