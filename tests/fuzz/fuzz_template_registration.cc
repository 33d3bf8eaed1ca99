// libFuzzer target: any bytes as a serialized RegisterTemplateRequest, through what
// RegisterTemplate does (proto conversion, the decoder, TemplateRegistry::Register with its
// validators, the template preparation and a real SQLite store). A registration that succeeds
// must read back as sent, be safe to retry and delete cleanly; a refusal must leave the registry
// empty and name its reason.
#include <cstddef>
#include <cstdint>

#include "iamri/v1/template_service.pb.h"
#include "server/api/proto_convert.h"
#include "tests/fuzz/fuzz_support.h"

namespace {

using iamri::fuzz::Check;

void CheckHeldAsRegistered(iamri::fuzz::Registry& r, const iamri::server::TemplateSpec& spec,
                           const iamri::TemplateInfo& info) {
  Check(info.id == spec.id && info.display_name == spec.display_name && info.version >= 1,
        "Register answers the template sent");
  const absl::StatusOr<iamri::TemplateInfo> held = r.registry->Get(spec.id);
  Check(held.ok() && held->version == info.version && held->display_name == spec.display_name,
        "Get answers the template registered", held.status());
  const absl::StatusOr<iamri::server::StoredTemplate> stored = r.store->Get(spec.id);
  Check(stored.ok() && stored->display_name == spec.display_name &&
            stored->outline == spec.outline,
        "the store holds the template registered", stored.status());
  iamri::v1::TemplateInfo proto;
  iamri::server::ToProto(info, &proto);
  Check(proto.id() == spec.id, "ToProto keeps the id");
}

}  // namespace

extern "C" int LLVMFuzzerTestOneInput(const uint8_t* data, size_t size) {
  static iamri::fuzz::Registry r = iamri::fuzz::MakeRegistry();
  static const iamri::server::DecodeLimits limits = iamri::fuzz::FuzzLimits();
  iamri::v1::RegisterTemplateRequest request;
  if (!request.ParseFromArray(data, static_cast<int>(size))) return 0;
  iamri::server::TemplateSpec spec = iamri::server::ToTemplateSpec(request);
  absl::StatusOr<cv::Mat> image =
      iamri::server::DecodeImage(iamri::server::ToImageInput(request.image()), limits);
  if (!image.ok()) return 0;  // The decoder has a target of its own.
  spec.image = *std::move(image);

  const absl::StatusOr<iamri::TemplateInfo> info = r.registry->Register(spec);
  if (!info.ok()) {
    iamri::fuzz::CheckExpectedError(info.status(), "Register refuses with an expected code");
    Check(r.registry->size() == 0, "a refused registration stores nothing", info.status());
    return 0;
  }
  CheckHeldAsRegistered(r, spec, *info);
  spec.overwrite = false;
  const absl::StatusOr<iamri::TemplateInfo> again = r.registry->Register(spec);
  Check(again.ok() && again->version == info->version,
        "the same registration again is OK with the version held", again.status());
  const absl::Status deleted = r.registry->Delete(spec.id);
  Check(deleted.ok() && r.registry->size() == 0, "Delete removes the template", deleted);
  return 0;
}
