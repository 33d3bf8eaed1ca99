#include "server/store/sqlite_template_store.h"

#include <sqlite3.h>

#include <cerrno>
#include <cstring>
#include <filesystem>
#include <map>
#include <system_error>
#include <utility>

#include "absl/strings/str_cat.h"
#include "absl/strings/str_format.h"
#include "core/status_macros.h"

namespace iamri::server {
namespace {

// Schema version kept in PRAGMA user_version. 1: templates; 2: + revision, image_crc32 and the
// store_meta counter of revisions; 3: + modules and module_faces.
constexpr int kSchemaVersion = 3;
// How long a statement waits for a lock held by another connection, milliseconds.
constexpr int kBusyTimeoutMs = 5000;

constexpr char kCreateTables[] =
    "CREATE TABLE IF NOT EXISTS templates ("
    "  id TEXT PRIMARY KEY NOT NULL,"
    "  display_name TEXT NOT NULL,"
    "  version INTEGER NOT NULL,"
    "  image_png BLOB NOT NULL,"
    "  outline BLOB NOT NULL,"  // EncodeOutline; empty for the image rectangle.
    "  width_mm REAL,"          // NULL when no physical size was given.
    "  height_mm REAL,"
    "  registered_unix_ms INTEGER NOT NULL,"
    "  revision INTEGER NOT NULL DEFAULT 0,"
    "  image_crc32 INTEGER);"  // ImageChecksum(image_png).
    "CREATE TABLE IF NOT EXISTS store_meta (last_revision INTEGER NOT NULL);"
    "INSERT INTO store_meta SELECT 0 WHERE NOT EXISTS (SELECT 1 FROM store_meta);"
    "CREATE TABLE IF NOT EXISTS modules ("
    "  id TEXT PRIMARY KEY NOT NULL,"
    "  display_name TEXT NOT NULL,"
    "  version INTEGER NOT NULL,"
    "  registered_unix_ms INTEGER NOT NULL,"
    "  revision INTEGER NOT NULL);"  // From store_meta's counter, as a template's.
    // A module's faces in their order. A template a face names cannot be deleted.
    "CREATE TABLE IF NOT EXISTS module_faces ("
    "  module_id TEXT NOT NULL REFERENCES modules(id) ON DELETE CASCADE,"
    "  position INTEGER NOT NULL,"
    "  face_id TEXT NOT NULL,"
    "  template_id TEXT NOT NULL REFERENCES templates(id),"
    "  placement BLOB NOT NULL,"  // EncodePlacement.
    "  PRIMARY KEY (module_id, position),"
    "  UNIQUE (module_id, face_id));"
    "CREATE INDEX IF NOT EXISTS module_faces_template ON module_faces (template_id);";
// Version 1 -> 2: the new columns, filled in per row by Migrate.
constexpr char kMigrate1To2[] =
    "ALTER TABLE templates ADD COLUMN revision INTEGER NOT NULL DEFAULT 0;"
    "ALTER TABLE templates ADD COLUMN image_crc32 INTEGER;";

constexpr char kSelectColumns[] =
    "SELECT rowid, id, display_name, version, image_png, outline, width_mm, height_mm, "
    "registered_unix_ms, revision, image_crc32 FROM templates";
constexpr char kSelectModuleColumns[] =
    "SELECT rowid, id, display_name, version, registered_unix_ms, revision FROM modules";
constexpr char kSelectFaceColumns[] =
    "SELECT module_id, face_id, template_id, placement FROM module_faces";

// Finalises a statement when it goes out of scope.
struct Statement {
  sqlite3_stmt* stmt = nullptr;
  ~Statement() { sqlite3_finalize(stmt); }
};

std::string RowName(int64_t rowid, const std::string& id) {
  return absl::StrFormat("row %d (id \"%s\")", rowid, id);
}

std::string ColumnBytes(sqlite3_stmt* s, int column) {
  const void* data = sqlite3_column_blob(s, column);
  return data ? std::string(static_cast<const char*>(data), sqlite3_column_bytes(s, column))
              : std::string();
}

// The text of `column`, byte for byte; empty for NULL or another type.
std::string ColumnText(sqlite3_stmt* s, int column) {
  const unsigned char* text = sqlite3_column_text(s, column);
  return text ? std::string(reinterpret_cast<const char*>(text), sqlite3_column_bytes(s, column))
              : std::string();
}

bool BindText(sqlite3_stmt* s, int index, const std::string& text) {
  return sqlite3_bind_text(s, index, text.data(), static_cast<int>(text.size()),
                           SQLITE_TRANSIENT) == SQLITE_OK;
}

bool BindBlob(sqlite3_stmt* s, int index, const std::string& bytes) {
  return sqlite3_bind_blob(s, index, bytes.data(), static_cast<int>(bytes.size()),
                           SQLITE_TRANSIENT) == SQLITE_OK;
}

}  // namespace

absl::StatusOr<std::unique_ptr<SqliteTemplateStore>> SqliteTemplateStore::Open(
    const std::string& data_dir) {
  std::error_code ec;
  std::filesystem::create_directories(data_dir, ec);
  if (ec || !std::filesystem::is_directory(data_dir)) {
    return absl::UnavailableError(
        absl::StrFormat("cannot create the data directory %s: %s", data_dir,
                        ec ? ec.message() : std::string("a file of that name exists")));
  }
  return OpenFile((std::filesystem::path(data_dir) / kFileName).string());
}

absl::StatusOr<std::unique_ptr<SqliteTemplateStore>> SqliteTemplateStore::OpenFile(
    const std::string& path) {
  const std::filesystem::path folder = std::filesystem::path(path).parent_path();
  std::error_code ec;
  if (!folder.empty()) std::filesystem::create_directories(folder, ec);
  if (ec) {
    return absl::UnavailableError(
        absl::StrFormat("cannot create the folder of %s: %s", path, ec.message()));
  }
  // SQLite takes an empty file for a new database: a store truncated to 0 bytes (or another
  // file put there by mistake) would start the server on an empty store.
  if (std::filesystem::exists(path, ec) && std::filesystem::file_size(path, ec) == 0 && !ec) {
    return absl::DataLossError(absl::StrFormat(
        "the template store %s is an empty file (0 bytes), not a database; remove it to start "
        "with an empty store",
        path));
  }
  sqlite3* db = nullptr;
  const int rc =
      sqlite3_open_v2(path.c_str(), &db,
                      SQLITE_OPEN_READWRITE | SQLITE_OPEN_CREATE | SQLITE_OPEN_FULLMUTEX, nullptr);
  if (rc != SQLITE_OK) {
    const std::string reason = db ? sqlite3_errmsg(db) : sqlite3_errstr(rc);
    sqlite3_close(db);
    return absl::UnavailableError(
        absl::StrFormat("cannot open the template store %s: %s", path, reason));
  }
  std::unique_ptr<SqliteTemplateStore> store(new SqliteTemplateStore(path, db));
  absl::MutexLock lock(&store->mu_);
  // SQLite opens a file it may not write read-only, silently.
  if (sqlite3_db_readonly(db, "main") == 1) {
    return absl::UnavailableError(
        absl::StrFormat("the template store %s is not writable by this process", path));
  }
  sqlite3_busy_timeout(db, kBusyTimeoutMs);
  // Reading the schema version is the first access to the file: a file that is not a
  // database fails here.
  int user_version = 0;
  {
    Statement version;
    if (sqlite3_prepare_v2(db, "PRAGMA user_version", -1, &version.stmt, nullptr) != SQLITE_OK ||
        sqlite3_step(version.stmt) != SQLITE_ROW) {
      return absl::DataLossError(
          absl::StrFormat("the template store %s is unreadable: %s", path, sqlite3_errmsg(db)));
    }
    user_version = sqlite3_column_int(version.stmt, 0);
  }  // Finalised: no read transaction stays open.
  if (user_version > kSchemaVersion) {
    return absl::FailedPreconditionError(
        absl::StrFormat("the template store %s has schema version %d; this server reads up to %d",
                        path, user_version, kSchemaVersion));
  }
  // foreign_keys: a module face's template cannot be deleted, even by a server of an older
  // schema's code path.
  for (const char* sql :
       {"PRAGMA journal_mode=WAL", "PRAGMA synchronous=FULL", "PRAGMA foreign_keys=ON"}) {
    if (absl::Status status = store->Exec(sql); !status.ok()) return status;
  }
  if (user_version < kSchemaVersion) {
    if (absl::Status status = store->Migrate(user_version); !status.ok()) return status;
  }
  return store;
}

// One transaction from `from_version` (0: a new file) to kSchemaVersion.
absl::Status SqliteTemplateStore::Migrate(int from_version) {
  if (absl::Status status = Exec("BEGIN IMMEDIATE"); !status.ok()) return status;
  absl::Status status = from_version == 1 ? Exec(kMigrate1To2) : absl::OkStatus();
  if (status.ok()) status = Exec(kCreateTables);
  if (status.ok() && from_version == 1) {
    // Version 1 rows: revision = rowid, their checksum computed here.
    Statement select;
    Statement update;
    bool ok = sqlite3_prepare_v2(db_, "SELECT rowid, image_png FROM templates", -1, &select.stmt,
                                 nullptr) == SQLITE_OK &&
              sqlite3_prepare_v2(db_,
                                 "UPDATE templates SET revision = rowid, image_crc32 = ? "
                                 "WHERE rowid = ?",
                                 -1, &update.stmt, nullptr) == SQLITE_OK;
    while (ok && sqlite3_step(select.stmt) == SQLITE_ROW) {
      const std::string image = ColumnBytes(select.stmt, 1);
      ok = sqlite3_bind_int64(update.stmt, 1, ImageChecksum(image)) == SQLITE_OK &&
           sqlite3_bind_int64(update.stmt, 2, sqlite3_column_int64(select.stmt, 0)) == SQLITE_OK &&
           sqlite3_step(update.stmt) == SQLITE_DONE && sqlite3_reset(update.stmt) == SQLITE_OK;
    }
    if (!ok) status = Error("migrating the schema to version 2");
    if (status.ok()) {
      status = Exec("UPDATE store_meta SET last_revision = "
                    "(SELECT COALESCE(MAX(rowid), 0) FROM templates)");
    }
  }
  if (status.ok()) {
    status = Exec(absl::StrFormat("PRAGMA user_version=%d", kSchemaVersion).c_str());
  }
  if (!status.ok()) {
    Exec("ROLLBACK").IgnoreError();
    return status;
  }
  return Commit();
}

SqliteTemplateStore::SqliteTemplateStore(std::string path, sqlite3* db)
    : path_(std::move(path)), db_(db) {}

SqliteTemplateStore::~SqliteTemplateStore() { Close().IgnoreError(); }

absl::Status SqliteTemplateStore::Error(const char* what) const {
  return StatusForError(absl::StrFormat("%s failed: %s", what, sqlite3_errmsg(db_)));
}

// A full disk, quota or file size limit is ResourceExhausted (room can be made, and the write
// sent again); every other failure is Internal.
absl::Status SqliteTemplateStore::StatusForError(const std::string& what) const {
  const int error = sqlite3_system_errno(db_);
  if (sqlite3_errcode(db_) == SQLITE_FULL || error == ENOSPC || error == EDQUOT ||
      error == EFBIG) {
    return absl::ResourceExhaustedError(absl::StrFormat(
        "template store %s: %s (no room: %s)", path_, what,
        error != 0 ? std::strerror(error) : "disk full"));
  }
  return absl::InternalError(absl::StrFormat("template store %s: %s", path_, what));
}

absl::Status SqliteTemplateStore::Exec(const char* sql) {
  char* message = nullptr;
  if (sqlite3_exec(db_, sql, nullptr, nullptr, &message) != SQLITE_OK) {
    absl::Status status = StatusForError(
        absl::StrFormat("\"%s\" failed: %s", sql, message ? message : sqlite3_errmsg(db_)));
    sqlite3_free(message);
    return status;
  }
  return absl::OkStatus();
}

absl::Status SqliteTemplateStore::Commit() {
  absl::Status status = Exec("COMMIT");
  // A failed COMMIT (a full disk) may leave the transaction open; every later one would fail.
  if (!status.ok() && !sqlite3_get_autocommit(db_)) Exec("ROLLBACK").IgnoreError();
  return status;
}

absl::StatusOr<StoredTemplate> SqliteTemplateStore::ReadRow(sqlite3_stmt* s) const {
  const int64_t rowid = sqlite3_column_int64(s, 0);
  StoredTemplate t;
  if (sqlite3_column_type(s, 1) == SQLITE_TEXT) {
    t.id = reinterpret_cast<const char*>(sqlite3_column_text(s, 1));
  }
  auto corrupt = [&](absl::string_view what) {
    return absl::DataLossError(
        absl::StrFormat("template store %s, %s: %s", path_, RowName(rowid, t.id), what));
  };
  if (t.id.empty()) return corrupt("id is not a non-empty text");
  if (sqlite3_column_type(s, 2) != SQLITE_TEXT) return corrupt("display_name is not text");
  t.display_name.assign(reinterpret_cast<const char*>(sqlite3_column_text(s, 2)),
                        sqlite3_column_bytes(s, 2));  // Byte for byte.
  if (sqlite3_column_type(s, 3) != SQLITE_INTEGER || sqlite3_column_int64(s, 3) < 1) {
    return corrupt("version is not a positive integer");
  }
  t.version = sqlite3_column_int64(s, 3);
  if (sqlite3_column_type(s, 4) != SQLITE_BLOB) return corrupt("image_png is not a blob");
  t.image_png = ColumnBytes(s, 4);
  const int outline_type = sqlite3_column_type(s, 5);
  if (outline_type != SQLITE_BLOB && sqlite3_column_bytes(s, 5) != 0) {
    return corrupt("outline is not a blob");
  }
  absl::StatusOr<std::vector<cv::Point2d>> outline = DecodeOutline(ColumnBytes(s, 5));
  if (!outline.ok()) return corrupt(outline.status().message());
  t.outline = *std::move(outline);
  const bool has_width = sqlite3_column_type(s, 6) != SQLITE_NULL;
  const bool has_height = sqlite3_column_type(s, 7) != SQLITE_NULL;
  if (has_width != has_height) return corrupt("only one of width_mm and height_mm is set");
  if (has_width) {
    t.physical_size = PhysicalSize{sqlite3_column_double(s, 6), sqlite3_column_double(s, 7)};
  }
  if (sqlite3_column_type(s, 8) != SQLITE_INTEGER) {
    return corrupt("registered_unix_ms is not an integer");
  }
  t.registered_unix_ms = sqlite3_column_int64(s, 8);
  t.revision = sqlite3_column_int64(s, 9);
  if (sqlite3_column_type(s, 10) != SQLITE_INTEGER ||
      sqlite3_column_int64(s, 10) != ImageChecksum(t.image_png)) {
    return corrupt(absl::StrFormat("image_png (%d bytes) does not match its CRC-32",
                                   t.image_png.size()));
  }
  return t;
}

absl::StatusOr<std::vector<StoredTemplate>> SqliteTemplateStore::ReadRows(sqlite3_stmt* select) {
  std::vector<StoredTemplate> out;
  int rc = SQLITE_OK;
  while ((rc = sqlite3_step(select)) == SQLITE_ROW) {
    absl::StatusOr<StoredTemplate> t = ReadRow(select);
    if (!t.ok()) return t.status();
    out.push_back(*std::move(t));
  }
  if (rc != SQLITE_DONE) return Error("reading the templates");
  return out;
}

absl::StatusOr<std::vector<StoredTemplate>> SqliteTemplateStore::LoadAll() {
  absl::MutexLock lock(&mu_);
  if (db_ == nullptr) return absl::FailedPreconditionError("the template store is closed");
  Statement select;
  if (sqlite3_prepare_v2(db_, absl::StrFormat("%s ORDER BY id", kSelectColumns).c_str(), -1,
                         &select.stmt, nullptr) != SQLITE_OK) {
    return Error("reading the templates");
  }
  return ReadRows(select.stmt);
}

absl::StatusOr<StoredTemplate> SqliteTemplateStore::Get(const std::string& id) {
  absl::MutexLock lock(&mu_);
  if (db_ == nullptr) return absl::FailedPreconditionError("the template store is closed");
  Statement select;
  if (sqlite3_prepare_v2(db_, absl::StrFormat("%s WHERE id = ?", kSelectColumns).c_str(), -1,
                         &select.stmt, nullptr) != SQLITE_OK ||
      !BindText(select.stmt, 1, id)) {
    return Error("reading a template");
  }
  absl::StatusOr<std::vector<StoredTemplate>> rows = ReadRows(select.stmt);
  if (!rows.ok()) return rows.status();
  if (rows->empty()) return TemplateNotFoundError(id);
  return std::move(rows->front());
}

absl::StatusOr<std::vector<StoredRevision>> SqliteTemplateStore::ListRevisions() {
  absl::MutexLock lock(&mu_);
  if (db_ == nullptr) return absl::FailedPreconditionError("the template store is closed");
  Statement select;
  if (sqlite3_prepare_v2(db_, "SELECT id, revision FROM templates ORDER BY id", -1, &select.stmt,
                         nullptr) != SQLITE_OK) {
    return Error("listing the templates");
  }
  std::vector<StoredRevision> out;
  int rc = SQLITE_OK;
  while ((rc = sqlite3_step(select.stmt)) == SQLITE_ROW) {
    const unsigned char* id = sqlite3_column_text(select.stmt, 0);
    out.push_back({id ? reinterpret_cast<const char*>(id) : "",
                   sqlite3_column_int64(select.stmt, 1)});
  }
  if (rc != SQLITE_DONE) return Error("listing the templates");
  return out;
}

absl::Status SqliteTemplateStore::Transact(const std::function<absl::Status()>& body) {
  absl::MutexLock lock(&mu_);
  if (db_ == nullptr) return absl::FailedPreconditionError("the template store is closed");
  IAMRI_RETURN_IF_ERROR(Exec("BEGIN IMMEDIATE"));
  if (absl::Status status = body(); !status.ok()) {
    Exec("ROLLBACK").IgnoreError();
    return status;
  }
  return Commit();
}

absl::StatusOr<StoredVersion> SqliteTemplateStore::PutVersioned(
    const char* table, const std::string& id, bool overwrite, ExistsError exists,
    const std::function<absl::Status(const StoredVersion&)>& write) {
  StoredVersion assigned;
  IAMRI_RETURN_IF_ERROR(Transact([&]() -> absl::Status {
    {
      Statement select;
      if (sqlite3_prepare_v2(db_,
                             absl::StrCat("SELECT (SELECT version FROM ", table,
                                          " WHERE id = ?), last_revision FROM store_meta")
                                 .c_str(),
                             -1, &select.stmt, nullptr) != SQLITE_OK ||
          !BindText(select.stmt, 1, id) || sqlite3_step(select.stmt) != SQLITE_ROW) {
        return Error("reading the stored version");
      }
      const bool held = sqlite3_column_type(select.stmt, 0) != SQLITE_NULL;
      if (held && !overwrite) return exists(id, sqlite3_column_int64(select.stmt, 0));
      assigned.version = held ? sqlite3_column_int64(select.stmt, 0) + 1 : 1;
      assigned.revision = sqlite3_column_int64(select.stmt, 1) + 1;
    }
    IAMRI_RETURN_IF_ERROR(write(assigned));
    return Exec(
        absl::StrFormat("UPDATE store_meta SET last_revision = %d", assigned.revision).c_str());
  }));
  return assigned;
}

absl::StatusOr<StoredVersion> SqliteTemplateStore::Put(const StoredTemplate& t, bool overwrite) {
  return PutVersioned("templates", t.id, overwrite, TemplateExistsError,
                      [&](const StoredVersion& assigned) { return WriteTemplate(t, assigned); });
}

absl::Status SqliteTemplateStore::WriteTemplate(const StoredTemplate& t,
                                                const StoredVersion& assigned) {
  Statement upsert;
  bool ok =
      sqlite3_prepare_v2(db_,
                         "INSERT INTO templates (id, display_name, version, image_png, outline, "
                         "width_mm, height_mm, registered_unix_ms, revision, image_crc32) "
                         "VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?, ?) "
                         "ON CONFLICT(id) DO UPDATE SET display_name = excluded.display_name, "
                         "version = excluded.version, image_png = excluded.image_png, "
                         "outline = excluded.outline, width_mm = excluded.width_mm, "
                         "height_mm = excluded.height_mm, "
                         "registered_unix_ms = excluded.registered_unix_ms, "
                         "revision = excluded.revision, image_crc32 = excluded.image_crc32",
                         -1, &upsert.stmt, nullptr) == SQLITE_OK;
  if (ok) {
    sqlite3_stmt* s = upsert.stmt;
    ok = BindText(s, 1, t.id) && BindText(s, 2, t.display_name) &&
         sqlite3_bind_int64(s, 3, assigned.version) == SQLITE_OK && BindBlob(s, 4, t.image_png) &&
         BindBlob(s, 5, EncodeOutline(t.outline)) &&
         (t.physical_size ? sqlite3_bind_double(s, 6, t.physical_size->width_mm)
                          : sqlite3_bind_null(s, 6)) == SQLITE_OK &&
         (t.physical_size ? sqlite3_bind_double(s, 7, t.physical_size->height_mm)
                          : sqlite3_bind_null(s, 7)) == SQLITE_OK &&
         sqlite3_bind_int64(s, 8, t.registered_unix_ms) == SQLITE_OK &&
         sqlite3_bind_int64(s, 9, assigned.revision) == SQLITE_OK &&
         sqlite3_bind_int64(s, 10, ImageChecksum(t.image_png)) == SQLITE_OK &&
         sqlite3_step(s) == SQLITE_DONE;
  }
  return ok ? absl::OkStatus() : Error("storing the template");
}

absl::Status SqliteTemplateStore::Delete(const std::string& id) {
  return Transact([&] { return DeleteLocked(id); });
}

absl::Status SqliteTemplateStore::DeleteLocked(const std::string& id) {
  {
    Statement user;
    if (sqlite3_prepare_v2(db_,
                           "SELECT module_id FROM module_faces WHERE template_id = ? "
                           "ORDER BY module_id LIMIT 1",
                           -1, &user.stmt, nullptr) != SQLITE_OK ||
        !BindText(user.stmt, 1, id)) {
      return Error("deleting the template");
    }
    const int rc = sqlite3_step(user.stmt);
    if (rc == SQLITE_ROW) {
      return TemplateInUseError(
          id, reinterpret_cast<const char*>(sqlite3_column_text(user.stmt, 0)));
    }
    if (rc != SQLITE_DONE) return Error("deleting the template");
  }
  Statement del;
  if (sqlite3_prepare_v2(db_, "DELETE FROM templates WHERE id = ?", -1, &del.stmt, nullptr) !=
          SQLITE_OK ||
      !BindText(del.stmt, 1, id) || sqlite3_step(del.stmt) != SQLITE_DONE) {
    return Error("deleting the template");
  }
  if (sqlite3_changes(db_) == 0) return TemplateNotFoundError(id);
  return absl::OkStatus();
}

absl::StatusOr<std::vector<StoredModule>> SqliteTemplateStore::ReadModules(
    const std::string* id) {
  Statement modules;
  Statement faces;
  const char* const where = id ? " WHERE id = ?" : " ORDER BY id";
  const char* const face_where =
      id ? " WHERE module_id = ? ORDER BY position" : " ORDER BY module_id, position";
  if (sqlite3_prepare_v2(db_, absl::StrCat(kSelectModuleColumns, where).c_str(), -1,
                         &modules.stmt, nullptr) != SQLITE_OK ||
      sqlite3_prepare_v2(db_, absl::StrCat(kSelectFaceColumns, face_where).c_str(), -1,
                         &faces.stmt, nullptr) != SQLITE_OK ||
      (id && (!BindText(modules.stmt, 1, *id) || !BindText(faces.stmt, 1, *id)))) {
    return Error("reading the modules");
  }
  std::vector<StoredModule> out;
  std::map<std::string, size_t> at;  // Module id -> index in `out`.
  int rc = SQLITE_OK;
  while ((rc = sqlite3_step(modules.stmt)) == SQLITE_ROW) {
    absl::StatusOr<StoredModule> m = ReadModuleRow(modules.stmt);
    if (!m.ok()) return m.status();
    at[m->module.id] = out.size();
    out.push_back(*std::move(m));
  }
  if (rc != SQLITE_DONE) return Error("reading the modules");
  while ((rc = sqlite3_step(faces.stmt)) == SQLITE_ROW) {
    const std::string module_id = ColumnText(faces.stmt, 0);
    ModuleFace face;
    face.id = ColumnText(faces.stmt, 1);
    face.template_id = ColumnText(faces.stmt, 2);
    absl::StatusOr<RigidTransform> placement = DecodePlacement(ColumnBytes(faces.stmt, 3));
    auto found = at.find(module_id);
    if (!placement.ok() || found == at.end()) {
      return absl::DataLossError(absl::StrFormat(
          "template store %s, module_faces row (module \"%s\", face \"%s\"): %s", path_,
          module_id, face.id,
          placement.ok() ? "no such module" : placement.status().message()));
    }
    face.placement = *placement;
    out[found->second].module.faces.push_back(std::move(face));
  }
  if (rc != SQLITE_DONE) return Error("reading the module faces");
  for (const StoredModule& m : out) {
    if (m.module.faces.empty()) {
      return absl::DataLossError(absl::StrFormat("template store %s, module \"%s\": no faces",
                                                 path_, m.module.id));
    }
  }
  return out;
}

absl::StatusOr<StoredModule> SqliteTemplateStore::ReadModuleRow(sqlite3_stmt* s) const {
  StoredModule m;
  m.module.id = ColumnText(s, 1);
  auto corrupt = [&](absl::string_view what) {
    return absl::DataLossError(absl::StrFormat("template store %s, modules %s: %s", path_,
                                               RowName(sqlite3_column_int64(s, 0), m.module.id),
                                               what));
  };
  if (m.module.id.empty()) return corrupt("id is not a non-empty text");
  if (sqlite3_column_type(s, 2) != SQLITE_TEXT) return corrupt("display_name is not text");
  m.module.display_name = ColumnText(s, 2);
  if (sqlite3_column_type(s, 3) != SQLITE_INTEGER || sqlite3_column_int64(s, 3) < 1) {
    return corrupt("version is not a positive integer");
  }
  m.module.version = sqlite3_column_int64(s, 3);
  if (sqlite3_column_type(s, 4) != SQLITE_INTEGER) {
    return corrupt("registered_unix_ms is not an integer");
  }
  m.module.registered_unix_ms = sqlite3_column_int64(s, 4);
  m.revision = sqlite3_column_int64(s, 5);
  return m;
}

absl::StatusOr<std::vector<StoredModule>> SqliteTemplateStore::LoadModules() {
  absl::MutexLock lock(&mu_);
  if (db_ == nullptr) return absl::FailedPreconditionError("the template store is closed");
  return ReadModules(nullptr);
}

absl::StatusOr<StoredModule> SqliteTemplateStore::GetModule(const std::string& id) {
  absl::MutexLock lock(&mu_);
  if (db_ == nullptr) return absl::FailedPreconditionError("the template store is closed");
  // One read transaction: the module row and its faces of one commit.
  if (absl::Status status = Exec("BEGIN"); !status.ok()) return status;
  absl::StatusOr<std::vector<StoredModule>> rows = ReadModules(&id);
  Exec("COMMIT").IgnoreError();
  if (!rows.ok()) return rows.status();
  if (rows->empty()) return ModuleNotFoundError(id);
  return std::move(rows->front());
}

absl::StatusOr<std::vector<StoredRevision>> SqliteTemplateStore::ListModuleRevisions() {
  absl::MutexLock lock(&mu_);
  if (db_ == nullptr) return absl::FailedPreconditionError("the template store is closed");
  Statement select;
  if (sqlite3_prepare_v2(db_, "SELECT id, revision FROM modules ORDER BY id", -1, &select.stmt,
                         nullptr) != SQLITE_OK) {
    return Error("listing the modules");
  }
  std::vector<StoredRevision> out;
  int rc = SQLITE_OK;
  while ((rc = sqlite3_step(select.stmt)) == SQLITE_ROW) {
    out.push_back({ColumnText(select.stmt, 0), sqlite3_column_int64(select.stmt, 1)});
  }
  if (rc != SQLITE_DONE) return Error("listing the modules");
  return out;
}

absl::StatusOr<StoredVersion> SqliteTemplateStore::PutModule(const Module& m, bool overwrite) {
  return PutVersioned("modules", m.id, overwrite, ModuleExistsError,
                      [&](const StoredVersion& assigned) { return WriteModule(m, assigned); });
}

absl::Status SqliteTemplateStore::WriteModule(const Module& m, const StoredVersion& assigned) {
  for (const ModuleFace& face : m.faces) {
    Statement held;
    if (sqlite3_prepare_v2(db_, "SELECT 1 FROM templates WHERE id = ?", -1, &held.stmt,
                           nullptr) != SQLITE_OK ||
        !BindText(held.stmt, 1, face.template_id)) {
      return Error("reading the face templates");
    }
    const int rc = sqlite3_step(held.stmt);
    if (rc == SQLITE_DONE) return FaceTemplateMissingError(m.id, face.id, face.template_id);
    if (rc != SQLITE_ROW) return Error("reading the face templates");
  }
  Statement upsert;
  Statement clear;
  Statement insert;
  bool ok =
      sqlite3_prepare_v2(db_,
                         "INSERT INTO modules (id, display_name, version, registered_unix_ms, "
                         "revision) VALUES (?, ?, ?, ?, ?) "
                         "ON CONFLICT(id) DO UPDATE SET display_name = excluded.display_name, "
                         "version = excluded.version, "
                         "registered_unix_ms = excluded.registered_unix_ms, "
                         "revision = excluded.revision",
                         -1, &upsert.stmt, nullptr) == SQLITE_OK &&
      sqlite3_prepare_v2(db_, "DELETE FROM module_faces WHERE module_id = ?", -1, &clear.stmt,
                         nullptr) == SQLITE_OK &&
      sqlite3_prepare_v2(db_,
                         "INSERT INTO module_faces (module_id, position, face_id, template_id, "
                         "placement) VALUES (?, ?, ?, ?, ?)",
                         -1, &insert.stmt, nullptr) == SQLITE_OK;
  ok = ok && BindText(upsert.stmt, 1, m.id) && BindText(upsert.stmt, 2, m.display_name) &&
       sqlite3_bind_int64(upsert.stmt, 3, assigned.version) == SQLITE_OK &&
       sqlite3_bind_int64(upsert.stmt, 4, m.registered_unix_ms) == SQLITE_OK &&
       sqlite3_bind_int64(upsert.stmt, 5, assigned.revision) == SQLITE_OK &&
       sqlite3_step(upsert.stmt) == SQLITE_DONE && BindText(clear.stmt, 1, m.id) &&
       sqlite3_step(clear.stmt) == SQLITE_DONE;
  for (size_t i = 0; ok && i < m.faces.size(); ++i) {
    const ModuleFace& face = m.faces[i];
    ok = BindText(insert.stmt, 1, m.id) &&
         sqlite3_bind_int64(insert.stmt, 2, static_cast<int64_t>(i)) == SQLITE_OK &&
         BindText(insert.stmt, 3, face.id) && BindText(insert.stmt, 4, face.template_id) &&
         BindBlob(insert.stmt, 5, EncodePlacement(face.placement)) &&
         sqlite3_step(insert.stmt) == SQLITE_DONE && sqlite3_reset(insert.stmt) == SQLITE_OK;
  }
  return ok ? absl::OkStatus() : Error("storing the module");
}

absl::Status SqliteTemplateStore::DeleteModule(const std::string& id) {
  return Transact([&]() -> absl::Status {
    Statement faces;
    Statement del;
    const bool ok = sqlite3_prepare_v2(db_, "DELETE FROM module_faces WHERE module_id = ?", -1,
                                       &faces.stmt, nullptr) == SQLITE_OK &&
                    sqlite3_prepare_v2(db_, "DELETE FROM modules WHERE id = ?", -1, &del.stmt,
                                       nullptr) == SQLITE_OK &&
                    BindText(faces.stmt, 1, id) && sqlite3_step(faces.stmt) == SQLITE_DONE &&
                    BindText(del.stmt, 1, id) && sqlite3_step(del.stmt) == SQLITE_DONE;
    if (!ok) return Error("deleting the module");
    return sqlite3_changes(db_) == 0 ? ModuleNotFoundError(id) : absl::OkStatus();
  });
}

StoreLocation SqliteTemplateStore::Locate(const std::string& id) const {
  absl::MutexLock lock(&mu_);
  std::string row = absl::StrFormat("id \"%s\"", id);
  Statement select;
  if (db_ != nullptr &&
      sqlite3_prepare_v2(db_, "SELECT rowid FROM templates WHERE id = ?", -1, &select.stmt,
                         nullptr) == SQLITE_OK &&
      BindText(select.stmt, 1, id) && sqlite3_step(select.stmt) == SQLITE_ROW) {
    row = RowName(sqlite3_column_int64(select.stmt, 0), id);
  }
  return StoreLocation{path_, row};
}

absl::Status SqliteTemplateStore::Close() {
  absl::MutexLock lock(&mu_);
  if (db_ == nullptr) return absl::OkStatus();
  // Folds the WAL back into the database file so that the directory holds one file at rest.
  absl::Status status = Exec("PRAGMA wal_checkpoint(TRUNCATE)");
  if (sqlite3_close(db_) != SQLITE_OK && status.ok()) status = Error("closing");
  db_ = nullptr;
  return status;
}

}  // namespace iamri::server
