/* Portable C versions of the ESP8266 boot-ROM arithmetic helpers, for running
 * lx106 code under QEMU (where there is no ROM). See rom_runtime.h.
 *
 * Written from the IEEE-754 definition, integer arithmetic only: this file must
 * never call the helpers it defines (no float operator, no 64-bit '*' or '/').
 * 32x32->64 products are built from 16-bit halves with the core's 32-bit MULL.
 *
 * Rounding scheme: significands carry 3 bits below the result's last place.
 * Bits shifted out further right are OR-ed ("jammed") into the lowest bit,
 * which makes every intermediate a round-to-odd value with >= 2 extra bits,
 * so the single final round-to-nearest-even in pack() is correct.
 *
 * Behaviour outside IEEE-754 (chosen to match x86-64 gcc code, so that host
 * and target builds agree): NaN operand -> that NaN quieted (first if both);
 * invalid operation -> default NaN 0xffc00000 / 0xfff8000000000000;
 * float/double -> uint32: (uint32_t)(int64_t)trunc(x) for |x| < 2^63, else 0;
 * double -> int32: 0x80000000 when out of range or NaN;
 * integer division by zero does not trap: quotient all ones, remainder = dividend
 * (signed: quotient -1 for a >= 0, +1 for a < 0).
 */
#include "rom_runtime.h"

#define F32_SIGN 0x80000000u
#define F32_INF 0x7f800000u
#define F32_QUIET 0x00400000u
#define F32_DEFAULT_NAN 0xffc00000u
#define F32_FRAC 0x007fffffu
#define F32_HIDDEN 0x00800000u

#define F64_SIGN 0x8000000000000000ull
#define F64_INF 0x7ff0000000000000ull
#define F64_QUIET 0x0008000000000000ull
#define F64_DEFAULT_NAN 0xfff8000000000000ull
#define F64_FRAC 0x000fffffffffffffull
#define F64_HIDDEN 0x0010000000000000ull

/* The binary32 paths are the hot ones (the control loop makes ~100 calls per
 * step): their pieces are forced inline so that each helper is one leaf
 * function without internal calls, as the ROM's hand-written versions are. */
#define HOT static inline __attribute__((always_inline))

typedef union {
  float f;
  uint32_t u;
} f32_bits;

typedef union {
  double d;
  uint64_t u;
} f64_bits;

HOT uint32_t f2u(float f) {
  f32_bits x;
  x.f = f;
  return x.u;
}

HOT float u2f(uint32_t u) {
  f32_bits x;
  x.u = u;
  return x.f;
}

static inline uint64_t d2u(double d) {
  f64_bits x;
  x.d = d;
  return x.u;
}

static inline double u2d(uint64_t u) {
  f64_bits x;
  x.u = u;
  return x.d;
}

/* x != 0; NSAU on the lx106 */
HOT int clz32(uint32_t x) { return __builtin_clz(x); }

static inline int clz64(uint64_t x) {
  uint32_t hi = (uint32_t)(x >> 32);
  return hi ? clz32(hi) : 32 + clz32((uint32_t)x);
}

/* x >> s with the shifted-out bits OR-ed into bit 0; any s >= 0 */
HOT uint32_t shr_jam32(uint32_t x, uint32_t s) {
  if (s == 0) return x;
  if (s >= 32) return x != 0;
  return (x >> s) | ((x << (32 - s)) != 0);
}

static inline uint64_t shr_jam64(uint64_t x, uint32_t s) {
  if (s == 0) return x;
  if (s >= 64) return x != 0;
  return (x >> s) | ((x << (64 - s)) != 0);
}

static uint64_t mul32x32(uint32_t a, uint32_t b) {
  uint32_t al = a & 0xffffu, ah = a >> 16, bl = b & 0xffffu, bh = b >> 16;
  uint32_t ll = al * bl, lh = al * bh, hl = ah * bl, hh = ah * bh;
  uint32_t mid = (ll >> 16) + (lh & 0xffffu) + (hl & 0xffffu); /* < 3 * 2^16 */
  uint32_t lo = (ll & 0xffffu) | (mid << 16);
  uint32_t hi = hh + (lh >> 16) + (hl >> 16) + (mid >> 16);
  return ((uint64_t)hi << 32) | lo;
}

static void mul64x64(uint64_t a, uint64_t b, uint64_t *hi, uint64_t *lo) {
  uint32_t a0 = (uint32_t)a, a1 = (uint32_t)(a >> 32);
  uint32_t b0 = (uint32_t)b, b1 = (uint32_t)(b >> 32);
  uint64_t p00 = mul32x32(a0, b0), p01 = mul32x32(a0, b1);
  uint64_t p10 = mul32x32(a1, b0), p11 = mul32x32(a1, b1);
  uint64_t mid = (p00 >> 32) + (uint32_t)p01 + (uint32_t)p10; /* < 3 * 2^32 */
  *lo = (uint32_t)p00 | (mid << 32);
  *hi = p11 + (p01 >> 32) + (p10 >> 32) + (mid >> 32);
}

/* ---------------------------------------------------------------- binary32 */

/* Round and pack. m carries 3 extra low bits: normally m in [2^26, 2^27) with
 * e the biased exponent; m < 2^26 only together with e == 1 (subnormal). */
HOT uint32_t f32_pack(uint32_t sign, int32_t e, uint32_t m) {
  uint32_t rest;
  if (e >= 255) return sign | F32_INF;
  if (e < 1) {
    m = shr_jam32(m, (uint32_t)(1 - e));
    e = 1;
  }
  rest = m & 7u;
  m >>= 3;
  if (rest > 4u || (rest == 4u && (m & 1u))) ++m;
  /* The hidden bit (bit 23) adds one to the exponent field; a carry out of the
   * significand moves on to the next binade, and past the top to infinity. */
  return sign | (((uint32_t)(e - 1) << 23) + m);
}

HOT uint32_t f32_add(uint32_t a, uint32_t b) {
  uint32_t aa = a & ~F32_SIGN, ab = b & ~F32_SIGN;
  uint32_t ma, mb, m, sign, d, t;
  int32_t ea, eb;
  if (aa >= F32_INF || ab >= F32_INF) {
    if (aa > F32_INF) return a | F32_QUIET;
    if (ab > F32_INF) return b | F32_QUIET;
    if (aa == F32_INF) return (ab == F32_INF && ((a ^ b) & F32_SIGN)) ? F32_DEFAULT_NAN : a;
    return b;
  }
  if (ab == 0) return aa == 0 ? (a & b) : a; /* -0 + -0 = -0, else +0 */
  if (aa == 0) return b;
  if (aa < ab) { /* make a the larger magnitude */
    t = a; a = b; b = t;
    t = aa; aa = ab; ab = t;
  }
  sign = a & F32_SIGN;
  ea = (int32_t)(aa >> 23);
  eb = (int32_t)(ab >> 23);
  ma = aa & F32_FRAC;
  mb = ab & F32_FRAC;
  if (ea) ma |= F32_HIDDEN; else ea = 1;
  if (eb) mb |= F32_HIDDEN; else eb = 1;
  ma <<= 3;
  mb <<= 3;
  d = (uint32_t)(ea - eb);
  mb = shr_jam32(mb, d);
  if ((a ^ b) & F32_SIGN) {
    int32_t shift;
    m = ma - mb;
    if (m == 0) return 0; /* exact cancellation: +0 */
    shift = clz32(m) - 5; /* bring the top bit to bit 26 */
    if (shift > 0) {
      if (shift > ea - 1) shift = ea - 1; /* subnormal result */
      m <<= shift;
      ea -= shift;
    }
  } else {
    m = ma + mb;
    if (m >= (1u << 27)) {
      m = (m >> 1) | (m & 1u);
      ++ea;
    }
  }
  return f32_pack(sign, ea, m);
}

/* binary32 significand, normalized so that bit 23 is set; returns the exponent */
HOT int32_t f32_unpack_norm(uint32_t abs_bits, uint32_t *m) {
  int32_t e = (int32_t)(abs_bits >> 23);
  uint32_t f = abs_bits & F32_FRAC;
  if (e) {
    *m = f | F32_HIDDEN;
    return e;
  }
  {
    int32_t shift = clz32(f) - 8;
    *m = f << shift;
    return 1 - shift;
  }
}

HOT uint32_t f32_mul(uint32_t a, uint32_t b) {
  uint32_t sign = (a ^ b) & F32_SIGN;
  uint32_t aa = a & ~F32_SIGN, ab = b & ~F32_SIGN;
  uint32_t ma, mb, m, al, ah, bl, bh, ll, mid, lo, hi;
  int32_t e;
  if (aa >= F32_INF || ab >= F32_INF) {
    if (aa > F32_INF) return a | F32_QUIET;
    if (ab > F32_INF) return b | F32_QUIET;
    if (aa == 0 || ab == 0) return F32_DEFAULT_NAN; /* 0 * inf */
    return sign | F32_INF;
  }
  if (aa == 0 || ab == 0) return sign;
  e = f32_unpack_norm(aa, &ma) + f32_unpack_norm(ab, &mb) - 127;
  /* 24 x 24 -> 48 bit product hi:lo from 16-bit pieces (ah, bh < 2^8, so the
   * middle sum stays below 2^25): p in [2^46, 2^48), hi in [2^14, 2^16) */
  al = ma & 0xffffu;
  ah = ma >> 16;
  bl = mb & 0xffffu;
  bh = mb >> 16;
  ll = al * bl;
  mid = ah * bl + al * bh;
  lo = ll + (mid << 16);
  hi = ah * bh + (mid >> 16) + (lo < ll);
  if (hi >> 15) {
    m = (hi << 11) | (lo >> 21) | ((lo & 0x1fffffu) != 0);
    ++e;
  } else {
    m = (hi << 12) | (lo >> 20) | ((lo & 0xfffffu) != 0);
  }
  return f32_pack(sign, e, m);
}

HOT uint32_t f32_from_u32(uint32_t sign, uint32_t u) {
  int32_t n;
  if (u == 0) return 0;
  n = clz32(u);
  u <<= n; /* top bit at 31 */
  return f32_pack(sign, 127 + 31 - n, (u >> 5) | ((u & 31u) != 0));
}

float ROM(__addsf3)(float a, float b) { return u2f(f32_add(f2u(a), f2u(b))); }

float ROM(__subsf3)(float a, float b) {
  uint32_t ub = f2u(b);
  /* a - NaN must still return b's NaN with its own sign */
  if ((ub & ~F32_SIGN) > F32_INF) return u2f(f32_add(f2u(a), ub));
  return u2f(f32_add(f2u(a), ub ^ F32_SIGN));
}

float ROM(__mulsf3)(float a, float b) { return u2f(f32_mul(f2u(a), f2u(b))); }

float ROM(__floatsisf)(int32_t i) {
  uint32_t u = (uint32_t)i;
  if (i < 0) return u2f(f32_from_u32(F32_SIGN, 0u - u));
  return u2f(f32_from_u32(0, u));
}

float ROM(__floatunsisf)(uint32_t u) { return u2f(f32_from_u32(0, u)); }

uint32_t ROM(__fixunssfsi)(float f) {
  uint32_t u = f2u(f), au = u & ~F32_SIGN, m, r;
  int32_t e = (int32_t)(au >> 23), s;
  if (e < 127) return 0;      /* |f| < 1 */
  if (e >= 127 + 63) return 0; /* |f| >= 2^63, inf, NaN (x86-64: 2^63 -> low word 0) */
  m = (au & F32_FRAC) | F32_HIDDEN;
  s = e - 150; /* |f| = m * 2^s */
  if (s >= 32) r = 0;
  else if (s >= 0) r = m << s;
  else r = m >> -s;
  return (u & F32_SIGN) ? 0u - r : r;
}

/* ---------------------------------------------------------------- binary64 */

/* As f32_pack: m normally in [2^55, 2^56) (53 bits + 3 extra). */
static uint64_t f64_pack(uint64_t sign, int32_t e, uint64_t m) {
  uint32_t rest;
  if (e >= 2047) return sign | F64_INF;
  if (e < 1) {
    m = shr_jam64(m, (uint32_t)(1 - e));
    e = 1;
  }
  rest = (uint32_t)m & 7u;
  m >>= 3;
  if (rest > 4u || (rest == 4u && (m & 1u))) ++m;
  return sign | (((uint64_t)(uint32_t)(e - 1) << 52) + m);
}

static uint64_t f64_add(uint64_t a, uint64_t b) {
  uint64_t aa = a & ~F64_SIGN, ab = b & ~F64_SIGN;
  uint64_t ma, mb, m, sign, t;
  int32_t ea, eb;
  if (aa >= F64_INF || ab >= F64_INF) {
    if (aa > F64_INF) return a | F64_QUIET;
    if (ab > F64_INF) return b | F64_QUIET;
    if (aa == F64_INF) return (ab == F64_INF && ((a ^ b) & F64_SIGN)) ? F64_DEFAULT_NAN : a;
    return b;
  }
  if (ab == 0) return aa == 0 ? (a & b) : a;
  if (aa == 0) return b;
  if (aa < ab) {
    t = a; a = b; b = t;
    t = aa; aa = ab; ab = t;
  }
  sign = a & F64_SIGN;
  ea = (int32_t)(aa >> 52);
  eb = (int32_t)(ab >> 52);
  ma = aa & F64_FRAC;
  mb = ab & F64_FRAC;
  if (ea) ma |= F64_HIDDEN; else ea = 1;
  if (eb) mb |= F64_HIDDEN; else eb = 1;
  ma <<= 3;
  mb <<= 3;
  mb = shr_jam64(mb, (uint32_t)(ea - eb));
  if ((a ^ b) & F64_SIGN) {
    int32_t shift;
    m = ma - mb;
    if (m == 0) return 0;
    shift = clz64(m) - 8; /* top bit to bit 55 */
    if (shift > 0) {
      if (shift > ea - 1) shift = ea - 1;
      m <<= shift;
      ea -= shift;
    }
  } else {
    m = ma + mb;
    if (m >> 56) {
      m = (m >> 1) | (m & 1u);
      ++ea;
    }
  }
  return f64_pack(sign, ea, m);
}

static int32_t f64_unpack_norm(uint64_t abs_bits, uint64_t *m) {
  int32_t e = (int32_t)(abs_bits >> 52);
  uint64_t f = abs_bits & F64_FRAC;
  if (e) {
    *m = f | F64_HIDDEN;
    return e;
  }
  {
    int32_t shift = clz64(f) - 11;
    *m = f << shift;
    return 1 - shift;
  }
}

static uint64_t f64_mul(uint64_t a, uint64_t b) {
  uint64_t sign = (a ^ b) & F64_SIGN;
  uint64_t aa = a & ~F64_SIGN, ab = b & ~F64_SIGN;
  uint64_t ma, mb, hi, lo, m;
  int32_t e;
  if (aa >= F64_INF || ab >= F64_INF) {
    if (aa > F64_INF) return a | F64_QUIET;
    if (ab > F64_INF) return b | F64_QUIET;
    if (aa == 0 || ab == 0) return F64_DEFAULT_NAN;
    return sign | F64_INF;
  }
  if (aa == 0 || ab == 0) return sign;
  e = f64_unpack_norm(aa, &ma) + f64_unpack_norm(ab, &mb) - 1023;
  mul64x64(ma, mb, &hi, &lo); /* product in [2^104, 2^106), hi < 2^42 */
  if (hi >> 41) {
    m = (hi << 14) | (lo >> 50) | ((lo & ((1ull << 50) - 1)) != 0);
    ++e;
  } else {
    m = (hi << 15) | (lo >> 49) | ((lo & ((1ull << 49) - 1)) != 0);
  }
  return f64_pack(sign, e, m);
}

static uint64_t f64_div(uint64_t a, uint64_t b) {
  uint64_t sign = (a ^ b) & F64_SIGN;
  uint64_t aa = a & ~F64_SIGN, ab = b & ~F64_SIGN;
  uint64_t ma, mb, q, r;
  int32_t e, i;
  if (aa >= F64_INF || ab >= F64_INF) {
    if (aa > F64_INF) return a | F64_QUIET;
    if (ab > F64_INF) return b | F64_QUIET;
    if (aa == F64_INF) return ab == F64_INF ? F64_DEFAULT_NAN : (sign | F64_INF);
    return sign; /* finite / inf */
  }
  if (ab == 0) return aa == 0 ? F64_DEFAULT_NAN : (sign | F64_INF);
  if (aa == 0) return sign;
  e = f64_unpack_norm(aa, &ma) - f64_unpack_norm(ab, &mb) + 1023;
  if (ma < mb) {
    ma <<= 1;
    --e;
  }
  /* ma / mb in [1, 2): 56 quotient bits, top one at bit 55 */
  q = 0;
  r = ma;
  for (i = 0; i < 56; ++i) {
    q <<= 1;
    if (r >= mb) {
      r -= mb;
      q |= 1u;
    }
    r <<= 1;
  }
  return f64_pack(sign, e, q | (r != 0));
}

static uint64_t f64_from_u32(uint64_t sign, uint32_t u) {
  int32_t n;
  if (u == 0) return 0;
  n = clz32(u);
  return sign | ((uint64_t)(uint32_t)(1023 + 31 - n) << 52) |
         (((uint64_t)u << (21 + n)) & F64_FRAC);
}

double ROM(__adddf3)(double a, double b) { return u2d(f64_add(d2u(a), d2u(b))); }

double ROM(__subdf3)(double a, double b) {
  uint64_t ub = d2u(b);
  if ((ub & ~F64_SIGN) > F64_INF) return u2d(f64_add(d2u(a), ub));
  return u2d(f64_add(d2u(a), ub ^ F64_SIGN));
}

double ROM(__muldf3)(double a, double b) { return u2d(f64_mul(d2u(a), d2u(b))); }

double ROM(__divdf3)(double a, double b) { return u2d(f64_div(d2u(a), d2u(b))); }

double ROM(__extendsfdf2)(float f) {
  uint32_t u = f2u(f), au = u & ~F32_SIGN, m;
  uint64_t sign = (uint64_t)(u & F32_SIGN) << 32;
  int32_t e;
  if (au > F32_INF) return u2d(sign | F64_INF | F64_QUIET | ((uint64_t)(au & F32_FRAC) << 29));
  if (au == F32_INF) return u2d(sign | F64_INF);
  if (au == 0) return u2d(sign);
  e = f32_unpack_norm(au, &m);
  return u2d(sign | ((uint64_t)(uint32_t)(e + 1023 - 127) << 52) |
             ((uint64_t)(m & F32_FRAC) << 29));
}

float ROM(__truncdfsf2)(double d) {
  uint64_t u = d2u(d), au = u & ~F64_SIGN, m;
  uint32_t sign = (uint32_t)(u >> 32) & F32_SIGN;
  int32_t e;
  if (au > F64_INF) return u2f(sign | F32_INF | F32_QUIET | (uint32_t)((au & F64_FRAC) >> 29));
  if (au == F64_INF) return u2f(sign | F32_INF);
  if (au == 0) return u2f(sign);
  e = (int32_t)(au >> 52);
  m = au & F64_FRAC;
  if (e) m |= F64_HIDDEN; else e = 1;
  /* 53 -> 27 bits (24 + 3 extra), jammed */
  return u2f(f32_pack(sign, e - 1023 + 127, (uint32_t)shr_jam64(m, 26)));
}

int32_t ROM(__fixdfsi)(double d) {
  uint64_t u = d2u(d), au = u & ~F64_SIGN;
  int32_t e = (int32_t)(au >> 52);
  uint32_t r;
  if (e < 1023) return 0;                              /* |d| < 1 */
  if (e >= 1023 + 31) return (int32_t)0x80000000u;     /* out of range or NaN */
  r = (uint32_t)(((au & F64_FRAC) | F64_HIDDEN) >> (1075 - e));
  return (int32_t)((u & F64_SIGN) ? 0u - r : r);
}

uint32_t ROM(__fixunsdfsi)(double d) {
  uint64_t u = d2u(d), au = u & ~F64_SIGN, m;
  int32_t e = (int32_t)(au >> 52), s;
  uint32_t r;
  if (e < 1023) return 0;
  if (e >= 1023 + 63) return 0;
  m = (au & F64_FRAC) | F64_HIDDEN;
  s = e - 1075;
  if (s >= 32) r = 0;
  else if (s >= 0) r = (uint32_t)(m << s);
  else r = (uint32_t)(m >> -s);
  return (u & F64_SIGN) ? 0u - r : r;
}

double ROM(__floatsidf)(int32_t i) {
  uint32_t u = (uint32_t)i;
  if (i < 0) return u2d(f64_from_u32(F64_SIGN, 0u - u));
  return u2d(f64_from_u32(0, u));
}

double ROM(__floatunsidf)(uint32_t u) { return u2d(f64_from_u32(0, u)); }

/* ---------------------------------------------------------------- integers */

static uint32_t udivmod32(uint32_t n, uint32_t d, uint32_t *rem) {
  uint32_t q = 0;
  int32_t s;
  if (d == 0) {
    *rem = n;
    return 0xffffffffu;
  }
  if (n < d) {
    *rem = n;
    return 0;
  }
  s = clz32(d) - clz32(n);
  d <<= s;
  for (;;) {
    if (n >= d) {
      n -= d;
      q |= 1u;
    }
    if (s-- == 0) break;
    q <<= 1;
    d >>= 1;
  }
  *rem = n;
  return q;
}

static uint64_t udivmod64(uint64_t n, uint64_t d, uint64_t *rem) {
  uint64_t q = 0;
  int32_t s;
  if ((n >> 32) == 0 && (d >> 32) == 0) {
    uint32_t r32;
    q = udivmod32((uint32_t)n, (uint32_t)d, &r32);
    *rem = r32;
    return d == 0 ? ~0ull : q;
  }
  if (d == 0) {
    *rem = n;
    return ~0ull;
  }
  if (n < d) {
    *rem = n;
    return 0;
  }
  s = clz64(d) - clz64(n);
  d <<= s;
  for (;;) {
    if (n >= d) {
      n -= d;
      q |= 1u;
    }
    if (s-- == 0) break;
    q <<= 1;
    d >>= 1;
  }
  *rem = n;
  return q;
}

uint32_t ROM(__udivsi3)(uint32_t a, uint32_t b) {
  uint32_t r;
  return udivmod32(a, b, &r);
}

uint32_t ROM(__umodsi3)(uint32_t a, uint32_t b) {
  uint32_t r;
  udivmod32(a, b, &r);
  return r;
}

int32_t ROM(__divsi3)(int32_t a, int32_t b) {
  uint32_t ua = (uint32_t)a, ub = (uint32_t)b, r, q;
  uint32_t neg = (ua ^ ub) >> 31;
  if (a < 0) ua = 0u - ua;
  if (b < 0) ub = 0u - ub;
  q = udivmod32(ua, ub, &r);
  return (int32_t)(neg ? 0u - q : q); /* INT_MIN / -1 wraps to INT_MIN */
}

uint64_t ROM(__udivdi3)(uint64_t a, uint64_t b) {
  uint64_t r;
  return udivmod64(a, b, &r);
}

uint64_t ROM(__umoddi3)(uint64_t a, uint64_t b) {
  uint64_t r;
  udivmod64(a, b, &r);
  return r;
}

int64_t ROM(__divdi3)(int64_t a, int64_t b) {
  uint64_t ua = (uint64_t)a, ub = (uint64_t)b, r, q;
  uint64_t neg = (ua ^ ub) >> 63;
  if (a < 0) ua = 0u - ua;
  if (b < 0) ub = 0u - ub;
  q = udivmod64(ua, ub, &r);
  return (int64_t)(neg ? 0u - q : q);
}

int64_t ROM(__muldi3)(int64_t a, int64_t b) {
  uint64_t ua = (uint64_t)a, ub = (uint64_t)b;
  uint32_t a0 = (uint32_t)ua, a1 = (uint32_t)(ua >> 32);
  uint32_t b0 = (uint32_t)ub, b1 = (uint32_t)(ub >> 32);
  uint64_t p = mul32x32(a0, b0);
  uint32_t hi = (uint32_t)(p >> 32) + a0 * b1 + a1 * b0;
  return (int64_t)(((uint64_t)hi << 32) | (uint32_t)p);
}

uint64_t ROM(__umulsidi3)(uint32_t a, uint32_t b) { return mul32x32(a, b); }
