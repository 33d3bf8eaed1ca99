cmake_minimum_required(VERSION 3.25)
project(iamri VERSION 0.1.0 DESCRIPTION "Illumination adaptive modular robot identification" LANGUAGES CXX)

set(CMAKE_CXX_STANDARD 17)
set(CMAKE_CXX_STANDARD_REQUIRED ON)
set(CMAKE_CXX_EXTENSIONS OFF)
set(CMAKE_EXPORT_COMPILE_COMMANDS ON)
if(NOT CMAKE_BUILD_TYPE AND NOT CMAKE_CONFIGURATION_TYPES)
  set(CMAKE_BUILD_TYPE Release CACHE STRING "Build type" FORCE)
endif()

option(IAMRI_WERROR "Treat compiler warnings as errors (on in CI)" OFF)
option(IAMRI_BUILD_TESTS "Build the GoogleTest suites" ON)
# libFuzzer targets (tests/fuzz, scripts/fuzz.sh): clang only; every library is then built with
# ASan, UBSan and libFuzzer's coverage instrumentation.
option(IAMRI_FUZZ "Build the libFuzzer targets (clang, ASan + UBSan)" OFF)
# ASan + UBSan, or TSan, for every target (the presets asan and tsan, scripts/sanitize.sh).
set(IAMRI_SANITIZE "" CACHE STRING "Sanitizers for every target: empty, address-undefined or thread")
set_property(CACHE IAMRI_SANITIZE PROPERTY STRINGS "" address-undefined thread)
# Folder holding Debian's opencv-doc example photographs (box.png, graf1.png, ...);
# scripts/fetch-data.sh fills it.
set(IAMRI_DATA_DIR "${CMAKE_SOURCE_DIR}/.cache/opencv-doc/data" CACHE PATH
    "Folder with the opencv-doc example photographs")
# The public Oxford affine benchmark (real photographs with true homographies).
set(IAMRI_OXFORD_DIR "${CMAKE_SOURCE_DIR}/../shared/datasets/oxford-affine" CACHE PATH
    "Folder of the Oxford affine benchmark")

add_compile_options(-Wall -Wextra)
if(IAMRI_WERROR)
  add_compile_options(-Werror)
endif()
if(IAMRI_FUZZ)
  if(NOT CMAKE_CXX_COMPILER_ID STREQUAL "Clang")
    message(FATAL_ERROR "IAMRI_FUZZ needs clang (scripts/fuzz.sh sets CXX=clang++-14)")
  endif()
  set(IAMRI_SANITIZE address-undefined)
  add_compile_options(-fsanitize=fuzzer-no-link)
endif()
if(IAMRI_SANITIZE STREQUAL "address-undefined")
  # Every UBSan finding stops the process, so a test or fuzz run fails on it.
  add_compile_options(-fsanitize=address,undefined -fno-sanitize-recover=all
                      -fno-omit-frame-pointer)
  add_link_options(-fsanitize=address,undefined)
elseif(IAMRI_SANITIZE STREQUAL "thread")
  add_compile_options(-fsanitize=thread -fno-omit-frame-pointer)
  add_link_options(-fsanitize=thread)
  # Our calls to absl::Mutex / absl::CondVar go through TSan annotations (see the source file).
  foreach(symbol Mutex4LockEv Mutex6UnlockEv Mutex10ReaderLockEv Mutex12ReaderUnlockEv
          Mutex7TryLockEv Mutex13ReaderTryLockEv Mutex8LockWhenERKNS0_9ConditionE
          Mutex14ReaderLockWhenERKNS0_9ConditionE
          Mutex19LockWhenWithTimeoutERKNS0_9ConditionENS0_8DurationE
          Mutex20LockWhenWithDeadlineERKNS0_9ConditionENS0_4TimeE Mutex5AwaitERKNS0_9ConditionE
          Mutex16AwaitWithTimeoutERKNS0_9ConditionENS0_8DurationE
          Mutex17AwaitWithDeadlineERKNS0_9ConditionENS0_4TimeE MutexD1Ev MutexD2Ev
          CondVar4WaitEPNS0_5MutexE CondVar15WaitWithTimeoutEPNS0_5MutexENS0_8DurationE
          CondVar16WaitWithDeadlineEPNS0_5MutexENS0_4TimeE)
    string(REGEX MATCH "^(Mutex|CondVar)" class "${symbol}")
    string(LENGTH "${class}" length)
    add_link_options(-Wl,--wrap=_ZN4absl7debian3${length}${symbol})
  endforeach()
elseif(NOT IAMRI_SANITIZE STREQUAL "")
  message(FATAL_ERROR "IAMRI_SANITIZE: address-undefined, thread or empty, got ${IAMRI_SANITIZE}")
endif()

find_package(OpenCV 4.6 REQUIRED COMPONENTS core imgproc imgcodecs features2d calib3d video videoio)
find_package(absl REQUIRED)
find_package(Eigen3 3.4 REQUIRED NO_MODULE)
find_package(Threads REQUIRED)
if(IAMRI_SANITIZE STREQUAL "thread")
  # Shared, so that every executable finds the wrappers wherever its calls come from.
  add_library(iamri_tsan_absl SHARED tests/sanitizers/tsan_absl_annotations.cc)
  target_link_libraries(iamri_tsan_absl PUBLIC absl::synchronization)
endif()

if(IAMRI_BUILD_TESTS)
  find_package(GTest REQUIRED)
  enable_testing()
  include(GoogleTest)
endif()

add_subdirectory(core)
add_subdirectory(bench)
add_subdirectory(proto)
add_subdirectory(server)
add_subdirectory(client)
if(IAMRI_BUILD_TESTS)
  add_subdirectory(tests)
endif()
if(IAMRI_FUZZ)
  add_subdirectory(tests/fuzz)
endif()

# TSan builds: every executable links the absl::Mutex annotations (not the libraries, which are
# installed and exported without them).
function(iamri_link_tsan_annotations dir)
  get_property(targets DIRECTORY "${dir}" PROPERTY BUILDSYSTEM_TARGETS)
  foreach(target ${targets})
    get_target_property(type ${target} TYPE)
    if(type STREQUAL "EXECUTABLE")
      target_link_libraries(${target} PRIVATE iamri_tsan_absl)
    endif()
  endforeach()
  get_property(subdirs DIRECTORY "${dir}" PROPERTY SUBDIRECTORIES)
  foreach(subdir ${subdirs})
    iamri_link_tsan_annotations("${subdir}")
  endforeach()
endfunction()
if(IAMRI_SANITIZE STREQUAL "thread")
  iamri_link_tsan_annotations("${CMAKE_SOURCE_DIR}")
endif()
