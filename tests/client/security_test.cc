// TLS, mutual TLS, certificate reload and role tokens, end to end: real iamri-server processes,
// the client library and the real `iamri` binary, with certificates made by the openssl command
// at test time (a CA, a server certificate for localhost and 127.0.0.1, a client certificate,
// and a second CA with its own server and client certificates that must be refused).
#include <gtest/gtest.h>
#include <openssl/evp.h>

#include <chrono>
#include <csignal>
#include <cstdlib>
#include <filesystem>
#include <fstream>
#include <sstream>
#include <thread>

#include "absl/strings/escaping.h"
#include "absl/strings/match.h"
#include "absl/strings/str_cat.h"
#include "absl/strings/str_replace.h"
#include "iamri/client.h"
#include "tests/client/test_support.h"

namespace iamri::testing {
namespace {

constexpr char kReaderToken[] = "reader-token-6f1c2a9e51";
constexpr char kAdminToken[] = "admin-token-03bd77c4e8";
// How long a reloaded certificate may take to reach new connections (it takes one handshake).
constexpr auto kReloadTimeout = std::chrono::seconds(20);

std::string FileBytes(const std::string& path) {
  std::ifstream in(path, std::ios::binary);
  std::ostringstream bytes;
  bytes << in.rdbuf();
  return bytes.str();
}

std::string HexSha256(const std::string& text) {
  unsigned char digest[EVP_MAX_MD_SIZE];
  unsigned int size = 0;
  EVP_Digest(text.data(), text.size(), digest, &size, EVP_sha256(), nullptr);
  return absl::BytesToHexString(
      absl::string_view(reinterpret_cast<const char*>(digest), size));
}

// The certificates of every test, made once: ca (ca.pem), server.pem/key, client.pem/key
// signed by ca; other-ca.pem with other-server.pem/key and other-client.pem/key.
class Certificates {
 public:
  static const Certificates& Get() {
    static const Certificates* const made = new Certificates();
    return *made;
  }
  std::string Path(const std::string& name) const { return dir_ + "/" + name; }
  bool ok() const { return ok_; }

 private:
  Certificates() : dir_(MakeTempDir()) {
    const std::string script = absl::StrCat(R"(
set -e
cd ")", dir_, R"("
key() { openssl genpkey -algorithm EC -pkeyopt ec_paramgen_curve:P-256 -out "$1" 2>/dev/null; }
ca() {  # NAME
  key "$1.key"
  openssl req -x509 -new -key "$1.key" -out "$1.pem" -days 2 -subj "/CN=$1" 2>/dev/null
}
leaf() {  # NAME CA EXTENSIONS
  key "$1.key"
  openssl req -new -key "$1.key" -out "$1.csr" -subj "/CN=$1" 2>/dev/null
  printf '%s\n' "basicConstraints=CA:FALSE" "$3" > "$1.ext"
  openssl x509 -req -in "$1.csr" -CA "$2.pem" -CAkey "$2.key" -CAcreateserial -days 2 \
    -extfile "$1.ext" -out "$1.pem" 2>/dev/null
}
ca ca
ca other-ca
for c in ca other-ca; do
  p=${c%ca}
  leaf "${p}server" "$c" "subjectAltName=DNS:localhost,IP:127.0.0.1"
  leaf "${p}client" "$c" "extendedKeyUsage=clientAuth"
done
)");
    ok_ = std::system(absl::StrCat("bash -c '", absl::StrReplaceAll(script, {{"'", "'\\''"}}),
                                   "'")
                          .c_str()) == 0;
  }

  const std::string dir_;
  bool ok_ = false;
};

std::unique_ptr<client::Client> Connect(client::ClientOptions options, const ServerProcess& s) {
  options.address = s.address();
  options.max_attempts = 1;
  options.deadline = absl::Seconds(20);
  absl::StatusOr<std::unique_ptr<client::Client>> c = client::Client::Connect(options);
  EXPECT_TRUE(c.ok()) << c.status();
  return c.ok() ? *std::move(c) : nullptr;
}

client::ClientOptions Tls(const std::string& ca = "ca.pem") {
  client::ClientOptions options;
  options.tls_ca_file = Certificates::Get().Path(ca);
  return options;
}

client::ClientOptions MutualTls(const std::string& prefix = "") {
  client::ClientOptions options = Tls();
  options.tls_cert_file = Certificates::Get().Path(prefix + "client.pem");
  options.tls_key_file = Certificates::Get().Path(prefix + "client.key");
  return options;
}

std::vector<std::string> TlsFlags(const std::string& prefix = "") {
  const Certificates& c = Certificates::Get();
  return {"--tls-cert=" + c.Path(prefix + "server.pem"),
          "--tls-key=" + c.Path(prefix + "server.key")};
}

client::TemplateSpec Box(const std::string& id = "box") {
  client::TemplateSpec spec;
  spec.id = id;
  spec.image = client::Frame::Encoded(FileBytes(DataPath("box.png")));
  return spec;
}

// Health through `options`: the status the client library gives (kOk when SERVING).
absl::Status HealthOf(client::ClientOptions options, const ServerProcess& server) {
  std::unique_ptr<client::Client> c = Connect(std::move(options), server);
  if (c == nullptr) return absl::InternalError("no client");
  absl::StatusOr<client::ServingStatus> serving = c->Health();
  if (!serving.ok()) return serving.status();
  return *serving == client::ServingStatus::kServing ? absl::OkStatus()
                                                     : absl::UnavailableError("not SERVING");
}

class SecurityTest : public ::testing::Test {
 protected:
  void SetUp() override {
    ASSERT_TRUE(Certificates::Get().ok()) << "openssl could not make the test certificates";
    dir_ = MakeTempDir();
  }

  std::unique_ptr<ServerProcess> StartServer(const std::vector<std::string>& flags,
                                             client::ClientOptions health = {}) {
    absl::StatusOr<std::unique_ptr<ServerProcess>> s =
        ServerProcess::Start(dir_ + "/data", 0, flags, std::move(health));
    EXPECT_TRUE(s.ok()) << s.status();
    return s.ok() ? *std::move(s) : nullptr;
  }

  std::string dir_;
};

TEST_F(SecurityTest, TlsServesClientsThatTrustItsCa) {
  std::unique_ptr<ServerProcess> server = StartServer(TlsFlags(), Tls());
  ASSERT_NE(server, nullptr);
  std::unique_ptr<client::Client> c = Connect(Tls(), *server);
  ASSERT_TRUE(c->RegisterTemplate(Box()).ok());
  const Scene scene = MakeScene(Similarity(0.8, 10.0, 300.0, 250.0));
  absl::StatusOr<IdentifyResult> found = c->Identify(client::Frame::Pixels(scene.image), {});
  ASSERT_TRUE(found.ok()) << found.status();
  EXPECT_EQ(found->detections.size(), 1u);
  // A client trusting another CA is refused, saying it is the handshake.
  const absl::Status other = HealthOf(Tls("other-ca.pem"), *server);
  EXPECT_EQ(other.code(), absl::StatusCode::kUnavailable);
  EXPECT_TRUE(absl::StrContains(other.message(), "TLS handshake")) << other;
}

TEST_F(SecurityTest, PlaintextAndTlsMismatchesAreNamed) {
  std::unique_ptr<ServerProcess> tls_server = StartServer(TlsFlags(), Tls());
  ASSERT_NE(tls_server, nullptr);
  const absl::Status plaintext = HealthOf({}, *tls_server);
  EXPECT_EQ(plaintext.code(), absl::StatusCode::kUnavailable);
  EXPECT_TRUE(absl::StrContains(plaintext.message(), "uses TLS and this client does not"))
      << plaintext;
  const CliResult cli = RunCli({"template", "list", "--server", tls_server->address()});
  EXPECT_EQ(cli.exit_code, 1);
  EXPECT_TRUE(absl::StrContains(cli.err, "--tls-ca")) << cli.err;

  std::unique_ptr<ServerProcess> plain_server = StartServer({});
  ASSERT_NE(plain_server, nullptr);
  const absl::Status tls = HealthOf(Tls(), *plain_server);
  EXPECT_EQ(tls.code(), absl::StatusCode::kUnavailable);
  EXPECT_TRUE(absl::StrContains(tls.message(), "does not use TLS and this client does")) << tls;
  const CliResult tls_cli =
      RunCli({"health", "--server", plain_server->address()},
             {"IAMRI_TLS_CA=" + Certificates::Get().Path("ca.pem")});
  EXPECT_EQ(tls_cli.exit_code, 1);
  EXPECT_TRUE(absl::StrContains(tls_cli.err, "drop --tls-ca")) << tls_cli.err;
}

TEST_F(SecurityTest, MutualTlsNeedsAClientCertificateOfItsCa) {
  std::vector<std::string> flags = TlsFlags();
  flags.push_back("--tls-client-ca=" + Certificates::Get().Path("ca.pem"));
  std::unique_ptr<ServerProcess> server = StartServer(flags, MutualTls());
  ASSERT_NE(server, nullptr);
  EXPECT_TRUE(HealthOf(MutualTls(), *server).ok());
  for (const client::ClientOptions& refused_client : {Tls(), MutualTls("other-")}) {
    const absl::Status refused = HealthOf(refused_client, *server);
    EXPECT_EQ(refused.code(), absl::StatusCode::kUnavailable) << refused;
    EXPECT_TRUE(absl::StrContains(refused.message(), "requires a client certificate")) << refused;
  }
  // The command line with the client certificate.
  const Certificates& c = Certificates::Get();
  const CliResult cli = RunCli({"template", "list", "--server", server->address(), "--tls-ca",
                                c.Path("ca.pem"), "--tls-cert", c.Path("client.pem"),
                                "--tls-key", c.Path("client.key")});
  EXPECT_EQ(cli.exit_code, 0) << cli.err;
  const CliResult no_cert = RunCli(
      {"template", "list", "--server", server->address(), "--tls-ca", c.Path("ca.pem")});
  EXPECT_EQ(no_cert.exit_code, 1);
}

TEST_F(SecurityTest, SighupReloadsTheCertificateForNewConnections) {
  // The server's files are copies, overwritten with the other CA's server certificate below.
  const Certificates& c = Certificates::Get();
  const std::string cert = dir_ + "/server.pem";
  const std::string key = dir_ + "/server.key";
  std::filesystem::copy_file(c.Path("server.pem"), cert);
  std::filesystem::copy_file(c.Path("server.key"), key);
  std::unique_ptr<ServerProcess> server =
      StartServer({"--tls-cert=" + cert, "--tls-key=" + key}, Tls());
  ASSERT_NE(server, nullptr);
  std::unique_ptr<client::Client> before = Connect(Tls(), *server);
  ASSERT_TRUE(before->ListTemplates().ok());

  // A key that does not belong to the certificate is refused; the old certificate stays.
  std::filesystem::copy_file(c.Path("other-server.key"), key,
                             std::filesystem::copy_options::overwrite_existing);
  server->Signal(SIGHUP);
  std::this_thread::sleep_for(std::chrono::milliseconds(500));
  EXPECT_TRUE(HealthOf(Tls(), *server).ok());
  EXPECT_TRUE(absl::StrContains(FileBytes(ServerProcess::LogPath(dir_ + "/data")),
                                "does not belong to the certificate"));

  std::filesystem::copy_file(c.Path("other-server.pem"), cert,
                             std::filesystem::copy_options::overwrite_existing);
  server->Signal(SIGHUP);
  const auto give_up = std::chrono::steady_clock::now() + kReloadTimeout;
  while (!HealthOf(Tls("other-ca.pem"), *server).ok() &&
         std::chrono::steady_clock::now() < give_up) {
    std::this_thread::sleep_for(std::chrono::milliseconds(100));
  }
  EXPECT_TRUE(HealthOf(Tls("other-ca.pem"), *server).ok());
  EXPECT_FALSE(HealthOf(Tls(), *server).ok());  // New connections get the new certificate.
  EXPECT_TRUE(before->ListTemplates().ok());     // The open connection keeps its own.
}

// Kubernetes' gRPC probes cannot speak TLS: --health-port adds a plaintext port that answers
// health checks and refuses every other call.
TEST_F(SecurityTest, PlaintextHealthPortServesOnlyHealth) {
  const int health_port = PickFreePort();
  std::vector<std::string> flags = TlsFlags();
  flags.push_back(absl::StrCat("--health-port=", health_port));
  std::unique_ptr<ServerProcess> server = StartServer(flags, Tls());
  ASSERT_NE(server, nullptr);
  client::ClientOptions plaintext;
  plaintext.address = absl::StrCat("127.0.0.1:", health_port);
  plaintext.max_attempts = 1;
  plaintext.deadline = absl::Seconds(20);
  absl::StatusOr<std::unique_ptr<client::Client>> probe = client::Client::Connect(plaintext);
  ASSERT_TRUE(probe.ok()) << probe.status();
  absl::StatusOr<client::ServingStatus> serving = (*probe)->Health();
  ASSERT_TRUE(serving.ok()) << serving.status();
  EXPECT_EQ(*serving, client::ServingStatus::kServing);
  const absl::Status listed = (*probe)->ListTemplates().status();
  EXPECT_EQ(listed.code(), absl::StatusCode::kUnauthenticated) << listed;
  EXPECT_TRUE(absl::StrContains(listed.message(), "serves only the health service")) << listed;
  EXPECT_EQ((*probe)->RegisterTemplate(Box()).status().code(),
            absl::StatusCode::kUnauthenticated);
  // The TLS port serves everything as before.
  std::unique_ptr<client::Client> c = Connect(Tls(), *server);
  EXPECT_TRUE(c->RegisterTemplate(Box()).ok());
  EXPECT_TRUE(c->ListTemplates().ok());
  // Without TLS the flag is refused: the gRPC port already serves health in plaintext.
  const CliResult no_tls = RunServerBinary(
      {"--data-dir=" + dir_ + "/c", "--port=0", "--metrics-port=-1", "--health-port=0"});
  EXPECT_NE(no_tls.exit_code, 0);
  EXPECT_TRUE(absl::StrContains(no_tls.err, "a health port is for TLS servers")) << no_tls.err;
}

TEST_F(SecurityTest, BadTlsFilesStopTheStartNamingTheFile) {
  const Certificates& c = Certificates::Get();
  const CliResult mismatched = RunServerBinary(
      {"--data-dir=" + dir_ + "/a", "--port=0", "--metrics-port=-1",
       "--tls-cert=" + c.Path("server.pem"), "--tls-key=" + c.Path("other-server.key")});
  EXPECT_NE(mismatched.exit_code, 0);
  EXPECT_TRUE(absl::StrContains(mismatched.err, c.Path("other-server.key"))) << mismatched.err;
  const CliResult no_key = RunServerBinary({"--data-dir=" + dir_ + "/b", "--port=0",
                                            "--tls-cert=" + c.Path("server.pem")});
  EXPECT_EQ(no_key.exit_code, 2);
  EXPECT_TRUE(absl::StrContains(no_key.err, "key")) << no_key.err;
}

// --- Role tokens ---------------------------------------------------------------------------

class TokenTest : public SecurityTest {
 protected:
  void SetUp() override {
    SecurityTest::SetUp();
    tokens_ = dir_ + "/tokens";
    std::ofstream(tokens_) << "# role sha256 name\n"
                           << "reader " << HexSha256(kReaderToken) << " camera-7\n\n"
                           << "admin " << HexSha256(kAdminToken) << " operator\n";
    // The server refuses a tokens file its group or others may write, whatever the umask.
    std::filesystem::permissions(tokens_, std::filesystem::perms::owner_read |
                                              std::filesystem::perms::owner_write);
  }

  client::ClientOptions As(const std::string& token) {
    client::ClientOptions options = Tls();
    options.token = token;
    return options;
  }

  std::string tokens_;
};

// Every RPC group with no token, an unknown token, a reader's and an admin's.
TEST_F(TokenTest, RolesDecideEveryRpc) {
  std::vector<std::string> flags = TlsFlags();
  flags.push_back("--auth-tokens=" + tokens_);
  flags.push_back("--log-level=debug");
  std::unique_ptr<ServerProcess> server = StartServer(flags, Tls());
  ASSERT_NE(server, nullptr);
  const Scene scene = MakeScene(Similarity(0.8, 10.0, 300.0, 250.0));
  const client::Frame frame = client::Frame::Pixels(scene.image);

  struct Caller {
    std::string token;
    absl::StatusCode read;   // Identify, streams, GetTemplate, ListTemplates, GetModule, ...
    absl::StatusCode write;  // RegisterTemplate, DeleteTemplate, RegisterModule, DeleteModule.
  };
  const Caller callers[] = {
      {"", absl::StatusCode::kUnauthenticated, absl::StatusCode::kUnauthenticated},
      {"not-a-known-token", absl::StatusCode::kUnauthenticated,
       absl::StatusCode::kUnauthenticated},
      {kReaderToken, absl::StatusCode::kOk, absl::StatusCode::kPermissionDenied},
      {kAdminToken, absl::StatusCode::kOk, absl::StatusCode::kOk},
  };
  ASSERT_TRUE(Connect(As(kAdminToken), *server)->RegisterTemplate(Box()).ok());
  client::TemplateSpec face = Box("face");
  face.physical_size = PhysicalSize{120.0, 80.0};
  ASSERT_TRUE(Connect(As(kAdminToken), *server)->RegisterTemplate(face).ok());
  Module module;
  module.id = "m";
  module.faces = {ModuleFace{"front", "face", RigidTransform{}}};
  ASSERT_TRUE(Connect(As(kAdminToken), *server)->RegisterModule(module).ok());
  for (const Caller& caller : callers) {
    SCOPED_TRACE(caller.token.empty() ? "no token" : caller.token);
    std::unique_ptr<client::Client> c = Connect(As(caller.token), *server);
    EXPECT_EQ(c->Identify(frame, {}).status().code(), caller.read);
    EXPECT_EQ(c->GetTemplate("box").status().code(), caller.read);
    EXPECT_EQ(c->ListTemplates().status().code(), caller.read);
    for (const bool batch : {false, true}) {
      absl::StatusOr<std::unique_ptr<client::Stream>> stream =
          batch ? c->OpenBatch({}) : c->OpenStream({});
      ASSERT_TRUE(stream.ok());
      (*stream)->Write(1, frame, {}).IgnoreError();
      (*stream)->WritesDone().IgnoreError();
      int answers = 0;
      while (std::optional<client::FrameOutcome> outcome = (*stream)->Read()) {
        EXPECT_TRUE(outcome->status.ok()) << outcome->status;
        ++answers;
      }
      EXPECT_EQ((*stream)->Finish().code(), caller.read);
      EXPECT_EQ(answers, caller.read == absl::StatusCode::kOk ? 1 : 0);
    }
    EXPECT_EQ(c->RegisterTemplate(Box("box-2")).status().code(), caller.write);
    EXPECT_EQ(c->DeleteTemplate("box-2").code(), caller.write);
    EXPECT_EQ(c->GetModule("m").status().code(), caller.read);
    EXPECT_EQ(c->ListModules().status().code(), caller.read);
    Module other = module;
    other.id = "m-2";
    EXPECT_EQ(c->RegisterModule(other).status().code(), caller.write);
    EXPECT_EQ(c->DeleteModule("m-2").code(), caller.write);
    // Health stays open to everyone.
    EXPECT_TRUE(HealthOf(As(caller.token), *server).ok());
  }
  const absl::Status denied = Connect(As(kReaderToken), *server)->DeleteTemplate("box");
  EXPECT_TRUE(absl::StrContains(denied.message(), "camera-7")) << denied;
  EXPECT_TRUE(absl::StrContains(denied.message(), "needs admin")) << denied;

  server->Stop();
  const std::string log = FileBytes(ServerProcess::LogPath(dir_ + "/data"));
  EXPECT_TRUE(absl::StrContains(log, "operator"));  // Calls are logged with the token's name,
  EXPECT_FALSE(absl::StrContains(log, kReaderToken));  // never with the token.
  EXPECT_FALSE(absl::StrContains(log, kAdminToken));
  EXPECT_FALSE(absl::StrContains(log, "not-a-known-token"));
}

TEST_F(TokenTest, CommandLineTakesTheTokenFromFileOrEnvironment) {
  std::unique_ptr<ServerProcess> server = StartServer({"--auth-tokens=" + tokens_});
  ASSERT_NE(server, nullptr);
  const std::string token_file = dir_ + "/admin.token";
  std::ofstream(token_file) << kAdminToken << "\n";
  const std::string box = DataPath("box.png");
  const CliResult none = RunCli({"template", "list", "--server", server->address()});
  EXPECT_EQ(none.exit_code, 1);
  EXPECT_TRUE(absl::StrContains(none.err, "IAMRI_TOKEN")) << none.err;
  // The status code's name beside the message (issue 36 item 4).
  EXPECT_TRUE(absl::StrContains(none.err, "template list: UNAUTHENTICATED: ")) << none.err;
  const CliResult reader_add =
      RunCli({"template", "add", "box", box, "--server", server->address()},
             {absl::StrCat("IAMRI_TOKEN=", kReaderToken)});
  EXPECT_EQ(reader_add.exit_code, 1);
  EXPECT_TRUE(absl::StrContains(reader_add.err, "needs admin")) << reader_add.err;
  EXPECT_TRUE(absl::StrContains(reader_add.err, ": PERMISSION_DENIED: ")) << reader_add.err;
  const CliResult admin_add = RunCli(
      {"template", "add", "box", box, "--server", server->address(), "--token-file", token_file});
  EXPECT_EQ(admin_add.exit_code, 0) << admin_add.err;
  const CliResult reader_list = RunCli({"template", "list", "--server", server->address()},
                                       {absl::StrCat("IAMRI_TOKEN=", kReaderToken)});
  EXPECT_EQ(reader_list.exit_code, 0) << reader_list.err;
  EXPECT_TRUE(absl::StrContains(reader_list.out, "box"));
  EXPECT_EQ(RunCli({"health", "--server", server->address()}).exit_code, 0);
}

TEST_F(TokenTest, MalformedTokensFileStopsTheStartNamingTheLine) {
  const std::string bad = dir_ + "/bad-tokens";
  std::ofstream(bad) << "admin " << HexSha256(kAdminToken) << "\n"
                     << "reader 1234\n";
  const CliResult result = RunServerBinary(
      {"--data-dir=" + dir_ + "/a", "--port=0", "--metrics-port=-1", "--auth-tokens=" + bad});
  EXPECT_NE(result.exit_code, 0);
  EXPECT_TRUE(absl::StrContains(result.err, bad + " line 2")) << result.err;
}

TEST_F(TokenTest, SighupReloadsTheTokens) {
  std::unique_ptr<ServerProcess> server = StartServer({"--auth-tokens=" + tokens_});
  ASSERT_NE(server, nullptr);
  client::ClientOptions reader;
  reader.token = kReaderToken;
  ASSERT_TRUE(Connect(reader, *server)->ListTemplates().ok());
  std::ofstream(tokens_) << "admin " << HexSha256(kAdminToken) << "\n";
  server->Signal(SIGHUP);
  const auto give_up = std::chrono::steady_clock::now() + kReloadTimeout;
  std::unique_ptr<client::Client> c = Connect(reader, *server);
  while (c->ListTemplates().ok() && std::chrono::steady_clock::now() < give_up) {
    std::this_thread::sleep_for(std::chrono::milliseconds(50));
  }
  EXPECT_EQ(c->ListTemplates().status().code(), absl::StatusCode::kUnauthenticated);
}

// A SIGHUP whose TLS files fail their check still reloads the tokens: a revoked token is
// refused; the log names the failing file and says the TLS files were kept.
TEST_F(TokenTest, SighupRevokesATokenWhenTheTlsFilesFail) {
  const Certificates& c = Certificates::Get();
  const std::string cert = dir_ + "/server.pem";
  const std::string key = dir_ + "/server.key";
  std::filesystem::copy_file(c.Path("server.pem"), cert);
  std::filesystem::copy_file(c.Path("server.key"), key);
  std::unique_ptr<ServerProcess> server =
      StartServer({"--tls-cert=" + cert, "--tls-key=" + key, "--auth-tokens=" + tokens_,
                   "--log-level=info"},
                  Tls());
  ASSERT_NE(server, nullptr);
  ASSERT_TRUE(Connect(As(kReaderToken), *server)->ListTemplates().ok());
  // The reader's line removed, and a key of another certificate.
  std::ofstream(tokens_) << "admin " << HexSha256(kAdminToken) << " operator\n";
  std::filesystem::copy_file(c.Path("other-server.key"), key,
                             std::filesystem::copy_options::overwrite_existing);
  server->Signal(SIGHUP);
  const auto give_up = std::chrono::steady_clock::now() + kReloadTimeout;
  std::unique_ptr<client::Client> reader = Connect(As(kReaderToken), *server);
  while (reader->ListTemplates().ok() && std::chrono::steady_clock::now() < give_up) {
    std::this_thread::sleep_for(std::chrono::milliseconds(50));
  }
  EXPECT_EQ(reader->ListTemplates().status().code(), absl::StatusCode::kUnauthenticated);
  // The old certificate still serves new connections; the admin's token still works.
  EXPECT_TRUE(Connect(As(kAdminToken), *server)->ListTemplates().ok());
  server->Stop();
  const std::string log = FileBytes(ServerProcess::LogPath(dir_ + "/data"));
  EXPECT_TRUE(absl::StrContains(log, "reloaded 1 tokens")) << log;
  EXPECT_TRUE(absl::StrContains(log, "TLS files kept as they were")) << log;
  EXPECT_TRUE(absl::StrContains(log, key + " does not belong")) << log;
}

// A tokens file others may write is refused at start (anyone could make themselves admin); one
// others may read gets a warning.
TEST_F(TokenTest, TokensFileOthersMayWriteIsRefused) {
  std::filesystem::permissions(tokens_, std::filesystem::perms::others_write,
                               std::filesystem::perm_options::add);
  const CliResult refused = RunServerBinary({"--data-dir=" + dir_ + "/a", "--port=0",
                                             "--metrics-port=-1", "--auth-tokens=" + tokens_});
  EXPECT_EQ(refused.exit_code, 1);
  EXPECT_TRUE(absl::StrContains(refused.err, "chmod go-w the tokens file " + tokens_))
      << refused.err;

  std::filesystem::permissions(tokens_, std::filesystem::perms::owner_read |
                                            std::filesystem::perms::owner_write |
                                            std::filesystem::perms::others_read);
  std::unique_ptr<ServerProcess> server =
      StartServer({"--auth-tokens=" + tokens_, "--log-level=info"});
  ASSERT_NE(server, nullptr);
  server->Stop();
  const std::string log = FileBytes(ServerProcess::LogPath(dir_ + "/data"));
  EXPECT_TRUE(absl::StrContains(log, "may be read by every user")) << log;
}

}  // namespace
}  // namespace iamri::testing
