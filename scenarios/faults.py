"""Faults injected into a closed-loop run: what a deployed controller meets besides its nominal world.

A `Faults` instance comes from a scenario file's `[faults]` table, from `--fault NAME` (a preset of
`PRESETS`) or `--fault KEY=VALUE` on the command line; `scenarios.closed_loop.run_closed_loop` applies it
and records it in the summary (`faults`). The fields, each off by default:

* `road_mu` / `mu_estimate`: the plant's friction and the controller's belief of it (the prediction model's
  mu); the presets `mu-overestimate` (believes 1.0 on a 0.5 road) and `mu-underestimate` (the reverse);
* `reveal_delay_s`: every obstacle reaches the controller this much later than its reveal;
* `dropout_s`: after its first control step, a revealed obstacle is unseen for this long, then back;
* `actuator_delay_s`: extra dead time of both actuator commands (a FIFO at the plant rate);
* `steer_rate_scale`: the plant's steering actuator rate limit scaled (0.5: halved);
* `state_noise`: Gaussian noise on the state estimate, seeded by the run's seed: position 0.1 m, yaw 0.5 deg,
  speeds 0.2 m/s;
* `overrun_at_reveal`: the first control step after the reveal overruns its period: the previous plan's next
  input is applied for that period instead of the new one.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field, fields
from typing import Any

#: Standard deviations of `state_noise`: X, Y [m], yaw [rad], vx, vy [m/s].
NOISE_STD = {"x_m": 0.1, "y_m": 0.1, "psi_rad": math.radians(0.5), "vx_mps": 0.2, "vy_mps": 0.2}


@dataclass(frozen=True)
class Faults:
    road_mu: float | None = None
    mu_estimate: float | None = None
    reveal_delay_s: float = 0.0
    dropout_s: float = 0.0
    actuator_delay_s: float = 0.0
    steer_rate_scale: float = 1.0
    state_noise: bool = False
    overrun_at_reveal: bool = False
    #: the fields a --fault KEY=VALUE set, nominal values too: `changes` applies them over a scenario
    #: file's [faults] (actuator_delay_s=0 switches the file's delay off)
    given: frozenset[str] = field(default=frozenset(), compare=False, repr=False)

    def __post_init__(self) -> None:
        def bad(name: str, rule: str) -> ValueError:
            return ValueError(f"faults.{name} = {getattr(self, name)!r}: must be {rule}")

        for name in ("road_mu", "mu_estimate"):
            value = getattr(self, name)
            if value is not None and not (_number(value) and 0.05 <= value <= 2.0):
                raise bad(name, "a friction coefficient in [0.05, 2]")
        for name in ("reveal_delay_s", "dropout_s", "actuator_delay_s"):
            value = getattr(self, name)
            if not (_number(value) and 0.0 <= value <= 2.0):
                raise bad(name, "a time in [0, 2] s")
        if not (_number(self.steer_rate_scale) and 0.05 <= self.steer_rate_scale <= 1.0):
            raise bad("steer_rate_scale", "in [0.05, 1]")
        for name in ("state_noise", "overrun_at_reveal"):
            if not isinstance(getattr(self, name), bool):
                raise bad(name, "true or false")

    @property
    def active(self) -> dict[str, Any]:
        """The fields that differ from the nominal (no fault) value."""
        nominal = Faults()
        return {name: getattr(self, name) for name in FIELDS if getattr(self, name) != getattr(nominal, name)}

    @property
    def changes(self) -> dict[str, Any]:
        """What these faults change when merged over a scenario's own: the active fields and those given."""
        active = self.active
        return {name: getattr(self, name) for name in FIELDS if name in active or name in self.given}

    def merged(self, **changes: Any) -> Faults:
        return dataclasses.replace(self, **changes)

    @classmethod
    def from_dict(cls, data: dict[str, Any], where: str = "faults") -> Faults:
        known = set(FIELDS)
        unknown = set(data) - known
        if unknown:
            raise ValueError(f"{where}: unknown fault(s) {sorted(unknown)}; known: {sorted(known)}")
        return cls(**{k: float(v) if isinstance(v, int) and not isinstance(v, bool) else v
                      for k, v in data.items()})

    @classmethod
    def parse(cls, items: list[str] | None) -> Faults:
        """`--fault` values: preset names of `PRESETS` and KEY=VALUE pairs (VALUE a number or true/false)."""
        faults = cls()
        for item in items or []:
            key, sep, value = item.partition("=")
            if not sep:
                if key not in PRESETS:
                    raise ValueError(f"--fault {item!r}: not a preset ({', '.join(PRESETS)}) nor KEY=VALUE")
                faults = faults.merged(**PRESETS[key].active)
                continue
            text = value.strip().lower()
            parsed: Any = text == "true" if text in ("true", "false") else _float(key, value)
            key = key.strip()
            faults = faults.merged(**{key: getattr(cls.from_dict({key: parsed}, where="--fault"), key)},
                                   given=faults.given | {key})
        return faults


#: the fault fields (not `given`)
FIELDS = tuple(f.name for f in fields(Faults) if f.name != "given")


def _number(value: Any) -> bool:
    return isinstance(value, int | float) and not isinstance(value, bool) and math.isfinite(value)


def _float(key: str, value: str) -> float:
    try:
        return float(value)
    except ValueError as err:
        raise ValueError(f"--fault {key}={value!r}: not a number nor true/false") from err


#: The fault campaign's faults (RELIABILITY.md), by name.
PRESETS: dict[str, Faults] = {
    "mu-overestimate": Faults(road_mu=0.5, mu_estimate=1.0),
    "mu-underestimate": Faults(road_mu=1.0, mu_estimate=0.5),
    "dropout": Faults(dropout_s=0.2),
    "late-reveal": Faults(reveal_delay_s=0.15),
    "actuator-delay": Faults(actuator_delay_s=0.1),
    "slow-steering": Faults(steer_rate_scale=0.5),
    "state-noise": Faults(state_noise=True),
    "overrun": Faults(overrun_at_reveal=True),
}
