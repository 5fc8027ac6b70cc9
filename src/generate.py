"""Generate digital-twin data: training shards, scan folders, a contact sheet; print the realism check.

    python -m src.generate n=1000 out=data/synthetic            # shards, 70/20/10 train/val/test
    python -m src.generate scans=DIR n=8 split=test seed=0       # DIR/<name>_shiny/, DIR/<name>_diffuse/
    python -m src.generate sheet=sheet.png n=6                   # what the network trains on
    python -m src.generate n=0 realism=48                        # only the realism check
    python -m src.generate renderer=pathtraced scans=DIR n=8 split=test seed=0   # Mitsuba 3 scans
    python -m src.generate renderer=pathtraced suite=validation  # the cached path-traced test suite
    python -m src.generate suite=rigs                            # the cached twin suite at other rigs / sizes

Shards are resumable and atomic (``src/simulate/shards.py``); scan folders
follow docs/scan_format.md with truth and calibration. Bad input is a
one-line message and exit code 2. Settings: conf/generate.yaml and
conf/simulate/default.yaml; documentation: docs/simulate.md.
"""

from __future__ import annotations

import time
from pathlib import Path

import hydra
import torch
from omegaconf import DictConfig, OmegaConf

from src.simulate.config import ConfigError, SimConfig
from src.simulate.dataset import SyntheticFringeDataset
from src.simulate.mesh import MeshError
from src.simulate.realism import format_report, realism_report
from src.simulate.seeding import SceneIndex, SplitError
from src.simulate.shards import ShardError
from src.simulate.suites import SuiteError
from src.utils.cli import fail, run_hydra_cli
from src.utils.numbers import is_int
from src.utils.output_dirs import OutputPathError, check_output_path

CONFIG_DIR = str(Path(__file__).resolve().parent.parent / "conf")


class GenerateError(ValueError):
    """Bad generate arguments."""


def _datasets(cfg: DictConfig, sim: SimConfig, n: int) -> list[SyntheticFringeDataset]:
    kwargs = dict(seed=int(cfg.seed), size=tuple(cfg.size), config=sim, device=cfg.device,
                  meshes=list(cfg.meshes) or None, mesh_pose=cfg.mesh_pose, noise=bool(cfg.noise))
    if cfg.split != "all":
        return [SyntheticFringeDataset(split=cfg.split, n=n, **kwargs)]
    index = SceneIndex()
    counts = {name: round(n * frac) for name, frac in index.fractions.items()}
    return [SyntheticFringeDataset(split=name, n=count, **kwargs) for name, count in counts.items() if count > 0]


def data_split_suite(name: str, spec: dict) -> dict:
    """The suite spec of ``{root, from_data: NAME}``: the test split of the data module
    conf/data/NAME.yaml (its scene count, size, seed, split fractions and split seed) as one part of
    explicit scene ids, so its scan folders show the scenes ``src.eval`` and the main job test on."""
    from src.data.split import split_by_scene

    if set(spec) != {"root", "from_data"}:
        raise GenerateError(f"suites.{name}: a from_data suite takes root and from_data only, got {sorted(spec)}")
    path = Path(CONFIG_DIR) / "data" / f"{spec['from_data']}.yaml"
    if not path.is_file():
        raise GenerateError(f"suites.{name}.from_data={spec['from_data']}: no {path}")
    data = OmegaConf.load(path)
    target = OmegaConf.select(data, "scenes._target_", default=None)
    if target != "src.data.synthetic.SyntheticScenes":
        raise GenerateError(f"suites.{name}.from_data: {path} renders no twin scenes (scenes._target_={target})")
    n, size, seed = int(data.scenes.n), [int(v) for v in data.scenes.size], int(data.scenes.seed)
    split = OmegaConf.to_container(data.split) if data.get("split") is not None else None
    scenes = split_by_scene(list(range(n)), split or (0.7, 0.2, 0.1), int(data.get("split_seed", 0)))["test"]
    if not scenes:
        raise GenerateError(f"suites.{name}: the test split of {path} is empty")
    return {"root": spec["root"], "split": "test", "seed": seed, "scenes": scenes,
            "parts": [{"size": size, "n": len(scenes)}]}


def realism(cfg: DictConfig, sim: SimConfig, scenes: int) -> dict:
    """The realism check on the first ``scenes`` test scenes at the configured size (printed)."""
    ds = SyntheticFringeDataset("test", int(cfg.seed), tuple(cfg.size), scenes, config=sim, device=cfg.device,
                                noise=bool(cfg.noise))
    batches = (ds.render_batch(range(a, min(scenes, a + 4))) for a in range(0, scenes, 4))
    report = realism_report(batches, ds.period, sim.sequence.steps, sim.sequence.min_modulation)
    print(format_report(report))
    return report


def _integer(cfg: DictConfig, key: str, low: int) -> None:
    value = cfg[key]
    if not is_int(value) or value < low:
        raise GenerateError(f"{key}={value!r}: expected a whole number >= {low}")


def check_options(cfg: DictConfig) -> None:
    """Every option and the output path of the chosen mode, before anything is rendered."""
    for key, low in (("n", 0), ("seed", 0), ("shard_size", 1), ("render_batch", 1), ("realism", 0)):
        _integer(cfg, key, low)
    size = cfg["size"]
    if not OmegaConf.is_list(size) or len(size) != 2 or any(not is_int(v) or v < 8 for v in size):
        raise GenerateError(f"size={size!r}: expected [H, W] in pixels, each >= 8")
    if cfg.mesh_pose not in ("random", "as_is"):
        raise GenerateError(f"mesh_pose={cfg.mesh_pose!r}: expected random or as_is")
    if cfg.threads is not None:
        _integer(cfg, "threads", 1)
    if cfg.scans is not None and cfg.sheet is not None:
        raise GenerateError("scans= and sheet= are separate modes; give one of them")
    meshes = [str(m) for m in cfg.meshes]
    try:
        if cfg.sheet is not None:
            check_output_path(str(cfg.sheet), meshes, key="sheet", folder=False)
        elif cfg.scans is not None:
            check_output_path(str(cfg.scans), meshes, key="scans")
        elif int(cfg.n) > 0:
            check_output_path(str(cfg.out), meshes, key="out")
    except OutputPathError as err:
        raise GenerateError(str(err)) from None


def run(cfg: DictConfig) -> None:
    """Everything ``main`` does, raising instead of exiting."""
    if cfg.threads is not None:
        torch.set_num_threads(int(cfg.threads))
    sim = SimConfig.from_dict(OmegaConf.to_container(cfg.simulate, resolve=True))
    check_options(cfg)
    if cfg.renderer == "pathtraced":
        from src.simulate.pathtraced.cli import run_pathtraced

        return run_pathtraced(OmegaConf.to_container(cfg, resolve=True), sim)
    if cfg.renderer != "fast":
        raise GenerateError(f"renderer={cfg.renderer}: expected fast or pathtraced")
    if cfg.suite is not None:
        if cfg.scans is not None or cfg.sheet is not None:
            raise GenerateError("suite= and scans= / sheet= are separate modes; give one of them")
        from src.simulate.suites import TwinSuiteRenderer, build_suite

        suites = OmegaConf.to_container(cfg.suites, resolve=True) if cfg.get("suites") is not None else {}
        suites = {name: data_split_suite(name, spec) if "from_data" in spec else spec for name, spec in suites.items()}
        build_suite(str(cfg.suite), suites, TwinSuiteRenderer(sim, bool(cfg.noise), str(cfg.device)), sim, "suites")
        return
    n = int(cfg.n)
    start = time.perf_counter()
    if cfg.sheet is not None:
        from src.simulate.sheet import contact_sheet

        ds = SyntheticFringeDataset(split="test" if cfg.split == "all" else cfg.split, n=max(n, 1), seed=int(cfg.seed),
                                    size=tuple(cfg.size), config=sim, device=cfg.device, meshes=list(cfg.meshes) or None,
                                    mesh_pose=cfg.mesh_pose, noise=bool(cfg.noise))
        print(f"contact sheet: {contact_sheet(ds, cfg.sheet, n=max(n, 1))}")
    elif cfg.scans is not None:
        from src.simulate.export import export_scans

        if n == 0:
            raise GenerateError("scans=DIR needs n >= 1 scenes")
        for ds in _datasets(cfg, sim, n):
            print(f"exporting {len(ds)} {ds.split} scene(s) to {cfg.scans}")
            export_scans(ds, cfg.scans)
    elif n > 0:
        from src.simulate.shards import write_shards

        datasets = _datasets(cfg, sim, n)
        print(f"rendering {sum(len(d) for d in datasets)} samples into {cfg.out} "
              f"({', '.join(f'{d.split} {len(d)}' for d in datasets)})")
        write_shards(cfg.out, datasets, shard_size=int(cfg.shard_size), render_batch=int(cfg.render_batch))
    if n > 0:
        print(f"done in {time.perf_counter() - start:.1f} s")
    if int(cfg.realism) > 0:
        realism(cfg, sim, int(cfg.realism))


@hydra.main(config_path=CONFIG_DIR, config_name="generate", version_base="1.3")
def main(cfg: DictConfig) -> None:
    try:
        run(cfg)
    except (ConfigError, SplitError, MeshError, ShardError, SuiteError, GenerateError, FileExistsError, ValueError) as err:
        fail("generate", err)


if __name__ == "__main__":
    run_hydra_cli("generate", "generate", main)
