// The module file parser (client/module_file.h): a valid file becomes the module with its
// faces; a malformed one is refused with its line named.
#include "client/module_file.h"

#include <gtest/gtest.h>

#include <cmath>
#include <string>

#include "absl/strings/match.h"
#include "core/module.h"

namespace iamri::cli {
namespace {

constexpr char kCrm[] = R"(# A box module.
id: crm-07
name: CRM module 7
faces:
  - id: top
    image: faces/top.png
    size_mm: [425, 270]
    rotation: [1, 0, 0, 0, -1, 0, 0, 0, -1]
    translation_mm: [0, 0, 90]
  - id: front
    image: /abs/front.png
    size_mm: [425, 180]
    rotation: [1, 0, 0, 0, 0, -1, 0, 1, 0]
    translation_mm: [0, -135, 0]
)";

// `text` refused, with a message naming `line` of crm.yaml and containing `words`.
void ExpectRefused(const std::string& text, int line, const std::string& words) {
  const absl::StatusOr<ModuleFile> file = ParseModuleFile(text, "/data", "crm.yaml");
  ASSERT_FALSE(file.ok()) << text;
  EXPECT_EQ(file.status().code(), absl::StatusCode::kInvalidArgument);
  const std::string message(file.status().message());
  EXPECT_TRUE(absl::StartsWith(message, "crm.yaml:" + std::to_string(line) + ": ")) << message;
  EXPECT_TRUE(absl::StrContains(message, words)) << message;
}

// kCrm with `from` replaced by `to` (once).
std::string Edited(const std::string& from, const std::string& to) {
  std::string text = kCrm;
  const size_t at = text.find(from);
  EXPECT_NE(at, std::string::npos) << from;
  return text.replace(at, from.size(), to);
}

TEST(ModuleFileTest, ReadsTheModuleAndItsFaces) {
  const absl::StatusOr<ModuleFile> file = ParseModuleFile(kCrm, "/data/crm", "crm.yaml");
  ASSERT_TRUE(file.ok()) << file.status();
  EXPECT_EQ(file->module.id, "crm-07");
  EXPECT_EQ(file->module.display_name, "CRM module 7");
  EXPECT_EQ(file->module.version, 0);
  ASSERT_EQ(file->module.faces.size(), 2u);
  ASSERT_EQ(file->faces.size(), 2u);
  const ModuleFace& top = file->module.faces[0];
  EXPECT_EQ(top.id, "top");
  EXPECT_EQ(top.template_id, FaceTemplateId("crm-07", "top"));
  EXPECT_EQ(top.placement.rotation, cv::Matx33d(1, 0, 0, 0, -1, 0, 0, 0, -1));
  EXPECT_EQ(top.placement.translation_mm, cv::Vec3d(0, 0, 90));
  EXPECT_EQ(file->faces[0].image_path, "/data/crm/faces/top.png");  // Relative to the file.
  EXPECT_EQ(file->faces[1].image_path, "/abs/front.png");
  EXPECT_DOUBLE_EQ(file->faces[1].size.width_mm, 425.0);
  EXPECT_DOUBLE_EQ(file->faces[1].size.height_mm, 180.0);
  EXPECT_TRUE(ValidateModule(file->module).ok());
}

TEST(ModuleFileTest, NameDefaultsToTheIdAndRoundedRotationsAreMadeExact) {
  std::string text = Edited("name: CRM module 7\n", "");
  const std::string exact = "[1, 0, 0, 0, -1, 0, 0, 0, -1]";
  text.replace(text.find(exact), exact.size(), "[0.7071, -0.7071, 0, 0.7071, 0.7071, 0, 0, 0, 1]");
  const absl::StatusOr<ModuleFile> file = ParseModuleFile(text, ".", "crm.yaml");
  ASSERT_TRUE(file.ok()) << file.status();
  EXPECT_EQ(file->module.display_name, "crm-07");
  const cv::Matx33d r = file->module.faces[0].placement.rotation;
  EXPECT_LT(cv::norm(r.t() * r - cv::Matx33d::eye()), 1e-12);
  EXPECT_NEAR(r(0, 0), std::sqrt(0.5), 1e-4);
}

TEST(ModuleFileTest, MalformedFilesAreRefusedWithTheirLine) {
  // yaml-cpp names the line where the unclosed list shows: the next one.
  ExpectRefused(Edited("size_mm: [425, 270]", "size_mm: [425, 270"), 8, "not YAML");
  ExpectRefused(Edited("id: crm-07", "id: crm 07!"), 2, "bad template id");
  ExpectRefused(Edited("id: crm-07", "id: -crm"), 2, "module id");
  ExpectRefused(Edited("    image: faces/top.png\n", ""), 5, "lacks \"image\"");
  ExpectRefused(Edited("size_mm: [425, 270]", "size_mm: [425]"), 7, "2 numbers");
  ExpectRefused(Edited("size_mm: [425, 270]", "size_mm: [425, -1]"), 7, "physical size");
  ExpectRefused(Edited("size_mm: [425, 270]", "size_mm: [425, wide]"), 7, "2 numbers");
  ExpectRefused(Edited("[1, 0, 0, 0, -1, 0, 0, 0, -1]", "[1, 0, 0, 0, 1, 0, 0, 0, -1]"), 8,
                "not a rotation");
  ExpectRefused(Edited("[1, 0, 0, 0, -1, 0, 0, 0, -1]", "[1, 0, 0, 0, -1, 0, 0, 0]"), 8,
                "9 numbers");
  ExpectRefused(Edited("translation_mm: [0, 0, 90]", "translation_mm: [0, 0, .nan]"), 8,
                "translation");
  ExpectRefused(Edited("translation_mm: [0, -135, 0]", "translation: [0, -135, 0]"), 14,
                "unknown key \"translation\"");
  ExpectRefused(Edited("  - id: front", "  - id: top"), 10, "face id top given twice");
  ExpectRefused(Edited("  - id: front", "  - id: fr/ont"), 10, "face id");
  ExpectRefused("id: crm-07\nfaces: []\n", 2, "faces must be a list");
  ExpectRefused("id: crm-07\nname: x\n", 1, "lacks \"faces\"");
  ExpectRefused("- a\n- b\n", 1, "must be a map");
  ExpectRefused(Edited("name: CRM module 7\n", "name: CRM module 7\nname: again\n"), 4,
                "given twice");
  ExpectRefused(Edited("id: crm-07", "id: " + std::string(60, 'm')), 10, "too long");
}

TEST(ModuleFileTest, MissingFileAndImagesAreNamed) {
  const absl::StatusOr<ModuleFile> missing = ReadModuleFile("/nonexistent/crm.yaml");
  ASSERT_FALSE(missing.ok());
  EXPECT_TRUE(absl::StrContains(missing.status().message(), "/nonexistent/crm.yaml"));
  const absl::StatusOr<ModuleFile> file = ParseModuleFile(kCrm, "/nonexistent", "crm.yaml");
  ASSERT_TRUE(file.ok()) << file.status();
  const absl::StatusOr<std::vector<cv::Mat>> images = ReadFaceImages(*file);
  ASSERT_FALSE(images.ok());
  EXPECT_TRUE(absl::StrContains(images.status().message(), "face top"))
      << images.status().message();
  EXPECT_TRUE(absl::StrContains(images.status().message(), "/nonexistent/faces/top.png"));
}

}  // namespace
}  // namespace iamri::cli
