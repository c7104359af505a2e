"""Pareto fronts and regret on hand-made points with known answers."""

from __future__ import annotations

import math

import pytest
from hypothesis import given
from hypothesis import strategies as st
from mpctune.sweep import pareto

# A front on the hyperbola e·Δu = 4: (Δu, e) = (1, 4), (2, 2), (4, 1). In log-log it is
# a straight line, so along it e_F(Δu) = 4/Δu and Δu_F(e) = 4/e exactly.
FE = [4.0, 2.0, 1.0]
FDU = [1.0, 2.0, 4.0]


def test_front_indices_drops_dominated_and_duplicates():
    e = [4.0, 2.0, 1.0, 3.0, 2.0, 5.0, math.nan]
    du = [1.0, 2.0, 4.0, 3.0, 2.0, 0.5, 0.1]
    # (3, 3) is dominated by (2, 2); the second (2, 2) duplicates the first; NaN ignored
    assert pareto.front_indices(e, du) == [5, 0, 1, 2]


def test_front_indices_equal_in_one_coordinate():
    # (2, 2) dominates (2, 3): equal e, smaller Δu
    assert pareto.front_indices([2.0, 2.0], [3.0, 2.0]) == [1]


@pytest.mark.parametrize(
    ("e", "du"),
    [(2.0, 2.0), (4.0, 1.0), (1.0, 4.0), (3.0, 1.5), (1.5, 1.5), (1.2, 3.0), (2.5, 2.5)],
)
def test_regret_inside_the_front_follows_the_hyperbola(e, du):
    r = pareto.regret(FE, FDU, e, du)
    assert r["e_front"] == pytest.approx(4.0 / du)
    assert r["du_front"] == pytest.approx(4.0 / e)
    assert r["e_regret"] == pytest.approx(e * du / 4.0 - 1.0)
    assert r["du_regret"] == pytest.approx(e * du / 4.0 - 1.0)
    assert not r["e_clamped"] and not r["du_clamped"]


def test_regret_on_the_front_is_zero_and_beyond_is_negative():
    for e, du in zip(FE, FDU, strict=True):  # exactly 0 at the front's own points
        r = pareto.regret(FE, FDU, e, du)
        assert r["e_regret"] == 0.0 and r["du_regret"] == 0.0
    # midway in log between (1, 4) and (2, 2): e_F(√2) = 2√2; 1.5 × it → +50 %
    r = pareto.regret(FE, FDU, 1.5 * 2 * math.sqrt(2), math.sqrt(2))
    assert r["e_regret"] == pytest.approx(0.5)
    r = pareto.regret(FE, FDU, 1.0, 2.0)  # half the front's error at Δu = 2
    assert r["e_regret"] == pytest.approx(-0.5)
    assert r["du_regret"] == pytest.approx(-0.5)


def test_regret_beyond_the_high_ends_is_exact():
    # Δu = 8 > 4: every fixed point qualifies, e_F = min e = 1 (not flagged)
    r = pareto.regret(FE, FDU, 0.5, 8.0)
    assert r["e_front"] == 1.0 and r["e_regret"] == pytest.approx(-0.5)
    assert not r["e_clamped"]
    # but e = 0.5 is below the front's smallest e: Δu relative to the end point (4), flagged
    assert r["du_front"] == 4.0 and r["du_regret"] == pytest.approx(1.0)
    assert r["du_clamped"]


def test_regret_below_the_low_ends_uses_the_end_point_and_flags():
    # Δu = 0.5 < 1: no fixed point qualifies; relative to (1, 4), flagged
    r = pareto.regret(FE, FDU, 8.0, 0.5)
    assert r["e_front"] == 4.0 and r["e_regret"] == pytest.approx(1.0)
    assert r["e_clamped"]
    # e = 8 > 4: every fixed point qualifies, Δu_F = min Δu = 1, exact
    assert r["du_front"] == 1.0 and r["du_regret"] == pytest.approx(-0.5)
    assert not r["du_clamped"]


def test_single_point_front():
    r = pareto.regret([2.0], [3.0], 4.0, 6.0)
    assert r["e_regret"] == pytest.approx(1.0) and r["du_regret"] == pytest.approx(1.0)
    assert not r["e_clamped"] and not r["du_clamped"]


def test_regret_rejects_a_dominated_front_and_non_positive_values():
    with pytest.raises(ValueError, match="non-dominated"):
        pareto.regret([4.0, 5.0], [1.0, 2.0], 1.0, 1.0)
    with pytest.raises(ValueError, match="front_e"):
        pareto.regret([0.0, 1.0], [1.0, 2.0], 1.0, 1.0)
    with pytest.raises(ValueError, match="front_e"):
        pareto.regret([], [], 1.0, 1.0)


def _rows(scenario, setting, kind, qy, es, dus, status="ok"):
    return [
        {
            "scenario": scenario,
            "setting": setting,
            "kind": kind,
            "qy": qy,
            "status": status,
            "rms_pos_mm": e,
            "rms_du": du,
            "seed": i,
        }
        for i, (e, du) in enumerate(zip(es, dus, strict=True))
    ]


def _suite_rows():
    rows = []
    # scenario A: the hyperbola front, c = 0.1, 1, 10; a dominated fixed c = 100
    pts_a = {0.1: (4.0, 1.0), 1.0: (2.0, 2.0), 10.0: (1.0, 4.0), 100.0: (3.0, 5.0)}
    for c, (e, du) in pts_a.items():
        # three seeds with the median (e, du): values ×0.5, ×1, ×3
        rows += _rows("A", f"fixed-{c}", "fixed", c, [e, 0.5 * e, 3 * e], [du, 3 * du, 0.5 * du])
    rows += _rows("A", "tuned", "tuned", 1.0, [3.0, 3.0, 3.0], [3.0, 3.0, 3.0])
    # scenario B: the best fixed is c = 0.1 (e = 1); c = 1 twice as bad, c = 10 4x
    pts_b = {0.1: (1.0, 1.0), 1.0: (2.0, 0.5), 10.0: (4.0, 0.25), 100.0: (8.0, 0.2)}
    for c, (e, du) in pts_b.items():
        rows += _rows("B", f"fixed-{c}", "fixed", c, [e] * 3, [du] * 3)
    rows += _rows("B", "tuned", "tuned", 1.0, [1.0] * 3, [0.5] * 3)
    return rows


def test_medians_over_seeds_and_failed_runs():
    rows = _rows("A", "x", "fixed", 1.0, [1.0, 5.0, 2.0], [3.0, 1.0, 2.0])
    rows += _rows("A", "y", "fixed", 2.0, [1.0, 1.0], [1.0, 1.0])
    rows[-1]["status"] = "error: diverged"
    rows[-1]["rms_pos_mm"] = math.nan
    m = pareto.medians(rows)
    assert m[0]["e"] == 2.0 and m[0]["du"] == 2.0 and m[0]["n_failed"] == 0
    assert m[0]["e_q25"] == 1.5 and m[0]["e_q75"] == 3.5
    assert math.isnan(m[1]["e"]) and m[1]["n_failed"] == 1


def test_analyse_front_membership_regret_and_excess():
    table = {(t["scenario"], t["setting"]): t for t in pareto.analyse(_suite_rows())}
    a = {k[1]: v for k, v in table.items() if k[0] == "A"}
    assert [a[f"fixed-{c}"]["on_front"] for c in (0.1, 1.0, 10.0, 100.0)] == [
        True,
        True,
        True,
        False,
    ]
    assert a["tuned"]["e"] == 3.0
    assert a["tuned"]["e_regret"] == pytest.approx(3 * 3 / 4 - 1)
    assert a["tuned"]["du_regret"] == pytest.approx(3 * 3 / 4 - 1)
    assert a["tuned"]["n_dominating"] == 1  # (2, 2)
    assert a["tuned"]["best_fixed"] == "fixed-10.0"
    assert a["tuned"]["e_excess"] == pytest.approx(2.0)
    b = {k[1]: v for k, v in table.items() if k[0] == "B"}
    # B's front: (1, 1), (2, 0.5), (4, 0.25), (8, 0.2); the tuned point (1, 0.5) dominates
    # c = 0.1 and c = 1: e_F(0.5) = 2 → -50 %, Δu_F(1) = 1 → -50 %
    assert b["tuned"]["e_regret"] == pytest.approx(-0.5)
    assert b["tuned"]["du_regret"] == pytest.approx(-0.5)
    assert b["tuned"]["n_dominating"] == 0


def test_suite_summary_and_robust_fixed():
    table = pareto.analyse(_suite_rows())
    summ = {s["setting"]: s for s in pareto.suite_summary(table)}
    t = summ["tuned"]
    assert t["worst_e_regret"] == pytest.approx(1.25) and t["worst_e_regret_scenario"] == "A"
    assert t["worst_e_excess"] == pytest.approx(2.0)
    assert t["n_beyond"] == 1 and t["n_dominated"] == 1
    # e_excess per fixed c: A (best e = 1): 0.1 → 3, 1 → 1, 10 → 0, 100 → 2;
    # B (best e = 1): 0.1 → 0, 1 → 1, 10 → 3, 100 → 7. Worst: 3, 1, 3, 7 → c = 1.
    rob = pareto.robust_fixed(table)
    assert rob is not None
    assert rob["setting"] == "fixed-1.0" and rob["worst_e_excess"] == pytest.approx(1.0)
    assert rob["per_scenario"]["B"]["e"] == 2.0


# --------------------------------------------------------------------------- properties

_logs = st.floats(min_value=-3.0, max_value=3.0, allow_nan=False)


@st.composite
def fronts(draw):
    """A random front: Δu strictly increasing, e strictly decreasing (log steps ≥ 0.01)."""
    n = draw(st.integers(1, 6))
    du0, e0 = draw(_logs), draw(_logs)
    steps_du = draw(st.lists(st.floats(0.01, 1.0), min_size=n - 1, max_size=n - 1))
    steps_e = draw(st.lists(st.floats(0.01, 1.0), min_size=n - 1, max_size=n - 1))
    ldu = [du0]
    le = [e0]
    for a, b in zip(steps_du, steps_e, strict=True):
        ldu.append(ldu[-1] + a)
        le.append(le[-1] - b)
    return [10.0**v for v in le], [10.0**v for v in ldu]


@given(fronts(), _logs, _logs)
def test_regret_properties(front, le, ldu):
    fe, fdu = front
    e, du = 10.0**le, 10.0**ldu
    r = pareto.regret(fe, fdu, e, du)
    # the interpolated front never lies above the definition's step function
    step_e = min((a for a, b in zip(fe, fdu, strict=True) if b <= du), default=None)
    if step_e is not None:
        assert r["e_front"] <= step_e * (1 + 1e-12)
        assert not r["e_clamped"]
    else:
        assert r["e_clamped"] and r["e_front"] == max(fe)  # the min-Δu end point
    step_du = min((b for a, b in zip(fe, fdu, strict=True) if a <= e), default=None)
    if step_du is not None:
        assert r["du_front"] <= step_du * (1 + 1e-12)
    else:
        assert r["du_clamped"] and r["du_front"] == max(fdu)  # the min-e end point
    # inside both ranges, above the front in one sense is above it in the other
    inside = min(fdu) <= du <= max(fdu) and min(fe) <= e <= max(fe)
    if inside and abs(r["e_regret"]) > 1e-9 and abs(r["du_regret"]) > 1e-9:
        assert (r["e_regret"] > 0) == (r["du_regret"] > 0)
    # a front point has zero regret
    r0 = pareto.regret(fe, fdu, fe[-1], fdu[-1])
    assert r0["e_regret"] == 0.0 and r0["du_regret"] == 0.0
