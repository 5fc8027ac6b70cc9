"""Scene split, paired crops/flips and worker seeding."""
import pytest
import torch

from src.data.split import split_by_scene, split_counts
from src.data.transforms import PairedRandomCrop, PairedRandomFlip, crop, flip, spatial_keys
from src.data.views import TrainView, seed_worker
from tests._fringe_fixtures import fringe_sample


def test_split_counts_70_20_10():
    assert split_counts(10, (0.7, 0.2, 0.1)) == [7, 2, 1]
    assert split_counts(3000, (0.7, 0.2, 0.1)) == [2100, 600, 300]
    assert split_counts(4, (0.7, 0.2, 0.1)) == [2, 1, 1]  # no split left empty


def test_split_by_scene_is_deterministic_and_disjoint():
    scene_ids = [i // 3 for i in range(60)]  # 20 scenes, 3 samples (exposures) each
    a = split_by_scene(scene_ids, {"train": 0.7, "val": 0.2, "test": 0.1}, seed=5)
    b = split_by_scene(scene_ids, {"train": 0.7, "val": 0.2, "test": 0.1}, seed=5)
    assert a == b
    scenes = {name: {scene_ids[i] for i in idx} for name, idx in a.items()}
    assert [len(scenes[n]) for n in ("train", "val", "test")] == [14, 4, 2]
    assert not (scenes["train"] & scenes["val"]) and not (scenes["train"] & scenes["test"]) and not (scenes["val"] & scenes["test"])
    assert sorted(sum(a.values(), [])) == list(range(60))
    c = split_by_scene(scene_ids, {"train": 0.7, "val": 0.2, "test": 0.1}, seed=6)
    assert c != a


def test_split_refuses_too_few_scenes():
    try:
        split_by_scene([0, 0, 1], (0.7, 0.2, 0.1))
    except ValueError as err:
        assert "data.dataset.n" in str(err)
    else:
        raise AssertionError("two scenes cannot fill three splits")


def test_crop_and_flip_move_input_and_target_together():
    s = fringe_sample(0, size=32)
    s["bracket/times"] = torch.tensor([1.0, 0.5])
    assert set(spatial_keys(s)) == {"shiny/ps3", "diffuse/ps3", "truth/phase", "truth/mask"}
    c = crop(s, 3, 5, 16, 20)
    for k in ("shiny/ps3", "diffuse/ps3", "truth/phase", "truth/mask"):
        assert c[k].shape[-2:] == (16, 20)
        torch.testing.assert_close(c[k], s[k][..., 3:19, 5:25], equal_nan=True)
    assert torch.equal(c["bracket/times"], s["bracket/times"])
    f = flip(s, horizontal=True, vertical=False)
    torch.testing.assert_close(f["diffuse/ps3"], s["diffuse/ps3"].flip(-1))
    torch.testing.assert_close(f["truth/phase"], s["truth/phase"].flip(-1), equal_nan=True)
    # Random versions: the same window and mirror for every key.
    g = torch.Generator().manual_seed(1)
    r = PairedRandomFlip(1.0)(PairedRandomCrop(16)(s, g), g)
    diff = (r["shiny/ps3"] - r["diffuse/ps3"]).abs().max()
    assert diff == 0  # this fixture has no blob, so shiny == diffuse wherever they line up


def test_crop_larger_than_image_names_the_key():
    try:
        PairedRandomCrop(64)(fringe_sample(0, size=32))
    except ValueError as err:
        assert "data.crop_size" in str(err)
    else:
        raise AssertionError("a crop larger than the image must fail")


def test_train_view_streams_differ_per_rank_seed_and_repeat_per_seed():
    pool = [fringe_sample(i, size=32) for i in range(4)]
    view = TrainView(pool, crop_size=8, flip=True)

    def draw(seed):
        view.reseed(seed)
        return torch.stack([view[i % 4]["diffuse/ps3"] for i in range(8)])

    assert torch.equal(draw(0), draw(0))
    assert not torch.equal(draw(0), draw(1000))  # rank 1 = seed + 1000


def test_seed_worker_reseeds_the_view_per_worker():
    # Identical samples: any difference between the two workers' batches
    # comes from their augmentation streams, which would be copies without
    # seed_worker.
    pool = [fringe_sample(0, size=32)] * 8
    view = TrainView(pool, crop_size=8, flip=True, seed=0)

    def batches():
        loader = torch.utils.data.DataLoader(view, batch_size=4, num_workers=2, worker_init_fn=seed_worker,
                                             generator=torch.Generator().manual_seed(3))
        return [b["diffuse/ps3"] for b in loader]

    first = batches()
    assert len(first) == 2 and not torch.equal(first[0], first[1])
    assert all(torch.equal(a, b) for a, b in zip(first, batches()))


def test_scene_subsets_render_only_their_keys_with_the_same_bytes():
    from src.data.synthetic import SyntheticScenes

    keys = ["shiny/ps3", "diffuse/ps3", "npr", "truth/mask"]
    full = SyntheticScenes(n=3, size=(40, 48), seed=7, cache="memory").subset([0, 2], None)
    for cache in ("memory", "none"):
        scenes = SyntheticScenes(n=3, size=(40, 48), seed=7, cache=cache)
        keyed = scenes.subset([0, 2], keys)
        frames = scenes.renderer.frame_groups(keys)  # ps3 of both twins, and ps4 for the NPR mask
        assert sorted(g.key for g in frames) == ["diffuse/ps3", "shiny/ps3", "shiny/ps4"]
        for mine, reference in zip(keyed, full):
            assert sorted(mine) == sorted(keys)
            for key in keys:
                assert torch.equal(mine[key], reference[key]), (cache, key)
    with pytest.raises(KeyError, match="shiny/ps5"):
        SyntheticScenes(n=2, size=(16, 16), cache="memory").subset([0], ["shiny/ps5"])
