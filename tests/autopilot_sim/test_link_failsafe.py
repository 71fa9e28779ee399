"""The offboard-loss failsafe over a faulted link (in memory, on the sim clock): a lossy, late link that
still delivers setpoints within COM_OF_LOSS_T fires nothing; a total loss longer than it fires once."""

from apsim_helpers import NAN, Link
from pymavlink.dialects.v20 import common as M

from autopilot_sim import Vehicle
from autopilot_sim.link_faults import LinkFaults

ARM, TAKEOFF, SET_MODE = 400, 22, 176


class FaultyLink(Link):
    """The in-memory client with a fault pipe on its uplink: what it sends reaches the vehicle when due."""

    def __init__(self, vehicle):
        super().__init__(vehicle)
        self.up = None  # a perfect link until a test sets a pipe

    def send(self, msg):
        if self.up is None:
            return super().send(msg)
        self.up.push(self.frame(msg), self.t)
        self._deliver()

    def _deliver(self):
        for d, _ in self.up.pop_due(self.t) if self.up is not None else ():
            self.v.receive_bytes(d, self.t)
        self.collect()

    def run(self, seconds, dt=0.01, each=None):
        end = self.t + seconds
        while self.t < end - 1e-9:
            self.t = round(self.t + dt, 9)
            if each is not None:
                each(self)
            self._deliver()
            self.v.tick(self.t)
            self.collect()


def stream_10hz(lk):
    if round(lk.t * 100) % 10 == 0:
        lk.setpoint_velocity(0.5, 0.0, 0.0)


def offboard_over(faults):
    """Arm and take off over a perfect link, then stream setpoints over ``faults`` and enter OFFBOARD."""
    link = FaultyLink(Vehicle(0))
    assert link.command(ARM, 1).result == M.MAV_RESULT_ACCEPTED
    assert link.command(TAKEOFF, *([NAN] * 7)).result == M.MAV_RESULT_ACCEPTED
    link.run(4.0)
    link.up = faults.pipe(0, "up")
    link.run(1.5, each=stream_10hz)
    for _ in range(20):  # the command may be lost: resend until the mode shows
        link.send(link.enc.command_long_encode(1, 1, SET_MODE, 0, 129, 6, 0, 0, 0, 0, 0))
        link.run(0.3, each=stream_10hz)
        if link.v.mode_name == "OFFBOARD":
            return link
    raise AssertionError(f"no OFFBOARD over {faults}: mode {link.v.mode_name}")


LOSSY = LinkFaults(loss_up=0.2, loss_down=0.2, latency_ms=100, jitter_ms=30, seed=3)


def test_a_lossy_late_link_that_still_delivers_fires_no_failsafe():
    link = offboard_over(LOSSY)
    link.run(30.0, each=stream_10hz)
    c = link.up.counters
    assert c.dropped > 0.1 * c.datagrams and c.delayed > 0  # the faults happened
    assert link.v.mode_name == "OFFBOARD" and link.v.counters.offboard_losses == 0


def test_total_loss_longer_than_com_of_loss_t_fires_the_failsafe():
    link = offboard_over(LOSSY)
    link.run(2.0, each=stream_10hz)
    assert link.v.counters.offboard_losses == 0
    link.up.loss = 1.0  # the link goes dark; the client keeps sending
    link.run(1.5, each=stream_10hz)
    assert link.v.counters.offboard_losses == 1 and link.v.mode_name == "AUTO.LOITER"


def test_total_loss_shorter_than_com_of_loss_t_fires_nothing():
    link = offboard_over(LinkFaults(latency_ms=100, jitter_ms=30, seed=4))
    link.run(2.0, each=stream_10hz)
    link.up.loss = 1.0
    link.run(0.7, each=stream_10hz)  # + the 0.13 s latency of the last setpoint through: < 1.0 s
    link.up.loss = 0.0
    link.run(3.0, each=stream_10hz)
    assert link.v.counters.offboard_losses == 0 and link.v.mode_name == "OFFBOARD"
