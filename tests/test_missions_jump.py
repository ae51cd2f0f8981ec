"""MAV_CMD_DO_JUMP (177) in AUTO.MISSION as PX4 flies it: param1 the item to go back to (an
earlier one), param2 how many times; the loop is flown 1 + param2 times, then the mission goes
on after the jump. The jump itself is never MISSION_CURRENT and never MISSION_ITEM_REACHED (PX4
steps over it), and the counts start over with the mission: flown again after landing, or
uploaded again. A jump PX4 would not fly is refused at upload, with the reason. Real vehicles at
--speedup 10, and the mission protocol over loopback UDP against the vehicle's MissionService."""
import json
import math

import pytest
from pymavlink import mavutil

from conftest import Client
from gcs_tools import mission as gm
from gcs_tools.link import GroundError, GroundLink
from test_missions_flight import DATA, HOME, NAV_ACC_RAD, Recorder, RunnerOnItems, item, upload
from test_missions_protocol import vehicle_and_gcs  # noqa: F401 (a fixture)

mavlink = mavutil.mavlink
TAKEOFF, WAYPOINT, LAND = (mavlink.MAV_CMD_NAV_TAKEOFF, mavlink.MAV_CMD_NAV_WAYPOINT,
                           mavlink.MAV_CMD_NAV_LAND)
DO_JUMP, SPEED = mavlink.MAV_CMD_DO_JUMP, mavlink.MAV_CMD_DO_CHANGE_SPEED
PARAM1, PARAM2 = mavlink.MAV_MISSION_INVALID_PARAM1, mavlink.MAV_MISSION_INVALID_PARAM2


def jump(target, repeat):
    """A DO_JUMP as QGC sends it: MAV_FRAME_MISSION, no position."""
    return DO_JUMP, mavlink.MAV_FRAME_MISSION, (target, repeat, 0.0, 0.0), 0, 0, 0.0


# Up 3 m, round a 2 m leg and back three times (the jump at 3 repeats items 1-2 twice), land.
LOOP = [item(TAKEOFF, up=3.0), item(WAYPOINT, 2.0, 0.0, 3.0), item(WAYPOINT, 2.0, 2.0, 3.0),
        jump(1, 2), item(LAND, 2.0, 2.0)]
FLOWN = [0, 1, 2, 1, 2, 1, 2, 4]       # items reached, and current, in order: never the jump


def _start(c: Client) -> None:
    assert c.arm().result == mavlink.MAV_RESULT_ACCEPTED
    assert c.set_mode(4, 4).result == mavlink.MAV_RESULT_ACCEPTED


def _current_while_active(r: Recorder) -> list[int]:
    """MISSION_CURRENT.seq while the mission was ACTIVE, repeats (the 1 Hz stream) dropped."""
    seqs = [s for _, s, st in r.current if st == mavlink.MISSION_STATE_ACTIVE]
    return [s for k, s in enumerate(seqs) if k == 0 or s != seqs[k - 1]]


def _fly_to_the_landing(r: Recorder, what: str) -> None:
    r.until(lambda: 4 in r.reached and r.landed_disarmed(), 90.0, what)


# --- in flight ------------------------------------------------------------------------------

def test_repeat_2_flies_the_loop_3_times_then_lands_and_again_when_flown_again(client):
    c = client
    upload(c, LOOP)
    r = Recorder(c)
    _start(c)
    _fly_to_the_landing(r, "the landing")
    assert r.reached == FLOWN
    assert _current_while_active(r) == FLOWN
    print(f"reached {r.reached}; MISSION_CURRENT while active {_current_while_active(r)}")
    north, east, down = c.position()
    assert math.hypot(north - 2.0, east - 2.0) <= NAV_ACC_RAD and down > -0.1
    # Disarmed after the landing, the mission is back at item 0 with its count cleared (PX4).
    r.until(lambda: r.current[-1][1:] == (0, mavlink.MISSION_STATE_NOT_STARTED), 5.0,
            "the mission reset after disarming")
    r.reached.clear()
    r.current.clear()
    _start(c)
    _fly_to_the_landing(r, "the second landing")
    assert r.reached == FLOWN


def test_a_new_upload_in_the_loop_starts_the_count_over(client):
    c = client
    upload(c, LOOP)
    r = Recorder(c)
    _start(c)
    r.until(lambda: r.reached == [0, 1, 2] and r.current[-1][1] == 1, 60.0, "the first jump")
    upload(c, LOOP)                     # the same mission again, in flight
    r.reached.clear()
    _fly_to_the_landing(r, "the landing")
    # Three laps from the new start (takeoff reached at once, in the air): not the two left.
    assert r.reached == FLOWN
    assert any("New mission" in t for t in c.texts)


def test_a_jump_beyond_the_mission_is_refused_at_upload_and_the_old_mission_kept(client):
    c = client
    upload(c, LOOP)
    bad = LOOP[:3] + [jump(7, 1)] + LOOP[4:]
    c.mav.mav.mission_count_send(c.sysid, 1, len(bad), 0)
    while True:
        m = c.wait(lambda m: m.get_type() in ("MISSION_REQUEST_INT", "MISSION_ACK"), 5.0,
                   "mission request or ack")
        if m.get_type() == "MISSION_ACK":
            break
        last_sent = m.seq
        cmd, frame, p, x, y, z = bad[m.seq]
        c.mav.mav.mission_item_int_send(c.sysid, 1, m.seq, frame, cmd, 0, 1, *p, x, y, z, 0)
    assert m.type == PARAM1 and last_sent == 3           # refused at the jump itself
    c.pump(0.3)
    assert "Mission refused: DO_JUMP 3->7: only 5 items" in c.texts
    c.mav.mav.mission_request_list_send(c.sysid, 1, 0)
    assert c.wait_type("MISSION_COUNT").count == len(LOOP)
    c.mav.mav.mission_request_int_send(c.sysid, 1, 3, 0)
    kept = c.wait_type("MISSION_ITEM_INT", lambda m: m.seq == 3)
    assert (kept.command, kept.param1, kept.param2) == (DO_JUMP, 1.0, 2.0)
    assert c.v.alive()


# --- the upload checks, over the mission protocol ---------------------------------------------

def _gm(cmd, frame, p, x, y, z):
    return gm.MissionItem(cmd, frame, p, x / 1e7, y / 1e7, z)


T, W1, W2, L = (_gm(*it) for it in (LOOP[0], LOOP[1], LOOP[2], LOOP[4]))
S = gm.MissionItem(SPEED, mavlink.MAV_FRAME_MISSION, (1.0, 1.0, -1.0, 0.0))


def J(target, repeat):
    return _gm(*jump(target, repeat))


@pytest.mark.parametrize("items, result, reason", [
    ([T, W1, W2, J(7, 1), L], PARAM1, "DO_JUMP 3->7: only 5 items"),
    ([T, W1, W2, J(3, 1), L], PARAM1, "DO_JUMP 3->3: not an earlier item"),
    ([T, W1, W2, J(4, 1), L], PARAM1, "DO_JUMP 3->4: not an earlier item"),
    ([T, W1, W2, J(-1, 1), L], PARAM1, "DO_JUMP 3 to -1: no such item"),
    ([T, W1, W2, J(math.nan, 1), L], PARAM1, "DO_JUMP 3 to nan: no such item"),
    ([T, W1, W2, J(1.5, 1), L], PARAM1, "DO_JUMP 3 to 1.5: no such item"),
    ([T, W1, W2, J(1, -1), L], PARAM2, "DO_JUMP 3 repeat -1: 0..65535"),
    ([T, W1, W2, J(1, 0.5), L], PARAM2, "DO_JUMP 3 repeat 0.5: 0..65535"),
    ([T, W1, W2, J(1, 65536), L], PARAM2, "DO_JUMP 3 repeat 65536: 0..65535"),
    ([T, W1, S, J(2, 1), L], PARAM1, "DO_JUMP 3->2: no waypoint in loop"),
    ([T, W1, J(1, 1), J(2, 1), L], PARAM1, "DO_JUMP 3->2: lands on a DO_JUMP"),
    ([T, S, J(1, 1), W1, J(1, 1), L], PARAM1, "DO_JUMP 2->1: no waypoint in loop"),
    ([T, W1, J(1, 1), W2, J(3, 1), S, J(5, 1), L], PARAM1, "DO_JUMP 6->5: no waypoint in loop"),
], ids=["beyond", "itself", "forward", "negative", "nan", "fraction", "repeat-1",
        "repeat0.5", "repeat65536", "loop-without-waypoint", "onto-a-jump",
        "speed-loop", "third-loop"])
def test_a_jump_px4_would_not_fly_is_refused_with_the_reason(vehicle_and_gcs, items, result,
                                                             reason):
    ep, gl = vehicle_and_gcs
    good = [T, W1, W2, J(1, 2), L]
    gm.upload(gl, good)
    name = mavlink.enums["MAV_MISSION_RESULT"][result].name
    with pytest.raises(GroundError, match=f"refused: {name}$"):
        gm.upload(gl, items)
    gl.wait(lambda: any(reason in t for t in gl.statustexts), 2.0, "the reason")
    assert [it.command for it in ep.service.items] == [it.command for it in good]


@pytest.mark.parametrize("items", [
    [T, W1, W2, J(1, 0), L],                       # repeat 0: flown once, as PX4
    [T, S, W1, J(1, 65535), L],                    # back to a DO_CHANGE_SPEED before a waypoint
    [T, W1, J(1, 1), W2, J(3, 1), L],              # two loops in a row
    [W1, J(0, 3)],                                 # to item 0, the mission ending in the air
], ids=["repeat0", "to-a-speed-change", "two-loops", "to-item-0"])
def test_jumps_px4_flies_are_accepted(vehicle_and_gcs, items):
    ep, gl = vehicle_and_gcs
    gm.upload(gl, items)
    assert [it.command for it in ep.service.items] == [it.command for it in items]


def test_a_qgc_plan_jump_targets_the_item_with_its_do_jump_id(vehicle_and_gcs, tmp_path):
    # QGC's .plan gives DO_JUMP param1 as the target's doJumpId (2: the first waypoint, seq 1);
    # the rest passes through: repeat count, MAV_FRAME_MISSION, no position.
    ep, gl = vehicle_and_gcs
    items = gm.load_mission(DATA / "jump.plan", HOME)
    assert [it.command for it in items] == [22, 16, 16, 177, 21]
    assert items[3] == gm.MissionItem(DO_JUMP, mavlink.MAV_FRAME_MISSION, (1.0, 2.0, 0.0, 0.0))
    gm.upload(gl, items)
    stored = ep.service.items[3]
    assert (stored.command, stored.frame, stored.param1, stored.param2, stored.x, stored.y) == \
        (DO_JUMP, mavlink.MAV_FRAME_MISSION, 1.0, 2.0, 0, 0)
    back = gm.download(gl)
    assert (back[3].command, back[3].frame, back[3].params[:2]) == \
        (DO_JUMP, mavlink.MAV_FRAME_MISSION, (1.0, 2.0))
    doc = json.loads((DATA / "jump.plan").read_text())
    doc["mission"]["items"][3]["params"][0] = 9
    (tmp_path / "bad.plan").write_text(json.dumps(doc))
    with pytest.raises(GroundError, match="item 3: DO_JUMP to doJumpId 9, which no item has"):
        gm.load_mission(tmp_path / "bad.plan", HOME)


# --- the runner, stepped by hand ------------------------------------------------------------

def _walk(run, steps: int = 200) -> list[int]:
    """Fly the runner's actions perfectly (each target reached at the next step, 0.1 s apart);
    the current item after each step, repeats dropped, ending with len(items) when done."""
    from vehicle.missions import Done, Goto, Land, Takeoff

    pos, landed, seqs = (0.0, 0.0, 0.0), True, []
    for k in range(steps):
        action = run.update(pos, 0.1 * k, landed)
        if not seqs or seqs[-1] != run.seq:
            seqs.append(run.seq)
        if isinstance(action, Done):
            return seqs
        if isinstance(action, Takeoff):
            pos, landed = (pos[0], pos[1], -action.altitude), False
        elif isinstance(action, Goto):
            pos = action.position
        elif isinstance(action, Land):
            pos, landed = (pos[0], pos[1], 0.0), True
    raise AssertionError(f"not done after {steps} steps: {seqs}")


@pytest.fixture
def runner():
    from vehicle.missions import Item

    return RunnerOnItems([Item(k, frame, cmd, 1, *p, x, y, z)
                          for k, (cmd, frame, p, x, y, z) in enumerate(LOOP)])


def test_runner_takes_the_jump_repeat_times_and_restart_clears_the_count(runner):
    assert runner.start()
    assert _walk(runner) == FLOWN + [5]
    assert runner.jumps_taken(3) == 2 and runner.finished
    runner.restart()
    assert runner.jumps_taken(3) == 0
    assert _walk(runner) == FLOWN + [5]


def test_runner_made_current_at_a_jump_goes_to_its_target_and_counts_it(runner):
    # MISSION_SET_CURRENT may name the jump itself; moving the current item keeps the count
    runner.set_current(3)
    assert runner.start()
    goto = runner.update((2.0, 2.0, -3.0), 0.0, landed=False)
    assert runner.seq == 1 and runner.jumps_taken(3) == 1
    assert goto.position == pytest.approx((2.0, 0.0, -3.0), abs=0.012)
    runner.set_current(1)
    assert runner.jumps_taken(3) == 1
