"""Near-duplicate signatures of `oxe qa` (oxe_pipeline/stats/qa_near.py): the same episode
re-encoded (JPEG quality 40, a halving resize) or with its actions rounded or noised is a near
copy and shares a bucket key; unrelated episodes are not and rarely do. Pairwise on rendered
episodes of the generated world, through ``check_episode``, and as properties over dtypes."""

from __future__ import annotations

import itertools

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from oxe_pipeline.core import schema
from oxe_pipeline.io import image_codec
from oxe_pipeline.stats import qa_checks as checks
from oxe_pipeline.stats import qa_frames, qa_near
from oxe_pipeline.stats.qa_episode import check_episode, near_duplicates
from oxe_pipeline.synth import defect_edits, scene

SETTINGS = settings(max_examples=60, deadline=None)
N = 24


def _episode(ep: scene.CanonicalEpisode, frames: np.ndarray, action=None) -> dict:
    """A standardized episode dict (``rlds.iter_episodes`` form) of a canonical one."""
    action = ep.action if action is None else action
    return {
        "steps": {
            schema.ACTION_KEY: action.astype(np.float32),
            schema.LANGUAGE_KEY: [b"pick up the block"] * ep.length,
            schema.observation_image_key("primary"): [image_codec.encode_jpeg(f) for f in frames],
        },
        "episode_metadata": {schema.image_flag_path("primary"): True},
    }


@pytest.fixture(scope="module")
def copies():
    """N rendered episodes, each as (original, re-encoded with actions rounded to a millimetre,
    re-encoded with a millimetre of noise on its translation) checked records."""
    rng = np.random.default_rng(0)
    out = []
    for i in range(N):
        ep = scene.make_episode(rng, int(rng.integers(18, 27)))
        frames = scene.render(ep, (64, 64, 3), view="top", tint=(150, 140, 130))
        again = np.stack([defect_edits._reencoded(f, 40) for f in frames])
        noisy = ep.action.copy()
        noisy[:, :3] += rng.normal(0.0, 0.001, (ep.length, 3))
        versions = (
            _episode(ep, frames),
            _episode(ep, again, np.round(ep.action, 3)),
            _episode(ep, again, noisy),
        )
        out.append([check_episode(v, "ds", "train", i, "eef_delta")[0] for v in versions])
    return out


def test_re_encoded_rounded_and_noised_copies_are_near_and_share_a_bucket(copies):
    for original, *near in copies:
        for copy in near:
            assert copy.key != original.key  # not an exact duplicate
            assert near_duplicates(original.signature, copy.signature)
            assert near_duplicates(copy.signature, original.signature)
            assert set(original.near_keys) & set(copy.near_keys)


def test_unrelated_episodes_are_not_near_and_rarely_share_a_bucket(copies):
    pairs = list(itertools.combinations([c[0] for c in copies], 2))
    assert not any(near_duplicates(a.signature, b.signature) for a, b in pairs)
    shared = sum(bool(set(a.near_keys) & set(b.near_keys)) for a, b in pairs)
    assert shared <= 0.02 * len(pairs), shared


def test_the_signature_is_compact_and_keys_are_lsh_bands(copies):
    record = copies[0][0]
    assert len(record.signature) < 2500
    assert len(record.near_keys) == checks.NEAR_BANDS and all(len(k) == 8 for k in record.near_keys)
    assert not near_duplicates(record.signature, b"") and not near_duplicates(b"", b"")


@st.composite
def _action(draw):
    t = draw(st.integers(1, 40))
    a = draw(st.integers(1, 14))
    dtype = draw(st.sampled_from(["float32", "float64", "int16", "uint8", "bool"]))
    if dtype.startswith("float"):
        big = float(np.finfo(np.float32).max) / 4
        values = st.floats(-big, big, width=32)
    elif dtype == "bool":
        values = st.booleans()
    else:
        values = st.integers(int(np.iinfo(dtype).min), int(np.iinfo(dtype).max))
    return np.array(draw(st.lists(values, min_size=t * a, max_size=t * a)), dtype).reshape(t, a)


@SETTINGS
@given(_action(), st.integers(0, 12), st.integers(0, 2**31 - 1))
def test_signatures_over_dtypes_ranges_and_frame_counts(action, frames, seed):
    motion = list(range(action.shape[1] - 1))
    thumbs = np.random.default_rng(seed).integers(0, 256, (frames, *checks.NEAR_THUMB), np.uint8)
    sig = qa_near.signature(action, motion, thumbs)
    steps, width, scale, traj, kept = qa_near.parse(sig)
    assert (steps, width) == action.shape and np.isfinite(scale) and scale > 0
    assert traj.shape == (checks.NEAR_POINTS, width) and len(kept) == min(frames, 6)
    assert qa_near.close(sig, sig) and len(qa_near.near_keys(sig)) == checks.NEAR_BANDS
    longer = qa_near.signature(np.concatenate([action, action[:1]]), motion, thumbs)
    assert not qa_near.close(sig, longer) and not qa_near.close(longer, sig)
    with pytest.raises(ValueError, match="not a near-duplicate signature"):
        qa_near.parse(sig[:-1])


@SETTINGS
@given(_action(), st.integers(0, 3), st.integers(8, 48), st.integers(0, 2**31 - 1))
def test_check_episode_signs_any_valid_episode(action, cameras, side, seed):
    """Any finite actions, with or without a camera of any size: a signature of the episode."""
    rng = np.random.default_rng(seed)
    t = len(action)
    steps = {schema.ACTION_KEY: action, schema.LANGUAGE_KEY: [b"push it"] * t}
    meta = {}
    for role in ("primary", "wrist")[: min(cameras, 2)]:
        frames = rng.integers(0, 256, (t, side, side + 3, 3), np.uint8)
        steps[schema.observation_image_key(role)] = [image_codec.encode_jpeg(f) for f in frames]
        meta[schema.image_flag_path(role)] = True
    record, arrays = check_episode({"steps": steps, "episode_metadata": meta}, "ds", "val", 2, None)
    steps_, width, _, _, frames_ = qa_near.parse(record.signature)
    assert (steps_, width) == action.shape and len(frames_) == (
        min(6, len(qa_frames.sampled_steps(t))) if cameras else 0
    )
    assert near_duplicates(record.signature, record.signature)
    assert arrays.action.dtype == np.float32 and arrays.action.shape == action.shape
