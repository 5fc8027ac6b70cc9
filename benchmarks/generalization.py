"""A checkpoint on scan folders of other sizes and rigs than it trained on, against classic decoding.

    python benchmarks/generalization.py ckpt=PATH suite=DIR [suite=DIR ...] [passes=default,one]

A thin front of ``src.evaluation.suites`` (what ``python -m src.eval suites=...`` runs,
docs/evaluation.md) that adds a second model setting: per ``passes`` entry one table, ``default``
being ``reconstruct``'s defaults and ``one`` a single pass (no mirror or ordering ensembles).
Each ``suite`` is a folder of scan folders with truth (e.g. ``python -m src.generate suite=rigs``
or ``python -m src.generate scans=DIR n=3 split=test seed=7 size=[512,512]``); the columns are
those of docs/evaluation.md. Prints the command, machine and date once, then the Markdown tables.
"""
from __future__ import annotations

import datetime
import platform
import sys
from pathlib import Path

import torch

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from src.evaluation.suites import SuiteError, SuiteOptions, evaluate_suites, suite_table  # noqa: E402
from src.models.reconstruction import ReconstructError  # noqa: E402
from src.utils.tables import markdown_table  # noqa: E402

PASSES = {"default": {}, "one": {"self_ensemble": False, "order_ensemble": False}}


def _args(argv: list[str]) -> tuple[str, list[Path], list[str]]:
    ckpt, suites, passes = None, [], ["default", "one"]
    for arg in argv:
        key, _, value = arg.partition("=")
        if key == "ckpt":
            ckpt = value
        elif key == "suite":
            suites.append(Path(value))
        elif key == "passes":
            passes = value.split(",")
        else:
            raise SystemExit(f"generalization: unknown argument {arg!r} (ckpt=PATH suite=DIR ... [passes=default,one])")
    if ckpt is None or not suites:
        raise SystemExit("generalization: need ckpt=PATH and at least one suite=DIR")
    unknown = sorted(set(passes) - set(PASSES))
    if unknown:
        raise SystemExit(f"generalization: passes={','.join(passes)}: unknown {unknown} (known: {sorted(PASSES)})")
    return ckpt, suites, passes


def main(argv: list[str]) -> None:
    ckpt, suites, passes = _args(argv)
    print(f"command: python benchmarks/generalization.py {' '.join(argv)}")
    print(f"machine: {platform.processor() or platform.machine()}, {torch.get_num_threads()} torch threads; "
          f"date: {datetime.datetime.now(datetime.timezone.utc):%Y-%m-%d %H:%M} UTC")
    folders = {str(s): s for s in suites}
    for name in passes:
        # the confidence rule's precision / recall is measured once, with the defaults
        options = SuiteOptions(model=PASSES[name], unsure=name == "default")
        try:
            results = evaluate_suites(folders, ckpt, options, log=lambda m: print(m, file=sys.stderr, flush=True))
        except (SuiteError, ReconstructError) as err:
            raise SystemExit(f"generalization: {err}") from None
        print(f"\nmodel: {name}\n")
        print(markdown_table(*suite_table(results)))


if __name__ == "__main__":
    main(sys.argv[1:])
