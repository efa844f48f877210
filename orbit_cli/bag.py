"""``orbit bag {record,play,info,salvage}``: rosbag2 recordings of the graph.

Every verb takes a rosbag2 directory (``metadata.yaml`` + one ``.mcap``, what ``record``
writes to a path that does not end in ``.mcap``) or a bare ``.mcap`` file.

``record`` and ``play`` run the recorder and player nodes (orbit_msgs_py.recorder/player)
in this process on ``--domain-id`` with ``--discovery`` (LOCALHOST, like ``orbit launch``);
Ctrl-C closes a recording cleanly. ``info`` prints topics, types, counts, duration and
episodes; ``salvage`` copies every complete chunk of a damaged recording into a valid bag.
Exit codes: 0 success, 1 a bag cannot be read or written (one ``error:`` line, no
traceback), 2 bad options; a node's own exit code otherwise.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
from collections.abc import Callable
from pathlib import Path
from typing import Any

import yaml

from orbit_cli.launch import DISCOVERY_RANGES, MAX_DOMAIN_ID


def _run_node(main: Callable[[list[str]], int], params: dict[str, Any]) -> int:
    """Run a node's ``main`` in this process with ``params`` (through a params file)."""
    with tempfile.NamedTemporaryFile("w", suffix=".yaml", prefix="orbit-bag-") as f:
        yaml.safe_dump({"/**": {"ros__parameters": params}}, f)
        f.flush()
        return main(["orbit bag", "--ros-args", "--params-file", f.name])


def _graph_env(args: argparse.Namespace) -> None:
    if not 0 <= args.domain_id <= MAX_DOMAIN_ID:
        raise ValueError(f"--domain-id {args.domain_id}: must be within 0..{MAX_DOMAIN_ID}")
    os.environ["ROS_DOMAIN_ID"] = str(args.domain_id)
    os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = args.discovery


def cmd_record(args: argparse.Namespace) -> int:
    _graph_env(args)
    from orbit_msgs_py import recorder

    return _run_node(recorder.main, {
        "path": str(Path(args.path).resolve()), "topics": ",".join(args.topics),
        "chunk_size": args.chunk_size, "flush_period": args.flush_period,
        "overwrite": args.overwrite, "use_sim_time": args.use_sim_time})


def cmd_play(args: argparse.Namespace) -> int:
    _graph_env(args)
    if args.rate < 0:
        raise ValueError(f"--rate {args.rate}: must be >= 0 (0 = as fast as possible)")
    from orbit_msgs_py import player

    return _run_node(player.main, {
        "path": str(Path(args.path).resolve()), "topics": ",".join(args.topics),
        "rate": float(args.rate), "clock": args.clock, "wait_timeout": args.wait})


def format_info(result: dict[str, Any]) -> str:
    """``orbit bag info`` as text."""
    lines = [f"bag:       {result['directory']} (rosbag2 directory)"] if result["directory"] else []
    lines += [f"path:      {result['path']} ({result['size_bytes'] / 1e6:.2f} MB, "
             f"{result['chunks']} chunks, {', '.join(result['compression']) or '-'})",
             f"messages:  {result['messages']}",
             f"duration:  {result['duration_s']:.3f} s (log time {result['start_ns']} .. "
             f"{result['end_ns']} ns)"]
    episodes = result["episodes"]
    if episodes:
        steps = ", ".join(f"{e}: {n}" for e, n in episodes["steps"].items())
        lines.append(f"episodes:  {episodes['count']} (step info messages per episode: {steps})")
    lines.append("topics:")
    width = max((len(t) for t in result["topics"]), default=0)
    for topic, entry in sorted(result["topics"].items()):
        lines.append(f"  {topic:<{width}}  {entry['count']:>7}  {entry['type']}")
    return "\n".join(lines)


def cmd_info(args: argparse.Namespace) -> int:
    from orbit_msgs_py.bag import BagError, info

    try:
        result = info(args.path)
    except BagError as exc:
        if "truncated" in str(exc) or "corrupt" in str(exc):
            raise BagError(f"{exc}\n  recover it with: orbit bag salvage {args.path} OUT") from None
        raise
    print(json.dumps(result) if args.json else format_info(result))
    return 0


def cmd_salvage(args: argparse.Namespace) -> int:
    from orbit_msgs_py.bag import salvage

    result = salvage(args.input, args.output, overwrite=args.overwrite)
    if args.json:
        print(json.dumps(result))
        return 0
    state = (f"input truncated at byte {result['bytes_read']} of {result['bytes_total']}"
             f" ({result['error']})" if result["truncated"] else "input complete")
    print(f"salvaged {result['messages']} messages on {result['channels']} topics from "
          f"{result['chunks']} chunks into {args.output}; {state}; skipped "
          f"{result['skipped_chunks']} chunks and {result['skipped_messages']} messages")
    return 0


def prefill_trainer(trainer: Any, paths: list[str], require_mpc: bool = True) -> int:
    """``orbit train --from-bag``: pre-fill a fresh run's buffer; 0, or an exit code."""
    from orbit_msgs_py.bag import BagError
    from orbit_trainer.from_bag import prefill

    if (Path(trainer.out) / "buffer.npz").exists():
        print(f"orbit train: error: --from-bag needs a fresh run, {trainer.out} has a buffer",
              file=sys.stderr)
        return 2
    try:
        report = prefill(trainer.buffer, paths, require_mpc, trainer.guard)
    except BagError as exc:
        print(f"orbit train: error: {exc}", file=sys.stderr)
        return 1
    print(f"pre-filled the replay buffer from {len(paths)} bag(s): {json.dumps(report)}")
    return 0


def _graph_options(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--domain-id", type=int, default=int(os.environ.get("ROS_DOMAIN_ID", 0)),
                        help="ROS_DOMAIN_ID of the graph (default: $ROS_DOMAIN_ID or 0)")
    parser.add_argument("--discovery", choices=DISCOVERY_RANGES, default="LOCALHOST",
                        help="ROS_AUTOMATIC_DISCOVERY_RANGE of the node")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """The subcommands and options of ``orbit bag``."""
    from orbit_msgs_py.bag import DEFAULT_CHUNK_SIZE

    sub = parser.add_subparsers(dest="bag_command", required=True)
    r = sub.add_parser("record", help="record topics of a running graph into a rosbag2 bag")
    r.add_argument("path", help="output rosbag2 directory (or .mcap file)")
    r.add_argument("--topics", nargs="+", default=[],
                   help="topic names or contract roles (default: every contract topic); a "
                        "name outside the contract (/rosout) is recorded once it is published")
    r.add_argument("--chunk-size", type=int, default=DEFAULT_CHUNK_SIZE,
                   help="uncompressed chunk size in bytes (a crash loses at most one chunk)")
    r.add_argument("--flush-period", type=float, default=1.0,
                   help="also close the open chunk this often, in seconds (0: only when full)")
    r.add_argument("--use-sim-time", action="store_true", help="log times from /clock")
    r.add_argument("--overwrite", action="store_true", help="replace an existing file")
    _graph_options(r)
    r.set_defaults(bag_func=cmd_record)

    p = sub.add_parser("play", help="republish a recording at its recorded pace")
    p.add_argument("path", help="bag directory or .mcap file")
    p.add_argument("--rate", type=float, default=1.0, help="pace factor (0: as fast as possible)")
    p.add_argument("--topics", nargs="+", default=[], help="play only these topics")
    p.add_argument("--clock", action="store_true", help="publish /clock from the log times")
    p.add_argument("--wait", type=float, default=5.0,
                   help="wait up to this long for subscribers before playing (s)")
    _graph_options(p)
    p.set_defaults(bag_func=cmd_play)

    i = sub.add_parser("info", help="topics, types, counts, duration and episodes of a bag")
    i.add_argument("path", help="bag directory or .mcap file")
    i.add_argument("--json", action="store_true", help="print one JSON object")
    i.set_defaults(bag_func=cmd_info)

    s = sub.add_parser("salvage", help="recover the complete chunks of a damaged bag")
    s.add_argument("input", help="damaged bag directory or .mcap file (only read)")
    s.add_argument("output", help="new bag directory (or .mcap file)")
    s.add_argument("--overwrite", action="store_true", help="replace an existing output")
    s.add_argument("--json", action="store_true", help="print one JSON object")
    s.set_defaults(bag_func=cmd_salvage)


def run(args: argparse.Namespace) -> int:
    """Run ``orbit bag ...``; the exit code."""
    from orbit_msgs_py.bag import BagError

    try:
        return args.bag_func(args)
    except ValueError as exc:
        print(f"orbit bag {args.bag_command}: error: {exc}", file=sys.stderr)
        return 2
    except BagError as exc:
        print(f"orbit bag {args.bag_command}: error: {exc}", file=sys.stderr)
        return 1


def main(argv: list[str] | None = None) -> int:
    """``python -m orbit_cli.bag``: the same as ``orbit bag``, without the other
    subcommands' imports."""
    parser = argparse.ArgumentParser(prog="orbit bag", description=__doc__.split("\n")[0])
    add_arguments(parser)
    return run(parser.parse_args(argv))


if __name__ == "__main__":
    raise SystemExit(main())
