"""Where the public stereo datasets keep their files: their published folder layouts, found by the
folder rules of the official loaders (IGEV++'s ``core/stereo_datasets.py``), for training
(:mod:`igevpp.datasets.training`) and evaluation (:mod:`igevpp.evaluate`) alike.

Each function lists a dataset's pairs under a root folder, sorted by path (the official order), and
checks that every file a pair names exists. Where a folder holds no pair of the layout, it raises
:class:`DatasetNotFoundError` naming the patterns it looked for. Unlike the official loaders, which
sort the left images and the disparities separately and zip the lists, a pair's files are found
from its left image's path, so a missing file is reported instead of shifting every later pair.
"""

import dataclasses
import glob
import os
from typing import List, Optional, Sequence

SCENEFLOW_PASSES = ("finalpass", "cleanpass")
# Scene Flow's subsets in the official merged tree frames_<pass>/<split>/: the folders between the
# split and left/ (FlyingThings3D <A|B|C>/<seq>, Monkaa <scene>, Driving <focal>/<direction>/<speed>).
# The official TEST split is FlyingThings3D only.
SCENEFLOW_SUBSETS = (("FlyingThings3D", "*/*"), ("Monkaa", "*"), ("Driving", "*/*/*"))
KITTI_FOLDERS = {  # left, right, all ground truth, non-occluded ground truth
    2012: ("colored_0", "colored_1", "disp_occ", "disp_noc"),
    2015: ("image_2", "image_3", "disp_occ_0", "disp_noc_0"),
}
MIDDLEBURY_RESOLUTIONS = ("F", "H", "Q")
# Middlebury 2014: each scene's left image against its right image under the official's three
# exposure/lighting variants (im1E, im1L, im1), all with the one disp0.pfm.
MIDDLEBURY_2014_RIGHTS = ("im1E.png", "im1L.png", "im1.png")
# Middlebury 2005 / 2006: each scene's view1/view5 pair, then the same pair under every lighting and
# exposure (the official order: Illum1/Exp0, Illum1/Exp1, ..., Illum3/Exp2), all with the one disp1.png.
MIDDLEBURY_VIEWS_VARIANTS = ("",) + tuple(os.path.join(f"Illum{illum}", f"Exp{exposure}")
                                          for illum in "123" for exposure in "012")
# Middlebury 2021: each scene's im0/im1 pair, then its ambient/L0 exposures that exist (im0e<s>/im1e<s>).
MIDDLEBURY_2021_EXPOSURES = ("0", "1", "2", "3")


class DatasetNotFoundError(FileNotFoundError):
    """A folder holds no pair of a dataset's layout, or a pair lacks one of its files."""


@dataclasses.dataclass(frozen=True)
class StereoPair:
    """The files of one stereo pair.

    Attributes:
        name: The pair's path below the dataset root (shown in logs; KITTI: the file name).
        left, right: The images.
        disparity: The left view's ground truth (a disparity ``.pfm`` or ``.png``, or a depth ``.png`` /
            ``.npy``: :mod:`igevpp.datasets.training` decodes each dataset's); ``None`` in a test split.
        nonocc: MiddEval3's / ETH3D's ``mask0nocc.png`` (255 = non-occluded), else ``None``.
        disparity_noc: KITTI's non-occluded ground truth (``disp_noc*``) where asked for, else ``None``.
        occlusion: Sintel Stereo's ``occlusions/<scene>/frame_*.png`` (0 = visible in both views), else
            ``None``.
        camera: FallingThings' ``_camera_settings.json`` (the focal length of its depth), else ``None``.
    """

    name: str
    left: str
    right: str
    disparity: Optional[str] = None
    nonocc: Optional[str] = None
    disparity_noc: Optional[str] = None
    occlusion: Optional[str] = None
    camera: Optional[str] = None


def _within(root: str, folder: str) -> str:
    """``root/folder`` if that is a directory, else ``root``: a root may be the folder or its parent."""
    inner = os.path.join(root, folder)
    return inner if os.path.isdir(inner) else root


def _glob(root: str, pattern: str) -> List[str]:
    return sorted(glob.glob(os.path.join(glob.escape(root), pattern)))


def _checked(dataset: str, root: str, patterns: Sequence[str], pairs: List[StereoPair]) -> List[StereoPair]:
    """``pairs``, once every file they name exists and there is at least one.

    Raises:
        DatasetNotFoundError: No pair (naming ``patterns`` below ``root``), or a pair's file is missing.
    """
    if not os.path.isdir(root):
        raise DatasetNotFoundError(f"{root} is not a directory (the {dataset} root)")
    if not pairs:
        raise DatasetNotFoundError(f"{root}: no {dataset} samples found (expected {' or '.join(patterns)})")
    for pair in pairs:
        for field in ("right", "disparity", "nonocc", "disparity_noc", "occlusion", "camera"):
            path = getattr(pair, field)
            if path is not None and not os.path.isfile(path):
                raise DatasetNotFoundError(f"{dataset}: missing {path} (the {field} file of {pair.left})")
    return pairs


def sceneflow(root: str, split: str = "TRAIN", pass_name: str = "finalpass") -> List[StereoPair]:
    """Scene Flow in the official merged tree::

        root/frames_<pass>/<split>/<subset folders>/{left,right}/<frame>.png
        root/disparity/<split>/<subset folders>/left/<frame>.pfm

    Args:
        root: The folder holding ``frames_<pass>/`` and ``disparity/``.
        split: ``"TRAIN"`` (FlyingThings3D, Monkaa and Driving, in that order, as the official) or
            ``"TEST"`` (FlyingThings3D only).
        pass_name: ``"finalpass"`` or ``"cleanpass"``.

    Returns:
        list: The pairs; names are paths below ``frames_<pass>/``.

    Raises:
        ValueError: Unknown ``split`` or ``pass_name``.
        DatasetNotFoundError: See :func:`_checked`.
    """
    if split not in ("TRAIN", "TEST"):
        raise ValueError(f"sceneflow: split must be TRAIN or TEST, got {split!r}")
    if pass_name not in SCENEFLOW_PASSES:
        raise ValueError(f"sceneflow: pass_name must be one of {', '.join(SCENEFLOW_PASSES)}, got {pass_name!r}")
    frames = os.path.join(root, f"frames_{pass_name}")
    subsets = SCENEFLOW_SUBSETS if split == "TRAIN" else SCENEFLOW_SUBSETS[:1]
    patterns = [os.path.join(f"frames_{pass_name}", split, folders, "left", "*.png") for _, folders in subsets]
    pairs = []
    for pattern in patterns:
        for left in _glob(root, pattern):
            sequence, frame = os.path.dirname(os.path.dirname(left)), os.path.basename(left)
            below = os.path.relpath(sequence, frames)  # <split>/<subset folders>
            right = os.path.join(sequence, "right", frame)
            disparity = os.path.join(root, "disparity", below, "left", os.path.splitext(frame)[0] + ".pfm")
            pairs.append(StereoPair(os.path.join(below, frame), left, right, disparity))
    return _checked("sceneflow", root, patterns, pairs)


def kitti(root: str, year: int, split: str = "training", with_noc: bool = False) -> List[StereoPair]:
    """KITTI 2012 or 2015, the first frame of each pair (``*_10.png``)::

        2012: <split>/{colored_0,colored_1}/<id>_10.png, training/{disp_occ,disp_noc}/<id>_10.png
        2015: <split>/{image_2,image_3}/<id>_10.png, training/{disp_occ_0,disp_noc_0}/<id>_10.png

    Args:
        root: The year's folder (holding ``training/``), or the folder holding ``2012/`` / ``2015/`` as
            the official ``kitti/2012``, ``kitti/2015``.
        year: 2012 or 2015.
        split: ``"training"`` (with ground truth) or ``"testing"`` (none).
        with_noc: Also name (and require) the non-occluded ground truth of ``training``.

    Raises:
        ValueError: Unknown ``year`` or ``split``.
        DatasetNotFoundError: See :func:`_checked`.
    """
    if year not in KITTI_FOLDERS:
        raise ValueError(f"kitti: year must be 2012 or 2015, got {year!r}")
    if split not in ("training", "testing"):
        raise ValueError(f"kitti: split must be training or testing, got {split!r}")
    base = _within(root, str(year))
    left_folder, right_folder, occ_folder, noc_folder = KITTI_FOLDERS[year]
    pattern = os.path.join(split, left_folder, "*_10.png")
    truth = split == "training"
    pairs = [StereoPair(name, left, os.path.join(base, split, right_folder, name),
                        os.path.join(base, split, occ_folder, name) if truth else None,
                        disparity_noc=os.path.join(base, split, noc_folder, name) if truth and with_noc else None)
             for left, name in ((path, os.path.basename(path)) for path in _glob(base, pattern))]
    return _checked(f"kitti{year}", base, [pattern], pairs)


def middlebury2014(root: str) -> List[StereoPair]:
    """Middlebury 2014 (the perfectly rectified training scenes), three pairs per scene::

        2014/<scene>/{im0.png, im1E.png, im1L.png, im1.png, disp0.pfm}

    Args:
        root: The ``2014`` folder or the folder holding it (the official ``middlebury/2014``).

    Raises:
        DatasetNotFoundError: See :func:`_checked`.
    """
    base = _within(root, "2014")
    pattern = os.path.join("*", "im0.png")
    pairs = []
    for left in _glob(base, pattern):
        scene = os.path.dirname(left)
        for right in MIDDLEBURY_2014_RIGHTS:
            pairs.append(StereoPair(os.path.join(os.path.basename(scene), right), left, os.path.join(scene, right),
                                    os.path.join(scene, "disp0.pfm")))
    return _checked("middlebury2014", base, [pattern], pairs)


def middeval3(root: str, resolution: str = "F") -> List[StereoPair]:
    """MiddEval3's training scenes at one resolution::

        MiddEval3/training<F|H|Q>/<scene>/{im0.png, im1.png, disp0GT.pfm, mask0nocc.png}

    Args:
        root: ``MiddEval3`` or the folder holding it.
        resolution: ``"F"``, ``"H"`` or ``"Q"``.

    Raises:
        ValueError: Unknown ``resolution``.
        DatasetNotFoundError: See :func:`_checked`.
    """
    if resolution not in MIDDLEBURY_RESOLUTIONS:
        raise ValueError(f"middeval3: resolution must be F, H or Q, got {resolution!r}")
    base = _within(root, "MiddEval3")
    pattern = os.path.join(f"training{resolution}", "*", "im0.png")
    pairs = []
    for left in _glob(base, pattern):
        scene = os.path.dirname(left)
        pairs.append(StereoPair(os.path.relpath(scene, base), left, os.path.join(scene, "im1.png"),
                                os.path.join(scene, "disp0GT.pfm"), os.path.join(scene, "mask0nocc.png")))
    return _checked("middeval3", base, [pattern], pairs)


def eth3d(root: str) -> List[StereoPair]:
    """ETH3D's two-view training scenes::

        two_view_training/<scene>/{im0.png, im1.png}
        two_view_training_gt/<scene>/{disp0GT.pfm, mask0nocc.png}

    Args:
        root: The folder holding ``two_view_training/`` and ``two_view_training_gt/``.

    Raises:
        DatasetNotFoundError: See :func:`_checked`.
    """
    pattern = os.path.join("two_view_training", "*", "im0.png")
    pairs = []
    for left in _glob(root, pattern):
        scene = os.path.dirname(left)
        truth = os.path.join(root, "two_view_training_gt", os.path.basename(scene))
        pairs.append(StereoPair(os.path.relpath(scene, root), left, os.path.join(scene, "im1.png"),
                                os.path.join(truth, "disp0GT.pfm"), os.path.join(truth, "mask0nocc.png")))
    return _checked("eth3d", root, [pattern], pairs)


def middlebury_views(root: str, year: int) -> List[StereoPair]:
    """Middlebury 2005 or 2006, ten pairs per scene (the official's)::

        <year>/<scene>/{view1.png, view5.png, disp1.png}
        <year>/<scene>/Illum<1-3>/Exp<0-2>/{view1.png, view5.png}

    Each scene's ``view1``/``view5`` pair, then the same views under the nine lighting/exposure variants
    (:data:`MIDDLEBURY_VIEWS_VARIANTS`), all with ``disp1.png`` (8-bit, disparity = value, 0 = unknown).

    Args:
        root: The ``2005`` / ``2006`` folder or the folder holding it (the official ``middlebury/``).
        year: 2005 or 2006.

    Raises:
        ValueError: Another ``year``.
        DatasetNotFoundError: See :func:`_checked`.
    """
    if year not in (2005, 2006):
        raise ValueError(f"middlebury_views: year must be 2005 or 2006, got {year!r}")
    base = _within(root, str(year))
    pattern = os.path.join("*", "view1.png")
    pairs = []
    for scene in (os.path.dirname(path) for path in _glob(base, pattern)):
        for variant in MIDDLEBURY_VIEWS_VARIANTS:
            views = os.path.join(scene, variant)
            pairs.append(StereoPair(os.path.relpath(os.path.join(views, "view5.png"), base),
                                    os.path.join(views, "view1.png"), os.path.join(views, "view5.png"),
                                    os.path.join(scene, "disp1.png")))
    for pair in pairs:  # the variants' left images (the scene's own is the pattern's)
        if not os.path.isfile(pair.left):
            raise DatasetNotFoundError(f"middlebury{year}: missing {pair.left} (the left file of "
                                       f"{pair.name})")
    return _checked(f"middlebury{year}", base, [pattern], pairs)


def middlebury2021(root: str) -> List[StereoPair]:
    """Middlebury 2021 (the mobile-phone scenes), each scene's pair and its ambient exposures::

        2021/data/<scene>/{im0.png, im1.png, disp0.pfm}
        2021/data/<scene>/ambient/L0/{im0e<s>.png, im1e<s>.png}   (s = 0..3, those whose im0e<s> exists)

    Args:
        root: The ``2021`` folder or the folder holding it (the official ``middlebury/``).

    Raises:
        DatasetNotFoundError: See :func:`_checked`.
    """
    base = _within(root, "2021")
    pattern = os.path.join("data", "*", "im0.png")
    pairs = []
    for left in _glob(base, pattern):
        scene = os.path.dirname(left)
        disparity = os.path.join(scene, "disp0.pfm")
        pairs.append(StereoPair(os.path.relpath(scene, base), left, os.path.join(scene, "im1.png"), disparity))
        ambient = os.path.join(scene, "ambient", "L0")
        for exposure in MIDDLEBURY_2021_EXPOSURES:
            exposed = os.path.join(ambient, f"im0e{exposure}.png")
            if os.path.isfile(exposed):
                pairs.append(StereoPair(os.path.relpath(exposed, base), exposed,
                                        os.path.join(ambient, f"im1e{exposure}.png"), disparity))
    return _checked("middlebury2021", base, [pattern], pairs)


def _replace_suffix(name: str, suffix: str, new: str) -> str:
    """``name`` with its ending ``suffix`` replaced by ``new`` (``name + new`` where it lacks it, a file
    that will be reported missing)."""
    return name[:-len(suffix)] + new if name.endswith(suffix) else name + new


def tartanair(root: str) -> List[StereoPair]:
    """TartanAir's stereo frames with the left view's depth (the official's four folder levels, e.g.
    ``<env>/<env>/<Easy|Hard>/P000``)::

        */*/*/*/image_left/<id>_left.png, .../image_right/<id>_right.png, .../depth_left/<id>_left_depth.npy

    Args:
        root: The folder the pattern starts at (the official ``tartanair/``).

    Raises:
        DatasetNotFoundError: See :func:`_checked`.
    """
    pattern = os.path.join("*", "*", "*", "*", "image_left", "*.png")
    pairs = []
    for left in _glob(root, pattern):
        sequence, frame = os.path.dirname(os.path.dirname(left)), os.path.basename(left)
        right = os.path.join(sequence, "image_right", _replace_suffix(frame, "_left.png", "_right.png"))
        depth = os.path.join(sequence, "depth_left", os.path.splitext(frame)[0] + "_depth.npy")
        pairs.append(StereoPair(os.path.relpath(left, root), left, right, depth))
    return _checked("tartanair", root, [pattern], pairs)


def sintel_stereo(root: str) -> List[StereoPair]:
    """Sintel Stereo's training frames, both passes (clean, then final: the sorted order)::

        training/<pass>_left/<scene>/frame_<n>.png, training/<pass>_right/<scene>/frame_<n>.png
        training/disparities/<scene>/frame_<n>.png, training/occlusions/<scene>/frame_<n>.png

    Args:
        root: The folder holding ``training/`` (the official ``sintelstereo/``).

    Raises:
        DatasetNotFoundError: See :func:`_checked`.
    """
    pattern = os.path.join("training", "*_left", "*", "frame_*.png")
    pairs = []
    for left in _glob(root, pattern):
        scene_folder, frame = os.path.split(left)
        view_folder, scene = os.path.split(scene_folder)
        right_view = _replace_suffix(os.path.basename(view_folder), "_left", "_right")
        pairs.append(StereoPair(os.path.relpath(left, root), left, os.path.join(root, "training", right_view, scene,
                                                                                  frame),
                                os.path.join(root, "training", "disparities", scene, frame),
                                occlusion=os.path.join(root, "training", "occlusions", scene, frame)))
    return _checked("sintel", root, [pattern], pairs)


def instereo2k(root: str) -> List[StereoPair]:
    """InStereo2K, its training and its test pairs (test first: the sorted order)::

        train/<part>/<id>/{left.png, right.png, left_disp.png}
        test/<id>/{left.png, right.png, left_disp.png}

    Args:
        root: The folder holding ``train/`` and ``test/`` (the official ``instereo2k/``).

    Raises:
        DatasetNotFoundError: See :func:`_checked`.
    """
    patterns = [os.path.join("train", "*", "*", "left.png"), os.path.join("test", "*", "left.png")]
    lefts = sorted(left for pattern in patterns for left in _glob(root, pattern))
    pairs = [StereoPair(os.path.relpath(os.path.dirname(left), root), left,
                        os.path.join(os.path.dirname(left), "right.png"),
                        os.path.join(os.path.dirname(left), "left_disp.png")) for left in lefts]
    return _checked("instereo2k", root, patterns, pairs)


def crestereo(root: str) -> List[StereoPair]:
    """The CREStereo synthetic dataset (``tree``, ``shapenet``, ``reflective``, ``hole``)::

        <subset>/<id>_left.jpg, <subset>/<id>_right.jpg, <subset>/<id>_left.disp.png

    Args:
        root: The folder holding the subsets (the official ``crestereo/``).

    Raises:
        DatasetNotFoundError: See :func:`_checked`.
    """
    pattern = os.path.join("*", "*_left.jpg")
    pairs = [StereoPair(os.path.relpath(left, root), left, _replace_suffix(left, "_left.jpg", "_right.jpg"),
                        _replace_suffix(left, "_left.jpg", "_left.disp.png")) for left in _glob(root, pattern)]
    return _checked("crestereo", root, [pattern], pairs)


def fallingthings(root: str) -> List[StereoPair]:
    """FallingThings (FAT) at the official's depth of three folders, i.e. the ``mixed/<scene>`` frames
    (``single/<object>/<scene>`` lies a level deeper, outside the official pattern)::

        */*/<frame>.left.jpg, <frame>.right.jpg, <frame>.left.depth.png, and the folder's _camera_settings.json

    Args:
        root: The folder holding ``mixed/`` (the official ``fallingthings/``).

    Raises:
        DatasetNotFoundError: See :func:`_checked`.
    """
    pattern = os.path.join("*", "*", "*left.jpg")
    pairs = [StereoPair(os.path.relpath(left, root), left, _replace_suffix(left, "left.jpg", "right.jpg"),
                        _replace_suffix(left, "left.jpg", "left.depth.png"),
                        camera=os.path.join(os.path.dirname(left), "_camera_settings.json"))
             for left in _glob(root, pattern)]
    return _checked("fallingthings", root, [pattern], pairs)


def carla(root: str) -> List[StereoPair]:
    """The CARLA high-resolution stereo set of HSM (Yang et al. 2019), MiddEval3's layout::

        trainingF/<scene>/{im0.png, im1.png, disp0GT.pfm}

    Args:
        root: The folder holding ``trainingF/`` (the official ``carla-highres/``).

    Raises:
        DatasetNotFoundError: See :func:`_checked`.
    """
    pattern = os.path.join("trainingF", "*", "im0.png")
    pairs = [StereoPair(os.path.relpath(os.path.dirname(left), root), left,
                        os.path.join(os.path.dirname(left), "im1.png"),
                        os.path.join(os.path.dirname(left), "disp0GT.pfm")) for left in _glob(root, pattern)]
    return _checked("carla", root, [pattern], pairs)


def vkitti2(root: str) -> List[StereoPair]:
    """Virtual KITTI 2, every scene and variation, with the left camera's depth::

        Scene*/<variation>/frames/rgb/Camera_<0|1>/rgb_<n>.jpg, .../frames/depth/Camera_0/depth_<n>.png

    Args:
        root: The folder holding ``Scene01/`` ... (the official ``vkitti2/``).

    Raises:
        DatasetNotFoundError: See :func:`_checked`.
    """
    pattern = os.path.join("Scene*", "*", "frames", "rgb", "Camera_0", "rgb*.jpg")
    pairs = []
    for left in _glob(root, pattern):
        frames, frame = os.path.dirname(os.path.dirname(os.path.dirname(left))), os.path.basename(left)
        depth = "depth" + os.path.splitext(frame)[0][len("rgb"):] + ".png"
        pairs.append(StereoPair(os.path.relpath(left, root), left, os.path.join(frames, "rgb", "Camera_1", frame),
                                os.path.join(frames, "depth", "Camera_0", depth)))
    return _checked("vkitti2", root, [pattern], pairs)
