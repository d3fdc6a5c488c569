"""report.md of `eval-maskrg`: one markdown section per aspect, every number taken from the
metrics dict (so report.md and metrics.json cannot disagree)."""

from __future__ import annotations

import json
from collections.abc import Sequence

from maskrg import cocoeval
from maskrg.eval_coco import IOU_TYPES, REFERENCE_BACKEND
from maskrg.eval_figures import OVERLAY_IOU
from maskrg.matching import MAX_DETS
from maskrg.overlay import FALSE_POSITIVE_SCORE
from maskrg.recall import iou_key


def fmt_stat(value: float | None) -> str:
    """A COCO stat as the report prints it: -1 (no GT in that area range) and None are n/a."""
    if value is None or value < 0:
        return "n/a"
    return f"{value:.3f}"


def _table(header: Sequence[str], rows: Sequence[Sequence[str]]) -> list[str]:
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    return lines + ["| " + " | ".join(str(c) for c in row) + " |" for row in rows]


def _coco_table(coco: dict, iou_type: str) -> list[str]:
    a, b = cocoeval.BACKENDS
    section = coco[iou_type]
    rows = [
        (
            name,
            fmt_stat(section[a][name]),
            fmt_stat(section[b][name]),
            f"{abs(section[a][name] - section[b][name]):.1e}",
        )
        for name in cocoeval.STAT_NAMES
    ]
    seconds = f"{a} {section['seconds'][a]:.3f} s, {b} {section['seconds'][b]:.3f} s"
    return [*_table(("stat", a, b, "diff"), rows), "", f"Evaluation time: {seconds}."]


def _recall_table(rows: Sequence[dict], key_name: str, ious: Sequence[float]) -> list[str]:
    header = (key_name, "GT", *(f"recall@{iou_key(t)}" for t in ious))
    body = [(r["key"], r["n_gt"], *(fmt_stat(r["recall"][iou_key(t)]) for t in ious)) for r in rows]
    return _table(header, body)


def _ms(value: float | None) -> str:
    return "n/a" if value is None else f"{value:.1f}"


def _summary(m: dict) -> list[str]:
    ref = REFERENCE_BACKEND
    segm, bbox = m["coco"]["segm"][ref], m["coco"]["bbox"][ref]
    inf = m["inference_ms"]
    speed = (
        f"{_ms(inf['mean'])} ms per image (median {_ms(inf['median'])}, p95 {_ms(inf['p95'])}; "
        f"{inf['device']}, {inf['precision']})"
        if inf
        else "not measured (predictions were given, not made here)"
    )
    overall = m["recall"]["overall"]
    recall = ", ".join(f"{fmt_stat(v)} at IoU {k}" for k, v in overall["recall"].items())
    return [
        f"- dataset: {m['dataset']['name']} ({m['split']} split), {m['n_images']} images, "
        f"{m['n_gt']} objects",
        f"- segm: AP {fmt_stat(segm['AP'])}, AR {fmt_stat(segm['AR100'])} ({ref})",
        f"- bbox: AP {fmt_stat(bbox['AP'])}, AR {fmt_stat(bbox['AR100'])} ({ref})",
        f"- recall: {recall}",
        f"- speed: {speed}",
    ]


def _agreement_lines(agree: dict) -> list[str]:
    a, b = cocoeval.BACKENDS
    diffs = ", ".join(f"{t} {agree[t]:.1e}" for t in IOU_TYPES)
    if agree["agree"]:
        return [
            f"**yes**: {a} and {b} agree within {agree['tolerance']:g} (max difference: {diffs})."
        ]
    return [
        f"**no**: {a} and {b} differ by more than {agree['tolerance']:g} (max difference: {diffs}). "
        "The summary quotes pycocotools; compare the tables above before trusting either."
    ]


def _overlay_lines(overlays: dict[str, list[dict]], t: float) -> list[str]:
    lines = [
        f"Ranked by recall at IoU {t:g}, ties broken by the mean IoU of the matched objects. "
        f"Colours: matched detections; red: missed objects; yellow outline: false positives "
        f"(IoU {OVERLAY_IOU:g}, score >= {FALSE_POSITIVE_SCORE:g})."
    ]
    for kind in ("best", "worst"):
        lines += ["", f"### {kind.capitalize()}", ""]
        if not overlays[kind]:
            lines.append("none (too few images with ground truth)")
        for o in overlays[kind]:
            lines += [
                f"{kind} {o['rank']}: image {o['image_id']}, recall {fmt_stat(o['recall'])}, "
                f"mean IoU {o['mean_iou']:.3f}, {o['n_gt']} objects",
                "",
                f"![{kind} {o['rank']}]({o['file']})",
                "",
            ]
    return lines


def _inference_lines(inf: dict | None) -> list[str]:
    if not inf:
        return ["Not measured: the predictions were given, not made here."]
    rows = [(k, _ms(inf[k])) for k in ("mean", "median", "p95", "max")]
    rows += [("images timed", inf["n"]), ("warm-up (excluded)", _ms(inf.get("warmup_ms")))]
    rows += [(k, inf[k]) for k in ("device", "precision", "threads", "score_threshold")]
    # The mask rule (maskrg.masks); reports written before it record only the cut.
    keys = ("mask_probability", "disjoint_masks", "foreground_min_height_m")
    rows += [(k, inf[k]) for k in keys if k in inf]
    return [
        "One image at a time, wall time in ms (CUDA synchronised), the masks' rule included.",
        "",
        *_table(("", "value"), rows),
    ]


def _model_lines(m: dict) -> list[str]:
    meta = m["checkpoint_meta"]
    if not meta:
        return ["No checkpoint: the predictions were given directly."]
    return [
        f"- checkpoint: `{m['checkpoint']}`",
        f"- epoch {meta.get('epoch')}, iteration {meta.get('iteration')}",
        f"- best: {json.dumps(meta.get('best'))}",
        f"- trained on: {json.dumps(meta.get('trained_on'))}",
        "",
        *_table(
            ("model config", "value"), [(k, v) for k, v in (meta.get("model_config") or {}).items()]
        ),
    ]


def _ceiling_lines(c: dict | None) -> list[str]:
    if c is None:
        return ["Not measured: no layouts were given (the `layouts` stage makes them)."]
    lines = [
        f"Eq. 1's M of {c['heaps']} heaps whose {c['objects']} objects lie apart on the table "
        f"({c['layouts']} singulated layouts): the best score a pushing policy can reach with "
        "this scorer. A success threshold above it cannot be won by pushing.",
        "",
        *_table(
            ["condition", "mean M", "min M", "> 0.85", "> 0.90", "> success", "most missed types"],
            [
                [
                    x["name"],
                    f"{x['mean_M']:.3f}",
                    f"{x['min_M']:.3f}",
                    f"{x['share_above']['0.85']:.0%}",
                    f"{x['share_above']['0.90']:.0%}",
                    f"{x['share_above_success']:.0%}",
                    _most_missed(x["missed_by_type"]),
                ]
                for x in c["conditions"]
            ],
        ),
    ]
    return lines


def _most_missed(by_type: dict[str, dict], shown: int = 3) -> str:
    worst = [(n, v) for n, v in by_type.items() if v["missed"]][:shown]
    if not worst:
        return "none"
    return ", ".join(f"{n} {v['missed']}/{v['objects']}" for n, v in worst)


def build_report(m: dict, overlays: dict[str, list[dict]]) -> str:
    """report.md: one section per aspect, numbers from the metrics dict only."""
    ious = m["settings"]["recall_ious"]
    rec = m["recall"]
    sections: list[tuple[str, list[str]]] = [
        ("Summary", _summary(m)),
        ("COCO segm", _coco_table(m["coco"], "segm")),
        ("COCO bbox", _coco_table(m["coco"], "bbox")),
        ("Backends agree", _agreement_lines(m["agreement"])),
        (
            "Recall by object type",
            [
                *_recall_table([rec["overall"], *rec["by_type"]], "object type", ious),
                "",
                "![recall by object type](recall_by_type.png)",
            ],
        ),
        (
            "Recall by visible fraction",
            _recall_table(rec["by_visible_fraction"], "visible fraction", ious),
        ),
        (
            "Recall by objects per scene",
            _recall_table(rec["by_objects_per_scene"], "objects in scene", ious),
        ),
        (
            "Precision-recall",
            [
                "Interpolated COCO precision (area all, 100 detections).",
                "",
                "![precision-recall](pr_curve.png)",
            ],
        ),
        ("M ceiling (singulated layouts)", _ceiling_lines(m.get("m_ceiling"))),
        ("Best and worst scenes", _overlay_lines(overlays, m["ranking_iou"])),
        ("Inference time", _inference_lines(m["inference_ms"])),
        ("Model", _model_lines(m)),
    ]
    lines = [f"# Mask-RG evaluation: {m['dataset']['name']} ({m['split']})", ""]
    lines.append(
        f"Recall counts detections with score >= {m['settings']['recall_confidence']:g}, "
        f"at most {MAX_DETS} per image, matched one-to-one as COCO does."
    )
    for heading, body in sections:
        lines += ["", f"## {heading}", "", *body]
    return "\n".join(lines) + "\n"
