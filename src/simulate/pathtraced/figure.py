"""Side-by-side figure: one scene from both renderers, shiny and matte, with the difference map.

    python -m src.simulate.pathtraced.figure --out docs/figures/pathtraced_side_by_side.png [--scene 0] [--size 256]

Rows: shiny twin, matte twin. Columns: the fast twin's first 4-step frame, the
path-traced one, and the difference of their white frames (path-traced minus
fast, grey levels): where it is positive the path tracer sees light the
direct-only fast twin lacks (interreflections), elsewhere it shows the two
reflectance models apart. Same test scene, same rig, same sensor settings.
"""

from __future__ import annotations

import argparse
import os
import tempfile
from pathlib import Path
from typing import Sequence

import torch

from ..config import SimConfig
from ..render import TwinRenderer
from ..seeding import SceneIndex
from .config import PathTracedConfig
from .render import PathTracedRenderer

__all__ = ["side_by_side"]


def side_by_side(out: str | Path, scene: int = 0, size: int = 256, seed: int = 0,
                 pathtraced: PathTracedConfig | None = None) -> Path:
    """Render test scene ``scene`` with both renderers and save the figure at ``out`` (atomically)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    sim = SimConfig()
    index = SceneIndex().scene("test", scene)
    pt = PathTracedRenderer(sim, pathtraced or PathTracedConfig(), (size, size)).render(seed, index)
    fast = {k: v[0] for k, v in TwinRenderer(sim, (size, size)).render(seed, [index]).items()}
    fig, axes = plt.subplots(2, 3, figsize=(11, 7.4), constrained_layout=True)
    for row, twin in enumerate(("shiny", "diffuse")):
        diff = 255.0 * (pt[f"{twin}/white"][0] - fast[f"{twin}/white"][0])
        label = "shiny" if twin == "shiny" else "matte"
        for col, (image, title) in enumerate(((fast[f"{twin}/ps4"][0], f"fast twin, {label}, ps4 frame 0"),
                                              (pt[f"{twin}/ps4"][0], f"path-traced, {label}, ps4 frame 0"))):
            axes[row, col].imshow(image.numpy(), cmap="gray", vmin=0, vmax=1)
            axes[row, col].set_title(title, fontsize=10)
        lim = float(diff.abs().quantile(0.99).clamp(min=1.0))
        im = axes[row, 2].imshow(diff.numpy(), cmap="RdBu_r", vmin=-lim, vmax=lim)
        axes[row, 2].set_title(f"white frame: path-traced - fast ({label}), grey levels", fontsize=10)
        fig.colorbar(im, ax=axes[row, 2], shrink=0.8)
    for ax in axes.flat:
        ax.set_xticks([])
        ax.set_yticks([])
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{out.stem}.", suffix=out.suffix, dir=out.parent)
    os.close(fd)
    fig.savefig(tmp, dpi=110)
    plt.close(fig)
    os.replace(tmp, out)
    return out


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--out", required=True)
    parser.add_argument("--scene", type=int, default=0, help="test-split scene index")
    parser.add_argument("--size", type=int, default=256)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args(argv)
    torch.set_num_threads(2)
    print(f"wrote {side_by_side(args.out, args.scene, args.size, args.seed)}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
