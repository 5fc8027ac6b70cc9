"""Write a simulated calibration capture (known rig, for trying and testing calibration).

    python -m src.calibration.simulate OUT [--poses 8] [--board checkerboard|circles]
        [--camera 640x512] [--noise 0.002] [--seed 0]

Renders a 9x6 checkerboard (20 mm squares) or a 7x5 dot grid (25 mm pitch) at
``--poses`` random poses in front of :func:`render.default_rig` and writes the
capture folder layout of docs/deploy.md, with the true rig in
``OUT/truth/calibration.yaml`` (``python -m src.calibrate`` compares with it).
"""
from __future__ import annotations

import argparse
import sys

from .board import Board
from .render import CaptureSpec, default_rig, sample_poses, write_capture

BOARDS = {"checkerboard": Board(), "circles": Board(kind="circles", cols=7, rows=5, spacing=25.0)}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("out", help="capture folder to create (must not exist or be empty)")
    parser.add_argument("--poses", type=int, default=8)
    parser.add_argument("--board", choices=sorted(BOARDS), default="checkerboard")
    parser.add_argument("--camera", default="640x512", help="camera WxH")
    parser.add_argument("--noise", type=float, default=0.002, help="Gaussian noise sigma, fraction of full scale")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args(argv)
    try:
        w, h = (int(v) for v in args.camera.lower().split("x"))
    except ValueError:
        parser.error(f"--camera: expected WxH, e.g. 640x512, got {args.camera!r}")
    rig, board = default_rig((w, h)), BOARDS[args.board]
    poses = sample_poses(rig, board, args.poses, seed=args.seed)
    write_capture(args.out, rig, board, poses, CaptureSpec(noise=args.noise), seed=args.seed)
    print(f"{args.out}: {args.poses} poses of a {board.kind} {board.cols}x{board.rows}, camera {w}x{h}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
