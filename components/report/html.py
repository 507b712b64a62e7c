"""report.html: the inspection report a site inspector reads, one self-contained file.

Per inspected surface a flatness heat map (the geometry detector's cells, the threshold's contour)
beside an orthophoto with the anomalies outlined and the screws marked by state; then the paper's
results paragraph beside this run's numbers, the screw table, the anomalies, the world-locked
defect map, the registration and the coverage of every stage. Figures are matplotlib PNGs
embedded as data URIs: the file opens anywhere, offline.
"""
from __future__ import annotations

import base64
import html
import io
from pathlib import Path

import cv2
import numpy as np

from components.geometry.flatness import in_plane_axes
from components.report.build import RunData
from components.report.orthophoto import orthophotos
from schemas.inspection import InspectionReport, SurfaceGrid
from schemas.map import cloud_values

# Sec. III of the paper, its mockup (1500 x 745 x 1980 mm): what it reported, no truth to compare with
PAPER = {"not flat": "8.18 %", "max displacement": "28.95 mm", "corner angle off 90°": "−0.54°",
         "surface anomalies": "85,661.28 mm² (3.86 %)", "loose screws": "1 of 33"}
STATE_COLOURS = {"ok": "#2ca02c", "loose": "#d62728", "recessed": "#1f77b4", "unknown": "#7f7f7f"}
STYLE = """body{font-family:system-ui,sans-serif;margin:2em auto;max-width:1100px;color:#222}
table{border-collapse:collapse;margin:.6em 0 1.4em}td,th{border:1px solid #ccc;padding:.25em .6em;text-align:left}
th{background:#f3f3f3}h1{margin-bottom:.1em}.sub{color:#666;margin-top:0}img{max-width:100%}
.num{text-align:right;font-variant-numeric:tabular-nums}"""


def _png(fig) -> str:
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=100, bbox_inches="tight")
    import matplotlib.pyplot as plt

    plt.close(fig)
    return "data:image/png;base64," + base64.b64encode(buf.getvalue()).decode()


class _mm(float):
    """A world coordinate in metres, shown to the millimetre."""


def _table(header: list[str], rows: list[list]) -> str:
    def cell(v):
        if isinstance(v, _mm):
            return f'<td class="num">{v:.3f}</td>'
        if isinstance(v, float):
            return f'<td class="num">{v:,.2f}</td>'
        return f"<td>{html.escape(str(v))}</td>"
    head = "".join(f"<th>{html.escape(h)}</th>" for h in header)
    body = "".join("<tr>" + "".join(cell(v) for v in r) + "</tr>" for r in rows)
    return f"<table><tr>{head}</tr>{body}</table>"


def _drawn_frames(run_dir: Path) -> list[SurfaceGrid]:
    """The mission's drawn surfaces (``site.nominal_surfaces``) as rasters: where a run measured
    no surface of its own, its screws are still shown on the wall they are on."""
    import yaml

    from components.anomalies.grid import Surface
    from schemas.planning import Patch
    from schemas.site import NominalSurface

    mission = run_dir / "mission.yaml"
    site = (yaml.safe_load(mission.read_text()) or {}).get("site") or {} if mission.exists() else {}
    faces = [NominalSurface.model_validate(f) for f in site.get("nominal_surfaces") or []]
    return [Surface.of_patch(f.id, Patch.of_nominal(i, f), 4.0, 0.0).grid() for i, f in enumerate(faces)]


def _surface_frames(report: InspectionReport, data: RunData) -> list[SurfaceGrid]:
    """Each reported surface's raster: the anomaly detector's, or one spanning its flatness cells."""
    grids = {g.surface: g for g in (data.anomalies.grids if data.anomalies else [])}
    out = []
    cells = data.flatness.xyz() if data.flatness is not None else np.zeros((0, 3))
    for s in report.surfaces:
        if s.id in grids:
            out.append(grids[s.id])
            continue
        n, c = np.array(s.normal), np.array(s.centroid_m)
        near = cells[np.abs((cells - c) @ n) < 0.05] if len(cells) else np.zeros((0, 3))
        if len(near) < 10:
            continue
        u, v = in_plane_axes(n)
        if v[2] < 0:
            v = -v
        if np.cross(u, v) @ n < 0:
            u = -u
        uv = np.stack([(near - c) @ u, (near - c) @ v], -1)
        lo, hi = uv.min(0), uv.max(0)
        out.append(SurfaceGrid(surface=s.id, origin_m=tuple(c + lo[0] * u + lo[1] * v), axis_s=tuple(u), axis_t=tuple(v),
                               normal=tuple(n), mm_per_px=4.0, width_px=int((hi[0] - lo[0]) * 250) + 1,
                               height_px=int((hi[1] - lo[1]) * 250) + 1))
    return out


def _st(grid: SurfaceGrid, p: np.ndarray) -> np.ndarray:
    d = np.asarray(p, float) - np.asarray(grid.origin_m)
    return np.stack([d @ np.asarray(grid.axis_s), d @ np.asarray(grid.axis_t)], -1)


def _surface_figure(grid: SurfaceGrid, report: InspectionReport, data: RunData, photo: np.ndarray | None) -> str:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    width_m, height_m = grid.width_px * grid.mm_per_px / 1000, grid.height_px * grid.mm_per_px / 1000
    extent = (0, width_m, 0, height_m)
    fig, axes = plt.subplots(1, 2, figsize=(11, 5.6))
    ax = axes[0]
    surface = next((s for s in report.surfaces if s.id == grid.surface), None)
    if surface is None:  # a surface of the mission's drawing: no flatness measured on it
        fig.delaxes(ax)
    elif data.flatness is not None:
        cells, dev = data.flatness.xyz(), cloud_values(data.flatness, "deviation_mm")
        near = np.abs((cells - np.asarray(grid.origin_m)) @ np.asarray(grid.normal)) < 0.06
        st, d = _st(grid, cells[near]), dev[near]
        px = 0.005
        img = np.full((int(height_m / px) + 1, int(width_m / px) + 1), np.nan)
        ij = np.floor(st / px).astype(int)
        ok = (ij[:, 0] >= 0) & (ij[:, 0] < img.shape[1]) & (ij[:, 1] >= 0) & (ij[:, 1] < img.shape[0])
        img[img.shape[0] - 1 - ij[ok, 1], ij[ok, 0]] = d[ok]
        lim = max(surface.flatness_threshold_mm * 1.5, float(np.nanmax(np.abs(img))) if np.isfinite(img).any() else 1)
        im = ax.imshow(img, extent=extent, cmap="RdBu_r", vmin=-lim, vmax=lim, interpolation="nearest")
        filled = np.nan_to_num(np.abs(img), nan=0.0)
        if (filled > surface.flatness_threshold_mm).any():
            ax.contour(np.flipud(filled), levels=[surface.flatness_threshold_mm], extent=extent, colors="k",
                       linewidths=0.8)
        fig.colorbar(im, ax=ax, shrink=0.8, label="deviation from the plane (mm)")
    if surface is not None:
        ax.set_title(f"flatness: {surface.not_flat_fraction:.2%} beyond {surface.flatness_threshold_mm:g} mm\n"
                     f"max {surface.max_deviation_mm:.1f} mm", fontsize=10)
        ax.set_xlabel("s (m)")
        ax.set_ylabel("t (m)")
    ax = axes[1]
    if photo is not None:
        ax.imshow(photo, extent=extent, interpolation="bilinear")
    if surface is not None and surface.anomaly_mask is not None and data.anomalies is not None:
        k = [g.surface for g in data.anomalies.grids].index(grid.surface)
        labels = data.anomalies.mask(k)
        names = {v: a for a, v in surface.anomaly_mask.labels.items()}
        kinds = {a.id: a.kind for a in report.anomalies}
        for value, aid in names.items():
            contours, _ = cv2.findContours((labels == value).astype(np.uint8), cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
            colour = "#ff00ff" if kinds.get(aid) == "crack" else "#ffbf00"
            for c in contours:
                c = c.reshape(-1, 2) * grid.mm_per_px / 1000
                ax.plot(np.r_[c[:, 0], c[:1, 0]], height_m - np.r_[c[:, 1], c[:1, 1]], color=colour, linewidth=1.2)
    normals = {d.id: d.normal for d in data.defects.defects} if data.defects is not None else {}
    screws = [s for s in report.screws if abs((np.array(s.position_m) - np.asarray(grid.origin_m)) @ np.asarray(grid.normal)) < 0.03
              and (normals.get(s.id) is None or abs(np.dot(normals[s.id], grid.normal)) > 0.9)]  # not the next wall's
    for state, colour in STATE_COLOURS.items():
        pts = [s.position_m for s in screws if s.state == state]
        if pts:
            st = _st(grid, np.array(pts))
            ax.scatter(st[:, 0], st[:, 1], s=36, facecolors="none", edgecolors=colour, linewidths=1.6, label=f"screw {state}")
    if screws:
        ax.legend(loc="upper right", fontsize=8)
    ax.set_xlim(0, width_m)
    ax.set_ylim(0, height_m)
    ax.set_aspect("equal")
    ax.set_title("anomalies (orange: discoloration, magenta: crack)\nand screws", fontsize=10)
    ax.set_xlabel("s (m)")
    return _png(fig)


def _results_rows(report: InspectionReport) -> list[list]:
    loose = sum(s.state == "loose" for s in report.screws)
    return [["not flat", PAPER["not flat"], f"{report.not_flat_fraction:.2%}" if report.surfaces else "–"],
            ["max displacement", PAPER["max displacement"], f"{report.max_deviation_mm:.2f} mm" if report.surfaces else "–"],
            ["corner angle off 90°", PAPER["corner angle off 90°"],
             f"{report.corner_angle_deviation_deg:+.2f}°" if report.corner_angle_deviation_deg is not None else "–"],
            ["surface anomalies", PAPER["surface anomalies"],
             f"{report.anomaly_area_mm2:,.2f} mm² ({report.anomaly_fraction:.2%})" if report.anomalies else "–"],
            ["loose screws", PAPER["loose screws"], f"{loose} of {len(report.screws)}" if report.screws else "–"]]


def render(run_dir: Path, data: RunData, report: InspectionReport, title: str = "") -> Path:
    run_dir = Path(run_dir)
    grids = _surface_frames(report, data)
    if not grids and report.screws:
        grids = [g for g in _drawn_frames(run_dir) if any(
            abs((np.array(sc.position_m) - np.asarray(g.origin_m)) @ np.asarray(g.normal)) < 0.03 for sc in report.screws)]
    photos = orthophotos(run_dir, grids) if grids else {}
    measured = {s.id for s in report.surfaces}
    grids = [g for g in grids if g.surface in measured or photos[g.surface][1] > 0.1]  # drawn walls nobody filmed: none
    parts = [f"<h1>Inspection report</h1><p class='sub'>{html.escape(title or run_dir.name)}</p>",
             "<h2>Results</h2><p>The paper's mockup (its Sec. III) beside this run.</p>",
             _table(["quantity", "paper", "this run"], _results_rows(report))]
    for g in grids:
        parts.append(f"<h2>Surface {html.escape(g.surface)}</h2>")
        parts.append(f'<img alt="flatness and anomalies of {html.escape(g.surface)}" '
                     f'src="{_surface_figure(g, report, data, photos[g.surface][0])}">')
    if report.screws:
        parts.append("<h2>Screws</h2>")
        parts.append(_table(["id", "state", "protrusion (mm)", "x (m)", "y (m)", "z (m)"],
                            [[s.id, s.state, "–" if s.protrusion_mm is None else float(s.protrusion_mm), *map(_mm, s.position_m)]
                             for s in report.screws]))
    if report.anomalies:
        parts.append("<h2>Surface anomalies</h2>")
        parts.append(_table(["id", "kind", "surface", "area (mm²)", "x (m)", "y (m)", "z (m)"],
                            [[a.id, a.kind, a.surface, float(a.area_mm2), *map(_mm, a.centroid_m)] for a in report.anomalies]))
    if data.defects is not None:
        parts.append(f"<h2>World-locked defect map</h2><p>Locked to the {data.defects.lock}'s frame; "
                     "positions after registration, with their 1-sigma uncertainty.</p>")
        parts.append(_table(["id", "kind", "x (m)", "y (m)", "z (m)", "± (mm)", "state / size"],
                            [[d.id, d.kind, *map(_mm, d.position_m), float(d.position_std_mm),
                              d.state or ("" if d.size_mm is None else f"{d.size_mm:+.1f} mm")] for d in data.defects.defects]))
    if data.registration is not None:
        r = data.registration
        moved = [f.translation_mm for f in r.frames]
        rows = [["dense frames registered (ICP)", len(r.frames)],
                ["median frame correction (mm)", float(np.median(moved)) if moved else 0.0],
                ["local model points", r.local_points], ["site model points", r.site_points]]
        if r.site is not None:
            rows += [["site registration (CICP): measured", f"{r.site.measured_translation_mm:.1f} mm, {r.site.measured_rotation_deg:.2f}°"],
                     ["site registration: applied", f"{r.site.applied_translation_mm:.2f} mm, {r.site.applied_rotation_deg:.3f}° "
                                                    f"(robot ±{r.site.prior_sigma_mm:.1f} mm vs site ±{r.site.site_sigma_mm:.0f} mm)"],
                     ["CICP surfels (local / site)", f"{r.site.local_surfels} / {r.site.site_surfels}"]]
        parts.append("<h2>Registration</h2>" + _table(["", ""], rows))
    if data.highlight is not None:
        reached = sum(v.status == "reached" for v in data.highlight.views)
        parts.append(f"<p>Laser highlight: the cross-line was put on {reached} of {len(data.highlight.views)} defects.</p>")
    if data.stages:
        parts.append("<h2>Stages</h2>")
        parts.append(_table(["stage", "state", "views", "coverage (planner's)", "detail"],
                            [[s.stage, s.state, s.views, "–" if s.coverage is None else f"{s.coverage:.1%}", s.detail]
                             for s in data.stages.values()]))
    page = (f"<!doctype html><html><head><meta charset='utf-8'><title>Inspection report: {html.escape(title or run_dir.name)}"
            f"</title><style>{STYLE}</style></head><body>{''.join(parts)}</body></html>")
    path = run_dir / "report.html"
    path.write_text(page)
    return path
