#include "server/api/proto_convert.h"

#include <google/protobuf/descriptor.h>
#include <google/protobuf/message.h>

#include <opencv2/imgcodecs.hpp>
#include <vector>

#include "absl/strings/str_cat.h"
#include "absl/strings/str_format.h"

namespace iamri::server {
namespace {

void ToProto(const cv::Point2d& point, v1::Point* out) {
  out->set_x(point.x);
  out->set_y(point.y);
}

void ToProto(const cv::Point2f& point, v1::Point* out) {
  out->set_x(point.x);
  out->set_y(point.y);
}

// Channels of a raw pixel format; 0 for none.
int Channels(v1::PixelFormat format) {
  switch (format) {
    case v1::PIXEL_FORMAT_GRAY8:
      return 1;
    case v1::PIXEL_FORMAT_BGR8:
      return 3;
    default:
      return 0;
  }
}

void ToProto(const iamri::Pose& pose, v1::Pose* out) {
  for (int i = 0; i < 9; ++i) out->add_rotation(pose.rotation.val[i]);
  for (int i = 0; i < 3; ++i) out->add_translation_mm(pose.translation_mm[i]);
  out->set_reprojection_px(pose.reprojection_px);
  out->set_ambiguous(pose.ambiguous);
}

void ToProto(const RigidTransform& transform, v1::RigidTransform* out) {
  for (int i = 0; i < 9; ++i) out->add_rotation(transform.rotation.val[i]);
  for (int i = 0; i < 3; ++i) out->add_translation_mm(transform.translation_mm[i]);
}

void ToProto(const iamri::Detection& d, v1::Detection* detection) {
  detection->set_template_id(d.template_id);
  detection->set_template_version(d.template_version);
  for (int r = 0; r < 3; ++r) {
    for (int c = 0; c < 3; ++c) detection->add_homography(d.homography(r, c));
  }
  for (const cv::Point2d& p : d.outline) ToProto(p, detection->add_outline());
  ToProto(d.center, detection->mutable_center());
  detection->set_matches(d.matches);
  detection->set_inliers(d.inliers);
  detection->set_score(d.score);
  detection->set_visible_fraction(d.visible_fraction);
  for (const auto& [template_pt, frame_pt] : d.inlier_pairs) {
    v1::MatchPair* pair = detection->add_inlier_pairs();
    ToProto(template_pt, pair->mutable_template_point());
    ToProto(frame_pt, pair->mutable_frame_point());
  }
  if (d.pose) ToProto(*d.pose, detection->mutable_pose());
  detection->set_tracked(d.tracked);
  detection->set_track_id(d.track_id);
}

void ToProto(const iamri::ModuleDetection& m, v1::ModuleDetection* out) {
  out->set_module_id(m.module_id);
  out->set_module_version(m.module_version);
  for (const std::string& face : m.faces) out->add_faces(face);
  for (const iamri::Detection& d : m.face_detections) ToProto(d, out->add_face_detections());
  if (m.module_pose) ToProto(*m.module_pose, out->mutable_module_pose());
  if (m.observer_pose) ToProto(*m.observer_pose, out->mutable_observer_pose());
  if (m.guidance) {
    v1::Guidance* guidance = out->mutable_guidance();
    guidance->set_distance_mm(m.guidance->distance_mm);
    guidance->set_bearing_deg(m.guidance->bearing_deg);
    guidance->set_elevation_deg(m.guidance->elevation_deg);
    guidance->set_yaw_deg(m.guidance->yaw_deg);
  }
  out->set_track_id(m.track_id);
}

}  // namespace

iamri::CameraIntrinsics ToCameraIntrinsics(const v1::CameraIntrinsics& camera) {
  iamri::CameraIntrinsics out;
  out.fx = camera.fx();
  out.fy = camera.fy();
  out.cx = camera.cx();
  out.cy = camera.cy();
  out.distortion.assign(camera.distortion().begin(), camera.distortion().end());
  out.lens = camera.lens() == v1::LENS_MODEL_FISHEYE ? iamri::LensModel::kFisheye
                                                     : iamri::LensModel::kPinhole;
  return out;
}

ImageInput ToImageInput(const v1::Image& image) {
  switch (image.source_case()) {
    case v1::Image::kEncoded:
      return EncodedImageView{image.encoded()};
    case v1::Image::kRaw: {
      const v1::RawImage& raw = image.raw();
      return RawImageView{raw.width(), raw.height(), raw.stride(), Channels(raw.format()),
                          raw.data()};
    }
    case v1::Image::SOURCE_NOT_SET:
      break;
  }
  return NoImage{};
}

absl::StatusOr<RigidTransform> ToRigidTransform(const v1::RigidTransform& transform,
                                                absl::string_view what) {
  if (transform.rotation_size() != 9 || transform.translation_mm_size() != 3) {
    return absl::InvalidArgumentError(absl::StrFormat(
        "%s needs 9 rotation values (row-major) and 3 translation values (mm), got %d and %d", what,
        transform.rotation_size(), transform.translation_mm_size()));
  }
  RigidTransform out;
  for (int i = 0; i < 9; ++i) out.rotation.val[i] = transform.rotation(i);
  for (int i = 0; i < 3; ++i) out.translation_mm[i] = transform.translation_mm(i);
  return out;
}

Targets ToTargets(const v1::IdentifyOptions& options) {
  return {{options.template_ids().begin(), options.template_ids().end()},
          {options.module_ids().begin(), options.module_ids().end()}};
}

absl::StatusOr<iamri::IdentifyOptions> ToIdentifyOptions(const v1::IdentifyOptions& options) {
  iamri::IdentifyOptions out;
  out.max_instances = options.max_instances();
  out.include_inlier_pairs = options.include_inlier_pairs();
  out.explain = options.explain();
  if (options.has_camera()) out.camera = ToCameraIntrinsics(options.camera());
  if (options.has_camera_mount()) {
    absl::StatusOr<RigidTransform> mount = ToRigidTransform(options.camera_mount(), "camera_mount");
    if (!mount.ok()) return mount.status();
    out.camera_mount = *mount;
  }
  return out;
}

TemplateSpec ToTemplateSpec(const v1::RegisterTemplateRequest& request) {
  TemplateSpec spec;
  spec.id = request.id();
  spec.display_name = request.display_name();
  for (const v1::Point& p : request.outline()) spec.outline.emplace_back(p.x(), p.y());
  if (request.has_physical_size()) {
    spec.physical_size =
        PhysicalSize{request.physical_size().width_mm(), request.physical_size().height_mm()};
  }
  spec.overwrite = request.overwrite();
  return spec;
}

void ToProto(const TemplateInfo& info, v1::TemplateInfo* out) {
  out->set_id(info.id);
  out->set_display_name(info.display_name);
  out->set_version(info.version);
  out->set_feature_count(info.feature_count);
  out->set_width(info.image_size.width);
  out->set_height(info.image_size.height);
  for (const cv::Point2d& p : info.outline) ToProto(p, out->add_outline());
  if (info.physical_size) {
    out->mutable_physical_size()->set_width_mm(info.physical_size->width_mm);
    out->mutable_physical_size()->set_height_mm(info.physical_size->height_mm);
  }
  out->set_registered_unix_ms(info.registered_unix_ms);
}

absl::StatusOr<Module> ToModule(const v1::Module& module) {
  Module out;
  out.id = module.id();
  out.display_name = module.display_name();
  for (const v1::ModuleFace& face : module.faces()) {
    ModuleFace f;
    f.id = face.id();
    f.template_id = face.template_id();
    absl::StatusOr<RigidTransform> placement =
        ToRigidTransform(face.placement(), absl::StrCat("face ", face.id(), " placement"));
    if (!placement.ok()) return placement.status();
    f.placement = *placement;
    out.faces.push_back(std::move(f));
  }
  return out;
}

void ToProto(const Module& module, v1::Module* out) {
  out->set_id(module.id);
  out->set_display_name(module.display_name);
  out->set_version(module.version);
  for (const ModuleFace& face : module.faces) {
    v1::ModuleFace* f = out->add_faces();
    f->set_id(face.id);
    f->set_template_id(face.template_id);
    ToProto(face.placement, f->mutable_placement());
  }
  out->set_registered_unix_ms(module.registered_unix_ms);
}

void AddImageAndKeypoints(const iamri::Template& prepared, const std::string& image_png,
                          v1::TemplateInfo* out) {
  out->set_image_png(image_png);
  for (const cv::KeyPoint& kp : prepared.features.keypoints) {
    v1::TemplateKeypoint* keypoint = out->add_keypoints();
    keypoint->set_x(kp.pt.x);
    keypoint->set_y(kp.pt.y);
    keypoint->set_size(kp.size);
    keypoint->set_angle(kp.angle);
    keypoint->set_level(kp.octave);
    keypoint->set_response(kp.response);
  }
}

iamri::TrackerOptions ToTrackerOptions(const v1::StreamTracking& tracking) {
  iamri::TrackerOptions options;
  if (tracking.full_frame_every() != 0) options.full_frame_every = tracking.full_frame_every();
  options.defer_full_frames = tracking.defer_full_frames();
  return options;
}

void ToProto(const iamri::IdentifyResult& result, v1::IdentifyResponse* out) {
  for (const iamri::Detection& d : result.detections) ToProto(d, out->add_detections());
  for (const iamri::ModuleDetection& m : result.modules) ToProto(m, out->add_modules());
  for (const iamri::TemplateExplanation& e : result.explanations) {
    v1::TemplateExplanation* explanation = out->add_explanations();
    explanation->set_template_id(e.template_id);
    for (const iamri::RejectedCandidate& c : e.rejected) {
      v1::RejectedCandidate* candidate = explanation->add_rejected();
      // RejectionStage's order, after the proto's UNSPECIFIED.
      candidate->set_stage(static_cast<v1::RejectionStage>(static_cast<int>(c.stage) + 1));
      candidate->set_reason(c.reason);
      candidate->set_matches(c.matches);
      candidate->set_inliers(c.inliers);
      candidate->set_score(c.score);
      candidate->set_visible_fraction(c.visible_fraction);
      for (const cv::Point2d& p : c.outline) ToProto(p, candidate->add_outline());
      if (!c.outline.empty()) ToProto(c.center, candidate->mutable_center());
    }
  }
  // Each row's Timings field is NAME_ms (proto_convert_test checks every one exists).
  v1::StageTimings* timings = out->mutable_timings();
  for (const iamri::StageTimingField& f : iamri::kStageTimingFields) {
    timings->GetReflection()->SetDouble(
        timings, v1::StageTimings::descriptor()->FindFieldByName(absl::StrCat(f.name, "_ms")),
        result.timings.*f.member);
  }
  out->set_frame_features(result.frame_features);
}

void ToProto(const absl::Status& status, v1::FrameStatus* out) {
  // FrameStatus carries google.rpc.Code numbers, which absl::StatusCode shares.
  out->set_code(static_cast<int32_t>(status.code()));
  out->set_message(std::string(status.message()));
}

}  // namespace iamri::server
