"""Geometry: lens model against OpenCV, triangulation of known surfaces, validation."""

import math

import cv2
import numpy as np
import pytest
import torch

from src.structured_light import (
    PinholeModel,
    Rig,
    camera_rays,
    complementary_intensity,
    decode_sequence,
    depth_map,
    distort,
    gray_code_intensity,
    phase_shift_intensity,
    point_cloud,
    project,
    projector_coordinate,
    triangulate,
    undistort,
)

CAM_DIST = [-0.21, 0.09, 1.2e-3, -8e-4, -0.02]
PROJ_DIST = [0.08, -0.05, -6e-4, 9e-4, 0.01]


def rot_y(deg: float) -> torch.Tensor:
    a = math.radians(deg)
    return torch.tensor([[math.cos(a), 0, math.sin(a)], [0, 1, 0], [-math.sin(a), 0, math.cos(a)]], dtype=torch.float64)


def rot_x(deg: float) -> torch.Tensor:
    a = math.radians(deg)
    return torch.tensor([[1, 0, 0], [0, math.cos(a), -math.sin(a)], [0, math.sin(a), math.cos(a)]], dtype=torch.float64)


def make_rig(w=96, h=72, cam_dist=CAM_DIST, proj_dist=PROJ_DIST, baseline="x") -> Rig:
    """Projector 120 mm beside (baseline "x") or above ("y") the camera, verging on z ~ 500."""
    camera = PinholeModel(torch.tensor([[110.0, 0.0, 47.2], [0, 108.0, 36.1], [0, 0, 1]]), torch.tensor(cam_dist), (w, h), "camera")
    projector = PinholeModel(torch.tensor([[150.0, 0, 64.5], [0, 151.0, 36.0], [0, 0, 1]]), torch.tensor(proj_dist), (128, 72), "projector")
    if baseline == "x":
        R = rot_y(14.0) @ rot_x(2.0)
        centre = torch.tensor([120.0, 8.0, -5.0], dtype=torch.float64)  # projector centre, camera frame
    else:
        R = rot_x(-14.0) @ rot_y(2.0)
        centre = torch.tensor([8.0, 120.0, -5.0], dtype=torch.float64)
    return Rig(camera, projector, R, -R @ centre)


def surface_points(rays: torch.Tensor) -> torch.Tensor:
    """First hit of each ray (z = 1 directions) on a tilted plane with a sphere in front."""
    d = rays
    # Plane n . X = c
    n = torch.tensor([0.2, -0.1, 1.0], dtype=torch.float64)
    t_plane = 520.0 / (d @ n)
    # Sphere |X - c|^2 = r^2, nearest root.
    centre, r = torch.tensor([-20.0, 10.0, 430.0], dtype=torch.float64), 70.0
    b = d @ centre
    dd = (d * d).sum(-1)
    disc = b * b - dd * ((centre * centre).sum() - r * r)
    t_sphere = (b - disc.clamp(min=0).sqrt()) / dd
    t = torch.where(disc > 0, torch.minimum(t_sphere, t_plane), t_plane)
    return t[..., None] * d


def test_project_and_distort_match_opencv():
    rig = make_rig()
    X = torch.randn(200, 3, dtype=torch.float64) * torch.tensor([80.0, 60.0, 20.0]) + torch.tensor([0, 0, 400.0])
    for model, R, T in [(rig.camera, None, None), (rig.projector, rig.R, rig.T)]:
        rvec = cv2.Rodrigues((R if R is not None else torch.eye(3, dtype=torch.float64)).numpy())[0]
        tvec = (T if T is not None else torch.zeros(3, dtype=torch.float64)).numpy()
        ref, _ = cv2.projectPoints(X.numpy(), rvec, tvec, model.K.numpy(), model.dist.numpy())
        np.testing.assert_allclose(project(model, X, R, T).numpy(), ref[:, 0], atol=1e-9)
        xy = X[:, :2] / X[:, 2:]
        np.testing.assert_allclose(distort(model, xy).numpy(), cv2.projectPoints(X.numpy(), np.zeros(3), np.zeros(3), model.K.numpy(), model.dist.numpy())[0][:, 0], atol=1e-9)


def test_undistort_inverts_distort_and_matches_opencv():
    rig = make_rig()
    cam = rig.camera
    xy = (torch.rand(500, 2, dtype=torch.float64) - 0.5) * torch.tensor([0.8, 0.6])
    uv = distort(cam, xy)
    torch.testing.assert_close(undistort(cam, uv), xy, atol=1e-12, rtol=0)
    crit = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 200, 1e-14)
    ref = cv2.undistortPoints(uv.numpy()[:, None], cam.K.numpy(), cam.dist.numpy(), criteria=crit)[:, 0]
    np.testing.assert_allclose(undistort(cam, uv).numpy(), ref, atol=1e-8)
    # A skewed K (which OpenCV's point functions ignore) still round-trips exactly.
    skewed = PinholeModel(cam.K + torch.tensor([[0, 0.7, 0], [0, 0, 0], [0, 0, 0]], dtype=torch.float64), cam.dist, cam.size)
    torch.testing.assert_close(undistort(skewed, distort(skewed, xy)), xy, atol=1e-12, rtol=0)
    # No distortion: plain K^-1.
    plain = PinholeModel(cam.K, torch.zeros(5), cam.size)
    torch.testing.assert_close(undistort(plain, distort(plain, xy)), xy)


def test_camera_rays_project_back_to_their_pixels():
    cam = make_rig().camera
    rays = camera_rays(cam)
    assert rays.shape == (72, 96, 3) and rays.dtype == torch.float64
    assert torch.equal(rays[..., 2], torch.ones(72, 96, dtype=torch.float64))
    uv = project(cam, rays * 300.0)
    v, u = torch.meshgrid(torch.arange(72.0, dtype=torch.float64), torch.arange(96.0, dtype=torch.float64), indexing="ij")
    torch.testing.assert_close(uv, torch.stack([u, v], -1), atol=1e-9, rtol=0)
    with pytest.raises(ValueError, match="camera.size"):
        camera_rays(cam, 70, 96)


@pytest.mark.parametrize("axis", ["x", "y"])
def test_triangulation_recovers_known_surface(axis):
    # The coded axis has to run along the baseline, or the planes contain the baseline.
    rig = make_rig(baseline=axis)
    truth = surface_points(camera_rays(rig.camera))[None]  # (1, H, W, 3)
    uv_p = project(rig.projector, truth, rig.R, rig.T)
    coded = uv_p[..., 0 if axis == "x" else 1]
    points = triangulate(rig, coded, axis=axis)
    assert points.shape == truth.shape and points.dtype == torch.float64
    rel = (points - truth).norm(dim=-1) / truth.norm(dim=-1)
    assert rel.max() < 1e-6, float(rel.max())
    torch.testing.assert_close(depth_map(points), truth[..., 2], rtol=1e-6, atol=0)
    # One pass is not enough with projector distortion: the iteration matters.
    one = triangulate(rig, coded, axis=axis, iterations=1)
    assert ((one - truth).norm(dim=-1) / truth.norm(dim=-1)).max() > 1e-5


def test_triangulation_without_projector_distortion_is_one_pass():
    rig = make_rig(proj_dist=[0, 0, 0, 0, 0])
    truth = surface_points(camera_rays(rig.camera))[None]
    coded = project(rig.projector, truth, rig.R, rig.T)[..., 0]
    rel = (triangulate(rig, coded, iterations=1) - truth).norm(dim=-1) / truth.norm(dim=-1)
    assert rel.max() < 1e-9


def test_triangulation_nan_batch_dtype_and_point_cloud():
    rig = make_rig()
    truth = surface_points(camera_rays(rig.camera))
    coded = project(rig.projector, truth, rig.R, rig.T)[..., 0]
    batch = torch.stack([coded, coded + 0.5])
    batch[0, :3, :4] = float("nan")
    points = triangulate(rig, batch.float())
    assert points.dtype == torch.float32 and points.shape == (2, 72, 96, 3)
    assert torch.isnan(points[0, :3, :4]).all() and torch.isfinite(points[1]).all()
    cloud = point_cloud(points)
    assert cloud.shape == (2 * 72 * 96 - 12, 3)
    valid = torch.ones(2, 72, 96, dtype=torch.bool)
    valid[1, 0, 0] = False
    assert point_cloud(points, valid).shape[0] == cloud.shape[0] - 1
    with pytest.raises(ValueError, match="proj_x"):
        triangulate(rig, torch.zeros(1, 72, 95))


def test_triangulation_gradient_flows():
    rig = make_rig(w=8, h=6)
    truth = surface_points(camera_rays(rig.camera))[None]
    coded = project(rig.projector, truth, rig.R, rig.T)[..., 0].requires_grad_()
    assert torch.autograd.gradcheck(lambda c: triangulate(rig, c, iterations=3), (coded,))


def test_decode_then_triangulate_end_to_end():
    """Render patterns from the true projector columns, decode, triangulate."""
    rig = make_rig()
    period, bits = 8.0, 5
    truth = surface_points(camera_rays(rig.camera))[None]
    x = project(rig.projector, truth, rig.R, rig.T)[..., 0]
    assert x.min() > 0 and x.max() < period * 2**bits
    ps = 0.2 + 0.6 * phase_shift_intensity(x, 4, period, -math.pi)
    gray = 0.2 + 0.6 * gray_code_intensity(x, bits, period)
    comp = 0.2 + 0.6 * complementary_intensity(x, bits, period)
    res = decode_sequence(ps, gray, period=period, offset=-math.pi, complementary=comp, coded_width=128)
    assert res.valid.all()
    points = triangulate(rig, projector_coordinate(res.phase, period))
    rel = (points - truth).norm(dim=-1) / truth.norm(dim=-1)
    assert rel.max() < 1e-6


@pytest.mark.parametrize(
    "build,match",
    [
        (lambda: PinholeModel(torch.tensor([[float("nan"), 0, 1], [0, 1, 1], [0, 0, 1]]), torch.zeros(5), (4, 4), "camera"), "camera.K.*non-finite"),
        (lambda: PinholeModel(torch.tensor([[0.0, 0, 1], [0, 1, 1], [0, 0, 1]]), torch.zeros(5), (4, 4), "projector"), "projector.K.*singular"),
        (lambda: PinholeModel(torch.eye(3), torch.zeros(6), (4, 4)), "dist"),
        (lambda: PinholeModel(torch.eye(3), torch.tensor([0, float("inf"), 0, 0, 0]), (4, 4)), "dist.*non-finite"),
        (lambda: PinholeModel(torch.eye(3), torch.zeros(5), (4, 0)), "size"),
        (lambda: Rig(make_rig().camera, make_rig().projector, torch.eye(3) * 2, torch.zeros(3)), "Rig.R.*rotation"),
        (lambda: Rig(make_rig().camera, make_rig().projector, torch.zeros(3, 3), torch.zeros(3)), "Rig.R"),
        (lambda: Rig(make_rig().camera, make_rig().projector, torch.diag(torch.tensor([1.0, 1, -1])), torch.zeros(3)), "Rig.R"),
        (lambda: Rig(make_rig().camera, make_rig().projector, torch.eye(3), torch.tensor([0, float("nan"), 0])), "Rig.T.*non-finite"),
        (lambda: Rig(make_rig().camera, make_rig().projector, torch.eye(3), torch.zeros(2)), "Rig.T"),
    ],
)
def test_invalid_calibration_raises(build, match):
    with pytest.raises(ValueError, match=match):
        build()


def test_models_accept_lists_and_short_distortion():
    m = PinholeModel([[100, 0, 5], [0, 100, 5]] + [[0, 0, 1]], [0.1, 0.0, 0.0, 0.0], [10, 10])
    assert m.dist.tolist() == [0.1, 0, 0, 0, 0] and m.size == (10, 10) and m.K.dtype == torch.float64


@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs a CUDA device")
def test_triangulation_on_cuda_matches_cpu():
    rig = make_rig()
    truth = surface_points(camera_rays(rig.camera))[None]
    coded = project(rig.projector, truth, rig.R, rig.T)[..., 0]
    gpu = triangulate(rig.to("cuda"), coded.cuda())
    torch.testing.assert_close(gpu.cpu(), triangulate(rig, coded), rtol=1e-9, atol=1e-9)
