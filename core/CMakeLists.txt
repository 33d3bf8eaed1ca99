# The IAMRI algorithm as a library: OpenCV, Eigen and Abseil only; no I/O, protos or gRPC.
add_library(iamri_core
  adaptive_fast.cc
  descriptor.cc
  enhancement.cc
  extractor.cc
  guidance.cc
  heap.cc
  identifier.cc
  instances.cc
  lens.cc
  parallel.cc
  template_index.cc
  matching.cc
  module.cc
  module_pose.cc
  orientation.cc
  outline.cc
  photometric_refinement.cc
  pose.cc
  second_look.cc
  pyramid.cc
  quadtree.cc
  template_id.cc
  template_views.cc
  tracker.cc
  robust_homography.cc
)
add_library(iamri::core ALIAS iamri_core)
target_include_directories(iamri_core PUBLIC ${PROJECT_SOURCE_DIR})
target_link_libraries(iamri_core
  PUBLIC
    opencv_core opencv_imgproc opencv_features2d opencv_calib3d opencv_video
    absl::status absl::statusor absl::span absl::strings absl::flat_hash_map
    absl::synchronization
  PRIVATE
    Eigen3::Eigen
)
# Fuzz builds: core keeps ASan, UBSan and libFuzzer's edge coverage but not its comparison
# tracing. Core's hot loops (FAST scores, descriptor distances, the refinement's pixel sums)
# compare pixels, scores and coordinates computed from the input, not bytes of it, so a traced
# operand gives the mutator nothing to copy into an input; tracing them took a third of the
# identify target's time (docs/reliability.md).
if(IAMRI_FUZZ)
  target_compile_options(iamri_core PRIVATE -fno-sanitize-coverage=trace-cmp)
endif()
