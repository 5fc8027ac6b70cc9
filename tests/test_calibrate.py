"""Camera-projector calibration on simulated board captures with a known rig."""
import json
import shutil
from pathlib import Path

import numpy as np
import pytest
import torch
import yaml
from hydra import compose, initialize_config_dir

from src.calibration import Board, CaptureError, read_capture
from src.calibration import render
from src.calibration.corners import detect_features, projector_coordinate_map, projector_features
from src.calibrate import calibrate
from src.structured_light import geometry
from src.structured_light.io import read_calibration

ROOT = Path(__file__).resolve().parents[1]


pytestmark = pytest.mark.usefixtures("one_thread")  # tests/conftest.py


@pytest.fixture(scope="module")
def rig():
    return render.default_rig(camera_size=(512, 400))  # modest size: test speed


@pytest.fixture(scope="module")
def capture_dir(tmp_path_factory, rig):
    """6 poses of a 9x6 checkerboard, mild noise, 8-bit, ps4 + 5-bit Gray + complementary."""
    torch.set_num_threads(1)
    board = Board()
    poses = render.sample_poses(rig, board, 6, seed=0)
    out = tmp_path_factory.mktemp("calib") / "capture"
    return render.write_capture(out, rig, board, poses, render.CaptureSpec(noise=0.002, inverse=False), seed=0)


def _true_features(rig, board, R_b, t_b):
    obj = torch.from_numpy(board.object_points()).double()
    return geometry.project(rig.camera, obj @ R_b.T + t_b).numpy(), \
        geometry.project(rig.projector, obj @ R_b.T + t_b, rig.R, rig.T).numpy()


def _rms(a, b):
    return float(np.sqrt(((a - b) ** 2).sum(1).mean()))


def test_board_object_points_and_albedo():
    board = Board(cols=4, rows=3, spacing=10.0)
    pts = board.object_points()
    assert pts.shape == (12, 3) and pts.dtype == np.float32
    assert np.allclose(pts[1], [10, 0, 0]) and np.allclose(pts[4], [0, 10, 0])  # cols vary fastest
    u = torch.tensor([5.0, 15.0, -50.0, 5.0])
    v = torch.tensor([5.0, 5.0, 0.0, -5.0])
    a = board.albedo(u, v)
    assert a[0] == board.dark and a[1] == board.light and a[2] == 0 and a[3] == board.light
    # blurred edges are symmetric: a corner is a saddle at exactly the mid albedo
    assert torch.isclose(board.albedo(torch.tensor([10.0]), torch.tensor([10.0]), blur=1.0),
                         torch.tensor([(board.dark + board.light) / 2]))


def test_board_from_dict_errors():
    with pytest.raises(ValueError, match="kind"):
        Board.from_dict({"kind": "charuco", "cols": 5, "rows": 4, "spacing": 10})
    with pytest.raises(ValueError, match="missing key 'spacing'"):
        Board.from_dict({"kind": "checkerboard", "cols": 5, "rows": 4})


@pytest.mark.parametrize("board,tol", [(Board(), 0.1), (Board(kind="circles", cols=7, rows=5, spacing=25.0), 0.2)],
                         ids=["checkerboard", "circles"])
def test_features_in_camera_and_projector(rig, board, tol):
    """Camera features from the white image, projector features from the
    decoded phase, both against the rendered truth (circle centres carry the
    known perspective bias of ellipse centres, ~0.05 camera px here, which the
    finer projector magnifies; hence the looser tolerance)."""
    (R_b, t_b), = render.sample_poses(rig, board, 1, seed=3)
    views = render.BoardRenderer(rig, board, render.CaptureSpec(noise=0.002)).render(R_b, t_b)
    true_cam, true_proj = _true_features(rig, board, R_b, t_b)
    cam = detect_features(views["x"]["white"], board)
    assert cam is not None
    # the detector may list a symmetric grid from the other end: match to the truth
    order = np.argmin(((cam[:, None] - true_cam[None]) ** 2).sum(-1), 1)
    assert _rms(cam, true_cam[order]) < tol / 2
    scans = {}
    for axis in ("x", "y"):
        v = views[axis]
        scans[axis] = render._as_scan(v, rig, axis, render.CaptureSpec())
    px = projector_coordinate_map(scans["x"])
    py = projector_coordinate_map(scans["y"])
    proj, ok = projector_features(cam, px, py)
    assert ok.all()
    assert _rms(proj, true_proj[order]) < tol


def test_calibrate_recovers_known_rig(capture_dir, tmp_path):
    """conf/calibrate.yaml + the CLI's function (the hydra main only wraps it)."""
    out = tmp_path / "calib_out"
    with initialize_config_dir(config_dir=str(ROOT / "conf"), version_base="1.3"):
        cfg = compose(config_name="calibrate", overrides=[f"capture={capture_dir}", f"out={out}"])
    calibrate(cfg)
    report = json.loads((out / "calibration_report.json").read_text())
    rms = report["reprojection_rms_px"]
    assert rms["camera"] <= 0.2 and rms["projector"] <= 0.2 and rms["stereo"] <= 0.2, rms
    assert set(report["per_pose_rms_px"]) == {f"pose_{k:02d}" for k in range(6)}
    truth = report["against_truth"]
    assert truth["baseline_rel_error"] <= 0.005, truth
    assert truth["rotation_error_deg"] < 0.1
    assert truth["camera_focal_rel_error"] < 0.005 and truth["projector_focal_rel_error"] < 0.005
    # calibration.yaml is what the scan reader accepts, in the conventions of docs/scan_format.md
    est = read_calibration(out / "calibration.yaml")
    known = read_calibration(capture_dir / "truth" / "calibration.yaml")
    assert torch.allclose(est.T, known.T, atol=0.005 * known.T.norm())
    assert est.camera.size == known.camera.size and est.projector.size == known.projector.size
    assert "reprojection RMS" in (out / "calibration.yaml").read_text().splitlines()[1]
    # outputs are never overwritten
    with pytest.raises(FileExistsError):
        calibrate({"capture": str(capture_dir), "out": str(out)})


def test_capture_errors(capture_dir, tmp_path):
    with pytest.raises(CaptureError, match="calibration_capture.yaml"):
        read_capture(tmp_path)
    broken = tmp_path / "broken"
    shutil.copytree(capture_dir, broken)
    shutil.rmtree(broken / "pose_02" / "y")
    with pytest.raises(CaptureError, match=r"pose_02.*y"):
        read_capture(broken)
    # a board that is not the one in the images: clear error naming the board
    wrong = tmp_path / "wrong"
    shutil.copytree(capture_dir, wrong)
    meta = yaml.safe_load((wrong / "calibration_capture.yaml").read_text())
    meta["board"]["cols"] = 5
    meta["board"]["rows"] = 11
    (wrong / "calibration_capture.yaml").write_text(yaml.safe_dump(meta))
    with pytest.raises(ValueError, match=r"checkerboard 5x11\) found in only 0 pose"):
        calibrate({"capture": str(wrong), "out": str(tmp_path / "o")})
    assert not (tmp_path / "o").exists()
