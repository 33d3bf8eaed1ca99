// Conversions between the iamri.v1 messages and the server's domain types. Knows protobuf
// messages but no gRPC types.
//
// Thread-safety: stateless functions.
#ifndef IAMRI_SERVER_PROTO_CONVERT_H_
#define IAMRI_SERVER_PROTO_CONVERT_H_

#include <string>
#include <vector>

#include "absl/status/status.h"
#include "absl/status/statusor.h"
#include "absl/strings/string_view.h"
#include "core/identifier.h"
#include "proto/iamri/template_info.h"
#include "core/tracker.h"
#include "iamri/v1/frame.pb.h"
#include "iamri/v1/identification_service.pb.h"
#include "iamri/v1/template_service.pb.h"
#include "server/identification/frame_decoder.h"
#include "server/identification/identification_engine.h"
#include "server/store/template_registry.h"

namespace iamri::server {

// A view of the image in `image`; borrows its bytes, so `image` must outlive the result.
ImageInput ToImageInput(const v1::Image& image);

// Unchecked: the identifier validates the camera (core/pose.h).
iamri::CameraIntrinsics ToCameraIntrinsics(const v1::CameraIntrinsics& camera);

// A rigid motion; InvalidArgument (naming `what`) unless it has 9 rotation and 3 translation
// values. Their ranges are checked by ValidateRigidTransform (core/module.h).
absl::StatusOr<RigidTransform> ToRigidTransform(const v1::RigidTransform& transform,
                                                absl::string_view what);

Targets ToTargets(const v1::IdentifyOptions& options);
// InvalidArgument for a camera mount without 9 + 3 values; the rest unchecked (the identifier
// validates the camera and the mount).
absl::StatusOr<iamri::IdentifyOptions> ToIdentifyOptions(const v1::IdentifyOptions& options);
// Unchecked: the tracker validates them (core/tracker.h); full_frame_every 0 keeps the default.
iamri::TrackerOptions ToTrackerOptions(const v1::StreamTracking& tracking);

// The outline and physical size of a registration (the image is decoded separately).
TemplateSpec ToTemplateSpec(const v1::RegisterTemplateRequest& request);

void ToProto(const TemplateInfo& info, v1::TemplateInfo* out);
// A module of a registration: InvalidArgument for a face placement without 9 + 3 values; the
// rest is checked by the registry (ValidateModule).
absl::StatusOr<Module> ToModule(const v1::Module& module);
void ToProto(const Module& module, v1::Module* out);
// The template image (PNG, as stored) and its features, for GetTemplate with include_image.
void AddImageAndKeypoints(const iamri::Template& prepared, const std::string& image_png,
                          v1::TemplateInfo* out);
// The result's timings include queue_ms.
void ToProto(const iamri::IdentifyResult& result, v1::IdentifyResponse* out);
void ToProto(const absl::Status& status, v1::FrameStatus* out);

}  // namespace iamri::server

#endif  // IAMRI_SERVER_PROTO_CONVERT_H_
