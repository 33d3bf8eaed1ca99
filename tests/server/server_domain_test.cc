// The server's domain parts without gRPC: worker pool, image headers and decoding, the
// template registry's index.
#include <gtest/gtest.h>
#include <png.h>
#include <sys/mman.h>
#include <sys/resource.h>

#include <atomic>
#include <cstddef>
#include <cstdint>
#include <filesystem>
#include <fstream>
#include <iterator>
#include <functional>
#include <memory>
#include <opencv2/imgcodecs.hpp>
#include <opencv2/imgproc.hpp>
#include <optional>
#include <string>
#include <thread>
#include <vector>

#include "absl/strings/match.h"
#include "absl/synchronization/notification.h"
#include "core/heap.h"
#include "server/identification/admission.h"
#include "server/identification/cpu_quota.h"
#include "server/identification/frame_decoder.h"
#include "server/identification/identification_engine.h"
#include "server/store/sqlite_template_store.h"
#include "server/store/template_registry.h"
#include "server/identification/worker_pool.h"
#include "tests/server/test_util.h"

namespace iamri::server::testing {
namespace {

// Issue 38 row 4: a peer beyond its share is refused while only a share of the pool is left for
// the others; a lone peer may use the rest; a full pool admits (the pool refuses the job).
TEST(AdmissionTest, APeerBeyondItsShareLeavesAShareToTheOthers) {
  Admission::Options options;
  options.max_jobs = 6;
  options.max_jobs_per_peer = 2;
  Admission admission(options);
  std::vector<Admission::Ticket> held;
  for (int i = 0; i < 4; ++i) {
    absl::StatusOr<Admission::Ticket> ticket = admission.Admit("10.0.0.1", 1);
    ASSERT_TRUE(ticket.ok()) << i << ": " << ticket.status();
    held.push_back(*std::move(ticket));
  }
  const absl::StatusOr<Admission::Ticket> fifth = admission.Admit("10.0.0.1", 1);
  EXPECT_TRUE(absl::IsResourceExhausted(fifth.status())) << fifth.status();
  EXPECT_TRUE(absl::StrContains(fifth.status().message(), "--max-jobs-per-peer"));
  for (int i = 0; i < 2; ++i) {
    absl::StatusOr<Admission::Ticket> other = admission.Admit("10.0.0.2", 1);
    ASSERT_TRUE(other.ok()) << other.status();
    held.push_back(*std::move(other));
  }
  // The pool is full: admitted, for the pool to refuse with its own reason.
  EXPECT_TRUE(admission.Admit("10.0.0.1", 1).ok());
  held.pop_back();
  EXPECT_EQ(admission.bytes(), 5);
}

// Row 5: the request bytes of the admitted jobs stay within max_bytes; a job larger than that
// alone is admitted when nothing else is; a ticket gives its bytes back when destroyed.
TEST(AdmissionTest, RequestBytesStayWithinTheBudget) {
  Admission::Options options;
  options.max_bytes = 100;
  Admission admission(options);
  absl::StatusOr<Admission::Ticket> first = admission.Admit("a", 60);
  ASSERT_TRUE(first.ok());
  const absl::StatusOr<Admission::Ticket> second = admission.Admit("b", 60);
  EXPECT_TRUE(absl::IsResourceExhausted(second.status())) << second.status();
  EXPECT_TRUE(absl::StrContains(second.status().message(), "--memory-quota-bytes"));
  { const Admission::Ticket gone = *std::move(first); }
  EXPECT_EQ(admission.bytes(), 0);
  EXPECT_TRUE(admission.Admit("b", 150).ok());
}

// Bytes reserved before their job is admitted (a stream's frames read ahead) count like a job's
// and take no job place.
TEST(AdmissionTest, ReservedBytesCountAndTakeNoPlace) {
  Admission::Options options;
  options.max_jobs = 2;
  options.max_jobs_per_peer = 1;
  options.max_bytes = 100;
  Admission admission(options);
  absl::StatusOr<Admission::Ticket> reserved = admission.Reserve(60);
  ASSERT_TRUE(reserved.ok()) << reserved.status();
  EXPECT_TRUE(absl::IsResourceExhausted(admission.Reserve(60).status()));
  EXPECT_TRUE(absl::IsResourceExhausted(admission.Admit("a", 60).status()));
  absl::StatusOr<Admission::Ticket> job = admission.Admit("a", 0);
  ASSERT_TRUE(job.ok()) << job.status();
  EXPECT_EQ(admission.bytes(), 60);
  { const Admission::Ticket gone = *std::move(reserved); }
  EXPECT_EQ(admission.bytes(), 0);
  // The job holds its place: a second of the same peer is beyond its share.
  EXPECT_TRUE(absl::IsResourceExhausted(admission.Admit("a", 0).status()));
}

TEST(WorkerPoolTest, RefusesAtOnceWhenWorkersAndQueueAreFull) {
  WorkerPool::Options options;
  options.workers = 1;
  options.queue_depth = 2;
  auto pool = WorkerPool::Create(options);
  ASSERT_TRUE(pool.ok());
  absl::Notification started, release;
  std::atomic<int> ran{0};
  ASSERT_TRUE((*pool)
                  ->TrySubmit([&] {
                    started.Notify();
                    release.WaitForNotification();
                    ++ran;
                  })
                  .ok());
  started.WaitForNotification();
  EXPECT_TRUE((*pool)->TrySubmit([&] { ++ran; }).ok());
  EXPECT_TRUE((*pool)->TrySubmit([&] { ++ran; }).ok());
  EXPECT_EQ((*pool)->queued(), 2);
  EXPECT_EQ((*pool)->running(), 1);
  const absl::Status refused = (*pool)->TrySubmit([&] { ++ran; });
  EXPECT_EQ(refused.code(), absl::StatusCode::kResourceExhausted);
  EXPECT_NE(refused.message().find("--queue-depth=2"), std::string::npos) << refused;
  release.Notify();
  (*pool)->Shutdown();
  EXPECT_EQ(ran.load(), 3);
  EXPECT_EQ((*pool)->TrySubmit([] {}).code(), absl::StatusCode::kUnavailable);
}

// A background job never takes a worker: with one worker busy in the background lane, a
// normal job still runs, and each lane refuses on its own bound.
TEST(WorkerPoolTest, BackgroundJobsRunBesideTheWorkers) {
  WorkerPool::Options options;
  options.workers = 1;
  options.queue_depth = 0;
  auto pool = WorkerPool::Create(options);
  ASSERT_TRUE(pool.ok());
  absl::Notification background_started, normal_ran, release;
  ASSERT_TRUE((*pool)
                  ->TrySubmit(
                      [&] {
                        background_started.Notify();
                        release.WaitForNotification();
                      },
                      WorkerPool::Priority::kBackground)
                  .ok());
  background_started.WaitForNotification();
  const absl::Status second_background =
      (*pool)->TrySubmit([] {}, WorkerPool::Priority::kBackground);
  EXPECT_EQ(second_background.code(), absl::StatusCode::kResourceExhausted);
  EXPECT_NE(second_background.message().find("background"), std::string::npos);
  EXPECT_EQ((*pool)->running(), 0);
  ASSERT_TRUE((*pool)->TrySubmit([&] { normal_ran.Notify(); }).ok());
  normal_ran.WaitForNotification();  // Would hang were the background job holding the worker.
  release.Notify();
  (*pool)->Shutdown();
}

// A pool of `workers` workers and the default queue.
absl::StatusOr<std::unique_ptr<WorkerPool>> StartPool(int workers) {
  WorkerPool::Options options;
  options.workers = workers;
  return WorkerPool::Create(options);
}

// absl::Notification through our own absl::Mutex calls, which TSan builds see
// (tests/sanitizers/tsan_absl_annotations.cc; Notification's are inside Debian's Abseil): what
// a thread wrote before Set() is visible to the one that waited.
class Flag {
 public:
  void Set() {
    absl::MutexLock lock(&mu_);
    set_ = true;
  }
  // False when `timeout` passed first.
  bool WaitFor(absl::Duration timeout) {
    absl::MutexLock lock(&mu_);
    return mu_.AwaitWithTimeout(absl::Condition(&set_), timeout);
  }

 private:
  absl::Mutex mu_;
  bool set_ ABSL_GUARDED_BY(mu_) = false;
};

// Runs `body` as a job of `pool` and waits for it.
void RunAsJob(WorkerPool* pool, const std::function<void()>& body) {
  Flag done;
  ASSERT_TRUE(pool->TrySubmit([&] {
                    body();
                    done.Set();
                  })
                  .ok());
  ASSERT_TRUE(done.WaitFor(absl::Minutes(2)));
}

// From a job, with the other worker idle: the two tasks run at the same time (each waits for
// the other to start), on two threads, each exactly once.
TEST(WorkerPoolTest, ParallelForLendsAnIdleWorkerToAJob) {
  auto pool = StartPool(2);
  ASSERT_TRUE(pool.ok());
  absl::Notification started[2];
  std::atomic<int> runs[2] = {0, 0};
  std::atomic<bool> met[2] = {false, false};
  std::thread::id threads[2];
  RunAsJob(pool->get(), [&] {
    (*pool)->ParallelFor(2, [&](int i) {
      ++runs[i];
      threads[i] = std::this_thread::get_id();
      started[i].Notify();
      met[i] = started[1 - i].WaitForNotificationWithTimeout(absl::Seconds(30));
    });
  });
  EXPECT_EQ(runs[0].load(), 1);
  EXPECT_EQ(runs[1].load(), 1);
  EXPECT_TRUE(met[0] && met[1]) << "the tasks did not run at the same time";
  EXPECT_NE(threads[0], threads[1]);
  (*pool)->Shutdown();
}

// A worker busy when the call starts helps once it is free: task 0 (the caller's) frees the
// other worker and waits for task 1 to start, which only that worker can run meanwhile.
TEST(WorkerPoolTest, ParallelForIsHelpedByAWorkerThatBecomesIdle) {
  auto pool = StartPool(2);
  ASSERT_TRUE(pool.ok());
  Flag busy_started, release, second_started;
  ASSERT_TRUE((*pool)
                  ->TrySubmit([&] {
                    busy_started.Set();
                    release.WaitFor(absl::Minutes(2));
                  })
                  .ok());
  ASSERT_TRUE(busy_started.WaitFor(absl::Minutes(2)));
  bool met = false;
  std::thread::id threads[2];
  RunAsJob(pool->get(), [&] {
    (*pool)->ParallelFor(2, [&](int i) {
      threads[i] = std::this_thread::get_id();
      if (i == 1) {
        second_started.Set();
        return;
      }
      release.Set();
      met = second_started.WaitFor(absl::Seconds(30));
    });
  });
  EXPECT_TRUE(met) << "the freed worker did not take the open task";
  EXPECT_NE(threads[0], threads[1]);
  (*pool)->Shutdown();
}

// A caller whose own tasks are all claimed helps another call while it waits: the job's call
// has its second task taken by the other worker, which holds it; an outside thread's call then
// has a task that only the waiting job can run (the outside thread's own task waits for the
// other to have run).
TEST(WorkerPoolTest, ParallelForCallerHelpsAnotherCallWhileItWaits) {
  auto pool = StartPool(2);
  ASSERT_TRUE(pool.ok());
  Flag held, release, job_done, helped;
  std::thread::id job_thread;
  bool job_met = false;
  ASSERT_TRUE((*pool)
                  ->TrySubmit([&] {
                    job_thread = std::this_thread::get_id();
                    (*pool)->ParallelFor(2, [&](int) {
                      if (std::this_thread::get_id() == job_thread) {
                        job_met = held.WaitFor(absl::Seconds(30));
                        return;
                      }
                      held.Set();
                      release.WaitFor(absl::Minutes(2));
                    });
                    job_done.Set();
                  })
                  .ok());
  ASSERT_TRUE(held.WaitFor(absl::Minutes(2)));
  std::thread::id threads[2];
  std::thread outside([&] {
    const std::thread::id self = std::this_thread::get_id();
    (*pool)->ParallelFor(2, [&](int i) {
      threads[i] = std::this_thread::get_id();
      if (threads[i] == self) {
        helped.WaitFor(absl::Seconds(30));
      } else {
        helped.Set();
      }
    });
  });
  const std::thread::id outside_thread = outside.get_id();
  outside.join();
  release.Set();
  ASSERT_TRUE(job_done.WaitFor(absl::Minutes(2)));
  EXPECT_TRUE(job_met);
  EXPECT_TRUE(threads[0] == job_thread || threads[1] == job_thread)
      << "the waiting job did not take the other call's open task";
  for (const std::thread::id& t : threads) EXPECT_TRUE(t == job_thread || t == outside_thread);
  (*pool)->Shutdown();
}

// No idle worker: every task runs on the calling job's thread, none is queued, and a job
// submitted meanwhile is not delayed by a helping worker. After Shutdown the caller runs all.
TEST(WorkerPoolTest, ParallelForRunsOnTheCallerWhenNoWorkerIsIdle) {
  auto pool = StartPool(2);
  ASSERT_TRUE(pool.ok());
  absl::Notification other_started, release;
  ASSERT_TRUE((*pool)
                  ->TrySubmit([&] {
                    other_started.Notify();
                    release.WaitForNotification();
                  })
                  .ok());
  other_started.WaitForNotification();
  constexpr int kTasks = 50;
  std::vector<int> runs(kTasks, 0);
  std::vector<std::thread::id> threads(kTasks);
  std::thread::id caller;
  int queued_during = -1;
  RunAsJob(pool->get(), [&] {
    caller = std::this_thread::get_id();
    (*pool)->ParallelFor(kTasks, [&](int i) {
      ++runs[i];
      threads[i] = std::this_thread::get_id();
      if (i == 0) queued_during = (*pool)->queued();
    });
  });
  release.Notify();
  EXPECT_EQ(queued_during, 0);
  for (int i = 0; i < kTasks; ++i) {
    EXPECT_EQ(runs[i], 1) << i;
    EXPECT_EQ(threads[i], caller) << i;
  }
  (*pool)->Shutdown();
  std::atomic<int> after_shutdown{0};
  (*pool)->ParallelFor(kTasks, [&](int) { ++after_shutdown; });
  EXPECT_EQ(after_shutdown.load(), kTasks);
}

// Many calls at once from every worker and from outside threads: each task of each call runs
// exactly once, and every call returns (no thread waits for a task nobody runs).
TEST(WorkerPoolTest, ParallelForCallsAtOnceEachRunEveryTaskOnce) {
  auto pool = StartPool(3);
  ASSERT_TRUE(pool.ok());
  constexpr int kCalls = 60;
  constexpr int kTasks = 7;
  std::vector<std::vector<std::atomic<int>>> runs(kCalls);
  for (auto& call : runs) call = std::vector<std::atomic<int>>(kTasks);
  std::atomic<int> calls_done{0};
  absl::Notification all_done;
  const auto call = [&](int c) {
    (*pool)->ParallelFor(kTasks, [&, c](int i) { ++runs[c][i]; });
    if (++calls_done == kCalls) all_done.Notify();
  };
  std::vector<std::thread> outside;
  for (int c = 0; c < kCalls; ++c) {
    if (c % 3 == 0) {
      outside.emplace_back(call, c);
    } else {
      while (!(*pool)->TrySubmit([&call, c] { call(c); }).ok()) std::this_thread::yield();
    }
  }
  EXPECT_TRUE(all_done.WaitForNotificationWithTimeout(absl::Seconds(60)));
  for (std::thread& t : outside) t.join();
  (*pool)->Shutdown();
  for (int c = 0; c < kCalls; ++c) {
    for (int i = 0; i < kTasks; ++i) EXPECT_EQ(runs[c][i].load(), 1) << c << " " << i;
  }
}

// A task that calls ParallelFor again (a template's task splitting its second look): every
// inner task runs once and every call returns, from a job and from two jobs at once.
TEST(WorkerPoolTest, ParallelForNestedInATaskReturns) {
  auto pool = StartPool(2);
  ASSERT_TRUE(pool.ok());
  constexpr int kOuter = 3;
  constexpr int kInner = 4;
  for (int jobs : {1, 2}) {
    std::vector<std::atomic<int>> runs(jobs * kOuter * kInner);
    std::atomic<int> finished{0};
    Flag all_finished;
    for (int j = 0; j < jobs; ++j) {
      ASSERT_TRUE((*pool)
                      ->TrySubmit([&, j] {
                        (*pool)->ParallelFor(kOuter, [&, j](int outer) {
                          (*pool)->ParallelFor(kInner, [&, j, outer](int inner) {
                            ++runs[(j * kOuter + outer) * kInner + inner];
                          });
                        });
                        if (++finished == jobs) all_finished.Set();
                      })
                      .ok());
    }
    ASSERT_TRUE(all_finished.WaitFor(absl::Seconds(60))) << jobs;
    for (size_t i = 0; i < runs.size(); ++i) EXPECT_EQ(runs[i].load(), 1) << jobs << " " << i;
  }
  (*pool)->Shutdown();
}

TEST(WorkerPoolTest, RejectsBadOptions) {
  WorkerPool::Options options;
  options.workers = 0;
  EXPECT_EQ(WorkerPool::Create(options).status().code(), absl::StatusCode::kInvalidArgument);
  options.workers = 1;
  options.warm_heap_bytes = -1;
  EXPECT_EQ(WorkerPool::Create(options).status().code(), absl::StatusCode::kInvalidArgument);
}

// Page faults of this thread while `touch` runs.
template <typename Body>
int64_t FaultsOf(Body&& touch) {
  rusage before{}, after{};
  getrusage(RUSAGE_THREAD, &before);
  touch();
  getrusage(RUSAGE_THREAD, &after);
  return after.ru_minflt + after.ru_majflt - before.ru_minflt - before.ru_majflt;
}

void Touch(char* bytes, size_t size) {
  volatile char* pages = bytes;
  for (size_t i = 0; i < size; i += 4096) pages[i] = 1;
}

// A warmed worker's first job finds its heap mapped: 4 MiB allocated and written without a page
// fault per 4 KiB page, while 4 MiB of fresh pages fault each (the count works). glibc set as
// Server::Start sets it (core/heap.h).
TEST(WorkerPoolTest, AWarmedWorkersFirstJobFaultsNoFreshPages) {
#if defined(__SANITIZE_ADDRESS__) || defined(__SANITIZE_THREAD__)
  GTEST_SKIP() << "the sanitizers' allocators do not follow glibc's settings";
#endif
  KeepFreedMemory();
  WorkerPool::Options options;
  options.workers = 1;
  options.warm_heap_bytes = int64_t{8} << 20;
  auto pool = WorkerPool::Create(options);
  ASSERT_TRUE(pool.ok());
  constexpr size_t kBytes = size_t{4} << 20;
  std::atomic<int64_t> heap_faults{-1}, fresh_faults{-1};
  absl::Notification done;
  ASSERT_TRUE((*pool)
                  ->TrySubmit([&] {
                    std::unique_ptr<char[]> block(new char[kBytes]);
                    heap_faults = FaultsOf([&] { Touch(block.get(), kBytes); });
                    void* fresh = mmap(nullptr, kBytes, PROT_READ | PROT_WRITE,
                                       MAP_PRIVATE | MAP_ANONYMOUS, -1, 0);
                    if (fresh != MAP_FAILED) {
                      fresh_faults = FaultsOf([&] { Touch(static_cast<char*>(fresh), kBytes); });
                      munmap(fresh, kBytes);
                    }
                    done.Notify();
                  })
                  .ok());
  done.WaitForNotification();
  EXPECT_LE(heap_faults, 16);
  EXPECT_GE(fresh_faults, 900) << "1024 pages written for the first time";
}

TEST(FrameDecoderTest, ReadsTheHeaderOfEveryFormat) {
  const cv::Mat box = LoadGray("box.png");
  ASSERT_FALSE(box.empty());
  for (const std::string ext : {".png", ".jpg", ".bmp", ".pgm", ".tiff", ".webp"}) {
    std::vector<unsigned char> bytes;
    ASSERT_TRUE(cv::imencode(ext, box, bytes)) << ext;
    const absl::string_view view(reinterpret_cast<const char*>(bytes.data()), bytes.size());
    absl::StatusOr<ImageHeader> header = ReadImageHeader(view);
    ASSERT_TRUE(header.ok()) << ext << ": " << header.status();
    EXPECT_EQ(header->width, box.cols) << ext;
    EXPECT_EQ(header->height, box.rows) << ext;
    absl::StatusOr<cv::Mat> decoded = DecodeImage(EncodedImageView{view}, DecodeLimits());
    ASSERT_TRUE(decoded.ok()) << ext << ": " << decoded.status();
    EXPECT_EQ(decoded->size(), box.size()) << ext;
  }
}

TEST(FrameDecoderTest, ChecksPixelLimitBeforeDecoding) {
  const cv::Mat box = LoadGray("box.png");
  std::vector<unsigned char> bytes;
  ASSERT_TRUE(cv::imencode(".jpg", box, bytes));
  DecodeLimits limits;
  limits.max_pixels = box.total() - 1;
  const absl::StatusOr<cv::Mat> decoded =
      DecodeImage(EncodedImageView{absl::string_view(reinterpret_cast<const char*>(bytes.data()),
                                                     bytes.size())},
                  limits);
  EXPECT_EQ(decoded.status().code(), absl::StatusCode::kInvalidArgument);
  EXPECT_NE(decoded.status().message().find("exceeds the limit"), std::string::npos);
}

TEST(FrameDecoderTest, RefusesHugeAndBrokenHeaders) {
  const std::string png_signature("\x89PNG\r\n\x1a\n", 8);
  const std::string ihdr = std::string("\0\0\0\x0dIHDR", 8);
  const std::vector<std::pair<std::string, std::string>> cases = {
      {"PNG signature only", png_signature},
      {"PNG of 4294967295 x 4294967295", png_signature + ihdr + std::string(8, '\xff')},
      {"PNG of 0 x 10", png_signature + ihdr + std::string("\0\0\0\0\0\0\0\x0a", 8)},
      {"JPEG without a frame header", std::string("\xff\xd8\xff\xda\0\x04\0\0", 8)},
      {"JPEG with a bad marker", std::string("\xff\xd8\x00\x01\x02\x03", 6)},
      {"WebP too short", std::string("RIFF\0\0\0\0WEBPVP8X", 16)},
      {"TIFF with its IFD past the end", std::string("II*\0\xff\xff\xff\x7f", 8)},
      {"PNM without a height", "P5 640"},
      {"unknown format", "GIF89a"},
  };
  for (const auto& [name, bytes] : cases) {
    const absl::StatusOr<cv::Mat> decoded = DecodeImage(EncodedImageView{bytes}, DecodeLimits());
    EXPECT_EQ(decoded.status().code(), absl::StatusCode::kInvalidArgument) << name;
  }
}

std::string Encode(const std::string& ext, const cv::Mat& image) {
  std::vector<unsigned char> bytes;
  EXPECT_TRUE(cv::imencode(ext, image, bytes)) << ext;
  return std::string(bytes.begin(), bytes.end());
}

absl::StatusOr<cv::Mat> Decode(const std::string& bytes, int64_t max_pixels = 0) {
  DecodeLimits limits;
  if (max_pixels > 0) limits.max_pixels = max_pixels;
  return DecodeImage(EncodedImageView{bytes}, limits);
}

// Probe: a JPEG cut to half its bytes was accepted (libjpeg pads the rest with gray).
TEST(FrameDecoderTest, RefusesTruncatedImagesOfEveryFormat) {
  const cv::Mat box = LoadGray("box.png");
  for (const std::string ext : {".png", ".jpg", ".bmp", ".pgm", ".tiff", ".webp"}) {
    const std::string bytes = Encode(ext, box);
    const absl::StatusOr<cv::Mat> half = Decode(bytes.substr(0, bytes.size() / 2));
    EXPECT_EQ(half.status().code(), absl::StatusCode::kInvalidArgument) << ext;
  }
}

// Issue 38: a 4K PNG cut short by one byte was decoded whole, then refused. A PNG or JPEG that
// does not end with its last chunk or marker is refused from its last bytes, before decoding;
// a little padding after it is accepted.
TEST(FrameDecoderTest, RefusesAPngOrJpegCutByOneByteBeforeDecoding) {
  const cv::Mat box = LoadGray("box.png");
  for (const std::string ext : {".png", ".jpg"}) {
    const std::string bytes = Encode(ext, box);
    const absl::StatusOr<cv::Mat> cut = Decode(bytes.substr(0, bytes.size() - 1));
    EXPECT_EQ(cut.status().code(), absl::StatusCode::kInvalidArgument) << ext;
    EXPECT_TRUE(absl::StrContains(cut.status().message(), "does not end with")) << cut.status();
    const absl::StatusOr<cv::Mat> padded = Decode(bytes + std::string(16, '\0'));
    EXPECT_TRUE(padded.ok()) << ext << ": " << padded.status();
  }
}

// The JPEG decoder (libjpeg, gray output) gives OpenCV's pixels.
TEST(FrameDecoderTest, JpegPixelsAreOpenCvsGrayPixels) {
  cv::Mat color = cv::imread(std::string(IAMRI_DATA_DIR) + "/fruits.jpg", cv::IMREAD_COLOR);
  ASSERT_FALSE(color.empty());
  for (const cv::Mat& image : {color, LoadGray("box.png")}) {
    const std::string bytes = Encode(".jpg", image);
    const cv::Mat expected = cv::imdecode(
        cv::Mat(1, static_cast<int>(bytes.size()), CV_8UC1, const_cast<char*>(bytes.data())),
        cv::IMREAD_GRAYSCALE);
    const absl::StatusOr<cv::Mat> decoded = Decode(bytes);
    ASSERT_TRUE(decoded.ok()) << decoded.status();
    ASSERT_EQ(decoded->size(), expected.size());
    EXPECT_EQ(cv::countNonZero(*decoded != expected), 0);
  }
}

std::string ReadDataFile(const std::string& name) {
  std::ifstream file(std::string(IAMRI_DATA_DIR) + "/" + name, std::ios::binary);
  return std::string(std::istreambuf_iterator<char>(file), std::istreambuf_iterator<char>());
}

// `gray` as a PNG written by libpng with Adam7 interlacing (OpenCV writes none).
std::string InterlacedPng(const cv::Mat& gray) {
  std::string out;
  png_structp png = png_create_write_struct(PNG_LIBPNG_VER_STRING, nullptr, nullptr, nullptr);
  png_infop info = png_create_info_struct(png);
  png_set_write_fn(
      png, &out,
      [](png_structp p, png_bytep data, size_t n) {
        static_cast<std::string*>(png_get_io_ptr(p))->append(reinterpret_cast<char*>(data), n);
      },
      nullptr);
  png_set_IHDR(png, info, static_cast<png_uint_32>(gray.cols), static_cast<png_uint_32>(gray.rows),
               8, PNG_COLOR_TYPE_GRAY, PNG_INTERLACE_ADAM7, PNG_COMPRESSION_TYPE_DEFAULT,
               PNG_FILTER_TYPE_DEFAULT);
  std::vector<png_bytep> rows;
  for (int y = 0; y < gray.rows; ++y) rows.push_back(const_cast<png_bytep>(gray.ptr(y)));
  png_set_rows(png, info, rows.data());
  png_write_png(png, info, PNG_TRANSFORM_IDENTITY, nullptr);
  png_destroy_write_struct(&png, &info);
  return out;
}

// The PNG decoder (libpng, gray output) gives OpenCV's pixels: gray, gray with alpha, a palette,
// RGB, RGBA, 16-bit gray and colour, interlaced.
TEST(FrameDecoderTest, PngPixelsAreOpenCvsGrayPixels) {
  std::vector<std::pair<std::string, std::string>> cases;
  for (const char* name : {"box.png", "mask.png", "imageTextN.png", "graf1.png", "cards.png"}) {
    cases.emplace_back(name, ReadDataFile(name));
  }
  const cv::Mat box = LoadGray("box.png");
  cv::Mat deep_gray, deep_color;
  box.convertTo(deep_gray, CV_16U, 257);
  cv::imread(std::string(IAMRI_DATA_DIR) + "/graf1.png", cv::IMREAD_COLOR)
      .convertTo(deep_color, CV_16U, 257.5);
  cases.emplace_back("16-bit gray", Encode(".png", deep_gray));
  cases.emplace_back("16-bit colour", Encode(".png", deep_color));
  cases.emplace_back("interlaced", InterlacedPng(box));
  for (const auto& [name, bytes] : cases) {
    ASSERT_FALSE(bytes.empty()) << name;
    const cv::Mat expected = cv::imdecode(
        cv::Mat(1, static_cast<int>(bytes.size()), CV_8UC1, const_cast<char*>(bytes.data())),
        cv::IMREAD_GRAYSCALE);
    const absl::StatusOr<cv::Mat> decoded = Decode(bytes);
    ASSERT_TRUE(decoded.ok()) << name << ": " << decoded.status();
    ASSERT_EQ(decoded->size(), expected.size()) << name;
    EXPECT_EQ(cv::countNonZero(*decoded != expected), 0) << name;
  }
}

// Issue 38 row 12: a PNG whose image data is corrupt (a byte of its IDAT changed) is refused
// with libpng's reason in the call's error, and nothing is written to stderr (under OpenCV,
// libpng wrote "libpng error: bad adaptive filter value" there, outside the log's lines, and
// the call's error said only "truncated or corrupt data").
TEST(FrameDecoderTest, ACorruptPngSaysWhyInTheCallsErrorNotOnStderr) {
  std::string bytes = Encode(".png", LoadGray("box.png"));
  const size_t idat = bytes.find("IDAT");
  ASSERT_NE(idat, std::string::npos);
  bytes[idat + 4 + 100] ^= 0x55;
  ::testing::internal::CaptureStderr();
  const absl::StatusOr<cv::Mat> decoded = Decode(bytes);
  const std::string written = ::testing::internal::GetCapturedStderr();
  EXPECT_EQ(decoded.status().code(), absl::StatusCode::kInvalidArgument);
  const std::string prefix = "could not decode the PNG image: ";
  EXPECT_TRUE(absl::StartsWith(decoded.status().message(), prefix)) << decoded.status();
  EXPECT_GT(decoded.status().message().size(), prefix.size()) << decoded.status();
  EXPECT_EQ(written, "");
}

// An APP1 Exif segment holding only the orientation tag (0x0112) with `orientation`.
std::string ExifOrientationSegment(uint16_t orientation) {
  std::string tiff("II*\0\x08\0\0\0", 8);
  tiff += std::string("\x01\0", 2);                                   // One IFD entry.
  tiff += std::string("\x12\x01\x03\0\x01\0\0\0", 8);                 // Orientation, SHORT, 1.
  tiff += std::string(1, static_cast<char>(orientation)) + std::string(3, '\0');
  tiff += std::string(4, '\0');                                       // No next IFD.
  const std::string payload = std::string("Exif\0\0", 6) + tiff;
  const size_t length = payload.size() + 2;
  return std::string("\xff\xe1", 2) + static_cast<char>(length >> 8) +
         static_cast<char>(length & 0xff) + payload;
}

// Probe: a phone JPEG with EXIF orientation 6 was refused (OpenCV rotated it, and the size check
// then called it inconsistent). Orientation is ignored: the stored pixels, as for templates.
TEST(FrameDecoderTest, IgnoresExifOrientation) {
  const cv::Mat box = LoadGray("box.png");
  ASSERT_NE(box.cols, box.rows);
  const std::string plain = Encode(".jpg", box);
  const std::string rotated = plain.substr(0, 2) + ExifOrientationSegment(6) + plain.substr(2);
  const absl::StatusOr<cv::Mat> a = Decode(plain);
  const absl::StatusOr<cv::Mat> b = Decode(rotated);
  ASSERT_TRUE(a.ok()) << a.status();
  ASSERT_TRUE(b.ok()) << b.status();
  ASSERT_EQ(b->size(), box.size());
  EXPECT_EQ(cv::countNonZero(*a != *b), 0);
}

// A little-endian, uncompressed, 8-bit gray TIFF of one strip whose directory holds `entries`
// (tag, value; LONG values) and then the strip entries, in that order; pixels all 0.
std::string Tiff(const std::vector<std::pair<uint16_t, uint32_t>>& entries, uint32_t width,
                 uint32_t height) {
  std::vector<std::pair<uint16_t, uint32_t>> all = entries;
  const uint32_t count = static_cast<uint32_t>(all.size()) + 6;
  const uint32_t pixels_at = 8 + 2 + count * 12 + 4;
  for (const auto& entry : std::vector<std::pair<uint16_t, uint32_t>>{
           {258, 8}, {259, 1}, {262, 1}, {273, pixels_at}, {278, height}, {279, width * height}}) {
    all.push_back(entry);
  }
  auto u16 = [](uint32_t v) {
    return std::string{static_cast<char>(v), static_cast<char>(v >> 8)};
  };
  auto u32 = [&](uint32_t v) { return u16(v & 0xffff) + u16(v >> 16); };
  std::string out = std::string("II*\0", 4) + u32(8) + u16(count);
  for (const auto& [tag, value] : all) out += u16(tag) + u16(4) + u32(1) + u32(value);
  out += u32(0);
  return out + std::string(std::min<uint32_t>(width * height, 1 << 20), '\0');
}

// Probe: a TIFF whose first size says 100 x 100 and a duplicated tag 30000 x 30000 was decoded in
// full (4.4 GB). The size checked is now the one libtiff, which decodes it, reads.
TEST(FrameDecoderTest, ChecksTheTiffSizeLibtiffReads) {
  constexpr int64_t kLimit = 1'000'000;
  const std::string good = Tiff({{256, 100}, {257, 100}}, 100, 100);
  const absl::StatusOr<cv::Mat> plain = Decode(good, kLimit);
  ASSERT_TRUE(plain.ok()) << plain.status();
  EXPECT_EQ(plain->size(), cv::Size(100, 100));
  for (const auto& entries : std::vector<std::vector<std::pair<uint16_t, uint32_t>>>{
           {{256, 100}, {257, 100}, {256, 8000}, {257, 8000}},
           {{256, 8000}, {257, 8000}, {256, 100}, {257, 100}}}) {
    const absl::StatusOr<ImageHeader> header = ReadImageHeader(Tiff(entries, 100, 100));
    const absl::StatusOr<cv::Mat> decoded = Decode(Tiff(entries, 100, 100), kLimit);
    if (header.ok() && header->width * header->height <= kLimit) {
      // What was checked is what OpenCV (libtiff) decodes.
      ASSERT_TRUE(decoded.ok()) << decoded.status();
      EXPECT_EQ(decoded->cols, header->width);
    } else {
      EXPECT_EQ(decoded.status().code(), absl::StatusCode::kInvalidArgument);
      EXPECT_EQ(decoded.status().message().find("decoded to"), std::string::npos)
          << decoded.status();
    }
  }
  // A strip of 1 x 8000000 rows claimed for a 1 x 100 image is clipped by the image; a tile
  // larger than the limit is refused before libtiff allocates it.
  const std::string tiled = Tiff({{256, 100}, {257, 100}, {322, 4096}, {323, 4096}}, 100, 100);
  const absl::StatusOr<cv::Mat> tile = Decode(tiled, kLimit);
  EXPECT_EQ(tile.status().code(), absl::StatusCode::kInvalidArgument);
}

// Probe: a 39 KB PNG of 6324 x 6324 zeros passed the 40 MP default (3.6 s of CPU). The default is
// a 3840 x 2160 camera frame now.
TEST(FrameDecoderTest, DefaultLimitIsACameraFrame) {
  EXPECT_EQ(DecodeLimits().max_pixels, 3840 * 2160);
  const cv::Mat zeros(6324, 6324, CV_8UC1, cv::Scalar(0));
  const absl::StatusOr<cv::Mat> decoded = Decode(Encode(".png", zeros));
  EXPECT_EQ(decoded.status().code(), absl::StatusCode::kInvalidArgument);
  EXPECT_NE(decoded.status().message().find("exceeds the limit"), std::string::npos);
}

TEST(FrameDecoderTest, WrapsRawPixelsWithStride) {
  constexpr int kWidth = 5, kHeight = 3, kStride = 8;
  std::string data(kStride * kHeight, '\0');
  for (int y = 0; y < kHeight; ++y) {
    for (int x = 0; x < kWidth; ++x) data[y * kStride + x] = static_cast<char>(10 * y + x);
  }
  const RawImageView raw{kWidth, kHeight, kStride, 1, data};
  absl::StatusOr<cv::Mat> image = DecodeImage(raw, DecodeLimits());
  ASSERT_TRUE(image.ok()) << image.status();
  EXPECT_EQ(image->cols, kWidth);
  EXPECT_EQ(image->rows, kHeight);
  EXPECT_EQ(image->at<unsigned char>(2, 4), 24);
  // Without the padding of the last row is accepted too; one byte less is not.
  const RawImageView minimal{kWidth, kHeight, kStride, 1,
                             absl::string_view(data).substr(0, kStride * 2 + kWidth)};
  EXPECT_TRUE(DecodeImage(minimal, DecodeLimits()).ok());
  const RawImageView short_by_one{kWidth, kHeight, kStride, 1,
                                  absl::string_view(data).substr(0, kStride * 2 + kWidth - 1)};
  EXPECT_EQ(DecodeImage(short_by_one, DecodeLimits()).status().code(),
            absl::StatusCode::kInvalidArgument);
}

// `text` written to `path`, its folders made.
void WriteFileAt(const std::string& path, const std::string& text) {
  std::filesystem::create_directories(std::filesystem::path(path).parent_path());
  std::ofstream(path) << text;
}

// --workers 0 under a CPU limit (issue 36 row 2): cgroup v2's cpu.max, the smallest quota on
// the way up; "max" is none.
TEST(CpuQuotaTest, ReadsCgroupV2CpuMax) {
  const std::string root = MakeTempDir("cgroup2");
  WriteFileAt(root + "/kubepods/pod1/cpu.max", "max 100000\n");
  WriteFileAt(root + "/kubepods/pod1/app/cpu.max", "200000 100000\n");
  const std::optional<double> two = CgroupCpuQuota(root, "0::/kubepods/pod1/app\n");
  ASSERT_TRUE(two.has_value());
  EXPECT_DOUBLE_EQ(*two, 2.0);
  EXPECT_EQ(CpusWithin(64, two), 2);
  // An ancestor's smaller quota counts; a fraction of a CPU rounds up.
  WriteFileAt(root + "/kubepods/pod1/cpu.max", "150000 100000\n");
  EXPECT_EQ(CpusWithin(64, CgroupCpuQuota(root, "0::/kubepods/pod1/app\n")), 2);
  WriteFileAt(root + "/kubepods/pod1/cpu.max", "50000 100000\n");
  EXPECT_EQ(CpusWithin(64, CgroupCpuQuota(root, "0::/kubepods/pod1/app\n")), 1);
  // No quota anywhere: every core.
  WriteFileAt(root + "/kubepods/pod1/cpu.max", "max 100000\n");
  WriteFileAt(root + "/kubepods/pod1/app/cpu.max", "max 100000\n");
  EXPECT_FALSE(CgroupCpuQuota(root, "0::/kubepods/pod1/app\n").has_value());
  EXPECT_EQ(CpusWithin(8, std::nullopt), 8);
  // Inside a container (cgroup namespace): /proc shows "/" and the mount's root is the
  // container's cgroup.
  WriteFileAt(root + "/cpu.max", "300000 100000\n");
  EXPECT_EQ(CpusWithin(64, CgroupCpuQuota(root, "0::/\n")), 3);
  // A quota above the cores leaves the cores.
  EXPECT_EQ(CpusWithin(2, CgroupCpuQuota(root, "0::/\n")), 2);
}

// cgroup v1: cpu.cfs_quota_us over cpu.cfs_period_us of the cpu controller's hierarchy
// (mounted as "cpu,cpuacct"); -1 is none.
TEST(CpuQuotaTest, ReadsCgroupV1CfsQuota) {
  const std::string root = MakeTempDir("cgroup1");
  const std::string self =
      "12:memory:/docker/abc\n4:cpu,cpuacct:/docker/abc\n1:name=systemd:/docker/abc\n";
  WriteFileAt(root + "/cpu,cpuacct/docker/abc/cpu.cfs_quota_us", "-1\n");
  WriteFileAt(root + "/cpu,cpuacct/docker/abc/cpu.cfs_period_us", "100000\n");
  EXPECT_FALSE(CgroupCpuQuota(root, self).has_value());
  WriteFileAt(root + "/cpu,cpuacct/docker/abc/cpu.cfs_quota_us", "250000\n");
  const std::optional<double> quota = CgroupCpuQuota(root, self);
  ASSERT_TRUE(quota.has_value());
  EXPECT_DOUBLE_EQ(*quota, 2.5);
  EXPECT_EQ(CpusWithin(16, quota), 3);
  // The memory line's files do not count; malformed files are no quota.
  WriteFileAt(root + "/cpu,cpuacct/docker/abc/cpu.cfs_quota_us", "lots\n");
  EXPECT_FALSE(CgroupCpuQuota(root, self).has_value());
  EXPECT_FALSE(CgroupCpuQuota(root, "").has_value());
}


// Ids of the templates an index snapshot holds, in its order.
std::vector<std::string> IndexIds(const iamri::TemplateIndex& index) {
  std::vector<std::string> ids;
  for (const auto& t : index.templates()) ids.push_back(t->id);
  return ids;
}

TEST(TemplateRegistryTest, IndexFollowsRegistrationsAndOldSnapshotsStayIntact) {
  // The index's vote even for two templates (by default it is consulted from 32 on), with a
  // radius at which graf's chance matches on the frame below hold no cluster (at the default
  // 64 bits, with only two templates, they do): the identified count then shows the index
  // decided.
  iamri::IdentifierOptions options;
  options.index.min_templates = 1;
  options.index.max_distance = 48;
  absl::StatusOr<iamri::Identifier> identifier = iamri::Identifier::Create(options);
  ASSERT_TRUE(identifier.ok()) << identifier.status();
  auto store = SqliteTemplateStore::Open(MakeTempDir("registry"));
  ASSERT_TRUE(store.ok()) << store.status();
  auto registry = TemplateRegistry::Create({}, &*identifier, store->get());
  ASSERT_TRUE(registry.ok()) << registry.status();
  const std::shared_ptr<const iamri::TemplateIndex> empty = (*registry)->Index();
  ASSERT_NE(empty, nullptr);
  EXPECT_TRUE(empty->templates().empty());

  const cv::Mat box = LoadGray("box.png");
  cv::Mat graf;
  cv::resize(LoadGray("graf1.png"), graf, cv::Size(400, 320));
  TemplateSpec params;
  params.id = "graf";
  params.image = graf;
  ASSERT_TRUE((*registry)->Register(params).ok());
  params.id = "box";
  params.image = box;
  ASSERT_TRUE((*registry)->Register(params).ok());
  const std::shared_ptr<const iamri::TemplateIndex> both = (*registry)->Index();
  EXPECT_EQ(IndexIds(*both), (std::vector<std::string>{"box", "graf"}));  // Id order.
  EXPECT_TRUE(empty->templates().empty());

  // Identify over every registered template goes through the index and finds the box.
  const IdentificationEngine engine(&*identifier, registry->get(), DecodeLimits());
  const SyntheticFrame frame = WarpIntoCanvas(box, cv::Size(848, 800), 20.0, 1.0, {400, 380});
  const std::string png = EncodePng(frame.image);
  absl::StatusOr<iamri::IdentifyResult> found =
      engine.Run(EncodedImageView{png}, {}, iamri::IdentifyOptions(),
                 [] { return absl::OkStatus(); });
  ASSERT_TRUE(found.ok()) << found.status();
  ASSERT_EQ(found->detections.size(), 1u);
  EXPECT_EQ(found->detections[0].template_id, "box");
  EXPECT_EQ(found->identified_templates, 1);

  // Replacing a template puts its new version into a new index; deleting removes it.
  params.overwrite = true;
  ASSERT_TRUE((*registry)->Register(params).ok());
  const std::shared_ptr<const iamri::TemplateIndex> replaced = (*registry)->Index();
  EXPECT_EQ(IndexIds(*replaced), (std::vector<std::string>{"box", "graf"}));
  EXPECT_NE(replaced->templates()[0], both->templates()[0]);
  EXPECT_EQ(replaced->templates()[1], both->templates()[1]);
  ASSERT_TRUE((*registry)->Delete("graf").ok());
  EXPECT_EQ(IndexIds(*(*registry)->Index()), (std::vector<std::string>{"box"}));
  // The snapshots taken before still hold what they held.
  EXPECT_EQ(IndexIds(*both), (std::vector<std::string>{"box", "graf"}));

  // A registry loaded from the store builds its index at start.
  auto reloaded = TemplateRegistry::Create({}, &*identifier, store->get());
  ASSERT_TRUE(reloaded.ok()) << reloaded.status();
  EXPECT_EQ(IndexIds(*(*reloaded)->Index()), (std::vector<std::string>{"box"}));
}

// An empty continue check (types.h: never stops) is safe in every engine call (issue 36 row 11),
// and the engine answers what the identifier's own Identify answers on the decoded frame
// (row 12: one implementation of a frame's identification).
TEST(IdentificationEngineTest, EmptyContinueCheckAndTheIdentifiersAnswer) {
  absl::StatusOr<iamri::Identifier> identifier = iamri::Identifier::Create({});
  ASSERT_TRUE(identifier.ok()) << identifier.status();
  auto store = SqliteTemplateStore::Open(MakeTempDir("empty_check"));
  ASSERT_TRUE(store.ok()) << store.status();
  auto registry = TemplateRegistry::Create({}, &*identifier, store->get());
  ASSERT_TRUE(registry.ok()) << registry.status();
  const cv::Mat box = LoadGray("box.png");
  TemplateSpec spec;
  spec.id = "box";
  spec.image = box;
  ASSERT_TRUE((*registry)->Register(spec).ok());
  const IdentificationEngine engine(&*identifier, registry->get(), DecodeLimits());
  const SyntheticFrame frame = WarpIntoCanvas(box, cv::Size(640, 480), 15.0, 0.9, {320, 240});
  const std::string png = EncodePng(frame.image);
  const absl::StatusOr<iamri::IdentifyResult> found =
      engine.Run(EncodedImageView{png}, Targets{{"box"}, {}}, iamri::IdentifyOptions(),
                 iamri::ContinueCheck());
  ASSERT_TRUE(found.ok()) << found.status();
  ASSERT_EQ(found->detections.size(), 1u);
  EXPECT_GT(found->timings.decode_ms, 0.0);
  auto held = (*registry)->Resolve({"box"});
  ASSERT_TRUE(held.ok());
  const iamri::Template* templates[] = {held->front()->prepared.get()};
  const absl::StatusOr<iamri::IdentifyResult> direct =
      identifier->Identify(frame.image, templates, iamri::IdentifyOptions());
  ASSERT_TRUE(direct.ok()) << direct.status();
  ASSERT_EQ(direct->detections.size(), 1u);
  EXPECT_EQ(cv::norm(found->detections[0].homography, direct->detections[0].homography,
                     cv::NORM_INF),
            0.0);
  EXPECT_EQ(found->frame_features, direct->frame_features);
  // Tracked, and with every registered template (the index).
  auto tracker = engine.NewTracker(iamri::TrackerOptions());
  ASSERT_TRUE(tracker.ok()) << tracker.status();
  const absl::StatusOr<iamri::TrackedFrame> tracked =
      engine.RunTracked(EncodedImageView{png}, {}, iamri::IdentifyOptions(),
                        iamri::ContinueCheck(), tracker->get());
  ASSERT_TRUE(tracked.ok()) << tracked.status();
  EXPECT_EQ(tracked->result.detections.size(), 1u);
}

// An engine that splits frames over a pool's idle workers (Server::Options::split_frames)
// answers a frame from a job exactly as one without: same detections, same homographies.
TEST(IdentificationEngineTest, FramesSplitOverIdleWorkersGetTheSameAnswer) {
  absl::StatusOr<iamri::Identifier> identifier = iamri::Identifier::Create({});
  ASSERT_TRUE(identifier.ok()) << identifier.status();
  auto store = SqliteTemplateStore::Open(MakeTempDir("split"));
  ASSERT_TRUE(store.ok()) << store.status();
  auto registry = TemplateRegistry::Create({}, &*identifier, store->get());
  ASSERT_TRUE(registry.ok()) << registry.status();
  const cv::Mat box = LoadGray("box.png");
  cv::Mat graf;
  cv::resize(LoadGray("graf1.png"), graf, cv::Size(400, 320));
  for (const auto& [id, image] : {std::pair<std::string, cv::Mat>{"box", box},
                                  std::pair<std::string, cv::Mat>{"graf", graf}}) {
    TemplateSpec params;
    params.id = id;
    params.image = image;
    ASSERT_TRUE((*registry)->Register(params).ok());
  }
  auto pool = StartPool(2);
  ASSERT_TRUE(pool.ok());
  const IdentificationEngine whole(&*identifier, registry->get(), DecodeLimits());
  const IdentificationEngine split(&*identifier, registry->get(), DecodeLimits(),
                                   (*pool)->AsParallelFor());
  const SyntheticFrame frame = WarpIntoCanvas(box, cv::Size(848, 800), 20.0, 1.0, {400, 380});
  const std::string png = EncodePng(frame.image);
  std::vector<absl::StatusOr<iamri::IdentifyResult>> answers;
  for (const IdentificationEngine* engine : {&whole, &split}) {
    RunAsJob(pool->get(), [&] {
      answers.push_back(engine->Run(EncodedImageView{png}, {}, iamri::IdentifyOptions(),
                                    [] { return absl::OkStatus(); }));
    });
  }
  ASSERT_TRUE(answers[0].ok() && answers[1].ok());
  ASSERT_EQ(answers[0]->detections.size(), 1u);
  ASSERT_EQ(answers[1]->detections.size(), 1u);
  EXPECT_EQ(answers[1]->detections[0].template_id, "box");
  EXPECT_EQ(cv::norm(answers[0]->detections[0].homography, answers[1]->detections[0].homography,
                     cv::NORM_INF),
            0.0);
  EXPECT_EQ(answers[0]->identified_templates, 2);
  EXPECT_EQ(answers[1]->identified_templates, 2);
  (*pool)->Shutdown();
}

}  // namespace
}  // namespace iamri::server::testing
