"""The experiments of the reproduction, in report order, and the runner that calls them."""

from __future__ import annotations

import importlib
import time
import traceback

from lensmotion.reproduce.base import ExperimentResult

__all__ = ["EXPERIMENTS", "experiment_names", "resolve_names", "run_experiment", "run_experiments"]

#: Registry name -> (module under lensmotion.reproduce, one-line description). Each module defines
#: ``TITLE`` and ``run(context) -> ExperimentResult``.
EXPERIMENTS = {
    "eq3": ("eq3", "v_max against T and N_s; the invariant velocity range; doubling T vs N_s"),
    "fig4": ("fig4", "LED point trajectories through linear and parabolic (N_s=8) HIL lens motion: ringing"),
    "fig6": ("fig6", "bar scan-line: stationary, parabolic d=250 N_s=14, and the best-fit 1/sqrt blur (N=44)"),
    "fig5": ("fig5", "stationary textured object through parabolic motion, deblurred with Richardson-Lucy"),
    "fig7": ("fig7", "moving head at 0.3 m/s, T=300/400/500 ms, d=1000, N_s=20: invariance holds, then fails"),
    "fig8": ("fig8", "MTFs for d=500/1000/1500 (N=91/176/267), deblurred stationary object, noise amplification"),
    "table1": ("table1", "motion repeatability against d and N_s (10 HIL captures each), image and position RMSE"),
    "holdout": ("holdout", "held-out calibration: the noise model from d = 500 and 2500 predicts Table 1's rest; "
                           "g from one pair predicts the other N"),
    "mechanisms": ("mechanisms", "Table 1's image-domain trend against d: friction, PSD and force non-linearity, "
                                 "a mount resonance, coil heating"),
    "fig9": ("fig9", "cross-screen emulation with a '+' path vs an optical cross-screen filter"),
    "cho2010": ("cho2010", "Cho et al.'s orthogonal parabolic pair: the 2^-1.5 bound (T10); a scene moving in four "
                           "directions deblurred jointly, beside one parabola"),
    "beyond": ("beyond", "parabola, orthogonal pair, circle, coded and box exposures at equal exposure and light: MTF "
                         "minimum, noise gain, deblurred PSNR over object velocities"),
}


def experiment_names():
    """All experiment names in report order."""
    return list(EXPERIMENTS)


def resolve_names(names):
    """Expand ``all`` and check names; keeps report order and drops duplicates.

    Parameters
    ----------
    names : sequence of str
        Experiment names or ``all`` (empty means all).

    Raises
    ------
    ValueError
        Naming the unknown experiment(s) and the known ones.
    """
    names = list(names) or ["all"]
    if "all" in names:
        return experiment_names()
    unknown = [name for name in names if name not in EXPERIMENTS]
    if unknown:
        raise ValueError(f"unknown experiment(s) {', '.join(unknown)}; known: {', '.join(EXPERIMENTS)} or all")
    return [name for name in EXPERIMENTS if name in names]


def run_experiment(name, context):
    """Run one experiment; an exception becomes an :class:`ExperimentResult` with ``error`` set.

    Parameters
    ----------
    name : str
        Experiment name.
    context : Context
        Settings, seed, task runner and output folder of the run.

    Returns
    -------
    ExperimentResult
    """
    module_name, description = EXPERIMENTS[name]
    start = time.perf_counter()
    try:
        module = importlib.import_module(f"lensmotion.reproduce.{module_name}")
        result = module.run(context)
    except Exception as error:  # the report records the failure; the command's exit status says it failed
        result = ExperimentResult(name=name, title=description,
                                  error=f"{type(error).__name__}: {error}\n{traceback.format_exc(limit=4)}")
    result.elapsed_s = time.perf_counter() - start
    return result


def run_experiments(names, context, *, progress=None):
    """Run the named experiments in report order.

    Parameters
    ----------
    names : sequence of str
        Experiment names or ``all``.
    context : Context
    progress : callable, optional
        Called as ``progress(name)`` before each experiment.

    Returns
    -------
    list of ExperimentResult
    """
    results = []
    for name in resolve_names(names):
        if progress is not None:
            progress(name)
        results.append(run_experiment(name, context))
    return results
