// Every RPC through a real in-process server on a free loopback port.
#include <google/protobuf/descriptor.h>
#include <google/protobuf/descriptor.pb.h>
#include <google/protobuf/dynamic_message.h>
#include <grpcpp/generic/generic_stub.h>
#include <gtest/gtest.h>

#include <algorithm>
#include <atomic>
#include <chrono>
#include <cmath>
#include <filesystem>
#include <fstream>
#include <iterator>
#include <map>
#include <opencv2/imgcodecs.hpp>
#include <opencv2/imgproc.hpp>
#include <set>
#include <string>
#include <thread>
#include <vector>

#include "absl/strings/match.h"
#include "absl/strings/str_cat.h"
#include "grpc/health/v1/health.grpc.pb.h"
#include "server/api/proto_convert.h"
#include "server/observability/metrics.h"
#include "tests/server/test_util.h"

namespace iamri::server::testing {
namespace {

// Canvas of the synthetic frames (the paper's T265 frame size).
const cv::Size kCanvas(848, 800);
// Largest error of a detected centre on a synthetic frame, pixels.
constexpr double kCenterTolerancePx = 3.0;

namespace pb = google::protobuf;

// The reflection messages (grpc.reflection.v1alpha) of libgrpc++_reflection's descriptors.
pb::DynamicMessageFactory& ReflectionMessages() {
  static pb::DynamicMessageFactory* factory =
      new pb::DynamicMessageFactory(pb::DescriptorPool::generated_pool());
  return *factory;
}

// The server's reflection answer to one ServerReflectionRequest with `field` set to `value`,
// asked over a generic stream; null (and a test failure) when there is none.
std::unique_ptr<pb::Message> AskReflection(const std::shared_ptr<grpc::Channel>& channel,
                                           const std::string& field, const std::string& value) {
  const pb::DescriptorPool* pool = pb::DescriptorPool::generated_pool();
  const pb::Descriptor* request_type =
      pool->FindMessageTypeByName("grpc.reflection.v1alpha.ServerReflectionRequest");
  const pb::Descriptor* response_type =
      pool->FindMessageTypeByName("grpc.reflection.v1alpha.ServerReflectionResponse");
  EXPECT_NE(request_type, nullptr);
  EXPECT_NE(response_type, nullptr);
  if (request_type == nullptr || response_type == nullptr) return nullptr;
  std::unique_ptr<pb::Message> request(ReflectionMessages().GetPrototype(request_type)->New());
  request->GetReflection()->SetString(request.get(), request_type->FindFieldByName(field), value);
  const std::string bytes = request->SerializeAsString();

  grpc::GenericStub stub(channel);
  grpc::ClientContext context;
  grpc::CompletionQueue cq;
  auto call = stub.PrepareCall(
      &context, "/grpc.reflection.v1alpha.ServerReflection/ServerReflectionInfo", &cq);
  void* tag = nullptr;
  bool ok = false;
  auto step = [&](intptr_t expected) {
    EXPECT_TRUE(cq.Next(&tag, &ok));
    EXPECT_EQ(reinterpret_cast<intptr_t>(tag), expected);
    return ok;
  };
  call->StartCall(reinterpret_cast<void*>(1));
  EXPECT_TRUE(step(1));
  grpc::Slice slice(bytes);
  call->Write(grpc::ByteBuffer(&slice, 1), reinterpret_cast<void*>(2));
  EXPECT_TRUE(step(2));
  call->WritesDone(reinterpret_cast<void*>(3));
  EXPECT_TRUE(step(3));
  grpc::ByteBuffer answer;
  call->Read(&answer, reinterpret_cast<void*>(4));
  EXPECT_TRUE(step(4));
  grpc::Status status;
  call->Finish(&status, reinterpret_cast<void*>(5));
  step(5);
  EXPECT_TRUE(status.ok()) << status.error_message();
  cq.Shutdown();
  while (cq.Next(&tag, &ok)) {
  }

  std::vector<grpc::Slice> slices;
  EXPECT_TRUE(answer.Dump(&slices).ok());
  std::string answer_bytes;
  for (const grpc::Slice& s : slices) {
    answer_bytes.append(reinterpret_cast<const char*>(s.begin()), s.size());
  }
  std::unique_ptr<pb::Message> response(ReflectionMessages().GetPrototype(response_type)->New());
  EXPECT_TRUE(response->ParseFromString(answer_bytes));
  return response;
}

// The services the server lists through reflection.
std::set<std::string> ReflectedServices(const std::shared_ptr<grpc::Channel>& channel) {
  const std::unique_ptr<pb::Message> response = AskReflection(channel, "list_services", "");
  if (response == nullptr) return {};
  const pb::FieldDescriptor* list_field =
      response->GetDescriptor()->FindFieldByName("list_services_response");
  const pb::Message& list = response->GetReflection()->GetMessage(*response, list_field);
  const pb::FieldDescriptor* service_field = list.GetDescriptor()->FindFieldByName("service");
  std::set<std::string> names;
  for (int i = 0; i < list.GetReflection()->FieldSize(list, service_field); ++i) {
    const pb::Message& service = list.GetReflection()->GetRepeatedMessage(list, service_field, i);
    names.insert(service.GetReflection()->GetString(
        service, service.GetDescriptor()->FindFieldByName("name")));
  }
  return names;
}

// The methods of `service` (a full name) as reflection describes them: name -> "INPUT -> OUTPUT"
// (full type names, "stream " before a streamed one).
std::map<std::string, std::string> ReflectedMethods(const std::shared_ptr<grpc::Channel>& channel,
                                                    const std::string& service) {
  const std::unique_ptr<pb::Message> response =
      AskReflection(channel, "file_containing_symbol", service);
  if (response == nullptr) return {};
  const pb::FieldDescriptor* files_field =
      response->GetDescriptor()->FindFieldByName("file_descriptor_response");
  const pb::Message& files = response->GetReflection()->GetMessage(*response, files_field);
  const pb::FieldDescriptor* file_field =
      files.GetDescriptor()->FindFieldByName("file_descriptor_proto");
  std::map<std::string, std::string> methods;
  for (int i = 0; i < files.GetReflection()->FieldSize(files, file_field); ++i) {
    pb::FileDescriptorProto file;
    EXPECT_TRUE(
        file.ParseFromString(files.GetReflection()->GetRepeatedString(files, file_field, i)));
    for (const pb::ServiceDescriptorProto& s : file.service()) {
      if (absl::StrCat(file.package(), ".", s.name()) != service) continue;
      for (const pb::MethodDescriptorProto& m : s.method()) {
        methods[m.name()] =
            absl::StrCat(m.client_streaming() ? "stream " : "", m.input_type(), " -> ",
                         m.server_streaming() ? "stream " : "", m.output_type());
      }
    }
  }
  return methods;
}

class ServerApiTest : public ::testing::Test {
 protected:
  void SetUp() override {
    box_ = LoadGray("box.png");
    ASSERT_FALSE(box_.empty());
    options_ = TestOptions(MakeTempDir("api"));
  }

  void Start() {
    running_ = StartServer(options_);
    ASSERT_NE(running_.server, nullptr);
  }

  void StartWithBox() {
    ASSERT_NO_FATAL_FAILURE(Start());
    ASSERT_TRUE(Register(running_.templates.get(), "box", box_).ok());
  }

  grpc::Status Identify(const v1::Image& frame, v1::IdentifyResponse* response,
                        const std::vector<std::string>& ids = {}) {
    v1::IdentifyRequest request;
    *request.mutable_frame() = frame;
    for (const std::string& id : ids) request.mutable_options()->add_template_ids(id);
    grpc::ClientContext context;
    return running_.identification->Identify(&context, request, response);
  }

  cv::Mat box_;
  Server::Options options_;
  Running running_;
};

TEST_F(ServerApiTest, RegisterGetListDelete) {
  ASSERT_NO_FATAL_FAILURE(Start());
  v1::RegisterTemplateResponse registered;
  ASSERT_TRUE(Register(running_.templates.get(), "box", box_, false, &registered).ok());
  EXPECT_EQ(registered.template_info().id(), "box");
  EXPECT_EQ(registered.template_info().version(), 1);
  EXPECT_GE(registered.template_info().feature_count(), 20);
  EXPECT_EQ(registered.template_info().width(), box_.cols);
  EXPECT_EQ(registered.template_info().height(), box_.rows);
  EXPECT_EQ(registered.template_info().outline_size(), 4);

  {
    grpc::ClientContext context;
    v1::GetTemplateRequest request;
    request.set_id("box");
    v1::TemplateInfo info;
    ASSERT_TRUE(running_.templates->GetTemplate(&context, request, &info).ok());
    EXPECT_EQ(info.display_name(), "module box");
    EXPECT_EQ(info.feature_count(), registered.template_info().feature_count());
  }
  for (const char* id : {"box-c", "box-a", "box-b"}) {
    ASSERT_TRUE(Register(running_.templates.get(), id, box_).ok()) << id;
  }
  std::vector<std::string> listed;
  std::string token;
  int pages = 0;
  do {
    grpc::ClientContext context;
    v1::ListTemplatesRequest request;
    request.set_page_size(3);
    request.set_page_token(token);
    v1::ListTemplatesResponse page;
    ASSERT_TRUE(running_.templates->ListTemplates(&context, request, &page).ok());
    for (const v1::TemplateInfo& info : page.templates()) listed.push_back(info.id());
    token = page.next_page_token();
    ++pages;
  } while (!token.empty());
  EXPECT_EQ(pages, 2);
  EXPECT_EQ(listed, (std::vector<std::string>{"box", "box-a", "box-b", "box-c"}));

  {
    grpc::ClientContext context;
    v1::DeleteTemplateRequest request;
    request.set_id("box-b");
    v1::DeleteTemplateResponse response;
    ASSERT_TRUE(running_.templates->DeleteTemplate(&context, request, &response).ok());
  }
  for (const std::string method : {"get", "delete"}) {
    grpc::ClientContext context;
    grpc::Status status;
    if (method == "get") {
      v1::GetTemplateRequest request;
      request.set_id("box-b");
      v1::TemplateInfo info;
      status = running_.templates->GetTemplate(&context, request, &info);
    } else {
      v1::DeleteTemplateRequest request;
      request.set_id("box-b");
      v1::DeleteTemplateResponse response;
      status = running_.templates->DeleteTemplate(&context, request, &response);
    }
    EXPECT_EQ(status.error_code(), grpc::StatusCode::NOT_FOUND) << method;
    EXPECT_NE(status.error_message().find("box-b"), std::string::npos) << status.error_message();
  }
}

// GetTemplate with include_image while the template is overwritten again and again by images of
// two sizes: every answer is one version, its info the image's (issue 36 row 4), or ABORTED.
TEST_F(ServerApiTest, GetTemplateWithImageAnswersOneVersion) {
  ASSERT_NO_FATAL_FAILURE(StartWithBox());
  cv::Mat smaller;
  cv::resize(box_, smaller, cv::Size(), 0.8, 0.8, cv::INTER_AREA);
  std::atomic<bool> writing{true};
  std::thread writer([&] {
    for (int i = 0; i < 12; ++i) {
      EXPECT_TRUE(
          Register(running_.templates.get(), "box", i % 2 == 0 ? smaller : box_, true).ok());
    }
    writing = false;
  });
  int answers = 0;
  while (writing || answers == 0) {
    grpc::ClientContext context;
    v1::GetTemplateRequest request;
    request.set_id("box");
    request.set_include_image(true);
    v1::TemplateInfo info;
    const grpc::Status status = running_.templates->GetTemplate(&context, request, &info);
    if (status.error_code() == grpc::StatusCode::ABORTED) continue;
    ASSERT_TRUE(status.ok()) << status.error_message();
    const cv::Mat image =
        cv::imdecode(std::vector<unsigned char>(info.image_png().begin(), info.image_png().end()),
                     cv::IMREAD_GRAYSCALE);
    ASSERT_FALSE(image.empty());
    EXPECT_EQ(image.cols, info.width()) << "version " << info.version();
    EXPECT_EQ(image.rows, info.height()) << "version " << info.version();
    ++answers;
  }
  writer.join();
  EXPECT_GT(answers, 0);
}

// Registers `image` as template `id` with a physical size (what a module face needs).
grpc::Status RegisterFace(v1::TemplateService::Stub* stub, const std::string& id,
                          const cv::Mat& image, bool overwrite = false) {
  v1::RegisterTemplateRequest request;
  request.set_id(id);
  request.set_overwrite(overwrite);
  *request.mutable_image() = EncodedImage(image);
  request.mutable_physical_size()->set_width_mm(160);
  request.mutable_physical_size()->set_height_mm(120);
  v1::RegisterTemplateResponse response;
  grpc::ClientContext context;
  return stub->RegisterTemplate(&context, request, &response);
}

// A module of the faces "crm.front" (the box's image) and "crm.top".
v1::RegisterModuleRequest ModuleRequest() {
  v1::RegisterModuleRequest request;
  request.mutable_module()->set_id("crm");
  request.mutable_module()->set_display_name("CRM module");
  const auto add_face = [&](const std::string& id, std::vector<double> rotation,
                            std::vector<double> translation) {
    v1::ModuleFace* face = request.mutable_module()->add_faces();
    face->set_id(id);
    face->set_template_id("crm." + id);
    for (double v : rotation) face->mutable_placement()->add_rotation(v);
    for (double v : translation) face->mutable_placement()->add_translation_mm(v);
  };
  // 4-decimal rotation values, as a person writes them: the server makes them orthonormal.
  add_face("front", {1, 0, 0, 0, 0, -1, 0, 1, 0}, {0, -135, 0});
  add_face("top", {0.7071, -0.7071, 0, -0.7071, -0.7071, 0, 0, 0, -1}, {0, 0, 90});
  return request;
}

grpc::Status RegisterModule(v1::TemplateService::Stub* stub,
                            const v1::RegisterModuleRequest& request,
                            v1::RegisterModuleResponse* response) {
  grpc::ClientContext context;
  return stub->RegisterModule(&context, request, response);
}

TEST_F(ServerApiTest, ModulesAreRegisteredVersionedListedAndDeleted) {
  ASSERT_NO_FATAL_FAILURE(Start());
  v1::TemplateService::Stub* stub = running_.templates.get();
  v1::RegisterModuleResponse response;
  // A face's template must be registered first, with a physical size.
  grpc::Status status = RegisterModule(stub, ModuleRequest(), &response);
  EXPECT_EQ(status.error_code(), grpc::StatusCode::FAILED_PRECONDITION);
  EXPECT_NE(status.error_message().find("crm.front"), std::string::npos) << status.error_message();
  ASSERT_TRUE(Register(stub, "crm.front", box_).ok());  // No physical size.
  ASSERT_TRUE(RegisterFace(stub, "crm.top", box_).ok());
  status = RegisterModule(stub, ModuleRequest(), &response);
  EXPECT_EQ(status.error_code(), grpc::StatusCode::FAILED_PRECONDITION);
  EXPECT_NE(status.error_message().find("physical size"), std::string::npos)
      << status.error_message();
  ASSERT_TRUE(RegisterFace(stub, "crm.front", box_, /*overwrite=*/true).ok());

  ASSERT_TRUE(RegisterModule(stub, ModuleRequest(), &response).ok());
  EXPECT_EQ(response.module().version(), 1);
  EXPECT_GT(response.module().registered_unix_ms(), 0);
  ASSERT_EQ(response.module().faces_size(), 2);
  const v1::RigidTransform& top = response.module().faces(1).placement();
  EXPECT_NEAR(top.rotation(0), std::sqrt(0.5), 1e-12);  // Orthonormalised.
  EXPECT_EQ(top.translation_mm(2), 90);
  // The same module again is answered with the one held; other content needs overwrite.
  v1::RegisterModuleResponse again;
  ASSERT_TRUE(RegisterModule(stub, ModuleRequest(), &again).ok());
  EXPECT_EQ(again.module().version(), 1);
  v1::RegisterModuleRequest renamed = ModuleRequest();
  renamed.mutable_module()->set_display_name("renamed");
  EXPECT_EQ(RegisterModule(stub, renamed, &again).error_code(), grpc::StatusCode::ALREADY_EXISTS);
  renamed.set_overwrite(true);
  ASSERT_TRUE(RegisterModule(stub, renamed, &again).ok());
  EXPECT_EQ(again.module().version(), 2);
  {
    grpc::ClientContext context;
    v1::GetModuleRequest request;
    request.set_id("crm");
    v1::Module module;
    ASSERT_TRUE(stub->GetModule(&context, request, &module).ok());
    EXPECT_EQ(module.display_name(), "renamed");
    EXPECT_EQ(module.faces(0).template_id(), "crm.front");
  }
  {
    grpc::ClientContext context;
    v1::ListModulesResponse page;
    ASSERT_TRUE(stub->ListModules(&context, v1::ListModulesRequest(), &page).ok());
    ASSERT_EQ(page.modules_size(), 1);
    EXPECT_EQ(page.modules(0).id(), "crm");
  }
  // A face's template stays while the module has it.
  {
    grpc::ClientContext context;
    v1::DeleteTemplateRequest request;
    request.set_id("crm.top");
    v1::DeleteTemplateResponse deleted;
    status = stub->DeleteTemplate(&context, request, &deleted);
    EXPECT_EQ(status.error_code(), grpc::StatusCode::FAILED_PRECONDITION);
    EXPECT_NE(status.error_message().find("crm"), std::string::npos) << status.error_message();
  }
  for (grpc::StatusCode want : {grpc::StatusCode::OK, grpc::StatusCode::NOT_FOUND}) {
    grpc::ClientContext context;
    v1::DeleteModuleRequest request;
    request.set_id("crm");
    v1::DeleteModuleResponse deleted;
    EXPECT_EQ(stub->DeleteModule(&context, request, &deleted).error_code(), want);
  }
  grpc::ClientContext context;
  v1::DeleteTemplateRequest request;
  request.set_id("crm.top");
  v1::DeleteTemplateResponse deleted;
  EXPECT_TRUE(stub->DeleteTemplate(&context, request, &deleted).ok());
}

TEST_F(ServerApiTest, MalformedModulesAreInvalidArgument) {
  ASSERT_NO_FATAL_FAILURE(Start());
  v1::TemplateService::Stub* stub = running_.templates.get();
  ASSERT_TRUE(RegisterFace(stub, "crm.front", box_).ok());
  ASSERT_TRUE(RegisterFace(stub, "crm.top", box_).ok());
  std::vector<std::pair<std::string, v1::RegisterModuleRequest>> cases;
  v1::RegisterModuleRequest request = ModuleRequest();
  request.mutable_module()->set_id("bad id");
  cases.emplace_back("module id", request);
  request = ModuleRequest();
  request.mutable_module()->mutable_faces(1)->set_id("front");
  cases.emplace_back("given twice", request);
  request = ModuleRequest();
  request.mutable_module()->mutable_faces(0)->mutable_placement()->mutable_rotation()->RemoveLast();
  cases.emplace_back("9 rotation values", request);
  request = ModuleRequest();
  request.mutable_module()->mutable_faces(0)->mutable_placement()->set_rotation(0, 2.0);
  cases.emplace_back("not a rotation", request);
  request = ModuleRequest();
  request.mutable_module()->clear_faces();
  cases.emplace_back("faces", request);
  for (const auto& [want, bad] : cases) {
    v1::RegisterModuleResponse response;
    const grpc::Status status = RegisterModule(stub, bad, &response);
    EXPECT_EQ(status.error_code(), grpc::StatusCode::INVALID_ARGUMENT) << want;
    EXPECT_NE(status.error_message().find(want), std::string::npos) << status.error_message();
  }
  // A camera mount needs 9 + 3 values.
  v1::IdentifyRequest identify;
  *identify.mutable_frame() = EncodedImage(box_);
  identify.mutable_options()->mutable_camera_mount()->add_rotation(1);
  v1::IdentifyResponse answer;
  grpc::ClientContext context;
  const grpc::Status status = running_.identification->Identify(&context, identify, &answer);
  EXPECT_EQ(status.error_code(), grpc::StatusCode::INVALID_ARGUMENT);
  EXPECT_NE(status.error_message().find("camera_mount"), std::string::npos)
      << status.error_message();
}

// Probe: a registration whose caller's deadline passed was stored anyway, and the retry got
// ALREADY_EXISTS. The same content again is now answered OK with the template held.
TEST_F(ServerApiTest, RetriedRegistrationIsOkAndOtherContentIsAlreadyExists) {
  ASSERT_NO_FATAL_FAILURE(StartWithBox());
  v1::RegisterTemplateResponse again;
  const grpc::Status retry = Register(running_.templates.get(), "box", box_, false, &again);
  ASSERT_TRUE(retry.ok()) << retry.error_message();
  EXPECT_EQ(again.template_info().version(), 1);
  cv::Mat flipped;
  cv::flip(box_, flipped, 1);
  const grpc::Status duplicate = Register(running_.templates.get(), "box", flipped);
  EXPECT_EQ(duplicate.error_code(), grpc::StatusCode::ALREADY_EXISTS);
  EXPECT_NE(duplicate.error_message().find("overwrite"), std::string::npos);
  v1::RegisterTemplateResponse replaced;
  ASSERT_TRUE(Register(running_.templates.get(), "box", box_, true, &replaced).ok());
  EXPECT_EQ(replaced.template_info().version(), 2);
}

TEST_F(ServerApiTest, BadTemplateIdIsInvalidArgument) {
  ASSERT_NO_FATAL_FAILURE(Start());
  for (const std::string& id : {std::string(""), std::string("-box"), std::string("a b"),
                                std::string("box/1"), std::string(65, 'a')}) {
    const grpc::Status status = Register(running_.templates.get(), id, box_);
    EXPECT_EQ(status.error_code(), grpc::StatusCode::INVALID_ARGUMENT) << "id \"" << id << "\"";
  }
}

TEST_F(ServerApiTest, BadOutlineOrPhysicalSizeIsInvalidArgument) {
  ASSERT_NO_FATAL_FAILURE(Start());
  auto request_with = [&](const std::vector<std::pair<double, double>>& outline, double width_mm) {
    v1::RegisterTemplateRequest request;
    request.set_id("box");
    *request.mutable_image() = EncodedImage(box_);
    for (const auto& [x, y] : outline) {
      v1::Point* p = request.add_outline();
      p->set_x(x);
      p->set_y(y);
    }
    if (width_mm != 0.0) {
      request.mutable_physical_size()->set_width_mm(width_mm);
      request.mutable_physical_size()->set_height_mm(50.0);
    }
    v1::RegisterTemplateResponse response;
    grpc::ClientContext context;
    return running_.templates->RegisterTemplate(&context, request, &response);
  };
  // A self-intersecting "bow tie" is not a convex outline.
  const grpc::Status bow_tie = request_with({{0, 0}, {300, 200}, {300, 0}, {0, 200}}, 0.0);
  EXPECT_EQ(bow_tie.error_code(), grpc::StatusCode::INVALID_ARGUMENT) << bow_tie.error_message();
  const grpc::Status two_points = request_with({{0, 0}, {300, 200}}, 0.0);
  EXPECT_EQ(two_points.error_code(), grpc::StatusCode::INVALID_ARGUMENT);
  const grpc::Status negative_size = request_with({}, -10.0);
  EXPECT_EQ(negative_size.error_code(), grpc::StatusCode::INVALID_ARGUMENT);
  EXPECT_NE(negative_size.error_message().find("mm"), std::string::npos);
  // Probe: 1e308 mm was accepted.
  const grpc::Status huge_size = request_with({}, 1e308);
  EXPECT_EQ(huge_size.error_code(), grpc::StatusCode::INVALID_ARGUMENT);
  EXPECT_NE(huge_size.error_message().find("(0, 10000] mm"), std::string::npos)
      << huge_size.error_message();
  const grpc::Status nan_point = request_with({{0, 0}, {300, 0}, {NAN, 200}}, 0.0);
  EXPECT_EQ(nan_point.error_code(), grpc::StatusCode::INVALID_ARGUMENT);
  // Probe: a convex outline of 32000 points made every identification take 29 s.
  std::vector<std::pair<double, double>> circle;
  for (int i = 0; i < 32000; ++i) {
    const double a = 2.0 * CV_PI * i / 32000;
    circle.emplace_back(160.0 + 100.0 * std::cos(a), 110.0 + 100.0 * std::sin(a));
  }
  const grpc::Status many_points = request_with(circle, 0.0);
  EXPECT_EQ(many_points.error_code(), grpc::StatusCode::INVALID_ARGUMENT);
  EXPECT_NE(many_points.error_message().find("at most 32"), std::string::npos)
      << many_points.error_message();
  // Nothing was stored by the refused registrations.
  grpc::ClientContext context;
  v1::ListTemplatesRequest list;
  v1::ListTemplatesResponse listed;
  ASSERT_TRUE(running_.templates->ListTemplates(&context, list, &listed).ok());
  EXPECT_EQ(listed.templates_size(), 0);
}

TEST_F(ServerApiTest, TexturelessTemplateIsFailedPrecondition) {
  ASSERT_NO_FATAL_FAILURE(Start());
  const cv::Mat flat(200, 200, CV_8UC1, cv::Scalar(90));
  const grpc::Status status = Register(running_.templates.get(), "flat", flat);
  EXPECT_EQ(status.error_code(), grpc::StatusCode::FAILED_PRECONDITION) << status.error_message();
}

TEST_F(ServerApiTest, TemplateLimitIsResourceExhausted) {
  options_.max_templates = 1;
  ASSERT_NO_FATAL_FAILURE(StartWithBox());
  const grpc::Status status = Register(running_.templates.get(), "box-2", box_);
  EXPECT_EQ(status.error_code(), grpc::StatusCode::RESOURCE_EXHAUSTED);
  EXPECT_NE(status.error_message().find("1 templates"), std::string::npos)
      << status.error_message();
}

TEST_F(ServerApiTest, IdentifyFindsTheWarpedTemplate) {
  ASSERT_NO_FATAL_FAILURE(StartWithBox());
  const SyntheticFrame frame = WarpIntoCanvas(box_, kCanvas, 25.0, 0.9, {400.0, 380.0});
  v1::IdentifyResponse response;
  ASSERT_TRUE(Identify(EncodedImage(frame.image), &response).ok());
  ASSERT_EQ(response.detections_size(), 1);
  const v1::Detection& d = response.detections(0);
  EXPECT_EQ(d.template_id(), "box");
  EXPECT_LT(Distance(d.center(), frame.center), kCenterTolerancePx);
  ASSERT_EQ(d.homography_size(), 9);
  EXPECT_DOUBLE_EQ(d.homography(8), 1.0);
  EXPECT_EQ(d.outline_size(), 4);
  EXPECT_GE(d.inliers(), 10);
  EXPECT_LE(d.inliers(), d.matches());
  EXPECT_GT(d.score(), 0.0);
  EXPECT_EQ(d.inlier_pairs_size(), 0);
  EXPECT_GT(response.frame_features(), 0);
}

// Probe: the same id 2000 times kept every worker busy for a minute. A repeated id is now
// identified once, and a request may name at most --max-templates ids.
TEST_F(ServerApiTest, RepeatedTemplateIdsAreCollapsedAndTheirNumberCapped) {
  options_.max_templates = 600;
  ASSERT_NO_FATAL_FAILURE(StartWithBox());
  const SyntheticFrame frame = WarpIntoCanvas(box_, kCanvas, 25.0, 0.9, {400.0, 380.0});
  v1::IdentifyResponse response;
  ASSERT_TRUE(Identify(EncodedImage(frame.image), &response,
                       std::vector<std::string>(options_.max_templates, "box"))
                  .ok());
  EXPECT_EQ(response.detections_size(), 1);
  const grpc::Status too_many = Identify(EncodedImage(frame.image), &response,
                                         std::vector<std::string>(options_.max_templates + 1, "x"));
  EXPECT_EQ(too_many.error_code(), grpc::StatusCode::INVALID_ARGUMENT);
  EXPECT_NE(too_many.error_message().find("at most 600 (--max-templates)"), std::string::npos)
      << too_many.error_message();
}

TEST_F(ServerApiTest, IdentifyInARealPhotograph) {
  ASSERT_NO_FATAL_FAILURE(StartWithBox());
  v1::IdentifyRequest request;
  request.mutable_frame()->set_encoded(ReadFile(std::string(IAMRI_DATA_DIR) + "/box_in_scene.png"));
  request.mutable_options()->add_template_ids("box");
  request.mutable_options()->set_include_inlier_pairs(true);
  v1::IdentifyResponse response;
  grpc::ClientContext context;
  ASSERT_TRUE(running_.identification->Identify(&context, request, &response).ok());
  ASSERT_GE(response.detections_size(), 1);
  const v1::Detection& d = response.detections(0);
  EXPECT_EQ(d.template_id(), "box");
  EXPECT_EQ(d.inlier_pairs_size(), d.inliers());
  // The box lies in the left half of the 512 x 384 scene, centred near (190, 225).
  EXPECT_GT(d.center().x(), 140.0);
  EXPECT_LT(d.center().x(), 240.0);
  EXPECT_GT(d.center().y(), 170.0);
  EXPECT_LT(d.center().y(), 280.0);
}

TEST_F(ServerApiTest, RawFramesGiveTheSameAnswerAsEncoded) {
  ASSERT_NO_FATAL_FAILURE(StartWithBox());
  const SyntheticFrame frame = WarpIntoCanvas(box_, kCanvas, -15.0, 1.1, {450.0, 420.0});
  cv::Mat bgr;
  cv::cvtColor(frame.image, bgr, cv::COLOR_GRAY2BGR);
  v1::IdentifyResponse encoded, gray, color;
  ASSERT_TRUE(Identify(EncodedImage(frame.image), &encoded).ok());
  ASSERT_TRUE(Identify(RawImage(frame.image), &gray).ok());
  ASSERT_TRUE(Identify(RawImage(bgr, 7), &color).ok());
  ASSERT_EQ(encoded.detections_size(), 1);
  for (const v1::IdentifyResponse* raw : {&gray, &color}) {
    ASSERT_EQ(raw->detections_size(), 1);
    EXPECT_EQ(raw->detections(0).inliers(), encoded.detections(0).inliers());
    for (int i = 0; i < 9; ++i) {
      EXPECT_DOUBLE_EQ(raw->detections(0).homography(i), encoded.detections(0).homography(i));
    }
  }
}

TEST_F(ServerApiTest, BadFramesGiveClearErrors) {
  options_.max_frame_pixels = 10'000'000;
  ASSERT_NO_FATAL_FAILURE(StartWithBox());
  const std::string png = EncodePng(box_);
  // A PNG whose header claims 10000 x 10000 (100 MP), with a valid IHDR checksum.
  std::string bomb = png.substr(0, 33);  // Signature and IHDR; the rest of the file follows.
  const uint32_t side = 10000;
  for (int at : {16, 20}) {
    for (int i = 0; i < 4; ++i) bomb[at + i] = static_cast<char>((side >> (24 - 8 * i)) & 0xFF);
  }
  // The IHDR checksum (CRC-32 of its type and data, bytes 12-28), which libpng verifies.
  uint32_t crc = 0xFFFFFFFFu;
  for (int i = 12; i < 29; ++i) {
    crc ^= static_cast<uint8_t>(bomb[i]);
    for (int bit = 0; bit < 8; ++bit) crc = (crc >> 1) ^ (0xEDB88320u & (0u - (crc & 1u)));
  }
  crc ^= 0xFFFFFFFFu;
  for (int i = 0; i < 4; ++i) bomb[29 + i] = static_cast<char>((crc >> (24 - 8 * i)) & 0xFF);
  bomb += png.substr(33);
  struct Case {
    std::string name;
    v1::Image frame;
    grpc::StatusCode code;
    std::string message_part;
  };
  std::vector<Case> cases;
  cases.push_back({"no image", v1::Image(), grpc::StatusCode::INVALID_ARGUMENT, "no image"});
  {
    v1::Image garbage;
    garbage.set_encoded("this is not an image at all");
    cases.push_back({"garbage", garbage, grpc::StatusCode::INVALID_ARGUMENT, "unrecognised"});
  }
  {
    v1::Image truncated;
    truncated.set_encoded(png.substr(0, png.size() / 2));
    cases.push_back({"truncated PNG", truncated, grpc::StatusCode::INVALID_ARGUMENT, "PNG"});
  }
  {
    v1::Image header_only;
    header_only.set_encoded(bomb);
    cases.push_back({"100 MP header", header_only, grpc::StatusCode::INVALID_ARGUMENT,
                     "exceeds the limit of 10000000 pixels"});
  }
  {
    v1::Image mismatch = RawImage(box_);
    mismatch.mutable_raw()->mutable_data()->resize(box_.total() - 10);
    cases.push_back({"raw size mismatch", mismatch, grpc::StatusCode::INVALID_ARGUMENT, "needs"});
  }
  {
    v1::Image empty;
    empty.mutable_raw()->set_format(v1::PIXEL_FORMAT_GRAY8);
    cases.push_back({"raw 0x0", empty, grpc::StatusCode::INVALID_ARGUMENT, "empty"});
  }
  {
    v1::Image no_format = RawImage(box_);
    no_format.mutable_raw()->set_format(v1::PIXEL_FORMAT_UNSPECIFIED);
    cases.push_back(
        {"raw without format", no_format, grpc::StatusCode::INVALID_ARGUMENT, "pixel format"});
  }
  {
    v1::Image narrow = RawImage(box_);
    narrow.mutable_raw()->set_stride(box_.cols - 1);
    cases.push_back({"raw stride", narrow, grpc::StatusCode::INVALID_ARGUMENT, "stride"});
  }
  for (const Case& c : cases) {
    v1::IdentifyResponse response;
    const grpc::Status status = Identify(c.frame, &response);
    EXPECT_EQ(status.error_code(), c.code) << c.name << ": " << status.error_message();
    EXPECT_NE(status.error_message().find(c.message_part), std::string::npos)
        << c.name << ": " << status.error_message();
  }
  v1::IdentifyResponse response;
  const grpc::Status unknown = Identify(EncodedImage(box_), &response, {"box", "no-such"});
  EXPECT_EQ(unknown.error_code(), grpc::StatusCode::NOT_FOUND);
  EXPECT_NE(unknown.error_message().find("no-such"), std::string::npos);
}

TEST_F(ServerApiTest, OversizedMessageIsResourceExhausted) {
  options_.max_frame_bytes = 1 << 20;
  ASSERT_NO_FATAL_FAILURE(StartWithBox());
  v1::Image big;
  big.set_encoded(std::string((2 << 20) + Server::kMessageOverheadBytes, 'x'));
  v1::IdentifyResponse response;
  const grpc::Status status = Identify(big, &response);
  EXPECT_EQ(status.error_code(), grpc::StatusCode::RESOURCE_EXHAUSTED) << status.error_message();
}

TEST_F(ServerApiTest, StreamAnswersInRequestOrderWithFrameIds) {
  ASSERT_NO_FATAL_FAILURE(StartWithBox());
  const SyntheticFrame frame = WarpIntoCanvas(box_, kCanvas, 10.0, 1.0, {300.0, 300.0});
  const v1::Image good = EncodedImage(frame.image);
  grpc::ClientContext context;
  auto stream = running_.identification->IdentifyStream(&context);
  constexpr int kFrames = 10;
  for (int i = 0; i < kFrames; ++i) {
    v1::IdentifyStreamRequest request;
    request.set_frame_id(1000 + i);
    if (i % 3 == 2) {
      request.mutable_frame()->set_encoded("garbage");
    } else {
      *request.mutable_frame() = good;
    }
    ASSERT_TRUE(stream->Write(request));
  }
  stream->WritesDone();
  v1::FrameResult result;
  int answers = 0;
  while (stream->Read(&result)) {
    EXPECT_EQ(result.frame_id(), static_cast<uint64_t>(1000 + answers));
    EXPECT_FALSE(result.skipped());
    if (answers % 3 == 2) {
      EXPECT_EQ(result.status().code(), static_cast<int>(grpc::StatusCode::INVALID_ARGUMENT));
    } else {
      EXPECT_EQ(result.status().code(), 0) << result.status().message();
      ASSERT_EQ(result.result().detections_size(), 1);
      EXPECT_LT(Distance(result.result().detections(0).center(), frame.center), kCenterTolerancePx);
    }
    ++answers;
  }
  EXPECT_EQ(answers, kFrames);
  EXPECT_TRUE(stream->Finish().ok());
}

TEST_F(ServerApiTest, StaleFramesAreAnsweredAsSkipped) {
  options_.workers = 1;
  ASSERT_NO_FATAL_FAILURE(StartWithBox());
  // A large first frame keeps the worker busy while the small ones arrive behind it.
  const SyntheticFrame big = WarpIntoCanvas(box_, cv::Size(2400, 2400), 0.0, 1.0, {1200, 1200});
  const SyntheticFrame small = WarpIntoCanvas(box_, cv::Size(400, 400), 5.0, 1.0, {200, 200});
  grpc::ClientContext context;
  auto stream = running_.identification->IdentifyStream(&context);
  constexpr int kFrames = 8;
  for (int i = 0; i < kFrames; ++i) {
    v1::IdentifyStreamRequest request;
    request.set_frame_id(i);
    request.set_skip_stale(true);
    *request.mutable_frame() = RawImage(i == 0 ? big.image : small.image);
    ASSERT_TRUE(stream->Write(request));
  }
  stream->WritesDone();
  std::vector<v1::FrameResult> results;
  v1::FrameResult result;
  while (stream->Read(&result)) results.push_back(result);
  ASSERT_TRUE(stream->Finish().ok());
  ASSERT_EQ(results.size(), static_cast<size_t>(kFrames));
  int skipped = 0;
  for (int i = 0; i < kFrames; ++i) {
    EXPECT_EQ(results[i].frame_id(), static_cast<uint64_t>(i));
    EXPECT_EQ(results[i].status().code(), 0);
    if (results[i].skipped()) {
      ++skipped;
      EXPECT_EQ(results[i].result().detections_size(), 0);
    } else {
      EXPECT_EQ(results[i].result().detections_size(), 1) << "frame " << i;
    }
  }
  // The first frame is worked on at once and the newest is never stale.
  EXPECT_FALSE(results.front().skipped());
  EXPECT_FALSE(results.back().skipped());
  EXPECT_GE(skipped, 1);
}

TEST_F(ServerApiTest, BatchAnswersEveryFrameAndReportsTheBadOne) {
  ASSERT_NO_FATAL_FAILURE(StartWithBox());
  constexpr int kFrames = 6;
  constexpr int kBad = 3;
  std::map<uint64_t, cv::Point2d> centers;
  grpc::ClientContext context;
  auto stream = running_.identification->BatchIdentify(&context);
  for (int i = 0; i < kFrames; ++i) {
    v1::BatchIdentifyRequest request;
    request.set_frame_id(500 + i);
    if (i == kBad) {
      request.mutable_frame()->set_encoded(std::string("\x89PNG\r\n\x1a\n", 8) + "broken");
    } else {
      const SyntheticFrame frame =
          WarpIntoCanvas(box_, kCanvas, 12.0 * i, 1.0, {250.0 + 60 * i, 300.0 + 40 * i});
      centers[500 + i] = frame.center;
      *request.mutable_frame() = RawImage(frame.image);
    }
    ASSERT_TRUE(stream->Write(request));
  }
  stream->WritesDone();
  std::set<uint64_t> answered;
  v1::FrameResult result;
  while (stream->Read(&result)) {
    EXPECT_TRUE(answered.insert(result.frame_id()).second) << "answered twice";
    if (result.frame_id() == 500 + kBad) {
      EXPECT_EQ(result.status().code(), static_cast<int>(grpc::StatusCode::INVALID_ARGUMENT));
      EXPECT_FALSE(result.status().message().empty());
      continue;
    }
    ASSERT_EQ(result.status().code(), 0) << result.status().message();
    ASSERT_EQ(result.result().detections_size(), 1) << result.frame_id();
    EXPECT_LT(Distance(result.result().detections(0).center(), centers[result.frame_id()]),
              kCenterTolerancePx);
  }
  EXPECT_TRUE(stream->Finish().ok());
  EXPECT_EQ(answered.size(), static_cast<size_t>(kFrames));
}

TEST_F(ServerApiTest, EightConcurrentClientsGetTheirOwnAnswers) {
  ASSERT_NO_FATAL_FAILURE(StartWithBox());
  constexpr int kClients = 8;
  constexpr int kCallsPerClient = 3;
  std::vector<std::thread> clients;
  std::vector<int> correct(kClients, 0);
  for (int c = 0; c < kClients; ++c) {
    clients.emplace_back([&, c] {
      // Each client's module sits elsewhere, so a mixed-up answer shows in its centre.
      const SyntheticFrame frame =
          WarpIntoCanvas(box_, kCanvas, 40.0 * c, 0.8, {220.0 + 50 * c, 250.0 + 40 * c});
      auto channel = Connect(running_.server->target());
      auto stub = v1::IdentificationService::NewStub(channel);
      for (int i = 0; i < kCallsPerClient; ++i) {
        v1::IdentifyRequest request;
        *request.mutable_frame() = RawImage(frame.image);
        v1::IdentifyResponse response;
        grpc::ClientContext context;
        const grpc::Status status = stub->Identify(&context, request, &response);
        if (status.ok() && response.detections_size() == 1 &&
            Distance(response.detections(0).center(), frame.center) < kCenterTolerancePx) {
          ++correct[c];
        }
      }
      grpc::ClientContext context;
      auto stream = stub->IdentifyStream(&context);
      for (int i = 0; i < kCallsPerClient; ++i) {
        v1::IdentifyStreamRequest request;
        request.set_frame_id(c * 100 + i);
        *request.mutable_frame() = RawImage(frame.image);
        stream->Write(request);
      }
      stream->WritesDone();
      v1::FrameResult result;
      int i = 0;
      while (stream->Read(&result)) {
        if (result.frame_id() == static_cast<uint64_t>(c * 100 + i) &&
            result.result().detections_size() == 1 &&
            Distance(result.result().detections(0).center(), frame.center) < kCenterTolerancePx) {
          ++correct[c];
        }
        ++i;
      }
      stream->Finish();
    });
  }
  for (std::thread& t : clients) t.join();
  for (int c = 0; c < kClients; ++c) EXPECT_EQ(correct[c], 2 * kCallsPerClient) << "client " << c;
}

TEST_F(ServerApiTest, FullQueueIsResourceExhausted) {
  options_.workers = 1;
  options_.queue_depth = 0;
  ASSERT_NO_FATAL_FAILURE(StartWithBox());
  // Many calls at once on one worker and no queue: all but those that find it free are
  // refused at once.
  const SyntheticFrame frame = WarpIntoCanvas(box_, cv::Size(2000, 2000), 0.0, 1.0, {900, 900});
  const v1::Image raw = RawImage(frame.image);
  constexpr int kCalls = 12;
  std::vector<grpc::StatusCode> codes(kCalls);
  std::vector<std::string> messages(kCalls);
  std::vector<std::thread> callers;
  for (int i = 0; i < kCalls; ++i) {
    callers.emplace_back([&, i] {
      v1::IdentifyRequest request;
      *request.mutable_frame() = raw;
      v1::IdentifyResponse response;
      grpc::ClientContext context;
      const grpc::Status status = running_.identification->Identify(&context, request, &response);
      codes[i] = status.error_code();
      messages[i] = status.error_message();
    });
  }
  for (std::thread& t : callers) t.join();
  int ok = 0, exhausted = 0;
  for (int i = 0; i < kCalls; ++i) {
    if (codes[i] == grpc::StatusCode::OK) ++ok;
    if (codes[i] == grpc::StatusCode::RESOURCE_EXHAUSTED) {
      ++exhausted;
      EXPECT_NE(messages[i].find("--queue-depth=0"), std::string::npos) << messages[i];
    }
  }
  EXPECT_EQ(ok + exhausted, kCalls);
  EXPECT_GE(ok, 1);
  EXPECT_GE(exhausted, 1);
}

TEST_F(ServerApiTest, DeadlineIsHonoured) {
  ASSERT_NO_FATAL_FAILURE(StartWithBox());
  const SyntheticFrame frame = WarpIntoCanvas(box_, cv::Size(2400, 2400), 0.0, 1.0, {900, 900});
  v1::IdentifyRequest request;
  *request.mutable_frame() = RawImage(frame.image);
  v1::IdentifyResponse response;
  grpc::ClientContext context;
  context.set_deadline(std::chrono::system_clock::now() + std::chrono::milliseconds(1));
  const grpc::Status status = running_.identification->Identify(&context, request, &response);
  EXPECT_EQ(status.error_code(), grpc::StatusCode::DEADLINE_EXCEEDED);
  // The server goes on serving.
  v1::IdentifyResponse after;
  EXPECT_TRUE(Identify(EncodedImage(box_), &after).ok());
}

// With role tokens, health and reflection stay open to callers without a token.
TEST(ServerOptions, ConnectionLimitsAreValidated) {
  Server::Options options = TestOptions(MakeTempDir("limits"));
  EXPECT_TRUE(options.Validate().ok());
  options.max_concurrent_streams = 0;
  EXPECT_TRUE(absl::StrContains(options.Validate().message(), "max concurrent streams"));
  options.max_concurrent_streams = 1;
  // Each half smaller than one message of the largest size.
  options.memory_quota_bytes = 2 * (options.max_frame_bytes + Server::kMessageOverheadBytes) - 1;
  EXPECT_TRUE(absl::StrContains(options.Validate().message(), "memory quota"));
  options.memory_quota_bytes = 2 * (options.max_frame_bytes + Server::kMessageOverheadBytes);
  EXPECT_TRUE(options.Validate().ok());
  options.max_jobs_per_peer = -1;
  EXPECT_TRUE(absl::StrContains(options.Validate().message(), "max jobs per peer"));
}

// --max-concurrent-streams: a connection holding its limit of open calls makes its further calls
// wait (here until their deadline); another connection is served meanwhile.
TEST_F(ServerApiTest, ConcurrentStreamsArePerConnectionAndLimited) {
  options_.max_concurrent_streams = 1;
  ASSERT_NO_FATAL_FAILURE(Start());
  grpc::ClientContext stream_context;
  auto stream = running_.identification->IdentifyStream(&stream_context);
  ASSERT_TRUE(stream->Write(v1::IdentifyStreamRequest()));  // The stream is open now.

  auto list = [](v1::TemplateService::Stub* stub) {
    grpc::ClientContext context;
    context.set_deadline(std::chrono::system_clock::now() + std::chrono::seconds(2));
    v1::ListTemplatesResponse response;
    return stub->ListTemplates(&context, {}, &response).error_code();
  };
  EXPECT_EQ(list(running_.templates.get()), grpc::StatusCode::DEADLINE_EXCEEDED);
  grpc::ChannelArguments own_connection;
  own_connection.SetInt(GRPC_ARG_USE_LOCAL_SUBCHANNEL_POOL, 1);
  auto other = v1::TemplateService::NewStub(grpc::CreateCustomChannel(
      running_.server->target(), grpc::InsecureChannelCredentials(), own_connection));
  EXPECT_EQ(list(other.get()), grpc::StatusCode::OK);

  ASSERT_TRUE(stream->WritesDone());
  v1::FrameResult answer;
  while (stream->Read(&answer)) {
  }
  stream->Finish();
  EXPECT_EQ(list(running_.templates.get()), grpc::StatusCode::OK);
}

TEST_F(ServerApiTest, HealthAndReflectionNeedNoToken) {
  const std::string tokens = MakeTempDir("tokens") + "/tokens";
  // The SHA-256 of "abc".
  std::ofstream(tokens)
      << "admin ba7816bf8f01cfea414140de5dae2223b00361a396177a9cb410ff61f20015ad\n";
  // Kept from the group and others whatever the umask (the server refuses a writable one).
  std::filesystem::permissions(tokens, std::filesystem::perms::owner_read |
                                           std::filesystem::perms::owner_write);
  options_.auth_tokens = tokens;
  ASSERT_NO_FATAL_FAILURE(Start());
  auto health = grpc::health::v1::Health::NewStub(running_.channel);
  grpc::ClientContext health_context;
  grpc::health::v1::HealthCheckResponse serving;
  ASSERT_TRUE(health->Check(&health_context, {}, &serving).ok());
  EXPECT_EQ(serving.status(), grpc::health::v1::HealthCheckResponse::SERVING);
  EXPECT_EQ(ReflectedServices(running_.channel).count("iamri.v1.TemplateService"), 1u);
  v1::ListTemplatesResponse list;
  grpc::ClientContext list_context;
  EXPECT_EQ(running_.templates->ListTemplates(&list_context, {}, &list).error_code(),
            grpc::StatusCode::UNAUTHENTICATED);
  grpc::ClientContext admin_context;
  admin_context.AddMetadata("authorization", "Bearer abc");
  EXPECT_TRUE(running_.templates->ListTemplates(&admin_context, {}, &list).ok());
}

TEST_F(ServerApiTest, HealthReflectionAndMetrics) {
  ASSERT_NO_FATAL_FAILURE(StartWithBox());
  auto health = grpc::health::v1::Health::NewStub(running_.channel);
  for (const std::string service : {"", "iamri.v1.IdentificationService"}) {
    grpc::ClientContext context;
    grpc::health::v1::HealthCheckRequest request;
    request.set_service(service);
    grpc::health::v1::HealthCheckResponse response;
    ASSERT_TRUE(health->Check(&context, request, &response).ok()) << service;
    EXPECT_EQ(response.status(), grpc::health::v1::HealthCheckResponse::SERVING) << service;
  }

  const std::set<std::string> services = ReflectedServices(running_.channel);
  EXPECT_EQ(services.count("iamri.v1.IdentificationService"), 1u);
  EXPECT_EQ(services.count("iamri.v1.TemplateService"), 1u);
  EXPECT_EQ(services.count("grpc.health.v1.Health"), 1u);
  // The methods are raw in the server (it parses requests itself); reflection still describes
  // their real message types.
  const std::map<std::string, std::string> identification =
      ReflectedMethods(running_.channel, "iamri.v1.IdentificationService");
  EXPECT_EQ(identification.size(), 3u);
  EXPECT_EQ(identification.at("Identify"),
            ".iamri.v1.IdentifyRequest -> .iamri.v1.IdentifyResponse");
  EXPECT_EQ(identification.at("IdentifyStream"),
            "stream .iamri.v1.IdentifyStreamRequest -> stream .iamri.v1.FrameResult");
  EXPECT_EQ(identification.at("BatchIdentify"),
            "stream .iamri.v1.BatchIdentifyRequest -> stream .iamri.v1.FrameResult");
  const std::map<std::string, std::string> templates =
      ReflectedMethods(running_.channel, "iamri.v1.TemplateService");
  EXPECT_EQ(templates.size(), 8u);
  EXPECT_EQ(templates.at("RegisterTemplate"),
            ".iamri.v1.RegisterTemplateRequest -> .iamri.v1.RegisterTemplateResponse");
  EXPECT_EQ(templates.at("GetTemplate"), ".iamri.v1.GetTemplateRequest -> .iamri.v1.TemplateInfo");
  EXPECT_EQ(templates.at("RegisterModule"),
            ".iamri.v1.RegisterModuleRequest -> .iamri.v1.RegisterModuleResponse");
  EXPECT_EQ(templates.at("GetModule"), ".iamri.v1.GetModuleRequest -> .iamri.v1.Module");

  v1::IdentifyResponse response;
  ASSERT_TRUE(Identify(EncodedImage(box_), &response).ok());
  v1::Image garbage;
  garbage.set_encoded("nope");
  EXPECT_FALSE(Identify(garbage, &response).ok());
  const std::string metrics = HttpGet(running_.server->metrics_port(), "/metrics");
  EXPECT_NE(metrics.find("200 OK"), std::string::npos);
  for (const char* line :
       {"iamri_rpc_calls_total{method=\"Identify\",code=\"OK\"} 1\n",
        "iamri_rpc_calls_total{method=\"Identify\",code=\"INVALID_ARGUMENT\"} 1\n",
        "iamri_rpc_calls_total{method=\"RegisterTemplate\",code=\"OK\"} 1\n",
        "iamri_rpc_duration_seconds_count{method=\"Identify\"} 2\n",
        "iamri_frames_total{method=\"Identify\",outcome=\"OK\"} 1\n", "iamri_templates 1\n",
        "iamri_workers 2\n", "iamri_queue_depth 0\n"}) {
    EXPECT_NE(metrics.find(line), std::string::npos) << line << "\n" << metrics;
  }
  EXPECT_NE(HttpGet(running_.server->metrics_port(), "/other").find("404"), std::string::npos);
}

TEST_F(ServerApiTest, ShutdownLetsInFlightCallsFinishAndRefusesNewOnes) {
  options_.workers = 1;
  ASSERT_NO_FATAL_FAILURE(StartWithBox());
  const SyntheticFrame frame = WarpIntoCanvas(box_, cv::Size(2400, 2400), 0.0, 1.0, {900, 900});
  const v1::Image raw = RawImage(frame.image);
  grpc::Status in_flight;
  std::thread caller;
  bool observed = false;
  std::atomic<bool> done{false};
  // Until a call is seen on the worker (a state read from the metrics, not a time); a call
  // that finished before it was seen is simply made again.
  while (!observed) {
    done = false;
    caller = std::thread([&] {
      v1::IdentifyRequest request;
      *request.mutable_frame() = raw;
      v1::IdentifyResponse response;
      grpc::ClientContext context;
      in_flight = running_.identification->Identify(&context, request, &response);
      done = true;
    });
    while (!done && !observed) {
      observed =
          HttpGet(running_.server->metrics_port(), "/metrics").find("iamri_workers_busy 1\n") !=
          std::string::npos;
    }
    if (!observed) caller.join();
  }
  EXPECT_TRUE(running_.server->Shutdown().ok());
  caller.join();
  EXPECT_TRUE(in_flight.ok()) << in_flight.error_message();
  v1::IdentifyResponse response;
  grpc::ClientContext context;
  context.set_deadline(std::chrono::system_clock::now() + std::chrono::seconds(5));
  v1::IdentifyRequest request;
  *request.mutable_frame() = EncodedImage(box_);
  EXPECT_EQ(running_.identification->Identify(&context, request, &response).error_code(),
            grpc::StatusCode::UNAVAILABLE);
}

// Probe: SIGTERM during a long call (grace 10 s) exited 37.5 s later, the client got UNAVAILABLE
// at 11 s while the server logged the call OK. The call now stops inside the pipeline when
// 80% of the grace period is over and answers UNAVAILABLE, the code it logs.
TEST_F(ServerApiTest, ShutdownStopsCallsThatOutlastTheGracePeriod) {
  options_.workers = 1;
  options_.grace_period = absl::Milliseconds(100);
  ASSERT_NO_FATAL_FAILURE(StartWithBox());
  const SyntheticFrame frame = WarpIntoCanvas(box_, cv::Size(3840, 2160), 0.0, 1.0, {900, 900});
  const v1::Image raw = RawImage(frame.image);
  grpc::Status in_flight;
  std::atomic<bool> done{false};
  std::thread caller([&] {
    v1::IdentifyRequest request;
    *request.mutable_frame() = raw;
    v1::IdentifyResponse response;
    grpc::ClientContext context;
    in_flight = running_.identification->Identify(&context, request, &response);
    done = true;
  });
  // Until the call is on the worker (a state read from the metrics, not a time).
  while (!done &&
         HttpGet(running_.server->metrics_port(), "/metrics").find("iamri_workers_busy 1\n") ==
             std::string::npos) {
  }
  ASSERT_FALSE(done) << in_flight.error_message();
  EXPECT_TRUE(running_.server->Shutdown().ok());
  caller.join();
  // The client and the server's record agree (the answer may be gRPC's own cancellation when
  // the next check comes after the grace period: the code is the same).
  EXPECT_EQ(in_flight.error_code(), grpc::StatusCode::UNAVAILABLE) << in_flight.error_message();
  const std::string metrics = running_.server->metrics().RenderPrometheus();
  EXPECT_NE(metrics.find("iamri_rpc_calls_total{method=\"Identify\",code=\"UNAVAILABLE\"} 1\n"),
            std::string::npos)
      << metrics;
}

// Every timing reaches its Timings field (issue 36 row 14): each row of kStageTimingFields has its
// NAME_ms field, every field has its row, and a distinct value per timing arrives in its field.
TEST(ProtoConvertTest, EveryTimingReachesItsField) {
  const pb::Descriptor& timings = *v1::StageTimings::descriptor();
  EXPECT_EQ(static_cast<size_t>(timings.field_count()), std::size(iamri::kStageTimingFields));
  iamri::IdentifyResult result;
  double value = 1.0;
  for (const iamri::StageTimingField& f : iamri::kStageTimingFields) {
    result.timings.*f.member = value++;
  }
  v1::IdentifyResponse response;
  ToProto(result, &response);
  value = 1.0;
  for (const iamri::StageTimingField& f : iamri::kStageTimingFields) {
    const pb::FieldDescriptor* field = timings.FindFieldByName(absl::StrCat(f.name, "_ms"));
    ASSERT_NE(field, nullptr) << f.name;
    EXPECT_EQ(response.timings().GetReflection()->GetDouble(response.timings(), field), value++)
        << f.name;
  }
}

}  // namespace
}  // namespace iamri::server::testing
