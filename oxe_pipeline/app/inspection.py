"""`oxe inspect`: statistics of datasets and mixtures as tables, JSON and plots."""

from __future__ import annotations

from typing import Any


def _fmt(v: float) -> str:
    return f"{v: .4g}"


def dataset_report(path: str, st: dict[str, Any], from_cache: bool) -> str:
    """A readable summary of one standardized dataset's statistics."""
    lines = [f"{st.get('dataset')}  ({path})"]
    lines.append(
        f"  {st['num_trajectories']} episodes, {st['num_transitions']} transitions (split {st.get('split_basis')}); "
        f"skipped {st.get('num_skipped', 0)}; statistics {'cached' if from_cache else 'computed'} [{st.get('fingerprint')}]"
    )
    if st["num_trajectories"] == 0:
        return "\n".join(lines)
    el = st["episode_length"]
    lang = st["language"]
    cams = st["cameras"]
    lines.append(f"  episode length: min {el['min']}, median {el['median']:g}, max {el['max']}")
    lines.append(
        f"  language: {lang['episode_share']:.0%} of episodes, {lang['frame_share']:.0%} of frames, "
        f"{lang['distinct_instructions']} distinct instructions"
    )
    lines.append(
        f"  cameras: real primary in {cams['primary_share']:.0%} of episodes, real wrist in {cams['wrist_share']:.0%}"
    )
    for dim, g in st.get("gripper", {}).items():
        kind = "binary" if g["binary"] else "continuous"
        lines.append(
            f"  gripper (dim {dim}): {g['open_share']:.0%} open, {g['closed_share']:.0%} closed, {kind}"
        )
    for field in ("action", "proprio"):
        s = st[field]
        lines.append(f"  {field}:")
        lines.append(
            f"    {'dim':>3} {'mean':>10} {'std':>10} {'min':>10} {'q01':>10} {'q99':>10} {'max':>10}  notes"
        )
        for d in range(len(s["mean"])):
            notes = []
            if d in st["zero_variance"][field]:
                notes.append("zero variance")
            if not s.get("mask", [True] * len(s["mean"]))[d]:
                notes.append("not normalized")
            vals = " ".join(
                f"{_fmt(s[k][d]):>10}" for k in ("mean", "std", "min", "q01", "q99", "max")
            )
            lines.append(f"    {d:>3} {vals}  {', '.join(notes)}")
    return "\n".join(lines)


def mixture_report(resolution) -> str:
    """A readable table of a resolved mixture."""
    r = resolution
    rows = sorted(r.datasets, key=lambda d: -d.share)
    lines = [
        f"mixture {r.mixture.name}: {len(rows)} datasets ({'size-balanced' if r.mixture.balance else 'weights as given'})"
    ]
    lines.append(
        f"  {'dataset':44} {'mult':>6} {'transitions':>12} {'episodes':>9} {'share':>7} {'wrist':>6} {'lang':>6}  source"
    )
    for d in rows:
        src = (
            "data"
            if d.source.startswith("data")
            else ("catalog (estimate)" if d.estimated else "catalog")
        )
        eps = "-" if d.episodes is None else str(d.episodes)
        lines.append(
            f"  {d.name[:44]:44} {d.multiplier:6.3g} {d.transitions:12d} {eps:>9} {d.share:7.1%} {d.has_wrist:6.0%} {d.has_language:6.0%}  {src}"
        )
    lines.append(
        f"  sampled frames with a wrist camera: {r.wrist_share:.1%}; with language: {r.language_share:.1%}"
    )
    for name, reason in r.excluded:
        lines.append(f"  excluded {name}: {reason}")
    return "\n".join(lines)
