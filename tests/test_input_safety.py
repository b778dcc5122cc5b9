"""Inputs that cannot hurt (issue 15, items 5 and 6): policy files, mission files, configs."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch

from app.cli import main
from fdm.errors import UsageError
from mission.policies import load_runner
from policy.checkpoint import export_policy, load_checkpoint, load_policy, save_checkpoint
from policy.networks import Actor
from policy.numpy_actor import NetConfig

torch.set_num_threads(1)


class _Payload:
    """Unpickling this object creates ``marker`` (what a hostile ``.pt`` would do)."""

    def __init__(self, marker: Path) -> None:
        self.marker = marker

    def __reduce__(self) -> tuple[object, tuple[str, str]]:
        return (open, (str(self.marker), "w"))


def _crafted_checkpoint(path: Path, marker: Path) -> None:
    payload = {
        "format": "uav-companion/train-checkpoint",
        "version": 1,
        "trainer": _Payload(marker),
    }
    torch.save(payload, path)


def test_a_crafted_pickle_checkpoint_is_refused_before_it_runs(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    marker = tmp_path / "pwned"
    evil = tmp_path / "evil.pt"
    _crafted_checkpoint(evil, marker)
    # the file is really hostile: unpickled without weights_only it would call open() (read
    # from the archive's pickle, nothing run)
    unsafe = torch.serialization.get_unsafe_globals_in_checkpoint(str(evil))
    assert any(g.endswith(".open") for g in unsafe)
    assert not marker.exists()
    for load in (load_policy, lambda p: load_runner(str(p), 0.5), load_checkpoint):
        with pytest.raises(UsageError, match="refused") as err:
            load(evil)
        assert "\n" not in str(err.value)
        assert not marker.exists()
    assert main(["eval", "--policy", str(evil), "--out", str(tmp_path / "ev")]) == 2
    message = capsys.readouterr().err.strip()
    assert "refused" in message and len(message.splitlines()) == 1
    assert not marker.exists()


def test_checkpoints_round_trip_with_weights_only(tmp_path: Path) -> None:
    """The trainer's state (numpy replay, rng dict, numpy scalars) survives weights_only."""
    path = tmp_path / "ck.pt"
    arrays = {"rew": np.arange(6, dtype=np.float32).reshape(2, 3), "ok": np.ones((2, 3), bool)}
    state = {
        "replay": {"arrays": arrays},
        "rng": np.random.default_rng(3).bit_generator.state,
        "eval_history": [{"rate": np.float64(0.25), "n": np.int64(4)}],
        "actor": Actor(NetConfig(obs_dim=2, fc1=4, fc2=4, rnn=4)).state_dict(),
    }
    save_checkpoint(path, state)
    assert torch.serialization.get_unsafe_globals_in_checkpoint(str(path)) == []
    back = load_checkpoint(path)
    np.testing.assert_array_equal(np.asarray(back["replay"]["arrays"]["rew"]), arrays["rew"])
    assert back["rng"] == state["rng"]
    assert back["eval_history"][0] == {"rate": 0.25, "n": 4}
    # a checkpoint written before the rule (numpy arrays pickled as such) still loads
    old = tmp_path / "old.pt"
    torch.save({"format": "uav-companion/train-checkpoint", "version": 1, "trainer": state}, old)
    assert torch.serialization.get_unsafe_globals_in_checkpoint(str(old)) != []
    np.testing.assert_array_equal(load_checkpoint(old)["replay"]["arrays"]["ok"], arrays["ok"])


def test_the_shipped_policy_still_loads() -> None:
    runner = load_policy("fast-rdpg-city")
    runner.reset()
    assert -1.0 <= runner.act(np.full(runner.obs_dim, 0.5)) <= 1.0


@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
@pytest.mark.parametrize("where", ["weight", "obs_scale"])
def test_non_finite_policy_values_are_refused_at_load(
    tmp_path: Path, bad: float, where: str
) -> None:
    cfg = NetConfig(fc1=8, fc2=8, rnn=8)
    state = Actor(cfg).state_dict()
    scale = np.ones(cfg.obs_dim, np.float32)
    if where == "weight":
        name = sorted(state)[1]
        state[name].view(-1)[3] = bad
    else:
        scale[2] = bad
    path = tmp_path / "p.npz"
    export_policy(path, state, cfg, obs_scale=scale)
    with pytest.raises(UsageError, match="non-finite") as err:
        load_policy(path)
    assert "\n" not in str(err.value)
    with pytest.raises(UsageError, match="non-finite"):
        load_runner(str(path), 0.5)


def test_eval_refuses_a_policy_of_another_observation_size(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    cfg = NetConfig(obs_dim=5, fc1=8, fc2=8, rnn=8)
    export_policy(tmp_path / "p5.npz", Actor(cfg).state_dict(), cfg)
    code = main(["eval", "--policy", str(tmp_path / "p5.npz"), "--episodes", "2",
                 "--world", "I", "--out", str(tmp_path / "ev")])  # fmt: skip
    assert code == 2
    message = capsys.readouterr().err.strip()
    assert len(message.splitlines()) == 1
    assert "5 observation values" in message and "12" in message


def test_meta_of_a_policy_file_is_json(tmp_path: Path) -> None:
    """The exported file holds no pickled object (np.load(allow_pickle=False) reads it)."""
    cfg = NetConfig(fc1=8, fc2=8, rnn=8)
    export_policy(tmp_path / "p.npz", Actor(cfg).state_dict(), cfg, {"episodes": 3})
    with np.load(tmp_path / "p.npz", allow_pickle=False) as data:
        assert json.loads(str(data["meta"]))["episodes"] == 3


# -- mission and config files (item 6) -------------------------------------------------------

MISSION_YAML = """\
name: fuzz
world: {type: IV, seed: 7}
departure: {north_m: -591.5, east_m: 327.8}
destinations:
  - {north_m: 244.9, east_m: -58.3}
cruise: {altitude_m: 90, speed_m_s: 5.0}
policy: reactive
"""


def _plan(items: list, home: object = (47.3769, 8.5417, 0), **mission: object) -> dict:
    return {
        "fileType": "Plan",
        "mission": {"items": items, "plannedHomePosition": list(home), **mission},  # type: ignore[call-overload]
    }


def _item(command: object = 16, alt: object = 40.0, lat: object = 47.3772, lon: object = 8.542):
    return {"type": "SimpleItem", "command": command, "frame": 3,
            "params": [0, 0, 0, None, lat, lon, alt]}  # fmt: skip


def _load_text(tmp_path: Path, text: str, suffix: str):
    from mission.schema import load_mission

    path = tmp_path / f"m{suffix}"
    path.write_text(text)
    return load_mission(path)


def test_the_reference_mission_and_plan_load(tmp_path: Path) -> None:
    m = _load_text(tmp_path, MISSION_YAML, ".yaml")
    assert m.cruise.altitude_m == 90.0 and isinstance(m.cruise.altitude_m, float)
    p = _load_text(tmp_path, json.dumps(_plan([_item(22, 0), _item(16.0), _item(21, 0)])), ".plan")
    assert p.cruise.altitude_m == 40.0 and p.on_arrival == "land"


@pytest.mark.parametrize(
    ("text", "message"),
    [
        (MISSION_YAML + "cruise: {altitude_m: 40}\n", "duplicate key 'cruise' (first at line 6)"),
        (MISSION_YAML.replace("speed_m_s: 5.0", "speed_m_s: 5.0, speed_m_s: 3"), "duplicate key"),
        (MISSION_YAML.replace("speed_m_s: 5.0", "speed_m_s: true"), "must be a number (got True)"),
        (MISSION_YAML.replace("altitude_m: 90", "altitude_m: '90'"), "must be a number"),
        (MISSION_YAML.replace("seed: 7", "seed: 7.5"), "must be an integer"),
        (MISSION_YAML.replace("seed: 7", "seed: true"), "must be an integer"),
        (MISSION_YAML.replace("altitude_m: 90", "altitude_m: .inf"), "finite"),
        (MISSION_YAML.replace("altitude_m: 90", "altitude_m: .nan"), "finite"),
    ],
)
def test_mission_yaml_duplicates_and_loose_types_are_refused(
    tmp_path: Path, text: str, message: str
) -> None:
    with pytest.raises(UsageError) as err:
        _load_text(tmp_path, text, ".yaml")
    assert message in str(err.value) and "\n" not in str(err.value)


def test_a_training_config_with_a_duplicate_key_is_refused(tmp_path: Path) -> None:
    from policy.config_file import load_yaml

    path = tmp_path / "c.yaml"
    path.write_text("algo: fast-rdpg\nlearner:\n  tau: 0.01\n  tau: 0.5\n")
    with pytest.raises(UsageError, match=r"line 4: duplicate key 'tau'") as err:
        load_yaml(path)
    assert "\n" not in str(err.value)
    path.write_text("base: &b {tau: 0.01}\nlearner:\n  <<: *b\n  tau: 0.02\n")  # merge + override
    assert load_yaml(path)["learner"] == {"tau": 0.02}


@pytest.mark.parametrize(
    ("items", "message"),
    [
        ([_item(alt=-50.0)], "altitude -50 m: must be > 0"),
        ([_item(alt=0.0)], "altitude 0 m: must be > 0"),
        ([_item(command=16.9)], "command: must be an integer (got 16.9)"),
        ([_item(command=True)], "command: must be a number"),
        ([_item(command=float("inf"))], "command: must be a finite number"),
        ([_item(lat=float("nan"))], "latitude): must be a finite number"),
        ([_item(alt="40")], "altitude): must be a number or null"),
        ([{**_item(), "frame": 3.5}], "frame: must be an integer"),
    ],
)
def test_plan_numbers_must_be_finite_exact_and_in_range(
    tmp_path: Path, items: list, message: str
) -> None:
    with pytest.raises(UsageError) as err:
        _load_text(tmp_path, json.dumps(_plan(items)), ".plan")
    assert message in str(err.value) and "\n" not in str(err.value)


@pytest.mark.parametrize("raw", ['"command": 1e999', '"command": 1' + "0" * 5000])
def test_a_plan_with_a_huge_number_is_one_line(tmp_path: Path, raw: str) -> None:
    text = json.dumps(_plan([_item()])).replace('"command": 16', raw)
    with pytest.raises(UsageError) as err:
        _load_text(tmp_path, text, ".plan")
    assert "\n" not in str(err.value)


def test_plan_home_and_hover_speed_must_be_finite(tmp_path: Path) -> None:
    with pytest.raises(UsageError, match="plannedHomePosition: must be a finite"):
        _load_text(tmp_path, json.dumps(_plan([_item()], home=(float("inf"), 8.5, 0))), ".plan")
    with pytest.raises(UsageError, match="hoverSpeed: must be a finite"):
        _load_text(tmp_path, json.dumps(_plan([_item()], hoverSpeed=float("inf"))), ".plan")


# -- property-based: the loaders never give anything but a Mission or a UsageError ----------

from hypothesis import HealthCheck, given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402

from mission.schema import Mission  # noqa: E402

_ODD = st.one_of(
    st.none(), st.booleans(), st.integers(-(10**30), 10**30),
    st.floats(allow_nan=True, allow_infinity=True), st.text(max_size=12),
    st.sampled_from([16, 16.9, -50, 0, 1e999, 22, 21, 20, 47.37, 8.54, 90, "16", [], {}]),
)  # fmt: skip
_JSONISH = st.recursive(
    _ODD,
    lambda inner: st.one_of(
        st.lists(inner, max_size=8), st.dictionaries(st.text(max_size=10), inner, max_size=6)
    ),
    max_leaves=25,
)


def _mutate(base: object, path_choice: list, value: object) -> object:
    """``base`` (a JSON-like tree) with one node replaced by ``value`` along ``path_choice``."""
    if not path_choice or not isinstance(base, dict | list) or not base:
        return value
    keys = list(base) if isinstance(base, dict) else list(range(len(base)))
    key = keys[path_choice[0] % len(keys)]
    copy = dict(base) if isinstance(base, dict) else list(base)
    copy[key] = _mutate(base[key], path_choice[1:], value)  # type: ignore[index]
    return copy


def _loads_or_usage_error(tmp_path: Path, text: str, suffix: str) -> None:
    try:
        result = _load_text(tmp_path, text, suffix)
    except UsageError as exc:
        assert "\n" not in str(exc)
        return
    assert isinstance(result, Mission)


_FUZZ = settings(
    max_examples=150, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture]
)


@_FUZZ
@given(path=st.lists(st.integers(0, 20), max_size=5), value=_JSONISH)
def test_fuzz_mission_yaml_mutations(tmp_path: Path, path: list, value: object) -> None:
    import yaml

    base = yaml.safe_load(MISSION_YAML)
    text = yaml.safe_dump(_mutate(base, path, value), allow_unicode=True)
    _loads_or_usage_error(tmp_path, text, ".yaml")


@_FUZZ
@given(text=st.text(max_size=200), cut=st.integers(0, len(MISSION_YAML)))
def test_fuzz_mission_yaml_text(tmp_path: Path, text: str, cut: int) -> None:
    _loads_or_usage_error(tmp_path, text, ".yaml")
    _loads_or_usage_error(tmp_path, MISSION_YAML[:cut] + text, ".yaml")


@_FUZZ
@given(path=st.lists(st.integers(0, 20), max_size=6), value=_JSONISH)
def test_fuzz_plan_mutations(tmp_path: Path, path: list, value: object) -> None:
    base = _plan([_item(22, 30.0), _item(), _item(16, 40.0, 47.378, 8.543), _item(21, 0)])
    text = json.dumps(_mutate(base, path, value))
    _loads_or_usage_error(tmp_path, text, ".plan")
