"""Markdown tables of the results in bench/results/*.json, for the README.

    .venv/bin/python bench/summary.py
"""
from __future__ import annotations

import json
from pathlib import Path

RESULTS = Path(__file__).resolve().parent / "results"


def _load(name: str) -> dict | None:
    p = RESULTS / f"{name}.json"
    return json.loads(p.read_text()) if p.exists() else None


def bus(d: dict) -> list[str]:
    out = [f"**Bus** (`bench/bus.py`, closed-loop round trip between two processes, p50 / p99 ms, "
           f"median of {d.get('repeats', 1)} interleaved runs):", "",
           "| payload | raw zenoh | raw zenoh + handler thread | raw zenoh + validation | qam | qam + recorder | dora-rs 1.1 "
           "| qam / raw | qam / (raw + validation) | qam / dora |",
           "|---|---|---|---|---|---|---|---|---|---|"]
    for name, row in d["payloads"].items():
        def cell(k):
            r = row.get(k, {})
            return f"{r['p50_ms']:.2f} / {r['p99_ms']:.2f}" if "p50_ms" in r else "–"
        ratios = row["ratios"]
        out.append(f"| {name} | {cell('raw_zenoh')} | {cell('raw_zenoh_threaded')} | {cell('raw_zenoh_validated')} "
                   f"| {cell('qam')} | {cell('qam_recording')} | {cell('dora')} | {ratios['qam_p50_over_raw']:.2f} "
                   f"| {ratios.get('qam_p50_over_raw_validated', float('nan')):.2f} "
                   f"| {ratios.get('qam_p50_over_dora', float('nan')):.2f} |")
    return out


def codecs(d: dict) -> list[str]:
    out = ["**Codecs** (`bench/codecs.py`, median ms per encode / decode, qam's allocator settings):", "",
           "| payload | protobuf (qam, bulk appended) | protobuf (stock) | JSON + base64 | JSON bytes / protobuf bytes |",
           "|---|---|---|---|---|"]
    for name, row in d["results"]["qam_allocator"].items():
        if "protobuf_qam" not in row:
            continue
        c = lambda k: f"{row[k]['encode_ms']:.2f} / {row[k]['decode_ms']:.2f}"  # noqa: E731
        out.append(f"| {name} | {c('protobuf_qam')} | {c('protobuf_stock')} | {c('json_base64')} "
                   f"| {row['json_base64']['bytes'] / row['protobuf_qam']['bytes']:.2f} |")
    return out


def recorder(d: dict) -> list[str]:
    out = [f"**Recorder** (`bench/recorder.py`, {d.get('sim_seconds', '?')} s of 30 Hz 1280x720 RGB + depth + 100 Hz joints):", "",
           "| compression | MB/s (sim) | drops | real-time factor | recorder CPU (% of a core) | extra CPU of the run | file |",
           "|---|---|---|---|---|---|---|"]
    for name, r in d["rows"].items():
        if not r.get("recorder_enabled"):
            continue
        out.append(f"| {r['compression']} | {r.get('mb_per_s_sim', float('nan')):.1f} | {r.get('drops_total', '?')} "
                   f"| {r.get('achieved_real_time_factor', float('nan')):.3f} | {r.get('recorder_cpu_pct_of_core', float('nan')):.0f} "
                   f"| {r.get('run_cpu_s_over_recorder_off', float('nan')):.1f} s | {r.get('file_bytes', 0) / 1e6:.0f} MB |")
    return out


def sim(d: dict) -> list[str]:
    base = d.get("baseline")
    head = f"| what | ms | per second | before ({base['commit']}), ms | after / before |" if base else \
        "| what | ms | per second |"
    out = ["**Simulator** (`bench/sim.py`, median):", "", head, "|---|---|---|" + ("---|---|" if base else "")]
    for group in ("sensors", "renderer_640x480", "planning"):
        for name, r in d[group].items():
            if isinstance(r, dict):
                row = f"| {group}: {name} | {r['median_ms']:.2f} | {r['per_s']:.1f} |"
                if base:
                    b = base.get(group, {}).get(name)
                    row += f" {b['median_ms']:.2f} | {r['median_ms'] / b['median_ms']:.2f} |" if isinstance(b, dict) \
                        else " – | – |"
                out.append(row)
    return out


def map_collision(d: dict) -> list[str]:
    base = d.get("baseline")
    out = [f"**Arm against the map** (`bench/map_collision.py`: the arm controller's `MapCollision`, "
           f"a body of {d['body_points']} points in the 5 cm and 2 cm grids, {d['paths']} trajectories of 100 samples"
           + (f", median of {base['rounds']} runs interleaved with the code at {base['commit']}" if base else "") + "):", "",
           "| what | ms | " + (f"before ({base['commit']}), ms | before / after |" if base else ""),
           "|---|---|" + ("---|---|" if base else "")]
    for key, what in (("states_ms", "one body's voxels and states (`_Layer.states`)"),
                      ("blocked_ms_per_sample", "`blocked()`, per trajectory sample")):
        row = f"| {what} | {d[key]:.3f} |"
        if base:
            row += f" {base[key]:.3f} | {base[key] / d[key]:.2f}x |"
        out.append(row)
    return out


def mapping(d: dict) -> list[str]:
    i, f, n = d["integration"], d["frontiers"], d["nbv_scoring"]
    out = ["**Mapping and planning** (`bench/mapping.py`, one run):", "",
           "| what | qam | peer | ratio |", "|---|---|---|---|",
           f"| map integration, {i['frames']} Kinect frames at {i['resolution_m'] * 100:.0f} cm (M points/s) "
           f"| {i['qam_points_per_s'] / 1e6:.2f} | OctoMap (pyoctomap) {i['octomap_points_per_s'] / 1e6:.2f} "
           f"| {i['ratio_qam_over_octomap']:.1f}x |",
           f"| frontier update after a frame, {f['voxels'] / 1e6:.1f} M voxels (ms, median) "
           f"| incremental {f['incremental_ms_median']:.1f} | full scan {f['full_ms_median']:.1f} "
           f"| {f['ratio_full_over_incremental']:.2g}x (agree: {f['agree']}) |",
           *([f"| frontier update, same frames, a larger bounded space: {g['voxels'] / 1e6:.1f} M voxels (ms, median) "
              f"| incremental {g['incremental_ms_median']:.1f} | full scan {g['full_ms_median']:.1f} "
              f"| {g['ratio_full_over_incremental']:.2g}x (agree: {g['agree']}) |"] if (g := d.get("frontiers_large_space")) else []),
           f"| NBV: score all {n['candidates']} candidates, {n['voxels'] / 1e6:.1f} M voxels (ms) | {n['ms_all']:.0f} "
           f"({n['ms_per_candidate']:.1f} per candidate) | – | – |", "",
           "| viewpoints | greedy: m, s | qam 2-opt + Or-opt: m, s (vs greedy) | fast-tsp 2 s: m, s (vs greedy) |",
           "|---|---|---|---|"]
    for k, row in d["tsp"].items():
        cell = lambda r: f"{r['length_m']:.1f}, {r['s']:.3f} ({r['vs_greedy']:.3f})" if r else "–"  # noqa: E731
        g = row["greedy"]
        out.append(f"| {k} | {g['length_m']:.1f}, {g['s']:.3f} | {cell(row.get('qam_2opt_oropt'))} "
                   f"| {cell(row.get('fast_tsp_2s'))} |")
    m = d.get("mission")
    if m:
        out += ["", "| stage (missions/explore.yaml) | views | sim s | wall s | coverage (evaluator) | ended |",
                "|---|---|---|---|---|---|"]
        for stage in ("explore", "nbv", "segment", "scan", "geometry", "screws"):
            r = m.get(stage)
            if r:
                cov = f"{r['coverage']:.2%}" if r.get("coverage") is not None else "–"
                out.append(f"| {stage} | {r['views']} | {r['sim_s']:.1f} | {r['wall_s']:.1f} | {cov} | {r['detail']} |")
        out.append(f"| **stages 1-3** | | | **{m.get('stages_1_3_wall_s', m['total_wall_s']):.0f}** | | |")
        g = m.get("geometry", {}).get("vs_truth")
        if g:
            out += ["", "| geometry vs truth | measured | truth | error |", "|---|---|---|---|"]
            for sid, r in g["surfaces"].items():
                if r.get("truth"):
                    out.append(f"| {sid} ({r['truth']}): not flat | {r['not_flat_measured']:.2%} | {r['not_flat_truth']:.2%} "
                               f"| {r['not_flat_error_pp']:+.2f} pp |")
                    out.append(f"| {sid} ({r['truth']}): max displacement | {r['max_dev_measured_mm']:.1f} mm "
                               f"| {r['max_dev_truth_mm']:.1f} mm | {r['max_dev_error_mm']:+.1f} mm |")
            if "corner_error_deg" in g:
                out.append(f"| corner angle | {g['corner_measured_deg']:.3f} deg | {g['corner_truth_deg']:.3f} deg "
                           f"| {g['corner_error_deg']:+.3f} deg |")
        sc = m.get("screws", {}).get("vs_truth")
        if sc:
            out += ["", f"Screws vs truth: {sc['found']} of {sc['truth']} found, {len(sc['false'])} false"
                        f" (missed: {', '.join(sc['missed']) or 'none'}), position error {sc['position_error_mm_median']:.1f} mm"
                        f" (median); laser check: {sc['states_right']} of {sc['checked']} states right, loose "
                        f"{sc['loose_flagged_right']} of {sc['loose_truth']} flagged, protrusion error ≤ "
                        f"{sc['protrusion_error_mm_max']:.2f} mm."]
    return out


def detection(d: dict) -> list[str]:
    s, g = d["screws"], d["geometry"]
    out = ["**Detection** (`bench/detection.py`, one run):", "",
           "| what | ms | note |", "|---|---|---|",
           f"| screw detector, one {s['width']}x{s['height']} D415 frame (median of {s['frames']}) | "
           f"{s['ms_median']['total']:.0f} | Hough {s['ms_median']['hough']:.0f}, crops {s['ms_median']['crops']:.0f}, "
           f"CNN {s['ms_median']['cnn']:.0f}, lift {s['ms_median']['lift']:.1f}; {s['candidates_median']:.0f} candidates |",
           f"| CNN per crop, batched (a frame's candidates at once) | {s['cnn_ms_per_crop_batched']:.2f} | one at a time: "
           f"{s['cnn_ms_per_crop_one_by_one']:.2f} ms ({s['batching_speedup']:.1f}x) |",
           f"| geometry detector on {g['points'] / 1e6:.1f} M dense points (once, after the scan) | {1e3 * g['s']:.0f} | |"]
    if "anomalies" in d:
        a = d["anomalies"]
        m = a["ms_median"]
        out.append(f"| anomaly pipeline, one close {a['width']}x{a['height']} frame (median of {a['frames']}) | "
                   f"{m['total']:.0f} | paper's 2-D steps alone {m['paper_2d']:.0f}; fused depth {m['fused_depth']:.0f}, "
                   f"creases {m['creases']:.0f}, detect {m['detect']:.0f}, 3-D residual {m['residual']:.0f}, merge onto "
                   f"the 1 mm grid {m['merge']:.0f}; the final merge {a['merge_at_end_ms']:.0f} once |")
    if "stage3" in d:
        st = d["stage3"]
        out.append(f"| stage 3: one view (move + capture), wall | {1e3 * st['wall_s_per_view']:.0f} | keeps up: "
                   f"{d['keeps_up']} |")
    return out


def registration(d: dict) -> list[str]:
    out = [f"**Registration** (`bench/registration.py`: a dense D415 model of the mockup's corner vs a sparse "
           f"Kinect site model, moved {d['perturbation']} and registered back, {d['trials']} draws, medians; "
           "translation error at the model's centre, against the truth):", "",
           "| site model | ratio | method | rotation ° | translation mm | s per registration | rotation vs plain ICP "
           "| translation vs plain ICP | translation vs point-to-plane ICP | time vs point-to-plane ICP |",
           "|---|---|---|---|---|---|---|---|---|---|"]
    for case, ratios in d["cases"].items():
        for ratio, row in ratios.items():
            for m, r in row["methods"].items():
                plain = (f"{r['rotation_vs_plain_icp']:.2f} | {r['translation_vs_plain_icp']:.2f}"
                         if "rotation_vs_plain_icp" in r else "– | –")  # results from before the plain row
                out.append(f"| {case.replace('_', ' ')} | {ratio} | {m} | {r['rotation_deg_median']:.3f} | "
                           f"{r['translation_mm_median']:.1f} | {r['seconds_median']:.2f} | {plain} | "
                           f"{r['translation_vs_icp']:.2f} | {r['time_vs_icp']:.3f} |")
    return out


def main() -> None:
    parts = []
    for name, fn in (("bus", bus), ("codecs", codecs), ("recorder", recorder), ("sim", sim), ("map_collision", map_collision),
                     ("mapping", mapping),
                     ("detection", detection), ("registration", registration)):
        d = _load(name)
        if d is not None:
            parts.append("\n".join(fn(d)))
    print("\n\n".join(parts))


if __name__ == "__main__":
    main()
