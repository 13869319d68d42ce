"""Computed verdicts of the paper's claims (gsf_eval.findings)."""

from __future__ import annotations

import numpy as np
import pytest

from gsf_eval.findings import Claim, RunSeed, judge


def _results(a: list[float], b: list[float]) -> dict[str, dict[int, RunSeed]]:
    return {
        "a": {s: RunSeed(ap=v, depth_error=None) for s, v in enumerate(a)},
        "b": {s: RunSeed(ap=v, depth_error=None) for s, v in enumerate(b)},
    }


@pytest.mark.parametrize(
    ("relation", "margin", "a", "b", "verdict"),
    [
        ("above", 0.0, [80, 82, 81], [70, 71, 69], "reproduced"),
        ("above", 0.0, [60, 61, 59], [70, 71, 69], "not reproduced"),
        ("above", 0.0, [70, 80, 60], [70, 70, 70], "inconclusive"),  # seed spread 10
        ("above", 15.0, [80, 82, 81], [70, 71, 69], "not reproduced"),  # 11 +- 1 < 15
        ("below", 0.0, [55, 56, 57], [80, 80, 80], "reproduced"),
        ("within", 3.0, [91, 91.5, 90.5], [91, 91, 91], "reproduced"),
        ("within", 3.0, [80, 81, 79], [95, 95, 95], "not reproduced"),
        ("within", 3.0, [90, 96, 84], [91, 91, 91], "inconclusive"),
    ],
)
def test_verdicts_follow_the_difference_and_its_seed_spread(
    relation: str, margin: float, a: list[float], b: list[float], verdict: str
) -> None:
    claim = Claim("claim", relation, "a", "b", margin)  # type: ignore[arg-type]
    finding = judge(claim, _results(a, b))
    assert finding.verdict == verdict, finding
    assert finding.difference == pytest.approx(np.mean(a) - np.mean(b))
    assert len(finding.per_seed) == 3


def _seed(ap: float, samples: np.ndarray, digest: str) -> RunSeed:
    return RunSeed(ap=ap, depth_error=None, ap_samples=samples, frames_digest=digest)


def test_the_frames_spread_alone_can_make_a_gap_inconclusive() -> None:
    """One seed: no seed spread, but a wide paired bootstrap interval of the difference."""
    rng = np.random.default_rng(0)
    noisy = rng.normal(0.0, 0.1, 1000)
    a = {0: _seed(75.0, 0.75 + noisy, "x")}
    b = {0: _seed(70.0, np.full(1000, 0.70), "x")}
    finding = judge(Claim("a above b", "above", "a", "b"), {"a": a, "b": b})
    assert finding.seed_spread == 0.0 and finding.frames_spread == pytest.approx(19.6, abs=1.5)
    assert finding.verdict == "inconclusive"
    # the same resamples differing little: the gap stands
    close = {
        0: RunSeed(ap=75.0, depth_error=None, ap_samples=0.75 + noisy / 100, frames_digest="x")
    }
    standing = judge(Claim("t", "above", "a", "b"), {"a": close, "b": b})
    assert standing.verdict == "reproduced"
    assert standing.describe().endswith("over 1 seed (its spread over seeds unknown)")
    # resamples of other frames do not pair: no frames spread from them
    other = {
        0: RunSeed(ap=70.0, depth_error=None, ap_samples=np.full(1000, 0.7), frames_digest="y")
    }
    assert judge(Claim("t", "above", "a", "b"), {"a": a, "b": other}).frames_spread is None


def test_depth_error_claims_and_missing_runs() -> None:
    results = {
        "multi": {0: RunSeed(ap=None, depth_error=55.0), 1: RunSeed(ap=None, depth_error=57.0)},
        "mono": {0: RunSeed(ap=None, depth_error=62.0), 1: RunSeed(ap=None, depth_error=63.0)},
    }
    claim = Claim("multiview lowers depth error", "below", "multi", "mono", metric="depth_error")
    assert judge(claim, results).verdict == "reproduced"
    finding = judge(Claim("t", "above", "multi", "absent"), results)
    assert finding.verdict == "inconclusive" and finding.difference is None
    assert "no seed" in finding.describe()


@pytest.mark.parametrize(
    ("table", "message"),
    [
        ({"text": "t", "relation": "beyond", "a": "x", "b": "y"}, "relation"),
        ({"text": "t", "relation": "above", "a": "x", "b": "nope"}, "is not a run"),
        ({"text": "t", "relation": "above", "a": "x", "b": "y", "margin": -1}, "margin"),
        ({"text": "t", "relation": "above", "a": "x"}, "expected keys"),
        ({"text": "t", "relation": "above", "a": "x", "b": "y", "metric": "mAP"}, "metric"),
    ],
)
def test_bad_claims_name_the_key(table: dict[str, object], message: str) -> None:
    with pytest.raises(ValueError, match=message):
        Claim.from_table(table, "sweep.toml: findings[0]", ["x", "y"])
