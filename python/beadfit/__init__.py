"""beadfit: calibrate bead materials for granular crystals.

A 1D chain of spheres is struck; its solitary wave, filmed with a high-speed camera, gives
the material's dynamic Young's modulus E and Tsuji damping alpha (Hertz + Tsuji contact,
docs/model.md of the project), with honest uncertainty and the equivalent coefficient of
restitution. This package calls the Rust library (the one implementation, the same as the
``beadfit`` command line tool): every result, and every error message, is the binary's.

Functions
---------
simulate(setup)
    The forward model: series of displacement, velocity, force and energy.
observe(traces, setup)
    Displacement traces (files or arrays) to observations with sigmas and correlations.
fit(study)
    Bounded least-squares calibration of a study file (``beadfit fit``).
sample(study)
    The posterior (``beadfit sample``) as an ``arviz.InferenceData`` (chain = ensemble),
    or a dict of arrays without ArviZ.
restitution(alpha=...) / restitution(e=...)
    Tsuji's alpha and the coefficient of restitution, one from the other.

Units are SI everywhere (m, s, N, Pa, kg). Bad input raises ValueError with the message
the binary prints; Ctrl-C during ``sample`` raises KeyboardInterrupt and keeps the run's
checkpoint (``sample(..., resume=True)`` continues it).
"""

from __future__ import annotations

import json
import os
import sys
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Dict, List, Mapping, Optional, Sequence, Tuple, Union

import numpy as np

from . import _native

__all__ = [
    "Simulation",
    "Observations",
    "FitResult",
    "simulate",
    "observe",
    "fit",
    "sample",
    "calibrate",
    "restitution",
    "read_draws",
    "__version__",
]

__version__: str = _native.version()

PathLike = Union[str, "os.PathLike[str]"]
SetupLike = Union[PathLike, Mapping[str, Any]]


def _setup_args(setup: SetupLike) -> Tuple[Optional[str], Optional[str]]:
    """A setup as (path, JSON text): a path to a setup file, or a dict of its tables."""
    if isinstance(setup, Mapping):
        return None, json.dumps(setup)
    if isinstance(setup, (str, os.PathLike)):
        return os.fspath(setup), None
    raise TypeError(f"setup: a path or a dict of the setup file's tables, not {type(setup).__name__}")


@dataclass
class Simulation:
    """A simulated strike, sampled every ``[simulation] output_interval``.

    Arrays are sample-major: ``displacement[j, i]`` is bead ``i + 1`` at ``time[j]``;
    ``force[j, k]`` is contact ``k + 1`` (the last column the wall contact), Hertz plus
    damping; ``elastic_force`` the Hertz part alone. Energies in J; ``balance_error`` is
    K + P + D - W - E0, zero up to the integrator's error.
    """

    time: np.ndarray
    displacement: np.ndarray
    velocity: np.ndarray
    force: np.ndarray
    elastic_force: np.ndarray
    energy: Dict[str, np.ndarray]
    initial_energy: float
    observables: List[Dict[str, Any]]
    summary: Dict[str, Any]


def simulate(setup: SetupLike) -> Simulation:
    """Simulates a setup (a setup file's path, or a dict of its tables) as ``beadfit simulate``.

    ``observables`` lists each contact's incident pulse (arrival time, peak force) as
    the observation operator finds it on the simulated forces; ``summary`` is
    summary.json's content (wave speed, integrator counters, energy balance).
    """
    path, text = _setup_args(setup)
    d = _native.simulate(path=path, json=text)
    n = d["beads"]
    t = np.asarray(d["time"], dtype=float)

    def grid(key: str) -> np.ndarray:
        return np.asarray(d[key], dtype=float).reshape(len(t), n)

    return Simulation(
        time=t,
        displacement=grid("displacement"),
        velocity=grid("velocity"),
        force=grid("force"),
        elastic_force=grid("elastic_force"),
        energy={
            k: np.asarray(d[k], dtype=float)
            for k in ("kinetic", "potential", "dissipated", "balance_error")
        },
        initial_energy=float(d["initial_energy"]),
        observables=json.loads(d["observables"]),
        summary=json.loads(d["summary"]),
    )


@dataclass
class Observations:
    """Observations reduced from traces, with their sigmas (one row per observation).

    ``recording`` is the recording's name ("" for observations of one strike without
    recording names); ``kind`` is one of arrival_time_s, peak_force_n, peak_displacement_m, time_to_peak_s,
    wave_speed_m_s; ``index`` the contact or bead (0 for the wave speed).
    ``correlations`` holds (row a, row b, rho) of observations that share a bead's trace;
    ``unstable`` the observations left out because the noise decides what they measure;
    ``noise`` each bead's displacement noise sd, m; ``noise_summary`` the line on the
    camera's noise that ``beadfit observe`` prints (sds, neighbouring beads' correlation,
    reference frames); ``unmodelled`` the recordings a calibration on a fit (``at``) left
    out, with the reason; ``warnings`` the warnings ``beadfit observe`` prints (pulses cut
    or left out, records used in part), in its words.
    """

    recording: List[str]
    kind: List[str]
    index: np.ndarray
    value: np.ndarray
    sigma: np.ndarray
    correlations: List[Tuple[int, int, float]] = field(default_factory=list)
    unstable: List[Dict[str, Any]] = field(default_factory=list)
    noise: Dict[int, float] = field(default_factory=dict)
    unmodelled: List[Tuple[str, str]] = field(default_factory=list)
    noise_summary: str = ""
    warnings: List[str] = field(default_factory=list)

    def __len__(self) -> int:
        return len(self.value)


def _rows(rows: Sequence[Mapping[str, Any]]) -> Dict[str, Any]:
    return {
        "recording": [r["recording"] for r in rows],
        "kind": [r["kind"] for r in rows],
        "index": np.asarray([r["index"] for r in rows], dtype=int),
        "value": np.asarray([r["value"] for r in rows], dtype=float),
        "sigma": np.asarray([r["sigma"] for r in rows], dtype=float),
    }


def _traces_csv(columns: Mapping[str, Any]) -> str:
    """Columns (``time_s``, ``bead_N``, ...; 1-D arrays, NaN for a missing frame) as the
    text of a traces.csv, every value written to round-trip exactly."""
    if "time_s" not in columns:
        raise ValueError("traces given as arrays need a 'time_s' column (s) and bead_N columns (m)")
    names = ["time_s"] + [k for k in columns if k != "time_s"]
    cols = [np.asarray(columns[k], dtype=float) for k in names]
    length = len(cols[0])
    for k, c in zip(names, cols):
        if c.ndim != 1 or len(c) != length:
            raise ValueError(f"traces column {k!r}: a 1-D array of {length} values expected, got shape {c.shape}")
    lines = [",".join(names)]
    for j in range(length):
        lines.append(",".join("" if np.isnan(c[j]) else repr(float(c[j])) for c in cols))
    return "\n".join(lines) + "\n"


def observe(
    traces: Union[PathLike, Sequence[PathLike], Mapping[str, Any]],
    setup: SetupLike,
    *,
    same_strike: bool = False,
    out: Optional[PathLike] = None,
    at: Optional[PathLike] = None,
) -> Observations:
    """Reduces displacement traces to observations, as ``beadfit observe``.

    ``traces``: a traces.csv path, a list of them (each one recording, named by its file
    stem), or a dict ``{recording name: path or columns}`` where columns map ``time_s``
    (s) and ``bead_N`` (m, measured from the first frame) to 1-D arrays. With
    ``same_strike`` the recordings are cameras on one strike and are merged. ``out``
    also writes observations.csv (and its correlations file) there. ``at`` (a fit's
    folder or fit.json) calibrates the noise on the fitted model, the second pass of
    ``observe --at`` (docs/formats.md, "Noise calibrated on the fitted model"); recordings the fit
    had no point for are left out and listed in ``unmodelled``.
    """
    files: List[str] = []
    tables: List[Tuple[str, str]] = []
    if isinstance(traces, (str, os.PathLike)):
        files.append(os.fspath(traces))
    elif isinstance(traces, Mapping):
        for name, t in traces.items():
            if isinstance(t, (str, os.PathLike)):
                files.append(os.fspath(t))
            else:
                tables.append((str(name), _traces_csv(t)))
    else:
        files.extend(os.fspath(p) for p in traces)
    path, text = _setup_args(setup)
    d = json.loads(
        _native.observe(
            files,
            tables,
            setup_path=path,
            setup_json=text,
            same_strike=same_strike,
            out=None if out is None else os.fspath(out),
            at=None if at is None else os.fspath(at),
        )
    )
    return Observations(
        **_rows(d["observations"]),
        correlations=[(int(a), int(b), float(r)) for a, b, r in d["correlations"]],
        unstable=d["unstable"],
        # JSON writes a NaN (no estimate) as null.
        noise={int(b): float("nan") if s is None else float(s) for b, s in d["noise"]},
        unmodelled=[(str(n), str(why)) for n, why in d["unmodelled"]],
        noise_summary=str(d["noise_summary"]),
        warnings=[str(w) for w in d["warnings"]],
    )


class FitResult(dict):
    """fit.json's content (a dict), with the estimates at hand.

    ``estimates``, ``sd`` and ``ci95`` map each parameter's target (as the study names it)
    to its estimate, standard deviation and 95 % interval; ``restitution`` lists the
    equivalent coefficients of restitution with their intervals.
    """

    @property
    def estimates(self) -> Dict[str, float]:
        return {p["target"]: p["estimate"] for p in self["parameters"]}

    @property
    def sd(self) -> Dict[str, float]:
        return {p["target"]: p["sd"] for p in self["parameters"]}

    @property
    def ci95(self) -> Dict[str, Tuple[float, float]]:
        return {p["target"]: tuple(p["ci95"]) for p in self["parameters"]}

    @property
    def restitution(self) -> List[Dict[str, Any]]:
        return self["restitution"]


def fit(study: PathLike, *, out: Optional[PathLike] = None) -> FitResult:
    """Fits a study file (bounded least squares), as ``beadfit fit``; ``out`` also writes
    fit.json and fit.csv there."""
    text = _native.fit(os.fspath(study), out=None if out is None else os.fspath(out))
    return FitResult(json.loads(text))


def read_draws(out: PathLike) -> Dict[str, Any]:
    """Reads a ``sample`` folder's draws files (CmdStan layout, one file per ensemble,
    rows walker-major) into arrays of shape (chain, draw), keyed by beadfit's dotted
    names (the files' ``# column`` comments); ``lp__`` and ``accept_stat__`` as they are.
    """
    files = sorted(Path(out).glob("draws_chain_*.csv"), key=lambda p: int(p.stem.rsplit("_", 1)[1]))
    if not files:
        raise ValueError(f"{out}: no draws_chain_K.csv files (is it a finished `sample` folder?)")
    chains: List[np.ndarray] = []
    names: Optional[List[str]] = None
    for f in files:
        mapping: Dict[str, str] = {}
        header: Optional[List[str]] = None
        rows: List[str] = []
        with open(f, encoding="utf-8") as fh:
            for line in fh:
                if line.startswith("# column "):
                    ident, _, dotted = line[len("# column "):].strip().partition(" = ")
                    mapping[ident] = dotted
                elif line.startswith("#") or not line.strip():
                    continue
                elif header is None:
                    header = line.strip().split(",")
                else:
                    rows.append(line)
        if header is None:
            raise ValueError(f"{f}: no header row")
        these = [mapping.get(h, h) for h in header]
        if names is not None and these != names:
            raise ValueError(f"{f}: columns differ from {files[0]}'s")
        names = these
        chains.append(np.loadtxt(rows, delimiter=",", ndmin=2).reshape(len(rows), len(header)))
    lengths = {c.shape[0] for c in chains}
    if len(lengths) != 1:
        raise ValueError(f"{out}: the ensembles' files have different lengths {sorted(lengths)}")
    data = np.stack(chains)  # chain, draw, column
    assert names is not None
    return {n: data[:, :, i] for i, n in enumerate(names)}


def _inference_data(draws: Dict[str, np.ndarray], result: Dict[str, Any]):
    """The draws as ArviZ's InferenceData (or a dict of groups without ArviZ)."""
    report = result["report"]
    obs = _rows(result["observations"])
    labels = [f"{r}/{k}/{i}" for r, k, i in zip(obs["recording"], obs["kind"], obs["index"])]
    posterior: Dict[str, np.ndarray] = {}
    predicted: Dict[str, np.ndarray] = {}
    log_lik: List[np.ndarray] = []
    for name, x in draws.items():
        if name in ("lp__", "accept_stat__"):
            continue
        if name.startswith("predicted."):
            # predicted.[<recording>.]<kind>.<index>, labelled as the observations are.
            parts = name.split(".")[1:]
            predicted["/".join(([""] if len(parts) == 2 else []) + parts)] = x
        elif name.startswith("log_lik."):
            log_lik.append(x)
        else:
            posterior[name] = x
    groups: Dict[str, Any] = {
        "posterior": posterior,
        "sample_stats": {"lp": draws["lp__"], "acceptance_rate": draws["accept_stat__"]},
        "observed_data": {"y": obs["value"]},
        "constant_data": {"sigma": obs["sigma"]},
    }
    dims: Dict[str, List[str]] = {"y": ["observation"], "sigma": ["observation"]}
    coords: Dict[str, Any] = {"observation": labels}
    if labels and all(label in predicted for label in labels):
        # The model's noise-free prediction of every observation, per draw.
        groups["posterior"]["predicted"] = np.stack([predicted[x] for x in labels], axis=-1)
        dims["predicted"] = ["observation"]
    if log_lik:
        loo = report.get("loo") or {}
        recordings = loo.get("recordings") or [str(r + 1) for r in range(len(log_lik))]
        groups["log_likelihood"] = {"log_lik": np.stack(log_lik, axis=-1)}
        dims["log_lik"] = ["recording"]
        coords["recording"] = list(recordings)
    try:
        import arviz as az
    except ImportError:
        groups["coords"], groups["dims"], groups["report"] = coords, dims, report
        return groups
    idata = az.from_dict(
        posterior=groups["posterior"],
        sample_stats=groups["sample_stats"],
        observed_data=groups["observed_data"],
        constant_data=groups["constant_data"],
        log_likelihood=groups.get("log_likelihood"),
        coords=coords,
        dims=dims,
        attrs={"beadfit_version": report.get("beadfit_version", ""), "study": report.get("study", "")},
    )
    return idata


def _print_progress() -> Callable[[int, int, float, int], None]:
    """The default progress report: a line on sys.stderr at every tenth of the run (so a
    notebook shows it), as the binary prints when its output is not a terminal."""
    start = time.monotonic()
    state = {"iteration": 0, "tenth": -1}

    def report(iteration: int, total: int, acceptance: float, failures: int) -> None:
        if iteration < state["iteration"]:
            sys.stderr.write("sample: another run, refitting without one recording (PSIS-LOO)\n")
            state["tenth"] = -1
        state["iteration"] = iteration
        tenth = iteration * 10 // max(total, 1)
        if tenth > state["tenth"] or iteration == total:
            sys.stderr.write(
                f"sample: iteration {iteration}/{total} ({time.monotonic() - start:.0f} s), "
                f"acceptance {acceptance:.2f}, failures {failures}\n"
            )
            sys.stderr.flush()
            state["tenth"] = tenth

    return report


def sample(
    study: PathLike,
    *,
    out: Optional[PathLike] = None,
    resume: bool = False,
    progress: Union[bool, Callable[[int, int, float, int], None]] = True,
):
    """Samples a study's posterior, as ``beadfit sample``, into ``out`` (a new temporary
    folder by default; its path is in ``attrs["out"]``, or the dict's ``"out"``).

    Returns an ``arviz.InferenceData`` when ArviZ is installed: chain = ensemble (walkers
    of one ensemble are not independent chains), draw = walker-major (walker, step);
    ``posterior`` holds the parameters under the study's dotted names and the derived
    quantities (restitution), with ``predicted`` (chain, draw, observation), the model's
    noise-free prediction of every observation; ``sample_stats`` lp and acceptance_rate
    (1 where the walker's proposal was accepted); ``observed_data`` y and
    ``constant_data`` sigma; ``log_likelihood`` log_lik (chain, draw, recording) for
    per-recording studies, which ``arviz.loo`` reads. Without ArviZ, a dict of those
    groups, with ``report`` (posterior.json's content).

    ``progress``: True prints a line on sys.stderr at every tenth of the run; a callable
    is called as ``progress(iteration, total, acceptance, failures)`` at every hundredth
    (an exception it raises stops the run); False is silent.
    """
    out = tempfile.mkdtemp(prefix="beadfit-sample-") if out is None else os.fspath(out)
    callback = _print_progress() if progress is True else (progress or None)
    result = json.loads(_native.sample(os.fspath(study), out, resume=resume, progress=callback))
    idata = _inference_data(read_draws(out), result)
    if isinstance(idata, dict):
        idata["out"] = out
    else:
        idata.attrs["out"] = out
    return idata


def calibrate(
    campaign: PathLike,
    *,
    out: Optional[PathLike] = None,
    dry_run: bool = False,
    progress: Union[bool, Callable[[int, int, float, int], None]] = True,
) -> Dict[str, Any]:
    """Runs a campaign from the lab's files to the report, as ``beadfit calibrate``, into
    ``out`` (a new temporary folder by default); stages whose inputs and outputs are
    unchanged are kept, an interrupted run resumes.

    Returns a dict: ``out``; ``stages``, one dict per stage (``stage``, ``status``:
    ``"up_to_date"``, ``{"ran": why}`` or ``{"would_run": why}``, ``seconds``); ``warnings``;
    and when the report exists, ``report_dir``, ``headline``, ``results`` (the report's
    numbers: results.json's content) and ``idata``, the posterior as ``sample`` returns it.
    ``progress`` as ``sample``'s; the stage lines go to sys.stderr unless it is False.
    """
    out = tempfile.mkdtemp(prefix="beadfit-calibrate-") if out is None else os.fspath(out)
    callback = _print_progress() if progress is True else (progress or None)

    def log(line: str) -> None:
        sys.stderr.write(line + "\n")
        sys.stderr.flush()

    result = json.loads(
        _native.calibrate(
            os.fspath(campaign),
            out,
            dry_run=dry_run,
            progress=callback,
            log=log if progress is not False else None,
        )
    )
    result["out"] = out
    if "posterior_dir" in result:
        idata = _inference_data(
            read_draws(result["posterior_dir"]),
            {"report": result.pop("posterior"), "observations": result.pop("observations")},
        )
        result["idata"] = idata
    return result


def restitution(
    alpha: Optional[float] = None, e: Optional[float] = None, *, clip_tensile: bool = False
) -> float:
    """Tsuji's alpha to the coefficient of restitution e (``restitution(alpha=0.3)``), or e
    to alpha (``restitution(e=0.6)``), with the effective mass m* (docs/model.md); the
    clipped law (no tensile force) with ``clip_tensile``."""
    a, r = _native.restitution(alpha=alpha, e=e, clip_tensile=clip_tensile)
    return r if alpha is not None else a
