"""Contact sheet: what the network trains on, one row per sample.

Columns: the shiny capture (first ps4 frame), the matte twin's same frame,
the shiny white image, the NPR mask over the foreground (grey: foreground
with valid phase, yellow: non-phase region, black: background), and the
true depth. Saved as a PNG through a temporary file.
"""

from __future__ import annotations

import os
import tempfile
from pathlib import Path

import numpy as np

from .dataset import SyntheticFringeDataset
from .export import sample_name

__all__ = ["contact_sheet"]


def contact_sheet(dataset: SyntheticFringeDataset, path: str | Path, n: int = 6, sequence: str = "ps4") -> Path:
    """Render the first ``n`` samples of ``dataset`` into a PNG contact sheet at ``path``."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    path = Path(path)
    if path.suffix.lower() != ".png":
        raise ValueError(f"sheet={path}: the contact sheet is a PNG file (name ending in .png)")
    if path.exists():
        raise FileExistsError(f"sheet={path}: exists; choose another name (outputs are never overwritten)")
    n = min(n, len(dataset))
    titles = [f"shiny {sequence}[0]", f"diffuse {sequence}[0]", "shiny white", "NPR (yellow) / foreground", "depth (mm)"]
    fig, axes = plt.subplots(n, len(titles), figsize=(3.0 * len(titles), 3.0 * n), squeeze=False)
    for row in range(n):
        s = dataset[row]
        mask = s["truth/mask"].numpy()
        npr = s["npr"].numpy()
        overlay = np.zeros(mask.shape + (3,))
        overlay[mask] = 0.45
        overlay[npr] = (1.0, 0.85, 0.1)
        depth = s["truth/depth"].numpy()
        images = [s[f"shiny/{sequence}"][0].numpy(), s[f"diffuse/{sequence}"][0].numpy(), s["shiny/white"][0].numpy(),
                  overlay, depth]
        for col, image in enumerate(images):
            ax = axes[row, col]
            if col < 3:
                ax.imshow(image, cmap="gray", vmin=0.0, vmax=1.0)
            elif col == 3:
                ax.imshow(image)
            else:
                im = ax.imshow(image, cmap="viridis")
                fig.colorbar(im, ax=ax, fraction=0.046, pad=0.02)
            ax.set_xticks([])
            ax.set_yticks([])
            if row == 0:
                ax.set_title(titles[col], fontsize=10)
        share = 100.0 * npr.sum() / max(mask.sum(), 1)
        axes[row, 0].set_ylabel(f"{sample_name(dataset, row, int(s['family']))}\nNPR {share:.0f} %", fontsize=9)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".png", dir=path.parent)
    os.close(fd)
    try:
        fig.savefig(tmp, dpi=80)
        os.replace(tmp, path)
    finally:
        plt.close(fig)
        Path(tmp).unlink(missing_ok=True)
    return path
