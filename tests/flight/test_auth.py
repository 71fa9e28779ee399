"""Authentication of everything an agent or the radio receives: forged control messages,
relayed (SNR-bypassing) mesh datagrams, spoofed radio input, uncounted garbage, and missing keys."""

import json
import os
import subprocess
import sys

import numpy as np
import pytest

from uavlink.flight.agent.agent import Agent, AgentConfig
from uavlink.flight.agent.decision import Actor
from uavlink.flight.host.radio import RadioCore
from uavlink.flight.launch.runner import Runner
from uavlink.flight.mission.model import MISSIONS_DIR, MeshSettings, load_mission
from uavlink.flight.protocol.control import (
    ControlAuthError,
    ControlDecodeError,
    ControlReceiver,
    ControlReplayError,
    ControlSender,
    seal,
)
from uavlink.flight.protocol.keys import AgentKeys, LinkKeys, agent_payload, load_agent_keys, read_key_fd
from uavlink.flight.protocol.mesh import MeshAuthError, MeshReceiver, encode_message, mission_id_of
from uavlink.flight.protocol.plan import AgentsPlan, HostPlan, RunPlan
from uavlink.world.channel import link_snr_db
from uavlink.world.params import WorldParams

MASTER = bytes(range(7, 39))
MID = mission_id_of("t", 0)
H = np.arange(64, dtype=np.float32) / 7.0
POS = np.asarray([[0.0, 0.0, -20.0], [10.0, 0.0, -20.0], [0.0, 60.0, -20.0]])  # 0-1 close, 2 far


def _radio(keys):
    p = WorldParams(num_uavs=3, num_nodes=2, comm="rc")
    r = RadioCore(p, 1234, MeshSettings(), 2, lockstep=True, keys=keys, mission_id=MID)
    r.set_step_positions(7, POS)
    return p, r


# ---------------------------------------------------------------------- the SNR bypass
def test_relayed_snr_dropped_message_is_rejected_by_its_receiver():
    """A genuine agent-to-radio datagram that the radio dropped by SNR, relayed straight to the receiver,
    must not be used there; the radio's own delivery is accepted (and only by its addressee)."""
    lk = LinkKeys.derive(MASTER, MID, 3)
    p, r = _radio(lk)
    snr = link_snr_db(POS[None], np.asarray([1234]), np.asarray([7]), p.channel)[0]
    assert snr[0, 2] < p.channel.tau_db <= snr[0, 1]  # the stimulus: 0 -> 2 is SNR-dropped
    uplink = {s: encode_message(lk.up[s], MID, s, 7, 0, H) for s in range(3)}
    out = []
    for s in range(3):
        out += r.submit(s, uplink[s], 0.0)
    delivered = {(o.receiver, int.from_bytes(o.data[9:11], "big")): o.data for o in out if o.data is not None}
    assert (1, 0) in delivered and (2, 0) not in delivered
    rx2 = MeshReceiver(lk.down[2], MID, 64)
    with pytest.raises(MeshAuthError):
        rx2.accept(uplink[0])  # relayed uplink: wrong key at the receiver
    with pytest.raises(MeshAuthError):
        rx2.accept(delivered[(1, 0)])  # agent 1's delivery, relayed to agent 2
    assert rx2.counters.rejected_auth == 2 and rx2.counters.rejected == 2
    rx1 = MeshReceiver(lk.down[1], MID, 64)
    m = rx1.accept(delivered[(1, 0)])
    assert m.sender == 0 and np.array_equal(m.embedding, H)


# ---------------------------------------------------------------------- the radio's input
def test_spoofed_radio_datagram_never_closes_a_round_nor_counts():
    lk = LinkKeys.derive(MASTER, MID, 3)
    _, r = _radio(lk)
    forged = encode_message(bytes(32), MID, 1, 7, 0, -H)  # from agent 1's address, wrong key
    claims_other = encode_message(lk.up[2], MID, 2, 7, 0, -H)  # agent 2's genuine bytes, from agent 1's address
    assert r.submit(1, forged, 0.0) == []
    assert r.submit(1, claims_other, 0.0) == []
    assert r.submit(1, b"{not json", 0.0) == []  # garbage is counted too
    c = r.counters
    assert c.sent == 0 and c.late == 0 and c.rejected_auth == 2 and c.rejected_decode == 1 and c.rejected == 3
    out = []
    for s in range(3):
        out += r.submit(s, encode_message(lk.up[s], MID, s, 7, 0, H), 0.0)
    genuine = [o for o in out if o.data is not None and int.from_bytes(o.data[9:11], "big") == 1]
    assert genuine, "the genuine message of agent 1 closes the round and is delivered"
    assert all(np.array_equal(MeshReceiver(lk.down[o.receiver], MID, 64).accept(o.data).embedding, H) for o in genuine)
    assert c.sent == 3 and c.late == 0
    # replaying a genuine datagram after its round closed is a replay, not a late message
    assert r.submit(1, encode_message(lk.up[1], MID, 1, 7, 0, H), 0.0) == []
    assert c.sent == 3 and c.late == 0 and c.rejected_replay == 1


# ---------------------------------------------------------------------- control messages
def test_control_channel_rejects_forged_replayed_and_misaddressed():
    lk = LinkKeys.derive(MASTER, MID, 3)
    tx = ControlSender(lk.down, MID)
    rx = ControlReceiver(lk.down[1], MID, 1)
    a, b = tx.seal(1, {"type": "tick", "t_ms": 100}), tx.seal(1, {"type": "tick", "t_ms": 200})
    assert rx.accept(b)["t_ms"] == 200 and rx.accept(a)["t_ms"] == 100  # slight reordering is fine
    with pytest.raises(ControlReplayError):
        rx.accept(a)
    with pytest.raises(ControlAuthError):
        rx.accept(seal(bytes(32), MID, 1, 99, {"type": "kill"}))
    with pytest.raises(ControlAuthError):
        rx.accept(tx.seal(2, {"type": "kill"}))  # sealed for agent 2
    with pytest.raises(ControlDecodeError):
        rx.accept(b'{"type": "kill"}')
    assert rx.counters.as_dict() == {
        "received": 6,
        "accepted": 2,
        "rejected_decode": 1,
        "rejected_auth": 2,
        "rejected_replay": 1,
        "rejected": 4,
    }


@pytest.fixture()
def agent(tmp_path, standin_actor):
    mission = load_mission(MISSIONS_DIR / "relay_5x10.toml")
    mid = mission_id_of(mission.name, mission.seed)
    lk = LinkKeys.derive(MASTER, mid, mission.num_uavs)
    cfg = AgentConfig(4, "udpin:127.0.0.1:1", 1, ("127.0.0.1", 2), True, 1.0, tmp_path, lk.agent(4))
    ag = Agent(cfg, mission, Actor(standin_actor))
    yield ag, ControlSender(lk.down, mid), lk
    ag.close()


def test_forged_kill_is_rejected_and_counted(agent):
    ag, tx, lk = agent
    ag._on_mesh(b'{"type": "kill"}', ("127.0.0.1", 9999))  # the datagram that killed agent 4
    ag._on_mesh(seal(bytes(32), ag.mission_id, 4, 1, {"type": "kill"}), None)  # sealed with a wrong key
    ag._on_mesh(tx.seal(3, {"type": "kill"}), None)  # agent 3's kill, relayed to 4
    ag._on_mesh(b"{not json", None)  # garbage, counted
    assert not ag.killed
    assert ag.ctl.counters.rejected_auth == 2 and ag.rx.counters.rejected_decode == 2
    genuine = tx.seal(4, {"type": "kill"})
    ag._on_mesh(genuine, None)
    assert ag.killed


def test_forged_eor_does_not_close_a_round(agent):
    ag, tx, _ = agent
    ag._on_mesh(seal(bytes(32), ag.mission_id, 4, 5, {"type": "eor", "step": 0, "round": 0}), None)
    assert (0, 0) not in ag._eor
    ag._on_mesh(tx.seal(4, {"type": "eor", "step": 0, "round": 0}), None)
    assert (0, 0) in ag._eor


# ---------------------------------------------------------------------- keys
def test_agent_and_host_refuse_to_run_without_a_key(tmp_path, standin_actor):
    env = {k: v for k, v in os.environ.items() if k != "UAVLINK_MESH_KEY"}
    mission = str(MISSIONS_DIR / "relay_3x6.toml")
    plan = RunPlan(
        mission,
        str(tmp_path),
        port_base=39000,
        host=HostPlan(),
        agents=AgentsPlan(mav_base_port=39000, checkpoint=str(standin_actor)),
    )
    (tmp_path / "run.json").write_text(json.dumps({"plan": plan.to_dict()}))
    for cmd in (
        [sys.executable, "-m", "uavlink.flight.agent", "--plan", str(tmp_path / "run.json"), "--uav", "0"],
        [sys.executable, "-m", "uavlink.flight.host", "--plan", str(tmp_path / "run.json")],
    ):
        r = subprocess.run(cmd, capture_output=True, text=True, timeout=60, env=env)
        assert r.returncode == 2, (cmd, r.returncode, r.stderr[-2000:])
        assert "no mesh key" in r.stderr and "UAVLINK_MESH_KEY" in r.stderr, r.stderr


def test_keys_travel_on_an_inherited_pipe_not_argv_or_env(tmp_path):
    payload = agent_payload(MASTER, MID, [0, 2])
    script = (
        "import sys, os, json; fd = int(sys.argv[sys.argv.index('--key-fd') + 1]); "
        "d = os.read(fd, 65536); cmd = open('/proc/self/cmdline', 'rb').read(); "
        "env = open('/proc/self/environ', 'rb').read(); "
        "print(json.dumps({'got': d.decode(), 'in_cmd': d[:40] in cmd, 'in_env': d[:40] in env}))"
    )
    r = Runner(
        "probe", [sys.executable, "-c", script], tmp_path / "probe.log", pipe_stdout=True, key_payload=payload
    ).start()
    out, _ = r.proc.communicate(timeout=30)
    res = json.loads(out)
    assert res["got"] == payload.decode() and not res["in_cmd"] and not res["in_env"]
    # what the agent process makes of it: only its own agents' keys
    rfd, wfd = os.pipe()
    os.write(wfd, payload)
    os.close(wfd)
    got = load_agent_keys(rfd, MID, [0, 2])
    lk = LinkKeys.derive(MASTER, MID, 3)
    assert got == {0: lk.agent(0), 2: lk.agent(2)} and isinstance(got[0], AgentKeys)
    assert lk.up[0] != lk.down[0] != lk.up[1]


def test_a_key_pipe_without_keys_is_an_error():
    rfd, wfd = os.pipe()
    os.write(wfd, b"nonsense")
    os.close(wfd)
    with pytest.raises(Exception, match="does not hold a key"):
        read_key_fd(rfd)


def test_launcher_reports_an_unscripted_kill(tmp_path, capsys):
    """An agent that obeyed a kill the mission did not script exited 0; the run must still fail (rc 4)."""
    import io

    from uavlink.flight.launch.finish import _check_agent_results

    mission = load_mission(MISSIONS_DIR / "relay_3x6.toml")
    (tmp_path / "logs").mkdir()
    (tmp_path / "host.json").write_text(json.dumps({"scripted_kills": [2]}))
    for i, killed in enumerate((False, True, True)):
        (tmp_path / "logs" / f"agent-{i}.json").write_text(json.dumps({"killed": killed, "finished": not killed}))
    err = io.StringIO()
    assert _check_agent_results(tmp_path, mission, err) == 4
    assert "agent 1 stopped on a kill the mission did not script" in err.getvalue()
    assert "agent 2" not in err.getvalue()  # agent 2's kill was scripted
    (tmp_path / "host.json").write_text(json.dumps({"scripted_kills": [1, 2]}))
    assert _check_agent_results(tmp_path, mission, io.StringIO()) == 0
