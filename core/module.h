// The rules of the module model (types.h: Module, ModuleFace, RigidTransform), one place for
// every layer that takes modules in (the module file, the proto, the stores, the identifier):
// what a valid rigid motion and a valid module are, and the template id of a module's face.
#ifndef IAMRI_CORE_MODULE_H_
#define IAMRI_CORE_MODULE_H_

#include <string>

#include "absl/status/status.h"
#include "absl/strings/string_view.h"
#include "core/types.h"

namespace iamri {

// A module has at most this many faces (a box has 6; a few more for odd bodies).
inline constexpr int kMaxModuleFaces = 16;

// InvalidArgument unless `transform`'s rotation is a rotation (orthonormal within 1e-3, the
// rounding of a hand-written matrix, determinant +1) and its translation finite and within
// 100 m. `what` names it in the message ("camera mount", "face top placement").
absl::Status ValidateRigidTransform(const RigidTransform& transform, absl::string_view what);

// `transform` with its rotation made exactly orthonormal (the nearest rotation, by SVD): hand-
// written matrices are rounded. Valid input only (ValidateRigidTransform).
RigidTransform Orthonormalized(const RigidTransform& transform);

// x -> a(b(x)).
RigidTransform Compose(const RigidTransform& a, const RigidTransform& b);
// x_to -> x_from.
RigidTransform Inverse(const RigidTransform& transform);
// The motion of a pose (x_camera = rotation * x_body + translation_mm), and the pose of a
// motion (reprojection error 0, not ambiguous).
RigidTransform ToRigidTransform(const Pose& pose);
Pose ToPose(const RigidTransform& transform);

// InvalidArgument naming the rule: the id is a valid template id (core/template_id.h), the
// module has 1 to kMaxModuleFaces faces, each face's id is a valid template id too and unique
// within the module, its template id valid, and its placement a valid rigid motion.
absl::Status ValidateModule(const Module& module);

// The id of the template that holds face `face_id` of module `module_id` where the faces of a
// module file are registered as templates: "<module id>.<face id>" (a valid template id when
// both are and it is short enough; ValidateModule checks).
std::string FaceTemplateId(absl::string_view module_id, absl::string_view face_id);

}  // namespace iamri

#endif  // IAMRI_CORE_MODULE_H_
