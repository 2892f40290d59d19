"""``python -m benchmarks [throughput|knowledge|sample-efficiency|all] [options]`` (from the repo root)."""

from __future__ import annotations

import argparse
import importlib.util
import subprocess
import sys


def _parser() -> argparse.ArgumentParser:
    from benchmarks import knowledge_cost, sample_efficiency, throughput

    p = argparse.ArgumentParser(prog="python -m benchmarks", description=__doc__)
    p.add_argument(
        "--threads",
        type=int,
        default=1,
        help="torch intra-op threads (default 1: the models are tiny and every op of a batch of 16 pays for "
        "thread hand-offs; 0 keeps torch's default)",
    )
    p.add_argument("--results-dir", default="bench-results", help="where the JSON results go")
    sub = p.add_subparsers(dest="command")
    for name, module, help_ in (
        ("throughput", throughput, "training frames/s: PPO-KGRL vs plain PPO vs the raw env"),
        ("knowledge", knowledge_cost, "cost of the rules, the attention and the mixture per batch"),
        ("sample-efficiency", sample_efficiency, "frames until mean eval return >= 0.9 (long)"),
    ):
        sp = sub.add_parser(name, help=help_)
        module.add_arguments(sp)
        sp.set_defaults(func=module.run)
    sub.add_parser("all", help="throughput, knowledge, fetch_reach (if present) and sample-efficiency")
    return p


def main(argv: list[str] | None = None) -> int:
    p = _parser()
    argv = list(sys.argv[1:] if argv is None else argv)
    args = p.parse_args(argv)
    if args.command in (None, "all"):
        prefix = ["--threads", str(args.threads), "--results-dir", args.results_dir]
        for name in ("throughput", "knowledge"):
            sub = p.parse_args([*prefix, name])
            sub.func(sub)
        if importlib.util.find_spec("benchmarks.fetch_reach") is not None:
            # SAC-KGRL vs SAC on FetchReach, maintained separately: run it as its own program.
            subprocess.run([sys.executable, "-m", "benchmarks.fetch_reach"], check=False)
        sub = p.parse_args([*prefix, "sample-efficiency"])
        sub.func(sub)
        return 0
    args.func(args)
    return 0


if __name__ == "__main__":
    sys.exit(main())
