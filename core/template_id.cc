#include "core/template_id.h"

#include <algorithm>

#include "absl/strings/ascii.h"
#include "absl/strings/escaping.h"
#include "absl/strings/str_format.h"

namespace iamri {

absl::Status ValidateTemplateId(absl::string_view id) {
  const auto is_id_char = [](char c) {
    return absl::ascii_isalnum(c) || c == '.' || c == '_' || c == '-';
  };
  const bool ok = !id.empty() && static_cast<int>(id.size()) <= kMaxTemplateIdLength &&
                  absl::ascii_isalnum(id[0]) && std::all_of(id.begin(), id.end(), is_id_char);
  if (!ok) {
    return absl::InvalidArgumentError(absl::StrFormat(
        "bad template id \"%s\": use 1 to %d characters of [A-Za-z0-9._-], starting with a "
        "letter or digit",
        absl::CHexEscape(id.substr(0, kMaxTemplateIdLength + 1)), kMaxTemplateIdLength));
  }
  return absl::OkStatus();
}

}  // namespace iamri
