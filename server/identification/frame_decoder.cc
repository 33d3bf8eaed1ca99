#include "server/identification/frame_decoder.h"

#include <opencv2/imgcodecs.hpp>
#include <utility>
#include <vector>

#include "absl/strings/str_format.h"
#include "core/status_macros.h"

namespace iamri::server {
namespace {

absl::Status CheckPixels(int64_t width, int64_t height, const DecodeLimits& limits) {
  if (width <= 0 || height <= 0) {
    return absl::InvalidArgumentError(
        absl::StrFormat("image is empty: %d x %d pixels", width, height));
  }
  // Either side alone above the limit settles it, and keeps the product from overflowing.
  if (width > limits.max_pixels || height > limits.max_pixels ||
      width * height > limits.max_pixels) {
    return absl::InvalidArgumentError(absl::StrFormat(
        "image of %d x %d pixels exceeds the limit of %d pixels (--max-frame-pixels)", width,
        height, limits.max_pixels));
  }
  return absl::OkStatus();
}

absl::Status CheckBytes(size_t size, const DecodeLimits& limits) {
  if (static_cast<int64_t>(size) > limits.max_bytes) {
    return absl::InvalidArgumentError(
        absl::StrFormat("image of %d bytes exceeds the limit of %d bytes (--max-frame-bytes)", size,
                        limits.max_bytes));
  }
  return absl::OkStatus();
}

absl::StatusOr<cv::Mat> DecodeEncoded(absl::string_view bytes, const DecodeLimits& limits) {
  if (bytes.empty()) return absl::InvalidArgumentError("encoded image is empty (0 bytes)");
  IAMRI_RETURN_IF_ERROR(CheckBytes(bytes.size(), limits));
  absl::StatusOr<ImageHeader> header = ReadImageHeader(bytes);
  if (!header.ok()) return header.status();
  IAMRI_RETURN_IF_ERROR(CheckPixels(header->width, header->height, limits));
  IAMRI_RETURN_IF_ERROR(CheckImageEnd(bytes, *header));
  if (header->block_pixels > limits.max_pixels) {
    return absl::InvalidArgumentError(absl::StrFormat(
        "the %s image's strips or tiles of %d pixels exceed the limit of %d pixels "
        "(--max-frame-pixels)",
        header->format, header->block_pixels, limits.max_pixels));
  }
  cv::Mat decoded;
  try {
    if (header->format == "JPEG" || header->format == "PNG") {
      absl::StatusOr<cv::Mat> own =
          header->format == "JPEG" ? DecodeJpegGray(bytes) : DecodePngGray(bytes);
      if (!own.ok()) return own.status();
      decoded = *std::move(own);
    } else {
      const cv::Mat buffer(1, static_cast<int>(bytes.size()), CV_8UC1,
                           const_cast<char*>(bytes.data()));
      // EXIF orientation is ignored (as the JPEG decoder does): pixels in stored order.
      decoded = cv::imdecode(buffer, cv::IMREAD_GRAYSCALE | cv::IMREAD_IGNORE_ORIENTATION);
    }
  } catch (const cv::Exception& e) {
    return absl::InvalidArgumentError(
        absl::StrFormat("could not decode the %s image: %s", header->format, e.what()));
  }
  if (decoded.empty()) {
    return absl::InvalidArgumentError(
        absl::StrFormat("could not decode the %s image (%d x %d in its header): truncated or "
                        "corrupt data",
                        header->format, header->width, header->height));
  }
  if (decoded.cols != header->width || decoded.rows != header->height) {
    return absl::InvalidArgumentError(
        absl::StrFormat("the %s image decoded to %d x %d pixels but its header says %d x %d",
                        header->format, decoded.cols, decoded.rows, header->width, header->height));
  }
  return decoded;
}

absl::StatusOr<cv::Mat> DecodeRaw(const RawImageView& raw, const DecodeLimits& limits) {
  const int channels = raw.channels;
  if (channels != 1 && channels != 3) {
    return absl::InvalidArgumentError("raw image has no pixel format; use GRAY8 or BGR8");
  }
  IAMRI_RETURN_IF_ERROR(CheckPixels(raw.width, raw.height, limits));
  IAMRI_RETURN_IF_ERROR(CheckBytes(raw.data.size(), limits));
  const int64_t row_bytes = int64_t{raw.width} * channels;
  const int64_t stride = raw.stride == 0 ? row_bytes : raw.stride;
  if (stride < row_bytes) {
    return absl::InvalidArgumentError(absl::StrFormat(
        "raw stride %d is below width * bytes per pixel = %d", raw.stride, row_bytes));
  }
  const int64_t full = stride * raw.height;
  const int64_t minimal = stride * (raw.height - 1) + row_bytes;
  const int64_t size = static_cast<int64_t>(raw.data.size());
  if (size != full && size != minimal) {
    return absl::InvalidArgumentError(
        absl::StrFormat("raw image of %d x %d, %d channel(s), stride %d needs %d bytes, got %d",
                        raw.width, raw.height, channels, stride, full, size));
  }
  return cv::Mat(raw.height, raw.width, CV_8UC(channels), const_cast<char*>(raw.data.data()),
                 static_cast<size_t>(stride));
}

}  // namespace

absl::Status DecodeLimits::Validate() const {
  if (max_bytes <= 0) {
    return absl::InvalidArgumentError(
        absl::StrFormat("max frame bytes must be > 0, got %d", max_bytes));
  }
  if (max_pixels <= 0) {
    return absl::InvalidArgumentError(
        absl::StrFormat("max frame pixels must be > 0, got %d", max_pixels));
  }
  return absl::OkStatus();
}

absl::StatusOr<cv::Mat> DecodeImage(const ImageInput& input, const DecodeLimits& limits) {
  if (const auto* encoded = std::get_if<EncodedImageView>(&input)) {
    return DecodeEncoded(encoded->bytes, limits);
  }
  if (const auto* raw = std::get_if<RawImageView>(&input)) return DecodeRaw(*raw, limits);
  return absl::InvalidArgumentError("no image: set either encoded bytes or raw pixels");
}

}  // namespace iamri::server
