"""The vehicle's current setpoint, as the receiver checked it and the commander flies it."""


class Setpoint:
    """A checked SET_POSITION_TARGET_LOCAL_NED (NED, m, m/s, m/s^2, rad; NaN: not used).

    ``an, ae, ad`` is the acceleration feedforward (type_mask bits 6-8 clear); 0 when not sent."""

    __slots__ = ("kind", "n", "e", "d", "vn", "ve", "vd", "yaw", "yaw_rate", "time_s", "an", "ae", "ad")

    def __init__(self, kind, n, e, d, vn, ve, vd, yaw, yaw_rate, time_s, an=0.0, ae=0.0, ad=0.0):
        self.kind = kind  # "velocity" | "position"
        self.n, self.e, self.d = n, e, d
        self.vn, self.ve, self.vd = vn, ve, vd
        self.yaw, self.yaw_rate = yaw, yaw_rate
        self.time_s = time_s
        self.an, self.ae, self.ad = an, ae, ad
