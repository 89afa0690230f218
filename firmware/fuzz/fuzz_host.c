/* libFuzzer target on the host port (port/host/lensfw_host.c, the HAL and C ABI the Python simulation uses): the
 * tick runs only between main-loop passes, through lensfw_host_tick(). */
#include "lensfw_host.c"

#include "fuzz.h"

static struct lensfw_host *host;

struct lensfw *fuzz_target_fw(void)
{
    return &host->fw;
}

/* Everything transmitted goes through the stream check, as the Python side reads it (Firmware.transmit()). */
static void drain_tx(void)
{
    uint8_t out[4096];
    int32_t n;
    while ((n = lensfw_host_tx(host, out, (int32_t)sizeof(out))) > 0) {
        fuzz_check_tx(out, (size_t)n);
    }
}

void fuzz_target_power_on(uint8_t erase_store)
{
    if (host == NULL) {
        host = lensfw_host_new();
        if (host == NULL) {
            abort();
        }
    } else {
        drain_tx();
    }
    if (erase_store) {
        memset(host->store, 0xff, sizeof(host->store));
    }
    lensfw_host_reset(host);
}

void fuzz_target_deliver(const uint8_t *data, uint16_t len)
{
    lensfw_host_rx(host, data, len);
    drain_tx();
}

void fuzz_target_step(void)
{
    int32_t sensor[2];
    int32_t drive[2];
    int32_t trigger;
    sensor[0] = fuzz_sensor(&host->fw, 0);
    sensor[1] = fuzz_sensor(&host->fw, 1);
    trigger = lensfw_host_tick(host, sensor, drive);
    fuzz_check_tick(&host->fw, drive, (uint8_t)trigger);
    drain_tx();
}

void fuzz_target_set_trigger_input(uint8_t level)
{
    lensfw_host_set_trigger_input(host, level);
}

void fuzz_target_option(uint8_t which, uint16_t value)
{
    (void)which; /* the host port has no knobs: a 64 KiB transmit buffer, drained after every call */
    (void)value;
}
