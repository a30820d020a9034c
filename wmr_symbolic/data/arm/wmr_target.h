/* What startup.c gives a bare-metal program on the emulated Cortex-M4F: text output and the
   exit status over semihosting, and the SysTick down-counter (24 bits, processor clock). */
#ifndef WMR_TARGET_H
#define WMR_TARGET_H
void wmr_target_write(const char* text);
void wmr_target_exit(int status);
void wmr_systick_start(void);
unsigned int wmr_systick_value(void);
#endif
