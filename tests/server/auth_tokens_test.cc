// Role tokens alone (server/security/auth_tokens.h): the file format and its errors, and what each
// role may do. End to end through a real server: tests/client/security_test.cc.
#include "server/security/auth_tokens.h"

#include <gtest/gtest.h>

#include <fstream>
#include <string>

#include "absl/strings/ascii.h"
#include "absl/strings/escaping.h"
#include "absl/strings/match.h"
#include "absl/strings/str_cat.h"

namespace iamri::server {
namespace {

std::string Hex(absl::string_view token) {
  const Sha256 digest = Sha256Of(token);
  return absl::BytesToHexString(
      absl::string_view(reinterpret_cast<const char*>(digest.data()), digest.size()));
}

TEST(Sha256, KnownDigest) {
  // FIPS 180-2's example "abc".
  EXPECT_EQ(Hex("abc"), "ba7816bf8f01cfea414140de5dae2223b00361a396177a9cb410ff61f20015ad");
}

TEST(TokenTable, RolesAndNames) {
  const std::string text = absl::StrCat("# comment\n\nreader ", Hex("r-token"), " camera-1\n",
                                        "  admin\t", absl::AsciiStrToUpper(Hex("a-token")), "\n");
  absl::StatusOr<TokenTable> table = TokenTable::Parse(text, "tokens");
  ASSERT_TRUE(table.ok()) << table.status();
  EXPECT_EQ(table->size(), 2u);

  absl::StatusOr<Principal> reader = table->Authorize("Bearer r-token", Role::kReader);
  ASSERT_TRUE(reader.ok()) << reader.status();
  EXPECT_EQ(reader->name, "camera-1");
  EXPECT_EQ(reader->role, Role::kReader);
  const absl::Status denied = table->Authorize("Bearer r-token", Role::kAdmin).status();
  EXPECT_EQ(denied.code(), absl::StatusCode::kPermissionDenied);
  EXPECT_TRUE(absl::StrContains(denied.message(), "camera-1 has the role reader")) << denied;

  for (const Role role : {Role::kReader, Role::kAdmin}) {
    absl::StatusOr<Principal> admin = table->Authorize("Bearer a-token", role);
    ASSERT_TRUE(admin.ok()) << admin.status();
    EXPECT_EQ(admin->name, Hex("a-token").substr(0, 8));  // No NAME: the digest's first digits.
  }
}

TEST(TokenTable, MissingMalformedOrUnknownTokensAreUnauthenticated) {
  absl::StatusOr<TokenTable> table = TokenTable::Parse(absl::StrCat("admin ", Hex("secret")), "t");
  ASSERT_TRUE(table.ok());
  for (const absl::string_view authorization :
       {"", "secret", "Basic secret", "Bearer ", "Bearer secret2", "Bearer secre", "bearer secret",
        "Bearer secret "}) {
    const absl::Status status = table->Authorize(authorization, Role::kReader).status();
    EXPECT_EQ(status.code(), absl::StatusCode::kUnauthenticated) << authorization;
    // The message never quotes what was sent.
    EXPECT_FALSE(absl::StrContains(status.message(), "secret")) << status;
  }
  EXPECT_TRUE(table->Authorize("Bearer secret", Role::kAdmin).ok());
}

TEST(TokenTable, ErrorsNameTheLine) {
  const std::string good = absl::StrCat("admin ", Hex("a"), "\n");
  const struct {
    std::string text;
    std::string expected;
  } cases[] = {
      {good + "writer " + Hex("b"), "t line 2: the first word must be the role"},
      {good + "reader abc", "t line 2: the second word must be the 64 hex digits"},
      {good + "reader " + Hex("b").substr(0, 63) + "g", "t line 2: the second word"},
      {"\n\nreader " + Hex("b") + " name extra", "t line 3: expected ROLE SHA256HEX [NAME]"},
      {"reader", "t line 1: expected ROLE SHA256HEX"},
      {good + "reader " + Hex("a"), "t line 2: the same token is listed twice"},
      {"# nothing\n\n", "tokens file t holds no token"},
  };
  for (const auto& c : cases) {
    const absl::Status status = TokenTable::Parse(c.text, "t").status();
    EXPECT_EQ(status.code(), absl::StatusCode::kInvalidArgument) << c.text;
    EXPECT_TRUE(absl::StrContains(status.message(), c.expected)) << status << " / " << c.text;
  }
  // A token written where its digest belongs is not quoted back.
  const absl::Status wrong_column = TokenTable::Parse("my-secret-token admin", "t").status();
  EXPECT_FALSE(absl::StrContains(wrong_column.message(), "my-secret-token")) << wrong_column;
  EXPECT_EQ(TokenTable::Read("/nonexistent/tokens").status().code(), absl::StatusCode::kNotFound);
}

TEST(TokenFile, ReloadReplacesTheTableAndKeepsItOnError) {
  const std::string path = ::testing::TempDir() + "/auth_tokens_test.tokens";
  std::ofstream(path) << "reader " << Hex("one") << "\n";
  absl::StatusOr<std::unique_ptr<TokenFile>> file = TokenFile::Open(path);
  ASSERT_TRUE(file.ok()) << file.status();
  EXPECT_TRUE((*file)->Authorize("Bearer one", Role::kReader).ok());

  std::ofstream(path) << "reader zz\n";
  EXPECT_EQ((*file)->Reload().status().code(), absl::StatusCode::kInvalidArgument);
  EXPECT_TRUE((*file)->Authorize("Bearer one", Role::kReader).ok());  // Kept.

  std::ofstream(path) << "admin " << Hex("two") << "\n";
  absl::StatusOr<size_t> reloaded = (*file)->Reload();
  ASSERT_TRUE(reloaded.ok()) << reloaded.status();
  EXPECT_EQ(*reloaded, 1u);
  EXPECT_EQ((*file)->Authorize("Bearer one", Role::kReader).status().code(),
            absl::StatusCode::kUnauthenticated);
  EXPECT_TRUE((*file)->Authorize("Bearer two", Role::kAdmin).ok());
}

}  // namespace
}  // namespace iamri::server
