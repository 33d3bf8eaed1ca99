#include "client/json.h"

namespace iamri::cli {
namespace {

Json Numbers(const double* values, int count) {
  Json out = Json::array();
  for (int i = 0; i < count; ++i) out.push_back(values[i]);
  return out;
}

Json PointArray(const cv::Point2d& p) { return Json::array({p.x, p.y}); }

Json PoseObject(const Pose& pose) {
  Json out;
  out["rotation"] = Numbers(pose.rotation.val, 9);
  out["translation_mm"] = Numbers(pose.translation_mm.val, 3);
  out["reprojection_px"] = pose.reprojection_px;
  out["ambiguous"] = pose.ambiguous;
  return out;
}

Json RigidTransformObject(const RigidTransform& transform) {
  Json out;
  out["rotation"] = Numbers(transform.rotation.val, 9);
  out["translation_mm"] = Numbers(transform.translation_mm.val, 3);
  return out;
}

Json GuidanceObject(const Guidance& guidance) {
  Json out;
  out["distance_mm"] = guidance.distance_mm;
  out["bearing_deg"] = guidance.bearing_deg;
  out["elevation_deg"] = guidance.elevation_deg;
  out["yaw_deg"] = guidance.yaw_deg;
  return out;
}

}  // namespace

std::string JsonLine(const Json& value) {
  return value.dump(-1, ' ', false, Json::error_handler_t::replace);
}

Json DetectionObject(const Detection& detection) {
  Json out;
  out["template_id"] = detection.template_id;
  out["template_version"] = detection.template_version;
  out["found"] = true;
  out["homography"] = Numbers(detection.homography.val, 9);
  Json corners = Json::array();
  for (const cv::Point2d& p : detection.outline) corners.push_back(PointArray(p));
  out["corners"] = std::move(corners);
  out["center"] = PointArray(detection.center);
  out["matches"] = detection.matches;
  out["inliers"] = detection.inliers;
  out["score"] = detection.score;
  out["visible_fraction"] = detection.visible_fraction;
  if (detection.pose) out["pose"] = PoseObject(*detection.pose);
  if (detection.track_id > 0) {
    out["track_id"] = detection.track_id;
    out["tracked"] = detection.tracked;
  }
  return out;
}

Json ModuleObject(const ModuleDetection& module) {
  Json out;
  out["module_id"] = module.module_id;
  out["module_version"] = module.module_version;
  out["faces"] = module.faces;
  Json faces = Json::array();
  for (const Detection& d : module.face_detections) faces.push_back(DetectionObject(d));
  out["face_detections"] = std::move(faces);
  if (module.module_pose) out["module_pose"] = PoseObject(*module.module_pose);
  if (module.observer_pose) out["observer_pose"] = RigidTransformObject(*module.observer_pose);
  if (module.guidance) out["guidance"] = GuidanceObject(*module.guidance);
  if (module.track_id > 0) out["track_id"] = module.track_id;
  return out;
}

Json TimingsObject(const StageTimings& t) {
  Json out;
  for (const StageTimingField& f : kStageTimingFields) {
    if (f.json_key != nullptr) out[f.json_key] = t.*f.member;
  }
  return out;
}

Json ExplanationsArray(const std::vector<TemplateExplanation>& explanations) {
  Json out = Json::array();
  for (const TemplateExplanation& e : explanations) {
    Json rejected = Json::array();
    for (const RejectedCandidate& c : e.rejected) {
      Json candidate;
      candidate["stage"] = RejectionStageName(c.stage);
      candidate["reason"] = c.reason;
      candidate["matches"] = c.matches;
      candidate["inliers"] = c.inliers;
      candidate["score"] = c.score;
      candidate["visible_fraction"] = c.visible_fraction;
      if (!c.outline.empty()) {
        Json corners = Json::array();
        for (const cv::Point2d& p : c.outline) corners.push_back(PointArray(p));
        candidate["corners"] = std::move(corners);
        candidate["center"] = PointArray(c.center);
      }
      rejected.push_back(std::move(candidate));
    }
    out.push_back(Json{{"template_id", e.template_id}, {"rejected", std::move(rejected)}});
  }
  return out;
}

std::string FrameResultJson(std::string_view frame, const IdentifyResult& result) {
  Json out;
  out["frame"] = frame;
  out["ok"] = true;
  Json detections = Json::array();
  for (const Detection& d : result.detections) detections.push_back(DetectionObject(d));
  out["detections"] = std::move(detections);
  if (!result.modules.empty()) {
    Json modules = Json::array();
    for (const ModuleDetection& m : result.modules) modules.push_back(ModuleObject(m));
    out["modules"] = std::move(modules);
  }
  if (!result.explanations.empty()) out["explanations"] = ExplanationsArray(result.explanations);
  out["timing_ms"] = TimingsObject(result.timings);
  return JsonLine(out);
}

std::string FrameErrorJson(std::string_view frame, std::string_view error) {
  Json out;
  out["frame"] = frame;
  out["ok"] = false;
  out["error"] = error;
  return JsonLine(out);
}

std::string JsonString(std::string_view text) { return JsonLine(Json(text)); }

std::string JsonNumber(double value) { return JsonLine(Json(value)); }

std::string DetectionJson(const Detection& detection) {
  return JsonLine(DetectionObject(detection));
}

std::string TimingsJson(const StageTimings& timings) { return JsonLine(TimingsObject(timings)); }

}  // namespace iamri::cli
