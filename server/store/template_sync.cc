#include "server/store/template_sync.h"

#include <string>
#include <utility>

#include "absl/strings/str_cat.h"
#include "absl/time/clock.h"
#include "server/observability/log.h"

namespace iamri::server {

absl::Status TemplateSync::Options::Validate() const {
  if (resync_interval <= absl::ZeroDuration() || poll <= absl::ZeroDuration()) {
    return absl::InvalidArgumentError("resync interval and poll must be > 0");
  }
  return absl::OkStatus();
}

absl::StatusOr<std::unique_ptr<TemplateSync>> TemplateSync::Start(const Options& options,
                                                                  TemplateStore* store,
                                                                  TemplateRegistry* registry) {
  if (absl::Status status = options.Validate(); !status.ok()) return status;
  if (!store->shared()) {
    return absl::FailedPreconditionError(
        absl::StrCat("the store ", store->name(), " is not shared by several servers"));
  }
  std::unique_ptr<TemplateSync> sync(new TemplateSync(options, store, registry));
  sync->thread_ = std::thread([s = sync.get()] { s->Run(); });
  return sync;
}

TemplateSync::TemplateSync(const Options& options, TemplateStore* store, TemplateRegistry* registry)
    : options_(options), store_(store), registry_(registry) {}

TemplateSync::~TemplateSync() { Stop(); }

void TemplateSync::Stop() {
  if (!stop_.HasBeenNotified()) stop_.Notify();
  if (thread_.joinable()) thread_.join();
}

void TemplateSync::Run() {
  absl::Time next_resync = absl::Now() + options_.resync_interval;
  bool resync = false;
  bool reachable = true;
  while (!stop_.HasBeenNotified()) {
    absl::StatusOr<StoreChanges> changes = store_->WaitForChanges(options_.poll);
    if (!changes.ok()) {
      if (reachable) {
        Log(LogLevel::kWarning, "template sync: %s; identifying with the templates held",
            changes.status().ToString());
      }
      reachable = false;
      continue;
    }
    if (!reachable) Log(LogLevel::kInfo, "template sync: the store is reachable again");
    reachable = true;
    resync = resync || changes->resync || absl::Now() >= next_resync;
    if (resync) {
      const absl::Time start = absl::Now();
      absl::Status status = registry_->Resync();
      if (status.ok()) {
        Log(LogLevel::kDebug, "template sync: resynced %d templates and %d modules in %.0f ms",
            registry_->size(), registry_->module_count(),
            absl::ToDoubleMilliseconds(absl::Now() - start));
        next_resync = absl::Now() + options_.resync_interval;
        resync = false;
      } else {
        Log(LogLevel::kWarning, "template sync: resync failed (retrying): %s", status.ToString());
      }
      continue;
    }
    for (const std::string& id : changes->ids) {
      if (absl::Status status = registry_->Refresh(id); !status.ok()) {
        Log(LogLevel::kWarning, "template sync: %s not refreshed (a resync follows): %s", id,
            status.ToString());
        resync = true;
      }
    }
    // After the templates: a module's faces were stored before it.
    for (const std::string& id : changes->module_ids) {
      if (absl::Status status = registry_->RefreshModule(id); !status.ok()) {
        Log(LogLevel::kWarning, "template sync: module %s not refreshed (a resync follows): %s", id,
            status.ToString());
        resync = true;
      }
    }
  }
}

}  // namespace iamri::server
