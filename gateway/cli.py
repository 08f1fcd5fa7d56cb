"""``auvgw``: the command line of the planner, the gateway, the demo and the replay.

Every value on it is checked before any work starts, and a bad one is one
line on stderr naming the flag or the field, and exit 2 (as a bad file is).
A flag that stands for a scenario field (``--d-max`` is ``usbl.d_max_m``,
``SCENARIO_FLAGS``) is put into the scenario's TOML document and read with
the rest of it by the scenario reader (``scenario.Override``), so it meets
the very checks of that field, the ones against the other fields included;
every other flag is read by the settings reader's checks too
(``protocols.settings.flag_number``, ``flag_integer``).
"""

from __future__ import annotations

import argparse
import asyncio
import logging
import os
import signal
import subprocess
import sys
from dataclasses import replace
from pathlib import Path
from typing import TYPE_CHECKING, NoReturn

from links import netns
from links.process import add_clock_arguments
from protocols.settings import flag_integer, flag_number

if TYPE_CHECKING:
    from gateway.planning.scenario import Override

LOG_LEVELS = ("DEBUG", "INFO", "WARNING", "ERROR", "CRITICAL")


# argparse dest -> (scenario field, flag): the flags of `auvgw plan` that stand for a scenario field
SCENARIO_FLAGS = {
    "d_max": ("usbl.d_max_m", "--d-max"),
    "eta": ("usbl.eta", "--eta"),
    "overlap": ("sonar.lane_overlap", "--overlap"),
    "margin": ("planner.obstacle_margin_m", "--margin"),
    "max_error": ("planner.max_error_m", "--max-error"),
    "prediction": ("planner.prediction", "--prediction"),
    "coverage_target": ("planner.coverage_target", "--coverage-target"),
}


def _overrides(args: argparse.Namespace) -> list[Override]:
    from gateway.planning.scenario import Override

    return [Override(field, getattr(args, dest), flag) for dest, (field, flag) in SCENARIO_FLAGS.items()
            if getattr(args, dest, None) is not None]


def _out_dir(path: Path) -> None:
    """Make ``--out`` before the work, so that a directory that cannot be made costs nothing."""
    from protocols.settings import SettingsError

    try:
        path.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise SettingsError(f"argument --out: cannot make directory {str(path)!r}: {exc.strerror or exc}") from None


def _cmd_plan(args: argparse.Namespace) -> int:
    from gateway.planning.export import write_plan_outputs
    from gateway.planning.planner import make_plan
    from gateway.planning.scenario import load_scenario

    try:
        scenario = load_scenario(args.scenario, _overrides(args))
        _out_dir(args.out)
        shown = args.progress or sys.stderr.isatty()
        plan = make_plan(scenario, seed=args.seed, use_beacons=not args.no_beacons,
                         direction_deg=args.direction_deg, irregular=not args.on_track, decoys=args.decoys,
                         progress=(lambda line: print(f"planning: {line}", file=sys.stderr, flush=True))
                         if shown else None)
    except ValueError as exc:  # a SettingsError, PlanningError, TransitError or UsvRouteError
        print(f"auvgw plan: {exc}", file=sys.stderr)
        return 2
    paths = write_plan_outputs(plan, args.out)
    print(f"{scenario.name}: {plan.path_length_m / 1000:.2f} km of AUV route "
          f"({plan.duration_s / 3600:.1f} h), lanes at {plan.sweep_direction_deg:.1f} deg, "
          f"{len(plan.beacons)} beacons for d_max {plan.d_max_m:.0f} m (prediction {plan.prediction})")
    print(f"USV leads the AUV by {plan.auv_start_delay_s:.0f} s; concealment {plan.concealment_score:.3f} "
          f"(naive plan {plan.naive_concealment_score:.3f}; share of the lanes an observer reconstructs)")
    print("wrote " + ", ".join(str(p) for p in paths.values()))
    return 0


def _cmd_evaluate(args: argparse.Namespace) -> int:
    from tqdm import tqdm

    from gateway.evaluation.evaluate import D_MAX_M, evaluate
    from gateway.evaluation.report import write_report
    from gateway.planning.plan import PlanError
    from gateway.planning.scenario import ScenarioError

    bars: dict[str, tqdm[None]] = {}

    def progress(label: str, done: int, total: int) -> None:
        bar = bars.get(label)
        if bar is None:
            for old in bars.values():
                old.close()
            bar = bars[label] = tqdm(total=total, desc=label, unit="step", file=sys.stderr, leave=True)
        bar.update(done - bar.n)

    try:
        if args.d_max is not None and Path(args.target).suffix == ".json":  # refused, not silently ignored
            raise ValueError(f"argument --d-max: {args.target} is a plan, flown at its own d_max_m; --d-max "
                             "plans a scenario at each range")
        _out_dir(args.out)
        ev = evaluate(args.target, args.runs, args.seed, d_max=args.d_max or D_MAX_M, methods=args.methods,
                      delta=args.delta, epsilon=args.epsilon, progress=progress, d_max_given_as="--d-max",
                      curve_runs=min(100, args.runs) if args.curve_runs is None else args.curve_runs)
    except (ScenarioError, PlanError, ValueError) as exc:
        print(f"auvgw evaluate: {exc}", file=sys.stderr)
        return 2
    finally:
        for bar in bars.values():
            bar.close()
    paths = write_report(ev, args.out)
    print(f"{'method':<16}{'d_max':>7}{'beacons':>9}{'covered':>9}{'mean':>7}{'max':>6}{'P(C)':>7}"
          f"{'RMSE m':>9}{'end p50':>9}{'end p95':>9}{'calib':>7}")
    for r in ev.rows:
        cal = "-" if r["calibration_success"] is None else f"{r['calibration_success']:.2f}"
        print(f"{r['method']:<16}{r['d_max_m']:>7g}{r['beacons']:>9}{r['covered_once_fraction']:>9.3f}"
              f"{r['mean_coverage']:>7.2f}{r['max_coverage']:>6.1f}{r['p_coverage']:>7.2f}{r['rmse_m']:>9.1f}"
              f"{r['endpoint_error_p50_m']:>9.1f}{r['endpoint_error_p95_m']:>9.1f}{cal:>7}")
    print(f"wrote {paths['json']}, {paths['markdown']} and {len(paths) - 3} figures")
    return 0


def _cmd_sweep(args: argparse.Namespace) -> int:
    from gateway.evaluation.sweep import sweep_command

    return sweep_command(args.spec, args.out, args.scheduler, args.workers, show_progress=not args.no_progress)


def _cmd_gateway(args: argparse.Namespace) -> int:
    from gateway.config import load_config
    from gateway.planning.plan import Plan
    from gateway.service import run_gateway
    from links.process import clock_config
    from protocols.settings import SettingsError

    logging.basicConfig(level=args.log_level, stream=sys.stderr,
                        format="%(asctime)s gateway %(levelname)s %(name)s: %(message)s")
    try:
        config = load_config(args.config)
        plan = Plan.read(config.plan)
        clock = clock_config(args, "gateway")
    except (SettingsError, ValueError) as exc:
        print(f"auvgw gateway: {exc}", file=sys.stderr)
        return 2
    if args.foxglove is not None:
        config = replace(config, live_view=replace(config.live_view, enabled=True, port=args.foxglove))
    if args.no_record:
        config = replace(config, recording=replace(config.recording, enabled=False))
    return run_gateway(config, plan, clock)


def _cmd_replay(args: argparse.Namespace) -> int:
    from gateway.recording.replay import run_replay
    from protocols.settings import SettingsError

    logging.basicConfig(level=logging.WARNING, stream=sys.stderr, format="auvgw replay: %(message)s")
    try:
        _out_dir(args.out)
        report = run_replay(args.recording, args.out, args.set, show_progress=not args.no_progress)
    except (SettingsError, ValueError) as exc:
        print(f"auvgw replay: {exc}", file=sys.stderr)
        return 2
    ended = report["ended"]
    diff = report["max_position_difference_m"]
    print(f"replayed {sum(report['inputs'].values())} inputs from {len(report['files'])} file(s): "
          f"{report['replayed_estimates']} estimates, {report['compared_estimates']} compared with the recording, "
          f"max position difference {'n/a' if diff is None else f'{diff:.3g} m'}")
    if ended["complete"]:
        print("recording complete")
    else:
        last = ended["last_log_time_s"]
        print(f"recording cut: {ended['file']} ends at byte {ended['at_byte']}, after {ended['messages']} messages"
              + ("" if last is None else f", the last at mission time {last:.3f} s"))
    print(f"{args.out / 'replay.json'}, {args.out / 'estimates.csv'}, {args.out / 'replay.png'}")
    return 0


def _cmd_demo(args: argparse.Namespace) -> int:
    from gateway.demo import DemoOptions, format_summary, run_demo
    from gateway.planning.bounds import PlanningError
    from gateway.planning.scenario import load_scenario

    try:  # here, not in the namespace the demo re-executes itself in: a bad flag costs nothing
        load_scenario(DemoOptions.scenario, _overrides(args))
        _out_dir(args.out)
    except ValueError as exc:
        print(f"auvgw demo: {exc}", file=sys.stderr)
        return 2
    foxglove = None if args.no_foxglove else args.foxglove
    if args.can == "udp_multicast" and not netns.is_isolated():
        if foxglove is not None:  # the view is served inside the namespace: relay it out to the host
            return _demo_behind_relay(foxglove)
        netns.reexec_isolated()
    logging.basicConfig(level=logging.WARNING, stream=sys.stderr,
                        format="%(asctime)s demo %(levelname)s %(message)s")
    relayed = os.environ.get(LIVE_VIEW_SOCKET_ENV)
    if relayed and foxglove is not None:
        foxglove = 0  # inside the namespace any port will do: the host's side has the one asked for
    opts = DemoOptions(out=args.out, scale=args.scale, seed=args.seed, beacons=not args.no_beacons,
                       d_max=args.d_max, progress=not args.no_progress, lockstep=not args.realtime,
                       secure=not args.insecure, devices=args.devices,
                       foxglove=foxglove, live_view_socket=Path(relayed) if relayed else None)
    # SIGTERM as Ctrl-C: the demo stops its processes on the way out, instead of leaving them running
    signal.signal(signal.SIGTERM, signal.default_int_handler)
    try:
        report = asyncio.run(run_demo(opts))
    except PlanningError as exc:  # the planner's bounds (the flags were checked above)
        print(f"auvgw demo: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("auvgw demo: interrupted; its processes are stopped", file=sys.stderr)
        return 130
    print(f"\nauvgw demo ({'with' if opts.beacons else 'without'} beacons): {args.out / 'report.json'}, "
          f"{args.out / 'map.png'}")
    print(format_summary(report))
    return 0 if report["mission_completed"] else 1


LIVE_VIEW_SOCKET_ENV = "AUVGW_LIVE_VIEW_SOCKET"


def _demo_behind_relay(port: int) -> int:
    """The demo in its namespace as a child, its live view relayed to the host's 127.0.0.1:``port``.

    The demo must run in a loopback-only namespace (its multicast CAN bus), where a Foxglove
    app on the host cannot reach it: this process stays outside and relays the view through a
    Unix socket file (``links.relay``; a short path of its own, as socket paths are limited to
    108 bytes). Ctrl-C reaches the demo itself (one process group), which stops and reports;
    this process waits for it, and passes a SIGTERM on.
    """
    import contextlib
    import tempfile

    from links.process import die_with_parent
    from links.relay import serve_tcp_to_unix

    async def main(socket_path: Path) -> int:
        loop = asyncio.get_running_loop()
        argv = [sys.executable, "-m", "gateway.cli", *sys.argv[1:]]
        env = {**os.environ, netns.ENV_MARK: "1", LIVE_VIEW_SOCKET_ENV: str(socket_path)}
        async with contextlib.AsyncExitStack() as stack:
            try:
                bound = await stack.enter_async_context(serve_tcp_to_unix("127.0.0.1", port, socket_path))
            except OSError as exc:
                print(f"auvgw demo: no live view: cannot serve it on 127.0.0.1:{port} ({exc.strerror or exc})",
                      file=sys.stderr)
                del env[LIVE_VIEW_SOCKET_ENV]
                argv.append("--no-foxglove")
            else:
                print(f"live view: ws://127.0.0.1:{bound} (Foxglove: Open connection, Foxglove WebSocket)",
                      flush=True)
            proc = await asyncio.create_subprocess_exec(*netns.isolated_command(argv), env=env,
                                                        preexec_fn=die_with_parent)
            loop.add_signal_handler(signal.SIGINT, lambda: None)  # the demo has it too: let it finish
            loop.add_signal_handler(signal.SIGTERM, lambda: proc.send_signal(signal.SIGTERM))
            return await proc.wait()

    with tempfile.TemporaryDirectory(prefix="auvgw-") as tmp:
        return asyncio.run(main(Path(tmp) / "live_view.sock"))


def _cmd_netns(args: argparse.Namespace) -> int:
    """Run a command inside a fresh loopback-only network namespace."""
    command = [c for c in args.command if c != "--"]
    if not command:
        print("auvgw netns: give a command, e.g. auvgw netns -- python -m pytest", file=sys.stderr)
        return 2
    if netns.is_isolated():
        return subprocess.call(command)
    return subprocess.call(netns.isolated_command(command), env={**os.environ, netns.ENV_MARK: "1"})


class _Parser(argparse.ArgumentParser):
    """argparse, with a bad flag reported as one line (and exit 2) like a bad file, not usage and error."""

    def error(self, message: str) -> NoReturn:
        self.exit(2, f"{self.prog}: {message} (see {self.prog} --help)\n")


def build_parser() -> argparse.ArgumentParser:
    from drivers import dvl_a50, usbl_evologics
    from gateway.evaluation.bounds import MAX_RUNS
    from gateway.planning.bounds import MAX_DECOYS, SEED_MAX
    from links.process import MAX_SCALE

    seed = flag_integer(0, SEED_MAX)
    parser = _Parser(prog="auvgw", description="Covert AUV navigation gateway")
    sub = parser.add_subparsers(dest="command", required=True)

    # --d-max, --eta, --overlap, --margin and --max-error stand for scenario fields (SCENARIO_FLAGS):
    # parsed as plain numbers here, checked by the scenario reader with the rest of the scenario
    p = sub.add_parser("plan", help="plan a scenario (name of a shipped one, or a TOML file)")
    p.add_argument("scenario")
    p.add_argument("--out", type=Path, default=Path("plan_out"))
    p.add_argument("--seed", type=seed, default=0)
    p.add_argument("--d-max", type=float, default=None,
                   help="USBL effective range (m), overrides usbl.d_max_m")
    p.add_argument("--no-beacons", action="store_true", help="plan without calibration beacons")
    p.add_argument("--direction-deg", type=flag_number(-360.0, 360.0), default=None,
                   help="sweep direction (deg from north); default: the one with the fewest lanes")
    p.add_argument("--eta", type=float, default=None,
                   help="Algorithm 1 safety factor, V_max = eta * d_max (overrides usbl.eta)")
    p.add_argument("--overlap", type=float, default=None,
                   help="share of the swath adjacent lanes overlap (overrides sonar.lane_overlap)")
    p.add_argument("--margin", type=float, default=None,
                   help="obstacle safety margin (m) (overrides planner.obstacle_margin_m)")
    p.add_argument("--max-error", type=float, default=None,
                   help="calibrate before the predicted error passes this (m), even within the USBL's reach "
                        "(overrides planner.max_error_m)")
    p.add_argument("--prediction", default=None,
                   help="error model of Algorithm 1: filter (default: covariance with compass + eq. 4 bias) or "
                        "eq4 (the paper's eq. 4 alone, threshold eta * d_max only) (overrides planner.prediction)")
    p.add_argument("--coverage-target", type=float, default=None,
                   help="fewest beacons whose predicted coverage reaches this share of what the plan flown "
                        "exactly covers (default 0.98; 0: Algorithm 1 alone) (overrides planner.coverage_target)")
    p.add_argument("--on-track", action="store_true",
                   help="leave the drop points on the track (the naive, unconcealed plan)")
    p.add_argument("--decoys", type=flag_integer(0, MAX_DECOYS), default=None,
                   help="decoy stops on the USV route (default: about half the beacons)")
    p.add_argument("--progress", action="store_true",
                   help="print each stage and each trial of the beacon search on stderr (the default when "
                        "stderr is a terminal; a failed plan then says more than its one line)")
    p.set_defaults(func=_cmd_plan)

    e = sub.add_parser("evaluate", help="Monte Carlo of a plan (plan.json) or of a scenario planned per d_max")
    e.add_argument("target", help="plan.json, or a scenario (shipped name or TOML file)")
    e.add_argument("--out", type=Path, default=Path("evaluation_out"))
    e.add_argument("--runs", type=flag_integer(1, MAX_RUNS), default=500)
    e.add_argument("--seed", type=seed, default=0)
    e.add_argument("--d-max", type=float, nargs="+", default=None,
                   help="USBL ranges (m) to plan a scenario for (default: 300 500 1000 2000); not with a plan "
                        "file, which is flown at its own")
    e.add_argument("--methods", nargs="+", default=["ukf_only", "random_beacons", "proposed"],
                   choices=["ukf_only", "random_beacons", "proposed"])
    e.add_argument("--delta", type=flag_number(0.0, 1.0), default=0.1,
                   help="eq. 10: a run succeeds when it covers at least 1 - delta of the target")
    e.add_argument("--epsilon", type=flag_number(0.0, 1.0), default=0.05,
                   help="eq. 10: the plan meets it when P(C >= 1 - delta) >= 1 - epsilon")
    e.add_argument("--curve-runs", type=flag_integer(0, MAX_RUNS), default=None,
                   help="runs per point of the beacons-against-coverage curves (report.json beacon_curves, "
                        "figure 12); default: 100 or --runs if fewer; 0: none")
    e.set_defaults(func=_cmd_evaluate)

    w = sub.add_parser("sweep", help="plan and evaluate every cell of a parameter grid (SPEC.toml) on Dask")
    w.add_argument("spec", type=Path, help="sweep specification (see gateway/evaluation/sweep_spec.py)")
    w.add_argument("--out", type=Path, default=Path("sweep_out"))
    w.add_argument("--scheduler", default=None,
                   help="Dask scheduler address (tcp://HOST:8786); default: a LocalCluster on this machine")
    w.add_argument("--workers", type=flag_integer(1, 256), default=2,
                   help="worker processes of the LocalCluster (ignored with --scheduler)")
    w.add_argument("--no-progress", action="store_true")
    w.set_defaults(func=_cmd_sweep)

    g = sub.add_parser("gateway", help="run the gateway service")
    g.add_argument("--config", type=Path, required=True)
    add_clock_arguments(g, t0_required=False)
    g.add_argument("--log-level", default="INFO", type=str.upper, choices=LOG_LEVELS)
    g.add_argument("--foxglove", type=flag_integer(0, 65535), default=None, metavar="PORT",
                   help="serve the live view to Foxglove on this port (0: any free one), whatever [live_view] says")
    g.add_argument("--no-record", action="store_true", help="no flight recording, whatever [recording] says")
    g.set_defaults(func=_cmd_gateway)

    rp = sub.add_parser("replay", help="a flight recording's inputs through the gateway's fusion, offline")
    rp.add_argument("recording", type=Path, nargs="+",
                    help="the recording: its .mcap parts in order, or the folder holding them (its newest flight)")
    rp.add_argument("--out", type=Path, default=Path("replay_out"))
    rp.add_argument("--set", action="append", default=[], metavar="filter.FIELD=VALUE",
                    help="run the filter with this parameter changed (repeatable; filter.usbl.FIELD for the "
                         "USBL's), e.g. --set filter.sigma_compass=0.03")
    rp.add_argument("--no-progress", action="store_true")
    rp.set_defaults(func=_cmd_replay)

    d = sub.add_parser("demo", help="plan the quick scenario and run it on the simulators")
    d.add_argument("--out", type=Path, default=Path("demo_out"))
    d.add_argument("--scale", type=flag_number(0.0, MAX_SCALE, lo_open=True), default=40.0,
                   help="faster-than-real-time factor with --realtime (lockstep runs as fast as it can)")
    d.add_argument("--insecure", action="store_true",
                   help="no MAVLink signing, Zenoh without TLS and users (to attach a plain ground station)")
    d.add_argument("--realtime", action="store_true",
                   help="free-running on the wall clock at --scale, as hardware in the loop needs; by default "
                        "the processes run in lockstep, so the figures do not depend on the machine's load")
    d.add_argument("--seed", type=seed, default=3)
    d.add_argument("--d-max", type=float, default=None, help="USBL effective range (m), overrides usbl.d_max_m")
    d.add_argument("--no-beacons", action="store_true", help="run the same mission without beacons")
    d.add_argument("--no-progress", action="store_true")
    d.add_argument("--devices", default="simulated", choices=("simulated", "real-protocols"),
                   help="real-protocols: the simulated DVL speaks the Water Linked A50's TCP protocol and the "
                        "real driver (auvgw driver dvl-a50) puts it on CAN")
    d.add_argument("--foxglove", type=flag_integer(0, 65535), default=8765, metavar="PORT",
                   help="serve the live view to Foxglove on this port (0: any free one; default %(default)s)")
    d.add_argument("--no-foxglove", action="store_true", help="no live view")
    # the one bus the launcher writes; another name would only skip the namespace, then be refused
    d.add_argument("--can", default="udp_multicast", choices=("udp_multicast",), help=argparse.SUPPRESS)
    d.set_defaults(func=_cmd_demo)

    r = sub.add_parser("driver", help="run a real device's driver (drivers/): its protocol to CAN or Zenoh")
    devices = r.add_subparsers(dest="device", required=True)
    a50 = devices.add_parser("dvl-a50", help="Water Linked DVL A50 (JSON over TCP) to DVL_VELOCITY/DVL_STATUS")
    dvl_a50.add_arguments(a50)
    a50.set_defaults(func=dvl_a50.main)
    usbl = devices.add_parser("usbl-evologics",
                              help="EvoLogics S2C USBL modem, passive (AT notifications over TCP) to auvgw.usbl_ping/1")
    usbl_evologics.add_arguments(usbl)
    usbl.set_defaults(func=usbl_evologics.main)

    n = sub.add_parser("netns", help="run a command in a loopback-only network namespace")
    n.add_argument("command", nargs=argparse.REMAINDER)
    n.set_defaults(func=_cmd_netns)
    return parser


def main(argv: list[str] | None = None) -> int:
    try:
        args = build_parser().parse_args(argv)
    except SystemExit as exc:  # --help (0), or a bad flag (2, its line already printed)
        return exc.code if isinstance(exc.code, int) else 2
    return int(args.func(args))


if __name__ == "__main__":
    sys.exit(main())
