// Role tokens: who may call what. A tokens file holds one line per token,
//   ROLE SHA256HEX [NAME]
// ROLE is `reader` or `admin`, SHA256HEX the 64 hex digits of the SHA-256 of the bearer token
// (the token itself is never stored), NAME an optional label for the log (default: the first 8
// hex digits). Blank lines and lines starting with '#' are skipped. A call carries its token as
// "Bearer TOKEN" (the gRPC adapter passes the `authorization` metadata value).
//
// The token's digest is compared with every entry's in constant time (CRYPTO_memcmp, all
// entries, no early exit), so timing reveals neither which entry nor how many digits matched.
// Domain-free: no gRPC here. Thread-safety: Authorize() from any thread; Reload() too.
#ifndef IAMRI_SERVER_AUTH_TOKENS_H_
#define IAMRI_SERVER_AUTH_TOKENS_H_

#include <array>
#include <memory>
#include <string>
#include <vector>

#include "absl/base/thread_annotations.h"
#include "absl/status/status.h"
#include "absl/status/statusor.h"
#include "absl/strings/string_view.h"
#include "absl/synchronization/mutex.h"

namespace iamri::server {

// Ordered: a role may do everything a lower one may.
enum class Role { kReader = 1, kAdmin = 2 };

// "reader" or "admin".
const char* RoleName(Role role);

// Who a call's token belongs to.
struct Principal {
  Role role = Role::kReader;
  std::string name;
};

using Sha256 = std::array<unsigned char, 32>;
Sha256 Sha256Of(absl::string_view data);

// The tokens file's owner and mode: PermissionDenied when its group or others may write it, or
// when it belongs to neither this process's user nor root (whoever can change it can make
// themselves admin); NotFound when it is missing. Otherwise a warning to log when every user
// may read it, or "".
absl::StatusOr<std::string> CheckTokenFilePermissions(const std::string& path);

// The entries of one tokens file.
class TokenTable {
 public:
  struct Entry {
    Sha256 digest;
    Principal principal;
  };

  // InvalidArgument naming `source` and the line number: an unknown role, a digest that is not
  // 64 hex digits, a digest listed twice, extra words; also for a file without any token.
  static absl::StatusOr<TokenTable> Parse(absl::string_view text, absl::string_view source);
  // NotFound when the file cannot be read; CheckTokenFilePermissions' and Parse's errors.
  static absl::StatusOr<TokenTable> Read(const std::string& path);

  // `authorization`: the call's authorization value ("Bearer TOKEN"; empty when it sent none).
  // Unauthenticated: none, not "Bearer ...", or an unknown token; PermissionDenied: the token's
  // role is below `required`. The messages never quote the token.
  absl::StatusOr<Principal> Authorize(absl::string_view authorization, Role required) const;

  size_t size() const { return entries_.size(); }

 private:
  std::vector<Entry> entries_;
};

// A TokenTable read from a file, replaced by Reload() (SIGHUP) while calls are authorized.
class TokenFile {
 public:
  static absl::StatusOr<std::unique_ptr<TokenFile>> Open(const std::string& path);

  // Reads the file again; on an error the table in use stays. Returns the number of tokens.
  absl::StatusOr<size_t> Reload();
  absl::StatusOr<Principal> Authorize(absl::string_view authorization, Role required) const;

 private:
  TokenFile(std::string path, TokenTable table);

  const std::string path_;
  mutable absl::Mutex mu_;
  std::shared_ptr<const TokenTable> table_ ABSL_GUARDED_BY(mu_);
};

}  // namespace iamri::server

#endif  // IAMRI_SERVER_AUTH_TOKENS_H_
