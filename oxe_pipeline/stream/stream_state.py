"""The saved state of the stream's cheap stages, as plain JSON (small: no image bytes).

Format (``STATE_FORMAT`` 1), the ``source`` item of ``Stream.state()``::

    {"format": 1, "datasets": [names], "episodes": [episodes per dataset part],
     "shuffle_buffer": N, "emitted": samples handed out,
     "rng": G, "block_rng": G | null, "block_used": k,    # the interleave's generator, the
                                                          #   state its current block of
                                                          #   choices was drawn from, k used
     "shuffle_rng": G, "augment_rng": G,
     "per_dataset": [{"rng": G, "order_state": G | null, "epoch": e, "order_used": k,
                      "episode": i | null, "pending": [[t, goal, task], ...]}],
     "buffer": {"dataset": [...], "episode": [...], "t": [...], "goal": [...],
                "task": [...]}}                           # one column entry per held frame

G is a numpy PCG64 ``bit_generator.state`` with its two 128-bit integers as decimal strings.
A frame reference is (dataset id, episode index in its EpisodeIndex, step t, goal index, task:
bit 0 keeps the goal image, bit 1 the language); ``pending`` are the not yet emitted frames of
the episode a dataset is expanding, ``order_state`` the state its epoch's order was drawn from
(the order is drawn again on restore, so nothing per episode is stored).
"""

from __future__ import annotations

from typing import Any

from oxe_pipeline.core.errors import OxeError

STATE_FORMAT = 1
BUFFER_COLUMNS = ("dataset", "episode", "t", "goal", "task")


def encode_rng(state: dict | None) -> dict | None:
    if state is None:
        return None
    inner = state["state"]
    return {
        "bit_generator": state["bit_generator"],
        "state": str(inner["state"]),
        "inc": str(inner["inc"]),
        "has_uint32": int(state["has_uint32"]),
        "uinteger": int(state["uinteger"]),
    }


def decode_rng(data: dict | None) -> dict | None:
    if data is None:
        return None
    return {
        "bit_generator": data["bit_generator"],
        "state": {"state": int(data["state"]), "inc": int(data["inc"])},
        "has_uint32": int(data["has_uint32"]),
        "uinteger": int(data["uinteger"]),
    }


def encode(
    snapshot: tuple, refs: list[tuple], names: list[str], episodes: list[int], buffer_size: int
) -> dict[str, Any]:
    """A SampleSource snapshot (``SampleSource._snapshot``) and its buffer references -> JSON."""
    emitted, rng, block_rng, block_used, shuffle_rng, augment_rng, per_dataset = snapshot
    datasets = []
    for d_rng, order_state, epoch, order_used, episode, frame_refs, pos in per_dataset:
        datasets.append(
            {
                "rng": encode_rng(d_rng),
                "order_state": encode_rng(order_state),
                "epoch": int(epoch),
                "order_used": int(order_used),
                "episode": None if episode is None else int(episode),
                "pending": [list(r) for r in frame_refs[pos:]],
            }
        )
    columns = list(zip(*refs, strict=True)) if refs else [()] * len(BUFFER_COLUMNS)
    return {
        "format": STATE_FORMAT,
        "datasets": list(names),
        "episodes": [int(n) for n in episodes],
        "shuffle_buffer": int(buffer_size),
        "emitted": int(emitted),
        "rng": encode_rng(rng),
        "block_rng": encode_rng(block_rng),
        "block_used": int(block_used),
        "shuffle_rng": encode_rng(shuffle_rng),
        "augment_rng": encode_rng(augment_rng),
        "per_dataset": datasets,
        "buffer": {
            k: [int(v) for v in col] for k, col in zip(BUFFER_COLUMNS, columns, strict=True)
        },
    }


def decode(state: dict[str, Any]) -> dict[str, Any]:
    """JSON (``encode``) -> the same with generator states and the buffer's references as
    tuples, checked for its format."""
    if state.get("format") != STATE_FORMAT:
        raise OxeError(f"stream state format {state.get('format')!r} is not {STATE_FORMAT}")
    buf = state["buffer"]
    refs = list(zip(*(buf[k] for k in BUFFER_COLUMNS), strict=True))
    return {
        **state,
        "rng": decode_rng(state["rng"]),
        "block_rng": decode_rng(state["block_rng"]),
        "shuffle_rng": decode_rng(state["shuffle_rng"]),
        "augment_rng": decode_rng(state["augment_rng"]),
        "buffer": [tuple(int(v) for v in r) for r in refs],
        "per_dataset": [
            {
                "rng_state": decode_rng(d["rng"]),
                "order_state": decode_rng(d["order_state"]),
                "epoch": d["epoch"],
                "order_used": d["order_used"],
                "episode": d["episode"],
                "pending": [tuple(r) for r in d["pending"]],
            }
            for d in state["per_dataset"]
        ],
    }


def undo(refs: list[tuple], journals: list[list]) -> list[tuple]:
    """Buffer references taken back over ``journals`` (the buffer changes of the batches made
    after the wanted position, oldest first; ``ShuffleBuffer.journal``), in place."""
    for journal in reversed(journals):
        for slot, old in reversed(journal):
            if old is None:
                refs.pop()  # an append while filling: the last slot
            else:
                refs[slot] = old
    return refs
