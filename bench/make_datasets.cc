// Writes the generated Light, Scale and Blur datasets and the envelope sets env_*
// (bench/synthetic.h) into --out_dir.
//
//   iamri_make_datasets --data_dir=.cache/opencv-doc/data --out_dir=.cache/datasets [--sets=...]
#include <iostream>
#include <string>
#include <vector>

#include "absl/flags/flag.h"
#include "absl/flags/parse.h"
#include "absl/status/status.h"
#include "absl/strings/str_cat.h"
#include "absl/strings/str_split.h"
#include "bench/synthetic.h"

ABSL_FLAG(std::string, data_dir, IAMRI_DATA_DIR, "Folder of the opencv-doc photographs");
ABSL_FLAG(std::string, out_dir, ".cache/datasets", "Folder the sets are written to");
ABSL_FLAG(int, positives, iamri::bench::DatasetOptions().positives,
          "Frames with a template per Light / Scale / Blur set");
ABSL_FLAG(int, negatives, iamri::bench::DatasetOptions().negatives,
          "Frames without a template per Light / Scale / Blur set");
ABSL_FLAG(std::string, sets,
          "light,scale,blur,env_near,env_far,env_tilt,env_blur,env_light,env_multi,env_mixed,"
          "env_none,env_fisheye,env_occluded,env_edge,env_steep,env_plain",
          "Comma-separated sets to write");
ABSL_FLAG(uint64_t, envelope_seed, iamri::bench::EnvelopeOptions().base_seed,
          "Base seed of the envelope sets (env_*): another seed gives other frames made the "
          "same way, e.g. a held-out set to check a change tuned on the default one");

namespace iamri::bench {
namespace {

absl::Status WriteGenerated(Condition condition, const std::string& data_dir,
                            const std::string& folder) {
  DatasetOptions options;
  options.positives = absl::GetFlag(FLAGS_positives);
  options.negatives = absl::GetFlag(FLAGS_negatives);
  absl::StatusOr<std::vector<NamedImage>> templates = LoadTemplates(data_dir, options);
  if (!templates.ok()) return templates.status();
  absl::StatusOr<std::vector<NamedImage>> backgrounds = LoadBackgrounds(data_dir, options);
  if (!backgrounds.ok()) return backgrounds.status();
  if (absl::Status s = WriteDataset(condition, folder, *templates, *backgrounds, options);
      !s.ok()) {
    return s;
  }
  std::cout << "make_datasets: " << ConditionName(condition) << ": " << options.positives << " + "
            << options.negatives << " frames in " << folder << "\n";
  return absl::OkStatus();
}

absl::Status WriteEnvelope(EnvelopeCase envelope_case, const std::string& data_dir,
                           const std::string& folder) {
  EnvelopeOptions options;
  options.base_seed = absl::GetFlag(FLAGS_envelope_seed);
  absl::StatusOr<std::vector<ModuleTexture>> textures =
      LoadEnvelopeFaces(envelope_case, data_dir, options);
  if (!textures.ok()) return textures.status();
  absl::StatusOr<std::vector<NamedImage>> backgrounds = LoadEnvelopeBackgrounds(data_dir, options);
  if (!backgrounds.ok()) return backgrounds.status();
  if (absl::Status s =
          WriteEnvelopeDataset(envelope_case, folder, *textures, *backgrounds, options);
      !s.ok()) {
    return s;
  }
  std::cout << "make_datasets: " << EnvelopeCaseName(envelope_case) << ": "
            << EnvelopeFrameCount(envelope_case, options) << " frames in " << folder << "\n";
  return absl::OkStatus();
}

absl::Status WriteSet(const std::string& set, const std::string& data_dir,
                      const std::string& out_dir) {
  const std::string folder = out_dir + "/" + set;
  for (Condition condition : {Condition::kLight, Condition::kScale, Condition::kBlur}) {
    if (set == ConditionName(condition)) return WriteGenerated(condition, data_dir, folder);
  }
  absl::StatusOr<EnvelopeCase> envelope_case = ParseEnvelopeCase(set);
  if (!envelope_case.ok()) return absl::InvalidArgumentError(absl::StrCat("unknown set ", set));
  return WriteEnvelope(*envelope_case, data_dir, folder);
}

}  // namespace
}  // namespace iamri::bench

int main(int argc, char** argv) {
  absl::ParseCommandLine(argc, argv);
  const std::vector<std::string> sets =
      absl::StrSplit(absl::GetFlag(FLAGS_sets), ',', absl::SkipEmpty());
  for (const std::string& set : sets) {
    if (absl::Status status = iamri::bench::WriteSet(set, absl::GetFlag(FLAGS_data_dir),
                                                     absl::GetFlag(FLAGS_out_dir));
        !status.ok()) {
      std::cerr << "make_datasets: " << status << "\n";
      return 1;
    }
  }
  return 0;
}
