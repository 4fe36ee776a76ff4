"""The checks of `oxe qa` (oxe_pipeline/stats/qa_checks.py): pure functions over one episode's
arrays and frames, as properties over dtypes and ranges: valid data never crashes them, and
what they find is what they say."""

from __future__ import annotations

import io

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st
from PIL import Image

from oxe_pipeline.io import image_codec
from oxe_pipeline.stats import qa_checks as checks
from oxe_pipeline.stats import qa_frames

SETTINGS = settings(max_examples=60, deadline=None)

DTYPES = ("float32", "float64", "int8", "int32", "int64", "uint8", "bool")


@st.composite
def _actions(draw, min_t: int = 1):
    t = draw(st.integers(min_t, 30))
    dtype = draw(st.sampled_from(DTYPES))
    if dtype == "bool":
        return np.array(draw(st.lists(st.booleans(), min_size=7 * t, max_size=7 * t))).reshape(t, 7)
    if dtype.startswith("float"):
        values = st.floats(-1e6, 1e6, width=32)
    else:
        info = np.iinfo(dtype)
        values = st.integers(int(info.min), int(info.max))
    return np.array(draw(st.lists(values, min_size=7 * t, max_size=7 * t)), dtype).reshape(t, 7)


@SETTINGS
@given(_actions())
def test_idle_mask_and_runs_over_dtypes(action):
    motion, grippers, absolute = checks.action_dims("eef_delta", 7)
    assert (motion, grippers, absolute) == ([0, 1, 2, 3, 4, 5], [6], False)
    idle = checks.idle_mask(action, motion, grippers)
    assert idle.dtype == bool and idle.shape == (len(action),)
    a = action.astype(np.float64)
    for t in np.flatnonzero(idle):
        assert np.linalg.norm(a[t, :6]) < checks.IDLE_MOTION_NORM
        assert t == 0 or a[t, 6] == a[t - 1, 6]
    ranges = checks.runs(idle)
    covered = np.zeros(len(idle), bool)
    for s, e in ranges:
        assert 0 <= s < e <= len(idle) and not covered[s:e].any()
        covered[s:e] = True
    assert (covered == idle).all()
    assert all(e1 < s2 for (_, e1), (s2, _) in zip(ranges, ranges[1:], strict=False))
    still = np.zeros_like(action)
    still[:, 6] = action[0, 6]
    assert checks.idle_mask(still, motion, grippers).all()
    assert checks.static_gripper(still, grippers) == (len(action) > checks.SHORT_MAX_STEPS)


@SETTINGS
@given(_actions(min_t=2))
def test_joint_positions_are_idle_when_they_do_not_change(action):
    motion, grippers, absolute = checks.action_dims("joint_position", 8)
    assert (motion, grippers, absolute) == (list(range(7)), [7], True)
    held = np.repeat(np.concatenate([action[:1], action[:1, :1]], axis=1), len(action), 0)
    idle = checks.idle_mask(held, motion, grippers, absolute)
    assert not idle[0] and idle[1:].all()


@SETTINGS
@given(_actions(min_t=1), st.floats(1.0, 1e3))
def test_outlier_bounds_hold_the_bulk_and_catch_a_far_value(action, factor):
    dims = list(range(6))
    lo, hi = checks.outlier_bounds(action, dims)
    assert np.isinf(lo[6]) and np.isinf(hi[6]) and (lo[dims] <= hi[dims]).all()
    a = action.astype(np.float64)
    q_lo, q_hi = np.percentile(a[:, dims], checks.OUTLIER_QUANTILES, axis=0)
    inside = np.all((a[:, dims] >= q_lo) & (a[:, dims] <= q_hi), axis=1)
    assert checks.outlier_steps(a[inside], lo, hi) == 0
    far = a[:1].copy()
    far[0, 0] = hi[0] + factor * (hi[0] - lo[0] + 1.0)
    assert checks.outlier_steps(far, lo, hi) == 1
    empty_lo, empty_hi = checks.outlier_bounds(np.zeros((0, 7)), dims)
    assert np.isinf(empty_lo).all() and np.isinf(empty_hi).all()


_PAD = st.sampled_from(["", " ", "  ", "\t", "\n", " \n "])


@SETTINGS
@given(st.sampled_from(sorted(checks.PLACEHOLDERS)), _PAD, _PAD, st.booleans(), st.booleans())
def test_placeholders_whatever_their_case_and_padding(word, left, right, upper, as_bytes):
    text = left + (word.upper() if upper else word.title()) + right
    assert checks.is_placeholder(text.encode() if as_bytes else text)
    assert checks.placeholder_instruction([b"pick up the red block", text])


@SETTINGS
@given(st.text(alphabet=st.characters(categories=("L",)), min_size=2, max_size=12))
def test_real_instructions_are_not_placeholders(word):
    assert not checks.is_placeholder(f"pick up the {word} block")
    assert checks.placeholder_instruction([]) and not checks.placeholder_instruction(["open it"])


@SETTINGS
@given(
    st.integers(8, 80),
    st.integers(8, 80),
    st.integers(0, 255),
    st.sampled_from(["png", "jpeg", "array"]),
)
def test_constant_frames_are_blank_and_pictures_are_not(h, w, level, encoding):
    flat = np.full((h, w, 3), level, np.uint8)
    gy = np.linspace(0, 1, h)[:, None, None]
    picture = np.clip(60 + 120 * gy + np.zeros((h, w, 3)), 0, 255).astype(np.uint8)
    picture[h // 4 : h // 2, w // 4 : w // 2] = (220, 40, 40)

    def enc(img):
        if encoding == "array":
            return img
        if encoding == "jpeg":
            return image_codec.encode_jpeg(img)
        buf = io.BytesIO()
        Image.fromarray(img).save(buf, format="PNG")
        return buf.getvalue()

    assert qa_frames.is_blank(qa_frames.thumbnail(enc(flat)))
    assert not qa_frames.is_blank(qa_frames.thumbnail(enc(picture)))
    assert qa_frames.frame_signature(enc(picture)) == qa_frames.frame_signature(enc(picture))
    assert (
        len(qa_frames.frame_signature(enc(flat))) == checks.HASH_SIZE[0] * checks.HASH_SIZE[1] * 3
    )


@SETTINGS
@given(st.lists(st.booleans(), min_size=1, max_size=40), st.data())
def test_frozen_runs_need_a_moving_robot(repeated, data):
    rep = np.array(repeated)
    rep[0] = False
    idle = np.array(data.draw(st.lists(st.booleans(), min_size=len(rep), max_size=len(rep))))
    for s, e in qa_frames.frozen_runs(rep, idle):
        assert e - s >= checks.FROZEN_MIN_FRAMES
        assert (0 < s and e < len(rep)) or (s, e) == (0, len(rep))  # inside, or all of it
        assert rep[s + 1 : e].all() and not idle[s : e - 1].any()
    assert qa_frames.frozen_runs(rep, np.ones(len(rep), bool)) == []
    moving = np.zeros(len(rep), bool)
    all_same = np.ones(len(rep), bool)
    all_same[0] = False
    want = [(0, len(rep))] if len(rep) >= checks.FROZEN_MIN_FRAMES else []
    assert qa_frames.frozen_runs(all_same, moving) == want
    assert qa_frames.frozen_throughout(all_same, moving) == want
    assert qa_frames.sampled_steps(len(rep))[-1] == len(rep) - 1


def test_camera_findings_blank_and_frozen_runs():
    rng = np.random.default_rng(0)
    pics = [image_codec.encode_jpeg(rng.integers(0, 255, (16, 16, 3), np.uint8)) for _ in range(12)]
    black = image_codec.encode_jpeg(np.zeros((16, 16, 3), np.uint8))
    frames = pics[:2] + [black] * 2 + pics[4:6] + [pics[6]] * 4 + pics[10:]
    seen = qa_frames.camera_findings(frames, np.zeros(12, bool), wrist=False)
    # two black frames between sampled steps 0 and 4, found through their repeat
    assert seen.blank_frames == 2 and seen.frozen_ranges == [(6, 10)] and seen.frozen_frames == 4
    assert not qa_frames.camera_findings(frames, np.ones(12, bool), wrist=False).frozen_frames
    assert qa_frames.camera_findings(frames, np.zeros(12, bool), wrist=True).frozen_frames == 0
    assert (
        qa_frames.camera_findings([pics[0]] * 5, np.zeros(5, bool), wrist=True).frozen_frames == 5
    )


@SETTINGS
@given(_actions(min_t=1), st.floats(1e-4, 1.0))
def test_a_camera_sees_motion_from_a_millimetre_a_step(action, scale):
    motion, grippers, _ = checks.action_dims("eef_delta", 7)
    still = checks.idle_mask(action, motion, grippers, norm=checks.STILL_MOTION_NORM)
    idle = checks.idle_mask(action, motion, grippers)
    assert still.dtype == bool and (still | ~idle).all()  # idle steps are still ones too
    a = np.zeros((len(action), 7))
    a[:, 0] = scale * checks.STILL_MOTION_NORM
    assert checks.idle_mask(a, motion, grippers, norm=checks.STILL_MOTION_NORM).all() == (
        scale < 1.0
    )


@SETTINGS
@given(_actions(min_t=1), st.integers(1, 29))
def test_first_gripper_change_is_the_first_step_that_differs(action, at):
    first = checks.first_gripper_change(action, [6])
    g = action[:, 6]
    if first is None:
        assert (g == g[0]).all()
    else:
        assert g[first] != g[first - 1] and (g[:first] == g[0]).all()
    held = np.zeros((30, 7))
    held[at:, 6] = 1.0
    assert checks.first_gripper_change(held, [6]) == at
    assert checks.first_gripper_change(held, []) is None


@SETTINGS
@given(st.lists(st.booleans(), min_size=0, max_size=40), st.data())
def test_stalled_runs_are_repeats_while_moving_anywhere(repeated, data):
    rep = np.array(repeated, bool)
    idle = np.array(data.draw(st.lists(st.booleans(), min_size=len(rep), max_size=len(rep))), bool)
    for s, e in checks.stalled_runs(rep, idle):
        assert e - s >= checks.FROZEN_MIN_FRAMES and rep[s + 1 : e].all()
        assert not idle[s : e - 1].any()
    found = checks.stalled_runs(rep, idle)
    assert all((r in found) for r in qa_frames.frozen_runs(rep, idle))  # the camera's are a subset


@SETTINGS
@given(
    st.sampled_from(["n/a", "none", "todo", "null", "task"]),
    st.lists(st.sampled_from([" ", '"', "'", "`", "\t"]), max_size=6),
    st.lists(st.sampled_from([" ", '"', "'", "`", ".", "\t"]), max_size=6),
)
def test_placeholders_in_any_wrapping_of_quotes_trailing_dots_and_spaces(word, left, right):
    text = "".join(left) + word.upper() + "".join(right)
    assert checks.is_placeholder(text)
    assert not checks.is_placeholder(f'"{word} the red block".')


@SETTINGS
@given(st.integers(0, 2**31 - 1), st.floats(0.0, 255.0))
def test_small_thumbs_are_block_means_in_gray_levels(seed, level):
    thumb = np.random.default_rng(seed).uniform(0.0, 255.0, checks.THUMB_SIZE).astype(np.float32)
    small = qa_frames.small_thumb(thumb)
    assert small.shape == checks.NEAR_THUMB and small.dtype == np.uint8
    h, w = checks.NEAR_THUMB
    means = thumb.reshape(h, thumb.shape[0] // h, w, thumb.shape[1] // w).mean(axis=(1, 3))
    assert np.abs(small.astype(np.float64) - means).max() <= 0.5 + 1e-4
    flat = qa_frames.small_thumb(np.full(checks.THUMB_SIZE, level, np.float32))
    assert (flat == np.clip(np.rint(level), 0, 255)).all()
