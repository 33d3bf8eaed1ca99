// The templates the server identifies: prepared once (features in memory) and persisted in a
// TemplateStore. Identification takes a snapshot of shared, immutable templates, so it runs on
// while a template is replaced or deleted.
//
// With a shared store (several replicas), Refresh and Resync bring the registry up to date with
// changes made through other replicas; the store, not the registry, decides whether an id is
// taken or unknown.
//
// Every change makes a new index over all templates (core/template_index.h) that identify
// searches them with, from the one before (TemplateIndex::With: the tables are shared and grown,
// not rebuilt); the old index stays valid for the identifications that hold it.
//
// Thread-safety: all methods may be called from any thread. Lookups take a short reader lock
// and never wait for the store; registrations, deletions and refreshes are serialised among
// themselves, and their feature extraction, index update and store calls run without blocking
// lookups.
#ifndef IAMRI_SERVER_TEMPLATE_REGISTRY_H_
#define IAMRI_SERVER_TEMPLATE_REGISTRY_H_

#include <map>
#include <memory>
#include <opencv2/core.hpp>
#include <optional>
#include <string>
#include <vector>

#include "absl/base/thread_annotations.h"
#include "absl/status/status.h"
#include "absl/status/statusor.h"
#include "absl/strings/string_view.h"
#include "absl/synchronization/mutex.h"
#include "core/identifier.h"
#include "proto/iamri/template_info.h"
#include "server/store/template_store.h"

namespace iamri::server {

// A template ready for identification; immutable.
struct RegisteredTemplate {
  TemplateInfo info;
  int64_t revision = 0;  // StoredTemplate::revision of the version held.
  std::shared_ptr<const iamri::Template> prepared;
};

// A template to register (the client library's TemplateSpec, with the image decoded).
struct TemplateSpec {
  std::string id;
  std::string display_name;
  cv::Mat image;                     // 8-bit gray or BGR.
  std::vector<cv::Point2d> outline;  // Empty: the image rectangle.
  std::optional<PhysicalSize> physical_size;
  bool overwrite = false;
};

struct TemplatePage {
  std::vector<TemplateInfo> templates;
  std::string next_page_token;  // Empty on the last page.
};

// A module as held; immutable.
struct RegisteredModule {
  std::shared_ptr<const Module> module;
  int64_t revision = 0;  // StoredModule::revision of the version held.
};

struct ModulePage {
  std::vector<Module> modules;
  std::string next_page_token;  // Empty on the last page.
};

class TemplateRegistry {
 public:
  struct Options {
    // Templates held at most; registering one more is ResourceExhausted.
    int max_templates = 1000;
    // Longest display name, bytes.
    int max_display_name_bytes = 256;
    // ListTemplates page size when the request gives none, and the largest allowed.
    int default_page_size = 100;
    int max_page_size = 1000;
    // Modules held at most; registering one more is ResourceExhausted.
    int max_modules = 1000;

    absl::Status Validate() const;
  };

  // Loads and prepares every template and module of `store`. A row that cannot be used is an error
  // naming the store file and the row. `identifier` and `store` must outlive the registry.
  static absl::StatusOr<std::unique_ptr<TemplateRegistry>> Create(
      const Options& options, const iamri::Identifier* identifier, TemplateStore* store);

  // Prepares and stores a template. Errors: InvalidArgument (id, display name, image,
  // outline, physical size), AlreadyExists (id taken without overwrite, by other
  // content: the same content again answers the template held, so a retry is safe),
  // ResourceExhausted (max_templates), FailedPrecondition (too little texture), store errors.
  absl::StatusOr<TemplateInfo> Register(const TemplateSpec& spec);

  // NotFound for an unknown id; InvalidArgument for a malformed one.
  absl::StatusOr<TemplateInfo> Get(const std::string& id) const;
  absl::Status Delete(const std::string& id);

  // Templates ordered by id after `page_token` (the last id of the previous page).
  // page_size 0 uses the default; InvalidArgument for a negative or too large size or a
  // malformed token.
  absl::StatusOr<TemplatePage> List(int page_size, const std::string& page_token) const;

  // The templates of `ids` in that order, each once (repeated ids are collapsed), or all in id
  // order when `ids` is empty. NotFound names the first unknown id; InvalidArgument when `ids`
  // holds more than max_templates ids.
  absl::StatusOr<std::vector<std::shared_ptr<const RegisteredTemplate>>> Resolve(
      const std::vector<std::string>& ids) const;

  // The index over every template held (templates() in id order): a snapshot that stays valid
  // while templates change.
  std::shared_ptr<const iamri::TemplateIndex> Index() const;

  int size() const;

  // The stored image (PNG) of `held`'s version, read from the store: prepared templates keep
  // no image (memory). Aborted when the store holds another version meanwhile; store errors.
  absl::StatusOr<std::string> StoredImagePng(const RegisteredTemplate& held) const;

  // Validates and stores a module (its placements made exactly orthonormal). Errors:
  // InvalidArgument (ValidateModule, display name), AlreadyExists (id taken without overwrite,
  // by other content: the same module again answers the one held), FailedPrecondition (a face's
  // template is not registered or has no physical size), ResourceExhausted (max_modules), store
  // errors.
  absl::StatusOr<Module> RegisterModule(const Module& module, bool overwrite);
  // NotFound for an unknown id; InvalidArgument for a malformed one.
  absl::StatusOr<Module> GetModule(const std::string& id) const;
  absl::Status DeleteModule(const std::string& id);
  // Modules ordered by id after `page_token`, as List.
  absl::StatusOr<ModulePage> ListModules(int page_size, const std::string& page_token) const;
  // The modules of `ids` in that order, each once, or all in id order when `ids` is empty.
  // NotFound names the first unknown id.
  absl::StatusOr<std::vector<std::shared_ptr<const Module>>> ResolveModules(
      const std::vector<std::string>& ids) const;
  int module_count() const;

  // Reads template `id` from the store and holds what it holds: the stored version when its
  // revision differs from the one held (prepared first), nothing when the store has none.
  // Store errors and rows that cannot be prepared leave the registry as it was.
  absl::Status Refresh(const std::string& id);
  // The same for module `id`.
  absl::Status RefreshModule(const std::string& id);
  // Compares every template's and module's id and revision with the store's and refreshes
  // those that differ; returns the first error (the other ids are refreshed all the same).
  absl::Status Resync();

 private:
  TemplateRegistry(const Options& options, const iamri::Identifier* identifier,
                   TemplateStore* store);
  // The core template of `stored` from its decoded image, its physical size and version set.
  absl::StatusOr<std::shared_ptr<iamri::Template>> PrepareCore(const StoredTemplate& stored,
                                                               const cv::Mat& gray) const;
  // The entry holding `prepared`, its info from `stored`.
  static std::shared_ptr<RegisteredTemplate> MakeEntry(
      const StoredTemplate& stored, std::shared_ptr<const iamri::Template> prepared);
  // Decodes the stored image and prepares it; errors name the store and the row.
  absl::StatusOr<std::shared_ptr<const RegisteredTemplate>> PrepareStored(
      const StoredTemplate& stored) const;
  // The index over the templates held, with `id` replaced by `entry` (removed when null), made
  // from the index held (TemplateIndex::With).
  absl::StatusOr<std::shared_ptr<const iamri::TemplateIndex>> IndexWith(
      const std::string& id, const std::shared_ptr<const RegisteredTemplate>& entry) const
      ABSL_EXCLUSIVE_LOCKS_REQUIRED(write_mu_) ABSL_LOCKS_EXCLUDED(mu_);
  // Holds `entry` for `id` (removes it when null) with `index`, made by IndexWith.
  void Commit(const std::string& id, std::shared_ptr<const RegisteredTemplate> entry,
              std::shared_ptr<const iamri::TemplateIndex> index)
      ABSL_EXCLUSIVE_LOCKS_REQUIRED(write_mu_) ABSL_LOCKS_EXCLUDED(mu_);
  // Holds `stored` for its id after checking it (a store row that ValidateModule refuses is
  // DataLoss naming the store).
  absl::Status HoldStoredModule(const StoredModule& stored) ABSL_EXCLUSIVE_LOCKS_REQUIRED(mu_);
  // FailedPrecondition unless every face of `module` names a held template with a physical
  // size (what its pose needs).
  absl::Status CheckFaceTemplates(const Module& module) const ABSL_LOCKS_EXCLUDED(mu_);

  const Options options_;
  const iamri::Identifier* const identifier_;
  TemplateStore* const store_;
  // Held across a whole registration, deletion or refresh (check, store call, swap), before
  // mu_.
  absl::Mutex write_mu_;
  mutable absl::Mutex mu_ ABSL_ACQUIRED_AFTER(write_mu_);
  std::map<std::string, std::shared_ptr<const RegisteredTemplate>> templates_ ABSL_GUARDED_BY(mu_);
  std::shared_ptr<const iamri::TemplateIndex> index_ ABSL_GUARDED_BY(mu_);
  std::map<std::string, RegisteredModule> modules_ ABSL_GUARDED_BY(mu_);
};

}  // namespace iamri::server

#endif  // IAMRI_SERVER_TEMPLATE_REGISTRY_H_
