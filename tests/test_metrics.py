"""Metrics on synthetic logs with hand-computed values; table, CSV, JSON and atomic writes."""

import csv
import io
import json
import math
import os

import numpy as np
import pytest
from mpctune import metrics as mx


def synthetic_log(scale=1.0):
    """4 steps; position errors 5, 0, 0, 0 mm; ψ errors 0, 2, -2, 0 mrad."""
    w = np.zeros((4, 3))
    x = np.zeros((5, 6))
    x[0, :2] = [3e-3, 4e-3]  # ‖e‖ = 5 mm
    x[1, 2] = 2e-3
    x[2, 2] = -2e-3
    x[4] = 99.0  # the final state x[T] is not paired with a reference
    u = scale * np.array([[1.0, -1, 1, -1], [3, -3, 3, -3], [3, -3, 3, -3], [0, 0, 0, 0]])
    return {"x": x, "w": w, "u": u}


def test_run_metrics_hand_computed():
    m = mx.run_metrics(synthetic_log())
    assert m["rms_pos_mm"] == pytest.approx(math.sqrt(25 / 4))
    assert m["max_pos_mm"] == pytest.approx(5.0)
    assert m["rms_psi_mrad"] == pytest.approx(math.sqrt(8 / 4))
    assert m["max_psi_mrad"] == pytest.approx(2.0)
    assert m["max_abs_u"] == 3.0
    assert m["rms_u"] == pytest.approx(math.sqrt((4 * 1 + 4 * 9 + 4 * 9) / 16))
    # Δu rows: ±2, 0, ±3 on each of the 4 drives
    assert m["rms_du"] == pytest.approx(math.sqrt((4 * 4 + 4 * 9) / 12))


def test_run_metrics_masked():
    mask = np.array([False, True, True, False])
    m = mx.run_metrics(synthetic_log(), mask)
    assert m["rms_pos_mm"] == 0.0 and m["max_psi_mrad"] == pytest.approx(2.0)
    assert m["rms_psi_mrad"] == pytest.approx(2.0)
    assert m["max_abs_u"] == 3.0 and m["rms_u"] == pytest.approx(3.0)
    assert m["rms_du"] == pytest.approx(math.sqrt((4 * 4 + 0) / 8))  # Δu_1, Δu_2
    empty = mx.run_metrics(synthetic_log(), np.zeros(4, bool))
    assert all(math.isnan(v) for v in empty.values())
    with pytest.raises(ValueError, match=r"mask"):
        mx.run_metrics(synthetic_log(), np.ones(3, bool))


def test_compare_ratios():
    mask = np.array([False, True, True, False])
    res = mx.compare(synthetic_log(), synthetic_log(scale=0.5), mask)
    for scope in mx.SCOPES:
        r = res[scope]["ratio"]
        assert r["max_abs_u"] == pytest.approx(0.5)
        assert r["rms_u"] == pytest.approx(0.5) and r["rms_du"] == pytest.approx(0.5)
        assert r["max_psi_mrad"] == pytest.approx(1.0)
    assert math.isnan(res["burst"]["ratio"]["rms_pos_mm"])  # 0 / 0


def test_summarize_mean_sd_median():
    per = [
        mx.compare(synthetic_log(), synthetic_log(scale=s), np.ones(4, bool))
        for s in (0.2, 0.4, 0.9)
    ]
    st = mx.summarize(per)["overall"]["ratio"]["max_abs_u"]
    assert st["mean"] == pytest.approx(0.5)
    assert st["sd"] == pytest.approx(np.std([0.2, 0.4, 0.9], ddof=1))
    assert st["median"] == pytest.approx(0.4)
    assert (st["min"], st["max"]) == pytest.approx((0.2, 0.9))
    one = mx.summarize(per[:1])["overall"]["tuned"]["rms_u"]
    assert one["sd"] == 0.0
    with pytest.raises(ValueError):
        mx.summarize([])


def summary():
    per = [
        mx.compare(synthetic_log(), synthetic_log(scale=s), np.ones(4, bool)) for s in (0.5, 0.7)
    ]
    return mx.summarize(per)


def test_format_table():
    text = mx.format_table(summary(), n_seeds=2)
    assert "over 2 seed(s)" in text
    for m in mx.METRICS:
        assert m in text
    assert text.count("\n") == 2 + 1 + 2 * len(mx.METRICS)
    assert "0.60 ± 0.14" in text  # max_abs_u ratio: mean of 0.5, 0.7, sd 0.1414


@pytest.mark.parametrize(
    ("mean", "sd", "text"),
    [
        (0.41099, 0.06829, "0.411 ± 0.068"),  # the row: sd to 2 digits, mean alike
        (2.904, 0.821, "2.90 ± 0.82"),
        (39.9, 4.31, "39.9 ± 4.3"),
        (0.2218, 0.006075, "0.2218 ± 0.0061"),
        (1.484, 1e-9, "1.484 ± 0.000"),  # a tiny sd: the mean keeps 4 significant digits
        (1234.5, 567.0, "1234 ± 567"),  # never fewer than 0 decimals
        (-0.5, 0.25, "-0.50 ± 0.25"),
        (0.0, 0.0, "0.000 ± 0.000"),
        (2.5e-5, 1.23e-6, "2.500e-05 ± 1.2e-06"),
        (float("nan"), float("nan"), "nan ± nan"),
    ],
)
def test_format_mean_sd_gives_both_the_same_decimals(mean, sd, text):
    assert mx.format_mean_sd(mean, sd) == text


def test_write_csv_and_json(tmp_path):
    s = summary()
    mx.write_csv(tmp_path / "m.csv", s)
    rows = list(csv.DictReader(io.StringIO((tmp_path / "m.csv").read_text(encoding="utf-8"))))
    assert len(rows) == 2 * len(mx.METRICS)
    row = next(r for r in rows if r["scope"] == "overall" and r["metric"] == "max_abs_u")
    assert float(row["ratio_median"]) == pytest.approx(0.6)
    assert float(row["untuned_mean"]) == pytest.approx(3.0)
    mx.write_json(tmp_path / "m.json", {"summary": s, "nan": float("nan"), "a": np.arange(2)})
    data = json.loads((tmp_path / "m.json").read_text(encoding="utf-8"))
    assert data["nan"] is None and data["a"] == [0, 1]
    assert data["summary"]["burst"]["ratio"]["rms_u"]["mean"] == pytest.approx(0.6)
    assert sorted(os.listdir(tmp_path)) == ["m.csv", "m.json"]  # no temp files left


@pytest.mark.parametrize("writer", ["csv", "json"])
def test_writes_are_atomic(tmp_path, monkeypatch, writer):
    target = tmp_path / f"out.{writer}"
    target.write_text("OLD", encoding="utf-8")

    def boom(src, dst):
        raise OSError("disk gone")

    monkeypatch.setattr(os, "replace", boom)
    with pytest.raises(OSError, match=r"disk gone"):
        if writer == "csv":
            mx.write_csv(target, summary())
        else:
            mx.write_json(target, {"a": 1})
    assert target.read_text(encoding="utf-8") == "OLD"  # old result intact
    assert os.listdir(tmp_path) == [target.name]  # the temp file was removed


def test_atomic_write_interrupted_mid_write(tmp_path):
    target = tmp_path / "x.txt"
    with pytest.raises(KeyboardInterrupt):
        with mx.atomic_write(target) as f:
            f.write("half")
            raise KeyboardInterrupt
    assert os.listdir(tmp_path) == []
    with mx.atomic_write(target) as f:
        f.write("whole")
    assert target.read_text(encoding="utf-8") == "whole"
