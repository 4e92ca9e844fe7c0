"""The generated benchmark's actions: each a script of phases on one object.

Phases: idle (a resting hand: REST_TYPES) -> reach (Open Hand) -> close (the grasp type)
-> manipulate (the motion, with its hand type) -> open (release) -> retreat (back to the
same rest type). Durations, the rest and grasp types (from weighted choices), the wrist
path and the object's placement are drawn per sequence.

Ambiguity on purpose (the situation the paper's claim is about):
* same object, different hand type and motion: open vs pour juice_bottle, squeeze vs
  wipe sponge, flatten vs pick up card, write with vs pick up pen, spray vs lift
  spray_bottle (they differ only by the index finger), tap vs scroll phone;
* same object and hand types, only the direction of the motion differs: open vs close
  juice_bottle;
* same hand types, different object: pour juice_bottle vs pour milk_carton (Large
  Diameter), squeeze sponge vs squeeze ball (Hand Clench), wipe sponge vs flatten card
  (Dynamic Flatten), drink soda_can vs drink from mug (same motion).
"""
from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class ActionSpec:
    name: str
    object: str  # an objects.CATEGORIES name
    target: str  # which GraspTarget of the object the main hand takes
    grasp: tuple[tuple[str, float], ...]  # weighted hand types for the closing phase
    manipulate: tuple[tuple[str, float], ...] | None  # hand types while manipulating (None: keep the grasp type)
    motion: str  # see scene.MOTIONS
    holds: str = "object"  # object: the whole object follows the hand; cap: only the movable part; none
    support: str | None = None  # the other hand's role: hold_body (it holds the object still) or None (idle)
    manipulate_s: tuple[float, float] = (1.4, 2.6)  # duration range of the manipulation, seconds


ACTIONS: tuple[ActionSpec, ...] = (
    ActionSpec("open_juice_bottle", "juice_bottle", "cap", (("Tripod", 0.7), ("Quadpod", 0.3)),
               (("Dynamic Tripod", 1.0),), "twist_off", holds="cap", support="hold_body", manipulate_s=(2.0, 3.0)),
    ActionSpec("close_juice_bottle", "juice_bottle", "cap_off", (("Tripod", 0.6), ("Tip Pinch", 0.4)),
               (("Dynamic Tripod", 1.0),), "twist_on", holds="cap", support="hold_body", manipulate_s=(2.0, 3.0)),
    ActionSpec("pour_juice_bottle", "juice_bottle", "body", (("Large Diameter", 0.8), ("Medium Wrap", 0.2)),
               None, "pour", manipulate_s=(2.0, 3.2)),
    ActionSpec("pour_milk", "milk_carton", "body", (("Large Diameter", 0.8), ("Medium Wrap", 0.2)),
               None, "pour", manipulate_s=(2.0, 3.2)),
    ActionSpec("drink_soda_can", "soda_can", "body", (("Medium Wrap", 0.7), ("Large Diameter", 0.3)),
               None, "drink", manipulate_s=(2.2, 3.2)),
    ActionSpec("drink_from_mug", "mug", "handle", (("Fixed Hook", 0.5), ("Adducted Thumb", 0.5)),
               None, "drink", manipulate_s=(2.2, 3.2)),
    ActionSpec("squeeze_sponge", "sponge", "body", (("Medium Wrap", 1.0),),
               (("Hand Clench", 1.0),), "squeeze", manipulate_s=(1.6, 2.6)),
    ActionSpec("wipe_with_sponge", "sponge", "top", (("Dynamic Flatten", 0.7), ("Disk Grip", 0.3)),
               (("Dynamic Flatten", 1.0),), "stroke", manipulate_s=(1.8, 3.0)),
    ActionSpec("squeeze_ball", "ball", "body", (("Medium Wrap", 0.5), ("Large Diameter", 0.5)),
               (("Hand Clench", 1.0),), "squeeze", manipulate_s=(1.6, 2.6)),
    ActionSpec("flatten_card", "card", "top", (("Dynamic Flatten", 1.0),),
               None, "stroke_in_place", holds="none", manipulate_s=(1.6, 2.6)),
    ActionSpec("pick_up_card", "card", "edge", (("Parallel Extension", 0.45), ("Prismatic Finger", 0.15), ("Lateral Tripod", 0.15),
                                                ("Extension Type", 0.15), ("Abduction Grip", 0.1)),
               None, "carry", manipulate_s=(1.6, 2.6)),
    ActionSpec("write_with_pen", "pen", "body", (("Tip Pinch", 0.6), ("Pincer", 0.4)),
               (("Writing Tripod", 1.0),), "write", manipulate_s=(2.0, 3.2)),
    ActionSpec("pick_up_pen", "pen", "body", (("Tip Pinch", 0.3), ("Pincer", 0.25), ("Stick", 0.2), ("Thumb Tucked", 0.15),
                                              ("Abduction Grip", 0.1)),
               None, "carry", manipulate_s=(1.6, 2.6)),
    ActionSpec("spray_spray_bottle", "spray_bottle", "body", (("Medium Wrap", 1.0),),
               (("Spray", 1.0),), "spray", manipulate_s=(1.8, 3.0)),
    ActionSpec("lift_spray_bottle", "spray_bottle", "body", (("Medium Wrap", 0.7), ("Index Finger", 0.3)),
               None, "spray", manipulate_s=(1.8, 3.0)),
    ActionSpec("open_jar", "jar", "cap", (("Disk Grip", 0.6), ("Precision Disc", 0.4)),
               None, "twist_off", holds="cap", support="hold_body", manipulate_s=(2.0, 3.0)),
    ActionSpec("tap_phone", "phone", "top", (("Poking", 1.0),),
               None, "poke", holds="none", manipulate_s=(1.6, 2.6)),
    ActionSpec("scroll_phone", "phone", "top", (("Extended Index Curl", 0.6), ("Bend Index Finger", 0.4)),
               None, "poke", holds="none", manipulate_s=(1.6, 2.6)),
)
ACTION_BY_NAME = {a.name: a for a in ACTIONS}
# How a hand that holds nothing rests on the table (before and after the action, and the
# idle other hand): mostly relaxed, sometimes a loose fist or a fist with the thumb up.
REST_TYPES: tuple[tuple[str, float], ...] = (("Relaxed Hand", 0.7), ("Fist", 0.15), ("Thumb Up", 0.15))


def object_names(actions: tuple[ActionSpec, ...] = ACTIONS) -> list[str]:
    """Object categories in order of first use (FPHA numbers objects the same way)."""
    seen: list[str] = []
    for a in actions:
        if a.object not in seen:
            seen.append(a.object)
    return seen
