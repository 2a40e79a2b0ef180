"""The ordering claims of the thesis's chapter 9, checked against kinbi's measured cells.

Each claim compares two groups of cells (policies on tasks, at some K) by their pooled
successes / rollouts and the Wilson 95 % interval of each group:

* ``ahead`` (group A ahead of group B): **holds** where A's interval lies wholly above B's,
  **does not hold** where it lies wholly below, **undecided** where they overlap;
* ``similar`` (no policy apart from the others): **holds** where every pair of policies'
  intervals overlaps, **does not hold** where some pair is disjoint.

A claim with a cell kinbi has not measured reads **not measured**. The thesis's column
gives its own pooled mean of the same cells (table C.1 / C.2, 300 rollouts per cell), so
the direction it reported can be read beside kinbi's.
"""

from __future__ import annotations

from dataclasses import dataclass
from itertools import combinations

import kinbi.experiments.thesis_results as thesis
from kinbi.errors import ConfigError

POSE = ("actionflow", "noipa")
"""The per-pose token models."""
VECTOR = ("dp", "fm")
"""The models with one token per observation step."""
SIMPLE = ("lift", "handover_simple", "place_ball")
COMPLEX = ("hinged_bin", "quad_insert", "transport")
SMALL_K = (16, 64)
"""Section 9.2's small-K regime at the cpu preset's K (4, 16, 64): the K where the thesis's
gap shows (at K = 4 every policy is near 0 there)."""

HOLDS, FAILS, UNDECIDED, MISSING = "holds", "does not hold", "undecided", "not measured"


@dataclass(frozen=True)
class Group:
    """Cells pooled: ``policies`` on ``tasks``, at the given K (``None``: sanity's)."""

    policies: tuple[str, ...]
    tasks: tuple[str, ...]
    demos: tuple[int, ...] | None = None

    def label(self) -> str:
        from kinbi.learn.policies.registry import policy_kind

        return "+".join(policy_kind(p).short_label for p in self.policies)


@dataclass(frozen=True)
class Claim:
    """One sentence of chapter 9 and how it is checked (module doc)."""

    section: str
    text: str
    kind: str  # "ahead" or "similar"
    a: Group
    b: Group | None = None

    def __post_init__(self) -> None:
        if self.kind == "ahead" and self.b is None:
            raise ConfigError(f"claim {self.text!r}: an 'ahead' claim compares a with b")


CLAIMS = (
    Claim("9.1", "On the simple tasks (lift, handover_simple, place_ball) the four policies "
          "perform alike", "similar", Group(thesis.POLICIES, SIMPLE)),
    Claim("9.1", "DP and FM perform alike, averaged over all tasks", "similar",
          Group(VECTOR, thesis.SANITY_TASKS)),
    Claim("9.1", "pick_place: AF and noIPA ahead of DP and FM", "ahead",
          Group(POSE, ("pick_place",)), Group(VECTOR, ("pick_place",))),
    *(Claim("9.1", f"{t}: AF and noIPA clearly ahead of DP and FM", "ahead",
            Group(POSE, (t,)), Group(VECTOR, (t,))) for t in COMPLEX),
    Claim("9.1", "On the complex tasks noIPA slightly ahead of AF", "ahead",
          Group(("noipa",), COMPLEX), Group(("actionflow",), COMPLEX)),
    *(Claim("9.2", f"{t}, small K: AF and noIPA ahead of DP and FM", "ahead",
            Group(POSE, (t,), SMALL_K), Group(VECTOR, (t,), SMALL_K))
      for t in ("pick_place", "quad_insert")),
    Claim("9.2", "hinged_bin, small K: AF and noIPA ahead of DP and FM (by less: no "
          "physical coupling)", "ahead", Group(POSE, ("hinged_bin",), SMALL_K),
          Group(VECTOR, ("hinged_bin",), SMALL_K)),
    Claim("9.2", "quad_insert, K = 16: AF slightly ahead of noIPA", "ahead",
          Group(("actionflow",), ("quad_insert",), (16,)),
          Group(("noipa",), ("quad_insert",), (16,))),
)


Rows = tuple[dict[tuple, dict], dict[tuple, dict]]
"""The sanity and the sample-efficiency rows, each keyed (task, policy, demos, setup)."""


def _pool(rows: Rows, group: Group) -> tuple[int, int] | None:
    """(successes, rollouts) over the group's cells (sanity's where ``group.demos`` is
    None, else the sample-efficiency study's); None if one is missing."""
    wins = total = 0
    sanity, by_k = rows
    for task in group.tasks:
        for policy in group.policies:
            hits: list[dict | None]
            if group.demos is None:
                hits = [r for (t, p, _, s), r in sanity.items()
                        if t == task and p == policy and s == "train_task"]
            else:
                hits = [by_k.get((task, policy, k, "train_task")) for k in group.demos]
            found = [h for h in hits if h is not None]
            if not hits or len(found) < len(hits):
                return None
            wins += sum(h["successes"] for h in found)
            total += sum(h["rollouts"] for h in found)
    return wins, total


def _thesis_mean(group: Group) -> float | None:
    values: list[float | None] = []
    for task in group.tasks:
        for policy in group.policies:
            if group.demos is None:
                rate = thesis.SANITY.get(task, {}).get(policy)
                values.append(None if rate is None else rate.mean)
            else:
                table = thesis.SAMPLE_EFFICIENCY.get(task, {}).get(policy, {})
                values += [table[k].mean if k in table else None for k in group.demos]
    known = [v for v in values if v is not None]
    return None if not values or len(known) < len(values) else sum(known) / len(known)


def _interval(pooled: tuple[int, int]) -> tuple[float, float]:
    from kinbi.learn.evaluate import wilson_interval

    return wilson_interval(*pooled)


def verdict(claim: Claim, rows: Rows) -> tuple[str, str]:
    """(verdict, kinbi's evidence as text) of ``claim`` on ``rows``."""
    if claim.kind == "ahead":
        assert claim.b is not None  # an ahead claim has b (Claim.__post_init__)
        a, b = _pool(rows, claim.a), _pool(rows, claim.b)
        if a is None or b is None:
            return MISSING, ""
        (alo, ahi), (blo, bhi) = _interval(a), _interval(b)
        text = (f"{claim.a.label()} {a[0]}/{a[1]} [{alo:.2f}-{ahi:.2f}] vs "
                f"{claim.b.label()} {b[0]}/{b[1]} [{blo:.2f}-{bhi:.2f}]")
        if alo > bhi:
            return HOLDS, text
        if ahi < blo:
            return FAILS, text
        return UNDECIDED, text
    maybe = {p: _pool(rows, Group((p,), claim.a.tasks, claim.a.demos))
             for p in claim.a.policies}
    pooled = {p: v for p, v in maybe.items() if v is not None}
    if len(pooled) < len(maybe):
        return MISSING, ""
    intervals = {p: _interval(v) for p, v in pooled.items()}
    text = ", ".join(f"{Group((p,), ()).label()} {pooled[p][0]}/{pooled[p][1]}"
                     for p in claim.a.policies)
    apart = any(intervals[p][0] > intervals[q][1] or intervals[q][0] > intervals[p][1]
                for p, q in combinations(claim.a.policies, 2))
    return (FAILS if apart else HOLDS), text


def thesis_text(claim: Claim) -> str:
    """The thesis's pooled means of the claim's groups."""
    if claim.kind == "ahead":
        assert claim.b is not None  # an ahead claim has b (Claim.__post_init__)
        a, b = _thesis_mean(claim.a), _thesis_mean(claim.b)
        return "—" if a is None or b is None else f"{a:.2f} vs {b:.2f}"
    means = [_thesis_mean(Group((p,), claim.a.tasks, claim.a.demos))
             for p in claim.a.policies]
    return "—" if None in means else ", ".join(f"{m:.2f}" for m in means)


def _keyed(payload: dict | None) -> dict[tuple, dict]:
    """A study payload's results keyed (task, policy, demos, setup) (none for None)."""
    return {(r["task"], r["policy"], r["demos"], r["setup"]): r
            for r in (payload or {}).get("results", [])}


def claims_table(sanity: dict | None, sample_efficiency: dict | None) -> str:
    """Markdown: one row per claim of :data:`CLAIMS` with its verdict on the merged study
    payloads (either may be None)."""
    rows = (_keyed(sanity), _keyed(sample_efficiency))
    lines = ["| § | claim | thesis (pooled means) | kinbi (pooled, Wilson 95 %) | verdict |",
             "|---|---|---|---|---|"]
    for claim in CLAIMS:
        result, text = verdict(claim, rows)
        lines.append(f"| {claim.section} | {claim.text} | {thesis_text(claim)} | "
                     f"{text or '—'} | **{result}** |")
    return "\n".join(lines)
