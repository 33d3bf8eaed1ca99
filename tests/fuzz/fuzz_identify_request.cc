// libFuzzer target: any bytes as a serialized IdentifyRequest, through what Identify does
// (proto conversion, IdentificationEngine::Run: template resolution, the decoder, extraction,
// matching, RANSAC, refinement, poses) against one registered template with a physical size, and
// the answer's conversion back to proto. An answer must name only that template, with finite
// numbers and a score in [0, 1]; a refusal must have an expected code and a message.
#include <cmath>
#include <cstddef>
#include <cstdint>
#include <memory>

#include "iamri/v1/identification_service.pb.h"
#include "server/api/proto_convert.h"
#include "server/identification/identification_engine.h"
#include "tests/fuzz/fuzz_support.h"

namespace {

using iamri::fuzz::Check;

constexpr char kTemplateId[] = "fuzz-1";

struct Setup {
  iamri::fuzz::Registry r;
  std::unique_ptr<iamri::server::IdentificationEngine> engine;
};

Setup* MakeSetup() {
  auto* setup = new Setup{iamri::fuzz::MakeRegistry(), nullptr};
  iamri::server::TemplateSpec spec;
  spec.id = kTemplateId;
  spec.image = iamri::fuzz::TexturedTemplate();
  spec.physical_size = iamri::PhysicalSize{40.0, 40.0};
  const absl::StatusOr<iamri::TemplateInfo> info = setup->r.registry->Register(spec);
  Check(info.ok(), "the fuzz template registers", info.status());
  setup->engine = std::make_unique<iamri::server::IdentificationEngine>(
      setup->r.identifier.get(), setup->r.registry.get(), iamri::fuzz::FuzzLimits());
  return setup;
}

void CheckResponse(const iamri::v1::IdentifyResponse& response) {
  for (const iamri::v1::Detection& d : response.detections()) {
    Check(d.template_id() == kTemplateId, "a detection names the registered template");
    Check(d.homography_size() == 9, "a homography has 9 numbers");
    for (double h : d.homography()) Check(std::isfinite(h), "the homography is finite");
    Check(std::isfinite(d.center().x()) && std::isfinite(d.center().y()), "the centre is finite");
    Check(d.score() >= 0.0 && d.score() <= 1.0, "the score is in [0, 1]");
    Check(d.inliers() <= d.matches(), "inliers are matches");
  }
}

}  // namespace

extern "C" int LLVMFuzzerTestOneInput(const uint8_t* data, size_t size) {
  static Setup* setup = MakeSetup();
  iamri::v1::IdentifyRequest request;
  if (!request.ParseFromArray(data, static_cast<int>(size))) return 0;
  const iamri::v1::IdentifyOptions& options = request.options();
  const absl::StatusOr<iamri::IdentifyOptions> look_for = iamri::server::ToIdentifyOptions(options);
  const absl::StatusOr<iamri::IdentifyResult> result =
      look_for.ok() ? setup->engine->Run(iamri::server::ToImageInput(request.frame()),
                                         iamri::server::ToTargets(options), *look_for,
                                         [] { return absl::OkStatus(); })
                    : absl::StatusOr<iamri::IdentifyResult>(look_for.status());
  if (!result.ok()) {
    iamri::fuzz::CheckExpectedError(result.status(), "Identify refuses with an expected code");
    return 0;
  }
  iamri::v1::IdentifyResponse response;
  iamri::server::ToProto(*result, &response);
  CheckResponse(response);
  return 0;
}
