// Consistent Overhead Byte Stuffing (Cheshire & Baker, 1999), plus a stream
// deframer for serial links where frames are delimited by 0x00.
//
// Encoded data never contains 0x00; the delimiter itself is not part of the
// encoded form produced or consumed by cobs_encode()/cobs_decode().
//
// Header-only and freestanding: only C headers, no heap, no exceptions.
#pragma once

#include <stddef.h>
#include <stdint.h>

namespace floorloop {
namespace protocol {

// Worst case: one code byte per started run of 254 data bytes, plus one.
inline constexpr size_t cobs_max_encoded_size(size_t n) {
  return n + n / 254 + 1;
}

// Encodes `n` bytes from `in` into `out`. Returns the number of bytes
// written, or 0 if `out_cap` is too small (a valid encoding is never empty).
// `in` and `out` must not overlap.
inline size_t cobs_encode(const uint8_t* in, size_t n, uint8_t* out,
                          size_t out_cap) {
  if (out_cap == 0) return 0;
  size_t code_pos = 0;  // where the current block's code byte goes
  size_t w = 1;         // next write position
  uint8_t code = 1;     // 1 + data bytes in the current block

  for (size_t i = 0; i < n; ++i) {
    if (in[i] != 0) {
      if (w >= out_cap) return 0;
      out[w++] = in[i];
      ++code;
      if (code != 0xFF) continue;
      // A full block of 254 bytes carries no implied zero. If it is the last
      // block, no further code byte follows (the "phantom zero" rule).
      if (i + 1 == n) break;
    }
    // Close the current block (at a zero or a full block) and open the next.
    out[code_pos] = code;
    if (w >= out_cap) return 0;
    code_pos = w++;
    code = 1;
  }
  out[code_pos] = code;
  return w;
}

enum class CobsResult : uint8_t {
  kOk,
  kInvalid,  // a zero byte in the input, or a code byte running past the end
  kTooLong,  // the decoded data does not fit in out_cap
};

// Decodes `n` bytes of COBS data (without the 0x00 delimiter). On success
// stores the decoded length in *out_len; on failure *out_len is 0. Empty
// input decodes to empty output.
//
// Decoding in place (out == in) is supported: every output byte is written
// strictly after the input byte at that position has been read, because
// each block's code byte is consumed without producing output.
inline CobsResult cobs_decode(const uint8_t* in, size_t n, uint8_t* out,
                              size_t out_cap, size_t* out_len) {
  *out_len = 0;
  size_t r = 0;
  size_t w = 0;
  while (r < n) {
    const uint8_t code = in[r++];
    if (code == 0) return CobsResult::kInvalid;
    for (uint8_t k = 1; k < code; ++k) {
      if (r >= n) return CobsResult::kInvalid;
      const uint8_t byte = in[r++];
      if (byte == 0) return CobsResult::kInvalid;
      if (w >= out_cap) return CobsResult::kTooLong;
      out[w++] = byte;
    }
    // Every block except a full one implies a zero, unless it is the last.
    if (code != 0xFF && r < n) {
      if (w >= out_cap) return CobsResult::kTooLong;
      out[w++] = 0;
    }
  }
  *out_len = w;
  return CobsResult::kOk;
}

// Reassembles 0x00-delimited COBS frames from a byte stream and decodes
// them into frames of at most kMaxFrame bytes.
//
// Empty frames (consecutive delimiters) are ignored, so senders may lead
// each frame with a 0x00 to flush line noise. A frame that overflows the
// buffer is discarded up to the next 0x00, which is how the deframer
// resynchronises after garbage. Frames are decoded in place, so the RAM
// cost is just the encoded buffer.
//
// Constant-initialised (constexpr constructor), so a static instance needs
// no global constructor.
template <size_t kMaxFrame>
class CobsDeframer {
 public:
  static_assert(kMaxFrame > 0, "CobsDeframer needs room for a frame");
  static constexpr size_t kBufferSize = cobs_max_encoded_size(kMaxFrame);

  constexpr CobsDeframer() = default;

  // Feeds one byte. Returns true when it completed a frame, which is then
  // available through frame()/frame_size() until the next push().
  bool push(uint8_t byte) {
    frame_size_ = 0;
    if (byte != 0) {
      if (discarding_) return false;
      if (len_ == kBufferSize) {
        // Too long to be a valid frame: drop it and skip to the next 0x00.
        ++dropped_;
        discarding_ = true;
        len_ = 0;
        return false;
      }
      buf_[len_++] = byte;
      return false;
    }

    // A delimiter ends the current frame.
    const size_t encoded_len = len_;
    len_ = 0;
    if (discarding_) {
      discarding_ = false;
      return false;
    }
    if (encoded_len == 0) return false;
    size_t decoded_len = 0;
    if (cobs_decode(buf_, encoded_len, buf_, kMaxFrame, &decoded_len) !=
        CobsResult::kOk) {
      ++dropped_;
      return false;
    }
    frame_size_ = decoded_len;
    return true;
  }

  const uint8_t* frame() const { return buf_; }
  size_t frame_size() const { return frame_size_; }

  // Frames dropped so far because they were invalid COBS or too long.
  uint32_t dropped() const { return dropped_; }

  // Forgets any partial frame, e.g. after the link was reopened.
  void reset() {
    len_ = 0;
    frame_size_ = 0;
    discarding_ = false;
  }

 private:
  uint8_t buf_[kBufferSize] = {};
  size_t len_ = 0;         // encoded bytes collected for the current frame
  size_t frame_size_ = 0;  // decoded size, valid only after push() -> true
  uint32_t dropped_ = 0;
  bool discarding_ = false;  // skipping an over-long frame until 0x00
};

}  // namespace protocol
}  // namespace floorloop
