"""The declarative standardizer: a dataset's datasheet, and the pure function it implies.

A ``Standardizer`` says which raw camera plays which role, where each action component comes
from (expressions of ``standardizers.expr``), which gripper rule makes the gripper absolute
(``standardizers.gripper``), the proprio layout and the language source. ``standardize`` turns
one raw episode (flat numpy dicts, images still encoded) into the standard schema's arrays;
decoding and resizing images is the converter's job, not this module's.
"""

from __future__ import annotations

import dataclasses
from typing import Any

import numpy as np

from oxe_pipeline.core.errors import EpisodeError, SpecError
from oxe_pipeline.core.schema import ACTION_ENCODINGS, as_text
from standardizers import expr as E
from standardizers.gripper import get_rule
from standardizers.motion import ProprioPose
from standardizers.parts import (  # re-exported: the datasheets import them from here
    ActionLayout,
    Cameras,
    Gripper,
    bimanual_joint_position,
    eef_delta,
    joint_position,
)
from standardizers.rejection import Rejection as Rejection  # re-exported: registry entries

__all__ = [
    "ActionLayout",
    "Cameras",
    "Gripper",
    "Rejection",
    "Standardizer",
    "bimanual_joint_position",
    "eef_delta",
    "joint_position",
]


@dataclasses.dataclass(frozen=True)
class Standardizer:
    """One dataset's standardization, declared.

    name: the raw dataset name (registry key); version: bump when the output would change;
    robot: what collected it; cameras: role -> raw key; action: an ActionLayout; proprio: an
    expression or None (stored as one zero column); language: a step key, ``codepoints(key)`` or
    None (blank); drop_last_step: the last step has no successor (relabelling from state);
    subsample: keep every k-th step (e.g. 50 Hz ALOHA -> 10 Hz), applied before anything else;
    drop_first_step: the first step is not a real transition (e.g. an all-zero action);
    keep_episode_if: a boolean episode-level field by name (``success``: found top-level or under
    ``episode_metadata/``); episodes where it is false are left out and counted (``num_filtered``);
    depth: role -> raw depth key, recorded for the datasheet (the standard schema carries no
    depth, as Octo's pretraining loads none); sources: where each convention comes from;
    notes: what a curator should know; motion: where the proprio holds the end-effector pose
    (``standardizers.motion``; read by motion QA, decides no output byte; None: undeclared).
    """

    name: str
    version: str
    robot: str
    cameras: Cameras
    action: ActionLayout
    proprio: str | None
    language: str | None
    sources: tuple[str, ...]
    drop_last_step: bool = False
    subsample: int = 1
    drop_first_step: bool = False
    keep_episode_if: str | None = None
    depth: dict[str, str] = dataclasses.field(default_factory=dict)
    notes: str = ""
    motion: ProprioPose | None = dataclasses.field(default=None, repr=False)

    # ------------------------------------------------------------------ derived, cached views
    def expressions(self) -> dict[str, E.Expr]:
        """Every parsed expression by the part it feeds (``action.translation``, ``proprio``...)."""
        out: dict[str, E.Expr] = {}
        for name, part, _ in self.action.parts:
            text = part.source if isinstance(part, Gripper) else part
            if text is not None:
                out[f"action.{name}"] = _parse(self.name, f"action.{name}", text)
        if self.proprio:
            out["proprio"] = _parse(self.name, "proprio", self.proprio)
        return out

    @property
    def language_key(self) -> str | None:
        """The raw key the instruction is read from (without ``codepoints(...)``)."""
        if self.language is None:
            return None
        text = self.language.strip()
        if text.startswith("codepoints(") and text.endswith(")"):
            return text[len("codepoints(") : -1].strip()
        return text

    def camera_roles(self, include_secondary: bool = False) -> tuple[str, ...]:
        """Roles written to the output: primary and wrist always (padded if absent); secondary
        only when asked for and mapped (Octo pretrains on primary + wrist only)."""
        return tuple(
            r for r, key in self.cameras.items() if r != "secondary" or (include_secondary and key)
        )

    # ------------------------------------------------------------------------- validation
    def check_definition(self) -> None:
        """Validate the declaration on its own (no source needed). Raises SpecError."""
        if self.action.encoding not in ACTION_ENCODINGS:
            raise SpecError(f"{self.name}: unknown action encoding {self.action.encoding!r}")
        want = ACTION_ENCODINGS[self.action.encoding]["dim"]
        if self.action.dim != want:
            raise SpecError(
                f"{self.name}: {self.action.encoding} needs {want} dims, layout has {self.action.dim}"
            )
        for _, gripper in self.action.grippers:
            try:
                rule = get_rule(gripper.rule)
            except ValueError as exc:
                raise SpecError(f"{self.name}: {exc}") from None
            if rule.needs_source and not gripper.source:
                raise SpecError(f"{self.name}: gripper rule {gripper.rule!r} needs a source")
        exprs = self.expressions()
        for part, e in exprs.items():
            if isinstance(e, E.Call) and e.shortens and not self.drop_last_step:
                raise SpecError(
                    f"{self.name}: {part} = {e} uses delta(), which has no value for the last step; "
                    "set drop_last_step = true"
                )
        if self.subsample < 1:
            raise SpecError(f"{self.name}: subsample must be >= 1")
        if not self.cameras.primary and not self.cameras.wrist and not self.cameras.secondary:
            raise SpecError(
                f"{self.name}: maps no camera; a dataset without images must be rejected"
            )

    def validate_source(self, step_specs: dict, episode_specs: dict) -> None:
        """Check every feature this standardizer reads exists in the source with a fitting
        dtype and shape. Raises SpecError naming the field; runs before any conversion work."""
        self.check_definition()
        if self.keep_episode_if:
            spec = episode_specs.get(E.episode_field(self.keep_episode_if, episode_specs))
            if spec is None or spec.dtype != "bool":
                tried = " and ".join(E.episode_field_paths(self.keep_episode_if))
                found = f"{spec.dtype}, not bool" if spec else f"missing (tried {tried})"
                raise SpecError(
                    f"{self.name}: keep_episode_if reads the episode field "
                    f"'{self.keep_episode_if}', which is {found}; pass --no-episode-filter to "
                    "keep every episode"
                )
        widths = E.source_widths(step_specs, episode_specs)
        for part, e in self.expressions().items():
            for ref in e.refs():
                spec = step_specs.get(ref.path) or episode_specs.get(
                    E.episode_field(ref.path, episode_specs)
                )
                if spec is None:
                    raise SpecError(
                        f"{self.name}: source has no feature 'steps/{ref.path}' nor an episode "
                        f"feature '{ref.path}' (needed by {part} = {e}); "
                        f"it has: {', '.join(sorted(step_specs))}"
                    )
                if spec.is_text or spec.is_image:
                    raise SpecError(
                        f"{self.name}: feature '{ref.path}' is {spec.cls}/{spec.dtype}, not numeric ({part} = {e})"
                    )
            try:
                width = e.width(widths)
            except E.ExprError as exc:
                raise SpecError(f"{self.name}: {part}: {exc}") from None
            expected = self._expected_width(part)
            if width is not None and expected is not None and width != expected:
                raise SpecError(
                    f"{self.name}: {part} = {e} has width {width}, the schema needs {expected}"
                )
        for role, key in self.cameras.items():
            if key is None:
                continue
            spec = step_specs.get(key)
            if spec is None:
                raise SpecError(
                    f"{self.name}: source has no camera feature 'steps/{key}' (the {role} camera)"
                )
            if not (spec.is_image or (spec.dtype == "uint8" and len(spec.shape) == 3)):
                raise SpecError(
                    f"{self.name}: camera feature '{key}' is {spec.cls}/{spec.dtype}, not an image"
                )
        if self.language_key:
            key = self.language_key
            spec = step_specs.get(key) or episode_specs.get(E.episode_field(key, episode_specs))
            if spec is None:
                raise SpecError(
                    f"{self.name}: source has no language feature 'steps/{self.language_key}'"
                )
            codepoints = self.language.strip().startswith("codepoints(")
            if not codepoints and not spec.is_text:
                raise SpecError(
                    f"{self.name}: language feature '{self.language_key}' is {spec.dtype}, not a string"
                )

    def _expected_width(self, part: str) -> int | None:
        if part.startswith("action."):
            name = part.split(".", 1)[1]
            return next(w for n, _, w in self.action.parts if n == name)
        return None

    def proprio_dim(self, step_specs: dict, episode_specs: dict | None = None) -> int | None:
        """P for this source (1 when no proprio is declared; None when the spec cannot tell)."""
        if not self.proprio:
            return 1
        return self.expressions()["proprio"].width(E.source_widths(step_specs, episode_specs or {}))

    # ------------------------------------------------------------------------ the transform
    def standardize(
        self,
        episode: dict[str, dict[str, Any]],
        *,
        split: str = "?",
        episode_id: str = "?",
        align_gripper: bool = True,
        include_secondary: bool = False,
    ) -> dict[str, Any]:
        """One raw episode -> the standard schema's arrays (images still raw).

        In: ``{"steps": {path: [T, ...]}, "episode_metadata": {path: value}}``.
        Out: ``{"images": {role: object/uint8 array [T'] or None}, "action": f32 [T', A],
        "proprio": f32 [T', P], "language": list[str] (T'), "is_first"/"is_last"/"is_terminal":
        bool [T'], "reward"/"discount": f32 [T'], "has_language": bool}`` with T' = T - 1 when
        drop_last_step, else T. ``align_gripper=False`` (a debugging option) keeps the raw gripper
        value instead of applying the rule. Raises EpisodeError naming the field.
        """
        where = dict(dataset=self.name, split=split, episode=episode_id)
        steps, metadata = episode["steps"], episode["episode_metadata"]
        if self.subsample > 1:
            steps = {k: v[:: self.subsample] for k, v in steps.items()}
        if self.drop_first_step:
            steps = {k: v[1:] for k, v in steps.items()}
        length = _episode_length(steps)
        if length == 0:
            raise EpisodeError("episode has no steps", field="steps", **where)
        out_len = length - 1 if self.drop_last_step else length
        if out_len < 1:
            raise EpisodeError(
                f"episode has {length} step; {self.name} drops the last step (no successor state), "
                "so nothing would remain",
                field="steps",
                **where,
            )
        ctx = E.EvalContext(steps, metadata, length)

        columns = []
        for name, part, width in self.action.parts:
            if isinstance(part, Gripper):
                value = self._gripper(part, ctx, out_len, align_gripper, where, name)
            else:
                value = self._evaluate(f"action.{name}", part, ctx, where)
            columns.append(value[:out_len].reshape(out_len, width))
        action = np.concatenate(columns, axis=1).astype(np.float32)

        if self.proprio:
            proprio = self._evaluate("proprio", self.proprio, ctx, where)[:out_len].astype(
                np.float32
            )
        else:
            proprio = np.zeros((out_len, 1), np.float32)

        language = self._language(steps, metadata, length, where)[:out_len]
        images = {}
        for role in self.camera_roles(include_secondary):
            key = getattr(self.cameras, role)
            images[role] = None if key is None else steps[key][:out_len]

        def flag(key, default):
            value = steps.get(key)
            if value is None:
                return np.full(out_len, default)
            return np.asarray(value)[:out_len]

        is_terminal = flag("is_terminal", False).astype(bool).copy()
        if self.drop_last_step and "is_terminal" in steps:
            # the episode now ends one step earlier; it ends the way the source said it did
            is_terminal[-1] = bool(np.asarray(steps["is_terminal"])[-1]) or is_terminal[-1]
        is_first = np.zeros(out_len, bool)
        is_first[0] = True
        is_last = np.zeros(out_len, bool)
        is_last[-1] = True
        return {
            "images": images,
            "action": action,
            "proprio": proprio,
            "language": language,
            "has_language": any(bool(s) for s in language),
            "is_first": is_first,
            "is_last": is_last,
            "is_terminal": is_terminal,
            "reward": flag("reward", 0.0).astype(np.float32),
            "discount": flag("discount", 1.0).astype(np.float32),
        }

    def _evaluate(self, part: str, text: str, ctx: E.EvalContext, where: dict) -> np.ndarray:
        e = _parse(self.name, part, text)
        try:
            value = e.evaluate(ctx)
        except KeyError as exc:
            raise EpisodeError(
                f"feature missing (needed by {part} = {e})", field=str(exc.args[0]), **where
            ) from None
        except (E.ExprError, ValueError) as exc:
            raise EpisodeError(f"{part} = {e}: {exc}", field=_fields(e), **where) from None
        bad = ~np.isfinite(value)
        if bad.any():
            step = int(np.argwhere(bad)[0][0])
            kind = "NaN" if np.isnan(value[bad]).any() else "Inf"
            raise EpisodeError(
                f"{kind} at step {step} (in {part} = {e})", field=_fields(e), **where
            )
        return value

    def _gripper(self, gripper: Gripper, ctx, out_len, align, where, name) -> np.ndarray:
        rule = get_rule(gripper.rule)
        if gripper.source is None:
            raw = np.zeros(ctx.length)
        else:
            raw = self._evaluate(f"action.{name}", gripper.source, ctx, where)[:, 0]
        if not align:
            return raw[:out_len, None]
        value = rule.apply(raw[:out_len] if gripper.source is None else raw)[:out_len]
        lo, hi = float(np.min(value)), float(np.max(value))
        if lo < -1e-6 or hi > 1 + 1e-6:
            raise EpisodeError(
                f"gripper rule {rule.name!r} gave values in [{lo:.3g}, {hi:.3g}], outside [0, 1]: the raw "
                f"signal is not in the convention the standardizer declares ({rule.meaning})",
                field=_fields(_parse(self.name, name, gripper.source)) if gripper.source else name,
                **where,
            )
        return np.clip(value, 0.0, 1.0)[:, None]

    def _language(self, steps, metadata, length, where) -> list[str]:
        key = self.language_key
        if key is None:
            return [""] * length
        raw = steps.get(key)
        if raw is None and E.episode_field(key, metadata) is not None:
            raw = [metadata[E.episode_field(key, metadata)]] * length  # episode-level text
        if raw is None:
            raise EpisodeError("language feature missing", field=key, **where)
        out = []
        codepoints = self.language.strip().startswith("codepoints(")
        for i, value in enumerate(raw if not codepoints else np.asarray(raw)):
            try:
                if codepoints:
                    chars = [int(c) for c in np.asarray(value).reshape(-1)]
                    text = "".join(chr(c) for c in chars).split("\x00", 1)[0]
                else:
                    text = as_text(value)
            except (UnicodeDecodeError, ValueError, OverflowError) as exc:
                raise EpisodeError(
                    f"language at step {i} is not valid UTF-8 text: {exc}", field=key, **where
                ) from None
            out.append(text)
        return out


def _fields(e: E.Expr) -> str:
    return ", ".join(dict.fromkeys(r.path for r in e.refs())) or str(e)


def _episode_length(steps: dict[str, Any]) -> int:
    lengths = {len(v) for v in steps.values()}
    if len(lengths) > 1:
        raise EpisodeError(f"step features have different lengths {sorted(lengths)}", field="steps")
    return lengths.pop() if lengths else 0


_PARSED: dict[str, E.Expr] = {}


def _parse(dataset: str, part: str, text: str) -> E.Expr:
    if text not in _PARSED:
        try:
            _PARSED[text] = E.parse(text)
        except E.ExprError as exc:
            raise SpecError(f"{dataset}: {part}: {exc}") from None
    return _PARSED[text]
