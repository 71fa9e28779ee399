"""Re-export of ``uavlink.filekind`` (the file-kind check lives below every floor, so that the flight
stack and the policy code both read it without importing each other). Import ``uavlink.filekind``."""
from uavlink.filekind import EXPORTED, MISSING, OTHER, TAKES, TRAINING, file_kind, wrong_kind_hint

__all__ = ["EXPORTED", "MISSING", "OTHER", "TAKES", "TRAINING", "file_kind", "wrong_kind_hint"]
