"""Vehicle configuration: loads ``data/vehicle.toml`` into a frozen :class:`VehicleConfig`.

Every value is converted to SI (m, s, kg, rad, N) on load. Each TOML entry carries a
``source`` or a ``decision``; they are kept in :attr:`VehicleConfig.meta` so docs and tests
can check that nothing is undocumented.
"""
from __future__ import annotations

import dataclasses
import hashlib
import math
import tomllib
from dataclasses import dataclass, field, fields
from importlib import resources
from pathlib import Path
from types import MappingProxyType
from typing import Mapping

__all__ = ["Bound", "EntryMeta", "VehicleConfig", "load_vehicle", "DEFAULT_VEHICLE_FILE", "MODELS", "ONBOARD_MODEL"]

#: The planning models (docs/model.md, "Two planning models"): "thesis" is the source study's
#: spherical non-rotating Earth; "earth" the same sphere, gravity and atmosphere rotating at
#: omega_earth, with Earth-relative velocity in the state.
MODELS = ("thesis", "earth")
#: what the onboard path (nodes, demo, Monte Carlo, windows) plans in unless told otherwise
ONBOARD_MODEL = "earth"

LB_TO_KG = 0.45359237
STATUTE_MILE_M = 1609.344


@dataclass(frozen=True)
class Bound:
    """Closed interval [lo, hi] in SI units."""
    lo: float
    hi: float

    def __iter__(self):
        yield self.lo
        yield self.hi

    def contains(self, x: float, tol: float = 0.0) -> bool:
        return self.lo - tol <= x <= self.hi + tol


@dataclass(frozen=True)
class EntryMeta:
    """Provenance of one TOML entry."""
    key: str          # dotted TOML path, e.g. "mass.oms_load"
    unit: str         # unit as written in the TOML (before conversion)
    raw: object       # value(s) as written in the TOML
    source: str | None
    decision: str | None


@dataclass(frozen=True)
class VehicleConfig:
    """All vehicle constants in SI units (see vehicle.toml for sources/decisions)."""
    # Earth / atmosphere
    Re: float
    mu: float
    g0: float
    omega_earth: float
    rho0: float
    H: float
    a_sound: float
    # aerodynamics
    S: float
    ascent_cl: tuple
    ascent_cd: tuple
    entry_cl: tuple
    entry_cd: tuple
    # propulsion
    me_thrust_per_engine: float
    me_isp: float
    me_engines_nominal: int
    me_engines_remaining: int
    me_min_power_level: float
    oms_thrust_per_engine: float
    oms_engines: int
    oms_isp: float
    # masses
    et_dry_mass: float
    orbiter_inert_mass: float
    oms_load: float
    oms_burn_fraction_min: float
    # loads
    a_max: float
    qdot_max: float
    q_max: float
    hard_load_factor_max: float
    hard_q_max: float
    hard_qdot_max: float
    taem_gamma_rate_max: float
    k_therm: float
    heating_velocity_exponent: float
    # mated stack (phase 1)
    mated_q_max: float
    mated_qdot_max: float
    sep_q_max: float
    # targets / events
    taem_h: float
    taem_v: float
    taem_gamma: float
    taem_box_half_width: float
    oms_phase_h_min: float
    oms_phase_h_min_earth: float
    sep_gamma_min: float
    # scaling
    scale_mass: float
    # bounds and provenance
    bounds: Mapping[str, Bound] = field(default_factory=dict)
    meta: Mapping[str, EntryMeta] = field(default_factory=dict)
    path: str = ""
    model: str = "thesis"

    def __post_init__(self):
        if self.model not in MODELS:
            raise ValueError(f"unknown planning model {self.model!r}; known: {', '.join(MODELS)}")

    def with_model(self, model: str) -> "VehicleConfig":
        """The same vehicle data in another planning model."""
        return dataclasses.replace(self, model=model)

    @property
    def omega(self) -> float:
        """Rotation rate of the planning model's Earth [rad/s]: omega_earth in "earth", exactly 0.0
        in "thesis" (so the thesis equations are built without the rotation terms at all)."""
        return self.omega_earth if self.model == "earth" else 0.0

    @property
    def phase2_h_min(self) -> float:
        """Altitude floor of phase 2 [m]: Eq. 4.1's oms_phase_h_min in "thesis", the higher
        oms_phase_h_min_earth in "earth" (phase 2 has no air; vehicle.toml says why)."""
        return self.oms_phase_h_min_earth if self.model == "earth" else self.oms_phase_h_min

    def data_digest(self) -> str:
        """Digest of the model name and every value of the vehicle data (the warm-start table is
        refused when it was planned with other data)."""
        items = [(f.name, getattr(self, f.name)) for f in fields(self) if f.name not in ("bounds", "meta", "path")]
        items += sorted((k, tuple(b)) for k, b in self.bounds.items())
        return hashlib.sha1(repr(items).encode()).hexdigest()

    # ---- derived quantities -------------------------------------------------------------
    @property
    def v_circ(self) -> float:
        """Circular speed at Re, sqrt(mu/Re) [m/s] (heating law, canonical speed unit)."""
        return math.sqrt(self.mu / self.Re)

    @property
    def scale_length(self) -> float:
        """Canonical length unit Re [m] (Eq. 6.32)."""
        return self.Re

    @property
    def scale_speed(self) -> float:
        """Canonical speed unit sqrt(mu/Re) [m/s] (Eq. 6.32)."""
        return self.v_circ

    @property
    def scale_time(self) -> float:
        """Canonical time unit Re/sqrt(mu/Re) [s] (~806.8 s, Eq. 6.33)."""
        return self.Re / self.v_circ

    @property
    def scale_acceleration(self) -> float:
        return self.scale_speed / self.scale_time

    @property
    def scale_force(self) -> float:
        return self.scale_mass * self.scale_acceleration

    @property
    def scale_density(self) -> float:
        return self.scale_mass / self.Re ** 3

    @property
    def me_thrust_max(self) -> float:
        """Phase-1 T1 upper bound: remaining engines x thrust per engine [N]."""
        return self.me_engines_remaining * self.me_thrust_per_engine

    @property
    def T1_bounds(self) -> Bound:
        """Phase-1 main-engine thrust bounds [N] (throttle floor x max, max)."""
        b = self.bounds["me_throttle"]
        return Bound(b.lo * self.me_thrust_max, b.hi * self.me_thrust_max)

    @property
    def oms_thrust_max(self) -> float:
        return self.oms_engines * self.oms_thrust_per_engine

    @property
    def T2_bounds(self) -> Bound:
        """OMS thrust bounds [N], phases 1 and 2."""
        b = self.bounds["oms_throttle"]
        return Bound(b.lo * self.oms_thrust_max, b.hi * self.oms_thrust_max)

    @property
    def orbiter_mass_with_oms(self) -> float:
        """Orbiter inert mass + full OMS load [kg] (mass right after tank separation if no OMS burned)."""
        return self.orbiter_inert_mass + self.oms_load

    def mass_budget(self):
        from tal_planner.vehicle.mass_budget import MassBudget
        return MassBudget.from_config(self)

    def bound(self, name: str) -> Bound:
        try:
            return self.bounds[name]
        except KeyError:
            raise KeyError(f"unknown bound {name!r}; known: {sorted(self.bounds)}") from None


# ---- loading ------------------------------------------------------------------------------

_SCALAR_UNITS = {
    "1": 1.0, "m": 1.0, "km": 1000.0, "m/s": 1.0, "m/s^2": 1.0, "kg": 1.0, "lb": LB_TO_KG,
    "N": 1.0, "s": 1.0, "min": 60.0, "rad": 1.0, "deg": math.pi / 180.0,
    "deg/s": math.pi / 180.0, "rad/s": 1.0, "kg/m^3": 1.0, "m^2": 1.0, "m^3/s^2": 1.0,
    "W/m^2": 1.0, "kW/m^2": 1e3, "Pa": 1.0, "kPa": 1e3,
}

DEFAULT_VEHICLE_FILE = "vehicle.toml"


def _factor(unit: str, key: str, raw: dict) -> float:
    if unit in _SCALAR_UNITS:
        return _SCALAR_UNITS[unit]
    if unit == "g0":
        g0 = raw["earth"]["g0"]
        if g0["unit"] != "m/s^2":
            raise ValueError("g0 must be given in m/s^2")
        return float(g0["value"])
    if unit == "mi_arc":
        Re = raw["earth"]["Re"]
        return STATUTE_MILE_M / (float(Re["value"]) * _SCALAR_UNITS[Re["unit"]])
    raise ValueError(f"{key}: unknown unit {unit!r}")


def _leaves(d: dict, prefix: str = ""):
    for k, v in d.items():
        if not isinstance(v, dict):
            continue
        path = f"{prefix}{k}"
        if "unit" in v:
            yield path, k, v
        else:
            yield from _leaves(v, path + ".")


def load_vehicle(path: str | Path | None = None, model: str = "thesis") -> VehicleConfig:
    """Load the vehicle configuration (default: the packaged ``data/vehicle.toml``) in a
    planning model (`MODELS`; the default is the source study's "thesis").

    Returns a frozen :class:`VehicleConfig` in SI units. Raises ``ValueError`` on an
    entry without ``source``/``decision``, an unknown unit, a missing or unknown field.
    """
    if path is None:
        text = resources.files("tal_planner").joinpath("data", DEFAULT_VEHICLE_FILE).read_text()
        path_str = str(resources.files("tal_planner").joinpath("data", DEFAULT_VEHICLE_FILE))
    else:
        text = Path(path).read_text()
        path_str = str(path)
    raw = tomllib.loads(text)

    scalar_fields = {f.name for f in fields(VehicleConfig)} - {"bounds", "meta", "path", "model"}
    int_fields = {"me_engines_nominal", "me_engines_remaining", "oms_engines"}
    values: dict = {}
    bounds: dict = {}
    meta: dict = {}
    for dotted, name, entry in _leaves(raw):
        src, dec = entry.get("source"), entry.get("decision")
        if not (src or dec):
            raise ValueError(f"{dotted}: every entry needs a 'source' or a 'decision'")
        unit = entry["unit"]
        f = _factor(unit, dotted, raw)
        if name in meta:
            raise ValueError(f"duplicate entry name {name!r} ({dotted})")
        if "min" in entry or "max" in entry:
            lo, hi = float(entry["min"]) * f, float(entry["max"]) * f
            if not lo <= hi:
                raise ValueError(f"{dotted}: min > max")
            bounds[name] = Bound(lo, hi)
            rawv = (entry["min"], entry["max"])
        elif "values" in entry:
            values[name] = tuple(float(x) * f for x in entry["values"])
            rawv = tuple(entry["values"])
        else:
            rawv = entry["value"]
            values[name] = int(rawv) if name in int_fields else float(rawv) * f
        meta[name] = EntryMeta(dotted, unit, rawv, src, dec)

    missing = scalar_fields - values.keys()
    unknown = values.keys() - scalar_fields
    if missing or unknown:
        raise ValueError(f"vehicle file {path_str}: missing {sorted(missing)}, unknown {sorted(unknown)}")
    return VehicleConfig(**values, bounds=MappingProxyType(bounds),
                         meta=MappingProxyType(meta), path=path_str, model=model)
