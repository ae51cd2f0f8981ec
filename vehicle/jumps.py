"""DO_JUMP, written once: which jumps a mission may hold and where a mission goes next.

The vehicle (missions.py: upload checks and the runner) and the ground tools
(gcs_tools/mission.py, `fosmc-gcs fly --offboard`) both use it, so a mission flies the same
order whether the vehicle or the ground station unrolls it. Items are given as
(command, param1, param2) triples, whatever class holds them. Plain Python, no pymavlink.

The rules are PX4's (docs, flight_modes_mc/mission.md): a DO_JUMP's param1 is an earlier item
from which the mission meets a position item before any DO_JUMP (a jump never lands on a jump,
a loop has somewhere to fly); param2 a repeat count 0..65535. A jump sends the mission back to
its target param2 times, then on to the next item; a jump is never itself flown.
"""
from __future__ import annotations

import math
from typing import Sequence

__all__ = ["DO_JUMP", "MAX_JUMP_REPEAT", "refusal", "advance", "visit_order"]

DO_JUMP = 177                 # MAV_CMD_DO_JUMP
NAV_LAST = 95                 # MAV_CMD_NAV_LAST: commands below it are NAV_* (position) items
MAX_JUMP_REPEAT = 65535       # PX4 keeps the count in a uint16

Triple = tuple[int, float, float]


def refusal(seq: int, items: Sequence[Triple], count: int) -> tuple[int, str] | None:
    """Why the DO_JUMP at `seq` cannot be flown, as (the bad param's number 1 or 2, reason), or
    None. `items` holds at least the items before it; `count` is the size of the mission.
    Reasons fit one STATUSTEXT after "Mission refused: "."""
    _, target, repeat = items[seq]
    if not (math.isfinite(repeat) and repeat == int(repeat) and 0 <= repeat <= MAX_JUMP_REPEAT):
        return 2, f"DO_JUMP {seq} repeat {repeat:g}: 0..{MAX_JUMP_REPEAT}"
    if not (math.isfinite(target) and target == int(target) and target >= 0):
        return 1, f"DO_JUMP {seq} to {target:g}: no such item"
    target = int(target)
    if target >= count:
        return 1, f"DO_JUMP {seq}->{target}: only {count} items"
    if target >= seq:
        return 1, f"DO_JUMP {seq}->{target}: not an earlier item"
    for k in range(target, seq):
        if items[k][0] < NAV_LAST:          # a NAV_* item: somewhere to fly
            return None
        if items[k][0] == DO_JUMP:
            what = "lands on a DO_JUMP" if k == target else f"no waypoint before {k}"
            return 1, f"DO_JUMP {seq}->{target}: {what}"
    return 1, f"DO_JUMP {seq}->{target}: no waypoint in loop"


def advance(items: Sequence[Triple], seq: int, taken: dict[int, int]) -> tuple[int, bool]:
    """The first item from `seq` on that is not a DO_JUMP, taking each jump with repeats left
    (counted in `taken`, jump seq -> jumps so far, updated here), and whether one was taken.
    For missions that pass refusal() this takes at most one jump."""
    jumped = False
    while seq < len(items) and items[seq][0] == DO_JUMP:
        _, target, repeat = items[seq]
        if taken.get(seq, 0) < repeat:
            taken[seq] = taken.get(seq, 0) + 1
            seq, jumped = int(target), True
        else:
            seq += 1
    return seq, jumped


def visit_order(items: Sequence[Triple], most: int = 10000) -> list[int]:
    """Sequence numbers of the items in the order they are flown (jumps unrolled, not listed).
    ValueError for a jump that refusal() refuses or an order longer than `most` items."""
    for seq, (command, _, _) in enumerate(items):
        if command == DO_JUMP:
            bad = refusal(seq, items, len(items))
            if bad:
                raise ValueError(bad[1])
    order: list[int] = []
    taken: dict[int, int] = {}
    seq, _ = advance(items, 0, taken)
    while seq < len(items):
        order.append(seq)
        if len(order) > most:
            raise ValueError(f"the mission's jumps make it longer than {most} items")
        seq, _ = advance(items, seq + 1, taken)
    return order
