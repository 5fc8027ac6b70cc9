/* Shared by the compiled CPU kernels (_decode_kernel.c, simulate/_sensor_kernel.c,
 * simulate/_heightfield_kernel.c): the CPU-feature clones and the thread fan-out.
 *
 * Work is a range of items [0, total) cut into contiguous slices, one per thread;
 * the calling thread takes the first slice, and a slice whose thread cannot start
 * runs on the calling thread, so a result never depends on how many threads ran.
 */
#ifndef SHINYSCAN_PARALLEL_H
#define SHINYSCAN_PARALLEL_H

#include <pthread.h>
#include <stdint.h>

#define PARALLEL_MAX_THREADS 64

/* GCC on x86-64: an AVX2 + FMA clone next to the baseline one, picked at load time by CPU
 * features. (arch=haswell would test the CPU model and pick the baseline on AMD.) */
#if defined(__GNUC__) && !defined(__clang__) && defined(__x86_64__)
#define CLONES __attribute__((target_clones("arch=x86-64-v3", "default")))
#else
#define CLONES
#endif

/* A buffer address passed from Python as an int (tensor.data_ptr()). */
static inline void *as_pointer(intptr_t address) { return (void *)address; }

typedef void (*range_fn)(const void *job, int64_t start, int64_t stop);

typedef struct {
    range_fn fn;
    const void *job;
    int64_t start, stop;
} parallel_slice;

static void *parallel_run_slice(void *arg) {
    const parallel_slice *s = (const parallel_slice *)arg;
    s->fn(s->job, s->start, s->stop);
    return NULL;
}

/* fn(job, start, stop) over [0, total) on up to `threads` threads, slice edges on multiples
 * of `align`. Call with the GIL released. */
static void parallel_for(range_fn fn, const void *job, int64_t total, int threads, int64_t align) {
    if (threads < 1) threads = 1;
    if (threads > PARALLEL_MAX_THREADS) threads = PARALLEL_MAX_THREADS;
    if (align < 1) align = 1;
    parallel_slice slices[PARALLEL_MAX_THREADS];
    pthread_t ids[PARALLEL_MAX_THREADS];
    int64_t chunk = (total + threads - 1) / threads;
    chunk = (chunk + align - 1) / align * align;
    for (int t = 0; t < threads; ++t) {
        int64_t start = t * chunk, stop = (t + 1) * chunk;
        slices[t] = (parallel_slice){fn, job, start < total ? start : total, stop < total ? stop : total};
    }
    int started = 0, failed = 0;
    for (int t = 1; t < threads; ++t) {
        if (pthread_create(&ids[t], NULL, parallel_run_slice, &slices[t]) != 0) {
            failed = t;
            break;
        }
        started = t;
    }
    parallel_run_slice(&slices[0]);
    if (failed)
        for (int t = failed; t < threads; ++t) parallel_run_slice(&slices[t]);
    for (int t = 1; t <= started; ++t) pthread_join(ids[t], NULL);
}

#endif
