// Float helpers for the control core. Only + - * / and comparisons on float, no libm, so the
// results are bit-identical on x86-64 and on the FPU-less lx106 (built with -ffp-contract=off).
// Float-only on purpose: inside this namespace these names hide the int overloads of abs etc.
#pragma once

#include <stdint.h>

namespace floorloop::firmware {

inline constexpr float kPi = 3.14159265358979f;
inline constexpr float kTwoPi = 2.0f * kPi;

constexpr float min(float a, float b) { return b < a ? b : a; }
constexpr float max(float a, float b) { return a < b ? b : a; }
constexpr float clamp(float value, float lo, float hi) { return min(max(value, lo), hi); }

// 0 - v rather than -v so that abs(-0.0f) is +0.0f, as with fabsf.
constexpr float abs(float value) { return value <= 0.0f ? 0.0f - value : value; }

// -1, 0 or +1 (0 for NaN too).
constexpr float sign(float value) {
  if (value > 0.0f) return 1.0f;
  if (value < 0.0f) return -1.0f;
  return 0.0f;
}

namespace detail {

// Beyond this, float spacing is coarser than 8 mrad and the reduction below stops being exact.
inline constexpr float kMaxReducibleAngleRad = 65536.0f;

// pi/2 split in three (Cody-Waite): the first two have 8 significant bits, so n * part is exact
// for every |n| < 2^16 and angle - n * pi/2 keeps the float's full precision.
inline constexpr float kHalfPiHigh = 0x1.92p+0f;
inline constexpr float kHalfPiMid = 0x1.fap-12f;
inline constexpr float kHalfPiLow = 0x1.54442ep-20f;
inline constexpr float kTwoOverPi = 2.0f / kPi;

constexpr int32_t round_to_int(float value) {
  return static_cast<int32_t>(value < 0.0f ? value - 0.5f : value + 0.5f);
}

// angle - quarter_turns * pi/2, for |angle| < kMaxReducibleAngleRad.
constexpr float subtract_quarter_turns(float angle, int32_t quarter_turns) {
  const float n = static_cast<float>(quarter_turns);
  return ((angle - n * kHalfPiHigh) - n * kHalfPiMid) - n * kHalfPiLow;
}

constexpr bool is_reducible(float angle) { return abs(angle) < kMaxReducibleAngleRad; }

}  // namespace detail

// The same angle in (-kPi, kPi]. NaN when |angle| >= 65536 rad, infinite or NaN: such a heading
// is corrupt, and NaN makes that visible instead of quietly turning it into some direction.
constexpr float wrap_angle_rad(float angle) {
  if (angle > -kPi && angle <= kPi) return angle;
  if (!detail::is_reducible(angle)) return __builtin_nanf("");
  int32_t turns = detail::round_to_int(angle * (1.0f / kTwoPi));
  float wrapped = detail::subtract_quarter_turns(angle, 4 * turns);
  // The rounded turn count can be one off next to +-pi.
  if (wrapped > kPi) turns += 1;
  if (wrapped <= -kPi) turns -= 1;
  return detail::subtract_quarter_turns(angle, 4 * turns);
}

// Sine and cosine to about 2e-7 (a few float ulps): reduced to r in [-pi/4, pi/4] by quarter
// turns, then Taylor polynomials (the first omitted terms, r^11/11! and r^10/10!, stay below
// 3e-8 there). NaN for the angles wrap_angle_rad rejects.
constexpr void sin_cos(float angle, float* sin_out, float* cos_out) {
  if (!detail::is_reducible(angle)) {
    *sin_out = *cos_out = __builtin_nanf("");
    return;
  }
  const int32_t quarter_turns = detail::round_to_int(angle * detail::kTwoOverPi);
  const float r = detail::subtract_quarter_turns(angle, quarter_turns);
  const float z = r * r;
  const float sin_r =
      r +
      r * z * (-1.0f / 6.0f + z * (1.0f / 120.0f + z * (-1.0f / 5040.0f + z * (1.0f / 362880.0f))));
  const float cos_r =
      1.0f + z * (-1.0f / 2.0f + z * (1.0f / 24.0f + z * (-1.0f / 720.0f + z * (1.0f / 40320.0f))));
  switch (static_cast<uint32_t>(quarter_turns) & 3u) {
    case 0:
      *sin_out = sin_r;
      *cos_out = cos_r;
      break;
    case 1:
      *sin_out = cos_r;
      *cos_out = -sin_r;
      break;
    case 2:
      *sin_out = -sin_r;
      *cos_out = -cos_r;
      break;
    default:
      *sin_out = -cos_r;
      *cos_out = sin_r;
      break;
  }
}

}  // namespace floorloop::firmware
