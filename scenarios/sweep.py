"""Parameter sweeps: closed loops over scenario x TTC x friction x speed x seeds x controllers, on Dask.

`SweepSpec` is the grid; every name and value is checked (`SweepSpec.check`) before anything runs. Each cell
(one closed loop) is a Dask task: by default on a `distributed.LocalCluster` with one single-threaded worker
process per core (OpenMP threads = 1 in each), or on an existing cluster (`scheduler="tcp://HOST:PORT"`,
workers with `pip install mmppi`). A worker builds its kernels in its own build cache (`codegen.build`:
per machine, locked, verified), so workers need no shared file system; results come back to the client,
which writes them.

Output directory:

* `cells/<cell id>.json` -- one finished cell: its axis values, the flattened metrics, where and with
  what it ran. Written atomically by the client as each cell finishes; a rerun of the same sweep skips the
  cells that have one (resume after a crash or Ctrl-C). It also keeps the run's whole summary and a compact
  20 Hz track (`compact_track`: time, position, velocity, mode shares) for the campaign figures.
* `runs.parquet` (pyarrow) and `runs.csv` -- the tidy table: one row per finished cell, rewritten at the
  end of every sweep from all cell files.
* `sweep.json` -- the spec of the last sweep.

`mmppi plot-sweep DIR` (`scenarios.sweep_figures`) draws the success maps from the table.
"""

from __future__ import annotations

import contextlib
import hashlib
import itertools
import json
import logging
import math
import os
import platform
import subprocess
import time
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

from scenarios import catalog
from scenarios.actuation import ACTUATIONS, DEFAULT_ACTUATION
from scenarios.runner import write_json_atomic

log = logging.getLogger("mmppi")  # progress and notes: stderr via the CLI (-v/-q); results: stdout

#: the grid's axes, in the order of a cell id
AXES = ("scenario", "ttc_s", "mu", "speed_mps", "seed", "controller")
PLANTS = ("double-track", "commonroad-std")
#: the largest grid a sweep accepts (a typo in a range must not queue a million runs)
MAX_CELLS = 100_000


def parse_values(text: str | None, name: str) -> tuple[float, ...]:
    """`"1.4:2.2:0.1"` (start:stop:step, stop included) or `"0.3,0.5,0.8"` as floats; None: ()."""
    if text is None or not str(text).strip():
        return ()
    text = str(text).strip()
    try:
        if ":" in text:
            parts = [float(v) for v in text.split(":")]
            if len(parts) != 3:
                raise ValueError
            start, stop, step = parts
            if not (step > 0 and stop >= start and all(math.isfinite(v) for v in parts)):
                raise ValueError
            n = int(math.floor((stop - start) / step + 1e-9)) + 1
            values = tuple(round(start + i * step, 10) for i in range(n))
        else:
            values = tuple(float(v) for v in text.split(","))
    except ValueError:
        raise ValueError(f"--{name} {text!r}: expected start:stop:step (stop >= start, step > 0) or a "
                         "comma-separated list of numbers") from None
    if not all(math.isfinite(v) for v in values):
        raise ValueError(f"--{name} {text!r}: values must be finite")
    if len(set(values)) != len(values):  # a repeated value would run (and count) its cells twice
        twice = sorted({v for v in values if values.count(v) > 1})
        raise ValueError(f"--{name} {text!r}: {', '.join(f'{v:g}' for v in twice)} given more than once")
    return values


@dataclass(frozen=True)
class SweepSpec:
    """The grid. Empty `ttc_s`, `mu`, `speed_mps`: the scenario's own value (one cell on that axis)."""

    scenarios: tuple[str, ...]
    ttc_s: tuple[float, ...] = ()
    mu: tuple[float, ...] = ()
    speed_mps: tuple[float, ...] = ()
    seeds: int = 1
    first_seed: int = 0
    controllers: tuple[str, ...] = ("mmppi", "mppi")
    backend: str = "c"
    plant: str = "double-track"
    samples: int = 2600
    actuation: str = DEFAULT_ACTUATION
    # (key, value) pairs of `MPPISettings` fields for the sampling controllers (`--setting`)
    overrides: tuple[tuple[str, Any], ...] = ()
    faults: Any = None  # `scenarios.faults.Faults`, added to each scenario's own
    nlp_settings: Any = None  # `mmppi.nlp.NLPSettings` for the "nlp" controller
    latency: bool = False  # each input takes effect after its measured solve time
    task: Any = None  # `scenarios.user_files.Task` of a vehicle file

    def check(self) -> None:
        """Every name and value, before anything runs (ValueError naming the bad one)."""
        from mmppi.settings import BACKENDS
        from scenarios.closed_loop import CONTROLLERS, check_friction_belief, run_faults

        if not self.scenarios:
            raise ValueError("a sweep needs at least one --scenario")
        for name, values in (("scenario", self.scenarios), ("controllers", self.controllers)):
            if len(set(values)) != len(values):
                twice = sorted({v for v in values if values.count(v) > 1})
                raise ValueError(f"--{name}: {', '.join(twice)} given more than once")
        bad = [c for c in self.controllers if c not in CONTROLLERS]
        if bad or not self.controllers:
            raise ValueError(f"unknown controller(s) {bad or list(self.controllers)}; choose from "
                             f"{', '.join(CONTROLLERS)}")
        if self.backend not in BACKENDS:
            raise ValueError(f"--backend {self.backend!r}: choose from {', '.join(BACKENDS)}")
        if self.plant not in PLANTS:
            raise ValueError(f"--plant {self.plant!r}: choose from {', '.join(PLANTS)}")
        if self.actuation not in ACTUATIONS:
            raise ValueError(f"--actuation {self.actuation!r}: choose from {', '.join(ACTUATIONS)}")
        for name in ("seeds", "samples"):
            if not isinstance(getattr(self, name), int) or getattr(self, name) < 1:
                raise ValueError(f"--{name} {getattr(self, name)!r}: must be an integer >= 1")
        if self.first_seed < 0:
            raise ValueError(f"--first-seed {self.first_seed}: must be >= 0")
        from mmppi.nlp import NLPSettings
        from mmppi.settings import MPPISettings
        from scenarios.faults import Faults

        if "seed" in dict(self.overrides):
            raise ValueError("--setting seed=...: the seed is the sweep's axis (--seeds, --first-seed)")
        MPPISettings.from_dict(dict(self.overrides), where="--setting", exclude=("seed",))
        for key in ("backend", "samples"):  # the runs would refuse the contradiction, one cell at a time
            given = dict(self.overrides).get(key, getattr(self, key))
            if given != getattr(self, key):
                raise ValueError(f"--setting {key}={given!r} and the sweep's {key} = {getattr(self, key)!r} "
                                 f"disagree: give one (set the spec's {key})")
        if any(c != "nlp" for c in self.controllers):  # --samples as the sampling controllers will check it
            try:
                MPPISettings.from_dict({**dict(self.overrides), "samples": self.samples})
            except ValueError as err:
                raise ValueError(f"--samples {self.samples}: {err}") from None
        if self.faults is not None and not isinstance(self.faults, Faults):
            raise ValueError(f"faults must be a scenarios.faults.Faults, got {type(self.faults).__name__}")
        if self.nlp_settings is not None and not isinstance(self.nlp_settings, NLPSettings):
            raise ValueError(f"nlp_settings must be an NLPSettings, got {type(self.nlp_settings).__name__}")
        n = self.n_cells
        if n > MAX_CELLS:
            raise ValueError(f"the grid has {n} cells (limit {MAX_CELLS}); use fewer values")
        names: dict[str, str] = {}
        for name in self.scenarios:
            base = catalog.load(name)  # an unknown name or a bad file fails here
            check_friction_belief(run_faults(base, self.faults), self.task)
            if base.name in names and names[base.name] != name:
                # tables and run folders key on the scenario's name: two files of one name would merge
                raise ValueError(f"scenarios {names[base.name]!r} and {name!r} are both named {base.name!r}; "
                                 "give each file its own name")
            names[base.name] = name
            for ttc, mu, speed in itertools.product(self.ttc_s or (None,), self.mu or (None,),
                                                    self.speed_mps or (None,)):
                base.with_overrides(mu, ttc, speed)  # ranges and the reveal checked by the scenario itself

    @property
    def n_cells(self) -> int:
        """An upper bound (the grid with every seed); `cells()` may hold fewer (`seeded`)."""
        return (len(self.scenarios) * max(1, len(self.ttc_s)) * max(1, len(self.mu))
                * max(1, len(self.speed_mps)) * self.seeds * len(self.controllers))

    def seeded(self, controller: str, scenario: str) -> bool:
        """Whether the seed changes a run: it seeds the sampling controllers and the state noise; the NLP
        MPC without state noise is deterministic, so its other seeds would be copies of one run, counted as
        independent runs in the tables (it runs the first seed only)."""
        if controller != "nlp":
            return True
        from scenarios.closed_loop import run_faults

        # the file's, with --fault over them (state_noise=false too)
        return run_faults(catalog.load(scenario), self.faults).state_noise

    def cells(self) -> list[dict[str, Any]]:
        """Every cell: the axis values (None: the scenario's own) and a stable id."""
        out = []
        # per scenario and controller, not per cell: each reads the scenario's file
        digests = {scen: catalog.file_digest(scen) for scen in self.scenarios}
        seeded = {(ctl, scen): self.seeded(ctl, scen) for ctl in self.controllers for scen in self.scenarios}
        for scen, ttc, mu, speed, seed, ctl in itertools.product(
                self.scenarios, self.ttc_s or (None,), self.mu or (None,), self.speed_mps or (None,),
                range(self.first_seed, self.first_seed + self.seeds), self.controllers):
            if seed != self.first_seed and not seeded[ctl, scen]:
                continue
            cell = {"scenario": scen, "ttc_s": ttc, "mu": mu, "speed_mps": speed, "seed": seed,
                    "controller": ctl}
            cell["cell_id"] = cell_id(cell, self, digests[scen])
            out.append(cell)
        return out


def cell_id(cell: dict[str, Any], spec: SweepSpec, scenario_digest: str) -> str:
    """A short stable hash of the cell's axis values, of everything else that decides its result (the
    scenario file's contents among them: `scenario_digest`, its `catalog.file_digest`), and of the code's
    version: the git commit and a hash of the uncommitted changes to tracked files (`code_version`), so a
    cell is reused only by the same code."""
    extra = [spec.backend, spec.plant, spec.samples, spec.actuation, repr(spec.overrides),
             repr(spec.faults.changes if spec.faults is not None else {}),
             repr(asdict(spec.nlp_settings)) if spec.nlp_settings is not None else "", spec.latency,
             repr(spec.task.as_summary()) if spec.task is not None else "", _commit(), scenario_digest]
    key = json.dumps([cell[a] for a in AXES] + extra, default=repr)
    return hashlib.sha256(key.encode()).hexdigest()[:16]


_COMMIT: list[str | None] = []


def _commit() -> str | None:
    if not _COMMIT:
        _COMMIT.append(code_version())
    return _COMMIT[0]


def run_cell(cell: dict[str, Any], spec: SweepSpec) -> dict[str, Any]:
    """One closed loop (runs in a worker); its row of the tidy table, with the whole summary under
    "summary" (kept in the cell file, not in the table)."""
    from mmppi.settings import MPPISettings
    from scenarios.closed_loop import run_closed_loop

    t0 = time.time()
    scenario = catalog.load(cell["scenario"]).with_overrides(cell["mu"], cell["ttc_s"], cell["speed_mps"])
    controller, overrides = cell["controller"], dict(spec.overrides)
    settings = None
    if controller == "nlp":
        settings = spec.nlp_settings
    elif overrides:
        settings = MPPISettings.from_dict({"backend": spec.backend, "samples": spec.samples, **overrides,
                                           "seed": cell["seed"]})  # the cell's seed, whatever overrides say
    result = run_closed_loop(scenario, controller, spec.backend, cell["seed"], spec.samples, spec.plant,
                             spec.latency, settings=settings, faults=spec.faults, actuation=spec.actuation,
                             task=spec.task)
    s = result.summary
    s["settings_overrides"] = overrides
    return {**cell, **flatten_summary(s), **_host(), "started_utc": _utc(t0), "wall_s": time.time() - t0,
            "summary": s, "track": compact_track(result.trace)}


#: the trace channels a cell keeps for the campaign figures, with their rounding (decimals); plus each mode's
#: share of the weight, w_<mode>, to 3 decimals
TRACK_CHANNELS = {"t_s": 3, "x_m": 2, "y_m": 2, "vx_mps": 2, "vy_mps": 2}
#: keys of a cell file that are not columns of the table
NOT_COLUMNS = ("summary", "track")


def compact_track(trace: dict[str, Any]) -> dict[str, list[float]]:
    """The 20 Hz trace's channels of `TRACK_CHANNELS` and the mode shares, rounded (about 12 kB of JSON
    for a 10 s run): what `scenarios.campaign_figures` draws. Channels a trace lacks are left out."""
    import numpy as np

    from mmppi.modes import MODES

    channels = {**TRACK_CHANNELS, **{f"w_{m}": 3 for m in MODES}}
    return {key: np.round(np.asarray(trace[key], dtype=float), digits).tolist()
            for key, digits in channels.items() if key in trace}


def flatten_summary(s: dict[str, Any]) -> dict[str, Any]:
    """The summary metrics as flat columns (the axes as they ran: the scenario's own where not swept)."""
    from mmppi.modes import MODES

    row = {"mu_used": s["mu"], "ttc_used_s": s["ttc_s"], "speed_used_mps": s["initial_speed_mps"]}
    for key in ("success", "valid", "collision", "off_road", "loss_of_control", "stopped",
                "stopped_before_first_obstacle", "end", "min_clearance_m", "max_abs_sideslip_deg",
                "max_abs_yaw_rate_radps", "max_lateral_accel_mps2", "final_speed_mps",
                "speed_at_first_obstacle_mps", "fallback_steps", "modes_active_steps", "mode_relief_steps",
                "sim_time_s",
                "nlp_solver", "version"):
        row[key] = s.get(key)
    for key in ("mean", "p99", "max"):
        row[f"solve_{key}_ms"] = s["solve_ms"][key]
    for m in MODES:
        row[f"mode_share_max_{m}"] = s.get("mode_share_max", {}).get(m)
    return row


def _host() -> dict[str, Any]:
    """Where a cell ran (computed once per worker process)."""
    global _HOST
    if _HOST is None:
        from mmppi.bench import machine_info

        info = machine_info()
        _HOST = {"host": platform.node(), "cpu": info.get("cpu"), "cores": info.get("cores"),
                 "gpu": info.get("gpu"), "python": info.get("python"), "cc": info.get("cc")}
    return {**_HOST, "omp_threads": os.environ.get("OMP_NUM_THREADS")}


_HOST: dict[str, Any] | None = None


def _utc(t: float) -> str:
    return time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime(t))


def git_commit() -> str | None:
    """The checkout's commit, None unless the code runs from its own git checkout (an install inside some
    other repository, e.g. a venv in a project's folder, would report that repository's commit)."""
    top = _git("rev-parse", "--show-toplevel").strip()
    if not top or Path(top).resolve() != Path(__file__).resolve().parents[1]:
        return None
    return _git("rev-parse", "--short", "HEAD").strip() or None


def code_version() -> str | None:
    """The git commit, with "+dirty-<hash>" when tracked files other than the docs (*.md, docs/) have
    uncommitted changes (the hash of that `git diff HEAD`, so two different experiments on one commit
    differ, and editing RESULTS.md during a sweep does not invalidate its cells). Untracked files are not
    seen."""
    commit = git_commit()
    if commit is None:  # a pip install or a tarball: the code itself decides
        return f"nogit-{source_digest()}"
    diff = _git("diff", "HEAD", "--", ".", ":(exclude)*.md", ":(exclude)docs")
    if not diff:
        return commit
    return f"{commit}+dirty-{hashlib.sha256(diff.encode()).hexdigest()[:8]}"


#: the packages whose code decides a run's result (`source_digest`)
CODE_PACKAGES = ("model", "codegen", "mmppi", "scenarios")
CODE_SUFFIXES = (".py", ".c", ".cu", ".json", ".toml", ".xml")


def source_digest() -> str:
    """A hash of every code and data file of the packages (`CODE_PACKAGES`: .py, .c, .cu, .json, .toml,
    .xml), the code version where there is no git: a cell is then reused only by the same code."""
    root = Path(__file__).resolve().parents[1]
    h = hashlib.sha256()
    for package in CODE_PACKAGES:
        for path in sorted((root / package).rglob("*")):
            if path.suffix in CODE_SUFFIXES and "__pycache__" not in path.parts:
                h.update(str(path.relative_to(root)).encode())
                h.update(path.read_bytes())
    return h.hexdigest()[:12]


def _git(*args: str) -> str:
    """A git command's stdout, run at the checkout's root ("" outside a checkout)."""
    try:
        return subprocess.run(["git", *args], capture_output=True, text=True,
                              cwd=Path(__file__).resolve().parents[1], timeout=10).stdout
    except (OSError, subprocess.SubprocessError):
        return ""


def done_cells(out_dir: Path) -> dict[str, dict[str, Any]]:
    """The finished cells in `out_dir/cells` by id (unreadable files are ignored: their cell reruns)."""
    rows = {}
    for path in sorted((out_dir / "cells").glob("*.json")):
        try:
            row = json.loads(path.read_text())
        except (OSError, json.JSONDecodeError):
            continue
        rows[row.get("cell_id", path.stem)] = row
    return rows


def write_table(out_dir: Path, done: dict[str, dict[str, Any]] | None = None) -> Path:
    """`runs.parquet` and `runs.csv` from every finished cell (`done`, else read from `out_dir`); the
    parquet path."""
    import pandas as pd

    done = done_cells(out_dir) if done is None else done
    rows = [{k: v for k, v in row.items() if k not in NOT_COLUMNS} for row in done.values()]
    df = pd.DataFrame(rows)
    parquet = out_dir / "runs.parquet"
    tmp = parquet.with_suffix(".parquet.tmp")
    df.to_parquet(tmp, index=False)
    os.replace(tmp, parquet)
    csv_tmp = out_dir / "runs.csv.tmp"
    df.to_csv(csv_tmp, index=False)
    os.replace(csv_tmp, out_dir / "runs.csv")
    return parquet


def _bar(k: int, n: int, t0: float, width: int = 30) -> str:
    elapsed = time.perf_counter() - t0
    eta = elapsed / k * (n - k) if k else float("nan")
    filled = int(width * k / n) if n else width
    return f"[{'#' * filled}{'.' * (width - filled)}] {k}/{n}  elapsed {elapsed:.0f} s  ETA {eta:.0f} s"


def run_sweep(spec: SweepSpec, out_dir: Path, scheduler: str | None = None, workers: int | None = None,
              progress: bool = True, on_result: Any = None) -> Path:
    """Run the cells of `spec` not yet in `out_dir`; write the table; return its path.

    On Dask (a LocalCluster of `workers` processes, default one per core, or the cluster at `scheduler`);
    `workers=0`: one after the other in this process (no Dask). `on_result(row)` is called for each cell
    as it finishes. Ctrl-C cancels what is queued; the cells finished so far are kept and a rerun resumes.
    """
    spec.check()
    out_dir.mkdir(parents=True, exist_ok=True)
    with folder_lock(out_dir):
        return _run_sweep_locked(spec, out_dir, scheduler, workers, progress, on_result)


_HELD: set[Path] = set()  # folders whose lock this process holds (re-entrant: an inner hold is a no-op)


@contextlib.contextmanager
def folder_lock(out_dir: Path) -> Any:
    """Hold `out_dir/.lock` (an advisory lock the system drops when the process ends): a second sweep or
    campaign into the same folder is an error, not a mix of two tables. Re-entrant within a process (the
    CLI takes it before it copies the settings in, the campaign and the sweep again)."""
    import fcntl

    key = Path(out_dir).resolve()
    if key in _HELD:
        yield
        return
    Path(out_dir).mkdir(parents=True, exist_ok=True)
    handle = open(key / ".lock", "w")  # noqa: SIM115 - held for the whole sweep
    try:
        try:
            fcntl.flock(handle, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            raise ValueError(f"{out_dir}: another sweep or campaign is writing to this folder") from None
        _HELD.add(key)
        try:
            yield
        finally:
            _HELD.discard(key)
    finally:
        handle.close()


def _run_sweep_locked(spec: SweepSpec, out_dir: Path, scheduler: str | None, workers: int | None,
                      progress: bool, on_result: Any) -> Path:
    (out_dir / "cells").mkdir(exist_ok=True)
    for stale in ("runs.csv", "runs.parquet"):  # an interrupted sweep must not leave the last one's table
        (out_dir / stale).unlink(missing_ok=True)
    write_json_atomic(out_dir / "sweep.json", asdict(spec))
    done = done_cells(out_dir)
    cells = spec.cells()
    todo = [c for c in cells if c["cell_id"] not in done]
    say = log.info if progress else (lambda *a, **k: None)
    say(f"sweep: {len(cells)} cells, {len(cells) - len(todo)} already done in {out_dir}, {len(todo)} to run")
    if len(cells) < spec.n_cells:
        log.info("sweep: the NLP MPC is deterministic without state noise: it runs the first seed only")
    commit = _commit()
    t0 = time.perf_counter()

    def finished(row: dict[str, Any], k: int) -> None:
        row["commit"] = commit
        write_json_atomic(out_dir / "cells" / f"{row['cell_id']}.json", row)
        clear = row["min_clearance_m"]
        ttc = row["ttc_used_s"]
        axes = (f"ttc {ttc} " if ttc is not None else "") + f"mu {row['mu_used']} "
        if spec.speed_mps:  # the speed only where it is swept (every scenario has one)
            axes += f"speed {row['speed_used_mps']:g} m/s "
        say(f"{_bar(k, len(todo), t0)}  {row['scenario']} {row['controller']} {axes}seed {row['seed']}: "
            f"{'success' if row['success'] else 'FAIL'} "
            f"({row['end']}, clearance {'n/a' if clear is None else f'{clear:.2f} m'})")
        if on_result is not None:
            on_result(row)

    if todo and workers == 0 and scheduler is None:
        for k, cell in enumerate(todo, 1):
            finished(run_cell(cell, spec), k)
    elif todo:
        _run_on_dask(todo, spec, scheduler, workers, finished, say)
    done = done_cells(out_dir)
    ours = {c["cell_id"] for c in cells}
    foreign = len(set(done) - ours)
    if foreign:
        # cells of another grid, commit, setting or scenario file in the same folder: never pooled
        log.warning(f"sweep: {foreign} cell file(s) in {out_dir / 'cells'} are not of this sweep (another "
                    "commit, setting or grid); the table leaves them out")
    done = {k: v for k, v in done.items() if k in ours}
    path = write_table(out_dir, done)
    say(f"wrote {path} and {out_dir / 'runs.csv'} ({len(done)} rows)")
    return path


def _run_on_dask(todo: list[dict[str, Any]], spec: SweepSpec, scheduler: str | None, workers: int | None,
                 finished: Any, say: Any) -> None:
    import dask
    from distributed import Client, LocalCluster, as_completed

    cluster = None
    if scheduler is None:
        # one single-threaded worker process per core; OpenMP and BLAS threads 1 in each
        n = workers or os.cpu_count() or 1
        env = {"OMP_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1", "MPLBACKEND": "Agg"}
        with dask.config.set({"distributed.nanny.pre-spawn-environ": env,
                              "distributed.worker.daemon": False}):
            cluster = LocalCluster(n_workers=min(n, len(todo)), threads_per_worker=1, processes=True,
                                   dashboard_address=None)
        client = Client(cluster)
    else:
        client = Client(scheduler)
    done = 0
    futures = [client.submit(run_cell, cell, spec, key=f"cell-{cell['cell_id']}", pure=False)
               for cell in todo]
    try:
        for future in as_completed(futures):
            done += 1
            finished(future.result(), done)
    except KeyboardInterrupt:
        log.warning(f"\ninterrupted: {done} of {len(todo)} cells finished and kept; rerun the same command "
                    "to resume")
        client.cancel(futures)
        raise
    finally:
        client.close()
        if cluster is not None:
            cluster.close()


__all__ = ["AXES", "SweepSpec", "cell_id", "done_cells", "flatten_summary", "parse_values", "run_cell",
           "run_sweep", "write_table"]
