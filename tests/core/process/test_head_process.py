"""A head's process: a process per monitored nozzle, and the head's, which alone corrects, from
the nozzles' mean landing error."""

import numpy as np
import pytest

from dropwatch.config import ProcessSection
from dropwatch.process.head_process import HEAD, HeadProcess
from dropwatch.types import CorrectionProposal, Droplet, DropletStatus, EventKind, Velocity

IDS = ("A1", "A2", "A3")
OFFSETS = np.array([[0.0, 0.0, 0.0], [100.0, 0.0, 0.0], [200.0, 0.0, 0.0]])
SECTION = ProcessSection(subgroup_cycles=3, baseline_subgroups=2, settle_cycles=1,
                         landing_tolerance_um=None)


class Proportional:
    """Corrects the whole landing error, every subgroup."""

    def __init__(self):
        self.states = []

    def propose(self, state):
        self.states.append(state)
        return CorrectionProposal(dx_um=-state.error_um[0], dy_um=-state.error_um[1])


def nozzle_rows(cycle, rng, shift_um=(0.0, 0.0), dead=(), misdirect=None):
    """Each nozzle's two droplets (400 and 700 µs, 1 m/s down) at its offset + ``shift_um``."""
    rows = []
    for n, off in zip(IDS, OFFSETS):
        status = DropletStatus.MISSING if n in dead else DropletStatus.OK
        extra = np.array(misdirect[1] if misdirect and misdirect[0] == n else (0.0, 0.0, 0.0))
        ds = []
        for delay in (400.0, 700.0):
            p = off + extra + (shift_um[0], shift_um[1], -delay) + rng.normal(0, 0.2, 3)
            ds.append(Droplet(cycle, 0, 0.0, delay, status, *(p if n not in dead else
                                                               (np.nan,) * 3), nozzle=n))
        v = None if n in dead else Velocity(0.0, 0.0, -1.0)
        rows.append((n, ds, v))
    return rows


def test_the_heads_droplet_is_its_nozzles_mean_each_at_the_reference():
    hp = HeadProcess(SECTION, IDS, OFFSETS)
    rng = np.random.default_rng(0)
    rows = nozzle_rows(0, np.random.default_rng(0), shift_um=(3.0, -1.0))
    droplets, velocity = hp.head_droplets(rows)
    assert [d.nozzle for d in droplets] == [HEAD, HEAD]
    assert (droplets[0].x_um, droplets[0].y_um) == pytest.approx((3.0, -1.0), abs=0.5)
    assert velocity.vz_m_s == pytest.approx(-1.0)
    # a nozzle that did not jet is left out, not averaged in at its NaN
    rows = nozzle_rows(0, rng, shift_um=(3.0, -1.0), dead={"A2"})
    droplets, _ = hp.head_droplets(rows)
    assert droplets[0].x_um == pytest.approx(3.0, abs=0.5)
    # none jetted: missing
    rows = nozzle_rows(0, rng, dead=set(IDS))
    droplets, velocity = hp.head_droplets(rows)
    assert velocity is None and droplets[0].status is DropletStatus.MISSING


def test_the_head_corrects_from_its_nozzles_mean_landing_error_and_no_nozzle_does():
    policy = Proportional()
    hp = HeadProcess(SECTION, IDS, OFFSETS, policy)
    rng = np.random.default_rng(1)
    events = []
    baseline = 3 * 2
    for c in range(baseline + 3):
        # after the baseline one nozzle lands 6 µm off in x: the head's mean moves by 2 µm
        misdirect = ("A3", (6.0, 0.0, 0.0)) if c >= baseline else None
        _, samples, new = hp.observe(nozzle_rows(c, rng, misdirect=misdirect), c, float(c))
        events += new
    corrections = [e for e in events if e.kind is EventKind.CORRECTION]
    assert [e.details["nozzle"] for e in corrections] == [HEAD]
    assert corrections[0].details["dx_um"] == pytest.approx(-2.0, abs=0.3)
    assert [s.nozzle for s in samples.values()] == list(IDS)
    # the confirmed correction moves every nozzle: their charts take it out
    hp.take_correction((-2.0, 0.0), 0.0)
    assert [p.offset_um for p in hp.processes.values()] == [[-2.0, 0.0]] * 3
    assert hp.offset_um == [-2.0, 0.0]
    # and the nozzles settle with the head after its correction
    assert all(p.settle_until == hp.head.settle_until for p in hp.processes.values())


def test_without_a_process_section_only_health_is_watched():
    hp = HeadProcess(None, IDS, OFFSETS)
    rng = np.random.default_rng(2)
    events = []
    for c in range(4):
        head, samples, new = hp.observe(nozzle_rows(c, rng, dead={"A1"}), c, float(c))
        events += new
        assert head is None and set(samples.values()) == {None}
    assert [(e.kind, e.details["nozzle"]) for e in events] == [(EventKind.NOZZLE_FAULT, "A1")]
    assert hp.fault("A1") == "clogged" and hp.fault("A2") == ""
