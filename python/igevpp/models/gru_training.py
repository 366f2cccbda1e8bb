"""The ConvGRU step of the native networks' training: the official values, less than half the saved memory.

Autograd of the official step (``z = sigmoid(convz([h, x]) + cz)``, ``r = sigmoid(convr([h, x]) + cr)``,
``q = tanh(convq([r*h, x]) + cq)``, ``h' = (1 - z) * h + z * q``) keeps, per step, a copy of
``[h, x]`` for each of ``convz`` and ``convr`` (under autocast each casts it anew), ``[r*h, x]`` for
``convq``, and ``z``, ``r``, ``h``, ``q`` and ``1 - z`` for the gates: at IGEV++'s 1/4 GRU (128
hidden and 256 input channels) 1792 channels of every pixel, for every iteration of a training step,
the largest item of its memory. :class:`GRUStep` keeps ``[h, x]`` once (in the convolutions' dtype)
and ``z``, ``r``, ``q`` (768 channels there) and rebuilds ``[r*h, x]`` from them in the backward. Its
forward computes the official values bitwise; the backward the same gradients in another order
(``convz``'s and ``convr``'s input gradients as one convolution).
"""

from typing import Optional, Sequence

import torch
import torch.nn.functional as F


def conv_dtype(tensor: torch.Tensor) -> torch.dtype:
    """The dtype autocast runs a convolution of ``tensor`` in (``tensor``'s own outside autocast)."""
    device = tensor.device.type
    return torch.get_autocast_dtype(device) if torch.is_autocast_enabled(device) else tensor.dtype


class GRUStep(torch.autograd.Function):
    """``forward(h, cz, cr, cq, wz, bz, wr, br, wq, bq, padding, dtype, *inputs) -> h'``: one ConvGRU
    step on ``x = cat(inputs)`` with its convolutions in ``dtype`` (the caller's autocast dtype)."""

    @staticmethod
    def forward(ctx, h, cz, cr, cq, wz, bz, wr, br, wq, bq, padding: int, dtype: torch.dtype, *inputs):
        with torch.autocast(h.device.type, enabled=False):
            # What autocast hands each of convz and convr, [h, x] cast, built from the parts cast one
            # by one (the same values: the official concatenation only widens them first).
            hx = torch.cat([h.to(dtype)] + [x.to(dtype) for x in inputs], dim=1)
            z = torch.sigmoid(F.conv2d(hx, wz.to(dtype), bz.to(dtype), padding=padding) + cz)
            r = torch.sigmoid(F.conv2d(hx, wr.to(dtype), br.to(dtype), padding=padding) + cr)
            q = torch.tanh(F.conv2d(rh_x(r, h, hx, dtype), wq.to(dtype), bq.to(dtype), padding=padding) + cq)
            out = (1 - z) * h + z * q
        # h is hx's first channels unless the cast to the convolutions' dtype rounded it.
        saved_h = None if h.dtype == dtype else h
        ctx.save_for_backward(hx, z, r, q, saved_h, wz, wr, wq)
        ctx.padding, ctx.dtype = padding, dtype
        ctx.dtypes = [h.dtype] + [x.dtype for x in inputs]
        ctx.channels = [h.shape[1]] + [x.shape[1] for x in inputs]
        return out

    @staticmethod
    def backward(ctx, grad):
        hx, z, r, q, saved_h, wz, wr, wq = ctx.saved_tensors
        padding, dtype, hidden = ctx.padding, ctx.dtype, ctx.channels[0]
        h = hx[:, :hidden] if saved_h is None else saved_h
        with torch.autocast(grad.device.type, enabled=False):
            one_minus_z = 1 - z
            grad_h = grad * one_minus_z
            grad_q = grad * z * (1 - q * q)
            grad_z = grad * (q - h) * z * one_minus_z
            del one_minus_z
            grad_rhx, grad_wq, grad_bq = _conv_backward(grad_q, rh_x(r, h, hx, dtype), wq, padding, dtype)
            grad_rh = grad_rhx[:, :hidden]
            grad_h = grad_h + grad_rh * r
            grad_r = grad_rh * h * r * (1 - r)
            # convz and convr read the same [h, x]: their input gradients summed by one convolution.
            grad_hx, grad_wzr, grad_bzr = _conv_backward(torch.cat([grad_z, grad_r], dim=1), hx,
                                                         torch.cat([wz, wr]), padding, dtype)
            grad_hx[:, hidden:] += grad_rhx[:, hidden:]
            grad_h = grad_h + grad_hx[:, :hidden]
        grad_wz, grad_wr = grad_wzr.split(hidden)
        grad_bz, grad_br = grad_bzr.split(hidden)
        grad_inputs = [g.to(d) for g, d in zip(grad_hx[:, hidden:].split(ctx.channels[1:], dim=1), ctx.dtypes[1:])]
        return (grad_h.to(ctx.dtypes[0]), grad_z, grad_r, grad_q, grad_wz, grad_bz, grad_wr, grad_br, grad_wq,
                grad_bq, None, None, *grad_inputs)


def rh_x(r: torch.Tensor, h: torch.Tensor, hx: torch.Tensor, dtype: torch.dtype) -> torch.Tensor:
    """``[r*h, x]`` in ``dtype`` from ``[h, x]`` in ``dtype``: convq's input."""
    return torch.cat([(r * h).to(dtype), hx[:, h.shape[1]:]], dim=1)


def _conv_backward(grad_out: torch.Tensor, input: torch.Tensor, weight: torch.Tensor, padding: int,
                   dtype: torch.dtype):
    """Input, weight and bias gradients of a stride-1 convolution run in ``dtype``; the weight's and the
    bias's in the weight's dtype (as the backward of autocast's cast of them)."""
    grad_input, grad_weight, grad_bias = torch.ops.aten.convolution_backward(
        grad_out.to(dtype), input, weight.to(dtype), [weight.shape[0]], [1, 1], [padding, padding], [1, 1],
        False, [0, 0], 1, [True, True, True])
    return grad_input, grad_weight.to(weight.dtype), grad_bias.to(weight.dtype)


def gru_step(gru, h: torch.Tensor, context: Sequence[torch.Tensor], inputs: Sequence[torch.Tensor],
             dtype: Optional[torch.dtype] = None) -> torch.Tensor:
    """:class:`GRUStep` with the weights of ``gru`` (a :class:`~igevpp.models.update.ConvGRU`), the
    context biases ``(cz, cr, cq)`` and the ``inputs`` (concatenated, the ``x`` of the step)."""
    cz, cr, cq = context
    return GRUStep.apply(h, cz, cr, cq, gru.convz.weight, gru.convz.bias, gru.convr.weight, gru.convr.bias,
                         gru.convq.weight, gru.convq.bias, gru.convz.padding[0], dtype or conv_dtype(h), *inputs)
