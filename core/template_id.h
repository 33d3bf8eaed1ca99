// The one rule for template ids, used by the identifier, the server's registry and clients:
// ids are logged, stored and used as keys, so they are short and printable.
#ifndef IAMRI_CORE_TEMPLATE_ID_H_
#define IAMRI_CORE_TEMPLATE_ID_H_

#include "absl/status/status.h"
#include "absl/strings/string_view.h"

namespace iamri {

// 1 to kMaxTemplateIdLength characters of [A-Za-z0-9._-], the first a letter or digit.
inline constexpr int kMaxTemplateIdLength = 64;

// InvalidArgument naming the rule (and the id, escaped and cut to the limit) when `id` breaks it.
absl::Status ValidateTemplateId(absl::string_view id);

}  // namespace iamri

#endif  // IAMRI_CORE_TEMPLATE_ID_H_
