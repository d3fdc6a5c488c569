"""Table I benchmark report: the Markdown / JSON table beside the paper's figures, the per-push
curves of Figs. 5 and 6, and the qualitative strip of Fig. 4.

Everything takes the dict of `pushdqn.metrics.summarize`, so a report can be redrawn from a saved
summary without rerunning any episode. Files are written atomically (`common.files`) so an
interrupted run never leaves a half-written table or figure.
"""

from __future__ import annotations

import json
import textwrap
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from matplotlib.ticker import MaxNLocator

from common.figures import save_figure, subplots
from common.files import write_text_atomic
from pushdqn.config import CONDITIONS
from pushdqn.eval_config import parse_cell

# The paper's Table I (average pushes per episode, success %), every cell it ran; M1 was trained
# at Condition 1, M2 at Condition 3 (design.md, section 10).
_PAPER = {
    "task1:1": ((27.83, 30.0), (26.55, 31.0), (15.48, 91.3), (13.37, 95.0)),
    "task1:2": ((29.48, 6.5), (29.85, 4.9), (25.57, 52.4), (23.5, 75.0)),
    "task1:3": ((30.0, 0.0), (30.0, 0.0), (28.88, 16.7), (27.77, 37.2)),
    "task2:2": ((15.83, 85.7), (15.6, 85.0), (11.02, 96.2), (9.33, 96.8)),
}
PAPER_TABLE1: dict[str, list[dict]] = {
    cell: [
        {"method": method, "success_pct": success, "avg_pushes": pushes}
        for method, (pushes, success) in zip(
            ("Heuristic", "VPG", "Push-to-See M1", "Push-to-See M2"), figures, strict=True
        )
    ]
    for cell, figures in _PAPER.items()
}

DASH = "—"


def cell_caption(cell: str) -> str:
    task, condition = parse_cell(cell)
    mask_t, success_t = CONDITIONS[condition]
    return (
        f"Task {task}, Condition {condition} (mask threshold {mask_t:.2f}, success {success_t:.2f})"
    )


def cell_slug(cell: str) -> str:
    """ "task1:2" -> "task1_cond2" (file names: no ':' on every file system)."""
    parse_cell(cell)
    return cell.replace(":", "_cond")


def _fmt(value: float | None, digits: int = 1) -> str:
    return DASH if value is None else f"{value:.{digits}f}"


def _md_escape(text: str) -> str:
    return str(text).replace("|", "\\|")


def table_rows(summary: dict) -> dict[str, list[dict]]:
    """Our rows per cell (percentages for success, to line up with the paper's figures)."""
    rows: dict[str, list[dict]] = {}
    for cell, by_policy in summary["cells"].items():
        rows[cell] = [
            {
                "policy": policy,
                "method": s["policy_label"],
                "avg_pushes": s["avg_pushes"],
                "avg_pushes_ci95": list(s["avg_pushes_ci95"]),
                "success_pct": 100.0 * s["success_rate"],
                "success_ci95_pct": [100.0 * b for b in s["success_ci95"]],
                "successes": s["successes"],
                "n_episodes": s["n_episodes"],
                "n_distinct": s["n_distinct"],
                "max_pushes": s["max_pushes"],
                "final_mar85": s["mar85"]["mean"][-1],
                "final_false_negatives": s["false_negatives"]["mean"][-1],
            }
            for policy, s in by_policy.items()
        ]
    return rows


def render_table_md(summary: dict) -> str:
    """Markdown laid out like the paper's Table I: one section per cell, our policies first and
    the paper's known rows below them, marked "(paper)". Deterministic (no dates, no run paths),
    so two reports of the same summary diff clean."""
    lines = [
        "# Table I: pushing benchmark",
        "",
        "Average actions: a failure counts the whole push budget. 95 % CI: Wilson interval of "
        "the success rate; the sample size is the number of distinct samples (an episode of a "
        "stochastic policy, a heap of a deterministic one). mAR@.85 and FN: mean recall at IoU "
        "0.85 and false negatives after the last push, carried forward after a success.",
    ]
    for cell, rows in table_rows(summary).items():
        lines += [
            "",
            f"## {cell_caption(cell)}",
            "",
            "| Method | Average actions | Success % | 95 % CI | mAR@.85 | FN | Episodes (distinct) |",
            "|---|---:|---:|---:|---:|---:|---:|",
        ]
        for row in rows:
            lo, hi = row["success_ci95_pct"]
            lines.append(
                f"| {_md_escape(row['method'])} | {_fmt(row['avg_pushes'])} "
                f"| {_fmt(row['success_pct'])} | [{lo:.1f}, {hi:.1f}] "
                f"| {row['final_mar85']:.3f} | {row['final_false_negatives']:.1f} "
                f"| {row['n_episodes']} ({row['n_distinct']}) |"
            )
        for row in PAPER_TABLE1.get(cell, []):
            lines.append(
                f"| {row['method']} (paper) | {_fmt(row['avg_pushes'], 2)} "
                f"| {_fmt(row['success_pct'])} | {DASH} | {DASH} | {DASH} | {DASH} |"
            )
        if cell not in PAPER_TABLE1:
            lines += ["", "The paper did not run this cell."]
        lines += _ceiling_lines(summary.get("ceilings", {}).get(cell))
        lines += _sweep_lines(summary["cells"][cell])
    return "\n".join(lines) + "\n"


def _ceiling_lines(ceiling: dict | None, most_missed: int = 4) -> list[str]:
    """The cell's M ceiling (pushdqn.eval_ceiling) as one paragraph."""
    if not ceiling:
        return []
    shares = ", ".join(f"{100 * v:.0f} % above {t}" for t, v in ceiling["share_above"].items())
    missed = [
        f"{name} {m['missed']}/{m['objects']}"
        for name, m in ceiling["missed_by_type"].items()
        if m["missed"]
    ][:most_missed]
    return [
        "",
        f"M ceiling (the best a policy can hope for with this scorer, estimated): the cell's "
        f"{ceiling['heaps']} heaps laid out apart ({ceiling['layouts']} layouts) score mean M "
        f"{ceiling['mean_M']:.3f}, least {ceiling['min_M']:.3f}; {shares}, "
        f"{100 * ceiling['share_above_success']:.0f} % above the success threshold. "
        + (
            f"Objects lying alone missed most often: {', '.join(missed)}."
            if missed
            else "No object lying alone was missed."
        ),
    ]


def _sweep_lines(by_policy: dict) -> list[str]:
    """Success % at lower thresholds, from the same episodes (metrics.threshold_sweep)."""
    sweeps = {s["policy_label"]: s["sweep"] for s in by_policy.values() if "sweep" in s}
    if not sweeps:
        return []
    thresholds = [row["threshold"] for row in next(iter(sweeps.values()))]
    lines = [
        "",
        "Success % had each episode stopped at the first push with M above a lower threshold "
        "(the same episodes, exact: no policy sees the threshold); the last column is the "
        "condition's own:",
        "",
        "| Method | " + " | ".join(f"M > {t:.2f}" for t in thresholds) + " |",
        "|---|" + "---:|" * len(thresholds),
    ]
    for label, rows in sweeps.items():
        cells = [f"{100 * r['success_rate']:.1f}" for r in rows]
        lines.append(f"| {_md_escape(label)} | " + " | ".join(cells) + " |")
    return lines


def write_table(summary: dict, out_dir: Path) -> None:
    """table1.md (render_table_md) and table1.json ({"ours": rows per cell, "paper": ...})."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    write_text_atomic(out_dir / "table1.md", render_table_md(summary))
    payload = {
        "ours": table_rows(summary),
        "ceilings": summary.get("ceilings", {}),
        "paper": PAPER_TABLE1,
    }
    write_text_atomic(out_dir / "table1.json", json.dumps(payload, indent=2) + "\n")


def _plot_curve(by_policy: dict, cell: str, curve: str, ylabel: str, path: Path) -> None:
    fig, ax = subplots(figsize=(7, 4))
    for s in by_policy.values():
        mean = np.asarray(s[curve]["mean"])
        ci = np.asarray(s[curve]["ci95"])
        x = np.arange(mean.size)
        (line,) = ax.plot(x, mean, lw=2, label=s["policy_label"])
        ax.fill_between(x, ci[:, 0], ci[:, 1], color=line.get_color(), alpha=0.2, lw=0)
    ax.set(
        xlabel="push",
        ylabel=ylabel,
        title=f"{cell_caption(cell)}\n{ylabel} after each push (carried forward after success)",
    )
    if curve == "mar85":
        ax.set_ylim(0, 1.05)
    else:
        ax.set_ylim(bottom=0)
    ax.xaxis.set_major_locator(MaxNLocator(integer=True))  # pushes are whole numbers
    ax.legend(fontsize=8)
    ax.grid(alpha=0.3)
    save_figure(fig, path)


def _plot_sweep(by_policy: dict, cell: str, path: Path) -> None:
    fig, ax = subplots(figsize=(7, 4))
    for s in by_policy.values():
        rows = s["sweep"]
        t = np.array([r["threshold"] for r in rows])
        rate = np.array([r["success_rate"] for r in rows])
        ci = np.array([r["success_ci95"] for r in rows])
        ax.errorbar(
            t,
            100 * rate,
            yerr=100 * np.abs(ci.T - rate),
            marker="o",
            capsize=3,
            label=s["policy_label"],
        )
    ax.set(
        xlabel="success threshold on M",
        ylabel="success % (95 % Wilson interval)",
        ylim=(-2, 102),
        title=f"{cell_caption(cell)}\nsuccess had episodes stopped at a lower threshold",
    )
    ax.legend(fontsize=8)
    ax.grid(alpha=0.3)
    save_figure(fig, path)


def plot_curves(summary: dict, out_dir: Path) -> list[Path]:
    """Per cell: fig5_<cell>.png (mAR@.85 per push) and fig6_<cell>.png (false negatives per
    push), one line per policy with its shaded 95 % band, and sweep_<cell>.png (success rate
    at lower thresholds) when the records carry their success threshold. Returns the paths."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    written = []
    for cell, by_policy in summary["cells"].items():
        slug = cell_slug(cell)
        for fig_no, curve, ylabel in (
            (5, "mar85", "mAR@.85"),
            (6, "false_negatives", "false negatives"),
        ):
            path = out_dir / f"fig{fig_no}_{slug}.png"
            _plot_curve(by_policy, cell, curve, ylabel, path)
            written.append(path)
        if all("sweep" in s for s in by_policy.values()):
            path = out_dir / f"sweep_{slug}.png"
            _plot_sweep(by_policy, cell, path)
            written.append(path)
    return written


# eq=False: dataclass equality would compare the image arrays elementwise, which has no single
# truth value; frames are compared by identity (and stay hashable).
@dataclass(frozen=True, eq=False)
class StripFrame:
    """One frame of the qualitative strip: the scene after `push` pushes."""

    push: int
    image: np.ndarray  # H x W x 3 uint8
    score: float
    n_false_neg: int

    def __post_init__(self) -> None:
        img = self.image
        if img.ndim != 3 or img.shape[2] != 3 or img.dtype != np.uint8:
            raise ValueError(f"image must be H x W x 3 uint8, got {img.shape} {img.dtype}")


def plot_strip(rows: list[tuple[str, list[StripFrame]]], path: Path, title: str) -> None:
    """The paper's Fig. 4: one row per policy (label on the left), one column per frame, each
    titled with its push, score M and false negatives. Rows may have different numbers of
    frames (a policy that succeeds early has fewer); the missing cells stay blank."""
    if not rows:
        raise ValueError("no rows to plot")
    n_cols = max(1, max(len(frames) for _, frames in rows))
    # Long labels (a Push-DQN row names its condition, iterations and run) are wrapped to the
    # row's height, and the figure widened on the left for their lines.
    labels = [textwrap.fill(label, 24) for label, _ in rows]
    label_lines = max(label.count("\n") + 1 for label in labels)
    height_in = 2.4 * len(rows)
    fig, axes = subplots(
        len(rows),
        n_cols,
        figsize=(2.2 * n_cols + 0.4 + 0.16 * label_lines, height_in),
        squeeze=False,
    )
    # matplotlib's default top margin is a fraction of the height (12 %), which leaves inches of
    # blank space under the title of a tall strip: keep a fixed 0.7 in for the title instead.
    fig.subplots_adjust(top=1.0 - 0.7 / height_in)
    for axes_row, label, (_, frames) in zip(axes, labels, rows, strict=True):
        for j, ax in enumerate(axes_row):
            ax.set_xticks([])
            ax.set_yticks([])
            if j < len(frames):
                f = frames[j]
                ax.imshow(f.image)
                ax.set_title(f"push {f.push}: M={f.score:.2f}, FN={f.n_false_neg}", fontsize=8)
            else:
                ax.axis("off")
        # Text in axes coordinates rather than ylabel: it shows even when the row's first axes
        # is blank (a row with no frames).
        axes_row[0].text(
            -0.06,
            0.5,
            label,
            transform=axes_row[0].transAxes,
            rotation=90,
            ha="right",
            va="center",
            fontsize=8,
        )
    fig.suptitle(title)
    save_figure(fig, path)
