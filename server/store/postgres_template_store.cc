#include "server/store/postgres_template_store.h"

#include <map>
#include <pqxx/pqxx>
#include <utility>

#include "absl/strings/match.h"
#include "absl/strings/str_cat.h"
#include "absl/strings/str_format.h"
#include "absl/time/clock.h"
#include "core/status_macros.h"

namespace iamri::server {
namespace {

// Version of the schema below; schema_version holds the database's.
constexpr int kSchemaVersion = 2;
// kMigrations[v] takes the schema from version v to v + 1.
constexpr const char* kMigrations[kSchemaVersion] = {
    "CREATE SEQUENCE template_revision;"
    "CREATE TABLE templates ("
    "  id TEXT PRIMARY KEY,"
    "  display_name TEXT NOT NULL,"
    "  version BIGINT NOT NULL CHECK (version >= 1),"
    "  revision BIGINT NOT NULL,"  // nextval('template_revision') at every put.
    "  image_png BYTEA NOT NULL,"
    "  image_crc32 BIGINT NOT NULL,"  // ImageChecksum(image_png).
    "  outline BYTEA NOT NULL,"       // EncodeOutline; empty for the image rectangle.
    "  width_mm DOUBLE PRECISION,"
    "  height_mm DOUBLE PRECISION,"
    "  registered_unix_ms BIGINT NOT NULL,"
    "  CHECK ((width_mm IS NULL) = (height_mm IS NULL)))",
    // 1 -> 2: modules, their faces in order; a template a face names cannot be deleted.
    "CREATE TABLE modules ("
    "  id TEXT PRIMARY KEY,"
    "  display_name TEXT NOT NULL,"
    "  version BIGINT NOT NULL CHECK (version >= 1),"
    "  revision BIGINT NOT NULL,"  // nextval('template_revision'), one counter for both.
    "  registered_unix_ms BIGINT NOT NULL);"
    "CREATE TABLE module_faces ("
    "  module_id TEXT NOT NULL REFERENCES modules(id) ON DELETE CASCADE,"
    "  position INTEGER NOT NULL,"
    "  face_id TEXT NOT NULL,"
    "  template_id TEXT NOT NULL REFERENCES templates(id) ON DELETE RESTRICT,"
    "  placement BYTEA NOT NULL,"  // EncodePlacement.
    "  PRIMARY KEY (module_id, position),"
    "  UNIQUE (module_id, face_id));"
    "CREATE INDEX module_faces_template ON module_faces (template_id)",
};
// Key of the advisory lock that serialises schema changes among replicas.
constexpr int64_t kSchemaLockKey = 0x69616d7269;  // "iamri"
// Added to the URI when it sets none: seconds to wait for a connection, and TCP keepalives
// so that a database host that vanished is noticed within about 20 s.
constexpr const char* kDefaultParameters[][2] = {{"connect_timeout", "5"},
                                                 {"keepalives_idle", "10"},
                                                 {"keepalives_interval", "5"},
                                                 {"keepalives_count", "2"}};

constexpr char kSelectColumns[] =
    "SELECT id, display_name, version, revision, image_png, image_crc32, outline, width_mm, "
    "height_mm, registered_unix_ms FROM templates";
constexpr char kSelectModuleColumns[] =
    "SELECT id, display_name, version, revision, registered_unix_ms FROM modules";
constexpr char kSelectFaceColumns[] =
    "SELECT module_id, face_id, template_id, placement FROM module_faces";

std::string WithDefaultParameters(std::string uri) {
  for (const auto& [key, value] : kDefaultParameters) {
    if (absl::StrContains(uri, absl::StrCat(key, "="))) continue;
    absl::StrAppend(&uri, absl::StrContains(uri, '?') ? "&" : "?", key, "=", value);
  }
  return uri;
}

// `uri` without the password of its user info (scheme://user:password@host...).
std::string WithoutPassword(const std::string& uri) {
  const size_t authority = uri.find("://");
  if (authority == std::string::npos) return uri;
  const size_t at = uri.find('@', authority + 3);
  const size_t colon = uri.find(':', authority + 3);
  if (at == std::string::npos || colon == std::string::npos || colon > at) return uri;
  return uri.substr(0, colon) + uri.substr(at);
}

std::string RowName(const std::string& id) { return absl::StrFormat("row id \"%s\"", id); }

std::string Bytes(const pqxx::field& field) {
  const pqxx::binarystring bytes(field);
  return bytes.str();
}

absl::StatusOr<StoredTemplate> ReadRow(const pqxx::row& r, const std::string& store) {
  StoredTemplate t;
  t.id = r[0].as<std::string>();
  auto corrupt = [&](absl::string_view what) {
    return absl::DataLossError(
        absl::StrFormat("template store %s, %s: %s", store, RowName(t.id), what));
  };
  if (t.id.empty()) return corrupt("id is empty");
  t.display_name = r[1].as<std::string>();
  t.version = r[2].as<int64_t>();
  t.revision = r[3].as<int64_t>();
  t.image_png = Bytes(r[4]);
  if (r[5].as<int64_t>() != ImageChecksum(t.image_png)) {
    return corrupt(absl::StrFormat("image_png (%d bytes) does not match its CRC-32",
                                   t.image_png.size()));
  }
  absl::StatusOr<std::vector<cv::Point2d>> outline = DecodeOutline(Bytes(r[6]));
  if (!outline.ok()) return corrupt(outline.status().message());
  t.outline = *std::move(outline);
  if (!r[7].is_null()) t.physical_size = PhysicalSize{r[7].as<double>(), r[8].as<double>()};
  t.registered_unix_ms = r[9].as<int64_t>();
  return t;
}

absl::StatusOr<std::vector<StoredTemplate>> ReadRows(const pqxx::result& rows,
                                                     const std::string& store) {
  std::vector<StoredTemplate> out;
  out.reserve(rows.size());
  for (const pqxx::row& r : rows) {
    absl::StatusOr<StoredTemplate> t = ReadRow(r, store);
    if (!t.ok()) return t.status();
    out.push_back(*std::move(t));
  }
  return out;
}

// The modules of `modules` (kSelectModuleColumns) with their faces from `faces`
// (kSelectFaceColumns, ordered by module and position).
absl::StatusOr<std::vector<StoredModule>> ReadModules(const pqxx::result& modules,
                                                      const pqxx::result& faces,
                                                      const std::string& store) {
  std::vector<StoredModule> out;
  std::map<std::string, size_t> at;  // Module id -> index in `out`.
  for (const pqxx::row& r : modules) {
    StoredModule m;
    m.module.id = r[0].as<std::string>();
    m.module.display_name = r[1].as<std::string>();
    m.module.version = r[2].as<int64_t>();
    m.revision = r[3].as<int64_t>();
    m.module.registered_unix_ms = r[4].as<int64_t>();
    at[m.module.id] = out.size();
    out.push_back(std::move(m));
  }
  for (const pqxx::row& r : faces) {
    const std::string module_id = r[0].as<std::string>();
    ModuleFace face;
    face.id = r[1].as<std::string>();
    face.template_id = r[2].as<std::string>();
    absl::StatusOr<RigidTransform> placement = DecodePlacement(Bytes(r[3]));
    auto found = at.find(module_id);
    if (found == at.end()) continue;  // Its module row is not among those read.
    if (!placement.ok()) {
      return absl::DataLossError(absl::StrFormat(
          "template store %s, module_faces row (module \"%s\", face \"%s\"): %s", store,
          module_id, face.id, placement.status().message()));
    }
    face.placement = *placement;
    out[found->second].module.faces.push_back(std::move(face));
  }
  for (const StoredModule& m : out) {
    if (m.module.faces.empty()) {
      return absl::DataLossError(absl::StrFormat("template store %s, module \"%s\": no faces",
                                                 store, m.module.id));
    }
  }
  return out;
}

}  // namespace

class PostgresTemplateStore::Listener : public pqxx::notification_receiver {
 public:
  Listener(pqxx::connection& connection, const char* channel, std::vector<std::string>* ids)
      : pqxx::notification_receiver(connection, channel), ids_(ids) {}
  void operator()(const std::string& payload, int /*backend_pid*/) override {
    ids_->push_back(payload);
  }

 private:
  std::vector<std::string>* const ids_;
};

PostgresTemplateStore::PostgresTemplateStore(std::string uri, std::string name)
    : uri_(std::move(uri)), name_(std::move(name)) {}

PostgresTemplateStore::~PostgresTemplateStore() { Close().IgnoreError(); }

absl::StatusOr<std::unique_ptr<PostgresTemplateStore>> PostgresTemplateStore::Open(
    const std::string& uri) {
  std::unique_ptr<PostgresTemplateStore> store(
      new PostgresTemplateStore(WithDefaultParameters(uri), WithoutPassword(uri)));
  absl::Status status = store->Transact("creating the schema", [&](pqxx::dbtransaction& tx) {
    tx.exec_params("SELECT pg_advisory_xact_lock($1)", kSchemaLockKey);
    tx.exec("CREATE TABLE IF NOT EXISTS schema_version (version INTEGER NOT NULL)");
    const pqxx::result rows = tx.exec("SELECT version FROM schema_version");
    const int version = rows.empty() ? 0 : rows[0][0].as<int>();
    if (version > kSchemaVersion) {
      return absl::FailedPreconditionError(absl::StrFormat(
          "the template store %s has schema version %d; this server reads up to %d",
          store->name_, version, kSchemaVersion));
    }
    for (int v = version; v < kSchemaVersion; ++v) tx.exec(kMigrations[v]);
    tx.exec_params(rows.empty() ? "INSERT INTO schema_version VALUES ($1)"
                                : "UPDATE schema_version SET version = $1",
                   kSchemaVersion);
    return absl::OkStatus();
  });
  if (!status.ok()) return status;
  // Listen from the start: changes made while the registry loads are reported.
  absl::MutexLock lock(&store->listen_mu_);
  if (status = store->ListenLocked(); !status.ok()) return status;
  return store;
}

namespace {

// What an upsert of `id` into `table` that returns (version, revision) assigned; when it
// changed nothing (the id is held and the put does not overwrite), the error `exists` makes of
// the version held.
absl::StatusOr<StoredVersion> UpsertedVersion(pqxx::dbtransaction& tx, const pqxx::result& rows,
                                              const char* table, const std::string& id,
                                              absl::Status (*exists)(absl::string_view,
                                                                     int64_t)) {
  if (rows.empty()) {
    const pqxx::row held =
        tx.exec_params1(absl::StrCat("SELECT version FROM ", table, " WHERE id = $1"), id);
    return exists(id, held[0].as<int64_t>());
  }
  StoredVersion assigned;
  assigned.version = rows[0][0].as<int64_t>();
  assigned.revision = rows[0][1].as<int64_t>();
  return assigned;
}

}  // namespace

absl::Status PostgresTemplateStore::Transact(const char* what, const Body& body) {
  if (closed_) return absl::FailedPreconditionError("the template store is closed");
  absl::MutexLock lock(&mu_);
  // A connection that broke while idle (the database restarted) fails at BEGIN, before
  // anything was done: then one more attempt on a new connection.
  for (int attempt = 0;; ++attempt) {
    bool began = false;
    try {
      if (connection_ == nullptr) connection_ = std::make_unique<pqxx::connection>(uri_);
      pqxx::work tx(*connection_);
      began = true;
      absl::Status status = body(tx);
      if (!status.ok()) {
        tx.abort();
        return status;
      }
      tx.commit();
      return absl::OkStatus();
    } catch (const pqxx::foreign_key_violation& e) {
      // A template deleted while a module took it as a face on another replica (or the
      // reverse): the row locks make one wait for the other, and the second fails here.
      return absl::FailedPreconditionError(absl::StrFormat(
          "template store %s: %s: a module face and its template changed at once: %s", name_,
          what, e.what()));
    } catch (const pqxx::broken_connection& e) {
      connection_.reset();
      if (!began && attempt == 0) continue;
      return absl::UnavailableError(absl::StrFormat(
          "template store %s: %s: cannot reach the database: %s", name_, what, e.what()));
    } catch (const pqxx::in_doubt_error& e) {
      connection_.reset();
      return absl::UnavailableError(absl::StrFormat(
          "template store %s: %s: the connection broke during the commit: %s", name_, what,
          e.what()));
    } catch (const std::exception& e) {
      return absl::InternalError(
          absl::StrFormat("template store %s: %s failed: %s", name_, what, e.what()));
    }
  }
}

absl::StatusOr<std::vector<StoredTemplate>> PostgresTemplateStore::LoadAll() {
  absl::StatusOr<std::vector<StoredTemplate>> out;
  absl::Status status = Transact("reading the templates", [&](pqxx::dbtransaction& tx) {
    out = ReadRows(tx.exec(absl::StrCat(kSelectColumns, " ORDER BY id")), name_);
    return out.status();
  });
  if (!status.ok()) return status;
  return out;
}

absl::StatusOr<StoredTemplate> PostgresTemplateStore::Get(const std::string& id) {
  absl::StatusOr<std::vector<StoredTemplate>> rows;
  absl::Status status = Transact("reading a template", [&](pqxx::dbtransaction& tx) {
    rows = ReadRows(tx.exec_params(absl::StrCat(kSelectColumns, " WHERE id = $1"), id), name_);
    return rows.status();
  });
  if (!status.ok()) return status;
  if (rows->empty()) return TemplateNotFoundError(id);
  return std::move(rows->front());
}

absl::StatusOr<std::vector<StoredRevision>> PostgresTemplateStore::ListRevisions() {
  std::vector<StoredRevision> out;
  absl::Status status = Transact("listing the templates", [&](pqxx::dbtransaction& tx) {
    for (const pqxx::row& r : tx.exec("SELECT id, revision FROM templates ORDER BY id")) {
      out.push_back({r[0].as<std::string>(), r[1].as<int64_t>()});
    }
    return absl::OkStatus();
  });
  if (!status.ok()) return status;
  return out;
}

absl::StatusOr<StoredVersion> PostgresTemplateStore::Put(const StoredTemplate& t,
                                                         bool overwrite) {
  StoredVersion assigned;
  const std::string outline = EncodeOutline(t.outline);
  const std::string width = t.physical_size ? pqxx::to_string(t.physical_size->width_mm) : "";
  const std::string height = t.physical_size ? pqxx::to_string(t.physical_size->height_mm) : "";
  absl::Status status = Transact("storing the template", [&](pqxx::dbtransaction& tx) {
    const pqxx::result rows = tx.exec_params(
        "INSERT INTO templates AS t (id, display_name, version, revision, image_png, "
        "image_crc32, outline, width_mm, height_mm, registered_unix_ms) "
        "VALUES ($1, $2, 1, nextval('template_revision'), $3, $4, $5, $6, $7, $8) "
        "ON CONFLICT (id) DO UPDATE SET display_name = EXCLUDED.display_name, "
        "version = t.version + 1, revision = EXCLUDED.revision, image_png = EXCLUDED.image_png, "
        "image_crc32 = EXCLUDED.image_crc32, outline = EXCLUDED.outline, "
        "width_mm = EXCLUDED.width_mm, height_mm = EXCLUDED.height_mm, "
        "registered_unix_ms = EXCLUDED.registered_unix_ms WHERE $9::boolean "
        "RETURNING version, revision",
        t.id, t.display_name, pqxx::binarystring(t.image_png.data(), t.image_png.size()),
        int64_t{ImageChecksum(t.image_png)}, pqxx::binarystring(outline.data(), outline.size()),
        t.physical_size ? width.c_str() : nullptr, t.physical_size ? height.c_str() : nullptr,
        t.registered_unix_ms, overwrite);
    IAMRI_ASSIGN_OR_RETURN(assigned,
                           UpsertedVersion(tx, rows, "templates", t.id, TemplateExistsError));
    tx.exec_params("SELECT pg_notify($1, $2)", kChannel, t.id);
    return absl::OkStatus();
  });
  if (!status.ok()) return status;
  return assigned;
}

absl::Status PostgresTemplateStore::Delete(const std::string& id) {
  return Transact("deleting the template", [&](pqxx::dbtransaction& tx) {
    const pqxx::result users = tx.exec_params(
        "SELECT module_id FROM module_faces WHERE template_id = $1 ORDER BY module_id LIMIT 1",
        id);
    if (!users.empty()) return TemplateInUseError(id, users[0][0].as<std::string>());
    if (tx.exec_params("DELETE FROM templates WHERE id = $1", id).affected_rows() == 0) {
      return TemplateNotFoundError(id);
    }
    tx.exec_params("SELECT pg_notify($1, $2)", kChannel, id);
    return absl::OkStatus();
  });
}

absl::StatusOr<std::vector<StoredModule>> PostgresTemplateStore::LoadModules() {
  absl::StatusOr<std::vector<StoredModule>> out;
  absl::Status status = Transact("reading the modules", [&](pqxx::dbtransaction& tx) {
    out = ReadModules(tx.exec(absl::StrCat(kSelectModuleColumns, " ORDER BY id")),
                      tx.exec(absl::StrCat(kSelectFaceColumns, " ORDER BY module_id, position")),
                      name_);
    return out.status();
  });
  if (!status.ok()) return status;
  return out;
}

absl::StatusOr<StoredModule> PostgresTemplateStore::GetModule(const std::string& id) {
  absl::StatusOr<std::vector<StoredModule>> rows;
  absl::Status status = Transact("reading a module", [&](pqxx::dbtransaction& tx) {
    rows = ReadModules(
        tx.exec_params(absl::StrCat(kSelectModuleColumns, " WHERE id = $1"), id),
        tx.exec_params(absl::StrCat(kSelectFaceColumns, " WHERE module_id = $1 ORDER BY position"),
                       id),
        name_);
    return rows.status();
  });
  if (!status.ok()) return status;
  if (rows->empty()) return ModuleNotFoundError(id);
  return std::move(rows->front());
}

absl::StatusOr<std::vector<StoredRevision>> PostgresTemplateStore::ListModuleRevisions() {
  std::vector<StoredRevision> out;
  absl::Status status = Transact("listing the modules", [&](pqxx::dbtransaction& tx) {
    for (const pqxx::row& r : tx.exec("SELECT id, revision FROM modules ORDER BY id")) {
      out.push_back({r[0].as<std::string>(), r[1].as<int64_t>()});
    }
    return absl::OkStatus();
  });
  if (!status.ok()) return status;
  return out;
}

absl::StatusOr<StoredVersion> PostgresTemplateStore::PutModule(const Module& m, bool overwrite) {
  StoredVersion assigned;
  absl::Status status = Transact("storing the module", [&](pqxx::dbtransaction& tx) {
    // FOR KEY SHARE: no replica deletes a face's template before this commits.
    for (const ModuleFace& face : m.faces) {
      if (tx.exec_params("SELECT 1 FROM templates WHERE id = $1 FOR KEY SHARE", face.template_id)
              .empty()) {
        return FaceTemplateMissingError(m.id, face.id, face.template_id);
      }
    }
    const pqxx::result rows = tx.exec_params(
        "INSERT INTO modules AS m (id, display_name, version, revision, registered_unix_ms) "
        "VALUES ($1, $2, 1, nextval('template_revision'), $3) "
        "ON CONFLICT (id) DO UPDATE SET display_name = EXCLUDED.display_name, "
        "version = m.version + 1, revision = EXCLUDED.revision, "
        "registered_unix_ms = EXCLUDED.registered_unix_ms WHERE $4::boolean "
        "RETURNING version, revision",
        m.id, m.display_name, m.registered_unix_ms, overwrite);
    IAMRI_ASSIGN_OR_RETURN(assigned,
                           UpsertedVersion(tx, rows, "modules", m.id, ModuleExistsError));
    tx.exec_params("DELETE FROM module_faces WHERE module_id = $1", m.id);
    for (size_t i = 0; i < m.faces.size(); ++i) {
      const std::string placement = EncodePlacement(m.faces[i].placement);
      tx.exec_params(
          "INSERT INTO module_faces (module_id, position, face_id, template_id, placement) "
          "VALUES ($1, $2, $3, $4, $5)",
          m.id, static_cast<int>(i), m.faces[i].id, m.faces[i].template_id,
          pqxx::binarystring(placement.data(), placement.size()));
    }
    tx.exec_params("SELECT pg_notify($1, $2)", kModuleChannel, m.id);
    return absl::OkStatus();
  });
  if (!status.ok()) return status;
  return assigned;
}

absl::Status PostgresTemplateStore::DeleteModule(const std::string& id) {
  return Transact("deleting the module", [&](pqxx::dbtransaction& tx) {
    if (tx.exec_params("DELETE FROM modules WHERE id = $1", id).affected_rows() == 0) {
      return ModuleNotFoundError(id);
    }
    tx.exec_params("SELECT pg_notify($1, $2)", kModuleChannel, id);
    return absl::OkStatus();
  });
}

StoreLocation PostgresTemplateStore::Locate(const std::string& id) const {
  return StoreLocation{name_, RowName(id)};
}

absl::Status PostgresTemplateStore::ListenLocked() {
  if (listen_connection_ != nullptr) return absl::OkStatus();
  try {
    auto connection = std::make_unique<pqxx::connection>(uri_);
    listener_ = std::make_unique<Listener>(*connection, kChannel, &pending_);
    module_listener_ =
        std::make_unique<Listener>(*connection, kModuleChannel, &pending_modules_);
    listen_backend_pid_ = connection->backendpid();
    listen_connection_ = std::move(connection);
    return absl::OkStatus();
  } catch (const std::exception& e) {
    listener_.reset();
    module_listener_.reset();
    return absl::UnavailableError(absl::StrFormat(
        "template store %s: cannot listen for changes: %s", name_, e.what()));
  }
}

absl::StatusOr<StoreChanges> PostgresTemplateStore::WaitForChanges(absl::Duration timeout) {
  const absl::Time deadline = absl::Now() + timeout;
  absl::Status status = absl::OkStatus();
  {
    absl::MutexLock lock(&listen_mu_);
    if (closed_) return absl::FailedPreconditionError("the template store is closed");
    if (listen_connection_ == nullptr) {
      status = ListenLocked();
      resync_pending_ = true;  // Whatever happened while there was no listener is unknown.
    }
    if (status.ok()) {
      try {
        const int64_t us = std::max<int64_t>(0, absl::ToInt64Microseconds(timeout));
        listen_connection_->await_notification(us / 1000000, us % 1000000);
        // libpqxx may re-establish a broken connection by itself (and LISTEN again): a new
        // backend means notices may have been lost.
        if (listen_connection_->backendpid() != listen_backend_pid_) resync_pending_ = true;
        listen_backend_pid_ = listen_connection_->backendpid();
      } catch (const std::exception& e) {
        listener_.reset();
        module_listener_.reset();
        listen_connection_.reset();
        resync_pending_ = true;
        status = absl::UnavailableError(absl::StrFormat(
            "template store %s: lost the connection listening for changes: %s", name_, e.what()));
      }
    }
    if (status.ok()) {
      StoreChanges changes;
      changes.ids.swap(pending_);
      changes.module_ids.swap(pending_modules_);
      changes.resync = std::exchange(resync_pending_, false);
      return changes;
    }
  }
  // Unreachable database: wait out the timeout (without the lock) so callers do not spin.
  absl::SleepFor(deadline - absl::Now());
  return status;
}

absl::Status PostgresTemplateStore::Close() {
  if (closed_.exchange(true)) return absl::OkStatus();
  {
    absl::MutexLock lock(&listen_mu_);
    listener_.reset();  // Before its connection.
    module_listener_.reset();
    listen_connection_.reset();
  }
  absl::MutexLock lock(&mu_);
  connection_.reset();
  return absl::OkStatus();
}

}  // namespace iamri::server
