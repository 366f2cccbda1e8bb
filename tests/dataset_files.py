"""Tiny copies of the public datasets' folder layouts, in their real file formats (PNGs and JPEGs written
with Pillow, each dataset's disparity or depth encoding, PFMs with igevpp.io.write_pfm, ``.npy`` with
numpy, camera settings as JSON), for the loader and evaluation tests.

Every maker returns, per pair in the loaders' order, what it wrote: the images (JPEGs as they read
back) and the ground truth as numpy arrays (depth datasets: the disparity their encoding stands for).
"""

import dataclasses
import json
import os
from typing import Dict, List, Optional

import numpy as np
from PIL import Image

from igevpp import io

HEIGHT, WIDTH = 12, 20


@dataclasses.dataclass
class Written:
    """One pair as written: ``uint8`` ``[H, W, 3]`` images, ``float32`` ``[H, W]`` disparities (KITTI:
    multiples of 1/256, 0 = none) and ``uint8`` ``[H, W]`` masks (``nonocc``: 255 = non-occluded;
    ``occlusion``, Sintel's: 0 = seen by both views)."""

    left: np.ndarray
    right: np.ndarray
    disp: np.ndarray
    nonocc: Optional[np.ndarray] = None
    disp_noc: Optional[np.ndarray] = None
    occlusion: Optional[np.ndarray] = None


def write_rgb(path, image: np.ndarray) -> None:
    os.makedirs(os.path.dirname(path), exist_ok=True)
    Image.fromarray(image).save(path)


def write_kitti(path, disp: np.ndarray) -> None:
    """A KITTI 16-bit disparity PNG: ``round(disp * 256)``, 0 where there is none."""
    os.makedirs(os.path.dirname(path), exist_ok=True)
    Image.fromarray(np.round(disp * 256).astype(np.uint16)).save(path)


def write_jpeg(path, image: np.ndarray) -> np.ndarray:
    """Writes a JPEG; returns the image as it reads back (JPEG is lossy)."""
    os.makedirs(os.path.dirname(path), exist_ok=True)
    Image.fromarray(image).save(path, quality=95)
    with Image.open(path) as written:
        return np.array(written.convert("RGB"))


def write_png16(path, values: np.ndarray) -> None:
    """A 16-bit grey PNG of ``values`` (``0..65535``)."""
    os.makedirs(os.path.dirname(path), exist_ok=True)
    Image.fromarray(np.asarray(values).astype(np.uint16)).save(path)


def write_mask(path, mask: np.ndarray) -> None:
    os.makedirs(os.path.dirname(path), exist_ok=True)
    Image.fromarray(mask.astype(np.uint8)).save(path)


def write_pfm(path, disp: np.ndarray) -> None:
    os.makedirs(os.path.dirname(path), exist_ok=True)
    io.write_pfm(path, disp)


def _images(rng, height=HEIGHT, width=WIDTH):
    return (rng.integers(0, 256, (height, width, 3), dtype=np.uint8),
            rng.integers(0, 256, (height, width, 3), dtype=np.uint8))


def _disparity(rng, low=0.5, high=60.0, height=HEIGHT, width=WIDTH):
    return rng.uniform(low, high, (height, width)).astype(np.float32)


def _nonocc(rng, height=HEIGHT, width=WIDTH):
    """255 (non-occluded), 128 (occluded) and 0 (unknown) at random."""
    return rng.choice(np.array([255, 128, 0], np.uint8), (height, width), p=[0.6, 0.25, 0.15])


def make_sceneflow(root, pass_name="finalpass", split="TRAIN", seed=0, height=HEIGHT, width=WIDTH) -> List[Written]:
    """Two FlyingThings3D frames, one Monkaa, one Driving (TRAIN; TEST: FlyingThings3D only), dense
    ground truth with some ``|disp| >= 1024`` (not valid) and negative values."""
    rng = np.random.default_rng(seed)
    frames = [f"{split}/A/0000/0006", f"{split}/B/0001/0007"]
    if split == "TRAIN":
        frames += ["TRAIN/a_rain_of_stones_x2/0000", "TRAIN/15mm_focallength/scene_forwards/fast/0001"]
    written = []
    for frame in frames:
        sequence, name = os.path.split(frame)
        left, right = _images(rng, height, width)
        disp = _disparity(rng, -5.0, 60.0, height, width)
        disp[0, :3] = 1024.0
        disp[1, :2] = -2000.0
        write_rgb(os.path.join(root, f"frames_{pass_name}", sequence, "left", name + ".png"), left)
        write_rgb(os.path.join(root, f"frames_{pass_name}", sequence, "right", name + ".png"), right)
        write_pfm(os.path.join(root, "disparity", sequence, "left", name + ".pfm"), disp)
        written.append(Written(left, right, disp))
    return written


KITTI_NAMES = {2012: ("colored_0", "colored_1", "disp_occ", "disp_noc"),
               2015: ("image_2", "image_3", "disp_occ_0", "disp_noc_0")}


def make_kitti(root, year, n=2, split="training", seed=0, height=HEIGHT, width=WIDTH) -> List[Written]:
    """``n`` KITTI pairs (``*_10.png``; a ``*_11.png`` left image too, which is no pair); sparse ground
    truth (about a third 0) whose non-occluded subset drops some more."""
    rng = np.random.default_rng(seed + year)
    left_dir, right_dir, occ_dir, noc_dir = KITTI_NAMES[year]
    written = []
    for i in range(n):
        name = f"{i:06d}_10.png"
        left, right = _images(rng, height, width)
        write_rgb(os.path.join(root, split, left_dir, name), left)
        write_rgb(os.path.join(root, split, right_dir, name), right)
        write_rgb(os.path.join(root, split, left_dir, f"{i:06d}_11.png"), right)
        if split != "training":
            written.append(Written(left, right, None))
            continue
        disp = np.round(_disparity(rng, 0.5, 200.0, height, width) * 256) / 256
        disp[rng.random((height, width)) < 0.35] = 0
        noc = np.where(rng.random((height, width)) < 0.3, 0, disp)
        write_kitti(os.path.join(root, "training", occ_dir, name), disp)
        write_kitti(os.path.join(root, "training", noc_dir, name), noc)
        written.append(Written(left, right, disp.astype(np.float32), disp_noc=noc.astype(np.float32)))
    return written


def make_middlebury2014(root, scenes=("Adirondack", "Jadeplant"), seed=0, height=HEIGHT, width=WIDTH) -> List[Written]:
    """Scenes with ``im0``, ``im1E``, ``im1L``, ``im1`` (three pairs each, in that order) and a
    ``disp0.pfm`` with ``inf`` (unknown) and 0 entries."""
    rng = np.random.default_rng(seed)
    written = []
    for scene in scenes:
        folder = os.path.join(root, "2014", scene)
        left = _images(rng, height, width)[0]
        disp = _disparity(rng, height=height, width=width)
        disp[0, :4], disp[2, 5] = np.inf, 0.0
        write_rgb(os.path.join(folder, "im0.png"), left)
        write_pfm(os.path.join(folder, "disp0.pfm"), disp)
        for suffix in ("E", "L", ""):
            right = _images(rng, height, width)[1]
            write_rgb(os.path.join(folder, f"im1{suffix}.png"), right)
            written.append(Written(left, right, disp))
    return written


def make_middeval3(root, resolution="H", n=2, seed=0, height=HEIGHT, width=WIDTH) -> List[Written]:
    """MiddEval3 training scenes with ``inf`` where unknown and a 0/128/255 ``mask0nocc.png``."""
    rng = np.random.default_rng(seed)
    written = []
    for i in range(n):
        folder = os.path.join(root, "MiddEval3", f"training{resolution}", f"Scene{i}")
        left, right = _images(rng, height, width)
        disp = _disparity(rng, height=height, width=width)
        nonocc = _nonocc(rng, height, width)
        disp[nonocc == 0] = np.inf
        write_rgb(os.path.join(folder, "im0.png"), left)
        write_rgb(os.path.join(folder, "im1.png"), right)
        write_pfm(os.path.join(folder, "disp0GT.pfm"), disp)
        write_mask(os.path.join(folder, "mask0nocc.png"), nonocc)
        written.append(Written(left, right, disp, nonocc))
    return written


def make_eth3d(root, scenes=("delivery_area_1l", "playground_2l", "terrains_1s"), seed=0, height=HEIGHT,
               width=WIDTH) -> List[Written]:
    """ETH3D two-view training scenes: ``inf`` where unknown, a 0/128/255 ``mask0nocc.png``, one
    disparity ``>= 1024`` (not valid)."""
    rng = np.random.default_rng(seed)
    written = []
    for scene in scenes:
        left, right = _images(rng, height, width)
        disp = _disparity(rng, 0.2, 30.0, height, width)
        nonocc = _nonocc(rng, height, width)
        disp[nonocc == 0] = np.inf
        disp[1, 1] = 2000.0
        write_rgb(os.path.join(root, "two_view_training", scene, "im0.png"), left)
        write_rgb(os.path.join(root, "two_view_training", scene, "im1.png"), right)
        write_pfm(os.path.join(root, "two_view_training_gt", scene, "disp0GT.pfm"), disp)
        write_mask(os.path.join(root, "two_view_training_gt", scene, "mask0nocc.png"), nonocc)
        written.append(Written(left, right, disp, nonocc))
    return written


def _pfm_truth(rng, height, width, low=0.5, high=60.0):
    """A disparity map with ``inf`` (unknown), 0, and one value >= 1024."""
    disp = _disparity(rng, low, high, height, width)
    disp[0, :3], disp[2, 5], disp[3, 3] = np.inf, 0.0, 1500.0
    return disp


def make_tartanair(root, seed=0, height=HEIGHT, width=WIDTH) -> List[Written]:
    """Two trajectories (``<env>/<env>/<Easy|Hard>/P00x``, the official's four levels), three frames in
    all, with depths (``.npy``, float32 metres) whose ``80 / depth`` is exact, one ``>= 1024`` (not valid)
    and some 0 (``inf``, not valid)."""
    rng = np.random.default_rng(seed)
    depths = np.array([0.0625, 0.125, 0.25, 0.5, 1.0, 2.0, 4.0, 5.0, 8.0, 10.0, 16.0, 20.0, 40.0, 160.0], np.float32)
    written = []
    for sequence, frame in (("abandonedfactory/abandonedfactory/Easy/P000", "000000"),
                            ("abandonedfactory/abandonedfactory/Easy/P000", "000001"),
                            ("amusement/amusement/Hard/P002", "000000")):
        folder = os.path.join(root, sequence)
        left, right = _images(rng, height, width)
        depth = rng.choice(depths, (height, width))
        depth[0, 0], depth[1, 1], depth[1, 2] = 0.0625, 0.0, 1e4
        write_rgb(os.path.join(folder, "image_left", f"{frame}_left.png"), left)
        write_rgb(os.path.join(folder, "image_right", f"{frame}_right.png"), right)
        os.makedirs(os.path.join(folder, "depth_left"), exist_ok=True)
        np.save(os.path.join(folder, "depth_left", f"{frame}_left_depth.npy"), depth)
        with np.errstate(divide="ignore"):
            written.append(Written(left, right, (np.float32(80) / depth).astype(np.float32)))
    return written


def sintel_rgb(disp: np.ndarray) -> np.ndarray:
    """Sintel's disparity PNG encoding of multiples of 2**-14 below 1024: R * 4 + G / 2**6 + B / 2**14."""
    steps = np.round(disp * 2 ** 14).astype(np.int64)
    return np.stack([steps >> 16, (steps >> 8) & 255, steps & 255], axis=-1).astype(np.uint8)


def make_sintel(root, scenes=("alley_1", "bamboo_2"), frames=("frame_0001", "frame_0002"), seed=0,
                height=HEIGHT, width=WIDTH) -> List[Written]:
    """Sintel Stereo's clean and final passes of ``scenes`` x ``frames`` (loader order: clean, then final),
    their RGB-encoded disparities (exact multiples of 2**-14, some >= 256, some 0) and 0/255 occlusion
    masks (and an ``outofframe/`` mask, which the official ignores)."""
    rng = np.random.default_rng(seed)
    truth = {}
    for scene in scenes:
        for frame in frames:
            disp = (rng.integers(0, 2 ** 24, (height, width)) / 2 ** 14).astype(np.float32)
            disp[0, :2], disp[1, 1] = 0.0, 300.25
            occlusion = np.where(rng.random((height, width)) < 0.25, 255, 0).astype(np.uint8)
            Image.fromarray(sintel_rgb(disp)).save(_made(os.path.join(root, "training", "disparities", scene,
                                                                      frame + ".png")))
            write_mask(os.path.join(root, "training", "occlusions", scene, frame + ".png"), occlusion)
            write_mask(os.path.join(root, "training", "outofframe", scene, frame + ".png"),
                       np.where(rng.random((height, width)) < 0.1, 255, 0))
            truth[scene, frame] = disp, occlusion
    written = []
    for pass_name in ("clean", "final"):
        for scene in scenes:
            for frame in frames:
                left, right = _images(rng, height, width)
                write_rgb(os.path.join(root, "training", f"{pass_name}_left", scene, frame + ".png"), left)
                write_rgb(os.path.join(root, "training", f"{pass_name}_right", scene, frame + ".png"), right)
                disp, occlusion = truth[scene, frame]
                written.append(Written(left, right, disp, occlusion=occlusion))
    return written


def _made(path):
    os.makedirs(os.path.dirname(path), exist_ok=True)
    return path


def make_instereo2k(root, seed=0, height=HEIGHT, width=WIDTH) -> List[Written]:
    """Two ``train/<part>/<id>`` pairs and one ``test/<id>`` (loader order: test first) with 16-bit
    ``left_disp.png`` = disparity * 100 (some 0, not valid)."""
    rng = np.random.default_rng(seed)
    written = []
    for folder in ("test/000050", "train/part1/000001", "train/part2/000000"):
        left, right = _images(rng, height, width)
        values = rng.integers(1, 65536, (height, width))
        values[rng.random((height, width)) < 0.3] = 0
        write_rgb(os.path.join(root, folder, "left.png"), left)
        write_rgb(os.path.join(root, folder, "right.png"), right)
        write_png16(os.path.join(root, folder, "left_disp.png"), values)
        written.append(Written(left, right, values.astype(np.float32) / np.float32(100)))
    return written


def make_crestereo(root, seed=0, height=HEIGHT, width=WIDTH) -> List[Written]:
    """CREStereo pairs in two subsets (JPEG views; 16-bit ``<id>_left.disp.png`` = disparity * 32, some
    0, some >= 1024, and a ``_right.disp.png`` no pair reads)."""
    rng = np.random.default_rng(seed)
    written = []
    for subset, name in (("hole", "0a1b"), ("tree", "0000"), ("tree", "0001")):
        stem = os.path.join(root, subset, name)
        left, right = _images(rng, height, width)
        left, right = write_jpeg(stem + "_left.jpg", left), write_jpeg(stem + "_right.jpg", right)
        values = rng.integers(0, 6400, (height, width))
        values[0, :3], values[1, 1] = 0, 40000
        write_png16(stem + "_left.disp.png", values)
        write_png16(stem + "_right.disp.png", values[:, ::-1])
        written.append(Written(left, right, values.astype(np.float32) / np.float32(32)))
    return written


FALLINGTHINGS_FX = 768.1605  # the published left camera's


def make_fallingthings(root, seed=0, height=HEIGHT, width=WIDTH) -> List[Written]:
    """Two ``mixed/<scene>`` folders (three frames in all) with JPEG views, 16-bit ``.left.depth.png``
    (1e-4 m; some 0: ``inf`` disparity, and some so near that the disparity is >= 1024) and each folder's
    ``_camera_settings.json`` (the left camera's fx; the right one's differs), plus a ``single/`` frame a
    level deeper, outside the official pattern."""
    rng = np.random.default_rng(seed)
    written = []
    for scene, frame in (("mixed/kitchen_0", "000000"), ("mixed/kitchen_0", "000001"), ("mixed/temple_3", "000000")):
        folder = os.path.join(root, scene)
        fx = FALLINGTHINGS_FX + (scene == "mixed/temple_3")  # one camera per folder
        settings = {"camera_settings": [
            {"name": "left", "intrinsic_settings": {"fx": fx, "fy": fx, "cx": width / 2, "cy": height / 2, "s": 0}},
            {"name": "right", "intrinsic_settings": {"fx": 2 * fx, "fy": fx, "cx": width / 2, "cy": height / 2}}]}
        os.makedirs(folder, exist_ok=True)
        with open(os.path.join(folder, "_camera_settings.json"), "w") as file:
            json.dump(settings, file)
        left, right = _images(rng, height, width)
        left = write_jpeg(os.path.join(folder, f"{frame}.left.jpg"), left)
        right = write_jpeg(os.path.join(folder, f"{frame}.right.jpg"), right)
        depth = rng.integers(500, 65536, (height, width))
        depth[0, :2], depth[1, 1] = 0, 300
        write_png16(os.path.join(folder, f"{frame}.left.depth.png"), depth)
        with np.errstate(divide="ignore"):
            written.append(Written(left, right, np.float32(fx * 6.0 * 100) / depth.astype(np.float32)))
    single = os.path.join(root, "single", "002_master_chef_can_16k", "kitchen_0")
    write_jpeg(os.path.join(single, "000000.left.jpg"), _images(rng, height, width)[0])
    return written


def make_carla(root, scenes=("Town01_0000", "Town02_0003"), seed=0, height=HEIGHT, width=WIDTH) -> List[Written]:
    """CARLA high-res scenes (``trainingF/<scene>``) with PFM disparities: ``inf``, 0 and ``>= 1024``."""
    rng = np.random.default_rng(seed)
    written = []
    for scene in scenes:
        folder = os.path.join(root, "trainingF", scene)
        left, right = _images(rng, height, width)
        disp = _pfm_truth(rng, height, width)
        write_rgb(os.path.join(folder, "im0.png"), left)
        write_rgb(os.path.join(folder, "im1.png"), right)
        write_pfm(os.path.join(folder, "disp0GT.pfm"), disp)
        written.append(Written(left, right, disp))
    return written


def make_middlebury_views(root, year, scenes=("Art", "Books"), seed=0, height=HEIGHT, width=WIDTH) -> List[Written]:
    """Middlebury 2005 / 2006 scenes, ten pairs each (``view1``/``view5``, then Illum1-3 x Exp0-2), one
    8-bit ``disp1.png`` per scene (disparity = value, some 0)."""
    rng = np.random.default_rng(seed + year)
    written = []
    for scene in scenes:
        folder = os.path.join(root, str(year), scene)
        disp = rng.integers(1, 256, (height, width))
        disp[rng.random((height, width)) < 0.2] = 0
        write_mask(os.path.join(folder, "disp1.png"), disp)
        write_mask(os.path.join(folder, "disp5.png"), disp[:, ::-1])  # the right view's, which no pair reads
        for variant in [""] + [f"Illum{i}/Exp{e}" for i in "123" for e in "012"]:
            left, right = _images(rng, height, width)
            write_rgb(os.path.join(folder, variant, "view1.png"), left)
            write_rgb(os.path.join(folder, variant, "view5.png"), right)
            written.append(Written(left, right, disp.astype(np.float32)))
    return written


def make_middlebury2021(root, seed=0, height=HEIGHT, width=WIDTH) -> List[Written]:
    """Middlebury 2021 scenes (``2021/data/<scene>``): ``artroom1`` with its ambient L0 exposures 0 and 2
    (no 1), ``bandsaw1`` with none; ``disp0.pfm`` with ``inf``, 0 and ``>= 1024`` (valid: a sparse set)."""
    rng = np.random.default_rng(seed)
    written = []
    for scene, exposures in (("artroom1", ("0", "2")), ("bandsaw1", ())):
        folder = os.path.join(root, "2021", "data", scene)
        disp = _pfm_truth(rng, height, width)
        write_pfm(os.path.join(folder, "disp0.pfm"), disp)
        for left_name, right_name in [("im0.png", "im1.png")] + [(f"ambient/L0/im0e{e}.png", f"ambient/L0/im1e{e}.png")
                                                                 for e in exposures]:
            left, right = _images(rng, height, width)
            write_rgb(os.path.join(folder, left_name), left)
            write_rgb(os.path.join(folder, right_name), right)
            written.append(Written(left, right, disp))
    return written


VKITTI2_BASELINE_FOCAL = 0.532725 * 725.0087


def make_vkitti2(root, seed=0, height=HEIGHT, width=WIDTH) -> List[Written]:
    """Virtual KITTI 2 frames of two scene variations (JPEG views of Camera_0 and Camera_1) with 16-bit
    depth PNGs in cm: the sky (65535) and 0 decode as disparity 0, a depth of 10 cm as >= 1024."""
    rng = np.random.default_rng(seed)
    written = []
    for variation, frame in (("Scene01/15-deg-left", "00000"), ("Scene01/15-deg-left", "00001"),
                             ("Scene02/clone", "00000")):
        frames = os.path.join(root, variation, "frames")
        left, right = _images(rng, height, width)
        left = write_jpeg(os.path.join(frames, "rgb", "Camera_0", f"rgb_{frame}.jpg"), left)
        right = write_jpeg(os.path.join(frames, "rgb", "Camera_1", f"rgb_{frame}.jpg"), right)
        depth = rng.integers(100, 60000, (height, width))
        depth[0, :3], depth[1, 1], depth[2, 2] = 65535, 0, 10
        write_png16(os.path.join(frames, "depth", "Camera_0", f"depth_{frame}.png"), depth)
        write_png16(os.path.join(frames, "depth", "Camera_1", f"depth_{frame}.png"), depth[:, ::-1])
        metres = (depth / 100).astype(np.float32)
        near = (metres > 0) & (metres < 655)
        with np.errstate(divide="ignore"):
            disp = np.where(near, np.float32(VKITTI2_BASELINE_FOCAL) / metres, 0).astype(np.float32)
        written.append(Written(left, right, disp))
    return written


# The official fetch_dataloader's mixtures (core/stereo_datasets.py), in its order: (part label, weight).
OFFICIAL_MIX_STAGES = {
    "eth3d_train": [("tartanair", 1), ("sceneflow", 1), ("sintel", 50), ("eth3d", 1000), ("instereo2k", 100),
                    ("crestereo", 2)],
    "eth3d_finetune": [("eth3d", 1000), ("instereo2k", 10), ("crestereo", 1)],
    "middlebury_train": [("tartanair", 1), ("sceneflow", 1), ("fallingthings", 1), ("instereo2k", 50), ("carla", 50),
                         ("crestereo", 1), ("middlebury2005", 200), ("middlebury2006", 200), ("middlebury2014", 200),
                         ("middlebury2021", 200), ("middeval3 H", 200)],
    "middlebury_finetune": [("crestereo", 1), ("instereo2k", 50), ("carla", 50), ("middlebury2005", 200),
                            ("middlebury2006", 200), ("middlebury2014", 200), ("middlebury2021", 200),
                            ("middeval3 H", 200), ("middeval3 F", 200), ("fallingthings", 10)],
}


def make_mix_parts(root, height=HEIGHT, width=WIDTH) -> Dict[str, List[Written]]:
    """Every part of every official mixture below ``root/<the official /data/StereoDatasets folder>``
    (``sceneflow/``, ``eth3d/``, ``tartanair/``, ``sintelstereo/``, ``instereo2k/``, ``crestereo/``,
    ``fallingthings/``, ``carla-highres/``, ``middlebury/`` with 2005, 2006, 2014, 2021 and MiddEval3 H and
    F); per part label (:data:`OFFICIAL_MIX_STAGES`'), its pairs as written."""
    size = {"height": height, "width": width}
    middlebury = os.path.join(root, "middlebury")
    return {
        "sceneflow": make_sceneflow(os.path.join(root, "sceneflow"), **size),
        "eth3d": make_eth3d(os.path.join(root, "eth3d"), **size),
        "tartanair": make_tartanair(os.path.join(root, "tartanair"), **size),
        "sintel": make_sintel(os.path.join(root, "sintelstereo"), **size),
        "instereo2k": make_instereo2k(os.path.join(root, "instereo2k"), **size),
        "crestereo": make_crestereo(os.path.join(root, "crestereo"), **size),
        "fallingthings": make_fallingthings(os.path.join(root, "fallingthings"), **size),
        "carla": make_carla(os.path.join(root, "carla-highres"), **size),
        "middlebury2005": make_middlebury_views(middlebury, 2005, **size),
        "middlebury2006": make_middlebury_views(middlebury, 2006, **size),
        "middlebury2014": make_middlebury2014(middlebury, **size),
        "middlebury2021": make_middlebury2021(middlebury, **size),
        "middeval3 H": make_middeval3(middlebury, "H", **size),
        "middeval3 F": make_middeval3(middlebury, "F", n=3, seed=1, **size),
    }
