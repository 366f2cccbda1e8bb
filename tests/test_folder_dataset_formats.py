"""igevpp.data.FolderStereo reads its images in any format Pillow reads, as the official loaders do."""

import numpy as np
import torch
from PIL import Image

from igevpp import io
from igevpp.data import FolderStereo, image_extensions


def test_folder_pairs_in_other_formats(tmp_path):
    rng = np.random.default_rng(3)
    for sub in ("left", "right", "disp"):
        (tmp_path / sub).mkdir()
    images = {}
    for name, extension in (("a", ".bmp"), ("b", ".tif"), ("c", ".png")):
        left, right = (rng.integers(0, 256, (8, 12, 3)).astype(np.uint8) for _ in range(2))
        Image.fromarray(left).save(tmp_path / "left" / f"{name}{extension}")
        Image.fromarray(right).save(tmp_path / "right" / f"{name}{extension}")
        io.write_pfm(tmp_path / "disp" / f"{name}.pfm", np.full((8, 12), 2.0, np.float32))
        images[name] = left, right
    (tmp_path / "left" / "notes.txt").write_text("not an image: ignored")
    dataset = FolderStereo(str(tmp_path))
    assert len(dataset) == 3
    for index, name in enumerate("abc"):
        left, right, disp, valid = dataset[index]
        assert torch.equal(left, torch.from_numpy(images[name][0]).permute(2, 0, 1).float())
        assert torch.equal(right, torch.from_numpy(images[name][1]).permute(2, 0, 1).float())
    assert image_extensions()[0] == ".png" and {".jpg", ".jpeg", ".bmp", ".tif", ".webp"} <= set(image_extensions())
    assert ".pfm" not in image_extensions()  # PFM files are disparities here
