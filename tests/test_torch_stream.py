"""The stream for PyTorch: the numpy stream's batches through a DataLoader with any number of
workers and ranks, tensors without copies, an exact resume, a torch policy that trains on it."""

import copy
import json
import os
import subprocess
import sys

import numpy as np
import pytest

torch = pytest.importorskip("torch", reason="torch is the optional extra oxe-pipeline[torch]")

from torch.utils.data import DataLoader  # noqa: E402

from oxe_pipeline.core.errors import OxeError  # noqa: E402
from oxe_pipeline.stream import Stream, manifest  # noqa: E402
from oxe_pipeline.stream.torch_dataset import StreamLoader, TorchStream  # noqa: E402

DDP_WORKER = os.path.join(os.path.dirname(__file__), "torch_ddp_worker.py")
# 4 workers on this 2-core machine are on purpose (the batches do not depend on the count)
pytestmark = pytest.mark.filterwarnings("ignore:This DataLoader will create")


@pytest.fixture()
def m(mixed_manifest):
    return manifest.load_manifest(mixed_manifest)


def numpy_batches(m, n, **kw):
    with Stream(m, **kw) as s:
        return [next(s) for _ in range(n)]


def torch_batches(loader, n):
    with loader:
        return [next(loader) for _ in range(n)]


def assert_same(numpy_batch, torch_batch):
    """A numpy batch and a batch of tensors (lists for text) hold the same values."""
    assert set(numpy_batch) == set(torch_batch)
    for key, want in numpy_batch.items():
        got = torch_batch[key]
        if isinstance(want, dict):
            assert_same(want, got)
        elif want.dtype == object:
            assert list(want) == got, key
        else:
            assert got.dtype == torch.from_numpy(want).dtype, key
            np.testing.assert_array_equal(got.numpy(), want, err_msg=key)


@pytest.mark.parametrize("workers", [0, 2, 4])
def test_dataloader_gives_the_numpy_streams_batches_for_any_worker_count(m, workers):
    want = numpy_batches(m, 6, workers=2)
    got = torch_batches(StreamLoader(TorchStream(m), num_workers=workers), 6)
    for x, y in zip(want, got, strict=True):
        assert_same(x, y)


def test_a_plain_dataloader_takes_it_in_process(m):
    want = numpy_batches(m, 3)
    ds = TorchStream(m)
    it = iter(DataLoader(ds, batch_size=None))
    got = [next(it) for _ in range(3)]
    ds.close()
    for x, y in zip(want, got, strict=True):
        assert_same(x, y)


def test_each_rank_gets_its_rows_of_the_global_batch(m):
    want = numpy_batches(m, 3)
    parts = [
        torch_batches(StreamLoader(TorchStream(m, rank=r, world_size=2), num_workers=2), 3)
        for r in (0, 1)
    ]
    for k, batch in enumerate(want):
        for key, value in batch.items():
            halves = [parts[r][k][key] for r in (0, 1)]
            if value.dtype == object:
                assert halves[0] + halves[1] == list(value), key
            else:
                np.testing.assert_array_equal(torch.cat(halves).numpy(), value, err_msg=key)


def test_ranks_of_a_torch_distributed_run_read_their_rows_from_it(m, mixed_manifest, tmp_path):
    from storage_servers import free_port
    from test_parallel import together

    port = str(free_port())
    cmds = [
        [sys.executable, DDP_WORKER, mixed_manifest, str(r), "2", port, str(tmp_path / f"{r}.npz")]
        for r in (0, 1)
    ]
    for code, _, stderr in together(cmds, dict(os.environ), timeout=300):
        assert code == 0, stderr[-3000:]
    parts = [np.load(tmp_path / f"{r}.npz", allow_pickle=False) for r in (0, 1)]
    for k, batch in enumerate(numpy_batches(m, 3)):
        for key, value in batch.items():
            got = np.concatenate([p[f"{k}|{key}"] for p in parts])
            np.testing.assert_array_equal(
                got, value.astype(str) if value.dtype == object else value
            )


def test_tensors_share_memory_with_the_decoded_batch(m):
    (batch,) = torch_batches(StreamLoader(TorchStream(m, channels_first=True), num_workers=2), 1)
    tensors = [v for v in batch.values() if isinstance(v, torch.Tensor)]
    # a worker's batch is one shared block, read in place: every tensor lies in one span
    starts = [t.data_ptr() for t in tensors]
    span = max(p + t.nbytes for p, t in zip(starts, tensors, strict=True)) - min(starts)
    assert span <= sum(t.nbytes + 64 for t in tensors)
    img = batch["observation/image_primary"]
    assert img.shape == (4, 2, 3, 64, 64) and img.dtype == torch.uint8
    assert img.flatten(0, 1).is_contiguous(memory_format=torch.channels_last)  # a view
    (flat,) = numpy_batches(m, 1)
    np.testing.assert_array_equal(
        img.numpy(), flat["observation/image_primary"].transpose(0, 1, 4, 2, 3)
    )
    assert isinstance(batch["task/language_instruction"][0], str)


def test_workers_reuse_the_blocks_of_dropped_batches_and_never_those_held(m):
    with StreamLoader(TorchStream(m), num_workers=2) as loader:
        for _ in range(40):
            next(loader)  # dropped at once
        reused = loader.shared_blocks
        held = [next(loader) for _ in range(20)]
        assert reused <= 2 * (loader.prefetch_factor + 4)  # in flight, not one per batch
        assert loader.shared_blocks >= 20  # a batch still held keeps its block
    del held


def test_float_images_and_the_masks_come_as_the_stream_makes_them(m):
    (batch,) = torch_batches(StreamLoader(TorchStream(m, image_format="float"), num_workers=2), 1)
    img = batch["task/image_primary"]
    assert img.dtype == torch.float32 and -1.0 <= float(img.min()) <= float(img.max()) <= 1.0
    assert batch["action_pad_mask"].dtype == torch.bool
    assert batch["observation/timestep_pad_mask"].shape == (4, 2)


def test_a_saved_state_resumes_to_the_same_batches_with_other_worker_counts(m):
    run, states = [], {}
    with StreamLoader(TorchStream(m), num_workers=2) as loader:
        for i in range(9):
            if i in (0, 4):
                states[i] = json.loads(json.dumps(loader.state_dict()))
            run.append(next(loader))
    assert states[4]["samples"] == 16 and states[4]["source"]["emitted"] == 16
    for workers in (0, 4):
        loader = StreamLoader(TorchStream(m), num_workers=workers)
        loader.load_state_dict(states[4])
        for x, y in zip(run[4:9], torch_batches(loader, 5), strict=True):
            assert_same({k: _np(v) for k, v in x.items()}, y)
    # the numpy stream's state and the loader's are one format
    with Stream(m) as s:
        for _ in range(4):
            next(s)
        numpy_state = s.state()
    assert numpy_state == states[4]


def _np(value):
    if isinstance(value, list):
        arr = np.empty(len(value), object)
        arr[:] = value
        return arr
    return value.numpy()


def test_a_loader_iterated_again_continues_where_it_stopped(m):
    want = numpy_batches(m, 4)
    loader = StreamLoader(TorchStream(m), num_workers=2)
    first = torch_batches(loader, 2)
    second = torch_batches(loader, 2)  # closed in between
    for x, y in zip(want, first + second, strict=True):
        assert_same(x, y)


class Policy(torch.nn.Module):
    """A small image + instruction policy: conv stem on the primary camera, a hashed bag of
    words for the text, an MLP to the action chunk of every window step."""

    def __init__(self, window, horizon, action_dim, words=64):
        super().__init__()
        self.shape = (window, horizon, action_dim)
        self.words = words
        self.stem = torch.nn.Sequential(
            torch.nn.Conv2d(3, 8, 5, stride=4),
            torch.nn.ReLU(),
            torch.nn.AdaptiveAvgPool2d(1),
            torch.nn.Flatten(),
        )
        self.text = torch.nn.EmbeddingBag(words, 8)
        self.head = torch.nn.Linear(16, horizon * action_dim)

    def forward(self, batch):
        img = batch["observation/image_primary"]  # [B, W, 3, h, w] uint8
        b, w = img.shape[:2]
        feat = self.stem(img.flatten(0, 1).float() / 255.0).view(b, w, -1)
        ids = [
            [hash(t) % self.words for t in s.split()] or [0]
            for s in batch["task/language_instruction"]
        ]
        offsets = torch.tensor([0] + [len(x) for x in ids[:-1]]).cumsum(0)
        text = self.text(torch.tensor([i for x in ids for i in x]), offsets)
        x = torch.cat([feat, text[:, None].expand(b, w, -1)], dim=-1)
        return self.head(x).view(b, *self.shape)


def masked_loss(pred, batch):
    mask = batch["action_pad_mask"] & batch["observation/timestep_pad_mask"][:, :, None, None]
    return ((pred - batch["action"]) ** 2 * mask).sum() / mask.sum()


def train(model, opt, loader, steps):
    losses = []
    for _ in range(steps):
        batch = next(loader)
        loss = masked_loss(model(batch), batch)
        opt.zero_grad()
        loss.backward()
        opt.step()
        losses.append(loss.item())
    return losses


def test_a_torch_policy_trains_and_a_resumed_run_continues_with_the_same_batches(m):
    torch.manual_seed(0)
    s = manifest.settings_of(m)
    model = Policy(s.window, s.action_horizon, m["action_dim"])
    opt = torch.optim.Adam(model.parameters(), lr=3e-3)
    ds = TorchStream(m, channels_first=True, augment=False)
    with StreamLoader(ds, num_workers=2) as loader:
        losses = train(model, opt, loader, 25)
        checkpoint = {
            "model": {k: v.clone() for k, v in model.state_dict().items()},
            "opt": copy.deepcopy(opt.state_dict()),  # training on changes it in place
            "stream": json.loads(json.dumps(loader.state_dict())),
        }
        after = train(model, opt, loader, 5)
    assert np.mean(losses[-10:]) < 0.8 * np.mean(losses[:5])  # it learns
    model2 = Policy(s.window, s.action_horizon, m["action_dim"])
    model2.load_state_dict(checkpoint["model"])
    opt2 = torch.optim.Adam(model2.parameters(), lr=3e-3)
    opt2.load_state_dict(checkpoint["opt"])
    loader2 = StreamLoader(TorchStream(m, channels_first=True, augment=False), num_workers=4)
    loader2.load_state_dict(checkpoint["stream"])
    with loader2:
        resumed = train(model2, opt2, loader2, 5)
    np.testing.assert_allclose(resumed, after, rtol=1e-6)


def test_what_it_cannot_serve_is_a_clear_error(m):
    plain = iter(DataLoader(TorchStream(m), batch_size=None, num_workers=2))
    with pytest.raises(OxeError, match="StreamLoader"):  # a plain DataLoader with workers
        next(plain)
    plain._shutdown_workers()  # now: from the garbage collector DataLoader waits 5 s a worker
    with pytest.raises(OxeError, match="does not divide over 3 processes"):
        TorchStream(m, rank=0, world_size=3)
    with pytest.raises(OxeError, match="rank 2 is not one of a world of 2"):
        TorchStream(m, rank=2, world_size=2)
    with pytest.raises(OxeError, match="layout 'flat'"):
        TorchStream(m, layout="flat")
    with pytest.raises(OxeError, match="uint8"):
        TorchStream(m, layout="octo", image_format="float")
    with pytest.raises(OxeError, match="takes a TorchStream"):
        StreamLoader(DataLoader([1]), num_workers=2)
    with pytest.raises(OxeError, match="num_workers -1"):
        StreamLoader(TorchStream(m), num_workers=-1)
    with Stream(m, seed=1) as s:
        next(s)
        other = s.state()
    loader = StreamLoader(TorchStream(m), num_workers=2)
    loader.load_state_dict(other)
    with pytest.raises(OxeError, match="seed 1"):
        next(loader)
    loader.close()


def test_the_cli_and_the_stream_do_not_import_torch():
    code = (
        "import sys\n"
        "import oxe_pipeline.stream, oxe_pipeline.stream.training_stream\n"
        "from oxe_pipeline.app import cli\n"
        "print('torch' in sys.modules)"
    )
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert proc.stdout.strip() == "False"
