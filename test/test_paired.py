"""The paired comparison of two vmpc-eval runs (vmpc_ros/evaluation/paired.py).

Reference values: computed by hand for synthetic records (d = 100 (B - A) / A; the 95 %
interval mean +- t s / sqrt(n) with t_{0.975, 2} = 4.3027 from a Student-t table).
The pooled row, blocked by seed, by hand: cells vmpc d = 1, 2, 3 % and default d = 9, 4, 11 %
on seeds 0, 1, 2 give the per-seed means D = 5, 3, 7 %: mean 5, sample std 2, half width
4.3027 * 2 / sqrt(3) = 4.9683 (df 2), where the six pairs taken as independent draws would
give std 4.0497 and 2.5706 * 4.0497 / sqrt(6) = 4.2500 (df 5).
"""

import json
import math

import pytest

from vmpc_ros.evaluation.paired import PairedStat, main, paired_differences, table

METRICS = ("max_abs_lateral_error_m", "rms_lateral_error_m", "rms_steer_rate_rad_s")


def rec(controller, seed, value, completed=True, scenario="highway", **override):
    return {"scenario": scenario, "speed_kmh": 100.0, "controller": controller, "seed": seed,
            **{m: value for m in METRICS}, "completed": completed, **override}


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
    # pooled by seed: seed 0 the mean of 1 and -50 % (-24.5), seeds 1, 2: 2 and 3 %
    pooled = rows[2].stats["rms_steer_rate_rad_s"]
    assert pooled.n == 3 and pooled.mean == pytest.approx((-24.5 + 2 + 3) / 3)
    assert rows[2].pairs == 4
    text = table(rows)
    assert "| highway | 100.0 | vmpc | 3 | +2.00 [-0.48, +4.48] |" in text
    assert "| all (by seed) |  |  | 4 (3 seeds) | -6.50 [" in text


def test_pooled_row_is_blocked_by_seed():
    d_vmpc, d_default = (1.0, 2.0, 3.0), (9.0, 4.0, 11.0)
    a = [rec("vmpc", s, 1.0) for s in range(3)] + [rec("default", s, 2.0) for s in range(3)]
    b = ([rec("vmpc", s, 1.0 * (1 + d / 100)) for s, d in enumerate(d_vmpc)]
         + [rec("default", s, 2.0 * (1 + d / 100)) for s, d in enumerate(d_default)])
    rows = paired_differences(a, b)
    assert rows[1].stats["rms_lateral_error_m"].mean == pytest.approx(8.0)
    pooled = rows[-1]
    assert pooled.cell == ("all",) and pooled.pairs == 6
    for m in METRICS:
        s = pooled.stats[m]
        assert (s.n, s.mean, s.std) == (3, pytest.approx(5.0), pytest.approx(2.0))
        assert (s.low, s.high) == (pytest.approx(5.0 - 4.9683, abs=1e-4),
                                   pytest.approx(5.0 + 4.9683, abs=1e-4))
        # not the interval of the six pairs as independent draws (half width 4.2500)
        assert s.high - s.mean != pytest.approx(4.2500, abs=1e-2)


def test_pairs_need_the_same_seed_and_both_completed():
    a = [rec("vmpc", 0, 1.0), rec("vmpc", 1, 1.0), rec("vmpc", 2, 1.0)]
    b = [rec("vmpc", 0, 1.1), rec("vmpc", 1, 9.0, completed=False), rec("vmpc", 5, 3.0)]
    (row, pooled) = paired_differences(a, b)
    assert row.incomplete == 1 and row.stats["max_abs_lateral_error_m"].n == 1
    assert row.stats["max_abs_lateral_error_m"].mean == pytest.approx(10.0)
    assert pooled.incomplete == 1 and pooled.pairs == 1
    with pytest.raises(ValueError, match="no run in common"):
        paired_differences(a, [rec("vmpc", 7, 1.0)])
    assert PairedStat.of([]).n == 0


def test_a_zero_or_non_finite_a_value_is_left_out_of_that_metric():
    a = [rec("vmpc", 0, 1.0), rec("vmpc", 1, 1.0, rms_steer_rate_rad_s=0.0),
         rec("vmpc", 2, 1.0, max_abs_lateral_error_m=math.nan)]
    b = [rec("vmpc", s, 1.0 + 0.01 * (s + 1)) for s in range(3)]
    row, pooled = paired_differences(a, b)
    assert row.left_out == {"max_abs_lateral_error_m": 1, "rms_lateral_error_m": 0,
                            "rms_steer_rate_rad_s": 1}
    # d = 1, 2, 3 %, without seed 1 (steer rate A 0) resp. seed 2 (max |e_y| A NaN)
    steer, max_e = row.stats["rms_steer_rate_rad_s"], row.stats["max_abs_lateral_error_m"]
    assert (steer.n, steer.mean) == (2, pytest.approx(2.0))
    assert (max_e.n, max_e.mean) == (2, pytest.approx(1.5))
    assert row.stats["rms_lateral_error_m"].n == 3 and pooled.left_out == row.left_out
    # all A values 0: no difference at all, NaN statistics, not a crash
    zero = paired_differences([rec("vmpc", 0, 0.0)], [rec("vmpc", 0, 1.0)])
    assert zero[0].stats["rms_lateral_error_m"].n == 0
    assert math.isnan(zero[-1].stats["rms_lateral_error_m"].mean)
    assert "| 0 | max abs e_y 1, rms steer rate 1 |" in table([row, pooled])


def test_wrong_shaped_lists_and_duplicate_keys_are_refused_naming_the_file():
    good = [rec("vmpc", 0, 1.0)]
    with pytest.raises(ValueError, match=r"^A: not a list of run records \(a JSON dict\)"):
        paired_differences({"runs": good}, good)
    with pytest.raises(ValueError, match="^B: record 1 is not an object"):
        paired_differences(good, [good[0], 3])
    with pytest.raises(ValueError, match="^A: record 0 has no key 'completed'"):
        paired_differences([{k: v for k, v in good[0].items() if k != "completed"}], good)
    # files written without --seed: every seed None, two runs of a cell collide
    dup = [rec("vmpc", None, 1.0), rec("vmpc", None, 2.0)]
    with pytest.raises(ValueError, match=r"^b\.json: records 0 and 1 have the same pair key "
                                         r"\(scenario='highway', .*seed=None"):
        paired_differences([rec("vmpc", None, 1.0)], dup, names=("a.json", "b.json"))
    with pytest.raises(ValueError, match="^A: records 0 and 1 have the same pair key"):
        paired_differences(dup, [rec("vmpc", None, 1.0)])


def one_error_line(capsys) -> str:
    captured = capsys.readouterr()
    err = captured.err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("paired: error: ") and captured.out == ""
    return err[0]


def test_command_line_prints_the_table_and_exits_2_on_bad_input(tmp_path, capsys):
    fa, fb = tmp_path / "a.json", tmp_path / "b.json"
    fa.write_text(json.dumps([rec("vmpc", s, 1.0) for s in range(3)]))
    fb.write_text(json.dumps([rec("vmpc", s, 1.0 + 0.01 * (s + 1)) for s in range(3)]))
    assert main([str(fa), str(fb)]) == 0
    assert "| highway | 100.0 | vmpc | 3 | +2.00 [-0.48, +4.48] |" in capsys.readouterr().out
    assert main([str(fa), str(tmp_path / "missing.json")]) == 2
    assert "missing.json" in one_error_line(capsys)
    assert main([str(fa)]) == 2
    one_error_line(capsys)
    bad = tmp_path / "bad.json"
    for content, reason in (("{\"runs\": []}", "not a list of run records"),
                            ("[1, 2]", "record 0 is not an object"),
                            ("[{", "not JSON")):
        bad.write_text(content)
        assert main([str(fa), str(bad)]) == 2
        assert one_error_line(capsys).startswith(f"paired: error: {bad}: {reason}")
    bad.write_text(json.dumps([rec("vmpc", 0, 1.0), rec("vmpc", 0, 1.0)]))
    assert main([str(bad), str(fb)]) == 2
    assert f"{bad}: records 0 and 1 have the same pair key" in one_error_line(capsys)
    zero = tmp_path / "zero.json"   # A value 0 (and a NaN, as json.dumps writes it): a table
    zero.write_text(json.dumps([rec("vmpc", 0, 1.0, rms_steer_rate_rad_s=0.0),
                                rec("vmpc", 1, 1.0, rms_lateral_error_m=math.nan),
                                rec("vmpc", 2, 1.0)]))
    assert main([str(zero), str(fb)]) == 0
    assert "| 0 | rms e_y 1, rms steer rate 1 |" in capsys.readouterr().out
