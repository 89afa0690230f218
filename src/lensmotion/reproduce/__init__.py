"""Reproduction of McCloskey et al. (ICCP 2011): one module per experiment, a registry, and the report writer."""

from lensmotion.reproduce.base import Comparison, Context, ExperimentResult, FigureRef, Table
from lensmotion.reproduce.registry import EXPERIMENTS, experiment_names, resolve_names, run_experiment, run_experiments
from lensmotion.reproduce.report import write_report

__all__ = ["Comparison", "Context", "ExperimentResult", "FigureRef", "Table", "EXPERIMENTS", "experiment_names",
           "resolve_names", "run_experiment", "run_experiments", "write_report"]
