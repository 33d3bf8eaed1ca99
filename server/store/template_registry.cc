#include "server/store/template_registry.h"

#include <algorithm>
#include <cmath>
#include <iterator>
#include <opencv2/imgcodecs.hpp>
#include <utility>

#include "absl/container/flat_hash_set.h"
#include "absl/strings/match.h"
#include "absl/strings/str_format.h"
#include "absl/time/clock.h"
#include "absl/time/time.h"
#include "core/extractor.h"
#include "core/module.h"
#include "core/status_macros.h"
#include "core/template_id.h"

namespace iamri::server {
namespace {

absl::Status ValidateDisplayName(absl::string_view name, int max_bytes) {
  if (static_cast<int>(name.size()) > max_bytes) {
    return absl::InvalidArgumentError(absl::StrFormat(
        "display name of %d bytes exceeds the limit of %d bytes", name.size(), max_bytes));
  }
  // Every store keeps a name as text, and PostgreSQL text cannot hold NUL.
  if (absl::StrContains(name, absl::string_view("\0", 1))) {
    return absl::InvalidArgumentError("display name holds a NUL byte; names are text");
  }
  return absl::OkStatus();
}

// True when both rows hold the same image (its PNG, which this registry encodes from the gray
// pixels: the same pixels give the same bytes), outline, name and physical size: a
// registration sent again (a retry after a lost answer) is then answered with the template
// already held. Compared on the stored rows, as a prepared template keeps no image.
bool SameContent(const StoredTemplate& a, const StoredTemplate& b) {
  const auto same_size = [](const std::optional<PhysicalSize>& p,
                            const std::optional<PhysicalSize>& q) {
    return p.has_value() == q.has_value() &&
           (!p || (p->width_mm == q->width_mm && p->height_mm == q->height_mm));
  };
  return a.display_name == b.display_name && a.outline == b.outline &&
         same_size(a.physical_size, b.physical_size) && a.image_png == b.image_png;
}

// True when both modules hold the same name and faces (ids, templates, placements).
bool SameModule(const Module& a, const Module& b) {
  if (a.display_name != b.display_name || a.faces.size() != b.faces.size()) return false;
  for (size_t i = 0; i < a.faces.size(); ++i) {
    const ModuleFace& f = a.faces[i];
    const ModuleFace& g = b.faces[i];
    if (f.id != g.id || f.template_id != g.template_id ||
        f.placement.rotation != g.placement.rotation ||
        f.placement.translation_mm != g.placement.translation_mm) {
      return false;
    }
  }
  return true;
}

// Page sizes and tokens of List and ListModules: the size to use, or InvalidArgument.
absl::StatusOr<int> PageLimit(int page_size, const std::string& page_token, int default_size,
                              int max_size) {
  if (page_size < 0 || page_size > max_size) {
    return absl::InvalidArgumentError(
        absl::StrFormat("page size must be in [0, %d], got %d", max_size, page_size));
  }
  if (!page_token.empty()) {
    if (absl::Status status = ValidateTemplateId(page_token); !status.ok()) {
      return absl::InvalidArgumentError("bad page token: pass next_page_token unchanged");
    }
  }
  return page_size == 0 ? default_size : page_size;
}

// Prefixes `status` with the store file and row, keeping its code.
absl::Status AtRow(const StoreLocation& where, const absl::Status& status) {
  return absl::Status(status.code(), absl::StrFormat("template store %s, %s: %s", where.store,
                                                     where.row, status.message()));
}

}  // namespace

absl::Status TemplateRegistry::Options::Validate() const {
  if (max_templates <= 0) {
    return absl::InvalidArgumentError(
        absl::StrFormat("max templates must be > 0, got %d", max_templates));
  }
  if (max_display_name_bytes <= 0) {
    return absl::InvalidArgumentError("max display name bytes must be > 0");
  }
  if (max_modules <= 0) {
    return absl::InvalidArgumentError(
        absl::StrFormat("max modules must be > 0, got %d", max_modules));
  }
  if (default_page_size <= 0 || max_page_size < default_page_size) {
    return absl::InvalidArgumentError(absl::StrFormat(
        "page sizes must satisfy 0 < default (%d) <= max (%d)", default_page_size, max_page_size));
  }
  return absl::OkStatus();
}

TemplateRegistry::TemplateRegistry(const Options& options, const iamri::Identifier* identifier,
                                   TemplateStore* store)
    : options_(options), identifier_(identifier), store_(store) {}

absl::StatusOr<std::unique_ptr<TemplateRegistry>> TemplateRegistry::Create(
    const Options& options, const iamri::Identifier* identifier, TemplateStore* store) {
  IAMRI_RETURN_IF_ERROR(options.Validate());
  std::unique_ptr<TemplateRegistry> registry(new TemplateRegistry(options, identifier, store));
  absl::StatusOr<std::vector<StoredTemplate>> stored = store->LoadAll();
  if (!stored.ok()) return stored.status();
  absl::MutexLock lock(&registry->mu_);
  for (const StoredTemplate& t : *stored) {
    absl::StatusOr<std::shared_ptr<const RegisteredTemplate>> prepared = registry->PrepareStored(t);
    if (!prepared.ok()) return prepared.status();
    registry->templates_[t.id] = *std::move(prepared);
  }
  if (static_cast<int>(registry->templates_.size()) > options.max_templates) {
    return absl::FailedPreconditionError(absl::StrFormat(
        "the template store holds %d templates, more than the limit of %d (--max-templates)",
        registry->templates_.size(), options.max_templates));
  }
  absl::StatusOr<std::vector<StoredModule>> modules = store->LoadModules();
  if (!modules.ok()) return modules.status();
  for (const StoredModule& m : *modules) {
    IAMRI_RETURN_IF_ERROR(registry->HoldStoredModule(m));
  }
  std::vector<std::shared_ptr<const iamri::Template>> prepared;
  for (const auto& [id, entry] : registry->templates_) prepared.push_back(entry->prepared);
  absl::StatusOr<iamri::TemplateIndex> index = identifier->BuildIndex(std::move(prepared));
  if (!index.ok()) return index.status();
  registry->index_ = std::make_shared<const iamri::TemplateIndex>(*std::move(index));
  return registry;
}

absl::StatusOr<std::shared_ptr<const RegisteredTemplate>> TemplateRegistry::PrepareStored(
    const StoredTemplate& t) const {
  const StoreLocation where = store_->Locate(t.id);
  if (absl::Status status = ValidateTemplateId(t.id); !status.ok()) {
    return AtRow(where, absl::DataLossError(status.message()));
  }
  cv::Mat gray;
  try {
    gray = cv::imdecode(cv::Mat(1, static_cast<int>(t.image_png.size()), CV_8UC1,
                                const_cast<char*>(t.image_png.data())),
                        cv::IMREAD_GRAYSCALE);
  } catch (const cv::Exception& e) {
    return AtRow(where, absl::DataLossError(absl::StrFormat("image: %s", e.what())));
  }
  if (gray.empty()) {
    return AtRow(where, absl::DataLossError(absl::StrFormat(
                            "image_png (%d bytes) is not a decodable image", t.image_png.size())));
  }
  absl::StatusOr<std::shared_ptr<iamri::Template>> prepared = PrepareCore(t, gray);
  if (!prepared.ok()) return AtRow(where, prepared.status());
  return std::shared_ptr<const RegisteredTemplate>(MakeEntry(t, *std::move(prepared)));
}

absl::StatusOr<std::shared_ptr<iamri::Template>> TemplateRegistry::PrepareCore(
    const StoredTemplate& stored, const cv::Mat& gray) const {
  absl::StatusOr<iamri::Template> prepared =
      identifier_->PrepareTemplate(stored.id, gray, stored.outline);
  if (!prepared.ok()) return prepared.status();
  prepared->physical_size = stored.physical_size;
  prepared->version = stored.version;
  return std::make_shared<iamri::Template>(*std::move(prepared));
}

std::shared_ptr<RegisteredTemplate> TemplateRegistry::MakeEntry(
    const StoredTemplate& stored, std::shared_ptr<const iamri::Template> prepared) {
  auto entry = std::make_shared<RegisteredTemplate>();
  entry->info.id = stored.id;
  entry->info.display_name = stored.display_name;
  entry->info.version = stored.version;
  entry->info.feature_count = static_cast<int>(prepared->features.keypoints.size());
  entry->info.image_size = prepared->image_size;
  entry->info.outline = prepared->outline;
  entry->info.physical_size = stored.physical_size;
  entry->info.registered_unix_ms = stored.registered_unix_ms;
  entry->revision = stored.revision;
  entry->prepared = std::move(prepared);
  return entry;
}

absl::StatusOr<TemplateInfo> TemplateRegistry::Register(const TemplateSpec& spec) {
  IAMRI_RETURN_IF_ERROR(ValidateTemplateId(spec.id));
  IAMRI_RETURN_IF_ERROR(ValidateDisplayName(spec.display_name, options_.max_display_name_bytes));
  if (spec.physical_size) IAMRI_RETURN_IF_ERROR(iamri::ValidatePhysicalSize(*spec.physical_size));
  absl::StatusOr<cv::Mat> gray = iamri::ToGray8(spec.image);
  if (!gray.ok()) return gray.status();
  StoredTemplate stored;
  stored.id = spec.id;
  stored.display_name = spec.display_name;
  stored.outline = spec.outline;
  stored.physical_size = spec.physical_size;
  std::vector<unsigned char> png;
  try {
    if (!cv::imencode(".png", *gray, png)) return absl::InternalError("PNG encoding failed");
  } catch (const cv::Exception& e) {
    return absl::InternalError(absl::StrFormat("PNG encoding failed: %s", e.what()));
  }
  stored.image_png.assign(png.begin(), png.end());
  // The expensive part, outside every lock: an unchanged id's old version stays in service.
  absl::StatusOr<std::shared_ptr<iamri::Template>> prepared = PrepareCore(stored, *gray);
  if (!prepared.ok()) return prepared.status();
  const std::shared_ptr<RegisteredTemplate> entry = MakeEntry(stored, *prepared);

  absl::MutexLock write_lock(&write_mu_);
  {
    absl::ReaderMutexLock lock(&mu_);
    if (templates_.count(spec.id) == 0 &&
        static_cast<int>(templates_.size()) >= options_.max_templates) {
      return absl::ResourceExhaustedError(absl::StrFormat(
          "the server holds the limit of %d templates (--max-templates); delete one first",
          options_.max_templates));
    }
  }
  stored.registered_unix_ms = absl::ToUnixMillis(absl::Now());
  absl::StatusOr<std::shared_ptr<const iamri::TemplateIndex>> index = IndexWith(spec.id, entry);
  if (!index.ok()) return index.status();
  // The store decides whether the id is taken (another replica may have registered it).
  absl::StatusOr<StoredVersion> assigned = store_->Put(stored, spec.overwrite);
  if (absl::IsAlreadyExists(assigned.status())) {
    absl::StatusOr<StoredTemplate> held_row = store_->Get(spec.id);
    if (held_row.ok() && SameContent(*held_row, stored)) {
      absl::ReaderMutexLock lock(&mu_);
      auto it = templates_.find(spec.id);
      if (it != templates_.end() && it->second->revision == held_row->revision) {
        return it->second->info;
      }
    }
  }
  if (!assigned.ok()) return assigned.status();
  // Nothing has published the entry or the index yet (Commit does), so the version the store
  // assigned is set on the prepared template itself, which detections copy it from.
  (*prepared)->version = assigned->version;
  entry->info.version = assigned->version;
  entry->info.registered_unix_ms = stored.registered_unix_ms;
  entry->revision = assigned->revision;
  TemplateInfo info = entry->info;
  Commit(spec.id, entry, *std::move(index));
  return info;
}

absl::StatusOr<TemplateInfo> TemplateRegistry::Get(const std::string& id) const {
  IAMRI_RETURN_IF_ERROR(ValidateTemplateId(id));
  absl::ReaderMutexLock lock(&mu_);
  auto it = templates_.find(id);
  if (it == templates_.end()) {
    return TemplateNotFoundError(id);
  }
  return it->second->info;
}

absl::Status TemplateRegistry::Delete(const std::string& id) {
  IAMRI_RETURN_IF_ERROR(ValidateTemplateId(id));
  absl::MutexLock write_lock(&write_mu_);
  absl::StatusOr<std::shared_ptr<const iamri::TemplateIndex>> index = IndexWith(id, nullptr);
  if (!index.ok()) return index.status();
  // The store decides whether the id is known (another replica may have deleted it already).
  absl::Status status = store_->Delete(id);
  if (status.ok() || absl::IsNotFound(status)) Commit(id, nullptr, *std::move(index));
  return status;
}

absl::StatusOr<std::shared_ptr<const iamri::TemplateIndex>> TemplateRegistry::IndexWith(
    const std::string& id, const std::shared_ptr<const RegisteredTemplate>& entry) const {
  std::shared_ptr<const iamri::TemplateIndex> index;
  const iamri::Template* held = nullptr;  // Kept alive by `index`.
  size_t position = 0;                    // Of `id` in id order.
  {
    absl::ReaderMutexLock lock(&mu_);
    index = index_;
    const auto it = templates_.lower_bound(id);
    position = static_cast<size_t>(std::distance(templates_.begin(), it));
    if (it != templates_.end() && it->first == id) held = it->second->prepared.get();
  }
  IAMRI_ASSIGN_OR_RETURN(
      iamri::TemplateIndex next,
      index->With(entry == nullptr ? nullptr : entry->prepared, position, held));
  return std::make_shared<const iamri::TemplateIndex>(std::move(next));
}

void TemplateRegistry::Commit(const std::string& id,
                              std::shared_ptr<const RegisteredTemplate> entry,
                              std::shared_ptr<const iamri::TemplateIndex> index) {
  absl::MutexLock lock(&mu_);
  if (entry != nullptr) {
    templates_[id] = std::move(entry);
  } else {
    templates_.erase(id);
  }
  index_ = std::move(index);
}

absl::StatusOr<TemplatePage> TemplateRegistry::List(int page_size,
                                                    const std::string& page_token) const {
  IAMRI_ASSIGN_OR_RETURN(
      const int limit,
      PageLimit(page_size, page_token, options_.default_page_size, options_.max_page_size));
  TemplatePage page;
  absl::ReaderMutexLock lock(&mu_);
  auto it = page_token.empty() ? templates_.begin() : templates_.upper_bound(page_token);
  for (; it != templates_.end() && static_cast<int>(page.templates.size()) < limit; ++it) {
    page.templates.push_back(it->second->info);
  }
  if (it != templates_.end()) page.next_page_token = page.templates.back().id;
  return page;
}

absl::StatusOr<std::vector<std::shared_ptr<const RegisteredTemplate>>> TemplateRegistry::Resolve(
    const std::vector<std::string>& ids) const {
  std::vector<std::shared_ptr<const RegisteredTemplate>> out;
  absl::ReaderMutexLock lock(&mu_);
  if (ids.empty()) {
    out.reserve(templates_.size());
    for (const auto& [id, entry] : templates_) out.push_back(entry);
    return out;
  }
  if (static_cast<int>(ids.size()) > options_.max_templates) {
    return absl::InvalidArgumentError(
        absl::StrFormat("%d template ids in one request; at most %d (--max-templates)", ids.size(),
                        options_.max_templates));
  }
  out.reserve(ids.size());
  absl::flat_hash_set<absl::string_view> seen;
  for (const std::string& id : ids) {
    if (!seen.insert(id).second) continue;  // A template is identified once per frame.
    auto it = templates_.find(id);
    if (it == templates_.end()) {
      IAMRI_RETURN_IF_ERROR(ValidateTemplateId(id));
      return TemplateNotFoundError(id);
    }
    out.push_back(it->second);
  }
  return out;
}

std::shared_ptr<const iamri::TemplateIndex> TemplateRegistry::Index() const {
  absl::ReaderMutexLock lock(&mu_);
  return index_;
}

absl::StatusOr<std::string> TemplateRegistry::StoredImagePng(const RegisteredTemplate& held) const {
  IAMRI_ASSIGN_OR_RETURN(StoredTemplate stored, store_->Get(held.info.id));
  if (stored.revision != held.revision) {
    return absl::AbortedError(
        absl::StrFormat("template \"%s\" changed while it was read; ask again", held.info.id));
  }
  return std::move(stored.image_png);
}

int TemplateRegistry::size() const {
  absl::ReaderMutexLock lock(&mu_);
  return static_cast<int>(templates_.size());
}

absl::Status TemplateRegistry::Refresh(const std::string& id) {
  absl::MutexLock write_lock(&write_mu_);
  absl::StatusOr<StoredTemplate> stored = store_->Get(id);
  if (absl::IsNotFound(stored.status())) {
    {
      absl::ReaderMutexLock lock(&mu_);
      if (templates_.count(id) == 0) return absl::OkStatus();
    }
    absl::StatusOr<std::shared_ptr<const iamri::TemplateIndex>> index = IndexWith(id, nullptr);
    if (!index.ok()) return index.status();
    Commit(id, nullptr, *std::move(index));
    return absl::OkStatus();
  }
  if (!stored.ok()) return stored.status();
  {
    absl::ReaderMutexLock lock(&mu_);
    auto it = templates_.find(id);
    if (it != templates_.end() && it->second->revision == stored->revision) {
      return absl::OkStatus();
    }
  }
  absl::StatusOr<std::shared_ptr<const RegisteredTemplate>> prepared = PrepareStored(*stored);
  if (!prepared.ok()) return prepared.status();
  absl::StatusOr<std::shared_ptr<const iamri::TemplateIndex>> index = IndexWith(id, *prepared);
  if (!index.ok()) return index.status();
  Commit(id, *std::move(prepared), *std::move(index));
  return absl::OkStatus();
}

namespace {

// The ids of `stored` whose revision differs from `held`'s, and those `held` has and `stored`
// has not.
std::vector<std::string> Differing(const std::vector<StoredRevision>& stored,
                                   std::map<std::string, int64_t> held) {
  std::vector<std::string> differ;
  for (const StoredRevision& r : stored) {
    auto it = held.find(r.id);
    if (it == held.end() || it->second != r.revision) differ.push_back(r.id);
    if (it != held.end()) held.erase(it);
  }
  for (const auto& [id, revision] : held) differ.push_back(id);  // Gone from the store.
  return differ;
}

}  // namespace

absl::Status TemplateRegistry::Resync() {
  absl::StatusOr<std::vector<StoredRevision>> revisions = store_->ListRevisions();
  if (!revisions.ok()) return revisions.status();
  absl::StatusOr<std::vector<StoredRevision>> module_revisions = store_->ListModuleRevisions();
  if (!module_revisions.ok()) return module_revisions.status();
  std::vector<std::string> differ;
  std::vector<std::string> modules_differ;
  {
    absl::ReaderMutexLock lock(&mu_);
    std::map<std::string, int64_t> held;
    for (const auto& [id, entry] : templates_) held[id] = entry->revision;
    differ = Differing(*revisions, std::move(held));
    std::map<std::string, int64_t> held_modules;
    for (const auto& [id, entry] : modules_) held_modules[id] = entry.revision;
    modules_differ = Differing(*module_revisions, std::move(held_modules));
  }
  absl::Status first = absl::OkStatus();
  // Templates first: a new module's faces are then held.
  for (const std::string& id : differ) {
    absl::Status status = Refresh(id);
    if (first.ok()) first = status;
  }
  for (const std::string& id : modules_differ) {
    absl::Status status = RefreshModule(id);
    if (first.ok()) first = status;
  }
  return first;
}

absl::Status TemplateRegistry::HoldStoredModule(const StoredModule& stored) {
  if (absl::Status status = ValidateModule(stored.module); !status.ok()) {
    return absl::DataLossError(absl::StrFormat("template store %s, module \"%s\": %s",
                                               store_->name(), stored.module.id, status.message()));
  }
  modules_[stored.module.id] =
      RegisteredModule{std::make_shared<const Module>(stored.module), stored.revision};
  return absl::OkStatus();
}

absl::Status TemplateRegistry::CheckFaceTemplates(const Module& module) const {
  absl::ReaderMutexLock lock(&mu_);
  for (const ModuleFace& face : module.faces) {
    auto it = templates_.find(face.template_id);
    if (it == templates_.end()) {
      return FaceTemplateMissingError(module.id, face.id, face.template_id);
    }
    if (!it->second->info.physical_size) {
      return absl::FailedPreconditionError(absl::StrFormat(
          "module \"%s\", face \"%s\": template \"%s\" has no physical size, which a module "
          "pose needs; register it again with one",
          module.id, face.id, face.template_id));
    }
  }
  return absl::OkStatus();
}

absl::StatusOr<Module> TemplateRegistry::RegisterModule(const Module& module, bool overwrite) {
  IAMRI_RETURN_IF_ERROR(ValidateModule(module));
  IAMRI_RETURN_IF_ERROR(ValidateDisplayName(module.display_name, options_.max_display_name_bytes));
  Module held = module;
  for (ModuleFace& face : held.faces) face.placement = iamri::Orthonormalized(face.placement);
  absl::MutexLock write_lock(&write_mu_);
  IAMRI_RETURN_IF_ERROR(CheckFaceTemplates(held));
  {
    absl::ReaderMutexLock lock(&mu_);
    if (modules_.count(held.id) == 0 && static_cast<int>(modules_.size()) >= options_.max_modules) {
      return absl::ResourceExhaustedError(absl::StrFormat(
          "the server holds the limit of %d modules; delete one first", options_.max_modules));
    }
  }
  held.registered_unix_ms = absl::ToUnixMillis(absl::Now());
  // The store decides whether the id is taken and its templates there (other replicas).
  absl::StatusOr<StoredVersion> assigned = store_->PutModule(held, overwrite);
  if (absl::IsAlreadyExists(assigned.status())) {
    absl::StatusOr<StoredModule> stored = store_->GetModule(held.id);
    if (stored.ok() && SameModule(stored->module, held)) {
      absl::ReaderMutexLock lock(&mu_);
      auto it = modules_.find(held.id);
      if (it != modules_.end() && it->second.revision == stored->revision) {
        return *it->second.module;
      }
    }
  }
  if (!assigned.ok()) return assigned.status();
  held.version = assigned->version;
  absl::MutexLock lock(&mu_);
  modules_[held.id] = RegisteredModule{std::make_shared<const Module>(held), assigned->revision};
  return held;
}

absl::StatusOr<Module> TemplateRegistry::GetModule(const std::string& id) const {
  IAMRI_RETURN_IF_ERROR(ValidateTemplateId(id));
  absl::ReaderMutexLock lock(&mu_);
  auto it = modules_.find(id);
  if (it == modules_.end()) return ModuleNotFoundError(id);
  return *it->second.module;
}

absl::Status TemplateRegistry::DeleteModule(const std::string& id) {
  IAMRI_RETURN_IF_ERROR(ValidateTemplateId(id));
  absl::MutexLock write_lock(&write_mu_);
  // The store decides whether the id is known (another replica may have deleted it already).
  absl::Status status = store_->DeleteModule(id);
  if (status.ok() || absl::IsNotFound(status)) {
    absl::MutexLock lock(&mu_);
    modules_.erase(id);
  }
  return status;
}

absl::StatusOr<ModulePage> TemplateRegistry::ListModules(int page_size,
                                                         const std::string& page_token) const {
  IAMRI_ASSIGN_OR_RETURN(
      const int limit,
      PageLimit(page_size, page_token, options_.default_page_size, options_.max_page_size));
  ModulePage page;
  absl::ReaderMutexLock lock(&mu_);
  auto it = page_token.empty() ? modules_.begin() : modules_.upper_bound(page_token);
  for (; it != modules_.end() && static_cast<int>(page.modules.size()) < limit; ++it) {
    page.modules.push_back(*it->second.module);
  }
  if (it != modules_.end()) page.next_page_token = page.modules.back().id;
  return page;
}

absl::StatusOr<std::vector<std::shared_ptr<const Module>>> TemplateRegistry::ResolveModules(
    const std::vector<std::string>& ids) const {
  std::vector<std::shared_ptr<const Module>> out;
  absl::ReaderMutexLock lock(&mu_);
  if (ids.empty()) {
    out.reserve(modules_.size());
    for (const auto& [id, entry] : modules_) out.push_back(entry.module);
    return out;
  }
  if (static_cast<int>(ids.size()) > options_.max_modules) {
    return absl::InvalidArgumentError(absl::StrFormat("%d module ids in one request; at most %d",
                                                      ids.size(), options_.max_modules));
  }
  absl::flat_hash_set<absl::string_view> seen;
  for (const std::string& id : ids) {
    if (!seen.insert(id).second) continue;
    auto it = modules_.find(id);
    if (it == modules_.end()) {
      IAMRI_RETURN_IF_ERROR(ValidateTemplateId(id));
      return ModuleNotFoundError(id);
    }
    out.push_back(it->second.module);
  }
  return out;
}

int TemplateRegistry::module_count() const {
  absl::ReaderMutexLock lock(&mu_);
  return static_cast<int>(modules_.size());
}

absl::Status TemplateRegistry::RefreshModule(const std::string& id) {
  absl::MutexLock write_lock(&write_mu_);
  absl::StatusOr<StoredModule> stored = store_->GetModule(id);
  if (absl::IsNotFound(stored.status())) {
    absl::MutexLock lock(&mu_);
    modules_.erase(id);
    return absl::OkStatus();
  }
  if (!stored.ok()) return stored.status();
  absl::MutexLock lock(&mu_);
  auto it = modules_.find(id);
  if (it != modules_.end() && it->second.revision == stored->revision) return absl::OkStatus();
  return HoldStoredModule(*stored);
}

}  // namespace iamri::server
