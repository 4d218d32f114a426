"""Guided recording protocols (TOML) -> a prompt schedule, and the simulated Motion that follows it.

A protocol file::

    name = "xu-eight-postures"
    init = true            # fist, open, fist at the start
    closing_init = true    # and again at the end (lets sync measure drift)
    [[step]]
    pose = "six"           # a reference pose name (dbtools.refposes)
    hold_s = 2.0
    transition_s = 1.0
    repeat = 2             # the step is repeated (each repeat is a prompt)
    [[step]]
    kind = "wrist_sweep"   # abduction x flexion sweep with an open hand
    [[step]]
    kind = "random"        # free natural motion
    duration_s = 8.0

Each prompt is ``(t_s, t_end_s, label, text, t_hold_s)`` relative to the recording start: shown
at ``t_s`` (when the subject should start moving), the target reached at ``t_hold_s`` (after the
step's transition) and held until ``t_end_s``.  The prompt events become the frame labels
downstream, over ``[t_hold_s, t_end_s)`` only: a frame on the way into a pose is not that pose
(half-way from 'eight' to 'thumb' the hand still looks like 'eight'), so transitions stay
unlabelled, as the simulator's own truth has them.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import tomllib

from dbtools.errors import UserError

INIT_HOLD_S, INIT_MOVE_S = 0.8, 0.45
LEAD_IN_S = 0.5


def read_toml(path: str | Path, what: str) -> dict:
    """A TOML file as a dict; UserError naming the file (a missing ``what`` file, invalid TOML)."""
    p = Path(path)
    try:
        return tomllib.loads(p.read_text())
    except FileNotFoundError:
        raise UserError(f"{p}: {what} file not found") from None
    except tomllib.TOMLDecodeError as e:
        raise UserError(f"{p}: not valid TOML ({e})") from None


@dataclass(frozen=True)
class Prompt:
    """One instruction to the subject: shown at ``t_s``, the pose held from ``t_hold_s`` until
    ``t_end_s`` (seconds); frames are labelled over ``[t_label_s, t_end_s)``."""

    t_s: float
    t_end_s: float
    label: str
    text: str
    t_hold_s: float | None = None  # None: the label applies from t_s (no transition scheduled)

    @property
    def t_label_s(self) -> float:
        """Start of the labelled span: when the pose is to be held (``t_s`` if not given)."""
        return self.t_s if self.t_hold_s is None else self.t_hold_s


@dataclass
class Protocol:
    name: str
    steps: list[dict]
    init: bool = True
    closing_init: bool = True
    source: str = ""

    @classmethod
    def load(cls, path: str | Path) -> "Protocol":
        p = Path(path)
        return cls.from_dict(read_toml(p, "protocol"), str(p))

    @classmethod
    def from_dict(cls, d: dict, source: str = "<dict>") -> "Protocol":
        from dbtools.refposes import REFERENCE_NAMES

        steps = d.get("step", [])
        if not isinstance(steps, list) or not steps:
            raise UserError(f"{source}: a protocol needs at least one [[step]]")
        for i, s in enumerate(steps):
            kind = s.get("kind", "pose")
            if kind not in ("pose", "wrist_sweep", "random"):
                raise UserError(
                    f"{source}: step {i + 1} has unknown kind {kind!r} (pose, wrist_sweep, random)"
                )
            if kind == "pose" and s.get("pose") not in REFERENCE_NAMES:
                raise UserError(
                    f"{source}: step {i + 1} pose {s.get('pose')!r} is not a reference pose "
                    f"({', '.join(REFERENCE_NAMES)})"
                )
            for key in ("hold_s", "transition_s", "duration_s"):
                if key in s and not (isinstance(s[key], (int, float)) and s[key] >= 0):
                    raise UserError(f"{source}: step {i + 1} {key} must be a number >= 0")
            if int(s.get("repeat", 1)) < 1:
                raise UserError(f"{source}: step {i + 1} repeat must be >= 1")
        return cls(
            str(d.get("name", Path(source).stem)),
            steps,
            bool(d.get("init", True)),
            bool(d.get("closing_init", True)),
            source,
        )

    def keyframes(self, seed: int = 0):
        """The sim_motion keyframes and prompts of this protocol (times in seconds)."""
        from capture.sim_motion import Keyframe
        from dbtools.handmodel import ANGLE_LOWER, ANGLE_UPPER, clip_to_limits
        from dbtools.refposes import reference_angles

        rng = np.random.default_rng(seed)
        keys = [Keyframe(0.0, reference_angles("flat"), "rest", hold=LEAD_IN_S)]
        prompts: list[Prompt] = []

        def add(angles, label, hold, move, text, prompt=True, **kw):
            t = keys[-1].t + keys[-1].hold + move
            if prompt:
                prompts.append(Prompt(keys[-1].t + keys[-1].hold, t + hold, label, text, t))
            keys.append(Keyframe(t, np.asarray(angles, float), label, hold=hold, **kw))

        def init(prefix):
            for lab, pose in zip(("fist1", "open", "fist2"), ("fist", "open", "fist"), strict=True):
                add(
                    reference_angles(pose),
                    f"{prefix}_{lab}",
                    INIT_HOLD_S,
                    INIT_MOVE_S,
                    f"sync gesture: make a {'FIST' if pose == 'fist' else 'OPEN HAND'}",
                )

        if self.init:
            init("init")
        for s in self.steps:
            kind = s.get("kind", "pose")
            for _ in range(int(s.get("repeat", 1))):
                if kind == "pose":
                    name = s["pose"]
                    add(
                        reference_angles(name),
                        name,
                        float(s.get("hold_s", 1.5)),
                        float(s.get("transition_s", 0.8)),
                        f"hold pose '{name}'",
                        offset_mm=rng.normal(0, [10.0, 8.0, 15.0]),
                    )
                elif kind == "wrist_sweep":
                    first = True
                    for abd in np.deg2rad([-15.0, 0.0, 20.0]):
                        for flex in np.deg2rad([-40.0, 40.0, 0.0]):
                            add(
                                reference_angles("open"),
                                "wrist_sweep",
                                0.1,
                                0.5,
                                "open hand: sweep the wrist (bend it up, down, left, right)",
                                prompt=first,
                                wrist_flex=flex,
                                wrist_abd=abd,
                            )
                            first = False
                    p0 = prompts[-1]
                    prompts[-1] = Prompt(
                        p0.t_s, keys[-1].t + keys[-1].hold, "wrist_sweep", p0.text, p0.t_hold_s
                    )
                else:
                    dur = float(s.get("duration_s", 8.0))
                    t_end = keys[-1].t + keys[-1].hold + dur
                    first = True
                    while keys[-1].t + keys[-1].hold < t_end:
                        a = rng.uniform(ANGLE_LOWER, ANGLE_UPPER)
                        add(
                            clip_to_limits(0.5 * a + 0.5 * reference_angles("open")),
                            "random",
                            0.05,
                            0.6,
                            "move the hand freely",
                            prompt=first,
                            wrist_flex=float(rng.normal(0, 0.2)),
                            wrist_abd=float(rng.normal(0, 0.1)),
                            offset_mm=rng.normal(0, [20.0, 15.0, 30.0]),
                        )
                        first = False
                    p0 = prompts[-1]
                    prompts[-1] = Prompt(
                        p0.t_s, keys[-1].t + keys[-1].hold, "random", p0.text, p0.t_hold_s
                    )
        if self.closing_init:
            init("end")
        add(reference_angles("flat"), "rest", 0.5, 0.5, "relax", prompt=False)
        return keys, prompts

    def duration_s(self) -> float:
        keys, _ = self.keyframes()
        return keys[-1].t + keys[-1].hold


def default_prompts(duration_s: float, closing_init: bool = True) -> list[Prompt]:
    """Prompts for an unguided recording: the init gesture at the start (and end)."""
    out, t = [], LEAD_IN_S
    for prefix, start in (("init", t), ("end", duration_s - 3 * (INIT_HOLD_S + INIT_MOVE_S) - 1.0)):
        if prefix == "end" and (not closing_init or start < t + 4):
            break
        t = start
        for lab, pose in zip(
            ("fist1", "open", "fist2"), ("FIST", "OPEN HAND", "FIST"), strict=True
        ):
            out.append(
                Prompt(
                    t,
                    t + INIT_MOVE_S + INIT_HOLD_S,
                    f"{prefix}_{lab}",
                    f"sync gesture: make a {pose}",
                    t + INIT_MOVE_S,
                )
            )
            t += INIT_MOVE_S + INIT_HOLD_S
    return out


def build_motion(spec: dict):
    """A Motion from a JSON-able spec shared by every daemon of a simulated session.

    ``{"kind": "session", "duration_s", "seed", "poses": [...]}`` uses
    ``sim_motion.session_motion``; ``{"kind": "protocol", "file"| "protocol": dict, "seed"}``
    follows a protocol.  The same spec gives the same Motion in every process.
    """
    from capture import sim_motion

    kind = spec.get("kind", "session")
    seed = int(spec.get("seed", 0))
    if kind == "session":
        poses = tuple(spec.get("poses") or sim_motion.XU_POSTURES)
        return sim_motion.session_motion(
            float(spec["duration_s"]),
            seed=seed,
            poses=poses,
            closing_init=bool(spec.get("closing_init", True)),
        )
    if kind == "protocol":
        proto = (
            Protocol.from_dict(spec["protocol"], spec.get("file", "<protocol>"))
            if "protocol" in spec
            else Protocol.load(spec["file"])
        )
        keys, _ = proto.keyframes(seed)
        return sim_motion.render_keyframes(keys, seed=seed)
    raise UserError(f"unknown motion kind {kind!r}")


def prompts_from_motion(motion) -> list[Prompt]:
    """Prompts matching a simulated Motion: one per run of a constant non-transition label."""
    labels = np.asarray(motion.labels)
    t = np.asarray(motion.t_ns) / 1e9
    out: list[Prompt] = []
    start = 0
    for i in range(1, len(labels) + 1):
        if i == len(labels) or labels[i] != labels[start]:
            lab = str(labels[start])
            if lab not in ("transition", "rest"):
                out.append(Prompt(float(t[start]), float(t[i - 1]), lab, f"{lab}"))
            start = i
    return out
