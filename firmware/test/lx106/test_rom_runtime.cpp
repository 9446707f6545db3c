// Host test of rom_runtime.c: every helper, compiled for x86-64 under the name
// test___xxx (ROM_RUNTIME_HOST_TEST), against the host's hardware IEEE-754
// arithmetic (SSE, round to nearest even, no FTZ/DAZ) and integer ALU, bit for bit.
//
// Operands: uniformly random bit patterns (these include NaN, infinities and
// subnormals), a structured generator biased to the hard cases (extreme
// exponents, subnormals, mantissas with few or all bits set, near-halfway
// values), operand pairs with close exponents (cancellation, carry-out, ties),
// products near overflow and underflow, and the full cross product of a table
// of special values. Several million operations per helper.
//
// NaN results: the expected bits follow the documented rule (a NaN operand comes
// back quieted, the first if both are NaN; an invalid operation gives the x86
// default NaN). Where exactly one operand is a NaN, or none is, the hardware's
// bits are checked too; with two NaN operands the hardware result depends on the
// operand order the compiler chose, so only "one of the two" is checked.
#include <gtest/gtest.h>

#include <cmath>
#include <cstdint>
#include <cstring>
#include <limits>
#include <random>
#include <vector>

#define ROM_RUNTIME_HOST_TEST 1
#include "rom_runtime.h"

namespace {

constexpr int kRandomCount = 2000000;
constexpr int kStructuredCount = 1000000;

uint32_t fbits(float f) {
  uint32_t u;
  std::memcpy(&u, &f, sizeof u);
  return u;
}
float bitsf(uint32_t u) {
  float f;
  std::memcpy(&f, &u, sizeof f);
  return f;
}
uint64_t dbits(double d) {
  uint64_t u;
  std::memcpy(&u, &d, sizeof u);
  return u;
}
double bitsd(uint64_t u) {
  double d;
  std::memcpy(&d, &u, sizeof d);
  return d;
}

bool is_nan32(uint32_t u) { return (u & 0x7fffffffu) > 0x7f800000u; }
bool is_nan64(uint64_t u) { return (u & 0x7fffffffffffffffull) > 0x7ff0000000000000ull; }

// Hardware operations. volatile keeps the compiler from folding or reordering.
float hw_add(float a, float b) { volatile float x = a, y = b; return x + y; }
float hw_sub(float a, float b) { volatile float x = a, y = b; return x - y; }
float hw_mul(float a, float b) { volatile float x = a, y = b; return x * y; }
double hw_addd(double a, double b) { volatile double x = a, y = b; return x + y; }
double hw_subd(double a, double b) { volatile double x = a, y = b; return x - y; }
double hw_muld(double a, double b) { volatile double x = a, y = b; return x * y; }
double hw_divd(double a, double b) { volatile double x = a, y = b; return x / y; }

class Rng {
 public:
  explicit Rng(uint64_t seed) : gen_(seed) {}
  uint64_t u64() { return gen_(); }
  uint32_t u32() { return static_cast<uint32_t>(gen_() >> 32); }
  uint32_t below(uint32_t n) { return static_cast<uint32_t>(u64() % n); }
  bool coin() { return (u64() >> 63) != 0; }

  // A significand field of `bits` bits biased towards the hard patterns.
  uint64_t mantissa(int bits) {
    const uint64_t all = (uint64_t{1} << bits) - 1;
    switch (below(10)) {
      case 0: return 0;
      case 1: return all;
      case 2: return uint64_t{1} << below(bits);                  // one bit
      case 3: return all ^ (uint64_t{1} << below(bits));          // one bit clear
      case 4: return u64() & all & ~((uint64_t{1} << below(bits)) - 1);  // few low bits
      case 5: return (u64() & all) >> below(bits);                // few high bits
      case 6: return below(8);
      case 7: return all - below(8);
      default: return u64() & all;
    }
  }

  uint32_t structured32() {
    uint32_t e;
    switch (below(8)) {
      case 0: e = 0; break;                 // zero / subnormal
      case 1: e = 1 + below(3); break;      // smallest normals
      case 2: e = 252 + below(4); break;    // largest, inf / NaN
      case 3: e = 127 - 30 + below(60); break;
      default: e = below(256); break;
    }
    return (coin() ? 0x80000000u : 0u) | (e << 23) | static_cast<uint32_t>(mantissa(23));
  }

  uint64_t structured64() {
    uint64_t e;
    switch (below(8)) {
      case 0: e = 0; break;
      case 1: e = 1 + below(3); break;
      case 2: e = 2044 + below(4); break;
      case 3: e = 1023 - 60 + below(120); break;
      default: e = below(2048); break;
    }
    return (coin() ? 0x8000000000000000ull : 0u) | (e << 52) | mantissa(52);
  }

  // b with an exponent near a's (sign random): cancellation, carries and ties.
  uint32_t near32(uint32_t a) {
    int e = static_cast<int>((a >> 23) & 0xff) + static_cast<int>(below(61)) - 30;
    if (below(4) == 0) e = static_cast<int>((a >> 23) & 0xff) + static_cast<int>(below(5)) - 2;
    e = e < 0 ? 0 : (e > 254 ? 254 : e);
    uint32_t m = static_cast<uint32_t>(mantissa(23));
    if (below(4) == 0) m = (a & 0x7fffffu) ^ (uint32_t{1} << below(23));  // almost equal
    return (coin() ? 0x80000000u : 0u) | (static_cast<uint32_t>(e) << 23) | m;
  }

  uint64_t near64(uint64_t a) {
    int e = static_cast<int>((a >> 52) & 0x7ff) + static_cast<int>(below(121)) - 60;
    if (below(4) == 0) e = static_cast<int>((a >> 52) & 0x7ff) + static_cast<int>(below(5)) - 2;
    e = e < 0 ? 0 : (e > 2046 ? 2046 : e);
    uint64_t m = mantissa(52);
    if (below(4) == 0) m = (a & 0xfffffffffffffull) ^ (uint64_t{1} << below(52));
    return (coin() ? 0x8000000000000000ull : 0u) | (static_cast<uint64_t>(e) << 52) | m;
  }

  // A pair whose product lands near the overflow or underflow threshold.
  void product_edge32(uint32_t& a, uint32_t& b) {
    a = structured32() & 0x807fffffu;
    const int ea = 1 + static_cast<int>(below(254));
    const int target = below(2) ? 100 - static_cast<int>(below(130)) : 250 + static_cast<int>(below(8));
    int eb = target - ea + 127;
    eb = eb < 0 ? 0 : (eb > 254 ? 254 : eb);
    a |= static_cast<uint32_t>(ea) << 23;
    b = (coin() ? 0x80000000u : 0u) | (static_cast<uint32_t>(eb) << 23) | static_cast<uint32_t>(mantissa(23));
  }

  void product_edge64(uint64_t& a, uint64_t& b) {
    a = structured64() & 0x800fffffffffffffull;
    const int ea = 1 + static_cast<int>(below(2046));
    const int target = below(2) ? 100 - static_cast<int>(below(170)) : 2040 + static_cast<int>(below(10));
    int eb = target - ea + 1023;
    eb = eb < 0 ? 0 : (eb > 2046 ? 2046 : eb);
    a |= static_cast<uint64_t>(ea) << 52;
    b = (coin() ? 0x8000000000000000ull : 0u) | (static_cast<uint64_t>(eb) << 52) | mantissa(52);
  }

  // An integer of random bit length (small divisors, large dividends).
  uint64_t sized64() { return u64() >> below(64); }
  uint32_t sized32() { return u32() >> below(32); }

 private:
  std::mt19937_64 gen_;
};

std::vector<uint32_t> special32() {
  std::vector<uint32_t> v = {
      0x00000000, 0x00000001, 0x00000002, 0x00000003, 0x003fffff, 0x00400000, 0x007fffff,
      0x00800000, 0x00800001, 0x00ffffff, 0x01000000, 0x33000000, 0x33800000, 0x34000000,
      0x3f000000, 0x3f7fffff, 0x3f800000, 0x3f800001, 0x3fc00000, 0x3fffffff, 0x40000000,
      0x4b000000, 0x4b7fffff, 0x4b800000, 0x4f000000, 0x4f800000, 0x5f000000, 0x5f800000,
      0x7e7fffff, 0x7effffff, 0x7f000000, 0x7f7ffffe, 0x7f7fffff, 0x7f800000, 0x7f800001,
      0x7fa00000, 0x7fbfffff, 0x7fc00000, 0x7fc00001, 0x7fffffff, 0x3dcccccd, 0x40490fdb};
  const size_t n = v.size();
  for (size_t i = 0; i < n; ++i) v.push_back(v[i] | 0x80000000u);
  return v;
}

std::vector<uint64_t> special64() {
  std::vector<uint64_t> v = {
      0x0000000000000000, 0x0000000000000001, 0x0000000000000002, 0x0007ffffffffffff,
      0x0008000000000000, 0x000fffffffffffff, 0x0010000000000000, 0x0010000000000001,
      0x001fffffffffffff, 0x3ca0000000000000, 0x3cb0000000000000, 0x3fe0000000000000,
      0x3fefffffffffffff, 0x3ff0000000000000, 0x3ff0000000000001, 0x3ff8000000000000,
      0x3fffffffffffffff, 0x4000000000000000, 0x4330000000000000, 0x41dfffffffc00000,
      0x41e0000000000000, 0x41efffffffe00000, 0x41f0000000000000, 0x43e0000000000000,
      0x47efffffe0000000, 0x47efffff00000000, 0x36a0000000000000, 0x3690000000000000,
      0x7fdfffffffffffff, 0x7fe0000000000000, 0x7fefffffffffffff, 0x7ff0000000000000,
      0x7ff0000000000001, 0x7ff4000000000000, 0x7ff7ffffffffffff, 0x7ff8000000000000,
      0x7ff8000000000001, 0x7fffffffffffffff, 0x3fb999999999999a, 0x400921fb54442d18};
  const size_t n = v.size();
  for (size_t i = 0; i < n; ++i) v.push_back(v[i] | 0x8000000000000000ull);
  return v;
}

// Expected result of a binary op under the documented NaN rule, checking the
// hardware on the way. Returns false (with a gtest failure) on mismatch.
template <typename U, bool (*IsNan)(U)>
::testing::AssertionResult check_binary(const char* op, U a, U b, U got, U hw, U quiet) {
  U want = hw;
  if (IsNan(a) || IsNan(b)) {
    want = IsNan(a) ? (a | quiet) : (b | quiet);
    const bool hw_ok = IsNan(a) && IsNan(b) ? (hw == (a | quiet) || hw == (b | quiet)) : hw == want;
    if (!hw_ok)
      return ::testing::AssertionFailure()
             << op << std::hex << ": NaN rule does not match hardware a=0x" << a << " b=0x" << b
             << " hw=0x" << hw;
  }
  if (got == want) return ::testing::AssertionSuccess();
  return ::testing::AssertionFailure() << op << std::hex << "(0x" << a << ", 0x" << b << ") = 0x" << got
                                       << ", want 0x" << want;
}

constexpr uint32_t kQ32 = 0x00400000u;
constexpr uint64_t kQ64 = 0x0008000000000000ull;

template <typename Fn>
void for_f32_pairs(uint64_t seed, Fn&& fn) {
  Rng rng(seed);
  for (int i = 0; i < kRandomCount; ++i) fn(rng.u32(), rng.u32());
  for (int i = 0; i < kStructuredCount; ++i) fn(rng.structured32(), rng.structured32());
  for (int i = 0; i < kStructuredCount; ++i) {
    const uint32_t a = rng.structured32() & 0xff7fffffu;  // keep a finite-ish
    fn(a, rng.near32(a));
  }
  for (int i = 0; i < kStructuredCount / 2; ++i) {
    uint32_t a, b;
    rng.product_edge32(a, b);
    fn(a, b);
    fn(b, a);
  }
  const auto s = special32();
  for (uint32_t a : s)
    for (uint32_t b : s) fn(a, b);
}

template <typename Fn>
void for_f64_pairs(uint64_t seed, Fn&& fn) {
  Rng rng(seed);
  for (int i = 0; i < kRandomCount; ++i) fn(rng.u64(), rng.u64());
  for (int i = 0; i < kStructuredCount; ++i) fn(rng.structured64(), rng.structured64());
  for (int i = 0; i < kStructuredCount; ++i) {
    const uint64_t a = rng.structured64() & 0xffefffffffffffffull;
    fn(a, rng.near64(a));
  }
  for (int i = 0; i < kStructuredCount / 2; ++i) {
    uint64_t a, b;
    rng.product_edge64(a, b);
    fn(a, b);
    fn(b, a);
  }
  const auto s = special64();
  for (uint64_t a : s)
    for (uint64_t b : s) fn(a, b);
}

// Stop a loop after the first few failures instead of printing millions.
struct FailureBudget {
  int left = 10;
  bool spend(const ::testing::AssertionResult& r) {
    if (r) return true;
    ADD_FAILURE() << r.message();
    return --left > 0;
  }
};

TEST(RomRuntimeHost, HostHasNoFlushToZero) {
  // The comparison is only meaningful if the hardware keeps subnormals.
  EXPECT_EQ(fbits(hw_mul(bitsf(0x00800000u), 0.5f)), 0x00400000u);
  EXPECT_EQ(fbits(hw_add(bitsf(0x00000001u), 0.0f)), 0x00000001u);
}

TEST(RomRuntimeHost, AddSubMulF32) {
  FailureBudget budget;
  long n = 0;
  for_f32_pairs(0x5eed0001, [&](uint32_t a, uint32_t b) {
    if (budget.left <= 0) return;
    const float fa = bitsf(a), fb = bitsf(b);
    ++n;
    budget.spend(check_binary<uint32_t, is_nan32>("add", a, b, fbits(test___addsf3(fa, fb)),
                                                  fbits(hw_add(fa, fb)), kQ32)) &&
        budget.spend(check_binary<uint32_t, is_nan32>("sub", a, b, fbits(test___subsf3(fa, fb)),
                                                      fbits(hw_sub(fa, fb)), kQ32)) &&
        budget.spend(check_binary<uint32_t, is_nan32>("mul", a, b, fbits(test___mulsf3(fa, fb)),
                                                      fbits(hw_mul(fa, fb)), kQ32));
  });
  EXPECT_GT(n, 4000000);
}

TEST(RomRuntimeHost, AddSubMulDivF64) {
  FailureBudget budget;
  for_f64_pairs(0x5eed0002, [&](uint64_t a, uint64_t b) {
    if (budget.left <= 0) return;
    const double da = bitsd(a), db = bitsd(b);
    budget.spend(check_binary<uint64_t, is_nan64>("addd", a, b, dbits(test___adddf3(da, db)),
                                                  dbits(hw_addd(da, db)), kQ64)) &&
        budget.spend(check_binary<uint64_t, is_nan64>("subd", a, b, dbits(test___subdf3(da, db)),
                                                      dbits(hw_subd(da, db)), kQ64)) &&
        budget.spend(check_binary<uint64_t, is_nan64>("muld", a, b, dbits(test___muldf3(da, db)),
                                                      dbits(hw_muld(da, db)), kQ64)) &&
        budget.spend(check_binary<uint64_t, is_nan64>("divd", a, b, dbits(test___divdf3(da, db)),
                                                      dbits(hw_divd(da, db)), kQ64));
  });
}

TEST(RomRuntimeHost, InvalidOperationsGiveDefaultNan) {
  const float inf = std::numeric_limits<float>::infinity();
  EXPECT_EQ(fbits(test___addsf3(inf, -inf)), 0xffc00000u);
  EXPECT_EQ(fbits(test___subsf3(inf, inf)), 0xffc00000u);
  EXPECT_EQ(fbits(test___mulsf3(0.0f, inf)), 0xffc00000u);
  const double dinf = std::numeric_limits<double>::infinity();
  EXPECT_EQ(dbits(test___divdf3(0.0, 0.0)), 0xfff8000000000000ull);
  EXPECT_EQ(dbits(test___divdf3(dinf, -dinf)), 0xfff8000000000000ull);
  EXPECT_EQ(dbits(test___muldf3(dinf, 0.0)), 0xfff8000000000000ull);
}

TEST(RomRuntimeHost, IntToFloat) {
  Rng rng(0x5eed0003);
  FailureBudget budget;
  auto check = [&](uint32_t u) {
    const int32_t i = static_cast<int32_t>(u);
    volatile int32_t vi = i;
    volatile uint32_t vu = u;
    const float hs = static_cast<float>(vi), hu = static_cast<float>(vu);
    const double hsd = static_cast<double>(vi), hud = static_cast<double>(vu);
    budget.spend(fbits(test___floatsisf(i)) == fbits(hs)
                     ? ::testing::AssertionSuccess()
                     : ::testing::AssertionFailure() << "floatsisf(" << i << ")") &&
        budget.spend(fbits(test___floatunsisf(u)) == fbits(hu)
                         ? ::testing::AssertionSuccess()
                         : ::testing::AssertionFailure() << "floatunsisf(" << u << ")") &&
        budget.spend(dbits(test___floatsidf(i)) == dbits(hsd)
                         ? ::testing::AssertionSuccess()
                         : ::testing::AssertionFailure() << "floatsidf(" << i << ")") &&
        budget.spend(dbits(test___floatunsidf(u)) == dbits(hud)
                         ? ::testing::AssertionSuccess()
                         : ::testing::AssertionFailure() << "floatunsidf(" << u << ")");
  };
  for (int i = 0; i < kRandomCount && budget.left > 0; ++i) check(rng.u32());
  for (int i = 0; i < kRandomCount && budget.left > 0; ++i) {
    const uint32_t s = rng.sized32();
    check(s);
    check(0u - s);
  }
  for (uint32_t base : {0u, 1u << 24, 1u << 25, 1u << 31, 0x7fffff80u, 0xffffff80u}) {
    for (uint32_t d = 0; d < 300; ++d) {
      check(base + d);
      check(base - d);
    }
  }
}

// x86-64 gcc converts float/double -> uint32_t through a 64-bit cvtt*2si.
uint32_t x86_to_u32(double x) {
  if (!(std::fabs(x) < 9223372036854775808.0)) return 0;
  return static_cast<uint32_t>(static_cast<int64_t>(x));
}

TEST(RomRuntimeHost, FloatToUnsigned) {
  Rng rng(0x5eed0004);
  FailureBudget budget;
  auto check = [&](uint32_t a) {
    const float f = bitsf(a);
    const uint32_t got = test___fixunssfsi(f);
    if (!budget.spend(got == x86_to_u32(f) ? ::testing::AssertionSuccess()
                                           : ::testing::AssertionFailure()
                                                 << std::hex << "fixunssfsi(0x" << a << ") = 0x" << got))
      return;
    if (f > -1.0f && f < 4294967296.0f) {  // defined by C: compare with the hardware
      volatile float vf = f;
      budget.spend(got == static_cast<uint32_t>(vf)
                       ? ::testing::AssertionSuccess()
                       : ::testing::AssertionFailure() << std::hex << "fixunssfsi(0x" << a << ") hw");
    }
  };
  for (int i = 0; i < kRandomCount && budget.left > 0; ++i) check(rng.u32());
  for (int i = 0; i < kStructuredCount && budget.left > 0; ++i) {
    // exponents where the integer part matters
    check((rng.coin() ? 0x80000000u : 0u) | ((120u + rng.below(75)) << 23) | rng.u32() >> 9);
  }
  for (uint32_t a : special32()) check(a);
}

TEST(RomRuntimeHost, DoubleToInt) {
  Rng rng(0x5eed0005);
  FailureBudget budget;
  auto check = [&](uint64_t a) {
    const double d = bitsd(a);
    const uint32_t gu = test___fixunsdfsi(d);
    const int32_t gs = test___fixdfsi(d);
    int32_t ws = static_cast<int32_t>(0x80000000u);
    if (d > -2147483649.0 && d < 2147483648.0) {
      volatile double vd = d;
      ws = static_cast<int32_t>(vd);
    }
    budget.spend(gu == x86_to_u32(d) ? ::testing::AssertionSuccess()
                                     : ::testing::AssertionFailure()
                                           << std::hex << "fixunsdfsi(0x" << a << ") = 0x" << gu) &&
        budget.spend(gs == ws ? ::testing::AssertionSuccess()
                              : ::testing::AssertionFailure()
                                    << std::hex << "fixdfsi(0x" << a << ") = " << std::dec << gs);
  };
  for (int i = 0; i < kRandomCount && budget.left > 0; ++i) check(rng.u64());
  for (int i = 0; i < kStructuredCount && budget.left > 0; ++i)
    check((rng.coin() ? 0x8000000000000000ull : 0u) | ((1015ull + rng.below(75)) << 52) | (rng.u64() >> 12));
  for (uint64_t a : special64()) check(a);
}

TEST(RomRuntimeHost, FloatDoubleConversions) {
  Rng rng(0x5eed0006);
  FailureBudget budget;
  auto check_ext = [&](uint32_t a) {
    volatile float vf = bitsf(a);
    const uint64_t want = dbits(static_cast<double>(vf));
    const uint64_t got = dbits(test___extendsfdf2(bitsf(a)));
    budget.spend(got == want ? ::testing::AssertionSuccess()
                             : ::testing::AssertionFailure() << std::hex << "extendsfdf2(0x" << a << ")");
  };
  auto check_trunc = [&](uint64_t a) {
    volatile double vd = bitsd(a);
    const uint32_t want = fbits(static_cast<float>(vd));
    const uint32_t got = fbits(test___truncdfsf2(bitsd(a)));
    budget.spend(got == want ? ::testing::AssertionSuccess()
                             : ::testing::AssertionFailure()
                                   << std::hex << "truncdfsf2(0x" << a << ") = 0x" << got << " want 0x" << want);
  };
  for (int i = 0; i < kRandomCount && budget.left > 0; ++i) check_ext(rng.u32());
  for (int i = 0; i < kStructuredCount && budget.left > 0; ++i) check_ext(rng.structured32());
  for (uint32_t a : special32()) check_ext(a);
  for (int i = 0; i < kRandomCount && budget.left > 0; ++i) check_trunc(rng.u64());
  for (int i = 0; i < kStructuredCount && budget.left > 0; ++i) {
    // doubles in and around the float range, with halfway and near-halfway tails
    uint64_t m = rng.u64() & 0xfffffffffffffull;
    switch (rng.below(4)) {
      case 0: m = (m & ~0x1fffffffull) | 0x10000000ull; break;              // exact tie
      case 1: m = (m & ~0x1fffffffull) | (0x10000000ull + rng.below(3) - 1); break;
      case 2: m &= ~0x1fffffffull; break;                                   // exact
      default: break;
    }
    check_trunc((rng.coin() ? 0x8000000000000000ull : 0u) | ((1023ull - 160 + rng.below(300)) << 52) | m);
  }
  for (uint64_t a : special64()) check_trunc(a);
}

TEST(RomRuntimeHost, Integer32) {
  Rng rng(0x5eed0007);
  FailureBudget budget;
  auto check = [&](uint32_t a, uint32_t b) {
    if (b == 0) return;
    const int32_t sa = static_cast<int32_t>(a), sb = static_cast<int32_t>(b);
    const int32_t want_div = (sa == INT32_MIN && sb == -1) ? INT32_MIN : sa / sb;
    budget.spend(test___udivsi3(a, b) == a / b && test___umodsi3(a, b) == a % b &&
                         test___divsi3(sa, sb) == want_div
                     ? ::testing::AssertionSuccess()
                     : ::testing::AssertionFailure() << "div32(" << a << ", " << b << ")");
  };
  for (int i = 0; i < kRandomCount && budget.left > 0; ++i) check(rng.u32(), rng.u32());
  for (int i = 0; i < kRandomCount && budget.left > 0; ++i) check(rng.u32(), rng.sized32());
  for (int i = 0; i < kRandomCount && budget.left > 0; ++i) check(rng.sized32(), rng.sized32());
  const uint32_t edges[] = {0u, 1u, 2u, 3u, 7u, 10u, 0x7fffffffu, 0x80000000u, 0x80000001u, 0xfffffffeu, 0xffffffffu};
  for (uint32_t a : edges)
    for (uint32_t b : edges) check(a, b);
  // documented division-by-zero behaviour (no trap)
  EXPECT_EQ(test___udivsi3(5, 0), 0xffffffffu);
  EXPECT_EQ(test___umodsi3(5, 0), 5u);
  EXPECT_EQ(test___divsi3(5, 0), -1);
  EXPECT_EQ(test___divsi3(-5, 0), 1);
}

TEST(RomRuntimeHost, Integer64) {
  Rng rng(0x5eed0008);
  FailureBudget budget;
  auto check = [&](uint64_t a, uint64_t b) {
    const int64_t sa = static_cast<int64_t>(a), sb = static_cast<int64_t>(b);
    if (!budget.spend(static_cast<uint64_t>(test___muldi3(sa, sb)) == a * b
                          ? ::testing::AssertionSuccess()
                          : ::testing::AssertionFailure() << "muldi3(" << a << ", " << b << ")"))
      return;
    if (b == 0) return;
    const int64_t want_div = (sa == INT64_MIN && sb == -1) ? INT64_MIN : sa / sb;
    budget.spend(test___udivdi3(a, b) == a / b && test___umoddi3(a, b) == a % b &&
                         test___divdi3(sa, sb) == want_div
                     ? ::testing::AssertionSuccess()
                     : ::testing::AssertionFailure() << "div64(" << a << ", " << b << ")");
  };
  for (int i = 0; i < kRandomCount && budget.left > 0; ++i) check(rng.u64(), rng.u64());
  for (int i = 0; i < kRandomCount && budget.left > 0; ++i) check(rng.u64(), rng.sized64());
  for (int i = 0; i < kRandomCount && budget.left > 0; ++i) check(rng.sized64(), rng.sized64());
  for (int i = 0; i < kRandomCount && budget.left > 0; ++i) {
    const uint32_t a = rng.u32(), b = rng.u32();
    budget.spend(test___umulsidi3(a, b) == static_cast<uint64_t>(a) * b
                     ? ::testing::AssertionSuccess()
                     : ::testing::AssertionFailure() << "umulsidi3(" << a << ", " << b << ")");
  }
  const uint64_t edges[] = {0u, 1u, 2u, 0xffffffffu, 0x100000000ull, 0x7fffffffffffffffull,
                            0x8000000000000000ull, 0xfffffffffffffffeull, 0xffffffffffffffffull};
  for (uint64_t a : edges)
    for (uint64_t b : edges) check(a, b);
  EXPECT_EQ(test___udivdi3(5, 0), ~0ull);
  EXPECT_EQ(test___umoddi3(5, 0), 5u);
}

}  // namespace
