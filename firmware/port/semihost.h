/* ARM semihosting for the images run under QEMU (-semihosting): print text and numbers, end the run. */
#ifndef LENSFW_PORT_SEMIHOST_H
#define LENSFW_PORT_SEMIHOST_H

#include <stdint.h>

#define SEMIHOST_SYS_WRITE0 0x04
#define SEMIHOST_SYS_EXIT 0x18
#define SEMIHOST_EXIT_SUCCESS 0x20026u /* ADP_Stopped_ApplicationExit */
#define SEMIHOST_EXIT_FAILURE 0x20023u /* ADP_Stopped_RunTimeErrorUnknown */

static inline int semihost(int op, const void *arg)
{
    register int r0 __asm__("r0") = op;
    register const void *r1 __asm__("r1") = arg;
    __asm__ __volatile__("bkpt 0xab" : "+r"(r0) : "r"(r1) : "memory");
    return r0;
}

static inline void print(const char *text)
{
    semihost(SEMIHOST_SYS_WRITE0, text);
}

static inline void print_number(uint32_t value)
{
    char digits[12];
    int i = 11;
    digits[i] = '\0';
    do {
        digits[--i] = (char)('0' + (int)(value % 10u));
        value /= 10u;
    } while (value != 0u && i > 0);
    print(&digits[i]);
}

/* End the QEMU run with success or failure (QEMU's exit status follows). */
static inline void semihost_exit(int success)
{
    semihost(SEMIHOST_SYS_EXIT, (const void *)(uintptr_t)(success ? SEMIHOST_EXIT_SUCCESS : SEMIHOST_EXIT_FAILURE));
}

#endif /* LENSFW_PORT_SEMIHOST_H */
