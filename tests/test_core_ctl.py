"""The control socket: one JSON reply line per request line, in order."""

from __future__ import annotations

import json

from test_core_support import Scene, engage, engage_ready, make_core, run


def ask(core, scene, tick, *lines: bytes) -> list[dict]:
    scene.ctl.extend(lines)
    (_, tx, _), = run(core, scene, range(tick, tick + 1))
    assert all(reply.endswith(b"\n") for reply in tx.ctl)
    return [json.loads(reply) for reply in tx.ctl]


def ready():
    core, scene = make_core(), Scene()
    return core, scene, engage_ready(core, scene)


def test_every_request_gets_one_reply_in_order_with_its_id():
    core, scene, tick = ready()
    replies = ask(core, scene, tick, b'{"cmd": "status", "id": 7}', b"{oops",
                  b'["cmd"]', b'{"cmd": "fly"}', b'{"cmd": "status"}')
    assert [r["ok"] for r in replies] == [True, False, False, False, True]
    assert replies[0]["id"] == 7 and "id" not in replies[4]
    assert replies[1]["error"].startswith("not JSON")
    assert replies[2]["error"] == 'expected {"cmd": "...", ...}'
    assert replies[3]["error"].startswith("unknown command 'fly'; commands: status, engage")
    assert core.counters["ctl_errors"] == 3


def test_status_reports_the_state_and_the_measurement():
    core, scene, tick = ready()
    status, = ask(core, scene, tick, b'{"cmd": "status"}')
    assert status["state"] == "IDLE" and status["armed"] and status["mode"] == "stabilize"
    assert status["valid"] == [True] * 8 and abs(status["y"][2] - 2.0) < 1e-6
    assert status["controller"] == "pid"


def test_engage_disengage_and_hold():
    core, scene, tick = ready()
    reply, = ask(core, scene, tick, b'{"cmd": "engage"}')
    assert reply == {"ok": True, "cmd": "engage", "state": "NOMINAL"}
    reply, = ask(core, scene, tick + 1, b'{"cmd": "hold"}')
    assert reply["ok"] and reply["ref"][2] == core.estimator.y[2]
    reply, = ask(core, scene, tick + 2, b'{"cmd": "disengage"}')
    assert reply == {"ok": True, "cmd": "disengage", "state": "IDLE"}


def test_goto_checks_its_arguments():
    core, scene, tick = ready()
    reply, = ask(core, scene, tick, b'{"cmd": "goto", "x": 1, "y": 0, "z": 2, "yaw": 0}')
    assert reply == {"ok": False, "cmd": "goto", "error": "not engaged"}
    tick = engage(core, scene, tick + 1)
    replies = ask(core, scene, tick, b'{"cmd": "goto", "x": 1, "y": 0, "z": 2}',
                  b'{"cmd": "goto", "x": "1", "y": 0, "z": 2, "yaw": 0}',
                  b'{"cmd": "goto", "x": 1, "y": 0, "z": 2, "yaw": 0.5}')
    assert "needs numbers x, y, z (m) and yaw (rad)" in replies[0]["error"]
    assert replies[1]["error"] == "x must be a finite number, got '1'"
    assert replies[2] == {"ok": True, "cmd": "goto", "target": [1.0, 0.0, 2.0, 0.5]}


def test_a_mission_sent_as_text_starts_and_a_bad_one_is_refused():
    core, scene, tick = ready()
    tick = engage(core, scene, tick)
    text = "speed_mps = 0.2\n[[waypoints]]\nx_m = 1.0\nz_m = 2.0\n[[waypoints]]\ny_m = 1.0\nz_m = 2.0\n"
    replies = ask(core, scene, tick,
                  json.dumps({"cmd": "mission", "text": text}).encode(),
                  json.dumps({"cmd": "mission", "text": "[[waypoints]]\nx = 1\n"}).encode(),
                  b'{"cmd": "mission"}')
    assert replies[0] == {"ok": True, "cmd": "mission", "waypoints": 2}
    assert "unknown key(s) ['x']" in replies[1]["error"]
    assert replies[2]["error"] == "the mission has no waypoints"  # none configured
    assert core.setpoint.kind == "mission" and core.setpoint.plan.speed_mps == 0.2


def test_set_origin_is_refused_while_engaged_and_restarts_the_frame_when_idle():
    core, scene, tick = ready()
    scene.velocity = (0.5, 0.0, 0.0)
    run(core, scene, range(tick, tick + 25))
    tick += 25
    assert core.estimator.y[0] > 0.3
    reply, = ask(core, scene, tick, b'{"cmd": "set-origin"}')
    assert reply == {"ok": True, "cmd": "set-origin"}
    run(core, scene, range(tick + 1, tick + 2))  # applied at the next update
    assert core.estimator.y[0] == 0.5 * 0.04
    tick = engage(core, scene, tick + 2)
    reply, = ask(core, scene, tick, b'{"cmd": "set-origin"}')
    assert reply["error"].startswith("disengage first")
