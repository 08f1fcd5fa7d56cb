"""``auvgw``: the command line of the planner, the gateway and the demo."""

from __future__ import annotations

import argparse
import asyncio
import logging
import os
import subprocess
import sys
from pathlib import Path

from gateway.links import netns


def _cmd_plan(args: argparse.Namespace) -> int:
    from gateway.planning.export import write_plan_outputs
    from gateway.planning.planner import make_plan
    from gateway.planning.scenario import ScenarioError, load_scenario

    try:
        scenario = load_scenario(args.scenario)
    except ScenarioError as exc:
        print(f"auvgw plan: {exc}", file=sys.stderr)
        return 2
    plan = make_plan(scenario, seed=args.seed, d_max=args.d_max, use_beacons=not args.no_beacons)
    paths = write_plan_outputs(plan, args.out)
    print(f"{scenario.name}: {plan.path_length_m / 1000:.2f} km, {len(plan.beacons)} beacons, "
          f"AUV starts {plan.auv_start_delay_s:.0f} s after the USV")
    print("wrote " + ", ".join(str(p) for p in paths.values()))
    return 0


def _cmd_gateway(args: argparse.Namespace) -> int:
    from gateway.config import ConfigError, load_config
    from gateway.links.clock import MissionClock
    from gateway.service import run_gateway

    logging.basicConfig(level=args.log_level, stream=sys.stderr,
                        format="%(asctime)s gateway %(levelname)s %(name)s: %(message)s")
    try:
        config = load_config(args.config)
    except ConfigError as exc:
        print(f"auvgw gateway: {exc}", file=sys.stderr)
        return 2
    t0 = args.t0 if args.t0 is not None else __import__("time").time()
    return run_gateway(config, MissionClock(t0, args.scale))


def _cmd_demo(args: argparse.Namespace) -> int:
    from gateway.demo import DemoOptions, format_summary, run_demo

    if args.can == "udp_multicast":
        netns.reexec_isolated()
    logging.basicConfig(level=logging.WARNING, stream=sys.stderr,
                        format="%(asctime)s demo %(levelname)s %(message)s")
    opts = DemoOptions(out=args.out, scale=args.scale, seed=args.seed, beacons=not args.no_beacons,
                       d_max=args.d_max, progress=not args.no_progress)
    report = asyncio.run(run_demo(opts))
    print(f"\nauvgw demo ({'with' if opts.beacons else 'without'} beacons): {args.out / 'report.json'}, "
          f"{args.out / 'map.png'}")
    print(format_summary(report))
    return 0 if report["mission_completed"] else 1


def _cmd_netns(args: argparse.Namespace) -> int:
    """Run a command inside a fresh loopback-only network namespace."""
    command = [c for c in args.command if c != "--"]
    if not command:
        print("auvgw netns: give a command, e.g. auvgw netns -- python -m pytest", file=sys.stderr)
        return 2
    if netns.is_isolated():
        return subprocess.call(command)
    return subprocess.call(netns.isolated_command(command), env={**os.environ, netns.ENV_MARK: "1"})


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="auvgw", description="Covert AUV navigation gateway")
    sub = parser.add_subparsers(dest="command", required=True)

    p = sub.add_parser("plan", help="plan a scenario (name of a shipped one, or a TOML file)")
    p.add_argument("scenario")
    p.add_argument("--out", type=Path, default=Path("plan_out"))
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--d-max", type=float, default=None, help="USBL effective range (m), overrides the scenario")
    p.add_argument("--no-beacons", action="store_true", help="plan without calibration beacons")
    p.set_defaults(func=_cmd_plan)

    g = sub.add_parser("gateway", help="run the gateway service")
    g.add_argument("--config", type=Path, required=True)
    g.add_argument("--t0", type=float, default=None, help="mission epoch (wall seconds); default now")
    g.add_argument("--scale", type=float, default=1.0, help="mission seconds per wall second (1 = real time)")
    g.add_argument("--log-level", default="INFO")
    g.set_defaults(func=_cmd_gateway)

    d = sub.add_parser("demo", help="plan the quick scenario and run it on the simulators")
    d.add_argument("--out", type=Path, default=Path("demo_out"))
    d.add_argument("--scale", type=float, default=40.0, help="faster-than-real-time factor")
    d.add_argument("--seed", type=int, default=3)
    d.add_argument("--d-max", type=float, default=None)
    d.add_argument("--no-beacons", action="store_true", help="run the same mission without beacons")
    d.add_argument("--no-progress", action="store_true")
    d.add_argument("--can", default="udp_multicast", help=argparse.SUPPRESS)
    d.set_defaults(func=_cmd_demo)

    n = sub.add_parser("netns", help="run a command in a loopback-only network namespace")
    n.add_argument("command", nargs=argparse.REMAINDER)
    n.set_defaults(func=_cmd_netns)
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    return int(args.func(args))


if __name__ == "__main__":
    sys.exit(main())
