"""Bad configuration and command-line arguments give clear errors."""

import subprocess
import sys

import pytest

from autopilot_sim import SimConfig, VehicleConfig
from autopilot_sim.cli import build_parser, config_from_args, main, read_signing_key


@pytest.mark.parametrize(
    "kwargs, field",
    [
        ({"flavour": "inav"}, "flavour"),
        ({"v_max_m_s": -1.0}, "v_max_m_s"),
        ({"tau_v_s": float("nan")}, "tau_v_s"),
        ({"mis_takeoff_alt_m": 1000.0}, "mis_takeoff_alt_m"),
        ({"com_obl_rc_act": 9}, "com_obl_rc_act"),
        ({"geofence_north_m": (10.0, 60.0)}, "geofence_north_m"),
        ({"home_lat_deg": 91.0}, "home_lat_deg"),
    ],
)
def test_vehicle_config_errors_name_the_field(kwargs, field):
    with pytest.raises(ValueError, match=field):
        VehicleConfig(**kwargs)


@pytest.mark.parametrize(
    "kwargs, field",
    [
        ({"count": 0}, "count"),
        ({"speedup": 0.0}, "speedup"),
        ({"control_period_s": 0.015}, "control_period_s"),
        ({"signing_key": b"short"}, "signing_key"),
        ({"listen_base_port": 65535, "count": 2}, "listen_base_port"),
    ],
)
def test_sim_config_errors_name_the_field(kwargs, field):
    with pytest.raises(ValueError, match=field):
        SimConfig(**kwargs)


def test_defaults_match_spec():
    v = VehicleConfig()
    p = v.initial_params(1)
    assert p["MIS_TAKEOFF_ALT"] == 2.5 and p["COM_OF_LOSS_T"] == 1.0 and p["COM_FAIL_ACT_T"] == 5.0
    assert p["COM_DISARM_LAND"] == 2.0 and p["COM_DISARM_PRFLT"] == 10.0 and v.v_max_m_s == 10.0
    s = SimConfig(count=3)
    assert s.listen_base_port == 14580 and s.remote_base_port == 14540 and s.ticks_per_period == 10


@pytest.mark.parametrize(
    "argv, text",
    [
        (["--count", "0"], "--count"),
        ([], "--count"),
        (["--count", "2", "--speedup", "2", "--lockstep"], "not allowed"),
        (["--count", "2", "--flavour", "inav"], "--flavour"),
        (["--count", "2", "--home", "1,2"], "LAT,LON,ALT"),
        (["--count", "2", "--home", "95,2,3"], "home_lat_deg"),
        (["--count", "2", "--speedup", "-3"], "--speedup"),
    ],
)
def test_cli_bad_arguments(argv, text, capsys):
    with pytest.raises(SystemExit) as e:
        main(argv)
    assert e.value.code == 2
    assert text in capsys.readouterr().err


def test_signing_key_file_formats(tmp_path):
    raw = tmp_path / "raw.key"
    raw.write_bytes(bytes(range(32)))
    hx = tmp_path / "hex.key"
    hx.write_text(bytes(range(32)).hex() + "\n")
    bad = tmp_path / "bad.key"
    bad.write_text("abc")
    assert read_signing_key(str(raw)) == bytes(range(32)) == read_signing_key(str(hx))
    with pytest.raises(ValueError, match="32 raw bytes or 64 hex"):
        read_signing_key(str(bad))
    with pytest.raises(ValueError, match="cannot read"):
        read_signing_key(str(tmp_path / "missing"))
    args = build_parser().parse_args(["--count", "2", "--signing-key-file", str(hx), "--flavour", "ardupilot"])
    cfg = config_from_args(args)
    assert cfg.signing_key == bytes(range(32)) and cfg.vehicle.flavour == "ardupilot" and cfg.count == 2


def test_cli_runs_and_stops_cleanly(tmp_path, port_base):
    listen, remote = port_base
    r = subprocess.run(
        [
            sys.executable,
            "-m",
            "autopilot_sim.cli",
            "--count",
            "2",
            "--duration",
            "0.5",
            "--listen-base-port",
            str(listen),
            "--remote-base-port",
            str(remote),
            "--tlog-dir",
            str(tmp_path),
        ],
        capture_output=True,
        text=True,
        timeout=30,
    )
    assert r.returncode == 0, r.stderr
    assert "stopped at sim time" in r.stderr
    for i in range(2):
        assert (tmp_path / f"vehicle-{i}.tlog").stat().st_size > 1000
