# libFuzzer targets (IAMRI_FUZZ=ON, clang, ASan + UBSan): built and run by scripts/fuzz.sh, each
# from its seed corpus in the folder of its name (written by fuzz_make_seeds).
add_library(iamri_fuzz_support STATIC fuzz_support.cc)
target_link_libraries(iamri_fuzz_support PUBLIC iamri_server opencv_imgproc)

foreach(target frame_decoder template_registration identify_request)
  add_executable(fuzz_${target} fuzz_${target}.cc)
  target_link_libraries(fuzz_${target} PRIVATE iamri_fuzz_support)
  target_link_options(fuzz_${target} PRIVATE -fsanitize=fuzzer)
endforeach()

add_executable(fuzz_make_seeds make_seeds.cc)
target_link_libraries(fuzz_make_seeds PRIVATE iamri_fuzz_support)
