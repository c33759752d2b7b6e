"""DistributedDataParallel training on 2 CPU processes (gloo): the ranks stay identical."""
import json
import os
import shutil
import socket
import subprocess
import sys

import pytest
import torch
import torch.multiprocessing as mp

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
MODELS = os.path.join(ROOT, "models")


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class RandomPairs(torch.utils.data.Dataset):
    def __init__(self, n, h, w):
        g = torch.Generator().manual_seed(0)
        self.imgs = torch.rand(n + 1, 3, h, w, generator=g)
        self.K = torch.tensor([[60.0, 0, (w - 1) / 2], [0, 60.0, (h - 1) / 2], [0, 0, 1]])

    def __len__(self):
        return len(self.imgs) - 1

    def __getitem__(self, i):
        return {"cur": self.imgs[i + 1], "prev": self.imgs[i], "K": self.K, "index": torch.tensor([0, i, i + 1])}


def _as_rank(rank, world, port):
    """The environment torchrun gives a rank, for a process mp.spawn started."""
    sys.path.insert(0, MODELS)
    os.environ.update(MASTER_ADDR="127.0.0.1", MASTER_PORT=str(port), RANK=str(rank),
                      WORLD_SIZE=str(world), LOCAL_RANK=str(rank))
    torch.set_num_threads(1)


def _worker(rank, world, port, out_dir, variant):
    _as_rank(rank, world, port)
    from crocodvo.train import Trainer, make_train_config
    tcfg = make_train_config("custom", model_config="crocodvo-tiny", variant=variant, img_width=112,
                             img_height=80, batch_size=4, max_steps=3, lr=1e-3, log_every=1,
                             ckpt_every=None, out_dir=out_dir, seed=3, freeze_backbone=False)
    tr = Trainer(tcfg, train_set=RandomPairs(12, 80, 112), quiet=True)
    first = next(iter(tr.batches_from(0)))[1]["index"][:, 1].tolist()
    tr.train()
    torch.save({"state": tr.model.state_dict(), "first_batch": first, "step": tr.step},
               os.path.join(out_dir, f"rank{rank}.pt"))
    torch.distributed.destroy_process_group()


# DPT(E) leaves the decoder without gradient (DDP's find_unused_parameters path); the torchrun
# test below covers the default variant.
@pytest.mark.parametrize("variant", ["dvo-dpt(e)"])
def test_two_gloo_ranks_keep_identical_weights(tmp_path, variant):
    mp.spawn(_worker, args=(2, _free_port(), str(tmp_path), variant), nprocs=2, join=True)
    r0 = torch.load(tmp_path / "rank0.pt")
    r1 = torch.load(tmp_path / "rank1.pt")
    assert r0["step"] == r1["step"] == 3
    assert r0["first_batch"] != r1["first_batch"], "DistributedSampler must give the ranks different pairs"
    sys.path.insert(0, MODELS)
    from crocodvo import CroCoDVO, get_config
    torch.manual_seed(3)
    init = CroCoDVO(get_config("crocodvo-tiny", variant)).state_dict()
    changed = 0
    for k, v in r0["state"].items():
        assert torch.equal(v, r1["state"][k]), f"{k} differs between ranks"
        changed += int(not torch.equal(v, init[k]))
    assert changed > 10, "the weights must have been trained"
    log = [json.loads(l) for l in open(tmp_path / "metrics.jsonl")]
    assert [r["step"] for r in log if r["type"] == "train"] == [1, 2, 3]


def _main_worker_rank(rank, world, port, data_root, out_dir):
    _as_rank(rank, world, port)
    from crocodvo.train import main_worker, make_train_config
    tcfg = make_train_config("custom", dataset="synthetic", data_root=data_root, model_config="crocodvo-tiny",
                             img_width=112, img_height=80, batch_size=2, max_steps=1, ckpt_every=None,
                             out_dir=out_dir, threads=1)
    res = main_worker(tcfg, quiet=True)
    with open(os.path.join(out_dir, f"rank{rank}.json"), "w") as f:
        json.dump({"step": res["step"], "group_alive": torch.distributed.is_initialized()}, f)


def test_main_worker_destroys_the_process_group(tmp_path):
    """A gloo group left to the interpreter's exit aborts a rank now and then (CI saw it once in
    the torchrun test below), so main_worker must destroy it once the training finished."""
    sys.path.insert(0, MODELS)
    from crocodvo import synthetic
    synthetic.generate_sequence(str(tmp_path / "data" / "seq"), 5, 56, 40, seed=6, supersample=1)
    mp.spawn(_main_worker_rank, args=(2, _free_port(), str(tmp_path / "data"), str(tmp_path / "run")),
             nprocs=2, join=True)
    for rank in (0, 1):
        rec = json.load(open(tmp_path / "run" / f"rank{rank}.json"))
        assert rec == {"step": 1, "group_alive": False}, rank


def test_torchrun_cli_two_processes(tmp_path):
    sys.path.insert(0, MODELS)
    from crocodvo import synthetic
    synthetic.generate_sequence(str(tmp_path / "data" / "seq"), 6, 56, 40, seed=5, supersample=1)
    out = tmp_path / "run"
    env = dict(os.environ, OMP_NUM_THREADS="1")
    # Debian's torch 1.13 on Python 3.11: torchrun's default --redirects/--tee "0" crash (an
    # IntFlag change in 3.11); "2" (stderr) parses and keeps stdout as is.
    cmd = ["torchrun", "--standalone", "--redirects", "2", "--tee", "2", "--nproc_per_node", "2", os.path.join(ROOT, "scripts", "train.py"),
           "--preset", "custom", "--dataset", "synthetic", "--data-root", str(tmp_path / "data"),
           "--config", "crocodvo-tiny", "--width", "112", "--height", "80", "--batch-size", "2",
           "--max-steps", "2", "--threads", "1", "--out", str(out), "--quiet", "--set", "ckpt_every=null"]
    res = subprocess.run(cmd, capture_output=True, text=True, env=env, timeout=240)
    assert res.returncode == 0, res.stdout[-2000:] + res.stderr[-2000:]
    assert (out / "checkpoint.pth").is_file()
    ck = torch.load(out / "checkpoint.pth")
    assert ck["step"] == 2 and ck["train_config"]["batch_size"] == 2
