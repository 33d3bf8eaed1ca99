// Persistent storage of registered templates. The registry keeps the prepared features in
// memory; a store holds what is needed to prepare them again: the template image and its
// metadata. Two implementations: SQLite (one server, the default) and PostgreSQL (several
// replicas on one database, which learn of each other's changes through WaitForChanges).
#ifndef IAMRI_SERVER_TEMPLATE_STORE_H_
#define IAMRI_SERVER_TEMPLATE_STORE_H_

#include <cstdint>
#include <memory>
#include <opencv2/core.hpp>
#include <optional>
#include <string>
#include <vector>

#include "absl/status/status.h"
#include "absl/status/statusor.h"
#include "absl/strings/string_view.h"
#include "absl/time/time.h"
#include "core/types.h"

namespace iamri::server {

// One stored template version.
struct StoredTemplate {
  std::string id;
  std::string display_name;
  // 1 at registration, +1 per overwrite; assigned by Put.
  int64_t version = 1;
  // Store-wide change counter of the row: every Put gives the row a larger one than any
  // before it. Assigned by Put; replicas compare it to see what changed.
  int64_t revision = 0;
  // The template image, losslessly encoded (PNG) 8-bit gray. Stored with its CRC-32, which
  // every read checks.
  std::string image_png;
  // Outline in template pixels; empty means the image rectangle.
  std::vector<cv::Point2d> outline;
  std::optional<PhysicalSize> physical_size;
  int64_t registered_unix_ms = 0;
};

// One stored module version. Its faces name templates of the same store: a store refuses a
// module whose templates it does not hold, and the deletion of a template a module has as a face.
struct StoredModule {
  // module.version (1 at registration, +1 per overwrite) and module.registered_unix_ms as
  // stored; PutModule assigns the version.
  Module module;
  // Store-wide change counter of the row, as StoredTemplate::revision (one counter for both).
  int64_t revision = 0;
};

// What Put assigned.
struct StoredVersion {
  int64_t version = 0;
  int64_t revision = 0;
};

// A row's id and revision, without its image (cheap to list for a resync).
struct StoredRevision {
  std::string id;
  int64_t revision = 0;
};

// Change notices of a shared store.
struct StoreChanges {
  // Templates put or deleted by any server on the store (this one included) since the last call.
  std::vector<std::string> ids;
  // Modules put or deleted likewise.
  std::vector<std::string> module_ids;
  // Notices may have been lost (the connection to the database was re-established): the
  // caller compares everything (LoadAll / ListRevisions, LoadModules / ListModuleRevisions).
  bool resync = false;
};

// A store row the registry could not use, for error messages.
struct StoreLocation {
  std::string store;  // E.g. the database file.
  std::string row;    // E.g. "row 3 (id \"crm-1\")".
};

// Implementations must be safe to call from several threads; each mutation is one transaction:
// after a crash at any point the store holds either the previous or the new state of that
// template. Reads check every row (types, CRC-32 of the image) and answer DataLoss naming the
// store and the row when one is corrupt.
class TemplateStore {
 public:
  virtual ~TemplateStore() = default;

  // Every stored template, ordered by id.
  virtual absl::StatusOr<std::vector<StoredTemplate>> LoadAll() = 0;
  // One template; NotFound when there is none.
  virtual absl::StatusOr<StoredTemplate> Get(const std::string& id) = 0;
  // Every id with its revision, ordered by id.
  virtual absl::StatusOr<std::vector<StoredRevision>> ListRevisions() = 0;

  // Inserts the template of `t.id`, or replaces it when `overwrite`, in one transaction;
  // t.version and t.revision are ignored and assigned (version 1, or the stored one + 1).
  // AlreadyExists when the id is taken and !overwrite.
  virtual absl::StatusOr<StoredVersion> Put(const StoredTemplate& t, bool overwrite) = 0;

  // Removes the template; NotFound when there is none, FailedPrecondition while a module has
  // it as a face (TemplateInUseError).
  virtual absl::Status Delete(const std::string& id) = 0;

  // Every stored module, ordered by id, its faces in their order.
  virtual absl::StatusOr<std::vector<StoredModule>> LoadModules() = 0;
  // One module; NotFound when there is none.
  virtual absl::StatusOr<StoredModule> GetModule(const std::string& id) = 0;
  // Every module id with its revision, ordered by id.
  virtual absl::StatusOr<std::vector<StoredRevision>> ListModuleRevisions() = 0;
  // Inserts the module of `m.id`, or replaces it when `overwrite`, in one transaction;
  // m.version and the revision are assigned (version 1, or the stored one + 1) and
  // m.registered_unix_ms is stored as given. AlreadyExists when the id is taken and
  // !overwrite; FailedPrecondition when a face's template is not stored (TemplateNotFoundError's
  // message). The caller validates the module (ids, placements).
  virtual absl::StatusOr<StoredVersion> PutModule(const Module& m, bool overwrite) = 0;
  // Removes the module (its templates stay); NotFound when there is none.
  virtual absl::Status DeleteModule(const std::string& id) = 0;

  // Where the row of `id` lives, for error messages.
  virtual StoreLocation Locate(const std::string& id) const = 0;

  // The store for logs and messages (a file path, or a database URI without its password).
  virtual std::string name() const = 0;

  // True when other servers may change the store (then call WaitForChanges).
  virtual bool shared() const { return false; }

  // Shared stores: waits up to `timeout` for change notices and returns them (none on
  // timeout). Unavailable while the database cannot be reached (after waiting up to
  // `timeout`); the first answer after reconnecting has resync set. Unimplemented for a store
  // that is not shared.
  virtual absl::StatusOr<StoreChanges> WaitForChanges(absl::Duration timeout);

  // Flushes and closes; later calls fail with FailedPrecondition. Idempotent.
  virtual absl::Status Close() = 0;
};

// Opens the store named by `spec`: "postgresql://USER@HOST:PORT/DB" (or postgres://, any libpq
// URI), "sqlite:PATH" (a database file), or empty for the SQLite store in `data_dir`.
// InvalidArgument for another scheme; the store's own errors otherwise.
absl::StatusOr<std::unique_ptr<TemplateStore>> OpenTemplateStore(absl::string_view spec,
                                                                 const std::string& data_dir);

// The errors of a taken id (registration without overwrite) and of an unknown id.
absl::Status TemplateExistsError(absl::string_view id, int64_t version);
absl::Status TemplateNotFoundError(absl::string_view id);
// The same for modules, and the refusal to delete template `id` while module `module_id` has it
// as a face (FailedPrecondition).
absl::Status ModuleExistsError(absl::string_view id, int64_t version);
absl::Status ModuleNotFoundError(absl::string_view id);
absl::Status TemplateInUseError(absl::string_view id, absl::string_view module_id);
// A face's template the store does not hold (FailedPrecondition).
absl::Status FaceTemplateMissingError(absl::string_view module_id, absl::string_view face_id,
                                      absl::string_view template_id);

// CRC-32 (zlib's) of `bytes`: the check stored beside each image.
uint32_t ImageChecksum(absl::string_view bytes);

// Outline points as stored: two IEEE-754 doubles (x, y) per point, little-endian.
std::string EncodeOutline(const std::vector<cv::Point2d>& outline);
// InvalidArgument when `bytes` is not a whole number of points.
absl::StatusOr<std::vector<cv::Point2d>> DecodeOutline(absl::string_view bytes);

// A face's placement as stored: its 9 rotation values (row-major) and 3 translation values as
// IEEE-754 doubles, little-endian.
std::string EncodePlacement(const RigidTransform& placement);
// InvalidArgument when `bytes` is not 12 doubles.
absl::StatusOr<RigidTransform> DecodePlacement(absl::string_view bytes);

}  // namespace iamri::server

#endif  // IAMRI_SERVER_TEMPLATE_STORE_H_
