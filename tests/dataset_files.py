"""Tiny copies of the public datasets' folder layouts, in their real file formats (PNGs written with
Pillow, PFMs with igevpp.io.write_pfm), for the loader and evaluation tests.

Every maker returns, per pair in the loaders' order, what it wrote: the images and the ground truth
as numpy arrays.
"""

import dataclasses
import os
from typing import List, Optional

import numpy as np
from PIL import Image

from igevpp import io

HEIGHT, WIDTH = 12, 20


@dataclasses.dataclass
class Written:
    """One pair as written: ``uint8`` ``[H, W, 3]`` images, ``float32`` ``[H, W]`` disparities (KITTI:
    multiples of 1/256, 0 = none) and ``uint8`` ``[H, W]`` masks (255 = non-occluded)."""

    left: np.ndarray
    right: np.ndarray
    disp: np.ndarray
    nonocc: Optional[np.ndarray] = None
    disp_noc: Optional[np.ndarray] = None


def write_rgb(path, image: np.ndarray) -> None:
    os.makedirs(os.path.dirname(path), exist_ok=True)
    Image.fromarray(image).save(path)


def write_kitti(path, disp: np.ndarray) -> None:
    """A KITTI 16-bit disparity PNG: ``round(disp * 256)``, 0 where there is none."""
    os.makedirs(os.path.dirname(path), exist_ok=True)
    Image.fromarray(np.round(disp * 256).astype(np.uint16)).save(path)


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
