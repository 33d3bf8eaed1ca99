# A program outside the iamri tree that uses the installed client (tests/install/run.sh).
cmake_minimum_required(VERSION 3.25)
project(iamri_consumer LANGUAGES CXX)
set(CMAKE_CXX_STANDARD 17)
find_package(iamri CONFIG REQUIRED)
add_executable(consumer main.cc)
target_link_libraries(consumer PRIVATE iamri::client)
