/* Minimal console and exit for bare-metal lx106 code under QEMU's xtensa
 * semihosting (qemu-system-xtensa -semihosting): the `simcall` instruction with
 * the call number in a2 and the arguments in a3..a5; the result comes back in a2.
 */
#ifndef FLOORLOOP_LX106_SEMIHOST_H
#define FLOORLOOP_LX106_SEMIHOST_H

#include <stddef.h>
#include <stdint.h>

#ifdef __cplusplus
extern "C" {
#endif

void sh_write(const char *buf, size_t len); /* to the host's stdout */
void sh_puts(const char *s);                /* no newline added */
void sh_put_hex32(uint32_t v);              /* 8 lower-case hex digits */
void sh_put_u32(uint32_t v);                /* decimal */
void sh_exit(int status) __attribute__((noreturn));

#ifdef __cplusplus
}
#endif

#endif /* FLOORLOOP_LX106_SEMIHOST_H */
