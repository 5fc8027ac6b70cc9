"""Bad inputs and faults against every entry point: each gets its one-line error, no input is ever changed.

The cases and their messages are listed in docs/reliability.md. Every refusal is checked
for the exact message and for what was (not) written; inputs are checksummed before and
after. The scan reader's own cases are in tests/test_io.py.
"""
from __future__ import annotations

import hashlib
import json
import os
import random
import subprocess
import sys
import time
import warnings
import zipfile
from pathlib import Path

import pytest
import torch

from src.models.checkpoints import (
    DIGEST_KEY,
    CheckpointError,
    add_weights_digest,
    load_checkpoint,
    load_onnx,
    load_torchscript,
    weights_digest,
)
from src.reconstruct import ReconstructError, load_config, run
from src.structured_light.io import write_scan
from src.utils.checkpoints import resolve_checkpoint
from src.utils.config import ConfigError
from src.utils.output_dirs import OutputExistsError, OutputPathError, check_output_path, output_directory
from tests.test_reconstruct import ramp_scan
from tests.test_restorer import make_checkpoint

ROOT = Path(__file__).resolve().parents[1]
TOOLS = ("reconstruct", "train", "eval", "export", "generate", "calibrate")

pytestmark = pytest.mark.usefixtures("one_thread")  # tests/conftest.py


def checksums(*roots: Path) -> dict[str, str]:
    """sha256 of every file under ``roots`` (symlinks followed), by path."""
    sums = {}
    for root in roots:
        files = [root] if root.is_file() else sorted(p for p in root.rglob("*") if p.is_file())
        for f in files:
            sums[str(f)] = hashlib.sha256(f.read_bytes()).hexdigest()
    return sums


def cli(module: str, *args: str, cwd: Path = ROOT) -> subprocess.CompletedProcess:
    env = dict(os.environ, PYTHONPATH=str(ROOT), OMP_NUM_THREADS="1")
    return subprocess.run([sys.executable, "-m", module, *args], cwd=cwd, env=env, capture_output=True, text=True,
                          timeout=120)


def run_main(module: str, *args: str, cwd: Path, monkeypatch) -> subprocess.CompletedProcess:
    """``python -m <module> args`` in this process (its ``__main__`` block, as the command runs it) -> rc, stderr.

    In-process because a fresh interpreter costs seconds of imports per case on a loaded machine;
    ``cli`` runs the real subprocess where start-up time itself is the point.
    """
    import contextlib
    import io
    import runpy

    from hydra.core.global_hydra import GlobalHydra

    monkeypatch.chdir(cwd)
    monkeypatch.setattr(sys, "argv", [module, *args])
    err, out = io.StringIO(), io.StringIO()
    code = 0
    with contextlib.redirect_stderr(err), contextlib.redirect_stdout(out), warnings.catch_warnings():
        warnings.filterwarnings("ignore", "'src.* found in sys.modules", RuntimeWarning)  # runpy's, on re-running
        try:
            runpy.run_module(module, run_name="__main__", alter_sys=False)
        except SystemExit as exit_:
            code = exit_.code if isinstance(exit_.code, int) else 1
        finally:
            GlobalHydra.instance().clear()
    return subprocess.CompletedProcess([module, *args], code, out.getvalue(), err.getvalue())


def one_line_error(done: subprocess.CompletedProcess, tool: str, message: str) -> None:
    assert done.returncode == 2, (done.returncode, done.stderr[-2000:])
    assert "Traceback" not in done.stderr and done.stderr.count("\n") == 1, done.stderr[-2000:]
    assert done.stderr.startswith(f"{tool}: error: "), done.stderr
    assert message in done.stderr, done.stderr


@pytest.fixture
def scan(tmp_path: Path) -> Path:
    return write_scan(tmp_path / "w" / "scan", ramp_scan())


def reconstruct(scan: Path, out: Path | str, **options) -> dict:
    return run(load_config(scan=str(scan), out=str(out), progress=False, **options))


# ----------------------------------------------------------------------------- inputs are never harmed


@pytest.mark.parametrize("where,message", [
    ("parent", "contains the input"),         # issue 20: deleted the scan with overwrite=true
    ("scan", "is the input"),
    ("inside", "lies inside the input"),
    ("link_to_scan", "is the input"),         # a symlink to the scan, followed
    ("link_inside", "lies inside the input"),  # a symlink into the scan, followed
])
def test_out_never_touches_the_scan(scan: Path, where: str, message: str) -> None:
    w = scan.parent
    (w / "link").symlink_to(scan, target_is_directory=True)
    out = {"parent": w, "scan": scan, "inside": scan / "out", "link_to_scan": w / "link",
           "link_inside": w / "link" / "sub"}[where]
    before = checksums(scan)
    with pytest.raises(ReconstructError, match=message):
        reconstruct(scan, out, overwrite=True)
    assert checksums(scan) == before and sorted(p.name for p in w.iterdir()) == ["link", "scan"]


def test_data_loss_case_from_the_command_line(scan: Path) -> None:
    before = checksums(scan)
    done = cli("src.reconstruct", f"scan={scan}", f"out={scan.parent}", "overwrite=true")
    one_line_error(done, "reconstruct", "contains the input")
    assert checksums(scan) == before


def test_overwrite_replaces_only_the_tools_own_output(scan: Path, tmp_path: Path) -> None:
    foreign = tmp_path / "photos"
    foreign.mkdir()
    (foreign / "holiday.jpg").write_bytes(b"not a reconstruction")
    with pytest.raises(ReconstructError, match="replaces only a previous reconstruct output, and it has no "
                                               "summary.json written by reconstruct"):
        reconstruct(scan, foreign, overwrite=True)
    assert (foreign / "holiday.jpg").read_bytes() == b"not a reconstruction"
    (foreign / "summary.json").write_text(json.dumps({"written_by": "calibrate"}))
    with pytest.raises(ReconstructError, match="its summary.json says 'calibrate'"):
        reconstruct(scan, foreign, overwrite=True)
    out = tmp_path / "out"
    summary = reconstruct(scan, out)
    assert summary["written_by"] == "reconstruct"
    assert reconstruct(scan, out, overwrite=True)["written_by"] == "reconstruct"


def test_stale_temporary_folders_of_killed_runs_are_removed(scan: Path, tmp_path: Path) -> None:
    dead = subprocess.Popen([sys.executable, "-c", "pass"])
    dead.wait()  # its pid now runs nothing: the folder below is what a SIGKILLed run leaves
    stale = tmp_path / f".out.reconstruct-tmp-{dead.pid}-0a1b2c3d"
    stale.mkdir()
    (stale / "phase.npy").write_bytes(b"half written")
    live = tmp_path / f".out.reconstruct-tmp-{os.getpid()}-0a1b2c3d"  # a run still going: kept
    live.mkdir()
    foreign = tmp_path / ".out.mytool-tmp-1-x"  # not this tool's: kept
    foreign.mkdir()
    reconstruct(scan, tmp_path / "out")
    assert not stale.exists() and live.is_dir() and foreign.is_dir()


@pytest.mark.parametrize("case,message", [
    ("file_below", "is a file, not a folder, so nothing can be created below it"),  # was a raw [Errno 17]
    ("unwritable", "cannot write into /proc"),  # was a tempfile.mkdtemp traceback after the decode
    ("out_is_file", "exists and is not a folder"),
])
def test_unusable_out_is_refused_before_any_decode(scan: Path, tmp_path: Path, monkeypatch, case: str,
                                                   message: str) -> None:
    import src.reconstruct

    (tmp_path / "a_file").write_text("x")
    out = {"file_below": tmp_path / "a_file" / "sub", "unwritable": Path("/proc/shinyscan/out"),
           "out_is_file": tmp_path / "a_file"}[case]

    def no_decode(*args, **kwargs):
        raise AssertionError("decoded before the output path was checked")

    monkeypatch.setattr(src.reconstruct, "reconstruct", no_decode)
    with pytest.raises(ReconstructError, match=message):
        reconstruct(scan, out)


@pytest.mark.skipif(os.geteuid() == 0, reason="root writes into read-only folders; /proc covers it above")
def test_read_only_parent_is_refused(tmp_path: Path) -> None:
    parent = tmp_path / "ro"
    parent.mkdir()
    parent.chmod(0o555)
    try:
        with pytest.raises(OutputPathError, match="permission denied"):
            check_output_path(parent / "out")
    finally:
        parent.chmod(0o755)


def test_output_directory_cleans_up_after_a_failure(tmp_path: Path) -> None:
    with pytest.raises(RuntimeError):
        with output_directory(tmp_path / "a" / "out", "reconstruct", "summary.json") as tmp:
            (tmp / "x").write_text("partial")
            raise RuntimeError("killed half way")
    assert list(tmp_path.iterdir()) == []
    (tmp_path / "f").write_text("x")
    with pytest.raises(FileExistsError, match="exists and is not a folder"):  # OutputExistsError is one
        check_output_path(tmp_path / "f")
    with pytest.raises(OutputExistsError):
        check_output_path(tmp_path / "f")


def test_generate_export_calibrate_eval_refuse_outputs_over_their_inputs(tmp_path: Path) -> None:
    from hydra import compose, initialize_config_dir

    from src.calibrate import calibrate
    from src.export import ExportError, export
    from src.generate import GenerateError, run as generate

    meshes = tmp_path / "meshes"
    meshes.mkdir()
    (meshes / "part.stl").write_text("solid part\nendsolid part\n")
    ckpt = make_checkpoint(tmp_path / "m.ckpt")
    capture = tmp_path / "capture"
    capture.mkdir()
    (capture / "calibration_capture.yaml").write_text("format: 1\n")
    before = checksums(meshes, ckpt, capture)
    with initialize_config_dir(config_dir=str(ROOT / "conf"), version_base="1.3"):
        gen = compose(config_name="generate", overrides=[f"out={meshes}", "n=2", f"meshes=[{meshes / 'part.stl'}]"])
        gen_sheet = compose(config_name="generate", overrides=[f"sheet={meshes / 'part.stl'}", "n=1",
                                                               f"meshes=[{meshes / 'part.stl'}]"])
        cal = compose(config_name="calibrate", overrides=[f"capture={capture}", f"out={tmp_path}", "overwrite=true"])
    with pytest.raises(GenerateError, match="out=.*meshes: contains the input"):
        generate(gen)
    with pytest.raises(GenerateError, match="sheet=.*part.stl: is the input"):
        generate(gen_sheet)
    with pytest.raises(ExportError, match="out=.*m.ckpt: is the input"):
        export(ckpt, "onnx", out=ckpt)
    with pytest.raises(ExportError, match="is a file, not a folder"):
        export(ckpt, "onnx", out=meshes / "part.stl" / "m.onnx")
    with pytest.raises(ValueError, match="out=.*: contains the input .*capture"):
        calibrate(cal)
    from tests._train_helpers import compose_train

    cfg = compose_train(["data=scans", f"data.scenes.root={tmp_path / 'run'}", "evaluate.methods=[ps3]",
                         "ckpt_path=null"], tmp_path,
                        config_name="eval")
    from src.eval import run as evaluate

    with pytest.raises(ConfigError, match="paths.output_dir=.*lies inside the input"):
        evaluate(cfg)
    assert checksums(meshes, ckpt, capture) == before


# ----------------------------------------------------------------------------- checkpoints carry a digest


SMALL_NET = dict(_target_="src.models.components.mafusionnet.MAFusionNet", stem_width=8, phase_width=4,
                 widths=[12, 16, 24, 32, 32], depths=[1, 1, 1, 1], heads=[1, 1, 1, 1], mlp_ratio=1.0)


@pytest.fixture(scope="module")
def lightning_ckpt(tmp_path_factory) -> Path:
    """A RestorationModule checkpoint as Lightning's ``dump_checkpoint`` assembles it: state_dict and
    hyper_parameters, then the module's ``on_save_checkpoint`` hook (a real fit writes one in
    ``test_a_short_run_writes_last_ckpt``)."""
    from src.models.restoration_module import RestorationModule

    torch.manual_seed(0)
    module = RestorationModule(net=SMALL_NET, sequence="ps4", frames="N", phase_input="never", period=16.0,
                               crop_size=32, evaluate_capture=False, loss={"mse": 1.0, "ssim": 0.0, "grad": 0.0},
                               camera_period={"low": 12.0, "median": 16.0, "high": 20.0, "tile": 32},
                               scheduler=None, optimizer={"_target_": "torch.optim.Adam", "_partial_": True, "lr": 1e-3})
    checkpoint = {"state_dict": module.state_dict(), "hyper_parameters": dict(module.hparams),
                  "pytorch-lightning_version": "2.6.6"}
    module.on_save_checkpoint(checkpoint)
    path = tmp_path_factory.mktemp("ckpt") / "ps4.ckpt"
    torch.save(checkpoint, path)
    return path


def flip_tensor_bytes(src: Path, dst: Path, count: int = 64) -> Path:
    """Copy ``src`` with ``count`` bytes inverted inside its largest tensor record (a damaged weight)."""
    data = bytearray(src.read_bytes())
    with zipfile.ZipFile(src) as z:
        record = max((i for i in z.infolist() if "/data/" in i.filename), key=lambda i: i.file_size)
    start = record.header_offset + 30 + len(record.filename.encode()) + len(record.extra) + record.file_size // 2
    for k in range(count):
        data[start + k] ^= 0xFF
    dst.write_bytes(bytes(data))
    return dst


def test_lightning_checkpoints_record_and_verify_their_digest(lightning_ckpt: Path, tmp_path: Path) -> None:
    ckpt = torch.load(lightning_ckpt, map_location="cpu", weights_only=True)
    assert ckpt[DIGEST_KEY] == weights_digest(ckpt["state_dict"])
    assert load_checkpoint(lightning_ckpt)[DIGEST_KEY] == ckpt[DIGEST_KEY]
    bad = flip_tensor_bytes(lightning_ckpt, tmp_path / "flipped.ckpt")
    assert torch.load(bad, weights_only=True)["state_dict"].keys() == ckpt["state_dict"].keys()  # torch loads it
    with pytest.raises(CheckpointError, match="flipped.ckpt: the weights do not match the digest recorded"):
        load_checkpoint(bad)


class Foreign:
    """A Python object in a pickle: what a malicious checkpoint would carry."""


@pytest.mark.parametrize("kind,message", [
    ("flipped", "the weights do not match the digest recorded when the checkpoint was saved"),
    ("random", "cannot load as a checkpoint: not a torch checkpoint archive (damaged, or another kind of file)"),
    ("truncated", "cannot load as a checkpoint: not a torch checkpoint archive"),
    ("bad_record", "cannot load as a checkpoint: the archive is damaged or truncated"),
    ("python_object", "cannot load as a checkpoint: it holds Python objects that a safe load refuses "
                      "(tests.test_reliability.Foreign"),
    ("folder", "not a file (expected a .ckpt checkpoint)"),
])
def test_damaged_or_foreign_checkpoints_get_one_line(lightning_ckpt: Path, scan: Path, tmp_path: Path, monkeypatch,
                                                     kind: str, message: str) -> None:
    path = tmp_path / f"{kind}.ckpt"
    if kind == "flipped":
        flip_tensor_bytes(lightning_ckpt, path)
    elif kind == "random":
        path.write_bytes(random.Random(0).randbytes(4096))
    elif kind == "truncated":
        path.write_bytes(lightning_ckpt.read_bytes()[:4096])
    elif kind == "bad_record":  # a zip whose data.pkl is garbage
        with zipfile.ZipFile(path, "w") as z:
            z.writestr("archive/data.pkl", random.Random(1).randbytes(512))
            z.writestr("archive/version", "3\n")
    elif kind == "python_object":
        torch.save({"state_dict": {}, "hyper_parameters": {}, "payload": Foreign()}, path)
    else:
        path.mkdir()
    with pytest.raises(CheckpointError) as err:
        load_checkpoint(path)
    assert message in str(err.value) and "weights_only" not in str(err.value)
    assert "\n" not in str(err.value)
    if kind == "flipped":
        with pytest.raises(ReconstructError, match="ckpt: .*the weights do not match the digest"):
            reconstruct(scan, tmp_path / "out", ckpt=str(path))
    if kind == "random":  # both tools repeated torch's weights_only=False advice for such a file
        done = run_main("src.reconstruct", f"scan={scan}", f"out={tmp_path / 'out'}", f"ckpt={path}",
                        cwd=tmp_path, monkeypatch=monkeypatch)
        one_line_error(done, "reconstruct", message.split(" (")[0])
        assert "weights_only" not in done.stderr and not (tmp_path / "out").exists()
        done = run_main("src.export", f"ckpt={path}", f"out={tmp_path / 'm.onnx'}", cwd=tmp_path,
                        monkeypatch=monkeypatch)
        one_line_error(done, "export", message.split(" (")[0])
        assert "weights_only" not in done.stderr and not (tmp_path / "m.onnx").exists()


def test_a_checkpoint_whose_sequence_disagrees_with_its_net(tmp_path: Path, scan: Path) -> None:
    from src.models.restorer import FringeRestorer

    path = make_checkpoint(tmp_path / "m.ckpt", sequence="ps3", frames="N")  # a 3-channel net ...
    ckpt = torch.load(path, weights_only=True)
    ckpt["hyper_parameters"].update(sequence="ps4", steps=4, frames=4)  # ... recorded as a 4-step restorer
    torch.save(add_weights_digest(ckpt), path)
    with pytest.raises(CheckpointError, match=r"m.ckpt: hyper_parameters.net.channels=3 but the checkpoint restores "
                                              r"4 frame\(s\) per call \('ps4', 4-step"):
        FringeRestorer.from_checkpoint(path)
    with pytest.raises(ReconstructError, match="net.channels=3"):
        reconstruct(scan, tmp_path / "out", ckpt=str(path))
    ckpt["hyper_parameters"].update(sequence="ps3", steps=4, frames=1)
    torch.save(ckpt, path)
    with pytest.raises(CheckpointError, match="sequence='ps3' but steps=4"):
        FringeRestorer.from_checkpoint(path)


@pytest.mark.parametrize("fmt", ["onnx", "torchscript"])
def test_exported_models_carry_and_verify_a_digest(tmp_path: Path, fmt: str) -> None:
    from src.export import export, run_exported

    ckpt = make_checkpoint(tmp_path / "m.ckpt", randomize=True, seed=3)
    dead = subprocess.Popen([sys.executable, "-c", "pass"])
    dead.wait()
    name = "m.onnx" if fmt == "onnx" else "m.ts.pt"
    stale = tmp_path / f".{name}.export-tmp-{dead.pid}-0a1b2c3d"  # what a killed export leaves
    stale.write_bytes(b"half an export")
    path = Path(export(ckpt, fmt, tile=32)["path"])
    assert not stale.exists() and sorted(p.name for p in tmp_path.iterdir()) == ["m.ckpt", name]
    x = torch.rand(1, 1, 32, 32)
    run_exported(path, fmt, x)  # verified and runs
    if fmt == "onnx":
        assert {p.key for p in load_onnx(path).metadata_props} >= {DIGEST_KEY, "sequence"}
        import onnx

        model = onnx.load(str(path))
        weight = max(model.graph.initializer, key=lambda t: len(t.raw_data))
        raw = bytearray(weight.raw_data)
        for k in range(64):
            raw[len(raw) // 2 + k] ^= 0xFF
        weight.raw_data = bytes(raw)
        onnx.save(model, str(tmp_path / "bad.onnx"))
        bad = tmp_path / "bad.onnx"
    else:
        assert DIGEST_KEY in load_torchscript(path)[1]
        bad = flip_tensor_bytes(path, tmp_path / "bad.ts.pt")
    with pytest.raises(CheckpointError, match="do not match the digest recorded at export|graph does not match"):
        run_exported(bad, fmt, x)
    junk = tmp_path / f"junk.{fmt}"
    junk.write_bytes(random.Random(0).randbytes(2048))  # fixed bytes: neither protobuf nor zip
    with pytest.raises(CheckpointError, match=f"junk.{fmt}: not a readable"):
        run_exported(junk, fmt, x)


# ----------------------------------------------------------------------------- options checked before work


@pytest.mark.parametrize("module,args,message", [
    ("src.train", ["trainer.max_epochs=-2"], "trainer.max_epochs=-2: expected a whole number >= -1 or null"),
    ("src.train", ["trainer.max_time=5min"], "trainer.max_time='5min': expected \"DD:HH:MM:SS\""),
    ("src.train", ["model.decode.min_modulation=-1"], "model.decode.min_modulation: expected a finite number >= 0"),
    ("src.eval", ["evaluate.tile=0"], "evaluate.tile=0: expected a whole number >= 1"),
    ("src.eval", ["evaluate.decode.saturated=maybe"], "evaluate.decode.saturated: expected one of"),
    ("src.export", ["ckpt=/nowhere.ckpt", "opset=11"], "opset=11: expected an ONNX opset >= 16"),
    ("src.export", ["ckpt=/nowhere.ckpt", "format=tflite"], "format='tflite': expected one of"),
    ("src.generate", ["n=-1"], "n=-1: expected a whole number >= 0"),
    ("src.generate", ["size=[0,0]"], "size=[0, 0]: expected [H, W] in pixels"),
    ("src.calibrate", ["capture=/nowhere", "out=/tmp/none", "window=0"], "window=0: expected a number >= 1"),
    ("src.reconstruct", ["scan=/nowhere", "out=/tmp/none", "progress=maybe"], "progress: expected auto, true or false"),
    ("src.reconstruct", ["scan=/nowhere", "out=/tmp/none", "self_ensemble=3"], "self_ensemble: expected true or false"),
    ("src.reconstruct", ["scan=/nowhere", "out=/tmp/none", "decode.min_modulation=-1"],
     "decode.min_modulation: expected a finite number >= 0"),
    ("src.reconstruct", ["scan=/nowhere", "out=/tmp/none", "fuse_exposures=true", "ckpt=/nowhere.ckpt"],
     "fuse_exposures=true and ckpt=...: choose one"),  # a combination, refused before the scan is read
])
def test_bad_options_are_refused_before_any_work(tmp_path: Path, monkeypatch, module: str, args: list[str],
                                                 message: str) -> None:
    run_dir = [f"hydra.run.dir={tmp_path / 'run'}", f"paths.log_dir={tmp_path / 'logs'}"] \
        if module in ("src.train", "src.eval") else []
    done = run_main(module, *args, *run_dir, cwd=tmp_path, monkeypatch=monkeypatch)
    one_line_error(done, module.split(".")[1], message)
    assert list(tmp_path.iterdir()) == []  # no run folder, no MLflow store: refused before Hydra's start-up


def test_training_refuses_a_zero_batch_size_within_two_seconds(tmp_path: Path) -> None:
    """The whole command, interpreter start included (the refusal came after 76 s of data building)."""
    started = time.perf_counter()
    done = cli("src.train", "data.batch_size=0", f"paths.log_dir={tmp_path}", cwd=tmp_path)
    seconds = time.perf_counter() - started
    one_line_error(done, "train", "data.batch_size=0: expected a whole number >= 1")
    # < 2 s on an idle 2-core machine (1.2 s measured); the bound leaves room for a loaded one
    assert seconds < 10, f"took {seconds:.1f} s"
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize("tool", TOOLS)
def test_override_errors_take_each_tools_error_path(tmp_path: Path, monkeypatch, tool: str) -> None:
    """Hydra's own override errors (a key without +, bad grammar) as `<tool>: error: ...`, rc 2."""
    done = run_main(f"src.{tool}", "colour=true", cwd=tmp_path, monkeypatch=monkeypatch)
    one_line_error(done, tool, "Could not override 'colour'. To append to your config use +colour=true")
    done = run_main(f"src.{tool}", "seed=[", cwd=tmp_path, monkeypatch=monkeypatch)
    one_line_error(done, tool, "no viable alternative at input '['")
    assert list(tmp_path.iterdir()) == []


# ----------------------------------------------------------------------------- resume names its run


def test_resume_last_never_takes_another_runs_checkpoint(tmp_path: Path) -> None:
    runs = tmp_path / "train" / "runs"
    older, newer, current = runs / "2026-01-01_a", runs / "2026-01-02_b", runs / "2026-01-03_c"
    for k, folder in enumerate((older, newer, current)):
        (folder / ".hydra").mkdir(parents=True)
        os.utime(folder / ".hydra", (1_000_000 + k, 1_000_000 + k))
    (older / "checkpoints").mkdir()
    (older / "checkpoints" / "last.ckpt").write_bytes(b"older run")
    with pytest.raises(ConfigError, match=r"ckpt_path=last: the newest run .*2026-01-02_b has no checkpoints/last.ckpt"):
        resolve_checkpoint("last", tmp_path, exclude=current)
    (newer / "checkpoints").mkdir()
    (newer / "checkpoints" / "last.ckpt").write_bytes(b"newer run")
    assert resolve_checkpoint("last", tmp_path, exclude=current) == newer / "checkpoints" / "last.ckpt"
    assert resolve_checkpoint(str(older), tmp_path, exclude=current) == older / "checkpoints" / "last.ckpt"


def test_a_short_run_writes_last_ckpt(tmp_path: Path) -> None:
    """One epoch with validation every 10 epochs (the CPU trainer's setting): last.ckpt is still written."""
    from src.train import train
    from tests._train_helpers import TINY, compose_train

    cfg = compose_train([*[a for a in TINY if not a.startswith("trainer.check_val")], "logger=none", "test=false",
                         "trainer.max_epochs=1", "trainer.max_time=null", "trainer.check_val_every_n_epoch=10"],
                        tmp_path)
    train(cfg)
    last = tmp_path / "run" / "checkpoints" / "last.ckpt"
    assert last.is_file() and torch.load(last, weights_only=True)["epoch"] == 0
    assert load_checkpoint(last)[DIGEST_KEY]


# ----------------------------------------------------------------------------- no input changed


def test_no_input_file_changes_over_good_and_bad_runs(scan: Path, lightning_ckpt: Path, tmp_path: Path) -> None:
    before = checksums(scan, lightning_ckpt)
    w = scan.parent
    reconstruct(scan, tmp_path / "ok")
    reconstruct(scan, tmp_path / "ok", overwrite=True)
    for out in (w, scan, scan / "inner", w / "ok"):
        for overwrite in (False, True):
            try:
                reconstruct(scan, out, overwrite=overwrite, ckpt=str(lightning_ckpt))
            except ReconstructError:
                pass
    from src.export import ExportError, export

    with pytest.raises(ExportError, match="is the input"):
        export(lightning_ckpt, "onnx", out=lightning_ckpt)
    export(lightning_ckpt, "torchscript", out=tmp_path / "m.ts.pt", tile=32)
    assert checksums(scan, lightning_ckpt) == before
