# Protocol codec component: header-only C++17 primitives shared by the
# ESP8266 firmware and the host stack, plus their host-side unit tests and the
# C ABI that Python loads through ctypes.
cmake_minimum_required(VERSION 3.25)

add_library(floorloop_protocol INTERFACE)
target_include_directories(floorloop_protocol
  INTERFACE ${CMAKE_CURRENT_SOURCE_DIR}/include)
target_compile_features(floorloop_protocol INTERFACE cxx_std_17)

# Everything built here compiles warning-free, in standard C++.
function(floorloop_strict target)
  set_target_properties(${target} PROPERTIES CXX_EXTENSIONS OFF)
  target_compile_options(${target} PRIVATE -Wall -Wextra -Werror -pedantic)
endfunction()

# libfloorloop_protocol_c.so: the codec behind a small extern "C" ABI (protocol/native.py).
add_library(floorloop_protocol_c SHARED c_api.cpp)
target_link_libraries(floorloop_protocol_c PRIVATE floorloop_protocol)
set_target_properties(floorloop_protocol_c PROPERTIES
  CXX_VISIBILITY_PRESET hidden  # only the FL_API functions are exported
  VISIBILITY_INLINES_HIDDEN ON)
floorloop_strict(floorloop_protocol_c)
# On the host the codec hashes with OpenSSL's SHA-256 (sha256_openssl.hpp, the CPU's SHA extensions)
# and computes the CRC eight bytes a step (crc16.hpp); the firmware, and every firmware build here,
# keeps the portable SHA-256 and the nibble-table CRC.
find_package(OpenSSL REQUIRED COMPONENTS Crypto)
set(FLOORLOOP_HOST_CODEC FLOORLOOP_SHA256_OPENSSL FLOORLOOP_CRC16_BYTE_TABLE)
target_compile_definitions(floorloop_protocol_c PRIVATE ${FLOORLOOP_HOST_CODEC})
target_link_libraries(floorloop_protocol_c PRIVATE OpenSSL::Crypto)

find_package(GTest REQUIRED)
include(GoogleTest)

add_executable(protocol_primitives_test tests/test_primitives.cpp)
target_link_libraries(protocol_primitives_test
  PRIVATE floorloop_protocol GTest::gtest_main)
floorloop_strict(protocol_primitives_test)
gtest_discover_tests(protocol_primitives_test)

# The shared vectors (protocol/vectors/*.json) as a C++ header, regenerated when they change.
find_package(Python3 REQUIRED COMPONENTS Interpreter)
set(VECTORS_DIR ${CMAKE_CURRENT_SOURCE_DIR}/../vectors)
set(VECTORS_HEADER ${CMAKE_CURRENT_BINARY_DIR}/generated/shared_vectors.hpp)
add_custom_command(
  OUTPUT ${VECTORS_HEADER}
  COMMAND ${Python3_EXECUTABLE} ${CMAKE_CURRENT_SOURCE_DIR}/tests/vectors_to_cpp.py
          ${VECTORS_DIR}/valid.json ${VECTORS_DIR}/invalid.json ${VECTORS_HEADER}
  DEPENDS ${VECTORS_DIR}/valid.json ${VECTORS_DIR}/invalid.json tests/vectors_to_cpp.py
  COMMENT "Converting the shared protocol vectors to C++"
  VERBATIM)

# Tests elsewhere (the firmware's command handler) link this to include shared_vectors.hpp.
add_custom_target(floorloop_protocol_vectors_header DEPENDS ${VECTORS_HEADER})
add_library(floorloop_protocol_vectors INTERFACE)
target_include_directories(floorloop_protocol_vectors INTERFACE ${CMAKE_CURRENT_BINARY_DIR}/generated)
add_dependencies(floorloop_protocol_vectors floorloop_protocol_vectors_header)

add_executable(protocol_codec_test tests/test_codec.cpp)
target_link_libraries(protocol_codec_test
  PRIVATE floorloop_protocol floorloop_protocol_vectors GTest::gtest_main)
floorloop_strict(protocol_codec_test)
gtest_discover_tests(protocol_codec_test)

# The same primitive and vector tests on the host back-ends (OpenSSL's SHA-256, the sliced-table CRC).
foreach(test primitives codec)
  add_executable(protocol_${test}_openssl_test tests/test_${test}.cpp)
  target_link_libraries(protocol_${test}_openssl_test
    PRIVATE floorloop_protocol floorloop_protocol_vectors OpenSSL::Crypto GTest::gtest_main)
  target_compile_definitions(protocol_${test}_openssl_test PRIVATE ${FLOORLOOP_HOST_CODEC})
  floorloop_strict(protocol_${test}_openssl_test)
  gtest_discover_tests(protocol_${test}_openssl_test TEST_PREFIX openssl.)
endforeach()
