// HMAC-SHA256 (RFC 2104) with a streaming interface, and a constant-time
// comparison for checking received tags.
//
// Header-only and freestanding: only C headers, no heap, no exceptions.
#pragma once

#include <stddef.h>
#include <stdint.h>

#include "floorloop/protocol/sha256.hpp"

namespace floorloop {
namespace protocol {

// Streaming HMAC-SHA256. Trivially constructible: call init() before use,
// and again to reuse after finish(). The key itself is not retained; only
// the inner and outer hash states primed with the padded key are.
struct HmacSha256 {
  void init(const uint8_t* key, size_t key_len) {
    // K0: the key, or its hash if longer than a block, zero-padded to a block.
    uint8_t k0[kSha256BlockSize] = {};
    if (key_len > kSha256BlockSize) {
      Sha256 key_hash;
      key_hash.init();
      key_hash.update(key, key_len);
      key_hash.finish(k0);  // also wipes key_hash
    } else {
      for (size_t i = 0; i < key_len; ++i) k0[i] = key[i];
    }

    uint8_t pad[kSha256BlockSize];
    for (size_t i = 0; i < kSha256BlockSize; ++i) {
      pad[i] = static_cast<uint8_t>(k0[i] ^ 0x36);
    }
    inner_.init();
    inner_.update(pad, kSha256BlockSize);

    for (size_t i = 0; i < kSha256BlockSize; ++i) {
      pad[i] = static_cast<uint8_t>(k0[i] ^ 0x5c);
    }
    outer_.init();
    outer_.update(pad, kSha256BlockSize);

    detail::secure_zero(k0, sizeof(k0));
    detail::secure_zero(pad, sizeof(pad));
  }

  void update(const uint8_t* data, size_t len) { inner_.update(data, len); }

  // Writes the 32-byte tag; both hash contexts are wiped afterwards.
  void finish(uint8_t out[kSha256DigestSize]) {
    uint8_t inner_digest[kSha256DigestSize];
    inner_.finish(inner_digest);
    outer_.update(inner_digest, kSha256DigestSize);
    outer_.finish(out);
    detail::secure_zero(inner_digest, sizeof(inner_digest));
  }

 private:
  Sha256 inner_;
  Sha256 outer_;
};

// Compares two buffers in time that depends only on `len`, so a forger
// cannot learn how many leading bytes of a guessed tag were right.
inline bool constant_time_equal(const uint8_t* a, const uint8_t* b,
                                size_t len) {
  // volatile keeps the compiler from turning this into an early-exit loop.
  volatile uint8_t diff = 0;
  for (size_t i = 0; i < len; ++i) {
    diff = static_cast<uint8_t>(diff | (a[i] ^ b[i]));
  }
  return diff == 0;
}

}  // namespace protocol
}  // namespace floorloop
