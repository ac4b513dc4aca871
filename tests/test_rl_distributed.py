"""Two gloo processes on CPU: different env shards, identical weights after every update."""

from __future__ import annotations

import os
import socket

import torch
import torch.distributed as dist
import torch.multiprocessing as mp


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _worker(rank: int, world: int, port: int, out_dir: str) -> None:
    os.environ.update(MASTER_ADDR="127.0.0.1", MASTER_PORT=str(port))
    torch.set_num_threads(1)
    dist.init_process_group("gloo", rank=rank, world_size=world)
    try:
        from guide.rl.distributed import DistContext
        from guide.rl.runner import Runner
        from test_rl_dummies import DummyEnv, TinyPolicy, small_cfgs

        ppo, rcfg = small_cfgs()
        torch.manual_seed(100 + rank)  # different initial weights: rank 0's are broadcast
        policy = TinyPolicy()
        ctx = DistContext(rank=rank, world_size=world, backend="gloo")
        env = DummyEnv(num_envs=8, seed=rank)
        run_dir = os.path.join(out_dir, "run")
        run = Runner(env, policy, ppo, rcfg, seed=5, run_dir=run_dir, dist_ctx=ctx)
        init = torch.cat([p.detach().reshape(-1) for p in policy.parameters()]).clone()
        obs0 = run.obs["x"].clone()
        run.learn(2)
        final = torch.cat([p.detach().reshape(-1) for p in policy.parameters()])
        torch.save(
            {"init": init, "final": final, "obs0": obs0, "lr": run.ppo.learning_rate},
            os.path.join(out_dir, f"rank{rank}.pt"),
        )
    finally:
        dist.destroy_process_group()


def test_two_gloo_ranks_keep_identical_weights(tmp_path):
    world = 2
    mp.spawn(_worker, args=(world, _free_port(), str(tmp_path)), nprocs=world, join=True)
    r0, r1 = (torch.load(tmp_path / f"rank{r}.pt", weights_only=True) for r in range(world))
    assert torch.equal(r0["init"], r1["init"])  # broadcast from rank 0
    assert torch.equal(r0["final"], r1["final"])  # identical optimizer steps
    assert not torch.equal(r0["init"], r0["final"])  # and they did train
    assert not torch.equal(r0["obs0"], r1["obs0"])  # each rank simulates its own env shard
    assert r0["lr"] == r1["lr"]
    # only rank 0 writes; its checkpoint holds every rank's env / RNG / carried state
    assert sorted(p.name for p in (tmp_path / "run").iterdir() if p.suffix == ".pt") == ["last.pt"]
    from guide.rl.checkpoint import load_checkpoint

    ckpt = load_checkpoint(tmp_path / "run" / "last.pt")
    assert ckpt["meta"]["world_size"] == 2 and len(ckpt["ranks"]) == 2
    assert not torch.equal(ckpt["ranks"][0]["env"]["pos"], ckpt["ranks"][1]["env"]["pos"])
    saved = torch.cat([v.reshape(-1) for v in ckpt["model"].values()])  # TinyPolicy: no buffers
    assert torch.equal(saved, r0["final"])
