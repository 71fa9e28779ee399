"""More vehicles than PX4's port gap: vehicle i listens on L + i and sends to R + i; with L - R = 40
(PX4's 14580 / 14540) vehicle i + 40 sends to the port vehicle i listens on. Scaled down here (L - R = 4,
8 vehicles, the test's own port block): the same address is refused with a message that says what to do,
and a second loopback address for the clients works with a real pymavlink client."""

import socket
import subprocess
import sys
import time

import pytest
from pymavlink import mavutil

from autopilot_sim import AutopilotSim, SimConfig

GAP = 4
COUNT = 8


def test_overlapping_ports_on_one_address_are_refused(port_base):
    _listen, remote = port_base
    with pytest.raises(ValueError) as ei:
        SimConfig(count=COUNT, listen_base_port=remote + GAP, remote_base_port=remote)
    msg = str(ei.value)
    assert f"vehicle {GAP} would send to port {remote + GAP}, where vehicle 0 listens" in msg
    assert "--remote-host 127.0.0.2" in msg
    # PX4's own ports: 40 vehicles fit, 41 do not
    SimConfig(count=40)
    with pytest.raises(ValueError, match="vehicle 40 would send to port 14580"):
        SimConfig(count=41)
    SimConfig(count=254, remote_host="127.0.0.2")
    SimConfig(count=41, bind_host="127.0.0.1", remote_host="10.0.0.7")


def test_cli_names_the_collision_without_a_traceback():
    r = subprocess.run(
        [sys.executable, "-m", "autopilot_sim.cli", "--count", "254", "--duration", "0.1"],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert r.returncode == 2
    assert "--remote-host 127.0.0.2" in r.stderr and "Traceback" not in r.stderr


def test_cli_names_a_taken_port_without_a_traceback(port_base):
    listen, remote = port_base
    blocker = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    blocker.bind(("127.0.0.1", listen + 1))
    try:
        r = subprocess.run(
            [
                sys.executable,
                "-m",
                "autopilot_sim.cli",
                "--count",
                "3",
                "--listen-base-port",
                str(listen),
                "--remote-base-port",
                str(remote),
                "--duration",
                "0.1",
            ],
            capture_output=True,
            text=True,
            timeout=60,
        )
    finally:
        blocker.close()
    assert r.returncode == 2
    assert f"127.0.0.1:{listen + 1}" in r.stderr and "--listen-base-port" in r.stderr
    assert "Traceback" not in r.stderr


def test_second_loopback_address_separates_clients_from_vehicles(port_base):
    _listen, remote = port_base
    cfg = SimConfig(count=COUNT, listen_base_port=remote + GAP, remote_base_port=remote, remote_host="127.0.0.2")
    last = COUNT - 1  # its client port remote + 7 is vehicle 3's listen port (on 127.0.0.1)
    with AutopilotSim(cfg) as sim:
        m = mavutil.mavlink_connection(f"udpin:127.0.0.2:{remote + last}", source_system=245, source_component=190)
        try:
            hb = m.recv_match(type="HEARTBEAT", blocking=True, timeout=5)
            assert hb is not None and hb.get_srcSystem() == last + 1
            m.target_system, m.target_component = last + 1, 1
            ack = None
            deadline = time.monotonic() + 5
            while ack is None and time.monotonic() < deadline:
                m.mav.command_long_send(
                    last + 1,
                    1,
                    mavutil.mavlink.MAV_CMD_REQUEST_MESSAGE,
                    0,
                    mavutil.mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION,
                    0,
                    0,
                    0,
                    0,
                    0,
                    0,
                )
                ack = m.recv_match(type="COMMAND_ACK", blocking=True, timeout=1)
            assert ack is not None and ack.get_srcSystem() == last + 1
            assert ack.result == mavutil.mavlink.MAV_RESULT_ACCEPTED
        finally:
            m.close()
        # the vehicle listening on the same port number (127.0.0.1) never saw that telemetry or that command
        shadow = COUNT - 1 - GAP
        assert sim.counters(shadow)["rx_datagrams"] == 0
        assert sim.counters(last)["commands"] >= 1
