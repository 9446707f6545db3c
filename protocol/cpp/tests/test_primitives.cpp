// Tests for the header-only protocol primitives: CRC-16, SHA-256,
// HMAC-SHA256, COBS and the COBS stream deframer.

#include <gtest/gtest.h>

#include <cstdint>
#include <cstring>
#include <string>
#include <vector>

#include "floorloop/protocol/cobs.hpp"
#include "floorloop/protocol/crc16.hpp"
#include "floorloop/protocol/hmac_sha256.hpp"
#include "floorloop/protocol/sha256.hpp"

namespace fp = floorloop::protocol;

namespace {

using Bytes = std::vector<uint8_t>;

Bytes bytes_of(const std::string& s) { return Bytes(s.begin(), s.end()); }

std::string to_hex(const uint8_t* p, size_t n) {
  static const char kDigits[] = "0123456789abcdef";
  std::string s;
  for (size_t i = 0; i < n; ++i) {
    s += kDigits[p[i] >> 4];
    s += kDigits[p[i] & 0x0F];
  }
  return s;
}

// Deterministic generator so failures reproduce; no <random> needed.
struct Lcg {
  uint32_t state;
  uint8_t next_byte() {
    state = state * 1664525u + 1013904223u;
    return static_cast<uint8_t>(state >> 24);
  }
  uint32_t next_below(uint32_t bound) {
    state = state * 1664525u + 1013904223u;
    return (state >> 8) % bound;
  }
};

std::string sha256_hex(const Bytes& data) {
  fp::Sha256 h;
  h.init();
  h.update(data.data(), data.size());
  uint8_t digest[fp::kSha256DigestSize];
  h.finish(digest);
  return to_hex(digest, sizeof(digest));
}

std::string hmac_hex(const Bytes& key, const Bytes& data) {
  fp::HmacSha256 mac;
  mac.init(key.data(), key.size());
  mac.update(data.data(), data.size());
  uint8_t tag[fp::kSha256DigestSize];
  mac.finish(tag);
  return to_hex(tag, sizeof(tag));
}

Bytes encode(const Bytes& in) {
  Bytes out(fp::cobs_max_encoded_size(in.size()));
  const size_t n = fp::cobs_encode(in.data(), in.size(), out.data(), out.size());
  out.resize(n);
  return out;
}

fp::CobsResult decode(const Bytes& in, Bytes* out, size_t cap) {
  out->assign(cap, 0xEE);
  size_t len = 0;
  const fp::CobsResult r = fp::cobs_decode(in.data(), in.size(), out->data(), cap, &len);
  out->resize(len);
  return r;
}

Bytes counting(uint8_t first, size_t n) {
  Bytes b;
  for (size_t i = 0; i < n; ++i) b.push_back(static_cast<uint8_t>(first + i));
  return b;
}

// Pushes every byte; returns the frames completed along the way.
template <size_t kMax>
std::vector<Bytes> feed(fp::CobsDeframer<kMax>* d, const Bytes& stream) {
  std::vector<Bytes> frames;
  for (uint8_t b : stream) {
    if (d->push(b)) frames.emplace_back(d->frame(), d->frame() + d->frame_size());
  }
  return frames;
}

Bytes framed(const Bytes& payload) {
  Bytes wire = encode(payload);
  wire.push_back(0x00);
  return wire;
}

}  // namespace

// ---------------------------------------------------------------- CRC-16

TEST(Crc16, CheckValue) {
  const Bytes msg = bytes_of("123456789");
  EXPECT_EQ(fp::crc16(msg.data(), msg.size()), 0x6F91);
  EXPECT_EQ(fp::crc16(nullptr, 0), fp::kCrcInit);
}

TEST(Crc16, IncrementalMatchesOneShot) {
  Lcg rng{1};
  Bytes data(777);
  for (auto& b : data) b = rng.next_byte();
  const uint16_t whole = fp::crc16(data.data(), data.size());

  for (size_t split = 0; split <= data.size(); split += 37) {
    uint16_t crc = fp::crc16_update(fp::kCrcInit, data.data(), split);
    crc = fp::crc16_update(crc, data.data() + split, data.size() - split);
    EXPECT_EQ(crc, whole) << "split at " << split;
  }
  uint16_t bytewise = fp::kCrcInit;
  for (uint8_t b : data) bytewise = fp::crc16_accumulate(bytewise, b);
  EXPECT_EQ(bytewise, whole);
}

// Every length and start offset against the polynomial bit by bit: the host build's eight-byte
// steps (FLOORLOOP_CRC16_BYTE_TABLE) and their byte-wise tail, and the firmware's nibble table.
TEST(Crc16, MatchesBitwiseAtEveryLengthAndOffset) {
  Lcg rng{7};
  Bytes data(160);
  for (auto& b : data) b = rng.next_byte();
  for (size_t offset = 0; offset < 8; ++offset) {
    for (size_t len = 0; offset + len <= data.size(); ++len) {
      uint16_t reference = fp::kCrcInit;
      for (size_t i = offset; i < offset + len; ++i) {
        reference = static_cast<uint16_t>(reference ^ data[i]);
        for (int bit = 0; bit < 8; ++bit) {
          reference = static_cast<uint16_t>((reference & 1) ? (reference >> 1) ^ 0x8408 : reference >> 1);
        }
      }
      ASSERT_EQ(fp::crc16(data.data() + offset, len), reference) << "offset " << offset << " length " << len;
    }
  }
}

// ---------------------------------------------------------------- SHA-256

TEST(Sha256, FipsAbc) {
  EXPECT_EQ(sha256_hex(bytes_of("abc")),
            "ba7816bf8f01cfea414140de5dae2223b00361a396177a9cb410ff61f20015ad");
}

TEST(Sha256, FipsEmpty) {
  EXPECT_EQ(sha256_hex({}),
            "e3b0c44298fc1c149afbf4c8996fb92427ae41e4649b934ca495991b7852b855");
}

TEST(Sha256, Fips448Bit) {
  EXPECT_EQ(sha256_hex(bytes_of(
                "abcdbcdecdefdefgefghfghighijhijkijkljklmklmnlmnomnopnopq")),
            "248d6a61d20638b8e5c026930c3e6039a33ce45964ff2167f6ecedd419db06c1");
}

TEST(Sha256, FipsMillionAInOddChunks) {
  const Bytes chunk(997, 'a');
  const size_t kSizes[] = {1, 3, 7, 63, 64, 65, 127, 129, 997};
  fp::Sha256 h;
  h.init();
  size_t remaining = 1000000;
  for (size_t i = 0; remaining > 0; ++i) {
    size_t n = kSizes[i % (sizeof(kSizes) / sizeof(kSizes[0]))];
    if (n > remaining) n = remaining;
    h.update(chunk.data(), n);
    remaining -= n;
  }
  uint8_t digest[fp::kSha256DigestSize];
  h.finish(digest);
  EXPECT_EQ(to_hex(digest, sizeof(digest)),
            "cdc76e5c9914fb9281a1c7e284d73e67f1809a48a497200e046d39ccc7112cd0");
}

TEST(Sha256, PaddingBoundaries) {
  // Lengths around the 55/56/64-byte padding edges, checked bytewise against
  // the one-shot result.
  for (size_t len : {55u, 56u, 57u, 63u, 64u, 65u, 119u, 120u, 128u}) {
    Bytes data(len);
    for (size_t i = 0; i < len; ++i) data[i] = static_cast<uint8_t>(i * 7);
    fp::Sha256 h;
    h.init();
    for (uint8_t b : data) h.update(&b, 1);
    uint8_t digest[fp::kSha256DigestSize];
    h.finish(digest);
    EXPECT_EQ(to_hex(digest, sizeof(digest)), sha256_hex(data)) << len;
  }
}

// ------------------------------------------------------------ HMAC-SHA256
// RFC 4231 section 4.

TEST(HmacSha256, Rfc4231Case1) {
  EXPECT_EQ(hmac_hex(Bytes(20, 0x0b), bytes_of("Hi There")),
            "b0344c61d8db38535ca8afceaf0bf12b881dc200c9833da726e9376c2e32cff7");
}

TEST(HmacSha256, Rfc4231Case2) {
  EXPECT_EQ(hmac_hex(bytes_of("Jefe"), bytes_of("what do ya want for nothing?")),
            "5bdcc146bf60754e6a042426089575c75a003f089d2739839dec58b964ec3843");
}

TEST(HmacSha256, Rfc4231Case3) {
  EXPECT_EQ(hmac_hex(Bytes(20, 0xaa), Bytes(50, 0xdd)),
            "773ea91e36800e46854db8ebd09181a72959098b3ef8c122d9635514ced565fe");
}

TEST(HmacSha256, Rfc4231Case4) {
  EXPECT_EQ(hmac_hex(counting(0x01, 25), Bytes(50, 0xcd)),
            "82558a389a443c0ea4cc819899f2083a85f0faa3e578f8077a2e3ff46729665b");
}

TEST(HmacSha256, Rfc4231Case5Truncated) {
  // The RFC gives only the leftmost 128 bits for this case.
  EXPECT_EQ(hmac_hex(Bytes(20, 0x0c), bytes_of("Test With Truncation")).substr(0, 32),
            "a3b6167473100ee06e0c796c2955552b");
}

TEST(HmacSha256, Rfc4231Case6LongKey) {
  EXPECT_EQ(hmac_hex(Bytes(131, 0xaa),
                     bytes_of("Test Using Larger Than Block-Size Key - Hash Key First")),
            "60e431591ee0b67f0d8a26aacbf5b77f8e0bc6213728c5140546040f0ee37f54");
}

TEST(HmacSha256, Rfc4231Case7LongKeyAndData) {
  EXPECT_EQ(hmac_hex(Bytes(131, 0xaa),
                     bytes_of("This is a test using a larger than block-size key "
                              "and a larger than block-size data. The key needs "
                              "to be hashed before being used by the HMAC "
                              "algorithm.")),
            "9b09ffa71b942fcb27635fbcd5b0e944bfdc63644f0713938a7f51535c3a35e2");
}

TEST(HmacSha256, StreamingMatchesOneShot) {
  const Bytes key = bytes_of("Jefe");
  const Bytes data = bytes_of("what do ya want for nothing?");
  fp::HmacSha256 mac;
  mac.init(key.data(), key.size());
  for (uint8_t b : data) mac.update(&b, 1);
  uint8_t tag[fp::kSha256DigestSize];
  mac.finish(tag);
  EXPECT_EQ(to_hex(tag, sizeof(tag)), hmac_hex(key, data));
}

TEST(ConstantTimeEqual, ComparesAllBytes) {
  const Bytes a = counting(0, 32);
  Bytes b = a;
  EXPECT_TRUE(fp::constant_time_equal(a.data(), b.data(), a.size()));
  EXPECT_TRUE(fp::constant_time_equal(a.data(), b.data(), 0));
  for (size_t i = 0; i < b.size(); ++i) {
    b[i] ^= 0x01;
    EXPECT_FALSE(fp::constant_time_equal(a.data(), b.data(), b.size())) << i;
    b[i] ^= 0x01;
  }
  b[31] = 0xFF;
  EXPECT_TRUE(fp::constant_time_equal(a.data(), b.data(), 31));
}

// -------------------------------------------------------------------- COBS

TEST(Cobs, MaxEncodedSize) {
  EXPECT_EQ(fp::cobs_max_encoded_size(0), 1u);
  EXPECT_EQ(fp::cobs_max_encoded_size(253), 254u);
  EXPECT_EQ(fp::cobs_max_encoded_size(254), 256u);
  EXPECT_EQ(fp::cobs_max_encoded_size(1000), 1004u);
}

TEST(Cobs, StandardVectors) {
  struct Vector {
    Bytes raw;
    Bytes encoded;
  };
  Bytes run254 = counting(0x01, 254);
  Bytes enc254 = {0xFF};
  enc254.insert(enc254.end(), run254.begin(), run254.end());
  Bytes run255 = counting(0x01, 255);
  Bytes enc255 = enc254;
  enc255.push_back(0x02);
  enc255.push_back(0xFF);

  const Vector vectors[] = {
      {{}, {0x01}},
      {{0x00}, {0x01, 0x01}},
      {{0x00, 0x00}, {0x01, 0x01, 0x01}},
      {{0x11, 0x22, 0x00, 0x33}, {0x03, 0x11, 0x22, 0x02, 0x33}},
      {{0x11, 0x00}, {0x02, 0x11, 0x01}},
      {run254, enc254},
      {run255, enc255},
  };
  for (const Vector& v : vectors) {
    EXPECT_EQ(encode(v.raw), v.encoded) << "raw size " << v.raw.size();
    Bytes out;
    EXPECT_EQ(decode(v.encoded, &out, v.raw.size()), fp::CobsResult::kOk);
    EXPECT_EQ(out, v.raw);
  }
}

TEST(Cobs, FullBlockFollowedByZero) {
  Bytes raw = counting(0x01, 254);
  raw.push_back(0x00);
  Bytes expected = {0xFF};
  expected.insert(expected.end(), raw.begin(), raw.end() - 1);
  expected.push_back(0x01);
  expected.push_back(0x01);
  EXPECT_EQ(encode(raw), expected);
}

TEST(Cobs, EmptyInputDecodesToEmpty) {
  size_t len = 123;
  EXPECT_EQ(fp::cobs_decode(nullptr, 0, nullptr, 0, &len), fp::CobsResult::kOk);
  EXPECT_EQ(len, 0u);
}

TEST(Cobs, RoundTripRandomBuffers) {
  Lcg rng{0xC0B5};
  for (size_t len = 0; len <= 1000; ++len) {
    Bytes raw(len);
    for (auto& b : raw) {
      b = rng.next_byte();
      // Vary zero density: sparse (plain random), dense, and none at all
      // (which exercises long 254-byte blocks).
      if (len % 3 == 1) b &= 0x03;
      if (len % 3 == 2) b |= 0x01;
    }
    const Bytes enc = encode(raw);
    ASSERT_FALSE(enc.empty()) << len;
    ASSERT_LE(enc.size(), fp::cobs_max_encoded_size(len));
    for (uint8_t b : enc) ASSERT_NE(b, 0) << len;

    // Exact capacity suffices; one byte less must fail cleanly.
    Bytes tight(enc.size());
    EXPECT_EQ(fp::cobs_encode(raw.data(), raw.size(), tight.data(), tight.size()),
              enc.size());
    EXPECT_EQ(tight, enc);
    EXPECT_EQ(fp::cobs_encode(raw.data(), raw.size(), tight.data(), tight.size() - 1),
              0u)
        << len;

    Bytes dec;
    ASSERT_EQ(decode(enc, &dec, len), fp::CobsResult::kOk) << len;
    ASSERT_EQ(dec, raw) << len;

    // In-place decoding gives the same result.
    Bytes in_place = enc;
    size_t in_place_len = 0;
    ASSERT_EQ(fp::cobs_decode(in_place.data(), in_place.size(), in_place.data(),
                              in_place.size(), &in_place_len),
              fp::CobsResult::kOk);
    in_place.resize(in_place_len);
    ASSERT_EQ(in_place, raw) << len;
  }
}

TEST(Cobs, DecodeRejectsEmbeddedZero) {
  Bytes out;
  EXPECT_EQ(decode({0x03, 0x11, 0x00, 0x02, 0x33}, &out, 16), fp::CobsResult::kInvalid);
  EXPECT_EQ(decode({0x00}, &out, 16), fp::CobsResult::kInvalid);
  EXPECT_EQ(decode({0x02, 0x11, 0x00}, &out, 16), fp::CobsResult::kInvalid);
  EXPECT_TRUE(out.empty());
}

TEST(Cobs, DecodeRejectsCodePastEnd) {
  Bytes out;
  EXPECT_EQ(decode({0x05, 0x11, 0x22}, &out, 16), fp::CobsResult::kInvalid);
  EXPECT_EQ(decode({0x03, 0x11, 0x22, 0x03, 0x33}, &out, 16), fp::CobsResult::kInvalid);
  EXPECT_EQ(decode({0xFF}, &out, 300), fp::CobsResult::kInvalid);
  EXPECT_TRUE(out.empty());
}

TEST(Cobs, DecodeRejectsTooSmallOutput) {
  const Bytes enc = {0x03, 0x11, 0x22, 0x02, 0x33};  // decodes to 4 bytes
  Bytes out;
  EXPECT_EQ(decode(enc, &out, 4), fp::CobsResult::kOk);
  EXPECT_EQ(decode(enc, &out, 3), fp::CobsResult::kTooLong);
  EXPECT_EQ(decode(enc, &out, 2), fp::CobsResult::kTooLong);  // fails on the implied zero
  EXPECT_EQ(decode(enc, &out, 0), fp::CobsResult::kTooLong);
  EXPECT_TRUE(out.empty());
}

// --------------------------------------------------------------- Deframer

TEST(CobsDeframer, TwoFramesBackToBack) {
  fp::CobsDeframer<64> d;
  const Bytes a = {0x11, 0x22, 0x00, 0x33};
  const Bytes b = {0x00, 0x00, 0x44};
  Bytes wire = framed(a);
  const Bytes wb = framed(b);
  wire.insert(wire.end(), wb.begin(), wb.end());
  const auto frames = feed(&d, wire);
  ASSERT_EQ(frames.size(), 2u);
  EXPECT_EQ(frames[0], a);
  EXPECT_EQ(frames[1], b);
  EXPECT_EQ(d.dropped(), 0u);
}

TEST(CobsDeframer, EmptyFramesIgnored) {
  fp::CobsDeframer<64> d;
  Bytes wire = {0x00, 0x00, 0x00};
  const Bytes f = framed({0x42});
  wire.insert(wire.end(), f.begin(), f.end());
  wire.insert(wire.end(), {0x00, 0x00});
  const auto frames = feed(&d, wire);
  ASSERT_EQ(frames.size(), 1u);
  EXPECT_EQ(frames[0], Bytes{0x42});
  EXPECT_EQ(d.dropped(), 0u);
}

TEST(CobsDeframer, GarbageBeforeFrame) {
  fp::CobsDeframer<64> d;
  // A code byte that runs past the delimiter: invalid, so it is dropped.
  Bytes wire = {0x09, 0x13, 0x37, 0x00};
  const Bytes payload = {0x01, 0x02, 0x00, 0x03};
  const Bytes f = framed(payload);
  wire.insert(wire.end(), f.begin(), f.end());
  const auto frames = feed(&d, wire);
  ASSERT_EQ(frames.size(), 1u);
  EXPECT_EQ(frames[0], payload);
  EXPECT_EQ(d.dropped(), 1u);
}

TEST(CobsDeframer, OverlongRunThenValidFrame) {
  fp::CobsDeframer<16> d;
  Bytes wire(500, 0x5A);  // far beyond the buffer, no delimiter
  wire.push_back(0x00);
  const Bytes payload = {0xDE, 0xAD, 0x00, 0xBE, 0xEF};
  const Bytes f = framed(payload);
  wire.insert(wire.end(), f.begin(), f.end());
  const auto frames = feed(&d, wire);
  ASSERT_EQ(frames.size(), 1u);
  EXPECT_EQ(frames[0], payload);
  EXPECT_EQ(d.dropped(), 1u);
}

TEST(CobsDeframer, MaxSizeFrameFitsAndOneMoreDoesNot) {
  fp::CobsDeframer<16> d;
  const Bytes max_frame(16, 0x77);
  auto frames = feed(&d, framed(max_frame));
  ASSERT_EQ(frames.size(), 1u);
  EXPECT_EQ(frames[0], max_frame);

  frames = feed(&d, framed(Bytes(17, 0x77)));
  EXPECT_TRUE(frames.empty());
  frames = feed(&d, framed(Bytes(17, 0x00)));
  EXPECT_TRUE(frames.empty());
  EXPECT_EQ(d.dropped(), 2u);
}

TEST(CobsDeframer, DecodedTooLongIsDropped) {
  // 256 code bytes of 0x01 fit the encoded buffer of a 254-byte deframer but
  // decode to 255 zeros.
  fp::CobsDeframer<254> d;
  static_assert(fp::CobsDeframer<254>::kBufferSize == 256, "buffer size");
  Bytes wire(256, 0x01);
  wire.push_back(0x00);
  EXPECT_TRUE(feed(&d, wire).empty());
  EXPECT_EQ(d.dropped(), 1u);

  Bytes ok(255, 0x01);  // 254 zeros: exactly fits
  ok.push_back(0x00);
  const auto frames = feed(&d, ok);
  ASSERT_EQ(frames.size(), 1u);
  EXPECT_EQ(frames[0], Bytes(254, 0x00));
}

TEST(CobsDeframer, NoiseFloodInterleavedWithFrames) {
  constexpr size_t kMax = 200;
  fp::CobsDeframer<kMax> d;
  Lcg rng{0xF100D};
  size_t noise_total = 0;
  size_t valid_frames = 0;
  while (noise_total < 100 * 1024) {
    // Noise: random bytes (with the odd 0x00), sometimes a long zero-free
    // run that overflows the buffer.
    const size_t noise_len = rng.next_below(2000);
    const bool zero_free = rng.next_below(4) == 0;
    for (size_t i = 0; i < noise_len; ++i) {
      uint8_t b = rng.next_byte();
      if (zero_free) b |= 0x80;
      d.push(b);
    }
    noise_total += noise_len;

    // A valid frame after a delimiter must always come through intact.
    Bytes payload(rng.next_below(kMax + 1));
    for (auto& b : payload) b = rng.next_byte();
    Bytes wire = {0x00};
    const Bytes f = framed(payload);
    wire.insert(wire.end(), f.begin(), f.end());
    for (size_t i = 0; i + 1 < wire.size(); ++i) {
      d.push(wire[i]);
    }
    ASSERT_TRUE(d.push(wire.back())) << "frame " << valid_frames;
    ASSERT_EQ(Bytes(d.frame(), d.frame() + d.frame_size()), payload)
        << "frame " << valid_frames;
    ++valid_frames;
  }
  EXPECT_GT(valid_frames, 50u);
  EXPECT_GT(d.dropped(), 0u);
}

TEST(CobsDeframer, ResetDiscardsPartialFrame) {
  fp::CobsDeframer<16> d;
  feed(&d, {0x05, 0x11});
  d.reset();
  const auto frames = feed(&d, framed({0x22}));
  ASSERT_EQ(frames.size(), 1u);
  EXPECT_EQ(frames[0], Bytes{0x22});
}
