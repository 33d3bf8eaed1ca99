// The default TemplateStore: one SQLite database file in WAL mode, one row per template (and per
// module, with a row per face), each Put or Delete one transaction (synchronous=FULL, so a
// committed registration survives a crash or power loss). Schema version in PRAGMA user_version,
// migrated at open.
//
// Thread-safety: all methods may be called from any thread; calls are serialised on one
// connection under a mutex.
#ifndef IAMRI_SERVER_SQLITE_TEMPLATE_STORE_H_
#define IAMRI_SERVER_SQLITE_TEMPLATE_STORE_H_

#include <functional>
#include <memory>
#include <string>
#include <vector>

#include "absl/base/thread_annotations.h"
#include "absl/synchronization/mutex.h"
#include "server/store/template_store.h"

struct sqlite3;
struct sqlite3_stmt;

namespace iamri::server {

class SqliteTemplateStore : public TemplateStore {
 public:
  // Database file name inside the data directory.
  static constexpr char kFileName[] = "templates.sqlite3";

  // Creates `data_dir` if needed and opens (or creates) kFileName in it. Unavailable (with
  // the path and SQLite's reason) when the directory or file cannot be created or opened,
  // DataLoss when the file is not a database of ours.
  static absl::StatusOr<std::unique_ptr<SqliteTemplateStore>> Open(const std::string& data_dir);
  // The same for the database file `path` (its folder is created if needed).
  static absl::StatusOr<std::unique_ptr<SqliteTemplateStore>> OpenFile(const std::string& path);

  ~SqliteTemplateStore() override;

  absl::StatusOr<std::vector<StoredTemplate>> LoadAll() override;
  absl::StatusOr<StoredTemplate> Get(const std::string& id) override;
  absl::StatusOr<std::vector<StoredRevision>> ListRevisions() override;
  absl::StatusOr<StoredVersion> Put(const StoredTemplate& t, bool overwrite) override;
  absl::Status Delete(const std::string& id) override;
  absl::StatusOr<std::vector<StoredModule>> LoadModules() override;
  absl::StatusOr<StoredModule> GetModule(const std::string& id) override;
  absl::StatusOr<std::vector<StoredRevision>> ListModuleRevisions() override;
  absl::StatusOr<StoredVersion> PutModule(const Module& m, bool overwrite) override;
  absl::Status DeleteModule(const std::string& id) override;
  StoreLocation Locate(const std::string& id) const override;
  std::string name() const override { return path_; }
  absl::Status Close() override;

  const std::string& path() const { return path_; }

 private:
  SqliteTemplateStore(std::string path, sqlite3* db);
  absl::Status Migrate(int from_version) ABSL_EXCLUSIVE_LOCKS_REQUIRED(mu_);
  absl::Status Exec(const char* sql) ABSL_EXCLUSIVE_LOCKS_REQUIRED(mu_);
  absl::Status Error(const char* what) const ABSL_EXCLUSIVE_LOCKS_REQUIRED(mu_);
  // `what` with the store's path; ResourceExhausted when the disk is full, else Internal.
  absl::Status StatusForError(const std::string& what) const ABSL_EXCLUSIVE_LOCKS_REQUIRED(mu_);
  // COMMIT; rolls the transaction back when the commit fails and leaves it open.
  absl::Status Commit() ABSL_EXCLUSIVE_LOCKS_REQUIRED(mu_);
  // Reads the row `select` stands on (columns as in kSelectColumns).
  absl::StatusOr<StoredTemplate> ReadRow(sqlite3_stmt* select) const;
  // Runs `select` (kSelectColumns) and reads every row.
  absl::StatusOr<std::vector<StoredTemplate>> ReadRows(sqlite3_stmt* select)
      ABSL_EXCLUSIVE_LOCKS_REQUIRED(mu_);
  // Runs `body` in a BEGIN IMMEDIATE transaction under mu_: committed when it succeeds, rolled
  // back when not. FailedPrecondition once the store is closed.
  absl::Status Transact(const std::function<absl::Status()>& body) ABSL_LOCKS_EXCLUDED(mu_);
  // TemplateExistsError or ModuleExistsError.
  using ExistsError = absl::Status (*)(absl::string_view id, int64_t version);
  // A put of `id` into `table` ("templates" or "modules", each with its version and revision),
  // in one transaction: the stored version + 1 (1 for a new id) and the store's next revision
  // are handed to `write`, which writes the row, then the store's last revision is moved on.
  // `exists` makes the error for an id held when !overwrite.
  absl::StatusOr<StoredVersion> PutVersioned(
      const char* table, const std::string& id, bool overwrite, ExistsError exists,
      const std::function<absl::Status(const StoredVersion&)>& write) ABSL_LOCKS_EXCLUDED(mu_);
  // The rows of a put, with the version and revision PutVersioned assigned.
  absl::Status WriteTemplate(const StoredTemplate& t, const StoredVersion& assigned)
      ABSL_EXCLUSIVE_LOCKS_REQUIRED(mu_);
  // Inside Delete's transaction: refuses a template a module has as a face.
  absl::Status DeleteLocked(const std::string& id) ABSL_EXCLUSIVE_LOCKS_REQUIRED(mu_);
  // Every module with its faces (ordered by id), or the one of `*id` (none when unknown).
  absl::StatusOr<std::vector<StoredModule>> ReadModules(const std::string* id)
      ABSL_EXCLUSIVE_LOCKS_REQUIRED(mu_);
  // The module row `select` stands on (columns as in kSelectModuleColumns), without faces.
  absl::StatusOr<StoredModule> ReadModuleRow(sqlite3_stmt* select) const;
  // Also refuses a face whose template is not stored.
  absl::Status WriteModule(const Module& m, const StoredVersion& assigned)
      ABSL_EXCLUSIVE_LOCKS_REQUIRED(mu_);

  const std::string path_;
  mutable absl::Mutex mu_;
  sqlite3* db_ ABSL_GUARDED_BY(mu_);
};

}  // namespace iamri::server

#endif  // IAMRI_SERVER_SQLITE_TEMPLATE_STORE_H_
