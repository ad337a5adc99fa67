"""The zenoh router: one per host; every scaffold process is a client of it."""

from __future__ import annotations

import argparse
import os
import signal
import sys
import threading
from pathlib import Path

from services.common.bus import open_session
from services.common.config import add_common_args, bus_config_from_args
from services.common.errors import ScaffoldError
from services.common.service import configure_logging, malloc_trim
from services.common.stackdump import dump_stacks_on_signal

TRIM_CHECK_S = 1.0  # how often the router looks at its own size
TRIM_GROWTH_MB = 8.0  # grown this much since the last look: a large message passed, trim
TRIM_CHECKS = 3  # ... at this many checks in a row (it is freed once forwarded or dropped)


def rss_mb() -> float:
    """This process's resident set (MB), from /proc/self/statm (0 where there is none)."""
    try:
        pages = int(Path("/proc/self/statm").read_text().split()[1])
    except (OSError, IndexError, ValueError):
        return 0.0
    return pages * os.sysconf("SC_PAGE_SIZE") / 1e6


def wait_trimming(done: threading.Event) -> None:
    """Wait for ``done``; meanwhile give back what a large message's reassembly took: zenoh
    frees its buffer, but glibc keeps the pages unless told."""
    base = rss_mb()  # the size after the last trim (or the lowest seen since)
    pending = 0  # checks left to trim at: a message may still be held when growth is seen
    while not done.wait(TRIM_CHECK_S):
        now = rss_mb()
        if now - base > TRIM_GROWTH_MB:
            pending = TRIM_CHECKS
        if pending:
            pending -= 1
            malloc_trim()
            base = rss_mb()  # what stays is working set: no trim again until it grows more
        else:
            base = min(base, now)


def main(argv: list[str] | None = None) -> int:
    parser = add_common_args(argparse.ArgumentParser(prog="services.common.router"))
    args = parser.parse_args(argv)
    configure_logging(args.log_level)
    dump_stacks_on_signal()
    try:
        cfg = bus_config_from_args(args)
        session = open_session(cfg, "router", timeout=5.0)
    except ScaffoldError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 1
    done = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: done.set())
    signal.signal(signal.SIGINT, lambda *_: done.set())
    login = (f"authentication on ({cfg.credentials})" if cfg.authenticated
             else "authentication OFF (no credentials file)")
    peers = f", joined to {', '.join(cfg.peers)}" if cfg.peers else ""
    print(f"router listening on {cfg.endpoint}, {login}{peers}", file=sys.stderr, flush=True)
    try:
        wait_trimming(done)
    finally:
        session.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
