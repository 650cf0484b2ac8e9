"""mmppi: Multi-Modal MPPI for collision avoidance at the limits of handling (closed-loop runs, comparisons,
campaigns, benchmarks, code generation). See README.md."""

from __future__ import annotations

import argparse
import json
import logging
import sys
import warnings
from pathlib import Path
from typing import Any


def _cmd_info(args: argparse.Namespace) -> int:
    from scenarios.openloop import model_summary

    print(model_summary())
    return 0


def _cmd_codegen(args: argparse.Namespace) -> int:
    from mmppi.evaluator import GENERATED_DIR, generate_sources, model_name

    root = _output_dir(args.out) if args.out and not args.check else Path(args.out or GENERATED_DIR)
    sources = generate_sources(args.obstacles, args.path_segments)
    directory = root / model_name(args.obstacles, args.path_segments)
    if not args.out and not args.check and "site-packages" in directory.parts:
        raise ValueError(f"{directory} is inside an installed package; write the sources elsewhere with "
                         "--out DIR (the evaluator reads the committed ones of a source checkout)")
    if args.check:
        stale = sources.stale_files(directory)
        if stale:
            print(f"generated kernels in {directory} are stale or missing: {', '.join(stale)}\n"
                  "run `mmppi codegen` and commit the result", file=sys.stderr)
            return 1
        print(f"generated kernels in {directory} are up to date ({len(sources.sources)} sources)")
        return 0
    for path in sources.write(directory):
        log.info(f"wrote {path}")
    return 0


def _cmd_scenarios(args: argparse.Namespace) -> int:
    from scenarios import catalog

    for name in catalog.available():
        s = catalog.load(name)
        reveal = f"TTC {s.reveal_ttc_s} s" if s.reveal == "ttc" else s.reveal
        print(f"{name:12s} mu = {s.mu:4.2f}  {s.speed_mps * 3.6:5.1f} km/h  reveal: {reveal:10s} "
              f"{s.description}")
    return 0


def _output_dir(path: str) -> Path:
    """The output directory, created now so that a bad --out fails before the run, not after it."""
    out = Path(path)
    _check_parents(out)
    if out.exists() and not out.is_dir():
        raise ValueError(f"--out {out}: exists and is not a directory")
    out.mkdir(parents=True, exist_ok=True)
    probe = out / ".mmppi-write-test"
    probe.write_text("")  # raises PermissionError (an environment problem) for a read-only place
    probe.unlink()
    return out


def _check_parents(path: Path) -> None:
    """A ValueError naming --out when a folder above `path` is a file (mkdir would fail only later)."""
    for parent in path.parents:
        if parent.exists():
            if not parent.is_dir():
                raise ValueError(f"--out {path}: {parent} is a file, not a folder")
            return


def _folder_name(scenario: str) -> str:
    """The default results folder of a scenario: a file's stem, a built-in's name (dlc-ttc2.0 keeps its
    ".0")."""
    return Path(scenario).stem if scenario.lower().endswith((".toml", ".xml")) else scenario


def _check_slots(scenario, controllers, mppi, nlp) -> None:
    """The controllers' path-segment slots hold the scenario's road (else every step would fail into the
    braking fallback), and their obstacle slots every circle of an obstacle cut into several (else the
    slot ranking could keep two circles of one car and drop another road user); no obstacle slots at all
    is a note, not an error (an ablation); `mppi` / `nlp`: their settings, or None for the defaults."""
    from mmppi.settings import ControllerSettings

    pieces = len(scenario.path.segments)
    circles = sum(ob.circles for ob in scenario.obstacles)
    cut = any(ob.circles > 1 for ob in scenario.obstacles)
    for controller in controllers:
        settings = nlp if controller == "nlp" else mppi
        for name, need, what in (("n_path_segments", pieces, "the road has {n} pieces"),
                                 ("n_obstacles", circles if cut else 0, "the obstacles have {n} circles")):
            slots = getattr(settings, name, getattr(ControllerSettings(), name))
            if name == "n_obstacles" and slots == 0 and scenario.obstacles:
                # A blind controller is a legitimate ablation, but never a silent one.
                log.warning(f"note: {controller} has n_obstacles = 0: it sees none of {scenario.name}'s "
                            f"{len(scenario.obstacles)} obstacles")
                continue
            if need > slots:
                how = f"--setting {name}={need}" + (f", or {name} = {need} in the [nlp] table of --settings "
                                                     "or --nlp-settings FILE" if controller == "nlp" else "")
                raise ValueError(f"{scenario.name}: {what.format(n=need)} but {controller} has "
                                 f"{name} = {slots} slots ({how})")


def _check_belief(scenario, faults, user) -> None:
    """A vehicle file's mu and a friction-estimate fault do not both set the controller's friction, checked
    before the output folder (`scenarios.closed_loop.check_friction_belief`)."""
    from scenarios.closed_loop import check_friction_belief, run_faults

    check_friction_belief(run_faults(scenario, faults), user.task if user.vehicle_path else None)


def _check_seed(args: argparse.Namespace) -> None:
    if args.seed < 0:
        raise ValueError(f"--seed {args.seed}: must be an integer >= 0")


def _cmd_run(args: argparse.Namespace) -> int:
    from scenarios import catalog
    from scenarios.runner import run_one

    _check_seed(args)
    scenario = catalog.load(args.scenario).with_overrides(args.mu, args.ttc, args.speed)  # bad input first
    if args.commonroad_solution and not args.scenario.lower().endswith(".xml"):
        raise ValueError("--commonroad-solution needs a CommonRoad scenario (a .xml file)")
    user = _user_files(args)
    mppi, nlp, overrides = _settings_for(args, user, sampling=args.controller != "nlp")  # before the output
    faults = _faults(args.fault, args.mu)
    _check_slots(scenario, [args.controller], mppi, nlp)
    _check_belief(scenario, faults, user)
    for note in unread_settings(args.controller, overrides, _command_line_settings(args)):
        log.warning(f"note: {note}")
    out = _output_dir(args.out or f"results/{_folder_name(args.scenario)}/{args.controller}")
    res = run_one(args.scenario, args.controller, args.backend, args.seed, args.samples, args.mu, args.ttc,
                  args.speed, args.plant, args.latency, out, faults=faults,
                  actuation=args.actuation, settings=nlp if args.controller == "nlp" else mppi, user=user,
                  overrides=overrides)
    if args.animate:
        from scenarios.animate import animate_run

        for path in animate_run(out, args.scenario):  # a scenario file is not known by its run's name
            log.info(f"  wrote {path}")
    if args.commonroad_solution:
        import numpy as np

        from scenarios.commonroad_io import write_solution

        trace = dict(np.load(out / "trace.npz"))
        written = write_solution(args.scenario, trace, args.commonroad_solution)
        log.info(f"  wrote {written} (CommonRoad solution)")
    return 0 if res.summary["success"] or not args.strict else 1


def _cmd_export(args: argparse.Namespace) -> int:
    from scenarios import catalog
    from scenarios.commonroad_io import export_commonroad

    scenario = catalog.load(args.scenario).with_overrides(args.mu, args.ttc, args.speed)
    out = Path(args.out)
    if out.is_dir():
        raise ValueError(f"{out} is a folder: name the XML file to write (e.g. {out / 'scenario.xml'})")
    if out.suffix.lower() != ".xml":
        raise ValueError(f"{out}: a CommonRoad scenario is XML; name the file *.xml")
    if not out.parent.is_dir():
        raise ValueError(f"{out}: its folder does not exist")
    notes = export_commonroad(scenario, out)
    log.info(f"wrote {out} (CommonRoad XML)")
    for note in notes:
        log.warning(f"  note: {note}")
    return 0


def _cmd_identify(args: argparse.Namespace) -> int:
    from scenarios.identify import curve_errors, identify, plot_identification, write_vehicle_toml
    from scenarios.sweep import parse_values

    mus = parse_values(args.mu, "mu") or (1.0, 0.5)
    if any(not 0.05 <= m <= 2.0 for m in mus) or not 1.0 <= args.speed <= 60.0 or not 0 < args.ramp <= 5:
        raise ValueError(f"--mu {args.mu} (each in [0.05, 2]), --speed {args.speed} (1-60 m/s), --ramp "
                         f"{args.ramp} (0-5 deg/s): out of range")
    out = Path(args.out)
    _check_parents(out)
    if not out.parent.is_dir():
        raise ValueError(f"--out {out}: its folder does not exist")
    if out.is_dir():
        raise ValueError(f"--out {out}: is a folder; name the vehicle file to write, e.g. {out / 'car.toml'}")
    log.info(f"identify: constant-speed steering ramps at {args.speed:g} m/s, {args.ramp:g} deg/s, mu "
             f"{', '.join(f'{m:g}' for m in mus)}")
    ident, runs = identify(tuple(mus), args.speed, args.ramp, progress=log.info)
    print(f"  cornering stiffness front {ident.cornering_stiffness_front_npr:.0f} N/rad, rear "
          f"{ident.cornering_stiffness_rear_npr:.0f} N/rad; effective peak friction "
          + ", ".join(f"{v:.3f} at mu {m:g}" for m, v in sorted(ident.mu_fit.items())))
    for mu, errs in sorted(curve_errors(ident, runs).items()):
        line = "; ".join(f"{name}: a_y RMS {e['ay_rms']:.2f} m/s^2, sideslip RMS {e['beta_rms_deg']:.2f} deg"
                         for name, e in errs.items())
        print(f"  steady-state error at mu {mu:g}: {line}")
    log.info(f"wrote {write_vehicle_toml(out, ident, args.speed, args.ramp)}")
    log.info(f"wrote {plot_identification(ident, runs, out.with_suffix('.png'))}")
    return 0


def _cmd_animate(args: argparse.Namespace) -> int:
    from scenarios.animate import animate_run

    for path in animate_run(Path(args.run_dir), args.scenario, args.fps, args.every):
        log.info(f"wrote {path}")
    return 0


def _cmd_report(args: argparse.Namespace) -> int:
    from scenarios.report import write_report

    log.info(f"wrote {write_report(Path(args.directory))}")
    return 0


def _controllers(text: str) -> list[str]:
    """A comma-separated controller list, each name checked (one line naming the bad one)."""
    from scenarios.closed_loop import CONTROLLERS

    names = [n.strip() for n in text.split(",") if n.strip()]
    bad = [n for n in names if n not in CONTROLLERS]
    if bad or not names:
        raise ValueError(f"unknown controller(s) {bad or [text]}; choose from {', '.join(CONTROLLERS)}")
    return names


def _user_files(args: argparse.Namespace):
    from scenarios.user_files import UserFiles

    return UserFiles.load(getattr(args, "vehicle", None), getattr(args, "settings", None))


def _nlp_for(args: argparse.Namespace, user):
    """NLPSettings from --settings' [nlp] or --nlp-settings (not both), with --nlp-solver applied."""
    if user.settings.nlp is None:
        return _nlp_settings(args)
    if args.nlp_settings:
        raise ValueError("--settings has an [nlp] table and --nlp-settings is given too: use one of them")
    return user.settings.nlp.replace(solver=args.nlp_solver) if args.nlp_solver else user.settings.nlp


#: the settings every controller shares (`ControllerSettings`): --setting applies them to the NLP MPC too
SHARED_SETTINGS = frozenset({"horizon", "dt_s", "n_obstacles", "n_path_segments", "tcpa_threshold_s",
                             "dcpa_gate"})
#: MPPISettings fields that only MultiModalMPPI reads (the baselines sample one Gaussian, no modes)
MMPPI_ONLY_SETTINGS = frozenset({"mode_split", "combination", "guard_tolerance", "mode_relief",
                                 "combine_temperature", "evasive_lateral_share", "sampler"})


def _command_line_settings(args: argparse.Namespace) -> dict[str, object]:
    """--setting KEY=VALUE alone (not a settings file's [mppi] table, which is for the sampling
    controllers: the file's [nlp] table says what the NLP uses)."""
    return _settings_overrides(getattr(args, "setting", None))


def with_shared_settings(nlp, overrides: dict[str, object]):
    """The NLP's settings (None: its defaults) with the shared `ControllerSettings` fields of `overrides`
    (--setting) applied, as they are to the sampling controllers; None stays None when there is nothing to
    apply."""
    shared = {k: v for k, v in overrides.items() if k in SHARED_SETTINGS}
    if not shared:
        return nlp
    from mmppi.nlp import NLPSettings

    try:
        return (nlp or NLPSettings()).replace(**shared)
    except ValueError as err:
        raise ValueError(f"--setting: {err}") from None


def _check_runs(scenarios, controllers, overrides: dict[str, object], nlp, backend: str,
                samples: int, command_line: Any = None) -> None:
    """The checks `run` and `compare` make, for every scenario of a campaign or sweep, before anything is
    written: the road fits the path slots, the control period is a whole number of plant steps; notes on
    settings no controller reads."""
    from scenarios import catalog
    from scenarios.user_files import mppi_settings

    mppi = mppi_settings(overrides, backend, samples, 0) if any(c != "nlp" for c in controllers) else None
    _check_periods(mppi, nlp if "nlp" in controllers else None)
    for name in scenarios:
        _check_slots(catalog.load(name), controllers, mppi, nlp)
    for note in unread_settings(controllers, overrides, command_line):
        log.warning(f"note: {note}")


def _check_periods(*settings) -> None:
    """Each controller's period is a whole number of plant steps (None: the defaults), before anything
    is written."""
    from scenarios.closed_loop import plant_steps_per_period

    for s in settings:
        if s is not None:
            plant_steps_per_period(s.dt_s)


def unread_settings(controllers, overrides: dict[str, object], command_line: Any = None) -> list[str]:
    """Notes on --setting / [mppi] values that none of `controllers` (a name or several) reads;
    `command_line`: the keys given by --setting (the NLP reads the shared ones among them only; None: all)."""
    names = [controllers] if isinstance(controllers, str) else list(controllers)
    idle = set(overrides)
    for name in names:
        idle &= _idle_settings(name, overrides, command_line)
    if not idle or not names:
        return []
    if set(names) <= {"mppi", "mppi-zero"}:
        why = f"MMPPI: the {' and '.join(names)} baseline{'s have' if len(names) > 1 else ' has'} no modes"
    elif names == ["nlp"]:
        why = "the sampling controllers, not the NLP MPC (its own settings: --nlp-settings)"
    else:
        why = f"controllers other than {', '.join(names)}"
    return [f"{', '.join(sorted(idle))} only change(s) {why}"]


def _idle_settings(controller: str, overrides: dict[str, object], command_line: Any = None) -> set[str]:
    """The keys of `overrides` that `controller` does not read (the NLP: the shared ones that --setting
    gave; a settings file's [mppi] table is not the NLP's)."""
    if controller in ("mppi", "mppi-zero"):
        return set(overrides) & MMPPI_ONLY_SETTINGS
    if controller == "nlp":
        given = set(overrides) if command_line is None else set(command_line)
        return set(overrides) - (SHARED_SETTINGS & given)
    return set()


def _settings_for(args: argparse.Namespace, user, sampling: bool = True) -> tuple:
    """(MPPISettings or None, NLPSettings, the MPPISettings overrides) from --settings, --setting,
    --nlp-settings, --nlp-solver and the run flags (None: the controller's defaults with --backend,
    --samples and --seed). `sampling`: a sampling controller will run, so --samples is checked now."""
    from scenarios.user_files import mppi_settings

    overrides = _mppi_overrides(args, user)  # checked there
    mppi = mppi_settings(overrides, args.backend, args.samples, args.seed) if overrides else None
    if mppi is None and sampling:
        try:  # the defaults with --samples: a bad value fails before the output directory exists
            mppi_settings({}, args.backend, args.samples, args.seed)
        except ValueError as err:
            raise ValueError(f"--samples {args.samples}: {err}") from None
    nlp = with_shared_settings(_nlp_for(args, user), _command_line_settings(args))
    _check_periods(mppi, nlp)
    return mppi, nlp, overrides


def _mppi_overrides(args: argparse.Namespace, user) -> dict[str, object]:
    """MPPISettings fields from --settings' [mppi] and --setting KEY=VALUE (which wins), checked.

    A file or --setting that sets `samples` or `backend` sets `args.samples` / `args.backend` too, so the
    run, its summary and a campaign's header name the K and backend that ran; the flag given as well
    with another value is an error."""
    from mmppi.settings import MPPISettings

    from_file, from_flags = dict(user.settings.mppi), _settings_overrides(getattr(args, "setting", None))
    overrides = {**from_file, **from_flags}
    if "seed" in overrides:
        raise ValueError("--setting seed: the seed is per run (--seed, or --seeds and --first-seed)")
    MPPISettings.from_dict(overrides, where="--setting", exclude=("seed",))  # unknown names, bad values
    for key in ("samples", "backend"):
        if key not in overrides or not hasattr(args, key):
            continue
        if key in getattr(args, "given", ()) and overrides[key] != getattr(args, key):
            where = (f"--setting {key}=" if key in from_flags
                     else f"--settings {args.settings}: [mppi] {key} = ")
            raise ValueError(f"--{key} {getattr(args, key)} and {where}{overrides[key]} disagree: give one "
                             f"(--setting {key}=... overrides the file)")
        setattr(args, key, overrides[key])
    return overrides


def _nlp_settings(args: argparse.Namespace):
    """`NLPSettings` from --nlp-settings FILE.toml (table [nlp]) and --nlp-solver (which wins); a bad value
    is a ValueError naming the file and the field."""
    from mmppi.nlp import NLPSettings

    settings = NLPSettings.from_toml(args.nlp_settings) if args.nlp_settings else NLPSettings()
    if args.nlp_solver:
        try:
            settings = settings.replace(solver=args.nlp_solver)
        except ValueError as err:
            raise ValueError(f"--nlp-solver {args.nlp_solver}: {err}") from err
    return settings


def _faults(items: list[str] | None, mu: object = None):
    """The --fault presets and KEY=VALUE pairs; `mu`: the run's --mu, which a fault that sets the road's
    friction (road_mu) would silently replace (a belief alone, mu_estimate, goes with --mu)."""
    from scenarios.faults import Faults

    faults = Faults.parse(items)
    if mu is not None and faults.road_mu is not None:
        raise ValueError(f"--mu and --fault {' '.join(items or [])} both set the road's friction (the "
                         f"fault: road {faults.road_mu}, controller's belief {faults.mu_estimate}); give the "
                         "fault's road_mu=... (and mu_estimate=...) instead of --mu")
    return faults


def _settings_overrides(pairs: list[str] | None) -> dict[str, object]:
    """`--setting KEY=VALUE` pairs as a dict; VALUE parsed as TOML (numbers, true/false, "text", [lists])."""
    import tomllib

    out: dict[str, object] = {}
    for pair in pairs or []:
        key, sep, value = pair.partition("=")
        if not sep or not key.strip():
            raise ValueError(f"--setting {pair!r}: expected KEY=VALUE, e.g. temperature=30")
        try:
            out[key.strip()] = tomllib.loads(f"v = {value.strip()}")["v"]
        except tomllib.TOMLDecodeError:
            out[key.strip()] = value.strip()  # a bare word: a string setting such as combination=paper
    return out


def _cmd_compare(args: argparse.Namespace) -> int:
    from scenarios import catalog
    from scenarios.runner import compare

    _check_seed(args)
    scenario = catalog.load(args.scenario).with_overrides(args.mu, args.ttc, args.speed)  # bad input first
    controllers = _controllers(args.controllers)
    user = _user_files(args)
    mppi, nlp, overrides = _settings_for(args, user, sampling=any(c != "nlp" for c in controllers))
    faults = _faults(args.fault, args.mu)
    _check_slots(scenario, controllers, mppi, nlp)
    _check_belief(scenario, faults, user)
    out = _output_dir(args.out or f"results/{_folder_name(args.scenario)}")
    compare(args.scenario, controllers, out, backend=args.backend, seed=args.seed,
            samples=args.samples, mu=args.mu, ttc_s=args.ttc, speed_mps=args.speed, plant=args.plant,
            latency=args.latency, faults=faults, actuation=args.actuation,
            nlp_settings=nlp, mppi_settings=mppi, optimality=not args.no_optimality, user=user,
            overrides=overrides)
    return 0


def _cmd_demo(args: argparse.Namespace) -> int:
    if args.openloop:
        from scenarios.openloop import openloop_demo

        openloop_demo(Path(args.out))
        return 0
    from scenarios.runner import demo

    demo(Path(args.out), backend=args.backend)
    return 0


def _cmd_campaign(args: argparse.Namespace) -> int:
    from scenarios.campaign import campaign_spec, run_campaign
    from scenarios.runner import DEMO_SCENARIOS

    scenarios = tuple(args.scenarios.split(",")) if args.scenarios else DEMO_SCENARIOS
    if args.seeds < 1 or args.jobs < 1:
        raise ValueError(f"--seeds {args.seeds} and --jobs {args.jobs}: each must be >= 1")
    user = _user_files(args)
    overrides, command_line = _mppi_overrides(args, user), _command_line_settings(args)
    nlp = with_shared_settings(_nlp_for(args, user), command_line)
    controllers, faults = tuple(_controllers(args.controllers)), _faults(args.fault)
    task = user.task if user.vehicle_path else None
    campaign_spec(scenarios, controllers, args.seeds, args.backend, args.samples, args.first_seed, overrides,
                  faults, args.actuation, nlp, args.latency, task)  # every value before the output folder
    _check_runs(scenarios, controllers, overrides, nlp, args.backend, args.samples, command_line)
    from scenarios.sweep import folder_lock

    out = _output_dir(args.out)
    with folder_lock(out):  # a second campaign here is refused before it copies its settings over ours
        user.copy_into(out)
        run_campaign(out, scenarios, controllers, args.seeds, args.backend, args.samples, args.jobs,
                     args.first_seed, overrides, faults, args.actuation, nlp, args.latency, task=task)
    return 0


def _cmd_sweep(args: argparse.Namespace) -> int:
    from scenarios.sweep import SweepSpec, parse_values, run_sweep

    user = _user_files(args)
    overrides, command_line = _mppi_overrides(args, user), _command_line_settings(args)
    spec = SweepSpec(scenarios=tuple(args.scenario or ()), ttc_s=parse_values(args.ttc, "ttc"),
                     mu=parse_values(args.mu, "mu"), speed_mps=parse_values(args.speed, "speed"),
                     seeds=args.seeds, first_seed=args.first_seed,
                     controllers=tuple(_controllers(args.controllers)), backend=args.backend,
                     plant=args.plant, samples=args.samples, actuation=args.actuation,
                     overrides=tuple(sorted(overrides.items())),
                     nlp_settings=with_shared_settings(user.settings.nlp, command_line),
                     task=user.task if user.vehicle_path else None)
    spec.check()  # every name and value before the output directory or a cluster is touched
    _check_runs(spec.scenarios, spec.controllers, overrides, spec.nlp_settings, spec.backend, spec.samples,
                command_line)
    if args.workers is not None and args.workers < 1:
        raise ValueError(f"--workers {args.workers}: must be >= 1")
    from scenarios.sweep import folder_lock

    try:
        out = _output_dir(args.out)
        with folder_lock(out):  # a second sweep here is refused before it copies its settings over ours
            user.copy_into(out)
            run_sweep(spec, out, scheduler=args.scheduler, workers=args.workers)
    except KeyboardInterrupt:
        return 130
    return 0


def _cmd_plot_sweep(args: argparse.Namespace) -> int:
    from scenarios.sweep_figures import plot_sweep

    for path in plot_sweep(Path(args.directory), args.x, args.y, args.a, args.b):
        log.info(f"wrote {path}")
    return 0


def _cmd_plot_campaign(args: argparse.Namespace) -> int:
    from scenarios.campaign_figures import plot_campaign_dir

    for path in plot_campaign_dir(Path(args.directory)):
        log.info(f"wrote {path}")
    return 0


def _cmd_bench(args: argparse.Namespace) -> int:
    from mmppi.bench import run_bench

    for name, minimum in (("samples", 8), ("horizon", 1), ("repeats", 1)):
        if getattr(args, name) < minimum:
            raise ValueError(f"--{name} {getattr(args, name)}: must be an integer >= {minimum}")
    if args.peers:
        from benchmarks.peers import require_peers

        require_peers()  # before the minutes of our own rows
    def append(row: dict[str, Any]) -> None:
        with open(args.jsonl, "a") as f:
            f.write(json.dumps(row) + "\n")

    if args.jsonl:
        open(args.jsonl, "w").close()  # this run's rows only
    on_row = append if args.jsonl else None
    report = run_bench(kind=args.controller, backends=args.backend, samples=args.samples,
                       horizon=args.horizon, repeats=args.repeats, verbose=not args.json and not args.peers,
                       fast_math=args.fast_math, on_row=on_row)
    if args.peers:
        from benchmarks.peers import peer_rows
        from mmppi.bench import format_table

        peers = peer_rows(report["results"], args.samples, args.horizon, max(3, args.repeats // 3),
                          verbose=not args.json)
        for row in peers if on_row else ():
            on_row(row)
        report["results"] += peers
        if not args.json:
            print(format_table(report))
    if args.json:
        print(json.dumps(report, indent=2))
    return 0


def _add_run_options(p: argparse.ArgumentParser) -> None:
    p.add_argument("scenario", help="a built-in scenario (see `mmppi scenarios`) or a scenario TOML file")
    _add_backend_and_samples(p)
    p.add_argument("--seed", type=int, default=0, help="the run's seed (sampling, perception noise)")
    p.add_argument("--mu", type=float, help="override the road friction")
    p.add_argument("--ttc", type=float, help="override the reveal TTC [s]")
    p.add_argument("--speed", type=float, help="override the initial and reference speed [m/s]")
    p.add_argument("--plant", default="double-track", choices=("double-track", "commonroad-std"),
                   help="the simulated car")
    p.add_argument("--latency", action="store_true", help="apply each input after its measured solve time")
    p.add_argument("--out", help="output directory")
    _add_nlp_options(p)
    _add_user_file_options(p)
    _add_fault_option(p)


class _Given(argparse.Action):
    """Stores the value and notes that the flag was given (in `args.given`): a settings file or --setting
    that sets the same field differently is then an error, not a silent choice (`_mppi_overrides`)."""

    def __call__(self, parser, namespace, values, option_string=None) -> None:
        setattr(namespace, self.dest, values)
        namespace.given = {*getattr(namespace, "given", ()), self.dest}


def _add_backend_and_samples(p: argparse.ArgumentParser) -> None:
    p.add_argument("--backend", default="c", choices=("c", "cuda", "casadi"), action=_Given,
                   help="the rollout evaluator: c (gcc, OpenMP, SIMD), cuda (CuPy) or casadi (no compiler)")
    p.add_argument("--samples", type=int, default=2600, action=_Given, help="K, samples per control step")


def _add_fault_option(p: argparse.ArgumentParser) -> None:
    """--fault, and --actuation (how plans become actuator commands; both closed-loop options)."""
    from scenarios.actuation import ACTUATIONS, DEFAULT_ACTUATION
    from scenarios.faults import PRESETS

    p.add_argument("--actuation", default=DEFAULT_ACTUATION, choices=ACTUATIONS,
                   help="integrate: the applied rates integrated into the commands; lead: the plan one "
                        "actuator lag ahead, from the measured actuator outputs (docs/closed_loop.md; "
                        "default: %(default)s)")

    p.add_argument("--fault", action="append", metavar="NAME|KEY=VALUE",
                   help=f"inject a fault (repeatable): a preset ({', '.join(PRESETS)}) or a field of "
                        "scenarios.faults.Faults, e.g. actuator_delay_s=0.1")


def _add_user_file_options(p: argparse.ArgumentParser) -> None:
    p.add_argument("--vehicle", metavar="FILE.toml|NAME",
                   help="the prediction model's [vehicle] fields, [limits], [weights] "
                        "(scenarios/user_files.py), or identified (the default: `mmppi identify`'s car, "
                        "shipped) or plant-slope (the tyre slope copied, the earlier default)")
    p.add_argument("--settings", metavar="FILE.toml",
                   help="controller settings: [mppi] (MPPISettings) and/or [nlp] (NLPSettings) tables")
    p.add_argument("--setting", action="append", metavar="KEY=VALUE",
                   help="override an MPPISettings field of the sampling controllers (repeatable; over "
                        "--settings' [mppi]), e.g. temperature=30 or mode_split=[1,1,1,0]")


def _add_nlp_options(p: argparse.ArgumentParser) -> None:
    from mmppi.nlp import SOLVERS

    p.add_argument("--nlp-solver", choices=SOLVERS,
                   help="the nlp controller's solver: ipopt (converged, the reference), sqp-rti (one "
                        "QP per step) or fatrop (needs --nlp-settings with derivatives = \"casadi\" and "
                        "hard_obstacles = false) (docs/nlp.md; default: ipopt, or the file's)")
    p.add_argument("--nlp-settings", metavar="FILE.toml",
                   help="NLPSettings of the nlp controller from the [nlp] table of a TOML file")


class _DefaultsFormatter(argparse.HelpFormatter):
    """Help texts end with the flag's default, where it has one (not for None / False / already named)."""

    def _get_help_string(self, action: argparse.Action) -> str:
        text = action.help or ""
        if ("%(default)" not in text and "default:" not in text and action.option_strings
                and action.default is not None and action.default is not False
                and action.default != argparse.SUPPRESS):
            text += " (default: %(default)s)"
        return text


def build_parser() -> argparse.ArgumentParser:
    from scenarios.closed_loop import CONTROLLERS as CONTROLLER_NAMES

    parser = argparse.ArgumentParser(prog="mmppi", description=__doc__)
    parser.add_argument("--debug", action="store_true", help="show the traceback of an error")
    parser.add_argument("-v", "--verbose", action="store_true",
                        help="also debug diagnostics on stderr (default: progress and notes)")
    parser.add_argument("-q", "--quiet", action="store_true",
                        help="no progress or notes on stderr: only results (stdout), warnings and errors")
    from mmppi import __version__

    parser.add_argument("--version", action="version", version=f"mmppi {__version__}")
    sub = parser.add_subparsers(dest="command", required=True)
    # every flag's help shows its default; --controller and --controllers are one flag on every command
    add_parser = sub.add_parser

    def _sub(*args, **kwargs):
        kwargs.setdefault("formatter_class", _DefaultsFormatter)
        return add_parser(*args, **kwargs)

    sub.add_parser = _sub

    p = sub.add_parser("info", help="summary of the prediction model and its parameter layout")
    p.set_defaults(func=_cmd_info)

    p = sub.add_parser("codegen", help="regenerate the kernel sources from the symbolic model")
    p.add_argument("--check", action="store_true", help="fail if the committed sources are stale")
    p.add_argument("--out", help="write (or check) the sources under this directory instead of the package's "
                                 "mmppi/generated/ (needed for an installed package)")
    p.add_argument("--obstacles", type=int, default=2, help="obstacle slots of the model")
    p.add_argument("--path-segments", type=int, default=4, help="path segment slots of the model")
    p.set_defaults(func=_cmd_codegen)

    p = sub.add_parser("scenarios", help="list the built-in scenarios")
    p.set_defaults(func=_cmd_scenarios)

    p = sub.add_parser("run", help="one closed-loop run: summary.json, trace.npz and figures")
    _add_run_options(p)
    p.add_argument("--controller", "--controllers",
                   dest="controller", default="mmppi", choices=CONTROLLER_NAMES,
                   help="mmppi; mppi (the paper's baseline); mppi-zero (baseline + zero-noise sample); "
                        "mmppi-reroll (the nominal-reroll combination); nlp (default: %(default)s)")
    p.add_argument("--strict", action="store_true", help="exit 1 when the run does not succeed")
    p.add_argument("--animate", action="store_true", help="also write animation.gif (and .mp4 with ffmpeg)")
    p.add_argument("--commonroad-solution", metavar="FILE",
                   help="for a CommonRoad scenario: also write the driven trajectory as a CommonRoad "
                        "solution file (default: none)")
    p.set_defaults(func=_cmd_run)

    p = sub.add_parser("export", help="write a scenario as a CommonRoad XML file")
    p.add_argument("scenario", help="a built-in scenario (see `mmppi scenarios`) or a scenario TOML file")
    p.add_argument("out", help="the .xml file to write")
    p.add_argument("--format", default="commonroad", choices=("commonroad",), help="(default: %(default)s)")
    p.add_argument("--mu", type=float, help="override the road friction (not stored: CommonRoad has none)")
    p.add_argument("--ttc", type=float, help="override the reveal TTC [s]")
    p.add_argument("--speed", type=float, help="override the initial and reference speed [m/s]")
    p.set_defaults(func=_cmd_export)

    p = sub.add_parser("identify", help="identify the prediction model's tyres by quasi-steady circular "
                                        "driving of the plant -> a vehicle file for --vehicle")
    p.add_argument("--out", default="car.toml",
                   help="the vehicle file to write (default: %(default)s; a .png of the fit beside it)")
    p.add_argument("--mu", help="road frictions, as for sweep (default: 1.0,0.5)")
    p.add_argument("--speed", type=float, default=15.0, help="constant speed [m/s] (default: %(default)s)")
    p.add_argument("--ramp", type=float, default=0.5, help="steering ramp [deg/s] (default: %(default)s)")
    p.set_defaults(func=_cmd_identify)

    p = sub.add_parser("animate", help="animation of a run: animation.gif (and .mp4 where ffmpeg exists)")
    p.add_argument("run_dir", help="a run's folder (summary.json, trace.npz)")
    p.add_argument("--scenario", help="the scenario file the run used (default: the built-in of the run's "
                                      "name, or the copy of its scenario file in RUN_DIR)")
    p.add_argument("--fps", type=float, default=10.0, help="frames per second (default: %(default)s)")
    p.add_argument("--every", type=int, default=1, help="every n-th control step (default: %(default)s)")
    p.set_defaults(func=_cmd_animate)

    p = sub.add_parser("report", help="a static HTML page of a results folder: report.html")
    p.add_argument("directory", help="a results folder")
    p.set_defaults(func=_cmd_report)

    p = sub.add_parser("compare", help="several controllers on one scenario, side by side")
    _add_run_options(p)
    p.add_argument("--controllers", "--controller", dest="controllers", default="mmppi,mppi,nlp",
                   help=f"comma-separated, from {','.join(CONTROLLER_NAMES)} (default: %(default)s)")
    p.add_argument("--no-optimality", action="store_true",
                   help="skip the per-step comparison of the sampling controllers' plans with the converged "
                        "NLP optimum from the same state (optimality.png, summary 'optimality')")
    p.set_defaults(func=_cmd_compare)

    p = sub.add_parser("demo", help="MMPPI vs MPPI on the four reference scenarios (what `make demo` runs)")
    p.add_argument("--out", default="results", help="output directory (default: results)")
    p.add_argument("--backend", default="c", choices=("c", "cuda", "casadi"),
                   help="the rollout evaluator: c (gcc, OpenMP, SIMD), cuda (CuPy) or casadi (no compiler)")
    p.add_argument("--openloop", action="store_true", help="only the model summary and open-loop figure")
    p.set_defaults(func=_cmd_demo)

    p = sub.add_parser("campaign", help="several seeds per scenario and controller -> results.md")
    p.add_argument("--seeds", type=int, default=5, help="seeds per scenario and controller")
    p.add_argument("--first-seed", type=int, default=0, help="the first seed (default: %(default)s)")
    p.add_argument("--jobs", type=int, default=1,
                   help="Dask worker processes; 1: in this process (default: %(default)s)")
    _add_fault_option(p)
    p.add_argument("--scenarios", help="comma-separated (default: the four reference scenarios)")
    p.add_argument("--controllers", "--controller", dest="controllers", default="mmppi,mppi",
                   help="comma-separated controllers")
    _add_backend_and_samples(p)
    p.add_argument("--out", default="results/campaign", help="output folder")
    p.add_argument("--latency", action="store_true", help="apply each input after its measured solve time")
    _add_nlp_options(p)
    _add_user_file_options(p)
    p.set_defaults(func=_cmd_campaign)

    p = sub.add_parser("sweep", help="closed loops over a grid (scenario x TTC x mu x speed x seeds x "
                                     "controllers) on Dask -> runs.parquet, runs.csv; resumes")
    p.add_argument("--scenario", action="append", help="repeatable: a built-in scenario or a TOML file")
    p.add_argument("--ttc", help="reveal TTCs [s]: start:stop:step (stop included) or a,b,c "
                                 "(default: the scenario's)")
    p.add_argument("--mu", help="road friction values, as --ttc (default: the scenario's)")
    p.add_argument("--speed", help="initial and reference speeds [m/s], as --ttc (default: the scenario's)")
    p.add_argument("--seeds", type=int, default=1, help="seeds per cell (default: %(default)s)")
    p.add_argument("--first-seed", type=int, default=0, help="the first seed")
    p.add_argument("--controllers", "--controller", dest="controllers", default="mmppi,mppi",
                   help="comma-separated controllers")
    _add_backend_and_samples(p)
    p.add_argument("--plant", default="double-track", choices=("double-track", "commonroad-std"),
                   help="the simulated car")
    p.add_argument("--scheduler", metavar="tcp://HOST:PORT",
                   help="an existing Dask scheduler (default: a LocalCluster, one worker per core)")
    p.add_argument("--workers", type=int, help="LocalCluster workers (default: one per core)")
    p.add_argument("--out", default="results/sweep", help="output folder (a rerun resumes there)")
    from scenarios.actuation import ACTUATIONS, DEFAULT_ACTUATION

    p.add_argument("--actuation", default=DEFAULT_ACTUATION, choices=ACTUATIONS,
                   help="how plans become actuator commands (docs/closed_loop.md)")
    _add_user_file_options(p)
    p.set_defaults(func=_cmd_sweep)

    p = sub.add_parser("plot-sweep", help="success-rate, difference and clearance maps of a sweep")
    p.add_argument("directory", help="the sweep's --out directory")
    p.add_argument("--x", help="axis: ttc, mu, speed or seed (default: the two with most values)")
    p.add_argument("--y", help="the other axis")
    p.add_argument("--a", default="mmppi", help="difference map: this controller ...")
    p.add_argument("--b", default="mppi", help="... minus this one")
    p.set_defaults(func=_cmd_plot_sweep)

    p = sub.add_parser("plot-campaign", help="every run of a campaign, per scenario: paths, speeds, modes")
    p.add_argument("directory", help="the campaign's --out directory")
    p.set_defaults(func=_cmd_plot_campaign)

    p = sub.add_parser("bench", help="timings of the rollout and of full control steps")
    p.add_argument("--backend", action="append", choices=("c", "cuda", "casadi"),
                   help="repeatable; default: c (and cuda when a GPU is present)")
    p.add_argument("--controller", default="all",
                   choices=("all", "sampling", "rollout", "mmppi", "mppi", "nlp"),
                   help="what to time (sampling: the rollout and both sampling controllers, no NLP)")
    p.add_argument("--samples", type=int, default=2600, help="K, samples per control step")
    p.add_argument("--horizon", type=int, default=50, help="T, prediction steps")
    p.add_argument("--repeats", type=int, default=30,
                   help="timed calls per control-step row (rollout rows: at least 20; NLP rows and peers: "
                        "a third of it, at least 3)")
    p.add_argument("--fast-math", action="store_true", help="cuda: NVRTC fast math for the controller steps")
    p.add_argument("--peers", action="store_true",
                   help="also time pytorch_mppi on the same model and cost (CPU, and GPU if torch sees one) "
                        "and print our speed-up over it; needs pip install 'mmppi[peers]'")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.add_argument("--jsonl", help="also append each row to this file as one JSON line when it is done "
                                   "(a run cut short keeps its rows)")
    p.set_defaults(func=_cmd_bench)
    return parser


#: Exit codes: bad input, a problem of the environment (compiler, files, memory, a missing package), and a
#: failed run (with --strict) or an internal error.
EXIT_BAD_INPUT, EXIT_ENVIRONMENT, EXIT_FAILED = 2, 3, 1


def _classify(err: BaseException) -> tuple[int, str]:
    """(exit code, one-line message) of an error that reached the command line."""
    from codegen.build import CompileError, CompilerNotFoundError

    text = " ".join(str(err).split()) or type(err).__name__
    if isinstance(err, CompilerNotFoundError):
        return EXIT_ENVIRONMENT, f"{text} (hint: --backend casadi needs no compiler)"
    if isinstance(err, CompileError):
        return EXIT_ENVIRONMENT, f"compiling a generated kernel failed: {text}"
    if isinstance(err, MemoryError):
        return EXIT_ENVIRONMENT, "out of memory (use fewer --samples)"
    from codegen.backend_cuda import CudaUnavailableError

    if isinstance(err, CudaUnavailableError):
        return EXIT_ENVIRONMENT, f"{text} (hint: --backend c runs on the CPU)"
    if isinstance(err, ImportError):
        return EXIT_ENVIRONMENT, f"a package is missing: {text} (see README.md for the optional extras)"
    if isinstance(err, OSError):
        return EXIT_ENVIRONMENT, f"{type(err).__name__}: {text}"
    if isinstance(err, ValueError | TypeError | KeyError):
        return EXIT_BAD_INPUT, text
    return EXIT_FAILED, f"internal error {type(err).__name__}: {text} (run with --debug for the traceback)"


log = logging.getLogger("mmppi")


def _setup_logging(verbose: bool, quiet: bool) -> None:
    """Diagnostics (progress, notes, files written) go to stderr through the "mmppi" logger; results and
    tables stay on stdout, so `mmppi ... > results.txt` keeps only those."""
    log = logging.getLogger("mmppi")
    log.handlers[:] = [_StderrHandler()]
    log.handlers[0].setFormatter(logging.Formatter("%(message)s"))
    log.setLevel(logging.WARNING if quiet else logging.DEBUG if verbose else logging.INFO)


class _StderrHandler(logging.StreamHandler):
    """Writes to whatever `sys.stderr` is when a record is emitted (not the stream of the first call), so
    a redirected or replaced stderr (a test's capture, a caller's redirect) is always the one written."""

    def __init__(self) -> None:
        super().__init__(sys.stderr)

    @property
    def stream(self):  # noqa: ANN201 - logging's attribute
        return sys.stderr

    @stream.setter
    def stream(self, value) -> None:  # noqa: ANN001 - set by StreamHandler.__init__; the property wins
        pass


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    if args.verbose and args.quiet:
        print("mmppi: error: -v and -q exclude each other", file=sys.stderr)
        return 2
    _setup_logging(args.verbose, args.quiet)
    with warnings.catch_warnings():  # restores the caller's warning display on return
        if not args.debug:
            warnings.showwarning = _WarningLines()
        return _run_command(args)


class _WarningLines:
    """Shows a Python warning (a scenario file's doubtful value, a fallback step) as one `warning:` line
    through the logger, not Python's `file.py:NN: UserWarning:` text with a source line (--debug keeps
    that), and each text once per command (a file checked before the run and loaded by it warned twice)."""

    def __init__(self) -> None:
        self.shown: set[str] = set()

    def __call__(self, message, category, filename, lineno, file=None, line=None) -> None:  # noqa: ANN001
        text = str(message)
        if text not in self.shown:
            self.shown.add(text)
            log.warning(f"warning: {text}")


def _run_command(args: argparse.Namespace) -> int:
    try:
        return int(args.func(args) or 0)
    except KeyboardInterrupt:
        print("mmppi: interrupted", file=sys.stderr)
        return 130
    except Exception as err:  # noqa: BLE001 - every error is one line and an exit code; --debug shows more
        if args.debug:
            raise
        code, message = _classify(err)
        print(f"mmppi: error: {message}", file=sys.stderr)
        return code


if __name__ == "__main__":
    sys.exit(main())
