"""Resuming the training stream: from a start sample, and from its saved state (exactly the
uninterrupted batches, restorable again, each referenced episode read once, small, replayed when
it holds only a position, refused for other settings)."""

import numpy as np
import pytest

from oxe_pipeline.stream import Stream, episodes, interleave, manifest


@pytest.fixture()
def m(mixed_manifest):
    return manifest.load_manifest(mixed_manifest)


def test_resume_continues_exactly(m):
    with Stream(m) as s:
        run = [next(s) for _ in range(5)]
        state = s.state()
    assert state["samples"] == 20
    with Stream(m, start_sample=12) as s:
        resumed = [next(s) for _ in range(2)]
    _same_batches(run[3:5], resumed)


def _same_batches(a, b):
    for x, y in zip(a, b, strict=True):
        assert x.keys() == y.keys()
        for k in x:
            np.testing.assert_array_equal(x[k], y[k], err_msg=k)


def test_restored_state_gives_exactly_the_uninterrupted_batches(m):
    import json
    import time

    # buffer 300, batch 4: the buffer fills during batch 1; episodes are 16-30 steps
    at = (0, 1, 2, 40, 77, 118)
    run, states = [], {}
    with Stream(m) as s:
        for i in range(124):
            if i in at:
                if i == 40:
                    time.sleep(0.3)  # let the producer run ahead: batches made, not consumed
                    assert len(s._inflight) > 0
                states[i] = json.loads(json.dumps(s.state()))  # round-trips through JSON
            run.append(next(s))
    assert len(states[0]["source"]["buffer"]["t"]) == 0
    assert len(states[1]["source"]["buffer"]["t"]) == 300  # right after the buffer fills
    mid = [d for d in states[77]["source"]["per_dataset"] if d["pending"]]
    assert mid  # some dataset is in the middle of an episode
    for i, state in states.items():
        assert state["samples"] == 4 * i == state["source"]["emitted"]
        with Stream(m, resume=state) as r:
            got = [next(r) for _ in range(6)]
            assert r.replayed == 0
        _same_batches(run[i : i + 6], got)


def test_state_of_a_restored_stream_restores_again(m):
    with Stream(m) as s:
        run = [next(s) for _ in range(30)]
        first = s.state()
    with Stream(m) as s:
        for _ in range(10):
            next(s)
        state = s.state()
    with Stream(m, resume=state) as r:  # most of its buffer is still unread references
        assert r.source.rebuilt_at_restore <= len(m["datasets"])  # (the producer reads on)
        for _ in range(5):
            next(r)
        again = r.state()
    with Stream(m, resume=again) as r2:
        _same_batches(run[15:30], [next(r2) for _ in range(15)])
        assert r2.state()["source"] == first["source"]


def test_restore_reads_each_referenced_episode_once(m, monkeypatch):
    with Stream(m) as s:
        for _ in range(20):
            next(s)
        state = s.state()["source"]
    buf = state["buffer"]
    wanted = set(zip(buf["dataset"], buf["episode"], strict=True)) | {
        (i, d["episode"]) for i, d in enumerate(state["per_dataset"]) if d["pending"]
    }
    read = []
    real = episodes.DatasetFrames.rebuild
    monkeypatch.setattr(
        episodes.DatasetFrames,
        "rebuild",
        lambda self, ep, refs: read.append((self.id, ep)) or real(self, ep, refs),
    )
    source = interleave.SampleSource(m, manifest.settings_of(m), "train", seed=0)
    source.restore(state)
    for _ in range(5000):  # long enough for every restored reference to leave the buffer
        source.next()
    assert not source._unresolved
    assert sorted(read) == sorted(wanted)  # each referenced episode read once
    source.close()


def test_state_is_small_and_holds_no_bytes(m):
    import json

    with Stream(m) as s:
        for _ in range(3):
            next(s)
        state = s.state()
    text = json.dumps(state)
    assert len(text) < 300 * 40 + 20_000  # tens of bytes a buffered frame
    assert "image" not in text


def test_a_state_with_only_samples_is_replayed(m):
    with Stream(m) as s:
        run = [next(s) for _ in range(5)]
    old = {"role": "train", "samples": 12, "seed": 0, "batch_size": 4}  # an old checkpoint's
    with Stream(m, resume=old) as r:
        assert r.replayed == 12
        _same_batches(run[3:5], [next(r) for _ in range(2)])


def test_a_state_for_other_settings_is_refused(m):
    with Stream(m) as s:
        next(s)
        state = s.state()
    with pytest.raises(Exception, match="shuffle buffer of 300"):
        Stream(m, resume=state, shuffle_buffer=200)
    with pytest.raises(Exception, match="seed"):
        Stream(m, resume=state, seed=3)
