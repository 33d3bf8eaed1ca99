// libFuzzer target: any bytes as an encoded frame (PNG, JPEG, BMP, PNM, WebP, TIFF or none)
// through the server's decoder. A decoded image must be 8-bit gray, within the limits and of the
// size its header gave; a refusal must be InvalidArgument with a message.
#include <cstddef>
#include <cstdint>

#include "server/identification/frame_decoder.h"
#include "server/identification/image_formats.h"
#include "tests/fuzz/fuzz_support.h"

extern "C" int LLVMFuzzerTestOneInput(const uint8_t* data, size_t size) {
  using iamri::fuzz::Check;
  static const iamri::server::DecodeLimits limits = iamri::fuzz::FuzzLimits();
  const absl::string_view bytes(reinterpret_cast<const char*>(data), size);
  const absl::StatusOr<cv::Mat> image =
      iamri::server::DecodeImage(iamri::server::EncodedImageView{bytes}, limits);
  if (!image.ok()) {
    Check(image.status().code() == absl::StatusCode::kInvalidArgument &&
              !image.status().message().empty(),
          "DecodeImage refuses with InvalidArgument and a message", image.status());
    return 0;
  }
  Check(!image->empty() && image->type() == CV_8UC1, "a decoded frame is 8-bit gray");
  Check(static_cast<int64_t>(image->total()) <= limits.max_pixels, "within the pixel limit");
  const absl::StatusOr<iamri::server::ImageHeader> header = iamri::server::ReadImageHeader(bytes);
  Check(header.ok() && header->width == image->cols && header->height == image->rows,
        "the decoded size is the header's", header.status());
  return 0;
}
