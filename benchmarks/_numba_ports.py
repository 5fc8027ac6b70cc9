"""numba ports of two compiled kernels, for benchmarks/kernels.py only (the product does not use numba).

``decode4``: ``_decode_kernel.c`` for a 4-step sequence (difference rows) with Gray code and
complementary bit, threshold from the frame mean. ``form_frames``: ``_sensor_kernel.c``'s
exposure, shot + read noise and quantisation, normals from numba's generator seeded per frame.
"""
import math
import os

import numpy as np
from numba import njit, prange

CACHE = os.environ.get("NUMBA_CACHE_DIR") is not None
F32 = np.float32
PI, TWO_PI = F32(math.pi), F32(2 * math.pi)


@njit(parallel=True, cache=CACHE)
def decode4(ps, gray, comp, ci, cj, sk, sl, min_mod, level, below, phase, wrapped, order, modulation, background,
            saturated, valid):
    H, W = ps.shape[1], ps.shape[2]
    K = gray.shape[0]
    for r in prange(H):
        for c in range(W):
            p0, p1, p2, p3 = F32(ps[0, r, c]), F32(ps[1, r, c]), F32(ps[2, r, c]), F32(ps[3, r, c])
            total = ((p0 + p1) + p2) + p3
            nc = -(F32(ps[ci, r, c]) - F32(ps[cj, r, c]))
            ns = -(F32(ps[sk, r, c]) - F32(ps[sl, r, c]))
            bright = max(max(ps[0, r, c], ps[1, r, c]), max(ps[2, r, c], ps[3, r, c]))
            w = np.arctan2(ns, nc) + PI
            w = below if w > below else w
            m = np.sqrt(ns * ns + nc * nc) * F32(0.5)
            sat = bright >= level
            ok = (m >= min_mod) and not sat
            wrapped[r, c] = w
            modulation[r, c] = m * F32(1.0 / 255.0)
            background[r, c] = total * F32(1.0 / (4 * 255.0))
            saturated[r, c] = sat
            valid[r, c] = ok
            ref = np.int32(total / F32(4.0))
            code = 0
            for k in range(K):
                code = (code << 1) | (1 if np.int32(gray[k, r, c]) > ref else 0)
            code = (code << 1) | (1 if np.int32(comp[0, r, c]) > ref else 0)
            shift = 1
            while shift < K + 1:
                code ^= code >> shift
                shift *= 2
            cos_positive = ps[ci, r, c] > ps[cj, r, c]
            sin_negative = ps[sk, r, c] < ps[sl, r, c]
            low = cos_positive and not sin_negative
            high = cos_positive and sin_negative
            correction = 1 if ((code & 1) == 1 and not low) or high else 0
            k_order = ((code + 1) >> 1) - correction
            order[r, c] = k_order
            phase[r, c] = F32(k_order) * TWO_PI + w if ok else np.nan


@njit(parallel=True, cache=CACHE)
def form_frames(out, s, a, emitted, seeds, shot_root, offset):
    B, F = emitted.shape[0], emitted.shape[1]
    H, W = emitted.shape[2], emitted.shape[3]
    for g in prange(B * F):
        b, f = g // F, g % F
        np.random.seed(seeds[b] * 1000003 + f)  # per frame: the bytes do not depend on the threads
        for i in range(H):
            for j in range(W):
                signal = a[b, 0, i, j] + s[b, 0, i, j] * emitted[b, f, i, j]
                variance = max(signal + offset, F32(0.0))
                v = np.rint(signal + shot_root * np.sqrt(variance) * F32(np.random.standard_normal()))
                out[b, f, i, j] = min(max(v, F32(0.0)), F32(255.0)) / F32(255.0)
