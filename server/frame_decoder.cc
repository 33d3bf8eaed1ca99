#include "server/frame_decoder.h"

#include <cctype>
#include <cstdlib>
#include <opencv2/imgcodecs.hpp>
#include <vector>

#include "absl/strings/match.h"
#include "absl/strings/str_format.h"
#include "core/status_macros.h"

namespace iamri::server {
namespace {

// Sizes of the fixed header fields read below, bytes.
constexpr size_t kPngHeaderBytes = 24;       // Signature, IHDR length and type, width, height.
constexpr size_t kBmpHeaderBytes = 26;       // File header (14) and the DIB fields up to height.
constexpr uint32_t kBmpCoreHeaderSize = 12;  // OS/2 BITMAPCOREHEADER: 16-bit sizes.
constexpr size_t kWebpMinBytes = 30;
constexpr size_t kTiffHeaderBytes = 8;
constexpr size_t kTiffEntryBytes = 12;
constexpr uint16_t kTiffImageWidth = 256;
constexpr uint16_t kTiffImageLength = 257;
constexpr uint16_t kTiffShort = 3;
constexpr uint16_t kTiffLong = 4;

uint8_t Byte(absl::string_view b, size_t i) { return static_cast<uint8_t>(b[i]); }
uint32_t Be16(absl::string_view b, size_t i) { return (Byte(b, i) << 8) | Byte(b, i + 1); }
uint32_t Be32(absl::string_view b, size_t i) { return (Be16(b, i) << 16) | Be16(b, i + 2); }
uint32_t Le16(absl::string_view b, size_t i) { return Byte(b, i) | (Byte(b, i + 1) << 8); }
uint32_t Le24(absl::string_view b, size_t i) { return Le16(b, i) | (Byte(b, i + 2) << 16); }
uint32_t Le32(absl::string_view b, size_t i) { return Le16(b, i) | (Le16(b, i + 2) << 16); }

absl::Status Truncated(absl::string_view format) {
  return absl::InvalidArgumentError(
      absl::StrFormat("the %s image header is truncated or corrupt", format));
}

absl::StatusOr<ImageHeader> PngHeader(absl::string_view b) {
  if (b.size() < kPngHeaderBytes || b.substr(12, 4) != "IHDR") return Truncated("PNG");
  return ImageHeader{Be32(b, 16), Be32(b, 20), "PNG"};
}

// Walks the JPEG markers up to the first start-of-frame segment.
absl::StatusOr<ImageHeader> JpegHeader(absl::string_view b) {
  size_t i = 2;
  while (i + 4 <= b.size()) {
    if (Byte(b, i) != 0xFF) return Truncated("JPEG");
    const uint8_t marker = Byte(b, i + 1);
    if (marker == 0xFF) {  // Fill byte.
      ++i;
      continue;
    }
    if (marker == 0x01 || (marker >= 0xD0 && marker <= 0xD7)) {  // No length field.
      i += 2;
      continue;
    }
    const uint32_t length = Be16(b, i + 2);
    const bool start_of_frame =
        marker >= 0xC0 && marker <= 0xCF && marker != 0xC4 && marker != 0xC8 && marker != 0xCC;
    if (start_of_frame) {
      if (i + 9 > b.size()) return Truncated("JPEG");
      return ImageHeader{Be16(b, i + 7), Be16(b, i + 5), "JPEG"};
    }
    if (marker == 0xDA || length < 2) return Truncated("JPEG");  // Scan data before a frame.
    i += 2 + length;
  }
  return Truncated("JPEG");
}

absl::StatusOr<ImageHeader> BmpHeader(absl::string_view b) {
  if (b.size() < kBmpHeaderBytes) return Truncated("BMP");
  if (Le32(b, 14) == kBmpCoreHeaderSize) return ImageHeader{Le16(b, 18), Le16(b, 20), "BMP"};
  const int32_t width = static_cast<int32_t>(Le32(b, 18));
  const int32_t height = static_cast<int32_t>(Le32(b, 22));  // Negative: top-down rows.
  return ImageHeader{std::abs(static_cast<int64_t>(width)), std::abs(static_cast<int64_t>(height)),
                     "BMP"};
}

// P1-P6: magic, then width and height as decimal tokens, '#' comments allowed between.
absl::StatusOr<ImageHeader> PnmHeader(absl::string_view b) {
  size_t i = 2;
  int64_t values[2] = {0, 0};
  for (int64_t& value : values) {
    for (;;) {
      while (i < b.size() && std::isspace(Byte(b, i))) ++i;
      if (i < b.size() && b[i] == '#') {
        while (i < b.size() && b[i] != '\n') ++i;
        continue;
      }
      break;
    }
    if (i >= b.size() || !std::isdigit(Byte(b, i))) return Truncated("PNM");
    constexpr int64_t kMaxValue = int64_t{1} << 40;  // Far beyond any limit; stops overflow.
    while (i < b.size() && std::isdigit(Byte(b, i))) {
      value = value * 10 + (b[i] - '0');
      if (value > kMaxValue) return Truncated("PNM");
      ++i;
    }
  }
  return ImageHeader{values[0], values[1], "PNM"};
}

absl::StatusOr<ImageHeader> WebpHeader(absl::string_view b) {
  if (b.size() < kWebpMinBytes) return Truncated("WebP");
  const absl::string_view chunk = b.substr(12, 4);
  if (chunk == "VP8X") return ImageHeader{Le24(b, 24) + 1, Le24(b, 27) + 1, "WebP"};
  if (chunk == "VP8L") {
    if (Byte(b, 20) != 0x2F) return Truncated("WebP");
    const uint32_t bits = Le32(b, 21);
    return ImageHeader{(bits & 0x3FFF) + 1, ((bits >> 14) & 0x3FFF) + 1, "WebP"};
  }
  if (chunk == "VP8 ") {
    if (Byte(b, 23) != 0x9D || Byte(b, 24) != 0x01 || Byte(b, 25) != 0x2A) {
      return Truncated("WebP");
    }
    return ImageHeader{Le16(b, 26) & 0x3FFF, Le16(b, 28) & 0x3FFF, "WebP"};
  }
  return Truncated("WebP");
}

absl::StatusOr<ImageHeader> TiffHeader(absl::string_view b) {
  if (b.size() < kTiffHeaderBytes) return Truncated("TIFF");
  const bool little = b[0] == 'I';
  auto u16 = [&](size_t i) { return little ? Le16(b, i) : Be16(b, i); };
  auto u32 = [&](size_t i) { return little ? Le32(b, i) : Be32(b, i); };
  const size_t ifd = u32(4);
  if (ifd + 2 > b.size()) return Truncated("TIFF");
  const size_t entries = u16(ifd);
  if (ifd + 2 + entries * kTiffEntryBytes > b.size()) return Truncated("TIFF");
  ImageHeader header{0, 0, "TIFF"};
  for (size_t e = 0; e < entries; ++e) {
    const size_t at = ifd + 2 + e * kTiffEntryBytes;
    const uint16_t tag = u16(at);
    const uint16_t type = u16(at + 2);
    if (tag != kTiffImageWidth && tag != kTiffImageLength) continue;
    int64_t value = 0;
    if (type == kTiffShort) {
      value = u16(at + 8);
    } else if (type == kTiffLong) {
      value = u32(at + 8);
    } else {
      return Truncated("TIFF");
    }
    (tag == kTiffImageWidth ? header.width : header.height) = value;
  }
  if (header.width == 0 || header.height == 0) return Truncated("TIFF");
  return header;
}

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
  cv::Mat decoded;
  try {
    const cv::Mat buffer(1, static_cast<int>(bytes.size()), CV_8UC1,
                         const_cast<char*>(bytes.data()));
    decoded = cv::imdecode(buffer, cv::IMREAD_GRAYSCALE);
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

absl::StatusOr<ImageHeader> ReadImageHeader(absl::string_view b) {
  if (absl::StartsWith(b, "\x89PNG\r\n\x1a\n")) return PngHeader(b);
  if (absl::StartsWith(b, "\xFF\xD8")) return JpegHeader(b);
  if (absl::StartsWith(b, "BM")) return BmpHeader(b);
  if (b.size() >= 2 && b[0] == 'P' && b[1] >= '1' && b[1] <= '6') return PnmHeader(b);
  if (absl::StartsWith(b, "RIFF") && b.size() >= 12 && b.substr(8, 4) == "WEBP") {
    return WebpHeader(b);
  }
  if (absl::StartsWith(b, absl::string_view("II*\0", 4)) ||
      absl::StartsWith(b, absl::string_view("MM\0*", 4))) {
    return TiffHeader(b);
  }
  return absl::InvalidArgumentError(absl::StrFormat(
      "unrecognised image format (%d bytes); send PNG, JPEG, BMP, PNM, WebP or TIFF, or raw "
      "GRAY8 / BGR8 pixels",
      b.size()));
}

absl::StatusOr<cv::Mat> DecodeImage(const ImageInput& input, const DecodeLimits& limits) {
  if (const auto* encoded = std::get_if<EncodedImageView>(&input)) {
    return DecodeEncoded(encoded->bytes, limits);
  }
  if (const auto* raw = std::get_if<RawImageView>(&input)) return DecodeRaw(*raw, limits);
  return absl::InvalidArgumentError("no image: set either encoded bytes or raw pixels");
}

}  // namespace iamri::server
