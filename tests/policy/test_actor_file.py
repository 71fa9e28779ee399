"""The exported actor file is data: torch.load(weights_only=True) reads it, the network is rebuilt from
policy.actor, and it decides bit for bit as the TorchScript export of the same checkpoint did. TorchScript
files still load, with one warning; any other file is a one-line ActorFileError."""

import json
import warnings
import zipfile
from pathlib import Path

import pytest
import torch

from policy.actor_file import (
    FORMAT,
    VERSION,
    ActorFileError,
    TorchScriptActorWarning,
    is_torchscript,
    load_actor_file,
    upgraded_meta,
)
from policy.checkpoint import load_actor
from policy.export import export_actor
from uavlink.filekind import EXPORTED, TRAINING, file_kind
from uavlink.flight.agent.decision import Actor, ActorLoadError

REPO = Path(__file__).resolve().parents[2]
CKPT = REPO / "results" / "ours_5x10_rc_po.pt"
COMMITTED = REPO / "results" / "ours_5x10_rc_po_actor.pt"
V1_ACTOR = REPO / "tests" / "fixtures" / "torchscript_v1_actor.pt"


@pytest.fixture(scope="module")
def exported(tmp_path_factory):
    return export_actor(CKPT, tmp_path_factory.mktemp("actor") / "actor.pt")


def _torchscript(actor, path):
    """The export of earlier versions (TorchScript), built here only to compare against."""
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", category=DeprecationWarning, message=r".*torch\.jit")
        torch.jit.save(torch.jit.script(actor), str(path), _extra_files={"config.json": actor.config_json})
    return path


def test_the_export_is_a_plain_dict_that_weights_only_reads(exported):
    data = torch.load(exported, map_location="cpu", weights_only=True)
    assert set(data) == {"format", "version", "config", "state_dict"}
    assert data["format"] == FORMAT and data["version"] == VERSION
    json.dumps(data["config"])
    assert {"train_config", "world", "num_rounds", "message_dim", "interface"} <= set(data["config"])
    assert all(isinstance(v, torch.Tensor) and v.dtype == torch.float32 for v in data["state_dict"].values())
    assert not is_torchscript(exported) and file_kind(exported) == EXPORTED
    names = zipfile.ZipFile(exported).namelist()
    assert not any("/code/" in n or n.endswith("constants.pkl") for n in names)


def test_loading_the_export_never_calls_torch_jit(exported, monkeypatch):
    def refuse(*a, **k):
        raise AssertionError("torch.jit.load called for a weights-only actor")

    monkeypatch.setattr(torch.jit, "load", refuse)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # no TorchScriptActorWarning, no DeprecationWarning
        m = load_actor_file(exported)
        flight = Actor(exported)
    assert not isinstance(m, torch.jit.ScriptModule) and not m.training
    assert all(not p.requires_grad and p.dtype == torch.float32 for p in m.parameters())
    ref, _, _ = load_actor(CKPT)
    assert m.state_dict().keys() == ref.state_dict().keys()
    assert all(torch.equal(m.state_dict()[k], ref.state_dict()[k].float()) for k in ref.state_dict())
    assert flight.api == 2 and flight.num_rounds == ref.num_rounds and flight.message_pos == ref.message_pos
    assert flight.config["train_config"] == json.loads(ref.config_json)


def test_weights_only_and_torchscript_exports_decide_bit_for_bit_alike(exported, tmp_path):
    actor, _, world = load_actor(CKPT)
    actor.config_json = json.dumps({"stand": "old"})
    old_path = _torchscript(actor.float().eval().requires_grad_(False), tmp_path / "old.pt")
    with pytest.warns(TorchScriptActorWarning):
        old = load_actor_file(old_path)
    new = load_actor_file(exported)
    g = torch.Generator().manual_seed(3)
    n, m, j, d = world.num_nodes, world.num_uavs, world.num_uavs - 1, new.message_dim
    for a in (1, 5, 16, 33):
        sf, nf, nm = (
            torch.randn(a, 4, generator=g),
            torch.randn(a, n, 5, generator=g),
            torch.rand(a, n, generator=g) < 0.5,
        )
        uf, um = torch.randn(a, m, 5, generator=g), torch.rand(a, m, generator=g) < 0.5
        nh, nmask = torch.randn(a, j, d, generator=g), torch.rand(a, j, generator=g) < 0.5
        pos, npos = torch.rand(a, 2, generator=g) * world.area_m, torch.rand(a, j, 2, generator=g) * world.area_m
        with torch.no_grad():
            for _ in range(2):  # TorchScript optimises on its first calls: compare after that too
                h0_old, h0_new = old.encode(sf, nf, nm, uf, um), new.encode(sf, nf, nm, uf, um)
                assert torch.equal(h0_old, h0_new)
                h_old, h_new = h0_old, h0_new
                for k in range(new.num_rounds):
                    h_old = old.aggregate(k, h_old, nh, nmask, pos, npos)
                    h_new = new.aggregate(k, h_new, nh, nmask, pos, npos)
                    assert torch.equal(h_old, h_new)
                assert torch.equal(old.head(h0_old, h_old), new.head(h0_new, h_new))


def test_the_committed_actor_is_the_weights_only_export_of_the_committed_checkpoint(exported):
    data = torch.load(COMMITTED, map_location="cpu", weights_only=True)
    fresh = torch.load(exported, map_location="cpu", weights_only=True)
    assert data["format"] == FORMAT and data["version"] == VERSION
    # the committed file predates obs_profile (it holds uav_entities = true): the same config in today's names
    assert data["config"]["uav_entities"] is True
    assert upgraded_meta(data["config"]) == fresh["config"] and fresh["config"]["obs_profile"] == "sensed"
    assert data["state_dict"].keys() == fresh["state_dict"].keys()
    assert all(torch.equal(data["state_dict"][k], fresh["state_dict"][k]) for k in data["state_dict"])


def test_a_torchscript_actor_loads_with_one_warning_naming_the_trust_issue():
    extra = {"config.json": ""}
    with warnings.catch_warnings(record=True) as seen:
        warnings.simplefilter("always")
        m = load_actor_file(V1_ACTOR, extra)
    assert [w.category for w in seen] == [TorchScriptActorWarning]  # and no DeprecationWarning from torch.jit
    text = str(seen[0].message)
    assert "runs code" in text and "trusted" in text and "uavlink export" in text and "\n" not in text
    assert seen[0].filename == str(V1_ACTOR)
    assert not hasattr(m, "actor_api") and m.num_rounds >= 1 and json.loads(extra["config.json"])
    with pytest.warns(TorchScriptActorWarning):
        assert Actor(V1_ACTOR).api == 1


def _bad_files(tmp_path, exported):
    good = torch.load(exported, map_location="cpu", weights_only=True)
    (tmp_path / "text.pt").write_text("not a torch file\n")
    zipfile.ZipFile(tmp_path / "zip.pt", "w").writestr("a/b.txt", "x")
    torch.save({**good, "version": 2}, tmp_path / "version.pt")
    torch.save({k: v for k, v in good.items() if k != "state_dict"}, tmp_path / "nostate.pt")
    torch.save({**good, "config": {**good["config"], "train_config": {"bogus": 1}}}, tmp_path / "cfg.pt")
    sd = dict(good["state_dict"])
    sd.pop(next(iter(sd)))
    torch.save({**good, "state_dict": sd}, tmp_path / "weights.pt")

    class Evil:
        def __reduce__(self):
            return (print, ("pwned",))

    torch.save({**good, "extra": Evil()}, tmp_path / "evil.pt")
    return {
        "text.pt": "not an exported actor",
        "zip.pt": "not an exported actor",
        "version.pt": "version 2",
        "nostate.pt": "missing key(s) ['state_dict']",
        "cfg.pt": "bad actor config",
        "weights.pt": "weights do not fit",
        "evil.pt": "weights_only",
        "missing.pt": "no such file",
    }


def test_every_other_file_is_a_one_line_error(exported, tmp_path, capsys):
    for name, says in _bad_files(tmp_path, exported).items():
        with pytest.raises(ActorFileError) as err:
            load_actor_file(tmp_path / name)
        line = str(err.value)
        assert says in line and "\n" not in line and str(tmp_path / name) in line, line
    assert "pwned" not in capsys.readouterr().out
    with pytest.raises(ActorFileError, match="is a training checkpoint, not an exported actor") as err:
        load_actor_file(CKPT)
    assert "uavlink export" in str(err.value) and file_kind(CKPT) == TRAINING
    with pytest.raises(ActorLoadError, match="version 2"):
        Actor(tmp_path / "version.pt")


def test_launch_says_one_line_for_a_file_that_is_no_actor(exported, tmp_path, capsys):
    from uavlink.cli import main

    _bad_files(tmp_path, exported)
    for name, says in (("text.pt", "not an exported actor"), ("weights.pt", "weights do not fit")):
        assert main(["launch", "--checkpoint", str(tmp_path / name), "--out", str(tmp_path / "r")]) == 2
        err = capsys.readouterr().err.strip()
        assert len(err.splitlines()) == 1 and says in err and "(from --checkpoint)" in err, err
    assert not (tmp_path / "r").exists()


def test_eval_names_the_weights_only_actor_and_the_command_for_it(exported, capsys):
    from uavlink.cli import main

    assert main(["eval", str(exported), "--no-progress"]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "is an exported actor" in err and "uavlink launch --checkpoint" in err
