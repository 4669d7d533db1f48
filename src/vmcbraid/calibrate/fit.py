"""``vmcbraid twin fit RUN --scenario SCENARIO``: the room fitted to a recording, and the report.

The steps (docs/calibrate.md, "Fitting the room"):

1. the recording becomes a story in the scenario's room (:mod:`vmcbraid.calibrate.story`),
   whose epochs are the stretches with the world standing still
   (:func:`vmcbraid.calibrate.replay.story_epochs`);
2. what needs no room comes from moments of the recording itself
   (:mod:`vmcbraid.calibrate.noise`): the sensors' and accelerometers' noise, the links'
   noise, quantisation and latency, the modules' waits;
3. the room's light and each photoresistor's gain and offset are fitted to the raw readings
   by least squares (:mod:`vmcbraid.calibrate.light`), each parameter reported as identifiable
   or not, and left as the scenario had it when not (or when the data show no difference);
4. the scenario is written again with the fitted values (:func:`fitted_text`: the original's
   layout and comments, each fitted key with a comment saying from what), and the story is
   re-enacted in the scenario's room and in the fitted one (and once more in the fitted one
   with another seed: the noise floor), each compared with the recording by the reality gap
   (:mod:`vmcbraid.calibrate.gap`): λ, S, R and V per leaf before and after.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ..model import ConfigError
from ..twin.scenario import Scenario, parse_scenario
from .gap import (
    SMOOTH_SECONDS,
    RealityGap,
    reality_gap,
    rms_per_leaf,
    running_mean,
    view_of_recording,
    view_of_reenactment,
)
from .light import KINDS, LightFit, Param, _direction, fit_light
from .noise import Estimate, link_estimate, sensor_estimate, wait_estimate
from .recording import Recording
from .replay import Reenactment, reenact, story_epochs
from .story import Story, build_story

GROUPS: dict[str, tuple[str, ...]] = {
    "lamps": ("position", "aim", "beam_width", "intensity"),
    "position": ("position",),
    "aim": ("aim",),
    "beam_width": ("beam_width",),
    "intensity": ("intensity",),
    "ambient": ("ambient",),
    "gains": ("gain",),
    "offsets": ("offset",),
    "sensor_noise": ("light_noise", "accel_noise"),
    "links": ("link_noise", "quantisation", "latency"),
    "waits": ("waits",),
}
"""What ``--params`` takes (comma-separated) and the kinds of parameter each names."""
ALL = tuple(k for g in GROUPS.values() for k in g)
REPORT_FORMAT = "vmcbraid.fit-report"


def parse_params(text: str | None) -> tuple[str, ...]:
    """The kinds of parameter ``--params`` names (None: all of them).

    Raises:
        ConfigError: an unknown name (the known ones listed).
    """
    if text is None:
        return tuple(dict.fromkeys(ALL))
    out: list[str] = []
    for name in (x.strip() for x in text.split(",")):
        if name not in GROUPS:
            raise ConfigError(f"unknown parameter group {name!r}; expected some of {', '.join(GROUPS)}", key="--params")
        out += GROUPS[name]
    return tuple(dict.fromkeys(out))


@dataclass(slots=True)
class Reported:
    """One parameter as the report and the fitted file show it (scenario units).

    Attributes:
        key: the scenario key.
        before: the scenario's value; after: the value written (the same when not applied).
        uncertainty: one standard error (None: not estimated).
        identifiable: the recording tells it; applied: the fitted file has the estimate.
        how: what it was fitted from, or why not.
    """

    key: str
    before: Any
    after: Any
    uncertainty: float | None
    identifiable: bool
    applied: bool
    how: str


@dataclass(slots=True)
class FitResult:
    """What ``twin fit`` found (see the module docstring)."""

    recording: Recording
    scenario: Scenario
    story: Story
    light: LightFit | None
    estimates: list[Estimate]
    reported: list[Reported]
    text: str
    fitted: Scenario
    runs: dict[str, Reenactment] = field(default_factory=dict)
    gaps: dict[str, RealityGap] = field(default_factory=dict)
    residuals: dict[str, dict[str, dict[str, float]]] = field(default_factory=dict)
    seeds: tuple[int, int] = (0, 0)


def _round(x: float, digits: int = 4) -> float:
    if x == 0.0 or not math.isfinite(x):
        return x
    return round(x, max(0, digits - 1 - math.floor(math.log10(abs(x)))))


def fit_run(
    rec: Recording,
    scenario: Scenario,
    kinds: Sequence[str] = ALL,
    seeds: tuple[int, int] | None = None,
    reenact_runs: bool = True,
    map_runs: Callable[[list[tuple[Scenario, int]]], list[Reenactment]] | None = None,
    progress: Callable[[str], None] | None = None,
) -> FitResult:
    """Fit ``scenario``'s room to ``rec`` (see the module docstring).

    Args:
        rec: the recording.
        scenario: the room to start from (its values are the nominal ones).
        kinds: the kinds of parameter to fit (:func:`parse_params`).
        seeds: the re-enactments' seeds (default: the scenario's seed + 1 and + 2).
        reenact_runs: re-enact before and after (the report's residuals and gaps).
        map_runs: runs ``[(scenario, seed), ...]`` and returns their re-enactments in order
            (default: one after the other in this process).
        progress: called with a line of text at each step.

    Raises:
        ConfigError: the recording and the scenario do not belong together (a module the
            scenario starts with is not in the run, another genome), named with file and line.
    """
    say = progress or (lambda s: None)
    for i, d in enumerate(scenario.modules):
        if d.id not in rec.modules:
            raise scenario.error(
                f"the scenario starts with module {d.id!r}, but the run has no log of it (the run has "
                f"{', '.join(rec.modules)}): an unknown id",
                f"module[{i}].id",
            )
    story = build_story(rec, scenario)
    epochs = story_epochs(story.scenario())
    say(f"story: {len(story.modules)} modules, {len(epochs)} stretches of a still world")
    estimates: list[Estimate] = []
    reported: list[Reported] = []
    from .light import sensor_data

    data = sensor_data(rec, epochs, 0.05, 0.9)
    light_noise, accel_noise = sensor_estimate(data.groups, data.accel_groups)
    link_noise, quant, latency = link_estimate(rec, scenario.link.latency)
    wmin, wmax = wait_estimate(rec)
    estimates += [light_noise, accel_noise, link_noise, quant, latency, wmin, wmax]
    wanted = {
        "sensors.light_noise": "light_noise",
        "sensors.accel_noise": "accel_noise",
        "link.noise": "link_noise",
        "link.quantisation": "quantisation",
        "link.latency": "latency",
        "constants.wait_min": "waits",
        "constants.wait_max": "waits",
    }
    nominal = {
        "sensors.light_noise": scenario.sensors.light_noise,
        "sensors.accel_noise": scenario.sensors.accel_noise,
        "link.noise": scenario.link.noise,
        "link.quantisation": scenario.link.quantisation,
        "link.latency": scenario.link.latency,
        "constants.wait_min": scenario.constants.wait_min,
        "constants.wait_max": scenario.constants.wait_max,
    }
    digits = {"link.latency": 2, "constants.wait_min": 3, "constants.wait_max": 3}
    for est in estimates:
        asked = wanted[est.name] in kinds
        ok = asked and est.identifiable and est.value is not None
        value = nominal[est.name]
        if ok:
            assert est.value is not None
            value = round(est.value, digits[est.name]) if est.name in digits else _round(est.value, 3)
        how = est.note if asked else "not asked for (--params)"
        reported.append(Reported(est.name, nominal[est.name], value, est.uncertainty, est.identifiable, ok, how))
    noise = light_noise.value if light_noise.identifiable and light_noise.value else scenario.sensors.light_noise
    light_kinds = [k for k in KINDS if k in kinds]
    light = None
    if light_kinds:
        say(f"light: least squares over {int((data.count > 0).sum())} photoresistor means")
        light = fit_light(rec, epochs, scenario.environment, scenario.self_shading, noise, light_kinds)
        reported += _light_reported(light, scenario)
    text = fitted_text(scenario, reported, light, rec)
    base = Path(scenario.source).parent if scenario.source not in ("scenario", "") else None
    fitted = parse_scenario(text, f"fitted {scenario.source}", base_dir=base)
    result = FitResult(rec, scenario, story, light, estimates, reported, text, fitted)
    if reenact_runs:
        s1, s2 = seeds if seeds is not None else (scenario.seed + 1, scenario.seed + 2)
        result.seeds = (s1, s2)
        before = story.scenario()
        after = build_story(rec, fitted).scenario()
        say(f"re-enacting the story in the scenario's room and in the fitted one (seeds {s1}, {s2})")
        jobs = [(before, s1), (after, s1), (after, s2)]
        runs = map_runs(jobs) if map_runs is not None else [reenact(sc, seed) for sc, seed in jobs]
        result.runs = dict(zip(("before", "after", "floor"), runs))
        rv = view_of_recording(rec, "recording")
        views = {k: view_of_reenactment(r, k) for k, r in result.runs.items()}
        result.gaps = {"before": reality_gap(rv, views["before"]), "after": reality_gap(rv, views["after"])}
        result.gaps["floor"] = reality_gap(views["after"], views["floor"])
        result.residuals = {
            "before": rms_per_leaf(rv, views["before"]),
            "after": rms_per_leaf(rv, views["after"]),
            "floor": rms_per_leaf(views["after"], views["floor"]),
        }
    return result


def reenact_job(job: tuple[Scenario, int]) -> Reenactment:
    """One re-enactment (for an executor: a module-level function of one picklable task)."""
    return reenact(job[0], job[1])


# --- the parameters as the report shows them ---------------------------------------------------


def _light_reported(light: LightFit, sc: Scenario) -> list[Reported]:
    out: list[Reported] = []
    params = light.params
    by_lamp: dict[str, list[Param]] = {}
    for p in params:
        if p.kind in ("position", "aim", "beam_width", "intensity"):
            by_lamp.setdefault(str(p.target), []).append(p)
        elif p.kind == "ambient":
            out.append(_one(p, "environment.ambient", sc.environment.ambient, 4))
    for lid, ps in by_lamp.items():
        lamp = sc.environment.lamps[lid]
        key = f"environment.lamp[{lid}]"
        pos = [p for p in ps if p.kind == "position"]
        out.append(
            Reported(
                f"{key}.position",
                list(lamp.position),
                [round(p.shown(), 3) if p.significant else lamp.position[p.index] for p in pos],
                max((p.uncertainty or 0.0) for p in pos) if all(p.identifiable for p in pos) else None,
                all(bool(p.identifiable) for p in pos),
                any(bool(p.significant) for p in pos),
                "; ".join(f"{'xyz'[p.index]}: {p.note}" for p in pos),
            )
        )
        aim = [p for p in ps if p.kind == "aim"]
        new_dir: tuple[float, ...] = lamp.direction
        if any(p.significant for p in aim):
            length = float(np.linalg.norm(lamp.direction))
            new_dir = tuple(round(x, 4) for x in _direction(aim[0].value, aim[1].value, length))
        out.append(
            Reported(
                f"{key}.direction",
                list(lamp.direction),
                list(new_dir),
                max((p.uncertainty or 0.0) for p in aim) if all(p.identifiable for p in aim) else None,
                all(bool(p.identifiable) for p in aim),
                any(bool(p.significant) for p in aim),
                "; ".join(f"{['azimuth', 'elevation'][p.index]}: {p.note}" for p in aim),
            )
        )
        for p in ps:
            if p.kind == "beam_width":
                out.append(_one(p, f"{key}.beam_width", lamp.beam_width, 3))
            elif p.kind == "intensity":
                out.append(_one(p, f"{key}.intensity", lamp.intensity, 4))
    for p in params:
        if p.kind in ("gain", "offset") and (p.identifiable is not None or p.free):
            port = f"{p.sensor[0]}-{p.sensor[1]}"
            nominal = p.shown(p.nominal)
            pr = sc.sensors.photoresistor(port)
            if pr is not None:
                nominal = (pr.gain if p.kind == "gain" else pr.offset)[p.index]
            out.append(_one(p, f"sensors.photoresistor.{port}.{p.kind}[{p.index}]", nominal, 4))
    return out


def _one(p: Param, key: str, nominal: float, digits: int) -> Reported:
    after = _round(p.shown(), digits) if p.significant else nominal
    unc = p.uncertainty
    if unc is not None and p.kind in ("intensity", "ambient", "gain"):
        unc = unc * p.shown()  # a log's error, in the value's own unit
    return Reported(key, nominal, after, unc, bool(p.identifiable), bool(p.significant), p.note or "not fitted")


# --- the fitted scenario ------------------------------------------------------------------------


def fitted_text(sc: Scenario, reported: Sequence[Reported], light: LightFit | None, rec: Recording) -> str:
    """``sc``'s text with the applied values, each with a comment saying what it was fitted from."""
    # tomlkit only where a TOML file is edited in place, keeping its comments (not on every command's import)
    import tomlkit

    doc = tomlkit.parse(sc.text or "")
    src = rec.source
    header = (
        f"# Fitted by `vmcbraid twin fit` to the recording {src}: each value marked 'fitted' below was\n"
        "# estimated from it; the others are the scenario's own (not identifiable from this recording, or no\n"
        "# different from it). The report (twin fit --report DIR) gives every estimate and its uncertainty.\n"
    )
    if light is not None:
        header += (
            f"# Photoresistors: chi-square {light.chi2_before:.4g} before, {light.chi2_after:.4g} after, "
            f"for {light.dof} degrees of freedom.\n"
        )
    gains: dict[str, dict[str, list[float]]] = {}
    for r in reported:
        if not r.applied:
            continue
        unc = f" ± {_round(r.uncertainty, 2):g}" if r.uncertainty else ""
        comment = f"fitted from {src}: was {_show(r.before)}{unc}"
        if r.key.startswith("sensors.photoresistor."):
            rest = r.key[len("sensors.photoresistor.") :]
            port, _, item = rest.partition(".")
            kind, _, idx = item.partition("[")
            pr = sc.sensors.photoresistor(port)
            entry = gains.setdefault(
                port,
                {"gain": list(pr.gain) if pr else [1.0] * 4, "offset": list(pr.offset) if pr else [0.0] * 4},
            )
            entry[kind][int(idx.rstrip("]"))] = r.after
            continue
        _set_key(doc, r.key, r.after, comment)
    if gains:
        sensors = doc.get("sensors")
        if sensors is None:
            doc["sensors"] = tomlkit.table()
            sensors = doc["sensors"]
        pt = sensors.get("photoresistor")
        if pt is None:
            sensors["photoresistor"] = tomlkit.table(is_super_table=True)
            pt = sensors["photoresistor"]
        for port, entry in sorted(gains.items()):
            t = pt.get(port)
            if t is None:
                pt[port] = tomlkit.table()
                t = pt[port]
            for kind in ("gain", "offset"):
                default = [1.0] * 4 if kind == "gain" else [0.0] * 4
                if entry[kind] != default or kind in t:
                    t[kind] = _array(entry[kind])
            t.comment(f"fitted from {src}: the photoresistors' response against their calibration")
    for r in reported:  # what was asked for but could not be told: said once, value left
        if not r.identifiable and not r.key.startswith("sensors.photoresistor") and "not asked" not in r.how:
            _comment_key(doc, r.key, "not fitted: this recording cannot tell it")
    return header + tomlkit.dumps(doc)


def _show(v: Any) -> str:
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(f"{x:g}" for x in v) + "]"
    return f"{v:g}" if isinstance(v, float) else str(v)


def _array(values: Sequence[float]) -> Any:
    # tomlkit only where a TOML file is edited in place, keeping its comments (not on every command's import)
    import tomlkit

    a = tomlkit.array()
    for x in values:
        a.append(float(x))
    return a


def _lamp_table(doc: Any, lid: str) -> Any:
    for t in doc["environment"]["lamp"]:
        if t.get("id") == lid:
            return t
    raise KeyError(lid)


def _locate(doc: Any, key: str) -> tuple[Any, str]:
    """The table holding ``key`` (created when missing) and the key's last part."""
    # tomlkit only where a TOML file is edited in place, keeping its comments (not on every command's import)
    import tomlkit

    if key.startswith("environment.lamp["):
        lid = key[len("environment.lamp[") : key.index("]")]
        return _lamp_table(doc, lid), key.rsplit(".", 1)[1]
    table_name, _, name = key.rpartition(".")
    t = doc
    for part in table_name.split("."):
        if part not in t:
            t[part] = tomlkit.table()
        t = t[part]
    return t, name


def _set_key(doc: Any, key: str, value: Any, comment: str) -> None:
    t, name = _locate(doc, key)
    t[name] = _array(value) if isinstance(value, (list, tuple)) else value
    t[name].comment(comment)


def _comment_key(doc: Any, key: str, comment: str) -> None:
    t, name = _locate(doc, key)
    if name in t:
        t[name].comment(comment)


# --- the report ---------------------------------------------------------------------------------


def report_json(res: FitResult) -> dict[str, Any]:
    """The report as JSON (format ``vmcbraid.fit-report``)."""
    out: dict[str, Any] = {
        "format": REPORT_FORMAT,
        "version": 1,
        "recording": res.recording.source,
        "scenario": res.scenario.source,
        "modules": list(res.recording.modules),
        "gaps_in_the_recording": [
            {"module": g.module, "start": g.start, "end": g.end, "where": g.where(), "what": g.text}
            for g in res.recording.gaps
        ],
        "story_notes": res.story.notes,
        "parameters": [
            {
                "key": r.key,
                "scenario": r.before,
                "fitted": r.after,
                "uncertainty": r.uncertainty,
                "identifiable": r.identifiable,
                "applied": r.applied,
                "how": r.how,
            }
            for r in res.reported
        ],
    }
    if res.light is not None:
        lf = res.light
        out["photoresistors"] = {
            "noise": lf.noise,
            "chi2_before": lf.chi2_before,
            "chi2_after": lf.chi2_after,
            "dof": lf.dof,
            "notes": lf.notes,
        }
    if res.gaps:
        out["seeds"] = list(res.seeds)
        out["gap"] = {k: g.score for k, g in res.gaps.items()}
        out["decisions"] = {k: g.agreement for k, g in res.gaps.items()}
        out["growth_moments"] = {k: len(g.moments) for k, g in res.gaps.items()}  # what each agreement counts
        out["residuals"] = res.residuals
    return out


def report_text(res: FitResult) -> str:
    """The report as Markdown: estimates, identifiability, residuals before and after."""
    lines = [f"# Fit of {res.scenario.source} to {res.recording.source}", ""]
    if res.recording.gaps:
        lines += ["## Gaps in the recording (left out of the fit)", ""]
        lines += [f"- {g.where()}: {g.module}: {g.text} ({g.start:.1f}–{g.end:.1f} s)" for g in res.recording.gaps]
        lines.append("")
    if res.story.notes:
        lines += ["## What the story could not know", ""] + [f"- {n}" for n in res.story.notes] + [""]
    lines += [
        "## Parameters",
        "",
        "| key | scenario | fitted | ± | identifiable | written | how |",
        "|---|---|---|---|---|---|---|",
    ]
    for r in res.reported:
        if r.key.startswith("sensors.photoresistor") and not r.applied:
            continue  # the many photoresistors that agree with their calibration, or cannot be told: counted below
        unc = "" if r.uncertainty is None else ("not fixed" if r.uncertainty > 1e3 else f"{_round(r.uncertainty, 2):g}")
        lines.append(
            f"| {r.key} | {_show(r.before)} | {_show(r.after)} | {unc} | {'yes' if r.identifiable else 'no'} | "
            f"{'yes' if r.applied else 'no'} | {r.how} |"
        )
    for kind in ("gain", "offset"):
        rows = [r for r in res.reported if r.key.startswith("sensors.photoresistor") and f".{kind}[" in r.key]
        agree = [r for r in rows if not r.applied and r.identifiable]
        unknown = [r for r in rows if not r.identifiable]
        if rows:
            lines.append(
                f"\nPhotoresistor {kind}s: {len(rows) - len(agree) - len(unknown)} fitted (above), {len(agree)} identifiable "
                f"and no different from the calibration, {len(unknown)} not identifiable from this recording (left as the "
                "scenario has them; report.json lists each)."
            )
    if res.light is not None:
        lf = res.light
        lines += [
            "",
            f"Photoresistors: χ² {lf.chi2_before:.4g} with the scenario's room, {lf.chi2_after:.4g} fitted, "
            f"for {lf.dof} degrees of freedom (noise {lf.noise:.4g} per reading).",
        ]
        lines += [f"- {n}" for n in lf.notes]
    if res.gaps:
        g = res.gaps
        lines += [
            "",
            "## Re-enactment",
            "",
            f"Seeds {res.seeds[0]} and {res.seeds[1]} (the noise floor: the fitted room twice).",
            "",
            "| | gap score | decisions agree | growth moments |",
            "|---|---|---|---|",
            *(
                f"| {what} | {g[k].score:.3f} | {g[k].agreement:.2f} | {len(g[k].moments)} |"
                for k, what in (
                    ("before", "scenario's room vs recording"),
                    ("after", "fitted room vs recording"),
                    ("floor", "fitted room vs itself (noise floor)"),
                )
            ),
            "",
            "RMS per leaf, before / after / noise floor:",
            "",
            "| leaf | λ | S | R | V |",
            "|---|---|---|---|---|",
        ]
        for leaf in res.residuals.get("after", {}):
            cells = []
            for q in ("light", "S", "R", "V"):
                vals = [res.residuals[k].get(leaf, {}).get(q) for k in ("before", "after", "floor")]
                cells.append(" / ".join("–" if v is None else f"{v:.4f}" for v in vals))
            lines.append(f"| {leaf} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


MAX_POINTS = 2000
"""Most points a trace of the figure is drawn with (a longer recording is thinned evenly)."""
V_SETTLE_RECORDS = 10
"""V's axis is scaled to the values after each track's first this many records (V starts at V0)."""


def traces_figure(res: FitResult, max_modules: int = 8) -> Any:
    """Recorded against re-enacted traces: per module, λ, S, R (a running mean) and V at each leaf, over time."""
    # matplotlib (an optional extra, slow to import) only when a figure is drawn
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt  # after the backend is chosen

    modules = list(res.recording.modules)[:max_modules]
    height = 1.5 * len(modules) + 1.0
    fig, axes = plt.subplots(len(modules), 4, figsize=(10.0, height), squeeze=False, sharex=True)
    styles = (("recording", "-", 1.0), ("before", ":", 1.0), ("after", "--", 1.0))
    for row, m in enumerate(modules):
        quantities = (("light", "λ"), ("S", "S"), ("R_out", f"R ({SMOOTH_SECONDS:.0f} s mean)"), ("V", "V"))
        for col, (attr, label) in enumerate(quantities):
            ax = axes[row][col]
            settled = 0.0  # V's largest value after each track's first records (V0 would flatten the rest)
            for name, ls, lw in styles:
                tr = (
                    res.recording.modules[m]
                    if name == "recording"
                    else (res.runs[name].tracks.get(m) if res.runs else None)
                )
                if tr is None:
                    continue
                every = max(1, len(tr.t) // MAX_POINTS)  # a line of a few thousand points draws the same
                for leaf, colour in ((0, "tab:blue"), (1, "tab:red")):
                    y = getattr(tr, attr)[:, leaf]
                    if attr == "R_out":
                        y = running_mean(tr.t, y, SMOOTH_SECONDS)
                    if attr == "V" and len(y) > V_SETTLE_RECORDS:
                        settled = max(settled, float(np.max(y[V_SETTLE_RECORDS:])))
                    y = y[::every]
                    who = {"recording": "recorded", "before": "scenario's room", "after": "fitted room"}[name]
                    ax.plot(
                        tr.t[::every],
                        y,
                        ls=ls,
                        lw=lw,
                        color=colour,
                        alpha=0.85,
                        label=f"{who}, leaf {leaf + 1}" if row == 0 and col == 0 else None,
                    )
            if attr == "V" and settled > 0:
                ax.set_ylim(0.0, 1.25 * settled)
                label += " (V0 off the axis)"
            ax.set_ylabel(f"{m} {label}", fontsize=7)
            ax.tick_params(labelsize=6)
    for ax in axes[-1]:
        ax.set_xlabel("time (s) since the run's start", fontsize=7)
    shown = (
        ""
        if len(modules) == len(res.recording.modules)
        else f", first {len(modules)} of {len(res.recording.modules)} modules"
    )
    fig.suptitle(f"{res.recording.source}: recorded and re-enacted{shown}", fontsize=8, y=1.0 - 0.04 / height)
    fig.legend(loc="upper center", ncol=6, fontsize=6, bbox_to_anchor=(0.5, 1.0 - 0.2 / height), frameon=False)
    fig.tight_layout(rect=(0, 0, 1, 1.0 - 0.35 / height))
    return fig


def write_report(res: FitResult, folder: str | Path) -> list[Path]:
    """``report.json``, ``report.md`` and ``traces.png`` (when re-enacted) in ``folder``."""
    import json

    from ..files import make_output_folder, write_output

    d = make_output_folder(folder, key="--report")
    out = [d / "report.json", d / "report.md"]
    write_output(out[0], json.dumps(report_json(res), indent=2) + "\n", key="--report")
    write_output(out[1], report_text(res), key="--report")
    if res.runs:
        from ..views.figures import FigureStyle, save_figure

        out.append(save_figure(traces_figure(res), d / "traces.png", FigureStyle(dpi=150.0)))
    return out
