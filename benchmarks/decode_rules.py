"""Classic decoding of each phase-shift sequence of some scans under each saturation rule.

    python benchmarks/decode_rules.py SCAN_DIR [SCAN_DIR ...] [--rules strict saturation_aware paper]

For every scan (a folder with scan.yaml and truth, or a folder of such folders) and every
sequence it has, ``src.reconstruct`` decodes the shiny capture with each ``conf/decode/`` rule
(no model, no exposure fusion, no depth) and the table gives the accurate coverage (points
within 0.1 rad of the truth, share of the reference points) and the wrong points (reference
points made but off by more than 0.1 rad, share of the reference points). Markdown on stdout.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from src.models.reconstruction import reconstruct  # noqa: E402
from src.reconstruct import load_config  # noqa: E402
from src.structured_light.io import read_scan  # noqa: E402


def scan_dirs(paths: list[str]) -> list[Path]:
    found = []
    for path in map(Path, paths):
        if (path / "scan.yaml").is_file():
            found.append(path)
        else:
            found.extend(sorted(p.parent for p in path.glob("*/scan.yaml") if not p.parent.name.endswith("_diffuse")))
    return found


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("scans", nargs="+")
    parser.add_argument("--rules", nargs="+", default=["strict", "saturation_aware"])
    args = parser.parse_args()
    header = "| scan | sequence | " + " | ".join(f"{r}: accurate / wrong (%)" for r in args.rules) + " |"
    print(header)
    print("|" + "---|" * (2 + len(args.rules)))
    for scan in scan_dirs(args.scans):
        for sequence in read_scan(scan).phase_shift:
            cells = []
            for rule in args.rules:
                cfg = load_config(scan=str(scan), out="unused", sequence=sequence, decode=rule, depth=False,
                                  fuse_exposures=False, progress=False)
                ev = reconstruct(cfg).summary["evaluation"]
                n = ev["reference_points"]
                accurate = ev["accurate_coverage"]
                wrong = ev["reconstructed_reference_points"] / n - accurate
                cells.append(f"{100 * accurate:.1f} / {100 * wrong:.2f}")
            print(f"| {scan.name} | {sequence} | " + " | ".join(cells) + " |", flush=True)


if __name__ == "__main__":
    main()
