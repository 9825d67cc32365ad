"""What the procedure found: the ultimate points, the loop gain, the gain scan, the
robustness of each loop, and the whole TuningResult."""

from __future__ import annotations

import dataclasses
from typing import Any

from .. import robustness as rb
from ..control import Controller
from ..session import Run
from .settings import TuningSettings


@dataclasses.dataclass
class Ultimate:
    """Where a gain-like parameter makes the loop oscillate permanently."""

    value: float  # the ultimate parameter: 1/Ti (rad/s) or Kp (V/m)
    omega: float  # the oscillation frequency there, rad/s
    bracket: tuple[float, float]
    runs: list[Run]
    backed_off: int = 0


@dataclasses.dataclass
class LoopGain:
    """Section 2's loop gain k = Kp_bar: given, or found from P step responses."""

    value: float
    source: str  # "given" or "found"
    runs: list[Run] = dataclasses.field(default_factory=list)
    x_ref: float | None = None
    """The tuning step's reference position: the user's, or halved where the drive limited
    the P step (steps 1 and 2 and the ZN search run on it)."""
    reason: str | None = None
    """Why k was taken below the ultimate gain, where a sustained oscillation ended the
    search (None: the overshoot rule found it)."""
    slope: float | None = None
    """dM / d ln k of the P steps that bracketed ``k_overshoot`` (percentage points of
    overshoot past the reference per unit of ln k; None where k was given, the ultimate
    gain ended the search, or the steps do not tell it, :func:`~.loop_gain._slope`): it
    places step 2's first step up (:func:`~.steps.gain`)."""


@dataclasses.dataclass
class GainScan:
    Kp: float
    M: float
    zeta: float
    phi_m_deg: float
    points: list[tuple[float, Run]]
    confirmation: Run
    note: str | None = None
    """Why the choice is marginal (on an edge of the scan, M never crossing the target)."""


PARTS = ("pilead", "zn", "comparison", "robustness")
"""The independent parts of ``tune``: the paper's steps 1-3, the Ziegler-Nichols baseline,
the comparison of Section 4 (which runs with whatever controllers the others gave), and
the robustness experiment on each of those controllers."""


@dataclasses.dataclass
class Robustness:
    """The measured robustness of one final loop: its margins, the step response at the
    operating point the experiment was designed from, and the robustness run itself."""

    margins: rb.Margins
    step: Run
    run: Run
    duration: float
    """Plant time of the robustness runs of this loop (repeats included), s."""
    refine: Run | None = None
    """The denser second run around sharp peaks of |L|, where one was needed."""


@dataclasses.dataclass
class Baseline:
    """One method of the bench beside the paper's (:mod:`pilead_fmi.tuning.methods`): what
    identified the plant for it, the controller its rule gave, and that controller's
    evaluation (the comparison's steps and press, its measured margins); ``error`` says in
    one line why it gave none where it could not run."""

    method: str
    source: str
    """What its rule was fed: ``relay``, ``P step``, ``frequency response``."""
    controller: Controller | None = None
    runs: list[Run] = dataclasses.field(default_factory=list)
    """The experiments that identified the plant for it (shared between methods)."""
    model: dict[str, float] = dataclasses.field(default_factory=dict)
    """What the rule read: Ku, Tu; or the IPD model's kv and theta; or omega_c."""
    evaluation: list[tuple[str, Run]] = dataclasses.field(default_factory=list)
    robustness: Robustness | None = None
    error: str | None = None
    verdict: Any = None
    """The :class:`~pilead_fmi.tuning.verdicts.Verdict` on its controller, as on the paper's."""

    @property
    def plant_seconds(self) -> float:
        """Plant time of the identification (the tuning itself), s."""
        return float(sum(r.trace.n * r.trace.dt for r in self.runs))


@dataclasses.dataclass
class TuningResult:
    """Everything the procedure found; :mod:`pilead_fmi.report` turns it into JSON."""

    settings: TuningSettings
    loop_gain: LoopGain | None = None
    ti_search: Ultimate | None = None
    Ti: float | None = None
    gain: GainScan | None = None
    pi: Controller | None = None
    pi_lead: Controller | None = None
    zn: Ultimate | None = None
    pid: Controller | None = None
    evaluation: list[tuple[str, Run]] = dataclasses.field(default_factory=list)
    robustness: dict[str, Robustness] = dataclasses.field(default_factory=dict)
    robustness_status: dict[str, dict[str, str | None]] = dataclasses.field(
        default_factory=dict)
    """Per loop: ``status`` ("measured", "not measured" where no excitation the travel holds
    was found, "failed") and its ``reason``; a loop not measured does not fail the part."""
    parts: dict[str, bool] = dataclasses.field(default_factory=dict)
    """Which of :data:`PARTS` this command ran and whether each finished."""
    errors: dict[str, str] = dataclasses.field(default_factory=dict)
    """Why a part did not finish."""
    unmeasured: dict[str, str] = dataclasses.field(default_factory=dict)
    """Why the robustness of a loop could not be measured, by its name."""
    pi_paper: Controller | None = None
    """The PI of step 2 where the PI with room replaced it (``pi`` is the one run)."""
    room: Any = None
    """The PI with room (:class:`~pilead_fmi.tuning.guards.Room`), where it was needed."""
    pi_paper_robustness: Robustness | None = None
    """The measured robustness of ``pi_paper``."""
    lead_paper: Controller | None = None
    """The paper's PI-Lead (step 3); ``pi_lead`` is the one run (adapted, or None)."""
    lead_guard: Any = None
    """The Lead's guard (:class:`~pilead_fmi.tuning.guards.LeadGuard`), where it ran."""
    verdicts: dict[str, Any] = dataclasses.field(default_factory=dict)
    """The :class:`~pilead_fmi.tuning.verdicts.Verdict` of each controller."""
    recommended: Any = None
    """The :class:`~pilead_fmi.tuning.verdicts.Recommendation` (``tune`` only)."""
    relay: Any = None
    """The relay experiment's :class:`~pilead_fmi.relay.RelayResult`, where it ran."""
    relay_seed: Any = None
    """The same relay where it seeded the searches (``relay = on``), else None."""
    relay_error: str | None = None
    """Why the seeding relay gave no seed, where it ran and could not finish."""
    seeds: list[Any] = dataclasses.field(default_factory=list)
    """The :class:`~pilead_fmi.tuning.seed.Seed` of each seeded search, in order."""
    baselines: dict[str, Baseline] = dataclasses.field(default_factory=dict)
    """The bench's methods beside ZN (``--baselines``), by name."""

    def __repr__(self) -> str:
        """One line (the fields hold every tick of every run: a notebook would print them)."""
        found = [f"{k} {v:.4g}" for k, v in (("Ti", self.Ti),
                                               ("Kp", self.gain.Kp if self.gain else None),
                                               ("Ku", self.zn.value if self.zn else None))
                 if isinstance(v, float)]
        parts = ", ".join(f"{p} {'done' if ok else 'stopped'}" for p, ok in self.parts.items())
        return (f"<TuningResult {'; '.join(found) or 'nothing found yet'}"
                f"{'; ' + parts if parts else ''}; {len(self.evaluation)} comparison runs>")
