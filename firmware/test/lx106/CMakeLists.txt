# ESP8266 (Xtensa lx106) checks: the host unit test of the ROM arithmetic stand-ins, and, when the
# cross toolchain and QEMU are installed, the bit-exactness replay of the control step under QEMU.
cmake_minimum_required(VERSION 3.25)

# rom_runtime.c is C (the top-level project enables only C++).
enable_language(C)

find_package(GTest REQUIRED)
include(GoogleTest)

# rom_runtime.c compiled for the host with every helper renamed test___xxx (ROM_RUNTIME_HOST_TEST),
# so that it never replaces the host's own libgcc; compared bit for bit with the host's hardware.
add_library(lx106_rom_runtime_host OBJECT rom_runtime.c)
target_compile_definitions(lx106_rom_runtime_host PUBLIC ROM_RUNTIME_HOST_TEST=1)
target_include_directories(lx106_rom_runtime_host PUBLIC ${CMAKE_CURRENT_SOURCE_DIR})
set_target_properties(lx106_rom_runtime_host PROPERTIES C_STANDARD 99 C_STANDARD_REQUIRED ON C_EXTENSIONS OFF)
target_compile_options(lx106_rom_runtime_host PRIVATE -Wall -Wextra -Werror -pedantic -ffp-contract=off)

add_executable(lx106_rom_runtime_test test_rom_runtime.cpp)
target_link_libraries(lx106_rom_runtime_test PRIVATE lx106_rom_runtime_host GTest::gtest_main)
set_target_properties(lx106_rom_runtime_test PROPERTIES CXX_EXTENSIONS OFF)
# -ffp-contract=off: the reference results must be single, separately rounded hardware operations.
target_compile_options(lx106_rom_runtime_test PRIVATE -Wall -Wextra -Werror -pedantic -ffp-contract=off)
gtest_discover_tests(lx106_rom_runtime_test)

# The control step on lx106 under QEMU vs x86-64 is run_qemu_test.py, which builds both itself;
# `make test` runs it directly so that its figures (instructions per step) are printed.
