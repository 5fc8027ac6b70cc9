"""User meshes: they render, and every bad mesh or placement is a clear error (or a warning)."""

from __future__ import annotations

import warnings

import pytest
import torch
import trimesh

from src.simulate.dataset import SyntheticFringeDataset
from src.simulate.mesh import MeshError, MeshWarning

SIZE = (48, 48)


@pytest.fixture(scope="module")
def meshes(tmp_path_factory):
    d = tmp_path_factory.mktemp("meshes")
    trimesh.creation.icosphere(subdivisions=2, radius=30.0).export(d / "sphere.stl")
    trimesh.creation.box((60.0, 40.0, 20.0)).export(d / "box.ply")
    cyl = trimesh.creation.cylinder(radius=20.0, height=30.0)
    open_cyl = trimesh.Trimesh(cyl.vertices, cyl.faces[: len(cyl.faces) // 2])  # half the triangles: open
    open_cyl.export(d / "open.obj")
    (d / "empty.stl").write_bytes(b"solid empty\nendsolid empty\n")
    far = trimesh.creation.box((20.0, 20.0, 20.0))
    far.apply_translation([0.0, 0.0, 2000.0])
    far.export(d / "far.stl")
    behind = trimesh.creation.box((20.0, 20.0, 20.0))
    behind.apply_translation([0.0, 0.0, -50.0])
    behind.export(d / "behind.stl")
    placed = trimesh.creation.icosphere(subdivisions=2, radius=25.0)
    placed.apply_translation([0.0, 0.0, 380.0])
    placed.export(d / "placed.stl")
    return d


def test_mesh_scenes_render_with_shadows_and_truth(meshes):
    ds = SyntheticFringeDataset("test", seed=0, size=SIZE, n=2, meshes=[meshes / "sphere.stl", meshes / "box.ply"])
    s = ds[0]
    assert s["family"].item() == len(ds.families)  # the "mesh" family
    mask = s["truth/mask"]
    assert 0.02 < mask.float().mean() < 0.9
    depth = s["truth/depth"]
    assert depth[mask].max() < depth[~mask].min() + 1.0  # the mesh stands in front of the plane
    assert (~torch.isfinite(s["truth/phase"])).any()  # it casts a projector shadow somewhere
    assert s["shiny/ps4"].shape == (4, *SIZE)


def test_as_is_pose_keeps_the_file_coordinates(meshes):
    ds = SyntheticFringeDataset("test", seed=0, size=SIZE, n=1, meshes=[meshes / "placed.stl"], mesh_pose="as_is")
    s = ds[0]
    centre = s["truth/depth"][SIZE[0] // 2, SIZE[1] // 2].item()
    assert centre == pytest.approx(380.0 - 25.0, abs=1.0)  # front of the sphere on the camera axis


def test_missing_and_empty_meshes_are_errors(meshes):
    with pytest.raises(MeshError, match="not found"):
        SyntheticFringeDataset("test", size=SIZE, n=1, meshes=[meshes / "nope.stl"])
    with pytest.raises(MeshError, match="empty"):
        SyntheticFringeDataset("test", size=SIZE, n=1, meshes=[meshes / "empty.stl"])


def test_open_mesh_warns_and_still_renders(meshes):
    with pytest.warns(MeshWarning, match="not watertight"):
        ds = SyntheticFringeDataset("test", seed=1, size=SIZE, n=1, meshes=[meshes / "open.obj"])
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        s = ds[0]
    assert s["truth/mask"].any()


@pytest.mark.parametrize("name, message", [("far.stl", "outside the measurement volume"),
                                           ("behind.stl", "behind the camera")])
def test_misplaced_meshes_are_errors(meshes, name, message):
    ds = SyntheticFringeDataset("test", size=SIZE, n=1, meshes=[meshes / name], mesh_pose="as_is")
    with pytest.raises(MeshError, match=message):
        ds[0]


def test_procedural_object_outside_the_volume_is_a_config_error():
    from src.simulate.config import ConfigError

    with pytest.raises(ConfigError, match="measurement volume"):
        SyntheticFringeDataset("test", size=SIZE, n=1, config={"scene": {"object_height": [10.0, 150.0]}})
