"""``bench.md``: the bench's tables in Markdown, and the speed goals judged against what the
speed section measured."""

from __future__ import annotations

import math
from typing import Any

TARGETS = {
    "render_seconds": 0.1,
    "pov_speedup": 3.0,
    "mrays_per_second": 50.0,
    "many_over_bench": 3.0,
    "cold_compile_seconds": 1.0,
    "cached_compile_seconds": 0.05,
}
"""The speed goals for the peer scene at 1280x720 (reported, never asserted)."""


def speed_targets(rec: dict[str, Any]) -> list[dict[str, Any]]:
    """The speed goals: measured value, goal, met or not (judged only at 1280x720)."""
    rows = rec["runs"]
    full = rec["width"] == 1280 and rec["height"] == 720
    out = []

    def add(
        name: str, value: float | None, target: float, lower_is_better: bool, unit: str
    ) -> None:
        met = None if value is None else (value <= target if lower_is_better else value >= target)
        out.append(
            {
                "target": name,
                "value": value,
                "goal": target,
                "unit": unit,
                "lower_is_better": lower_is_better,
                "met": met,
                "at_target_size": full,
            }
        )

    add(
        "render time (kernel, all tiles)",
        rows["bench"]["kernel"]["median"],
        TARGETS["render_seconds"],
        True,
        "s",
    )
    add("speedup over POV-Ray trace", rec.get("povray_speedup"), TARGETS["pov_speedup"], False, "x")
    add("Mrays/s", rows["bench"]["mrays_per_second"], TARGETS["mrays_per_second"], False, "Mrays/s")
    add(
        "many / bench time (BVH)", rec.get("many_over_bench"), TARGETS["many_over_bench"], True, "x"
    )
    comp = rec.get("compile") or {}
    add(
        "new variant compile (cold)",
        (comp.get("cold") or {}).get("compile_seconds"),
        TARGETS["cold_compile_seconds"],
        True,
        "s",
    )
    add(
        "cached variant load (disk, new process)",
        (comp.get("disk") or {}).get("compile_seconds"),
        TARGETS["cached_compile_seconds"],
        True,
        "s",
    )
    proc = rec.get("process") or {}
    tw = (proc.get("tessera_wall") or {}).get("median")
    pw = (proc.get("povray_wall") or {}).get("median")
    add("whole process tessera / povray", (tw / pw) if tw and pw else None, 1.0, True, "x")
    return out


def _f(x: Any, fmt: str = ".3g", none: str = "–") -> str:
    if x is None:
        return none
    if isinstance(x, float) and math.isinf(x):
        return "∞"
    return format(x, fmt)


def _ms(s: dict[str, Any]) -> str:
    if s.get("median") is None:
        return "–"
    return f"{s['median'] * 1e3:.2f} [{s['min'] * 1e3:.2f}–{s['max'] * 1e3:.2f}]"


def markdown_report(report: dict[str, Any]) -> str:
    """The bench tables in Markdown."""
    m = report["machine"]
    lines = [
        "# Tessera bench",
        "",
        f"Command: `{report['command']}` · machine: {m.get('processor')}, {m.get('cpus')} CPUs, "
        f"load {tuple(round(x, 1) for x in m.get('loadavg', ()))} · devices: "
        + ", ".join(
            d.get("name", "?") if isinstance(d, dict) else str(d) for d in report.get("devices", [])
        )
        + f" · {report.get('total_seconds', 0):.0f} s in all",
        "",
        "Times: median [min–max] of repeated runs (ms) on a shared, noisy machine; wall = the whole "
        "`Engine.render` call with the program built, kernel = all tiles. Errors on the 8-bit "
        "output values (clamped, scene encoding); *exact* = vs the float64 reference with the same "
        "sample pattern and depth, *truth* = vs the reference at a high sample count and full depth; "
        ">1/255 = fraction of pixels off by more than 1/255 in any channel; FLIP = mean FLIP (LDR).",
        "",
    ]
    sp = report.get("speed")
    if sp:
        lines += [f"## Speed: peer scene at {sp['width']}x{sp['height']}", ""]
        lines += [
            "| run | kernel ms | wall ms | Mrays/s | rays | compile s (cache) |",
            "|---|---|---|---|---|---|",
        ]
        for k, r in sp["runs"].items():
            lines.append(
                f"| {k} | {_ms(r['kernel'])} | {_ms(r['wall'])} | {_f(r['mrays_per_second'])} "
                f"| {r['rays']} | {_f(r['compile_seconds'])} ({r['compile_cache']}) |"
            )
        lines += ["", "| measure | value |", "|---|---|"]
        lines.append(
            f"| specialised over all-features (kernel) | {_f(sp.get('specialized_speedup'))}x |"
        )
        lines.append(f"| BVH over brute force, many (kernel) | {_f(sp.get('bvh_speedup_many'))}x |")
        lines.append(
            f"| BVH over brute force, bench (kernel) | {_f(sp.get('bvh_speedup_bench'))}x |"
        )
        lines.append(f"| many (400 objects) / bench (7) | {_f(sp.get('many_over_bench'))}x |")
        if "povray_trace" in sp:
            lines.append(f"| POV-Ray trace ms | {_ms(sp['povray_trace'])} |")
            lines.append(f"| POV-Ray trace / Tessera kernel | {_f(sp.get('povray_speedup'))}x |")
            pv = sp.get("povray_vs_tessera") or {}
            lines.append(
                f"| POV-Ray vs Tessera: >1/255, max abs | {_f(pv.get('frac_off'), '.4%')}, "
                f"{_f(pv.get('max_abs'))} |"
            )
        comp = sp.get("compile")
        if comp:
            for k in ("cold", "disk"):
                c = comp[k]
                lines.append(
                    f"| compile, new process, {k} cache | {_f(c['compile_seconds'])} s "
                    f"({c['compile_cache']}); startup {_f(c['startup'])} s |"
                )
            lines.append(
                f"| compile, same process (memory) | {_f(comp['disk']['memory_seconds'])} s |"
            )
        proc = sp.get("process")
        if proc:
            lines.append(f"| `tessera render` whole process ms | {_ms(proc['tessera_wall'])} |")
            if "povray_wall" in proc:
                lines.append(f"| `povray` whole process ms | {_ms(proc['povray_wall'])} |")
        lines += ["", "| speed goal (for 1280x720) | measured | goal | met |", "|---|---|---|---|"]
        judged = True
        for t in sp.get("targets", []):
            judged = judged and t["at_target_size"]
            # a goal is judged only where it was measured, at the size it is set for
            met = (
                "–"
                if t["met"] is None or not t["at_target_size"]
                else ("yes" if t["met"] else "**no**")
            )
            lines.append(
                f"| {t['target']} | {_f(t['value'])} {t['unit']} | "
                f"{'≤' if t['lower_is_better'] else '≥'} {t['goal']} {t['unit']} | {met} |"
            )
        if not judged:
            lines += [
                "",
                f"Measured at {sp['width']}x{sp['height']}: the goals are set for "
                "1280x720, so none is judged here (–).",
            ]
        lines.append("")
    if report["scenes"]:
        lines += [
            "## Summary: base settings per scene",
            "",
            "| scene | size | kernel ms | Mrays/s | exact >1/255 | exact max | truth FLIP "
            "| POV trace ms | Tessera/POV time | POV vs reference >1/255 |",
            "|---|---|---|---|---|---|---|---|---|---|",
        ]
        for name, s in report["scenes"].items():
            b = s["points"][0]
            pv = s.get("povray") or {}
            ok = pv and "error" not in pv
            lines.append(
                f"| {name} | {s['width']}x{s['height']} | {_ms(b['kernel'])} | {_f(b['mrays_per_second'])} "
                f"| {_f(b['exact']['frac_off'], '.3%')} | {_f(b['exact']['max_abs'])} | {_f(b['truth']['flip'], '.4f')} "
                f"| {_ms(pv['trace']) if ok else '–'} | {_f(pv.get('tessera_over_povray')) if ok else '–'} "
                f"| {_f(pv['vs_reference']['frac_off'], '.2%') if ok else '–'} |"
            )
        lines.append("")
    for name, s in report["scenes"].items():
        lines += [
            f"## {name} ({s['width']}x{s['height']}, truth {s['truth_samples']} spp, "
            f"{s['encoding']})",
            "",
        ]
        lines += [
            "| point | wall ms | kernel ms | Mrays/s | compile s | exact RMSE | exact max "
            "| exact >1/255 | exact FLIP | truth RMSE | truth PSNR | truth >1/255 | truth FLIP |",
            "|---|---|---|---|---|---|---|---|---|---|---|---|---|",
        ]
        for r in s["points"]:
            e, t = r["exact"], r["truth"]
            lines.append(
                f"| {r['label']} | {_ms(r['wall'])} | {_ms(r['kernel'])} | {_f(r['mrays_per_second'])} "
                f"| {_f(r['compile_seconds'])} ({r['compile_cache']}) | {_f(e['rmse'])} | {_f(e['max_abs'])} "
                f"| {_f(e['frac_off'], '.3%')} | {_f(e['flip'], '.4f')} | {_f(t['rmse'])} "
                f"| {_f(t['psnr'], '.1f', '∞')} | {_f(t['frac_off'], '.2%')} | {_f(t['flip'], '.4f')} |"
            )
        pv = s.get("povray")
        if pv and "error" not in pv:
            vr, vt = pv["vs_reference"], pv["vs_tessera"]
            lines += [
                "",
                f"POV-Ray: trace {_ms(pv['trace'])} ms, process {_ms(pv['process_wall'])} ms; "
                f"Tessera base kernel / POV trace = {_f(pv['tessera_over_povray'])}; "
                f"POV vs reference (1 spp): >1/255 {_f(vr['frac_off'], '.2%')}, max "
                f"{_f(vr['max_abs'])}, RMSE {_f(vr['rmse'])}; POV vs Tessera: >1/255 "
                f"{_f(vt['frac_off'], '.2%')}, RMSE {_f(vt['rmse'])}"
                + (
                    f"; export approximations: {len(pv['approximations'])}"
                    if pv["approximations"]
                    else "; exact export"
                ),
            ]
        elif pv:
            lines += ["", f"POV-Ray: {pv['error']}"]
        lines.append("")
    lines += ["Notes: " + "; ".join(report.get("notes", [])), ""]
    return "\n".join(lines)
