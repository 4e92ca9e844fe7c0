"""The one internal joint order (HTT's, finger-major) used everywhere in fhtp.

0 wrist; 1-4 thumb MCP, PIP, DIP, TIP; 5-8 index MCP, PIP, DIP, TIP; 9-12 middle;
13-16 ring; 17-20 little. With two hands the left hand's 21 joints come first.
(For the thumb, "MCP, PIP, DIP" are the CMC, MCP and IP joints anatomically; the names
follow the datasets.) Dataset loaders convert their own orders to this one.
"""
from __future__ import annotations

JOINTS_PER_HAND = 21
FINGERS = ("thumb", "index", "middle", "ring", "little")
JOINT_NAMES = ("wrist",) + tuple(f"{f}_{j}" for f in FINGERS for j in ("mcp", "pip", "dip", "tip"))
# Parent of each joint: every finger's chain starts at the wrist.
PARENTS = (-1,) + tuple(0 if j == 0 else 1 + 4 * f + j - 1 for f in range(5) for j in range(4))
BONES = tuple((PARENTS[i], i) for i in range(1, JOINTS_PER_HAND))
HAND_NAMES = {1: ("right",), 2: ("left", "right")}
ROOT_JOINT = 0  # the wrist: root alignment subtracts it


def hand_names(num_hands: int) -> tuple[str, ...]:
    return HAND_NAMES[num_hands]
