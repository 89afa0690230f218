/* lensrl_cpu: whether the AVX2+FMA kernels of lensrl run (shared by its source files; nothing exported). */
#ifndef LENSRL_CPU_H
#define LENSRL_CPU_H

#include <stdlib.h>

#if defined(__GNUC__) && defined(__x86_64__) && defined(__linux__)
/* One build that runs everywhere: the vector kernels are compiled for x86-64-v3 and picked at run time. */
#define LENSRL_DISPATCH 1
#define LENSRL_V3 __attribute__((target("arch=x86-64-v3")))

/* Whether the AVX2+FMA kernels run: where the CPU has them and LENSRL_PORTABLE is not set in the environment (the
 * portable kernels, for comparisons). */
static inline int lensrl_use_v3(void) {
    const char *portable = getenv("LENSRL_PORTABLE");
    if (portable != NULL && portable[0] != '\0' && portable[0] != '0') return 0;
    __builtin_cpu_init();
    return __builtin_cpu_supports("avx2") && __builtin_cpu_supports("fma");
}
#endif

#endif
