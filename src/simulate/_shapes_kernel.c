/* The procedural object families of shapes.py as one pass per object window on the CPU.
 *
 * shapes.py builds each height field from some fifty to a few hundred whole-window torch
 * ops (every hole, tooth disc, lobe and bump is a pass over the window); here every texel
 * is evaluated once, all features at once. The model is the same expression by
 * expression, in float32 like the torch code, with the scalar parameters combined in
 * double where Python combines them; transcendental functions are libm's (torch's are
 * its own vectorised ones), so heights agree with the torch reference to float rounding,
 * and a texel on a feature's exact edge may fall on the other side (tests).
 *
 * The parameters arrive as one flat double array per object; shapes.py's ``_pack``
 * writes the layout each family function below reads. An object has at most
 * MAX_FEATURES tooth discs, holes or bolt holes and MAX_LOBES lobes (``_pack`` sends
 * larger ones to the torch code; the families draw at most 9 and 3).
 */
#define PY_SSIZE_T_CLEAN
#include <Python.h>

#include <math.h>
#include <stdint.h>
#include <stdlib.h>
#include <string.h>

/* A buffer address passed from Python as an int (tensor.data_ptr()). */
static inline void *as_pointer(intptr_t address) { return (void *)address; }

enum { BLADE = 0, CASSETTE = 1, SPUR = 2, SHAFT = 3, DISC = 4, BLOCK = 5, FREEFORM = 6 };
#define MAX_FEATURES 64 /* shapes._MAX_FEATURES */
#define MAX_LOBES 16    /* shapes._MAX_LOBES */

static inline float clampf(float v, float lo, float hi) { return v < lo ? lo : (v > hi ? hi : v); }
static inline float maxf(float a, float b) { return a > b ? a : b; } /* torch.maximum without NaN */
static inline float minf(float a, float b) { return a < b ? a : b; }

static inline float smoothstep(double e0, double e1, float x) {
    /* shapes._smoothstep; the edges are Python floats, their difference taken in double as there */
    float t = clampf((x - (float)e0) / (float)(e1 - e0), 0.0f, 1.0f);
    return t * t * (3.0f - 2.0f * t);
}

static inline float chamfer(float depth_inside, float width) {
    /* shapes._chamfer: 0 at the outline rising linearly to 1 at `width` inside */
    if (width <= 0.0f) return depth_inside > 0.0f ? 1.0f : 0.0f;
    return clampf(depth_inside / width, 0.0f, 1.0f);
}

static inline float rounded_box(float x, float y, float half_x, float half_y, double radius) {
    /* shapes._rounded_box: signed distance to a rounded rectangle (negative inside) */
    double r = radius < half_x ? radius : half_x;
    r = r < half_y ? r : half_y;
    const float rf = (float)r;
    float qx = fabsf(x) - half_x + rf, qy = fabsf(y) - half_y + rf;
    float ox = maxf(qx, 0.0f), oy = maxf(qy, 0.0f);
    float outside = sqrtf(ox * ox + oy * oy);
    return outside + minf(maxf(qx, qy), 0.0f) - rf;
}

static inline float tooth_profile(float turns, float teeth, float phase) {
    /* shapes._tooth_profile: 1 on a tooth, 0 in a gap; turns = phi / (2 pi) */
    float v = turns * teeth + phase + 10.0f;
    float f = v - truncf(v);
    float q = fabsf(f - 0.5f) * 2.0f;
    return 1.0f - smoothstep(0.35, 0.8, q);
}

/* ----------------------------------------------------------------------------- gear / cassette */

static void cassette(const double *p, const float *x, const float *y, int64_t n, float *h, float *field) {
    /* p: radius, depth, disc, pitch, bore, splines, discs, then per disc: teeth, phase; teeth[0] first */
    const double radius = p[0], depth = p[1], disc = p[2], pitch = p[3], bore = p[4], splines = p[5];
    const int discs = (int)p[6];
    const double *d = p + 7, teeth0 = d[0];
    float disc_radius[MAX_FEATURES];
    for (int k = 0; k < discs && k < MAX_FEATURES; ++k) disc_radius[k] = (float)(radius * d[2 * k] / teeth0);
    for (int64_t i = 0; i < n; ++i) {
        const float r = sqrtf(x[i] * x[i] + y[i] * y[i]);
        field[i] = r;
        h[i] = 0.0f;
        /* outline <= the disc's radius, so where r reaches it the disc is not there (inside <= 0) */
        if (!(discs > 0 && r < disc_radius[0])) continue;
        const float phi = atan2f(y[i], x[i]), turns = phi / 6.28318530717958647692f;
        float v = 0.0f;
        for (int k = 0; k < discs && k < MAX_FEATURES; ++k) {
            if (!(r < disc_radius[k])) continue;
            const double teeth = d[2 * k], phase = d[2 * k + 1];
            const float outline = disc_radius[k] - (float)depth * (1.0f - tooth_profile(turns, (float)teeth, (float)phase));
            const float inside = outline - r;
            if (inside > 0.0f) {
                const float top = (float)((k + 1) * pitch - (pitch - disc));
                const float bevel = 1.0f - 0.35f * (1.0f - chamfer(inside, (float)(0.5 * disc)));
                v = maxf(v, top * bevel);
            }
        }
        if (r < (float)(bore * 1.06)) { /* the splined bore: only near it is the angle's sign needed */
            const float s = sinf((float)splines * phi);
            const float sign = s > 0.0f ? 1.0f : (s < 0.0f ? -1.0f : 0.0f);
            if (r < (float)bore * (1.0f + 0.06f * sign)) v = 0.0f;
        }
        h[i] = v;
    }
}

static void spur(const double *p, const float *x, const float *y, int64_t n, float *h, float *field) {
    /* p: radius, depth, teeth, phase, thick, hub, hub_height, bore, keyway, web, holes, hole_phase, bevel */
    const double radius = p[0], depth = p[1], teeth = p[2], phase = p[3], thick = p[4], hub = p[5], hub_height = p[6];
    const double bore = p[7], web = p[10], hole_phase = p[11], bevel = p[12];
    const int keyway = p[8] != 0.0, hole_count = (int)p[9];
    const double web_lo = hub * 1.15, web_hi = (radius - depth) * 0.85;
    const int webbed = web < 1.0 && web_hi > web_lo;
    double rc = (web_lo + web_hi) / 2, rh = 0.0;
    float hole_x[MAX_FEATURES], hole_y[MAX_FEATURES];
    if (hole_count) {
        double a = (web_hi - web_lo) * 0.35, b = rc * M_PI / hole_count * 0.6;
        rh = a < b ? a : b;
    }
    for (int j = 0; j < hole_count && j < MAX_FEATURES; ++j) {
        const double a = hole_phase + 2 * M_PI * j / hole_count;
        hole_x[j] = (float)(rc * cos(a)), hole_y[j] = (float)(rc * sin(a));
    }
    for (int64_t i = 0; i < n; ++i) {
        const float xi = x[i], yi = y[i];
        const float r = sqrtf(xi * xi + yi * yi);
        field[i] = r;
        if (!(r < (float)radius)) { /* outside the tip circle: no tooth, web, hub or hole reaches here */
            h[i] = 0.0f;
            continue;
        }
        const float phi = atan2f(yi, xi);
        const float outline = (float)radius - (float)depth * (1.0f - tooth_profile(phi / 6.28318530717958647692f, (float)teeth, (float)phase));
        const float inside = outline - r;
        const float edge = 1.0f - (float)bevel * (1.0f - chamfer(inside, (float)(0.6 * depth)));
        float v = inside > 0.0f ? (float)thick * edge : 0.0f;
        if (webbed && r > (float)web_lo && r < (float)web_hi) v = v * (float)web;
        for (int j = 0; j < hole_count && j < MAX_FEATURES; ++j) {
            const float dx = xi - hole_x[j], dy = yi - hole_y[j];
            if (sqrtf(dx * dx + dy * dy) < (float)rh) v = 0.0f;
        }
        if (r < (float)hub) v = (float)hub_height * (1.0f - 0.15f * (1.0f - chamfer((float)hub - r, (float)(0.08 * hub))));
        int hole = r < (float)bore;
        if (keyway) hole = hole || (fabsf(yi) < (float)(0.25 * bore) && xi > 0.0f && xi < (float)(bore * 1.3));
        h[i] = hole ? 0.0f : v;
    }
}

/* ----------------------------------------------------------------------------- machined */

static void shaft(const double *p, const float *x, const float *y, int64_t n, float *h, float *field) {
    /* p: half, chamfer, segments, then per segment: radius, lo, hi */
    const double cham = p[1];
    const int segments = (int)p[2];
    const double *s = p + 3;
    for (int64_t i = 0; i < n; ++i) {
        float v = 0.0f;
        for (int k = 0; k < segments; ++k) {
            const float r = (float)s[3 * k], lo = (float)s[3 * k + 1], hi = (float)s[3 * k + 2];
            const float depth = minf(x[i] - lo, hi - x[i]);
            const float rr = r - (float)cham * (1.0f - chamfer(depth, (float)cham));
            const float seg = depth > 0.0f && fabsf(y[i]) < rr ? rr + sqrtf(maxf(rr * rr - y[i] * y[i], 0.0f)) : 0.0f;
            v = maxf(v, seg);
        }
        h[i] = v;
        field[i] = x[i];
    }
}

static void disc_part(const double *p, const float *x, const float *y, int64_t n, float *h, float *field) {
    /* p: half, height, chamfer, bore, counterbore, boss, boss_radius, bolts, bolt_radius, bolt_size, bolt_phase */
    const double half = p[0], height = p[1], cham = p[2], bore = p[3], counterbore = p[4], boss = p[5], boss_radius = p[6];
    const int bolts = (int)p[7];
    const double bolt_radius = p[8], bolt_size = p[9], bolt_phase = p[10];
    float bolt_x[MAX_FEATURES], bolt_y[MAX_FEATURES];
    for (int j = 0; j < bolts && j < MAX_FEATURES; ++j) {
        const double a = bolt_phase + 2 * M_PI * j / bolts;
        bolt_x[j] = (float)(bolt_radius * cos(a)), bolt_y[j] = (float)(bolt_radius * sin(a));
    }
    for (int64_t i = 0; i < n; ++i) {
        const float xi = x[i], yi = y[i], r = sqrtf(xi * xi + yi * yi);
        float v = (float)height * chamfer((float)half - r, (float)cham) * (r < (float)half ? 1.0f : 0.0f);
        if (boss != 0.0) {
            const float b = (r < (float)boss_radius ? 1.0f : 0.0f) * (float)height * (float)boss
                            * chamfer((float)boss_radius - r, (float)(cham + 0.5));
            v = maxf(v, b);
        }
        for (int j = 0; j < bolts && j < MAX_FEATURES; ++j) {
            const float dx = xi - bolt_x[j], dy = yi - bolt_y[j];
            if (sqrtf(dx * dx + dy * dy) < (float)bolt_size) v = 0.0f;
        }
        if (counterbore != 0.0 && r < (float)(bore * counterbore)) v = minf(v, (float)(height * 0.6));
        h[i] = r < (float)bore ? 0.0f : v;
        field[i] = r;
    }
}

static void block(const double *p, const float *x, const float *y, int64_t n, float *h, float *field) {
    /* p: half, half_y, height, corner, chamfer, has_step, step, step_height, has_pocket, px, py, hx, hy, depth,
     * marks (0 parallel, 1 arcs), marks_angle, arc_cx, arc_cy, holes, then per hole: x, y, r, kind, depth */
    const double half = p[0], half_y = p[1], height = p[2], corner = p[3], cham = p[4];
    const int has_step = p[5] != 0.0, has_pocket = p[8] != 0.0, arcs = p[14] != 0.0, holes = (int)p[18];
    const double step = p[6], step_height = p[7], px = p[9], py = p[10], hx = p[11], hy = p[12], depth = p[13];
    const double angle = p[15], cx = p[16], cy = p[17];
    const double pocket_radius = 0.3 * (hx < hy ? hx : hy);
    const double *hp = p + 19;
    const float ca = (float)cos(angle), sa = (float)sin(angle);
    for (int64_t i = 0; i < n; ++i) {
        const float xi = x[i], yi = y[i];
        const float sd = rounded_box(xi, yi, (float)half, (float)half_y, corner);
        float v = (float)height * (1.0f - 0.5f * (1.0f - chamfer(-sd, (float)cham))) * (sd < 0.0f ? 1.0f : 0.0f);
        if (has_step && xi > (float)step) v = minf(v, (float)(height * step_height));
        if (has_pocket && rounded_box(xi - (float)px, yi - (float)py, (float)hx, (float)hy, pocket_radius) < 0.0f)
            v = minf(v, (float)(height * (1 - depth)));
        for (int k = 0; k < holes; ++k) {
            const double *o = hp + 5 * k;
            const float dx = xi - (float)o[0], dy = yi - (float)o[1], hr = (float)o[2];
            const float dist = sqrtf(dx * dx + dy * dy);
            const float rim = 1.0f - 0.6f * (1.0f - chamfer(dist - hr, (float)(0.15 * o[2])));
            if (dist < (float)(o[2] * 1.15)) v = v * rim;
            const int kind = (int)o[3];
            if (kind == 0) {
                if (dist < hr) v = 0.0f;
            } else if (kind == 1) {
                if (dist < hr) v = v * (float)(1 - o[4]);
            } else {
                if (dist < (float)(o[2] * 1.6)) v = minf(v, (float)(height * (1 - 0.5 * o[4])));
                if (dist < (float)(o[2] * 0.6)) v = 0.0f;
            }
        }
        h[i] = v;
        if (arcs) {
            const float dx = xi - (float)cx, dy = yi - (float)cy;
            field[i] = sqrtf(dx * dx + dy * dy);
        } else {
            field[i] = xi * ca + yi * sa;
        }
    }
}

/* ----------------------------------------------------------------------------- freeform */

static void freeform(const double *p, const float *x, const float *y, int64_t n, float *h, float *field) {
    /* p: lobes, bumps, max lobe height, then per lobe: x, y, a, b, h, p, q, angle; per bump: x, y, sigma, amp */
    (void)field;
    const int lobes = (int)p[0], bumps = (int)p[1];
    const double fade = 0.25 * p[2];
    const double *lp = p + 3, *bp = p + 3 + 8 * lobes;
    float cosines[MAX_LOBES], sines[MAX_LOBES];
    for (int k = 0; k < lobes && k < MAX_LOBES; ++k) cosines[k] = (float)cos(lp[8 * k + 7]), sines[k] = (float)sin(lp[8 * k + 7]);
    for (int64_t i = 0; i < n; ++i) {
        const float xi = x[i], yi = y[i];
        float v = 0.0f;
        for (int k = 0; k < lobes && k < MAX_LOBES; ++k) {
            const double *l = lp + 8 * k;
            const float c = cosines[k], s = sines[k];
            const float dx = xi - (float)l[0], dy = yi - (float)l[1];
            const float u = (dx * c + dy * s) / (float)l[2], w = (-dx * s + dy * c) / (float)l[3];
            /* rho >= max(|u|, |w|) for p >= 1: well outside the unit square the lobe is exactly 0 */
            if (fabsf(u) > 1.001f || fabsf(w) > 1.001f) continue;
            const float pe = (float)l[5], qe = (float)l[6];
            const float rho = powf(powf(maxf(fabsf(u), 1e-9f), pe) + powf(maxf(fabsf(w), 1e-9f), pe), (float)(1 / l[5]));
            const float lobe = (float)l[4] * powf(maxf(1.0f - powf(minf(rho, 1.0f), qe), 0.0f), (float)(1 / l[6]));
            v = maxf(v, lobe);
        }
        if (v > 0.0f) {
            float relief = 0.0f;
            for (int k = 0; k < bumps; ++k) {
                const double *b = bp + 4 * k;
                const float dx = xi - (float)b[0], dy = yi - (float)b[1];
                const float arg = -(dx * dx + dy * dy) / (float)(2 * b[2] * b[2]);
                /* past 20 (e^-20 = 2e-9 of the bump's amplitude, far under the float32 resolution of the
                 * heights it is added to) a bump adds nothing that survives rounding */
                if (arg < -20.0f) continue;
                relief = relief + (float)b[3] * expf(arg);
            }
            v = maxf(v + relief * smoothstep(0.0, fade, v), 0.0f);
        }
        h[i] = v;
    }
}

/* ----------------------------------------------------------------------------- blade */

static inline float naca(float u) {
    u = clampf(u, 0.0f, 1.0f);
    return 5.0f * (0.2969f * sqrtf(u) - 0.126f * u - 0.3516f * (u * u) + 0.2843f * (u * u * u) - 0.1036f * (u * u * u * u));
}

static void blade(const double *p, const float *x, const float *y, int64_t n, float *h, float *field) {
    /* p: span, chord, taper, twist0, twist, camber, thickness, bow, root_length, root_width, root_height,
     * serration, max_height. Two passes: the blade rests on its lowest point and is squashed into the
     * volume, both over the whole window. `field` holds the blade's own top meanwhile (-inf outside). */
    const double span = p[0], chord0 = p[1], taper = p[2], twist0 = p[3], twist = p[4], camber = p[5], thickness = p[6];
    const double bow = p[7], root = p[8], root_width = p[9], root_height = p[10], serration = p[11], max_height = p[12];
    const double x0d = -(span + root) / 2 + root; /* the airfoil from x0 (root side) to x0 + span */
    const float x0 = (float)x0d, x_tip = (float)(x0d + span);
    float base = INFINITY;
    int any = 0;
    for (int64_t i = 0; i < n; ++i) {
        const float xi = x[i], yi = y[i];
        const float s = clampf((xi - x0) / (float)span, 0.0f, 1.0f);
        const float chord = (float)chord0 * (1.0f - (float)(1 - taper) * s);
        const float tw = (float)twist0 + (float)twist * s;
        const float t2 = 2.0f * s - 1.0f, offset = (float)bow * (t2 * t2);
        const float cos_t = cosf(tw), sin_t = sinf(tw);
        const float k4 = 4.0f * (float)camber;
        float u = clampf((yi - offset) / (chord * cos_t) + 0.5f, -0.2f, 1.2f);
        for (int it = 0; it < 5; ++it) {
            const float zc = k4 * chord * u * (1.0f - u), dzc = k4 * chord * (1.0f - 2.0f * u);
            const float Y = chord * (u - 0.5f) * cos_t - zc * sin_t + offset;
            const float dY = chord * cos_t - dzc * sin_t;
            u = clampf(u - (Y - yi) / dY, -0.2f, 1.2f);
        }
        const int inside = u >= 0.0f && u <= 1.0f && xi >= x0 && xi <= x_tip;
        const float zc = k4 * chord * u * (1.0f - u), dzc = k4 * chord * (1.0f - 2.0f * u);
        const float Z = chord * (u - 0.5f) * sin_t + zc * cos_t;
        const float slope = (chord * sin_t + dzc * cos_t) / (chord * cos_t - dzc * sin_t);
        const float half = 0.5f * (float)thickness * chord * naca(u) * sqrtf(1.0f + slope * slope);
        if (inside) {
            any = 1;
            base = minf(base, Z - half);
            field[i] = Z + half;
        } else {
            field[i] = -INFINITY;
        }
    }
    if (!any) base = 0.0f;
    float peak = 0.0f;
    for (int64_t i = 0; i < n; ++i) {
        const float top = field[i];
        const float hb = top == -INFINITY ? 0.0f : top - base;
        h[i] = hb;
        peak = maxf(peak, hb);
    }
    peak = maxf(peak, 1e-6f);
    const double scale = max_height / (double)peak < 1.0 ? max_height / (double)peak : 1.0;
    const float root_x0 = (float)(-(span + root) / 2), centre_y = (float)bow;
    const double period = root / 3 > 1e-3 ? root / 3 : 1e-3;
    const float root_top = (float)(root_height * (double)peak * scale), root_cham = (float)(0.04 * chord0);
    for (int64_t i = 0; i < n; ++i) {
        const float xi = x[i];
        const float hb = h[i] * (float)scale;
        const float half_w = (float)(root_width / 2) + (float)serration * sinf((float)(2 * M_PI) * (xi - root_x0) / (float)period);
        const float depth_x = minf(xi - root_x0, (float)(x0d + 0.02 * span) - xi);
        const float depth = minf(depth_x, half_w - fabsf(y[i] - centre_y));
        const float hr = root_top * chamfer(depth, root_cham);
        h[i] = maxf(hb, maxf(hr, 0.0f));
    }
}

/* ----------------------------------------------------------------------------- textures and painting */

static int upsample_clamped(const float *lattice, int channels, int lh, int lw, float *out, int64_t h, int64_t w,
                             float gain, float lo, float hi) {
    /* F.interpolate(mode="bilinear", align_corners=True) of (channels, lh, lw) to (channels, h, w), then
     * (gain * v).clamp(lo, hi): textures.value_noise's last pass. */
    const float sy = h > 1 ? (float)(lh - 1) / (float)(h - 1) : 0.0f, sx = w > 1 ? (float)(lw - 1) / (float)(w - 1) : 0.0f;
    /* per column: the two lattice columns and weights; per row the two lattice rows are blended first
     * (lw values), so a texel costs two loads and a lerp. The blend order differs from torch's (rows of
     * columns), by float rounding. */
    int *x0 = malloc(sizeof(int) * (size_t)(w > 0 ? w : 1)), *x1 = malloc(sizeof(int) * (size_t)(w > 0 ? w : 1));
    float *lx = malloc(sizeof(float) * (size_t)(w > 0 ? w : 1)), *row = malloc(sizeof(float) * (size_t)lw);
    if (!x0 || !x1 || !lx || !row) {
        free(x0), free(x1), free(lx), free(row);
        return 0;
    }
    for (int64_t j = 0; j < w; ++j) {
        const float fx = sx * (float)j;
        x0[j] = (int)fx, x1[j] = x0[j] + 1 < lw ? x0[j] + 1 : lw - 1, lx[j] = fx - (float)x0[j];
    }
    for (int c = 0; c < channels; ++c) {
        const float *L = lattice + (int64_t)c * lh * lw;
        float *o = out + (int64_t)c * h * w;
        for (int64_t i = 0; i < h; ++i) {
            const float fy = sy * (float)i;
            const int y0 = (int)fy, y1 = y0 + 1 < lh ? y0 + 1 : lh - 1;
            const float ly = fy - (float)y0, my = 1.0f - ly;
            const float *r0 = L + (int64_t)y0 * lw, *r1 = L + (int64_t)y1 * lw;
            for (int k = 0; k < lw; ++k) row[k] = my * r0[k] + ly * r1[k];
            float *oi = o + i * w;
            for (int64_t j = 0; j < w; ++j) oi[j] = clampf(gain * ((1.0f - lx[j]) * row[x0[j]] + lx[j] * row[x1[j]]), lo, hi);
        }
    }
    free(x0), free(x1), free(lx), free(row);
    return 1;
}

static inline float gradient_at(const float *f, int64_t stride, int64_t i, int64_t n, float spacing) {
    /* torch.gradient(spacing=h) along one axis at index i of n: central inside, one-sided at the ends */
    if (n < 2) return 0.0f;
    if (i == 0) return (f[stride] - f[0]) / spacing;
    if (i == n - 1) return (f[0] - f[-stride]) / spacing;
    return (f[stride] - f[-stride]) / (2.0f * spacing);
}

typedef struct {
    float *maps, *ids; /* (9, G, G), (G, G); the machining-mark bumps go into the slope channels (see slopes) */
    int64_t grid, r0, c0, h, w;          /* the object's window: rows r0..r0+h, columns c0..c0+w */
    const float *height, *field, *tex, *scratches; /* (h, w); field NULL: no machining marks; tex (4, h, w) */
    float albedo, roughness, specular, f0, coating, variation, marks_spacing, marks_slope, texel, id;
    int paint_height;
} PaintJob;

enum { CH_HEIGHT = 0, CH_SLOPE_X, CH_SLOPE_Y, CH_ALBEDO, CH_SPECULAR, CH_ROUGHNESS, CH_F0, CH_COATING };

static void paint_window(const PaintJob *j) {
    /* scenes.build_maps for one object: where it is the top surface, its height, materials (texture,
     * scratches), id and machining-mark slopes replace what earlier objects and the plane left. */
    const int64_t G = j->grid, plane = G * G, hw = j->h * j->w;
    for (int64_t i = 0; i < j->h; ++i)
        for (int64_t k = 0; k < j->w; ++k) {
            const int64_t at = i * j->w + k, cell = (j->r0 + i) * G + (j->c0 + k);
            const float height = j->height[at];
            if (!(height > j->maps[cell] && height > 0.0f)) continue;
            const float scr = j->scratches[at], t0 = j->tex[at], t1 = j->tex[hw + at], t2 = j->tex[2 * hw + at];
            const float t3 = j->tex[3 * hw + at], var = j->variation;
            const float albedo = j->albedo * (1.0f + var * t0) * (1.0f + 0.8f * scr);
            const float rough = j->roughness * (1.0f + var * t1) * (1.0f + 1.5f * scr);
            const float spec = j->specular * (1.0f + (float)(0.5 * (double)var) * t2) * (1.0f - 0.3f * scr);
            const float coating = j->coating * (1.0f + 0.03f * t3);
            if (j->paint_height) j->maps[cell] = height;
            j->maps[CH_ALBEDO * plane + cell] = clampf(albedo, 0.0f, 1.0f);
            j->maps[CH_SPECULAR * plane + cell] = maxf(spec, 0.0f);
            j->maps[CH_ROUGHNESS * plane + cell] = clampf(rough, 0.03f, 1.0f);
            j->maps[CH_F0 * plane + cell] = j->f0;
            j->maps[CH_COATING * plane + cell] = clampf(coating, 0.0f, 1.0f);
            j->ids[cell] = j->id;
            if (j->field) { /* textures.machining_marks: grooves along the field's level lines */
                const float *f = j->field + at;
                const float gx = gradient_at(f, 1, k, j->w, j->texel), gy = gradient_at(f, j->w, i, j->h, j->texel);
                const float norm = maxf(sqrtf(gx * gx + gy * gy), 1e-9f);
                const float wave = j->marks_slope * cosf((float)(2 * M_PI) * *f / j->marks_spacing);
                j->maps[CH_SLOPE_X * plane + cell] = wave * gx / norm;
                j->maps[CH_SLOPE_Y * plane + cell] = wave * gy / norm;
            }
        }
}

static PyObject *paint(PyObject *self, PyObject *args) {
    (void)self;
    PaintJob j;
    memset(&j, 0, sizeof j);
    Py_ssize_t maps, ids, height, field, tex, scratches;
    if (!PyArg_ParseTuple(args, "nnnnnnnnnnnffffffffffi", &maps, &ids, &j.grid, &j.r0, &j.c0, &j.h, &j.w,
                          &height, &field, &tex, &scratches, &j.albedo, &j.roughness, &j.specular, &j.f0, &j.coating,
                          &j.variation, &j.marks_spacing, &j.marks_slope, &j.texel, &j.id, &j.paint_height))
        return NULL;
    if (j.grid < 1 || j.h < 0 || j.w < 0 || j.r0 < 0 || j.c0 < 0 || j.r0 + j.h > j.grid || j.c0 + j.w > j.grid || !maps ||
        !ids || !height || !tex || !scratches) {
        PyErr_SetString(PyExc_ValueError, "_shapes_kernel.paint: bad window or null buffers");
        return NULL;
    }
    j.maps = as_pointer(maps), j.ids = as_pointer(ids);
    j.height = as_pointer(height), j.field = field ? as_pointer(field) : NULL, j.tex = as_pointer(tex);
    j.scratches = as_pointer(scratches);
    Py_BEGIN_ALLOW_THREADS
    paint_window(&j);
    Py_END_ALLOW_THREADS
    Py_RETURN_NONE;
}

static inline float linspace_at(int64_t i, int64_t count, float step) {
    /* torch.linspace(0, 1, count)[i] on the CPU: i step for the first half, 1 - (count - 1 - i) step after */
    return i < count / 2 ? step * (float)i : 1.0f - step * (float)(count - 1 - i);
}

static PyObject *scratches(PyObject *self, PyObject *args) {
    /* scratches(out, h, w, ends, count): textures.scratch_map: 1 on the texels of `count` straight lines,
     * ends (count, 4) = x0, y0, angle, length in [0, 1) of the window; out (h, w) starts at 0. */
    (void)self;
    Py_ssize_t out, h, w, ends, count;
    if (!PyArg_ParseTuple(args, "nnnnn", &out, &h, &w, &ends, &count)) return NULL;
    if (!out || h < 1 || w < 1 || count < 0 || (count && !ends)) {
        PyErr_SetString(PyExc_ValueError, "_shapes_kernel.scratches: bad sizes or null buffers");
        return NULL;
    }
    float *o = as_pointer(out);
    const float *e = count ? as_pointer(ends) : NULL;
    const int64_t longest = h > w ? h : w, samples = 4 * longest;
    const float step = samples > 1 ? 1.0f / (float)(samples - 1) : 0.0f;
    Py_BEGIN_ALLOW_THREADS
    for (Py_ssize_t k = 0; k < count; ++k) {
        const float *q = e + 4 * k;
        const float x0 = q[0] * (float)(w - 1), y0 = q[1] * (float)(h - 1), angle = q[2] * (float)M_PI;
        const float length = (0.1f + 0.5f * q[3]) * (float)longest, c = cosf(angle), s = sinf(angle);
        for (int64_t i = 0; i < samples; ++i) {
            const float t = samples > 1 ? linspace_at(i, samples, step) : 0.0f;
            const float xs = rintf(x0 + c * length * t), ys = rintf(y0 + s * length * t);
            if (xs >= 0.0f && xs < (float)w && ys >= 0.0f && ys < (float)h) o[(int64_t)ys * w + (int64_t)xs] = 1.0f;
        }
    }
    Py_END_ALLOW_THREADS
    Py_RETURN_NONE;
}

static PyObject *upsample(PyObject *self, PyObject *args) {
    (void)self;
    Py_ssize_t lattice, out, h, w;
    int channels, lh, lw;
    float gain, lo, hi;
    if (!PyArg_ParseTuple(args, "niiinnnfff", &lattice, &channels, &lh, &lw, &out, &h, &w, &gain, &lo, &hi)) return NULL;
    if (!lattice || !out || channels < 1 || lh < 1 || lw < 1 || h < 0 || w < 0) {
        PyErr_SetString(PyExc_ValueError, "_shapes_kernel.upsample: bad sizes or null buffers");
        return NULL;
    }
    int ok;
    Py_BEGIN_ALLOW_THREADS
    ok = upsample_clamped(as_pointer(lattice), channels, lh, lw, as_pointer(out), h, w, gain, lo, hi);
    Py_END_ALLOW_THREADS
    if (!ok) return PyErr_NoMemory();
    Py_RETURN_NONE;
}

static PyObject *slopes(PyObject *self, PyObject *args) {
    /* slopes(maps, grid, texel): channels 1, 2 = torch.gradient of channel 0 + the bumps they hold */
    (void)self;
    Py_ssize_t maps, grid;
    float texel;
    if (!PyArg_ParseTuple(args, "nnf", &maps, &grid, &texel)) return NULL;
    if (!maps || grid < 1) {
        PyErr_SetString(PyExc_ValueError, "_shapes_kernel.slopes: bad sizes or null buffers");
        return NULL;
    }
    float *m = as_pointer(maps);
    const int64_t G = grid, plane = G * G;
    Py_BEGIN_ALLOW_THREADS
    for (int64_t i = 0; i < G; ++i)
        for (int64_t k = 0; k < G; ++k) {
            const float *f = m + i * G + k;
            m[plane + i * G + k] = gradient_at(f, 1, k, G, texel) + m[plane + i * G + k];
            m[2 * plane + i * G + k] = gradient_at(f, G, i, G, texel) + m[2 * plane + i * G + k];
        }
    Py_END_ALLOW_THREADS
    Py_RETURN_NONE;
}

/* ----------------------------------------------------------------------------- entry point */

static Py_ssize_t params_needed(int kind, const double *p, Py_ssize_t n_params) {
    /* How many parameters family `kind` reads (its counts included), so that a short or mis-packed
     * parameter array is refused instead of read past its end; -1 where a count is negative. */
    const int header[] = {13, 7, 13, 3, 11, 19, 3}; /* BLADE .. FREEFORM */
    Py_ssize_t need = header[kind];
    if (n_params < need) return need;
    double count = 0.0, more = 0.0;
    switch (kind) {
    case CASSETTE: count = p[6], more = 2.0 * count; break;
    case SHAFT: count = p[2], more = 3.0 * count; break;
    case BLOCK: count = p[18], more = 5.0 * count; break;
    case FREEFORM: count = p[0] < 0.0 ? p[0] : p[1], more = 8.0 * p[0] + 4.0 * p[1]; break;
    default: break;
    }
    if (!(count >= 0.0) || !(more >= 0.0) || more > 1e9) return -1;
    return need + (Py_ssize_t)more;
}

static PyObject *surface(PyObject *self, PyObject *args) {
    /* surface(kind, params, count, x, y, count_points, height, field): heights (and the machining-mark
     * field where the family has one) of `count_points` texels at object coordinates (x, y). */
    (void)self;
    int kind;
    Py_ssize_t params, n_params, x, y, n, height, field;
    if (!PyArg_ParseTuple(args, "innnnnnn", &kind, &params, &n_params, &x, &y, &n, &height, &field)) return NULL;
    if (kind < BLADE || kind > FREEFORM || n < 0 || n_params < 1 || !params || !x || !y || !height || !field) {
        PyErr_SetString(PyExc_ValueError, "_shapes_kernel.surface: bad family, sizes or null buffers");
        return NULL;
    }
    const double *p = as_pointer(params);
    const Py_ssize_t need = params_needed(kind, p, n_params);
    if (need < 0 || need > n_params) {
        PyErr_Format(PyExc_ValueError, "_shapes_kernel.surface: family %d needs %zd parameters (its counts included), got %zd",
                     kind, need, n_params);
        return NULL;
    }
    const float *xs = as_pointer(x), *ys = as_pointer(y);
    float *h = as_pointer(height), *f = as_pointer(field);
    Py_BEGIN_ALLOW_THREADS
    switch (kind) {
    case BLADE: blade(p, xs, ys, n, h, f); break;
    case CASSETTE: cassette(p, xs, ys, n, h, f); break;
    case SPUR: spur(p, xs, ys, n, h, f); break;
    case SHAFT: shaft(p, xs, ys, n, h, f); break;
    case DISC: disc_part(p, xs, ys, n, h, f); break;
    case BLOCK: block(p, xs, ys, n, h, f); break;
    default: freeform(p, xs, ys, n, h, f); break;
    }
    Py_END_ALLOW_THREADS
    Py_RETURN_NONE;
}

static PyMethodDef methods[] = {
    {"surface", surface, METH_VARARGS, "Height fields of the procedural object families; see src/simulate/shapes.py."},
    {"paint", paint, METH_VARARGS, "One object's height, materials and id onto the scene maps; see src/simulate/scenes.py."},
    {"upsample", upsample, METH_VARARGS, "Bilinear (align_corners) upsampling, scaled and clamped; see src/simulate/textures.py."},
    {"scratches", scratches, METH_VARARGS, "Scratch lines rasterised on a window; see src/simulate/textures.py."},
    {"slopes", slopes, METH_VARARGS, "Height-map gradient plus machining-mark bumps; see src/simulate/scenes.py."},
    {NULL, NULL, 0, NULL},
};

static struct PyModuleDef module = {PyModuleDef_HEAD_INIT, "_shapes_kernel", NULL, -1, methods, NULL, NULL, NULL, NULL};

PyMODINIT_FUNC PyInit__shapes_kernel(void) { return PyModule_Create(&module); }
