"""The zenoh router: one per host; every scaffold process is a client of it."""

from __future__ import annotations

import argparse
import signal
import sys
import threading

from services.common.bus import open_session
from services.common.config import add_common_args, bus_config_from_args
from services.common.errors import ScaffoldError
from services.common.service import configure_logging


def main(argv: list[str] | None = None) -> int:
    parser = add_common_args(argparse.ArgumentParser(prog="services.common.router"))
    args = parser.parse_args(argv)
    configure_logging(args.log_level)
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
        done.wait()
    finally:
        session.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
