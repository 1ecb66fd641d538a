"""``rtctl compare``: every controller on the same plant, trajectory and loop, in one table.

For each registered controller type the profile is
``controllers/<type>_<robot>.yaml`` next to the run file if it exists, else
``controllers/<type>.yaml``; ``--controller FILE`` (repeatable) names
profiles explicitly instead.
"""
from __future__ import annotations

from pathlib import Path

from rtctl import runner
from rtctl.config import load_run
from rtctl.controllers import CONTROLLERS, controller_class
from rtctl.errors import ConfigError


def default_profiles(run_file: Path, robot_name: str) -> list[Path]:
    folder = Path(run_file).parent / "controllers"
    out = []
    for kind in CONTROLLERS:
        for candidate in (folder / f"{kind}_{robot_name}.yaml", folder / f"{kind}.yaml"):
            if candidate.is_file():
                out.append(candidate)
                break
    return out


def compare(run_file: Path, overrides: list[str], profiles: list[Path] | None = None,
            duration: float | None = None) -> list[dict]:
    """One summary per profile, with ``profile``, ``decentralized`` and ``model_based`` added;
    a profile that does not fit the robot gives an entry with ``error`` instead."""
    base = load_run(run_file, overrides)
    profiles = profiles or default_profiles(run_file, base.robot.name)
    rows = []
    for profile in profiles:
        try:
            cfg = runner.with_overrides(load_run(run_file, [*overrides, f"controller={profile}"]), duration)
            parts = runner.build(cfg)
        except ConfigError as exc:
            rows.append({"profile": str(profile), "error": str(exc)})
            continue
        summary = runner.execute(parts)
        cls = controller_class(cfg.controller.name)
        summary.update(profile=str(profile), decentralized=cls.decentralized, model_based=cls.model_based)
        rows.append(summary)
    return rows


def format_comparison(rows: list[dict]) -> str:
    ok = [r for r in rows if "error" not in r]
    if not ok:
        return "no controller could run:\n" + "\n".join(f"  {r['profile']}: {r['error']}" for r in rows)
    first = ok[0]
    n = len(first["joints"])
    lines = [f"{first['robot']} ({first['driver']} backend), {first['trajectory']} trajectory, "
             f"{first['ticks'] * first['period_s']:g} s at {first['period_s'] * 1e3:g} ms", ""]
    head = f"{'profile':<22} {'kind':<26}" + "".join(f" {'RMS j' + str(i + 1):>10}" for i in range(n))
    head += "".join(f" {'max|e| j' + str(i + 1):>10}" for i in range(n))
    head += "".join(f" {'max|tau| j' + str(i + 1):>11}" for i in range(n)) + f" {'sat %':>6} {'faults':>6}"
    lines += [head, "-" * len(head)]
    for r in rows:
        name = Path(r["profile"]).stem
        if "error" in r:
            lines.append(f"{name:<22} skipped: {r['error']}")
            continue
        kind = ("decentralized" if r["decentralized"] else "centralized") + (
            ", model-based" if r["model_based"] else ", model-free")
        line = f"{name:<22} {kind:<26}"
        line += "".join(f" {j['rms']:>10.3e}" for j in r["joints"])
        line += "".join(f" {j['max_abs_err']:>10.3e}" for j in r["joints"])
        line += "".join(f" {j['max_abs_tau']:>11.2f}" for j in r["joints"])
        sat = max(j["sat_fraction"] for j in r["joints"]) * 100
        line += f" {sat:>6.2f} {len(r['faults']):>6}"
        lines.append(line)
    return "\n".join(lines)
