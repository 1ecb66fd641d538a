"""``rtctl tune``: a seeded search over a controller's parameters on the simulated plant.

A search space file (``config/tuning/*.yaml``) names the base profile, the
parameters to search (keys of the controller section, as ``--set`` spells
them, with their ranges), the scenarios each candidate is scored on (each a
list of ``--set`` overrides: other trajectories, a payload, more friction, a
drive-bus delay, noise), the run length and the budget::

    controller: ../controllers/pid.yaml
    duration: 10.0
    budget: 64
    scenarios:
      paper: []
      delay_noise: [driver.actuation_delay_ticks=1, driver.encoder_noise_counts=2]
    parameters:
      kp.0: {low: 1.0e+3, high: 3.0e+5, log: true}

The score of a candidate is the mean over scenarios and joints of
log10(RMS error / rad), plus a penalty of 10 per scenario that faults or whose
error is not finite, and 1 per percent of ticks in saturation (worst joint).
Lower is better.

The search: the base profile first, then a quarter of the budget drawn
uniformly (in log space where ``log``), then Gaussian steps around the best so
far with a shrinking width.  Candidates are drawn in batches from one
``numpy.random.Generator(seed)`` before any of the batch is evaluated, so the
result is the same whatever the number of worker processes.

Each candidate's score is a line on the ``progress`` stream (stderr), in the
order drawn; on a terminal one more line below them counts the candidates
evaluated, redrawn as each worker's result arrives, with the time left
(:class:`rtctl.runtime.progress.Counter`), and is cleared at the end.

``rtctl tune --engine optuna`` searches the same space with the same score
(:func:`score_summaries`, scenario by scenario: :func:`run_scenario`) through
Optuna, a study in a database that several processes and machines share:
:mod:`rtctl.tools.tune_optuna`.  Both engines write the profile with
:func:`write_profile`.
"""
from __future__ import annotations

import math
import sys
import time
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass
from multiprocessing import get_context
from pathlib import Path

import numpy as np
import yaml

from rtctl.model.errors import ConfigError, RtctlError
from rtctl.model.schema import build, param
from rtctl.runtime.config import Source, load_run, parse_yaml, read_yaml, yaml_number
from rtctl.runtime.progress import Counter

FAULT_PENALTY = 10.0
BATCH = 4   # candidates drawn at a time; fixed, so the search does not depend on the worker count
SATURATION_PENALTY_PER_PERCENT = 1.0


@dataclass(frozen=True)
class Range:
    low: float = param(doc="smallest value tried")
    high: float = param(doc="largest value tried")
    log: bool = param(False, doc="search log10 of the value (for gains spanning decades)")
    integer: bool = param(False, doc="round to an integer")


@dataclass(frozen=True)
class Settings:
    controller: str = param(doc="base profile, relative to the search space file")
    duration: float = param(10.0, doc="length of each scored run", unit="s", gt=0)
    budget: int = param(48, doc="candidates evaluated, the base profile included", ge=1)
    backend: str = param("analytic", doc="plant backend the candidates run on")


@dataclass(frozen=True)
class Space:
    """A loaded search space: settings, parameter ranges, scenarios."""
    profile: str                    # absolute path of the base profile
    duration: float
    budget: int
    backend: str
    ranges: dict[str, Range]        # controller key -> range
    scenarios: dict[str, list[str]]  # name -> --set overrides


def load_space(path: Path) -> Space:
    src = Source()
    tree = read_yaml(path, (), src)
    if not isinstance(tree, dict):
        raise ConfigError(f"{path}:1: a search space must be a mapping")
    for key in ("parameters", "scenarios"):
        if not isinstance(tree.get(key), dict) or not tree[key]:
            raise ConfigError(f"{src.location((key,))}{key}: expected a non-empty mapping")
    settings = build(Settings, {k: v for k, v in tree.items() if k not in ("parameters", "scenarios")},
                     (), src.location)
    ranges = {name: build(Range, spec, ("parameters", name), src.location)
              for name, spec in tree["parameters"].items()}
    for name, r in ranges.items():
        if not r.low < r.high or (r.log and r.low <= 0):
            raise ConfigError(f"{src.location(('parameters', name))}parameters.{name}: need low < high, "
                              f"and 0 < low for a log range (got {r.low}, {r.high})")
    for name, sets in tree["scenarios"].items():
        if not isinstance(sets, list) or not all(isinstance(x, str) for x in sets):
            raise ConfigError(f"{src.location(('scenarios', name))}scenarios.{name}: expected a list of key=value")
    return Space(str((path.parent / settings.controller).resolve()), settings.duration, settings.budget,
                 settings.backend, ranges, dict(tree["scenarios"]))


# ---------------------------------------------------------------- sampling
def _to_unit(r: Range, value: float) -> float:
    lo, hi, v = (math.log10(r.low), math.log10(r.high), math.log10(value)) if r.log else (r.low, r.high, value)
    return min(1.0, max(0.0, (v - lo) / (hi - lo)))


def _from_unit(r: Range, u: float) -> float:
    u = min(1.0, max(0.0, u))
    value = 10 ** (math.log10(r.low) + u * (math.log10(r.high) - math.log10(r.low))) if r.log else \
        r.low + u * (r.high - r.low)
    return rounded(r, value)


def rounded(r: Range, value: float) -> float:
    """The value a candidate is run with and written as: an integer, or 6 significant digits (what
    a profile can show); both engines evaluate exactly what they write."""
    return float(round(value)) if r.integer else float(f"{value:.6g}")


def _draw_batch(rng: np.random.Generator, ranges: dict[str, Range], best: dict | None, spent: int,
                budget: int, size: int) -> list[dict]:
    explore = max(1, budget // 4)
    names = list(ranges)
    out = []
    for i in range(size):
        if best is None or spent + i < explore:
            u = rng.uniform(0.0, 1.0, len(names))
        else:
            progress = (spent + i - explore) / max(1, budget - explore)
            width = 0.25 * (1.0 - progress) + 0.02
            centre = np.array([_to_unit(ranges[n], best[n]) for n in names])
            u = centre + rng.normal(0.0, width, len(names))
        out.append({n: _from_unit(ranges[n], x) for n, x in zip(names, u)})
    return out


# ---------------------------------------------------------------- scoring
def score_summaries(summaries: dict[str, dict]) -> float:
    total = 0.0
    for s in summaries.values():
        rms = [j["rms"] for j in s["joints"]]
        if s["faults"] or not all(math.isfinite(x) for x in rms):
            total += FAULT_PENALTY + 1.0
            continue
        total += float(np.mean([math.log10(max(x, 1e-12)) for x in rms]))
        total += SATURATION_PENALTY_PER_PERCENT * 100 * max(j["sat_fraction"] for j in s["joints"])
    return total / len(summaries)


def overrides_for(profile: str, candidate: dict) -> list[str]:
    """--set overrides that put ``candidate``'s values into the profile."""
    return [f"controller={profile}"] + [f"controller.{k}={yaml_number(v)}" for k, v in candidate.items()]


def run_scenario(run_file: Path, base_sets: list[str], space: Space, candidate: dict, sets: list[str]) -> dict:
    """One scored run of ``candidate`` on one scenario: the run's whole summary (its ``faults`` and
    ``joints`` are what :func:`score_summaries` reads)."""
    from rtctl.runtime import runner
    overrides = [*overrides_for(space.profile, candidate), *base_sets, f"driver.backend={space.backend}", *sets]
    cfg = runner.with_overrides(load_run(run_file, overrides), space.duration)
    return runner.execute(runner.build(cfg))


def evaluate(job: tuple) -> tuple[float, dict]:
    """Score one candidate on every scenario (runs in a worker process)."""
    run_file, base_sets, space, candidate = job
    summaries = {}
    for name, sets in space.scenarios.items():
        s = run_scenario(run_file, base_sets, space, candidate, sets)
        summaries[name] = {"faults": s["faults"], "joints": s["joints"]}
    return score_summaries(summaries), summaries


# ---------------------------------------------------------------- search
def base_candidate(space: Space, run_file: Path, base_sets: list[str]) -> dict:
    """The base profile's own values of the searched keys (clamped into their ranges)."""
    cfg = load_run(run_file, [f"controller={space.profile}", *base_sets])
    out = {}
    for name, r in space.ranges.items():
        value = cfg.controller.params
        for part in name.split("."):
            value = value[int(part)] if part.isdigit() else getattr(value, part)
        out[name] = _from_unit(r, _to_unit(r, float(value)))
    return out


def search(run_file: Path, space_file: Path, base_sets: list[str], seed: int, jobs: int,
           budget: int | None = None, progress=sys.stderr) -> dict:
    space = load_space(space_file)
    budget = budget or space.budget
    rng = np.random.default_rng(seed)
    candidates = [base_candidate(space, run_file, base_sets)]
    tried: list[dict] = []
    best = None
    started = time.monotonic()
    with ProcessPoolExecutor(max_workers=jobs, mp_context=get_context("spawn")) as pool, \
            Counter(budget, "candidates", progress) as counter:
        while len(tried) < budget:
            if not candidates:
                size = min(BATCH, budget - len(tried))
                candidates = _draw_batch(rng, space.ranges, best and best["values"], len(tried), budget, size)
            batch, candidates = candidates, []
            futures = [pool.submit(evaluate, (run_file, base_sets, space, c)) for c in batch]
            arrived, reported = set(), 0
            for future in as_completed(futures):  # the count as results arrive, in any order ...
                arrived.add(future)
                counter.step()
                while reported < len(futures) and futures[reported] in arrived:   # ... the lines in order
                    score, summaries = futures[reported].result()
                    entry = {"values": batch[reported], "score": score, "scenarios": summaries}
                    reported += 1
                    tried.append(entry)
                    if best is None or score < best["score"]:
                        best = entry
                    _report(counter, len(tried), budget, entry, best, time.monotonic() - started)
    return {"engine": "builtin", "space": str(space_file), "profile": space.profile, "seed": seed, "budget": budget,
            "scenarios": space.scenarios, "best": best, "tried": tried}


def _report(counter: Counter, i: int, budget: int, entry: dict, best: dict, elapsed: float) -> None:
    values = " ".join(f"{k}={v:.4g}" for k, v in entry["values"].items())
    mark = "*" if entry is best else " "
    counter.write(f"[{i:>3}/{budget}] {elapsed:6.1f}s score {entry['score']:8.3f}{mark} best {best['score']:8.3f}  "
                  f"{values}\n")


def write_profile(result: dict, out_path: Path, command: str) -> None:
    """The base profile with the best values put in, and a header saying how it was made (the
    command; ``result["made"]``, lines from the engine, or the built-in search's seed and budget;
    the best candidate's figures).

    The base file's text is kept, its comments and layout included: only the tuned keys' scalars are
    rewritten (:func:`_spliced`), and a header an earlier ``rtctl tune`` put on it is replaced.  Where
    that cannot be done (a tuned key the file leaves to its default, or spells through an alias), the
    profile is written from its values, without the comments, and the header says so.
    """
    base = Path(result["profile"])
    best = result["best"]
    tree = read_yaml(base, (), Source())
    for key, value in best["values"].items():
        node, parts = tree, key.split(".")
        for part in parts[:-1]:
            node = node[int(part)] if part.isdigit() else node[part]
        last = parts[-1]
        if last.isdigit():
            node[int(last)] = value
        else:
            node[last] = value
    made = result.get("made") or [f"From {base.name}, seed {result['seed']}, {result['budget']} candidates, "
                                  f"score {best['score']:.3f}"]
    figures = "; ".join(
        f"{name}: " + " / ".join(f"{j['rms']:.3g}" for j in s["joints"]) + (" FAULT" if s["faults"] else "")
        for name, s in best["scenarios"].items())
    body = _spliced(_without_tuned_header(base.read_text()), best["values"])
    if body is None or parse_yaml(body, str(base), (), Source()) != tree:
        made = [*made, f"(written from its values: the comments of {base.name} could not be kept)"]
        body = yaml.safe_dump(tree, sort_keys=False, default_flow_style=None)
    header = f"# Tuned by: {command}\n" + "".join(f"# {line}\n" for line in made) + \
        f"# RMS error per joint [rad] by scenario: {figures}\n"
    try:
        out_path.write_text(header + body)
    except OSError as exc:
        raise RtctlError(f"{out_path}: cannot write the tuned profile: {exc}") from None


def _without_tuned_header(text: str) -> str:
    """``text`` without the header :func:`write_profile` wrote on it, if it has one (a tuned profile
    tuned again gets the new header only)."""
    lines = text.splitlines(keepends=True)
    if lines and lines[0].startswith("# Tuned by: "):
        for i, line in enumerate(lines):
            if not line.startswith("#"):
                break
            if line.startswith("# RMS error per joint"):
                return "".join(lines[i + 1:])
    return text


def _spliced(text: str, values: dict) -> str | None:
    """``text`` (a profile's YAML) with the scalar at each dotted key of ``values`` rewritten to its
    value, everything else as it was; None where a key does not lead to a scalar in the text.  The
    caller checks the result reads back as intended (an aliased scalar would change in two places)."""
    try:
        root = yaml.compose(text, Loader=yaml.SafeLoader)   # the pure-Python loader: marks count characters
    except yaml.YAMLError:
        return None
    edits = []
    for key, value in values.items():
        node = root
        for part in key.split("."):
            node = _child(node, part)
        if not isinstance(node, yaml.ScalarNode):
            return None
        edits.append((node.start_mark.index, node.end_mark.index, yaml_number(value)))
    for start, end, new in sorted(edits, reverse=True):
        text = text[:start] + new + text[end:]
    return text


def _child(node, part: str):
    """The node under ``node`` at one part of a dotted key (a mapping's key, a list's index), or None."""
    if isinstance(node, yaml.MappingNode):
        return next((v for k, v in node.value if isinstance(k, yaml.ScalarNode) and k.value == part), None)
    if isinstance(node, yaml.SequenceNode) and part.isdigit() and int(part) < len(node.value):
        return node.value[int(part)]
    return None
