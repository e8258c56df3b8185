"""The one energy model: drone profiles, flight time and SoC, and the CC-CV charging curve.

A leaf module (docs/energy.md): every planner back-end, the plan checker and the vehicle
simulators under ``links/`` take their numbers from here, so that a plan and a flight agree.
"""

from __future__ import annotations

import json
import tomllib
from dataclasses import asdict, dataclass, fields
from pathlib import Path


class ProfileError(ValueError):
    """A drone profile is unknown or malformed; the message names the file and field."""


@dataclass(frozen=True, slots=True)
class DroneProfile:
    """A drone's flight and battery figures (docs/energy.md)."""

    name: str
    speed_mps: float
    mass_kg: float
    width_m: float
    drain_per_s: float
    stop_s: float
    stop_soc: float
    reserve: float
    charge_per_s: float
    cv_knee: float
    cv_slow: float

    def __post_init__(self) -> None:
        positive = ("speed_mps", "mass_kg", "width_m", "drain_per_s", "charge_per_s", "cv_slow")
        for key in positive:
            if not getattr(self, key) > 0:
                msg = f"drone profile {self.name!r}: field {key!r} must be > 0"
                raise ProfileError(msg)
        for key in ("stop_s", "stop_soc"):
            if getattr(self, key) < 0:
                msg = f"drone profile {self.name!r}: field {key!r} must be >= 0"
                raise ProfileError(msg)
        for key in ("reserve", "cv_knee"):
            if not 0.0 <= getattr(self, key) < 1.0:
                msg = f"drone profile {self.name!r}: field {key!r} must be in [0, 1)"
                raise ProfileError(msg)
        if self.cv_slow > 1.0:
            msg = f"drone profile {self.name!r}: field 'cv_slow' must be <= 1"
            raise ProfileError(msg)

    def to_json(self) -> dict[str, object]:
        """The profile as the JSON/TOML file format writes it."""
        return asdict(self)


def drain_rate(profile: DroneProfile, payload_kg: float = 0.0) -> float:
    """SoC used per second of flight with ``payload_kg``: hover power grows with mass**1.5."""
    if payload_kg < 0:
        msg = f"payload_kg must be >= 0, got {payload_kg}"
        raise ValueError(msg)
    return profile.drain_per_s * ((profile.mass_kg + payload_kg) / profile.mass_kg) ** 1.5


def flight_time(profile: DroneProfile, length_m: float) -> float:
    """Seconds to fly a segment of ``length_m`` metres at cruise speed."""
    return length_m / profile.speed_mps


def flight_soc(profile: DroneProfile, length_m: float, payload_kg: float = 0.0) -> float:
    """SoC used to fly a segment of ``length_m`` metres with ``payload_kg``."""
    return flight_time(profile, length_m) * drain_rate(profile, payload_kg)


def time_from_empty(profile: DroneProfile, soc: float, charge_per_s: float | None = None) -> float:
    """T(soc): seconds to charge from 0 to ``soc`` on the piecewise-linear CC-CV curve."""
    rate = profile.charge_per_s if charge_per_s is None else charge_per_s
    soc = min(max(soc, 0.0), 1.0)
    knee = profile.cv_knee
    if soc <= knee:
        return soc / rate
    return knee / rate + (soc - knee) / (rate * profile.cv_slow)


def charge_time(
    profile: DroneProfile, soc_from: float, soc_to: float, charge_per_s: float | None = None
) -> float:
    """Seconds to charge from ``soc_from`` to ``soc_to`` (0 when not above): T(b) - T(a)."""
    if soc_to <= soc_from:
        return 0.0
    return time_from_empty(profile, soc_to, charge_per_s) - time_from_empty(
        profile, soc_from, charge_per_s
    )


def soc_after_charge(
    profile: DroneProfile, soc_from: float, seconds: float, charge_per_s: float | None = None
) -> float:
    """The SoC reached after charging ``seconds`` from ``soc_from``: the inverse of T."""
    rate = profile.charge_per_s if charge_per_s is None else charge_per_s
    t = time_from_empty(profile, soc_from, charge_per_s) + max(seconds, 0.0)
    t_knee = profile.cv_knee / rate
    if t <= t_knee:
        return min(t * rate, 1.0)
    return min(profile.cv_knee + (t - t_knee) * rate * profile.cv_slow, 1.0)


def charge_rate_at(profile: DroneProfile, soc: float, charge_per_s: float | None = None) -> float:
    """The instantaneous charging rate (SoC per second) at ``soc``: CC below the knee, CV above."""
    rate = profile.charge_per_s if charge_per_s is None else charge_per_s
    if soc >= 1.0:
        return 0.0
    return rate if soc < profile.cv_knee else rate * profile.cv_slow


# Built-in profiles. Figures and their sources:
# - tello-edu: the seed paper's spec table for the DJI Tello EDU (80 g, 98 mm wide, 8 m/s max)
#   and its measured loaded consumption of 1.5 % per 20 s. It cruises at 1 m/s, not 8: SDK moves
#   (`forward`, `go`) are capped at 100 cm/s, and a plan must agree with the flight.
#   Charging: 1.1 Ah pack, about 90 min on the stock charger (DJI Tello user manual), CV above
#   80 %.
# - tello-demo: the same airframe with the paper's demo assumption of 20 % per second, so that
#   multi-stop paths appear on a tabletop test bed; charging sped up in the same spirit.
# - flycart-30: DJI FlyCart 30 public specifications (dji.com/flycart-30/specs): 65 kg take-off
#   weight with two DB2000 batteries and no payload, 29 min hover with no payload, 20 m/s max
#   (we cruise at 15 m/s), 2.8 m x 3.085 m with propellers unfolded; DB2000 charges 20 -> 90 %
#   in about 9 min on the C8000 charger (0.7 / 540 s), slower above 90 %.
# - cbd-demo: flycart-30 with its battery endurance cut 15-fold (about 2 min), in the spirit of
#   the paper's demo assumption, so that deliveries across a 2 km CBD need charging stops.
#   stop_s / stop_soc: one landing and take-off as measured on our simulators (bench/fly.py):
#   braking from cruise, descending the 2 m fly clearance, climbing it again, accelerating.
# - sitl-quad: ArduCopter SITL's default quad (copter.parm, 3300 mAh), flown at 5 m/s: the
#   drain SITL reports in climb, hover and cruise (bench/sitl.py --calibrate), a stop as the
#   hover roof policy flies it (brake, 2 m down and up again); it has no charger, the figures
#   are the waits a stop plans before its battery reset.
PROFILES: dict[str, DroneProfile] = {
    p.name: p
    for p in (
        DroneProfile(
            name="tello-edu", speed_mps=1.0, mass_kg=0.08, width_m=0.098,
            drain_per_s=0.015 / 20.0, stop_s=6.0, stop_soc=0.01, reserve=0.1,
            charge_per_s=1.0 / 5400.0, cv_knee=0.8, cv_slow=0.5,
        ),
        DroneProfile(
            name="tello-demo", speed_mps=1.0, mass_kg=0.08, width_m=0.098,
            drain_per_s=0.20, stop_s=3.0, stop_soc=0.02, reserve=0.1,
            charge_per_s=0.05, cv_knee=0.8, cv_slow=0.5,
        ),
        DroneProfile(
            name="flycart-30", speed_mps=15.0, mass_kg=65.0, width_m=3.085,
            drain_per_s=1.0 / (29 * 60.0), stop_s=30.0, stop_soc=0.01, reserve=0.15,
            charge_per_s=0.7 / 540.0, cv_knee=0.9, cv_slow=0.3,
        ),
        DroneProfile(
            name="cbd-demo", speed_mps=15.0, mass_kg=65.0, width_m=3.085,
            drain_per_s=15.0 / (29 * 60.0), stop_s=6.0, stop_soc=0.047, reserve=0.15,
            charge_per_s=0.01, cv_knee=0.8, cv_slow=0.4,
        ),
        DroneProfile(
            name="sitl-quad", speed_mps=5.0, mass_kg=1.5, width_m=0.6,
            drain_per_s=0.0024, stop_s=6.0, stop_soc=0.015, reserve=0.2,
            charge_per_s=0.01, cv_knee=0.8, cv_slow=0.5,
        ),
    )
}

DEFAULT_PROFILE = "cbd-demo"


def load_profile(name_or_path: str | Path) -> DroneProfile:
    """A built-in profile by name, or one read from a JSON or TOML file of exactly its fields."""
    key = str(name_or_path)
    if key in PROFILES:
        return PROFILES[key]
    path = Path(key)
    if not path.suffix:
        msg = f"unknown drone profile {key!r}; built-in: {', '.join(sorted(PROFILES))}"
        raise ProfileError(msg)
    try:
        text = path.read_text(encoding="utf-8")
    except OSError as exc:
        msg = f"{path}: cannot read drone profile ({exc.strerror})"
        raise ProfileError(msg) from exc
    try:
        raw = tomllib.loads(text) if path.suffix.lower() == ".toml" else json.loads(text)
    except (tomllib.TOMLDecodeError, json.JSONDecodeError) as exc:
        msg = f"{path}: not a valid {path.suffix.lstrip('.').upper()} drone profile ({exc})"
        raise ProfileError(msg) from exc
    if not isinstance(raw, dict):
        msg = f"{path}: a drone profile must be an object of fields"
        raise ProfileError(msg)
    return profile_from_dict(raw, source=str(path))


def profile_from_dict(raw: dict[str, object], *, source: str = "profile") -> DroneProfile:
    """Build a profile from a mapping with exactly the field names, checking each."""
    names = [f.name for f in fields(DroneProfile)]
    unknown = sorted(set(raw) - set(names))
    if unknown:
        msg = f"{source}: unknown drone profile field {unknown[0]!r}"
        raise ProfileError(msg)
    missing = [n for n in names if n not in raw and n != "name"]
    if missing:
        msg = f"{source}: drone profile is missing field {missing[0]!r}"
        raise ProfileError(msg)
    values: dict[str, object] = {"name": str(raw.get("name", Path(source).stem))}
    for n in names[1:]:
        v = raw[n]
        if isinstance(v, bool) or not isinstance(v, int | float):
            msg = f"{source}: drone profile field {n!r} must be a number, got {v!r}"
            raise ProfileError(msg)
        values[n] = float(v)
    try:
        return DroneProfile(**values)  # type: ignore[arg-type]
    except ProfileError as exc:
        msg = f"{source}: {exc}"
        raise ProfileError(msg) from exc
