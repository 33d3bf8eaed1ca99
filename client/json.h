// Minimal JSON writing for the command line's JSON Lines output.
#ifndef IAMRI_CLIENT_JSON_H_
#define IAMRI_CLIENT_JSON_H_

#include <string>
#include <string_view>

#include "core/identifier.h"

namespace iamri::cli {

// `text` as a JSON string literal, quotes included; control characters escaped and invalid
// UTF-8 bytes replaced by U+FFFD.
std::string JsonString(std::string_view text);

// A finite number as JSON (shortest round-trip form); NaN and infinities become null.
std::string JsonNumber(double value);

// {"template_id": ..., "found": true, "homography": [...], "corners": [[x,y],...],
//  "center": [x,y], "matches": n, "inliers": n, "score": s[, "pose": {"rotation": [9 numbers,
//  row-major], "translation_mm": [x,y,z], "reprojection_px": e, "ambiguous": b}]}; no "pose"
//  key when the detection has none (no camera or no physical size).
std::string DetectionJson(const Detection& detection);

// {"pyramid": ms, "fast": ms, ...}: every stage of StageTimings, milliseconds.
std::string TimingsJson(const StageTimings& timings);

// One line of the `identify --json` output for a frame that was identified.
std::string FrameResultJson(std::string_view frame, const IdentifyResult& result);

// One line for a frame that failed: {"frame": ..., "ok": false, "error": ...}.
std::string FrameErrorJson(std::string_view frame, std::string_view error);

}  // namespace iamri::cli

#endif  // IAMRI_CLIENT_JSON_H_
