// A TemplateStore on PostgreSQL that several iamri-server replicas share. One row per
// template (and per module, with a row per face); each Put or Delete is one transaction that
// also sends a NOTIFY with the template's id on kChannel (a module's on kModuleChannel), which
// every replica's WaitForChanges receives (LISTEN on a second connection). The schema is created
// and migrated at Open (table schema_version, under an advisory lock, so replicas starting together
// migrate once).
//
// A lost connection (the database restarted, the network broke) is re-established on the next
// call; calls meanwhile answer Unavailable. After the listening connection was re-established,
// WaitForChanges reports resync: notices sent in between are lost.
//
// Thread-safety: all methods may be called from any thread; queries are serialised on one
// connection under a mutex, WaitForChanges on the other.
#ifndef IAMRI_SERVER_POSTGRES_TEMPLATE_STORE_H_
#define IAMRI_SERVER_POSTGRES_TEMPLATE_STORE_H_

#include <atomic>
#include <functional>
#include <memory>
#include <string>
#include <vector>

#include <pqxx/connection>
#include <pqxx/dbtransaction>

#include "absl/base/thread_annotations.h"
#include "absl/synchronization/mutex.h"
#include "server/store/template_store.h"

namespace iamri::server {

class PostgresTemplateStore : public TemplateStore {
 public:
  // NOTIFY channel of template changes; the payload is the template id.
  static constexpr char kChannel[] = "iamri_templates";
  // NOTIFY channel of module changes; the payload is the module id.
  static constexpr char kModuleChannel[] = "iamri_modules";

  // Connects to `uri` (a libpq URI such as postgresql://USER@HOST:PORT/DB; connect_timeout and
  // TCP keepalive parameters are added when absent) and creates or migrates the schema.
  // Unavailable when the database cannot be reached, FailedPrecondition when its schema is
  // newer than this server's.
  static absl::StatusOr<std::unique_ptr<PostgresTemplateStore>> Open(const std::string& uri);

  ~PostgresTemplateStore() override;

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
  std::string name() const override { return name_; }
  bool shared() const override { return true; }
  absl::StatusOr<StoreChanges> WaitForChanges(absl::Duration timeout) override;
  absl::Status Close() override;

 private:
  class Listener;
  using Body = std::function<absl::Status(pqxx::dbtransaction&)>;

  PostgresTemplateStore(std::string uri, std::string name);
  // Runs `body` in one transaction on the query connection (connecting first when there is
  // none) and commits when it returns OK. Database errors become Unavailable (connection) or
  // Internal, prefixed with `what`.
  absl::Status Transact(const char* what, const Body& body);
  // Connects the listening connection when it has none; the caller holds listen_mu_.
  absl::Status ListenLocked() ABSL_EXCLUSIVE_LOCKS_REQUIRED(listen_mu_);

  const std::string uri_;   // As given, with the added parameters.
  const std::string name_;  // uri_ without a password.
  std::atomic<bool> closed_{false};
  absl::Mutex mu_;
  std::unique_ptr<pqxx::connection> connection_ ABSL_GUARDED_BY(mu_);
  absl::Mutex listen_mu_;
  std::unique_ptr<pqxx::connection> listen_connection_ ABSL_GUARDED_BY(listen_mu_);
  std::unique_ptr<Listener> listener_ ABSL_GUARDED_BY(listen_mu_);
  std::unique_ptr<Listener> module_listener_ ABSL_GUARDED_BY(listen_mu_);
  int listen_backend_pid_ ABSL_GUARDED_BY(listen_mu_) = 0;
  std::vector<std::string> pending_ ABSL_GUARDED_BY(listen_mu_);
  std::vector<std::string> pending_modules_ ABSL_GUARDED_BY(listen_mu_);
  bool resync_pending_ ABSL_GUARDED_BY(listen_mu_) = false;
};

}  // namespace iamri::server

#endif  // IAMRI_SERVER_POSTGRES_TEMPLATE_STORE_H_
