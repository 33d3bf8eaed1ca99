// TSan builds only (IAMRI_SANITIZE=thread): tells ThreadSanitizer about absl::Mutex and
// absl::CondVar. Debian's Abseil is not built with TSan, so its mutexes synchronise through
// atomics and futexes that TSan cannot see, and every ABSL_GUARDED_BY field touched by two
// threads would be reported as a race. The linker (-Wl,--wrap, top-level CMakeLists.txt) sends
// every call our code makes to these functions to the __wrap_ ones here: the real function
// (__real_) between the annotations an Abseil built with TSan makes itself (TSan's mutex
// interface: pre/post lock, pre/post unlock, reader locks, try-locks, destruction). Await and
// CondVar waits release and retake the mutex inside; they are annotated as an unlock around the
// real call and a (writer) lock after it: every Await and CondVar wait of ours holds the writer
// lock. TSan ignores the memory accesses between a pre and a post annotation (its mutex
// interface's contract), which covers the conditions Abseil evaluates inside a lock, an unlock
// or a wait, in whichever thread: they read our guarded fields while the mutex is really held.
//
// Calls made inside Debian's libraries (gRPC's own mutexes) are not redirected: that code is not
// instrumented, so TSan sees neither its accesses nor its synchronisation.
#include <sanitizer/tsan_interface.h>

#include "absl/synchronization/mutex.h"

#define IAMRI_STR2(x) #x
#define IAMRI_STR(x) IAMRI_STR2(x)
#define IAMRI_CAT2(a, b) a##b
#define IAMRI_CAT(a, b) IAMRI_CAT2(a, b)

namespace {

constexpr bool Equal(const char* a, const char* b) {
  return *a == *b && (*a == '\0' || Equal(a + 1, b + 1));
}
static_assert(Equal(IAMRI_STR(ABSL_OPTION_INLINE_NAMESPACE_NAME), "debian3"),
              "the wrapped symbol names are those of Debian 12's Abseil (namespace debian3)");

}  // namespace

namespace {

using Condition = absl::Condition;
using Duration = absl::Duration;
using Time = absl::Time;

void BeforeLock(void* mu, unsigned flags = 0) { __tsan_mutex_pre_lock(mu, flags); }
void AfterLock(void* mu, unsigned flags = 0) { __tsan_mutex_post_lock(mu, flags, 0); }
void BeforeUnlock(void* mu, unsigned flags = 0) { __tsan_mutex_pre_unlock(mu, flags); }
void AfterUnlock(void* mu, unsigned flags = 0) { __tsan_mutex_post_unlock(mu, flags); }
// A wait that releases and retakes the writer lock inside: the unlock spans the real call (so
// that its first evaluation of the condition, with the lock held, is not seen as an unguarded
// read), the lock follows it.
void ReleasedForWait(void* mu) { BeforeUnlock(mu); }
void RetakenAfterWait(void* mu) {
  AfterUnlock(mu);
  BeforeLock(mu);
  AfterLock(mu);
}

}  // namespace

// Mangled names: absl::debian3::Mutex::... and absl::debian3::CondVar::...
#define IAMRI_MUTEX(name) _ZN4absl7debian35Mutex##name
#define IAMRI_CONDVAR(name) _ZN4absl7debian37CondVar##name
#define IAMRI_REAL(sym) IAMRI_CAT(__real_, sym)
#define IAMRI_WRAP(sym) IAMRI_CAT(__wrap_, sym)
// Declares __real_SYM and defines __wrap_SYM(ARGS) { BEFORE; [r =] __real_SYM(NAMES); AFTER }.
#define IAMRI_WRAP_VOID(sym, params, args, before, after) \
  void IAMRI_REAL(sym) params;                            \
  void IAMRI_WRAP(sym) params {                           \
    before;                                               \
    IAMRI_REAL(sym) args;                                 \
    after;                                                \
  }
#define IAMRI_WRAP_BOOL(sym, params, args, before, after) \
  bool IAMRI_REAL(sym) params;                            \
  bool IAMRI_WRAP(sym) params {                           \
    before;                                               \
    const bool r = IAMRI_REAL(sym) args;                  \
    after;                                                \
    return r;                                             \
  }

extern "C" {

IAMRI_WRAP_VOID(IAMRI_MUTEX(4LockEv), (absl::Mutex * mu), (mu), BeforeLock(mu), AfterLock(mu))
IAMRI_WRAP_VOID(IAMRI_MUTEX(6UnlockEv), (absl::Mutex * mu), (mu), BeforeUnlock(mu),
                AfterUnlock(mu))
IAMRI_WRAP_VOID(IAMRI_MUTEX(10ReaderLockEv), (absl::Mutex * mu), (mu),
                BeforeLock(mu, __tsan_mutex_read_lock), AfterLock(mu, __tsan_mutex_read_lock))
IAMRI_WRAP_VOID(IAMRI_MUTEX(12ReaderUnlockEv), (absl::Mutex * mu), (mu),
                BeforeUnlock(mu, __tsan_mutex_read_lock), AfterUnlock(mu, __tsan_mutex_read_lock))
IAMRI_WRAP_BOOL(IAMRI_MUTEX(7TryLockEv), (absl::Mutex * mu), (mu),
                BeforeLock(mu, __tsan_mutex_try_lock),
                __tsan_mutex_post_lock(
                    mu, __tsan_mutex_try_lock | (r ? 0 : __tsan_mutex_try_lock_failed), 0))
IAMRI_WRAP_BOOL(IAMRI_MUTEX(13ReaderTryLockEv), (absl::Mutex * mu), (mu),
                BeforeLock(mu, __tsan_mutex_try_lock | __tsan_mutex_read_lock),
                __tsan_mutex_post_lock(mu,
                                       __tsan_mutex_try_lock | __tsan_mutex_read_lock |
                                           (r ? 0 : __tsan_mutex_try_lock_failed),
                                       0))
IAMRI_WRAP_VOID(IAMRI_MUTEX(8LockWhenERKNS0_9ConditionE),
                (absl::Mutex * mu, const Condition& c), (mu, c), BeforeLock(mu), AfterLock(mu))
IAMRI_WRAP_VOID(IAMRI_MUTEX(14ReaderLockWhenERKNS0_9ConditionE),
                (absl::Mutex * mu, const Condition& c), (mu, c),
                BeforeLock(mu, __tsan_mutex_read_lock), AfterLock(mu, __tsan_mutex_read_lock))
IAMRI_WRAP_BOOL(IAMRI_MUTEX(19LockWhenWithTimeoutERKNS0_9ConditionENS0_8DurationE),
                (absl::Mutex * mu, const Condition& c, Duration d), (mu, c, d), BeforeLock(mu),
                AfterLock(mu))
IAMRI_WRAP_BOOL(IAMRI_MUTEX(20LockWhenWithDeadlineERKNS0_9ConditionENS0_4TimeE),
                (absl::Mutex * mu, const Condition& c, Time t), (mu, c, t), BeforeLock(mu),
                AfterLock(mu))
IAMRI_WRAP_VOID(IAMRI_MUTEX(5AwaitERKNS0_9ConditionE), (absl::Mutex * mu, const Condition& c),
                (mu, c), ReleasedForWait(mu), RetakenAfterWait(mu))
IAMRI_WRAP_BOOL(IAMRI_MUTEX(16AwaitWithTimeoutERKNS0_9ConditionENS0_8DurationE),
                (absl::Mutex * mu, const Condition& c, Duration d), (mu, c, d),
                ReleasedForWait(mu), RetakenAfterWait(mu))
IAMRI_WRAP_BOOL(IAMRI_MUTEX(17AwaitWithDeadlineERKNS0_9ConditionENS0_4TimeE),
                (absl::Mutex * mu, const Condition& c, Time t), (mu, c, t),
                ReleasedForWait(mu), RetakenAfterWait(mu))
IAMRI_WRAP_VOID(IAMRI_MUTEX(D1Ev), (absl::Mutex * mu), (mu), __tsan_mutex_destroy(mu, 0), )
IAMRI_WRAP_VOID(IAMRI_MUTEX(D2Ev), (absl::Mutex * mu), (mu), __tsan_mutex_destroy(mu, 0), )
IAMRI_WRAP_VOID(IAMRI_CONDVAR(4WaitEPNS0_5MutexE), (absl::CondVar * cv, absl::Mutex* mu),
                (cv, mu), ReleasedForWait(mu), RetakenAfterWait(mu))
IAMRI_WRAP_BOOL(IAMRI_CONDVAR(15WaitWithTimeoutEPNS0_5MutexENS0_8DurationE),
                (absl::CondVar * cv, absl::Mutex* mu, Duration d), (cv, mu, d),
                ReleasedForWait(mu), RetakenAfterWait(mu))
IAMRI_WRAP_BOOL(IAMRI_CONDVAR(16WaitWithDeadlineEPNS0_5MutexENS0_4TimeE),
                (absl::CondVar * cv, absl::Mutex* mu, Time t), (cv, mu, t),
                ReleasedForWait(mu), RetakenAfterWait(mu))

}  // extern "C"
