#include "server/security/auth_tokens.h"

#include <openssl/crypto.h>
#include <openssl/evp.h>
#include <sys/stat.h>
#include <unistd.h>

#include <fstream>
#include <sstream>
#include <utility>

#include "absl/container/flat_hash_map.h"
#include "absl/strings/ascii.h"
#include "absl/strings/escaping.h"
#include "absl/strings/match.h"
#include "absl/strings/str_cat.h"
#include "absl/strings/str_format.h"
#include "absl/strings/str_split.h"
#include "core/status_macros.h"

namespace iamri::server {
namespace {

constexpr absl::string_view kBearer = "Bearer ";
// Hex digits of a SHA-256 digest.
constexpr size_t kDigestHexDigits = 64;
// Hex digits of the digest that name an entry without NAME.
constexpr size_t kDefaultNameDigits = 8;

absl::StatusOr<Role> ParseRole(absl::string_view word) {
  if (word == "reader") return Role::kReader;
  if (word == "admin") return Role::kAdmin;
  // The word is not quoted: it might be a token written in the wrong column.
  return absl::InvalidArgumentError("the first word must be the role: reader or admin");
}

absl::StatusOr<Sha256> ParseDigest(absl::string_view word) {
  if (word.size() != kDigestHexDigits ||
      !std::all_of(word.begin(), word.end(), [](char ch) { return absl::ascii_isxdigit(ch); })) {
    return absl::InvalidArgumentError(
        "the second word must be the 64 hex digits of the token's SHA-256 (e.g. "
        "`printf %s TOKEN | sha256sum`)");
  }
  const std::string bytes = absl::HexStringToBytes(word);
  Sha256 digest;
  std::copy(bytes.begin(), bytes.end(), digest.begin());
  return digest;
}

// One non-comment line: ROLE SHA256HEX [NAME].
absl::StatusOr<TokenTable::Entry> ParseLine(absl::string_view line) {
  const std::vector<absl::string_view> words =
      absl::StrSplit(line, absl::ByAnyChar(" \t"), absl::SkipEmpty());
  if (words.size() < 2 || words.size() > 3) {
    return absl::InvalidArgumentError("expected ROLE SHA256HEX [NAME]");
  }
  TokenTable::Entry entry;
  IAMRI_ASSIGN_OR_RETURN(entry.principal.role, ParseRole(words[0]));
  IAMRI_ASSIGN_OR_RETURN(entry.digest, ParseDigest(words[1]));
  entry.principal.name = words.size() == 3
                             ? std::string(words[2])
                             : absl::AsciiStrToLower(words[1].substr(0, kDefaultNameDigits));
  return entry;
}

}  // namespace

const char* RoleName(Role role) { return role == Role::kAdmin ? "admin" : "reader"; }

Sha256 Sha256Of(absl::string_view data) {
  Sha256 digest;
  unsigned int size = 0;
  EVP_Digest(data.data(), data.size(), digest.data(), &size, EVP_sha256(), nullptr);
  return digest;
}

absl::StatusOr<TokenTable> TokenTable::Parse(absl::string_view text, absl::string_view source) {
  TokenTable table;
  // Digest -> the line that lists it.
  absl::flat_hash_map<std::string, int> lines;
  int number = 0;
  for (absl::string_view line : absl::StrSplit(text, '\n')) {
    ++number;
    line = absl::StripAsciiWhitespace(line);
    if (line.empty() || absl::StartsWith(line, "#")) continue;
    absl::StatusOr<Entry> entry = ParseLine(line);
    if (!entry.ok()) {
      return absl::InvalidArgumentError(
          absl::StrFormat("tokens file %s line %d: %s", source, number, entry.status().message()));
    }
    const auto [first, added] = lines.emplace(
        std::string(entry->digest.begin(), entry->digest.end()), number);
    if (!added) {
      return absl::InvalidArgumentError(
          absl::StrFormat("tokens file %s line %d: the same token is listed twice (first on line "
                          "%d)",
                          source, number, first->second));
    }
    table.entries_.push_back(*std::move(entry));
  }
  if (table.entries_.empty()) {
    return absl::InvalidArgumentError(absl::StrCat("tokens file ", source, " holds no token"));
  }
  return table;
}

absl::StatusOr<std::string> CheckTokenFilePermissions(const std::string& path) {
  struct stat st;
  if (stat(path.c_str(), &st) != 0) {
    return absl::NotFoundError(absl::StrCat("cannot read the tokens file ", path));
  }
  if ((st.st_mode & (S_IWGRP | S_IWOTH)) != 0) {
    return absl::PermissionDeniedError(absl::StrFormat(
        "chmod go-w the tokens file %s (mode %04o): whoever may write it can make themselves "
        "admin",
        path, st.st_mode & 07777));
  }
  if (st.st_uid != geteuid() && st.st_uid != 0) {
    return absl::PermissionDeniedError(absl::StrFormat(
        "chown the tokens file %s (owner %d, neither this server's user %d nor root): its "
        "owner can make themselves admin",
        path, st.st_uid, geteuid()));
  }
  if ((st.st_mode & S_IROTH) != 0) {
    return absl::StrFormat(
        "the tokens file %s may be read by every user (mode %04o; chmod o-r it): it holds "
        "digests only, but they name every client",
        path, st.st_mode & 07777);
  }
  return std::string();
}

absl::StatusOr<TokenTable> TokenTable::Read(const std::string& path) {
  IAMRI_RETURN_IF_ERROR(CheckTokenFilePermissions(path).status());
  std::ifstream in(path, std::ios::binary);
  if (!in) return absl::NotFoundError(absl::StrCat("cannot read the tokens file ", path));
  std::ostringstream text;
  text << in.rdbuf();
  return Parse(text.str(), path);
}

absl::StatusOr<Principal> TokenTable::Authorize(absl::string_view authorization,
                                                Role required) const {
  if (authorization.empty()) {
    return absl::UnauthenticatedError(
        "this server needs a token: send `authorization: Bearer TOKEN` (iamri: IAMRI_TOKEN or "
        "--token-file)");
  }
  if (!absl::StartsWith(authorization, kBearer)) {
    return absl::UnauthenticatedError("the authorization metadata must be `Bearer TOKEN`");
  }
  const Sha256 digest = Sha256Of(authorization.substr(kBearer.size()));
  const Entry* found = nullptr;
  for (const Entry& entry : entries_) {
    // Every entry is compared, whether an earlier one matched or not.
    const bool same = CRYPTO_memcmp(entry.digest.data(), digest.data(), digest.size()) == 0;
    if (same) found = &entry;
  }
  if (found == nullptr) return absl::UnauthenticatedError("unknown token");
  if (static_cast<int>(found->principal.role) < static_cast<int>(required)) {
    return absl::PermissionDeniedError(absl::StrFormat(
        "the token of %s has the role %s; this call needs %s", found->principal.name,
        RoleName(found->principal.role), RoleName(required)));
  }
  return found->principal;
}

TokenFile::TokenFile(std::string path, TokenTable table)
    : path_(std::move(path)), table_(std::make_shared<const TokenTable>(std::move(table))) {}

absl::StatusOr<std::unique_ptr<TokenFile>> TokenFile::Open(const std::string& path) {
  IAMRI_ASSIGN_OR_RETURN(TokenTable table, TokenTable::Read(path));
  return std::unique_ptr<TokenFile>(new TokenFile(path, std::move(table)));
}

absl::StatusOr<size_t> TokenFile::Reload() {
  IAMRI_ASSIGN_OR_RETURN(TokenTable table, TokenTable::Read(path_));
  const size_t size = table.size();
  absl::MutexLock lock(&mu_);
  table_ = std::make_shared<const TokenTable>(std::move(table));
  return size;
}

absl::StatusOr<Principal> TokenFile::Authorize(absl::string_view authorization,
                                               Role required) const {
  std::shared_ptr<const TokenTable> table;
  {
    absl::MutexLock lock(&mu_);
    table = table_;
  }
  return table->Authorize(authorization, required);
}

}  // namespace iamri::server
