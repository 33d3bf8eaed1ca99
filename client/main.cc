// The `iamri` command line. Exit codes: 0 ok, 1 a call or some frames failed, 2 usage, 3 the
// server could not be reached (cli_common.h).
#include <cstdlib>
#include <iostream>
#include <string>
#include <string_view>
#include <vector>

#include "client/cli_common.h"
#include "client/commands.h"
#include "client/offline_identify.h"
#include "core/pose.h"

namespace {

constexpr int kUsageError = iamri::cli::kExitUsage;

constexpr char kUsage[] =
    "usage: iamri identify --template T.png [--template-id ID] [--max-instances N] [--json]\n"
    "                      [--explain] [--annotate DIR] [--preset default|paper] [--size-mm W H]\n"
    "                      [--camera [fisheye:]fx,fy,cx,cy[,k...] | --camera-file YAML]\n"
    "                      FRAME...\n"
    "       iamri identify --module M.yaml [--camera ... | --camera-file YAML]\n"
    "                      [--camera-mount r11,...,r33,tx,ty,tz] [--max-instances N] [--json]\n"
    "                      [--annotate DIR] [--preset ...] FRAME...\n"
    "  Identifies the template, or the module's faces, in each frame with the IAMRI library,\n"
    "  in-process.\n"
    "  --preset        the identifier's configuration (default: default; paper: as published)\n"
    "  --json          one JSON object per frame and line, in input order\n"
    "  --annotate DIR  writes each frame as PNG with outline, centre, inliers (and axes) drawn\n"
    "  --explain       also lists per template the best rejected candidates and the stage that\n"
    "                  rejected each (drawn dashed by --annotate)\n"
    "  --size-mm W H   the template face's physical size; with a camera every detection gets\n"
    "                  its pose in millimetres\n"
    "  --camera        the frames' camera in pixels: fx,fy,cx,cy with OpenCV's pinhole\n"
    "                  distortion (k1,k2,p1,p2[,k3[,k4,k5,k6]]), or "
    "fisheye:fx,fy,cx,cy,k1,k2,k3,k4\n"
    "                  (equidistant, cv::fisheye); with a lens, frames are identified in its\n"
    "                  rectified image and outlines drawn as the lens bends them\n"
    "  --camera-file   the same from a ROS camera_info YAML file (distortion_model plumb_bob,\n"
    "                  rational_polynomial or equidistant; camera_mount: rotation and\n"
    "                  translation_mm as --camera-mount's, which wins over it)\n"
    "  --module M.yaml a module file (README.md): its faces, their sizes and placements; with\n"
    "                  a camera each module detection gets its module pose, and with\n"
    "                  --camera-mount (the camera frame in the observer's: x forward, y left,\n"
    "                  z up, mm) its observer pose and docking guidance\n"
    "\n"
    "Against an iamri-server (--server HOST:PORT, default $IAMRI_SERVER or localhost:50051;\n"
    "replicas as HOST1:PORT,HOST2:PORT, balanced round-robin, idempotent calls retried on\n"
    "another; --deadline SECONDS for every call; --json where results are printed;\n"
    "TLS with --tls-ca CA.pem or $IAMRI_TLS_CA, mutual TLS adding --tls-cert C.pem --tls-key\n"
    "K.pem; a role token from --token-file FILE or $IAMRI_TOKEN):\n"
    "  iamri identify --server HOST:PORT [--template-id ID ...] [--max-instances N]\n"
    "                 [--camera ... | --camera-file YAML] [--explain] [--annotate DIR] FRAME...\n"
    "  iamri template add ID IMAGE [--name NAME] [--size-mm W H] [--outline x1,y1,...]\n"
    "                 [--overwrite]\n"
    "  iamri template list | show ID | rm ID\n"
    "  iamri module add MODULE.yaml [--overwrite]   (faces as templates MODULE.FACE, then the\n"
    "                 module) | list | show ID | rm ID [--keep-templates]\n"
    "  iamri batch [--jobs N] [--out results.jsonl] [--annotate DIR] [--camera ...]\n"
    "              DIR|FILES...\n"
    "  iamri stream [--fps F] [--max-frames N] [--skip-stale] [--annotate-video OUT.avi]\n"
    "               [--camera ...] VIDEO|DEVICE\n"
    "  iamri load [--clients N] [--fps F] [--duration S] [--raw] FRAMES...\n"
    "  iamri health\n"
    "Exit codes: 0 ok, 1 a call or some frames failed, 2 usage, 3 server unreachable.\n";

// The server mode of `identify`: no --template, and a server named (--server or IAMRI_SERVER)
// or a registered template asked for (--template-id).
bool GoesToServer(const std::vector<std::string>& args) {
  bool server_named = std::getenv(iamri::cli::kServerEnv) != nullptr;
  for (const std::string& arg : args) {
    if (arg == "--template" || arg == "--module") return false;
    if (arg == "--server" || arg == "--template-id" || arg == "--module-id") server_named = true;
  }
  return server_named;
}

int Usage(std::string_view problem) {
  std::cerr << "iamri: " << problem << "\n" << kUsage;
  return kUsageError;
}

// The offline `identify`: its own flags, then those it shares with the server's
// (ArgReader::IdentifyOption: --camera, --camera-file, --camera-mount, --max-instances,
// --explain). --template-id names the template file's detections here.
int Identify(const std::vector<std::string>& args) {
  iamri::cli::OfflineIdentifyArgs parsed;
  iamri::client::IdentifyOptions options;
  iamri::cli::ArgReader reader(args);
  while (!reader.Done() && reader.error().empty()) {
    const std::string& arg = reader.Next();
    if (arg == "--template") {
      reader.Value(arg, &parsed.template_path);
    } else if (arg == "--module") {
      reader.Value(arg, &parsed.module_path);
    } else if (arg == "--template-id") {
      reader.Value(arg, &parsed.template_id);
    } else if (arg == "--json") {
      parsed.json = true;
    } else if (arg == "--preset") {
      if (reader.Value(arg, &parsed.preset) &&
          !iamri::IdentifierOptions::Preset(parsed.preset).ok()) {
        reader.Fail("--preset needs a name: default or paper");
      }
    } else if (arg == "--annotate") {
      reader.Value(arg, &parsed.annotate_dir);
    } else if (arg == "--size-mm") {
      iamri::PhysicalSize size;
      if (reader.DoubleValue(arg, 0.0, &size.width_mm) &&
          reader.DoubleValue(arg, 0.0, &size.height_mm)) {
        if (!iamri::ValidatePhysicalSize(size).ok()) {
          reader.Fail("--size-mm needs the width and the height in millimetres, both > 0");
        }
        parsed.size = size;
      }
    } else if (arg == "--help" || arg == "-h") {
      std::cout << kUsage;
      return 0;
    } else if (arg != "--module-id" && reader.IdentifyOption(arg, &options)) {
      // Read into `options`.
    } else if (iamri::cli::IsOption(arg)) {
      reader.Fail("unknown option " + arg);
    } else {
      parsed.frames.push_back(arg);
    }
  }
  if (!reader.error().empty()) return Usage(reader.error());
  parsed.max_instances = options.max_instances;
  parsed.explain = options.explain;
  parsed.camera = options.camera;
  if (parsed.template_path.empty() == parsed.module_path.empty()) {
    return Usage(
        "identify needs one of --template T.png and --module M.yaml (offline), or --server "
        "HOST:PORT, IAMRI_SERVER or --template-id ID (server)");
  }
  if (!parsed.module_path.empty() && parsed.size) {
    return Usage("--size-mm is for --template: a module file gives each face's size");
  }
  if (reader.camera_mount_given() && (parsed.module_path.empty() || !parsed.camera)) {
    return Usage("--camera-mount needs --module and --camera");
  }
  // A camera file's mount serves a module only.
  if (!parsed.module_path.empty()) parsed.camera_mount = options.camera_mount;
  if (parsed.frames.empty()) return Usage("identify needs at least one frame");
  return iamri::cli::RunOfflineIdentify(parsed, std::cout, std::cerr);
}

}  // namespace

int main(int argc, char** argv) {
  std::vector<std::string> args(argv + 1, argv + argc);
  if (args.empty()) return Usage("missing command");
  const std::string command = args.front();
  args.erase(args.begin());
  if (command == "identify") {
    return GoesToServer(args) ? iamri::cli::RunServerIdentify(args) : Identify(args);
  }
  if (command == "template") return iamri::cli::RunTemplateCommand(args);
  if (command == "module") return iamri::cli::RunModuleCommand(args);
  if (command == "batch") return iamri::cli::RunBatch(args);
  if (command == "stream") return iamri::cli::RunStream(args);
  if (command == "load") return iamri::cli::RunLoad(args);
  if (command == "health") return iamri::cli::RunHealth(args);
  if (command == "--help" || command == "-h" || command == "help") {
    std::cout << kUsage;
    return 0;
  }
  return Usage("unknown command " + command);
}
