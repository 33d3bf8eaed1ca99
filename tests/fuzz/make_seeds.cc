// Writes the seed corpora of the fuzz targets (tests/fuzz/<target>/) from the fixed-seed
// texture of fuzz_support: small files, made here rather than cut from photographs.
//   fuzz_make_seeds SOURCE_DIR/tests/fuzz
// Checks that the identify seed's frame really shows the template (so that the fuzzer starts on
// the path of a detection) and prints what each seed is.
#include <cstdio>
#include <filesystem>
#include <fstream>
#include <opencv2/imgcodecs.hpp>
#include <opencv2/imgproc.hpp>
#include <string>
#include <vector>

#include "iamri/v1/identification_service.pb.h"
#include "iamri/v1/template_service.pb.h"
#include "server/identification/identification_engine.h"
#include "tests/fuzz/fuzz_support.h"

namespace {

using iamri::fuzz::Check;

void Write(const std::filesystem::path& dir, const std::string& name, const std::string& bytes) {
  std::filesystem::create_directories(dir);
  std::ofstream((dir / name).string(), std::ios::binary) << bytes;
  std::printf("%s/%s: %zu bytes\n", dir.filename().c_str(), name.c_str(), bytes.size());
}

std::string Encode(const cv::Mat& image, const std::string& extension) {
  std::vector<uchar> bytes;
  Check(cv::imencode(extension, image, bytes), "imencode");
  return std::string(bytes.begin(), bytes.end());
}

// The template rotated by 20 degrees, scaled by 1.3, in the middle of a mid-gray canvas as large
// as the targets decode.
cv::Mat Frame(const cv::Mat& tmpl) {
  const double middle = iamri::fuzz::kFrameSide / 2.0;
  cv::Mat affine =
      cv::getRotationMatrix2D(cv::Point2f(tmpl.cols / 2.0f, tmpl.rows / 2.0f), 20.0, 1.3);
  affine.at<double>(0, 2) += middle - tmpl.cols / 2.0;
  affine.at<double>(1, 2) += middle - tmpl.rows / 2.0;
  cv::Mat frame;
  cv::warpAffine(tmpl, frame, affine, {iamri::fuzz::kFrameSide, iamri::fuzz::kFrameSide},
                 cv::INTER_LINEAR, cv::BORDER_CONSTANT, 128);
  return frame;
}

void SetRaw(const cv::Mat& gray, iamri::v1::Image* image) {
  iamri::v1::RawImage* raw = image->mutable_raw();
  raw->set_width(gray.cols);
  raw->set_height(gray.rows);
  raw->set_format(iamri::v1::PIXEL_FORMAT_GRAY8);
  raw->set_data(std::string(gray.datastart, gray.dataend));
}

void WriteDecoderSeeds(const std::filesystem::path& dir, const cv::Mat& tmpl) {
  const cv::Mat small = tmpl(cv::Rect(0, 0, 32, 24)).clone();
  for (const char* ext : {".png", ".jpg", ".bmp", ".pgm", ".tiff", ".webp"}) {
    Write(dir, std::string("small") + ext, Encode(small, ext));
  }
  cv::Mat bgr;
  cv::cvtColor(small, bgr, cv::COLOR_GRAY2BGR);
  Write(dir, "small-bgr.png", Encode(bgr, ".png"));
  Write(dir, "small-bgr.jpg", Encode(bgr, ".jpg"));
}

void WriteRegistrationSeeds(const std::filesystem::path& dir, const cv::Mat& tmpl) {
  iamri::v1::RegisterTemplateRequest request;
  request.set_id("crm-1");
  request.set_display_name("CRM module, face 1");
  request.mutable_image()->set_encoded(Encode(tmpl, ".png"));
  Write(dir, "png.pb", request.SerializeAsString());
  // A quadrilateral inside the template, its corners 4-10 % of the side from the image's.
  const double side = iamri::fuzz::kTemplateSide;
  for (auto [x, y] : {std::pair{0.04, 0.04}, {0.94, 0.06}, {0.92, 0.96}, {0.05, 0.89}}) {
    iamri::v1::Point* p = request.add_outline();
    p->set_x(x * side);
    p->set_y(y * side);
  }
  request.mutable_physical_size()->set_width_mm(40.0);
  request.mutable_physical_size()->set_height_mm(40.0);
  request.set_overwrite(true);
  Write(dir, "png-outline-size.pb", request.SerializeAsString());
  request.clear_outline();
  SetRaw(tmpl, request.mutable_image());
  Write(dir, "raw.pb", request.SerializeAsString());
  request.mutable_image()->set_encoded(Encode(tmpl, ".jpg"));
  Write(dir, "jpeg.pb", request.SerializeAsString());
}

void WriteIdentifySeeds(const std::filesystem::path& dir, const cv::Mat& frame) {
  iamri::v1::IdentifyRequest request;
  request.mutable_frame()->set_encoded(Encode(frame, ".png"));
  Write(dir, "png-all.pb", request.SerializeAsString());
  iamri::v1::IdentifyOptions* options = request.mutable_options();
  options->add_template_ids("fuzz-1");
  options->set_max_instances(2);
  options->set_include_inlier_pairs(true);
  iamri::v1::CameraIntrinsics* camera = options->mutable_camera();
  camera->set_fx(300.0);
  camera->set_fy(300.0);
  camera->set_cx(iamri::fuzz::kFrameSide / 2.0);
  camera->set_cy(iamri::fuzz::kFrameSide / 2.0);
  Write(dir, "png-by-id-camera.pb", request.SerializeAsString());
  SetRaw(frame, request.mutable_frame());
  Write(dir, "raw-by-id-camera.pb", request.SerializeAsString());
  request.mutable_frame()->set_encoded(Encode(frame, ".jpg"));
  request.clear_options();
  Write(dir, "jpeg-all.pb", request.SerializeAsString());
}

// The frame seed must show the template, or the fuzzer would start far from a detection.
void CheckFrameShowsTemplate(const cv::Mat& tmpl, const cv::Mat& frame) {
  iamri::fuzz::Registry r = iamri::fuzz::MakeRegistry();
  iamri::server::TemplateSpec spec;
  spec.id = "fuzz-1";
  spec.image = tmpl;
  Check(r.registry->Register(spec).ok(), "the template registers");
  const iamri::server::IdentificationEngine engine(r.identifier.get(), r.registry.get(),
                                                   iamri::fuzz::FuzzLimits());
  const absl::StatusOr<iamri::IdentifyResult> result =
      engine.Run(iamri::server::RawImageView{frame.cols, frame.rows, 0, 1,
                                             {reinterpret_cast<const char*>(frame.data),
                                              frame.total()}},
                 {}, {}, [] { return absl::OkStatus(); });
  Check(result.ok() && !result->detections.empty(), "the frame seed shows the template",
        result.status());
  std::printf("frame seed: %zu detection(s), %d inliers\n", result->detections.size(),
              result->detections.front().inliers);
}

}  // namespace

int main(int argc, char** argv) {
  if (argc != 2) {
    std::fprintf(stderr, "usage: %s SOURCE_DIR/tests/fuzz\n", argv[0]);
    return 2;
  }
  const std::filesystem::path root = argv[1];
  const cv::Mat tmpl = iamri::fuzz::TexturedTemplate();
  const cv::Mat frame = Frame(tmpl);
  CheckFrameShowsTemplate(tmpl, frame);
  WriteDecoderSeeds(root / "frame_decoder", tmpl);
  WriteRegistrationSeeds(root / "template_registration", tmpl);
  WriteIdentifySeeds(root / "identify_request", frame);
  return 0;
}
