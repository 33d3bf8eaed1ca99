// Keeps a registry's templates and modules up to date with a shared store (several replicas on
// one database): applies the store's change notices as they arrive, compares everything with
// the store every resync_interval and after the connection to the database was re-established
// (notices may have been lost), and keeps trying while the database is unreachable.
// Identification reads the registry only, so it goes on meanwhile with what it last saw.
//
// Thread-safety: one background thread; Start() and Stop() from one thread.
#ifndef IAMRI_SERVER_TEMPLATE_SYNC_H_
#define IAMRI_SERVER_TEMPLATE_SYNC_H_

#include <memory>
#include <thread>

#include "absl/status/status.h"
#include "absl/status/statusor.h"
#include "absl/synchronization/notification.h"
#include "absl/time/time.h"
#include "server/store/template_registry.h"
#include "server/store/template_store.h"

namespace iamri::server {

class TemplateSync {
 public:
  struct Options {
    // Full comparison with the store whatever the notices said: the safety net.
    absl::Duration resync_interval = absl::Seconds(30);
    // Longest single wait for notices; bounds how long Stop() takes.
    absl::Duration poll = absl::Milliseconds(200);

    absl::Status Validate() const;
  };

  // FailedPrecondition when the store is not shared. `store` and `registry` must outlive the
  // TemplateSync.
  static absl::StatusOr<std::unique_ptr<TemplateSync>> Start(const Options& options,
                                                             TemplateStore* store,
                                                             TemplateRegistry* registry);
  ~TemplateSync();  // Stop().

  // Ends the thread; idempotent.
  void Stop();

 private:
  TemplateSync(const Options& options, TemplateStore* store, TemplateRegistry* registry);
  void Run();

  const Options options_;
  TemplateStore* const store_;
  TemplateRegistry* const registry_;
  absl::Notification stop_;
  std::thread thread_;
};

}  // namespace iamri::server

#endif  // IAMRI_SERVER_TEMPLATE_SYNC_H_
