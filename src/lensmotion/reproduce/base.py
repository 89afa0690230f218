"""Result types of the reproduction: one compared number or claim, one figure, one experiment, and the run context."""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from lensmotion import units

__all__ = ["BASES", "Comparison", "FigureRef", "Table", "ExperimentResult", "Context", "relative_agreement",
           "json_number"]

#: What an agreement rests on. ``prediction``: nothing in the model was set from the compared number;
#: ``calibrated``: a model parameter (named) was set from it, so agreement is partly by fitting;
#: ``by_construction``: true of the model whatever its parameters (a check of the code, not of the physics).
BASES = ("prediction", "calibrated", "by_construction")


def json_number(value):
    """A float or int made JSON-safe: non-finite floats become None, numpy scalars plain Python numbers."""
    if isinstance(value, (bool, np.bool_)):
        return bool(value)
    if isinstance(value, (int, np.integer)):
        return int(value)
    if isinstance(value, (float, np.floating)):
        value = float(value)
        return value if math.isfinite(value) else None
    return value


@dataclass(frozen=True)
class Comparison:
    """One number or claim of the paper beside the value lensmotion obtained.

    Attributes
    ----------
    experiment : str
        Experiment name (``"fig6"``, ``"table1"``, ...).
    quantity : str
        What is compared, with its unit (e.g. ``"best-fit N at d=250, N_s=14 (px)"``).
    paper : float, str or None
        The paper's value, or its claim in words; None where the paper gives no number.
    lensmotion : float, str or bool
        What this reproduction obtained.
    tolerance : str
        The agreement criterion, stated in words (e.g. ``"within 10%"``).
    agrees : bool
        Whether the criterion holds.
    basis : {'prediction', 'calibrated', 'by_construction'}
        What the agreement rests on (:data:`BASES`).
    why : str
        One line saying why the row has that basis.
    parameter : str or None
        For ``calibrated``: the model parameter that was set from the compared number (None otherwise).
    """

    experiment: str
    quantity: str
    paper: object
    lensmotion: object
    tolerance: str
    agrees: bool
    basis: str
    why: str
    parameter: object = None

    def __post_init__(self):
        if self.basis not in BASES:
            raise ValueError(f"{self.experiment}: {self.quantity!r}: basis must be one of {', '.join(BASES)}, got "
                             f"{self.basis!r}")
        if not (isinstance(self.why, str) and self.why.strip()):
            raise ValueError(f"{self.experiment}: {self.quantity!r}: a comparison says why it has its basis")
        if (self.basis == "calibrated") != bool(self.parameter):
            raise ValueError(f"{self.experiment}: {self.quantity!r}: a calibrated row names the parameter set from "
                             "it, and only a calibrated row does")

    def to_dict(self):
        """The results.json entry: ``{experiment, quantity, paper, lensmotion, tolerance, agrees, basis, why,
        parameter}``."""
        return {"experiment": self.experiment, "quantity": self.quantity, "paper": json_number(self.paper),
                "lensmotion": json_number(self.lensmotion), "tolerance": self.tolerance,
                "agrees": bool(self.agrees), "basis": self.basis, "why": self.why, "parameter": self.parameter}


def relative_agreement(experiment, quantity, paper, value, relative_tolerance, *, basis, why, parameter=None):
    """A :class:`Comparison` that agrees when ``|value - paper| <= relative_tolerance * |paper|``.

    Parameters
    ----------
    experiment, quantity : str
    paper, value : float
    relative_tolerance : float
    basis, why, parameter
        As :class:`Comparison`.
    """
    agrees = bool(abs(float(value) - float(paper)) <= relative_tolerance * abs(float(paper)))
    return Comparison(experiment, quantity, float(paper), float(value), f"within {relative_tolerance:.0%}", agrees,
                      basis, why, parameter)


@dataclass(frozen=True)
class FigureRef:
    """A figure file written next to the report.

    Attributes
    ----------
    filename : str
        File name relative to the report folder (PNG).
    caption : str
        What the figure shows.
    """

    filename: str
    caption: str


@dataclass(frozen=True)
class Table:
    """A small table for the report (beyond the comparison table).

    Attributes
    ----------
    title : str
    headers : tuple of str
    rows : tuple of tuple
        Cells (numbers are formatted by the report with 4 significant digits).
    """

    title: str
    headers: tuple
    rows: tuple


@dataclass
class ExperimentResult:
    """Everything one experiment contributes to the report.

    Attributes
    ----------
    name : str
        Registry name.
    title : str
        Human-readable title (e.g. ``"Fig. 6: bar scan-line and the best-fit 1/sqrt PSF"``).
    summary : list of str
        Paragraphs (Markdown inline syntax allowed: ``code``, *emphasis*) explaining set-up and outcome.
    comparisons : list of Comparison
    figures : list of FigureRef
    tables : list of Table
    settings : dict
        The parameters the experiment ran with (JSON-ready).
    elapsed_s : float
        Wall time of the run.
    error : str or None
        Why the experiment could not run (None when it ran).
    """

    name: str
    title: str
    summary: list = field(default_factory=list)
    comparisons: list = field(default_factory=list)
    figures: list = field(default_factory=list)
    tables: list = field(default_factory=list)
    settings: dict = field(default_factory=dict)
    elapsed_s: float = 0.0
    error: str = None

    def compare(self, quantity, paper, value, tolerance, agrees, *, basis, why, parameter=None):
        """Append a :class:`Comparison` for this experiment and return it.

        Parameters
        ----------
        quantity : str
            What is compared, with its unit.
        paper : float, str or None
            The paper's value or claim.
        value : float, str or bool
            What this reproduction obtained.
        tolerance : str
            The agreement criterion in words.
        agrees : bool
            Whether the criterion holds.
        basis : {'prediction', 'calibrated', 'by_construction'}
            What the agreement rests on (:data:`BASES`).
        why : str
            One line saying why.
        parameter : str, optional
            The parameter set from the compared number (calibrated rows only).

        Returns
        -------
        Comparison
        """
        comparison = Comparison(self.name, quantity, paper, value, tolerance, bool(agrees), basis, why, parameter)
        self.comparisons.append(comparison)
        return comparison

    def compare_relative(self, quantity, paper, value, relative_tolerance, *, basis, why, parameter=None):
        """Append a relative-tolerance :class:`Comparison` (see :func:`relative_agreement`).

        Parameters
        ----------
        quantity : str
        paper, value : float
        relative_tolerance : float
            Agreement when ``|value - paper| <= relative_tolerance |paper|``.
        basis, why, parameter
            As :meth:`compare`.

        Returns
        -------
        Comparison
        """
        comparison = relative_agreement(self.name, quantity, paper, value, relative_tolerance, basis=basis, why=why,
                                        parameter=parameter)
        self.comparisons.append(comparison)
        return comparison

    @property
    def all_agree(self):
        """True when the experiment ran and every comparison agrees."""
        return self.error is None and all(comparison.agrees for comparison in self.comparisons)


@dataclass
class Context:
    """What every experiment gets: where to write, how big to run, the seed, optics and the task runner.

    Parameters
    ----------
    out_dir : pathlib.Path
        Report folder (figures are written here).
    quick : bool
        Run the reduced version (fewer repetitions, smaller images).
    seed : int
        Base seed; every random draw derives from it and the task's parameters (see :mod:`lensmotion.tasks`).
    optics : Optics, optional
        Lens-to-image geometry (default :func:`~lensmotion.reproduce.common.reproduction_optics`: g from the
        paper's one calibration pair).
    runner : optional
        Task runner from :func:`lensmotion.tasks.open_runner` (local pool or Dask); None runs tasks here.
    progress : bool
        Show progress bars on stderr.
    """

    out_dir: Path
    quick: bool = False
    seed: int = 0
    optics: units.Optics = None
    runner: object = None
    progress: bool = True

    def __post_init__(self):
        from lensmotion.reproduce.common import reproduction_optics

        self.out_dir = Path(self.out_dir)
        if self.optics is None:
            self.optics = reproduction_optics()

    def save_figure(self, figure, filename, caption):
        """Write a matplotlib figure as PNG into the report folder (atomically) and return its :class:`FigureRef`."""
        from lensmotion.plots import save_figure

        save_figure(figure, self.out_dir / filename)
        return FigureRef(filename, caption)

    def map(self, function, parameter_list, *, description="tasks"):
        """Run ``function(params, seed_sequence)`` for each parameter dict (on the runner when one is set).

        Results come back in the order of ``parameter_list`` and do not depend on the number of workers.

        Parameters
        ----------
        function : callable
            ``function(params, seed_sequence)``, importable by worker processes.
        parameter_list : list of dict
            One dict per task; each task's seed derives from the base seed and its dict.
        description : str, optional
            Label of the progress bar.
        """
        from lensmotion.tasks import run_tasks

        return run_tasks(function, parameter_list, base_seed=self.seed, runner=self.runner,
                         progress=self.progress, description=description)

    def clock(self):
        """Monotonic time (s), for ``elapsed_s``."""
        return time.perf_counter()
