"""One error path for the Hydra entry points: ``<tool>: error: <one line>`` on stderr, exit code 2.

Hydra reports its own override errors (``colour=true`` for a key the config lacks,
a malformed override, an unknown config group option) with a multi-line message
and exit code 1 from inside ``@hydra.main``. ``run_hydra_cli`` composes the
command line's overrides first, the same way Hydra will, and turns such an error
into the tool's one-line message; the command line is then handed to Hydra
unchanged. Command lines with Hydra flags (``-m``, ``--cfg``, ``--help``, ...)
go to Hydra directly.
"""
from __future__ import annotations

import sys
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import NoReturn

CONFIG_DIR = Path(__file__).resolve().parents[2] / "conf"
EXIT_BAD_INPUT = 2


def one_line(err: BaseException | str) -> str:
    """The message of ``err`` on one line (Hydra's and OmegaConf's span several)."""
    text = str(err).strip() or type(err).__name__
    lines = [line.strip() for line in text.splitlines() if line.strip()]
    joined = lines[0] if lines else ""
    for line in lines[1:]:
        joined += (" " if joined.endswith((".", ":", ";", ",")) else "; ") + line
    return joined


def fail(tool: str, err: BaseException | str) -> NoReturn:
    """Print ``<tool>: error: <message>`` (one line) and exit with code 2."""
    print(f"{tool}: error: {one_line(err)}", file=sys.stderr)
    sys.exit(EXIT_BAD_INPUT)


def compose_overrides(config_name: str, overrides: Sequence[str], config_dir: Path = CONFIG_DIR):
    """The config Hydra will compose from ``overrides`` (not resolved); Hydra's own errors propagate."""
    from hydra import compose, initialize_config_dir
    from hydra.core.global_hydra import GlobalHydra

    import src.utils.resolvers  # noqa: F401  (the configs' resolvers)

    GlobalHydra.instance().clear()
    try:
        with initialize_config_dir(config_dir=str(config_dir), version_base="1.3"):
            return compose(config_name=config_name, overrides=list(overrides))
    finally:
        GlobalHydra.instance().clear()


def override_error(config_name: str, overrides: Sequence[str], config_dir: Path = CONFIG_DIR) -> str | None:
    """Why Hydra would refuse ``overrides`` for ``config_name``, on one line, or None."""
    from hydra.errors import HydraException
    from omegaconf.errors import OmegaConfBaseException

    try:
        compose_overrides(config_name, overrides, config_dir)
    except (HydraException, OmegaConfBaseException, ValueError) as err:
        return one_line(err)
    return None


def run_hydra_cli(tool: str, config_name: str, main: Callable[[], None], argv: Sequence[str] | None = None,
                  check: Callable[[object], None] | None = None) -> None:
    """Check the command line's overrides (module docstring), then run the ``@hydra.main`` function ``main``.

    ``check(cfg)``: the tool's option checks on the composed config, run here too so that a bad
    value is refused before Hydra's own start-up work (run folders, callbacks); a ``ValueError`` it
    raises becomes the one-line error.
    """
    from hydra.errors import HydraException
    from omegaconf.errors import OmegaConfBaseException

    args = list(sys.argv[1:] if argv is None else argv)
    if not any(a.startswith("-") for a in args):
        try:
            cfg = compose_overrides(config_name, args)
        except (HydraException, OmegaConfBaseException, ValueError) as err:
            fail(tool, err)
        if check is not None:
            try:
                check(cfg)
            except ValueError as err:
                fail(tool, err)
    main()
