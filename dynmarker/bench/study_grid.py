"""A study's grid: the ``--grid key=v1,v2`` options, checked, and one task per (condition, seed).

A key is one of

* an option of ``dynmarker-station sim`` that says *what* is flown (``scenario``,
  ``strategy``, ``timing``, ``id_banks``, ``no_attitude``, ``screen``, ``camera``,
  ``start_height_m``, ``hover_height_m``, ``start_offset_m``, ``max_time_s``, ...: the
  flag's name with ``_`` for ``-``), parsed and checked as ``sim`` parses it;
* ``attitude`` (``telemetry`` or ``none``; the pipeline's name for ``no_attitude``);
* any other field of :class:`dynmarker.sim.scenarios.Scenario`, nested ones dotted
  (``video_latency_s``, ``wind.gust_std_mps``, ``image.jpeg_quality``).

One task is the fast-mode landing that ``dynmarker-station sim --mode fast --seed S``
with the condition's flags flies: the scenario's Monte Carlo instance for the seed,
then the condition's values set on it exactly, as ``sim`` sets its flags (so
``start_height_m=6`` starts every seed at 6.0 m, and the hover height follows the
start height unless the grid gives one). The scenario is built by ``sim``'s own
builder (:func:`dynmarker.station.sim_cli.scenario_from_args`); the task carries only
the scenario fields that differ from the seed's instance, so the worker rebuilds
exactly that scenario with :func:`dynmarker.bench.landing.one_landing`.
"""

from __future__ import annotations

import argparse
import dataclasses
import hashlib
import itertools
import json
import math
import types
import typing
from functools import cache

#: ``sim`` options that say how sim runs or reports, not what it flies.
SIM_NOT_CONDITIONS = frozenset(
    {
        "help",
        "mode",
        "seed",
        "display",
        "vehicle_link",
        "autopilot",
        "host",
        "port",
        "token",
        "no_qr",
        "out",
        "video",
        "no_plot",
        "json",
        "quiet",
    }
)
#: ``sim`` options that configure the station's pipeline, not the scenario.
PIPELINE_KEYS = ("strategy", "timing", "id_banks", "no_attitude", "attitude")
ATTITUDE_MODES = ("telemetry", "none")
#: Scenario fields that are not conditions: the name comes with ``scenario``, the
#: seed is the study's.
SCENARIO_NOT_CONDITIONS = frozenset({"name", "seed"})
_TRUE = ("true", "yes", "on", "1")
_FALSE = ("false", "no", "off", "0")


class GridError(ValueError):
    """A grid the study cannot run; the message says what is wrong and what is valid."""


@dataclasses.dataclass(frozen=True)
class KeySpec:
    """How one grid key's values are parsed and where they go."""

    name: str
    kind: str  # "sim": a sim option; "pipeline": attitude; "field": a scenario field
    parse: typing.Callable[[str], object]
    help: str


@cache
def sim_parser() -> argparse.ArgumentParser:
    from dynmarker.station import sim_cli

    p = argparse.ArgumentParser(prog="dynmarker-station sim", add_help=False)
    sim_cli.add_arguments(p)
    return p


def _parse_bool(text: str) -> bool:
    t = text.strip().lower()
    if t in _TRUE:
        return True
    if t in _FALSE:
        return False
    raise ValueError(f"expected true or false, got {text!r}")


def _parse_float(text: str) -> float:
    v = float(text)
    if not math.isfinite(v):
        raise ValueError(f"expected a finite number, got {text!r}")
    return v


def _parse_int(text: str) -> int:
    return int(text)


def _parse_str(text: str) -> str:
    if not text:
        raise ValueError("expected a non-empty value")
    return text


def _choice(parse, choices):
    def parse_choice(text: str):
        v = parse(text)
        if v not in choices:
            raise ValueError(f"expected one of {', '.join(map(str, choices))}, got {text!r}")
        return v

    return parse_choice


def _optional(parse):
    def parse_optional(text: str):
        return None if text.strip().lower() in ("none", "null") else parse(text)

    return parse_optional


def _sim_keys() -> dict[str, KeySpec]:
    from dynmarker.sim.scenarios import Scenario

    fields = {f.name for f in dataclasses.fields(Scenario)}
    keys: dict[str, KeySpec] = {}
    for action in sim_parser()._actions:
        dest = action.dest
        if dest in SIM_NOT_CONDITIONS or dest in keys:
            continue
        if dest not in fields and dest not in PIPELINE_KEYS and dest != "scenario":
            # A sim option the study does not know how to hand to a landing:
            # better refused (see keys()) than silently ignored.
            continue
        flag = action.option_strings[0] if action.option_strings else dest
        if isinstance(action, argparse._StoreConstAction) and isinstance(action.const, bool):
            parse = _parse_bool
            hint = "true|false"
        else:
            base = {float: _parse_float, int: _parse_int}.get(action.type, _parse_str)
            parse = _choice(base, tuple(action.choices)) if action.choices else base
            hint = "|".join(map(str, action.choices)) if action.choices else _type_name(base)
        keys[dest] = KeySpec(dest, "sim", parse, f"sim {flag} ({hint})")
    keys["attitude"] = KeySpec(
        "attitude",
        "pipeline",
        _choice(_parse_str, ATTITUDE_MODES),
        "pipeline attitude (telemetry|none; the same as no_attitude=false|true)",
    )
    return keys


def _sim_dests() -> set[str]:
    return {a.dest for a in sim_parser()._actions}


def _type_name(parse) -> str:
    return {_parse_float: "number", _parse_int: "integer"}.get(parse, "text")


def _scalar_parser(tp) -> typing.Callable[[str], object] | None:
    """A parser for a scalar field type (``float``, ``int | None``, ...), None otherwise."""
    args = typing.get_args(tp)
    if typing.get_origin(tp) in (typing.Union, types.UnionType) and type(None) in args:
        rest = [a for a in args if a is not type(None)]
        inner = _scalar_parser(rest[0]) if len(rest) == 1 else None
        return None if inner is None else _optional(inner)
    return {float: _parse_float, int: _parse_int, bool: _parse_bool, str: _parse_str}.get(tp)


def _field_keys(cls, prefix: str = "") -> dict[str, KeySpec]:
    keys: dict[str, KeySpec] = {}
    hints = typing.get_type_hints(cls)
    for f in dataclasses.fields(cls):
        if not prefix and f.name in SCENARIO_NOT_CONDITIONS:
            continue
        tp = hints[f.name]
        name = prefix + f.name
        if dataclasses.is_dataclass(tp):
            keys.update(_field_keys(tp, name + "."))
            continue
        parse = _scalar_parser(tp)
        if parse is not None:
            keys[name] = KeySpec(name, "field", parse, f"scenario field ({_hint(tp)})")
    return keys


def _hint(tp) -> str:
    return getattr(tp, "__name__", None) or str(tp)


@cache
def keys() -> dict[str, KeySpec]:
    """Every key a grid may have: sim's options first, then the other scenario fields."""
    from dynmarker.sim.scenarios import Scenario

    out = _sim_keys()
    for name, spec in _field_keys(Scenario).items():
        out.setdefault(name, spec)
    return out


def valid_keys_text() -> str:
    ks = keys()
    sim = sorted(k for k, s in ks.items() if s.kind != "field")
    fields = sorted(k for k, s in ks.items() if s.kind == "field")
    return f"sim options: {', '.join(sim)}; scenario fields: {', '.join(fields)}"


def parse_grid(items: list[str]) -> dict[str, list]:
    """``["start_height_m=2.5,6", "strategy=dynamic"]`` -> ``{key: [typed values]}``, in order.

    Raises :class:`GridError` naming the bad item and the valid keys or values."""
    grid: dict[str, list] = {}
    known = keys()
    for item in items:
        key, sep, text = item.partition("=")
        key = key.strip().replace("-", "_")
        if not sep or not key:
            raise GridError(f"--grid {item!r}: expected KEY=V1,V2,...")
        if key not in known:
            why = (
                "an option of how sim runs, not of what it flies"
                if key in _sim_dests()
                else "unknown key"
            )
            raise GridError(f"--grid {item!r}: {why} ({key!r}); valid keys: {valid_keys_text()}")
        if key in grid:
            raise GridError(f"--grid {key} is given twice; give all its values in one --grid")
        spec = known[key]
        values = []
        for part in text.split(","):
            part = part.strip()
            try:
                v = spec.parse(part)
            except ValueError as exc:
                msg = f"--grid {key}: bad value {part!r} for {spec.help}: {exc}"
                raise GridError(msg) from None
            if v in values:
                raise GridError(f"--grid {key}: value {part!r} is given twice")
            values.append(v)
        grid[key] = values
    if "attitude" in grid and "no_attitude" in grid:
        raise GridError("--grid attitude and --grid no_attitude say the same thing: give one")
    return grid


def conditions(grid: dict[str, list]) -> list[dict]:
    """Every combination of the grid's values, the first key varying slowest."""
    names = list(grid)
    return [dict(zip(names, combo, strict=True)) for combo in itertools.product(*grid.values())]


def condition_key(condition: dict) -> str:
    """The condition as canonical JSON (sorted keys): with the seed, a task's identity."""
    return json.dumps(condition, sort_keys=True, separators=(",", ":"))


def task_id(condition: dict, seed: int) -> str:
    """A short stable name for (condition, seed), e.g. for a Dask key."""
    h = hashlib.sha1(f"{condition_key(condition)}|{seed}".encode()).hexdigest()[:16]
    return f"landing-{h}-s{seed}"


def build_scenario(condition: dict, seed: int):
    """The scenario instance a condition flies for ``seed`` (sim's builder, then the fields)."""
    from dynmarker.sim.scenarios import SCENARIOS
    from dynmarker.station.sim_cli import scenario_from_args

    known = keys()
    ns = sim_parser().parse_args([])
    ns.seed = seed
    fields: dict[str, object] = {}
    for k, v in condition.items():
        spec = known[k]
        if spec.kind == "sim":
            setattr(ns, k, v)
        elif spec.kind == "field":
            fields[k] = v
    if ns.scenario not in SCENARIOS:
        raise GridError(f"unknown scenario {ns.scenario!r}; known: {', '.join(SCENARIOS)}")
    sc = scenario_from_args(ns)
    for k, v in fields.items():
        sc = _set_field(sc, k.split("."), v)
    return sc


def _set_field(obj, path: list[str], value):
    head, *rest = path
    new = value if not rest else _set_field(getattr(obj, head), rest, value)
    return dataclasses.replace(obj, **{head: new})


def pipeline_of(condition: dict) -> dict:
    """strategy, timing, id_banks, attitude of a condition (sim's defaults where absent)."""
    defaults = sim_parser().parse_args([])
    attitude = condition.get("attitude")
    if attitude is None:
        attitude = "none" if condition.get("no_attitude", defaults.no_attitude) else "telemetry"
    return {
        "strategy": condition.get("strategy", defaults.strategy),
        "timing": condition.get("timing", defaults.timing),
        "id_banks": condition.get("id_banks", defaults.id_banks),
        "attitude": attitude,
    }


def make_task(condition: dict, seed: int) -> dict:
    """The picklable arguments of one landing (see :func:`dynmarker.bench.study_task.run_task`).

    ``overrides``: the scenario fields in which the condition's instance differs from
    the seed's plain Monte Carlo instance (the worker applies them after sampling)."""
    from dynmarker.sim.scenarios import scenario

    target = build_scenario(condition, seed)
    name = condition.get("scenario", sim_parser().parse_args([]).scenario)
    sampled = scenario(name).sample(seed)
    overrides = {
        f.name: getattr(target, f.name)
        for f in dataclasses.fields(target)
        if getattr(target, f.name) != getattr(sampled, f.name)
    }
    return {"scenario": name, "seed": seed, "overrides": overrides, **pipeline_of(condition)}


def check_conditions(conds: list[dict], seed: int) -> None:
    """Build each condition's scenario once, so a bad value fails before any landing."""
    from dynmarker.geometry.camera import preset
    from dynmarker.markers.screen_presets import screen_preset

    for c in conds:
        try:
            sc = build_scenario(c, seed)
            preset(sc.camera)
            screen_preset(sc.screen)
        except (ValueError, TypeError, KeyError) as exc:
            raise GridError(f"condition {condition_key(c)}: {exc}") from None
