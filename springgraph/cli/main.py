"""Command-line entry point: ``springgraph <command> ...``.

Every command lives in its own module ``springgraph.cli.cmd_<name>`` exposing
``add_arguments(parser)`` and ``run(args) -> int``; its one-line help is in
:data:`COMMANDS`. Only the chosen command's module is imported (it imports
what the command needs: torch, GTSAM, pycolmap), so ``springgraph --help``
stays fast.
"""

from __future__ import annotations

import argparse
import importlib
import signal
import sys

from springgraph.cli.exit_codes import EXIT_ERROR
from springgraph.errors import SpringgraphError

COMMANDS: dict[str, str] = {
    "simulate": "simulate a spring-mounted camera rig (mocap truth, optional video)",
    "evaluate": "compare an estimated trajectory with a reference (APE, RPE, alignment)",
    "train": "learn the spring model (DFN) from base + camera recordings",
    "solve": "estimate metric scale, gravity and base/camera trajectories from VO or video",
    "bench": "run benchmarks (simulation protocol, timing)",
    "discover": "model-discrepancy workflow: find and add missing physical effects",
    "demo": "simulate a rig, render a clip, run VO and solve it with the shipped model",
    "plan": "predict the scale and gravity accuracy of a recording before making it (Cramer-Rao bound)",
}


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="springgraph",
        description="Metric, gravity-aligned monocular state estimation on spring-mounted cameras.",
    )
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name, help_line in COMMANDS.items():
        p = sub.add_parser(name, help=help_line, description=help_line)
        p.set_defaults(_command=name)
        p.set_defaults(_module=f"springgraph.cli.cmd_{name}")
    return parser


def _terminate(signum: int, frame: object) -> None:
    """SIGTERM (a plain ``kill``, a job scheduler's timeout) unwinds like Ctrl-C, so that the all-or-nothing
    outputs (:mod:`springgraph.atomic`) remove their staging folders; the exit status is 128 + the signal."""
    raise SystemExit(128 + signum)


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    parser = build_parser()
    if not argv or argv[0] in ("-h", "--help") or argv[0] not in COMMANDS:
        parser.parse_args(argv or ["--help"])
        return 0
    name = argv[0]
    # lazy import: only the chosen command's module (`springgraph --help` 0.4 s; 4.5 s importing every command's)
    module = importlib.import_module(f"springgraph.cli.cmd_{name}")
    sub = argparse.ArgumentParser(prog=f"springgraph {name}", description=COMMANDS[name])
    module.add_arguments(sub)
    args = sub.parse_args(argv[1:])
    try:
        signal.signal(signal.SIGTERM, _terminate)
    except ValueError:  # not the main thread (main() called from a library user's worker thread): leave it
        pass
    try:
        return int(module.run(args) or 0)
    except SpringgraphError as exc:
        print(f"springgraph {name}: error: {exc}", file=sys.stderr)
        return EXIT_ERROR


if __name__ == "__main__":
    sys.exit(main())
