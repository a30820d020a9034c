/* Bare-metal start-up of the emulated Cortex-M4F (QEMU mps2-an386): the vector table, a reset
   handler that enables the FPU, clears .bss and calls main, and ARM semihosting for text output
   and the exit status (QEMU: -semihosting-config enable=on,target=native).  No C library start
   files, no heap, no stdio. */
#include "wmr_target.h"

extern int main(void);
extern unsigned int __bss_start__, __bss_end__, __stack_top__;

static int semihost(int op, const void* arg) {
  register int r0 __asm__("r0") = op;
  register const void* r1 __asm__("r1") = arg;
  __asm__ volatile("bkpt 0xab" : "+r"(r0) : "r"(r1) : "memory");
  return r0;
}

void wmr_target_write(const char* text) { semihost(0x04, text); }   /* SYS_WRITE0 */

void wmr_target_exit(int status) {
  /* SYS_EXIT: ADP_Stopped_ApplicationExit (0x20026) ends QEMU with status 0, another reason
     (ADP_Stopped_RunTimeErrorUnknown, 0x20023) with status 1 */
  semihost(0x18, (const void*)(status == 0 ? 0x20026 : 0x20023));
  for (;;) {
  }
}

void wmr_systick_start(void) {
  *(volatile unsigned int*)0xE000E014 = 0x00FFFFFFu;   /* SYST_RVR: the 24-bit maximum */
  *(volatile unsigned int*)0xE000E018 = 0u;            /* SYST_CVR */
  *(volatile unsigned int*)0xE000E010 = 5u;            /* SYST_CSR: processor clock, enable */
}

unsigned int wmr_systick_value(void) { return *(volatile unsigned int*)0xE000E018; }

void wmr_reset_handler(void) {
  unsigned int* p;
  /* CPACR: full access to CP10 and CP11 (the FPU) before any floating-point instruction */
  *(volatile unsigned int*)0xE000ED88 |= 0xFu << 20;
  __asm__ volatile("dsb\n\tisb" ::: "memory");
  for (p = &__bss_start__; p < &__bss_end__; ++p) *p = 0u;
  wmr_target_exit(main());
}

static void wmr_fault_handler(void) {
  wmr_target_write("fault\n");
  wmr_target_exit(3);
}

__attribute__((section(".vectors"), used)) static void (*const wmr_vectors[16])(void) = {
    (void (*)(void))&__stack_top__, wmr_reset_handler, wmr_fault_handler, wmr_fault_handler,
    wmr_fault_handler, wmr_fault_handler, wmr_fault_handler, 0, 0, 0, 0, wmr_fault_handler,
    wmr_fault_handler, 0, wmr_fault_handler, wmr_fault_handler};
