/* Fused CPU image formation for the digital twin: exposure, sensor noise, quantisation.
 *
 * Per frame f and pixel p (sensor.py's model, grey levels):
 *
 *     I     = a[p] + s[p] * E[f, p]
 *     noisy = I + sqrt(shot) * sqrt(max(I + read^2 / shot, 0)) * z      (shot > 0)
 *           = I + read * z                                               (shot = 0)
 *     out   = clamp(rint(noisy), 0, 255) / 255      (float32 output; uint8 output: the level itself)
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
 *
 * patterns() computes the projected patterns E themselves (fringes.pattern_stack):
 * each distinct pattern of a render once, from five per-pixel maps (projector
 * column, blur, fringe phasor, Gray code of the order) and one descriptor per frame;
 * the Gray-code stripe edges are blurred with a polynomial erf (A&S 7.1.26,
 * absolute error < 1.5e-7) and the same polynomial exp, so the patterns match
 * torch's to float rounding.
 */
#define PY_SSIZE_T_CLEAN
#include <Python.h>

#include <math.h>
#include <stdint.h>
#include <string.h>

#include "../structured_light/_parallel.h"

#define LANES 8
#define BLOCK 512 /* pixels per noise block, a multiple of 2 * LANES */

typedef struct Job Job;

struct Job {
    void (*per_frame)(const Job *j, int64_t item, int64_t frame); /* form_frame or pattern_frame */
    float *out;    /* frames as v / 255 (float32), or */
    uint8_t *out8; /* frames as bytes (the other is NULL) */
    const float *s, *a, *emitted;
    int64_t batch, frames, pixels;
    int64_t out_item_stride, emitted_item_stride; /* elements between items */
    const uint64_t *seeds;                         /* one per item (the group's noise seed) */
    int noise;
    float shot_root, shot_offset, read;
    /* patterns(): per item and pixel the projector column x, 1 / (sqrt(2) blur sigma), the fringe
     * phasor (c, s) and the Gray code of the fringe order; per frame a descriptor */
    const float *x, *inv_blur, *c, *s_phasor; /* (B, P) each */
    const int32_t *gray_code;                 /* (B, P) */
    const float *descriptors;              /* (F, 4): kind, then its parameters (see pattern_frame) */
    float period, gamma;
};

enum { PATTERN_PHASE_SHIFT = 0, PATTERN_GRAY = 1, PATTERN_COMPLEMENTARY = 2, PATTERN_CONSTANT = 3 };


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

static inline __attribute__((always_inline)) float exp_neg(float x) {
    /* e^x for -87 <= x <= 0 (relative error < 2e-7): 2^n e^r with |r| <= ln2 / 2. */
    float n = rintf(x * 1.44269504f);
    float r = (x - n * 0.693145751953125f) - n * 1.428606765330187e-06f;
    float p = 1.0f + r * (1.0f + r * (0.5f + r * (1.66666672e-1f + r * (4.16666418e-2f + r * (8.33336427e-3f + r * 1.38889148e-3f)))));
    int32_t bits = ((int32_t)n + 127) << 23;
    float scale;
    memcpy(&scale, &bits, sizeof scale);
    return p * scale;
}

static inline __attribute__((always_inline)) float erf_nonneg(float x) {
    /* erf(x) for x >= 0, Abramowitz & Stegun 7.1.26 (absolute error < 1.5e-7). Past x = 4 erf is 1.0f in
     * float32; the clamp also keeps exp() away from subnormals, which cost ~100 cycles each on some CPUs. */
    x = x < 4.0f ? x : 4.0f;
    float t = 1.0f / (1.0f + 0.3275911f * x);
    float poly = t * (0.254829592f + t * (-0.284496736f + t * (1.421413741f + t * (-1.453152027f + t * 1.061405429f))));
    return 1.0f - poly * exp_neg(-x * x);
}

static inline __attribute__((always_inline)) float soften(float sharp, float distance, float inv_blur) {
    /* fringes._soften: a stripe edge blurred by a Gaussian, inv_blur = 1 / (sqrt(2) max(sigma, 1e-6)). */
    return 0.5f + (sharp - 0.5f) * erf_nonneg(distance * inv_blur);
}

static inline __attribute__((always_inline)) float edge_distance(float x, float half_width) {
    /* fringes.stripe_edge_distance: distance to the nearest edge of stripes edged at odd multiples of half_width. */
    float q = x / half_width - 1.0f;
    float r = q - 2.0f * floorf(q * 0.5f);
    return (r < 2.0f - r ? r : 2.0f - r) * half_width;
}

CLONES static void pattern_frame(const Job *j, int64_t item, int64_t frame) {
    /* fringes.pattern_stack for one frame, then sensor.emission (gamma), into out[item, frame]. */
    const int64_t n = j->pixels, at = item * n;
    float *e = j->out + item * j->out_item_stride + frame * n;
    const float *d = j->descriptors + 4 * frame;
    const int kind = (int)d[0];
    const float *x = j->x + at, *inv_blur = j->inv_blur + at;
    if (kind == PATTERN_PHASE_SHIFT) { /* 0.5 + c cos(delta) - s sin(delta): p = (cos delta, -sin delta) */
        const float *c = j->c + at, *s = j->s_phasor + at, cd = d[1], msd = d[2];
        for (int64_t i = 0; i < n; ++i) e[i] = (0.5f + c[i] * cd) + s[i] * msd;
    } else if (kind == PATTERN_GRAY) { /* p = (bit shift from the LSB, stripe half width, inverse) */
        const int32_t *code = j->gray_code + at;
        const int shift = (int)d[1];
        const float half_width = d[2];
        const int inverse = d[3] != 0.0f;
        for (int64_t i = 0; i < n; ++i) {
            float sharp = (float)((code[i] >> shift) & 1);
            float soft = soften(sharp, edge_distance(x[i], half_width), inv_blur[i]);
            e[i] = inverse ? 1.0f - soft : soft;
        }
    } else if (kind == PATTERN_COMPLEMENTARY) { /* the LSB of the Gray code of floor(2 x / period) */
        const float twice = 2.0f / j->period, half_width = j->period / 2.0f;
        for (int64_t i = 0; i < n; ++i) {
            int32_t half_order = (int32_t)floorf(x[i] * twice);
            float sharp = (float)((half_order ^ (half_order >> 1)) & 1);
            e[i] = soften(sharp, edge_distance(x[i], half_width), inv_blur[i]);
        }
    } else {
        for (int64_t i = 0; i < n; ++i) e[i] = d[1];
    }
    if (j->gamma != 1.0f)
        for (int64_t i = 0; i < n; ++i) e[i] = powf(e[i] > 0.0f ? e[i] : 0.0f, j->gamma);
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

static inline __attribute__((always_inline)) void store_levels(const Job *j, int64_t at, const float *levels, int64_t n) {
    /* Grey levels 0..255 (integers) to the output: v / 255 as float32 (the torch stage's value), or the byte. */
    if (j->out8) {
        uint8_t *o = j->out8 + at;
        for (int64_t i = 0; i < n; ++i) o[i] = (uint8_t)(int32_t)levels[i];
    } else {
        float *o = j->out + at;
        for (int64_t i = 0; i < n; ++i) o[i] = levels[i] / 255.0f;
    }
}

CLONES static void form_frame(const Job *j, int64_t item, int64_t frame) {
    const int64_t P = j->pixels;
    const int64_t out_at = item * j->out_item_stride + frame * P; /* element offset into out or out8 */
    const float *s = j->s + item * P, *a = j->a + item * P;
    const float *e = j->emitted + item * j->emitted_item_stride + frame * P;
    float level[BLOCK];
    if (!j->noise) {
        for (int64_t first = 0; first < P; first += BLOCK) {
            int n = P - first < BLOCK ? (int)(P - first) : BLOCK;
            for (int i = 0; i < n; ++i) {
                float v = rintf(a[first + i] + s[first + i] * e[first + i]);
                level[i] = v < 0.0f ? 0.0f : (v > 255.0f ? 255.0f : v);
            }
            store_levels(j, out_at + first, level, n);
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
        const float *sp = s + first, *ap = a + first, *ep = e + first;
        if (j->shot_root > 0.0f) {
            const float root = j->shot_root, offset = j->shot_offset;
            for (int i = 0; i < n; ++i) {
                float signal = ap[i] + sp[i] * ep[i];
                float variance = signal + offset;
                variance = variance > 0.0f ? variance : 0.0f;
                float v = rintf(signal + root * sqrtf(variance) * normal[i]);
                level[i] = v < 0.0f ? 0.0f : (v > 255.0f ? 255.0f : v);
            }
        } else {
            const float read = j->read;
            for (int i = 0; i < n; ++i) {
                float v = rintf(ap[i] + sp[i] * ep[i] + read * normal[i]);
                level[i] = v < 0.0f ? 0.0f : (v > 255.0f ? 255.0f : v);
            }
        }
        store_levels(j, out_at + first, level, n);
    }
}

static void frame_range(const void *job, int64_t start, int64_t stop) {
    const Job *j = (const Job *)job; /* flat (item, frame) range, each frame by the job's per_frame */
    for (int64_t g = start; g < stop; ++g) j->per_frame(j, g / j->frames, g % j->frames);
}

static int parse_seeds(PyObject *seeds, Job *j, int64_t batch, uint64_t **values);

static PyObject *form_frames(PyObject *self, PyObject *args) {
    (void)self;
    Job j;
    memset(&j, 0, sizeof j);
    Py_ssize_t out, s, a, emitted, batch, frames, pixels, out_stride, emitted_stride;
    PyObject *seeds;
    int threads;
    int bytes;
    if (!PyArg_ParseTuple(args, "nnnnnnnnnOifffip", &out, &s, &a, &emitted, &batch, &frames, &pixels, &out_stride,
                          &emitted_stride, &seeds, &j.noise, &j.shot_root, &j.shot_offset, &j.read, &threads, &bytes))
        return NULL;
    if (batch < 0 || frames < 0 || pixels < 0 || !out || !s || !a || !emitted) {
        PyErr_SetString(PyExc_ValueError, "_sensor_kernel.form_frames: bad sizes or null buffers");
        return NULL;
    }
    uint64_t *seed_values = NULL;
    if (!parse_seeds(seeds, &j, batch, &seed_values)) return NULL;
    if (bytes) j.out8 = as_pointer(out);
    else j.out = as_pointer(out);
    j.s = as_pointer(s), j.a = as_pointer(a), j.emitted = as_pointer(emitted);
    j.batch = batch, j.frames = frames, j.pixels = pixels;
    j.out_item_stride = out_stride, j.emitted_item_stride = emitted_stride;

    Py_BEGIN_ALLOW_THREADS
    j.per_frame = form_frame;
    parallel_for(frame_range, &j, (int64_t)batch * frames, threads, 1);
    Py_END_ALLOW_THREADS
    PyMem_Free(seed_values);
    Py_RETURN_NONE;
}

static int parse_seeds(PyObject *seeds, Job *j, int64_t batch, uint64_t **values) {
    if (!PyTuple_Check(seeds) || PyTuple_GET_SIZE(seeds) != (j->noise ? batch : 0)) {
        PyErr_SetString(PyExc_ValueError, "_sensor_kernel: seeds must be a tuple of one int per item (none without noise)");
        return 0;
    }
    *values = PyMem_Malloc(sizeof(uint64_t) * (size_t)(batch > 0 ? batch : 1));
    if (!*values) {
        PyErr_NoMemory();
        return 0;
    }
    for (Py_ssize_t b = 0; j->noise && b < batch; ++b)
        (*values)[b] = (uint64_t)PyLong_AsUnsignedLongLongMask(PyTuple_GET_ITEM(seeds, b));
    if (PyErr_Occurred()) {
        PyMem_Free(*values);
        return 0;
    }
    j->seeds = *values;
    return 1;
}

static PyObject *patterns(PyObject *self, PyObject *args) {
    (void)self;
    Job j;
    memset(&j, 0, sizeof j);
    Py_ssize_t out, x, inv_blur, c, s_phasor, gray_code, batch, frames, pixels;
    PyObject *descriptors;
    int threads;
    if (!PyArg_ParseTuple(args, "nnnnnnnnnOffi", &out, &x, &inv_blur, &c, &s_phasor, &gray_code, &batch, &frames, &pixels,
                          &descriptors, &j.period, &j.gamma, &threads))
        return NULL;
    if (batch < 0 || frames < 0 || pixels < 0 || !out || !x || !inv_blur || !c || !s_phasor || !gray_code ||
        !(j.period > 0.0f)) {
        PyErr_SetString(PyExc_ValueError, "_sensor_kernel.patterns: bad sizes, period or null buffers");
        return NULL;
    }
    if (!PyTuple_Check(descriptors) || PyTuple_GET_SIZE(descriptors) != 4 * frames) {
        PyErr_SetString(PyExc_ValueError, "_sensor_kernel.patterns: descriptors must be a tuple of 4 floats per frame");
        return NULL;
    }
    float *desc = PyMem_Malloc(sizeof(float) * (size_t)(frames > 0 ? 4 * frames : 1));
    if (!desc) return PyErr_NoMemory();
    for (Py_ssize_t i = 0; i < 4 * frames; ++i) desc[i] = (float)PyFloat_AsDouble(PyTuple_GET_ITEM(descriptors, i));
    if (PyErr_Occurred()) {
        PyMem_Free(desc);
        return NULL;
    }
    for (Py_ssize_t f = 0; f < frames; ++f) { /* a known kind; a Gray bit within the 31 bits of an int32 code */
        const float kind = desc[4 * f], shift = desc[4 * f + 1];
        if (!(kind >= 0.0f && kind <= 3.0f && kind == floorf(kind)) ||
            (kind == PATTERN_GRAY && !(shift >= 0.0f && shift <= 30.0f && shift == floorf(shift)))) {
            PyErr_Format(PyExc_ValueError, "_sensor_kernel.patterns: frame %zd has an unknown descriptor (kind %g, bit %g)",
                         f, (double)kind, (double)shift);
            PyMem_Free(desc);
            return NULL;
        }
    }
    j.out = as_pointer(out), j.out_item_stride = (int64_t)frames * pixels;
    j.x = as_pointer(x), j.inv_blur = as_pointer(inv_blur), j.c = as_pointer(c), j.s_phasor = as_pointer(s_phasor);
    j.gray_code = as_pointer(gray_code), j.descriptors = desc, j.batch = batch, j.frames = frames, j.pixels = pixels;
    Py_BEGIN_ALLOW_THREADS
    j.per_frame = pattern_frame;
    parallel_for(frame_range, &j, (int64_t)batch * frames, threads, 1);
    Py_END_ALLOW_THREADS
    PyMem_Free(desc);
    Py_RETURN_NONE;
}

static PyMethodDef methods[] = {
    {"form_frames", form_frames, METH_VARARGS, "Fused exposure + noise + 8-bit quantisation; see src/simulate/sensor.py."},
    {"patterns", patterns, METH_VARARGS, "Every pattern of a capture at each pixel's projector column; see src/simulate/sensor.py."},
    {NULL, NULL, 0, NULL},
};

static struct PyModuleDef module = {PyModuleDef_HEAD_INIT, "_sensor_kernel", NULL, -1, methods, NULL, NULL, NULL, NULL};

PyMODINIT_FUNC PyInit__sensor_kernel(void) { return PyModule_Create(&module); }
