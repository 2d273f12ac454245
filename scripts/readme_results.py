"""The README's results block, generated from a `tlfm-rs paper --out DIR` directory.

Reads ``DIR/results.json`` (the metrics of every row) and ``DIR/report.md`` (the claim check,
copied as the report writes it) and prints the block that sits between the README's
``<!-- results:begin -->`` and ``<!-- results:end -->`` markers; with ``--write`` it replaces
that block in README.md instead.

    tlfm-rs paper --out out/paper
    python scripts/readme_results.py out/paper --write
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

from tlfm_rs.report import EXTRA_SCENARIOS
from tlfm_rs.report.markdown import format_value

BEGIN = "<!-- results:begin -->"
END = "<!-- results:end -->"

#: Scenario key of results.json -> the README's short label (* = beyond the paper).
SCENARIO_LABELS = {
    "payload_0.157": "0.157 kg",
    "payload_0.457": "0.457 kg",
    "switch_0.157_to_0.457": "switch 0.157→0.457 kg at 4 s",
    "switch_0.157_to_0.457_at_2s": "switch at 2 s (mid-move)*",
    "mismatch_model_0.157_arm_0.457": "model 0.157 kg, arm 0.457 kg*",
    "realistic_sensors_0.157": "realistic sensors, 0.157 kg*",
    "realistic_sensors_0.457": "realistic sensors, 0.457 kg*",
}

#: Row label of results.json -> the README's controller name.
CONTROLLER_LABELS = {
    "nampc": "NAMPC",
    "stc": "STC",
    "nac": "NAC",
    "pd": "PD",
    "pdff": "PD+FF",
    "stc_untuned": "STC (untuned)",
}

HEADER = ("| scenario | controller | stable | link-2 max error (mm) | Cartesian max / RMS (mm) "
          "| link-1 max error (mm) | link-2 max deflection (mm) | peak torque j1 / j2 (N m) "
          "| deflection settling (s) |")

CLAIM_HEADING = "# Claim check: NAMPC against every other controller"


def result_rows(results: dict[str, Any]) -> list[str]:
    """The README's table rows, one per scenario and controller (medians for seeded ones)."""
    rows = [HEADER, "|---" * 9 + "|"]
    for key, per_row in results["results"].items():
        scenario = SCENARIO_LABELS.get(key, key)
        seeded = any(name.endswith("@worst") for name in per_row)
        for name, m in per_row.items():
            if name not in CONTROLLER_LABELS:
                continue  # the @worst rows, and variants the README does not show
            label = CONTROLLER_LABELS[name]
            if seeded:
                label += f" (median of {len(EXTRA_SCENARIOS[key].seeds)} seeds)"
            settle = m["deflection_settling_s"]
            rows.append(
                f"| {scenario} | {label} | {format_value(bool(m['stable']))} "
                f"| {format_value(m['max_link2_error_mm'])} "
                f"| {format_value(m['max_cartesian_error_mm'])} / {format_value(m['rms_cartesian_error_mm'])} "
                f"| {format_value(m['max_tracking_error_mm'][0])} | {format_value(m['max_tip_deflection_mm'])} "
                f"| {format_value(m['max_torque_nm'])} "
                f"| {'not settled' if settle is None else format_value(settle)} |")
    return rows


def claim_lines(report: str) -> list[str]:
    """The claim-check table and its totals line, as report.md has them."""
    lines = report.splitlines()
    try:
        start = lines.index(CLAIM_HEADING)
    except ValueError:
        raise SystemExit(f"report.md has no '{CLAIM_HEADING}' section") from None
    end = start + 1
    while end < len(lines) and not lines[end].startswith("| "):
        end += 1
    table = []
    while end < len(lines) and lines[end].startswith("|"):
        table.append(lines[end])
        end += 1
    totals = next((ln for ln in lines[end:]
                   if ln.startswith("Over all scenarios and opponents")), None)
    if not table or totals is None:
        raise SystemExit("report.md's claim check has no table or no totals line")
    return [*table, "", totals]


def block(out_dir: Path) -> str:
    """The README block for one paper directory."""
    results = json.loads((out_dir / "results.json").read_text(encoding="utf-8"))
    report = (out_dir / "report.md").read_text(encoding="utf-8")
    lines = [BEGIN, *result_rows(results), "",
             ("The claim check of the report (NAMPC against every other controller, per "
              "metric; win = lower by more than 10 %, loss = higher by more than 10 %, an "
              "unstable run loses):"), "", *claim_lines(report), END]
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("out_dir", type=Path, help="a `tlfm-rs paper --out` directory")
    parser.add_argument("--write", action="store_true",
                        help="replace the block in README.md instead of printing it")
    parser.add_argument("--readme", type=Path,
                        default=Path(__file__).resolve().parents[1] / "README.md")
    args = parser.parse_args(argv)
    for name in ("results.json", "report.md"):
        if not (args.out_dir / name).is_file():
            parser.error(f"{args.out_dir / name} does not exist: run `tlfm-rs paper --out "
                         f"{args.out_dir}` first")
    text = block(args.out_dir)
    if not args.write:
        print(text)
        return 0
    readme = args.readme.read_text(encoding="utf-8")
    if readme.count(BEGIN) != 1 or readme.count(END) != 1:
        parser.error(f"{args.readme} must hold exactly one {BEGIN} ... {END} block")
    head, rest = readme.split(BEGIN)
    _, tail = rest.split(END)
    args.readme.write_text(head + text + tail, encoding="utf-8")
    return 0


if __name__ == "__main__":
    sys.exit(main())
