"""``rtctl compare``: every controller on the same plant, trajectory and loop, in one table.

For each registered controller type the profile is
``controllers/<type>_<robot>.yaml`` next to the run file if it exists, else
``controllers/<type>.yaml``; ``--controller FILE`` (repeatable) names
profiles explicitly instead.

On a terminal, stderr shows one line of progress over all the runs (profiles
times cases), with the time left, cleared before the table prints
(:class:`rtctl.runtime.progress.Counter`); into a pipe or a file, nothing.
"""
from __future__ import annotations

from pathlib import Path

from rtctl.control import CONTROLLERS, controller_class
from rtctl.model.errors import ConfigError
from rtctl.runtime import runner
from rtctl.runtime.config import Source, load_run, read_yaml
from rtctl.runtime.progress import Counter


def default_profiles(run_file: Path, robot_name: str) -> list[Path]:
    folder = Path(run_file).parent / "controllers"
    out = []
    for kind in CONTROLLERS:
        for candidate in (folder / f"{kind}_{robot_name}.yaml", folder / f"{kind}.yaml"):
            if candidate.is_file():
                out.append(candidate)
                break
    return out


def _profiles(run_file: Path, overrides: list[str], profiles: list[Path] | None) -> list[Path]:
    """``profiles``, or the default ones for the robot ``overrides`` make of the run file (loaded
    either way: overrides that do not load are the command's error, not each profile's)."""
    base = load_run(run_file, overrides)
    return profiles or default_profiles(run_file, base.robot.name)


def compare(run_file: Path, overrides: list[str], profiles: list[Path] | None = None,
            duration: float | None = None, progress=None) -> list[dict]:
    """One summary per profile, with ``profile``, ``decentralized`` and ``model_based`` added;
    a profile that does not fit the robot gives an entry with ``error`` instead.

    ``progress``: the stream of the progress line (default stderr; drawn only on a terminal)."""
    profiles = _profiles(run_file, overrides, profiles)
    with Counter(len(profiles), "runs", progress) as counter:
        return _compare(run_file, overrides, profiles, duration, counter)


def _compare(run_file: Path, overrides: list[str], profiles: list[Path], duration: float | None,
             counter: Counter) -> list[dict]:
    rows = []
    for profile in profiles:
        try:
            # the profile first, so that overrides of controller keys apply to it
            cfg = runner.with_overrides(load_run(run_file, [f"controller={profile}", *overrides]), duration)
            parts = runner.build(cfg)
        except ConfigError as exc:
            rows.append({"profile": str(profile), "error": str(exc)})
            counter.step()
            continue
        summary = runner.execute(parts)
        cls = controller_class(cfg.controller.name)
        summary.update(profile=str(profile), decentralized=cls.decentralized, model_based=cls.model_based)
        rows.append(summary)
        counter.step()
    return rows


def load_cases(path: Path) -> dict[str, list[str]]:
    """A cases file: name -> list of --set overrides; section files relative to the cases file."""
    tree = read_yaml(Path(path), (), Source())   # bounded like a run file: size, depth, aliases, tags
    if not isinstance(tree, dict):
        raise ConfigError(f"{path}: a cases file must be a mapping of case name to a list of key=value")
    cases = {}
    for name, sets in tree.items():
        if not isinstance(sets, list) or not all(isinstance(x, str) for x in sets):
            raise ConfigError(f"{path}: case {name!r}: expected a list of key=value")
        cases[str(name)] = [_resolve_section_file(x, Path(path).parent) for x in sets]
    return cases


def _resolve_section_file(override: str, folder: Path) -> str:
    key, _, value = override.partition("=")
    if "." not in key and value.endswith((".yaml", ".yml")) and not Path(value).is_absolute():
        return f"{key}={(folder / value).resolve()}"
    return override


def compare_cases(run_file: Path, overrides: list[str], cases: dict[str, list[str]],
                  profiles: list[Path] | None = None, duration: float | None = None,
                  progress=None) -> dict[str, list[dict]]:
    """:func:`compare` once per case, the case's overrides added to ``overrides``; one progress
    line over every case's runs (each case's profiles are found first, to count them)."""
    plan = {name: ([*overrides, *sets], _profiles(run_file, [*overrides, *sets], profiles))
            for name, sets in cases.items()}
    with Counter(sum(len(p) for _, p in plan.values()), "runs", progress) as counter:
        return {name: _compare(run_file, sets, found, duration, counter) for name, (sets, found) in plan.items()}


def format_cases(results: dict[str, list[dict]]) -> str:
    """One line per case: each profile's RMS per joint (or why it did not run), and faults."""
    profiles = [Path(r["profile"]).stem for r in next(iter(results.values()))]
    lines = [f"{'case':<16}" + "".join(f" {p:>26}" for p in profiles), "-" * (16 + 27 * len(profiles))]
    for case, rows in results.items():
        cells = []
        for r in rows:
            if "error" in r:
                cells.append(f"{'n/a':>26}")
                continue
            rms = " / ".join(f"{j['rms']:.2e}" for j in r["joints"])
            sat = max(j["sat_fraction"] for j in r["joints"])
            flag = "F" if r["faults"] else ("S" if sat >= 0.01 else " ")
            cells.append(f" {rms:>24}{flag}")
        lines.append(f"{case:<16}" + "".join(cells))
    lines.append("RMS error per joint [rad] (eq. 27); F: the run faulted; S: saturated on 1 % of ticks or more; "
                 "n/a: the profile does not apply")
    return "\n".join(lines)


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
