"""Findings: claims of the paper as predicates on measured numbers, with computed verdicts.

A claim compares two runs of a sweep on one metric (car AP in percent points, or mean depth
error in centimetres): "a above b", "a below b" (by more than `margin`) or "a within `margin`
of b". Its verdict comes from the differences a - b, one per training seed, and their
uncertainty h, the larger of

- the seed spread: the sample standard deviation of the differences over seeds (0 with one
  seed), and
- the frames' spread: the half-width of the 95 % paired bootstrap interval of the difference
  (`gsf_eval.bootstrap`: the two runs' APs on the same resamples of the same frames), averaged
  over seeds (AP only).

With D the mean difference: "above" is reproduced when D - h > margin, not reproduced when
D + h < margin; "below" mirrors it; "within" is reproduced when |D| + h <= margin and not
reproduced when |D| - h > margin. Anything else is inconclusive: the data cannot tell.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any, Literal, get_args

import numpy as np

from gsf_eval.bootstrap import percentile_interval
from gsf_eval.settings import CONFIDENCE

Relation = Literal["above", "below", "within"]
Metric = Literal["ap", "depth_error"]
Verdict = Literal["reproduced", "not reproduced", "inconclusive"]
RELATIONS: tuple[Relation, ...] = get_args(Relation)
METRICS: tuple[Metric, ...] = get_args(Metric)
UNITS = {"ap": "AP points", "depth_error": "cm"}


@dataclass(frozen=True)
class Claim:
    """A claim about runs `a` and `b`. text: how the paper puts it; paper: its numbers."""

    text: str
    relation: Relation
    a: str
    b: str
    margin: float = 0.0
    metric: Metric = "ap"
    paper: str = ""

    @staticmethod
    def from_table(table: Mapping[str, Any], where: str, runs: Sequence[str]) -> Claim:
        """A claim from a sweep's [[findings]] table; ValueError naming `where` and the key
        for an unknown relation or metric, a run the sweep lacks, or a negative margin."""
        known = {"text", "relation", "a", "b", "margin", "metric", "paper"}
        unknown = sorted(set(table) - known)
        if unknown or not {"text", "relation", "a", "b"} <= set(table):
            raise ValueError(
                f"{where}: expected keys text, relation, a, b and optionally margin, metric, "
                f"paper; got {sorted(table)}"
            )
        claim = Claim(
            text=str(table["text"]),
            relation=table["relation"],
            a=str(table["a"]),
            b=str(table["b"]),
            margin=float(table.get("margin", 0.0)),
            metric=table.get("metric", "ap"),
            paper=str(table.get("paper", "")),
        )
        if claim.relation not in RELATIONS:
            raise ValueError(f"{where}.relation: {claim.relation!r}; expected one of {RELATIONS}")
        if claim.metric not in METRICS:
            raise ValueError(f"{where}.metric: {claim.metric!r}; expected one of {METRICS}")
        for key in ("a", "b"):
            if getattr(claim, key) not in runs:
                raise ValueError(f"{where}.{key}: {getattr(claim, key)!r} is not a run ({runs})")
        if not (math.isfinite(claim.margin) and claim.margin >= 0):
            raise ValueError(f"{where}.margin: expected a number >= 0, got {claim.margin}")
        return claim


@dataclass(frozen=True)
class RunSeed:
    """One run at one seed: its metric values (AP in percent, depth error in cm; None when
    undefined), its headline bootstrap APs (fractions) and the digest of the frames they
    resampled (None without bootstrap)."""

    ap: float | None
    depth_error: float | None
    ap_samples: np.ndarray | None = None
    frames_digest: str = ""


@dataclass(frozen=True)
class Finding:
    """A claim's verdict: the mean difference a - b over `seeds`, its uncertainty h (seed
    spread and frames' spread, see the module docstring) and each seed's difference."""

    claim: Claim
    verdict: Verdict
    difference: float | None
    uncertainty: float | None
    seed_spread: float | None
    frames_spread: float | None
    per_seed: tuple[float, ...]

    def describe(self) -> str:
        """e.g. "-3.1 ± 4.2 AP points over 3 seeds"; one seed says that h is the frames'
        spread alone (the seeds' is unknown, and often the larger)."""
        if self.difference is None or self.uncertainty is None:
            return "no seed measured both runs"
        seeds = len(self.per_seed)
        if seeds == 1:
            return (
                f"{self.difference:+.1f} ± {self.uncertainty:.1f} {UNITS[self.claim.metric]} "
                "over 1 seed (its spread over seeds unknown)"
            )
        return (
            f"{self.difference:+.1f} ± {self.uncertainty:.1f} {UNITS[self.claim.metric]} over "
            f"{seeds} seeds"
        )


def judge(claim: Claim, results: Mapping[str, Mapping[int, RunSeed]]) -> Finding:
    """The finding of `claim` from results[run][seed]."""
    a, b = results.get(claim.a, {}), results.get(claim.b, {})
    seeds = sorted(set(a) & set(b))
    differences, halves = [], []
    for seed in seeds:
        va, vb = getattr(a[seed], claim.metric), getattr(b[seed], claim.metric)
        if va is None or vb is None:
            continue
        differences.append(va - vb)
        half = _paired_half_width(a[seed], b[seed]) if claim.metric == "ap" else None
        if half is not None:
            halves.append(half)
    if not differences:
        return Finding(claim, "inconclusive", None, None, None, None, ())
    mean = float(np.mean(differences))
    seed_spread = float(np.std(differences, ddof=1)) if len(differences) > 1 else 0.0
    frames_spread = float(np.mean(halves)) if halves else None
    h = max(seed_spread, frames_spread or 0.0)
    return Finding(
        claim, _verdict(claim, mean, h), mean, h, seed_spread, frames_spread, tuple(differences)
    )


def _paired_half_width(a: RunSeed, b: RunSeed) -> float | None:
    """Half the 95 % interval (AP points) of a's AP minus b's over the same resamples."""
    if a.ap_samples is None or b.ap_samples is None or a.frames_digest != b.frames_digest:
        return None
    if len(a.ap_samples) != len(b.ap_samples):
        return None
    bounds = percentile_interval(100 * (a.ap_samples - b.ap_samples), CONFIDENCE)
    return None if bounds is None else (bounds[1] - bounds[0]) / 2


def _verdict(claim: Claim, d: float, h: float) -> Verdict:
    m = claim.margin
    if claim.relation == "above":
        return "reproduced" if d - h > m else "not reproduced" if d + h < m else "inconclusive"
    if claim.relation == "below":
        return "reproduced" if d + h < -m else "not reproduced" if d - h > -m else "inconclusive"
    if abs(d) + h <= m:
        return "reproduced"
    return "not reproduced" if abs(d) - h > m else "inconclusive"


def findings_table(findings: Sequence[Finding]) -> str:
    """The findings as a markdown table: claim, paper, measured difference, verdict."""
    lines = [
        "| paper's claim | paper | predicate | here: a - b (mean ± h) | per seed | verdict |",
        "|---|---|---|---|---|---|",
    ]
    for f in findings:
        c = f.claim
        predicate = {
            "above": f"{c.a} - {c.b} > {c.margin:g}",
            "below": f"{c.a} - {c.b} < {-c.margin if c.margin else 0:g}",
            "within": f"\\|{c.a} - {c.b}\\| <= {c.margin:g}",
        }[c.relation]
        seeds = " / ".join(f"{d:+.1f}" for d in f.per_seed) or "-"
        lines.append(
            f"| {c.text} | {c.paper or '-'} | {predicate} ({UNITS[c.metric]}) | "
            f"{f.describe()} | {seeds} | **{f.verdict}** |"
        )
    return "\n".join(lines) + "\n"
