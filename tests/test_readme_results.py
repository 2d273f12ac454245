"""scripts/readme_results.py: the README's results block from a paper directory."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from repo_scripts import load
from tlfm_rs.report import write_report

ROOT = Path(__file__).resolve().parents[1]


def _script():
    return load("scripts/readme_results.py")


def test_block_rows_come_from_results_and_claims_from_report(tmp_path, fake_result):
    script = _script()
    runs = {"payload_0.157": {"nampc": fake_result("nampc", 1.0),
                              "stc": fake_result("stc", 3.0)}}
    write_report(tmp_path, runs)
    results = json.loads((tmp_path / "results.json").read_text())
    m = results["results"]["payload_0.157"]["nampc"]
    block = script.block(tmp_path).splitlines()
    assert block[0] == script.BEGIN and block[-1] == script.END
    nampc_row = next(ln for ln in block if ln.startswith("| 0.157 kg | NAMPC |"))
    cells = [c.strip() for c in nampc_row.strip("|").split("|")]
    assert cells[3] == f"{m['max_link2_error_mm']:.3g}"
    assert cells[4] == (f"{m['max_cartesian_error_mm']:.3g} / "
                        f"{m['rms_cartesian_error_mm']:.3g}")
    assert cells[5] == f"{m['max_tracking_error_mm'][0]:.3g}"
    assert cells[7] == f"{m['max_torque_nm'][0]:.3g} / {m['max_torque_nm'][1]:.3g}"
    assert any(ln.startswith("| 0.157 kg | STC |") for ln in block)
    # The claim-check table is the report's, line for line.
    report = (tmp_path / "report.md").read_text().splitlines()
    claim_rows = [ln for ln in block if ln.startswith("| Payload 0.157 kg")]
    assert claim_rows and all(ln in report for ln in claim_rows)
    assert any(ln.startswith("Over all scenarios and opponents") for ln in block)


def test_write_replaces_only_the_block(tmp_path, fake_result):
    script = _script()
    write_report(tmp_path / "paper", {"payload_0.157": {"nampc": fake_result("nampc", 1.0),
                                                        "stc": fake_result("stc", 2.0)}})
    readme = tmp_path / "README.md"
    readme.write_text(f"before\n{script.BEGIN}\nold rows\n{script.END}\nafter\n")
    assert script.main([str(tmp_path / "paper"), "--write", "--readme", str(readme)]) == 0
    text = readme.read_text()
    assert text.startswith("before\n") and text.endswith("\nafter\n")
    assert "old rows" not in text and "| 0.157 kg | NAMPC |" in text
    readme.write_text("no markers\n")
    with pytest.raises(SystemExit):
        script.main([str(tmp_path / "paper"), "--write", "--readme", str(readme)])
    with pytest.raises(SystemExit):
        script.main([str(tmp_path / "missing")])


def test_the_readme_holds_one_results_block():
    text = (ROOT / "README.md").read_text(encoding="utf-8")
    script = _script()
    assert text.count(script.BEGIN) == 1 and text.count(script.END) == 1
    assert text.index(script.BEGIN) < text.index(script.END)
