/* grid_sample(mode="bilinear", padding_mode="border", align_corners=True) at one point, shared by the
 * twin's kernels (_heightfield_kernel.c: slopes of the hit surface; _shading_kernel.c: materials).
 * The corners are summed in grid_sample's order, so values agree with it to float rounding.
 */
#ifndef SHINYSCAN_BORDER_SAMPLING_H
#define SHINYSCAN_BORDER_SAMPLING_H

#include <stdint.h>

static inline int floor_int(float x) {
    /* floor for |x| < 2^31 without a libm call (the baseline x86-64 build has no roundss). */
    int i = (int)x;
    return i - ((float)i > x);
}

static inline float border_index(float g, int size) {
    /* grid_sample's unnormalised coordinate (align_corners=True), clipped to the border. */
    float i = ((g + 1.0f) / 2.0f) * (float)(size - 1);
    const float top = (float)(size - 1);
    return i < 0.0f ? 0.0f : (i > top ? top : i); /* NaN stays NaN */
}

static inline __attribute__((always_inline)) void border_bilinear(const float *m, int g, float ix, float iy, int channels,
                                                                  float *out) {
    /* `channels` planes of G x G (one after the other) at the clipped texel position (ix, iy), not NaN. */
    int x0 = floor_int(ix), y0 = floor_int(iy), x1 = x0 + 1, y1 = y0 + 1;
    float fx0 = (float)x0, fy0 = (float)y0;
    float wx1 = ix - fx0, wx0 = (fx0 + 1.0f) - ix, wy1 = iy - fy0, wy0 = (fy0 + 1.0f) - iy;
    int inx1 = x1 <= g - 1, iny1 = y1 <= g - 1;
    const int64_t plane = (int64_t)g * g;
    for (int c = 0; c < channels; ++c, m += plane) {
        float v = m[(int64_t)y0 * g + x0] * (wx0 * wy0);
        if (inx1) v += m[(int64_t)y0 * g + x1] * (wx1 * wy0);
        if (iny1) v += m[(int64_t)y1 * g + x0] * (wx0 * wy1);
        if (inx1 && iny1) v += m[(int64_t)y1 * g + x1] * (wx1 * wy1);
        out[c] = v;
    }
}

#endif
