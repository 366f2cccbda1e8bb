"""igevpp.io (PFM, PNG, KITTI disparity PNGs, colourisation) and igevpp.metrics on hand-made cases."""

import math
import struct
import sys
import zlib

import numpy as np
import pytest
import torch

from igevpp import io, metrics

RNG = np.random.default_rng(20261212)


# ---------------------------------------------------------------------------------- hand-made PNGs

def _chunk(kind: bytes, body: bytes) -> bytes:
    return struct.pack(">I", len(body)) + kind + body + struct.pack(">I", zlib.crc32(kind + body))


def _filter_rows(rows: np.ndarray, bpp: int, types) -> bytes:
    """PNG-filters ``rows`` (``[H, stride]`` bytes) byte by byte, row ``y`` with ``types[y % len]``."""
    rows = rows.astype(np.int64)
    out = bytearray()
    for y, row in enumerate(rows):
        kind = types[y % len(types)]
        prev = rows[y - 1] if y else np.zeros_like(row)
        out.append(kind)
        for i, value in enumerate(row):
            a = row[i - bpp] if i >= bpp else 0
            b = prev[i]
            c = prev[i - bpp] if i >= bpp else 0
            p = a + b - c
            paeth = min((abs(p - a), 0, a), (abs(p - b), 1, b), (abs(p - c), 2, c))[2]
            predicted = (0, a, b, (a + b) // 2, paeth)[kind]
            out.append(int(value - predicted) & 0xFF)
    return bytes(out)


def _png_bytes(rows: np.ndarray, width: int, depth: int, color: int, bpp: int, types=(0, 1, 2, 3, 4),
               extra=b"", interlace=0) -> bytes:
    ihdr = struct.pack(">IIBBBBB", width, rows.shape[0], depth, color, 0, 0, interlace)
    return (b"\x89PNG\r\n\x1a\n" + _chunk(b"IHDR", ihdr) + extra
            + _chunk(b"IDAT", zlib.compress(_filter_rows(rows, bpp, types))) + _chunk(b"IEND", b""))


@pytest.mark.parametrize("channels,color", [(1, 0), (2, 4), (3, 2), (4, 6)])
@pytest.mark.parametrize("depth", [8, 16])
def test_read_png_decodes_every_filter_type(tmp_path, channels, color, depth):
    dtype = np.uint8 if depth == 8 else np.uint16
    image = RNG.integers(0, 256 if depth == 8 else 65536, (7, 5, channels)).astype(dtype)
    rows = image.astype(">u2" if depth == 16 else np.uint8).view(np.uint8).reshape(7, -1)
    path = tmp_path / "f.png"
    path.write_bytes(_png_bytes(rows, 5, depth, color, channels * depth // 8))
    back = io.read_png(path)
    assert back.dtype == dtype
    np.testing.assert_array_equal(back, image[..., 0] if channels == 1 else image)


@pytest.mark.parametrize("depth", [1, 2, 4])
def test_read_png_low_bit_gray_and_palette(tmp_path, depth):
    width = 11
    values = RNG.integers(0, 1 << depth, (5, width)).astype(np.uint8)
    bits = ((values[..., None] >> np.arange(depth - 1, -1, -1)) & 1).reshape(5, -1)
    rows = np.packbits(bits, axis=1)
    (tmp_path / "g.png").write_bytes(_png_bytes(rows, width, depth, 0, 1))
    np.testing.assert_array_equal(io.read_png(tmp_path / "g.png"), values * (255 // ((1 << depth) - 1)))

    palette = RNG.integers(0, 256, (1 << depth, 3)).astype(np.uint8)
    alpha = np.arange(1 << depth, dtype=np.uint8)[:2]  # tRNS may be shorter than the palette
    (tmp_path / "p.png").write_bytes(_png_bytes(rows, width, depth, 3, 1, extra=_chunk(b"PLTE", palette.tobytes())
                                                + _chunk(b"tRNS", alpha.tobytes())))
    back = io.read_png(tmp_path / "p.png")
    full_alpha = np.full(1 << depth, 255, np.uint8)
    full_alpha[:2] = alpha
    np.testing.assert_array_equal(back[..., :3], palette[values])
    np.testing.assert_array_equal(back[..., 3], full_alpha[values])


def test_png_writer_output_is_plain_zlib_png(tmp_path):
    image = RNG.integers(0, 256, (6, 4, 3)).astype(np.uint8)
    io.write_png(tmp_path / "w.png", image)
    data = (tmp_path / "w.png").read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n"
    chunks, pos = [], 8
    while pos < len(data):
        length, kind = struct.unpack(">I4s", data[pos:pos + 8])
        body = data[pos + 8:pos + 8 + length]
        assert struct.unpack(">I", data[pos + 8 + length:pos + 12 + length])[0] == zlib.crc32(kind + body)
        chunks.append((kind, body))
        pos += 12 + length
    assert [k for k, _ in chunks] == [b"IHDR", b"IDAT", b"IEND"]
    assert struct.unpack(">IIBBBBB", chunks[0][1]) == (4, 6, 8, 2, 0, 0, 0)
    raw = np.frombuffer(zlib.decompress(chunks[1][1]), np.uint8).reshape(6, 1 + 12)
    assert (raw[:, 0] == 2).all()  # Up filter on every row
    np.testing.assert_array_equal(np.cumsum(raw[:, 1:], axis=0, dtype=np.uint8), image.reshape(6, 12))


@pytest.mark.parametrize("shape,dtype", [((5, 7), np.uint8), ((5, 7, 2), np.uint8), ((5, 7, 3), np.uint8),
                                         ((5, 7, 4), np.uint8), ((5, 7), np.uint16), ((5, 7, 3), np.uint16)])
def test_png_round_trip(tmp_path, shape, dtype):
    image = RNG.integers(0, np.iinfo(dtype).max + 1, shape).astype(dtype)
    io.write_png(tmp_path / "r.png", image)
    back = io.read_png(tmp_path / "r.png")
    assert back.dtype == dtype
    np.testing.assert_array_equal(back, image)


def test_png_errors(tmp_path):
    (tmp_path / "not.png").write_bytes(b"GIF89a")
    with pytest.raises(ValueError, match="not a PNG"):
        io.read_png(tmp_path / "not.png")
    rows = np.zeros((2, 3), np.uint8)
    good = _png_bytes(rows, 3, 8, 0, 1)
    (tmp_path / "crc.png").write_bytes(good[:-5] + bytes([good[-5] ^ 1]) + good[-4:])
    with pytest.raises(ValueError, match="CRC"):
        io.read_png(tmp_path / "crc.png")
    (tmp_path / "adam7.png").write_bytes(_png_bytes(rows, 3, 8, 0, 1, interlace=1))
    with pytest.raises(ValueError, match="interlaced"):
        io.read_png(tmp_path / "adam7.png")
    with pytest.raises(TypeError, match="uint8 or uint16"):
        io.write_png(tmp_path / "x.png", np.zeros((2, 2), np.float32))
    with pytest.raises(ValueError, match="array must be"):
        io.write_png(tmp_path / "x.png", np.zeros((2, 2, 5), np.uint8))


def test_read_image_gives_uint8_rgb(tmp_path):
    gray = RNG.integers(0, 256, (4, 5)).astype(np.uint8)
    io.write_png(tmp_path / "g.png", gray)
    np.testing.assert_array_equal(io.read_image(tmp_path / "g.png"), np.repeat(gray[..., None], 3, axis=2))
    rgba = RNG.integers(0, 256, (4, 5, 4)).astype(np.uint8)
    io.write_png(tmp_path / "a.png", rgba)
    np.testing.assert_array_equal(io.read_image(tmp_path / "a.png"), rgba[..., :3])
    deep = RNG.integers(0, 65536, (4, 5, 3)).astype(np.uint16)
    io.write_png(tmp_path / "d.png", deep)
    np.testing.assert_array_equal(io.read_image(tmp_path / "d.png"), (deep >> 8).astype(np.uint8))


def test_read_image_non_png_needs_pillow(tmp_path, monkeypatch):
    monkeypatch.setitem(sys.modules, "PIL", None)  # as if Pillow were not installed
    (tmp_path / "x.jpg").write_bytes(b"\xff\xd8\xff\xe0")
    with pytest.raises(ValueError, match="x.jpg.*Pillow"):
        io.read_image(tmp_path / "x.jpg")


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
    stored = io.read_png(tmp_path / "k.png")
    assert stored.dtype == np.uint16
    np.testing.assert_array_equal(stored, [[0, 320, 25728], [0, 0, 1], [65535, 65535, 65535]])
    back, valid = io.read_kitti_disparity(tmp_path / "k.png")
    np.testing.assert_array_equal(valid, [[False, True, True], [False, False, True], [True, True, True]])
    np.testing.assert_array_equal(back[0, 1:], [1.25, 100.5])
    assert back[2, 1] == 255.99609375
    io.write_kitti_disparity(tmp_path / "m.png", np.full((2, 2), 4.0), valid=np.eye(2, dtype=bool))
    np.testing.assert_array_equal(io.read_kitti_disparity(tmp_path / "m.png")[0], 4.0 * np.eye(2))
    io.write_png(tmp_path / "rgb.png", np.zeros((2, 2, 3), np.uint16))
    with pytest.raises(ValueError, match="16-bit grayscale"):
        io.read_kitti_disparity(tmp_path / "rgb.png")


# ---------------------------------------------------------------------------------- colourisation

def test_colorize_disparity():
    disp = torch.tensor([[[0.0, 5.0, 10.0], [float("nan"), 20.0, 7.5]]])
    image = io.colorize_disparity(disp, vmax=10.0)
    assert image.shape == (2, 3, 3) and image.dtype == np.uint8
    np.testing.assert_array_equal(image[0, 0], io.COLORMAP[0])
    np.testing.assert_array_equal(image[0, 2], io.COLORMAP[255])
    np.testing.assert_array_equal(image[1, 1], io.COLORMAP[255])  # clipped
    np.testing.assert_array_equal(image[1, 0], [0, 0, 0])  # invalid
    masked = io.colorize_disparity(disp[0], valid=np.array([[True, False, True], [True, True, True]]),
                                   invalid_color=(255, 255, 255))
    np.testing.assert_array_equal(masked[0, 1], [255, 255, 255])
    np.testing.assert_array_equal(masked[1, 1], io.COLORMAP[255])  # default range: valid min..max
    assert io.COLORMAP.shape == (256, 3) and io.COLORMAP[0, 2] > io.COLORMAP[0, 0]  # blue end, then red end
    assert io.COLORMAP[255, 0] > io.COLORMAP[255, 2]
    assert io.colorize_disparity(np.full((2, 2), np.nan)).sum() == 0
    with pytest.raises(ValueError, match="one"):
        io.colorize_disparity(np.zeros((2, 2, 2)))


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
