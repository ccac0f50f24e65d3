"""The paper's experiment (Koch et al. 2021, Figures 8-11): a baseline and a physics-trained model,
the same seed, data and epochs; the same latents sampled from each (as many as the test shapes);
both scored with MOI and Hover Penalty, reconstruction and generation metrics.

    run_experiment(config, out_dir) -> report dict

writes ``out_dir/{baseline,physics}/`` (each a run directory with ``samples/``, and with
``repair=True`` its samples repaired, ``jaxstruct.repair``, in ``repaired/``), ``report.json``,
``report.md`` and the figures it links (``*.png``).
"""

from __future__ import annotations

import dataclasses
import json
import os
from typing import Sequence

import numpy as np

MODELS = ("baseline", "physics")
REPORT_KEYS = ("hovering_samples", "n_samples", "median_moi", "median_moi_standing", "mean_moi", "mean_hover_penalty",
               "recon_chamfer", "coverage", "mmd", "train_seconds")
# with ``repair=True``, per model under "repaired": the repaired samples scored as the samples are
REPAIR_KEYS = ("feasible_samples", "repaired_samples", "hovering_samples", "median_moi", "mean_moi", "coverage", "mmd",
               "median_displacement", "max_displacement", "repair_seconds")
WORST_SHOWN = 4


def model_configs(config):
    """``{"baseline": physics off, "physics": physics on}``: the config with only
    ``physics.enabled`` changed (a physics config's weights, or the defaults 1.0, 1.0)."""
    off = dataclasses.replace(config, physics=dataclasses.replace(config.physics, enabled=False))
    on = dataclasses.replace(config, physics=dataclasses.replace(config.physics, enabled=True))
    return {"baseline": off, "physics": on}


def sample_physics(samples) -> dict:
    """MOI and Hover Penalty of each sample (float64 physics, ``jaxstruct.physics``), as lists, and
    the summary numbers (``physics_summary``)."""
    from jaxstruct import api

    return physics_summary(api.physics(list(samples)))


def physics_summary(scores) -> dict:
    """``sample_physics``'s lists and summary numbers from the samples' ``ShapeScore``s.

    A hovering part carries no force (the MOI is the grounded parts' equilibrium), so a model whose
    samples hover has a low MOI for that reason: ``median_moi_standing`` is the median over the
    samples with no hovering part (None where every sample hovers), the like-for-like figure."""
    from jaxstruct.geometry.interfaces import hovering_gap

    moi = np.array([s.moi for s in scores])
    hover = np.array([s.hover_penalty for s in scores])
    hovering = np.array([not s.grounded.all() for s in scores])
    gaps = [hovering_gap(s.boxes, s.grounded) for s in scores]
    return {"moi": moi.tolist(), "hover_penalty": hover.tolist(), "hovering": hovering.tolist(),
            "hovering_gap": gaps,
            "hovering_samples": int(hovering.sum()), "n_samples": len(scores),
            "median_moi": float(np.median(moi)),
            "median_moi_standing": float(np.median(moi[~hovering])) if (~hovering).any() else None,
            "mean_moi": float(np.mean(moi)),
            "mean_hover_penalty": float(np.mean(hover))}


def repair_samples(samples, tests) -> tuple[list, dict]:
    """Each sample repaired (``jaxstruct.repair``, its defaults) and the repaired set scored like
    the samples (MOI, HP, coverage and MMD on ``tests``): (repaired shapes, the scores with
    ``REPAIR_KEYS``: ``feasible_samples`` feasible after, ``repaired_samples`` of those infeasible
    before, the largest corner displacement's median over the samples repaired and its maximum over
    all; per-sample lists under ``feasible``, ``displacement``, ``iterations``)."""
    import time

    from jaxstruct import api
    from jaxstruct.eval.metrics import generation_scores

    results, start = [], time.perf_counter()
    for shape in samples:
        results.append(api.repair(shape))
    seconds = time.perf_counter() - start
    repaired = [r.shape for r in results]
    feasible = [bool(r.feasible) for r in results]
    changed = [r.iterations > 0 for r in results]
    displacement = [float(r.max_displacement) for r in results]
    fixed = [d for d, ok, moved in zip(displacement, feasible, changed) if ok and moved]
    gen = generation_scores(repaired, tests)
    physics = physics_summary([r.after for r in results])  # the repair's verdicts: the samples' physics
    scores = {"feasible_samples": sum(feasible), "repaired_samples": sum(ok and moved for ok, moved in zip(feasible, changed)),
              "hovering_samples": physics["hovering_samples"], "median_moi": physics["median_moi"],
              "mean_moi": physics["mean_moi"], "coverage": gen["coverage"], "mmd": gen["mmd"],
              "median_displacement": float(np.median(fixed)) if fixed else None,
              "max_displacement": max(displacement, default=0.0), "repair_seconds": seconds,
              "feasible": feasible, "displacement": displacement, "iterations": [int(r.iterations) for r in results],
              "moi": physics["moi"]}
    return repaired, scores


def score_model(run_dir: str, n_samples: int | None, seed: int, prior: str | None = None, repair: bool = False) -> dict:
    """Samples (written to ``run_dir/samples``) drawn with ``seed`` from ``prior`` (None: the
    run's ``sample.prior``), their physics, reconstruction and generation scores on the run's test
    split. ``n_samples`` None: as many as the test shapes. ``repair``: also the samples repaired
    (``repair_samples``, written to ``run_dir/repaired``), under "repaired"."""
    from jaxstruct import api
    from jaxstruct.cli.sample import write_shapes
    from jaxstruct.eval.metrics import generation_scores, mean_scores, reconstruction_scores
    from jaxstruct.train import input_pipeline as pipeline

    model = api.load_model(run_dir)
    data_dir = pipeline.prepare_data_dir(model.config.data, model.run_dir)
    _, tests = pipeline.load_split_trees(data_dir, model.config.data.test_split)
    n = len(tests) if n_samples is None else n_samples
    prior = prior or model.config.sample.prior
    samples = model.sample(n, seed=seed, prior=prior)
    write_shapes(os.path.join(run_dir, "samples"), [f"object-{i:04d}.json" for i in range(n)], samples)
    recon = mean_scores(reconstruction_scores(tests, model.reconstruct(tests)))
    gen = generation_scores(samples, tests)
    with open(os.path.join(run_dir, "summary.json"), encoding="utf-8") as f:
        train_seconds = float(json.load(f)["wall_s"]) + forked_seconds(run_dir)
    scores = {**sample_physics(samples), "recon_chamfer": recon["chamfer"], "coverage": gen["coverage"],
              "mmd": gen["mmd"], "train_seconds": train_seconds, "n_test": len(tests),
              "sample_prior": prior, "steps": model.step, "averaged": model.averaged}
    if repair:
        repaired, scores["repaired"] = repair_samples(samples, tests)
        write_shapes(os.path.join(run_dir, "repaired"), [f"object-{i:04d}.json" for i in range(n)], repaired)
    return scores


def physics_curves(run_dir: str) -> dict:
    """``{"step": [...], "moi": [...], "hover_penalty": [...]}``: the train rows' batch means."""
    import csv

    rows = []
    with open(os.path.join(run_dir, "metrics.csv"), newline="") as f:
        for row in csv.DictReader(f):
            if row["split"] == "train" and row.get("moi"):
                rows.append(row)
    return {"step": [int(r["step"]) for r in rows], "moi": [float(r["moi"]) for r in rows],
            "hover_penalty": [float(r["hover_penalty"]) for r in rows]}


def finished_run(run_dir: str, config) -> bool:
    """``run_dir`` holds a run of ``config`` (up to keys that do not change training) that has
    trained all its epochs: the experiment reuses it (and its summary's training time)."""
    from jaxstruct.train.config import load_config, training_differences

    try:
        with open(os.path.join(run_dir, "summary.json"), encoding="utf-8") as f:
            summary = json.load(f)
        saved = load_config(os.path.join(run_dir, "config.yaml"))
    except (OSError, ValueError):
        return False
    return not training_differences(saved, config) and summary.get("epochs_completed", 0) >= config.train.epochs


FORK_FILE = "forked_from.json"


def fork_from_baseline(baseline_dir: str, physics_dir: str, config) -> bool:
    """Start the physics run from the baseline's checkpoint at ``physics.start_step``, where
    there is one and the physics run has not begun: before that step the physics weight is zero,
    so the two runs are the same up to it (the same seed, data order and updates), and the
    physics run trains only the steps after it. The checkpoint and the metrics rows up to it are
    copied; ``FORK_FILE`` records the step and the baseline's training seconds to it (counted in
    the physics model's ``train_seconds``). Returns whether it forked."""
    import csv
    import shutil

    from jaxstruct.train import checkpoint as ckpt
    from jaxstruct.train.config import load_config, save_config, training_differences

    step = config.physics.start_step
    if step <= 0 or os.path.exists(os.path.join(physics_dir, "config.yaml")):
        return False
    found = dict(ckpt.list_checkpoints(baseline_dir)) if os.path.isdir(baseline_dir) else {}
    if step not in found:
        return False
    try:
        saved = load_config(os.path.join(baseline_dir, "config.yaml"))
    except (OSError, ValueError):
        return False
    if any(not key.startswith("physics.") for key in training_differences(saved, config)):
        return False
    rows = ckpt.read_metadata(found[step])["position"]["metrics_rows"]
    with open(os.path.join(baseline_dir, "metrics.csv"), newline="", encoding="utf-8") as f:
        reader = csv.reader(f)
        kept = [next(reader)] + [row for _, row in zip(range(rows), reader)]
    wall_column = kept[0].index("wall_s")
    baseline_seconds = float(kept[-1][wall_column]) if rows else 0.0
    # a fork interrupted before its config was written left no run: copy over it
    os.makedirs(os.path.join(physics_dir, "checkpoints"), exist_ok=True)
    shutil.copytree(found[step], os.path.join(physics_dir, "checkpoints", os.path.basename(found[step])),
                    dirs_exist_ok=True)
    with open(os.path.join(physics_dir, "metrics.csv"), "w", newline="", encoding="utf-8") as f:
        csv.writer(f).writerows(kept)
    save_config(config, os.path.join(physics_dir, "config.yaml"))
    with open(os.path.join(physics_dir, FORK_FILE), "w", encoding="utf-8") as f:
        json.dump({"run": os.path.abspath(baseline_dir), "step": step, "train_seconds": baseline_seconds}, f)
    return True


def forked_seconds(run_dir: str) -> float:
    """The baseline's training seconds a forked run started from (0 for a run of its own)."""
    try:
        with open(os.path.join(run_dir, FORK_FILE), encoding="utf-8") as f:
            return float(json.load(f)["train_seconds"])
    except OSError:
        return 0.0


def run_experiment(config, out_dir: str, n_samples: int | None = None, seed: int = 0, train=None,
                   repair: bool = False) -> dict:
    """Train (or resume) both models under ``out_dir`` and write the report; returns report.json's
    content. ``train``: the training function (``jaxstruct.train.loop.train``). ``repair``: each
    model's samples also repaired and scored (``repair_samples``; report.json's "repaired")."""
    if train is None:
        from jaxstruct.train.loop import train
    os.makedirs(out_dir, exist_ok=True)
    report = {"config": config.path, "seed": seed, "models": {}}
    for name, model_config in model_configs(config).items():
        run_dir = os.path.join(out_dir, name)
        if not finished_run(run_dir, model_config):
            if name == "physics":
                fork_from_baseline(os.path.join(out_dir, "baseline"), run_dir, model_config)
            train(model_config, run_dir, resume=os.path.exists(os.path.join(run_dir, "config.yaml")))
        report["models"][name] = score_model(run_dir, n_samples, seed, prior=config.sample.prior, repair=repair)
    report["physics_curves"] = physics_curves(os.path.join(out_dir, "physics"))
    figures = write_figures(out_dir, report)
    summary = {name: {k: m[k] for k in REPORT_KEYS} for name, m in report["models"].items()}
    for name, m in report["models"].items():
        if "repaired" in m:
            summary[name]["repaired"] = {k: m["repaired"][k] for k in REPAIR_KEYS}
    with open(os.path.join(out_dir, "report.json"), "w", encoding="utf-8") as f:
        json.dump({**summary, "details": report}, f, indent=1)
    with open(os.path.join(out_dir, "report.md"), "w", encoding="utf-8") as f:
        f.write(report_markdown(summary, report, figures))
    return {**summary, "details": report}


def write_figures(out_dir: str, report: dict) -> dict:
    """The histograms (Figure 9), the worst samples (10-11) and the physics losses (8) as PNGs."""
    from matplotlib.figure import Figure

    from jaxstruct.io import load_shape
    from jaxstruct.render import render_grid

    models = report["models"]
    fig = Figure(figsize=(9, 3.4), dpi=100)
    for k, (key, title) in enumerate((("moi", "MOI (log10, 0 at -20)"), ("hover_penalty", "Hover Penalty"))):
        ax = fig.add_subplot(1, 2, k + 1)
        values = {n: np.asarray(m[key]) for n, m in models.items()}
        if key == "moi":
            values = {n: np.log10(np.maximum(v, 1e-20)) for n, v in values.items()}
        bins = np.histogram_bin_edges(np.concatenate(list(values.values())), bins=20)
        for name, v in values.items():
            ax.hist(v, bins=bins, alpha=0.55, label=name)
        ax.set_title(title, fontsize=9)
        ax.set_ylabel("samples")
        ax.legend(fontsize=8)
    fig.tight_layout()
    paths = {"histograms": "histograms.png"}
    fig.savefig(os.path.join(out_dir, paths["histograms"]))

    rows, titles = [], []
    for name, m in models.items():
        worst = np.argsort(-np.asarray(m["moi"]) - np.asarray(m["hover_penalty"]))[:WORST_SHOWN]
        rows.append([load_shape(os.path.join(out_dir, name, "samples", f"object-{i:04d}.json")) for i in worst])
        titles.append(name)
    render_grid(os.path.join(out_dir, "worst_samples.png"), rows, row_titles=titles,
                column_titles=[f"worst {k + 1}" for k in range(WORST_SHOWN)])
    paths["worst"] = "worst_samples.png"

    curves = report["physics_curves"]
    if curves["step"]:
        fig = Figure(figsize=(6, 3.2), dpi=100)
        ax = fig.add_subplot(1, 1, 1)
        ax.semilogy(curves["step"], np.maximum(curves["moi"], 1e-20), label="MOI (batch mean)")
        ax.semilogy(curves["step"], np.maximum(curves["hover_penalty"], 1e-20), label="Hover Penalty")
        ax.set_xlabel("step")
        ax.legend(fontsize=8)
        ax.set_title("physics model: physics losses over training", fontsize=9)
        fig.tight_layout()
        fig.savefig(os.path.join(out_dir, "physics_losses.png"))
        paths["losses"] = "physics_losses.png"
    return paths


def format_value(value) -> str:
    """A report value as the report's tables print it: floats to 4 significant digits, None
    (``median_moi_standing`` where no sample stands) as "none"."""
    return f"{value:.4g}" if isinstance(value, float) else "none" if value is None else str(value)


def _parameters(models: dict, names: Sequence[str]) -> str:
    """Which parameters sampled each model: its average (``train.ema_decay``) or the trained ones."""
    kinds = ["the parameter average" if models[n].get("averaged") else "the trained parameters" for n in names]
    return kinds[0] if len(set(kinds)) == 1 else ", ".join(f"{n}: {k}" for n, k in zip(names, kinds))


def _table(corner: str, columns: dict, keys: Sequence[str]) -> list[str]:
    """A markdown table's lines: a row per key, a column per model ({name: {key: value}})."""
    lines = [f"|{' ' + corner if corner else ''} | " + " | ".join(columns) + " |", "|---|" + "---|" * len(columns)]
    return lines + [f"| {key} | " + " | ".join(format_value(c[key]) for c in columns.values()) + " |" for key in keys]


def text_table(columns: dict, keys: Sequence[str], width: int = 0) -> list[str]:
    """The table ``_table`` makes, as aligned text lines (what the CLI prints): a header of the
    model names, then a row per key; the key column at least ``width`` wide."""
    width = max(width, *map(len, keys))
    return [f"{'':{width}}  " + " ".join(f"{name:>12}" for name in columns)] + [
        f"{key:{width}}  " + " ".join(f"{format_value(c[key]):>12}" for c in columns.values()) for key in keys]


def report_markdown(summary: dict, report: dict, figures: dict) -> str:
    names: Sequence[str] = list(summary)
    lines = ["# Physics experiment: baseline vs MOI + Hover Penalty in the loss", "",
             f"Config `{report['config']}`, sample seed {report['seed']}; samples: as many as the "
             f"{report['models'][names[0]]['n_test']} test shapes, from each model's "
             f"`sample.prior` ({', '.join(report['models'][n]['sample_prior'] for n in names)}), "
             f"with {_parameters(report['models'], names)}.", "",
             *_table("", {n: summary[n] for n in names}, REPORT_KEYS)]
    if all("repaired" in summary[n] for n in names):
        lines += ["", "Each sample repaired (`jaxstruct repair`, its defaults: feasible = exact MOI <= 1e-9 and "
                  "nothing hovering; displacement = the largest distance a box corner moved):", "",
                  *_table("repaired", {n: summary[n]["repaired"] for n in names}, REPAIR_KEYS)]
    lines += ["", f"![MOI and Hover Penalty histograms]({figures['histograms']})", "",
              f"![The worst samples of each model]({figures['worst']})", ""]
    if "losses" in figures:
        lines += [f"![Physics losses over training]({figures['losses']})", ""]
    return "\n".join(lines)
