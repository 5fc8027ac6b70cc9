/* Shading of the digital twin on the CPU: materials, GGX lobe and projector coordinate, one pixel at a time.
 *
 * The same model as render.TwinRenderer.shade and reflectance.lobe_terms (the torch
 * reference and the GPU path), in one pass over the pixels instead of some fifty
 * full-size torch ops:
 *
 *   materials   bilinear lookup of the six material channels at the hit's plane
 *               point (grid_sample, align_corners=True, border padding); objects
 *               take the texels, the background plane its own values
 *   lobe        Lambert + GGX D, Schlick F, separable Smith G (k = alpha / 2)
 *   projector   X' = R X + T, OpenCV distortion, pixels (float64, as geometry.project)
 *   lit         not shadowed, facing the projector, inside its image
 *
 * Float32 like the torch path, but not its operation order everywhere (torch's pow
 * is a library call), so maps agree to float rounding, not bit for bit (tests).
 * No FMA contraction (-ffp-contract=off): the baseline and AVX2 builds agree.
 */
#define PY_SSIZE_T_CLEAN
#include <Python.h>

#include <math.h>
#include <stdint.h>
#include <string.h>

#include "../structured_light/_parallel.h"
#include "_border_sampling.h"

#define MATERIALS 6 /* albedo, specular, roughness, f0, coating, background (scenes.CHANNELS[3:]) */
#define PI_F 3.14159265358979f

typedef struct {
    const float *points, *normals, *plane_xy; /* (B, N, 3), (B, N, 3), (B, N, 2) camera frame / plane */
    const int64_t *ids;                       /* (B, N) 0 plane, k object k */
    const uint8_t *shadowed;                  /* (B, N) bool */
    const float *maps;                        /* (B, 6, G, G) material channels, item stride maps_stride */
    int64_t maps_stride;
    int grid;
    const float *scale, *shift;                  /* (B,), (B, 2): grid coordinate = plane * scale + shift */
    const float *bg_specular, *bg_roughness, *ambient; /* (B,) */
    float light[3], working_distance;
    double fx, fy, skew, cx, cy, k1, k2, p1, p2, k3;
    double R[9], T[3];
    float width, height; /* projector image size */
    float *shiny, *shiny_ambient, *diffuse, *diffuse_ambient, *projector_x; /* (B, N) */
    int64_t batch, pixels;
} Job;

static inline __attribute__((always_inline)) void materials_at(const Job *j, int64_t b, float px, float py, float out[MATERIALS]) {
    /* grid_sample(maps, mode="bilinear", padding_mode="border", align_corners=True); NaN: zeros. */
    const int g = j->grid;
    const float ix = border_index(px * j->scale[b] + j->shift[2 * b], g);
    const float iy = border_index(py * j->scale[b] + j->shift[2 * b + 1], g);
    if (ix != ix || iy != iy) {
        for (int c = 0; c < MATERIALS; ++c) out[c] = 0.0f;
        return;
    }
    border_bilinear(j->maps + b * j->maps_stride, g, ix, iy, MATERIALS, out);
}

#define BLOCK 256 /* pixels per pass: every stage below is a plain loop over a block, so GCC vectorises it */

CLONES static void shade_block(const Job *j, int64_t b, int64_t first, int n) {
    const int64_t at = b * j->pixels + first;
    const float *X = j->points + 3 * at, *nrm = j->normals + 3 * at, *xy = j->plane_xy + 2 * at;
    const int64_t *ids = j->ids + at;
    const uint8_t *shadowed = j->shadowed + at;
    /* per pixel: albedo, specular, roughness, f0, coating, coated specular (objects: texels; plane: its own) */
    float albedo[BLOCK], specular[BLOCK], roughness[BLOCK], f0[BLOCK], coating[BLOCK], coated_specular[BLOCK];
    float unshadowed[BLOCK], lobe[BLOCK], weight[BLOCK], u[BLOCK], v[BLOCK];
    const float bg_spec = j->bg_specular[b], bg_rough = j->bg_roughness[b], ambient = j->ambient[b];
    for (int i = 0; i < n; ++i) { /* the gather: scalar */
        float m[MATERIALS];
        materials_at(j, b, xy[2 * i], xy[2 * i + 1], m);
        const int object = ids[i] > 0;
        albedo[i] = object ? m[0] : m[5], specular[i] = object ? m[1] : bg_spec;
        roughness[i] = object ? m[2] : bg_rough, f0[i] = object ? m[3] : 0.04f;
        coating[i] = object ? m[4] : m[5], coated_specular[i] = object ? 0.0f : bg_spec;
        unshadowed[i] = shadowed[i] ? 0.0f : 1.0f;
    }
    const float Lx = j->light[0], Ly = j->light[1], Lz = j->light[2], wd = j->working_distance;
    for (int i = 0; i < n; ++i) { /* reflectance.lobe_terms and the falloff */
        const float x = X[3 * i], y = X[3 * i + 1], z = X[3 * i + 2];
        const float nx = nrm[3 * i], ny = nrm[3 * i + 1], nz = nrm[3 * i + 2];
        float lx = Lx - x, ly = Ly - y, lz = Lz - z;
        const float dist = sqrtf(lx * lx + ly * ly + lz * lz);
        lx /= dist, ly /= dist, lz /= dist;
        float vlen = sqrtf(x * x + y * y + z * z);
        vlen = vlen > 1e-12f ? vlen : 1e-12f;
        const float vx = -x / vlen, vy = -y / vlen, vz = -z / vlen;
        const float ratio = wd / dist;
        float cos_l = nx * lx + ny * ly + nz * lz;
        cos_l = cos_l > 0.0f ? cos_l : 0.0f;
        float cos_v = nx * vx + ny * vy + nz * vz;
        cos_v = cos_v > 1e-4f ? cos_v : 1e-4f;
        float hx = lx + vx, hy = ly + vy, hz = lz + vz;
        float hlen = sqrtf(hx * hx + hy * hy + hz * hz);
        hlen = hlen > 1e-9f ? hlen : 1e-9f;
        hx /= hlen, hy /= hlen, hz /= hlen;
        float cos_h = nx * hx + ny * hy + nz * hz;
        cos_h = cos_h > 0.0f ? cos_h : 0.0f;
        float cos_d = vx * hx + vy * hy + vz * hz;
        cos_d = cos_d > 0.0f ? cos_d : 0.0f;
        float alpha = roughness[i] * roughness[i];
        alpha = alpha > 1e-4f ? alpha : 1e-4f;
        const float k = alpha / 2.0f;
        const float visibility = 1.0f / ((cos_l * (1.0f - k) + k) * (cos_v * (1.0f - k) + k));
        const float a2 = alpha * alpha, denom = cos_h * cos_h * (a2 - 1.0f) + 1.0f;
        const float D = a2 / (PI_F * denom * denom);
        float grazing = 1.0f - cos_d;
        grazing = grazing < 0.0f ? 0.0f : (grazing > 1.0f ? 1.0f : grazing);
        const float g2 = grazing * grazing;
        const float F = f0[i] + (1.0f - f0[i]) * (g2 * g2 * grazing);
        lobe[i] = D * F * visibility * (PI_F / 4.0f);
        weight[i] = cos_l > 0.0f ? cos_l * (ratio * ratio) * unshadowed[i] : 0.0f;
    }
    /* geometry.project(projector, X, R, T) in float64; NaN at or behind the centre. The tangential
     * terms are added even when p1 = p2 = 0 (they add exact zeros), which keeps the loop branch-free. */
    const double r0 = j->R[0], r1 = j->R[1], r2_ = j->R[2], r3 = j->R[3], r4 = j->R[4], r5 = j->R[5];
    const double r6 = j->R[6], r7 = j->R[7], r8 = j->R[8], t0 = j->T[0], t1 = j->T[1], t2 = j->T[2];
    const double k1 = j->k1, k2 = j->k2, k3 = j->k3, p1 = j->p1, p2 = j->p2;
    const double fx = j->fx, fy = j->fy, cx = j->cx, cy = j->cy, skew = j->skew;
    for (int i = 0; i < n; ++i) {
        const double x = X[3 * i], y = X[3 * i + 1], z = X[3 * i + 2];
        const double pz = x * r6 + y * r7 + z * r8 + t2;
        const double px = x * r0 + y * r1 + z * r2_ + t0;
        const double py = x * r3 + y * r4 + z * r5 + t1;
        const int ahead = pz > 0.0;
        const double zz = ahead ? pz : 1.0;
        const double xn = px / zz, yn = py / zz;
        const double r2 = xn * xn + yn * yn;
        const double radial = ((r2 * k3 + k2) * r2 + k1) * r2 + 1.0;
        const double xy2 = xn * yn * 2.0;
        const double xd = xn * radial + p1 * xy2 + p2 * (r2 + 2.0 * xn * xn);
        const double yd = yn * radial + p1 * (r2 + 2.0 * yn * yn) + p2 * xy2;
        u[i] = ahead ? (float)(xd * fx + cx + skew * yd) : NAN;
        v[i] = ahead ? (float)(yd * fy + cy) : NAN;
    }
    float *shiny = j->shiny + at, *shiny_ambient = j->shiny_ambient + at, *diffuse = j->diffuse + at;
    float *diffuse_ambient = j->diffuse_ambient + at, *projector_x = j->projector_x + at;
    const float u_hi = j->width - 0.5f, v_hi = j->height - 0.5f;
    for (int i = 0; i < n; ++i) {
        /* lit: not shadowed, facing the projector (weight > 0) and inside its image; NaN fails every test */
        const int lit = weight[i] > 0.0f && u[i] >= -0.5f && u[i] <= u_hi && v[i] >= -0.5f && v[i] <= v_hi;
        const float w = lit ? weight[i] : 0.0f;
        shiny[i] = (albedo[i] + specular[i] * lobe[i]) * w;
        shiny_ambient[i] = ambient * (albedo[i] + 0.5f * specular[i] * f0[i]);
        diffuse[i] = (coating[i] + coated_specular[i] * lobe[i]) * w;
        diffuse_ambient[i] = ambient * (coating[i] + 0.5f * coated_specular[i] * 0.04f);
        projector_x[i] = lit ? u[i] : NAN;
    }
}

static void shade_range(const void *job, int64_t start, int64_t stop) {
    const Job *j = (const Job *)job; /* a range of (item, block) pairs */
    const int64_t blocks = (j->pixels + BLOCK - 1) / BLOCK;
    for (int64_t g = start; g < stop; ++g) {
        const int64_t b = g / blocks, first = (g % blocks) * BLOCK;
        const int64_t left = j->pixels - first;
        shade_block(j, b, first, left < BLOCK ? (int)left : BLOCK);
    }
}

static int read_doubles(PyObject *seq, double *out, Py_ssize_t count, const char *what) {
    if (!PyTuple_Check(seq) || PyTuple_GET_SIZE(seq) != count) {
        PyErr_Format(PyExc_ValueError, "_shading_kernel.shade: %s must be a tuple of %zd floats", what, count);
        return 0;
    }
    for (Py_ssize_t i = 0; i < count; ++i) {
        out[i] = PyFloat_AsDouble(PyTuple_GET_ITEM(seq, i));
        if (PyErr_Occurred()) return 0;
    }
    return 1;
}

static PyObject *shade(PyObject *self, PyObject *args) {
    (void)self;
    Job j;
    memset(&j, 0, sizeof j);
    Py_ssize_t points, normals, plane_xy, ids, shadowed, maps, scale, shift, bg_spec, bg_rough, ambient;
    Py_ssize_t shiny, shiny_ambient, diffuse, diffuse_ambient, projector_x, maps_stride, batch, pixels;
    PyObject *light, *lens, *R, *T;
    int threads;
    if (!PyArg_ParseTuple(args, "nnnnnnnnnnnnnnnnnnniOfOOOffi", &points, &normals, &plane_xy, &ids, &shadowed, &maps,
                          &maps_stride, &scale, &shift, &bg_spec, &bg_rough, &ambient, &shiny, &shiny_ambient, &diffuse,
                          &diffuse_ambient, &projector_x, &batch, &pixels, &j.grid, &light, &j.working_distance, &lens, &R,
                          &T, &j.width, &j.height, &threads))
        return NULL;
    if (batch < 0 || pixels < 0 || j.grid < 2 || !points || !normals || !plane_xy || !ids || !shadowed || !maps ||
        !scale || !shift || !bg_spec || !bg_rough || !ambient || !shiny || !shiny_ambient || !diffuse ||
        !diffuse_ambient || !projector_x) {
        PyErr_SetString(PyExc_ValueError, "_shading_kernel.shade: bad sizes or null buffers");
        return NULL;
    }
    double light_d[3], lens_d[10];
    if (!read_doubles(light, light_d, 3, "light") || !read_doubles(lens, lens_d, 10, "lens (fx fy skew cx cy k1 k2 p1 p2 k3)") ||
        !read_doubles(R, j.R, 9, "R") || !read_doubles(T, j.T, 3, "T"))
        return NULL;
    for (int i = 0; i < 3; ++i) j.light[i] = (float)light_d[i];
    j.fx = lens_d[0], j.fy = lens_d[1], j.skew = lens_d[2], j.cx = lens_d[3], j.cy = lens_d[4];
    j.k1 = lens_d[5], j.k2 = lens_d[6], j.p1 = lens_d[7], j.p2 = lens_d[8], j.k3 = lens_d[9];
    j.points = as_pointer(points), j.normals = as_pointer(normals), j.plane_xy = as_pointer(plane_xy);
    j.ids = as_pointer(ids), j.shadowed = as_pointer(shadowed), j.maps = as_pointer(maps), j.maps_stride = maps_stride;
    j.scale = as_pointer(scale), j.shift = as_pointer(shift);
    j.bg_specular = as_pointer(bg_spec), j.bg_roughness = as_pointer(bg_rough), j.ambient = as_pointer(ambient);
    j.shiny = as_pointer(shiny), j.shiny_ambient = as_pointer(shiny_ambient), j.diffuse = as_pointer(diffuse);
    j.diffuse_ambient = as_pointer(diffuse_ambient), j.projector_x = as_pointer(projector_x);
    j.batch = batch, j.pixels = pixels;
    if ((int64_t)batch * pixels < (int64_t)threads * 8192) threads = 1; /* a thread costs more than a few thousand pixels */
    Py_BEGIN_ALLOW_THREADS
    parallel_for(shade_range, &j, (int64_t)batch * ((pixels + BLOCK - 1) / BLOCK), threads, 1);
    Py_END_ALLOW_THREADS
    Py_RETURN_NONE;
}

static PyMethodDef methods[] = {
    {"shade", shade, METH_VARARGS, "Per-pixel radiance terms of both twins; see src/simulate/render.py (shade)."},
    {NULL, NULL, 0, NULL},
};

static struct PyModuleDef module = {PyModuleDef_HEAD_INIT, "_shading_kernel", NULL, -1, methods, NULL, NULL, NULL, NULL};

PyMODINIT_FUNC PyInit__shading_kernel(void) { return PyModule_Create(&module); }
