"""layout="octo": the batch Octo's own loader (make_interleaved_dataset) yields, checked against
the keys, dtypes and shapes Octo's code documents and makes (octo-models/octo at 241fb35,
octo/data/dataset.py, traj_transforms.py, obs_transforms.py, utils/goal_relabeling.py,
utils/task_augmentation.py; Octo itself needs TensorFlow and dlimp and is not installed here),
and the meaning of each index and mask against a re-computation from the flat batch."""

import numpy as np
import pytest

from oxe_pipeline.stream import Stream, interleave, manifest, octo_layout

B, W, H, A = 4, 2, 4, 7  # the mixed manifest: batch 4, window 2, chunk 4, 7 action dims
PRIMARY, WRIST = (64, 64), (32, 32)

# Octo's batch with primary + wrist cameras, language, no proprio (its pretraining config)
OCTO_BATCH = {
    "observation/image_primary": (np.uint8, (B, W, *PRIMARY, 3)),
    "observation/image_wrist": (np.uint8, (B, W, *WRIST, 3)),
    "observation/timestep": (np.int32, (B, W)),  # tf.range(traj_len), history-gathered
    "observation/pad_mask_dict/image_primary": (bool, (B, W)),
    "observation/pad_mask_dict/image_wrist": (bool, (B, W)),
    "observation/pad_mask_dict/timestep": (bool, (B, W)),
    "observation/timestep_pad_mask": (bool, (B, W)),  # chunk_act_obs
    "observation/task_completed": (bool, (B, W, H)),  # chunk_act_obs
    "task/language_instruction": (object, (B,)),  # tf.string -> bytes
    "task/image_primary": (np.uint8, (B, *PRIMARY, 3)),  # goal_relabeling.uniform
    "task/image_wrist": (np.uint8, (B, *WRIST, 3)),
    "task/timestep": (np.int32, (B,)),
    "task/pad_mask_dict/language_instruction": (bool, (B,)),
    "task/pad_mask_dict/image_primary": (bool, (B,)),
    "task/pad_mask_dict/image_wrist": (bool, (B,)),
    "task/pad_mask_dict/timestep": (bool, (B,)),
    "action": (np.float32, (B, W, H, A)),
    "action_pad_mask": (bool, (B, W, H, A)),
    "dataset_name": (object, (B,)),  # tf.repeat(name, traj_len) -> bytes
}


@pytest.fixture()
def m(mixed_manifest):
    return manifest.load_manifest(mixed_manifest)


def flatten(tree, prefix=""):
    out = {}
    for key, value in tree.items():
        if isinstance(value, dict):
            out.update(flatten(value, f"{prefix}{key}/"))
        else:
            out[f"{prefix}{key}"] = value
    return out


def both(m, n, **kw):
    """n batches in the flat layout and the same n in Octo's."""
    with Stream(m, **kw) as s:
        flat = [next(s) for _ in range(n)]
    with Stream(m, layout="octo", **kw) as s:
        octo = [next(s) for _ in range(n)]
    return flat, octo


def test_the_batch_has_octos_keys_dtypes_and_shapes(m):
    _, octo = both(m, 3)
    for batch in octo:
        got = flatten(batch)
        assert set(got) == set(OCTO_BATCH)
        for key, (dtype, shape) in OCTO_BATCH.items():
            assert got[key].dtype == np.dtype(dtype), key
            assert got[key].shape == shape, key
        assert all(isinstance(x, bytes) for x in got["task/language_instruction"])
        assert set(got["dataset_name"]) <= {
            b"bridge_dataset",
            b"taco_play",
            b"fractal20220817_data",
        }


def octo_task_completed(t, goal):
    """Octo's chunk_act_obs, as its TensorFlow code writes it (meshgrid over t, w, h)."""
    tt, w, h = np.meshgrid(np.atleast_1d(t), np.arange(W), np.arange(H), indexing="ij")
    return (goal - (tt - (W + 1) + w + h) <= 0)[0]


def test_indices_and_masks_mean_what_they_mean_in_octo(m):
    flat, octo = both(m, 12)  # 48 samples: early steps, ends of episodes, both task kinds
    seen_history_pad = seen_lang_only = False
    for f, o in zip(flat, octo, strict=True):
        obs, task = o["observation"], o["task"]
        ts = obs["timestep"]
        np.testing.assert_array_equal(obs["timestep_pad_mask"], f["observation/timestep_pad_mask"])
        for b in range(B):
            t = int(ts[b, -1])
            # history: t-W+1 .. t, clamped at 0, padded where it reaches before the start
            np.testing.assert_array_equal(ts[b], np.maximum(np.arange(t - W + 1, t + 1), 0))
            np.testing.assert_array_equal(
                obs["timestep_pad_mask"][b], np.arange(t - W + 1, t + 1) >= 0
            )
            goal = int(task["timestep"][b])
            assert goal >= t
            kept = bool(
                f["task/pad_mask_dict/image_primary"][b] or f["task/pad_mask_dict/image_wrist"][b]
            )
            lang = bool(task["pad_mask_dict"]["language_instruction"][b])
            assert (task["language_instruction"][b] != b"") == lang
            seen_lang_only |= lang and not kept
            completed = octo_task_completed(t, goal)
            np.testing.assert_array_equal(obs["task_completed"][b], completed)
            dims = f["action_pad_mask"][b, -1, 0]
            np.testing.assert_array_equal(o["action_pad_mask"][b], dims & ~completed[..., None])
            for role in ("primary", "wrist"):
                has = f[f"observation/pad_mask_dict/image_{role}"][b].any()
                assert (obs["pad_mask_dict"][f"image_{role}"][b] == has).all()
                if has and not obs["timestep_pad_mask"][b].all():  # the first image repeated
                    seen_history_pad = True
                    img = obs[f"image_{role}"][b]
                    first = int(np.argmax(obs["timestep_pad_mask"][b]))
                    for j in range(first):
                        np.testing.assert_array_equal(img[j], img[first])
        assert obs["pad_mask_dict"]["timestep"].all() and task["pad_mask_dict"]["timestep"].all()
    assert seen_history_pad and seen_lang_only


def test_actions_past_the_episode_end_repeat_the_last_one(m):
    flat, octo = both(m, 12)
    seen = False
    for f, o in zip(flat, octo, strict=True):
        valid = f["action_pad_mask"].any(axis=-1)  # the chunk step lies in the episode
        for b, w in zip(*np.nonzero(~valid.all(axis=2)), strict=True):
            last = int(np.flatnonzero(valid[b, w])[-1])
            for h in range(last + 1, H):
                np.testing.assert_array_equal(o["action"][b, w, h], o["action"][b, w, last])
                seen = True
        np.testing.assert_array_equal(o["action"][valid], f["action"][valid])
    assert seen


def test_a_language_only_task_points_at_the_last_step(m):
    """Octo's delete_task_conditioning: without the goal image, task/timestep is the last
    step of the episode; the frame's episode length is read where the frame is whole."""
    s = manifest.settings_of(m)
    source = interleave.SampleSource(m, s, "train", seed=0)
    checked = 0
    for _ in range(200):
        frame, _ = source.next()
        length = len(source.indexes[frame["dataset"]].read(frame["ref"][1])["steps"]["action"])
        assert octo_layout._episode_length(frame) == length
        (info,) = octo_layout.row_info([(frame, None)])
        want = frame["goal_index"] if frame["use_goal"] else length - 1
        assert tuple(info) == (frame["t"], want)
        checked += not frame["use_goal"]
    source.close()
    assert checked > 0


def test_the_same_images_and_actions_as_the_flat_layout(m):
    flat, octo = both(m, 4)
    for f, o in zip(flat, octo, strict=True):
        for role in ("primary", "wrist"):
            np.testing.assert_array_equal(o["task"][f"image_{role}"], f[f"task/image_{role}"])
            real = f[f"observation/pad_mask_dict/image_{role}"]
            np.testing.assert_array_equal(
                o["observation"][f"image_{role}"][real], f[f"observation/image_{role}"][real]
            )
        assert [x.decode() for x in o["dataset_name"]] == list(f["dataset_name"])


def test_the_torch_loader_gives_the_same_octo_batches(m):
    torch = pytest.importorskip("torch", reason="torch is the optional extra oxe-pipeline[torch]")
    from oxe_pipeline.stream.torch_dataset import StreamLoader, TorchStream

    _, want = both(m, 4)
    with StreamLoader(TorchStream(m, layout="octo"), num_workers=2) as loader:
        got = [flatten(next(loader)) for _ in range(4)]
    for w, g in zip(want, got, strict=True):
        w = flatten(w)
        assert set(w) == set(g)
        for key, value in w.items():
            if value.dtype == object:
                assert g[key] == list(value), key
            else:
                assert isinstance(g[key], torch.Tensor)
                np.testing.assert_array_equal(g[key].numpy(), value, err_msg=key)
