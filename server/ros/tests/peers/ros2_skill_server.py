"""A lab's robot controller as an independent ROS 2 peer: Eclipse Cyclone DDS (PyPI `cyclonedds`),
no ROS install and no NOIR code. It serves `noir_msgs/action/Skill` the way rclcpp's action server
does on rmw_cyclonedds (services carry the 16-byte request header before the payload), follows the
deadman heartbeat, and prints one JSON line per event on stdout for the test to check.

A goal runs `--waypoints` steps of `--step-s` each, with feedback; a cancel stops it at once
(result CANCELED, outcome INTERRUPTED); a heartbeat gap over `--deadman-s` while a goal runs stops
it too (result ABORTED status, outcome INTERRUPTED, reason "deadman: ..."). A goal for another
robot or an unknown skill is rejected. Exits on stdin EOF.

Usage: python ros2_skill_server.py --robot franka [--namespace /noir] [--domain 0]
"""

import argparse
import json
import os
import select
import sys
import time
import uuid as uuidlib

from cyclonedds.domain import DomainParticipant
from cyclonedds.pub import DataWriter
from cyclonedds.sub import DataReader
from cyclonedds.topic import Topic

from ros2_types import *  # noqa: F403 (the message types and QoS of the peers)


def say(**event):
    print(json.dumps(event), flush=True)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--robot", default="franka")
    ap.add_argument("--namespace", default="/noir")
    ap.add_argument("--action", default="skill")
    ap.add_argument("--domain", type=int, default=int(os.environ.get("ROS_DOMAIN_ID", "0") or 0))
    ap.add_argument("--waypoints", type=int, default=10)
    ap.add_argument("--step-s", type=float, default=0.1)
    ap.add_argument("--deadman-s", type=float, default=0.3)
    a = ap.parse_args()

    dp = DomainParticipant(a.domain)
    svc, latched, best_effort = SERVICE_QOS, LATCHED_QOS, BEST_EFFORT_QOS
    base = a.namespace.rstrip("/") + "/" + a.action + "/_action/"

    def service(name, req, resp):
        rq = DataReader(dp, Topic(dp, "rq" + base + name + "Request", req, qos=svc), qos=svc)
        rr = DataWriter(dp, Topic(dp, "rr" + base + name + "Reply", resp, qos=svc), qos=svc)
        return rq, rr

    goal_rq, goal_rr = service("send_goal", SendGoalRequest, SendGoalResponse)
    cancel_rq, cancel_rr = service("cancel_goal", CancelRequest, CancelResponse)
    result_rq, result_rr = service("get_result", GetResultRequest, GetResultResponse)
    feedback = DataWriter(dp, Topic(dp, "rt" + base + "feedback", FeedbackMessage, qos=svc), qos=svc)
    status_w = DataWriter(dp, Topic(dp, "rt" + base + "status", GoalStatusArray, qos=latched),
                          qos=latched)
    hb_topic = "rt" + a.namespace.rstrip("/") + "/heartbeat"
    heartbeat = DataReader(dp, Topic(dp, hb_topic, Header, qos=best_effort), qos=best_effort)

    goals = {}  # uuid bytes -> dict(state, waypoint, next_t, stamp, result, waiting)
    last_hb = None
    n_hb = 0
    say(event="ready", namespace=a.namespace, domain=a.domain)

    def publish_status():
        status_w.write(GoalStatusArray([
            GoalStatus(GoalInfo(UUID(list(k)), g["stamp"]), g["state"]) for k, g in goals.items()
        ]))

    def finish(key, state, outcome, reason=""):
        g = goals[key]
        g["state"] = state
        g["result"] = SkillResult(outcome, g.get("held", ""), g["waypoint"], reason)
        publish_status()
        for (guid, seq) in g["waiting"]:
            result_rr.write(GetResultResponse(guid, seq, state, g["result"]))
        g["waiting"] = []
        say(event="ended", goal=str(uuidlib.UUID(bytes=bytes(key))), state=state,
            outcome=outcome, waypoint=g["waypoint"], reason=reason)

    while True:
        r, _, _ = select.select([sys.stdin], [], [], 0.005)
        if r and not sys.stdin.readline():
            say(event="bye", heartbeats=n_hb)
            return
        t = time.monotonic()
        for s in valid(heartbeat, N=100):
            if last_hb is None:
                say(event="heartbeat", frame_id=s.frame_id)
            last_hb = t
            n_hb += 1
        for s in valid(goal_rq, N=10):
            key = bytes(s.goal_id.uuid)
            gl = s.goal
            ok = gl.robot == a.robot and gl.skill in SKILLS and key not in goals
            say(event="goal", goal=str(uuidlib.UUID(bytes=key)), accepted=ok, skill=gl.skill,
                robot=gl.robot, position=[gl.position.x, gl.position.y, gl.position.z],
                rpy=[gl.rpy.x, gl.rpy.y, gl.rpy.z], orientation=gl.orientation,
                direction=gl.direction, object_id=gl.object_id, pose_id=gl.pose_id)
            goal_rr.write(SendGoalResponse(s.rq_guid, s.rq_seq, ok, now()))
            if ok:
                goals[key] = dict(state=EXECUTING, waypoint=0, next_t=t + a.step_s, stamp=now(),
                                  result=None, waiting=[],
                                  held=gl.object_id if gl.skill.startswith("picking") else "")
                publish_status()
        for s in valid(cancel_rq, N=10):
            want = bytes(s.goal_info.goal_id.uuid)
            running = [k for k, g in goals.items() if g["state"] == EXECUTING]
            hit = running if want == bytes(16) else [k for k in running if k == want]
            say(event="cancel", goal=str(uuidlib.UUID(bytes=want)), canceling=len(hit))
            cancel_rr.write(CancelResponse(s.rq_guid, s.rq_seq, 0 if hit else 2,
                                           [GoalInfo(UUID(list(k)), goals[k]["stamp"]) for k in hit]))
            for k in hit:
                finish(k, CANCELED, OUTCOME_INTERRUPTED, "cancel requested")
        for s in valid(result_rq, N=10):
            key = bytes(s.goal_id.uuid)
            g = goals.get(key)
            if g is None:
                result_rr.write(GetResultResponse(s.rq_guid, s.rq_seq, 0, SkillResult()))
            elif g["result"] is not None:
                result_rr.write(GetResultResponse(s.rq_guid, s.rq_seq, g["state"], g["result"]))
            else:
                g["waiting"].append((s.rq_guid, s.rq_seq))
        for k, g in list(goals.items()):
            if g["state"] != EXECUTING:
                continue
            gap = None if last_hb is None else t - last_hb
            if gap is None or gap > a.deadman_s:
                ms = "never" if gap is None else f"{gap * 1e3:.0f} ms"
                finish(k, ABORTED, OUTCOME_INTERRUPTED, f"deadman: no heartbeat for {ms}")
                continue
            if t >= g["next_t"]:
                g["waypoint"] += 1
                g["next_t"] += a.step_s
                feedback.write(FeedbackMessage(UUID(list(k)), SkillFeedback(g["waypoint"], a.waypoints)))
                if g["waypoint"] >= a.waypoints:
                    finish(k, SUCCEEDED, OUTCOME_DONE)


if __name__ == "__main__":
    main()
