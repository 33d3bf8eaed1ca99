// `iamri template ...`, `iamri identify --server ...` and `iamri health`.
#include <iostream>
#include <opencv2/imgcodecs.hpp>

#include "absl/strings/numbers.h"
#include "absl/strings/str_cat.h"
#include "absl/strings/str_format.h"
#include "absl/strings/str_split.h"
#include "client/annotate.h"
#include "client/cli_common.h"
#include "client/commands.h"
#include "client/json.h"
#include "client/offline_identify.h"

namespace iamri::cli {
namespace {

constexpr char kTemplateUsage[] =
    "usage: iamri template add ID IMAGE [--name NAME] [--size-mm W H] [--outline x1,y1,x2,y2,...]\n"
    "                          [--overwrite]\n"
    "       iamri template list\n"
    "       iamri template show ID [--save PNG]\n"
    "       iamri template rm ID\n"
    "  common: [--server HOST:PORT] [--deadline SECONDS] [--json]\n";

constexpr char kIdentifyUsage[] =
    "usage: iamri identify [--server HOST:PORT] [--template-id ID ...] [--module-id ID ...]\n"
    "                      [--max-instances N]\n"
    "                      [--camera [fisheye:]fx,fy,cx,cy[,k...] | --camera-file YAML]\n"
    "                      [--camera-mount r11,r12,r13,r21,r22,r23,r31,r32,r33,tx,ty,tz]\n"
    "                      [--annotate DIR] [--json]\n"
    "                      [--explain] [--deadline SECONDS] FRAME...\n"
    "  Identifies registered templates and modules (all of them without --template-id and\n"
    "  --module-id) on the server.\n"
    "  --camera-mount  the camera frame in the observer's (x forward, y left, z up; mm):\n"
    "            module detections with a pose get their observer pose and guidance (or the\n"
    "            camera file's camera_mount: rotation and translation_mm; the flag wins).\n"
    "  --camera  the frames' camera (pixels; OpenCV's pinhole distortion, or fisheye: and\n"
    "            k1..k4 as cv::fisheye), or --camera-file a ROS camera_info YAML file:\n"
    "            detections of templates registered with --size-mm get their pose in\n"
    "            millimetres; with a lens, frames are identified in its rectified image.\n"
    "  --explain  also lists per template the best rejected candidates and the stage that\n"
    "             rejected each (drawn dashed by --annotate).\n";

constexpr char kHealthUsage[] =
    "usage: iamri health [--server HOST:PORT] [--deadline SECONDS] [--json]\n"
    "  Exit 0 only when the server answers SERVING.\n";

// Smallest outline: a triangle, as x,y pairs.
constexpr size_t kMinOutlineValues = 6;

std::string OutlineText(const std::vector<cv::Point2d>& outline) {
  std::string out;
  for (size_t i = 0; i < outline.size(); ++i) {
    absl::StrAppendFormat(&out, "%s(%g, %g)", i > 0 ? " " : "", outline[i].x, outline[i].y);
  }
  return out;
}

absl::Time Registered(const TemplateInfo& info) {
  return absl::FromUnixMillis(info.registered_unix_ms);
}

std::string InfoJson(const TemplateInfo& info) {
  const PhysicalSize size = info.physical_size.value_or(PhysicalSize{});
  Json out;
  out["id"] = info.id;
  out["name"] = info.display_name;
  out["version"] = info.version;
  out["features"] = info.feature_count;
  out["width"] = info.image_size.width;
  out["height"] = info.image_size.height;
  Json outline = Json::array();
  for (const cv::Point2d& p : info.outline) outline.push_back(Json::array({p.x, p.y}));
  out["outline"] = std::move(outline);
  out["size_mm"] = Json::array({size.width_mm, size.height_mm});
  out["registered"] = absl::FormatTime(absl::RFC3339_sec, Registered(info), absl::UTCTimeZone());
  return JsonLine(out);
}

std::string InfoText(const TemplateInfo& info) {
  std::string out = absl::StrFormat(
      "%s\n  name:       %s\n  version:    %d\n  features:   %d\n  size:       %d x %d px\n",
      TerminalSafe(info.id), info.display_name.empty() ? "-" : TerminalSafe(info.display_name),
      info.version,
      info.feature_count, info.image_size.width, info.image_size.height);
  absl::StrAppendFormat(&out, "  outline:    %s\n", OutlineText(info.outline));
  if (info.physical_size) {
    absl::StrAppendFormat(&out, "  size (mm):  %g x %g\n", info.physical_size->width_mm,
                          info.physical_size->height_mm);
  }
  absl::StrAppendFormat(
      &out, "  registered: %s",
      absl::FormatTime("%Y-%m-%d %H:%M:%S UTC", Registered(info), absl::UTCTimeZone()));
  return out;
}

int TemplateAdd(ArgReader& reader, GlobalFlags flags) {
  client::TemplateSpec spec;
  std::vector<std::string> positional;
  while (!reader.Done()) {
    const std::string& arg = reader.Next();
    if (reader.Global(arg, &flags)) continue;
    if (arg == "--name") {
      reader.Value(arg, &spec.display_name);
    } else if (arg == "--size-mm") {
      PhysicalSize size;
      if (reader.DoubleValue(arg, 0.0, &size.width_mm) &&
          reader.DoubleValue(arg, 0.0, &size.height_mm)) {
        spec.physical_size = size;
      }
    } else if (arg == "--outline") {
      std::string text;
      if (!reader.Value(arg, &text)) continue;
      std::vector<double> values;
      for (absl::string_view part : absl::StrSplit(text, ',')) {
        double v = 0.0;
        if (!absl::SimpleAtod(part, &v)) {
          reader.Fail(absl::StrCat("--outline: \"", part, "\" is not a number"));
        }
        values.push_back(v);
      }
      if (values.size() % 2 != 0 || values.size() < kMinOutlineValues) {
        reader.Fail("--outline needs at least three x,y points: x1,y1,x2,y2,x3,y3,...");
      }
      for (size_t i = 0; i + 1 < values.size(); i += 2) {
        spec.outline.emplace_back(values[i], values[i + 1]);
      }
    } else if (arg == "--overwrite") {
      spec.overwrite = true;
    } else if (IsOption(arg)) {
      reader.Fail("unknown option " + arg);
    } else {
      positional.push_back(arg);
    }
  }
  if (!reader.error().empty()) return UsageError(reader.error(), kTemplateUsage);
  if (positional.size() != 2) return UsageError("template add needs ID and IMAGE", kTemplateUsage);
  spec.id = positional[0];
  absl::StatusOr<std::string> bytes = ReadFileBytes(positional[1]);
  if (!bytes.ok()) {
    std::cerr << "iamri: template image: " << bytes.status().message() << "\n";
    return kExitFailed;
  }
  spec.image = client::Frame::Encoded(*std::move(bytes));
  std::unique_ptr<client::Client> client = ConnectOrReport(flags, std::cerr);
  if (client == nullptr) return kExitFailed;
  absl::StatusOr<TemplateInfo> info = client->RegisterTemplate(spec);
  if (!info.ok()) {
    std::cerr << "iamri: template add " << spec.id << ": " << Explain(info.status(), flags.server)
              << "\n";
    return ExitCodeFor(info.status());
  }
  if (flags.json) {
    std::cout << InfoJson(*info) << "\n";
  } else {
    std::cout << absl::StrFormat("registered %s version %d: %d features, %d x %d px\n", info->id,
                                 info->version, info->feature_count, info->image_size.width,
                                 info->image_size.height);
  }
  return kExitOk;
}

// list, show [--save PNG] and rm.
int TemplateQuery(const std::string& verb, ArgReader& reader, GlobalFlags flags) {
  std::vector<std::string> positional;
  std::string save_path;
  while (!reader.Done()) {
    const std::string& arg = reader.Next();
    if (reader.Global(arg, &flags)) continue;
    if (verb == "show" && arg == "--save") {
      if (reader.Done()) {
        reader.Fail("--save needs a PNG file");
      } else {
        save_path = reader.Next();
      }
    } else if (IsOption(arg)) {
      reader.Fail("unknown option " + arg);
    } else {
      positional.push_back(arg);
    }
  }
  if (!reader.error().empty()) return UsageError(reader.error(), kTemplateUsage);
  const size_t wanted = verb == "list" ? 0 : 1;
  if (positional.size() != wanted) {
    return UsageError(wanted == 0 ? "template list takes no arguments"
                                  : absl::StrCat("template ", verb, " needs exactly one ID"),
                      kTemplateUsage);
  }
  std::unique_ptr<client::Client> client = ConnectOrReport(flags, std::cerr);
  if (client == nullptr) return kExitFailed;
  if (verb == "list") {
    absl::StatusOr<std::vector<TemplateInfo>> all = client->ListTemplates();
    if (!all.ok()) {
      std::cerr << "iamri: template list: " << Explain(all.status(), flags.server) << "\n";
      return ExitCodeFor(all.status());
    }
    if (flags.json) {
      for (const TemplateInfo& info : *all) std::cout << InfoJson(info) << "\n";
    } else if (all->empty()) {
      std::cout << "no templates registered on " << flags.server << "\n";
    } else {
      std::cout << absl::StrFormat("%-24s %7s %8s %11s  %s\n", "ID", "VERSION", "FEATURES",
                                   "SIZE (px)", "NAME");
      for (const TemplateInfo& info : *all) {
        std::cout << absl::StrFormat(
            "%-24s %7d %8d %11s  %s\n", TerminalSafe(info.id), info.version, info.feature_count,
            absl::StrCat(info.image_size.width, "x", info.image_size.height),
            TerminalSafe(info.display_name));
      }
    }
    return kExitOk;
  }
  const std::string& id = positional[0];
  if (verb == "show") {
    absl::StatusOr<TemplateInfo> info = client->GetTemplate(id, !save_path.empty());
    if (!info.ok()) {
      std::cerr << "iamri: template show: " << Explain(info.status(), flags.server) << "\n";
      return ExitCodeFor(info.status());
    }
    std::cout << (flags.json ? InfoJson(*info) : InfoText(*info)) << "\n";
    if (!save_path.empty()) {
      const absl::Status written =
          WritePng(save_path, DrawTemplateFeatures(info->image, info->keypoints));
      if (!written.ok()) {
        std::cerr << "iamri: template show: " << written.message() << "\n";
        return kExitFailed;
      }
      if (!flags.json) std::cout << "saved " << save_path << "\n";
    }
    return kExitOk;
  }
  if (absl::Status deleted = client->DeleteTemplate(id); !deleted.ok()) {
    std::cerr << "iamri: template rm: " << Explain(deleted, flags.server) << "\n";
    return ExitCodeFor(deleted);
  }
  if (!flags.json) std::cout << "removed " << id << "\n";
  return kExitOk;
}

}  // namespace

int RunTemplateCommand(const std::vector<std::string>& args) {
  if (args.empty()) return UsageError("template needs add, list, show or rm", kTemplateUsage);
  const std::string& verb = args[0];
  const std::vector<std::string> rest(args.begin() + 1, args.end());
  ArgReader reader(rest);
  if (verb == "add") return TemplateAdd(reader, DefaultGlobalFlags());
  if (verb == "list" || verb == "show" || verb == "rm") {
    return TemplateQuery(verb, reader, DefaultGlobalFlags());
  }
  if (verb == "--help" || verb == "-h") {
    std::cout << kTemplateUsage;
    return kExitOk;
  }
  return UsageError("unknown template command " + verb, kTemplateUsage);
}

int RunServerIdentify(const std::vector<std::string>& args) {
  GlobalFlags flags = DefaultGlobalFlags();
  client::IdentifyOptions options;
  std::string annotate_dir;
  std::vector<std::string> frames;
  ArgReader reader(args);
  while (!reader.Done()) {
    const std::string& arg = reader.Next();
    if (reader.Global(arg, &flags) || reader.IdentifyOption(arg, &options)) continue;
    if (arg == "--annotate") {
      reader.Value(arg, &annotate_dir);
    } else if (arg == "--help" || arg == "-h") {
      std::cout << kIdentifyUsage;
      return kExitOk;
    } else if (IsOption(arg)) {
      reader.Fail("unknown option " + arg);
    } else {
      frames.push_back(arg);
    }
  }
  if (!reader.error().empty()) return UsageError(reader.error(), kIdentifyUsage);
  if (frames.empty()) return UsageError("identify needs at least one frame", kIdentifyUsage);
  options.include_inlier_pairs = !annotate_dir.empty();
  std::unique_ptr<client::Client> client = ConnectOrReport(flags, std::cerr);
  if (client == nullptr) return kExitFailed;

  int failures = 0;
  for (int index = 0; index < static_cast<int>(frames.size()); ++index) {
    const std::string& path = frames[index];
    absl::StatusOr<std::string> bytes = ReadFileBytes(path);
    absl::StatusOr<IdentifyResult> result =
        bytes.ok() ? client->Identify(client::Frame::Encoded(*bytes), options) : bytes.status();
    if (!result.ok()) {
      const absl::Status& status = result.status();
      ++failures;
      // A bad frame is that frame's problem; anything else (server, template, deadline) ends
      // the run with one line.
      if (!bytes.ok() || status.code() == absl::StatusCode::kInvalidArgument) {
        const std::string message(status.message());
        std::cout << (flags.json ? FrameErrorJson(path, message)
                                 : absl::StrCat(path, ": error: ", message))
                  << "\n";
        continue;
      }
      std::cerr << "iamri: identify " << path << ": " << Explain(status, flags.server) << "\n";
      return ExitCodeFor(status);
    }
    std::cout << (flags.json ? FrameResultJson(path, *result) : HumanSummary(path, *result))
              << "\n";
    std::cout.flush();
    if (!annotate_dir.empty()) {
      const cv::Mat frame = DecodeImageBytes(*bytes, cv::IMREAD_COLOR);
      const absl::Status written = frame.empty()
                                       ? absl::InvalidArgumentError(DescribeUnreadable(path))
                                       : WritePng(AnnotationPath(annotate_dir, path, index),
                                                  AnnotateFrame(frame, result->detections,
                                                                options.camera,
                                                                result->explanations));
      if (!written.ok()) {
        ++failures;
        std::cerr << "iamri: " << written.message() << "\n";
      }
    }
  }
  return failures == 0 ? kExitOk : kExitFailed;
}

int RunHealth(const std::vector<std::string>& args) {
  GlobalFlags flags = DefaultGlobalFlags();
  ArgReader reader(args);
  while (!reader.Done()) {
    const std::string& arg = reader.Next();
    if (reader.Global(arg, &flags)) continue;
    if (arg == "--help" || arg == "-h") {
      std::cout << kHealthUsage;
      return kExitOk;
    }
    reader.Fail("unexpected argument " + arg);
  }
  if (!reader.error().empty()) return UsageError(reader.error(), kHealthUsage);
  std::unique_ptr<client::Client> client = ConnectOrReport(flags, std::cerr);
  if (client == nullptr) return kExitFailed;
  absl::StatusOr<client::ServingStatus> status = client->Health();
  if (!status.ok()) {
    std::cerr << "iamri: health: " << Explain(status.status(), flags.server) << "\n";
    return ExitCodeFor(status.status());
  }
  const char* name = "UNKNOWN";
  switch (*status) {
    case client::ServingStatus::kServing:
      name = "SERVING";
      break;
    case client::ServingStatus::kNotServing:
      name = "NOT_SERVING";
      break;
    case client::ServingStatus::kServiceUnknown:
      name = "SERVICE_UNKNOWN";
      break;
    case client::ServingStatus::kUnknown:
      break;
  }
  if (flags.json) {
    Json line;
    line["server"] = flags.server;
    line["status"] = name;
    std::cout << JsonLine(line) << "\n";
  } else {
    std::cout << flags.server << ": " << name
              << (*status == client::ServingStatus::kNotServing ? " (starting or draining)" : "")
              << "\n";
  }
  return *status == client::ServingStatus::kServing ? kExitOk : kExitFailed;
}

}  // namespace iamri::cli
