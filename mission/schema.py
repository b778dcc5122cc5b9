"""Mission files: the validated mission model and its loaders.

A mission is read from YAML (our own format, :func:`load_mission`) or from a
QGroundControl ``.plan`` file (:mod:`mission.plan`), and validated here with pydantic at
the file edge. Everything after this module sees a frozen, validated :class:`Mission`.

Frames and units: geodetic positions are WGS84 ``lat_deg``/``lon_deg``; local positions
are ``north_m``/``east_m`` in metres. The departure may be given in the world frame
(metres from the world origin); destinations given in metres are relative to the
departure. Altitudes are above ground (``altitude_m``), speeds in m/s.

Every problem raises :class:`fdm.errors.UsageError` with one line that names the file,
the field and what is allowed, e.g.::

    missions/bad.yaml: cruise.altitude_m: must be >= 5 (got 1.0)
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, Literal

import yaml
from pydantic import (
    BaseModel,
    ConfigDict,
    Field,
    PrivateAttr,
    StrictFloat,
    StrictInt,
    ValidationError,
    model_validator,
)

from fdm.errors import UsageError
from fdm.yaml_load import load_yaml_text

#: The shipped actor a mission flies when it names no ``policy``, by its ``guidance``: the
#: one trained on the paper's observation for ``direct``, the one trained to follow the
#: onboard map's carrot for ``explore`` and ``map`` (``policy/shipped/README.md``).
DEFAULT_POLICIES = {
    "direct": "fast-rdpg-city",
    "explore": "fast-rdpg-city-explore",
    "map": "fast-rdpg-city-explore",
}

#: World types the procedural city generator knows.
WORLD_TYPES = ("I", "II", "III", "IV", "mixed")

#: What the vehicle does at the end of the mission or on a fault.
SafeAction = Literal["land", "rtl", "hold"]


class _Strict(BaseModel):
    """Base: unknown keys are errors, models are immutable, numbers are numbers.

    ``StrictFloat`` / ``StrictInt`` fields take no booleans (``speed_m_s: true`` is not
    1 m/s) and no strings; a float field takes an integer, an integer field no fraction;
    NaN and infinity are refused.
    """

    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False)


class WorldSpec(_Strict):
    """The city: a procedural ``type`` + ``seed``, or a GeoJSON file (``geojson``)."""

    type: Literal["I", "II", "III", "IV", "mixed"] | None = None
    seed: StrictInt | None = Field(default=None, ge=0)
    geojson: str | None = None

    @model_validator(mode="after")
    def _one_source(self) -> WorldSpec:
        if self.geojson is not None:
            if self.type is not None:
                raise ValueError("give either 'type' (+ 'seed') or 'geojson', not both")
            return self
        if self.type is None:
            raise ValueError(
                "needs 'type' (one of I, II, III, IV, mixed) with 'seed', or 'geojson'"
            )
        if self.seed is None:
            raise ValueError(f"type {self.type} needs an integer 'seed' >= 0")
        return self


class Point(_Strict):
    """A position: WGS84 ``lat_deg`` + ``lon_deg``, or local ``north_m`` + ``east_m``."""

    lat_deg: StrictFloat | None = Field(default=None, ge=-90.0, le=90.0)
    lon_deg: StrictFloat | None = Field(default=None, ge=-180.0, le=180.0)
    north_m: StrictFloat | None = Field(default=None, ge=-1e5, le=1e5)
    east_m: StrictFloat | None = Field(default=None, ge=-1e5, le=1e5)

    @model_validator(mode="after")
    def _one_form(self) -> Point:
        geo = (self.lat_deg is not None, self.lon_deg is not None)
        loc = (self.north_m is not None, self.east_m is not None)
        if any(geo) and any(loc):
            raise ValueError("give either lat_deg + lon_deg or north_m + east_m, not both")
        if any(geo) and not all(geo):
            raise ValueError("needs both lat_deg and lon_deg")
        if any(loc) and not all(loc):
            raise ValueError("needs both north_m and east_m")
        if not any(geo) and not any(loc):
            raise ValueError("needs lat_deg + lon_deg or north_m + east_m")
        return self

    @property
    def is_geodetic(self) -> bool:
        """True if the point is given as latitude/longitude."""
        return self.lat_deg is not None


class Cruise(_Strict):
    """Cruise altitude above ground and ground speed of the navigation legs."""

    altitude_m: StrictFloat = Field(default=90.0, ge=5.0, le=300.0)
    speed_m_s: StrictFloat = Field(default=5.0, gt=0.0, le=20.0)


class Collision(_Strict):
    """Collision prevention of every setpoint the companion sends (PX4's ``CP_*``).

    The velocity setpoint is limited from the vehicle's range finders
    (:func:`fdm.collision.limit_velocity`) so that it can stop ``distance_m`` (``CP_DIST``)
    short of what a beam sees, braking at ``brake_accel_m_s2`` after ``delay_s``
    (``CP_DELAY``); it may be bent by up to ``guide_angle_deg`` (``CP_GUIDE_ANG``) towards a
    freer beam; ``go_no_data`` (``CP_GO_NO_DATA``) allows motion where no beam looks.
    On by default: PX4 does not apply its own to offboard setpoints.
    """

    enabled: bool = True
    distance_m: StrictFloat = Field(default=4.0, ge=0.0, le=50.0)
    delay_s: StrictFloat = Field(default=0.4, ge=0.0, le=5.0)
    guide_angle_deg: StrictFloat = Field(default=30.0, ge=0.0, le=180.0)
    brake_accel_m_s2: StrictFloat = Field(default=3.0, gt=0.0, le=20.0)
    go_no_data: bool = False

    def params(self, range_max_m: float) -> Any:
        """The limiter's :class:`fdm.collision.CollisionParams` (off: ``distance_m`` -1).

        The env's conversion (:class:`fdm.config.CollisionConfig`) with no control period
        added to the delay: the companion re-limits its setpoint on every newer message.
        """
        from fdm.config import CollisionConfig

        return CollisionConfig(**self.model_dump()).params(range_max_m, control_period_s=0.0)


class Geofence(_Strict):
    """The mission's fence, as PX4 keeps it: a circle around home and a ceiling.

    Set on the vehicle before take-off as ``GF_MAX_HOR_DIST`` / ``GF_MAX_VER_DIST`` with
    ``GF_ACTION`` (``action``: what the vehicle does on a breach), so the vehicle enforces
    it by itself. It is also the map area: the square around the departure that holds the
    circle bounds the onboard map's planner and the companion's stray check, and replaces a
    world's derived area (buildings + margin); a world whose area is given is clipped to it.
    Every point of the mission must lie inside.
    """

    max_distance_m: StrictFloat = Field(gt=0.0, le=10000.0)
    max_altitude_m: StrictFloat | None = Field(default=None, gt=0.0, le=1000.0)
    action: Literal["warn", "hold", "rtl", "land"] = "hold"

    def bounds_m(self, center_m: tuple[float, float]) -> tuple[float, float, float, float]:
        """(north_min, east_min, north_max, east_max) of the square holding the circle."""
        n, e = center_m
        r = self.max_distance_m
        return (n - r, e - r, n + r, e + r)


#: ``Geofence.action`` -> PX4 ``GF_ACTION`` (1 warning, 2 Hold, 3 Return, 5 Land).
GEOFENCE_ACTION = {"warn": 1, "hold": 2, "rtl": 3, "land": 5}


class Faults(_Strict):
    """Safe actions on faults.

    ``link_loss`` is set on the vehicle before take-off as its offboard-loss failsafe
    (PX4 ``COM_OBL_RC_ACT``); the vehicle performs it by itself when the companion link
    goes silent. ``policy_failure`` and ``stray`` (time limit exceeded or map left) are
    commanded by the companion, and so is ``sensor_loss`` (the range finders fell silent
    while the position still arrives: the companion never flies on blind).
    """

    link_loss: SafeAction = "rtl"
    policy_failure: SafeAction = "hold"
    stray: SafeAction = "hold"
    sensor_loss: SafeAction = "hold"


class Mission(_Strict):
    """A validated delivery mission.

    ``destinations`` are flown in order; each is reached when the estimated position is
    within ``acceptance_radius_m``. ``time_limit_s`` bounds the navigation (simulated /
    vehicle time, excluding take-off and landing); 0 means "derive it from the route
    length" (see :meth:`effective_time_limit_s`). ``control_period_s`` is the policy's
    decision period. ``guidance`` is what the policy's goal input points at: ``direct``
    (the paper's: the destination itself), ``explore`` (a point 80 m ahead on the path
    planned through the onboard map the vehicle builds from its own range finders, unknown
    space taken as free; ``fdm.mapping``) or ``map`` (the same, starting from the mission's
    world as a prior map that the range finders correct). The policy still makes every
    heading decision, and arrival is judged at the destination. ``prior_map`` is an
    onboard map saved by an earlier flight (``onboard_map.npz`` of its run folder) to
    start from (``explore``). ``geofence`` (optional) is the vehicle's fence and the
    map area (:class:`Geofence`). ``policy``: a shipped actor's name or a policy file;
    omitted, the shipped actor made for the guidance (:data:`DEFAULT_POLICIES`).
    """

    name: str = Field(min_length=1, max_length=80, pattern=r"^[A-Za-z0-9_.\-]+$")
    world: WorldSpec | None = None
    departure: Point | None = None
    destinations: tuple[Point, ...] = Field(min_length=1, max_length=50)
    cruise: Cruise = Cruise()
    acceptance_radius_m: StrictFloat = Field(default=15.0, gt=0.0, le=200.0)
    policy: str = Field(default=DEFAULT_POLICIES["direct"], min_length=1)
    on_arrival: SafeAction = "land"
    on_fault: Faults = Faults()
    time_limit_s: StrictFloat = Field(default=0.0, ge=0.0, le=36000.0)
    control_period_s: StrictFloat = Field(default=1.0, gt=0.0, le=5.0)
    guidance: Literal["direct", "map", "explore"] = "direct"
    prior_map: str | None = None
    collision: Collision = Collision()
    geofence: Geofence | None = None
    _source: str = PrivateAttr(default="")

    @model_validator(mode="before")
    @classmethod
    def _policy_for_the_guidance(cls, data: Any) -> Any:
        """A mission that names no policy flies the shipped actor made for its guidance."""
        if isinstance(data, dict) and "policy" not in data:
            guidance = data.get("guidance", "direct")
            if isinstance(guidance, str) and guidance in DEFAULT_POLICIES:
                return {**data, "policy": DEFAULT_POLICIES[guidance]}
        return data

    @model_validator(mode="after")
    def _cruise_under_the_fence(self) -> Mission:
        fence = self.geofence
        if fence is not None and fence.max_altitude_m is not None:
            if self.cruise.altitude_m >= fence.max_altitude_m:
                raise ValueError(
                    f"cruise.altitude_m {self.cruise.altitude_m:g} must be below "
                    f"geofence.max_altitude_m {fence.max_altitude_m:g}"
                )
        return self

    @property
    def source(self) -> str:
        """Where the mission came from (a file path, or a description), for messages."""
        return self._source

    def effective_time_limit_s(self, route_length_m: float) -> float:
        """The navigation time limit: the given one, or 3x the straight route + 120 s."""
        if self.time_limit_s > 0:
            return self.time_limit_s
        return 3.0 * route_length_m / self.cruise.speed_m_s + 120.0


def _loc(loc: tuple[Any, ...]) -> str:
    parts: list[str] = []
    for p in loc:
        if isinstance(p, int):
            parts.append(f"[{p}]")
        else:
            name = str(p)  # a key with a newline or other control character is quoted,
            name = name if name.isprintable() and name else repr(name)  # so one line stays one
            parts.append(("." if parts else "") + name)
    return "".join(parts) or "(top level)"


#: pydantic type-error kinds -> what the field needs, for the one-line message.
_TYPE_NAMES = {
    "float_type": "a number",
    "int_type": "an integer",
    "int_from_float": "an integer",
    "string_type": "a string",
    "bool_type": "true or false",
    "tuple_type": "a list",
    "model_type": "a mapping of fields",
    "model_attributes_type": "a mapping of fields",
}


def format_validation_error(source: str, exc: ValidationError) -> str:
    """One line naming the file, the first failing field and what is allowed."""
    err = exc.errors(include_url=False)[0]
    loc = _loc(tuple(x for x in err["loc"] if not (isinstance(x, str) and "[" in x)))
    msg = str(err["msg"])
    kind = err["type"]
    ctx = err.get("ctx") or {}
    if kind == "extra_forbidden":
        model = _model_at(err["loc"][:-1])
        allowed = ", ".join(model.model_fields) if model else "see the documentation"
        msg = f"unknown field (allowed here: {allowed})"
    elif kind == "missing":
        msg = "required field is missing"
    elif kind.startswith("literal_error"):
        msg = f"must be one of {ctx.get('expected', '')} (got {err.get('input')!r})"
    elif kind in ("greater_than_equal", "less_than_equal", "greater_than", "less_than"):
        msg = f"{msg.lower()} (got {err.get('input')!r})"
    elif kind == "value_error":
        msg = msg.removeprefix("Value error, ")
    elif kind in _TYPE_NAMES:
        msg = f"must be {_TYPE_NAMES[kind]} (got {err.get('input')!r})"
    elif kind == "finite_number":
        msg = f"must be a finite number (got {err.get('input')!r})"
    elif kind == "string_pattern_mismatch":
        msg = "may contain only letters, digits, '.', '_' and '-'"
    more = len(exc.errors()) - 1
    suffix = f" (+{more} more)" if more > 0 else ""
    return f"{source}: {loc}: {msg}{suffix}"


def _model_at(loc: tuple[Any, ...]) -> type[BaseModel] | None:
    """The pydantic model that a location points into (for listing allowed keys)."""
    model: type[BaseModel] | None = Mission
    for part in loc:
        if model is None:
            return None
        if isinstance(part, int):
            continue
        field = model.model_fields.get(str(part))
        if field is None:
            return None
        model = _model_of(field.annotation)
    return model


def _model_of(annotation: Any) -> type[BaseModel] | None:
    if isinstance(annotation, type) and issubclass(annotation, BaseModel):
        return annotation
    for arg in getattr(annotation, "__args__", ()):
        found = _model_of(arg)
        if found is not None:
            return found
    return None


def mission_from_dict(data: Any, source: str) -> Mission:
    """Validate a parsed mapping as a :class:`Mission`; errors name ``source``."""
    if not isinstance(data, dict):
        raise UsageError(
            f"{source}: a mission must be a mapping of fields, got {type(data).__name__}"
        )
    try:
        mission = Mission.model_validate(data)
    except ValidationError as exc:
        raise UsageError(format_validation_error(source, exc)) from None
    mission._source = source
    return mission


def load_mission(path: str | Path) -> Mission:
    """Load and validate a mission file (``.yaml``/``.yml``, or a QGroundControl ``.plan``).

    A ``.plan`` file carries no world: the caller supplies it (``fly --world``). Raises
    :class:`fdm.errors.UsageError` with a one-line message on any problem.
    """
    p = Path(path)
    if not p.is_file():
        raise UsageError(f"{p}: mission file not found")
    if p.suffix.lower() == ".plan":
        from mission.plan import load_plan

        return load_plan(p)
    if p.suffix.lower() not in (".yaml", ".yml"):
        raise UsageError(f"{p}: unknown mission format '{p.suffix}' (allowed: .yaml, .yml, .plan)")
    try:
        text = p.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise UsageError(f"{p}: cannot read mission file ({exc.__class__.__name__})") from None
    try:
        data = load_yaml_text(text)
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        where = f" at line {mark.line + 1}, column {mark.column + 1}" if mark else ""
        problem = getattr(exc, "problem", None) or "invalid YAML"
        raise UsageError(f"{p}: YAML syntax error{where}: {problem}") from None
    if data is None:
        raise UsageError(f"{p}: the mission file is empty")
    return resolve_paths(mission_from_dict(data, str(p)), p.parent)


#: A policy given with one of these suffixes (or with a '/') is a file, not a shipped name.
POLICY_FILE_SUFFIXES = (".npz", ".pt", ".onnx")


def resolve_paths(mission: Mission, base: Path) -> Mission:
    """The mission with its relative file paths (world GeoJSON, policy, prior map) under ``base``.

    Paths inside a mission file are relative to the file's folder, as in other config
    files; absolute paths and shipped policy names are kept.
    """
    update: dict[str, Any] = {}
    world = mission.world
    if world is not None and world.geojson is not None and not Path(world.geojson).is_absolute():
        update["world"] = world.model_copy(update={"geojson": str(base / world.geojson)})
    pol = mission.policy
    if ("/" in pol or pol.lower().endswith(POLICY_FILE_SUFFIXES)) and not Path(pol).is_absolute():
        update["policy"] = str(base / pol)
    if mission.prior_map is not None and not Path(mission.prior_map).is_absolute():
        update["prior_map"] = str(base / mission.prior_map)
    if not update:
        return mission
    out = mission.model_copy(update=update)
    out._source = mission.source
    return out
