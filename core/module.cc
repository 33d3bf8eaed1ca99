#include "core/module.h"

#include <cmath>
#include <opencv2/core.hpp>

#include "absl/container/flat_hash_set.h"
#include "absl/strings/str_cat.h"
#include "absl/strings/str_format.h"
#include "core/template_id.h"

namespace iamri {
namespace {

// A hand-written rotation (4 decimals, as 0.7071) is orthonormal to about 1e-4.
constexpr double kOrthonormalTolerance = 1e-3;
// Farther than 100 m is no module on a robot and no camera on its body.
constexpr double kMaxTranslationMm = 100'000.0;

}  // namespace

absl::Status ValidateRigidTransform(const RigidTransform& transform, absl::string_view what) {
  const cv::Matx33d& r = transform.rotation;
  for (double v : r.val) {
    if (!std::isfinite(v))
      return absl::InvalidArgumentError(absl::StrCat(what, ": rotation values must be finite"));
  }
  const cv::Matx33d deviation = r.t() * r - cv::Matx33d::eye();
  double largest = 0.0;
  for (double v : deviation.val) largest = std::max(largest, std::abs(v));
  if (largest > kOrthonormalTolerance || cv::determinant(r) < 0.0) {
    return absl::InvalidArgumentError(absl::StrFormat(
        "%s: rotation is not a rotation matrix (orthonormal within %g, determinant +1; "
        "rows r11 r12 r13, r21 r22 r23, r31 r32 r33)",
        what, kOrthonormalTolerance));
  }
  for (double v : transform.translation_mm.val) {
    if (!(std::abs(v) <= kMaxTranslationMm)) {
      return absl::InvalidArgumentError(
          absl::StrFormat("%s: translation must be finite and within %g mm, got (%g, %g, %g)", what,
                          kMaxTranslationMm, transform.translation_mm[0],
                          transform.translation_mm[1], transform.translation_mm[2]));
    }
  }
  return absl::OkStatus();
}

RigidTransform Orthonormalized(const RigidTransform& transform) {
  cv::Matx31d w;
  cv::Matx33d u, vt;
  cv::SVD::compute(transform.rotation, w, u, vt);
  RigidTransform out = transform;
  out.rotation = u * vt;
  return out;
}

RigidTransform Compose(const RigidTransform& a, const RigidTransform& b) {
  return {a.rotation * b.rotation, a.rotation * b.translation_mm + a.translation_mm};
}

RigidTransform Inverse(const RigidTransform& transform) {
  const cv::Matx33d rt = transform.rotation.t();
  return {rt, -(rt * transform.translation_mm)};
}

RigidTransform ToRigidTransform(const Pose& pose) { return {pose.rotation, pose.translation_mm}; }

Pose ToPose(const RigidTransform& transform) {
  Pose pose;
  pose.rotation = transform.rotation;
  pose.translation_mm = transform.translation_mm;
  return pose;
}

absl::Status ValidateModule(const Module& module) {
  if (absl::Status status = ValidateTemplateId(module.id); !status.ok()) {
    return absl::InvalidArgumentError(absl::StrCat("module id: ", status.message()));
  }
  if (module.faces.empty() || static_cast<int>(module.faces.size()) > kMaxModuleFaces) {
    return absl::InvalidArgumentError(
        absl::StrFormat("module %s: a module has 1 to %d faces, got %d", module.id, kMaxModuleFaces,
                        module.faces.size()));
  }
  absl::flat_hash_set<std::string> ids;
  for (const ModuleFace& face : module.faces) {
    if (absl::Status status = ValidateTemplateId(face.id); !status.ok()) {
      return absl::InvalidArgumentError(
          absl::StrCat("module ", module.id, ": face id: ", status.message()));
    }
    if (!ids.insert(face.id).second) {
      return absl::InvalidArgumentError(
          absl::StrCat("module ", module.id, ": face id ", face.id, " given twice"));
    }
    if (absl::Status status = ValidateTemplateId(face.template_id); !status.ok()) {
      return absl::InvalidArgumentError(absl::StrCat("module ", module.id, ": face ", face.id,
                                                     ": template id: ", status.message()));
    }
    const std::string what = absl::StrCat("module ", module.id, ": face ", face.id, " placement");
    if (absl::Status status = ValidateRigidTransform(face.placement, what); !status.ok()) {
      return status;
    }
  }
  return absl::OkStatus();
}

std::string FaceTemplateId(absl::string_view module_id, absl::string_view face_id) {
  return absl::StrCat(module_id, ".", face_id);
}

}  // namespace iamri
