"""The ``igev`` console command."""

import argparse
import sys


def _bench(args) -> int:
    from . import bench

    return bench.main(device=args.device, json_path=args.json, quick=args.quick, threads=args.threads,
                      ops=args.ops)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="igev", description="IGEV++ stereo networks on the igev_ext ops.")
    commands = parser.add_subparsers(dest="command", required=True)
    bench = commands.add_parser("bench", help="time every op, native kernels against the pure-torch reference")
    bench.add_argument("--device", choices=["auto", "cpu", "cuda"], default="auto",
                       help="device to benchmark (auto: cuda when available, else cpu)")
    bench.add_argument("--json", metavar="PATH", help="also write the results as JSON to PATH ('-' for stdout)")
    bench.add_argument("--quick", action="store_true", help="small shapes only (a few seconds)")
    bench.add_argument("--threads", type=int, default=None, help="CPU threads (default: torch's default)")
    bench.add_argument("--ops", nargs="+", metavar="OP", help="only these ops (e.g. gwc_volume multi_range_volumes)")
    bench.set_defaults(run=_bench)
    return parser


def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    return args.run(args)


if __name__ == "__main__":
    sys.exit(main())
