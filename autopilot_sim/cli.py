"""Command line: ``autopilot-sim --count N [--speedup X | --lockstep] ...``.

Runs N vehicles until SIGINT/SIGTERM, then shuts down cleanly (tlogs
flushed and closed). ``autopilot-sim bench ...`` runs the benchmark
(see :mod:`autopilot_sim.bench`).
"""

from __future__ import annotations

import argparse
import signal
import sys

from .link_faults import LinkFaults
from .params import SimConfig, VehicleConfig, check_stream_rates
from .profiles import PROFILE_NAMES

__all__ = ["main", "build_parser", "config_from_args", "parse_home", "parse_stream_rate", "read_signing_key"]


def parse_home(text: str) -> tuple[float, float, float]:
    parts = text.split(",")
    if len(parts) != 3:
        raise argparse.ArgumentTypeError(f"--home must be LAT,LON,ALT (three numbers), got {text!r}")
    try:
        lat, lon, alt = (float(p) for p in parts)
    except ValueError:
        raise argparse.ArgumentTypeError(f"--home must be LAT,LON,ALT (three numbers), got {text!r}") from None
    return lat, lon, alt


def read_signing_key(path: str) -> bytes:
    """Read a 32-byte key: a file of exactly 32 raw bytes, or 64 hex characters (whitespace ignored)."""
    try:
        with open(path, "rb") as f:
            data = f.read()
    except OSError as e:
        raise ValueError(f"--signing-key-file: cannot read {path!r}: {e.strerror}") from None
    text = data.strip()
    if len(text) == 64:
        try:
            return bytes.fromhex(text.decode("ascii"))
        except (UnicodeDecodeError, ValueError):
            pass
    if len(data) == 32:
        return data
    raise ValueError(
        f"--signing-key-file: {path!r} must hold 32 raw bytes or 64 hex characters (got {len(data)} bytes)"
    )


def parse_stream_rate(text: str) -> tuple[str, float]:
    """``NAME=HZ`` (e.g. ``LOCAL_POSITION_NED=10``; ``ATTITUDE=0`` turns the stream off)."""
    name, sep, hz = text.partition("=")
    if not sep:
        raise argparse.ArgumentTypeError(f"--stream-rate must be NAME=HZ, got {text!r}")
    try:
        value = float(hz)
    except ValueError:
        raise argparse.ArgumentTypeError(f"--stream-rate {name}: HZ must be a number, got {hz!r}") from None
    try:
        check_stream_rates([(name.strip(), value)], "--stream-rate")
    except ValueError as e:
        raise argparse.ArgumentTypeError(str(e)) from None
    return name.strip(), value


def _positive_int(text: str) -> int:
    try:
        v = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected an integer, got {text!r}") from None
    if v < 1:
        raise argparse.ArgumentTypeError(f"must be >= 1, got {v}")
    return v


def _positive_float(text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
    if not (v > 0 and v < float("inf")):
        raise argparse.ArgumentTypeError(f"must be a positive finite number, got {text!r}")
    return v


def _fraction(text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a fraction in [0, 1], got {text!r}") from None
    if not 0.0 <= v <= 1.0:
        raise argparse.ArgumentTypeError(f"must be a fraction in [0, 1], got {text!r}")
    return v


def _milliseconds(text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected milliseconds, got {text!r}") from None
    if not 0.0 <= v <= 60_000.0:
        raise argparse.ArgumentTypeError(f"must be in [0, 60000] ms, got {text!r}")
    return v


def _add_link_options(p: argparse.ArgumentParser) -> None:
    g = p.add_argument_group("link faults", "applied to every vehicle's MAVLink datagrams, on sim time")
    g.add_argument("--link-loss", type=_fraction, default=0.0, metavar="P", help="drop this fraction each way")
    g.add_argument("--link-loss-up", type=_fraction, default=None, metavar="P", help="client -> vehicle loss")
    g.add_argument("--link-loss-down", type=_fraction, default=None, metavar="P", help="vehicle -> client loss")
    g.add_argument("--link-latency-ms", type=_milliseconds, default=0.0, metavar="MS", help="one-way delay")
    g.add_argument("--link-jitter-ms", type=_milliseconds, default=0.0, metavar="MS", help="delay +- MS (uniform)")
    g.add_argument("--link-duplicate", type=_fraction, default=0.0, metavar="P", help="deliver this fraction twice")
    g.add_argument("--link-reorder", type=_fraction, default=0.0, metavar="P", help="hold this fraction back")
    g.add_argument(
        "--link-seed",
        type=int,
        default=0,
        metavar="S",
        help="seed of the fault draws (default 0; same seed, same faults)",
    )


def link_from_args(args: argparse.Namespace) -> LinkFaults | None:
    """The link faults the options ask for, or None for a perfect link."""
    both = args.link_loss
    link = LinkFaults(
        loss_up=both if args.link_loss_up is None else args.link_loss_up,
        loss_down=both if args.link_loss_down is None else args.link_loss_down,
        latency_ms=args.link_latency_ms,
        jitter_ms=args.link_jitter_ms,
        duplicate=args.link_duplicate,
        reorder=args.link_reorder,
        seed=args.link_seed,
    )
    return link if link.active else None


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="autopilot-sim",
        usage=("autopilot-sim [-h] --count N [options]\n       autopilot-sim bench [--counts ...] [--json]"),
        description="Simulate N MAVLink autopilots (PX4 SITL ports: vehicle i listens "
        "on 14580+i and sends to 14540+i).",
        epilog="autopilot-sim bench: how many vehicles run in real time, and the lockstep "
        "speed-up (autopilot-sim bench --help for its options).",
    )
    p.add_argument("--count", type=_positive_int, required=True, help="number of vehicles (sysid 1..N)")
    clock = p.add_mutually_exclusive_group()
    clock.add_argument("--speedup", type=_positive_float, default=None, help="sim clock speed-up (default 1)")
    clock.add_argument("--lockstep", action="store_true", help="advance a control period per setpoint round")
    p.add_argument(
        "--flavour",
        choices=("px4", "ardupilot"),
        default="px4",
        help="autopilot the vehicles act as: PX4 or ArduCopter (default px4)",
    )
    p.add_argument(
        "--profile",
        choices=PROFILE_NAMES,
        default="ideal",
        help="how the vehicles fly a setpoint: ideal (first-order point mass, true-state telemetry) or "
        "px4 (PX4's offboard velocity PID with acceleration feedforward, EKF2-like estimate) or "
        "ardupilot (ArduCopter's jerk-limited shaper before its velocity PID, same estimate) (default ideal)",
    )
    p.add_argument(
        "--home",
        type=parse_home,
        default=None,
        metavar="LAT,LON,ALT",
        help="home position (deg, deg, m AMSL); default PX4 SITL Zurich",
    )
    p.add_argument(
        "--signing-key-file", default=None, metavar="F", help="MAVLink 2 signing key: 32 raw bytes or 64 hex characters"
    )
    p.add_argument("--tlog-dir", default=None, metavar="D", help="write D/vehicle-<i>.tlog")
    p.add_argument(
        "--listen-base-port",
        type=int,
        default=14580,
        help="vehicle i listens on this port + i (default 14580, PX4 SITL's)",
    )
    p.add_argument(
        "--remote-base-port",
        type=int,
        default=14540,
        help="vehicle i sends to this port + i (default 14540, PX4 SITL's)",
    )
    p.add_argument("--bind-host", default="127.0.0.1", help="address the vehicles listen on (default 127.0.0.1)")
    p.add_argument(
        "--remote-host",
        default="127.0.0.1",
        help="address the vehicles send to (default 127.0.0.1). With more than 40 vehicles the "
        "ports 14580+i collide with the client ports 14540+(i+40) on one address: give "
        "127.0.0.2 and let client i listen on udpin://127.0.0.2:(14540+i)",
    )
    p.add_argument(
        "--stream-rate",
        type=parse_stream_rate,
        action="append",
        default=[],
        metavar="NAME=HZ",
        help="boot rate of a telemetry stream, e.g. LOCAL_POSITION_NED=10 (0: off; repeatable); "
        "the others keep PX4's onboard-link rates, and a client's SET_MESSAGE_INTERVAL "
        "still changes any of them at run time",
    )
    p.add_argument("--duration", type=_positive_float, default=None, help="stop after this many sim seconds")
    _add_link_options(p)
    return p


def config_from_args(args: argparse.Namespace) -> SimConfig:
    vkw = {
        "flavour": args.flavour,
        "vehicle_profile": args.profile,
        "stream_rates_hz": check_stream_rates(args.stream_rate, "--stream-rate"),
    }
    if args.home is not None:
        vkw.update(home_lat_deg=args.home[0], home_lon_deg=args.home[1], home_alt_m=args.home[2])
    key = read_signing_key(args.signing_key_file) if args.signing_key_file else None
    return SimConfig(
        count=args.count,
        vehicle=VehicleConfig(**vkw),
        speedup=args.speedup if args.speedup is not None else 1.0,
        lockstep=args.lockstep,
        tlog_dir=args.tlog_dir,
        signing_key=key,
        listen_base_port=args.listen_base_port,
        remote_base_port=args.remote_base_port,
        bind_host=args.bind_host,
        remote_host=args.remote_host,
        link=link_from_args(args),
    )


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if argv and argv[0] == "bench":
        from .bench import main as bench_main

        return bench_main(argv[1:])
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        cfg = config_from_args(args)
    except ValueError as e:
        parser.error(str(e))
    from .server import AutopilotSim

    sim = AutopilotSim(cfg)
    try:
        sim.open()
    except OSError as e:
        print(
            f"autopilot-sim: {e.strerror or e} (another autopilot-sim or PX4 SITL on these ports?); "
            f"--listen-base-port P moves the vehicles' ports to P..P+{cfg.count - 1}",
            file=sys.stderr,
        )
        return 2

    def _on_signal(signum, _frame):
        sim.request_stop()

    signal.signal(signal.SIGINT, _on_signal)
    signal.signal(signal.SIGTERM, _on_signal)
    if args.duration is not None:

        def _stop_at(t, _vehicles, limit=args.duration):
            if t >= limit:
                sim.request_stop()

        sim.add_period_listener(_stop_at)
    mode = "lockstep" if cfg.lockstep else f"speed-up {cfg.speedup:g}"
    print(
        f"autopilot-sim: {cfg.count} {cfg.vehicle.flavour} vehicle(s), {mode}, listening on "
        f"{cfg.bind_host}:{cfg.listen_base_port}..{cfg.listen_base_port + cfg.count - 1}, sending to "
        f"{cfg.remote_host}:{cfg.remote_base_port}..{cfg.remote_base_port + cfg.count - 1}",
        file=sys.stderr,
    )
    try:
        sim.run()
    finally:
        sim.stop()
    print(f"autopilot-sim: stopped at sim time {sim.sim_time_s:.1f} s; {sim.stats.as_dict()}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
