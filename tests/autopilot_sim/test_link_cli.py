"""autopilot-sim's --link-* options: what SimConfig.link they make, and one-line errors for bad values."""

import pytest

from autopilot_sim import SimConfig
from autopilot_sim.cli import build_parser, config_from_args
from autopilot_sim.link_faults import LinkFaults


def _cfg(*argv):
    return config_from_args(build_parser().parse_args(["--count", "2", *argv]))


def test_no_link_options_is_a_perfect_link():
    assert _cfg().link is None


def test_one_loss_each_way_with_an_override_and_latency():
    cfg = _cfg("--link-loss", "0.2", "--link-loss-down", "0.5", "--link-latency-ms", "100", "--link-jitter-ms", "30")
    assert cfg.link == LinkFaults(loss_up=0.2, loss_down=0.5, latency_ms=100.0, jitter_ms=30.0)
    cfg = _cfg("--link-duplicate", "0.01", "--link-reorder", "0.02", "--link-seed", "7")
    assert (cfg.link.duplicate, cfg.link.reorder, cfg.link.seed, cfg.link.loss_up) == (0.01, 0.02, 7, 0.0)


@pytest.mark.parametrize(
    "argv, text",
    [
        (["--link-loss", "1.5"], "fraction"),
        (["--link-loss-up", "x"], "fraction"),
        (["--link-latency-ms", "-3"], "ms"),
        (["--link-seed", "-1"], "seed"),
    ],
)
def test_bad_link_options_are_one_line_errors(argv, text, capsys):
    from autopilot_sim.cli import main

    with pytest.raises(SystemExit) as e:
        main(["--count", "1", *argv])
    assert e.value.code == 2
    assert text in capsys.readouterr().err


def test_sim_config_checks_the_link_type():
    with pytest.raises(ValueError, match="link"):
        SimConfig(link={"loss_up": 0.2})
