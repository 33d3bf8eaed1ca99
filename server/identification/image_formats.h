// Encoded images read with each format's own library before any pixel is allocated: the
// dimensions a decoder will allocate for PNG (libpng), JPEG (libjpeg), TIFF (libtiff, the
// directory as libtiff resolves it, with its strip or tile size) and WebP (libwebp); BMP and PNM
// have no Debian library (OpenCV decodes them itself), so their fixed header fields are read
// here, the same fields OpenCV's decoders read. JPEG is also decoded here, with libjpeg, so that
// a truncated or corrupt stream (which libjpeg only warns about, filling the rest with gray) is
// an error, and EXIF orientation is never applied; and PNG, with libpng, so that what libpng has
// to say about a corrupt file is the call's error (it would write it to stderr under OpenCV).
//
// Thread-safety: stateless; all functions may be called from any thread.
#ifndef IAMRI_SERVER_IMAGE_FORMATS_H_
#define IAMRI_SERVER_IMAGE_FORMATS_H_

#include <cstdint>
#include <opencv2/core.hpp>
#include <string>

#include "absl/status/status.h"
#include "absl/status/statusor.h"
#include "absl/strings/string_view.h"

namespace iamri::server {

// What an encoded image's header says.
struct ImageHeader {
  int64_t width = 0;
  int64_t height = 0;
  std::string format;  // "PNG", "JPEG", "BMP", "PNM", "WebP" or "TIFF".
  // Pixels of the largest buffer the decoder allocates besides the image (a TIFF strip or
  // tile); 0 when there is none.
  int64_t block_pixels = 0;
};

// Reads the header of a PNG, JPEG, BMP, PNM, WebP or TIFF file without decoding pixels.
// InvalidArgument for an unrecognised format or a truncated or corrupt header.
absl::StatusOr<ImageHeader> ReadImageHeader(absl::string_view bytes);

// A PNG or JPEG cut short, refused before any pixel is decoded (a truncated file is otherwise
// decoded whole and only then found wanting): a PNG must hold its IEND chunk, CRC included,
// within its last 64 bytes, a JPEG its end-of-image marker (FF D9). InvalidArgument naming the
// format; OK for the other formats (their decoders stop at the first missing byte).
absl::Status CheckImageEnd(absl::string_view bytes, const ImageHeader& header);

// Decodes a PNG into 8-bit gray with libpng, as OpenCV would (the caller checks the header's
// size first). InvalidArgument with libpng's reason for a corrupt or truncated stream; libpng
// itself writes nothing to stderr.
absl::StatusOr<cv::Mat> DecodePngGray(absl::string_view bytes);

// Decodes a JPEG into 8-bit gray with libjpeg, ignoring EXIF orientation (the caller checks the
// header's size first). InvalidArgument for a corrupt or truncated stream (even one libjpeg
// would pad with gray), or one libjpeg cannot convert to gray (CMYK).
absl::StatusOr<cv::Mat> DecodeJpegGray(absl::string_view bytes);

}  // namespace iamri::server

#endif  // IAMRI_SERVER_IMAGE_FORMATS_H_
