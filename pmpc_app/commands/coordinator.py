"""``pmpc coordinator serve``: run the untrusted coordinator as a network service.

It loads one or more coordinator bundles (public material only), listens on
one TLS 1.3 port and serves every fleet there: a robot's TLS server name
(``<fleet id>.pmpc`` by default) picks its fleet's certificate, its client
certificate must come from that fleet's CA and names the robot. Per step it
runs the encrypted rounds with a deadline (``--step-budget-ms``) and an
optional iteration budget (``--max-iter-per-step``). ``--metrics`` prints
one line per step on stdout. SIGTERM/SIGINT stop it cleanly.

``--event-loop auto`` (the default) serves on uvloop where it is installed
(the ``coordinator`` extra), else on asyncio: uvloop's TLS transport is
compiled, asyncio's is Python, and the TLS records are most of the
coordinator's cost per message (:mod:`pmpc.event_loop`).

SIGHUP reloads every ``--bundle`` directory: a bundle that ``pmpc provision
--rekey ROBOT`` updated (copy its coordinator/ folder over the served one
first) puts the robot's new key in force between two steps; the fleet's
other robots stay connected and are told the new key. With a standby
shard (``route``), SIGHUP both shards: each holds the fleet's bundle.

``--http HOST:PORT`` serves ``/healthz``, ``/readyz`` and ``/metrics``
(Prometheus text) on a separate plain-HTTP port (loopback unless told).

``pmpc coordinator route --placement FILE --out haproxy.cfg`` writes the
HAProxy configuration of an SNI router in front of several coordinator
shards (TLS passed through unopened, each fleet on a primary and a standby
shard, failover on their ``/readyz``); ``--previous OLD`` prints which
fleets the change moves.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from pmpc.errors import UserError
from pmpc.event_loop import KINDS

NAME = "coordinator"
HELP = "run the coordinator service (encrypted rounds over mutual TLS)"
DESCRIPTION = __doc__


def add_arguments(parser: argparse.ArgumentParser) -> None:
    sub = parser.add_subparsers(dest="coordinator_command", metavar="ACTION", required=True)
    serve = sub.add_parser("serve", help="serve one or more fleets", description=__doc__,
                           formatter_class=argparse.RawDescriptionHelpFormatter)
    serve.add_argument("--bundle", type=Path, action="append", required=True, metavar="DIR",
                       help="a coordinator bundle directory (repeat for several fleets)")
    serve.add_argument("--listen", default="127.0.0.1:7443", metavar="HOST:PORT",
                       help="address to listen on (default 127.0.0.1:7443; port 0 = any free port)")
    serve.add_argument("--step-budget-ms", type=int, default=80, help="per-step deadline (default 80)")
    serve.add_argument("--max-iter-per-step", type=int, default=0, metavar="K",
                       help="iteration budget per step, 0 = none (default 0)")
    serve.add_argument("--metrics", action="store_true", help="print one metrics line per step on stdout")
    serve.add_argument("--log-level", default="info", choices=["debug", "info", "warning", "error"])
    serve.add_argument("--workers", type=int, default=1, metavar="N",
                       help="processes sharing each fleet's encrypted multiplications (default 1; "
                            "2+ on a dedicated multi-core host shortens every round)")
    serve.add_argument("--http", metavar="HOST:PORT", default=None,
                       help="serve /healthz, /readyz and /metrics (Prometheus) on this plain-HTTP address "
                            "(default: off; a HOST other than loopback exposes the counts to that network)")
    serve.add_argument("--event-loop", choices=KINDS, default="auto",
                       help="auto: uvloop where installed, else asyncio; uvloop: it or an error; asyncio: the "
                            "standard library's (default auto)")
    route = sub.add_parser("route", help="write the SNI router's HAProxy configuration from a placement file",
                           description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    route.add_argument("--placement", type=Path, required=True, metavar="FILE",
                       help="placement YAML (kind: placement): router address, shards, fleet -> primary, standby")
    route.add_argument("--out", type=Path, required=True, metavar="PATH", help="the haproxy.cfg to write")
    route.add_argument("--previous", type=Path, metavar="FILE",
                       help="the placement in force: print which fleets the change moves")


def _listen(text: str, option: str = "--listen") -> tuple[str, int]:
    host, sep, port = text.rpartition(":")
    if not sep or not host or not port.isdigit() or not 0 <= int(port) <= 65535:
        raise UserError(f"{option} must be HOST:PORT, got {text!r}")
    return host.strip("[]"), int(port)


def run(args: argparse.Namespace) -> int:
    if args.coordinator_command == "route":
        return _route(args)
    return _serve(args)


def _route(args: argparse.Namespace) -> int:
    from hw_config.placement import load_placement
    from pmpc_app.router import haproxy_config, moves

    placement = load_placement(args.placement)  # ConfigError: file, key and reason, exit 2
    previous = load_placement(args.previous) if args.previous else None
    try:
        args.out.write_text(haproxy_config(placement, str(args.placement)))
    except OSError as exc:
        raise UserError(f"--out {args.out}: {exc.strerror}") from None
    print(f"wrote {args.out}: {len(placement.fleets)} fleets on {len(placement.shards)} shards, "
          f"router on {placement.listen[0]}:{placement.listen[1]}")
    if previous is not None:
        changes = moves(previous, placement)
        print("\n".join(changes) if changes else "no fleet moves")
    return 0


def _serve(args: argparse.Namespace) -> int:
    import asyncio
    import logging

    from coordinator.bundle import load_fleet_bundle
    from coordinator.service import CoordinatorService, configure_logging, install_signal_handlers
    from pmpc import event_loop

    event_loop.resolve(args.event_loop)  # a missing uvloop is said before anything is loaded
    host, port = _listen(args.listen)
    http = _listen(args.http, "--http") if args.http else None
    if not 1 <= args.step_budget_ms <= 3_600_000:
        raise UserError(f"--step-budget-ms must be 1..3600000, got {args.step_budget_ms}")
    if not 0 <= args.max_iter_per_step <= 65535:
        raise UserError(f"--max-iter-per-step must be 0..65535, got {args.max_iter_per_step}")
    if not 1 <= args.workers <= 64:
        raise UserError(f"--workers must be 1..64, got {args.workers}")
    configure_logging(getattr(logging, args.log_level.upper()))
    fleets = [load_fleet_bundle(d) for d in args.bundle]
    if len({f.fleet_id for f in fleets}) != len(fleets):
        raise UserError("two bundles are for the same fleet id")

    def metrics(m) -> None:
        print(m.line(), flush=True)

    async def main() -> None:
        service = CoordinatorService(fleets, host, port, step_budget_ms=args.step_budget_ms,
                                     max_iter_per_step=args.max_iter_per_step,
                                     on_metrics=metrics if args.metrics else None, workers=args.workers,
                                     http=http)
        stop = asyncio.Event()
        install_signal_handlers(stop)
        _reload_on_hangup(service, args.bundle)
        try:
            bound = await service.start()
        except OSError as exc:
            where = args.listen + (f" or {args.http}" if args.http else "")
            raise UserError(f"cannot listen on {where}: {exc.strerror}") from None
        _freeze_tables(collect=True)
        if service.http is not None:
            print(f"http {service.http[0]}:{service.http[1]}", flush=True)
        print(f"listening {bound[0]}:{bound[1]}", flush=True)
        await service.serve(stop)

    event_loop.run(main(), args.event_loop)
    return 0


def _freeze_tables(collect: bool) -> None:
    """Freeze what the coordinator keeps (its fleets' fixed-base tables) out of the collector.

    Why: the tables are lists holding millions of big integers, and a full
    collection walks every item of every tracked list, a pause of tens of
    milliseconds with a handful of fleets, during which no step moves. They
    live as long as the process (or until a re-key replaces them), so the
    collector has nothing to find there. ``collect``: one full collection
    first, at start only; after a re-key, while steps run, the new tables
    are frozen without that pause (the replaced ones are freed by their
    reference counts). Not while the privacy audit runs: it lists the heap
    with ``gc.get_objects``, which leaves frozen objects out.
    """
    import gc

    from coordinator import audit
    from pmpc.gc_freeze import freeze_start_up

    if audit.enabled():
        return
    if collect:
        freeze_start_up("coordinator")
    else:
        gc.freeze()


def _reload_on_hangup(service, bundles) -> None:
    """SIGHUP: reload the bundles and apply re-keys (one line per outcome, never a crash)."""
    import asyncio
    import signal

    from coordinator.bundle import load_fleet_bundle

    async def reload() -> None:
        for directory in bundles:
            try:
                names = await service.rekey(load_fleet_bundle(directory))
                print(f"reloaded {directory}: re-keyed {', '.join(names) or 'nothing'}", flush=True)
                _freeze_tables(collect=False)
            except (UserError, ValueError) as exc:
                print(f"reload {directory}: kept the running keys: {exc}", flush=True)

    loop = asyncio.get_running_loop()
    try:
        loop.add_signal_handler(signal.SIGHUP, lambda: loop.create_task(reload()))
    except (NotImplementedError, RuntimeError, AttributeError):  # pragma: no cover - non-Unix
        pass
