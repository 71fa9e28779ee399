"""In-memory client for driving a Vehicle without sockets (shared by the autopilot_sim tests)."""

import math

from pymavlink.dialects.v20 import common as mavlink

NAN = math.nan
VEL_MASK = 0x9C7  # velocity + yaw (what MAVSDK sends)
POS_MASK = 0x9F8  # position + yaw


class Link:
    """A client (sysid 245, compid 190) wired to a Vehicle in memory, on a manual sim clock."""

    def __init__(self, vehicle, key=None, sysid=245, compid=190):
        self.v = vehicle
        self.t = 0.0
        self.enc = mavlink.MAVLink(None, sysid, compid)
        self.dec = mavlink.MAVLink(None, sysid, compid)
        self.dec.robust_parsing = True
        if key is not None:
            self.enc.signing.secret_key = key
            self.enc.signing.sign_outgoing = True
            self.enc.signing.timestamp = 1
            self.dec.signing.secret_key = key
        self.inbox = []
        vehicle.tick(0.0)
        self.collect()

    def frame(self, msg):
        buf = msg.pack(self.enc)
        self.enc.seq = (self.enc.seq + 1) & 0xFF
        return buf

    def send(self, msg):
        self.v.receive_bytes(self.frame(msg), self.t)
        self.collect()

    def send_raw(self, data):
        self.v.receive_bytes(data, self.t)
        self.collect()

    def collect(self):
        for f in self.v.take_output():
            for m in self.dec.parse_buffer(f) or []:
                self.inbox.append((self.t, m))

    def run(self, seconds, dt=0.01, each=None):
        end = self.t + seconds
        while self.t < end - 1e-9:
            self.t = round(self.t + dt, 9)
            if each is not None:
                each(self)
            self.v.tick(self.t)
            self.collect()

    def command(self, cmd, *params, confirmation=0, target=None):
        p = list(params) + [0.0] * (7 - len(params))
        target = self.v.sysid if target is None else target
        n = len(self.inbox)
        self.send(self.enc.command_long_encode(target, 1, cmd, confirmation, *p))
        if not any(m.get_type() == "COMMAND_ACK" for _, m in self.inbox[n:]):
            return None
        return self.last("COMMAND_ACK")

    def setpoint_velocity(self, vn, ve, vd, yaw=0.0, mask=VEL_MASK, frame=1, target=1):
        self.send(
            self.enc.set_position_target_local_ned_encode(
                int(self.t * 1000), target, 1, frame, mask, 0, 0, 0, vn, ve, vd, 0, 0, 0, yaw, 0
            )
        )

    def setpoint_position(self, n, e, d, yaw=0.0):
        self.send(
            self.enc.set_position_target_local_ned_encode(
                int(self.t * 1000), 1, 1, 1, POS_MASK, n, e, d, 0, 0, 0, 0, 0, 0, yaw, 0
            )
        )

    def of_type(self, name):
        return [m for _, m in self.inbox if m.get_type() == name]

    def last(self, name):
        ms = self.of_type(name)
        return ms[-1] if ms else None

    def texts(self):
        return [m.text for m in self.of_type("STATUSTEXT")]

    def clear(self):
        self.inbox = []


def px4_mode(main, sub=0):
    return (main << 16) | (sub << 24)
