"""``jaxstruct bench moi``: batched MOI, with and without its gradient, vs the seed paper's scipy
trust-constr solver.

Both run in this process on the same generated chairs and the same force systems; the ratios are
seed seconds per shape over ours. The seed method computes the MOI alone, so ``ours_no_grad_*``
(the MOI and Hover Penalty without the gradient) is the like-for-like figure, and ``ours_*``
(MOI + Hover Penalty and the gradient of their sum, what a training step needs) the one with the
extra work. Each of ours is reported twice: the jitted device part alone (what a training step
adds when interfaces are prepared by the input pipeline) and with the host interfaces
(manifold3d) included; ``host_ms`` is the interfaces' time per shape, computed for the whole
batch of a size in one ``compute_interfaces_batch`` call as training does. The seed method solves
the first ``--seed-shapes`` shapes of each size up to ``--seed-max-parts``.
"""

from __future__ import annotations

import json
import time

from jaxstruct.machine import describe as describe_machine


def add_arguments(parser) -> None:
    parser.add_argument("--sizes", default="8,16,32,64", help="approximate leaf counts")
    parser.add_argument("--shapes", type=int, default=16, help="shapes per size")
    parser.add_argument("--repeats", type=int, default=5, help="timed repeats of each batch")
    parser.add_argument("--seed-shapes", type=int, default=4,
                        help="shapes per size solved by the seed method (it is slow; default 4)")
    parser.add_argument("--seed-max-parts", type=int, default=32,
                        help="largest size given to the seed method (default 32)")
    parser.add_argument("--seed", type=int, default=0)


def _fit_exponent(sizes, costs) -> float:
    import numpy as np

    return float(np.polyfit(np.log(sizes), np.log(costs), 1)[0])


def _timed(fn, padded: list, repeats: int):
    """``(compile_s, run_s, outputs)`` of the jitted ``fn`` on each bucket's padded
    ``(boxes, structure)``: the first calls' time, the mean time of one repeated call (both summed
    over the buckets) and each bucket's output."""
    import jax

    compile_s, run_s, outputs = 0.0, 0.0, []
    for boxes, structure in padded:
        t0 = time.perf_counter()
        outputs.append(jax.block_until_ready(fn(boxes, structure)))
        compile_s += time.perf_counter() - t0
        t0 = time.perf_counter()
        for _ in range(repeats):
            jax.block_until_ready(fn(boxes, structure))
        run_s += (time.perf_counter() - t0) / repeats
    return compile_s, run_s, outputs


def run(args) -> int:
    import jax

    jax.config.update("jax_enable_x64", True)
    import numpy as np

    from jaxstruct.data.synth import generate_chair
    from jaxstruct.geometry.interfaces import compute_interfaces_batch
    from jaxstruct.physics.moi import PhysicsConfig
    from jaxstruct.physics.pipeline import compiled_physics, group_by_bucket, host_force_system, stack_padded
    from jaxstruct.physics.reference import seed_moi
    from jaxstruct.shape import leaf_boxes

    config = PhysicsConfig()
    with_grad, no_grad = compiled_physics(config, True), compiled_physics(config, False)
    rows = []
    for size in [int(s) for s in args.sizes.split(",")]:
        rng = np.random.default_rng([args.seed, size])
        boxes = [leaf_boxes(generate_chair(rng, n_parts=size)) for _ in range(args.shapes)]
        t0 = time.perf_counter()
        interfaces = compute_interfaces_batch(boxes, config.contact)
        host_s = (time.perf_counter() - t0) / len(boxes)
        buckets = group_by_bucket(interfaces)
        padded = [stack_padded([boxes[i] for i in members], [interfaces[i] for i in members], bucket)
                  for bucket, members in buckets.items()]
        compile_s, device_s, outputs = _timed(with_grad, padded, args.repeats)
        compile_no_grad_s, no_grad_s, _ = _timed(no_grad, padded, args.repeats)
        device_s, no_grad_s = device_s / len(boxes), no_grad_s / len(boxes)
        moi, status, steps = np.zeros(len(boxes)), np.zeros(len(boxes), int), np.zeros(len(boxes))
        for members, (result, _) in zip(buckets.values(), outputs):
            moi[members], status[members] = np.asarray(result.moi), np.asarray(result.status)
            steps[members] = np.asarray(result.num_steps)
        row = {"size": size, "mean_parts": float(np.mean([f.n_parts for f in interfaces])),
               "mean_vertices": float(np.mean([len(f.vert_iface) for f in interfaces])),
               "buckets": [list(k) for k in buckets], "compile_s": compile_s,
               "compile_no_grad_s": compile_no_grad_s, "host_ms": 1e3 * host_s,
               "ours_device_ms": 1e3 * device_s,
               "ours_with_host_ms": 1e3 * (device_s + host_s),
               "ours_no_grad_device_ms": 1e3 * no_grad_s,
               "ours_no_grad_with_host_ms": 1e3 * (no_grad_s + host_s),
               "mean_newton_steps": float(steps.mean()), "all_successful": bool(np.all(status == 0))}
        if size <= args.seed_max_parts and args.seed_shapes > 0:
            seconds, gaps, successes = [], [], 0
            for i in range(min(args.seed_shapes, len(boxes))):
                system = host_force_system(boxes[i], interfaces[i], config)
                t0 = time.perf_counter()
                ref = seed_moi(system, alpha=config.relax.alpha)
                seconds.append(time.perf_counter() - t0)
                gaps.append(abs(ref.moi - moi[i]))
                successes += ref.success
            row["seed_shapes"] = len(seconds)
            row["seed_successful"] = successes
            row["seed_ms"] = 1e3 * float(np.mean(seconds))
            row["speedup_device"] = row["seed_ms"] / row["ours_device_ms"]
            row["speedup_with_host"] = row["seed_ms"] / row["ours_with_host_ms"]
            row["speedup_no_grad_device"] = row["seed_ms"] / row["ours_no_grad_device_ms"]
            row["speedup_no_grad_with_host"] = row["seed_ms"] / row["ours_no_grad_with_host_ms"]
            row["seed_minus_ours_moi_max"] = float(max(gaps))
        rows.append(row)
    summary = {"rows": rows, "device": jax.devices()[0].device_kind, "machine": describe_machine()}
    if len(rows) >= 2:  # a growth exponent needs two sizes
        parts = [r["mean_parts"] for r in rows]
        summary["ours_growth_exponent"] = _fit_exponent(parts, [r["ours_device_ms"] for r in rows])
        summary["ours_no_grad_growth_exponent"] = _fit_exponent(parts, [r["ours_no_grad_device_ms"] for r in rows])
    seeded = [r for r in rows if "seed_ms" in r]
    if len(seeded) >= 2:
        summary["seed_growth_exponent"] = _fit_exponent([r["mean_parts"] for r in seeded],
                                                        [r["seed_ms"] for r in seeded])
    if args.json:
        print(json.dumps(summary))
        return 0
    print(f"batched MOI without / with its gradient, float64, {summary['device']}, {args.shapes} shapes per size; "
          f"seed method on {args.seed_shapes} of them up to {args.seed_max_parts} parts")
    print(f"{'parts':>6} {'verts':>6} {'host ms':>8} {'moi ms':>9} {'+grad ms':>9} {'+host ms':>9} {'steps':>6} "
          f"{'seed ms':>9} {'vs moi':>8} {'vs +grad':>8} {'vs +host':>8} {'compile s':>9}")
    for r in rows:
        seed = (f"{r['seed_ms']:9.1f} {r['speedup_no_grad_device']:7.0f}x {r['speedup_device']:7.0f}x "
                f"{r['speedup_with_host']:7.0f}x" if "seed_ms" in r else f"{'-':>9} {'-':>8} {'-':>8} {'-':>8}")
        print(f"{r['mean_parts']:6.1f} {r['mean_vertices']:6.0f} {r['host_ms']:8.2f} "
              f"{r['ours_no_grad_device_ms']:9.3f} {r['ours_device_ms']:9.3f} {r['ours_with_host_ms']:9.3f} "
              f"{r['mean_newton_steps']:6.1f} {seed} "
              f"{r['compile_s'] + r['compile_no_grad_s']:9.1f}")
    if "ours_growth_exponent" in summary:
        print(f"cost growth ~ parts^{summary['ours_no_grad_growth_exponent']:.2f} (ours, moi), "
              f"parts^{summary['ours_growth_exponent']:.2f} (ours, +grad)"
              + (f", parts^{summary['seed_growth_exponent']:.2f} (seed)" if "seed_growth_exponent" in summary else ""))
    return 0
