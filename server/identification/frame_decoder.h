// Turns a submitted image (encoded bytes or raw pixels) into a cv::Mat, within limits: the byte
// size, and the pixel count read from the format's header *before* any pixel is decoded, so
// that a small file claiming a huge image (a decompression bomb) is refused cheaply. EXIF
// orientation is ignored for every format: frames and templates are used in the pixel order
// the file stores (features are rotation invariant; outlines are in stored-pixel coordinates);
// the command line reads files by the same rule (client/cli_common.h, DecodeImageBytes).
//
// Thread-safety: stateless; all functions may be called from any thread.
#ifndef IAMRI_SERVER_FRAME_DECODER_H_
#define IAMRI_SERVER_FRAME_DECODER_H_

#include <cstdint>
#include <opencv2/core.hpp>
#include <string>
#include <variant>

#include "absl/status/status.h"
#include "absl/status/statusor.h"
#include "absl/strings/string_view.h"
#include "server/identification/image_formats.h"

namespace iamri::server {

// Uncompressed pixels; `data` is borrowed and must outlive the decoded Mat.
struct RawImageView {
  int width = 0;   // Pixels.
  int height = 0;  // Pixels.
  int stride = 0;  // Bytes per row; 0 means width * bytes per pixel.
  int channels = 0;  // 1 (gray) or 3 (BGR), the request's pixel format; 0 when it named none.
  absl::string_view data;
};

// Encoded file bytes (PNG, JPEG, BMP, PNM, WebP, TIFF); borrowed.
struct EncodedImageView {
  absl::string_view bytes;
};

// No image was set in the request.
struct NoImage {};

using ImageInput = std::variant<NoImage, EncodedImageView, RawImageView>;

struct DecodeLimits {
  // Largest encoded file or raw pixel buffer, bytes (16 MiB).
  int64_t max_bytes = int64_t{16} << 20;
  // Largest width * height, pixels: a 3840 x 2160 (4K UHD) camera frame; the robot's
  // cameras give 0.7-2 MP.
  int64_t max_pixels = int64_t{3840} * 2160;

  absl::Status Validate() const;
};

// Decodes `input` into an 8-bit gray (encoded input, raw GRAY8) or BGR (raw BGR8) image.
// A raw image is wrapped without a copy: the result borrows `data`. Errors (all
// InvalidArgument, naming the problem and the limit): no image, empty or undecodable bytes,
// header pixel count above the limit, bad raw geometry or a buffer size that does not match it.
// OpenCV exceptions are caught and reported as InvalidArgument.
absl::StatusOr<cv::Mat> DecodeImage(const ImageInput& input, const DecodeLimits& limits);

}  // namespace iamri::server

#endif  // IAMRI_SERVER_FRAME_DECODER_H_
