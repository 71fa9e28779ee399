"""What a vehicle received, rejected and did: one counter per fate, so every input is accounted for."""

from __future__ import annotations

from dataclasses import dataclass, fields

__all__ = ["Counters"]


@dataclass
class Counters:
    """What the vehicle received, rejected and did. Every bad input lands in one field."""

    rx_datagrams: int = 0
    rx_bytes: int = 0
    rx_messages: int = 0
    bad_prefix: int = 0
    bad_crc: int = 0
    bad_length: int = 0
    truncated: int = 0
    bad_other: int = 0
    unknown_msgid: int = 0
    unsigned_rejected: int = 0
    bad_signature: int = 0
    signature_replays: int = 0
    """Correctly signed, but the timestamp is not newer than the stream's last one (a replay)."""
    foreign_target: int = 0
    own_sysid_echo: int = 0
    ignored_messages: int = 0
    commands: int = 0
    command_resends: int = 0
    commands_accepted: int = 0
    commands_denied: int = 0
    commands_unsupported: int = 0
    commands_failed: int = 0
    commands_flood_rejected: int = 0
    setpoints_accepted: int = 0
    bad_setpoints: int = 0
    params_unknown: int = 0
    params_rejected: int = 0
    params_set: int = 0
    tx_messages: int = 0
    tx_bytes: int = 0
    statustext_sent: int = 0
    statustext_suppressed: int = 0
    offboard_losses: int = 0
    failsafe_escalations: int = 0
    geofence_breaches: int = 0
    guided_timeouts: int = 0
    auto_disarms: int = 0
    battery_warnings: int = 0
    # The link's faults (autopilot_sim.link_faults), per direction: up = client -> vehicle, down = vehicle ->
    # client. Datagrams in, dropped, delivered with a delay > 0, extra copies, delivered out of order.
    link_up_datagrams: int = 0
    link_up_dropped: int = 0
    link_up_delayed: int = 0
    link_up_duplicated: int = 0
    link_up_reordered: int = 0
    link_down_datagrams: int = 0
    link_down_dropped: int = 0
    link_down_delayed: int = 0
    link_down_duplicated: int = 0
    link_down_reordered: int = 0

    def note_link(self, direction: str, link: object) -> None:
        """Copy the counters of one direction's :class:`~autopilot_sim.link_faults.LinkCounters`."""
        for name in ("datagrams", "dropped", "delayed", "duplicated", "reordered"):
            setattr(self, f"link_{direction}_{name}", int(getattr(link, name)))

    def as_dict(self) -> dict[str, int]:
        return {f.name: getattr(self, f.name) for f in fields(self)}

    @property
    def rejected_input(self) -> int:
        """All received input that was dropped as malformed, unauthenticated or not for us."""
        return (
            self.bad_prefix
            + self.bad_crc
            + self.bad_length
            + self.truncated
            + self.bad_other
            + self.unknown_msgid
            + self.unsigned_rejected
            + self.bad_signature
            + self.signature_replays
            + self.foreign_target
            + self.own_sysid_echo
        )
