"""The ``igev`` console command."""

import argparse
import sys

from .registry import DEFAULT_MODEL, MODEL_NAMES, MODELS


class _Parser(argparse.ArgumentParser):
    """argparse whose usage errors are one line: what is wrong, and where the usage is (``--help``)."""

    def error(self, message):
        self.exit(2, f"{self.prog}: {message} (see {self.prog} --help)\n")


def _run_tool(name: str, run, args, keys) -> int:
    """Runs a tool; a bad argument (status 2) or a missing optional package (status 1) ends it with one line."""
    from .demo import UsageError
    from .extras import MissingExtraError

    try:
        return run(**{key: getattr(args, key) for key in keys})
    except UsageError as error:
        print(f"igev {name}: {error}", file=sys.stderr)
        return 2
    except MissingExtraError as error:
        print(f"igev {name}: {error}", file=sys.stderr)
        return 1


def _bench(args) -> int:
    from . import bench

    args.sweep = "quick" if args.quick else "full" if args.full else "default"
    return _run_tool("bench", bench.main, args, ("device", "json_path", "sweep", "threads", "ops", "plot", "compiled",
                                                 "match", "dtypes", "pass_labels"))


def _add_bench(commands) -> None:
    from .bench import OPS

    bench = commands.add_parser("bench", help="time every op, native kernels against the pure-torch reference",
                                description="Times every op at the networks' working points, native kernels "
                                            "against the pure-torch reference, one table row per op, case and "
                                            "pass as it finishes.")
    bench.add_argument("--device", choices=["auto", "cpu", "cuda"], default="auto",
                       help="device to benchmark (auto: cuda when available, else cpu)")
    bench.add_argument("--json", dest="json_path", metavar="PATH",
                       help="also write the results as JSON to PATH ('-' for stdout)")
    sweep = bench.add_mutually_exclusive_group()
    sweep.add_argument("--quick", action="store_true", help="small shapes only (CI's smoke run, under a minute)")
    sweep.add_argument("--full", action="store_true",
                       help="the whole sweep: also small shapes (CPU), the networks, at least three rounds per side")
    bench.add_argument("--threads", type=int, default=None, help="CPU threads, >= 1 (default: torch's default)")
    bench.add_argument("--ops", nargs="+", metavar="OP", help=f"only these ops: {', '.join(OPS)}")
    bench.add_argument("--match", nargs="+", metavar="TEXT",
                       help="only the cases whose name or shape contains one of these texts (e.g. kitti, "
                            "'torch.compile')")
    bench.add_argument("--dtype", dest="dtypes", nargs="+", metavar="DTYPE",
                       help="only the cases of these dtypes (e.g. float32 bfloat16)")
    bench.add_argument("--pass", dest="pass_labels", nargs="+", choices=["fwd", "fwd+bwd", "infer", "step"],
                       help="only these passes of each case (the networks': infer, step)")
    bench.add_argument("--compiled", action="store_true",
                       help="also time torch.compile of the reference (the official formulation) in each op's row, "
                            "after its compiling call, and give native's speed-up over it")
    bench.add_argument("--plot", metavar="PATH",
                       help="also draw native's speed-up and memory ratio per op and pass, in the format of "
                            "its extension (.png, .svg, .pdf or another of matplotlib's; needs matplotlib)")
    bench.set_defaults(run=_bench)


def _add_model_choice(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--model", choices=MODEL_NAMES, default=DEFAULT_MODEL,
                        help=f"network (default {DEFAULT_MODEL})")


def _per_model(field: str) -> str:
    """``16 for igev++, 8 for rt-igev, ...``: a registry field of every model, for the help texts."""
    return ", ".join(f"{getattr(spec, field)} for {name}" for name, spec in MODELS.items())


def _add_model_arguments(parser: argparse.ArgumentParser, iters_help: str) -> None:
    parser.add_argument("--checkpoint", metavar="PATH", help="official or own .pth (default: random weights, said so)")
    _add_model_choice(parser)
    parser.add_argument("--iters", type=int, default=None, help=iters_help)
    parser.add_argument("--backend", choices=["native", "reference"], default="native",
                        help="igev_ext ops or their pure-torch references (default native)")
    parser.add_argument("--device", default="auto", help="auto (cuda when available), cpu, cuda or cuda:N")
    parser.add_argument("--precision", choices=["float32", "float16", "bfloat16"], default="float32",
                        help="float32, or the official mixed precision in float16/bfloat16 (default float32)")


_MODEL_KEYS = ("checkpoint", "model", "iters", "backend", "device", "precision")


def _demo(args) -> int:
    from . import demo

    return _run_tool("demo", demo.main, args, ("left", "right", "gt", "out", "cuda_graph") + _MODEL_KEYS)


def _add_demo(commands) -> None:
    demo = commands.add_parser("demo", help="run a network on one stereo pair, write its disparity (.png, .pfm)",
                               description="Runs IGEV++, RT-IGEV or IGEV-Stereo on a stereo pair (default: "
                                           "scikit-image's Middlebury Motorcycle pair, with ground truth, when "
                                           "scikit-image is installed), writes the disparity with a colour bar "
                                           "(.png), its values "
                                           "(.pfm) and a sheet of the left image, the disparity and with ground "
                                           "truth the error map (_sheet.png), prints the runtime and, with ground "
                                           "truth, EPE and Bad-2.")
    demo.add_argument("--left", metavar="PATH", help="left image (any format Pillow reads)")
    demo.add_argument("--right", metavar="PATH", help="right image")
    demo.add_argument("--gt", metavar="PATH", help="ground-truth disparity (.pfm or KITTI 16-bit .png)")
    demo.add_argument("--out", default="demo_output/",
                      help="directory (existing or ending in /: <left stem>_disp.png/.pfm/_sheet.png) or file "
                           "prefix (<prefix>.png/.pfm/_sheet.png); default demo_output/")
    demo.add_argument("--cuda-graph", action="store_true",
                      help="record the forward as one CUDA graph (igevpp.compile_for_inference) and time a replay")
    _add_model_arguments(demo, f"GRU iterations (default {_per_model('demo_iters')}, as the official demos)")
    demo.set_defaults(run=_demo)


def _eval(args) -> int:
    from . import evaluate

    return _run_tool("eval", evaluate.main, args,
                     ("dataset", "root", "limit", "resolution", "max_disp", "verbose", "submit", "save")
                     + _MODEL_KEYS)


def _add_eval(commands) -> None:
    evaluate = commands.add_parser("eval", help="score a network on Middlebury, Scene Flow, KITTI or ETH3D, or write "
                                                "a KITTI submission",
                                   description="Evaluates a network on a dataset folder in its standard layout, "
                                               "with the official scripts' masks and averaging, and prints the "
                                               "metrics the paper reports (then all of them); with --submit, writes "
                                               "the KITTI benchmark files of the testing split instead.")
    evaluate.add_argument("--dataset", choices=["middlebury", "sceneflow", "kitti", "kitti2012", "eth3d"],
                          required=True, help="kitti is KITTI 2015")
    evaluate.add_argument("--root", metavar="PATH", required=True,
                          help="middlebury: MiddEval3 (or its parent); sceneflow: the folder with frames_finalpass/ "
                               "and disparity/; kitti, kitti2012: the KITTI 2015 / 2012 folder with training/ (and "
                               "testing/); eth3d: the folder with two_view_training/ and two_view_training_gt/")
    evaluate.add_argument("--limit", type=int, metavar="N", help="only the first N pairs")
    evaluate.add_argument("--resolution", choices=["F", "H", "Q"], default=None,
                          help="MiddEval3 resolution, --dataset middlebury only (default F)")
    bounds = "; ".join(f"{name}: " + ", ".join(f"{dataset} {'none' if bound is None else f'{bound:g}'}"
                                                for dataset, bound in spec.eval_max_disp.items())
                       for name, spec in MODELS.items())
    evaluate.add_argument("--max-disp", type=float, default=None,
                          help=f"count only |gt| < this, > 0 (default: the official script's bound for the dataset "
                               f"and model: {bounds})")
    evaluate.add_argument("--submit", metavar="DIR",
                          help="kitti, kitti2012: predict the testing split and write the benchmark's 16-bit PNGs "
                               "(disparity x 256) to DIR/disp_0/<id>_10.png (KITTI 2015) or DIR/<id>_10.png "
                               "(KITTI 2012), ready to zip; no metrics")
    evaluate.add_argument("--verbose", action="store_true", help="print every pair's metrics")
    evaluate.add_argument("--save", metavar="DIR",
                          help="write a sheet per pair into DIR (left image, disparity, error map; needs matplotlib)")
    _add_model_arguments(evaluate, f"GRU iterations (default {_per_model('eval_iters')}, as the official scripts)")
    evaluate.set_defaults(run=_eval)


def _verify(args) -> int:
    from igev_ext import verify

    return verify.run(args)


def _add_verify(commands) -> None:
    from igev_ext import verify

    parser = commands.add_parser("verify", help="check the native kernels against the references on this machine",
                                 description=verify.__doc__.strip().splitlines()[0])
    verify.add_arguments(parser)
    parser.set_defaults(run=_verify)


def _train(args) -> int:
    from . import train

    return train.run_train(args)


def _add_train(commands) -> None:
    from . import train

    parser = commands.add_parser("train", help="train IGEV++, RT-IGEV or IGEV-Stereo with the official recipe "
                                               "(torchrun for DDP)",
                                 description="Trains IGEV++, RT-IGEV or IGEV-Stereo with the official recipe (loss, "
                                             "AdamW, one-cycle LR, clipping, mixed precision) on the official "
                                             "training sets, a folder dataset or procedural synthetic pairs; "
                                             "checkpoints, --resume, and multi-GPU through torchrun.")
    train.add_train_arguments(parser)
    parser.set_defaults(run=_train)


def _export(args) -> int:
    from . import export

    return _run_tool("export", export.main, args,
                     ("height", "width", "model", "checkpoint", "iters", "out", "dynamic", "opset", "verify"))


def _add_export(commands) -> None:
    parser = commands.add_parser("export", help="export a network to ONNX (standard operators), check it "
                                                "with onnxruntime",
                                 description="Exports the inference network (test mode, the GRU iterations "
                                             "unrolled) to one ONNX file of standard operators (no custom ops, no "
                                             "GridSample), at a fixed or dynamic input size. Inputs left and right "
                                             "[1, 3, H, W] float32 in [0, 255], output disparity [1, 1, H, W]. "
                                             "Needs onnx and onnxscript (and onnxruntime for --verify): "
                                             "pip install .[export].")
    _add_model_choice(parser)
    parser.add_argument("--checkpoint", metavar="PATH", help="official or own .pth (default: random weights, said so)")
    parser.add_argument("--height", type=int, required=True,
                        help="input height, a multiple of 32 (with --dynamic: the height of the trace, >= 64)")
    parser.add_argument("--width", type=int, required=True, help="input width, a multiple of 32 (likewise)")
    parser.add_argument("--iters", type=int, default=None,
                        help=f"GRU iterations, unrolled in the graph (default {_per_model('demo_iters')})")
    parser.add_argument("--out", default="model.onnx", help="the .onnx file to write (default model.onnx)")
    parser.add_argument("--dynamic", action="store_true",
                        help="dynamic height and width axes (any multiples of 32, >= 64, at run time)")
    parser.add_argument("--opset", type=int, default=18, help="ONNX opset, 18..23 (default 18)")
    parser.add_argument("--verify", action="store_true",
                        help="run the graph with onnxruntime (CPU) against PyTorch, on scikit-image's Motorcycle pair "
                             "when installed and the size fits (512x768, or --dynamic), else on a random pair; "
                             "exit status 1 above 1e-3 relative")
    parser.set_defaults(run=_export)


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="igev", description="IGEV++ stereo networks on the igev_ext ops.")
    commands = parser.add_subparsers(dest="command", required=True)  # subcommands' parsers are _Parser too
    _add_bench(commands)
    _add_demo(commands)
    _add_eval(commands)
    _add_verify(commands)
    _add_train(commands)
    _add_export(commands)
    return parser


def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    return args.run(args)


if __name__ == "__main__":
    sys.exit(main())
