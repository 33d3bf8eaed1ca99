#include "server/sqlite_template_store.h"

#include <sqlite3.h>

#include <cerrno>
#include <cstring>
#include <filesystem>
#include <system_error>
#include <utility>

#include "absl/strings/str_format.h"
#include "core/status_macros.h"

namespace iamri::server {
namespace {

// Schema version kept in PRAGMA user_version.
constexpr int kSchemaVersion = 1;
// How long a statement waits for a lock held by another connection, milliseconds.
constexpr int kBusyTimeoutMs = 5000;
// Bytes of one outline point: two IEEE-754 doubles, little-endian.
constexpr size_t kPointBytes = 16;
constexpr int kBitsPerByte = 8;

constexpr char kCreateTable[] =
    "CREATE TABLE IF NOT EXISTS templates ("
    "  id TEXT PRIMARY KEY NOT NULL,"
    "  display_name TEXT NOT NULL,"
    "  version INTEGER NOT NULL,"
    "  image_png BLOB NOT NULL,"
    "  outline BLOB NOT NULL,"  // kPointBytes per point; empty for the image rectangle.
    "  width_mm REAL,"          // NULL when no physical size was given.
    "  height_mm REAL,"
    "  registered_unix_ms INTEGER NOT NULL)";

void AppendDouble(double value, std::string* out) {
  uint64_t bits = 0;
  std::memcpy(&bits, &value, sizeof(bits));
  for (size_t i = 0; i < sizeof(bits); ++i) {
    out->push_back(static_cast<char>((bits >> (kBitsPerByte * i)) & 0xFF));
  }
}

double ReadDouble(const unsigned char* p) {
  uint64_t bits = 0;
  for (size_t i = 0; i < sizeof(bits); ++i) bits |= uint64_t{p[i]} << (kBitsPerByte * i);
  double value = 0.0;
  std::memcpy(&value, &bits, sizeof(value));
  return value;
}

// Finalises a statement when it goes out of scope.
struct Statement {
  sqlite3_stmt* stmt = nullptr;
  ~Statement() { sqlite3_finalize(stmt); }
};

std::string RowName(int64_t rowid, const std::string& id) {
  return absl::StrFormat("row %d (id \"%s\")", rowid, id);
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
  const std::string path = (std::filesystem::path(data_dir) / kFileName).string();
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
  for (const char* sql : {"PRAGMA journal_mode=WAL", "PRAGMA synchronous=FULL", kCreateTable}) {
    IAMRI_RETURN_IF_ERROR(store->Exec(sql));
  }
  if (absl::Status status =
          store->Exec(absl::StrFormat("PRAGMA user_version=%d", kSchemaVersion).c_str());
      !status.ok()) {
    return status;
  }
  return store;
}

SqliteTemplateStore::SqliteTemplateStore(std::string path, sqlite3* db)
    : path_(std::move(path)), db_(db) {}

SqliteTemplateStore::~SqliteTemplateStore() { Close().IgnoreError(); }

absl::Status SqliteTemplateStore::Error(const char* what) const {
  return absl::InternalError(
      absl::StrFormat("template store %s: %s failed: %s", path_, what, sqlite3_errmsg(db_)));
}

absl::Status SqliteTemplateStore::Exec(const char* sql) {
  char* message = nullptr;
  if (sqlite3_exec(db_, sql, nullptr, nullptr, &message) != SQLITE_OK) {
    absl::Status status =
        absl::InternalError(absl::StrFormat("template store %s: \"%s\" failed: %s", path_, sql,
                                            message ? message : sqlite3_errmsg(db_)));
    sqlite3_free(message);
    return status;
  }
  return absl::OkStatus();
}

absl::StatusOr<std::vector<StoredTemplate>> SqliteTemplateStore::LoadAll() {
  absl::MutexLock lock(&mu_);
  if (db_ == nullptr) return absl::FailedPreconditionError("the template store is closed");
  Statement select;
  if (sqlite3_prepare_v2(db_,
                         "SELECT rowid, id, display_name, version, image_png, outline, width_mm, "
                         "height_mm, registered_unix_ms FROM templates ORDER BY id",
                         -1, &select.stmt, nullptr) != SQLITE_OK) {
    return Error("reading the templates");
  }
  std::vector<StoredTemplate> out;
  int rc = SQLITE_OK;
  while ((rc = sqlite3_step(select.stmt)) == SQLITE_ROW) {
    sqlite3_stmt* s = select.stmt;
    const int64_t rowid = sqlite3_column_int64(s, 0);
    StoredTemplate t;
    if (sqlite3_column_type(s, 1) == SQLITE_TEXT) {
      t.id = reinterpret_cast<const char*>(sqlite3_column_text(s, 1));
    }
    auto corrupt = [&](const char* what) {
      return absl::DataLossError(
          absl::StrFormat("template store %s, %s: %s", path_, RowName(rowid, t.id), what));
    };
    if (t.id.empty()) return corrupt("id is not a non-empty text");
    if (sqlite3_column_type(s, 2) != SQLITE_TEXT) return corrupt("display_name is not text");
    t.display_name = reinterpret_cast<const char*>(sqlite3_column_text(s, 2));
    if (sqlite3_column_type(s, 3) != SQLITE_INTEGER || sqlite3_column_int64(s, 3) < 1) {
      return corrupt("version is not a positive integer");
    }
    t.version = sqlite3_column_int64(s, 3);
    if (sqlite3_column_type(s, 4) != SQLITE_BLOB) return corrupt("image_png is not a blob");
    t.image_png.assign(static_cast<const char*>(sqlite3_column_blob(s, 4)),
                       sqlite3_column_bytes(s, 4));
    const int outline_type = sqlite3_column_type(s, 5);
    const size_t outline_bytes = sqlite3_column_bytes(s, 5);
    if ((outline_type != SQLITE_BLOB && outline_bytes != 0) || outline_bytes % kPointBytes != 0) {
      return corrupt("outline is not a blob of (x, y) doubles");
    }
    const auto* p = static_cast<const unsigned char*>(sqlite3_column_blob(s, 5));
    for (size_t i = 0; i < outline_bytes; i += kPointBytes) {
      t.outline.emplace_back(ReadDouble(p + i), ReadDouble(p + i + sizeof(double)));
    }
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
    out.push_back(std::move(t));
  }
  if (rc != SQLITE_DONE) return Error("reading the templates");
  return out;
}

absl::Status SqliteTemplateStore::Put(const StoredTemplate& t) {
  absl::MutexLock lock(&mu_);
  if (db_ == nullptr) return absl::FailedPreconditionError("the template store is closed");
  std::string outline;
  for (const cv::Point2d& point : t.outline) {
    AppendDouble(point.x, &outline);
    AppendDouble(point.y, &outline);
  }
  IAMRI_RETURN_IF_ERROR(Exec("BEGIN IMMEDIATE"));
  Statement upsert;
  bool ok =
      sqlite3_prepare_v2(db_,
                         "INSERT INTO templates (id, display_name, version, image_png, outline, "
                         "width_mm, height_mm, registered_unix_ms) VALUES (?, ?, ?, ?, ?, ?, ?, ?) "
                         "ON CONFLICT(id) DO UPDATE SET display_name = excluded.display_name, "
                         "version = excluded.version, image_png = excluded.image_png, "
                         "outline = excluded.outline, width_mm = excluded.width_mm, "
                         "height_mm = excluded.height_mm, "
                         "registered_unix_ms = excluded.registered_unix_ms",
                         -1, &upsert.stmt, nullptr) == SQLITE_OK;
  if (ok) {
    sqlite3_stmt* s = upsert.stmt;
    ok = sqlite3_bind_text(s, 1, t.id.data(), t.id.size(), SQLITE_TRANSIENT) == SQLITE_OK &&
         sqlite3_bind_text(s, 2, t.display_name.data(), t.display_name.size(), SQLITE_TRANSIENT) ==
             SQLITE_OK &&
         sqlite3_bind_int64(s, 3, t.version) == SQLITE_OK &&
         sqlite3_bind_blob(s, 4, t.image_png.data(), t.image_png.size(), SQLITE_TRANSIENT) ==
             SQLITE_OK &&
         sqlite3_bind_blob(s, 5, outline.data(), outline.size(), SQLITE_TRANSIENT) == SQLITE_OK &&
         (t.physical_size ? sqlite3_bind_double(s, 6, t.physical_size->width_mm)
                          : sqlite3_bind_null(s, 6)) == SQLITE_OK &&
         (t.physical_size ? sqlite3_bind_double(s, 7, t.physical_size->height_mm)
                          : sqlite3_bind_null(s, 7)) == SQLITE_OK &&
         sqlite3_bind_int64(s, 8, t.registered_unix_ms) == SQLITE_OK &&
         sqlite3_step(s) == SQLITE_DONE;
  }
  if (!ok) {
    absl::Status status = Error("storing the template");
    Exec("ROLLBACK").IgnoreError();
    return status;
  }
  return Exec("COMMIT");
}

absl::Status SqliteTemplateStore::Delete(const std::string& id) {
  absl::MutexLock lock(&mu_);
  if (db_ == nullptr) return absl::FailedPreconditionError("the template store is closed");
  Statement del;
  if (sqlite3_prepare_v2(db_, "DELETE FROM templates WHERE id = ?", -1, &del.stmt, nullptr) !=
          SQLITE_OK ||
      sqlite3_bind_text(del.stmt, 1, id.data(), id.size(), SQLITE_TRANSIENT) != SQLITE_OK ||
      sqlite3_step(del.stmt) != SQLITE_DONE) {
    return Error("deleting the template");
  }
  if (sqlite3_changes(db_) == 0) {
    return absl::NotFoundError(absl::StrFormat("no template with id \"%s\"", id));
  }
  return absl::OkStatus();
}

StoreLocation SqliteTemplateStore::Locate(const std::string& id) const {
  absl::MutexLock lock(&mu_);
  std::string row = absl::StrFormat("id \"%s\"", id);
  Statement select;
  if (db_ != nullptr &&
      sqlite3_prepare_v2(db_, "SELECT rowid FROM templates WHERE id = ?", -1, &select.stmt,
                         nullptr) == SQLITE_OK &&
      sqlite3_bind_text(select.stmt, 1, id.data(), id.size(), SQLITE_TRANSIENT) == SQLITE_OK &&
      sqlite3_step(select.stmt) == SQLITE_ROW) {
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
