"""igevpp.io (images through Pillow, PFM, KITTI disparity PNGs) and igevpp.metrics on hand-made cases."""

import math
import sys

import numpy as np
import pytest
import torch

from PIL import Image

from igevpp import io, metrics
from igevpp.extras import MissingExtraError

RNG = np.random.default_rng(20261212)


# ------------------------------------------------------------------------------------------- images

@pytest.mark.parametrize("shape,dtype", [((5, 7), np.uint8), ((5, 7, 2), np.uint8), ((5, 7, 3), np.uint8),
                                         ((5, 7, 4), np.uint8), ((5, 7), np.uint16)])
def test_write_image_stores_the_samples(tmp_path, shape, dtype):
    image = RNG.integers(0, np.iinfo(dtype).max + 1, shape).astype(dtype)
    io.write_image(tmp_path / "r.png", torch.from_numpy(image) if dtype == np.uint8 else image)  # tensors too
    with Image.open(tmp_path / "r.png") as stored:  # Pillow's own decoding is the oracle
        assert stored.format == "PNG"
        back = np.asarray(stored)
    assert back.dtype == dtype
    np.testing.assert_array_equal(back, image)


def test_read_image_gives_uint8_rgb_as_the_official_loaders(tmp_path):
    gray = RNG.integers(0, 256, (4, 5)).astype(np.uint8)
    io.write_image(tmp_path / "g.png", gray)
    np.testing.assert_array_equal(io.read_image(tmp_path / "g.png"), np.repeat(gray[..., None], 3, axis=2))
    gray_alpha = RNG.integers(0, 256, (4, 5, 2)).astype(np.uint8)
    io.write_image(tmp_path / "la.png", gray_alpha)
    np.testing.assert_array_equal(io.read_image(tmp_path / "la.png"), np.repeat(gray_alpha[..., :1], 3, axis=2))
    rgba = RNG.integers(0, 256, (4, 5, 4)).astype(np.uint8)
    io.write_image(tmp_path / "a.png", rgba)
    np.testing.assert_array_equal(io.read_image(tmp_path / "a.png"), rgba[..., :3])
    deep = RNG.integers(0, 65536, (4, 5)).astype(np.uint16)
    io.write_image(tmp_path / "d.png", deep)
    np.testing.assert_array_equal(io.read_image(tmp_path / "d.png"), np.repeat((deep >> 8).astype(np.uint8)[..., None],
                                                                               3, axis=2))
    assert io.read_image(tmp_path / "a.png").dtype == np.uint8


@pytest.mark.parametrize("extension", [".bmp", ".tif", ".ppm", ".webp"])
def test_read_image_any_lossless_format(tmp_path, extension):
    image = RNG.integers(0, 256, (6, 9, 3)).astype(np.uint8)
    path = tmp_path / f"x{extension}"
    Image.fromarray(image).save(path, **({"lossless": True} if extension == ".webp" else {}))
    np.testing.assert_array_equal(io.read_image(path), image)


def test_read_image_jpeg(tmp_path):
    image = np.zeros((16, 32, 3), np.uint8)
    image[:, :16] = (200, 40, 30)  # flat colours on JPEG's 16x16 blocks: within a few levels away from the edge
    image[:, 16:] = (20, 90, 220)
    io.write_image(tmp_path / "x.jpg", image)
    back = io.read_image(tmp_path / "x.jpg")
    assert back.shape == (16, 32, 3) and back.dtype == np.uint8
    error = np.abs(back.astype(int) - image)
    assert error[:, :12].max() <= 6 and error[:, 20:].max() <= 6


def test_read_gray_is_pillows_luma(tmp_path):
    mask = np.array([[0, 128, 255], [255, 0, 128]], np.uint8)
    io.write_image(tmp_path / "m.png", mask)
    np.testing.assert_array_equal(io.read_gray(tmp_path / "m.png"), mask)
    io.write_image(tmp_path / "rgb.png", np.repeat(mask[..., None], 3, axis=2))  # a mask saved as RGB
    np.testing.assert_array_equal(io.read_gray(tmp_path / "rgb.png"), mask)


def test_image_errors(tmp_path):
    (tmp_path / "not.png").write_bytes(b"GIF89a no image")
    with pytest.raises(OSError, match="not.png"):
        io.read_image(tmp_path / "not.png")
    with pytest.raises(OSError):
        io.read_image(tmp_path / "missing.png")
    with pytest.raises(TypeError, match="uint8, uint16 or bool"):
        io.write_image(tmp_path / "x.png", np.zeros((2, 2), np.float32))
    with pytest.raises(ValueError, match="array must be"):
        io.write_image(tmp_path / "x.png", np.zeros((2, 2, 5), np.uint8))
    with pytest.raises(ValueError, match="16-bit grey"):
        io.write_image(tmp_path / "x.png", np.zeros((2, 2, 3), np.uint16))
    Image.fromarray(np.zeros((2, 3), np.float32)).save(tmp_path / "f.tif")
    with pytest.raises(ValueError, match="float samples"):
        io.read_image(tmp_path / "f.tif")


def test_without_pillow_the_message_names_the_extra(tmp_path, monkeypatch):
    io.write_image(tmp_path / "x.png", np.zeros((2, 2), np.uint8))
    for name in ("PIL", "PIL.Image"):
        monkeypatch.setitem(sys.modules, name, None)  # as if Pillow were not installed
    for call in (lambda: io.read_image(tmp_path / "x.png"), lambda: io.write_image(tmp_path / "y.png", np.zeros((2, 2), np.uint8)),
                 lambda: io.read_kitti_disparity(tmp_path / "x.png")):
        with pytest.raises(MissingExtraError, match=r"needs Pillow, which is not installed: pip install "
                                                     r"'igev_ext\[tools\]' \(or pip install Pillow\)"):
            call()
    np.testing.assert_array_equal(io.read_pfm(_pfm(tmp_path)), [[1.0]])  # PFM needs no Pillow


def _pfm(tmp_path):
    (tmp_path / "one.pfm").write_bytes(b"Pf\n1 1\n-1\n" + np.float32(1.0).tobytes())
    return tmp_path / "one.pfm"


# ---------------------------------------------------------------------------------------------- PFM

def test_pfm_round_trip(tmp_path):
    disp = RNG.standard_normal((5, 7)).astype(np.float32)
    disp[1, 2], disp[3, 4] = np.inf, np.nan
    io.write_pfm(tmp_path / "d.pfm", torch.from_numpy(disp))
    back = io.read_pfm(tmp_path / "d.pfm")
    assert back.dtype == np.float32 and back.shape == (5, 7)
    np.testing.assert_array_equal(back, disp)  # nan == nan in assert_array_equal
    assert (tmp_path / "d.pfm").read_bytes().startswith(b"Pf\n7 5\n-1\n")
    color = RNG.standard_normal((3, 4, 3)).astype(np.float32)
    io.write_pfm(tmp_path / "c.pfm", color)
    np.testing.assert_array_equal(io.read_pfm(tmp_path / "c.pfm"), color)


def test_pfm_reads_big_endian_bottom_row_first(tmp_path):
    # 2 x 3, big endian (positive scale), dimensions on separate lines: rows stored bottom first.
    stored = np.array([[4, 5, 6], [1, 2, 3]], ">f4")
    (tmp_path / "b.pfm").write_bytes(b"Pf\n3\n2\n1.0\n" + stored.tobytes())
    np.testing.assert_array_equal(io.read_pfm(tmp_path / "b.pfm"), [[1, 2, 3], [4, 5, 6]])
    (tmp_path / "t.pfm").write_bytes(b"Pf\n3 2\n-1\n" + b"\0" * 8)
    with pytest.raises(ValueError, match="truncated"):
        io.read_pfm(tmp_path / "t.pfm")
    with pytest.raises(ValueError, match=r"\[H, W\]"):
        io.write_pfm(tmp_path / "x.pfm", np.zeros((2, 2, 2)))


def test_read_disparity_by_extension(tmp_path):
    disp = np.array([[1.5, np.inf], [2.0, 3.0]], np.float32)
    io.write_pfm(tmp_path / "d.pfm", disp)
    got, valid = io.read_disparity(tmp_path / "d.pfm")
    np.testing.assert_array_equal(got, disp)
    np.testing.assert_array_equal(valid, [[True, False], [True, True]])
    with pytest.raises(ValueError, match="neither"):
        io.read_disparity(tmp_path / "d.npy")


# ------------------------------------------------------------------------------------------- KITTI

def test_kitti_disparity_round_trip(tmp_path):
    disp = np.array([[0.0, 1.25, 100.5], [np.nan, -3.0, 1e-4], [300.0, 255.99609375, 1000.0]], np.float32)
    io.write_kitti_disparity(tmp_path / "k.png", disp)
    with Image.open(tmp_path / "k.png") as image:
        stored = np.asarray(image)
    assert stored.dtype == np.uint16
    np.testing.assert_array_equal(stored, [[0, 320, 25728], [0, 0, 1], [65535, 65535, 65535]])
    back, valid = io.read_kitti_disparity(tmp_path / "k.png")
    np.testing.assert_array_equal(valid, [[False, True, True], [False, False, True], [True, True, True]])
    np.testing.assert_array_equal(back[0, 1:], [1.25, 100.5])
    assert back[2, 1] == 255.99609375
    io.write_kitti_disparity(tmp_path / "m.png", np.full((2, 2), 4.0), valid=np.eye(2, dtype=bool))
    np.testing.assert_array_equal(io.read_kitti_disparity(tmp_path / "m.png")[0], 4.0 * np.eye(2))
    io.write_image(tmp_path / "rgb.png", np.zeros((2, 2, 3), np.uint8))
    with pytest.raises(ValueError, match="16-bit grayscale PNG, got Pillow mode RGB"):
        io.read_kitti_disparity(tmp_path / "rgb.png")


# ----------------------------------------------------------------------------------------- metrics

def test_metrics_on_a_hand_computed_case():
    gt = np.array([[10.0, 20.0, 100.0, 50.0], [1.0, np.inf, 0.0, 30.0]])
    pred = np.array([[10.4, 21.5, 104.0, 53.5], [1.0, 5.0, 9.0, 30.0]])
    mask = metrics.valid_mask(gt, positive=True)  # drops inf and 0
    assert mask.tolist() == [[True, True, True, True], [True, False, False, True]]
    # errors over the mask: 0.4, 1.5, 4.0, 3.5, 0.0, 0.0
    assert metrics.end_point_error(pred, gt, mask) == pytest.approx(9.4 / 6)
    assert metrics.bad_pixel_rate(pred, gt, mask, 0.5) == pytest.approx(100 * 3 / 6)
    assert metrics.bad_pixel_rate(pred, gt, mask, 1.0) == pytest.approx(100 * 3 / 6)
    assert metrics.bad_pixel_rate(pred, gt, mask, 3.0) == pytest.approx(100 * 2 / 6)
    assert metrics.bad_pixel_rate(pred, gt, mask, 4.0) == 0.0  # strictly greater
    # D1: > 3 px and > 5 %: 4.0 vs 100 (4 % -> no), 3.5 vs 50 (7 % -> yes)
    assert metrics.d1_error(pred, gt, mask) == pytest.approx(100 / 6)
    scores = metrics.stereo_metrics(torch.tensor(pred), torch.tensor(gt), mask)
    assert set(scores) == {"epe", "bad0.5", "bad1", "bad2", "bad3", "bad4", "d1", "pixels"}
    assert scores["pixels"] == 6 and scores["bad2"] == pytest.approx(100 * 2 / 6)
    assert math.isnan(metrics.end_point_error(pred, gt, np.zeros_like(gt, bool)))


def test_valid_and_max_disparity_masks():
    gt = torch.tensor([0.0, 100.0, 191.9, 192.0, -200.0, float("nan"), 700.0])
    assert metrics.max_disparity_mask(gt, 192).tolist() == [True, True, True, False, False, False, False]
    valid = torch.tensor([1.0, 1.0, 0.4, 1.0, 1.0, 1.0, 0.5])
    assert metrics.valid_mask(gt, valid).tolist() == [True, True, False, True, True, False, True]
    assert metrics.valid_mask(gt, valid > 0.5, max_disp=768, positive=True).tolist() == \
        [False, True, False, True, False, False, False]
    with pytest.raises(ValueError, match="valid must have"):
        metrics.valid_mask(gt, valid[:3])
    with pytest.raises(TypeError, match="mask must be a bool"):
        metrics.end_point_error(gt, gt, valid)
    with pytest.raises(ValueError, match="one shape"):
        metrics.end_point_error(gt, gt[:3], gt > 0)


def test_accumulator_per_image_and_pooled():
    gt_a, pred_a = np.array([1.0, 2.0, 3.0, 4.0]), np.array([1.0, 2.0, 3.0, 8.0])  # EPE 1, bad3 25 %
    gt_b, pred_b = np.array([5.0, 6.0]), np.array([5.0, 6.0])  # EPE 0, bad3 0 %
    for pool, bad3 in ((False, 12.5), (True, 100 / 6)):
        acc = metrics.MetricAccumulator(pool_pixels=pool)
        acc.update(pred_a, gt_a, np.ones(4, bool))
        acc.update(pred_b, gt_b, np.ones(2, bool))
        acc.update(pred_b, gt_b, np.zeros(2, bool))  # nothing counted: skipped
        summary = acc.summary()
        assert summary["epe"] == pytest.approx(0.5)  # mean of per-image EPEs either way
        assert summary["bad3"] == pytest.approx(bad3)
        assert (summary["images"], summary["skipped"], summary["pixels"]) == (2, 1, 6)
    assert math.isnan(metrics.MetricAccumulator(pool_pixels=True).summary()["epe"])


def test_accumulator_skips_nan_images_only_when_asked():
    """The official Scene Flow loop skips an image whose EPE is NaN (here with ``skip_nan``), not an inf one; the
    other official loops keep every image, and their metrics turn NaN."""
    gt, pred = np.array([1.0, 2.0, 3.0, 4.0]), np.array([1.0, 2.0, 3.0, 8.0])  # EPE 1, bad3 25 %
    broken, far = np.array([1.0, np.nan, 3.0, 4.0]), np.array([1.0, np.inf, 3.0, 4.0])
    for skip in (True, False):
        acc = metrics.MetricAccumulator(pool_pixels=True, skip_nan=skip)
        for p in (pred, broken, pred):
            acc.update(p, gt, np.ones(4, bool))
        summary = acc.summary()
        if skip:
            assert (summary["epe"], summary["bad3"]) == (1.0, 25.0)
            assert (summary["images"], summary["skipped"], summary["pixels"]) == (2, 1, 8)
        else:
            assert math.isnan(summary["epe"]) and (summary["images"], summary["skipped"]) == (3, 0)
    acc = metrics.MetricAccumulator(pool_pixels=True, skip_nan=True)
    acc.update(far, gt, np.ones(4, bool))
    assert acc.summary()["epe"] == math.inf and acc.summary()["skipped"] == 0
