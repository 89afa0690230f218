"""Parameter sweeps over lens-motion designs: the sweep configuration, its task and its table.

Every grid point and repeat is one seeded task of :mod:`lensmotion.tasks`, so a sweep gives the same numbers
in this process, on a local pool of 1 or 16 workers, or on a remote Dask scheduler.

A sweep configuration (TOML read with the standard library's ``tomllib``, or YAML with pyyaml, the ``yaml``
extra) names the grid of parabolic designs (``exposure_s``, ``displacement_positions``, ``n_segments``,
``velocity_px_per_s`` or ``velocity_m_per_s``), the number of ``repeats`` per grid point, the lens ``path``
(``ideal``: the commanded program; ``hil``: the firmware-in-the-loop simulation) and the ``metrics`` to record::

    [sweep]
    path = "hil"
    repeats = 3
    metrics = ["v_max", "psf_length", "fitted_n", "tracking_rms", "repeatability_rmse", "psnr_deblurred"]

    [grid]
    exposure_s = [0.3, 0.4, 0.5]
    displacement_positions = [1000]
    n_segments = [20]
    velocity_m_per_s = [0.0, 0.3]

:func:`run_sweep` writes ``<name>.csv`` (and ``<name>.parquet`` when pyarrow is installed) with one row per
grid point, and one PNG plot per metric, ``<name>_<metric>.png``; ``<name>`` is the configuration's ``name``
(``name`` in the ``sweep`` table, default the file name without its suffix).
"""

from __future__ import annotations

import csv
import io
import itertools
import math
import re
import tomllib
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from lensmotion import units
from lensmotion.atomic import write_bytes_atomic, write_text_atomic
from lensmotion.paths import input_file
from lensmotion.tasks import run_tasks

__all__ = [
    "METRICS",
    "GRID_KEYS",
    "SweepConfig",
    "load_config",
    "sweep_task",
    "run_sweep",
    "write_table",
]

#: Metrics a sweep can record, and the columns each adds to the table.
METRICS = {
    "v_max": ("v_max_positions_per_s", "v_max_px_per_s", "v_max_m_per_s"),
    "psf_length": ("psf_length_px",),
    "fitted_n": ("fitted_n_px", "invariance_l1"),
    "tracking_rms": ("tracking_rms_positions",),
    "repeatability_rmse": ("repeatability_rms_positions",),
    "psnr_deblurred": ("psnr_deblurred_db",),
}

#: Grid keys a sweep configuration may list (exactly one of the two velocity keys).
GRID_KEYS = ("exposure_s", "displacement_positions", "n_segments", "velocity_px_per_s", "velocity_m_per_s")

_PATHS = ("ideal", "hil")
#: Task parameters that determine a sweep run's random draws.
_SEED_KEYS = ("exposure_s", "displacement_positions", "n_segments", "velocity_px_per_s", "repeat", "path", "axis")


# ---------------------------------------------------------------------------------------------- configuration
@dataclass(frozen=True)
class SweepConfig:
    """A sweep: the grid of parabolic designs, repeats, path source and metrics.

    Attributes
    ----------
    grid : dict
        ``{key: tuple of values}`` for the keys of :data:`GRID_KEYS` (exposure_s, displacement_positions,
        n_segments required; at most one velocity key, default ``velocity_px_per_s = (0,)``).
    repeats : int
        Runs per grid point (different seeds); repeatability needs at least 2.
    path : {'ideal', 'hil'}
        Lens path source.
    metrics : tuple of str
        Keys of :data:`METRICS`.
    axis : {'x', 'y'}
        Lens and scene motion axis.
    seed : int
        Base seed.
    optics : Optics
        Lens-to-image geometry (converts m/s to px/s).
    name : str
        Label for plots and files.
    """

    grid: dict
    repeats: int = 1
    path: str = "ideal"
    metrics: tuple = ("v_max", "psf_length", "fitted_n")
    axis: str = "x"
    seed: int = 0
    optics: units.Optics = field(default_factory=units.Optics)
    name: str = "sweep"

    def __post_init__(self):
        unknown = sorted(set(self.grid) - set(GRID_KEYS))
        if unknown:
            raise ValueError(f"unknown grid key(s) {', '.join(unknown)}; allowed: {', '.join(GRID_KEYS)}")
        for key in ("exposure_s", "displacement_positions", "n_segments"):
            if key not in self.grid:
                raise ValueError(f"the grid needs '{key}'")
        if "velocity_px_per_s" in self.grid and "velocity_m_per_s" in self.grid:
            raise ValueError("give either velocity_px_per_s or velocity_m_per_s in the grid, not both")
        grid = {}
        for key, values in self.grid.items():
            values = values if isinstance(values, (list, tuple)) else [values]
            if len(values) == 0:
                raise ValueError(f"grid '{key}' is empty")
            for value in values:
                if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
                    raise ValueError(f"grid '{key}' must hold finite numbers, got {value!r}")
            if key == "n_segments" and not all(float(value).is_integer() and value >= 2 for value in values):
                raise ValueError(f"grid 'n_segments' must hold integers >= 2, got {list(values)}")
            if key in ("exposure_s", "displacement_positions") and not all(value > 0 for value in values):
                raise ValueError(f"grid '{key}' must hold positive numbers, got {list(values)}")
            grid[key] = tuple(int(v) if key == "n_segments" else float(v) for v in values)
        if "velocity_px_per_s" not in grid and "velocity_m_per_s" not in grid:
            grid["velocity_px_per_s"] = (0.0,)
        object.__setattr__(self, "grid", grid)
        if not (isinstance(self.repeats, int) and self.repeats >= 1):
            raise ValueError(f"repeats must be an integer >= 1, got {self.repeats!r}")
        if self.path not in _PATHS:
            raise ValueError(f"path must be one of {', '.join(_PATHS)}, got {self.path!r}")
        metrics = tuple(self.metrics)
        bad = [metric for metric in metrics if metric not in METRICS]
        if bad or not metrics:
            raise ValueError(f"unknown metric(s) {', '.join(bad) or '(none given)'}; allowed: {', '.join(METRICS)}")
        if "repeatability_rmse" in metrics and self.repeats < 2:
            raise ValueError("metric repeatability_rmse needs repeats >= 2")
        object.__setattr__(self, "metrics", metrics)
        if self.axis not in ("x", "y"):
            raise ValueError(f"axis must be 'x' or 'y', got {self.axis!r}")
        if not (isinstance(self.seed, int) and self.seed >= 0):
            raise ValueError(f"seed must be a non-negative integer, got {self.seed!r}")
        if not (isinstance(self.name, str) and _NAME_PATTERN.fullmatch(self.name) and ".." not in self.name):
            raise ValueError(f"name must be a plain file name (letters, digits, '.', '_' and '-', starting with a "
                             f"letter or digit, at most 100 characters, no '..' and no folder separators), since it "
                             f"names the output files inside --out; got {self.name!r}")

    @property
    def velocity_key(self):
        """The velocity grid key in use."""
        return "velocity_m_per_s" if "velocity_m_per_s" in self.grid else "velocity_px_per_s"

    def points(self):
        """Grid points as dicts (cartesian product in the order of :data:`GRID_KEYS`)."""
        keys = [key for key in GRID_KEYS if key in self.grid]
        return [dict(zip(keys, combination)) for combination in itertools.product(*(self.grid[k] for k in keys))]

    def tasks(self):
        """One parameter dict per (grid point, repeat): the design, the image velocity in px/s and the options."""
        tasks = []
        for point in self.points():
            if "velocity_m_per_s" in point:
                velocity_px_per_s = float(self.optics.object_velocity_to_px_per_s(point["velocity_m_per_s"]))
            else:
                velocity_px_per_s = point["velocity_px_per_s"]
            for repeat in range(self.repeats):
                tasks.append({**point, "velocity_px_per_s": velocity_px_per_s, "repeat": repeat, "path": self.path,
                              "axis": self.axis, "metrics": list(self.metrics), "optics": self.optics.to_dict()})
        return tasks


#: What a sweep ``name`` may be: it becomes ``<name>.csv`` and ``<name>_<metric>.png`` inside the output folder.
_NAME_PATTERN = re.compile(r"[A-Za-z0-9][A-Za-z0-9._-]{0,99}")


def _yaml_error_line(error):
    """One line for a PyYAML error: the problem at its line and column (1-based), and its context if any."""
    problem = getattr(error, "problem", None)
    mark = getattr(error, "problem_mark", None)
    if problem is None or mark is None:
        return " ".join(str(error).split())
    text = f"{problem} at line {mark.line + 1}, column {mark.column + 1}"
    context, context_mark = getattr(error, "context", None), getattr(error, "context_mark", None)
    if context:
        text += f" ({context}" + (f" at line {context_mark.line + 1}, column {context_mark.column + 1})"
                                  if context_mark is not None else ")")
    return text


def load_config(path):
    """Read a sweep configuration from TOML (``.toml``) or YAML (``.yaml``/``.yml``).

    The file has a ``sweep`` table (path, repeats, metrics, axis, seed, name), a ``grid`` table and an
    optional ``optics`` table (px_per_position, focal_length_mm, subject_distance_m).

    Parameters
    ----------
    path : str or os.PathLike
        The configuration file.

    Returns
    -------
    SweepConfig
    """
    path = input_file(path, "sweep configuration")
    suffix = path.suffix.lower()
    text = path.read_text(encoding="utf-8")
    if suffix == ".toml":
        try:
            data = tomllib.loads(text)
        except tomllib.TOMLDecodeError as error:
            raise ValueError(f"{path}: not valid TOML: {error}") from None
    elif suffix in (".yaml", ".yml"):
        try:
            import yaml
        except ImportError:
            raise ValueError(f"{path}: YAML configurations need pyyaml, which is not installed: pip install "
                             "'lensmotion[yaml]', or write the configuration as TOML") from None

        try:
            data = yaml.safe_load(text)
        except yaml.YAMLError as error:
            raise ValueError(f"{path}: not valid YAML: {_yaml_error_line(error)}") from None
    else:
        raise ValueError(f"{path}: sweep configuration must be .toml, .yaml or .yml")
    if not isinstance(data, dict) or "grid" not in data or not isinstance(data["grid"], dict):
        raise ValueError(f"{path}: the configuration needs a 'grid' table")
    sweep = data.get("sweep", {})
    if not isinstance(sweep, dict):
        raise ValueError(f"{path}: 'sweep' must be a table")
    unknown = sorted(set(sweep) - {"path", "repeats", "metrics", "axis", "seed", "name"})
    if unknown:
        raise ValueError(f"{path}: unknown [sweep] key(s) {', '.join(unknown)}")
    unknown = sorted(set(data) - {"sweep", "grid", "optics"})
    if unknown:
        raise ValueError(f"{path}: unknown table(s) {', '.join(unknown)}")
    try:
        optics = units.Optics(**data.get("optics", {}))
    except TypeError as error:
        raise ValueError(f"{path}: bad [optics] table: {error}") from error
    try:
        return SweepConfig(grid=data["grid"], optics=optics, name=str(sweep.get("name", path.stem)),
                           **{key: sweep[key] for key in ("path", "repeats", "metrics", "axis", "seed") if key in sweep})
    except ValueError as error:
        raise ValueError(f"{path}: {error}") from error


# ---------------------------------------------------------------------------------------------- the task
def _texture(rows, cols):
    """A textured test image in [0.05, 0.95] (the textured middle band of scikit-image's 'camera', tiled)."""
    from skimage import data

    camera = data.camera()[150:406].astype(np.float64) / 255.0
    reps = (-(-rows // camera.shape[0]), -(-cols // camera.shape[1]))
    return 0.05 + 0.9 * np.tile(camera, reps)[:rows, :cols]


def _psnr_after_deblur(profile_moving, static_fit_length, rng, *, rows=48, cols=384, noise_sigma=0.005):
    """PSNR (dB) of a texture blurred by ``profile_moving``, noised, and deblurred with the fitted 1/sqrt PSF.

    The sharp and deblurred images are aligned by the integer shift of best correlation (the global shift
    lens motion induces, which the paper removes by hand) and compared away from the borders.
    """
    from scipy.ndimage import convolve1d
    from skimage.metrics import peak_signal_noise_ratio

    from lensmotion.psf import sqrt_psf
    from lensmotion.restoration import richardson_lucy

    margin = max(len(profile_moving), static_fit_length) + 8
    sharp = _texture(rows, cols + 2 * margin)
    blurred = convolve1d(sharp, profile_moving, axis=1, mode="nearest")
    noisy = np.clip(blurred + rng.normal(0.0, noise_sigma, blurred.shape), 0.0, None)
    estimate = richardson_lucy(noisy, sqrt_psf(int(static_fit_length)), 30, workers=1)
    core = slice(margin, margin + cols)
    best = None
    for shift in range(-margin + 1, margin):
        shifted = estimate[:, margin + shift:margin + shift + cols]
        error = float(np.mean((shifted - sharp[:, core]) ** 2))
        if best is None or error < best[0]:
            best = (error, shift)
    shifted = estimate[:, margin + best[1]:margin + best[1] + cols]
    return float(peak_signal_noise_ratio(sharp[:, core], shifted, data_range=1.0))


def sweep_task(params, seed_sequence):
    """One sweep run: build the parabola, get its path (ideal or HIL), and compute the requested metrics.

    Parameters
    ----------
    params : dict
        A task from :meth:`SweepConfig.tasks`.
    seed_sequence : numpy.random.SeedSequence
        The task's seed (lens-model randomness and image noise).

    Returns
    -------
    dict
        The per-run metric columns, plus ``exposure_path_positions`` (the motion-axis path during the
        exposure, for repeatability) when requested.
    """
    from lensmotion import designers
    from lensmotion.invariance import invariance_distance
    from lensmotion.psf import path_psf
    from lensmotion.calibrate import fit_sqrt_length

    optics = units.Optics(**params["optics"])
    metrics = set(params["metrics"])
    axis = params["axis"]
    index = 0 if axis == "x" else 1
    program = designers.parabolic(params["exposure_s"], params["displacement_positions"], int(params["n_segments"]),
                                  axis=axis)
    lens_seed, noise_seed = seed_sequence.spawn(2)
    result = {}
    if params["path"] == "hil":
        from lensmotion import hil

        run = hil.simulate_program(program, rng=int(lens_seed.generate_state(1)[0]))
        if run.exposure_trigger_tick is None:
            raise RuntimeError(f"HIL run never exposed (faults: {run.faults}) for {params}")
        times_s, positions = run.exposure_path()
        tracking = run.rms_tracking_error_positions[axis]
    else:
        times_s, positions = program.exposure_path()
        tracking = 0.0
    velocity = (params["velocity_px_per_s"], 0.0) if axis == "x" else (0.0, params["velocity_px_per_s"])
    if "v_max" in metrics:
        v_max = float(designers.eq3_v_max_positions_per_s(params["exposure_s"], params["displacement_positions"],
                                                          params["n_segments"]))
        v_max_px = abs(float(optics.positions_to_px(v_max)))
        result.update(v_max_positions_per_s=v_max, v_max_px_per_s=v_max_px,
                      v_max_m_per_s=float(optics.px_per_s_to_object_velocity(v_max_px)))
    static = moving = None
    if metrics & {"psf_length", "fitted_n", "psnr_deblurred"}:
        static = path_psf(times_s, positions, optics=optics)
        moving = path_psf(times_s, positions, velocity, optics=optics)
    if "psf_length" in metrics:
        result["psf_length_px"] = float(abs(optics.positions_to_px(np.ptp(positions[:, index]))))
    if metrics & {"fitted_n", "psnr_deblurred"}:
        static_fit = fit_sqrt_length(static.profile(axis))
    if "fitted_n" in metrics:
        result["fitted_n_px"] = float(fit_sqrt_length(moving.profile(axis)).length_px)
        result["invariance_l1"] = float(invariance_distance(moving, static, axis=axis))
    if "tracking_rms" in metrics:
        result["tracking_rms_positions"] = float(tracking)
    if "psnr_deblurred" in metrics:
        result["psnr_deblurred_db"] = _psnr_after_deblur(moving.profile(axis), static_fit.length_px,
                                                         np.random.default_rng(noise_seed))
    if "repeatability_rmse" in metrics:
        result["exposure_path_positions"] = positions[:, index].astype(np.float64)
    return result


def _aggregate(config, tasks, results):
    """One table row per grid point: the parameters, the mean (and std over repeats) of each metric."""
    rows = []
    by_point = {}
    for task, result in zip(tasks, results):
        key = tuple(task[k] for k in config.grid)
        by_point.setdefault(key, (task, []))[1].append(result)
    for key, (task, runs) in by_point.items():
        row = {k: task[k] for k in config.grid}
        if config.velocity_key == "velocity_m_per_s":
            row["velocity_px_per_s"] = task["velocity_px_per_s"]
        row["repeats"] = len(runs)
        for metric in config.metrics:
            if metric == "repeatability_rmse":
                length = min(len(run["exposure_path_positions"]) for run in runs)
                stack = np.stack([run["exposure_path_positions"][:length] for run in runs])
                row["repeatability_rms_positions"] = float(np.sqrt(np.mean((stack - stack.mean(axis=0)) ** 2)))
                continue
            for column in METRICS[metric]:
                values = np.array([run[column] for run in runs], dtype=float)
                row[column] = float(values.mean())
                if len(runs) > 1:
                    row[f"{column}_std"] = float(values.std(ddof=1))
        rows.append(row)
    return rows


def write_table(rows, out_dir, stem="sweep"):
    """Write rows (list of flat dicts) as ``stem.csv`` (and ``stem.parquet`` if pyarrow is present), atomically.

    Parameters
    ----------
    rows : list of dict
        One flat dict per task (the columns are the union of their keys).
    out_dir : str or os.PathLike
        Output folder.
    stem : str, optional
        File name without suffix.

    Returns
    -------
    list of pathlib.Path
        The files written.
    """
    out_dir = Path(out_dir)
    columns = list(dict.fromkeys(key for row in rows for key in row))
    buffer = io.StringIO()
    writer = csv.DictWriter(buffer, fieldnames=columns, lineterminator="\n")
    writer.writeheader()
    for row in rows:
        writer.writerow({key: (repr(value) if isinstance(value, float) else value) for key, value in row.items()})
    written = [out_dir / f"{stem}.csv"]
    write_text_atomic(written[0], buffer.getvalue())
    try:
        import pyarrow
        import pyarrow.parquet as parquet
    except ImportError:
        return written
    table = pyarrow.Table.from_pylist(rows)
    sink = pyarrow.BufferOutputStream()
    parquet.write_table(table, sink)
    written.append(out_dir / f"{stem}.parquet")
    write_bytes_atomic(written[1], sink.getvalue().to_pybytes())
    return written


def _plot_metrics(config, rows, out_dir):
    """One PNG per metric column: the metric against the first grid key with several values."""
    from matplotlib.figure import Figure

    from lensmotion.plots import save_figure

    varying = [key for key in config.grid if len(config.grid[key]) > 1] or [next(iter(config.grid))]
    x_key = varying[0]
    others = [key for key in config.grid if key != x_key]
    written = []
    columns = [column for metric in config.metrics for column in
               (("repeatability_rms_positions",) if metric == "repeatability_rmse" else METRICS[metric])]
    for column in columns:
        figure = Figure(figsize=(6, 4), layout="constrained")
        axes = figure.add_subplot()
        groups = {}
        for row in rows:
            groups.setdefault(tuple(row[k] for k in others), []).append(row)
        for label_values, group in groups.items():
            group = sorted(group, key=lambda row: row[x_key])
            label = ", ".join(f"{k}={v:g}" for k, v in zip(others, label_values) if len(config.grid[k]) > 1)
            y = np.array([row[column] for row in group])
            x = np.array([row[x_key] for row in group])
            std = np.array([row.get(f"{column}_std", 0.0) for row in group])
            axes.errorbar(x, y, yerr=std if np.any(std) else None, marker="o", capsize=3, label=label or None)
        axes.set_xlabel(x_key)
        axes.set_ylabel(column)
        axes.set_title(f"{config.name}: {column} ({config.path} path)")
        axes.grid(alpha=0.3)
        if len(groups) > 1:
            axes.legend(fontsize=7)
        path = Path(out_dir) / f"{config.name}_{column}.png"
        save_figure(figure, path)
        written.append(path)
    return written


def run_sweep(config, out_dir, *, runner=None, progress=True):
    """Run a sweep and write its table and plots.

    Parameters
    ----------
    config : SweepConfig
    out_dir : str or pathlib.Path
        Output folder (created if missing).
    runner : optional
        From :func:`lensmotion.tasks.open_runner` (None: run here).
    progress : bool, optional
        Progress bar on stderr.

    Returns
    -------
    rows : list of dict
        One row per grid point.
    files : list of pathlib.Path
        Table and plot files written.
    """
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    tasks = config.tasks()
    results = run_tasks(sweep_task, tasks, base_seed=config.seed, runner=runner, progress=progress,
                        description=config.name, seed_keys=_SEED_KEYS)
    rows = _aggregate(config, tasks, results)
    files = write_table(rows, out_dir, stem=config.name)
    files += _plot_metrics(config, rows, out_dir)
    return rows, files
