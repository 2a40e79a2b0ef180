"""The chapter-9 claims are decided by the Wilson intervals of pooled cells: apart in the
claimed direction holds, apart the other way does not, overlapping is undecided."""

import pytest

from kinbi.errors import ConfigError
from kinbi.experiments.claims import (
    CLAIMS,
    FAILS,
    HOLDS,
    MISSING,
    UNDECIDED,
    Claim,
    Group,
    claims_table,
    verdict,
)


def _payload(rates: dict[tuple[str, str, int], tuple[int, int]]) -> dict:
    return {"results": [{"task": t, "policy": p, "demos": k, "setup": "train_task",
                         "successes": s, "rollouts": n} for (t, p, k), (s, n) in rates.items()]}


def _rows(sanity: dict, by_k: dict | None = None):
    def index(payload):
        return {(r["task"], r["policy"], r["demos"], r["setup"]): r
                for r in payload["results"]}
    return index(sanity), index(by_k or {"results": []})


def _claim(prefix: str):
    return next(c for c in CLAIMS if c.text.startswith(prefix))


def test_ahead_holds_fails_or_is_undecided_by_the_intervals():
    claim = _claim("pick_place: AF and noIPA")
    cases = {HOLDS: ((18, 20), (2, 20)), FAILS: ((1, 20), (19, 20)),
             UNDECIDED: ((10, 20), (9, 20))}
    for expected, (pose, vector) in cases.items():
        rates = {("pick_place", p, 100): pose for p in ("actionflow", "noipa")}
        rates |= {("pick_place", p, 100): vector for p in ("dp", "fm")}
        result, text = verdict(claim, _rows(_payload(rates)))
        assert result == expected, (expected, text)
    rates.pop(("pick_place", "dp", 100))
    assert verdict(claim, _rows(_payload(rates)))[0] == MISSING


def test_an_ahead_claim_without_its_second_group_is_refused():
    with pytest.raises(ConfigError, match="compares a with b"):
        Claim("9.1", "AF ahead", "ahead", Group(("actionflow",), ("lift",)))
    assert Claim("9.1", "alike", "similar", Group(("dp", "fm"), ("lift",))).b is None


def test_similar_fails_when_one_policy_stands_apart():
    claim = _claim("On the simple tasks")
    tasks = ("lift", "handover_simple", "place_ball")
    alike = {(t, p, 100): (18, 20) for t in tasks for p in ("dp", "fm", "noipa", "actionflow")}
    assert verdict(claim, _rows(_payload(alike)))[0] == HOLDS
    apart = alike | {(t, "dp", 100): (2, 20) for t in tasks}
    assert verdict(claim, _rows(_payload(apart)))[0] == FAILS


def test_small_k_claims_read_the_sample_efficiency_rows_only():
    claim = _claim("quad_insert, K = 16")
    by_k = _payload({("quad_insert", "actionflow", 16): (15, 20),
                     ("quad_insert", "noipa", 16): (1, 20)})
    sanity = _payload({("quad_insert", "actionflow", 100): (0, 20),
                       ("quad_insert", "noipa", 100): (20, 20)})
    assert verdict(claim, _rows(sanity, by_k))[0] == HOLDS
    assert verdict(claim, _rows(by_k, sanity))[0] == MISSING
    table = claims_table(sanity, by_k)
    assert table.count("\n") == len(CLAIMS) + 1 and "**holds**" in table
