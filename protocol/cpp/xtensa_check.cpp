// Compile check for the ESP8266 toolchain (C headers only, no C++ library):
// instantiates every protocol primitive behind an extern "C" entry point so
// nothing is optimised away. Not linked into anything.
//
//   xtensa-lx106-elf-g++ -std=c++17 -Os -fno-exceptions -fno-rtti
//     -mlongcalls -ffunction-sections -fdata-sections -Wall -Wextra -Werror
//     -c protocol/cpp/xtensa_check.cpp -I protocol/cpp/include -o /tmp/x.o

#include "floorloop/protocol/cobs.hpp"
#include "floorloop/protocol/crc16.hpp"
#include "floorloop/protocol/hmac_sha256.hpp"
#include "floorloop/protocol/sha256.hpp"

namespace fp = floorloop::protocol;

namespace {
// A static instance must be constant-initialised: no global constructor.
fp::CobsDeframer<281> g_deframer;
}  // namespace

extern "C" {

uint16_t fl_check_crc(const uint8_t* data, size_t len) {
  return fp::crc16(data, len);
}

uint16_t fl_check_crc_update(uint16_t crc, const uint8_t* data, size_t len) {
  return fp::crc16_accumulate(fp::crc16_update(crc, data, len), 0x5A);
}

void fl_check_sha256(const uint8_t* data, size_t len, uint8_t* out) {
  fp::Sha256 h;
  h.init();
  h.update(data, len);
  h.finish(out);
}

void fl_check_hmac(const uint8_t* key, size_t key_len, const uint8_t* data,
                   size_t len, uint8_t* out) {
  fp::HmacSha256 mac;
  mac.init(key, key_len);
  mac.update(data, len);
  mac.finish(out);
}

bool fl_check_equal(const uint8_t* a, const uint8_t* b, size_t len) {
  return fp::constant_time_equal(a, b, len);
}

size_t fl_check_cobs_encode(const uint8_t* in, size_t n, uint8_t* out,
                            size_t out_cap) {
  if (fp::cobs_max_encoded_size(n) > out_cap) return 0;
  return fp::cobs_encode(in, n, out, out_cap);
}

int fl_check_cobs_decode(const uint8_t* in, size_t n, uint8_t* out,
                         size_t out_cap, size_t* out_len) {
  return static_cast<int>(fp::cobs_decode(in, n, out, out_cap, out_len));
}

// Feeds one byte; returns the decoded frame size when a frame completes,
// otherwise -1.
int fl_check_deframer_push(uint8_t byte, const uint8_t** frame,
                           uint32_t* dropped) {
  const bool done = g_deframer.push(byte);
  *dropped = g_deframer.dropped();
  if (!done) return -1;
  *frame = g_deframer.frame();
  return static_cast<int>(g_deframer.frame_size());
}

}  // extern "C"
