/* Test outcome reporting for host and AVR: failed-check messages, the final PASS/FAIL line, the end of the run. */
#include <stdio.h>
#include <stdlib.h>

#include "test.h"

#ifdef __AVR__
#include <avr/interrupt.h>
#include <avr/io.h>
#include <avr/sleep.h>

#include "avr/avr_mcu_section.h"

/* simavr reads the MCU and clock from the ELF and prints each line written to GPIOR0 (ended by '\r') as "O:line". */
AVR_MCU(F_CPU, "atmega2560");
AVR_MCU_SIMAVR_CONSOLE(&GPIOR0);

static int console_put(char c, FILE *stream)
{
    (void)stream;
    GPIOR0 = (uint8_t)(c == '\n' ? '\r' : c);
    return 0;
}

static FILE console = FDEV_SETUP_STREAM(console_put, NULL, _FDEV_SETUP_WRITE);

/* Runs from the start-up code before main: route stdout and stderr to the simulator's console. */
void test_console_init(void) __attribute__((naked, used, section(".init8")));
void test_console_init(void)
{
    stdout = &console;
    stderr = &console;
}

/* TEST_TEXT strings are in flash. */
static void put_text(const char *text)
{
    fputs_P(text, stderr);
}

/* simavr ends the run when the CPU sleeps with interrupts disabled. */
TEST_NORETURN static void finish(int status)
{
    (void)status;
    cli();
    sleep_enable();
    for (;;) {
        sleep_cpu();
    }
}
#else
static void put_text(const char *text)
{
    fputs(text, stderr);
}

TEST_NORETURN static void finish(int status)
{
    fflush(stdout);
    exit(status);
}
#endif

/* Decimal text of a 64-bit value (the AVR's printf has no %lld); buf holds at least 21 characters. */
static const char *format_int64(int64_t v, char *buf)
{
    char *p = buf + 20;
    uint64_t magnitude = v < 0 ? (uint64_t)0 - (uint64_t)v : (uint64_t)v;
    *p = '\0';
    do {
        *--p = (char)('0' + (int)(magnitude % 10u));
        magnitude /= 10u;
    } while (magnitude != 0u);
    if (v < 0) {
        *--p = '-';
    }
    return p;
}

void test_fail_check(const char *file, int line, const char *cond)
{
    put_text(file);
    fprintf(stderr, ":%d: check failed: ", line);
    put_text(cond);
    fputs("\nFAIL\n", stderr);
    finish(1);
}

void test_fail_eq(const char *file, int line, const char *a_text, int64_t a, const char *b_text, int64_t b)
{
    char a_buf[21];
    char b_buf[21];
    put_text(file);
    fprintf(stderr, ":%d: ", line);
    put_text(a_text);
    fprintf(stderr, " == %s, expected ", format_int64(a, a_buf));
    put_text(b_text);
    fprintf(stderr, " == %s\nFAIL\n", format_int64(b, b_buf));
    finish(1);
}

int test_pass(const char *name)
{
    printf("%s: ok\nPASS\n", name);
    finish(0);
}
