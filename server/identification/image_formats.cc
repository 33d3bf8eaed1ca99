#include "server/identification/image_formats.h"

// clang-format off
#include <cstdio>  // jpeglib.h needs FILE and size_t declared first.
#include <jpeglib.h>
// clang-format on
#include <png.h>
#include <tiffio.h>
#include <webp/decode.h>

#include <algorithm>
#include <cctype>
#include <csetjmp>
#include <cstdarg>
#include <cstdlib>
#include <cstring>

#include "absl/strings/match.h"
#include "absl/strings/str_format.h"

namespace iamri::server {
namespace {

// Sizes of the fixed BMP header fields read below, bytes.
constexpr size_t kBmpHeaderBytes = 26;       // File header (14) and the DIB fields up to height.
constexpr uint32_t kBmpCoreHeaderSize = 12;  // OS/2 BITMAPCOREHEADER: 16-bit sizes.
// Longest library message kept, bytes.
constexpr size_t kMessageBytes = 200;
// A progressive JPEG may hold this many scans at most; each scan is a pass over the whole image,
// so a file of thousands of tiny scans would cost seconds of CPU (libjpeg-turbo's advice).
constexpr int kMaxJpegScans = 100;
// Largest single allocation libtiff may make while reading a TIFF directory, bytes.
constexpr tmsize_t kMaxTiffDirectoryAlloc = tmsize_t{16} << 20;

uint8_t Byte(absl::string_view b, size_t i) { return static_cast<uint8_t>(b[i]); }
uint32_t Le16(absl::string_view b, size_t i) { return Byte(b, i) | (Byte(b, i + 1) << 8); }
uint32_t Le32(absl::string_view b, size_t i) { return Le16(b, i) | (Le16(b, i + 2) << 16); }

absl::Status Corrupt(absl::string_view format, absl::string_view why) {
  return absl::InvalidArgumentError(absl::StrFormat(
      "the %s image header is truncated or corrupt%s%s", format, why.empty() ? "" : ": ", why));
}

// ---- PNG (libpng) ----

struct PngSource {
  const unsigned char* data;
  size_t size;
  size_t at;
};

void PngRead(png_structp png, png_bytep out, size_t n) {
  auto* source = static_cast<PngSource*>(png_get_io_ptr(png));
  if (n > source->size - source->at) png_error(png, "the file ends early");
  std::memcpy(out, source->data + source->at, n);
  source->at += n;
}

void PngError(png_structp png, png_const_charp message) {
  std::snprintf(static_cast<char*>(png_get_error_ptr(png)), kMessageBytes, "%s", message);
  png_longjmp(png, 1);
}

void PngWarning(png_structp, png_const_charp) {}

// Reads the header, and when `out` is set decodes the image to 8-bit gray into `out` (16-bit
// samples cut to 8, a palette expanded, alpha dropped, colour weighted 0.299 R + 0.587 G +
// 0.114 B: what OpenCV's gray decoding asks of libpng). libpng's errors longjmp back here:
// only trivially destructible locals.
bool RunPng(absl::string_view b, uint32_t* width, uint32_t* height, cv::Mat* out,
            char* message) {
  png_structp png = png_create_read_struct(PNG_LIBPNG_VER_STRING, message, PngError, PngWarning);
  if (png == nullptr) return false;
  png_infop info = png_create_info_struct(png);
  if (info == nullptr) {
    png_destroy_read_struct(&png, nullptr, nullptr);
    return false;
  }
  PngSource source{reinterpret_cast<const unsigned char*>(b.data()), b.size(), 0};
  if (setjmp(png_jmpbuf(png))) {
    png_destroy_read_struct(&png, &info, nullptr);
    return false;
  }
  png_set_read_fn(png, &source, PngRead);
  png_read_info(png, info);  // Every chunk before the first IDAT; no pixel.
  *width = png_get_image_width(png, info);
  *height = png_get_image_height(png, info);
  if (out != nullptr) {
    const png_byte color = png_get_color_type(png, info);
    png_set_strip_16(png);
    png_set_strip_alpha(png);
    if (color == PNG_COLOR_TYPE_PALETTE) png_set_palette_to_rgb(png);
    if ((color & PNG_COLOR_MASK_COLOR) == 0) png_set_expand_gray_1_2_4_to_8(png);
    if ((color & PNG_COLOR_MASK_COLOR) != 0) png_set_rgb_to_gray(png, 1, 0.299, 0.587);
    const int passes = png_set_interlace_handling(png);
    png_read_update_info(png, info);
    out->create(static_cast<int>(*height), static_cast<int>(*width), CV_8UC1);
    // An interlaced image is read pass by pass into the same rows, which libpng completes.
    for (int pass = 0; pass < passes; ++pass) {
      for (int y = 0; y < out->rows; ++y) png_read_row(png, out->ptr(y), nullptr);
    }
    png_read_end(png, nullptr);
  }
  png_destroy_read_struct(&png, &info, nullptr);
  return true;
}

absl::StatusOr<ImageHeader> PngHeader(absl::string_view b) {
  char message[kMessageBytes] = "";
  uint32_t width = 0, height = 0;
  if (!RunPng(b, &width, &height, nullptr, message)) return Corrupt("PNG", message);
  return ImageHeader{width, height, "PNG", 0};
}

// ---- JPEG (libjpeg) ----

struct JpegErrors {
  jpeg_error_mgr manager;  // First: libjpeg hands back a pointer to it.
  jmp_buf jump;
  char* message;  // kMessageBytes; the first error or warning.
};

void JpegErrorExit(j_common_ptr cinfo) {
  auto* errors = reinterpret_cast<JpegErrors*>(cinfo->err);
  char text[JMSG_LENGTH_MAX];
  cinfo->err->format_message(cinfo, text);
  std::snprintf(errors->message, kMessageBytes, "%s", text);
  std::longjmp(errors->jump, 1);
}

// Warnings (level < 0: corrupt or missing data) are counted; the first is kept. Traces dropped.
void JpegEmitMessage(j_common_ptr cinfo, int level) {
  if (level >= 0) return;
  auto* errors = reinterpret_cast<JpegErrors*>(cinfo->err);
  if (cinfo->err->num_warnings++ == 0) {
    char text[JMSG_LENGTH_MAX];
    cinfo->err->format_message(cinfo, text);
    std::snprintf(errors->message, kMessageBytes, "%s", text);
  }
}

void JpegProgress(j_common_ptr cinfo) {
  if (cinfo->is_decompressor &&
      reinterpret_cast<j_decompress_ptr>(cinfo)->input_scan_number > kMaxJpegScans) {
    auto* errors = reinterpret_cast<JpegErrors*>(cinfo->err);
    std::snprintf(errors->message, kMessageBytes, "more than %d progressive scans", kMaxJpegScans);
    std::longjmp(errors->jump, 1);
  }
}

struct JpegRun {
  int64_t width = 0;
  int64_t height = 0;
  bool cmyk = false;
  long warnings = 0;  // NOLINT(runtime/int): libjpeg's type.
  char message[kMessageBytes] = "";
};

// Reads the header, and when `out` is set decodes the image to gray into `out`. libjpeg's
// errors longjmp back here: only trivially destructible locals.
bool RunJpeg(absl::string_view b, JpegRun* run, cv::Mat* out) {
  jpeg_decompress_struct cinfo;
  std::memset(&cinfo, 0, sizeof(cinfo));
  JpegErrors errors;
  cinfo.err = jpeg_std_error(&errors.manager);
  errors.manager.error_exit = JpegErrorExit;
  errors.manager.emit_message = JpegEmitMessage;
  errors.message = run->message;
  jpeg_progress_mgr progress;
  progress.progress_monitor = JpegProgress;
  if (setjmp(errors.jump)) {
    jpeg_destroy_decompress(&cinfo);
    return false;
  }
  jpeg_create_decompress(&cinfo);
  cinfo.progress = &progress;
  jpeg_mem_src(&cinfo, reinterpret_cast<const unsigned char*>(b.data()),
               static_cast<unsigned long>(b.size()));  // NOLINT(runtime/int): libjpeg's type.
  jpeg_read_header(&cinfo, TRUE);
  run->width = cinfo.image_width;
  run->height = cinfo.image_height;
  run->cmyk = cinfo.jpeg_color_space == JCS_CMYK || cinfo.jpeg_color_space == JCS_YCCK;
  if (out != nullptr && !run->cmyk) {
    cinfo.out_color_space = JCS_GRAYSCALE;
    jpeg_start_decompress(&cinfo);
    out->create(static_cast<int>(cinfo.output_height), static_cast<int>(cinfo.output_width),
                CV_8UC1);
    while (cinfo.output_scanline < cinfo.output_height) {
      JSAMPROW row = out->ptr(static_cast<int>(cinfo.output_scanline));
      jpeg_read_scanlines(&cinfo, &row, 1);
    }
    jpeg_finish_decompress(&cinfo);
  }
  run->warnings = errors.manager.num_warnings;
  jpeg_destroy_decompress(&cinfo);
  return true;
}

absl::StatusOr<ImageHeader> JpegHeader(absl::string_view b) {
  JpegRun run;
  if (!RunJpeg(b, &run, nullptr)) return Corrupt("JPEG", run.message);
  return ImageHeader{run.width, run.height, "JPEG", 0};
}

// ---- TIFF (libtiff) ----

struct TiffSource {
  absl::string_view bytes;
  uint64_t at;
  char* message;  // kMessageBytes; the first error.
};

tmsize_t TiffRead(thandle_t handle, void* out, tmsize_t n) {
  auto* source = static_cast<TiffSource*>(handle);
  if (n <= 0 || source->at >= source->bytes.size()) return 0;
  const size_t count =
      std::min<uint64_t>(static_cast<uint64_t>(n), source->bytes.size() - source->at);
  std::memcpy(out, source->bytes.data() + source->at, count);
  source->at += count;
  return static_cast<tmsize_t>(count);
}

tmsize_t TiffWrite(thandle_t, void*, tmsize_t) { return 0; }

toff_t TiffSeek(thandle_t handle, toff_t offset, int whence) {
  auto* source = static_cast<TiffSource*>(handle);
  const uint64_t base = whence == SEEK_CUR ? source->at
                        : whence == SEEK_END ? source->bytes.size()
                                             : 0;
  source->at = base + offset;  // Reads past the end return 0 bytes.
  return source->at;
}

int TiffClose(thandle_t) { return 0; }

toff_t TiffSize(thandle_t handle) { return static_cast<TiffSource*>(handle)->bytes.size(); }

int TiffMap(thandle_t, void**, toff_t*) { return 0; }

void TiffUnmap(thandle_t, void*, toff_t) {}

int TiffError(TIFF*, void* user, const char*, const char* format, va_list args) {
  auto* source = static_cast<TiffSource*>(user);
  if (source->message[0] == '\0') std::vsnprintf(source->message, kMessageBytes, format, args);
  return 1;
}

int TiffWarning(TIFF*, void*, const char*, const char*, va_list) { return 1; }

absl::StatusOr<ImageHeader> TiffHeader(absl::string_view b) {
  char message[kMessageBytes] = "";
  TiffSource source{b, 0, message};
  TIFFOpenOptions* options = TIFFOpenOptionsAlloc();
  if (options == nullptr) return absl::ResourceExhaustedError("TIFF: out of memory");
  TIFFOpenOptionsSetMaxSingleMemAlloc(options, kMaxTiffDirectoryAlloc);
  TIFFOpenOptionsSetErrorHandlerExtR(options, TiffError, &source);
  TIFFOpenOptionsSetWarningHandlerExtR(options, TiffWarning, &source);
  TIFF* tiff = TIFFClientOpenExt("frame", "rm", &source, TiffRead, TiffWrite, TiffSeek, TiffClose,
                                 TiffSize, TiffMap, TiffUnmap, options);
  TIFFOpenOptionsFree(options);
  if (tiff == nullptr) return Corrupt("TIFF", message);
  uint32_t width = 0, height = 0, block_width = 0, block_height = 0;
  bool ok = TIFFGetField(tiff, TIFFTAG_IMAGEWIDTH, &width) == 1 &&
            TIFFGetField(tiff, TIFFTAG_IMAGELENGTH, &height) == 1;
  if (ok && TIFFIsTiled(tiff)) {
    ok = TIFFGetField(tiff, TIFFTAG_TILEWIDTH, &block_width) == 1 &&
         TIFFGetField(tiff, TIFFTAG_TILELENGTH, &block_height) == 1;
  } else if (ok) {
    uint32_t rows_per_strip = 0;
    ok = TIFFGetFieldDefaulted(tiff, TIFFTAG_ROWSPERSTRIP, &rows_per_strip) == 1;
    block_width = width;
    block_height = std::min(rows_per_strip, height);
  }
  TIFFClose(tiff);
  if (!ok) return Corrupt("TIFF", "no image or tile size");
  return ImageHeader{width, height, "TIFF", int64_t{block_width} * block_height};
}

// ---- WebP (libwebp) ----

absl::StatusOr<ImageHeader> WebpHeader(absl::string_view b) {
  int width = 0, height = 0;
  if (!WebPGetInfo(reinterpret_cast<const uint8_t*>(b.data()), b.size(), &width, &height)) {
    return Corrupt("WebP", "");
  }
  return ImageHeader{width, height, "WebP", 0};
}

// ---- BMP and PNM (OpenCV's own decoders; no library to ask) ----

absl::StatusOr<ImageHeader> BmpHeader(absl::string_view b) {
  if (b.size() < kBmpHeaderBytes) return Corrupt("BMP", "");
  if (Le32(b, 14) == kBmpCoreHeaderSize) return ImageHeader{Le16(b, 18), Le16(b, 20), "BMP", 0};
  const int32_t width = static_cast<int32_t>(Le32(b, 18));
  const int32_t height = static_cast<int32_t>(Le32(b, 22));  // Negative: top-down rows.
  return ImageHeader{std::abs(static_cast<int64_t>(width)), std::abs(static_cast<int64_t>(height)),
                     "BMP", 0};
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
    if (i >= b.size() || !std::isdigit(Byte(b, i))) return Corrupt("PNM", "");
    constexpr int64_t kMaxValue = int64_t{1} << 40;  // Far beyond any limit; stops overflow.
    while (i < b.size() && std::isdigit(Byte(b, i))) {
      value = value * 10 + (b[i] - '0');
      if (value > kMaxValue) return Corrupt("PNM", "");
      ++i;
    }
  }
  return ImageHeader{values[0], values[1], "PNM", 0};
}

}  // namespace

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

absl::StatusOr<cv::Mat> DecodePngGray(absl::string_view bytes) {
  char message[kMessageBytes] = "";
  uint32_t width = 0, height = 0;
  cv::Mat gray;
  if (!RunPng(bytes, &width, &height, &gray, message)) {
    return absl::InvalidArgumentError(
        absl::StrFormat("could not decode the PNG image: %s", message));
  }
  return gray;
}

absl::StatusOr<cv::Mat> DecodeJpegGray(absl::string_view bytes) {
  JpegRun run;
  cv::Mat gray;
  if (!RunJpeg(bytes, &run, &gray)) {
    return absl::InvalidArgumentError(
        absl::StrFormat("could not decode the JPEG image: %s", run.message));
  }
  if (run.cmyk) return absl::InvalidArgumentError("CMYK JPEG images are not supported");
  if (run.warnings > 0) {
    return absl::InvalidArgumentError(
        absl::StrFormat("the JPEG image is truncated or corrupt: %s", run.message));
  }
  return gray;
}

absl::Status CheckImageEnd(absl::string_view bytes, const ImageHeader& header) {
  // Encoders may leave a little padding after the last chunk or marker.
  constexpr size_t kTail = 64;
  const absl::string_view tail = bytes.substr(bytes.size() > kTail ? bytes.size() - kTail : 0);
  if (header.format == "PNG") {
    constexpr size_t kCrcBytes = 4;
    const size_t iend = tail.rfind("IEND");
    if (iend == absl::string_view::npos || tail.size() - iend - 4 < kCrcBytes) {
      return absl::InvalidArgumentError(
          "the PNG image is truncated: it does not end with its IEND chunk");
    }
  } else if (header.format == "JPEG") {
    if (tail.rfind("\xff\xd9") == absl::string_view::npos) {
      return absl::InvalidArgumentError(
          "the JPEG image is truncated: it does not end with its end-of-image marker (FF D9)");
    }
  }
  return absl::OkStatus();
}

}  // namespace iamri::server
