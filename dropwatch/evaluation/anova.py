"""Crossed gauge R&R (ANOVA method), as in the paper's §4.5 and Tables 2–3. Pure: no I/O, no plots.

The study is balanced and crossed: every part is measured by every operator the same number of
times (in dropwatch: test points × calibrations × repeats). Both factors are random.

* The ANOVA sums of squares come from statsmodels (``ols`` + ``anova_lm(typ=2)``). In a balanced
  design type-2 and type-1 (sequential) sums of squares are identical, so the table is the
  textbook one. With the interaction in the model, the F tests for part and operator use the
  part×operator mean square as denominator (random-effects model: AIAG MSA manual, Montgomery,
  Minitab); the interaction is tested against repeatability. ``f_denominator="repeatability"``
  tests everything against repeatability instead (what ``anova_lm`` prints).
* AIAG rule: when the interaction p-value exceeds ``alpha`` the model is refitted without it
  (interaction pooled into repeatability), the paper's Table 2 → Table 3.
* Variance components by the expected mean squares of the balanced random model; a negative
  estimate is set to 0 and its name listed in ``VarianceComponents.zeroed``.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from typing import Any, Literal

import numpy as np

FDenominator = Literal["interaction", "repeatability"]

PART, OPERATOR, INTERACTION, REPEATABILITY, TOTAL = (
    "part", "operator", "part_x_operator", "repeatability", "total")

# Shewhart control-chart constants for subgroup size n (A2: X-bar limits from R-bar; D3, D4: R
# chart limits). Source: ASTM STP 15D, "Manual on Presentation of Data and Control Chart
# Analysis" (1976), as tabulated in Montgomery, Introduction to Statistical Quality Control,
# Appendix Table VI.
CONTROL_CHART_CONSTANTS: dict[int, tuple[float, float, float]] = {
    #   A2     D3     D4
    2: (1.880, 0.000, 3.267),
    3: (1.023, 0.000, 2.574),
    4: (0.729, 0.000, 2.282),
    5: (0.577, 0.000, 2.114),
    6: (0.483, 0.000, 2.004),
    7: (0.419, 0.076, 1.924),
    8: (0.373, 0.136, 1.864),
    9: (0.337, 0.184, 1.816),
    10: (0.308, 0.223, 1.777),
}

# AIAG MSA manual: ndc = floor(1.41 * sigma_part / sigma_GRR)  (1.41 ≈ sqrt(2)).
NDC_FACTOR = 1.41


# ---------------------------------------------------------------------------- results


@dataclass(frozen=True)
class AnovaRow:
    source: str
    df: int
    ss: float
    ms: float | None          # None for the total row
    f: float | None           # None for repeatability and total
    p: float | None


@dataclass(frozen=True)
class AnovaTable:
    rows: tuple[AnovaRow, ...]
    with_interaction: bool
    f_denominator: str

    def row(self, source: str) -> AnovaRow:
        for r in self.rows:
            if r.source == source:
                return r
        raise KeyError(f"no {source!r} row; rows are {[r.source for r in self.rows]}")

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


@dataclass(frozen=True)
class VarianceComponent:
    source: str
    variance: float
    percent_contribution: float     # of total variance
    std_dev: float
    study_variation: float          # study_multiplier * std_dev
    percent_study_variation: float  # of total study variation (= ratio of std devs)


@dataclass(frozen=True)
class VarianceComponents:
    total_grr: VarianceComponent
    repeatability: VarianceComponent
    reproducibility: VarianceComponent       # operator (+ part×operator when kept)
    operator: VarianceComponent
    part_x_operator: VarianceComponent | None  # None when pooled into repeatability
    part_to_part: VarianceComponent
    total: VarianceComponent
    study_multiplier: float
    ndc: int | None                          # None when sigma_GRR is 0
    zeroed: tuple[str, ...]                  # estimates that came out negative and were set to 0

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


@dataclass(frozen=True)
class ControlChart:
    """One chart: one point per part×operator subgroup, in part order within each operator."""
    kind: str                    # "xbar" or "range"
    operators: tuple[str, ...]   # operator of each point
    parts: tuple[str, ...]       # part of each point
    points: tuple[float, ...]
    centre: float
    lower: float
    upper: float
    subgroup_size: int

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


@dataclass(frozen=True)
class GaugeRRResult:
    parts: tuple[str, ...]
    operators: tuple[str, ...]
    n_replicates: int
    alpha: float
    full_anova: AnovaTable               # with the interaction
    reduced_anova: AnovaTable | None     # without it, when its p > alpha
    interaction_pooled: bool
    components: VarianceComponents
    xbar_chart: ControlChart
    range_chart: ControlChart

    @property
    def anova(self) -> AnovaTable:
        """The table the variance components were computed from."""
        return self.reduced_anova if self.interaction_pooled else self.full_anova

    @property
    def ndc(self) -> int | None:
        return self.components.ndc

    def to_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d["ndc"] = self.ndc
        return d


# ---------------------------------------------------------------------------- input


def as_array(data: Any, *, value: str = "value", part: str = "part", operator: str = "operator",
             replicate: str | None = "replicate"
             ) -> tuple[np.ndarray, tuple[str, ...], tuple[str, ...]]:
    """Measurements as an array parts × operators × replicates, with the part and operator labels.

    ``data`` is either such an array (labels become "0", "1", ...) or a long table (a pandas
    DataFrame or a mapping of columns) with one row per measurement. The replicate column is
    optional; when present, a (part, operator, replicate) may appear only once.
    Raises ValueError on an unbalanced design, fewer than 2 parts/operators/replicates, or NaN.
    """
    if isinstance(data, np.ndarray) or (isinstance(data, (list, tuple))):
        y = np.asarray(data, dtype=float)
        if y.ndim != 3:
            raise ValueError(f"an array must be parts × operators × replicates, got shape {y.shape}")
        _check_array(y)
        return y, tuple(map(str, range(y.shape[0]))), tuple(map(str, range(y.shape[1])))

    import pandas as pd

    df = data if isinstance(data, pd.DataFrame) else pd.DataFrame(data)
    needed = [value, part, operator] + ([replicate] if replicate and replicate in df else [])
    missing = [c for c in (value, part, operator) if c not in df]
    if missing:
        raise ValueError(f"missing column(s) {missing}; columns are {list(df.columns)}")
    df = df[needed]
    if df[[part, operator]].isna().any().any():
        raise ValueError("a part or operator label is missing (NaN)")
    values = pd.to_numeric(df[value], errors="coerce").to_numpy(dtype=float)
    if not np.all(np.isfinite(values)):
        raise ValueError(f"{value!r} has NaN, infinite or non-numeric entries")
    if replicate in df and df.duplicated([part, operator, replicate]).any():
        raise ValueError(f"a ({part}, {operator}, {replicate}) combination appears more than once")
    parts = tuple(pd.unique(df[part]))
    operators = tuple(pd.unique(df[operator]))
    if len(parts) < 2 or len(operators) < 2:
        raise ValueError(f"need at least 2 parts and 2 operators, got {len(parts)} and {len(operators)}")
    counts = df.groupby([part, operator], sort=False).size()
    if len(counts) != len(parts) * len(operators) or counts.nunique() != 1:
        raise ValueError("unbalanced design: every part must be measured by every operator "
                         f"the same number of times (cell counts {sorted(set(counts))}, "
                         f"{len(counts)} of {len(parts) * len(operators)} cells present)")
    n = int(counts.iloc[0])
    pi = {p: i for i, p in enumerate(parts)}
    oi = {o: j for j, o in enumerate(operators)}
    y = np.empty((len(parts), len(operators), n))
    fill = np.zeros((len(parts), len(operators)), dtype=int)
    order = df.sort_values(replicate, kind="stable") if replicate in df else df
    for p_, o_, v in zip(order[part], order[operator],
                         pd.to_numeric(order[value]).to_numpy(dtype=float)):
        i, j = pi[p_], oi[o_]
        y[i, j, fill[i, j]] = v
        fill[i, j] += 1
    _check_array(y)
    return y, tuple(map(str, parts)), tuple(map(str, operators))


def _check_array(y: np.ndarray) -> None:
    p, o, n = y.shape
    if p < 2 or o < 2:
        raise ValueError(f"need at least 2 parts and 2 operators, got {p} and {o}")
    if n < 2:
        raise ValueError(f"need at least 2 replicates per part×operator, got {n}")
    if not np.all(np.isfinite(y)):
        raise ValueError("measurements contain NaN or infinite values")


# ---------------------------------------------------------------------------- ANOVA


def anova_table(y: np.ndarray, *, interaction: bool = True,
                f_denominator: FDenominator = "interaction") -> AnovaTable:
    """Two-way crossed ANOVA of a parts × operators × replicates array, via statsmodels."""
    import pandas as pd
    from scipy import stats
    from statsmodels.formula.api import ols
    from statsmodels.stats.anova import anova_lm

    if f_denominator not in ("interaction", "repeatability"):
        raise ValueError(f"f_denominator must be 'interaction' or 'repeatability', not {f_denominator!r}")
    y = np.asarray(y, dtype=float)
    _check_array(y)
    p, o, n = y.shape
    i, j, _ = np.indices(y.shape)
    frame = pd.DataFrame({"y": y.ravel(), "part": [f"p{k}" for k in i.ravel()],
                          "operator": [f"o{k}" for k in j.ravel()]})
    formula = "y ~ C(part) + C(operator)" + (" + C(part):C(operator)" if interaction else "")
    # typ=2; for this balanced design identical to the sequential (type 1) sums of squares.
    a = anova_lm(ols(formula, data=frame).fit(), typ=2)

    def ss(term: str) -> float:
        return float(a.loc[term, "sum_sq"])

    def dof(term: str) -> int:
        return int(round(float(a.loc[term, "df"])))

    terms = [(PART, "C(part)"), (OPERATOR, "C(operator)")]
    if interaction:
        terms.append((INTERACTION, "C(part):C(operator)"))
    ms = {name: ss(t) / dof(t) for name, t in terms}
    df_ = {name: dof(t) for name, t in terms}
    ms_e, df_e = ss("Residual") / dof("Residual"), dof("Residual")

    rows = []
    for name, t in terms:
        if interaction and name != INTERACTION and f_denominator == "interaction":
            den, den_df = ms[INTERACTION], df_[INTERACTION]
        else:
            den, den_df = ms_e, df_e
        f = ms[name] / den if den > 0 else math.inf
        pval = float(stats.f.sf(f, df_[name], den_df)) if math.isfinite(f) else 0.0
        rows.append(AnovaRow(name, df_[name], ss(t), ms[name], f, pval))
    rows.append(AnovaRow(REPEATABILITY, df_e, ss("Residual"), ms_e, None, None))
    total_ss = float(np.sum((y - y.mean()) ** 2))
    rows.append(AnovaRow(TOTAL, p * o * n - 1, total_ss, None, None, None))
    return AnovaTable(tuple(rows), interaction, f_denominator if interaction else "repeatability")


# ---------------------------------------------------------------------------- components


def variance_components(table: AnovaTable, n_parts: int, n_operators: int, n_replicates: int,
                        *, study_multiplier: float = 6.0) -> VarianceComponents:
    """Variance components from an ANOVA table (balanced random two-way model).

    With interaction:    σ²_e = MS_e, σ²_PO = (MS_PO − MS_e)/n, σ²_O = (MS_O − MS_PO)/(p n),
                         σ²_P = (MS_P − MS_PO)/(o n).
    Without (pooled):    σ²_e = MS_e, σ²_O = (MS_O − MS_e)/(p n), σ²_P = (MS_P − MS_e)/(o n).
    Negative estimates are set to 0 (listed in ``zeroed``).
    """
    if study_multiplier <= 0:
        raise ValueError("study_multiplier must be positive")
    p, o, n = n_parts, n_operators, n_replicates
    ms_p, ms_o = table.row(PART).ms, table.row(OPERATOR).ms
    ms_e = table.row(REPEATABILITY).ms
    raw: dict[str, float] = {REPEATABILITY: ms_e}
    if table.with_interaction:
        ms_po = table.row(INTERACTION).ms
        raw[INTERACTION] = (ms_po - ms_e) / n
        raw[OPERATOR] = (ms_o - ms_po) / (p * n)
        raw[PART] = (ms_p - ms_po) / (o * n)
    else:
        raw[OPERATOR] = (ms_o - ms_e) / (p * n)
        raw[PART] = (ms_p - ms_e) / (o * n)
    zeroed = tuple(k for k, v in raw.items() if v < 0)
    var = {k: max(v, 0.0) for k, v in raw.items()}
    var["reproducibility"] = var[OPERATOR] + var.get(INTERACTION, 0.0)
    var["total_grr"] = var[REPEATABILITY] + var["reproducibility"]
    var[TOTAL] = var["total_grr"] + var[PART]
    total_var, total_sd = var[TOTAL], math.sqrt(var[TOTAL])

    def comp(name: str) -> VarianceComponent:
        v = var[name]
        sd = math.sqrt(v)
        return VarianceComponent(
            name, v, 100.0 * v / total_var if total_var > 0 else math.nan, sd,
            study_multiplier * sd, 100.0 * sd / total_sd if total_sd > 0 else math.nan)

    sd_grr = math.sqrt(var["total_grr"])
    ndc = math.floor(NDC_FACTOR * math.sqrt(var[PART]) / sd_grr) if sd_grr > 0 else None
    return VarianceComponents(
        total_grr=comp("total_grr"), repeatability=comp(REPEATABILITY),
        reproducibility=comp("reproducibility"), operator=comp(OPERATOR),
        part_x_operator=comp(INTERACTION) if table.with_interaction else None,
        part_to_part=comp(PART), total=comp(TOTAL), study_multiplier=float(study_multiplier),
        ndc=ndc, zeroed=zeroed)


# ---------------------------------------------------------------------------- charts


def control_charts(y: np.ndarray, parts: tuple[str, ...] | None = None,
                   operators: tuple[str, ...] | None = None) -> tuple[ControlChart, ControlChart]:
    """X-bar and R charts by operator: one subgroup per part×operator cell (size = replicates).

    R chart: centre R̄, limits D3·R̄, D4·R̄. X-bar chart: centre the grand mean, limits ± A2·R̄.
    R̄ is the mean range over all subgroups (all operators), as in Minitab's charts by operator.
    """
    y = np.asarray(y, dtype=float)
    _check_array(y)
    p, o, n = y.shape
    if n not in CONTROL_CHART_CONSTANTS:
        raise ValueError(f"control-chart constants are tabulated for subgroup sizes 2..10, not {n}")
    a2, d3, d4 = CONTROL_CHART_CONSTANTS[n]
    parts = parts or tuple(map(str, range(p)))
    operators = operators or tuple(map(str, range(o)))
    means = y.mean(axis=2).T.ravel()          # operator-major, parts within
    ranges = np.ptp(y, axis=2).T.ravel()
    ops = tuple(operators[j] for j in range(o) for _ in range(p))
    pts = tuple(parts[i] for _ in range(o) for i in range(p))
    r_bar, grand = float(ranges.mean()), float(y.mean())
    xbar = ControlChart("xbar", ops, pts, tuple(map(float, means)), grand,
                        grand - a2 * r_bar, grand + a2 * r_bar, n)
    rchart = ControlChart("range", ops, pts, tuple(map(float, ranges)), r_bar,
                          d3 * r_bar, d4 * r_bar, n)
    return xbar, rchart


# ---------------------------------------------------------------------------- study


def gauge_rr(data: Any, *, alpha: float = 0.05, study_multiplier: float = 6.0,
             f_denominator: FDenominator = "interaction", value: str = "value",
             part: str = "part", operator: str = "operator",
             replicate: str | None = "replicate") -> GaugeRRResult:
    """Crossed gauge R&R study (ANOVA method) with the AIAG interaction-pooling rule.

    ``data``: a parts × operators × replicates array or a long table (see ``as_array``).
    """
    if not 0 < alpha < 1:
        raise ValueError(f"alpha must be in (0, 1), got {alpha}")
    y, parts, operators = as_array(data, value=value, part=part, operator=operator,
                                   replicate=replicate)
    p, o, n = y.shape
    full = anova_table(y, interaction=True, f_denominator=f_denominator)
    pooled = full.row(INTERACTION).p > alpha
    reduced = anova_table(y, interaction=False) if pooled else None
    comps = variance_components(reduced if pooled else full, p, o, n,
                                study_multiplier=study_multiplier)
    xbar, rchart = control_charts(y, parts, operators)
    return GaugeRRResult(parts, operators, n, float(alpha), full, reduced, pooled, comps,
                         xbar, rchart)
