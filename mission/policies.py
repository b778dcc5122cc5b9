"""Choosing the policy a mission flies, and the observation contract it is flown with.

A trained policy brings its :class:`fdm.observation.ObservationContract` (written by the
trainer, or derived from the env config stored with it: ``policy.load_policy``); the
mission must fly it as it was trained -- the same cruise speed, control period,
range-finder beams and goal input (a carrot-trained actor needs a map) -- or
:func:`load_runner` refuses with a one-line :class:`UsageError`.
The hand-written development policies (``reactive``, ``direct``) fly the paper's
observation at the mission's own speed and period.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from fdm.observation import ObservationContract
from mission.companion import BEAM_ANGLES_RAD, SteeringPolicy
from mission.fallback import DirectPolicy, ReactivePolicy
from mission.schema import DEFAULT_POLICIES, Mission
from uav_errors import UsageError

#: Name of the hand-written development policy (never the shipped flight).
REACTIVE = "reactive"
#: Straight to the destination, no avoidance (crash tests, baselines).
DIRECT = "direct"


def load_runner(name_or_path: str, mission: Mission) -> tuple[SteeringPolicy, ObservationContract]:
    """The policy ``name_or_path`` and its contract, checked against ``mission``.

    ``reactive`` / ``direct`` are the development fallbacks; anything else goes to
    ``policy.load_policy``. Raises :class:`UsageError` when the policy cannot be loaded,
    carries no contract, or disagrees with the mission (:func:`check_contract`).
    """
    if name_or_path in (REACTIVE, DIRECT):
        contract = fallback_contract(mission)
        cls = ReactivePolicy if name_or_path == REACTIVE else DirectPolicy
        return cls(max_turn_rad=contract.max_turn_rad), contract
    load: Any
    if name_or_path.lower().endswith(".onnx"):  # an exported actor, run by onnxruntime
        from policy.onnx_export import load_onnx_policy as load
    else:
        from policy import load_policy as load

    try:
        runner: Any = load(name_or_path)
    except UsageError:
        raise
    except (OSError, ValueError, KeyError, RuntimeError) as exc:
        raise UsageError(f"policy {name_or_path!r}: cannot load ({exc})") from None
    contract = runner.contract
    if contract is None:
        raise UsageError(
            f"policy {name_or_path!r} carries no observation contract (nor the env config it "
            "was trained with), so the companion cannot tell what it observes; export it "
            "with `uav-companion train`"
        )
    if runner.obs_dim != contract.size:
        raise UsageError(
            f"policy {name_or_path!r}: its actor reads {runner.obs_dim} values but its "
            f"observation contract lays out {contract.size}"
        )
    check_contract(contract, mission, name_or_path)
    return runner, contract


def fallback_contract(mission: Mission) -> ObservationContract:
    """The paper's observation (default env config) at the mission's speed and period."""
    from fdm.config import make_config

    cfg = make_config(
        "default", speed_m_s=mission.cruise.speed_m_s, control_period_s=mission.control_period_s
    )
    return ObservationContract.from_env_config(cfg)


def check_contract(contract: ObservationContract, mission: Mission, policy: str) -> None:
    """UsageError (one line) where ``mission`` would fly ``policy`` unlike its training.

    The companion feeds the vehicle's nine DISTANCE_SENSOR beams (-90..+90 deg) and
    nothing else, decides every ``mission.control_period_s`` and cruises at
    ``mission.cruise.speed_m_s``: all three must be what the policy was trained with. A
    policy trained to follow the onboard map's carrot needs a map: ``guidance: direct``
    (the destination in its goal input) is refused. One trained on the destination may
    fly the carrot (the carrot is a nearer destination).
    """
    where = mission.source or mission.name
    paper = [round(math.degrees(a), 6) for a in BEAM_ANGLES_RAD]
    if contract.num_beams != len(BEAM_ANGLES_RAD) or not np.allclose(
        contract.beam_angles_rad, BEAM_ANGLES_RAD, rtol=0.0, atol=1e-9
    ):
        raise UsageError(
            f"policy {policy!r} reads {contract.size} observation values from "
            f"{contract.num_beams} range finders at {list(contract.beam_angles_deg)} deg; the "
            f"companion flies the vehicle's {len(paper)} beams at {paper[0]:g}..{paper[-1]:+g} "
            f"deg ({3 + len(paper)} values)"
        )
    if contract.size != 3 + contract.num_beams:
        raise UsageError(
            f"policy {policy!r} reads {contract.size} observation values "
            f"({', '.join(contract.layout[3 + contract.num_beams :])} too); the companion "
            f"builds the paper's {3 + contract.num_beams}"
        )
    if mission.guidance == "direct" and contract.obs_goal != "destination":
        raise UsageError(
            f"{where}: guidance is direct but policy {policy!r} was trained to follow the "
            f"onboard map's carrot (obs_goal {contract.obs_goal}); fly it with guidance: "
            f"explore or map, or choose policy: {DEFAULT_POLICIES['direct']}"
        )
    checks = (
        ("cruise.speed_m_s", mission.cruise.speed_m_s, contract.speed_m_s, "m/s"),
        ("control_period_s", mission.control_period_s, contract.control_period_s, "s"),
    )
    for field, mission_value, trained, unit in checks:
        if not math.isclose(mission_value, trained, rel_tol=1e-9, abs_tol=1e-12):
            raise UsageError(
                f"{where}: {field} is {mission_value:g} {unit} but policy {policy!r} was trained "
                f"with {trained:g} {unit}; set {field}: {trained:g} or choose another policy"
            )
