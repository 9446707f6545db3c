/* See semihost.h. Call numbers are QEMU's xtensa semihosting (TARGET_SYS_*). */
#include "semihost.h"

enum { SYS_EXIT = 1, SYS_WRITE = 4 };
enum { STDOUT_FD = 1 };

static int32_t simcall3(int32_t nr, int32_t a, int32_t b, int32_t c) {
  register int32_t r2 __asm__("a2") = nr;
  register int32_t r3 __asm__("a3") = a;
  register int32_t r4 __asm__("a4") = b;
  register int32_t r5 __asm__("a5") = c;
  __asm__ volatile("simcall" : "+r"(r2), "+r"(r3) : "r"(r4), "r"(r5) : "memory");
  return r2;
}

void sh_write(const char *buf, size_t len) {
  while (len > 0) {
    int32_t n = simcall3(SYS_WRITE, STDOUT_FD, (int32_t)(uintptr_t)buf, (int32_t)len);
    if (n <= 0) return;
    buf += n;
    len -= (size_t)n;
  }
}

void sh_puts(const char *s) {
  size_t n = 0;
  while (s[n]) ++n;
  sh_write(s, n);
}

void sh_put_hex32(uint32_t v) {
  static const char digits[] = "0123456789abcdef";
  char buf[8];
  int i;
  for (i = 7; i >= 0; --i) {
    buf[i] = digits[v & 15u];
    v >>= 4;
  }
  sh_write(buf, sizeof buf);
}

void sh_put_u32(uint32_t v) {
  char buf[10];
  int i = 10;
  do {
    buf[--i] = (char)('0' + v % 10u);
    v /= 10u;
  } while (v);
  sh_write(buf + i, (size_t)(10 - i));
}

void sh_exit(int status) {
  for (;;) simcall3(SYS_EXIT, status, 0, 0);
}
