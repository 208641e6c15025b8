"""Reported results of Yuan, Androwis & Zhou (Table 1, walking speeds of Sec. III-A) and condition names.

Host constants only (no JAX). `LEGS` (left, right) and `JOINTS` (hip, knee, ankle) order every leg and
joint axis of the metrics, records and figures (`mjx_gait.metrics` uses them). SI values are in % as
printed; ours are fractions.
"""

from __future__ import annotations

import dataclasses
import re

CITATION = (
    'Y. Yuan, G. Androwis and X. Zhou, "Gait Asymmetry from Unilateral Weakness and Improvement With Ankle '
    'Assistance: a Reinforcement Learning based Simulation Study" (MyoAssist, MuJoCo 3.4.0).'
)
LEGS = ("left", "right")
JOINTS = ("hip", "knee", "ankle")
REFERENCE_SPEED = 1.25  # m/s, the imitation reference gait


@dataclasses.dataclass(frozen=True, order=True)
class Condition:
    """A simulated condition: right-leg strength scale alpha (max isometric force x alpha) and exo on/off."""

    alpha: float
    exo: bool = False

    def __post_init__(self):
        # Round so that alphas from float32 arrays or arithmetic hash and compare like the literals.
        object.__setattr__(self, "alpha", round(float(self.alpha), 4))
        object.__setattr__(self, "exo", bool(self.exo))
        if not 0.0 < self.alpha <= 1.0:
            raise ValueError(f"alpha must be in (0, 1], got {self.alpha}")

    @property
    def label(self) -> str:
        """Machine-friendly name, e.g. "alpha=0.50+exo"; `Condition.parse` inverts it."""
        return f"alpha={self.alpha:.2f}" + ("+exo" if self.exo else "")

    @property
    def paper_label(self) -> str:
        """The paper's row name, e.g. "50% strength + Exo (alpha=0.5)"."""
        pct = f"{100 * self.alpha:g}% strength"
        return f"{pct}{' + Exo' if self.exo else ''} (alpha={self.alpha:g})"

    @property
    def short_label(self) -> str:
        """Figure legend name as in the paper's Fig. 4: "50%" or "50%+Exo"."""
        return f"{100 * self.alpha:g}%" + ("+Exo" if self.exo else "")

    @classmethod
    def parse(cls, label: str) -> Condition:
        match = re.fullmatch(r"alpha=([0-9.]+)(\+exo)?", label.strip())
        if match is None:
            raise ValueError(f"not a condition label: {label!r} (expected e.g. 'alpha=0.50+exo')")
        return cls(float(match.group(1)), match.group(2) is not None)

    def __str__(self) -> str:
        return self.label


@dataclasses.dataclass(frozen=True)
class Table1Row:
    """One row of the paper's Table 1. Legs (left, right); joints (hip, knee, ankle)."""

    peak_force_mean: tuple[float, float]  # N
    peak_force_sd: tuple[float, float]  # N, across gait cycles
    toe_off_pct: tuple[float, float]  # % of the gait cycle
    si_pct: tuple[float, float, float]  # ROM symmetry index, %
    r: tuple[float, float, float]  # Pearson r of the left/right stance curves


CONDITIONS = (
    Condition(1.0),
    Condition(0.75),
    Condition(0.5),
    Condition(0.25),
    Condition(0.5, exo=True),
)

TABLE1: dict[Condition, Table1Row] = {
    Condition(1.0): Table1Row(
        (1319.1, 1422.4), (90.3, 89.3), (57, 55), (-4.9, -9.7, +6.4), (0.993, 0.988, 0.974)
    ),
    Condition(0.75): Table1Row(
        (1755.7, 1165.4), (112.1, 78.6), (62, 55), (+0.2, -19.8, -12.9), (0.996, 0.957, 0.961)
    ),
    Condition(0.5): Table1Row(
        (1681.6, 1053.3), (130.5, 90.5), (60, 53), (-7.0, +22.7, -25.8), (0.992, 0.914, 0.948)
    ),
    Condition(0.25): Table1Row(
        (1688.8, 1002.0), (93.3, 88.4), (61, 53), (+7.1, +29.6, -47.1), (0.949, 0.841, 0.889)
    ),
    Condition(0.5, exo=True): Table1Row(
        (1686.3, 878.6), (117.0, 132.8), (60, 54), (+4.1, -12.0, -18.5), (0.977, 0.914, 0.966)
    ),
}

# Mean steady-state walking speed, m/s (Sec. III-A); not reported for the exo condition.
WALKING_SPEED: dict[Condition, float] = {
    Condition(1.0): 1.07,
    Condition(0.75): 1.05,
    Condition(0.5): 0.99,
    Condition(0.25): 0.85,
}

__all__ = [
    "CITATION",
    "CONDITIONS",
    "JOINTS",
    "LEGS",
    "REFERENCE_SPEED",
    "TABLE1",
    "WALKING_SPEED",
    "Condition",
    "Table1Row",
]
