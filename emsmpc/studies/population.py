"""Generated subjects: body mass and height drawn by sex within ranges, with a seed.

    from emsmpc.studies.population import generate_population
    people = generate_population({"seed": 1, "female": {"count": 10,
                                  "body_mass_kg": [45, 90], "height_m": [1.5, 1.8]}})

Per sex, ``count`` subjects with mass (kg) and height (m) drawn independently and
uniformly in [min, max], and optionally the stimulated share of T_max of every muscle
group (``fes_fraction``, (0, 1]) in its range; the segments follow from mass and height
(de Leva 1996, :class:`~emsmpc.models.subject.Subject`). Each sex has its own random
stream (``numpy.random.default_rng([seed, k])``, k the sex's place in
:data:`POPULATION_SEXES`), so adding men does not change the women. Values are rounded
(mass to 0.1 kg, height to 1 mm, fractions to 0.001) so that tables and cell hashes read
the same on every machine. Names are ``f01``, ``f02``, ... and ``m01``, ....
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from emsmpc.checks import integer, number
from emsmpc.errors import ConfigError
from emsmpc.models.subject import MAX_BODY_MASS_KG, MAX_HEIGHT_M, Subject

#: The sexes a population table may have, in stream order.
POPULATION_SEXES: tuple[str, ...] = ("female", "male")
#: Keys of a population table and of each sex's table.
POPULATION_KEYS: tuple[str, ...] = ("seed", *POPULATION_SEXES)
GROUP_KEYS: tuple[str, ...] = ("count", "body_mass_kg", "height_m", "fes_fraction")
#: At most this many subjects per sex.
MAX_COUNT = 10_000
#: Ranges: key -> (unit, upper bound, rounding digits).
_RANGES: dict[str, tuple[str, float, int]] = {
    "body_mass_kg": ("kg", MAX_BODY_MASS_KG, 1),
    "height_m": ("m", MAX_HEIGHT_M, 3),
    "fes_fraction": ("", 1.0, 3),
}


@dataclass(frozen=True)
class GeneratedSubject:
    """One drawn subject: name, sex, mass kg, height m, fes_fraction (None: default)."""

    name: str
    sex: str
    mass: float
    height: float
    fes_fraction: float | None = None

    def subject(self) -> Subject:
        """The :class:`Subject` (de Leva segments scaled to mass and height)."""
        muscles = {"all": {"fes_fraction": self.fes_fraction}} if self.fes_fraction else {}
        return Subject(mass=self.mass, height=self.height, sex=self.sex, name=self.name,
                       muscles=muscles, source=f"generated subject {self.name}")


def _range(value: object, field: str) -> tuple[float, float]:
    unit, upper, _ = _RANGES[field.rsplit(".", 1)[-1]]
    if not (isinstance(value, (list, tuple)) and len(value) == 2):
        raise ConfigError(f"{field} must be [min, max] in (0, {upper:g}]"
                          f"{f' {unit}' if unit else ''}, got {value!r}")
    lo, hi = (number(v, field, unit, low=0.0, high=upper) for v in value)
    if lo > hi:
        raise ConfigError(f"{field} must be [min, max] with min <= max, got {list(value)!r}")
    return lo, hi


def checked_table(value: object, field: str, allowed: Sequence[str] | None = None,
                  fail: Callable[[str], Exception] = ConfigError) -> Mapping[str, Any]:
    """value as a table (a TOML table: a mapping) whose keys are all in ``allowed`` (any
    keys when None); otherwise raises ``fail(message)``, the message naming ``field``,
    the value or key, and what is allowed."""
    if not isinstance(value, Mapping):
        raise fail(f"{field} must be a table, got {value!r}")
    if allowed is not None:
        for key in value:
            if key not in allowed:
                raise fail(f"{field}.{key} is not a known key; allowed: {', '.join(allowed)}")
    return value


def generate_population(table: Mapping[str, Any], field: str = "population"
                        ) -> tuple[GeneratedSubject, ...]:
    """The subjects of a population table (module docstring), female first.

    Args:
        table: ``{"seed": int, "female": {...}, "male": {...}}``, each sex's table with
            ``count`` (int >= 1), ``body_mass_kg`` and ``height_m`` ([min, max], kg and
            m), optionally ``fes_fraction`` ([min, max] in (0, 1]).
        field: the table's name in messages (e.g. "subjects.generated").

    Raises:
        ConfigError: naming the key, the value and what is allowed.
    """
    checked_table(table, field, POPULATION_KEYS)
    seed = integer(table.get("seed", 0), f"{field}.seed", low=0)
    groups = [s for s in POPULATION_SEXES if s in table]
    if not groups:
        raise ConfigError(f"{field} needs at least one of {list(POPULATION_SEXES)} tables "
                          "(count, body_mass_kg, height_m)")
    out: list[GeneratedSubject] = []
    for sex in groups:
        prefix = f"{field}.{sex}"
        spec = checked_table(table[sex], prefix, GROUP_KEYS)
        for key in ("count", "body_mass_kg", "height_m"):
            if key not in spec:
                raise ConfigError(f"{prefix}.{key} is missing (required)")
        count = integer(spec["count"], f"{prefix}.count", low=1, high=MAX_COUNT)
        ranges = {k: _range(spec[k], f"{prefix}.{k}") for k in _RANGES if k in spec}
        rng = np.random.default_rng([seed, POPULATION_SEXES.index(sex)])
        draws = {k: rng.uniform(lo, hi, count) for k, (lo, hi) in ranges.items()}
        width = max(2, len(str(count)))
        for i in range(count):
            val = {k: round(float(draws[k][i]), _RANGES[k][2]) for k in draws}
            person = GeneratedSubject(
                name=f"{sex[0]}{i + 1:0{width}d}", sex=sex, mass=val["body_mass_kg"],
                height=val["height_m"], fes_fraction=val.get("fes_fraction"))
            try:
                person.subject()  # what the subject model rejects, rejected here
            except ConfigError as exc:
                raise ConfigError(f"{prefix}: subject {person.name} ({person.mass:g} kg, "
                                  f"{person.height:g} m): {exc}") from None
            out.append(person)
    return tuple(out)
