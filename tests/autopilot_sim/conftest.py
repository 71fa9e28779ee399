import errno
import itertools
import os
import socket
import tempfile

os.environ.setdefault("MAVLINK20", "1")

import pytest

try:
    import fcntl
except ImportError:  # not POSIX: fall back to probing alone
    fcntl = None

# Port blocks: block k uses remote ports [REMOTE0 + k * BLOCK, + BLOCK) (the client side, where the vehicle
# sends) and listen ports [the same + LISTEN_OFFSET] (where the vehicle listens). Everything stays below
# Linux's ephemeral range (32768+), so no OS-chosen source port can land in a block, and below 30000, where
# the flight tests' port bases start: pytest-xdist runs the two folders side by side
# (see pytest_collection_modifyitems).
REMOTE0 = 20000
BLOCK = 12  # >= the largest vehicle count a test uses
LISTEN_OFFSET = 4800
N_BLOCKS = LISTEN_OFFSET // BLOCK  # 400; the last listen port is 29599

LOCK_DIR = os.path.join(tempfile.gettempdir(), "autopilot_sim_port_locks")
_counter = itertools.count()


def _ports_free(remote_base, listen_base):
    """True when every port of the block can be bound now. Remote ports are probed on 0.0.0.0 (clients
    such as MAVSDK bind udpin://0.0.0.0:PORT), listen ports on 127.0.0.1 (the sim's bind host); a
    wildcard bind also collides with any loopback bind of the same port."""
    socks = []
    try:
        for base, host in ((remote_base, "0.0.0.0"), (listen_base, "127.0.0.1")):
            for p in range(base, base + BLOCK):
                s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
                socks.append(s)
                try:
                    s.bind((host, p))
                except OSError:
                    return False
        return True
    finally:
        for s in socks:
            s.close()


def _try_lock(k):
    """An exclusive, non-blocking flock on block k's lock file (fd), or None if another process holds it.
    The kernel drops the lock when the holder exits, so a crashed pytest never leaks a block."""
    if fcntl is None:
        return -1
    try:
        os.makedirs(LOCK_DIR, mode=0o777, exist_ok=True)
        fd = os.open(os.path.join(LOCK_DIR, f"block-{k}.lock"), os.O_RDWR | os.O_CREAT, 0o666)
    except OSError:
        return -1  # no usable lock dir: probing still protects us against bound ports
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except OSError as e:
        os.close(fd)
        if e.errno in (errno.EWOULDBLOCK, errno.EAGAIN, errno.EACCES):
            return None
        return -1
    return fd


def _release(fd):
    if fd is not None and fd >= 0:
        try:
            fcntl.flock(fd, fcntl.LOCK_UN)
        finally:
            os.close(fd)


def allocate_port_block():
    """(remote_base, listen_base, lock_fd) of a block that no other pytest process holds and whose ports
    are all free. Consecutive calls in one process start at different blocks (sockets of the previous
    test's clients may linger a moment)."""
    start = (os.getpid() * 7 + next(_counter)) % N_BLOCKS
    for i in range(N_BLOCKS):
        k = (start + i) % N_BLOCKS
        fd = _try_lock(k)
        if fd is None:
            continue
        remote = REMOTE0 + k * BLOCK
        listen = remote + LISTEN_OFFSET
        if _ports_free(remote, listen):
            return remote, listen, fd
        _release(fd)
    raise RuntimeError(f"no free UDP port block of {BLOCK} in {REMOTE0}..{REMOTE0 + 2 * LISTEN_OFFSET}")


def pytest_collection_modifyitems(items):
    """Run this folder's tests one after another on one pytest-xdist worker (``--dist loadgroup``; the
    flight folder is another group). Some tests bind a port of the next block to fake a squatter, which
    the port locks cannot see, and the stream-rate tests measure real time."""
    here = os.path.dirname(os.path.abspath(__file__))
    for item in items:
        if os.path.abspath(str(item.path)).startswith(here + os.sep):
            group = "flight" if item.path.name == "test_bench_processes.py" else "autopilot_sim"
            item.add_marker(pytest.mark.xdist_group(group))


@pytest.fixture
def port_base():
    """(listen_base, remote_base) port pair: a block of BLOCK ports each, held for the whole test (an flock
    shared by every pytest process on the machine) and probed free before it is handed out."""
    remote, listen, fd = allocate_port_block()
    try:
        yield listen, remote
    finally:
        _release(fd)
