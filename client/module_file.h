// The module file (issue 35): a small YAML file, written by hand, that describes a module as a
// body with faces: its id, display name, and per face an id, the template image (a path
// relative to the file), the physical size of what the image shows and the face's placement on
// the body (face frame -> module frame). Read by `iamri identify --module` (the faces
// registered in-process) and by `iamri module add` (registered on the server).
//
//   id: crm-07                     # validated like a template id
//   name: CRM module 7
//   faces:
//     - id: top                    # unique within the module
//       image: faces/top.png
//       size_mm: [425, 270]        # width, height of what the image shows edge to edge
//       rotation: [1, 0, 0, 0, -1, 0, 0, 0, -1]   # row-major: x_module = rotation * x_face
//       translation_mm: [0, 0, 90]                #   + translation
//
// Every key but `name` (the id when absent) is required; unknown keys are refused, so that a
// misspelt one is not silently ignored. A face's template id is FaceTemplateId(module id, face
// id) (core/module.h).
#ifndef IAMRI_CLIENT_MODULE_FILE_H_
#define IAMRI_CLIENT_MODULE_FILE_H_

#include <opencv2/core.hpp>
#include <string>
#include <vector>

#include "absl/status/statusor.h"
#include "absl/strings/string_view.h"
#include "core/types.h"

namespace iamri::cli {

// What a module file says beyond the Module: per face, where its image is and how large it is.
struct ModuleFileFace {
  std::string image_path;  // Resolved against the module file's folder.
  PhysicalSize size;
};

struct ModuleFile {
  Module module;  // Version 0; the faces in the file's order, their template ids set.
  std::vector<ModuleFileFace> faces;  // faces[i] is module.faces[i]'s.
};

// Parses the text of a module file; relative image paths are resolved against `folder`.
// `name` (the file's path) begins every message. InvalidArgument "NAME:LINE: problem" for
// malformed YAML, a missing, unknown or ill-typed key, and for a module that ValidateModule
// (core/module.h) refuses, with the line of the offending entry.
absl::StatusOr<ModuleFile> ParseModuleFile(absl::string_view text, const std::string& folder,
                                           const std::string& name);

// Reads and parses the module file at `path`; NotFound when it cannot be read.
absl::StatusOr<ModuleFile> ReadModuleFile(const std::string& path);

// The 8-bit gray image of every face, in order; InvalidArgument naming the face and the file
// when one is missing or cannot be decoded.
absl::StatusOr<std::vector<cv::Mat>> ReadFaceImages(const ModuleFile& file);

}  // namespace iamri::cli

#endif  // IAMRI_CLIENT_MODULE_FILE_H_
