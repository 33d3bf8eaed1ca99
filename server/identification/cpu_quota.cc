#include "server/identification/cpu_quota.h"

#include <sched.h>

#include <algorithm>
#include <cmath>
#include <cstdint>
#include <fstream>
#include <sstream>
#include <thread>
#include <vector>

#include "absl/strings/numbers.h"
#include "absl/strings/str_split.h"
#include "absl/strings/string_view.h"
#include "absl/strings/strip.h"

namespace iamri::server {
namespace {

// The file's first line, or nullopt when it cannot be read.
std::optional<std::string> FirstLine(const std::string& path) {
  std::ifstream in(path);
  std::string line;
  if (!in || !std::getline(in, line)) return std::nullopt;
  return line;
}

// `path` ("/a/b") and its ancestors up to the root ("/a/b", "/a", ""), as suffixes of a
// cgroup folder.
std::vector<std::string> SelfAndAncestors(absl::string_view path) {
  std::string p(absl::StripSuffix(path, "/"));
  std::vector<std::string> out;
  while (true) {
    out.push_back(p);
    const size_t slash = p.rfind('/');
    if (p.empty() || slash == std::string::npos) break;
    p.resize(slash);
  }
  return out;
}

// CPUs of a v2 cpu.max line: "QUOTA PERIOD" or "max PERIOD".
std::optional<double> ParseCpuMax(absl::string_view line) {
  const std::vector<absl::string_view> parts = absl::StrSplit(line, ' ', absl::SkipWhitespace());
  int64_t quota = 0;
  int64_t period = 0;
  if (parts.size() != 2 || !absl::SimpleAtoi(parts[0], &quota) ||
      !absl::SimpleAtoi(parts[1], &period) || quota <= 0 || period <= 0) {
    return std::nullopt;  // "max", or not a quota.
  }
  return static_cast<double>(quota) / static_cast<double>(period);
}

// CPUs of a v1 cpu folder (cpu.cfs_quota_us -1: none).
std::optional<double> ReadCfsQuota(const std::string& folder) {
  const std::optional<std::string> quota_line = FirstLine(folder + "/cpu.cfs_quota_us");
  const std::optional<std::string> period_line = FirstLine(folder + "/cpu.cfs_period_us");
  int64_t quota = 0;
  int64_t period = 0;
  if (!quota_line || !period_line || !absl::SimpleAtoi(*quota_line, &quota) ||
      !absl::SimpleAtoi(*period_line, &period) || quota <= 0 || period <= 0) {
    return std::nullopt;
  }
  return static_cast<double>(quota) / static_cast<double>(period);
}

std::optional<double> Smaller(std::optional<double> a, std::optional<double> b) {
  if (!a) return b;
  if (!b) return a;
  return std::min(*a, *b);
}

}  // namespace

std::optional<double> CgroupCpuQuota(const std::string& cgroup_root,
                                     const std::string& proc_self_cgroup) {
  std::optional<double> quota;
  // Lines "ID:CONTROLLERS:PATH": "0::PATH" for v2, "N:cpu,cpuacct:PATH" for v1's cpu.
  for (absl::string_view line : absl::StrSplit(proc_self_cgroup, '\n', absl::SkipEmpty())) {
    const std::vector<absl::string_view> fields = absl::StrSplit(line, absl::MaxSplits(':', 2));
    if (fields.size() != 3) continue;
    const absl::string_view controllers = fields[1];
    const absl::string_view path = fields[2];
    // In a container the mount's root is the container's own cgroup, under which the path
    // /proc shows (the host's) may not exist: the ancestors, down to the mount's root, are
    // read too, and folders that do not exist add nothing.
    if (fields[0] == "0" && controllers.empty()) {
      for (const std::string& folder : SelfAndAncestors(path)) {
        const std::optional<std::string> line_max = FirstLine(cgroup_root + folder + "/cpu.max");
        if (line_max) quota = Smaller(quota, ParseCpuMax(*line_max));
      }
      continue;
    }
    const std::vector<absl::string_view> names = absl::StrSplit(controllers, ',');
    if (std::find(names.begin(), names.end(), "cpu") == names.end()) continue;
    // Mounted as the controller list ("cpu,cpuacct") and, on most systems, linked as "cpu".
    for (const std::string& mount : {std::string(controllers), std::string("cpu")}) {
      for (const std::string& folder : SelfAndAncestors(path)) {
        quota = Smaller(quota, ReadCfsQuota(cgroup_root + "/" + mount + folder));
      }
    }
  }
  return quota;
}

int CpusWithin(int cores, std::optional<double> quota) {
  cores = std::max(1, cores);
  if (!quota) return cores;
  return std::clamp(static_cast<int>(std::ceil(*quota - 1e-9)), 1, cores);
}

int AvailableCpus() {
  int cores = static_cast<int>(std::thread::hardware_concurrency());
  cpu_set_t set;
  CPU_ZERO(&set);
  if (sched_getaffinity(0, sizeof(set), &set) == 0) cores = CPU_COUNT(&set);
  std::ostringstream self;
  self << std::ifstream("/proc/self/cgroup").rdbuf();
  return CpusWithin(cores, CgroupCpuQuota("/sys/fs/cgroup", self.str()));
}

}  // namespace iamri::server
