# Protocol codec component: header-only C++17 primitives shared by the
# ESP8266 firmware and the host stack, plus their host-side unit tests.
cmake_minimum_required(VERSION 3.25)

add_library(floorloop_protocol INTERFACE)
target_include_directories(floorloop_protocol
  INTERFACE ${CMAKE_CURRENT_SOURCE_DIR}/include)
target_compile_features(floorloop_protocol INTERFACE cxx_std_17)

find_package(GTest REQUIRED)
include(GoogleTest)

add_executable(protocol_primitives_test tests/test_primitives.cpp)
target_link_libraries(protocol_primitives_test
  PRIVATE floorloop_protocol GTest::gtest_main)
set_target_properties(protocol_primitives_test PROPERTIES CXX_EXTENSIONS OFF)
target_compile_options(protocol_primitives_test
  PRIVATE -Wall -Wextra -Werror -pedantic)
gtest_discover_tests(protocol_primitives_test)
