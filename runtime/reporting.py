"""``qam report`` and ``qam evaluate``: the CLI's side (arguments checked, errors named, the table
printed); the work is in ``components.report`` and ``components.evaluate.table``."""
from __future__ import annotations

import json
from pathlib import Path

from runtime.console import Console
from runtime.errors import QamError


def _run_dir(path: Path) -> Path:
    path = Path(path)
    if not (path / "recording.mcap").exists():
        raise QamError(f"{path}: not a run folder (no recording.mcap in it)")
    return path


def write_report(run_dir: Path) -> tuple[Path, Path]:
    from components.report.build import write
    from components.report.html import render

    run_dir = _run_dir(run_dir)
    json_path, data, report = write(run_dir)
    title = run_dir.name
    mission = run_dir / "mission.yaml"
    if mission.exists():
        import yaml

        m = yaml.safe_load(mission.read_text()) or {}
        title = f"{m.get('name', '')} (seed {m.get('seed', '?')}) — {run_dir.name}"
    return json_path, render(run_dir, data, report, title)


INSPECTION_SCHEMAS = ("qam.GeometryReport", "qam.AnomalyDetections", "qam.ScrewDetections", "qam.DefectMap")


def report_if_inspected(run_dir: Path, console: Console) -> None:
    """After ``qam run``: the report, when the run inspected anything. A report that cannot be
    made is a warning, never a failed run (the recording is what matters, and it is complete)."""
    from runtime.recording import Recording

    try:
        with Recording(run_dir) as rec:
            inspected = any(rec.schema_of(t) in INSPECTION_SCHEMAS for t in rec.topics)
        if inspected:
            json_path, html_path = write_report(run_dir)
            console.info(f"report: {html_path} ({json_path.name} beside it)")
    except Exception as err:  # noqa: BLE001 — the run itself succeeded; say why there is no report
        console.warn(f"no report for {run_dir}: {type(err).__name__}: {err} (try: qam report {run_dir})")


def _load(path: Path, what: str):
    from pydantic import ValidationError

    from schemas.inspection import InspectionReport

    try:
        return InspectionReport.model_validate_json(Path(path).read_text())
    except FileNotFoundError:
        raise QamError(f"{path}: no such {what}") from None
    except ValidationError as err:
        first = err.errors()[0]
        raise QamError(f"{path}: not an inspection report ({'.'.join(map(str, first['loc']))}: {first['msg']})") from None


def evaluate_run(run_or_report: Path, ground_truth: Path | None, console: Console) -> int:
    from components.evaluate.table import as_json, compare_reports, run_rows

    if ground_truth is not None:
        rows = compare_reports(_load(run_or_report, "report"), _load(ground_truth, "ground truth"))
        out = Path(run_or_report).with_name("evaluation.json")
    else:
        run_dir = _run_dir(run_or_report)
        if not (run_dir / "scene" / "ground_truth.json").exists():
            raise QamError(f"{run_dir}: no scene/ground_truth.json (the sim writes it; give REPORT GROUND_TRUTH instead)")
        rows = run_rows(run_dir)
        out = run_dir / "evaluation.json"
    result = as_json(rows)
    out.write_text(json.dumps(result, indent=2))
    _print(rows, console)
    console.info(f"{sum(bool(r.passed) for r in rows)} of {sum(r.passed is not None for r in rows)} targets met; "
                 f"wrote {out}")
    if not result["passed"]:
        console.error("targets missed: " + "; ".join(result["failed"]))
        return 1
    return 0


def _print(rows, console: Console) -> None:
    """The table on stdout (it is the command's output; messages go to stderr)."""
    from rich.console import Console as RichConsole
    from rich.table import Table

    table = Table(title="accuracy against the truth", show_lines=False)
    for col in ("", "quantity", "truth", "measured", "error", "target", "pass"):
        table.add_column(col)
    for r in rows:
        mark = "–" if r.passed is None else ("[green]✓[/]" if r.passed else "[bold red]✗[/]")
        table.add_row(r.section, r.quantity, r.truth, r.measured, r.error, r.target, mark)
    RichConsole(highlight=False, width=max(120, RichConsole().width)).print(table)
