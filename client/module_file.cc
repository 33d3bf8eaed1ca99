#include "client/module_file.h"

#include <yaml-cpp/yaml.h>

#include <algorithm>
#include <filesystem>
#include <opencv2/imgcodecs.hpp>
#include <utility>

#include "absl/container/flat_hash_set.h"
#include "absl/status/status.h"
#include "absl/strings/str_cat.h"
#include "absl/strings/str_join.h"
#include "client/cli_common.h"
#include "client/offline_identify.h"
#include "core/module.h"
#include "core/pose.h"
#include "core/status_macros.h"
#include "core/template_id.h"

namespace iamri::cli {
namespace {

// Reads one module file's YAML tree, naming the file and the line in every problem.
class Reader {
 public:
  explicit Reader(const std::string& name) : name_(name) {}

  // "NAME:LINE: message" (lines from 1).
  absl::Status Error(const YAML::Mark& mark, absl::string_view message) const {
    return absl::InvalidArgumentError(absl::StrCat(name_, ":", mark.line + 1, ": ", message));
  }
  absl::Status Error(const YAML::Node& node, absl::string_view message) const {
    return Error(node.Mark(), message);
  }

  // The entries of map `node` by key, refusing keys not in `known` and keys given twice;
  // `what` names the map.
  absl::StatusOr<std::vector<std::pair<std::string, YAML::Node>>> Entries(
      const YAML::Node& node, absl::string_view what,
      const std::vector<absl::string_view>& known) const {
    if (!node.IsMap()) return Error(node, absl::StrCat(what, " must be a map of keys"));
    std::vector<std::pair<std::string, YAML::Node>> entries;
    absl::flat_hash_set<std::string> seen;
    for (auto it = node.begin(); it != node.end(); ++it) {
      if (!it->first.IsScalar()) return Error(it->first, absl::StrCat(what, ": keys are words"));
      const std::string key = it->first.Scalar();
      if (std::find(known.begin(), known.end(), key) == known.end()) {
        return Error(it->first, absl::StrCat("unknown key \"", key, "\" in ", what,
                                             " (known: ", absl::StrJoin(known, ", "), ")"));
      }
      if (!seen.insert(key).second) {
        return Error(it->first, absl::StrCat("key \"", key, "\" given twice in ", what));
      }
      entries.emplace_back(key, it->second);
    }
    return entries;
  }

  // The value of `key` among `entries`, or an error at `map`'s line saying it is missing.
  absl::StatusOr<YAML::Node> Required(
      const std::vector<std::pair<std::string, YAML::Node>>& entries, const YAML::Node& map,
      absl::string_view key, absl::string_view what) const {
    for (const auto& [k, v] : entries) {
      if (k == key) return v;
    }
    return Error(map, absl::StrCat(what, " lacks \"", key, "\""));
  }

  absl::StatusOr<std::string> Text(const YAML::Node& node, absl::string_view what) const {
    if (!node.IsScalar() || node.Scalar().empty()) {
      return Error(node, absl::StrCat(what, " must be a non-empty text"));
    }
    return node.Scalar();
  }

  // Exactly `count` numbers.
  absl::StatusOr<std::vector<double>> Numbers(const YAML::Node& node, size_t count,
                                              absl::string_view what) const {
    const std::string expected = absl::StrCat(what, " must be a list of ", count, " numbers");
    if (!node.IsSequence() || node.size() != count) return Error(node, expected);
    std::vector<double> values;
    for (const YAML::Node& item : node) {
      double v = 0.0;
      if (!item.IsScalar() || !YAML::convert<double>::decode(item, v)) {
        return Error(item, expected);
      }
      values.push_back(v);
    }
    return values;
  }

 private:
  const std::string& name_;
};

// One entry of `faces`: its face (template id set) and what the file says of its image.
absl::StatusOr<std::pair<ModuleFace, ModuleFileFace>> ParseFace(
    const Reader& reader, const YAML::Node& node, const std::string& module_id,
    const std::filesystem::path& folder) {
  IAMRI_ASSIGN_OR_RETURN(
      const auto entries,
      reader.Entries(node, "a face", {"id", "image", "size_mm", "rotation", "translation_mm"}));
  ModuleFace face;
  ModuleFileFace file_face;
  IAMRI_ASSIGN_OR_RETURN(const YAML::Node id, reader.Required(entries, node, "id", "a face"));
  IAMRI_ASSIGN_OR_RETURN(face.id, reader.Text(id, "face id"));
  if (absl::Status status = ValidateTemplateId(face.id); !status.ok()) {
    return reader.Error(id, absl::StrCat("face id: ", status.message()));
  }
  face.template_id = FaceTemplateId(module_id, face.id);
  if (absl::Status status = ValidateTemplateId(face.template_id); !status.ok()) {
    return reader.Error(id, absl::StrCat("module id and face id together too long for a "
                                         "template id: ",
                                         status.message()));
  }
  const std::string what = absl::StrCat("face ", face.id);
  IAMRI_ASSIGN_OR_RETURN(const YAML::Node image, reader.Required(entries, node, "image", what));
  IAMRI_ASSIGN_OR_RETURN(const std::string image_path,
                         reader.Text(image, absl::StrCat(what, " image")));
  const std::filesystem::path path(image_path);
  file_face.image_path = (path.is_absolute() ? path : folder / path).lexically_normal().string();

  IAMRI_ASSIGN_OR_RETURN(const YAML::Node size, reader.Required(entries, node, "size_mm", what));
  IAMRI_ASSIGN_OR_RETURN(const std::vector<double> sides,
                         reader.Numbers(size, 2, absl::StrCat(what, " size_mm")));
  file_face.size = {sides[0], sides[1]};
  if (absl::Status status = ValidatePhysicalSize(file_face.size); !status.ok()) {
    return reader.Error(size, absl::StrCat(what, " size_mm: ", status.message()));
  }

  IAMRI_ASSIGN_OR_RETURN(const YAML::Node rotation,
                         reader.Required(entries, node, "rotation", what));
  IAMRI_ASSIGN_OR_RETURN(const std::vector<double> r,
                         reader.Numbers(rotation, 9, absl::StrCat(what, " rotation")));
  IAMRI_ASSIGN_OR_RETURN(const YAML::Node translation,
                         reader.Required(entries, node, "translation_mm", what));
  IAMRI_ASSIGN_OR_RETURN(const std::vector<double> t,
                         reader.Numbers(translation, 3, absl::StrCat(what, " translation_mm")));
  for (int i = 0; i < 9; ++i) face.placement.rotation.val[i] = r[i];
  for (int i = 0; i < 3; ++i) face.placement.translation_mm[i] = t[i];
  if (absl::Status status =
          ValidateRigidTransform(face.placement, absl::StrCat(what, " placement"));
      !status.ok()) {
    return reader.Error(rotation, status.message());
  }
  face.placement = Orthonormalized(face.placement);
  return std::make_pair(std::move(face), std::move(file_face));
}

absl::StatusOr<ModuleFile> ParseTree(const Reader& reader, const YAML::Node& root,
                                     const std::filesystem::path& folder) {
  IAMRI_ASSIGN_OR_RETURN(const auto entries,
                         reader.Entries(root, "the module file", {"id", "name", "faces"}));
  ModuleFile file;
  IAMRI_ASSIGN_OR_RETURN(const YAML::Node id,
                         reader.Required(entries, root, "id", "the module file"));
  IAMRI_ASSIGN_OR_RETURN(file.module.id, reader.Text(id, "module id"));
  if (absl::Status status = ValidateTemplateId(file.module.id); !status.ok()) {
    return reader.Error(id, absl::StrCat("module id: ", status.message()));
  }
  file.module.display_name = file.module.id;
  for (const auto& [key, value] : entries) {
    if (key == "name") {
      IAMRI_ASSIGN_OR_RETURN(file.module.display_name, reader.Text(value, "module name"));
    }
  }
  IAMRI_ASSIGN_OR_RETURN(const YAML::Node faces,
                         reader.Required(entries, root, "faces", "the module file"));
  if (!faces.IsSequence() || faces.size() == 0 ||
      static_cast<int>(faces.size()) > kMaxModuleFaces) {
    return reader.Error(faces,
                        absl::StrCat("faces must be a list of 1 to ", kMaxModuleFaces, " faces"));
  }
  absl::flat_hash_set<std::string> face_ids;
  for (const YAML::Node& node : faces) {
    IAMRI_ASSIGN_OR_RETURN(auto face, ParseFace(reader, node, file.module.id, folder));
    if (!face_ids.insert(face.first.id).second) {
      return reader.Error(node, absl::StrCat("face id ", face.first.id,
                                             " given twice (face ids are unique in a module)"));
    }
    file.module.faces.push_back(std::move(face.first));
    file.faces.push_back(std::move(face.second));
  }
  // Every rule was checked above with its line; the model's own check stays the one rule.
  IAMRI_RETURN_IF_ERROR(ValidateModule(file.module));
  return file;
}

}  // namespace

absl::StatusOr<ModuleFile> ParseModuleFile(absl::string_view text, const std::string& folder,
                                           const std::string& name) {
  const Reader reader(name);
  YAML::Node root;
  try {
    root = YAML::Load(std::string(text));
  } catch (const YAML::Exception& e) {
    return reader.Error(e.mark, absl::StrCat("not YAML: ", e.msg));
  }
  try {
    return ParseTree(reader, root, folder);
  } catch (const YAML::Exception& e) {
    return reader.Error(e.mark, e.msg);
  }
}

absl::StatusOr<ModuleFile> ReadModuleFile(const std::string& path) {
  IAMRI_ASSIGN_OR_RETURN(const std::string text, ReadFileBytes(path));
  return ParseModuleFile(text, std::filesystem::path(path).parent_path().string(), path);
}

absl::StatusOr<std::vector<cv::Mat>> ReadFaceImages(const ModuleFile& file) {
  std::vector<cv::Mat> images;
  for (size_t i = 0; i < file.faces.size(); ++i) {
    const std::string& path = file.faces[i].image_path;
    cv::Mat image = ReadImage(path, cv::IMREAD_GRAYSCALE);
    if (image.empty()) {
      return absl::InvalidArgumentError(absl::StrCat("module ", file.module.id, ": face ",
                                                     file.module.faces[i].id, ": ",
                                                     DescribeUnreadable(path)));
    }
    images.push_back(std::move(image));
  }
  return images;
}

}  // namespace iamri::cli
