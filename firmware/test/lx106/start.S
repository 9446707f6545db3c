/* Reset code for bare-metal lx106 programs under qemu-system-xtensa -M sim -cpu lx106.
 *
 * QEMU ignores the ELF entry point: the core starts at its reset vector
 * 0x50000000, where lx106_sim.ld puts .reset_vector. call0 ABI, so there is no
 * register window to set up: load the stack pointer (a1), copy .data from its
 * load address, zero .bss, call main(), and hand main's return value to the
 * semihosting exit call.
 *
 * Any exception lands in one of the vectors below (VECBASE resets to
 * 0x40000000 on this core; lx106_sim.ld places .vectors there) and ends the
 * run with exit status 100 + EXCCAUSE, so a fault fails fast instead of spinning.
 */
#define SYS_EXIT 1

    .section .reset_vector, "ax"
    .global _start
    .type _start, @function
    .align 4
_start:
    j       .Lreset
    .align 4
.Lstack_top:    .word _stack_top
.Ldata_start:   .word _data_start
.Ldata_end:     .word _data_end
.Ldata_load:    .word _data_load
.Lbss_start:    .word _bss_start
.Lbss_end:      .word _bss_end
.Lmain:         .word main
.Lreset:
    l32r    a1, .Lstack_top
    movi    a0, 0                   /* no return address: ends backtraces */

    /* .data: copy word by word (the linker script aligns both ends to 4) */
    l32r    a2, .Ldata_start
    l32r    a3, .Ldata_end
    l32r    a4, .Ldata_load
1:  bgeu    a2, a3, 2f
    l32i    a5, a4, 0
    s32i    a5, a2, 0
    addi    a2, a2, 4
    addi    a4, a4, 4
    j       1b
2:
    /* .bss: zero */
    l32r    a2, .Lbss_start
    l32r    a3, .Lbss_end
    movi    a4, 0
3:  bgeu    a2, a3, 4f
    s32i    a4, a2, 0
    addi    a2, a2, 4
    j       3b
4:
    movi    a2, 0                   /* argc */
    movi    a3, 0                   /* argv */
    l32r    a0, .Lmain
    callx0  a0
    mov     a3, a2                  /* exit status = main's return value */
5:  movi    a2, SYS_EXIT
    simcall
    j       5b
    .size _start, . - _start

/* Exception vectors at VECBASE (0x40000000): debug +0x10, NMI +0x20,
 * kernel +0x30, user +0x50, double +0x70. Each jumps to one handler. */
    .section .vectors, "ax"
    .align 4
    .global _vectors
_vectors:
    .org 0x10
    j       .Lfatal
    .org 0x20
    j       .Lfatal
    .org 0x30
    j       .Lfatal
    .org 0x50
    j       .Lfatal
    .org 0x70
    j       .Lfatal
    .align 4
.Lfatal:
    rsr     a3, exccause
    addi    a3, a3, 100
    movi    a2, SYS_EXIT
    simcall
    j       .Lfatal
