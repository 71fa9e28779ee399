"""Per-run mesh keys: one random master key per launch, and the per-link keys derived from it.

Derivation (HMAC-SHA256, the label names the direction, the mission id binds the run)::

    master K         32 random bytes, made by the launcher for this run only
    up_i   = HMAC(K, b"uavlink/up/v1"   | mission_id u32 | i u16)   agent i -> radio (mesh messages)
    down_i = HMAC(K, b"uavlink/down/v1" | mission_id u32 | i u16)   host -> agent i (radio deliveries,
                                                                    tick / eor / kill / end)

Why two keys per agent: every agent shares the mission, so a shared key would let any holder (or a
process that copied an agent's datagram) pose as the radio. With per-link keys, agent i's uplink tag
verifies only at the radio under ``up_i``; a delivery to agent j verifies only under ``down_j``, which
only the host (and agent j) hold. So a genuine agent-to-radio datagram relayed straight to another
agent fails there (wrong key), and a delivery meant for j fails at k.

How keys travel (see SECURITY.md): the launcher writes each child's keys, as JSON, into a pipe and
passes the read end as an inherited file descriptor (``--key-fd N``). The host gets the master key;
an agent process gets only the up/down keys of the agents it runs. Nothing is on argv (world-readable
in /proc/PID/cmdline), in the environment, or on disk. To run a component by hand, set
``UAVLINK_MESH_KEY`` to the master key (64 hex digits); with neither, it refuses to start.

A launch split across machines (``uavlink launch --vehicles-only`` / ``--agents-only``) has no pipe
between its sides: the vehicle side writes the master key to a 0600 key file (``write_key_file``), the
agents side reads it (``read_key_file``, which refuses a file other users can read) and hands its agent
processes their keys on the pipe as usual. ``key_id`` names a key in run.json without revealing it.
"""

from __future__ import annotations

import hashlib
import hmac
import json
import os
import struct
from dataclasses import dataclass
from typing import Any

KEY_BYTES = 32
ENV_VAR = "UAVLINK_MESH_KEY"


class MissingKey(Exception):
    """No usable key: the message says where a key was looked for."""


def new_master_key() -> bytes:
    return os.urandom(KEY_BYTES)


def _derive(master: bytes, label: bytes, mission_id: int, i: int) -> bytes:
    return hmac.new(master, label + struct.pack(">IH", mission_id & 0xFFFFFFFF, i), hashlib.sha256).digest()


def up_key(master: bytes, mission_id: int, i: int) -> bytes:
    return _derive(master, b"uavlink/up/v1", mission_id, i)


def down_key(master: bytes, mission_id: int, i: int) -> bytes:
    return _derive(master, b"uavlink/down/v1", mission_id, i)


@dataclass(frozen=True)
class AgentKeys:
    """What agent i holds: its own uplink key (to tag what it sends) and downlink key (to check what it gets)."""

    up: bytes
    down: bytes


@dataclass(frozen=True)
class LinkKeys:
    """What the host holds: every agent's up and down keys (derived from the master key)."""

    up: tuple[bytes, ...]
    down: tuple[bytes, ...]

    @classmethod
    def derive(cls, master: bytes, mission_id: int, num_uavs: int) -> LinkKeys:
        _check(master)
        return cls(
            tuple(up_key(master, mission_id, i) for i in range(num_uavs)),
            tuple(down_key(master, mission_id, i) for i in range(num_uavs)),
        )

    def agent(self, i: int) -> AgentKeys:
        return AgentKeys(self.up[i], self.down[i])


def _check(master: bytes) -> None:
    if not isinstance(master, (bytes, bytearray)) or len(master) != KEY_BYTES:
        raise MissingKey(f"the mesh master key must be {KEY_BYTES} bytes")


# ---------------------------------------------------------------------- passing keys to a child
def host_payload(master: bytes) -> bytes:
    _check(master)
    return json.dumps({"master": master.hex()}).encode()


def agent_payload(master: bytes, mission_id: int, indices: list[int]) -> bytes:
    _check(master)
    return json.dumps(
        {
            "agents": {
                str(i): {"up": up_key(master, mission_id, i).hex(), "down": down_key(master, mission_id, i).hex()}
                for i in indices
            }
        }
    ).encode()


def key_pipe(payload: bytes) -> int:
    """A pipe holding ``payload``, write end closed: returns the read end (pass it with ``pass_fds``;
    the caller closes its copy after the child started). The payload is small (< 64 KiB, the pipe
    buffer), so the write never blocks."""
    r, w = os.pipe()
    try:
        os.write(w, payload)
    finally:
        os.close(w)
    return r


def read_key_fd(fd: int) -> dict[str, Any]:
    """Read and close the launcher's key pipe."""
    chunks = []
    try:
        with os.fdopen(fd, "rb", closefd=True) as f:
            while True:
                b = f.read(65536)
                if not b:
                    break
                chunks.append(b)
    except OSError as exc:
        raise MissingKey(f"cannot read the key pipe (--key-fd {fd}): {exc.strerror}") from None
    try:
        obj = json.loads(b"".join(chunks))
    except ValueError:
        raise MissingKey(f"the key pipe (--key-fd {fd}) does not hold a key") from None
    if not isinstance(obj, dict):
        raise MissingKey(f"the key pipe (--key-fd {fd}) does not hold a key")
    return obj


def _env_master(who: str) -> bytes:
    raw = os.environ.get(ENV_VAR)
    if raw is None:
        raise MissingKey(
            f"{who}: no mesh key. `uavlink launch` passes one on --key-fd; to run it by hand, "
            f"set {ENV_VAR} to the run's master key ({2 * KEY_BYTES} hex digits). "
            f"There is no default key."
        )
    try:
        master = bytes.fromhex(raw.strip())
    except ValueError:
        master = b""
    if len(master) != KEY_BYTES:
        raise MissingKey(f"{who}: {ENV_VAR} must be {2 * KEY_BYTES} hex digits")
    return master


def load_host_master(key_fd: int | None) -> bytes:
    if key_fd is not None:
        d = read_key_fd(key_fd)
        try:
            master = bytes.fromhex(d["master"])
        except (KeyError, TypeError, ValueError):
            raise MissingKey(f"host: the key pipe (--key-fd {key_fd}) holds no master key") from None
        _check(master)
        return master
    return _env_master("host")


def load_agent_keys(key_fd: int | None, mission_id: int, indices: list[int]) -> dict[int, AgentKeys]:
    if key_fd is not None:
        d = read_key_fd(key_fd)
        out: dict[int, AgentKeys] = {}
        for i in indices:
            try:
                k = d["agents"][str(i)]
                out[i] = AgentKeys(bytes.fromhex(k["up"]), bytes.fromhex(k["down"]))
            except (KeyError, TypeError, ValueError):
                raise MissingKey(f"agent {i}: the key pipe (--key-fd {key_fd}) holds no keys for it") from None
        return out
    master = _env_master("agent " + ",".join(map(str, indices)))
    return {i: AgentKeys(up_key(master, mission_id, i), down_key(master, mission_id, i)) for i in indices}


# ---------------------------------------------------------------------- a split launch: the key file
KEY_FILE_KIND = "uavlink-mesh-key/v1"
RUN_FIELDS = ("mission", "seed", "num_uavs", "lockstep", "speedup", "duration_s", "port_base")
"""What the key file says about the vehicle side's run, so the agents side can refuse a mismatch by name."""


def write_key_file(path: os.PathLike[str] | str, master: bytes, run: dict[str, Any]) -> None:
    """The master key of a ``--vehicles-only`` run, for its ``--agents-only`` side: JSON, created with mode
    0600 (owner only) and renamed into place, so no other user ever sees it, even half-written. ``run``
    holds RUN_FIELDS. The key is never printed; the file is removed when the vehicle side ends."""
    _check(master)
    path = os.fspath(path)
    tmp = f"{path}.{os.getpid()}.tmp"
    fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
    try:
        os.fchmod(fd, 0o600)  # whatever the umask
        os.write(
            fd,
            json.dumps(
                {"kind": KEY_FILE_KIND, "master": master.hex(), "run": {k: run.get(k) for k in RUN_FIELDS}}
            ).encode()
            + b"\n",
        )
    finally:
        os.close(fd)
    os.replace(tmp, path)


def read_key_file(path: os.PathLike[str] | str) -> tuple[bytes, dict[str, Any]]:
    """(master key, run) from a key file that ``write_key_file`` wrote. MissingKey, naming the file and
    the problem (never the key), when it is missing, readable by others, or not a key file."""
    import stat

    path = os.fspath(path)
    try:
        st = os.stat(path)
    except OSError as exc:
        raise MissingKey(
            f"--mesh-key-file {path}: {exc.strerror}; copy the key file that "
            f"`uavlink launch --vehicles-only` wrote (its run directory's mesh.key)"
        ) from None
    if not stat.S_ISREG(st.st_mode):
        raise MissingKey(f"--mesh-key-file {path}: not a regular file")
    if st.st_mode & 0o077:
        raise MissingKey(
            f"--mesh-key-file {path}: readable by other users (mode {stat.S_IMODE(st.st_mode):04o}); "
            f"a mesh key must be private: chmod 600 {path}"
        )
    try:
        with open(path, "rb") as f:
            d = json.loads(f.read(65536))
        master = bytes.fromhex(d["master"])
        run = d["run"]
        ok = d.get("kind") == KEY_FILE_KIND and isinstance(run, dict)
    except (OSError, ValueError, KeyError, TypeError, AttributeError):
        ok = False
    if not ok:
        raise MissingKey(
            f"--mesh-key-file {path}: not a uavlink mesh key file (expected the mesh.key that "
            f"`uavlink launch --vehicles-only` wrote)"
        )
    if len(master) != KEY_BYTES:
        raise MissingKey(f"--mesh-key-file {path}: the key must be {KEY_BYTES} bytes")
    return master, run


def key_id(master: bytes) -> str:
    """A public name of a master key (16 hex digits of an HMAC under it): both sides of a split launch
    record it in run.json, so ``uavlink merge`` can tell that two run directories are one flight. It
    reveals nothing of the key."""
    _check(master)
    return hmac.new(master, b"uavlink/key-id/v1", hashlib.sha256).hexdigest()[:16]
