# Benchmarks of issue 3: baselines, metrics, datasets, harness and the Google Benchmark binary.
# Nothing here is part of the core library.

# Evaluation metrics (§3); unit-tested in tests/bench.
add_library(iamri_bench_metrics metrics.cc)
target_include_directories(iamri_bench_metrics PUBLIC ${PROJECT_SOURCE_DIR})
target_link_libraries(iamri_bench_metrics PUBLIC iamri::core opencv_core absl::span)

# The extractors compared (ORB, MA, Y-ORB, S-ORB, IAMRI), the shared pipeline stages and the
# synthetic datasets.
add_library(iamri_bench_lib extractors.cc module_scene.cc pipeline.cc synthetic.cc)
target_include_directories(iamri_bench_lib PUBLIC ${PROJECT_SOURCE_DIR})
target_link_libraries(iamri_bench_lib
  PUBLIC iamri::core iamri_bench_metrics opencv_core opencv_imgproc opencv_imgcodecs
         opencv_features2d opencv_calib3d absl::status absl::statusor absl::span absl::strings)

# Writes the Light / Scale / Blur datasets.
add_executable(iamri_make_datasets make_datasets.cc)
target_link_libraries(iamri_make_datasets PRIVATE iamri_bench_lib absl::flags absl::flags_parse)
target_compile_definitions(iamri_make_datasets PRIVATE IAMRI_DATA_DIR="${IAMRI_DATA_DIR}")

# Runs every extractor and estimator over the datasets and writes CSV; with the server's heap
# settings (core/heap.h).
add_executable(iamri_bench_harness harness.cc)
target_link_libraries(iamri_bench_harness PRIVATE iamri_bench_lib absl::flags absl::flags_parse)
target_compile_definitions(iamri_bench_harness PRIVATE IAMRI_DATA_DIR="${IAMRI_DATA_DIR}"
                           IAMRI_OXFORD_DIR="${IAMRI_OXFORD_DIR}")

# Google Benchmark: per stage and per frame, beside cv::ORB detect-and-compute.
find_package(benchmark QUIET)
if(benchmark_FOUND)
  add_executable(iamri_microbench microbench.cc)
  target_link_libraries(iamri_microbench PRIVATE iamri_bench_lib benchmark::benchmark)
  target_compile_definitions(iamri_microbench PRIVATE IAMRI_DATA_DIR="${IAMRI_DATA_DIR}")
  if(IAMRI_BUILD_TESTS)
    # Keeps the binary from rotting: every benchmark once, with a tiny minimum time.
    add_test(NAME iamri_microbench_smoke
             COMMAND iamri_microbench --benchmark_min_time=0.001)
    set_tests_properties(iamri_microbench_smoke PROPERTIES TIMEOUT 300)
  endif()
else()
  message(STATUS "Google Benchmark not found: iamri_microbench is not built")
endif()

# Identify against 1 / 10 / 100 / 1000 registered templates through the template index.
add_executable(iamri_bench_templates templates.cc)
target_link_libraries(iamri_bench_templates PRIVATE iamri::core absl::flags absl::flags_parse
                      absl::strings)

# Tracking in streams (issue 12): a generated 30 fps sequence through core/tracker.h.
add_executable(iamri_bench_tracking tracking.cc)
target_link_libraries(iamri_bench_tracking PRIVATE iamri_bench_lib absl::flags absl::flags_parse
                      absl::str_format)
target_compile_definitions(iamri_bench_tracking PRIVATE IAMRI_DATA_DIR="${IAMRI_DATA_DIR}")

# Server load benchmark (not a test): iamri-server-loadbench --photos=.cache/opencv-doc/data.
# Latency percentiles from the command line's LatencyStats (client/cli_common.h).
add_executable(iamri-server-loadbench server_load_benchmark.cc)
target_link_libraries(iamri-server-loadbench PRIVATE iamri_server iamri_cli_common absl::flags
                      absl::flags_parse)

# Modules as bodies (issue 35): a generated box module seen all around, and a stream of it far.
add_executable(iamri_bench_modules modules.cc)
target_link_libraries(iamri_bench_modules PRIVATE iamri_bench_lib absl::flags absl::flags_parse
                      absl::str_format)
target_compile_definitions(iamri_bench_modules PRIVATE IAMRI_DATA_DIR="${IAMRI_DATA_DIR}")
