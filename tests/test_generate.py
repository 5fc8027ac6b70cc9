"""python -m src.generate: resumable atomic shards, scan export, contact sheet, clear errors."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import torch
from hydra import compose, initialize_config_dir

from src.generate import CONFIG_DIR, GenerateError, run
from src.simulate.dataset import SyntheticFringeDataset
from src.simulate.shards import ShardDataset, ShardError, write_shards
from src.structured_light.io import read_scan

ROOT = Path(__file__).resolve().parent.parent


def _cfg(*overrides: str):
    with initialize_config_dir(config_dir=CONFIG_DIR, version_base="1.3"):
        return compose("generate", overrides=["realism=0", "size=[32,32]", *overrides])


def _quiet(*_):
    pass


def test_shards_round_trip_and_resume_only_what_is_missing(tmp_path):
    ds = SyntheticFringeDataset("val", seed=2, size=(32, 32), n=5)
    write_shards(tmp_path, [ds], shard_size=2, log=_quiet)
    manifest = json.loads((tmp_path / "manifest.json").read_text())
    assert [e["count"] for e in manifest["shards"]["val"]] == [2, 2, 1]
    back = ShardDataset(tmp_path, "val")
    assert len(back) == 5
    fresh, stored = ds[3], back[3]
    for key in ("shiny/ps4", "diffuse/gray", "bracket/ps4", "npr", "truth/mask"):
        assert torch.equal(fresh[key], stored[key]), key
    assert torch.equal(fresh["truth/phase"].isnan(), stored["truth/phase"].isnan())

    files = sorted((tmp_path / "val").glob("shard_*.pt"))
    before = {p.name: p.stat().st_mtime_ns for p in files}
    files[1].write_bytes(files[1].read_bytes()[:100])  # a corrupt shard
    (tmp_path / "val" / ".shard_00002.pt.abc.tmp").write_bytes(b"torn")  # left by a killed run
    lines = []
    write_shards(tmp_path, [ds], shard_size=2, log=lines.append)
    assert "1 rendered, 2 already complete" in lines[0]
    assert not list((tmp_path / "val").glob(".*.tmp"))
    after = {p.name: p.stat().st_mtime_ns for p in sorted((tmp_path / "val").glob("shard_*.pt"))}
    assert after["shard_00000.pt"] == before["shard_00000.pt"] and after["shard_00002.pt"] == before["shard_00002.pt"]
    assert torch.equal(ShardDataset(tmp_path, "val")[2]["shiny/ps3"], ds[2]["shiny/ps3"])


def test_shards_refuse_another_dataset_and_detect_corruption(tmp_path):
    ds = SyntheticFringeDataset("test", seed=0, size=(32, 32), n=2)
    write_shards(tmp_path, [ds], shard_size=2, log=_quiet)
    other = SyntheticFringeDataset("test", seed=1, size=(32, 32), n=2)
    with pytest.raises(ShardError, match="another dataset"):
        write_shards(tmp_path, [other], shard_size=2, log=_quiet)
    shard = tmp_path / "test" / "shard_00000.pt"
    data = bytearray(shard.read_bytes())
    data[-20] ^= 0xFF
    shard.write_bytes(bytes(data))
    with pytest.raises(ShardError, match="checksum mismatch"):
        ShardDataset(tmp_path, "test")[0]
    with pytest.raises(ShardError, match="no shards"):
        ShardDataset(tmp_path, "train")
    (tmp_path / "stranger").mkdir()
    (tmp_path / "stranger" / "x.txt").write_text("x")
    with pytest.raises(ShardError, match="no manifest.json"):
        write_shards(tmp_path / "stranger", [ds], log=_quiet)


def test_shards_refuse_to_resume_under_another_noise_stream(tmp_path):
    """Noisy bytes depend on which stage draws the noise: a folder never mixes two."""
    from src.simulate import sensor
    from src.utils.kernels import KERNELS

    if not KERNELS["sensor"].built:
        pytest.skip("needs both image stages: the compiled one is not built")
    ds = SyntheticFringeDataset("test", seed=0, size=(32, 32), n=2)
    manifest = write_shards(tmp_path, [ds], shard_size=1, log=_quiet)
    assert manifest["settings"]["noise_stream"] == ds.renderer.noise_stream
    previous = sensor.set_native_sensor(not sensor.native_available())
    try:
        with pytest.raises(ShardError, match="noise stream"):
            write_shards(tmp_path, [SyntheticFringeDataset("test", seed=0, size=(32, 32), n=2)], shard_size=1, log=_quiet)
    finally:
        sensor.set_native_sensor(previous)


def test_a_killed_generation_resumes_without_redoing_finished_shards(tmp_path):
    out = tmp_path / "data"
    args = [sys.executable, "-m", "src.generate", f"out={out}", "n=16", "split=train", "size=[48,48]",
            "shard_size=1", "render_batch=1", "realism=0", "threads=1"]
    proc = subprocess.Popen(args, cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    manifest = out / "manifest.json"
    deadline = time.time() + 60
    listed = 0
    while time.time() < deadline and proc.poll() is None:
        if manifest.is_file():
            try:
                listed = len(json.loads(manifest.read_text())["shards"].get("train", []))
            except (json.JSONDecodeError, KeyError):
                listed = 0
            if listed >= 2:
                break
        time.sleep(0.01)
    assert proc.poll() is None, "generation finished before it could be killed: " + proc.stderr.read().decode()
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    proc.stderr.close()
    done = json.loads(manifest.read_text())["shards"]["train"]
    assert 2 <= len(done) < 16
    stamps = {e["file"]: (out / e["file"]).stat().st_mtime_ns for e in done}
    lines = []
    ds = SyntheticFringeDataset("train", seed=0, size=(48, 48), n=16)
    write_shards(out, [ds], shard_size=1, render_batch=1, log=lines.append)
    assert f"{len(done)} already complete" in lines[0] or f"{len(done) + 1} already complete" in lines[0]
    assert all((out / f).stat().st_mtime_ns == t for f, t in stamps.items())
    assert not list(out.glob("*/.*.tmp"))
    back = ShardDataset(out, "train")  # every checksum verified on load
    assert len(back) == 16
    assert torch.equal(back[15]["shiny/ps12"], ds[15]["shiny/ps12"])


def test_scan_export_writes_readable_scan_pairs_with_truth(tmp_path):
    run(_cfg(f"scans={tmp_path / 'scans'}", "n=2", "split=test", "seed=0"))
    folders = sorted((tmp_path / "scans").iterdir())
    assert [f.name.split("_")[-1] for f in folders] == ["diffuse", "shiny", "diffuse", "shiny"]
    shiny = read_scan(next(f for f in folders if f.name.endswith("_shiny")))
    diffuse = read_scan(next(f for f in folders if f.name.endswith("_diffuse")))
    assert set(shiny.phase_shift) == {"ps3", "ps4", "ps12"} and shiny.bits == 5
    assert shiny.gray_inverse is not None and shiny.complementary is not None and shiny.white is not None
    assert [e.time for e in shiny.exposures] == [0.1, 4.0] and not diffuse.exposures
    assert set(shiny.truth) == {"phase", "depth", "mask"} and shiny.calibration is not None
    ds = SyntheticFringeDataset("test", seed=0, size=(32, 32), n=2)
    assert torch.equal(shiny.phase_shift["ps4"], ds[0]["shiny/ps4"])
    # a rerun keeps what is there
    stamp = folders[0].stat().st_mtime_ns
    run(_cfg(f"scans={tmp_path / 'scans'}", "n=2", "split=test", "seed=0"))
    assert folders[0].stat().st_mtime_ns == stamp


def test_contact_sheet_is_a_png_and_is_never_overwritten(tmp_path):
    path = tmp_path / "sheet.png"
    run(_cfg(f"sheet={path}", "n=2"))
    assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    with pytest.raises(FileExistsError, match="exists"):
        run(_cfg(f"sheet={path}", "n=2"))


def test_bad_arguments_are_clear_errors(tmp_path):
    with pytest.raises(GenerateError, match="n >= 1"):
        run(_cfg(f"scans={tmp_path}", "n=0"))
    with pytest.raises(ValueError, match="exposure time must be > 0"):
        run(_cfg("n=0", "simulate.camera.exposure=0"))
    from src.simulate.seeding import SplitError

    with pytest.raises(SplitError, match="unknown"):
        run(_cfg("n=1", "split=holdout", f"out={tmp_path / 'x'}"))
    proc = subprocess.run([sys.executable, "-m", "src.generate", "n=0", "realism=0", "simulate.camera.exposure=-1"],
                          cwd=ROOT, capture_output=True, text=True)
    assert proc.returncode == 2 and "simulator.camera.exposure" in proc.stderr and "Traceback" not in proc.stderr
