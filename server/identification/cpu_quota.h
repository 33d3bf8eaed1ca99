// The CPUs the process may use, for --workers 0: the cores it may be scheduled on
// (sched_getaffinity), and fewer when its cgroup's CPU quota allows fewer (a container's CPU
// limit): cgroup v2 `cpu.max` ("QUOTA PERIOD", or "max"), cgroup v1 `cpu.cfs_quota_us` over
// `cpu.cfs_period_us` (-1: none), the smallest quota of the process's cgroup and of its
// ancestors, rounded up to whole CPUs.
//
// Thread-safety: stateless functions.
#ifndef IAMRI_SERVER_IDENTIFICATION_CPU_QUOTA_H_
#define IAMRI_SERVER_IDENTIFICATION_CPU_QUOTA_H_

#include <optional>
#include <string>

namespace iamri::server {

// The CPU quota (CPUs, fractional) of the cgroup the process is in, read from the cgroup
// filesystem mounted at `cgroup_root` (/sys/fs/cgroup) for a process whose /proc/self/cgroup
// reads `proc_self_cgroup`; nullopt when no cgroup on the way up to the root has a quota (or
// the files are missing or malformed).
std::optional<double> CgroupCpuQuota(const std::string& cgroup_root,
                                     const std::string& proc_self_cgroup);

// Whole CPUs for `cores` cores under `quota` (rounded up, at least 1, at most `cores`).
int CpusWithin(int cores, std::optional<double> quota);

// The process's CPUs: its affinity's cores within the quota of its cgroup (/sys/fs/cgroup).
int AvailableCpus();

}  // namespace iamri::server

#endif  // IAMRI_SERVER_IDENTIFICATION_CPU_QUOTA_H_
