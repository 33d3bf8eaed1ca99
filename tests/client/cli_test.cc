// The real `iamri` binary against a real iamri-server process: the whole workflow, annotated
// pictures, usage errors and an unreachable server.
#include <gtest/gtest.h>
#include <signal.h>
#include <sys/wait.h>

#include <algorithm>
#include <chrono>
#include <filesystem>
#include <fstream>
#include <nlohmann/json.hpp>
#include <opencv2/imgcodecs.hpp>
#include <opencv2/imgproc.hpp>
#include <opencv2/videoio.hpp>
#include <string>
#include <thread>
#include <vector>

#include "absl/strings/match.h"
#include "absl/strings/str_cat.h"
#include "absl/strings/str_join.h"
#include "absl/strings/str_split.h"
#include "absl/strings/str_format.h"
#include "bench/module_scene.h"
#include "bench/synthetic.h"
#include "tests/client/test_support.h"
#include "tests/scene.h"

namespace iamri::testing {
namespace {

using nlohmann::json;

// Centre error allowed on generated scenes, pixels (the core's end-to-end bound).
constexpr double kCenterTolerancePx = 2.5;
// Corner difference allowed between the server and the offline mode on the same pair, pixels.
constexpr double kModeAgreementPx = 3.0;
// A pixel counts as drawn on when a channel changed by more than this, gray levels.
constexpr int kDrawnDelta = 40;
// Share of the sampled outline pixels that must have been drawn on.
constexpr double kMinDrawnShare = 0.8;
// Frames of the generated test video.
constexpr int kVideoFrames = 8;
constexpr double kVideoFps = 10.0;
// Pose bounds of the generated posed scene (the targets).
constexpr double kMaxPoseRotationDeg = 1.0;
constexpr double kMaxPoseTranslationFraction = 0.01;

std::vector<json> JsonLines(const std::string& text) {
  std::vector<json> lines;
  for (absl::string_view line : absl::StrSplit(text, '\n', absl::SkipEmpty())) {
    lines.push_back(json::parse(line));
  }
  return lines;
}

// Runs every command line at once (independent processes) and returns their results in order.
std::vector<CliResult> RunAll(const std::vector<std::vector<std::string>>& cases) {
  std::vector<CliProcess> processes;
  for (const std::vector<std::string>& args : cases) processes.push_back(StartCli(args));
  std::vector<CliResult> results;
  for (const CliProcess& p : processes) results.push_back(WaitCli(p));
  return results;
}

int LineCount(const std::string& text) {
  return static_cast<int>(std::count(text.begin(), text.end(), '\n'));
}

// One clear line: no gRPC internals.
void ExpectOneCleanLine(const CliResult& r) {
  EXPECT_EQ(LineCount(r.err), 1) << r.err;
  EXPECT_TRUE(absl::StartsWith(r.err, "iamri: ")) << r.err;
  for (const char* internal : {"ipv4:", "ipv6:", "grpc_status", "failed to connect"}) {
    EXPECT_FALSE(absl::StrContains(r.err, internal)) << r.err;
  }
}

double Distance(const json& point, const cv::Point2d& p) {
  return std::hypot(point[0].get<double>() - p.x, point[1].get<double>() - p.y);
}

// The generated scenes: box.png at three poses in an 848 x 800 frame.
std::vector<Scene> Scenes() {
  return {MakeScene(Similarity(0.9, 10.0, 250.0, 200.0)),
          MakeScene(Similarity(0.7, -20.0, 300.0, 450.0)),
          MakeScene(Similarity(1.1, 5.0, 150.0, 300.0))};
}

// Share of the points along `outline` where `annotated` differs clearly from `original`.
double DrawnShare(const cv::Mat& original, const cv::Mat& annotated,
                  const std::vector<cv::Point2d>& outline) {
  constexpr int kSamplesPerEdge = 50;
  int drawn = 0, total = 0;
  for (size_t i = 0; i < outline.size(); ++i) {
    const cv::Point2d a = outline[i], b = outline[(i + 1) % outline.size()];
    for (int k = 0; k < kSamplesPerEdge; ++k) {
      const cv::Point2d p = a + (b - a) * (k / double(kSamplesPerEdge));
      const cv::Point q(cvRound(p.x), cvRound(p.y));
      if (!cv::Rect(cv::Point(), original.size()).contains(q)) continue;
      ++total;
      const cv::Vec3b u = original.at<cv::Vec3b>(q), v = annotated.at<cv::Vec3b>(q);
      for (int c = 0; c < 3; ++c) {
        if (std::abs(int(u[c]) - int(v[c])) > kDrawnDelta) {
          ++drawn;
          break;
        }
      }
    }
  }
  return total == 0 ? 0.0 : double(drawn) / total;
}

class CliEndToEnd : public ::testing::Test {
 protected:
  void SetUp() override {
    dir_ = MakeTempDir();
    absl::StatusOr<std::unique_ptr<ServerProcess>> server = ServerProcess::Start(dir_ + "/data");
    ASSERT_TRUE(server.ok()) << server.status();
    server_ = *std::move(server);
  }
  void TearDown() override {
    if (server_ != nullptr) server_->Stop();
    std::filesystem::remove_all(dir_);
  }

  // `iamri ARGS... --server ADDRESS`
  CliResult Run(std::vector<std::string> args) {
    args.push_back("--server");
    args.push_back(server_->address());
    return RunCli(args);
  }

  void AddBox() {
    const CliResult added = Run({"template", "add", "box", DataPath("box.png")});
    ASSERT_EQ(added.exit_code, 0) << added.err;
  }

  std::string dir_;
  std::unique_ptr<ServerProcess> server_;
};

// A display name with escape sequences and a newline reaches the terminal escaped: it can
// neither clear the screen nor forge a row of the table (--json escapes it its own way).
TEST_F(CliEndToEnd, TemplateListAndShowEscapeControlBytes) {
  CliResult r = Run({"template", "add", "box", DataPath("box.png"), "--name",
                     "evil\x1b[2J\nbox 1 9999 fake"});
  ASSERT_EQ(r.exit_code, 0) << r.err;
  for (const std::vector<std::string>& args :
       {std::vector<std::string>{"template", "list"}, {"template", "show", "box"}}) {
    r = Run(args);
    ASSERT_EQ(r.exit_code, 0) << r.err;
    EXPECT_FALSE(absl::StrContains(r.out, "\x1b")) << r.out;
    EXPECT_TRUE(absl::StrContains(r.out, "evil\\x1b[2J\\nbox 1 9999 fake")) << r.out;
  }
  r = Run({"template", "list"});
  EXPECT_EQ(std::count(r.out.begin(), r.out.end(), '\n'), 2) << r.out;  // Header and one row.
}

TEST_F(CliEndToEnd, TemplateIdentifyBatchStreamRemove) {
  // template add, a second time without --overwrite, list, show.
  CliResult r = Run({"template", "add", "box", DataPath("box.png"), "--name", "Cardboard box",
                     "--size-mm", "120", "80"});
  ASSERT_EQ(r.exit_code, 0) << r.err;
  EXPECT_TRUE(absl::StrContains(r.out, "registered box version 1")) << r.out;
  r = Run({"template", "add", "box", DataPath("box.png")});
  EXPECT_EQ(r.exit_code, 1);
  ExpectOneCleanLine(r);
  EXPECT_TRUE(absl::StrContains(r.err, "--overwrite")) << r.err;

  r = Run({"template", "list", "--json"});
  ASSERT_EQ(r.exit_code, 0) << r.err;
  std::vector<json> listed = JsonLines(r.out);
  ASSERT_EQ(listed.size(), 1u) << r.out;
  EXPECT_EQ(listed[0]["id"], "box");
  EXPECT_EQ(listed[0]["version"], 1);
  EXPECT_GT(listed[0]["features"].get<int>(), 100);

  r = Run({"template", "show", "box", "--json"});
  ASSERT_EQ(r.exit_code, 0) << r.err;
  const json shown = json::parse(r.out);
  EXPECT_EQ(shown["name"], "Cardboard box");
  EXPECT_EQ(shown["width"], 324);
  EXPECT_EQ(shown["height"], 223);
  EXPECT_EQ(shown["size_mm"], json::array({120, 80}));
  EXPECT_EQ(shown["outline"].size(), 4u);

  // show --save: the template as the server holds it, with its features drawn in colour.
  const std::string saved = dir_ + "/box-features.png";
  r = Run({"template", "show", "box", "--save", saved});
  ASSERT_EQ(r.exit_code, 0) << r.err;
  const cv::Mat drawn = cv::imread(saved, cv::IMREAD_COLOR);
  ASSERT_EQ(drawn.size(), cv::Size(324, 223));
  std::vector<cv::Mat> channels;
  cv::split(drawn, channels);
  // Gray pixels have equal channels; the drawn features do not.
  EXPECT_GT(cv::countNonZero(channels[1] != channels[2]), 1000);

  // identify: the generated scene with its known centre, and the real pair beside the offline
  // mode's answer (the same JSON Lines, so scripts can switch between the two).
  const Scene scene = Scenes()[0];
  const std::string scene_path = dir_ + "/scene.png";
  WriteImage(scene_path, scene.image);
  r = Run({"identify", "--json", "--template-id", "box", scene_path, DataPath("box_in_scene.png")});
  ASSERT_EQ(r.exit_code, 0) << r.err;
  std::vector<json> frames = JsonLines(r.out);
  ASSERT_EQ(frames.size(), 2u) << r.out;
  EXPECT_EQ(frames[0]["frame"], scene_path);
  ASSERT_EQ(frames[0]["ok"], true);
  ASSERT_EQ(frames[0]["detections"].size(), 1u) << r.out;
  const json& found = frames[0]["detections"][0];
  EXPECT_EQ(found["template_id"], "box");
  EXPECT_EQ(found["found"], true);
  EXPECT_EQ(found["homography"].size(), 9u);
  EXPECT_LT(Distance(found["center"], scene.center), kCenterTolerancePx) << found.dump();
  EXPECT_GT(frames[0]["timing_ms"]["total"].get<double>(), 0.0);

  const CliResult offline = RunCli({"identify", "--template", DataPath("box.png"), "--template-id",
                                    "box", "--json", DataPath("box_in_scene.png")});
  ASSERT_EQ(offline.exit_code, 0) << offline.err;
  const json expected = json::parse(offline.out);
  ASSERT_EQ(frames[1]["detections"].size(), 1u) << r.out;
  ASSERT_EQ(expected["detections"].size(), 1u) << offline.out;
  for (const json* line : std::vector<const json*>{&frames[1], &expected}) {
    std::vector<std::string> keys;
    for (const auto& item : line->items()) keys.push_back(item.key());
    EXPECT_EQ(keys, (std::vector<std::string>{"detections", "frame", "ok", "timing_ms"}));
  }
  const json& server_corners = frames[1]["detections"][0]["corners"];
  const json& offline_corners = expected["detections"][0]["corners"];
  ASSERT_EQ(server_corners.size(), offline_corners.size());
  for (size_t i = 0; i < server_corners.size(); ++i) {
    EXPECT_LT(Distance(server_corners[i],
                       {offline_corners[i][0].get<double>(), offline_corners[i][1].get<double>()}),
              kModeAgreementPx);
  }

  // batch over a folder: three scenes, one corrupt PNG, one text file (not an image).
  const std::string folder = dir_ + "/frames";
  std::filesystem::create_directories(folder + "/more");
  const std::vector<Scene> scenes = Scenes();
  for (size_t i = 0; i < scenes.size(); ++i) {
    WriteImage(absl::StrCat(folder, i == 2 ? "/more" : "", "/scene", i, ".png"), scenes[i].image);
  }
  {
    std::vector<uchar> png;
    cv::imencode(".png", scenes[0].image, png);
    std::ofstream(folder + "/corrupt.png", std::ios::binary)
        .write(reinterpret_cast<const char*>(png.data()),
               static_cast<std::streamsize>(png.size() / 3));
    std::ofstream(folder + "/notes.txt") << "not an image\n";
  }
  const std::string results = dir_ + "/results.jsonl";
  r = Run({"batch", "--out", results, "--annotate", dir_ + "/batch-pictures", folder});
  EXPECT_EQ(r.exit_code, 1) << r.err;  // Some frames failed.
  std::ifstream in(results);
  const std::string written((std::istreambuf_iterator<char>(in)), std::istreambuf_iterator<char>());
  std::vector<json> answers = JsonLines(written);
  ASSERT_EQ(answers.size(), 4u) << written;
  int errors = 0;
  for (const json& a : answers) {
    if (a["ok"] == false) {
      ++errors;
      EXPECT_TRUE(absl::EndsWith(a["frame"].get<std::string>(), "/corrupt.png")) << a.dump();
      EXPECT_FALSE(a["error"].get<std::string>().empty());
    } else {
      EXPECT_EQ(a["detections"].size(), 1u) << a.dump();
    }
  }
  EXPECT_EQ(errors, 1);
  EXPECT_TRUE(absl::StrContains(r.err, "4 of 4 frames answered")) << r.err;
  EXPECT_TRUE(absl::StrContains(r.err, "1 error(s)")) << r.err;
  EXPECT_TRUE(absl::StrContains(r.err, "found: box in 3 frame(s)")) << r.err;
  EXPECT_TRUE(absl::StrContains(r.err, "corrupt.png: ")) << r.err;
  int pictures = 0;
  for (const auto& entry : std::filesystem::directory_iterator(dir_ + "/batch-pictures")) {
    pictures += entry.path().extension() == ".png";
  }
  EXPECT_EQ(pictures, 3);

  // stream over a short video: every frame answered, in order, with an annotated video.
  const std::string video_path = dir_ + "/clip.avi";
  {
    cv::VideoWriter video(video_path, cv::VideoWriter::fourcc('M', 'J', 'P', 'G'), kVideoFps,
                          kSceneSize);
    ASSERT_TRUE(video.isOpened());
    for (int i = 0; i < kVideoFrames; ++i) {
      video.write(MakeScene(Similarity(0.8, 2.0 * i, 200.0 + 10.0 * i, 250.0)).image);
    }
  }
  const std::string annotated_video = dir_ + "/clip-annotated.avi";
  r = Run({"stream", "--json", "--fps", "0", "--annotate-video", annotated_video, video_path});
  ASSERT_EQ(r.exit_code, 0) << r.err;
  frames = JsonLines(r.out);
  ASSERT_EQ(frames.size(), static_cast<size_t>(kVideoFrames)) << r.out;
  for (int i = 0; i < kVideoFrames; ++i) {
    EXPECT_EQ(frames[i]["frame_id"], i);
    EXPECT_EQ(frames[i]["ok"], true);
    EXPECT_EQ(frames[i]["skipped"], false);
    EXPECT_EQ(frames[i]["detections"].size(), 1u) << frames[i].dump();
  }
  cv::VideoCapture check(annotated_video);
  ASSERT_TRUE(check.isOpened());
  EXPECT_EQ(static_cast<int>(check.get(cv::CAP_PROP_FRAME_COUNT)), kVideoFrames);

  // rm, then identify asks for a template that is gone.
  r = Run({"template", "rm", "box"});
  ASSERT_EQ(r.exit_code, 0) << r.err;
  r = Run({"identify", "--template-id", "box", scene_path});
  EXPECT_EQ(r.exit_code, 1);
  ExpectOneCleanLine(r);
  EXPECT_TRUE(absl::StrContains(r.err, "no template with id \"box\"")) << r.err;
  EXPECT_TRUE(absl::StrContains(r.err, "iamri template list")) << r.err;
  r = Run({"template", "rm", "box"});
  EXPECT_EQ(r.exit_code, 1);
  ExpectOneCleanLine(r);
}

TEST_F(CliEndToEnd, AnnotatedPicturesShowTheOutline) {
  ASSERT_NO_FATAL_FAILURE(AddBox());
  const std::vector<Scene> scenes = Scenes();
  std::vector<std::string> args = {"identify", "--annotate", dir_ + "/pictures"};
  for (size_t i = 0; i < scenes.size(); ++i) {
    args.push_back(absl::StrCat(dir_, "/scene", i, ".png"));
    WriteImage(args.back(), scenes[i].image);
  }
  const CliResult r = Run(args);
  ASSERT_EQ(r.exit_code, 0) << r.err;
  for (size_t i = 0; i < scenes.size(); ++i) {
    const std::string picture = absl::StrCat(dir_, "/pictures/", i, "-scene", i, ".png");
    const cv::Mat annotated = cv::imread(picture, cv::IMREAD_COLOR);
    ASSERT_FALSE(annotated.empty()) << "no " << picture;
    EXPECT_EQ(annotated.size(), kSceneSize);
    EXPECT_GT(DrawnShare(scenes[i].image, annotated, scenes[i].outline), kMinDrawnShare);
    // Far from the module nothing is drawn.
    EXPECT_EQ(annotated.at<cv::Vec3b>(0, 0), scenes[i].image.at<cv::Vec3b>(0, 0));
  }
}

// `jpeg` with an EXIF APP1 segment right after its start-of-image marker whose IFD0 holds one
// entry, Orientation (tag 0x0112, one SHORT) = `orientation`, in a little-endian TIFF block.
std::string WithExifOrientation(const std::vector<unsigned char>& jpeg, int orientation) {
  const unsigned char tiff[] = {'I',  'I', 0x2A, 0, 8, 0, 0, 0,  // Header, IFD0 at offset 8.
                                1,    0,                          // One entry.
                                0x12, 0x01, 3,    0, 1, 0, 0, 0,  // Orientation, SHORT, count 1.
                                static_cast<unsigned char>(orientation), 0, 0, 0,  // Its value.
                                0,    0,   0,    0};                                // No IFD1.
  const std::string payload = std::string("Exif\0\0", 6) +
                              std::string(reinterpret_cast<const char*>(tiff), sizeof(tiff));
  const size_t length = payload.size() + 2;  // The length field counts itself.
  const std::string app1 = std::string("\xFF\xE1") + static_cast<char>(length >> 8) +
                           static_cast<char>(length & 0xFF) + payload;
  std::string out(jpeg.begin(), jpeg.end());
  out.insert(2, app1);
  return out;
}

// A JPEG whose EXIF says "rotate 90 degrees clockwise to display" is used in the pixel order it
// stores, by the server and offline alike (issue 36 row 5): both find the box where the stored
// pixels have it, and the annotated picture is the stored frame with the outline on the box.
TEST_F(CliEndToEnd, ExifOrientationIgnoredThroughTheServerAndOffline) {
  ASSERT_NO_FATAL_FAILURE(AddBox());
  const Scene scene = Scenes()[0];
  std::vector<unsigned char> jpeg;
  ASSERT_TRUE(cv::imencode(".jpg", scene.image, jpeg, {cv::IMWRITE_JPEG_QUALITY, 95}));
  const std::string frame_path = dir_ + "/rotated-exif.jpg";
  {
    std::ofstream out(frame_path, std::ios::binary);
    out << WithExifOrientation(jpeg, 6);
  }
  // OpenCV reads the tag: applied, the frame would be turned on its side.
  ASSERT_EQ(cv::imread(frame_path, cv::IMREAD_COLOR).size(),
            cv::Size(kSceneSize.height, kSceneSize.width));
  const cv::Mat stored = cv::imread(frame_path, cv::IMREAD_COLOR | cv::IMREAD_IGNORE_ORIENTATION);
  ASSERT_EQ(stored.size(), kSceneSize);

  CliResult r = Run({"identify", "--json", "--annotate", dir_ + "/exif", frame_path});
  ASSERT_EQ(r.exit_code, 0) << r.err;
  const json served = json::parse(r.out);
  r = RunCli({"identify", "--template", DataPath("box.png"), "--template-id", "box", "--json",
              "--annotate", dir_ + "/exif-offline", frame_path});
  ASSERT_EQ(r.exit_code, 0) << r.err;
  const json offline = json::parse(r.out);
  for (const json* answer : {&served, &offline}) {
    ASSERT_EQ((*answer)["detections"].size(), 1u) << answer->dump();
    EXPECT_LT(Distance((*answer)["detections"][0]["center"], scene.center), kCenterTolerancePx)
        << answer->dump();
  }
  const json& a = served["detections"][0]["corners"];
  const json& b = offline["detections"][0]["corners"];
  ASSERT_EQ(a.size(), b.size());
  for (size_t i = 0; i < a.size(); ++i) {
    EXPECT_LT(Distance(a[i], {b[i][0].get<double>(), b[i][1].get<double>()}), kModeAgreementPx);
  }
  for (const std::string& folder : {dir_ + "/exif", dir_ + "/exif-offline"}) {
    const cv::Mat annotated = cv::imread(folder + "/0-rotated-exif.png", cv::IMREAD_COLOR);
    ASSERT_EQ(annotated.size(), kSceneSize) << folder;
    EXPECT_GT(DrawnShare(stored, annotated, scene.outline), kMinDrawnShare) << folder;
  }
}

// The pose contract of issue 12, the same in every mode: "pose" holds exactly rotation (9),
// translation_mm (3), reprojection_px and ambiguous, and is there only with a camera and a size.
void ExpectPose(const json& detection, const cv::Matx33d& rotation, const cv::Vec3d& t,
                double max_rotation_deg = kMaxPoseRotationDeg,
                double max_translation_fraction = kMaxPoseTranslationFraction) {
  ASSERT_TRUE(detection.contains("pose")) << detection.dump();
  const json& pose = detection["pose"];
  std::vector<std::string> keys;
  for (const auto& item : pose.items()) keys.push_back(item.key());
  EXPECT_EQ(keys, (std::vector<std::string>{"ambiguous", "reprojection_px", "rotation",
                                            "translation_mm"}));
  ASSERT_EQ(pose["rotation"].size(), 9u);
  ASSERT_EQ(pose["translation_mm"].size(), 3u);
  EXPECT_TRUE(pose["ambiguous"].is_boolean());
  EXPECT_GE(pose["reprojection_px"].get<double>(), 0.0);
  cv::Matx33d r;
  for (int i = 0; i < 9; ++i) r.val[i] = pose["rotation"][i].get<double>();
  cv::Vec3d found;
  for (int i = 0; i < 3; ++i) found[i] = pose["translation_mm"][i].get<double>();
  const double cos_angle = std::clamp((cv::trace(r.t() * rotation) - 1.0) / 2.0, -1.0, 1.0);
  EXPECT_LT(std::acos(cos_angle) * 180.0 / CV_PI, max_rotation_deg) << pose.dump();
  EXPECT_LT(cv::norm(found - t) / cv::norm(t), max_translation_fraction) << pose.dump();
}

TEST_F(CliEndToEnd, ExplainSaysWhyNothingWasFound) {
  // A frame without the box: with --explain every mode lists the box's rejected candidates,
  // each with its stage; without, the key is absent. Detections carry their visible fraction.
  cv::Mat empty;
  cv::resize(cv::imread(DataPath("fruits.jpg"), cv::IMREAD_GRAYSCALE), empty, kSceneSize);
  const std::string empty_path = dir_ + "/no-box.png";
  WriteImage(empty_path, empty);
  CliResult r = Run({"template", "add", "box", DataPath("box.png")});
  ASSERT_EQ(r.exit_code, 0) << r.err;
  const auto expect_explained = [](const json& frame) {
    EXPECT_TRUE(frame["detections"].empty()) << frame.dump();
    ASSERT_TRUE(frame.contains("explanations")) << frame.dump();
    ASSERT_EQ(frame["explanations"].size(), 1u) << frame.dump();
    const json& e = frame["explanations"][0];
    EXPECT_EQ(e["template_id"], "box");
    ASSERT_FALSE(e["rejected"].empty()) << frame.dump();
    for (const json& c : e["rejected"]) {
      EXPECT_TRUE(c["stage"] == "too_few_matches" || c["stage"] == "robust_fit" ||
                  c["stage"] == "outline_implausible" || c["stage"] == "verification" ||
                  c["stage"] == "duplicate")
          << c.dump();
      EXPECT_FALSE(c["reason"].get<std::string>().empty());
    }
  };
  r = Run({"identify", "--json", "--explain", "--annotate", dir_ + "/explained", empty_path});
  ASSERT_EQ(r.exit_code, 0) << r.err;
  std::vector<json> frames = JsonLines(r.out);
  ASSERT_EQ(frames.size(), 1u);
  expect_explained(frames[0]);
  EXPECT_FALSE(cv::imread(dir_ + "/explained/0-no-box.png").empty());
  r = RunCli({"identify", "--template", DataPath("box.png"), "--json", "--explain", empty_path});
  ASSERT_EQ(r.exit_code, 0) << r.err;
  frames = JsonLines(r.out);
  ASSERT_EQ(frames.size(), 1u);
  expect_explained(frames[0]);
  r = Run({"identify", "--json", empty_path});
  ASSERT_EQ(r.exit_code, 0) << r.err;
  frames = JsonLines(r.out);
  ASSERT_EQ(frames.size(), 1u);
  EXPECT_FALSE(frames[0].contains("explanations")) << r.out;
  r = Run({"identify", "--json", DataPath("box_in_scene.png")});
  ASSERT_EQ(r.exit_code, 0) << r.err;
  frames = JsonLines(r.out);
  ASSERT_EQ(frames[0]["detections"].size(), 1u) << r.out;
  EXPECT_GT(frames[0]["detections"][0]["visible_fraction"].get<double>(), 0.5) << r.out;
}

TEST_F(CliEndToEnd, PoseInEveryModeOnlyWithCameraAndSize) {
  const cv::Matx33d rotation = RotationXYZ(20.0, -12.0, 15.0);
  const cv::Vec3d t(30.0, -20.0, 420.0);
  const cv::Matx33d k(600.0, 0.0, 423.5, 0.0, 600.0, 399.5, 0.0, 0.0, 1.0);
  const Scene scene = MakeScene(PoseHomography(k, rotation, t, {324, 223}, {120.0, 80.0}));
  const std::string scene_path = dir_ + "/posed.png";
  WriteImage(scene_path, scene.image);
  const std::string camera = "600,600,423.5,399.5";
  CliResult r =
      Run({"template", "add", "box", DataPath("box.png"), "--size-mm", "120", "80"});
  ASSERT_EQ(r.exit_code, 0) << r.err;

  r = Run({"identify", "--json", "--camera", camera, "--annotate", dir_ + "/axes", scene_path});
  ASSERT_EQ(r.exit_code, 0) << r.err;
  std::vector<json> frames = JsonLines(r.out);
  ASSERT_EQ(frames.size(), 1u);
  ASSERT_EQ(frames[0]["detections"].size(), 1u) << r.out;
  ExpectPose(frames[0]["detections"][0], rotation, t);
  // --annotate draws the axes: pure red (x) and blue (z) strokes appear near the origin.
  const cv::Mat annotated = cv::imread(dir_ + "/axes/0-posed.png", cv::IMREAD_COLOR);
  ASSERT_FALSE(annotated.empty());
  cv::Mat red, blue;
  cv::inRange(annotated, cv::Scalar(0, 0, 200), cv::Scalar(60, 60, 255), red);
  cv::inRange(annotated, cv::Scalar(200, 40, 0), cv::Scalar(255, 120, 60), blue);
  EXPECT_GT(cv::countNonZero(red), 50);
  EXPECT_GT(cv::countNonZero(blue), 20);

  r = Run({"identify", "--json", scene_path});  // No camera: no pose.
  ASSERT_EQ(r.exit_code, 0) << r.err;
  frames = JsonLines(r.out);
  ASSERT_EQ(frames[0]["detections"].size(), 1u) << r.out;
  EXPECT_FALSE(frames[0]["detections"][0].contains("pose")) << r.out;

  r = Run({"batch", "--camera", camera, scene_path});
  ASSERT_EQ(r.exit_code, 0) << r.err;
  frames = JsonLines(r.out);
  ASSERT_EQ(frames.size(), 1u) << r.out;
  ASSERT_EQ(frames[0]["detections"].size(), 1u) << r.out;
  ExpectPose(frames[0]["detections"][0], rotation, t);

  const std::string video_path = dir_ + "/posed.avi";
  {
    cv::VideoWriter video(video_path, cv::VideoWriter::fourcc('M', 'J', 'P', 'G'), kVideoFps,
                          kSceneSize);
    ASSERT_TRUE(video.isOpened());
    for (int i = 0; i < 2; ++i) video.write(scene.image);
  }
  r = Run({"stream", "--json", "--fps", "0", "--camera", camera, video_path});
  ASSERT_EQ(r.exit_code, 0) << r.err;
  frames = JsonLines(r.out);
  ASSERT_EQ(frames.size(), 2u) << r.out;
  for (const json& frame : frames) {
    ASSERT_EQ(frame["detections"].size(), 1u) << frame.dump();
    ExpectPose(frame["detections"][0], rotation, t);
  }

  // Offline: the same with --size-mm; without it, no pose.
  r = RunCli({"identify", "--template", DataPath("box.png"), "--size-mm", "120", "80", "--camera",
              camera, "--json", scene_path});
  ASSERT_EQ(r.exit_code, 0) << r.err;
  frames = JsonLines(r.out);
  ASSERT_EQ(frames[0]["detections"].size(), 1u) << r.out;
  ExpectPose(frames[0]["detections"][0], rotation, t);
  r = RunCli({"identify", "--template", DataPath("box.png"), "--camera", camera, "--json",
              scene_path});
  ASSERT_EQ(r.exit_code, 0) << r.err;
  frames = JsonLines(r.out);
  ASSERT_EQ(frames[0]["detections"].size(), 1u) << r.out;
  EXPECT_FALSE(frames[0]["detections"][0].contains("pose")) << r.out;

  // A bad camera is a usage error (offline) or a clear error (server).
  r = RunCli({"identify", "--template", DataPath("box.png"), "--camera", "600,600,1", scene_path});
  EXPECT_EQ(r.exit_code, 2);
  EXPECT_TRUE(absl::StrContains(r.err, "--camera")) << r.err;
  r = Run({"identify", "--camera", "0,600,400,400", scene_path});
  EXPECT_EQ(r.exit_code, 2);
  EXPECT_TRUE(absl::StrContains(r.err, "focal")) << r.err;
}

// Issue 34: a frame of the T265's fisheye (rendered through the lens per pixel) is posed within
// 2 degrees and 2 % of the distance from a ROS camera_info file, offline, on the server, in a
// batch and in a stream, and the annotated outline follows the face's bent edges; an inline
// fisheye camera does the same, and a malformed file is a usage error naming its line.
TEST_F(CliEndToEnd, FisheyeFramePosedFromACameraInfoFile) {
  const bench::FisheyeCamera lens;
  const bench::ModuleGeometry module;
  const cv::Matx33d rotation = RotationXYZ(-15.0, 25.0, 30.0);
  const cv::Vec3d t(-450.0, 330.0, 700.0);  // 40 degrees off axis.
  cv::Mat frame;
  cv::resize(LoadPhoto("building.jpg"), frame, lens.frame);
  frame.convertTo(frame, CV_32F);
  bench::CompositeFaceThroughLens(LoadPhoto("box.png"), lens, module, rotation, t, &frame);
  frame.convertTo(frame, CV_8U);
  const std::string frame_path = dir_ + "/fisheye.png";
  WriteImage(frame_path, frame);
  const std::string camera_file = dir_ + "/t265.yaml";
  {
    std::ofstream yaml(camera_file);
    yaml << "image_width: 848\nimage_height: 800\ncamera_name: t265_fisheye1\n"
         << "camera_matrix:\n  rows: 3\n  cols: 3\n"
         << absl::StrFormat("  data: [%g, 0, %g, 0, %g, %g, 0, 0, 1]\n", lens.fx, lens.cx,
                            lens.fy, lens.cy)
         << "distortion_model: equidistant\ndistortion_coefficients:\n  rows: 1\n  cols: 4\n"
         << absl::StrFormat("  data: [%g, %g, %g, %g]\n", lens.k[0], lens.k[1], lens.k[2],
                            lens.k[3])
         << "rectification_matrix:\n  rows: 3\n  cols: 3\n  data: [1, 0, 0, 0, 1, 0, 0, 0, 1]\n";
  }
  const std::string size_w = absl::StrCat(module.width_mm), size_h = absl::StrCat(module.height_mm);
  const std::string inline_camera =
      absl::StrFormat("fisheye:%g,%g,%g,%g,%g,%g,%g,%g", lens.fx, lens.fy, lens.cx, lens.cy,
                      lens.k[0], lens.k[1], lens.k[2], lens.k[3]);
  const auto expect_posed = [&](const CliResult& r, size_t frames_expected) {
    ASSERT_EQ(r.exit_code, 0) << r.err;
    const std::vector<json> frames = JsonLines(r.out);
    ASSERT_EQ(frames.size(), frames_expected) << r.out;
    for (const json& f : frames) {
      ASSERT_EQ(f["detections"].size(), 1u) << r.out;
      ExpectPose(f["detections"][0], rotation, t, 2.0, 0.02);
    }
  };
  // Offline, from the file (with the annotated picture) and inline.
  expect_posed(RunCli({"identify", "--template", DataPath("box.png"), "--size-mm", size_w, size_h,
                       "--camera-file", camera_file, "--json", "--annotate", dir_ + "/bent",
                       frame_path}),
               1);
  expect_posed(RunCli({"identify", "--template", DataPath("box.png"), "--size-mm", size_w, size_h,
                       "--camera", inline_camera, "--json", frame_path}),
               1);
  const cv::Mat annotated = cv::imread(dir_ + "/bent/0-fisheye.png", cv::IMREAD_COLOR);
  ASSERT_FALSE(annotated.empty());
  cv::Mat original;
  cv::cvtColor(frame, original, cv::COLOR_GRAY2BGR);
  EXPECT_GT(DrawnShare(original, annotated,
                       bench::OutlineThroughLens(lens, module, rotation, t, 100)),
            kMinDrawnShare);
  // Against the server: identify, batch and stream.
  CliResult r = Run({"template", "add", "box", DataPath("box.png"), "--size-mm", size_w, size_h});
  ASSERT_EQ(r.exit_code, 0) << r.err;
  expect_posed(Run({"identify", "--json", "--camera-file", camera_file, frame_path}), 1);
  expect_posed(Run({"batch", "--camera-file", camera_file, frame_path}), 1);
  const std::string video_path = dir_ + "/fisheye.avi";
  {
    cv::VideoWriter video(video_path, cv::VideoWriter::fourcc('M', 'J', 'P', 'G'), kVideoFps,
                          lens.frame);
    ASSERT_TRUE(video.isOpened());
    for (int i = 0; i < 3; ++i) video.write(original);
  }
  expect_posed(Run({"stream", "--json", "--fps", "0", "--camera-file", camera_file, video_path}),
               3);
  // A malformed file names its line.
  const std::string bad_file = dir_ + "/bad.yaml";
  {
    std::ofstream yaml(bad_file);
    yaml << "image_width: 848\nimage_height: 800\ncamera_matrix:\n  data: [1, 0, 1, 0, 1, 1, 0, 0, "
            "1]\n"
         << "distortion_model: fishy\ndistortion_coefficients:\n  data: [0, 0, 0, 0]\n";
  }
  r = RunCli(
      {"identify", "--template", DataPath("box.png"), "--camera-file", bad_file, frame_path});
  EXPECT_EQ(r.exit_code, 2);
  EXPECT_TRUE(absl::StrContains(r.err, "line 5")) << r.err;
  EXPECT_TRUE(absl::StrContains(r.err, "fishy")) << r.err;
  r = Run({"identify", "--camera-file", dir_ + "/none.yaml", frame_path});
  EXPECT_EQ(r.exit_code, 2);
  EXPECT_TRUE(absl::StrContains(r.err, "none.yaml")) << r.err;
}

// load's summary through a real server: with tracking (deferred, load's default) the answers
// follow tracks; with --no-tracking every answered frame is identified whole and no detection
// is tracked.
TEST_F(CliEndToEnd, LoadWithoutTrackingIdentifiesEveryFrameWhole) {
  AddBox();
  const std::string frame = DataPath("box_in_scene.png");
  CliResult r = Run({"load", "--json", "--fps", "10", "--duration", "1.5", frame});
  ASSERT_EQ(r.exit_code, 0) << r.err;
  const json tracked = JsonLines(r.out).back();
  EXPECT_EQ(tracked["tracking"], true);
  EXPECT_GT(tracked["followed_frames"].get<int>(), 0) << r.out;
  EXPECT_GT(tracked["tracked_detections"].get<int>(), 0) << r.out;

  r = Run({"load", "--json", "--fps", "10", "--duration", "1.5", "--no-tracking", frame});
  ASSERT_EQ(r.exit_code, 0) << r.err;
  const json whole = JsonLines(r.out).back();
  EXPECT_EQ(whole["tracking"], false);
  ASSERT_GT(whole["identified"].get<int>(), 0) << r.out;
  EXPECT_EQ(whole["whole_frames"], whole["identified"]) << r.out;
  EXPECT_EQ(whole["followed_frames"], 0) << r.out;
  EXPECT_EQ(whole["tracked_detections"], 0) << r.out;
  EXPECT_GE(whole["detections"].get<int>(), whole["identified"].get<int>()) << r.out;
}

TEST_F(CliEndToEnd, ServerFromTheEnvironmentAndHealth) {
  ASSERT_NO_FATAL_FAILURE(AddBox());
  const std::string env = "IAMRI_SERVER=" + server_->address();
  CliResult r = RunCli({"health"}, {env});
  EXPECT_EQ(r.exit_code, 0) << r.err;
  EXPECT_TRUE(absl::StrContains(r.out, "SERVING")) << r.out;
  const std::string scene_path = dir_ + "/scene.png";
  WriteImage(scene_path, Scenes()[1].image);
  // No --template and no --server: IAMRI_SERVER sends identify to the server.
  r = RunCli({"identify", "--json", scene_path, dir_ + "/missing.png"}, {env});
  EXPECT_EQ(r.exit_code, 1) << r.err;  // The missing frame.
  std::vector<json> frames = JsonLines(r.out);
  ASSERT_EQ(frames.size(), 2u) << r.out;
  EXPECT_EQ(frames[0]["ok"], true);
  EXPECT_EQ(frames[0]["detections"].size(), 1u);
  EXPECT_EQ(frames[1]["ok"], false);
  EXPECT_TRUE(absl::StrContains(frames[1]["error"].get<std::string>(), "no such file")) << r.out;
}

TEST_F(CliEndToEnd, BatchInterruptedKeepsWhatWasWritten) {
  ASSERT_NO_FATAL_FAILURE(AddBox());
  constexpr int kFrames = 40;
  const std::string folder = dir_ + "/many";
  std::filesystem::create_directories(folder);
  const Scene scene = Scenes()[0];
  for (int i = 0; i < kFrames; ++i) {
    WriteImage(absl::StrCat(folder, "/frame-", 100 + i, ".png"), scene.image);
  }
  const std::string results = dir_ + "/partial.jsonl";
  const CliProcess batch =
      StartCli({"batch", "--jobs", "1", "--out", results, "--server", server_->address(), folder});
  ASSERT_GT(batch.pid, 0);
  // Ctrl-C once the first answer is written.
  constexpr std::chrono::milliseconds kPoll(20);
  auto nothing_written = [&] {
    std::error_code error;
    const std::uintmax_t size = std::filesystem::file_size(results, error);
    return error || size == 0;
  };
  while (nothing_written()) {
    int status = 0;
    ASSERT_NE(waitpid(batch.pid, &status, WNOHANG), batch.pid) << "batch ended before an answer";
    std::this_thread::sleep_for(kPoll);
  }
  kill(batch.pid, SIGINT);
  const CliResult r = WaitCli(batch);
  EXPECT_EQ(r.exit_code, 1) << r.err;
  EXPECT_TRUE(absl::StrContains(r.err, "interrupted")) << r.err;
  std::ifstream in(results);
  const std::string written((std::istreambuf_iterator<char>(in)), std::istreambuf_iterator<char>());
  const std::vector<json> answers = JsonLines(written);  // Every line is whole.
  EXPECT_GE(answers.size(), 1u);
  EXPECT_LT(answers.size(), static_cast<size_t>(kFrames));
  for (const json& a : answers) EXPECT_EQ(a["ok"], true) << a.dump();
}

// Probe: `iamri batch` hung when the call ended early (deadline, server restart) with at least
// --jobs frames unsent, and frames the server refused with RESOURCE_EXHAUSTED were reported as
// errors, never sent again.
TEST_F(CliEndToEnd, BatchEndsWithTheCallAndResendsRefusedFrames) {
  ASSERT_NO_FATAL_FAILURE(AddBox());
  constexpr int kFrames = 12;
  const std::string folder = dir_ + "/frames";
  std::filesystem::create_directories(folder);
  const Scene scene = Scenes()[1];
  for (int i = 0; i < kFrames; ++i) {
    WriteImage(absl::StrCat(folder, "/frame-", 100 + i, ".png"), scene.image);
  }
  CliResult r = Run({"batch", "--jobs", "2", "--deadline", "100ms", "--out",
                     dir_ + "/cut.jsonl", folder});
  EXPECT_EQ(r.exit_code, 1) << r.err;
  EXPECT_TRUE(absl::StrContains(r.err, "raise --deadline")) << r.err;

  // One worker and no queue: of the 4 frames the server takes from the batch at once, all but
  // one are refused, again and again; each is sent again until answered.
  absl::StatusOr<std::unique_ptr<ServerProcess>> busy = ServerProcess::Start(
      dir_ + "/busy", 0, {"--workers=1", "--queue-depth=0", "--batch-max-in-flight=4"});
  ASSERT_TRUE(busy.ok()) << busy.status();
  const CliResult added = RunCli(
      {"template", "add", "box", DataPath("box.png"), "--server", (*busy)->address()});
  ASSERT_EQ(added.exit_code, 0) << added.err;
  const std::string results = dir_ + "/all.jsonl";
  r = RunCli({"batch", "--jobs", "4", "--out", results, "--server", (*busy)->address(), folder});
  EXPECT_EQ(r.exit_code, 0) << r.err;
  std::ifstream in(results);
  const std::string written((std::istreambuf_iterator<char>(in)), std::istreambuf_iterator<char>());
  const std::vector<json> answers = JsonLines(written);
  EXPECT_EQ(answers.size(), static_cast<size_t>(kFrames));
  for (const json& a : answers) EXPECT_EQ(a["ok"], true) << a.dump();
}

// `identify --module`: the generated box module (bench/module_scene.h) from a module file, a
// frame of it at a known pose through a mounted camera; the module pose and guidance in the
// JSON against truth; a malformed module file refused with its line.
TEST(CliModules, ModuleFileOfflineWithPoseAndGuidance) {
  absl::StatusOr<bench::BoxModule> box =
      bench::MakeBoxModule(std::filesystem::path(DataPath("box.png")).parent_path().string(), 3);
  ASSERT_TRUE(box.ok()) << box.status();
  const std::string dir = MakeTempDir();
  std::string yaml = "id: crm-box\nname: generated box\nfaces:\n";
  for (size_t f = 0; f < box->module.faces.size(); ++f) {
    const ModuleFace& face = box->module.faces[f];
    const std::string image = absl::StrCat("faces/", face.id, ".png");
    std::filesystem::create_directories(dir + "/faces");
    ASSERT_TRUE(cv::imwrite(dir + "/" + image, box->images[f]));
    absl::StrAppendFormat(&yaml,
                          "  - id: %s\n    image: %s\n    size_mm: [%g, %g]\n    rotation: [%s]\n"
                          "    translation_mm: [%g, %g, %g]\n",
                          face.id, image, box->sizes[f].width_mm, box->sizes[f].height_mm,
                          absl::StrJoin(face.placement.rotation.val, ", "),
                          face.placement.translation_mm[0], face.placement.translation_mm[1],
                          face.placement.translation_mm[2]);
  }
  std::ofstream(dir + "/crm.yaml") << yaml;
  // Between the front and the left face, 1.3 m away, slightly above.
  const double a = 40.0 * CV_PI / 180.0, e = 10.0 * CV_PI / 180.0;
  const cv::Vec3d eye =
      1300.0 * cv::Vec3d(std::cos(e) * std::cos(a), std::cos(e) * std::sin(a), std::sin(e));
  const RigidTransform truth = bench::LookAt(eye, {0, 0, 0}, 0.0);
  const bench::CameraModel camera;
  std::vector<bench::FaceInView> seen;
  const cv::Mat frame = bench::RenderModule(*box, camera, truth, LoadPhoto("building.jpg"), &seen);
  const std::string frame_path = dir + "/frame.png";
  ASSERT_TRUE(cv::imwrite(frame_path, frame));
  const RigidTransform mount = bench::ForwardCameraMount(10.0, {100.0, 0.0, 300.0});
  std::vector<std::string> mount_values;
  for (double v : mount.rotation.val) mount_values.push_back(absl::StrCat(v));
  for (double v : mount.translation_mm.val) mount_values.push_back(absl::StrCat(v));
  const std::string intrinsics =
      absl::StrCat(camera.focal_px, ",", camera.focal_px, ",", (camera.frame.width - 1) / 2.0, ",",
                   (camera.frame.height - 1) / 2.0);
  CliResult r = RunCli({"identify", "--module", dir + "/crm.yaml", "--camera", intrinsics,
                        "--camera-mount", absl::StrJoin(mount_values, ","), "--json", frame_path});
  ASSERT_EQ(r.exit_code, 0) << r.err;
  const json line = json::parse(r.out);
  ASSERT_EQ(line["modules"].size(), 1u) << r.out;
  const json& m = line["modules"][0];
  EXPECT_EQ(m["module_id"], "crm-box");
  ASSERT_GE(m["faces"].size(), 1u);
  EXPECT_EQ(m["faces"].size(), m["face_detections"].size());
  cv::Matx33d rotation;
  cv::Vec3d translation;
  for (int i = 0; i < 9; ++i) rotation.val[i] = m["module_pose"]["rotation"][i];
  for (int i = 0; i < 3; ++i) translation[i] = m["module_pose"]["translation_mm"][i];
  const double cosine =
      std::clamp((cv::trace(rotation.t() * truth.rotation) - 1.0) / 2.0, -1.0, 1.0);
  EXPECT_LT(std::acos(cosine) * 180.0 / CV_PI, 1.0) << m.dump();
  EXPECT_LT(cv::norm(translation - truth.translation_mm) / cv::norm(truth.translation_mm), 0.01);
  // The guidance, from the true module pose in the observer frame.
  const cv::Vec3d t = mount.rotation * truth.translation_mm + mount.translation_mm;
  EXPECT_NEAR(m["guidance"]["distance_mm"].get<double>(), cv::norm(t), 0.005 * cv::norm(t));
  EXPECT_NEAR(m["guidance"]["bearing_deg"].get<double>(), std::atan2(t[1], t[0]) * 180.0 / CV_PI,
              0.3);
  EXPECT_NEAR(m["guidance"]["elevation_deg"].get<double>(),
              std::atan2(t[2], std::hypot(t[0], t[1])) * 180.0 / CV_PI, 0.3);
  EXPECT_TRUE(m.contains("observer_pose"));
  // The same mount from the camera file (iamri's camera_mount beside ROS camera_info's keys)
  // gives the same answer; a --camera-mount beside a file's mount wins over it, before or after.
  const auto camera_file = [&](const std::string& name, const std::string& mount_yaml) {
    const std::string path = dir + "/" + name;
    std::ofstream(path) << "image_width: 848\nimage_height: 800\ncamera_name: bench\n"
                        << "camera_matrix:\n  rows: 3\n  cols: 3\n"
                        << absl::StrFormat("  data: [%g, 0, %g, 0, %g, %g, 0, 0, 1]\n",
                                           camera.focal_px, (camera.frame.width - 1) / 2.0,
                                           camera.focal_px, (camera.frame.height - 1) / 2.0)
                        << "distortion_model: plumb_bob\ndistortion_coefficients:\n"
                        << "  rows: 1\n  cols: 5\n  data: [0, 0, 0, 0, 0]\n"
                        << mount_yaml;
    return path;
  };
  const std::string mounted = camera_file(
      "mounted.yaml",
      absl::StrCat("camera_mount:\n  rotation: [", absl::StrJoin(mount.rotation.val, ", "),
                   "]\n  translation_mm: [", absl::StrJoin(mount.translation_mm.val, ", "),
                   "]\n"));
  const CliResult from_file =
      RunCli({"identify", "--module", dir + "/crm.yaml", "--camera-file", mounted, "--json",
              frame_path});
  ASSERT_EQ(from_file.exit_code, 0) << from_file.err;
  const json f = json::parse(from_file.out)["modules"][0];
  EXPECT_EQ(f["guidance"], m["guidance"]) << from_file.out;
  EXPECT_EQ(f["observer_pose"], m["observer_pose"]) << from_file.out;
  const std::string level = camera_file(
      "level.yaml", "camera_mount:\n  rotation: [0, 0, 1, -1, 0, 0, 0, -1, 0]\n"
                    "  translation_mm: [0, 0, 0]\n");
  const CliResult level_file = RunCli(
      {"identify", "--module", dir + "/crm.yaml", "--camera-file", level, "--json", frame_path});
  ASSERT_EQ(level_file.exit_code, 0) << level_file.err;
  EXPECT_NE(json::parse(level_file.out)["modules"][0]["guidance"], m["guidance"]);
  for (const bool flag_first : {true, false}) {
    std::vector<std::string> args = {"identify", "--module", dir + "/crm.yaml"};
    const std::vector<std::string> file_args = {"--camera-file", level};
    const std::vector<std::string> flag_args = {"--camera-mount",
                                                absl::StrJoin(mount_values, ",")};
    for (const auto* part : flag_first ? std::vector{&flag_args, &file_args}
                                       : std::vector{&file_args, &flag_args}) {
      args.insert(args.end(), part->begin(), part->end());
    }
    args.insert(args.end(), {"--json", frame_path});
    const CliResult both = RunCli(args);
    ASSERT_EQ(both.exit_code, 0) << both.err;
    EXPECT_EQ(json::parse(both.out)["modules"][0]["guidance"], m["guidance"]) << flag_first;
  }
  // A camera file's malformed mount: refused, its line named.
  const std::string bad_mount = camera_file(
      "bad_mount.yaml", "camera_mount:\n  rotation: [1, 0, 0, 0, 1, 0, 0, 0]\n"
                        "  translation_mm: [0, 0, 0]\n");
  r = RunCli({"identify", "--module", dir + "/crm.yaml", "--camera-file", bad_mount, frame_path});
  EXPECT_EQ(r.exit_code, 2);
  EXPECT_TRUE(absl::StrContains(r.err, "line 14")) << r.err;
  EXPECT_TRUE(absl::StrContains(r.err, "camera_mount.rotation")) << r.err;
  // A malformed file: refused, its line named.
  std::ofstream(dir + "/bad.yaml") << "id: crm-box\nfaces:\n  - id: top\n    image: x.png\n"
                                      "    size_mm: [425]\n";
  r = RunCli({"identify", "--module", dir + "/bad.yaml", frame_path});
  EXPECT_EQ(r.exit_code, 1);
  EXPECT_TRUE(absl::StrContains(r.err, "bad.yaml:5: ")) << r.err;
  std::filesystem::remove_all(dir);
}

TEST(CliUsage, UsageErrorsExitTwo) {
  const std::vector<std::vector<std::string>> cases = {
      {},
      {"bogus"},
      {"template"},
      {"template", "frobnicate"},
      {"template", "add", "only-an-id"},
      {"template", "show"},
      {"template", "list", "extra"},
      {"template", "add", "id", "x.png", "--outline", "1,2,3"},
      {"identify", "frame.png"},  // Neither --template nor a server.
      {"identify", "--server", "localhost:1"},
      {"identify", "--template-id"},
      {"identify", "--template", "t.png", "--module", "m.yaml", "f.png"},  // Not both.
      {"identify", "--module", "m.yaml", "--camera-mount", "1,0,0,0,1,0,0,0,1,0,0,0", "f.png"},
      {"identify", "--module", "m.yaml", "--camera", "600,600,400,400", "--camera-mount",
       "1,0,0,0,1,0", "f.png"},
      {"identify", "--server", "localhost:1", "--max-instances", "0", "f.png"},
      {"identify", "--template", "t.png", "--max-instances", "0", "f.png"},
      {"identify", "--template", "t.png", "--module-id", "m", "f.png"},  // Server-only.
      {"identify", "--template", "t.png", "--size-mm", "10", "f.png"},   // Needs W and H.
      {"identify", "--template", "t.png", "--preset", "fastest", "f.png"},
      {"identify", "--server", "localhost:1", "--deadline", "soon", "f.png"},
      {"batch"},
      {"batch", "--jobs", "0", "folder"},
      {"stream"},
      {"stream", "a.avi", "b.avi"},
      {"load", "--fps", "0", "f.png"},
      {"load"},
      {"health", "extra"},
  };
  const std::vector<CliResult> results = RunAll(cases);
  for (size_t i = 0; i < cases.size(); ++i) {
    const std::vector<std::string>& args = cases[i];
    const CliResult& r = results[i];
    EXPECT_EQ(r.exit_code, 2) << absl::StrJoin(args, " ") << "\n" << r.err;
    EXPECT_TRUE(absl::StartsWith(r.err, "iamri: ")) << r.err;
    EXPECT_TRUE(absl::StrContains(r.err, "usage:")) << r.err;
  }
}

TEST(CliUsage, MissingFilesSayWhich) {
  CliResult r = RunCli({"template", "add", "box", "/no/such/box.png", "--server", "localhost:1"});
  EXPECT_EQ(r.exit_code, 1);
  ExpectOneCleanLine(r);
  EXPECT_TRUE(absl::StrContains(r.err, "no such file: /no/such/box.png")) << r.err;
  r = RunCli({"batch", "--server", "localhost:1", "/no/such/folder"});
  EXPECT_EQ(r.exit_code, 1);
  ExpectOneCleanLine(r);
  EXPECT_TRUE(absl::StrContains(r.err, "/no/such/folder")) << r.err;
}

// Nobody listens at the address: exit code 3 (kExitUnreachable), not 1 (a refused or failed call).
TEST(CliUnreachable, EveryCommandSaysWhereAndWhatToDo) {
  const std::string address = absl::StrCat("127.0.0.1:", PickFreePort());
  const std::string frame = DataPath("box_in_scene.png");
  std::vector<std::vector<std::string>> cases = {
      {"health"},
      {"template", "list"},
      {"template", "show", "box"},
      {"template", "add", "box", DataPath("box.png")},
      {"identify", "--server", address, frame},
      {"batch", frame},
      {"load", "--duration", "1", frame},
  };
  for (std::vector<std::string>& args : cases) {
    if (args.front() != "identify") {
      args.push_back("--server");
      args.push_back(address);
    }
  }
  const std::vector<CliResult> results = RunAll(cases);
  for (size_t i = 0; i < cases.size(); ++i) {
    const std::vector<std::string>& args = cases[i];
    const CliResult& r = results[i];
    EXPECT_EQ(r.exit_code, 3) << absl::StrJoin(args, " ") << "\n" << r.err;
    ExpectOneCleanLine(r);
    EXPECT_TRUE(
        absl::StrContains(r.err, "UNAVAILABLE: cannot reach the iamri server at " + address))
        << r.err;
    EXPECT_TRUE(absl::StrContains(r.err, "--server")) << r.err;
  }
}

}  // namespace
}  // namespace iamri::testing
