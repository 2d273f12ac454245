"""The ``tlfm-rs`` command.

``tlfm-rs compare``
    Run controllers on one scenario (at one or several seeds), print a table of metrics,
    optionally write JSON ``{"scenario": {...}, "results": {name: median metrics}, "worst":
    {name: worst metrics}, "per_seed": {seed: {name: metrics}}}`` and comparison plots (first
    seed).  With one seed, median and worst are that run's metrics.
``tlfm-rs tune CONTROLLER``
    Tune one controller on the tuning scenarios (:mod:`tlfm_rs.tuning`): Optuna TPE, one line
    of progress per trial, a resumable study file, the result written to the presets.
``tlfm-rs sweep``
    A robustness sweep over a grid of scenarios on Dask, resumable Parquet results, robustness
    maps and ``summary.md``; see :mod:`tlfm_rs.sweep`.
``tlfm-rs paper``
    The paper study (both payloads and the payload switch, all controllers, then the extra
    scenarios beyond the paper unless ``--no-extra``): Markdown report, figures, per-run data;
    see :func:`tlfm_rs.report.run_paper`.  ``--checks`` adds the acceptance checks of NAMPC's
    default (:mod:`tlfm_rs.report.checks`).

Bad arguments print one line to stderr and exit with status 2 (no traceback), before any
simulation starts: every output path is checked first (a creatable directory, a writable file,
never an existing file where a directory is needed), and run lengths and payloads are bounded
to the range the plant supports (:data:`MAX_DURATION_S`, :data:`tlfm_rs.plant.MAX_PAYLOAD_KG`).
A deliberate library error (a :class:`~tlfm_rs.errors.TlfmError`) raised while running prints
one line and exits with status 2 when it is a bad setting (a ``ValueError``) and 1 otherwise
(e.g. a solver failure); any other exception is a bug and keeps its traceback.
"""

from __future__ import annotations

import argparse
import inspect
import json
import math
import os
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any, NoReturn

from tlfm_rs import _cli_values as values
from tlfm_rs.errors import TlfmError
from tlfm_rs.scenario import MAX_DURATION_S

__all__ = ["MAX_DURATION_S", "build_parser", "main"]


class UsageError(Exception):
    """A bad command-line argument (exit status 2)."""


class _Parser(argparse.ArgumentParser):
    """ArgumentParser whose errors are one line, raised instead of printed with the usage."""

    def error(self, message: str) -> NoReturn:
        if message.startswith("argument ") and message.endswith("expected one argument"):
            flag = message[len("argument "):].split(":")[0].split("/")[-1]
            message += f" (for a value starting with '-' write {flag}=VALUE)"
        raise UsageError(f"{self.prog}: error: {message}")


def _default_controllers() -> list[str]:
    """The controllers :func:`tlfm_rs.report.run_paper` runs by default (its signature)."""
    from tlfm_rs.report import run_paper

    return list(inspect.signature(run_paper).parameters["controllers"].default)


def _controllers_help(defaults: Sequence[str]) -> str:
    from tlfm_rs.controllers import available

    return (f"comma-separated names from {', '.join(available())} "
            f"(default: {','.join(defaults)})")


def _add_run_options(parser: argparse.ArgumentParser, presets_note: str = "") -> None:
    """``--jobs`` and ``--presets``, shared by ``compare`` and ``paper``."""
    parser.add_argument("--jobs", type=values.jobs, default=None, metavar="N",
                        help="worker processes, >= 1 (default 2 with the sweep extra "
                        "installed, else 1; 1 runs in this process)")
    parser.add_argument("--presets", type=str, default=None, metavar="FILE",
                        help="presets file written by `tlfm-rs tune --out FILE` for every "
                        f"controller instead of the package's{presets_note}")


def build_parser() -> argparse.ArgumentParser:
    """The argument parser of ``tlfm-rs`` (exposed for documentation and tests)."""
    from tlfm_rs import __version__

    parser = _Parser(prog="tlfm-rs", description="NAMPC, STC and NAC on a two-link flexible "
                     "manipulator (Pradhan & Subudhi 2014).")
    parser.add_argument("--version", action="version", version=f"tlfm-rs {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)
    sub.required = True

    cmp_ = sub.add_parser("compare", help="run controllers on one scenario and compare them")
    defaults = _default_controllers()
    top = values.max_payload()
    cmp_.add_argument("--controllers", type=values.names, default=list(defaults),
                      help=_controllers_help(defaults))
    cmp_.add_argument("--payload", type=values.payload, default=0.157, metavar="KG",
                      help=f"payload at the start, kg, 0-{top:g} (default 0.157)")
    cmp_.add_argument("--target", type=values.number, nargs=2, default=[math.pi / 4, math.pi / 6],
                      metavar="RAD", help="final tip angles, rad (default pi/4 pi/6)")
    cmp_.add_argument("--td", type=values.positive, default=4.0, metavar="S",
                      help="duration of the reference move, s (default 4)")
    cmp_.add_argument("--duration", type=values.duration, default=8.0, metavar="S",
                      help=f"length of the run, s, 0.001-{MAX_DURATION_S:g}; may be shorter "
                      "than --td (default 8)")
    cmp_.add_argument("--payload-switch", type=values.switch, default=None, metavar="T:KG",
                      help=f"change the payload to KG (0-{top:g}) at time T s, unannounced "
                      "(default: no change)")
    cmp_.add_argument("--model-payload", type=values.payload, default=None, metavar="KG",
                      help="identify the shared model at KG (and tell the controllers KG) "
                      "while the arm carries --payload: a model mismatch (default: --payload)")
    cmp_.add_argument("--noise", type=values.non_negative, default=0.0, metavar="RAD",
                      help="std of Gaussian noise on the measured tip angles, rad (default 0)")
    cmp_.add_argument("--quantization", type=values.non_negative, default=0.0, metavar="RAD",
                      help="quantisation step of the measured tip angles, rad (0 = none)")
    cmp_.add_argument("--bias", type=values.number, nargs=2, default=[0.0, 0.0], metavar="RAD",
                      help="constant bias of the measured tip angles, rad, link 1 and link 2 "
                      "(default 0 0)")
    cmp_.add_argument("--sensors", choices=["ideal", "realistic"], default=None,
                      help="a sensor preset (tlfm_rs.Sensors.ideal / .realistic) instead of "
                      "--noise/--quantization/--bias")
    seeds = cmp_.add_mutually_exclusive_group()
    seeds.add_argument("--seed", type=values.count, default=None, metavar="N",
                       help="seed of the noise and the identification record (default 0)")
    seeds.add_argument("--seeds", type=values.seeds, default=None, metavar="N,N,...",
                       help="run every controller once per seed and report the median and "
                       "the worst of each metric (e.g. 0,1,2)")
    cmp_.add_argument("--json", type=str, default=None, metavar="PATH",
                      help="write scenario and metrics as JSON")
    cmp_.add_argument("--plot", type=str, default=None, metavar="DIR",
                      help="write comparison figures (PNG) to DIR")
    _add_run_options(cmp_)
    cmp_.add_argument("--set", dest="settings", action="append", type=values.setting, default=[],
                      metavar="CONTROLLER.SETTING=VALUE",
                      help="override one setting of a controller's tuned preset, a JSON value "
                           "(e.g. nampc.horizon_start=1, 'nampc.r_du=[0.01,0.1]'); repeat")

    tun = sub.add_parser("tune", help="tune a controller on the tuning scenarios (Optuna TPE)")
    tun.add_argument("controller", type=str.lower, metavar="CONTROLLER",
                     help="controller with a search space (pd, pdff, stc, nac, nampc)")
    tun.add_argument("--trials", type=values.positive_count, default=60, metavar="N",
                     help="trial budget of the study (default 60; trials already in the "
                     "study file count)")
    tun.add_argument("--out", type=Path, default=None, metavar="FILE",
                     help="presets file to update (default tuned.json in the current directory; "
                     "use it with --presets FILE)")
    tun.add_argument("--study", type=Path, default=None, metavar="FILE",
                     help="study journal, for interrupting and resuming (default "
                     "tune-CONTROLLER.journal)")
    tun.add_argument("--duration", type=values.positive, default=6.0, metavar="S",
                     help="length of each tuning run, s, at least 3.2 (the last payload switch "
                     "of the tuning scenarios; default 6: the 3 s move and 3 s at rest)")
    tun.add_argument("--note", type=str, default="", help="text stored with the provenance")
    tun.add_argument("--no-warm-start", dest="warm_start", action="store_false",
                     help="start a new study from the class defaults only, not also from the "
                     "controller's current preset (--out's entry, else the shipped one)")
    tun.add_argument("--model-set", dest="model_settings", action="append",
                     type=values.key_value, default=[], metavar="KEY=VALUE",
                     help="an identification setting of the scenarios' models over the "
                     "controller's own (a keyword of identify_model, JSON value; repeat), e.g. "
                     "duration=40")

    pap = sub.add_parser("paper", help="the paper study: report, figures and data")
    pap.add_argument("--out", type=str, default="out/paper", metavar="DIR",
                     help="output directory (default out/paper)")
    pap.add_argument("--controllers", type=values.names, default=list(defaults),
                     help=_controllers_help(defaults) + "; each scenario adds the report's "
                     "variant rows of the chosen controllers")
    pap.add_argument("--duration", type=values.duration, default=8.0, metavar="S",
                     help=f"run length, s, 0.001-{MAX_DURATION_S:g} (default 8, as in the paper)")
    _add_run_options(pap, " (the class-default rows keep theirs)")
    pap.add_argument("--save-runs", action="store_true",
                     help="also write every run as runs/<scenario>_<row>.npz and .csv "
                     "(default: report, figures and results.json only)")
    pap.add_argument("--scheduler", default=None, metavar="ADDRESS",
                     help="run the jobs on an existing Dask scheduler (e.g. tcp://host:8786)")
    pap.add_argument("--no-progress", action="store_true", help="no progress bar")
    pap.add_argument("--no-extra", action="store_true",
                     help="only the paper's three scenarios (no extra scenarios beyond it)")
    pap.add_argument("--checks", action="store_true",
                     help="also run the acceptance checks of NAMPC's default (their own grid: "
                     "8 s runs of nampc, stc, nac and pdff at their tuned presets, whatever "
                     "--controllers and --duration say; about 200 runs) and add their section "
                     "to the report")
    pap.add_argument("--checks-seeds", type=values.seeds, default=None, metavar="N,N,...",
                     help="seeds of the checks' noise scenarios, with --checks (default 0,1,2)")

    swp = sub.add_parser(
        "sweep",
        help="robustness sweep over a grid of scenarios (Dask; resumable Parquet results)",
        description="Run every combination of the axes (each a comma-separated list or a "
        "start:stop:num range), store one Parquet row per run in --out, then draw the "
        "robustness maps, box plots and summary.md.  Re-running the same command runs only "
        "the missing jobs.",
    )
    from tlfm_rs.sweep import DEFAULT_METRIC, Grid

    sweep_defaults = list(Grid().controllers)
    swp.add_argument("--controllers", default=",".join(sweep_defaults), metavar="LIST",
                     help=_controllers_help(sweep_defaults))
    swp.add_argument("--payload", default="0.157", metavar="KG",
                     help="payloads at the start, kg (list or start:stop:num; default 0.157)")
    swp.add_argument("--payload-switch", default="none", metavar="T:KG,...",
                     help="unannounced payload changes, T:KG entries or none (default none)")
    swp.add_argument("--model-payload", default="same", metavar="KG",
                     help="payloads the shared model is identified at, or same (= --payload; "
                     "default)")
    swp.add_argument("--noise", default="0", metavar="RAD",
                     help="std of the tip-angle measurement noise, rad (default 0)")
    swp.add_argument("--sensors", default="white", metavar="LIST",
                     help="sensor models: white (noise only) and/or quantized (noise, then the "
                     "2^14-count encoder step) (default white)")
    swp.add_argument("--target", default=f"{math.pi / 4!r}:{math.pi / 6!r}",
                     metavar="RAD:RAD,...", help="final tip angles (default pi/4:pi/6)")
    swp.add_argument("--td", default="4", metavar="S", help="move times, s (default 4)")
    swp.add_argument("--duration", default="8", metavar="S", help="run lengths, s (default 8)")
    swp.add_argument("--seeds", default="0", metavar="N",
                     help="seeds of the noise and the identification (default 0)")
    swp.add_argument("--workers", type=values.count, default=None, metavar="N",
                     help="worker processes of the local Dask cluster (default: the cores; "
                     "0: run in this process)")
    swp.add_argument("--scheduler", default=None, metavar="ADDRESS",
                     help="address of an existing Dask scheduler (e.g. tcp://host:8786)")
    swp.add_argument("--batch", type=values.positive_count, default=None, metavar="N",
                     help="jobs per Dask task (default: at most 8, at least 6 batches per "
                     "worker; 1: one task per job); rows are stored as each batch finishes")
    swp.add_argument("--out", type=str, default="out/sweep", metavar="DIR",
                     help="sweep directory (default out/sweep)")
    swp.add_argument("--metric", default=None, metavar="NAME",
                     help=f"result column of the maps and the ranking (default {DEFAULT_METRIC})")
    swp.add_argument("--x-axis", default=None, metavar="AXIS", help="map x axis (default "
                     "the first axis that varies, payload first)")
    swp.add_argument("--y-axis", default=None, metavar="AXIS",
                     help="map y axis (default the next one, noise first)")
    swp.add_argument("--json", action="store_true", help="print the summary as JSON")
    swp.add_argument("--retry-errors", action="store_true",
                     help="also re-run jobs whose stored row is an error")
    swp.add_argument("--no-progress", action="store_true", help="no progress bar")
    return parser


def _overrides(settings: Sequence[tuple[str, str, Any]],
               names: Sequence[str]) -> dict[str, dict[str, Any]]:
    """``--set`` values by controller, each checked against the controller's settings."""
    from tlfm_rs.controllers import check_settings

    out: dict[str, dict[str, Any]] = {}
    for name, setting, value in settings:
        if name not in names:
            raise UsageError(f"tlfm-rs: error: --set {name}.{setting}: {name!r} is not among "
                             f"--controllers ({', '.join(names)})")
        try:
            check_settings(name, [setting])
        except TlfmError as exc:
            raise UsageError(f"tlfm-rs: error: --set {name}.{setting}: {exc}") from None
        out.setdefault(name, {})[setting] = value
    return out


def _check_controllers(names: Sequence[str]) -> None:
    from tlfm_rs.controllers import available

    known = set(available())
    unknown = [n for n in names if n not in known]
    if unknown:
        raise UsageError(
            f"tlfm-rs: error: unknown controller {unknown[0]!r} "
            f"(available: {', '.join(sorted(known))})"
        )


def _table(results: dict[str, dict[str, Any]]) -> str:
    """Fixed-width text table of metrics, one row per controller."""
    def pair(v: Sequence[float], digits: int = 3) -> str:
        return "/".join(f"{x:.{digits}g}" for x in v)

    header = ["controller", "stable", "e2 max mm", "cart max/rms mm", "e max mm",
              "e rms mrad", "e final mrad", "d2 max mm", "tau max Nm", "settle s",
              "step us med/p99"]
    rows = [header]
    for name, m in results.items():
        step = m["controller_step_us"]
        rows.append([
            name,
            "yes" if m["stable"] else "NO",
            f"{m['max_link2_error_mm']:.3g}",
            f"{m['max_cartesian_error_mm']:.3g}/{m['rms_cartesian_error_mm']:.3g}",
            pair(m["max_tracking_error_mm"]),
            pair(m["rms_tracking_error_mrad"]),
            pair(m["final_tracking_error_mrad"]),
            f"{m['max_tip_deflection_mm']:.3g}",
            pair(m["max_torque_nm"]),
            ("not settled" if m["deflection_settling_s"] is None
             else f"{m['deflection_settling_s']:.3g}"),
            f"{step['median']:.3g}/{step['p99']:.3g}",
        ])
    widths = [max(len(r[i]) for r in rows) for i in range(len(header))]
    lines = ["  ".join(c.ljust(w) for c, w in zip(r, widths)).rstrip() for r in rows]
    lines.insert(1, "  ".join("-" * w for w in widths))
    return "\n".join(lines)


def _fail(message: str) -> NoReturn:
    raise UsageError(f"tlfm-rs: error: {message}")


def _output_dir(text: str, flag: str) -> Path:
    """Create (or accept) the output directory ``text`` now, before any simulation."""
    if not text.strip():
        _fail(f"{flag}: empty path")
    path = Path(text)
    if path.exists() and not path.is_dir():
        _fail(f"{flag} {text}: exists and is not a directory")
    try:
        path.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        _fail(f"{flag} {text}: cannot create the directory ({exc.strerror or exc})")
    if not os.access(path, os.W_OK | os.X_OK):
        _fail(f"{flag} {text}: directory is not writable")
    return path


def _output_file(text: str, flag: str) -> Path:
    """Check now that ``text`` can be written (its directory is created, the file is not)."""
    if not text.strip():
        _fail(f"{flag}: empty path")
    path = Path(text)
    if text.endswith(("/", os.sep)) or path.is_dir():
        _fail(f"{flag} {text}: is a directory, expected a file")
    _output_dir(str(path.parent), f"{flag} directory")
    existed = path.exists()
    try:
        with open(path, "a", encoding="utf-8"):
            pass
    except OSError as exc:
        _fail(f"{flag} {text}: cannot write the file ({exc.strerror or exc})")
    if not existed:
        path.unlink()
    return path


def _header(kwargs: dict[str, Any], names: Sequence[str], model_payload: float | None) -> str:
    """One line naming the scenario of a comparison (printed before it runs)."""
    target = ", ".join(f"{v:.4g}" for v in kwargs["target"])
    parts = [f"payload {kwargs['payload']:g} kg"]
    if kwargs.get("payload_switch"):
        t_s, kg = kwargs["payload_switch"]
        parts.append(f"switch to {kg:g} kg at {t_s:g} s")
    if model_payload is not None and model_payload != kwargs["payload"]:
        parts.append(f"model identified at {model_payload:g} kg")
    parts.append(f"target ({target}) rad in {kwargs['td']:g} s")
    run = f"{kwargs['duration']:g} s run"
    if kwargs["duration"] < kwargs["td"]:
        run += f" (shorter than the {kwargs['td']:g} s move: it ends mid-move)"
    parts.append(run)
    sensors = kwargs.get("sensors")
    if sensors is not None and not sensors.is_ideal:
        parts.append(sensors.label())
    else:
        parts.append("ideal sensors")
    return f"scenario: {', '.join(parts)}; controllers: {', '.join(names)}"


def _compare(args: argparse.Namespace) -> int:
    from tlfm_rs.report import (
        SEED_TAG,
        Job,
        Progress,
        aggregate_metrics,
        comparison_figures,
        json_ready,
        run_jobs,
        with_presets,
    )
    from tlfm_rs.scenario import run_scenario  # noqa: F401 - import errors surface early

    _check_controllers(args.controllers)
    _check_presets(args.presets, args.controllers)
    overrides = _overrides(args.settings, args.controllers)
    json_path = None if args.json is None else _output_file(args.json, "--json")
    plot_dir = None if args.plot is None else _output_dir(args.plot, "--plot")
    kwargs: dict[str, Any] = {
        "payload": args.payload,
        "target": tuple(args.target),
        "td": args.td,
        "duration": args.duration,
        "payload_switch": args.payload_switch,
    }
    seeds = args.seeds if args.seeds is not None else [0 if args.seed is None else args.seed]
    sensors = {seed: _sensors(args, seed) for seed in seeds}
    kwargs["sensors"] = sensors[seeds[0]]
    _validate_scenario(kwargs)
    print(_header(kwargs, args.controllers, args.model_payload)
          + (f"; seeds {','.join(str(s) for s in seeds)}" if len(seeds) > 1 else ""), flush=True)
    if overrides:
        print("settings over the presets: " + "; ".join(
            f"{name} {json.dumps(opts)}" for name, opts in overrides.items()), flush=True)
    jobs = with_presets([Job("compare", name, {**kwargs, "sensors": sensors[seed]},
                             options=dict(overrides.get(name, {})),
                             model_payload=args.model_payload, label=f"{name}{SEED_TAG}{seed}")
                         for seed in seeds for name in args.controllers], args.presets)
    progress = Progress(len(jobs), enabled=len(jobs) > 1 and sys.stderr.isatty())
    runs = run_jobs(jobs, workers=_jobs(args.jobs), progress=progress)["compare"]
    per_seed = {seed: {name: runs[f"{name}{SEED_TAG}{seed}"].metrics()
                       for name in args.controllers} for seed in seeds}
    median: dict[str, dict[str, Any]] = {}
    worst: dict[str, dict[str, Any]] = {}
    for name in args.controllers:
        median[name], worst[name] = aggregate_metrics([per_seed[s][name] for s in seeds])
    if len(seeds) == 1:
        print(_table(median))
    else:
        print(f"median over seeds {','.join(str(s) for s in seeds)}")
        print(_table(median))
        print(f"\nworst over seeds {','.join(str(s) for s in seeds)}")
        print(_table(worst))
    first = {name: runs[f"{name}{SEED_TAG}{seeds[0]}"] for name in args.controllers}
    scenario = dict(next(iter(first.values())).scenario)
    scenario["controllers"] = list(first)
    scenario.pop("seed", None)
    scenario.pop("controller_options", None)  # one run's; all of them below
    scenario["seeds"] = list(seeds)
    scenario["settings"] = overrides
    written: list[Path] = []
    if json_path is not None:
        doc = {"scenario": scenario, "results": median, "worst": worst,
               "per_seed": {str(s): per_seed[s] for s in seeds}}
        json_path.write_text(json.dumps(json_ready(doc), indent=2, allow_nan=False) + "\n",
                             encoding="utf-8")
        written.append(json_path)
    if plot_dir is not None:
        figs = comparison_figures(first, plot_dir, "compare", title=_title(scenario))
        written += list(figs.values())
        for name, res in first.items():
            res.plot(path=plot_dir / f"compare_{name}.png")
            written.append(plot_dir / f"compare_{name}.png")
    for path in written:
        print(f"wrote {path}")
    return 0


def _sensors(args: argparse.Namespace, seed: int) -> Any:
    """The :class:`tlfm_rs.Sensors` of the command line at ``seed`` (the model is identified
    through them)."""
    from tlfm_rs.sensors import Sensors

    if args.sensors is not None:
        if args.noise or args.quantization or any(args.bias):
            raise UsageError("tlfm-rs: error: --sensors replaces --noise, --quantization and "
                             "--bias: give one or the others")
        preset = Sensors.realistic if args.sensors == "realistic" else Sensors.ideal
        return preset(seed=seed)
    return Sensors(noise=args.noise, quantization=args.quantization, bias=tuple(args.bias),
                   seed=seed)


def _validate_scenario(kwargs: dict[str, Any]) -> None:
    """Check scenario settings before any worker starts (run_scenario's own checks, no run)."""
    sw = kwargs.get("payload_switch")
    if sw is not None and sw[0] > kwargs["duration"]:
        raise UsageError(
            f"tlfm-rs: error: --payload-switch time {sw[0]} s is after the end of the run "
            f"({kwargs['duration']} s)"
        )
    if kwargs["duration"] < 1e-3:
        raise UsageError("tlfm-rs: error: --duration must be at least one tick (0.001 s)")
    top = values.max_payload()
    for kg in (kwargs["payload"], None if sw is None else sw[1]):
        if kg is not None and not 0.0 <= kg <= top:
            _fail(f"payload {kg:g} kg is outside the supported range 0-{top:g} kg")


def _title(scenario: dict[str, Any]) -> str:
    text = f"payload {scenario['payload']} kg"
    if scenario.get("payload_switch"):
        t_s, kg = scenario["payload_switch"]
        text += f" -> {kg} kg at {t_s} s"
    model_payload = scenario.get("model_payload")
    if model_payload is not None and model_payload != scenario["payload"]:
        text += f", model {model_payload} kg"
    if scenario.get("sensors"):
        from tlfm_rs.sensors import Sensors

        meter = Sensors(**scenario["sensors"])
        if not meter.is_ideal:
            text += f", {meter.label()}"
    return text


def _check_presets(presets: str | None, controllers: Sequence[str]) -> None:
    """SettingError (exit 2, before any run) unless ``presets`` is None or a presets file with
    an entry for every controller in ``controllers``."""
    if presets is None:
        return
    from tlfm_rs.tuning import tuned_options

    for name in dict.fromkeys(controllers):
        tuned_options(name, presets)


def _jobs(jobs: int | None) -> int:
    """``--jobs``, or its default: 2 worker processes with Dask installed, else this process."""
    if jobs is not None:
        return jobs
    from tlfm_rs.engine import has_dask

    return 2 if has_dask() else 1


def _tune(args: argparse.Namespace) -> int:
    from tlfm_rs.tuning import search_space, tune

    search_space(args.controller)  # SettingError (exit 2) for a controller without one
    entry = tune(args.controller, trials=args.trials, storage=args.study, out=args.out,
                 duration=args.duration, note=args.note, warm_start=args.warm_start,
                 model_options=dict(args.model_settings))
    print(f"{args.controller}: best J = {entry['objective_mm']:.4g} mm "
          f"({entry['provenance']['completed_trials']} trials); options "
          f"{json.dumps(entry['options'])}")
    return 0


def _paper(args: argparse.Namespace) -> int:
    from tlfm_rs.report import run_paper
    from tlfm_rs.report.checks import BASELINES, CHALLENGER, SEEDS

    _check_controllers(args.controllers)
    if args.checks_seeds is not None and not args.checks:
        raise UsageError("tlfm-rs: error: --checks-seeds needs --checks")
    if args.checks:
        _check_controllers([CHALLENGER, *BASELINES])
    out = _output_dir(args.out, "--out")
    start = time.perf_counter()
    _check_presets(args.presets, [*args.controllers, *((CHALLENGER, *BASELINES)
                                                        if args.checks else ())])
    path = run_paper(out, controllers=args.controllers, workers=_jobs(args.jobs),
                     scheduler=args.scheduler, presets=args.presets,
                     progress=not args.no_progress, duration=args.duration,
                     extra=not args.no_extra, save_runs=args.save_runs, checks=args.checks,
                     check_seeds=SEEDS if args.checks_seeds is None else args.checks_seeds)
    print(f"report: {path}  ({time.perf_counter() - start:.1f} s)")
    if args.checks:
        lines = json.loads((out / "results.json").read_text(encoding="utf-8"))["checks"]["lines"]
        failed = [line["key"] for line in lines if not line["passed"]]
        print(f"acceptance checks: {len(lines) - len(failed)} of {len(lines)} lines hold"
              + (f"; not held: {'; '.join(failed)}" if failed else ""))
    print(f"wrote {path}, {out / 'results.json'}, {out / 'figures'}"
          + (f", {out / 'runs'}" if args.save_runs else ""))
    return 0


def _sweep(args: argparse.Namespace) -> int:
    from tlfm_rs.sweep import (
        AXIS_COLUMNS,
        DEFAULT_METRIC,
        Grid,
        metric_names,
        run_sweep,
        write_summary,
    )

    axes = {
        "controllers": args.controllers,
        "payload": args.payload,
        "payload_switch": args.payload_switch,
        "model_payload": args.model_payload,
        "noise": args.noise,
        "sensors": args.sensors,
        "target": args.target,
        "td": args.td,
        "duration": args.duration,
        "seeds": args.seeds,
    }
    try:
        grid = Grid.from_axes(**axes)
    except TlfmError as exc:
        raise UsageError(f"tlfm-rs: error: {_one_line(exc)}") from None
    _check_controllers(grid.controllers)
    metric = args.metric or DEFAULT_METRIC
    if metric not in metric_names():
        raise UsageError(f"tlfm-rs: error: --metric {metric!r} is not a metric "
                         f"(e.g. {', '.join(metric_names()[:6])}, ...)")
    for flag, axis in (("--x-axis", args.x_axis), ("--y-axis", args.y_axis)):
        if axis is not None and axis not in AXIS_COLUMNS:
            raise UsageError(f"tlfm-rs: error: {flag} must be one of "
                             f"{', '.join(AXIS_COLUMNS)}, got {axis!r}")
    out = _output_dir(args.out, "--out")
    stats = run_sweep(grid, out, workers=args.workers, scheduler=args.scheduler,
                      progress=not args.no_progress and not args.json,
                      retry_errors=args.retry_errors, batch=args.batch)
    summary = write_summary(out, metric=metric, x_axis=args.x_axis, y_axis=args.y_axis,
                            stats=stats, grid=grid)
    if args.json:
        print(json.dumps(_json_safe({"sweep": stats, "summary": summary}), indent=2))
        return 0
    print(f"{stats['jobs']} jobs: {stats['ran']} ran, {stats['skipped']} already stored, "
          f"{stats['errors']} errors, {stats['unstable']} unstable "
          f"({stats['workers']} workers, {stats['wall_s']:.1f} s)")
    print(f"{'controller':<12} {'median':>10} {'worst':>10} {'unstable':>9}   ({metric})")
    for name, st in summary["ranking"].items():
        worst = "unstable" if math.isinf(st["worst"]) else f"{st['worst']:.4g}"
        print(f"{name:<12} {st['median']:>10.4g} {worst:>10} {st['unstable']:>9}")
    print(f"results: {out / 'results.parquet'}  summary: {summary['summary_md']}")
    return 0


def _json_safe(obj: Any) -> Any:
    """Replace non-finite floats by None (strict JSON)."""
    if isinstance(obj, dict):
        return {k: _json_safe(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_json_safe(v) for v in obj]
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    return obj


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of ``tlfm-rs``; returns the exit status (also used by the console script)."""
    try:
        args = build_parser().parse_args(list(sys.argv[1:] if argv is None else argv))
        if args.command == "compare":
            return _compare(args)
        if args.command == "sweep":
            return _sweep(args)
        if args.command == "tune":
            return _tune(args)
        return _paper(args)
    except UsageError as exc:
        print(str(exc), file=sys.stderr)
        return 2
    except SystemExit as exc:  # --help / --version
        return int(exc.code or 0) if not isinstance(exc.code, str) else 2
    except TlfmError as exc:
        # the library's deliberate errors only: a bad setting (SettingError, ShapeError, ...,
        # all ValueErrors) is a usage error; anything else (SolverError) a failed run.  Other
        # exceptions are bugs and keep their traceback.
        print(f"tlfm-rs: error: {_one_line(exc)}", file=sys.stderr)
        return 2 if isinstance(exc, ValueError) else 1
    except KeyboardInterrupt:
        print("tlfm-rs: interrupted", file=sys.stderr)
        return 130


def _one_line(exc: BaseException) -> str:
    text = " ".join(str(exc).split())
    return text or type(exc).__name__


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
