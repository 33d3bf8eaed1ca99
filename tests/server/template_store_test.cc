// The store conformance suite: every TemplateStore behaves the same, whether SQLite (one
// server) or PostgreSQL (a real throwaway cluster, several replicas). Then what only one of them
// has: SQLite's schema migration, PostgreSQL's change notices and reconnection.
#include <gtest/gtest.h>
#include <sqlite3.h>
#include <sys/resource.h>

#include <algorithm>
#include <csignal>
#include <filesystem>
#include <fstream>
#include <functional>
#include <map>
#include <thread>

#include "absl/strings/str_cat.h"
#include "absl/time/clock.h"
#include "core/identifier.h"
#include "server/store/postgres_template_store.h"
#include "server/store/sqlite_template_store.h"
#include "server/store/template_registry.h"
#include "server/store/template_sync.h"
#include "tests/client/test_support.h"
#include "tests/server/test_util.h"

namespace iamri::server::testing {
namespace {

// One cluster for the whole test program, started on first use.
iamri::testing::PostgresCluster* Cluster() {
  static iamri::testing::PostgresCluster* cluster = [] {
    absl::StatusOr<std::unique_ptr<iamri::testing::PostgresCluster>> started =
        iamri::testing::PostgresCluster::Start();
    EXPECT_TRUE(started.ok()) << started.status();
    return started.ok() ? started->release() : nullptr;
  }();
  return cluster;
}

// Stops the cluster when the program ends.
class ClusterEnvironment : public ::testing::Environment {
 public:
  void TearDown() override { delete Cluster(); }
};
const ::testing::Environment* const kEnvironment =
    ::testing::AddGlobalTestEnvironment(new ClusterEnvironment);

// A fresh store of one kind, and raw SQL access beside the store to damage it.
class Backend {
 public:
  virtual ~Backend() = default;
  virtual absl::StatusOr<std::unique_ptr<TemplateStore>> Open() = 0;
  virtual void Exec(const std::string& sql) = 0;
  // SQL that replaces the image of `id` by `png` (a valid image) without its checksum.
  virtual std::string ReplaceImageSql(const std::string& id, const std::string& png) = 0;
  virtual std::string SetSchemaVersionSql(int version) = 0;
};

std::string Hex(const std::string& bytes) {
  static constexpr char kDigits[] = "0123456789abcdef";
  std::string out;
  for (unsigned char c : bytes) {
    out.push_back(kDigits[c >> 4]);
    out.push_back(kDigits[c & 15]);
  }
  return out;
}

class SqliteBackend : public Backend {
 public:
  SqliteBackend() : path_(MakeTempDir("store") + "/sub/templates.db") {}
  absl::StatusOr<std::unique_ptr<TemplateStore>> Open() override {
    return OpenTemplateStore("sqlite:" + path_, "");
  }
  void Exec(const std::string& sql) override {
    sqlite3* db = nullptr;
    ASSERT_EQ(sqlite3_open(path_.c_str(), &db), SQLITE_OK);
    EXPECT_EQ(sqlite3_exec(db, sql.c_str(), nullptr, nullptr, nullptr), SQLITE_OK) << sql;
    sqlite3_close(db);
  }
  std::string ReplaceImageSql(const std::string& id, const std::string& png) override {
    return absl::StrCat("UPDATE templates SET image_png = X'", Hex(png), "' WHERE id = '", id,
                        "'");
  }
  std::string SetSchemaVersionSql(int version) override {
    return absl::StrCat("PRAGMA user_version = ", version);
  }

 private:
  const std::string path_;
};

class PostgresBackend : public Backend {
 public:
  PostgresBackend() {
    static int databases = 0;
    if (Cluster() == nullptr) return;
    database_ = absl::StrCat("t", databases++);
    absl::StatusOr<std::string> uri = Cluster()->CreateDatabase(database_);
    EXPECT_TRUE(uri.ok()) << uri.status();
    if (uri.ok()) uri_ = *uri;
  }
  absl::StatusOr<std::unique_ptr<TemplateStore>> Open() override {
    if (uri_.empty()) return absl::FailedPreconditionError("no PostgreSQL cluster");
    return OpenTemplateStore(uri_, "");
  }
  void Exec(const std::string& sql) override {
    const absl::Status status = Cluster()->Execute(database_, sql);
    EXPECT_TRUE(status.ok()) << status;
  }
  std::string ReplaceImageSql(const std::string& id, const std::string& png) override {
    return absl::StrCat("UPDATE templates SET image_png = '\\x", Hex(png), "'::bytea WHERE id = '",
                        id, "'");
  }
  std::string SetSchemaVersionSql(int version) override {
    return absl::StrCat("UPDATE schema_version SET version = ", version);
  }

 private:
  std::string database_;
  std::string uri_;
};

StoredTemplate Sample(const std::string& id) {
  StoredTemplate t;
  t.id = id;
  t.display_name = "CRM module " + id;
  t.image_png = EncodePng(LoadGray("box.png"));
  t.outline = {{0.5, 1.25}, {300, 2}, {310, 220}, {3, 200.75}};
  t.physical_size = PhysicalSize{120.0, 82.5};
  t.registered_unix_ms = 1234567;
  return t;
}

class StoreConformanceTest : public ::testing::TestWithParam<std::string> {
 protected:
  void SetUp() override {
    if (GetParam() == "sqlite") {
      backend_ = std::make_unique<SqliteBackend>();
    } else {
      backend_ = std::make_unique<PostgresBackend>();
    }
    absl::StatusOr<std::unique_ptr<TemplateStore>> store = backend_->Open();
    ASSERT_TRUE(store.ok()) << store.status();
    store_ = *std::move(store);
  }

  std::unique_ptr<Backend> backend_;
  std::unique_ptr<TemplateStore> store_;
};

TEST_P(StoreConformanceTest, PutGetLoadAllKeepEveryField) {
  StoredTemplate t = Sample("crm-1");
  StoredTemplate plain = Sample("crm-0");
  plain.outline.clear();
  plain.physical_size.reset();
  ASSERT_TRUE(store_->Put(t, false).ok());
  ASSERT_TRUE(store_->Put(plain, false).ok());
  absl::StatusOr<std::vector<StoredTemplate>> all = store_->LoadAll();
  ASSERT_TRUE(all.ok()) << all.status();
  ASSERT_EQ(all->size(), 2u);
  EXPECT_EQ((*all)[0].id, "crm-0");  // Ordered by id.
  EXPECT_TRUE((*all)[0].outline.empty());
  EXPECT_FALSE((*all)[0].physical_size.has_value());
  absl::StatusOr<StoredTemplate> back = store_->Get("crm-1");
  ASSERT_TRUE(back.ok()) << back.status();
  EXPECT_EQ(back->display_name, t.display_name);
  EXPECT_EQ(back->version, 1);
  EXPECT_EQ(back->image_png, t.image_png);
  EXPECT_EQ(back->outline, t.outline);
  ASSERT_TRUE(back->physical_size.has_value());
  EXPECT_EQ(back->physical_size->width_mm, 120.0);
  EXPECT_EQ(back->physical_size->height_mm, 82.5);
  EXPECT_EQ(back->registered_unix_ms, 1234567);
  EXPECT_EQ(back->revision, (*all)[1].revision);
  EXPECT_EQ(store_->Get("crm-9").status().code(), absl::StatusCode::kNotFound);
}

TEST_P(StoreConformanceTest, VersionsAndRevisionsAreAssignedByTheStore) {
  StoredTemplate t = Sample("crm-1");
  t.version = 7;  // Ignored.
  absl::StatusOr<StoredVersion> first = store_->Put(t, false);
  ASSERT_TRUE(first.ok()) << first.status();
  EXPECT_EQ(first->version, 1);
  absl::StatusOr<StoredVersion> taken = store_->Put(t, false);
  EXPECT_EQ(taken.status().code(), absl::StatusCode::kAlreadyExists);
  EXPECT_NE(taken.status().message().find("version 1"), std::string::npos) << taken.status();
  t.display_name = "replaced";
  absl::StatusOr<StoredVersion> second = store_->Put(t, true);
  ASSERT_TRUE(second.ok()) << second.status();
  EXPECT_EQ(second->version, 2);
  EXPECT_GT(second->revision, first->revision);
  EXPECT_EQ(store_->Get("crm-1")->display_name, "replaced");
  // Deleted and registered again: version 1, a revision never seen before.
  ASSERT_TRUE(store_->Delete("crm-1").ok());
  absl::StatusOr<StoredVersion> again = store_->Put(t, false);
  ASSERT_TRUE(again.ok()) << again.status();
  EXPECT_EQ(again->version, 1);
  EXPECT_GT(again->revision, second->revision);
  ASSERT_TRUE(store_->Put(Sample("a-0"), false).ok());
  absl::StatusOr<std::vector<StoredRevision>> revisions = store_->ListRevisions();
  ASSERT_TRUE(revisions.ok()) << revisions.status();
  ASSERT_EQ(revisions->size(), 2u);
  EXPECT_EQ((*revisions)[0].id, "a-0");
  EXPECT_GT((*revisions)[0].revision, again->revision);
  EXPECT_EQ((*revisions)[1].id, "crm-1");
  EXPECT_EQ((*revisions)[1].revision, again->revision);
}

TEST_P(StoreConformanceTest, DeleteOfAnUnknownIdIsNotFound) {
  ASSERT_TRUE(store_->Put(Sample("crm-1"), false).ok());
  EXPECT_TRUE(store_->Delete("crm-1").ok());
  EXPECT_EQ(store_->Delete("crm-1").code(), absl::StatusCode::kNotFound);
  EXPECT_TRUE(store_->LoadAll()->empty());
}

TEST_P(StoreConformanceTest, ChangesPersistAcrossReopening) {
  ASSERT_TRUE(store_->Put(Sample("crm-1"), false).ok());
  ASSERT_TRUE(store_->Put(Sample("crm-1"), true).ok());
  ASSERT_TRUE(store_->Close().ok());
  EXPECT_EQ(store_->LoadAll().status().code(), absl::StatusCode::kFailedPrecondition);
  EXPECT_EQ(store_->Put(Sample("x"), false).status().code(),
            absl::StatusCode::kFailedPrecondition);
  absl::StatusOr<std::unique_ptr<TemplateStore>> reopened = backend_->Open();
  ASSERT_TRUE(reopened.ok()) << reopened.status();
  absl::StatusOr<StoredTemplate> back = (*reopened)->Get("crm-1");
  ASSERT_TRUE(back.ok()) << back.status();
  EXPECT_EQ(back->version, 2);
}

TEST_P(StoreConformanceTest, AlteredImageIsDataLossNamingTheRow) {
  ASSERT_TRUE(store_->Put(Sample("crm-1"), false).ok());
  ASSERT_TRUE(store_->Put(Sample("crm-2"), false).ok());
  // Still a valid PNG, but not the stored one: only the checksum can tell. (Small: psql takes
  // the statement as one argument.)
  backend_->Exec(backend_->ReplaceImageSql(
      "crm-2", EncodePng(LoadGray("box_in_scene.png")(cv::Rect(0, 0, 40, 30)))));
  for (const absl::Status& status : {store_->LoadAll().status(), store_->Get("crm-2").status()}) {
    EXPECT_EQ(status.code(), absl::StatusCode::kDataLoss) << status;
    EXPECT_NE(status.message().find(store_->name()), std::string::npos) << status;
    EXPECT_NE(status.message().find("crm-2"), std::string::npos) << status;
    EXPECT_NE(status.message().find("CRC-32"), std::string::npos) << status;
  }
  EXPECT_TRUE(store_->Get("crm-1").ok());
}

TEST_P(StoreConformanceTest, NewerSchemaIsRefused) {
  ASSERT_TRUE(store_->Close().ok());
  backend_->Exec(backend_->SetSchemaVersionSql(99));
  absl::StatusOr<std::unique_ptr<TemplateStore>> reopened = backend_->Open();
  EXPECT_EQ(reopened.status().code(), absl::StatusCode::kFailedPrecondition) << reopened.status();
  EXPECT_NE(reopened.status().message().find("99"), std::string::npos);
}

TEST_P(StoreConformanceTest, ConcurrentWritersLoseNothing) {
  constexpr int kThreads = 4;
  constexpr int kPutsPerThread = 8;
  std::vector<std::thread> threads;
  for (int w = 0; w < kThreads; ++w) {
    threads.emplace_back([&, w] {
      StoredTemplate t = Sample("shared");
      t.image_png = EncodePng(LoadGray("box.png")(cv::Rect(0, 0, 100 + w, 100)));
      for (int i = 0; i < kPutsPerThread; ++i) {
        EXPECT_TRUE(store_->Put(t, true).ok());
        StoredTemplate own = t;
        own.id = absl::StrCat("own-", w, "-", i);
        EXPECT_TRUE(store_->Put(own, false).ok());
      }
    });
  }
  for (std::thread& t : threads) t.join();
  absl::StatusOr<std::vector<StoredTemplate>> all = store_->LoadAll();
  ASSERT_TRUE(all.ok()) << all.status();
  EXPECT_EQ(all->size(), 1u + kThreads * kPutsPerThread);
  EXPECT_EQ(store_->Get("shared")->version, kThreads * kPutsPerThread);
}

TEST_P(StoreConformanceTest, OnlySharedStoresReportChanges) {
  if (!store_->shared()) {
    EXPECT_EQ(store_->WaitForChanges(absl::Milliseconds(1)).status().code(),
              absl::StatusCode::kUnimplemented);
    return;
  }
  // A second server on the same database sees this one's changes, and the other way round.
  absl::StatusOr<std::unique_ptr<TemplateStore>> other = backend_->Open();
  ASSERT_TRUE(other.ok()) << other.status();
  ASSERT_TRUE(store_->Put(Sample("crm-1"), false).ok());
  std::vector<std::string> seen;
  for (int i = 0; i < 10 && seen.empty(); ++i) {
    absl::StatusOr<StoreChanges> changes = (*other)->WaitForChanges(absl::Milliseconds(500));
    ASSERT_TRUE(changes.ok()) << changes.status();
    seen = changes->ids;
  }
  EXPECT_EQ(seen, std::vector<std::string>{"crm-1"});
  ASSERT_TRUE((*other)->Delete("crm-1").ok());
  seen.clear();
  for (int i = 0; i < 10 && seen.size() < 2; ++i) {
    absl::StatusOr<StoreChanges> changes = store_->WaitForChanges(absl::Milliseconds(500));
    ASSERT_TRUE(changes.ok()) << changes.status();
    for (const std::string& id : changes->ids) seen.push_back(id);
  }
  // Its own Put and the other's Delete.
  EXPECT_EQ(seen, (std::vector<std::string>{"crm-1", "crm-1"}));
}

// A module of two faces on templates "m.front" and "m.top" (stored by the caller).
Module SampleModule(const std::string& id) {
  Module m;
  m.id = id;
  m.display_name = "CRM module " + id;
  m.registered_unix_ms = 7654321;
  ModuleFace front;
  front.id = "front";
  front.template_id = "m.front";
  front.placement.rotation = cv::Matx33d(1, 0, 0, 0, 0, -1, 0, 1, 0);
  front.placement.translation_mm = cv::Vec3d(0, -135, 0.25);
  ModuleFace top;
  top.id = "top";
  top.template_id = "m.top";
  top.placement.rotation = cv::Matx33d(1, 0, 0, 0, -1, 0, 0, 0, -1);
  top.placement.translation_mm = cv::Vec3d(0, 0, 90);
  m.faces = {front, top};
  return m;
}

TEST_P(StoreConformanceTest, ModulesKeepEveryFieldAndTheirFacesOrder) {
  ASSERT_TRUE(store_->Put(Sample("m.front"), false).ok());
  ASSERT_TRUE(store_->Put(Sample("m.top"), false).ok());
  Module m = SampleModule("crm-7");
  m.version = 9;  // Ignored.
  absl::StatusOr<StoredVersion> first = store_->PutModule(m, false);
  ASSERT_TRUE(first.ok()) << first.status();
  EXPECT_EQ(first->version, 1);
  std::swap(m.faces[0], m.faces[1]);
  ASSERT_TRUE(store_->PutModule(SampleModule("crm-1"), false).ok());
  absl::StatusOr<StoredVersion> taken = store_->PutModule(m, false);
  EXPECT_EQ(taken.status().code(), absl::StatusCode::kAlreadyExists) << taken.status();
  EXPECT_NE(taken.status().message().find("version 1"), std::string::npos) << taken.status();
  absl::StatusOr<StoredVersion> second = store_->PutModule(m, true);
  ASSERT_TRUE(second.ok()) << second.status();
  EXPECT_EQ(second->version, 2);
  EXPECT_GT(second->revision, first->revision);

  absl::StatusOr<StoredModule> back = store_->GetModule("crm-7");
  ASSERT_TRUE(back.ok()) << back.status();
  EXPECT_EQ(back->module.display_name, m.display_name);
  EXPECT_EQ(back->module.version, 2);
  EXPECT_EQ(back->module.registered_unix_ms, 7654321);
  EXPECT_EQ(back->revision, second->revision);
  ASSERT_EQ(back->module.faces.size(), 2u);
  for (size_t i = 0; i < 2; ++i) {
    EXPECT_EQ(back->module.faces[i].id, m.faces[i].id);
    EXPECT_EQ(back->module.faces[i].template_id, m.faces[i].template_id);
    EXPECT_EQ(back->module.faces[i].placement.rotation, m.faces[i].placement.rotation);
    EXPECT_EQ(back->module.faces[i].placement.translation_mm,
              m.faces[i].placement.translation_mm);
  }
  absl::StatusOr<std::vector<StoredModule>> all = store_->LoadModules();
  ASSERT_TRUE(all.ok()) << all.status();
  ASSERT_EQ(all->size(), 2u);
  EXPECT_EQ((*all)[0].module.id, "crm-1");  // Ordered by id.
  EXPECT_EQ((*all)[0].module.faces.front().id, "front");
  EXPECT_EQ((*all)[1].module.faces.front().id, "top");
  absl::StatusOr<std::vector<StoredRevision>> revisions = store_->ListModuleRevisions();
  ASSERT_TRUE(revisions.ok()) << revisions.status();
  ASSERT_EQ(revisions->size(), 2u);
  EXPECT_EQ((*revisions)[1].id, "crm-7");
  EXPECT_EQ((*revisions)[1].revision, second->revision);
  EXPECT_EQ(store_->GetModule("crm-9").status().code(), absl::StatusCode::kNotFound);

  // Persisted.
  ASSERT_TRUE(store_->Close().ok());
  absl::StatusOr<std::unique_ptr<TemplateStore>> reopened = backend_->Open();
  ASSERT_TRUE(reopened.ok()) << reopened.status();
  EXPECT_EQ((*reopened)->GetModule("crm-7")->module.faces.size(), 2u);
}

TEST_P(StoreConformanceTest, ModuleFacesNeedStoredTemplatesWhichStayWhileUsed) {
  ASSERT_TRUE(store_->Put(Sample("m.front"), false).ok());
  // "m.top" is not stored: the module is refused, nothing of it kept.
  absl::StatusOr<StoredVersion> refused = store_->PutModule(SampleModule("crm-7"), false);
  EXPECT_EQ(refused.status().code(), absl::StatusCode::kFailedPrecondition) << refused.status();
  EXPECT_NE(refused.status().message().find("m.top"), std::string::npos) << refused.status();
  EXPECT_TRUE(store_->LoadModules()->empty());
  ASSERT_TRUE(store_->Put(Sample("m.top"), false).ok());
  ASSERT_TRUE(store_->PutModule(SampleModule("crm-7"), false).ok());
  // A face's template can be replaced, not deleted.
  EXPECT_TRUE(store_->Put(Sample("m.top"), true).ok());
  const absl::Status in_use = store_->Delete("m.top");
  EXPECT_EQ(in_use.code(), absl::StatusCode::kFailedPrecondition) << in_use;
  EXPECT_NE(in_use.message().find("crm-7"), std::string::npos) << in_use;
  EXPECT_TRUE(store_->Get("m.top").ok());
  // Deleting the module frees its templates and keeps them.
  ASSERT_TRUE(store_->DeleteModule("crm-7").ok());
  EXPECT_EQ(store_->DeleteModule("crm-7").code(), absl::StatusCode::kNotFound);
  EXPECT_EQ(store_->GetModule("crm-7").status().code(), absl::StatusCode::kNotFound);
  EXPECT_EQ(store_->LoadAll()->size(), 2u);
  EXPECT_TRUE(store_->Delete("m.top").ok());
  // Registered again: version 1.
  ASSERT_TRUE(store_->Put(Sample("m.top"), false).ok());
  absl::StatusOr<StoredVersion> again = store_->PutModule(SampleModule("crm-7"), false);
  ASSERT_TRUE(again.ok()) << again.status();
  EXPECT_EQ(again->version, 1);
}

TEST_P(StoreConformanceTest, SharedStoresReportModuleChangesApartFromTemplates) {
  if (!store_->shared()) return;
  absl::StatusOr<std::unique_ptr<TemplateStore>> other = backend_->Open();
  ASSERT_TRUE(other.ok()) << other.status();
  ASSERT_TRUE(store_->Put(Sample("m.front"), false).ok());
  ASSERT_TRUE(store_->Put(Sample("m.top"), false).ok());
  ASSERT_TRUE(store_->PutModule(SampleModule("crm-7"), false).ok());
  ASSERT_TRUE(store_->DeleteModule("crm-7").ok());
  std::vector<std::string> templates;
  std::vector<std::string> modules;
  for (int i = 0; i < 10 && (templates.size() < 2 || modules.size() < 2); ++i) {
    absl::StatusOr<StoreChanges> changes = (*other)->WaitForChanges(absl::Milliseconds(500));
    ASSERT_TRUE(changes.ok()) << changes.status();
    templates.insert(templates.end(), changes->ids.begin(), changes->ids.end());
    modules.insert(modules.end(), changes->module_ids.begin(), changes->module_ids.end());
  }
  EXPECT_EQ(templates, (std::vector<std::string>{"m.front", "m.top"}));
  EXPECT_EQ(modules, (std::vector<std::string>{"crm-7", "crm-7"}));
}

INSTANTIATE_TEST_SUITE_P(Stores, StoreConformanceTest, ::testing::Values("sqlite", "postgresql"),
                         [](const ::testing::TestParamInfo<std::string>& info) {
                           return info.param;
                         });

TEST(SqliteTemplateStoreTest, MigratesVersion1Files) {
  const std::string dir = MakeTempDir("migrate");
  const std::string png = EncodePng(LoadGray("box.png"));
  {
    sqlite3* db = nullptr;
    ASSERT_EQ(sqlite3_open((dir + "/" + SqliteTemplateStore::kFileName).c_str(), &db), SQLITE_OK);
    const std::string sql = absl::StrCat(
        "CREATE TABLE templates (id TEXT PRIMARY KEY NOT NULL, display_name TEXT NOT NULL, "
        "version INTEGER NOT NULL, image_png BLOB NOT NULL, outline BLOB NOT NULL, width_mm "
        "REAL, height_mm REAL, registered_unix_ms INTEGER NOT NULL);"
        "INSERT INTO templates VALUES ('old', 'from v1', 3, X'",
        Hex(png), "', X'', NULL, NULL, 42); PRAGMA user_version = 1;");
    ASSERT_EQ(sqlite3_exec(db, sql.c_str(), nullptr, nullptr, nullptr), SQLITE_OK);
    sqlite3_close(db);
  }
  absl::StatusOr<std::unique_ptr<TemplateStore>> store = OpenTemplateStore("", dir);
  ASSERT_TRUE(store.ok()) << store.status();
  absl::StatusOr<StoredTemplate> old = (*store)->Get("old");
  ASSERT_TRUE(old.ok()) << old.status();
  EXPECT_EQ(old->version, 3);
  EXPECT_EQ(old->image_png, png);
  absl::StatusOr<StoredVersion> next = (*store)->Put(Sample("new"), false);
  ASSERT_TRUE(next.ok()) << next.status();
  EXPECT_GT(next->revision, old->revision);
}

// A version 2 file (templates only) gains the module tables and keeps its templates.
TEST(SqliteTemplateStoreTest, MigratesVersion2FilesToModules) {
  const std::string dir = MakeTempDir("migrate2");
  const std::string png = EncodePng(LoadGray("box.png"));
  {
    sqlite3* db = nullptr;
    ASSERT_EQ(sqlite3_open((dir + "/" + SqliteTemplateStore::kFileName).c_str(), &db), SQLITE_OK);
    const std::string sql = absl::StrCat(
        "CREATE TABLE templates (id TEXT PRIMARY KEY NOT NULL, display_name TEXT NOT NULL, "
        "version INTEGER NOT NULL, image_png BLOB NOT NULL, outline BLOB NOT NULL, width_mm "
        "REAL, height_mm REAL, registered_unix_ms INTEGER NOT NULL, revision INTEGER NOT NULL "
        "DEFAULT 0, image_crc32 INTEGER);"
        "CREATE TABLE store_meta (last_revision INTEGER NOT NULL);"
        "INSERT INTO store_meta VALUES (5);"
        "INSERT INTO templates VALUES ('m.front', 'v2', 2, X'",
        Hex(png), "', X'', 10, 20, 42, 4, ", ImageChecksum(png),
        "); INSERT INTO templates VALUES ('m.top', 'v2', 1, X'", Hex(png),
        "', X'', 10, 20, 42, 5, ", ImageChecksum(png), "); PRAGMA user_version = 2;");
    ASSERT_EQ(sqlite3_exec(db, sql.c_str(), nullptr, nullptr, nullptr), SQLITE_OK);
    sqlite3_close(db);
  }
  absl::StatusOr<std::unique_ptr<TemplateStore>> store = OpenTemplateStore("", dir);
  ASSERT_TRUE(store.ok()) << store.status();
  EXPECT_EQ((*store)->LoadAll()->size(), 2u);
  EXPECT_TRUE((*store)->LoadModules()->empty());
  absl::StatusOr<StoredVersion> put = (*store)->PutModule(SampleModule("crm-7"), false);
  ASSERT_TRUE(put.ok()) << put.status();
  EXPECT_EQ(put->revision, 6);  // The one counter goes on.
  EXPECT_EQ((*store)->Delete("m.top").code(), absl::StatusCode::kFailedPrecondition);
}

// Probe: a failed SQLite COMMIT was never rolled back, so every later registration failed until
// a restart. The file size limit (RLIMIT_FSIZE) makes the COMMIT's write fail; the next write
// must succeed.
TEST(SqliteTemplateStoreTest, FailedCommitIsRolledBackAndTheStoreGoesOn) {
  const std::string dir = MakeTempDir("commit");
  absl::StatusOr<std::unique_ptr<TemplateStore>> store = OpenTemplateStore("", dir);
  ASSERT_TRUE(store.ok()) << store.status();
  ASSERT_TRUE((*store)->Put(Sample("first"), false).ok());
  uintmax_t largest = 0;
  for (const auto& entry : std::filesystem::directory_iterator(dir)) {
    largest = std::max(largest, entry.file_size());
  }
  StoredTemplate big = Sample("big");
  cv::Mat noise(700, 700, CV_8UC1);
  cv::randu(noise, 0, 256);
  big.image_png = EncodePng(noise);
  ASSERT_GT(big.image_png.size(), largest + 65536);
  std::signal(SIGXFSZ, SIG_IGN);  // Writes beyond the limit fail instead of killing the process.
  rlimit saved{};
  ASSERT_EQ(getrlimit(RLIMIT_FSIZE, &saved), 0);
  rlimit limited = saved;
  limited.rlim_cur = largest + 4096;
  ASSERT_EQ(setrlimit(RLIMIT_FSIZE, &limited), 0);
  const absl::StatusOr<StoredVersion> refused = (*store)->Put(big, false);
  ASSERT_EQ(setrlimit(RLIMIT_FSIZE, &saved), 0);
  EXPECT_FALSE(refused.ok());
  EXPECT_NE(refused.status().message().find(dir), std::string::npos) << refused.status();
  const absl::StatusOr<StoredVersion> stored = (*store)->Put(big, false);
  EXPECT_TRUE(stored.ok()) << stored.status();
  absl::StatusOr<std::vector<StoredTemplate>> all = (*store)->LoadAll();
  ASSERT_TRUE(all.ok()) << all.status();
  EXPECT_EQ(all->size(), 2u);
}

// Probe: a zero-length store file started the server on an empty store.
TEST(SqliteTemplateStoreTest, EmptyFileIsRefusedNamingIt) {
  const std::string dir = MakeTempDir("empty");
  const std::string path = dir + "/" + SqliteTemplateStore::kFileName;
  std::ofstream(path).close();
  const absl::StatusOr<std::unique_ptr<TemplateStore>> store = OpenTemplateStore("", dir);
  EXPECT_EQ(store.status().code(), absl::StatusCode::kDataLoss) << store.status();
  EXPECT_NE(store.status().message().find(path), std::string::npos) << store.status();
  EXPECT_EQ(std::filesystem::file_size(path), 0u);  // Left as it was.
}

TEST(TemplateStoreTest, UnknownSchemeIsRefused) {
  EXPECT_EQ(OpenTemplateStore("mysql://x", "").status().code(),
            absl::StatusCode::kInvalidArgument);
  EXPECT_EQ(OpenTemplateStore("sqlite:", "").status().code(), absl::StatusCode::kInvalidArgument);
}

TEST(PostgresTemplateStoreTest, ReplicasMigrateTogetherOnce) {
  PostgresBackend backend;
  std::vector<std::thread> threads;
  for (int i = 0; i < 3; ++i) {
    threads.emplace_back([&] {
      absl::StatusOr<std::unique_ptr<TemplateStore>> store = backend.Open();
      EXPECT_TRUE(store.ok()) << store.status();
    });
  }
  for (std::thread& t : threads) t.join();
}

TEST(PostgresTemplateStoreTest, UnreachableDatabaseIsUnavailableWithoutPassword) {
  const std::string uri = absl::StrCat("postgresql://iamri:secret@127.0.0.1:",
                                       iamri::testing::PickFreePort(), "/none");
  absl::StatusOr<std::unique_ptr<TemplateStore>> store = OpenTemplateStore(uri, "");
  EXPECT_EQ(store.status().code(), absl::StatusCode::kUnavailable) << store.status();
  EXPECT_EQ(store.status().message().find("secret"), std::string::npos) << store.status();
}

TEST(PostgresTemplateStoreTest, ReconnectsAfterTheDatabaseRestarted) {
  PostgresBackend backend;
  absl::StatusOr<std::unique_ptr<TemplateStore>> store = backend.Open();
  ASSERT_TRUE(store.ok()) << store.status();
  ASSERT_TRUE((*store)->Put(Sample("before"), false).ok());
  ASSERT_TRUE((*store)->WaitForChanges(absl::Milliseconds(100)).ok());
  ASSERT_TRUE(Cluster()->Stop().ok());
  EXPECT_EQ((*store)->Put(Sample("during"), false).status().code(),
            absl::StatusCode::kUnavailable);
  EXPECT_EQ((*store)->WaitForChanges(absl::Milliseconds(100)).status().code(),
            absl::StatusCode::kUnavailable);
  ASSERT_TRUE(Cluster()->Resume().ok());
  ASSERT_TRUE((*store)->Put(Sample("after"), false).ok());
  absl::StatusOr<StoreChanges> changes = (*store)->WaitForChanges(absl::Milliseconds(100));
  ASSERT_TRUE(changes.ok()) << changes.status();
  EXPECT_TRUE(changes->resync);  // Notices sent while it was away are lost.
  EXPECT_EQ((*store)->ListRevisions()->size(), 2u);
}

// A registry kept up to date by TemplateSync (its own thread) with the changes another server
// makes to the shared store, while this thread reads the registry.
TEST(TemplateSyncTest, AppliesAnotherServersChangesWhileTheRegistryIsRead) {
  PostgresBackend backend;
  absl::StatusOr<std::unique_ptr<TemplateStore>> mine = backend.Open();
  ASSERT_TRUE(mine.ok()) << mine.status();
  absl::StatusOr<std::unique_ptr<TemplateStore>> other = backend.Open();
  ASSERT_TRUE(other.ok()) << other.status();
  absl::StatusOr<iamri::Identifier> identifier = iamri::Identifier::Create({});
  ASSERT_TRUE(identifier.ok()) << identifier.status();
  auto registry = TemplateRegistry::Create({}, &*identifier, mine->get());
  ASSERT_TRUE(registry.ok()) << registry.status();
  TemplateSync::Options options;
  options.resync_interval = absl::Milliseconds(300);  // Resyncs run during the test too.
  options.poll = absl::Milliseconds(50);
  absl::StatusOr<std::unique_ptr<TemplateSync>> sync =
      TemplateSync::Start(options, mine->get(), registry->get());
  ASSERT_TRUE(sync.ok()) << sync.status();

  // Waits (at most 60 s: a loaded machine) until Get(id).ok() is `want` for every id; lists the
  // registry meanwhile.
  const auto wait_for = [&](const std::vector<std::string>& ids, bool want) {
    const absl::Time give_up = absl::Now() + absl::Seconds(60);
    for (;;) {
      bool all = true;
      for (const std::string& id : ids) all = all && ((*registry)->Get(id).ok() == want);
      EXPECT_TRUE((*registry)->List(0, "").ok());
      if (all || absl::Now() > give_up) return all;
      absl::SleepFor(absl::Milliseconds(10));
    }
  };
  std::vector<std::string> ids;
  for (int i = 0; i < 3; ++i) {
    ids.push_back(absl::StrCat("crm-", i));
    ASSERT_TRUE((*other)->Put(Sample(ids.back()), false).ok());
  }
  EXPECT_TRUE(wait_for(ids, true));
  EXPECT_EQ((*registry)->size(), 3);
  for (const std::string& id : ids) ASSERT_TRUE((*other)->Delete(id).ok());
  EXPECT_TRUE(wait_for(ids, false));
  EXPECT_EQ((*registry)->size(), 0);
  (*sync)->Stop();
}

}  // namespace
}  // namespace iamri::server::testing
