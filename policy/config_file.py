"""Training configs in YAML, validated with pydantic at the file edge.

A config file (``configs/*.yaml``) names a preset algorithm and overrides any field::

    algo: fast-rdpg          # fast-rdpg | rdpg | ddpg: the preset everything starts from
    episodes: 1000
    num_envs: 16
    seed: 0
    net: {fc1: 128, fc2: 128, rnn: 128}
    learner: {window_steps: 8, batch_size: 64, tau: 0.005}
    env: {preset: default, world: mixed, fdm: kinematic}   # plus any EnvConfig field

A file may start from another one and state only its difference::

    base: ../shipped-fast-rdpg-city.yaml   # a path relative to this file
    episodes: 2500
    env: {r_crash: -150.0}                 # merged into the base's env key by key

:func:`load_config` resolves the ``base:`` chain (recursively; a cycle is an error naming
the files): mappings merge key by key, scalars and lists replace. The resolved mapping has
no ``base`` key, so a run's ``config.yaml`` stands alone.

Precedence: preset < base files < file < command-line flags < ``--set section.field=value``.
Every error names the file (or ``--set``) and the field.
"""

from __future__ import annotations

import os
import typing
from dataclasses import fields, replace
from pathlib import Path
from typing import TYPE_CHECKING, Any, Literal

import yaml
from pydantic import BaseModel, ConfigDict, Field, ValidationError, create_model

from fdm.yaml_load import load_yaml_text
from policy.algos import FIELD_BOUNDS, AlgoConfig, preset
from policy.trainer import TrainConfig
from uav_errors import UsageError


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid")


class NetSection(_Strict):
    """Network sizes (``policy.numpy_actor.NetConfig``)."""

    fc1: int | None = Field(default=None, ge=1)
    fc2: int | None = Field(default=None, ge=1)
    rnn: int | None = Field(default=None, ge=1)


def _optional(bounds: dict[str, Any]) -> Any:
    """A pydantic field, None by default, within ``bounds`` (``ge``/``gt``/``le``)."""
    return Field(default=None, **bounds)


def _learner_section() -> type[_Strict]:
    """The ``learner:`` model: ``AlgoConfig``'s fields but ``algo`` and ``net``, optional.

    Each with its type and its bounds from ``policy.algos.FIELD_BOUNDS``.
    """
    hints = typing.get_type_hints(AlgoConfig)
    spec: dict[str, Any] = {
        f.name: (hints[f.name] | None, _optional(FIELD_BOUNDS.get(f.name, {})))
        for f in fields(AlgoConfig)
        if f.name not in ("algo", "net")
    }
    model: type[_Strict] = create_model(  # type: ignore[call-overload]
        "LearnerSection", __base__=_Strict, __doc__="Learner fields (``AlgoConfig``).", **spec
    )
    return model


if TYPE_CHECKING:
    LearnerSection = _Strict
else:
    LearnerSection = _learner_section()


class RunFile(_Strict):
    """The whole file."""

    algo: Literal["fast-rdpg", "rdpg", "ddpg"] = "fast-rdpg"
    episodes: int | None = Field(default=None, ge=1)
    num_envs: int | None = Field(default=None, ge=1)
    seed: int | None = Field(default=None, ge=0, lt=2**31)
    eval_every_episodes: int | None = Field(default=None, ge=0)
    eval_missions: int | None = Field(default=None, ge=1)
    eval_num_envs: int | None = Field(default=None, ge=1)
    checkpoint_every_episodes: int | None = Field(default=None, ge=0)
    threads: int = Field(1, ge=1)
    net: NetSection = NetSection()
    learner: LearnerSection = LearnerSection()
    env: dict[str, Any] = {}


def _format_error(source: str, exc: ValidationError) -> str:
    err = exc.errors()[0]
    loc = ".".join(str(x) for x in err["loc"])
    return f"{source}: {loc}: {err['msg']}"


def parse_run(data: dict[str, Any], source: str) -> RunFile:
    """Validate a config mapping; UsageError names ``source`` and the field."""
    try:
        return RunFile.model_validate(data)
    except ValidationError as exc:
        raise UsageError(_format_error(source, exc)) from None


def load_yaml(path: str | Path) -> dict[str, Any]:
    """Read a YAML mapping (UsageError when missing, unreadable or not a mapping)."""
    p = Path(path)
    try:
        data = load_yaml_text(p.read_text())
    except OSError as exc:
        raise UsageError(f"cannot read config {p}: {exc.strerror}") from None
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        where = f" at line {mark.line + 1}" if mark is not None else ""
        problem = getattr(exc, "problem", None) or str(exc).splitlines()[0]
        raise UsageError(f"config {p} is not valid YAML{where}: {problem}") from None
    if data is None:
        return {}
    if not isinstance(data, dict):
        raise UsageError(f"config {p} must be a mapping of fields")
    return data


BASE_KEY = "base"


def merge_config(base: dict[str, Any], over: dict[str, Any]) -> dict[str, Any]:
    """``over`` on top of ``base`` (new dict): mappings merge key by key, anything else replaces."""
    merged = dict(base)
    for key, value in over.items():
        below = merged.get(key)
        if isinstance(value, dict) and isinstance(below, dict):
            merged[key] = merge_config(below, value)
        else:
            merged[key] = value
    return merged


def load_config(path: str | Path) -> dict[str, Any]:
    """Read a training config with its ``base:`` chain resolved (see the module docstring).

    UsageError (one line) for a file :func:`load_yaml` refuses, a ``base`` that is not a
    path to a readable file, or a cycle (naming every file in it).
    """
    return _load_chain(Path(path), ())


def _load_chain(path: Path, below: tuple[Path, ...]) -> dict[str, Any]:
    """``path`` merged over its bases; ``below`` are the files that named it, outermost first."""
    data = load_yaml(path)
    base = data.pop(BASE_KEY, None)
    if base is None:
        return data
    if not isinstance(base, str) or not base.strip():
        raise UsageError(
            f"config {path}: base must be the path of another config file, relative to "
            f"this one, not {base!r}"
        )
    target = Path(os.path.normpath(path.parent / base))
    chain = (*below, path)
    if any(target.resolve() == p.resolve() for p in chain):
        names = " -> ".join(str(p) for p in (*chain, target))
        raise UsageError(f"config {path}: base files form a cycle: {names}")
    if not target.is_file():
        raise UsageError(f"config {path}: base {base} ({target}) is not a file")
    return merge_config(_load_chain(target, chain), data)


def apply_set(data: dict[str, Any], assignment: str) -> None:
    """Apply one ``--set section.field=value`` (value parsed as YAML) in place."""
    if "=" not in assignment:
        raise UsageError(f"--set {assignment!r}: expected field=value, e.g. learner.tau=0.005")
    key, raw = assignment.split("=", 1)
    try:
        value = yaml.safe_load(raw)
    except yaml.YAMLError:
        value = raw
    parts = key.strip().split(".")
    node = data
    for part in parts[:-1]:
        node = node.setdefault(part, {})
        if not isinstance(node, dict):
            raise UsageError(f"--set {assignment!r}: {part} is not a section")
    node[parts[-1]] = value


def build_train_config(run: RunFile) -> TrainConfig:
    """Preset algorithm plus the file's overrides -> a frozen :class:`TrainConfig`."""
    from policy.algos import PRESETS

    base = PRESETS[run.algo]
    net = replace(base.net, **{k: v for k, v in run.net.model_dump().items() if v is not None})
    over = {k: v for k, v in run.learner.model_dump().items() if v is not None}
    algo: AlgoConfig = replace(preset(run.algo), net=net, **over)
    algo.validate()
    train_fields = {f.name for f in fields(TrainConfig)} - {"algo"}
    top = {k: v for k, v in run.model_dump().items() if k in train_fields and v is not None}
    return TrainConfig(algo=algo, **top)
