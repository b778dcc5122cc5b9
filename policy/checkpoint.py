"""Training checkpoints, the exported actor format, and ``load_policy``.

Training checkpoint (``runs/NAME/checkpoint.pt``): ``torch.save`` of
``{"format": CHECKPOINT_FORMAT, "version": 1, "trainer": Trainer.state_dict()}`` written
to a temporary file in the same folder and moved into place with ``os.replace``, so a
kill never leaves a half-written checkpoint. The payload holds only tensors and plain
Python values (numpy arrays become tensors, numpy scalars Python numbers), and it is read
back with ``torch.load(weights_only=True)``: a file that would build any other object
(a crafted pickle running code, say) is refused before anything in it runs. Checkpoints
written before this rule also hold numpy arrays; the allow-list admits exactly those
(``ndarray``, ``dtype`` and scalars: data, never callables).

Exported policy (``policy/shipped/NAME.npz``): a small ``numpy.savez`` file with the
actor weights (``w/<param name>``), ``net_config`` (JSON), ``obs_offset`` / ``obs_scale``
(the observation normalisation ``(obs - offset) / scale`` applied before the actor; the
city env already normalises to [0, 1], so a trained policy ships identity values) and
``meta`` (JSON: algorithm, episodes, env preset, and ``observation``: the
:class:`fdm.observation.ObservationContract` the actor was trained with). Loading needs
numpy only.

Every loaded policy carries its contract (``runner.contract``): the stored one, or for a
file saved before contracts existed the one derived from its stored env config
(``meta["env"]``, or the checkpoint's ``"env"``) by :func:`fdm.observation.contract_from_env`;
None for the toy world's policies and files with neither.

Loading a policy refuses non-finite (NaN or infinite) weights and normalisation values: a
diverged run would otherwise fly (or evaluate to 0 %) without a word.

``load_policy("fast-rdpg-city")`` resolves a shipped name under ``policy/shipped/``; any
other argument is a path to an exported ``.npz`` or a training checkpoint ``.pt``.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from fdm.atomic import atomic_write
from fdm.errors import UsageError
from policy.numpy_actor import NetConfig, NumpyActor

if TYPE_CHECKING:  # fdm.observation (numba) is imported when a contract is read
    from fdm.observation import ObservationContract

CHECKPOINT_FORMAT = "uav-companion/train-checkpoint"
POLICY_FORMAT = "uav-companion/policy"
SHIPPED_DIR = Path(__file__).resolve().parent / "shipped"


def _plain(value: Any) -> Any:
    """``value`` with numpy arrays as tensors and numpy scalars as Python numbers (recursive).

    What ``torch.load(weights_only=True)`` reads back without any allow-list.
    """
    import torch

    if isinstance(value, np.ndarray):
        return torch.from_numpy(np.ascontiguousarray(value))
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, dict):
        return {k: _plain(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return type(value)(_plain(v) for v in value)
    return value


def _numpy_data_globals() -> list[Any]:
    """The numpy names an older checkpoint's arrays and scalars unpickle through (data only)."""
    from numpy._core import multiarray

    dtype_classes = {type(np.dtype(c)) for c in np.typecodes["All"] if c not in "O"}
    return [multiarray._reconstruct, multiarray.scalar, np.ndarray, np.dtype, *dtype_classes]


def save_checkpoint(path: str | Path, trainer_state: dict[str, Any]) -> None:
    """Atomically write a training checkpoint (temp file + ``os.replace``), tensors only."""
    import torch

    payload = {"format": CHECKPOINT_FORMAT, "version": 1, "trainer": _plain(trainer_state)}
    atomic_write(path, lambda fh: torch.save(payload, fh), make_parents=True)


def load_checkpoint(path: str | Path) -> dict[str, Any]:
    """Read a training checkpoint; a missing, corrupt, foreign or unsafe file is a UsageError.

    ``weights_only=True``: tensors, plain Python values and numpy data (older files) only.
    """
    import pickle

    import torch

    p = Path(path)
    if not p.is_file():
        raise UsageError(f"checkpoint {p} does not exist")
    try:
        with torch.serialization.safe_globals(_numpy_data_globals()):
            payload = torch.load(p, map_location="cpu", weights_only=True)
    except pickle.UnpicklingError:
        raise UsageError(
            f"checkpoint {p} refused: it holds objects other than weights and plain values "
            "(only weights_only checkpoints are read)"
        ) from None
    except Exception as exc:  # noqa: BLE001 - any other failure means "corrupt"
        raise UsageError(
            f"checkpoint {p} is corrupt or not a checkpoint ({type(exc).__name__})"
        ) from None
    if not isinstance(payload, dict) or payload.get("format") != CHECKPOINT_FORMAT:
        raise UsageError(f"{p} is not a uav-companion training checkpoint")
    if payload.get("version") != 1:
        raise UsageError(f"checkpoint {p} has version {payload.get('version')}, expected 1")
    return dict(payload["trainer"])


def check_compatible(saved: dict[str, Any], current: dict[str, Any], path: str | Path) -> None:
    """UsageError naming the first field where a checkpoint's config differs from this run's.

    ``episodes`` (the stopping point) may differ: a resumed run may train longer. Fields
    the checkpoint lacks (added to the config since) are skipped: their defaults keep the
    behaviour the checkpoint was trained with.
    """

    def flat(d: dict[str, Any], prefix: str = "") -> dict[str, Any]:
        out: dict[str, Any] = {}
        for k, v in d.items():
            if isinstance(v, dict):
                out.update(flat(v, f"{prefix}{k}."))
            else:
                out[f"{prefix}{k}"] = v
        return out

    a, b = flat(saved), flat(current)
    for key in sorted(set(a) | set(b)):
        if key.rsplit(".", 1)[-1] in ("episodes",):
            continue
        if key not in a:  # a field added after the checkpoint: its default is the old behaviour
            continue
        if a.get(key) != b.get(key):
            raise UsageError(
                f"checkpoint {path} does not match this run: {key} is {a.get(key)!r} there, "
                f"{b.get(key)!r} here"
            )


# -- exported policies --------------------------------------------------------------------


def export_policy(
    path: str | Path,
    actor_state: dict[str, Any],
    net: NetConfig,
    meta: dict[str, Any] | None = None,
    obs_offset: np.ndarray | None = None,
    obs_scale: np.ndarray | None = None,
    contract: ObservationContract | None = None,
) -> None:
    """Write the small shipped-policy file (atomically); ``contract`` goes into its meta."""
    arrays = {f"w/{k}": v.detach().cpu().numpy().astype(np.float32) for k, v in actor_state.items()}
    arrays["net_config"] = np.array(json.dumps(net.to_dict()))
    stored = {"format": POLICY_FORMAT, **(meta or {})}
    if contract is not None:
        stored["observation"] = contract.to_dict()
    arrays["meta"] = np.array(json.dumps(stored))
    arrays["obs_offset"] = np.zeros(net.obs_dim, np.float32) if obs_offset is None else obs_offset
    arrays["obs_scale"] = np.ones(net.obs_dim, np.float32) if obs_scale is None else obs_scale
    atomic_write(path, lambda fh: np.savez(fh, **arrays), make_parents=True)


class PolicyRunner:
    """A trained actor flying one vehicle: :meth:`reset` per mission, :meth:`act` per step.

    ``act(obs)`` takes the 12-value observation of ``fdm.observation.build_observation`` and
    returns the steering action rho in [-1, 1] (a float), carrying the LSTM state and the
    previous action between calls. Plain numpy, ~0.1 ms per call.
    """

    def __init__(
        self,
        net: NetConfig,
        weights: dict[str, np.ndarray],
        obs_offset: np.ndarray,
        obs_scale: np.ndarray,
        meta: dict[str, Any] | None = None,
        contract: ObservationContract | None = None,
    ) -> None:
        """Build from exported arrays (see :func:`load_policy`)."""
        self.net = net
        self.meta = dict(meta or {})
        #: what the actor observes and how its action maps to a heading (None: unknown)
        self.contract = contract
        self._actor = NumpyActor(net, weights)
        self.obs_offset = np.asarray(obs_offset, np.float64).reshape(net.obs_dim)
        self.obs_scale = np.asarray(obs_scale, np.float64).reshape(net.obs_dim)
        if np.any(self.obs_scale == 0):
            raise UsageError("policy obs_scale contains zeros")
        self.reset()

    @property
    def obs_dim(self) -> int:
        """Observation size the policy expects."""
        return self.net.obs_dim

    def reset(self) -> None:
        """Forget the history: zero LSTM state and a_{-1} = 0 (start of a mission)."""
        self._h = np.zeros(self.net.rnn)
        self._c = np.zeros(self.net.rnn)
        self._prev = np.zeros(self.net.act_dim)

    def act(self, obs: np.ndarray) -> float:
        """Steering action for observation ``obs`` (obs_dim,); updates the carried state."""
        x = np.asarray(obs, np.float64).reshape(-1)
        if x.shape[0] != self.net.obs_dim:
            raise UsageError(
                f"observation has {x.shape[0]} values, the policy expects {self.net.obs_dim}"
            )
        x = (x - self.obs_offset) / self.obs_scale
        a, self._h, self._c = self._actor.step(x, self._prev, self._h, self._c)
        self._prev = a
        return float(a[0])

    def batch(self, num: int, history_steps: int = 0) -> BatchRunner:
        """A runner for ``num`` vehicles at once with the same weights (for evaluation)."""
        return BatchRunner(self, num, history_steps)


class BatchRunner:
    """``num`` vehicles flown by one policy: ``act(obs (N, obs_dim), reset (N,)) -> (N, 1)``.

    ``history_steps = k > 0`` is a diagnostic of how much memory the policy uses: at every
    step the LSTM state is recomputed from zero over the last ``k`` observations (with
    their previous actions), instead of carried over the whole flight. ``k = 1`` leaves
    only the previous action as memory.
    """

    def __init__(self, runner: PolicyRunner, num: int, history_steps: int = 0) -> None:
        """Zero state for every vehicle."""
        if history_steps < 0:
            raise UsageError(f"history_steps must be >= 0, got {history_steps}")
        self.runner = runner
        net = runner.net
        self.h = np.zeros((num, net.rnn))
        self.c = np.zeros((num, net.rnn))
        self.prev = np.zeros((num, net.act_dim))
        self.history_steps = int(history_steps)
        k = max(1, self.history_steps)
        self._hist_x = np.zeros((num, k, net.obs_dim))
        self._hist_p = np.zeros((num, k, net.act_dim))
        self._count = np.zeros(num, dtype=np.int64)

    def __call__(self, obs: np.ndarray, reset: np.ndarray) -> np.ndarray:
        """Actions for all vehicles; lanes with ``reset`` start a new history first."""
        r = self.runner
        self.h[reset] = 0.0
        self.c[reset] = 0.0
        self.prev[reset] = 0.0
        x = (np.asarray(obs, np.float64) - r.obs_offset) / r.obs_scale
        if self.history_steps == 0:
            a, self.h, self.c = r._actor.step(x, self.prev, self.h, self.c)
        else:
            a = self._windowed(x, np.asarray(reset, dtype=bool))
        self.prev = a
        return a.astype(np.float32)

    def _windowed(self, x: np.ndarray, reset: np.ndarray) -> np.ndarray:
        self._count[reset] = 0
        self._hist_x = np.roll(self._hist_x, -1, axis=1)
        self._hist_p = np.roll(self._hist_p, -1, axis=1)
        self._hist_x[:, -1] = x
        self._hist_p[:, -1] = self.prev
        self._count += 1
        k = self._hist_x.shape[1]
        h = np.zeros_like(self.h)
        c = np.zeros_like(self.c)
        a = np.zeros_like(self.prev)
        for j in range(k):
            live = (k - j) <= self._count  # entry j holds one of this lane's last steps
            if not live.any():
                continue
            a_j, h_j, c_j = self.runner._actor.step(self._hist_x[:, j], self._hist_p[:, j], h, c)
            h = np.where(live[:, None], h_j, h)
            c = np.where(live[:, None], c_j, c)
            a = np.where(live[:, None], a_j, a)
        return a


def shipped_names() -> list[str]:
    """Names of the policies shipped under ``policy/shipped/``."""
    return sorted(p.stem for p in SHIPPED_DIR.glob("*.npz"))


def resolve_policy_path(name_or_path: str | Path) -> Path:
    """A shipped name -> its file; otherwise the path itself (must exist)."""
    s = str(name_or_path)
    shipped = SHIPPED_DIR / f"{s}.npz"
    if "/" not in s and shipped.is_file():
        return shipped
    p = Path(s)
    if p.is_file():
        return p
    if p.is_dir() and (p / "checkpoint.pt").is_file():
        return p / "checkpoint.pt"
    raise UsageError(
        f"policy {s!r} is neither a shipped policy ({', '.join(shipped_names()) or 'none'}) "
        "nor an existing .npz/.pt file or run folder"
    )


def stored_contract(saved: dict[str, Any], source: str) -> ObservationContract | None:
    """The observation contract a policy file stores, or derives from its env config.

    ``saved`` is an exported policy's meta or a checkpoint's trainer state: its
    ``"observation"`` (written by the trainer) wins; otherwise its ``"env"`` (the training
    environment's preset + overrides) is rebuilt into one; None for the toy world and for
    a file with neither.
    """
    from fdm.observation import ObservationContract, contract_from_env

    if saved.get("observation") is not None:
        return ObservationContract.from_dict(saved["observation"], source)
    env = saved.get("env")
    if not isinstance(env, dict) or env.get("world") == "toy":
        return None
    return contract_from_env(env, source)


def load_policy(name_or_path: str | Path) -> PolicyRunner:
    """A :class:`PolicyRunner` from a shipped name, an exported ``.npz`` or a ``.pt`` checkpoint."""
    path = resolve_policy_path(name_or_path)
    if path.suffix == ".pt":
        trainer = load_checkpoint(path)
        from policy.trainer import TrainConfig

        try:
            cfg = TrainConfig.from_dict(trainer["config"])
            weights = {k: np.asarray(v) for k, v in trainer["learner"]["actor"].items()}
        except (KeyError, TypeError, AttributeError) as exc:
            raise UsageError(f"checkpoint {path} holds no actor ({type(exc).__name__})") from None
        n = cfg.algo.net.obs_dim
        offset, scale = np.zeros(n), np.ones(n)
        _check_finite(path, weights, offset, scale)
        contract = stored_contract(trainer, f"policy {path}")
        meta = {"algo": cfg.algo.algo}
        return PolicyRunner(cfg.algo.net, weights, offset, scale, meta, contract)
    net, weights, offset, scale, meta = read_policy_file(path)
    contract = stored_contract(meta, f"policy {path}")
    return PolicyRunner(net, weights, offset, scale, meta, contract)


def read_policy_file(
    path: Path,
) -> tuple[NetConfig, dict[str, np.ndarray], np.ndarray, np.ndarray, dict[str, Any]]:
    """An exported ``.npz`` policy's net config, weights, observation offset, scale and meta.

    Checked to be a policy file with finite values (UsageError otherwise).
    """
    try:
        with np.load(path, allow_pickle=False) as data:
            meta = json.loads(str(data["meta"]))
            net = NetConfig.from_dict(json.loads(str(data["net_config"])))
            weights = {k[2:]: data[k] for k in data.files if k.startswith("w/")}
            offset, scale = data["obs_offset"], data["obs_scale"]
    except UsageError:
        raise
    except Exception as exc:  # noqa: BLE001 - zip/json/key errors all mean "not a policy"
        raise UsageError(
            f"policy file {path} is corrupt or not a policy ({type(exc).__name__})"
        ) from None
    if not isinstance(meta, dict) or meta.get("format") != POLICY_FORMAT:
        raise UsageError(f"{path} is not a uav-companion policy file")
    _check_finite(path, weights, offset, scale)
    return net, weights, offset, scale, meta


def _check_finite(
    path: Path, weights: dict[str, np.ndarray], offset: np.ndarray, scale: np.ndarray
) -> None:
    """UsageError naming the first array of a policy that holds NaN or infinite values."""
    arrays = {**{f"weight {k}": v for k, v in weights.items()}, "obs_offset": offset}
    arrays["obs_scale"] = scale
    for name, value in arrays.items():
        a = np.asarray(value)
        if not np.issubdtype(a.dtype, np.number):
            raise UsageError(f"policy {path}: {name} is not numeric ({a.dtype})")
        bad = int(np.count_nonzero(~np.isfinite(a)))
        if bad:
            raise UsageError(
                f"policy {path}: {name} has {bad} non-finite value(s) (NaN/inf): "
                "a diverged or damaged policy is not flown"
            )
