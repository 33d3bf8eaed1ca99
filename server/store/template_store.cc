#include "server/store/template_store.h"

#include <zlib.h>

#include <algorithm>
#include <cstring>

#include "absl/strings/match.h"
#include "absl/strings/str_format.h"
#include "server/store/postgres_template_store.h"
#include "server/store/sqlite_template_store.h"

namespace iamri::server {
namespace {

// Bytes of one outline point: two IEEE-754 doubles, little-endian.
constexpr size_t kPointBytes = 16;
constexpr int kBitsPerByte = 8;
constexpr char kSqlitePrefix[] = "sqlite:";
// Doubles of a stored placement: 9 of the rotation, 3 of the translation.
constexpr size_t kPlacementValues = 12;

void AppendDouble(double value, std::string* out) {
  uint64_t bits = 0;
  std::memcpy(&bits, &value, sizeof(bits));
  for (size_t i = 0; i < sizeof(bits); ++i) {
    out->push_back(static_cast<char>((bits >> (kBitsPerByte * i)) & 0xFF));
  }
}

double ReadDouble(const char* p) {
  uint64_t bits = 0;
  for (size_t i = 0; i < sizeof(bits); ++i) {
    bits |= uint64_t{static_cast<unsigned char>(p[i])} << (kBitsPerByte * i);
  }
  double value = 0.0;
  std::memcpy(&value, &bits, sizeof(value));
  return value;
}

}  // namespace

absl::StatusOr<StoreChanges> TemplateStore::WaitForChanges(absl::Duration /*timeout*/) {
  return absl::UnimplementedError(absl::StrFormat("the store %s is not shared", name()));
}

absl::StatusOr<std::unique_ptr<TemplateStore>> OpenTemplateStore(absl::string_view spec,
                                                                 const std::string& data_dir) {
  absl::StatusOr<std::unique_ptr<TemplateStore>> out;
  if (spec.empty()) {
    out = SqliteTemplateStore::Open(data_dir);
  } else if (absl::StartsWith(spec, kSqlitePrefix)) {
    const std::string path(spec.substr(sizeof(kSqlitePrefix) - 1));
    if (path.empty()) return absl::InvalidArgumentError("--store sqlite: needs a file path");
    out = SqliteTemplateStore::OpenFile(path);
  } else if (absl::StartsWith(spec, "postgresql://") || absl::StartsWith(spec, "postgres://")) {
    out = PostgresTemplateStore::Open(std::string(spec));
  } else {
    return absl::InvalidArgumentError(absl::StrFormat(
        "unknown store \"%s\": use postgresql://USER@HOST:PORT/DB or sqlite:PATH", spec));
  }
  return out;
}

absl::Status TemplateExistsError(absl::string_view id, int64_t version) {
  return absl::AlreadyExistsError(absl::StrFormat(
      "template \"%s\" exists (version %d); set overwrite to replace it", id, version));
}

absl::Status TemplateNotFoundError(absl::string_view id) {
  return absl::NotFoundError(absl::StrFormat("no template with id \"%s\"", id));
}

absl::Status ModuleExistsError(absl::string_view id, int64_t version) {
  return absl::AlreadyExistsError(absl::StrFormat(
      "module \"%s\" exists (version %d); set overwrite to replace it", id, version));
}

absl::Status ModuleNotFoundError(absl::string_view id) {
  return absl::NotFoundError(absl::StrFormat("no module with id \"%s\"", id));
}

absl::Status TemplateInUseError(absl::string_view id, absl::string_view module_id) {
  return absl::FailedPreconditionError(absl::StrFormat(
      "template \"%s\" is a face of module \"%s\"; delete the module (or register it again "
      "without that face) first",
      id, module_id));
}

absl::Status FaceTemplateMissingError(absl::string_view module_id, absl::string_view face_id,
                                      absl::string_view template_id) {
  return absl::FailedPreconditionError(absl::StrFormat(
      "module \"%s\", face \"%s\": no template with id \"%s\"; register the face's template "
      "first",
      module_id, face_id, template_id));
}

uint32_t ImageChecksum(absl::string_view bytes) {
  uLong crc = crc32(0L, Z_NULL, 0);
  // zlib takes lengths as uInt: feed large images in pieces.
  constexpr size_t kPiece = size_t{1} << 30;
  for (size_t at = 0; at < bytes.size(); at += kPiece) {
    const size_t n = std::min(kPiece, bytes.size() - at);
    crc = crc32(crc, reinterpret_cast<const Bytef*>(bytes.data() + at), static_cast<uInt>(n));
  }
  return static_cast<uint32_t>(crc);
}

std::string EncodeOutline(const std::vector<cv::Point2d>& outline) {
  std::string out;
  out.reserve(outline.size() * kPointBytes);
  for (const cv::Point2d& point : outline) {
    AppendDouble(point.x, &out);
    AppendDouble(point.y, &out);
  }
  return out;
}

absl::StatusOr<std::vector<cv::Point2d>> DecodeOutline(absl::string_view bytes) {
  if (bytes.size() % kPointBytes != 0) {
    return absl::InvalidArgumentError(absl::StrFormat(
        "outline of %d bytes is not a whole number of (x, y) doubles", bytes.size()));
  }
  std::vector<cv::Point2d> out;
  for (size_t i = 0; i < bytes.size(); i += kPointBytes) {
    out.emplace_back(ReadDouble(bytes.data() + i), ReadDouble(bytes.data() + i + sizeof(double)));
  }
  return out;
}

std::string EncodePlacement(const RigidTransform& placement) {
  std::string out;
  out.reserve(kPlacementValues * sizeof(double));
  for (const double v : placement.rotation.val) AppendDouble(v, &out);
  for (int i = 0; i < 3; ++i) AppendDouble(placement.translation_mm[i], &out);
  return out;
}

absl::StatusOr<RigidTransform> DecodePlacement(absl::string_view bytes) {
  if (bytes.size() != kPlacementValues * sizeof(double)) {
    return absl::InvalidArgumentError(absl::StrFormat(
        "placement of %d bytes is not 12 doubles (rotation, translation)", bytes.size()));
  }
  RigidTransform out;
  for (int i = 0; i < 9; ++i) out.rotation.val[i] = ReadDouble(bytes.data() + i * sizeof(double));
  for (int i = 0; i < 3; ++i) {
    out.translation_mm[i] = ReadDouble(bytes.data() + (9 + i) * sizeof(double));
  }
  return out;
}

}  // namespace iamri::server
