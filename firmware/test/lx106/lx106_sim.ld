/* Memory layout for bare-metal lx106 programs on qemu-system-xtensa -M sim -cpu lx106.
 *
 * The sim machine's map for this core (info mtree): dataram0 0x3ffc0000-0x3fffffff,
 * instram0 0x40000000-0x400fffff, sysrom0 0x50000000-0x53ffffff (reset vector at
 * its start). QEMU loads the ELF's segments at their physical (load) addresses.
 *
 * Code and read-only data live in "rom" (standing in for the ESP8266's
 * flash-mapped irom), .data is loaded there too and copied to dataram by
 * start.S, .bss and the stack are in dataram. This is not the ESP8266 memory
 * map (that comes from the SDK's eagle.*.ld); it only has to run the code.
 */
OUTPUT_ARCH(xtensa)
ENTRY(_start)

MEMORY
{
  dram (rw) : ORIGIN = 0x3ffc0000, LENGTH = 0x40000
  vecs (rx) : ORIGIN = 0x40000000, LENGTH = 0x400
  rom  (rx) : ORIGIN = 0x50000000, LENGTH = 0x100000
}

STACK_SIZE = 0x4000;

SECTIONS
{
  .vectors : { KEEP(*(.vectors)) } > vecs

  /* _start must be the first byte of rom: the reset vector. Literal pools
   * (-mtext-section-literals keeps them inside .text) precede their users. */
  .text :
  {
    KEEP(*(.reset_vector))
    *(.literal .text .literal.* .text.* .gnu.linkonce.t.*)
  } > rom

  .rodata :
  {
    . = ALIGN(4);
    *(.rodata .rodata.* .gnu.linkonce.r.*)
    . = ALIGN(4);
  } > rom

  .data :
  {
    . = ALIGN(4);
    _data_start = .;
    *(.data .data.* .gnu.linkonce.d.* .sdata .sdata.*)
    . = ALIGN(4);
    _data_end = .;
  } > dram AT > rom
  _data_load = LOADADDR(.data);

  .bss (NOLOAD) :
  {
    . = ALIGN(4);
    _bss_start = .;
    *(.bss .bss.* .gnu.linkonce.b.* .sbss .sbss.* COMMON)
    . = ALIGN(4);
    _bss_end = .;
  } > dram

  _stack_top = ORIGIN(dram) + LENGTH(dram);
  ASSERT(_bss_end + STACK_SIZE <= _stack_top, "dataram overflow: .data + .bss + stack")

  /* No C++ runtime here: global constructors would never run. */
  .init_array : { *(.init_array .init_array.* .ctors .ctors.*) } > rom
  ASSERT(SIZEOF(.init_array) == 0, "global constructors are not supported by start.S")

  /DISCARD/ : { *(.eh_frame .eh_frame_hdr .gcc_except_table) }
}
