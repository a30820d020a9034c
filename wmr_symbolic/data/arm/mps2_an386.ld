/* Linker script of the emulated Cortex-M4 board (QEMU machine mps2-an386): code and data in
   the 4 MB SSRAM1 at 0x00000000 (RAM in the emulator, so .data needs no copy), the stack at the
   top of the 4 MB SSRAM2 at 0x20000000. */
MEMORY
{
  SSRAM1 (rwx) : ORIGIN = 0x00000000, LENGTH = 4M
  SSRAM2 (rwx) : ORIGIN = 0x20000000, LENGTH = 4M
}
ENTRY(wmr_reset_handler)
SECTIONS
{
  .vectors : { KEEP(*(.vectors)) } > SSRAM1
  .text : { *(.text*) *(.rodata*) } > SSRAM1
  .ARM.exidx : { *(.ARM.exidx*) } > SSRAM1
  .data : { *(.data*) } > SSRAM1
  .bss (NOLOAD) : { __bss_start__ = .; *(.bss*) *(COMMON) . = ALIGN(4); __bss_end__ = .; } > SSRAM1
  __stack_top__ = ORIGIN(SSRAM2) + LENGTH(SSRAM2);
  end = .;
}
