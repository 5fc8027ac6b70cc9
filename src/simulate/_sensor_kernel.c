/* Fused CPU image formation for the digital twin: exposure, sensor noise, quantisation.
 *
 * Per frame f and pixel p (sensor.py's model, grey levels):
 *
 *     I     = a[p] + s[p] * E[f, p]
 *     noisy = I + sqrt(shot) * sqrt(max(I + read^2 / shot, 0)) * z      (shot > 0)
 *           = I + read * z                                               (shot = 0)
 *     out   = clamp(rint(noisy), 0, 255) / 255
 *
 * in one pass per frame, with z ~ N(0, 1) drawn here: eight interleaved
 * xoshiro128+ streams per frame, seeded by splitmix64 from the frame's own seed
 * (its capture group's seed and its index in the group), turned into normals by
 * Box-Muller. A frame's bytes therefore depend only on (group seed, frame index),
 * never on threads or on which other frames are rendered. The torch stage draws
 * with torch's generator instead: the two give different (equally Gaussian) noise.
 *
 * log, sin and cos are short polynomials on reduced ranges (relative error < 1e-7,
 * far below the noise they shape); only +, -, *, / and sqrt are used, without FMA
 * contraction, so the baseline and the AVX2 builds give identical bytes.
 */
#define PY_SSIZE_T_CLEAN
#include <Python.h>

#include <math.h>
#include <stdint.h>
#include <string.h>

#include "../structured_light/_parallel.h"

#define LANES 8
#define BLOCK 512 /* pixels per noise block, a multiple of 2 * LANES */

typedef struct {
    float *out;
    const float *s, *a, *emitted;
    int64_t batch, frames, pixels;
    int64_t out_item_stride, emitted_item_stride; /* elements between items */
    const uint64_t *seeds;                         /* one per item (the group's noise seed) */
    int noise;
    float shot_root, shot_offset, read;
} Job;


static uint64_t splitmix64(uint64_t *state) {
    uint64_t z = (*state += 0x9E3779B97F4A7C15ull);
    z = (z ^ (z >> 30)) * 0xBF58476D1CE4E5B9ull;
    z = (z ^ (z >> 27)) * 0x94D049BB133111EBull;
    return z ^ (z >> 31);
}

static inline __attribute__((always_inline)) float log_unit(float u) {
    /* ln(u) for u in (0, 1]: u = m 2^e with m in [sqrt(1/2), sqrt(2)), ln m = 2 atanh((m-1)/(m+1)). */
    uint32_t bits;
    memcpy(&bits, &u, sizeof bits);
    int32_t e = (int32_t)(bits >> 23) - 127;
    uint32_t mant = (bits & 0x007FFFFFu) | 0x3F800000u;
    float m;
    memcpy(&m, &mant, sizeof m);
    int big = m > 1.41421356f;
    m = big ? m * 0.5f : m;
    e += big;
    float t = (m - 1.0f) / (m + 1.0f);
    float z = t * t;
    float series = 1.0f + z * (0.333333333f + z * (0.2f + z * (0.142857143f + z * 0.111111111f)));
    return (float)e * 0.693147181f + 2.0f * t * series;
}

static inline __attribute__((always_inline)) void sincos_quarter(float x, float *sine, float *cosine) {
    /* sin and cos of x in [-pi/4, pi/4] (Taylor to x^9 / x^10: error < 4e-9). */
    float z = x * x;
    *sine = x * (1.0f + z * (-1.66666667e-1f + z * (8.33333333e-3f + z * (-1.98412698e-4f + z * 2.75573192e-6f))));
    *cosine = 1.0f + z * (-0.5f + z * (4.16666667e-2f + z * (-1.38888889e-3f + z * (2.48015873e-5f + z * -2.75573192e-7f))));
}

typedef uint32_t lanes_u32 __attribute__((vector_size(4 * LANES))); /* the LANES streams side by side */

static inline __attribute__((always_inline)) void xoshiro_step(lanes_u32 *x0, lanes_u32 *x1, lanes_u32 *x2, lanes_u32 *x3,
                                                              lanes_u32 *result) {
    /* One xoshiro128+ step of every stream; vector types, since GCC finds lane-wise
     * loops over small state arrays "not profitable" and leaves them scalar. */
    lanes_u32 t = *x1 << 9;
    *result = *x0 + *x3;
    *x2 ^= *x0, *x3 ^= *x1, *x1 ^= *x2, *x0 ^= *x3, *x2 ^= t;
    *x3 = (*x3 << 11) | (*x3 >> 21);
}

CLONES static void form_frame(const Job *j, int64_t item, int64_t frame) {
    const int64_t P = j->pixels;
    float *out = j->out + item * j->out_item_stride + frame * P;
    const float *s = j->s + item * P, *a = j->a + item * P;
    const float *e = j->emitted + item * j->emitted_item_stride + frame * P;
    if (!j->noise) {
        for (int64_t p = 0; p < P; ++p) {
            float v = rintf(a[p] + s[p] * e[p]);
            v = v < 0.0f ? 0.0f : (v > 255.0f ? 255.0f : v);
            out[p] = v / 255.0f;
        }
        return;
    }
    lanes_u32 x0, x1, x2, x3;
    uint64_t seed = j->seeds[item] ^ (0xD1B54A32D192ED03ull * (uint64_t)(frame + 1));
    for (int l = 0; l < LANES; ++l) {
        uint64_t r0 = splitmix64(&seed), r1 = splitmix64(&seed);
        x0[l] = (uint32_t)r0, x1[l] = (uint32_t)(r0 >> 32), x2[l] = (uint32_t)r1, x3[l] = (uint32_t)(r1 >> 32) | 1u;
    }
    const float quarter_turn = 1.57079633f;
    float normal[BLOCK];
    for (int64_t first = 0; first < P; first += BLOCK) {
        /* BLOCK normals, 2 * LANES per round: the stream order does not depend on P. */
        for (int round = 0; round < BLOCK / (2 * LANES); ++round) {
            lanes_u32 d1, d2;
            xoshiro_step(&x0, &x1, &x2, &x3, &d1);
            xoshiro_step(&x0, &x1, &x2, &x3, &d2);
            float *z = normal + round * 2 * LANES;
            for (int l = 0; l < LANES; ++l) {
                float u1 = (float)((d1[l] >> 8) + 1u) * 5.96046448e-8f;  /* (0, 1] */
                float r = sqrtf(-2.0f * log_unit(u1));
                uint32_t q = d2[l] >> 30;                                 /* quarter turn 0..3 */
                float phi = ((float)((d2[l] >> 6) & 0xFFFFFFu) * 5.96046448e-8f - 0.5f) * quarter_turn;
                float sn, cs;
                sincos_quarter(phi, &sn, &cs);
                /* angle q * pi/2 + phi, uniform over a full turn */
                float c = (q & 1u) ? -sn : cs, si = (q & 1u) ? cs : sn;
                c = (q & 2u) ? -c : c;
                si = (q & 2u) ? -si : si;
                z[l] = r * c;
                z[LANES + l] = r * si;
            }
        }
        int n = P - first < BLOCK ? (int)(P - first) : BLOCK;
        float *o = out + first;
        const float *sp = s + first, *ap = a + first, *ep = e + first;
        if (j->shot_root > 0.0f) {
            const float root = j->shot_root, offset = j->shot_offset;
            for (int i = 0; i < n; ++i) {
                float signal = ap[i] + sp[i] * ep[i];
                float variance = signal + offset;
                variance = variance > 0.0f ? variance : 0.0f;
                float v = rintf(signal + root * sqrtf(variance) * normal[i]);
                v = v < 0.0f ? 0.0f : (v > 255.0f ? 255.0f : v);
                o[i] = v / 255.0f;
            }
        } else {
            const float read = j->read;
            for (int i = 0; i < n; ++i) {
                float v = rintf(ap[i] + sp[i] * ep[i] + read * normal[i]);
                v = v < 0.0f ? 0.0f : (v > 255.0f ? 255.0f : v);
                o[i] = v / 255.0f;
            }
        }
    }
}

static void form_range(const void *job, int64_t start, int64_t stop) {
    const Job *j = (const Job *)job; /* flat (item, frame) range */
    for (int64_t g = start; g < stop; ++g) form_frame(j, g / j->frames, g % j->frames);
}

static PyObject *form_frames(PyObject *self, PyObject *args) {
    (void)self;
    Job j;
    memset(&j, 0, sizeof j);
    Py_ssize_t out, s, a, emitted, batch, frames, pixels, out_stride, emitted_stride;
    PyObject *seeds;
    int threads;
    if (!PyArg_ParseTuple(args, "nnnnnnnnnOifffi", &out, &s, &a, &emitted, &batch, &frames, &pixels, &out_stride,
                          &emitted_stride, &seeds, &j.noise, &j.shot_root, &j.shot_offset, &j.read, &threads))
        return NULL;
    if (batch < 0 || frames < 0 || pixels < 0 || !out || !s || !a || !emitted) {
        PyErr_SetString(PyExc_ValueError, "_sensor_kernel.form_frames: bad sizes or null buffers");
        return NULL;
    }
    if (!PyTuple_Check(seeds) || PyTuple_GET_SIZE(seeds) != (j.noise ? batch : 0)) {
        PyErr_SetString(PyExc_ValueError, "_sensor_kernel.form_frames: seeds must be a tuple of one int per item (none without noise)");
        return NULL;
    }
    uint64_t *seed_values = PyMem_Malloc(sizeof(uint64_t) * (size_t)(batch > 0 ? batch : 1));
    if (!seed_values) return PyErr_NoMemory();
    for (Py_ssize_t b = 0; j.noise && b < batch; ++b) {
        seed_values[b] = (uint64_t)PyLong_AsUnsignedLongLongMask(PyTuple_GET_ITEM(seeds, b));
    }
    if (PyErr_Occurred()) {
        PyMem_Free(seed_values);
        return NULL;
    }
    j.out = as_pointer(out), j.s = as_pointer(s), j.a = as_pointer(a), j.emitted = as_pointer(emitted);
    j.batch = batch, j.frames = frames, j.pixels = pixels;
    j.out_item_stride = out_stride, j.emitted_item_stride = emitted_stride, j.seeds = seed_values;

    Py_BEGIN_ALLOW_THREADS
    parallel_for(form_range, &j, (int64_t)batch * frames, threads, 1);
    Py_END_ALLOW_THREADS
    PyMem_Free(seed_values);
    Py_RETURN_NONE;
}

static PyMethodDef methods[] = {
    {"form_frames", form_frames, METH_VARARGS, "Fused exposure + noise + 8-bit quantisation; see src/simulate/sensor.py."},
    {NULL, NULL, 0, NULL},
};

static struct PyModuleDef module = {PyModuleDef_HEAD_INIT, "_sensor_kernel", NULL, -1, methods, NULL, NULL, NULL, NULL};

PyMODINIT_FUNC PyInit__sensor_kernel(void) { return PyModule_Create(&module); }
