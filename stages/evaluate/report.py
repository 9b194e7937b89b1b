"""The evaluation report: Tables III-V laid out like the paper's, ours beside the paper's
numbers, and plots of SR / RR / TO against the robot count.

Inputs are evaluation summaries (``gnnnav evaluate`` metrics.json) under a scenario
label; ``seen``, ``unseen`` and ``irregular`` map to the paper's Tables III, IV and V.
"""

from __future__ import annotations

import math

from stages.evaluate.render import _png, _pyplot

ROBOTS = (3, 5, 7, 9, 11, 13, 15)
# Section VII, GNN trained on 5 robots, partial-analytic mode (ORCA).
PAPER = {
    "seen": ("Table III: regular, seen", {
        "SR": (0.912, 0.912, 0.905, 0.883, 0.864, 0.815, 0.773),
        "RR": (0.965, 0.979, 0.982, 0.983, 0.983, 0.978, 0.969),
        "TO": (1.149, 1.250, 1.334, 1.441, 1.543, 1.690, 1.843)}),
    "unseen": ("Table IV: regular, unseen", {
        "SR": (0.894, 0.888, 0.889, 0.892, 0.871, 0.803, 0.753),
        "RR": (0.958, 0.974, 0.980, 0.983, 0.982, 0.974, 0.963),
        "TO": (1.183, 1.298, 1.425, 1.516, 1.641, 1.775, 1.973)}),
    "irregular": ("Table V: irregular, unseen", {
        "SR": (0.838, 0.830, 0.832, 0.831, 0.791, 0.752, 0.642),
        "RR": (0.938, 0.956, 0.967, 0.974, 0.970, 0.964, 0.948),
        "TO": (1.190, 1.314, 1.443, 1.559, 1.712, 1.836, 2.118)}),
}
# Table II (section VII-A): the two modes, trained and tested with the same robot count (the RR the text
# gives only as 0.970-0.993 per mode; TO not reported). Labels end-to-end (N_M with nm.shield), end-to-end-alone
# (N_M alone, nm.shield false: the paper's mode) / partial-analytic.
_NONE = (None,) * 7
PAPER["end-to-end"] = ("Table II: end-to-end mode (learned modulator N_M, with our shield)", {
    "SR": (0.856, 0.815, 0.764, 0.678, 0.676, 0.801, 0.721), "RR": _NONE, "TO": _NONE})
PAPER["end-to-end-alone"] = ("Table II: end-to-end mode (learned modulator N_M alone, as in the paper: --no-shield)",
                             PAPER["end-to-end"][1])
PAPER["partial-analytic"] = ("Table II: partial-analytic mode (ORCA)", {
    "SR": (0.908, 0.912, 0.873, 0.759, 0.840, 0.908, 0.922), "RR": _NONE, "TO": _NONE})
TABLE_II = ("end-to-end", "end-to-end-alone", "partial-analytic")
# `make all` also evaluates the shipped paper-scale model on its (small) test set.
PAPER["shipped-unseen"] = ("models/point-paper.pt on the unseen regular maps (paper: Table IV)", PAPER["unseen"][1])
# Fig. 7 (section VII-D): car-like robots, trained and tested with cars on regular maps. The paper gives one
# number, SR 0.856 (abstract); the per-count values are only plotted. Report labels: cars, and disks beside them.
PAPER_CAR_SR = 0.856
KEYS = {"SR": "success_rate", "RR": "reach_rate", "TO": "trajectory_optimality"}
POLICY_NAMES = {"gnn": "GNN (ours)", "expert": "expert (centralized)", "greedy": "greedy (no comm.)"}


def paper_value(scenario: str, metric: str, n: int) -> float | None:
    if scenario not in PAPER or n not in ROBOTS:
        return None
    return PAPER[scenario][1][metric][ROBOTS.index(n)]


def _fmt(v) -> str:
    return "–" if v is None or (isinstance(v, float) and math.isnan(v)) else f"{v:.3f}"


def _cell(row: dict, key: str) -> str:
    """A measured value with its standard error where the metrics have one (evaluations before it did not)."""
    se = row.get(f"{key}_se")
    return _fmt(row.get(key)) + (f" ± {se:.3f}" if se is not None and not math.isnan(se) else "")


def scenario_table(scenario: str, summary: dict) -> str:
    """Markdown: one row per (metric, source), one column per robot count, as in Tables III-V."""
    pol = summary["policies"]
    counts = sorted({int(n) for s in pol.values() for n in s})
    head = "| metric | source | " + " | ".join(str(n) for n in counts) + " |"
    rows = [head, "|" + "---|" * (len(counts) + 2)]
    for metric, key in KEYS.items():
        if scenario in PAPER:
            rows.append(f"| {metric} | paper | " + " | ".join(_fmt(paper_value(scenario, metric, n)) for n in counts) + " |")
        for name, s in pol.items():
            label = f"**{POLICY_NAMES.get(name, name)}**" if name == "gnn" else POLICY_NAMES.get(name, name)
            rows.append(f"| {metric} | {label} | " + " | ".join(_cell(s.get(str(n), {}), key) for n in counts) + " |")
    if scenario in TABLE_II:  # a learned modulator can collide: count it per mode
        for name, s in pol.items():
            rows.append(f"| collision rate | {POLICY_NAMES.get(name, name)} | "
                        + " | ".join(_fmt(s.get(str(n), {}).get("collision_rate")) for n in counts) + " |")
    return "\n".join(rows)


# The generalization benchmark's goal (issue 11): GNN SR this close to the expert's on the same instances.
GOAL_GAP = {5: 0.10, 15: 0.20}


def generalization_table(summaries: dict[str, dict]) -> str:
    """Markdown: one row per (family, robot count): GNN and expert SR on the same instances, the gap, RR, TO, failures."""
    rows = ["| family | robots | GNN SR | expert SR | gap | goal | GNN RR | TO | GNN timeout / deadlock / collision |",
            "|---|---|---|---|---|---|---|---|---|"]
    for family, s in summaries.items():
        gnn, expert = s["policies"].get("gnn", {}), s["policies"].get("expert", {})
        for n in sorted(gnn, key=int):
            g, e = gnn[n], expert.get(n, {})
            gap = e.get("success_rate", math.nan) - g["success_rate"]
            goal = GOAL_GAP.get(int(n))
            met = "–" if goal is None or math.isnan(gap) else ("met" if gap <= goal else f"missed (≤ {goal:.2f})")
            f = g["failures"]
            rows.append(f"| {family} | {n} | {_cell(g, 'success_rate')} | {_cell(e, 'success_rate')} | {_fmt(gap)} | {met} | "
                        f"{_cell(g, 'reach_rate')} | {_fmt(g.get('trajectory_optimality'))} | "
                        f"{f['timeout']} / {f['deadlock']} / {f['collision']} |")
    return "\n".join(rows)


def generalization_plot(summaries: dict[str, dict], dpi: int = 100) -> bytes:
    """SR per family, GNN beside the expert, one panel per robot count."""
    plt = _pyplot()
    counts = sorted({int(n) for s in summaries.values() for n in s["policies"].get("gnn", {})})
    fig, axes = plt.subplots(1, len(counts), figsize=(max(6, 1.1 * len(summaries)) * len(counts) / 1.5, 3.8), squeeze=False)
    x = list(range(len(summaries)))
    for ax, n in zip(axes[0], counts):
        for k, (name, color) in enumerate((("gnn", "tab:blue"), ("expert", "tab:green"))):
            sr = [s["policies"].get(name, {}).get(str(n), {}).get("success_rate", math.nan) for s in summaries.values()]
            ax.bar([i + (k - 0.5) * 0.4 for i in x], sr, width=0.4, color=color, label=POLICY_NAMES[name])
        ax.set_xticks(x, list(summaries), rotation=40, ha="right", fontsize=8)
        ax.set_ylim(0, 1.05)
        ax.set_title(f"SR, {n} robots")
        ax.grid(axis="y", alpha=0.3)
    axes[0][0].legend(fontsize=8, loc="lower left")
    return _png(fig, dpi)


def fig7_table(cars: dict, disks: dict | None) -> str:
    """Markdown: per robot count, the cars' GNN and expert SR and GNN TO, the disks' GNN SR and TO beside."""
    c = cars["policies"]
    d = disks["policies"] if disks else {}
    rows = ["| robots | cars: GNN SR | cars: expert SR | cars: GNN TO | disks: GNN SR | disks: expert SR | disks: GNN TO |",
            "|---|---|---|---|---|---|---|"]
    for n in sorted(c.get("gnn", {}), key=int):
        g, e = c["gnn"][n], c.get("expert", {}).get(n, {})
        dg, de = d.get("gnn", {}).get(n, {}), d.get("expert", {}).get(n, {})
        rows.append(f"| {n} | {_cell(g, 'success_rate')} | {_cell(e, 'success_rate')} | {_fmt(g.get('trajectory_optimality'))} | "
                    f"{_cell(dg, 'success_rate') if dg else '–'} | {_cell(de, 'success_rate') if de else '–'} | "
                    f"{_fmt(dg.get('trajectory_optimality')) if dg else '–'} |")
    return "\n".join(rows)


def fig7_plot(cars: dict, disks: dict | None, dpi: int = 100) -> bytes:
    """Fig. 7: SR and TO of the GNN against the robot count, cars and disks, the paper's 0.856 marked."""
    plt = _pyplot()
    fig, axes = plt.subplots(1, 2, figsize=(9, 3.6))
    for label, s, color in (("cars", cars, "tab:red"), ("disks", disks, "tab:blue")):
        if not s:
            continue
        for name, ls in (("gnn", "-"), ("expert", ":")):
            rows = s["policies"].get(name, {})
            ns = sorted(int(n) for n in rows)
            axes[0].plot(ns, [rows[str(n)]["success_rate"] for n in ns], marker="o", ls=ls, color=color,
                         label=f"{label} · {POLICY_NAMES[name]}")
            if name == "gnn":
                axes[1].plot(ns, [rows[str(n)]["trajectory_optimality"] for n in ns], marker="o", color=color, label=f"{label} · GNN")
    axes[0].axhline(PAPER_CAR_SR, color="0.4", ls="--", lw=1, label=f"paper, cars: SR {PAPER_CAR_SR}")
    for ax, name in zip(axes, ("SR", "TO")):
        ax.set_xlabel("robots")
        ax.set_title(f"{name} (Fig. 7)")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7)
    return _png(fig, dpi)


def kinds_table(kinds: dict[int, dict[str, int]]) -> str:
    """Markdown: the GNN's failed episodes per robot count, by kind (``stages.evaluate.failures``)."""
    from stages.evaluate.failures import KINDS

    rows = ["| N | " + " | ".join(KINDS) + " |", "|---|" + "---|" * len(KINDS)]
    rows += [f"| {n} | " + " | ".join(str(c[k]) for k in KINDS) + " |" for n, c in sorted(kinds.items())]
    return "\n".join(rows)


def markdown(summaries: dict[str, dict], title: str, notes: list[str], images: list[str], sweep: list[dict] | None = None,
             generalization: bool = False, kinds: dict[str, dict] | None = None, pages: dict[str, str] | None = None) -> str:
    """The whole report. ``summaries``: scenario label -> metrics.json contents; ``sweep``: evaluations over d_l;
    ``generalization``: the scenarios are families of the generalization benchmark, summarized first in one table;
    ``kinds``: label -> robot count -> GNN failures by kind; ``pages``: image -> the viewer page linked under it."""
    out = [f"# {title}", ""]
    out += [f"* {n}" for n in notes] + [""]
    if generalization:
        out += ["## Generalization (benchmark families; none of their instances was in training)", "",
                "Same instances for the GNN and the expert. Goal: gap (expert SR − GNN SR) ≤ 0.10 at 5 robots, "
                "≤ 0.20 at 15.", "", generalization_table(summaries), "", "![generalization.png](generalization.png)", ""]
    out += ["Definitions (section VII): SR = episodes where every robot ended within d_s/8 of a target without any "
            "collision, ÷ episodes; RR = fraction of robots within d_s/8 of a target at the end, over collision-free "
            "episodes; TO = mean path length ÷ the expert's, over episodes both solved. Paper numbers: GNN trained on "
            "5 robots, partial-analytic mode.", ""]
    if "cars" in summaries:
        out += ["## Fig. 7: car-like robots (section VII-D)", "",
                f"The GNN trained and tested with cars (`cars`), disks beside them (`disks`), on regular maps. The paper "
                f"reports SR {PAPER_CAR_SR} for cars (its per-count values are only plotted).", "",
                fig7_table(summaries["cars"], summaries.get("disks")), "", "![fig7.png](fig7.png)", ""]
    for scenario, s in summaries.items():
        caption = PAPER[scenario][0] if scenario in PAPER else scenario
        eps = s.get("episodes_per_count")
        out += [f"## {caption} (`{scenario}`)", "",
                f"{eps} episodes per robot count, horizon {s.get('horizon')}, seed {s.get('seed')}.", "",
                scenario_table(scenario, s), ""]
        if kinds and kinds.get(scenario):
            out += ["GNN failures by kind (where the unreached robots stood at the end; `stages/evaluate/failures.py`):", "",
                    kinds_table(kinds[scenario]), ""]
    if sweep:
        out += ["## Communication range (Fig. 6)", "", "The GNN with its communication graph built at range d_l; "
                "the expert and the greedy baseline do not depend on it.", "", sweep_table(sweep), "",
                "![sweep.png](sweep.png)", ""]
    for i in images:
        out += [f"![{i}]({i})"] + ([f"[{i}: open in the viewer]({pages[i]}) (slider, layers, hover a robot)", ""]
                                   if pages and i in pages else [])
    return "\n".join(out) + "\n"


def plot(summaries: dict[str, dict], dpi: int = 100) -> bytes:
    """SR, RR, TO against the robot count: one panel per metric, one line per (scenario, policy), paper dashed."""
    plt = _pyplot()
    fig, axes = plt.subplots(1, 3, figsize=(14, 4))
    colors = {"gnn": "tab:blue", "expert": "tab:green", "greedy": "tab:orange"}
    marks = ["o", "s", "^", "v", "d"]
    for ax, (metric, key) in zip(axes, KEYS.items()):
        for k, (scenario, s) in enumerate(summaries.items()):
            m = marks[k % len(marks)]
            for name, rows in s["policies"].items():
                ns = sorted(int(n) for n in rows)
                ax.plot(ns, [rows[str(n)][key] for n in ns], marker=m, color=colors.get(name, "k"), lw=1.2,
                        label=f"{name} · {scenario}")
            if scenario in PAPER:
                ax.plot(ROBOTS, PAPER[scenario][1][metric], marker=m, color="0.4", ls="--", lw=1, label=f"paper · {scenario}")
        ax.set_xlabel("robots")
        ax.set_title(metric)
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=7, ncol=2)
    return _png(fig, dpi)


def sweep_rows(summaries: list[dict]) -> list[tuple[float, int, dict]]:
    """(d_l, robots, GNN metrics) of evaluations that differ in comm_range, sorted by d_l."""
    rows = [(float(s["comm_range"]), int(n), r) for s in summaries for n, r in s["policies"]["gnn"].items()]
    return sorted(rows, key=lambda t: (t[1], t[0]))


def sweep_table(summaries: list[dict]) -> str:
    """Markdown: GNN SR / RR against the communication range d_l (Fig. 6 of the paper plots this)."""
    rows = ["| robots | d_l | SR | RR | TO |", "|---|---|---|---|---|"]
    for dl, n, r in sweep_rows(summaries):
        rows.append(f"| {n} | {dl:g} | {_cell(r, 'success_rate')} | {_cell(r, 'reach_rate')} | {_fmt(r['trajectory_optimality'])} |")
    return "\n".join(rows)


def sweep_plot(summaries: list[dict], dpi: int = 100) -> bytes:
    plt = _pyplot()
    fig, axes = plt.subplots(1, 2, figsize=(9, 3.6))
    rows = sweep_rows(summaries)
    for n in sorted({n for _, n, _ in rows}):
        pts = [(dl, r) for dl, m, r in rows if m == n]
        for ax, key in zip(axes, ("success_rate", "reach_rate")):
            ax.plot([p[0] for p in pts], [p[1][key] for p in pts], marker="o", label=f"{n} robots")
    for ax, name in zip(axes, ("SR", "RR")):
        ax.set_xlabel("communication range d_l")
        ax.set_title(f"GNN {name} vs d_l")
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=8)
    return _png(fig, dpi)


def evaluated_nm(summary: dict) -> str:
    """What the report says of an evaluation's learned modulator: its file and held-out error against ORCA
    (read only if the file is the one the evaluation recorded); empty for ORCA."""
    from pathlib import Path

    from stages.artefacts import sha256_file

    path = summary.get("paths", {}).get("modulator_checkpoint")
    if not path:
        return ""
    if not Path(path).is_file() or sha256_file(path) != summary.get("inputs", {}).get("modulator_checkpoint"):
        return f"{path} (not found, or not the file that evaluation used: held-out error not shown)"
    from stages.sim.modulators.learned import load_nm

    _, meta = load_nm(path)
    return (f"{path}: {meta['samples']} samples, {meta['beams']} beams, range {meta['range']:g}; held-out |N_M − ORCA| "
            f"median {meta['heldout_median']:.3f}, p95 {meta['heldout_p95']:.3f} (max speed {meta['speed']:g} per step)")


def build(summaries: dict[str, dict], dirs: dict, swept: list[dict], title: str, gifs: bool,
          generalization: bool = False) -> dict[str, bytes]:
    """Every file of a report folder by name: report.md, metrics.png, sweep.png (with ``swept``), fig7.png
    (with a ``cars`` label, and ``disks`` beside it),
    generalization.png (with ``generalization``) and, with ``gifs``, one GNN success and one failure per
    scenario (``dirs``: label -> evaluation folder), the failure with a viewer page beside it (the GNN and
    the expert on that instance)."""
    from pathlib import Path

    from stages.artefacts import read_maps, read_rollouts, read_routers, sha256_file
    from stages.evaluate.failures import count_kinds
    from stages.evaluate.render import render_gif
    from stages.evaluate.viewer import viewer_html

    files = {"metrics.png": plot(summaries)}
    if generalization:
        files["generalization.png"] = generalization_plot(summaries)
    if swept:
        files["sweep.png"] = sweep_plot(swept)
    if "cars" in summaries:
        files["fig7.png"] = fig7_plot(summaries["cars"], summaries.get("disks"))
    images, pages, kinds = ["metrics.png"], {}, {}
    notes = [f"`{label}`: {dirs[label]} (maps {summaries[label].get('paths', {}).get('maps', '?')}, "
             f"checkpoint {summaries[label].get('paths', {}).get('checkpoint', '?')})" for label in summaries]

    for label in summaries:
        nm = evaluated_nm(summaries[label])
        if nm:
            notes.append(f"`{label}` ran with the learned modulator N_M {nm}")

    def evaluated(label: str, name: str) -> Path | None:
        """The evaluation's maps or routers file: metrics.json names it by a path outside its folder, so
        only the file whose sha256 it recorded is opened (a moved or edited summary cannot make the
        report parse another file)."""
        path = Path(summaries[label].get("paths", {}).get(name, ""))
        if not path.is_file():
            notes.append(f"no {'GIFs' if name == 'maps' else 'router graph'} for `{label}`: {name} file {path} not found")
            return None
        if sha256_file(path) != summaries[label].get("inputs", {}).get(name):
            notes.append(f"no {'GIFs' if name == 'maps' else 'router graph'} for `{label}`: {path} is not the {name} "
                         "file that evaluation used (sha256 differs)")
            return None
        return path

    for label, folder in dirs.items():
        eps, _ = read_rollouts(Path(folder) / "gnn.h5")
        by_n: dict[int, list] = {}
        for e in eps:
            by_n.setdefault(len(e.targets), []).append(e)
        kinds[label] = {n: count_kinds(group) for n, group in by_n.items()}
        maps_path = evaluated(label, "maps") if gifs else None
        if maps_path is None:
            continue
        by_id = {m.map_id: m for m in read_maps(maps_path)}
        routers_path = evaluated(label, "routers")
        graphs = read_routers(routers_path) if routers_path else {}
        expert = {e.episode_id: e for e in read_rollouts(Path(folder) / "expert.h5")[0]} if (Path(folder) / "expert.h5").exists() else {}
        for kind, pick in (("success", [e for e in eps if e.success]), ("failure", [e for e in eps if not e.success])):
            if pick:
                ep = pick[0]
                name = f"{label}-{kind}-{ep.episode_id}.gif"
                files[name] = render_gif(ep, by_id[ep.map_id], graphs.get(ep.map_id), every=4, max_frames=100)
                images.append(name)
                if kind == "failure":
                    runs = [("gnn", ep)] + ([("expert", expert[ep.episode_id])] if ep.episode_id in expert else [])
                    pages[name] = name[:-4] + ".html"
                    files[pages[name]] = viewer_html(runs, by_id[ep.map_id], graphs.get(ep.map_id)).encode()
    files["report.md"] = markdown(summaries, title, notes, images, swept, generalization, kinds, pages).encode()
    return files
