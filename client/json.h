// The command line's JSON Lines output, written with nlohmann-json (nlohmann-json3-dev). Objects
// are ordered_json, so keys come out in the order the contract lists them (README.md).
#ifndef IAMRI_CLIENT_JSON_H_
#define IAMRI_CLIENT_JSON_H_

#include <nlohmann/json.hpp>
#include <string>
#include <string_view>

#include "core/identifier.h"

namespace iamri::cli {

using Json = nlohmann::ordered_json;

// `value` on one line, no spaces; invalid UTF-8 in strings replaced by U+FFFD, NaN and
// infinities written as null (nlohmann-json's own rules).
std::string JsonLine(const Json& value);

// {"template_id": ..., "template_version": v, "found": true, "homography": [...],
//  "corners": [[x,y],...], "center": [x,y], "matches": n, "inliers": n, "score": s,
//  "visible_fraction": v[, "pose":
//  {"rotation": [9 numbers, row-major], "translation_mm": [x,y,z], "reprojection_px": e,
//  "ambiguous": b}]}; no "pose" key when the detection has none (no camera or no physical size).
Json DetectionObject(const Detection& detection);

// {"module_id": ..., "module_version": v, "faces": [face ids], "face_detections": [detection
//  objects, faces' order][, "module_pose": {"rotation": [9], "translation_mm": [3],
//  "reprojection_px": e, "ambiguous": b}][, "observer_pose": {"rotation": [9],
//  "translation_mm": [3]}, "guidance": {"distance_mm": d, "bearing_deg": b, "elevation_deg": e,
//  "yaw_deg": y}][, "track_id": n]}: the keys of issue 35's interface, each when it is known.
Json ModuleObject(const ModuleDetection& module);

// [{"template_id": ..., "rejected": [{"stage": "too_few_matches" | "robust_fit" |
//   "outline_implausible" | "verification" | "duplicate", "reason": ..., "matches": n,
//   "inliers": n, "score": s, "visible_fraction": v[, "corners": [[x,y],...], "center": [x,y]]},
//   ...]}, ...]: IdentifyResult::explanations (IdentifyOptions::explain).
Json ExplanationsArray(const std::vector<TemplateExplanation>& explanations);

// {"decode": ms, "pyramid": ms, ...}: every stage of StageTimings, milliseconds.
Json TimingsObject(const StageTimings& timings);

// One line of the `identify --json` output for a frame that was identified:
// {"frame": ..., "ok": true, "detections": [...], "timing_ms": {...}}, with "modules": [...]
// (ModuleObject) after the detections when modules were looked for.
// With "explanations": [...] (ExplanationsArray) before "timing_ms" when the result has them.
std::string FrameResultJson(std::string_view frame, const IdentifyResult& result);

// One line for a frame that failed: {"frame": ..., "ok": false, "error": ...}.
std::string FrameErrorJson(std::string_view frame, std::string_view error);

// String forms (JsonLine of one value), for callers that still assemble lines by hand
// (stream_command.cc).
std::string JsonString(std::string_view text);
std::string JsonNumber(double value);
std::string DetectionJson(const Detection& detection);
std::string TimingsJson(const StageTimings& timings);

}  // namespace iamri::cli

#endif  // IAMRI_CLIENT_JSON_H_
