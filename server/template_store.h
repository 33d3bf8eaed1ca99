// Persistent storage of registered templates. The registry keeps the prepared features in
// memory; a store holds what is needed to prepare them again at start: the template image and
// its metadata. The interface is what a shared database backend (several replicas) would
// implement too.
#ifndef IAMRI_SERVER_TEMPLATE_STORE_H_
#define IAMRI_SERVER_TEMPLATE_STORE_H_

#include <cstdint>
#include <opencv2/core.hpp>
#include <optional>
#include <string>
#include <vector>

#include "absl/status/status.h"
#include "absl/status/statusor.h"
#include "core/types.h"

namespace iamri::server {

// One stored template version.
struct StoredTemplate {
  std::string id;
  std::string display_name;
  int64_t version = 1;
  // The template image, losslessly encoded (PNG) 8-bit gray.
  std::string image_png;
  // Outline in template pixels; empty means the image rectangle.
  std::vector<cv::Point2d> outline;
  std::optional<PhysicalSize> physical_size;
  int64_t registered_unix_ms = 0;
};

// A store row the registry could not use, for the startup error message.
struct StoreLocation {
  std::string store;  // E.g. the database file.
  std::string row;    // E.g. "row 3 (id \"crm-1\")".
};

// Implementations must be safe to call from several threads; each mutation is atomic: after a
// crash at any point the store holds either the previous or the new state of that template.
class TemplateStore {
 public:
  virtual ~TemplateStore() = default;

  // Every stored template, ordered by id. DataLoss naming the store and the row for a row that
  // cannot be read (corrupt metadata).
  virtual absl::StatusOr<std::vector<StoredTemplate>> LoadAll() = 0;

  // Inserts or replaces the template of `t.id` in one transaction.
  virtual absl::Status Put(const StoredTemplate& t) = 0;

  // Removes the template; NotFound when there is none.
  virtual absl::Status Delete(const std::string& id) = 0;

  // Where the row of `id` lives, for error messages.
  virtual StoreLocation Locate(const std::string& id) const = 0;

  // Flushes and closes; later calls fail with FailedPrecondition. Idempotent.
  virtual absl::Status Close() = 0;
};

}  // namespace iamri::server

#endif  // IAMRI_SERVER_TEMPLATE_STORE_H_
