"""igevpp.datasets: the training sets read from tiny copies of their published layouts (what each
sample holds against what was written, the valid rules, the errors for folders without the layout),
the stage mixtures, and the augmentation against the geometry (crops keep disparities, a scale by s
multiplies them by s and keeps the views consistent, the sparse resize moves valid pixels only),
with repeatable draws."""

import dataclasses
import math
import os

import numpy as np
import pytest
import torch
from torch.utils.data import DataLoader

from dataset_files import (HEIGHT, OFFICIAL_MIX_STAGES, WIDTH, make_carla, make_crestereo, make_eth3d,
                           make_fallingthings, make_instereo2k, make_kitti, make_middeval3, make_middlebury2014,
                           make_middlebury2021, make_middlebury_views, make_mix_parts, make_sceneflow, make_sintel,
                           make_tartanair, make_vkitti2, sintel_rgb, write_pfm)
from igevpp.datasets import (MIX_STAGES, SOURCES, AugmentConfig, DatasetNotFoundError, DenseAugmentor,
                             SparseAugmentor, build_training_set, resize_sparse)
from igevpp.datasets import augment
from igevpp.datasets.augment import Photometric, erase, resize_dense, resize_image


def _sceneflow_valid(w):
    return np.abs(w.disp) < 1024


def _kitti_valid(w):
    return w.disp > 0


def _middlebury2014_valid(w):
    return np.isfinite(w.disp) & (w.disp > 0)


def _middeval3_valid(w):
    return w.nonocc == 255


def _eth3d_valid(w):
    return np.isfinite(w.disp) & (w.disp < 1024)


def _dense_valid(w):  # the official sparse=False sets: |disp| < 1024 whatever the reader's mask
    return np.abs(w.disp) < 1024


def _positive_valid(w):
    return w.disp > 0


def _sintel_valid(w):
    return (w.occlusion == 0) & (w.disp > 0)


# The datasets read only as parts of a mix or alone: maker (root -> written pairs) and valid rule.
NEW_LAYOUTS = {
    "tartanair": (make_tartanair, _dense_valid),
    "sintel": (make_sintel, _sintel_valid),
    "instereo2k": (make_instereo2k, _positive_valid),
    "crestereo": (make_crestereo, _dense_valid),
    "fallingthings": (make_fallingthings, _dense_valid),
    "carla": (make_carla, _dense_valid),
    "middlebury2005": (lambda root: make_middlebury_views(root, 2005), _positive_valid),
    "middlebury2006": (lambda root: make_middlebury_views(root, 2006), _positive_valid),
    "middlebury2021": (make_middlebury2021, _middlebury2014_valid),
    "vkitti2": (make_vkitti2, _dense_valid),
}


def _layout(name, root):
    """Writes ``name``'s layout below ``root``; returns the pairs in order, each with its valid rule."""
    root = str(root)
    if name == "sceneflow":
        return [(w, _sceneflow_valid) for w in make_sceneflow(root)]
    if name in ("kitti2012", "kitti2015"):
        return [(w, _kitti_valid) for w in make_kitti(root, int(name[5:]))]
    if name == "kitti":
        return [(w, _kitti_valid) for year in (2012, 2015) for w in make_kitti(os.path.join(root, str(year)), year)]
    if name == "middlebury2014":
        return [(w, _middlebury2014_valid) for w in make_middlebury2014(root)]
    if name == "middeval3":
        return [(w, _middeval3_valid) for w in make_middeval3(root, "H")]
    if name == "middlebury":
        return ([(w, _middlebury2014_valid) for w in make_middlebury2014(root)]
                + [(w, _middeval3_valid) for w in make_middeval3(root, "H")])
    if name in NEW_LAYOUTS:
        make, rule = NEW_LAYOUTS[name]
        return [(w, rule) for w in make(root)]
    return [(w, _eth3d_valid) for w in make_eth3d(root)]


def _check_sample(sample, written, rule):
    left, right, disp, valid = sample
    height, width = written.left.shape[:2]
    assert left.dtype == right.dtype == disp.dtype == valid.dtype == torch.float32
    assert left.shape == right.shape == (3, height, width) and disp.shape == (1, height, width)
    assert valid.shape == (height, width)
    np.testing.assert_array_equal(left.permute(1, 2, 0).numpy(), written.left)
    np.testing.assert_array_equal(right.permute(1, 2, 0).numpy(), written.right)
    expected = rule(written)
    assert 0 < expected.sum() < expected.size  # the case has valid and invalid pixels
    np.testing.assert_array_equal(valid.numpy(), expected.astype(np.float32))
    np.testing.assert_array_equal(disp[0].numpy(), np.where(expected, written.disp, 0).astype(np.float32))


@pytest.mark.parametrize("name", ["sceneflow", "kitti", "kitti2012", "kitti2015", "middlebury", "middlebury2014",
                                  "middeval3", "eth3d", *NEW_LAYOUTS])
def test_each_layout_loads_what_was_written(tmp_path, name):
    pairs = _layout(name, tmp_path)
    dataset = build_training_set(name, str(tmp_path), None)
    assert len(dataset) == len(pairs)
    for i, (written, rule) in enumerate(pairs):
        _check_sample(dataset[i], written, rule)


def test_sceneflow_cleanpass_and_its_three_subsets(tmp_path):
    written = make_sceneflow(str(tmp_path), pass_name="cleanpass")
    dataset = build_training_set("sceneflow", str(tmp_path), None, sceneflow_pass="cleanpass")
    names = [pair.name for pair in dataset.parts[0].pairs]
    # FlyingThings3D, then Monkaa, then Driving (the official order); TEST frames are no training pairs
    assert names == ["TRAIN/A/0000/0006.png", "TRAIN/B/0001/0007.png", "TRAIN/a_rain_of_stones_x2/0000.png",
                     "TRAIN/15mm_focallength/scene_forwards/fast/0001.png"]
    _check_sample(dataset[3], written[3], _sceneflow_valid)
    with pytest.raises(DatasetNotFoundError, match="frames_finalpass"):
        build_training_set("sceneflow", str(tmp_path), None)


def test_middlebury_inf_takes_its_downscaled_target_as_the_officials(tmp_path):
    """The official keeps Middlebury 2014's ``inf`` valid through the sparse resize (the last pixel landing on a
    target wins) and its loss's ``|gt| < max_disp`` drops it: a target an ``inf`` won stays unsupervised."""
    make_middlebury2014(str(tmp_path), scenes=("Adirondack",))
    disp = np.full((HEIGHT, WIDTH), 9.0, dtype=np.float32)
    disp[:, 1::4], disp[:, 2::4], disp[3, :] = np.inf, 0.0, np.inf  # pairs (9, inf), (0, 9) and an unknown row
    write_pfm(os.path.join(str(tmp_path), "2014", "Adirondack", "disp0.pfm"), disp)

    def halve_width(left, right, gt, valid):
        return (left[..., ::2], right[..., ::2], *resize_sparse(gt, valid, (HEIGHT, WIDTH // 2)))

    part = build_training_set("middlebury2014", str(tmp_path), None).parts[0]
    _, _, got, got_valid = dataclasses.replace(part, augmentor=halve_width).load(0)
    # Target x takes source 2x + 1 where it is valid (disp > 0, inf included), else 2x: halved if finite.
    last = np.where(disp[:, 1::2] > 0, disp[:, 1::2], np.where(disp[:, ::2] > 0, disp[:, ::2], 0)) / 2
    expected = np.isfinite(last) & (last > 0)
    assert 0 < expected.sum() < expected.size and not expected[3].any() and not expected[:, ::2].any()
    np.testing.assert_array_equal(got_valid.numpy(), expected.astype(np.float32))
    np.testing.assert_array_equal(got[0].numpy(), np.where(expected, last, 0).astype(np.float32))


def test_eth3d_counts_below_the_models_bound(tmp_path):
    disp = make_eth3d(str(tmp_path))[0].disp
    disp[2, 2] = 700.0  # valid under IGEV++'s 1024, not under IGEV-Stereo's 512
    write_pfm(os.path.join(str(tmp_path), "two_view_training_gt", "delivery_area_1l", "disp0GT.pfm"), disp)
    assert build_training_set("eth3d", str(tmp_path), None, model="igev++")[0][3][2, 2] == 1
    assert build_training_set("eth3d", str(tmp_path), None, model="igev-stereo")[0][3][2, 2] == 0


@pytest.mark.parametrize("name,patterns", [
    ("sceneflow", ["frames_finalpass/TRAIN/*/*/left/*.png", "frames_finalpass/TRAIN/*/left/*.png",
                   "frames_finalpass/TRAIN/*/*/*/left/*.png"]),
    ("kitti", ["training/colored_0/*_10.png"]),
    ("kitti2015", ["training/image_2/*_10.png"]),
    ("middlebury", ["*/im0.png"]),
    ("middeval3", ["trainingH/*/im0.png"]),
    ("eth3d", ["two_view_training/*/im0.png"]),
    ("tartanair", ["*/*/*/*/image_left/*.png"]),
    ("sintel", ["training/*_left/*/frame_*.png"]),
    ("instereo2k", ["train/*/*/left.png", "test/*/left.png"]),
    ("crestereo", ["*/*_left.jpg"]),
    ("fallingthings", ["*/*/*left.jpg"]),
    ("carla", ["trainingF/*/im0.png"]),
    ("middlebury2005", ["*/view1.png"]),
    ("middlebury2006", ["*/view1.png"]),
    ("middlebury2021", ["data/*/im0.png"]),
    ("vkitti2", ["Scene*/*/frames/rgb/Camera_0/rgb*.jpg"]),
])
def test_a_folder_without_the_layout_names_what_was_looked_for(tmp_path, name, patterns):
    (tmp_path / "unrelated.txt").write_text("x")
    with pytest.raises(DatasetNotFoundError) as error:
        build_training_set(name, str(tmp_path), (8, 16))
    message = str(error.value)
    assert message.startswith(f"{tmp_path}: no ") and "samples found (expected" in message
    for pattern in patterns:
        assert pattern in message
    with pytest.raises(DatasetNotFoundError, match="is not a directory"):
        build_training_set(name, str(tmp_path / "missing"), None)


def test_a_pair_missing_a_file_is_named(tmp_path):
    make_kitti(str(tmp_path), 2015)
    os.remove(tmp_path / "training" / "disp_occ_0" / "000001_10.png")
    with pytest.raises(DatasetNotFoundError, match=r"missing .*disp_occ_0/000001_10.png \(the disparity file of"):
        build_training_set("kitti2015", str(tmp_path), None)
    make_middeval3(str(tmp_path), "F")
    os.remove(tmp_path / "MiddEval3" / "trainingF" / "Scene1" / "mask0nocc.png")
    with pytest.raises(DatasetNotFoundError, match="Scene1/mask0nocc.png"):
        build_training_set("middeval3", str(tmp_path), None, middlebury_resolution="F")


@pytest.mark.parametrize("name,remove,message", [
    ("sintel", "training/occlusions/bamboo_2/frame_0002.png", r"occlusions/bamboo_2/frame_0002.png \(the occlusion"),
    ("sintel", "training/final_right/alley_1/frame_0001.png", r"final_right/alley_1/frame_0001.png \(the right"),
    ("fallingthings", "mixed/temple_3/_camera_settings.json", r"temple_3/_camera_settings.json \(the camera"),
    ("tartanair", "amusement/amusement/Hard/P002/depth_left/000000_left_depth.npy",
     r"000000_left_depth.npy \(the disparity"),
    ("middlebury2005", "2005/Books/Illum2/Exp1/view1.png", r"Books/Illum2/Exp1/view1.png \(the left file of"),
    ("middlebury2021", "2021/data/artroom1/ambient/L0/im1e2.png", r"ambient/L0/im1e2.png \(the right"),
    ("instereo2k", "test/000050/left_disp.png", r"test/000050/left_disp.png \(the disparity"),
    ("crestereo", "tree/0001_right.jpg", r"tree/0001_right.jpg \(the right"),
    ("carla", "trainingF/Town02_0003/disp0GT.pfm", r"Town02_0003/disp0GT.pfm \(the disparity"),
    ("vkitti2", "Scene02/clone/frames/depth/Camera_0/depth_00000.png", r"Camera_0/depth_00000.png \(the disparity"),
])
def test_a_pair_of_the_mix_datasets_missing_a_file_is_named(tmp_path, name, remove, message):
    NEW_LAYOUTS[name][0](str(tmp_path))
    os.remove(tmp_path / remove)
    with pytest.raises(DatasetNotFoundError, match=f"{name}: missing .*{message}"):
        build_training_set(name, str(tmp_path), None)


def test_the_mix_datasets_pair_their_files_in_the_official_order(tmp_path):
    def names(name, make):
        root = str(tmp_path / name)
        make(root)
        return [pair.name for pair in build_training_set(name, root, None).parts[0].pairs]

    assert names("sintel", make_sintel) == [  # the sorted *_left folders: clean, then final
        f"training/{p}_left/{scene}/frame_000{i}.png" for p in ("clean", "final") for scene in ("alley_1", "bamboo_2")
        for i in (1, 2)]
    assert names("instereo2k", make_instereo2k) == ["test/000050", "train/part1/000001", "train/part2/000000"]
    assert names("crestereo", make_crestereo) == ["hole/0a1b_left.jpg", "tree/0000_left.jpg", "tree/0001_left.jpg"]
    assert names("fallingthings", make_fallingthings) == [  # single/ lies below the official pattern
        "mixed/kitchen_0/000000.left.jpg", "mixed/kitchen_0/000001.left.jpg", "mixed/temple_3/000000.left.jpg"]
    assert names("middlebury2021", make_middlebury2021) == [
        "data/artroom1", "data/artroom1/ambient/L0/im0e0.png", "data/artroom1/ambient/L0/im0e2.png", "data/bandsaw1"]
    views = names("middlebury2006", lambda root: make_middlebury_views(root, 2006))
    assert views[:3] == ["Art/view5.png", "Art/Illum1/Exp0/view5.png", "Art/Illum1/Exp1/view5.png"]
    assert len(views) == 20 and views[10] == "Books/view5.png" and views[-1] == "Books/Illum3/Exp2/view5.png"
    def pairs(name, make):
        root = str(tmp_path / f"{name}_pairs")
        make(root)
        return [(os.path.relpath(pair.right, root), os.path.relpath(pair.disparity, root))
                for pair in build_training_set(name, root, None).parts[0].pairs]

    assert pairs("vkitti2", make_vkitti2) == [
        (f"{variation}/frames/rgb/Camera_1/rgb_{frame}.jpg", f"{variation}/frames/depth/Camera_0/depth_{frame}.png")
        for variation, frame in (("Scene01/15-deg-left", "00000"), ("Scene01/15-deg-left", "00001"),
                                 ("Scene02/clone", "00000"))]
    assert [disparity for _, disparity in pairs("tartanair", make_tartanair)] == [
        "abandonedfactory/abandonedfactory/Easy/P000/depth_left/000000_left_depth.npy",
        "abandonedfactory/abandonedfactory/Easy/P000/depth_left/000001_left_depth.npy",
        "amusement/amusement/Hard/P002/depth_left/000000_left_depth.npy"]


def test_sintel_disparities_of_256_and_more_decode_without_wrapping(tmp_path):
    """R * 4 in uint8, as the official readDispSintelStereo computes it, would wrap at 256; the SDK's
    float decoding does not."""
    make_sintel(str(tmp_path))
    disp = np.full((12, 20), 700.5, np.float32)
    disp[0, 0] = 255.99993896484375  # R = 63, G = B = 255
    from PIL import Image
    Image.fromarray(sintel_rgb(disp)).save(tmp_path / "training" / "disparities" / "alley_1" / "frame_0001.png")
    sample = build_training_set("sintel", str(tmp_path), None)[0]
    visible = sample[3].numpy() > 0
    np.testing.assert_array_equal(sample[2][0].numpy()[visible], disp[visible])


# Each mix part's valid rule, by its label.
MIX_RULES = {"sceneflow": _sceneflow_valid, "eth3d": _eth3d_valid, "middlebury2014": _middlebury2014_valid,
             "middeval3 H": _middeval3_valid, "middeval3 F": _middeval3_valid,
             **{name: rule for name, (_, rule) in NEW_LAYOUTS.items()}}


def write_mix_parts(root):
    """Every part of every stage (:func:`dataset_files.make_mix_parts`), each pair with its valid rule."""
    return {label: [(w, MIX_RULES[label]) for w in pairs] for label, pairs in make_mix_parts(str(root)).items()}


def test_mix_stages_repeat_their_parts_by_the_official_weights(tmp_path):
    written = write_mix_parts(tmp_path)
    assert set(MIX_STAGES) == set(OFFICIAL_MIX_STAGES)
    for stage, official in OFFICIAL_MIX_STAGES.items():
        dataset = build_training_set("mix", str(tmp_path), None, stage=stage)
        assert [(part.label, part.weight) for part in dataset.parts] == official, stage
        assert len(dataset) == sum(len(written[label]) * weight for label, weight in official)
        lines = dataset.describe().splitlines()
        assert lines[0] == f"mix {stage}: {len(dataset)} samples"
        start = 0
        for (label, weight), line in zip(official, lines[1:]):
            pairs = written[label]
            assert line.startswith(f"  {label}: {len(pairs)} pairs x {weight} ("), line
            _check_sample(dataset[start], *pairs[0])  # the first repeat's first pair
            # the last repeat's second pair (a one-weight part: its last pair)
            last = 1 if weight > 1 else len(pairs) - 1
            _check_sample(dataset[start + (weight - 1) * len(pairs) + last], *pairs[last])
            start += weight * len(pairs)
        assert len(lines) == 1 + len(official) and start == len(dataset)


def test_mix_parts_get_the_official_sparse_or_dense_augmentation(tmp_path):
    write_mix_parts(tmp_path)
    dense = {"sceneflow", "tartanair", "crestereo", "fallingthings", "carla"}  # the official sparse=False
    seen = set()
    for stage in MIX_STAGES:
        for part in build_training_set("mix", str(tmp_path), (8, 16), stage=stage).parts:
            kind = DenseAugmentor if part.dataset in dense else SparseAugmentor
            assert type(part.augmentor) is kind, (stage, part.label)
            assert part.augmentor.config.scale_range == (-0.4, 0.8)  # every part scales in a mix
            seen.add(part.dataset)
    assert seen == set(SOURCES) - {"kitti2012", "kitti2015", "vkitti2"}
    make_vkitti2(str(tmp_path / "vkitti2"))  # dense, and alone it scales (only Scene Flow's own stage does not)
    alone = build_training_set("vkitti2", str(tmp_path / "vkitti2"), (8, 16)).parts[0].augmentor
    assert type(alone) is DenseAugmentor and alone.config.scale_range == (-0.4, 0.8)


def test_names_and_settings_are_checked(tmp_path):
    with pytest.raises(ValueError, match="mix needs stage, one of eth3d_train"):
        build_training_set("mix", str(tmp_path), None)
    with pytest.raises(ValueError, match="stage goes with mix"):
        build_training_set("eth3d", str(tmp_path), None, stage="eth3d_train")
    with pytest.raises(ValueError, match="name must be one of sceneflow, kitti.*mix, or a dataset alone: "
                                         "middlebury2005, .*carla.*; got 'flyingchairs'"):
        build_training_set("flyingchairs", str(tmp_path), None)
    with pytest.raises(ValueError, match="model must be one of igev\\+\\+, rt-igev, igev-stereo"):
        build_training_set("eth3d", str(tmp_path), None, model="raft")
    with pytest.raises(ValueError, match="crop_size must be"):
        AugmentConfig((8,))


def test_each_set_gets_its_models_augmentation(tmp_path):
    write_mix_parts(tmp_path)
    root = str(tmp_path / "sceneflow")
    igevpp = build_training_set("sceneflow", root, (8, 16)).parts[0].augmentor
    assert isinstance(igevpp, DenseAugmentor) and igevpp.config.scale_range is None  # the IGEV++ Scene Flow stage
    assert igevpp.config.crop_size == (8, 16) and igevpp.config.yjitter
    stereo = build_training_set("sceneflow", root, (8, 16), model="igev-stereo").parts[0].augmentor
    assert stereo.config.scale_range == (-0.2, 0.4)
    mix = build_training_set("mix", str(tmp_path), (8, 16), stage="eth3d_train").parts
    mix = {part.dataset: part for part in mix}
    assert mix["sceneflow"].augmentor.config.scale_range == (-0.4, 0.8)  # Scene Flow scales in a mix
    eth3d = mix["eth3d"].augmentor
    assert isinstance(eth3d, SparseAugmentor) and eth3d.config.saturation == (0.0, 1.4)
    custom = build_training_set("eth3d", str(tmp_path / "eth3d"), (8, 16), scale_range=(0.0, 0.1),
                                saturation=(0.5, 1.0), gamma=(0.9, 1.1, 1.0, 1.0)).parts[0].augmentor
    assert custom.config == AugmentConfig((8, 16), (0.0, 0.1), (0.5, 1.0), (0.9, 1.1, 1.0, 1.0), True)


# ------------------------------------------------------------------------------------------ geometry

def _coordinate_views(height, width, right_channel=7):
    """Views whose pixels spell their own position (R = x, G = y), so a crop's window can be read off."""
    y, x = torch.meshgrid(torch.arange(height), torch.arange(width), indexing="ij")
    left = torch.stack([x, y, torch.zeros_like(x)]).to(torch.uint8)
    right = torch.stack([x, y, torch.full_like(x, right_channel)]).to(torch.uint8)
    return left, right


@pytest.mark.parametrize("yjitter", [True, False])
def test_a_dense_crop_keeps_the_disparities_and_y_jitters_the_right_view(yjitter):
    height, width, crop = 30, 50, (10, 20)
    left, right = _coordinate_views(height, width)
    disp = torch.rand(height, width, generator=torch.Generator().manual_seed(0)) * 40
    augmentor = DenseAugmentor(AugmentConfig(crop, scale_range=None, yjitter=yjitter))
    shifts = set()
    for seed in range(40):
        torch.manual_seed(seed)
        l, r, d = augmentor.spatial(left, right, disp)
        x0, y0, y1 = int(l[0, 0, 0]), int(l[1, 0, 0]), int(r[1, 0, 0])
        assert torch.equal(l, left[:, y0:y0 + 10, x0:x0 + 20]) and torch.equal(d, disp[y0:y0 + 10, x0:x0 + 20])
        assert torch.equal(r, right[:, y1:y1 + 10, x0:x0 + 20])  # the same columns: disparities unchanged
        shifts.add(y1 - y0)
        if yjitter:
            assert 2 <= y0 <= height - 10 - 3 and 2 <= x0 <= width - 20 - 3
    assert shifts == ({-2, -1, 0, 1, 2} if yjitter else {0})


def test_a_sparse_crop_keeps_the_disparities_and_reaches_the_borders():
    height, width, crop = 30, 50, (10, 20)
    left, right = _coordinate_views(height, width)
    generator = torch.Generator().manual_seed(1)
    disp = torch.rand(height, width, generator=generator) * 40
    valid = torch.rand(height, width, generator=generator) < 0.4
    augmentor = SparseAugmentor(AugmentConfig(crop, scale_range=None))
    corners = set()
    for seed in range(40):
        torch.manual_seed(seed)
        l, r, d, v = augmentor.spatial(left, right, disp, valid)
        x0, y0 = int(l[0, 0, 0]), int(l[1, 0, 0])
        window = (slice(y0, y0 + 10), slice(x0, x0 + 20))
        assert torch.equal(r, right[(slice(None),) + window]) and torch.equal(d, disp[window])
        assert torch.equal(v, valid[window])
        corners.add((x0 in (0, width - 20), y0 == height - 10))
    # the corner drawn up to 50 columns / 20 rows past the edges and clamped lands on them often
    assert (True, True) in corners and (False, False) in corners


def test_sparse_yjitter_moves_only_the_right_views_rows_inside_the_image():
    """Off (the official): the views share the window (above). On: the right view's rows move by -2..2, clamped
    to the image; the columns, the disparities and the valid mask stay the left view's."""
    height, width, crop = 30, 50, (10, 20)
    left, right = _coordinate_views(height, width)
    generator = torch.Generator().manual_seed(2)
    disp = torch.rand(height, width, generator=generator) * 40
    valid = torch.rand(height, width, generator=generator) < 0.4
    augmentor = SparseAugmentor(AugmentConfig(crop, scale_range=None, sparse_yjitter=True))
    shifts = set()
    for seed in range(60):
        torch.manual_seed(seed)
        l, r, d, v = augmentor.spatial(left, right, disp, valid)
        x0, y0, x1, y1 = int(l[0, 0, 0]), int(l[1, 0, 0]), int(r[0, 0, 0]), int(r[1, 0, 0])
        window = (slice(y0, y0 + 10), slice(x0, x0 + 20))
        assert torch.equal(l, left[(slice(None),) + window]) and torch.equal(d, disp[window])
        assert torch.equal(v, valid[window]) and x1 == x0
        assert torch.equal(r, right[:, y1:y1 + 10, x0:x0 + 20]) and 0 <= y1 <= height - 10
        shifts.add(y1 - y0)
    assert shifts == {-2, -1, 0, 1, 2}


def _ramp_views(height, width, disparity, slope=4):
    """A left view that grows linearly along x and the right view it implies for a constant
    ``disparity`` (the point at left x is at right x - d): right(u) = left(u + d)."""
    x = torch.arange(width, dtype=torch.float32)
    left = (slope * x).expand(3, height, width)
    right = (slope * (x + disparity)).expand(3, height, width)
    return left.round().to(torch.uint8), right.round().to(torch.uint8)


def test_a_horizontal_scale_by_s_multiplies_the_disparities_by_s():
    height, width, d = 6, 40, 4.0
    left, right = _ramp_views(height, width, d)
    for new_h, new_w in ((9, 60), (6, 60), (6, 30)):  # scale 1.5 (also stretched: 1 in y), 0.75
        s = new_w / width
        scaled = resize_dense(torch.full((height, width), d), (new_h, new_w))
        torch.testing.assert_close(scaled, torch.full((new_h, new_w), d * s))
        l2, r2 = resize_image(left, (new_h, new_w)), resize_image(right, (new_h, new_w))
        shift = int(d * s)  # whole for these scales: the right view matches without interpolation
        assert shift == d * s
        # where the bilinear resize does not clamp at the borders, right'(x - d s) = left'(x)
        inside = [x for x in range(new_w) if 1 <= (x - shift + 0.5) / s - 0.5 and (x + 0.5) / s - 0.5 <= width - 1]
        assert len(inside) > new_w // 2
        for x in inside:
            assert torch.equal(r2[:, :, x - shift], l2[:, :, x])


def test_the_dense_augmentor_scales_images_and_disparities_consistently():
    height, width, d = 20, 40, 2.0
    left, right = _ramp_views(height, width, d)
    augmentor = DenseAugmentor(AugmentConfig((6, 24), scale_range=(math.log2(1.5),) * 2, yjitter=False))
    columns = np.arange(24)
    for seed in range(10):
        torch.manual_seed(seed)
        l, r, disp = augmentor.spatial(left, right, torch.full((height, width), d))
        shift = float(disp.mean())
        torch.testing.assert_close(disp, torch.full_like(disp, shift))
        row_l, row_r = l[0, 0].double().numpy(), r[0, 0].double().numpy()
        inside = (row_l >= 8) & (row_l <= 4 * (width - 2))  # where the resize did not clamp at the borders
        # the width scale, read off the ramp (4 levels per source column): the disparity follows it,
        # within the stretch's bounds around the scale 1.5 (and the width's rounding to whole pixels)
        scale = 4 / np.polyfit(columns[inside], row_l[inside], 1)[0]
        assert shift / d == pytest.approx(scale, rel=0.02)
        assert 1.5 * 2 ** -0.2 - 0.5 / width <= shift / d <= 1.5 * 2 ** 0.2 + 0.5 / width
        # and the views agree through it: right'(x - d') = left'(x)
        matched = np.interp(columns - shift, columns, row_r)
        keep = inside & (columns - shift >= 0)
        np.testing.assert_allclose(matched[keep], row_l[keep], atol=1.01)
    augmentor.stretch_probability = 0.0  # the scale exactly 1.5: whole-pixel disparities 3
    torch.manual_seed(0)
    l, r, disp = augmentor.spatial(left, right, torch.full((height, width), d))
    torch.testing.assert_close(disp, torch.full_like(disp, 3.0))
    for x in range(3, 24):
        if 10 <= int(l[0, 0, x]) <= 4 * (width - 2):
            assert torch.equal(r[:, :, x - 3], l[:, :, x])


def _unique_sparse(height, width, density, seed):
    """Sparse ground truth whose every valid value is different (1 + index / 1024), so the source of a
    resized value can be told."""
    generator = torch.Generator().manual_seed(seed)
    valid = torch.rand(height, width, generator=generator) < density
    disp = 1 + torch.arange(height * width, dtype=torch.float32).view(height, width) / 1024
    return torch.where(valid, disp, torch.zeros_like(disp)), valid


@pytest.mark.parametrize("size", [(36, 60), (24, 40), (17, 31), (12, 20), (7, 13)])
def test_sparse_resize_moves_valid_pixels_only(size):
    height, width = 24, 40
    disp, valid = _unique_sparse(height, width, 0.3, seed=size[1])
    new_h, new_w = size
    sx, sy = new_w / width, new_h / height
    out, out_valid = resize_sparse(disp, valid, size)
    assert out.shape == out_valid.shape == size and out_valid.dtype == torch.bool
    assert torch.all(out[~out_valid] == 0)
    sources = []
    for y2, x2 in torch.nonzero(out_valid).tolist():
        index = round((float(out[y2, x2]) / sx - 1) * 1024)  # which source pixel's value this is
        y, x = divmod(index, width)
        assert valid[y, x] and float(out[y2, x2]) == pytest.approx(float(disp[y, x]) * sx, rel=1e-6)
        # its centre's image lands on this pixel (the nearest one)
        assert abs((x + 0.5) * sx - 0.5 - x2) <= 0.5 and abs((y + 0.5) * sy - 0.5 - y2) <= 0.5
        sources.append(index)
    assert len(set(sources)) == len(sources)
    if sx >= 1 and sy >= 1:  # upscaling: every valid pixel survives, none is added
        assert len(sources) == int(valid.sum())
    else:  # downscaling: no more than the target pixels that some valid pixel lands on
        assert 0 < len(sources) <= int(valid.sum())


def test_the_sparse_augmentor_scales_images_and_ground_truth_consistently():
    height, width, d = 20, 40, 2.0
    left, right = _ramp_views(height, width, d)
    valid = torch.rand(height, width, generator=torch.Generator().manual_seed(3)) < 0.5
    augmentor = SparseAugmentor(AugmentConfig((10, 24), scale_range=(math.log2(1.5),) * 2))
    augmentor.scale_probability = 1.0
    for seed in range(10):
        torch.manual_seed(seed)
        l, r, disp, v = augmentor.spatial(left, right, torch.where(valid, d, 0.0), valid)
        assert v.any() and torch.all(disp[v] == 3.0) and torch.all(disp[~v] == 0)
        for y, x in torch.nonzero(v).tolist():
            if x >= 3 and 10 <= int(l[0, y, x]) <= 4 * (width - 2):  # inside the ramp's unclamped part
                assert torch.equal(r[:, y, x - 3], l[:, y, x])


# --------------------------------------------------------------------------------- colour, eraser, seeds

@pytest.fixture(params=["torchvision", "kornia"])
def colour_library(request, monkeypatch):
    """Each colour library :class:`Photometric` can take: torchvision.transforms.v2 where it imports (a
    torchvision built for this torch), kornia otherwise (forced here by hiding torchvision)."""
    if request.param == "torchvision" and augment._torchvision_v2() is None:
        pytest.skip("torchvision does not import with this torch (its wheels must match the torch build)")
    if request.param == "kornia":
        monkeypatch.setattr(augment, "_torchvision_v2", lambda: None)
    return request.param


def test_the_colour_jitter_takes_torchvision_where_it_imports_and_keeps_degenerate_ranges_exact(colour_library):
    image = torch.randint(0, 256, (3, 16, 24), dtype=torch.uint8, generator=torch.Generator().manual_seed(5))
    identity = Photometric(0.0, 0.0, (1.0, 1.0), 0.0, (1.0, 1.0, 1.0, 1.0))
    assert identity.library == colour_library
    torch.manual_seed(0)
    assert torch.equal(identity(image), image)
    grey = Photometric(0.0, 0.0, (0.0, 0.0), 0.0, (1.0, 1.0, 1.0, 1.0))(image)  # saturation 0: the grey image
    assert torch.equal(grey[0], grey[1]) and torch.equal(grey[1], grey[2])
    r, g, b = image.double()
    luma = 0.2989 * r + 0.587 * g + 0.114 * b  # torchvision's rgb_to_grayscale weights (ITU-R 601-2)
    assert (grey[0].double() - luma).abs().max() <= 1.0
    torch.manual_seed(0)
    gain = Photometric(0.0, 0.0, (1.0, 1.0), 0.0, (1.0, 1.0, 0.5, 0.5))(image)  # gamma 1, gain 0.5
    assert (gain.double() - image.double() * 0.5).abs().max() <= 1.0


def test_colour_jitter_is_one_draw_for_both_views_unless_asymmetric():
    image = torch.randint(0, 256, (3, 16, 24), dtype=torch.uint8, generator=torch.Generator().manual_seed(4))
    dense, sparse = DenseAugmentor(AugmentConfig((8, 8))), SparseAugmentor(AugmentConfig((8, 8)))
    runs, asymmetric = 150, 0
    for seed in range(runs):
        torch.manual_seed(seed)
        left, right = dense.colour(image, image)
        assert not torch.equal(left, image)
        asymmetric += not torch.equal(left, right)
        torch.manual_seed(seed)
        left, right = sparse.colour(image, image)
        assert torch.equal(left, right) and not torch.equal(left, image)
    assert abs(asymmetric / runs - 0.2) < 3 * math.sqrt(0.2 * 0.8 / runs)  # the official probability 0.2


def _runs(mask: np.ndarray):
    """``(row, start, length)`` of each run of ``True`` along the rows of a 2-D bool array."""
    padded = np.pad(mask.astype(np.int8), ((0, 0), (1, 1)))
    edges = np.diff(padded, axis=1)
    rows, starts = np.nonzero(edges == 1)
    _, ends = np.nonzero(edges == -1)  # row-major: the n-th end closes the n-th start
    return rows, starts, ends - starts


def test_the_eraser_fills_boxes_of_the_right_view_with_its_mean_colour():
    height, width = 150, 200
    right = torch.randint(0, 256, (3, height, width), dtype=torch.uint8, generator=torch.Generator().manual_seed(5))
    mean = right.double().mean(dim=(1, 2)).floor().to(torch.uint8)
    runs, erased = 100, 0
    for seed in range(runs):
        torch.manual_seed(seed)
        out = erase(right)
        changed = (out != right).any(dim=0)
        if not changed.any():
            assert torch.equal(out, right)
            continue
        erased += 1
        assert torch.all(out[:, changed] == mean[:, None])
        # one or two boxes of 50..99 px per side (two may overlap), cut only by the far borders
        for lines, size in ((changed.numpy(), width), (changed.numpy().T, height)):
            rows, starts, lengths = _runs(lines)
            assert np.bincount(rows).max() <= 2
            assert np.all(((50 <= lengths) & (lengths <= 2 * 99)) | ((lengths < 50) & (starts + lengths == size)))
    assert abs(erased / runs - 0.5) < 3 * math.sqrt(0.25 / runs)


def test_a_sample_is_the_same_for_the_same_seed_epoch_and_index(tmp_path):
    make_kitti(str(tmp_path), 2015, n=3, height=40, width=60)
    dataset = build_training_set("kitti2015", str(tmp_path), (16, 32), seed=5)
    torch.manual_seed(123)
    state = torch.get_rng_state()
    first, again = dataset[1], dataset[1]
    assert torch.equal(torch.get_rng_state(), state)  # the caller's generator is left alone
    for a, b in zip(first, again):
        assert torch.equal(a, b)
    left, right, disp, valid = first
    assert left.shape == right.shape == (3, 16, 32) and disp.shape == (1, 16, 32) and valid.shape == (16, 32)
    assert torch.all(disp[0][valid == 0] == 0) and torch.all(disp[0][valid == 1] > 0)
    other_seed = build_training_set("kitti2015", str(tmp_path), (16, 32), seed=6)[1]
    assert not torch.equal(other_seed[0], first[0])
    dataset.set_epoch(1)
    assert not torch.equal(dataset[1][0], first[0])
    dataset.set_epoch(0)
    # DataLoader workers draw the same samples as the main process
    batch = next(iter(DataLoader(dataset, batch_size=3, num_workers=2)))
    for i in range(3):
        for got, expected in zip(batch, dataset[i]):
            assert torch.equal(got[i], expected)


def test_an_image_too_small_for_an_unscaled_crop_is_refused(tmp_path):
    make_sceneflow(str(tmp_path))
    dataset = build_training_set("sceneflow", str(tmp_path), (8, 16))  # IGEV++: no scaling, images 12x20
    with pytest.raises(ValueError, match="the image is 12x20 here, the crop 8x16 needs at least 13x21"):
        dataset[0]
