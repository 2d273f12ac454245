"""The ``tlfm-rs`` command.

``tlfm-rs compare``
    Run controllers on one scenario, print a table of metrics, optionally write JSON
    ``{"scenario": {...}, "results": {name: metrics}}`` and comparison plots.
``tlfm-rs paper``
    The paper study (both payloads and the payload switch, all controllers, then the extra
    scenarios beyond the paper unless ``--no-extra``): Markdown report, figures, per-run data;
    see :func:`tlfm_rs.report.run_paper`.

Bad arguments print one line to stderr and exit with status 2 (no traceback); a library error
raised while running (e.g. a solver failure) prints one line and exits with status 1.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any, NoReturn

from tlfm_rs.errors import TlfmError

__all__ = ["build_parser", "main"]


class UsageError(Exception):
    """A bad command-line argument (exit status 2)."""


class _Parser(argparse.ArgumentParser):
    """ArgumentParser whose errors are one line, raised instead of printed with the usage."""

    def error(self, message: str) -> NoReturn:  # type: ignore[override]
        raise UsageError(f"{self.prog}: error: {message}")


def _float(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number: {text!r}") from None
    if not math.isfinite(value):
        raise argparse.ArgumentTypeError(f"not a finite number: {text!r}")
    return value


def _non_negative(text: str) -> float:
    value = _float(text)
    if value < 0:
        raise argparse.ArgumentTypeError(f"must be >= 0, got {text!r}")
    return value


def _positive(text: str) -> float:
    value = _float(text)
    if value <= 0:
        raise argparse.ArgumentTypeError(f"must be > 0, got {text!r}")
    return value


def _count(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not an integer: {text!r}") from None
    if value < 0:
        raise argparse.ArgumentTypeError(f"must be >= 0, got {text!r}")
    return value


def _switch(text: str) -> tuple[float, float]:
    t_text, sep, kg_text = text.partition(":")
    if not sep:
        raise argparse.ArgumentTypeError(f"expected T:KG (e.g. 4:0.457), got {text!r}")
    return _non_negative(t_text), _non_negative(kg_text)


def _names(text: str) -> list[str]:
    names = [n.strip().lower() for n in text.split(",") if n.strip()]
    if not names:
        raise argparse.ArgumentTypeError("expected a comma-separated list of controller names")
    return list(dict.fromkeys(names))


def build_parser() -> argparse.ArgumentParser:
    """The argument parser of ``tlfm-rs`` (exposed for documentation and tests)."""
    from tlfm_rs import __version__

    parser = _Parser(prog="tlfm-rs", description="NAMPC, STC and NAC on a two-link flexible "
                     "manipulator (Pradhan & Subudhi 2014).")
    parser.add_argument("--version", action="version", version=f"tlfm-rs {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)
    sub.required = True

    cmp_ = sub.add_parser("compare", help="run controllers on one scenario and compare them")
    cmp_.add_argument("--controllers", type=_names, default=["nampc", "stc", "nac"],
                      help="comma-separated names (default: nampc,stc,nac)")
    cmp_.add_argument("--payload", type=_non_negative, default=0.157, metavar="KG",
                      help="payload at the start, kg (default 0.157)")
    cmp_.add_argument("--target", type=_float, nargs=2, default=[math.pi / 4, math.pi / 6],
                      metavar="RAD", help="final tip angles, rad (default pi/4 pi/6)")
    cmp_.add_argument("--td", type=_positive, default=4.0, metavar="S",
                      help="duration of the reference move, s (default 4)")
    cmp_.add_argument("--duration", type=_positive, default=8.0, metavar="S",
                      help="length of the run, s (default 8)")
    cmp_.add_argument("--payload-switch", type=_switch, default=None, metavar="T:KG",
                      help="change the payload to KG at time T s, unannounced")
    cmp_.add_argument("--model-payload", type=_non_negative, default=None, metavar="KG",
                      help="identify the shared model at KG (and tell the controllers KG) "
                      "while the arm carries --payload: a model mismatch (default: --payload)")
    cmp_.add_argument("--noise", type=_non_negative, default=0.0, metavar="RAD",
                      help="std of Gaussian noise on the measured tip angles, rad")
    cmp_.add_argument("--quantization", type=_non_negative, default=0.0, metavar="RAD",
                      help="quantisation step of the measured tip angles, rad (0 = none)")
    cmp_.add_argument("--bias", type=_float, nargs=2, default=[0.0, 0.0], metavar="RAD",
                      help="constant bias of the measured tip angles, rad, link 1 and link 2")
    cmp_.add_argument("--sensors", choices=["ideal", "realistic"], default=None,
                      help="a sensor preset (tlfm_rs.Sensors.ideal / .realistic) instead of "
                      "--noise/--quantization/--bias")
    cmp_.add_argument("--seed", type=_count, default=0, metavar="N", help="noise seed")
    cmp_.add_argument("--json", type=Path, default=None, metavar="PATH",
                      help="write scenario and metrics as JSON")
    cmp_.add_argument("--plot", type=Path, default=None, metavar="DIR",
                      help="write comparison figures (PNG) to DIR")
    cmp_.add_argument("--jobs", type=_count, default=2, metavar="N",
                      help="worker processes (default 2; 1 runs in this process)")

    pap = sub.add_parser("paper", help="the paper study: report, figures and data")
    pap.add_argument("--out", type=Path, default=Path("out/paper"), metavar="DIR",
                     help="output directory (default out/paper)")
    pap.add_argument("--controllers", type=_names, default=["nampc", "stc", "nac"],
                     help="comma-separated names (default: nampc,stc,nac)")
    pap.add_argument("--duration", type=_positive, default=8.0, metavar="S",
                     help="run length, s (default 8, as in the paper)")
    pap.add_argument("--jobs", type=_count, default=2, metavar="N",
                     help="worker processes (default 2)")
    pap.add_argument("--no-progress", action="store_true", help="no progress bar")
    pap.add_argument("--no-extra", action="store_true",
                     help="only the paper's three scenarios (no extra scenarios beyond it)")
    return parser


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

    header = ["controller", "stable", "e2 max mm", "e max mrad", "e rms mrad", "e final mrad",
              "d2 max mm", "tau max Nm", "settle s", "step us med/p99"]
    rows = [header]
    for name, m in results.items():
        step = m["controller_step_us"]
        rows.append([
            name,
            "yes" if m["stable"] else "NO",
            f"{m['max_tracking_error_mm']:.3g}",
            pair(m["max_tracking_error_mrad"]),
            pair(m["rms_tracking_error_mrad"]),
            pair(m["final_tracking_error_mrad"]),
            f"{m['max_tip_deflection_mm']:.3g}",
            pair(m["max_torque_nm"]),
            f"{m['deflection_settling_s']:.3g}",
            f"{step['median']:.3g}/{step['p99']:.3g}",
        ])
    widths = [max(len(r[i]) for r in rows) for i in range(len(header))]
    lines = ["  ".join(c.ljust(w) for c, w in zip(r, widths)).rstrip() for r in rows]
    lines.insert(1, "  ".join("-" * w for w in widths))
    return "\n".join(lines)


def _compare(args: argparse.Namespace) -> int:
    from tlfm_rs.report import Job, Progress, comparison_figures, json_ready, run_jobs
    from tlfm_rs.scenario import run_scenario  # noqa: F401 - import errors surface early

    _check_controllers(args.controllers)
    kwargs: dict[str, Any] = {
        "payload": args.payload,
        "target": tuple(args.target),
        "td": args.td,
        "duration": args.duration,
        "payload_switch": args.payload_switch,
        "sensors": _sensors(args),
    }
    _validate_scenario(kwargs)
    jobs = [Job("compare", name, kwargs, model_payload=args.model_payload)
            for name in args.controllers]
    progress = Progress(len(jobs), enabled=len(jobs) > 1 and sys.stderr.isatty())
    runs = run_jobs(jobs, workers=max(args.jobs, 1), progress=progress)["compare"]
    metrics = {name: res.metrics() for name, res in runs.items()}
    print(_table(metrics))
    scenario = dict(next(iter(runs.values())).scenario)
    scenario["controllers"] = list(runs)
    if args.json is not None:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(
            json.dumps(json_ready({"scenario": scenario, "results": metrics}), indent=2,
                       allow_nan=False) + "\n",
            encoding="utf-8",
        )
    if args.plot is not None:
        comparison_figures(runs, args.plot, "compare", title=_title(scenario))
        for name, res in runs.items():
            res.plot(path=args.plot / f"compare_{name}.png")
    return 0


def _sensors(args: argparse.Namespace) -> Any:
    """The :class:`tlfm_rs.Sensors` of the command line (the model is identified through them)."""
    from tlfm_rs.sensors import Sensors

    if args.sensors is not None:
        if args.noise or args.quantization or any(args.bias):
            raise UsageError("tlfm-rs: error: --sensors replaces --noise, --quantization and "
                             "--bias: give one or the others")
        preset = Sensors.realistic if args.sensors == "realistic" else Sensors.ideal
        return preset(seed=args.seed)
    return Sensors(noise=args.noise, quantization=args.quantization, bias=tuple(args.bias),
                   seed=args.seed)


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


def _title(scenario: dict[str, Any]) -> str:
    text = f"{scenario['payload']} kg"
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


def _paper(args: argparse.Namespace) -> int:
    from tlfm_rs.report import run_paper

    _check_controllers(args.controllers)
    start = time.perf_counter()
    path = run_paper(args.out, controllers=args.controllers, workers=max(args.jobs, 1),
                     progress=not args.no_progress, duration=args.duration,
                     extra=not args.no_extra)
    print(f"report: {path}  ({time.perf_counter() - start:.1f} s)")
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of ``tlfm-rs``; returns the exit status (also used by the console script)."""
    try:
        args = build_parser().parse_args(list(sys.argv[1:] if argv is None else argv))
        if args.command == "compare":
            return _compare(args)
        return _paper(args)
    except UsageError as exc:
        print(str(exc), file=sys.stderr)
        return 2
    except SystemExit as exc:  # --help / --version
        return int(exc.code or 0) if not isinstance(exc.code, str) else 2
    except ValueError as exc:  # SettingError, ShapeError, ... from the library: bad input
        print(f"tlfm-rs: error: {_one_line(exc)}", file=sys.stderr)
        return 2
    except TlfmError as exc:  # e.g. SolverError while running
        print(f"tlfm-rs: error: {_one_line(exc)}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print("tlfm-rs: interrupted", file=sys.stderr)
        return 130


def _one_line(exc: BaseException) -> str:
    text = " ".join(str(exc).split())
    return text or type(exc).__name__


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
