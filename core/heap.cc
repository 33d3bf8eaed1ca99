#include "core/heap.h"

#include <malloc.h>

namespace iamri {

void KeepFreedMemory() {
  mallopt(M_MMAP_THRESHOLD, kMmapThreshold);
  mallopt(M_TRIM_THRESHOLD, kTrimThreshold);
}

int64_t FreedHeapBytes() { return static_cast<int64_t>(mallinfo2().fordblks); }

void ReleaseFreedMemory() { malloc_trim(0); }

void GiveBackOnFree(bool on) {
  mallopt(M_TRIM_THRESHOLD, on ? kGiveBackThreshold : kTrimThreshold);
}

}  // namespace iamri
