"""The user's own files on the command line: `--vehicle FILE.toml` and `--settings FILE.toml`.

**Vehicle file** (tables `[vehicle]`, `[limits]`, `[weights]`, each optional; `model.params`), or a preset
name (`VEHICLE_PRESETS`): `identified` (the default: the result of `mmppi identify`, nothing replaced) or
`plant-slope` (the stiffnesses copied from the plant tyre's slope at zero slip, the earlier default):

* `[vehicle]`: fields of `VehicleParams` that replace those of the prediction model, which are otherwise
  taken from the plant car (`scenarios.prediction_params.prediction_vehicle`). `mu` is the controller's
  belief of the friction; without it the controller knows the scenario's road friction (or the `--fault`
  estimate).
* `[limits]`, `[weights]`: all of `Limits` / `CostWeights` (fields not given keep their defaults).

**Settings file** (tables `[mppi]` and/or `[nlp]`): `MPPISettings` fields for the sampling controllers,
`NLPSettings` fields for "nlp". A field the file sets wins over the command line's `--backend` and
`--samples`; `--seed` is always the command line's (a run's seed); the file's `seed` is an error.

Unknown tables and keys, and values that break a field's rule, are errors naming the file, the table and the
key. The files are parsed on the client; only their values travel to sweep workers. `copy_into` puts the
files used into a run's folder and `record` describes them (path, SHA-256) for `summary.json`.
"""

from __future__ import annotations

import dataclasses
import hashlib
import logging
import shutil
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

#: `--vehicle NAME` presets: "identified" (the default, nothing replaced: `mmppi identify` with its
#: defaults, shipped with the package) and "plant-slope" (the plant tyre's slope at zero slip; a test checks
#: the shipped file against `scenarios.prediction_params.axle_cornering_stiffness_npr`)
VEHICLE_PRESETS: dict[str, Path | None] = {
    "identified": None,
    "plant-slope": Path(__file__).with_name("data") / "vehicles" / "plant-slope.toml",
}


def _read(path: str | Path, allowed: tuple[str, ...]) -> dict[str, Any]:
    p = Path(path)
    if not p.is_file():
        raise ValueError(f"{p}: no such file")
    try:
        data = tomllib.loads(p.read_text())
    except tomllib.TOMLDecodeError as err:
        raise ValueError(f"{p}: not valid TOML: {err}") from err
    loose = sorted(k for k, v in data.items() if not isinstance(v, dict))
    if loose:  # e.g. mass_kg = 1500 above any [table]
        raise ValueError(f"{p}: {loose[0]} = {data[loose[0]]!r} at the top level: every value belongs in a "
                         f"table, one of {', '.join(f'[{a}]' for a in allowed)}")
    unknown = sorted(set(data) - set(allowed))
    if unknown:
        raise ValueError(f"{p}: unknown table(s) {unknown}; known: {list(allowed)}")
    for name, table in data.items():
        if not isinstance(table, dict):
            raise ValueError(f"{p}: {name} must be a table [{name}]")
        nested = [k for k, v in table.items() if isinstance(v, dict)]
        if nested:
            raise ValueError(f"{p}: [{name}] {nested[0]}: unknown table; [{name}] holds plain values only")
    return data


@dataclass(frozen=True)
class Task:
    """What a vehicle file changes in the controller's task (picklable, for sweep workers)."""

    vehicle: tuple[tuple[str, Any], ...] = ()  # VehicleParams fields replacing the plant-derived ones
    limits: Any = None  # model.params.Limits, or None: the defaults
    weights: Any = None  # model.params.CostWeights, or None: the defaults

    def prediction_vehicle(self, mu: float) -> Any:
        from scenarios.prediction_params import prediction_vehicle

        base = prediction_vehicle(mu)
        return dataclasses.replace(base, **dict(self.vehicle)) if self.vehicle else base

    def as_summary(self) -> dict[str, Any]:
        return {"vehicle": dict(self.vehicle),
                "limits": self.limits.to_dict() if self.limits is not None else None,
                "weights": self.weights.to_dict() if self.weights is not None else None}


def load_vehicle_file(path: str | Path) -> Task:
    from model.params import CostWeights, Limits, VehicleParams

    data = _read(path, ("vehicle", "limits", "weights"))

    def build(cls: Any, name: str) -> Any:
        try:
            return cls.from_dict(data[name])
        except (TypeError, ValueError) as err:
            raise ValueError(f"{path}: [{name}]: {err}") from None

    vehicle = ()
    if "vehicle" in data:
        build(VehicleParams, "vehicle")  # every key and value checked
        vehicle = tuple(sorted(data["vehicle"].items()))
        if "mu" in data["vehicle"]:  # a hand-written file, or model.save_toml(with_mu=True)
            logging.getLogger("mmppi").warning(
                f"note: {path} [vehicle] sets mu = {data['vehicle']['mu']}: the controller believes this "
                "friction on every road (without it, it knows the scenario's)")
    return Task(vehicle=vehicle, limits=build(Limits, "limits") if "limits" in data else None,
                weights=build(CostWeights, "weights") if "weights" in data else None)


@dataclass(frozen=True)
class Settings:
    """A settings file: the `[mppi]` fields (checked) and the `NLPSettings` of `[nlp]`."""

    mppi: tuple[tuple[str, Any], ...] = ()
    nlp: Any = None

    def mppi_settings(self, backend: str, samples: int, seed: int) -> Any:
        """`MPPISettings`: the file's fields over the command line's backend and samples, its seed."""
        return mppi_settings(dict(self.mppi), backend, samples, seed)


def mppi_settings(overrides: dict[str, Any], backend: str, samples: int, seed: int) -> Any:
    """`MPPISettings` with `overrides` (a settings file's [mppi], --setting) over the command line's backend
    and samples, and the run's seed."""
    from mmppi.settings import MPPISettings

    return MPPISettings.from_dict({"backend": backend, "samples": samples, **overrides, "seed": seed})


def load_settings_file(path: str | Path) -> Settings:
    from mmppi.nlp import NLPSettings
    from mmppi.settings import MPPISettings

    data = _read(path, ("mppi", "nlp"))
    mppi = data.get("mppi", {})
    if "seed" in mppi:
        raise ValueError(f"{path}: [mppi] seed: set the seed with --seed (it is per run)")
    def build(cls: Any, table: str) -> Any:
        try:
            return cls.from_dict(data.get(table, {}), where=f"{path}: [{table}]")
        except (TypeError, ValueError) as err:
            text = str(err)
            raise ValueError(text if text.startswith(str(path)) else f"{path}: [{table}]: {text}") from None

    build(MPPISettings, "mppi")
    nlp = build(NLPSettings, "nlp") if "nlp" in data else None
    return Settings(mppi=tuple(sorted(mppi.items())), nlp=nlp)


@dataclass(frozen=True)
class UserFiles:
    """The files given on the command line (None: not given) and what they hold."""

    vehicle_path: Path | None = None
    settings_path: Path | None = None
    task: Task = field(default_factory=Task)
    settings: Settings = field(default_factory=Settings)

    @classmethod
    def load(cls, vehicle: str | None, settings: str | None) -> UserFiles:
        """`vehicle`: a file or a `VEHICLE_PRESETS` name; `settings`: a file (None: not given)."""
        vehicle_path = VEHICLE_PRESETS[vehicle] if vehicle in VEHICLE_PRESETS else vehicle
        return cls(Path(vehicle_path) if vehicle_path else None, Path(settings) if settings else None,
                   load_vehicle_file(vehicle_path) if vehicle_path else Task(),
                   load_settings_file(settings) if settings else Settings())

    def record(self) -> dict[str, Any]:
        """{"vehicle": {"path", "sha256"}, "settings": ...} of the files given."""
        out = {}
        for name, path in (("vehicle", self.vehicle_path), ("settings", self.settings_path)):
            if path is not None:
                out[name] = {"path": str(path.resolve()),
                             "sha256": hashlib.sha256(path.read_bytes()).hexdigest()}
        return out

    def copy_into(self, run_dir: Path) -> list[Path]:
        """Copy the files given into `run_dir` as vehicle.toml / settings.toml (a copy left there by an
        earlier run with a file not given now is removed: it would read as this run's); the copies."""
        copies = []
        for name, path in (("vehicle", self.vehicle_path), ("settings", self.settings_path)):
            copy = Path(run_dir) / f"{name}.toml"
            if path is None:
                copy.unlink(missing_ok=True)
            elif copy.exists() and copy.samefile(path):  # a rerun from the folder's own copy
                copies.append(copy)
            else:
                copies.append(Path(shutil.copyfile(path, copy)))
        return copies


__all__ = ["VEHICLE_PRESETS", "Settings", "Task", "UserFiles", "load_settings_file", "load_vehicle_file"]
