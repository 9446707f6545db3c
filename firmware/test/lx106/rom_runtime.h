/* Stand-ins for the arithmetic helpers that the ESP8266 keeps in its boot ROM.
 *
 * Debian's xtensa-lx106 libgcc.a leaves out exactly the helpers that the chip's
 * ROM provides (eagle.rom.addr.v6.ld: __addsf3 = 0x4000c180, ...). On the chip
 * the SDK's linker script points those symbols at the ROM; under QEMU there is
 * no ROM, so rom_runtime.c implements them in portable C.
 *
 * Every name goes through ROM(): for the target it is the libgcc name, for the
 * host unit test (ROM_RUNTIME_HOST_TEST defined) it becomes test___addsf3 and
 * so on, so that the host's own libgcc and hardware stay untouched.
 *
 * Semantics: IEEE-754 binary32 / binary64, round to nearest even, no flags,
 * subnormals kept (no flush to zero). NaN results follow x86 SSE so that the
 * host and target builds agree bit for bit: a NaN operand is returned quieted
 * (the first one if both are NaN), an invalid operation (inf - inf, 0 * inf,
 * 0 / 0, inf / inf) returns the x86 default NaN 0xffc00000 / 0xfff8000000000000.
 * Out-of-range float -> integer conversions also follow x86-64 gcc code; see
 * rom_runtime.c.
 */
#ifndef FLOORLOOP_LX106_ROM_RUNTIME_H
#define FLOORLOOP_LX106_ROM_RUNTIME_H

#include <stdint.h>

#ifdef ROM_RUNTIME_HOST_TEST
#define ROM(name) test_##name
#else
#define ROM(name) name
#endif

#ifdef __cplusplus
extern "C" {
#endif

/* binary32 */
float ROM(__addsf3)(float a, float b);
float ROM(__subsf3)(float a, float b);
float ROM(__mulsf3)(float a, float b);
float ROM(__floatsisf)(int32_t i);
float ROM(__floatunsisf)(uint32_t u);
uint32_t ROM(__fixunssfsi)(float f);

/* binary64 (the firmware avoids double; these exist so that a stray double
 * never silently falls back to nothing, and they are tested like the rest) */
double ROM(__adddf3)(double a, double b);
double ROM(__subdf3)(double a, double b);
double ROM(__muldf3)(double a, double b);
double ROM(__divdf3)(double a, double b);
double ROM(__extendsfdf2)(float f);
float ROM(__truncdfsf2)(double d);
int32_t ROM(__fixdfsi)(double d);
uint32_t ROM(__fixunsdfsi)(double d);
double ROM(__floatsidf)(int32_t i);
double ROM(__floatunsidf)(uint32_t u);

/* integers */
int32_t ROM(__divsi3)(int32_t a, int32_t b);
uint32_t ROM(__udivsi3)(uint32_t a, uint32_t b);
uint32_t ROM(__umodsi3)(uint32_t a, uint32_t b);
int64_t ROM(__divdi3)(int64_t a, int64_t b);
uint64_t ROM(__udivdi3)(uint64_t a, uint64_t b);
uint64_t ROM(__umoddi3)(uint64_t a, uint64_t b);
int64_t ROM(__muldi3)(int64_t a, int64_t b);
uint64_t ROM(__umulsidi3)(uint32_t a, uint32_t b);

#ifdef __cplusplus
}
#endif

#endif /* FLOORLOOP_LX106_ROM_RUNTIME_H */
