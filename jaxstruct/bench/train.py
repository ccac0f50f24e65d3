"""``jaxstruct bench train``: the jitted StructureNet train step on synthetic chairs.

Measures the compile time (first call), cold and warm, and the steady-state steps/s and shapes/s of
``make_train_step`` for the default model (feature/hidden 256, batch 32) on procedural chairs
chosen to resemble the released PartNet example (13 nodes, 40 sibling edges: a four-leg base
whose legs carry all three symmetry types). The PyTorch baseline is a recorded figure: the
original StructureNet ``train_box.py`` (2 CPU threads, its own per-shape recursion) measured
on this machine at 3.0 shapes/s; it is not re-measured in the run.

Cold and warm compiles use JAX's persistent compilation cache in a fresh temporary directory
(never the user's cache, so cold is cold whatever ran before): the first call compiles and
writes the cache (``compile_cold_s``, also reported as ``compile_s``); then JAX's in-memory
caches are cleared and the next call traces again and loads the executable from the cache
(``compile_warm_s``: what the first step costs in a second run of a command).

``--malloc`` runs the benchmark again in two child processes, without and then with glibc's
malloc tuning (``jaxstruct.machine.keep_large_blocks``, which cannot be undone in a process).
"""

from __future__ import annotations

import json
import os
import tempfile
import time

from jaxstruct.machine import describe as describe_machine

PYTORCH_SHAPES_PER_S = 3.0      # recorded: StructureNet train_box.py on this machine (not measured in-run)
TARGET_SHAPES_PER_S = 90.0      # the goal, 30x the baseline
REFERENCE_NODES, REFERENCE_EDGES = 13, 40
TARGET_PHYSICS_OVERHEAD = 1.3   # step with MOI + HP over step without (issue: the paper's 9x for 1/8 of a batch)


def add_arguments(parser) -> None:
    parser.add_argument("--physics", action="store_true",
                        help="also time the step with MOI + Hover Penalty in the loss: the overhead and its split")
    parser.add_argument("--decoding", default="teacher_forced", choices=("teacher_forced", "posterior", "prior", "both"),
                        help="--physics: which leaf boxes the physics scores (default teacher_forced, as physics.decoding)")
    parser.add_argument("--decode-caps", default="data", choices=("data", "model"),
                        help="--physics: the free decodings' caps, as physics.decode_caps (default data)")
    parser.add_argument("--solver-start", default="interior_point", choices=("interior_point", "smoothing"),
                        help="--physics: where the batched MOI solve starts Newton, as physics.solver_start "
                             "(default interior_point)")
    parser.add_argument("--pretrain-steps", type=int, default=150,
                        help="--physics: baseline steps before timing, so the boxes look like chairs (default 150)")
    parser.add_argument("--backward", action="store_true",
                        help="also time the step with model.box_points_backward=matmul against autodiff's, "
                             "interleaved on one state (the ratio, and how far their updates differ)")
    parser.add_argument("--malloc", action="store_true",
                        help="also time the step with and without glibc's malloc tuning (jaxstruct.machine), "
                             "in two child processes one after the other, and print the ratio")
    parser.add_argument("--steps", type=int, default=10, help="timed steps after compilation (default 10)")
    parser.add_argument("--batch-size", type=int, default=32, help="shapes per step (default 32)")
    parser.add_argument("--feature-size", type=int, default=256, help="feature and hidden size (default 256)")
    parser.add_argument("--distinct", type=int, default=8, help="distinct chairs in the batch (default 8)")
    parser.add_argument("--seed", type=int, default=0, help="chair generator seed (default 0)")


def _edge_count(tree) -> int:
    from jaxstruct.shape import iter_nodes

    return sum(len(n.edges) for _, n in iter_nodes(tree))


def pick_chairs(n_distinct: int, seed: int, max_tries: int = 3000) -> list:
    """Procedural chairs closest to the reference size (13 nodes, 40 edges), by relative
    distance in node and edge count, taking the best of up to ``max_tries`` candidates
    (stopping early once ``n_distinct`` chairs have at most 16 nodes and at least 30 edges)."""
    from jaxstruct.data.synth import generate_chair, shape_rng
    from jaxstruct.shape import count_nodes

    scored = []
    close = 0
    for i in range(max_tries):
        tree = generate_chair(shape_rng(seed, i))
        nodes, edges = count_nodes(tree), _edge_count(tree)
        scored.append((abs(nodes - REFERENCE_NODES) / REFERENCE_NODES + abs(edges - REFERENCE_EDGES) / REFERENCE_EDGES,
                       i, tree))
        close += nodes <= 16 and edges >= 30
        if close >= n_distinct:
            break
    scored.sort(key=lambda s: s[:2])
    return [tree for _, _, tree in scored[:n_distinct]]


def bench_batch(batch_size: int, feature_size: int, distinct: int, seed: int):
    """``(chairs, model config, spec, batch)``: ``distinct`` reference-like chairs repeated to a
    float32 batch of ``batch_size``, and the default model at ``feature_size``."""
    from jaxstruct.data.batch import TreeSpec, fit_spec, trees_to_batch
    from jaxstruct.data.semantics import load_semantics
    from jaxstruct.model.config import ModelConfig
    from jaxstruct.train.physics_loss import as_model_batch

    chairs = pick_chairs(distinct, seed)
    trees = [chairs[i % len(chairs)] for i in range(batch_size)]
    sem = load_semantics()
    config = ModelConfig(feature_size=feature_size, hidden_size=feature_size, n_semantics=sem.n_semantics)
    spec = fit_spec(trees, TreeSpec(max_children=config.max_children, n_semantics=sem.n_semantics))
    return chairs, config, spec, as_model_batch(trees_to_batch(trees, spec, sem))


def measure(batch_size: int = 32, feature_size: int = 256, steps: int = 10, distinct: int = 8,
            seed: int = 0, backward: bool = False) -> dict:
    """The benchmark's figures as a dict (see the module docstring); with ``backward``, under
    "backward" too: ``compare_backwards``' figures on the state the timed steps reached."""
    import jax
    import numpy as np

    from jaxstruct.compile_cache import compile_cache_at
    from jaxstruct.shape import count_nodes
    from jaxstruct.train.step import init_train_state, make_optimizer, make_train_step

    chairs, config, spec, batch = bench_batch(batch_size, feature_size, distinct, seed)
    optimizer = make_optimizer()
    state = init_train_state(jax.random.key(0), config, optimizer)
    train_step = make_train_step(config, optimizer)

    with tempfile.TemporaryDirectory(prefix="jaxstruct-bench-cache-") as cache_dir, compile_cache_at(cache_dir):
        jax.clear_caches()  # nothing compiled earlier in this process is reused
        state, metrics, compile_cold_s = _first_call(train_step, state, batch)
        jax.clear_caches()  # forget the compiled step in memory; the persistent cache keeps it
        state, metrics, compile_warm_s = _first_call(train_step, state, batch)
    state, metrics, step_s = _steady(train_step, state, batch, steps)
    shapes_per_s = batch_size / step_s
    device = jax.devices()[0]
    return {
        "benchmark": "train_step",
        "device": f"{device.platform}:{getattr(device, 'device_kind', '')}",
        "cpu_count": os.cpu_count(), "machine": describe_machine(),
        "batch_size": batch_size, "feature_size": feature_size, "timed_steps": steps,
        "distinct_chairs": len(chairs),
        "mean_nodes": float(np.mean([count_nodes(t) for t in chairs])),
        "mean_edges": float(np.mean([_edge_count(t) for t in chairs])),
        "spec": spec._asdict(),
        "compile_s": compile_cold_s, "compile_cold_s": compile_cold_s, "compile_warm_s": compile_warm_s,
        "step_s": step_s, "steps_per_s": 1.0 / step_s, "shapes_per_s": shapes_per_s,
        "baseline_shapes_per_s": PYTORCH_SHAPES_PER_S,
        "baseline": "recorded figure (PyTorch StructureNet train_box.py on this machine), not measured in-run",
        "speedup": shapes_per_s / PYTORCH_SHAPES_PER_S,
        "target_shapes_per_s": TARGET_SHAPES_PER_S,
        "meets_target": shapes_per_s >= TARGET_SHAPES_PER_S,
        "final_loss": float(metrics["total"]),
        **({"backward": compare_backwards(train_step, config, optimizer, state, batch, steps)} if backward else {}),
    }


def compare_backwards(train_step, config, optimizer, state, batch, rounds: int) -> dict:
    """The train step with ``box_points``' two backward passes (``model.box_points_backward``),
    from one state and batch (``train_step``: ``config``'s step, autodiff's, compiled already):
    each one's median step seconds over ``rounds`` interleaved calls (``_median_times``), their
    ratio (``speedup``: autodiff's over matmul's), matmul's compile seconds, and the largest
    difference between the two steps' new parameters relative to the largest update (float
    rounding: the two differ only in the gradient's arithmetic)."""
    import dataclasses

    import numpy as np
    from jax.flatten_util import ravel_pytree

    from jaxstruct.train.step import make_train_step

    if config.box_points_backward != "autodiff":
        raise ValueError("compare_backwards: config must be autodiff's (its step is the baseline)")
    step = {"autodiff": train_step,
            "matmul": make_train_step(dataclasses.replace(config, box_points_backward="matmul"), optimizer)}
    new, _, matmul_compile_s = _first_call(step["matmul"], state, batch)
    params = {"before": state.params, "matmul": new.params, "autodiff": step["autodiff"](state, batch)[0].params}
    flat = {name: np.asarray(ravel_pytree(p)[0]) for name, p in params.items()}
    update = np.max(np.abs(flat["autodiff"] - flat["before"]))
    times = _median_times({name: (lambda f=f: f(state, batch)) for name, f in step.items()}, rounds)
    return {"step_s": times, "speedup": times["autodiff"] / times["matmul"], "matmul_compile_s": matmul_compile_s,
            "rounds": rounds,
            "update_difference": float(np.max(np.abs(flat["matmul"] - flat["autodiff"])) / max(update, 1e-30))}


def compare_malloc(bench_args: list[str]) -> dict:
    """The benchmark run as ``jaxstruct bench train --json BENCH_ARGS`` in a child process without
    glibc's malloc tuning (``JAXSTRUCT_NO_MALLOC_TUNING=1``) and then in one with it (the tuning
    acts on a whole process and cannot be undone, so one process cannot time both):
    ``{"runs": {"without"|"with": {"step_s", "malloc_keeps_large_blocks", "minor_faults",
    "system_s"}}, "speedup"}``, the faults and kernel seconds of each whole child (compiles
    included), ``speedup`` the step time without over with."""
    import resource
    import subprocess
    import sys

    from jaxstruct.machine import ENV_NO_MALLOC_TUNING

    child = "import sys; from jaxstruct.cli import main; sys.exit(main(sys.argv[1:]))"
    runs = {}
    for name, off in (("without", True), ("with", False)):
        env = {k: v for k, v in os.environ.items() if k != ENV_NO_MALLOC_TUNING}
        if off:
            env[ENV_NO_MALLOC_TUNING] = "1"
        before = resource.getrusage(resource.RUSAGE_CHILDREN)
        proc = subprocess.run([sys.executable, "-c", child, "bench", "train", "--json", *bench_args],
                              env=env, capture_output=True, text=True)
        after = resource.getrusage(resource.RUSAGE_CHILDREN)
        if proc.returncode != 0:
            raise RuntimeError(f"bench train {name} the malloc tuning exited {proc.returncode}: "
                               f"{proc.stderr.strip().splitlines()[-1:]}")
        result = json.loads(proc.stdout.strip().splitlines()[-1])
        runs[name] = {"step_s": result["step_s"],
                      "malloc_keeps_large_blocks": result["machine"]["malloc_keeps_large_blocks"],
                      "minor_faults": after.ru_minflt - before.ru_minflt, "system_s": after.ru_stime - before.ru_stime}
    return {"runs": runs, "speedup": runs["without"]["step_s"] / runs["with"]["step_s"]}


def _bench_args(args) -> list[str]:
    """The plain step's benchmark arguments of ``args``, for a child process."""
    return [f"--steps={args.steps}", f"--batch-size={args.batch_size}", f"--feature-size={args.feature_size}",
            f"--distinct={args.distinct}", f"--seed={args.seed}"]


def _first_call(step, state, batch):
    """``(state, metrics, seconds)`` of one call, waited for (the first one compiles)."""
    import jax

    tick = time.perf_counter()
    state, metrics = jax.block_until_ready(step(state, batch))
    return state, metrics, time.perf_counter() - tick


def _steady(step, state, batch, steps: int):
    """``(state, metrics, seconds a step)`` over ``steps`` calls (0 steps: 0.0)."""
    import jax

    tick = time.perf_counter()
    metrics = None
    for _ in range(steps):
        state, metrics = step(state, batch)
    jax.block_until_ready((state, metrics))
    return state, metrics, (time.perf_counter() - tick) / steps if steps else 0.0


def _timed(step, state, batch, steps: int):
    """``(state, metrics, compile_s, step_s)``: the first call (compiles), then ``steps`` timed calls."""
    state, metrics, compile_s = _first_call(step, state, batch)
    state, later, step_s = _steady(step, state, batch, steps)
    return state, later if later is not None else metrics, compile_s, step_s


def _median_times(fns: dict, rounds: int) -> dict:
    """Median seconds of a call of each of ``fns`` (name → no-argument function), each called
    once (waited for) before timing, then once a round for ``rounds`` rounds, the functions in
    turn. Interleaved, a drift of this machine's speed (the same call varies by half between
    minutes here) reaches every function alike, and the ratios hold."""
    import jax
    import numpy as np

    for fn in fns.values():
        jax.block_until_ready(fn())
    times = {name: [] for name in fns}
    for _ in range(rounds):
        for name, fn in fns.items():
            tick = time.perf_counter()
            jax.block_until_ready(fn())
            times[name].append(time.perf_counter() - tick)
    return {name: float(np.median(t)) for name, t in times.items()}


def measure_physics(batch_size: int = 32, feature_size: int = 256, steps: int = 10, distinct: int = 8,
                    seed: int = 0, decoding: str = "teacher_forced", pretrain_steps: int = 150,
                    decode_caps: str = "data", solver_start: str = "interior_point") -> dict:
    """Step time with MOI + HP in the loss over the step without, same batch, same process.

    The baseline trains ``pretrain_steps`` steps first so that the physics sees chair-like
    boxes, not the random network's pile. Every step is then timed on that one state and batch
    (the state is not advanced), the median of ``steps`` rounds in which each timed call runs
    once (``_median_times``): the step without physics (``step_s``), with
    the host callback (``physics_step_s``), with the host pre-pass (``prepass_step_s``) and given
    the host's answer as inputs. The same state matters: a physics step moves the boxes, and the
    solver's Newton steps depend on them, so steps timed as training advances compare different
    problems (``evolving``: the same steps timed that way, each from the pre-trained state).
    The split of the extra time: ``interfaces_s`` (the host call, alone), ``solve_s`` (the
    batched MOI solve), ``gradient_s`` (its backward pass), ``callback_s`` (the step with the
    callback over the step given the host's answer, less the host time: what calling the host
    from inside the step costs) and ``other_s`` (the rest of the step given the host's answer:
    the held-z decoding and its backward pass, the physics' share of the model's backward pass).
    """
    import jax
    import numpy as np

    from jaxstruct.shape import leaf_boxes
    from jaxstruct.train import physics_loss as pl
    from jaxstruct.train.step import init_train_state, make_optimizer, make_train_step, step_keys

    pl.enable_float64()
    chairs, config, spec, batch = bench_batch(batch_size, feature_size, distinct, seed)
    max_parts = pl.part_bucket(max(len(leaf_boxes(t)) for t in chairs))
    caps = pl.data_decode_caps(spec) if decode_caps == "data" else None
    settings = pl.PhysicsLossSettings(decoding=decoding, max_parts=max_parts, max_vertices=12 * max_parts,
                                      decode_caps=caps, solver_start=solver_start)
    physics = pl.PhysicsLoss(settings, config)
    optimizer = make_optimizer()
    state = init_train_state(jax.random.key(0), config, optimizer)

    baseline = make_train_step(config, optimizer)
    state, _, baseline_compile_s, _ = _timed(baseline, state, batch, max(pretrain_steps - steps, 0))
    state, base_metrics, _, evolving_base_s = _timed(baseline, state, batch, steps)
    with_callback = make_train_step(config, optimizer, extra_loss=physics)
    with_prepass = pl.prepass_train_step(with_callback, physics)
    _, metrics, callback_compile_s, evolving_callback_s = _timed(with_callback, state, batch, steps)
    _, _, prepass_compile_s, evolving_prepass_s = _timed(with_prepass, state, batch, steps)

    leaves = jax.jit(physics.prepass_leaves)(state.params, batch, step_keys(state)[1])
    host = jax.device_get(leaves)
    inputs = pl.prepass_inputs(leaves, settings)
    solve = jax.jit(lambda lv, inp: pl.physics_results(lv, inp.structure, settings.physics, settings.solver_start))
    value_and_grad = jax.jit(jax.value_and_grad(
        lambda boxes, lv, inp: pl.physics_term(lv._replace(boxes=boxes), settings, inp)[0]))
    median = _median_times({
        "base": lambda: baseline(state, batch), "callback": lambda: with_callback(state, batch),
        "prepass": lambda: with_prepass(state, batch), "given": lambda: with_callback(state, batch, inputs),
        "interfaces": lambda: pl.host_physics(host.boxes, host.mask, host.scored, settings),
        "solve": lambda: solve(leaves, inputs), "value_and_grad": lambda: value_and_grad(leaves.boxes, leaves, inputs),
    }, steps)
    base_step_s, callback_step_s, prepass_step_s = median["base"], median["callback"], median["prepass"]
    given_step_s, interfaces_s, solve_s = median["given"], median["interfaces"], median["solve"]
    gradient_s = median["value_and_grad"] - solve_s
    result = jax.device_get(solve(leaves, inputs))
    include = np.asarray(host.scored) & np.asarray(inputs.fits)
    extra_s = callback_step_s - base_step_s
    device = jax.devices()[0]
    return {
        "benchmark": "train_step_physics", "device": f"{device.platform}:{getattr(device, 'device_kind', '')}",
        "cpu_count": os.cpu_count(), "machine": describe_machine(),
        "batch_size": batch_size, "feature_size": feature_size, "timed_steps": steps,
        "decoding": decoding, "solver_start": solver_start, "decode_caps": list(caps) if caps else "model", "pretrain_steps": pretrain_steps, "max_parts": max_parts,
        "max_vertices": settings.max_vertices, "physics_precision": "float64", "model_precision": "float32",
        "scored_shapes": int(include.sum()), "rows": int(len(include)),
        "mean_parts": float(np.asarray(host.mask)[include].sum(axis=1).mean()) if include.any() else 0.0,
        "mean_vertices": float(np.asarray(inputs.structure.mask)[include].sum(axis=1).mean()) if include.any() else 0.0,
        "mean_newton_steps": float(np.asarray(result.num_steps)[include].mean()) if include.any() else 0.0,
        "moi": float(metrics["moi"]), "hover_penalty": float(metrics["hover_penalty"]),
        "recon_at_timing": float(base_metrics["recon"]),
        "step_s": base_step_s, "physics_step_s": callback_step_s, "prepass_step_s": prepass_step_s,
        "overhead": callback_step_s / base_step_s, "overhead_prepass": prepass_step_s / base_step_s,
        "extra_s": extra_s, "interfaces_s": interfaces_s, "solve_s": solve_s, "gradient_s": gradient_s,
        "given_interfaces_step_s": given_step_s, "callback_s": callback_step_s - given_step_s - interfaces_s,
        "other_s": given_step_s - base_step_s - solve_s - gradient_s,
        "evolving": {"step_s": evolving_base_s, "physics_step_s": evolving_callback_s,
                     "prepass_step_s": evolving_prepass_s, "overhead": evolving_callback_s / evolving_base_s,
                     "overhead_prepass": evolving_prepass_s / evolving_base_s},
        "compile_s": {"baseline": baseline_compile_s, "callback": callback_compile_s, "prepass": prepass_compile_s},
        "target_overhead": TARGET_PHYSICS_OVERHEAD,
        "meets_target": callback_step_s / base_step_s <= TARGET_PHYSICS_OVERHEAD,
    }


def _print_physics(r: dict) -> None:
    caps = "" if r["decoding"] == "teacher_forced" else f", free-decoding caps {r['decode_caps']}"
    print(f"train step with MOI + Hover Penalty ({r['decoding']} leaves{caps}), batch {r['batch_size']}, "
          f"feature {r['feature_size']}, on {r['device']} ({r['cpu_count']} CPUs); physics "
          f"{r['physics_precision']}, model {r['model_precision']}")
    print(f"  physics saw  {r['scored_shapes']}/{r['rows']} shapes scored, {r['mean_parts']:.1f} parts / "
          f"{r['mean_vertices']:.0f} vertices, {r['mean_newton_steps']:.1f} Newton steps on average "
          f"from the {r['solver_start'].replace('_', '-')} start (bucket {r['max_parts']} parts / {r['max_vertices']} vertices; after {r['pretrain_steps']} "
          f"baseline steps, recon {r['recon_at_timing']:.2f}); MOI {r['moi']:.4g}, HP {r['hover_penalty']:.4g}")
    print(f"  step         {r['step_s'] * 1e3:.0f} ms without physics, {r['physics_step_s'] * 1e3:.0f} ms with "
          f"(host callback), {r['prepass_step_s'] * 1e3:.0f} ms with (host pre-pass)")
    print(f"  overhead     {r['overhead']:.2f}x (callback), {r['overhead_prepass']:.2f}x (pre-pass); "
          f"goal <= {r['target_overhead']}x: {'met' if r['meets_target'] else 'not met'}  (each step timed on "
          f"one state; as training advances: {r['evolving']['overhead']:.2f}x, {r['evolving']['overhead_prepass']:.2f}x)")
    print(f"  extra time   {r['extra_s'] * 1e3:.0f} ms = interfaces {r['interfaces_s'] * 1e3:.0f} ms + solve "
          f"{r['solve_s'] * 1e3:.0f} ms + gradient {r['gradient_s'] * 1e3:.0f} ms (each measured apart) + "
          f"callback {r['callback_s'] * 1e3:.0f} ms + other {r['other_s'] * 1e3:.0f} ms")
    print("               (callback: the step with the host call over the step given the same interfaces, "
          "less the interfaces; other: the rest of the step given the interfaces)")


def run(args) -> int:
    from jaxstruct.cli import UsageError

    for name in ("steps", "batch_size", "feature_size", "distinct"):
        if getattr(args, name) < 1:
            raise UsageError(f"--{name.replace('_', '-')} must be at least 1 (got {getattr(args, name)})")
    if args.physics:
        if args.pretrain_steps < 0:
            raise UsageError(f"--pretrain-steps must be non-negative (got {args.pretrain_steps})")
        result = measure_physics(args.batch_size, args.feature_size, args.steps, args.distinct, args.seed,
                                 args.decoding, args.pretrain_steps, args.decode_caps, args.solver_start)
        print(json.dumps(result) if args.json else "", end="\n" if args.json else "")
        if not args.json:
            _print_physics(result)
        return 0
    result = measure(args.batch_size, args.feature_size, args.steps, args.distinct, args.seed, args.backward)
    if args.malloc:
        result["malloc"] = compare_malloc(_bench_args(args))
    if args.json:
        print(json.dumps(result))
        return 0
    print(f"train step, batch {result['batch_size']}, feature {result['feature_size']}, on {result['device']} "
          f"({result['cpu_count']} CPUs)")
    print(f"  chairs       {result['distinct_chairs']} distinct, {result['mean_nodes']:.1f} nodes / "
          f"{result['mean_edges']:.1f} edges on average (reference {REFERENCE_NODES} / {REFERENCE_EDGES})")
    print(f"  compile      {result['compile_cold_s']:.1f} s cold (first call, empty persistent cache), "
          f"{result['compile_warm_s']:.2f} s warm (from the persistent cache, as in a second run)")
    print(f"  speed        {result['steps_per_s']:.2f} steps/s, {result['shapes_per_s']:.1f} shapes/s "
          f"over {result['timed_steps']} steps")
    print(f"  vs PyTorch   {result['speedup']:.1f}x the recorded {PYTORCH_SHAPES_PER_S} shapes/s "
          f"(recorded figure, not measured in this run); goal >= {TARGET_SHAPES_PER_S:.0f} shapes/s: "
          f"{'met' if result['meets_target'] else 'not met'}")
    if args.backward:
        b = result["backward"]
        print(f"  backward     {b['step_s']['autodiff'] * 1e3:.0f} ms a step with autodiff's box_points gradient, "
              f"{b['step_s']['matmul'] * 1e3:.0f} ms with matmul's: {b['speedup']:.2f}x (medians of {b['rounds']} "
              f"interleaved calls); updates {b['update_difference']:.1e} apart (of the largest); "
              f"matmul compile {b['matmul_compile_s']:.1f} s")
    if args.malloc:
        m = result["malloc"]["runs"]
        print(f"  malloc       {m['without']['step_s'] * 1e3:.0f} ms a step without glibc's malloc tuning, "
              f"{m['with']['step_s'] * 1e3:.0f} ms with it: {result['malloc']['speedup']:.2f}x (one child process "
              f"each, in turn); minor page faults {m['without']['minor_faults']:,} / {m['with']['minor_faults']:,}, "
              f"kernel time {m['without']['system_s']:.1f} / {m['with']['system_s']:.1f} s (whole processes)")
    return 0
