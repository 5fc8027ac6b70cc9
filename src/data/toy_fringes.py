"""Small analytic fringe scenes with saturated highlights, for the model tests, the overfit check and benchmarks.

Not the digital twin (``src/simulate``): a smooth projector-coordinate map over
an elliptical part on a dark background, a matte ("diffuse") capture
``A + B cos(2 pi x / period + 2 pi i / N)`` and a shiny twin whose Gaussian
specular lobes multiply it (and its Gray code) before the sensor clips at 1,
plus the keys the restoration module and metrics read (``docs/CONTRACTS.md``).
"""

from __future__ import annotations

import math

import torch

from src.structured_light.patterns import complementary_intensity, gray_code_intensity, phase_shift_intensity


def toy_batch(
    batch: int = 2,
    size: int = 64,
    sequences: tuple[int, ...] = (3, 12),
    period: float = 16.0,
    bits: int = 5,
    highlight_gain: float = 3.0,
    noise: float = 0.003,
    seed: int = 0,
) -> dict[str, torch.Tensor]:
    """A batch dict of ``batch`` toy scenes, ``size x size``.

    Keys: ``shiny/ps<N>``, ``diffuse/ps<N>`` ``(B, N, H, W)`` for N in ``sequences``;
    ``shiny|diffuse/gray``, ``/gray_inverse`` ``(B, bits, H, W)``, ``/complementary``
    ``(B, 1, H, W)``; ``truth/phase`` ``(B, H, W)`` (NaN off the part), ``truth/mask``,
    ``npr`` ``(B, H, W)`` bool (part pixels where a shiny frame clips). All in [0, 1].
    """
    if period * 2**bits < size * 1.2:
        raise ValueError(f"toy_batch: {bits} Gray bits x period {period} cannot code a {size}-pixel-wide scene")
    g = torch.Generator().manual_seed(seed)
    rand = lambda *shape: torch.rand(*shape, generator=g)  # noqa: E731
    v, u = torch.meshgrid(torch.arange(size, dtype=torch.float64), torch.arange(size, dtype=torch.float64), indexing="ij")
    u, v = u / size, v / size
    out: dict[str, list[torch.Tensor]] = {}
    for _ in range(batch):
        # Projector coordinate: a slanted ramp plus a smooth bump (object relief bends the fringes).
        slope = 0.9 + 0.2 * rand(1).item()
        bump = 0.08 * size * (rand(1).item() + 0.5)
        cu, cv = 0.35 + 0.3 * rand(1).item(), 0.35 + 0.3 * rand(1).item()
        x = size * (0.1 + slope * u + 0.05 * v) + bump * torch.exp(-((u - cu) ** 2 + (v - cv) ** 2) / 0.05)
        mask = ((u - 0.5) / (0.38 + 0.08 * rand(1).item())) ** 2 + ((v - 0.5) / (0.38 + 0.08 * rand(1).item())) ** 2 <= 1
        albedo = torch.where(mask, 0.8 + 0.15 * torch.cos(6 * u + 4 * v), torch.full_like(u, 0.04))
        gain = torch.ones_like(u)
        for _ in range(2):  # two specular lobes
            hu, hv, r = 0.25 + 0.5 * rand(1).item(), 0.25 + 0.5 * rand(1).item(), 0.006 + 0.01 * rand(1).item()
            gain = gain + highlight_gain * torch.exp(-((u - hu) ** 2 + (v - hv) ** 2) / r)
        gain = torch.where(mask, gain, torch.ones_like(gain))

        def capture(pattern: torch.Tensor, shiny: bool) -> torch.Tensor:
            value = albedo * (0.05 + 0.9 * pattern)
            if shiny:
                value = value * gain
            value = value + noise * torch.randn(value.shape, generator=g, dtype=value.dtype)
            return value.clamp(0, 1).float()

        for kind in ("shiny", "diffuse"):
            shiny = kind == "shiny"
            for steps in sequences:
                out.setdefault(f"{kind}/ps{steps}", []).append(capture(phase_shift_intensity(x, steps, period), shiny))
            out.setdefault(f"{kind}/gray", []).append(capture(gray_code_intensity(x, bits, period), shiny))
            out.setdefault(f"{kind}/gray_inverse", []).append(capture(gray_code_intensity(x, bits, period, inverse=True), shiny))
            out.setdefault(f"{kind}/complementary", []).append(capture(complementary_intensity(x, bits, period)[None], shiny))
        phase = torch.where(mask, x * (2 * math.pi / period), torch.full_like(x, float("nan")))
        out.setdefault("truth/phase", []).append(phase.float())
        out.setdefault("truth/mask", []).append(mask)
        clipped = (out[f"shiny/ps{sequences[0]}"][-1] >= 254.0 / 255.0).any(0)
        out.setdefault("npr", []).append(clipped & mask)
    return {key: torch.stack(values) for key, values in out.items()}
