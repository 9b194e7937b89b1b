"""Summaries of artefact files for ``gnnnav inspect``."""

from __future__ import annotations

from collections import Counter
from pathlib import Path

import numpy as np

from stages.artefacts import DATASET, MAPS, MODULATOR_DATASET, ROLLOUTS, ROUTERS, SCHEMAS, open_artefact, provenance


def _stats(values) -> str:
    v = np.asarray(list(values), dtype=float)
    if v.size == 0:
        return "-"
    return f"min {v.min():g} / mean {v.mean():.1f} / max {v.max():g}"


def summarize(path) -> tuple[dict, list[tuple[str, str]]]:
    """(provenance, [(label, value), ...]) for any gnnnav artefact."""
    with open_artefact(path) as f:
        prov = provenance(f)
        name = prov.get("schema")
        rows: list[tuple[str, str]] = []
        if name == ROLLOUTS.name and "episodes" in f:
            eps = list(f["episodes"].values())
            _require(path, eps, attrs=("success", "steps"), members=("targets",))
            rows.append(("episodes", str(len(eps))))
            rows.append(("run", ", ".join(f"{k} {prov[k]}" for k in ("robots", "seed", "episodes_total", "shard", "policy") if k in prov)))
            by_n = Counter(int(g["targets"].shape[0]) for g in eps)
            rows.append(("robots per episode", ", ".join(f"{n}: {c} episodes" for n, c in sorted(by_n.items()))))
            rows.append(("success", f"{sum(bool(g.attrs['success']) for g in eps)} of {len(eps)}"))
            fails = Counter(str(g.attrs.get("failure", "")) for g in eps if not g.attrs["success"])
            if fails:
                rows.append(("failures", ", ".join(f"{k}: {v}" for k, v in sorted(fails.items()))))
            rows.append(("steps", _stats(int(g.attrs["steps"]) for g in eps)))
            rows.append(("episode ids", _ids([g.name.rsplit("/", 1)[-1] for g in eps])))
        elif name == DATASET.name and "episodes" in f:
            eps = list(f["episodes"].values())
            _require(path, eps, attrs=("dagger_round",), members=("positions",))
            rows.append(("episodes", str(len(eps))))
            rows.append(("per DAgger round", ", ".join(f"{r}: {n}" for r, n in sorted(Counter(int(g.attrs["dagger_round"]) for g in eps).items()))))
            if eps:
                rows.append(("rounds x robots", f"{eps[0]['positions'].shape[0]} x {_stats(g['positions'].shape[1] for g in eps)}"))
            rows.append(("run", ", ".join(f"{k} {prov[k]}" for k in ("comm_interval", "rounds", "label_reach") if k in prov)))
        elif name == MODULATOR_DATASET.name and "samples" in f:
            rows.append(("samples", str(len(f["samples/label"])) if "label" in f["samples"] else "0"))
            rows.append(("scan", ", ".join(f"{k} {prov[k]}" for k in ("beams", "range", "speed", "radius") if k in prov)))
            rows.append(("from", ", ".join(f"{k} {prov[k]}" for k in ("robots", "episodes", "seed", "shard") if k in prov)))
        elif name not in SCHEMAS:
            rows.append(("note", f"unknown schema '{name}'; top-level entries: {', '.join(f.keys())}"))
        elif "maps" in f:
            groups = list(f["maps"].values())
            rows.append(("maps", str(len(groups))))
            if name == MAPS.name:
                _require(path, groups, members=("obstacle_offsets", "obstacle_vertices"))
                kinds = Counter(str(g.attrs.get("kind", "?")) for g in groups)
                sizes = Counter(f"{g.attrs.get('width', 0):g} x {g.attrs.get('height', 0):g}" for g in groups)
                rows.append(("kinds", ", ".join(f"{k}: {n}" for k, n in sorted(kinds.items()))))
                rows.append(("sizes", ", ".join(f"{k} ({n})" for k, n in sorted(sizes.items()))))
                rows.append(("obstacles per map", _stats(len(g["obstacle_offsets"]) - 1 for g in groups)))
                rows.append(("vertices per map", _stats(len(g["obstacle_vertices"]) for g in groups)))
            elif name == ROUTERS.name:
                _require(path, groups, attrs=("clearance",), members=("router_positions", "router_edges", "skeleton_vertices", "triangles"))
                rows.append(("clearance", ", ".join(sorted({f"{g.attrs['clearance']:g}" for g in groups}))))
                rows.append(("routers per map", _stats(len(g["router_positions"]) for g in groups)))
                rows.append(("router edges per map", _stats(len(g["router_edges"]) for g in groups)))
                rows.append(("skeleton vertices per map", _stats(len(g["skeleton_vertices"]) for g in groups)))
                rows.append(("triangles per map", _stats(len(g["triangles"]) for g in groups)))
                if groups and "edge_lengths" in groups[0]:
                    rows.append(("router edge length", _stats(np.concatenate([g["edge_lengths"][()] for g in groups]))))
            rows.append(("map ids", _ids([g.name.rsplit("/", 1)[-1] for g in groups])))
    return prov, rows


def _nm_rows(path) -> list[tuple[str, str]]:
    from stages.sim.modulators.learned import load_nm

    net, m = load_nm(path)
    return [("kind", "learned modulator N_M (torch)"),
            ("network", f"{net!r}, {sum(p.numel() for p in net.parameters())} parameters"),
            ("lidar", f"{m['beams']} beams, range {m['range']:g}; robot radius {m['radius']:g}, speed {m['speed']:g}"),
            ("trained", f"{m['epoch'] + 1} epochs on {m['samples']} samples, loss {m['loss']:.5f}"),
            ("loss", f"L2 + {m.get('safety', 0.0):g} x closing beyond the shield's rule (clearance {m.get('safety_clearance', 0.5):g})"
             if m.get("safety") else "L2 to ORCA's answers"),
            ("held-out |N_M - ORCA|", f"median {m['heldout_median']:.3f}, p95 {m['heldout_p95']:.3f}")]


def summarize_checkpoint(path) -> list[tuple[str, str]]:
    """[(label, value), ...] for a checkpoint of ``gnnnav dagger`` / ``gnnnav train`` (.pt)."""
    from stages.artefacts.checkpoint import load_checkpoint, torch_load
    from stages.nn.model import model_from_checkpoint

    if torch_load(path, "gnnnav dagger or gnnnav modulator train").get("kind") == "gnnnav/nm":
        return _nm_rows(path)
    ck = load_checkpoint(path)
    from stages.artefacts.checkpoint import checkpoint_config

    lc = checkpoint_config(ck)["learn"]
    model = model_from_checkpoint(ck, str(path))
    route = f"{lc['route_passes']} to the {lc['route_target']} target" if lc["route_passes"] else "off"
    if lc["route_passes"] and lc["route_target"] == "auction":
        route += f" ({lc.get('route_k', 8)} nearest a node, {lc.get('route_rounds', 4)} bidding rounds)"
    rows = [("kind", "GNN checkpoint (torch)"), ("gnnnav_version", str(ck.get("gnnnav_version", "(missing)"))),
            ("numpy_simd", str(ck.get("numpy_simd", "(not recorded)"))),
            ("round", f"{ck['round']} (beta {ck.get('beta', float('nan')):.3f})"),
            ("network", f"hidden {lc['hidden']}, layers {lc['layers']}, head {lc['head']}, aggregate {lc['aggregate']}, "
                        f"passes {lc['passes']}, {sum(p.numel() for p in model.parameters())} parameters"),
            ("graph and loss", f"sense_range {lc['sense_range']:g}, relays {'on' if lc['relays'] else 'off'}, "
                                f"route field {route}, loss {lc['loss']}"),
            ("policy weights", "moving average (ema_decay {})".format(lc.get("ema_decay")) if "ema_state_dict" in ck else "raw"),
            ("trained on", f"{', '.join(map(str, lc.get('robot_mix') or [lc['robots']]))} robots, D = {lc['pretrain_envs']}, "
                           f"D' = {lc['dagger_envs']} ({lc.get('dagger_policy', 'blend')}"
                           + (f" at {', '.join(map(str, lc['dagger_robots']))} robots" if lc.get("dagger_robots") else "")
                           + (", parked robots kept" if lc.get("dagger_keep_parked") else "") + "), "
                           f"{lc.get('pretrain_epochs', lc['epochs'])} pre-training epochs, then {lc['epochs']} per round")]
    from stages.config import LOCALITY_KEYS

    bounds = [f"{k} {lc[k]}" for k in LOCALITY_KEYS if lc.get(k)]
    rows.append(("locality", ", ".join(bounds) if bounds else "unbounded (the paper's graph)"))
    if ck.get("start_from"):
        rows.append(("started from", f"{Path(ck['start_from']).name} (sha256 {str(ck.get('start_from_sha256', ''))[:12]})"))
    if ck.get("reread"):
        rows.append(("reread", "its weights, with " + ", ".join(f"learn.{k} = {v}" for k, v in ck["reread"].items())))
    if "val_success_rate" in ck:
        se = f" ± {ck['val_success_rate_se']:.2f}" if "val_success_rate_se" in ck else ""
        each = ", ".join(f"{n} robots {v['success_rate']:.2f}" for n, v in ck.get("val_by_robots", {}).items())
        rows.append(("validation", f"SR {ck['val_success_rate']:.2f}{se} / RR {ck['val_reach_rate']:.2f}"
                     + (f" (SR at {each})" if each else "")))
    if ck.get("maps_sha256"):
        rows.append(("maps_sha256", str(ck["maps_sha256"])[:12]))
    return rows


def _require(path, groups, attrs=(), members=()) -> None:
    """Every group has the attributes and members its summary reads, or one line names the first that lacks one."""
    from stages.errors import GnnnavError

    for g in groups:
        lacking = [f"attribute '{a}'" for a in attrs if a not in g.attrs] + [f"dataset '{m}'" for m in members if m not in g]
        if lacking:
            raise GnnnavError(f"{path}:{g.name}: missing {lacking[0]} (not written by this gnnnav, or edited since)")


def _ids(ids: list[str]) -> str:
    return ", ".join(ids) if len(ids) <= 6 else f"{ids[0]} ... {ids[-1]}"
