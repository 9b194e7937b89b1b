"""The training log (``train_log.jsonl``, one JSON line per DAgger round) and its loss curve."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from stages.artefacts import atomic_write_bytes, atomic_write_text


def read_log(log_path: Path) -> list[dict]:
    """The log's rows; a torn last line (a process killed while appending, before the log became a
    rewritten file) is dropped, a bad line elsewhere is an error."""
    lines = [line for line in Path(log_path).read_text().splitlines() if line.strip()]
    rows = []
    for n, line in enumerate(lines):
        try:
            rows.append(json.loads(line))
        except json.JSONDecodeError:
            if n == len(lines) - 1:
                break
            from stages.errors import GnnnavError

            raise GnnnavError(f"{log_path}:line {n + 1}: not a JSON log row") from None
    return rows


def write_log(log_path: Path, rows: list[dict]) -> None:
    """The whole log, replaced atomically (so a kill leaves the old log or the new one, never half a line)."""
    atomic_write_text(log_path, "".join(json.dumps(r) + "\n" for r in rows))


def plot_log(log_path: Path, png: Path) -> None:
    """Loss per epoch across DAgger rounds and, where rounds were validated, validation SR / RR per round (a PNG beside the log)."""
    import io
    import itertools

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows = read_log(log_path)
    ys = [l for r in rows for l in r["epoch_losses"]]
    val = [r for r in rows if "val_success_rate" in r]
    # The rounds' validation on a panel of its own: on the epoch axis round 0's long pre-training squeezes them together.
    fig, axes = plt.subplots(1, 2 if val else 1, figsize=(9 if val else 6, 3.5), squeeze=False)
    ax = axes[0, 0]
    ax.plot(np.arange(1, len(ys) + 1), ys, lw=1.2)
    ends = np.cumsum([len(r["epoch_losses"]) for r in rows])
    for end in ends[:-1]:
        ax.axvline(end + 0.5, color="0.85", lw=0.6)
    ax.set_xlabel("epoch (grey lines: DAgger rounds)")
    ax.set_ylabel("loss (mean)")
    ax.set_yscale("log")
    if val:
        right = axes[0, 1]
        rounds = [r["round"] for r in val]
        right.errorbar(rounds, [r["val_success_rate"] for r in val], yerr=[r.get("val_success_rate_se", 0.0) for r in val],
                       fmt="o-", color="tab:green", ms=3, lw=1, capsize=2,
                       label="SR ± SE" + (", pooled" if any("val_by_robots" in r for r in val) else ""))
        right.plot(rounds, [r["val_reach_rate"] for r in val], "s-", color="tab:orange", ms=3, lw=1, label="RR")
        counts = sorted({n for r in val for n in r.get("val_by_robots", {})}, key=int)
        for n, style in zip(counts, itertools.cycle(["--", ":", "-.", (0, (5, 1, 1, 1))])):  # learn.val_robots a list
            got = [(r["round"], r["val_by_robots"][n]["success_rate"]) for r in val if n in r.get("val_by_robots", {})]
            right.plot(*zip(*got), linestyle=style, marker="^", color="tab:green", ms=3, lw=1, label=f"SR at {n} robots")
        right.set_ylim(0, 1.02)
        right.set_xlabel("DAgger round")
        right.set_ylabel("GNN alone, unseen instances")
        right.set_xticks(rounds)
        right.legend(fontsize=7, loc="lower right")
        right.set_title("validation after each round", fontsize=9)
    ax.set_title(f"training loss, {len(rows)} rounds", fontsize=9)
    fig.tight_layout()
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=100)
    plt.close(fig)
    atomic_write_bytes(png, buf.getvalue())


