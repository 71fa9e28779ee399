"""The vehicle's current setpoint, as the receiver checked it and the commander flies it."""


class Setpoint:
    """A checked SET_POSITION_TARGET_LOCAL_NED (NED, m, m/s, rad; NaN: not used)."""

    __slots__ = ("kind", "n", "e", "d", "vn", "ve", "vd", "yaw", "yaw_rate", "time_s")

    def __init__(self, kind, n, e, d, vn, ve, vd, yaw, yaw_rate, time_s):
        self.kind = kind  # "velocity" | "position"
        self.n, self.e, self.d = n, e, d
        self.vn, self.ve, self.vd = vn, ve, vd
        self.yaw, self.yaw_rate = yaw, yaw_rate
        self.time_s = time_s
