"""``python -m memory.annotate``: serve the annotation page on a dataset, or print its annotation-time summary."""

from __future__ import annotations

import argparse
import ipaddress
import json
import socket
import sys
from collections.abc import Sequence

from configs.cli import CommandParser

EXAMPLES = """examples:
  python -m memory.annotate ~/.cache/longhorizon/memory/hallway-n100-s0-...     # http://127.0.0.1:8765/
  python -m memory.annotate DATASET --port 0                                    # any free port (printed)
  python -m memory.annotate summary DATASET                                     # time per demonstration
  python -m memory.annotate DATASET --summary --json

keys on the page: click frame p then frame q to add (p, q); arrows move the cursor, Enter clicks it;
  ] or j or PageDown: next demonstration; [ or k or PageUp: previous; n: next unannotated; z or Ctrl+Z: undo;
  Esc: drop a half-made pair.  /play records a new demonstration from the keyboard.
"""


def _parser() -> argparse.ArgumentParser:
    p = CommandParser(
        prog="python -m memory.annotate",
        description="Mark memory dependency pairs (p, q) on the demonstrations of a memory dataset, in a web page.",
        epilog=EXAMPLES,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("dataset", help="dataset folder (memory.data format), with or without pairs")
    p.add_argument("--host", default="127.0.0.1", help="address to bind (default 127.0.0.1: this machine only)")
    p.add_argument("--port", type=int, default=8765, help="port (default 8765; 0 picks a free one)")
    p.add_argument("--frames", choices=("minigrid", "rgb"), default=None,
                   help="how to draw observations (default: Minigrid for 7x7x3 views, images otherwise)")
    p.add_argument("--verify", action="store_true", help="recompute the dataset's checksums when opening it")
    p.add_argument("--summary", action="store_true", help="print the annotation-time summary and exit")
    p.add_argument("--json", action="store_true", help="with --summary: print it as JSON")
    return p


def _summary(dataset: str, as_json: bool) -> int:
    from memory.annotate.summary import format_summary, summarize

    summary = summarize(dataset)
    print(json.dumps(summary, indent=2) if as_json else format_summary(summary))
    return 0


def _is_loopback(host: str) -> bool:
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point; returns the exit code (2 for a bad dataset or option)."""
    argv = list(sys.argv[1:] if argv is None else argv)
    if argv and argv[0] == "summary":
        sp = CommandParser(prog="python -m memory.annotate summary",
                                     description="Print time per demonstration (thesis annotation-time table).")
        sp.add_argument("dataset")
        sp.add_argument("--json", action="store_true")
        args = sp.parse_args(argv[1:])
        args.summary = True
    else:
        args = _parser().parse_args(argv)
    if not args.summary and not 0 <= args.port <= 65535:
        print(f"error: --port must be in [0, 65535], got {args.port}", file=sys.stderr)
        return 2

    from memory.data.format import DatasetError

    try:
        if args.summary:
            return _summary(args.dataset, args.json)
        from memory.annotate.app import create_app
        from memory.annotate.store import AnnotationStore

        store = AnnotationStore(args.dataset, verify=args.verify)
        allowed = None if _is_loopback(args.host) else ["*"]
        app = create_app(store, frame_kind=args.frames, allowed_hosts=allowed)
    except (DatasetError, PermissionError, ValueError, FileNotFoundError) as err:
        print(f"error: {err}", file=sys.stderr)
        return 2

    import uvicorn

    family = socket.AF_INET6 if ":" in args.host else socket.AF_INET
    sock = socket.socket(family, socket.SOCK_STREAM)
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
    try:
        sock.bind((args.host, args.port))
    except OSError as err:
        print(f"error: cannot listen on {args.host}:{args.port}: {err}", file=sys.stderr)
        return 2
    sock.listen(64)
    port = sock.getsockname()[1]
    shown = f"[{args.host}]" if family == socket.AF_INET6 else args.host
    flags = store.annotated_flags()
    print(f"memory.annotate: {store.root} ({store.ds.task}, {len(store)} demonstrations, {sum(flags)} annotated)")
    if allowed is not None:
        print(f"warning: listening on {args.host}: anyone who can reach it can edit this dataset", file=sys.stderr)
    print(f"serving on http://{shown}:{port}/  (play mode: http://{shown}:{port}/play; Ctrl+C stops)", flush=True)
    server = uvicorn.Server(uvicorn.Config(app, log_level="warning", access_log=False))
    server.run(sockets=[sock])
    return 0


if __name__ == "__main__":
    sys.exit(main())
