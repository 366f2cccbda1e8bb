"""The argument fuzz of one op, run in its own process by tests/test_fuzz_args.py (a crash or a hang there is
a failure, not a dead test run): ``python tests/fuzz_args.py OP`` prints one JSON line per call.

Every argument of the op, in turn, takes each value of a list of wrong types and past-the-bound values while
the others stay valid; every call must raise ValueError or TypeError naming that argument. The public op
gets every value; ``torch.ops.igev_ext.<op>`` (the C++ checks) gets those its schema can bind (tensors,
ints within int64, float lists), and must answer alike.
"""

import json
import math
import sys

import numpy as np
import torch

import igev_ext

L, R = torch.randn(1, 8, 3, 5), torch.randn(1, 8, 3, 5)
V, D = torch.randn(1, 4, 12, 3, 5), torch.rand(1, 1, 3, 5) * 4
CORR = torch.randn(1, 3, 5, 6)
DL, UW = torch.randn(1, 1, 3, 5), torch.randn(1, 9, 12, 20)

_BAD_TENSORS = [None, 3, [1.0, 2.0], "x", L.long(), L.bool(), L.to(torch.complex64), L.to(torch.float8_e4m3fn),
                L[0], L[None], torch.randn(0), L.to("meta")]
_BAD_INTS = [-1, 0, 2**63, -2**63 - 1, 2**64, 1.5, float("nan"), "3", None, True, torch.tensor([1, 2]),
             torch.tensor(2.0), torch.tensor(True), torch.tensor([4]), torch.tensor([[4]]), np.array([4])]
_BAD_LEVELS = _BAD_INTS + [64, 65, 100, 2**62]
_BAD_RADII = [-1, -2**40, 2**24 + 1, 2**62, 2**63, 1.5, "4", None, False]
_BAD_SEQUENCES = [None, 3, "ab", V, torch.randn(3)]


def _cases():
    """``{op: (call(impl, args), valid args, {argument: (name in the message, schema type, bad values)})}``."""
    return {
        "gwc_volume": (lambda m, a: m.gwc_volume(a["left"], a["right"], a["max_disp"], a["num_groups"]),
                       dict(left=L, right=R, max_disp=4, num_groups=4),
                       {"left": ("left", "Tensor", _BAD_TENSORS), "right": ("right", "Tensor", _BAD_TENSORS),
                        "max_disp": ("max_disp", "int", _BAD_INTS + [2**62]),
                        "num_groups": ("num_groups", "int", _BAD_INTS + [3, 5, 16])}),
        "patch_volume": (lambda m, a: m.patch_volume(a["left"], a["right"], a["weight"], a["max_disp"],
                                                     a["num_groups"]),
                         dict(left=L, right=R, weight=torch.randn(4, 4, 2), max_disp=8, num_groups=4),
                         {"weight": ("weight", "Tensor", _BAD_TENSORS + [torch.randn(4, 4, 2, 2, 1), torch.randn(4, 3, 2),
                                                               torch.randn(0, 4, 2), torch.randn(4, 4, 0)]),
                          "max_disp": ("max_disp", "int", _BAD_INTS + [7, 2**62])}),
        "multi_range_volumes": (lambda m, a: m.multi_range_volumes(a["left"], a["right"], a["weights"], a["ranges"],
                                                                   a["num_groups"]),
                                dict(left=L, right=R, weights=[torch.randn(4, 4, 2), torch.randn(4, 4, 4)],
                                     ranges=[4, 8, 16], num_groups=4),
                                {"weights": ("weight", "Tensor[]", _BAD_SEQUENCES + [[], [torch.randn(4, 4, 2)], [None, None],
                                                                         [L, L]]),
                                 "ranges": ("range", "int[]", _BAD_SEQUENCES + [[], [4, 8], [0, 8, 16], [4, 6, 16],
                                                                       [8, 4, 16], [4, 8, 2**63], [4, 8, "16"],
                                                                       [4, 8.0, 16]]),
                                 "num_groups": ("num_groups", "int", _BAD_INTS)}),
        "geo_volume_lookup": (lambda m, a: m.geo_volume_lookup(a["volumes"], a["disp"], a["scales"], a["levels"],
                                                               a["radius"]),
                              dict(volumes=[V], disp=D, scales=[1.0], levels=[2], radius=4),
                              {"volumes": ("volumes", "Tensor[]", _BAD_SEQUENCES + [[], [None], [V[0]], [V.long()], [V, V],
                                                                        [V.to(torch.float8_e5m2)]]),
                               "disp": ("disp", "Tensor", _BAD_TENSORS + [D.long(), D[:, :, :2], torch.rand(1, 2, 3, 5)]),
                               "scales": ("scales", "float[]", _BAD_SEQUENCES + [[], [float("nan")], [math.inf], ["1"],
                                                                      [None], [1.0, 1.0], [torch.tensor([1.0])],
                                                                      [torch.tensor(True)]]),
                               "levels": ("levels", "int[]", [[v] for v in _BAD_LEVELS] + _BAD_SEQUENCES + [[], [2, 2]]),
                               "radius": ("radius", "int", _BAD_RADII)}),
        "corr_lookup": (lambda m, a: m.corr_lookup(a["corr"], a["disp"], a["levels"], a["radius"]),
                        dict(corr=CORR, disp=D, levels=2, radius=4),
                        {"corr": ("corr", "Tensor", _BAD_TENSORS + [CORR[:, :2], CORR.long()]),
                         "disp": ("disp", "Tensor", _BAD_TENSORS),
                         "levels": ("levels", "int", _BAD_LEVELS + [4]), "radius": ("radius", "int", _BAD_RADII)}),
        "feature_corr_lookup": (lambda m, a: m.feature_corr_lookup(a["left"], a["right"], a["disp"], a["levels"],
                                                                   a["radius"]),
                                dict(left=L, right=R, disp=D, levels=2, radius=4),
                                {"left": ("left", "Tensor", _BAD_TENSORS), "right": ("right", "Tensor", _BAD_TENSORS + [R[:, :4]]),
                                 "levels": ("levels", "int", _BAD_LEVELS + [4]), "radius": ("radius", "int", _BAD_RADII)}),
        "geometry_lookup": (lambda m, a: m.geometry_lookup(a["volumes"], a["disp"], a["scales"], a["levels"],
                                                           a["radius"], a["corr"], a["left"], a["right"],
                                                           a["corr_levels"]),
                            dict(volumes=[V], disp=D, scales=[1.0], levels=[2], radius=4, corr=CORR, left=None,
                                 right=None, corr_levels=2),
                            {"volumes": ("volumes", "Tensor[]", _BAD_SEQUENCES + [[None], [V[0]]]),
                             "levels": ("levels", "int[]", [[v] for v in _BAD_LEVELS]),
                             "radius": ("radius", "int", _BAD_RADII),
                             "corr": ("corr", "Tensor?", [3, "x", CORR[0], CORR.long()]),
                             "left": ("left", "Tensor?", [L, L[0]]),
                             "corr_levels": ("corr_levels", "int", _BAD_LEVELS + [4])}),
        "context_upsample": (lambda m, a: m.context_upsample(a["disp_low"], a["up_weights"]),
                             dict(disp_low=DL, up_weights=UW),
                             {"disp_low": ("disp_low", "Tensor", _BAD_TENSORS + [DL.double(), torch.randn(2, 1, 3, 5)]),
                              "up_weights": ("up_weights", "Tensor", _BAD_TENSORS + [UW[..., :19], UW[:, :8], UW.double(),
                                                                          torch.randn(1, 9, 0, 0)])}),
    }


def _bindable(kind: str, value) -> bool:
    """Whether torch.ops' schema parsing binds ``value`` to an argument of schema type ``kind``."""
    def is_int(v):
        return isinstance(v, int) and not isinstance(v, bool) and -2**63 <= v < 2**63

    if kind == "Tensor?" and value is None:
        return True
    if kind in ("Tensor", "Tensor?"):
        return isinstance(value, torch.Tensor)
    if kind == "int":
        return is_int(value)
    if not isinstance(value, (list, tuple)):
        return False
    element = {"Tensor[]": lambda v: isinstance(v, torch.Tensor), "int[]": is_int,
               "float[]": lambda v: is_int(v) or isinstance(v, float)}[kind]
    return all(element(v) for v in value)


def _describe(value) -> str:
    if isinstance(value, torch.Tensor):
        return f"Tensor{tuple(value.shape)}:{value.dtype}:{value.device}"
    if isinstance(value, (list, tuple)):
        return "[" + ", ".join(_describe(v) for v in value) + "]"
    return repr(value)


def fuzz(op: str):
    call, valid, arguments = _cases()[op]
    call(igev_ext, valid)  # the valid base case runs
    call(torch.ops.igev_ext, valid)
    for argument, (name, kind, values) in arguments.items():
        for value in values:
            args = dict(valid, **{argument: value})
            impls = [("op", igev_ext)] + ([("torch.ops", torch.ops.igev_ext)] if _bindable(kind, value) else [])
            for label, impl in impls:
                try:
                    call(impl, args)
                    outcome, message = "accepted", ""
                except (ValueError, TypeError) as error:
                    outcome, message = type(error).__name__, str(error)
                except Exception as error:  # noqa: BLE001  (any other error is what the fuzz looks for)
                    outcome, message = type(error).__name__, str(error)
                print(json.dumps({"op": op, "impl": label, "argument": argument, "name": name,
                                  "value": _describe(value), "outcome": outcome, "message": message}), flush=True)


if __name__ == "__main__":
    np.seterr(all="ignore")
    fuzz(sys.argv[1])
