#include "client/camera_options.h"

#include <yaml-cpp/yaml.h>

#include <fstream>
#include <vector>

#include "absl/strings/match.h"
#include "absl/strings/numbers.h"
#include "absl/strings/str_cat.h"
#include "absl/strings/str_split.h"
#include "absl/strings/strip.h"
#include "core/lens.h"
#include "core/module.h"

namespace iamri::cli {
namespace {

constexpr absl::string_view kFisheyePrefix = "fisheye:";

// A malformed camera file: "camera file PATH, line N: problem".
absl::Status Malformed(const std::string& path, const YAML::Mark& mark, absl::string_view problem) {
  return absl::InvalidArgumentError(
      absl::StrCat("camera file ", path, ", line ", mark.line + 1, ": ", problem));
}

// `node[key]`, which must be present.
absl::StatusOr<YAML::Node> Field(const std::string& path, const YAML::Node& node,
                                 const std::string& key) {
  const YAML::Node field = node[key];
  if (!field) return Malformed(path, node.Mark(), absl::StrCat("no ", key));
  return field;
}

// The numbers of `node` (a sequence), `named` in errors.
absl::StatusOr<std::vector<double>> Numbers(const std::string& path, const YAML::Node& node,
                                            absl::string_view named) {
  if (!node.IsSequence()) {
    return Malformed(path, node.Mark(), absl::StrCat(named, " must be a list of numbers"));
  }
  std::vector<double> values;
  for (const YAML::Node& item : node) {
    double v = 0.0;
    if (!item.IsScalar() || !absl::SimpleAtod(item.Scalar(), &v)) {
      return Malformed(path, item.Mark(),
                       absl::StrCat(named, ": \"", item.Scalar(), "\" is not a number"));
    }
    values.push_back(v);
  }
  return values;
}

absl::StatusOr<int> PositiveInteger(const std::string& path, const YAML::Node& node,
                                    absl::string_view named) {
  int v = 0;
  if (!node.IsScalar() || !absl::SimpleAtoi(node.Scalar(), &v) || v <= 0) {
    return Malformed(path, node.Mark(), absl::StrCat(named, " must be a positive integer"));
  }
  return v;
}

// The optional camera_mount of a camera file (ReadCameraFile); nullopt without the key.
absl::StatusOr<std::optional<RigidTransform>> ParseCameraFileMount(const std::string& path,
                                                                   const YAML::Node& root) {
  const YAML::Node node = root["camera_mount"];
  if (!node) return std::nullopt;
  if (!node.IsMap()) {
    return Malformed(path, node.Mark(), "camera_mount must map rotation and translation_mm");
  }
  for (const auto& entry : node) {
    const std::string key = entry.first.IsScalar() ? entry.first.Scalar() : "";
    if (key != "rotation" && key != "translation_mm") {
      return Malformed(path, entry.first.Mark(),
                       absl::StrCat("camera_mount: unknown key \"", key, "\""));
    }
  }
  RigidTransform mount;
  absl::StatusOr<YAML::Node> field = Field(path, node, "rotation");
  if (!field.ok()) return field.status();
  absl::StatusOr<std::vector<double>> rotation = Numbers(path, *field, "camera_mount.rotation");
  if (!rotation.ok()) return rotation.status();
  if (rotation->size() != 9) {
    return Malformed(path, field->Mark(),
                     "camera_mount.rotation must be 9 numbers r11, r12, r13, ..., r33");
  }
  for (int i = 0; i < 9; ++i) mount.rotation.val[i] = (*rotation)[i];
  if (field = Field(path, node, "translation_mm"); !field.ok()) return field.status();
  absl::StatusOr<std::vector<double>> translation =
      Numbers(path, *field, "camera_mount.translation_mm");
  if (!translation.ok()) return translation.status();
  if (translation->size() != 3) {
    return Malformed(path, field->Mark(), "camera_mount.translation_mm must be 3 numbers");
  }
  for (int i = 0; i < 3; ++i) mount.translation_mm[i] = (*translation)[i];
  if (absl::Status valid = ValidateRigidTransform(mount, "camera_mount"); !valid.ok()) {
    return Malformed(path, node.Mark(), valid.message());
  }
  return Orthonormalized(mount);
}

absl::StatusOr<CameraFile> ParseCameraFile(const std::string& path, const YAML::Node& root) {
  if (!root.IsMap()) return Malformed(path, root.Mark(), "not a camera_info mapping");
  CameraFile file;
  absl::StatusOr<YAML::Node> node = Field(path, root, "image_width");
  if (!node.ok()) return node.status();
  absl::StatusOr<int> width = PositiveInteger(path, *node, "image_width");
  if (!width.ok()) return width.status();
  if (node = Field(path, root, "image_height"); !node.ok()) return node.status();
  absl::StatusOr<int> height = PositiveInteger(path, *node, "image_height");
  if (!height.ok()) return height.status();
  file.image_size = cv::Size(*width, *height);

  absl::StatusOr<YAML::Node> matrix = Field(path, root, "camera_matrix");
  if (!matrix.ok()) return matrix.status();
  if (node = Field(path, *matrix, "data"); !node.ok()) return node.status();
  absl::StatusOr<std::vector<double>> k = Numbers(path, *node, "camera_matrix.data");
  if (!k.ok()) return k.status();
  const std::vector<double>& m = *k;
  if (m.size() != 9 || m[1] != 0.0 || m[3] != 0.0 || m[6] != 0.0 || m[7] != 0.0 || m[8] != 1.0) {
    return Malformed(path, node->Mark(),
                     "camera_matrix.data must be the 9 values fx, 0, cx, 0, fy, cy, 0, 0, 1");
  }
  file.camera.fx = m[0];
  file.camera.cx = m[2];
  file.camera.fy = m[4];
  file.camera.cy = m[5];

  if (node = Field(path, root, "distortion_model"); !node.ok()) return node.status();
  const std::string model = node->IsScalar() ? node->Scalar() : "";
  const YAML::Mark model_mark = node->Mark();
  size_t count = 0;
  if (model == "plumb_bob") {
    count = 5;
  } else if (model == "rational_polynomial") {
    count = 8;
  } else if (model == "equidistant") {
    count = 4;
    file.camera.lens = LensModel::kFisheye;
  } else {
    return Malformed(path, model_mark,
                     absl::StrCat("distortion_model \"", model,
                                  "\" is none of plumb_bob, rational_polynomial, equidistant"));
  }
  absl::StatusOr<YAML::Node> coefficients = Field(path, root, "distortion_coefficients");
  if (!coefficients.ok()) return coefficients.status();
  if (node = Field(path, *coefficients, "data"); !node.ok()) return node.status();
  absl::StatusOr<std::vector<double>> d = Numbers(path, *node, "distortion_coefficients.data");
  if (!d.ok()) return d.status();
  // plumb_bob's all-zero coefficients are often written as none.
  if (d->size() != count && !(model == "plumb_bob" && d->empty())) {
    return Malformed(
        path, node->Mark(),
        absl::StrCat(model, " takes ", count, " distortion coefficients, got ", d->size()));
  }
  file.camera.distortion = *std::move(d);
  if (absl::Status valid = ValidateCameraIntrinsics(file.camera); !valid.ok()) {
    return Malformed(path, matrix->Mark(), valid.message());
  }
  absl::StatusOr<std::optional<RigidTransform>> mount = ParseCameraFileMount(path, root);
  if (!mount.ok()) return mount.status();
  file.camera_mount = *std::move(mount);
  return file;
}

}  // namespace

absl::StatusOr<CameraIntrinsics> ParseCamera(const std::string& text) {
  CameraIntrinsics camera;
  absl::string_view numbers = text;
  if (absl::ConsumePrefix(&numbers, kFisheyePrefix)) camera.lens = LensModel::kFisheye;
  std::vector<double> values;
  for (absl::string_view part : absl::StrSplit(numbers, ',')) {
    double v = 0.0;
    if (!absl::SimpleAtod(part, &v)) {
      return absl::InvalidArgumentError(absl::StrCat("--camera: \"", part, "\" is not a number"));
    }
    values.push_back(v);
  }
  if (camera.lens == LensModel::kFisheye && values.size() != 8) {
    return absl::InvalidArgumentError(absl::StrCat(
        "--camera fisheye: takes fx,fy,cx,cy,k1,k2,k3,k4 (8 numbers), got ", values.size()));
  }
  if (camera.lens == LensModel::kPinhole && values.size() != 4 && values.size() != 8 &&
      values.size() != 9 && values.size() != 12) {
    return absl::InvalidArgumentError(absl::StrCat(
        "--camera takes fx,fy,cx,cy[,k1,k2,p1,p2[,k3[,k4,k5,k6]]] (4, 8, 9 or 12 numbers) or "
        "fisheye:fx,fy,cx,cy,k1,k2,k3,k4, got ",
        values.size(), " numbers"));
  }
  camera.fx = values[0];
  camera.fy = values[1];
  camera.cx = values[2];
  camera.cy = values[3];
  camera.distortion.assign(values.begin() + 4, values.end());
  if (absl::Status valid = ValidateCameraIntrinsics(camera); !valid.ok()) {
    return absl::InvalidArgumentError(absl::StrCat("--camera: ", valid.message()));
  }
  return camera;
}

absl::StatusOr<CameraFile> ReadCameraFile(const std::string& path) {
  std::ifstream in(path);
  if (!in) return absl::NotFoundError(absl::StrCat("cannot read the camera file ", path));
  YAML::Node root;
  try {
    root = YAML::Load(in);
    return ParseCameraFile(path, root);
  } catch (const YAML::Exception& e) {
    return Malformed(path, e.mark, e.msg);
  }
}

absl::StatusOr<RigidTransform> ParseCameraMount(const std::string& text) {
  constexpr char kForm[] = "--camera-mount takes r11,r12,r13,r21,r22,r23,r31,r32,r33,tx,ty,tz";
  std::vector<double> values;
  for (absl::string_view part : absl::StrSplit(text, ',')) {
    double v = 0.0;
    if (!absl::SimpleAtod(part, &v)) {
      return absl::InvalidArgumentError(
          absl::StrCat("--camera-mount: \"", part, "\" is not a number"));
    }
    values.push_back(v);
  }
  if (values.size() != 12) {
    return absl::InvalidArgumentError(absl::StrCat(kForm, " (12 numbers), got ", values.size()));
  }
  RigidTransform mount;
  for (int i = 0; i < 9; ++i) mount.rotation.val[i] = values[i];
  for (int i = 0; i < 3; ++i) mount.translation_mm[i] = values[9 + i];
  if (absl::Status valid = ValidateRigidTransform(mount, "--camera-mount"); !valid.ok()) {
    return valid;
  }
  return Orthonormalized(mount);
}

}  // namespace iamri::cli
