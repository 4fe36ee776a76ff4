"""Planted data-quality defects: generated datasets whose flaws are known, at three levels of
difficulty, for `oxe qa`'s tests, its evaluation (benchmarks/qa_eval.py) and the demo's bad
dataset.

Defects are planted on the canonical episode (``scene.CanonicalEpisode``) before the generator
writes it in a dataset's raw schema, so they survive conversion wherever the standardizer keeps
the raw actions (fractal20220817_data, taco_play, kuka, viola; not bridge_dataset, whose actions
are relabelled from the state: ``survives`` says which kinds a standardizer keeps). Nothing here
reads a detector or its thresholds: the amounts are the generated world's (``scene``: MAX_STEP
= 0.05 m a step, 1 mm of motion noise, gray levels) and a real sensor's. Each kind, its levels
(easy / middle / hard) and the flags `oxe qa` should raise:

===============  ================================  ===========================  =============
kind             easy                              middle / hard                expected
===============  ================================  ===========================  =============
duplicate        an exact copy of an earlier       re-encoded (JPEG q40, half   duplicate /
                 clean episode                     size and back), actions      near_duplicate
                                                   rounded to 1 mm / re-encoded
                                                   with 1 mm of noise on them
idle             pose held 10 steps                4 steps / 4 steps trembling  idle
                                                   0.05 mm (encoder noise)
blank_frames     4-8 frames black                  dark (3%, 1 level noise) /   blank_frames
                                                   contrast cut to 10%
frozen_frames    primary: 10 frames repeat one;    4 frames / 4 frames with 2   frozen_frames
                 wrist: its first, throughout      levels of noise (re-encoded)
placeholder_...  ""                                "n/a", "None", "TODO" ... /  placeholder_...
                                                   quoted, padded, dotted
short            1 step                            2 steps / 3 steps            short
outlier_action   one dx or dy at +-1.0 (20x        +-0.2 (4x) / +-0.1 (2x)      outlier_action
                 MAX_STEP)
static_gripper   held open throughout              closed / half open           static_gripper
clipped          dz held at the controller's       4 steps / 2 steps            clipped
                 limit -1.2 MAX_STEP, 6 steps
action_jump      one approach step's dx or dy      0.6 / 0.3 MAX_STEP           action_jump
                 flipped to MAX_STEP the other way
frozen_proprio   the proprio repeats one reading   4 steps / 4 steps re-sent    frozen_proprio
                 10 steps while the robot moves    with 0.1 mm of noise
random_actions   the motion replaced by uniform noise (any level), the      (none: QA cannot
                 gripper commands shuffled (images kept)                    see it; Re-Mix can)
===============  ==========================================================  ==============

Clipped episodes of one dataset share the limit (a controller's limit is the dataset's, not an
episode's). Besides the episodes' defects a dataset may get a stuck proprio sensor
(``STUCK_SENSORS``: dim 2, the height, reads 0 / is stuck at 0.3 m / stuck at 0.3 m flickering
by one count of a 16-bit converter over +-1 m) in every episode, and a wrong
dataset_statistics.json (``defect_stats``), each reported once per dataset.

``generate_with_defects(name, out_dir, plan)`` writes the dataset and ``planted_defects.json``
(the ground truth) next to its shards; ``plan_defects`` picks which episodes get what.
"""

from __future__ import annotations

import dataclasses
import zlib
from collections.abc import Sequence

import numpy as np

from oxe_pipeline.core import files
from oxe_pipeline.core.errors import OxeError
from oxe_pipeline.synth import defect_edits as edits
from oxe_pipeline.synth import samples, scene
from oxe_pipeline.synth.defect_plants import CLIP_LIMIT, PLACEHOLDER_TEXTS, PLANTS

__all__ = ["CLIP_LIMIT", "PLACEHOLDER_TEXTS"]  # re-exported with the plants' other amounts
from standardizers import registry
from standardizers.spec import Standardizer

TRUTH_FILE = "planted_defects.json"
DATASET_TRUTH_FILE = "planted_dataset_defects.json"
LEVELS = ("easy", "middle", "hard")
EXPECTED_FLAGS: dict[str, frozenset[str]] = {
    "duplicate": frozenset({"duplicate"}),
    "idle": frozenset({"idle"}),
    "blank_frames": frozenset({"blank_frames"}),
    "frozen_frames": frozenset({"frozen_frames"}),
    "placeholder_instruction": frozenset({"placeholder_instruction"}),
    "short": frozenset({"short"}),
    "outlier_action": frozenset({"outlier_action"}),
    "static_gripper": frozenset({"static_gripper"}),
    "clipped": frozenset({"clipped"}),
    "action_jump": frozenset({"action_jump"}),
    "frozen_proprio": frozenset({"frozen_proprio"}),
    "random_actions": frozenset(),
}
KINDS = tuple(EXPECTED_FLAGS)
# flags that describe a planted kind as rightly as its own: a one-step spike is an outlier when
# it lands beyond the dataset's range and a sudden jump when it stays inside (right, not required)
ALSO_RIGHT: dict[str, frozenset[str]] = {
    "outlier_action": frozenset({"action_jump"}),
    "action_jump": frozenset({"outlier_action"}),
}
# kinds planted on the actions or the proprio: a standardizer that computes its actions from
# the state (bridge_dataset's relabelled deltas) does not keep them as planted
STATE_KINDS = frozenset(
    {"outlier_action", "clipped", "action_jump", "frozen_proprio", "random_actions"}
)
# a dataset-wide stuck proprio sensor per level: (dim, value, flicker)
STUCK_SENSORS = {"easy": (2, 0.0, 0.0), "middle": (2, 0.3, 0.0), "hard": (2, 0.3, 2.0 / 65536)}


def expected_flags(kind: str, level: str = "easy") -> frozenset[str]:
    """The flags `oxe qa` should give an episode planted with ``kind`` at ``level``: a copy
    that is not byte-for-byte the same (middle, hard) is a near duplicate."""
    if kind == "duplicate" and level != "easy":
        return frozenset({"near_duplicate"})
    return EXPECTED_FLAGS[kind]


def action_from_state(std: Standardizer) -> bool:
    """Whether a standardizer computes its motion actions from the fields its proprio reads
    (bridge_dataset: deltas of observation/state): then what is planted on the actions does
    not reach the standardized data, and what is planted on the proprio moves the actions."""
    exprs = std.expressions()
    proprio = {r.path for r in exprs["proprio"].refs()} if "proprio" in exprs else set()
    motion = {
        r.path
        for name, e in exprs.items()
        if name.startswith("action.") and "gripper" not in name
        for r in e.refs()
    }
    return bool(proprio & motion)


def survives(kind: str, std: Standardizer | None) -> bool:
    """Whether a defect of ``kind`` planted for a dataset of standardizer ``std`` reaches its
    standardized data as planted (a placeholder instruction does not where the standardizer
    blanks the language, nor a state kind where it computes the actions from the state)."""
    if std is None:
        return True
    if kind == "placeholder_instruction":
        return std.language is not None
    return kind not in STATE_KINDS or not action_from_state(std)


@dataclasses.dataclass(frozen=True)
class Defect:
    """One planted defect: its kind (a key of EXPECTED_FLAGS), for a duplicate the (split,
    index) of the clean episode it copies, and its level (one of LEVELS)."""

    kind: str
    source: tuple[str, int] | None = None
    level: str = "easy"


# ---------------------------------------------------------------------------------- a plan


def plan_defects(
    episodes: dict[str, int],
    counts: dict[str, int],
    *,
    seed: int = 0,
    keep_clean: int = 2,
    level: str = "easy",
) -> dict[tuple[str, int], Defect]:
    """Which episodes get which defect. In: split -> episode count (as ``generate_dataset``
    takes it, the first split first), kind -> how many episodes, the level of all of them.
    The first ``keep_clean`` episodes of the first split stay clean: they are what duplicates
    copy (in turn). Out: (split, index) -> Defect, deterministic by seed. OxeError when there
    are too few episodes or a kind or level is unknown."""
    unknown = sorted(set(counts) - set(KINDS))
    if unknown:
        raise OxeError(f"unknown defect kind(s) {', '.join(unknown)}; known: {', '.join(KINDS)}")
    if level not in LEVELS:
        raise OxeError(f"unknown defect level {level!r}; known: {', '.join(LEVELS)}")
    first = next(iter(episodes))
    slots = [(s, i) for s, n in episodes.items() for i in range(n) if s != first or i >= keep_clean]
    wanted = sum(counts.values())
    if wanted > len(slots) or (counts.get("duplicate") and keep_clean < 1):
        raise OxeError(f"{wanted} defects need more than {len(slots)} plantable episodes")
    order = np.random.default_rng([seed, 16]).permutation(len(slots))
    plan, k, copies = {}, 0, 0
    for kind in KINDS:
        for _ in range(counts.get(kind, 0)):
            slot = slots[int(order[k])]
            k += 1
            source = (first, copies % keep_clean) if kind == "duplicate" else None
            copies += kind == "duplicate"
            plan[slot] = Defect(kind, source, level)
    return plan


# ------------------------------------------------------------------- one episode, one kind


CAMERA_KINDS = ("duplicate", "blank_frames", "frozen_frames")


class DefectPlanter:
    """The ``plant`` hook of ``samples.generate_dataset`` for a plan: called with each
    canonical episode in generation order, returns it with its planted defect. ``roles``: the
    cameras camera defects take turns on. ``stuck``: the level of a stuck proprio sensor in
    every episode (``STUCK_SENSORS``; None: none). ``tail``: the steps the standardizer drops
    at an episode's end (bridge_dataset's last), which a short episode gets extra. ``truth``: (split, index) -> expected QA
    flags of every planted episode; ``dataset_truth``: the dataset-level ones."""

    def __init__(
        self,
        plan: dict[tuple[str, int], Defect],
        *,
        seed: int = 0,
        roles: Sequence[str] = ("primary",),
        stuck: str | None = None,
        tail: int = 0,
    ):
        self.plan = dict(plan)
        self.tail = tail
        self.seed = seed
        self.roles = tuple(roles)
        self.stuck = stuck
        self._clean: dict[tuple[str, int], scene.CanonicalEpisode] = {}
        self._turn = dict.fromkeys(CAMERA_KINDS, 0)

    @property
    def truth(self) -> dict[tuple[str, int], set[str]]:
        """(split, index) -> the flags `oxe qa` should give each planted episode."""
        return {slot: set(expected_flags(d.kind, d.level)) for slot, d in self.plan.items()}

    @property
    def accepted(self) -> dict[tuple[str, int], set[str]]:
        """(split, index) -> every flag that is right for each planted episode (``truth``'s
        and ``ALSO_RIGHT``'s)."""
        return {
            slot: set(expected_flags(d.kind, d.level) | ALSO_RIGHT.get(d.kind, frozenset()))
            for slot, d in self.plan.items()
        }

    @property
    def dataset_truth(self) -> list[dict]:
        """The dataset-level defects planted: [{flag, field, dims, level}]."""
        if self.stuck is None:
            return []
        dim = STUCK_SENSORS[self.stuck][0]
        return [
            {"flag": "constant_dimension", "field": "proprio", "dims": [dim], "level": self.stuck}
        ]

    def _role(self, kind: str) -> str:
        if kind not in self._turn:
            return self.roles[0]
        role = self.roles[self._turn[kind] % len(self.roles)]
        self._turn[kind] += 1
        return role

    def __call__(self, ep: scene.CanonicalEpisode, split: str, index: int):
        if self.stuck is not None:
            dim, value, flicker = STUCK_SENSORS[self.stuck]
            ep = edits.with_proprio_edit(ep, edits.held_column(dim, value, flicker=flicker))
        defect = self.plan.get((split, index))
        if defect is None:
            self._clean[(split, index)] = ep
            return ep
        rng = np.random.default_rng([self.seed, zlib.crc32(split.encode()), index, 17])
        return PLANTS[defect.kind](self, ep, defect, rng, self._role(defect.kind))


def write_truth(path: str, plan: dict[tuple[str, int], Defect], dataset: Sequence[dict] = ()):
    """Write the ground truth of a plan to ``path/planted_defects.json``: a list of {split,
    index, defect, level, source, flags, also_right} sorted by (split, index); and the dataset-level
    defects (when any) to ``path/planted_dataset_defects.json``. Returns the first file."""
    rows = [
        {
            "split": s,
            "index": i,
            "defect": d.kind,
            "level": d.level,
            "source": list(d.source) if d.source else None,
            "flags": sorted(expected_flags(d.kind, d.level)),
            "also_right": sorted(ALSO_RIGHT.get(d.kind, ())),
        }
        for (s, i), d in sorted(plan.items())
    ]
    target = files.join(path, TRUTH_FILE)
    files.write_json_atomically(target, rows)
    if dataset:
        files.write_json_atomically(files.join(path, DATASET_TRUTH_FILE), list(dataset))
    return target


def read_truth(path: str, also_right: bool = False) -> dict[tuple[str, int], set[str]]:
    """The ground truth ``write_truth`` left in dataset dir ``path``: (split, index) -> flags
    (with ``also_right``: the flags that are right as well, ``ALSO_RIGHT``)."""
    rows = files.read_json(files.join(path, TRUTH_FILE))
    return {
        (r["split"], int(r["index"])): set(r["flags"])
        | set(r.get("also_right", []) if also_right else [])
        for r in rows
    }


def generate_with_defects(
    name: str,
    out_dir: str,
    plan: dict[tuple[str, int], Defect],
    *,
    roles: Sequence[str] = ("primary",),
    seed: int = 0,
    stuck: str | None = None,
    **generate_kwargs,
) -> tuple[str, dict[tuple[str, int], set[str]]]:
    """``samples.generate_dataset(name, out_dir, ...)`` with the plan's defects planted (and a
    stuck proprio sensor of level ``stuck`` in every episode), its ground truth written beside
    the shards. Out: (dataset path, (split, index) -> flags)."""
    std = registry.entries().get(name)
    tail = int(bool(getattr(std, "drop_last_step", False)))
    planter = DefectPlanter(plan, seed=seed, roles=roles, stuck=stuck, tail=tail)
    path = samples.generate_dataset(name, out_dir, seed=seed, plant=planter, **generate_kwargs)
    write_truth(path, plan, planter.dataset_truth)
    return path, planter.truth
