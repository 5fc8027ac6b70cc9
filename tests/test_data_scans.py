"""Paired scan folders (the simulator's export layout and the nested one) as training data."""
import shutil

import pytest
import torch

from src.data.datamodule import FringeDataModule
from src.data.scan_folders import ScanFolderScenes


@pytest.fixture(scope="module")
def exported(tmp_path_factory):
    from src.simulate.dataset import SyntheticFringeDataset
    from src.simulate.export import export_scans

    root = tmp_path_factory.mktemp("scans")
    dataset = SyntheticFringeDataset(split="test", seed=0, size=(48, 48), n=4)
    export_scans(dataset, root, log=lambda _: None)
    return root, dataset


def test_export_layout_reads_as_paired_samples(exported):
    root, dataset = exported
    scenes = ScanFolderScenes(str(root))
    assert len(scenes) == 4 and scenes.period == dataset.period and scenes.rig is not None
    sample = scenes[0]
    rendered = dataset[0]
    for key in ("shiny/ps3", "diffuse/ps3", "shiny/gray", "diffuse/ps12", "truth/mask"):
        assert sample[key].shape == rendered[key].shape, key
    # 8-bit PNGs round-trip the twin's frames exactly (they are uint8 / 255).
    torch.testing.assert_close(sample["shiny/ps3"], rendered["shiny/ps3"], atol=1e-6, rtol=0)
    assert sample["bracket/ps4"].shape[0] == sample["bracket/times"].shape[0] > 0
    assert set(scenes.families) <= set(dataset.families)


def test_nested_layout_and_scene_grouping(exported, tmp_path):
    root, _ = exported
    names = sorted(p.name[: -len("_shiny")] for p in root.glob("*_shiny"))
    for k, name in enumerate(names):
        shutil.copytree(root / f"{name}_shiny", tmp_path / name / "shiny")
        shutil.copytree(root / f"{name}_diffuse", tmp_path / name / "diffuse")
        (tmp_path / name / "scene.yaml").write_text(f"family: part{k % 2}\nscene: obj{k // 2}\n")
    scenes = ScanFolderScenes(str(tmp_path))
    assert scenes.scene_ids == ["obj0", "obj0", "obj1", "obj1"] and scenes.families == ["part0", "part1"]
    dm = FringeDataModule(scenes, split={"train": 0.5, "test": 0.5}, crop_size=32, batch_size=2,
                          keys=["shiny/ps3", "diffuse/ps3"])
    dm.setup("fit")
    assert sorted(len(v) for v in dm.indices.values()) == [2, 2]
    owner = {scenes.scene_ids[i]: name for name, idx in dm.indices.items() for i in idx}
    assert all(owner[scenes.scene_ids[i]] == name for name, idx in dm.indices.items() for i in idx)
    batch = next(iter(dm.train_dataloader()))
    assert batch["shiny/ps3"].shape == (2, 3, 32, 32)


def test_missing_twin_is_named(exported, tmp_path):
    root, _ = exported
    name = next(root.glob("*_shiny")).name
    shutil.copytree(root / name, tmp_path / name)
    with pytest.raises(FileNotFoundError, match="diffuse twin"):
        ScanFolderScenes(str(tmp_path))
