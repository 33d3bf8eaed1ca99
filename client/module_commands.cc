// `iamri module add|list|show|rm`: modules on the server. `add` reads a module file
// (client/module_file.h), registers each face's image as the template FaceTemplateId(module,
// face) with the face's physical size, then the module; `rm` removes the module and the face
// templates `add` registered.
#include <iostream>

#include "absl/strings/str_cat.h"
#include "absl/strings/str_format.h"
#include "absl/strings/str_join.h"
#include "client/cli_common.h"
#include "client/commands.h"
#include "client/json.h"
#include "client/module_file.h"
#include "core/module.h"

namespace iamri::cli {
namespace {

constexpr char kModuleUsage[] =
    "usage: iamri module add MODULE.yaml [--overwrite]\n"
    "       iamri module list\n"
    "       iamri module show ID\n"
    "       iamri module rm ID [--keep-templates]\n"
    "  common: [--server HOST:PORT] [--deadline SECONDS] [--json]\n"
    "  add  registers each face's image as template MODULE.FACE (with its size), then the\n"
    "       module; --overwrite replaces a module (and face templates) of the same ids\n"
    "  rm   removes the module and its face templates MODULE.FACE (--keep-templates: only the\n"
    "       module)\n";

std::string Registered(int64_t unix_ms) {
  return absl::FormatTime(absl::RFC3339_sec, absl::FromUnixMillis(unix_ms), absl::UTCTimeZone());
}

Json TransformObject(const RigidTransform& transform) {
  Json out;
  out["rotation"] = Json(std::vector<double>(transform.rotation.val, transform.rotation.val + 9));
  out["translation_mm"] = Json::array(
      {transform.translation_mm[0], transform.translation_mm[1], transform.translation_mm[2]});
  return out;
}

std::string ModuleJson(const Module& module) {
  Json out;
  out["id"] = module.id;
  out["name"] = module.display_name;
  out["version"] = module.version;
  Json faces = Json::array();
  for (const ModuleFace& face : module.faces) {
    Json f;
    f["id"] = face.id;
    f["template_id"] = face.template_id;
    const Json placement = TransformObject(face.placement);
    f["rotation"] = placement["rotation"];
    f["translation_mm"] = placement["translation_mm"];
    faces.push_back(std::move(f));
  }
  out["faces"] = std::move(faces);
  out["registered"] = Registered(module.registered_unix_ms);
  return JsonLine(out);
}

std::string ModuleText(const Module& module) {
  std::string out = absl::StrFormat(
      "%s\n  name:       %s\n  version:    %d\n  registered: %s\n  faces:      %d\n", module.id,
      module.display_name.empty() ? "-" : module.display_name, module.version,
      absl::FormatTime("%Y-%m-%d %H:%M:%S UTC", absl::FromUnixMillis(module.registered_unix_ms),
                       absl::UTCTimeZone()),
      module.faces.size());
  for (const ModuleFace& face : module.faces) {
    const cv::Matx33d& r = face.placement.rotation;
    const cv::Vec3d& t = face.placement.translation_mm;
    absl::StrAppendFormat(
        &out,
        "    %s (template %s)\n      rotation:    [%g %g %g; %g %g %g; %g %g %g]\n"
        "      translation: [%g %g %g] mm\n",
        face.id, face.template_id, r(0, 0), r(0, 1), r(0, 2), r(1, 0), r(1, 1), r(1, 2), r(2, 0),
        r(2, 1), r(2, 2), t[0], t[1], t[2]);
  }
  out.pop_back();  // The caller ends the line.
  return out;
}

// Registers the faces' templates, then the module.
int ModuleAdd(ArgReader& reader, GlobalFlags flags) {
  std::vector<std::string> positional;
  bool overwrite = false;
  while (!reader.Done()) {
    const std::string& arg = reader.Next();
    if (reader.Global(arg, &flags)) continue;
    if (arg == "--overwrite") {
      overwrite = true;
    } else if (IsOption(arg)) {
      reader.Fail("unknown option " + arg);
    } else {
      positional.push_back(arg);
    }
  }
  if (!reader.error().empty()) return UsageError(reader.error(), kModuleUsage);
  if (positional.size() != 1) return UsageError("module add needs MODULE.yaml", kModuleUsage);
  absl::StatusOr<ModuleFile> file = ReadModuleFile(positional[0]);
  absl::StatusOr<std::vector<cv::Mat>> images =
      file.ok() ? ReadFaceImages(*file) : absl::StatusOr<std::vector<cv::Mat>>(file.status());
  if (!images.ok()) {
    std::cerr << "iamri: module add: " << images.status().message() << "\n";
    return kExitFailed;
  }
  std::unique_ptr<client::Client> client = ConnectOrReport(flags, std::cerr);
  if (client == nullptr) return kExitFailed;
  const Module& module = file->module;
  for (size_t i = 0; i < module.faces.size(); ++i) {
    client::TemplateSpec spec;
    spec.id = module.faces[i].template_id;
    spec.display_name = absl::StrCat(module.display_name, " ", module.faces[i].id);
    spec.image = client::Frame::Pixels((*images)[i]);
    spec.physical_size = file->faces[i].size;
    spec.overwrite = overwrite;
    absl::StatusOr<TemplateInfo> info = client->RegisterTemplate(spec);
    if (!info.ok()) {
      std::cerr << "iamri: module add " << module.id << ", face " << module.faces[i].id
                << " (template " << spec.id << "): " << Explain(info.status(), flags.server)
                << "\n";
      return kExitFailed;
    }
    if (!flags.json) {
      std::cout << absl::StrFormat("registered face %s as template %s version %d: %d features\n",
                                   module.faces[i].id, info->id, info->version,
                                   info->feature_count);
    }
  }
  absl::StatusOr<Module> held = client->RegisterModule(module, overwrite);
  if (!held.ok()) {
    std::cerr << "iamri: module add " << module.id << ": " << Explain(held.status(), flags.server)
              << "\n";
    return kExitFailed;
  }
  if (flags.json) {
    std::cout << ModuleJson(*held) << "\n";
  } else {
    std::cout << absl::StrFormat("registered module %s version %d: %d faces\n", held->id,
                                 held->version, held->faces.size());
  }
  return kExitOk;
}

int ModuleList(client::Client* client, const GlobalFlags& flags) {
  absl::StatusOr<std::vector<Module>> all = client->ListModules();
  if (!all.ok()) {
    std::cerr << "iamri: module list: " << Explain(all.status(), flags.server) << "\n";
    return kExitFailed;
  }
  if (flags.json) {
    for (const Module& module : *all) std::cout << ModuleJson(module) << "\n";
  } else if (all->empty()) {
    std::cout << "no modules registered on " << flags.server << "\n";
  } else {
    std::cout << absl::StrFormat("%-24s %7s  %-32s %s\n", "ID", "VERSION", "FACES", "NAME");
    for (const Module& module : *all) {
      std::vector<std::string> faces;
      for (const ModuleFace& face : module.faces) faces.push_back(face.id);
      std::cout << absl::StrFormat("%-24s %7d  %-32s %s\n", module.id, module.version,
                                   absl::StrJoin(faces, ","), module.display_name);
    }
  }
  return kExitOk;
}

// Removes the module, then (unless keep_templates) the face templates `add` registered.
int ModuleRemove(client::Client* client, const std::string& id, bool keep_templates,
                 const GlobalFlags& flags) {
  absl::StatusOr<Module> module = client->GetModule(id);
  absl::Status deleted = module.ok() ? client->DeleteModule(id) : module.status();
  if (!deleted.ok()) {
    std::cerr << "iamri: module rm: " << Explain(deleted, flags.server) << "\n";
    return kExitFailed;
  }
  if (!flags.json) std::cout << "removed module " << id << "\n";
  int failures = 0;
  for (const ModuleFace& face : module->faces) {
    if (keep_templates || face.template_id != FaceTemplateId(id, face.id)) continue;
    absl::Status removed = client->DeleteTemplate(face.template_id);
    if (removed.ok()) {
      if (!flags.json) std::cout << "removed template " << face.template_id << "\n";
    } else if (!absl::IsNotFound(removed)) {
      // Another module may have it as a face: it stays, and the run says so.
      ++failures;
      std::cerr << "iamri: module rm: template " << face.template_id << ": "
                << Explain(removed, flags.server) << "\n";
    }
  }
  return failures == 0 ? kExitOk : kExitFailed;
}

// list, show and rm.
int ModuleQuery(const std::string& verb, ArgReader& reader, GlobalFlags flags) {
  std::vector<std::string> positional;
  bool keep_templates = false;
  while (!reader.Done()) {
    const std::string& arg = reader.Next();
    if (reader.Global(arg, &flags)) continue;
    if (verb == "rm" && arg == "--keep-templates") {
      keep_templates = true;
    } else if (IsOption(arg)) {
      reader.Fail("unknown option " + arg);
    } else {
      positional.push_back(arg);
    }
  }
  if (!reader.error().empty()) return UsageError(reader.error(), kModuleUsage);
  const size_t wanted = verb == "list" ? 0 : 1;
  if (positional.size() != wanted) {
    return UsageError(wanted == 0 ? "module list takes no arguments"
                                  : absl::StrCat("module ", verb, " needs exactly one ID"),
                      kModuleUsage);
  }
  std::unique_ptr<client::Client> client = ConnectOrReport(flags, std::cerr);
  if (client == nullptr) return kExitFailed;
  if (verb == "list") return ModuleList(client.get(), flags);
  if (verb == "rm") return ModuleRemove(client.get(), positional[0], keep_templates, flags);
  absl::StatusOr<Module> module = client->GetModule(positional[0]);
  if (!module.ok()) {
    std::cerr << "iamri: module show: " << Explain(module.status(), flags.server) << "\n";
    return kExitFailed;
  }
  std::cout << (flags.json ? ModuleJson(*module) : ModuleText(*module)) << "\n";
  return kExitOk;
}

}  // namespace

int RunModuleCommand(const std::vector<std::string>& args) {
  if (args.empty()) return UsageError("module needs add, list, show or rm", kModuleUsage);
  const std::string& verb = args[0];
  const std::vector<std::string> rest(args.begin() + 1, args.end());
  ArgReader reader(rest);
  if (verb == "add") return ModuleAdd(reader, DefaultGlobalFlags());
  if (verb == "list" || verb == "show" || verb == "rm") {
    return ModuleQuery(verb, reader, DefaultGlobalFlags());
  }
  if (verb == "--help" || verb == "-h") {
    std::cout << kModuleUsage;
    return kExitOk;
  }
  return UsageError("unknown module command " + verb, kModuleUsage);
}

}  // namespace iamri::cli
