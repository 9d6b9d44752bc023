"""A nozzle's process: where each measured droplet lands, the control charts of its landing
error, speed, trajectory angle and droplet volume, the nozzle's health, and the correction
policy's steps. Volume is watched, not corrected: the policy sees landing and speed.

Pure: the loop hands :meth:`NozzleProcess.observe` each cycle's droplets and velocity, and
records the sample and the events it returns. The statistics run on subgroups of
``subgroup_cycles`` landed cycles. The first ``baseline_subgroups`` set each chart's centre line
and sigma (and the targets the config leaves open): the process as it was qualified. From then
on every subgroup updates the charts, and the policy (if any) proposes a correction from it.
After a correction the next ``settle_cycles`` cycles are left out, while the printer applies it,
and no further correction is proposed while a target has not taken the last one.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from dropwatch.config import ProcessSection
from dropwatch.process.control_charts import Chart
from dropwatch.process.landing import (LandingError, land_one, measurement_covariance,
                                       predict_landing, stokes_tau_us, trajectory_angles_deg)
from dropwatch.process.nozzle_health import NozzleHealth
from dropwatch.process.statistics import RunningStats
from dropwatch.types import (CorrectionProposal, Droplet, DropletStatus, Event, EventKind,
                             ProcessSample, ProcessState, Velocity, sized_mean)
from dropwatch.units import m_s_to_um_per_us, mm_s_to_m_s

# What the charts watch, per landed cycle: the landing point's error from the target without
# the correction in effect (x, y µm: the nozzle's drift), the speed (m/s), the true
# trajectory angle from the vertical (degrees) and the cycle's mean droplet volume (pL; NaN in
# a cycle not sized, which the volume chart leaves out).
QUANTITIES = ("landing_x", "landing_y", "speed", "angle", "volume")
UNITS = {"landing_x": "µm", "landing_y": "µm", "speed": "m/s", "angle": "°", "volume": "pL"}
# The running statistics kept from the baseline on, in the order of a subgroup's row (after the
# target is subtracted): what the run summary and a policy's trend are made of.
STATISTICS = ("landing_error_x_um", "landing_error_y_um", "speed_m_s", "angle_deg",
              "angle_x_deg", "angle_y_deg", "volume_pl")
COLUMN = {q: STATISTICS.index(s) for q, s in zip(QUANTITIES, (
    "landing_error_x_um", "landing_error_y_um", "speed_m_s", "angle_deg", "volume_pl"))}
MIN_SIZED = 2  # sized cycles a subgroup needs for the volume chart to take it (a spread)
TIP_CYCLES = 20  # landed droplets whose traced tips fix the substrate's height
SIGMA_EVERY = 1000  # landings between two propagations of the landing point's uncertainty


@dataclass
class _Subgroup:
    # per landed cycle: landing x, y (µm), speed (m/s), true, XZ and YZ angles (°), volume (pL)
    rows: list = field(default_factory=list)
    missing: int = 0


class NozzleProcess:
    """The process statistics and the closed loop of one nozzle.

    The substrate lies ``standoff_um`` below the nozzle tip. Positions are in the calibration's
    stage frame, in which the tip is not the stage position but where each droplet came from:
    its first position traced back along its velocity to the jetting pulse. The first
    TIP_CYCLES landed droplets each use their own trace; the substrate is then fixed at their
    mean, so a later change of speed (the drive) or of the tip's height (thermal drift) changes
    the flight, as it does on the printer.

    ``policy``: a :class:`dropwatch.roles.Policy`, or None to watch without correcting."""

    def __init__(self, section: ProcessSection, policy=None) -> None:
        self.section = section
        self.nozzle = section.nozzle
        self.label = f"nozzle {self.nozzle}"  # how its events' messages begin
        self.policy = policy
        self.substrate_z_um: float | None = None  # fixed once TIP_CYCLES droplets traced it
        self._tip_sum_um, self._tips = 0.0, 0
        self.tau_us = (stokes_tau_us(section.droplet_diameter_um)
                       if section.droplet_diameter_um else None)
        self.scan_m_s = np.array([*map(mm_s_to_m_s, section.scan_velocity_mm_s), 0.0])
        self.target_um = section.target_um
        self.target_speed_m_s = section.target_speed_m_s
        self.target_volume_pl = section.target_volume_pl
        self.offset_um = [0.0, 0.0]
        self.drive_offset_V = 0.0
        self.charts: dict[str, Chart] = {}
        self.stats = {q: RunningStats() for q in STATISTICS}  # since the baseline, whole run
        self._trend = [RunningStats(), RunningStats()]  # landing error since the last correction
        self._baseline: list[np.ndarray] = []
        self._group = _Subgroup()
        self._settle_until = -1
        self.health = NozzleHealth(section)
        self._beyond = self._held = False
        self._carried_um_per_us = m_s_to_um_per_us(self.scan_m_s)
        self._landed = 0
        self._sigma_um = (math.nan, math.nan)

    @property
    def baselined(self) -> bool:
        return bool(self.charts)

    @property
    def settle_until(self) -> int:
        """The first cycle after the settling of the last correction it proposed."""
        return self._settle_until

    def hold_until(self, cycle: int) -> None:
        """Settle until ``cycle``: a correction another process proposed (a head's) moves
        this nozzle too."""
        self._settle_until = max(self._settle_until, cycle)

    def summary(self) -> dict[str, dict[str, float]]:
        """Per statistic since the baseline: mean, standard deviation and the trend per 1000
        landed cycles (least squares)."""
        return {name: {"mean": st.mean, "std": st.std,
                       "trend_per_1000": st.trend_per_sample * 1000.0, "n": st.n}
                for name, st in self.stats.items() if st.n}

    # -- one cycle ------------------------------------------------------------------------------

    def observe(self, droplets, velocity: Velocity | None, cycle: int, t_s: float,
                corrections_in_flight: int = 0) -> tuple[ProcessSample | None, list[Event]]:
        """The cycle's process sample (None: no droplet to land) and the events it raises.

        ``corrections_in_flight``: corrections sent that a target has not taken yet. While
        there are any, the policy is not asked for more (anti-windup: a link that is down would
        otherwise collect a queue of steps that all apply when it is back); ``settle_cycles``
        start again once the last is taken."""
        first = droplets[0]
        if corrections_in_flight:
            self._held = True
        elif self._held:
            self._held = False
            self._settle_until = cycle + self.section.settle_cycles
            self._group = _Subgroup()
        events: list[Event] = []
        fault = self.health.observe(first.status)
        if fault is not None:
            events.append(fault.event(self.nozzle, cycle, t_s, self.label))
        # A correction the printer applies between a cycle's two droplets bends its velocity
        # (a 2 µm step over 300 µs is 7 mm/s): no verdict on the landing while one settles. (A
        # correction held up in flight is not applied yet: those cycles are steady.)
        settling = cycle < self._settle_until
        sample = None
        if first.status is DropletStatus.OK and velocity is not None:
            sample = self._sample(droplets, velocity, settling)
        if sample is not None and not settling:
            events += self._tolerance(sample, cycle, t_s)
        if not settling and first.status in (DropletStatus.OK, DropletStatus.MISSING):
            if sample is not None:
                v = (velocity.vx_m_s, velocity.vy_m_s, velocity.vz_m_s)
                self._group.rows.append((sample.landing_x_um, sample.landing_y_um,
                                         math.sqrt(sum(c * c for c in v)), sample.angle_deg,
                                         sample.angle_x_deg, sample.angle_y_deg,
                                         sized_mean(droplets, "volume_pl")))
            else:
                self._group.missing += first.status is DropletStatus.MISSING
            if len(self._group.rows) >= self.section.subgroup_cycles:
                events += self._close_subgroup(cycle, t_s)
        return sample, events

    def _sample(self, droplets, velocity: Velocity, settling: bool) -> ProcessSample | None:
        first = droplets[0]
        if velocity.vz_m_s >= 0.0:
            return None  # measured rising: a fault of the jet or the measurement, not a landing
        v = (velocity.vx_m_s + self.scan_m_s[0], velocity.vy_m_s + self.scan_m_s[1],
             velocity.vz_m_s)
        position = (first.x_um, first.y_um, first.z_um)
        substrate_z_um = self._substrate(first, velocity)
        landed = land_one(position, v, substrate_z_um, drag_tau_us=self.tau_us)
        if landed is None:
            return None  # rising, or already below the substrate: not a droplet that lands
        if self._landed % SIGMA_EVERY == 0:
            self._sigma_um = self._landing_sigma(droplets, position, v, substrate_z_um)
        self._landed += 1
        # The head's scan velocity is carried by the droplet; it moved the head for the first
        # delay too, before the droplet was seen.
        x = landed[0] + self._carried_um_per_us[0] * first.delay_us
        y = landed[1] + self._carried_um_per_us[1] * first.delay_us
        ex = ey = math.nan
        if self.target_um is not None:
            ex, ey = x - self.target_um[0], y - self.target_um[1]
        ax, ay, a = trajectory_angles_deg(velocity)
        return ProcessSample(self.nozzle, x, y, *self._sigma_um, ex, ey, landed[2], ax, ay, a,
                             *self.offset_um, self.drive_offset_V, settling)

    def _substrate(self, first: Droplet, velocity: Velocity) -> float:
        """The substrate's height: from this droplet's own traced tip until TIP_CYCLES droplets
        have traced it, then their mean. The trace is straight: the flight's deceleration by
        drag over the first delay (~2 % of it for a 60 µm droplet) moves the traced tip by a
        constant, which the learned target absorbs."""
        if self.substrate_z_um is not None:
            return self.substrate_z_um
        tip_z_um = first.z_um - float(m_s_to_um_per_us(velocity.vz_m_s)) * first.delay_us
        self._tip_sum_um += tip_z_um
        self._tips += 1
        if self._tips == TIP_CYCLES:
            self.substrate_z_um = self._tip_sum_um / self._tips - self.section.standoff_um
        return tip_z_um - self.section.standoff_um

    def _landing_sigma(self, droplets, position, v, substrate_z_um) -> tuple[float, float]:
        """The landing point's σ (x, y µm) propagated from the measurement. Its Jacobian barely
        moves between droplets of one nozzle, so it is taken every SIGMA_EVERY landings only:
        the propagation costs ~0.5 ms, the landing itself a few µs."""
        dt_us = abs(droplets[1].delay_us - droplets[0].delay_us)
        cov = measurement_covariance(self.section.position_sigma_um, dt_us)
        try:
            landing = predict_landing(position, v, substrate_z_um, drag_tau_us=self.tau_us,
                                      covariance=cov)
        except LandingError:
            return self._sigma_um
        return float(landing.sigma_um[0]), float(landing.sigma_um[1])

    def _event(self, kind: EventKind, cycle: int, t_s: float, message: str, **details) -> Event:
        return Event(kind, cycle=cycle, t_s=t_s, message=f"{self.label}: {message}",
                     details={"nozzle": self.nozzle, **details})

    def _tolerance(self, sample: ProcessSample, cycle: int, t_s: float) -> list[Event]:
        tol = self.section.landing_tolerance_um
        if tol is None or self.target_um is None:
            return []
        miss = math.hypot(sample.error_x_um, sample.error_y_um)
        if miss <= tol:
            return []
        return [self._event(EventKind.OUT_OF_TOLERANCE, cycle, t_s,
                            f"lands {miss:.1f} µm from its target (landing_tolerance_um "
                            f"{tol:g})", landing_um=[sample.landing_x_um, sample.landing_y_um],
                            error_um=[sample.error_x_um, sample.error_y_um])]

    # -- one subgroup ---------------------------------------------------------------------------

    def _close_subgroup(self, cycle: int, t_s: float) -> list[Event]:
        group, self._group = self._group, _Subgroup()
        rows = np.array(group.rows, dtype=float)
        missing_fraction = group.missing / (group.missing + len(rows))
        if not self.baselined:
            self._baseline.append(rows)
            if len(self._baseline) >= self.section.baseline_subgroups:
                self._set_baseline()
            return []
        values = self._values(rows)
        # The landing charts watch the nozzle's own drift: the landing error with the offset in
        # effect taken out (a head offset moves the landing point by itself), which the closed
        # loop would otherwise hide from them until it ran out of range.
        charted = values.copy()
        charted[:, 0] -= self.offset_um[0]
        charted[:, 1] -= self.offset_um[1]
        events: list[Event] = []
        signals = []
        for k, name in enumerate(STATISTICS):
            for x in values[:, k]:
                if x == x:  # a cycle not sized has no volume
                    self.stats[name].update(x)
        for name, chart in self.charts.items():
            column = charted[:, COLUMN[name]]
            column = chart.charted(column[np.isfinite(column)])  # only volumes may be NaN
            if column is None:  # too few cycles of the subgroup were sized
                continue
            out, new = chart.update(column)
            if out:
                signals.append(name)
            if new:
                text, details = chart.describe(column)
                events.append(self._event(EventKind.PROCESS_DRIFT, cycle, t_s, text,
                                          quantity=name, mean=float(column.mean()), **details))
        for k in range(2):
            for x in values[:, k]:
                self._trend[k].update(x)
        if self.policy is None or self._held:
            return events
        state = ProcessState(
            nozzle=self.nozzle, cycle=cycle, cycles=len(rows),
            error_um=(float(values[:, 0].mean()), float(values[:, 1].mean())),
            error_std_um=(float(values[:, 0].std(ddof=1)), float(values[:, 1].std(ddof=1))),
            speed_error_m_s=float(values[:, 2].mean() - self.target_speed_m_s),
            speed_std_m_s=float(values[:, 2].std(ddof=1)),
            trend_um_per_cycle=(self._trend[0].trend_per_sample,
                                self._trend[1].trend_per_sample),
            offset_um=(self.offset_um[0], self.offset_um[1]), drive_offset_V=self.drive_offset_V,
            signals=tuple(signals), missing_fraction=missing_fraction)
        try:
            proposal = self.policy.propose(state)
        except Exception as exc:  # a broken policy costs its correction, not the statistics
            return events + [self._event(EventKind.PLUGIN_FAULT, cycle, t_s,
                                         f"correction policy failed: {type(exc).__name__}: "
                                         f"{exc}", role="policy", error=str(exc))]
        return events + self._apply(proposal, state, cycle, t_s)

    def _values(self, rows: np.ndarray) -> np.ndarray:
        """Subgroup rows as the charted quantities: landing error, speed, angle."""
        out = rows.copy()
        out[:, 0] -= self.target_um[0]
        out[:, 1] -= self.target_um[1]
        return out

    def _set_baseline(self) -> None:
        """Targets (where the config leaves them open) and chart limits from the baseline."""
        groups = self._baseline
        grand = np.mean([g.mean(axis=0) for g in groups], axis=0)
        if self.target_um is None:
            self.target_um = (float(grand[0]), float(grand[1]))
        if self.target_speed_m_s is None:
            self.target_speed_m_s = float(grand[2])
        centres = {"landing_x": 0.0, "landing_y": 0.0, "speed": self.target_speed_m_s,
                   "angle": float(grand[3])}
        for name in QUANTITIES[:4]:
            self.charts[name] = Chart.from_baseline(
                name, UNITS[name], [g[:, COLUMN[name]] for g in groups], centres[name],
                self.section)
        self._volume_chart(groups)
        self._baseline = []

    def _volume_chart(self, groups: list[np.ndarray]) -> None:
        """The volume chart, from the baseline's subgroups that had MIN_SIZED sized cycles;
        none when fewer than two did (size off): nothing to watch."""
        sized = [v[np.isfinite(v)] for v in (g[:, COLUMN["volume"]] for g in groups)]
        sized = [v for v in sized if len(v) >= MIN_SIZED]
        if len(sized) < 2:
            return
        if self.target_volume_pl is None:
            self.target_volume_pl = float(np.mean([v.mean() for v in sized]))
        self.charts["volume"] = Chart.from_baseline("volume", UNITS["volume"], sized,
                                                    self.target_volume_pl, self.section)

    def _apply(self, proposal: CorrectionProposal | None, state: ProcessState, cycle: int,
               t_s: float) -> list[Event]:
        """The correction and limit events of a proposal; the step counts once confirmed."""
        events: list[Event] = []
        if proposal is None:
            self._beyond = False
            return events
        if proposal.beyond and not self._beyond:
            events.append(self._event(
                EventKind.CORRECTION_LIMIT, cycle, t_s,
                f"cannot correct {', '.join(proposal.beyond)} within the policy's limits"
                f"{': ' + proposal.message if proposal.message else ''}; operator needed",
                beyond=list(proposal.beyond), error_um=list(state.error_um),
                speed_error_m_s=state.speed_error_m_s, offset_um=list(state.offset_um),
                drive_offset_V=state.drive_offset_V))
        self._beyond = bool(proposal.beyond)
        if not proposal.any_step:
            return events
        # Not counted here: the offset in effect changes when the target confirms the step
        # (take_correction), by what it applied, so a refused or clipped step is never counted.
        self._settle_until = cycle + 1 + self.section.settle_cycles
        self._trend = [RunningStats(), RunningStats()]
        events.append(self._event(
            EventKind.CORRECTION, cycle, t_s,
            f"correct by dx {proposal.dx_um:+.2f} µm, dy {proposal.dy_um:+.2f} µm, drive "
            f"{proposal.d_drive_V:+.3f} V (landing error {state.error_um[0]:+.2f}, "
            f"{state.error_um[1]:+.2f} µm; speed error {state.speed_error_m_s:+.4f} m/s)",
            dx_um=proposal.dx_um, dy_um=proposal.dy_um, dz_um=0.0, d_drive_V=proposal.d_drive_V))
        return events

    def take_correction(self, total_um, drive_V: float) -> None:
        """The correction in effect, as the correction target confirmed it (after a step was
        applied, refused or clipped) or as its ledger restored it at start: head offset totals
        (stage x, y, µm) and the drive change (V)."""
        self.offset_um = [float(total_um[0]), float(total_um[1])]
        self.drive_offset_V = float(drive_V)


def for_config(core, policy=None) -> NozzleProcess | None:
    """The process of a config's core sections (None without a ``process`` section)."""
    if core.process is None:
        return None
    return NozzleProcess(core.process, policy)
