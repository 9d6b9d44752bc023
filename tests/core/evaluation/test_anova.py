"""Crossed gauge R&R (dropwatch.evaluation.anova) against published examples, hand formulas and
invariances."""

import json
import math

import numpy as np
import pandas as pd
import pytest

from dropwatch.evaluation import anova as grr

# --- AIAG / Minitab example: 10 parts x 3 operators x 2 trials --------------------------------
# The AIAG MSA manual's data set as shipped with Minitab (10 parts, operators A/B/C, 2 trials).
# Expected ANOVA: Minitab Help, "Gage R&R Study (Crossed) - ANOVA Method - Two-Way ANOVA Table
# with Interaction" (stored copy: https://www.pinzhi.org/Minitab/help/Mtbsg/qcmeasys/
# gagc_010_anova_two_way_anova_table_with_interaction.htm):
#   Part 9 2.05871 0.228745 39.7178 0.000 | Operator 2 0.04800 0.024000 4.1672 0.033
#   Part*Operator 18 0.10367 0.005759 4.4588 0.000 | Repeatability 30 0.03875 0.001292
#   Total 59 2.24913
# The data values were typed from memory of the AIAG example, NOT from a retrieved copy; they
# are trusted because they reproduce every printed digit of that published table.
AIAG = np.array([
    [(0.65, 0.60), (0.55, 0.55), (0.50, 0.55)],
    [(1.00, 1.00), (1.05, 0.95), (1.05, 1.00)],
    [(0.85, 0.80), (0.80, 0.75), (0.80, 0.80)],
    [(0.85, 0.95), (0.80, 0.75), (0.80, 0.80)],
    [(0.55, 0.45), (0.40, 0.40), (0.45, 0.50)],
    [(1.00, 1.00), (1.00, 1.05), (1.00, 1.05)],
    [(0.95, 0.95), (0.95, 0.90), (0.95, 0.95)],
    [(0.85, 0.80), (0.75, 0.70), (0.80, 0.80)],
    [(1.00, 1.00), (1.00, 0.95), (1.05, 1.05)],
    [(0.60, 0.70), (0.55, 0.50), (0.85, 0.80)],
])

# --- AIAG MSA 4th ed. appendix data set (= Minitab's gageaiag.mtw): 10 parts x 3 x 3 ----------
# Retrieved, not typed from memory: the values below are copied from a stored copy of a public
# repository's test file (an MSA toolkit validated against Minitab; read through the tool
# library's read_file, id 60340443128), rows = parts, per operator A, B, C: trials 1-3. The
# expected figures are the Minitab results that file publishes for this data set.
AIAG4 = np.array([
    [0.29, 0.41, 0.64, 0.08, 0.25, 0.07, 0.04, -0.11, -0.15],
    [-0.56, -0.68, -0.58, -0.47, -1.22, -0.68, -1.38, -1.13, -0.96],
    [1.34, 1.17, 1.27, 1.19, 0.94, 1.34, 0.88, 1.09, 0.67],
    [0.47, 0.50, 0.64, 0.01, 1.03, 0.20, 0.14, 0.20, 0.11],
    [-0.80, -0.92, -0.84, -0.56, -1.20, -1.28, -1.46, -1.07, -1.45],
    [0.02, -0.11, -0.21, -0.20, 0.22, 0.06, -0.29, -0.67, -0.49],
    [0.59, 0.75, 0.66, 0.47, 0.55, 0.83, 0.02, 0.01, 0.21],
    [-0.31, -0.20, -0.17, -0.63, 0.08, -0.34, -0.46, -0.56, -0.49],
    [2.26, 1.99, 2.01, 1.80, 2.12, 2.19, 1.77, 1.45, 1.87],
    [-1.36, -1.25, -1.31, -1.68, -1.62, -1.50, -1.49, -1.77, -2.16],
]).reshape(10, 3, 3)

# --- Montgomery thermal impedance: 10 parts x 3 operators x 3 tests ---------------------------
# Houf & Berman (1988), in Montgomery, Introduction to Statistical Quality Control (Example 8.7
# in the 5th/6th ed.). Data from the stored copy of Vidakovic, Statistics for Bioengineering
# Sciences, Example 11.14 (studmed.ru ...?page=47). Rows: parts; per operator: tests 1-3.
THERMAL = np.array([
    [37, 38, 37, 41, 41, 40, 41, 42, 41],
    [42, 41, 43, 42, 42, 42, 43, 42, 43],
    [30, 31, 31, 31, 31, 31, 29, 30, 28],
    [42, 43, 42, 43, 43, 43, 42, 42, 42],
    [28, 30, 29, 29, 30, 29, 31, 29, 29],
    [42, 42, 43, 45, 45, 45, 44, 46, 45],
    [25, 26, 27, 28, 28, 30, 29, 27, 27],
    [40, 40, 40, 43, 42, 42, 43, 43, 41],
    [25, 25, 25, 27, 29, 28, 26, 26, 26],
    [35, 34, 34, 35, 35, 34, 35, 34, 35],
], dtype=float).reshape(10, 3, 3)


def hand_anova(y):
    """Sums of squares by definition (numpy only, independent of statsmodels)."""
    p, o, n = y.shape
    g = y.mean()
    cell = y.mean(axis=2)
    pm, om = y.mean(axis=(1, 2)), y.mean(axis=(0, 2))
    ss = {"part": o * n * ((pm - g) ** 2).sum(), "operator": p * n * ((om - g) ** 2).sum(),
          "part_x_operator": n * ((cell - pm[:, None] - om[None, :] + g) ** 2).sum(),
          "repeatability": ((y - cell[..., None]) ** 2).sum(), "total": ((y - g) ** 2).sum()}
    df = {"part": p - 1, "operator": o - 1, "part_x_operator": (p - 1) * (o - 1),
          "repeatability": p * o * (n - 1), "total": p * o * n - 1}
    return ss, df


def close(actual, published):
    """Equal at the published precision (half a unit in its last printed digit)."""
    s = str(published)
    decimals = len(s.split(".")[1]) if "." in s else 0
    return abs(actual - published) <= 0.5 * 10 ** -decimals + 1e-12


# ---------------------------------------------------------------------------- published ANOVA


def test_aiag_minitab_anova_table_matches_published():
    r = grr.gauge_rr(AIAG)
    t = r.full_anova
    published = {  # source: DF, SS, MS, F, P
        "part": (9, 2.05871, 0.228745, 39.7178, 0.000),
        "operator": (2, 0.04800, 0.024000, 4.1672, 0.033),
        "part_x_operator": (18, 0.10367, 0.005759, 4.4588, 0.000),
    }
    for source, (df, ss, ms, f, p) in published.items():
        row = t.row(source)
        assert row.df == df
        assert close(row.ss, ss) and close(row.ms, ms) and close(row.f, f) and close(row.p, p), row
    rep = t.row("repeatability")
    assert rep.df == 30 and close(rep.ss, 0.03875) and close(rep.ms, 0.001292)
    tot = t.row("total")
    assert tot.df == 59 and close(tot.ss, 2.24913)
    # interaction p = 0.000 < 0.05: kept, as in the published output
    assert not r.interaction_pooled and r.reduced_anova is None


def test_aiag_4th_edition_study_matches_minitab_to_every_published_digit():
    r = grr.gauge_rr(AIAG4)
    t = r.full_anova
    for source, (df, ss, ms) in {"part": (9, 88.3619, 9.81799),
                                 "operator": (2, 3.1673, 1.58363),
                                 "part_x_operator": (18, 0.3590, 0.01994),
                                 "repeatability": (60, 2.7589, 0.04598)}.items():
        row = t.row(source)
        assert row.df == df and close(row.ss, ss) and close(row.ms, ms), row
    assert t.row("total").df == 89 and close(t.row("total").ss, 94.6471)
    inter = t.row("part_x_operator")
    assert close(inter.f, 0.434) and close(inter.p, 0.974)
    # p = 0.974 > 0.05: the interaction is pooled into repeatability, as Minitab does.
    assert r.interaction_pooled
    rep = r.reduced_anova.row("repeatability")
    assert rep.df == 78 and close(rep.ss, 3.1179) and close(rep.ms, 0.03997)
    c = r.components
    for comp, var, contrib, sv in [(c.total_grr, 0.09143, 7.76, 27.86),
                                   (c.repeatability, 0.03997, 3.39, 18.42),
                                   (c.reproducibility, 0.05146, 4.37, 20.90),
                                   (c.part_to_part, 1.08647, 92.24, 96.04)]:
        # The source quotes part-to-part as 1.08647 but checks it only to ±5e-4; the exact
        # (MS_part − MS_pooled)/9 from its own mean squares is 1.08645, which we reproduce.
        assert close(comp.variance, var) or comp.variance == pytest.approx(var, abs=5e-5), comp
        assert close(comp.percent_contribution, contrib) and close(
            comp.percent_study_variation, sv), comp
    assert c.ndc == 4


def test_aiag_variance_components_by_expected_mean_squares():
    # Expected values computed by hand from the *published* mean squares above (the published
    # variance-component table itself could not be retrieved offline).
    r = grr.gauge_rr(AIAG)
    c = r.components
    ms_p, ms_o, ms_po, ms_e = 0.228745, 0.024000, 0.005759, 0.001292
    assert c.repeatability.variance == pytest.approx(ms_e, abs=5e-7)
    assert c.part_x_operator.variance == pytest.approx((ms_po - ms_e) / 2, abs=5e-7)
    assert c.operator.variance == pytest.approx((ms_o - ms_po) / 20, abs=5e-7)
    assert c.part_to_part.variance == pytest.approx((ms_p - ms_po) / 6, abs=5e-7)
    grr_var = ms_e + (ms_po - ms_e) / 2 + (ms_o - ms_po) / 20
    assert c.total_grr.variance == pytest.approx(grr_var, abs=2e-6)
    assert c.ndc == math.floor(1.41 * math.sqrt((ms_p - ms_po) / 6) / math.sqrt(grr_var))
    assert c.zeroed == ()


def test_thermal_impedance_interaction_kept_against_hand_formulas():
    r = grr.gauge_rr(THERMAL)
    assert not r.interaction_pooled           # p(part x operator) ≈ 5e-7
    ss, df = hand_anova(THERMAL)
    for source in ss:
        row = r.full_anova.row(source)
        assert row.df == df[source]
        assert row.ss == pytest.approx(ss[source], rel=1e-10)
    # Figures as printed in Montgomery's ANOVA for this example (quoted from memory: the book
    # could not be retrieved offline) — they agree with the hand formulas to every digit.
    t = r.full_anova
    for source, s in [("part", 3935.96), ("operator", 39.27), ("part_x_operator", 48.51),
                      ("repeatability", 30.67), ("total", 4054.40)]:
        assert close(t.row(source).ss, s)
    assert close(t.row("part").f, 162.27) and close(t.row("operator").f, 7.28)
    assert close(t.row("part_x_operator").f, 5.27)
    c = r.components
    for comp, v in [(c.part_to_part, 48.29), (c.operator, 0.56), (c.part_x_operator, 0.73),
                    (c.repeatability, 0.51), (c.total_grr, 1.80)]:
        assert close(comp.variance, v), comp


def test_pooling_refits_without_interaction():
    # Force the AIAG rule with a tiny alpha; check the reduced model against hand formulas.
    r = grr.gauge_rr(THERMAL, alpha=1e-9)
    assert r.interaction_pooled and r.anova is r.reduced_anova
    ss, df = hand_anova(THERMAL)
    red = r.reduced_anova
    assert [row.source for row in red.rows] == ["part", "operator", "repeatability", "total"]
    pooled_ss = ss["part_x_operator"] + ss["repeatability"]
    pooled_df = df["part_x_operator"] + df["repeatability"]
    assert red.row("repeatability").df == pooled_df
    assert red.row("repeatability").ss == pytest.approx(pooled_ss, rel=1e-10)
    mse = pooled_ss / pooled_df
    assert red.row("part").f == pytest.approx(ss["part"] / 9 / mse, rel=1e-10)
    c = r.components
    assert c.part_x_operator is None
    assert c.operator.variance == pytest.approx((ss["operator"] / 2 - mse) / 30, rel=1e-10)
    assert c.part_to_part.variance == pytest.approx((ss["part"] / 9 - mse) / 9, rel=1e-10)
    assert c.reproducibility.variance == c.operator.variance


def test_paper_table2_to_table3():
    # The paper's (seed §4.5) Table 2 pooled as it does (interaction p = 0.354 > 0.05): error
    # SS 4.0 + 0.6 on 60 + 8 DF; 5 test points x 3 calibrations x 5 repeats. Its Table 3:
    # VarComp 0.146 / 0.068 / 0.078 / 230.553 / 230.699; %Contribution 0.06 / 0.03 / 0.03 /
    # 99.94; ndc implied floor(1.41 * 15.1840 / 0.3820) = 56. The table's SS are printed to 0.1,
    # so only figures insensitive to that rounding are compared.
    table = grr.AnovaTable((
        grr.AnovaRow("part", 4, 13833.5, 3458.37, None, None),
        grr.AnovaRow("operator", 2, 4.0, 2.01, None, None),
        grr.AnovaRow("repeatability", 68, 4.6, 4.6 / 68, None, None),
        grr.AnovaRow("total", 74, 13842.1, None, None, None),
    ), with_interaction=False, f_denominator="repeatability")
    c = grr.variance_components(table, 5, 3, 5)
    assert close(c.repeatability.variance, 0.068)
    assert close(c.reproducibility.variance, 0.078)
    # 0.1453 from the rounded SS here vs 0.146 printed: within the input's rounding
    assert abs(c.total_grr.variance - 0.146) < 1e-3
    assert close(c.part_to_part.variance, 230.553)
    assert close(c.total.variance, 230.699)
    assert close(c.total_grr.percent_contribution, 0.06)
    assert close(c.part_to_part.percent_contribution, 99.94)
    assert close(c.total_grr.percent_study_variation, 2.51)
    assert close(c.part_to_part.percent_study_variation, 99.97)
    assert c.ndc == 56


# ---------------------------------------------------------------------------- properties


def test_invariance_shift_and_scale():
    base = grr.gauge_rr(THERMAL)
    shifted = grr.gauge_rr(THERMAL + 1000.0)
    scaled = grr.gauge_rr(THERMAL * 3.0)
    names = ["repeatability", "reproducibility", "operator", "part_x_operator",
             "part_to_part", "total_grr", "total"]
    for name in names:
        b = getattr(base.components, name)
        assert getattr(shifted.components, name).variance == pytest.approx(b.variance, rel=1e-7)
        assert getattr(scaled.components, name).variance == pytest.approx(9 * b.variance, rel=1e-9)
        assert getattr(scaled.components, name).percent_contribution == pytest.approx(
            b.percent_contribution, rel=1e-9)
    for row_b, row_s in zip(base.full_anova.rows, shifted.full_anova.rows):
        assert row_s.ss == pytest.approx(row_b.ss, rel=1e-7)
        if row_b.p is not None:
            assert row_s.p == pytest.approx(row_b.p, rel=1e-6, abs=1e-14)
    assert shifted.ndc == base.ndc == scaled.ndc


def test_long_table_equals_array_and_json():
    p, o, n = AIAG.shape
    rows = [{"part": f"P{i}", "operator": "ABC"[j], "replicate": k, "value": AIAG[i, j, k]}
            for k in range(n) for j in range(o) for i in range(p)]   # deliberately shuffled order
    r_long = grr.gauge_rr(pd.DataFrame(rows))
    r_arr = grr.gauge_rr(AIAG)
    assert r_long.operators == ("A", "B", "C") and r_long.parts[0] == "P0"
    assert r_long.components.total_grr.variance == pytest.approx(r_arr.components.total_grr.variance)
    d = json.loads(json.dumps(r_long.to_dict()))
    assert d["ndc"] == r_arr.ndc and d["full_anova"]["rows"][0]["source"] == "part"


def test_negative_component_set_to_zero():
    # Operator means identical -> MS_operator < MS_interaction -> negative estimate -> 0.
    rng = np.random.default_rng(1)
    y = rng.normal(size=(6, 3, 3)) + np.arange(6)[:, None, None] * 5
    y -= y.mean(axis=(0, 2), keepdims=True)      # remove every operator effect exactly
    r = grr.gauge_rr(y, alpha=0.999999)          # keep the interaction
    assert r.components.operator.variance == 0.0
    assert "operator" in r.components.zeroed


def test_control_charts():
    xbar, rc = grr.control_charts(AIAG)
    a2, d3, d4 = grr.CONTROL_CHART_CONSTANTS[2]
    ranges = np.ptp(AIAG, axis=2)
    r_bar = ranges.mean()
    assert len(rc.points) == 30 and rc.subgroup_size == 2
    assert rc.centre == pytest.approx(r_bar) and rc.upper == pytest.approx(d4 * r_bar)
    assert rc.lower == 0.0
    assert xbar.centre == pytest.approx(AIAG.mean())
    assert xbar.upper - xbar.centre == pytest.approx(a2 * r_bar)
    # operator-major ordering: the first 10 points are operator 0 over parts 0..9
    assert xbar.points[:10] == pytest.approx(AIAG[:, 0, :].mean(axis=1))
    assert rc.operators[:10] == ("0",) * 10 and rc.parts[:3] == ("0", "1", "2")
    # constants: A2 * d2 * sqrt(n) = 3 and D4 = 1 + 3 d3/d2 (d2, d3 from Montgomery App. VI)
    for n, d2, d3c in [(2, 1.128, 0.853), (5, 2.326, 0.864), (10, 3.078, 0.797)]:
        A2, D3, D4 = grr.CONTROL_CHART_CONSTANTS[n]
        assert A2 * d2 * math.sqrt(n) == pytest.approx(3, abs=3e-3)
        assert D4 == pytest.approx(1 + 3 * d3c / d2, abs=3e-3)
        assert D3 == pytest.approx(max(0.0, 1 - 3 * d3c / d2), abs=3e-3)


# ---------------------------------------------------------------------------- bad input


@pytest.mark.parametrize("y, match", [
    (np.ones((1, 3, 2)), "at least 2 parts"),
    (np.ones((3, 1, 2)), "at least 2 parts and 2 operators"),
    (np.ones((3, 3, 1)), "at least 2 replicates"),
    (np.ones((3, 3)), "parts × operators × replicates"),
])
def test_bad_arrays(y, match):
    with pytest.raises(ValueError, match=match):
        grr.gauge_rr(y)


def test_nan_rejected():
    y = AIAG.copy()
    y[0, 0, 0] = np.nan
    with pytest.raises(ValueError, match="NaN"):
        grr.gauge_rr(y)
    df = pd.DataFrame({"part": [0, 0, 1, 1] * 2, "operator": [0, 1] * 4,
                       "value": [1, 2, 3, np.nan, 5, 6, 7, 8]})
    with pytest.raises(ValueError, match="NaN"):
        grr.gauge_rr(df)


def test_unbalanced_rejected():
    rows = [{"part": i, "operator": j, "value": float(i + j + k)}
            for i in range(3) for j in range(2) for k in range(2)]
    rows.append({"part": 0, "operator": 0, "value": 9.0})
    with pytest.raises(ValueError, match="unbalanced"):
        grr.gauge_rr(pd.DataFrame(rows))
    missing_cell = [r for r in rows[:-1] if not (r["part"] == 2 and r["operator"] == 1)]
    with pytest.raises(ValueError, match="unbalanced"):
        grr.gauge_rr(pd.DataFrame(missing_cell))


def test_other_bad_options():
    with pytest.raises(ValueError, match="alpha"):
        grr.gauge_rr(AIAG, alpha=0)
    with pytest.raises(ValueError, match="column"):
        grr.gauge_rr(pd.DataFrame({"part": [1], "value": [1.0]}))
    with pytest.raises(ValueError, match="f_denominator"):
        grr.anova_table(AIAG, f_denominator="bogus")
