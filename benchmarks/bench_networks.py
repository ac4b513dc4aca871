"""Benchmark of the GUIDE networks: actor inference, PPO-update cost, MFU, depth feature reuse.

Prints a table (and optionally writes JSON) of:

- ``actor_ms_per_step``: ``act`` (inference mode) wall time per policy step at batch 1 and 2048;
- ``update_samples_per_s``: forward + backward of ``evaluate`` + a PPO-shaped loss over whole
  36-step env sequences (mini-batch of ``--minibatch-envs`` envs), samples = envs x 36;
- ``model_mflop_per_sample``: FLOPs per sample of that forward + backward, counted with
  ``torch.utils.flop_counter.FlopCounterMode`` (``counter``) and as 3 x the counted forward
  (``3x_forward``; FlopCounterMode over-counts the input-gradient of strided convolutions, so
  MFU uses the smaller of the two);
- ``matmul_gflops``: a 2048 x 2048 fp32 matmul in the same run; ``update_mfu`` = achieved /
  matmul rate;
- depth feature reuse: the same update with every window re-encoded (8 frames per step) and the
  rollout-side depth encoding of 8 frames vs 1 frame per step at batch 2048.

Usage::

    OMP_NUM_THREADS=2 .venv/bin/python benchmarks/bench_networks.py [--preset small]
        [--threads 2] [--minibatch-envs 64] [--device cpu|cuda] [--clock wall|process]
        [--json out.json]
"""

from __future__ import annotations

import argparse
import json
import platform
import time

import torch
from torch.utils import flop_counter
from torch.utils.flop_counter import FlopCounterMode

from guide.config.networks import NETWORK_PRESETS
from guide.contracts import observation_shapes
from guide.networks import GuideActorCritic, parameter_table

SHAPES = observation_shapes()
"""The default env's observation shapes (``guide.contracts``)."""
T_ROLLOUT = 36


def _sync(device: torch.device) -> None:
    if device.type == "cuda":
        torch.cuda.synchronize(device)


CLOCK = {"fn": time.perf_counter}


def timeit(fn, device: torch.device, min_time: float = 1.0, min_iters: int = 3) -> float:
    """Warm up once, then run until ``min_time`` s of the chosen clock; seconds per call.

    The clock is wall time by default; ``--clock process`` uses this process's CPU time, which
    on a shared machine with ``--threads 1`` approximates an unloaded core's wall time.
    """
    clock = CLOCK["fn"]
    fn()
    _sync(device)
    n, t0 = 0, clock()
    while True:
        fn()
        n += 1
        _sync(device)
        dt = clock() - t0
        if n >= min_iters and dt >= min_time:
            return dt / n


def matmul_gflops(device: torch.device, n: int = 2048) -> float:
    a = torch.randn(n, n, device=device)
    b = torch.randn(n, n, device=device)
    sec = timeit(lambda: a @ b, device)
    return 2 * n**3 / sec / 1e9


def make_seq(t_len: int, b: int, device: torch.device, gen: torch.Generator):
    obs = {k: torch.randn(t_len, b, *s, generator=gen).to(device) for k, s in SHAPES.items()}
    obs["depth"] = obs["depth"].clamp(-0.5, 0.5)
    done = (torch.rand(t_len, b, generator=gen) < 1 / 100).to(device)  # ~100-step episodes
    actions = torch.randn(t_len, b, 3, generator=gen).to(device)
    return obs, done, actions


def update_step(model: GuideActorCritic, obs, state0, done, actions, reencode: bool) -> None:
    """Forward + backward of a PPO-shaped loss over whole sequences (no optimizer step)."""
    ev = model.evaluate(obs, state0, done, actions, reencode_depth=reencode)
    ratio = torch.exp(ev.log_prob - ev.log_prob.detach())
    adv = obs["goal0"][..., 0]  # any fixed per-sample weight
    loss = (
        -(ratio * adv).mean()
        + ev.values.square().mean()
        + model.estimation_loss(ev.anchors, obs)
        - 0.01 * ev.entropy.mean()
    )
    model.zero_grad(set_to_none=True)
    loss.backward()


def _sdpa_cpu_flop(query_shape, key_shape, value_shape, *args, out_shape=None, **kwargs) -> int:
    return flop_counter.sdpa_flop_count(query_shape, key_shape, value_shape)


def _sdpa_cpu_backward_flop(
    grad_out_shape, query_shape, key_shape, value_shape, *args, out_shape=None, **kwargs
) -> int:
    return flop_counter.sdpa_backward_flop_count(
        grad_out_shape, query_shape, key_shape, value_shape
    )


# torch's FlopCounterMode has no formula for the CPU flash-attention kernels: add the standard one
_CPU_SDPA = {
    torch.ops.aten._scaled_dot_product_flash_attention_for_cpu: _sdpa_cpu_flop,
    torch.ops.aten._scaled_dot_product_flash_attention_for_cpu_backward: _sdpa_cpu_backward_flop,
}


def count_flops(fn) -> int:
    """FLOPs of ``fn()`` by ``FlopCounterMode`` (plus the CPU attention kernels)."""
    fc = FlopCounterMode(display=False, custom_mapping=_CPU_SDPA)
    with fc:
        fn()
    return fc.get_total_flops()


def main(argv: list[str] | None = None) -> dict:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--preset", default="small", choices=sorted(NETWORK_PRESETS))
    p.add_argument("--variant", default="full")
    p.add_argument("--threads", type=int, default=2)
    p.add_argument("--device", default="cpu")
    p.add_argument("--minibatch-envs", type=int, default=64)
    p.add_argument("--act-batches", default="1,2048")
    p.add_argument("--json", default=None)
    p.add_argument(
        "--clock",
        default="wall",
        choices=("wall", "process"),
        help="wall time, or this process's CPU time (shared machines, --threads 1 only)",
    )
    args = p.parse_args(argv)
    if args.clock == "process" and (args.threads != 1 or args.device != "cpu"):
        p.error("--clock process needs --threads 1 and --device cpu")
    CLOCK["fn"] = time.process_time if args.clock == "process" else time.perf_counter
    torch.set_num_threads(args.threads)
    device = torch.device(args.device)
    gen = torch.Generator().manual_seed(0)
    torch.manual_seed(0)
    model = GuideActorCritic(NETWORK_PRESETS[args.preset], args.variant, SHAPES).to(device)
    print(parameter_table(model))
    res: dict = {
        "machine": f"{platform.processor() or platform.machine()}, torch {torch.__version__}, "
        f"{args.threads} threads, device {device}, {args.clock} clock",
        "preset": args.preset,
        "variant": args.variant,
    }
    res["matmul_gflops"] = {"2048": matmul_gflops(device)}

    # -- actor inference per env-step
    res["actor_ms_per_step"] = {}
    for b in (int(x) for x in args.act_batches.split(",")):
        obs = {k: v[0] for k, v in make_seq(1, b, device, gen)[0].items()}
        state = model.initial_state(b, device)
        state = model.act(obs, state).state  # warm cache (not fresh)

        def run(obs=obs, state=state) -> None:
            with torch.inference_mode():
                model.act(obs, state)

        res["actor_ms_per_step"][str(b)] = timeit(run, device) * 1e3

    # -- update cost per sample (forward + backward over whole 36-step sequences)
    e = args.minibatch_envs
    obs, done, actions = make_seq(T_ROLLOUT, e, device, gen)
    state0 = model.initial_state(e, device)
    samples = T_ROLLOUT * e
    res["update_samples_per_s"] = {}
    res["model_mflop_per_sample"] = {}
    res["update_gflops"] = {}
    res["update_mfu"] = {}
    for name, reencode in (("reuse", False), ("reencode", True)):
        sec = timeit(lambda r=reencode: update_step(model, obs, state0, done, actions, r), device)
        counted = count_flops(lambda r=reencode: update_step(model, obs, state0, done, actions, r))
        with torch.no_grad():
            fwd = count_flops(
                lambda r=reencode: model.evaluate(obs, state0, done, actions, reencode_depth=r)
            )
        flops = min(counted, 3 * fwd)
        res["update_samples_per_s"][name] = samples / sec
        res["model_mflop_per_sample"][name] = {
            "counter": counted / samples / 1e6,
            "3x_forward": 3 * fwd / samples / 1e6,
        }
        res["update_gflops"][name] = flops / sec / 1e9
        res["update_mfu"][name] = res["update_gflops"][name] / res["matmul_gflops"]["2048"]
    res["minibatch"] = {"envs": e, "steps": T_ROLLOUT, "samples": samples}
    res["reuse_update_speedup"] = (
        res["update_samples_per_s"]["reuse"] / res["update_samples_per_s"]["reencode"]
    )

    # -- rollout-side depth encoding: 1 new frame per step (cache) vs all 8 frames
    b = 2048
    frames = torch.rand(b * 8, 30, 43, generator=gen).to(device) - 0.5
    with torch.inference_mode():
        t1 = timeit(lambda: model.depth_cnn(frames[:b]), device)
        t8 = timeit(lambda: model.depth_cnn(frames), device)
    res["rollout_depth_ms_per_step"] = {"cached_1_frame": t1 * 1e3, "reencode_8_frames": t8 * 1e3}

    print(f"\n{res['machine']}; preset {args.preset}, variant {args.variant}")
    rows = [
        ("matmul 2048^2 [GFLOP/s]", f"{res['matmul_gflops']['2048']:.1f}"),
        *(
            (f"actor act() batch {k} [ms/step]", f"{v:.3f}")
            for k, v in res["actor_ms_per_step"].items()
        ),
    ]
    for name in ("reuse", "reencode"):
        mf = res["model_mflop_per_sample"][name]
        rows += [
            (f"update {name}: samples/s (fwd+bwd)", f"{res['update_samples_per_s'][name]:.0f}"),
            (
                f"update {name}: MFLOP/sample counter | 3x fwd",
                f"{mf['counter']:.2f} | {mf['3x_forward']:.2f}",
            ),
            (
                f"update {name}: GFLOP/s | MFU",
                f"{res['update_gflops'][name]:.1f} | {res['update_mfu'][name]:.3f}",
            ),  # fmt: skip
        ]
    rows += [
        ("update speed-up of feature reuse", f"{res['reuse_update_speedup']:.2f}x"),
        (
            "rollout depth CNN @2048 1 vs 8 frames [ms]",
            f"{t1 * 1e3:.2f} vs {t8 * 1e3:.2f}",
        ),
    ]
    w = max(len(r[0]) for r in rows)
    for k, v in rows:
        print(f"{k:<{w}}  {v}")
    if args.json:
        with open(args.json, "w") as f:
            json.dump(res, f, indent=2)
    return res


if __name__ == "__main__":
    main()
