"""A run folder's default name ends in the local date and time, not a raw Unix time."""

import re
import time

from policy.presets import make_config


def test_default_run_name_is_preset_world_seed_and_date_time() -> None:
    before = time.time()
    name = make_config("ours", num_uavs=3, seed=4).run_name
    m = re.fullmatch(r"ours_M3_N10_rc_po_s4_(\d{8}-\d{6})", name)
    assert m, name
    stamp = time.mktime(time.strptime(m.group(1), "%Y%m%d-%H%M%S"))
    assert before - 2 <= stamp <= time.time() + 1


def test_a_given_run_name_is_kept() -> None:
    assert make_config("ours", run_name="mine").run_name == "mine"
