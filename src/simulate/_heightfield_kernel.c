/* Height-field ray casting on the CPU: camera hits and projector shadows, one ray at a time.
 *
 * The same marching as heightfield._trace_dense / _shadow_dense (uniform samples
 * across the slab, the first sample below the surface brackets the hit, regula
 * falsi refines it; a shadow ray is any sample below the surface), with the same
 * bilinear height lookup as grid_sample(align_corners=True, padding zeros) and
 * the same object-box culling. The torch version evaluates every sample of every
 * ray as a (B, N, K) tensor; here a ray stops at its first hit, and rays whose
 * path misses every object box cost a box test. Float32 throughout, like the
 * torch path; the lookups sum the four corners in grid_sample's order, so hits
 * agree with it to float rounding (tests).
 */
#define PY_SSIZE_T_CLEAN
#include <Python.h>

#include <math.h>
#include <stdint.h>
#include <string.h>

#include "../structured_light/_parallel.h"
#include "_border_sampling.h"

#define TILE 8

typedef struct {
    const float *height; /* (B, G, G) with item stride height_stride */
    int64_t height_stride;
    int grid;
    const float *scale, *shift; /* (B,), (B, 2): grid coordinate = plane * scale + shift */
    const float *hmax;          /* (B,) */
    const float *boxes;         /* (B, M, 4) x_lo x_hi y_lo y_hi, NaN rows unused; NULL: no culling */
    int boxes_per_scene;
    int64_t batch, rays;
    int steps, refine;
    /* trace */
    const float *origin, *dirs; /* (B, 3), (B, N, 3) */
    float *t_out;               /* (B, N) */
    /* shadow */
    const float *points, *light, *texel; /* (B, N, 3), (B, 3), (B,) */
    uint8_t *shadow_out;                 /* (B, N) */
    /* per scene: an upper bound of the bilinear height over each TILE x TILE block of cells */
    float *bound;
    int tiles;
    /* per scene: the heights with a border of zeros, (G + 2) x (G + 2), so that a lookup reads its
     * four corners without testing each against the grid (grid_sample's zero padding) */
    float *padded;
} Job;


static inline float linspace_at(int i, int count, float step) {
    /* torch.linspace(0, 1, count)[i] on the CPU: start + i step for the first half, end - (count - 1 - i) step after. */
    return i < count / 2 ? step * (float)i : 1.0f - step * (float)(count - 1 - i);
}

static inline float height_at(const float *padded, int g, float gx, float gy) {
    /* grid_sample(..., mode="bilinear", padding_mode="zeros", align_corners=True) of one channel, from
     * the zero-bordered copy: a corner outside the grid reads a border zero and adds +0 where
     * grid_sample skips it, so the sum is the same. */
    float ix = ((gx + 1.0f) / 2.0f) * (float)(g - 1);
    float iy = ((gy + 1.0f) / 2.0f) * (float)(g - 1);
    if (!(ix >= -1.0f && ix < (float)g && iy >= -1.0f && iy < (float)g)) return 0.0f; /* all corners outside; NaN too */
    int x0 = floor_int(ix), y0 = floor_int(iy);
    float fx0 = (float)x0, fy0 = (float)y0;
    float wx1 = ix - fx0, wx0 = (fx0 + 1.0f) - ix, wy1 = iy - fy0, wy0 = (fy0 + 1.0f) - iy;
    const int64_t w = g + 2;
    const float *row0 = padded + (int64_t)(y0 + 1) * w + (x0 + 1), *row1 = row0 + w;
    float out = 0.0f;
    out += row0[0] * (wx0 * wy0);
    out += row0[1] * (wx1 * wy0);
    out += row1[0] * (wx0 * wy1);
    out += row1[1] * (wx1 * wy1);
    return out;
}

static void build_padded(Job *j) {
    const int g = j->grid;
    const int64_t w = g + 2;
    for (int64_t b = 0; b < j->batch; ++b) {
        const float *h = j->height + b * j->height_stride;
        float *p = j->padded + b * w * w;
        memset(p, 0, sizeof(float) * (size_t)w);
        for (int y = 0; y < g; ++y) {
            float *row = p + (int64_t)(y + 1) * w;
            row[0] = 0.0f, row[g + 1] = 0.0f;
            memcpy(row + 1, h + (int64_t)y * g, sizeof(float) * (size_t)g);
        }
        memset(p + (int64_t)(g + 1) * w, 0, sizeof(float) * (size_t)w);
    }
}

static void build_bounds(Job *j) {
    /* Tile T (per axis) holds the cells whose index + 1 lies in [TILE T, TILE T + TILE - 1], i.e.
     * cells x0 in [TILE T - 1, TILE T + TILE - 2] with corners [TILE T - 1, TILE T + TILE - 1].
     * Its bound is the max over texels one wider each side, [TILE T - 2, TILE T + TILE], and 0:
     * corners outside the grid contribute 0 and the bilinear weights sum to <= 1, so it bounds
     * every height whose cell lies in the tile, also when the cell was located from a
     * position off by less than a texel (see ray_bound). */
    const int g = j->grid, n = j->tiles;
    for (int64_t b = 0; b < j->batch; ++b) {
        const float *h = j->height + b * j->height_stride;
        float *out = j->bound + b * n * n;
        for (int ty = 0; ty < n; ++ty)
            for (int tx = 0; tx < n; ++tx) {
                float m = 0.0f;
                int y_lo = ty * TILE - 2 < 0 ? 0 : ty * TILE - 2, y_hi = ty * TILE + TILE > g - 1 ? g - 1 : ty * TILE + TILE;
                int x_lo = tx * TILE - 2 < 0 ? 0 : tx * TILE - 2, x_hi = tx * TILE + TILE > g - 1 ? g - 1 : tx * TILE + TILE;
                for (int y = y_lo; y <= y_hi; ++y)
                    for (int x = x_lo; x <= x_hi; ++x) m = h[(int64_t)y * g + x] > m ? h[(int64_t)y * g + x] : m;
                out[ty * n + tx] = m;
            }
    }
}

static inline float ray_bound(const Job *j, int64_t b, float ix, float iy) {
    /* Upper bound of the height at texel position (ix, iy), which may be off by < 0.5 texel. */
    const float g = (float)j->grid;
    if (ix < -1.5f || iy < -1.5f || ix > g + 0.5f || iy > g + 0.5f || ix != ix || iy != iy) return 0.0f;
    int cx = floor_int(ix) + 1, cy = floor_int(iy) + 1;
    cx = cx < 0 ? 0 : cx, cy = cy < 0 ? 0 : cy;
    int tx = cx / TILE, ty = cy / TILE;
    tx = tx < j->tiles ? tx : j->tiles - 1, ty = ty < j->tiles ? ty : j->tiles - 1;
    return j->bound[(b * j->tiles + ty) * j->tiles + tx];
}

static inline float tile_exit(const Job *j, float ix, float iy, float step_x, float step_y, float k) {
    /* The sample at k lies at texel position (ix, iy), moving (step_x, step_y) per unit of k. Up to
     * the k returned the ray stays (exactly, with half a texel to spare for rounding) where the bound
     * of this sample's tile holds, so every sample in between can be judged by that one bound.
     * -1 where the tile is at the grid's edge (no run: the samples are judged one by one). */
    const float top = (float)(j->grid - 1);
    if (!(ix >= 0.0f && iy >= 0.0f && ix <= top && iy <= top)) return -1.0f;
    /* ray_bound's tile T holds positions [TILE T - 1, TILE T + TILE - 1); its bound holds on
     * [TILE T - 2, TILE T + TILE) */
    const float tx = (float)((floor_int(ix) + 1) / TILE * TILE), ty = (float)((floor_int(iy) + 1) / TILE * TILE);
    float end = INFINITY;
    if (step_x > 0.0f) end = fminf(end, k + ((tx + (float)TILE - 0.5f) - ix) / step_x);
    if (step_x < 0.0f) end = fminf(end, k + ((tx - 1.5f) - ix) / step_x);
    if (step_y > 0.0f) end = fminf(end, k + ((ty + (float)TILE - 0.5f) - iy) / step_y);
    if (step_y < 0.0f) end = fminf(end, k + ((ty - 1.5f) - iy) / step_y);
    return end;
}

static inline int last_sample_before(float k_end, int i, int last, int count, float step) {
    /* The highest sample index in [i, last] whose k (linspace_at) is <= k_end (i when none is). */
    if (!(k_end >= 0.0f)) return i;
    float guess = k_end * (float)(count - 1);
    int n = guess >= (float)last ? last : (int)guess;
    n = n < i ? i : n;
    while (n > i && linspace_at(n, count, step) > k_end) --n;
    while (n < last && linspace_at(n + 1, count, step) <= k_end) ++n;
    return n;
}

static int segment_meets_a_box(const Job *j, int64_t b, float ax, float ay, float bx, float by) {
    if (!j->boxes) return 1;
    float lox = ax < bx ? ax : bx, hix = ax < bx ? bx : ax, loy = ay < by ? ay : by, hiy = ay < by ? by : ay;
    const float *box = j->boxes + b * j->boxes_per_scene * 4;
    for (int m = 0; m < j->boxes_per_scene; ++m, box += 4)
        if (hix >= box[0] && lox <= box[1] && hiy >= box[2] && loy <= box[3]) return 1; /* NaN: no */
    return 0;
}

typedef struct {
    /* a marched ray's bracket of the hit, t_a above the surface (f_a > 0) and t_b below, and what
     * its refinement needs */
    float t_a, f_a, t_b, f_b, oz, dz, g0x, g0y, gdx, gdy;
    const float *h;
    float *t_out;
} Bracket;

#define REFINE_BLOCK 32 /* rays refined side by side: their lookups overlap instead of waiting in turn */

static int march_ray(const Job *j, int64_t b, int64_t n, Bracket *out) {
    /* The uniform marching of one camera ray; 0 when the ray is done (it misses every box: t is the
     * plane's), 1 with the bracket in `out` to refine. */
    const float *o = j->origin + b * 3, *d = j->dirs + (b * j->rays + n) * 3;
    const float oz = o[2], dz = d[2], hmax = j->hmax[b];
    const float t_top = (hmax - oz) / dz, t_plane = -oz / dz;
    float *t_out = j->t_out + b * j->rays + n;
    if (!segment_meets_a_box(j, b, o[0] + t_top * d[0], o[1] + t_top * d[1], o[0] + t_plane * d[0], o[1] + t_plane * d[1])) {
        *t_out = t_plane;
        return 0;
    }
    const float *h = j->padded + b * (int64_t)(j->grid + 2) * (j->grid + 2);
    const float scale = j->scale[b], sx = j->shift[2 * b], sy = j->shift[2 * b + 1];
    const float g0x = sx + o[0] * scale, g0y = sy + o[1] * scale;
    const float gdx = d[0] * scale, gdy = d[1] * scale;
    const float startx = g0x + t_top * gdx, starty = g0y + t_top * gdy;
    const float span = t_plane - t_top, deltax = span * gdx, deltay = span * gdy;
    const int steps = j->steps;
    float f_prev = 0.0f, k_prev = 0.0f, f_a = 0.0f, f_b = 0.0f, k_a = 0.0f, k_b = 0.0f;
    int known = 0; /* whether f_prev holds the previous sample's value (skipped samples do not) */
    const float half = 0.5f * (float)(j->grid - 1); /* texel position = (grid coordinate + 1) * half */
    const float tex_x = (startx + 1.0f) * half, tex_y = (starty + 1.0f) * half, step_x = deltax * half, step_y = deltay * half;
    const float step = 1.0f / (float)steps;
    for (int i = 0; i <= steps; ++i) {
        float k = linspace_at(i, steps + 1, step);
        float z = hmax * (1.0f - k);
        if (i < steps) {
            const float ix = tex_x + step_x * k, iy = tex_y + step_y * k, bound = ray_bound(j, b, ix, iy);
            if (z > bound) { /* f = z - height > 0 for sure: no lookup, here and on along this tile while z > bound */
                int last = last_sample_before(fminf(tile_exit(j, ix, iy, step_x, step_y, k), 1.0f - bound / hmax), i,
                                              steps - 1, steps + 1, step);
                while (last > i && !(hmax * (1.0f - linspace_at(last, steps + 1, step)) > bound)) --last;
                i = last;
                known = 0, k_prev = linspace_at(i, steps + 1, step);
                continue;
            }
        }
        float gx = startx + deltax * k, gy = starty + deltay * k;
        float f = z - height_at(h, j->grid, gx, gy);
        if (i == steps && f > 0.0f) f = 0.0f; /* the plane itself always stops the ray */
        if (f <= 0.0f && i >= 1) {
            if (!known) f_prev = hmax * (1.0f - k_prev) - height_at(h, j->grid, startx + deltax * k_prev, starty + deltay * k_prev);
            k_a = k_prev, f_a = f_prev, k_b = k, f_b = f;
            break;
        }
        if (f <= 0.0f && i == 0) { /* entering below the surface: torch clamps the bracket to samples 0, 1 */
            float k1 = linspace_at(1, steps + 1, step);
            float f1 = hmax * (1.0f - k1) - height_at(h, j->grid, startx + deltax * k1, starty + deltay * k1);
            if (steps == 1 && f1 > 0.0f) f1 = 0.0f;
            k_a = 0.0f, f_a = f, k_b = k1, f_b = f1;
            break;
        }
        f_prev = f, k_prev = k, known = 1;
    }
    *out = (Bracket){t_top + span * k_a, f_a, t_top + span * k_b, f_b, oz, dz, g0x, g0y, gdx, gdy, h, t_out};
    return 1;
}

static void refine_brackets(const Job *j, Bracket *rays, int count) {
    /* Regula falsi on `count` brackets, one iteration of all of them at a time (each ray's arithmetic
     * is the same as refining it alone). */
    for (int r = 0; r < j->refine; ++r)
        for (int q = 0; q < count; ++q) {
            Bracket *x = rays + q;
            float denom = x->f_a - x->f_b;
            float t_m = x->t_a + (x->t_b - x->t_a) * (x->f_a / (denom > 1e-12f ? denom : 1e-12f));
            float f_m = x->oz + t_m * x->dz - height_at(x->h, j->grid, x->g0x + t_m * x->gdx, x->g0y + t_m * x->gdy);
            if (f_m > 0.0f) x->t_a = t_m, x->f_a = f_m;
            else x->t_b = t_m, x->f_b = f_m;
        }
    for (int q = 0; q < count; ++q) {
        const Bracket *x = rays + q;
        float denom = x->f_a - x->f_b;
        *x->t_out = x->t_a + (x->t_b - x->t_a) * (x->f_a / (denom > 1e-12f ? denom : 1e-12f));
    }
}

static void shadow_ray(const Job *j, int64_t b, int64_t n) {
    const float *p = j->points + (b * j->rays + n) * 3, *light = j->light + b * 3;
    const float lx = light[0] - p[0], ly = light[1] - p[1], lz = light[2] - p[2];
    float s_top = ((j->hmax[b] + 1e-3f) - p[2]) / (lz > 1e-9f ? lz : 1e-9f);
    s_top = s_top > 0.0f ? s_top : 0.0f;
    uint8_t *out = j->shadow_out + b * j->rays + n;
    *out = 0;
    if (!(s_top > 0.0f) || !segment_meets_a_box(j, b, p[0], p[1], p[0] + s_top * lx, p[1] + s_top * ly)) return;
    const float *h = j->padded + b * (int64_t)(j->grid + 2) * (j->grid + 2);
    const float scale = j->scale[b], sx = j->shift[2 * b], sy = j->shift[2 * b + 1], texel = j->texel[b];
    float lxy = sqrtf(lx * lx + ly * ly);
    lxy = lxy > 1e-9f ? lxy : 1e-9f;
    float s_start = 1.5f * texel / lxy;
    s_start = s_start < s_top ? s_start : s_top;
    const float gpx = sx + p[0] * scale, gpy = sy + p[1] * scale, glx = lx * scale, gly = ly * scale;
    const float startx = gpx + s_start * glx, starty = gpy + s_start * gly;
    const float span = s_top - s_start, deltax = span * glx, deltay = span * gly;
    const float z0 = p[2] + s_start * lz, dz = span * lz, bias = 0.25f * texel;
    const float half = 0.5f * (float)(j->grid - 1);
    const float tex_x = (startx + 1.0f) * half, tex_y = (starty + 1.0f) * half, step_x = deltax * half, step_y = deltay * half;
    const int steps = j->steps;
    const float step = steps > 1 ? 1.0f / (float)(steps - 1) : 0.0f;
    for (int i = 0; i < steps; ++i) {
        float k = linspace_at(i, steps, step);
        float z = z0 + dz * k + bias;
        const float ix = tex_x + step_x * k, iy = tex_y + step_y * k, bound = ray_bound(j, b, ix, iy);
        if (z >= bound) { /* not under the surface; z only rises, so neither is the rest of this tile */
            if (dz > 0.0f) i = last_sample_before(tile_exit(j, ix, iy, step_x, step_y, k), i, steps - 1, steps, step);
            continue;
        }
        float gx = startx + deltax * k, gy = starty + deltay * k;
        if (z < height_at(h, j->grid, gx, gy)) {
            *out = 1;
            return;
        }
    }
}

static void trace_range(const void *job, int64_t start, int64_t stop) {
    const Job *j = (const Job *)job;
    Bracket block[REFINE_BLOCK];
    int count = 0;
    for (int64_t g = start; g < stop; ++g) {
        count += march_ray(j, g / j->rays, g % j->rays, block + count);
        if (count == REFINE_BLOCK) refine_brackets(j, block, count), count = 0;
    }
    refine_brackets(j, block, count);
}

static void shadow_range(const void *job, int64_t start, int64_t stop) {
    const Job *j = (const Job *)job;
    for (int64_t g = start; g < stop; ++g) shadow_ray(j, g / j->rays, g % j->rays);
}

static void run(const Job *j, range_fn fn, int threads) {
    int64_t total = j->batch * j->rays;
    if (total < (int64_t)threads * 4096) threads = 1; /* a thread costs more than a few thousand rays */
    parallel_for(fn, j, total, threads, 1);
}

static int alloc_scratch(Job *j) {
    /* the tile bounds and the zero-bordered heights of every scene (the caller frees both) */
    const size_t scenes = (size_t)(j->batch > 0 ? j->batch : 1), w = (size_t)j->grid + 2;
    j->bound = PyMem_Malloc(sizeof(float) * scenes * (size_t)j->tiles * (size_t)j->tiles);
    j->padded = PyMem_Malloc(sizeof(float) * scenes * w * w);
    if (j->bound && j->padded) return 1;
    PyMem_Free(j->bound), PyMem_Free(j->padded);
    j->bound = NULL, j->padded = NULL;
    return 0;
}

static int parse_common(PyObject *args, Job *j, Py_ssize_t *a, Py_ssize_t *b, Py_ssize_t *c, Py_ssize_t *out, int *threads) {
    Py_ssize_t height, scale, shift, hmax, boxes, batch, rays, stride;
    if (!PyArg_ParseTuple(args, "nnnnnnnnnnnniiiii", &height, &stride, &scale, &shift, &hmax, &boxes, a, b, c, out, &batch,
                          &rays, &j->grid, &j->boxes_per_scene, &j->steps, &j->refine, threads))
        return 0;
    if (batch < 0 || rays < 0 || j->grid < 2 || j->steps < 1 || j->refine < 0 || !height || !scale || !shift || !hmax || !*out) {
        PyErr_SetString(PyExc_ValueError, "_heightfield_kernel: bad sizes or null buffers");
        return 0;
    }
    j->height = as_pointer(height), j->height_stride = stride, j->scale = as_pointer(scale), j->shift = as_pointer(shift);
    j->hmax = as_pointer(hmax), j->boxes = boxes ? as_pointer(boxes) : NULL;
    j->batch = batch, j->rays = rays;
    return 1;
}

static PyObject *trace(PyObject *self, PyObject *args) {
    (void)self;
    Job j;
    memset(&j, 0, sizeof j);
    Py_ssize_t origin, dirs, unused, out;
    int threads;
    if (!parse_common(args, &j, &origin, &dirs, &unused, &out, &threads)) return NULL;
    j.origin = as_pointer(origin), j.dirs = as_pointer(dirs), j.t_out = as_pointer(out);
    j.tiles = j.grid / TILE + 1; /* shifted cells 0..G */
    if (!alloc_scratch(&j)) return PyErr_NoMemory();
    Py_BEGIN_ALLOW_THREADS
    build_bounds(&j);
    build_padded(&j);
    run(&j, trace_range, threads);
    Py_END_ALLOW_THREADS
    PyMem_Free(j.bound);
    PyMem_Free(j.padded);
    Py_RETURN_NONE;
}

static PyObject *shadow(PyObject *self, PyObject *args) {
    (void)self;
    Job j;
    memset(&j, 0, sizeof j);
    Py_ssize_t points, light, texel, out;
    int threads;
    if (!parse_common(args, &j, &points, &light, &texel, &out, &threads)) return NULL;
    j.points = as_pointer(points), j.light = as_pointer(light), j.texel = as_pointer(texel), j.shadow_out = as_pointer(out);
    j.tiles = j.grid / TILE + 1; /* shifted cells 0..G */
    if (!alloc_scratch(&j)) return PyErr_NoMemory();
    Py_BEGIN_ALLOW_THREADS
    build_bounds(&j);
    build_padded(&j);
    run(&j, shadow_range, threads);
    Py_END_ALLOW_THREADS
    PyMem_Free(j.bound);
    PyMem_Free(j.padded);
    Py_RETURN_NONE;
}

/* ----------------------------------------------------------------------------- small passes */

static PyObject *rotate(PyObject *self, PyObject *args) {
    /* out[b, n] = M[b] @ v[n] (or v[b, n] with a per-item stride), written out per component in the
     * order of render._mat_vec: (v0 M[i][0] + v1 M[i][1]) + v2 M[i][2]. */
    (void)self;
    Py_ssize_t out, vectors, matrices, batch, count, vector_stride;
    if (!PyArg_ParseTuple(args, "nnnnnn", &out, &vectors, &matrices, &batch, &count, &vector_stride)) return NULL;
    if (batch < 0 || count < 0 || !out || !vectors || !matrices) {
        PyErr_SetString(PyExc_ValueError, "_heightfield_kernel.rotate: bad sizes or null buffers");
        return NULL;
    }
    float *o = as_pointer(out);
    const float *v = as_pointer(vectors), *M = as_pointer(matrices);
    Py_BEGIN_ALLOW_THREADS
    for (Py_ssize_t b = 0; b < batch; ++b) {
        const float *m = M + 9 * b, *vb = v + b * vector_stride;
        float *ob = o + 3 * b * count;
        for (Py_ssize_t n = 0; n < count; ++n)
            for (int i = 0; i < 3; ++i)
                ob[3 * n + i] = (vb[3 * n] * m[3 * i] + vb[3 * n + 1] * m[3 * i + 1]) + vb[3 * n + 2] * m[3 * i + 2];
    }
    Py_END_ALLOW_THREADS
    Py_RETURN_NONE;
}

static PyObject *id_extents(PyObject *self, PyObject *args) {
    /* Per item and object k = 1..count: the lowest and highest row and column holding id k in a
     * (B, G, G) float id grid, as (B, count, 4) float rows r_lo r_hi c_lo c_hi (G, -G, G, -G: none). */
    (void)self;
    Py_ssize_t out, ids, batch, grid, count, stride;
    if (!PyArg_ParseTuple(args, "nnnnnn", &out, &ids, &batch, &grid, &count, &stride)) return NULL;
    if (batch < 0 || grid < 1 || count < 0 || !out || !ids) {
        PyErr_SetString(PyExc_ValueError, "_heightfield_kernel.id_extents: bad sizes or null buffers");
        return NULL;
    }
    float *o = as_pointer(out);
    const float *id = as_pointer(ids);
    Py_BEGIN_ALLOW_THREADS
    for (Py_ssize_t b = 0; b < batch; ++b) {
        float *ob = o + 4 * b * count;
        for (Py_ssize_t k = 0; k < count; ++k)
            ob[4 * k] = (float)grid, ob[4 * k + 1] = -(float)grid, ob[4 * k + 2] = (float)grid, ob[4 * k + 3] = -(float)grid;
        const float *g = id + b * stride;
        for (Py_ssize_t r = 0; r < grid; ++r)
            for (Py_ssize_t c = 0; c < grid; ++c) {
                float v = g[r * grid + c];
                if (!(v >= 1.0f) || v > (float)count || v != (float)(int64_t)v) continue; /* plane, or not an id */
                float *e = ob + 4 * ((int64_t)v - 1);
                e[0] = (float)r < e[0] ? (float)r : e[0], e[1] = (float)r > e[1] ? (float)r : e[1];
                e[2] = (float)c < e[2] ? (float)c : e[2], e[3] = (float)c > e[3] ? (float)c : e[3];
            }
    }
    Py_END_ALLOW_THREADS
    Py_RETURN_NONE;
}

/* ----------------------------------------------------------------------------- surface */

typedef struct {
    const float *t, *origin, *dirs;   /* (B, N), (B, 3), (B, N, 3): hits at origin + t dirs, plane coordinates */
    const float *slopes, *ids;        /* (B, 2, G, G) slope channels, (B, G, G) object ids; item strides below */
    int64_t slopes_stride, ids_stride;
    int grid;
    const float *scale, *shift;       /* the grid frame */
    const float *basis, *plane_origin; /* (B, 3, 3) plane axes (columns e1 e2 n) and (B, 3) origin, camera frame */
    float foreground_height;
    float *hit, *points, *normals;    /* (B, N, 3) each */
    int64_t *ids_out;                 /* (B, N) */
    int64_t batch, rays;
} SurfaceJob;

static void surface_point(const SurfaceJob *j, int64_t b, int64_t n) {
    const int64_t at = b * j->rays + n;
    const float *o = j->origin + 3 * b, *d = j->dirs + 3 * at, t = j->t[at];
    float *hit = j->hit + 3 * at;
    hit[0] = o[0] + t * d[0], hit[1] = o[1] + t * d[1], hit[2] = o[2] + t * d[2];
    const int g = j->grid;
    const float ix = border_index(hit[0] * j->scale[b] + j->shift[2 * b], g);
    const float iy = border_index(hit[1] * j->scale[b] + j->shift[2 * b + 1], g);
    float sx = 0.0f, sy = 0.0f, id = 0.0f;
    if (ix == ix && iy == iy) {
        float v[2]; /* bilinear slopes (heightfield.sample_maps, border padding) */
        border_bilinear(j->slopes + b * j->slopes_stride, g, ix, iy, 2, v);
        sx = v[0], sy = v[1];
        /* nearest object id (mode="nearest" rounds half to even, like nearbyint) */
        const int64_t nx = (int64_t)rintf(ix), ny = (int64_t)rintf(iy);
        id = j->ids[b * j->ids_stride + ny * g + nx];
    }
    j->ids_out[at] = hit[2] > j->foreground_height ? (int64_t)rintf(id) : 0;
    /* normal of the height field (-sx, -sy, 1) normalised, then both rotated into the camera frame */
    float nx = -sx, ny = -sy, nz = 1.0f;
    float len = sqrtf(nx * nx + ny * ny + nz * nz);
    len = len > 1e-12f ? len : 1e-12f;
    nx /= len, ny /= len, nz /= len;
    const float *M = j->basis + 9 * b, *po = j->plane_origin + 3 * b;
    float *p = j->points + 3 * at, *nr = j->normals + 3 * at;
    for (int i = 0; i < 3; ++i) {
        p[i] = po[i] + ((hit[0] * M[3 * i] + hit[1] * M[3 * i + 1]) + hit[2] * M[3 * i + 2]);
        nr[i] = (nx * M[3 * i] + ny * M[3 * i + 1]) + nz * M[3 * i + 2];
    }
}

static void surface_range(const void *job, int64_t start, int64_t stop) {
    const SurfaceJob *j = (const SurfaceJob *)job;
    for (int64_t b = start / j->rays, n = start % j->rays, g = start; g < stop; ++g) {
        surface_point(j, b, n);
        if (++n == j->rays) n = 0, ++b;
    }
}

static PyObject *surface(PyObject *self, PyObject *args) {
    (void)self;
    SurfaceJob j;
    memset(&j, 0, sizeof j);
    Py_ssize_t t, origin, dirs, slopes, ids, scale, shift, basis, plane_origin, hit, points, normals, ids_out;
    int threads;
    if (!PyArg_ParseTuple(args, "nnnnnnnnnnnnnnnnnifi", &t, &origin, &dirs, &slopes, &j.slopes_stride, &ids, &j.ids_stride,
                          &scale, &shift, &basis, &plane_origin, &hit, &points, &normals, &ids_out, &j.batch, &j.rays,
                          &j.grid, &j.foreground_height, &threads))
        return NULL;
    if (j.batch < 0 || j.rays < 0 || j.grid < 2 || !t || !origin || !dirs || !slopes || !ids || !scale || !shift || !basis ||
        !plane_origin || !hit || !points || !normals || !ids_out) {
        PyErr_SetString(PyExc_ValueError, "_heightfield_kernel.surface: bad sizes or null buffers");
        return NULL;
    }
    j.t = as_pointer(t), j.origin = as_pointer(origin), j.dirs = as_pointer(dirs), j.slopes = as_pointer(slopes);
    j.ids = as_pointer(ids), j.scale = as_pointer(scale), j.shift = as_pointer(shift), j.basis = as_pointer(basis);
    j.plane_origin = as_pointer(plane_origin), j.hit = as_pointer(hit), j.points = as_pointer(points);
    j.normals = as_pointer(normals), j.ids_out = as_pointer(ids_out);
    int64_t total = j.batch * j.rays;
    if (total < (int64_t)threads * 8192) threads = 1;
    Py_BEGIN_ALLOW_THREADS
    parallel_for(surface_range, &j, total, threads, 1);
    Py_END_ALLOW_THREADS
    Py_RETURN_NONE;
}

static PyMethodDef methods[] = {
    {"trace", trace, METH_VARARGS, "Camera-ray hits of height fields; see src/simulate/heightfield.py."},
    {"shadow", shadow, METH_VARARGS, "Projector shadows of height fields; see src/simulate/heightfield.py."},
    {"rotate", rotate, METH_VARARGS, "Vectors rotated by per-item 3x3 matrices; see src/simulate/heightfield.py."},
    {"id_extents", id_extents, METH_VARARGS, "Row and column extents of each object id; see src/simulate/heightfield.py."},
    {"surface", surface, METH_VARARGS, "Hit points, normals and object ids of height fields; see src/simulate/heightfield.py."},
    {NULL, NULL, 0, NULL},
};

static struct PyModuleDef module = {PyModuleDef_HEAD_INIT, "_heightfield_kernel", NULL, -1, methods, NULL, NULL, NULL, NULL};

PyMODINIT_FUNC PyInit__heightfield_kernel(void) { return PyModule_Create(&module); }
