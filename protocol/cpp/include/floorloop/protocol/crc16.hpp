// CRC-16/MCRF4XX: poly 0x1021 reflected (0x8408), init 0xFFFF, reflected
// input and output, no final xor. Check value for "123456789" is 0x6F91.
//
// Header-only and freestanding: only C headers, no heap, no exceptions.
#pragma once

#include <stddef.h>
#include <stdint.h>

namespace floorloop {
namespace protocol {

inline constexpr uint16_t kCrcInit = 0xFFFF;

namespace detail {

// kCrcNibbleTable[n] is the CRC register contribution of the 4-bit value n
// shifted out through the reflected polynomial. A 16-entry table costs 32
// bytes, against 512 for the usual byte-wise table.
inline constexpr uint16_t kCrcNibbleTable[16] = {
    0x0000, 0x1081, 0x2102, 0x3183, 0x4204, 0x5285, 0x6306, 0x7387,
    0x8408, 0x9489, 0xA50A, 0xB58B, 0xC60C, 0xD68D, 0xE70E, 0xF78F,
};

#if defined(FLOORLOOP_CRC16_BYTE_TABLE)
// A host build may trade 4 KiB of tables for speed (the host's C ABI library does,
// protocol/cpp/CMakeLists.txt): one lookup per byte instead of two, and eight bytes per step
// (slicing-by-8: entry[k][b] is byte b followed by k zero bytes), since a byte at a time is bound by
// the lookup chain's latency, not the table. Built from the nibble table at compile time, so both
// give the same CRC (checked below). The firmware keeps the nibble table.
struct CrcSliceTables {
  uint16_t entry[8][256];
};

inline constexpr CrcSliceTables make_crc_slice_tables() {
  CrcSliceTables table = {};
  for (unsigned byte = 0; byte < 256; ++byte) {
    uint16_t crc = static_cast<uint16_t>(byte);
    crc = static_cast<uint16_t>((crc >> 4) ^ kCrcNibbleTable[crc & 0x0F]);
    crc = static_cast<uint16_t>((crc >> 4) ^ kCrcNibbleTable[crc & 0x0F]);
    table.entry[0][byte] = crc;
  }
  for (unsigned k = 1; k < 8; ++k) {
    for (unsigned byte = 0; byte < 256; ++byte) {
      const uint16_t prev = table.entry[k - 1][byte];
      table.entry[k][byte] = static_cast<uint16_t>((prev >> 8) ^ table.entry[0][prev & 0xFF]);
    }
  }
  return table;
}

inline constexpr CrcSliceTables kCrcSliceTables = make_crc_slice_tables();
#endif

}  // namespace detail

// Feeds one byte into a running CRC. Reflected, so the low nibble goes first.
inline constexpr uint16_t crc16_accumulate(uint16_t crc, uint8_t byte) {
#if defined(FLOORLOOP_CRC16_BYTE_TABLE)
  return static_cast<uint16_t>((crc >> 8) ^ detail::kCrcSliceTables.entry[0][(crc ^ byte) & 0xFF]);
#else
  crc = static_cast<uint16_t>((crc >> 4) ^
                              detail::kCrcNibbleTable[(crc ^ byte) & 0x0F]);
  crc = static_cast<uint16_t>((crc >> 4) ^
                              detail::kCrcNibbleTable[(crc ^ (byte >> 4)) & 0x0F]);
  return crc;
#endif
}

// Continues a running CRC over `len` bytes; start from kCrcInit.
inline constexpr uint16_t crc16_update(uint16_t crc, const uint8_t* data,
                                       size_t len) {
  size_t i = 0;
#if defined(FLOORLOOP_CRC16_BYTE_TABLE)
  const auto& t = detail::kCrcSliceTables.entry;
  for (; len - i >= 8; i += 8) {
    const uint8_t* d = data + i;
    crc = static_cast<uint16_t>(t[7][(d[0] ^ crc) & 0xFF] ^ t[6][(d[1] ^ (crc >> 8)) & 0xFF] ^ t[5][d[2]] ^
                                t[4][d[3]] ^ t[3][d[4]] ^ t[2][d[5]] ^ t[1][d[6]] ^ t[0][d[7]]);
  }
#endif
  for (; i < len; ++i) crc = crc16_accumulate(crc, data[i]);
  return crc;
}

// One-shot CRC of a buffer.
inline constexpr uint16_t crc16(const uint8_t* data, size_t len) {
  return crc16_update(kCrcInit, data, len);
}

namespace detail {
// Compile-time self-check against the catalogue check value, so a wrong
// table can never be flashed.
inline constexpr uint8_t kCrcCheckInput[9] = {'1', '2', '3', '4', '5',
                                              '6', '7', '8', '9'};
static_assert(crc16(kCrcCheckInput, 9) == 0x6F91, "CRC-16/MCRF4XX check");
}  // namespace detail

}  // namespace protocol
}  // namespace floorloop
