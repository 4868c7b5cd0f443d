"""The paired comparison of two vmpc-eval runs (vmpc_ros/evaluation/paired.py).

Reference values: computed by hand for synthetic records (d = 100 (B - A) / A; the 95 %
interval mean +- t s / sqrt(n) with t_{0.975, 2} = 4.3027 from a Student-t table).
"""

import json
import math

import pytest

from vmpc_ros.evaluation.paired import PairedStat, main, paired_differences, table

METRICS = ("max_abs_lateral_error_m", "rms_lateral_error_m", "rms_steer_rate_rad_s")


def rec(controller, seed, value, completed=True, scenario="highway"):
    return {"scenario": scenario, "speed_kmh": 100.0, "controller": controller, "seed": seed,
            **{m: value for m in METRICS}, "completed": completed}


def test_paired_relative_differences_mean_and_t_interval():
    a = [rec("vmpc", s, 1.0) for s in range(3)] + [rec("default", 0, 2.0)]
    b = [rec("vmpc", s, 1.0 + 0.01 * (s + 1)) for s in range(3)] + [rec("default", 0, 1.0)]
    rows = paired_differences(a, b)
    assert [r.cell for r in rows] == [("highway", 100.0, "vmpc"), ("highway", 100.0, "default"),
                                      ("all",)]
    s = rows[0].stats["rms_lateral_error_m"]
    # d = 1, 2, 3 %: mean 2, sample std 1, half width 4.3027 / sqrt(3) = 2.4842
    assert (s.n, s.mean, s.std) == (3, pytest.approx(2.0), pytest.approx(1.0))
    assert (s.low, s.high) == (pytest.approx(2.0 - 2.4842, abs=1e-4),
                               pytest.approx(2.0 + 2.4842, abs=1e-4))
    one = rows[1].stats["max_abs_lateral_error_m"]
    assert one.n == 1 and one.mean == pytest.approx(-50.0) and math.isnan(one.low)
    pooled = rows[2].stats["rms_steer_rate_rad_s"]
    assert pooled.n == 4 and pooled.mean == pytest.approx((1 + 2 + 3 - 50) / 4)
    text = table(rows)
    assert "| highway | 100.0 | vmpc | 3 | +2.00 [-0.48, +4.48] |" in text


def test_pairs_need_the_same_seed_and_both_completed():
    a = [rec("vmpc", 0, 1.0), rec("vmpc", 1, 1.0), rec("vmpc", 2, 1.0)]
    b = [rec("vmpc", 0, 1.1), rec("vmpc", 1, 9.0, completed=False), rec("vmpc", 5, 3.0)]
    (row, pooled) = paired_differences(a, b)
    assert row.incomplete == 1 and row.stats["max_abs_lateral_error_m"].n == 1
    assert row.stats["max_abs_lateral_error_m"].mean == pytest.approx(10.0)
    with pytest.raises(ValueError, match="no run in common"):
        paired_differences(a, [rec("vmpc", 7, 1.0)])
    assert PairedStat.of([]).n == 0


def test_command_line_prints_the_table_and_exits_2_on_bad_input(tmp_path, capsys):
    fa, fb = tmp_path / "a.json", tmp_path / "b.json"
    fa.write_text(json.dumps([rec("vmpc", s, 1.0) for s in range(3)]))
    fb.write_text(json.dumps([rec("vmpc", s, 1.0 + 0.01 * (s + 1)) for s in range(3)]))
    assert main([str(fa), str(fb)]) == 0
    assert "| highway | 100.0 | vmpc | 3 | +2.00 [-0.48, +4.48] |" in capsys.readouterr().out
    assert main([str(fa), str(tmp_path / "missing.json")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("paired: ")
