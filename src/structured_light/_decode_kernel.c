/* Fused CPU decoder for 8-bit scans: one pass over the frames per pixel block.
 *
 * The same decoding as decode._decode_block on uint8 input (plain N-step, Gray code
 * with optional complementary bit, thresholds "background" / "inverse" /
 * "white_black"), but every intermediate stays in registers or a small stack
 * buffer instead of a full-size tensor per step: the torch version streams about
 * twenty 2-MP maps through memory, this one reads the frames once and writes the
 * seven outputs once. Called by decode._native_decode, which checks every input
 * and falls back to torch for anything this kernel does not cover.
 *
 * Arithmetic follows the torch path step by step (float32, same operand order, no
 * FP contraction), so integer outputs (order, masks) are identical and float
 * outputs agree to a few ulp; the one deliberate difference is atan2, which here is
 * a polynomial (Cephes atanf, ~2 ulp) that the compiler can vectorise.
 */
#define PY_SSIZE_T_CLEAN
#include <Python.h>

#include <math.h>
#include <stdint.h>
#include <string.h>

#include "_parallel.h"

#define MAX_STEPS 64
#define MAX_BITS 30
#define BLOCK 512

enum { MODE_BACKGROUND = 0, MODE_INVERSE = 1, MODE_WHITE_BLACK = 2 };

typedef struct {
    const uint8_t *ps, *gray, *inverse, *white, *black, *comp;
    int64_t batch, pixels; /* items, pixels per plane */
    int steps, bits, mode;
    int difference, ci, cj, sk, sl; /* N-step sums as frame differences (N = 4) */
    float cos_row[MAX_STEPS], sin_row[MAX_STEPS];
    float min_modulation;  /* raw units */
    int saturation_level;  /* uint8 level; 256 = nothing saturates */
    float modulation_scale, modulation_out, background_scale, steps_f;
    float pi, below_two_pi, two_pi, quarter, three_quarters;
    float *phase, *wrapped, *modulation, *background;
    int32_t *order;
    uint8_t *saturated, *valid;
} Job;


static inline __attribute__((always_inline)) float atan2_poly(float y, float x) {
    /* atan2 by octant reduction and Cephes' atanf polynomial on |u| <= tan(pi/8). */
    float ax = fabsf(x), ay = fabsf(y);
    float hi = ax > ay ? ax : ay, lo = ax > ay ? ay : ax;
    /* Unconditional divisions: a division under a condition is not if-converted (it could
     * trap), which would keep the loop scalar. */
    float t = lo / (hi > 0.0f ? hi : 1.0f);
    int big = t > 0.41421356237f;
    float reduced = (t - 1.0f) / (t + 1.0f);
    float u = big ? reduced : t;
    float z = u * u;
    float p = (((8.05374449538e-2f * z - 1.38776856032e-1f) * z + 1.99777106478e-1f) * z - 3.33329491539e-1f) * z * u + u;
    float a = big ? p + 0.785398163397f : p;
    a = ay > ax ? 1.57079632679f - a : a;
    a = signbit(x) ? 3.14159265359f - a : a;
    return signbit(y) ? -a : a;
}

static inline __attribute__((always_inline)) void max_into(uint8_t *restrict peak, const uint8_t *restrict plane, int n) {
    for (int i = 0; i < n; ++i) peak[i] = plane[i] > peak[i] ? plane[i] : peak[i];
}

static inline __attribute__((always_inline)) void accumulate_frame(float *restrict total, float *restrict c, float *restrict s,
                                                                   const uint8_t *restrict plane, float wc, float ws, int n) {
    for (int i = 0; i < n; ++i) {
        float v = (float)plane[i];
        total[i] += v;
        c[i] += wc * v;
        s[i] += ws * v;
    }
}

CLONES static void decode_block(const Job *j, int64_t item, int64_t first, int n) {
    float total[BLOCK], neg_cos[BLOCK], neg_sin[BLOCK], wrapped[BLOCK], mod_raw[BLOCK];
    uint8_t brightest[BLOCK];
    const int64_t P = j->pixels;
    const int64_t base = item * P + first;
    const uint8_t *ps = j->ps + item * j->steps * P + first;

    /* N-step sums, in the torch path's order. */
    if (j->difference) {
        const uint8_t *p0 = ps, *p1 = ps + P, *p2 = ps + 2 * P, *p3 = ps + 3 * P;
        const uint8_t *c0 = ps + j->ci * P, *c1 = ps + j->cj * P, *s0 = ps + j->sk * P, *s1 = ps + j->sl * P;
        for (int i = 0; i < n; ++i) {
            total[i] = (((float)p0[i] + (float)p1[i]) + (float)p2[i]) + (float)p3[i];
            neg_cos[i] = -((float)c0[i] - (float)c1[i]);
            neg_sin[i] = -((float)s0[i] - (float)s1[i]);
        }
    } else {
        /* sum I, sum w_c I, sum w_s I, negated below like the torch path's neg_() */
        for (int i = 0; i < n; ++i) total[i] = neg_cos[i] = neg_sin[i] = 0.0f;
        for (int k = 0; k < j->steps; ++k) accumulate_frame(total, neg_cos, neg_sin, ps + k * P, j->cos_row[k], j->sin_row[k], n);
        for (int i = 0; i < n; ++i) {
            neg_cos[i] = -neg_cos[i];
            neg_sin[i] = -neg_sin[i];
        }
    }
    for (int i = 0; i < n; ++i) brightest[i] = ps[i];
    for (int k = 1; k < j->steps; ++k) max_into(brightest, ps + k * P, n);

    /* Wrapped phase, modulation, background, masks. */
    float *out_wrapped = j->wrapped + base, *out_mod = j->modulation + base, *out_bg = j->background + base;
    uint8_t *out_sat = j->saturated + base, *out_valid = j->valid + base;
    for (int i = 0; i < n; ++i) {
        float w = atan2_poly(neg_sin[i], neg_cos[i]) + j->pi;
        w = w > j->below_two_pi ? j->below_two_pi : w;
        wrapped[i] = w;
        out_wrapped[i] = w;
        float m = sqrtf(neg_sin[i] * neg_sin[i] + neg_cos[i] * neg_cos[i]) * j->modulation_scale;
        mod_raw[i] = m;
        out_mod[i] = m * j->modulation_out;
        out_bg[i] = total[i] * j->background_scale;
    }
    for (int i = 0; i < n; ++i) {
        uint8_t sat = brightest[i] >= j->saturation_level;
        out_sat[i] = sat;
        out_valid[i] = (uint8_t)(mod_raw[i] >= j->min_modulation) & (uint8_t)(sat ^ 1u);
    }

    /* Gray code -> fringe order (with the complementary correction) -> absolute phase. */
    int32_t reference[BLOCK], pair_sum[BLOCK];
    uint32_t code[BLOCK];
    if (j->mode == MODE_BACKGROUND) {
        for (int i = 0; i < n; ++i) reference[i] = (int32_t)(total[i] / j->steps_f); /* torch: (total / N).to(uint8) */
    } else if (j->mode == MODE_WHITE_BLACK) {
        const uint8_t *white = j->white + item * P + first, *black = j->black + item * P + first;
        for (int i = 0; i < n; ++i) reference[i] = (white[i] & black[i]) + ((white[i] ^ black[i]) >> 1);
    }
    for (int i = 0; i < n; ++i) code[i] = 0, pair_sum[i] = 0;
    const uint8_t *gray = j->gray + item * j->bits * P + first;
    for (int k = 0; k < j->bits; ++k) {
        const uint8_t *plane = gray + k * P;
        if (j->mode == MODE_INVERSE) {
            const uint8_t *inverse = j->inverse + item * j->bits * P + first + k * P;
            for (int i = 0; i < n; ++i) {
                code[i] = (code[i] << 1) | (uint32_t)(plane[i] > inverse[i]);
                pair_sum[i] += (int32_t)plane[i] + (int32_t)inverse[i];
            }
        } else {
            for (int i = 0; i < n; ++i) code[i] = (code[i] << 1) | (uint32_t)((int32_t)plane[i] > reference[i]);
        }
    }
    float *out_phase = j->phase + base;
    int32_t *out_order = j->order + base;
    if (j->comp) {
        const uint8_t *comp = j->comp + item * P + first;
        const int nbits = j->bits + 1;
        if (j->mode == MODE_INVERSE) {
            for (int i = 0; i < n; ++i) code[i] = (code[i] << 1) | (uint32_t)(2 * j->bits * (int32_t)comp[i] > pair_sum[i]);
        } else {
            for (int i = 0; i < n; ++i) code[i] = (code[i] << 1) | (uint32_t)((int32_t)comp[i] > reference[i]);
        }
        for (int shift = 1; shift < nbits; shift *= 2)
            for (int i = 0; i < n; ++i) code[i] ^= code[i] >> shift;
        if (j->difference) {
            const uint8_t *c0 = ps + j->ci * P, *c1 = ps + j->cj * P, *s0 = ps + j->sk * P, *s1 = ps + j->sl * P;
            for (int i = 0; i < n; ++i) {
                uint32_t cos_positive = c0[i] > c1[i], sin_negative = s0[i] < s1[i];
                uint32_t low = cos_positive & (sin_negative ^ 1u), high = cos_positive & sin_negative;
                uint32_t correction = (code[i] & 1u & (low ^ 1u)) | high;
                out_order[i] = (int32_t)((code[i] + 1u) >> 1) - (int32_t)correction;
            }
        } else {
            for (int i = 0; i < n; ++i) {
                uint32_t low = wrapped[i] < j->quarter, high = wrapped[i] > j->three_quarters;
                uint32_t correction = (code[i] & 1u & (low ^ 1u)) | high;
                out_order[i] = (int32_t)((code[i] + 1u) >> 1) - (int32_t)correction;
            }
        }
    } else {
        for (int shift = 1; shift < j->bits; shift *= 2)
            for (int i = 0; i < n; ++i) code[i] ^= code[i] >> shift;
        for (int i = 0; i < n; ++i) out_order[i] = (int32_t)code[i];
    }
    for (int i = 0; i < n; ++i) {
        float phase = fmaf((float)out_order[i], j->two_pi, wrapped[i]);
        out_phase[i] = out_valid[i] ? phase : NAN;
    }
}

static void decode_range(const void *job, int64_t start, int64_t stop) {
    /* Flat (item, pixel) range, block by block; a block never crosses an item. */
    const Job *j = (const Job *)job;
    int64_t g = start;
    while (g < stop) {
        int64_t item = g / j->pixels, first = g % j->pixels;
        int64_t left = j->pixels - first;
        if (left > stop - g) left = stop - g;
        int n = left > BLOCK ? BLOCK : (int)left;
        decode_block(j, item, first, n);
        g += n;
    }
}

static PyObject *decode_u8(PyObject *self, PyObject *args) {
    (void)self;
    Job j;
    memset(&j, 0, sizeof j);
    Py_ssize_t ps, gray, inverse, white, black, comp, phase, wrapped, order, mod, bg, sat, valid;
    Py_ssize_t batch, pixels;
    int threads;
    PyObject *cos_row, *sin_row;
    if (!PyArg_ParseTuple(args, "nnnnnnnnnnnnnnniiiiiiiiOOfifffffffffi", &ps, &gray, &inverse, &white, &black, &comp,
                          &phase, &wrapped, &order, &mod, &bg, &sat, &valid, &batch, &pixels, &j.steps, &j.bits,
                          &j.mode, &j.difference, &j.ci, &j.cj, &j.sk, &j.sl, &cos_row, &sin_row,
                          &j.min_modulation, &j.saturation_level, &j.modulation_scale, &j.modulation_out,
                          &j.background_scale, &j.steps_f, &j.pi, &j.below_two_pi, &j.two_pi, &j.quarter,
                          &j.three_quarters, &threads))
        return NULL;
    if (j.steps < 3 || j.steps > MAX_STEPS || j.bits < 1 || j.bits > MAX_BITS || batch < 0 || pixels < 0 ||
        j.mode < 0 || j.mode > 2) {
        PyErr_Format(PyExc_ValueError, "_decode_kernel: unsupported steps=%d bits=%d mode=%d", j.steps, j.bits, j.mode);
        return NULL;
    }
    if (j.difference && (j.steps != 4 || j.ci < 0 || j.ci > 3 || j.cj < 0 || j.cj > 3 || j.sk < 0 || j.sk > 3 ||
                         j.sl < 0 || j.sl > 3)) {
        PyErr_SetString(PyExc_ValueError, "_decode_kernel: difference rows need N = 4 and frame indices 0..3");
        return NULL;
    }
    if (!PyTuple_Check(cos_row) || !PyTuple_Check(sin_row) || PyTuple_GET_SIZE(cos_row) != j.steps ||
        PyTuple_GET_SIZE(sin_row) != j.steps) {
        PyErr_SetString(PyExc_ValueError, "_decode_kernel: cos_row and sin_row must be tuples of N floats");
        return NULL;
    }
    for (int k = 0; k < j.steps; ++k) {
        j.cos_row[k] = (float)PyFloat_AsDouble(PyTuple_GET_ITEM(cos_row, k));
        j.sin_row[k] = (float)PyFloat_AsDouble(PyTuple_GET_ITEM(sin_row, k));
    }
    if (PyErr_Occurred()) return NULL;
    if ((j.mode == MODE_INVERSE && !inverse) || (j.mode == MODE_WHITE_BLACK && (!white || !black)) || !ps || !gray) {
        PyErr_SetString(PyExc_ValueError, "_decode_kernel: missing input plane for the threshold mode");
        return NULL;
    }
    j.ps = as_pointer(ps), j.gray = as_pointer(gray), j.comp = as_pointer(comp);
    j.inverse = j.mode == MODE_INVERSE ? as_pointer(inverse) : NULL;
    j.white = as_pointer(white), j.black = as_pointer(black);
    j.phase = as_pointer(phase), j.wrapped = as_pointer(wrapped), j.order = as_pointer(order);
    j.modulation = as_pointer(mod), j.background = as_pointer(bg);
    j.saturated = as_pointer(sat), j.valid = as_pointer(valid);
    j.batch = batch, j.pixels = pixels;

    int64_t total = (int64_t)batch * pixels;
    if (total < (int64_t)threads * 4 * BLOCK) threads = 1; /* small maps: a thread costs more than it saves */
    Py_BEGIN_ALLOW_THREADS
    parallel_for(decode_range, &j, total, threads, BLOCK);
    Py_END_ALLOW_THREADS
    Py_RETURN_NONE;
}

static PyMethodDef methods[] = {
    {"decode_u8", decode_u8, METH_VARARGS, "Fused uint8 scan decoder; see src/structured_light/decode.py (_native_decode)."},
    {NULL, NULL, 0, NULL},
};

static struct PyModuleDef module = {PyModuleDef_HEAD_INIT, "_decode_kernel", NULL, -1, methods, NULL, NULL, NULL, NULL};

PyMODINIT_FUNC PyInit__decode_kernel(void) { return PyModule_Create(&module); }
