"""Fixed-size inference captured as one CUDA graph.

The networks' test-mode forward makes no host syncs (no ``.item()``, no data-dependent shapes, no
CPU tensors made per call; ``tests/test_models.py`` runs it under
``torch.cuda.set_sync_debug_mode("error")``), so the whole forward — backbone, volumes, every GRU
iteration, the lookups and the upsampling — can be recorded once and replayed: one launch instead of
thousands, which is most of the gain for small images and few iterations (RT-IGEV at kitti size).
"""

from typing import Sequence

import torch
from torch import nn


class CapturedInference:
    """A network's ``forward(left, right, iters, test_mode=True)`` recorded as a CUDA graph for one
    image shape. Calling it copies the images into the graph's input buffers, replays the graph and
    returns the disparity.

    Build it with :func:`compile_for_inference`. The model must stay in eval mode and its
    parameters must not be replaced (the graph reads them where they were at capture; in-place
    updates such as ``load_state_dict`` are seen). Not thread-safe: one replay at a time.

    Args:
        model (nn.Module): An ``IGEVPlusPlus`` or ``RTIGEV`` (or any module with the same forward) on
            a CUDA device, in eval mode.
        shape (sequence of int): ``(B, 3, H, W)`` of the images, ``H`` and ``W`` multiples of 32.
        iters (int): GRU iterations.
        warmup (int): Eager forwards on a side stream before capture (cuDNN algorithm selection and
            the caching allocator settle there, not inside the graph).
    """

    def __init__(self, model: nn.Module, shape: Sequence[int], iters: int, warmup: int = 2):
        parameter = next(model.parameters())
        if parameter.device.type != "cuda":
            raise ValueError(f"compile_for_inference: CUDA graphs need the model on a CUDA device, got "
                             f"{parameter.device}")
        if model.training:
            raise ValueError("compile_for_inference: the model must be in eval mode (call model.eval()): batch "
                             "norm statistics would be updated once at capture and never again")
        shape = tuple(int(s) for s in shape)
        if len(shape) != 4 or shape[1] != 3:
            raise ValueError(f"compile_for_inference: shape must be (B, 3, H, W), got {shape}")
        if iters < 1 or warmup < 1:
            raise ValueError(f"compile_for_inference: iters and warmup must be >= 1, got {iters} and {warmup}")
        self.model, self.shape, self.iters, self.device = model, shape, iters, parameter.device
        self.left = torch.zeros(shape, device=self.device)
        self.right = torch.zeros(shape, device=self.device)
        with torch.cuda.device(self.device), torch.no_grad():
            side = torch.cuda.Stream()
            side.wait_stream(torch.cuda.current_stream())
            with torch.cuda.stream(side):
                for _ in range(warmup):
                    model(self.left, self.right, iters=iters, test_mode=True)
            torch.cuda.current_stream().wait_stream(side)
            self.graph = torch.cuda.CUDAGraph()
            with torch.cuda.graph(self.graph):
                self.disparity = model(self.left, self.right, iters=iters, test_mode=True)

    def __call__(self, image1: torch.Tensor, image2: torch.Tensor) -> torch.Tensor:
        """Disparity ``[B, 1, H, W]`` of ``image1`` against ``image2`` (``[B, 3, H, W]`` in ``[0, 255]``,
        the captured shape, any device and float dtype). Returns a fresh tensor (the graph's output
        buffer is overwritten by the next call)."""
        for name, image in (("image1", image1), ("image2", image2)):
            if tuple(image.shape) != self.shape:
                raise ValueError(f"CapturedInference: {name} has shape {tuple(image.shape)}, the graph was captured "
                                 f"for {self.shape} (capture another with compile_for_inference)")
        self.left.copy_(image1)
        self.right.copy_(image2)
        self.graph.replay()
        return self.disparity.clone()


def compile_for_inference(model: nn.Module, shape: Sequence[int], iters: int, warmup: int = 2) -> CapturedInference:
    """Records ``model``'s test-mode forward for images of ``shape`` as a CUDA graph.

    Example::

        model = igevpp.IGEVPlusPlus().cuda().eval()
        run = igevpp.compile_for_inference(model, (1, 3, 384, 1248), iters=16)
        disparity = run(left, right)  # same values as model(left, right, iters=16, test_mode=True)

    ``torch.compile(model, mode="reduce-overhead")`` works too (the igev_ext ops have fake kernels
    and no host syncs) and adds kernel fusion at the cost of compile time.

    Args:
        model (nn.Module): The network on a CUDA device, in eval mode.
        shape (sequence of int): ``(B, 3, H, W)`` of the images.
        iters (int): GRU iterations.
        warmup (int): Eager forwards before capture.

    Returns:
        CapturedInference: Call it as ``run(image1, image2) -> disparity``.
    """
    return CapturedInference(model, shape, iters, warmup)
