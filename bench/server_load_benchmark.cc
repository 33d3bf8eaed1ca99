// iamri-server-loadbench: frames per second and p50 / p99 latency of Identify through a real
// gRPC server on loopback with 1, 2, 4 and 8 concurrent clients, on 848 x 800 frames sent raw
// and as JPEG, beside the in-process Identifier's throughput on the same frames with the same
// number of threads; then one BatchIdentify call of --batch_frames frames on a server of 1 and
// of 2 workers (frames not split over idle workers, so that only the batch's own parallelism
// counts), and the speed-up. Prints Markdown tables. Not a test: figures depend on the machine.
#include <grpcpp/grpcpp.h>
#include <unistd.h>

#include <algorithm>
#include <atomic>
#include <cstdio>
#include <filesystem>
#include <opencv2/imgcodecs.hpp>
#include <opencv2/imgproc.hpp>
#include <string>
#include <thread>
#include <utility>
#include <vector>

#include "absl/flags/flag.h"
#include "absl/flags/parse.h"
#include "absl/strings/str_format.h"
#include "absl/time/clock.h"
#include "absl/time/time.h"
#include "client/cli_common.h"
#include "core/identifier.h"
#include "core/timing.h"
#include "iamri/v1/identification_service.grpc.pb.h"
#include "iamri/v1/template_service.grpc.pb.h"
#include "server/observability/log.h"
#include "server/server.h"

ABSL_FLAG(std::string, photos, "", "Folder holding box.png (scripts/fetch-data.sh).");
ABSL_FLAG(int, workers, 2, "Server workers, and threads of the in-process run.");
ABSL_FLAG(int, frames, 120, "Frames identified per configuration.");
ABSL_FLAG(int, jpeg_quality, 90, "JPEG quality of the encoded frames.");
ABSL_FLAG(int, batch_frames, 48, "Frames of the BatchIdentify call.");
ABSL_FLAG(int, batch_repeats, 3, "BatchIdentify calls per server; the fastest counts.");

namespace {

using iamri::Clock;
using iamri::MillisecondsSince;
using iamri::server::Server;
namespace v1 = iamri::v1;

// Frame size of the issue (the paper's T265 frames), pixels.
const cv::Size kFrameSize(848, 800);
// Distinct poses of the template in the frame set.
constexpr int kPoses = 8;
constexpr int kClientCounts[] = {1, 2, 4, 8};
// Background gray level of the frames.
constexpr int kBackground = 128;

struct Run {
  double fps = 0.0;
  double p50_ms = 0.0;
  double p99_ms = 0.0;
  int failures = 0;
};

std::vector<cv::Mat> MakeFrames(const cv::Mat& box) {
  std::vector<cv::Mat> frames;
  for (int i = 0; i < kPoses; ++i) {
    const cv::Point2f center(kFrameSize.width * (0.3f + 0.05f * i),
                             kFrameSize.height * (0.35f + 0.04f * i));
    cv::Mat affine =
        cv::getRotationMatrix2D(cv::Point2f(box.cols / 2.0f, box.rows / 2.0f), 45.0 * i, 0.9);
    affine.at<double>(0, 2) += center.x - box.cols / 2.0;
    affine.at<double>(1, 2) += center.y - box.rows / 2.0;
    cv::Mat frame(kFrameSize, CV_8UC1, cv::Scalar(kBackground));
    cv::warpAffine(box, frame, affine, kFrameSize, cv::INTER_LINEAR, cv::BORDER_TRANSPARENT);
    frames.push_back(frame);
  }
  return frames;
}

// `threads` threads share `total` jobs; `job(i)` returns false on failure.
template <typename Job>
Run Measure(int threads, int total, const Job& job) {
  std::atomic<int> next{0};
  std::vector<std::vector<double>> latencies(threads);
  std::atomic<int> failures{0};
  const Clock::time_point start = Clock::now();
  std::vector<std::thread> pool;
  for (int t = 0; t < threads; ++t) {
    pool.emplace_back([&, t] {
      for (int i = next++; i < total; i = next++) {
        const Clock::time_point begin = Clock::now();
        if (!job(t, i)) ++failures;
        latencies[t].push_back(MillisecondsSince(begin));
      }
    });
  }
  for (std::thread& t : pool) t.join();
  const double seconds = MillisecondsSince(start) / 1000.0;
  iamri::cli::LatencyStats all;
  for (const auto& l : latencies) {
    for (double ms : l) all.Add(ms);
  }
  return Run{total / seconds, all.Percentile(50.0), all.Percentile(99.0), failures.load()};
}

// The frames as raw GRAY8 and as JPEG Identify requests.
void MakeRequests(const std::vector<cv::Mat>& frames, std::vector<v1::IdentifyRequest>* raw,
                  std::vector<v1::IdentifyRequest>* jpeg) {
  for (const cv::Mat& frame : frames) {
    v1::RawImage* r = raw->emplace_back().mutable_frame()->mutable_raw();
    r->set_width(frame.cols);
    r->set_height(frame.rows);
    r->set_format(v1::PIXEL_FORMAT_GRAY8);
    r->set_data(frame.data, frame.total());
    std::vector<unsigned char> bytes;
    cv::imencode(".jpg", frame, bytes,
                 {cv::IMWRITE_JPEG_QUALITY, absl::GetFlag(FLAGS_jpeg_quality)});
    jpeg->emplace_back().mutable_frame()->set_encoded(bytes.data(), bytes.size());
  }
}

bool RegisterBox(const Server& server, const cv::Mat& box) {
  auto channel = grpc::CreateChannel(server.target(), grpc::InsecureChannelCredentials());
  auto stub = v1::TemplateService::NewStub(channel);
  v1::RegisterTemplateRequest request;
  request.set_id("box");
  v1::RawImage* raw = request.mutable_image()->mutable_raw();
  raw->set_width(box.cols);
  raw->set_height(box.rows);
  raw->set_format(v1::PIXEL_FORMAT_GRAY8);
  raw->set_data(box.data, box.total());
  v1::RegisterTemplateResponse response;
  grpc::ClientContext context;
  return stub->RegisterTemplate(&context, request, &response).ok();
}

// One row per frame encoding and client count, each client on its own channel.
std::vector<std::pair<std::string, Run>> MeasureGrpc(
    const Server& server, int frames_per_run, const std::vector<v1::IdentifyRequest>& raw,
    const std::vector<v1::IdentifyRequest>& jpeg) {
  std::vector<std::pair<std::string, Run>> rows;
  for (const auto* set : {&raw, &jpeg}) {
    for (int clients : kClientCounts) {
      std::vector<std::unique_ptr<v1::IdentificationService::Stub>> stubs;
      for (int c = 0; c < clients; ++c) {
        // A channel per client, as separate module controllers would have.
        grpc::ChannelArguments args;
        args.SetInt(GRPC_ARG_USE_LOCAL_SUBCHANNEL_POOL, 1);
        stubs.push_back(v1::IdentificationService::NewStub(
            grpc::CreateCustomChannel(server.target(), grpc::InsecureChannelCredentials(), args)));
      }
      const Run run = Measure(clients, frames_per_run, [&](int c, int i) {
        v1::IdentifyResponse response;
        grpc::ClientContext context;
        return stubs[c]->Identify(&context, (*set)[i % kPoses], &response).ok() &&
               response.detections_size() == 1;
      });
      rows.emplace_back(absl::StrFormat("%s | %d", set == &raw ? "raw" : "JPEG", clients), run);
    }
  }
  return rows;
}

// Starts a server of `workers` workers (frames split over idle workers or not) with the box
// registered; null when it does not start.
std::unique_ptr<Server> StartServer(int workers, bool split_frames, const cv::Mat& box,
                                    const std::string& data_dir) {
  Server::Options options;
  options.port = 0;
  options.metrics_port = -1;
  options.workers = workers;
  options.split_frames = split_frames;
  options.queue_depth = 64;
  options.data_dir = data_dir;
  absl::StatusOr<std::unique_ptr<Server>> server = Server::Start(options);
  if (!server.ok()) {
    std::fprintf(stderr, "%s\n", server.status().ToString().c_str());
    return nullptr;
  }
  if (!RegisterBox(**server, box)) return nullptr;
  return *std::move(server);
}

// Wall-clock seconds of one BatchIdentify call of `count` frames (from the first write to the
// last answer); negative when a frame was not answered with its one detection.
double BatchSeconds(const Server& server, const std::vector<v1::IdentifyRequest>& frames,
                    int count) {
  auto stub = v1::IdentificationService::NewStub(
      grpc::CreateChannel(server.target(), grpc::InsecureChannelCredentials()));
  grpc::ClientContext context;
  const Clock::time_point start = Clock::now();
  auto stream = stub->BatchIdentify(&context);
  std::thread writer([&] {
    for (int i = 0; i < count; ++i) {
      v1::BatchIdentifyRequest request;
      request.set_frame_id(i);
      *request.mutable_frame() = frames[i % frames.size()].frame();
      if (!stream->Write(request)) break;
    }
    stream->WritesDone();
  });
  int found = 0;
  v1::FrameResult result;
  while (stream->Read(&result)) {
    found += result.status().code() == 0 && result.result().detections_size() == 1 ? 1 : 0;
  }
  writer.join();
  const double seconds = MillisecondsSince(start) / 1000.0;
  return stream->Finish().ok() && found == count ? seconds : -1.0;
}

// The BatchIdentify table: seconds of one call on 1 and 2 workers, and the speed-up.
bool MeasureBatch(const cv::Mat& box, const std::vector<v1::IdentifyRequest>& frames,
                  const std::string& data_dir) {
  const int count = absl::GetFlag(FLAGS_batch_frames);
  double seconds[2] = {0.0, 0.0};
  for (int workers = 1; workers <= 2; ++workers) {
    const std::string dir = absl::StrFormat("%s-batch%d", data_dir, workers);
    std::unique_ptr<Server> server = StartServer(workers, /*split_frames=*/false, box, dir);
    if (server == nullptr) return false;
    double best = -1.0;
    for (int r = 0; r < absl::GetFlag(FLAGS_batch_repeats); ++r) {
      const double s = BatchSeconds(*server, frames, count);
      if (s < 0.0) {
        std::fprintf(stderr, "BatchIdentify on %d workers failed\n", workers);
        return false;
      }
      best = best < 0.0 ? s : std::min(best, s);
    }
    seconds[workers - 1] = best;
    server->Shutdown().IgnoreError();
    std::error_code ec;
    std::filesystem::remove_all(dir, ec);
  }
  std::printf(
      "\nBatchIdentify: one call of %d raw %d x %d frames, frames not split over idle workers, "
      "fastest of %d calls.\n\n",
      count, kFrameSize.width, kFrameSize.height, absl::GetFlag(FLAGS_batch_repeats));
  std::printf("| workers | seconds | frames/s |\n|---|---|---|\n");
  for (int w = 0; w < 2; ++w) {
    std::printf("| %d | %.3f | %.1f |\n", w + 1, seconds[w], count / seconds[w]);
  }
  std::printf("\nBatchIdentify speed-up, 2 workers over 1: %.2f x\n", seconds[0] / seconds[1]);
  return true;
}

void PrintTable(int workers, int frames_per_run, const Run& before, const Run& after,
                const std::vector<std::pair<std::string, Run>>& rows) {
  const double in_process_fps = (before.fps + after.fps) / 2.0;
  std::printf(
      "Identify on %d x %d frames, %d workers, %d frames per row. In-process Identifier with %d "
      "threads: %.1f fps before and %.1f fps after the gRPC rows (p50 %.1f ms).\n\n",
      kFrameSize.width, kFrameSize.height, workers, frames_per_run, workers, before.fps, after.fps,
      before.p50_ms);
  std::printf("| frames | clients | fps | p50 ms | p99 ms | %% of in-process | failures |\n");
  std::printf("|---|---|---|---|---|---|---|\n");
  for (const auto& [label, run] : rows) {
    std::printf("| %s | %.1f | %.1f | %.1f | %.0f %% | %d |\n", label.c_str(), run.fps, run.p50_ms,
                run.p99_ms, 100.0 * run.fps / in_process_fps, run.failures);
  }
}

}  // namespace

int main(int argc, char** argv) {
  absl::ParseCommandLine(argc, argv);
  iamri::server::SetLogLevel(iamri::server::LogLevel::kWarning);
  const int workers = absl::GetFlag(FLAGS_workers);
  const int frames_per_run = absl::GetFlag(FLAGS_frames);
  const cv::Mat box = cv::imread(absl::GetFlag(FLAGS_photos) + "/box.png", cv::IMREAD_GRAYSCALE);
  if (box.empty()) {
    std::fprintf(stderr, "box.png not found under --photos\n");
    return 1;
  }
  const std::vector<cv::Mat> frames = MakeFrames(box);
  std::vector<v1::IdentifyRequest> raw, jpeg;
  MakeRequests(frames, &raw, &jpeg);

  absl::StatusOr<iamri::Identifier> identifier = iamri::Identifier::Create({});
  if (!identifier.ok()) return 1;
  absl::StatusOr<iamri::Template> module = identifier->PrepareTemplate("box", box);
  if (!module.ok()) return 1;
  const iamri::Template* templates[] = {&*module};
  auto run_in_process = [&] {
    return Measure(workers, frames_per_run, [&](int, int i) {
      return identifier->Identify(frames[i % kPoses], templates, {}).ok();
    });
  };
  // Measured before and after the gRPC rows: the machine's load may change meanwhile.
  const Run before = run_in_process();

  const std::string data_dir = "/tmp/iamri-loadbench-" + std::to_string(getpid());
  std::unique_ptr<Server> server = StartServer(workers, /*split_frames=*/true, box, data_dir);
  if (server == nullptr) return 1;
  const std::vector<std::pair<std::string, Run>> rows =
      MeasureGrpc(*server, frames_per_run, raw, jpeg);
  const Run after = run_in_process();
  PrintTable(workers, frames_per_run, before, after, rows);
  server->Shutdown().IgnoreError();
  std::error_code ec;
  std::filesystem::remove_all(data_dir, ec);
  return MeasureBatch(box, raw, data_dir) ? 0 : 1;
}
