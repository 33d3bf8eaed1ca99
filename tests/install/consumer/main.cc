// consumer ADDRESS IMAGE: registers IMAGE as template "consumer", identifies it in itself,
// prints "found consumer" and exits 0; any failure prints it and exits 1.
#include <fstream>
#include <iostream>
#include <iterator>
#include <string>

#include "iamri/client.h"

int main(int argc, char** argv) {
  if (argc != 3) {
    std::cerr << "usage: consumer ADDRESS IMAGE\n";
    return 2;
  }
  iamri::client::ClientOptions options;
  options.address = argv[1];
  auto client = iamri::client::Client::Connect(options);
  if (!client.ok()) {
    std::cerr << client.status() << "\n";
    return 1;
  }
  std::ifstream in(argv[2], std::ios::binary);
  const std::string bytes((std::istreambuf_iterator<char>(in)), std::istreambuf_iterator<char>());
  iamri::client::TemplateSpec spec;
  spec.id = "consumer";
  spec.image = iamri::client::Frame::Encoded(bytes);
  absl::StatusOr<iamri::TemplateInfo> info = (*client)->RegisterTemplate(spec);
  if (!info.ok()) {
    std::cerr << info.status() << "\n";
    return 1;
  }
  iamri::client::IdentifyOptions look_for;
  look_for.template_ids = {"consumer"};
  absl::StatusOr<iamri::IdentifyResult> result =
      (*client)->Identify(iamri::client::Frame::Encoded(bytes), look_for);
  if (!result.ok() || result->detections.empty()) {
    std::cerr << (result.ok() ? "nothing found" : result.status().ToString()) << "\n";
    return 1;
  }
  std::cout << "found " << result->detections[0].template_id << "\n";
  return 0;
}
