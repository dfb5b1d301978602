"""``beambots console``: parse the options, bind, print the URL, serve until interrupted."""

from __future__ import annotations

import argparse
import asyncio
import ipaddress
import logging
import os
import socket
import sys
from pathlib import Path

__all__ = ["add_parser", "run", "PASSWORD_ENV"]

PASSWORD_ENV = "BEAMBOTS_CONSOLE_PASSWORD"


def add_parser(sub: argparse._SubParsersAction) -> None:
    """Add ``console`` to the ``beambots`` sub-commands."""
    p = sub.add_parser(
        "console", help="serve the live operator console (a web page) for the running robots",
        description="Serve a web page that shows every running robot live (safety state, operational state, "
        "last causes, hardware errors, guardian health, recent transitions, journal) with Arm, Disarm, "
        "Force disarm and an always-visible Disarm all. Prints the URL to open: it carries a one-time token "
        "that opens a session. Requests go through each robot's operator socket, exactly like `beambots arm`.",
        epilog=f"Off loopback (e.g. --host 0.0.0.0) the console needs a password (${PASSWORD_ENV}) or TLS "
        "(--tls-cert/--tls-key). Exit status: 0 stopped, 2 bad options.")
    p.add_argument("--host", default="127.0.0.1", help="address to listen on (default 127.0.0.1: this machine only)")
    p.add_argument("--port", type=int, default=8765, help="port (default 8765; 0 picks a free one)")
    p.add_argument("--fleet", metavar="URL", help="also show the robots of the fleet on this MQTT broker "
                   "(mqtt[s]://[user:password@]host[:port]); Disarm all then holds the fleet e-stop")
    p.add_argument("--tls-cert", metavar="PEM", help="serve HTTPS with this certificate")
    p.add_argument("--tls-key", metavar="PEM", help="the certificate's private key")
    p.add_argument("--log-level", choices=["DEBUG", "INFO", "WARNING", "ERROR"], default="WARNING")
    p.set_defaults(func=run)


def _is_loopback(host: str) -> bool:
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


def _is_wildcard(host: str) -> bool:
    try:
        return ipaddress.ip_address(host).is_unspecified
    except ValueError:
        return False


def run(args: argparse.Namespace) -> int:
    """Body of ``beambots console``."""
    try:
        import uvicorn

        from ._app import create_app
        from ._hub import Hub
        from ._security import Security
    except ImportError as exc:
        print(f"beambots console: needs {exc.name!r}; install beambots[console]", file=sys.stderr)
        return 2
    logging.basicConfig(level=args.log_level, format="%(asctime)s %(name)s %(levelname)s %(message)s")
    if bool(args.tls_cert) != bool(args.tls_key):
        print("beambots console: --tls-cert and --tls-key go together", file=sys.stderr)
        return 2
    for opt in ("tls_cert", "tls_key"):
        f = getattr(args, opt)
        if f and not Path(f).is_file():
            print(f"beambots console: --{opt.replace('_', '-')} {f}: no such file", file=sys.stderr)
            return 2
    password = os.environ.get(PASSWORD_ENV) or None
    tls = bool(args.tls_cert)
    if not _is_loopback(args.host):
        print(f"beambots console: WARNING: listening on {args.host}, reachable from other machines; anyone "
              "who can open the page can arm and disarm these robots", file=sys.stderr)
        if password is None and not tls:
            print(f"beambots console: refusing to listen on {args.host} without a password or TLS: set "
                  f"${PASSWORD_ENV}, or pass --tls-cert and --tls-key", file=sys.stderr)
            return 2
    if not 0 <= args.port <= 65535:
        print(f"beambots console: --port {args.port}: expected 0..65535", file=sys.stderr)
        return 2
    family = socket.AF_INET6 if ":" in args.host else socket.AF_INET
    sock = socket.socket(family, socket.SOCK_STREAM)
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
    try:
        sock.bind((args.host, args.port))
    except OSError as exc:
        sock.close()
        print(f"beambots console: cannot listen on {args.host}:{args.port}: {exc.strerror}", file=sys.stderr)
        return 2
    sock.listen(64)
    port = sock.getsockname()[1]
    scheme = "https" if tls else "http"
    if _is_wildcard(args.host):
        allowed = None  # any name of this machine; the password or TLS protects it
        shown = socket.gethostname()
    else:
        shown = f"[{args.host}]" if ":" in args.host else args.host
        allowed = {f"{shown}:{port}"}
        if _is_loopback(args.host):
            allowed |= {f"localhost:{port}", f"127.0.0.1:{port}", f"[::1]:{port}"}
    fleet = None
    if args.fleet:
        try:
            from ._fleet import FleetWatch

            fleet = FleetWatch(args.fleet)
        except ImportError as exc:
            sock.close()
            print(f"beambots console: --fleet needs {exc.name!r}; install beambots[fleet]", file=sys.stderr)
            return 2
        except ValueError as exc:
            sock.close()
            print(f"beambots console: --fleet {args.fleet}: {exc}", file=sys.stderr)
            return 2
    security = Security(allowed_hosts=allowed, scheme=scheme, password=password)
    app = create_app(Hub(fleet=fleet), security, secure_cookie=tls)
    config = uvicorn.Config(app, log_level=args.log_level.lower(), lifespan="on", timeout_graceful_shutdown=2,
                            ssl_certfile=args.tls_cert, ssl_keyfile=args.tls_key, access_log=False)
    server = uvicorn.Server(config)
    print(f"beambots console: open {scheme}://{shown}:{port}/?token={security.token}", flush=True)
    if password is not None:
        print(f"beambots console: a password (${PASSWORD_ENV}) is also required", flush=True)
    try:
        asyncio.run(server.serve(sockets=[sock]))
    except KeyboardInterrupt:
        pass
    finally:
        sock.close()
    return 0
