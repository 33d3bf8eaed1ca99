// The allocator settings of a process that identifies frame after frame.
#ifndef IAMRI_CORE_HEAP_H_
#define IAMRI_CORE_HEAP_H_

#include <cstdint>

namespace iamri {

// glibc's allocator, process-wide: blocks up to kMmapThreshold come from the heap, and up to
// kTrimThreshold of freed memory stays there (per allocator arena). By default glibc serves
// large blocks by mmap and gives freed memory back to the OS, so the buffers of every frame
// (decoded pixels, the pyramid, the fine features' enlarged level, OpenCV's copies of them:
// several MB) are faulted in anew, a page fault per 4 KiB (15 us each on a virtual machine).
// Measured on this project's 2-core machine: the tracking bench's deferred mode spent 10.4
// instead of 5.5 ms of CPU per tracked frame so, and the offline `iamri identify` 50 instead of
// 41 ms per frame of the tracking sequence. Call once, at the start of such a process (the
// server, the command line's in-process identify, the harness); a library does not call it on
// its own, since it changes the whole process's allocator.
inline constexpr int kMmapThreshold = 32 << 20;  // The largest glibc accepts on 64-bit.
inline constexpr int kTrimThreshold = 128 << 20;
void KeepFreedMemory();

// Freed memory the allocator holds (every arena), bytes; and giving it back to the OS
// (malloc_trim). A server calls the second when it is idle after a burst, so that what a burst
// of large frames left in the heap does not stay resident.
int64_t FreedHeapBytes();
void ReleaseFreedMemory();

// While on, memory is given back to the OS as it is freed (glibc's trim threshold lowered to
// kGiveBackThreshold), the tops of the threads' arenas included, which malloc_trim leaves
// resident: a thread arena's top only shrinks on a free in that arena (of 64 KiB or more) while
// it is above the threshold. Off: kept again as KeepFreedMemory() set. A server turns it on
// while it is idle after a burst (the buffers of the connections gRPC closes then, for one),
// and off when work comes.
inline constexpr int kGiveBackThreshold = 1 << 20;
void GiveBackOnFree(bool on);

}  // namespace iamri

#endif  // IAMRI_CORE_HEAP_H_
