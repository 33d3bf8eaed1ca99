// `iamri batch`: every image of folders and files through BatchIdentify, with progress on
// stderr, JSON Lines results (completion order) and a summary.
#include <unistd.h>

#include <algorithm>
#include <chrono>
#include <cstdio>
#include <fstream>
#include <iostream>
#include <map>
#include <opencv2/imgcodecs.hpp>
#include <optional>
#include <thread>
#include <utility>
#include <vector>

#include "absl/strings/str_cat.h"
#include "absl/strings/str_format.h"
#include "absl/synchronization/mutex.h"
#include "absl/time/clock.h"
#include "absl/time/time.h"
#include "client/annotate.h"
#include "client/cli_common.h"
#include "client/commands.h"
#include "client/json.h"
#include "client/offline_identify.h"
#include "core/timing.h"

namespace iamri::cli {
namespace {

constexpr char kBatchUsage[] =
    "usage: iamri batch [--server HOST:PORT] [--jobs N] [--out results.jsonl] [--annotate DIR]\n"
    "                   [--template-id ID ...] [--max-instances N] [--deadline SECONDS]\n"
    "                   [--camera [fisheye:]fx,fy,cx,cy[,k...] | --camera-file YAML]\n"
    "                   [--module-id ID ...] [--camera-mount r11,...,r33,tx,ty,tz]\n"
    "                   DIR|FILES...\n"
    "  Every image file of each folder (recursively) and every named file, through the server's\n"
    "  BatchIdentify. One JSON line per frame (completion order) on --out or stdout; progress\n"
    "  and the summary on stderr. --jobs N: frames in flight at once (default 4; the server\n"
    "  also caps how many of one batch it runs in parallel). Ctrl-C stops sending and keeps\n"
    "  the answers of the frames in flight; a second Ctrl-C abandons them.\n";

// Redraw period of the progress bar on a terminal, and of the Ctrl-C checks.
constexpr absl::Duration kProgressTick = absl::Milliseconds(200);
// Period of the plain progress lines when stderr is not a terminal.
constexpr absl::Duration kPlainPeriod = absl::Seconds(2);
constexpr int kBarWidth = 30;  // Characters.

struct BatchArgs {
  GlobalFlags flags;
  int jobs = 4;              // Frames in flight at once (sent and not yet answered).
  std::string out_path;      // Empty: stdout.
  std::string annotate_dir;  // Empty: no pictures.
  client::IdentifyOptions identify;
  std::vector<std::string> inputs;
};

// State shared by the writer, reader and progress threads; all under mu_.
class BatchState {
 public:
  BatchState(std::vector<std::string> files, std::ostream* out)
      : files_(std::move(files)), out_(out), sent_at_(files_.size()) {}

  const std::vector<std::string>& files() const { return files_; }

  void MarkSent(size_t index) {
    absl::MutexLock lock(&mu_);
    sent_at_[index] = Clock::now();
  }

  // One answered frame (or a local read error); writes its JSON line.
  void Record(size_t index, const absl::Status& status, const IdentifyResult* result) {
    absl::MutexLock lock(&mu_);
    const std::string& path = files_[index];
    if (status.ok()) {
      latency_.Add(
          MillisecondsSince(sent_at_[index]));
      std::map<std::string, int> per_template;
      for (const Detection& d : result->detections) ++per_template[d.template_id];
      for (const auto& [id, n] : per_template) {
        ++frames_with_[id];
        detections_[id] += n;
      }
      *out_ << FrameResultJson(path, *result) << "\n";
    } else {
      errors_.push_back(absl::StrCat(path, ": ", status.message()));
      *out_ << FrameErrorJson(path, std::string(status.message())) << "\n";
    }
    out_->flush();
    ++done_;
  }

  void CallFailed(const std::string& line) {
    absl::MutexLock lock(&mu_);
    call_errors_.push_back(line);
  }

  // The call Cancel() cancels; nullptr when there is none.
  void SetStream(client::Stream* stream) {
    absl::MutexLock lock(&mu_);
    stream_ = stream;
  }
  void Cancel() {
    absl::MutexLock lock(&mu_);
    if (stream_ != nullptr) stream_->Cancel();
  }

  void Finish() {
    absl::MutexLock lock(&mu_);
    finished_ = true;
  }
  // Waits up to `period`; true once Finish() was called.
  bool WaitFinished(absl::Duration period) {
    absl::MutexLock lock(&mu_);
    return mu_.AwaitWithTimeout(absl::Condition(&finished_), period);
  }

  // "[#####.....] 12/40 frames  3.1 frames/s  ETA 9 s" (no newline).
  std::string Progress(bool bar, double elapsed_s) const {
    absl::MutexLock lock(&mu_);
    const size_t total = files_.size();
    const double rate = elapsed_s > 0.0 ? done_ / elapsed_s : 0.0;
    std::string line;
    if (bar) {
      const int filled = total == 0 ? kBarWidth : static_cast<int>(kBarWidth * done_ / total);
      line =
          absl::StrCat("[", std::string(filled, '#'), std::string(kBarWidth - filled, '.'), "] ");
    }
    absl::StrAppendFormat(&line, "%d/%d frames  %.1f frames/s", done_, total, rate);
    if (rate > 0.0 && done_ < total) {
      absl::StrAppendFormat(&line, "  ETA %.0f s", (total - done_) / rate);
    }
    if (!errors_.empty()) absl::StrAppendFormat(&line, "  %d error(s)", errors_.size());
    return line;
  }

  // Prints the summary; returns the exit code.
  int Summarize(double elapsed_s, bool interrupted, const std::string& out_name,
                std::ostream& err) const {
    absl::MutexLock lock(&mu_);
    const size_t total = files_.size();
    err << absl::StrFormat(
        "batch: %d of %d frames answered in %.1f s (%.1f frames/s), %d error(s)\n", done_, total,
        elapsed_s, elapsed_s > 0.0 ? done_ / elapsed_s : 0.0, errors_.size());
    if (frames_with_.empty()) err << "  found: nothing\n";
    for (const auto& [id, frames] : frames_with_) {
      err << absl::StrFormat("  found: %s in %d frame(s), %d detection(s)\n", id, frames,
                             detections_.at(id));
    }
    err << "  latency (send to answer): " << latency_.Summary() << "\n";
    if (!errors_.empty()) {
      err << "  errors:\n";
      for (const std::string& e : errors_) err << "    " << e << "\n";
    }
    for (const std::string& e : call_errors_) err << "iamri: batch: " << e << "\n";
    if (interrupted) {
      err << absl::StrFormat(
          "interrupted: %d frame(s) not answered; the answers so far are in %s\n", total - done_,
          out_name);
    }
    const bool ok = done_ == total && errors_.empty() && call_errors_.empty() && !interrupted;
    return ok ? kExitOk : kExitFailed;
  }

 private:
  const std::vector<std::string> files_;
  mutable absl::Mutex mu_;
  std::ostream* out_ ABSL_GUARDED_BY(mu_);
  std::vector<Clock::time_point> sent_at_ ABSL_GUARDED_BY(mu_);
  size_t done_ ABSL_GUARDED_BY(mu_) = 0;
  LatencyStats latency_ ABSL_GUARDED_BY(mu_);
  std::map<std::string, int> frames_with_ ABSL_GUARDED_BY(mu_);
  std::map<std::string, int> detections_ ABSL_GUARDED_BY(mu_);
  std::vector<std::string> errors_ ABSL_GUARDED_BY(mu_);
  std::vector<std::string> call_errors_ ABSL_GUARDED_BY(mu_);
  client::Stream* stream_ ABSL_GUARDED_BY(mu_) = nullptr;
  bool finished_ ABSL_GUARDED_BY(mu_) = false;
};

void WriteAnnotation(const BatchArgs& args, size_t index, const std::string& path,
                     const IdentifyResult& result) {
  absl::StatusOr<std::string> bytes = ReadFileBytes(path);
  cv::Mat frame;
  if (bytes.ok()) {
    frame = DecodeImageBytes(*bytes, cv::IMREAD_COLOR);
  }
  const absl::Status written =
      frame.empty() ? absl::InvalidArgumentError(DescribeUnreadable(path))
                    : WritePng(AnnotationPath(args.annotate_dir, path, static_cast<int>(index)),
                               AnnotateFrame(frame, result.detections, args.identify.camera));
  if (!written.ok()) std::cerr << "\niamri: annotate: " << written.message() << "\n";
}

// A frame the server refused with RESOURCE_EXHAUSTED (its queue was full) is sent again after
// kResendBackoff, doubled per refusal up to kMaxResendBackoff, at most kMaxResends times; then
// the refusal is its answer.
constexpr absl::Duration kResendBackoff = absl::Milliseconds(50);
constexpr absl::Duration kMaxResendBackoff = absl::Seconds(1);
constexpr int kMaxResends = 20;

// What the writer sends next: frames refused earlier (once their backoff passed) before new
// ones, at most args.jobs in flight. Shared by the writer and the reader thread.
class SendQueue {
 public:
  SendQueue(size_t files, int jobs) : files_(files), jobs_(jobs), resends_(files, 0) {}

  // Blocks until a frame may be sent (its index), or nullopt: everything was sent and
  // answered, the call ended, or Ctrl-C.
  std::optional<size_t> Next() {
    absl::MutexLock lock(&mu_);
    for (;;) {
      if (ended_ || Interrupts() > 0) return std::nullopt;
      const absl::Time now = absl::Now();
      if (in_flight_ < jobs_) {
        for (auto it = waiting_.begin(); it != waiting_.end(); ++it) {
          if (it->second <= now) {
            const size_t index = it->first;
            waiting_.erase(it);
            ++in_flight_;
            return index;
          }
        }
        if (next_ < files_) {
          ++in_flight_;
          return next_++;
        }
      }
      if (next_ == files_ && waiting_.empty() && in_flight_ == 0) return std::nullopt;
      mu_.AwaitWithTimeout(absl::Condition(&changed_), kResendBackoff);
      changed_ = false;
    }
  }

  // The frame at `index` left flight (answered, or not sent). True when it is to be sent again
  // (`status` is RESOURCE_EXHAUSTED and resends are left): nothing is to be recorded then.
  bool Done(size_t index, const absl::Status& status) {
    absl::MutexLock lock(&mu_);
    --in_flight_;
    changed_ = true;
    if (!absl::IsResourceExhausted(status) || index >= files_ || resends_[index] >= kMaxResends) {
      return false;
    }
    const absl::Duration backoff =
        std::min(kMaxResendBackoff, kResendBackoff * (1 << std::min(resends_[index], 10)));
    waiting_.emplace_back(index, absl::Now() + backoff);
    ++resends_[index];
    return true;
  }

  // The call ended (the server closed it): the writer stops waiting for room.
  void End() {
    absl::MutexLock lock(&mu_);
    ended_ = true;
    changed_ = true;
  }

 private:
  const size_t files_;
  const int jobs_;
  absl::Mutex mu_;
  size_t next_ ABSL_GUARDED_BY(mu_) = 0;
  int in_flight_ ABSL_GUARDED_BY(mu_) = 0;
  bool ended_ ABSL_GUARDED_BY(mu_) = false;
  bool changed_ ABSL_GUARDED_BY(mu_) = false;
  std::vector<int> resends_ ABSL_GUARDED_BY(mu_);
  std::vector<std::pair<size_t, absl::Time>> waiting_ ABSL_GUARDED_BY(mu_);  // Index, not before.
};

// The BatchIdentify call: a writer thread keeps at most args.jobs frames in flight (so that
// Ctrl-C stops soon and latencies are not queueing in buffers); this thread reads the answers.
void RunBatchCall(const BatchArgs& args, client::Client& client, BatchState& state) {
  client::StreamOptions options;
  if (args.flags.deadline_given) options.deadline = args.flags.deadline;
  absl::StatusOr<std::unique_ptr<client::Stream>> stream = client.OpenBatch(options);
  if (!stream.ok()) {
    state.CallFailed(Explain(stream.status(), args.flags.server));
    return;
  }
  state.SetStream(stream->get());
  SendQueue queue(state.files().size(), args.jobs);
  std::thread writer([&] {
    while (std::optional<size_t> i = queue.Next()) {
      absl::StatusOr<std::string> bytes = ReadFileBytes(state.files()[*i]);
      state.MarkSent(*i);
      if (!bytes.ok()) {
        queue.Done(*i, bytes.status());
        state.Record(*i, bytes.status(), nullptr);
        continue;
      }
      if (!(*stream)->Write(*i, client::Frame::Encoded(*std::move(bytes)), args.identify).ok()) {
        break;
      }
    }
    (*stream)->WritesDone().IgnoreError();
  });
  while (std::optional<client::FrameOutcome> outcome = (*stream)->Read()) {
    const size_t index = static_cast<size_t>(outcome->frame_id);
    if (queue.Done(index, outcome->status) || index >= state.files().size()) continue;
    state.Record(index, outcome->status, &outcome->result);
    if (outcome->status.ok() && !args.annotate_dir.empty()) {
      WriteAnnotation(args, index, state.files()[index], outcome->result);
    }
  }
  queue.End();  // Frames not sent yet never will be: the writer must not wait for room.
  writer.join();
  const absl::Status finished = (*stream)->Finish();
  state.SetStream(nullptr);
  if (!finished.ok() && Interrupts() < 2) {
    state.CallFailed(Explain(finished, args.flags.server));
  }
}

// Parses the command line into `args`; an exit code when the command ends here (usage, --help).
std::optional<int> ParseBatchArgs(const std::vector<std::string>& argv, BatchArgs* args) {
  args->flags = DefaultGlobalFlags();
  ArgReader reader(argv);
  while (!reader.Done()) {
    const std::string& arg = reader.Next();
    if (reader.Global(arg, &args->flags) || reader.IdentifyOption(arg, &args->identify)) continue;
    if (arg == "--jobs") {
      reader.IntValue(arg, 1, &args->jobs);
    } else if (arg == "--out") {
      reader.Value(arg, &args->out_path);
    } else if (arg == "--annotate") {
      reader.Value(arg, &args->annotate_dir);
    } else if (arg == "--help" || arg == "-h") {
      std::cout << kBatchUsage;
      return kExitOk;
    } else if (IsOption(arg)) {
      reader.Fail("unknown option " + arg);
    } else {
      args->inputs.push_back(arg);
    }
  }
  if (!reader.error().empty()) return UsageError(reader.error(), kBatchUsage);
  if (args->inputs.empty()) return UsageError("batch needs folders or files", kBatchUsage);
  args->identify.include_inlier_pairs = !args->annotate_dir.empty();
  return std::nullopt;
}

// Progress thread: a bar on a terminal, a line per kPlainPeriod otherwise, until the batch ends;
// the first Ctrl-C is announced, the second cancels the call.
void ShowProgress(BatchState* state, Clock::time_point start) {
  const bool tty = isatty(STDERR_FILENO) != 0;
  auto elapsed_s = [&] { return MillisecondsSince(start) / 1000.0; };
  bool told = false;
  Clock::time_point last_plain = Clock::now();
  while (!state->WaitFinished(kProgressTick)) {
    const int interrupts = Interrupts();
    if (interrupts > 0 && !told) {
      told = true;
      std::cerr << (tty ? "\n" : "")
                << "iamri: interrupted: finishing the frames in flight (Ctrl-C again to "
                   "abandon them)\n";
    }
    if (interrupts > 1) state->Cancel();
    if (tty) {
      std::cerr << "\r" << state->Progress(true, elapsed_s()) << "\033[K" << std::flush;
    } else if (Clock::now() - last_plain >= absl::ToChronoNanoseconds(kPlainPeriod)) {
      last_plain = Clock::now();
      std::cerr << "progress: " << state->Progress(false, elapsed_s()) << "\n";
    }
  }
  if (tty) std::cerr << "\r" << state->Progress(true, elapsed_s()) << "\033[K\n";
}

}  // namespace

int RunBatch(const std::vector<std::string>& argv) {
  BatchArgs args;
  if (std::optional<int> exit_code = ParseBatchArgs(argv, &args)) return *exit_code;
  absl::StatusOr<std::vector<std::string>> files = CollectImages(args.inputs);
  if (!files.ok()) {
    std::cerr << "iamri: batch: " << files.status().message() << "\n";
    return kExitFailed;
  }
  if (files->empty()) {
    std::cerr << "iamri: batch: no image files in " << args.inputs.front()
              << " (looked for .png, .jpg, .bmp, .tif, .webp, .pgm, .ppm, ...)\n";
    return kExitFailed;
  }
  std::ofstream out_file;
  if (!args.out_path.empty()) {
    out_file.open(args.out_path, std::ios::trunc);
    if (!out_file) {
      std::cerr << "iamri: batch: cannot write " << args.out_path
                << "; check that its folder exists and is writable\n";
      return kExitFailed;
    }
  }
  std::unique_ptr<client::Client> client = ConnectOrReport(args.flags, std::cerr);
  if (client == nullptr) return kExitFailed;
  // Fail early with one line when nobody is listening, before any progress is drawn.
  if (absl::StatusOr<client::ServingStatus> health = client->Health(); !health.ok()) {
    std::cerr << "iamri: batch: " << Explain(health.status(), args.flags.server) << "\n";
    return ExitCodeFor(health.status());
  }

  BatchState state(*std::move(files), args.out_path.empty() ? &std::cout : &out_file);
  const Clock::time_point start = Clock::now();
  InstallInterruptHandler();
  std::thread progress(ShowProgress, &state, start);
  RunBatchCall(args, *client, state);
  state.Finish();
  progress.join();
  const bool interrupted = Interrupts() > 0;
  RestoreInterruptHandler();
  return state.Summarize(MillisecondsSince(start) / 1000.0, interrupted,
                         args.out_path.empty() ? "the output above" : args.out_path, std::cerr);
}

}  // namespace iamri::cli
